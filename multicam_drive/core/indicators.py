"""Navigation indicators (docs/method.md section 4) as pure numpy functions. No ROS.

Inputs are the per-column bottom-pixel rows of one frame of each camera (``left``,
``center``, ``right``; arrays of length W holding a row in [0, H-1]), the route command,
the side cameras' P(intersection) and the current forward speed. Everything is in the ROS
convention (REP-103): positive bearings and steering point LEFT.

Windows (column index ranges of a W-column camera):

* ``Wc``  : center camera, columns [W/4, 3W/4)
* ``W1_l``: left camera, its inner half [W/2, W) (the columns nearest the front);
  ``W1_r``: right camera [0, W/2)
* ``W2_l``: the whole left camera plus the center camera's left half [0, W/2);
  ``W2_r``: the whole right camera plus the center camera's right half [W/2, W)
* ``W3_l``: a sliding window of width W/4 over the left camera, largest mean wins, ties
  (within ``tie_eps``) broken toward the front; ``theta_l`` is its centre column's bearing.
  ``W3_r`` mirrors it on the right camera.

Center-only rule (the single-view ablation "SV", and fusion's fallback when a side camera is
missing): the side windows come from the center camera alone, W1_l = [0, W/4),
W2_l = [0, W/2), W3_l slides over [0, W/2) with the center camera's bearings, and
G_l = G_r = 0 (no side intersection detector); mirrored on the right.
"""
from __future__ import annotations

import functools
import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass

import numpy as np

from multicam_drive.core.camera import CAMERA_NAMES, PinholeCamera, rig

COMMANDS = ('turn_left', 'go_forward', 'turn_right')


@dataclass(frozen=True)
class IndicatorParams:
    """The constants of docs/method.md section 4; every one is a ROS parameter with this default."""

    alpha: float = 20.0   # sigmoid gain
    beta: float = 0.25    # longitudinal free-space threshold
    gamma: float = 0.15   # lateral free-space threshold
    tie_eps: float = 1e-6  # sliding-window tie tolerance
    # Wc: this share of the center camera's columns, centred. the paper: 0.5 (the middle
    # half); 1.0 here: the whole camera, so Lc covers the robot's width (docs/method.md, Departures)
    center_window: float = 1.0
    # the most min(Wc) may rise per second of frame stamps (FreeSpaceMemory); 0 = no limit,
    # the paper's per-frame rule. 1.0 here (docs/method.md, Departures)
    min_wc_rise: float = 1.0
    # the rise cap starts from the median of this many frames' min(Wc) (FreeSpaceMemory);
    # 1 = from the last frame. 3 (a drop in one frame of three not held) was measured and not
    # better (docs/method.md, Departures)
    min_wc_window: int = 1
    # a row in the bottom quarter of the image, in one column, more than this many rows
    # below both neighbours' is read as its higher neighbour's (drop_column_spikes); 0 =
    # off, the paper. 20 here (docs/method.md, Departures)
    column_spike: int = 20
    # rows of a rig other than the simulated one are read as the simulated rig's rows of the
    # same ground distance (to_reference_rows) before w, so beta, gamma and sigma mean the
    # same distances on every rig, and Wc is the center columns inside the simulated
    # camera's bearings (reference_columns); False = the rig's own rows and columns, the
    # paper's formula (docs/method.md, Departures)
    reference_rig: bool = True


def drop_column_spikes(rows: np.ndarray, height: int, rise: float) -> np.ndarray:
    """Bottom-pixel rows with one-column spikes near the bumper removed: a row at or below
    3H/4 that lies more than ``rise`` rows below BOTH neighbours' is replaced by the larger
    (nearer) of the two. No obstacle is one column wide there (a column is 0.375 deg, a few
    millimetres at the bumper), the exact labels of the held-out frames never are, and the
    network's are a false obstacle that stops the robot (docs/method.md, Departures). Edge columns
    compare with their one neighbour. ``rise`` <= 0 returns the rows unchanged."""
    r = np.asarray(rows, dtype=np.float32)
    if rise <= 0 or r.shape[-1] < 2:
        return r
    left = np.concatenate([r[..., 1:2], r[..., :-1]], axis=-1)
    right = np.concatenate([r[..., 1:], r[..., -2:-1]], axis=-1)
    spike = (r >= 0.75 * height) & (left < r - rise) & (right < r - rise)
    return np.where(spike, np.maximum(left, right), r)


def to_reference_rows(rows: np.ndarray, camera: PinholeCamera) -> np.ndarray:
    """``camera``'s bottom-pixel rows as the rows the simulated rig's camera of the same
    image size (mount 0.5 m, 60 deg HFOV, horizon at H/4) sees the same ground at.

    w = free_space(row) and with it every threshold on w (beta, gamma, sigma) is a distance
    only through the rig: the same obstacle 1.2 m ahead lies on row 87 of the simulated
    camera, on row 61 of one at 0.30 m and 70 deg, where w reads 0.70 instead of 0.42 and the
    robot would brake and swerve at half the distance. A row of a pinhole pitched about its
    x axis is one distance along the camera's heading (mount height / tan(depression)), the
    same for every column; the reference camera's row of that distance replaces it. Rows at
    or above the horizon map to the reference's horizon row, ground nearer than its last row
    to the last row. The simulated camera maps onto itself, bit for bit."""
    r = np.asarray(rows, dtype=np.float32)
    ref = _reference_camera(camera.width, camera.height)
    if (camera.mount_height_m, camera.fy, camera.cy, camera.horizon_row) == (
            ref.mount_height_m, ref.fy, ref.cy, ref.horizon_row):
        return r
    # the same distance d: tan(depression) = mount height / d in both cameras; a row at or
    # above the horizon (depression <= 0) lands at or above the reference's, clipped onto it
    dep = np.arctan(ref.mount_height_m / camera.mount_height_m
                    * np.tan(np.asarray(camera.depression_rad(r), dtype=np.float64)))
    out = ref.cy + ref.fy * np.tan(dep - ref.pitch_rad)
    return np.clip(out, ref.horizon_row, camera.height - 1).astype(np.float32)


@functools.lru_cache(maxsize=32)
def reference_columns(camera: PinholeCamera, c0: int) -> np.ndarray:
    """(W,) bool: the center ``camera``'s columns that Wc takes, read on the simulated rig.

    Wc is the simulated camera's columns c0 .. W - 1 - c0 (``center_window``); another rig's
    are those whose bearing lies inside the same bearings. A wider lens would otherwise put
    ground beside the robot's path into Lc: a center camera of 70 deg sees the kerb of the
    robot's own lane in its outer columns, and with exact bottom pixels Lc stays at 0.33
    on a free straight road (shifted domain, seed 700 complex), below sigma, so the robot
    never leaves the avoid branch. A narrower lens keeps every column. The simulated camera
    maps onto itself."""
    ref = _reference_camera(camera.width, camera.height)
    cols = np.zeros(camera.width, bool)
    if (camera.fx, camera.cx) == (ref.fx, ref.cx):
        cols[c0:camera.width - c0] = True
        return cols
    lim = abs(ref.bearing_rad(c0 - 0.5))            # the window's outer edge
    u = np.arange(camera.width, dtype=np.float64)
    cols[np.abs(np.arctan((camera.cx - u) / camera.fx)) <= lim] = True
    return cols


@functools.lru_cache(maxsize=8)
def _reference_camera(width: int, height: int) -> PinholeCamera:
    """The simulated rig's camera at this image size (every frame asks for it)."""
    return PinholeCamera(width=width, height=height)


class FreeSpaceMemory:
    """Obstacles do not vanish in one frame: a rate limit on the rise of min(Wc), the free
    space Lc reads, between frames. Drops pass at once (an obstacle that appears is seen at
    once); a rise is capped at ``rate`` per second of frame stamps above the median of the
    last ``window`` frames' min(Wc), so one frame in which the network misses a seen obstacle
    cannot turn Lc from "stop" to "full speed", and a drop held in fewer than half of those
    frames (a one-frame false obstacle: a column or two of the net at the bottom row) is not
    held either. ``window`` 1: the cap starts from the last frame (every drop is held).
    ``rate`` 0 switches it off. A gap of more than ``reset_after`` s or a stamp that goes
    back (a new bag, a reset simulator) starts afresh. Pure state, no clock of its own."""

    def __init__(self, rate: float, reset_after: float = 1.0, window: int = 1):
        if rate < 0:
            raise ValueError(f'min_wc_rise must be >= 0, got {rate!r}')
        if window < 1 or window % 2 == 0:
            raise ValueError(f'min_wc_window must be odd and >= 1, got {window!r}')
        self.rate, self.reset_after, self.window = float(rate), float(reset_after), int(window)
        self.reset()

    def reset(self) -> None:
        self._last: list[tuple[float, float]] = []   # (stamp s, min(Wc) used), oldest first

    def cap(self, stamp: float) -> float | None:
        """The largest min(Wc) the frame at ``stamp`` (s) may use; None = no cap."""
        if self.rate <= 0 or not self._last:
            return None
        dt = stamp - self._last[-1][0]
        if dt < 0 or dt > self.reset_after:
            return None
        # the median (fewer frames than the window, at a start: the upper one, so a drop in
        # one frame of two is not held yet), rising at ``rate`` from the newest frame at or
        # below it: a steady rise or a held value still gains ``rate`` per second
        base = sorted(w for _, w in self._last)[len(self._last) // 2]
        t0 = max(t for t, w in self._last if w <= base)
        return base + self.rate * (stamp - t0)

    def update(self, stamp: float, min_wc: float) -> None:
        """Record the min(Wc) the frame at ``stamp`` used (Indicators.min_Wc)."""
        if self._last and not 0.0 <= stamp - self._last[-1][0] <= self.reset_after:
            self._last = []
        self._last = [*self._last, (float(stamp), float(min_wc))][-self.window:]


@dataclass(frozen=True)
class Indicators:
    """One fused step. Angles in radians (REP-103), free-space values in [0, 1]."""

    Lc: float
    L_l: float
    L_r: float
    G_l: float
    G_r: float
    Mc: float
    M_l: float
    M_r: float
    mean_Wc: float
    min_Wc: float
    min_W1_l: float
    min_W1_r: float
    mean_W2_l: float
    mean_W2_r: float
    mean_W3_l: float
    mean_W3_r: float
    theta_l: float
    theta_r: float
    speed: float
    center_only: bool = False

    def as_dict(self) -> dict[str, float]:
        return {k: float(v) for k, v in asdict(self).items()}


def sigmoid(x: float) -> float:
    # numerically safe for large |x|
    if x >= 0:
        return 1.0 / (1.0 + math.exp(-x))
    e = math.exp(x)
    return e / (1.0 + e)


def free_space(rows: np.ndarray, height: int) -> np.ndarray:
    """w = clip((H - 1 - r) / (0.75 H - 1), 0, 1): 1 = free to the top-quarter line."""
    return np.clip((height - 1 - np.asarray(rows, dtype=np.float64)) / (0.75 * height - 1.0),
                   0.0, 1.0)


class _CameraGeometry:
    """Cached per-size (and per-rig) geometry: column bearings and sliding-window centre
    bearings. ``cameras`` None: the simulated rig."""

    _cache: dict[tuple, _CameraGeometry] = {}

    def __init__(self, width: int, height: int,
                 cameras: tuple[PinholeCamera, PinholeCamera, PinholeCamera] | None = None):
        self.width, self.height = width, height
        self.k = width // 4
        if cameras is None:
            cams = rig(width, height)
        else:
            cams = dict(zip(CAMERA_NAMES, cameras))
            for n, c in cams.items():
                if (c.width, c.height) != (width, height):
                    raise ValueError(f'{n} camera is {c.width} x {c.height}, the bottom '
                                     f'pixels are {width} x {height}')
        half = width // 2
        k = self.k
        # window centres (u of the centre column) for start positions s: s + (k - 1) / 2
        def centres(n_cols: int) -> np.ndarray:
            return np.arange(n_cols - k + 1, dtype=np.float64) + (k - 1) / 2.0
        self.theta_side = {
            'left': np.array([cams['left'].bearing_rad(u) for u in centres(width)]),
            'right': np.array([cams['right'].bearing_rad(u) for u in centres(width)]),
        }
        # center-only: left half [0, W/2) and right half [W/2, W) of the center camera
        self.theta_center_only = {
            'left': np.array([cams['center'].bearing_rad(u) for u in centres(half)]),
            'right': np.array([cams['center'].bearing_rad(u + half) for u in centres(half)]),
        }

    @classmethod
    def get(cls, width: int, height: int,
            cameras: tuple[PinholeCamera, PinholeCamera, PinholeCamera] | None = None
            ) -> _CameraGeometry:
        key = (width, height, cameras)
        if key not in cls._cache:
            cls._cache[key] = cls(width, height, cameras)
        return cls._cache[key]


def sliding_window(w: np.ndarray, k: int, bearings: np.ndarray,
                   tie_eps: float = 1e-6) -> tuple[float, float]:
    """Best window of width ``k`` over ``w``: (mean, centre bearing).

    Largest mean wins; means within ``tie_eps`` of the best are ties, broken toward the
    front (smallest |bearing|), so left and right are mirror images.
    """
    # each window summed directly (no running-sum cancellation), so a window of ones has
    # mean exactly 1 and no mean exceeds the largest value
    means = np.convolve(w, np.ones(k), mode='valid') / k
    best = means.max()
    ties = np.flatnonzero(means >= best - tie_eps)
    pick = ties[np.argmin(np.abs(bearings[ties]))]
    return float(means[pick]), float(bearings[pick])


def global_indicators(command: str, p_left: float, p_right: float) -> tuple[float, float]:
    """G_l, G_r from the route command and the side cameras' P(intersection)."""
    if command == 'turn_left':
        return float(p_left), 0.0
    if command == 'turn_right':
        return 0.0, float(p_right)
    if command == 'go_forward':
        return 0.0, 0.0
    raise ValueError(f'unknown route command {command!r}; expected one of {COMMANDS}')


def compute_indicators(center: np.ndarray, left: np.ndarray | None, right: np.ndarray | None,
                       height: int, command: str = 'go_forward', p_left: float = 0.0,
                       p_right: float = 0.0, speed: float = 0.0,
                       params: IndicatorParams = IndicatorParams(),
                       min_wc_cap: float | None = None,
                       cameras: Mapping[str, PinholeCamera] | None = None) -> Indicators:
    """All indicators of one step. ``left``/``right`` None -> the center-only rule.
    ``min_wc_cap``: the most min(Wc) may be this frame (FreeSpaceMemory.cap); None = none.
    ``cameras``: the rig at the rows' size (``rig.Rig.models``), whose yaws and intrinsics
    give theta_l / theta_r and whose geometry turns rows into the simulated rig's
    (``to_reference_rows``, with ``params.reference_rig``); None = the simulated rig."""
    def own_rows(rows, name):
        rows = drop_column_spikes(rows, height, params.column_spike)
        if cameras is None or not params.reference_rig:
            return rows
        return to_reference_rows(rows, cameras[name])

    center = own_rows(center, 'center')
    width = center.shape[-1]
    geo = _CameraGeometry.get(width, height, None if cameras is None else tuple(
        cameras[n] for n in CAMERA_NAMES))
    k, half, q = geo.k, width // 2, width // 4
    wc_all = free_space(center, height)
    center_only = left is None or right is None
    if center_only:
        w1_l, w1_r = wc_all[:q], wc_all[width - q:]
        w2_l, w2_r = wc_all[:half].mean(), wc_all[half:].mean()
        w3_l, th_l = sliding_window(wc_all[:half], k, geo.theta_center_only['left'],
                                    params.tie_eps)
        w3_r, th_r = sliding_window(wc_all[half:], k, geo.theta_center_only['right'],
                                    params.tie_eps)
        g_l = g_r = 0.0
        if command not in COMMANDS:
            global_indicators(command, 0.0, 0.0)  # raises the same error
    else:
        wl = free_space(own_rows(left, 'left'), height)
        wr = free_space(own_rows(right, 'right'), height)
        if wl.shape != wc_all.shape or wr.shape != wc_all.shape:
            raise ValueError(f'camera widths differ: left {wl.shape}, center {wc_all.shape}, '
                             f'right {wr.shape}')
        w1_l, w1_r = wl[half:], wr[:half]
        w2_l = (wl.sum() + wc_all[:half].sum()) / (width + half)
        w2_r = (wr.sum() + wc_all[half:].sum()) / (width + width - half)
        w3_l, th_l = sliding_window(wl, k, geo.theta_side['left'], params.tie_eps)
        w3_r, th_r = sliding_window(wr, k, geo.theta_side['right'], params.tie_eps)
        g_l, g_r = global_indicators(command, p_left, p_right)
    c0 = int(round(width * (1.0 - params.center_window) / 2.0))
    if cameras is not None and params.reference_rig:
        wc = wc_all[reference_columns(cameras['center'], c0)]
    else:
        wc = wc_all[c0:width - c0]
    min_wc, mean_wc = float(wc.min()), float(wc.mean())
    if min_wc_cap is not None:
        min_wc = min(min_wc, float(min_wc_cap))
    min_w1_l, min_w1_r = float(w1_l.min()), float(w1_r.min())
    a = params.alpha
    lc = min(1.0, sigmoid(a * (min_wc - params.beta)))
    # (1 - v) raises lateral safety at low speed; clipped at 0 for v > 1 m/s
    l_l = min(1.0, max(0.0, sigmoid(a * (min_w1_l - params.gamma)) + (1.0 - speed)))
    l_r = min(1.0, max(0.0, sigmoid(a * (min_w1_r - params.gamma)) + (1.0 - speed)))
    mc = mean_wc * lc
    if lc < 0.5:
        m_l = w3_l * (1.0 - lc) * l_l
        m_r = w3_r * (1.0 - lc) * l_r
    else:
        m_l = w3_l * g_l * l_l
        m_r = w3_r * g_r * l_r
    return Indicators(Lc=lc, L_l=l_l, L_r=l_r, G_l=g_l, G_r=g_r, Mc=mc, M_l=m_l, M_r=m_r,
                      mean_Wc=mean_wc, min_Wc=min_wc, min_W1_l=min_w1_l, min_W1_r=min_w1_r,
                      mean_W2_l=float(w2_l), mean_W2_r=float(w2_r),
                      mean_W3_l=w3_l, mean_W3_r=w3_r, theta_l=th_l, theta_r=th_r,
                      speed=float(speed), center_only=center_only)
