"""ament_python package: `colcon build` on a ROS 2 install, or `pip install -e .` in a venv."""
from glob import glob

from setuptools import find_packages, setup

PACKAGE = 'multicam_drive'

# One console script per node (ros2 run multicam_drive <name>) plus the CLI.
NODES = {
    'indicator_fusion': 'multicam_drive.drive_nodes.indicator_fusion:main',
    'drive_controller': 'multicam_drive.drive_nodes.drive_controller:main',
    'camera_ingest': 'multicam_drive.drive_nodes.camera_ingest:main',
    'perception': 'multicam_drive.drive_nodes.perception:main',
    'route_command': 'multicam_drive.drive_nodes.route_command:main',
    'sim_vehicle': 'multicam_drive.drive_nodes.sim.sim_vehicle:main',
    'demo_recorder': 'multicam_drive.drive_nodes.sim.demo_recorder:main',
    'e2e_policy': 'multicam_drive.drive_nodes.e2e_policy:main',
    'live_view': 'multicam_drive.drive_nodes.live_view:main',
    'route_map_from_path': 'multicam_drive.drive_nodes.route_map_from_path:main',
    'rig_tf': 'multicam_drive.drive_nodes.rig_tf:main',
}

# drive_nodes/, msg_bridges/ and models/ keep their place at the top of the repository (the
# ament_python layout the package was designed with) but install under the one import root
# ``multicam_drive``: a user's site-packages never gets a package called ``models``.
TOP_LEVEL_FOLDERS = ('drive_nodes', 'msg_bridges', 'models')
PACKAGES = find_packages(include=[PACKAGE, PACKAGE + '.*']) + [
    f'{PACKAGE}.{pkg}' for d in TOP_LEVEL_FOLDERS
    for pkg in [d] + [f'{d}.{sub}' for sub in find_packages(where=d)]]

setup(
    name=PACKAGE,
    version='0.1.0',
    packages=PACKAGES,
    package_dir={'': '.', **{f'{PACKAGE}.{d}': d for d in TOP_LEVEL_FOLDERS}},
    # Shipped files go to share/multicam_drive (found through the ament index by
    # multicam_drive.share), never into site-packages; a source checkout reads them in place.
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + PACKAGE]),
        ('share/' + PACKAGE, ['package.xml']),
        ('share/' + PACKAGE + '/weights', sorted(
            glob('models/weights/*.onnx') + glob('models/weights/*.json')
            + glob('models/weights/*.md'))),
        ('share/' + PACKAGE + '/config', sorted(glob('config/*.yaml') + glob('config/*.xml'))),
        ('share/' + PACKAGE + '/launch', sorted(glob('launch/*.launch.py'))),
        ('share/' + PACKAGE + '/foxglove', ['docs/foxglove/layout.json']),
        ('share/' + PACKAGE + '/review', ['multicam_drive/review/review.html']),
    ] + ([('share/' + PACKAGE + '/rviz', sorted(glob('rviz/*.rviz')))] if glob('rviz/*.rviz')
         else []),
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='multicam_drive maintainers',
    maintainer_email='maintainers@multicam-drive.invalid',
    description='Multi-camera perception navigation for ROS 2 Jazzy',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [f'{name} = {target}' for name, target in NODES.items()]
        + ['multicam-drive = multicam_drive.tools.cli:main'],
    },
)
