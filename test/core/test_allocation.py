"""Tests of force allocation (eqs. 6, 8-10) against closed forms and independent solvers."""

import math

from hypothesis import given, settings
from hypothesis import strategies as st
import numpy as np
import pytest
from scipy.optimize import linprog, minimize_scalar

from dualjoint_ros.core.allocation import (
    allocate,
    allocate_single,
    Allocation,
    AllocationError,
    min_inf_norm,
    min_two_norm,
    MODES,
    null_space_unit,
)
from dualjoint_ros.core.geometry import Geometry

GEOMETRY = Geometry()
PSI = GEOMETRY.psi
F_MAX = 510.0

gammas = st.floats(0.05, PSI - 0.05)
fractions = st.floats(-1.0, 1.0)
modes = st.sampled_from(MODES)
weights = st.floats(0.0, 1.0)
preloads = st.floats(-300.0, 300.0)


def attainable(j_1, j_2, limit=F_MAX):
    return limit * (abs(j_1) + abs(j_2))


def mode_solution(j_1, j_2, gamma, tau, mode, weight, preload):
    """Return the mode's own unconstrained solution, built from the public pieces."""
    if mode == 'two_norm':
        return np.array(min_two_norm(j_1, j_2, tau))
    if mode == 'inf_norm':
        return np.array(min_inf_norm(j_1, j_2, tau))
    if mode == 'blend':
        return (np.array(min_two_norm(j_1, j_2, weight * tau))
                + np.array(min_inf_norm(j_1, j_2, (1.0 - weight) * tau)))
    return np.array(min_two_norm(j_1, j_2, tau)) + preload * np.array(
        null_space_unit(j_1, j_2, gamma))


# ---------------------------------------------------------------- closed forms (eqs. 8-10)

@settings(max_examples=300, deadline=None)
@given(gammas, fractions, modes, weights, preloads)
def test_every_mode_delivers_the_torque(gamma, fraction, mode, weight, preload):
    j_1, j_2 = GEOMETRY.jacobian(gamma)
    tau = fraction * attainable(j_1, j_2)
    result = allocate(j_1, j_2, gamma, tau, mode, F_MAX, weight, preload)
    assert isinstance(result, Allocation)
    assert j_1 * result.f_1 + j_2 * result.f_2 == pytest.approx(tau, abs=1e-9)
    assert result.torque == pytest.approx(tau, abs=1e-9)


@settings(max_examples=200, deadline=None)
@given(gammas, st.floats(-40.0, 40.0))
def test_eq8_and_eq9_solve_eq6(gamma, tau):
    j_1, j_2 = GEOMETRY.jacobian(gamma)
    for f_1, f_2 in (min_two_norm(j_1, j_2, tau), min_inf_norm(j_1, j_2, tau)):
        assert j_1 * f_1 + j_2 * f_2 == pytest.approx(tau, abs=1e-9)


@settings(max_examples=60, deadline=None)
@given(gammas, st.floats(-40.0, 40.0).filter(lambda x: abs(x) > 1e-3))
def test_eq8_is_the_least_two_norm_solution(gamma, tau):
    j_1, j_2 = GEOMETRY.jacobian(gamma)
    f = np.array(min_two_norm(j_1, j_2, tau))
    n = np.array(null_space_unit(j_1, j_2, gamma))
    best = minimize_scalar(lambda s: np.sum((f + s * n) ** 2), bracket=(-100.0, 100.0),
                           method='brent', options={'xtol': 1e-12})
    assert abs(best.x) < 1e-6 * max(1.0, np.linalg.norm(f))
    assert np.linalg.norm(f) <= math.sqrt(best.fun) + 1e-9


@settings(max_examples=60, deadline=None)
@given(gammas, st.floats(-40.0, 40.0).filter(lambda x: abs(x) > 1e-3))
def test_eq9_equals_the_linear_programme_optimum(gamma, tau):
    j_1, j_2 = GEOMETRY.jacobian(gamma)
    # Variables (f_1, f_2, t): minimise t subject to -t <= f_i <= t and J^T f = tau.
    result = linprog(c=[0.0, 0.0, 1.0],
                     A_ub=[[1, 0, -1], [-1, 0, -1], [0, 1, -1], [0, -1, -1]], b_ub=[0] * 4,
                     A_eq=[[j_1, j_2, 0.0]], b_eq=[tau],
                     bounds=[(None, None)] * 3, method='highs')
    assert result.status == 0
    f = np.array(min_inf_norm(j_1, j_2, tau))
    assert np.max(np.abs(f)) == pytest.approx(result.x[2], rel=1e-7)
    assert f == pytest.approx(result.x[:2], rel=1e-6, abs=1e-6)
    assert abs(f[0]) == pytest.approx(abs(f[1]), rel=1e-12)


def test_eq9_sign_of_zero_is_zero():
    j_1, j_2 = GEOMETRY.jacobian(0.0)
    assert j_1 == 0.0
    f_1, f_2 = min_inf_norm(j_1, j_2, 5.0)
    assert f_1 == 0.0
    assert f_2 == pytest.approx(5.0 / j_2, rel=1e-12)


@settings(max_examples=300, deadline=None)
@given(st.floats(PSI - math.pi + 1e-3, math.pi - 1e-3))
def test_null_space_vector_matches_eq10_and_is_null(gamma):
    j_1, j_2 = GEOMETRY.jacobian(gamma)
    n_1, n_2 = null_space_unit(j_1, j_2, gamma)
    assert j_1 * n_1 + j_2 * n_2 == pytest.approx(0.0, abs=1e-15)
    assert math.hypot(n_1, n_2) == pytest.approx(1.0, rel=1e-12)
    if min(abs(j_1), abs(j_2)) > 1e-100:  # eq. (10) as printed divides by j_i
        if gamma > 0.0:
            paper = (j_2 / math.hypot(j_1, j_2), -(1.0 + j_2 ** 2 / j_1 ** 2) ** -0.5)
        else:
            paper = (-(1.0 + j_1 ** 2 / j_2 ** 2) ** -0.5, (1.0 + j_2 ** 2 / j_1 ** 2) ** -0.5)
        assert (n_1, n_2) == pytest.approx(paper, rel=1e-9, abs=1e-15)


@settings(max_examples=200, deadline=None)
@given(st.floats(-math.pi, math.pi), st.floats(-0.1, 0.1, allow_subnormal=False),
       st.floats(-0.1, 0.1, allow_subnormal=False))
def test_null_space_vector_is_null_for_any_inputs(gamma, j_1, j_2):
    # Subnormal moment arms (below 1e-308 m/rad) lose the precision of |J| itself.
    if math.hypot(j_1, j_2) == 0.0:
        return
    n_1, n_2 = null_space_unit(j_1, j_2, gamma)
    assert j_1 * n_1 + j_2 * n_2 == pytest.approx(0.0, abs=1e-15)
    assert math.hypot(n_1, n_2) == pytest.approx(1.0, rel=1e-12)


def test_null_space_vector_at_the_dead_centres():
    for gamma in (0.0, PSI):
        j_1, j_2 = GEOMETRY.jacobian(gamma)
        n_1, n_2 = null_space_unit(j_1, j_2, gamma)
        assert j_1 * n_1 + j_2 * n_2 == pytest.approx(0.0, abs=1e-18)
        assert math.hypot(n_1, n_2) == pytest.approx(1.0)


@settings(max_examples=100, deadline=None)
@given(gammas, preloads)
def test_preload_makes_no_torque(gamma, preload):
    j_1, j_2 = GEOMETRY.jacobian(gamma)
    result = allocate(j_1, j_2, gamma, 0.0, 'preload', F_MAX, preload_force=preload)
    assert result.torque == pytest.approx(0.0, abs=1e-12)
    assert math.hypot(result.f_1, result.f_2) == pytest.approx(abs(preload), rel=1e-12)
    assert not result.saturated
    with_torque = allocate(j_1, j_2, gamma, 10.0, 'preload', F_MAX, preload_force=preload)
    plain = allocate(j_1, j_2, gamma, 10.0, 'two_norm', F_MAX)
    if not with_torque.saturated:
        assert with_torque.torque == pytest.approx(plain.torque, abs=1e-12)


def test_blend_end_points_are_the_two_norms():
    gamma = 0.6
    j_1, j_2 = GEOMETRY.jacobian(gamma)
    for weight, reference in ((1.0, min_two_norm), (0.0, min_inf_norm)):
        result = allocate(j_1, j_2, gamma, 12.0, 'blend', F_MAX, weight)
        assert (result.f_1, result.f_2) == pytest.approx(reference(j_1, j_2, 12.0), rel=1e-12)


# ---------------------------------------------------------------- saturation-aware allocation

@settings(max_examples=300, deadline=None)
@given(gammas, st.floats(-1.5, 1.5), modes, weights, preloads)
def test_saturation_never_exceeds_the_limit_and_keeps_tau_when_attainable(
        gamma, fraction, mode, weight, preload):
    j_1, j_2 = GEOMETRY.jacobian(gamma)
    peak = attainable(j_1, j_2)
    tau = fraction * peak
    result = allocate(j_1, j_2, gamma, tau, mode, F_MAX, weight, preload)
    assert abs(result.f_1) <= F_MAX and abs(result.f_2) <= F_MAX
    own = mode_solution(j_1, j_2, gamma, tau, mode, weight, preload)
    if np.max(np.abs(own)) <= F_MAX:
        assert not result.saturated
        assert (result.f_1, result.f_2) == pytest.approx(tuple(own), rel=1e-12, abs=1e-12)
    else:
        assert result.saturated
    if abs(tau) <= peak:
        assert result.torque == pytest.approx(tau, abs=1e-9)
    else:
        assert result.torque == pytest.approx(math.copysign(peak, tau), rel=1e-12)
        assert result.f_1 == math.copysign(F_MAX, j_1 * tau)
        assert result.f_2 == math.copysign(F_MAX, j_2 * tau)


@settings(max_examples=60, deadline=None)
@given(gammas, st.floats(-1.0, 1.0), modes, weights, preloads)
def test_saturation_moves_the_least_along_the_null_space(gamma, fraction, mode, weight,
                                                        preload):
    j_1, j_2 = GEOMETRY.jacobian(gamma)
    tau = fraction * attainable(j_1, j_2)
    own = mode_solution(j_1, j_2, gamma, tau, mode, weight, preload)
    if np.max(np.abs(own)) <= F_MAX:
        return
    n = np.array(null_space_unit(j_1, j_2, gamma))
    p = np.array(min_two_norm(j_1, j_2, tau))
    s_own = float(n @ own)
    # Variables (s, u): minimise u >= |s - s_own| subject to |p_i + s n_i| <= F_MAX.
    lp = linprog(c=[0.0, 1.0],
                 A_ub=[[1, -1], [-1, -1], [n[0], 0], [-n[0], 0], [n[1], 0], [-n[1], 0]],
                 b_ub=[s_own, -s_own, F_MAX - p[0], F_MAX + p[0], F_MAX - p[1], F_MAX + p[1]],
                 bounds=[(None, None), (None, None)], method='highs')
    assert lp.status == 0
    result = allocate(j_1, j_2, gamma, tau, mode, F_MAX, weight, preload)
    expected = p + lp.x[0] * n
    assert (result.f_1, result.f_2) == pytest.approx(tuple(expected), abs=1e-6)


def test_attainable_torque_and_clipping_at_30_degrees():
    gamma = math.radians(30.0)
    j_1, j_2 = GEOMETRY.jacobian(gamma)
    peak = attainable(j_1, j_2)
    # Plain clipping of the 2-norm solution (as PX4's pseudo-inverse allocator does).
    clipped = np.clip(min_two_norm(j_1, j_2, peak), -F_MAX, F_MAX)
    clipped_torque = j_1 * clipped[0] + j_2 * clipped[1]
    # Uniform scaling of the 2-norm solution down to the limit.
    scaled_torque = F_MAX * (j_1 ** 2 + j_2 ** 2) / max(abs(j_1), abs(j_2))
    result = allocate(j_1, j_2, gamma, peak, 'two_norm', F_MAX)
    print(f'\ngamma = 30 deg, F_max = 510 N: j = ({j_1:.5f}, {j_2:.5f}) m/rad; attainable '
          f'{peak:.2f} N m; clipped 2-norm {clipped_torque:.2f} N m; uniformly scaled '
          f'2-norm {scaled_torque:.2f} N m; saturation-aware {result.torque:.2f} N m')
    assert peak == pytest.approx(39.4, abs=0.05)  # physics.md: 39.4 N m attainable
    assert clipped_torque == pytest.approx(35.4, abs=0.05)  # physics.md: 35.4 N m clipped
    assert result.torque == pytest.approx(peak, rel=1e-12)
    assert result.saturated
    assert (result.f_1, result.f_2) == pytest.approx((F_MAX, -F_MAX), rel=1e-12)
    assert scaled_torque < clipped_torque < peak
    over = allocate(j_1, j_2, gamma, 50.0, 'inf_norm', F_MAX)
    assert over.torque == pytest.approx(peak, rel=1e-12) and over.saturated


def test_attainable_torque_range_over_the_load_sharing_range():
    peaks = [attainable(*GEOMETRY.jacobian(g)) for g in np.linspace(0.0, PSI, 181)]
    print(f'\nattainable torque over [0, 90] deg: {min(peaks):.1f} to {max(peaks):.1f} N m')
    assert min(peaks) == pytest.approx(25.0, abs=0.5)  # physics.md: 25-41 N m
    assert max(peaks) == pytest.approx(41.0, abs=0.5)


def test_dead_centre_saturation_uses_only_the_working_actuator():
    j_1, j_2 = GEOMETRY.jacobian(0.0)
    peak = attainable(j_1, j_2)
    result = allocate(j_1, j_2, 0.0, 2.0 * peak, 'two_norm', F_MAX)
    assert result.saturated
    assert result.f_1 == 0.0
    assert result.f_2 == math.copysign(F_MAX, j_2)
    assert result.torque == pytest.approx(peak, rel=1e-12)


# ---------------------------------------------------------------- single actuator

def test_allocate_single():
    assert allocate_single(0.04, 8.0, F_MAX) == pytest.approx((200.0, 8.0, False, True))
    force, torque, saturated, arm_ok = allocate_single(-0.04, 30.0, F_MAX)
    assert (force, torque, saturated, arm_ok) == (-F_MAX, pytest.approx(-0.04 * -F_MAX), True,
                                                  True)
    assert allocate_single(5e-4, 1.0, F_MAX) == (0.0, 0.0, True, False)
    assert allocate_single(5e-4, 0.0, F_MAX) == (0.0, 0.0, False, False)
    assert allocate_single(0.0, 1.0, F_MAX, min_moment_arm=0.0) == (0.0, 0.0, True, False)
    assert allocate_single(5e-4, 0.1, F_MAX, min_moment_arm=1e-4)[3]


# ---------------------------------------------------------------- typed errors

@pytest.mark.parametrize('kwargs, pattern', [
    ({'mode': 'bogus'}, r"mode must be one of \('two_norm'"),
    ({'j_1': math.nan}, 'j_1 must be a finite number, got nan'),
    ({'j_2': math.inf}, 'j_2 must be a finite number, got inf'),
    ({'gamma': math.nan}, 'gamma must be a finite number'),
    ({'tau': -math.inf}, 'tau must be a finite number, got -inf'),
    ({'tau': 'ten'}, "tau must be a real number, got 'ten'"),
    ({'force_limit': 0.0}, r'force_limit must be finite and > 0 N, got 0.0'),
    ({'force_limit': -5.0}, 'force_limit must be finite and > 0 N'),
    ({'force_limit': math.nan}, 'force_limit'),
    ({'blend_weight': 1.5}, r'blend_weight must lie in \[0, 1\], got 1.5'),
    ({'blend_weight': -0.1, 'mode': 'two_norm'}, r'blend_weight must lie in \[0, 1\]'),
    ({'preload_force': math.nan, 'mode': 'preload'}, 'preload_force must be a finite number'),
    ({'j_1': 0.0, 'j_2': 0.0}, r'\|J\| must be > 0'),
])
def test_allocate_errors_name_the_argument(kwargs, pattern):
    arguments = {'j_1': 0.03, 'j_2': -0.047, 'gamma': 0.5, 'tau': 10.0, 'mode': 'blend'}
    arguments.update(kwargs)
    with pytest.raises(AllocationError, match=pattern):
        allocate(**arguments)


def test_low_level_errors():
    with pytest.raises(AllocationError, match=r'\|J\| must be > 0'):
        min_two_norm(0.0, 0.0, 1.0)
    with pytest.raises(AllocationError, match=r'\|J\| must be > 0'):
        min_inf_norm(0.0, 0.0, 1.0)
    with pytest.raises(AllocationError, match='min_two_norm needs finite'):
        min_two_norm(0.03, -0.04, math.nan)
    with pytest.raises(AllocationError, match='min_inf_norm needs finite'):
        min_inf_norm(0.03, math.inf, 1.0)
    with pytest.raises(AllocationError, match='null_space_unit needs finite gamma'):
        null_space_unit(0.0, 0.0, 0.3)
    with pytest.raises(AllocationError, match='null_space_unit needs finite gamma'):
        null_space_unit(0.03, -0.04, math.nan)
    with pytest.raises(AllocationError, match='j_healthy must be a finite number'):
        allocate_single(math.nan, 1.0, F_MAX)
    with pytest.raises(AllocationError, match='force_limit must be finite and > 0 N'):
        allocate_single(0.04, 1.0, 0.0)
    with pytest.raises(AllocationError, match='min_moment_arm must be finite and >= 0'):
        allocate_single(0.04, 1.0, F_MAX, min_moment_arm=-1.0)
    with pytest.raises(AllocationError, match='tau must be a real number'):
        allocate_single(0.04, None, F_MAX)


def test_huge_inputs_never_give_nan():
    j_1, j_2 = GEOMETRY.jacobian(0.5)
    for tau in (1e300, -1e300):
        result = allocate(j_1, j_2, 0.5, tau, 'preload', F_MAX, preload_force=1e300)
        assert all(math.isfinite(x) for x in (result.f_1, result.f_2, result.torque))
        assert result.torque == pytest.approx(math.copysign(attainable(j_1, j_2), tau))
