"""Tests of the mixsyn design (core/synthesis.py) and of its per-sample law (issue 13)."""

import math
import warnings

import control
import numpy as np
import pytest
import scipy.linalg
import scipy.signal

from dualjoint_ros.core import synthesis
from dualjoint_ros.core.control_law import (
    ControllerConfigError,
    JointController,
    MIXSYN_DEFAULTS,
)
from dualjoint_ros.core.state_space_law import MixsynLaw, tustin
from dualjoint_ros.core.synthesis import (
    check_problem,
    design_weights,
    generalized_plant,
    mixsyn_design,
    MixsynDesignError,
)

I_HAT = 0.71
PERIOD = 0.002
OMEGA = np.logspace(-3.0, 5.0, 20001)


def _response(system, omega=OMEGA):
    return np.asarray(system(1j * omega), dtype=complex).reshape(-1)


def _lag(hz, omega=OMEGA):
    return 1.0 / (1j * omega / (2.0 * math.pi * hz) + 1.0)


@pytest.fixture(scope='module')
def design():
    return mixsyn_design(I_HAT, PERIOD)


@pytest.fixture(scope='module')
def raw_synthesis():
    """Return the unreduced hinfsyn solution of the same problem (shifted plant)."""
    weights = design_weights(I_HAT)
    with warnings.catch_warnings():
        warnings.simplefilter('ignore')
        controller, closed_loop, gamma, _ = control.hinfsyn(generalized_plant(*weights), 1, 1)
    return weights, controller, closed_loop, float(gamma)


# -- the design ------------------------------------------------------------------------------


def test_default_design_and_robust_stability_over_the_cover(design):
    # Measured: gamma 1.147 (the performance weights are missed by 15 % at most), but
    # ||W3 T|| = 0.954 < 1 on the design plant: robust stability for every plant within W3's
    # cover (the inertia range and the actuator roll-off; next test) by the small-gain theorem.
    assert 1.0 < design.gamma < 1.2
    plant, w1, w2, w3, _ = design.weights()
    k0 = float(np.real(plant(0.0))) * I_HAT * synthesis.PLANT_SHIFT ** 2
    g = k0 / (I_HAT * (1j * OMEGA) ** 2) * _lag(50.0)
    k = _response(design.controller())
    assert np.max(np.abs(_response(w3) * g * k / (1.0 + g * k))) < 1.0
    assert design.synthesis_order == 5
    assert design.order < design.synthesis_order
    assert design.reduction_error < synthesis.REDUCTION_TOLERANCE


def test_weighted_closed_loops_are_bounded_by_gamma(raw_synthesis):
    (plant, w1, w2, w3, wd), controller, closed_loop, gamma = raw_synthesis
    k, g = _response(controller), _response(plant)
    s = 1.0 / (1.0 + g * k)
    t = 1.0 - s
    norms = {
        'W1 S': np.max(np.abs(_response(w1) * s)),
        'W2 K S': np.max(np.abs(_response(w2) * k * s)),
        'W3 T': np.max(np.abs(_response(w3) * t)),
        'W1 S G Wd': np.max(np.abs(_response(w1) * s * g * wd)),
    }
    for name, norm in norms.items():
        assert norm <= gamma * (1.0 + 1e-4), name
    # The largest singular value of the whole weighted closed loop reaches gamma over the band
    # the design is reduced and used in (from 10 x W1's near-integrator corner, as _design).
    # Below it the problem's plant is the shifted one (poles at -PLANT_SHIFT, made an
    # integrator afterwards) and the solution depends on the machine's rounding: on one with
    # AVX-512 the whole loop reached 1.163 at 1e-3 rad/s (gamma 1.147; 1.1475 at 0.1 rad/s).
    low = 10.0 * MIXSYN_DEFAULTS['mixsyn_dc_sensitivity'] * MIXSYN_DEFAULTS['mixsyn_bandwidth']
    peak = max(np.linalg.svd(np.asarray(closed_loop(1j * w)), compute_uv=False)[0]
               for w in np.logspace(math.log10(low), 5.0, 2001))
    assert peak == pytest.approx(gamma, rel=1e-3)


def test_final_controller_keeps_the_norms_on_the_true_double_integrator(design):
    plant, w1, w2, w3, _ = design.weights()
    k = _response(design.controller())
    # The nominal gain k0 = plant(0) * I_hat * eps^2, with the poles back at s = 0.
    k0 = float(np.real(plant(0.0))) * I_HAT * synthesis.PLANT_SHIFT ** 2
    g = k0 / (I_HAT * (1j * OMEGA) ** 2) * _lag(MIXSYN_DEFAULTS['mixsyn_actuator_hz'])
    s = 1.0 / (1.0 + g * k)
    for weighted in (_response(w1) * s, _response(w2) * k * s, _response(w3) * (1.0 - s)):
        assert np.max(np.abs(weighted)) <= design.gamma


def test_w3_covers_the_inertia_range_and_the_actuator_roll_off(design):
    _, _, _, w3, _ = design.weights()
    k_min = 1.0 / MIXSYN_DEFAULTS['mixsyn_inertia_ratio_max']
    k_max = 1.0 / MIXSYN_DEFAULTS['mixsyn_inertia_ratio_min']
    k0 = 0.5 * (k_min + k_max)
    bound = np.abs(_response(w3))
    nominal = _lag(50.0)
    for k in np.linspace(k_min, k_max, 21):
        for hz in np.linspace(50.0, 100.0, 11):
            error = np.abs(k / k0 * _lag(hz) / nominal - 1.0)
            assert np.all(bound >= error * (1.0 - 1e-9)), (k, hz)


def test_closed_loop_poles_against_scipy(design):
    # Independent: the loop's state matrix assembled by hand (K, the double integrator and
    # the 50 Hz lag), eigenvalues from scipy, against the roots of the characteristic
    # polynomial from scipy.signal's transfer function of K.
    a_k, b_k, c_k, d_k = (np.array(design.a), np.array(design.b).reshape(-1, 1),
                          np.array(design.c).reshape(1, -1), design.d)
    omega_a = 2.0 * math.pi * 50.0
    # Plant states: angle, rate, torque through the lag; u = K (0 - angle).
    a_p = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0 / I_HAT], [0.0, 0.0, -omega_a]])
    b_p = np.array([[0.0], [0.0], [omega_a]])
    c_p = np.array([[1.0, 0.0, 0.0]])
    top = np.hstack([a_p - d_k * b_p @ c_p, b_p @ c_k])
    bottom = np.hstack([-b_k @ c_p, a_k])
    eigenvalues = scipy.linalg.eigvals(np.vstack([top, bottom]))
    num_k, den_k = scipy.signal.ss2tf(a_k, b_k, c_k, [[d_k]])
    characteristic = np.polyadd(np.polymul(den_k[0] if den_k.ndim > 1 else den_k,
                                           [I_HAT / omega_a, I_HAT, 0.0, 0.0]), num_k[0])
    roots = np.roots(characteristic)
    assert np.all(eigenvalues.real < 0.0)
    assert np.sort_complex(eigenvalues) == pytest.approx(np.sort_complex(roots), rel=1e-6)
    loop = design.controller() * control.tf([1.0], [I_HAT / omega_a, I_HAT, 0.0, 0.0])
    python_control = np.asarray(control.feedback(loop, 1).poles())
    assert np.sort_complex(python_control) == pytest.approx(np.sort_complex(roots), rel=1e-6)


def test_controller_has_an_integrator_unlike_plain_mixsyn(design):
    i = design.integrator_index
    assert design.a[i][i] == 0.0
    assert all(design.a[i][j] == 0.0 and design.a[j][i] == 0.0
               for j in range(design.order) if j != i)
    assert design.b[i] * design.c[i] != 0.0  # the integrator is in the transfer function
    # Why the disturbance channel: plain S / KS / T mixsyn on the same shifted plant cancels
    # the plant's poles at -eps with its zeros and has a DC gain near 0.1 N m/rad.
    plant, w1, w2, w3, _ = design.weights()
    with warnings.catch_warnings():
        warnings.simplefilter('ignore')
        plain, _, _ = control.mixsyn(control.ss(plant), control.ss(w1), control.ss(w2),
                                     control.ss(w3))
    assert abs(float(np.real(plain.dcgain()))) < 1.0


def test_constant_disturbance_leaves_no_steady_error():
    # Eq. (11): I gamma'' = tau + w with w constant; the discrete law on the exact double
    # integrator returns the angle to the reference.
    controller = JointController('mixsyn', torque_limit=1e6)
    gamma = gamma_dot = 0.0
    dt, disturbance = PERIOD, 5.0
    errors = []
    for _ in range(int(30.0 / dt)):
        out = controller.step(0.0, 0.0, 0.0, gamma, gamma_dot, dt)
        acceleration = (out.torque + disturbance) / I_HAT
        gamma += gamma_dot * dt + 0.5 * acceleration * dt * dt
        gamma_dot += acceleration * dt
        errors.append(out.error)
    peak = max(abs(e) for e in errors)
    assert peak > 1e-3  # the disturbance does move the joint
    assert abs(errors[-1]) < 1e-4 * peak
    assert abs(controller.last_output.torque + disturbance) < 1e-3


def test_design_is_cached_and_redone_when_a_setting_changes(design):
    assert mixsyn_design(I_HAT, PERIOD) is design
    assert mixsyn_design(0.5, PERIOD) is not design
    assert mixsyn_design(I_HAT, PERIOD, mixsyn_bandwidth=12.0) is not design


# -- refusals --------------------------------------------------------------------------------


def test_bare_double_integrator_is_refused_before_slycot(monkeypatch):
    def must_not_run(*args, **kwargs):
        raise AssertionError('hinfsyn called on an ill-posed problem')

    monkeypatch.setattr(control, 'hinfsyn', must_not_run)
    _, w1, w2, w3, wd = design_weights(I_HAT)
    with pytest.raises(MixsynDesignError, match='poles on the imaginary axis'):
        generalized_plant(control.tf([1.0], [I_HAT, 0.0, 0.0]), w1, w2, w3, wd)


@pytest.mark.parametrize('which, system, match', [
    ('w1', control.tf([1.0], [1.0, 0.0]), 'weight W1 must be stable'),
    ('w3', control.tf([1.0], [1.0, -1.0]), 'weight W3 must be stable'),
    ('w2', control.tf([1.0], [1.0, 1.0]), 'W2 needs a nonzero high-frequency gain'),
    ('w1', control.tf([1.0, 0.0, 1.0], [1.0, 1.0]), 'W1 must be proper'),
    ('w3', control.tf([math.nan], [1.0, 1.0]), 'W3 has a non-finite coefficient'),
])
def test_ill_posed_weights_are_refused(which, system, match):
    plant, w1, w2, w3, wd = design_weights(I_HAT)
    systems = {'w1': w1, 'w2': w2, 'w3': w3}
    systems[which] = system
    with pytest.raises(MixsynDesignError, match=match):
        check_problem(plant, systems['w1'], systems['w2'], systems['w3'], wd)


def test_infeasible_weights_are_refused_with_gamma():
    with pytest.raises(MixsynDesignError, match='gamma = 2'):
        mixsyn_design(I_HAT, PERIOD, mixsyn_bandwidth=50.0, mixsyn_disturbance_weight=1.0,
                      mixsyn_effort_weight=0.1)


def test_unstable_loop_is_refused():
    with pytest.raises(MixsynDesignError, match='designed loop is unstable'):
        mixsyn_design(I_HAT, PERIOD, mixsyn_bandwidth=50.0, mixsyn_peak_sensitivity=1.1,
                      mixsyn_inertia_ratio_min=0.01, mixsyn_inertia_ratio_max=100.0)


@pytest.mark.parametrize('name, value', [
    ('mixsyn_bandwidth', 0.5), ('mixsyn_bandwidth', math.inf), ('mixsyn_effort_weight', 0.0),
    ('mixsyn_inertia_ratio_min', 1.5), ('mixsyn_peak_sensitivity', True)])
def test_settings_out_of_range_are_refused(name, value):
    with pytest.raises(ControllerConfigError, match=name):
        mixsyn_design(I_HAT, PERIOD, **{name: value})


def test_refused_design_leaves_the_controller_as_it_was():
    controller = JointController('pid')
    controller.step(0.2, 0.0, 0.0, 0.1, 0.0, PERIOD)
    before, last = controller.settings, controller.last_output
    with pytest.raises(MixsynDesignError, match='unstable'):
        controller.configure(controller_type='mixsyn', mixsyn_bandwidth=50.0,
                             mixsyn_peak_sensitivity=1.1, mixsyn_inertia_ratio_min=0.01,
                             mixsyn_inertia_ratio_max=100.0)
    assert controller.settings == before
    assert controller.controller_type == 'pid' and controller.mixsyn is None
    assert controller.last_output == last
    assert isinstance(MixsynDesignError('x'), ValueError)


# -- the discrete law ------------------------------------------------------------------------


@pytest.mark.parametrize('dt', [0.002, 0.001, 0.0005])
def test_plain_python_tustin_equals_python_control_bilinear(design, dt):
    ad, bd, cd, dd = tustin(design.a, design.b, design.c, design.d, dt)
    mine = control.ss(np.array(ad), np.array(bd).reshape(-1, 1), np.array(cd).reshape(1, -1),
                      [[dd]], dt)
    reference = control.sample_system(design.controller(), dt, method='bilinear')
    z = np.exp(1j * np.logspace(-2.0, math.log10(math.pi / dt * 0.99), 300) * dt)
    assert np.allclose(_response_z(mine, z), _response_z(reference, z), rtol=1e-9)


def _response_z(system, z):
    return np.asarray(system(z), dtype=complex).reshape(-1)


def test_law_uses_recomputed_coefficients_for_another_dt(design):
    law = MixsynLaw(design, PERIOD)
    assert law.coefficients(PERIOD * 1.005) is law.coefficients(PERIOD)
    other = law.coefficients(0.001)
    assert other == tustin(design.a, design.b, design.c, design.d, 0.001)
    assert law.coefficients(0.001) is other


def _step_run(limit, steps, amplitude=0.3):
    controller = JointController('mixsyn', torque_limit=limit)
    gamma = gamma_dot = 0.0
    angles, saturated = [], 0
    for _ in range(steps):
        out = controller.step(amplitude, 0.0, 0.0, gamma, gamma_dot, PERIOD)
        saturated += out.saturated
        acceleration = out.torque / I_HAT
        gamma += gamma_dot * PERIOD + 0.5 * acceleration * PERIOD * PERIOD
        gamma_dot += acceleration * PERIOD
        angles.append(gamma)
    return np.array(angles), saturated


def _settling_time(angles, target, band=0.02):
    outside = np.nonzero(np.abs(angles - target) > band * target)[0]
    return (outside[-1] + 1) * PERIOD if len(outside) else 0.0


@pytest.mark.parametrize('limit', [10.0, 20.0])
def test_anti_windup_keeps_a_saturated_step_close_to_the_linear_one(monkeypatch, limit):
    # Measured (0.3 rad step, I = I_hat, 2 % band): linear 23 % overshoot, 1.01 s; 10 N m:
    # 19 %, 1.24 s; 20 N m: 18 %, 1.20 s.  Without it (the integrator clamp alone): 29 % and
    # 24 %.
    steps = int(3.0 / PERIOD)
    linear, _ = _step_run(1e6, steps)
    limited, saturated = _step_run(limit, steps)
    assert saturated > 20  # the limit is active during the rise
    monkeypatch.setattr(MixsynLaw, 'next_state', _no_anti_windup(MixsynLaw.next_state))
    wound, _ = _step_run(limit, steps)
    settle = {name: _settling_time(run, 0.3) for name, run in (
        ('linear', linear), ('limited', limited), ('wound', wound))}
    overshoot = {name: (np.max(run) - 0.3) / 0.3 for name, run in (
        ('linear', linear), ('limited', limited), ('wound', wound))}
    print(limit, 'settling', settle, 'overshoot', overshoot)
    assert overshoot['limited'] < overshoot['linear']
    assert overshoot['limited'] < overshoot['wound'] - 0.04
    assert settle['limited'] < 1.3 * settle['linear']


def _no_anti_windup(next_state):
    def plain(self, error, excess, dt, limit, hold_integral):
        return next_state(self, error, 0.0, dt, limit, hold_integral)  # never "saturated"
    return plain


def test_held_integrator_does_not_move():
    controller = JointController('mixsyn')
    controller.step(0.1, 0.0, 0.0, 0.0, 0.0, PERIOD)
    law = controller.mixsyn
    index = law.design.integrator_index
    before = law.state[index]
    for _ in range(100):
        controller.step(0.1, 0.0, 0.0, 0.0, 0.0, PERIOD, hold_integral=True)
    assert law.state[index] == before
    controller.step(0.1, 0.0, 0.0, 0.0, 0.0, PERIOD)
    assert law.state[index] != before


@pytest.mark.parametrize('previous', ['pd', 'pid', 'hinf'])
def test_switch_to_mixsyn_is_bumpless(previous):
    controller = JointController(previous)
    for k in range(300):  # track a slow ramp with a steady error
        out = controller.step(0.001 * k, 0.5, 0.0, 0.001 * k - 0.01, 0.5, PERIOD)
    controller.configure(controller_type='mixsyn')
    k = 300
    first = controller.step(0.001 * k, 0.5, 0.0, 0.001 * k - 0.01, 0.5, PERIOD)
    # The error is the same as the last one: the first torque repeats the last torque.
    assert first.torque == pytest.approx(out.torque, abs=1e-6)


def test_switch_from_mixsyn_to_pid_repeats_the_torque():
    controller = JointController('mixsyn')
    for k in range(300):
        out = controller.step(0.3, 0.0, 0.0, 0.25, 0.0, PERIOD)
    controller.configure(controller_type='pid')
    assert controller.step(0.3, 0.0, 0.0, 0.25, 0.0, PERIOD).torque == pytest.approx(
        out.torque, abs=1e-6)


def test_new_mixsyn_design_while_active_is_bumpless():
    controller = JointController('mixsyn')
    for _ in range(300):
        out = controller.step(0.3, 0.0, 0.0, 0.28, 0.0, PERIOD)
    old = controller.mixsyn
    controller.configure(inertia_estimate=0.5)
    assert controller.mixsyn is not old
    assert controller.step(0.3, 0.0, 0.0, 0.28, 0.0, PERIOD).torque == pytest.approx(
        out.torque, abs=1e-6)
    controller.configure(torque_limit=30.0)  # no new design: the state is kept
    assert controller.mixsyn.design is mixsyn_design(0.5, PERIOD)
