"""`multicam-drive dataset` writes docs/DATASET.md's format (ROS-free)."""
from __future__ import annotations

import json
import os

os.environ.setdefault('MUJOCO_GL', 'egl')

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from multicam_drive.sim import dataset  # noqa: E402


def test_plan_shards_splits_frames_and_alternates_scenarios():
    shards = dataset.plan_shards(450, 7, 'both', 200)
    assert [s['frames'] for s in shards] == [200, 200, 50]
    assert [s['scenario'] for s in shards] == ['simple', 'complex', 'simple']
    assert [s['seed'] for s in shards] == [7, 8, 9]
    assert shards[1]['file'] == 'shard_complex_000008.npz'


def test_generate_writes_documented_format(tmp_path):
    out = tmp_path / 'ds'
    summary = dataset.generate(out, frames=24, seed=5, scenario='both', workers=1,
                               per_shard=12, every=2, width=160, height=128, randomize=True,
                               progress=False)
    assert summary['frames'] == 24 and summary['frames_per_s'] > 0
    meta = json.loads((out / 'meta.json').read_text())
    assert meta['format'] == 'multicam_drive.dataset/1'
    assert meta['width'] == 160 and meta['height'] == 128 and meta['frames'] == 24
    assert meta['cameras'] == ['left', 'center', 'right']
    assert meta['camera_yaws_deg'] == [60, 0, -60] and meta['route_map_size'] == 50
    assert meta['route_map_ego_row'] == 35
    assert meta['commands'] == ['turn_left', 'go_forward', 'turn_right']
    assert [(s['seed'], s['scenario'], s['frames']) for s in meta['shards']] == \
        [(5, 'simple', 12), (6, 'complex', 12)]
    z = dataset.load_shard(out / meta['shards'][1]['file'])
    n = 12
    expect = {'images': (np.uint8, (n, 3, 128, 160, 3)), 'bottom': (np.int16, (n, 3, 160)),
              'intersection': (np.uint8, (n, 3)), 'steering': (np.float32, (n,)),
              'command': (np.int8, (n,)), 'turn_ahead': (np.uint8, (n,)),
              'route_map': (np.uint8, (n, 50, 50)),
              'speed': (np.float32, (n,)), 'pose': (np.float32, (n, 3)),
              'lane_u': (np.float32, (n, 95)), 'obstacle_cols': (np.uint8, (n, 3, 160)),
              'obstacle_seen': (np.uint8, (n, 3, 160))}
    assert set(z) == set(expect)
    assert meta['lane_rows'] == list(range(33, 128)) and 'distractors' not in meta
    for k, (dt, shape) in expect.items():
        assert z[k].dtype == dt and z[k].shape == shape, k
    assert z['bottom'].min() >= 32 and z['bottom'].max() <= 127
    assert set(np.unique(z['route_map'])) <= {0, 1} and z['route_map'].sum() > 0
    assert np.all(np.abs(z['steering']) <= 1.0)
    assert set(np.unique(z['command'])) <= {0, 1, 2}
    assert set(np.unique(z['turn_ahead'])) <= {0, 1}
    assert np.all(z['command'][z['turn_ahead'] == 1] != 1)   # only before a turn
    assert 'lateral_offsets' not in meta
    assert set(np.unique(z['intersection'])) <= {0, 1}
    assert z['images'].std() > 10                       # real pictures, not blank buffers
    # frames are 2 steps (0.1 s) apart: the robot moves between them
    assert np.linalg.norm(z['pose'][-1, :2] - z['pose'][0, :2]) > 0.3


def test_generate_parallel_workers(tmp_path):
    out = tmp_path / 'par'
    summary = dataset.generate(out, frames=8, seed=1, scenario='simple', workers=2,
                               per_shard=4, every=4, width=160, height=128, randomize=False,
                               progress=False)
    meta = dataset.read_meta(out)
    assert summary['shards'] == 2 and meta['frames'] == 8
    for s in meta['shards']:
        assert dataset.load_shard(out / s['file'])['images'].shape[0] == 4


def test_turn_ahead_marks_the_last_metres_before_a_turn_only():
    """turn_ahead = 1 exactly while a turning node lies at most TURN_AHEAD_M (2.5 m) ahead:
    a subset of the turn-command frames (the command switches 6 m out), never on
    go_forward, and it ends once the vehicle passes the node's centre."""
    from multicam_drive.sim.env import COMMAND_DISTANCE, TURN_AHEAD_M, SimEnv
    from multicam_drive.sim.expert import Expert

    env = SimEnv(1000, 'simple', task='with_map', render=False)
    obs, ex = env.reset(), Expert()
    rows = []
    while not obs.done and len(rows) < 1600:
        rows.append((obs.turn_ahead, obs.command, obs.labels['turn_ahead']))
        obs = env.step(*ex.act(env), 0.05)
    env.close()
    ta = np.array([r[0] for r in rows])
    cmd = np.array([r[1] for r in rows])
    assert all(r[0] == r[2] for r in rows)
    assert ta.sum() > 0 and np.all(cmd[ta == 1] != 1)
    turning = (cmd != 1).sum()
    # 2.5 of the 6 m before each turn, at the same speed: well under all turn frames
    assert 0 < ta.sum() < turning * (TURN_AHEAD_M / COMMAND_DISTANCE + 0.25)


def test_lateral_offsets_hold_the_expert_off_the_lane_centre(tmp_path):
    from multicam_drive.sim.expert import OffsetSchedule

    sched = OffsetSchedule(np.random.default_rng(0), fraction=1.0, lo=0.6, hi=1.0, rate=0.3)
    seq = np.array([sched(0.05) for _ in range(400)])
    assert np.all(np.abs(np.diff(seq)) <= 0.3 * 0.05 + 1e-12)   # ramped at 0.3 m/s
    assert seq.max() > 0.6 and seq.min() >= 0.0 and seq.max() <= 1.0
    off = OffsetSchedule(np.random.default_rng(0), fraction=0.0)
    assert all(off(0.05) == 0.0 for _ in range(200))
    # the option reaches the data: recorded with it, the meta says so
    out = tmp_path / 'ds'
    dataset.generate(out, frames=12, seed=5, scenario='simple', workers=1, per_shard=12,
                     every=2, width=160, height=128, randomize=False, progress=False,
                     lateral_offsets=0.5)
    assert json.loads((out / 'meta.json').read_text())['lateral_offsets'] == 0.5


def test_expert_tracks_a_held_offset_left_of_its_lane():
    import math

    from multicam_drive.sim.env import SimEnv
    from multicam_drive.sim.expert import Expert

    env = SimEnv(1000, 'simple', task='no_map', render=False)
    env.reset()
    ex = Expert()
    ex.offset = 0.8
    lat = []
    for k in range(200):
        env.step(*ex.act(env), 0.05)
        # settled (pure pursuit overshoots to ~1.04 m first) on a straight stretch
        if k >= 160 and abs(float(env.route.curvature[env._prog])) < 1e-6:
            p = env.route.pts[env._prog]
            h = float(env.route.heading[env._prog])
            # signed distance left of the lane centre
            lat.append(-(env.x - p[0]) * math.sin(h) + (env.y - p[1]) * math.cos(h))
    env.close()
    assert len(lat) > 10
    assert np.median(lat) == pytest.approx(0.8, abs=0.05)


def test_harden_world_adds_obstacles_and_road_coloured_ones_only_when_asked():
    from multicam_drive.sim import world as W

    plain = W.make_world(1000, 'simple')
    w = W.make_world(1000, 'simple')
    assert W.harden_world(w, np.random.default_rng(0)) is w      # no options: unchanged
    assert [(o.x, o.y, o.rgba) for o in w.obstacles] == \
        [(o.x, o.y, o.rgba) for o in plain.obstacles]
    W.harden_world(w, np.random.default_rng(0), extra_obstacles=6, road_coloured=1.0)
    n0 = len(plain.obstacles)
    assert n0 < len(w.obstacles) <= n0 + 6
    # the extra ones keep 3 m from every other obstacle
    xy = np.array([(o.x, o.y) for o in w.obstacles])
    d = np.linalg.norm(xy[:, None] - xy[None], axis=2) + np.eye(len(xy)) * 99
    assert d.min() >= 3.0
    road = W.road_colour(w)
    assert np.all(road > 0.05) and np.all(road < 0.6)     # the asphalt: a dark grey
    for ob, orig in zip(w.obstacles, plain.obstacles + [None] * 6):
        c = np.array(ob.rgba[:3])
        assert np.abs(c - road).max() <= 0.2 + 1e-9, (ob.kind, c, road)
        assert any(col == ob.rgba for *_, col in ob.parts)   # its main parts follow
        if orig is not None:       # positions of make_world's own obstacles do not move
            assert (ob.x, ob.y) == (orig.x, orig.y)
    fixed = [col for ob in w.obstacles if ob.kind == 'parked_car' for *_, col in ob.parts]
    assert (0.2, 0.25, 0.3, 1.0) in fixed                  # windows keep their colour
    for bad in (dict(road_coloured=1.5), dict(extra_obstacles=-1)):
        with pytest.raises(ValueError):
            W.harden_world(W.make_world(1000, 'simple'), np.random.default_rng(0), **bad)


def test_benchmark_worlds_are_not_changed_by_the_hardening_code():
    """make_world must keep drawing the same worlds (the benchmark's seeds 100-109): the
    obstacles of seed 101 simple, recorded before the static placement became a function."""
    from multicam_drive.sim import world as W

    w = W.make_world(101, 'simple')
    assert [o.kind for o in w.obstacles] == ['cone', 'barricade', 'parked_car', 'cone', 'box',
                                             'barricade', 'parked_car', 'box']
    car = w.obstacles[6]
    assert car.rgba[:3] == pytest.approx((0.40, 0.46, 0.61), abs=0.005)


def test_dataset_road_coloured_option_reaches_the_data(tmp_path):
    out = tmp_path / 'ds'
    dataset.generate(out, frames=6, seed=5, scenario='simple', workers=1, per_shard=6,
                     every=2, width=160, height=128, randomize=True, progress=False,
                     extra_obstacles=3, road_coloured=0.5)
    meta = json.loads((out / 'meta.json').read_text())
    assert meta['extra_obstacles'] == 3 and meta['road_coloured'] == 0.5
    assert dataset.load_shard(out / meta['shards'][0]['file'])['images'].shape[0] == 6
