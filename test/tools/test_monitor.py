"""
The main job's monitor (scripts/demo) against the five nodes as separate processes.

The monitor takes what has arrived every 20 ms instead of waking for each message, so its
readers must hold what arrives meanwhile: it must record the truth samples of its window, in
order, against a probe that receives them all, and write its summary and files.  A sample the
monitor's reader loses in transport after the plant stopped holding it for resending (10
samples) is gone; on a loaded machine that was seen for 10 of 1438, so up to 2 % may be missing.
"""

import csv
from pathlib import Path

import pytest
from ros_helpers import executable, keep_all_qos, wait_until
from sensor_msgs.msg import JointState

from dualjoint_ros.tools.monitor import NODES
from msg_adapters import stamp_to_ns

pytestmark = pytest.mark.ros

ROOT = Path(__file__).resolve().parents[2]
CONFIGS = ('--params-file', str(ROOT / 'config' / 'dualjoint.yaml'),
           '--params-file', str(ROOT / 'config' / 'demo.yaml'))  # as scripts/demo starts them
MATCH_S = 2e-6  # a row's time (float s from the first row) against a stamp
MISSING_MAX = 0.02  # of the window's samples


def _matching_stamps(offsets, stamps):
    """Return the stamps (ns) the row times (s from the first row) are, or None if none fit."""
    for first in stamps:
        found, index = [], 0
        for stamp in (first + round(offset * 1e9) for offset in offsets):
            while index < len(stamps) and stamps[index] < stamp - MATCH_S * 1e9:
                index += 1
            if index == len(stamps) or abs(stamps[index] - stamp) > MATCH_S * 1e9:
                break
            found.append(stamps[index])
        else:
            return found
    return None


def test_monitor_records_the_truth_samples_of_its_window(processes, probe, tmp_path):
    truth = probe.collect(JointState, 'joint/true_state', keep_all_qos())
    for name in NODES:
        processes.start(name, *CONFIGS)
    # The probe first: it must hold every sample of the monitor's window.
    assert wait_until(lambda: len(truth) > 0, 60), 'the probe never received joint/true_state'
    output = tmp_path / 'demo'
    monitor = processes.start('monitor', command=[
        executable('monitor'), '--duration', '3', '--profile', 'demo',
        '--output-dir', str(output)])
    assert monitor.wait(120) == 0, processes.log(monitor)[-2000:]
    with open(output / 'samples.csv') as file:
        rows = list(csv.DictReader(file))
    offsets = [float(row['time_s']) for row in rows]
    assert len(rows) > 300, len(rows)  # 3 s at 500 Hz, the plant stalling at times
    assert all(b > a for a, b in zip(offsets, offsets[1:]))
    stamps = sorted({stamp_to_ns(msg.header.stamp) for msg in list(truth)})
    matched = _matching_stamps(offsets, stamps)
    assert matched is not None, 'the recorded rows are not the samples the plant sent'
    window = [s for s in stamps if matched[0] <= s <= matched[-1]]
    missing = len(window) - len(matched)
    assert missing <= MISSING_MAX * len(window), (
        f'{missing} of the {len(window)} samples the plant sent in the window are missing '
        'from samples.csv')
    for name in ('summary.md', 'per_second.csv', 'demo.png'):
        assert (output / name).stat().st_size > 0, name
    # Each sample against the reference at its stamp: the joint tracks the demonstration's
    # first move (README: 3.5 mrad at most over the whole demo), so a reference taken out of
    # order would show.
    errors = [abs(float(row['error_rad'])) for row in rows]
    assert max(errors) < 0.02, f'max tracking error {max(errors):.4f} rad'
    assert 'RMS tracking error' in (output / 'summary.md').read_text()
