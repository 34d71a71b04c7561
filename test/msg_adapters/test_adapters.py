"""
msg_adapters: round trips of valid values, and MessageError naming the field for bad input.

Hypothesis-driven (derandomized, so CI repeats): every ``*_from_msg`` is checked against an
independent reading of the message contract (the classifiers below), on single-defect
mutations of valid messages and on fully random messages; every ``*_to_msg`` must refuse
non-finite numbers and unrepresentable stamps with MessageError, never another exception.
"""

import itertools
import math
import re
import sys

from builtin_interfaces.msg import Duration, Time
from diagnostic_msgs.msg import DiagnosticStatus
from hypothesis import given, HealthCheck, settings
from hypothesis import strategies as st
import pytest
from sensor_msgs.msg import JointState
from std_msgs.msg import Header
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from dualjoint_ros.core.signals import (
    ActuatorReading,
    EffortCommand,
    ForceCommand,
    JointReading,
    ReferencePoint,
    ReferencePreview,
)
from msg_adapters import (
    ACTUATOR_NAMES,
    actuator_reading_from_msg,
    actuator_reading_to_msg,
    diagnostic_array,
    diagnostic_status,
    effort_from_msg,
    effort_to_msg,
    force_command_from_msg,
    force_command_to_msg,
    is_safe_output,
    is_valves_centred,
    JOINT_NAME,
    joint_reading_from_msg,
    joint_reading_to_msg,
    MessageError,
    node_statuses,
    reference_from_msg,
    reference_to_msg,
    SAFE_OUTPUT,
    stamp_from_ns,
    stamp_to_ns,
)
from msg_adapters.trajectory import MAX_POINTS

NS = 1_000_000_000
INT32_MAX = 2**31 - 1
MAX_STAMP_NS = INT32_MAX * NS + NS - 1  # 2038-01-19: the last instant Time can hold
YEAR_2100_NS = 4_102_444_800 * NS

FUZZ = settings(derandomize=True, database=None, deadline=None,
                suppress_health_check=[HealthCheck.too_slow])


def fuzz(max_examples):
    """Return the repeatable hypothesis settings of this file with max_examples cases."""
    return settings(FUZZ, max_examples=max_examples)


EXTREMES = (1e300, -1e300, 1e-320, -1e-320, 0.0, -0.0, sys.float_info.max,
            -sys.float_info.max, sys.float_info.min, 5e-324)
NON_FINITE = (math.nan, math.inf, -math.inf)
FINITE = st.one_of(st.floats(-10.0, 10.0), st.sampled_from(EXTREMES),
                   st.floats(allow_nan=False, allow_infinity=False))
ANY_FLOAT = st.one_of(FINITE, st.sampled_from(NON_FINITE))
STAMP_NS = st.one_of(st.integers(1, MAX_STAMP_NS),
                     st.sampled_from([1, NS, MAX_STAMP_NS, 1_797_000_000 * NS]))
BAD_STAMPS = ((0, 0), (-1, 0), (-1, 999_999_999), (-INT32_MAX - 1, 0), (0, NS),
              (INT32_MAX, 2**32 - 1), (5, NS + 1))


def field_named(field, error):
    """Assert the error text names field (as a whole word: 'position' is not 'positions')."""
    text = str(error)
    assert re.search(rf'(?<!\w){re.escape(field)}(?!\w)', text), (field, text)


def same(a, b):
    """Return True for equal floats, NaN equal to NaN."""
    return a == b or (math.isnan(a) and math.isnan(b))


def time_of(ns):
    return Time(sec=ns // NS, nanosec=ns % NS)


# -- the message contract, read independently of the adapters ---------------------------------

class Kind:
    """
    A JointState topic: its names, arrays read, those that must be finite or may be empty.

    safe_optional: arrays a safe output (frame_id SAFE_OUTPUT) may leave empty.
    """

    def __init__(self, names, fields, finite, optional, build, reader, safe_optional=()):
        self.names, self.fields, self.finite, self.optional = names, fields, finite, optional
        self.build, self.reader, self.safe_optional = build, reader, safe_optional


KINDS = {
    'actuator_state': Kind(
        ACTUATOR_NAMES, ('position', 'velocity', 'effort'), ('velocity', 'effort'), (),
        lambda v: ActuatorReading(v['position'][0], v['position'][1], v['velocity'][0],
                                  v['velocity'][1], v['effort'][0], v['effort'][1]),
        actuator_reading_from_msg),
    'joint_state': Kind(
        (JOINT_NAME,), ('position', 'velocity', 'effort'), ('position', 'velocity', 'effort'),
        ('effort',),
        lambda v: JointReading(v['position'][0], v['velocity'][0],
                               v['effort'][0] if v['effort'] else math.nan),  # not measured
        joint_reading_from_msg),
    'effort_command': Kind(
        (JOINT_NAME,), ('position', 'effort'), ('position', 'effort'), (),
        lambda v: EffortCommand(v['effort'][0], v['position'][0] if v['position'] else math.nan),
        effort_from_msg, safe_optional=('position',)),
    'force_command': Kind(ACTUATOR_NAMES, ('effort',), ('effort',), (),
                          lambda v: ForceCommand(v['effort'][0], v['effort'][1]),
                          force_command_from_msg),
}


def classify_stamp(stamp, field='header.stamp'):
    """Return (problems, ns): a stamp must be positive with nanosec in [0, 1e9)."""
    if stamp.nanosec >= NS or stamp.sec * NS + stamp.nanosec <= 0:
        return {field}, None
    return set(), stamp.sec * NS + stamp.nanosec


def classify_joint_state(kind, msg):
    """Return (problems, value): the field names that are wrong, or the value the msg holds."""
    spec = KINDS[kind]
    problems, ns = classify_stamp(msg.header.stamp)
    names = list(msg.name)
    if sorted(names) != sorted(spec.names):
        problems.add('name')
    optional = spec.optional + (spec.safe_optional if msg.header.frame_id == SAFE_OUTPUT
                                else ())
    values = {}
    for field in spec.fields:
        array = list(getattr(msg, field))
        if len(array) == 0 and field in optional:
            values[field] = []
        elif len(array) != len(spec.names):
            problems.add(field)
        elif 'name' not in problems:
            ordered = [array[names.index(name)] for name in spec.names]
            if field in spec.finite and not all(math.isfinite(v) for v in ordered):
                problems.add(field)
            values[field] = ordered
    if problems:
        return problems, None
    return problems, (ns, spec.build(values))


def classify_reference(msg):
    """
    Return (problems, (ns, preview)) for a JointTrajectory on joint/reference.

    A zero stamp is "start on receipt" (start 0); offsets need only be >= 0 and increase;
    an empty velocity or acceleration is not given (None).
    """
    stamp = msg.header.stamp
    problems, ns = (set(), 0) if (stamp.sec, stamp.nanosec) == (0, 0) else classify_stamp(stamp)
    if list(msg.joint_names) != [JOINT_NAME]:
        problems.add('joint_names')
    if not 1 <= len(msg.points) <= MAX_POINTS:
        problems.add('points')
    offsets, points = [], []
    for index, point in enumerate(msg.points):
        duration = point.time_from_start
        offset = duration.sec * NS + duration.nanosec
        in_order = offset >= 0 if index == 0 else offset > offsets[-1]
        if duration.nanosec >= NS or not in_order:
            problems.add(f'points[{index}].time_from_start')
        offsets.append(offset)
        values = []
        for field in ('positions', 'velocities', 'accelerations'):
            array = list(getattr(point, field))
            if field != 'positions' and not array:
                values.append(None)
            elif len(array) != 1 or not math.isfinite(array[0]):
                problems.add(f'points[{index}].{field}')
            else:
                values.append(array[0])
        if len(values) == 3:
            points.append(ReferencePoint(*values))
    if problems:
        return problems, None
    return problems, (ns, ReferencePreview(ns, tuple(offsets), tuple(points)))


def read(kind, msg):
    """Convert msg as a node does: the stamp, then the content."""
    if kind == 'reference':  # its reader reads the stamp itself: zero is "start on receipt"
        reference = reference_from_msg(msg)
        return reference.start_ns, reference
    return stamp_to_ns(msg.header.stamp), KINDS[kind].reader(msg)


def classify(kind, msg):
    if kind == 'reference':
        return classify_reference(msg)
    return classify_joint_state(kind, msg)


def check_against_contract(kind, msg):
    """Check the adapter accepts exactly what the contract accepts, or names a wrong field."""
    problems, expected = classify(kind, msg)
    if problems:
        with pytest.raises(MessageError) as info:
            read(kind, msg)
        text = str(info.value)
        assert any(re.search(rf'(?<!\w){re.escape(p)}(?!\w)', text) for p in problems), (
            problems, text)
        return False
    ns, value = read(kind, msg)
    assert ns == expected[0]
    if isinstance(value, float):
        assert same(value, expected[1])
    elif hasattr(type(value), '__slots__'):
        assert all(same(getattr(value, f), getattr(expected[1], f))
                   for f in type(value).__slots__)
    else:
        assert value == expected[1]
    return True


# -- round trips ------------------------------------------------------------------------------

@fuzz(400)
@given(ns=STAMP_NS)
def test_stamp_round_trip(ns):
    stamp = stamp_from_ns(ns)
    assert 0 <= stamp.nanosec < NS and stamp.sec <= INT32_MAX
    assert stamp_to_ns(stamp) == ns


@fuzz(500)
@given(values=st.tuples(*[FINITE] * 6), ns=STAMP_NS)
def test_actuator_reading_round_trip(values, ns):
    reading = ActuatorReading(*values)
    msg = actuator_reading_to_msg(reading, ns)
    assert list(msg.name) == list(ACTUATOR_NAMES) and not is_safe_output(msg)
    assert read('actuator_state', msg) == (ns, reading)


@fuzz(300)
@given(lengths=st.tuples(ANY_FLOAT, ANY_FLOAT), rest=st.tuples(*[FINITE] * 4), ns=STAMP_NS)
def test_dropout_lengths_pass_through_both_ways(lengths, rest, ns):
    """A non-finite length is a sensor dropout: published only with dropout, always read."""
    reading = ActuatorReading(*lengths, *rest)
    back = actuator_reading_from_msg(actuator_reading_to_msg(reading, ns, dropout=True))
    assert all(same(getattr(back, f), getattr(reading, f)) for f in ActuatorReading.__slots__)
    if not all(math.isfinite(v) for v in lengths):
        with pytest.raises(MessageError) as info:
            actuator_reading_to_msg(reading, ns)
        field_named('rho_1' if not math.isfinite(lengths[0]) else 'rho_2', info.value)


@fuzz(500)
@given(values=st.tuples(FINITE, FINITE, FINITE), ns=STAMP_NS, centred=st.booleans())
def test_joint_reading_round_trip(values, ns, centred):
    reading = JointReading(*values)
    msg = joint_reading_to_msg(reading, ns, centred)
    assert read('joint_state', msg) == (ns, reading)
    assert is_valves_centred(msg) is centred and not is_safe_output(msg)


@fuzz(400)
@given(tau=FINITE, gamma=FINITE, ns=STAMP_NS, safe=st.booleans())
def test_effort_round_trip(tau, gamma, ns, safe):
    command = EffortCommand(tau, gamma)
    msg = effort_to_msg(command, ns, safe)
    assert read('effort_command', msg) == (ns, command)
    assert is_safe_output(msg) is safe and (msg.header.frame_id == SAFE_OUTPUT) is safe


@fuzz(100)
@given(tau=FINITE, ns=STAMP_NS)
def test_effort_angle_may_be_missing_only_in_a_safe_output(tau, ns):
    """A watchdog's zero torque may know no angle: sent without position, read as NaN."""
    msg = effort_to_msg(EffortCommand(tau, math.nan), ns, True)
    assert list(msg.position) == []
    read_ns, command = read('effort_command', msg)
    assert read_ns == ns and command.tau == tau and math.isnan(command.gamma)
    with pytest.raises(MessageError) as info:
        effort_to_msg(EffortCommand(tau, math.nan), ns)
    field_named('gamma', info.value)
    msg.header.frame_id = ''
    with pytest.raises(MessageError) as info:
        read('effort_command', msg)
    field_named('position', info.value)


@fuzz(400)
@given(forces=st.tuples(FINITE, FINITE), ns=STAMP_NS, safe=st.booleans())
def test_force_command_round_trip(forces, ns, safe):
    command = ForceCommand(*forces)
    msg = force_command_to_msg(command, ns, safe)
    assert read('force_command', msg) == (ns, command)
    assert is_safe_output(msg) is safe


GAPS = {size: st.lists(st.one_of(st.integers(1, 10 * NS), st.integers(1, 10**17)),
                      max_size=size - 1) for size in (8, 20)}
POINT_LISTS = {size: st.lists(st.builds(ReferencePoint, FINITE, FINITE, FINITE),
                              min_size=size, max_size=size) for size in range(1, 21)}


@st.composite
def previews(draw, max_points=20):
    start = draw(STAMP_NS)
    offsets = tuple(itertools.accumulate([0, *draw(GAPS[max_points])]))
    return ReferencePreview(start, offsets, tuple(draw(POINT_LISTS[len(offsets)])))


@fuzz(500)
@given(preview=previews())
def test_reference_round_trip(preview):
    msg = reference_to_msg(preview)
    assert read('reference', msg) == (preview.start_ns, preview)


@fuzz(200)
@given(level=st.sampled_from(['OK', 'WARN', 'ERROR', 'STALE']), ns=STAMP_NS,
       values=st.dictionaries(st.text(max_size=5), st.one_of(FINITE, st.text(max_size=5),
                                                             st.booleans(), st.integers())))
def test_diagnostic_status_keeps_level_and_values(level, ns, values):
    status = diagnostic_status('/node', 'hw', level, 'message', values)
    assert status.level == getattr(DiagnosticStatus, level)
    assert [kv.key for kv in status.values] == list(values)
    array = diagnostic_array(ns, [status])
    assert stamp_to_ns(array.header.stamp) == ns and array.status == [status]


def test_unknown_diagnostic_level_is_refused_naming_it():
    with pytest.raises(MessageError, match='diagnostic level.*FATAL'):
        diagnostic_status('/node', 'hw', 'FATAL', 'message', {})


# -- builders refuse what no consumer may receive ----------------------------------------------

WRITERS = {
    'rho_1': lambda v, ns: actuator_reading_to_msg(ActuatorReading(v, 0.25, 0, 0, 0, 0), ns),
    'rho_2': lambda v, ns: actuator_reading_to_msg(ActuatorReading(0.25, v, 0, 0, 0, 0), ns),
    'rho_1_dot': lambda v, ns: actuator_reading_to_msg(ActuatorReading(.2, .2, v, 0, 0, 0), ns),
    'rho_2_dot': lambda v, ns: actuator_reading_to_msg(ActuatorReading(.2, .2, 0, v, 0, 0), ns),
    'force_1': lambda v, ns: force_command_to_msg(ForceCommand(v, 0.0), ns),
    'force_2': lambda v, ns: force_command_to_msg(ForceCommand(0.0, v), ns),
    'gamma': lambda v, ns: joint_reading_to_msg(JointReading(v, 0.0, 0.0), ns),
    'gamma_dot': lambda v, ns: joint_reading_to_msg(JointReading(0.0, v, 0.0), ns),
    'torque': lambda v, ns: joint_reading_to_msg(JointReading(0.0, 0.0, v), ns),
    'tau': lambda v, ns: effort_to_msg(EffortCommand(v, 0.5), ns),
    'effort_gamma': lambda v, ns: effort_to_msg(EffortCommand(0.0, v), ns),
    'position': lambda v, ns: reference_to_msg(ReferencePreview(
        ns, (0, 10), (ReferencePoint(0, 0, 0), ReferencePoint(v, 0.0, 0.0)))),
    'velocity': lambda v, ns: reference_to_msg(ReferencePreview(
        ns, (0,), (ReferencePoint(0.0, v, 0.0),))),
    'acceleration': lambda v, ns: reference_to_msg(ReferencePreview(
        ns, (0,), (ReferencePoint(0.0, 0.0, v),))),
}
# the measured forces of actuators/state share the names force_1, force_2 with the command
WRITERS_MEASURED = {
    'force_1': lambda v, ns: actuator_reading_to_msg(ActuatorReading(.2, .2, 0, 0, v, 0), ns),
    'force_2': lambda v, ns: actuator_reading_to_msg(ActuatorReading(.2, .2, 0, 0, 0, v), ns),
}
# the field an error names, where it differs from the writer's key
NAMED_FIELDS = {'position': 'points[1].positions', 'velocity': 'points[0].velocities',
                'acceleration': 'points[0].accelerations', 'effort_gamma': 'gamma'}


@fuzz(400)
@given(field=st.sampled_from(sorted(WRITERS) + ['measured_force_1', 'measured_force_2']),
       value=st.one_of(st.sampled_from(NON_FINITE), st.sampled_from([None, 'x', '1.0'])),
       ns=STAMP_NS)
def test_builders_refuse_non_finite_and_non_numbers_naming_the_field(field, value, ns):
    if field.startswith('measured_'):
        field = field[len('measured_'):]
        writer = WRITERS_MEASURED[field]
    else:
        writer = WRITERS[field]
    if value is None and field in ('velocity', 'acceleration'):  # not given: an empty array
        assert list(getattr(writer(value, ns).points[0], field[:-1] + 'ies' if field ==
                            'velocity' else 'accelerations')) == []
        return
    with pytest.raises(MessageError) as info:
        writer(value, ns)
    field_named(NAMED_FIELDS.get(field, field), info.value)


@fuzz(300)
@given(ns=st.one_of(st.integers(max_value=0), st.integers(min_value=MAX_STAMP_NS + 1),
                    st.sampled_from([YEAR_2100_NS, 0, -1, MAX_STAMP_NS + 1]),
                    st.floats(1.0, 1e18), st.sampled_from([None, '5', True])),
       builder=st.sampled_from(['actuator', 'joint', 'effort', 'force', 'reference']))
def test_builders_refuse_unrepresentable_stamps(ns, builder):
    """
    Year 2100 does not fit builtin_interfaces/Time (int32 seconds, to 2038): refused, named.

    So are zero and negative stamps (every consumer refuses them) and non-integer stamps;
    joint/reference alone takes zero, "start on receipt", as joint_trajectory_controller does.
    """
    build = {
        'actuator': lambda: actuator_reading_to_msg(ActuatorReading(.2, .2, 0, 0, 0, 0), ns),
        'joint': lambda: joint_reading_to_msg(JointReading(0.0, 0.0, 0.0), ns),
        'effort': lambda: effort_to_msg(EffortCommand(0.0, math.nan), ns, True),
        'force': lambda: force_command_to_msg(ForceCommand(0.0, 0.0), ns),
        'reference': lambda: reference_to_msg(ReferencePreview(
            ns, (0,), (ReferencePoint(0.0, 0.0, 0.0),))),
    }[builder]
    if builder == 'reference' and ns == 0:
        assert build().header.stamp.sec == build().header.stamp.nanosec == 0
        return
    with pytest.raises(MessageError) as info:
        build()
    field_named('header.stamp', info.value)


@pytest.mark.parametrize('sec, nanosec', BAD_STAMPS)
def test_stamp_reader_refuses_zero_negative_and_unnormalised_stamps(sec, nanosec):
    """
    A nanosec of 1e9 or more is refused, not re-normalised.

    (2**31 - 1 s + 2**32 - 1 ns, re-encoded, would not fit the int32 seconds of the answer.)
    """
    with pytest.raises(MessageError) as info:
        stamp_to_ns(Time(sec=sec, nanosec=nanosec))
    field_named('header.stamp', info.value)


REUSABLE = {
    'actuator_state': (st.builds(ActuatorReading, *[FINITE] * 6),
                       lambda v, ns, msg: actuator_reading_to_msg(v, ns, msg=msg)),
    'joint_state': (st.builds(JointReading, FINITE, FINITE, FINITE),
                    lambda v, ns, msg: joint_reading_to_msg(v, ns, msg=msg)),
    'effort_command': (st.builds(EffortCommand, FINITE, FINITE),
                       lambda v, ns, msg: effort_to_msg(v, ns, msg=msg)),
    'force_command': (st.builds(ForceCommand, FINITE, FINITE),
                      lambda v, ns, msg: force_command_to_msg(v, ns, msg=msg)),
    'reference': (previews(max_points=8), lambda v, ns, msg: reference_to_msg(
        ReferencePreview(ns, v.offsets_ns, v.points), msg=msg)),
}
BAD_BUILDS = st.sampled_from(('stamp_zero', 'stamp_2100', 'non_finite'))


@pytest.mark.parametrize('kind', sorted(REUSABLE))
def test_a_reused_message_is_refilled_exactly_and_kept_by_a_refused_build(kind):
    """Builders refill a node's reused message (msg=): as new, and untouched when refusing."""
    values, build = REUSABLE[kind]

    @fuzz(100)
    @given(first=values, second=values, ns=st.tuples(STAMP_NS, STAMP_NS), bad=BAD_BUILDS)
    def check(first, second, ns, bad):
        msg = build(first, ns[0], None)
        assert build(second, ns[1], msg) is msg
        assert msg == build(second, ns[1], None)
        kept = build(second, ns[1], None)
        value, stamp = second, ns[1]
        if bad == 'non_finite':
            value = {'actuator_state': ActuatorReading(0.2, 0.2, math.nan, 0, 0, 0),
                     'joint_state': JointReading(0.0, math.inf, 0.0),
                     'effort_command': EffortCommand(math.nan, 0.0),
                     'force_command': ForceCommand(0.0, -math.inf),
                     'reference': ReferencePreview(1, (0,), (ReferencePoint(0, 0, math.nan),))
                     }[kind]
        else:  # joint/reference takes a zero stamp ("start on receipt"): a negative one, not
            stamp = (-1 if kind == 'reference' else 0) if bad == 'stamp_zero' else YEAR_2100_NS
        with pytest.raises(MessageError):
            build(value, stamp, msg)
        assert msg == kept
    check()


@pytest.mark.parametrize('ns', [-1, MAX_STAMP_NS + 1, YEAR_2100_NS, 1.5e9, None, True])
def test_stamp_from_ns_refuses_what_time_cannot_hold(ns):
    with pytest.raises(MessageError, match='stamp'):
        stamp_from_ns(ns)


@pytest.mark.parametrize('offsets, word', [
    ((), 'points'), ((0, 0), 'time_from_start'),
    ((0, 20, 10), 'time_from_start'), ((0, -10), 'time_from_start'),
    ((0, (INT32_MAX + 1) * NS), 'time_from_start'),
])
def test_reference_builder_refuses_a_preview_no_consumer_accepts(offsets, word):
    preview = ReferencePreview(NS, offsets, tuple(ReferencePoint(0.0, 0.0, 0.0) for _ in offsets))
    with pytest.raises(MessageError, match=word):
        reference_to_msg(preview)


def test_reference_builder_refuses_offsets_and_points_of_different_lengths():
    with pytest.raises(MessageError, match='points'):
        reference_to_msg(ReferencePreview(NS, (0, 10), (ReferencePoint(0.0, 0.0, 0.0),)))


# -- readers: single defects of valid messages --------------------------------------------------

def joint_state(stamp, names, **arrays):
    return JointState(header=Header(stamp=stamp), name=list(names),
                      **{field: [float(v) for v in values] for field, values in arrays.items()})


MUTATIONS = st.sampled_from((
    'none', 'permute', 'drop_name', 'extra_name', 'duplicate_name', 'rename', 'no_names',
    'short', 'long', 'empty', 'non_finite', 'extreme', 'stamp_zero', 'stamp_negative',
    'stamp_nanosec', 'stamp_latest', 'frame_id', 'ignored_arrays',
))
INDEXES = {count: st.integers(0, count - 1) for count in range(1, 9)}
FIELDS = {kind: st.sampled_from(spec.fields) for kind, spec in KINDS.items()}
PICK_NON_FINITE, PICK_EXTREME = st.sampled_from(NON_FINITE), st.sampled_from(EXTREMES)
NEGATIVE_SEC, ANY_NANOSEC = st.integers(-INT32_MAX - 1, -1), st.integers(0, NS - 1)
SEC, BAD_NANOSEC = st.integers(0, INT32_MAX), st.integers(NS, 2**32 - 1)
FRAME_IDS = st.sampled_from([SAFE_OUTPUT, 'base_link', 'x' * 300])
SHORT_LISTS = st.lists(ANY_FLOAT, max_size=4)


@st.composite
def mutated_joint_states(draw, kind):
    """Return (msg, expected problems, expected value or None) for one defect of a valid msg."""
    spec = KINDS[kind]
    ns = draw(STAMP_NS)
    values = {field: [draw(FINITE) for _ in spec.names] for field in spec.fields}
    arrays = {field: list(v) for field, v in values.items()}
    names = list(spec.names)
    mutation = draw(MUTATIONS)
    field = draw(FIELDS[kind])
    index = draw(INDEXES[len(names)])
    stamp = time_of(ns)
    problems = set()
    frame_id = ''
    if mutation == 'permute':
        names.reverse()
        for array in arrays.values():
            array.reverse()
    elif mutation in ('drop_name', 'extra_name', 'duplicate_name', 'rename', 'no_names'):
        names = {'drop_name': names[:-1], 'extra_name': names + ['actuator_3'],
                 'duplicate_name': [names[0]] * len(names) + ([names[0]] if len(names) == 1
                                                              else []),
                 'rename': [n.upper() if i == index else n for i, n in enumerate(names)],
                 'no_names': []}[mutation]
        problems = {'name'}
    elif mutation in ('short', 'long', 'empty'):
        arrays[field] = {'short': arrays[field][:-1], 'long': arrays[field] + [0.0],
                         'empty': []}[mutation]
        if not arrays[field] and field in spec.optional:
            values[field] = []
        else:
            problems = {field}
    elif mutation in ('non_finite', 'extreme'):
        bad = draw(PICK_NON_FINITE if mutation == 'non_finite' else PICK_EXTREME)
        arrays[field][index] = values[field][index] = bad
        if mutation == 'non_finite' and field in spec.finite:
            problems = {field}
    elif mutation.startswith('stamp_'):
        stamp = {'stamp_zero': Time(sec=0, nanosec=0),
                 'stamp_negative': Time(sec=draw(NEGATIVE_SEC), nanosec=draw(ANY_NANOSEC)),
                 'stamp_nanosec': Time(sec=draw(SEC), nanosec=draw(BAD_NANOSEC)),
                 'stamp_latest': time_of(MAX_STAMP_NS)}[mutation]
        if mutation == 'stamp_latest':
            ns = MAX_STAMP_NS
        else:
            problems = {'header.stamp'}
    elif mutation == 'frame_id':
        frame_id = draw(FRAME_IDS)
    elif mutation == 'ignored_arrays':
        for unread in {'position', 'velocity', 'effort'} - set(spec.fields):
            arrays[unread] = draw(SHORT_LISTS)
    msg = joint_state(stamp, names, **arrays)
    msg.header.frame_id = frame_id
    expected = None if problems else (ns, spec.build(values))
    return msg, problems, expected


@pytest.mark.parametrize('kind', sorted(KINDS))
def test_readers_refuse_single_defects_naming_the_field(kind):
    @fuzz(500)
    @given(case=mutated_joint_states(kind))
    def check(case):
        msg, problems, expected = case
        assert classify(kind, msg)[0] == problems
        if problems:
            with pytest.raises(MessageError) as info:
                read(kind, msg)
            field_named(problems.pop(), info.value)
        else:
            assert check_against_contract(kind, msg)
            ns, value = read(kind, msg)
            assert ns == expected[0]
            if hasattr(type(value), '__slots__'):
                assert all(same(getattr(value, f), getattr(expected[1], f))
                           for f in type(value).__slots__)
            else:
                assert value == expected[1]
            assert is_safe_output(msg) is (msg.header.frame_id == SAFE_OUTPUT)
    check()


NAME_POOL = st.sampled_from(['actuator_1', 'actuator_2', 'joint', '', 'Actuator_1', 'joint '])
RAW_STAMPS = st.builds(
    Time, sec=st.one_of(st.sampled_from([0, 1, -1, 1_797_000_000, INT32_MAX, -INT32_MAX - 1]),
                        st.integers(-INT32_MAX - 1, INT32_MAX)),
    nanosec=st.one_of(st.sampled_from([0, 1, NS - 1, NS, 2**32 - 1]), st.integers(0, 2**32 - 1)))


MOSTLY_FINITE = st.one_of(FINITE, FINITE, FINITE, st.sampled_from(NON_FINITE))
ARRAYS_OF = {size: st.lists(MOSTLY_FINITE, min_size=size, max_size=size) for size in range(5)}
SIZES = {size: st.one_of(st.just(size), st.just(size), st.just(size), st.integers(0, 4))
         for size in range(5)}
STAMPS = st.one_of(STAMP_NS.map(time_of), STAMP_NS.map(time_of), RAW_STAMPS)
NAME_LISTS = {names: st.one_of(st.permutations(names), st.permutations(names),
                               st.lists(NAME_POOL, max_size=4))
              for names in {kind.names for kind in KINDS.values()}}


@st.composite
def random_joint_states(draw, expected_names):
    names = draw(NAME_LISTS[expected_names])
    size = len(names)

    def array():
        return draw(ARRAYS_OF[draw(SIZES[size])])
    return JointState(header=Header(stamp=draw(STAMPS)), name=list(names),
                      position=array(), velocity=array(), effort=array())


@pytest.mark.parametrize('kind', sorted(KINDS))
def test_readers_match_the_contract_on_random_messages(kind):
    accepted = []

    @fuzz(500)
    @given(msg=random_joint_states(KINDS[kind].names))
    def check(msg):
        accepted.append(check_against_contract(kind, msg))
    check()
    assert 0.05 < sum(accepted) / len(accepted) < 0.95  # both outcomes were exercised


# -- readers: joint/reference ------------------------------------------------------------------

def point(offset_ns, positions=(0.0,), velocities=(0.0,), accelerations=(0.0,), sec=None,
          nanosec=None):
    return JointTrajectoryPoint(
        positions=[float(v) for v in positions], velocities=[float(v) for v in velocities],
        accelerations=[float(v) for v in accelerations],
        time_from_start=Duration(sec=offset_ns // NS if sec is None else sec,
                                 nanosec=offset_ns % NS if nanosec is None else nanosec))


POINT_FIELDS = st.sampled_from(['velocities', 'accelerations', 'positions'])
REFERENCE_MUTATIONS = (
    'none', 'no_joint_names', 'two_joint_names', 'other_joint', 'no_points', 'unsorted',
    'duplicate_time', 'first_not_zero', 'negative_time', 'time_nanosec', 'empty_positions',
    'two_positions', 'non_finite', 'two_values', 'empty_optional', 'extreme', 'stamp_zero',
    'stamp_negative', 'stamp_nanosec', 'effort_ignored',
)


@st.composite
def mutated_references(draw):
    preview = draw(previews(max_points=8))
    points = [point(offset, (p.position,), (p.velocity,), (p.acceleration,))
              for offset, p in zip(preview.offsets_ns, preview.points)]
    joint_names, stamp, start = [JOINT_NAME], time_of(preview.start_ns), preview.start_ns
    expected_points = list(preview.points)
    offsets = list(preview.offsets_ns)
    mutation = draw(st.sampled_from(REFERENCE_MUTATIONS))
    index = draw(INDEXES[len(points)])
    later = 1 + draw(INDEXES[len(points) - 1]) if len(points) > 1 else None
    problem = None
    field = draw(POINT_FIELDS)
    if mutation in ('no_joint_names', 'two_joint_names', 'other_joint'):
        joint_names = {'no_joint_names': [], 'two_joint_names': [JOINT_NAME, JOINT_NAME],
                       'other_joint': ['joint_2']}[mutation]
        problem = 'joint_names'
    elif mutation == 'no_points':
        points, problem = [], 'points'
    elif mutation in ('unsorted', 'duplicate_time') and later is not None:
        if mutation == 'unsorted':  # two neighbours swapped
            points[later - 1], points[later] = points[later], points[later - 1]
        else:
            points[later].time_from_start = points[later - 1].time_from_start
        problem = 'time_from_start'
    elif mutation == 'first_not_zero' and (len(offsets) == 1 or offsets[1] > 1):
        # a first waypoint after the start is accepted (the reference leads to it)
        offsets[0] = 1 + draw(ANY_NANOSEC) % (offsets[1] - 1 if len(offsets) > 1 else NS - 1)
        points[0].time_from_start = Duration(sec=0, nanosec=offsets[0])
    elif mutation == 'negative_time':
        points[index].time_from_start = Duration(sec=draw(NEGATIVE_SEC),
                                                 nanosec=draw(ANY_NANOSEC))
        problem = 'time_from_start'
    elif mutation == 'time_nanosec':
        points[index].time_from_start = Duration(
            sec=points[index].time_from_start.sec, nanosec=draw(BAD_NANOSEC))
        problem = 'time_from_start'
    elif mutation in ('empty_positions', 'two_positions'):
        points[index].positions = [] if mutation == 'empty_positions' else [0.0, 1.0]
        problem = 'positions'
    elif mutation == 'non_finite':
        getattr(points[index], field)[0] = draw(PICK_NON_FINITE)
        problem = field
    elif mutation == 'two_values':
        setattr(points[index], field, [0.0, 0.0])
        problem = field
    elif mutation == 'empty_optional' and field != 'positions':
        setattr(points[index], field, [])
        old = expected_points[index]
        expected_points[index] = ReferencePoint(
            old.position, None if field == 'velocities' else old.velocity,
            None if field == 'accelerations' else old.acceleration)
    elif mutation == 'extreme':
        value = draw(PICK_EXTREME)
        getattr(points[index], field)[0] = value
        old = expected_points[index]
        expected_points[index] = ReferencePoint(
            value if field == 'positions' else old.position,
            value if field == 'velocities' else old.velocity,
            value if field == 'accelerations' else old.acceleration)
    elif mutation == 'stamp_zero':  # start on receipt
        stamp, start = Time(sec=0, nanosec=0), 0
    elif mutation in ('stamp_negative', 'stamp_nanosec'):
        stamp = {'stamp_zero': Time(sec=0, nanosec=0), 'stamp_negative': Time(sec=-5),
                 'stamp_nanosec': Time(sec=1, nanosec=NS)}[mutation]
        problem = 'header.stamp'
    elif mutation == 'effort_ignored':
        points[index].effort = draw(SHORT_LISTS)
    msg = JointTrajectory(header=Header(stamp=stamp), joint_names=joint_names, points=points)
    expected = None if problem else (
        start, ReferencePreview(start, tuple(offsets), tuple(expected_points)))
    return msg, problem, expected


@fuzz(500)
@given(case=mutated_references())
def test_reference_reader_refuses_single_defects_naming_the_field(case):
    msg, problem, expected = case
    problems, value = classify_reference(msg)
    assert bool(problems) == bool(problem)
    if problem:
        with pytest.raises(MessageError) as info:
            read('reference', msg)
        field_named(problem, info.value)
    else:
        assert value == expected
        assert read('reference', msg) == expected


JOINT_NAME_LISTS = st.one_of(st.just([JOINT_NAME]), st.just([JOINT_NAME]),
                             st.just([JOINT_NAME]), st.lists(NAME_POOL, max_size=2))
POINT_COUNTS = st.one_of(st.integers(1, 6), st.integers(0, 6))
ODD_DURATIONS = st.one_of(
    st.just(None), st.just(None), st.just(None), st.just(None),
    st.builds(Duration, sec=st.integers(-3, 3), nanosec=st.sampled_from([0, 1, NS - 1, NS])))
POINT_VALUES = st.one_of(ARRAYS_OF[1], ARRAYS_OF[1], ARRAYS_OF[1], st.lists(ANY_FLOAT,
                                                                             max_size=2))


@st.composite
def random_references(draw):
    joint_names = draw(JOINT_NAME_LISTS)
    points = []
    for k in range(draw(POINT_COUNTS)):
        duration = draw(ODD_DURATIONS)
        p = point(k * 2_000_000, *[draw(POINT_VALUES) for _ in range(3)])
        if duration is not None:
            p.time_from_start = duration
        points.append(p)
    return JointTrajectory(header=Header(stamp=draw(STAMPS)), joint_names=joint_names,
                           points=points)


def test_reference_reader_matches_the_contract_on_random_messages():
    accepted = []

    @fuzz(500)
    @given(msg=random_references())
    def check(msg):
        accepted.append(check_against_contract('reference', msg))
    check()
    assert 0.02 < sum(accepted) / len(accepted) < 0.95


def test_reference_with_too_many_points_is_refused():
    msg = JointTrajectory(header=Header(stamp=Time(sec=1)), joint_names=[JOINT_NAME],
                          points=[point(k * 1000) for k in range(MAX_POINTS + 1)])
    with pytest.raises(MessageError, match='points'):
        reference_from_msg(msg)
    msg.points = msg.points[:MAX_POINTS]
    assert len(reference_from_msg(msg).points) == MAX_POINTS


def test_node_statuses_match_the_full_node_name_only():
    """A node's statuses by its full name: a namesake in another namespace is not it."""
    statuses = [diagnostic_status(name, 'dualjoint', 'OK', 'running', {'rate': 1.0})
                for name in ('/joint_controller', '/joint2/joint_controller', '/hydraulic_plant')]
    msg = diagnostic_array(NS, statuses)
    assert [s.name for s, _ in node_statuses(msg, 'joint_controller')] == ['/joint_controller']
    assert [s.name for s, _ in node_statuses(msg, 'joint_controller', '/joint2/')] == \
        ['/joint2/joint_controller']
    assert [s.name for s, _ in node_statuses(msg, '/joint2/joint_controller', '/other')] == \
        ['/joint2/joint_controller']
    (_, values), = node_statuses(msg, 'hydraulic_plant')
    assert values == {'rate': '1'}
