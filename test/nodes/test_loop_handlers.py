"""
The per-sample paths of the plant, the allocator and the controller, on a controlled clock.

The plant's real-time stepping: the period after a sample is simulated when the answer
arrives, the tick only publishes, and a sample is the simulated state at its stamp (checked
against a second plant core advanced by hand with the same commands and seed).  The truth
topic is built only while something subscribes.  The allocator takes the Jacobian at the angle
the effort command carries.  Under use_sim_time, a sample stamped before the last one (a
lockstep plant restarted) starts the fusion and the allocator's fault monitor afresh.
"""

import time

import pytest
import rclpy
from sensor_msgs.msg import JointState
from test_parameters import _set

from dualjoint_ros.core.allocation import allocate
from dualjoint_ros.core.signals import ActuatorReading, EffortCommand, ForceCommand
from dualjoint_ros.nodes.force_allocator import ForceAllocatorNode
from dualjoint_ros.nodes.hydraulic_plant import _plant, HydraulicPlantNode
from dualjoint_ros.nodes.matched_count import RECOUNT_PERIOD_NS
from dualjoint_ros.nodes.sensor_fusion import SensorFusionNode
from msg_adapters import (
    actuator_reading_to_msg,
    effort_to_msg,
    force_command_to_msg,
    is_safe_output,
    stamp_to_ns,
    VALVES_CENTRED,
)

PERIOD_NS = 1_000_000  # the plant at 1 kHz
COMMAND = (200.0, -100.0)


class Recorder:
    """Stand in for publisher.publish: keep (stamp, position, effort, safe) of each message."""

    def __init__(self, publisher):
        self.sent = []
        self.frames = []  # header.frame_id of each
        publisher.publish = self.record

    def record(self, msg):
        self.sent.append((stamp_to_ns(msg.header.stamp), list(msg.position),
                          list(msg.effort), is_safe_output(msg)))
        self.frames.append(msg.header.frame_id)


@pytest.fixture
def plant(make_node):
    """Return (node, clock): a 1 kHz plant whose time and timer schedule the test sets."""
    node = make_node(HydraulicPlantNode, rate_hz=1000.0, input_timeout=10.0)
    start = node.now_ns()
    clock = [start]
    node.now_ns = lambda: clock[0]
    # The timer's schedule as rcl keeps it: calls on the grid start + k * period.
    node.stepping.timer.time_until_next_call = lambda: PERIOD_NS - (clock[0] - start) % PERIOD_NS
    return node, clock


def measured_lengths(sample):
    return [sample.measured_rho_1, sample.measured_rho_2]


def test_plant_simulates_on_the_answer_and_a_sample_is_the_state_at_its_stamp(plant):
    node, clock = plant
    states = Recorder(node.state_publisher)
    by_hand = _plant(node.params)  # same parameters, same noise seed
    start = clock[0]

    node.stepping.on_timer()  # first sample: one period simulated from rest
    expected = by_hand.advance(0.0, 0.0, PERIOD_NS * 1e-9)
    assert states.sent[-1][:2] == (start, measured_lengths(expected))

    clock[0] = start + 300_000  # the answer arrives: the next period is simulated at once
    node.on_force_command(force_command_to_msg(ForceCommand(*COMMAND), start))
    expected = by_hand.advance(*COMMAND, PERIOD_NS * 1e-9)
    assert node.plant.time == pytest.approx(by_hand.time, abs=1e-15)
    assert node.timing.hits == 1

    clock[0] = start + PERIOD_NS + 50_000  # the tick, 50 us late, only publishes
    simulated_before = node.plant.time
    node.stepping.on_timer()
    assert node.plant.time == simulated_before
    assert states.sent[-1][:2] == (start + PERIOD_NS, measured_lengths(expected))

    clock[0] = start + 2 * PERIOD_NS + 10_000  # no answer: a miss, simulated up to the tick
    node.stepping.on_timer()
    expected = by_hand.advance(*COMMAND, (PERIOD_NS + 10_000) * 1e-9)
    assert states.sent[-1][:2] == (clock[0], measured_lengths(expected))
    assert (node.timing.hits, node.timing.misses) == (1, 1)


def test_plant_refuses_an_implausible_force_but_saturates_one_just_beyond_the_limit(plant):
    """1e6 N is refused with its reason and changes nothing; 600 N is held at force_limit."""
    node, clock = plant
    on_command = guarded(node, '/actuators/force_command')
    clock[0] += PERIOD_NS
    node.stepping.on_timer()
    sample = node.timing.stamp_ns
    before = node.command
    on_command(force_command_to_msg(ForceCommand(1e6, 0.0), sample))
    assert node.command == before and node.dropped == {'/actuators/force_command': 1}
    assert 'implausible force command (1e+06, 0) N' in node.last_drop
    assert 'refuse_force_above = 1000 N' in node.last_drop
    on_command(force_command_to_msg(ForceCommand(600.0, -20.0), sample))
    assert node.command == (510.0, -20.0)


def test_plant_builds_the_truth_only_while_something_subscribes(plant, context):
    node, clock = plant
    truth = Recorder(node.truth_publisher)
    node.stepping.on_timer()
    assert truth.sent == []
    listener = rclpy.create_node('truth_listener', context=context)
    try:
        listener.create_subscription(JointState, 'joint/true_state', lambda msg: None, 10)
        deadline = time.monotonic() + 5.0
        while node.truth_publisher.get_subscription_count() < 1:
            assert time.monotonic() < deadline, 'the listener was never matched'
            time.sleep(0.01)
        time.sleep(RECOUNT_PERIOD_NS * 1e-9)  # the plant counts its listeners every 10 ms
        clock[0] += PERIOD_NS
        node.stepping.on_timer()
    finally:
        listener.destroy_node()
    sample = node.plant.last_sample
    j_1, j_2 = node.plant.geometry.jacobian(sample.gamma)
    assert truth.sent == [(clock[0], [sample.gamma], [j_1 * sample.force_1 + j_2 * sample.force_2],
                           False)]


def test_plant_holds_on_a_safe_output_and_not_on_a_plain_zero_force_command(plant):
    # Zero force is an ordinary command: the joint coasts on.  The allocator's safe output
    # means valves centred: the plant holds, exactly as its core does with valves_centred.
    node, clock = plant
    truth = Recorder(node.truth_publisher)
    node.truth_publisher.get_subscription_count = lambda: 1
    by_hand = _plant(node.params)
    start = clock[0]
    for core in (node.plant, by_hand):
        core.reset(0.7, 0.4)  # moving at 0.4 rad/s
    node.stepping.on_timer()
    by_hand.advance(0.0, 0.0, PERIOD_NS * 1e-9, valves_centred=True)  # no command yet: held
    assert node.plant.gamma == by_hand.gamma

    clock[0] = start + 200_000
    node.on_force_command(force_command_to_msg(ForceCommand(0.0, 0.0), start))
    by_hand.advance(0.0, 0.0, PERIOD_NS * 1e-9)
    assert not node.plant.valves_centred and node.plant.gamma == by_hand.gamma
    clock[0] = start + PERIOD_NS
    node.stepping.on_timer()
    assert truth.sent[-1][0] == start + PERIOD_NS and truth.frames[-1] == ''
    level, message, values = node.diagnostic_report(clock[0])
    assert (level, values['valves_centred']) == ('OK', False)

    clock[0] = start + PERIOD_NS + 200_000  # the allocator goes safe
    node.on_force_command(force_command_to_msg(ForceCommand(0.0, 0.0), clock[0], True))
    clock[0] = start + 2 * PERIOD_NS + 10_000  # a safe output answers no sample: the tick
    node.stepping.on_timer()                            # simulates up to itself, holding
    by_hand.advance(0.0, 0.0, (PERIOD_NS + 10_000) * 1e-9, valves_centred=True)
    assert node.plant.valves_centred and node.plant.gamma == by_hand.gamma
    assert node.plant.hold_angle == pytest.approx(by_hand.hold_angle, abs=0.0)
    assert truth.frames[-1] == VALVES_CENTRED
    level, message, values = node.diagnostic_report(clock[0])
    assert level == 'WARN' and message.startswith('valves centred (joint held)')
    assert values['hold_reason'] == 'safe output command'
    assert values['hold_angle_rad'] == by_hand.hold_angle

    clock[0] += 10_500_000_000  # no command for longer than input_timeout: stale
    node.stepping.on_timer()
    level, message, values = node.diagnostic_report(clock[0])
    assert level == 'ERROR' and message.startswith('valves centred (joint held)')
    assert values['hold_reason'] == 'stale commands'
    assert node.plant.hold_angle == by_hand.hold_angle  # the same hold goes on
    # Caught at 0.4 rad/s: within 11 mrad of the hold point (the oil column's swing,
    # v sqrt(I / k_j) = 10 mrad), where a plain zero force would have let it run on 0.1 rad.
    assert abs(node.plant.gamma - node.plant.hold_angle) < 11e-3


@pytest.fixture
def allocator(make_node):
    node = make_node(ForceAllocatorNode, input_timeout=10.0)
    return node, Recorder(node.publisher)


def guarded(node, topic):
    """Return the node's subscription callback for topic, with its drop accounting."""
    return next(sub.callback for sub in node.subscriptions if sub.topic_name == topic)


def test_allocator_takes_the_jacobian_at_the_angle_the_command_carries(allocator):
    node, forces = allocator
    on_effort = guarded(node, '/joint/effort_command')
    stamp = node.now_ns()
    answers = []
    for index, gamma in enumerate((0.6, 1.2)):
        on_effort(effort_to_msg(EffortCommand(5.0, gamma), stamp + index))
        j_1, j_2 = node.stage.geometry.jacobian(gamma)
        expected = allocate(j_1, j_2, gamma, 5.0, 'two_norm', 510.0)
        assert forces.sent[-1] == (stamp + index, [], [expected.f_1, expected.f_2], False)
        answers.append(forces.sent[-1][2])
    assert answers[0] != answers[1]


def test_allocator_drops_a_command_without_angle_unless_it_is_a_safe_output(allocator):
    node, forces = allocator
    on_effort = guarded(node, '/joint/effort_command')
    stamp = node.now_ns()
    msg = effort_to_msg(EffortCommand(5.0, 0.6), stamp)
    msg.position = []
    on_effort(msg)
    assert forces.sent == []
    assert node.dropped == {'/joint/effort_command': 1}
    assert 'position' in node.last_drop
    on_effort(effort_to_msg(EffortCommand(0.0, float('nan')), stamp, True))
    assert [sent[1:] for sent in forces.sent] == [([], [0.0, 0.0], True)]  # stamped now


def test_allocator_refuses_an_implausible_torque_but_saturates_one_just_beyond_the_limit(
        allocator):
    """1e12 N m is refused with its reason (no forces sent); 60 N m saturates at force_limit."""
    node, forces = allocator
    on_effort = guarded(node, '/joint/effort_command')
    stamp = node.now_ns()
    on_effort(effort_to_msg(EffortCommand(1e12, 0.6), stamp))
    assert forces.sent == []
    assert node.dropped == {'/joint/effort_command': 1}
    assert 'implausible effort command 1e+12 N m' in node.last_drop
    assert 'refuse_torque_above = 200 N m' in node.last_drop
    on_effort(effort_to_msg(EffortCommand(60.0, 0.6), stamp))
    (_, _, sent, _), = forces.sent
    assert max(abs(force) for force in sent) == pytest.approx(510.0)
    assert node.stage.saturations == 1


def test_allocator_centres_the_valves_when_both_actuators_have_failed(make_node):
    """No actuator left to allocate to: the safe output (valves centred), never zero force."""
    node = make_node(ForceAllocatorNode, failed_actuator='actuator_1')
    forces = Recorder(node.publisher)
    node.stage.health.failed[1] = True  # actuator 2 detected as failed on top of the declared one
    on_effort = guarded(node, '/joint/effort_command')
    stamp = node.now_ns()
    on_effort(effort_to_msg(EffortCommand(5.0, 0.6), stamp))
    (sent_stamp, _, sent, safe), = forces.sent
    assert safe and sent == [0.0, 0.0] and sent_stamp >= stamp
    level, message, _ = node.diagnostic_report(node.now_ns())
    assert level == 'ERROR' and 'valves centred' in message


def lockstep_run(geometry, samples=20, period_ns=2_000_000):
    """Return actuators/state messages of a joint moving at 0.5 rad/s from 0.7 rad."""
    messages = []
    for k in range(1, samples + 1):
        gamma = 0.7 + 0.5 * k * period_ns * 1e-9
        (rho_1, rho_2), (j_1, j_2) = geometry.lengths(gamma), geometry.jacobian(gamma)
        messages.append(actuator_reading_to_msg(
            ActuatorReading(rho_1, rho_2, 0.5 * j_1, 0.5 * j_2, 100.0, -50.0), k * period_ns))
    return messages


def test_fusion_starts_afresh_when_simulated_time_goes_back(make_node):
    # The finite-difference velocity keeps history: without the fresh start, the first sample
    # of the restarted run would carry the old run's velocity.
    node = make_node(SensorFusionNode, use_sim_time=True, velocity_method='filtered_difference')
    outputs = []
    node.publisher.publish = lambda msg: outputs.append(
        (stamp_to_ns(msg.header.stamp), *msg.position, *msg.velocity, *msg.effort))
    run = lockstep_run(node.stage.geometry)
    for msg in run + run:  # the plant restarted: the same run again from the first stamp
        node.on_actuators(msg)
    first, second = outputs[:len(run)], outputs[len(run):]
    assert len(second) == len(run)
    assert second == first
    assert first[-1][2] != first[0][2]  # the velocity filter ran


def test_allocator_fault_monitor_starts_afresh_when_simulated_time_goes_back(make_node):
    node = make_node(ForceAllocatorNode, use_sim_time=True, input_timeout=10.0)
    run = lockstep_run(node.stage.geometry)
    for msg in run:
        node.on_actuators(msg)
    node.stage.health.failed[0] = True  # latched during the old run
    node.on_actuators(run[-1])  # the same stamp again: still the old run
    assert node.detected_failures() == ['actuator_1']
    node.on_actuators(run[0])  # stamped before the last: a new run
    assert node.detected_failures() == []


def test_a_clock_behind_the_samples_trips_no_watchdog_when_it_catches_up(make_node):
    """
    Under use_sim_time, samples taken while the node's clock is behind count at their stamps.

    A node's first /clock can come after its first samples (the clock has its own DDS
    reader, matched on its own): the watchdog then sends no safe output when the clock jumps
    to the loop's time.  Once seen in a lockstep run: a safe output at 0.2 s of sim time, and
    the run no longer repeated.
    """
    from dualjoint_ros.core.signals import JointReading
    from dualjoint_ros.nodes.joint_controller import JointControllerNode
    from msg_adapters import joint_reading_to_msg
    controller = make_node(JointControllerNode, use_sim_time=True)
    allocator = make_node(ForceAllocatorNode, use_sim_time=True)
    efforts, forces = Recorder(controller.publisher), Recorder(allocator.publisher)
    assert controller.now_ns() == 0 and allocator.now_ns() == 0  # no /clock yet
    last = 99 * 2_000_000
    for stamp in range(2_000_000, last + 1, 2_000_000):
        controller.on_state(joint_reading_to_msg(JointReading(0.6, 0.0, 0.0), stamp))
        allocator.on_effort(effort_to_msg(EffortCommand(1.0, 0.6), stamp))
    assert len(forces.sent) == 99
    for node in (controller, allocator):
        node.now_ns = lambda: last + 2_000_000  # the first /clock
        node.on_watchdog()
    assert not any(safe for *_, safe in efforts.sent + forces.sent)
    for node in (controller, allocator):  # an input silent for input_timeout still trips
        node.now_ns = lambda: last + 60_000_000
        node.on_watchdog()
    assert efforts.sent[-1][3] and forces.sent[-1][3]


def test_a_sample_stamped_far_ahead_blinds_no_watchdog_for_longer_than_a_second(make_node):
    """Under use_sim_time an arrival counts at its stamp, but at most 1 s ahead of the clock."""
    from dualjoint_ros.core.signals import JointReading
    from dualjoint_ros.nodes.joint_controller import JointControllerNode
    from msg_adapters import joint_reading_to_msg
    controller = make_node(JointControllerNode, use_sim_time=True)
    efforts = Recorder(controller.publisher)
    clock = [5_000_000_000]
    controller.now_ns = lambda: clock[0]
    stray = clock[0] + 1_000_000_000_000  # 1000 s ahead, then silence
    controller.on_state(joint_reading_to_msg(JointReading(0.6, 0.0, 0.0), stray))
    clock[0] += 1_050_000_000  # input_timeout after the bound
    controller.on_watchdog()
    assert efforts.sent == []
    clock[0] += 1_000_000
    controller.on_watchdog()
    assert efforts.sent[-1][3]  # the safe output


def test_allocator_compares_no_forces_while_the_plant_holds_on_its_safe_output(make_node):
    # In the safe state the plant holds with its valves centred: the measured forces are the
    # oil columns' answer to the motion, not a commanded force, and must not latch a failure.
    node = make_node(ForceAllocatorNode, input_timeout=10.0, **{'fault.detect_samples': 5})
    geometry = node.stage.geometry
    (rho_1, rho_2), period_ns = geometry.lengths(0.7), 2_000_000
    one_sided = [actuator_reading_to_msg(ActuatorReading(rho_1, rho_2, 0.0, 0.0, 100.0, 0.0),
                                         k * period_ns) for k in range(1, 301)]
    assert node.safe  # no effort command yet: the allocator sends its safe output
    for msg in one_sided[:150]:
        node.on_actuators(msg)
    assert node.detected_failures() == []
    node.safe = False  # the same readings against an ordinary command of zero force
    for msg in one_sided[150:]:
        node.on_actuators(msg)
    assert node.detected_failures() == ['actuator_1']


def test_controller_blends_a_stream_that_resumes_while_it_holds(make_node):
    """The controller's track takes trajectory.rejoin_acceleration, live; reports the blend."""
    from dualjoint_ros.core.signals import JointReading, ReferencePoint, ReferencePreview
    from dualjoint_ros.nodes.joint_controller import JointControllerNode
    from msg_adapters import joint_reading_to_msg, reference_to_msg
    node = make_node(JointControllerNode)
    start = node.now_ns()
    clock = [start]
    node.now_ns = lambda: clock[0]
    Recorder(node.publisher)

    def sample(k, gamma=0.6):
        clock[0] = start + k * 2_000_000
        node.on_state(joint_reading_to_msg(JointReading(gamma, 0.0, 0.0), clock[0]))

    def stream(position):
        node.on_reference(reference_to_msg(ReferencePreview(
            clock[0], (0,), (ReferencePoint(position, 0.0, 0.0),))))
    for k in range(1, 101):  # 0.2 s of samples, no reference: it holds 0.6 rad
        sample(k)
    stream(0.9)  # a generator starting 0.3 rad away: blended in over 0.42 s
    sample(101)
    assert node.track.sample(clock[0]).position == pytest.approx(0.6, abs=1e-4)
    _, _, values = node.diagnostic_report(clock[0])
    assert float(values['reference_rejoin_left_s']) == pytest.approx(0.42, abs=0.01)
    assert _set(node, 'trajectory.rejoin_acceleration', 0.0).successful
    node.track.hold(0.6, clock[0])
    for k in range(102, 152):  # held again, then the stream jumps in: no blend
        sample(k)
    stream(0.9)
    sample(152)
    assert node.track.sample(clock[0]).position == 0.9
