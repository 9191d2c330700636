"""Pinhole geometry of the three-camera rig, ROS-free.

Image coordinates follow OpenCV: u to the right, v (row) down, pixel centres at integers, so
the principal point of an ideal W x H camera is ((W-1)/2, (H-1)/2). Without a calibration
(:class:`Intrinsics`, from camera_info or a rig file, see ``rig.py``) a camera is that ideal
pinhole with square pixels and the horizontal FOV ``hfov_deg`` measured edge to edge.
Without an explicit pitch each camera is pitched down so that the horizon of flat ground
lies on the top-quarter line, row H/4: that is the row a bottom pixel takes when a column is
free all the way to the horizon, and the simulated rig is built that way. The constants
below are the simulated rig: the defaults whenever nothing else describes the cameras.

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
class Intrinsics:
    """A calibrated pinhole (camera_info's K) for images of ``width`` x ``height``, pixels."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    def __post_init__(self):
        if not (isinstance(self.width, int) and isinstance(self.height, int)
                and self.width > 0 and self.height > 0):
            raise ValueError(f'intrinsics: width and height must be positive integers, got '
                             f'{self.width!r} x {self.height!r}')
        for name in ('fx', 'fy', 'cx', 'cy'):
            v = getattr(self, name)
            if not math.isfinite(v):
                raise ValueError(f'intrinsics: {name} must be finite, got {v!r}')
        if not (self.fx > 0 and self.fy > 0):
            raise ValueError(f'intrinsics: fx and fy must be > 0, got {self.fx!r}, {self.fy!r}')
        # the optical axis must pass through the image: a principal point outside it is a
        # calibration for another resolution or a corrupt message
        if not (0.0 <= self.cx <= self.width - 1 and 0.0 <= self.cy <= self.height - 1):
            raise ValueError(f'intrinsics: principal point ({self.cx!r}, {self.cy!r}) lies '
                             f'outside the {self.width} x {self.height} image')

    @classmethod
    def ideal(cls, width: int, height: int, hfov_deg: float) -> Intrinsics:
        """The uncalibrated pinhole: centred principal point, square pixels."""
        fx = (width / 2.0) / math.tan(math.radians(hfov_deg) / 2.0)
        return cls(width, height, fx, fx, (width - 1) / 2.0, (height - 1) / 2.0)

    @property
    def hfov_deg(self) -> float:
        """Horizontal FOV edge to edge (pixel edges at -0.5 and W - 0.5)."""
        return math.degrees(math.atan((self.cx + 0.5) / self.fx)
                            + math.atan((self.width - 0.5 - self.cx) / self.fx))

    def cropped(self, x0: int, y0: int, width: int, height: int) -> Intrinsics:
        """The intrinsics of the sub-image [x0, x0 + width) x [y0, y0 + height)."""
        return Intrinsics(int(width), int(height), self.fx, self.fy, self.cx - x0,
                          self.cy - y0)

    def scaled(self, width: int, height: int) -> Intrinsics:
        """The intrinsics of the whole image resized to ``width`` x ``height`` (cv2.resize:
        a pixel centre u maps to (u + 0.5) * s - 0.5, so a centred principal point stays
        centred)."""
        sx, sy = width / self.width, height / self.height
        return Intrinsics(int(width), int(height), self.fx * sx, self.fy * sy,
                          (self.cx + 0.5) * sx - 0.5, (self.cy + 0.5) * sy - 0.5)


@dataclass(frozen=True)
class PinholeCamera:
    """One camera of the rig. ``yaw_deg`` is the optical axis bearing in the vehicle frame.

    ``intrinsics`` None: the ideal pinhole of ``hfov_deg``; given, it must be for
    ``width`` x ``height`` and ``hfov_deg`` is set from it. ``pitch_deg`` None: the pitch
    that puts the horizon on the top-quarter line; given: downward pitch in degrees.
    """

    width: int = MODEL_WIDTH
    height: int = MODEL_HEIGHT
    hfov_deg: float = HFOV_DEG
    yaw_deg: float = 0.0
    mount_height_m: float = MOUNT_HEIGHT_M
    # position of the optical centre in the vehicle frame (x forward, y left), metres
    offset_xy: tuple[float, float] = (0.0, 0.0)
    intrinsics: Intrinsics | None = None
    pitch_deg: float | None = None
    _cache: dict = field(default_factory=dict, compare=False, repr=False, hash=False)

    def __post_init__(self):
        k = self.intrinsics
        if k is not None:
            if (k.width, k.height) != (self.width, self.height):
                raise ValueError(f'intrinsics are for {k.width} x {k.height} images, the '
                                 f'camera is {self.width} x {self.height}: scale them first')
            object.__setattr__(self, 'hfov_deg', k.hfov_deg)
        if not self.mount_height_m > 0:
            raise ValueError(f'mount height must be > 0 m (the cameras look at flat ground '
                             f'below them), got {self.mount_height_m!r}')
        if self.pitch_deg is not None and not -89.0 < self.pitch_deg < 89.0:
            raise ValueError(f'pitch must lie in (-89, 89) deg, got {self.pitch_deg!r}')

    @property
    def fx(self) -> float:
        if self.intrinsics is not None:
            return self.intrinsics.fx
        return (self.width / 2.0) / math.tan(math.radians(self.hfov_deg) / 2.0)

    @property
    def fy(self) -> float:
        return self.fx if self.intrinsics is None else self.intrinsics.fy

    @property
    def cx(self) -> float:
        return (self.width - 1) / 2.0 if self.intrinsics is None else self.intrinsics.cx

    @property
    def cy(self) -> float:
        return (self.height - 1) / 2.0 if self.intrinsics is None else self.intrinsics.cy

    @property
    def horizon_row(self) -> float:
        """Row of the flat-ground horizon: the top-quarter line unless the pitch is given."""
        if self.pitch_deg is None:
            return self.height / 4.0
        return self.cy - self.fy * math.tan(math.radians(self.pitch_deg))

    @property
    def pitch_rad(self) -> float:
        """Downward pitch: given, or the one that puts the horizon on the top-quarter line."""
        if self.pitch_deg is not None:
            return math.radians(self.pitch_deg)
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
    """The simulated rig: 60 deg HFOV each at yaw +60 / 0 / -60 deg (``rig.Rig`` describes
    any other)."""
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
