"""
Analysis of the fault suite's recordings, and the fault table that sums the suite up.

Everything here works on what a fault_support.System recorded (its probe's messages and
/diagnostics): tracking error against the recorded reference preview, stalls of the machine
(left out of every bound), the hold with the valves centred and its figures (swing, rest,
creep), which fusion mode produced each joint/state, which samples the probe missed.
``TABLE`` collects the suite's summary (written by conftest.py at the end).
"""

import math
import time

from fault_support import (
    GEOMETRY,
    last_reports,
    now_ns,
    SAMPLE_PERIOD_NS,
    stamp,
)
from ros_helpers import wait_until

from dualjoint_ros.core.reference_track import ReferenceTimeline
from dualjoint_ros.core.sensing import velocity_from_length_rates
from msg_adapters import reference_from_msg, VALVES_CENTRED

MIN_MOMENT_ARM = 1e-3  # m/rad, as in the fusion node
STALL_GAP_NS = 15_000_000  # a loop gap longer than 7 sample periods is a stall of the machine
STALL_SETTLE_NS = 300_000_000  # about one closed-loop time constant (crossover 15 rad/s) x 4


def in_window(msgs, start_ns, end_ns=None):
    """Return the Samples stamped in [start_ns, end_ns] (not the watchdogs' safe outputs)."""
    end_ns = math.inf if end_ns is None else end_ns
    return [msg for msg in list(msgs)
            if start_ns <= msg.stamp <= end_ns and msg.frame_id != 'safe_output']


def safe_outputs(msgs, start_ns, end_ns=None):
    """Return the watchdogs' safe outputs (frame_id safe_output) stamped in the window."""
    end_ns = math.inf if end_ns is None else end_ns
    return [msg for msg in list(msgs)
            if start_ns <= msg.stamp <= end_ns and msg.frame_id == 'safe_output']


class ReferenceTrack:
    """The reference at any stamp, from the recorded joint/reference messages."""

    def __init__(self, msgs):
        self.timeline = ReferenceTimeline(reference_from_msg(msg) for msg in list(msgs))

    def at(self, stamp_ns):
        """
        Return the reference position at stamp_ns, or None where it is not known.

        Not known: before the first message, or past the latest one's extrapolation, e.g.
        while the probe has not yet discovered a restarted reference generator.
        """
        point = self.timeline.at(stamp_ns)
        return None if point is None else point.position


def tracking_errors(system, start_ns, end_ns=None):
    """Return [(stamp, reference - true angle)] over the window, from joint/true_state."""
    track = ReferenceTrack(system['reference'])
    errors = []
    for msg in in_window(system['truth'], start_ns, end_ns):
        reference = track.at(stamp(msg))
        if reference is not None:
            errors.append((stamp(msg), reference - msg.position[0]))
    return errors


def rms(values):
    values = list(values)
    return math.sqrt(sum(v * v for v in values) / len(values)) if values else math.nan


def error_stats(errors):
    """Return (rms, max abs) of [(stamp, error)] in rad."""
    values = [error for _, error in errors]
    return rms(values), max((abs(v) for v in values), default=math.nan)


def loop_stalls(system, start_ns, end_ns, gap_ns=STALL_GAP_NS):
    """
    Return [(stamp, gap)] where the loop answered no sample for more than gap_ns.

    Every force command answers one plant sample and carries its stamp: a gap between two
    consecutive answered stamps is a stall of some process on the loop (the test machine
    descheduling it) or a run of skipped samples.  A stall makes the plant hold its last
    force open loop for that long: tracking error that no node can prevent.
    """
    stamps = sorted({stamp(msg) for msg in in_window(system['force'], start_ns, end_ns)})
    return [(b, b - a) for a, b in zip(stamps, stamps[1:]) if b - a > gap_ns]


def unanswered_ns(system, start_ns, end_ns, settle_ns=STALL_SETTLE_NS):
    """
    Return how long (ns) the machine took the loop away in [start_ns, end_ns].

    The plant samples every period (the median gap between answered stamps): every gap between
    two answered stamps beyond one period is time the plant ran on its last force open loop.
    Each stall (loop_stalls) counts with settle_ns after it for the loop to recover, as in
    clean_errors; overlapping spans count once.  A bound on a transient in the plant's time
    is widened by this much.
    """
    stamps = sorted({stamp(msg) for msg in in_window(system['force'], start_ns, end_ns)})
    gaps = sorted(b - a for a, b in zip(stamps, stamps[1:]))
    if not gaps:
        return max(0, end_ns - start_ns)
    period = gaps[len(gaps) // 2]
    spans = sorted((end - gap, min(end + settle_ns, end_ns))
                   for end, gap in loop_stalls(system, start_ns, end_ns))
    covered, reach = 0, start_ns
    for begin, finish in spans:
        begin = max(begin, reach)
        if finish > begin:
            covered, reach = covered + finish - begin, finish
    small = sum(gap - period for gap in gaps if period * 3 // 2 < gap <= STALL_GAP_NS)
    return covered + small


def clean_errors(system, errors, start_ns, end_ns, settle_ns=STALL_SETTLE_NS):
    """
    Return (errors outside stalls, number of stalls).

    Drops the samples during each loop stall and settle_ns after it, so that a bound on the
    rest measures the control, not the scheduling of the test machine.
    """
    stalls = loop_stalls(system, start_ns, end_ns)
    spans = [(end - gap, end + settle_ns) for end, gap in stalls]
    kept = [(s, e) for s, e in errors if not any(a <= s <= b for a, b in spans)]
    return kept, len(stalls)


def wait_tracking(system, bound=10e-3, hold_ns=500_000_000, timeout=10.0, required=True):
    """
    Wait until the joint tracks again: abs(error) <= bound for hold_ns, outside stalls.

    Each live test starts with it, so that one test's aftermath (a joint that coasted away)
    never counts against the next.  The hold counts samples outside stalls (and their
    settling), looked for over the last few seconds: a machine that stalls the loop every
    few hundred ms leaves no clean half second of wall time, but still half a second of
    samples.  Returns the time it took (s), or None if the joint did not track within timeout
    (an AssertionError instead when required, with what it saw last).
    """
    start = time.monotonic()
    needed = hold_ns // SAMPLE_PERIOD_NS  # the hold's samples, outside stalls
    seen = {}

    def tracking():
        end = now_ns()
        system.caught_up(end)
        begin = end - 8 * hold_ns
        errors, stalls = clean_errors(system, tracking_errors(system, begin, end), begin, end)
        recent = [e for s, e in errors if s >= end - 4 * hold_ns][-needed:]
        seen.update(samples=len(recent), stalls=stalls,
                    worst=max((abs(e) for e in recent), default=math.nan))
        return len(recent) >= needed and seen['worst'] <= bound
    if wait_until(tracking, timeout, 0.2):
        return time.monotonic() - start
    assert not required, (
        f'the joint did not track the sine within {1e3 * bound:.0f} mrad for {timeout} s: '
        f'last {seen.get("samples")} clean samples (of {needed} needed, {seen.get("stalls")} '
        f'stalls) up to {1e3 * seen.get("worst", math.nan):.1f} mrad; last reports: '
        f'{last_reports(system)}')
    return None


def latched_failures(system, start_ns, end_ns=None):
    """
    Return the actuators the allocator sends exactly 0 N while the other one carries force.

    That is how a failure declared by its fault detection shows in the force commands (the
    two-norm allocation never gives exactly 0 N to one actuator): 'both' when both get 0 N
    in answers (not safe outputs) while the controller asks for torque.
    """
    commands = in_window(system['force'], start_ns, end_ns)
    failed = set()
    for msg in commands:
        zero = [msg.effort[0] == 0.0, msg.effort[1] == 0.0]
        if all(zero):
            failed.add('both')
        elif any(zero):
            failed.add(f'actuator_{zero.index(True) + 1}')
    return sorted(failed)


def reported(system, name, key, start_ns, end_ns):
    """Return the values of key that node name reported (arrived in [start_ns, end_ns])."""
    return [float(entry[4][key]) for entry in list(system.diagnostics.history)
            if entry[1] == f'/{name}' and key in entry[4] and start_ns < entry[0] <= end_ns]


def max_pid_integral(system, start_ns, end_ns):
    """Return the largest |PID integral| (N m) the controller reported in [start_ns, end_ns]."""
    return max((abs(value) for value in reported(
        system, 'joint_controller', 'pid_integral_n_m', start_ns, end_ns)), default=0.0)


def watchdog_late(system, name, start_ns, end_ns):
    """Return how late (ns) node name's watchdog ran at most, reported in [start_ns, end_ns]."""
    return int(1e9 * max(reported(system, name, 'watchdog_late_max_s', start_ns, end_ns),
                         default=0.0))


def back_within(errors, after_ns, bound, hold_ns=500_000_000):
    """Return the first stamp >= after_ns from which abs(error) <= bound for hold_ns."""
    candidate = None
    for stamp_ns, error in errors:
        if stamp_ns < after_ns:
            continue
        if abs(error) > bound:
            candidate = None
            continue
        if candidate is None:
            candidate = stamp_ns
        if stamp_ns - candidate >= hold_ns:
            return candidate
    return None


def held_from(system, after_ns, end_ns):
    """
    Return the first stamp >= after_ns from which the plant holds (valves centred) to end_ns.

    joint/true_state samples taken while the plant holds carry header.frame_id
    ``valves_centred``: the safe state, in which the pistons are locked on their oil columns
    (not zero force: the held forces are the oil columns' answer to the motion).  None if the
    plant is not holding at the end of the window.
    """
    first = None
    samples = in_window(system['truth'], after_ns, end_ns)
    for msg in samples:
        if msg.frame_id != VALVES_CENTRED:
            first = None
        elif first is None:
            first = msg.stamp
    return first


def released_after(system, after_ns):
    """Return the first true-state stamp after after_ns with the plant obeying commands again."""
    return next((msg.stamp for msg in in_window(system['truth'], after_ns)
                 if msg.frame_id != VALVES_CENTRED), None)


def hold_figures(system, fault_ns, hold_ns, end_ns, creep_s=0.5):
    """
    Return what the held joint did: a dict of mrad and mrad/s figures (None without a hold).

    'angle': gamma_hold (rad), where the hold began; 'speed': |gamma_dot| there (rad/s);
    'torque': the actuator torque J^T f trapped in the oil columns there (N m);
    'swing': the largest |gamma - gamma_hold| over [hold_ns, end_ns] (the oil column's spring
    lets a moving joint swing on, then back); 'end': gamma - gamma_hold at end_ns; 'from_fault':
    gamma at end_ns minus gamma at fault_ns (what the joint moved between the fault and the end,
    the watchdog's time included); 'creep': the drift rate over the last creep_s s (a line
    fitted to the angle: a creep only once the swing has died down, as a rate it is biased by
    a swing still ringing); 'ringing': the largest departure (mrad) from that line.

    The hold point is the plant's own (hold_angle_rad on /diagnostics, reported while it
    holds): the first marked sample can be the end of a long held interval when the plant
    stood still itself.  Without a report, that sample's angle.  The speed and torque are the
    largest of the samples just before and at the hold's first.
    """
    if hold_ns is None:
        return None
    truth = in_window(system['truth'], fault_ns, end_ns)
    held = [msg for msg in truth if msg.stamp >= hold_ns]
    if not held:
        return None
    released = released_after(system, hold_ns) or math.inf
    angles = [float(entry[4]['hold_angle_rad']) for entry in list(system.diagnostics.history)
              if entry[1] == '/hydraulic_plant' and 'hold_angle_rad' in entry[4]
              and hold_ns < entry[0] < released + 200_000_000]
    start = angles[0] if angles else held[0].position[0]
    around = truth[max(truth.index(held[0]) - 1, 0):truth.index(held[0]) + 1]
    tail = [msg for msg in held if msg.stamp >= end_ns - int(creep_s * 1e9)]
    if len(tail) > 2:
        times = [(msg.stamp - tail[0].stamp) * 1e-9 for msg in tail]
        angles = [msg.position[0] for msg in tail]
        mean_t, mean_a = sum(times) / len(times), sum(angles) / len(angles)
        creep = sum((t - mean_t) * (a - mean_a) for t, a in zip(times, angles)) / max(
            sum((t - mean_t) ** 2 for t in times), 1e-300)
        ringing = max(abs(a - mean_a - creep * (t - mean_t)) for t, a in zip(times, angles))
    else:
        creep = ringing = math.nan
    return {'angle': start, 'speed': max(abs(msg.velocity[0]) for msg in around),
            'torque': max((msg.effort[0] for msg in around), key=abs),
            'swing': 1e3 * max(abs(msg.position[0] - start) for msg in held),
            'end': 1e3 * (held[-1].position[0] - start),
            'from_fault': 1e3 * (held[-1].position[0] - truth[0].position[0]),
            'creep': 1e3 * creep, 'ringing': 1e3 * ringing}


# The held joint (core.hydraulics, "Valves centred"): each actuator's oil column is a spring
# 4 beta_e A^2 / V_t (3.2e5 N/m with the plant's defaults), in series with the leakage.
HOLD_STIFFNESS = 3.2e5  # N/m
INERTIA = 0.71  # kg m^2: the plant's default (config/dualjoint.yaml)


def swing_bound(held):
    """
    Return the largest swing (mrad) from the hold point allowed by the oil-column spring.

    A joint held at speed v with a torque tau_0 trapped in the oil columns swings about the
    spring's rest point tau_0 / k_j by up to v / omega_h: at most v / omega_h + 2 tau_0 / k_j
    from the hold point (k_j = k (j_1^2 + j_2^2), omega_h = sqrt(k_j / I)); 25 % and 1 mrad
    more for friction, the spool's travel to null and the angle's effect on the arms.
    """
    j_1, j_2 = GEOMETRY.jacobian(held['angle'])
    k_joint = HOLD_STIFFNESS * (j_1 * j_1 + j_2 * j_2)  # N m/rad
    natural = math.sqrt(k_joint / INERTIA)  # rad/s
    return 1e3 * 1.25 * (held['speed'] / natural + 2.0 * abs(held['torque']) / k_joint) + 1.0


LEAK_DAMPING = 4.0e5  # N s/m per actuator: A^2 / C_tp, the leakage in series with the spring
LEAK_TIME = 1.25  # s: V_t / (4 beta_e C_tp), the time a held force takes to leak away


def rest_bound(held):
    """
    Return how far (mrad) from the hold point the held joint may come to rest, with no load.

    The leakage lets the piston move while the oil columns carry force: stopping the joint
    (momentum I v) and letting the trapped torque tau_0 leak away (impulse tau_0 tau_L) pass
    (I v + |tau_0| tau_L) / c_j of travel, c_j = c (j_1^2 + j_2^2); 50 % and 1 mrad more for
    friction and a swing still ringing.
    """
    j_1, j_2 = GEOMETRY.jacobian(held['angle'])
    damping = LEAK_DAMPING * (j_1 * j_1 + j_2 * j_2)  # N m s/rad
    impulse = INERTIA * held['speed'] + abs(held['torque']) * LEAK_TIME
    return 1e3 * 1.5 * impulse / damping + 1.0


def hold_note(figures):
    """Return the fault table's words for what the held joint did."""
    if figures is None:
        return 'never held'
    return (f'held at {figures["end"]:+.1f} mrad from where the hold began (swing '
            f'{figures["swing"]:.1f} mrad from {figures["speed"]:.2f} rad/s; '
            f'{figures["from_fault"]:+.1f} mrad from the fault), creep '
            f'{figures["creep"]:+.2f} mrad/s')


def max_torque(system, start_ns, end_ns=None):
    """Return max |J^T f| on joint/true_state over the window (N m)."""
    return max((abs(msg.effort[0]) for msg in in_window(system['truth'], start_ns, end_ns)),
               default=0.0)


def finite_everywhere(msgs):
    """Return True if every number of every recorded JointState is finite."""
    return all(math.isfinite(v) for msg in list(msgs)
               for v in (*msg.position, *msg.velocity, *msg.effort))


def probe_missed(system, start_ns, end_ns):
    """
    Return how many plant samples the probe missed on one of joint/true_state, actuators/state.

    The plant publishes both for every sample with the same stamp: a stamp seen on one and not
    the other is a message lost between the plant and the probe (both reliable, no injected
    loss on them).
    """
    truth = {stamp(msg) for msg in in_window(system['truth'], start_ns, end_ns)}
    if 'actuators' not in system.recorded:
        return 0
    actuators = {stamp(msg) for msg in in_window(system['actuators'], start_ns, end_ns)}
    inner = (max(min(truth), min(actuators)), min(max(truth), max(actuators))) \
        if truth and actuators else (0, -1)
    both = {s for s in truth | actuators if inner[0] <= s <= inner[1]}
    return len(both - truth) + len(both - actuators)


def plant_stalls(system, start_ns, end_ns):
    """
    Return (longest, total) ns the plant stood still in [start_ns, end_ns]: its sample gaps.

    total adds every gap beyond two periods, less one period each (two back-to-back stalls
    of 1 s seen in CI after a kill: Fast DDS's shared-memory health check of a dead reader's
    port, run inside a send).  A plant not scheduled cannot centre its valves meanwhile.
    The window's ends close a gap too: a plant that stood still from before a kill until
    end_ns sent no sample to end it (CI: the allocator killed, no plant sample for the 1 s up
    to its restart, measured as 2.6 ms without them).
    """
    stamps = [start_ns, *plant_stamps(system, start_ns, end_ns), end_ns]
    gaps = [b - a for a, b in zip(stamps, stamps[1:])]
    return max(gaps, default=0), sum(gap - SAMPLE_PERIOD_NS for gap in gaps
                                     if gap > 2 * SAMPLE_PERIOD_NS)


def plant_stamps(system, start_ns, end_ns=None):
    """Return the sorted stamps of every plant sample seen (either plant topic)."""
    stamps = {stamp(msg) for msg in in_window(system['truth'], start_ns, end_ns)}
    if 'actuators' in system.recorded:
        stamps |= {stamp(msg) for msg in in_window(system['actuators'], start_ns, end_ns)}
    return sorted(stamps)


def samples_between(system, start_ns, stamp_ns):
    """Return the number of plant samples stamped in [start_ns, stamp_ns]."""
    return len(plant_stamps(system, start_ns, stamp_ns))


def fusion_modes(system, start_ns, end_ns=None):
    """
    Return [(stamp, mode)] for every joint/state: which sensors the fusion used for it.

    The length faults leave the rate sensors untouched, and the fusion computes the joint
    velocity from both rates by least squares (eq. 5) when it trusts both length sensors, from
    rho_i_dot / j_i alone when it trusts only sensor i.  Recomputing both candidates from the
    actuators/state of the same stamp tells, sample by sample, which the fusion used:
    mode 'both', 'only_1', 'only_2' or '?' (no matching actuators/state received).
    """
    readings = {msg.stamp: msg.velocity for msg in in_window(system['actuators'], start_ns, end_ns)
                if msg.name == ['actuator_1', 'actuator_2']}
    modes = []
    for msg in in_window(system['joint'], start_ns, end_ns):
        reading = readings.get(stamp(msg))
        mode = '?'
        if reading is not None:
            gamma, gamma_dot = msg.position[0], msg.velocity[0]
            j_1, j_2 = GEOMETRY.jacobian(gamma)
            rho_1_dot, rho_2_dot = reading
            candidates = [('both', velocity_from_length_rates(j_1, j_2, rho_1_dot, rho_2_dot))]
            if abs(j_1) > MIN_MOMENT_ARM:
                candidates.append(('only_1', rho_1_dot / j_1))
            if abs(j_2) > MIN_MOMENT_ARM:
                candidates.append(('only_2', rho_2_dot / j_2))
            matches = [name for name, value in candidates if abs(value - gamma_dot) < 1e-12]
            mode = matches[0] if len(matches) == 1 else '?'
        modes.append((stamp(msg), mode))
    return modes


def first_mode(modes, after_ns, wanted):
    """Return the first stamp >= after_ns whose mode is in wanted, or None."""
    return next((s for s, mode in modes if s >= after_ns and mode in wanted), None)


def ms(ns):
    """Return a duration in ns as ms (None stays None)."""
    return None if ns is None else ns * 1e-6


def since(stamp_ns, origin_ns):
    """Return 'x.y ms' from origin_ns to stamp_ns, or 'never' when stamp_ns is None."""
    if origin_ns is None:
        return 'n/a'
    return 'never' if stamp_ns is None else f'{(stamp_ns - origin_ns) * 1e-6:.1f} ms'


class FaultTable:
    """Rows of the suite's summary: one per injected fault."""

    NOTE = ('Safe state: time from the fault (its first visible sample, or the kill or cut) '
            'until the plant holds with its valves centred (joint/true_state marked '
            'valves_centred from then on: the pistons locked on their oil columns, not zero '
            'force), and in the notes what the joint did meanwhile: where it was held against '
            "where the hold began, its swing, what it moved from the fault on (the watchdog's "
            'time included) and its creep over the last 0.5 s (a hold of about 1 s still '
            'rings: there it is the ringing\'s drift); "-" where no safe state is '
            'expected.  Recovery: time from removing the fault '
            '(or restarting) until the loop is back (fusion on both sensors, allocator on '
            'both actuators, or tracking within its normal envelope for 0.5 s).  Data lost: '
            'plant samples the probe missed on a reliable topic plus messages the nodes '
            'dropped (dropped_messages), not counting the loss injected on purpose.')
    COLUMNS = ('fault injected', 'survived', 'safe state reached (ms)', 'recovery (ms)',
               'data lost', 'notes')

    def __init__(self):
        self.rows = []

    def add(self, fault, survived, safe_ms=None, recovery_ms=None, data_lost=0, notes=''):
        """Add one row; safe_ms None means no safe state is expected ('-')."""
        self.rows.append((fault, 'yes' if survived else 'no', _cell(safe_ms),
                          _cell(recovery_ms), str(data_lost), notes))

    def markdown(self):
        lines = ['| ' + ' | '.join(self.COLUMNS) + ' |',
                 '|' + '---|' * len(self.COLUMNS)]
        lines += ['| ' + ' | '.join(row) + ' |' for row in self.rows]
        return '\n'.join(lines)


def _cell(value):
    if value is None:
        return '-'
    if isinstance(value, str):
        return value
    return f'{value:.0f}'


TABLE = FaultTable()
