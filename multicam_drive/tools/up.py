"""`multicam-drive up`: the node graph for a real robot, from a params file.

camera_ingest x3 (namespaces left / center / right, remapped to the robot's driver topics),
perception (role all), route_command (only with a route_map source), indicator_fusion,
drive_controller: :func:`multicam_drive.graph.robot_graph`, the same graph the launch file
starts. The params file (``--params``, ROS parameters only) and the remaps file
(``--remaps``, ``{process: {from: to}}``) are validated (node and process names, parameter
names, types and ranges) before anything starts; ``--dry-run`` prints the exact commands
instead of running them. ``--rig FILE`` gives perception and indicator_fusion the camera rig
(docs/rig.md); ``--rig-tf`` also starts rig_tf, publishing it on /tf_static.

Environment: the caller's ROS_DOMAIN_ID is kept (unset = ROS's default 0, the drivers'
domain); ROS_AUTOMATIC_DISCOVERY_RANGE defaults to LOCALHOST (drivers on this computer).
"""
from __future__ import annotations

import argparse
import importlib.util
import os
import shlex
import sys
import tempfile
import time
from pathlib import Path

from multicam_drive import graph
from multicam_drive.graph.params import REMAPS_FILE
from multicam_drive.share import node_scripts_dir
from multicam_drive.tools.view import add_view_arguments

NO_TF2 = ('tf2_ros is not importable (it comes with a ROS 2 install, not from PyPI), so '
          'rig_tf cannot publish; --rig alone gives perception and indicator_fusion the rig')


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``multicam-drive up``."""
    parser.add_argument('--params', default=None, metavar='FILE',
                        help='ROS params file (default: the shipped config/robot.yaml)')
    parser.add_argument('--remaps', default=None, metavar='FILE',
                        help='topic remaps file, {process: {from: to}} (default: the shipped '
                        'config/robot_remaps.yaml)')
    parser.add_argument('--namespace', default='', metavar='NS',
                        help='namespace in front of every node (/NS/left/camera_ingest, '
                        '/NS/perception, ...)')
    parser.add_argument('--use-sim-time', action='store_true',
                        help='every node on /clock (a bag played with --clock, a simulator)')
    parser.add_argument('--rig', default=None, metavar='FILE',
                        help='rig file (docs/rig.md): the cameras\' frames, extrinsics and '
                        'intrinsics, given to perception and indicator_fusion as rig_file')
    parser.add_argument('--rig-tf', action='store_true',
                        help='also start rig_tf, publishing the --rig file on /tf_static (for '
                        'rviz and tf; needs tf2_ros, a ROS install)')
    parser.add_argument('--dry-run', action='store_true',
                        help='print the processes it would start, start nothing')
    parser.add_argument('--run-dir', default=None, help='where the nodes\' params file copy '
                        'and logs go (default: a new folder under the temp dir)')
    add_view_arguments(parser, 'it drive')


def up_env() -> dict:
    """Environment for the robot's nodes (see the module docstring)."""
    env = dict(os.environ)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = env.get('ROS_AUTOMATIC_DISCOVERY_RANGE') \
        or 'LOCALHOST'
    env['PYTHONUNBUFFERED'] = '1'
    return env


def _param(cfg: graph.RobotConfig, node: str, name: str, default):
    """A root-namespace node's parameter as rcl resolves it (``node`` over ``/**``)."""
    value = default
    for key in ('/**', '**', f'/**/{node}', node, f'/{node}'):
        params = (cfg.ros_params.get(key) or {}).get('ros__parameters') or {}
        value = params.get(name, value)
    return value


def _missing_model(cfg: graph.RobotConfig) -> str | None:
    """'<key>: <file> does not exist' for the first missing ONNX file, else None."""
    from multicam_drive.models.runtime import default_mapnet_path, default_perception_path

    wanted = [('perception', default_perception_path())]
    if cfg.routed:
        wanted.append(('route_command', default_mapnet_path()))
    for node, default in wanted:
        f = Path(_param(cfg, node, 'model', '') or default)
        if not f.is_file():
            return (f'{node}.ros__parameters.model: {f} does not exist (train + export the '
                    'models, or set model: to your ONNX file)')
    return None


def _live_view(args: argparse.Namespace, ros_file: Path, specs: list[graph.NodeSpec]
               ) -> graph.NodeSpec:
    """The live_view process beside the robot graph ``specs``, in its namespace, with its
    params file (a ``live_view:`` section there configures it) and the graph's remaps."""
    from multicam_drive.graph.specs import live_view_spec

    spec = live_view_spec(args.view_host, args.view_port, graph=specs)
    spec.namespace = args.namespace.strip('/')
    if args.use_sim_time:
        spec.params['use_sim_time'] = True
    spec.params_files = [str(ros_file)]
    return spec


def run(args: argparse.Namespace) -> int:
    """Validate, then start (or print) the graph; 0 on Ctrl-C, 1 if a node dies."""
    path = Path(args.params) if args.params else graph.config_path('robot.yaml')
    try:
        cfg = graph.load_robot_config(path, args.remaps)
        # robot_graph refuses a bad --namespace or rig file: asked before the run dir is
        # written
        graph.robot_graph(cfg, path, args.namespace, rig_file=args.rig,
                          publish_rig_tf=args.rig_tf)
    except ValueError as exc:           # graph.ConfigError (a file's key) or the namespace
        print(f'error: {exc}', file=sys.stderr)
        return 2
    no_tf2 = args.rig_tf and importlib.util.find_spec('tf2_ros') is None
    if no_tf2 and not args.dry_run:
        print(f'error: --rig-tf: {NO_TF2}', file=sys.stderr)
        return 2
    missing_model = _missing_model(cfg)
    if missing_model and not args.dry_run:
        print(f'error: {path}: {missing_model}', file=sys.stderr)
        return 2
    run_dir = Path(args.run_dir) if args.run_dir else \
        Path(tempfile.mkdtemp(prefix='multicam_drive_up_'))
    ros_file = graph.write_ros_params(cfg, run_dir)
    specs = graph.robot_graph(cfg, ros_file, args.namespace, args.use_sim_time,
                              rig_file=args.rig, publish_rig_tf=args.rig_tf)
    if args.view:
        specs.append(_live_view(args, ros_file, specs))
    env = up_env()
    bin_dir = node_scripts_dir()
    missing = [s for s in specs if not (bin_dir / s.script).exists()]
    if args.dry_run:
        print(f'# params {path} -> {ros_file}')
        print(f'# remaps {args.remaps or graph.config_path(REMAPS_FILE)}')
        route = (f'on, route_map from {cfg.route_map_source}' if cfg.route_map_source
                 else f'on, route_map drawn from the plan {cfg.plan_source}' if cfg.plan_source
                 else 'off (no route_map or plan source in the remaps file; '
                 'command = go_forward)')
        print(f'# route_command: {route}')
        print('# env ROS_AUTOMATIC_DISCOVERY_RANGE='
              f'{env["ROS_AUTOMATIC_DISCOVERY_RANGE"]} ROS_DOMAIN_ID='
              f'{env.get("ROS_DOMAIN_ID", "(unset: 0)")}')
        for s in specs:
            print(f'{s.name}: {shlex.join(s.argv(bin_dir))}')
        if missing_model:
            print(f'# warning: {missing_model}', file=sys.stderr)
        if no_tf2:
            print(f'# warning: --rig-tf: {NO_TF2}', file=sys.stderr)
        for s in missing:
            print(f'# warning: console script {s.script!r} is not installed', file=sys.stderr)
        return 0
    if missing:
        print(f'error: {missing[0].name}: console script {missing[0].script!r} is not '
              f'installed ({bin_dir / missing[0].script})', file=sys.stderr)
        return 1
    group = graph.ProcessGroup(run_dir, env, bin_dir)
    print(f'up: {len(specs)} processes ({", ".join(s.name for s in specs)}); logs in '
          f'{run_dir}; Ctrl-C stops', file=sys.stderr)
    try:
        for s in specs:
            group.start(s)
        while True:
            if (dead := group.unexpected_exit()) is not None:
                name, rc = dead
                group.stop(timeout=5.0)
                print(f'error: {name} exited (exit code {rc}); all other processes '
                      f'stopped.\n--- last lines of {group.log_path(name)}:\n'
                      f'{group.tail(name, 6)}', file=sys.stderr)
                return 1
            time.sleep(0.5)
    except KeyboardInterrupt:
        group.stop(timeout=10.0)
        print('stopped.', file=sys.stderr)
        return 0
