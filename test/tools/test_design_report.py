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
from dualjoint_ros.core.synthesis import mixsyn_design
from dualjoint_ros.tools import design_margins, design_report, design_robustness

NAMES = ('PD', 'PID', 'H-infinity', 'mixsyn')

NUMERIC_KEYS = ('gain_margin_db', 'phase_margin_deg', 'crossover_rad_s', 'peak_sensitivity',
                'weighted_sensitivity_norm')
# Decimals printed per column (the report's format).
DECIMALS = dict(zip(NUMERIC_KEYS, (2, 2, 3, 4, 5), strict=True))


def _expected(name, lag_hz, inertia_estimate=0.71, pd_pole=7.5, pid_pole=5.0, omega_a=15.0):
    controller = {'PD': pd_design(inertia_estimate, pd_pole),
                  'PID': pid_design(inertia_estimate, pid_pole),
                  'H-infinity': hinf_lead_design(inertia_estimate, omega_a),
                  'mixsyn': design_margins.mixsyn_controller(inertia_estimate)}[name]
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
    rows = design_margins.design_table()
    assert [(r['controller'], r['lag']) for r in rows] == [
        ('PD', 'none'), ('PD', '50 Hz'), ('PID', 'none'), ('PID', '50 Hz'),
        ('H-infinity', 'none'), ('H-infinity', '50 Hz'), ('mixsyn', 'none'), ('mixsyn', '50 Hz')]
    for row in rows:
        expected = _expected(row['controller'], row['lag_hz'])
        for key, value in expected.items():
            assert row[key] == value, (row['controller'], row['lag'], key)
        assert row['gamma'] == (mixsyn_design(0.71, 0.002).gamma
                                if row['controller'] == 'mixsyn' else None)


def test_peak_complementary_sensitivity_is_that_of_the_loop():
    omega = np.logspace(-2.0, 4.0, 4001)
    rows = design_margins.design_table(omega=omega)
    for row in rows:
        controller = _expected_controller(row['controller'])
        lag = 1.0 if row['lag_hz'] is None else 1.0 / (1j * omega / (2 * math.pi * 50.0) + 1.0)
        loop = (np.asarray(controller(1j * omega)).reshape(-1) * lag
                / (0.71 * (1j * omega) ** 2))
        assert row['peak_complementary'] == pytest.approx(
            np.max(np.abs(loop / (1.0 + loop))), rel=1e-9), row['controller']
    # The closed loops of the four laws all peak above 1 in abs(T) (resonant, no roll-off
    # before crossover): PD 1.155 without the lag (double pole at -p: 2/sqrt(3)).
    pd = next(r for r in rows if r['controller'] == 'PD' and r['lag_hz'] is None)
    assert pd['peak_complementary'] == pytest.approx(2.0 / math.sqrt(3.0), rel=1e-3)


def _expected_controller(name):
    return {'PD': pd_design(0.71), 'PID': pid_design(0.71), 'H-infinity': hinf_lead_design(0.71),
            'mixsyn': design_margins.mixsyn_controller(0.71)}[name]


def test_design_table_follows_its_parameters():
    rows = design_margins.design_table(pid_pole=10.0, lag_hz=50.0)
    pid_lag = next(r for r in rows if r['controller'] == 'PID' and r['lag_hz'] == 50.0)
    assert pid_lag['phase_margin_deg'] == pytest.approx(65.6, abs=0.06)
    # A different true inertia (robustness sweep use): I = 10 I_hat lowers the loop gain below
    # the PID's 1/9 gain margin; the lead (infinite gain margin) stays stable.
    rows = design_margins.design_table(inertia=7.1)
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
    assert len(rows) == 8
    assert {(r[0], r[1]) for r in rows} == {
        (name, lag) for name in NAMES for lag in ('none', '50 Hz')}
    assert header[-2:] == ['peak abs(T)', 'gamma (mixsyn)']
    gamma = mixsyn_design(0.71, 0.002).gamma
    for cells in rows:
        expected = _expected(cells[0], None if cells[1] == 'none' else 50.0)
        assert cells[-1] == (f'{gamma:.4f}' if cells[0] == 'mixsyn' else '-')
        for key, cell in zip(NUMERIC_KEYS, cells[2:-2], strict=True):
            value, want = _number(cell), expected[key]
            if want is None or math.isinf(want):
                assert value == want, (cells[:2], key)
            else:
                assert value == pytest.approx(want, abs=0.51 * 10.0 ** -DECIMALS[key]), key
    assert 'sensitivity.png' in text and 'robustness.png' in text
    assert '| PID | 50 Hz |' in printed
    assert str(report) in printed and str(figure) in printed
    assert str(out / 'robustness.png') in printed
    assert str(out / 'complementary.png') in printed and 'complementary.png' in text
    assert 'python -m dualjoint_ros.tools.design_report --output-dir docs/design' in text


def _png_size(data):
    assert data[:8] == b'\x89PNG\r\n\x1a\n'
    assert data[12:16] == b'IHDR'
    return struct.unpack('>II', data[16:24])


def test_figure_is_a_small_png(tmp_path):
    path = design_margins.sensitivity_figure(tmp_path / 'fig.png')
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
            'H-infinity': hinf_lead_design(inertia_estimate),
            'mixsyn': design_margins.mixsyn_controller(inertia_estimate)}[name]


def test_sweep_grid_is_41_log_points_over_two_decades():
    ratios = design_robustness.SWEEP_RATIOS
    assert len(ratios) == 41
    assert ratios[0] == pytest.approx(0.1) and ratios[-1] == pytest.approx(10.0)
    assert ratios[20] == pytest.approx(1.0)
    steps = {round(b / a, 12) for a, b in zip(ratios, ratios[1:])}
    assert len(steps) == 1 and steps.pop() == pytest.approx(10.0 ** 0.05)


def test_sweep_rows_equal_loop_margins():
    rows = design_robustness.robustness_sweep()
    assert len(rows) == 4 * 41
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
    """
    PID: unstable only for I > 8.86 I_hat (the top two grid points); PD and lead: stable.

    mixsyn: unstable above 7.76 I_hat with the lag, 7.90 without (the top three points).
    """
    rows = design_robustness.robustness_sweep()
    unstable = {(r['controller'], round(r['ratio'], 3)) for r in rows if not r['stable']}
    mixsyn = {('mixsyn', 7.943), ('mixsyn', 8.913), ('mixsyn', 10.0)}
    assert unstable == {('PID', 8.913), ('PID', 10.0)} | mixsyn
    unstable_no_lag = {(r['controller'], round(r['ratio'], 3)) for r in rows
                       if not r['stable_no_lag']}
    assert unstable_no_lag == {('PID', 10.0)} | mixsyn  # 8.91 < 9 is stable without the lag


def test_stability_boundaries_against_closed_forms():
    lag = actuator_lag(50.0)
    # PID without lag: Routh on I s^3 + I_hat (3p s^2 + 3p^2 s + p^3) gives I < 9 I_hat.
    low, high = design_robustness.stability_boundaries(_controller('PID'), 0.71)
    assert low is None and high == pytest.approx(9.0, rel=1e-9)
    # With the lag: G scales as 1 / I, so the boundary is 1 / gain_margin_ratio.
    for name in ('PID', 'H-infinity'):
        margins = loop_margins(_controller(name), plant_model(0.71), lag)
        low, high = design_robustness.stability_boundaries(_controller(name), 0.71, lag)
        bound = high if name == 'PID' else low
        assert bound == pytest.approx(1.0 / margins['gain_margin_ratio'], rel=1e-9), name
    assert design_robustness.stability_boundaries(_controller('PID'), 0.71, lag)[0] is None
    assert design_robustness.stability_boundaries(_controller('H-infinity'), 0.71, lag)[1] is None
    # PD with a first-order lag tau: stable for every I while p tau < 2.
    assert design_robustness.stability_boundaries(_controller('PD'), 0.71, lag) == (None, None)
    with pytest.raises(design_margins.DesignReportError, match='stable at I = I_hat'):
        design_robustness.stability_boundaries(_controller('PID'), 0.71, actuator_lag(0.1))


def _simulated(name, inertia, inertia_estimate, duration):
    return simulate(design_robustness.sweep_reference(), duration, inertia=inertia,
                    inertia_estimate=inertia_estimate,
                    controller_type=design_margins.CONTROLLER_TYPES[name])


def test_simulation_rows_equal_simulate():
    rows = design_robustness.robustness_simulations(ratios=(1.0, 10.0), duration=1.0)
    assert [(r['controller'], r['ratio']) for r in rows] == [
        (name, ratio) for name in NAMES for ratio in (1.0, 10.0)]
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
    assert header[0] == 'controller' and [r[0] for r in rows] == list(NAMES)
    lag = actuator_lag(50.0)
    pid = next(r for r in rows if r[0] == 'PID')
    _, high = design_robustness.stability_boundaries(_controller('PID'), 0.71, lag)
    assert pid[1] == '0.1-7.94' and pid[2] == f'< 0.001 .. {high:.4g}' == '< 0.001 .. 8.857'
    assert pid[3] == '< 0.001 .. 9'
    hinf = next(r for r in rows if r[0] == 'H-infinity')
    assert hinf[1] == 'all 41 points (0.1-10)' and hinf[2].endswith('.. > 1000')
    for row, name in zip(rows, NAMES, strict=True):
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


def test_report_states_the_real_stability_margin_of_the_four_laws(default_report):
    text = (default_report[0] / 'design_report.md').read_text()
    lag = actuator_lag(50.0)
    paragraph = text[text.index('Exact real stability margin.'):].split('\n')[0]
    for name in NAMES:
        bounds = design_robustness.stability_boundaries(_controller(name), 0.71, lag)
        assert f'{name} {design_robustness._bound_text(bounds)}' in paragraph, name
    low, high = design_robustness.stability_boundaries(_controller('mixsyn'), 0.71, lag)
    assert f'(symmetric factor {min(1.0 / low, high):.4g})' in paragraph


def test_mixsyn_verdict_is_written_from_the_simulated_numbers(default_report):
    text = (default_report[0] / 'design_report.md').read_text()
    verdict = text[text.index('Verdict on mixsyn'):].split('\n')[0]
    _, rows = _table_after(text, '| controller | I / I_hat | RMS (mrad)')
    nominal = {r[0]: r[2] for r in rows if r[1] == '1'}
    assert (f'RMS mixsyn {float(nominal["mixsyn"]):.2f}, PID {float(nominal["PID"]):.2f}, '
            f'lead {float(nominal["H-infinity"]):.2f} mrad') in verdict
    inside = [r for r in rows if 0.506 <= float(r[1].split()[0]) <= 3.56]
    worst = {name: max(float(r[2]) for r in inside if r[0] == name) for name in NAMES}
    beats = worst['mixsyn'] < min(worst['PID'], worst['H-infinity'])
    assert f'mixsyn {worst["mixsyn"]:.1f} mrad' in verdict
    assert ('mixsyn beats both' in verdict.split('Worst case over every')[0]) == beats
