"""Simulator / robot state <-> standard messages.

* ``camera_info``: ``sensor_msgs/CameraInfo`` from an intrinsics dict (width, height, k, d,
  p, distortion_model), R = identity.
* ``odom``: ``nav_msgs/Odometry`` (frame ``odom`` -> child ``base_link``): pose x, y, yaw
  (quaternion about z), twist linear.x = v, angular.z = omega.
* ``/clock``: ``rosgraph_msgs/Clock``.
* ``route_map``: ``sensor_msgs/Image`` mono8, 0 / 255 (route pixels 255), heading up; the
  consumer binarises (pixels > threshold, default 0), so 0 / 1 maps also work.
* episode metrics and events: ``std_msgs/String`` holding JSON.
"""
from __future__ import annotations

import json
import math

import numpy as np
from nav_msgs.msg import Odometry
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import CameraInfo, Image
from std_msgs.msg import Header, String

from multicam_drive.msg_bridges.errors import BridgeError
from multicam_drive.msg_bridges.image import image_to_numpy, numpy_to_image
from multicam_drive.msg_bridges.results import read_header


def camera_info_msg(info: dict, header: Header) -> CameraInfo:
    return CameraInfo(header=header, width=int(info['width']), height=int(info['height']),
                      distortion_model=info.get('distortion_model', 'plumb_bob'),
                      d=[float(x) for x in info['d']], k=[float(x) for x in info['k']],
                      r=[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
                      p=[float(x) for x in info['p']])


def odometry_msg(x: float, y: float, yaw: float, v: float, omega: float, header: Header,
                 child_frame_id: str = 'base_link') -> Odometry:
    o = Odometry(header=header, child_frame_id=child_frame_id)
    o.pose.pose.position.x, o.pose.pose.position.y = float(x), float(y)
    o.pose.pose.orientation.z = math.sin(yaw / 2.0)
    o.pose.pose.orientation.w = math.cos(yaw / 2.0)
    o.twist.twist.linear.x = float(v)
    o.twist.twist.angular.z = float(omega)
    return o


def odometry_to_pose(msg: Odometry) -> tuple[float, float, float]:
    """(x, y, yaw) of an Odometry message (yaw from the quaternion)."""
    q = msg.pose.pose.orientation
    yaw = math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))
    vals = (msg.pose.pose.position.x, msg.pose.pose.position.y, yaw)
    if not all(math.isfinite(v) for v in vals):
        raise BridgeError('nan', f'odom pose must be finite, got {vals}')
    return float(vals[0]), float(vals[1]), float(yaw)


def clock_msg(stamp_ns: int) -> Clock:
    c = Clock()
    c.clock.sec, c.clock.nanosec = divmod(int(stamp_ns), 1_000_000_000)
    return c


def route_map_to_msg(route_map: np.ndarray, header: Header) -> Image:
    m = np.asarray(route_map)
    if m.ndim != 2:
        raise BridgeError('shape', f'route_map must be 2-D, got shape {m.shape}')
    img = np.where(m > 0, 255, 0).astype(np.uint8)
    return numpy_to_image(img, 'mono8', header=header)


def msg_to_route_map(msg: Image, size: int, threshold: float = 0) -> np.ndarray:
    """(size, size) uint8 0/1 from a one-channel route map (mono8, 8UC1, mono16, ...):
    pixels > ``threshold`` are route (the default 0 reads both 0/255 and 0/1 maps).
    BridgeError: a bad header ('stamp', ...), more than one channel ('encoding'), another
    size ('size')."""
    read_header(msg.header, 'route_map.header')
    img = image_to_numpy(msg)
    if img.ndim != 2:
        raise BridgeError('encoding', f'route_map.encoding {msg.encoding!r}: expected one '
                                      'channel (mono8)')
    if img.shape != (size, size):
        raise BridgeError('size', f'route_map is {img.shape[1]}x{img.shape[0]}, expected '
                                  f'{size}x{size}')
    return (img > threshold).astype(np.uint8)


def json_msg(payload: dict) -> String:
    return String(data=json.dumps(payload, sort_keys=True))


def msg_to_json(msg: String) -> dict:
    try:
        out = json.loads(msg.data)
    except json.JSONDecodeError as exc:
        raise BridgeError('format', f'String.data is not JSON: {exc}') from None
    if not isinstance(out, dict):
        raise BridgeError('format', f'String.data must be a JSON object, got {type(out)}')
    return out
