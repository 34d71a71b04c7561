"""The soak tool: a short functional run and its summary arithmetic (the long run is manual)."""

import json

import pytest

from dualjoint_ros.tools.soak import main, slope_per_hour, summarize


def test_slope_per_hour_is_the_least_squares_slope():
    times = [0.0, 60.0, 120.0, 180.0]
    assert slope_per_hour(times, [70.0, 70.5, 71.0, 71.5]) == pytest.approx(30.0)
    assert slope_per_hour([0.0], [70.0]) is None
    assert slope_per_hour([5.0, 5.0], [1.0, 2.0]) is None


@pytest.mark.ros
def test_short_soak_reports_rows_and_a_summary(tmp_path, domain_id):
    assert main(['--duration', '6', '--interval', '2', '--output', str(tmp_path),
                 '--domain-id', str(domain_id)]) == 0
    report = json.loads((tmp_path / 'soak.json').read_text())
    rows = report['rows']
    assert len(rows) >= 2
    assert set(rows[-1]['rss_mib']) == {'hydraulic_plant', 'sensor_fusion', 'joint_controller',
                                       'force_allocator', 'reference_generator'}
    assert all(0 < rss < 1000 for rss in rows[-1]['rss_mib'].values())
    assert rows[-1]['achieved_rate_hz'] > 0
    assert 0.0 <= rows[-1]['deadline_hit_rate'] <= 1.0
    assert report['summary'] == summarize(rows)
    assert (tmp_path / 'soak.md').read_text().startswith('| process |')
