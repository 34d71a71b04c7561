"""
Controller design report: margins of the four designs, Figure 4, |T| and |KS|, robustness.

``python -m dualjoint_ros.tools.design_report --output-dir DIR`` (or ``ros2 run dualjoint_ros
design_report``) writes DIR/design_report.md (a table of gain and phase margins, crossover, peak
|S|, ||S W||_inf, peak |T| and the mixsyn gamma for each design, without and with a first-order
actuator lag; the robustness sweep over the true inertia) and three figures:
DIR/sensitivity.png (|S(jw)| of the designs and 1/|W|, the paper's Figure 4),
DIR/complementary.png (|T| and |K S| of the designs) and DIR/robustness.png (phase margin and
simulated tracking RMS against I / I_hat).  The mixsyn design is
``synthesis.mixsyn_design`` with its default weights.  The sweep's linear part uses
``loop_margins`` with
G = 1 / (I s^2) and the actuator lag; its nonlinear part runs ``closed_loop.simulate`` (the
nodes' chain in process) at a few inertias, about 10 s in all: ``--skip-simulation`` leaves
it out.  The report is a list of sections, one function each (``report_sections``).  No rclpy.
"""

import argparse
import math
from pathlib import Path
import sys

from dualjoint_ros.core.control_design import (
    actuator_lag,
)
from dualjoint_ros.core.control_law import (
    DEFAULT_OMEGA_A,
    DEFAULT_PD_POLE,
    DEFAULT_PID_POLE,
)
from dualjoint_ros.tools.design_margins import (
    complementary_figure,
    COMPLEMENTARY_FIGURE_NAME,
    design_table,
    designs,
    FIGURE_NAME,
    margins_section,
    sensitivity_figure,
    sensitivity_section,
)
from dualjoint_ros.tools.design_robustness import (
    paper_experiments,
    robustness_figure,
    ROBUSTNESS_FIGURE_NAME,
    robustness_section,
    robustness_simulations,
    robustness_sweep,
    stability_boundaries,
)

__all__ = ['REPORT_NAME', 'build_parser', 'main', 'report_sections', 'write_report']

REPORT_NAME = 'design_report.md'



def report_sections(args, output_dir):
    """Return the report's Markdown sections in order (writes the figures they refer to)."""
    rows = design_table(args.inertia_estimate, args.pd_pole, args.pid_pole, args.omega_a,
                        args.lag_hz)
    sensitivity_figure(output_dir / FIGURE_NAME, args.inertia_estimate, args.pd_pole,
                       args.pid_pole, args.omega_a)
    complementary_figure(output_dir / COMPLEMENTARY_FIGURE_NAME, args.inertia_estimate,
                         args.pd_pole, args.pid_pole, args.omega_a, args.lag_hz)
    sweep = robustness_sweep(args.inertia_estimate, args.pd_pole, args.pid_pole, args.omega_a,
                             args.lag_hz)
    lag = actuator_lag(args.lag_hz)
    boundaries = {
        name: {'lag': stability_boundaries(controller, args.inertia_estimate, lag),
               'no_lag': stability_boundaries(controller, args.inertia_estimate)}
        for name, controller in designs(args.inertia_estimate, args.pd_pole, args.pid_pole,
                                        args.omega_a).items()}
    simulations = experiments = None
    if not args.skip_simulation:
        simulations = robustness_simulations(args.inertia_estimate, args.pd_pole,
                                             args.pid_pole, args.omega_a)
        experiments = paper_experiments(args.pd_pole, args.pid_pole, args.omega_a)
    robustness_figure(output_dir / ROBUSTNESS_FIGURE_NAME, sweep, simulations)
    title = (
        '# Controller design report\n\n'
        f'I_hat = {args.inertia_estimate:g} kg m^2, PD double pole {args.pd_pole:g} rad/s, '
        f'PID triple pole {args.pid_pole:g} rad/s, omega_a = {args.omega_a:g} rad/s, '
        f'actuator lag {args.lag_hz:g} Hz (first order); mixsyn with its default weights '
        '(docs/design/mixsyn.md).\n\n'
        'Regenerate this report and its figures: `python -m dualjoint_ros.tools.design_report '
        '--output-dir docs/design` (about 25 s).\n')
    return [title, margins_section(rows), sensitivity_section(lag_hz=args.lag_hz),
            robustness_section(sweep, boundaries, simulations, experiments,
                               lag_hz=args.lag_hz)]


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
        prog='design_report',
        description='Write the controller design report (margins, Fig. 4, inertia sweep).')
    parser.add_argument('--output-dir', default='design_report', type=Path,
                        help='folder for design_report.md, sensitivity.png and robustness.png')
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
    parser.add_argument('--skip-simulation', action='store_true',
                        help='leave out the nonlinear closed-loop simulations of the inertia '
                             'sweep (about 10 s); the linear sweep is always written')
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
    print(f'figure: {output_dir / COMPLEMENTARY_FIGURE_NAME}')
    print(f'figure: {output_dir / ROBUSTNESS_FIGURE_NAME}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
