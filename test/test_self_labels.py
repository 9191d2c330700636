"""multicam_drive.core.self_labels on synthetic drives with known answers: steering from the
command and from the path, turns and commands from where the robot turned, driven ground as
a bottom-pixel bound through the rig, swerves as obstacles, and how the network's
predictions combine with the drive's evidence."""
from __future__ import annotations

import math

import numpy as np
import pytest

from multicam_drive.core import self_labels as sl
from multicam_drive.core.camera import rig
from multicam_drive.core.route_map import arc_length

H, W = 128, 160


def _odom(xy: np.ndarray, v: float = 1.0):
    """Odometry samples every 5 cm along a polyline at speed v: t, pose, twist, s."""
    s = arc_length(xy)
    t = s / v
    d = np.gradient(xy, axis=0)
    yaw = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
    pose = np.column_stack([xy, yaw])
    twist = np.column_stack([np.full(len(t), v), np.gradient(yaw, t)])
    return t, pose, twist, s


def _line(p0, p1, step=0.05):
    n = max(2, int(round(np.hypot(*(np.subtract(p1, p0))) / step)) + 1)
    return np.linspace(p0, p1, n)


def _turn_path(direction: int, radius: float = 1.875) -> np.ndarray:
    """20 m along +x, a quarter arc to the left (+1) or right (-1), 20 m on."""
    a = _line((0.0, 0.0), (20.0, 0.0))
    th = np.linspace(0.0, math.pi / 2, 60)[1:]
    arc = np.column_stack([20.0 + radius * np.sin(th),
                           direction * radius * (1 - np.cos(th))])
    end = arc[-1]
    b = _line(end, end + np.array([0.0, direction * 20.0]))[1:]
    return np.vstack([a, arc, b])


def test_steering_from_cmd_is_the_datasets_normalisation():
    steer, src, conf = sl.steering_from_cmd(np.array([1.0, 0.5, 0.0, 1.0, np.nan]),
                                            np.array([0.75, -0.3, 0.4, 3.0, 0.1]))
    assert steer[0] == pytest.approx(0.75 / 1.5)             # omega / v / 1.5 rad/s
    assert steer[1] == pytest.approx(-0.3 / 0.5 / 1.5)
    assert steer[3] == 1.0                                     # clipped to [-1, 1]
    assert list(src) == [sl.SOURCE['cmd_vel']] * 2 + [sl.SOURCE['none'],
                                                      sl.SOURCE['cmd_vel'], sl.SOURCE['none']]
    assert conf[0] == 1.0 and conf[2] == 0.0 and conf[4] == 0.0


def test_steering_from_the_path_of_a_circle_is_its_curvature():
    r = 2.0
    th = np.linspace(0, math.pi, 400)
    xy = np.column_stack([r * np.sin(th), r * (1 - np.cos(th))])      # a left circle
    t, pose, twist, s = _odom(xy)
    idx = np.arange(0, 300, 25)
    steer, src, _ = sl.steering_from_path(pose[idx], s[idx], xy, s, twist[idx, 0])
    # pure pursuit onto a point of the same circle asks for exactly 1 / r
    np.testing.assert_allclose(steer, 1.0 / r / sl.STEER_YAW_RATE, atol=0.01)
    assert (src == sl.SOURCE['odometry']).all()
    # the recording's last lookahead cannot be labelled
    steer_end, src_end, _ = sl.steering_from_path(pose[-5:], s[-5:], xy, s, twist[-5:, 0])
    assert (src_end == sl.SOURCE['none']).all()


@pytest.mark.parametrize('direction, command', [(1, 0), (-1, 2)])
def test_a_turn_gives_the_command_from_six_metres_before_it(direction, command):
    xy = _turn_path(direction)
    t, pose, twist, s = _odom(xy)
    turns = sl.turn_events(xy, pose[:, 2], s)
    assert len(turns) == 1
    turn = turns[0]
    assert turn.command == command
    arc0, arc1 = 20.0, 20.0 + math.pi / 2 * 1.875
    assert arc0 - 0.1 < turn.s_start < arc0 + 0.6 and arc1 - 0.6 < turn.s_end < arc1 + 0.1
    fs = np.arange(0.0, s[-1], 0.5)
    cmd, ahead, src, conf = sl.command_labels(fs, turns, float(s[-1]))
    on = (fs >= turn.s_start - sl.COMMAND_DISTANCE_M) & (fs < turn.s_end)
    labelled = src == sl.SOURCE['path']
    assert (cmd[on & labelled] == command).all() and (cmd[~on & labelled] == 1).all()
    near = (fs >= turn.s_start - sl.TURN_AHEAD_M) & (fs < turn.s_end)
    assert (ahead.astype(bool) == near).all()
    # the last 6 m past the turn: the next turn could lie beyond the recording
    assert (src[fs + sl.COMMAND_DISTANCE_M > s[-1]] == sl.SOURCE['none']).all()
    assert labelled[fs < s[-1] - sl.COMMAND_DISTANCE_M].all()


def test_a_u_turn_and_a_straight_drive_are_not_turns():
    straight = _line((0, 0), (30, 0))
    _, pose, _, s = _odom(straight)
    assert sl.turn_events(straight, pose[:, 2], s) == []
    th = np.linspace(0, math.pi, 40)
    u = np.vstack([_line((0, 0), (15, 0)), np.column_stack(
        [15 + 0.6 * np.sin(th), 0.6 * (1 - np.cos(th))])[1:],
        _line((15, 1.2), (0, 1.2))[1:]])
    _, pose, _, s = _odom(u)
    assert sl.turn_events(u, pose[:, 2], s) == []


def _bounds(xy, speed, frames, v=1.0):
    t, pose, twist, s = _odom(xy, v)
    twist[:, 0] = speed
    cams = rig(W, H)
    grids = [sl.ground_grid(cams[c]) for c in ('left', 'center', 'right')]
    ends = sl.driven_ends(t, s, twist[:, 0])
    fo = np.asarray(frames)
    return cams, sl.driven_upper_bounds(pose[fo], fo, xy, ends, grids, H)


def test_driven_ground_bounds_the_center_cameras_bottom_pixels():
    xy = _line((0, 0), (30, 0))
    cams, hi = _bounds(xy, 1.0, [0, 100])
    center = cams['center']
    # straight ahead the corridor ends where the robot is DRIVEN_HORIZON_S later (at 1 m/s
    # nearer than DRIVEN_REACH_M), plus half its length
    far = min(sl.DRIVEN_REACH_M, 1.0 * sl.DRIVEN_HORIZON_S) + sl.EGO_HALF_L
    expect = math.ceil(center.row_of_ground_distance(far)) - 1
    for i in range(2):
        assert abs(int(hi[i, 1, W // 2]) - expect) <= 1
        # the corridor is the robot's width: the image's outer columns see none of it
        assert hi[i, 1, 0] == -1 and hi[i, 1, W - 1] == -1
        assert (hi[i, 0] == -1).all() and (hi[i, 2] == -1).all()   # side cameras
    # the bounded columns: those whose lowest row sees ground inside the robot's width
    y = np.abs(sl.ground_grid(center)[H - 1, :, 1])
    bounded = hi[0, 1] >= 0
    assert bounded[y < sl.EGO_HALF_W - 2 * sl.GRID_M].all()
    assert not bounded[y > sl.EGO_HALF_W + 2 * sl.GRID_M].any()


def test_slowing_down_ends_the_driven_ground():
    xy = _line((0, 0), (30, 0))
    s = arc_length(xy)
    # at 3 m/s the horizon reaches 6 m; the robot yields at 4 m
    speed = np.where((s > 4.0) & (s < 6.0), 0.05, 3.0)
    cams, hi = _bounds(xy, speed, [0], v=3.0)
    expect = math.ceil(cams['center'].row_of_ground_distance(4.0 + sl.EGO_HALF_L)) - 1
    assert abs(int(hi[0, 1, W // 2]) - expect) <= 1


def test_a_swerve_on_a_straight_road_marks_the_obstacle_it_avoided():
    x = np.arange(0, 30, 0.05)
    y = np.where(np.abs(x - 15) < 2, 0.25 * (1 + np.cos(math.pi * (x - 15) / 2)), 0.0)
    xy = np.column_stack([x, y])
    t, pose, twist, s = _odom(xy)
    marks = sl.obstacle_marks(t, xy, pose[:, 2], s, twist[:, 0], [])
    assert len(marks) == 1 and marks[0].kind == 'swerve'
    # beside the apex (15, 0.5), away from the swerve
    np.testing.assert_allclose(marks[0].xy, [15.0, 0.5 - sl.SWERVE_CLEARANCE_M], atol=0.06)
    cams = rig(W, H)
    grids = [sl.ground_grid(cams[c]) for c in ('left', 'center', 'right')]
    lo, _ = sl.obstacle_lower_bounds(np.array([t[200]]), pose[[200]], marks, grids, H)
    hit = np.nonzero(lo[0, 1] >= 0)[0]
    assert len(hit) > 0
    d_far = 15.0 + sl.OBSTACLE_RADIUS_M - xy[200, 0]
    row = cams['center'].row_of_ground_distance(d_far)
    assert abs(int(lo[0, 1, hit].min()) - row) <= 2
    # after the robot passed it the mark says nothing
    lo2, _ = sl.obstacle_lower_bounds(np.array([t[-1]]), pose[[-1]], marks, grids, H)
    assert (lo2 == -1).all()
    # a straight drive has none
    straight = _line((0, 0), (30, 0))
    t, pose, twist, s = _odom(straight)
    assert sl.obstacle_marks(t, straight, pose[:, 2], s, twist[:, 0], []) == []


def test_the_network_is_projected_onto_what_the_drive_allows():
    hi = np.array([[[60, 60, -1, -1, 60, 60]]], np.int16)
    lo = np.array([[[-1, -1, -1, 90, 70, -1]]], np.int16)
    net = np.array([[[50.0, 100.0, 80.0, 80.0, 80.0, 100.0]]])
    q = np.array([[[0.9, 0.9, 0.2, 0.2, 0.2, 0.2]]])
    b, src, conf = sl.combine_bottom(net, q, hi, lo, H)
    S = sl.SOURCE
    # a confident prediction the driven bound confirms: the network's, more confident
    assert b[0, 0, 0] == 50 and src[0, 0, 0] == S['network'] and conf[0, 0, 0] >= 0.9
    # a confident prediction against the bound: kept, but doubtful (the review lists it)
    assert b[0, 0, 1] == 100 and src[0, 0, 1] == S['network']
    assert conf[0, 0, 1] == pytest.approx(sl.DISAGREE_CONFIDENCE)
    # unconfident, no bound: unlabelled (the placeholder is still a valid row)
    assert src[0, 0, 2] == S['none'] and conf[0, 0, 2] == 0 and H // 4 <= b[0, 0, 2] < H
    # unconfident, free past a marked obstacle: moved to the obstacle
    assert b[0, 0, 3] == 90 and src[0, 0, 3] == S['stopped'] and conf[0, 0, 3] == 0.5
    # a marked obstacle beyond the driven ground contradicts it: the driven ground wins
    assert b[0, 0, 4] == 60 and src[0, 0, 4] == S['driven']
    # unconfident, an obstacle where the robot later drove: moved up to the driven bound
    assert b[0, 0, 5] == 60 and src[0, 0, 5] == S['driven'] and conf[0, 0, 5] == 0.5
    # without a network the bounds are the labels
    b, src, conf = sl.combine_bottom(None, None, hi, lo, H)
    assert list(src[0, 0]) == [S['driven'], S['driven'], S['none'], S['stopped'],
                               S['driven'], S['driven']]
    assert list(b[0, 0, [0, 3]]) == [60, 90] and (conf[src > 0] == 0.5).all()


def test_a_turns_branch_is_an_intersection_unless_the_network_denies_it():
    xy = _turn_path(1)
    t, pose, twist, s = _odom(xy)
    turns = sl.turn_events(xy, pose[:, 2], s)
    cams = rig(W, H)
    k = [int(np.searchsorted(s, v)) for v in (17.0, 2.0)]     # 3 m before, far before
    ev = sl.intersection_from_path(pose[k], s[k], turns, cams)
    assert ev[0, 0] and not ev[0, 2] and not ev[1].any()
    p = np.array([[0.4, 0.1, 0.05], [0.1, 0.5, 0.95]])
    lab, src, conf = sl.intersection_labels(p, ev)
    assert lab[0, 0] == 1 and src[0, 0] == sl.SOURCE['path']
    assert lab[0, 2] == 0 and src[0, 2] == sl.SOURCE['network']   # confident 0
    assert src[1, 1] == sl.SOURCE['none']                           # p = 0.5: no label
    assert lab[1, 2] == 1 and src[1, 2] == sl.SOURCE['network']
    lab, src, _ = sl.intersection_labels(np.array([[0.1, 0.1, 0.1]]), ev[:1])
    assert lab[0, 0] == 0                       # the network denies the branch: a corner
    # a network the drive does not trust vetoes nothing, and its own labels are doubtful
    lab, src, conf = sl.intersection_labels(np.array([[0.1, 0.1, 0.1]]), ev[:1], trusted=False)
    assert lab[0, 0] == 1 and src[0, 0] == sl.SOURCE['path'] and conf[0, 0] == 0.8
    assert src[0, 2] == sl.SOURCE['network'] and conf[0, 2] == pytest.approx(0.3)
    _, src, _ = sl.intersection_labels(None, ev)
    assert (src == sl.SOURCE['none']).all()


def test_label_quality_counts_only_labelled_entries():
    n = 4
    lab = sl.Labels(
        bottom=np.full((n, 3, W), 50, np.int16), bottom_source=np.full((n, 3, W), 7, np.uint8),
        bottom_confidence=np.ones((n, 3, W), np.float32),
        intersection=np.array([[1, 0, 0]] * n, np.uint8),
        intersection_source=np.full((n, 3), 7, np.uint8),
        intersection_confidence=np.ones((n, 3), np.float32),
        steering=np.array([0.1, 0.2, 0.3, 0.9], np.float32),
        steering_source=np.array([2, 2, 2, 0], np.uint8),
        steering_confidence=np.ones(n, np.float32),
        command=np.array([1, 1, 0, 2], np.int8), turn_ahead=np.zeros(n, np.uint8),
        command_source=np.array([4, 4, 4, 0], np.uint8),
        command_confidence=np.ones(n, np.float32))
    lab.bottom_source[0, 0, :40] = 0
    exact = {'bottom': np.full((n, 3, W), 52.0), 'steering': np.array([0.1, 0.2, 0.0, 0.0]),
             'intersection': np.array([[1, -1, 1]] * n), 'command': np.array([1, 0, 0, 0])}
    q = sl.label_quality(lab, exact, net_rows=np.full((n, 3, W), 55.0))
    assert q['label_bottom_mae_px'] == 2.0 and q['network_bottom_mae_px'] == 3.0
    assert q['labelled_fraction'] == round(1 - 40 / (n * 3 * W), 4)
    assert q['label_steering_rmse'] == pytest.approx(math.sqrt(0.09 / 3), abs=1e-4)
    assert q['label_intersection_accuracy'] == 0.5            # center: no exact label
    assert q['label_command_accuracy'] == round(2 / 3, 4)
    assert q['labelled_fraction_by_kind']['steering'] == 0.75


def test_the_labels_use_the_simulators_definitions():
    from multicam_drive.sim import env, world

    assert sl.STEER_YAW_RATE == env.STEER_YAW_RATE
    assert sl.STEER_LOOKAHEAD_M == env.STEER_LOOKAHEAD
    assert sl.COMMAND_DISTANCE_M == env.COMMAND_DISTANCE
    assert sl.TURN_AHEAD_M == env.TURN_AHEAD_M
    assert sl.FOOTPRINT_RANGE_M[1] == env.FOOTPRINT_RANGE
    assert (sl.EGO_HALF_W, sl.EGO_HALF_L, sl.ROAD_HALF_M) == \
        (world.EGO_HALF_W, world.EGO_HALF_L, world.ROAD_HALF)
    assert sl.COMMANDS == env.COMMANDS


def test_a_network_the_drive_contradicts_is_not_trusted():
    """Out of its domain the shipped network is confidently wrong (every column at the image
    bottom, where the robot then drove): past NET_MAX_CONTRADICTION of its checked confident
    predictions, the bounds decide and the rest stays unlabelled."""
    w = 200
    hi = np.full((1, 3, w), 60, np.int16)
    hi[..., w // 2:] = -1                        # half the columns without a bound
    lo = np.full((1, 3, w), -1, np.int16)
    net = np.full((1, 3, w), float(H - 1))
    q = np.full((1, 3, w), 0.95)
    share = sl.network_contradiction(net, q, hi, lo, H)
    assert share == 1.0
    b, src, conf = sl.combine_bottom(net, q, hi, lo, H, trusted=share <= sl.NET_MAX_CONTRADICTION)
    S = sl.SOURCE
    assert (b[..., :w // 2] == 60).all() and (src[..., :w // 2] == S['driven']).all()
    assert (conf[..., :w // 2] == 0.5).all()
    assert (src[..., w // 2:] == S['none']).all() and (conf[..., w // 2:] == 0).all()
    # the same network agreeing with the drive on all but 5 % of the columns stays trusted
    good = np.full((1, 3, w), 50.0)
    good[..., :w // 40] = H - 1
    share = sl.network_contradiction(good, q, hi, lo, H)
    assert share == pytest.approx(0.05)
    assert share <= sl.NET_MAX_CONTRADICTION
    assert sl.network_contradiction(net, np.full_like(q, 0.2), hi, lo, H) is None


def _road_scene(n: int = 8, seed: int = 0):
    """n center-camera frames of the simulated rig: textured brown asphalt from the bottom row
    up to row 60, a flat grey sidewalk above it to the horizon, a yellow centre line across
    rows 96-99 (under 0.15 m of ground, 1 m ahead) and, in frame 1, a dark blue box standing
    on the road over columns 20-40, rows 66-100. The robot drove columns 50-130 up to row
    110."""
    rng = np.random.default_rng(seed)
    img = np.empty((n, 3, H, W, 3), np.uint8)
    road = np.array([120.0, 100.0, 70.0])
    for i in range(n):
        for c in range(3):
            im = np.empty((H, W, 3))
            im[:] = [150.0, 150.0, 155.0] + rng.normal(0, 2, (H, W, 1))      # sidewalk, sky
            grain = rng.normal(0, 14, (H - 60, W, 1))
            im[60:] = road + grain
            im[96:100] = [220.0, 180.0, 30.0] + rng.normal(0, 3, (4, W, 1))  # paint
            if i == 1:
                im[66:101, 20:41] = [30.0, 40.0, 110.0] + rng.normal(0, 3, (35, 21, 1))
            img[i, c] = np.clip(im, 0, 255).astype(np.uint8)
    hi = np.full((n, 3, W), -1, np.int16)
    hi[:, :, 50:131] = 110
    return img, hi


def test_the_driven_grounds_look_finds_the_road_edge_past_the_corridor():
    img, hi = _road_scene()
    cam = rig(W, H)['center']
    g = sl.ground_grid(cam)
    ranges = [np.hypot(g[..., 0], g[..., 1])] * 3
    # the painted line is less deep than a paint run may be, the box more
    assert ranges[0][96, 80] - ranges[0][100, 80] < sl.PAINT_MAX_M
    assert ranges[0][65, 30] - ranges[0][100, 30] > sl.PAINT_MAX_M
    bottom, conf, info = sl.appearance_bottom(img, hi, ranges)
    assert info['road_samples'][1] == 8 * 81 * (H - 1 - 110 - sl.APPEARANCE_MARGIN_ROWS)
    assert info['pooled_model'] == []
    # the corridor ends at row 110; the road's edge (the sidewalk's first row, 59) is the
    # bottom pixel in the columns, across the painted line, driven or not (up to 3 rows
    # nearer: the texture window sees the flat sidewalk from the road's last 3 rows), but
    # for a speck of grain the median left
    plain = np.ones(W, bool)
    plain[14:47] = False             # the box and the texture window's reach beside it
    for i in range(8):
        cols = plain if i == 1 else np.ones(W, bool)
        near = np.abs(bottom[i, 1, cols].astype(int) - 60) <= 2
        assert near.mean() >= 0.97, bottom[i, 1]
    # the box ends the free space at its foot (row 100, and the window's reach below it)
    assert (np.abs(bottom[1, 1, 22:39].astype(int) - 101) <= 2).all(), bottom[1, 1, 20:41]
    # confidence: high where the robot drove and the model agrees, lower where it did not
    assert conf[0, 1, 50:131].min() >= 0.8
    assert 0.5 <= conf[0, 1, :50].min() <= sl.APPEARANCE_UNBOUNDED
    # the driven ground is free whatever it looks like: a dark patch the robot drove over
    img2 = img.copy()
    img2[:, :, 115:120, 50:131] = [30, 40, 110]
    b2, _, _ = sl.appearance_bottom(img2, hi, ranges)
    assert (np.abs(b2[0, 1, 50:131].astype(int) - 60) <= 2).mean() >= 0.97
    # no driven ground on the whole drive: no model, no label
    b3, c3, _ = sl.appearance_bottom(img, np.full_like(hi, -1), ranges)
    assert (c3 == 0).all() and (b3 == H // 4).all()


def test_paint_is_skipped_only_with_road_beyond_it():
    top = H // 4
    ground = np.linspace(30.0, 0.5, H)           # a column's ground range, far to near
    ground[:top + 1] = np.nan
    road = np.ones(H, bool)
    road[90:94] = False                          # a thin non-road band with road beyond
    assert sl.scan_column(road, ground, H - 1, top) == top
    road[40:90] = False                          # ... with none beyond: the road's edge
    assert sl.scan_column(road, ground, H - 1, top) == 93
    road = np.ones(H, bool)
    road[100] = False                            # one noisy row does not end the free space
    road[60:70] = False                          # a deep non-road run does
    deep = ground[60] - ground[69]
    assert deep > sl.PAINT_MAX_M
    assert sl.scan_column(road, ground, H - 1, top) == 69
    assert sl.scan_column(road, ground, 99, top) == 69   # scanned from a driven bound


def test_a_centre_line_seen_along_its_length_is_paint_only_on_its_side():
    # a column beside the center camera's middle, at bearing atan(0.4) left: its ground
    # points lie on a ray, x ahead and 0.4 x to the side
    top = H // 4
    x = np.linspace(30.0, 0.5, H)
    x[:top + 1] = np.nan
    ground, toward_line = np.hypot(x, 0.4 * x), 0.4 * x
    road = np.ones(H, bool)
    run = (toward_line >= 0.45) & (toward_line <= 0.95)     # a line and its blur, 0.5 m wide
    road[run] = False
    rows = np.nonzero(run)[0]
    depth = ground[rows[0]] - ground[rows[-1]]
    assert sl.PAINT_MAX_M < depth < sl.PAINT_ALONG_M          # too deep for the plain rule
    assert sl.scan_column(road, ground, H - 1, top) == rows[-1]   # without lateral: the edge
    assert sl.scan_column(road, ground, H - 1, top, toward_line) == top   # paint
    # the same strip on the kerb's side (away from the centre line) is the road's edge
    assert sl.scan_column(road, ground, H - 1, top, -toward_line) == rows[-1]
    # ... and so is one reaching in front of the robot, where a low obstacle looks the same
    ahead = np.ones(H, bool)
    near = (toward_line >= 0.1) & (toward_line <= 0.6)
    ahead[near] = False
    assert sl.scan_column(ahead, ground, H - 1, top, toward_line) == np.nonzero(near)[0][-1]
    # ... and one wider than a line
    wide = np.ones(H, bool)
    broad = (toward_line >= 0.45) & (toward_line <= 0.45 + sl.PAINT_LATERAL_M + 0.2)
    wide[broad] = False
    assert sl.scan_column(wide, ground, H - 1, top, toward_line) == np.nonzero(broad)[0][-1]


def test_label_drive_rejects_an_unknown_traffic_side():
    with pytest.raises(ValueError, match='traffic must be one of'):
        sl.label_drive(np.zeros(1), np.zeros(2), np.zeros((2, 3)), np.zeros((2, 2)),
                       np.zeros((1, 2)), {}, traffic='middle')


def test_the_road_model_classifies_by_the_share_of_driven_samples():
    road = np.array([0.0, 90.0, 10.0, 0.0])
    every = np.array([100.0, 100.0, 10.0, 100.0])
    ratio, thr = sl.road_model(road, every)
    # bins 1 and 2 are road-coloured (their driven share over their overall share > 1),
    # bins 0 and 3 common off the road and never driven: below the threshold
    assert ratio[1] > 1 and ratio[2] > ratio[1]
    assert ratio[0] < thr and ratio[3] < thr and ratio[1] >= thr and ratio[2] >= thr


def test_the_road_model_labels_where_the_network_is_not_trusted():
    hi = np.array([[[60, 60, -1, 60]]], np.int16)
    lo = np.array([[[-1, -1, -1, 50]]], np.int16)
    net = np.array([[[58.0, 100.0, 80.0, 100.0]]])
    q = np.array([[[0.9, 0.2, 0.2, 0.2]]])
    app = (np.array([[[40, 45, 70, 30]]]), np.array([[[0.9, 0.8, 0.6, 0.7]]]))
    S = sl.SOURCE
    # an untrusted network: the road model's row on the drive's interval, with its confidence
    b, src, conf = sl.combine_bottom(net, q, hi, lo, H, False, app)
    assert list(b[0, 0]) == [40, 45, 70, 50] and (src == S['appearance']).all()
    np.testing.assert_allclose(conf[0, 0], [0.9, 0.8, 0.6, 0.7])
    # a trusted one keeps what it labels without the road model, unsure columns too
    with_app = sl.combine_bottom(net, q, hi, lo, H, True, app)
    without = sl.combine_bottom(net, q, hi, lo, H, True)
    for a, b_ in zip(with_app, without):
        np.testing.assert_array_equal(a, b_)
    assert list(with_app[0][0, 0]) == [58, 60, 80, 60]
    # without a network, the same
    b, src, _ = sl.combine_bottom(None, None, hi, lo, H, True, app)
    assert list(b[0, 0]) == [40, 45, 70, 50] and (src == S['appearance']).all()


def test_a_side_road_is_free_ground_further_out_than_a_road_reaches():
    cams = rig(W, H)
    order = [cams[c] for c in ('left', 'center', 'right')]
    grids = [sl.ground_grid(c) for c in order]
    top = H // 4
    # free ground to 2 m beside the robot in every column (a road's far edge), on both sides
    bottom = np.full((3, 3, W), H - 1, np.int16)
    for c, sign in ((0, 1), (2, -1)):
        with np.errstate(invalid='ignore'):
            out = sign * grids[c][..., 1] > 2.0
        bottom[:, c] = np.where(out.any(axis=0), H - 1 - np.argmax(out[::-1], axis=0), top)
    # frame 1: an eighth of the left camera's columns open to the horizon (a side road);
    # frame 2: fewer than BRANCH_MIN_COLUMNS of them
    bottom[1, 0, 70:90] = top
    bottom[2, 0, 70:80] = top
    got = sl.intersection_from_appearance(bottom, grids, order)
    assert got.tolist() == [[False, False, False], [True, False, False], [False, False, False]]
    # nothing free at all: no side road
    assert not sl.intersection_from_appearance(np.full((1, 3, W), H - 1, np.int16), grids,
                                               order).any()
    # the labels: out of the network's domain the appearance decides the side cameras, a
    # turn's branch the center camera
    path = np.array([[False, True, True]] * 3)
    p = np.full((3, 3), 0.02)
    lab, src, conf = sl.intersection_labels(p, path, False, got)
    S = sl.SOURCE
    assert lab[:, [0, 2]].tolist() == [[0, 0], [1, 0], [0, 0]]
    assert (src[:, [0, 2]] == S['appearance']).all()
    assert (conf[:, [0, 2]] == np.float32(sl.APPEARANCE_INTERSECTION_CONF)).all()
    assert (lab[:, 1] == 1).all() and (src[:, 1] == S['path']).all()
    # a trusted network's labels stay as they are
    for q in (p, np.full((3, 3), 0.5)):
        for a, b in zip(sl.intersection_labels(q, path, True, got),
                        sl.intersection_labels(q, path, True)):
            np.testing.assert_array_equal(a, b)
    # without a network: the appearance on the side cameras, nothing on the center one
    lab, src, _ = sl.intersection_labels(None, path, True, got)
    assert lab[:, 0].tolist() == [0, 1, 0] and (src[:, [0, 2]] == S['appearance']).all()
    assert (src[:, 1] == S['none']).all()
