"""Labels from a recorded drive without hand labels (``multicam-drive dataset from-bag``).
ROS-free: numpy and OpenCV on arrays a bag reader filled.

What a drive shows, and the label each part gives (each label carries a source,
:data:`SOURCES`, and a confidence in [0, 1]; source ``none`` = unlabelled, left out of
training):

* **steering** from the driver's command: the yaw rate at 1 m/s, ``omega / v``, over
  :data:`STEER_YAW_RATE` (the data set's normalisation, ``docs/DATASET.md``), or from the
  odometry path: pure pursuit onto the pose :data:`STEER_LOOKAHEAD_M` further along the
  driven path, the data set's own definition applied to where the robot really went.
  Standing still tells nothing about steering: unlabelled.
* **route commands and turn_ahead** from where the robot turned: a heading change of 60-135
  deg within :data:`TURN_WINDOW_M` of driven path is a turn at a node, from where
  :data:`TURN_EDGE` of the change is done to where all but that is. A frame's command is the
  turn from :data:`COMMAND_DISTANCE_M` before its start to its end (else go_forward),
  turn_ahead from :data:`TURN_AHEAD_M` before, as the simulator's labels are defined (its
  route's turning arc within that distance ahead). A frame nearer the recording's end than
  that cannot know the next turn: unlabelled.
* **bottom pixels**: the ground the robot drove over later (its footprint along the next
  :data:`DRIVEN_REACH_M` of path, within :data:`DRIVEN_HORIZON_S`, up to where it next
  slowed down) was free; projected through the rig into the frame, a column whose lowest
  rows are such ground is free at least up to them, ``bottom <= hi``. Where the robot swerved
  around something on a straight road, or stopped, the ground it avoided marks an obstacle
  that ends the free space at the latest there, ``bottom >= lo``. The current network's
  prediction is projected onto ``[lo, hi]``: kept where it agrees (source network), moved
  to the bound it broke (source driven / stopped); without a confident prediction a driven
  bound alone is the label.
  Without a network, or with one the drive does not trust, the road's look decides (source
  appearance): the driven ground of the drive is a sample of what the road looks like, a
  colour / texture model of it classifies the rest of each column from the bottom up, and
  the first run of non-road pixels (not a painted line) is the bottom pixel: the road's edge
  or an obstacle, past where the corridor ended (the classic self-supervised free-space
  method of Dahlkamp et al. 2006).
* **intersections**: the network's confident predictions, and a turn's branch inside a side
  camera's ground footprint (the simulator's definition) where the network does not deny it
  (without a network: none, a corner's turn has no branch). With the road's look, a side
  camera's free ground reaching further out than a road does is a side road (source
  appearance), in place of the turn's branch where the network is not trusted.

Every threshold is a named constant here, so the rules are in one place.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from multicam_drive.core.camera import PinholeCamera
from multicam_drive.core.route_map import arc_length

SOURCES = ('none', 'manual', 'cmd_vel', 'odometry', 'path', 'driven', 'stopped', 'network',
           'sim', 'appearance')
SOURCE = {name: code for code, name in enumerate(SOURCES)}
LABEL_KINDS = ('bottom', 'intersection', 'steering', 'command')
COMMANDS = ('turn_left', 'go_forward', 'turn_right')
GO_FORWARD = 1

# the data set's labels (docs/DATASET.md), as the simulator defines them
STEER_YAW_RATE = 1.5        # rad/s at 1 m/s that is steering 1.0
STEER_LOOKAHEAD_M = 1.2     # pure-pursuit lookahead of the steering label
COMMAND_DISTANCE_M = 6.0    # the command switches this far before a turn's node
TURN_AHEAD_M = 2.5          # turn_ahead: a turn's node at most this far ahead
FOOTPRINT_RANGE_M = (0.6, 8.0)  # a camera's ground footprint for intersection labels
ROAD_HALF_M = 1.25          # half a road's width: a branch starts this far from a node
EGO_HALF_W = 0.25           # the robot's half width / half length (m)
EGO_HALF_L = 0.3

# steering
V_STEER_MIN = 0.2           # m/s: below, omega / v says little (confidence ramps to 1 at 2x)
V_MOVING = 0.05             # m/s: standing still
# turns in the driven path
TURN_WINDOW_M = 6.0         # a node's turn is done within this much path
TURN_MIN_DEG = 60.0         # heading change of a turn ...
TURN_MAX_DEG = 135.0        # ... more is a U-turn (the route's go_forward)
TURN_EDGE = 0.1             # a turn starts / ends where this fraction of it is done / left
COMMAND_EDGE_M = 0.5        # within this of a switch point the command is less sure
# bottom pixels
DRIVEN_REACH_M = 10.0       # driven ground counted this far ahead along the path ...
DRIVEN_HORIZON_S = 2.0      # ... and this long after the frame: a car ahead in the lane
#                             holds ground the robot reaches seconds later (with 8 s, 0.6 %
#                             of the bounded columns of 10 simulated minutes broke the bound,
#                             with 2 s 0.3 %, and the columns where the network disagreed went
#                             from 696 to 136)
V_SLOW = 0.15               # m/s: slowing below this after moving ends the driven ground
DRIVEN_MIN_ROWS = 3         # a column's driven run from the bottom must be this long
GRID_M = 0.05               # raster of the driven corridor
NET_MIN_CONFIDENCE = 0.5    # a network bottom pixel is a pseudo-label from this confidence
AGREE_PX = 2                # a prediction within this of a bound agrees with it
DISAGREE_CONFIDENCE = 0.3   # a confident prediction against a bound: kept, to be reviewed
# A network whose confident bottom pixels the drive contradicts this often (share of the
# confident predictions that a bound checks) is out of the domain it was trained on: its
# confidence says nothing there, so none of its predictions counts as confident on that drive
# (the bounds decide, and an unbounded column stays unlabelled). Measured: about 0.2 % of the
# checked columns on the simulator's own worlds, over 99 % in the shifted domain
# (docs/own_robot.md).
NET_MAX_CONTRADICTION = 0.10
UNTRUSTED_CONFIDENCE = 0.3  # an out-of-domain prediction inside the drive's interval: doubtful
SWERVE_CHORD_M = 3.0        # swerves: offset from the chord s - L .. s + L of a straight road
SWERVE_MIN_M = 0.2          # lateral offset that is a swerve
SWERVE_STRAIGHT_DEG = 10.0  # chord ends' headings agree this well: a straight road
SWERVE_CLEARANCE_M = 0.55   # obstacle edge this far beside the swerve's apex (half width +
#                             the driver's margin + a little)
OBSTACLE_RADIUS_M = 0.15    # the ground an obstacle event marks
STOP_MIN_S = 0.5            # standing still this long after moving ...
STOP_AHEAD_M = (0.2, 1.0)   # ... marks an obstacle this far in front of the robot's front
STOP_BEFORE_S = 1.0         # for frames from this long before the stop to its end
# bottom pixels from the road's appearance (appearance_bottom): the driven ground is a sample
# of what the road looks like on this drive; a colour / texture histogram of it against that of
# all ground pixels classifies the rest of each column (Dahlkamp et al. 2006's self-supervised
# road model, as a histogram ratio so that it needs no negative samples)
APPEARANCE_BINS = (8, 16, 16, 8)   # CIE Lab L (coarse: lighting), a, b, local texture
APPEARANCE_RANGES = ((0.0, 256.0), (96.0, 160.0), (96.0, 176.0), (0.0, 24.0))
APPEARANCE_TEXTURE_PX = 7     # window of the texture feature (std of L)
APPEARANCE_MARGIN_ROWS = 2    # road samples: the driven run less its top rows (edge blur)
APPEARANCE_MIN_SAMPLES = 2000  # pixels a camera's own model needs, else the drive's pooled one
APPEARANCE_ROAD_QUANTILE = 0.02  # a pixel is road where its ratio reaches that of 98 % of the
#                                 driven samples (0.05: bag 601's MAE 11.0 -> 15.1 px)
PAINT_MAX_M = 0.8             # a non-road run at most this deep on the ground, with road
PAINT_BEYOND_M = 1.0          # beyond it for this much ground (PAINT_BEYOND_FRAC of its rows),
PAINT_BEYOND_FRAC = 0.8       # is paint on the road (a centre line), not its edge (0.5 m:
#                               bag 600's left camera 11.8 px, 0.8 m 9.2 px)
# A line seen along its length (the center camera's columns beside its middle cross a centre
# line at a shallow angle) covers far more ground along the column than PAINT_MAX_M while it
# stays narrow across the road: a run at most PAINT_LATERAL_M wide sideways and PAINT_ALONG_M
# deep, all of it at least PAINT_OFF_PATH_M to the side of the robot where its lane's centre
# line lies (the left in right-hand traffic), with road beyond, is paint too. On shifted drives
# 600-603 the center camera's columns 20-59 were labelled over 10 px too near in 45 % of
# frames: the solid centre line and its blur, a run 0.5-0.6 m wide and 1.4-2.4 m deep along
# the column, taken for the road's edge. Never in front of the robot (its half width 0.25 m
# and 0.1 m): there a low obstacle seen along the column looks the same. Never on the kerb's
# side: there the same rule took the kerb for paint wherever the pavement beyond it passed
# for road (center camera columns 120-159 labelled over 10 px too far: 27 % -> 36 %).
PAINT_LATERAL_M = 0.6
PAINT_ALONG_M = 3.0
PAINT_OFF_PATH_M = 0.35
TRAFFIC_SIDES = {'right': 1.0, 'left': -1.0}   # the centre line's side: +y (left), -y (right)
NON_ROAD_MIN_ROWS = 3         # a shorter non-road run (noise) does not end the free space
APPEARANCE_CHECK_ROWS = 4     # the rows above a boundary its confidence looks at
APPEARANCE_CONFIDENCE = 0.9   # most an appearance label gets in a column the robot drove
APPEARANCE_UNBOUNDED = 0.6    # ... and in one it did not (the model is untested there)
APPEARANCE_FLOOR = 0.05       # least: a column the model cannot confirm keeps its scan's row
#                               (there the driven bound), barely weighted (bags 600-601: such
#                               columns' bounds were 42-56 px off, at the bound's 0.5)
# intersections from the road's appearance (intersection_from_appearance): a side road is free
# ground further to that side than the road the robot is on can reach
BRANCH_LATERAL_M = 2 * ROAD_HALF_M + 2.0   # a whole road's width and 2 m to the side
BRANCH_MIN_COLUMNS = 0.1      # share of a side camera's columns free out there. Measured on the
#                               12 shifted drives 600-611 (docs/own_robot.md): 3.5 m and 0.05
#                               found 0.75 of the side roads at precision 0.39 (left) / 0.49
#                               (right), 4.5 m and 0.1 0.53 at 0.54 / 0.61 (the turn's branch
#                               alone: 0.40 at 0.50 / 0.31)
APPEARANCE_INTERSECTION_CONF = 0.6  # about its precision
# intersections
NET_INTERSECTION_CONF = 0.6  # |2p - 1| from which the network's intersection is a label
PATH_INTERSECTION_MIN_P = 0.25  # a turn's branch is labelled unless the network says below


@dataclass
class Labels:
    """Per-kind label arrays for N frames (camera axis left, center, right; W columns)."""

    bottom: np.ndarray                  # (N, 3, W) int16
    bottom_source: np.ndarray           # (N, 3, W) uint8
    bottom_confidence: np.ndarray       # (N, 3, W) float32
    intersection: np.ndarray            # (N, 3) uint8
    intersection_source: np.ndarray
    intersection_confidence: np.ndarray
    steering: np.ndarray                # (N,) float32
    steering_source: np.ndarray
    steering_confidence: np.ndarray
    command: np.ndarray                 # (N,) int8
    turn_ahead: np.ndarray              # (N,) uint8 (command's source and confidence)
    command_source: np.ndarray
    command_confidence: np.ndarray

    def shard_arrays(self) -> dict[str, np.ndarray]:
        """The data set's label keys plus ``label_source_<kind>`` / ``label_confidence_<kind>``
        (docs/DATASET.md)."""
        out = {'bottom': self.bottom, 'intersection': self.intersection,
               'steering': self.steering, 'command': self.command,
               'turn_ahead': self.turn_ahead}
        for k in LABEL_KINDS:
            out[f'label_source_{k}'] = getattr(self, f'{k}_source')
            out[f'label_confidence_{k}'] = getattr(self, f'{k}_confidence').astype(np.float32)
        return out

    def labelled(self, kind: str) -> np.ndarray:
        return getattr(self, f'{kind}_source') != SOURCE['none']


# ------------------------------------------------------------------ poses along the drive

def unwrap_yaw(yaw: np.ndarray) -> np.ndarray:
    return np.unwrap(np.asarray(yaw, np.float64))


def interp_poses(t_query: np.ndarray, t: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """(M, 3) x, y, yaw at ``t_query`` from odometry samples (t (K,), pose (K, 3)), linear
    (yaw unwrapped), held at the ends."""
    yaw = unwrap_yaw(pose[:, 2])
    return np.stack([np.interp(t_query, t, pose[:, 0]), np.interp(t_query, t, pose[:, 1]),
                     np.interp(t_query, t, yaw)], axis=1)


def to_local(pose: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """World points (..., 2) in the vehicle frame of ``pose`` (x forward, y left)."""
    c, s = math.cos(pose[2]), math.sin(pose[2])
    d = np.asarray(xy, np.float64) - pose[:2]
    return np.stack([d[..., 0] * c + d[..., 1] * s, -d[..., 0] * s + d[..., 1] * c], -1)


# ------------------------------------------------------------------ steering

def steering_from_cmd(v: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray,
                                                                np.ndarray]:
    """(steering, source, confidence) from the commanded (v, omega) after each frame: the
    curvature omega / v over STEER_YAW_RATE, clipped to [-1, 1]. Confidence ramps from 0 at
    V_MOVING to 1 at 2 V_STEER_MIN (omega / v is noisy at a crawl); standing still or no
    command (NaN) is unlabelled."""
    v = np.asarray(v, np.float64)
    w = np.asarray(w, np.float64)
    ok = np.isfinite(v) & np.isfinite(w) & (v > V_MOVING)
    steer = np.zeros(len(v), np.float32)
    steer[ok] = np.clip(w[ok] / np.maximum(v[ok], V_STEER_MIN) / STEER_YAW_RATE, -1, 1)
    conf = np.where(ok, np.clip((np.nan_to_num(v) - V_MOVING) / (2 * V_STEER_MIN - V_MOVING),
                                0, 1), 0.0)
    src = np.where(ok, SOURCE['cmd_vel'], SOURCE['none']).astype(np.uint8)
    return steer, src, conf.astype(np.float32)


def steering_from_path(frame_pose: np.ndarray, frame_s: np.ndarray, odom_xy: np.ndarray,
                       odom_s: np.ndarray, speed: np.ndarray
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(steering, source, confidence): pure pursuit from each frame's pose onto the driven
    path STEER_LOOKAHEAD_M further on (the label's definition on the path really driven).
    The recording's last metre and standing frames are unlabelled."""
    n = len(frame_s)
    steer = np.zeros(n, np.float32)
    src = np.full(n, SOURCE['none'], np.uint8)
    conf = np.zeros(n, np.float32)
    end = odom_s[-1] if len(odom_s) else 0.0
    for i in range(n):
        st = frame_s[i] + STEER_LOOKAHEAD_M
        if st > end or speed[i] <= V_MOVING:
            continue
        tgt = to_local(frame_pose[i], np.array([np.interp(st, odom_s, odom_xy[:, 0]),
                                                np.interp(st, odom_s, odom_xy[:, 1])]))
        ld = max(float(np.hypot(*tgt)), 0.3)
        kappa = 2.0 * math.sin(math.atan2(tgt[1], tgt[0])) / ld
        steer[i] = float(np.clip(kappa / STEER_YAW_RATE, -1.0, 1.0))
        src[i] = SOURCE['odometry']
        conf[i] = 1.0
    return steer, src, conf


# ------------------------------------------------------------------ turns and commands

@dataclass
class Turn:
    """A turn of the driven path at a node: arc length of its start, centre (half the change
    done) and end, the centre's position, +1 left / -1 right (REP-103), heading before and
    after (rad)."""

    s_start: float
    s: float
    s_end: float
    xy: np.ndarray
    direction: int
    heading_in: float
    heading_out: float

    @property
    def command(self) -> int:
        return 0 if self.direction > 0 else 2


def turn_events(odom_xy: np.ndarray, odom_yaw: np.ndarray, odom_s: np.ndarray
                ) -> list[Turn]:
    """The node turns of a driven path: each stretch where the heading changes by more than
    TURN_MIN_DEG within TURN_WINDOW_M, a net change of at most TURN_MAX_DEG (more is a
    U-turn, which the route calls go_forward)."""
    if len(odom_s) < 2 or odom_s[-1] < 1e-6:
        return []
    yaw = unwrap_yaw(odom_yaw)
    step = 0.1
    s = np.arange(0.0, odom_s[-1] + 1e-9, step)
    # heading as a function of arc length (a spin on the spot is a jump)
    s_u, first = np.unique(odom_s, return_index=True)
    last = np.r_[first[1:] - 1, len(odom_s) - 1]
    h_lo = np.interp(s, s_u, yaw[first])
    h_hi = np.interp(s, s_u, yaw[last])
    half = int(round(TURN_WINDOW_M / 2 / step))
    pad_lo = np.r_[np.full(half, h_lo[0]), h_lo, np.full(half, h_lo[-1])]
    pad_hi = np.r_[np.full(half, h_hi[0]), h_hi, np.full(half, h_hi[-1])]
    dh = pad_hi[2 * half:] - pad_lo[:len(s)]           # change over [s - W/2, s + W/2]
    inside = np.abs(dh) > math.radians(TURN_MIN_DEG)
    out: list[Turn] = []
    k = 0
    while k < len(s):
        if not inside[k]:
            k += 1
            continue
        j = k
        while j + 1 < len(s) and inside[j + 1] and np.sign(dh[j + 1]) == np.sign(dh[k]):
            j += 1
        a = max(0, k - half)
        b = min(len(s) - 1, j + half)
        h0, h1 = h_lo[a], h_hi[b]
        total = h1 - h0
        if abs(total) <= math.radians(TURN_MAX_DEG):
            prog = (h_hi[a:b + 1] - h0) / total
            c0, c, c1 = (a + int(np.argmax(prog >= f)) for f in (TURN_EDGE, 0.5,
                                                                  1.0 - TURN_EDGE))
            xy = np.array([np.interp(s[c], odom_s, odom_xy[:, 0]),
                           np.interp(s[c], odom_s, odom_xy[:, 1])])
            out.append(Turn(float(s[c0]), float(s[c]), float(s[c1]), xy,
                            1 if total > 0 else -1, float(h0), float(h1)))
        k = j + 1
    return out


def command_labels(frame_s: np.ndarray, turns: list[Turn], s_end: float
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(command, turn_ahead, source, confidence) per frame from the driven path's turns:
    the first turn not yet ended, from COMMAND_DISTANCE_M (turn_ahead: TURN_AHEAD_M) before
    its start; within COMMAND_EDGE_M of a switch point confidence 0.6."""
    n = len(frame_s)
    command = np.full(n, GO_FORWARD, np.int8)
    ahead = np.zeros(n, np.uint8)
    src = np.full(n, SOURCE['path'], np.uint8)
    conf = np.ones(n, np.float32)
    ends = np.array([t.s_end for t in turns]) if turns else np.zeros(0)
    for i, s in enumerate(frame_s):
        nxt = np.nonzero(ends > s)[0]
        d = turns[nxt[0]].s_start - s if len(nxt) else math.inf
        edges = [d - COMMAND_DISTANCE_M, d - TURN_AHEAD_M] + (
            [s - turns[nxt[0]].s_end] if len(nxt) else [])
        if min(abs(e) for e in edges) < COMMAND_EDGE_M:
            conf[i] = 0.6
        if d > COMMAND_DISTANCE_M:
            if s + COMMAND_DISTANCE_M > s_end:     # the next turn may lie past the recording
                src[i], conf[i] = SOURCE['none'], 0.0
            continue
        command[i] = turns[nxt[0]].command
        ahead[i] = int(d <= TURN_AHEAD_M)
    return command, ahead, src, conf


# ------------------------------------------------------------------ intersections

def _in_footprint(q: np.ndarray, cam: PinholeCamera) -> np.ndarray:
    """Vehicle-frame points (..., 2) inside a camera's ground footprint (bearing, range)."""
    r = np.hypot(q[..., 0], q[..., 1])
    bearing = np.degrees(np.arctan2(q[..., 1], q[..., 0])) - cam.yaw_deg
    bearing = (bearing + 180.0) % 360.0 - 180.0
    return (r >= FOOTPRINT_RANGE_M[0]) & (r <= FOOTPRINT_RANGE_M[1]) & \
        (np.abs(bearing) <= cam.hfov_deg / 2.0)


def intersection_from_path(frame_pose: np.ndarray, frame_s: np.ndarray, turns: list[Turn],
                           cams: dict[str, PinholeCamera]) -> np.ndarray:
    """(N, 3) bool: a turn's branch (the road it turned into, from ROAD_HALF_M to one metre
    more past its centre) inside the side camera's footprint on that side, or its centre
    inside the center camera's, for frames before the robot reached the turn."""
    out = np.zeros((len(frame_s), 3), bool)
    for t in turns:
        bd = np.array([math.cos(t.heading_out), math.sin(t.heading_out)])
        perp = np.array([-bd[1], bd[0]])
        pts = np.array([t.xy + bd * (ROAD_HALF_M + dd) + perp * w
                        for dd in (0.0, 1.0) for w in (-0.8, -0.4, 0.0, 0.4, 0.8)])
        side = 0 if t.direction > 0 else 2
        for i in np.nonzero((frame_s < t.s) & (frame_s > t.s - FOOTPRINT_RANGE_M[1] - 4))[0]:
            cam = cams['left' if side == 0 else 'right']
            if _in_footprint(to_local(frame_pose[i], pts), cam).any():
                out[i, side] = True
            if _in_footprint(to_local(frame_pose[i], t.xy), cams['center']):
                out[i, 1] = True
    return out


def intersection_from_appearance(bottom: np.ndarray, grids: list[np.ndarray],
                                 cams: list[PinholeCamera]) -> np.ndarray:
    """(N, 3) bool from bottom pixels (N, 3, W) (appearance_bottom's): a side camera sees a
    branch where at least BRANCH_MIN_COLUMNS of its columns are free down to ground inside its
    footprint (the simulator's definition) more than BRANCH_LATERAL_M to its side, past where
    the far edge of the robot's own road can be. The center camera: False (the side roads
    are what the turn needs; the data set's exact labels have none for it)."""
    out = np.zeros(bottom.shape[:2], bool)
    height = grids[0].shape[0]
    for c, sign in ((0, 1.0), (2, -1.0)):
        g = grids[c]
        with np.errstate(invalid='ignore'):
            far = (sign * g[..., 1] > BRANCH_LATERAL_M) & _in_footprint(g, cams[c])
        # the lowest such row of each column: free ground reaches out there if the bottom
        # pixel lies above it
        last = np.where(far.any(axis=0), height - 1 - np.argmax(far[::-1], axis=0), -1)
        out[:, c] = (bottom[:, c] < last[None]).mean(axis=1) >= BRANCH_MIN_COLUMNS
    return out


def intersection_labels(p_net: np.ndarray | None, path: np.ndarray, trusted: bool = True,
                        appearance: np.ndarray | None = None
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(label, source, confidence) (N, 3): a turn's branch where the network gives it at least
    PATH_INTERSECTION_MIN_P; else the network where |2p - 1| >= NET_INTERSECTION_CONF; else
    unlabelled. Without a network nothing: a turn at a corner of two roads has no branch,
    and the path alone cannot tell a corner from a junction. A network the drive does not
    trust (network_contradiction; out of its domain it denies every junction) vetoes no
    branch, and its own labels keep at most UNTRUSTED_CONFIDENCE.

    ``appearance`` (N, 3) bool (:func:`intersection_from_appearance`): the side cameras'
    labels, 1 or 0 (source appearance, APPEARANCE_INTERSECTION_CONF), where the network is
    not trusted or absent, in place of the turn's branch (which marks a corner's turn too:
    on drives 600-611 accuracy 0.74 -> 0.81, positives found 0.40 -> 0.53). A trusted
    network's labels stay as they are (one normal-domain drive: accuracy 0.965 without the
    appearance labels, 0.952 with them where the network was unsure)."""
    n = path.shape[0]
    label = np.zeros((n, 3), np.uint8)
    src = np.full((n, 3), SOURCE['none'], np.uint8)
    conf = np.zeros((n, 3), np.float32)
    side = np.zeros((n, 3), bool)
    side[:, [0, 2]] = appearance is not None

    def by_appearance(where):
        label[where] = appearance[where]
        src[where] = SOURCE['appearance']
        conf[where] = APPEARANCE_INTERSECTION_CONF

    if p_net is None:
        if appearance is not None:
            by_appearance(side)
        return label, src, conf
    p = np.asarray(p_net, np.float64)
    c = np.abs(2 * p - 1)
    sure = c >= NET_INTERSECTION_CONF
    label[sure] = (p[sure] >= 0.5)
    src[sure] = SOURCE['network']
    conf[sure] = c[sure] if trusted else np.minimum(c[sure], UNTRUSTED_CONFIDENCE)
    by_path = path & (p >= PATH_INTERSECTION_MIN_P) if trusted else path
    if appearance is not None and not trusted:
        by_appearance(side)
        by_path &= ~side
    label[by_path] = 1
    src[by_path] = SOURCE['path']
    conf[by_path] = 0.8
    return label, src, conf


# ------------------------------------------------------------------ bottom pixels

def ground_grid(cam: PinholeCamera) -> np.ndarray:
    """(H, W, 2) flat-ground point of every pixel in the vehicle frame (inf above the
    horizon)."""
    v, u = np.mgrid[0:cam.height, 0:cam.width]
    with np.errstate(invalid='ignore'):     # rows above the horizon: inf, never driven
        return cam.ground_points(u.astype(np.float64), v.astype(np.float64))


class _Raster:
    """A vehicle-frame occupancy raster: x in [-1, R + 1], y in [-R - 1, R + 1] metres."""

    def __init__(self, reach: float = DRIVEN_REACH_M):
        self.x0, self.y0 = -1.0, -(reach + 1.0)
        self.nx = int(math.ceil((reach + 2.0) / GRID_M))
        self.ny = int(math.ceil((2 * reach + 2.0) / GRID_M))

    def blank(self) -> np.ndarray:
        return np.zeros((self.ny, self.nx), np.uint8)

    def px(self, xy: np.ndarray) -> np.ndarray:
        """Points (..., 2) -> (..., 2) float pixel (col = x, row = y) coordinates."""
        return np.stack([(xy[..., 0] - self.x0) / GRID_M, (xy[..., 1] - self.y0) / GRID_M], -1)

    def lookup(self, img: np.ndarray, xy: np.ndarray) -> np.ndarray:
        p = self.px(xy)
        with np.errstate(invalid='ignore'):
            cx = np.floor(p[..., 0])
            cy = np.floor(p[..., 1])
        ok = np.isfinite(cx) & np.isfinite(cy) & (cx >= 0) & (cx < self.nx) & (cy >= 0) & \
            (cy < self.ny)
        out = np.zeros(xy.shape[:-1], bool)
        out[ok] = img[cy[ok].astype(np.int64), cx[ok].astype(np.int64)] > 0
        return out


def driven_ends(odom_t: np.ndarray, odom_s: np.ndarray, speed: np.ndarray) -> np.ndarray:
    """For each odometry sample k, the last sample whose ground counts as driven from k: within
    DRIVEN_REACH_M and DRIVEN_HORIZON_S, before the robot next slows below V_SLOW after
    having moved faster than twice that (it yielded to something there)."""
    n = len(odom_t)
    ends = np.zeros(n, np.int64)
    for k in range(n):
        j_reach = int(np.searchsorted(odom_s, odom_s[k] + DRIVEN_REACH_M, 'right')) - 1
        j_time = int(np.searchsorted(odom_t, odom_t[k] + DRIVEN_HORIZON_S, 'right')) - 1
        j = min(j_reach, j_time)
        fast = np.nonzero(speed[k:j + 1] > 2 * V_SLOW)[0]
        if len(fast):
            slow = np.nonzero(speed[k + fast[0]:j + 1] < V_SLOW)[0]
            if len(slow):
                j = k + fast[0] + int(slow[0])
        ends[k] = max(j, k)
    return ends


def _column_run(mask: np.ndarray) -> np.ndarray:
    """(H, W) bool -> (W,) length of the run of True from the bottom row up."""
    rev = mask[::-1]
    first_false = np.argmax(~rev, axis=0)
    return np.where(rev.all(axis=0), mask.shape[0], first_false)


def driven_upper_bounds(frame_pose: np.ndarray, frame_odom: np.ndarray, odom_xy: np.ndarray,
                        ends: np.ndarray, grids: list[np.ndarray], height: int) -> np.ndarray:
    """(N, 3, W) int16: per column the bound ``bottom <= hi`` that the driven ground gives
    (the run of driven rows from the bottom row up is free), -1 where none. ``frame_odom``:
    each frame's first odometry sample at or after it; ``grids``: :func:`ground_grid` of
    left, center, right."""
    ras = _Raster()
    width = grids[0].shape[1]
    out = np.full((len(frame_pose), 3, width), -1, np.int16)
    thick = max(1, int(round(2 * EGO_HALF_W / GRID_M)))
    top = height // 4
    for i, pose in enumerate(frame_pose):
        k = int(frame_odom[i])
        seg = odom_xy[k:ends[k] + 1]
        if len(seg) < 2:
            continue
        # the footprint's front and back half a length beyond the path's ends: OpenCV's
        # thick line has round caps of half the width, the rest is an extension
        ext = max(EGO_HALF_L - EGO_HALF_W, 0.0)
        loc = to_local(pose, seg)
        d0 = loc[1] - loc[0]
        d1 = loc[-1] - loc[-2]
        n0, n1 = np.linalg.norm(d0), np.linalg.norm(d1)
        if n0 > 1e-6:
            loc = np.vstack([loc[0] - d0 / n0 * ext, loc])
        if n1 > 1e-6:
            loc = np.vstack([loc, loc[-1] + d1 / n1 * ext])
        img = ras.blank()
        poly = np.round(ras.px(loc) * 16).astype(np.int32)
        cv2.polylines(img, [poly], False, 1, thick, cv2.LINE_8, shift=4)
        for c, g in enumerate(grids):
            run = _column_run(ras.lookup(img, g))
            ok = run >= DRIVEN_MIN_ROWS
            hi = np.clip(height - run - 1, top, height - 1)
            out[i, c, ok] = hi[ok]
    return out


def appearance_codes(image: np.ndarray) -> np.ndarray:
    """(H, W) int64 histogram bin of every pixel of an RGB uint8 image: CIE Lab of the
    slightly blurred image (L coarse, so that light and shade move a pixel little) and the
    local standard deviation of L (asphalt's grain against a flat sidewalk or wall)."""
    lab = cv2.cvtColor(cv2.GaussianBlur(image, (3, 3), 0), cv2.COLOR_RGB2LAB).astype(np.float32)
    lum = cv2.cvtColor(image, cv2.COLOR_RGB2LAB)[..., 0].astype(np.float32)
    k = (APPEARANCE_TEXTURE_PX, APPEARANCE_TEXTURE_PX)
    mu, sq = cv2.blur(lum, k), cv2.blur(lum * lum, k)
    tex = np.sqrt(np.maximum(sq - mu * mu, 0.0))
    code = np.zeros(image.shape[:2], np.int64)
    for x, nb, (a, b) in zip((lab[..., 0], lab[..., 1], lab[..., 2], tex), APPEARANCE_BINS,
                             APPEARANCE_RANGES):
        code = code * nb + np.clip(((x - a) / (b - a) * nb).astype(np.int64), 0, nb - 1)
    return code


def _road_samples(codes: np.ndarray, hi: np.ndarray, top: int) -> tuple[np.ndarray, np.ndarray]:
    """(road, all) bin counts of one camera over a drive: codes (N, H, W), hi (N, W) the
    driven bounds; road = the driven run below each bound less APPEARANCE_MARGIN_ROWS, all =
    every pixel below the horizon row ``top``."""
    nb = int(np.prod(APPEARANCE_BINS))
    rows = np.arange(codes.shape[1])[None, :, None]
    h = hi.astype(np.int64)[:, None, :]
    road = np.bincount(codes[(h >= 0) & (rows > h + APPEARANCE_MARGIN_ROWS)], minlength=nb)
    return road.astype(np.float64), np.bincount(codes[:, top:].ravel(),
                                                minlength=nb).astype(np.float64)


def road_model(road: np.ndarray, every: np.ndarray) -> tuple[np.ndarray, float]:
    """(ratio per bin, threshold): p(bin | driven road) / p(bin | any ground pixel), each with
    half a count of prior per bin; a bin is road where its ratio reaches the
    APPEARANCE_ROAD_QUANTILE quantile of the road samples' own ratios (so 98 % of the driven
    ground classifies as road, and a colour as common off the road as on it does not)."""
    nb = len(road)
    ratio = ((road + 0.5) / (road.sum() + 0.5 * nb)) / ((every + 0.5) / (every.sum() + 0.5 * nb))
    order = np.argsort(ratio)
    cum = np.cumsum(road[order])
    k = int(np.searchsorted(cum, APPEARANCE_ROAD_QUANTILE * cum[-1], 'left'))
    return ratio, float(ratio[order[min(k, nb - 1)]])


def _paint_sized(ground_m: np.ndarray, lateral_m: np.ndarray | None, near: int, far: int
                 ) -> bool:
    """Whether the non-road run of rows ``far`` .. ``near`` (far < near) is small enough to
    be paint: at most PAINT_MAX_M deep, or (with each row's ground offset ``lateral_m``
    towards the centre line's side) a narrow strip on that side (PAINT_LATERAL_M,
    PAINT_ALONG_M, PAINT_OFF_PATH_M)."""
    depth = ground_m[far] - ground_m[near]
    if depth <= PAINT_MAX_M:
        return True
    if lateral_m is None or depth > PAINT_ALONG_M:
        return False
    y = lateral_m[far:near + 1]
    return bool(np.ptp(y) <= PAINT_LATERAL_M and y.min() >= PAINT_OFF_PATH_M)


def scan_column(road: np.ndarray, ground_m: np.ndarray, start: int, top: int,
                lateral_m: np.ndarray | None = None) -> int:
    """The bottom pixel of one column: from row ``start`` up, the first row of a non-road run
    that ends the free space; ``top`` where none does. ``road`` (H,) bool, ``ground_m`` (H,)
    each row's ground range (inf at and above the horizon), ``lateral_m`` (H,) its ground
    point's offset from the robot towards its lane's centre line (optional). A run shorter
    than NON_ROAD_MIN_ROWS is noise; one of paint's size (:func:`_paint_sized`) with
    road-coloured ground over most (PAINT_BEYOND_FRAC) of the PAINT_BEYOND_M beyond it is
    paint on the road."""
    r = start
    while r >= top:
        if road[r]:
            r -= 1
            continue
        k = r
        while k >= top and not road[k]:
            k -= 1
        if k < top:                         # non-road up to the horizon
            return r
        if r - k < NON_ROAD_MIN_ROWS:       # noise
            r = k
            continue
        if _paint_sized(ground_m, lateral_m, r, k + 1):
            j = k
            while j >= top and ground_m[j] <= ground_m[k] + PAINT_BEYOND_M:
                j -= 1
            beyond = road[j + 1:k + 1]
            if len(beyond) >= 2 and beyond.mean() >= PAINT_BEYOND_FRAC:
                r = k
                continue
        return r
    return top


def appearance_bottom(images: np.ndarray, hi: np.ndarray, ranges: list[np.ndarray],
                      lateral: list[np.ndarray] | None = None
                      ) -> tuple[np.ndarray, np.ndarray, dict]:
    """(bottom (N, 3, W) int16, confidence (N, 3, W) float32, info) from the road's look on
    one drive: images (N, 3, H, W, 3) RGB, hi (N, 3, W) the driven bounds
    (:func:`driven_upper_bounds`), ranges (H, W) the ground range of every pixel per camera
    (inf above the horizon), ``lateral`` (H, W) per camera its ground point's offset from the
    robot towards its lane's centre line (optional, for :func:`scan_column`). Each camera's
    road model (:func:`road_model`) is fitted on its own driven ground, or on the drive's
    pooled one where it saw less than APPEARANCE_MIN_SAMPLES pixels of it (a side camera of a
    rig that never sees the corridor); each column is scanned from its driven bound up
    (:func:`scan_column`: the driven ground is free whatever it looks like), or from the
    image's bottom row.

    Confidence: how well the model and the corridor agree in the column (the share of its
    driven rows the model calls road) times how clearly the APPEARANCE_CHECK_ROWS above the
    boundary are not road, at most APPEARANCE_CONFIDENCE, APPEARANCE_UNBOUNDED where the
    robot did not drive in the column, at least APPEARANCE_FLOOR; 0 where no model could be
    fitted (no driven ground on the whole drive)."""
    n, _, height, width, _ = images.shape
    top = height // 4
    bottom = np.full((n, 3, width), top, np.int16)
    conf = np.zeros((n, 3, width), np.float32)
    codes = [np.stack([appearance_codes(images[i, c]) for i in range(n)]) for c in range(3)]
    counts = [_road_samples(codes[c], hi[:, c], top) for c in range(3)]
    pooled = (sum(r for r, _ in counts), sum(a for _, a in counts))
    info = {'road_samples': [int(r.sum()) for r, _ in counts], 'pooled_model': []}
    if pooled[0].sum() < APPEARANCE_MIN_SAMPLES:
        return bottom, conf, info
    for c in range(3):
        own = counts[c][0].sum() >= APPEARANCE_MIN_SAMPLES
        if not own:
            info['pooled_model'].append(c)
        ratio, thr = road_model(*(counts[c] if own else pooled))
        for i in range(n):
            # a 5 x 5 median removes specks of either class (a grain of asphalt in a rare bin)
            road = cv2.medianBlur((ratio[codes[c][i]] >= thr).astype(np.uint8), 5) > 0
            road[:top] = False
            for u in range(width):
                h = int(hi[i, c, u])
                start = height - 1 if h < 0 else h
                b = scan_column(road[:, u], ranges[c][:, u], start, top,
                                None if lateral is None else lateral[c][:, u])
                bottom[i, c, u] = b
                above = road[max(top, b - APPEARANCE_CHECK_ROWS):b, u]
                clear = 1.0 - float(above.mean()) if len(above) else 1.0
                if h >= 0:
                    agree = float(road[h + 1:, u].mean()) if h + 1 < height else 1.0
                    conf[i, c, u] = APPEARANCE_CONFIDENCE * agree * clear
                else:
                    below = road[b + 1:, u] if b + 1 < height else road[height - 1:, u]
                    conf[i, c, u] = APPEARANCE_UNBOUNDED * float(below.mean()) * clear \
                        if b < height - 1 else APPEARANCE_UNBOUNDED * clear
        conf[:, c] = np.maximum(conf[:, c], APPEARANCE_FLOOR)
    return bottom, conf, info


@dataclass
class ObstacleMark:
    """Ground an obstacle occupied: a disc (world x, y, radius) for frames in [t0, t1]."""

    xy: np.ndarray
    radius: float
    t0: float
    t1: float
    kind: str        # 'swerve' | 'stop'


def obstacle_marks(odom_t: np.ndarray, odom_xy: np.ndarray, odom_yaw: np.ndarray,
                   odom_s: np.ndarray, speed: np.ndarray, turns: list[Turn]
                   ) -> list[ObstacleMark]:
    """Where the robot swerved on a straight road (the apex of a lateral bump of more than
    SWERVE_MIN_M off the chord from SWERVE_CHORD_M behind to as far ahead, the largest within
    a chord's length, no turn near) and
    where it stood still for STOP_MIN_S after moving: the ground it avoided."""
    marks: list[ObstacleMark] = []
    if len(odom_s) < 3:
        return marks
    yaw = unwrap_yaw(odom_yaw)
    turn_s = np.array([t.s for t in turns]) if turns else np.zeros(0)
    L = SWERVE_CHORD_M
    step = 0.1
    s = np.arange(L, odom_s[-1] - L, step)
    if len(s):
        def at(q):
            return np.stack([np.interp(q, odom_s, odom_xy[:, 0]),
                             np.interp(q, odom_s, odom_xy[:, 1])], -1)
        p, a, b = at(s), at(s - L), at(s + L)
        ha, hb = np.interp(s - L, odom_s, yaw), np.interp(s + L, odom_s, yaw)
        chord = b - a
        norm = np.linalg.norm(chord, axis=1)
        ok = (norm > 1.5 * L) & (np.abs(ha - hb) < math.radians(SWERVE_STRAIGHT_DEG))
        ch = np.arctan2(chord[:, 1], chord[:, 0])
        ok &= np.abs(np.angle(np.exp(1j * (ch - ha)))) < math.radians(SWERVE_STRAIGHT_DEG)
        if len(turn_s):
            ok &= np.min(np.abs(s[:, None] - turn_s[None]), axis=1) > L + TURN_WINDOW_M / 2
        u = chord / np.maximum(norm, 1e-9)[:, None]
        lat = u[:, 0] * (p[:, 1] - a[:, 1]) - u[:, 1] * (p[:, 0] - a[:, 0])
        lat = np.where(ok, lat, 0.0)
        # apexes: the largest offset within a chord's length either side (a chord with one
        # end on the bump itself sees a smaller, opposite offset beside it)
        size = 2 * int(round(L / step)) + 1
        pad = np.pad(np.abs(lat), size // 2)
        peak = np.lib.stride_tricks.sliding_window_view(pad, size).max(axis=1)
        apex = (np.abs(lat) > SWERVE_MIN_M) & (np.abs(lat) >= peak)
        for m in np.nonzero(apex)[0]:
            left = np.array([-u[m, 1], u[m, 0]])
            # the obstacle's edge: beside the apex, away from the swerve
            xy = p[m] - np.sign(lat[m]) * left * SWERVE_CLEARANCE_M
            t_apex = float(np.interp(s[m], odom_s, odom_t))
            marks.append(ObstacleMark(xy, OBSTACLE_RADIUS_M, -math.inf, t_apex, 'swerve'))
    moving = speed > V_MOVING
    k, n = 0, len(odom_t)
    while k < n:
        if moving[k] or not moving[:k].any():
            k += 1
            continue
        j = k
        while j + 1 < n and not moving[j + 1]:
            j += 1
        if j + 1 < n and odom_t[j] - odom_t[k] >= STOP_MIN_S:   # moved on again: a stop
            c, sn = math.cos(yaw[k]), math.sin(yaw[k])
            d = EGO_HALF_L + sum(STOP_AHEAD_M) / 2
            xy = odom_xy[k] + d * np.array([c, sn])
            marks.append(ObstacleMark(xy, (STOP_AHEAD_M[1] - STOP_AHEAD_M[0]) / 2,
                                      float(odom_t[k] - STOP_BEFORE_S), float(odom_t[j]),
                                      'stop'))
        k = j + 1
    return marks


def obstacle_lower_bounds(frame_t: np.ndarray, frame_pose: np.ndarray,
                          marks: list[ObstacleMark], grids: list[np.ndarray], height: int
                          ) -> tuple[np.ndarray, np.ndarray]:
    """(lo (N, 3, W) int16, kind (N, 3, W) uint8 source code): per column whose ground rays
    meet a mark, ``bottom >= lo``, the row of the mark's far edge (the obstacle ends the free
    space there at the latest); -1 where no mark."""
    width = grids[0].shape[1]
    lo = np.full((len(frame_t), 3, width), -1, np.int16)
    rows = np.arange(height)[:, None]
    for mk in marks:
        for i in np.nonzero((frame_t >= mk.t0) & (frame_t <= mk.t1))[0]:
            q = to_local(frame_pose[i], mk.xy)
            if q[0] <= 0 or np.hypot(*q) > DRIVEN_REACH_M:
                continue
            for c, g in enumerate(grids):
                with np.errstate(invalid='ignore'):
                    hit = np.hypot(g[..., 0] - q[0], g[..., 1] - q[1]) <= mk.radius
                cols = hit.any(axis=0)
                if not cols.any():
                    continue
                far = np.where(hit, rows, height).min(axis=0)    # the far edge: topmost row
                cur = lo[i, c]
                lo[i, c] = np.where(cols, np.maximum(cur, far), cur)
    return lo, np.where(lo >= 0, SOURCE['stopped'], SOURCE['none']).astype(np.uint8)


def _net_against_bounds(net_rows, hi, lo, height):
    """(network rows, the rows the drive's interval allows, the prediction moved by more
    than AGREE_PX, the column has a bound) for combine_bottom and network_contradiction."""
    top = height // 4
    has_hi, has_lo = hi >= 0, lo >= 0
    b_hi = np.where(has_hi, hi, height - 1).astype(np.int64)
    b_lo = np.minimum(np.where(has_lo, lo, top).astype(np.int64), b_hi)
    n = np.clip(np.rint(net_rows), top, height - 1).astype(np.int64)
    val = np.clip(n, b_lo, b_hi)
    return n, val, np.abs(val - n) > AGREE_PX, has_hi | has_lo


def network_contradiction(net_rows: np.ndarray, net_conf: np.ndarray, hi: np.ndarray,
                          lo: np.ndarray, height: int) -> float | None:
    """Share of the network's confident bottom pixels with a bound that the bound
    contradicts (None where no confident prediction has one): above NET_MAX_CONTRADICTION
    the network is not trusted on the drive (combine_bottom's ``trusted``)."""
    _, _, moved, bound = _net_against_bounds(net_rows, hi, lo, height)
    checked = bound & (np.asarray(net_conf) >= NET_MIN_CONFIDENCE)
    return float(moved[checked].mean()) if checked.any() else None


def combine_bottom(net_rows: np.ndarray | None, net_conf: np.ndarray | None, hi: np.ndarray,
                   lo: np.ndarray, height: int, trusted: bool = True,
                   appearance: tuple[np.ndarray, np.ndarray] | None = None
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(bottom, source, confidence) (N, 3, W) from the network's rows and the interval
    [lo, hi] the drive allows (-1 = no bound; where the robot drove over a marked obstacle,
    the driven ground wins). ``trusted`` False (network_contradiction): every prediction is
    taken as unconfident, its confidence at most UNTRUSTED_CONFIDENCE.

    * a confident prediction (NET_MIN_CONFIDENCE) within AGREE_PX of the interval: the
      network's, confidence at least 0.9 where a bound confirms it;
    * a confident prediction against a bound: kept, confidence DISAGREE_CONFIDENCE, so the
      review lists it (on 10 simulated minutes such predictions were nearer the exact label
      than the bound: a swerve mark's place is a guess, the network saw the obstacle);
    * an unconfident prediction with a bound: moved onto the interval (source driven /
      stopped, confidence 0.5) or, inside it, kept with its own confidence;
    * an unconfident prediction without a bound: unlabelled.

    Without a network a bound alone is the label (confidence 0.5: the driven bound is where
    free ground was seen to end, not where it ends). Unlabelled entries hold a valid row
    (the prediction, or H/4) with confidence 0.

    ``appearance`` (rows, confidence) of :func:`appearance_bottom`: without a network, or
    with one the drive does not trust, the road model's row on the interval is the label
    wherever it gave one (source appearance, its own confidence): it finds the road's edge
    past the driven corridor's end, which a bound alone cannot (shifted drives: 41.8 -> 8.7
    px, docs/own_robot.md). A trusted network keeps every column it labels, unsure ones too:
    in its own domain it is the better judge (one normal-domain drive: the unsure columns
    1.2 px from the exact label, the road model's rows for them 10.2 px)."""
    top = height // 4
    shape = hi.shape
    has_hi, has_lo = hi >= 0, lo >= 0
    b_hi = np.where(has_hi, hi, height - 1).astype(np.int64)
    b_lo = np.where(has_lo, lo, top).astype(np.int64)
    b_lo = np.minimum(b_lo, b_hi)
    bound = has_hi | has_lo
    bottom = np.full(shape, top, np.int16)
    src = np.full(shape, SOURCE['none'], np.uint8)
    conf = np.zeros(shape, np.float32)
    if net_rows is None:
        bottom[has_hi] = b_hi[has_hi]
        src[has_hi] = SOURCE['driven']
        only_lo = ~has_hi & has_lo
        bottom[only_lo] = b_lo[only_lo]
        src[only_lo] = SOURCE['stopped']
        conf[bound] = 0.5
        _apply_appearance(appearance, b_lo, b_hi, bottom, src, conf)
        return bottom, src, conf
    n, val, moved, _ = _net_against_bounds(net_rows, hi, lo, height)
    q = np.asarray(net_conf, np.float32)
    if not trusted:
        q = np.minimum(q, UNTRUSTED_CONFIDENCE)
    sure = q >= NET_MIN_CONFIDENCE
    bottom[:] = n
    src[sure] = SOURCE['network']
    conf[sure] = np.where(moved, DISAGREE_CONFIDENCE,
                          np.where(bound, np.maximum(q, 0.9), q))[sure]
    fix = ~sure & bound
    bottom[fix] = val[fix]
    src[fix & ~moved] = SOURCE['network']
    conf[fix & ~moved] = q[fix & ~moved]
    src[fix & moved & (val == b_hi) & has_hi] = SOURCE['driven']
    src[fix & moved & ~((val == b_hi) & has_hi)] = SOURCE['stopped']
    conf[fix & moved] = 0.5
    if not trusted:
        _apply_appearance(appearance, b_lo, b_hi, bottom, src, conf)
    return bottom, src, conf


def _apply_appearance(appearance, b_lo, b_hi, bottom, src, conf) -> None:
    """combine_bottom's appearance rule, in place: the road model's row clipped to the
    drive's interval, where it has a confidence."""
    if appearance is None:
        return
    rows, q = appearance
    use = np.asarray(q) > 0
    bottom[use] = np.clip(np.asarray(rows, np.int64), b_lo, b_hi)[use]
    src[use] = SOURCE['appearance']
    conf[use] = np.asarray(q, np.float32)[use]


# ------------------------------------------------------------------ quality

def label_quality(labels: Labels, exact: dict[str, np.ndarray],
                  net_rows: np.ndarray | None = None) -> dict:
    """The labels against the simulator's exact ones (``exact``: bottom (N, 3, W),
    steering (N,), intersection (N, 3) with NaN / -1 where a frame has none, command (N,)),
    over the labelled entries: ``label_bottom_mae_px``, ``label_steering_rmse``,
    ``label_intersection_accuracy``, ``label_command_accuracy``, ``labelled_fraction``
    (bottom columns with a label) and per kind; ``network_bottom_mae_px``: the network alone
    on the same columns, what the drive's evidence changed."""
    out: dict = {}
    fr: dict = {}

    def mask(kind, have):
        m = labels.labelled(kind) & have
        fr[kind] = round(float(labels.labelled(kind).mean()), 4) if m.size else 0.0
        return m

    eb = exact.get('bottom')
    if eb is not None:
        m = mask('bottom', eb >= 0)
        err = np.abs(labels.bottom.astype(np.float64) - eb)
        out['label_bottom_mae_px'] = round(float(err[m].mean()), 3) if m.any() else None
        if net_rows is not None:
            ne = np.abs(np.clip(np.rint(net_rows), 0, None) - eb)
            out['network_bottom_mae_px'] = round(float(ne[m].mean()), 3) if m.any() else None
            allm = eb >= 0
            out['network_bottom_mae_px_all'] = round(float(ne[allm].mean()), 3)
        by = {}
        for name in ('driven', 'stopped', 'network', 'appearance'):
            mm = m & (labels.bottom_source == SOURCE[name])
            if mm.any():
                by[name] = {'columns': int(mm.sum()), 'mae_px': round(float(err[mm].mean()), 3)}
                if net_rows is not None:
                    by[name]['network_mae_px'] = round(float(ne[mm].mean()), 3)
        out['label_bottom_by_source'] = by
    es = exact.get('steering')
    if es is not None:
        m = mask('steering', np.isfinite(es))
        d = labels.steering.astype(np.float64) - es
        out['label_steering_rmse'] = round(float(np.sqrt(np.mean(d[m] ** 2))), 4) \
            if m.any() else None
    ei = exact.get('intersection')
    if ei is not None:
        m = mask('intersection', ei >= 0)
        out['label_intersection_accuracy'] = round(float(
            (labels.intersection[m] == ei[m]).mean()), 4) if m.any() else None
        pos = m & (ei == 1)
        out['label_intersection_recall'] = round(float(
            (labels.intersection[pos] == 1).mean()), 4) if pos.any() else None
    ec = exact.get('command')
    if ec is not None:
        m = mask('command', ec >= 0)
        out['label_command_accuracy'] = round(float(
            (labels.command[m] == ec[m]).mean()), 4) if m.any() else None
        turn = m & (ec != GO_FORWARD)
        out['label_command_accuracy_turns'] = round(float(
            (labels.command[turn] == ec[turn]).mean()), 4) if turn.any() else None
    if 'bottom' not in fr:
        mask('bottom', np.ones(labels.bottom.shape, bool))
    out['labelled_fraction'] = fr['bottom']
    for k in LABEL_KINDS:
        if k not in fr:
            mask(k, np.ones(getattr(labels, f'{k}_source').shape, bool))
    out['labelled_fraction_by_kind'] = fr
    return out


# ------------------------------------------------------------------ the whole drive

STEERING_SOURCES = ('cmd_vel', 'odometry')


def label_drive(frame_t: np.ndarray, odom_t: np.ndarray, odom_pose: np.ndarray,
                odom_twist: np.ndarray, cmd: np.ndarray, cams: dict[str, PinholeCamera],
                net: dict[str, np.ndarray] | None = None, steering: str = 'cmd_vel',
                images: np.ndarray | None = None, traffic: str = 'right'
                ) -> tuple[Labels, dict]:
    """Every label of N frames (stamps ``frame_t``) from the drive: odometry at full rate
    (``odom_t`` (K,), ``odom_pose`` (K, 3), ``odom_twist`` (K, 2) v, omega), the command
    after each frame (``cmd`` (N, 2), NaN where none), the rig (``cams`` left, center,
    right at the frames' size) and optionally the network's outputs on the frames (``net``:
    ``bottom_rows``, ``bottom_confidence`` (N, 3, W), ``p_intersection`` (N, 3)).
    ``steering``: from ``cmd_vel`` (falling back to the odometry path where a frame has no
    command) or from the ``odometry`` path. ``images`` (N, 3, H, W, 3) RGB: the frames, for
    the road's appearance (:func:`appearance_bottom`, without a network or with one the
    drive does not trust; info ``appearance`` None where it was not fitted); without them
    the bottom pixels come from the bounds and the network alone. ``traffic``: ``right``
    (the robot's lane has its centre line on its left) or ``left``, the side the road model
    reads a long strip of paint on (:data:`PAINT_ALONG_M`). Returns the labels and what the
    drive showed (turns, obstacle marks)."""
    if steering not in STEERING_SOURCES:
        raise ValueError(f'steering must be one of {STEERING_SOURCES}, got {steering!r}')
    if traffic not in TRAFFIC_SIDES:
        raise ValueError(f'traffic must be one of {tuple(TRAFFIC_SIDES)}, got {traffic!r}')
    o = np.argsort(odom_t, kind='stable')
    odom_t, odom_pose, odom_twist = odom_t[o], odom_pose[o], odom_twist[o]
    xy = odom_pose[:, :2]
    yaw = unwrap_yaw(odom_pose[:, 2])
    odom_s = arc_length(xy)
    speed = odom_twist[:, 0]
    pose = interp_poses(frame_t, odom_t, odom_pose)
    frame_s = np.interp(frame_t, odom_t, odom_s)
    frame_v = np.interp(frame_t, odom_t, speed)
    frame_odom = np.clip(np.searchsorted(odom_t, frame_t - 1e-6), 0, len(odom_t) - 1)
    order = [cams[c] for c in ('left', 'center', 'right')]
    height = order[0].height

    by_path = steering_from_path(pose, frame_s, xy, odom_s, frame_v)
    if steering == 'cmd_vel':
        st = list(steering_from_cmd(cmd[:, 0], cmd[:, 1]))
        fill = st[1] == SOURCE['none']
        for a, b in zip(st, by_path):
            a[fill] = b[fill]
    else:
        st = list(by_path)

    turns = turn_events(xy, yaw, odom_s)
    command, ahead, c_src, c_conf = command_labels(frame_s, turns, float(odom_s[-1]))
    path_int = intersection_from_path(pose, frame_s, turns, cams)

    grids = [ground_grid(c) for c in order]
    ends = driven_ends(odom_t, odom_s, speed)
    hi = driven_upper_bounds(pose, frame_odom, xy, ends, grids, height)
    marks = obstacle_marks(odom_t, xy, yaw, odom_s, speed, turns)
    lo, _ = obstacle_lower_bounds(frame_t, pose, marks, grids, height)
    contradiction = None if net is None else network_contradiction(
        net['bottom_rows'], net['bottom_confidence'], hi, lo, height)
    trusted = contradiction is None or contradiction <= NET_MAX_CONTRADICTION
    app, app_info, app_int = None, None, None
    # the road model is fitted only where its labels are used (combine_bottom and
    # intersection_labels keep a trusted network's): its per-column scan is the slow part
    if images is not None and not (net is not None and trusted):
        ranges = [np.hypot(g[..., 0], g[..., 1]) for g in grids]
        toward_line = TRAFFIC_SIDES[traffic]
        rows, q, app_info = appearance_bottom(images, hi, ranges,
                                              [toward_line * g[..., 1] for g in grids])
        app = (rows, q)
        if (q > 0).any():
            app_int = intersection_from_appearance(rows, grids, order)
    i_lab, i_src, i_conf = intersection_labels(
        None if net is None else net['p_intersection'], path_int, trusted, app_int)
    b, b_src, b_conf = combine_bottom(None if net is None else net['bottom_rows'],
                                      None if net is None else net['bottom_confidence'],
                                      hi, lo, height, trusted, app)
    labels = Labels(b, b_src, b_conf, i_lab, i_src, i_conf,
                    np.asarray(st[0], np.float32), np.asarray(st[1], np.uint8),
                    np.asarray(st[2], np.float32), command, ahead, c_src, c_conf)
    info = {'driven_m': round(float(odom_s[-1]), 2),
            'turns': [{'s_m': round(t.s, 2), 'command': COMMANDS[t.command]} for t in turns],
            'obstacle_marks': {k: sum(m.kind == k for m in marks) for k in ('swerve', 'stop')},
            'columns_with_driven_bound': round(float((hi >= 0).mean()), 4),
            'columns_with_obstacle_bound': round(float((lo >= 0).mean()), 4),
            'network_contradiction': None if contradiction is None else round(contradiction, 4),
            'network_trusted': None if net is None else trusted,
            'appearance': app_info}
    return labels, info
