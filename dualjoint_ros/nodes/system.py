"""
system: all five nodes in one process on one executor (the counterpart of a component container).

Same node names, topics and parameters as the separate executables, so ``--params-file``,
remapping and ``ros2 param`` address each node as before; only the transport between them
stays inside one process.  The separate-process layout (scripts/start_system.sh) is the default.
"""

from dualjoint_ros.nodes.force_allocator import ForceAllocatorNode
from dualjoint_ros.nodes.hydraulic_plant import HydraulicPlantNode
from dualjoint_ros.nodes.joint_controller import JointControllerNode
from dualjoint_ros.nodes.process import run
from dualjoint_ros.nodes.reference_generator import ReferenceGeneratorNode
from dualjoint_ros.nodes.sensor_fusion import SensorFusionNode

NODE_CLASSES = (HydraulicPlantNode, SensorFusionNode, JointControllerNode, ForceAllocatorNode,
                ReferenceGeneratorNode)


def main(args=None):
    """Run the composed system (ros2 run dualjoint_ros system)."""
    run(NODE_CLASSES, args)


if __name__ == '__main__':
    main()
