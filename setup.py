"""ament_python package: `colcon build` on a ROS 2 install, or `pip install -e .` in a venv."""
from glob import glob

from setuptools import find_packages, setup

PACKAGE = 'multicam_drive'

# One console script per node (ros2 run multicam_drive <name>) plus the CLI.
NODES = {
    'indicator_fusion': 'drive_nodes.indicator_fusion:main',
    'drive_controller': 'drive_nodes.drive_controller:main',
    'camera_ingest': 'drive_nodes.camera_ingest:main',
    'perception': 'drive_nodes.perception:main',
    'route_command': 'drive_nodes.route_command:main',
    'sim_vehicle': 'drive_nodes.sim_vehicle:main',
    'demo_recorder': 'drive_nodes.demo_recorder:main',
    'e2e_policy': 'drive_nodes.e2e_policy:main',
}

setup(
    name=PACKAGE,
    version='0.1.0',
    packages=find_packages(include=[PACKAGE, PACKAGE + '.*', 'drive_nodes', 'drive_nodes.*',
                                    'msg_bridges', 'msg_bridges.*', 'models', 'models.*']),
    package_data={'models': ['weights/*.onnx', 'weights/*.json', 'weights/*.md']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + PACKAGE]),
        ('share/' + PACKAGE, ['package.xml']),
        ('share/' + PACKAGE + '/config', glob('config/*.yaml') + glob('config/*.xml')),
        ('share/' + PACKAGE + '/launch', glob('launch/*.launch.py')),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='multicam_drive maintainers',
    maintainer_email='maintainers@multicam-drive.invalid',
    description='Multi-camera perception navigation for ROS 2 Jazzy',
    license='Apache-2.0',
    tests_require=['pytest'],
    entry_points={
        'console_scripts': [f'{name} = {target}' for name, target in NODES.items()]
        + ['multicam-drive = multicam_drive.cli:main'],
    },
)
