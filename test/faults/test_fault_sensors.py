"""
Length-sensor faults injected live into the running system (issue 6).

One system (five processes, real-time mode) tracks a sine of 0.2 rad at 0.5 Hz about 0.785 rad
for the whole module; the tests run in file order against it.  Each single fault is injected
through the plant's live fault.sensor_N parameters while the joint moves fast (a stuck or
lagging sensor shows only when the joint moves), held for one period of the sine, then
cleared.  What is measured, sample by sample, from the recordings:

* the first visibly faulty sample: the first reading after the parameter request that is off
  the true length (from joint/true_state) by more than 1e-4 m (10 sigma of the sensor noise)
  or is not a number;
* detection: the first joint/state the fusion computed from the healthy sensor alone, which
  its velocity shows exactly (see fault_analysis.fusion_modes); the count of plant samples from
  the first faulty one to it;
* tracking on one sensor: reference - true angle over one period from detection, outside
  machine stalls (fault_analysis.clean_errors), against the baseline measured before;
* recovery: plant samples from clearing the fault to the first joint/state fused from both
  sensors again: at least fault.recover_samples (hysteresis) and not much more.
"""

import math
import time

from diagnostic_msgs.msg import DiagnosticStatus
from fault_analysis import (
    back_within,
    clean_errors,
    error_stats,
    finite_everywhere,
    first_mode,
    fusion_modes,
    held_from,
    hold_figures,
    hold_note,
    in_window,
    max_torque,
    ms,
    plant_stamps,
    probe_missed,
    samples_between,
    since,
    swing_bound,
    TABLE,
    tracking_errors,
    wait_tracking,
)
from fault_support import (
    DIAGNOSTICS_PERIOD_S,
    fault_values,
    GEOMETRY,
    INPUT_TIMEOUT_NS,
    is_level,
    LEVELS,
    NODES,
    now_ns,
    sine_system,
    stamp,
    System,
    WATCHDOG_PERIOD_NS,
)
import pytest
from ros_helpers import next_domain_id, wait_until

pytestmark = pytest.mark.ros

PLANT, FUSION = '/hydraulic_plant', '/sensor_fusion'
DETECT_SAMPLES = 5  # fault.detect_samples of the fusion (config/dualjoint.yaml)
RECOVER_SAMPLES = 50  # fault.recover_samples
PERIOD_NS = 2_000_000_000  # one period of the sine
FAULTY_READING = 1e-4  # m: 10 sigma of the length noise (1e-5 m)
FAST = 0.5  # rad/s: inject while |gamma_dot| exceeds this (peak 0.2 * 2 pi * 0.5 = 0.63)

# Tracking bounds on one sensor (reference - true angle, outside machine stalls), 7.5 % and
# 25 % of the sine's amplitude.  The healthy sensor alone measures the angle with 0.25 mrad of
# noise (1e-5 m at j = 0.041 m/rad), so the control itself is unchanged: the bounds leave room
# for the timing noise of a loaded 2-core machine (baseline RMS 1-6 mrad, max 3-16 mrad
# measured there) and still fail every wrong outcome: a fusion that kept the biased sensor is
# 49 mrad off whenever it selects it, one that kept the noisy sensor feeds 120 mrad of noise
# into the loop, one that went to ERROR lets the joint coast away.  On a machine loaded more
# than that, twice what the same loop did in the sine period before the fault is the bound.
RMS_BOUND = 15e-3
MAX_BOUND = 50e-3
MIN_CLEAN = 50  # samples outside stalls needed for a verdict on the tracking

# mode, sensor, magnitude, bound on the detection samples and why, and when to inject.
# Samples are counted as the fusion saw them (its joint/state answers, from the first visibly
# faulty reading to the first answer from the healthy sensor alone, both included): on a
# loaded machine the depth-1 topics make it skip late samples, which are then not counted.
# When: 'moving' = whenever |gamma_dot| > 0.5 rad/s; 'healthy selected' / 'faulty selected' =
# moving fast away from gamma = psi / 2, on the side where the paper's selection rule takes
# the angle from the healthy / the faulty sensor (rho_1 when gamma > psi / 2).  A lag of the
# selected sensor drags the fused history along: without the check of each length against its
# own rate the healthy one was blamed, so the lag is injected both ways.  Hold: how long
# the fault stays (s): 1.25 periods of the sine, so that it is cleared half a period away
# from where it began (a stuck reading agrees again, and starts the recovery count, each time
# the joint passes the angle it froze at), except the lag, which is visible only while the
# joint moves: near the next turning point (0.5 s after the injection) the lagging angle
# agrees again, and after fault.recover_samples agreeing samples the fusion trusts it again.
SINGLE_FAULTS = [
    # 2e-3 m is 0.049 rad at j = 0.041 m/rad: over the 0.02 rad threshold at once.
    ('bias', 1, 2e-3, DETECT_SAMPLES, 'moving', 2.5),
    # At >= 0.5 rad/s (2 ms samples) the frozen reading falls 0.02 rad behind in <= 20
    # samples, then the rule needs 5.
    ('stuck', 2, 0.0, 20 + DETECT_SAMPLES, 'moving', 2.5),
    # 5e-3 m of extra noise is 0.12 rad std: each sample disagrees with probability 0.87, five
    # in a row with 0.5: a few attempts (0.2 % chance of more than 40 samples).
    ('noise', 1, 5e-3, 40, 'moving', 2.5),
    # NaN: at once.
    ('dropout', 2, 0.0, 1, 'moving', 2.5),
    # A first-order lag of 0.1 s at >= 0.5 rad/s: 2.5 mrad behind (visibly off) after 32 ms,
    # 0.02 rad after 105 ms: <= 37 samples between, then the rule needs 5.
    ('lag', 1, 0.1, 37 + DETECT_SAMPLES, 'healthy selected', 0.35),
    ('lag', 1, 0.1, 37 + DETECT_SAMPLES, 'faulty selected', 0.35),
]


@pytest.fixture(scope='module')
def system(tmp_path_factory):
    with sine_system(tmp_path_factory.mktemp('sensor_faults'),
                     ('truth', 'actuators', 'joint', 'force', 'reference')) as running:
        yield running


BASELINE_TRIES = 3  # windows of two periods: a burst of the loaded machine spoils one


@pytest.fixture(scope='module')
def baseline(system):
    """
    Tracking of the sine with both sensors healthy: two periods, outside stalls.

    The first of BASELINE_TRIES windows with an RMS under RMS_BOUND: one window of a loaded
    machine can hold a burst of poor tracking that is not a stall (CI: 15.6 mrad once).
    """
    seen = []
    for _ in range(BASELINE_TRIES):
        start = now_ns()
        time.sleep(2 * PERIOD_NS * 1e-9)
        end = now_ns()
        system.caught_up(end)
        errors, stalls = clean_errors(system, tracking_errors(system, start, end), start, end)
        rms, peak = error_stats(errors)
        modes = {mode for _, mode in fusion_modes(system, start, end)}
        assert modes == {'both'}, modes
        seen.append(f'{1e3 * rms:.2f}')
        if rms < RMS_BOUND:
            break
    assert rms < RMS_BOUND, f'baseline RMS {", ".join(seen)} mrad: the machine is too loaded'
    print(f'\nbaseline: RMS {1e3 * rms:.2f} mrad, max {1e3 * peak:.2f} mrad, '
          f'{stalls} loop stalls > 15 ms excluded (windows tried: {len(seen)})')
    return {'rms': rms, 'max': peak}


def wait_moving_fast(system, sensor, when, timeout=6.0):
    """
    Wait until the joint starts moving fast (and, as asked, away from psi / 2 on one side).

    The wait is for the start of such a phase, not any moment in it: a lag injected late in
    the phase, with the joint already slowing down, may never grow past the threshold (seen
    in CI, where the fusion then rightly never switched).
    """
    truth = system['truth']
    half = GEOMETRY.psi / 2.0
    # The side where the rule takes the angle from rho_1 is gamma > psi / 2.
    upward = {'healthy selected': sensor == 2, 'faulty selected': sensor == 1}.get(when)

    def ready():
        gamma, gamma_dot = truth[-1].position[0], truth[-1].velocity[0]
        if upward is None:
            return abs(gamma_dot) > FAST
        if upward:
            return gamma_dot > FAST and gamma > half
        return gamma_dot < -FAST and gamma < half
    assert wait_until(lambda: not ready(), timeout, 0.002)
    assert wait_until(ready, timeout, 0.002)


def readings_with_truth(system, sensor, after_ns):
    """Yield (stamp, reading of sensor, true gamma) for the samples after after_ns."""
    truth = {stamp(msg): msg.position[0] for msg in in_window(system['truth'], after_ns)}
    for msg in in_window(system['actuators'], after_ns):
        gamma = truth.get(stamp(msg))
        if gamma is not None:
            yield stamp(msg), msg.position[sensor - 1], gamma


def first_faulty_sample(system, sensor, after_ns):
    """Return the stamp of the first reading of sensor off its true length (or NaN)."""
    for sample, reading, gamma in readings_with_truth(system, sensor, after_ns):
        if not math.isfinite(reading) or \
                abs(reading - GEOMETRY.lengths(gamma)[sensor - 1]) > FAULTY_READING:
            return sample
    return None


def first_visibly_off(system, sensor, after_ns, threshold=0.02):
    """Return the stamp of the first reading of sensor off its true angle by > threshold rad."""
    for sample, reading, gamma in readings_with_truth(system, sensor, after_ns):
        arm = abs(GEOMETRY.jacobian(gamma)[sensor - 1])
        if abs(reading - GEOMETRY.lengths(gamma)[sensor - 1]) > threshold * arm:
            return sample
    return None


def first_clean_sample(system, sensor, after_ns, run=3):
    """Return the stamp starting the first run of readings of sensor on its true length."""
    truth = {stamp(msg): msg.position[0] for msg in in_window(system['truth'], after_ns)}
    count, first = 0, None
    for msg in in_window(system['actuators'], after_ns):
        gamma = truth.get(stamp(msg))
        if gamma is None:
            continue
        reading = msg.position[sensor - 1]
        if math.isfinite(reading) and \
                abs(reading - GEOMETRY.lengths(gamma)[sensor - 1]) <= FAULTY_READING:
            count, first = count + 1, first if count else stamp(msg)
            if count >= run:
                return first
        else:
            count = 0
    return None


def agreeing_before(system, sensor, before_ns, threshold=0.01):
    """
    Return how many readings of sensor just before before_ns agreed with the truth in angle.

    The fusion's recovery count runs over samples whose angle agrees within
    disagreement_threshold / 2 (0.01 rad); a faulty reading that happens to agree (a stuck one
    where the joint passes the angle it froze at, a noisy one by chance) starts it early.
    """
    truth = {stamp(msg): msg.position[0] for msg in in_window(system['truth'], 0, before_ns)}
    count = 0
    for msg in reversed(in_window(system['actuators'], 0, before_ns - 1)):
        gamma = truth.get(stamp(msg))
        if gamma is None:
            continue
        reading = msg.position[sensor - 1]
        arm = abs(GEOMETRY.jacobian(gamma)[sensor - 1])
        if not (math.isfinite(reading)
                and abs(reading - GEOMETRY.lengths(gamma)[sensor - 1]) <= threshold * arm):
            break
        count += 1
    return count


def fusion_samples(system, start_ns, end_ns):
    """Return how many samples the fusion answered (joint/state) stamped in the window."""
    return len(in_window(system['joint'], start_ns, end_ns))


def healthy_report(sensor, healthy):
    """Return a predicate: a fusion WARN saying sensor is faulty and healthy is used."""
    def check(entry):
        _, _, level, message, values = entry
        return (level == DiagnosticStatus.WARN and message.startswith(f'rho_{sensor}')
                and f'angle from rho_{healthy} alone' in message
                and values.get(f'sensor_{sensor}_healthy') == 'False'
                and values.get(f'sensor_{healthy}_healthy') == 'True')
    return check


def _case_id(case):
    return case[0] + ('' if case[4] == 'moving' else f'_{case[4].split()[0]}')


@pytest.mark.parametrize('mode, sensor, magnitude, detect_bound, when, hold', SINGLE_FAULTS,
                         ids=[_case_id(getattr(c, 'values', c)) for c in SINGLE_FAULTS])
def test_single_sensor_fault_detected_tracked_through_and_recovered(
        system, baseline, mode, sensor, magnitude, detect_bound, when, hold):
    healthy = 3 - sensor
    wait_tracking(system)
    dropped_before = system.diagnostics.dropped_total()
    wait_moving_fast(system, sensor, when)
    request, reply = system.set('hydraulic_plant',
                                fault_values('sensor', sensor, mode, magnitude))
    try:
        report = system.diagnostics.wait(FUSION, reply, healthy_report(sensor, healthy),
                                         min(hold, 2 * DIAGNOSTICS_PERIOD_S + 1))
        time.sleep(max(0.0, (request + hold * 1e9 - now_ns()) * 1e-9))
        end = now_ns()
        system.caught_up(end)
    finally:
        clear, _ = system.set('hydraulic_plant', fault_values('sensor', sensor, 'none'))
    onset = first_faulty_sample(system, sensor, request)
    modes = fusion_modes(system, request, end)
    detected = first_mode(modes, request, {f'only_{healthy}'})
    detect_samples = fusion_samples(system, onset, detected) if onset and detected else None
    detect_plant = samples_between(system, onset, detected) if onset and detected else None
    after = [mode for s, mode in modes if detected and s >= detected]
    window_end = min(end, (detected or end) + PERIOD_NS)
    errors, stalls = clean_errors(
        system, tracking_errors(system, detected or request, window_end),
        detected or request, window_end)
    rms, peak = error_stats(errors)
    # The same machine's timing noise just before the fault: one sine period, outside stalls.
    before, _ = clean_errors(system, tracking_errors(system, request - PERIOD_NS, request),
                             request - PERIOD_NS, request)
    rms_before, peak_before = error_stats(before)
    rms_bound = max(RMS_BOUND, 2 * rms_before)
    max_bound = max(MAX_BOUND, 2 * peak_before)

    time.sleep(0.6)  # 50 samples and more
    settled = now_ns()
    system.caught_up(settled)
    cleared = first_clean_sample(system, sensor, clear)
    recovered = first_mode(fusion_modes(system, clear, settled), clear, {'both'})
    recover_samples = fusion_samples(system, cleared, recovered) if recovered and cleared \
        else None
    recover_plant = samples_between(system, cleared, recovered) if recovered and cleared \
        else None
    ok_report = system.diagnostics.wait(
        FUSION, recovered or clear, lambda e: e[2] == DiagnosticStatus.OK
        and e[4].get('sensor_1_healthy') == e[4].get('sensor_2_healthy') == 'True',
        2 * DIAGNOSTICS_PERIOD_S + 1)
    lost = probe_missed(system, request, settled) + (
        system.diagnostics.dropped_total() - dropped_before)
    alive = all(system.alive().values())
    error_report = system.diagnostics.first(FUSION, request, is_level(DiagnosticStatus.ERROR))
    misblamed = (detected is None and error_report is not None
                 and 'both off prediction' in error_report[3] and error_report[0] < clear)
    # The healthy sensor blamed: the fusion used the faulty one alone.
    wrong = first_mode(modes, request, {f'only_{sensor}'}) if detected is None else None
    wrong_report = system.diagnostics.first(
        FUSION, request, lambda e: e[3].startswith(f'rho_{healthy} disagrees'))
    # A lag shows as fast as the joint moves: when its reading first is 0.02 rad off.
    visible = first_visibly_off(system, sensor, onset) if mode == 'lag' and onset else None
    print(f'\n{mode} on rho_{sensor} ({when}): detected at fused sample #{detect_samples} '
          f'from the first faulty reading ({detect_plant} plant samples, '
          f'{since(detected, onset)}; {since(detected, request)} after the request); on '
          f'rho_{healthy} alone: RMS {1e3 * rms:.2f} mrad, max {1e3 * peak:.2f} mrad ({stalls} '
          f'stalls excluded, {len(errors)} samples kept); both sensors again at fused sample '
          f'#{recover_samples} after clearing ({recover_plant} plant samples, '
          f'{since(recovered, clear)} after the request)'
          + (f'; 0.02 rad off {since(visible, onset)} after the first faulty reading'
             if mode == 'lag' else '')
          + (f'; fusion ERROR instead: "{error_report[3]}"' if misblamed else '')
          + (f'; fusion blamed rho_{healthy}: "{wrong_report[3] if wrong_report else ""}"'
             if wrong else ''))
    TABLE.add(f'sensor {sensor} {mode}' + (f' {magnitude:g}' if magnitude else '')
              + ('' if when == 'moving' else f' ({when})'),
              alive and detected is not None and recovered is not None and rms <= rms_bound,
              None, ms(recovered - clear) if recovered else 'never', lost,
              'fusion ERROR, healthy sensor blamed too; loop safe, joint held' if misblamed
              else f'healthy rho_{healthy} blamed, joint follows the faulty sensor' if wrong
              else f'detected in {detect_samples} samples; RMS {1e3 * rms:.1f} mrad on one sensor')

    assert alive, system.alive()
    assert onset is not None, 'no faulty reading seen: the fault was not injected'
    assert not misblamed, f'fusion ERROR instead of using rho_{healthy}: "{error_report[3]}"'
    assert not wrong, (f'the fusion blamed the healthy rho_{healthy} for the {mode} of '
                       f'rho_{sensor}: "{wrong_report[3] if wrong_report else ""}"')
    assert detected is not None, f'fusion never switched to rho_{healthy} alone' + (
        f' (the lagging reading was 0.02 rad off {since(visible, onset)} after the first '
        'faulty one)' if mode == 'lag' else '')
    if visible is not None:  # a lag: counted from the first reading 0.02 rad off (measured)
        detect_bound = fusion_samples(system, onset, visible) + DETECT_SAMPLES + 3
    assert detect_samples <= detect_bound, (detect_samples, detect_bound)
    assert set(after) <= {f'only_{healthy}', '?'}, 'fusion went back to the faulty sensor'
    if hold >= 2 * DIAGNOSTICS_PERIOD_S:  # a shorter fault may fall between two 1 Hz reports
        assert report is not None, [e[3] for e in system.diagnostics.history
                                    if e[1] == FUSION][-3:]
    if len(errors) >= MIN_CLEAN:  # else the machine stalled through the window: no verdict
        assert rms <= rms_bound, f'RMS {1e3 * rms:.2f} mrad (before: {1e3 * rms_before:.2f})'
        assert peak <= max_bound, f'max {1e3 * peak:.2f} mrad (before: {1e3 * peak_before:.2f})'
    assert recovered is not None, 'fusion never trusted the cleared sensor again'
    assert cleared is not None, 'the cleared sensor never read its true length again'
    # Hysteresis: exactly recover_samples agreeing samples, counted by the fusion itself from
    # the first reading back on its true length, or earlier where the faulty readings just
    # before it already agreed (one sample of margin for the fusion comparing with the healthy
    # sensor, not the truth).
    early = agreeing_before(system, sensor, cleared) + 1 if cleared else 0
    assert RECOVER_SAMPLES - early <= recover_samples <= RECOVER_SAMPLES, recover_samples
    assert ok_report is not None
    assert lost == 0
    assert finite_everywhere(in_window(system['joint'], request))


def test_both_sensors_faulty_fusion_error_loop_safe_and_back(system, baseline):
    truth = system['truth']
    wait_tracking(system)
    dropped_before = system.diagnostics.dropped_total()
    # At the sine's turning point (the torque is largest there and the joint is at rest when
    # the valves are centred).
    assert wait_until(lambda: abs(truth[-1].velocity[0]) < 0.05
                      and truth[-1].position[0] > 0.9, 5, 0.002)
    both = {**fault_values('sensor', 1, 'dropout'), **fault_values('sensor', 2, 'dropout')}
    request, reply = system.set('hydraulic_plant', both)
    try:
        # The fusion's ERROR naming both sensors (a stall of the machine can make a report
        # in between say that its input is stale, which is also an ERROR).
        expected = {'sensor_fusion': lambda e: 'rho_1' in e[3] and 'rho_2' in e[3],
                    'joint_controller': lambda e: 'joint/state' in e[3],
                    'force_allocator': lambda e: True}
        errors_seen = {name: system.diagnostics.wait(
            f'/{name}', request,
            lambda e, name=name: e[2] == DiagnosticStatus.ERROR and expected[name](e),
            2 * DIAGNOSTICS_PERIOD_S + 1)
            for name in expected}
        time.sleep(max(0.0, (request + 1.5e9 - now_ns()) * 1e-9))
        end = now_ns()
        system.caught_up(end)
    finally:
        clear, _ = system.set('hydraulic_plant', {**fault_values('sensor', 1, 'none'),
                                                  **fault_values('sensor', 2, 'none')})
    onset = min(first_faulty_sample(system, 1, request) or math.inf,
                first_faulty_sample(system, 2, request) or math.inf)
    published = [stamp(msg) for msg in in_window(system['joint'], onset, end)]
    safe = held_from(system, onset, end)
    held = hold_figures(system, onset, safe, end)
    plant_report = system.diagnostics.latest.get(PLANT)

    time.sleep(3.0)
    settled = now_ns()
    system.caught_up(settled)
    resumed = min((stamp(msg) for msg in in_window(system['joint'], clear, settled)),
                  default=None)
    errors, _ = clean_errors(system, tracking_errors(system, clear, settled), clear, settled)
    back_bound = max(2.0 * baseline['max'], 10e-3)
    back = back_within(errors, clear, back_bound)
    kick = max_torque(system, clear, settled)
    lost = probe_missed(system, request, settled) + (
        system.diagnostics.dropped_total() - dropped_before)
    alive = all(system.alive().values())
    print(f'\nboth sensors dropout: valves centred {since(safe, onset)} '
          f'after the first NaN sample; plant reports {LEVELS.get(plant_report[2])} '
          f'"{plant_report[3]}"; joint/state back {since(resumed, clear)} after clearing, '
          f'tracking within {1e3 * back_bound:.1f} mrad after {since(back, clear)}, peak torque '
          f'{kick:.2f} N m; {hold_note(held)}')
    TABLE.add('both sensors dropout', alive and safe is not None and back is not None,
              ms(safe - onset) if safe else 'never', ms(back - clear) if back else 'never',
              lost, "fusion, controller, allocator ERROR; valves centred on the allocator's "
              f'safe output: {hold_note(held)}')

    assert alive, system.alive()
    assert published == [], f'{len(published)} joint/state published with both sensors NaN'
    assert all(errors_seen.values()), {k: v is not None for k, v in errors_seen.items()}
    assert 'rho_1' in errors_seen['sensor_fusion'][3] and 'rho_2' in \
        errors_seen['sensor_fusion'][3]
    assert 'joint/state' in errors_seen['joint_controller'][3]
    assert safe is not None, 'the plant never centred its valves'
    # Controller watchdog (input_timeout) + its 10 ms check + the allocator's and plant's
    # reaction (the plant holds from the next period it simulates): one more period each.
    # A stall of the machine (seen as a gap in the plant's samples) delays all of it.
    plant = plant_stamps(system, onset - 10_000_000, safe)
    stall = max((b - a for a, b in zip(plant, plant[1:])), default=0)
    assert safe - onset <= INPUT_TIMEOUT_NS + 3 * WATCHDOG_PERIOD_NS + 10_000_000 + max(
        0, stall - 4_000_000), (ms(safe - onset), ms(stall))
    # Lost at a turning point (at rest): held where it was, within the oil column's swing.
    assert held['swing'] <= swing_bound(held), held
    assert resumed is not None and resumed - clear < 1_000_000_000
    assert back is not None, 'tracking never came back'
    assert kick < 40.0, f'{kick:.1f} N m after resuming'
    assert lost == 0
    assert wait_until(lambda: system.diagnostics.all_ok(), 3 * DIAGNOSTICS_PERIOD_S), {
        name: system.diagnostics.latest[f'/{name}'][3] for name in NODES}


def test_plant_refuses_or_survives_a_lag_fault_with_no_time_constant(tmp_path):
    from rclpy.parameter import Parameter

    lone = System(tmp_path, next_domain_id(), nodes=('hydraulic_plant',))
    try:
        plant = lone.nodes['hydraulic_plant']
        client = lone.probe.parameter_client('hydraulic_plant')
        future = client.set_parameters([Parameter('fault.sensor_1.mode', value='lag')])
        assert wait_until(lambda: future.done() or plant.poll() is not None, 10)
        time.sleep(0.5)
        assert plant.poll() is None, lone.processes.log(plant)[-400:]
        result, = future.result().results
        assert not result.successful and 'magnitude' in result.reason, result
    finally:
        lone.close()
