"""`multicam-drive evaluate-rl`: the seed's table from short episodes, through the ONNX path."""
from __future__ import annotations

import json

import numpy as np
import pytest

from multicam_drive.tools import cli
from multicam_drive.tools.evaluate_rl import summarise


def test_summary_is_mean_and_two_std():
    eps = [{'family': 'easy', 'left_road': i == 0, 'infer_ms_all': [1.0, 3.0],
            **{k: float(i) for k in ('reward', 'heading_deg', 'centerline_m', 'speed',
                                     'wrong_lane_s', 'distance_m', 'lane_distance_m')}}
           for i in range(3)]
    s = summarise(eps)['easy']
    assert s['reward'] == pytest.approx([1.0, 2 * np.std([0, 1, 2])])
    assert s['infer_ms'] == [2.0, 2.0] and s['left_road'] == 1 and s['runs'] == 3


def test_evaluate_rl_short_episodes(tmp_path, capsys):
    import torch

    from multicam_drive.models.rl_policies import make_policy
    from multicam_drive.models.train_rl import export_rl

    torch.manual_seed(0)
    model = tmp_path / 'lstm_ppo.onnx'
    export_rl(make_policy('lstm'), model)
    rc = cli.main(['evaluate-rl', '--policies', 'lstm_ppo', '--model', f'lstm_ppo={model}',
                   '--baselines', 'expert', '--families', 'hard', '--starts', '2',
                   '--seconds', '0.3', '--out', str(tmp_path / 'ev')])
    assert rc == 0
    rep = json.loads((tmp_path / 'ev' / 'eval.json').read_text())
    eps = rep['episodes']['lstm_ppo']
    assert [(e['family'], e['episode'], e['steps']) for e in eps] == [('hard', 0, 9),
                                                                      ('hard', 1, 9)]
    assert eps[0]['reward'] > 0 and eps[0]['distance_m'] > 0 and eps[0]['infer_ms'] > 0
    # the episodes start on the lane centre, heading along it: the expert stays there
    ex = rep['summary']['expert']['hard']
    assert ex['centerline_m'][0] < 0.05 and ex['wrong_lane_s'] == [0.0, 0.0]
    assert rep['parameters'] == {'lstm_ppo': 1120465}
    table = (tmp_path / 'ev' / 'table.md').read_text()
    assert '| cumulative reward [-] | hard |' in table and 'expert' in table
