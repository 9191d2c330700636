"""The avoidance demonstrations of `multicam-drive dataset --avoid-demos` (sim.avoid_demo):
the scripted driver's choices, a kinematic closed loop past every obstacle kind, and the
flag on a tiny data set."""
import json
import math

import numpy as np
import pytest

from multicam_drive.core.e2e import ACTIONS, five_action_labels
from multicam_drive.sim import world as W
from multicam_drive.sim.avoid_demo import (
    A_MAX,
    ALPHA_MAX,
    AvoidDriver,
    action_commands,
    box_clearance,
    outline_points,
    pass_lane,
    steering_label,
)

FWD, FL, FR, RL, RR = range(5)


def straight_route(length: float = 14.0) -> W.LanePath:
    """A lane centre along +x from the origin, 5 cm spacing."""
    s = np.arange(0.0, length, 0.05)
    n = len(s)
    return W.LanePath(nodes=[0, 1], pts=np.stack([s, np.zeros(n)], axis=1),
                      heading=np.zeros(n), s=s, curvature=np.zeros(n),
                      edge_of=np.zeros(n, np.int64), node_of=np.full(n, -1, np.int64))


def obstacle_ahead(kind: str, gap: float, robot_x: float = 1.0) -> W.Obstacle:
    """An obstacle of ``kind`` on the lane centre, its near side ``gap`` m ahead of the front of
    a robot centred at (robot_x, 0) facing +x."""
    ob = W.make_obstacle(np.random.default_rng(3), kind, False, False)
    along = abs(math.cos(ob.yaw)) * ob.half[0] + abs(math.sin(ob.yaw)) * ob.half[1]
    ob.x, ob.y = robot_x + W.EGO_HALF_L + gap + along, 0.0
    return ob


def test_steering_label_reads_back_as_the_action():
    v = action_commands()[:, 0]
    assert v.tolist() == [0.6, 0.5, 0.5, 0.0, 0.0]      # FiveActionLaw at v_max 1
    s = np.array([steering_label(a) for a in range(5)])
    assert s.tolist() == pytest.approx([0.0, 0.8, -0.8, 1.0, -1.0])
    # at the driven speed, the package's rule gives the action back
    assert five_action_labels(s, v).tolist() == [FWD, FL, FR, RL, RR]


def test_box_clearance_is_the_gap_to_the_footprint():
    outline = outline_points(np.array([[2.0, -0.2], [2.0, 0.2], [2.4, 0.2], [2.4, -0.2]]))
    pose = np.array([[0.0, 0.0, 0.0], [1.7, 0.0, 0.0], [1.0, 0.0, math.pi / 2]])
    # front at 0.3 m: 1.7 m; front touching: 0; turned 90 deg: the side 0.25 m off x = 1
    assert box_clearance(pose, outline).tolist() == pytest.approx([1.7, 0.0, 0.75], abs=1e-9)


def choose_at(gap: float, kind: str = 'box', v: float = 0.0) -> int:
    route = straight_route()
    ob = obstacle_ahead(kind, gap)
    return AvoidDriver().choose(np.array([1.0, 0.0, 0.0]), np.array([v, 0.0]),
                                outline_points(W.obstacle_corners(ob)), pass_lane(route, [ob]))


def test_far_ahead_it_drives_straight_close_it_turns_away_left():
    assert choose_at(3.0, v=0.6) == FWD          # an obstacle far ahead: keep the lane
    assert choose_at(1.0) in (FL, RL)            # close: turn away, left (the free lane)
    assert choose_at(0.15) == RL                 # too close for any arc: on the spot
    # nothing in the lane: forward
    route = straight_route()
    ob = obstacle_ahead('box', 2.0)
    ob.y = 3.0
    assert AvoidDriver().choose(np.array([1.0, 0.0, 0.0]), np.array([0.6, 0.0]),
                                outline_points(W.obstacle_corners(ob)),
                                pass_lane(route, [ob])) == FWD


@pytest.mark.parametrize('kind,gap', [('box', 1.0), ('cone', 3.0), ('barricade', 1.0),
                                      ('parked_car', 3.0), ('pedestrian', 1.0)])
def test_kinematic_loop_passes_every_kind_without_touching_it(kind, gap):
    route = straight_route()
    cmds = action_commands()
    ob = obstacle_ahead(kind, gap)
    outline = outline_points(W.obstacle_corners(ob))
    lane = pass_lane(route, [ob])
    drv = AvoidDriver()
    x, y, yaw, v, w = 1.0, 0.0, 0.0, 0.0, 0.0
    acts, clear, gaps = [], [], []
    h = 0.1               # a decision every 0.1 s (the recorder: every 0.05 s)
    for _ in range(int(15.0 / h)):
        a = drv.choose(np.array([x, y, yaw]), np.array([v, w]), outline, lane)
        acts.append(a)
        gaps.append(drv.gap_ahead(np.array([x, y, yaw]), outline))
        v += float(np.clip(cmds[a, 0] - v, -A_MAX * h, A_MAX * h))
        w += float(np.clip(cmds[a, 1] - w, -ALPHA_MAX * h, ALPHA_MAX * h))
        x += v * h * math.cos(yaw + 0.5 * w * h)
        y += v * h * math.sin(yaw + 0.5 * w * h)
        yaw += w * h
        clear.append(float(box_clearance(np.array([x, y, yaw]), outline)))
        if x > ob.x + 4.5:
            break
    assert x > ob.x + 4.5, f'{kind} at {gap} m: stopped at x {x:.2f}'
    assert min(clear) > 0.03, f'{kind} at {gap} m: clearance {min(clear):.3f}'
    assert abs(y) < 0.3 and abs(yaw) < math.radians(15)   # back in its lane
    assert FL in acts and FR in acts                     # out and back in
    # never straight on at an obstacle less than turn_gap ahead in its corridor
    assert all(a != FWD for a, g in zip(acts, gaps) if g < drv.turn_gap)
    if gap == 3.0:        # it drives up to the obstacle before it turns away
        first_left = next(i for i, a in enumerate(acts) if a in (FL, RL))
        assert 1.5 < gaps[first_left] < gap - 0.3


def test_avoid_demos_flag_records_labelled_demonstrations(tmp_path):
    from multicam_drive.sim import dataset

    out = tmp_path / 'ds'
    summary = dataset.generate(out, frames=24, seed=1000, scenario='simple', workers=1,
                               per_shard=24, every=4, width=80, height=64, randomize=True,
                               progress=False, avoid_demos=0.5, avoid_distance=(0.3, 1.0))
    meta = json.loads((out / 'meta.json').read_text())
    assert meta['avoid_demos'] == 0.5 and meta['avoid_distance'] == [0.3, 1.0]
    z = dataset.load_shard(out / meta['shards'][0]['file'])
    demo = z['avoid_demo'].astype(bool)
    assert demo[:12].all() and not demo[12:].any()
    assert summary['avoid_demo_frames'] == 12 and summary['avoid_demo_failed'] == 0
    # a demonstration frame's steering is one of the driver's commands
    assert set(np.round(z['steering'][demo].astype(float), 3).tolist()) <= {0.0, 0.8, -0.8, 1.0,
                                                                          -1.0}
    actions = five_action_labels(z['steering'], z['speed'])
    assert (actions[demo] != FWD).any()                   # it turned away
    assert (actions[demo] == RL).any()                    # on the spot, that close
    assert z['images'][demo].reshape(12, -1).max(axis=1).min() > 0   # rendered frames
    # the summary's class balance counts every frame's label
    assert summary['five_action'] == dict(zip(ACTIONS, np.bincount(actions, minlength=5)
                                              .tolist()))
    assert sum(summary['avoid_demo_actions'].values()) == 12


def test_approach_command_pursues_the_offset_line_blind_to_obstacles():
    from multicam_drive.sim.avoid_demo import approach_command

    route = straight_route()
    # on the line, heading along it: straight on at the asked speed
    assert approach_command((2.0, 0.0, 0.0), route, 0.7, 0.0) == pytest.approx((0.7, 0.0))
    # a line 0.25 m left: it turns left toward it; right of the centre line: back left too
    v, om = approach_command((2.0, 0.0, 0.0), route, 0.7, 0.25)
    assert v == 0.7 and om > 0.3
    assert approach_command((2.0, -0.2, 0.0), route, 0.7, 0.0)[1] > 0.2
    # already 0.25 m left, on that line: straight on
    assert abs(approach_command((2.0, 0.25, 0.0), route, 0.7, 0.25)[1]) < 1e-9
    # the yaw rate is capped
    assert approach_command((2.0, 0.0, -1.2), route, 1.0, 0.0)[1] == pytest.approx(1.5)


def test_close_approaches_flag_records_an_obstacle_coming_close(tmp_path):
    from multicam_drive.sim import dataset

    out = tmp_path / 'ds'
    summary = dataset.generate(out, frames=40, seed=7000, scenario='simple', workers=1,
                               per_shard=40, every=4, width=80, height=64, randomize=True,
                               progress=False, close_approaches=0.5)
    meta = json.loads((out / 'meta.json').read_text())
    assert meta['close_approaches'] == 0.5 and 'avoid_demos' not in meta
    z = dataset.load_shard(out / meta['shards'][0]['file'])
    close = z['close_approach'].astype(bool)
    assert close[:20].all() and not close[20:].any() and 'avoid_demo' not in z
    assert summary['close_approach_frames'] == 20 and summary['close_approach_failed'] == 0
    # the center camera's free space in the obstacle's columns ends ever lower in the image
    # as the robot closes in: down to the bottom rows (the obstacle ~0.3 m ahead)
    cols = z['obstacle_cols'][:20, 1].astype(bool)
    rows = np.array([z['bottom'][i, 1][cols[i]].max() if cols[i].any() else -1
                     for i in range(20)])
    assert rows.max() >= 64 - 8, rows
    assert rows.min() < 64 * 0.55, rows          # and from further back (1-3 m)
    # the robot drove (no frame is a standstill after the first of an approach) ...
    assert (z['speed'][close] > 0.2).mean() > 0.7
    # ... and the label is what the avoidance driver would do there: turn away once close
    actions = five_action_labels(z['steering'][close], z['speed'][close])
    near = rows > 64 * 0.7
    assert near.any() and (actions[near] != FWD).all()
