"""Label truth of the simulator: bottom pixels, intersections, determinism (ROS-free)."""
from __future__ import annotations

import math
import os

os.environ.setdefault('MUJOCO_GL', 'egl')

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from multicam_drive.sim import world as W  # noqa: E402
from multicam_drive.sim.env import SimEnv  # noqa: E402
from multicam_drive.sim.expert import Expert  # noqa: E402


def _long_edge(world: W.World) -> tuple[int, int]:
    """An edge whose two ends are plain (junction/straight) nodes, the longest such."""
    best, best_len = None, 0.0
    for a, b in world.edges:
        length = float(np.linalg.norm(world.nodes[b] - world.nodes[a]))
        if length > best_len:
            best, best_len = (a, b), length
    return best


def _box(x, y, yaw, half=(0.15, 0.35), h=0.6):
    col = (0.8, 0.2, 0.2, 1.0)
    return W.Obstacle('box', x, y, yaw, half, h, col,
                      parts=[('box', (half[0], half[1], h / 2), (0, 0, h / 2), col)])


def _lane_world(obstacle):
    """World 4 with only ``obstacle(x, y, lane_yaw)`` on its longest edge, in the right lane
    2.5 m past the middle: (world, obstacle centre, lane direction, lane yaw)."""
    world = W.make_world(4, 'simple', randomize=False)
    a, b = _long_edge(world)
    d = world.direction(a, b)
    r = np.array([d[1], -d[0]])
    length = float(np.linalg.norm(world.nodes[b] - world.nodes[a]))
    yaw = math.atan2(d[1], d[0])
    centre = world.nodes[a] + d * (length / 2 + 2.5) + r * W.LANE_W / 2
    world.obstacles = [obstacle(centre[0], centre[1], yaw)]
    world.pedestrians, world.cars = [], []
    return world, centre, d, yaw


@pytest.fixture(scope='module')
def box_env():
    world, box_centre, d, yaw = _lane_world(_box)
    env = SimEnv(4, 'simple', task='with_map', randomize=False, world=world)
    yield env, box_centre, d, yaw
    env.close()


@pytest.mark.parametrize('distance', [1.2, 2.0, 3.0, 4.5])
def test_bottom_pixel_of_box_ahead_matches_pinhole(box_env, distance):
    env, centre, d, yaw = box_env
    face = centre - d * 0.15                    # the box's near face
    pose = face - d * distance
    obs = env.set_pose(pose[0], pose[1], yaw)
    cam = env.cams['center']
    expected = cam.row_of_ground_distance(distance)
    cols = np.arange(72, 88)                    # the box covers the central columns
    rows = obs.bottom[1, cols].astype(float)
    assert np.all(np.abs(rows - expected) <= 1.0), (rows, expected)
    # columns far to the side see the open lane / kerb, not the box
    assert obs.bottom[1, 0] != obs.bottom[1, 80] or distance > 4


@pytest.mark.parametrize('distance', [1.2, 2.0])
def test_ground_under_a_barricade_is_not_free(distance):
    """Between its legs the camera sees road under a barricade's bars (world.make_obstacle's
    barricade: two bars on two legs). The label is the footprint's near edge, like a box's
    near face; seen by segmentation alone it lies farther up, where the bars' lower edge is."""
    def across(x, y, lane_yaw):
        ob = W.make_obstacle(np.random.default_rng(0), 'barricade', False, randomize=False)
        ob.x, ob.y, ob.yaw = x, y, lane_yaw + math.pi / 2        # across the lane
        return ob

    world, centre, d, yaw = _lane_world(across)
    env = SimEnv(4, 'simple', task='with_map', randomize=False, world=world)
    try:
        pose = centre - d * (0.08 + distance)
        obs = env.set_pose(pose[0], pose[1], yaw)
        expected = env.cams['center'].row_of_ground_distance(distance)
        cols = np.arange(72, 88)                # between the legs
        rows = obs.bottom[1, cols].astype(float)
        assert np.all(np.abs(rows - expected) <= 1.0), (rows, expected)
        env.footprints = lambda wx, wy, reach=15.0: np.zeros(np.shape(wx), bool)
        seg_only = env.set_pose(pose[0], pose[1], yaw).bottom[1, cols].astype(float)
        assert np.all(seg_only < expected - 3), (seg_only, expected)
    finally:
        env.close()


def test_free_lane_reaches_far(box_env):
    env, centre, d, yaw = box_env
    # facing away from the box down the lane: no obstacle near, rows well above the bottom
    pose = centre - d * 2.0
    obs = env.set_pose(pose[0], pose[1], yaw + math.pi)
    h = env.height
    assert obs.bottom.min() >= h // 4 and obs.bottom.max() <= h - 1
    # the centre columns of the centre camera: free road for at least 4 m
    far_row = env.cams['center'].row_of_ground_distance(4.0)
    assert np.all(obs.bottom[1, 76:84] <= far_row)


def _junction_approach(world: W.World):
    """(junction, incoming node, set of sides with a branch) for an X or T junction."""
    for j in world.junctions():
        for a in world.adj[j]:
            d_in = world.direction(a, j)
            sides = set()
            for n in world.adj[j]:
                if n == a:
                    continue
                d2 = world.direction(j, n)
                cross = d_in[0] * d2[1] - d_in[1] * d2[0]
                if cross > 0.5:
                    sides.add('left')
                elif cross < -0.5:
                    sides.add('right')
            if world.kind(a) != 'dead_end' and sides:
                return j, a, sides
    raise AssertionError('no junction')


def test_intersection_labels_at_known_junction():
    env = SimEnv(2, 'simple', randomize=False, render=False)
    w = env.world
    j, a, sides = _junction_approach(w)
    d = w.direction(a, j)
    r = np.array([d[1], -d[0]])
    yaw = math.atan2(d[1], d[0])
    near = w.nodes[j] - d * 3.5 + r * W.LANE_W / 2
    obs = env.set_pose(near[0], near[1], yaw)
    assert obs.intersection[0] == (1 if 'left' in sides else 0)
    assert obs.intersection[2] == (1 if 'right' in sides else 0)
    assert obs.intersection[1] == 1
    length = float(np.linalg.norm(w.nodes[j] - w.nodes[a]))
    far = w.nodes[j] - d * (length - w.trim(a) - 0.5) + r * W.LANE_W / 2
    obs = env.set_pose(far[0], far[1], yaw)
    if length - w.trim(a) - 0.5 > W.ROAD_HALF + 8.5 and w.degree(a) < 3:
        assert obs.intersection.tolist() == [0, 0, 0]


def _run(seed, scenario, steps=120):
    env = SimEnv(seed, scenario, randomize=True)
    ex = Expert()
    obs = env.reset()
    out = []
    for _ in range(steps):
        v, om = ex.act(env)
        obs = env.step(v, om, 0.05)
        out.append((obs.bottom.copy(), obs.intersection.copy(), obs.steering, obs.command,
                    obs.route_map.copy(), obs.pose.copy()))
    m = env.metrics()
    env.close()
    return out, m


def test_same_seed_same_labels_and_metrics():
    a, ma = _run(11, 'complex')
    b, mb = _run(11, 'complex')
    assert ma == mb
    for fa, fb in zip(a, b):
        for xa, xb in zip(fa, fb):
            assert np.array_equal(np.asarray(xa), np.asarray(xb))
    assert ma['driving_length_m'] > 3.0


def test_different_seeds_differ():
    w1 = W.make_world(1, 'simple')
    w2 = W.make_world(2, 'simple')
    assert not np.array_equal(w1.road_mask, w2.road_mask) or w1.edges != w2.edges


def test_route_map_is_binary_heading_up():
    env = SimEnv(3, 'simple', render=False, gps_noise_m=0.0)
    obs = env.reset()
    rm = obs.route_map
    assert rm.shape == (50, 50) and rm.dtype == np.uint8
    assert set(np.unique(rm)) <= {0, 1} and rm.sum() > 20
    # the route runs ahead of the robot: most route pixels above its row
    rows = np.nonzero(rm)[0]
    assert (rows < 35).mean() > 0.6


def test_vehicle_limits():
    env = SimEnv(3, 'simple', render=False)
    env.reset()
    env.step(10.0, 10.0, 0.1)
    assert env.v <= 0.15 + 1e-9 and env.omega <= 0.6 + 1e-9
    for _ in range(40):
        env.step(10.0, 0.0, 0.1)
    assert abs(env.v - 1.5) < 1e-9


def test_rendering_does_not_change_the_episode():
    def run(render):
        env = SimEnv(5, 'complex', task='no_map', render=render)
        ex = Expert()
        env.reset()
        poses, maps = [], []
        for _ in range(100):
            v, om = ex.act(env)
            obs = env.step(v, om, 0.05)
            poses.append(obs.pose.copy())
            maps.append(obs.route_map.copy())
        m = env.metrics()
        env.close()
        return np.array(poses), np.array(maps), m

    pa, ma, xa = run(True)
    pb, mb, xb = run(False)
    assert np.array_equal(pa, pb) and np.array_equal(ma, mb) and xa == xb


def test_reset_is_independent_of_history():
    a = SimEnv(8, 'complex', render=False, episode=1)
    b = SimEnv(8, 'complex', render=False, episode=0)
    ex = Expert()
    for _ in range(50):
        b.step(*ex.act(b), 0.05)
    oa = a.reset()
    ob = b.reset(1)
    assert np.array_equal(oa.pose, ob.pose) and oa.command == ob.command
    assert a.route.nodes == b.route.nodes
    assert np.array_equal(a._ped_xy, b._ped_xy) and np.array_equal(a._car_xy, b._car_xy)
