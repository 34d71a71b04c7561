"""Tests of the hydraulic force-loop models and the bandwidth helper."""

import math

from hypothesis import given, settings
from hypothesis import strategies as st
import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

from dualjoint_ros.core.hydraulics import (
    FORCE_MODELS,
    HydraulicsError,
    make_force_loop,
    measure_bandwidth,
    measure_gain,
    RateLimitedForceLoop,
    ValveChamberForceLoop,
)


def _bandwidth(model, amplitude, **options):
    return measure_bandwidth(lambda: make_force_loop(model, **options), amplitude)


def _valve_rhs(loop, command, velocity, compensation):
    """Right-hand side of the Merritt model (physics.md) plus the class's load-flow feedforward."""
    tau_v = 1.0 / (2.0 * math.pi * 250.0)
    capacitance = 4.0 * 2.0e8 / 1.0e-4
    feedforward = compensation * 2.0e-4 * velocity / 6.1e-5

    def rhs(_t, state):
        spool, pressure = state
        u = min(max(4.8e-3 * (command - 2.0e-4 * pressure) + feedforward, -1.0), 1.0)
        arg = 1.0 - math.copysign(1.0, spool) * pressure / 4.0e6
        flow = 6.1e-5 * spool * math.sqrt(max(arg, 0.0))
        return [(u - spool) / tau_v,
                capacitance * (flow - loop.leakage * pressure - 2.0e-4 * velocity)]

    return rhs


def _flow_balance_force(command, velocity, compensation):
    """
    Return the steady force of the valve model at a constant piston velocity.

    It is the root of Q_max x_v sqrt(1 - sgn(x_v) P_L / P_s) = C_tp P_L + A x_p' with
    x_v = sat(K_p (F_desired - F) + c_v A x_p' / Q_max) and F = A P_L (physics.md values).
    """
    area, max_flow, gain, supply, leakage = 2.0e-4, 6.1e-5, 4.8e-3, 4.0e6, 1.0e-13

    def balance(force):
        pressure = force / area
        spool = gain * (command - force) + compensation * area * velocity / max_flow
        spool = min(max(spool, -1.0), 1.0)
        arg = 1.0 - math.copysign(1.0, spool) * pressure / supply
        return max_flow * spool * math.sqrt(arg) - leakage * pressure - area * velocity

    return brentq(balance, -510.0, 510.0, xtol=1e-12)


def _settled_force(command, velocity, compensation, seconds=0.3):
    loop = ValveChamberForceLoop(velocity_compensation=compensation)
    for _ in range(round(seconds / 1e-3)):
        loop.step(command, velocity, 1e-3)
    return loop.force


# --------------------------------------------------------------------------------------------
# Bandwidth against the paper's figures (section 2) and physics.md


@pytest.mark.parametrize(('amplitude', 'expected', 'tolerance'), [
    (20.0, 100.0, 15.0),
    (300.0, 79.0, 10.0),
    (510.0, 50.0, 10.0),
])
def test_valve_chamber_bandwidth_falls_with_amplitude_as_the_paper_says(
        amplitude, expected, tolerance):
    assert _bandwidth('valve_chamber', amplitude) == pytest.approx(expected, abs=tolerance)


@pytest.mark.parametrize(('amplitude', 'expected', 'tolerance'), [
    (20.0, 100.0, 2.0),
    (200.0, 100.0, 2.0),
    (300.0, 80.0, 6.0),
    (400.0, 63.0, 5.0),
    (510.0, 50.0, 4.0),
])
def test_rate_limited_bandwidth_matches_physics_notes(amplitude, expected, tolerance):
    assert _bandwidth('rate_limited', amplitude) == pytest.approx(expected, abs=tolerance)


def test_bandwidth_is_monotonic_in_amplitude_for_both_models():
    for model in FORCE_MODELS:
        values = [_bandwidth(model, a) for a in (20.0, 300.0, 400.0, 510.0)]
        assert values == sorted(values, reverse=True), (model, values)
        assert values[0] - values[-1] > 40.0


def test_valve_chamber_small_signal_bandwidth_matches_linearised_closed_loop():
    loop = ValveChamberForceLoop()
    capacitance = 4.0 * loop.bulk_modulus / loop.total_volume

    def closed_loop_gain(omega):
        s = 1j * omega
        plant = (loop.piston_area * capacitance * loop.max_flow
                 / ((loop.spool_time_constant * s + 1.0) * (s + capacitance * loop.leakage)))
        open_loop = loop.force_gain * plant
        return abs(open_loop / (1.0 + open_loop))

    omega = brentq(lambda w: closed_loop_gain(w) - 1.0 / math.sqrt(2.0), 50.0, 5000.0)
    expected_hz = omega / (2.0 * math.pi)
    measured = measure_bandwidth(ValveChamberForceLoop, 2.0, tol_hz=0.05)
    assert measured == pytest.approx(expected_hz, rel=0.01)
    assert expected_hz == pytest.approx(99.0, abs=1.0)


def test_rate_limited_small_signal_gain_is_the_first_order_lag():
    for frequency in (20.0, 100.0, 180.0):
        gain = measure_gain(RateLimitedForceLoop, 10.0, frequency)
        expected = 1.0 / math.hypot(1.0, frequency / 100.0)
        assert gain == pytest.approx(expected, rel=2e-3)


def test_coarse_valve_substep_changes_the_bandwidth_little():
    fine = _bandwidth('valve_chamber', 20.0)
    coarse = measure_bandwidth(lambda: ValveChamberForceLoop(max_substep=2e-4), 20.0, dt=2e-4)
    assert coarse == pytest.approx(fine, rel=0.02)


# --------------------------------------------------------------------------------------------
# Valve-chamber dynamics against an independent solver and closed forms


def _ode_forces(loop, command, velocity, compensation, times):
    reference = solve_ivp(_valve_rhs(loop, command, velocity, compensation),
                          (0.0, times[-1]), [0.0, 0.0], t_eval=times, rtol=1e-10,
                          atol=[1e-12, 1e-3], max_step=1e-5)
    return 2.0e-4 * reference.y[1]


@pytest.mark.parametrize(('command', 'velocity', 'compensation'), [
    (100.0, 0.0, 1.0),
    (400.0, 0.02, 1.0),
    (-300.0, -0.05, 1.0),
    (200.0, 0.25, 1.0),  # the feedforward drives the valve command into saturation
    (400.0, 0.02, 0.0),
    (-300.0, -0.05, 0.0),
])
def test_valve_chamber_matches_an_independent_ode_solution(command, velocity, compensation):
    loop = ValveChamberForceLoop(velocity_compensation=compensation)
    times = np.arange(1, 31) * 1e-3
    reference = _ode_forces(loop, command, velocity, compensation, times)
    simulated = np.array([loop.step(command, velocity, 1e-3) for _ in times])
    assert np.max(np.abs(simulated - reference)) < 0.3
    if velocity != 0.0:
        # The feedforward term is resolved: the other model is far outside the tolerance.
        other = _ode_forces(loop, command, velocity, 1.0 - compensation, times)
        assert np.max(np.abs(simulated - other)) > 3.0


def test_valve_chamber_static_force_error_is_the_leakage_closed_form():
    loop = ValveChamberForceLoop()
    for _ in range(200):
        loop.step(100.0, 0.0, 1e-3)

    def balance(force):
        pressure = force / loop.piston_area
        spool = loop.force_gain * (100.0 - force)
        flow = loop.max_flow * spool * math.sqrt(1.0 - pressure / loop.supply_pressure)
        return flow - loop.leakage * pressure

    expected = brentq(balance, 90.0, 100.0)
    assert loop.force == pytest.approx(expected, abs=1e-6)
    assert 99.7 < loop.force < 100.0


def test_moving_piston_leaves_the_force_error_of_the_flow_balance():
    # Without the feedforward (c_v = 0) the loop opens the valve only on a force error.
    loop = ValveChamberForceLoop(velocity_compensation=0.0)
    velocity = 0.01
    for _ in range(300):
        loop.step(0.0, velocity, 1e-3)

    def balance(force):
        pressure = force / loop.piston_area
        spool = -loop.force_gain * force  # > 0 when the force is negative
        flow = loop.max_flow * spool * math.sqrt(1.0 - pressure / loop.supply_pressure)
        return flow - loop.leakage * pressure - loop.piston_area * velocity

    expected = brentq(balance, -20.0, 0.0)
    assert loop.force == pytest.approx(expected, abs=1e-6)
    assert expected == pytest.approx(-loop.piston_area * velocity
                                     / (loop.max_flow * loop.force_gain), rel=0.01)


@pytest.mark.parametrize('compensation', [0.0, 0.5, 1.0])
@pytest.mark.parametrize(('command', 'velocity'), [
    (0.0, 0.01), (0.0, -0.05), (100.0, 0.05), (100.0, -0.05), (400.0, 0.05), (400.0, -0.05),
])
def test_moving_piston_force_is_the_flow_balance_with_feedforward(command, velocity,
                                                                   compensation):
    expected = _flow_balance_force(command, velocity, compensation)
    assert _settled_force(command, velocity, compensation) == pytest.approx(expected, abs=1e-6)


@pytest.mark.parametrize(('command', 'velocity'), [
    (0.0, 0.01), (0.0, 0.05), (0.0, -0.05), (100.0, 0.01), (100.0, 0.05), (100.0, -0.05),
])
def test_velocity_compensation_cuts_the_motion_induced_force_error_tenfold(command, velocity):
    # Motion-induced error: settled force with the piston moving minus that with it blocked.
    # Measured: 0 N commanded, c_v = 0: -6.8 N at 0.01 m/s and -/+33.4 N at +/-0.05 m/s;
    # c_v = 1: below 1e-13 N (exact cancellation at P_L = 0).  100 N commanded: -7.25,
    # -35.5, +31.6 N against -0.47, -2.29, -1.89 N, i.e. 15.5 to 16.7 times smaller.
    errors = [_settled_force(command, velocity, c_v) - _settled_force(command, 0.0, c_v)
              for c_v in (0.0, 1.0)]
    assert abs(errors[0]) > 5.0 * abs(velocity) / 0.01
    assert 10.0 * abs(errors[1]) < abs(errors[0])
    if command == 0.0:
        assert abs(errors[1]) < 1e-9


def test_velocity_compensation_leaves_only_the_spool_lag_error_under_sinusoidal_motion():
    # Linearised about P_L = 0: F(s) / x_p'(s) = A (c_v - tau_v s - 1) / D(s) with
    # D(s) = s (tau_v s + 1) / (A C) + Q_max K_p + C_tp (tau_v s + 1) / A, C = 4 beta_e / V_t.
    # c_v = 1 leaves only the spool lag, |tau_v s| / |tau_v s + 1| = 1/50 of the c_v = 0 error
    # at 5 Hz.  Measured peaks at 0.05 m/s: 33.39 N (c_v = 0) and 0.680 N (c_v = 1).
    amplitude, frequency, h = 0.05, 5.0, 1e-4
    omega = 2.0 * math.pi * frequency
    s = 1j * omega
    tau_v = 1.0 / (2.0 * math.pi * 250.0)
    capacitance = 4.0 * 2.0e8 / 1.0e-4
    area, max_flow, gain, leakage = 2.0e-4, 6.1e-5, 4.8e-3, 1.0e-13
    denominator = (s * (tau_v * s + 1.0) / (area * capacitance) + max_flow * gain
                   + leakage * (tau_v * s + 1.0) / area)
    per_period = round(1.0 / (frequency * h))
    peaks = []
    for c_v in (0.0, 1.0):
        loop = ValveChamberForceLoop(velocity_compensation=c_v)
        forces = [loop.step(0.0, amplitude * math.sin(omega * (index + 0.5) * h), h)
                  for index in range(4 * per_period)]
        peak = max(abs(f) for f in forces[2 * per_period:])
        linear = abs(area * (c_v - tau_v * s - 1.0) / denominator) * amplitude
        # c_v = 0: |F| / F_s = 4 % bends the valve's sqrt(1 - sgn(x_v) P_L / P_s) by 2 %.
        assert peak == pytest.approx(linear, rel=0.03 if c_v == 0.0 else 0.01)
        peaks.append(peak)
    assert peaks[1] * 40.0 < peaks[0]


def test_max_force_rate_closed_form():
    loop = ValveChamberForceLoop()
    assert loop.stall_force == pytest.approx(800.0)
    assert loop.max_force_rate() == pytest.approx(4 * 2e8 * 2e-4 * 6.1e-5 / 1e-4)
    assert loop.max_force_rate(600.0) == pytest.approx(loop.max_force_rate() * 0.5)
    assert loop.max_force_rate(900.0) == 0.0


def test_valve_chamber_large_step_is_slew_limited():
    loop = ValveChamberForceLoop()
    forces = [loop.step(500.0, 0.0, 1e-4) for _ in range(200)]
    rates = np.diff(forces) / 1e-4
    assert np.max(rates) <= loop.max_force_rate() * 1.001
    assert loop.spool_position == pytest.approx(
        loop.force_gain * (500.0 - loop.force), abs=0.01)


# --------------------------------------------------------------------------------------------
# Rate-limited model closed forms


def test_rate_limited_small_step_is_the_exact_lag_response():
    loop = RateLimitedForceLoop()
    tau = 1.0 / (2.0 * math.pi * 100.0)
    for index in range(1, 51):
        force = loop.step(10.0, 0.0, 2e-4)
        assert force == pytest.approx(10.0 * (1.0 - math.exp(-index * 2e-4 / tau)), rel=1e-9)


def test_rate_limited_large_step_never_exceeds_the_rate_limit():
    loop = RateLimitedForceLoop()
    forces = [0.0] + [loop.step(500.0, 0.3, 1e-4) for _ in range(300)]
    rates = np.diff(forces) / 1e-4
    assert np.max(rates) == pytest.approx(9.3e4, rel=1e-9)
    assert forces[-1] == pytest.approx(500.0, abs=1e-4)


# --------------------------------------------------------------------------------------------
# Saturation, interface and validation


@pytest.mark.parametrize(('model', 'options', 'speed'), [
    # With the feedforward the valve bleeds the displaced flow A |x_p'| up to
    # Q_max sqrt(1 + 510 N / F_s) = 7.8e-5 m^3/s, i.e. 0.39 m/s; pushing faster than that
    # drives the pressure into the relief valve.  Without it 0.3 m/s is enough.
    ('valve_chamber', {}, 0.5),
    ('valve_chamber', {'velocity_compensation': 0.0}, 0.3),
    ('rate_limited', {}, 0.3),
])
def test_force_saturates_at_the_limit_even_when_the_piston_is_pushed(model, options, speed):
    loop = make_force_loop(model, **options)
    forces = [loop.step(2000.0, -speed, 1e-3) for _ in range(100)]
    assert max(forces) <= 510.0
    assert forces[-1] == pytest.approx(510.0, abs=3.0)
    forces = [loop.step(-2000.0, speed, 1e-3) for _ in range(100)]
    assert min(forces) >= -510.0
    assert forces[-1] == pytest.approx(-510.0, abs=3.0)


def test_compensated_valve_pushed_within_its_flow_settles_below_the_limit():
    # At 0.3 m/s the feedforward opens the valve to the return, where the pressure drop
    # P_s + P_L passes more flow than A x_p': the force settles at the flow balance, 467 N.
    loop = ValveChamberForceLoop()
    forces = [loop.step(2000.0, -0.3, 1e-3) for _ in range(300)]
    expected = _flow_balance_force(510.0, -0.3, 1.0)
    assert max(forces) <= 510.0
    assert forces[-1] == pytest.approx(expected, abs=1e-6)
    assert 460.0 < expected < 475.0
    assert loop.spool_position < 0.0


@settings(max_examples=30, deadline=None)
@given(st.lists(st.tuples(st.floats(-3000.0, 3000.0), st.floats(-0.5, 0.5),
                          st.floats(0.0, 5e-3)), min_size=1, max_size=20),
       st.sampled_from(FORCE_MODELS))
def test_any_input_sequence_keeps_the_force_finite_and_bounded(inputs, model):
    loop = make_force_loop(model)
    for command, velocity, dt in inputs:
        force = loop.step(command, velocity, dt)
        assert math.isfinite(force)
        assert abs(force) <= 510.0
        assert force == loop.force


@pytest.mark.parametrize('model', FORCE_MODELS)
def test_zero_dt_returns_the_current_force_and_reset_returns_to_rest(model):
    loop = make_force_loop(model)
    force = loop.step(200.0, 0.0, 5e-3)
    assert force > 100.0
    assert loop.step(-500.0, 0.0, 0.0) == force
    loop.reset()
    assert loop.force == 0.0
    assert loop.step(0.0, 0.0, 1e-3) == 0.0


@pytest.mark.parametrize('model', FORCE_MODELS)
@pytest.mark.parametrize(('args', 'match'), [
    ((math.nan, 0.0, 1e-3), 'force_command must be finite'),
    ((0.0, math.inf, 1e-3), 'piston_velocity must be finite'),
    ((0.0, 0.0, -1e-3), r'dt must be >= 0'),
    (('1', 0.0, 1e-3), 'force_command must be a number'),
])
def test_step_rejects_bad_inputs(model, args, match):
    with pytest.raises(HydraulicsError, match=match):
        make_force_loop(model).step(*args)


@pytest.mark.parametrize(('model', 'options', 'match'), [
    ('valve_chamber', {'bulk_modulus': 0.0}, 'bulk_modulus must be > 0'),
    ('valve_chamber', {'leakage': -1e-13}, 'leakage must be >= 0'),
    ('valve_chamber', {'force_limit': math.nan}, 'force_limit must be finite'),
    ('valve_chamber', {'max_substep': 1e-3}, 'max_substep must be <= the spool time constant'),
    ('rate_limited', {'rate_limit': -1.0}, 'rate_limit must be > 0'),
    ('rate_limited', {'bandwidth_hz': True}, 'bandwidth_hz must be a number'),
])
def test_constructors_reject_bad_parameters(model, options, match):
    with pytest.raises(HydraulicsError, match=match):
        make_force_loop(model, **options)


def test_factory_names_the_model_and_the_allowed_values():
    with pytest.raises(ValueError, match=r"force model must be one of \('valve_chamber', "
                                         r"'rate_limited'\), got 'servo'"):
        make_force_loop('servo')
    assert isinstance(make_force_loop('rate_limited', force_limit=300.0), RateLimitedForceLoop)
    assert make_force_loop('valve_chamber', force_limit=300.0).force_limit == 300.0


def test_bandwidth_helper_validates_and_reports_missing_crossings():
    with pytest.raises(HydraulicsError, match='no -3 dB crossing below f_max'):
        measure_bandwidth(RateLimitedForceLoop, 20.0, f_min=10.0, f_max=50.0)
    with pytest.raises(HydraulicsError, match='already above the -3 dB frequency'):
        measure_bandwidth(RateLimitedForceLoop, 20.0, f_min=200.0)
    with pytest.raises(HydraulicsError, match='f_max must be > f_min'):
        measure_bandwidth(RateLimitedForceLoop, 20.0, f_min=50.0, f_max=20.0)
    with pytest.raises(HydraulicsError, match='measure_periods must be an integer >= 1'):
        measure_gain(RateLimitedForceLoop, 20.0, 50.0, measure_periods=0)
    with pytest.raises(HydraulicsError, match='amplitude must be > 0'):
        measure_gain(RateLimitedForceLoop, 0.0, 50.0)


# --------------------------------------------------------------------------------------------
# Valves centred: the piston held by its oil column (stiffness 4 beta_e A^2 / V_t), leaky

HOLD_STIFFNESS = 4.0 * 2.0e8 * 2.0e-4 ** 2 / 1.0e-4  # 3.2e5 N/m (physics.md values)
HOLD_CREEP = 1.0e-13 / 2.0e-4 ** 2  # C_tp / A^2 = 2.5e-6 m/s per N
LEAK_TIME = 1.0 / (HOLD_STIFFNESS * HOLD_CREEP)  # V_t / (4 beta_e C_tp) = 1.25 s


def _held(model, force=0.0, **options):
    """Return a loop of model that holds force (N): commanded there, then the valves centred."""
    loop = make_force_loop(model, **options)
    for _ in range(300):
        loop.step(force, 0.0, 1e-3)
    loop.hold(0.0, 1e-3)
    return loop


def test_hold_constants_are_the_oil_column_and_the_leakage():
    loop = ValveChamberForceLoop()
    assert loop.hold_stiffness == pytest.approx(HOLD_STIFFNESS, rel=1e-12)
    assert loop.hold_creep_rate == pytest.approx(HOLD_CREEP, rel=1e-12)
    lag = RateLimitedForceLoop()  # its defaults are the valve model's, by construction
    assert lag.hold_stiffness == pytest.approx(HOLD_STIFFNESS, rel=1e-12)
    assert lag.hold_creep_rate == pytest.approx(HOLD_CREEP, rel=1e-12)


@pytest.mark.parametrize('model', FORCE_MODELS)
def test_pushing_a_held_piston_meets_the_oil_column_stiffness(model):
    # 1 mm in 10 ms: fast against the 1.25 s leakage time, so the force is -k dx (+ 0.4 %).
    loop = _held(model)
    for _ in range(10):
        loop.hold(0.1, 1e-3)
    expected = -HOLD_STIFFNESS * 1e-3 * LEAK_TIME * (1.0 - math.exp(-0.01 / LEAK_TIME)) / 0.01
    assert loop.force == pytest.approx(expected, rel=0.01)
    assert loop.force == pytest.approx(-320.0, rel=0.01)


@pytest.mark.parametrize('model', FORCE_MODELS)
def test_a_held_force_leaks_away_with_the_leakage_time_constant(model):
    loop = _held(model, 200.0)
    start = loop.force
    assert abs(start) > 190.0
    for _ in range(1000):  # 1 s, piston still
        loop.hold(0.0, 1e-3)
    assert loop.force == pytest.approx(start * math.exp(-1.0 / LEAK_TIME), rel=0.01)


@pytest.mark.parametrize('model', FORCE_MODELS)
def test_a_piston_creeping_under_a_held_load_moves_at_the_leakage_flow(model):
    # The steady held force at a constant creep speed v is F = -v / (C_tp / A^2): the leakage
    # C_tp P_L passes exactly the flow A v the piston displaces.
    velocity = 2.5e-4  # m/s: the creep of a 100 N held load
    loop = _held(model)
    for _ in range(10000):  # 8 leakage time constants
        loop.hold(velocity, 1e-3)
    assert loop.force == pytest.approx(-velocity / HOLD_CREEP, rel=1e-3)
    assert loop.force == pytest.approx(-100.0, rel=1e-3)


def test_centred_valve_spool_goes_to_null_and_passes_no_flow():
    loop = _held('valve_chamber', 300.0)
    assert loop.valves_centred
    for _ in range(20):
        loop.hold(0.0, 1e-3)
    assert abs(loop.spool_position) < 1e-6


@pytest.mark.parametrize('model', FORCE_MODELS)
def test_force_control_resumes_from_the_held_force_without_a_jump(model):
    loop = _held(model, 150.0)
    held = loop.force
    force = loop.step(150.0, 0.0, 1e-4)
    assert not loop.valves_centred
    assert abs(force - held) < 5.0
    for _ in range(300):
        force = loop.step(-50.0, 0.0, 1e-3)
    assert force == pytest.approx(-50.0, abs=1.0)


@pytest.mark.parametrize('model', FORCE_MODELS)
def test_a_held_force_never_exceeds_the_relief_limit(model):
    loop = _held(model)
    for _ in range(100):  # 10 mm: 3200 N of oil-column force without the relief valve
        loop.hold(0.1, 1e-3)
    assert abs(loop.force) <= 510.0 + 1e-9


def test_zero_force_is_not_a_hold_the_piston_moves_freely():
    # The opposite of centred valves: a force loop holding 0 N barely resists the motion.
    free = ValveChamberForceLoop()
    held = ValveChamberForceLoop()
    for _ in range(10):
        free.step(0.0, 0.1, 1e-3)
        held.hold(0.1, 1e-3)
    assert abs(free.force) < 0.05 * abs(held.force)


def test_rate_limited_hold_parameters_are_validated():
    with pytest.raises(HydraulicsError, match='hold_stiffness must be > 0'):
        RateLimitedForceLoop(hold_stiffness=0.0)
    with pytest.raises(HydraulicsError, match='hold_creep_rate must be >= 0'):
        RateLimitedForceLoop(hold_creep_rate=-1.0)
    lag = RateLimitedForceLoop(hold_creep_rate=0.0)  # no leakage: a pure spring
    for _ in range(10):
        lag.hold(0.1, 1e-3)
    assert lag.force == pytest.approx(-320.0, rel=1e-12)
    with pytest.raises(HydraulicsError, match='piston_velocity must be finite'):
        lag.hold(math.nan, 1e-3)
