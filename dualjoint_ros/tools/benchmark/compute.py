"""
The per-sample compute of the loop's handlers, timed in this process (no DDS in between).

``measure_compute`` drives the five nodes of the system as an in-process closed loop, calling
the fusion's, controller's and allocator's subscription handlers directly with the messages the
previous stage published, and times each, the plant's simulation of a period and its tick, and
the relay ring's relays on the same messages (the floor of receiving and publishing one
message in rclpy).
"""

import time

import rclpy
from rclpy.context import Context
from rclpy.parameter import Parameter

from dualjoint_ros.core.metrics import percentile
from dualjoint_ros.nodes.force_allocator import ForceAllocatorNode
from dualjoint_ros.nodes.hydraulic_plant import HydraulicPlantNode
from dualjoint_ros.nodes.joint_controller import JointControllerNode
from dualjoint_ros.nodes.reference_generator import ReferenceGeneratorNode
from dualjoint_ros.nodes.sensor_fusion import SensorFusionNode
from dualjoint_ros.tools.benchmark.figures import BenchmarkError
from dualjoint_ros.tools.relay_ring import RingRelay1, RingRelay2, RingRelay3
from msg_adapters import (
    force_command_from_msg,
    reference_to_msg,
)

__all__ = ['COMPUTE_RELAY', 'COMPUTE_ROWS', 'measure_compute']

COMPUTE_ROWS = (
    ('fusion_us', 'sensor_fusion on_actuators'),
    ('controller_us', 'joint_controller on_state'),
    ('allocator_us', 'force_allocator on_actuators + on_effort'),
    ('sum_us', 'sum (fusion + controller + allocator)'),
    ('controller_on_reference_us', 'joint_controller on_reference (once per reference msg)'),
    ('plant_simulate_us', "hydraulic_plant: simulate one period (on the answer's arrival)"),
    ('plant_tick_us', 'hydraulic_plant tick: build + publish the sample (truth unsubscribed)'),
)
COMPUTE_INPUT_TIMEOUT = 10.0  # s
COMPUTE_RELAY = {'fusion_us': 'relay_1_us', 'controller_us': 'relay_2_us',
                 'allocator_us': 'relay_3_us', 'sum_us': 'relay_sum_us'}


def _stats(samples_ns):
    """Return median, p99 and mean of durations in ns, in microseconds."""
    return {'median': percentile(samples_ns, 50) * 1e-3, 'p99': percentile(samples_ns, 99) * 1e-3,
            'mean': sum(samples_ns) / len(samples_ns) * 1e-3}


def _capture(publisher):
    """Make publisher keep what it publishes (in box[0]), still publishing it."""
    box = [None]
    real = publisher.publish

    def publish(msg):
        real(msg)
        box[0] = msg
    publisher.publish = publish
    return box


def measure_compute(iterations, rate_hz, domain_id, warmup=500, profile='sine',
                    clock=time.perf_counter_ns):
    """
    Time the per-sample handlers of fusion, controller and allocator, called directly.

    The five node objects are built in a private context (nothing else on its domain) and
    driven in an in-process closed loop: the plant core advances one period with the last force
    command, its sample goes to SensorFusionNode.on_actuators, the joint/state published goes to
    JointControllerNode.on_state, the sample and the effort command to ForceAllocatorNode
    (on_actuators: its actuator health check; on_effort), whose force command closes the loop;
    the reference comes from ReferenceGeneratorNode at its own rate.  The ring's relays are
    timed on the same messages.  Returns median/p99/mean in microseconds of each handler and of
    their sum.  ``clock``: the ns clock read around each part; ``time.thread_time_ns`` times
    the CPU this thread used, which on a loaded machine leaves out the time it was preempted.
    """
    context = Context()
    rclpy.init(context=context, domain_id=domain_id)
    period = 1.0 / rate_hz
    nodes = []
    try:
        def build(node_class, **params):
            node = node_class(context=context, parameter_overrides=[
                Parameter(name, value=value) for name, value in params.items()])
            nodes.append(node)
            return node

        plant = build(HydraulicPlantNode, rate_hz=float(rate_hz))
        # A long input timeout: a stall of the machine must not send a node to its safe
        # output mid-timing (the timeout is a comparison; it costs the same either way).
        fusion = build(SensorFusionNode, input_timeout=COMPUTE_INPUT_TIMEOUT)
        controller = build(JointControllerNode, input_timeout=COMPUTE_INPUT_TIMEOUT)
        allocator = build(ForceAllocatorNode, input_timeout=COMPUTE_INPUT_TIMEOUT)
        reference = build(ReferenceGeneratorNode, profile=profile, preview_step=period)
        relays = [build(cls) for cls in (RingRelay1, RingRelay2, RingRelay3)]
        joint_state, effort, force = (_capture(node.publisher)
                                      for node in (fusion, controller, allocator))
        actuators = _capture(plant.state_publisher)
        reference_every = max(1, int(round(rate_hz / reference.params['rate_hz'])))
        keys = ('fusion_us', 'controller_us', 'allocator_us', 'sum_us',
                'controller_on_reference_us', 'plant_simulate_us', 'plant_tick_us',
                'relay_1_us', 'relay_2_us',
                'relay_3_us', 'relay_sum_us')
        times = {key: [] for key in keys}
        stamp = plant.now_ns()
        period_ns = int(round(period * 1e9))
        command = (0.0, 0.0)
        core = plant.plant
        for index in range(warmup + iterations):
            keep = index >= warmup
            stamp += period_ns
            if index % reference_every == 0:
                msg = reference_to_msg(reference.preview(stamp))
                t_0 = clock()
                controller.on_reference(msg)
                if keep:
                    times['controller_on_reference_us'].append(clock() - t_0)
            t_s = clock()
            core.advance(command[0], command[1], period)
            t_0 = clock()
            plant.publish_sample(stamp)
            t_1 = clock()
            sample = actuators[0]
            fusion.on_actuators(sample)
            t_2 = clock()
            controller.on_state(joint_state[0])
            t_3 = clock()
            allocator.on_actuators(sample)
            allocator.on_effort(effort[0])
            t_5 = clock()
            relays[0].on_message(sample)
            t_6 = clock()
            relays[1].on_message(joint_state[0])
            t_7 = clock()
            relays[2].on_message(effort[0])
            t_8 = clock()
            received = force_command_from_msg(force[0])
            command = (received.force_1, received.force_2)
            if keep:
                for key, value in (
                        ('plant_simulate_us', t_0 - t_s), ('plant_tick_us', t_1 - t_0),
                        ('fusion_us', t_2 - t_1),
                        ('controller_us', t_3 - t_2),
                        ('allocator_us', t_5 - t_3), ('sum_us', t_5 - t_1),
                        ('relay_1_us', t_6 - t_5), ('relay_2_us', t_7 - t_6),
                        ('relay_3_us', t_8 - t_7), ('relay_sum_us', t_8 - t_5)):
                    times[key].append(value)
        total = warmup + iterations
        for node in (fusion, controller, allocator):
            if node.cycles != total:
                raise BenchmarkError(
                    f'{node.get_name()} left its normal path ({node.cycles} of {total} samples '
                    'computed): the compute figures would time a safe-output path')
        result = {key: _stats(values) for key, values in times.items()}
        result.update(iterations=iterations, rate_hz=rate_hz, profile=profile,
                      field_checks=bool(getattr(joint_state[0], '_check_fields', False)),
                      final_angle_rad=core.gamma)
        return result
    finally:
        for node in nodes:
            node.destroy_node()
        rclpy.try_shutdown(context=context)
