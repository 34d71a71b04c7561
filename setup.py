"""Install dualjoint_ros as an ament_python package (executables in lib/dualjoint_ros)."""

from glob import glob

from setuptools import find_packages, setup

PACKAGE = 'dualjoint_ros'

EXECUTABLES = {
    'hydraulic_plant': 'dualjoint_ros.nodes.hydraulic_plant:main',
    'sensor_fusion': 'dualjoint_ros.nodes.sensor_fusion:main',
    'joint_controller': 'dualjoint_ros.nodes.joint_controller:main',
    'force_allocator': 'dualjoint_ros.nodes.force_allocator:main',
    'reference_generator': 'dualjoint_ros.nodes.reference_generator:main',
    'system': 'dualjoint_ros.nodes.system:main',
    'design_report': 'dualjoint_ros.tools.design_report:main',
    'monitor': 'dualjoint_ros.tools.monitor:main',
    'recorder': 'dualjoint_ros.tools.recorder:main',
    'loop_benchmark': 'dualjoint_ros.tools.loop_benchmark:main',
    'soak': 'dualjoint_ros.tools.soak:main',
    'relay_ring': 'dualjoint_ros.tools.relay_ring:main',
    'experiment': 'dualjoint_ros.tools.experiment:main',
    'send_trajectory': 'dualjoint_ros.tools.send_trajectory:main',
    'live_view': 'dualjoint_ros.live_view.node:main',
}

setup(
    name=PACKAGE,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'test.*']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + PACKAGE]),
        ('share/' + PACKAGE, ['package.xml']),
        ('share/' + PACKAGE + '/config',
         glob('config/*.yaml') + glob('config/*.json') + glob('config/*.xml')),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='dualjoint_ros developers',
    maintainer_email='dev@dualjoint.example',
    description='Robust control of a robot joint with hydraulic actuator redundancy.',
    license='Apache-2.0',
    tests_require=['pytest'],
    entry_points={
        'console_scripts': [f'{name} = {target}' for name, target in EXECUTABLES.items()],
    },
)
