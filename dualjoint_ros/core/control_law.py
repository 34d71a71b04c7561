"""
Per-sample joint control laws (eqs. 12-17, 22): PD, PID, H-infinity lead and mixsyn.

PD, robust-servomechanism PID, H-infinity lead, and the synthesized mixed-sensitivity
H-infinity controller (``mixsyn``, designed in ``synthesis``, run here as a state-space
difference equation).  Plain scalar Python with no numpy or python-control, so a node loads
it quickly and its step costs microseconds.  ``JointController`` holds the active law, turns
one sample of reference and measurement into a saturated torque, and can be reconfigured live
without bumps.  The transfer functions of the same designs are in ``control_design``.  The
mixsyn design needs numpy, python-control and slycot: ``synthesis`` (and the law,
``state_space_law``) are imported only when that law is selected, and the design is made only
when its settings change, never per sample.
"""

from dataclasses import dataclass
import functools
import math

from dualjoint_ros.core.errors import ConfigurationError
from dualjoint_ros.core.validation import positive_number

__all__ = [
    'AppliedTorqueMonitor',
    'CONTROLLER_TYPES',
    'ControlOutput',
    'ControllerConfigError',
    'DEFAULT_OMEGA_A',
    'DEFAULT_PD_POLE',
    'DEFAULT_PID_POLE',
    'DT_REL_TOLERANCE',
    'JointController',
    'LEAD_STATE_TORQUE_MULTIPLE',
    'MIXSYN_DEFAULTS',
    'MIXSYN_PARAMETERS',
    'clamp',
    'hinf_lead_parameters',
    'mixsyn_settings',
    'pd_gains',
    'pid_gains',
]

CONTROLLER_TYPES = ('pd', 'pid', 'hinf', 'mixsyn')

# PID poles at -5 rad/s (triple): with a 50 Hz first-order actuator lag the loop has gain
# margin -18.9 dB and phase margin 68.4 deg, the paper's "about -18 dB, 70 deg" (physics.md);
# gain crossover 15.3 rad/s.
DEFAULT_PID_POLE = 5.0
# PD double pole **[estimate]**: the paper gives no PD gains.  At p = 7.5 rad/s the PD loop
# crosses over at 2.058 p = 15.4 rad/s, the same bandwidth as the PID (15.3) and the lead (15.0),
# so Figure 4 compares the three designs at a common crossover.
DEFAULT_PD_POLE = 7.5
# H-infinity design frequency omega_a (rad/s) **[paper]**.
DEFAULT_OMEGA_A = 15.0

# The lead's filter-state term may contribute at most this multiple of torque_limit.  At a
# steady error that just saturates the lead's DC gain the state term is 8 torque_limit (the
# lead's high- to low-frequency gain ratio is 9), so with 9 the clamp acts only after errors
# 1.125 times larger than that; in the tracking range it is inactive.
LEAD_STATE_TORQUE_MULTIPLE = 9.0

# Weights of the mixsyn design (see synthesis.design_weights for the reasons), all
# **[estimate]**: setting -> (default, low, high, unit, description).  The node's mixsyn.*
# parameters are made from this table, so their ranges are the ones the core accepts.
MIXSYN_PARAMETERS = {
    'mixsyn_bandwidth': (
        10.0, 1.0, 50.0, 'rad/s', 'W1 corner omega_b: abs(S) is asked below 1 under it (the loop '
        'crosses over near 1.7 omega_b)'),
    'mixsyn_peak_sensitivity': (
        2.0, 1.1, 10.0, '', 'W1 high-frequency level 1/M: bound M on the peak abs(S)'),
    'mixsyn_dc_sensitivity': (
        1e-3, 1e-5, 0.1, '', 'W1 low-frequency level A: its pole at -A omega_b becomes the '
        'integrator after synthesis'),
    'mixsyn_effort_weight': (
        1e-3, 1e-6, 0.1, 'rad/(N m)', 'W2: weight on the torque K S'),
    'mixsyn_disturbance_weight': (
        0.3, 1e-3, 1.0, '', 'Input torque disturbance weight, times I_hat omega_b^2: forces '
        'integral action (W1 S G)'),
    'mixsyn_actuator_hz': (
        50.0, 10.0, 1000.0, 'Hz', 'Nominal actuator force lag of the design plant (50 Hz: '
        'large amplitude [paper])'),
    'mixsyn_uncertainty_corner_hz': (
        20.0, 1.0, 200.0, 'Hz', 'W3 corner: the multiplicative uncertainty rises from here '
        '(actuator roll-off), 10-fold by 10 times it'),
    'mixsyn_inertia_ratio_min': (
        0.36 / 0.71, 0.01, 1.0, '', "Lightest load covered by W3, I/I_hat (the paper's "
        'I = 0.36, I_hat = 0.71)'),
    'mixsyn_inertia_ratio_max': (
        0.71 / 0.2, 1.0, 100.0, '', "Heaviest load covered by W3, I/I_hat (the paper's "
        'I = 0.71, I_hat = 0.2)'),
}
MIXSYN_DEFAULTS = {name: spec[0] for name, spec in MIXSYN_PARAMETERS.items()}

# Coefficients are recomputed when dt differs from the design sample period by more than this.
DT_REL_TOLERANCE = 0.01


class ControllerConfigError(ConfigurationError):
    """A controller setting or design parameter is outside its allowed values."""


@dataclass(frozen=True, slots=True)
class ControlOutput:
    """One controller sample: saturated torque (N m), error gamma_des - gamma (rad), saturated."""

    torque: float
    error: float
    saturated: bool


# ---------------------------------------------------------------------------------------------
# Validation helpers


def require_positive(name, value, unit=''):
    """Return value as float if it is a finite number > 0, else raise ControllerConfigError."""
    return positive_number(name, value, ControllerConfigError, unit)


def _controller_type(value):
    """Return value if it is one of CONTROLLER_TYPES, else raise ControllerConfigError."""
    if value not in CONTROLLER_TYPES:
        raise ControllerConfigError(
            f'controller_type must be one of {CONTROLLER_TYPES}, got {value!r}')
    return value


def _flag(value):
    """Return value if it is a bool, else raise ControllerConfigError."""
    if not isinstance(value, bool):
        raise ControllerConfigError(
            f'acceleration_feedforward must be True or False, got {value!r}')
    return value


def _mixsyn_setting(name, value):
    """Return value as float if it is within MIXSYN_PARAMETERS[name]'s range, else raise."""
    _, low, high, unit, _ = MIXSYN_PARAMETERS[name]
    unit = f' {unit}' if unit else ''
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not (
            low <= value <= high):
        raise ControllerConfigError(
            f'{name} must be a number in [{low:g}, {high:g}]{unit}, got {value!r}')
    return float(value)


def mixsyn_settings(given):
    """
    Return all mixsyn_* settings: those given (validated, ControllerConfigError), else defaults.

    Unknown names are refused.
    """
    unknown = [name for name in given if name not in MIXSYN_PARAMETERS]
    if unknown:
        raise ControllerConfigError(
            f'unknown mixsyn setting(s) {unknown}; allowed: {", ".join(MIXSYN_PARAMETERS)}')
    return {name: _mixsyn_setting(name, given.get(name, default))
            for name, default in MIXSYN_DEFAULTS.items()}


_SETTINGS = {
    'controller_type': _controller_type,
    'inertia_estimate': lambda v: require_positive('inertia_estimate', v, ' kg m^2'),
    'pd_pole': lambda v: require_positive('pd_pole', v, ' rad/s'),
    'pid_pole': lambda v: require_positive('pid_pole', v, ' rad/s'),
    'omega_a': lambda v: require_positive('omega_a', v, ' rad/s'),
    'acceleration_feedforward': _flag,
    'torque_limit': lambda v: require_positive('torque_limit', v, ' N m'),
    'sample_period': lambda v: require_positive('sample_period', v, ' s'),
    **{name: functools.partial(_mixsyn_setting, name) for name in MIXSYN_PARAMETERS},
}


# ---------------------------------------------------------------------------------------------
# Gains of the designs (shared with control_design)


def pd_gains(pole):
    """
    Return (K_p, K_d) = (p^2, 2 p): the PD gains that put a double closed-loop pole at -p.

    **[estimate]**: the paper's PD baseline has no published gains (physics.md).
    """
    pole = require_positive('pd_pole', pole, ' rad/s')
    return pole * pole, 2.0 * pole


def pid_gains(pole):
    """
    Return (K_p, K_d, K_i) = (3 p^2, 3 p, p^3) of eq. (17) for three closed-loop poles at -p.

    Robust servomechanism pole placement: with I = I_hat the characteristic polynomial
    s^3 + K_d s^2 + K_p s + K_i equals (s + p)^3.
    """
    pole = require_positive('pid_pole', pole, ' rad/s')
    return 3.0 * pole * pole, 3.0 * pole, pole ** 3


def hinf_lead_parameters(inertia_estimate, omega_a=DEFAULT_OMEGA_A):
    """
    Return (g_hf, g_w, a): eq. (22) written as C(s) = g_hf - g_w a / (s + a).

    g_hf = 3 I_hat omega_a^2 is the high-frequency gain, g_w = (8/3) I_hat omega_a^2 weights the
    unit-DC-gain low-pass a / (s + a) of the error, a = 3 omega_a (= b).  DC gain g_hf - g_w =
    I_hat omega_a^2 / 3.
    """
    inertia_estimate = require_positive('inertia_estimate', inertia_estimate, ' kg m^2')
    omega_a = require_positive('omega_a', omega_a, ' rad/s')
    scale = inertia_estimate * omega_a * omega_a
    return 3.0 * scale, 8.0 * scale / 3.0, 3.0 * omega_a


# ---------------------------------------------------------------------------------------------
# Per-sample controller (plain scalar Python)


def _tustin_low_pass(a, dt):
    """
    Return (alpha, beta) of the Tustin discretisation of a / (s + a) at period dt.

    w_k = alpha w_{k-1} + beta (e_k + e_{k-1}); alpha + 2 beta = 1 keeps the unit DC gain.
    """
    two_over_dt = 2.0 / dt
    denominator = two_over_dt + a
    return (two_over_dt - a) / denominator, a / denominator


class JointController:
    """
    Joint position controller with the paper's three laws, torque saturation and bumpless changes.

    PD and PID (eq. 17): tau = I_hat [ff gamma_ddot_des + K_p e + K_d e_dot] + integral with
    e = gamma_des - gamma and e_dot = gamma_dot_des - gamma_dot.  The paper prints gamma_dot_des
    in the feedforward term of eq. (17); the desired *acceleration* gamma_ddot_des is meant (it is
    the term that cancels I gamma_ddot in eq. 13), and that is what is used here.  The integral is
    stored already weighted, integral = int I_hat K_i e dt, so a live change of I_hat or K_i does
    not move the torque.  Anti-windup: conditional integration (the integral is frozen while the
    torque is saturated and the error would drive it further into saturation); the integral is
    also kept within +/- torque_limit.

    H-infinity lead (eq. 22): tau = ff I_hat gamma_ddot_des + C(z) e, ff = 1 with
    acceleration_feedforward (as in the paper's experiments), else 0.  C(s) is discretised with
    Tustin (bilinear) at the sample period: the bilinear map keeps the stable lead pole stable for
    any dt, and at 500 Hz it reproduces the lead's frequency response from crossover (15 rad/s)
    to its pole (45 rad/s) within 0.02 deg and 0.04 %, where zero-order-hold and forward-Euler
    versions are off by about 0.7 deg at crossover (ZOH also by 3.7 % in gain).  The coefficients
    of the first-order section are computed in closed form (equal to python-control's
    ``sample_system(method='bilinear')``, which the tests check) when configured, so no numpy
    runs per sample; a sample whose dt differs from sample_period by more than 1 % uses
    coefficients recomputed for that dt (one cached entry).  The state is the low-passed error
    w = a / (s + a) e (rad), clamped so that its torque term g_w |w| stays within
    LEAD_STATE_TORQUE_MULTIPLE * torque_limit: it is inactive unless the error has exceeded
    1.125 times the error that saturates the lead's DC response, and it stops a long saturated
    transient from leaving a large stale state.

    Switching laws (``configure(controller_type=...)``) is bumpless with respect to what the
    new law asks: to 'pid' the integral is set so that the new output equals the last output
    (integral clamped to +/- torque_limit); to 'hinf' the lead's state is set to its steady
    state for the last error (as if that error had been held constant), so the first torque is
    the lead's DC response plus its reaction to the change of error since the last sample; 'pd'
    has no state.  ``reset()`` clears the integral, the lead state and the last output.

    mixsyn (``synthesis``): tau = ff I_hat gamma_ddot_des + K(z) e, K the synthesized
    controller run by ``MixsynLaw`` (Tustin, anti-windup by conditional integration of its
    integrator mode).  It uses the error only (its derivative action is inside K), not the measured
    velocity.  The design is made when the law is selected or, while it is active, when
    inertia_estimate, sample_period or a mixsyn_* setting changes (cached by settings); a
    refused design (``synthesis.MixsynDesignError``) leaves the controller as it was.
    Switching to 'mixsyn' (or a new mixsyn design) is bumpless like 'pid': its stable modes
    take their steady state for the last error and its integrator makes the first output
    equal the last torque (within +/- torque_limit).
    """

    def __init__(self, controller_type='pid', inertia_estimate=0.71, pd_pole=DEFAULT_PD_POLE,
                 pid_pole=DEFAULT_PID_POLE, omega_a=DEFAULT_OMEGA_A,
                 acceleration_feedforward=True, torque_limit=40.0, sample_period=0.002,
                 **mixsyn_weights):
        """
        Validate the settings (ControllerConfigError names any bad one) and reset the state.

        mixsyn_weights: the ``mixsyn_*`` settings (MIXSYN_PARAMETERS), defaults elsewhere.
        """
        given = {
            'controller_type': controller_type,
            'inertia_estimate': inertia_estimate,
            'pd_pole': pd_pole,
            'pid_pole': pid_pole,
            'omega_a': omega_a,
            'acceleration_feedforward': acceleration_feedforward,
            'torque_limit': torque_limit,
            'sample_period': sample_period,
            **mixsyn_settings(mixsyn_weights),
        }
        self._settings = {name: _SETTINGS[name](value) for name, value in given.items()}
        self._mixsyn = self._mixsyn_law(self._settings, None)
        self._apply_settings()
        self.reset()

    # -- configuration ------------------------------------------------------------------------

    @property
    def settings(self):
        """Return a copy of the current settings (the constructor's keyword arguments)."""
        return dict(self._settings)

    @property
    def controller_type(self):
        """Return the active law: 'pd', 'pid', 'hinf' or 'mixsyn'."""
        return self._settings['controller_type']

    @property
    def integral(self):
        """Return the PID integral term int I_hat K_i e dt (N m)."""
        return self._integral

    @property
    def last_output(self):
        """Return the last ControlOutput (zero torque after construction or reset)."""
        return self._last_output

    def configure(self, **changes):
        """
        Change settings live; on any invalid setting raise ControllerConfigError, change nothing.

        A change of controller_type is bumpless as described in the class docstring.
        """
        for name in changes:
            if name not in _SETTINGS:
                raise ControllerConfigError(
                    f'unknown controller setting {name!r}; allowed: {", ".join(_SETTINGS)}')
        validated = {name: _SETTINGS[name](value) for name, value in changes.items()}
        previous_type = self._settings['controller_type']
        previous_law = self._mixsyn
        law = self._mixsyn_law({**self._settings, **validated}, previous_law)  # may refuse
        self._settings.update(validated)
        self._mixsyn = law
        self._apply_settings()
        new_type = self._settings['controller_type']
        if new_type != previous_type or (new_type == 'mixsyn' and law is not previous_law):
            self._switch_to(new_type)
        self._integral = clamp(self._integral, self._torque_limit)
        self._lead_w = clamp(self._lead_w, self._lead_w_limit)

    @staticmethod
    def _mixsyn_law(settings, current):
        """
        Return the MixsynLaw these settings need (None unless mixsyn is selected).

        current is kept when its design is the one these settings give (the design is cached
        by its settings).  Imports ``synthesis`` (numpy, python-control) on first use.
        """
        if settings['controller_type'] != 'mixsyn':
            return None
        from dualjoint_ros.core.state_space_law import MixsynLaw
        from dualjoint_ros.core.synthesis import mixsyn_design
        design = mixsyn_design(
            settings['inertia_estimate'], settings['sample_period'],
            **{name: settings[name] for name in MIXSYN_PARAMETERS})
        if current is not None and current.design is design:
            return current
        return MixsynLaw(design, settings['sample_period'])

    @property
    def mixsyn(self):
        """Return the active MixsynLaw (None unless controller_type is 'mixsyn')."""
        return self._mixsyn

    def reset(self):
        """Clear the integral, the lead state and the last output (watchdog recovery)."""
        if self._mixsyn is not None:
            self._mixsyn.reset()
        self._integral = 0.0
        self._lead_w = 0.0
        self._lead_e = 0.0
        self._last_error = 0.0
        self._last_error_dot = 0.0
        self._last_acceleration = 0.0
        self._last_output = ControlOutput(0.0, 0.0, False)

    def _apply_settings(self):
        """Derive gains and discrete coefficients from the (already validated) settings."""
        s = self._settings
        self._inertia = s['inertia_estimate']
        self._torque_limit = s['torque_limit']
        self._feedforward = 1.0 if s['acceleration_feedforward'] else 0.0
        self._pd_kp, self._pd_kd = pd_gains(s['pd_pole'])
        self._pid_kp, self._pid_kd, self._pid_ki = pid_gains(s['pid_pole'])
        self._lead_g_hf, self._lead_g_w, self._lead_a = hinf_lead_parameters(
            s['inertia_estimate'], s['omega_a'])
        self._lead_w_limit = LEAD_STATE_TORQUE_MULTIPLE * self._torque_limit / self._lead_g_w
        self._design_dt = s['sample_period']
        self._design_alpha, self._design_beta = _tustin_low_pass(self._lead_a, self._design_dt)
        self._cached_dt = None
        self._cached_alpha = self._cached_beta = 0.0

    def _feedback_pd(self, kp, kd, error, error_dot, acceleration):
        """Return I_hat [ff gamma_ddot_des + K_p e + K_d e_dot] (N m)."""
        return self._inertia * (
            self._feedforward * acceleration + kp * error + kd * error_dot)

    def _switch_to(self, new_type):
        """Initialise the new law's state from the last sample (bumpless transfer)."""
        error = self._last_error
        if new_type == 'pid':
            pd_part = self._feedback_pd(self._pid_kp, self._pid_kd, error, self._last_error_dot,
                                        self._last_acceleration)
            self._integral = self._last_output.torque - pd_part
        else:
            self._integral = 0.0
        if new_type == 'hinf':
            self._lead_w = error
            self._lead_e = error
        if new_type == 'mixsyn':
            feedforward = self._inertia * self._feedforward * self._last_acceleration
            self._mixsyn.initialise(error, self._last_output.torque - feedforward,
                                    self._design_dt, self._torque_limit)

    def lead_coefficients(self, dt):
        """Return (alpha, beta) of the Tustin low-pass used at this dt (design or cached)."""
        design_dt = self._design_dt
        if abs(dt - design_dt) <= DT_REL_TOLERANCE * design_dt:
            return self._design_alpha, self._design_beta
        cached = self._cached_dt
        if cached is None or abs(dt - cached) > DT_REL_TOLERANCE * cached:
            self._cached_alpha, self._cached_beta = _tustin_low_pass(self._lead_a, dt)
            self._cached_dt = dt
        return self._cached_alpha, self._cached_beta

    # -- per-sample law -----------------------------------------------------------------------

    def step(self, gamma_des, gamma_dot_des, gamma_ddot_des, gamma, gamma_dot, dt,
             hold_integral=False):
        """
        Return the saturated joint torque for one sample (eq. 17 or eq. 22).

        hold_integral freezes the PID integral for this sample (anti-windup while the torque
        is not applied, see AppliedTorqueMonitor).  dt == 0, dt < 0 or any non-finite input
        returns the last output and leaves the state untouched, so the controller never emits
        NaN.
        """
        if not (math.isfinite(dt) and math.isfinite(gamma_des) and math.isfinite(gamma_dot_des)
                and math.isfinite(gamma_ddot_des) and math.isfinite(gamma)
                and math.isfinite(gamma_dot)) or dt <= 0.0:
            return self._last_output
        error = float(gamma_des) - float(gamma)
        error_dot = float(gamma_dot_des) - float(gamma_dot)
        acceleration = float(gamma_ddot_des)
        dt = float(dt)
        limit = self._torque_limit
        kind = self._settings['controller_type']
        integral = self._integral
        lead_w = self._lead_w
        mixsyn_state = None
        if kind == 'mixsyn':
            law = self._mixsyn
            feedforward = self._inertia * self._feedforward * acceleration
            torque = feedforward + law.output(error, dt)
            excess = clamp(torque, limit) - torque
            mixsyn_state = law.next_state(error, excess, dt, limit, hold_integral)
            if not all(math.isfinite(x) for x in mixsyn_state):
                return self._last_output
        elif kind == 'hinf':
            alpha, beta = self.lead_coefficients(dt)
            lead_w = clamp(alpha * lead_w + beta * (error + self._lead_e), self._lead_w_limit)
            torque = (self._inertia * self._feedforward * acceleration
                      + self._lead_g_hf * error - self._lead_g_w * lead_w)
        elif kind == 'pid':
            torque = self._feedback_pd(self._pid_kp, self._pid_kd, error, error_dot,
                                       acceleration) + integral
        else:
            torque = self._feedback_pd(self._pd_kp, self._pd_kd, error, error_dot, acceleration)
        saturated = abs(torque) > limit
        if kind == 'pid' and not hold_integral and not (saturated and error * torque > 0.0):
            integral = clamp(integral + self._inertia * self._pid_ki * error * dt, limit)
        if not (math.isfinite(torque) and math.isfinite(integral) and math.isfinite(lead_w)
                and math.isfinite(error) and math.isfinite(error_dot)):
            return self._last_output
        self._integral = integral
        self._lead_w = lead_w
        if mixsyn_state is not None:
            self._mixsyn.state = mixsyn_state
        self._lead_e = error
        self._last_error = error
        self._last_error_dot = error_dot
        self._last_acceleration = acceleration
        self._last_output = ControlOutput(clamp(torque, limit), error, saturated)
        return self._last_output


class AppliedTorqueMonitor:
    """
    Tell whether the joint torque measured in joint/state follows the commanded torque.

    Anti-windup beyond the controller's own saturation: when the allocator's force limits,
    a dead allocator or a plant with centred valves keep the torque from being applied, the
    PID integral must not grow with the error that follows.  The expected torque is the
    command passed through a first-order lag at ``bandwidth_hz`` (the force loops, 50-100 Hz in
    the paper); the torque is not followed once the measurement misses it by more than
    ``tolerance`` + ``relative`` |expected| (N m) for ``hold_time`` s of consecutive samples,
    and followed again only after ``hold_time`` s of consecutive samples within it (so a
    command passing through zero, which a missing actuation also 'meets', does not release
    the integral).
    Defaults **[estimate]**: 2 N m + 30 % for 20 ms (ten samples at 500 Hz), above the 0.5 N
    force noise (about 0.02 N m of torque) and the 2-3 ms lag of the force loops in a step.
    """

    __slots__ = ('tolerance', 'relative', 'hold_time', 'following', '_bandwidth', '_expected',
                 '_streak')

    def __init__(self, tolerance=2.0, relative=0.3, hold_time=0.02, bandwidth_hz=50.0):
        """Validate the settings (N m, fraction, s, Hz); start as following."""
        self.tolerance = require_positive('anti_windup.torque_tolerance', tolerance, ' N m')
        self.relative = require_positive('relative tolerance', relative)
        self.hold_time = require_positive('hold_time', hold_time, ' s')
        self._bandwidth = 2.0 * math.pi * require_positive('bandwidth_hz', bandwidth_hz, ' Hz')
        self.reset()

    def reset(self):
        """Forget the history: expected torque zero, following."""
        self._expected = 0.0
        self.following = True
        self._streak = 0.0  # s of consecutive samples disagreeing with ``following``

    def update(self, commanded, measured, dt):
        """
        Take the torque commanded over the last dt s and the torque measured at its end.

        Returns ``following``.  dt <= 0 or a non-finite input changes nothing.
        """
        if not (dt > 0.0 and math.isfinite(dt) and math.isfinite(commanded)
                and math.isfinite(measured)):
            return self.following
        expected = self._expected
        expected += (1.0 - math.exp(-self._bandwidth * dt)) * (commanded - expected)
        self._expected = expected
        missing = abs(measured - expected) > self.tolerance + self.relative * abs(expected)
        if missing == self.following:  # this sample argues for a change of state
            self._streak += dt
            if self._streak >= self.hold_time:
                self.following = not missing
                self._streak = 0.0
        else:
            self._streak = 0.0
        return self.following


def clamp(value, limit):
    """Return value limited to [-limit, limit]."""
    return -limit if value < -limit else (limit if value > limit else value)
