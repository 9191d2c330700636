"""Why an episode drove uncleanly: wrong-lane time split by cause, avoidance failures by cause.

Pure numpy (no MuJoCo): SimEnv feeds it what it knows each step (the robot's lateral offset
from its lane centre, the obstacles near its lane, the junction squares) and reports the
split with the episode metrics, so every policy is judged by the same rules.

Wrong-lane causes, one per wrong-lane step, first that applies:

- ``passing``: an obstacle blocks the robot's own lane within PASS_AHEAD_M ahead to
  PASS_BEHIND_M behind its centre: leaving the lane there is the manoeuvre, not a fault;
- ``junction``: the robot is inside a junction square grown by JUNCTION_MARGIN_M, where a
  turn legitimately sweeps across the road centre;
- ``drift``: the rest, the time a clean driver would not spend there.

Avoidance-failure causes (the avoid task, one obstacle on the lane centre), first that
applies:

- ``seen_late``: no steering away before the free gap to the obstacle shrank below
  SEEN_LATE_M (or none at all);
- ``wrong_side``: the first swerve went toward the side with less room;
- ``lost_while_passing``: a collision while alongside the obstacle (front past its near
  side) after swerving to the free side;
- ``too_little``: a collision in front of the obstacle after an early swerve to the free
  side (the swerve was too small or was undone);
- ``stopped``: no collision, never passed (stuck, off the road or out of time).
"""
from __future__ import annotations

import math

import numpy as np

WRONG_LANE_CAUSES = ('passing', 'junction', 'drift')
AVOID_FAILURE_CAUSES = ('seen_late', 'wrong_side', 'lost_while_passing', 'too_little',
                        'stopped')

# an obstacle within this stretch of the robot's lane (m of arc length from the robot's
# centre) makes wrong-lane time "passing": ahead, the swerve starts about a car length and a
# half before the obstacle at walking speed; behind, the robot is still alongside or merging
# back (a car-length obstacle plus the 0.6 m robot)
PASS_AHEAD_M = 4.0
PASS_BEHIND_M = 2.0
# the band around the lane centre an obstacle must reach into to block the lane: the robot's
# half width plus a 0.1 m margin (what a centre-line driver would hit)
BLOCK_HALF_M = 0.35
# the junction square (SimEnv._track_junctions: node +- ROAD_HALF + 0.3) grown by this much:
# a turn's lane path starts JUNCTION_TRIM before the node and a driver begins turning a
# little earlier
JUNCTION_MARGIN_M = 1.0
# the avoid task's swerve onset: the lateral offset moved this far from its start, or the
# heading turned this far from the lane's
SWERVE_LAT_M = 0.10
SWERVE_YAW_RAD = 0.15
SEEN_LATE_M = 0.5            # m of free gap left at the swerve onset, below which it was late
CAUSE_CODES = {None: 0, 'passing': 1, 'junction': 2, 'drift': 3}


def lane_blocked(pts: np.ndarray, heading: np.ndarray, s: np.ndarray, k: int,
                 obstacles: list[tuple[np.ndarray, float]], ahead: float = PASS_AHEAD_M,
                 behind: float = PASS_BEHIND_M, band: float = BLOCK_HALF_M) -> float | None:
    """Arc-length gap (m, + ahead of route index ``k``) to the nearest obstacle that reaches
    into ``band`` m of the lane centre within [-behind, ahead] m of ``k``, or None.

    ``pts``/``heading``/``s`` are the lane path; each obstacle is (points (M, 2), radius):
    a footprint's corners with radius 0, or a disc's centre with its radius."""
    lo = int(np.searchsorted(s, s[k] - behind - 0.5))
    hi = int(np.searchsorted(s, s[k] + ahead + 0.5, side='right'))
    lo, hi = max(lo, 0), min(max(hi, lo + 1), len(s))
    seg, hd, ss = pts[lo:hi], heading[lo:hi], s[lo:hi]
    left = np.stack([-np.sin(hd), np.cos(hd)], axis=1)
    best = None
    for q, r in obstacles:
        q = np.atleast_2d(np.asarray(q, dtype=np.float64))
        d = np.linalg.norm(q[:, None, :] - seg[None, :, :], axis=2)       # (M, W)
        j = np.argmin(d, axis=1)
        # a point nearest to the window's end lies beyond it: not in this stretch
        if np.all(((j == 0) & (lo > 0)) | ((j == len(ss) - 1) & (hi < len(s)))):
            continue
        lat = np.einsum('md,md->m', q - seg[j], left[j])
        if lat.max() + r < -band or lat.min() - r > band:
            continue
        along = ss[j] - s[k]
        a_lo, a_hi = float(along.min()) - r, float(along.max()) + r
        if a_hi < -behind or a_lo > ahead:
            continue
        gap = 0.0 if a_lo <= 0.0 <= a_hi else (a_lo if a_lo > 0 else a_hi)
        if best is None or abs(gap) < abs(best):
            best = gap
    return best


def in_junction(p: np.ndarray, junction_xy: np.ndarray, half: float,
                margin: float = JUNCTION_MARGIN_M) -> bool:
    """Is ``p`` inside any junction square (centres (J, 2), half side ``half``) grown by
    ``margin``?"""
    if len(junction_xy) == 0:
        return False
    return bool(np.any(np.all(np.abs(np.asarray(junction_xy) - p) <= half + margin, axis=1)))


def wrong_lane_cause(wrong: bool, blocked: bool, junction: bool) -> str | None:
    """The cause of one step's wrong-lane time (None: not in the wrong lane)."""
    if not wrong:
        return None
    if blocked:
        return 'passing'
    return 'junction' if junction else 'drift'


def split_wrong_lane(dt, wrong, blocked, junction) -> dict[str, float]:
    """Seconds in the wrong lane per cause over a trajectory: per-step arrays of step length
    ``dt`` (s), ``wrong`` (bool), ``blocked`` (an obstacle blocks the lane near the robot),
    ``junction`` (inside a junction region). Keys ``wrong_lane_<cause>_s`` and their sum
    ``wrong_lane_s``."""
    dt, wrong, blocked, junction = (np.asarray(a) for a in (dt, wrong, blocked, junction))
    dt = np.broadcast_to(dt.astype(np.float64), wrong.shape)
    w = wrong.astype(bool)
    out = {'wrong_lane_passing_s': float(dt[w & blocked].sum()),
           'wrong_lane_junction_s': float(dt[w & ~blocked & junction].sum()),
           'wrong_lane_drift_s': float(dt[w & ~blocked & ~junction].sum())}
    out['wrong_lane_s'] = float(sum(out.values()))
    return out


def rounded_split(by_cause: dict[str, float], digits: int = 3) -> dict[str, float]:
    """The split rounded so that the parts still sum to the rounded total (drift takes the
    rounding remainder)."""
    total = round(sum(by_cause.get(c, 0.0) for c in WRONG_LANE_CAUSES), digits)
    p = round(by_cause.get('passing', 0.0), digits)
    j = round(by_cause.get('junction', 0.0), digits)
    # + 0.0: a remainder of -0.0 reads 0.0
    return {'wrong_lane_passing_s': p, 'wrong_lane_junction_s': j,
            'wrong_lane_drift_s': round(total - p - j, digits) + 0.0}


def swerve_onset(lat: np.ndarray, yaw_rel: np.ndarray) -> int | None:
    """First step whose lateral offset left its start by SWERVE_LAT_M or whose heading left
    the lane's by SWERVE_YAW_RAD; None if never."""
    lat, yaw_rel = np.asarray(lat, np.float64), np.asarray(yaw_rel, np.float64)
    hit = (np.abs(lat - lat[0]) > SWERVE_LAT_M) | (np.abs(yaw_rel) > SWERVE_YAW_RAD)
    idx = np.nonzero(hit)[0]
    return int(idx[0]) if len(idx) else None


def avoid_failure(s_front, lat, yaw_rel, collided, near_s: float, room_left: float,
                  room_right: float, avoided: bool) -> dict:
    """Why an avoid-task episode failed (``cause`` None when it avoided).

    Per-step arrays: ``s_front`` the robot front's arc length on the course, ``lat`` its
    lateral offset (m, + left) and ``yaw_rel`` its heading relative to the lane (rad, + left),
    ``collided`` whether it touched an obstacle that step; ``near_s`` the obstacle's near
    side; ``room_left``/``room_right`` the free road width (m) beside the obstacle on each
    side. Also returns the swerve onset's free gap (m) and side (+1 left, -1 right)."""
    s_front = np.asarray(s_front, np.float64)
    lat = np.asarray(lat, np.float64)
    yaw_rel = np.asarray(yaw_rel, np.float64)
    collided = np.asarray(collided, bool)
    on = swerve_onset(lat, yaw_rel)
    gap = side = None
    if on is not None and s_front[on] < near_s:
        gap = float(near_s - s_front[on])
        turn = lat[on] - lat[0]
        side = 1 if (turn if abs(turn) > SWERVE_LAT_M else yaw_rel[on]) > 0 else -1
    else:
        on = None
    out = {'cause': None, 'swerve_gap_m': None if gap is None else round(gap, 3),
           'swerve_side': side}
    if avoided:
        return out
    free = 1 if room_left >= room_right else -1
    hits = np.nonzero(collided)[0]
    if gap is None or gap < SEEN_LATE_M:
        out['cause'] = 'seen_late'
    elif side != free:
        out['cause'] = 'wrong_side'
    elif len(hits) and s_front[hits[0]] >= near_s - 0.05:
        out['cause'] = 'lost_while_passing'
    elif len(hits):
        out['cause'] = 'too_little'
    else:
        out['cause'] = 'stopped'
    return out


def room_beside(lat_lo: float, lat_hi: float, road_left: float, road_right: float
                ) -> tuple[float, float]:
    """Free width (m) left and right of an obstacle spanning [lat_lo, lat_hi] across a road
    whose edges lie at ``road_left`` and ``road_right`` (lateral offsets, + left)."""
    return max(road_left - lat_hi, 0.0), max(lat_lo - road_right, 0.0)


def heading_error(yaw: float, lane_heading: float) -> float:
    """yaw - lane_heading wrapped to [-pi, pi)."""
    return (yaw - lane_heading + math.pi) % (2 * math.pi) - math.pi
