"""Tests of the controller designs (eqs. 11-22) and of the per-sample JointController."""

import math

import control
from hypothesis import given, settings
from hypothesis import strategies as st
import numpy as np
import pytest

from dualjoint_ros.core.control_design import (
    actuator_lag,
    hinf_lead_design,
    hinf_optimal_sensitivity,
    hinf_weight,
    loop_margins,
    pd_design,
    pid_design,
    plant_model,
)
from dualjoint_ros.core.control_law import (
    AppliedTorqueMonitor,
    CONTROLLER_TYPES,
    ControllerConfigError,
    ControlOutput,
    DEFAULT_OMEGA_A,
    DEFAULT_PD_POLE,
    DEFAULT_PID_POLE,
    hinf_lead_parameters,
    JointController,
    LEAD_STATE_TORQUE_MULTIPLE,
    pd_gains,
    pid_gains,
)
from dualjoint_ros.core.synthesis import mixsyn_design

I_HAT = 0.71
OMEGA = np.logspace(-3.0, 5.0, 20001)


def _response(system, omega=OMEGA):
    return np.asarray(system(1j * omega), dtype=complex).reshape(-1)


def _simulate(controller, inertia, reference, dt, steps, disturbance=0.0, switch=None):
    """
    Close the loop around an exact double integrator I gamma'' = tau + d (torque held per step).

    reference(t) -> (gamma_des, gamma_dot_des, gamma_ddot_des); switch(k, controller) is called
    before sample k.  Returns the angles and torques at the sample instants.
    """
    gamma = gamma_dot = 0.0
    angles, torques = [], []
    for k in range(steps):
        if switch is not None:
            switch(k, controller)
        r = reference(k * dt)
        out = controller.step(r[0], r[1], r[2], gamma, gamma_dot, dt)
        angles.append(gamma)
        torques.append(out.torque)
        tau = out.torque + disturbance
        gamma += gamma_dot * dt + 0.5 * tau / inertia * dt * dt
        gamma_dot += tau / inertia * dt
    return np.array(angles), np.array(torques)


# ---------------------------------------------------------------------------------------------
# Design functions


def test_plant_is_a_double_integrator_with_the_inertia():
    s = 0.3 + 2.0j
    assert complex(plant_model(0.36)(s)) == pytest.approx(1.0 / (0.36 * s * s), rel=1e-12)


def test_gain_formulas_place_the_poles():
    assert pd_gains(4.0) == (16.0, 8.0)
    assert pid_gains(4.0) == (48.0, 12.0, 64.0)


@pytest.mark.parametrize('pole', [2.0, 5.0, 10.0, 20.0, 50.0])
def test_pid_margins_without_lag_do_not_depend_on_the_pole(pole):
    # Closed form: L(jw) is real at w = p / sqrt(3), where L = -9, so gm = 1/9 = -19.08 dB.
    m = loop_margins(pid_design(I_HAT, pole), plant_model(I_HAT))
    assert m['gain_margin_db'] == pytest.approx(20.0 * math.log10(1.0 / 9.0), abs=1e-6)
    assert m['gain_margin_db'] == pytest.approx(-19.08, abs=0.01)
    assert m['phase_crossover_rad_s'] == pytest.approx(pole / math.sqrt(3.0), rel=1e-9)
    assert m['phase_margin_deg'] == pytest.approx(71.25, abs=0.01)
    # Gain crossover w = x p with x^2 the real root of y^3 - 9 y^2 - 3 y - 1 = 0.
    y = max(r.real for r in np.roots([1.0, -9.0, -3.0, -1.0]) if abs(r.imag) < 1e-12)
    assert m['crossover_rad_s'] == pytest.approx(math.sqrt(y) * pole, rel=1e-9)
    assert m['stable']


def test_default_pid_with_actuator_lag_has_the_papers_margins():
    m = loop_margins(pid_design(I_HAT, DEFAULT_PID_POLE), plant_model(I_HAT), actuator_lag(50.0))
    assert m['gain_margin_db'] == pytest.approx(-18.0, abs=1.5)
    assert m['phase_margin_deg'] == pytest.approx(70.0, abs=4.0)
    assert m['stable']


@pytest.mark.parametrize('pole, phase_margin, gain_margin', [
    (5.0, 68.4, -18.9), (10.0, 65.6, -18.8), (20.0, 60.1, -18.5)])
def test_pid_with_lag_matches_the_physics_notes(pole, phase_margin, gain_margin):
    m = loop_margins(pid_design(I_HAT, pole), plant_model(I_HAT), actuator_lag(50.0))
    assert m['phase_margin_deg'] == pytest.approx(phase_margin, abs=0.06)
    assert m['gain_margin_db'] == pytest.approx(gain_margin, abs=0.06)


@pytest.mark.parametrize('omega_a', [5.0, DEFAULT_OMEGA_A, 40.0])
def test_hinf_lead_margins(omega_a):
    # Closed form: L(j omega_a) = -(1 + 3j) / (3 + j) = -0.6 - 0.8j, so pm = atan2(4, 3).
    m = loop_margins(hinf_lead_design(I_HAT, omega_a), plant_model(I_HAT))
    assert m['phase_margin_deg'] == pytest.approx(53.1, abs=0.5)
    assert m['phase_margin_deg'] == pytest.approx(math.degrees(math.atan2(4.0, 3.0)), abs=1e-6)
    assert m['crossover_rad_s'] == pytest.approx(omega_a, rel=1e-9)
    assert m['gain_margin_db'] == math.inf
    assert m['gain_margin_ratio'] == math.inf
    assert m['phase_crossover_rad_s'] is None


def test_pd_margins_have_no_phase_crossover():
    m = loop_margins(pd_design(I_HAT, DEFAULT_PD_POLE), plant_model(I_HAT))
    # L = (2 p s + p^2) / s^2: |L| = 1 at w = p sqrt(2 + sqrt(5)); pm = atan(2 w / p).
    w_c = DEFAULT_PD_POLE * math.sqrt(2.0 + math.sqrt(5.0))
    assert m['crossover_rad_s'] == pytest.approx(w_c, rel=1e-9)
    assert m['phase_margin_deg'] == pytest.approx(
        math.degrees(math.atan(2.0 * w_c / DEFAULT_PD_POLE)), abs=1e-6)
    assert m['gain_margin_db'] == math.inf


@pytest.mark.parametrize('omega_a', [5.0, DEFAULT_OMEGA_A, 40.0])
def test_hinf_weighted_sensitivity_is_flat(omega_a):
    loop = _response(hinf_lead_design(I_HAT, omega_a)) * _response(plant_model(I_HAT))
    sensitivity = 1.0 / (1.0 + loop)
    weighted = np.abs(sensitivity * _response(hinf_weight(omega_a)))
    np.testing.assert_allclose(weighted, 3.0 / omega_a ** 2, rtol=1e-9)
    np.testing.assert_allclose(sensitivity, _response(hinf_optimal_sensitivity(omega_a)),
                               rtol=1e-9)
    m = loop_margins(hinf_lead_design(I_HAT, omega_a), plant_model(I_HAT),
                     weight_tf=hinf_weight(omega_a))
    assert m['weighted_sensitivity_norm'] == pytest.approx(3.0 / omega_a ** 2, rel=1e-9)


def test_hinf_lead_equals_h_over_g_s():
    # Eq. (22): C = H / (G S) with H = 1 - S, computed independently from eq. (21).
    s_tf = hinf_optimal_sensitivity(DEFAULT_OMEGA_A)
    omega = np.logspace(-2.0, 4.0, 301)
    sens = _response(s_tf, omega)
    expected = (1.0 - sens) / (_response(plant_model(I_HAT), omega) * sens)
    np.testing.assert_allclose(_response(hinf_lead_design(I_HAT), omega), expected, rtol=1e-9)
    g_hf, g_w, a = hinf_lead_parameters(I_HAT, DEFAULT_OMEGA_A)
    split = g_hf - g_w * a / (1j * omega + a)
    np.testing.assert_allclose(split, expected, rtol=1e-9)


def test_actuator_lag_is_3_db_down_at_its_bandwidth():
    lag = actuator_lag(50.0)
    assert abs(complex(lag(2j * math.pi * 50.0))) == pytest.approx(1.0 / math.sqrt(2.0))
    assert complex(lag(0.0)) == pytest.approx(1.0)


@pytest.mark.parametrize('design, pole, multiplicity', [
    (pd_design, 3.0, 2), (pd_design, DEFAULT_PD_POLE, 2),
    (pid_design, 2.0, 3), (pid_design, DEFAULT_PID_POLE, 3), (pid_design, 20.0, 3),
    (hinf_lead_design, DEFAULT_OMEGA_A, 3), (hinf_lead_design, 40.0, 3)])
def test_closed_loop_poles_are_placed(design, pole, multiplicity):
    closed = control.feedback(design(I_HAT, pole) * plant_model(I_HAT), 1)
    den = np.asarray(closed.den[0][0], dtype=float)
    num = np.asarray(closed.num[0][0], dtype=float)
    # Remove common factors s (the PID's integrator appears in numerator and denominator).
    den = np.trim_zeros(den / den[0], 'b')
    expected = np.poly([-pole] * multiplicity)
    np.testing.assert_allclose(den, expected, rtol=1e-10)
    assert np.all(np.isfinite(num))
    poles = closed.poles()
    poles = poles[np.abs(poles) > 1e-9 * pole]
    np.testing.assert_allclose(poles, -pole, atol=1e-4 * pole)


def test_peak_sensitivity_agrees_with_python_control_stability_margin():
    for design in (pd_design(I_HAT), pid_design(I_HAT), hinf_lead_design(I_HAT)):
        m = loop_margins(design, plant_model(I_HAT), actuator_lag(50.0))
        loop = design * plant_model(I_HAT) * actuator_lag(50.0)
        _, _, sm, _, _, _ = control.stability_margins(loop, method='poly')
        assert m['peak_sensitivity'] == pytest.approx(1.0 / sm, rel=1e-5)


def test_loop_margins_flags_an_unstable_loop():
    # Underestimated inertia below I_hat / 9 makes the PID loop unstable (negative gain margin).
    m = loop_margins(pid_design(I_HAT), plant_model(10.0 * I_HAT))
    assert not m['stable']
    assert loop_margins(pid_design(I_HAT), plant_model(8.0 * I_HAT))['stable']


@pytest.mark.parametrize('call, match', [
    (lambda: plant_model(0.0), 'inertia must be > 0 kg m'),
    (lambda: pd_design(-1.0), 'inertia_estimate'),
    (lambda: pid_design(I_HAT, math.nan), 'pid_pole'),
    (lambda: pd_design(I_HAT, 0.0), 'pd_pole'),
    (lambda: hinf_lead_design(I_HAT, -15.0), 'omega_a'),
    (lambda: hinf_weight(True), 'omega_a must be a number'),
    (lambda: actuator_lag(0.0), 'bandwidth_hz'),
])
def test_design_functions_reject_bad_parameters(call, match):
    with pytest.raises(ControllerConfigError, match=match):
        call()


# ---------------------------------------------------------------------------------------------
# Discrete controller versus the continuous designs


def _continuous_step_closed_loop(kind, dt=1e-4):
    """Return the continuous transfer function from a gamma_des step to gamma (I = I_hat)."""
    plant = plant_model(I_HAT)
    if kind == 'pd':
        k_p, _ = pd_gains(DEFAULT_PD_POLE)
        # The derivative acts on e_dot = gamma_dot_des - gamma_dot = -gamma_dot for a step.
        return control.feedback(plant, pd_design(I_HAT)) * (I_HAT * k_p)
    if kind == 'pid':
        k_p, _, k_i = pid_gains(DEFAULT_PID_POLE)
        return control.feedback(plant, pid_design(I_HAT)) * control.tf(
            [I_HAT * k_p, I_HAT * k_i], [1.0, 0.0])
    if kind == 'mixsyn':
        return control.feedback(mixsyn_design(I_HAT, dt).controller() * plant, 1)
    return control.feedback(hinf_lead_design(I_HAT) * plant, 1)


@pytest.mark.parametrize('kind', CONTROLLER_TYPES)
def test_discrete_step_response_matches_the_continuous_design(kind):
    dt, steps, amplitude = 1e-4, 20000, 0.1
    controller = JointController(kind, sample_period=dt, torque_limit=1e6)
    angles, _ = _simulate(controller, I_HAT, lambda t: (amplitude, 0.0, 0.0), dt, steps)
    t = np.arange(steps) * dt
    expected = control.forced_response(
        _continuous_step_closed_loop(kind, dt), t, np.full(steps, amplitude)).outputs
    # Measured: 1.4e-5 (pd), 1.8e-5 (pid), 5.2e-5 rad (hinf); tolerance 1e-3 of the step.
    assert np.max(np.abs(angles - expected)) < 1e-3 * amplitude


def test_discrete_lead_equals_python_control_bilinear_discretisation():
    period = 0.002
    controller = JointController('hinf', sample_period=period, torque_limit=1e9,
                                 acceleration_feedforward=False)
    rng = np.random.default_rng(1)
    errors = rng.normal(0.0, 0.05, 400)
    torques = [controller.step(e, 0.0, 0.0, 0.0, 0.0, period).torque for e in errors]
    discrete = control.sample_system(hinf_lead_design(I_HAT), period, method='bilinear')
    expected = control.forced_response(discrete, np.arange(400) * period, errors).outputs
    np.testing.assert_allclose(torques, expected, rtol=1e-9, atol=1e-9)


def test_lead_coefficients_are_recomputed_for_a_different_dt():
    period = 0.002
    controller = JointController('hinf', sample_period=period)
    design = controller.lead_coefficients(period)
    assert controller.lead_coefficients(period * 1.009) == design
    other = controller.lead_coefficients(period * 2.0)
    assert other != design
    reference = JointController('hinf', sample_period=period * 2.0)
    assert other == pytest.approx(reference.lead_coefficients(period * 2.0), rel=1e-15)
    # Outputs at dt = 2 T equal those of a controller designed for 2 T.
    for e in (0.01, 0.02, -0.01, 0.0, 0.03):
        a = controller.step(e, 0.0, 0.0, 0.0, 0.0, period * 2.0)
        b = reference.step(e, 0.0, 0.0, 0.0, 0.0, period * 2.0)
        assert a.torque == pytest.approx(b.torque, rel=1e-12)


@pytest.mark.parametrize('kind', CONTROLLER_TYPES)
def test_feedforward_tracks_a_sinusoid_with_the_exact_inertia(kind):
    # With I = I_hat and the joint starting on the trajectory, the feedforward alone drives the
    # double integrator; feedback only corrects the sample-and-hold error.
    dt, steps, amp, w = 0.002, 2000, 0.3, 2.0 * math.pi

    def reference(t):
        return (amp * math.sin(w * t), amp * w * math.cos(w * t), -amp * w * w * math.sin(w * t))

    def worst_error(feedforward):
        controller = JointController(kind, torque_limit=1e6,
                                     acceleration_feedforward=feedforward)
        gamma, gamma_dot = 0.0, amp * w
        worst = 0.0
        for k in range(steps):
            r = reference(k * dt)
            tau = controller.step(r[0], r[1], r[2], gamma, gamma_dot, dt).torque
            worst = max(worst, abs(r[0] - gamma))
            gamma += gamma_dot * dt + 0.5 * tau / I_HAT * dt * dt
            gamma_dot += tau / I_HAT * dt
        return worst

    with_feedforward, without = worst_error(True), worst_error(False)
    # Measured: 0.79 mrad (pd), 0.93 (pid), 0.79 (hinf) with, 128-165 mrad without; the rest is
    # the torque hold over one sample (halves with dt).
    assert with_feedforward < 5e-3 * amp
    assert with_feedforward < 0.02 * without


# ---------------------------------------------------------------------------------------------
# Saturation and anti-windup


def test_saturation_clamps_and_flags():
    controller = JointController('pd', torque_limit=5.0)
    out = controller.step(1.0, 0.0, 0.0, 0.0, 0.0, 0.002)
    assert out == ControlOutput(5.0, 1.0, True)
    out = controller.step(-1.0, 0.0, 0.0, 0.0, 0.0, 0.002)
    assert out == ControlOutput(-5.0, -1.0, True)
    out = controller.step(1e-3, 0.0, 0.0, 0.0, 0.0, 0.002)
    assert not out.saturated
    assert out.torque == pytest.approx(I_HAT * DEFAULT_PD_POLE ** 2 * 1e-3)


def _naive_saturated_pid(limit):
    """Return an independent PID step function that always integrates (no anti-windup)."""
    k_p, k_d, k_i = pid_gains(DEFAULT_PID_POLE)
    state = {'integral': 0.0}

    def step(gamma_des, gamma_dot_des, _, gamma, gamma_dot, dt):
        error = gamma_des - gamma
        torque = I_HAT * (k_p * error + k_d * (gamma_dot_des - gamma_dot)) + state['integral']
        state['integral'] += I_HAT * k_i * error * dt
        return ControlOutput(max(-limit, min(limit, torque)), error, abs(torque) > limit)

    return step


def test_anti_windup_limits_overshoot_of_a_saturated_step():
    dt, steps, limit = 0.002, 4000, 5.0

    class Naive:
        step = staticmethod(_naive_saturated_pid(limit))

    integrals = []
    controller = JointController('pid', torque_limit=limit)
    angles, torques = _simulate(controller, I_HAT, lambda t: (1.0, 0.0, 0.0), dt, steps,
                                switch=lambda k, c: integrals.append(c.integral))
    naive, _ = _simulate(Naive(), I_HAT, lambda t: (1.0, 0.0, 0.0), dt, steps)
    overshoot = angles.max() - 1.0
    naive_overshoot = naive.max() - 1.0
    # Measured: 0.097 rad with conditional integration, 0.81 rad without.
    assert np.max(np.abs(torques)) <= limit
    assert naive_overshoot > 0.5
    assert overshoot < 0.25 * naive_overshoot
    assert max(abs(i) for i in integrals) <= limit
    assert angles[-1] == pytest.approx(1.0, abs=1e-6)


def test_conditional_integration_freezes_only_when_the_error_deepens_saturation():
    dt, limit = 0.002, 5.0
    k_i = pid_gains(DEFAULT_PID_POLE)[2]
    controller = JointController('pid', torque_limit=limit)
    # Saturated high with a positive error: the integral must not move.
    for _ in range(100):
        assert controller.step(1.0, 0.0, 0.0, 0.0, 0.0, dt).saturated
    assert controller.integral == 0.0
    # Saturated low (fast motion towards the target) with a positive error: integrating pulls
    # the torque back out of saturation, so it goes on.
    out = controller.step(1.0, 0.0, 0.0, 0.5, 10.0, dt)
    assert out.saturated and out.torque == -limit
    assert controller.integral == pytest.approx(I_HAT * k_i * 0.5 * dt, rel=1e-12)
    # Not saturated: plain rectangular integration of I_hat K_i e.
    before = controller.integral
    out = controller.step(0.01, 0.0, 0.0, 0.0, 0.0, dt)
    assert not out.saturated
    assert controller.integral - before == pytest.approx(I_HAT * k_i * 0.01 * dt, rel=1e-9)


def test_lead_state_stays_bounded_during_a_long_saturated_error():
    limit, dt = 5.0, 0.002
    controller = JointController('hinf', torque_limit=limit, acceleration_feedforward=False)
    _, g_w, a = hinf_lead_parameters(I_HAT, DEFAULT_OMEGA_A)
    for _ in range(2000):
        out = controller.step(10.0, 0.0, 0.0, 0.0, 0.0, dt)
    assert out.saturated and out.torque == limit
    assert g_w * abs(controller._lead_w) == pytest.approx(LEAD_STATE_TORQUE_MULTIPLE * limit)
    # When the error vanishes the state term -g_w w decays from at most 9 limit: saturated for
    # about ln(9) / a = 49 ms, not the ln(g_w 10 / limit) / a = 149 ms an unclamped state needs.
    saturated = sum(controller.step(0.0, 0.0, 0.0, 0.0, 0.0, dt).saturated for _ in range(200))
    assert saturated == pytest.approx(math.log(LEAD_STATE_TORQUE_MULTIPLE) / a / dt, abs=2)


def test_lead_state_clamp_does_not_touch_the_unsaturated_range():
    # A constant error whose DC torque equals the limit: the state settles unclamped.
    limit = 40.0
    controller = JointController('hinf', torque_limit=limit, acceleration_feedforward=False)
    error = 0.999 * limit / (I_HAT * DEFAULT_OMEGA_A ** 2 / 3.0)
    for _ in range(3000):
        out = controller.step(error, 0.0, 0.0, 0.0, 0.0, 0.002)
    assert out.torque == pytest.approx(0.999 * limit, rel=1e-9)
    assert not out.saturated


# ---------------------------------------------------------------------------------------------
# Bumpless changes


def _tracking_reference(t):
    amp, w = 0.3, 2.0 * math.pi
    return (0.8 + amp * math.sin(w * t), amp * w * math.cos(w * t),
            -amp * w * w * math.sin(w * t))


def test_switch_pid_to_hinf_jumps_only_by_what_the_lead_asks():
    dt, switch_at, after = 0.002, 500, 300
    inertia = 0.36  # overestimated inertia, as in the paper's experiment: errors are non-zero
    inputs = []

    controller = JointController('pid')
    gamma, gamma_dot = 0.8, 0.0
    torques, errors = [], []
    for k in range(switch_at + after):
        if k == switch_at:
            controller.configure(controller_type='hinf')
        r = _tracking_reference(k * dt)
        sample = (r[0], r[1], r[2], gamma, gamma_dot, dt)
        inputs.append(sample)
        out = controller.step(*sample)
        torques.append(out.torque)
        errors.append(out.error)
        gamma += gamma_dot * dt + 0.5 * out.torque / inertia * dt * dt
        gamma_dot += out.torque / inertia * dt
    assert not any(abs(t) >= 40.0 for t in torques)
    g_hf, g_w, _ = hinf_lead_parameters(I_HAT, DEFAULT_OMEGA_A)
    dc_gain = g_hf - g_w
    e_now, e_before = errors[switch_at], errors[switch_at - 1]
    feedforward = I_HAT * inputs[switch_at][2]
    # (a) First lead torque = feedforward + DC response to the current error, up to the lead's
    # reaction to the error change over one sample (exact bound g_w |delta e|).
    first = torques[switch_at]
    assert abs(first - (feedforward + dc_gain * e_now)) <= g_w * abs(e_now - e_before) + 1e-12
    # (b) It is close to a lead that ran from the start on the same measurements, and much
    # closer than a lead switched in with zero state (which applies g_hf e at once).
    from_start = JointController('hinf')
    replay = [from_start.step(*sample).torque for sample in inputs]
    naive = feedforward + g_hf * e_now - g_w * 0.0
    assert abs(first - replay[switch_at]) < 0.1 * abs(naive - replay[switch_at])
    jump = abs(first - torques[switch_at - 1])
    assert jump <= abs(feedforward + dc_gain * e_now - torques[switch_at - 1]) + g_w * abs(
        e_now - e_before) + 1e-12
    # (c) The lead is stable, so the switched and the from-start controllers converge.
    assert abs(torques[-1] - replay[-1]) < 1e-6


def test_switch_to_pid_repeats_the_last_torque():
    controller = JointController('hinf')
    sample = (0.6, 0.1, 0.5, 0.55, 0.2, 0.002)
    for _ in range(50):
        last = controller.step(*sample)
    controller.configure(controller_type='pid')
    assert controller.step(*sample).torque == pytest.approx(last.torque, abs=1e-12)


def test_switch_to_pid_sets_and_clamps_the_integral():
    controller = JointController('pd', torque_limit=5.0)
    sample = (0.0, 0.0, 0.0, 0.0, 0.1, 0.002)  # PD asks -1.07 N m, the new PID's PD part -2.13
    last = controller.step(*sample)
    assert not last.saturated
    controller.configure(controller_type='pid', pid_pole=10.0)
    k_d = pid_gains(10.0)[1]
    assert controller.integral == pytest.approx(last.torque + I_HAT * k_d * 0.1, rel=1e-12)
    assert controller.step(*sample).torque == pytest.approx(last.torque, abs=1e-12)
    # Here the bumpless integral would be 58.9 N m: it is clamped to the torque limit.
    controller.configure(controller_type='pd')
    assert controller.integral == 0.0
    last = controller.step(0.0, 0.0, 0.0, 0.0, 3.0, 0.002)
    assert last.torque == -5.0
    controller.configure(controller_type='pid')
    assert controller.integral == 5.0


def test_live_pid_gain_change_keeps_the_integral_term():
    # Under a constant disturbance the integral holds the joint; change gains and I_hat live.
    dt, steps, disturbance = 0.002, 4000, -6.0
    controller = JointController('pid')
    _simulate(controller, I_HAT, lambda t: (0.5, 0.0, 0.0), dt, steps, disturbance=disturbance)
    assert controller.integral == pytest.approx(-disturbance, rel=1e-6)
    sample = (0.5, 0.0, 0.0, 0.5, 0.0, dt)
    before = controller.step(*sample).torque
    integral = controller.integral
    controller.configure(pid_pole=9.0, inertia_estimate=0.4)
    assert controller.integral == integral
    after = controller.step(*sample).torque
    assert after == pytest.approx(before, abs=1e-9)
    # A controller storing int e and multiplying by the new I_hat K_i would have jumped by:
    naive_jump = integral * (0.4 * 9.0 ** 3 / (I_HAT * DEFAULT_PID_POLE ** 3) - 1.0)
    assert abs(naive_jump) > 10.0


# ---------------------------------------------------------------------------------------------
# Bad samples and configuration


def _state(controller):
    return (controller.integral, controller.last_output, controller.lead_coefficients(0.002),
            controller._lead_w, controller._lead_e)


@pytest.mark.parametrize('kind', CONTROLLER_TYPES)
@pytest.mark.parametrize('bad', [
    (0.1, 0.0, 0.0, 0.0, 0.0, 0.0),
    (0.1, 0.0, 0.0, 0.0, 0.0, -0.002),
    (math.nan, 0.0, 0.0, 0.0, 0.0, 0.002),
    (0.1, math.inf, 0.0, 0.0, 0.0, 0.002),
    (0.1, 0.0, -math.inf, 0.0, 0.0, 0.002),
    (0.1, 0.0, 0.0, math.nan, 0.0, 0.002),
    (0.1, 0.0, 0.0, 0.0, math.nan, 0.002),
    (0.1, 0.0, 0.0, 0.0, 0.0, math.nan),
    (0.1, 0.0, 0.0, 0.0, 0.0, math.inf),
    (1e308, 0.0, 0.0, -1e308, 0.0, 0.002),
])
def test_bad_sample_returns_the_last_output_and_keeps_the_state(kind, bad):
    controller = JointController(kind)
    last = controller.step(0.2, 0.1, 0.0, 0.15, 0.0, 0.002)
    state = _state(controller)
    assert controller.step(*bad) == last
    assert _state(controller) == state


_samples = st.tuples(
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(-10.0, 10.0), st.floats(-100.0, 100.0),
    st.floats(allow_nan=True, allow_infinity=True), st.floats(-10.0, 10.0),
    st.sampled_from([0.002, 0.0, -0.002, 0.004, 1e-5, math.nan]))


@settings(max_examples=60, deadline=None)
@given(kind=st.sampled_from(CONTROLLER_TYPES), samples=st.lists(_samples, max_size=30))
def test_output_is_always_finite_and_bad_samples_change_nothing(kind, samples):
    controller = JointController(kind)
    twin = JointController(kind)
    for sample in samples:
        out = controller.step(*sample)
        assert math.isfinite(out.torque) and math.isfinite(out.error)
        assert abs(out.torque) <= 40.0
        good = sample[5] > 0.0 and all(math.isfinite(x) for x in sample)
        if good and math.isfinite(sample[0] - sample[3]):
            expected = twin.step(*sample)
            assert out == expected


def test_reset_clears_integral_lead_and_last_output():
    controller = JointController('pid')
    for _ in range(100):
        controller.step(0.3, 0.0, 0.0, 0.0, 0.0, 0.002)
    assert controller.integral != 0.0
    controller.reset()
    assert controller.integral == 0.0
    assert controller.last_output == ControlOutput(0.0, 0.0, False)
    assert controller.step(0.0, 0.0, 0.0, 0.0, 0.0, 0.0) == ControlOutput(0.0, 0.0, False)
    fresh = JointController('pid')
    assert controller.step(0.3, 0.0, 0.0, 0.0, 0.0, 0.002) == fresh.step(
        0.3, 0.0, 0.0, 0.0, 0.0, 0.002)


@pytest.mark.parametrize('setting, value, match', [
    ('controller_type', 'lqr',
     r"controller_type must be one of \('pd', 'pid', 'hinf', 'mixsyn'\)"),
    ('inertia_estimate', 0.0, 'inertia_estimate must be > 0 kg m'),
    ('inertia_estimate', 'heavy', 'inertia_estimate must be a number'),
    ('pd_pole', -1.0, 'pd_pole must be > 0 rad/s'),
    ('pid_pole', -1.0, 'pid_pole must be > 0 rad/s'),
    ('pid_pole', math.inf, 'pid_pole must be finite and > 0 rad/s'),
    ('omega_a', math.nan, 'omega_a must be finite and > 0 rad/s'),
    ('acceleration_feedforward', 1, 'acceleration_feedforward must be True or False'),
    ('torque_limit', 0.0, 'torque_limit must be > 0 N m'),
    ('sample_period', -0.002, 'sample_period must be > 0 s'),
    ('sample_period', True, 'sample_period must be a number'),
    ('gain', 1.0, "unknown controller setting 'gain'; allowed: controller_type"),
])
def test_configure_rejects_bad_settings_and_changes_nothing(setting, value, match):
    controller = JointController('pid')
    controller.step(0.2, 0.0, 0.0, 0.1, 0.0, 0.002)
    before = controller.settings
    state = _state(controller)
    with pytest.raises(ControllerConfigError, match=match):
        controller.configure(**{'pd_pole': 7.0, setting: value})
    assert controller.settings == before
    assert _state(controller) == state
    twin = JointController('pid')
    twin.step(0.2, 0.0, 0.0, 0.1, 0.0, 0.002)
    assert controller.step(0.2, 0.0, 0.0, 0.12, 0.0, 0.002) == twin.step(
        0.2, 0.0, 0.0, 0.12, 0.0, 0.002)


@pytest.mark.parametrize('setting, value, match', [
    ('controller_type', 'PID', 'controller_type must be one of'),
    ('inertia_estimate', -0.71, 'inertia_estimate'),
    ('pd_pole', 0.0, 'pd_pole'),
    ('pid_pole', None, 'pid_pole must be a number'),
    ('omega_a', 0.0, 'omega_a'),
    ('torque_limit', -40.0, 'torque_limit'),
    ('sample_period', 0.0, 'sample_period'),
    ('acceleration_feedforward', 'yes', 'acceleration_feedforward'),
])
def test_constructor_validates(setting, value, match):
    with pytest.raises(ControllerConfigError, match=match):
        JointController(**{setting: value})


def test_configure_applies_valid_changes():
    controller = JointController('pd')
    controller.configure(controller_type='hinf', omega_a=20, torque_limit=30.0)
    assert controller.controller_type == 'hinf'
    assert controller.settings['omega_a'] == 20.0
    assert isinstance(controller.settings['omega_a'], float)
    out = controller.step(10.0, 0.0, 0.0, 0.0, 0.0, 0.002)
    assert out.torque == 30.0
    assert issubclass(ControllerConfigError, ValueError)


# ------------------------------------------------------------- anti-windup on the applied torque

def test_applied_torque_monitor_follows_a_lagging_actuation():
    """A 100 Hz force loop following torque steps is 'following'; nothing applied is not."""
    monitor = AppliedTorqueMonitor()
    applied, dt = 0.0, 0.002
    blend = 1.0 - math.exp(-2 * math.pi * 100.0 * dt)
    for command in [5.0] * 100 + [-20.0] * 100 + [0.0] * 100:
        applied += blend * (command - applied)
        assert monitor.update(command, applied, dt)
    for samples in range(1, 20):
        following = monitor.update(10.0, 0.0, dt)
        if not following:
            break
    # 10 N m expected after the lag against 0 measured: misses from the sample where the
    # expected torque exceeds 2 N m / 0.7; not following once they last 20 ms.
    assert not following and 10 <= samples <= 14
    # Applied again: following after 20 ms of agreeing samples, not at the first one.
    assert [monitor.update(10.0, 9.5, dt) for _ in range(10)] == [False] * 9 + [True]
    # A command passing through zero, where nothing applied also agrees, releases nothing.
    for _ in range(20):
        monitor.update(10.0, 0.0, dt)
    assert not monitor.following
    assert not any(monitor.update(0.0, 0.0, dt) for _ in range(5))


def test_applied_torque_monitor_ignores_bad_samples_and_validates():
    monitor = AppliedTorqueMonitor(hold_time=0.004)
    for bad in ((math.nan, 0.0, 0.002), (10.0, math.inf, 0.002), (10.0, 0.0, 0.0),
                (10.0, 0.0, -1.0)):
        assert monitor.update(*bad)
    with pytest.raises(ControllerConfigError, match='anti_windup.torque_tolerance'):
        AppliedTorqueMonitor(tolerance=0.0)


def test_held_integral_does_not_grow():
    controller = JointController(controller_type='pid')
    for _ in range(50):
        controller.step(0.1, 0.0, 0.0, 0.0, 0.0, 0.002)
    grown = controller.integral
    assert grown > 0.0
    for _ in range(50):
        controller.step(0.1, 0.0, 0.0, 0.0, 0.0, 0.002, hold_integral=True)
    assert controller.integral == grown
    controller.step(0.1, 0.0, 0.0, 0.0, 0.0, 0.002)
    assert controller.integral > grown
