"""A recorded drive read out of a rosbag2 into numpy arrays (``multicam-drive dataset
from-bag``): the camera triples, camera_info, odometry, the driver's cmd_vel, the route map,
and, where a simulated drive recorded them, the simulator's exact labels (for scoring only;
:mod:`multicam_drive.core.self_labels` never sees them).

Messages are deserialized with rclpy's serializer and read through ``msg_bridges`` (the one
place that knows their layouts); a message a bridge rejects is skipped and counted per topic
and kind (``DriveRecording.rejected``). Times are the messages' header stamps; cmd_vel
(a plain Twist has no header) is placed on that clock through the odometry's (receive time,
stamp) pairs, so a command follows the frame it answers, on a robot's wall clock as in a
simulator's sim time.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from multicam_drive.bags.rosbag2 import BagError, open_reader
from multicam_drive.core.camera import CAMERA_NAMES, Intrinsics
from multicam_drive.core.self_labels import COMMANDS

# a side camera's frame belongs to the center frame stamped within this (a robot's cameras
# are not triggered together; the simulator's share one stamp)
TRIPLE_TOLERANCE_NS = 30_000_000
# the first command this long after a frame at most answers it
CMD_MAX_DELAY_NS = 500_000_000


@dataclass
class Topics:
    """The bag's topic names (``{camera}`` is replaced by left, center, right)."""

    image: str = '/{camera}/image_raw'
    camera_info: str = '/{camera}/camera_info'
    odom: str = '/odom'
    cmd_vel: str = '/cmd_vel'
    route_map: str = '/route_map'
    # the simulator's exact labels (multicam-drive demo --record)
    gt_bottom: str = '/{camera}/gt/bottom_pixels'
    gt_steering: str = '/center/gt/steering'
    gt_intersection: str = '/{camera}/gt/intersection'
    gt_command: str = '/gt/command'

    def cam(self, pattern: str, camera: str) -> str:
        return pattern.replace('{camera}', camera)


@dataclass
class DriveRecording:
    """Kept frames i (N) and the full-rate odometry k (K)."""

    frame_t: np.ndarray                 # (N,) s, the center image's stamp
    images: np.ndarray                  # (N, 3, H, W, 3) uint8 RGB at the output size
    odom_t: np.ndarray                  # (K,) s
    odom_pose: np.ndarray               # (K, 3) x, y, yaw
    odom_twist: np.ndarray              # (K, 2) v, omega
    cmd: np.ndarray                     # (N, 2) the command after each frame, NaN if none
    route_map: np.ndarray | None        # (N, 50, 50) uint8 0/1, None without the topic
    intrinsics: dict[str, Intrinsics | None]
    exact: dict[str, np.ndarray] = field(default_factory=dict)   # see label_quality
    rejected: dict[str, int] = field(default_factory=dict)
    counts: dict[str, int] = field(default_factory=dict)


def _reject(rec: dict, topic: str, exc: Exception) -> None:
    key = f'{topic} [{getattr(exc, "kind", type(exc).__name__)}]'
    rec[key] = rec.get(key, 0) + 1


def read_drive(bag: str | Path, width: int, height: int, every: int = 4,
               topics: Topics | None = None, max_frames: int | None = None,
               route_map_size: int = 50) -> DriveRecording:
    """Read ``bag``: every ``every``-th camera triple (resized to ``width`` x ``height``), the
    odometry, the commands after the kept frames, and the label topics where present.
    Raises BagError naming the bag and what is missing (a camera, odometry)."""
    from rclpy.serialization import deserialize_message

    from multicam_drive.msg_bridges import BridgeError
    from multicam_drive.msg_bridges.camera_info import camera_info_to_intrinsics
    from multicam_drive.msg_bridges.control import msg_to_velocity, odom_to_twist
    from multicam_drive.msg_bridges.image import image_to_rgb8
    from multicam_drive.msg_bridges.results import (
        msg_to_bottom_pixels,
        msg_to_command,
        msg_to_intersection,
        msg_to_steering,
        read_header,
    )
    from multicam_drive.msg_bridges.state import msg_to_route_map, odometry_to_pose
    from multicam_drive.msg_bridges.types import msg_class

    tp = topics or Topics()
    reader = open_reader(bag)
    try:
        types = {c.topic: c.msgtype for c in reader.connections}
        img_topics = {tp.cam(tp.image, c): c for c in CAMERA_NAMES}
        missing = [t for t in (*img_topics, tp.odom) if t not in types]
        if missing:
            raise BagError(bag, f'no {", ".join(missing)} in the bag (it has '
                                f'{", ".join(sorted(types)) or "nothing"}); name the topics '
                                'with --image-topic / --odom-topic')
        classes = {}
        for t, ty in types.items():
            try:
                classes[t] = msg_class(ty)
            except LookupError:
                pass
        info_topics = {tp.cam(tp.camera_info, c): c for c in CAMERA_NAMES}
        gt_rows = {tp.cam(tp.gt_bottom, c): c for c in CAMERA_NAMES}
        gt_int = {tp.cam(tp.gt_intersection, c): c for c in ('left', 'right')}
        rejected: dict[str, int] = {}
        stamps = {c: [] for c in CAMERA_NAMES}
        odom, odom_recv, cmds = [], [], []
        intr: dict[str, Intrinsics | None] = {c: None for c in CAMERA_NAMES}
        maps: list[tuple[int, np.ndarray]] = []
        ex_rows = {c: {} for c in CAMERA_NAMES}
        ex_int = {c: {} for c in ('left', 'right')}
        ex_steer, ex_cmd = {}, {}
        # pass 1: everything but the images' pixels
        for conn, t_bag, raw in reader.messages():
            topic = conn.topic
            cls = classes.get(topic)
            if cls is None:
                continue
            try:
                if topic in img_topics:
                    stamps[img_topics[topic]].append(read_header(
                        deserialize_message(bytes(raw), cls).header).ns)
                elif topic == tp.odom:
                    m = deserialize_message(bytes(raw), cls)
                    st, v, w = odom_to_twist(m)
                    odom.append((st.ns, *odometry_to_pose(m), v, w))
                    odom_recv.append(t_bag)
                elif topic == tp.cmd_vel:
                    m = deserialize_message(bytes(raw), cls)
                    v, w = msg_to_velocity(m)
                    stamped = hasattr(m, 'header')
                    cmds.append((read_header(m.header).ns if stamped else None, t_bag, v, w))
                elif topic in info_topics:
                    cam = info_topics[topic]
                    if intr[cam] is None:
                        intr[cam] = camera_info_to_intrinsics(
                            deserialize_message(bytes(raw), cls))
                elif topic == tp.route_map:
                    m = deserialize_message(bytes(raw), cls)
                    maps.append((read_header(m.header).ns,
                                 msg_to_route_map(m, route_map_size)))
                elif topic in gt_rows:
                    st, rows = msg_to_bottom_pixels(deserialize_message(bytes(raw), cls),
                                                    height)
                    ex_rows[gt_rows[topic]][st.ns] = rows
                elif topic in gt_int:
                    st, p = msg_to_intersection(deserialize_message(bytes(raw), cls))
                    ex_int[gt_int[topic]][st.ns] = p
                elif topic == tp.gt_steering:
                    st, s = msg_to_steering(deserialize_message(bytes(raw), cls))
                    ex_steer[st.ns] = s
                elif topic == tp.gt_command:
                    st, name, _ = msg_to_command(deserialize_message(bytes(raw), cls))
                    ex_cmd[st.ns] = COMMANDS.index(name)
            except (BridgeError, ValueError) as exc:
                _reject(rejected, topic, exc)
        if not odom:
            raise BagError(bag, f'{tp.odom}: no readable odometry')
        # the kept triples: every `every`-th center frame with both side frames near it
        center = np.unique(np.array(stamps['center'], np.int64))
        sides = {c: np.unique(np.array(stamps[c], np.int64)) for c in ('left', 'right')}
        keep: list[tuple[int, int, int]] = []
        for k, t in enumerate(center):
            if k % max(1, every):
                continue
            pick = []
            for c in ('left', 'right'):
                s = sides[c]
                if not len(s):
                    break
                j = int(np.clip(np.searchsorted(s, t), 1, len(s) - 1)) if len(s) > 1 else 0
                j = j if len(s) == 1 or abs(s[j] - t) <= abs(s[j - 1] - t) else j - 1
                if abs(int(s[j]) - int(t)) > TRIPLE_TOLERANCE_NS:
                    break
                pick.append(int(s[j]))
            if len(pick) == 2:
                keep.append((pick[0], int(t), pick[1]))
            if max_frames is not None and len(keep) >= max_frames:
                break
        if not keep:
            raise BagError(bag, 'no camera triple: the three image topics share no stamps')
        index = {c: {t[i]: n for n, t in enumerate(keep)} for i, c in enumerate(CAMERA_NAMES)}
        images = np.zeros((len(keep), 3, height, width, 3), np.uint8)
        got = np.zeros((len(keep), 3), bool)
        # pass 2: the kept frames' pixels
        for conn, _t, raw in reader.messages(connections=[c for c in reader.connections
                                                          if c.topic in img_topics]):
            cam = img_topics[conn.topic]
            try:
                msg = deserialize_message(bytes(raw), classes[conn.topic])
                n = index[cam].get(read_header(msg.header).ns)
                if n is None:
                    continue
                ci = CAMERA_NAMES.index(cam)
                images[n, ci] = image_to_rgb8(msg, width, height)
                got[n, ci] = True
            except (BridgeError, ValueError) as exc:
                _reject(rejected, conn.topic, exc)
    finally:
        reader.close()
    ok = got.all(axis=1)
    keep_arr = np.array(keep, np.int64)[ok]
    images = images[ok]
    od = np.array(odom, np.float64)
    order = np.argsort(od[:, 0], kind='stable')
    od = od[order]
    recv = np.array(odom_recv, np.float64)[order]
    frame_ns = keep_arr[:, 1]
    # commands on the stamps' clock; the first one at or after each frame answers it
    cmd = np.full((len(frame_ns), 2), np.nan)
    if cmds:
        c_st = np.array([np.interp(r, recv, od[:, 0]) if s is None else s
                         for s, r, _, _ in cmds], np.float64)
        c_vw = np.array([(v, w) for _, _, v, w in cmds], np.float64)
        o = np.argsort(c_st, kind='stable')
        c_st, c_vw = c_st[o], c_vw[o]
        j = np.searchsorted(c_st, frame_ns.astype(np.float64), 'left')
        for n, jj in enumerate(j):
            if jj < len(c_st) and c_st[jj] - frame_ns[n] <= CMD_MAX_DELAY_NS:
                cmd[n] = c_vw[jj]
    route = None
    if maps:
        m_t = np.array([t for t, _ in maps], np.int64)
        o = np.argsort(m_t, kind='stable')
        m_t = m_t[o]
        j = np.clip(np.searchsorted(m_t, frame_ns, 'right') - 1, 0, len(m_t) - 1)
        route = np.stack([maps[o[k]][1] for k in j]).astype(np.uint8)
    exact: dict[str, np.ndarray] = {}
    if any(ex_rows.values()):
        rows = np.full((len(frame_ns), 3, width), -1.0)
        for ci, c in enumerate(CAMERA_NAMES):
            for n, t in enumerate(keep_arr[:, ci]):
                r = ex_rows[c].get(int(t))
                if r is not None and len(r) == width:
                    rows[n, ci] = r
        exact['bottom'] = rows
    if ex_steer:
        exact['steering'] = np.array([ex_steer.get(int(t), np.nan) for t in frame_ns])
    if any(ex_int.values()):
        # the simulator labels the side cameras; center from the same topic pattern if any
        ii = np.full((len(frame_ns), 3), -1, np.int64)
        for ci, c in ((0, 'left'), (2, 'right')):
            for n, t in enumerate(keep_arr[:, ci]):
                p = ex_int[c].get(int(t))
                if p is not None:
                    ii[n, ci] = int(p >= 0.5)
        exact['intersection'] = ii
    if ex_cmd:
        exact['command'] = np.array([ex_cmd.get(int(t), -1) for t in frame_ns], np.int64)
    counts = {'triples_in_bag': int(len(center)), 'frames': int(len(frame_ns)),
              'odometry': int(len(od)), 'cmd_vel': int(len(cmds)),
              'frames_without_cmd_vel': int(np.isnan(cmd[:, 0]).sum())}
    return DriveRecording(frame_ns * 1e-9, images, od[:, 0] * 1e-9, od[:, 1:4], od[:, 4:6],
                          cmd, route, intr, exact, rejected, counts)
