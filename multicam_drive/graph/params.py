"""Params files: reading and validating them.

Params file (``config/robot.yaml``): a plain ROS 2 params YAML (``node: ros__parameters:``;
keys ``name``, ``/name``, ``/ns/name``, ``/**/name`` or ``/**``), the file every node reads
with ``--ros-args --params-file``; so it holds parameters only (rcl aborts a node on any other
top-level section).
Remaps file (``config/robot_remaps.yaml``): ``{process: {from: to}}`` with process one of
:data:`ROBOT_PROCESSES` (``left/camera_ingest``, ..., ``drive_controller``), read by ``up``
and the launch file. ``route_command`` runs only when it names route_command's ``route_map``
source; without one, fusion's command defaults to go_forward.

Validation reads each node's parameter table (:mod:`multicam_drive.drive_nodes.params`,
ROS-free), the one the node declares from and checks run-time changes against, so the
allowed names, types, ranges and choices are the nodes' own, never a copy.
"""
from __future__ import annotations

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
from multicam_drive.share import share_dir

# the shipped remaps file, used when a robot start names none
REMAPS_FILE = 'robot_remaps.yaml'


def load_robot_config(path: str | Path, remaps: str | Path | None = None) -> RobotConfig:
    """Read and validate a robot's params file and its remaps file (None: the shipped
    ``config/robot_remaps.yaml``); raises :class:`ConfigError` naming file and key."""
    cfg = load_params_file(path, ROBOT_NODES)
    return RobotConfig(cfg.path, cfg.ros_params,
                       load_remaps(config_path(REMAPS_FILE) if remaps is None else remaps))


def load_remaps(path: str | Path) -> dict[str, dict[str, str]]:
    """Read and validate a remaps file, ``{process: {from: to}}`` with the processes of
    :data:`ROBOT_PROCESSES`; raises :class:`ConfigError` naming file and key."""
    path = Path(path)
    data = _read_mapping(path)
    for proc, table in data.items():
        if proc not in ROBOT_PROCESSES:
            raise ConfigError(path, str(proc), 'unknown process; one of '
                              f'{", ".join(ROBOT_PROCESSES)}')
        if not isinstance(table, dict) or not all(
                isinstance(a, str) and isinstance(b, str) and a and b
                for a, b in table.items()):
            raise ConfigError(path, str(proc), 'must map topic names to topic names')
    return {p: dict(t) for p, t in data.items()}


def _read_mapping(path: Path) -> dict:
    """The YAML mapping in ``path`` ({} for an empty file); ConfigError otherwise."""
    try:
        data = yaml.safe_load(path.read_text())
    except FileNotFoundError:
        raise ConfigError(path, '-', 'no such file') from None
    except OSError as exc:
        raise ConfigError(path, '-', f'cannot read it: {exc.strerror}') from None
    except yaml.YAMLError as exc:
        raise ConfigError(path, '-', f'not valid YAML: {exc}') from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(path, '-', 'the top level must be a mapping')
    return data


def load_params_file(path: str | Path, nodes: tuple[str, ...] = PARAM_NODES) -> RobotConfig:
    """Read and validate a params file (node names among ``nodes``, parameter names, types,
    ranges); raises :class:`ConfigError`."""
    path = Path(path)
    ros = _read_mapping(path)
    if 'remap' in ros:
        raise ConfigError(path, 'remap', 'remaps are not parameters, and rcl aborts every node '
                          'given this file with --params-file: move the section (without its '
                          f'remap: line) to a remaps file like config/{REMAPS_FILE} and pass '
                          'that with `up --remaps FILE` or `remaps_file:=FILE`')
    for key, body in ros.items():
        node = _node_of_key(path, str(key), nodes)
        if not isinstance(body, dict) or set(body) != {'ros__parameters'} \
                or not isinstance(body['ros__parameters'], dict):
            raise ConfigError(path, str(key), 'must contain exactly one mapping, '
                              'ros__parameters')
        for pname, value in body['ros__parameters'].items():
            check_param(path, f'{key}.ros__parameters.{pname}', node, str(pname), value,
                        nodes)
    return RobotConfig(str(path), ros, {})


def config_path(name: str) -> Path:
    """A shipped config file: ``share/multicam_drive/config/`` of an install, ``config/`` of a
    source checkout (:func:`multicam_drive.share.share_dir`)."""
    return share_dir('config') / name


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
    if name.split('.')[0] == QOS_OVERRIDES:
        return      # rclpy's own (the camera subscriptions accept them) and checks them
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


# ROS's standard QoS-override parameters (qos_overrides./topic.subscription.reliability ...)
QOS_OVERRIDES = 'qos_overrides'


def node_schema(script: str) -> dict[str, Param]:
    """A node's parameters by name (its table in multicam_drive.drive_nodes.params)."""
    return by_name(TABLES[script])
