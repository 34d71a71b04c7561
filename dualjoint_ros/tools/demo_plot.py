"""
demo_plot: the main job's outputs from what the monitor recorded, with no ROS in it.

The monitor (scripts/demo) records one row per true sample, ``(stamp_s, gamma_des, gamma,
error, force_command_1, force_command_2)`` with absolute stamps, and one row per plant
diagnostics report, ``(stamp_s, deadline_hit_rate, latency_p50_ms, latency_p99_ms)``, each
figure over the plant's last second.  This module writes them as ``samples.csv`` and
``per_second.csv`` with time from the first sample, and draws ``demo.png``: angle and
reference, tracking error, the two commanded actuator forces, and deadline hits and latency
per second.

``python -m dualjoint_ros.tools.demo_plot run_output/demo`` draws demo.png again from the two
CSVs of a finished run (no ROS needed).
"""

import argparse
import csv
import math
from pathlib import Path

__all__ = ['PER_SECOND_COLUMNS', 'SAMPLE_COLUMNS', 'from_first_sample', 'plot_demo',
           'read_csv', 'write_per_second_csv', 'write_samples_csv']

SAMPLE_COLUMNS = ('time_s', 'gamma_des_rad', 'gamma_rad', 'error_rad',
                  'force_command_1_n', 'force_command_2_n')
PER_SECOND_COLUMNS = ('time_s', 'deadline_hit_rate', 'latency_p50_ms', 'latency_p99_ms')


def from_first_sample(rows, start):
    """Return rows with their first column (an absolute time, s) made relative to start."""
    return [(row[0] - start, *row[1:]) for row in rows]


def _write_csv(path, columns, rows):
    with open(path, 'w', newline='') as stream:
        writer = csv.writer(stream)
        writer.writerow(columns)
        writer.writerows([repr(float(value)) for value in row] for row in rows)
    return Path(path)


def read_csv(path, columns):
    """Return the rows of a CSV written here as tuples of floats; ValueError on other columns."""
    with open(path, newline='') as stream:
        reader = csv.reader(stream)
        header = tuple(next(reader, ()))
        if header != tuple(columns):
            raise ValueError(f'{path}: expected columns {", ".join(columns)}, got {header}')
        return [tuple(float(value) for value in row) for row in reader]


def write_samples_csv(path, samples):
    """Write the samples (time already relative) as CSV with SAMPLE_COLUMNS; return the path."""
    return _write_csv(path, SAMPLE_COLUMNS, samples)


def write_per_second_csv(path, per_second):
    """Write the per-second plant figures as CSV with PER_SECOND_COLUMNS; return the path."""
    return _write_csv(path, PER_SECOND_COLUMNS, per_second)


def plot_demo(path, samples, per_second, force_limit=510.0, title='scripts/demo', dpi=80):
    """
    Write the demo's figure (PNG) and return its path.

    samples: rows as SAMPLE_COLUMNS, per_second: rows as PER_SECOND_COLUMNS, both with time
    from the first sample.  Four panels over that time, matplotlib's Agg canvas (no display
    needed): gamma_des and gamma; the tracking error; f_1 and f_2 commanded (the limits are
    drawn when the forces come near them); the plant's deadline hit rate and its latency p50
    and p99 over each second.  per_second may be empty (the panel then says so).
    """
    from matplotlib.figure import Figure  # Agg canvas, no pyplot state, no display needed

    if not samples:
        raise ValueError('no samples to plot')
    t = [row[0] for row in samples]
    figure = Figure(figsize=(8.0, 9.0), dpi=dpi)
    angle, error, force, timing = figure.subplots(4, 1, sharex=True)
    angle.plot(t, [row[1] for row in samples], 'k--', lw=1.2, label='gamma_des (reference)')
    angle.plot(t, [row[2] for row in samples], 'C0', lw=1.2, label='gamma (true)')
    angle.set_ylabel('angle (rad)')
    angle.legend(loc='best', fontsize='small')
    angle.set_title(title, fontsize='medium')
    error.plot(t, [1e3 * row[3] for row in samples], 'C3', lw=1.0)
    error.set_ylabel('error (mrad)')
    force.plot(t, [row[4] for row in samples], 'C0', lw=1.0, label='f_1 commanded')
    force.plot(t, [row[5] for row in samples], 'C1', lw=1.0, label='f_2 commanded')
    peak = max(max(abs(row[4]), abs(row[5])) for row in samples)
    if peak >= 0.5 * force_limit:
        for limit in (force_limit, -force_limit):
            force.axhline(limit, color='k', ls=':', lw=1.0)
    force.set_title(f'peak {peak:.1f} N, limit +/-{force_limit:g} N', fontsize='small')
    force.set_ylabel('force (N)')
    force.legend(loc='best', fontsize='small')
    _plot_timing(timing, per_second)
    timing.set_xlabel('time from the first sample (s)')
    for axes in (angle, error, force, timing):
        axes.grid(True, alpha=0.3)
    figure.tight_layout()
    figure.savefig(path, format='png')
    return Path(path)


def _plot_timing(hits, per_second):
    hits.set_ylabel('deadline hits (%)')
    if not per_second:
        hits.set_title('no plant diagnostics received while recording', fontsize='small')
        return
    t = [row[0] for row in per_second]
    # Each report covers the second before its stamp.
    hits.step(t, [100.0 * row[1] for row in per_second], 'C2', where='pre',
              label='deadline hits (last 1 s)')
    hits.set_ylim(0.0, 105.0)
    latency = hits.twinx()
    latency.plot(t, [row[2] for row in per_second], 'C4o-', ms=3, lw=1.0, label='latency p50')
    latency.plot(t, [row[3] for row in per_second], 'C5s-', ms=3, lw=1.0, label='latency p99')
    finite = [v for row in per_second for v in row[2:4] if math.isfinite(v)]
    latency.set_ylim(0.0, 1.1 * max(finite + [1.0]))
    latency.set_ylabel('sensor-to-actuation latency (ms)')
    lines = hits.get_lines() + latency.get_lines()
    hits.legend(lines, [line.get_label() for line in lines], loc='lower center', ncol=3,
                fontsize='small')


def main(argv=None):
    """Draw demo.png again from the samples.csv and per_second.csv of a demo output folder."""
    parser = argparse.ArgumentParser(description=main.__doc__)
    parser.add_argument('folder', type=Path, nargs='?', default=Path('run_output/demo'))
    parser.add_argument('--output', type=Path, help='PNG to write (default: FOLDER/demo.png)')
    args = parser.parse_args(argv)
    samples = read_csv(args.folder / 'samples.csv', SAMPLE_COLUMNS)
    per_second_path = args.folder / 'per_second.csv'
    per_second = (read_csv(per_second_path, PER_SECOND_COLUMNS)
                  if per_second_path.exists() else [])
    print(f'figure: {plot_demo(args.output or args.folder / "demo.png", samples, per_second)}')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
