"""Pinhole geometry of the three-camera rig (METHOD.md conventions), ROS-free.

Image coordinates follow OpenCV: u to the right, v (row) down, pixel centres at integers, so
the principal point of a W x H image is ((W-1)/2, (H-1)/2). The horizontal FOV is 60 deg,
pixels are square. Each camera is pitched down so that the horizon of flat ground lies on the
top-quarter line, row H/4: that is the row a bottom pixel takes when a column is free all the
way to the horizon (METHOD.md, "Bottom pixel").

Bearings are REP-103: positive = to the LEFT of the vehicle's x axis.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

CAMERA_NAMES = ('left', 'center', 'right')
CAMERA_YAWS_DEG = {'left': 60.0, 'center': 0.0, 'right': -60.0}
MODEL_WIDTH = 160
MODEL_HEIGHT = 128
HFOV_DEG = 60.0
MOUNT_HEIGHT_M = 0.5


@dataclass(frozen=True)
class PinholeCamera:
    """One camera of the rig. ``yaw_deg`` is the optical axis bearing in the vehicle frame."""

    width: int = MODEL_WIDTH
    height: int = MODEL_HEIGHT
    hfov_deg: float = HFOV_DEG
    yaw_deg: float = 0.0
    mount_height_m: float = MOUNT_HEIGHT_M
    # position of the optical centre in the vehicle frame (x forward, y left), metres
    offset_xy: tuple[float, float] = (0.0, 0.0)
    _cache: dict = field(default_factory=dict, compare=False, repr=False, hash=False)

    @property
    def fx(self) -> float:
        return (self.width / 2.0) / math.tan(math.radians(self.hfov_deg) / 2.0)

    @property
    def fy(self) -> float:
        return self.fx

    @property
    def cx(self) -> float:
        return (self.width - 1) / 2.0

    @property
    def cy(self) -> float:
        return (self.height - 1) / 2.0

    @property
    def horizon_row(self) -> float:
        """Row of the flat-ground horizon: the top-quarter line."""
        return self.height / 4.0

    @property
    def pitch_rad(self) -> float:
        """Downward pitch that puts the horizon on the top-quarter line."""
        return math.atan((self.cy - self.horizon_row) / self.fy)

    @property
    def vfov_deg(self) -> float:
        """Vertical FOV (MuJoCo's ``fovy``)."""
        return math.degrees(2.0 * math.atan((self.height / 2.0) / self.fy))

    def column_bearings_rad(self) -> np.ndarray:
        """Bearing of each column's centre: yaw + atan((cx - u) / fx), radians, REP-103."""
        key = 'bearings'
        if key not in self._cache:
            u = np.arange(self.width, dtype=np.float64)
            self._cache[key] = math.radians(self.yaw_deg) + np.arctan((self.cx - u) / self.fx)
        return self._cache[key]

    def bearing_rad(self, u: float) -> float:
        return math.radians(self.yaw_deg) + math.atan((self.cx - u) / self.fx)

    def depression_rad(self, row: np.ndarray | float) -> np.ndarray | float:
        """Angle below the horizontal of the ray through ``row`` at the optical axis column."""
        return self.pitch_rad + np.arctan((np.asarray(row, dtype=np.float64) - self.cy) / self.fy)

    def ground_points(self, u: np.ndarray, row: np.ndarray) -> np.ndarray:
        """Flat-ground intersection of the rays through pixels (u, row), in the vehicle frame.

        Returns (..., 2) x, y in metres; rows at or above the horizon give +inf.
        """
        u = np.asarray(u, dtype=np.float64)
        row = np.asarray(row, dtype=np.float64)
        # ray in camera coordinates (x right, y down, z forward), then pitch about x
        xr = (u - self.cx) / self.fx
        yr = (row - self.cy) / self.fy
        cp, sp = math.cos(self.pitch_rad), math.sin(self.pitch_rad)
        down = yr * cp + sp          # component along world -z
        fwd = -yr * sp + cp          # component along the camera's horizontal heading
        with np.errstate(divide='ignore', invalid='ignore'):
            t = np.where(down > 1e-9, self.mount_height_m / down, np.inf)
        along = t * fwd
        right = t * xr
        yaw = math.radians(self.yaw_deg)
        cyaw, syaw = math.cos(yaw), math.sin(yaw)
        x = self.offset_xy[0] + along * cyaw + right * syaw
        y = self.offset_xy[1] + along * syaw - right * cyaw
        return np.stack([x, y], axis=-1)

    def ground_ranges(self, u: np.ndarray, row: np.ndarray) -> np.ndarray:
        """Horizontal distance from the camera's optical centre to the ground point of (u, row)."""
        p = self.ground_points(u, row)
        return np.hypot(p[..., 0] - self.offset_xy[0], p[..., 1] - self.offset_xy[1])

    def row_of_ground_distance(self, distance_m: float) -> float:
        """Row (float) whose optical-axis ray meets flat ground ``distance_m`` ahead."""
        angle = math.atan2(self.mount_height_m, distance_m)
        return self.cy + self.fy * math.tan(angle - self.pitch_rad)


def rig(width: int = MODEL_WIDTH, height: int = MODEL_HEIGHT) -> dict[str, PinholeCamera]:
    """The three cameras of METHOD.md: 60 deg HFOV each at yaw +60 / 0 / -60 deg."""
    return {name: PinholeCamera(width=width, height=height, yaw_deg=CAMERA_YAWS_DEG[name])
            for name in CAMERA_NAMES}


# The optional forward stereo pair (for stereo end-to-end baselines): two cameras at the center
# camera's position, STEREO_BASELINE_M apart across the vehicle (left at +B/2, REP-103), both
# looking forward with the center camera's intrinsics and pitch.
STEREO_NAMES = ('stereo_left', 'stereo_right')
STEREO_BASELINE_M = 0.11


def stereo_pair(width: int = MODEL_WIDTH, height: int = MODEL_HEIGHT,
                baseline_m: float = STEREO_BASELINE_M) -> dict[str, PinholeCamera]:
    """The forward stereo pair: yaw 0, optical centres at y = +B/2 (left) and -B/2 (right)."""
    half = baseline_m / 2.0
    return {'stereo_left': PinholeCamera(width=width, height=height, offset_xy=(0.0, half)),
            'stereo_right': PinholeCamera(width=width, height=height, offset_xy=(0.0, -half))}
