"""Params files: reading and validating them.

Params file (``config/robot.yaml``): a normal ROS 2 params YAML (``node: ros__parameters:``;
keys ``name``, ``/name``, ``/ns/name``, ``/**/name`` or ``/**``) plus a ``remap:`` section,
``{process: {from: to}}`` with process one of :data:`ROBOT_PROCESSES` (``left/camera_ingest``,
..., ``drive_controller``). rcl refuses unknown top-level sections, so the nodes get
:func:`ros_params_yaml` (the file without ``remap:``) as their ``--params-file``.
``route_command`` runs only when ``remap:`` names its ``route_map`` source; without one,
fusion's command defaults to go_forward.

Validation reads each node's parameter table (:mod:`multicam_drive.drive_nodes.params`,
ROS-free), the one the node declares from and checks run-time changes against, so the
allowed names, types, ranges and choices are the nodes' own, never a copy.
"""
from __future__ import annotations

import sys
from pathlib import Path

import yaml

from multicam_drive.drive_nodes.params import TABLES, Param, by_name
from multicam_drive.graph.specs import (
    COMMON_PARAMS,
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
    known = {n: s for n, s in schemas.items() if name in s}
    if node is not None and not known:
        raise ConfigError(path, key, f'{node} has no parameter {name!r}; it has '
                          f'{", ".join(sorted(schemas[node]))}')
    for schema in known.values():
        err = schema[name].check(value)
        if err:
            raise ConfigError(path, key, err)


def node_schema(script: str) -> dict[str, Param]:
    """A node's parameters by name (its table in multicam_drive.drive_nodes.params)."""
    return by_name(TABLES[script])
