"""
Tests of the experiment tool: every scenario end to end over the real nodes, and its analysis.

One ``experiment --all --quick`` run (the installed executable, every run on its own domain) is
shared by the module.  Each run's bag is then read again here, independently of the tool (mcap's
reader and rclpy's deserialisation instead of rosbags; the reference point looked up exactly in
the preview; eq. (7) and eq. (10) written out again), and the figures recomputed from it must
match the run's CSV and its row of the summary table within the table's formatting.  The
metrics and the claims logic are also tested on synthetic data with closed-form answers.
"""

from bisect import bisect_right
import csv
import math
import os
from pathlib import Path
import signal
import subprocess
import sys
import time

import pytest
from ros_helpers import executable, next_domain_id, wait_until

from dualjoint_ros.core.geometry import Geometry
from dualjoint_ros.core.trajectory import ReferenceProfile
from dualjoint_ros.tools import experiment
from dualjoint_ros.tools import experiment_analysis as analysis
from dualjoint_ros.tools import experiment_scenarios as scenarios
from dualjoint_ros.tools import experiment_summary as summary
from dualjoint_ros.tools.experiment_analysis import Sample

ROOT = Path(__file__).resolve().parents[2]
PERIOD = 0.002
QUICK_SAMPLES = round(scenarios.QUICK_DURATION / PERIOD)
FORCE_LIMIT = 510.0
TORQUE_LIMIT = 40.0
PSI, R, K = math.pi / 2.0, 0.05, 0.20


# -- the end-to-end run -------------------------------------------------------------------------
@pytest.fixture(scope='module')
def quick_all(tmp_path_factory):
    """Run every scenario once in --quick form; return the output and work directories."""
    base = tmp_path_factory.mktemp('experiments')
    out, work = base / 'out', base / 'work'
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', PYTHONUNBUFFERED='1')
    started = time.monotonic()
    result = subprocess.run(
        [executable('experiment'), '--all', '--quick', '--output-dir', str(out), '--work-dir',
         str(work), '--domain-id', str(next_domain_id())],
        env=env, capture_output=True, text=True, timeout=900)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    return {'out': out, 'work': work, 'stdout': result.stdout,
            'seconds': time.monotonic() - started}


def _tables(text):
    """Return the Markdown tables of text as (header, rows)."""
    tables, block = [], []
    for line in text.splitlines() + ['']:
        if line.startswith('|'):
            block.append([cell.strip() for cell in line.strip().strip('|').split('|')])
        elif block:
            tables.append((block[0], block[2:]))
            block = []
    return tables


def _summary_rows(out):
    header, rows = _tables((out / 'summary.md').read_text())[0]
    assert tuple(header) == analysis.SUMMARY_COLUMNS
    return {row[0]: dict(zip(header, row, strict=True)) for row in rows}


def _jacobian(gamma):
    """Eq. (7), written out again."""
    lam = R + K
    rho_1 = math.sqrt(lam * lam + R * R - 2.0 * lam * R * math.cos(gamma))
    rho_2 = math.sqrt(lam * lam + R * R - 2.0 * lam * R * math.cos(PSI - gamma))
    return lam * R * math.sin(gamma) / rho_1, -lam * R * math.sin(PSI - gamma) / rho_2


def _null_vector(gamma):
    """Eq. (10) as printed (valid for the test motions, gamma in (0, psi))."""
    j_1, j_2 = _jacobian(gamma)
    assert 0.0 < gamma < PSI
    return (j_2 / math.sqrt(j_1 * j_1 + j_2 * j_2),
            -1.0 / math.sqrt(1.0 + j_2 * j_2 / (j_1 * j_1)))


def _read_bag_independently(bag):
    """Return {topic: [rclpy message, ...]} in file order, read with mcap's reader."""
    from mcap.reader import make_reader
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import JointState
    from trajectory_msgs.msg import JointTrajectory

    types = {'/joint/true_state': JointState, '/joint/effort_command': JointState,
             '/actuators/force_command': JointState, '/joint/reference': JointTrajectory}
    messages = {topic: [] for topic in types}
    (path,) = Path(bag).glob('*.mcap')
    with open(path, 'rb') as stream:
        for _, channel, message in make_reader(stream).iter_messages(log_time_order=False):
            if channel.topic in types:
                messages[channel.topic].append(
                    deserialize_message(message.data, types[channel.topic]))
    return messages


def _ns(stamp):
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def _first_per_stamp(msgs):
    values = {}
    for msg in msgs:
        if msg.header.frame_id != 'safe_output':
            values.setdefault(_ns(msg.header.stamp), msg)
    return values


def _recompute(bag, end_ns):
    """Return the samples of a bag as tuples (t, gamma_des, gamma, f_1, f_2, tau, n . f)."""
    messages = _read_bag_independently(bag)
    truth = _first_per_stamp(messages['/joint/true_state'])
    torque = _first_per_stamp(messages['/joint/effort_command'])
    force = _first_per_stamp(messages['/actuators/force_command'])
    previews = sorted(_first_per_stamp(messages['/joint/reference']).items())
    starts = [start for start, _ in previews]
    rows = []
    for stamp in sorted(s for s in truth if 0 < s <= end_ns):
        start, preview = previews[bisect_right(starts, stamp) - 1]
        offsets = [_ns(p.time_from_start) for p in preview.points]
        # Every sample stamp is a grid point of the preview that covers it (no extrapolation).
        point = preview.points[offsets.index(stamp - start)]
        gamma = truth[stamp].position[0]
        f_1, f_2 = force[stamp].effort
        n_1, n_2 = _null_vector(gamma)
        rows.append((stamp / 1e9, point.positions[0], gamma, f_1, f_2,
                     torque[stamp].effort[0], n_1 * f_1 + n_2 * f_2))
    return rows


def _expected_figures(rows, spec):
    errors = [desired - gamma for _, desired, gamma, *_ in rows]
    peak = [max(abs(r[3]), abs(r[4])) for r in rows]
    reference = spec.reference
    settle = None
    if reference.is_step:
        band = 0.02 * abs(reference.amplitude)
        target = reference.offset + reference.amplitude
        outside = [r[0] for r in rows if abs(target - r[2]) > band]
        later = [r[0] for r in rows if not outside or r[0] > outside[-1]]
        settle = later[0] if later else None
    steady = None
    if reference.profile == 'sine':
        steady = max(p for r, p in zip(rows, peak) if r[0] >= 1.0 / reference.frequency_hz)
    return {
        'rms': math.sqrt(sum(e * e for e in errors) / len(errors)),
        'max': max(abs(e) for e in errors),
        'settle': settle,
        'peak': max(peak),
        'steady': steady,
        'saturation': PERIOD * sum(1 for p in peak if p >= 0.995 * FORCE_LIMIT),
        'hits': sum(1 for r in rows if abs(r[5]) >= TORQUE_LIMIT - 1e-9),
        'internal': math.sqrt(sum(r[6] ** 2 for r in rows) / len(rows)),
        'norm': max(math.hypot(r[3], r[4]) for r in rows),
    }


def _close(cell, value, digits, scale=1.0):
    """Return True if a table cell shows value (times scale) rounded to digits decimals."""
    return abs(float(cell) - scale * value) <= 0.5 * 10.0 ** -digits + 1e-9


@pytest.mark.ros
@pytest.mark.timeout(1000)
@pytest.mark.parametrize('name', list(experiment.RUNS))
def test_summary_row_and_csv_match_the_bag_recomputed_independently(quick_all, name):
    spec = experiment.RUNS[name]
    out, work = quick_all['out'], quick_all['work']
    rows = _recompute(work / name / 'bag', int(scenarios.QUICK_DURATION * 1e9))
    assert len(rows) == QUICK_SAMPLES, 'every plant sample of the run is in the bag'
    assert [round(r[0] / PERIOD) for r in rows] == list(range(1, QUICK_SAMPLES + 1))
    profile = ReferenceProfile(spec.reference.profile, spec.reference.offset,
                               spec.reference.amplitude, spec.reference.frequency_hz, 0.0,
                               spec.reference.duration)
    # The reference the controller saw is the profile in simulated time, sample for sample.
    assert max(abs(r[1] - profile.sample(r[0])[0]) for r in rows) < 1e-12
    with open(out / f'{name}.csv') as stream:
        table = list(csv.reader(stream))
    assert tuple(table[0]) == analysis.CSV_COLUMNS
    assert len(table) == QUICK_SAMPLES + 1
    for row, expected in zip(table[1:], rows, strict=True):
        t, desired, gamma, error, f_1, f_2, tau, internal = map(float, row)
        assert (t, desired, gamma, f_1, f_2, tau) == (
            expected[0], expected[1], expected[2], expected[3], expected[4], expected[5])
        assert error == desired - gamma
        assert internal == pytest.approx(expected[6], abs=1e-9)
    figures = _expected_figures(rows, spec)
    cells = _summary_rows(out)[name]
    assert cells['law'] == scenarios.LAW_NAMES[spec.law]
    assert float(cells['I']) == spec.inertia and float(cells['I_hat']) == spec.inertia_estimate
    assert int(cells['samples']) == QUICK_SAMPLES
    assert _close(cells['RMS error (mrad)'], figures['rms'], 3, 1e3)
    assert _close(cells['max error (mrad)'], figures['max'], 3, 1e3)
    if figures['settle'] is None:
        assert cells['settling (s)'] == ('not settled' if spec.reference.is_step else '-')
    else:
        assert _close(cells['settling (s)'], figures['settle'], 3)
    assert _close(cells['peak force (N)'], figures['peak'], 1)
    if figures['steady'] is None:
        assert cells['peak force after 1st period (N)'] == '-'
    else:
        assert _close(cells['peak force after 1st period (N)'], figures['steady'], 1)
    assert _close(cells['saturation (s)'], figures['saturation'], 3)
    assert int(cells['torque-limit hits']) == figures['hits']
    assert _close(cells['internal force RMS (N)'], figures['internal'], 2)
    assert _close(cells['peak abs(f) (N)'], figures['norm'], 1)
    png = out / f'{name}.png'
    data = png.read_bytes()
    assert data[:8] == b'\x89PNG\r\n\x1a\n' and len(data) < 150_000
    assert int.from_bytes(data[16:20], 'big') == 640  # 8 in at 80 dpi


@pytest.mark.ros
@pytest.mark.timeout(1000)
def test_claims_follow_the_table_and_progress_was_shown(quick_all):
    rows = _summary_rows(quick_all['out'])
    rms = {name: float(cells['RMS error (mrad)']) for name, cells in rows.items()}
    text = (quick_all['out'] / 'summary.md').read_text()
    verdicts = {line[5]: line for line in text.splitlines() if line.startswith('- **(')}
    assert sorted(verdicts) == ['a', 'b', 'c', 'd', 'e', 'f']
    for key, line in verdicts.items():
        assert 'NOT EVALUATED' not in line, line

    def verdict(key):
        return verdicts[key].split('.**')[0].rsplit(': ', 1)[1]

    def compared(value, other):  # (a), (e): lower RMS, marginal within 10 %
        if value >= other:
            return 'DOES NOT HOLD'
        return 'HOLDS MARGINALLY' if value > 0.9 * other else 'HOLDS'

    def holds(condition):
        return 'HOLDS' if condition else 'DOES NOT HOLD'

    # The table's RMS errors are rounded to 1 micro-rad: no verdict here sits that close.
    assert verdict('a') == compared(rms['paper-fig6'], rms['paper-fig5'])
    assert verdict('e') == compared(rms['paper-underestimated-hinf'],
                                    rms['paper-underestimated-pid'])
    assert verdict('b') == holds(rms['paper-underestimated-pid'] >= 2.0 * rms['nominal-pid'])
    worst = {law: max(rms[name] for name in names)
             for law, names in analysis.MIXSYN_CASES.items()}
    assert verdict('f') == compared(worst['mixsyn'], min(worst['PID'], worst['H-infinity']))
    steady = {name: float(cells['peak force after 1st period (N)'])
              for name, cells in rows.items() if name.startswith('allocation-')}
    assert verdict('c') == holds(
        steady['allocation-inf_norm'] < 0.99 * steady['allocation-two_norm'])
    internal = {name: float(cells['internal force RMS (N)'])
                for name, cells in rows.items() if name.startswith('allocation-')}
    assert verdict('d') == holds(all(internal['allocation-two_norm'] < 0.99 * value
                                     for name, value in internal.items()
                                     if name != 'allocation-two_norm'))
    lines = quick_all['stdout'].splitlines()
    assert sum(1 for line in lines if line.startswith('[')) == len(experiment.RUNS)
    assert any(line.strip().startswith('sim ') for line in lines)


@pytest.mark.ros
@pytest.mark.timeout(120)
def test_interrupt_stops_every_process_it_started(tmp_path):
    work = tmp_path / 'work'
    process = subprocess.Popen(
        [executable('experiment'), 'paper-fig5', '--output-dir', str(tmp_path / 'out'),
         '--work-dir', str(work), '--domain-id', str(next_domain_id())],
        env=dict(os.environ, PYTHONUNBUFFERED='1'), stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT, text=True)
    try:
        plant_log = work / 'paper-fig5' / 'logs' / 'joint_controller.log'
        assert wait_until(plant_log.exists, 60)
        assert wait_until(lambda: _children(work), 10)
        time.sleep(3.0)
        process.send_signal(signal.SIGINT)
        code = process.wait(40)
    finally:
        if process.poll() is None:
            process.kill()
    output = process.stdout.read()
    assert code == 130, f'exit code {code}; its output:\n{output[-3000:]}'
    assert 'interrupted' in output
    assert wait_until(lambda: not _children(work), 5), _children(work)


def _children(work):
    """Return the pids of live processes whose command line names the work directory."""
    found = []
    for entry in Path('/proc').iterdir():
        if not entry.name.isdigit():
            continue
        try:
            cmdline = (entry / 'cmdline').read_bytes().decode(errors='replace')
            state = (entry / 'stat').read_text().split()[2]
        except OSError:
            continue
        if str(work) in cmdline and state != 'Z' and int(entry.name) != os.getpid():
            found.append(int(entry.name))
    return found


# -- metrics on synthetic data ------------------------------------------------------------------
GEOMETRY = Geometry(PSI, R, K)


def _sample(t, desired, gamma, f_1=0.0, f_2=0.0, tau=0.0):
    return Sample(t, desired, gamma, desired - gamma, f_1, f_2, tau,
                  analysis.internal_force(GEOMETRY, gamma, f_1, f_2))


def test_metrics_of_a_sine_error_match_the_closed_form():
    # 80 samples over exactly 2 periods: mean of sin^2 is 1/2, the peak is sampled.
    amplitude, n = 0.01, 80
    samples = [_sample(PERIOD * (i + 1), 0.8 + amplitude * math.sin(2 * math.pi * i / 40), 0.8,
                       f_1=100.0, f_2=-100.0) for i in range(n)]
    m = analysis.run_metrics(samples, FORCE_LIMIT, TORQUE_LIMIT)
    assert m['rms_error'] == pytest.approx(amplitude / math.sqrt(2.0), rel=1e-12)
    assert m['max_error'] == pytest.approx(amplitude, rel=1e-12)
    assert m['peak_force'] == 100.0
    assert m['peak_force_norm'] == pytest.approx(100.0 * math.sqrt(2.0))
    assert m['settling_time'] is None and m['peak_force_steady'] is None
    assert m['saturation_time'] == 0.0 and m['torque_limit_hits'] == 0
    assert m['samples'] == n


def test_saturation_time_and_torque_hits_count_samples_at_the_limits():
    samples = [_sample(PERIOD * (i + 1), 0.8, 0.8, f_1=510.0 if i < 7 else 300.0,
                       f_2=-508.0 if 10 <= i < 13 else 0.0, tau=-40.0 if i % 10 == 0 else 5.0)
               for i in range(50)]
    m = analysis.run_metrics(samples, FORCE_LIMIT, TORQUE_LIMIT)
    assert m['saturation_time'] == pytest.approx(10 * PERIOD)  # 508 >= 0.995 * 510 = 507.45
    assert m['torque_limit_hits'] == 5
    assert m['peak_force'] == 510.0


@pytest.mark.parametrize('gamma', [0.3, 0.785, 1.2])
def test_internal_force_is_the_null_space_component(gamma):
    j_1, j_2 = GEOMETRY.jacobian(gamma)
    n_1, n_2 = _null_vector(gamma)
    assert j_1 * n_1 + j_2 * n_2 == pytest.approx(0.0, abs=1e-15)
    tau = 12.0
    two_norm = (tau * j_1 / (j_1 ** 2 + j_2 ** 2), tau * j_2 / (j_1 ** 2 + j_2 ** 2))
    assert analysis.internal_force(GEOMETRY, gamma, *two_norm) == pytest.approx(0.0, abs=1e-9)
    preloaded = (two_norm[0] + 100.0 * n_1, two_norm[1] + 100.0 * n_2)
    assert analysis.internal_force(GEOMETRY, gamma, *preloaded) == pytest.approx(100.0)
    # Infinity norm: equal magnitudes, the internal part is what differs from eq. (8).
    f = tau / (abs(j_1) + abs(j_2))
    inf_norm = (f * math.copysign(1.0, j_1), f * math.copysign(1.0, j_2))
    assert analysis.internal_force(GEOMETRY, gamma, *inf_norm) == pytest.approx(
        n_1 * inf_norm[0] + n_2 * inf_norm[1])


def test_settling_time_is_the_last_entry_into_the_band_and_steady_peak_skips_the_start():
    target, amplitude = 1.085, 0.3  # band 6 mrad
    gammas = [0.785] * 10 + [1.0] * 10 + [1.080] * 5 + [1.095] * 3 + [1.087] * 22
    samples = [_sample(PERIOD * (i + 1), target, g, f_1=400.0 if i == 0 else 50.0 + i)
               for i, g in enumerate(gammas)]
    m = analysis.run_metrics(samples, FORCE_LIMIT, TORQUE_LIMIT, step_target=target,
                             step_amplitude=amplitude, steady_from=PERIOD * 10)
    assert m['settling_time'] == pytest.approx(PERIOD * 29)  # 1.095 is 10 mrad off: outside
    assert m['peak_force'] == 400.0 and m['peak_force_steady'] == 50.0 + 49
    never = analysis.run_metrics(samples[:27], FORCE_LIMIT, TORQUE_LIMIT, step_target=target,
                                 step_amplitude=amplitude)
    assert never['settling_time'] is None
    row = analysis.summary_row('x', {'law': 'PID', 'I': 0.71, 'I_hat': 0.71,
                                     'allocation': 'two_norm'}, never, settles=True)
    assert row[analysis.SUMMARY_COLUMNS.index('settling (s)')] == 'not settled'


def test_run_metrics_refuses_no_samples():
    with pytest.raises(analysis.AnalysisError, match='at least one sample'):
        analysis.run_metrics([], FORCE_LIMIT, TORQUE_LIMIT)


# -- claims on synthetic metrics ----------------------------------------------------------------
def _metrics(rms=0.01, max_error=0.02, peak=300.0, steady=None, internal=0.0):
    return {'rms_error': rms, 'max_error': max_error, 'settling_time': None,
            'peak_force': peak, 'peak_force_steady': steady, 'saturation_time': 0.0,
            'torque_limit_hits': 0, 'internal_rms': internal, 'peak_force_norm': peak,
            'samples': 10}


def _verdicts(metrics):
    return {claim.key: claim.verdict for claim in analysis.evaluate_claims(metrics)}


def test_claims_hold_or_not_by_their_stated_criteria():
    metrics = {
        'paper-fig5': _metrics(rms=0.020), 'paper-fig6': _metrics(rms=0.010),
        'paper-underestimated-pid': _metrics(rms=0.020),
        'paper-underestimated-hinf': _metrics(rms=0.030),
        'nominal-pid': _metrics(rms=0.010),
        'allocation-two_norm': _metrics(peak=510.0, steady=500.0, internal=3.0),
        'allocation-inf_norm': _metrics(peak=510.0, steady=450.0, internal=90.0),
        'allocation-blend': _metrics(steady=470.0, internal=40.0),
        'allocation-preload': _metrics(steady=505.0, internal=100.0),
    }
    assert _verdicts(metrics) == {'a': 'holds', 'b': 'holds', 'c': 'holds', 'd': 'holds',
                                  'e': 'does not hold', 'f': 'not evaluated'}
    # (a), (e): lower by less than 10 % is marginal, equal does not hold; (b) needs the RMS
    # error doubled; (c) uses the peak after the first period when there is one, and needs
    # more than 1 %; (d) needs the 2-norm below every other mode.
    metrics['paper-fig6'] = _metrics(rms=0.020)
    metrics['paper-underestimated-hinf'] = _metrics(rms=0.0185)
    metrics['paper-underestimated-pid'] = _metrics(rms=0.0199)
    metrics['allocation-inf_norm'] = _metrics(peak=300.0, steady=496.0, internal=90.0)
    metrics['allocation-blend'] = _metrics(internal=2.99)
    assert _verdicts(metrics) == {'a': 'does not hold', 'b': 'does not hold',
                                  'c': 'does not hold', 'd': 'does not hold',
                                  'e': 'holds marginally', 'f': 'not evaluated'}
    metrics['paper-underestimated-pid'] = _metrics(rms=0.020)
    assert _verdicts(metrics)['b'] == 'holds'  # exactly doubled
    metrics['allocation-two_norm'] = _metrics(peak=510.0, internal=3.0)
    metrics['allocation-inf_norm'] = _metrics(peak=300.0, internal=90.0)
    assert _verdicts(metrics)['c'] == 'holds'  # no first period: the whole-run peak


def test_mixsyn_claim_compares_the_worst_case_of_the_three_inertia_cases():
    metrics = {name: _metrics(rms=0.010, peak=80.0)
               for names in analysis.MIXSYN_CASES.values() for name in names}
    metrics['paper-underestimated-pid'] = _metrics(rms=0.040)
    metrics['paper-underestimated-hinf'] = _metrics(rms=0.030)
    metrics['paper-underestimated-mixsyn'] = _metrics(rms=0.020)
    claim = next(c for c in analysis.evaluate_claims(metrics) if c.key == 'f')
    assert claim.verdict == 'holds'
    assert 'mixsyn 20.000 mrad' in claim.evidence and 'H-infinity 30.000 mrad' in claim.evidence
    metrics['paper-underestimated-mixsyn'] = _metrics(rms=0.028)  # within 10 %: marginal
    assert _verdicts(metrics)['f'] == 'holds marginally'
    metrics['nominal-mixsyn'] = _metrics(rms=0.031)  # its worst case is now nominal
    assert _verdicts(metrics)['f'] == 'does not hold'


def test_claims_without_their_runs_are_not_evaluated_and_say_which_are_missing():
    claims = analysis.evaluate_claims({'paper-fig5': _metrics()})
    assert {c.key: c.verdict for c in claims} == dict.fromkeys('abcdef', 'not evaluated')
    assert 'paper-fig6' in claims[0].evidence
    text = analysis.claims_markdown(claims, {'a': 'Because.'})
    assert '**(a)' in text and 'NOT EVALUATED' in text and '  Because.' in text


# -- command line and process handling ------------------------------------------------------------
def test_list_names_every_scenario_and_run(capsys):
    assert experiment.main(['--list']) == 0
    text = capsys.readouterr().out
    for name in ('paper-fig5', 'paper-fig6', 'paper-underestimated', 'nominal', 'mixsyn',
                 'allocation', *experiment.RUNS):
        assert f'{name}:' in text


def test_unknown_scenario_is_refused_naming_the_known_ones(capsys):
    with pytest.raises(SystemExit) as exit_info:
        experiment.main(['paper-fig7'])
    assert exit_info.value.code == 2
    assert 'paper-fig7' in capsys.readouterr().err


def test_selection_expands_scenarios_and_keeps_single_runs_once():
    names = [spec.name for spec in experiment.selected_runs(
        ['paper-underestimated', 'nominal-pid', 'nominal'])]
    assert names == ['paper-underestimated-pid', 'paper-underestimated-hinf', 'nominal-pid',
                     'nominal-pd', 'nominal-hinf']
    assert len(experiment.RUNS) == 14


def test_scenarios_are_the_brief_s():
    runs = experiment.RUNS
    assert (runs['paper-fig5'].law, runs['paper-fig5'].inertia,
            runs['paper-fig5'].inertia_estimate) == ('pid', 0.36, 0.71)
    assert (runs['paper-fig6'].law, runs['paper-fig6'].inertia) == ('hinf', 0.36)
    assert {(s.law, s.inertia, s.inertia_estimate) for s in scenarios.SCENARIOS[
        'mixsyn'].runs} == {('mixsyn', 0.36, 0.71), ('mixsyn', 0.71, 0.2), ('mixsyn', 0.71, 0.71)}
    assert {(s.law, s.inertia, s.inertia_estimate) for s in scenarios.SCENARIOS[
        'paper-underestimated'].runs} == {('pid', 0.71, 0.2), ('hinf', 0.71, 0.2)}
    paper = [s for s in runs.values() if not s.name.startswith('allocation')]
    assert {s.reference for s in paper} == {scenarios.PAPER_REFERENCE}
    assert all(s.acceleration_feedforward for s in runs.values())
    modes = {s.allocation: s for s in scenarios.SCENARIOS['allocation'].runs}
    assert set(modes) == {'two_norm', 'inf_norm', 'blend', 'preload'}
    assert modes['preload'].preload_force == 100.0 and modes['blend'].blend_weight == 0.5
    assert {(s.law, s.inertia, s.inertia_estimate) for s in modes.values()} == {
        ('pid', 0.71, 0.71)}


def test_params_layer_over_the_configuration_files():
    spec = experiment.RUNS['allocation-preload']
    merged = scenarios.merged_parameters(
        [ROOT / 'config' / 'dualjoint.yaml', ROOT / 'config' / 'lockstep.yaml'],
        spec.node_params())
    assert merged['hydraulic_plant']['lockstep'] is True
    assert merged['hydraulic_plant']['use_sim_time'] is False
    assert all(merged[node]['use_sim_time'] is True for node in scenarios.NODES[1:])
    assert merged['force_allocator']['geometry.r'] == 0.05
    assert merged['force_allocator']['mode'] == 'preload'
    assert merged['force_allocator']['preload_force'] == 100.0
    assert merged['reference_generator']['frequency_hz'] == 2.0
    assert merged['joint_controller']['torque_limit'] == TORQUE_LIMIT


def test_lockstep_timeouts_are_counted_up_to_the_end_of_the_run(tmp_path):
    log = tmp_path / 'plant.log'
    log.write_text('[INFO] started\n'
                   '[WARN] [1.0] [hydraulic_plant]: lockstep: no force command for sample '
                   '4000000 ns after 1.00 s; advancing without it\n'
                   '[WARN] [2.0] [hydraulic_plant]: lockstep: no force command for sample '
                   '9000000000 ns after 1.00 s; advancing without it\n')
    assert experiment.lockstep_timeouts(log, 1_500_000_000) == 1


def test_a_process_that_dies_is_reported_and_the_others_are_stopped(tmp_path):
    group = experiment.ProcessGroup(dict(os.environ), tmp_path, experiment.ExperimentError)
    sleeper = group.start('sleeper', [sys.executable, '-c', 'import time; time.sleep(60)'])
    group.start('failing', [sys.executable, '-c', 'print("bad parameter"); raise SystemExit(3)'])
    try:
        assert wait_until(lambda: group.started['failing'].poll() is not None, 10)
        with pytest.raises(experiment.ExperimentError, match='failing exited with code 3'):
            group.check_alive()
    finally:
        group.stop_all()
    assert sleeper.poll() is not None


@pytest.mark.parametrize('law, pole', [('pid', 5.0), ('hinf', 15.0)])
def test_nominal_closed_loop_poles_are_the_designs_triple_pole(law, pole):
    # PID: poles placed at -p (eq. 17); lead: S has the denominator (s / omega_a + 1)^3 (eq. 21).
    poles = summary.closed_loop_poles(law, 0.71, 0.71, 5.0, 15.0)
    assert len(poles) == 3
    assert all(abs(p + pole) < 1e-3 * pole for p in poles), poles


def test_closed_loop_poles_agree_with_python_control():
    import control

    s = control.tf('s')
    inertia, estimate = 0.71, 0.2
    pid = estimate * (15.0 * s * s + 75.0 * s + 125.0) / s  # K_d, K_p, K_i for p = 5
    lead = estimate * 225.0 * (3.0 * s / 15.0 + 1.0) / (3.0 * (s / 45.0 + 1.0))
    for law, controller in (('pid', pid), ('hinf', lead)):
        expected = sorted(control.feedback(controller / (inertia * s * s), 1).poles(),
                          key=lambda p: (p.real, p.imag))
        poles = sorted(summary.closed_loop_poles(law, inertia, estimate, 5.0, 15.0),
                       key=lambda p: (p.real, p.imag))
        assert poles == pytest.approx(expected, rel=1e-9)
