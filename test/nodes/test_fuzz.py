"""
Bad input, fuzzed: every subscription callback and every parameter of the five nodes.

Each node is built in-process on a private rclpy Context and never spun.  The test calls the
callbacks the node registered (node.subscriptions -> callback: the guarded wrappers of
DualJointNode.subscribe) directly with fuzzed message objects, calls its timers' callbacks in
between, and records what it publishes by replacing publish() on its publisher objects.  Each
hypothesis example is a batch of messages and timer runs on a fresh node (so a failure replays
exactly).  For every message: no exception escapes; nothing non-finite is published, and what
goes out on a loop topic is accepted by its consumer's adapter; a message the adapters refuse
(the expectation comes from calling the adapter on it) is dropped and counted exactly once and
answered by nothing, unless a one-source loop input takes it for another source's sample
(stamped before the source's latest): then it is counted once as ignored, never as a drop, and
answered by nothing; a plausible message (every number within 1e6) is never dropped.  After
every batch a valid message (stamped as the source's next) must still be processed and
answered.

Parameters: every parameter of every node, set to a wrong type, out of its range, non-finite
or not one of its choices, is refused with a reason and keeps its value.  Hypothesis runs
derandomized, so CI repeats the same cases.
"""

import array
import functools
import math
import sys

from builtin_interfaces.msg import Duration, Time
from hypothesis import given, HealthCheck, settings
from hypothesis import strategies as st
import pytest
from rclpy.exceptions import ParameterException
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Header
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from dualjoint_ros.core.geometry import Geometry
from dualjoint_ros.core.parameters import ParameterError
from dualjoint_ros.core.signals import (
    ActuatorReading,
    EffortCommand,
    ForceCommand,
    JointReading,
    ReferencePoint,
    ReferencePreview,
)
from dualjoint_ros.nodes.matched_count import MatchedCount
from dualjoint_ros.nodes.system import NODE_CLASSES
from msg_adapters import (
    ACTUATOR_NAMES,
    actuator_reading_from_msg,
    actuator_reading_to_msg,
    effort_from_msg,
    effort_to_msg,
    force_command_from_msg,
    force_command_to_msg,
    is_safe_output,
    JOINT_NAME,
    joint_reading_from_msg,
    joint_reading_to_msg,
    MessageError,
    reference_from_msg,
    reference_to_msg,
    SAFE_OUTPUT,
    stamp_to_ns,
)

pytestmark = pytest.mark.ros

NS = 1_000_000_000
INT32_MAX = 2**31 - 1
MAX_STAMP_NS = INT32_MAX * NS + NS - 1
PLAUSIBLE = 1e6
GEOMETRY = Geometry()

FUZZ = settings(derandomize=True, database=None, deadline=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


def fuzz(max_examples):
    """Return the repeatable hypothesis settings of this file with max_examples cases."""
    return settings(FUZZ, max_examples=max_examples)


EXTREMES = (1e300, -1e300, 1e-320, -1e-320, -0.0, sys.float_info.max, -sys.float_info.max,
            5e-324)
NON_FINITE = (math.nan, math.inf, -math.inf)
JUNK = st.one_of(st.sampled_from(EXTREMES + NON_FINITE), st.floats())

# topic -> what it carries; every subscription of every node must be listed here
TOPICS = {
    '/actuators/force_command': 'force_command',
    '/actuators/state': 'actuator_state',
    '/joint/state': 'joint_state',
    '/joint/effort_command': 'effort_command',
    '/joint/reference': 'reference',
    '/clock': 'clock',
}
NAMES = {'actuator_state': ACTUATOR_NAMES, 'force_command': ACTUATOR_NAMES,
         'joint_state': (JOINT_NAME,), 'effort_command': (JOINT_NAME,)}
READERS = {'actuator_state': actuator_reading_from_msg, 'force_command': force_command_from_msg,
           'joint_state': joint_reading_from_msg, 'effort_command': effort_from_msg,
           'reference': reference_from_msg}
ARRAYS = ('position', 'velocity', 'effort')


def read(kind, msg):
    """
    Read msg as its consumer does (stamp, then content); MessageError if refused.

    A trajectory reads its own stamp, where 0 means "on receipt" (docs/trajectories.md).
    """
    if kind != 'reference':
        stamp_to_ns(msg.header.stamp)
    return READERS[kind](msg)


def refused(kind, msg):
    """Return True if the adapters refuse msg (any other exception fails the test)."""
    if kind == 'clock':
        return False
    try:
        read(kind, msg)
    except MessageError:
        return True
    return False


def numbers(msg):
    """Yield (path, value) for every float in a message, nested messages and arrays included."""
    for name in msg.get_fields_and_field_types():
        value = getattr(msg, name)
        items = value if isinstance(value, (list, tuple, array.array)) else [value]
        for index, item in enumerate(items):
            path = f'{name}[{index}]' if items is value else name
            if isinstance(item, float):
                yield path, item
            elif hasattr(item, 'get_fields_and_field_types'):
                for inner, number in numbers(item):
                    yield f'{path}.{inner}', number


# Commands beyond these are refused as implausible by their readers' nodes (the allocator's
# refuse_torque_above, the plant's refuse_force_above, at their defaults).
COMMAND_BOUNDS = {'effort_command': 200.0, 'force_command': 1000.0}


def plausible(kind, msg):
    """Return True if every number is within PLAUSIBLE (any length may read as a dropout)."""
    if kind in COMMAND_BOUNDS and any(abs(value) > COMMAND_BOUNDS[kind]
                                      for value in msg.effort):
        return False
    if kind == 'clock':
        ns = msg.clock.sec * NS + msg.clock.nanosec
        return msg.clock.nanosec < NS and NS <= ns <= MAX_STAMP_NS - 10 * NS
    return all(abs(value) <= PLAUSIBLE for path, value in numbers(msg)
               if not (kind == 'actuator_state' and path.startswith('position')))


# -- fuzzed messages --------------------------------------------------------------------------

SPECIAL_STAMPS = ((0, 0), (-1, 0), (-INT32_MAX - 1, 0), (-1, NS - 1), (0, 1), (1, 0),
                  (1_000_000_000, 0), (INT32_MAX, NS - 1), (INT32_MAX, 2**32 - 1), (0, NS),
                  (1_800_000_000, 2**32 - 1))
STAMPS = st.one_of(
    st.tuples(st.just('now'), st.integers(0, 10_000_000)),
    st.tuples(st.just('now'), st.integers(0, 10_000_000)),
    st.tuples(st.just('now'), st.integers(-10 * NS, 10 * NS)),
    st.tuples(st.just('recent'), st.integers(-1, 1), st.integers(0, 3)),
    st.tuples(st.just('recent'), st.just(0), st.integers(0, 3)),
    st.tuples(st.just('raw'), st.sampled_from(SPECIAL_STAMPS)),
    st.tuples(st.just('raw'), st.sampled_from(SPECIAL_STAMPS)),
    st.tuples(st.just('raw'), st.tuples(st.integers(-INT32_MAX - 1, INT32_MAX),
                                        st.integers(0, 2**32 - 1))),
)


def _pair(values):
    return st.lists(values, min_size=2, max_size=2)


def _single(values):
    return st.lists(values, min_size=1, max_size=1)


def _lengths(gamma):
    return list(GEOMETRY.lengths(gamma))


# Plausible arrays in the expected name order (lengths mostly consistent with one angle).
CANONICAL = {
    'actuator_state': st.fixed_dictionaries({
        'position': st.one_of(st.floats(-1.5, 3.0).map(_lengths),
                              st.floats(-1.5, 3.0).map(_lengths), _pair(st.floats(0.19, 0.31))),
        'velocity': _pair(st.floats(-1.0, 1.0)), 'effort': _pair(st.floats(-600.0, 600.0))}),
    'force_command': st.fixed_dictionaries({'effort': _pair(st.floats(-800.0, 800.0))}),
    'joint_state': st.fixed_dictionaries({
        'position': _single(st.floats(-1.6, 3.2)), 'velocity': _single(st.floats(-10.0, 10.0)),
        'effort': st.one_of(_single(st.floats(-50.0, 50.0)), st.just(()))}),
    'effort_command': st.fixed_dictionaries({
        'position': _single(st.floats(-1.6, 3.2)), 'effort': _single(st.floats(-60.0, 60.0))}),
}
NAME_POOL = st.sampled_from(['actuator_1', 'actuator_2', 'joint', '', 'Actuator_1', 'x'])
DEFECT_COUNT, ANY_INDEX = st.integers(0, 3), st.integers(0, 11)
JS_DEFECTS = st.sampled_from(('names', 'length', 'value', 'value', 'unread'))
JS_FIELDS = st.sampled_from(ARRAYS)
NAME_DEFECTS = st.sampled_from(('permute', 'drop', 'extra', 'duplicate', 'rename', 'empty',
                                'random'))
RANDOM_NAMES = st.lists(NAME_POOL, max_size=4)
LENGTH_DEFECTS = st.sampled_from(('short', 'long', 'empty', 'double'))
JUNK_LISTS = st.lists(JUNK, max_size=3)
FRAME_IDS = st.sampled_from(('', '', '', '', SAFE_OUTPUT, 'base_link'))


@st.composite
def joint_states(draw, kind):
    """Draw a JointState that is valid, or has up to three defects of any kind."""
    names = list(NAMES[kind])
    values = draw(CANONICAL[kind])
    arrays = {field: list(values.get(field, ())) for field in ARRAYS}
    for _ in range(draw(DEFECT_COUNT)):
        what, field = draw(JS_DEFECTS), draw(JS_FIELDS)
        if what == 'names':
            variant = draw(NAME_DEFECTS)
            if variant == 'permute':
                names.reverse()
                for values_ in arrays.values():
                    values_.reverse()
            else:
                names = {'drop': names[:-1], 'extra': names + ['actuator_3'],
                         'duplicate': names[:1] * 2 + names[2:],
                         'rename': [name.upper() for name in names[:1]] + names[1:],
                         'empty': [], 'random': None}[variant] or draw(RANDOM_NAMES)
        elif what == 'length':
            array_ = arrays[field]
            arrays[field] = {'short': array_[:-1], 'long': array_ + [0.0], 'empty': [],
                             'double': array_ * 2}[draw(LENGTH_DEFECTS)]
        elif what == 'value' and arrays[field]:
            arrays[field][draw(ANY_INDEX) % len(arrays[field])] = draw(JUNK)
        elif what == 'unread' and not values.get(field):
            arrays[field] = draw(JUNK_LISTS)
    msg = JointState(header=Header(frame_id=draw(FRAME_IDS)), name=names, **arrays)
    return msg, draw(STAMPS)


def duration(ns):
    return Duration(sec=ns // NS, nanosec=ns % NS)


PREVIEW_VALUES = {count: st.lists(st.tuples(st.floats(-3.2, 3.2), st.floats(-5.0, 5.0),
                                            st.floats(-50.0, 50.0)),
                                  min_size=count, max_size=count) for count in range(1, 13)}
POINT_COUNT = st.integers(1, 12)
STEPS = st.sampled_from((1_000_000, 2_000_000, NS))
REF_DEFECTS = st.sampled_from((
    'joint_names', 'no_points', 'shuffle', 'duplicate_time', 'first_not_zero',
    'negative_time', 'time_nanosec', 'length', 'optional_empty', 'value', 'value', 'effort'))
POINT_FIELDS = st.sampled_from(('positions', 'velocities', 'accelerations'))
BAD_JOINT_NAMES = st.sampled_from(((), (JOINT_NAME, JOINT_NAME), ('joint_2',), ('JOINT',)))
PERMUTATIONS = {count: st.permutations(range(count)) for count in range(1, 13)}
FIRST_OFFSETS, NEGATIVE_SECONDS = st.integers(1, 2 * NS), st.integers(-INT32_MAX - 1, -1)
BAD_NANOSEC = st.integers(NS, 2**32 - 1)
BAD_LENGTHS = st.sampled_from(((), (0.0, 0.0)))


@st.composite
def references(draw):
    """Draw a joint/reference preview that is valid, or has up to three defects."""
    count, step = draw(POINT_COUNT), draw(STEPS)
    points = [JointTrajectoryPoint(positions=[p], velocities=[v], accelerations=[a],
                                   time_from_start=duration(k * step))
              for k, (p, v, a) in enumerate(draw(PREVIEW_VALUES[count]))]
    joint_names = [JOINT_NAME]
    for _ in range(draw(DEFECT_COUNT)):
        what, field = draw(REF_DEFECTS), draw(POINT_FIELDS)
        index = draw(ANY_INDEX) % max(len(points), 1)
        if what == 'joint_names':
            joint_names = list(draw(BAD_JOINT_NAMES))
        elif what == 'no_points':
            points = []
        elif not points:
            continue
        elif what == 'shuffle':
            points = [points[i] for i in draw(PERMUTATIONS[len(points)])]
        elif what == 'duplicate_time' and len(points) > 1:
            points[index].time_from_start = points[index - 1].time_from_start
        elif what == 'first_not_zero':
            points[0].time_from_start = duration(draw(FIRST_OFFSETS))
        elif what == 'negative_time':
            points[index].time_from_start = Duration(sec=draw(NEGATIVE_SECONDS))
        elif what == 'time_nanosec':
            points[index].time_from_start = Duration(
                sec=points[index].time_from_start.sec, nanosec=draw(BAD_NANOSEC))
        elif what == 'length':
            setattr(points[index], field, list(draw(BAD_LENGTHS)))
        elif what == 'optional_empty' and field != 'positions':
            setattr(points[index], field, [])
        elif what == 'value' and len(getattr(points[index], field)):
            getattr(points[index], field)[0] = draw(JUNK)
        elif what == 'effort':
            points[index].effort = draw(JUNK_LISTS)
    msg = JointTrajectory(header=Header(), joint_names=joint_names, points=points)
    return msg, draw(STAMPS)


CLOCKS = st.one_of(
    st.tuples(st.integers(1_700_000_000, 1_900_000_000), st.integers(0, NS - 1)),
    st.tuples(st.integers(1, 1000), st.integers(0, NS - 1)),
    st.sampled_from(SPECIAL_STAMPS),
    st.tuples(st.integers(-INT32_MAX - 1, INT32_MAX), st.integers(0, 2**32 - 1)),
).map(lambda t: (Clock(clock=Time(sec=t[0], nanosec=t[1])), None))

GENERATORS = {'actuator_state': joint_states('actuator_state'),
              'force_command': joint_states('force_command'),
              'joint_state': joint_states('joint_state'),
              'effort_command': joint_states('effort_command'),
              'reference': references(), 'clock': CLOCKS}


def _tagged(topic, case):
    return ('msg', topic, case)


def batches(topics, max_size=24):
    """Return lists of actions: ('msg', topic, (msg, stamp token)) or ('tick',) (timers)."""
    message = st.one_of(*[GENERATORS[TOPICS[topic]].map(functools.partial(_tagged, topic))
                          for topic in sorted(topics)])
    return st.lists(st.one_of(message, message, message, st.just(('tick',))),
                    min_size=6, max_size=max_size)


# -- the harness ------------------------------------------------------------------------------

class Harness:
    """A node whose publishers record and check what they are given; delivers and checks."""

    def __init__(self, node, recent=lambda node: (), dropout_allowed=False):
        self.node, self.recent, self.dropout_allowed = node, recent, dropout_allowed
        self.before_tick = lambda: None
        self.sent = []
        self.delivered = self.refusals = 0
        for publisher in list(node.publishers):
            publisher.publish = functools.partial(self.record, publisher.topic_name)
            publisher.get_subscription_count = lambda: 1  # every output is built and checked
        if hasattr(node, 'truth_listeners'):  # the plant: a count taken before the stand-in
            node.truth_listeners = MatchedCount(node.truth_publisher)
        self.callbacks = {}
        for subscription in node.subscriptions:
            callback = subscription.callback
            if subscription.topic_name == '/clock' and getattr(callback, '__self__', None) \
                    is not node:
                continue  # rclpy's own TimeSource subscription
            assert subscription.topic_name in TOPICS, (
                f'{node.get_name()} subscribes {subscription.topic_name}: add a fuzz generator')
            self.callbacks[subscription.topic_name] = callback

    def record(self, topic, msg):
        """Stand in for Publisher.publish: check the message, then keep it."""
        for path, value in numbers(msg):
            dropout = (self.dropout_allowed and topic == '/actuators/state'
                       and path.startswith('position') and math.isnan(value))
            assert math.isfinite(value) or dropout, f'{topic}: {path} = {value} published'
        if TOPICS.get(topic) in READERS:
            read(TOPICS[topic], msg)  # what a node publishes, its consumer accepts
        self.sent.append((topic, msg))

    def published(self, topic, since=0):
        return [msg for name, msg in self.sent[since:] if name == topic]

    def stamp(self, token):
        """Return the Time a stamp token stands for, drawn relative to the node's state."""
        if token[0] == 'raw':
            return Time(sec=token[1][0], nanosec=token[1][1])
        if token[0] == 'now':
            ns = self.node.now_ns() + token[1]
        else:
            candidates = [s for s in self.recent(self.node) if s is not None]
            base = candidates[token[2] % len(candidates)] if candidates else self.node.now_ns()
            ns = base + token[1]
        ns = min(max(ns, 0), MAX_STAMP_NS)
        return Time(sec=ns // NS, nanosec=ns % NS)

    def deliver(self, topic, msg):
        """Call the node's callback for topic with msg and check the drop accounting."""
        kind = TOPICS[topic]
        refuse = refused(kind, msg)
        on_topic, total, start = self.drops(topic), self.drops(), len(self.sent)
        lock = self.node.source_locks.get(topic)
        ignored = lock.ignored if lock else 0
        self.callbacks[topic](msg)
        added_on_topic, added = self.drops(topic) - on_topic, self.drops() - total
        assert self.node.defects == 0, (topic, msg, self.node.last_defect)  # bad input: drops
        dropped = self.node.dropped
        self.delivered += 1
        if lock is not None and lock.ignored > ignored:  # stamped as another source's sample
            assert lock.ignored == ignored + 1 and added == 0, (topic, msg, dict(dropped))
            assert self.sent[start:] == [], f'an ignored {topic} sample was answered'
            return
        if refuse:
            self.refusals += 1
            assert (added_on_topic, added) == (1, 1), (topic, msg, dict(dropped))
            assert self.sent[start:] == [], f'a refused {topic} message was answered'
        else:
            assert added <= 1, (topic, msg, dict(dropped))
            if kind == 'reference' and added and 'refused trajectory' in self.node.last_drop:
                # a readable trajectory beyond the joint's limits: refused, and nothing answered
                assert self.sent[start:] == [], 'a refused trajectory was answered'
            elif plausible(kind, msg):
                assert added == 0, (topic, msg, self.node.last_drop)

    def source_stamp(self, topic, after_ns):
        """Return a stamp >= after_ns that a one-source topic takes as its source's next."""
        lock = self.node.source_locks.get(topic)
        latest = lock.last_stamp_ns if lock and lock.last_stamp_ns is not None else 0
        return max(after_ns, latest)

    def drops(self, topic=None):
        """Return the node's drop count, of one topic (given relative or resolved) or all."""
        return sum(count for name, count in self.node.dropped.items()
                   if topic is None or '/' + name.lstrip('/') == topic)

    def tick(self):
        """Run every timer callback once, as the executor would."""
        self.before_tick()
        for timer in list(self.node.timers):
            timer.callback()

    def run(self, batch):
        for action in batch:
            if action[0] == 'tick':
                self.tick()
                continue
            _, topic, (msg, token) = action
            if token is not None:
                msg.header.stamp = self.stamp(token)
            self.deliver(topic, msg)


@pytest.fixture
def harness_of(context):
    """Return build(node_class, recent, **parameters) -> Harness around a new node."""
    def build(node_class, recent=lambda node: (), **overrides):
        # Without the parameter and type-description services and rosout: not involved in
        # any callback, they are most of the cost of building a node for every example.
        params = [Parameter(name, value=value) for name, value in
                  {'start_type_description_service': False, **overrides}.items()]
        node = node_class(context=context, parameter_overrides=params,
                          start_parameter_services=False, enable_rosout=False)
        return Harness(node, recent)
    return build


def fuzz_callbacks(build, answers, examples):
    """
    Run fuzzed batches through every callback, each on a fresh node from build().

    After each batch the node must still answer valid input.  Returns the fuzzed topics.
    """
    probe = build()
    topics = set(probe.callbacks)
    probe.node.destroy_node()
    counts = {'delivered': 0, 'refused': 0}

    @fuzz(examples)
    @given(batch=batches(topics))
    def check(batch):
        harness = build()
        try:
            harness.run(batch)
            answers(harness)
        finally:
            counts['delivered'] += harness.delivered
            counts['refused'] += harness.refusals
            harness.node.destroy_node()
    check()
    if topics != {'/clock'}:  # both outcomes were exercised (/clock has no adapter)
        assert 0.1 * counts['delivered'] < counts['refused'] < 0.9 * counts['delivered'], counts
    return topics


# -- the nodes --------------------------------------------------------------------------------
# Watchdog timeouts at their maximum (10 s): the node clock is wall time, and a slow example
# must not turn a fresh input stale in the middle of a batch.

def plant_harness(harness):
    """
    Let every plant tick simulate one period, however much wall time passed since the last.

    (The real-time plant simulates up to the wall time, up to 0.25 s at once: on a loaded test
    machine that would make the cost of a tick, not the fuzz, vary.)
    """
    node = harness.node

    def one_period():
        node.stepping.simulated_ns = node.now_ns() - node.period_ns
    harness.before_tick = one_period
    return harness


def plant_answers(harness):
    """
    Check a force command answering the latest sample is taken and the plant goes on.

    In real time the next tick then publishes a new sample; in lockstep the answer itself
    takes the next step.
    """
    node = harness.node
    if not node.lockstep:
        harness.tick()
    sample = node.timing.stamp_ns
    hits, start = node.timing.hits, len(harness.sent)
    harness.deliver('/actuators/force_command',
                    force_command_to_msg(ForceCommand(12.5, -7.0), sample))
    assert node.timing.hits == hits + 1 and node.command == (12.5, -7.0)
    if not node.lockstep:
        harness.tick()
    states = harness.published('/actuators/state', start)
    assert states and stamp_to_ns(states[-1].header.stamp) > sample
    assert all(math.isfinite(v) for v in states[-1].position)
    assert harness.published('/joint/true_state', start)


@pytest.mark.parametrize('lockstep', [False, True], ids=['real_time', 'lockstep'])
def test_plant_force_command_fuzzed(harness_of, lockstep):
    from dualjoint_ros.nodes.hydraulic_plant import HydraulicPlantNode

    def build():
        return plant_harness(harness_of(HydraulicPlantNode, lambda n: (n.timing.stamp_ns,),
                                        input_timeout=10.0, lockstep=lockstep))
    topics = fuzz_callbacks(build, plant_answers, 60 if lockstep else 120)
    assert topics == {'/actuators/force_command'}


def test_plant_publishes_non_finite_lengths_only_with_an_injected_dropout(make_node):
    from dualjoint_ros.nodes.hydraulic_plant import HydraulicPlantNode
    node = make_node(HydraulicPlantNode, **{'fault.sensor_2.mode': 'dropout'})
    harness = plant_harness(Harness(node, dropout_allowed=True))
    for _ in range(20):
        harness.tick()
    states = harness.published('/actuators/state')
    assert len(states) == 20
    assert all(math.isnan(msg.position[1]) and math.isfinite(msg.position[0])
               for msg in states)
    assert all(math.isfinite(value) for msg in harness.published('/joint/true_state')
               for _, value in numbers(msg))


def fusion_answers(harness):
    """Check valid samples are fused again: within recover_samples + 1, joint/state answers."""
    node = harness.node
    rho_1, rho_2 = GEOMETRY.lengths(0.6)
    for attempt in range(node.params['fault.recover_samples'] + 2):
        stamp = harness.source_stamp('/actuators/state', node.now_ns()) + attempt
        start = len(harness.sent)
        harness.deliver('/actuators/state', actuator_reading_to_msg(
            ActuatorReading(rho_1, rho_2, 0.0, 0.0, 10.0, -10.0), stamp))
        answer = harness.published('/joint/state', start)
        if answer:
            assert stamp_to_ns(answer[-1].header.stamp) == stamp
            return
    pytest.fail('sensor_fusion never answered valid samples after the fuzz batch')


def test_fusion_actuator_state_fuzzed(harness_of):
    from dualjoint_ros.nodes.sensor_fusion import SensorFusionNode
    build = functools.partial(harness_of, SensorFusionNode, lambda n: (n.stage.last_stamp_ns,),
                              input_timeout=10.0)
    assert fuzz_callbacks(build, fusion_answers, 200) == {'/actuators/state'}


def controller_answers(harness):
    """Check a valid reference and joint/state give a non-safe effort with that stamp."""
    node = harness.node
    now = node.now_ns() or 10 * NS  # under use_sim_time without /clock, now is 0
    stamp = harness.source_stamp('/joint/state', now + 1_000_000)
    harness.deliver('/joint/reference', reference_to_msg(ReferencePreview(
        stamp - 1_000_000, (0, 2_000_000),
        (ReferencePoint(0.5, 0.0, 0.0), ReferencePoint(0.5, 0.0, 0.0)))))
    start = len(harness.sent)
    harness.deliver('/joint/state', joint_reading_to_msg(JointReading(0.4, 0.0, 0.0), stamp))
    efforts = harness.published('/joint/effort_command', start)
    assert len(efforts) == 1 and not is_safe_output(efforts[0])
    assert stamp_to_ns(efforts[0].header.stamp) == stamp


def controller_recent(node):
    reference = node.track.current
    return (node.stage.last_stamp_ns, reference and reference.start_ns,
            reference and reference.end_ns)


@pytest.mark.parametrize('controller_type, sim_time', [
    ('pid', False), ('hinf', False), ('pd', False), ('pid', True)])
def test_controller_state_and_reference_fuzzed(harness_of, controller_type, sim_time):
    """Under use_sim_time (lockstep) a sample also waits for the reference covering it."""
    from dualjoint_ros.nodes.joint_controller import JointControllerNode
    build = functools.partial(harness_of, JointControllerNode, controller_recent,
                              input_timeout=10.0, controller_type=controller_type,
                              use_sim_time=sim_time)
    examples = 150 if (controller_type, sim_time) == ('pid', False) else 75
    topics = fuzz_callbacks(build, controller_answers, examples)
    assert topics == {'/joint/state', '/joint/reference'}


def allocator_answers(harness):
    """Check an effort command gives a force command with its stamp."""
    stamp = harness.source_stamp('/joint/effort_command', harness.node.now_ns())
    start = len(harness.sent)
    harness.deliver('/joint/effort_command', effort_to_msg(EffortCommand(2.0, 0.6), stamp))
    forces = harness.published('/actuators/force_command', start)
    assert len(forces) == 1 and not is_safe_output(forces[0])
    assert stamp_to_ns(forces[0].header.stamp) == stamp
    if '/actuators/state' in harness.callbacks:
        harness.deliver('/actuators/state', actuator_reading_to_msg(
            ActuatorReading(*GEOMETRY.lengths(0.6), 0.0, 0.0, 0.0, 0.0),
            harness.source_stamp('/actuators/state', stamp)))


def allocator_recent(node):
    return (node.measured_stamp_ns,)


@pytest.mark.parametrize('mode', ['two_norm', 'inf_norm', 'blend', 'preload'])
def test_allocator_effort_and_actuators_fuzzed(harness_of, mode):
    from dualjoint_ros.nodes.force_allocator import ForceAllocatorNode
    build = functools.partial(harness_of, ForceAllocatorNode, allocator_recent,
                              input_timeout=10.0, mode=mode, preload_force=50.0)
    topics = fuzz_callbacks(build, allocator_answers, 150 if mode == 'two_norm' else 60)
    assert topics == {'/joint/effort_command', '/actuators/state'}


def generator_answers(harness):
    """Check a /clock past the last published reference is answered by a reference at it."""
    node = harness.node
    last = node.published_ns if node.published_ns and 0 < node.published_ns < MAX_STAMP_NS \
        else 0
    now = min(last, MAX_STAMP_NS - 100 * NS) + NS
    start = len(harness.sent)
    harness.deliver('/clock', Clock(clock=Time(sec=now // NS, nanosec=now % NS)))
    references_ = harness.published('/joint/reference', start)
    assert len(references_) == 1 and stamp_to_ns(references_[0].header.stamp) == now


def test_reference_generator_clock_fuzzed(harness_of):
    """Under use_sim_time the generator publishes from /clock: any clock value is survived."""
    from dualjoint_ros.nodes.reference_generator import ReferenceGeneratorNode
    build = functools.partial(harness_of, ReferenceGeneratorNode, use_sim_time=True)
    assert fuzz_callbacks(build, generator_answers, 100) == {'/clock'}


def test_every_subscription_of_every_node_is_fuzzed(make_node):
    """The fuzz tests above cover every callback: a new subscription must get a generator."""
    covered = {'hydraulic_plant': {'/actuators/force_command'},
               'sensor_fusion': {'/actuators/state'},
               'joint_controller': {'/joint/state', '/joint/reference'},
               'force_allocator': {'/joint/effort_command', '/actuators/state'},
               'reference_generator': set()}
    for node_class in NODE_CLASSES:
        harness = Harness(make_node(node_class))
        assert set(harness.callbacks) <= covered[node_class.NODE_NAME], node_class.NODE_NAME


# -- parameters -------------------------------------------------------------------------------

WRONG_TYPES = {bool: True, int: 7, float: 0.5, str: 'text', list: [1.0, 2.0]}


def bad_values(param):
    """Return the deterministic bad values of a Param: wrong types, out of range, non-finite."""
    values = [value for kind, value in WRONG_TYPES.items() if kind is not param.kind]
    if param.kind in (int, float):
        span = (param.high - param.low) if param.low is not None and param.high is not None \
            else 1.0
        if param.low is not None:
            values += [param.kind(param.low - max(1, span)), param.kind(-10**12)]
        if param.high is not None:
            values += [param.kind(param.high + max(1, span)), param.kind(10**12)]
    if param.kind is float:
        values += [math.nan, math.inf, -math.inf, 1e300, -1e300]
    if param.choices:
        values += ['', param.choices[0].upper() + '_', param.choices[0] + ' ']
    return values


@st.composite
def bad_value_of(draw, param):
    """Any value that param must refuse."""
    strategies = [st.sampled_from(bad_values(param))]
    strategies.append(st.one_of(*[st.just(v) for k, v in WRONG_TYPES.items()
                                  if k is not param.kind],
                                st.lists(st.integers(), min_size=1, max_size=3),
                                st.binary(min_size=1, max_size=3).map(list)))
    if param.kind is float:
        strategies.append(st.floats().filter(lambda v: not math.isfinite(v) or (
            param.low is not None and v < param.low) or (param.high is not None
                                                         and v > param.high)))
    if param.kind is int and param.low is not None:
        strategies.append(st.integers(-2**63, int(param.low) - 1))
    if param.kind is int and param.high is not None:
        strategies.append(st.integers(min_value=int(param.high) + 1, max_value=2**63 - 1))
    if param.kind is str and param.choices:
        strategies.append(st.text(max_size=12).filter(lambda v: v not in param.choices))
    return draw(st.one_of(*strategies))


def assert_refused(node, param, value):
    """set_parameters refuses value with a reason, and the node keeps its value."""
    before, kept = node.get_parameter(param.name).value, node.params[param.name]
    result, = node.set_parameters([Parameter(param.name, value=value)])
    assert not result.successful, (param.name, value)
    reason = result.reason
    if param.read_only:
        assert 'read-only' in reason, (param.name, value, reason)
    else:
        assert param.name in reason or 'Wrong parameter type' in reason, (param.name, reason)
    after = node.get_parameter(param.name).value
    assert type(after) is type(before) and after == before, (param.name, value)
    assert node.params[param.name] == kept


@pytest.mark.parametrize('node_class', NODE_CLASSES, ids=lambda c: c.NODE_NAME)
def test_every_parameter_refuses_every_bad_value(make_node, context, node_class):
    """
    Live parameters refuse each bad value when set; read-only ones refuse any change live.

    A read-only parameter takes its value at start only: there the bad value must make the
    node refuse to start, naming the parameter.
    """
    node = make_node(node_class)
    for param in node_class.PARAMS:
        for value in bad_values(param):
            assert_refused(node, param, value)
            if param.read_only:
                with pytest.raises((ParameterError, ParameterException)) as info:
                    node_class(context=context,
                               parameter_overrides=[Parameter(param.name, value=value)])
                assert param.name in str(info.value), (param.name, value, str(info.value))


@pytest.mark.parametrize('node_class', NODE_CLASSES, ids=lambda c: c.NODE_NAME)
def test_parameters_fuzzed(make_node, node_class):
    node = make_node(node_class)
    params = list(node_class.PARAMS)

    @fuzz(300)
    @given(data=st.data())
    def check(data):
        param = data.draw(st.sampled_from(params))
        assert_refused(node, param, data.draw(bad_value_of(param)))
    check()
