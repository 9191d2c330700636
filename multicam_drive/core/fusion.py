"""Indicator fusion without ROS: which results of the three cameras belong to one step
(:class:`FrameMatcher`), the speed a frame is fused with (:class:`OdomHistory`), and the
whole per-frame step (:class:`FusionPipeline`: matching, route command, odometry, free-space
memory, indicators and Algorithm 1).

Pure Python and numpy. FrameMatcher and OdomHistory take one time unit for everything:
message stamps for matching, the receiving node's clock (``now``) for staleness;
FusionPipeline takes integer nanoseconds. The center camera drives the pipeline: a
step is produced for each center frame (bottom pixels and steering with one stamp). Each side
camera's bottom pixels and P(intersection) are matched to it by stamp within ``tolerance``
(an inexact match waits up to ``sync_wait`` when that side's next frame, judged by its frame
period, will be closer: in lock-step simulation all cameras share one stamp and the previous
side frame must not stand in for the one still on its way);
a side whose newest result is older than ``side_timeout`` (receive time) is missing, and the
step falls back to the center-only rule. If both sides are alive but neither has a result
within tolerance after ``sync_wait``, the nearest results are used and the step is flagged
``approximate``. A clock that jumps backwards (sim reset, bag loop) clears everything.
"""
from __future__ import annotations

from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from multicam_drive.core.camera import PinholeCamera
from multicam_drive.core.controller import (
    ControllerParams,
    Decision,
    decide,
    hold_of,
    turning_of,
)
from multicam_drive.core.indicators import (
    FreeSpaceMemory,
    IndicatorParams,
    Indicators,
    compute_indicators,
)

SIDES = ('left', 'right')


@dataclass
class FusedFrame:
    """Inputs of one fused step."""

    stamp: float
    frame_id: str
    center: np.ndarray
    steering: float
    left: np.ndarray | None
    right: np.ndarray | None
    p_left: float
    p_right: float
    approximate: bool = False

    @property
    def center_only(self) -> bool:
        return self.left is None or self.right is None


@dataclass
class _Side:
    rows: deque = field(default_factory=lambda: deque(maxlen=8))   # (stamp, rows)
    probs: deque = field(default_factory=lambda: deque(maxlen=8))  # (stamp, p)
    last_rx: float | None = None


def fresh(value, rx, now, timeout, default):
    """``value`` if it arrived (at ``rx``) at most ``timeout`` before ``now`` and not after
    it (a clock that jumped back), else ``default`` (also when it never arrived: ``rx``
    None). Any time unit, the same for all three."""
    return value if rx is not None and 0 <= now - rx <= timeout else default


class OdomHistory:
    """Recent odometry as (stamp, speed, receive time), and the speed a frame is fused with.

    By stamp: the newest sample stamped at or before the frame and at most ``timeout``
    before it, so a frame meets the same odometry live and replayed at any rate (the newest
    arrival depends on how fast perception ran). Odometry stamped on another clock (no
    sample within ``timeout`` of the frame's stamp): the newest arrival, if it came at most
    ``timeout`` before ``now``. Else ``default``. One time unit for all arguments."""

    def __init__(self, size: int = 64):
        self._h: deque = deque(maxlen=size)

    def add(self, stamp, speed: float, rx) -> None:
        self._h.append((stamp, speed, rx))

    def speed_for(self, stamp, now, timeout, default: float) -> float:
        best = max((s for s in self._h if 0 <= stamp - s[0] <= timeout),
                   key=lambda s: s[0], default=None)
        if best is not None:
            return best[1]
        if not self._h:
            return default
        _, speed, rx = self._h[-1]
        return fresh(speed, rx, now, timeout, default)


def _nearest(history: deque, stamp: float) -> tuple[float, object] | None:
    if not history:
        return None
    return min(history, key=lambda item: abs(item[0] - stamp))


class FrameMatcher:
    """Collects per-camera results and emits :class:`FusedFrame` s."""

    def __init__(self, tolerance: float = 0.05, side_timeout: float = 0.5,
                 sync_wait: float = 0.1):
        self.tolerance = tolerance
        self.side_timeout = side_timeout
        self.sync_wait = sync_wait
        self.reset()

    def reset(self) -> None:
        self._sides = {s: _Side() for s in SIDES}
        self._center_rows: dict[float, tuple[str, np.ndarray]] = {}
        self._center_steer: dict[float, float] = {}
        self._pending: tuple[float, str, np.ndarray, float, float] | None = None
        self._last_emitted: float | None = None
        self._last_now: float | None = None
        self.approximate_count = 0

    def _clock(self, now: float) -> None:
        if self._last_now is not None and now < self._last_now:
            self.reset()
        self._last_now = now

    def _stale_center(self, stamp: float) -> bool:
        return self._last_emitted is not None and stamp <= self._last_emitted

    def add_center_rows(self, stamp: float, frame_id: str, rows: np.ndarray, now: float
                        ) -> None:
        self._clock(now)
        if self._stale_center(stamp):
            return
        self._center_rows[stamp] = (frame_id, rows)
        self._complete_center(stamp, now)

    def add_center_steering(self, stamp: float, steering: float, now: float) -> None:
        self._clock(now)
        if self._stale_center(stamp):
            return
        self._center_steer[stamp] = steering
        self._complete_center(stamp, now)

    def _complete_center(self, stamp: float, now: float) -> None:
        if stamp in self._center_rows and stamp in self._center_steer:
            frame_id, rows = self._center_rows.pop(stamp)
            steer = self._center_steer.pop(stamp)
            self._pending = (stamp, frame_id, rows, steer, now)
            # drop anything older than the newest complete frame
            for d in (self._center_rows, self._center_steer):
                for k in [k for k in d if k <= stamp]:
                    del d[k]
        for d in (self._center_rows, self._center_steer):
            while len(d) > 8:
                del d[min(d)]

    def add_side_rows(self, side: str, stamp: float, rows: np.ndarray, now: float) -> None:
        self._clock(now)
        s = self._sides[side]
        s.rows.append((stamp, rows))
        s.last_rx = now

    def add_side_probability(self, side: str, stamp: float, p: float, now: float) -> None:
        self._clock(now)
        self._sides[side].probs.append((stamp, p))

    @staticmethod
    def _closer_may_come(side: _Side, stamp: float) -> bool:
        """True when the side's next frame (newest + its frame period) will be nearer to
        ``stamp`` than anything it has sent: its newest frame is older than ``stamp`` by more
        than half a period. Unknown period (fewer than 3 frames): False."""
        stamps = sorted(item[0] for item in side.rows)
        if len(stamps) < 3 or stamps[-1] >= stamp:
            return False
        period = float(np.median(np.diff(stamps)))
        return stamp - stamps[-1] > period / 2.0

    def side_missing(self, side: str, now: float) -> bool:
        last = self._sides[side].last_rx
        return last is None or now - last > self.side_timeout

    def poll(self, now: float) -> FusedFrame | None:
        """The next fused step, if one is ready at ``now``; else None."""
        self._clock(now)
        if self._pending is None:
            return None
        stamp, frame_id, rows, steer, rx = self._pending
        matched: dict[str, tuple[np.ndarray, float] | None] = {}
        approximate = False
        for side in SIDES:
            if self.side_missing(side, now):
                matched[side] = None
                continue
            s = self._sides[side]
            best = _nearest(s.rows, stamp)
            if abs(best[0] - stamp) > self.tolerance:
                if now - rx < self.sync_wait:
                    return None  # wait a little for the matching side frame
                approximate = True
            elif self._closer_may_come(s, stamp) and now - rx < self.sync_wait:
                return None  # within tolerance, but that side's next frame will be closer
            best_p = _nearest(s.probs, best[0])
            p = float(best_p[1]) if best_p and abs(best_p[0] - best[0]) <= self.tolerance \
                else 0.0
            matched[side] = (best[1], p)
        self._pending = None
        self._last_emitted = stamp
        if approximate:
            self.approximate_count += 1
        if matched['left'] is None or matched['right'] is None:
            return FusedFrame(stamp, frame_id, rows, steer, None, None, 0.0, 0.0, approximate)
        (lr, pl), (rr, pr) = matched['left'], matched['right']
        return FusedFrame(stamp, frame_id, rows, steer, lr, rr, pl, pr, approximate)


NS = 1_000_000_000
STAMP_JUMP_NS = NS   # center stamps this far behind the newest one: the source restarted


def _ns(seconds: float) -> int:
    """A time window in integer ns, as stamps are: ten 50 ms frames make exactly 0.5 s."""
    return int(round(seconds * NS))


def _within(since: int | None, stamp: int, window: int) -> bool:
    """``stamp`` is at most ``window`` ns after ``since`` (None: never)."""
    return since is not None and 0 <= stamp - since <= window


@dataclass(frozen=True)
class FusionConfig:
    """indicator_fusion's parameters (times in seconds, as declared on the node)."""

    image_height: int = 128
    indicators: IndicatorParams = IndicatorParams()
    controller: ControllerParams = ControllerParams()
    stamp_tolerance: float = 0.05
    side_timeout: float = 0.5
    sync_wait: float = 0.1
    command_timeout: float = 2.0
    odom_timeout: float = 0.5
    assumed_speed: float = 1.0


class FrameRejected(ValueError):
    """A matched frame the indicators cannot be computed from (e.g. camera widths differ).
    ``kind`` names the fault for the node's throttled log, as BridgeError's does."""

    def __init__(self, kind: str, message: str):
        super().__init__(message)
        self.kind = kind


@dataclass(frozen=True)
class FusionStep:
    """One fused frame: its inputs, the command and speed it was fused with, the indicators
    and Algorithm 1's decision on them. ``center_only_changed``: this frame entered or left
    the center-only rule; ``missing``: the side cameras missing at this step."""

    frame: FusedFrame
    command: str
    speed: float
    indicators: Indicators
    decision: Decision
    center_only_changed: bool
    missing: tuple[str, ...]

    @property
    def center_only(self) -> bool:
        return self.frame.center_only


class FusionPipeline:
    """The whole per-frame fusion step, ROS-free: frame matching, route command, odometry,
    free-space memory, indicators and Algorithm 1, which runs here once a frame. Its decision
    travels with the indicators, and drive_controller acts on it, so the thresholds (sigma,
    m_eps, avoid_hold) and the held avoid side exist in one process only, next to the
    frame's own center steering (matched by stamp here) and the memory that is reset with
    them.

    Stamps and ``now`` (the node's clock) are integer nanoseconds. Feed the ``add_*`` /
    ``set_command`` inputs as they arrive and call :meth:`step` after each (and on a timer:
    a frame waiting for its side cameras completes by time alone); it returns a
    :class:`FusionStep` per matched center frame.

    Restarts (frame matching, free-space memory and the held avoid side cleared): center
    stamps more than 1 s behind the newest one (a bag loop, a restarted driver; else every
    later frame would count as older than the last fused one until the stamps caught up),
    and a node clock that runs backwards (a reset simulator)."""

    def __init__(self, config: FusionConfig = FusionConfig()):
        self.matcher = FrameMatcher()
        self.odom = OdomHistory()
        self.config: FusionConfig | None = None
        self.configure(config)
        self._command: tuple[str, int | None] = ('go_forward', None)
        self.decision: Decision | None = None   # the last frame's: its avoid side holds,
        #                                         its turn goes on
        # stamps (ns) for the controller's time windows (nav_turn_hold, avoid_after)
        self._turn: tuple[str, int] | None = None   # side and stamp of the last navigate
        self._low_since: int | None = None   # the first of the frames now under sigma
        self._avoided: int | None = None     # the last avoid decision
        self.fused = 0
        self.stamp_jumps = 0
        self.center_only = False
        self.last_fused_rx: int | None = None
        self.newest_center: int | None = None
        self._last_now: int | None = None
        # the rig at the rows' size (rig.Rig.models), whose bearings theta_l / theta_r take;
        # None = the simulated rig
        self.cameras: Mapping[str, PinholeCamera] | None = None

    def configure(self, config: FusionConfig) -> None:
        """Apply new parameters; the free-space memory starts afresh if its own changed."""
        old, self.config = self.config, config
        m = self.matcher
        m.tolerance = _ns(config.stamp_tolerance)
        m.side_timeout = _ns(config.side_timeout)
        m.sync_wait = _ns(config.sync_wait)
        ip = config.indicators
        if old is None or (old.indicators.min_wc_rise, old.indicators.min_wc_window) != \
                (ip.min_wc_rise, ip.min_wc_window):
            self.memory = FreeSpaceMemory(ip.min_wc_rise, window=ip.min_wc_window)

    def reset(self) -> None:
        self.matcher.reset()
        self.memory.reset()
        self.decision = None
        self._turn = None
        self._low_since = self._avoided = None
        self.newest_center = None

    def _clock(self, now: int) -> None:
        if self._last_now is not None and now < self._last_now:
            self.reset()
        self._last_now = now

    def _center_stamp(self, stamp: int) -> int | None:
        """How far (ns) ``stamp`` jumped back behind the newest center stamp, if that
        restarted the pipeline; else None."""
        jump = None
        if self.newest_center is not None and stamp < self.newest_center - STAMP_JUMP_NS:
            jump = self.newest_center - stamp
            self.stamp_jumps += 1
            self.reset()
        self.newest_center = stamp if self.newest_center is None \
            else max(stamp, self.newest_center)
        return jump

    def add_center_rows(self, stamp: int, frame_id: str, rows: np.ndarray, now: int
                        ) -> int | None:
        """Returns the backward stamp jump (ns) that restarted the pipeline, else None."""
        self._clock(now)
        jump = self._center_stamp(stamp)
        self.matcher.add_center_rows(stamp, frame_id, rows, now)
        return jump

    def add_center_steering(self, stamp: int, steering: float, now: int) -> int | None:
        """Returns the backward stamp jump (ns) that restarted the pipeline, else None."""
        self._clock(now)
        jump = self._center_stamp(stamp)
        self.matcher.add_center_steering(stamp, steering, now)
        return jump

    def add_side_rows(self, side: str, stamp: int, rows: np.ndarray, now: int) -> None:
        self._clock(now)
        self.matcher.add_side_rows(side, stamp, rows, now)

    def add_side_probability(self, side: str, stamp: int, p: float, now: int) -> None:
        self._clock(now)
        self.matcher.add_side_probability(side, stamp, p, now)

    def set_command(self, command: str, now: int) -> None:
        """The route command; older than ``command_timeout`` it reverts to go_forward."""
        self._command = (command, now)

    def add_odom(self, stamp: int, speed: float, now: int) -> None:
        self.odom.add(stamp, speed, now)

    def _may_avoid(self, lc: float, stamp: int) -> bool:
        """ControllerParams.avoid_after: has Lc stayed under sigma that long (by frame
        stamps), or did one of the last avoid_after seconds avoid?"""
        ctrl = self.config.controller
        if lc >= ctrl.sigma:
            self._low_since = None
        elif self._low_since is None:
            self._low_since = stamp
        after = _ns(ctrl.avoid_after)
        return after <= 0 or _within(self._avoided, stamp, after) or (
            self._low_since is not None and stamp - self._low_since >= after)

    def step(self, now: int) -> FusionStep | None:
        """The next fused frame, if one is ready at ``now``. Raises :class:`FrameRejected`
        for a matched frame that cannot be fused (the frame is dropped, nothing else)."""
        self._clock(now)
        frame = self.matcher.poll(now)
        if frame is None:
            return None
        cfg = self.config
        command = fresh(*self._command, now, cfg.command_timeout * NS, 'go_forward')
        speed = self.odom.speed_for(frame.stamp, now, cfg.odom_timeout * NS,
                                    cfg.assumed_speed)
        stamp_s = frame.stamp / NS
        try:
            ind = compute_indicators(frame.center, frame.left, frame.right, cfg.image_height,
                                     command, frame.p_left, frame.p_right, speed,
                                     cfg.indicators, self.memory.cap(stamp_s),
                                     cameras=self.cameras)
        except ValueError as exc:
            raise FrameRejected('width', str(exc)) from None
        self.memory.update(stamp_s, ind.min_Wc)
        # a turn navigated within nav_turn_hold: it may resume past nav_bearing, and an
        # avoid branch entered from it (the corner ahead mid-turn) holds the turn's side
        recent = self._turn[0] if self._turn is not None and _within(
            self._turn[1], frame.stamp, _ns(cfg.controller.nav_turn_hold)) else None
        turning = turning_of(self.decision) or recent
        # mid-turn the corner ahead is no car to follow: avoid at once, to the turn's side
        may_avoid = self._may_avoid(ind.Lc, frame.stamp) or turning is not None
        decision = decide(ind, frame.steering, cfg.controller,
                          hold_of(self.decision) or recent, turning, may_avoid)
        self.decision = decision
        if decision.branch == 'navigate':
            self._turn = (decision.side, frame.stamp)
        elif decision.branch == 'avoid':
            self._avoided = frame.stamp
        changed = frame.center_only != self.center_only
        self.center_only = frame.center_only
        self.fused += 1
        self.last_fused_rx = now
        return FusionStep(frame, command, speed, ind, decision, changed,
                          tuple(s for s in SIDES if self.matcher.side_missing(s, now)))
