"""
A second source on a loop input: an old run played on the live graph.

``ros2 bag play`` of an earlier run publishes the recorded samples as they were serialized,
old stamps and all.  Here a node of the test's own (``old_run_player``) plays samples this
system published 2-5 s earlier, at 50 Hz for 3 s, into the running loop: on actuators/state
(the fusion's and the allocator's input) or on joint/state (the controller's).  Measured: the
tracking error while it plays against the 3 s before and after it (outside machine stalls),
each consumer's ERROR naming the player among the topic's publishers, the samples it counted
as ignored, and the ERROR clearing once the player has stopped.
"""

from contextlib import contextmanager
import threading
import time

from diagnostic_msgs.msg import DiagnosticStatus
from fault_analysis import clean_errors, error_stats, TABLE, tracking_errors, wait_tracking
from fault_support import DIAGNOSTICS_PERIOD_S, now_ns, sine_system, stamp
import pytest
from ros_helpers import wait_until
from sensor_msgs.msg import JointState

from dualjoint_ros.nodes.qos import LOOP_QOS

pytestmark = pytest.mark.ros

PLAY_RATE_HZ = 50.0
PLAY_S = 3.0
PLAYED_FROM_S = (5.0, 2.0)  # the samples played were published this long ago
# While the old run plays, the tracking stays within the normal envelope of the sine on the
# loaded test machine (as after a restart), 20 mrad, or within what the loop does without it in
# the PLAY_S s before and after, if more (CI: max 45 mrad before a play, 22.7 during it; beside
# a busy process, 26 mrad); and its RMS within three times the larger RMS before and after plus
# 2 mrad of timing noise (an unlocked input took the RMS to 140-156 mrad, max 300-330 mrad).
ENVELOPE = 20e-3
RMS_BOUND_FACTOR = 3.0
AFTER_GAP_NS = 500_000_000  # from the end of the play to the window after it
CONSUMERS = {'actuators/state': ('sensor_fusion', 'force_allocator'),
             'joint/state': ('joint_controller',)}
RECORDED = {'actuators/state': 'actuators', 'joint/state': 'joint'}


@pytest.fixture(scope='module')
def system(tmp_path_factory):
    with sine_system(tmp_path_factory.mktemp('intruders'),
                     ('truth', 'actuators', 'joint', 'force', 'reference')) as running:
        yield running


@contextmanager
def old_run_player(system, topic):
    """Play the samples published on topic PLAYED_FROM_S ago at PLAY_RATE_HZ; yield the count."""
    import rclpy

    log = system[RECORDED[topic]]
    now = now_ns()
    window = [index for index, msg in enumerate(log)
              if now - PLAYED_FROM_S[0] * 1e9 <= stamp(msg) <= now - PLAYED_FROM_S[1] * 1e9]
    assert window, f'nothing recorded on {topic} to play'
    node = rclpy.create_node('old_run_player', namespace=system.namespace,
                             context=system.probe.context)
    publisher = node.create_publisher(JointState, topic, LOOP_QOS)
    played, stop = [0], threading.Event()

    def play():
        while not stop.wait(1.0 / PLAY_RATE_HZ):
            publisher.publish(log.raw[window[played[0] % len(window)]])  # serialized, as a bag
            played[0] += 1
    thread = threading.Thread(target=play, daemon=True)
    thread.start()
    try:
        yield played
    finally:
        stop.set()
        thread.join()
        node.destroy_node()


def another_source(entry):
    return entry[2] == DiagnosticStatus.ERROR and 'another source' in entry[3]


@pytest.mark.parametrize('topic', sorted(CONSUMERS))
def test_an_old_run_played_on_a_loop_input_is_ignored_and_named(system, topic):
    wait_tracking(system, ENVELOPE)
    before = now_ns()
    time.sleep(PLAY_S)
    start = now_ns()
    player = f'{system.namespace}/old_run_player'

    def naming_the_player(entry):  # the graph may list a new node a report or two late
        return another_source(entry) and player in entry[3]
    with old_run_player(system, topic) as played:
        reports = {name: system.diagnostics.wait(f'/{name}', start, naming_the_player,
                                                 PLAY_S + 2 * DIAGNOSTICS_PERIOD_S)
                   for name in CONSUMERS[topic]}
        time.sleep(max(0.0, (start + PLAY_S * 1e9 - now_ns()) * 1e-9))
        end = now_ns()
    cleared = {name: system.diagnostics.wait(
        f'/{name}', end + int(1.5e9 * DIAGNOSTICS_PERIOD_S),
        lambda entry: not another_source(entry), 3 * DIAGNOSTICS_PERIOD_S)
        for name in CONSUMERS[topic]}
    after = end + AFTER_GAP_NS
    time.sleep(max(0.0, (after + PLAY_S * 1e9 - now_ns()) * 1e-9))
    system.caught_up(after + int(PLAY_S * 1e9))
    (base, _), (during, stalls), (after_play, _) = (
        clean_errors(system, tracking_errors(system, begin, until), begin, until)
        for begin, until in ((before, start), (start, end), (after, after + int(PLAY_S * 1e9))))
    (base_rms, base_max), (rms, peak), (after_rms, after_max) = (
        error_stats(errors) for errors in (base, during, after_play))
    # What this machine's loop does without the old run, right before and after it.
    envelope = max(ENVELOPE, base_max, after_max)
    rms_bound = RMS_BOUND_FACTOR * max(base_rms, after_rms) + 2e-3
    ignored = {name: int(entry[4]['ignored_other_source']) if entry else None
               for name, entry in reports.items()}
    print(f'\nold run played on {topic}: {played[0]} samples; tracking RMS {1e3 * rms:.2f} '
          f'mrad, max {1e3 * peak:.1f} mrad (before: {1e3 * base_rms:.2f}, '
          f'{1e3 * base_max:.1f}; after: {1e3 * after_rms:.2f}, {1e3 * after_max:.1f}; '
          f'{stalls} stalls left out); ERROR from '
          f'{sorted(name for name, entry in reports.items() if entry)}: '
          f'{next((entry[3] for entry in reports.values() if entry), "none")}; ignored '
          f'{ignored}')
    first_counts = ', '.join(f'{name} ({count} in its first report)'
                             for name, count in ignored.items())
    TABLE.add(f'old run played on {topic} (50 Hz, stamps 2-5 s old)',
              all(cleared.values()) and peak <= envelope, None, None, 0,
              f'ignored by {first_counts}, ERROR naming the player; '
              f'tracking RMS {1e3 * rms:.1f} mrad, max {1e3 * peak:.1f} mrad '
              f'(before: {1e3 * base_rms:.1f}, {1e3 * base_max:.1f}; '
              f'after: {1e3 * after_rms:.1f}, {1e3 * after_max:.1f})')

    # The player is a thread of the test process beside the probe: a loaded machine delays it
    # (seen: 108 of 150 in CI).  Half the nominal count is still a sustained old run.
    assert played[0] >= 0.5 * PLAY_S * PLAY_RATE_HZ, played[0]
    missing = [name for name, entry in reports.items() if entry is None]
    assert missing == [], f'no ERROR about another source naming {player} on {topic} from ' \
        f'{missing}: {[e[3] for e in system.diagnostics.history if e[1] == f"/{missing[0]}"][-3:]}'
    assert all(count >= 1 for count in ignored.values()), ignored
    assert peak <= envelope, f'tracking max {1e3 * peak:.1f} mrad while the old run played ' \
        f'(before {1e3 * base_max:.1f}, after {1e3 * after_max:.1f})'
    assert rms <= rms_bound, (rms, base_rms, after_rms)
    assert all(cleared.values()), f'ERROR about another source still reported: {cleared}'
    assert wait_until(lambda: all(system.alive().values()), 1), system.alive()
