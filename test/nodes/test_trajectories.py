"""
Trajectories as a ROS user sends them, and a controller that holds: four nodes, no generator.

The plant, fusion, controller and allocator run as separate processes (real time); the tests
send one JointTrajectory with the send_trajectory executable, as from a shell, and watch the
true joint angle.  Bounds are what the loop promises on a loaded machine: a few milliradians
at rest, the controller's own RMS error report during a move.
"""

import signal
import subprocess
import time

from diagnostic_msgs.msg import DiagnosticStatus
import pytest
from ros_helpers import executable, next_domain_id, Probe, Processes, wait_until
from sensor_msgs.msg import JointState
from test_system import CONFIG, diagnostics_of, RECORD_QOS

from msg_adapters import joint_reading_from_msg, stamp_to_ns

pytestmark = pytest.mark.ros

LOOP = ('hydraulic_plant', 'sensor_fusion', 'joint_controller', 'force_allocator')
HELD_BAND = 3e-3  # rad: a held joint stays this close to its target
HELD_SAMPLES = 250  # the last 0.5 s of the plant's samples (500 Hz), by its own stamps
# s: a machine that takes the loop away leaves the plant on its last force for that long and
# pushes a held joint off (6.4 mrad seen in CI); the hold must bring it back within this.
HOLD_WAIT_S = 10.0


@pytest.fixture(scope='module')
def loop(tmp_path_factory):
    domain = next_domain_id()
    processes = Processes(domain, tmp_path_factory.mktemp('trajectories'))
    probe = Probe(domain)
    try:
        for name in LOOP:
            processes.start(name, '--params-file', CONFIG)
        diagnostics = diagnostics_of(probe)
        truth = probe.collect(JointState, 'joint/true_state', RECORD_QOS)
        assert wait_until(lambda: all(f'/{name}' in diagnostics for name in LOOP), 60)
        yield {'processes': processes, 'probe': probe, 'diagnostics': diagnostics,
               'truth': truth}
    finally:
        probe.close()
        processes.stop_all()


def send(loop, *waypoints, wait=15.0):
    """Run send_trajectory as a user would; return (exit code, stdout + stderr)."""
    result = subprocess.run(
        [executable('send_trajectory'), *waypoints, '--wait', str(wait)],
        env=loop['processes'].env, capture_output=True, text=True, timeout=wait + 30)
    return result.returncode, result.stdout + result.stderr


def angles_since(truth, start_ns):
    return [(stamp_to_ns(msg.header.stamp), joint_reading_from_msg(msg).gamma)
            for msg in list(truth) if stamp_to_ns(msg.header.stamp) >= start_ns]


def wait_held(loop, target, since_ns):
    """
    Wait until the last HELD_SAMPLES true angles since since_ns are within HELD_BAND of target.

    Returns '' when they are, else what was seen last (count, worst distance, last angles).
    """
    seen = {}

    def held():
        late = [gamma for _, gamma in angles_since(loop['truth'], since_ns)][-HELD_SAMPLES:]
        worst = max((abs(gamma - target) for gamma in late), default=float('nan'))
        seen.update(count=len(late), worst=worst, last=late[-5:])
        return len(late) == HELD_SAMPLES and worst < HELD_BAND
    if wait_until(held, HOLD_WAIT_S, 0.2):
        return ''
    return (f'not held within {1e3 * HELD_BAND:.0f} mrad of {target:.4f} rad for {HOLD_WAIT_S} s:'
            f' last {seen["count"]} samples up to {1e3 * seen["worst"]:.1f} mrad away, '
            f'ending {seen["last"]}; controller {controller(loop)}')


def controller(loop):
    return loop['diagnostics'].get('/joint_controller', (None, '', {}))


def test_with_no_reference_the_controller_holds_where_the_joint_is(loop):
    assert wait_until(lambda: 'no reference received' in controller(loop)[1], 20), \
        controller(loop)
    assert controller(loop)[0] == DiagnosticStatus.WARN
    problem = wait_held(loop, 0.785, time.time_ns())
    assert not problem, problem


def test_one_trajectory_message_is_tracked_and_held_at_its_end(loop):
    """Three waypoints over 2 s, positions only, stamp zero: as a planner sends them."""
    sent = time.time_ns()
    code, output = send(loop, '0.5:0.70', '1.0:0.65', '2.0:0.60')
    assert code == 0, output
    assert 'holding 0.6000 rad' in output, output
    values = controller(loop)[2]
    assert abs(float(values['trajectory_final_error_rad'])) < 0.01, values
    problem = wait_held(loop, 0.60, time.time_ns())
    assert not problem, problem
    moved = angles_since(loop['truth'], sent)
    assert min(gamma for _, gamma in moved) > 0.60 - 0.02  # no overshoot past the target


def test_a_refused_trajectory_changes_nothing(loop):
    before = int(controller(loop)[2].get('refused_trajectories', '0'))
    code, output = send(loop, '1.0:1.6', wait=5.0)
    assert code == 1 and 'outside' in output and 'both actuators carry load' in output, output
    assert wait_until(lambda: int(controller(loop)[2].get('refused_trajectories', '0'))
                      == before + 1, 5)
    problem = wait_held(loop, 0.60, time.time_ns())
    assert not problem, problem


def test_a_reference_cut_off_mid_move_is_held_not_coasted(loop):
    """
    The generator streams a sine (peak 0.63 rad/s) and is killed mid-move: the joint holds.

    Today's bound: the reference runs on for at most 50 ms (its extrapolation) and the joint
    then stops near it; before, the safe output let it coast 0.43 rad.
    """
    processes = loop['processes']
    generator = processes.start(
        'reference_generator', '--params-file', CONFIG, '-p', 'profile:=sine',
        '-p', 'offset:=0.6', '-p', 'amplitude:=0.2', '-p', 'frequency_hz:=0.5')
    assert wait_until(lambda: 'tracking' in controller(loop)[1], 20), controller(loop)
    time.sleep(2.25)  # about a crossing of the offset, where the sine is fastest
    processes.stop(generator, signal.SIGKILL)
    killed = time.time_ns()
    assert wait_until(lambda: 'the reference ended' in controller(loop)[1], 5), controller(loop)
    assert controller(loop)[0] == DiagnosticStatus.WARN
    held = float(controller(loop)[2]['held_angle_rad'])
    problem = wait_held(loop, held, killed)
    assert not problem, problem
    at_kill = angles_since(loop['truth'], killed)[0][1]
    assert abs(held - at_kill) < 0.06, (held, at_kill)
