"""Avoidance demonstrations for the five-action classifier (`multicam-drive dataset
--avoid-demos FRACTION`).

The privileged expert plans around a static obstacle metres before it (lateral offsets with
2.2 m ramps, ``world.avoidance_offsets``), so its data has almost no frame of an obstacle close
ahead with the robot turning away, and none turning on the spot: a classifier trained on it
keeps predicting ``forward`` until it is too late. The seed-002 data came from a person who
drove up to obstacles and turned away with the classifier's own actions. ``AvoidDriver`` is
that person: it drives only the five actions of ``multicam_drive.core.e2e.ACTIONS`` (at the
speeds ``FiveActionLaw`` gives them), keeps its lane up to the obstacle and turns away once
it is ``turn_gap`` (2 m) ahead in its corridor.

It chooses by a short search (numpy only, no simulator): every sequence of three actions
(0.5 s, 0.7 s, 1.0 s) is rolled out on the robot's kinematics with the simulator's
acceleration limits; a sequence whose inflated footprint touches the obstacle outline costs
more the sooner it touches, any other costs its lost progress along the lane, its distance
from the lane centre and heading error at the end, and its time off the road. The first action
of the cheapest sequence is driven (a small bonus keeps the current action, so the labels do
not flicker between two equal choices). The lane it keeps is shifted left past the obstacle
(``pass_lane``, the expert's side: the other lane is free) over 1.6 m ramps, and with the
obstacle under ``turn_gap`` ahead in its corridor ``forward`` is never chosen: the frames of
an obstacle close and straight ahead are all labelled with a turn (on the spot when even a
forward-left arc would touch it). A driver that turned at the last feasible moment (1.3-1.7 m)
labelled most such frames ``forward``, and a classifier trained on them drove into the
obstacle.

``steering_label(action)`` is the steering the labelling rule (``e2e.five_action_labels``)
reads back as the action at the driven speed: the recorded ``steering`` of a demonstration
frame is the driver's command, not the lane-keeping label (docs/DATASET.md, ``avoid_demo``).
"""
from __future__ import annotations

import itertools
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from multicam_drive.core.e2e import ACTION_VW, ACTIONS

# the simulator's limits (sim.env V_MAX.., A_MAX, ALPHA_MAX) and ego half sizes (sim.world)
A_MAX = 1.5
ALPHA_MAX = 6.0
EGO_HALF_L = 0.3
EGO_HALF_W = 0.25
STEER_YAW_RATE = 1.5       # sim.env: steering label = yaw rate at 1 m/s / this
DISTANCE_RANGE = (1.0, 3.0)   # m, free gap from the robot's front to the obstacle at the start
SEGMENTS_S = (0.5, 0.7, 1.0)  # the search's three action segments
ROLLOUT_DT = 0.1
HIT_M = 0.03               # m: a rollout pose this close to the obstacle counts as a collision


def box_clearance(traj: np.ndarray, outline: np.ndarray) -> np.ndarray:
    """(...,) distance (m) from the ego footprint at each pose (..., 3) to the nearest of the
    ``outline`` points (M, 2); negative inside the footprint."""
    ox = np.asarray(outline, dtype=np.float64)
    dx = ox[:, 0] - traj[..., 0:1]
    dy = ox[:, 1] - traj[..., 1:2]
    c, s = np.cos(traj[..., 2:3]), np.sin(traj[..., 2:3])
    qx = np.abs(c * dx + s * dy) - EGO_HALF_L
    qy = np.abs(-s * dx + c * dy) - EGO_HALF_W
    d = np.hypot(np.maximum(qx, 0.0), np.maximum(qy, 0.0)) + np.minimum(np.maximum(qx, qy), 0.0)
    return d.min(axis=-1)


def action_commands(v_max: float = 1.0, max_yaw_rate: float = 1.5) -> np.ndarray:
    """(5, 2) (v m/s, omega rad/s) of ``ACTIONS`` as ``FiveActionLaw`` drives them."""
    return np.array([(ACTION_VW[a][0] * v_max, ACTION_VW[a][1] * max_yaw_rate)
                     for a in ACTIONS], dtype=np.float64)


def steering_label(action: int, v_max: float = 1.0, max_yaw_rate: float = 1.5) -> float:
    """The steering (sim.env convention: curvature / STEER_YAW_RATE, + = left, in [-1, 1])
    of ``action``'s command; +-1 on the spot. ``five_action_labels`` maps it, with the
    driven speed, back to the action (rotate once the speed is under its threshold)."""
    v, w = action_commands(v_max, max_yaw_rate)[int(action)]
    if abs(w) < 1e-9:
        return 0.0
    if v < 1e-9:
        return math.copysign(1.0, w)
    return float(np.clip(w / v / STEER_YAW_RATE, -1.0, 1.0))


def outline_points(corners: np.ndarray, spacing: float = 0.05) -> np.ndarray:
    """Points every ``spacing`` m along a closed polygon (K, 2) -> (M, 2)."""
    c = np.asarray(corners, dtype=np.float64)
    out = []
    for a, b in zip(c, np.roll(c, -1, axis=0)):
        n = max(int(math.ceil(float(np.hypot(*(b - a))) / spacing)), 1)
        t = np.arange(n)[:, None] / n
        out.append(a * (1 - t) + b * t)
    return np.concatenate(out)


@dataclass
class Lane:
    """The lane the driver keeps: its centre polyline (N, 2), heading (N,) and arc length (N,)."""

    pts: np.ndarray
    heading: np.ndarray
    s: np.ndarray


def pass_lane(route, obstacles, ramp: float = 1.6, margin: float = 0.15) -> Lane:
    """The lane centre of ``route`` (a ``world.LanePath``) shifted left past ``obstacles`` as
    the expert's label path is, with short ``ramp`` s (m): the line the driver comes back to,
    and the one it swings onto only when the obstacle is close."""
    from multicam_drive.sim import world as W

    pts = W.offset_points(route, W.avoidance_offsets(route, list(obstacles), EGO_HALF_W,
                                                     margin, ramp=ramp))
    g = np.gradient(pts, axis=0)
    return Lane(pts, np.arctan2(g[:, 1], g[:, 0]), np.asarray(route.s, dtype=np.float64))


class AvoidDriver:
    """Chooses one of the five actions per control step (module docstring).

    ``choose(pose, twist, outline, lane, on_road=None)``: ``pose`` (x, y, yaw) and ``twist``
    (v, omega) of the robot, ``outline`` (M, 2) world points on the obstacle's footprint
    outline, ``lane`` the ``Lane`` to keep, ``on_road`` a vectorised (..., 2) -> bool test of
    the drivable surface (None: all road). Returns the action index into ``ACTIONS``.
    """

    def __init__(self, v_max: float = 1.0, max_yaw_rate: float = 1.5, margin: float = 0.12,
                 w_progress: float = 1.0, w_lateral: float = 1.5, w_heading: float = 0.4,
                 w_offroad: float = 2.0, w_clear: float = 20.0, keep_bonus: float = 0.03,
                 turn_gap: float = 2.0, corridor_margin: float = 0.1):
        self.cmds = action_commands(v_max, max_yaw_rate)
        self.margin = float(margin)
        self.w_progress, self.w_lateral, self.w_heading = w_progress, w_lateral, w_heading
        self.w_offroad, self.w_clear, self.keep_bonus = w_offroad, w_clear, keep_bonus
        self.turn_gap, self.corridor_margin = float(turn_gap), float(corridor_margin)
        self.seqs = np.array(list(itertools.product(range(len(ACTIONS)), repeat=3)))
        steps = [int(round(d / ROLLOUT_DT)) for d in SEGMENTS_S]
        self.plan = np.concatenate([np.full(n, k) for k, n in enumerate(steps)])
        self.last: int | None = None

    def reset(self) -> None:
        self.last = None

    def rollout(self, pose, twist) -> np.ndarray:
        """(S, 125, 3) poses of every three-action sequence, one per ROLLOUT_DT."""
        n = len(self.seqs)
        x = np.full(n, float(pose[0]))
        y = np.full(n, float(pose[1]))
        yaw = np.full(n, float(pose[2]))
        v = np.full(n, float(twist[0]))
        w = np.full(n, float(twist[1]))
        out = np.empty((len(self.plan), n, 3))
        h = ROLLOUT_DT
        for i, seg in enumerate(self.plan):
            tgt = self.cmds[self.seqs[:, seg]]
            v = v + np.clip(tgt[:, 0] - v, -A_MAX * h, A_MAX * h)
            w = w + np.clip(tgt[:, 1] - w, -ALPHA_MAX * h, ALPHA_MAX * h)
            mid = yaw + 0.5 * w * h
            x = x + v * h * np.cos(mid)
            y = y + v * h * np.sin(mid)
            yaw = yaw + w * h
            out[i, :, 0], out[i, :, 1], out[i, :, 2] = x, y, yaw
        return out

    def costs(self, pose, twist, outline: np.ndarray, lane: Lane,
              on_road: Callable[[np.ndarray], np.ndarray] | None = None) -> np.ndarray:
        """(125,) cost of every sequence (``self.seqs``)."""
        traj = self.rollout(pose, twist)                        # S, N, 3
        clear = box_clearance(traj, outline)                    # S, N
        hit = clear < HIT_M
        first = np.where(hit.any(axis=0), hit.argmax(axis=0), len(self.plan))
        # lane terms at the end of the rollout
        end = traj[-1]
        d0 = np.linalg.norm(lane.pts - np.asarray(pose[:2], dtype=np.float64), axis=1)
        near = np.nonzero(d0 < d0.min() + 3.0)[0]      # the rollouts end within 2.2 m
        pts = lane.pts[near]
        k = near[((end[:, None, :2] - pts[None]) ** 2).sum(axis=2).argmin(axis=1)]
        progress = lane.s[k] - lane.s[int(d0.argmin())]
        hd = lane.heading[k]
        lat = -(end[:, 0] - lane.pts[k, 0]) * np.sin(hd) + (end[:, 1] - lane.pts[k, 1]) * \
            np.cos(hd)
        herr = np.abs((end[:, 2] - hd + math.pi) % (2 * math.pi) - math.pi)
        cost = -self.w_progress * progress + self.w_lateral * np.abs(lat) + \
            self.w_heading * herr
        if on_road is not None:
            off = ~np.asarray(on_road(traj[..., :2]), dtype=bool)    # S, N
            cost = cost + self.w_offroad * off.mean(axis=0) * 10.0
        cost = cost + self.w_clear * np.maximum(self.margin - clear, 0.0).mean(axis=0)
        collided = first < len(self.plan)
        return np.where(collided, 1e4 + 1e2 * (len(self.plan) - first) - clear.min(axis=0),
                        cost)

    def gap_ahead(self, pose, outline: np.ndarray) -> float:
        """Free distance (m) from the robot's front to the obstacle in the corridor straight
        ahead (the robot's width plus ``corridor_margin`` each side); inf if none."""
        ox = np.asarray(outline, dtype=np.float64)
        c, s = math.cos(float(pose[2])), math.sin(float(pose[2]))
        dx, dy = ox[:, 0] - float(pose[0]), ox[:, 1] - float(pose[1])
        lx, ly = c * dx + s * dy, -s * dx + c * dy
        ahead = (lx > 0) & (np.abs(ly) < EGO_HALF_W + self.corridor_margin)
        return float(lx[ahead].min()) - EGO_HALF_L if ahead.any() else math.inf

    def choose(self, pose, twist, outline: np.ndarray, lane: Lane,
               on_road: Callable[[np.ndarray], np.ndarray] | None = None) -> int:
        cost = self.costs(pose, twist, outline, lane, on_road)
        best = np.full(len(ACTIONS), np.inf)
        np.minimum.at(best, self.seqs[:, 0], cost)
        if self.gap_ahead(pose, outline) < self.turn_gap:
            best[0] = np.inf        # an obstacle close in the corridor: turn, never straight on
        if self.last is not None and np.isfinite(best[self.last]):
            best[self.last] -= self.keep_bonus
        self.last = int(np.argmin(best))
        return self.last


# ---------------------------------------------------------------- recording (the simulator)

MAX_FAILED = 4      # demonstrations in a row that hit or time out before a shard gives up


def _frame_value(obs, key: str):
    """What a shard's array ``key`` holds for one observation (sim.dataset's keys)."""
    from multicam_drive.core.camera import CAMERA_NAMES, STEREO_NAMES

    if key == 'images':
        return np.stack([obs.images[c] for c in CAMERA_NAMES])
    if key == 'stereo':
        return np.stack([obs.images[c] for c in STEREO_NAMES])
    if key == 'speed':
        return obs.twist[0]
    return getattr(obs, key)


APPROACH_STOP_M = 0.3      # m: a close approach ends once the obstacle is this close ahead
APPROACH_SPEED = (0.4, 1.0)   # m/s, one speed per approach
APPROACH_OFFSET_M = 0.25   # m: the approach aims up to this far left / right of the lane centre
APPROACH_LOOKAHEAD_M = 0.8
APPROACH_TIMEOUT_S = 8.0


def _nearest(route, pose) -> int:
    """Index of ``route``'s point nearest ``pose``."""
    return int(np.linalg.norm(np.asarray(route.pts, dtype=np.float64)
                              - np.asarray(pose[:2], dtype=np.float64), axis=1).argmin())


def route_s(route, pose) -> float:
    """Arc length (m) of ``route``'s point nearest ``pose``."""
    return float(route.s[_nearest(route, pose)])


def approach_command(pose, route, v: float, offset: float,
                     lookahead: float = APPROACH_LOOKAHEAD_M,
                     max_yaw_rate: float = 1.5) -> tuple[float, float]:
    """(v, omega) of a pure-pursuit driver that follows ``route`` (a ``world.LanePath``)
    ``offset`` m left of its centre at speed ``v``, blind to obstacles: the straight or slightly
    off-centre run at an obstacle that a policy which has lost it drives."""
    pts = np.asarray(route.pts, dtype=np.float64)
    k = _nearest(route, pose)
    j = min(int(np.searchsorted(route.s, route.s[k] + lookahead)), len(pts) - 1)
    h = float(route.heading[j])
    tx = pts[j, 0] - math.sin(h) * offset
    ty = pts[j, 1] + math.cos(h) * offset
    alpha = math.atan2(ty - float(pose[1]), tx - float(pose[0])) - float(pose[2])
    alpha = (alpha + math.pi) % (2 * math.pi) - math.pi
    omega = 2.0 * v * math.sin(alpha) / lookahead
    return float(v), float(np.clip(omega, -max_yaw_rate, max_yaw_rate))


def record_demos(job: dict, world, arrays: dict[str, np.ndarray], frames: int,
                 start: int = 0, approach: bool = False) -> tuple[int, dict]:
    """Fill ``arrays``' first ``frames`` frames with avoidance demonstrations on ``job``'s
    world (``world``: the shard's, None = ``make_world`` of the seed) and add the
    ``avoid_demo`` key (1 on those frames). Each demonstration is the avoid course of the
    seed with an obstacle of a random kind (``world.AVOID_KINDS``) 1-3 m ahead
    (``DISTANCE_RANGE``, or ``job['avoid_distance']`` (lo, hi)) and a perturbed start, driven
    by ``AvoidDriver`` and recorded every ``job['every']``-th 0.05 s step with the driver's
    ``steering_label``; one that touches the obstacle or runs out of time is dropped. Returns
    (frames written, stats).

    ``approach``: close approaches instead (``dataset --close-approaches``, key
    ``close_approach``): ``approach_command`` drives at the obstacle at one speed
    (APPROACH_SPEED) aiming up to APPROACH_OFFSET_M off the lane centre, and the approach ends
    once the obstacle is APPROACH_STOP_M ahead in the corridor (or passed beside it): the
    frames of an obstacle 0.3-1.2 m ahead that the expert, which swerves metres early, and the
    avoidance driver, which turns away at once, rarely record. ``steering`` is the command
    ``AvoidDriver`` would give there (``steering_label``), not the driven one; one that
    touches the obstacle is dropped. Frames ``start`` .. ``start + frames`` are written;
    returns the index after the last one written and the stats."""
    from multicam_drive.sim import world as W
    from multicam_drive.sim.env import SimEnv

    n = len(arrays['steering'])
    mark = 'close_approach' if approach else 'avoid_demo'      # the frames' key, the stats' prefix
    arrays[mark] = np.zeros(n, np.uint8)
    frames = min(int(start) + int(frames), n)
    if world is None:
        world = W.make_world(job['seed'], job['scenario'], job['randomize'])
    rng = np.random.default_rng([job['seed'], 96 if approach else 95])
    cmds = action_commands()
    stats = {f'{mark}_episodes': 0, f'{mark}_failed': 0}
    i, failed, episode = int(start), 0, 0
    while i < frames and failed < MAX_FAILED:
        kind = str(rng.choice(W.AVOID_KINDS))
        lo, hi = job.get('avoid_distance') or DISTANCE_RANGE
        distance = float(rng.uniform(lo, hi))
        try:
            env = SimEnv(job['seed'], job['scenario'], task='avoid', width=job['width'],
                         height=job['height'], randomize=job['randomize'], perturb_start=True,
                         episode=episode, stereo=bool(job.get('stereo', False)), world=world,
                         obstacle_kind=kind, obstacle_distance=distance,
                         obstacle_distance_range=(min(lo, DISTANCE_RANGE[0]),
                                                  max(hi, DISTANCE_RANGE[1])))
        except ValueError:          # no straight stretch long enough in this world
            break
        episode += 1
        first = i
        try:
            outline = outline_points(W.obstacle_corners(env.course.obstacle))
            lane = pass_lane(env.route, [env.course.obstacle])
            driver = AvoidDriver()
            if approach:        # drawn for approaches only: the demonstrations' draws stay
                v_run = float(rng.uniform(*APPROACH_SPEED))
                off = float(rng.uniform(-APPROACH_OFFSET_M, APPROACH_OFFSET_M))
            obs = env.reset()
            step = 0
            while not obs.done and i < frames:
                if approach:
                    if (driver.gap_ahead(obs.pose, outline) <= APPROACH_STOP_M
                            or step * 0.05 > APPROACH_TIMEOUT_S
                            or route_s(env.route, obs.pose) > env.course.far_s):
                        break
                    record = step % job['every'] == 0
                    a = driver.choose(obs.pose, obs.twist, outline, lane,
                                      env.world.on_road) if record else 0
                    cmd = approach_command(obs.pose, env.route, v_run, off)
                else:
                    a = driver.choose(obs.pose, obs.twist, outline, lane, env.world.on_road)
                    record = step % job['every'] == 0
                    cmd = cmds[a]
                if record:
                    for key in arrays:
                        if key not in ('steering', 'avoid_demo', 'close_approach'):
                            arrays[key][i] = _frame_value(obs, key)
                    arrays['steering'][i] = steering_label(a)
                    arrays[mark][i] = 1
                    i += 1
                step += 1
                obs = env.step(*cmd, 0.05, render=step % job['every'] == 0)
            if approach:
                ok = not sum(env.metrics()['collisions'].values())
            else:
                ok = i >= frames or bool(env.metrics().get('avoided'))
        finally:
            env.close()
        stats[f'{mark}_episodes'] += 1
        if ok:
            failed = 0
        else:
            stats[f'{mark}_failed'] += 1
            failed += 1
            arrays[mark][first:i] = 0
            i = first
    from multicam_drive.core.e2e import five_action_labels

    stats[f'{mark}_frames'] = i - int(start)
    stats[f'{mark}_actions'] = np.bincount(
        five_action_labels(arrays['steering'][start:i], arrays['speed'][start:i]),
        minlength=len(ACTIONS)).tolist()
    return i, stats
