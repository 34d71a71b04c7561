"""Tests of the design report tool: table, figure and command line."""

import math
import struct

import numpy as np
import pytest

from dualjoint_ros.core.closed_loop import simulate
from dualjoint_ros.core.control_design import (
    actuator_lag,
    hinf_lead_design,
    hinf_weight,
    loop_margins,
    pd_design,
    pid_design,
    plant_model,
)
from dualjoint_ros.tools import design_report

NUMERIC_KEYS = ('gain_margin_db', 'phase_margin_deg', 'crossover_rad_s', 'peak_sensitivity',
                'weighted_sensitivity_norm')
# Decimals printed per column (the report's format).
DECIMALS = dict(zip(NUMERIC_KEYS, (2, 2, 3, 4, 5), strict=True))


def _expected(name, lag_hz, inertia_estimate=0.71, pd_pole=7.5, pid_pole=5.0, omega_a=15.0):
    controller = {'PD': pd_design(inertia_estimate, pd_pole),
                  'PID': pid_design(inertia_estimate, pid_pole),
                  'H-infinity': hinf_lead_design(inertia_estimate, omega_a)}[name]
    lag = None if lag_hz is None else actuator_lag(lag_hz)
    return loop_margins(controller, plant_model(inertia_estimate), lag, hinf_weight(omega_a))


def _tables(text):
    """Return every Markdown table of text as (header, rows of cells)."""
    tables, block = [], []
    for line in text.splitlines() + ['']:
        if line.startswith('|'):
            block.append(line)
            continue
        if block:
            header = [cell.strip() for cell in block[0].strip('|').split('|')]
            assert set(block[1].replace('|', '').replace('-', '')) <= {''}
            rows = []
            for row_line in block[2:]:
                cells = [cell.strip() for cell in row_line.strip('|').split('|')]
                assert len(cells) == len(header)
                rows.append(cells)
            tables.append((header, rows))
            block = []
    return tables


def _parse_table(text):
    """Return the margins table (the report's first table)."""
    return _tables(text)[0]


def _table_after(text, heading):
    """Return the first table after the line ``heading``."""
    return _tables(text[text.index(heading):])[0]


def _number(cell):
    return None if cell == '-' else float(cell)


def test_design_table_rows_equal_loop_margins():
    rows = design_report.design_table()
    assert [(r['controller'], r['lag']) for r in rows] == [
        ('PD', 'none'), ('PD', '50 Hz'), ('PID', 'none'), ('PID', '50 Hz'),
        ('H-infinity', 'none'), ('H-infinity', '50 Hz')]
    for row in rows:
        expected = _expected(row['controller'], row['lag_hz'])
        for key, value in expected.items():
            assert row[key] == value, (row['controller'], row['lag'], key)


def test_design_table_follows_its_parameters():
    rows = design_report.design_table(pid_pole=10.0, lag_hz=50.0)
    pid_lag = next(r for r in rows if r['controller'] == 'PID' and r['lag_hz'] == 50.0)
    assert pid_lag['phase_margin_deg'] == pytest.approx(65.6, abs=0.06)
    # A different true inertia (robustness sweep use): I = 10 I_hat lowers the loop gain below
    # the PID's 1/9 gain margin; the lead (infinite gain margin) stays stable.
    rows = design_report.design_table(inertia=7.1)
    assert not next(r for r in rows if r['controller'] == 'PID')['stable']
    assert next(r for r in rows if r['controller'] == 'H-infinity')['stable']


@pytest.fixture(scope='module')
def default_report(tmp_path_factory):
    """Run the default report once (about 10 s with the simulations); return (dir, stdout)."""
    import contextlib
    import io

    out = tmp_path_factory.mktemp('default') / 'report'
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        assert design_report.main(['--output-dir', str(out)]) == 0
    return out, printed.getvalue()


def test_main_writes_report_and_figure(default_report):
    out, printed = default_report
    report = out / 'design_report.md'
    figure = out / 'sensitivity.png'
    assert report.is_file() and figure.is_file()
    text = report.read_text()
    header, rows = _parse_table(text)
    assert header[:2] == ['controller', 'actuator lag']
    assert len(rows) == 6
    assert {(r[0], r[1]) for r in rows} == {
        (name, lag) for name in ('PD', 'PID', 'H-infinity') for lag in ('none', '50 Hz')}
    for cells in rows:
        expected = _expected(cells[0], None if cells[1] == 'none' else 50.0)
        for key, cell in zip(NUMERIC_KEYS, cells[2:], strict=True):
            value, want = _number(cell), expected[key]
            if want is None or math.isinf(want):
                assert value == want, (cells[:2], key)
            else:
                assert value == pytest.approx(want, abs=0.51 * 10.0 ** -DECIMALS[key]), key
    assert 'sensitivity.png' in text and 'robustness.png' in text
    assert '| PID | 50 Hz |' in printed
    assert str(report) in printed and str(figure) in printed
    assert str(out / 'robustness.png') in printed


def _png_size(data):
    assert data[:8] == b'\x89PNG\r\n\x1a\n'
    assert data[12:16] == b'IHDR'
    return struct.unpack('>II', data[16:24])


def test_figure_is_a_small_png(tmp_path):
    path = design_report.sensitivity_figure(tmp_path / 'fig.png')
    data = path.read_bytes()
    assert _png_size(data) == (800, 500)
    assert 10_000 < len(data) < 200_000


def test_robustness_figure_is_a_small_png(default_report):
    data = (default_report[0] / 'robustness.png').read_bytes()
    assert _png_size(data) == (800, 700)
    assert 10_000 < len(data) < 200_000


def test_main_uses_the_command_line_values(tmp_path):
    out = tmp_path / 'r'
    design_report.main(['--output-dir', str(out), '--omega-a', '20', '--lag-hz', '100',
                        '--inertia-estimate', '0.36', '--skip-simulation'])
    text = (out / 'design_report.md').read_text()
    _, rows = _parse_table(text)
    hinf = next(r for r in rows if r[0] == 'H-infinity' and r[1] == 'none')
    assert float(hinf[4]) == pytest.approx(20.0, abs=1e-3)  # crossover at omega_a
    assert float(hinf[6]) == pytest.approx(3.0 / 20.0 ** 2, abs=1e-5)
    assert any(r[1] == '100 Hz' for r in rows)
    # The sweep follows the lag: the lead's lower stability bound is 1 / its gain margin.
    _, sweep = _table_after(text, '## Robustness to the load inertia')
    margins = loop_margins(hinf_lead_design(0.36, 20.0), plant_model(0.36), actuator_lag(100.0))
    low = float(next(r for r in sweep if r[0] == 'H-infinity')[2].split(' .. ')[0])
    assert low == pytest.approx(1.0 / margins['gain_margin_ratio'], rel=1e-3)
    assert 'Nonlinear simulation skipped (--skip-simulation).' in text
    assert '### Nonlinear simulation' not in text
    assert (out / 'robustness.png').is_file()


@pytest.mark.parametrize('argv', [['--lag-hz', '0'], ['--pid-pole', '-5'],
                                  ['--omega-a', 'fast'], ['--inertia-estimate', 'nan']])
def test_bad_arguments_exit_with_usage_error(argv, tmp_path, capsys):
    with pytest.raises(SystemExit) as excinfo:
        design_report.main(['--output-dir', str(tmp_path / 'x')] + argv)
    assert excinfo.value.code == 2
    err = capsys.readouterr().err
    assert 'must be finite and > 0' in err or 'expected a number' in err
    assert not (tmp_path / 'x').exists()


# ---------------------------------------------------------------------------------------------
# Robustness sweep over the true inertia

LINEAR_KEYS = ('stable', 'phase_margin_deg', 'gain_margin_db', 'crossover_rad_s')


def _controller(name, inertia_estimate=0.71):
    return {'PD': pd_design(inertia_estimate), 'PID': pid_design(inertia_estimate),
            'H-infinity': hinf_lead_design(inertia_estimate)}[name]


def test_sweep_grid_is_41_log_points_over_two_decades():
    ratios = design_report.SWEEP_RATIOS
    assert len(ratios) == 41
    assert ratios[0] == pytest.approx(0.1) and ratios[-1] == pytest.approx(10.0)
    assert ratios[20] == pytest.approx(1.0)
    steps = {round(b / a, 12) for a, b in zip(ratios, ratios[1:])}
    assert len(steps) == 1 and steps.pop() == pytest.approx(10.0 ** 0.05)


def test_sweep_rows_equal_loop_margins():
    rows = design_report.robustness_sweep()
    assert len(rows) == 3 * 41
    lag = actuator_lag(50.0)
    for index, row in enumerate(rows):
        plant = plant_model(row['ratio'] * 0.71)
        assert row['inertia'] == pytest.approx(row['ratio'] * 0.71, rel=1e-15)
        controller = _controller(row['controller'])
        # Margins and stability come from polynomials, not from the frequency grid: the
        # default grid for every tenth row, a one-point grid (fast) for the others.
        omega = None if index % 10 == 0 else np.array([1.0])
        with_lag = loop_margins(controller, plant, lag, omega=omega)
        without = loop_margins(controller, plant, omega=omega)
        for key in LINEAR_KEYS:
            assert row[key] == with_lag[key], (row['controller'], row['ratio'], key)
        assert row['stable_no_lag'] == without['stable']
        assert row['phase_margin_no_lag_deg'] == without['phase_margin_deg']


def test_sweep_stability_pattern():
    """PID: unstable only for I > 8.86 I_hat (the top two grid points); PD and lead: stable."""
    rows = design_report.robustness_sweep()
    unstable = {(r['controller'], round(r['ratio'], 3)) for r in rows if not r['stable']}
    assert unstable == {('PID', 8.913), ('PID', 10.0)}
    unstable_no_lag = {(r['controller'], round(r['ratio'], 3)) for r in rows
                       if not r['stable_no_lag']}
    assert unstable_no_lag == {('PID', 10.0)}  # 8.91 < 9 is still stable without the lag


def test_stability_boundaries_against_closed_forms():
    lag = actuator_lag(50.0)
    # PID without lag: Routh on I s^3 + I_hat (3p s^2 + 3p^2 s + p^3) gives I < 9 I_hat.
    low, high = design_report.stability_boundaries(_controller('PID'), 0.71)
    assert low is None and high == pytest.approx(9.0, rel=1e-9)
    # With the lag: G scales as 1 / I, so the boundary is 1 / gain_margin_ratio.
    for name in ('PID', 'H-infinity'):
        margins = loop_margins(_controller(name), plant_model(0.71), lag)
        low, high = design_report.stability_boundaries(_controller(name), 0.71, lag)
        bound = high if name == 'PID' else low
        assert bound == pytest.approx(1.0 / margins['gain_margin_ratio'], rel=1e-9), name
    assert design_report.stability_boundaries(_controller('PID'), 0.71, lag)[0] is None
    assert design_report.stability_boundaries(_controller('H-infinity'), 0.71, lag)[1] is None
    # PD with a first-order lag tau: stable for every I while p tau < 2.
    assert design_report.stability_boundaries(_controller('PD'), 0.71, lag) == (None, None)
    with pytest.raises(design_report.DesignReportError, match='stable at I = I_hat'):
        design_report.stability_boundaries(_controller('PID'), 0.71, actuator_lag(0.1))


def _simulated(name, inertia, inertia_estimate, duration):
    return simulate(design_report.sweep_reference(), duration, inertia=inertia,
                    inertia_estimate=inertia_estimate,
                    controller_type=design_report.CONTROLLER_TYPES[name])


def test_simulation_rows_equal_simulate():
    rows = design_report.robustness_simulations(ratios=(1.0, 10.0), duration=1.0)
    assert [(r['controller'], r['ratio']) for r in rows] == [
        (name, ratio) for name in ('PD', 'PID', 'H-infinity') for ratio in (1.0, 10.0)]
    for row in rows:
        run = _simulated(row['controller'], row['inertia'], 0.71, 1.0)
        summary = run.summary()
        assert row['rms_error_rad'] == summary['rms_error_rad']
        assert row['settled_rms_error_rad'] == run.rms_error(1.0)
        assert row['max_error_rad'] == summary['max_error_rad']
        assert row['peak_force_n'] == summary['peak_force_n']
        assert row['diverged'] == run.diverged and row['end_time_s'] == run.end_time


def test_report_sweep_tables_equal_the_computations(default_report):
    text = (default_report[0] / 'design_report.md').read_text()
    header, rows = _table_after(text, '## Robustness to the load inertia')
    assert header[0] == 'controller' and [r[0] for r in rows] == ['PD', 'PID', 'H-infinity']
    lag = actuator_lag(50.0)
    pid = next(r for r in rows if r[0] == 'PID')
    _, high = design_report.stability_boundaries(_controller('PID'), 0.71, lag)
    assert pid[1] == '0.1-7.94' and pid[2] == f'< 0.001 .. {high:.4g}' == '< 0.001 .. 8.857'
    assert pid[3] == '< 0.001 .. 9'
    hinf = next(r for r in rows if r[0] == 'H-infinity')
    assert hinf[1] == 'all 41 points (0.1-10)' and hinf[2].endswith('.. > 1000')
    for row, name in zip(rows, ('PD', 'PID', 'H-infinity'), strict=True):
        for cell, ratio in zip(row[4:], (0.1, 1.0, 10.0), strict=True):
            margins = loop_margins(_controller(name), plant_model(ratio * 0.71), lag)
            assert float(cell) == pytest.approx(margins['phase_margin_deg'], abs=0.006)
    header, rms_rows = _table_after(text, '### Nonlinear simulation')
    assert header[1:] == [f'RMS at I / I_hat = {r:g}' for r in (0.1, 0.3, 1, 3, 10)]
    for name, ratio in (('PID', 1.0), ('H-infinity', 10.0)):
        run = _simulated(name, ratio * 0.71, 0.71, 4.0)
        cell = next(r for r in rms_rows if r[0] == name)[1 + (0.1, 0.3, 1, 3, 10).index(ratio)]
        assert float(cell.split()[0]) == pytest.approx(1e3 * run.rms_error(), abs=0.0051)
    assert '0.507 (I = 0.36, I_hat = 0.71)' in text and '3.55 (I = 0.71, I_hat = 0.2)' in text


def test_report_states_where_it_agrees_and_differs_with_the_paper(default_report):
    text = (default_report[0] / 'design_report.md').read_text()
    assert 'this confirms the paper: the lead tolerates a wider inertia range' in text
    assert 'It differs from the paper for loads lighter than estimated' in text
    assert 'Findings (simulation).' in text
