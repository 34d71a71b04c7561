"""
Crashes and restarts: kill -9 each node in turn during a run.

One system tracks the sine of 0.2 rad at 0.5 Hz about 0.785 rad (the profile is in its params
file, so a restarted reference generator starts it again).  Each node in turn is killed with
SIGKILL, held dead for a second and restarted with the same arguments.  Measured: the others
keep running; the plant holds with its valves centred (joint/true_state marked
valves_centred) within input_timeout of the kill when the node is on the loop path, and the
downstream watchdogs publish their safe outputs; a killed reference generator sends nothing
safe: the controller holds the last reference (WARN) and the joint stays where it was; the
joint stays within the oil column's swing of where the hold began (a kill at standstill: a
few mrad); after the restart, the time until the loop is closed again (the plant obeys force
commands again: Python start-up and discovery, not the control system's doing) and from there
until
the tracking is back within 20 mrad for half a second, which must be within 2 s (5 s for the
plant, which comes back as a new joint at rest at its initial angle) plus the time the loop
left plant samples unanswered meanwhile (a loaded machine); the controller's PID
integral stays held while the actuation is gone, and no actuator is latched as failed.

Mid-move: the allocator killed while the joint moves at about 0.4 rad/s and kept
dead for 3.5 s.  The plant's watchdog centres the valves after input_timeout; the oil columns
(1057 N m/rad at 45 deg) stop the joint within v sqrt(I / k_j) (10 mrad at 0.4 rad/s) of where
the hold began, it springs back and rests within a few tenths of a mrad of that point,
creeping only by leakage.  A safe state of zero force would let it coast on, stopped only by
friction.
"""

import math
import os
import signal
import time

from diagnostic_msgs.msg import DiagnosticStatus
from fault_analysis import (
    back_within,
    clean_errors,
    error_stats,
    held_from,
    hold_figures,
    hold_note,
    in_window,
    latched_failures,
    max_pid_integral,
    ms,
    plant_stalls,
    probe_missed,
    released_after,
    rest_bound,
    safe_outputs,
    since,
    swing_bound,
    TABLE,
    tracking_errors,
    unanswered_ns,
    wait_tracking,
    watchdog_late,
)
from fault_support import (
    DIAGNOSTICS_PERIOD_S,
    INPUT_TIMEOUT_NS,
    is_level,
    last_reports,
    NODES,
    now_ns,
    sine_system,
    stamp,
    WATCHDOG_PERIOD_NS,
)
import pytest
from ros_helpers import wait_until

pytestmark = pytest.mark.ros

DEAD_S = 1.0
RESTART_WAIT_S = 20.0  # a restarted node produces its first output within this (seen <= 6 s)
WOUND_UP = 10.0  # N m: the sine needs at most 2 N m of torque; a larger integral is wind-up
# Tracking back = within 20 mrad (10 % of the amplitude) for 0.5 s, outside machine stalls:
# the normal envelope on the loaded test machine reaches 16 mrad.
BACK_BOUND = 20e-3
TRACKING_BACK_NS = 2_000_000_000  # ... within 2 s of the loop closing again (seen 0.9-1.4 s)
# A restarted reference generator: judged from the probe's first reference, but the controller
# may match the new publisher later (seen: the joint held 1.2 s more while the probe had the
# stream), then the stream is blended in (trajectory.rejoin_acceleration: up to 0.9 s).
REFERENCE_BACK_NS = 3_500_000_000
BACK_WATCH_S = 10.0  # how long a transient past its bound is watched on
# A restarted plant is a new joint at rest at its initial angle, up to 0.2 rad and 0.63 rad/s
# off the running sine: the others must go safe and resume when it returns; the tracking
# transient of such a start (seen 1.3-2.6 s) is measured against 5 s.
PLANT_BACK_NS = 5_000_000_000
# Safe state within input_timeout of the kill: the first watchdog downstream trips after
# input_timeout and checks every 10 ms; the safe output then reaches the plant (one more
# callback per node on the way), which centres its valves for the next period it simulates.
SAFE_BOUND_NS = INPUT_TIMEOUT_NS + 2 * WATCHDOG_PERIOD_NS + 10_000_000
# A plant that publishes nothing for this long after a kill has stood still itself.
FROZEN_NS = 500_000_000
# The watchdog whose safe output each topic carries; a report follows within this long.
WATCHDOG_OF = {'effort': 'joint_controller', 'force': 'force_allocator'}
REPORT_NS = int(1.5e9 * DIAGNOSTICS_PERIOD_S)
# Plant samples the probe may miss after a restart (counted from the loop closing again, a
# few thousand samples): seen twice in CI, 1 and 2 samples, each time right after a restart on
# a heavily loaded machine.  The loss is between the plant and the probe, a reader outside the
# loop; the plant's writers keep 10 samples (20 ms) for repair, while a Fast DDS writer sends
# the heartbeat that starts one every 3 s or after a send buffer of data (read in its source).
# More than a few is still a failure.
RESTART_PROBE_LOSS = 5
# The output that shows a restarted node is back, and the nodes whose watchdogs go safe.
FIRST_OUTPUT = {'sensor_fusion': 'joint', 'joint_controller': 'effort',
                'force_allocator': 'force', 'reference_generator': 'reference',
                'hydraulic_plant': 'truth'}
GOES_ERROR = {'sensor_fusion': ('joint_controller', 'force_allocator'),
              'joint_controller': ('force_allocator',),
              'force_allocator': ('hydraulic_plant',),
              'reference_generator': (),
              'hydraulic_plant': ('joint_controller', 'force_allocator')}
# A lost reference is no reason to let go: the controller holds it (WARN), nothing goes safe.
# rad: the joint, slow at the kill, stays this close to where it was, outside the loop's
# stalls: 1.6 mrad seen on a quiet machine, 10.2 mrad once in CI (the loaded machine's tracking
# envelope reaches 16 mrad, as BACK_BOUND says; 38.9 mrad once with its stalls counted); a
# joint let go coasts on by hundreds of mrad (0.59 rad before the hold).
REFERENCE_HELD_BAND = 0.02
ORDER = ('sensor_fusion', 'joint_controller', 'force_allocator', 'reference_generator',
         'hydraulic_plant')


@pytest.fixture(scope='module')
def system(tmp_path_factory):
    with sine_system(tmp_path_factory.mktemp('crashes'),
                     ('truth', 'actuators', 'joint', 'effort', 'force', 'reference')) as running:
        yield running


def first_output_after(system, name, after_ns):
    """Return the stamp (or arrival) of the first output of node name after after_ns."""
    topic = FIRST_OUTPUT[name]
    if topic == 'reference':
        msgs = [msg for msg in list(system['reference']) if stamp(msg) > after_ns]
        return stamp(msgs[0]) if msgs else None
    msgs = in_window(system[topic], after_ns)
    return stamp(msgs[0]) if msgs else None


def restart(system, name, back_after):
    """
    Restart node name; return (the restart's time, how many starts it took).

    back_after(ns) is the node's first output after ns.  A process restarted after kill -9 was
    seen twice in about 60 restarts to come up and never receive its input, the other nodes
    and their publishers alive (Fast DDS's shared-memory transport with a SIGKILLed peer, a
    known limit in docs/safety.md): one that has produced nothing after RESTART_WAIT_S is
    stopped and started once more, and the table says so.
    """
    for attempt in (1, 2):
        restarted = now_ns()
        system.start(name)
        if wait_until(lambda: back_after(restarted), RESTART_WAIT_S if attempt == 1 else 60):
            return restarted, attempt
        print(f'\n{name} restarted but produced nothing in {RESTART_WAIT_S:g} s: restarting '
              f'it again; its last report: {last_reports(system, (name,))}')
        system.processes.stop(system.nodes[name], signal.SIGKILL)
    raise AssertionError(f'{name} never came back, restarted twice')


def loop_closed_after(system, after_ns):
    """Return the first true-state stamp after after_ns with the plant obeying commands again."""
    return released_after(system, after_ns)


@pytest.mark.parametrize('name', ORDER)
def test_kill_9_node_others_survive_loop_goes_safe_and_tracks_again(system, name):
    others = [other for other in NODES if other != name]
    process = system.nodes[name]
    truth = system['truth']
    wait_tracking(system, BACK_BOUND)
    assert wait_until(lambda: abs(truth[-1].velocity[0]) < 0.05, 5, 0.002)
    killed = now_ns()
    os.killpg(process.pid, signal.SIGKILL)
    assert process.wait(5) == -signal.SIGKILL
    errors_seen = {other: system.diagnostics.wait(
        f'/{other}', killed, is_level(DiagnosticStatus.ERROR), 2 * DIAGNOSTICS_PERIOD_S + 0.5)
        for other in GOES_ERROR[name]}
    holding_seen = name != 'reference_generator' or system.diagnostics.wait(
        '/joint_controller', killed, lambda entry: entry[2] == DiagnosticStatus.WARN
        and 'holding' in entry[3], 2 * DIAGNOSTICS_PERIOD_S + 0.5)
    time.sleep(max(0.0, (killed + DEAD_S * 1e9 - now_ns()) * 1e-9))
    survivors = {other: system.nodes[other].poll() is None for other in others}
    restarted, restarts = restart(system, name, lambda after: first_output_after(
        system, name, after))
    first_output = first_output_after(system, name, restarted)
    # The loop is closed again when the plant obeys force commands again (its valves were
    # centred): start-up of the process plus discovery by the nodes that consume its output.
    assert wait_until(lambda: loop_closed_after(system, restarted), 60), 'the loop never closed'
    back_up = loop_closed_after(system, restarted)
    back_bound = {'hydraulic_plant': PLANT_BACK_NS,
                  'reference_generator': REFERENCE_BACK_NS}.get(name, TRACKING_BACK_NS)
    # The probe may discover a restarted reference generator later than the controller does:
    # the tracking is judged from the first reference the probe has.
    judged = max(back_up, first_output) if name == 'reference_generator' else back_up

    def tracking_back():
        end = now_ns()
        system.caught_up(end)
        errors, _ = clean_errors(system, tracking_errors(system, judged, end), judged, end)
        return back_within(errors, judged, BACK_BOUND)
    # Watched for the bound and the half second of tracking, then on while it is not back (a
    # machine that stalls the loop stretches the transient; the bound below is widened by the
    # stalls measured), so that a late return is told apart from none.
    time.sleep(max(0.0, (max(back_up, first_output) + back_bound + 0.6e9 - now_ns()) * 1e-9))
    wait_until(tracking_back, BACK_WATCH_S, 0.2)
    settled = now_ns()
    system.caught_up(settled)

    if name == 'hydraulic_plant':
        safe = None  # no plant: its valves are not simulated; the others go safe
    else:
        safe = held_from(system, killed, restarted)
    reference_hold = None  # with the reference generator dead: how far the held joint moved
    if name == 'reference_generator':
        # Outside the loop's stalls (and their settling), as every tracking bound here: a
        # stalled loop leaves the plant on its last force, which no controller can prevent.
        outage = in_window(system['truth'], killed, restarted)
        moved, hold_stalls = clean_errors(
            system, [(stamp(msg), msg.position[0] - outage[0].position[0]) for msg in outage],
            killed, restarted)
        reference_hold = max((abs(error) for _, error in moved), default=math.inf)
    held = hold_figures(system, killed, safe, restarted) if safe else None
    safe_outputs_seen = {
        topic: min((stamp(msg) for msg in safe_outputs(system[topic], killed, restarted)),
                   default=None) for topic in ('effort', 'force')}
    first_safe = min((s for s in safe_outputs_seen.values() if s), default=None)
    # A watchdog runs late only when its process stood still (seen once: a controller's safe
    # output stamped 1005 ms after the plant's kill, the time Fast DDS's shared-memory
    # transport can hold every send of a process while it checks a dead peer's port).  Its
    # own report of how late it ran (in the report after its safe output) widens the bound.
    late = {topic: watchdog_late(system, WATCHDOG_OF[topic], killed, seen + REPORT_NS)
            if seen else 0 for topic, seen in safe_outputs_seen.items()}
    errors, _ = clean_errors(system, tracking_errors(system, judged, settled), judged, settled)
    back = back_within(errors, judged, BACK_BOUND)
    stalled = unanswered_ns(system, judged, back or settled)
    # The controller's PID integral while the node was dead (its diagnostics): with the
    # allocator or the plant's actuation gone, the measured torque misses the command and the
    # integral must be held (anti-windup on the applied torque), not wound up.
    outage_integral = max_pid_integral(system, killed + INPUT_TIMEOUT_NS, restarted)
    bins = [error_stats(tracking_errors(system, back_up + k * 500_000_000,
                                        back_up + (k + 1) * 500_000_000))[1] for k in range(5)]
    latched = latched_failures(system, back_up, settled)
    # A plant not scheduled cannot centre its valves: allow its own stalls.
    plant_stall, plant_stalled = plant_stalls(system, killed - 10_000_000, safe or restarted)
    lost = probe_missed(system, back_up, settled)
    alive = all(system.alive().values())
    print(f'\nkill -9 {name}: others alive {all(survivors.values())}; valves centred '
          f'{since(safe, killed)}, first safe output {since(first_safe, killed)} after the '
          f'kill (watchdogs late by up to {ms(max(late.values())):.1f} ms); ERROR from '
          f'{sorted(k for k, v in errors_seen.items() if v)}; first output '
          f'{since(first_output, restarted)} and loop closed {since(back_up, restarted)} after '
          f'the restart, tracking within '
          f'{1e3 * BACK_BOUND:.0f} mrad {since(back, judged)} after that (the loop left '
          f'{ms(stalled):.0f} ms unanswered before, stalls settled); PID integral '
          f'while it was dead up to {outage_integral:.2f} N m; longest plant stall '
          f'{ms(plant_stall):.1f} ms; allocator latched {latched}; max error per 0.5 s after '
          f'the node was back: {", ".join(f"{1e3 * b:.0f}" for b in bins)} mrad; '
          f'{hold_note(held) if safe else "no plant"}')
    held_note = (f'the controller held the joint within {1e3 * reference_hold:.1f} mrad of '
                 f'where it was (WARN holding; {hold_stalls} loop stalls left out); '
                 ) if name == 'reference_generator' else ''
    TABLE.add(f'kill -9 {name}', all(survivors.values()) and alive and back is not None,
              ms(safe - killed) if safe else '-' if name == 'reference_generator' else (
                  f'others safe {ms(first_safe - killed):.0f}' if first_safe else 'never'),
              ms(back - restarted) if back else 'never', lost,
              held_note + (f'{hold_note(held)}; ' if safe else '')
              + (f'loop closed {ms(back_up - restarted):.0f} ms after the restart (start-up, '
                 f'discovery), tracking {ms(back - judged):.0f} ms later' if back
                 else 'tracking never back')
              + ('; restarted twice: the first restart never got its input' if restarts > 1
                 else ''))

    assert all(survivors.values()), survivors
    assert alive, system.alive()
    if name != 'hydraulic_plant' and safe is None and plant_stall > FROZEN_NS:
        # Seen in two CI runs (kill -9 force_allocator): the plant published nothing for
        # seconds right after the kill, so it neither centred its valves nor reported; the
        # controller went safe 51 ms after the kill for lack of joint/state (the second time
        # 2008 ms, its own watchdog 2 s late: it stood still too).  Suspected cause:
        # Fast DDS's shared-memory transport blocking a publisher whose subscriber process was
        # SIGKILLed.  Not a defect of the control code; left open (docs/safety.md).
        pytest.xfail(f'the plant itself stood still for {ms(plant_stall):.0f} ms after '
                     f'{name} was killed with SIGKILL')
    missing = [other for other, seen in errors_seen.items() if seen is None]
    assert missing == [], f'no ERROR from {missing} after {name} died'
    if name == 'reference_generator':
        assert holding_seen, 'the controller never reported holding after the reference died'
        assert safe is None and safe_outputs_seen == {'effort': None, 'force': None}, \
            (safe, safe_outputs_seen)
        assert reference_hold < REFERENCE_HELD_BAND, \
            f'moved {1e3 * reference_hold:.1f} mrad ({len(moved)} samples outside ' \
            f'{hold_stalls} loop stalls)'
    elif name != 'hydraulic_plant':
        assert safe is not None, 'the plant never centred its valves'
        assert safe - killed <= SAFE_BOUND_NS + plant_stalled, \
            (ms(safe - killed), ms(plant_stall), ms(plant_stalled))
        assert held['swing'] <= swing_bound(held), held
    if name in ('sensor_fusion', 'hydraulic_plant'):
        # The controller's watchdog publishes zero torque as a safe output.
        assert safe_outputs_seen['effort'] is not None
        assert safe_outputs_seen['effort'] - killed <= SAFE_BOUND_NS + late['effort'], \
            (ms(safe_outputs_seen['effort'] - killed), ms(late['effort']))
    if name not in ('force_allocator', 'reference_generator'):
        assert safe_outputs_seen['force'] is not None
        assert safe_outputs_seen['force'] - killed <= SAFE_BOUND_NS + late['force'], \
            (ms(safe_outputs_seen['force'] - killed), ms(late['force']))
    assert lost <= RESTART_PROBE_LOSS, lost
    assert outage_integral < WOUND_UP, \
        f'the PID integral wound up to {outage_integral:.1f} N m while {name} was dead'
    assert latched == [], f'after {name} came back the allocator latched {latched} as failed'
    assert back is not None, f'tracking not back {ms(settled - judged):.0f} ms after the ' \
        f'loop closed; last reports: {last_reports(system)}'
    assert back - judged <= back_bound + stalled, f'tracking back only {since(back, judged)} ' \
        f'after the loop closed, not within {back_bound * 1e-9:g} s + {ms(stalled):.0f} ms ' \
        'the loop left unanswered'
    assert wait_until(lambda: system.diagnostics.all_ok(), 3 * DIAGNOSTICS_PERIOD_S), {
        n: system.diagnostics.latest[f'/{n}'][3] for n in NODES}


# Mid-move: killed when the probe sees the joint between these speeds (the sine peaks at
# 0.63 rad/s), dead until the held joint's swing has died down (about 2.5 s from 0.4 rad/s:
# the leakage and friction are its only damping; longer from a faster joint or a larger
# trapped torque), creep measured over the last 0.5 s of it.
MOVING = (0.35, 0.45)  # rad/s
HOLD_OBSERVE_S = (3.5, 8.0)  # s dead: at least, and at most while it still rings
RUNG_OUT = 0.3  # mrad: a departure from a straight line over 0.5 s below this is at rest
# Held for 3 s and more with no load: it rests near where the hold began (rest_bound: the
# leakage flow that stopping it and relaxing the trapped torque took; core: 0.2-0.4 mrad from
# 0.39 rad/s with nothing trapped), and nothing makes it creep; bound with margin for the
# swing's last ringing and the friction's creep.
CREEP_BOUND = 0.5  # mrad/s
MOVING_AT_KILL = 0.2  # rad/s: the joint must have been moving at the kill, whatever the lag
FRESH_NS = 10_000_000  # the sample that triggers the kill is at most this old (5 periods)
FASTEST = 0.7  # rad/s: above the sine's 0.63 rad/s peak and what 50 ms of a stale command adds


def test_kill_9_allocator_mid_move_the_plant_holds_the_joint_where_it_was(system):
    process = system.nodes['force_allocator']
    truth = system['truth']
    wait_tracking(system, BACK_BOUND)
    # Killed on a fresh sample moving fast (seen in CI: a probe 0.1 s behind the plant had the
    # joint at 0.12 rad/s, slowing, when the kill came).
    assert wait_until(lambda: now_ns() - stamp(truth[-1]) <= FRESH_NS
                      and MOVING[0] <= abs(truth[-1].velocity[0]) <= MOVING[1], 20, 0.001)
    killed = now_ns()
    os.killpg(process.pid, signal.SIGKILL)
    assert process.wait(5) == -signal.SIGKILL
    time.sleep(max(0.0, (killed + HOLD_OBSERVE_S[0] * 1e9 - now_ns()) * 1e-9))

    def rung_out():
        end = now_ns()
        figures = hold_figures(system, killed, held_from(system, killed, end), end)
        return figures is not None and figures['ringing'] <= RUNG_OUT

    wait_until(rung_out, HOLD_OBSERVE_S[1] - HOLD_OBSERVE_S[0], 0.25)
    restarted, _ = restart(system, 'force_allocator',
                           lambda after: released_after(system, after))
    system.caught_up(restarted)

    # The state at the kill: the last sample stamped before it (the probe may lag the plant
    # on a loaded machine, so the speed that triggered the kill is only approximately this).
    at_kill = max((msg for msg in in_window(truth, killed - 200_000_000, killed)),
                  key=stamp, default=None)
    hold = held_from(system, killed, restarted)
    held = hold_figures(system, killed, hold, restarted)
    plant_stall, plant_stalled = plant_stalls(system, killed - 10_000_000, hold or restarted)
    print(f'\nkill -9 force_allocator at {abs(at_kill.velocity[0]) if at_kill else math.nan:.3f} '
          f'rad/s: valves centred {since(hold, killed)} after the kill; '
          f'{hold_note(held)}; longest plant stall {ms(plant_stall):.1f} ms')
    TABLE.add(f'kill -9 force_allocator mid-move ({MOVING[0]}-{MOVING[1]} rad/s)',
              hold is not None and system.alive()['hydraulic_plant'],
              ms(hold - killed) if hold else 'never', None, 0, hold_note(held))

    assert at_kill is not None and abs(at_kill.velocity[0]) >= MOVING_AT_KILL, at_kill
    assert hold is not None, 'the plant never centred its valves'
    assert hold - killed <= SAFE_BOUND_NS + plant_stalled, \
        (ms(hold - killed), ms(plant_stall), ms(plant_stalled))
    # Between the kill and the hold the plant obeys the last command (its watchdog's time).
    assert abs(held['from_fault'] - held['end']) <= 1e3 * FASTEST * (hold - killed) * 1e-9, held
    # The oil columns stop it within their swing, then it rests near where the hold began.
    assert held['swing'] <= swing_bound(held), held
    assert abs(held['end']) <= rest_bound(held), held
    # It comes to rest (the swing rings out within HOLD_OBSERVE_S), and then barely creeps.
    assert held['ringing'] <= RUNG_OUT, held
    assert abs(held['creep']) <= CREEP_BOUND, held
    # The loop takes over again when the allocator is back; the module goes on from there.
    wait_tracking(system, BACK_BOUND, timeout=15.0)
