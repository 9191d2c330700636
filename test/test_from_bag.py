"""A recorded drive to a data set, over real processes: ``demo --driver expert --record``
(the simulator's expert publishing cmd_vel over DDS, ``bag record`` writing it), then
``dataset from-bag`` on the bag; its labels scored against the simulator's exact ones, and
the same labels from a copy of the bag without the label topics."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import claim_domain

from multicam_drive.core import self_labels as sl
from multicam_drive.tools import cli

BIN = Path(sys.executable).parent
ROBOT_TOPICS = {'/left/image_raw', '/center/image_raw', '/right/image_raw',
                '/left/camera_info', '/center/camera_info', '/right/camera_info', '/odom',
                '/cmd_vel', '/plan', '/route_map'}
LABEL_TOPICS = {'/left/gt/bottom_pixels', '/center/gt/bottom_pixels',
                '/right/gt/bottom_pixels', '/center/gt/steering', '/left/gt/intersection',
                '/right/gt/intersection', '/gt/command'}


def _from_bag(capsys, bag: Path, out: Path, *extra: str) -> dict:
    capsys.readouterr()
    assert cli.main(['dataset', 'from-bag', str(bag), '--out', str(out), '--json',
                     *extra]) == 0
    return json.loads(capsys.readouterr().out)


@pytest.mark.slow
@pytest.mark.timeout(240)
def test_an_expert_drive_recorded_and_labelled_from_the_bag(tmp_path, capsys):
    from multicam_drive.bags.rosbag2 import bag_info, open_reader, write_bag
    from multicam_drive.models.data import Dataset

    bag = tmp_path / 'drive'
    env = os.environ.copy()
    env['ROS_DOMAIN_ID'] = str(claim_domain())
    r = subprocess.run([str(BIN / 'multicam-drive'), 'demo', '--driver', 'expert', '--seed',
                        '3', '--duration', '15', '--no-video', '--out', str(tmp_path / 'run'),
                        '--record', str(bag), '--json'], capture_output=True, text=True,
                       timeout=200, env=env)
    assert r.returncode == 0, r.stderr[-2000:]
    rep = json.loads(r.stdout)
    assert rep['interventions'] == 0 and rep['driving_length_m'] > 12.0
    info = {t.name: t.count for t in bag_info(bag).topics}
    # what a robot has plus the label topics, nothing else; the lock-stepped drive's 300
    # steps, none lost between the simulator and the recorder
    assert set(info) == ROBOT_TOPICS | LABEL_TOPICS, info
    steps = info['/center/image_raw']
    assert 295 <= steps <= 301, info
    assert all(info[t] == steps for t in ROBOT_TOPICS | LABEL_TOPICS if t != '/plan'), info

    q = _from_bag(capsys, bag, tmp_path / 'ds')
    print(json.dumps({k: v for k, v in q.items() if k != 'drives'}))   # shown on a failure
    assert q['frames'] >= steps // 4 - 1
    assert q['drives'][0]['frames_without_cmd_vel'] == 0
    assert [t['command'] for t in q['drives'][0]['turns']] == ['turn_right']
    # the labels against the simulator's exact ones
    assert q['label_steering_rmse'] < 0.03
    assert q['label_command_accuracy'] >= 0.9
    assert q['label_intersection_accuracy'] >= 0.9
    assert q['labelled_fraction'] >= 0.85
    assert q['label_bottom_mae_px'] <= 1.0
    assert q['label_bottom_mae_px'] <= q['network_bottom_mae_px'] + 0.05
    assert q['drives'][0]['columns_with_driven_bound'] > 0.1

    ds = Dataset(tmp_path / 'ds')         # the trainer's reader opens it
    assert ds.meta['labels'] == 'from_bag' and ds.meta['label_sources'] == list(sl.SOURCES)
    z = ds.shards[0].arrays
    n = q['frames']
    for kind, shape in (('bottom', (n, 3, 160)), ('intersection', (n, 3)),
                        ('steering', (n,)), ('command', (n,))):
        assert z[f'label_source_{kind}'].shape == shape
        assert z[f'label_source_{kind}'].dtype == np.uint8
        assert z[f'label_confidence_{kind}'].dtype == np.float32
        c = z[f'label_confidence_{kind}']
        assert ((c == 0) == (z[f'label_source_{kind}'] == sl.SOURCE['none'])).all()
    assert z['bottom'].min() >= 32 and z['bottom'].max() <= 127

    # the same bag without the simulator's label topics (and without its route map: the
    # route is then drawn from the driven path) gives the same labels
    reader = open_reader(bag)
    try:
        keep = [c for c in reader.connections if c.topic not in LABEL_TOPICS | {'/route_map'}]
        write_bag(tmp_path / 'robot', ((c.topic, c.msgtype, t, bytes(d))
                                       for c, t, d in reader.messages(connections=keep)))
    finally:
        reader.close()
    q2 = _from_bag(capsys, tmp_path / 'robot', tmp_path / 'ds2')
    assert 'label_bottom_mae_px' not in q2
    assert q2['drives'][0]['route_map_source'] == 'driven_path'
    z2 = Dataset(tmp_path / 'ds2').shards[0].arrays
    for key in ('bottom', 'intersection', 'steering', 'command', 'turn_ahead',
                *(f'label_{w}_{k}' for w in ('source', 'confidence') for k in sl.LABEL_KINDS)):
        np.testing.assert_array_equal(z2[key], z[key], err_msg=key)
    # the driven path's route crop: the route the robot took, ahead of it
    rm = z2['route_map']
    assert rm.shape == (n, 50, 50) and (rm.reshape(n, -1).sum(axis=1) > 10).all()
    assert rm[0, :35, 20:30].sum() > 20          # ahead of the robot at the start


def test_dataset_from_bag_is_its_own_subcommand():
    p = cli.build_parser(['dataset', 'from-bag', 'BAG', '--out', 'X'])
    a = p.parse_args(['dataset', 'from-bag', 'B1', 'B2', '--out', 'X', '--no-network'])
    assert a.bag == ['B1', 'B2'] and a.no_network and a._run.__module__.endswith('from_bag')
    p = cli.build_parser(['dataset', '--out', 'X'])
    a = p.parse_args(['dataset', '--out', 'X', '--frames', '10'])
    assert a._run.__module__.endswith('sim.dataset') and a.frames == 10


def test_from_bag_names_a_missing_bag(tmp_path, capsys):
    assert cli.main(['dataset', 'from-bag', str(tmp_path / 'nope'), '--out',
                     str(tmp_path / 'o')]) == 1
    assert 'no such bag' in capsys.readouterr().err
