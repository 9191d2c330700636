"""The heading-up route crop MapNet reads, from a route polyline and the robot's pose.

One drawing for both sources: the simulator draws its ``route_map`` with
:func:`draw_route_map` (``multicam_drive.sim.env``), and a robot with a global plan (a
nav_msgs/Path, ``drive_nodes/route_map_from_path``) draws the same crop through
:class:`RouteMapper`, so the network sees the same picture whichever produced it.

The crop is MAP_SIZE x MAP_SIZE pixels of MAP_SCALE m, the robot at column
(MAP_SIZE - 1) / 2 and row MAP_EGO_ROW with its heading up, the route a 2 px line of value 1
on 0; it shows the route from BEHIND_M behind the robot's progress point to AHEAD_M ahead.
"""
from __future__ import annotations

import math

import cv2
import numpy as np

MAP_SIZE = 50
MAP_SCALE = 0.4          # m per route-map pixel
MAP_EGO_ROW = 35         # the vehicle's row in the heading-up crop
BEHIND_M = 4.0           # route drawn behind the progress point (m of arc length)
AHEAD_M = 25.0           # and ahead of it: past the crop's top edge (35 rows = 14 m)
# The progress point moves along the route, searched in a window around the last one, so a
# route that passes the same place twice (a U-turn, a loop) keeps the passage being driven;
# the window is wide enough for a 20 Hz robot at any speed and for a lane reset ahead.
SEARCH_BACK_M = 2.0
SEARCH_AHEAD_M = 10.0
# Farther than this from the windowed progress point the robot has left that stretch (a
# relocalisation, a new plan that starts elsewhere): search the whole route again.
LOST_M = 3.0
# The line is drawn through route points about this far apart: the simulator draws every
# 4th point of its 0.05 m route, and through denser vertices OpenCV rasterises a diagonal
# 2 px line differently (a few pixels a crop, enough to flip MapNet near a decision).
DRAW_STEP_M = 0.2


def draw_route_map(pts: np.ndarray, pose) -> np.ndarray:
    """(MAP_SIZE, MAP_SIZE) uint8 heading-up binary crop of the route points ``pts`` (N, 2)
    around ``pose`` (x, y, yaw): the vehicle at column (MAP_SIZE - 1) / 2, row MAP_EGO_ROW,
    its heading up, MAP_SCALE m per pixel, the route a 2 px line."""
    gx, gy, gyaw = (float(v) for v in pose)
    c, s = math.cos(gyaw), math.sin(gyaw)
    d = np.asarray(pts, dtype=np.float64) - np.array([gx, gy])
    fx = d[:, 0] * c + d[:, 1] * s
    fy = -d[:, 0] * s + d[:, 1] * c
    col = (MAP_SIZE - 1) / 2.0 - fy / MAP_SCALE
    row = MAP_EGO_ROW - fx / MAP_SCALE
    img = np.zeros((MAP_SIZE, MAP_SIZE), np.uint8)
    poly = np.round(np.stack([col, row], 1) * 16).astype(np.int32)
    cv2.polylines(img, [poly], False, 1, 2, cv2.LINE_8, shift=4)
    return img


def arc_length(pts: np.ndarray) -> np.ndarray:
    """(N,) cumulative arc length (m) of a polyline (N, 2), 0 at its first point."""
    seg = np.linalg.norm(np.diff(np.asarray(pts, dtype=np.float64), axis=0), axis=1)
    return np.concatenate([[0.0], np.cumsum(seg)])


def window(s: np.ndarray, k: int, behind: float = BEHIND_M, ahead: float = AHEAD_M
           ) -> tuple[int, int]:
    """Indices [lo, hi] (inclusive) of the route from ``behind`` m before point ``k`` to
    ``ahead`` m after it: the first points at or past those arc lengths, as the simulator
    cuts its route."""
    n = len(s)
    lo = int(np.clip(np.searchsorted(s, s[k] - behind), 0, n - 1))
    hi = int(np.clip(np.searchsorted(s, s[k] + ahead), 0, n - 1))
    return lo, hi


class RouteMapper:
    """A route polyline (x, y in the pose's frame) -> the crop around each pose.

    Keeps the progress point (the nearest route point, searched around the previous one) so
    that consecutive poses follow the route; :meth:`set_route` starts again on a new one.
    The window is drawn through every ``stride``-th point (about DRAW_STEP_M apart; every
    point of a sparser route)."""

    def __init__(self, pts: np.ndarray | None = None):
        self.pts = np.zeros((0, 2))
        self.s = np.zeros(0)
        self.stride = 1
        self.progress: int | None = None
        if pts is not None:
            self.set_route(pts)

    def set_route(self, pts: np.ndarray, keep_progress: bool = False) -> None:
        """Take a new route (N >= 1 finite points, (N, 2)); progress is searched afresh,
        unless ``keep_progress`` and the route has as many points as the last (the same
        plan moved as a whole: a map -> odom transform that tf updated). Raises ValueError
        for an empty or non-finite route (the bridge rejects those first; this keeps the
        core safe on its own)."""
        p = np.asarray(pts, dtype=np.float64).reshape(-1, 2)
        if len(p) == 0 or not np.all(np.isfinite(p)):
            raise ValueError('a route needs at least one point, all finite')
        keep = self.progress if keep_progress and len(p) == len(self.pts) else None
        self.pts, self.s, self.progress = p, arc_length(p), keep
        seg = np.diff(self.s)
        seg = seg[seg > 1e-9]
        self.stride = max(1, int(round(DRAW_STEP_M / float(np.median(seg))))) if len(seg) \
            else 1

    def locate(self, xy) -> int:
        """Index of the route point the robot at ``xy`` is at (and remember it)."""
        p = np.asarray(xy, dtype=np.float64)[:2]
        if self.progress is not None:
            lo, hi = window(self.s, self.progress, SEARCH_BACK_M, SEARCH_AHEAD_M)
            d = np.linalg.norm(self.pts[lo:hi + 1] - p, axis=1)
            k = lo + int(np.argmin(d))
            if d[k - lo] <= LOST_M:
                self.progress = k
                return k
        # afresh: the first passage within LOST_M (a plan starts where the robot is, and a
        # route that comes back near its start later must not begin there), else the nearest
        d = np.linalg.norm(self.pts - p, axis=1)
        near = np.flatnonzero(d <= LOST_M)
        if len(near):
            i0 = int(near[0])
            gaps = np.flatnonzero(np.diff(near) > 1)
            i1 = int(near[gaps[0]]) if len(gaps) else int(near[-1])
            self.progress = i0 + int(np.argmin(d[i0:i1 + 1]))
        else:
            self.progress = int(np.argmin(d))
        return self.progress

    def crop(self, pose, at=None) -> np.ndarray:
        """The (MAP_SIZE, MAP_SIZE) uint8 0/1 crop around ``pose`` (x, y, yaw), the route
        window around the progress point of ``at`` (x, y; default the pose's own: a robot
        has one pose estimate, the simulator draws around its noisy GPS pose a window placed
        by its true position)."""
        if not len(self.pts):
            raise ValueError('no route set')
        pose = np.asarray(pose, dtype=np.float64)[:3]
        if not np.all(np.isfinite(pose)):
            raise ValueError(f'pose {tuple(pose)} is not finite')
        k = self.locate(pose[:2] if at is None else at)
        lo, hi = window(self.s, k)
        return draw_route_map(self.pts[lo:hi + 1:self.stride], pose)


def transform_points(pts: np.ndarray, pose) -> np.ndarray:
    """Points (N, 2) given in a frame whose pose in the target frame is ``pose`` (x, y,
    yaw) -> the same points in the target frame."""
    x, y, yaw = (float(v) for v in pose)
    c, s = math.cos(yaw), math.sin(yaw)
    p = np.asarray(pts, dtype=np.float64)
    return np.stack([x + c * p[:, 0] - s * p[:, 1], y + s * p[:, 0] + c * p[:, 1]], axis=1)


def planar_pose(translation, rotation) -> tuple[float, float, float]:
    """(x, y, yaw) of a 3-D transform, translation (x, y, z) and unit quaternion rotation
    (x, y, z, w): its projection on the ground plane (yaw about z, as odometry's), which is
    all a 2-D route crop can use. ValueError for a non-finite or zero quaternion."""
    tx, ty = float(translation[0]), float(translation[1])
    qx, qy, qz, qw = (float(v) for v in rotation)
    n = qx * qx + qy * qy + qz * qz + qw * qw
    if not all(math.isfinite(v) for v in (tx, ty, n)) or n < 1e-12:
        raise ValueError(f'transform ({tx}, {ty}), rotation {(qx, qy, qz, qw)} is not a '
                         'finite pose')
    yaw = math.atan2(2.0 * (qw * qz + qx * qy), n - 2.0 * (qy * qy + qz * qz))
    return tx, ty, yaw


class Skip(Exception):
    """No crop for this odometry sample, and why: ``kind`` is a short stable tag for one
    throttled log line (``no_plan``, ``stale_plan``, ``stale_odom``, ``frame``)."""

    def __init__(self, kind: str, message: str):
        super().__init__(message)
        self.kind = kind


class PathRouteMap:
    """The route crop from a global plan and odometry: what ``route_map_from_path``
    publishes, and when.

    One crop per odometry sample, at most ``rate_hz`` by the samples' stamps (the
    simulator's 20 Hz: one per step), around the odometry pose. Nothing (a :class:`Skip`)
    without a plan, with a plan older than ``plan_timeout_s`` by receipt (0: a plan holds
    until the next one, as a latched plan is sent once), with odometry older than
    ``odom_timeout_s`` by its stamp, or with a plan in a frame other than the odometry's
    for which no transform is known. ``transforms`` maps (plan frame, odom frame) to the
    plan frame's pose (x, y, yaw) in the odom frame (a fixed map -> odom, for instance);
    otherwise the caller looks the pose up (tf) for the frame :meth:`lookup_frame` names
    and passes it to :meth:`update`. A fixed transform given for the pair wins over tf:
    it is configured for this robot on purpose, and with it the crop does not depend on a
    tf tree that may not exist."""

    def __init__(self, rate_hz: float = 20.0, odom_timeout_s: float = 0.5,
                 plan_timeout_s: float = 0.0,
                 transforms: dict[tuple[str, str], tuple[float, float, float]] | None = None):
        self.period_ns = int(round(1e9 / rate_hz))
        self.odom_timeout_ns = int(round(odom_timeout_s * 1e9))
        self.plan_timeout_ns = int(round(plan_timeout_s * 1e9))
        self.transforms = dict(transforms or {})
        self.plan: tuple[str, np.ndarray] | None = None
        self.plan_rx_ns = 0
        self.mapper = RouteMapper()
        # (odom frame, the plan frame's pose in it) self.mapper's route was made for
        self._in: tuple[str, tuple[float, float, float] | None] | None = None
        self.last_ns: int | None = None

    def set_plan(self, frame: str, pts: np.ndarray, now_ns: int) -> None:
        """A new plan (positions (N, 2) in ``frame``), received at ``now_ns``."""
        pts = np.asarray(pts, dtype=np.float64).reshape(-1, 2)
        if len(pts) == 0 or not np.all(np.isfinite(pts)):
            raise ValueError('a plan needs at least one point, all finite')
        self.plan = (str(frame), pts)
        self.plan_rx_ns = int(now_ns)
        self._in = None

    def lookup_frame(self, frame: str) -> str | None:
        """The plan frame whose pose in ``frame`` (the odometry's) must be looked up for an
        update: None without a plan, with a plan already in ``frame``, or with a fixed
        transform for the pair (which wins)."""
        if self.plan is None:
            return None
        plan_frame = self.plan[0]
        if plan_frame == frame or (plan_frame, frame) in self.transforms:
            return None
        return plan_frame

    def update(self, frame: str, stamp_ns: int, pose, now_ns: int,
               transform: tuple[float, float, float] | None = None) -> np.ndarray | None:
        """The crop for an odometry pose (x, y, yaw) in ``frame`` stamped ``stamp_ns``;
        None when it comes sooner than the rate allows; :class:`Skip` when nothing may be
        published. ``transform``: the plan frame's pose (x, y, yaw) in ``frame`` as looked
        up for this update (used only when :meth:`lookup_frame` names the plan's frame)."""
        if self.plan is None:
            raise Skip('no_plan', 'no plan received yet: no route map')
        if self.plan_timeout_ns and now_ns - self.plan_rx_ns > self.plan_timeout_ns:
            raise Skip('stale_plan', f'the plan is {(now_ns - self.plan_rx_ns) / 1e9:.2f} s '
                                     f'old (plan_timeout {self.plan_timeout_ns / 1e9:g} s): '
                                     'no route map')
        age = now_ns - int(stamp_ns)
        if age > self.odom_timeout_ns:
            raise Skip('stale_odom', f'odom is {age / 1e9:.2f} s old (odom_timeout '
                                     f'{self.odom_timeout_ns / 1e9:g} s): no route map')
        plan_frame, pts = self.plan
        if plan_frame == frame:
            tf = None
        elif (plan_frame, frame) in self.transforms:
            tf = self.transforms[(plan_frame, frame)]
        elif transform is not None:
            tf = tuple(float(v) for v in transform)
        else:
            raise Skip('frame', f'the plan is in frame {plan_frame!r}, odom in {frame!r}, '
                                f'and no transform {plan_frame!r} -> {frame!r} is known: '
                                'no route map')
        if self._in != (frame, tf):
            # the same plan under a transform tf moved keeps its progress point: a route
            # that passes a place twice stays on the passage being driven
            same = self._in is not None and self._in[0] == frame
            self.mapper.set_route(pts if tf is None else transform_points(pts, tf),
                                  keep_progress=same)
            self._in = (frame, tf)
        if self.last_ns is not None and 0 <= stamp_ns - self.last_ns < self.period_ns - 1e6:
            return None
        self.last_ns = int(stamp_ns)
        return self.mapper.crop(pose)
