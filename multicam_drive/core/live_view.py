"""What the live view shows, as plain data (ROS-free, SDK-free): the channel table, the
bottom-pixel line as image-annotation points, the head outputs and the decision as text and
plottable numbers, the driven path, and the per-channel frame limiter.

The SDK-facing packing (Foxglove schemas, the WebSocket server, MCAP files) is in
:mod:`multicam_drive.view.foxglove`; the node (``drive_nodes/live_view.py``) only feeds
decoded messages in. Keeping the content here lets the recorded-bag converter
(``multicam-drive view --mcap``) and the live node draw exactly the same things.
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from multicam_drive.core.camera import CAMERA_NAMES
from multicam_drive.core.controller import BRANCHES, Decision
from multicam_drive.core.indicators import Indicators

# Colours as RGBA in [0, 1] (Foxglove's Color): free columns green, obstacles red, the
# horizon blue: the same as multicam_drive.core.overlay, so the video and the view agree.
GREEN = (0.16, 0.86, 0.16, 1.0)
RED = (1.0, 0.16, 0.16, 1.0)
BLUE = (0.24, 0.47, 1.0, 1.0)
WHITE = (1.0, 1.0, 1.0, 1.0)

# The live view's channels: topic -> (schema, what it carries). The layout
# (docs/foxglove/layout.json) and docs/live_view.md name these topics; the Foxglove schema
# names are the standard ones, 'json' channels carry the JSON schemas below.
CHANNELS: dict[str, tuple[str, str]] = {
    **{f'/{c}/image': ('foxglove.RawImage', f'{c} camera image') for c in CAMERA_NAMES},
    **{f'/{c}/annotations': ('foxglove.ImageAnnotations',
                             f'{c}: bottom-pixel line, horizon, head output')
       for c in CAMERA_NAMES},
    **{f'/{c}/scan': ('foxglove.LaserScan', f'{c} free-space scan') for c in CAMERA_NAMES},
    '/indicators': ('json', 'Lc, L_l, L_r, G, M, window means, theta, speed, the decision '
                            'numbers (plottable)'),
    '/decision': ('json', 'branch, side, steering, velocity scale, ratios, and one line of '
                          'text'),
    '/command': ('json', 'route command and confidence'),
    '/cmd_vel': ('json', 'linear_x (m/s), angular_z (rad/s)'),
    '/odom': ('json', 'x, y, yaw, v, w of the odometry (plottable)'),
    '/tf': ('foxglove.FrameTransforms', 'odom -> base_link from the odometry'),
    '/path': ('foxglove.PosesInFrame', 'the driven path (odom frame)'),
    '/plan': ('foxglove.PosesInFrame', 'the planned route (simulator)'),
    '/route_map': ('foxglove.RawImage', 'the route map MapNet reads'),
    '/top_down': ('foxglove.RawImage', 'simulator: the map view'),
    '/diagnostics': ('foxglove.Log', 'one line per /diagnostics status'),
    '/events': ('foxglove.Log', 'simulator: interventions, collisions'),
    '/episode_metrics': ('json', 'simulator: the metrics of the last episode'),
}

INDICATOR_KEYS = tuple(Indicators.__dataclass_fields__)
DECISION_KEYS = ('branch_id', 'side_sign', 'steering', 'velocity_scale', 'ratio_left',
                 'ratio_center', 'ratio_right')


def _number_schema(keys, title: str, strings: tuple[str, ...] = ()) -> dict:
    props = {k: {'type': 'number'} for k in keys}
    props.update({k: {'type': 'string'} for k in strings})
    return {'title': title, 'type': 'object', 'properties': props}


# JSON schemas (schema name -> schema) of the plottable channels: Foxglove's Plot panel
# offers every 'number' property (e.g. /indicators.Lc).
JSON_SCHEMAS: dict[str, tuple[str, dict]] = {
    '/indicators': ('multicam_drive.Indicators', _number_schema(
        INDICATOR_KEYS + DECISION_KEYS, 'navigation indicators and decision')),
    '/decision': ('multicam_drive.Decision', _number_schema(
        DECISION_KEYS, 'Algorithm 1 decision', ('branch', 'side', 'text'))),
    '/command': ('multicam_drive.RouteCommand', _number_schema(
        ('confidence',), 'route command', ('command',))),
    '/cmd_vel': ('multicam_drive.Velocity', _number_schema(
        ('linear_x', 'angular_z'), 'velocity command')),
    '/odom': ('multicam_drive.Odometry', _number_schema(
        ('x', 'y', 'yaw', 'v', 'w'), 'odometry pose and twist')),
    '/episode_metrics': ('multicam_drive.EpisodeMetrics',
                         {'title': 'episode metrics', 'type': 'object'}),
}


@dataclass(frozen=True)
class LinePoints:
    """The bottom-pixel line in image pixels: (n, 2) points (x, y) and one colour each."""

    points: np.ndarray
    colors: list[tuple[float, float, float, float]]


def bottom_line(rows: np.ndarray, image_height: int, width: int, height: int,
                free_margin: float = 0.5) -> LinePoints:
    """Column u's bottom-pixel row (in a model input of ``image_height`` rows and
    ``len(rows)`` columns) as a point in an image of ``width`` x ``height``, at the pixel
    centre; green where the column is free to the horizon (row at or above H / 4, as in
    :func:`multicam_drive.core.overlay.draw_overlay`), red where something stands."""
    rows = np.asarray(rows, dtype=np.float64).reshape(-1)
    n = rows.shape[0]
    if n < 1:
        raise ValueError('rows: no columns')
    if not image_height > 0 or not width > 0 or not height > 0:
        raise ValueError(f'sizes must be > 0: image_height {image_height}, image '
                         f'{width}x{height}')
    sx, sy = width / n, height / float(image_height)
    xs = (np.arange(n) + 0.5) * sx
    ys = (np.clip(rows, 0.0, image_height - 1.0) + 0.5) * sy
    free = rows <= image_height / 4.0 + free_margin
    return LinePoints(np.stack([xs, ys], axis=1),
                      [GREEN if f else RED for f in free.tolist()])


def horizon_y(image_height: int, height: int) -> float:
    """The horizon line (top quarter of the model input) in an image ``height`` tall."""
    return (image_height / 4.0) * height / float(image_height)


def head_text(camera: str, value: float | None) -> str:
    """The head output as overlay text: steering for the center camera (positive = LEFT),
    P(intersection) for a side camera; '' before the first one arrived."""
    if value is None:
        return ''
    if camera == 'center':
        return f'steer {value:+.2f}'
    return f'P(int) {value:.2f}'


def indicator_values(ind: Indicators, dec: Decision) -> dict[str, float]:
    """Every indicator and the decision's numbers, by name (the /indicators message)."""
    out = ind.as_dict()
    out.update(decision_numbers(dec))
    return out


def decision_numbers(dec: Decision) -> dict[str, float]:
    """The decision as numbers: branch_id 0 keep / 1 avoid / 2 navigate, side_sign +1 left
    / -1 right (the indicators message's convention, multicam_drive.msg_bridges.results)."""
    return {'branch_id': float(BRANCHES.index(dec.branch)),
            'side_sign': 1.0 if dec.side == 'left' else -1.0,
            'steering': float(dec.steering), 'velocity_scale': float(dec.velocity_scale),
            'ratio_left': float(dec.ratios[0]), 'ratio_center': float(dec.ratios[1]),
            'ratio_right': float(dec.ratios[2])}


def decision_text(dec: Decision, center_only: bool = False) -> str:
    """One line for a text panel, e.g. ``navigate left | steer +0.31 | v 0.80 |
    L 0.30 C 0.50 R 0.20``. The side only matters on the avoid / navigate branches."""
    head = dec.branch if dec.branch == 'keep' else f'{dec.branch} {dec.side}'
    left, center, right = dec.ratios
    text = (f'{head} | steer {dec.steering:+.2f} | v {dec.velocity_scale:.2f} | '
            f'L {left:.2f} C {center:.2f} R {right:.2f}')
    return text + (' | center only' if center_only else '')


def decision_message(ind: Indicators, dec: Decision) -> dict:
    """The /decision message: the numbers, branch and side by name, and the text."""
    return {**decision_numbers(dec), 'branch': dec.branch, 'side': dec.side,
            'text': decision_text(dec, ind.center_only)}


def yaw_quaternion(yaw: float) -> tuple[float, float, float, float]:
    """(x, y, z, w) of a rotation by ``yaw`` about z."""
    return (0.0, 0.0, math.sin(yaw / 2.0), math.cos(yaw / 2.0))


class Trail:
    """The driven path: odometry positions at least ``spacing`` m apart, the newest
    ``max_points`` of them (older ones fall off, so a long run costs a bounded message).
    A jump back to the start (a new episode) or of more than ``reset_jump`` m clears it."""

    def __init__(self, spacing: float = 0.05, max_points: int = 4000,
                 reset_jump: float = 5.0):
        if not spacing > 0 or max_points < 2:
            raise ValueError('spacing must be > 0 and max_points >= 2')
        self.spacing, self.reset_jump = float(spacing), float(reset_jump)
        self.points: deque[tuple[float, float, float]] = deque(maxlen=int(max_points))

    def add(self, x: float, y: float, yaw: float) -> bool:
        """Add a pose; True when the trail changed."""
        if self.points:
            px, py, _ = self.points[-1]
            d = math.hypot(x - px, y - py)
            if d > self.reset_jump:
                self.points.clear()
            elif d < self.spacing:
                return False
        self.points.append((float(x), float(y), float(yaw)))
        return True


class Throttle:
    """At most one frame per ``min_interval_s`` per key (wall seconds): the live view drops
    frames instead of queueing them, so a fast lock-stepped simulation or a slow client never
    builds a backlog. ``min_interval_s`` 0 lets every frame through."""

    def __init__(self, min_interval_s: float):
        if min_interval_s < 0:
            raise ValueError(f'min_interval_s must be >= 0, got {min_interval_s}')
        self.min_interval_s = float(min_interval_s)
        self._last: dict[str, float] = {}

    def peek(self, key: str, now_s: float) -> bool:
        """Would a frame for ``key`` go through now (nothing is recorded)?"""
        last = self._last.get(key)
        return last is None or not 0.0 <= now_s - last < self.min_interval_s

    def ready(self, key: str, now_s: float) -> bool:
        """Let a frame through now (and start the next interval), or False."""
        if not self.peek(key, now_s):
            return False
        self._last[key] = now_s
        return True


def diagnostic_level_name(level: int) -> str:
    """A /diagnostics level (0 OK, 1 WARN, 2 ERROR, 3 STALE) as a Foxglove LogLevel name."""
    return {0: 'Info', 1: 'Warning', 2: 'Error', 3: 'Warning'}.get(int(level), 'Error')


def diagnostic_line(name: str, level: int, message: str, values: dict[str, str]) -> str:
    """One log line of a /diagnostics status: ``name: message (k=v, ...)`` with at most six
    values, so a line stays readable in a Log panel."""
    level_text = {0: 'OK', 1: 'WARN', 2: 'ERROR', 3: 'STALE'}.get(int(level), str(level))
    shown = ', '.join(f'{k}={v}' for k, v in list(values.items())[:6])
    return f'[{level_text}] {name}: {message}' + (f' ({shown})' if shown else '')
