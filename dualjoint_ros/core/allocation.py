"""
Allocation of a joint torque to the two actuator forces (eqs. 6, 8-10).

tau = J^T f = j_1 f_1 + j_2 f_2 (eq. 6) has a line of solutions
f = J tau / |J|^2 + s n, with n the unit null-space vector of J^T (eq. 10).  The modes pick a
point on that line: minimum 2-norm (eq. 8), minimum infinity-norm (eq. 9), a blend of the two
(the paper's "range of solutions"), or the 2-norm solution plus a pre-load along n.
``allocate`` then keeps |f_i| <= F_max by moving along the line, so the torque stays exact
whenever it is attainable **[estimate, standard technique; physics.md]**.

Everything here is plain scalar Python, cheap enough for every control sample
(see scripts/benchmark_allocation.py).
"""

from dataclasses import dataclass
import math

from dualjoint_ros.core.errors import ConfigurationError

__all__ = [
    'Allocation',
    'AllocationError',
    'MODES',
    'allocate',
    'allocate_single',
    'allocate_with_failures',
    'min_inf_norm',
    'min_two_norm',
    'null_space_unit',
]

MODES = ('two_norm', 'inf_norm', 'blend', 'preload')

_isfinite = math.isfinite


class AllocationError(ConfigurationError):
    """An allocation input is invalid (names the argument and the constraint)."""


@dataclass(frozen=True, slots=True)
class Allocation:
    """Actuator forces f_1, f_2 (N), delivered torque J^T f (N m), saturation flag."""

    f_1: float
    f_2: float
    torque: float
    saturated: bool


def _sgn(x):
    """Return the sign of x with sgn(0) = 0."""
    return (x > 0.0) - (x < 0.0)


def min_two_norm(j_1, j_2, tau):
    """
    Return the minimum 2-norm forces (f_1, f_2) in N for torque tau in N m (eq. 8).

    f = J tau / (j_1^2 + j_2^2): no internal (non-working) force in the structure.
    """
    norm2 = j_1 * j_1 + j_2 * j_2
    if not norm2 > 0.0:
        raise AllocationError(f'|J| must be > 0, got j_1={j_1!r}, j_2={j_2!r}')
    scale = tau / norm2
    f_1, f_2 = scale * j_1, scale * j_2
    if not (_isfinite(f_1) and _isfinite(f_2)):
        raise AllocationError(f'min_two_norm needs finite j_1, j_2, tau, got {j_1!r}, '
                              f'{j_2!r}, {tau!r}')
    return f_1, f_2


def min_inf_norm(j_1, j_2, tau):
    """
    Return the minimum infinity-norm forces (f_1, f_2) in N for torque tau (eq. 9).

    f_i = tau sgn(j_i) / (|j_1| + |j_2|), with sgn(0) = 0: equal magnitudes, the smallest
    possible peak force (it reaches the attainable torque F_max (|j_1| + |j_2|)).
    """
    total = abs(j_1) + abs(j_2)
    if not total > 0.0:
        raise AllocationError(f'|J| must be > 0, got j_1={j_1!r}, j_2={j_2!r}')
    scale = tau / total
    f_1, f_2 = scale * _sgn(j_1), scale * _sgn(j_2)
    if not (_isfinite(f_1) and _isfinite(f_2) and _isfinite(total)):
        raise AllocationError(f'min_inf_norm needs finite j_1, j_2, tau, got {j_1!r}, '
                              f'{j_2!r}, {tau!r}')
    return f_1, f_2


def null_space_unit(j_1, j_2, gamma):
    """
    Return the unit vector (n_1, n_2) of the null space of J^T (eq. 10), for pre-loads.

    Written in a form algebraically equivalent to eq. (10) that never divides by j_i:
    gamma > 0: [j_2, -|j_1|] / |J|; gamma <= 0: [-|j_2|, |j_1|] / |J|.  Both cases equal
    [j_2, -j_1] / |J| where the signs eq. (10) assumes hold (j_1 >= 0 for gamma > 0;
    j_1 <= 0 and j_2 <= 0 for gamma <= 0; i.e. on gamma in (psi - pi, pi)).  Elsewhere, or for
    j inconsistent with gamma, eq. (10) is not a null vector and [j_2, -j_1] / |J| is returned,
    so J^T n = 0 always.
    """
    norm = math.hypot(j_1, j_2)
    if not (norm > 0.0 and _isfinite(norm) and _isfinite(gamma)):
        raise AllocationError(f'null_space_unit needs finite gamma and j with |J| > 0, got '
                              f'j_1={j_1!r}, j_2={j_2!r}, gamma={gamma!r}')
    if gamma > 0.0:
        if j_1 >= 0.0:
            return j_2 / norm, -abs(j_1) / norm
    elif j_1 <= 0.0 and j_2 <= 0.0:
        return -abs(j_2) / norm, abs(j_1) / norm
    return j_2 / norm, -j_1 / norm


def _bad(name, value):
    return AllocationError(f'{name} must be a finite number, got {value!r}')


def _not_a_number(**arguments):
    """Return the AllocationError for the first argument that is not a real number."""
    for name, value in arguments.items():
        try:
            math.isfinite(value)
        except TypeError:
            return AllocationError(f'{name} must be a real number, got {value!r}')
    return AllocationError('arguments must be real numbers')


def allocate(j_1, j_2, gamma, tau, mode='two_norm', force_limit=510.0, blend_weight=0.5,
             preload_force=0.0):
    """
    Return the saturation-aware Allocation of torque tau (N m) in the chosen mode.

    Modes: 'two_norm' (eq. 8), 'inf_norm' (eq. 9), 'blend' (alpha tau by eq. 8 plus
    (1 - alpha) tau by eq. 9, alpha = blend_weight in [0, 1]), 'preload' (eq. 8 plus
    preload_force * n, eq. 10).  Every solution is f = J tau / |J|^2 + s n; the limits
    |f_i| <= force_limit give an interval for s, and the s nearest the mode's own (n . f_mode)
    is used, so tau stays exact.  If |tau| > force_limit (|j_1| + |j_2|) the largest torque of
    the right sign is delivered (f_i = force_limit sgn(j_i) sgn(tau)).  ``saturated`` is True
    whenever the mode's own solution had to be changed.  force_limit default 510 N **[paper]**.
    """
    if mode not in MODES:
        raise AllocationError(f'mode must be one of {MODES}, got {mode!r}')
    try:
        if not _isfinite(j_1):
            raise _bad('j_1', j_1)
        if not _isfinite(j_2):
            raise _bad('j_2', j_2)
        if not _isfinite(gamma):
            raise _bad('gamma', gamma)
        if not _isfinite(tau):
            raise _bad('tau', tau)
        if not (_isfinite(force_limit) and force_limit > 0.0):
            raise AllocationError(f'force_limit must be finite and > 0 N, got {force_limit!r}')
        if not (_isfinite(blend_weight) and 0.0 <= blend_weight <= 1.0):
            raise AllocationError(f'blend_weight must lie in [0, 1], got {blend_weight!r}')
        if not _isfinite(preload_force):
            raise _bad('preload_force', preload_force)
    except TypeError:
        raise _not_a_number(j_1=j_1, j_2=j_2, gamma=gamma, tau=tau, force_limit=force_limit,
                            blend_weight=blend_weight, preload_force=preload_force) from None
    norm2 = j_1 * j_1 + j_2 * j_2
    if not norm2 > 0.0:
        raise AllocationError(f'|J| must be > 0 (rank 1), got j_1={j_1!r}, j_2={j_2!r}')
    n_1, n_2 = null_space_unit(j_1, j_2, gamma)
    scale = tau / norm2
    p_1, p_2 = scale * j_1, scale * j_2  # eq. (8): the particular solution, s = 0
    if mode == 'two_norm':
        f_1, f_2 = p_1, p_2
    elif mode == 'inf_norm':
        f_1, f_2 = min_inf_norm(j_1, j_2, tau)
    elif mode == 'blend':
        i_1, i_2 = min_inf_norm(j_1, j_2, (1.0 - blend_weight) * tau)
        f_1, f_2 = blend_weight * p_1 + i_1, blend_weight * p_2 + i_2
    else:
        f_1, f_2 = p_1 + preload_force * n_1, p_2 + preload_force * n_2
    limit = force_limit
    if -limit <= f_1 <= limit and -limit <= f_2 <= limit:
        return Allocation(f_1, f_2, j_1 * f_1 + j_2 * f_2, False)
    # Interval of s with |p_i + s n_i| <= limit for both i.
    low, high = -math.inf, math.inf
    for p, n in ((p_1, n_1), (p_2, n_2)):
        if n > 0.0:
            low, high = max(low, (-limit - p) / n), min(high, (limit - p) / n)
        elif n < 0.0:
            low, high = max(low, (limit - p) / n), min(high, (-limit - p) / n)
        elif abs(p) > limit:
            low, high = math.inf, -math.inf
    if low <= high and _isfinite(p_1) and _isfinite(p_2):
        s = n_1 * f_1 + n_2 * f_2  # finite: p is, and so are the mode's terms added to it
        s = low if s < low else high if s > high else s
        f_1 = min(max(p_1 + s * n_1, -limit), limit)  # clamp only removes rounding
        f_2 = min(max(p_2 + s * n_2, -limit), limit)
    else:
        sign = _sgn(tau)
        f_1, f_2 = limit * _sgn(j_1) * sign, limit * _sgn(j_2) * sign
    return Allocation(f_1, f_2, j_1 * f_1 + j_2 * f_2, True)


def allocate_single(j_healthy, tau, force_limit, min_moment_arm=1e-3):
    """
    Return (force, torque_delivered, saturated, arm_ok) with one healthy actuator.

    Used when the other actuator has failed: f = tau / j_healthy clamped to +-force_limit.
    Near the healthy actuator's dead centre (|j_healthy| < min_moment_arm, m/rad) it cannot
    make torque: force 0, arm_ok False (saturated is then True if tau != 0).
    """
    try:
        if not _isfinite(j_healthy):
            raise _bad('j_healthy', j_healthy)
        if not _isfinite(tau):
            raise _bad('tau', tau)
        if not (_isfinite(force_limit) and force_limit > 0.0):
            raise AllocationError(f'force_limit must be finite and > 0 N, got {force_limit!r}')
        if not (_isfinite(min_moment_arm) and min_moment_arm >= 0.0):
            raise AllocationError(f'min_moment_arm must be finite and >= 0 m/rad, got '
                                  f'{min_moment_arm!r}')
    except TypeError:
        raise _not_a_number(j_healthy=j_healthy, tau=tau, force_limit=force_limit,
                            min_moment_arm=min_moment_arm) from None
    if abs(j_healthy) < min_moment_arm or j_healthy == 0.0:
        return 0.0, 0.0, tau != 0.0, False
    force = tau / j_healthy
    saturated = abs(force) > force_limit
    if saturated:
        force = math.copysign(force_limit, force)
    return force, j_healthy * force, saturated, True


def allocate_with_failures(j_1, j_2, gamma, tau, failed_1, failed_2, mode='two_norm',
                           force_limit=510.0, blend_weight=0.5, preload_force=0.0):
    """
    Return (Allocation, arm_ok): ``allocate`` with both actuators, else the healthy one alone.

    One actuator failed: ``allocate_single`` on the other (arm_ok False near its dead centre);
    both failed: (None, True), no force to allocate: the valves are to be centred, so the
    pistons hold on their oil columns (zero force would let the joint go limp).  This is the
    allocator node's rule, shared with the closed-loop simulation.
    """
    if failed_1 and failed_2:
        return None, True
    if failed_1 or failed_2:
        force, torque, saturated, arm_ok = allocate_single(j_2 if failed_1 else j_1, tau,
                                                           force_limit)
        forces = (0.0, force) if failed_1 else (force, 0.0)
        return Allocation(forces[0], forces[1], torque, saturated), arm_ok
    return allocate(j_1, j_2, gamma, tau, mode, force_limit, blend_weight, preload_force), True
