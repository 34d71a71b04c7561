"""
Controller design, linear part: the four designs, their margins and |S|, |T|, |K S| figures.

Margins (gain, phase, crossover), peak |S|, ||S W||_inf, peak |T| and the mixsyn gamma of the
PD, PID of eq. (17), H-infinity lead of eqs. (18)-(22) and mixsyn designs, without and with a
first-order actuator lag; Figure 4 of the paper (|S(jw)| and 1/|W|) and |T|, |K S|.  Sections
of the design report (``design_report``).  No rclpy.
"""


import math
from pathlib import Path

import control
import numpy as np

from dualjoint_ros.core.control_design import (
    actuator_lag,
    hinf_lead_design,
    hinf_weight,
    loop_margins,
    pd_design,
    pid_design,
    plant_model,
)
from dualjoint_ros.core.control_law import (
    DEFAULT_OMEGA_A,
    DEFAULT_PD_POLE,
    DEFAULT_PID_POLE,
)
from dualjoint_ros.core.synthesis import mixsyn_design

FIGURE_NAME = 'sensitivity.png'
COMPLEMENTARY_FIGURE_NAME = 'complementary.png'
# Report name of each design -> JointController controller_type.
CONTROLLER_TYPES = {'PD': 'pd', 'PID': 'pid', 'H-infinity': 'hinf', 'mixsyn': 'mixsyn'}
COLOURS = ('tab:blue', 'tab:orange', 'tab:green', 'tab:red')  # one per design
MIXSYN_PERIOD = 0.002  # s: the loop period the mixsyn design is made for (500 Hz)


class DesignReportError(ValueError):
    """A design-report computation was asked something it cannot answer."""
# Frequency grid (rad/s) for |S|, ||S W||_inf and the figure.
_OMEGA = np.logspace(-3.0, 5.0, 16001)
_PLOT_OMEGA = np.logspace(-1.0, 3.0, 801)

# Table columns: (row key, header, number format).
_COLUMNS = (
    ('gain_margin_db', 'gain margin (dB)', '.2f'),
    ('phase_margin_deg', 'phase margin (deg)', '.2f'),
    ('crossover_rad_s', 'crossover (rad/s)', '.3f'),
    ('peak_sensitivity', 'peak abs(S)', '.4f'),
    ('weighted_sensitivity_norm', 'norm(S W)_inf', '.5f'),
    ('peak_complementary', 'peak abs(T)', '.4f'),
    ('gamma', 'gamma (mixsyn)', '.4f'),
)


def designs(inertia_estimate=0.71, pd_pole=DEFAULT_PD_POLE, pid_pole=DEFAULT_PID_POLE,
            omega_a=DEFAULT_OMEGA_A):
    """
    Return {'PD': C, 'PID': C, 'H-infinity': C, 'mixsyn': C}: the four controllers.

    Eqs. (17) and (22), and the synthesized mixsyn controller (default weights, designed for
    a 500 Hz loop) as a transfer function.
    """
    return {
        'PD': pd_design(inertia_estimate, pd_pole),
        'PID': pid_design(inertia_estimate, pid_pole),
        'H-infinity': hinf_lead_design(inertia_estimate, omega_a),
        'mixsyn': mixsyn_controller(inertia_estimate),
    }


def mixsyn_controller(inertia_estimate=0.71):
    """Return the mixsyn controller K(s) (default weights) as a python-control tf."""
    return control.tf(mixsyn_design(inertia_estimate, MIXSYN_PERIOD).controller())


def design_table(inertia_estimate=0.71, pd_pole=DEFAULT_PD_POLE, pid_pole=DEFAULT_PID_POLE,
                 omega_a=DEFAULT_OMEGA_A, lag_hz=50.0, inertia=None, omega=None):
    """
    Return one row per design and lag case: loop_margins() plus 'controller' and 'lag'.

    The plant is G = 1 / (I s^2) with I = ``inertia`` (default: the estimate, the nominal
    design case); ||S W||_inf uses the H-infinity weight of eq. (20) for every design.  Rows come
    in the order PD, PID, H-infinity, mixsyn, each without and then with the actuator lag.
    Besides loop_margins: 'peak_complementary' (max |T| = |L / (1 + L)| on the grid) and
    'gamma' (the H-infinity norm the mixsyn synthesis achieved; None for the other designs).
    """
    plant = plant_model(inertia_estimate if inertia is None else inertia)
    weight = hinf_weight(omega_a)
    lag = actuator_lag(lag_hz)
    grid = _OMEGA if omega is None else omega
    rows = []
    for name, controller in designs(inertia_estimate, pd_pole, pid_pole, omega_a).items():
        for label, lag_tf in (('none', None), (f'{lag_hz:g} Hz', lag)):
            row = {'controller': name, 'lag': label, 'lag_hz': None if lag_tf is None else lag_hz}
            row.update(loop_margins(controller, plant, lag_tf, weight, omega=grid))
            loop = _response(controller * plant * (1 if lag_tf is None else lag_tf), grid)
            row['peak_complementary'] = float(np.max(np.abs(loop / (1.0 + loop))))
            row['gamma'] = (mixsyn_design(inertia_estimate, MIXSYN_PERIOD).gamma
                            if name == 'mixsyn' else None)
            rows.append(row)
    return rows


def _response(system, omega):
    """Return the complex frequency response of a SISO system on the grid omega."""
    return np.asarray(system(1j * np.asarray(omega), warn_infinite=False),
                      dtype=complex).reshape(-1)


def _format(value, spec):
    """Format a table number; infinity as 'inf' and a missing value as '-'."""
    if value is None:
        return '-'
    if math.isinf(value):
        return 'inf' if value > 0 else '-inf'
    return format(value, spec)


def margins_section(rows):
    """Return the Markdown section with the margins table of ``design_table`` rows."""
    header = ['controller', 'actuator lag'] + [title for _, title, _ in _COLUMNS]
    lines = [
        '## Loop margins',
        '',
        'Nominal plant G = 1 / (I_hat s^2).  Gain margin in dB from the python-control ratio '
        '(negative: unstable when the loop gain *decreases*); inf: no phase crossover.  '
        'abs(S), norm(S W)_inf and abs(T) on a dense log grid, W of eq. (20).  gamma: the '
        'H-infinity norm the mixsyn synthesis reached on its own problem (shifted plant, its '
        'weights W1, W2, W3 and the input-disturbance channel; docs/design/mixsyn.md).',
        '',
        '| ' + ' | '.join(header) + ' |',
        '|' + '---|' * len(header),
    ]
    for row in rows:
        cells = [row['controller'], row['lag']]
        cells += [_format(row[key], spec) for key, _, spec in _COLUMNS]
        lines.append('| ' + ' | '.join(cells) + ' |')
    return '\n'.join(lines) + '\n'


def sensitivity_figure(path, inertia_estimate=0.71, pd_pole=DEFAULT_PD_POLE,
                       pid_pole=DEFAULT_PID_POLE, omega_a=DEFAULT_OMEGA_A, omega=None):
    """Write |S(jw)| of the four nominal designs and 1/|W| (dashed) to a PNG (Figure 4)."""
    from matplotlib.figure import Figure  # Agg canvas, no pyplot state, no display needed

    omega = _PLOT_OMEGA if omega is None else omega
    s = 1j * omega
    plant = plant_model(inertia_estimate)
    figure = Figure(figsize=(8.0, 5.0), dpi=100)
    axes = figure.add_subplot()
    for name, controller in designs(inertia_estimate, pd_pole, pid_pole, omega_a).items():
        loop = np.asarray(controller(s), complex).reshape(-1) * np.asarray(
            plant(s), complex).reshape(-1)
        axes.loglog(omega, np.abs(1.0 / (1.0 + loop)), label=f'{name}')
    inverse_weight = 1.0 / np.abs(np.asarray(hinf_weight(omega_a)(s), complex).reshape(-1))
    axes.loglog(omega, inverse_weight, 'k--', label='1 / abs(W) (eq. 20)')
    axes.set_xlabel('frequency (rad/s)')
    axes.set_ylabel('abs(S(jw))')
    axes.set_title('Sensitivity functions (Figure 4)')
    axes.set_ylim(1e-5, 10.0)
    axes.grid(True, which='both', alpha=0.3)
    axes.legend(loc='lower right')
    figure.tight_layout()
    figure.savefig(path, format='png')
    return Path(path)


def complementary_figure(path, inertia_estimate=0.71, pd_pole=DEFAULT_PD_POLE,
                         pid_pole=DEFAULT_PID_POLE, omega_a=DEFAULT_OMEGA_A, lag_hz=50.0,
                         omega=None):
    """Write |T(jw)| (top) and |K S(jw)| (bottom) of the four designs, with the lag, to a PNG."""
    from matplotlib.figure import Figure  # Agg canvas, no pyplot state, no display needed

    omega = _PLOT_OMEGA if omega is None else omega
    plant = _response(plant_model(inertia_estimate) * actuator_lag(lag_hz), omega)
    figure = Figure(figsize=(8.0, 7.0), dpi=100)
    t_axes, ks_axes = figure.subplots(2, 1, sharex=True)
    for (name, controller), colour in zip(designs(inertia_estimate, pd_pole, pid_pole,
                                                  omega_a).items(), COLOURS, strict=True):
        k = _response(controller, omega)
        sensitivity = 1.0 / (1.0 + k * plant)
        t_axes.loglog(omega, np.abs(1.0 - sensitivity), color=colour, label=name)
        ks_axes.loglog(omega, np.abs(k * sensitivity), color=colour, label=name)
    t_axes.set_ylabel('abs(T(jw))')
    t_axes.set_title(f'Complementary sensitivity and control sensitivity ({lag_hz:g} Hz lag)')
    t_axes.set_ylim(1e-3, 3.0)
    ks_axes.set_ylabel('abs(K S(jw)) (N m / rad)')
    ks_axes.set_xlabel('frequency (rad/s)')
    for axes in (t_axes, ks_axes):
        axes.grid(True, which='both', alpha=0.3)
        axes.legend(loc='lower left', fontsize='small')
    figure.tight_layout()
    figure.savefig(path, format='png')
    return Path(path)


def sensitivity_section(figure_name=FIGURE_NAME, complementary_name=COMPLEMENTARY_FIGURE_NAME,
                        lag_hz=50.0):
    """Return the Markdown section that shows the sensitivity figure."""
    return ('## Sensitivity functions\n\n'
            'abs(S(jw)) of the four nominal designs and 1/abs(W) (dashed).  The H-infinity '
            'design has abs(S W) = 3 / omega_a^2 at every frequency, so its abs(S) is 1/abs(W) '
            'scaled by that constant.  The mixsyn curve falls as w^3 at low frequency (its '
            'integrator and the double integrator of the plant).\n\n'
            f'![abs(S) of the four designs and 1/abs(W)]({figure_name})\n\n'
            'abs(T(jw)) and abs(K S(jw)) (torque per rad of reference or noise) of the four '
            f'designs, nominal plant with the {lag_hz:g} Hz lag:\n\n'
            f'![abs(T) and abs(K S) of the four designs]({complementary_name})\n')
