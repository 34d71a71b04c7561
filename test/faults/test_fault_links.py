"""
Lost links and timing (issue 6): message loss, delay, total loss, a clock jump.

One real-time system tracks the sine of 0.2 rad at 0.5 Hz about 0.785 rad; the plant's live
link.drop_fraction and link.delay parameters lose or delay the force commands it receives
(the last link of the loop).  A small grid of each is measured: tracking (reference - true
angle, outside machine stalls) over one period of the sine after 0.3 s of settling.
The loop is called stable at a setting when the RMS and the maximum stay within the bounds of
the single-fault tests (15 and 50 mrad, 7.5 % and 25 % of the amplitude: an unstable loop
grows far beyond them within a period) and the allocator still uses both actuators.  Then
total loss: the plant's watchdog centres the valves; and its recovery.  Last, in lockstep
(simulated time owned by the plant), a restart of the plant sends its clock back to zero under
the running nodes.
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
    finite_everywhere,
    held_from,
    hold_figures,
    hold_note,
    in_window,
    latched_failures,
    max_pid_integral,
    max_torque,
    ms,
    probe_missed,
    ReferenceTrack,
    since,
    swing_bound,
    TABLE,
    tracking_errors,
    wait_tracking,
)
from fault_support import (
    DIAGNOSTICS_PERIOD_S,
    INPUT_TIMEOUT_NS,
    now_ns,
    SINE,
    sine_system,
    stamp,
    System,
)
import pytest
from ros_helpers import next_domain_id, wait_until

pytestmark = pytest.mark.ros

PLANT = '/hydraulic_plant'
ALLOCATOR = '/force_allocator'
CLEAR_SERVICE = '/force_allocator/clear_actuator_faults'
PERIOD_NS = 2_000_000_000
SETTLE_S = 0.3
RMS_BOUND = 15e-3
MAX_BOUND = 50e-3
WOUND_UP = 10.0  # N m: the sine needs at most 2 N m of torque; a larger integral is wind-up
# After a total loss is restored the plant takes commands again once the parameter applies (a
# service call) and its force loops ramp up from centred valves: for this long the joint cannot
# follow, and the error may first grow by what the reference travels meanwhile (up to 63 mrad
# at the sine's peak speed of 0.63 rad/s).
REACTION_NS = 100_000_000
# Measured grid, and the settings claimed (and asserted) stable.  The PID's phase margin is
# 68 deg at its 15 rad/s crossover with the 50 Hz actuator lag (docs/design): a
# pure delay of 79 ms uses it all, so 40 ms (34 deg) should be stable and 80 ms not.  A lost
# command keeps the previous one in force: a loss fraction p adds p / (1 - p) samples of
# delay on average, 9 samples (18 ms) at p = 0.9, but runs of 25 lost commands (50 ms) trip
# the plant's watchdog (0.9^25 = 7 % of the runs).
DROP_GRID = (0.1, 0.3, 0.5, 0.7, 0.9)
DROP_STABLE = (0.1, 0.3, 0.5, 0.7)
DELAY_GRID = (0.002, 0.005, 0.010, 0.020, 0.040, 0.080)
DELAY_STABLE = (0.002, 0.005, 0.010, 0.020, 0.040)


@pytest.fixture(scope='module')
def system(tmp_path_factory):
    with sine_system(tmp_path_factory.mktemp('link_faults'),
                     ('truth', 'actuators', 'force', 'effort', 'reference')) as running:
        yield running


def measure(system, values, restore):
    """Set values, settle, record one period; restore; return (rms, max, growth, stalls)."""
    request, _ = system.set('hydraulic_plant', values)
    try:
        time.sleep(SETTLE_S + PERIOD_NS * 1e-9)
        end = now_ns()
        system.caught_up(end)
    finally:
        system.set('hydraulic_plant', restore)
    start = end - PERIOD_NS
    errors, stalls = clean_errors(system, tracking_errors(system, start, end), start, end)
    rms, peak = error_stats(errors)
    return {'rms': rms, 'max': peak, 'stalls': stalls, 'start': request, 'end': end}


def stable(result):
    """Tracking bounded (RMS and max outside stalls) and the allocator still on both."""
    return (result['rms'] <= RMS_BOUND and result['max'] <= MAX_BOUND
            and not result.get('failed'))


def grid(system, name, settings, claimed, label):
    """
    Measure each setting; a claimed one that fails is measured once more.

    The retry is for the test machine, not the loop: a burst of stalls of a loaded 2-core
    machine (other processes, the five nodes, the probe) can push one period over the bounds;
    an unstable loop fails both times.  Both results are printed.
    """
    results = {}
    dropped_before = system.diagnostics.dropped_total()
    for value in settings:
        for attempt in (1, 2):
            wait_tracking(system, required=value in claimed)
            result = measure(system, {name: value}, {name: 0.0})
            system.caught_up(now_ns())
            result['failed'] = latched_failures(system, result['start'])
            result['attempt'] = attempt
            if result['failed']:  # a false actuator failure, latched: clear it to go on
                system.trigger(CLEAR_SERVICE)
            results[value] = result
            if stable(result) or value not in claimed:
                break
            print(f'\n{name} = {value:g}: first attempt RMS {1e3 * result["rms"]:.2f} mrad, '
                  f'max {1e3 * result["max"]:.2f} mrad, failed {result["failed"]}', end='')
        print(f'\n{name} = {value:g}: RMS {1e3 * result["rms"]:.2f} mrad, max '
              f'{1e3 * result["max"]:.2f} mrad ({result["stalls"]} stalls excluded): '
              f'{"stable" if stable(result) else "NOT stable"}'
              + (f'; allocator declared {result["failed"]} failed' if result['failed'] else '')
              + (' (second attempt)' if result['attempt'] == 2 else ''), end='')
    lost = probe_missed(system, results[settings[0]]['start'], now_ns()) + (
        system.diagnostics.dropped_total() - dropped_before)
    for value, result in results.items():
        TABLE.add(label(value), all(system.alive().values()) and stable(result), None, None,
                  lost if value == settings[0] else '-',
                  f'RMS {1e3 * result["rms"]:.1f} mrad, max {1e3 * result["max"]:.1f} mrad: '
                  + ('stable' if stable(result) else 'not stable')
                  + (f'; false actuator failure {result["failed"]}' if result['failed'] else ''))
    return results, lost


def test_loop_stays_stable_under_command_loss_up_to_the_claimed_fraction(system):
    results, lost = grid(system, 'link.drop_fraction', DROP_GRID, DROP_STABLE,
                         lambda value: f'link loss {value:g}')
    assert all(system.alive().values()), system.alive()
    unstable = [value for value in DROP_STABLE if not stable(results[value])]
    assert unstable == [], {value: results[value] for value in unstable}
    assert lost == 0
    false_failures = {value: results[value]['failed'] for value in DROP_STABLE
                      if results[value]['failed']}
    assert false_failures == {}, false_failures


def test_loop_stays_stable_under_command_delay_up_to_the_claimed_delay(system):
    results, lost = grid(system, 'link.delay', DELAY_GRID, DELAY_STABLE,
                         lambda value: f'link delay {1e3 * value:g} ms')
    assert all(system.alive().values()), system.alive()
    unstable = [value for value in DELAY_STABLE if not stable(results[value])]
    assert unstable == [], {value: results[value] for value in unstable}
    assert lost == 0
    false_failures = {value: results[value]['failed'] for value in DELAY_STABLE
                      if results[value]['failed']}
    assert false_failures == {}, false_failures


def test_total_loss_centres_the_valves_and_the_loop_recovers(system):
    truth = system['truth']
    wait_tracking(system)
    dropped_before = system.diagnostics.dropped_total()
    assert wait_until(lambda: abs(truth[-1].velocity[0]) < 0.05, 5, 0.002)
    request, reply = system.set('hydraulic_plant', {'link.drop_fraction': 1.0})
    try:
        report = system.diagnostics.wait(
            PLANT, request, lambda e: e[2] == DiagnosticStatus.ERROR
            and e[3].startswith('valves centred'), 2 * DIAGNOSTICS_PERIOD_S + 0.5)
        time.sleep(max(0.0, (request + 1.0e9 - now_ns()) * 1e-9))
        end = now_ns()
        system.caught_up(end)
    finally:
        restored, _ = system.set('hydraulic_plant', {'link.drop_fraction': 0.0})
    safe = held_from(system, request, end)
    held = hold_figures(system, request, safe, end)
    drift = error_stats(tracking_errors(system, request, end))[1]
    outage_integral = max_pid_integral(system, request + INPUT_TIMEOUT_NS, end)
    # Nothing is done to help it back (no ~/clear_actuator_faults): 5 s to recover by itself.
    time.sleep(5.0)
    settled = now_ns()
    system.caught_up(settled)
    latched = latched_failures(system, restored, settled)
    errors, _ = clean_errors(system, tracking_errors(system, restored, settled), restored,
                             settled)
    back = back_within(errors, restored, 10e-3)
    after = error_stats(tracking_errors(system, restored, settled))[1]
    standing = standing_error(system, restored)
    kick = max_torque(system, restored, settled)
    ok_report = system.diagnostics.wait(PLANT, restored,
                                        lambda e: e[2] != DiagnosticStatus.ERROR,
                                        2 * DIAGNOSTICS_PERIOD_S + 0.5)
    lost = probe_missed(system, request, settled) + (
        system.diagnostics.dropped_total() - dropped_before)
    alive = all(system.alive().values())
    report_delay = report[0] - request if report else None
    print(f'\ntotal loss: valves centred {since(safe, request)} after the request '
          f'({ms(reply - request):.1f} ms service latency), plant ERROR reported '
          f'{since(report[0] if report else None, request)} after it; drifted '
          f'{1e3 * drift:.1f} mrad; after restoring: allocator latched {latched}; back '
          f'within 10 mrad by itself {since(back, restored)} after restoring, max error after '
          f'{1e3 * after:.1f} mrad (a joint standing still for {REACTION_NS / 1e6:.0f} ms: '
          f'{1e3 * standing:.1f} mrad), peak torque {kick:.2f} N m; PID integral during the '
          f'outage up to {outage_integral:.2f} N m; {hold_note(held)}')
    TABLE.add('link loss 1.0 (total)', alive and safe is not None and back is not None,
              ms(safe - request) if safe else 'never',
              ms(back - restored) if back else 'never',
              lost, f'plant ERROR "valves centred"; {hold_note(held)}; tracking error '
              f'{1e3 * drift:.0f} mrad (the sine moves on)'
              + ('; allocator latched both actuators failed' if 'both' in latched else ''))

    assert alive, system.alive()
    assert safe is not None, 'the plant never centred its valves'
    # The plant's watchdog: input_timeout after the last command taken (at the latest when
    # the parameter was applied, before the reply), checked at each 2 ms tick; the next
    # period simulated then holds.
    assert safe - reply <= INPUT_TIMEOUT_NS + 20_000_000, ms(safe - reply)
    # Lost at a turning point (at rest): held where it was, within the oil column's swing.
    assert held['swing'] <= swing_bound(held), held
    assert report is not None and report_delay <= INPUT_TIMEOUT_NS + 1.5e9, report_delay
    assert lost == 0
    # Both forces missing at once is a common cause (no actuator latched), and the controller
    # held its integral while the plant ignored it (the sine needs 2 N m): the loop comes back
    # by itself, without overshooting beyond where the joint had drifted (or, while the force
    # loops ramp up, where a joint standing still would be).
    assert latched == [], f'the allocator latched {latched} as failed'
    assert outage_integral < WOUND_UP, f'PID integral wound up to {outage_integral:.1f} N m'
    assert back is not None, 'tracking did not come back by itself within 5 s'
    assert after <= max(drift, standing) + 5e-3, (after, drift, standing)
    assert ok_report is not None


def standing_error(system, restored_ns):
    """Return the largest error in REACTION_NS after restored_ns had the joint stood still."""
    track = ReferenceTrack(system['reference'])
    samples = in_window(system['truth'], restored_ns, restored_ns + REACTION_NS)
    references = [track.at(stamp(msg)) for msg in samples]
    return max((abs(reference - samples[0].position[0]) for reference in references
                if reference is not None), default=0.0)


@pytest.fixture
def lockstep(tmp_path):
    # lockstep_timeout 10 s: on a loaded machine an answer can take more than the default
    # 1 s, and a plant advancing without it is no longer deterministic.
    running = System(tmp_path, next_domain_id(),
                     {'reference_generator': SINE, 'hydraulic_plant': {'lockstep_timeout': 10.0}},
                     topics=('truth', 'effort', 'force', 'joint', 'reference'), lockstep=True,
                     nodes=())
    try:
        yield running
    finally:
        running.close()


def lockstep_runs(effort):
    """
    Return the controller's answers of each plant run, by stamp.

    A run ends where the stamps go back (the plant restarted).  An answer carries the fused
    angle of its sample (position) and the torque; the probe has long discovered the
    controller, so it sees every answer of a run, unlike the restarted plant's own samples.
    """
    runs, last = [{}], -1
    for msg in list(effort):
        if msg.frame_id == 'safe_output':
            continue
        if stamp(msg) < last:
            runs.append({})
        runs[-1][last := stamp(msg)] = msg
    return runs


def first_divergence(lockstep, until_ns):
    """
    Return where the two plant runs first part, per recorded topic: what tells a failure apart.

    For the fusion's output (joint), the controller's answer (effort) and the allocator's forces
    (force): the first stamp at which the runs differ; the controller's safe outputs (a
    watchdog that judged joint/state stale resets the control stage).  For the reference: the
    preview start stamps of each run (they go back at the restart), up to until_ns.
    """
    parts = []
    for name in ('joint', 'effort', 'force'):
        runs = lockstep_runs(lockstep[name])
        if len(runs) < 2:
            parts.append(f'{name}: {len(runs)} run(s)')
            continue
        first, second = runs[:2]
        differ = next((s for s in sorted(set(first) & set(second)) if s <= until_ns and (
            first[s].position, first[s].velocity, first[s].effort)
            != (second[s].position, second[s].velocity, second[s].effort)), None)
        parts.append(f'{name}: first at {differ}')
    safe = [stamp(msg) for msg in lockstep['effort'] if msg.frame_id == 'safe_output']
    parts.append(f'safe outputs of the controller at {safe[:8]}')
    # The system's /clock is remapped into its namespace (fault_support.System.argv): another
    # lockstep plant on the domain shows here, not in this system's clocks.
    clocks = sorted(f'{info.node_namespace}/{info.node_name}' for topic in
                    ('/clock', f'{lockstep.namespace}/clock') for info in
                    lockstep.probe.node.get_publishers_info_by_topic(topic))
    parts.append(f'/clock publishers now: {clocks}')
    starts, last = [[]], -1
    for msg in list(lockstep['reference']):
        if stamp(msg) < last:
            starts.append([])
        starts[-1].append(last := stamp(msg))
    for index, run in enumerate(starts[:2]):
        kept = [s for s in run if s <= until_ns]
        odd = [s for s in kept if (s - 2_000_000) % 20_000_000]
        parts.append(f'reference run {index + 1}: {len(kept)} previews, off the 20 ms '
                     f'cadence: {odd[:5]}')
    return '; '.join(parts)


def sine_rms(answers, start_ns, end_ns):
    """Return the RMS tracking error of the lockstep sine (a function of sim time) (rad)."""
    errors = [SINE['offset'] + SINE['amplitude'] * math.sin(
        2 * math.pi * SINE['frequency_hz'] * s * 1e-9) - msg.position[0]
        for s, msg in answers.items() if start_ns <= s <= end_ns]
    return math.sqrt(sum(e * e for e in errors) / len(errors)) if errors else math.nan


def test_lockstep_plant_restart_sends_the_clock_back_and_the_loop_resumes(lockstep):
    loop = ('sensor_fusion', 'joint_controller', 'force_allocator', 'reference_generator')
    for name in loop:
        lockstep.start(name)
    # The plant starts the clock: first let the probe discover the others (their diagnostics
    # run on the steady clock), or it misses the first samples, which lockstep runs fast.
    assert wait_until(lambda: all(f'/{name}' in lockstep.diagnostics.latest for name in loop),
                      60)
    lockstep.start('hydraulic_plant')
    effort = lockstep['effort']
    until = 2_000_000_000  # sim time: both runs are compared up to here
    assert wait_until(lambda: max(lockstep_runs(effort)[0], default=0) > until, 90), len(effort)
    plant = lockstep.nodes['hydraulic_plant']
    os.kill(plant.pid, signal.SIGKILL)
    plant.wait(5)
    time.sleep(0.5)
    restart = time.monotonic()
    lockstep.start('hydraulic_plant')
    assert wait_until(lambda: len(lockstep_runs(effort)) > 1, 60), \
        'the loop never answered the restarted plant'
    first_answer = time.monotonic() - restart  # process start, discovery, first answer
    assert wait_until(lambda: max(lockstep_runs(effort)[1]) >= until, 90), \
        len(lockstep_runs(effort)[1])
    first, second = lockstep_runs(effort)[:2]
    common = sorted(s for s in set(first) & set(second) if s <= until)
    angle_off = max((abs(first[s].position[0] - second[s].position[0]) for s in common),
                    default=math.nan)
    torque_off = max((abs(first[s].effort[0] - second[s].effort[0]) for s in common),
                     default=math.nan)
    first_different = next((s for s in common if (first[s].position[0], first[s].effort[0])
                            != (second[s].position[0], second[s].effort[0])), None)
    start_window = 500_000_000
    kick_first = max((abs(msg.effort[0]) for s, msg in first.items() if s <= start_window),
                     default=math.nan)
    kick_second = max((abs(msg.effort[0]) for s, msg in second.items() if s <= start_window),
                      default=math.nan)
    steady = max((abs(msg.effort[0]) for s, msg in second.items() if s > 1_000_000_000),
                 default=math.nan)
    rms_first = sine_rms(first, 1_500_000_000, until)
    rms_second = sine_rms(second, 1_500_000_000, until)
    alive = lockstep.alive()
    print(f'\nlockstep restart: sim time back from {max(first) * 1e-9:.3f} s to '
          f'{min(second) * 1e-9:.3f} s, first answer {first_answer:.1f} s (wall) after the '
          f'restart; {len(common)} samples answered in both runs; torque in the first 0.5 s '
          f'{kick_second:.2f} N m (first start {kick_first:.2f}), then <= {steady:.2f} N m; '
          f'RMS over sim 1.5-2 s {1e3 * rms_second:.2f} mrad (first run {1e3 * rms_first:.2f});'
          f' the two runs differ by <= {1e3 * angle_off:.4f} mrad and {torque_off:.4f} N m'
          + (f', first at sim {first_different * 1e-9:.3f} s' if first_different else ''))
    TABLE.add('lockstep plant restart (clock jumps back)',
              all(alive.values()) and rms_second < 5e-3, None, None, 0,
              f'start torque {kick_second:.1f} N m (first start {kick_first:.1f}); '
              f'RMS {1e3 * rms_second:.1f} mrad; runs differ <= {1e3 * angle_off:.2g} mrad, '
              f'{torque_off:.2g} N m')

    assert all(alive.values()), alive
    for name in ('effort', 'force', 'joint'):
        assert finite_everywhere(lockstep[name]), name
    # The controller answers every sample (500 Hz of sim time); the probe may lose a few
    # answers (the controller's writer keeps only the latest).
    assert len(common) >= 0.8 * until / 2_000_000, len(common)
    # No wind-up across the restart: the restart transient (the sine starts at full speed
    # from rest) is no larger than at the first start.
    assert kick_second <= kick_first + 1.0, (kick_second, kick_first)
    assert steady < 5.0, steady  # the sine needs about 1.5 N m
    assert rms_second < 5e-3, f'{1e3 * rms_second:.2f} mrad'
    # Lockstep repeats sample for sample: the restarted run is the first one again.  The
    # bounds are far below what a restart that kept state from the old run, or a wound-up
    # integral, gives.  A watchdog tripped by a node's late first /clock (a safe output in one
    # run only) made the runs part by 6.6 mrad; arrivals now count at their stamps
    # (test_loop_handlers: a clock behind the samples).
    assert angle_off < 5e-3, f'the two runs differ by up to {1e3 * angle_off:.3f} mrad ' \
        f'({first_divergence(lockstep, until)})'
    assert torque_off < 0.5, f'the two runs differ by up to {torque_off:.3f} N m ' \
        f'({first_divergence(lockstep, until)})'
