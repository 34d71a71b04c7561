"""Tests of the in-process closed loop: timing, determinism, tracking, the nodes' numbers."""

import math

import pytest

from dualjoint_ros.core.allocation import AllocationError
from dualjoint_ros.core.closed_loop import (
    ClosedLoopError,
    ClosedLoopRun,
    simulate,
)
from dualjoint_ros.core.control_law import ControllerConfigError
from dualjoint_ros.core.hydraulics import ValveChamberForceLoop
from dualjoint_ros.core.metrics import MetricsError, tracking_summary
from dualjoint_ros.core.trajectory import DemoSequence, ReferenceProfile

# The lockstep ROS system (test/nodes/test_system.py: config/dualjoint.yaml + lockstep.yaml +
# profile sine, i.e. offset 0.785, amplitude 0.3 rad, 0.5 Hz, PID defaults, seed 1) gives
# joint/true_state equal to simulate()'s bit for bit (test_system checks it on every run).
# These values were recorded from simulate() with the plant's velocity-Verlet integration in
# 5e-4 s substeps and RK4 force loops: the RMS of gamma_des - gamma over 4-8 s of simulated
# time, 2.4810 mrad (2001 samples), and the true angles (rad) at three stamps (ns):
LOCKSTEP_SINE_RMS = 2.4810272136628403e-3
LOCKSTEP_SINE_GAMMA = {
    4_000_000_000: 0.7816944472329322,
    6_000_000_000: 0.7813544497043992,
    8_000_000_000: 0.7814613179475893,
}
# The same run with inertia_estimate 0.2 (the paper's underestimated inertia): 136.22 mrad.
LOCKSTEP_UNDERESTIMATED_RMS = 0.1362226075618389

SINE = ReferenceProfile('sine')  # 0.3 rad at 0.5 Hz about 0.785 rad, as the lockstep test
QUIET_PLANT = {'length_noise_std': 0.0, 'length_quantization': 0.0, 'velocity_noise_std': 0.0,
               'force_noise_std': 0.0}


@pytest.fixture(scope='module')
def lockstep_sine():
    return simulate(SINE, 8.0)


def _by_stamp(run):
    return {round(t * 1e9): i for i, t in enumerate(run.time)}


def test_runs_are_deterministic_and_the_seed_matters():
    first = simulate(SINE, 1.0, controller_type='hinf')
    second = simulate(SINE, 1.0, controller_type='hinf')
    assert first == second
    assert first.error == second.error and first.force_1 == second.force_1
    other = simulate(SINE, 1.0, controller_type='hinf', seed=2)
    assert other.error != first.error


def test_samples_are_on_the_stamp_grid_from_one_period():
    run = simulate(SINE, 0.1)
    assert len(run) == 50
    assert run.time == [k * 2_000_000 * 1e-9 for k in range(1, 51)]
    # The first period runs without a command: at rest with zero force (tanh friction is zero
    # at rest) the joint has not moved from the reference's start.
    assert run.gamma[0] == 0.785 and run.gamma_dot[0] == 0.0
    assert run.settings['initial_angle'] == 0.785


def test_the_command_of_sample_k_acts_from_sample_k_plus_1_on():
    """A reference that differs from t_m on changes the torque at t_m, the angle at t_m+1."""
    m = 100
    start = m * 2_000_000 * 1e-9
    base = simulate(ReferenceProfile('hold'), 0.4)
    moved = simulate(ReferenceProfile('step', amplitude=0.05, start_time=start), 0.4)
    stamps = _by_stamp(base)
    k = stamps[round(start * 1e9)]
    assert base.time[k] == moved.time[k] == start
    assert base.torque_command[:k] == moved.torque_command[:k]
    assert base.torque_command[k] != moved.torque_command[k]
    assert base.force_1[k] != moved.force_1[k]
    assert base.gamma[:k + 1] == moved.gamma[:k + 1]  # the plant has not seen it yet
    assert base.gamma[k + 1] != moved.gamma[k + 1]
    assert base.gamma_dot[k + 1] != moved.gamma_dot[k + 1]


def test_nominal_step_settles():
    step = ReferenceProfile('step', amplitude=0.1, start_time=0.5)
    run = simulate(step, 4.0)
    assert not run.diverged
    summary = run.summary(start_time=0.5, settle_band=0.002)
    # Triple pole at -5 rad/s: the 0.1 rad step settles into +-2 mrad in 1.66 s (measured);
    # at the end the error (measured 0.02 mrad, RMS 0.43 mrad over the last 0.5 s) is within
    # the sensor noise.
    assert summary['settling_time_s'] is not None
    assert summary['settling_time_s'] - 0.5 < 2.0
    assert abs(run.error[-1]) < 1e-3
    assert run.rms_error(3.5) < 1e-3
    assert summary['max_error_rad'] == pytest.approx(0.1, abs=2e-3)


def test_nominal_sine_tracks_with_small_error():
    run = simulate(ReferenceProfile('sine', amplitude=0.2), 4.0)
    assert not run.diverged
    # From rest on a sine that starts at full velocity: the start transient dominates the
    # first second (max error 30.6 mrad); from 1 s on the RMS is 2.98 mrad and from 2 s on
    # the error stays within 3.4 mrad (measured).
    assert run.rms_error(1.0) < 4e-3
    assert max(abs(e) for t, e in zip(run.time, run.error) if t >= 2.0) < 5e-3
    assert not any(run.torque_saturated) and not any(run.force_saturated)


def test_mirrors_the_lockstep_ros_system(lockstep_sine):
    """
    The band 2.4-2.7 mrad is what the lockstep ROS system gave for this sine (PID defaults).

    The simulation chains the same core objects in the same order with the same stamps and
    seed, so it reproduces that run sample for sample: the recorded angles agree exactly, and
    so does the RMS over 4-8 s (a difference would mean the nodes and simulate() diverged).
    """
    run = lockstep_sine
    rms = run.rms_error(4.0, 8.0)
    assert 2.4e-3 <= rms <= 2.7e-3
    assert rms == pytest.approx(LOCKSTEP_SINE_RMS, rel=1e-9)
    stamps = _by_stamp(run)
    for stamp, gamma in LOCKSTEP_SINE_GAMMA.items():
        assert run.gamma[stamps[stamp]] == gamma, stamp


def test_underestimated_inertia_tracks_much_worse(lockstep_sine):
    """PID with I = 0.71 and I_hat = 0.2: the paper's experiment; the loop gain is 0.28."""
    run = simulate(SINE, 8.0, inertia_estimate=0.2)
    assert not run.diverged
    nominal = lockstep_sine.rms_error(4.0, 8.0)
    worse = run.rms_error(4.0, 8.0)
    assert worse > 20.0 * nominal
    assert worse == pytest.approx(LOCKSTEP_UNDERESTIMATED_RMS, rel=1e-9)


def test_unstable_loop_is_flagged_not_raised():
    # A 0.5 Hz force loop puts a lag pole at 3.1 rad/s below the 15 rad/s crossover: the PID
    # loop is unstable and the joint runs into an end stop after about 2 s.  (Without the
    # controller's anti-windup on the applied torque, fault auto-detection declares the slow
    # actuators failed one after the other: from the second on, the valves are centred and
    # the joint is held, 0.06 rad from where it was at most, instead of running away.)
    slow = {'force_model': 'rate_limited', 'force_loop_options': {'bandwidth_hz': 0.5}}
    detected = simulate(SINE, 4.0, plant_options=slow, anti_windup_tolerance=1e4)
    assert [failure[1] for failure in detected.actuator_failures] == ['actuator_1', 'actuator_2']
    both_failed = detected.actuator_failures[1][0]
    held = [gamma for t, gamma in zip(detected.time, detected.gamma) if t >= both_failed]
    assert not detected.diverged and detected.end_time == pytest.approx(4.0)
    assert max(held) - min(held) < 0.1
    flagged = simulate(SINE, 4.0, plant_options=slow)
    assert flagged.diverged
    assert ('exceeded the bound 1 rad' in flagged.divergence_reason
            or 'end stops' in flagged.divergence_reason)
    run = simulate(SINE, 4.0, plant_options=slow, fault_auto_detect=False)
    assert run.diverged
    assert 'end stops' in run.divergence_reason
    assert len(run) < 2000 and run.end_time < 4.0
    lower, upper = -math.radians(10.0), math.pi / 2.0 + math.radians(10.0)
    assert not lower <= run.gamma[-1] <= upper
    assert all(math.isfinite(x) for x in run.gamma + run.error + run.force_1 + run.force_2)
    summary = run.summary()
    assert summary['diverged'] and summary['end_time_s'] == run.end_time
    assert math.isfinite(summary['rms_error_rad'])


def test_error_bound_stops_a_run():
    run = simulate(SINE, 4.0, inertia=7.1, error_bound=0.1)
    assert run.diverged and 'exceeded the bound 0.1 rad' in run.divergence_reason
    assert abs(run.error[-1]) > 0.1 and all(abs(e) <= 0.1 for e in run.error[:-1])


def test_lost_fusion_sends_no_command_and_never_raises():
    # Length noise of 5 cm puts most readings outside [k, k + 2 r]: the fusion cannot answer
    # those samples, no force is commanded (recorded as 0 N) and the plant centres its
    # valves for the next period, as its watchdog does (not a zero-force command).
    run = simulate(SINE, 0.2, plant_options={'length_noise_std': 0.05})
    assert run.fusion_errors > 0
    lost = [i for i, g in enumerate(run.gamma_measured) if g is None]
    assert len(lost) == run.fusion_errors
    assert all(run.force_1[i] == 0.0 == run.force_2[i] for i in lost)
    assert all(run.gamma_dot_measured[i] is None for i in lost)


def test_summary_is_tracking_summary_over_the_window():
    run = simulate(DemoSequence(), 2.0, controller_type='pd', plant_options=QUIET_PLANT)
    window = [i for i, t in enumerate(run.time) if 0.5 <= t <= 1.5]
    expected = tracking_summary([run.time[i] for i in window], [run.error[i] for i in window],
                                [run.force_1[i] for i in window],
                                [run.force_2[i] for i in window], 510.0)
    summary = run.summary(0.5, 1.5)
    for key, value in expected.items():
        assert summary[key] == value, key
    assert summary['samples'] == 501
    assert summary['torque_saturation_time_s'] == 0.0
    with pytest.raises(MetricsError):
        run.summary(5.0, 6.0)
    assert run.rms_error(5.0, 6.0) == 0.0


def test_torque_limit_shows_as_saturation_time_not_divergence():
    run = simulate(ReferenceProfile('sine', frequency_hz=2.0), 1.0, torque_limit=5.0)
    assert not run.diverged
    flagged = sum(run.torque_saturated)
    assert flagged > 0
    assert run.summary()['torque_saturation_time_s'] == pytest.approx(0.002 * flagged)
    assert max(abs(t) for t in run.torque_command) == 5.0


class DeadForceLoop:
    """A force loop that lost its pressure: it never makes any force."""

    force = 0.0

    def advance(self, force_command, piston_velocity, dt, centred):
        return 0.0  # no pressure: centred valves hold nothing either

    def reset(self):
        pass


def _first_loop_dead():
    loops = iter((DeadForceLoop(), ValveChamberForceLoop()))
    return {'force_loop_factory': lambda: next(loops)}


def test_dead_actuator_is_detected_and_the_other_takes_the_torque():
    run = simulate(SINE, 2.0, plant_options=_first_loop_dead())
    assert [failure[1] for failure in run.actuator_failures] == ['actuator_1']
    detected_at = run.actuator_failures[0][0]
    # The dead loop reads only sensor noise (0.5 N) against the ~100 N the command implies.
    # Misses count only after the monitor's 0.2 s settling from the start of the commands,
    # then 25 missing samples (50 ms) while the command implies more than 25 N + 30 %:
    # detected at 0.398 s (the command is below that until about 0.35 s).
    assert 0.2 + 0.05 <= detected_at <= 0.45
    assert run.actuator_failures[0][2].startswith('actuator_1 measured')
    after = [i for i, t in enumerate(run.time) if t >= detected_at]
    assert all(run.force_1[i] == 0.0 for i in after)
    assert any(abs(run.force_2[i]) > 10.0 for i in after)
    assert not run.diverged and run.rms_error(1.0) < 0.02
    blind = simulate(SINE, 2.0, plant_options=_first_loop_dead(), fault_auto_detect=False)
    assert blind.actuator_failures == [] and any(f != 0.0 for f in blind.force_1)


def test_declared_failed_actuator_gets_no_force():
    run = simulate(SINE, 2.0, failed_actuator='actuator_2')
    assert all(f == 0.0 for f in run.force_2) and any(f != 0.0 for f in run.force_1)
    assert run.actuator_failures == []
    assert not run.diverged and run.rms_error(1.0) < 0.01


def test_filtered_difference_velocity_also_tracks():
    run = simulate(ReferenceProfile('sine', amplitude=0.2), 3.0,
                   velocity_method='filtered_difference')
    assert not run.diverged and run.rms_error(1.0) < 6e-3  # measured 3.99 mrad


def test_mixsyn_runs_in_the_closed_loop_with_its_options():
    run = simulate(ReferenceProfile('sine', amplitude=0.2), 4.0, controller_type='mixsyn')
    assert not run.diverged and run.settings['controller_type'] == 'mixsyn'
    # Measured: RMS 5.86 mrad over the run, 1.78 mrad from 1 s on (PID 7.97 and 2.98).
    assert run.rms_error(1.0) < 3e-3
    assert not any(run.torque_saturated)
    other = simulate(ReferenceProfile('sine', amplitude=0.2), 1.0, controller_type='mixsyn',
                     mixsyn_options={'mixsyn_disturbance_weight': 0.01})
    assert other.error[:len(other.error)] != run.error[:len(other.error)]
    with pytest.raises(ControllerConfigError, match='designed loop is unstable'):
        simulate(SINE, 0.1, controller_type='mixsyn',
                 mixsyn_options={'mixsyn_inertia_ratio_min': 0.01})


@pytest.mark.parametrize('kwargs, error, match', [
    ({'duration': 0.0}, ClosedLoopError, 'duration must be > 0 s'),
    ({'period': -0.002}, ClosedLoopError, 'period must be > 0 s'),
    ({'error_bound': math.nan}, ClosedLoopError, 'error_bound'),
    ({'velocity_method': 'guess'}, ClosedLoopError, 'velocity_method must be one of'),
    ({'geometry': 'square'}, ClosedLoopError, 'geometry must be a Geometry'),
    ({'plant_options': {'inertia': 1.0}}, ClosedLoopError, 'plant_options must not set inertia'),
    ({'controller_type': 'lqr'}, ControllerConfigError, 'controller_type must be one of'),
    ({'mode': 'least_squares'}, AllocationError, 'mode must be one of'),
    ({'blend_weight': 2.0}, AllocationError, 'blend_weight must lie in'),
    ({'failed_actuator': 'both'}, ClosedLoopError, 'failed_actuator must be one of'),
    ({'fault_auto_detect': 1}, ClosedLoopError, 'fault_auto_detect must be True or False'),
])
def test_bad_settings_raise_typed_errors(kwargs, error, match):
    arguments = {'duration': 0.1, **kwargs}
    duration = arguments.pop('duration')
    with pytest.raises(error, match=match):
        simulate(SINE, duration, **arguments)


def test_reference_must_have_sample():
    with pytest.raises(ClosedLoopError, match='reference must have a sample'):
        simulate(0.785, 1.0)


def test_empty_run_has_zero_end_time():
    run = ClosedLoopRun(period=0.002, force_limit=510.0)
    assert len(run) == 0 and run.end_time == 0.0 and not run.diverged
