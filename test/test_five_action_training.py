"""Training the five-action classifier: `train-e2e --init perception.onnx` starts its encoder
as the shipped perception network's (BatchNorms rebuilt by models.onnx_import), so the
transfer-learning study can start from the shipped weights; `--balance-classes` weighs the
rare actions up."""
from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from test_models_export import _perturb_bn

from multicam_drive.models.baselines import FREEZE_LAYERS
from multicam_drive.models.checkpoint import save_checkpoint
from multicam_drive.models.networks import PerceptionNet
from multicam_drive.models.registry import load_model
from multicam_drive.models.synthetic import make_synthetic_dataset
from multicam_drive.models.train_e2e import balanced_class_weight, e2e_loss
from multicam_drive.tools import cli

pytestmark = pytest.mark.timeout(120)


def test_five_action_encoder_from_a_perception_onnx(tmp_path, capsys):
    torch.manual_seed(7)
    perception = PerceptionNet(160, 128).eval()
    _perturb_bn(perception, torch.Generator().manual_seed(7))
    ckpts = tmp_path / 'ckpt'
    ckpts.mkdir()
    save_checkpoint(ckpts / 'perception.pt', {'kind': 'perception',
                                              'config': perception.config(),
                                              'state_dict': perception.state_dict()})
    assert cli.main(['export', '--checkpoints', str(ckpts), '--out', str(tmp_path / 'onnx'),
                     '--only', 'perception']) == 0
    onnx_path = tmp_path / 'onnx' / 'perception.onnx'
    data = make_synthetic_dataset(tmp_path / 'data', seeds=(1, 2, 3, 4, 5), frames=6)
    out = tmp_path / 'run'
    rc = cli.main(['train-e2e', '--policy', 'five_action', '--data', str(data), '--out',
                   str(out), '--images', '16', '--batch', '8', '--init', str(onnx_path),
                   '--freeze', 'most', '--no-export', '--no-progress', '--json'])
    assert rc == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary['train_frames'] > 0
    assert sum(summary['train_actions'].values()) == summary['train_frames']
    net, _ = load_model(out / 'five_action.pt', 'e2e')
    net.eval()
    x = torch.rand(2, 3, 128, 160) * 2 - 1
    n = FREEZE_LAYERS['most']
    with torch.no_grad():
        got = net.encoder.features[:n](x)
        want = perception.encoder.features[:n](x)
    # the frozen layers compute what the exported network's encoder computes
    torch.testing.assert_close(got, want, atol=1e-4, rtol=1e-4)
    # and a fresh classifier does not (the check can fail)
    fresh = type(net)(freeze='most').eval()
    with torch.no_grad():
        assert (fresh.encoder.features[:n](x) - want).abs().max() > 1e-2


def test_balanced_class_weight_pools_mirror_pairs():
    # forward 600, forward_left 150, forward_right 250, rotate_left 10, rotate_right 0
    target = np.repeat(np.arange(5), [600, 150, 250, 10, 0])
    w = balanced_class_weight(target)
    n = np.array([600, 200, 200, 5, 5], dtype=float)     # the mirror pools left and right
    np.testing.assert_allclose(w, np.minimum(np.sqrt(n.sum() / (5 * n)), 10.0), rtol=1e-6)
    assert w[1] == w[2] and w[3] == w[4] and w[0] < w[1] < w[3]
    assert balanced_class_weight(np.zeros(1000, np.int64)).max() == 10.0   # capped
    # the weights reach the loss: a wrong rotate costs more than a wrong forward
    logits = torch.zeros(2, 3, 5)
    cmd = torch.tensor([1, 1])
    cw = torch.from_numpy(w)
    plain = e2e_loss('five_action', logits, torch.tensor([0, 3]), cmd)
    weighted = e2e_loss('five_action', logits, torch.tensor([0, 3]), cmd, class_weight=cw)
    assert torch.isclose(plain, weighted)          # uniform logits: the same mean
    one = torch.tensor([[[0, 0, 0, 0, 0]] * 3, [[5, 0, 0, 0, 0]] * 3], dtype=torch.float32)
    lw = e2e_loss('five_action', one, torch.tensor([0, 3]), cmd, class_weight=cw)
    lp = e2e_loss('five_action', one, torch.tensor([0, 3]), cmd)
    assert lw > lp                                 # the missed rotate weighs more
