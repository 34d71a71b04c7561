"""Tests of the design report tool: table, figure and command line."""

import math
import struct

import pytest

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


def _parse_table(text):
    lines = [line for line in text.splitlines() if line.startswith('|')]
    header = [cell.strip() for cell in lines[0].strip('|').split('|')]
    assert set(lines[1].replace('|', '').replace('-', '')) <= {''}
    rows = []
    for line in lines[2:]:
        cells = [cell.strip() for cell in line.strip('|').split('|')]
        assert len(cells) == len(header)
        rows.append(cells)
    return header, rows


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


def test_main_writes_report_and_figure(tmp_path, capsys):
    out = tmp_path / 'report'
    assert design_report.main(['--output-dir', str(out)]) == 0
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
    assert 'sensitivity.png' in text
    printed = capsys.readouterr().out
    assert '| PID | 50 Hz |' in printed
    assert str(report) in printed and str(figure) in printed


def test_figure_is_a_small_png(tmp_path):
    path = design_report.sensitivity_figure(tmp_path / 'fig.png')
    data = path.read_bytes()
    assert data[:8] == b'\x89PNG\r\n\x1a\n'
    assert data[12:16] == b'IHDR'
    width, height = struct.unpack('>II', data[16:24])
    assert (width, height) == (800, 500)
    assert 10_000 < len(data) < 200_000


def test_main_uses_the_command_line_values(tmp_path):
    out = tmp_path / 'r'
    design_report.main(['--output-dir', str(out), '--omega-a', '20', '--lag-hz', '100',
                        '--inertia-estimate', '0.36'])
    _, rows = _parse_table((out / 'design_report.md').read_text())
    hinf = next(r for r in rows if r[0] == 'H-infinity' and r[1] == 'none')
    assert float(hinf[4]) == pytest.approx(20.0, abs=1e-3)  # crossover at omega_a
    assert float(hinf[6]) == pytest.approx(3.0 / 20.0 ** 2, abs=1e-5)
    assert any(r[1] == '100 Hz' for r in rows)


@pytest.mark.parametrize('argv', [['--lag-hz', '0'], ['--pid-pole', '-5'],
                                  ['--omega-a', 'fast'], ['--inertia-estimate', 'nan']])
def test_bad_arguments_exit_with_usage_error(argv, tmp_path, capsys):
    with pytest.raises(SystemExit) as excinfo:
        design_report.main(['--output-dir', str(tmp_path / 'x')] + argv)
    assert excinfo.value.code == 2
    err = capsys.readouterr().err
    assert 'must be finite and > 0' in err or 'expected a number' in err
    assert not (tmp_path / 'x').exists()
