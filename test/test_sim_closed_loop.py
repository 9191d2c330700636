"""Closed-loop behaviour of the simulator: expert, straight contrast, interventions (ROS-free)."""
from __future__ import annotations

import math
import os

os.environ.setdefault('MUJOCO_GL', 'egl')

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from multicam_drive.sim import world as W  # noqa: E402
from multicam_drive.sim.env import METRIC_KEYS, SimEnv  # noqa: E402
from multicam_drive.sim.expert import DriftInjector, Expert, StraightPolicy  # noqa: E402


def _episode(env, policy, max_steps=20000):
    obs = env.reset()
    events = []
    for _ in range(max_steps):
        if obs.done:
            break
        v, om = policy.act(env)
        obs = env.step(v, om, 0.05)
        events += obs.events
    return env.metrics(), events


@pytest.mark.parametrize('scenario,seed', [('simple', 1), ('complex', 0)])
def test_expert_completes_route(scenario, seed):
    env = SimEnv(seed, scenario, task='with_map', render=False)
    m, events = _episode(env, Expert())
    assert set(METRIC_KEYS) <= set(m)
    assert m['goal_reached'] and m['route_completion'] == 1.0, m
    assert m['interventions'] == 0 and m['missed_intersections'] == 0, (m, events)
    assert m['min_clearance_m'] > 0.05
    assert m['centerline_deviation_m'] < 0.2
    assert m['driving_length_m'] > 30.0
    # the route passed >= 3 junctions
    seq = env.route.nodes
    assert sum(env.world.degree(n) >= 3 for n in seq[1:-1]) >= 3


def test_straight_policy_is_punished():
    env = SimEnv(0, 'simple', task='with_map', render=False)
    m, events = _episode(env, StraightPolicy())
    assert m['interventions'] >= 3
    assert m['missed_intersections'] >= 1
    assert not m['goal_reached'] and m['route_completion'] < 1.0
    assert any(e.startswith('intervention:') for e in events)


def test_no_map_ends_at_first_intervention():
    env = SimEnv(0, 'simple', task='no_map', render=False)
    m, events = _episode(env, StraightPolicy())
    assert m['interventions'] == 1 and len(events) == 1
    assert m['driving_time_s'] < 120.0
    assert m['route_completion'] is None


def test_no_map_expert_drives_120_s():
    env = SimEnv(2, 'simple', task='no_map', render=False)
    m, _ = _episode(env, Expert())
    assert abs(m['driving_time_s'] - 120.0) < 0.06
    assert m['interventions'] == 0
    assert m['driving_length_m'] > 80.0


def test_collision_is_counted_and_vehicle_reset():
    world = W.make_world(4, 'simple', randomize=False)
    a, b = max(world.edges, key=lambda e: np.linalg.norm(world.nodes[e[1]] - world.nodes[e[0]]))
    d = world.direction(a, b)
    r = np.array([d[1], -d[0]])
    length = float(np.linalg.norm(world.nodes[b] - world.nodes[a]))
    c = world.nodes[a] + d * (length / 2) + r * W.LANE_W / 2
    col = (0.9, 0.1, 0.1, 1.0)
    world.obstacles = [W.Obstacle('box', c[0], c[1], math.atan2(d[1], d[0]), (0.2, 0.3), 0.5,
                                  col, parts=[('box', (0.2, 0.3, 0.25), (0, 0, 0.25), col)])]
    world.pedestrians, world.cars = [], []
    env = SimEnv(4, 'simple', task='with_map', world=world, render=False)
    env.reset()
    start = c - d * 1.5
    env.set_pose(start[0], start[1], math.atan2(d[1], d[0]))
    events = []
    for _ in range(60):
        obs = env.step(1.0, 0.0, 0.05)
        events += obs.events
        if events:
            break
    assert events == ['intervention:collision:static']
    m = env.metrics()
    assert m['interventions'] == 1 and m['collisions'] == {'static': 1}
    assert m['collisions_per_km'] > 0
    # put back on the lane centre, clear of the box
    assert env.clearance() > 0.3
    assert env.v == 0.0


def test_drift_injector_perturbs_commands_deterministically():
    a = DriftInjector(np.random.default_rng(3))
    b = DriftInjector(np.random.default_rng(3))
    outs_a = [a(1.0, 0.0, 0.05)[1] for _ in range(400)]
    outs_b = [b(1.0, 0.0, 0.05)[1] for _ in range(400)]
    assert outs_a == outs_b
    assert max(abs(x) for x in outs_a) > 0.3       # at least one drift episode in 20 s


def test_wrong_exit_counts_missed_intersection_and_replans():
    for seed in range(20):
        env = SimEnv(seed, 'simple', task='with_map', render=False)
        w = env.world
        seq = env.route.nodes
        found = None
        for k in range(1, len(seq) - 1):
            a, j, e = seq[k - 1], seq[k], seq[k + 1]
            if w.degree(j) < 3:
                continue
            d = w.direction(a, j)
            straight = [n for n in w.adj[j] if float(w.direction(j, n) @ d) > 0.9]
            if straight and straight[0] != e:
                found = (a, j, straight[0])
                break
        if found:
            break
    assert found, 'no route with a turn at an X/T junction in 20 seeds'
    a, j, s_exit = found
    d = w.direction(a, j)
    r = np.array([d[1], -d[0]])
    start = w.nodes[j] - d * (W.ROAD_HALF + 1.0) + r * W.LANE_W / 2
    env.set_pose(start[0], start[1], math.atan2(d[1], d[0]))
    for _ in range(120):                     # ~5.5 m straight through the junction
        env.step(1.0, 0.0, 0.05)
    m = env.metrics()
    assert m['missed_intersections'] == 1
    assert env.route.nodes[:2] == [j, s_exit]        # re-planned from the exit taken
    assert env.route.nodes[-2:] == seq[-2:]           # to the same goal
