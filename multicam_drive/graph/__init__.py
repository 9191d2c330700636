"""The node graph as data: which processes (console script + ``--ros-args``) a configuration
starts, and a small supervisor that starts, watches and stops them. ROS-free.

Used by ``multicam-drive demo`` (:func:`sim_graph`: the simulator + every node),
``multicam-drive up`` and ``launch/drive.launch.py`` (both :func:`robot_graph` on a params
file read by :func:`load_robot_config`), so the three always start the same graph.

Params file (``config/robot.yaml``): a normal ROS 2 params YAML (``node: ros__parameters:``;
keys ``name``, ``/name``, ``/ns/name``, ``/**/name`` or ``/**``) plus a ``remap:`` section,
``{process: {from: to}}`` with process one of :data:`ROBOT_PROCESSES` (``left/camera_ingest``,
..., ``drive_controller``). rcl refuses unknown top-level sections, so the nodes get
:func:`ros_params_yaml` (the file without ``remap:``) as their ``--params-file``.
``route_command`` runs only when ``remap:`` names its ``route_map`` source; without one,
fusion's command defaults to go_forward.

Validation reads each node's parameter declarations (``declare(self, 'name', default,
'description', lo, hi)`` calls) from its source with :mod:`ast`, so the allowed names,
types and ranges are the nodes' own, never a copy.
"""
from __future__ import annotations

import ast
import importlib.metadata
import importlib.util
import os
import shlex
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from multicam_drive.core import e2e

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
CONTROLLER_GT_REMAPS: list[tuple[str, str]] = [('center/steering', 'center/gt/steering')]

# The real-robot graph (``up`` and the launch file): process label -> (script, namespace).
ROBOT_PROCESSES: dict[str, tuple[str, str]] = {
    'left/camera_ingest': ('camera_ingest', 'left'),
    'center/camera_ingest': ('camera_ingest', 'center'),
    'right/camera_ingest': ('camera_ingest', 'right'),
    'perception': ('perception', ''),
    'route_command': ('route_command', ''),
    'indicator_fusion': ('indicator_fusion', ''),
    'drive_controller': ('drive_controller', ''),
}
# perception role all reads <cam>/image, which camera_ingest publishes as /<cam>/image.
OPTIONAL_PROCESSES = ('route_command',)
# Nodes a params file may configure (node names; a namespace prefix selects instances).
PARAM_NODES = ('camera_ingest', 'perception', 'route_command', 'indicator_fusion',
               'drive_controller', 'e2e_policy', 'sim_vehicle', 'demo_recorder')
ROBOT_NODES = tuple(dict.fromkeys(script for script, _ in ROBOT_PROCESSES.values()))
NAMESPACES = ('', *CAMERAS)
# String parameters with a fixed set of values (the nodes check them at start-up too).
ENUMS: dict[tuple[str, str], tuple[str, ...]] = {
    ('perception', 'role'): ('left', 'center', 'right', 'all'),
    ('camera_ingest', 'transport'): ('raw', 'compressed'),
    ('sim_vehicle', 'scenario'): ('simple', 'complex'),
    ('sim_vehicle', 'task'): ('no_map', 'with_map', 'avoid'),
    ('sim_vehicle', 'mode'): ('lockstep', 'realtime'),
    ('e2e_policy', 'policy'): e2e.POLICIES,
}
COMMON_PARAMS = ('use_sim_time', 'start_type_description_service')  # every rclpy node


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
    params_file: str = ''               # ROS params file for every process (config/sim.yaml)
    extra_params: dict[str, dict] = field(default_factory=dict)   # process -> {param: v}


def wait_params(topics: dict[str, int], clock_readers: int) -> dict:
    """sim_vehicle holds its first frame until each of ``topics`` has as many matched
    subscribers as its count (the nodes of the graph that read it, a recorder included) and
    /clock ``clock_readers`` (one per sim-time node, :func:`sim_time_nodes`): every reader
    is connected before the first step, so no frame is lost and no watchdog zero steps the
    world while a node is still starting. (A count of 1 is not enough where the recorder
    also reads a topic: a recorder that started first released the demo 1.35 s before
    fusion subscribed, stop 13.) Entries are ``TOPIC=N`` as in ``bag play --subscribers``."""
    counts = {**topics, '/clock': clock_readers}
    return {'wait_subscribers': 1, 'wait_topics': ','.join(
        t if n == 1 else f'{t}={n}' for t, n in counts.items())}


def sim_time_nodes(specs: list[NodeSpec]) -> int:
    """How many of ``specs`` run on sim time, i.e. read /clock."""
    return sum(bool(s.params.get('use_sim_time')) for s in specs)


def parse_topic_count(spec: str, default: int | None = None, minimum: int = 0
                      ) -> tuple[str, int]:
    """``'TOPIC=N'`` -> ``(TOPIC, N)``; a bare ``'TOPIC'`` -> ``(TOPIC, default)`` where a
    default is given. The one reader of this form (``bag play --subscribers``,
    sim_vehicle's ``wait_topics``); raises ValueError naming the bad entry."""
    text = spec.strip()
    topic, sep, n = text.rpartition('=')
    if not sep:
        topic = text
    if not topic or (sep and not (n.isdigit() and int(n) >= minimum)) \
            or (not sep and default is None):
        form = 'TOPIC=N' if default is None else 'TOPIC or TOPIC=N'
        raise ValueError(f'{spec!r} is not {form} with N >= {minimum}')
    return topic, int(n) if sep else default


def parse_wait_topics(text: str, default: int) -> list[tuple[str, int]]:
    """sim_vehicle's ``wait_topics`` (:func:`wait_params`): ``'a,b=2'`` ->
    ``[('a', default), ('b', 2)]``; raises ValueError on a bad entry."""
    try:
        return [parse_topic_count(t, default) for t in text.split(',') if t.strip()]
    except ValueError as exc:
        raise ValueError(f'wait_topics: {exc}') from None


def sim_graph(cfg: DemoConfig) -> list[NodeSpec]:
    """Processes of the demo, in start order (the simulator last)."""
    if cfg.perception not in ('onnx', 'oracle'):
        raise ValueError(f'perception must be onnx or oracle, got {cfg.perception!r}')
    sim_time = {'use_sim_time': True}
    oracle = cfg.perception == 'oracle'
    specs = [NodeSpec('demo_recorder', 'demo_recorder',
                      params={**sim_time, 'out_dir': str(cfg.out_dir),
                              'frame_stride': int(cfg.frame_stride),
                              'keep_images': bool(cfg.video)},
                      remaps=list(GT_REMAPS) if oracle else [])]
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
        specs.append(NodeSpec('route_command', 'route_command', '', rparams))
    specs.append(NodeSpec('indicator_fusion', 'indicator_fusion', '', dict(sim_time),
                          list(GT_REMAPS) if oracle else []))
    specs.append(NodeSpec('drive_controller', 'drive_controller', '',
                          {**sim_time, 'start_enabled': True},
                          list(CONTROLLER_GT_REMAPS) if oracle else []))
    # the simulator is the clock source: its own timers run on wall time
    specs.append(NodeSpec('sim_vehicle', 'sim_vehicle', '', {
        'seed': int(cfg.seed), 'scenario': cfg.scenario, 'task': cfg.task,
        'duration': float(cfg.duration), 'mode': cfg.mode, 'exit_on_done': True,
        'metrics_path': str(cfg.metrics_path),
        **wait_params(sim_watch('ours', oracle, cfg.task, recorder=True),
                      sim_time_nodes(specs))}))
    return _finish(specs, cfg.params_file, cfg.extra_params)


def sim_watch(policy: str, oracle: bool, task: str, recorder: bool) -> dict[str, int]:
    """The simulator topics a graph reads, each with how many of its nodes read it (for
    :func:`wait_params`). ``ours`` / ``sv``: perception reads the cameras (oracle: fusion
    reads the labels, the controller the steering label too), fusion odom; an e2e policy
    reads its cameras (and, oracle with a map, the command label); ``route_command`` (ours
    and sv with the networks, an e2e policy with the networks and a map) the route map; the
    demo's recorder the cameras (oracle: the row labels), the command label,
    odom and episode_metrics."""
    cams = POLICY_CAMERAS[policy]
    e2e_policy = policy in E2E_POLICIES
    if e2e_policy or not oracle:
        w = {e2e.CAMERA_TOPICS[c]: 1 for c in cams}
        if e2e_policy and oracle and task == 'with_map':
            w['gt/command'] = 1
    else:
        w = {**{f'{c}/gt/bottom_pixels': 1 for c in cams}, 'center/gt/steering': 2,
             **{f'{c}/gt/intersection': 1 for c in cams if c != 'center'}, 'gt/command': 1}
    if not e2e_policy:
        w['odom'] = 1
    if not oracle and (task == 'with_map' or not e2e_policy):
        w['route_map'] = 1
    if recorder:
        read = [f'{c}/gt/bottom_pixels' for c in cams] + ['gt/command'] if oracle \
            else [f'{c}/image_raw' for c in cams]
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
    extra_params: dict[str, dict] = field(default_factory=dict)


def _sim_params(cfg: EvalConfig, specs: list[NodeSpec]) -> dict:
    """The simulator's benchmark parameters: the first frame is held until every node of
    ``specs`` that reads a simulator topic is matched (:func:`sim_watch`, :func:`wait_params`),
    so no episode loses its first frames."""
    stereo = cfg.policy == 'dave'
    watch = sim_watch(cfg.policy, cfg.perception == 'oracle', cfg.task, recorder=False)
    p = {'seed': int(cfg.seed), 'scenario': cfg.scenario, 'task': cfg.task,
         'duration': float(cfg.duration), 'mode': cfg.mode, 'exit_on_done': True,
         'metrics_path': str(cfg.metrics_path), **wait_params(watch, sim_time_nodes(specs))}
    if cfg.trajectory_path:
        p['trajectory_path'] = str(cfg.trajectory_path)
    if stereo:
        p['stereo'] = True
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
    sim_time = {'use_sim_time': True}
    oracle = cfg.perception == 'oracle'
    if cfg.policy in ('ours', 'sv'):
        demo = DemoConfig(seed=cfg.seed, scenario=cfg.scenario, task=cfg.task,
                          duration=cfg.duration, mode=cfg.mode, perception=cfg.perception,
                          per_camera=cfg.policy == 'sv',
                          perception_model=cfg.perception_model, mapnet_model=cfg.mapnet_model,
                          threads=cfg.threads, metrics_path=cfg.metrics_path)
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
            if oracle:
                remaps = [('command', 'gt/command')]
            else:
                rparams = {**sim_time, 'threads': 1}
                if cfg.mapnet_model:
                    rparams['model'] = str(cfg.mapnet_model)
                specs.append(NodeSpec('route_command', 'route_command', '', rparams))
        specs.append(NodeSpec('e2e_policy', 'e2e_policy', '', eparams, remaps))
    specs.append(NodeSpec('sim_vehicle', 'sim_vehicle', '', _sim_params(cfg, specs)))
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


def load_robot_config(path: str | Path) -> RobotConfig:
    """Read and validate a params file; raises :class:`ConfigError` naming file and key."""
    return load_params_file(path, ROBOT_NODES, tuple(ROBOT_PROCESSES))


def load_params_file(path: str | Path, nodes: tuple[str, ...] = PARAM_NODES,
                     remap_processes: tuple[str, ...] = ()) -> RobotConfig:
    """Read and validate a params file (node names among ``nodes``, parameter names, types,
    ranges, and a ``remap:`` section for ``remap_processes``); raises :class:`ConfigError`."""
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text())
    except FileNotFoundError:
        raise ConfigError(path, '-', 'no such file') from None
    except yaml.YAMLError as exc:
        raise ConfigError(path, '-', f'not valid YAML: {exc}') from None
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(path, '-', 'the top level must be a mapping of node names')
    remap = data.get('remap') or {}
    ros = {k: v for k, v in data.items() if k != 'remap'}
    if not isinstance(remap, dict):
        raise ConfigError(path, 'remap', 'must map a process to {from: to}')
    for proc, table in remap.items():
        if proc not in remap_processes:
            raise ConfigError(path, f'remap.{proc}', 'unknown process; one of '
                              f'{", ".join(remap_processes) or "(none in this graph)"}')
        if not isinstance(table, dict) or not all(
                isinstance(a, str) and isinstance(b, str) and a and b
                for a, b in table.items()):
            raise ConfigError(path, f'remap.{proc}', 'must map topic names to topic names')
    for key, body in ros.items():
        node = _node_of_key(path, str(key), nodes)
        if not isinstance(body, dict) or set(body) != {'ros__parameters'} \
                or not isinstance(body['ros__parameters'], dict):
            raise ConfigError(path, str(key), 'must contain exactly one mapping, '
                              'ros__parameters')
        for pname, value in body['ros__parameters'].items():
            check_param(path, f'{key}.ros__parameters.{pname}', node, str(pname), value,
                        nodes)
    return RobotConfig(str(path), ros, {p: dict(t) for p, t in remap.items()})


def config_path(name: str) -> Path:
    """A shipped config file: the source tree's ``config/`` (editable install) or the
    installed ``share/multicam_drive/config/``."""
    here = Path(__file__).resolve().parents[1] / 'config' / name
    if here.is_file():
        return here
    return Path(sys.prefix) / 'share' / 'multicam_drive' / 'config' / name


def _node_of_key(path: Path, key: str, nodes: tuple[str, ...]) -> str | None:
    """The node name a params-file key addresses (None for ``/**``)."""
    if key in ('/**', '**'):
        return None
    parts = key.strip('/').split('/')
    name, ns = parts[-1], '/'.join(parts[:-1])
    if name not in nodes:
        raise ConfigError(path, key, f'unknown node {name!r}; one of {", ".join(nodes)}')
    if ns not in (*NAMESPACES, '**'):
        raise ConfigError(path, key, f'unknown namespace {ns!r}; one of left, center, right, '
                          '** (or none)')
    return name


def check_param(path, key: str, node: str | None, name: str, value,
                nodes: tuple[str, ...] = PARAM_NODES) -> None:
    """Raise ConfigError unless ``value`` is a valid ``name`` of ``node`` (None: any of
    ``nodes``)."""
    if name in COMMON_PARAMS:
        if not isinstance(value, bool):
            raise ConfigError(path, key, f'must be true or false, got {value!r}')
        return
    nodes = nodes if node is None else (node,)
    schemas = {n: node_schema(n) for n in nodes}
    known = {n: s for n, s in schemas.items() if s is not None and name in s}
    if node is not None and schemas[node] is not None and not known:
        raise ConfigError(path, key, f'{node} has no parameter {name!r}; it has '
                          f'{", ".join(sorted(schemas[node]))}')
    for n, schema in known.items():
        spec = schema[name]
        err = spec.check(value, ENUMS.get((n, name)))
        if err:
            raise ConfigError(path, key, err)


# ------------------------------------------------------------------- parameter schemas

@dataclass(frozen=True)
class ParamSpec:
    """A declared parameter: its default (hence type) and numeric range, if any."""

    default: object
    lo: float | None = None
    hi: float | None = None

    def check(self, value, choices: tuple[str, ...] | None = None) -> str | None:
        """None if ``value`` fits, else a message saying what is allowed."""
        d = self.default
        if isinstance(d, bool):
            return None if isinstance(value, bool) else f'must be true or false, got {value!r}'
        if isinstance(d, int):
            if isinstance(value, bool) or not isinstance(value, int):
                return f'must be an integer, got {value!r}'
        elif isinstance(d, float):
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                return f'must be a number, got {value!r}'
        elif d is None:
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                return None if self.lo is None else f'must be a number, got {value!r}'
        elif isinstance(d, str):
            if not isinstance(value, str):
                return f'must be a string, got {value!r}'
            if choices and value not in choices:
                return f'must be one of {", ".join(choices)}, got {value!r}'
            return None
        if self.lo is not None and self.hi is not None and not self.lo <= value <= self.hi:
            return f'{value!r} is outside the allowed range [{self.lo:g}, {self.hi:g}]'
        return None


def _num(node: ast.AST) -> object:
    """Evaluate a literal or simple arithmetic on literals (``2**31 - 1``)."""
    if isinstance(node, ast.BinOp):
        a, b = _num(node.left), _num(node.right)
        ops = {ast.Add: lambda: a + b, ast.Sub: lambda: a - b, ast.Mult: lambda: a * b,
               ast.Div: lambda: a / b, ast.Pow: lambda: a ** b}
        if type(node.op) in ops:
            return ops[type(node.op)]()
        raise ValueError('operator')
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.USub):
        return -_num(node.operand)
    return ast.literal_eval(node)


def _module_constants(tree: ast.Module) -> dict[str, object]:
    out = {}
    for stmt in tree.body:
        if isinstance(stmt, ast.Assign) and len(stmt.targets) == 1 \
                and isinstance(stmt.targets[0], ast.Name):
            try:
                out[stmt.targets[0].id] = _num(stmt.value)
            except (ValueError, TypeError, SyntaxError):
                pass
    return out


def schema_from_source(source: str, cls: str | None = None) -> dict[str, ParamSpec]:
    """Parameters declared in a node's source by ``declare(self, name, default, desc,
    lo, hi)`` (multicam_drive.drive_nodes.common.declare); only inside class ``cls`` when given."""
    tree = ast.parse(source)
    consts = _module_constants(tree)
    if cls is not None:
        tree = next((n for n in tree.body if isinstance(n, ast.ClassDef) and n.name == cls),
                    ast.Module(body=[], type_ignores=[]))

    def value(n):
        if isinstance(n, ast.Name) and n.id in consts:
            return consts[n.id]
        return _num(n)

    out: dict[str, ParamSpec] = {}
    for call in ast.walk(tree):
        if not (isinstance(call, ast.Call) and isinstance(call.func, ast.Name)
                and call.func.id == 'declare' and len(call.args) >= 3):
            continue
        args = list(call.args)
        kw = {k.arg: k.value for k in call.keywords}
        try:
            name = value(args[1])
        except (ValueError, TypeError, SyntaxError):
            continue
        try:
            default = value(args[2])
        except (ValueError, TypeError, SyntaxError):
            default = None      # e.g. an imported constant: type unknown, range still checked
        lo_n = args[4] if len(args) > 4 else kw.get('lo')
        hi_n = args[5] if len(args) > 5 else kw.get('hi')
        try:
            lo = None if lo_n is None else float(value(lo_n))
            hi = None if hi_n is None else float(value(hi_n))
        except (ValueError, TypeError, SyntaxError):
            lo = hi = None
        out[str(name)] = ParamSpec(default, lo, hi)
    return out


_SCHEMAS: dict[str, dict[str, ParamSpec] | None] = {}
# Nodes whose class inherits declared parameters: script -> (module, base class).
BASE_PARAMS = {'e2e_policy': ('multicam_drive.drive_nodes.drive_controller', 'SupervisedDriver')}


def node_module(script: str) -> str | None:
    """The module behind a console script (from the installed entry points)."""
    for ep in importlib.metadata.entry_points(group='console_scripts'):
        if ep.name == script:
            return ep.value.split(':')[0]
    return None


def _module_source(module: str) -> str | None:
    try:
        spec = importlib.util.find_spec(module)
    except (ImportError, ValueError):
        spec = None
    if spec is None or not spec.origin or not Path(spec.origin).is_file():
        return None
    return Path(spec.origin).read_text()


def node_schema(script: str) -> dict[str, ParamSpec] | None:
    """Declared parameters of a node, its base class's included (None when its source
    can't be found)."""
    if script not in _SCHEMAS:
        source = _module_source(node_module(script) or f'drive_nodes.{script}')
        schema = None if source is None else schema_from_source(source)
        if schema is not None and script in BASE_PARAMS:
            module, cls = BASE_PARAMS[script]
            base = _module_source(module)
            schema = None if base is None else {**schema_from_source(base, cls), **schema}
        _SCHEMAS[script] = schema
    return _SCHEMAS[script]


def ros_params_yaml(cfg: RobotConfig) -> str:
    """The params file as rcl reads it: the ROS parameters only."""
    return yaml.safe_dump(cfg.ros_params, sort_keys=False, default_flow_style=False)


def write_ros_params(cfg: RobotConfig, directory: str | Path) -> Path:
    """Write :func:`ros_params_yaml` as ``directory/<name>.ros.yaml``; return its path."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    out = directory / (Path(cfg.path).stem + '.ros.yaml')
    out.write_text(f'# generated from {cfg.path} (minus its remap section, which rcl refuses)\n'
                   + ros_params_yaml(cfg))
    return out


def robot_graph(cfg: RobotConfig, ros_params_file: str | Path) -> list[NodeSpec]:
    """The real-robot processes of ``ROBOT_PROCESSES`` with the file's remaps; route_command
    only when the file names a route_map source."""
    specs = []
    for proc, (script, ns) in ROBOT_PROCESSES.items():
        if proc in OPTIONAL_PROCESSES and not cfg.route_map_source:
            continue
        params = {'role': 'all'} if script == 'perception' else {}
        remaps = list(cfg.remaps.get(proc, {}).items())
        if script == 'perception':
            # role all subscribes <cam>/image; camera_ingest publishes /<cam>/image
            remaps = [(f'{c}/image', f'/{c}/image') for c in CAMERAS] + remaps
        specs.append(NodeSpec(proc, script, ns, params, remaps, [str(ros_params_file)]))
    return specs


# ------------------------------------------------------------------- the supervisor

def ros_env(base: dict | None = None, domain_id: int | None = None) -> dict:
    """Environment for node processes: DDS on loopback, a ROS_DOMAIN_ID (the caller's, else
    ``domain_id``, else a random one in 1..100), MUJOCO_GL=egl, unbuffered output."""
    env = dict(os.environ if base is None else base)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = env.get('ROS_AUTOMATIC_DISCOVERY_RANGE') \
        or 'LOCALHOST'
    if not env.get('ROS_DOMAIN_ID'):
        env['ROS_DOMAIN_ID'] = str(domain_id if domain_id is not None
                                   else 1 + (os.getpid() * 7919 + time.time_ns()) % 100)
    env.setdefault('MUJOCO_GL', 'egl')
    env['PYTHONUNBUFFERED'] = '1'
    env.setdefault('OMP_NUM_THREADS', '1')
    return env


class StartError(RuntimeError):
    """A node could not be started or died; names it."""

    def __init__(self, name: str, message: str):
        super().__init__(f'{name}: {message}')
        self.name = name


def rss_mb(pid: int) -> float | None:
    """Resident set size (VmRSS) of a live process in MiB, from /proc."""
    try:
        for line in Path(f'/proc/{pid}/status').read_text().splitlines():
            if line.startswith('VmRSS:'):
                return int(line.split()[1]) / 1024.0
    except (OSError, ValueError, IndexError):
        return None
    return None


class ProcessGroup:
    """Start node processes (output to ``log_dir/<name>.log``), watch them, stop them."""

    def __init__(self, log_dir: str | Path, env: dict | None = None,
                 bin_dir: str | Path | None = None):
        self.log_dir = Path(log_dir)
        self.env = ros_env() if env is None else env
        self.bin_dir = Path(sys.executable).parent if bin_dir is None else Path(bin_dir)
        self.procs: dict[str, subprocess.Popen] = {}
        self.specs: dict[str, NodeSpec] = {}
        self.rss: dict[str, float] = {}
        self._logs = {}

    def log_path(self, name: str) -> Path:
        return self.log_dir / (name.replace('/', '_') + '.log')

    def start(self, spec: NodeSpec) -> subprocess.Popen:
        argv = spec.argv(self.bin_dir)
        if not Path(argv[0]).exists():
            raise StartError(spec.name, f'console script {spec.script!r} is not installed '
                             f'({argv[0]} missing; pip install -e . ?)')
        self.log_dir.mkdir(parents=True, exist_ok=True)
        log = open(self.log_path(spec.name), 'wb')  # noqa: SIM115 - closed in stop()
        proc = subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT, env=self.env,
                                stdin=subprocess.DEVNULL)
        self.procs[spec.name], self.specs[spec.name], self._logs[spec.name] = proc, spec, log
        return proc

    def exited(self) -> dict[str, int]:
        """Processes that have ended: name -> return code."""
        return {n: p.returncode for n, p in self.procs.items() if p.poll() is not None}

    def unexpected_exit(self, expected: tuple[str, ...] = ()) -> tuple[str, int] | None:
        """The first process that ended other than those ``expected`` to: (name, code)."""
        return next(((n, rc) for n, rc in self.exited().items() if n not in expected), None)

    def sample_rss(self) -> None:
        """Record each live process's current VmRSS (kept after it exits)."""
        for n, p in self.procs.items():
            if p.poll() is None:
                v = rss_mb(p.pid)
                if v is not None:
                    self.rss[n] = round(v, 1)

    def tail(self, name: str, lines: int = 8) -> str:
        try:
            text = self.log_path(name).read_text(errors='replace')
        except OSError:
            return ''
        return '\n'.join(text.rstrip().splitlines()[-lines:])

    def stop(self, timeout: float = 10.0) -> dict[str, int]:
        """SIGINT to every live process, SIGKILL to those still running after ``timeout``."""
        for p in self.procs.values():
            if p.poll() is None:
                try:
                    p.send_signal(signal.SIGINT)
                except ProcessLookupError:
                    pass
        deadline = time.monotonic() + timeout
        for p in self.procs.values():
            try:
                p.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(5)
        for log in self._logs.values():
            log.close()
        return {n: p.returncode for n, p in self.procs.items()}
