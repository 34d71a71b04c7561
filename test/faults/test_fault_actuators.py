"""
Actuator faults injected live into the running system (issue 6).

One system tracks the sine of 0.2 rad at 0.5 Hz about 0.785 rad for the module.  Each fault
(force collapsing to zero, force stuck, reaching 30 % of its command) is injected through the
plant's live fault.actuator_N parameters at a turning point of the sine, where the forces are
largest (a stuck actuator then holds a large force).  The allocator detects it from the
measured force against what its command should give (25 N + 30 %, 25 consecutive samples) and
sends all the torque to the other actuator: every force command after the detection carries
exactly 0 N for the failed one.  What is measured: detection time and the allocator's answers
until it, tracking on one actuator over one period of the sine, that the failure stays
latched after the fault is removed, and recovery through ~/clear_actuator_faults.
"""

import time

from diagnostic_msgs.msg import DiagnosticStatus
from fault_analysis import (
    back_within,
    clean_errors,
    error_stats,
    finite_everywhere,
    in_window,
    latched_failures,
    ms,
    plant_stamps,
    probe_missed,
    since,
    TABLE,
    tracking_errors,
    wait_tracking,
)
from fault_support import DIAGNOSTICS_PERIOD_S, fault_values, GEOMETRY, now_ns, sine_system, stamp
import pytest
from ros_helpers import wait_until

pytestmark = pytest.mark.ros

ALLOCATOR = '/force_allocator'
CLEAR_SERVICE = '/force_allocator/clear_actuator_faults'
DETECT_SAMPLES = 25  # fault.detect_samples of the allocator (config/dualjoint.yaml)
PERIOD_NS = 2_000_000_000  # one period of the sine
# A zero or fractional actuator misses by (1 - fraction) of its expected force, which must
# exceed 25 N + 30 % of it: |expected| > 36 N (zero) or 62 N (fraction 0.3).  The sine asks
# for its largest forces at its turning points, once per half period, and the controller
# raises its command while the joint lags behind: one period is the bound.
DETECT_BOUND_NS = PERIOD_NS
# Tracking on one actuator over one period from 0.5 s after the re-allocation, outside machine
# stalls: the same bounds as on one sensor (test_fault_sensors.py), 7.5 % and 25 % of the
# amplitude.  The healthy actuator alone gives the full torque (f = tau / j); a stuck actuator
# keeps pushing its frozen force, a constant disturbance that the PID's integral takes out.
# A stuck actuator adds |j F_stuck| / K_p on top (K_p = 3 I p^2 = 53 N m/rad, the PID's
# stiffness), the error it leaves whenever a watchdog trip (a stall > 50 ms of the loaded
# machine) resets the integral that had taken it over.
RMS_BOUND = 15e-3
MAX_BOUND = 50e-3
KP = 3 * 0.71 * 5.0 ** 2  # N m/rad: PID of config/dualjoint.yaml (I_hat 0.71, pole 5 rad/s)

# The re-allocation transient, excluded from the tracking window: before the detection the
# loop ran on a weak actuator (its integral made up for it), and a stuck actuator keeps
# pushing its frozen force, a constant disturbance the integral takes over in about 1 s
# (triple pole at 5 rad/s).
SETTLE_NS = 1_000_000_000
# The fraction fault runs with fault.force_tolerance 10 N instead of 25 N: the sine asks for
# 30-55 N per actuator at its turning points, below the 62.5 N from which an actuator at 30 %
# misses by more than 25 N + 30 % (seen: detected after 2.6 s, 3.3 s, or not within 4 s).
# With 10 N it is seen from 25 N of expected force; the test first checks that 10 N gives no
# false detection on the healthy loop.
TOLERANCE = 10.0  # N

# actuator, mode, magnitude, allocator fault.force_tolerance (N, None: the default 25 N)
ACTUATOR_FAULTS = [(1, 'zero', 0.0, None), (2, 'stuck', 0.0, None),
                   (1, 'fraction', 0.3, TOLERANCE)]


@pytest.fixture(scope='module')
def system(tmp_path_factory):
    with sine_system(tmp_path_factory.mktemp('actuator_faults'),
                     ('truth', 'actuators', 'force', 'reference')) as running:
        yield running


def failed_report(actuator):
    """Return a predicate: an allocator WARN naming actuator as failed, with its reason."""
    def check(entry):
        _, _, level, message, values = entry
        return (level == DiagnosticStatus.WARN
                and message == f'actuator_{actuator} failed: all torque on the other actuator'
                and values.get('failed_actuators') == f'actuator_{actuator}'
                and values.get(f'fault_{actuator}', '').startswith(
                    f'actuator_{actuator} measured'))
    return check


@pytest.mark.parametrize('actuator, mode, magnitude, tolerance', ACTUATOR_FAULTS,
                         ids=[f'{case[1]}_{case[0]}' for case in ACTUATOR_FAULTS])
def test_actuator_fault_detected_reallocated_tracked_and_cleared(
        system, actuator, mode, magnitude, tolerance):
    failed, healthy = actuator - 1, 2 - actuator
    truth = system['truth']
    wait_tracking(system)
    dropped_before = system.diagnostics.dropped_total()
    if tolerance:
        start, _ = system.set('force_allocator', {'fault.force_tolerance': tolerance})
        time.sleep(2 * PERIOD_NS * 1e-9)
        healthy_loop = in_window(system['force'], start)
        assert healthy_loop and all(msg.effort[0] != 0.0 and msg.effort[1] != 0.0
                                    for msg in healthy_loop), \
            f'false actuator failure with fault.force_tolerance {tolerance} N'
    assert wait_until(lambda: abs(truth[-1].velocity[0]) < 0.05, 5, 0.002)
    request, reply = system.set('hydraulic_plant',
                                fault_values('actuator', actuator, mode, magnitude))
    try:
        report = system.diagnostics.wait(ALLOCATOR, reply, failed_report(actuator),
                                         DETECT_BOUND_NS * 1e-9 + 2 * DIAGNOSTICS_PERIOD_S)
        commands = in_window(system['force'], request)
        detected = next((stamp(msg) for msg in commands
                         if msg.effort[failed] == 0.0 and msg.effort[healthy] != 0.0), None)
        time.sleep(max(0.0, ((detected or request) + SETTLE_NS + PERIOD_NS - now_ns()) * 1e-9))
    finally:
        removed, _ = system.set('hydraulic_plant', fault_values('actuator', actuator, 'none'))
    time.sleep(0.3)  # the failure is latched: the allocator keeps the actuator out
    latched_end = now_ns()
    system.caught_up(latched_end)
    cleared, response = system.trigger(CLEAR_SERVICE)
    if tolerance:
        system.set('force_allocator', {'fault.force_tolerance': 25.0})
    ok_report = system.diagnostics.wait(ALLOCATOR, cleared, lambda e: e[2] == DiagnosticStatus.OK,
                                        2 * DIAGNOSTICS_PERIOD_S + 1)
    time.sleep(1.5)
    settled = now_ns()
    system.caught_up(settled)

    samples_to_detection = len(plant_stamps(system, request, detected)) if detected else 0
    # Answers stamped well before the clear request (an answer to an older sample can be
    # computed after the service call on a loaded machine).
    after = in_window(system['force'], detected or latched_end, cleared - 100_000_000)
    kept_out = all(msg.effort[failed] == 0.0 for msg in after)
    latched = latched_failures(system, (detected or request) + 1, cleared - 100_000_000)
    allocator_said = [e[3] + ' ' + str({k: v for k, v in e[4].items() if k.startswith('fault_')})
                      for e in system.diagnostics.history
                      if e[1] == ALLOCATOR and request < e[0] < cleared][-2:]
    window = ((detected or request) + SETTLE_NS, (detected or request) + SETTLE_NS + PERIOD_NS)
    errors, stalls = clean_errors(system, tracking_errors(system, *window), *window)
    rms, peak = error_stats(errors)
    transient = error_stats(tracking_errors(system, request, window[0]))[1]
    stuck_torque = 0.0
    if mode == 'stuck':  # the frozen force on joint/true_state: J^T f minus the healthy one
        measured = {stamp(msg): msg.effort[failed]
                    for msg in in_window(system['actuators'], *window)}
        arms = [abs(GEOMETRY.jacobian(msg.position[0])[failed]) * abs(measured[stamp(msg)])
                for msg in in_window(system['truth'], *window) if stamp(msg) in measured]
        stuck_torque = max(arms, default=0.0)
    rms_bound = RMS_BOUND + stuck_torque / KP
    peak_bound = MAX_BOUND + stuck_torque / KP
    both_again = next((stamp(msg) for msg in in_window(system['force'], cleared, settled)
                       if msg.effort[0] != 0.0 and msg.effort[1] != 0.0), None)
    after_clear = tracking_errors(system, cleared, settled)
    lost = probe_missed(system, request, settled) + (
        system.diagnostics.dropped_total() - dropped_before)
    alive = all(system.alive().values())
    detect_ms = ms(detected - request) if detected else None
    reason = report[4].get(f'fault_{actuator}') if report else None
    print(f'\nactuator_{actuator} {mode}: re-allocated {since(detected, request)} after the '
          f'request ({samples_to_detection} plant samples), reason "{reason}"; on actuator_'
          f'{healthy + 1} alone: RMS {1e3 * rms:.2f} mrad, max {1e3 * peak:.2f} mrad ({stalls} '
          f'stalls excluded; until then max {1e3 * transient:.1f} mrad; stuck torque '
          f'{stuck_torque:.2f} N m); both again '
          f'{since(both_again, cleared)} after the service call')
    TABLE.add(f'actuator {actuator} {mode}' + (f' {magnitude:g}' if magnitude else '')
              + (f' (tolerance {tolerance:g} N)' if tolerance else ''),
              alive and detected is not None and both_again is not None and rms <= rms_bound,
              None, ms(both_again - cleared) if both_again else 'never', lost,
              f're-allocated after {detect_ms:.0f} ms; RMS {1e3 * rms:.1f} mrad on one actuator'
              if detected else 'never re-allocated')

    assert alive, system.alive()
    assert detected is not None, 'the allocator never sent all the torque to the healthy actuator'
    assert detected - request <= DETECT_BOUND_NS, detect_ms
    # Not before the rule's 25 consecutive misses (the allocator sees every plant sample).
    assert samples_to_detection >= DETECT_SAMPLES, samples_to_detection
    assert report is not None, [e[3] for e in system.diagnostics.history if e[1] == ALLOCATOR][-3:]
    assert kept_out, 'the failed actuator was commanded again before the clear service'
    assert latched == [f'actuator_{actuator}'], (latched, allocator_said)
    assert len(after) > 100
    assert rms <= rms_bound, f'RMS {1e3 * rms:.2f} mrad > {1e3 * rms_bound:.2f}'
    assert peak <= peak_bound, f'max {1e3 * peak:.2f} mrad > {1e3 * peak_bound:.2f}'
    assert response.success and f'actuator_{actuator}' in response.message, response
    assert both_again is not None and both_again - cleared < 500_000_000, 'still one actuator'
    assert ok_report is not None and ok_report[3] == 'allocating (two_norm)', ok_report
    assert back_within(after_clear, cleared, MAX_BOUND, hold_ns=500_000_000) is not None
    assert lost == 0
    assert finite_everywhere(in_window(system['force'], request))
