"""
Mixed-sensitivity H-infinity synthesis for the joint (controller_type ``mixsyn``).

The paper ends section 4 saying the robustness/performance trade-off between its PID and its
lead "would be best addressed" by a synthesis that optimises both at once.  This module makes
that design with python-control and slycot (``augw`` + ``hinfsyn``, the two calls ``mixsyn``
is made of) and hands the per-sample law in ``control_law`` a plain-float continuous
controller (A, B, C, D) in real modal form, which it discretises with Tustin at the loop rate.

The problem (all **[estimate]**, reasons in ``design_weights``):

- plant G0(s) = k0 / (I_hat (s + eps)^2) * 1 / (s / (2 pi f_a) + 1): the double integrator of
  eq. (11) with its two poles shifted to -eps (slycot's sb10ad needs a generalized plant with
  no pole on the imaginary axis; on the bare 1 / (I_hat s^2) it was seen to spin), the
  nominal actuator force lag, and the gain k0 at the centre of the covered inertia range;
- W1 on S (tracking and disturbance rejection, with a near-integrator), W2 on K S (effort),
  W3 on T (multiplicative uncertainty: the inertia range and the unmodelled actuator roll-off);
- one more input, a torque disturbance d at the plant input weighted by Wd: the plain
  S / KS / T problem cancels the plant's slow poles at -eps with controller zeros, which leaves
  a controller with a DC gain of about 0.1 N m/rad (a constant torque disturbance, eq. 11,
  would then leave an error of 10 rad per N m).  Weighting S G as well forces K ~ 1 / s below
  the bandwidth: integral action, as the robust servomechanism argument of section 4 asks.

After synthesis: modes faster than ``FAST_MODE_FACTOR`` times the loop's Nyquist frequency are
residualised (their DC gain kept), balanced truncation removes further states only while the
controller's frequency response up to the Nyquist frequency moves by less than
``REDUCTION_TOLERANCE``, and the controller's slowest pole (W1's pole at -A omega_b, the
stand-in for an integrator) is moved to exactly 0: the final controller has a pole at s = 0,
so a constant disturbance torque leaves zero steady error on the true double integrator.
Every synthesis call is guarded (``check_problem``); a design that fails is refused with
``MixsynDesignError`` (a ``ControllerConfigError``, so the node refuses the parameter set).
"""

import contextlib
import ctypes
from dataclasses import dataclass
import functools
import math
import warnings

import control
import numpy as np

from dualjoint_ros.core.control_law import (
    ControllerConfigError,
    mixsyn_settings,
    require_positive,
)

__all__ = [
    'FAST_MODE_FACTOR',
    'MixsynDesign',
    'MixsynDesignError',
    'PLANT_SHIFT',
    'REDUCTION_TOLERANCE',
    'check_problem',
    'design_weights',
    'generalized_plant',
    'mixsyn_design',
]

PLANT_SHIFT = 0.01
"""rad/s: the double integrator's poles are moved to -PLANT_SHIFT for the synthesis (two
decades below the lowest bandwidth allowed, 1 rad/s)."""

FAST_MODE_FACTOR = 100.0
"""Modes faster than this times the Nyquist frequency pi / T are residualised."""

REDUCTION_TOLERANCE = 1e-3
"""Largest relative change of K(jw) up to the Nyquist frequency that a reduction may cause."""

_AXIS_TOLERANCE = 1e-9  # |Re p| below this (relative to max(1, |p|)) counts as on the jw axis
_GAMMA_MAX = 10.0  # a larger gamma: the weights are missed more than 10-fold; refused


class MixsynDesignError(ControllerConfigError):
    """The mixed-sensitivity problem is ill-posed, or its solution is refused (with the reason)."""


@dataclass(frozen=True)
class MixsynDesign:
    """
    One mixsyn design: the controller as plain floats, and what the synthesis reported.

    ``a``, ``b``, ``c``, ``d``: the final continuous controller K(s) from the error (rad) to
    torque (N m) in real modal form, tuples of floats (``a`` n x n, ``b`` n, ``c`` n);
    ``integrator_index``: the state whose mode is the integrator (a[i][i] == 0, decoupled);
    ``gamma``: the H-infinity norm achieved by the synthesis (before reduction);
    ``synthesis_order``, ``order``: states of the synthesized and of the final controller;
    ``reduction_error``: the largest relative change of K(jw) from 10 A omega_b up to pi / T
    that the residualisation and the balanced truncation made (not counting the integrator,
    which changes K by A omega_b / w); ``settings``:
    the validated settings the design was made from (inertia_estimate, sample_period, mixsyn_*).
    """

    a: tuple
    b: tuple
    c: tuple
    d: float
    integrator_index: int
    gamma: float
    synthesis_order: int
    order: int
    reduction_error: float
    settings: tuple

    def controller(self):
        """Return the final continuous controller as a python-control StateSpace."""
        n = len(self.b)
        return control.ss(np.array(self.a, dtype=float).reshape(n, n),
                          np.array(self.b, dtype=float).reshape(n, 1),
                          np.array(self.c, dtype=float).reshape(1, n), [[self.d]])

    def weights(self):
        """Return the (G0, W1, W2, W3, Wd) of this design, as ``design_weights``."""
        settings = dict(self.settings)
        return design_weights(settings.pop('inertia_estimate'), **{
            name: value for name, value in settings.items() if name != 'sample_period'})


def design_weights(inertia_estimate, **weights):
    """
    Return (G0, W1, W2, W3, Wd): the shifted design plant, the three weights and Wd (N m / rad).

    Keyword arguments: the ``mixsyn_*`` settings (defaults MIXSYN_DEFAULTS).  With omega_b =
    ``mixsyn_bandwidth``, M = ``mixsyn_peak_sensitivity``, A = ``mixsyn_dc_sensitivity``:

    - W1(s) = (s / M + omega_b) / (s + A omega_b): |S| <= gamma / |W1| asks |S| below A at DC,
      crossing 1 near omega_b, and a peak |S| below M (a classical robustness bound: distance of
      L(jw) to -1 at least 1 / M).  omega_b defaults to 10 rad/s, the loop then crosses over
      near 16 rad/s, the lead's omega_a = 15 rad/s the paper chose "to prevent the onset of
      nonlinear instability in the hydraulic actuators".  The pole at -A omega_b stands in for
      the integrator (moved to 0 after the synthesis).
    - W2 = ``mixsyn_effort_weight`` (rad per N m, constant): bounds |K S|, the torque per rad of
      reference or noise.  Small (1e-3) so that W3, not W2, limits the bandwidth.
    - W3(s) = r (s / omega_u + 1) / (s / (10 omega_u) + 1), omega_u = 2 pi
      ``mixsyn_uncertainty_corner_hz``: multiplicative uncertainty of the plant.  The inertia
      range I / I_hat in [q_min, q_max] (``mixsyn_inertia_ratio_min/max``) is a plant gain
      k = I_hat / I in [1 / q_max, 1 / q_min]; about the centre k0 of that interval it is a
      multiplicative error of radius r = (k_max - k_min) / (k_max + k_min) at every frequency
      (0.75 for the paper's two experiments, k in [0.28, 1.97]).  The force loops roll off at
      50 Hz (large amplitude) to 100 Hz (small), amplitude dependent: between the nominal
      f_a lag and a lag at 2 f_a the relative error grows as w / (2 pi 2 f_a) and reaches 0.5;
      the rise of W3 from omega_u (20 Hz) covers both together, and its 10-fold high-frequency
      level covers unmodelled dynamics beyond (the test checks the cover on a grid).
    - Wd = ``mixsyn_disturbance_weight`` I_hat omega_b^2: weights a torque disturbance at the
      plant input, so the cost holds W1 S G Wd: a torque of I_hat omega_b^2 per rad, the
      torque of a PD-like loop at the bandwidth, scaled by the setting.  It sets how fast the
      integral action rejects a torque disturbance (friction, the feedforward's
      (I - I_hat) gamma_ddot_des) and, as for the PID, how much loop-gain decrease (heavier
      load) the loop tolerates.  Default 0.3: of 0.01, 0.03, 0.1, 0.3 (scanned with
      closed_loop.simulate at omega_b = 10 rad/s) the one with the lowest worst-case RMS over
      I / I_hat in [0.1, 3.55] that keeps ||W3 T|| below 1 (0.95: robust stability over W3's
      cover by the small-gain theorem); the slowest closed-loop poles are then near the
      controller zeros at -2.6 +/- 2.4j rad/s (0.01 gave -0.57 +/- 0.56j, too slow).
    - G0: see the module docstring; f_a = ``mixsyn_actuator_hz`` (default 50 Hz, the large-
      amplitude and worst case).
    """
    inertia_estimate = require_positive('inertia_estimate', inertia_estimate, ' kg m^2')
    w = mixsyn_settings(weights)
    omega_b = w['mixsyn_bandwidth']
    k_min, k_max = 1.0 / w['mixsyn_inertia_ratio_max'], 1.0 / w['mixsyn_inertia_ratio_min']
    k0 = 0.5 * (k_min + k_max)
    radius = (k_max - k_min) / (k_max + k_min)
    omega_a = 2.0 * math.pi * w['mixsyn_actuator_hz']
    omega_u = 2.0 * math.pi * w['mixsyn_uncertainty_corner_hz']
    plant = control.tf([k0], np.polymul([inertia_estimate], np.polymul(
        [1.0, PLANT_SHIFT], [1.0, PLANT_SHIFT]))) * control.tf([1.0], [1.0 / omega_a, 1.0])
    w1 = control.tf([1.0 / w['mixsyn_peak_sensitivity'], omega_b],
                    [1.0, w['mixsyn_dc_sensitivity'] * omega_b])
    w2 = control.tf([w['mixsyn_effort_weight']], [1.0])
    w3 = control.tf([radius / omega_u, radius], [1.0 / (10.0 * omega_u), 1.0])
    wd = w['mixsyn_disturbance_weight'] * inertia_estimate * omega_b * omega_b
    return plant, w1, w2, w3, wd


def _poles(system):
    return np.atleast_1d(np.asarray(control.ss(system).poles(), dtype=complex))


def _on_axis(poles):
    return [p for p in poles if abs(p.real) <= _AXIS_TOLERANCE * max(1.0, abs(p))]


def check_problem(plant, w1, w2, w3, wd):
    """
    Refuse (MixsynDesignError) a problem slycot must not be given; return None if well posed.

    Checks: every system SISO, proper and finite; the plant with no pole on the imaginary axis
    (the bare double integrator made sb10ad spin); W1, W2, W3 stable (their poles are
    poles of the generalized plant that no controller can move); W2 with a nonzero
    feedthrough (D12 of full rank) and wd finite and >= 0.
    """
    for name, system in (('plant', plant), ('W1', w1), ('W2', w2), ('W3', w3)):
        if system.ninputs != 1 or system.noutputs != 1:
            raise MixsynDesignError(f'mixsyn: {name} must be SISO')
        if isinstance(system, control.TransferFunction):
            num, den = system.num[0][0], system.den[0][0]
            if len(np.trim_zeros(num, 'f')) > len(np.trim_zeros(den, 'f')):
                raise MixsynDesignError(f'mixsyn: {name} must be proper')
            coefficients = np.concatenate([num, den])
        else:
            coefficients = np.concatenate([np.ravel(m) for m in (
                system.A, system.B, system.C, system.D)])
        if not np.all(np.isfinite(coefficients)):
            raise MixsynDesignError(f'mixsyn: {name} has a non-finite coefficient')
    axis = _on_axis(_poles(plant))
    if axis:
        raise MixsynDesignError(
            f'mixsyn: the plant has poles on the imaginary axis ({axis}): shift them '
            '(1 / (I_hat (s + eps)^2)) or put the integrator in a weight; slycot is not called '
            'on this ill-posed problem')
    for name, weight in (('W1', w1), ('W2', w2), ('W3', w3)):
        unstable = [p for p in _poles(weight) if p.real >= -_AXIS_TOLERANCE * max(1.0, abs(p))]
        if unstable:
            raise MixsynDesignError(
                f'mixsyn: weight {name} must be stable, has poles {unstable}')
    if abs(float(np.ravel(control.ss(w2).D)[0])) <= 0.0:
        raise MixsynDesignError('mixsyn: W2 needs a nonzero high-frequency gain (D12 rank)')
    if not (math.isfinite(wd) and wd >= 0.0):
        raise MixsynDesignError(f'mixsyn: disturbance weight must be finite and >= 0, got {wd}')


def generalized_plant(plant, w1, w2, w3, wd):
    """
    Return the generalized plant: inputs [w, d, u], outputs [W1 e, W2 u, W3 y, e].

    e = w - y, y = G (u + wd d): ``control.augw(plant, w1, w2, w3)`` (the plant ``mixsyn``
    builds) with one more input, the weighted torque disturbance d at the plant input.
    """
    check_problem(plant, w1, w2, w3, wd)
    parts = [
        control.ss(plant, inputs='ug', outputs='y', name='G'),
        control.ss(w1, inputs='e', outputs='z1', name='W1'),
        control.ss(w2, inputs='u', outputs='z2', name='W2'),
        control.ss(w3, inputs='y', outputs='z3', name='W3'),
        control.ss([], [], [], [[wd]], inputs='d', outputs='dw', name='Wd'),
        control.summing_junction(inputs=['u', 'dw'], output='ug', name='sum_u'),
        control.summing_junction(inputs=['w', '-y'], output='e', name='sum_e'),
    ]
    return control.interconnect(parts, inplist=['w', 'd', 'u'],
                                outlist=['z1', 'z2', 'z3', 'e'])


def _openblas_libraries():
    """Return the OpenBLAS libraries loaded in this process (slycot bundles its own)."""
    try:
        with open('/proc/self/maps', encoding='utf-8') as maps:
            paths = {line.split()[-1] for line in maps if 'openblas' in line.lower()}
    except OSError:  # not Linux: leave the threading as it is
        return []
    libraries = []
    for path in sorted(paths):
        try:
            library = ctypes.CDLL(path)
        except OSError:
            continue
        for prefix in ('scipy_openblas', 'scipy_openblas64_', 'openblas'):
            suffix = '64_' if prefix.endswith('64_') else ''
            base = prefix[:-4] if suffix else prefix
            setter = getattr(library, f'{base}_set_num_threads{suffix}', None)
            getter = getattr(library, f'{base}_get_num_threads{suffix}', None)
            if setter is not None and getter is not None:
                libraries.append((setter, getter))
                break
    return libraries


@contextlib.contextmanager
def _single_threaded_blas():
    """
    Run the block with OpenBLAS on one thread, then restore its thread count.

    Measured on this project's 2-core machine under load: sb10ad took 0.09 s on one thread and
    1-8 s with OpenBLAS's default threads (its threads spin waiting for each other on these
    tiny matrices).
    """
    libraries = _openblas_libraries()
    before = [getter() for _, getter in libraries]
    for setter, _ in libraries:
        setter(1)
    try:
        yield
    finally:
        for (setter, _), count in zip(libraries, before, strict=True):
            setter(count)


def _response(system, omega):
    return np.asarray(system(1j * omega, warn_infinite=False), dtype=complex).reshape(-1)


def _modal(controller):
    """
    Return (A, B, C, D) of the real modal form, entries that couple blocks set to 0.

    python-control's modal form leaves round-off (1e-11 next to 300) in the entries between
    its blocks; an entry below 1e-9 (|a_ii| + |a_jj|) is that round-off and is cleared.
    """
    modal, _ = control.canonical_form(controller, 'modal')
    a, b, c, d = (np.array(m, dtype=float) for m in (modal.A, modal.B, modal.C, modal.D))
    scale = np.abs(np.diag(a))
    tiny = np.abs(a) <= 1e-9 * (scale[:, None] + scale[None, :])
    np.fill_diagonal(tiny, False)
    a[tiny] = 0.0
    return a, b, c, d


def _residualise_fast_modes(controller, limit):
    """Return the controller with its modes faster than limit rad/s replaced by their DC gain."""
    a, b, c, d = _modal(controller)
    fast = np.abs(np.diag(a)) > limit
    # A fast complex pair would sit in a 2x2 block; only real fast modes are residualised.
    for i in np.flatnonzero(fast):
        if np.any(a[i, np.arange(len(a)) != i]) or np.any(a[np.arange(len(a)) != i, i]):
            fast[i] = False
    if not np.any(fast):
        return control.ss(a, b, c, d)
    keep = ~fast
    d = d - c[:, fast] @ np.linalg.solve(a[np.ix_(fast, fast)], b[fast, :])
    return control.ss(a[np.ix_(keep, keep)], b[keep, :], c[:, keep], d)


def _with_integrator(controller, slow_limit):
    """
    Return (modal controller with its slowest real pole moved to 0, its index).

    The pole must be real and slower than slow_limit (W1's near-integrator); else refuse.
    """
    a, b, c, d = _modal(controller)
    index = int(np.argmin(np.abs(np.diag(a))))
    off = np.concatenate([np.delete(a[index, :], index), np.delete(a[:, index], index)])
    if np.any(off != 0.0) or abs(a[index, index]) > slow_limit:
        raise MixsynDesignError(
            'mixsyn: the controller has no slow real pole to make an integrator of '
            f'(slowest {a[index, index]:.4g} rad/s, limit {slow_limit:.4g}); refused')
    a[index, index] = 0.0
    return control.ss(a, b, c, d), index


def _closed_loop_poles(controller, inertia, lag_hz):
    plant = control.tf([1.0], [inertia, 0.0, 0.0]) * control.tf(
        [1.0], [1.0 / (2.0 * math.pi * lag_hz), 1.0])
    return np.asarray(control.feedback(control.ss(controller) * control.ss(plant), 1).poles())


@functools.lru_cache(maxsize=32)
def _design(settings):
    values = dict(settings)
    inertia = values['inertia_estimate']
    period = values['sample_period']
    plant, w1, w2, w3, wd = design_weights(inertia, **{
        name: v for name, v in values.items() if name.startswith('mixsyn_')})
    problem = generalized_plant(plant, w1, w2, w3, wd)
    try:
        with warnings.catch_warnings(), _single_threaded_blas():
            warnings.simplefilter('ignore')
            synthesized, _, gamma, _ = control.hinfsyn(problem, 1, 1)
    except (ValueError, ArithmeticError, np.linalg.LinAlgError) as error:
        raise MixsynDesignError(f'mixsyn: synthesis failed, gamma not found ({error})') from None
    gamma = float(gamma)
    if not (math.isfinite(gamma) and gamma < _GAMMA_MAX):
        raise MixsynDesignError(f'mixsyn: synthesis gave gamma = {gamma}; refused')
    nyquist = math.pi / period
    omega = np.logspace(math.log10(10.0 * values['mixsyn_dc_sensitivity']
                                   * values['mixsyn_bandwidth']), math.log10(nyquist), 400)
    full = _response(synthesized, omega)
    reduced = _residualise_fast_modes(synthesized, FAST_MODE_FACTOR * nyquist)
    with warnings.catch_warnings():
        warnings.simplefilter('ignore')
        for order in range(reduced.nstates - 1, 1, -1):
            try:
                candidate = control.balred(reduced, order, method='matchdc')
            except (ValueError, ArithmeticError, np.linalg.LinAlgError):
                break
            if np.max(np.abs(_response(candidate, omega) / full - 1.0)) > REDUCTION_TOLERANCE:
                break
            reduced = candidate
    error = float(np.max(np.abs(_response(reduced, omega) / full - 1.0)))
    final, index = _with_integrator(
        reduced, 2.0 * values['mixsyn_dc_sensitivity'] * values['mixsyn_bandwidth'])
    zeros = np.atleast_1d(np.asarray(final.zeros(), dtype=complex))
    if abs(float(np.ravel(final.D)[0])) == 0.0 or np.any(zeros.real >= 0.0):
        raise MixsynDesignError(
            'mixsyn: the controller needs a feedthrough and zeros in the open left half-plane '
            f'for its anti-windup (zeros {zeros}); refused')
    # The loop must be stable with the true double integrator (not the shifted one), with
    # the nominal lag and with a lag twice as fast (the force loops' 50-100 Hz).
    for lag_hz in (values['mixsyn_actuator_hz'], 2.0 * values['mixsyn_actuator_hz']):
        poles = _closed_loop_poles(final, inertia, lag_hz)
        if not np.all(poles.real < 0.0):
            raise MixsynDesignError(
                f'mixsyn: the designed loop is unstable with I = I_hat and a {lag_hz:g} Hz '
                f'lag (closed-loop pole {max(poles, key=lambda p: p.real):.4g}); refused')
    n = final.nstates
    a = tuple(tuple(float(x) for x in row) for row in np.asarray(final.A).reshape(n, n))
    return MixsynDesign(
        a=a, b=tuple(float(x) for x in np.ravel(final.B)),
        c=tuple(float(x) for x in np.ravel(final.C)), d=float(np.ravel(final.D)[0]),
        integrator_index=index, gamma=gamma, synthesis_order=int(synthesized.nstates),
        order=int(n), reduction_error=error, settings=settings)


def mixsyn_design(inertia_estimate=0.71, sample_period=0.002, **weights):
    """
    Return the MixsynDesign for these settings (cached: the same settings design only once).

    weights: the ``mixsyn_*`` settings (MIXSYN_DEFAULTS, ranges in control_law).  Raises
    ControllerConfigError for a setting out of range, MixsynDesignError when the design is
    refused.  A design takes about 0.1 s; never call it per sample.
    """
    inertia_estimate = require_positive('inertia_estimate', inertia_estimate, ' kg m^2')
    sample_period = require_positive('sample_period', sample_period, ' s')
    values = mixsyn_settings(weights)
    settings = (('inertia_estimate', inertia_estimate), ('sample_period', sample_period),
                *sorted(values.items()))
    return _design(settings)

