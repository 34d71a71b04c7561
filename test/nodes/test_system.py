"""
The five executables as separate processes over DDS, as a user runs them.

One system is started for the module (starting five Python processes costs seconds); the tests
run in file order against it: flow at rate, step settling, live parameters, malformed input,
then the watchdog.  Each test that needs a fresh system starts its own on another domain.
"""

import math
import os
from pathlib import Path
import signal
import subprocess
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
import pytest
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from ros_helpers import (
    CONFIG,
    keep_all_qos,
    next_domain_id,
    NODES,
    Probe,
    Processes,
    ROOT,
    run_namespace,
    start_lockstep_sine,
    wait_until,
    watch_simulated_time,
)
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from dualjoint_ros.core.closed_loop import simulate
from dualjoint_ros.core.trajectory import ReferenceProfile
from msg_adapters import is_valves_centred, joint_reading_from_msg, stamp_to_ns

pytestmark = pytest.mark.ros

RECORD_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=2000,
                        reliability=ReliabilityPolicy.RELIABLE)


def start_system(processes, *ros_args, label=''):
    """Start the five nodes, each its own process, with the default parameter file."""
    return {name: processes.start(name, '--params-file', CONFIG, *ros_args, label=label + name)
            for name in NODES}


def diagnostics_of(probe):
    """Return a dict node name -> (level byte, message, key/values), updated live."""
    latest = {}

    def keep(msg):
        for status in msg.status:
            latest[status.name] = (status.level, status.message,
                                   {kv.key: kv.value for kv in status.values})
    probe.node.create_subscription(DiagnosticArray, '/diagnostics', keep, 50)
    return latest


def all_ok(diagnostics, namespace=''):
    return all(diagnostics.get(f'{namespace}/{name}', (None,))[0] == DiagnosticStatus.OK
               for name in NODES)


@pytest.fixture(scope='module')
def system(tmp_path_factory):
    domain = next_domain_id()
    processes = Processes(domain, tmp_path_factory.mktemp('system'))
    probe = Probe(domain)
    try:
        started = start_system(processes)
        diagnostics = diagnostics_of(probe)
        truth = probe.collect(JointState, 'joint/true_state', RECORD_QOS)
        assert wait_until(lambda: all_ok(diagnostics), 60), diagnostics
        yield {'processes': processes, 'probe': probe, 'nodes': started,
               'diagnostics': diagnostics, 'truth': truth}
    finally:
        probe.close()
        processes.stop_all()


def test_samples_flow_at_the_plant_rate(system):
    """
    The probe receives every sample the plant sends, and the plant sends at its rate.

    Counted per diagnostics window: the samples the plant reports it sent (answered or
    replaced) against those the probe received stamped within that window; one sample at each
    end of a window may fall on either side.  The plant's own rate is a property of the machine
    (its timer is late when the machine does not schedule it: 400 Hz was seen in CI), so it is
    bounded loosely over its stamps, gaps longer than 15 ms (7 periods) left out.
    """
    truth, period, stall = system['truth'], 2_000_000, 15_000_000
    reports = []

    def keep(msg):
        reports.extend((stamp_to_ns(msg.header.stamp), status.values) for status in msg.status
                       if status.name == '/hydraulic_plant')
    system['probe'].node.create_subscription(DiagnosticArray, '/diagnostics', keep, 50)
    assert wait_until(lambda: len(reports) >= 4, 10), len(reports)
    time.sleep(0.1)  # the samples up to the last report arrive
    stamps = [stamp_to_ns(msg.header.stamp) for msg in list(truth)]
    assert all(b > a for a, b in zip(stamps, stamps[1:]))
    for (begin, _), (end, values) in zip(reports[1:4], reports[2:4]):
        sent = int(next(kv.value for kv in values if kv.key == 'samples'))
        received = sum(1 for s in stamps if begin < s <= end)
        assert received >= sent - 2, f'{received} samples received of {sent} sent'
        window = [s for s in stamps if begin < s <= end]
        stalled = sum(b - a - period for a, b in zip(window, window[1:]) if b - a > stall)
        rate = (len(window) - 1) / ((window[-1] - window[0] - stalled) * 1e-9)
        assert rate > 0.5 * 500.0, \
            f'{rate:.0f} Hz sent of 500 Hz ({stalled * 1e-6:.0f} ms of plant stalls left out)'


def test_closed_loop_settles_a_step_within_one_milliradian(system):
    """
    The step of 0.2 rad settles: within 1 mrad for 0.5 s, starting within 5 s of the step.

    Any such window counts, not only the last one: on a loaded test machine a stall of the
    whole system after settling (seen as 26 % deadline misses) moves the joint by about a
    milliradian, which is the machine's doing, not the controller's.
    """
    probe, truth = system['probe'], system['truth']
    requested = time.time_ns()
    results = probe.set_parameters(
        'reference_generator', {'profile': 'step', 'offset': 0.785, 'amplitude': 0.2})
    assert all(result.successful for result in results), results
    time.sleep(6.0)
    samples = [(stamp_to_ns(msg.header.stamp), joint_reading_from_msg(msg).gamma)
               for msg in list(truth) if stamp_to_ns(msg.header.stamp) > requested]
    assert len(samples) > 1000, len(samples)
    window, band = 500_000_000, 1e-3
    settled, start = None, 0
    for index, (sample, gamma) in enumerate(samples):
        if abs(gamma - 0.985) > band:
            start = index + 1
        elif sample - samples[start][0] >= window and index - start > 100:
            settled = samples[start][0]
            break
    late = [abs(gamma - 0.985) for sample, gamma in samples
            if sample > samples[-1][0] - window]
    assert settled is not None, \
        f'never within 1 mrad for 0.5 s; max error over the last 0.5 s {1e3 * max(late):.3f} mrad'
    assert settled - requested < 5_000_000_000, f'settled {(settled - requested) * 1e-9:.2f} s'


def test_live_parameter_change_takes_effect(system):
    probe, diagnostics = system['probe'], system['diagnostics']
    result, = probe.set_parameters('joint_controller', {'controller_type': 'hinf'})
    assert result.successful, result.reason
    assert probe.get_parameters('joint_controller', ['controller_type']) == {
        'controller_type': 'hinf'}
    assert wait_until(lambda: diagnostics['/joint_controller'][2].get('controller_type')
                      == 'hinf', 5)


def test_invalid_parameter_is_refused_with_its_reason_and_the_node_keeps_running(system):
    probe = system['probe']
    result, = probe.set_parameters('joint_controller', {'inertia_estimate': -1.0})
    assert not result.successful
    assert 'inertia_estimate' in result.reason and 'out of range' in result.reason
    result, = probe.set_parameters('force_allocator', {'mode': 'three_norm'})
    assert not result.successful and 'two_norm' in result.reason
    assert probe.get_parameters('joint_controller', ['inertia_estimate']) == {
        'inertia_estimate': 0.71}
    assert all(process.poll() is None for process in system['nodes'].values())


BAD = 'malformed_by_the_test'  # header.frame_id of the test's own malformed messages


def _bad_joint_states():
    """Malformed samples stamped now (a loop input ignores older stamps as another source)."""
    def state(names, position=(), velocity=(), effort=(), stamp=None):
        msg = JointState(name=list(names), position=list(position), velocity=list(velocity),
                         effort=list(effort))
        msg.header.stamp.sec = int(time.time()) + 1 if stamp is None else stamp
        msg.header.frame_id = BAD
        return msg
    return [
        ('actuators/state', state(['actuator_1', 'actuator_2'], [0.2, 0.21], [math.nan, 0.0],
                                  [0.0, 0.0])),
        ('actuators/state', state(['actuator_1'], [0.2], [0.0], [0.0])),
        ('actuators/state', state(['actuator_1', 'actuator_2'], [0.2, 0.21], [0.0, 0.0],
                                  [0.0, 0.0], stamp=0)),
        ('joint/state', state(['joint'], [math.inf], [0.0], [0.0])),
        ('joint/state', state(['elbow'], [0.5], [0.0], [0.0])),
        ('joint/effort_command', state(['joint'], effort=[math.nan])),
        ('joint/effort_command', state(['joint'], effort=[1.0, 2.0])),
        ('actuators/force_command', state(['actuator_1', 'actuator_2'], effort=[math.inf, 0.0])),
        ('actuators/force_command', state([], effort=[])),
    ]


def test_malformed_messages_are_dropped_counted_and_survived(system):
    probe, diagnostics = system['probe'], system['diagnostics']
    outputs = {topic: probe.collect(JointState, topic, RECORD_QOS) for topic in (
        'joint/state', 'joint/effort_command', 'actuators/force_command')}
    publishers = {topic: probe.publisher(JointState, topic) for topic, _ in _bad_joint_states()}
    reference = probe.publisher(JointTrajectory, 'joint/reference')
    # Published only once the nodes have discovered them (a fresh publisher's first messages
    # are lost otherwise: seen in CI on a loaded machine, where the plant got none).
    assert wait_until(lambda: all(publisher.get_subscription_count() > 0 for publisher in
                                  (*publishers.values(), reference)), 15), \
        {topic: publisher.get_subscription_count() for topic, publisher in publishers.items()}
    bad_reference = JointTrajectory(joint_names=['joint'], points=[])
    bad_reference.header.stamp.sec = 1
    nan_point = JointTrajectory(joint_names=['joint'], points=[
        JointTrajectoryPoint(positions=[math.nan])])
    nan_point.header.stamp.sec = 1

    def dropped(name):
        values = diagnostics.get(f'/{name}', (None, '', {}))[2]
        return int(values.get('dropped_messages', '0'))

    def send_round():
        """Send every bad message once, stamped now; True once every node counted drops."""
        # A loop input keeps the latest sample only (depth 1): on a loaded machine a node's
        # own producer may replace a bad sample before the node takes it, so the round is
        # repeated until each node has counted some.  Stamped afresh each round, so that a
        # bad sample is never older than the producer's (it would be another source).
        for topic, msg in _bad_joint_states():
            publishers[topic].publish(msg)
            time.sleep(0.01)
        for msg in (bad_reference, nan_point):
            reference.publish(msg)
        return all(dropped(name) > 0 for name in NODES[:4])
    assert wait_until(send_round, 10, 0.2), {name: dropped(name) for name in NODES}
    assert all(process.poll() is None for process in system['nodes'].values())
    for topic, received in outputs.items():
        published_by_nodes = [msg for msg in received if msg.header.frame_id != BAD]
        assert published_by_nodes, topic
        for msg in published_by_nodes:
            assert all(math.isfinite(v) for v in (*msg.position, *msg.velocity, *msg.effort))


def test_watchdog_goes_safe_and_recovers_by_itself(system):
    diagnostics, truth = system['diagnostics'], system['truth']
    allocator = system['nodes']['force_allocator']
    stopped = time.time_ns()
    os.kill(allocator.pid, signal.SIGSTOP)
    try:
        assert wait_until(lambda: diagnostics['/hydraulic_plant'][0] == DiagnosticStatus.ERROR,
                          5), diagnostics['/hydraulic_plant']
        # Valves centred: from input_timeout (50 ms) after the commands stopped the plant holds
        # the joint where it stood (samples marked valves_centred), not a zero force that
        # would leave it free.  Judged on the first judged_count (100) samples stamped 0.2 s or
        # more after the stop.  The plant itself can stand still meanwhile: its publish waits
        # while the stopped allocator's shared-memory port is full (docs/safety.md), so those
        # samples may come late.  The one exception is a sample just after the plant stood
        # still for longer than input_timeout (it simulates that catch-up with the command it
        # had: it could not have received any meanwhile).
        start, judged_count = stopped + 200_000_000, 100

        def since_stop():
            samples = [msg for msg in list(truth) if stamp_to_ns(msg.header.stamp) >= stopped]
            return samples, [stamp_to_ns(msg.header.stamp) for msg in samples]

        assert wait_until(lambda: sum(s >= start for s in since_stop()[1]) > judged_count, 10), \
            'the probe never received the samples after the stop'
        samples, stamps = since_stop()
        judged = [msg for index, msg in enumerate(samples) if index > 0
                  and stamps[index] >= start
                  and stamps[index] - stamps[index - 1] <= 50_000_000][:judged_count]
        stalls = [(b - a) * 1e-6 for a, b in zip(stamps, stamps[1:]) if b - a > 50_000_000]
        assert len(judged) > 10, f'{len(judged)} samples judged; plant stalls {stalls} ms'
        assert all(is_valves_centred(msg) for msg in judged), [m.header.frame_id for m in judged]
        angles = [joint_reading_from_msg(msg).gamma for msg in judged]
        assert max(angles) - min(angles) < 2e-3, f'held joint moved {max(angles) - min(angles)}'
    finally:
        os.kill(allocator.pid, signal.SIGCONT)
    # Recovered: the plant simulates with the commands again and every node reports OK.  The
    # bound is loose (the resumed allocator and the plant's next report take a second or two);
    # the message names each node's report, so a late or a wrong one shows which it was.
    assert wait_until(lambda: diagnostics['/hydraulic_plant'][0] == DiagnosticStatus.OK, 10), \
        diagnostics['/hydraulic_plant']
    assert wait_until(lambda: all_ok(diagnostics), 10), diagnostics


@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM], ids=['SIGINT', 'SIGTERM'])
def test_every_executable_exits_cleanly_on_signal(processes, sig):
    started = [processes.start(name) for name in (*NODES, 'system')]
    assert wait_until(lambda: all(processes.log(process).count(' running') >= (
        5 if process.label == 'system' else 1) for process in started), 60)
    time.sleep(1.0)
    assert all(process.poll() is None for process in started)
    codes = {process.label: processes.stop(process, sig) for process in started}
    assert codes == {process.label: 0 for process in started}, {
        process.label: processes.log(process)[-500:] for process in started}


def test_bad_params_file_makes_the_executable_exit_naming_the_parameter(processes, tmp_path):
    bad = tmp_path / 'bad.yaml'
    bad.write_text('joint_controller:\n  ros__parameters:\n    pid.pole: -5.0\n')
    process = processes.start('joint_controller', '--params-file', str(bad))
    assert process.wait(30) == 1
    assert 'pid.pole' in processes.log(process)


def test_second_namespaced_instance_runs_without_crosstalk(processes, domain_id):
    start_system(processes)
    start_system(processes, '-r', '__ns:=/joint2', label='joint2_')
    probe = Probe(domain_id)
    try:
        diagnostics = diagnostics_of(probe)
        # Both loops up: all ten nodes report and none is in ERROR.  Ten processes on two cores
        # miss deadlines, so a WARN about them is no reason to wait on (seen for over 60 s).
        names = [f'{namespace}/{name}' for namespace in ('', '/joint2') for name in NODES]
        assert wait_until(lambda: all(diagnostics.get(name, (DiagnosticStatus.ERROR,))[0]
                                      != DiagnosticStatus.ERROR for name in names), 60), \
            {name: diagnostics.get(name, ('never reported',))[:2] for name in names}
        first = probe.collect(JointState, '/joint/true_state', RECORD_QOS)
        second = probe.collect(JointState, '/joint2/joint/true_state', RECORD_QOS)
        assert wait_until(lambda: first and second, 30), 'the probe hears no true_state'
        results = probe.set_parameters('/joint2/reference_generator',
                                       {'profile': 'step', 'amplitude': 0.2})
        assert all(result.successful for result in results), results
        moved = wait_until(
            lambda: abs(joint_reading_from_msg(second[-1]).gamma - 0.985) < 5e-3, 20)
        assert moved, joint_reading_from_msg(second[-1]).gamma
        time.sleep(2.0)  # the first joint watched while the second holds its step
        # Crosstalk would step the first joint by 0.2 rad too, and keep it there.  Holding, it
        # stays within the timing noise of ten processes on two cores (seen up to 2.2 mrad),
        # but a stall of the machine can centre its valves and release them (a transient of
        # 46 mrad seen once in CI): the median is bounded tightly, the peak by half the step.
        still = sorted(abs(joint_reading_from_msg(msg).gamma - 0.785) for msg in first[-1000:])
        median, peak = still[len(still) // 2], still[-1]
        assert median < 5e-3 and peak < 0.1, \
            f'first joint moved by {1e3 * median:.2f} mrad (median), {1e3 * peak:.2f} mrad (peak)'
        assert probe.get_parameters('/reference_generator', ['profile']) == {'profile': 'hold'}
    finally:
        probe.close()


WINDOW = (4_000_000_000, 8_000_000_000)  # ns of simulated time compared between two runs
PACE = 2.0  # lockstep_real_time_factor of those runs
STOP_S = 0.2  # s a lockstep run's plant stands still, longer than input_timeout (50 ms)


def _lockstep_run(tmp_path, label, composed=False, stops=0):
    """
    Return {stamp: true state} of a lockstep sine run up to WINDOW's end, separate or composed.

    The probe is there from the run's first sample (start_lockstep_sine).  It records the
    serialized samples and reads them afterwards.  The run is paced at PACE times real time
    (lockstep_real_time_factor): unpaced, a composed run goes at 7x and more, and the plant's
    5000 samples kept for resending (LOCKSTEP_SAMPLE_HISTORY) covered a stall of the probe of
    barely a second (CI: 1402 of 2001 received); at PACE they cover 5 s.  The probe's reader
    keeps what it has not taken yet (keep_all_qos).  stops: how many times the plant's
    process is stood still (SIGSTOP) for STOP_S while the run goes, as a loaded machine does.
    """
    domain = next_domain_id()
    processes = Processes(domain, tmp_path)
    probe = Probe(domain)
    try:
        truth = probe.collect(JointState, f'{run_namespace(label)}/joint/true_state',
                              keep_all_qos(), raw=True)
        start_lockstep_sine(processes, probe, label, composed,
                            plant={'lockstep_real_time_factor': PACE})

        def last_stamp():
            return stamp_to_ns(deserialize_message(truth[-1], JointState).header.stamp)
        plant = next(p for p in processes.started if p.label == f'{label}_' + (
            'system' if composed else 'hydraulic_plant'))
        for _ in range(stops):
            assert wait_until(lambda: truth, 60)
            os.kill(plant.pid, signal.SIGSTOP)
            try:
                time.sleep(STOP_S)
            finally:
                os.kill(plant.pid, signal.SIGCONT)
            time.sleep(STOP_S)
        assert wait_until(lambda: truth and last_stamp() > WINDOW[1], 120), len(truth)
        samples = {}
        for data in list(truth):
            msg = deserialize_message(data, JointState)
            samples[stamp_to_ns(msg.header.stamp)] = tuple(msg.position) + tuple(msg.velocity)
        return {stamp: value for stamp, value in samples.items() if stamp <= WINDOW[1]}
    finally:
        probe.close()
        processes.stop_all()


def test_lockstep_runs_repeat_sample_for_sample_in_both_layouts_and_track_the_sine(tmp_path):
    """
    Lockstep runs agree sample for sample: separate processes, composed, the core's chain.

    The composed runner delivers between its nodes in the process (intra_process), the
    separate layout over DDS: each run's every sample received equals the core chain's
    (closed_loop.simulate, config/dualjoint.yaml's defaults, the lockstep seed) bit for bit,
    so the two layouts give the same trajectory.
    """
    runs = {'separate': _lockstep_run(tmp_path, 'separate'),
            'composed': _lockstep_run(tmp_path, 'composed', composed=True)}
    for layout, whole in runs.items():
        _assert_repeats_the_core_chain(layout, whole)
    separate = {stamp: value for stamp, value in runs['separate'].items() if stamp >= WINDOW[0]}
    errors = [0.785 + 0.3 * math.sin(2 * math.pi * 0.5 * stamp * 1e-9) - separate[stamp][0]
              for stamp in sorted(separate)]
    rms = math.sqrt(sum(e * e for e in errors) / len(errors))
    assert rms < 5e-3, f'sine tracking RMS {1e3 * rms:.2f} mrad'


def test_a_paced_lockstep_run_stood_still_by_the_machine_repeats_the_core_chain(tmp_path):
    """
    A paced composed run stood still 8 times for 0.2 s still equals the core chain.

    Paced, the plant takes a step a while after its answer came; a machine that stands the
    process still in between must not make the answer stale (valves centred for that step:
    the run parted from the chain at one step and never came back, seen in CI).
    """
    _assert_repeats_the_core_chain(
        'stood still', _lockstep_run(tmp_path, 'stood_still', composed=True, stops=8))


def _assert_repeats_the_core_chain(layout, whole, period=2_000_000):
    """
    Assert that a lockstep run has every sample of WINDOW and each equals the core chain's.

    The chain: closed_loop.simulate with config/dualjoint.yaml's defaults and the lockstep
    seed.  A failure names where the run parted from it, over all it received.
    """
    chained = simulate(ReferenceProfile('sine'), WINDOW[1] * 1e-9)
    by_stamp = {(index + 1) * period: (gamma, gamma_dot) for index, (gamma, gamma_dot) in
                enumerate(zip(chained.gamma, chained.gamma_dot))}
    run = {stamp: value for stamp, value in whole.items() if stamp >= WINDOW[0]}
    expected = (WINDOW[1] - WINDOW[0]) // period + 1
    assert len(run) == expected, \
        f'{layout}: {len(run)} of {expected} samples received; missing {_gaps(run, period)}'
    assert all(stamp % period == 0 for stamp in whole)
    unlike = sorted(stamp for stamp in run if run[stamp] != by_stamp[stamp])
    parted = min((stamp for stamp in whole if whole[stamp] != by_stamp[stamp]), default=None)
    assert unlike == [], f'{layout}: {len(unlike)} of {len(run)} samples differ from the ' \
        f'core chain, first at {unlike[0] if unlike else None} ns; the run parted from it ' \
        f'at {parted} ns (received from {min(whole)} ns)'


def test_lockstep_pace_bounds_the_run_and_is_changed_live(tmp_path):
    """
    Paced at 0.25, a composed lockstep run goes at most a quarter of real time; unpaced live, fast.

    lockstep_real_time_factor set to 0 while it runs (as ros2 param set does): the run goes as
    fast as the loop answers.

    Upper bounds hold on any machine; the unpaced run is only asked to go twice the paced
    bound (an idle machine runs it at 7x real time and more).
    """
    domain = next_domain_id()
    processes = Processes(domain, tmp_path)
    probe = Probe(domain)
    try:
        label = 'paced'
        sim_s = watch_simulated_time(probe, label)

        def rate_over(seconds):
            """Return simulated seconds per wall second over the next seconds of wall time."""
            sim, wall = sim_s(), time.monotonic()
            time.sleep(seconds)
            return (sim_s() - sim) / (time.monotonic() - wall)
        start_lockstep_sine(processes, probe, label, composed=True,
                            plant={'lockstep_real_time_factor': 0.25})
        assert wait_until(lambda: sim_s() > 0.1, 60), f'the run reached {sim_s():.3f} s'
        paced = rate_over(2.0)
        # The slack: 50 ms of simulated time, 200 ms of the probe's own lag at either end.
        assert 0.0 < paced <= 0.25 + 0.05 / 2.0, f'paced at 0.25: {paced:.3f}x real time'
        probe.set_parameters(f'{run_namespace(label)}/hydraulic_plant',
                             {'lockstep_real_time_factor': 0.0})
        unpaced = rate_over(2.0)
        assert unpaced > 0.5, f'unpaced: {unpaced:.3f}x real time (paced: {paced:.3f}x)'
        print(f'lockstep composed: {paced:.3f}x real time paced at 0.25, {unpaced:.2f}x unpaced')
    finally:
        probe.close()
        processes.stop_all()


def _gaps(run, period):
    """Name the stretches of the window (first stamp in s, length) with no sample received."""
    gaps, expected = [], WINDOW[0]
    for stamp in sorted(run) + [WINDOW[1] + period]:
        if stamp > expected:
            gaps.append(f'{expected * 1e-9:.3f} s x{(stamp - expected) // period}')
        expected = stamp + period
    return ', '.join(gaps) or 'none'


def test_start_script_stops_every_node_with_no_orphans(tmp_path, domain_id):
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain_id),
               ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    for sig in (signal.SIGTERM, signal.SIGINT):
        log_dir = tmp_path / sig.name
        script = subprocess.Popen(
            ['bash', str(ROOT / 'scripts' / 'start_system.sh'), '--params-file', CONFIG,
             '--log-dir', str(log_dir)], env=env, start_new_session=True,
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        try:
            pids_file = log_dir / 'pids'
            assert wait_until(lambda: pids_file.exists()
                              and len(pids_file.read_text().split('\n')) > len(NODES), 10)
            pids = [int(line.split()[1]) for line in pids_file.read_text().splitlines()]
            time.sleep(3.0)
            script.send_signal(sig)
            assert script.wait(15) == 0
        finally:
            if script.poll() is None:
                os.killpg(script.pid, signal.SIGKILL)
        orphans = [pid for pid in pids if _alive(pid)]
        assert orphans == [], script.stdout.read()
        node_processes = subprocess.run(['pgrep', '-f', f'--log-dir {log_dir}'],
                                        capture_output=True, text=True).stdout.split()
        assert node_processes == []


def _alive(pid):
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return Path(f'/proc/{pid}/stat').read_text().split()[2] != 'Z'
