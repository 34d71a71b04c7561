"""
Closed-loop force dynamics of one hydraulic actuator, for the simulated plant.

The paper treats each force-controlled actuator as a voltage-to-force transducer whose
closed-loop bandwidth falls from about 100 Hz at 20 N to about 50 Hz at 510 N (section 2).
Two models reproduce that, both **[estimate]** (physics.md, "Hydraulic actuator force loop"):

- ``ValveChamberForceLoop``: a Merritt-type servo-valve and load-pressure model with an inner
  proportional force loop and a load-flow (piston-velocity) feedforward (the physical default);
- ``RateLimitedForceLoop``: a first-order lag, a force-rate limit and a clamp (cheaper).

Both share ``step(force_command, piston_velocity, dt) -> force``, ``reset()`` and ``force``,
and ``hold(piston_velocity, dt) -> force``: the valves centred, the safe state of a
valve-controlled actuator (see "Valves centred" below).  ``advance(force_command,
piston_velocity, dt, centred)`` is either of them without the input checks, for the plant,
which checks its inputs once per period and calls it in every substep.
Sign convention: a positive force extends the actuator and a positive piston velocity is
rho_dot_i, so that the joint torque is tau = J^T f (eq. 6).

Valves centred (the safe state) **[estimate]**, from the same Merritt equations with the spool
at null: no valve flow (Q_L = 0), so (V_t / (4 beta_e)) P_L' = -C_tp P_L - A x_p'.  In force
terms F' = -k x_p' - F / tau_L with

- k = 4 beta_e A^2 / V_t = 3.2e5 N/m, the stiffness of the trapped oil column;
- tau_L = V_t / (4 beta_e C_tp) = 1.25 s, the time in which leakage relaxes a held force;
- creep speed under a held force F: x_p' = -C_tp F / A^2 = 2.5e-6 m/s per N (1 / c with
  c = A^2 / C_tp = 4e5 N s/m).

This is a spring k in series with a damper c (a Maxwell element): the piston is locked on its
oil column against fast motion and creeps under a sustained load, at 2.5 um/s per newton.  Zero
force is the opposite: a force loop holding 0 N lets the piston move freely.  With the default
geometry (|j_i| = 0.0406 m at gamma = 45 deg) the two held actuators give the joint a stiffness
k (j_1^2 + j_2^2) = 1057 N m/rad (about 6 Hz with I = 0.71 kg m^2) and a creep of
1 / (c (j_1^2 + j_2^2)) = 0.76 mrad/s per N m of sustained load torque; the leakage is the only
damping of the held joint apart from its friction.  A joint caught moving at gamma' swings on
past the hold point by about gamma' sqrt(I / k_joint) (10 mrad at 0.4 rad/s), then springs
back: it comes to rest I gamma' / (c (j_1^2 + j_2^2)) (0.2 mrad) from where the hold began,
the leakage flow that stopping it took.

``measure_bandwidth`` finds the -3 dB frequency of a loop with the piston blocked; it is a
design and test helper, not a per-sample path.
"""

import math

from dualjoint_ros.core.errors import ConfigurationError
from dualjoint_ros.core.validation import (
    at_least,
    finite_number,
    integer_at_least,
    positive_number,
)

__all__ = [
    'FORCE_MODELS',
    'HydraulicsError',
    'RateLimitedForceLoop',
    'ValveChamberForceLoop',
    'make_force_loop',
    'measure_bandwidth',
    'measure_gain',
]

FORCE_MODELS = ('valve_chamber', 'rate_limited')

_HALF_POWER = 1.0 / math.sqrt(2.0)


class HydraulicsError(ConfigurationError):
    """A force-loop parameter or input violates its constraint."""


def _check_step_inputs(force_command, piston_velocity, dt):
    """Validate the arguments of a step() call and return them as floats."""
    if (type(force_command) is float and type(piston_velocity) is float and type(dt) is float
            and math.isfinite(force_command) and math.isfinite(piston_velocity)
            and math.isfinite(dt) and dt >= 0.0):
        return force_command, piston_velocity, dt  # the usual case, checked fast
    force_command = finite_number('force_command', force_command, HydraulicsError)
    piston_velocity = finite_number('piston_velocity', piston_velocity, HydraulicsError)
    dt = at_least('dt', dt, 0.0, HydraulicsError, ' s')
    return force_command, piston_velocity, dt


class _ForceLoop:
    """
    The checked calls shared by both force loops; each loop supplies ``advance`` and ``force``.

    ``step`` is force control, ``hold`` is the valves centred (each loop's docstring says what
    that means for its model); both validate their inputs, then call ``advance``.
    """

    def step(self, force_command, piston_velocity, dt):
        """
        Advance by dt s with the command (N) and piston velocity x_p' (m/s) held constant.

        Returns the force (N) at the end of the step; dt = 0 returns the current force.
        """
        force_command, piston_velocity, dt = _check_step_inputs(
            force_command, piston_velocity, dt)
        if dt == 0.0:
            self._leave_hold()
            return self.force
        return self.advance(force_command, piston_velocity, dt, False)

    def hold(self, piston_velocity, dt):
        """
        Advance by dt s with the valves centred and the piston velocity x_p' (m/s) held.

        Returns the force (N) at the end of the hold; dt = 0 returns the current force.
        """
        _, piston_velocity, dt = _check_step_inputs(0.0, piston_velocity, dt)
        if dt == 0.0:
            self.valves_centred = True
            return self.force
        return self.advance(0.0, piston_velocity, dt, True)

    def _leave_hold(self):
        """Return to force control; a loop whose state must carry over the hold overrides it."""
        self.valves_centred = False


class ValveChamberForceLoop(_ForceLoop):
    """
    Merritt-type force loop of one actuator (physical model, **[estimate]**).

    Equations (physics.md; Merritt 1967, Jelali and Kroll 2003):

    - spool: tau_v x_v' = sat(u) - x_v, tau_v = 1 / (2 pi 250 Hz), u normalised to [-1, 1];
    - valve flow: Q_L = Q_max x_v sqrt((P_s - sgn(x_v) P_L) / P_s), argument guarded >= 0;
    - load pressure: (V_t / (4 beta_e)) P_L' = Q_L - C_tp P_L - A x_p';
    - inner force loop: u = K_p (F_desired - F) + c_v A x_p' / Q_max, F = A P_L.

    The second term of the force loop is the usual load-flow (velocity) feedforward of a
    hydraulic force controller **[estimate]**: it opens the valve for the flow the moving piston
    displaces, so that the actuator behaves as the force source the paper describes.  With
    c_v = 1 (``velocity_compensation``) it cancels the motion-induced force error at zero load
    pressure; with c_v = 0 the loop leaves a force error of about A x_p' / (Q_max K_p) = 683 N
    per m/s of piston speed.  Away from zero load the valve's flow gain
    sqrt((P_s -/+ P_L) / P_s) departs from 1 and the cancellation is partial: at 0.05 m/s the
    steady error is 2.3 N instead of 36 N at 100 N, 13 N instead of 46 N at 400 N.  When the
    spool goes negative at high load (piston pushed in), the drop P_s + P_L to the return passes
    more than A |x_p'|: 510 N commanded at -0.3 m/s settles at 467 N.
    A blocked piston (the bandwidth test) does not see the term.

    All values are **[estimate]**s and constructor parameters: beta_e = 0.2 GPa,
    V_t = 1e-4 m^3, A = 2e-4 m^2, P_s = 4 MPa (stall force 800 N), Q_max = 6.1e-5 m^3/s,
    K_p = 4.8e-3 1/N.  The leakage C_tp = 1e-13 m^3/(s Pa) **[estimate]** is small: it moves
    the hydraulic pole to -0.8 rad/s and leaves a static force error of about 0.2 % of F.

    Force saturation at +/- force_limit (default 510 N): the command is clamped, and an ideal
    relief valve clamps |P_L| <= min(P_s, force_limit / A), so |F| never exceeds the limit.

    ``hold`` centres the valve: the spool is driven to null (the same 250 Hz lag towards
    u = 0, the force loop off), so the valve passes no flow and the piston is held by the oil
    column (stiffness ``hold_stiffness`` = 4 beta_e A^2 / V_t), creeping by the leakage at
    C_tp F / A^2 (``hold_creep_rate``).  The relief-valve clamp still bounds |P_L|.  The next
    ``step`` resumes force control from that state.

    Integration: classical Runge-Kutta (RK4) on (x_v, P_L), with the command and the piston
    velocity held over the call and internal substeps of at most ``max_substep`` (default
    5e-4 s, the plant's own substep, so one RK4 step per plant substep: 1.3 substeps per
    spool time constant; the closed loop's poles near 860 rad/s give h |s| < 0.45, well
    inside RK4's stability region).  Against an independent ODE solution (scipy, rtol 1e-10)
    of steps of up to 400 N, moving pistons included, the force is off by at most 0.15 N
    (0.04 N with 2.5e-4 s substeps; Heun's method at 1e-4 s, used before: 0.10 N, at 2e-4 s:
    0.46 N).  The blocked-piston bandwidths are those of 2.5e-5 s substeps to 0.01 Hz (98.86 /
    78.94 / 50.20 Hz at 20 / 300 / 510 N, driven in 1e-4 s steps).
    """

    def __init__(self, bulk_modulus=2.0e8, total_volume=1.0e-4, piston_area=2.0e-4,
                 supply_pressure=4.0e6, max_flow=6.1e-5, force_gain=4.8e-3, leakage=1.0e-13,
                 spool_bandwidth_hz=250.0, force_limit=510.0, max_substep=5.0e-4,
                 velocity_compensation=1.0):
        """Validate the parameters (SI units) and start from rest: x_v = 0, P_L = 0."""
        self.bulk_modulus = positive_number('bulk_modulus', bulk_modulus, HydraulicsError)
        self.total_volume = positive_number('total_volume', total_volume, HydraulicsError)
        self.piston_area = positive_number('piston_area', piston_area, HydraulicsError)
        self.supply_pressure = positive_number('supply_pressure', supply_pressure, HydraulicsError)
        self.max_flow = positive_number('max_flow', max_flow, HydraulicsError)
        self.force_gain = positive_number('force_gain', force_gain, HydraulicsError)
        self.leakage = at_least('leakage', leakage, 0.0, HydraulicsError, ' m^3/(s Pa)')
        self.spool_bandwidth_hz = positive_number(
            'spool_bandwidth_hz', spool_bandwidth_hz, HydraulicsError)
        self.force_limit = positive_number('force_limit', force_limit, HydraulicsError)
        self.max_substep = positive_number('max_substep', max_substep, HydraulicsError)
        self.velocity_compensation = finite_number(
            'velocity_compensation', velocity_compensation, HydraulicsError)
        self.spool_time_constant = 1.0 / (2.0 * math.pi * self.spool_bandwidth_hz)
        if self.max_substep > self.spool_time_constant:
            raise HydraulicsError(
                f'max_substep must be <= the spool time constant '
                f'{self.spool_time_constant:.3g} s for a stable integration, '
                f'got {max_substep!r}')
        self._capacitance_gain = 4.0 * self.bulk_modulus / self.total_volume
        self._flow_feedforward = self.velocity_compensation / self.max_flow
        self._pressure_limit = min(self.supply_pressure, self.force_limit / self.piston_area)
        self._spool = 0.0
        self._pressure = 0.0
        self.valves_centred = False

    @property
    def force(self):
        """Return the piston force F = A P_L (N)."""
        return self.piston_area * self._pressure

    @property
    def hold_stiffness(self):
        """Return 4 beta_e A^2 / V_t (N/m): the piston's stiffness with the valves centred."""
        return self._capacitance_gain * self.piston_area * self.piston_area

    @property
    def hold_creep_rate(self):
        """Return C_tp / A^2 (m/s per N): the piston's creep speed per held newton."""
        return self.leakage / (self.piston_area * self.piston_area)

    @property
    def spool_position(self):
        """Return the normalised spool position x_v in [-1, 1]."""
        return self._spool

    @property
    def load_pressure(self):
        """Return the load pressure P_L (Pa)."""
        return self._pressure

    @property
    def stall_force(self):
        """Return P_s A (N), the force at which the valve flow vanishes."""
        return self.supply_pressure * self.piston_area

    def max_force_rate(self, force=0.0):
        """Return the blocked-piston force-rate limit (4 beta_e A / V_t) Q_max sqrt(1-|F|/F_s)."""
        force = finite_number('force', force, HydraulicsError)
        ratio = max(1.0 - abs(force) / self.stall_force, 0.0)
        return self._capacitance_gain * self.piston_area * self.max_flow * math.sqrt(ratio)

    def reset(self):
        """Return to rest: spool centred, zero load pressure, force control."""
        self._spool = 0.0
        self._pressure = 0.0
        self.valves_centred = False

    def advance(self, force_command, piston_velocity, dt, centred):
        """
        ``step`` (or ``hold`` if centred) without the input checks; return the force (N).

        For a caller that checked its inputs once for many calls (the plant, once per
        substep): force_command and piston_velocity finite floats, dt > 0 s, centred a bool.
        Integrates (x_v, P_L) over dt by classical Runge-Kutta (RK4) substeps of at most
        max_substep: the right-hand side (class docstring) at the state, twice at the half
        step and once at the full step, weighted 1, 2, 2, 1; then the relief-valve clamp.  The
        right-hand side is written once, in the loop over the four stages; the parameters are
        read once per call.
        """
        self.valves_centred = centred
        limit = self.force_limit
        command = limit if force_command > limit else max(force_command, -limit)
        count = max(int(math.ceil(dt / self.max_substep - 1e-9)), 1)
        h = dt / count
        area = self.piston_area
        displacement_flow = area * piston_velocity
        supply, max_flow, leakage = self.supply_pressure, self.max_flow, self.leakage
        capacitance, tau_v = self._capacitance_gain, self.spool_time_constant
        gain, pressure_limit = self.force_gain, self._pressure_limit
        feedforward = self._flow_feedforward * displacement_flow
        # RK4's stages: the weight of the rate found at each, and where the next is taken
        stages = ((h / 6.0, 0.5 * h), (h / 3.0, 0.5 * h), (h / 3.0, h), (h / 6.0, 0.0))
        sqrt = math.sqrt
        spool, pressure = self._spool, self._pressure
        for _ in range(count):
            start_spool, start_pressure = spool, pressure
            spool_step = pressure_step = 0.0
            for weight, reach in stages:
                if centred:  # valves centred: the spool is driven to null, force loop off
                    u = 0.0
                else:
                    u = gain * (command - area * pressure) + feedforward
                    if u > 1.0:
                        u = 1.0
                    elif u < -1.0:
                        u = -1.0
                if spool >= 0.0:
                    arg = (supply - pressure) / supply
                else:
                    arg = (supply + pressure) / supply
                flow = max_flow * spool * sqrt(arg) if arg > 0.0 else 0.0
                spool_rate = (u - spool) / tau_v
                pressure_rate = capacitance * (flow - leakage * pressure - displacement_flow)
                spool_step += weight * spool_rate
                pressure_step += weight * pressure_rate
                spool = start_spool + reach * spool_rate
                pressure = start_pressure + reach * pressure_rate
            spool = start_spool + spool_step
            pressure = start_pressure + pressure_step
            if pressure > pressure_limit:
                pressure = pressure_limit
            elif pressure < -pressure_limit:
                pressure = -pressure_limit
        self._spool = spool
        self._pressure = pressure
        return area * pressure


class RateLimitedForceLoop(_ForceLoop):
    """
    Cheaper force loop **[estimate]**: 100 Hz first-order lag, rate limit R, then a clamp.

    The command is clamped to +/- force_limit, passed through a first-order lag (exact
    exponential discretisation per substep), then through a force-rate limit R (default
    9.3e4 N/s) and finally clamped at +/- force_limit (default 510 N).  Bandwidth with the
    piston blocked (physics.md): 100 Hz up to about 200 N, then about 1.73 R / F_0 rad/s,
    i.e. 80 Hz at 300 N and 50 Hz at 510 N.  In ``step`` the piston velocity is validated but
    does not enter: this model is an ideal force source with limited bandwidth and slew rate.

    ``hold`` (valves centred) gives the stiff, leaky hold of the physical model at null: a
    spring of stiffness ``hold_stiffness`` k (default 3.2e5 N/m = 4 beta_e A^2 / V_t with the
    valve-chamber defaults) on the piston position about the position where the hold began,
    whose anchor creeps under the held force at ``hold_creep_rate`` (default 2.5e-6 m/s per N =
    C_tp / A^2), i.e. F' = -k x_p' - k c_r F: the same equation as ``ValveChamberForceLoop``
    at null, integrated exactly over each substep.  The force is continuous at the start of
    the hold (the oil column is trapped at the force it had), so "about the position where the
    hold began" is up to the offset F_0 / k.  The creep is a damper in series with the spring,
    not in parallel: that is what the Merritt equations give at null, and a parallel damper
    would be damping the physical model does not have.  The force is clamped at +/-
    force_limit (the relief valve).  The next ``step`` resumes force control from the held
    force (the lag starts there, no jump).
    """

    def __init__(self, bandwidth_hz=100.0, rate_limit=9.3e4, force_limit=510.0,
                 max_substep=1.0e-4, hold_stiffness=3.2e5, hold_creep_rate=2.5e-6):
        """Validate the parameters (Hz, N/s, N, s, N/m, m/(s N)) and start at zero force."""
        self.bandwidth_hz = positive_number('bandwidth_hz', bandwidth_hz, HydraulicsError)
        self.rate_limit = positive_number('rate_limit', rate_limit, HydraulicsError)
        self.force_limit = positive_number('force_limit', force_limit, HydraulicsError)
        self.max_substep = positive_number('max_substep', max_substep, HydraulicsError)
        self.hold_stiffness = positive_number('hold_stiffness', hold_stiffness, HydraulicsError)
        self.hold_creep_rate = at_least('hold_creep_rate', hold_creep_rate, 0.0,
                                        HydraulicsError, ' m/(s N)')
        self.time_constant = 1.0 / (2.0 * math.pi * self.bandwidth_hz)
        self._lagged = 0.0
        self._force = 0.0
        self._alpha_h = -1.0
        self._alpha = 0.0
        self.valves_centred = False

    @property
    def force(self):
        """Return the output force (N)."""
        return self._force

    def reset(self):
        """Return to zero force, force control."""
        self._lagged = 0.0
        self._force = 0.0
        self.valves_centred = False

    def advance(self, force_command, piston_velocity, dt, centred):
        """
        ``step`` (or ``hold`` if centred) without the input checks; return the force (N).

        For a caller that checked its inputs once for many calls (the plant, once per period):
        force_command and piston_velocity finite floats, dt > 0 s, centred a bool.
        """
        limit = self.force_limit
        if centred:
            self.valves_centred = True
            stiffness = self.hold_stiffness
            relax = stiffness * self.hold_creep_rate  # 1 / tau_L
            force = self._force
            if relax > 0.0:
                decay = math.exp(-relax * dt)
                force = force * decay - piston_velocity / self.hold_creep_rate * (1.0 - decay)
            else:
                force -= stiffness * piston_velocity * dt
            force = limit if force > limit else max(force, -limit)
            self._force = force
            self._lagged = force
            return force
        self._leave_hold()
        command = limit if force_command > limit else max(force_command, -limit)
        count = max(int(math.ceil(dt / self.max_substep - 1e-9)), 1)
        h = dt / count
        if h != self._alpha_h:
            self._alpha_h = h
            self._alpha = -math.expm1(-h / self.time_constant)
        alpha = self._alpha
        max_change = self.rate_limit * h
        lagged, force = self._lagged, self._force
        for _ in range(count):
            lagged += alpha * (command - lagged)
            change = lagged - force
            if change > max_change:
                change = max_change
            elif change < -max_change:
                change = -max_change
            force += change
            if force > limit:
                force = limit
            elif force < -limit:
                force = -limit
        self._lagged, self._force = lagged, force
        return force

    def _leave_hold(self):
        """Leave a hold: force control resumes from the held force (the lag starts there)."""
        if self.valves_centred:
            self.valves_centred = False
            self._lagged = self._force


def make_force_loop(model='valve_chamber', **kwargs):
    """Build the force loop named ``model`` (one of FORCE_MODELS) with keyword parameters."""
    if model == 'valve_chamber':
        return ValveChamberForceLoop(**kwargs)
    if model == 'rate_limited':
        return RateLimitedForceLoop(**kwargs)
    raise HydraulicsError(f'force model must be one of {FORCE_MODELS}, got {model!r}')


def measure_gain(loop_factory, amplitude, frequency_hz, dt=1.0e-4, settle_periods=3,
                 measure_periods=4):
    """
    Return |fundamental of F| / amplitude for F_desired = amplitude sin(2 pi f t), piston blocked.

    ``loop_factory()`` must return a fresh loop at rest.  The step is shortened so that a
    period is an integer number of steps; the command is held over each step at its mid-step
    value; the fundamental is the projection of the output on sin and cos over
    ``measure_periods`` whole periods after ``settle_periods`` periods of transient.
    """
    import numpy as np  # design helper only: the per-sample models stay numpy-free

    amplitude = positive_number('amplitude', amplitude, HydraulicsError)
    frequency_hz = positive_number('frequency_hz', frequency_hz, HydraulicsError)
    dt = positive_number('dt', dt, HydraulicsError)
    integer_at_least('settle_periods', settle_periods, 0, HydraulicsError)
    integer_at_least('measure_periods', measure_periods, 1, HydraulicsError)
    period = 1.0 / frequency_hz
    per_period = max(int(round(period / dt)), 8)
    h = period / per_period
    omega = 2.0 * math.pi * frequency_hz
    loop = loop_factory()
    step = loop.step
    settle = settle_periods * per_period
    total = settle + measure_periods * per_period
    output = np.empty(total - settle)
    for index in range(total):
        force = step(amplitude * math.sin(omega * (index + 0.5) * h), 0.0, h)
        if index >= settle:
            output[index - settle] = force
    phase = omega * h * np.arange(settle + 1, total + 1)
    in_phase = 2.0 * np.mean(output * np.sin(phase))
    quadrature = 2.0 * np.mean(output * np.cos(phase))
    return math.hypot(in_phase, quadrature) / amplitude


def measure_bandwidth(loop_factory, amplitude, dt=1.0e-4, f_min=10.0, f_max=400.0,
                      ratio=1.25, tol_hz=0.2, settle_periods=3, measure_periods=4):
    """
    Return the -3 dB frequency (Hz) of a force loop at a command amplitude (N), piston blocked.

    The gain (``measure_gain``) is evaluated on a geometric grid from ``f_min`` with the given
    ``ratio`` until it first falls below 1/sqrt(2); the crossing is then bisected to
    ``tol_hz``.  Raises HydraulicsError if the gain is already below 1/sqrt(2) at f_min or
    never falls below it up to f_max.
    """
    f_min = positive_number('f_min', f_min, HydraulicsError)
    f_max = positive_number('f_max', f_max, HydraulicsError)
    ratio = positive_number('ratio', ratio, HydraulicsError)
    tol_hz = positive_number('tol_hz', tol_hz, HydraulicsError)
    if f_max <= f_min:
        raise HydraulicsError(f'f_max must be > f_min = {f_min!r}, got {f_max!r}')
    if ratio <= 1.0:
        raise HydraulicsError(f'ratio must be > 1, got {ratio!r}')

    def below(frequency):
        gain = measure_gain(loop_factory, amplitude, frequency, dt, settle_periods,
                            measure_periods)
        return gain < _HALF_POWER

    if below(f_min):
        raise HydraulicsError(f'f_min = {f_min!r} Hz is already above the -3 dB frequency')
    low = f_min
    high = min(f_min * ratio, f_max)
    while not below(high):
        if high >= f_max:
            raise HydraulicsError(f'no -3 dB crossing below f_max = {f_max!r} Hz')
        low, high = high, min(high * ratio, f_max)
    while high - low > tol_hz:
        middle = 0.5 * (low + high)
        if below(middle):
            high = middle
        else:
            low = middle
    return 0.5 * (low + high)
