"""multicam_drive.graph: the demo / up / launch node graphs, params-file validation, the
process supervisor, and `multicam-drive up --dry-run`."""
from __future__ import annotations

import os
import runpy
import sys
import time
import types
from pathlib import Path

import pytest

from helpers.models_fixture import onnx_models  # noqa: F401  (pytest fixture)
from multicam_drive import graph
from multicam_drive.tools.cli import main

ROOT = Path(__file__).resolve().parents[1]
ROBOT_YAML = ROOT / 'config' / 'robot.yaml'


def by_name(specs):
    return {s.name: s for s in specs}


# ------------------------------------------------------------------- demo graph

def test_oracle_graph_reads_gt_topics_and_runs_no_network():
    specs = graph.sim_graph(graph.DemoConfig(seed=3, scenario='simple', duration=8.0,
                                             perception='oracle', metrics_path='/m.jsonl',
                                             params_file='/p.yaml'))
    assert [s.name for s in specs] == ['demo_recorder', 'indicator_fusion',
                                       'drive_controller', 'sim_vehicle']
    n = by_name(specs)
    assert dict(n['indicator_fusion'].remaps) == {
        'center/bottom_pixels': 'center/gt/bottom_pixels',
        'left/bottom_pixels': 'left/gt/bottom_pixels',
        'right/bottom_pixels': 'right/gt/bottom_pixels',
        'center/steering': 'center/gt/steering', 'left/intersection': 'left/gt/intersection',
        'right/intersection': 'right/gt/intersection', 'command': 'gt/command'}
    assert n['demo_recorder'].remaps == n['indicator_fusion'].remaps
    assert n['drive_controller'].remaps == []       # it reads fusion's indicators only
    assert n['drive_controller'].params['start_enabled'] is True
    for s in specs[:-1]:
        assert s.params['use_sim_time'] is True, s.name
    sim = n['sim_vehicle']
    assert 'use_sim_time' not in sim.params          # the clock source runs on wall time
    assert sim.argv('/b') == [
        '/b/sim_vehicle', '--ros-args', '--params-file', '/p.yaml', '-p', 'seed:=3',
        '-p', 'scenario:=simple', '-p', 'task:=with_map', '-p', 'duration:=8.0',
        '-p', 'mode:=lockstep', '-p', 'exit_on_done:=true', '-p', 'metrics_path:=/m.jsonl',
        # the first frame waits for every reader of each label: the recorder and fusion
        # (rows, command, odom), fusion alone (steering, the intersections), the recorder
        # alone (episode_metrics), the three sim-time nodes (/clock): a count of 1 for the
        # rows would be met by the recorder alone
        '-p', 'wait_subscribers:=1', '-p',
        'wait_topics:=left/gt/bottom_pixels=2,center/gt/bottom_pixels=2,'
        'right/gt/bottom_pixels=2,center/gt/steering,left/gt/intersection,'
        'right/gt/intersection,gt/command=2,odom=2,episode_metrics,/clock=3']


def test_onnx_graph_runs_perception_and_route_command():
    specs = graph.sim_graph(graph.DemoConfig(perception='onnx', perception_model='/w/p.onnx'))
    n = by_name(specs)
    assert [s.name for s in specs] == ['demo_recorder', 'perception', 'route_command',
                                       'indicator_fusion', 'drive_controller', 'sim_vehicle']
    p = n['perception']
    assert p.params['role'] == 'all' and p.params['model'] == '/w/p.onnx'
    assert p.remaps == [('left/image', 'left/image_raw'), ('center/image', 'center/image_raw'),
                        ('right/image', 'right/image_raw')]
    assert 'model' not in n['route_command'].params           # the shipped default
    assert n['indicator_fusion'].remaps == [] and n['drive_controller'].remaps == []
    assert n['demo_recorder'].remaps == []
    # perception and the recorder read the cameras; route_command the map; five sim-time nodes
    assert n['sim_vehicle'].params['wait_topics'] == (
        'left/image_raw=2,center/image_raw=2,right/image_raw=2,odom=2,route_map,'
        'episode_metrics,/clock=5')


def test_wait_topics_round_trip_and_bad_counts():
    text = graph.wait_params({'a/b': 1, 'c': 3}, 2)['wait_topics']
    assert text == 'a/b,c=3,/clock=2'
    assert graph.parse_wait_topics(text, 1) == [('a/b', 1), ('c', 3), ('/clock', 2)]
    assert graph.parse_wait_topics(' a , ,b=0', 4) == [('a', 4), ('b', 0)]
    assert graph.parse_wait_topics('', 1) == []
    for bad in ('a=', 'a=-1', 'a=x', '=2', 'a=1.5'):
        with pytest.raises(ValueError, match=r"wait_topics: .* is not TOPIC or TOPIC=N"):
            graph.parse_wait_topics(bad, 1)


def test_per_camera_perception_runs_three_namespaced_processes():
    specs = graph.sim_graph(graph.DemoConfig(perception='onnx', per_camera=True))
    cams = [s for s in specs if s.script == 'perception']
    assert [(s.name, s.namespace, s.params['role']) for s in cams] == [
        ('left/perception', 'left', 'left'), ('center/perception', 'center', 'center'),
        ('right/perception', 'right', 'right')]
    assert cams[0].ros_args()[:3] == ['--ros-args', '-r', '__ns:=/left']
    assert ('image', 'image_raw') in cams[0].remaps


def test_extra_params_go_to_the_named_process_only():
    specs = graph.sim_graph(graph.DemoConfig(extra_params={'drive_controller': {'v_max': 0.4}}))
    assert by_name(specs)['drive_controller'].params['v_max'] == 0.4
    assert 'v_max' not in by_name(specs)['indicator_fusion'].params
    with pytest.raises(ValueError, match='perception'):
        graph.sim_graph(graph.DemoConfig(extra_params={'perception': {'threads': 2}}))


# ------------------------------------------------------------------- robot graph + file

def test_robot_graph_from_the_shipped_params_file(tmp_path):
    cfg = graph.load_robot_config(ROBOT_YAML)
    specs = graph.robot_graph(cfg, tmp_path / 'r.yaml')
    n = by_name(specs)
    assert list(n) == ['left/camera_ingest', 'center/camera_ingest', 'right/camera_ingest',
                       'perception', 'indicator_fusion', 'drive_controller']
    for c in graph.CAMERAS:
        s = n[f'{c}/camera_ingest']
        assert s.namespace == c and s.remaps == [('image_raw', f'/{c}_camera/image_raw'),
                                                 ('camera_info_raw', f'/{c}_camera/camera_info')]
    assert n['perception'].params == {'role': 'all'}
    assert n['perception'].remaps == []     # <cam>/image, relative: camera_ingest's topics
    assert ('cmd_vel', '/cmd_vel') in n['drive_controller'].remaps
    assert all(s.params_files == [str(tmp_path / 'r.yaml')] for s in specs)


def test_route_command_runs_only_with_a_route_map_source(tmp_path):
    f = tmp_path / 'remaps.yaml'
    f.write_text('route_command: {route_map: /nav/route_map}\n')
    specs = graph.robot_graph(graph.load_robot_config(ROBOT_YAML, f), 'x.yaml')
    rc = by_name(specs)['route_command']
    assert rc.remaps == [('route_map', '/nav/route_map')]
    f.write_text('')            # an empty remaps file: no remaps, no route_command
    specs = by_name(graph.robot_graph(graph.load_robot_config(ROBOT_YAML, f), 'x.yaml'))
    assert 'route_command' not in specs and specs['drive_controller'].remaps == []


def test_a_camera_remapped_straight_into_perception_has_no_camera_ingest(tmp_path):
    """The small-computer graph: perception reading a driver's image_raw makes that camera's
    camera_ingest pointless, so only the others start."""
    f = tmp_path / 'remaps.yaml'
    f.write_text('perception:\n  left/image: /left_camera/image_raw\n'
                 '  left/camera_info: /left_camera/camera_info\n'
                 '  right/image: /right_camera/image_raw\n'
                 'center/camera_ingest: {image_raw: /center_camera/image_raw}\n')
    n = by_name(graph.robot_graph(graph.load_robot_config(ROBOT_YAML, f), 'x.yaml'))
    assert list(n) == ['center/camera_ingest', 'perception', 'indicator_fusion',
                       'drive_controller']
    assert n['perception'].remaps == [('left/image', '/left_camera/image_raw'),
                                      ('left/camera_info', '/left_camera/camera_info'),
                                      ('right/image', '/right_camera/image_raw')]
    f.write_text('perception: {left/camera_info: /left_camera/camera_info}\n')
    n = by_name(graph.robot_graph(graph.load_robot_config(ROBOT_YAML, f), 'x.yaml'))
    assert 'left/camera_ingest' in n        # only an image remap replaces camera_ingest


def test_a_plan_source_starts_route_map_from_path_and_route_command(tmp_path):
    f = tmp_path / 'remaps.yaml'
    f.write_text('route_map_from_path: {plan: /plan, odom: /odom}\n')
    cfg = graph.load_robot_config(ROBOT_YAML, f)
    assert cfg.plan_source == '/plan' and cfg.route_map_source is None and cfg.routed
    specs = by_name(graph.robot_graph(cfg, 'x.yaml'))
    assert specs['route_map_from_path'].remaps == [('plan', '/plan'), ('odom', '/odom')]
    # route_command reads route_map_from_path's relative route_map: no remap between them
    assert specs['route_command'].remaps == []
    names = list(specs)
    assert names.index('route_map_from_path') < names.index('route_command')


@pytest.mark.parametrize('body, key, what', [
    ('camera: {image_raw: /x}\n', 'camera', 'unknown process; one of left/camera_ingest'),
    ('drive_controller: {cmd_vel: 3}\n', 'drive_controller', 'topic names to topic names'),
    ('drive_controller: [cmd_vel]\n', 'drive_controller', 'topic names to topic names'),
    ('- a\n', '-', 'the top level must be a mapping'),
])
def test_bad_remaps_file_names_file_and_key(tmp_path, body, key, what):
    f = tmp_path / 'remaps.yaml'
    f.write_text(body)
    with pytest.raises(graph.ConfigError) as err:
        graph.load_robot_config(ROBOT_YAML, f)
    assert err.value.key == key and str(err.value).startswith(f'{f}: {key}: ')
    assert what in str(err.value)


def test_ros_copy_of_params_file_keeps_every_value(tmp_path):
    cfg = graph.load_robot_config(ROBOT_YAML)
    out = graph.write_ros_params(cfg, tmp_path)
    import yaml

    data = yaml.safe_load(out.read_text())
    assert data == yaml.safe_load(ROBOT_YAML.read_text())
    assert data['/**/drive_controller']['ros__parameters']['v_max'] == 0.5
    assert data['/**/camera_ingest']['ros__parameters']['width'] == 160


@pytest.mark.parametrize('body, key, what', [
    ('drive_controller:\n  ros__parameters:\n    v_max: 9.0\n',
     'drive_controller.ros__parameters.v_max', 'outside the allowed range [0, 5]'),
    ('drive_control:\n  ros__parameters:\n    v_max: 1.0\n', 'drive_control', 'unknown node'),
    ('/left/perception:\n  ros__parameters:\n    role: diagonal\n',
     '/left/perception.ros__parameters.role', 'must be one of left, center, right, all'),
    ('indicator_fusion:\n  ros__parameters:\n    alpah: 3.0\n',
     'indicator_fusion.ros__parameters.alpah', "has no parameter 'alpah'"),
    ('indicator_fusion:\n  ros__parameters:\n    image_height: 12.5\n',
     'indicator_fusion.ros__parameters.image_height', 'must be an integer'),
    ('/up/camera_ingest:\n  ros__parameters:\n    width: 160\n', '/up/camera_ingest',
     "unknown namespace 'up'"),
    ('perception:\n  threads: 2\n', 'perception', 'ros__parameters'),
    ('remap:\n  drive_controller: {cmd_vel: /x}\n', 'remap',
     'move the section (without its remap: line) to a remaps file'),
    ('sim_vehicle:\n  ros__parameters:\n    seed: 1\n', 'sim_vehicle', 'unknown node'),
    ('drive_controller: [1, 2\n', '-', 'not valid YAML'),
])
def test_bad_params_file_names_file_and_key(tmp_path, body, key, what):
    f = tmp_path / 'bad.yaml'
    f.write_text(body)
    with pytest.raises(graph.ConfigError) as err:
        graph.load_robot_config(f)
    assert err.value.key == key
    assert str(err.value).startswith(f'{f}: {key}: ')
    assert what in str(err.value)


def test_demo_params_file_may_configure_the_simulator(tmp_path):
    f = tmp_path / 's.yaml'
    f.write_text('sim_vehicle:\n  ros__parameters:\n    dt: 0.05\n')
    assert graph.load_params_file(f).ros_params['sim_vehicle']['ros__parameters']['dt'] == 0.05
    f.write_text('sim_vehicle:\n  ros__parameters:\n    dt: 2.0\n')
    with pytest.raises(graph.ConfigError, match=r'dt: 2.0 is outside .*\[0.005, 0.5\]'):
        graph.load_params_file(f)
    graph.load_params_file(ROOT / 'config' / 'sim.yaml')


def test_params_file_may_configure_the_e2e_policy_with_its_inherited_parameters(tmp_path):
    f = tmp_path / 'e.yaml'
    # v_max is a SupervisedDriver parameter (shared with drive_controller), policy e2e_policy's
    f.write_text('e2e_policy:\n  ros__parameters:\n    v_max: 0.8\n    policy: dronet\n')
    assert graph.load_params_file(f).ros_params['e2e_policy']['ros__parameters'] == \
        {'v_max': 0.8, 'policy': 'dronet'}
    for body, what in (('v_max: 9.0', r'outside the allowed range \[0, 5\]'),
                       ('policy: alexnet', 'must be one of pilotnet, dronet, mve2e, dave, '
                                           'five_action'),
                       ('sigma: 0.5', "e2e_policy has no parameter 'sigma'")):
        f.write_text(f'e2e_policy:\n  ros__parameters:\n    {body}\n')
        with pytest.raises(graph.ConfigError, match=what):
            graph.load_params_file(f)


# ------------------------------------------------------------------- schemas

def test_param_check_reads_type_range_step_and_choices():
    from multicam_drive.drive_nodes.params import Param

    seed = Param('seed', 0, 'd', 0, 2**31 - 1)
    gain = Param('gain', 1.0, 'd', 0.1, 200.0)
    odd = Param('odd', 1, 'd', 1, 15, step=2)
    kind = Param('kind', 'a', 'd', choices=('a', 'b'))
    flag = Param('flag', False, 'd')
    assert seed.check(7) is None and gain.check(3) is None and gain.check(3.5) is None
    assert seed.check(True) == 'must be an integer, got True'
    assert seed.check(1.5) == 'must be an integer, got 1.5'
    assert seed.check(-1) == '-1 is outside the allowed range [0, 2.14748e+09]'
    assert gain.check(0.05) == '0.05 is outside the allowed range [0.1, 200]'
    assert gain.check('x') == "must be a number, got 'x'"
    assert odd.check(3) is None and odd.check(15) is None
    assert odd.check(4) == '4 is not lo + a multiple of 2 (lo = 1)'
    assert kind.check('b') is None and kind.check('c') == "must be one of a, b, got 'c'"
    assert flag.check(1) == 'must be true or false, got 1'
    with pytest.raises(ValueError, match='default'):
        Param('bad', 5.0, 'd', 0.0, 1.0)


def test_tables_match_the_running_nodes_declarations():
    """What the nodes declare (names, types, ranges, read_only) is their table."""
    import rclpy

    from multicam_drive.drive_nodes.camera_ingest import CameraIngest
    from multicam_drive.drive_nodes.drive_controller import DriveController
    from multicam_drive.drive_nodes.e2e_policy import E2EPolicy
    from multicam_drive.drive_nodes.indicator_fusion import IndicatorFusion
    from multicam_drive.drive_nodes.sim.demo_recorder import DemoRecorder

    rclpy.init(args=['--ros-args', '-p', 'out_dir:=/tmp'])
    try:
        for cls, script in ((DriveController, 'drive_controller'),
                            (IndicatorFusion, 'indicator_fusion'),
                            (DemoRecorder, 'demo_recorder'), (E2EPolicy, 'e2e_policy'),
                            (CameraIngest, 'camera_ingest')):
            node = cls()
            try:
                schema = graph.node_schema(script)
                names = {n for n in set(node._parameters) - set(graph.COMMON_PARAMS)
                         if not n.startswith('qos_overrides.')}
                assert names == set(schema), script
                for name in names:
                    d = node.describe_parameter(name)
                    r = list(d.floating_point_range) + list(d.integer_range)
                    spec = schema[name]
                    if r:
                        assert (spec.lo, spec.hi) == (r[0].from_value, r[0].to_value), name
                    else:
                        assert spec.lo is None or isinstance(spec.default, bool), name
                    assert d.read_only == spec.read_only, name
                    assert type(node.get_parameter(name).value) is type(spec.default), name
            finally:
                node.destroy_node()
    finally:
        rclpy.shutdown()


# ------------------------------------------------------------------- up --dry-run

def test_up_dry_run_prints_the_exact_processes(tmp_path, capsys):
    assert main(['up', '--params', str(ROBOT_YAML), '--dry-run',
                 '--run-dir', str(tmp_path)]) == 0
    out = capsys.readouterr().out.splitlines()
    cmds = [line for line in out if not line.startswith('#')]
    b = Path(sys.executable).parent
    f = tmp_path / 'robot.ros.yaml'
    assert f.is_file()
    assert cmds[0] == (f'left/camera_ingest: {b}/camera_ingest --ros-args -r __ns:=/left '
                       f'--params-file {f} -r image_raw:=/left_camera/image_raw '
                       '-r camera_info_raw:=/left_camera/camera_info')
    assert cmds[3] == f'perception: {b}/perception --ros-args --params-file {f} -p role:=all'
    assert [c.split(':')[0] for c in cmds] == ['left/camera_ingest', 'center/camera_ingest',
                                               'right/camera_ingest', 'perception',
                                               'indicator_fusion', 'drive_controller']
    assert any('route_command: off' in line for line in out)
    assert not any('rig_file' in c or c.startswith('rig_tf') for c in cmds)


def test_up_dry_run_with_a_rig_file_and_rig_tf(tmp_path, capsys, monkeypatch):
    rig = ROOT / 'config' / 'rig_sim.yaml'
    assert main(['up', '--params', str(ROBOT_YAML), '--dry-run', '--rig', str(rig),
                 '--rig-tf', '--run-dir', str(tmp_path)]) == 0
    cap = capsys.readouterr()
    cmds = [line for line in cap.out.splitlines() if not line.startswith('#')]
    b = Path(sys.executable).parent
    f = tmp_path / 'robot.ros.yaml'
    assert [c.split(':')[0] for c in cmds] == ['left/camera_ingest', 'center/camera_ingest',
                                               'right/camera_ingest', 'perception',
                                               'indicator_fusion', 'drive_controller', 'rig_tf']
    assert cmds[3] == (f'perception: {b}/perception --ros-args --params-file {f} -p role:=all '
                       f'-p rig_file:={rig}')
    assert cmds[4] == (f'indicator_fusion: {b}/indicator_fusion --ros-args --params-file {f} '
                       f'-p rig_file:={rig} -r odom:=/odom')
    assert cmds[6] == f'rig_tf: {b}/rig_tf --ros-args --params-file {f} -p rig_file:={rig}'
    assert not any('rig_file' in c for c in cmds[:3] + cmds[5:6])
    try:
        import tf2_ros  # noqa: F401
    except ImportError:
        assert '# warning: --rig-tf: tf2_ros is not importable' in cap.err
        # for real, without tf2_ros: refused before anything is written or started
        assert main(['up', '--params', str(ROBOT_YAML), '--rig', str(rig), '--rig-tf',
                     '--run-dir', str(tmp_path / 'run')]) == 2
        assert 'error: --rig-tf: tf2_ros is not importable' in capsys.readouterr().err
        assert not (tmp_path / 'run').exists()
    # a relative --rig reaches the nodes as an absolute path (they run in the run dir);
    # with --namespace and --use-sim-time rig_tf is pushed and on /clock like the rest
    monkeypatch.chdir(rig.parent)
    assert main(['up', '--params', str(ROBOT_YAML), '--dry-run', '--rig', rig.name, '--rig-tf',
                 '--namespace', 'robot1', '--use-sim-time', '--run-dir', str(tmp_path)]) == 0
    last = [ln for ln in capsys.readouterr().out.splitlines() if not ln.startswith('#')][-1]
    assert last == (f'rig_tf: {b}/rig_tf --ros-args -r __ns:=/robot1 --params-file {f} '
                    f'-p rig_file:={rig} -p use_sim_time:=true')


def test_up_refuses_a_bad_rig_file_or_rig_tf_without_one(tmp_path, capsys):
    bad = tmp_path / 'rig.yaml'
    bad.write_text((ROOT / 'config' / 'rig_sim.yaml').read_text().replace(
        'yaw_deg: 0.0', 'yaw_deg: 0.0\n    roll_deg: 3.0'))
    run = tmp_path / 'run'
    assert main(['up', '--params', str(ROBOT_YAML), '--rig', str(bad), '--dry-run',
                 '--run-dir', str(run)]) == 2
    assert "cameras.center: unknown key(s) ['roll_deg']" in capsys.readouterr().err
    assert main(['up', '--params', str(ROBOT_YAML), '--rig-tf', '--dry-run',
                 '--run-dir', str(run)]) == 2
    assert 'error: publishing the rig on /tf_static needs a rig file' in capsys.readouterr().err
    assert not run.exists()


def test_up_dry_run_with_a_namespace_and_sim_time(tmp_path, capsys):
    assert main(['up', '--params', str(ROBOT_YAML), '--dry-run', '--namespace', '/robot1',
                 '--use-sim-time', '--run-dir', str(tmp_path)]) == 0
    cmds = [ln for ln in capsys.readouterr().out.splitlines() if not ln.startswith('#')]
    assert cmds[0].startswith(f'left/camera_ingest: {Path(sys.executable).parent}/camera_ingest '
                              '--ros-args -r __ns:=/robot1/left ')
    assert ' -r __ns:=/robot1 ' in cmds[3]
    assert cmds[3].endswith('-p role:=all -p use_sim_time:=true')
    assert all('-p use_sim_time:=true' in c for c in cmds)
    run = tmp_path / 'bad'
    assert main(['up', '--params', str(ROBOT_YAML), '--namespace', '2robots',
                 '--run-dir', str(run)]) == 2
    assert "error: namespace '2robots': ROS names" in capsys.readouterr().err
    assert not run.exists()


def test_up_dry_run_view_reads_the_topics_the_robot_graph_remaps(tmp_path, capsys):
    assert main(['up', '--params', str(ROBOT_YAML), '--dry-run', '--view', '--namespace',
                 '/robot1', '--run-dir', str(tmp_path)]) == 0
    cmds = dict(ln.split(': ', 1) for ln in capsys.readouterr().out.splitlines()
                if not ln.startswith('#'))
    # the shipped remaps: fusion reads the base's /odom, the controller writes /cmd_vel
    assert ' -r odom:=/odom' in cmds['indicator_fusion']
    assert ' -r cmd_vel:=/cmd_vel' in cmds['drive_controller']
    view = cmds['live_view']
    assert ' -r __ns:=/robot1 ' in view
    assert view.endswith('-p host:=127.0.0.1 -p port:=8765 -r odom:=/odom '
                         '-r cmd_vel:=/cmd_vel'), view
    # the cameras: camera_ingest publishes <cam>/image in the view's namespace, unremapped
    assert '__ns:=/robot1/left ' in cmds['left/camera_ingest'] and 'image:=' not in view


def test_up_bad_params_file_exits_non_zero_naming_the_key(tmp_path, capsys):
    f = tmp_path / 'robot.yaml'
    f.write_text(ROBOT_YAML.read_text().replace('v_max: 0.5', 'v_max: -1.0'))
    assert main(['up', '--params', str(f), '--run-dir', str(tmp_path / 'run')]) == 2
    err = capsys.readouterr().err
    assert f'{f}: /**/drive_controller.ros__parameters.v_max: -1.0 is outside' in err
    assert not (tmp_path / 'run').exists()          # nothing was started or written


# ------------------------------------------------------------------- launch file

def _stub_launch(monkeypatch):
    made = {}

    class Action:
        def __init__(self, *a, **kw):
            self.args, self.kwargs = a, kw

    class LaunchConfiguration:
        def __init__(self, name):
            self.name = name

        def perform(self, context):
            return context[self.name]

    mods = {'launch': types.ModuleType('launch'),
            'launch.actions': types.ModuleType('launch.actions'),
            'launch.substitutions': types.ModuleType('launch.substitutions'),
            'launch_ros': types.ModuleType('launch_ros'),
            'launch_ros.actions': types.ModuleType('launch_ros.actions')}
    mods['launch'].LaunchDescription = lambda actions: actions
    mods['launch.actions'].DeclareLaunchArgument = type('Declare', (Action,), {})
    mods['launch.actions'].OpaqueFunction = type('Opaque', (Action,), {})
    mods['launch.substitutions'].LaunchConfiguration = LaunchConfiguration
    mods['launch_ros.actions'].Node = type('Node', (Action,), {})
    for k, v in mods.items():
        monkeypatch.setitem(sys.modules, k, v)
    return made


def test_launch_file_starts_the_same_graph_as_up(monkeypatch, tmp_path):
    _stub_launch(monkeypatch)
    ns = runpy.run_path(str(ROOT / 'launch' / 'drive.launch.py'))
    *declares, opaque = ns['generate_launch_description']()
    defaults = {d.args[0]: d.kwargs['default_value'] for d in declares}
    assert defaults == {'params_file': str(ROBOT_YAML),
                        'remaps_file': str(ROOT / 'config' / 'robot_remaps.yaml'),
                        'namespace': '', 'use_sim_time': 'false', 'rig_file': '',
                        'publish_rig_tf': 'false'}
    nodes = opaque.kwargs['function'](defaults)
    expected = graph.robot_graph(graph.load_robot_config(ROBOT_YAML), 'x')
    assert [(n.kwargs['executable'], n.kwargs['namespace'], n.kwargs['remappings'])
            for n in nodes] == [(s.script, '/' + s.namespace if s.namespace else '', s.remaps)
                                for s in expected]
    assert nodes[3].kwargs['parameters'][1:] == [{'role': 'all'}]
    assert all('use_sim_time' not in n.kwargs['parameters'][-1] for n in nodes)
    ros_file = Path(nodes[0].kwargs['parameters'][0])
    assert 'v_max: 0.5' in ros_file.read_text()
    # namespace:= goes in front of each node's own; use_sim_time:= reaches every node
    remaps = tmp_path / 'remaps.yaml'
    remaps.write_text('route_command: {route_map: /nav/route_map}\n')
    pushed = opaque.kwargs['function']({**defaults, 'namespace': 'robot1',
                                        'use_sim_time': 'True', 'remaps_file': str(remaps)})
    assert [n.kwargs['namespace'] for n in pushed] == [
        '/robot1/left', '/robot1/center', '/robot1/right', '/robot1', '/robot1', '/robot1',
        '/robot1']
    assert [n.kwargs['executable'] for n in pushed][3:] == [
        'perception', 'route_command', 'indicator_fusion', 'drive_controller']
    assert all(n.kwargs['parameters'][-1]['use_sim_time'] is True for n in pushed)
    assert pushed[3].kwargs['parameters'][-1] == {'role': 'all', 'use_sim_time': True}
    with pytest.raises(RuntimeError, match="use_sim_time:='yes please': must be true or false"):
        opaque.kwargs['function']({**defaults, 'use_sim_time': 'yes please'})
    # rig_file:= reaches perception and fusion; publish_rig_tf:=true adds rig_tf with it
    rig = str(ROOT / 'config' / 'rig_sim.yaml')
    rigged = opaque.kwargs['function']({**defaults, 'rig_file': rig, 'publish_rig_tf': 'true'})
    assert [n.kwargs['executable'] for n in rigged][3:] == [
        'perception', 'indicator_fusion', 'drive_controller', 'rig_tf']
    assert rigged[3].kwargs['parameters'][-1] == {'role': 'all', 'rig_file': rig}
    assert rigged[4].kwargs['parameters'][-1] == {'rig_file': rig}
    assert rigged[6].kwargs['parameters'][-1] == {'rig_file': rig}
    assert rigged[6].kwargs['namespace'] == '' and rigged[6].kwargs['name'] == 'rig_tf'
    assert len(opaque.kwargs['function']({**defaults, 'rig_file': rig})) == 6
    with pytest.raises(RuntimeError, match="publish_rig_tf:='1': must be true or false"):
        opaque.kwargs['function']({**defaults, 'rig_file': rig, 'publish_rig_tf': '1'})
    with pytest.raises(RuntimeError, match='needs a rig file'):
        opaque.kwargs['function']({**defaults, 'publish_rig_tf': 'true'})
    with pytest.raises(RuntimeError, match="namespace 'robot 1': ROS names are letters"):
        opaque.kwargs['function']({**defaults, 'namespace': 'robot 1'})
    bad = tmp_path / 'bad.yaml'
    bad.write_text('drive_controller:\n  ros__parameters:\n    v_max: 99.0\n')
    with pytest.raises(RuntimeError, match='v_max: 99.0 is outside'):
        opaque.kwargs['function']({**defaults, 'params_file': str(bad)})
    with pytest.raises(RuntimeError, match=f'{bad}: camera: unknown process'):
        bad.write_text('camera: {image_raw: /x}\n')
        opaque.kwargs['function']({**defaults, 'remaps_file': str(bad)})


# ------------------------------------------------------------------- supervisor

def test_process_group_reports_exit_and_rss(tmp_path):
    group = graph.ProcessGroup(tmp_path, graph.ros_env(domain_id=7),
                               bin_dir=Path(sys.executable).parent)
    with pytest.raises(graph.StartError, match="'no_such_node' is not installed"):
        group.start(graph.NodeSpec('x', 'no_such_node'))
    spec = graph.NodeSpec('python', Path(sys.executable).name)
    spec.ros_args = lambda: ['-c', 'import sys, time; print("hi"); time.sleep(30)']
    p = group.start(spec)
    deadline = time.monotonic() + 20
    while group.tail('python') != 'hi' and time.monotonic() < deadline:
        time.sleep(0.05)
    group.sample_rss()
    assert 1.0 < group.rss['python'] < 500.0
    assert group.exited() == {}
    rc = group.stop(timeout=5.0)
    assert p.poll() is not None and rc['python'] != 0
    log = group.log_path('python').read_text()
    assert log.startswith('hi\n') and log.rstrip().endswith('KeyboardInterrupt')  # SIGINT


def test_ros_env_keeps_a_given_domain_and_picks_one_otherwise():
    env = graph.ros_env({'ROS_DOMAIN_ID': '42'})
    assert env['ROS_DOMAIN_ID'] == '42' and env['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST'
    fresh = graph.ros_env({})
    assert 1 <= int(fresh['ROS_DOMAIN_ID']) <= 100
    assert graph.rss_mb(os.getpid()) > 1.0


# ------------------------------------------------------------------- up, for real

def _robot_yaml_with_models(tmp_path, perception, mapnet=None) -> Path:
    text = ROBOT_YAML.read_text().replace(
        "perception:\n  ros__parameters:\n    model: ''", f"perception:\n  ros__parameters:\n"
        f"    model: '{perception}'")
    remaps = (ROOT / 'config' / 'robot_remaps.yaml').read_text()
    if mapnet is not None:
        text = text.replace("route_command:\n  ros__parameters:\n    model: ''",
                            f"route_command:\n  ros__parameters:\n    model: '{mapnet}'")
        remaps = remaps.replace('# route_command:\n#   route_map: /route_map',
                                'route_command:\n  route_map: /route_map')
    (tmp_path / 'robot_remaps.yaml').write_text(remaps)
    f = tmp_path / 'robot.yaml'
    f.write_text(text)
    return f


def test_up_with_a_missing_model_starts_nothing(tmp_path, capsys):
    f = _robot_yaml_with_models(tmp_path, tmp_path / 'none.onnx')
    assert main(['up', '--params', str(f), '--run-dir', str(tmp_path / 'run')]) == 2
    err = capsys.readouterr().err
    assert f'perception.ros__parameters.model: {tmp_path / "none.onnx"} does not exist' in err
    assert not (tmp_path / 'run').exists()


@pytest.mark.timeout(120)
def test_up_starts_the_robot_graph_and_stops_on_ctrl_c(tmp_path, onnx_models):  # noqa: F811
    import signal
    import subprocess

    f = _robot_yaml_with_models(tmp_path, onnx_models.perception, onnx_models.mapnet)
    run = tmp_path / 'run'
    p = subprocess.Popen([str(Path(sys.executable).parent / 'multicam-drive'), 'up',
                          '--params', str(f), '--remaps', str(tmp_path / 'robot_remaps.yaml'),
                          '--run-dir', str(run)],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        logs = ['left_camera_ingest', 'center_camera_ingest', 'right_camera_ingest',
                'perception', 'route_command', 'indicator_fusion', 'drive_controller']
        deadline = time.monotonic() + 60
        # every node has logged its start-up line (the controller: 'disabled until ...')
        while time.monotonic() < deadline and not (
                (run / 'drive_controller.log').is_file()
                and 'disabled until' in (run / 'drive_controller.log').read_text()):
            assert p.poll() is None, p.communicate()
            time.sleep(0.2)
        time.sleep(2.0)
        assert p.poll() is None, p.communicate()
        assert sorted(x.stem for x in run.glob('*.log')) == sorted(logs)
        p.send_signal(signal.SIGINT)
        _, err = p.communicate(timeout=30)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 0, err
    assert 'stopped.' in err
    text = (run / 'robot.ros.yaml').read_text()
    # the remap route_map: /route_map stays out of the params file (route_map_from_path's
    # parameters section is in it, under /**/route_map_from_path)
    assert str(onnx_models.perception) in text and 'route_map:' not in text
    assert '/**/route_map_from_path:' in text


def test_node_defaults_equal_the_core_defaults():
    """Every parameter that is a core constant has the core dataclass's default, and every
    field of those dataclasses is a parameter of the nodes that use it."""
    from dataclasses import fields

    from multicam_drive.core.controller import ControllerParams, ShaperParams
    from multicam_drive.core.indicators import IndicatorParams

    fusion = graph.node_schema('indicator_fusion')
    ctrl = graph.node_schema('drive_controller')
    e2e = graph.node_schema('e2e_policy')
    internal = {'tie_eps'}        # a numerical tolerance, not a tuning constant
    # Algorithm 1 runs in fusion only: its thresholds are fusion's parameters alone
    assert not set(f.name for f in fields(ControllerParams)) & set(ctrl)
    for cls, schemas in ((IndicatorParams, (fusion,)), (ControllerParams, (fusion,)),
                         (ShaperParams, (ctrl, e2e))):
        for f in fields(cls):
            if f.name in internal:
                continue
            for schema in schemas:
                assert schema[f.name].default == getattr(cls(), f.name), f.name
                assert type(schema[f.name].default) is type(getattr(cls(), f.name)), f.name
    # fusion's own settings (the nested indicator and controller dataclasses are above)
    from multicam_drive.core.fusion import FusionConfig

    for f in fields(FusionConfig):
        if f.name not in ('indicators', 'controller'):
            assert fusion[f.name].default == getattr(FusionConfig(), f.name), f.name


def test_shipped_sim_params_file_states_the_defaults():
    """config/sim.yaml documents the demo graph's values: each key equals its node's table
    default, so the file and the tables cannot drift apart."""
    import yaml

    data = yaml.safe_load((ROOT / 'config' / 'sim.yaml').read_text())
    checked = 0
    for key, body in data.items():
        node = key.strip('/').split('/')[-1]
        schema = graph.node_schema(node)
        for name, value in body['ros__parameters'].items():
            assert value == schema[name].default, f'{key}.{name}'
            checked += 1
    assert checked >= 10


def test_sim_choices_in_the_table_are_the_simulators():
    from multicam_drive.drive_nodes import params
    from multicam_drive.sim.env import TASKS
    from multicam_drive.sim.world import AVOID_DISTANCE_RANGE, AVOID_KINDS

    sim = graph.node_schema('sim_vehicle')
    assert params.SIM_TASKS == TASKS == sim['task'].choices
    assert params.SIM_OBSTACLE_KINDS == AVOID_KINDS == sim['obstacle_kind'].choices
    assert params.SIM_OBSTACLE_DISTANCE == AVOID_DISTANCE_RANGE
    assert (sim['obstacle_distance'].lo, sim['obstacle_distance'].hi) == AVOID_DISTANCE_RANGE


def test_every_node_has_a_table_and_the_validator_imports_no_rclpy():
    import ast
    import subprocess

    from multicam_drive.drive_nodes.params import TABLES

    tree = ast.parse((ROOT / 'setup.py').read_text())
    nodes = next(ast.literal_eval(n.value) for n in tree.body if isinstance(n, ast.Assign)
                 and getattr(n.targets[0], 'id', '') == 'NODES')
    assert set(nodes) <= set(TABLES) and set(graph.PARAM_NODES) <= set(TABLES)
    code = ('import sys; from multicam_drive import graph; '
            "graph.load_robot_config(sys.argv[1]); print('rclpy' in sys.modules)")
    r = subprocess.run([sys.executable, '-c', code, str(ROBOT_YAML)], capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 0 and r.stdout.strip() == 'False', r.stderr


def test_params_file_may_set_ros_qos_overrides(tmp_path):
    """The standard qos_overrides parameters (the camera subscriptions accept them) pass the
    validator; a misspelt parameter beside them still fails."""
    f = tmp_path / 'q.yaml'
    body = ('perception:\n  ros__parameters:\n    qos_overrides:\n      /center/image:\n'
            '        subscription:\n          reliability: best_effort\n')
    f.write_text(body)
    assert graph.load_params_file(f).ros_params['perception']['ros__parameters'][
        'qos_overrides'] == {'/center/image': {'subscription': {'reliability': 'best_effort'}}}
    f.write_text(body + '    tresholds: 1\n')
    with pytest.raises(graph.ConfigError, match="perception has no parameter 'tresholds'"):
        graph.load_params_file(f)
