"""
Controller design report: margins of the PD, PID and H-infinity designs and Figure 4.

``python -m dualjoint_ros.tools.design_report --output-dir DIR`` (or ``ros2 run dualjoint_ros
design_report``) writes DIR/design_report.md (a table of gain and phase margins, crossover, peak
|S| and ||S W||_inf for each design, without and with a first-order actuator lag) and
DIR/sensitivity.png (|S(jw)| of the three designs and 1/|W|, the paper's Figure 4).  The report
is a list of sections, one function each, so further sections (an inertia sweep) can be added
in ``report_sections``.  No rclpy.
"""

import argparse
import math
from pathlib import Path
import sys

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

__all__ = [
    'REPORT_NAME',
    'FIGURE_NAME',
    'build_parser',
    'design_table',
    'designs',
    'main',
    'margins_section',
    'report_sections',
    'sensitivity_figure',
    'sensitivity_section',
    'write_report',
]

REPORT_NAME = 'design_report.md'
FIGURE_NAME = 'sensitivity.png'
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
)


def designs(inertia_estimate=0.71, pd_pole=DEFAULT_PD_POLE, pid_pole=DEFAULT_PID_POLE,
            omega_a=DEFAULT_OMEGA_A):
    """Return {'PD': C, 'PID': C, 'H-infinity': C}: the three controllers (eqs. 17, 22)."""
    return {
        'PD': pd_design(inertia_estimate, pd_pole),
        'PID': pid_design(inertia_estimate, pid_pole),
        'H-infinity': hinf_lead_design(inertia_estimate, omega_a),
    }


def design_table(inertia_estimate=0.71, pd_pole=DEFAULT_PD_POLE, pid_pole=DEFAULT_PID_POLE,
                 omega_a=DEFAULT_OMEGA_A, lag_hz=50.0, inertia=None, omega=None):
    """
    Return one row per design and lag case: loop_margins() plus 'controller' and 'lag'.

    The plant is G = 1 / (I s^2) with I = ``inertia`` (default: the estimate, the nominal
    design case); ||S W||_inf uses the H-infinity weight of eq. (20) for every design.  Rows come
    in the order PD, PID, H-infinity, each without and then with the actuator lag.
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
            rows.append(row)
    return rows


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
        'abs(S) and norm(S W)_inf on a dense log grid, W of eq. (20).',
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
    """Write |S(jw)| of the three nominal designs and 1/|W| (dashed) to a PNG (Figure 4)."""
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


def sensitivity_section(figure_name=FIGURE_NAME):
    """Return the Markdown section that shows the sensitivity figure."""
    return ('## Sensitivity functions\n\n'
            'abs(S(jw)) of the three nominal designs and 1/abs(W) (dashed).  The H-infinity '
            'design has abs(S W) = 3 / omega_a^2 at every frequency, so its abs(S) is 1/abs(W) '
            'scaled by that constant.\n\n'
            f'![abs(S) of the three designs and 1/abs(W)]({figure_name})\n')


def report_sections(args, output_dir):
    """Return the report's Markdown sections in order (writes the figure it refers to)."""
    rows = design_table(args.inertia_estimate, args.pd_pole, args.pid_pole, args.omega_a,
                        args.lag_hz)
    sensitivity_figure(output_dir / FIGURE_NAME, args.inertia_estimate, args.pd_pole,
                       args.pid_pole, args.omega_a)
    title = (
        '# Controller design report\n\n'
        f'I_hat = {args.inertia_estimate:g} kg m^2, PD double pole {args.pd_pole:g} rad/s, '
        f'PID triple pole {args.pid_pole:g} rad/s, omega_a = {args.omega_a:g} rad/s, '
        f'actuator lag {args.lag_hz:g} Hz (first order).\n')
    return [title, margins_section(rows), sensitivity_section()]


def write_report(output_dir, sections):
    """Join the sections into output_dir/design_report.md and return its path."""
    path = Path(output_dir) / REPORT_NAME
    path.write_text('\n'.join(sections))
    return path


def _positive_float(text):
    """Parse a command-line number that must be finite and > 0."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'expected a number, got {text!r}') from None
    if not math.isfinite(value) or value <= 0.0:
        raise argparse.ArgumentTypeError(f'must be finite and > 0, got {text!r}')
    return value


def build_parser():
    """Return the command-line parser."""
    parser = argparse.ArgumentParser(
        prog='design_report', description='Write the controller design report (margins, Fig. 4).')
    parser.add_argument('--output-dir', default='design_report', type=Path,
                        help='folder for design_report.md and sensitivity.png')
    parser.add_argument('--inertia-estimate', default=0.71, type=_positive_float,
                        help='I_hat in kg m^2 (default 0.71)')
    parser.add_argument('--pd-pole', default=DEFAULT_PD_POLE, type=_positive_float,
                        help='PD double pole p in rad/s')
    parser.add_argument('--pid-pole', default=DEFAULT_PID_POLE, type=_positive_float,
                        help='PID triple pole p in rad/s')
    parser.add_argument('--omega-a', default=DEFAULT_OMEGA_A, type=_positive_float,
                        help='H-infinity design frequency omega_a in rad/s')
    parser.add_argument('--lag-hz', default=50.0, type=_positive_float,
                        help='actuator first-order lag bandwidth in Hz')
    return parser


def main(argv=None):
    """Write the report into --output-dir, print it (with the table) and the paths; return 0."""
    args = build_parser().parse_args(argv)
    output_dir = Path(args.output_dir)
    output_dir.mkdir(parents=True, exist_ok=True)
    sections = report_sections(args, output_dir)
    report = write_report(output_dir, sections)
    print(report.read_text())
    print(f'report: {report}')
    print(f'figure: {output_dir / FIGURE_NAME}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
