"""
system: the loop's nodes in one process, one executor (the counterpart of a component container).

Same node names, topics and parameters as the separate executables, so ``--params-file``,
remapping and ``ros2 param`` address each node as before.  Between the nodes of the process,
messages go by intra-process delivery (intra_process), without DDS; every topic is still
published over DDS while a subscriber outside the process listens.  ``--nodes`` composes a
subset (the others run as their own processes, on hardware a driver in place of the plant):

    ros2 run dualjoint_ros system --ros-args --params-file config/dualjoint.yaml
    ros2 run dualjoint_ros system --nodes sensor_fusion joint_controller force_allocator
        reference_generator --ros-args --params-file config/dualjoint.yaml  (one line)

The separate-process layout (scripts/start_system.sh) is the default.
"""

import argparse
import sys

from rclpy.utilities import remove_ros_args

from dualjoint_ros.nodes.force_allocator import ForceAllocatorNode
from dualjoint_ros.nodes.hydraulic_plant import HydraulicPlantNode
from dualjoint_ros.nodes.joint_controller import JointControllerNode
from dualjoint_ros.nodes.process import run
from dualjoint_ros.nodes.reference_generator import ReferenceGeneratorNode
from dualjoint_ros.nodes.sensor_fusion import SensorFusionNode

NODE_CLASSES = (HydraulicPlantNode, SensorFusionNode, JointControllerNode, ForceAllocatorNode,
                ReferenceGeneratorNode)
NODE_NAMES = tuple(node_class.NODE_NAME for node_class in NODE_CLASSES)


def parse_nodes(argv):
    """Return the node classes --nodes names (all five by default); exit 2 on an unknown name."""
    parser = argparse.ArgumentParser(
        prog='system', description="The loop's nodes in one process, intra-process delivery.")
    parser.add_argument('--nodes', nargs='+', choices=NODE_NAMES, default=NODE_NAMES,
                        metavar='NAME', help=f'the nodes to compose: {", ".join(NODE_NAMES)}')
    chosen = parser.parse_args(argv).nodes
    return tuple(node_class for node_class in NODE_CLASSES if node_class.NODE_NAME in chosen)


def main(args=None):
    """Run the composed system (ros2 run dualjoint_ros system [--nodes NAME ...])."""
    argv = remove_ros_args(args=sys.argv if args is None else args)[1:]
    run(parse_nodes(argv), args, intra_process=True)


if __name__ == '__main__':
    main()
