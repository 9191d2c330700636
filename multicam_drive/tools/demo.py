"""`multicam-drive demo`: the simulator and every node as separate processes over DDS, then a
report (report.json, report.md, trajectory.png) and a video (run.mp4).

The graph is :func:`multicam_drive.graph.sim_graph`: with ``--perception onnx`` camera images
-> perception -> indicator_fusion -> drive_controller -> cmd_vel -> sim_vehicle, route_map ->
route_command -> command; with ``oracle`` fusion and the controller read the simulator's
exact labels (``<cam>/gt/...``) and no network runs; ``auto`` picks onnx when both model
files exist. ``--driver expert``: the simulator's privileged expert publishes cmd_vel where a
person's joystick would, and no network, fusion or controller runs. ``--record BAG`` also
writes a rosbag2 of the drive with ``multicam-drive bag record`` (:data:`RECORD_TOPICS`: what a
robot has, plus the simulator's exact labels on their ``gt`` topics, for scoring only), the
input of ``multicam-drive dataset from-bag``. Nodes run with use_sim_time:=true (the simulator
is the clock) on ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and a fresh ROS_DOMAIN_ID unless one
is set. Node logs go to ``DIR/logs/``.
"""
from __future__ import annotations

import argparse
import json
import shlex
import sys
import time
from pathlib import Path

import yaml

from multicam_drive import graph
from multicam_drive.graph.specs import ROUTE_SOURCES
from multicam_drive.sim.domain import add_domain_arguments
from multicam_drive.tools import demo_report as report
from multicam_drive.tools.view import add_view_arguments

START_TIMEOUT_S = 90.0      # nodes up and discovered (2 shared cores, rclpy + onnxruntime)
FINISH_TIMEOUT_S = 20.0     # recorder has written the episode after the simulator exits
# After the episode the simulator (the /clock source) is gone; nodes on sim time whose only
# timers are sim-time timers then never wake up to see SIGINT
# (multicam_drive.drive_nodes.common.run_node
# spins without a wall-clock wakeup), so they are SIGKILLed after this grace period.
STOP_TIMEOUT_S = 3.0
RECORD_STOP_TIMEOUT_S = 60.0  # the bag recorder drains its queues and writes the index

# ``--record``: what a robot has (cameras + camera_info, tf, odometry, the driver's cmd_vel,
# the route as nav_msgs/Path and route_map) ...
RECORD_TOPICS = (*(f'{c}/{t}' for c in graph.CAMERAS for t in ('image_raw', 'camera_info')),
                 'tf', 'tf_static', 'odom', 'cmd_vel', 'plan', 'route_map')
# ... and the simulator's exact labels, for scoring the labels from-bag derives (it never
# labels from these topics)
RECORD_LABEL_TOPICS = (*(f'{c}/gt/bottom_pixels' for c in graph.CAMERAS), 'center/gt/steering',
                       'left/gt/intersection', 'right/gt/intersection', 'gt/command')


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``multicam-drive demo``."""
    parser.add_argument('--out', default='demo_out', help='output folder (default demo_out)')
    parser.add_argument('--seed', type=int, default=0)
    parser.add_argument('--scenario', choices=('simple', 'complex'), default='complex')
    parser.add_argument('--task', choices=('no_map', 'with_map'), default='with_map')
    parser.add_argument('--duration', type=float, default=120.0,
                        help='episode limit in simulated seconds (default 120)')
    parser.add_argument('--mode', choices=('lockstep', 'realtime'), default='lockstep')
    parser.add_argument('--perception', choices=('auto', 'onnx', 'oracle'), default='auto')
    parser.add_argument('--per-camera', action='store_true',
                        help='onnx: three perception processes (roles left/center/right) '
                        'instead of one role:=all')
    parser.add_argument('--perception-model', default='', help='perception ONNX file '
                        '(default models/weights/perception.onnx)')
    parser.add_argument('--mapnet-model', default='', help='MapNet ONNX file '
                        '(default models/weights/mapnet.onnx)')
    parser.add_argument('--threads', type=int, default=1, help='ONNX Runtime threads')
    parser.add_argument('--params', default=None, metavar='FILE',
                        help='ROS params file for the nodes (default config/sim.yaml; '
                        "'' for none)")
    parser.add_argument('--param', action='append', default=[], metavar='PROC.NAME=VALUE',
                        help='extra node parameter, e.g. drive_controller.v_max=0.8 '
                        '(repeatable)')
    parser.add_argument('--route-source', choices=ROUTE_SOURCES, default='sim',
                        help="route_command's route map: the simulator's crop (sim), or path: "
                        'route_map_from_path draws it from the simulator\'s plan '
                        '(nav_msgs/Path) and odom, as on a robot with a global planner; '
                        'MapNet then gives the command with oracle perception too')
    parser.add_argument('--driver', choices=graph.DRIVERS, default='networks',
                        help="who drives: the node graph (networks), or the simulator's "
                        "expert publishing cmd_vel as a person's joystick would (expert)")
    parser.add_argument('--record', default='', metavar='BAG',
                        help='also record the drive to this rosbag2 directory (must not '
                        'exist): cameras, camera_info, tf, odom, cmd_vel, plan, route_map and '
                        "the simulator's exact labels (gt topics, for scoring only)")
    add_domain_arguments(parser)
    parser.add_argument('--no-video', action='store_true', help='skip run.mp4')
    parser.add_argument('--fps', type=float, default=10.0, help='video frame rate')
    parser.add_argument('--frame-stride', type=int, default=2,
                        help='video: keep every n-th simulation step (default 2)')
    parser.add_argument('--json', action='store_true', help='print report.json to stdout')
    add_view_arguments(parser, 'the run')
    parser.add_argument('--no-view-mcap', action='store_true', help='with --view: do not '
                        'record OUT/view.mcap (then the view converts nothing while no '
                        'client watches)')


def parse_params(items: list[str]) -> dict[str, dict]:
    """``['drive_controller.v_max=0.8']`` -> ``{'drive_controller': {'v_max': 0.8}}``."""
    out: dict[str, dict] = {}
    for item in items:
        key, sep, value = item.partition('=')
        proc, dot, name = key.rpartition('.')
        if not sep or not dot or not proc or not name:
            raise ValueError(f'--param {item!r}: expected PROC.NAME=VALUE')
        out.setdefault(proc, {})[name] = yaml.safe_load(value) if value else ''
    return out


def resolve_perception(mode: str, perception_model: str, mapnet_model: str) -> str:
    """auto -> onnx when both model files exist, else oracle (with a printed notice);
    onnx with a missing file -> ValueError naming it."""
    from multicam_drive.models.runtime import default_mapnet_path, default_perception_path

    files = [Path(perception_model) if perception_model else default_perception_path(),
             Path(mapnet_model) if mapnet_model else default_mapnet_path()]
    missing = [str(f) for f in files if not f.is_file()]
    if mode == 'auto':
        if missing:
            print(f'notice: no trained model ({", ".join(missing)} missing): running the '
                  'ORACLE demo (fusion and control on the simulator\'s exact labels, no '
                  'network). Train and export models, or pass --perception onnx.',
                  file=sys.stderr)
            return 'oracle'
        return 'onnx'
    if mode == 'onnx' and missing:
        raise ValueError(f'--perception onnx: model file {missing[0]} does not exist '
                         '(train + export first, or pass --perception-model/--mapnet-model)')
    return mode


def ros_params_file(params: str | None, directory: Path) -> str:
    """``--params``: None -> config/sim.yaml (when shipped), '' -> none, else that file.
    Validated (raises graph.ConfigError); returns the rcl-readable copy written to
    ``directory`` ('' when there is none)."""
    pf = graph.config_path('sim.yaml') if params is None else \
        (Path(params) if params else None)
    if pf is None or (params is None and not pf.is_file()):
        return ''
    pcfg = graph.load_params_file(pf)
    return str(graph.write_ros_params(pcfg, directory)) if pcfg.ros_params else ''


def _read_json(path: Path) -> dict | None:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def _fail(group: graph.ProcessGroup, name: str, message: str) -> int:
    group.stop(timeout=5.0)
    tail = group.tail(name, 6)
    print(f'error: {name}: {message}' + (f'\n--- last lines of {group.log_path(name)}:\n'
                                          f'{tail}' if tail else ''), file=sys.stderr)
    print('all other processes stopped.', file=sys.stderr)
    return 1


def record_readers(sim: graph.NodeSpec, topics) -> None:
    """The simulator holds its first frame until the bag recorder too has subscribed each of
    ``topics`` that it publishes: one more reader each in its ``wait_topics``."""
    from multicam_drive.graph.wait import parse_wait_topics

    counts = dict(parse_wait_topics(sim.params.get('wait_topics', ''), 1))
    for topic in topics:
        counts[topic] = counts.get(topic, 0) + 1
    sim.params['wait_topics'] = ','.join(f'{k}={n}' for k, n in counts.items())


def sim_record_topics(driver: str, route_source: str) -> list[str]:
    """Of :data:`RECORD_TOPICS` and :data:`RECORD_LABEL_TOPICS`, the ones the simulator
    publishes under those names (its route_map moves to sim/route_map with a path route
    source; cmd_vel is its own with the expert driving)."""
    own = {*(f'{c}/{t}' for c in graph.CAMERAS for t in ('image_raw', 'camera_info')), 'odom',
           'plan', *(('route_map',) if route_source == 'sim' else ()),
           *(('cmd_vel',) if driver == 'expert' else ())}
    return [t for t in (*RECORD_TOPICS, *RECORD_LABEL_TOPICS)
            if t in own or t in RECORD_LABEL_TOPICS]


def start_bag_recorder(bag: Path, logs: Path, env: dict):
    """``multicam-drive bag record`` of :data:`RECORD_TOPICS` and the label topics into
    ``bag``; its output goes to ``logs/bag_record.log``."""
    import subprocess

    logs.mkdir(parents=True, exist_ok=True)
    log = open(logs / 'bag_record.log', 'wb')  # noqa: SIM115 - the process keeps it
    argv = [str(Path(sys.executable).parent / 'multicam-drive'), 'bag', 'record', '--out',
            str(bag), *(f'/{t}' for t in (*RECORD_TOPICS, *RECORD_LABEL_TOPICS))]
    return subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT, env=env,
                            stdin=subprocess.DEVNULL)


def _recorder_subscribed(logs: Path, topic: str) -> bool:
    try:
        text = (logs / 'bag_record.log').read_text(errors='replace')
    except OSError:
        return False
    return f'subscribed /{topic} [' in text


def _required_publishers(perception: str, route_source: str = 'sim') -> tuple[str, ...]:
    """The recorder's inputs that must be matched with a writer before the simulator
    starts: fusion's and the controller's outputs, and with the networks perception's (each
    camera) and route_command's (with a path route source route_command's too: no
    simulator topic shows it is up)."""
    nets = (*(f'{c}/bottom_pixels' for c in graph.CAMERAS), 'command') \
        if perception == 'onnx' else ()
    route = ('command',) if route_source == 'path' and not nets else ()
    return ('indicators', 'cmd_vel') + nets + route


class _BagRecording:
    """The ``--record`` bag recorder process; :meth:`stop` ends it (SIGINT: it drains its
    queues and finishes the bag) and returns its exit status."""

    def __init__(self):
        self.proc = None

    def stop(self) -> int | None:
        import signal
        import subprocess

        if self.proc is None:
            return None
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(RECORD_STOP_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        return self.proc.returncode


def run(args: argparse.Namespace) -> int:
    """Run the demo; 0 when the episode ran to its end and the report was written."""
    recorder = _BagRecording()
    try:
        return _run(args, recorder)
    finally:
        recorder.stop()


def _run(args: argparse.Namespace, recorder: _BagRecording) -> int:
    from tqdm import tqdm

    t_start = time.monotonic()
    out = Path(args.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    bag = Path(args.record).resolve() if args.record else None
    if bag is not None and bag.exists():
        print(f'error: --record {bag}: exists already (a bag is never overwritten)',
              file=sys.stderr)
        return 2
    try:
        extra = parse_params(args.param)
        # the expert drives on the simulator's state: no network runs
        perception = 'oracle' if args.driver == 'expert' else resolve_perception(
            args.perception, args.perception_model, args.mapnet_model)
    except ValueError as exc:
        print(f'error: {exc}', file=sys.stderr)
        return 2
    try:
        params_file = ros_params_file(args.params, out / 'logs')
    except graph.ConfigError as exc:
        print(f'error: {exc}', file=sys.stderr)
        return 2
    for name in ('recording.json', 'frames.npz', 'progress.json', 'metrics.jsonl',
                 'report.json', 'report.md', 'trajectory.png', 'run.mp4', 'view.mcap'):
        (out / name).unlink(missing_ok=True)
    cfg = graph.DemoConfig(seed=args.seed, scenario=args.scenario, task=args.task,
                           duration=args.duration, mode=args.mode, perception=perception,
                           per_camera=args.per_camera, perception_model=args.perception_model,
                           mapnet_model=args.mapnet_model, threads=args.threads,
                           out_dir=str(out), metrics_path=str(out / 'metrics.jsonl'),
                           frame_stride=args.frame_stride, video=not args.no_video,
                           params_file=params_file, extra_params=extra,
                           route_source=args.route_source, view=args.view,
                           view_host=args.view_host, view_port=args.view_port,
                           view_mcap=not args.no_view_mcap, driver=args.driver,
                           domain=args.domain, rig_file=args.rig)
    try:
        specs = graph.sim_graph(cfg)
    except ValueError as exc:
        print(f'error: {exc}', file=sys.stderr)
        return 2
    env = graph.ros_env()
    group = graph.ProcessGroup(out / 'logs', env)
    print(f'demo: {perception} perception, seed {args.seed} {args.scenario}/{args.task}, '
          f'{args.duration:g} s {args.mode}; ROS_DOMAIN_ID={env["ROS_DOMAIN_ID"]}; '
          f'{len(specs)} processes; logs in {out / "logs"}', file=sys.stderr)
    sim = specs[-1]
    if bag is not None:
        record_readers(sim, sim_record_topics(args.driver, args.route_source))
        recorder.proc = start_bag_recorder(bag, out / 'logs', env)
    try:
        for s in specs[:-1]:
            group.start(s)
        # wait until the recorder is matched with fusion + controller (+ perception), and
        # the bag recorder subscribed the controller's cmd_vel
        need = () if args.driver == 'expert' else \
            _required_publishers(perception, args.route_source)
        deadline = time.monotonic() + START_TIMEOUT_S
        while True:
            if (dead := group.unexpected_exit()) is not None:
                name, rc = dead
                return _fail(group, name, f'exited during start-up (exit code {rc})')
            if recorder.proc is not None and recorder.proc.poll() is not None:
                return _fail(group, 'bag_record', f'exited during start-up (exit code '
                             f'{recorder.proc.returncode}; see {out / "logs/bag_record.log"})')
            prog = _read_json(out / 'progress.json') or {}
            pubs = prog.get('publishers', {})
            if all(pubs.get(t, 0) >= 1 for t in need) and (
                    recorder.proc is None or args.driver == 'expert'
                    or _recorder_subscribed(out / 'logs', 'cmd_vel')):
                break
            if time.monotonic() > deadline:
                missing = [t for t in need if pubs.get(t, 0) < 1]
                return _fail(group, 'demo_recorder', f'no publisher of {missing} appeared '
                             f'within {START_TIMEOUT_S:g} s')
            time.sleep(0.2)
        t_sim = time.monotonic()
        group.start(sim)
        bar = tqdm(total=round(args.duration, 1), unit='sim s', desc='demo',
                   bar_format='{l_bar}{bar}| {n:.1f}/{total:.1f} sim s [{elapsed}<'
                   '{remaining}]')
        last_rss = 0.0
        try:
            while sim.name not in group.exited():
                if (dead := group.unexpected_exit((sim.name,))) is not None:
                    name, rc = dead
                    return _fail(group, name, f'exited while the episode ran (exit code {rc})')
                prog = _read_json(out / 'progress.json') or {}
                t = min(float(prog.get('sim_time', 0.0)), args.duration)
                bar.update(max(0.0, round(t, 1) - bar.n))
                if time.monotonic() - last_rss > 1.0:
                    group.sample_rss()
                    last_rss = time.monotonic()
                time.sleep(0.25)
        finally:
            bar.close()
        wall_episode = time.monotonic() - t_sim
        rc = group.procs[sim.name].returncode
        if rc != 0:
            return _fail(group, sim.name, f'the simulator failed (exit code {rc})')
        deadline = time.monotonic() + FINISH_TIMEOUT_S
        while not (_read_json(out / 'progress.json') or {}).get('done') \
                and time.monotonic() < deadline and not group.exited().get('demo_recorder'):
            time.sleep(0.2)
        group.sample_rss()
    except graph.StartError as exc:
        return _fail(group, exc.name, str(exc).split(': ', 1)[1])
    except KeyboardInterrupt:
        group.stop(timeout=5.0)
        print('interrupted: all processes stopped.', file=sys.stderr)
        return 130
    rcs = group.stop(timeout=STOP_TIMEOUT_S)
    killed = [n for n, rc in rcs.items() if rc == -9]
    if bag is not None and (rc := recorder.stop()) != 0:
        print(f'error: the bag recorder failed (exit code {rc}); see '
              f'{out / "logs/bag_record.log"}', file=sys.stderr)
        return 1

    lines = (out / 'metrics.jsonl').read_text().splitlines() \
        if (out / 'metrics.jsonl').is_file() else []
    if not lines:
        print(f'error: sim_vehicle wrote no episode metrics to {out / "metrics.jsonl"}',
              file=sys.stderr)
        return 1
    metrics = json.loads(lines[-1])
    rec = report.load_recording(out)
    meta = {'perception_mode': perception, 'seed': args.seed, 'scenario': args.scenario,
            'task': args.task, 'mode': args.mode, 'duration_s': args.duration,
            'domain': args.domain, 'rig_file': str(Path(args.rig).resolve()) if args.rig else '',
            'ros_domain_id': int(env['ROS_DOMAIN_ID']),
            'command_line': shlex.join(['multicam-drive', 'demo', *sys.argv[2:]])
            if Path(sys.argv[0]).name == 'multicam-drive' else shlex.join(sys.argv),
            'processes': [s.name for s in specs], 'stopped_by_sigkill': killed,
            'wall_time_s': round(wall_episode, 2)}
    rep = report.build_report(metrics, rec, meta, group.rss)
    if bag is not None:
        from multicam_drive.bags.rosbag2 import bag_info

        info = bag_info(bag)
        rep['bag'] = {'path': str(bag), 'duration_s': round(info.duration_s, 3),
                      'messages': {t.name: t.count for t in info.topics}}
    base = report.world_map(args.seed, args.scenario, args.task)
    report.trajectory_png(out / 'trajectory.png', base, rec)
    frames = None if args.no_video else report.load_frames(out)
    if not args.no_video:
        if frames is None:
            print('warning: no frames were recorded: run.mp4 not written', file=sys.stderr)
        else:
            report.write_video(out / 'run.mp4', frames, rec, base, fps=args.fps)
    rep['total_wall_time_s'] = round(time.monotonic() - t_start, 2)
    (out / 'report.json').write_text(json.dumps(rep, indent=2) + '\n')
    report.write_markdown(rep, out / 'report.md')
    if args.json:
        print(json.dumps(rep, indent=2))
    else:
        print(report.format_table(rep))
        print(f'wrote {out}/report.json, report.md, trajectory.png'
              + ('' if args.no_video or frames is None else ', run.mp4'))
    return 0
