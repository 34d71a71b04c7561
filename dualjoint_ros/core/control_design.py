"""
Controller design with python-control (eqs. 11, 17-22): transfer functions and loop margins.

The plant G(s) = 1 / (I s^2) (eq. 11), the PD baseline, the robust servomechanism PID (eq. 17),
the H-infinity weight, optimal sensitivity and lead (eqs. 20-22), a first-order actuator lag and
``loop_margins`` for the classical and H-infinity robustness figures.  The gains come from
``control_law``, which runs the same designs per sample.
"""

import math

import control
import numpy as np

from dualjoint_ros.core.control_law import (
    DEFAULT_OMEGA_A,
    DEFAULT_PD_POLE,
    DEFAULT_PID_POLE,
    pd_gains,
    pid_gains,
    require_positive,
)

__all__ = [
    'actuator_lag',
    'hinf_lead_design',
    'hinf_optimal_sensitivity',
    'hinf_weight',
    'loop_margins',
    'pd_design',
    'pid_design',
    'plant_model',
]


def plant_model(inertia):
    """Return the joint plant G(s) = 1 / (I s^2) from torque to angle (eq. 11)."""
    inertia = require_positive('inertia', inertia, ' kg m^2')
    return control.tf([1.0], [inertia, 0.0, 0.0])


def pd_design(inertia_estimate, pole=DEFAULT_PD_POLE):
    """Return the PD baseline C(s) = I_hat (2 p s + p^2), double pole at -p **[estimate]**."""
    inertia_estimate = require_positive('inertia_estimate', inertia_estimate, ' kg m^2')
    k_p, k_d = pd_gains(pole)
    return control.tf([inertia_estimate * k_d, inertia_estimate * k_p], [1.0])


def pid_design(inertia_estimate, pole=DEFAULT_PID_POLE):
    """Return the PID of eq. (17), C(s) = I_hat (K_d s + K_p + K_i / s), triple pole at -p."""
    inertia_estimate = require_positive('inertia_estimate', inertia_estimate, ' kg m^2')
    k_p, k_d, k_i = pid_gains(pole)
    return control.tf(
        [inertia_estimate * k_d, inertia_estimate * k_p, inertia_estimate * k_i], [1.0, 0.0])


def hinf_weight(omega_a=DEFAULT_OMEGA_A):
    """Return the weight W(s) = (s/omega_a + 1)^3 / (s^2 (s/b + 1)), b = 3 omega_a (eq. 20)."""
    omega_a = require_positive('omega_a', omega_a, ' rad/s')
    b = 3.0 * omega_a
    numerator = np.polynomial.polynomial.polypow([1.0, 1.0 / omega_a], 3)[::-1]
    return control.tf(numerator, [1.0 / b, 1.0, 0.0, 0.0])


def hinf_optimal_sensitivity(omega_a=DEFAULT_OMEGA_A):
    """Return S(s) = k s^2 (s/b + 1) / (s/omega_a + 1)^3, b = 3 omega_a, k = 3/omega_a^2 (21)."""
    omega_a = require_positive('omega_a', omega_a, ' rad/s')
    b = 3.0 * omega_a
    k = 3.0 / omega_a ** 2
    denominator = np.polynomial.polynomial.polypow([1.0, 1.0 / omega_a], 3)[::-1]
    return control.tf([k / b, k, 0.0, 0.0], denominator)


def hinf_lead_design(inertia_estimate, omega_a=DEFAULT_OMEGA_A):
    """Return the lead C(s) = I_hat w^2 (3 s/w + 1) / (3 (s/(3 w) + 1)), w = omega_a (eq. 22)."""
    inertia_estimate = require_positive('inertia_estimate', inertia_estimate, ' kg m^2')
    omega_a = require_positive('omega_a', omega_a, ' rad/s')
    gain = inertia_estimate * omega_a * omega_a / 3.0
    return control.tf([gain * 3.0 / omega_a, gain], [1.0 / (3.0 * omega_a), 1.0])


def actuator_lag(bandwidth_hz=50.0):
    """Return the first-order actuator force lag 1 / (s / (2 pi f) + 1) **[estimate]**."""
    bandwidth_hz = require_positive('bandwidth_hz', bandwidth_hz, ' Hz')
    return control.tf([1.0], [1.0 / (2.0 * math.pi * bandwidth_hz), 1.0])


def _frequency_response(system, omega):
    """Return the complex frequency response of a SISO transfer function on the grid omega."""
    return np.asarray(system(1j * omega, warn_infinite=False), dtype=complex).reshape(-1)


def loop_margins(controller_tf, plant_tf, lag_tf=None, weight_tf=None, omega=None):
    """
    Return the robustness figures of the loop L = C G (lag) as a dict of plain floats.

    Keys: ``gain_margin_db`` (20 log10 of python-control's ratio, negative when the loop goes
    unstable as the gain *decreases*, the paper's -18 dB convention; ``inf`` with no phase
    crossover), ``gain_margin_ratio``, ``phase_crossover_rad_s`` (None with no phase crossover),
    ``phase_margin_deg``, ``crossover_rad_s`` (gain crossover, None if |L| never crosses 1),
    ``peak_sensitivity`` (max |S| on the grid; 1 / peak is the distance of L(jw) to -1) and its
    ``peak_sensitivity_rad_s`` (the grid's end when |S| rises monotonically to 1),
    ``weighted_sensitivity_norm`` (max |S W| on the grid,
    None without ``weight_tf``) and ``stable`` (all closed-loop poles in the open left half-plane).
    The default grid is 16001 log-spaced points over 1e-3..1e5 rad/s.
    """
    loop = controller_tf * plant_tf
    if lag_tf is not None:
        loop = loop * lag_tf
    gm, pm, _, wpc, wgc, _ = control.stability_margins(loop, method='poly')
    gm, pm, wpc, wgc = (float(x) for x in (gm, pm, wpc, wgc))
    if omega is None:
        omega = np.logspace(-3.0, 5.0, 16001)
    omega = np.asarray(omega, dtype=float)
    loop_response = _frequency_response(controller_tf, omega) * _frequency_response(
        plant_tf, omega)
    if lag_tf is not None:
        loop_response = loop_response * _frequency_response(lag_tf, omega)
    sensitivity = np.abs(1.0 / (1.0 + loop_response))
    peak_index = int(np.argmax(sensitivity))
    weighted = None
    if weight_tf is not None:
        weighted = float(np.max(sensitivity * np.abs(_frequency_response(weight_tf, omega))))
    closed_loop_poles = control.feedback(loop, 1).poles()
    has_phase_crossover = math.isfinite(gm) and math.isfinite(wpc)
    return {
        'gain_margin_db': 20.0 * math.log10(gm) if has_phase_crossover else math.inf,
        'gain_margin_ratio': gm if has_phase_crossover else math.inf,
        'phase_crossover_rad_s': wpc if has_phase_crossover else None,
        'phase_margin_deg': pm if math.isfinite(pm) else math.inf,
        'crossover_rad_s': wgc if math.isfinite(wgc) else None,
        'peak_sensitivity': float(sensitivity[peak_index]),
        'peak_sensitivity_rad_s': float(omega[peak_index]),
        'weighted_sensitivity_norm': weighted,
        'stable': bool(np.all(np.real(closed_loop_poles) < 0.0)),
    }
