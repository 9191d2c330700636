"""nav_msgs/Path (a global plan, e.g. nav2's ``plan``) and the odometry pose it is read
against <-> numpy.

* ``plan``: ``nav_msgs/Path``; each pose's position x, y in the path's ``header.frame_id``
  (a pose's own header may repeat that frame or leave it empty; another frame is refused,
  as nav2 never mixes frames in one plan). Orientation is written (the heading along the
  path) but not read: the route crop needs only the line.
* ``odom``: ``nav_msgs/Odometry``: stamp, pose frame (``header.frame_id``), body frame
  (``child_frame_id``) and x, y, yaw.
* a tf answer: ``geometry_msgs/TransformStamped`` (the plan frame's pose in the odom frame)
  -> x, y, yaw on the ground plane.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from geometry_msgs.msg import PoseStamped, TransformStamped
from nav_msgs.msg import Odometry, Path
from std_msgs.msg import Header

from multicam_drive.core.route_map import planar_pose
from multicam_drive.msg_bridges.errors import BridgeError
from multicam_drive.msg_bridges.results import Stamp, read_header
from multicam_drive.msg_bridges.state import odometry_to_pose

MAX_POSES = 1_000_000      # 50 km at nav2's 5 cm spacing; more is a corrupt message


def path_to_msg(xy: np.ndarray, header: Header, yaw: np.ndarray | None = None) -> Path:
    """A Path of the points ``xy`` (N, 2) in ``header.frame_id``, each pose stamped with
    the path's header; ``yaw`` (N,) the heading of each pose (default: along the path)."""
    p = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    if yaw is None:
        d = np.diff(p, axis=0)
        yaw = np.arctan2(d[:, 1], d[:, 0]) if len(d) else np.zeros(0)
        yaw = np.concatenate([yaw, yaw[-1:] if len(yaw) else [0.0]])[:len(p)]
    msg = Path(header=header)
    poses = []
    for (x, y), a in zip(p.tolist(), np.asarray(yaw, dtype=np.float64).tolist()):
        ps = PoseStamped(header=Header(stamp=header.stamp, frame_id=header.frame_id))
        ps.pose.position.x, ps.pose.position.y = x, y
        ps.pose.orientation.z, ps.pose.orientation.w = math.sin(a / 2.0), math.cos(a / 2.0)
        poses.append(ps)
    msg.poses = poses
    return msg


def msg_to_path(msg: Path) -> tuple[Stamp, np.ndarray]:
    """(the path's stamp and frame, its positions (N, 2) float64). BridgeError ``frame``
    (no frame_id, or a pose in another frame), ``empty`` (no poses), ``size`` (more than
    MAX_POSES), ``nan`` (a non-finite position, named by its index)."""
    stamp = read_header(msg.header, 'plan.header')
    if not stamp.frame_id:
        raise BridgeError('frame', 'plan.header.frame_id is empty: the path\'s positions '
                                   'have no frame to be read in')
    n = len(msg.poses)
    if n == 0:
        raise BridgeError('empty', 'plan has no poses')
    if n > MAX_POSES:
        raise BridgeError('size', f'plan has {n} poses, more than {MAX_POSES}')
    xy = np.empty((n, 2), np.float64)
    for i, ps in enumerate(msg.poses):
        f = ps.header.frame_id
        if f and f != stamp.frame_id:
            raise BridgeError('frame', f'plan.poses[{i}].header.frame_id {f!r} differs from '
                                       f'the path\'s {stamp.frame_id!r}')
        xy[i] = ps.pose.position.x, ps.pose.position.y
    bad = ~np.isfinite(xy).all(axis=1)
    if bad.any():
        i = int(np.argmax(bad))
        raise BridgeError('nan', f'plan.poses[{i}].pose.position must be finite, got '
                                 f'({float(xy[i, 0])!r}, {float(xy[i, 1])!r})')
    return stamp, xy


@dataclass(frozen=True)
class OdomPose:
    """An odometry sample: stamp and pose frame, the body frame, and x, y, yaw."""

    stamp: Stamp
    child_frame_id: str
    x: float
    y: float
    yaw: float


def msg_to_odom_pose(msg: Odometry) -> OdomPose:
    """The stamped pose of an Odometry message. BridgeError ``stamp``, ``frame`` (no
    header.frame_id: the pose cannot be matched with a path's frame), ``nan``."""
    stamp = read_header(msg.header, 'odom.header')
    if not stamp.frame_id:
        raise BridgeError('frame', 'odom.header.frame_id is empty: the pose has no frame '
                                   'to match the plan\'s')
    x, y, yaw = odometry_to_pose(msg)
    return OdomPose(stamp, str(msg.child_frame_id), x, y, yaw)


def transform_to_pose2d(msg: TransformStamped) -> tuple[float, float, float]:
    """(x, y, yaw) of the child frame in the header's frame (a tf lookup's answer), on the
    ground plane. BridgeError ``nan`` for a non-finite translation or rotation, or a zero
    quaternion."""
    t, q = msg.transform.translation, msg.transform.rotation
    try:
        return planar_pose((t.x, t.y, t.z), (q.x, q.y, q.z, q.w))
    except ValueError as exc:
        raise BridgeError('nan', f'transform {msg.header.frame_id!r} -> '
                                 f'{msg.child_frame_id!r}: {exc}') from None
