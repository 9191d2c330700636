"""The package as a ROS 2 workspace builds and runs it, and the dependencies it declares.

``colcon build`` (no symlink install) of the repository's tracked files into a temporary
workspace; then the installed nodes are started the way ``ros2 run`` starts them: the script in
``install/multicam_drive/lib/multicam_drive`` with the environment the install's
``local_setup.sh`` gives (PYTHONPATH, AMENT_PREFIX_PATH). The installed perception must load
the weights from ``install/.../share/multicam_drive/weights`` (found through the ament index),
never the source tree, and read its values from the installed ``config/robot.yaml`` given with
``--params-file``. package.xml must name a rosdep key for every third-party import.
"""
from __future__ import annotations

import ast
import os
import shutil
import subprocess
import sys
import time
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
SITE = f'lib/python{sys.version_info.major}.{sys.version_info.minor}/site-packages'
# a source folder -> the import root it installs under (setup.py's package_dir)
PACKAGE_FOLDERS = ('multicam_drive', 'drive_nodes', 'msg_bridges', 'models')

# third-party import -> its rosdep key (rosdistro rosdep/python.yaml, or the ROS package)
ROSDEP_KEYS = {
    'numpy': 'python3-numpy', 'cv2': 'python3-opencv', 'yaml': 'python3-yaml',
    'onnxruntime': 'python3-onnxruntime-pip', 'rosbags': 'python3-rosbags-pip',
    'ruamel': 'python3-ruamel.yaml', 'mujoco': 'python3-mujoco-pip', 'tqdm': 'python3-tqdm',
    'matplotlib': 'python3-matplotlib', 'imageio': 'python3-imageio',
}
ROS_PACKAGES = {'rclpy', 'rcl_interfaces', 'std_msgs', 'sensor_msgs', 'geometry_msgs',
                'nav_msgs', 'diagnostic_msgs', 'rosgraph_msgs', 'ament_index_python',
                'launch', 'launch_ros', 'tf2_ros'}
# imported by training / export / benchmarks only, which the tests run: test_depend
TEST_ONLY = {'torch': 'python3-torch'}
# imported, but rosdep has no key for them: pip packages, pinned in requirements.txt
PIP_ONLY = {'onnx': 'onnx', 'foxglove': 'foxglove-sdk',
            # the faster runtime where installed (models/runtime.py falls back to ONNX
            # Runtime without it) and --ray (tools/ray_pool.py)
            'openvino': 'openvino', 'ray': 'ray',
            # train-rl / evaluate-rl: the lane gym and TorchRL's PPO
            'gymnasium': 'gymnasium', 'torchrl': 'torchrl', 'tensordict': 'tensordict'}
# imported inside a try with a fallback (bags/player.py: rosidl_runtime_py where ROS has it)
OPTIONAL = {'rosidl_runtime_py'}


def _third_party_imports() -> dict[str, set[str]]:
    """Top-level third-party module -> the package files importing it (any nesting level)."""
    out: dict[str, set[str]] = {}
    files = [p for d in PACKAGE_FOLDERS for p in (ROOT / d).rglob('*.py')]
    files += sorted((ROOT / 'launch').glob('*.launch.py'))
    for path in files:
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and not node.level:
                names = [node.module or '']
            else:
                continue
            for name in names:
                top = name.split('.')[0]
                if top and top != 'multicam_drive' and top not in sys.stdlib_module_names \
                        and top != '__future__':
                    out.setdefault(top, set()).add(str(path.relative_to(ROOT)))
    return out


def _canonical(name: str) -> str:
    return name.strip().lower().replace('_', '-').replace('.', '-')


def test_package_xml_declares_a_rosdep_key_for_every_import():
    root = ET.parse(ROOT / 'package.xml').getroot()
    exec_deps = {e.text for e in root.iter('exec_depend')}
    test_deps = {e.text for e in root.iter('test_depend')}
    imports = _third_party_imports()
    pinned = {_canonical(line.split('==')[0]) for line in
              (ROOT / 'requirements.txt').read_text().splitlines() if '==' in line}
    assert {'numpy', 'cv2', 'rclpy', 'onnxruntime', 'mujoco'} <= set(imports)   # the scan works
    missing = []
    for mod, where in sorted(imports.items()):
        if mod in OPTIONAL:
            continue
        if mod in PIP_ONLY:
            key = f'{PIP_ONLY[mod]} in requirements.txt'
            ok = _canonical(PIP_ONLY[mod]) in pinned
        elif mod in TEST_ONLY:
            key = TEST_ONLY[mod]
            ok = key in test_deps
        else:
            key = mod if mod in ROS_PACKAGES else ROSDEP_KEYS.get(mod)
            ok = key in exec_deps
        if not ok:
            missing.append(f'{mod} (key {key}; imported by {", ".join(sorted(where))})')
    assert not missing, 'undeclared imports: ' + '; '.join(missing)
    # no Python key declared that nothing imports (it would install a package for no one)
    used = {ROSDEP_KEYS[mod] for mod in imports if mod in ROSDEP_KEYS}
    assert {k for k in exec_deps if k.startswith('python3-')} - used == set()


# ------------------------------------------------------------------- colcon build, ros2 run

@pytest.fixture(scope='module')
def workspace(tmp_path_factory) -> Path:
    """A colcon workspace with the tracked files in src/, built; returns its root."""
    ws = tmp_path_factory.mktemp('ws')
    src = ws / 'src' / 'multicam_drive'
    listed = subprocess.run(['git', 'ls-files', '-z'], cwd=ROOT, capture_output=True,
                            check=True).stdout.decode().split('\0')
    for rel in filter(None, listed):
        if (ROOT / rel).is_file():            # listed but deleted in this working tree
            (src / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(ROOT / rel, src / rel)
    env = {**os.environ, 'PATH': f'{BIN}{os.pathsep}{os.environ.get("PATH", "")}',
           'COLCON_HOME': str(ws / 'colcon_home')}
    r = subprocess.run([str(BIN / 'colcon'), '--log-base', str(ws / 'log'), 'build',
                        '--base-paths', str(ws / 'src'), '--build-base', str(ws / 'build'),
                        '--install-base', str(ws / 'install')],
                       cwd=ws, env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout[-4000:] + r.stderr[-4000:]
    return ws


def _setup_env(ws: Path) -> dict:
    """The environment after ``. install/local_setup.sh`` (what ros2 run runs under)."""
    out = subprocess.run(['sh', '-c', f'. "{ws}/install/local_setup.sh" && env -0'],
                         capture_output=True, check=True, timeout=60).stdout.decode()
    return dict(kv.split('=', 1) for kv in out.split('\0') if '=' in kv)


def _setup_py_nodes() -> list[str]:
    """setup.py's NODES keys (the console scripts besides the CLI)."""
    tree = ast.parse((ROOT / 'setup.py').read_text())
    for node in tree.body:
        if isinstance(node, ast.Assign) and getattr(node.targets[0], 'id', '') == 'NODES':
            return [k.value for k in node.value.keys]
    raise AssertionError('setup.py has no NODES')


def test_colcon_install_puts_scripts_in_lib_and_shipped_files_in_share(workspace):
    pkg = workspace / 'install' / 'multicam_drive'
    share = pkg / 'share' / 'multicam_drive'
    shipped = sorted(p.name for p in (ROOT / 'models' / 'weights').iterdir() if p.is_file()
                     and p.suffix in ('.onnx', '.json', '.md'))
    assert 'perception.onnx' in shipped and 'mapnet.onnx' in shipped
    assert sorted(p.name for p in (share / 'weights').iterdir()) == shipped
    for name in ('robot.yaml', 'robot_remaps.yaml', 'sim.yaml'):
        assert (share / 'config' / name).read_bytes() == \
            (ROOT / 'config' / name).read_bytes(), name
    assert (share / 'launch' / 'drive.launch.py').is_file()
    assert (share / 'review' / 'review.html').read_bytes() == \
        (ROOT / 'multicam_drive' / 'review' / 'review.html').read_bytes()
    assert (share / 'package.xml').is_file()
    assert (pkg / 'share' / 'ament_index' / 'resource_index' / 'packages' /
            'multicam_drive').is_file()
    # the weights live in share/ only, not a second copy in site-packages
    assert not list((pkg / SITE).rglob('*.onnx'))
    assert (pkg / SITE / 'multicam_drive' / 'drive_nodes' / 'perception.py').is_file()
    # one import root: the top-level folders install under multicam_drive, so a user's
    # site-packages gets no package named models, drive_nodes or msg_bridges
    assert sorted(p.name for p in (pkg / SITE).iterdir() if (p / '__init__.py').is_file()) \
        == ['multicam_drive']
    assert (pkg / SITE / 'multicam_drive' / 'models' / 'runtime.py').is_file()
    for script in [*_setup_py_nodes(), 'multicam-drive']:
        assert os.access(pkg / 'lib' / 'multicam_drive' / script, os.X_OK), script


def test_installed_scripts_run_from_the_install_tree(workspace):
    env = _setup_env(workspace)
    pkg = workspace / 'install' / 'multicam_drive'
    assert env['AMENT_PREFIX_PATH'].split(os.pathsep)[0] == str(pkg)
    assert env['PYTHONPATH'].split(os.pathsep)[0] == str(pkg / SITE)
    lib = pkg / 'lib' / 'multicam_drive'
    for script in ('drive_controller', 'perception', 'camera_ingest'):
        r = subprocess.run([str(lib / script), '--help'], env=env, capture_output=True,
                           text=True, timeout=60)
        assert r.returncode == 0, (script, r.stderr[-2000:])
        assert '--ros-args' in r.stdout or 'Parameters' in r.stdout, (script, r.stdout)
    # the installed CLI starts the installed scripts with the installed params and remaps
    r = subprocess.run([str(lib / 'multicam-drive'), 'up', '--dry-run'], env=env,
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    share = pkg / 'share' / 'multicam_drive'
    assert f'# params {share / "config" / "robot.yaml"} ->' in r.stdout
    assert f'# remaps {share / "config" / "robot_remaps.yaml"}' in r.stdout
    assert f'drive_controller: {lib / "drive_controller"} --ros-args' in r.stdout
    assert str(ROOT) not in r.stdout and 'warning' not in r.stderr, r.stdout + r.stderr


@pytest.mark.timeout(120)
def test_installed_perception_loads_share_weights_and_the_params_file(workspace, ros_node,
                                                                      tmp_path):
    from rcl_interfaces.srv import GetParameters
    from rclpy.executors import SingleThreadedExecutor

    env = _setup_env(workspace)
    pkg = workspace / 'install' / 'multicam_drive'
    share = pkg / 'share' / 'multicam_drive'
    ns = f'/install_{os.getpid()}'
    log = tmp_path / 'perception.log'
    executor = SingleThreadedExecutor(context=ros_node.context)
    with open(log, 'w') as out:
        p = subprocess.Popen([str(pkg / 'lib' / 'multicam_drive' / 'perception'), '--ros-args',
                              '--params-file', str(share / 'config' / 'robot.yaml'),
                              '-r', f'__ns:={ns}'],
                             env=env, stdout=out, stderr=subprocess.STDOUT)
    try:
        client = ros_node.create_client(GetParameters, f'{ns}/perception/get_parameters')
        executor.add_node(ros_node)
        deadline = time.monotonic() + 60
        while not client.wait_for_service(timeout_sec=0.5):
            assert p.poll() is None, log.read_text()
            assert time.monotonic() < deadline, 'perception never offered its parameters'
        future = client.call_async(GetParameters.Request(names=['threads', 'stamp_tolerance',
                                                                'model']))
        executor.spin_until_future_complete(future, timeout_sec=30)
        assert future.done(), 'no answer from get_parameters'
        threads, tolerance, model = future.result().values
        assert p.poll() is None, log.read_text()
    finally:
        p.terminate()
        p.wait(timeout=20)
        executor.shutdown()
    # values from the installed robot.yaml (the node's own defaults are 1 and 0.0)
    assert (threads.integer_value, tolerance.double_value, model.string_value) == (2, 0.02, '')
    text = log.read_text()
    assert f'role center: {share / "weights" / "perception.onnx"} (160x128)' in text, text
    assert str(ROOT) not in text
