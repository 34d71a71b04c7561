"""The main job's outputs: samples.csv from the first sample, and demo.png drawn from them."""

import csv
import math

from builtin_interfaces.msg import Time
import pytest

from dualjoint_ros.tools.demo_plot import (
    from_first_sample,
    main,
    PER_SECOND_COLUMNS,
    plot_demo,
    read_csv,
    SAMPLE_COLUMNS,
    write_per_second_csv,
    write_samples_csv,
)
from dualjoint_ros.tools.monitor import _timing_row

PNG_SIGNATURE = b'\x89PNG\r\n\x1a\n'
START = 1_797_000_000.25  # s since 1970, as the plant stamps its samples in real time


def _recording(seconds=3.0, rate_hz=500.0):
    """Return absolute-time samples and per-second rows like the monitor's."""
    rows, per_second = [], []
    for i in range(int(seconds * rate_hz)):
        t = START + i / rate_hz
        desired = 0.785 + 0.1 * math.sin(2.0 * math.pi * 0.5 * (t - START))
        gamma = desired - 0.002 * math.cos(t - START)
        rows.append((t, desired, gamma, desired - gamma, 40.0 * math.sin(t), -35.0))
    for second in range(1, int(seconds) + 1):
        per_second.append((START + second + 0.01, 0.99 - 0.01 * second, 1.5, 2.4))
    return rows, per_second


def test_samples_csv_time_starts_at_the_first_sample(tmp_path):
    rows, _ = _recording()
    path = write_samples_csv(tmp_path / 'samples.csv', from_first_sample(rows, rows[0][0]))
    with open(path, newline='') as stream:
        table = list(csv.reader(stream))
    assert tuple(table[0]) == SAMPLE_COLUMNS
    times = [float(row[0]) for row in table[1:]]
    assert times[0] == 0.0
    assert times[-1] == pytest.approx(2.998, abs=1e-6)
    assert len(times) == len(rows)
    assert [float(v) for v in table[1][1:]] == list(rows[0][1:])


def test_per_second_csv_shares_the_samples_time_origin(tmp_path):
    rows, per_second = _recording()
    path = write_per_second_csv(tmp_path / 'per_second.csv',
                                from_first_sample(per_second, rows[0][0]))
    with open(path, newline='') as stream:
        table = list(csv.reader(stream))
    assert tuple(table[0]) == PER_SECOND_COLUMNS
    assert [float(row[0]) for row in table[1:]] == pytest.approx([1.01, 2.01, 3.01])


@pytest.mark.parametrize('with_timing', [True, False])
def test_plot_is_written_from_a_small_sample_set(tmp_path, with_timing):
    rows, per_second = _recording()
    start = rows[0][0]
    path = plot_demo(tmp_path / 'demo.png', from_first_sample(rows, start),
                     from_first_sample(per_second, start) if with_timing else [])
    assert path == tmp_path / 'demo.png'
    data = path.read_bytes()
    assert data.startswith(PNG_SIGNATURE) and len(data) > 10_000


def test_plot_refuses_an_empty_recording(tmp_path):
    with pytest.raises(ValueError, match='no samples'):
        plot_demo(tmp_path / 'demo.png', [], [])


def test_timing_row_reads_the_plant_diagnostics():
    values = {'deadline_hit_rate': '0.875', 'latency_p50_ms': '1.5', 'latency_p99_ms': '2.4'}
    row = _timing_row(Time(sec=10, nanosec=500_000_000), values)
    assert row == (10.5, 0.875, 1.5, 2.4)
    assert _timing_row(Time(sec=10), {'deadline_hit_rate': '0.9'}) is None
    assert _timing_row(Time(sec=10), {**values, 'latency_p99_ms': 'n/a'}) is None
    assert _timing_row(Time(sec=0), values) is None


def test_main_draws_the_figure_again_from_the_csvs(tmp_path, capsys):
    rows, per_second = _recording()
    start = rows[0][0]
    samples = from_first_sample(rows, start)
    write_samples_csv(tmp_path / 'samples.csv', samples)
    write_per_second_csv(tmp_path / 'per_second.csv', from_first_sample(per_second, start))
    assert read_csv(tmp_path / 'samples.csv', SAMPLE_COLUMNS) == [
        tuple(float(v) for v in row) for row in samples]
    assert main([str(tmp_path), '--output', str(tmp_path / 'again.png')]) == 0
    assert (tmp_path / 'again.png').read_bytes().startswith(PNG_SIGNATURE)
    assert capsys.readouterr().out.strip() == f'figure: {tmp_path / "again.png"}'
    with pytest.raises(ValueError, match='expected columns'):
        read_csv(tmp_path / 'samples.csv', PER_SECOND_COLUMNS)
