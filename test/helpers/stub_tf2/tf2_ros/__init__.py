"""A test-only stand-in for the part of tf2_ros's Python API this package uses.

tf2_ros and tf2_msgs come with a ROS 2 install and have no PyPI wheels, so without this stub
the tf code paths (drive_nodes.rig_source's tf lookups, drive_nodes.rig_tf's static
broadcaster) never run here. A test puts the folder above this package on PYTHONPATH of a
real node process; the node then imports this module as ``tf2_ros``.

What it stands in for, and how faithfully:

* the exception classes, with tf2_py's hierarchy: ``TransformException`` the base of
  ``LookupException``, ``ConnectivityException``, ``ExtrapolationException``,
  ``InvalidArgumentException`` and ``TimeoutException``;
* ``Buffer.lookup_transform(target_frame, source_frame, time, timeout=...)``: answers from
  the JSON file named by ``$STUB_TF2_TABLE`` (read at every lookup, so a test may write it
  after the node started), ``{"transforms": [{"parent": P, "child": C, "translation":
  [x, y, z], "rotation": [x, y, z, w]}, ...]}``, each the pose of C in P as a static
  transform is published. Like tf2: lookup(P, C) returns that pose (header.frame_id P,
  child_frame_id C), lookup(C, P) its inverse, lookup(F, F) the identity; a frame id that is
  empty or starts with '/' raises InvalidArgumentException, an unknown frame
  LookupException, two known frames of different trees ConnectivityException. Chains of
  more than one transform are not composed (none of our lookups needs one);
* ``TransformListener(buffer, node, ...)``: keeps its arguments; it subscribes nothing,
  because the table stands in for what /tf and /tf_static would have delivered;
* ``StaticTransformBroadcaster(node, ...).sendTransform(transform or list)``: appends each
  transform as one JSON line to the file named by ``$STUB_TF2_SENT`` (no /tf_static
  publisher: tf2_msgs' TFMessage is not installed).

DDS delivery of /tf and /tf_static is therefore not exercised by anything that uses this stub.
"""
from __future__ import annotations

import json
import math
import os

from geometry_msgs.msg import TransformStamped

TABLE_ENV = 'STUB_TF2_TABLE'
SENT_ENV = 'STUB_TF2_SENT'


class TransformException(Exception):
    pass


class LookupException(TransformException):
    pass


class ConnectivityException(TransformException):
    pass


class ExtrapolationException(TransformException):
    pass


class InvalidArgumentException(TransformException):
    pass


class TimeoutException(TransformException):
    pass


def _check_frame(frame: str) -> None:
    if not frame:
        raise InvalidArgumentException('Invalid argument "" passed to lookupTransform - in '
                                       'tf2 frame_ids cannot be empty')
    if frame.startswith('/'):
        raise InvalidArgumentException(f'Invalid argument "{frame}" passed to lookupTransform '
                                       "- in tf2 frame_ids cannot start with a '/'")


def _table() -> list[dict]:
    path = os.environ.get(TABLE_ENV, '')
    if not path or not os.path.exists(path):
        return []
    with open(path) as f:
        return json.load(f).get('transforms', [])


def _msg(parent: str, child: str, t, q) -> TransformStamped:
    msg = TransformStamped(child_frame_id=child)
    msg.header.frame_id = parent
    tr, rot = msg.transform.translation, msg.transform.rotation
    tr.x, tr.y, tr.z = (float(v) for v in t)
    rot.x, rot.y, rot.z, rot.w = (float(v) for v in q)
    return msg


def _rotate(q, v):
    """v rotated by the unit quaternion q = (x, y, z, w)."""
    x, y, z, w = q
    # v + 2 w (u x v) + 2 u x (u x v), u = (x, y, z)
    c = (y * v[2] - z * v[1], z * v[0] - x * v[2], x * v[1] - y * v[0])
    cc = (y * c[2] - z * c[1], z * c[0] - x * c[2], x * c[1] - y * c[0])
    return tuple(v[i] + 2.0 * w * c[i] + 2.0 * cc[i] for i in range(3))


class Buffer:
    def __init__(self, cache_time=None, node=None):
        self.cache_time, self.node = cache_time, node

    def lookup_transform(self, target_frame: str, source_frame: str, time, timeout=None):
        _check_frame(target_frame)
        _check_frame(source_frame)
        if target_frame == source_frame:
            return _msg(target_frame, source_frame, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))
        table = _table()
        known = {e['parent'] for e in table} | {e['child'] for e in table}
        for frame in (target_frame, source_frame):
            if frame not in known:
                raise LookupException(f'"{frame}" passed to lookupTransform does not exist. ')
        for e in table:
            if (e['parent'], e['child']) == (target_frame, source_frame):
                return _msg(target_frame, source_frame, e['translation'], e['rotation'])
            if (e['parent'], e['child']) == (source_frame, target_frame):
                x, y, z, w = e['rotation']
                n = math.sqrt(x * x + y * y + z * z + w * w)
                inv = (-x / n, -y / n, -z / n, w / n)
                t = _rotate(inv, e['translation'])
                return _msg(target_frame, source_frame, [-v for v in t], inv)
        raise ConnectivityException(f'Could not find a connection between '
                                    f"'{target_frame}' and '{source_frame}'")


class TransformListener:
    def __init__(self, buffer: Buffer, node, *, spin_thread: bool = False, qos=None,
                 static_qos=None):
        self.buffer, self.node = buffer, node


class StaticTransformBroadcaster:
    def __init__(self, node, qos=None):
        self.node = node

    def sendTransform(self, transform) -> None:   # noqa: N802 - tf2_ros's name
        transforms = list(transform) if isinstance(transform, (list, tuple)) else [transform]
        lines = []
        for t in transforms:
            if not isinstance(t, TransformStamped):
                raise TypeError(f'sendTransform takes geometry_msgs/TransformStamped, got '
                                f'{type(t).__name__}')
            tr, q = t.transform.translation, t.transform.rotation
            lines.append(json.dumps({
                'parent': t.header.frame_id, 'child': t.child_frame_id,
                'stamp_ns': t.header.stamp.sec * 1_000_000_000 + t.header.stamp.nanosec,
                'translation': [tr.x, tr.y, tr.z], 'rotation': [q.x, q.y, q.z, q.w]}))
        with open(os.environ[SENT_ENV], 'a') as f:
            f.write(''.join(line + '\n' for line in lines))
