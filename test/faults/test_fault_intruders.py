"""
A second source on a loop input: an old run played on the live graph.

``ros2 bag play`` of an earlier run publishes the recorded samples as they were serialized,
old stamps and all.  Here a node of the test's own (``old_run_player``) plays samples this
system published 2-5 s earlier, at 50 Hz for 3 s, into the running loop: on actuators/state
(the fusion's and the allocator's input) or on joint/state (the controller's).  Measured: the
tracking error while it plays against the 3 s before and after it (outside machine stalls),
each consumer's ERROR naming the player among the topic's publishers, the samples it counted
as ignored, and the ERROR clearing once the player has stopped.

Judged exactly: no output of the loop answers a played sample (its stamp would go back by
seconds) and the allocator latches no actuator failure.  Judged against the loop without the
player: the median tracking error.  The maximum and the RMS are reported, not bounded: on a
loaded machine the loop has bursts of poor tracking with no player at all (seen beside a
busy process: 43-146 mrad in the 3 s before or after a play), and one landing in the play's
window says nothing of the player.
"""

from contextlib import contextmanager
import math
import statistics
import threading
import time

from diagnostic_msgs.msg import DiagnosticStatus
from fault_analysis import (
    clean_errors,
    error_stats,
    latched_failures,
    TABLE,
    tracking_errors,
    wait_tracking,
)
from fault_support import DIAGNOSTICS_PERIOD_S, now_ns, sine_system, stamp
import pytest
from ros_helpers import wait_until
from sensor_msgs.msg import JointState

from dualjoint_ros.nodes.qos import LOOP_QOS

pytestmark = pytest.mark.ros

PLAY_RATE_HZ = 50.0
PLAY_S = 3.0
PLAYED_FROM_S = (5.0, 2.0)  # the samples played were published this long ago
# Each test starts once the joint tracks within the normal envelope of the sine on the loaded
# test machine (as after a restart), 20 mrad.  While the old run plays, the median tracking
# error stays within that envelope, or within three times the larger median before and after
# it plus 2 mrad of timing noise, if more (an unlocked input: median 118 mrad, RMS 123-125 mrad;
# beside a busy process the loop alone once kept a median of 26-32 mrad for 6 s).
ENVELOPE = 20e-3
MEDIAN_BOUND_FACTOR = 3.0
AFTER_GAP_NS = 500_000_000  # from the end of the play to the window after it
# A loop output stamped this much before the one received before it answers a played sample
# (stamped PLAYED_FROM_S ago); the loop's own outputs go back at most by a safe output's lead.
BACK_NS = 1_000_000_000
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


def answers_to_played(log, first, last):
    """
    Return (stamp s, how far back ms) of the outputs in log[first:last] that go back BACK_NS.

    The slice is the outputs as the probe received them, in the order each was sent: one
    answering a played sample carries that sample's stamp, seconds before the one before it.
    """
    stamps = [stamp(msg) for msg in log[first:last]]
    return [(b * 1e-9, (a - b) * 1e-6) for a, b in zip(stamps, stamps[1:]) if a - b > BACK_NS]


def median_abs(errors):
    """Return the median of abs(error) of [(stamp, error)] (nan for none)."""
    return statistics.median(abs(e) for _, e in errors) if errors else math.nan


@pytest.mark.parametrize('topic', sorted(CONSUMERS))
def test_an_old_run_played_on_a_loop_input_is_ignored_and_named(system, topic):
    wait_tracking(system, ENVELOPE)
    before = now_ns()
    time.sleep(PLAY_S)
    start = now_ns()
    player = f'{system.namespace}/old_run_player'

    def naming_the_player(entry):  # the graph may list a new node a report or two late
        return another_source(entry) and player in entry[3]
    # The loop's outputs downstream of the played input (on joint/state the player's own
    # samples are in the probe's log of it).
    outputs = ['joint', 'force'] if topic == 'actuators/state' else ['force']
    first = {name: len(system[name]) for name in outputs}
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
    answered_played = {name: answers_to_played(system[name], first[name], len(system[name]))
                       for name in outputs}
    latched = latched_failures(system, start, after + int(PLAY_S * 1e9))
    (base, _), (during, stalls), (after_play, _) = (
        clean_errors(system, tracking_errors(system, begin, until), begin, until)
        for begin, until in ((before, start), (start, end), (after, after + int(PLAY_S * 1e9))))
    (base_rms, base_max), (rms, peak), (after_rms, after_max) = (
        error_stats(errors) for errors in (base, during, after_play))
    base_median, median, after_median = (median_abs(e) for e in (base, during, after_play))
    # What this machine's loop does without the old run, right before and after it.
    median_bound = max(ENVELOPE, MEDIAN_BOUND_FACTOR * max(base_median, after_median) + 2e-3)
    unmoved = not any(answered_played.values()) and not latched and median <= median_bound
    ignored = {name: int(entry[4]['ignored_other_source']) if entry else None
               for name, entry in reports.items()}
    print(f'\nold run played on {topic}: {played[0]} samples; tracking median '
          f'{1e3 * median:.2f} mrad, RMS {1e3 * rms:.2f}, max {1e3 * peak:.1f} (before: '
          f'{1e3 * base_median:.2f}, {1e3 * base_rms:.2f}, {1e3 * base_max:.1f}; after: '
          f'{1e3 * after_median:.2f}, {1e3 * after_rms:.2f}, {1e3 * after_max:.1f}; '
          f'{stalls} stalls left out); ERROR from '
          f'{sorted(name for name, entry in reports.items() if entry)}: '
          f'{next((entry[3] for entry in reports.values() if entry), "none")}; ignored '
          f'{ignored}; outputs answering it: '
          f'{ {name: len(jumps) for name, jumps in answered_played.items()} }')
    first_counts = ', '.join(f'{name} ({count} in its first report)'
                             for name, count in ignored.items())
    TABLE.add(f'old run played on {topic} (50 Hz, stamps 2-5 s old)',
              all(cleared.values()) and unmoved, None, None, 0,
              f'ignored by {first_counts}, ERROR naming the player; no output answered it; '
              f'tracking median {1e3 * median:.1f} mrad, RMS {1e3 * rms:.1f}, '
              f'max {1e3 * peak:.1f} (before: {1e3 * base_median:.1f}, {1e3 * base_rms:.1f}, '
              f'{1e3 * base_max:.1f}; after: {1e3 * after_median:.1f}, {1e3 * after_rms:.1f}, '
              f'{1e3 * after_max:.1f})')

    # The player is a thread of the test process beside the probe: a loaded machine delays it
    # (seen: 108 of 150 in CI).  Half the nominal count is still a sustained old run.
    assert played[0] >= 0.5 * PLAY_S * PLAY_RATE_HZ, played[0]
    missing = [name for name, entry in reports.items() if entry is None]
    assert missing == [], f'no ERROR about another source naming {player} on {topic} from ' \
        f'{missing}: {[e[3] for e in system.diagnostics.history if e[1] == f"/{missing[0]}"][-3:]}'
    assert all(count >= 1 for count in ignored.values()), ignored
    assert not any(answered_played.values()), \
        f'outputs answering a played sample (stamp s, back ms): {answered_played}'
    assert latched == [], f'the allocator latched {latched} while the old run played'
    assert median <= median_bound, f'tracking median {1e3 * median:.2f} mrad while the old ' \
        f'run played (before {1e3 * base_median:.2f}, after {1e3 * after_median:.2f})'
    assert all(cleared.values()), f'ERROR about another source still reported: {cleared}'
    assert wait_until(lambda: all(system.alive().values()), 1), system.alive()
