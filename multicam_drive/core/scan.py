"""Bottom pixels -> a planar range scan with the flat-ground geometry of ``camera.py``.

ROS-free: the perception node hands the result to ``multicam_drive.msg_bridges.scan`` to build a
``sensor_msgs/LaserScan``.

Each column's bottom pixel (the lowest non-traversable pixel) is the foot of the nearest
obstacle in that column. Its ray meets flat ground at ``PinholeCamera.ground_points`` (vehicle
frame, x forward, y left); the ray's range is the horizontal distance of that point from the
scan origin (base_link, the vehicle-frame origin) and its angle is the point's REP-103 azimuth
``atan2(y, x)``. For a pitched camera that azimuth depends on the row as well as the column,
so it is computed per point, not taken from the nominal column bearing.

LaserScan needs uniformly spaced angles, so the columns are resampled onto a grid of
``samples`` angles spanning the camera's nominal bearings, from ``yaw - atan((W - 1 - cx) / fx)``
(the last column) to ``yaw + atan(cx / fx)`` (column 0). The camera (FOV, principal point,
yaw, pitch, mount height) is whatever ``rig.py`` resolved: camera_info, a rig file, tf or the
simulated rig's defaults. The
ground points of neighbouring columns that both have a return are joined by straight segments
(the obstacle outline on the ground); each grid ray takes the nearest intersection with that
outline (exact ray-segment intersection, so a straight wall gives exact ranges). Because the
azimuth of a column depends on its row, the outline can fold back near the image edges; the
nearest intersection is the right answer there too. A column with a return but free
neighbours gives its range to the nearest grid ray; grid rays beyond the outermost column
take that column's range.

A column free to the horizon (row within ``free_margin`` of the top-quarter line, or above
it) has no return: +inf (REP 117). Ranges beyond ``range_max`` are +inf too (no return within
the sensor's range). ``range_min`` is the nearest visible ground (the bottom image row
at the principal point's column), floored to the centimetre.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from multicam_drive.core.camera import PinholeCamera

DEFAULT_RANGE_MAX_M = 30.0
DEFAULT_FREE_MARGIN_PX = 0.5


@dataclass(frozen=True)
class Scan:
    """A uniform-angle scan (the fields of sensor_msgs/LaserScan that carry data)."""

    angle_min: float        # rad, vehicle frame, REP-103
    angle_max: float
    angle_increment: float
    range_min: float        # m
    range_max: float
    ranges: np.ndarray      # float32 (n,), +inf = no return
    intensities: np.ndarray  # float32 (n,) (bottom-pixel confidence) or empty

    @property
    def angles(self) -> np.ndarray:
        """The angle of each range (float64)."""
        return self.angle_min + self.angle_increment * np.arange(len(self.ranges))


class ScanGeometry:
    """Precomputed grid for one camera: ``scan(rows, confidence=None) -> Scan``.

    ``samples`` = number of grid angles (default the image width).
    """

    def __init__(self, camera: PinholeCamera, range_max: float = DEFAULT_RANGE_MAX_M,
                 free_margin: float = DEFAULT_FREE_MARGIN_PX, samples: int | None = None):
        if not range_max > 0:
            raise ValueError(f'range_max must be > 0, got {range_max!r}')
        self.camera = camera
        self.free_margin = float(free_margin)
        self.samples = int(samples or camera.width)
        if self.samples < 2:
            raise ValueError(f'samples must be >= 2, got {self.samples}')
        yaw = math.radians(camera.yaw_deg)
        # the nominal bearings of the outermost columns: column 0 (left) is the largest angle;
        # a calibrated principal point off centre makes the two sides differ
        self.angle_min = yaw - math.atan((camera.width - 1 - camera.cx) / camera.fx)
        self.angle_max = yaw + math.atan(camera.cx / camera.fx)
        self.angle_increment = (self.angle_max - self.angle_min) / (self.samples - 1)
        self.angles = self.angle_min + self.angle_increment * np.arange(self.samples)
        near = column_points(camera, np.array([camera.height - 1.0]),
                             np.array([camera.cx]))[1]
        self.range_min = math.floor(float(near[0]) * 100.0) / 100.0
        self.range_max = float(range_max)

    def scan(self, rows: np.ndarray, confidence: np.ndarray | None = None) -> Scan:
        """Resample the per-column bottom rows (and optional confidences) onto the grid."""
        rows = np.asarray(rows, dtype=np.float64).reshape(-1)
        if rows.shape[0] != self.camera.width:
            raise ValueError(f'rows: expected {self.camera.width} columns, got {rows.shape[0]}')
        az, rng = column_ranges(self.camera, rows, self.free_margin)
        rng = np.where(rng > self.range_max, np.inf, rng)
        ranges, col = self._resample(az, rng)
        if confidence is None:
            inten = np.zeros(0, np.float32)
        else:
            c = np.asarray(confidence, dtype=np.float64).reshape(-1)
            if c.shape[0] != rows.shape[0]:
                raise ValueError(f'confidence: expected {rows.shape[0]} columns, got '
                                 f'{c.shape[0]}')
            lo = np.floor(col).astype(np.int64)
            hi = np.minimum(lo + 1, c.shape[0] - 1)
            inten = (c[lo] + (c[hi] - c[lo]) * (col - lo)).astype(np.float32)
        return Scan(self.angle_min, self.angle_max, self.angle_increment, self.range_min,
                    self.range_max, ranges.astype(np.float32), inten)

    def _resample(self, az: np.ndarray, rng: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(ranges, fractional source column) of each grid ray."""
        n = az.shape[0]
        th = self.angles[:, None]
        d = np.stack([np.cos(self.angles), np.sin(self.angles)], axis=-1)   # (m, 2)
        fin = np.isfinite(rng)
        rr = np.where(fin, rng, 0.0)
        px, py = rr * np.cos(az), rr * np.sin(az)
        # segments between columns u and u+1 that both have a return
        seg = fin[:-1] & fin[1:]
        ex, ey = px[1:] - px[:-1], py[1:] - py[:-1]
        den = d[:, :1] * ey[None] - d[:, 1:] * ex[None]                 # d x e
        num = -(d[:, :1] * py[None, :-1] - d[:, 1:] * px[None, :-1])      # -(d x p0)
        with np.errstate(divide='ignore', invalid='ignore'):
            t = num / den
        ok = seg[None] & (np.abs(den) > 1e-12) & (t >= -1e-9) & (t <= 1 + 1e-9)
        qx = px[None, :-1] + t * ex[None]
        qy = py[None, :-1] + t * ey[None]
        s = np.where(ok & (qx * d[:, :1] + qy * d[:, 1:] > 0), np.hypot(qx, qy), np.inf)
        best = np.argmin(s, axis=1)
        m = np.arange(self.samples)
        ranges = s[m, best]
        col = np.where(np.isfinite(ranges), best + np.clip(np.nan_to_num(t[m, best]), 0, 1),
                       np.nan)
        # isolated returns (both neighbours free): the nearest grid ray
        iso = fin & ~np.r_[False, seg] & ~np.r_[seg, False]
        for u in np.flatnonzero(iso):
            k = int(round((az[u] - self.angle_min) / self.angle_increment))
            if 0 <= k < self.samples and rng[u] < ranges[k]:
                ranges[k], col[k] = rng[u], u
        # beyond the outermost columns (left = column 0 = high angle)
        for u, beyond in ((0, th[:, 0] > az[0]), (n - 1, th[:, 0] < az[n - 1])):
            take = beyond & (rng[u] < ranges)
            ranges[take], col[take] = rng[u], u
        # rays without a return: the source column by nominal bearing (for intensities)
        nominal = np.clip(self.camera.cx - self.camera.fx *
                          np.tan(self.angles - math.radians(self.camera.yaw_deg)), 0, n - 1)
        col = np.where(np.isnan(col), nominal, col)
        return ranges, col


def column_points(camera: PinholeCamera, rows: np.ndarray,
                  u: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(azimuth, range) from base_link of the flat-ground points of pixels (u, row).

    ``u`` defaults to every column. Rows at or above the horizon have no ground point: their
    azimuth is taken one pixel below the horizon and their range is +inf.
    """
    rows = np.asarray(rows, dtype=np.float64).reshape(-1)
    if u is None:
        u = np.arange(rows.shape[0], dtype=np.float64)
    below = np.maximum(rows, math.floor(camera.horizon_row) + 1.0)
    p = camera.ground_points(np.asarray(u, dtype=np.float64), below)
    az = np.arctan2(p[..., 1], p[..., 0])
    rng = np.where(rows > camera.horizon_row, np.hypot(p[..., 0], p[..., 1]), np.inf)
    return az, rng


def column_ranges(camera: PinholeCamera, rows: np.ndarray,
                  free_margin: float = DEFAULT_FREE_MARGIN_PX) -> tuple[np.ndarray, np.ndarray]:
    """(azimuth, range) of each column's bottom pixel, without resampling (+inf = free)."""
    rows = np.asarray(rows, dtype=np.float64).reshape(-1)
    az, rng = column_points(camera, rows)
    return az, np.where(rows <= camera.horizon_row + free_margin, np.inf, rng)
