"""Params files: reading and validating them.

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
import sys
from dataclasses import dataclass
from pathlib import Path

import yaml

from multicam_drive.graph.specs import (
    COMMON_PARAMS,
    ENUMS,
    NAMESPACES,
    PARAM_NODES,
    ROBOT_NODES,
    ROBOT_PROCESSES,
    ConfigError,
    RobotConfig,
)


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
