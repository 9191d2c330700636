"""Distractor worlds (sim.world.distract_world) and the lane / obstacle labels (ROS-free)."""
from __future__ import annotations

import argparse
import json
import math
import os
from dataclasses import replace

os.environ.setdefault('MUJOCO_GL', 'egl')

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from multicam_drive.sim import dataset  # noqa: E402
from multicam_drive.sim import world as W  # noqa: E402


def test_distract_world_keeps_the_labels_world_and_is_one_per_seed():
    plain = W.make_world(101, 'simple')
    w = W.distract_world(W.make_world(101, 'simple'), W.distractor_rng(101))
    again = W.distract_world(W.make_world(101, 'simple'), W.distractor_rng(101))
    # what the labels come from is untouched: road surface, obstacles, nodes
    assert np.array_equal(w.road_mask, plain.road_mask)
    assert [(o.kind, o.x, o.y) for o in w.obstacles] == \
        [(o.kind, o.x, o.y) for o in plain.obstacles]
    assert plain.reflection is None and not any(c.passing for c in plain.cars)
    # the same distractors for the seed every time, and they are really there
    assert np.array_equal(w.texture, again.texture)
    changed = np.any(w.texture != plain.texture, axis=-1)
    assert 0.03 < changed[w.road_mask].mean() < 0.6       # lines, patches, shadows on road
    assert sum(c.passing for c in w.cars) == W.PASSING_CARS
    assert w.reflection is not None and w.reflection.gain >= 70
    # make_world itself is the benchmark's (the frozen seed of test_sim_dataset)
    assert [o.kind for o in W.make_world(101, 'simple').obstacles][:3] == \
        ['cone', 'barricade', 'parked_car']


def test_lane_u_is_the_centre_line_and_the_rendered_marking():
    """lane_u's ground point lies on the road centre line, and the rendered center image is
    bright there where a dash is painted and asphalt-dark in the gaps."""
    from multicam_drive.sim.env import SimEnv
    from multicam_drive.sim.expert import Expert

    env = SimEnv(4, 'simple', task='with_map', randomize=False)
    try:
        ex = Expert()
        cam = env.cams['center']
        rows = np.asarray(env.lane_rows)
        assert rows[0] == 128 // 4 + 1 and rows[-1] == 127
        off, on_dash, in_gap = [], [], []
        for i in range(120):
            obs = env.step(*ex.act(env), 0.05)
            if i % 8:
                continue
            assert obs.lane_u.shape == rows.shape and obs.lane_u.dtype == np.float32
            ok = np.isfinite(obs.lane_u)
            assert ok.sum() > 30                 # a straight road: most rows see the line
            assert np.all((obs.lane_u[ok] >= 0) & (obs.lane_u[ok] <= 159))
            g = cam.ground_points(obs.lane_u[ok].astype(np.float64), rows[ok])
            c, s = math.cos(env.yaw), math.sin(env.yaw)
            xy = np.stack([env.x + g[:, 0] * c - g[:, 1] * s,
                           env.y + g[:, 0] * s + g[:, 1] * c], 1)
            for p, u, r in zip(xy, obs.lane_u[ok], rows[ok]):
                off.append(env.world.edge_query(p)[2])
                painted = env.world.texture[int(p[1] / W.RES), int(p[0] / W.RES)].mean() > 200
                pix = float(obs.images['center'][r, int(round(float(u)))].mean())
                (on_dash if painted else in_gap).append(pix)
        assert max(off) < 0.01                   # m from the centre line
        assert len(on_dash) > 100 and len(in_gap) > 100
        assert np.median(on_dash) > 170 and np.median(in_gap) < 110
    finally:
        env.close()


def test_distractor_episode_passing_cars_reflection_and_obstacle_columns():
    from multicam_drive.sim.env import SimEnv

    env = SimEnv(3, 'simple', task='no_map', distractors=True)
    try:
        obs = env.reset()
        assert env.metrics()['distractors'] is True
        # the passing cars start ahead on the opposite lane, heading toward the ego
        fwd = np.array([math.cos(env.yaw), math.sin(env.yaw)])
        idx = [i for i, c in enumerate(env.world.cars) if c.passing]
        assert len(idx) == W.PASSING_CARS
        placed = [i for i in idx if env._car_xy[i][0] > -50]     # the others wait off-world
        assert placed
        rel = env._car_xy[placed] - np.array([env.x, env.y])
        ahead = rel @ fwd
        assert 3.0 < ahead.min() < 20.0
        near = int(np.argmin(ahead))
        # on the route's opposite lane (its lane centre shifted a lane width left), against
        # the route's direction
        r = env.route
        other = r.pts + W.LANE_W * np.stack([-np.sin(r.heading), np.cos(r.heading)], 1)
        d = np.linalg.norm(other - env._car_xy[placed[near]], axis=1)
        assert d.min() < 0.2
        assert math.cos(env._car_yaw[placed[near]] - r.heading[int(np.argmin(d))]) < -0.9
        # a car is an obstacle: where it ends the free space, obstacle_cols says so
        seen_car = False
        for _ in range(60):
            obs = env.step(0.0, 0.0, 0.05)
            cols = obs.obstacle_cols.astype(bool)
            assert np.all(obs.bottom[cols] < 127) and np.all(obs.obstacle_seen[cols] == 1)
            seen_car |= bool(cols[1].any())
        assert seen_car
        # before an obstacle in its lane it waits PASSING_WAIT_S instead of swerving into
        # the ego's lane, then goes round it
        from multicam_drive.sim.env import PASSING_WAIT_S
        i = placed[near]
        env._car_stop[i], env._car_wait[i] = float(env._car_s[i]), 0.0
        env._car_swerve[i] = env._car_pts[i] + 0.5
        s0 = float(env._car_s[i])
        for _ in range(int(PASSING_WAIT_S / 0.05) - 2):
            env._update_agents(0.05)
        assert env._car_s[i] == s0 and env._car_v[i] == 0.0
        for _ in range(4):
            env._update_agents(0.05)
        assert env._car_s[i] > s0 and i not in env._car_stop
        # the reflection: brighter lower rows only, where the band is
        img = np.full((128, 160, 3), 60, np.uint8)
        ref = env.world.reflection
        ref.phase, ref.sun_azimuth, env.t = math.pi / 2, env.yaw, 0.0   # on, mid-image
        out = env._reflect(img, env.cams['center'])
        top = 128 - int(128 * env.world.reflection.rows)
        assert np.array_equal(out[:top], img[:top])
        assert out[-1].max() > 60 + 0.9 * env.world.reflection.gain
    finally:
        env.close()


def test_distractors_reach_the_data_set_meta_and_labels(tmp_path):
    out = tmp_path / 'ds'
    dataset.generate(out, frames=6, seed=5, scenario='simple', workers=1, per_shard=6,
                     every=2, width=160, height=128, randomize=True, progress=False,
                     distractors=True)
    meta = json.loads((out / 'meta.json').read_text())
    assert meta['distractors'] is True and len(meta['lane_rows']) == 95
    z = dataset.load_shard(out / meta['shards'][0]['file'])
    assert z['lane_u'].shape == (6, 95) and np.isfinite(z['lane_u']).any()
    assert z['obstacle_cols'].shape == (6, 3, 160)


def test_evaluate_distractors_reach_the_simulator_and_keep_runs_apart():
    from multicam_drive import graph
    from multicam_drive.tools import evaluate

    eps = evaluate.plan(['ours'], ['no_map'], ['simple'], 2, 100, distractors=True)
    assert all(ep.distractors for ep in eps)
    cfg = graph.EvalConfig(policy='ours', seed=100, scenario='simple', task='no_map',
                           distractors=True)
    sim = graph.eval_graph(cfg)[-1]
    assert sim.name == 'sim_vehicle' and sim.params['distractors'] is True
    plain = graph.eval_graph(graph.EvalConfig(policy='ours', seed=100, task='no_map'))[-1]
    assert 'distractors' not in plain.params
    m = {'seed': 100, 'scenario': 'simple', 'task': 'no_map'}
    assert not evaluate.same_world(eps[0], m)              # a plain run is not reused
    assert evaluate.same_world(eps[0], {**m, 'distractors': True})


def test_evaluate_label_and_merge_put_two_runs_of_one_policy_side_by_side(tmp_path):
    from multicam_drive.tools import benchmark_report, evaluate

    def report(label: str, length: float) -> dict:
        eps = [replace(ep, label=label) for ep in
               evaluate.plan(['ours'], ['no_map'], ['simple'], 2, 100, distractors=True)]
        done = {ep.id: {'driving_length_m': length + ep.run, 'seed': ep.seed,
                        'wall_time_s': 1.0} for ep in eps}
        return {'config': {'policies': [label or 'ours'], 'tasks': ['no_map'],
                           'scenarios': ['simple']}, **evaluate.build_results(done, eps),
                'failed': [], 'retried': [], 'episodes': 2, 'wall_time_s': 2.0}

    plain, filtered = report('', 50.0), report('ours_filter', 80.0)
    assert replace(evaluate.Episode('ours', 'no_map', 'simple', 3, 103),
                            label='ours_filter').id == 'ours_filter_no_map_simple_03'
    for rep, name in ((plain, 'a'), (filtered, 'b')):
        (tmp_path / name).mkdir()
        (tmp_path / name / 'report.json').write_text(json.dumps(rep))
    out = tmp_path / 'merged'
    parser = argparse.ArgumentParser()
    evaluate.add_arguments(parser)
    args = parser.parse_args(['--report-only', str(out), '--merge', str(tmp_path / 'a'),
                              str(tmp_path / 'b')])
    assert evaluate.run(args) == 0
    rep = json.loads((out / 'report.json').read_text())
    assert rep['config']['policies'] == ['ours', 'ours_filter'] and rep['episodes'] == 4
    assert rep['results']['ours']['no_map']['simple']['mean']['driving_length_m'] == 50.5
    assert rep['results']['ours_filter']['no_map']['simple']['mean']['driving_length_m'] == 80.5
    assert '| ours_filter | 80.5 ± 0.7' in benchmark_report.markdown(rep)
    with pytest.raises(ValueError, match='--label'):
        evaluate.merge_reports([plain, plain], ['a', 'a2'])


def test_evaluate_label_forms_and_their_errors():
    from multicam_drive.tools import evaluate

    assert evaluate._labels('', ['ours']) == {}
    assert evaluate._labels('ours_filter', ['ours']) == {'ours': 'ours_filter'}
    assert evaluate._labels('ours=ours_filter', ['alvinn', 'ours']) == {'ours': 'ours_filter'}
    for text, pol in (('ours_filter', ['alvinn', 'ours']), ('sv=x', ['ours']),
                      ('ours=pilotnet', ['ours']), ('ours=x,alvinn=x', ['alvinn', 'ours'])):
        with pytest.raises(ValueError, match='--label'):
            evaluate._labels(text, pol)
