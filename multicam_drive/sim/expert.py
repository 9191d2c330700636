"""Driving policies for the simulator: the privileged expert, a straight-line contrast, drift.

Each policy exposes ``act(env) -> (v, omega)`` (REP-103, m/s and rad/s, positive = left) and
reads the ``SimEnv``'s privileged state (route, obstacles, moving agents) directly.
"""
from __future__ import annotations

import math

import numpy as np

from multicam_drive.sim import world as W


class Expert:
    """Lane-centre pure pursuit along the route with static-obstacle offsets and yielding.

    Static obstacles: the route's lane centre is shifted left (cosine ramps) so the robot's
    footprint passes each obstacle with ``margin``; with one closer than 1.5 m in the corridor
    straight ahead it slows down and tracks the shifted path with a short lookahead, so it
    clears an obstacle 1 m in front (the avoid task). Moving obstacles: the speed is limited so the
    robot can stop before the first point of its path that any pedestrian or car (now or at
    its constant-velocity prediction 0.5 / 1 / 1.5 s ahead) comes near.
    """

    def __init__(self, v_max: float = 1.0, omega_max: float = 1.5, lookahead: float = 0.7,
                 a_lat: float = 0.6, margin: float = 0.2):
        self.v_max = v_max
        self.omega_max = omega_max
        self.lookahead = lookahead
        self.a_lat = a_lat
        self.margin = margin
        self._route_id = None
        self._pts = None
        self.offset = 0.0   # m, tracked left (+) / right (-) of the path (OffsetSchedule)

    def _path(self, env) -> np.ndarray:
        if self._route_id != id(env.route):
            off = W.avoidance_offsets(env.route, env.world.obstacles, W.EGO_HALF_W, self.margin)
            self._pts = W.offset_points(env.route, off)
            self._route_id = id(env.route)
        return self._pts

    def act(self, env) -> tuple[float, float]:
        pts = self._path(env)
        path = env.route
        k = env._prog
        v_now = max(env.v, 0.0)
        gap = self._static_gap(env)
        ld = self.lookahead + 0.4 * v_now
        if gap < 1.5:          # a close static obstacle ahead: track the offset path tightly
            ld = min(ld, 0.35)
        j = path.index_at(float(path.s[k]) + ld)
        h = float(path.heading[j])
        tgt = env._local(pts[j] + self.offset * np.array([-math.sin(h), math.cos(h)]))
        alpha = math.atan2(tgt[1], tgt[0])
        dist = max(float(np.hypot(*tgt)), 0.2)
        if abs(alpha) > math.radians(75):           # badly misaligned: turn on the spot
            return 0.0, math.copysign(self.omega_max, alpha)
        kappa = 2.0 * math.sin(alpha) / dist
        # curvature ahead limits speed
        hi = path.index_at(float(path.s[k]) + 1.5)
        kmax = max(float(np.abs(path.curvature[k:hi + 1]).max()) if hi >= k else 0.0,
                   abs(kappa))
        v = self.v_max
        if kmax > 1e-6:
            v = min(v, math.sqrt(self.a_lat / kmax), self.omega_max / kmax)
        v = min(v, self._v_obstacles(env, pts, k))
        if math.isfinite(gap):    # slow near a static obstacle ahead: a tight enough turn
            v = min(v, 0.3 + 0.5 * max(gap - 0.3, 0.0))
        omega = kappa * v
        if abs(omega) > self.omega_max:
            omega = math.copysign(self.omega_max, omega)
        if v < 0.05:
            omega = 0.0 if abs(alpha) < math.radians(20) else omega
        return float(v), float(omega)

    def _static_gap(self, env) -> float:
        """Free distance from the robot's front to the nearest static obstacle in the corridor
        straight ahead (the robot's width + 2 margins), inf if none within 4 m."""
        gap = math.inf
        half = W.EGO_HALF_W + self.margin
        t = np.linspace(0.0, 1.0, 6)[:-1, None, None]
        for ob in env.world.obstacles:
            if math.hypot(ob.x - env.x, ob.y - env.y) > 4.0:
                continue
            c = W.obstacle_corners(ob)
            outline = (c[None] * (1 - t) + np.roll(c, -1, axis=0)[None] * t).reshape(-1, 2)
            loc = env._local(outline)
            ahead = (loc[:, 0] > 0) & (np.abs(loc[:, 1]) < half)
            if ahead.any():
                gap = min(gap, float(loc[ahead, 0].min()) - W.EGO_HALF_L)
        return gap

    def _v_obstacles(self, env, pts: np.ndarray, k: int) -> float:
        movers = env.moving_obstacles()
        if not movers:
            return self.v_max
        path = env.route
        hi = path.index_at(float(path.s[k]) + 4.0)
        idx = np.arange(k, hi + 1, 2)
        cor = pts[idx]
        along = path.s[idx] - path.s[k]
        d_free = math.inf
        for pos, vel, rad in movers:
            for tau in (0.0, 0.5, 1.0, 1.5):
                q = pos + vel * tau
                d = np.linalg.norm(cor - q, axis=1)
                hit = np.nonzero(d < W.EGO_HALF_W + rad + 0.15)[0]
                if len(hit):
                    d_free = min(d_free, float(along[hit[0]]))
        if not math.isfinite(d_free):
            return self.v_max
        return min(self.v_max, math.sqrt(2 * 0.8 * max(d_free - W.EGO_HALF_L - 0.35, 0.0)))


class OffsetSchedule:
    """Data generation only: holds the expert off its path for a while, so that the recorded
    views include the robot astride the centre line or in the other lane (whose labels, the
    bottom pixels of the true geometry and the steering back to the lane centre, are unchanged).

    Phases of 2-6 s; a phase holds an offset drawn from [lo, hi] m (positive = left, toward
    and across the centre line) with probability ``fraction``, else 0; the offset moves toward
    the phase's target at ``rate`` m/s. Call once per step with dt; returns the offset.
    """

    def __init__(self, rng: np.random.Generator, fraction: float = 0.5, lo: float = -0.3,
                 hi: float = 1.0, rate: float = 0.3):
        self.rng = rng
        self.fraction, self.lo, self.hi, self.rate = fraction, lo, hi, rate
        self.offset = 0.0
        self._target = 0.0
        self._left = 0.0

    def __call__(self, dt: float) -> float:
        self._left -= dt
        if self._left <= 0.0:
            self._left = float(self.rng.uniform(2.0, 6.0))
            on = self.rng.random() < self.fraction
            self._target = float(self.rng.uniform(self.lo, self.hi)) if on else 0.0
        step = self.rate * dt
        self.offset += max(-step, min(step, self._target - self.offset))
        return self.offset


class StraightPolicy:
    """Always drive straight ahead at ``v``: the contrast that shows what the metrics punish."""

    def __init__(self, v: float = 1.0):
        self.v = v

    def act(self, env) -> tuple[float, float]:
        del env
        return self.v, 0.0


class DriftInjector:
    """Perturbs executed commands (not the labels) so recorded data contains recoveries.

    Every few seconds a drift episode of 0.5-1.5 s adds a constant yaw-rate bias of
    0.4-0.9 rad/s of random sign; between episodes a small OU noise is added.
    """

    def __init__(self, rng: np.random.Generator, rate_hz: float = 0.25, ou_sigma: float = 0.1):
        self.rng = rng
        self.rate = rate_hz
        self.ou_sigma = ou_sigma
        self._bias = 0.0
        self._left = 0.0
        self._ou = 0.0

    def __call__(self, v: float, omega: float, dt: float) -> tuple[float, float]:
        if self._left > 0:
            self._left -= dt
        else:
            self._bias = 0.0
            if self.rng.random() < self.rate * dt:
                self._left = float(self.rng.uniform(0.5, 1.5))
                self._bias = float(self.rng.choice([-1, 1]) * self.rng.uniform(0.4, 0.9))
        self._ou += -self._ou * dt / 0.5 + self.ou_sigma * math.sqrt(dt) * \
            float(self.rng.normal())
        if v < 0.05:
            return v, omega
        return v, omega + self._bias + self._ou
