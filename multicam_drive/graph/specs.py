"""The node graph as data: which processes (console script + ``--ros-args``) a configuration
starts. Used by ``multicam-drive demo`` (:func:`sim_graph`), ``multicam-drive evaluate``
(:func:`eval_graph`), ``multicam-drive up`` and ``launch/drive.launch.py`` (both
:func:`robot_graph` on a params file), so they always start the same graph."""
from __future__ import annotations

import re
import shlex
import sys
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from multicam_drive.core import e2e
from multicam_drive.drive_nodes.params import SIM_DOMAINS, TABLES
from multicam_drive.graph.wait import wait_params

CAMERAS = ('left', 'center', 'right')

# Oracle mode: fusion (and the recorder) read the simulator's exact labels instead of the
# networks' outputs (as in test/test_closed_loop_sim.py).
GT_REMAPS: list[tuple[str, str]] = [
    *[(f'{c}/bottom_pixels', f'{c}/gt/bottom_pixels') for c in ('center', 'left', 'right')],
    ('center/steering', 'center/gt/steering'),
    ('left/intersection', 'left/gt/intersection'),
    ('right/intersection', 'right/gt/intersection'),
    ('command', 'gt/command'),
]

# Where route_command's route map comes from: the simulator's own crop ('sim') or
# route_map_from_path drawing it from the simulator's plan ('path'), the simulator's crop
# then moved off route_map so that it cannot reach route_command.
ROUTE_SOURCES = ('sim', 'path')
SIM_PATH_REMAPS: list[tuple[str, str]] = [('route_map', 'sim/route_map')]

# The real-robot graph (``up`` and the launch file): process label -> (script, namespace).
ROBOT_PROCESSES: dict[str, tuple[str, str]] = {
    'left/camera_ingest': ('camera_ingest', 'left'),
    'center/camera_ingest': ('camera_ingest', 'center'),
    'right/camera_ingest': ('camera_ingest', 'right'),
    'perception': ('perception', ''),
    'route_map_from_path': ('route_map_from_path', ''),
    'route_command': ('route_command', ''),
    'indicator_fusion': ('indicator_fusion', ''),
    'drive_controller': ('drive_controller', ''),
}
# perception role all reads <cam>/image, which camera_ingest publishes as /<cam>/image.
# route_map_from_path starts when the remaps file names its plan source (a nav2 global plan),
# route_command when it names a route_map source or route_map_from_path draws one
OPTIONAL_PROCESSES = ('route_map_from_path', 'route_command')
# Nodes a params file may configure (node names; a namespace prefix selects instances):
# every node with a parameter table.
PARAM_NODES = tuple(TABLES)
ROBOT_NODES = tuple(dict.fromkeys(script for script, _ in ROBOT_PROCESSES.values()))
NAMESPACES = ('', *CAMERAS)
COMMON_PARAMS = ('use_sim_time', 'start_type_description_service')  # every rclpy node
NAMESPACE_RE = re.compile(r'[A-Za-z_][A-Za-z0-9_]*(/[A-Za-z_][A-Za-z0-9_]*)*')


class ConfigError(ValueError):
    """A bad params file: names the file and the key."""

    def __init__(self, path: str | Path, key: str, message: str):
        super().__init__(f'{path}: {key}: {message}')
        self.path, self.key = str(path), key


@dataclass
class NodeSpec:
    """One node process: console script, namespace, parameters, remaps, params files."""

    name: str                       # unique process label, e.g. 'left/camera_ingest'
    script: str                     # console script (setup.py NODES)
    namespace: str = ''
    params: dict = field(default_factory=dict)
    remaps: list[tuple[str, str]] = field(default_factory=list)
    params_files: list[str] = field(default_factory=list)

    def ros_args(self) -> list[str]:
        """The ``--ros-args`` part of the command line."""
        out = ['--ros-args']
        if self.namespace:
            out += ['-r', f'__ns:=/{self.namespace}']
        for f in self.params_files:
            out += ['--params-file', str(f)]
        for k, v in self.params.items():
            out += ['-p', f'{k}:={_param_text(v)}']
        for a, b in self.remaps:
            out += ['-r', f'{a}:={b}']
        return out

    def argv(self, bin_dir: str | Path | None = None) -> list[str]:
        """Full command line; ``bin_dir`` defaults to this interpreter's scripts folder."""
        bin_dir = Path(sys.executable).parent if bin_dir is None else Path(bin_dir)
        return [str(bin_dir / self.script), *self.ros_args()]

    def shell(self, bin_dir: str | Path | None = None) -> str:
        return shlex.join(self.argv(bin_dir))


def _param_text(v) -> str:
    if isinstance(v, bool):
        return 'true' if v else 'false'
    return str(v)


# ------------------------------------------------------------------- the simulator graph

@dataclass
class DemoConfig:
    """What ``multicam-drive demo`` runs."""

    seed: int = 0
    scenario: str = 'complex'
    task: str = 'with_map'
    duration: float = 120.0
    mode: str = 'lockstep'
    perception: str = 'oracle'          # 'onnx' | 'oracle' (auto is resolved by the caller)
    per_camera: bool = False
    perception_model: str = ''
    mapnet_model: str = ''
    threads: int = 1
    out_dir: str = '.'
    metrics_path: str = ''
    frame_stride: int = 2               # the recorder keeps every n-th camera triple
    video: bool = True
    route_source: str = 'sim'           # route_map: the simulator's crop, or 'path': drawn
    #                                     by route_map_from_path from its plan and odom
    params_file: str = ''               # ROS params file for every process (config/sim.yaml)
    extra_params: dict[str, dict] = field(default_factory=dict)   # process -> {param: v}
    view: bool = False                  # add the live_view process (Foxglove WebSocket)
    view_host: str = '127.0.0.1'
    view_port: int = 8765
    view_mcap: bool = True              # the live view records <out_dir>/view.mcap
    driver: str = 'networks'            # DRIVERS: who publishes cmd_vel
    domain: str = 'default'             # the simulator's look (multicam_drive.sim.domain)
    rig_file: str = ''                  # rig file: the simulator renders it, perception and
    #                                     indicator_fusion are given it (as `up --rig`)


# Who drives the demo: the node graph (perception ... drive_controller), or the simulator's
# privileged expert publishing cmd_vel where a person's joystick would (a recorded drive to
# label from, multicam-drive dataset from-bag)
DRIVERS = ('networks', 'expert')


def sim_time_nodes(specs: list[NodeSpec]) -> int:
    """How many of ``specs`` run on sim time, i.e. read /clock."""
    return sum(bool(s.params.get('use_sim_time')) for s in specs)


def _check_route_source(source: str) -> None:
    if source not in ROUTE_SOURCES:
        raise ValueError(f'route_source must be one of {", ".join(ROUTE_SOURCES)}, got '
                         f'{source!r}')


def sim_graph(cfg: DemoConfig) -> list[NodeSpec]:
    """Processes of the demo, in start order (the simulator last)."""
    if cfg.perception not in ('onnx', 'oracle'):
        raise ValueError(f'perception must be onnx or oracle, got {cfg.perception!r}')
    _check_route_source(cfg.route_source)
    if cfg.driver not in DRIVERS:
        raise ValueError(f'driver must be one of {", ".join(DRIVERS)}, got {cfg.driver!r}')
    if cfg.driver == 'expert':
        return _expert_graph(cfg)
    sim_time = {'use_sim_time': True}
    oracle = cfg.perception == 'oracle'
    path = cfg.route_source == 'path'
    # from a path MapNet gives the command even with oracle perception: the command label
    # would bypass the route map under test
    gt_remaps = [r for r in GT_REMAPS if not (path and r[0] == 'command')]
    specs = [NodeSpec('demo_recorder', 'demo_recorder',
                      params={**sim_time, 'out_dir': str(cfg.out_dir),
                              'frame_stride': int(cfg.frame_stride),
                              'keep_images': bool(cfg.video)},
                      remaps=gt_remaps if oracle else [])]
    if not oracle:
        pparams = {**sim_time, 'threads': int(cfg.threads)}
        if cfg.perception_model:
            pparams['model'] = str(cfg.perception_model)
        if cfg.per_camera:
            specs += [NodeSpec(f'{c}/perception', 'perception', c,
                               {**pparams, 'role': c}, [('image', 'image_raw')])
                      for c in CAMERAS]
        else:
            specs.append(NodeSpec('perception', 'perception', '', {**pparams, 'role': 'all'},
                                  [(f'{c}/image', f'{c}/image_raw') for c in CAMERAS]))
        rparams = {**sim_time, 'threads': 1}
        if cfg.mapnet_model:
            rparams['model'] = str(cfg.mapnet_model)
        if not path:
            specs.append(NodeSpec('route_command', 'route_command', '', rparams))
    if path:
        specs += path_route_specs(cfg.mapnet_model)
    specs.append(NodeSpec('indicator_fusion', 'indicator_fusion', '', dict(sim_time),
                          list(gt_remaps) if oracle else []))
    specs.append(NodeSpec('drive_controller', 'drive_controller', '',
                          {**sim_time, 'start_enabled': True}))
    if cfg.view:
        # the run's channels in an MCAP file next to its report: it opens in the same layout
        specs.append(live_view_spec(cfg.view_host, cfg.view_port, sim=True,
                                    gt_remaps=gt_remaps if oracle else None,
                                    mcap=str(Path(cfg.out_dir) / 'view.mcap')
                                    if cfg.view_mcap else ''))
    # the rig the simulator renders is the one perception and fusion measure with, given
    # as on a robot (robot_graph's rig_file)
    rig = _rig_path(cfg.rig_file, False)
    for s in specs:
        if rig and s.script in RIG_NODES:
            s.params['rig_file'] = rig
    # the simulator is the clock source: its own timers run on wall time
    specs.append(NodeSpec('sim_vehicle', 'sim_vehicle', '', {
        'seed': int(cfg.seed), 'scenario': cfg.scenario, 'task': cfg.task,
        'duration': float(cfg.duration), 'mode': cfg.mode, 'exit_on_done': True,
        'metrics_path': str(cfg.metrics_path), **sim_look(cfg.domain, cfg.rig_file),
        # the map view is rendered only while someone subscribes to it (the live view)
        **({'publish_top_down': True} if cfg.view else {}),
        **wait_params(sim_watch('ours', oracle, cfg.task, recorder=True,
                                route_source=cfg.route_source), sim_time_nodes(specs))},
        list(SIM_PATH_REMAPS) if path else []))
    return _finish(specs, cfg.params_file, cfg.extra_params)


def _expert_graph(cfg: DemoConfig) -> list[NodeSpec]:
    """The demo recorder and the simulator with its expert driving (``expert_drive``): no
    network, fusion or controller runs, cmd_vel comes from the simulator itself."""
    specs = [NodeSpec('demo_recorder', 'demo_recorder',
                      params={'use_sim_time': True, 'out_dir': str(cfg.out_dir),
                              'frame_stride': int(cfg.frame_stride),
                              'keep_images': bool(cfg.video)})]
    # the recorder reads the cameras, odom, episode_metrics; the simulator its own cmd_vel
    watch = {**{f'{c}/image_raw': 1 for c in CAMERAS}, 'odom': 1, 'episode_metrics': 1,
             'cmd_vel': 1}
    specs.append(NodeSpec('sim_vehicle', 'sim_vehicle', '', {
        'seed': int(cfg.seed), 'scenario': cfg.scenario, 'task': cfg.task,
        'duration': float(cfg.duration), 'mode': cfg.mode, 'exit_on_done': True,
        'metrics_path': str(cfg.metrics_path), 'expert_drive': True,
        **sim_look(cfg.domain, cfg.rig_file), **wait_params(watch, sim_time_nodes(specs))}))
    return _finish(specs, cfg.params_file, cfg.extra_params)


def sim_look(domain: str = 'default', rig_file: str = '') -> dict:
    """sim_vehicle's ``domain`` and ``rig_file`` parameters (only where not the default):
    the world's look and the cameras it renders. The rig file is checked here and given
    as an absolute path (:func:`_rig_path`)."""
    if domain not in SIM_DOMAINS:
        raise ValueError(f'domain must be one of {", ".join(SIM_DOMAINS)}, got {domain!r}')
    rig = _rig_path(rig_file, False)
    return {**({'domain': domain} if domain != 'default' else {}),
            **({'rig_file': rig} if rig else {})}


# The live view's topics a robot graph's remaps file may move (camera_ingest's image output
# is in the camera's namespace, so the view finds it under the same relative name)
VIEW_REMAPPABLE = ('odom', 'cmd_vel', 'route_map', 'plan', 'command', 'indicators')


def live_view_spec(host: str = '127.0.0.1', port: int = 8765, sim: bool = False,
                   gt_remaps: list[tuple[str, str]] | None = None,
                   graph: list[NodeSpec] | None = None, mcap: str = '') -> NodeSpec:
    """The live_view process (Foxglove WebSocket server, docs/live_view.md). ``sim``: on sim
    time, reading the simulator's camera topics (``<cam>/image_raw``); ``gt_remaps`` (the
    oracle graph): the label topics instead of perception's, and the scans drawn from the
    label rows, since no perception runs to publish them. On a robot it reads
    ``<cam>/image`` (camera_ingest's output). ``graph``: the robot graph it watches; a
    node's remap of a topic the view reads (fusion's odom, the controller's cmd_vel) is the
    view's too, so it shows what the graph reads and writes, not an unremapped name.
    ``mcap``: also record every channel to that file (the layout opens it)."""
    params: dict = {'host': str(host), 'port': int(port)}
    if mcap:
        params['mcap'] = str(mcap)
    remaps: list[tuple[str, str]] = []
    for spec in graph or []:
        for src, dst in spec.remaps:
            if src in VIEW_REMAPPABLE and src not in dict(remaps):
                remaps.append((src, dst))
    if sim:
        params['use_sim_time'] = True
        remaps += [(f'{c}/image', f'{c}/image_raw') for c in CAMERAS]
    if gt_remaps is not None:
        params['scan_from_rows'] = True
        remaps += list(gt_remaps)
    return NodeSpec('live_view', 'live_view', '', params, remaps)


def path_route_specs(mapnet_model: str = '') -> list[NodeSpec]:
    """route_map_from_path (the simulator's plan + odom -> route_map) and route_command
    reading it: the robot's way to MapNet's command from a global plan."""
    rparams = {'use_sim_time': True, 'threads': 1}
    if mapnet_model:
        rparams['model'] = str(mapnet_model)
    return [NodeSpec('route_command', 'route_command', '', rparams),
            NodeSpec('route_map_from_path', 'route_map_from_path', '', {'use_sim_time': True})]


def sim_watch(policy: str, oracle: bool, task: str, recorder: bool,
              route_source: str = 'sim') -> dict[str, int]:
    """The simulator topics a graph reads, each with how many of its nodes read it (for
    :func:`wait_params`). ``ours`` / ``sv``: perception reads the cameras (oracle: fusion
    reads the labels), fusion odom; an e2e policy
    reads its cameras (and, oracle with a map, the command label); ``route_command`` (ours
    and sv with the networks, an e2e policy with the networks and a map) the route map; the
    demo's recorder the cameras (oracle: the row labels), the command label,
    odom and episode_metrics. ``route_source='path'``: route_map_from_path reads plan and
    odom instead of route_command the simulator's route map (and MapNet's command replaces
    the command label)."""
    cams = POLICY_CAMERAS[policy]
    e2e_policy = policy in E2E_POLICIES
    if e2e_policy or not oracle:
        w = {e2e.CAMERA_TOPICS[c]: 1 for c in cams}
        if e2e_policy and oracle and task == 'with_map':
            w['gt/command'] = 1
    else:
        w = {**{f'{c}/gt/bottom_pixels': 1 for c in cams}, 'center/gt/steering': 1,
             **{f'{c}/gt/intersection': 1 for c in cams if c != 'center'}, 'gt/command': 1}
    if not e2e_policy:
        w['odom'] = 1
    path = route_source == 'path' and (task == 'with_map' or not e2e_policy)
    if path:
        w.pop('gt/command', None)
        w['plan'] = 1
        w['odom'] = w.get('odom', 0) + 1
    elif not oracle and (task == 'with_map' or not e2e_policy):
        w['route_map'] = 1
    if recorder:
        read = [f'{c}/gt/bottom_pixels' for c in cams] + ([] if path else ['gt/command']) \
            if oracle else [f'{c}/image_raw' for c in cams]
        for t in [*read, 'odom']:
            w[t] = w.get(t, 0) + 1
        # episode_metrics has no other reader: a recorder that starts late on a loaded
        # machine would otherwise miss a short episode's metrics
        w['episode_metrics'] = 1
    return w


def _finish(specs: list[NodeSpec], params_file: str, extra_params: dict[str, dict]
            ) -> list[NodeSpec]:
    """Give every process the params file and apply ``--param PROC.NAME=VALUE`` extras."""
    for s in specs:
        s.params_files = [str(params_file)] if params_file else []
    by_name = {s.name: s for s in specs}
    for proc, extra in extra_params.items():
        if proc not in by_name:
            raise ValueError(f'--param: no process {proc!r} in this graph '
                             f'(have: {", ".join(by_name)})')
        by_name[proc].params.update(extra)
    return specs


# ------------------------------------------------------------------- the benchmark graphs

# ``multicam-drive evaluate``: ours (three cameras), sv (our pipeline on the center camera
# alone: fusion's center-only rule) and the end-to-end baselines (multicam_drive.core.e2e).
E2E_POLICIES = e2e.POLICIES
EVAL_POLICIES = ('ours', 'sv', *E2E_POLICIES)
# the simulator cameras each graph reads (for wait_subscribers)
POLICY_CAMERAS: dict[str, tuple[str, ...]] = {
    'ours': CAMERAS, 'sv': ('center',), **{p: e2e.SPECS[p].cameras for p in E2E_POLICIES}}


@dataclass
class EvalConfig:
    """One benchmark episode: a policy on one world."""

    policy: str = 'ours'
    seed: int = 0
    scenario: str = 'complex'
    task: str = 'with_map'              # no_map | with_map | avoid
    duration: float = 120.0
    mode: str = 'lockstep'
    perception: str = 'onnx'            # onnx | oracle (ours/sv: exact labels; e2e: the
    #                                     simulator's route command instead of MapNet)
    model: str = ''                     # e2e policy ONNX (default e2e_<policy>.onnx)
    perception_model: str = ''
    mapnet_model: str = ''
    threads: int = 1
    metrics_path: str = ''
    trajectory_path: str = ''
    params_file: str = ''
    obstacle_kind: str = ''             # task avoid
    obstacle_distance: float = 0.0
    route_source: str = 'sim'           # sim | path (DemoConfig.route_source)
    distractors: bool = False           # the lane-keeping distractor worlds (sim_vehicle)
    domain: str = 'default'             # DemoConfig.domain, DemoConfig.rig_file
    rig_file: str = ''
    extra_params: dict[str, dict] = field(default_factory=dict)


def _sim_params(cfg: EvalConfig, specs: list[NodeSpec]) -> dict:
    """The simulator's benchmark parameters: the first frame is held until every node of
    ``specs`` that reads a simulator topic is matched (:func:`sim_watch`, :func:`wait_params`),
    so no episode loses its first frames."""
    stereo = cfg.policy == 'dave'
    watch = sim_watch(cfg.policy, cfg.perception == 'oracle', cfg.task, recorder=False,
                      route_source=cfg.route_source)
    p = {'seed': int(cfg.seed), 'scenario': cfg.scenario, 'task': cfg.task,
         'duration': float(cfg.duration), 'mode': cfg.mode, 'exit_on_done': True,
         'metrics_path': str(cfg.metrics_path), **sim_look(cfg.domain, cfg.rig_file),
         **wait_params(watch, sim_time_nodes(specs))}
    if cfg.trajectory_path:
        p['trajectory_path'] = str(cfg.trajectory_path)
    if stereo:
        p['stereo'] = True
    if cfg.distractors:
        p['distractors'] = True
    if cfg.task == 'avoid':
        p['obstacle_kind'] = cfg.obstacle_kind
        p['obstacle_distance'] = float(cfg.obstacle_distance)
    return p


def eval_graph(cfg: EvalConfig) -> list[NodeSpec]:
    """Processes of one benchmark episode, in start order (the simulator last).

    ``ours``: the demo's graph (:func:`sim_graph`, three-camera perception) without the
    recorder; ``sv``: the same with one perception process, role center (no side results, so
    fusion uses its center-only rule from the first frame); an e2e policy: ``e2e_policy``
    (+ ``route_command`` with the map) and the simulator (``stereo:=true`` for dave)."""
    if cfg.policy not in EVAL_POLICIES:
        raise ValueError(f'unknown policy {cfg.policy!r}; one of {", ".join(EVAL_POLICIES)}')
    _check_route_source(cfg.route_source)
    sim_time = {'use_sim_time': True}
    oracle = cfg.perception == 'oracle'
    if cfg.policy in ('ours', 'sv'):
        demo = DemoConfig(seed=cfg.seed, scenario=cfg.scenario, task=cfg.task,
                          duration=cfg.duration, mode=cfg.mode, perception=cfg.perception,
                          per_camera=cfg.policy == 'sv',
                          perception_model=cfg.perception_model, mapnet_model=cfg.mapnet_model,
                          threads=cfg.threads, metrics_path=cfg.metrics_path,
                          route_source=cfg.route_source, domain=cfg.domain,
                          rig_file=cfg.rig_file)
        specs = [s for s in sim_graph(demo)[:-1] if s.script != 'demo_recorder']
        if cfg.policy == 'sv':
            specs = [s for s in specs if s.name not in ('left/perception', 'right/perception')]
            side = {f'{c}/{t}' for c in ('left', 'right') for t in ('bottom_pixels',
                                                                    'intersection')}
            for s in specs:
                s.remaps = [(a, b) for a, b in s.remaps if a not in side]
    else:
        specs = []
        eparams = {**sim_time, 'policy': cfg.policy, 'threads': int(cfg.threads),
                   'start_enabled': True}
        if cfg.model:
            eparams['model'] = str(cfg.model)
        remaps = []
        if cfg.task == 'with_map':
            if cfg.route_source == 'path':
                specs += path_route_specs(cfg.mapnet_model)
            elif oracle:
                remaps = [('command', 'gt/command')]
            else:
                rparams = {**sim_time, 'threads': 1}
                if cfg.mapnet_model:
                    rparams['model'] = str(cfg.mapnet_model)
                specs.append(NodeSpec('route_command', 'route_command', '', rparams))
        specs.append(NodeSpec('e2e_policy', 'e2e_policy', '', eparams, remaps))
    path = cfg.route_source == 'path' and any(s.script == 'route_map_from_path' for s in specs)
    specs.append(NodeSpec('sim_vehicle', 'sim_vehicle', '', _sim_params(cfg, specs),
                          list(SIM_PATH_REMAPS) if path else []))
    return _finish(specs, cfg.params_file, cfg.extra_params)


# ------------------------------------------------------------------- the robot graph

@dataclass
class RobotConfig:
    """A validated params file: its ROS parameters and its ``remap:`` section."""

    path: str
    ros_params: dict                       # the file without ``remap:``
    remaps: dict[str, dict[str, str]]      # process -> {from: to}

    @property
    def route_map_source(self) -> str | None:
        return self.remaps.get('route_command', {}).get('route_map')

    @property
    def plan_source(self) -> str | None:
        return self.remaps.get('route_map_from_path', {}).get('plan')

    def direct_cameras(self) -> tuple[str, ...]:
        """Cameras whose perception input (``<cam>/image``) the remaps file sends straight
        to a driver's topic: their camera_ingest would feed nothing, so it does not start
        (the small-computer graph, docs/speed.md)."""
        return tuple(c for c in CAMERAS if f'{c}/image' in self.remaps.get('perception', {}))

    @property
    def routed(self) -> bool:
        """Whether route_command runs: a route map from the robot, or one drawn from a plan."""
        return bool(self.route_map_source or self.plan_source)


def ros_params_yaml(cfg: RobotConfig) -> str:
    """The params file as rcl reads it: the ROS parameters only."""
    return yaml.safe_dump(cfg.ros_params, sort_keys=False, default_flow_style=False)


def write_ros_params(cfg: RobotConfig, directory: str | Path) -> Path:
    """Write :func:`ros_params_yaml` as ``directory/<name>.ros.yaml``; return its path."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    out = directory / (Path(cfg.path).stem + '.ros.yaml')
    out.write_text(f'# generated from {cfg.path}, validated against the nodes\' tables\n'
                   + ros_params_yaml(cfg))
    return out


def robot_graph(cfg: RobotConfig, ros_params_file: str | Path, namespace: str = '',
                use_sim_time: bool = False, rig_file: str | Path | None = None,
                publish_rig_tf: bool = False) -> list[NodeSpec]:
    """The real-robot processes of ``ROBOT_PROCESSES`` with the remaps file's remaps;
    route_map_from_path only when that file names its plan source, route_command only when
    it names a route_map source or route_map_from_path runs, ``<cam>/camera_ingest`` only
    when perception's ``<cam>/image`` is not remapped to a driver. ``namespace`` goes in front
    of every node's own (``robot1`` -> ``/robot1/left/camera_ingest``, ``/robot1/perception``);
    ``use_sim_time`` sets that parameter on every node. ``rig_file`` (docs/rig.md, checked
    here) goes to perception and indicator_fusion as their ``rig_file``; ``publish_rig_tf``
    adds rig_tf, which publishes that rig on /tf_static (it needs tf2_ros, a ROS install)."""
    push = namespace.strip('/')
    if push and not NAMESPACE_RE.fullmatch(push):
        raise ValueError(f'namespace {namespace!r}: ROS names are letters, digits and _ '
                         'between /, not starting with a digit')
    rig = _rig_path(rig_file, publish_rig_tf)
    specs = []
    direct = cfg.direct_cameras()
    for proc, (script, own) in ROBOT_PROCESSES.items():
        if proc == 'route_map_from_path' and not cfg.plan_source:
            continue
        if proc == 'route_command' and not cfg.routed:
            continue
        if script == 'camera_ingest' and own in direct:
            continue
        ns = '/'.join(n for n in (push, own) if n)
        # perception (role all) subscribes <cam>/image relative to its namespace, where
        # camera_ingest in namespace <cam> publishes image: no remap, so a namespace pushed in
        # front of the whole graph (the launch file's namespace:=) keeps them connected
        params = {'role': 'all'} if script == 'perception' else {}
        if rig and script in RIG_NODES:
            params['rig_file'] = rig
        if use_sim_time:
            params['use_sim_time'] = True
        remaps = list(cfg.remaps.get(proc, {}).items())
        specs.append(NodeSpec(proc, script, ns, params, remaps, [str(ros_params_file)]))
    if publish_rig_tf:
        params = {'rig_file': rig, **({'use_sim_time': True} if use_sim_time else {})}
        specs.append(NodeSpec('rig_tf', 'rig_tf', push, params, [], [str(ros_params_file)]))
    return specs


# the robot nodes that take a rig file (drive_nodes.params.RIG)
RIG_NODES = ('perception', 'indicator_fusion')


def _rig_path(rig_file: str | Path | None, publish_rig_tf: bool) -> str:
    """The rig file as an absolute path after checking it (multicam_drive.core.rig raises
    RigError, a ValueError, naming the key); '' for none."""
    if not rig_file:
        if publish_rig_tf:
            raise ValueError('publishing the rig on /tf_static needs a rig file (docs/rig.md; '
                             'config/rig_sim.yaml is the simulated one)')
        return ''
    from multicam_drive.core.rig import load_rig

    load_rig(rig_file)
    return str(Path(rig_file).resolve())


# ------------------------------------------------------------------- the supervisor
