"""`evaluate --ray` and `dataset --ray` on a local Ray instance (2 CPUs): the same episodes and
shards as the local pool, gathered into the same files, --resume still skipping what is done,
and the wall time of both recorded in the test log."""
from __future__ import annotations

import json
import time

import numpy as np
import pytest
from conftest import claim_domain

from multicam_drive.tools import evaluate
from multicam_drive.tools.cli import main

ray = pytest.importorskip('ray')
pytestmark = pytest.mark.timeout(240)

ARGS = ['evaluate', '--policies', 'ours', '--tasks', 'with_map', '--scenarios', 'simple',
        '--runs', '2', '--duration', '2', '--perception', 'oracle', '--seed-base', '3']


@pytest.fixture(scope='module')
def local_ray():
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        yield ray
    finally:
        ray.shutdown()


def test_evaluate_on_ray_matches_the_local_pool(tmp_path, monkeypatch, local_ray, capsys):
    monkeypatch.setenv('ROS_DOMAIN_ID', str(claim_domain(2)))
    t0 = time.monotonic()
    assert main([*ARGS, '--out', str(tmp_path / 'pool')]) == 0
    t_pool = time.monotonic() - t0
    t0 = time.monotonic()
    assert main([*ARGS, '--out', str(tmp_path / 'ray'), '--ray', 'local']) == 0
    t_ray = time.monotonic() - t0
    capsys.readouterr()
    pool = json.loads((tmp_path / 'pool' / 'report.json').read_text())
    rep = json.loads((tmp_path / 'ray' / 'report.json').read_text())
    assert rep['failed'] == [] and rep['episodes'] == 2 and rep['config']['ray'] == 'local'
    a = pool['results']['ours']['with_map']['simple']
    b = rep['results']['ours']['with_map']['simple']
    assert b['n'] == a['n'] == 2 and set(b['mean']) == set(a['mean'])
    assert set(evaluate.METRICS) <= set(b['mean'])
    # the oracle on a lock-stepped simulator: the same worlds give the same drive
    for k in ('driving_time_s', 'driving_length_m', 'interventions'):
        assert b['mean'][k] == pytest.approx(a['mean'][k], abs=0.05), k
    for run in b['runs']:
        ep = tmp_path / 'ray' / 'episodes' / f"ours_with_map_simple_{run['seed'] - 3:02d}"
        assert run['ray_host'] and (ep / 'logs' / 'sim_vehicle.log').is_file()
        assert (ep / 'trajectory.json').is_file() and run['trajectory'] == str(
            ep / 'trajectory.json')
        assert json.loads((ep / 'result.json').read_text())['seed'] == run['seed']
    print(f'tiny evaluation, 2 episodes: local pool {t_pool:.1f} s, Ray (local, 2 CPUs) '
          f'{t_ray:.1f} s')
    # --resume on Ray: the gathered results count as finished (no graph starts)
    log = tmp_path / 'ray' / 'episodes' / 'ours_with_map_simple_00' / 'logs' / 'sim_vehicle.log'
    before = log.stat().st_mtime_ns
    assert main([*ARGS, '--out', str(tmp_path / 'ray'), '--ray', 'local', '--resume']) == 0
    assert log.stat().st_mtime_ns == before


def test_dataset_on_ray_writes_the_same_shards(tmp_path, local_ray, capsys):
    args = ['dataset', '--frames', '16', '--frames-per-shard', '8', '--seed', '7',
            '--scenario', 'simple', '--every', '2', '--json']
    assert main([*args, '--out', str(tmp_path / 'pool'), '--workers', '1']) == 0
    assert main([*args, '--out', str(tmp_path / 'ray'), '--ray', 'local']) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary['frames'] == 16 and summary['shards'] == 2 and summary['workers'] == 2
    meta = json.loads((tmp_path / 'ray' / 'meta.json').read_text())
    assert meta == json.loads((tmp_path / 'pool' / 'meta.json').read_text())
    for shard in meta['shards']:
        with np.load(tmp_path / 'pool' / shard['file']) as a, \
                np.load(tmp_path / 'ray' / shard['file']) as b:
            assert set(a.files) == set(b.files)
            np.testing.assert_array_equal(a['steering'], b['steering'])
            np.testing.assert_array_equal(a['bottom'], b['bottom'])
