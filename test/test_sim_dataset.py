"""`multicam-drive dataset` writes docs/DATASET.md's format (ROS-free)."""
from __future__ import annotations

import json
import os

os.environ.setdefault('MUJOCO_GL', 'egl')

import numpy as np  # noqa: E402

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
    assert meta['commands'] == ['turn_left', 'go_forward', 'turn_right']
    assert [(s['seed'], s['scenario'], s['frames']) for s in meta['shards']] == \
        [(5, 'simple', 12), (6, 'complex', 12)]
    z = dataset.load_shard(out / meta['shards'][1]['file'])
    n = 12
    expect = {'images': (np.uint8, (n, 3, 128, 160, 3)), 'bottom': (np.int16, (n, 3, 160)),
              'intersection': (np.uint8, (n, 3)), 'steering': (np.float32, (n,)),
              'command': (np.int8, (n,)), 'route_map': (np.uint8, (n, 50, 50)),
              'speed': (np.float32, (n,)), 'pose': (np.float32, (n, 3))}
    assert set(z) == set(expect)
    for k, (dt, shape) in expect.items():
        assert z[k].dtype == dt and z[k].shape == shape, k
    assert z['bottom'].min() >= 32 and z['bottom'].max() <= 127
    assert set(np.unique(z['route_map'])) <= {0, 1} and z['route_map'].sum() > 0
    assert np.all(np.abs(z['steering']) <= 1.0)
    assert set(np.unique(z['command'])) <= {0, 1, 2}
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
