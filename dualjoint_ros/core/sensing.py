"""
Redundant sensing of the joint angle from the two actuator lengths (eqs. 3-5).

Each actuator length alone gives the angle up to a sign: eq. (3) from rho_1, eq. (4) from
rho_2.  The paper resolves the sign, and maximises accuracy, by using eq. (3) when
rho_1 > rho_2 and eq. (4) otherwise.  Near an actuator's dead centre (rho_i close to k:
actuator 1 at gamma = 0, actuator 2 at gamma = psi) the argument of its arccos is close to 1,
where d(arccos)/dx = -1 / sqrt(1 - x^2) is unbounded: a small length error becomes a large
angle error.  The longer actuator is the one farther from its dead centre, so the rule always
uses the better-conditioned equation.  On gamma in (psi - pi, pi) the rule is unambiguous.

Lengths must be finite and lie in the physical range [k, k + 2 r].  Readings up to
``LENGTH_TOLERANCE`` = 1e-4 m outside it (noise, calibration) are clamped into it; readings
farther out (or not numbers) are unusable, and the monitor says which and why.

``SensorFaultMonitor`` is the one implementation of the rule: per sample it checks every
reading, applies eqs. (3)-(4) with the paper's selection, compares the two equations and falls
back to the healthy sensor alone, resolving its sign from the angle before.
"""

from dataclasses import dataclass
import math

from dualjoint_ros.core.errors import ConfigurationError, InputError
from dualjoint_ros.core.geometry import Geometry
from dualjoint_ros.core.validation import at_least, integer_at_least, positive_number

__all__ = [
    'DEFAULT_VELOCITY_CUTOFF_HZ',
    'DEFAULT_VELOCITY_METHOD',
    'FilteredDifference',
    'FusionResult',
    'LENGTH_TOLERANCE',
    'SensingError',
    'SensingInputError',
    'SensorFaultMonitor',
    'VELOCITY_METHODS',
    'fused_velocity',
    'MIN_MOMENT_ARM',
    'velocity_from_length_rates',
]

LENGTH_TOLERANCE = 1e-4
"""Lengths (m) this far outside [k, k + 2 r] are clamped into it; farther out, unusable."""

VELOCITY_METHODS = ('length_rates', 'filtered_difference')

DEFAULT_VELOCITY_METHOD = 'length_rates'
"""
Velocity method the fusion uses by default.

Chosen by test_sensing.py::test_velocity_methods_under_plant_noise: with the plant's sensor
noise (1e-5 m + 1e-6 m quantisation on lengths, 1e-3 m/s on rates, 500 Hz) the least-squares
solution of eq. (5) has about a third of the RMS error of the best filtered difference.
"""

DEFAULT_VELOCITY_CUTOFF_HZ = 30.0
"""Cutoff (Hz) of ``FilteredDifference`` by default: near the RMS optimum in the same test."""

_NAMES = ('rho_1', 'rho_2')
_INC_SMOOTHING = 0.2


class SensingError(ConfigurationError):
    """A sensing parameter or non-length input is invalid."""


class SensingInputError(SensingError, InputError):
    """A sample's length rates give no finite joint velocity: bad input, dropped by a node."""


@dataclass(frozen=True, slots=True)
class FusionResult:
    """
    One sample of ``SensorFaultMonitor``: fused angle and sensor health.

    ``gamma`` is None when no sensor can be trusted (status ERROR); ``disagreement`` (rad) is
    math.inf when it cannot be computed (a reading is unusable).
    """

    gamma: float | None
    disagreement: float
    healthy_1: bool
    healthy_2: bool
    source: str
    status_level: str
    reason: str


def _length_problem(value, low, high):
    """Return '' if value is usable as a length in [low, high], else a readable reason."""
    if not math.isfinite(value):
        return (f'non-finite ({value!r}); allowed range [{low:.6g}, {high:.6g}] m')
    if value < low - LENGTH_TOLERANCE:
        return (f'= {value:.6g} m is too short: below the allowed range [{low:.6g}, '
                f'{high:.6g}] m by more than {LENGTH_TOLERANCE:g} m')
    if value > high + LENGTH_TOLERANCE:
        return (f'= {value:.6g} m is too long: above the allowed range [{low:.6g}, '
                f'{high:.6g}] m by more than {LENGTH_TOLERANCE:g} m')
    return ''


def _arccos_of_length(geometry, rho):
    """Return arccos((lam^2 + r^2 - rho^2) / (2 lam r)) with the argument clamped to [-1, 1]."""
    lam, r = geometry.lam, geometry.r
    x = (lam * lam + r * r - rho * rho) / (2.0 * lam * r)
    return math.acos(min(max(x, -1.0), 1.0))


def _branch(sensor, a, psi, near):
    """Return the sign branch of sensor's angle (+-a, or psi -+ a) nearest to ``near``."""
    if sensor == 1:
        return a if abs(a - near) <= abs(-a - near) else -a
    low, high = psi - a, psi + a
    return low if abs(low - near) <= abs(high - near) else high


def velocity_from_length_rates(j_1, j_2, rho_1_dot, rho_2_dot):
    """
    Return the joint velocity (rad/s) from both length rates: least squares of eq. (5).

    gamma_dot = (j_1 rho_1_dot + j_2 rho_2_dot) / (j_1^2 + j_2^2), with J (m/rad) from eq. (7).
    """
    norm2 = j_1 * j_1 + j_2 * j_2
    if not norm2 > 0.0:
        raise SensingError(f'|J|^2 = j_1^2 + j_2^2 must be > 0, got j_1={j_1!r}, j_2={j_2!r}')
    value = (j_1 * rho_1_dot + j_2 * rho_2_dot) / norm2
    if not math.isfinite(value):
        raise SensingInputError('velocity_from_length_rates needs finite inputs, got '
                                f'j=({j_1!r}, {j_2!r}), rho_dot=({rho_1_dot!r}, {rho_2_dot!r})')
    return value


class FilteredDifference:
    """
    Angular velocity by finite difference of gamma, through a first-order low-pass filter.

    The alternative to eq. (5) for the velocity.  The filter is the exact discretisation of
    1 / (1 + s / (2 pi cutoff_hz)) for each step dt.
    """

    __slots__ = ('_omega', '_previous', '_velocity')

    def __init__(self, cutoff_hz=DEFAULT_VELOCITY_CUTOFF_HZ):
        self._omega = 2.0 * math.pi * positive_number('cutoff_hz', cutoff_hz, SensingError,
                                                      ' Hz')
        self._previous = None
        self._velocity = 0.0

    def update(self, gamma, dt):
        """
        Return the filtered velocity (rad/s) after angle sample gamma (rad), dt (s) later.

        The first sample only initialises (returns 0.0).  dt <= 0, non-finite dt or gamma
        return the last value and leave the state unchanged.
        """
        if not (math.isfinite(gamma) and math.isfinite(dt) and dt > 0.0):
            return self._velocity
        if self._previous is None:
            self._previous = gamma
            return self._velocity
        raw = (gamma - self._previous) / dt
        self._previous = gamma
        self._velocity += (1.0 - math.exp(-self._omega * dt)) * (raw - self._velocity)
        return self._velocity

    def reset(self):
        """Zero the velocity; the next update only initialises."""
        self._previous = None
        self._velocity = 0.0


def _to_float(value):
    """Return value as float, or NaN when it is not a number (counted as non-finite)."""
    try:
        return float(value)
    except (TypeError, ValueError):
        return math.nan


RATE_TRACK_TAU = 0.5
"""s: the rate-integrated track of each length is pulled back to it this slowly [estimate]."""

RATE_TRACK_MAX_DT = 0.1
"""s: after a longer gap between samples the tracks restart from the lengths."""

RATE_EVIDENCE_RATIO = 3.0
"""The faulty sensor's rate residual must be this many times the other's [estimate]."""


class SensorFaultMonitor:
    """
    Per-sample fault detection and fallback for the two length sensors.

    Rules, in order:

    * A reading that is non-finite or outside [k, k + 2 r] (beyond LENGTH_TOLERANCE) makes
      that sensor faulty at once.
    * With both readings usable, the disagreement is |g_1 - g_2|, where g_i is the angle from
      sensor i alone with its sign branch chosen nearest the selection rule's angle (so it is
      ~0 for healthy sensors on all of (psi - pi, pi), unlike the raw eqs. 3-4 outside
      (0, psi)).  Above ``disagreement_threshold`` (rad) for ``detect_samples`` consecutive
      samples, one sensor is declared faulty (stuck, bias, noise).  During those samples the
      output is still the selection rule (status WARN).
    * Near an actuator's dead centre its angle is dominated by length noise (about 0.018 rad
      at gamma = 0 for 1e-5 m noise and the default geometry), so samples where either
      |j_i| < ``min_sensitivity`` (m/rad, default 2.5e-3 **[estimate]**: 1e-5 m of noise is
      then 4e-3 rad, a fifth of the default threshold) are not compared: the counters
      restart.  This blind band is about 2.3 deg either side of each dead centre; the rule
      uses the other, well-conditioned actuator there.
    * Which one, first from each sensor's own consistency: every length is compared with the
      integral of its actuator's rate reading (an independent sensor in this plant), pulled
      back to the length with time constant RATE_TRACK_TAU.  The residual |rho_i - x_i|,
      in rad through |j_i|, is the part of a length error faster than that: a bias steps it,
      a stuck reading grows it with the speed, a lag with speed times lag, noise with the
      noise, while a healthy sensor stays within about 1 mrad.  If one sensor's largest
      residual over the disagreeing samples is at least threshold / 2 and RATE_EVIDENCE_RATIO
      times the other's, that sensor is faulty.  (Without rates, or without a clear verdict,
      the rules below decide.)
    * Otherwise the prediction is a constant-velocity extrapolation, per sample (the monitor
      assumes a fixed sample period), of the fused angle just before the disagreement began:
      gamma_pred = gamma_0 + n * increment_0, with the increment smoothed by an exponential
      average (factor 0.2).  The sensor whose estimate is further from it is faulty; both
      further than the threshold -> ERROR.  Exception: a sensor whose raw reading stayed
      bit-identical over the window while the other moved is declared stuck.  (Without this
      cue a sensor that freezes while it is the selected one would drag the fused history
      with it and the healthy sensor would be blamed.)
    * While one sensor is faulty the angle comes from the other alone (angle_from_one_sensor
      with the previous angle); it recovers when its angle stays within threshold / 2 of the
      healthy one for ``recover_samples`` consecutive comparable samples (hysteresis).
    * Both faulty, or a fault with no history to tell which -> status ERROR, gamma None.
      Leaving ERROR needs both readings usable and agreeing within threshold / 2 for
      ``recover_samples`` samples.

    Limits: a drift of the selected sensor slower than RATE_TRACK_TAU (or with no rate
    readings) moves the fused history with it and may be blamed on the healthy sensor; while
    one sensor is faulty only range/finiteness faults of the remaining one can be detected
    (there is no redundancy left), and its angle is noisy near its own dead centre. update()
    never raises.
    """

    __slots__ = ('_detect', '_fault_reason', '_frozen', '_gamma_prev', '_have_inc', '_inc',
                 '_last_raw', '_min_sensitivity', '_mode', '_rate_prev', '_recover',
                 '_recover_samples', '_ref_age', '_ref_gamma', '_ref_inc', '_residual',
                 '_suspect', '_threshold', '_track', '_window_residual')

    # _mode: both sensors in use, the index (1 or 2) of the only healthy one, or none.
    _BOTH, _ERROR = 0, 3

    def __init__(self, disagreement_threshold=0.02, detect_samples=5, recover_samples=50,
                 min_sensitivity=2.5e-3):
        threshold = positive_number('disagreement_threshold', disagreement_threshold,
                                    SensingError, ' rad')
        min_sensitivity = at_least('min_sensitivity', min_sensitivity, 0.0, SensingError,
                                   ' m/rad')
        integer_at_least('detect_samples', detect_samples, 1, SensingError)
        integer_at_least('recover_samples', recover_samples, 1, SensingError)
        self._threshold = threshold
        self._min_sensitivity = min_sensitivity
        self._detect = detect_samples
        self._recover_samples = recover_samples
        self.reset()

    def reset(self):
        """Forget all history: both sensors healthy, no fault, no previous angle."""
        self._mode = self._BOTH
        self._gamma_prev = None
        self._inc = 0.0
        self._have_inc = False
        self._suspect = 0
        self._ref_gamma = None
        self._ref_inc = 0.0
        self._ref_age = 0
        self._recover = 0
        self._fault_reason = ''
        self._last_raw = [math.nan, math.nan]
        self._frozen = [0, 0]
        self._track = [None, None]
        self._rate_prev = [math.nan, math.nan]
        self._residual = [0.0, 0.0]
        self._window_residual = [0.0, 0.0]

    def _track_rates(self, raw, rates, dt):
        """Advance each length's rate-integrated track; set its residual |rho_i - x_i| (m)."""
        for i in (0, 1):
            value, rate, previous = raw[i], _to_float(rates[i]), self._rate_prev[i]
            self._rate_prev[i] = rate
            track = self._track[i]
            if not math.isfinite(value):
                self._track[i] = None
                self._residual[i] = 0.0
            elif (track is None or not 0.0 < dt <= RATE_TRACK_MAX_DT
                  or not (math.isfinite(rate) and math.isfinite(previous))):
                self._track[i] = value
                self._residual[i] = 0.0
            else:
                residual = value - (track + 0.5 * (rate + previous) * dt)
                self._track[i] = value - residual * (1.0 - min(dt / RATE_TRACK_TAU, 1.0))
                self._residual[i] = abs(residual)

    def _push(self, gamma):
        """Append a fused angle to the history (previous angle, smoothed increment)."""
        if self._gamma_prev is not None:
            step = gamma - self._gamma_prev
            if self._have_inc:
                self._inc += _INC_SMOOTHING * (step - self._inc)
            else:
                self._inc = step
                self._have_inc = True
        self._gamma_prev = gamma

    def _enter_error(self, reason):
        self._mode = self._ERROR
        self._fault_reason = reason
        self._gamma_prev = None
        self._have_inc = False
        self._inc = 0.0
        self._suspect = 0
        self._recover = 0
        return FusionResult(None, math.inf, False, False, 'none', 'ERROR', reason)

    def _enter_single(self, healthy, angle, reason, disagreement):
        self._mode = healthy
        self._fault_reason = reason
        self._suspect = 0
        self._recover = 0
        self._push(angle)
        return FusionResult(angle, disagreement, healthy == 1, healthy == 2,
                            _NAMES[healthy - 1], 'WARN',
                            f'{reason}; angle from {_NAMES[healthy - 1]} alone')

    def _comparable(self, geometry, gamma, values):
        """Return True if both |j_i| at gamma are >= min_sensitivity (eq. 7)."""
        lr = geometry.lam * geometry.r
        floor = self._min_sensitivity
        return (lr * abs(math.sin(gamma)) >= floor * values[0]
                and lr * abs(math.sin(geometry.psi - gamma)) >= floor * values[1])

    def update(self, rho_1, rho_2, geometry, rho_1_dot=math.nan, rho_2_dot=math.nan, dt=0.0):
        """
        Process one sample of both lengths (m); return the FusionResult.  Never raises.

        rho_1_dot, rho_2_dot (m/s): the rate readings of the same sample, and dt (s) since the
        previous sample, for the consistency check of each length (NaN: not available).
        """
        raw = (_to_float(rho_1), _to_float(rho_2))
        for i in (0, 1):
            self._frozen[i] = self._frozen[i] + 1 if raw[i] == self._last_raw[i] else 0
            self._last_raw[i] = raw[i]
        self._track_rates(raw, (rho_1_dot, rho_2_dot), _to_float(dt))
        if not isinstance(geometry, Geometry):
            return FusionResult(None, math.inf, False, False, 'none', 'ERROR',
                                f'geometry must be a Geometry, got {type(geometry).__name__}')
        low, high = geometry.length_limits
        problems = (_length_problem(raw[0], low, high), _length_problem(raw[1], low, high))
        value_1 = None if problems[0] else min(max(raw[0], low), high)
        value_2 = None if problems[1] else min(max(raw[1], low), high)
        values = (value_1, value_2)
        arcs = (None if value_1 is None else _arccos_of_length(geometry, value_1),
                None if value_2 is None else _arccos_of_length(geometry, value_2))
        if self._mode == self._BOTH:
            return self._update_both(geometry, raw, values, arcs, problems)
        if self._mode == self._ERROR:
            return self._update_error(geometry, values, arcs)
        return self._update_single(geometry, values, arcs, problems)

    @staticmethod
    def _rule(psi, values, arcs):
        """Return (gamma, source index, resolved disagreement) by the paper's rule."""
        if values[0] > values[1]:
            gamma, source = arcs[0], 0
        else:
            gamma, source = psi - arcs[1], 1
        g_1 = _branch(1, arcs[0], psi, gamma)
        g_2 = _branch(2, arcs[1], psi, gamma)
        return gamma, source, abs(g_1 - g_2)

    def _update_both(self, geometry, raw, values, arcs, problems):
        psi = geometry.psi
        bad = [values[i] is None for i in (0, 1)]
        if bad[0] and bad[1]:
            return self._enter_error(f'rho_1 {problems[0]}; rho_2 {problems[1]}')
        if bad[0] or bad[1]:
            healthy = 2 if bad[0] else 1
            near = self._gamma_prev
            if near is None:  # no history: the principal branch of eq. (3) or (4)
                near = arcs[0] if healthy == 1 else psi - arcs[1]
            angle = _branch(healthy, arcs[healthy - 1], psi, near)
            faulty = 2 - healthy
            return self._enter_single(healthy, angle, f'{_NAMES[faulty]} {problems[faulty]}',
                                      math.inf)
        gamma, source, disagreement = self._rule(psi, values, arcs)
        threshold = self._threshold
        if disagreement <= threshold or not self._comparable(geometry, gamma, values):
            self._suspect = 0
            self._push(gamma)
            return FusionResult(gamma, disagreement, True, True, _NAMES[source], 'OK', '')
        if self._suspect == 0:
            self._ref_gamma = self._gamma_prev
            self._ref_inc = self._inc if self._have_inc else 0.0
            self._ref_age = 0
            self._window_residual = [0.0, 0.0]
        window = self._window_residual
        window[0] = max(window[0], self._residual[0])
        window[1] = max(window[1], self._residual[1])
        self._suspect += 1
        self._ref_age += 1
        if self._suspect < self._detect:
            self._gamma_prev = gamma
            return FusionResult(
                gamma, disagreement, True, True, _NAMES[source], 'WARN',
                f'rho_1 and rho_2 disagree by {disagreement:.3f} rad > {threshold:g} '
                f'({self._suspect} of {self._detect} samples)')
        return self._identify(geometry, raw, arcs, gamma, disagreement)

    def _rate_verdict(self, geometry, gamma):
        """Return (faulty index, its residual in rad) if the rate evidence is clear, else None."""
        arms = geometry.jacobian(gamma)
        residuals = [self._window_residual[i] / max(abs(arms[i]), self._min_sensitivity, 1e-12)
                     for i in (0, 1)]
        faulty = 0 if residuals[0] > residuals[1] else 1
        worst, other = residuals[faulty], residuals[1 - faulty]
        if worst >= 0.5 * self._threshold and worst >= RATE_EVIDENCE_RATIO * other:
            return faulty, worst
        return None

    def _identify(self, geometry, raw, arcs, gamma, disagreement):
        """Decide which sensor is faulty after a confirmed disagreement."""
        psi = geometry.psi
        threshold = self._threshold
        head = f'by {disagreement:.3f} rad > {threshold:g} for {self._detect} samples'
        min_frozen = max(self._detect - 1, 1)
        frozen = [self._frozen[i] >= min_frozen for i in (0, 1)]
        prediction = None
        if self._ref_gamma is not None:
            prediction = self._ref_gamma + self._ref_inc * self._ref_age
        verdict = self._rate_verdict(geometry, gamma)
        if verdict is not None:
            faulty = verdict[0]
            why = (f'{_NAMES[faulty]} departs from its own rate by {verdict[1]:.3f} rad')
        elif frozen[0] != frozen[1]:
            faulty = 0 if frozen[0] else 1
            why = f'{_NAMES[faulty]} frozen at {raw[faulty]:.6g} m'
        elif prediction is None:
            return self._enter_error(f'rho_1 and rho_2 disagree {head}; no history to tell '
                                     'which sensor is wrong')
        else:
            off = [abs(_branch(1, arcs[0], psi, prediction) - prediction),
                   abs(_branch(2, arcs[1], psi, prediction) - prediction)]
            if min(off) > threshold or off[0] == off[1]:
                return self._enter_error(
                    f'rho_1 and rho_2 disagree {head}; both off prediction ({off[0]:.3f}, '
                    f'{off[1]:.3f} rad)')
            faulty = 0 if off[0] > off[1] else 1
            why = f'{_NAMES[faulty]} off prediction by {off[faulty]:.3f} rad'
        healthy = 2 - faulty
        near = gamma if prediction is None else prediction
        angle = _branch(healthy, arcs[healthy - 1], psi, near)
        self._gamma_prev = near
        self._inc = self._ref_inc
        return self._enter_single(
            healthy, angle,
            f'{_NAMES[faulty]} disagrees with {_NAMES[healthy - 1]} {head}; {why}',
            disagreement)

    def _update_single(self, geometry, values, arcs, problems):
        psi = geometry.psi
        healthy = self._mode
        h, f = healthy - 1, 2 - healthy
        if values[h] is None:
            return self._enter_error(f'{_NAMES[h]} {problems[h]} while {_NAMES[f]} is faulty '
                                     f'({self._fault_reason})')
        angle = _branch(healthy, arcs[h], psi, self._gamma_prev)
        self._push(angle)
        if values[f] is None:
            disagreement = math.inf
            self._recover = 0
        else:
            disagreement = abs(_branch(f + 1, arcs[f], psi, angle) - angle)
            agrees = (disagreement <= 0.5 * self._threshold
                      and self._comparable(geometry, angle, values))
            self._recover = self._recover + 1 if agrees else 0
        if self._recover >= self._recover_samples:
            self._mode = self._BOTH
            self._recover = 0
            self._suspect = 0
            return FusionResult(
                angle, disagreement, True, True, _NAMES[h], 'OK',
                f'{_NAMES[f]} recovered: within {0.5 * self._threshold:g} rad of {_NAMES[h]} '
                f'for {self._recover_samples} samples')
        return FusionResult(angle, disagreement, healthy == 1, healthy == 2, _NAMES[h], 'WARN',
                            f'{self._fault_reason}; angle from {_NAMES[h]} alone')

    def _update_error(self, geometry, values, arcs):
        if values[0] is None or values[1] is None:
            self._recover = 0
            return FusionResult(None, math.inf, False, False, 'none', 'ERROR',
                                self._fault_reason)
        gamma, source, disagreement = self._rule(geometry.psi, values, arcs)
        agrees = (disagreement <= 0.5 * self._threshold
                  and self._comparable(geometry, gamma, values))
        self._recover = self._recover + 1 if agrees else 0
        if self._recover >= self._recover_samples:
            self._mode = self._BOTH
            self._recover = 0
            self._push(gamma)
            return FusionResult(
                gamma, disagreement, True, True, _NAMES[source], 'OK',
                f'recovered: rho_1 and rho_2 within {0.5 * self._threshold:g} rad for '
                f'{self._recover_samples} samples')
        return FusionResult(None, disagreement, False, False, 'none', 'ERROR',
                            self._fault_reason)


MIN_MOMENT_ARM = 1e-3
"""m/rad: below it one actuator's rate says nothing about gamma_dot (fused_velocity)."""


def fused_velocity(result, j_1, j_2, rho_1_dot, rho_2_dot, difference,
                   method=DEFAULT_VELOCITY_METHOD):
    """
    Return the joint velocity (rad/s) the fusion publishes for one sample.

    'length_rates' (default): the least-squares solution of eq. (5) from both measured rates
    (m/s) when both length sensors are healthy; with one healthy sensor its rate alone,
    rho_dot_i / j_i, unless |j_i| <= MIN_MOMENT_ARM; otherwise, and for the method
    'filtered_difference', the filtered difference ``difference`` (rad/s).  result is the
    sample's FusionResult (gamma not None), j_i in m/rad from eq. (7).
    """
    if method == 'filtered_difference':
        return difference
    if result.healthy_1 and result.healthy_2:
        return velocity_from_length_rates(j_1, j_2, rho_1_dot, rho_2_dot)
    if result.healthy_1 and abs(j_1) > MIN_MOMENT_ARM:
        value = rho_1_dot / j_1
    elif result.healthy_2 and abs(j_2) > MIN_MOMENT_ARM:
        value = rho_2_dot / j_2
    else:
        return difference
    if not math.isfinite(value):
        raise SensingInputError(f'the length rates ({rho_1_dot!r}, {rho_2_dot!r}) m/s give '
                                'no finite joint velocity')
    return value
