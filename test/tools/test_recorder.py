"""
Tests of the recorder: bag format, flushes that survive kill -9, repair, and the executable.

The in-process tests drive BagWriter with messages serialized by rclpy (not by rosbags) and
copy the bag directory between flushes: a copy is what a kill -9 at that moment leaves.  The
process tests run the installed executable against a probe on a private domain and stop it
with SIGINT, SIGTERM and SIGKILL.  Bags are read back with rosbags (Jazzy type store) and with
the mcap package's linear (non-seeking) reader, which needs no summary.
"""

import io
import itertools
import os
from pathlib import Path
import re
import shutil
import signal
import subprocess
import time

from builtin_interfaces.msg import Duration, Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from mcap.exceptions import McapError
from mcap.reader import make_reader
import pytest
from rclpy.serialization import deserialize_message, serialize_message
from ros_helpers import (
    executable,
    Probe,
    run_namespace,
    start_lockstep_sine,
    wait_until,
    watch_simulated_time,
)
from rosbags.rosbag2 import Reader, ReaderError
from rosbags.typesys import get_typestore, Stores
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint
import yaml

from dualjoint_ros.nodes.qos import LOOP_QOS
from dualjoint_ros.tools import recorder
from dualjoint_ros.tools.bag_storage import BagWriter, MCAP_END, repair
from dualjoint_ros.tools.recorder import bag_qos, TOPICS
from msg_adapters import stamp_to_ns

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
PROGRESS = re.compile(r'^\[recorder\]\s+[\d.]+ s\s+(\d+) messages', re.MULTILINE)


# -- messages -----------------------------------------------------------------------------------
def _stamp(ns):
    return Time(sec=ns // 10**9, nanosec=ns % 10**9)


def joint_state(index, stamp_ns):
    msg = JointState(name=['gamma', 'l1'], position=[0.001 * index, 0.2 + 1e-6 * index],
                     velocity=[float(index), -1.5], effort=[2.0 * index, 0.0])
    msg.header.stamp = _stamp(stamp_ns)
    msg.header.frame_id = f'frame{index}'
    return msg


def trajectory(index, stamp_ns):
    msg = JointTrajectory(joint_names=['gamma'], points=[JointTrajectoryPoint(
        positions=[0.5 + 0.01 * index], velocities=[0.1], accelerations=[-0.25 * index],
        time_from_start=Duration(sec=0, nanosec=1000 * index))])
    msg.header.stamp = _stamp(stamp_ns)
    return msg


def diagnostics(index, stamp_ns):
    msg = DiagnosticArray(status=[DiagnosticStatus(
        level=DiagnosticStatus.WARN, name=f'/node{index}', message='running',
        hardware_id='dualjoint', values=[KeyValue(key='count', value=str(index))])])
    msg.header.stamp = _stamp(stamp_ns)
    return msg


def content(msg):
    """Return the fields of an rclpy or a rosbags message as plain Python values."""
    stamp = (msg.header.stamp.sec, msg.header.stamp.nanosec, msg.header.frame_id)
    if hasattr(msg, 'position'):
        return (stamp, list(msg.name), list(msg.position), list(msg.velocity),
                list(msg.effort))
    if hasattr(msg, 'points'):
        return (stamp, list(msg.joint_names), [
            (list(p.positions), list(p.velocities), list(p.accelerations),
             p.time_from_start.sec, p.time_from_start.nanosec) for p in msg.points])
    return (stamp, [(s.level if isinstance(s.level, int) else ord(s.level), s.name, s.message,
                     s.hardware_id, [(kv.key, kv.value) for kv in s.values])
                    for s in msg.status])


# -- readers ------------------------------------------------------------------------------------
class _Unseekable(io.RawIOBase):
    """A file seen as a pipe, so that mcap's make_reader picks its non-seeking reader."""

    def __init__(self, stream):
        self._stream = stream

    def readable(self):
        return True

    def seekable(self):
        return False

    def readinto(self, buffer):
        data = self._stream.read(len(buffer))
        buffer[:len(data)] = data
        return len(data)


def read_rosbags(bag):
    """Return ([(topic, stamp, raw, type name)] in file order, {topic: metadata count})."""
    with Reader(bag) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        messages = [(c.topic, stamp, bytes(raw), c.msgtype)
                    for c, stamp, raw in reader.messages()]
    return messages, counts


MSG_CLASSES = {spec.type_name: spec.msg_class for spec in TOPICS.values()}


def decoded_by_rclpy(type_name, raw):
    return content(deserialize_message(raw, MSG_CLASSES[type_name]))


def decoded_by_rosbags(type_name, raw):
    return content(TYPESTORE.deserialize_cdr(raw, type_name))


def mcap_file(bag):
    (path,) = Path(bag).glob('*.mcap')
    return path


def read_mcap_linear(bag):
    """Return [(topic, log time, raw)] read by mcap's non-seeking reader, in file order."""
    with open(mcap_file(bag), 'rb') as stream:
        reader = make_reader(io.BufferedReader(_Unseekable(stream)), validate_crcs=True)
        assert type(reader).__name__ == 'NonSeekingReader'
        return [(channel.topic, message.log_time, bytes(message.data))
                for schema, channel, message in reader.iter_messages(log_time_order=False)]


def read_metadata(bag):
    return yaml.safe_load((Path(bag) / 'metadata.yaml').read_text())[
        'rosbag2_bagfile_information']


# -- in-process: the writer and its flushes -----------------------------------------------------
TOPIC_CASES = (('/joint/state', joint_state), ('/joint/reference', trajectory),
               ('/diagnostics', diagnostics))
TABLE_KEYS = {'/joint/state': 'joint/state', '/joint/reference': 'joint/reference',
              '/diagnostics': '/diagnostics'}


def _open_bag(path):
    bag = BagWriter(path)
    bag.open()
    connections = {}
    for topic, _ in TOPIC_CASES:
        spec = TOPICS[TABLE_KEYS[topic]]
        connections[topic] = bag.add_connection(
            topic, spec.type_name, typestore=TYPESTORE, offered_qos_profiles=[bag_qos(spec.qos)])
    return bag, connections


def _write(bag, connections, start, count, written):
    for index in range(start, start + count):
        topic, build = TOPIC_CASES[index % len(TOPIC_CASES)]
        stamp = 10**18 + 1000 * index
        msg = build(index, stamp - 7)
        raw = serialize_message(msg)
        bag.write(connections[topic], stamp, raw)
        written.append((topic, stamp, raw, content(msg)))


def _check_bag(bag, expected, decode=True):
    messages, counts = read_rosbags(bag)
    assert [(t, s, r) for t, s, r, _ in messages] == [(t, s, r) for t, s, r, _ in expected]
    if decode:
        assert [decoded_by_rclpy(m, r) for _, _, r, m in messages] == [c for *_, c in expected]
    assert read_mcap_linear(bag) == [(t, s, r) for t, s, r, _ in expected]
    metadata = read_metadata(bag)
    assert metadata['message_count'] == len(expected)
    assert counts == {topic: sum(1 for t, *_ in expected if t == topic)
                      for topic, _ in TOPIC_CASES}


def test_every_flush_leaves_a_complete_bag_and_unflushed_data_stays_out(tmp_path):
    bag, connections = _open_bag(tmp_path / 'bag')
    bag.checkpoint()
    written, flushed = [], []
    for round_index, count in enumerate((0, 1, 2, 250, 3000, 7)):  # chunks < 1 MiB
        _write(bag, connections, len(written), count, written)
        snapshot = tmp_path / f'killed_before_flush_{round_index}'
        shutil.copytree(bag.path, snapshot)  # what a kill -9 now leaves
        _check_bag(snapshot, flushed)
        bag.checkpoint()
        flushed = list(written)
        snapshot = tmp_path / f'killed_after_flush_{round_index}'
        shutil.copytree(bag.path, snapshot)
        _check_bag(snapshot, flushed)
        with open(mcap_file(snapshot), 'rb') as stream:
            assert stream.read()[-len(MCAP_END):] == MCAP_END
    bag.close()
    _check_bag(bag.path, written)


def test_a_full_chunk_is_flushed_without_waiting_for_the_period(tmp_path):
    bag, connections = _open_bag(tmp_path / 'bag')
    bag.checkpoint()
    written = []
    _write(bag, connections, 0, 12000, written)  # about 1.6 MiB: one 1 MiB chunk is full
    snapshot = tmp_path / 'killed'
    shutil.copytree(bag.path, snapshot)
    messages = read_mcap_linear(snapshot)
    assert 6000 < len(messages) < len(written)
    assert messages == [(t, s, r) for t, s, r, _ in written[:len(messages)]]
    assert [r for _, _, r, _ in read_rosbags(snapshot)[0]] == [r for *_, r in messages]
    bag.close()
    _check_bag(bag.path, written)


def test_closed_bag_has_the_summary_and_metadata_of_a_jazzy_bag(tmp_path):
    bag, connections = _open_bag(tmp_path / 'bag')
    bag.checkpoint()
    written = []
    _write(bag, connections, 0, 300, written)
    bag.close()
    with open(mcap_file(bag.path), 'rb') as stream:
        reader = make_reader(stream)
        summary = reader.get_summary()
        assert summary.statistics.message_count == 300
        assert sorted(summary.statistics.channel_message_counts.values()) == [100, 100, 100]
        assert {s.name for s in summary.schemas.values()} == {
            'sensor_msgs/msg/JointState', 'trajectory_msgs/msg/JointTrajectory',
            'diagnostic_msgs/msg/DiagnosticArray'}
        assert all(s.encoding == 'ros2msg' and s.data for s in summary.schemas.values())
        assert {c.message_encoding for c in summary.channels.values()} == {'cdr'}
        indexed = [(c.topic, m.log_time, bytes(m.data)) for _, c, m in reader.iter_messages()]
    assert indexed == [(t, s, r) for t, s, r, _ in written]
    metadata = read_metadata(bag.path)
    assert metadata['version'] == 8
    assert metadata['storage_identifier'] == 'mcap'
    assert metadata['relative_file_paths'] == ['bag.mcap']
    assert metadata['starting_time']['nanoseconds_since_epoch'] == 10**18
    assert metadata['duration']['nanoseconds'] == 1000 * 299
    topics = {t['topic_metadata']['name']: t for t in metadata['topics_with_message_count']}
    state = topics['/joint/state']
    assert state['message_count'] == 100
    assert state['topic_metadata']['type'] == 'sensor_msgs/msg/JointState'
    assert state['topic_metadata']['type_description_hash'].startswith('RIHS01_')
    # Version 8 keeps the offered QoS as a YAML string with enum numbers (rmw values).
    (qos,) = yaml.safe_load(state['topic_metadata']['offered_qos_profiles'])
    assert (qos['history'], qos['depth'], qos['reliability'], qos['durability']) == (
        LOOP_QOS.history.value, 1, LOOP_QOS.reliability.value, LOOP_QOS.durability.value)
    (qos,) = yaml.safe_load(topics['/diagnostics']['topic_metadata']['offered_qos_profiles'])
    assert qos['depth'] == 10


def _flushed_twice(tmp_path):
    """Return (open bag, messages of the first flush, of both, MCAP file after each)."""
    bag, connections = _open_bag(tmp_path / 'bag')
    bag.checkpoint()
    first = []
    _write(bag, connections, 0, 120, first)
    bag.checkpoint()
    after_first = mcap_file(bag.path).read_bytes()
    both = list(first)
    _write(bag, connections, 120, 80, both)
    bag.checkpoint()
    after_second = mcap_file(bag.path).read_bytes()
    return bag, first, both, after_first, after_second


@pytest.mark.parametrize('stale_end', [False, True])
def test_repair_recovers_a_flush_torn_at_any_byte(tmp_path, stale_end):
    """A kill inside the second flush's pwrite leaves a prefix of it (and maybe the old end)."""
    bag, first, both, after_first, after_second = _flushed_twice(tmp_path)
    bag.close()
    committed = len(after_first) - len(MCAP_END)  # where the second flush began
    # Every byte across the old MCAP end (50 bytes), then every 331st through the chunk.
    lengths = sorted({*range(committed, committed + 52),
                      *range(committed, len(after_second), 331), len(after_second) - 1})
    metadata_text = _metadata_after_first(tmp_path)
    for length in lengths:
        torn = after_second[:length]
        if stale_end and length < len(after_first):
            torn += after_first[length:]  # the old end beyond the tear is still there
        case = tmp_path / f'torn_{length}'
        shutil.copytree(bag.path, case)
        mcap_file(case).write_bytes(torn)
        (case / 'metadata.yaml').write_text(metadata_text)
        cut, count = repair(case)
        if count == len(both):  # the tear spared the second flush's chunk
            expected = both
        else:
            expected = first
            assert count == len(first), length
            assert cut == (0 if torn == after_first else len(torn) - committed), length
        _check_bag(case, expected, decode=False)


def _metadata_after_first(tmp_path):
    """Return a metadata.yaml as the first flush wrote it (recounted by repair anyway)."""
    bag, connections = _open_bag(tmp_path / 'scratch')
    _write(bag, connections, 0, 120, [])
    bag.checkpoint()
    text = (bag.path / 'metadata.yaml').read_text().replace('scratch.mcap', 'bag.mcap')
    bag.close()
    shutil.rmtree(bag.path)
    return text


def test_torn_file_is_unreadable_until_repaired(tmp_path, capsys):
    bag, first, both, after_first, after_second = _flushed_twice(tmp_path)
    bag.close()
    mcap_file(bag.path).write_bytes(after_second[:len(after_first) + 1000])
    with pytest.raises(ReaderError):
        read_rosbags(bag.path)
    assert recorder.main(['--repair', str(bag.path)]) == 0
    assert f'cut {1000 + len(MCAP_END)} bytes of a torn end; {len(first)} messages' in (
        capsys.readouterr().out)
    _check_bag(bag.path, first)


def test_repair_leaves_a_complete_bag_as_it_is(tmp_path):
    bag, first, both, after_first, after_second = _flushed_twice(tmp_path)
    before = mcap_file(bag.path).read_bytes()
    assert repair(bag.path) == (0, len(both))
    assert mcap_file(bag.path).read_bytes() == before
    bag.close()
    closed = mcap_file(bag.path).read_bytes()
    assert repair(bag.path) == (0, len(both))
    assert mcap_file(bag.path).read_bytes() == closed
    _check_bag(bag.path, both)


def test_repair_refuses_what_is_not_a_recorder_bag(tmp_path):
    with pytest.raises(recorder.RecorderError, match='metadata.yaml does not exist'):
        repair(tmp_path)
    assert recorder.main(['--repair', str(tmp_path)]) == 1


# -- command line -------------------------------------------------------------------------------
@pytest.mark.parametrize('argv, message', [
    (['--topics', 'joint/nope'], "unknown topic 'joint/nope'"),
    (['--topics', 'joint/state', 'joint/state'], 'joint/state given more than once'),
    (['--topics'], 'expected at least one argument'),
    (['--duration', '0'], 'argument --duration: must be a finite number > 0'),
    (['--duration', 'soon'], "argument --duration: must be a finite number > 0, got 'soon'"),
    (['--flush-period', '-0.5'], 'argument --flush-period: must be a finite number > 0'),
    (['--frobnicate'], 'unrecognized arguments: --frobnicate'),
])
def test_bad_arguments_exit_2_with_a_message(argv, message, capsys):
    with pytest.raises(SystemExit) as raised:
        recorder.main(argv)
    assert raised.value.code == 2
    assert message in capsys.readouterr().err


def test_existing_or_orphan_output_is_refused(tmp_path, capsys):
    for output, message in ((tmp_path, 'exists already, not overwriting'),
                            (tmp_path / 'missing' / 'bag', 'parent directory')):
        with pytest.raises(SystemExit) as raised:
            recorder.main(['--output', str(output)])
        assert raised.value.code == 2
        assert message in capsys.readouterr().err


def test_unknown_topic_from_the_installed_executable(domain_id):
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain_id))
    result = subprocess.run([executable('recorder'), '--topics', '/tf'], env=env,
                            capture_output=True, text=True, timeout=30)
    assert result.returncode == 2
    assert "recorder: error: topics: unknown topic '/tf'; known topics: actuators/state" in (
        result.stderr)


# -- the executable over DDS --------------------------------------------------------------------
WARM_UP = 'warm-up'
PUBLISHED = (('joint/state', JointState, joint_state, None),
             ('actuators/state', JointState, joint_state, None),
             ('joint/reference', JointTrajectory, trajectory, None),
             ('/diagnostics', DiagnosticArray, diagnostics, 10))


def _start_recorder(processes, bag, namespace='/', *options):
    ros_args = () if namespace == '/' else ('-r', f'__ns:={namespace}')
    return processes.start('recorder', *ros_args, command=[
        executable('recorder'), '--output', str(bag), *options])


def _flushed(bag):
    """Return [(topic, log time, raw)] that the recorder has flushed so far ([] if none)."""
    try:
        return read_mcap_linear(bag)
    except (OSError, ValueError, McapError):  # not created yet, or read during a pwrite
        return []


def _flushed_topics(bag):
    return {topic for topic, _, _ in _flushed(bag)}


def _is_warm_up(raw):
    return WARM_UP.encode() in raw


def _warm_up(probe, bag, namespace, publishers, timeout=20.0):
    """
    Publish marked messages until the recorder has flushed one per topic to the bag.

    A publisher sees the recorder's subscription before the recorder sees the publisher;
    messages sent in between are lost.  After the warm-up, both sides have matched.
    """
    assert wait_until(lambda: all(p.get_subscription_count() >= 1 for p, _ in publishers),
                      timeout), 'the recorder never subscribed'
    topics = {_resolved(namespace, p.topic_name) for p, _ in publishers}
    end = time.monotonic() + timeout
    while not topics <= _flushed_topics(bag):
        assert time.monotonic() < end, f'the recorder never flushed {topics}'
        for publisher, build in publishers:
            msg = build(0, probe.node.get_clock().now().nanoseconds)
            msg.header.frame_id = WARM_UP
            publisher.publish(msg)
        time.sleep(0.05)


def _without_warm_up(messages):
    return [m for m in messages if decoded_by_rosbags(m[3], m[2])[0][2] != WARM_UP]


def _resolved(namespace, topic):
    return topic if topic.startswith('/') else namespace.rstrip('/') + '/' + topic


@pytest.mark.ros
@pytest.mark.parametrize('sig, namespace', [(signal.SIGINT, '/joint2'),
                                            (signal.SIGTERM, '/')])
def test_round_trip_after_a_clean_stop(processes, domain_id, tmp_path, sig, namespace):
    rounds = 150
    bag = tmp_path / 'bag'
    process = _start_recorder(processes, bag, namespace)
    probe = Probe(domain_id, namespace=namespace)
    try:
        publishers = [probe.node.create_publisher(cls, topic, qos or LOOP_QOS)
                      for topic, cls, _, qos in PUBLISHED]
        _warm_up(probe, bag, namespace, [
            (publisher, build) for publisher, (_, _, build, _) in zip(
                publishers, PUBLISHED, strict=True)])
        expected = {_resolved(namespace, topic): [] for topic, *_ in PUBLISHED}
        published_at = time.time_ns()
        for index in range(rounds):
            for publisher, (topic, _, build, _) in zip(publishers, PUBLISHED, strict=True):
                msg = build(index, probe.node.get_clock().now().nanoseconds)
                publisher.publish(msg)
                expected[_resolved(namespace, topic)].append(msg)
            time.sleep(0.005)  # 200 Hz per topic
        hashes = {_resolved(namespace, topic): str(probe.node.get_publishers_info_by_topic(
            topic)[0].topic_type_hash) for topic, *_ in PUBLISHED}
        assert wait_until(lambda: sum(not _is_warm_up(r) for _, _, r in _flushed(bag))
                          >= 4 * rounds, 10.0), processes.log(process)
    finally:
        probe.close()
    assert processes.stop(process, sig) == 0
    log = processes.log(process)

    everything, counts = read_rosbags(bag)
    messages = _without_warm_up(everything)
    warm_ups = len(everything) - len(messages)
    assert {topic: sum(1 for t, *_ in messages if t == topic) for topic in counts} == {
        **{_resolved(namespace, n): 0 for n in recorder.DEFAULT_TOPICS},
        **dict.fromkeys(expected, rounds)}
    assert sum(counts.values()) == len(everything)  # metadata.yaml counts the warm-ups too
    for topic, msgs in expected.items():
        recorded = [(stamp, raw, name) for t, stamp, raw, name in messages if t == topic]
        assert [decoded_by_rosbags(name, raw) for _, raw, name in recorded] == [
            content(m) for m in msgs]
        assert [decoded_by_rclpy(name, raw) for _, raw, name in recorded] == [
            content(m) for m in msgs]
        for (stamp, _, _), msg in zip(recorded, msgs, strict=True):
            sent = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
            assert 0 <= stamp - sent < 10**9  # receive time on the same (system) clock
    stamps = [stamp for _, stamp, _, _ in messages]
    assert stamps == sorted(stamps) and stamps[0] >= published_at
    assert read_mcap_linear(bag) == [(t, s, r) for t, s, r, _ in everything]
    with open(mcap_file(bag), 'rb') as stream:
        statistics = make_reader(stream).get_summary().statistics
        assert statistics.message_count == 4 * rounds + warm_ups
    recorded_hashes = {t['topic_metadata']['name']: t['topic_metadata']['type_description_hash']
                       for t in read_metadata(bag)['topics_with_message_count']}
    assert set(recorded_hashes) == {_resolved(namespace, n) for n in recorder.DEFAULT_TOPICS}
    for topic, graph_hash in hashes.items():  # as the publishers announce it on the graph
        assert recorded_hashes[topic] == graph_hash
    assert f'recorded {4 * rounds + warm_ups} messages' in log
    reference = _resolved(namespace, 'joint/reference')
    assert f'| {reference} | trajectory_msgs/msg/JointTrajectory | {counts[reference]} |' in log
    assert len(PROGRESS.findall(log)) >= 1


@pytest.mark.ros
def test_kill_9_leaves_everything_up_to_the_last_flush(processes, domain_id, tmp_path):
    bag = tmp_path / 'bag'
    process = _start_recorder(processes, bag)
    probe = Probe(domain_id)
    sent, sent_at = [], []
    try:
        publisher = probe.node.create_publisher(JointState, 'joint/true_state', LOOP_QOS)
        _warm_up(probe, bag, '/', [(publisher, joint_state)])
        start = time.monotonic()
        index = 0
        while time.monotonic() - start < 2.3:
            msg = joint_state(index, probe.node.get_clock().now().nanoseconds)
            publisher.publish(msg)
            sent.append(content(msg))
            sent_at.append(time.monotonic())
            index += 1
            time.sleep(0.005)
    finally:
        # Closed before the kill: destroying a node whose reliable publisher still has a
        # matched reader in a process just killed crashed rclpy (segfault) in 2 of ~25 runs.
        probe.close()
    killed_at = time.monotonic()
    assert processes.stop(process, signal.SIGKILL) == -signal.SIGKILL

    everything, counts = read_rosbags(bag)  # as it is: no repair needed
    messages = _without_warm_up(everything)
    raw = [r for _, _, r, _ in messages]
    kept = [decoded_by_rosbags(m, r) for _, _, r, m in messages]
    missing = [c[0][2] for c in sent[:len(raw)] if c not in kept]
    assert kept == sent[:len(raw)], f'a gap: {missing[:20]} missing'  # a prefix of the sent
    assert [r for _, _, r in read_mcap_linear(bag)] == [r for _, _, r, _ in everything]
    loss_window = killed_at - sent_at[len(raw) - 1]
    window = recorder.FLUSH_PERIOD + 0.3  # flush period + delivery and scheduling
    assert all(i < len(raw) for i, at in enumerate(sent_at) if at < killed_at - window), (
        f'lost {len(sent) - len(raw)} messages, {loss_window:.3f} s before the kill')
    assert 0 < read_metadata(bag)['message_count'] <= len(everything)
    print(f'kill -9: {len(raw)} of {len(sent)} messages kept; the last kept one was sent '
          f'{loss_window:.3f} s before the kill')
    assert repair(bag) == (0, len(everything))
    assert read_metadata(bag)['message_count'] == len(everything)


class _Counted:
    """A stand-in for the Recorder that StandStillWatch reads: messages written, publishers."""

    def __init__(self):
        self.written, self.matched = 0, 1

    def counts(self):
        return {'joint/state': self.written}

    def publishers(self):
        return {'joint/state': self.matched}


def _turns(watch, counted, start, end, step=0.1):
    """Turn the watch every step s from start to end; return [(time, what it said)]."""
    times = [start + step * k for k in range(round((end - start) / step) + 1)]
    return [(round(now, 3), said) for now in times
            if (said := watch.turn(now, counted)) is not None]


def test_stand_still_watch_tells_a_stand_still_and_asks_for_a_rejoin_only_when_deaf():
    watch, counted = recorder.StandStillWatch(0.0), _Counted()
    assert _turns(watch, counted, 0.5, 3.0) == []  # turns 0.1 s apart: running
    line = watch.turn(3.0 + recorder.STOOD_STILL + 0.2, counted)
    assert line.startswith('[recorder] WARN stood still for 1.2 s'), line
    counted.written += 1  # a message came: the watch ends
    assert _turns(watch, counted, 4.3, 10.0) == []
    assert watch.turn(12.0, counted).startswith('[recorder] WARN stood still for 2.0 s')
    # Nothing comes: a rejoin once DEAF_AFTER s have passed, and only once.
    assert _turns(watch, counted, 12.1, 18.0) == [(12.0 + recorder.DEAF_AFTER + 0.1, 'rejoin')]
    assert watch.turn(20.0, counted) is not None
    counted.matched = 0  # nobody publishes: nothing to hear, no rejoin
    assert _turns(watch, counted, 20.1, 26.0) == []


@pytest.mark.ros
def test_a_recorder_that_stood_still_and_hears_nothing_joins_again(processes, probe, tmp_path):
    """
    Stopped 1.5 s, then DEAF_AFTER s with nothing from a matched publisher: a rejoin.

    That is what the recorder sees when Fast DDS has marked its shared-memory ports as not OK
    while it stood still (a recorder stopped for 3 s, about once in 15); here the publisher
    holds back meanwhile.  The recorder joins as a new participant and records on into the
    same bag: the messages before and after, in one connection, the rejoin in its summary.
    """
    bag = tmp_path / 'bag'
    process = _start_recorder(processes, bag, '/', '--topics', 'joint/state')
    publisher = probe.node.create_publisher(JointState, 'joint/state', LOOP_QOS)
    sent = itertools.count(1)

    def publish():
        msg = JointState()
        msg.header.stamp.sec = next(sent)
        publisher.publish(msg)
    assert wait_until(lambda: publisher.get_subscription_count() == 1, 20)
    written = re.compile(r'joint/state=(\d+);')  # in a progress line (then: publishers)
    assert wait_until(lambda: publish() or any(
        int(n) for n in written.findall(processes.log(process))), 10)
    before = next(sent) - 1
    os.kill(process.pid, signal.SIGSTOP)
    try:
        time.sleep(1.5)
    finally:
        os.kill(process.pid, signal.SIGCONT)
    assert wait_until(lambda: 'joining the graph again' in processes.log(process),
                      recorder.DEAF_AFTER + 5), processes.log(process)

    def written_since_rejoin():  # messages written, in the progress lines before and after it
        head, _, tail = processes.log(process).partition('joining the graph again')
        then, since = ([int(n) for n in written.findall(part)] for part in (head, tail))
        return max(since, default=0) - max(then, default=0)
    assert wait_until(lambda: publish() or written_since_rejoin() > 0, 15, 0.01)
    assert processes.stop(process, signal.SIGINT) == 0
    log = processes.log(process)
    messages, counts = read_rosbags(bag)
    stamps = [deserialize_message(raw, JointState).header.stamp.sec for _, _, raw, _ in messages]
    assert counts == {'/joint/state': len(stamps)}
    # Before the stop: every message from the first the new match let through; then the
    # messages of the new participant (the ones sent while it was not yet matched are lost).
    kept = [sec for sec in stamps if sec <= before]
    assert kept == list(range(kept[0], before + 1)), stamps
    assert stamps[len(kept):] == sorted(stamps[len(kept):]) and stamps[-1] > before, stamps
    assert 'WARN stood still for 1.' in log and 'joined the graph again 1 times' in log, log


@pytest.mark.ros
def test_duration_ends_the_recording_with_a_complete_bag(processes, tmp_path):
    bag = tmp_path / 'bag'
    started = time.monotonic()
    process = _start_recorder(processes, bag, '/', '--duration', '1.5',
                              '--topics', 'joint/state', '/clock')
    assert process.wait(20) == 0
    assert 1.5 < time.monotonic() - started < 15.0
    messages, counts = read_rosbags(bag)
    assert messages == [] and counts == {'/joint/state': 0, '/clock': 0}
    assert read_mcap_linear(bag) == []
    assert [t['topic_metadata']['type'] for t in read_metadata(bag)[
        'topics_with_message_count']] == ['sensor_msgs/msg/JointState', 'rosgraph_msgs/msg/Clock']
    assert re.search(r'recorded 0 messages in 1\.[5-9] s', processes.log(process))


def _starve(process, seconds, stopped=0.6, running=0.02):
    """
    Stand `process` still for `seconds`, letting it run `running` s after each `stopped` s.

    This is a reader on a starved machine.  A process stopped for longer than Fast DDS's
    shared-memory health check (healthy_check_timeout_ms, 1 s) has its port marked as not OK by
    its peers and must rebuild it; a recorder stopped for 3 s was seen once never to receive
    again.  Stops shorter than that leave the transport alone, so what is tested is the
    resending.
    """
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        os.kill(process.pid, signal.SIGSTOP)
        try:
            time.sleep(min(stopped, max(0.0, end - time.monotonic())))
        finally:
            os.kill(process.pid, signal.SIGCONT)
        time.sleep(running)


@pytest.mark.ros
def test_a_starved_recorder_records_every_sample_of_a_paced_lockstep_run(processes, probe,
                                                                              tmp_path):
    """
    A recorder starved for 3 s in a lockstep run paced at 2x real time records every sample.

    The plant keeps LOCKSTEP_SAMPLE_HISTORY samples (10 s of simulated time) for resending;
    paced at 2x (lockstep_real_time_factor), the loop runs about 6 s of simulated time on while
    the recorder is starved (_starve), and the recorder gets them all resent.  Unpaced, the
    composed loop runs past the history (starved for 6 s, it lost over 3800 samples).  How far
    the loop ran is only reported: the probe that reads it lags on a loaded machine.
    """
    label, pace = 'starved', 2.0
    namespace = run_namespace(label)
    bag = tmp_path / 'bag'
    process = _start_recorder(processes, bag, namespace, '--topics', 'joint/true_state')
    sim_s = watch_simulated_time(probe, label)
    start_lockstep_sine(processes, probe, label, composed=True, readers=2,
                        plant={'lockstep_real_time_factor': pace})
    assert wait_until(lambda: sim_s() > 1.0, 60), f'the run reached {sim_s():.3f} s'
    stopped_at, wall = sim_s(), time.monotonic()
    _starve(process, 3.0)
    ran, wall = sim_s() - stopped_at, time.monotonic() - wall
    end = stopped_at + ran + 4.0
    assert wait_until(lambda: sim_s() > end, 60), f'the run reached {sim_s():.3f} s'
    time.sleep(1.0)  # the recorder takes what it was resent
    assert processes.stop(process, signal.SIGINT) == 0
    # A set: the plant re-sends its first sample until the loop answers it.
    stamps = sorted({stamp_to_ns(deserialize_message(raw, JointState).header.stamp)
                     for _, _, raw, _ in read_rosbags(bag)[0]})
    period = 2_000_000
    gaps = [(a * 1e-9, (b - a) // period - 1) for a, b in zip(stamps, stamps[1:])
            if b - a != period]
    assert gaps == [], f'(after s, samples missing): {gaps[:10]}'
    assert stamps[0] <= 5 * period and stamps[-1] * 1e-9 > end, (stamps[0], stamps[-1])
    print(f'recorder starved {wall:.2f} s at {stopped_at:.2f} s of simulated time: the loop ran '
          f'{ran:.2f} s on meanwhile; {len(stamps)} samples recorded, none missing')
