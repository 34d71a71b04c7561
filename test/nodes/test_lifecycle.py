"""
Managed nodes: the lifecycle of every node, in-process and through its services.

In-process (direct calls, never spun): autostart:=false waits unconfigured with nothing but
diagnostics; a refused configuration stays unconfigured and says why; deactivation sends the
safe output at once (controller: zero torque, integral held; allocator: zero forces; plant:
valves centred); the controller's first command after activation is the one a freshly reset
controller gives for that sample (bumpless: the held integral does not come back as a kick).

Through the services from another process (lifecycle_msgs ChangeState, GetState,
GetAvailableTransitions, as `ros2 lifecycle` calls them): the five executables started with
autostart:=false are listed, configured, checked inactive (no loop output), activated (the
loop closes), deactivated (safe outputs, the samples stop, diagnostics say inactive); each
node in turn is killed with kill -9 while the others are inactive and restarted, and the loop
closes again;
cleanup and shutdown; and the composed runner's five nodes go up the same way.
"""

import math
import os
from pathlib import Path
import signal
import subprocess
import time

import pytest
from rclpy.lifecycle import TransitionCallbackReturn
from rclpy.parameter import Parameter
from ros_helpers import wait_until
from sensor_msgs.msg import JointState
from test_system import diagnostics_of
from trajectory_msgs.msg import JointTrajectory

from dualjoint_ros.core.control_law import JointController
from dualjoint_ros.core.signals import (
    EffortCommand,
    ForceCommand,
    JointReading,
    ReferencePoint,
    ReferencePreview,
)
from dualjoint_ros.nodes.force_allocator import ForceAllocatorNode
from dualjoint_ros.nodes.hydraulic_plant import HydraulicPlantNode
from dualjoint_ros.nodes.joint_controller import (
    _controller_settings,
    JointControllerNode,
    NOMINAL_PERIOD,
)
from dualjoint_ros.nodes.system import NODE_CLASSES
from dualjoint_ros.tools.lifecycle import down, LifecycleClient, up
from msg_adapters import (
    effort_from_msg,
    effort_to_msg,
    force_command_from_msg,
    is_safe_output,
    joint_reading_to_msg,
    reference_to_msg,
    stamp_to_ns,
)

pytestmark = pytest.mark.ros

NS = 1_000_000_000
ROOT = Path(__file__).resolve().parents[2]
NODES = ('hydraulic_plant', 'sensor_fusion', 'force_allocator', 'reference_generator',
         'joint_controller')


class Sent:
    """Stand in for a publisher's publish: keep every message."""

    def __init__(self, publisher):
        self.msgs = []
        publisher.publish = self.msgs.append


def _callback(node, topic):
    return next(s.callback for s in node.subscriptions if s.topic_name == topic)


def _status(node):
    sent = []
    node._diagnostics.publish = sent.append
    node._publish_diagnostics()
    status = sent[-1].status[0]
    return status.level, status.message, {kv.key: kv.value for kv in status.values}


# -- in-process ---------------------------------------------------------------------------

@pytest.mark.parametrize('node_class', NODE_CLASSES, ids=lambda c: c.NODE_NAME)
def test_autostart_false_waits_unconfigured_with_only_diagnostics(make_node, node_class):
    node = make_node(node_class, autostart=False)
    assert node.lifecycle_state == 'unconfigured' and not node.configured
    assert {p.topic_name for p in node.publishers} <= {
        '/diagnostics', '/rosout', '/parameter_events', f'/{node.get_name()}/transition_event'}
    assert not [s for s in node.subscriptions if s.topic_name != '/clock']
    level, message, values = _status(node)
    assert values['lifecycle_state'] == 'unconfigured' and message.startswith('unconfigured')
    assert node.trigger_configure() == TransitionCallbackReturn.SUCCESS
    assert node.lifecycle_state == 'inactive'
    assert _status(node)[2]['lifecycle_state'] == 'inactive'
    node.trigger_activate()
    assert node.lifecycle_state == 'active' and node.active
    node.trigger_deactivate()
    node.trigger_cleanup()
    assert node.lifecycle_state == 'unconfigured' and node._configured_entities == []
    assert not [s for s in node.subscriptions if s.topic_name != '/clock']
    node.trigger_configure()
    node.trigger_activate()
    assert node.lifecycle_state == 'active'  # configure again after cleanup
    node.trigger_shutdown()
    assert node.lifecycle_state == 'finalized'
    assert _status(node)[2]['lifecycle_state'] == 'finalized'  # diagnostics in every state


def test_a_refused_configuration_stays_unconfigured_and_says_why(make_node, tmp_path):
    bad = tmp_path / 'bad.yaml'
    bad.write_text('joint_controller:\n  ros__parameters:\n    controller_type: lqr\n'
                   '    autostart: false\n')
    node = make_node(JointControllerNode, cli_args=['--ros-args', '--params-file', str(bad)])
    assert node.lifecycle_state == 'unconfigured'
    node.trigger_configure()
    assert node.lifecycle_state == 'unconfigured' and 'controller_type' in node.refusal
    level, message, _ = _status(node)
    assert level == b'\x02' and 'controller_type' in message
    # fixed live while unconfigured (validated by building), then configure succeeds
    result, = node.set_parameters([Parameter('controller_type', value='pd')])
    assert result.successful, result.reason
    node.trigger_configure()
    assert node.lifecycle_state == 'inactive' and node.controller.controller_type == 'pd'


def _controller_sample(node, stamp, gamma=0.4, gamma_dot=0.3):
    node.now_ns = lambda: stamp
    _callback(node, '/joint/reference')(reference_to_msg(ReferencePreview(
        stamp, (0,), (ReferencePoint(0.5, 0.0, 0.0),))))
    _callback(node, '/joint/state')(joint_reading_to_msg(JointReading(gamma, gamma_dot, 0.0),
                                                         stamp))


def test_controller_deactivates_to_zero_torque_holds_the_integral_and_restarts_bumpless(
        make_node):
    node = make_node(JointControllerNode)
    sent = Sent(node.publisher)
    stamp = 10 * NS
    for _ in range(200):  # a persistent error winds the integral up
        stamp += 2_000_000
        _controller_sample(node, stamp)
    integral = node.controller.integral
    assert abs(integral) > 0.1
    before = len(sent.msgs)
    node.trigger_deactivate()
    safe = sent.msgs[before:]
    assert len(safe) == 1 and is_safe_output(safe[0]) and effort_from_msg(safe[0]).tau == 0.0
    stamp += 2_000_000
    _controller_sample(node, stamp)  # inactive: ignored, nothing sent
    assert len(sent.msgs) == before + 1 and node.controller.integral == integral
    assert float(_status(node)[2]['pid_integral_n_m']) == pytest.approx(integral, rel=1e-4)
    node.trigger_activate()
    stamp += 2_000_000
    _controller_sample(node, stamp, gamma=0.45, gamma_dot=-0.1)
    first = effort_from_msg(sent.msgs[-1])
    fresh = JointController(**_controller_settings(node.params), sample_period=NOMINAL_PERIOD)
    expected = fresh.step(0.5, 0.0, 0.0, 0.45, -0.1, NOMINAL_PERIOD, False).torque
    assert first.tau == pytest.approx(expected, abs=1e-12)
    assert abs(node.controller.integral) < 0.1 * abs(integral)  # the held one is not reused


def test_allocator_and_plant_deactivate_to_valves_centred_at_once(make_node):
    allocator = make_node(ForceAllocatorNode)
    sent = Sent(allocator.publisher)
    now = allocator.now_ns()
    _callback(allocator, '/joint/effort_command')(effort_to_msg(EffortCommand(5.0, 0.7), now))
    assert force_command_from_msg(sent.msgs[-1]).force_1 != 0.0
    allocator.trigger_deactivate()
    last = sent.msgs[-1]
    assert is_safe_output(last) and force_command_from_msg(last) == ForceCommand(0.0, 0.0)
    assert allocator.stage.sent == (0.0, 0.0)
    assert 'valves centred' in _status(allocator)[1]

    plant = make_node(HydraulicPlantNode)
    plant.command = (100.0, -50.0)
    plant.trigger_deactivate()
    assert plant.command == (0.0, 0.0)
    assert all(timer.is_canceled() for timer in plant._loop_timers)
    plant.trigger_activate()
    assert not any(timer.is_canceled() for timer in plant._loop_timers)


# -- through the lifecycle services, from another process -------------------------------

def _client(probe):
    return LifecycleClient(probe.node, spin=time.sleep, timeout=15.0)


def _state_in_diagnostics(diagnostics, state, names=NODES):
    return all(diagnostics.get(f'/{name}', (0, '', {}))[2].get('lifecycle_state') == state
               for name in names)


def test_every_node_goes_through_its_lifecycle_services(processes, probe):
    """Bring up, check, take down, kill -9 and restart the plant while the others wait."""
    started = {name: processes.start(name, '-p', 'autostart:=false') for name in NODES}
    client = _client(probe)
    diagnostics = diagnostics_of(probe)
    names = [f'/{name}' for name in NODES]
    states = client.wait_for_state(names, 'unconfigured', 30.0)
    assert set(states.values()) == {'unconfigured'}, states
    assert set(names) <= set(client.nodes())
    assert ('configure', 'configuring') in client.available_transitions('/joint_controller')
    samples = probe.collect(JointState, 'actuators/state')
    efforts = probe.collect(JointState, 'joint/effort_command')
    forces = probe.collect(JointState, 'actuators/force_command')
    references = probe.collect(JointTrajectory, 'joint/reference')

    for name in names:
        assert client.change_state(name, 'configure'), name
    assert set(client.wait_for_state(names, 'inactive', 5.0).values()) == {'inactive'}
    assert wait_until(lambda: _state_in_diagnostics(diagnostics, 'inactive'), 5.0), diagnostics
    time.sleep(0.5)
    assert (samples, efforts, forces, references) == ([], [], [], [])  # inactive: silent

    assert up(client, [], 5.0)  # (nothing to do)
    for name in names:
        assert client.change_state(name, 'activate'), name
    assert wait_until(lambda: len(efforts) > 200 and len(forces) > 200, 15.0), (
        len(samples), len(efforts), len(forces))
    assert wait_until(lambda: _state_in_diagnostics(diagnostics, 'active')
                      and all(diagnostics[f'/{n}'][0] == b'\x00' for n in NODES), 15.0), \
        diagnostics
    truth = probe.collect(JointState, 'joint/true_state')
    assert wait_until(lambda: len(truth) > 100, 5.0)
    assert abs(truth[-1].position[0] - 0.785) < 0.01, truth[-1].position[0]

    # deactivate the controller: within one sample a safe output, then nothing active
    count = len(efforts)
    started_ns = time.time_ns()
    assert client.change_state('/joint_controller', 'deactivate')

    def deactivation_safe_output():
        # The first safe output stamped after the request: a loop stalled on a loaded machine
        # may have sent a watchdog's safe output before it, then answered samples again.
        return next((stamp for stamp in (stamp_to_ns(m.header.stamp) for m in efforts[count:]
                                         if is_safe_output(m)) if stamp >= started_ns), None)
    assert wait_until(lambda: deactivation_safe_output() is not None, 1.0)
    safe_at = deactivation_safe_output()
    time.sleep(0.3)
    late = [stamp_to_ns(m.header.stamp) - safe_at for m in efforts[count:]
            if not is_safe_output(m) and stamp_to_ns(m.header.stamp) > safe_at]
    assert late == [], f'{len(late)} ordinary efforts stamped after the safe output, by {late} ns'
    print(f'controller deactivation to safe output: {(safe_at - started_ns) * 1e-6:.1f} ms')
    # the allocator follows the controller's safe output at once: zero forces
    assert wait_until(lambda: forces and is_safe_output(forces[-1])
                      and force_command_from_msg(forces[-1]) == ForceCommand(0.0, 0.0), 1.0)

    for name in names:
        if name != '/joint_controller':
            assert client.change_state(name, 'deactivate'), name
    time.sleep(0.3)
    count = len(samples)
    time.sleep(0.5)
    assert len(samples) == count  # an inactive plant sends no sample
    assert wait_until(lambda: _state_in_diagnostics(diagnostics, 'inactive'), 5.0)

    # kill -9 each node in turn while the others are inactive; restart and configure it
    for name in NODES:
        processes.stop(started[name], signal.SIGKILL)
        others = [f'/{other}' for other in NODES if other != name]
        assert set(client.wait_for_state(others, 'inactive', 5.0).values()) == {'inactive'}
        started[name] = processes.start(name, '-p', 'autostart:=false', label=f'{name}_2')
        assert client.wait_for_state([f'/{name}'], 'unconfigured', 30.0) == {
            f'/{name}': 'unconfigured'}, name
        assert client.change_state(f'/{name}', 'configure'), name
    count = len(efforts)
    for name in names:
        assert client.change_state(name, 'activate'), name
    assert wait_until(lambda: sum(not is_safe_output(m) for m in efforts[count:]) > 200, 15.0)
    tail = len(truth)
    assert wait_until(lambda: len(truth) > tail + 100, 5.0)
    assert abs(truth[-1].position[0] - 0.785) < 0.02, truth[-1].position[0]

    # take it down: deactivate in order, shut down; diagnostics go on, finalized
    assert down(client, names[::-1])
    assert set(client.wait_for_state(names, 'finalized', 5.0).values()) == {'finalized'}
    assert wait_until(lambda: _state_in_diagnostics(diagnostics, 'finalized'), 5.0)
    assert all(process.poll() is None for process in started.values())


def test_cleanup_returns_to_unconfigured_and_configure_again_works(processes, probe):
    """And a transition not available (configure when finalized) is refused, not fatal."""
    process = processes.start('force_allocator', '-p', 'autostart:=false')
    client = _client(probe)
    assert client.wait_for_state(['/force_allocator'], 'unconfigured', 30.0)
    for transition, state in (('configure', 'inactive'), ('cleanup', 'unconfigured'),
                              ('configure', 'inactive'), ('activate', 'active'),
                              ('deactivate', 'inactive'), ('cleanup', 'unconfigured'),
                              ('shutdown', 'finalized')):
        assert client.change_state('/force_allocator', transition), transition
        assert client.get_state('/force_allocator') == state, transition
    assert not client.change_state('/force_allocator', 'configure')  # finalized: no more
    assert client.get_state('/force_allocator') == 'finalized' and process.poll() is None


def test_autostart_closes_the_loop_with_no_step_and_the_runner_is_managed(processes, probe):
    """The composed runner: its five nodes are managed; autostart:=false waits, up closes."""
    processes.start('system', '-p', 'autostart:=false')
    client = _client(probe)
    names = [f'/{name}' for name in NODES]
    efforts = probe.collect(JointState, 'joint/effort_command')
    assert up(client, names, 30.0)
    assert wait_until(lambda: sum(not is_safe_output(m) for m in efforts) > 200, 15.0)
    assert all(math.isfinite(effort_from_msg(m).tau) for m in efforts[-50:])


def test_bring_up_and_take_down_scripts(tmp_path, domain_id, probe):
    """scripts/bring_up.sh closes the loop step by step; take_down.sh ends it safely."""
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain_id),
               ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    output = tmp_path / 'bring_up.out'
    efforts = probe.collect(JointState, 'joint/effort_command')
    with open(output, 'w') as out:
        script = subprocess.Popen(
            ['bash', str(ROOT / 'scripts' / 'bring_up.sh'), '--log-dir', str(tmp_path / 'logs')],
            env=env, start_new_session=True, stdout=out, stderr=subprocess.STDOUT)
    try:
        assert wait_until(lambda: 'every node active' in output.read_text(), 60), \
            output.read_text()
        assert wait_until(lambda: sum(not is_safe_output(m) for m in efforts) > 200, 15.0)
        down_ = subprocess.run(['bash', str(ROOT / 'scripts' / 'take_down.sh')], env=env,
                               capture_output=True, text=True, timeout=60)
        assert down_.returncode == 0, down_.stdout + down_.stderr
        assert down_.stdout.index('/joint_controller: deactivated') < down_.stdout.index(
            '/force_allocator: deactivated')
        assert is_safe_output(efforts[-1])
        client = _client(probe)
        names = [f'/{name}' for name in NODES]
        assert set(client.wait_for_state(names, 'finalized', 5.0).values()) == {'finalized'}
        pids = [int(line.split()[1])
                for line in (tmp_path / 'logs' / 'pids').read_text().splitlines()]
        script.send_signal(signal.SIGTERM)
        assert script.wait(30) == 0, output.read_text()
    finally:
        if script.poll() is None:
            os.killpg(script.pid, signal.SIGKILL)
    assert wait_until(lambda: not any(_alive(pid) for pid in pids), 5.0), output.read_text()


def _alive(pid):
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return Path(f'/proc/{pid}/stat').read_text().split()[2] != 'Z'
