"""`multicam-drive sim ...` and `multicam-drive dataset` through the real CLI (ROS-free)."""
from __future__ import annotations

import json
import os

os.environ.setdefault('MUJOCO_GL', 'egl')

import cv2  # noqa: E402

from multicam_drive.tools.cli import main  # noqa: E402


def test_sim_bench_json(capsys):
    assert main(['sim', 'bench', '--steps', '30', '--json']) == 0
    r = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert r['sim_steps_per_s'] > 0 and r['cameras'] == 3 and r['width'] == 160


def test_sim_snapshot_png(tmp_path, capsys):
    out = tmp_path / 'snap.png'
    assert main(['sim', 'snapshot', '--seed', '2', '--scenario', 'complex', '--out', str(out),
                 '--steps', '5']) == 0
    img = cv2.imread(str(out))
    assert img is not None and img.shape == (796, 960, 3)
    assert 'wrote' in capsys.readouterr().out


def test_sim_expert_check_json(capsys):
    assert main(['sim', 'expert-check', '--seeds', '1', '--seed0', '3', '--scenario', 'simple',
                 '--json']) == 0
    rep = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    mean = rep['scenarios']['simple']['mean']
    assert mean['interventions'] == 0 and mean['missed_intersections'] == 0
    assert mean['route_completion'] == 1.0 and mean['episodes'] == 1


def test_dataset_cli(tmp_path, capsys):
    out = tmp_path / 'd'
    assert main(['dataset', '--out', str(out), '--frames', '6', '--seed', '3', '--scenario',
                 'complex', '--workers', '1', '--json']) == 0
    r = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert r['frames'] == 6 and r['frames_per_s'] > 0
    assert (out / 'meta.json').exists() and (out / 'shard_complex_000003.npz').exists()


def test_sim_without_subcommand_is_usage_error(capsys):
    assert main(['sim']) == 2
