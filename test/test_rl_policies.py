"""Seed 004's four PPO policies (models.rl_policies, models.train_rl): a chunk computes what
frame-by-frame steps compute (the state carried, reset where an episode begins), ONNX parity
with the state as explicit inputs/outputs, and a tiny PPO run end to end."""
from __future__ import annotations

import argparse
import json

import numpy as np
import pytest
import torch

from multicam_drive.core import e2e
from multicam_drive.models import rl_policies as R
from multicam_drive.models.runtime import PolicyRuntime


@pytest.mark.parametrize('kind', list(R.POLICY_CLASSES))
def test_chunk_equals_steps_with_state_and_reset(kind):
    torch.manual_seed(0)
    net = R.make_policy(kind).eval()
    t = 6
    obs = torch.rand(2, t, 3, 84, 84)
    init = torch.zeros(2, t, dtype=torch.bool)
    init[1, 3] = True                               # env 1 starts a new episode at step 3
    with torch.no_grad():
        mean, value, _ = net.forward_seq(obs, init, net.initial_state(2))
        state = net.initial_state(2)
        for k in range(t):
            keep = (~init[:, k]).float()
            state = tuple(s * keep.reshape(-1, *[1] * (s.dim() - 1)) for s in state)
            m, v, state = net.forward_seq(obs[:, k:k + 1], torch.zeros(2, 1, dtype=torch.bool),
                                          state)
            torch.testing.assert_close(m[:, 0], mean[:, k], atol=1e-5, rtol=1e-4)
            torch.testing.assert_close(v[:, 0], value[:, k], atol=1e-5, rtol=1e-4)
        # after the reset env 1 forgot its past: the same frames from a zero state agree
        m2, _, _ = net.forward_seq(obs[1:, 3:], torch.zeros(1, t - 3, dtype=torch.bool),
                                   net.initial_state(1))
    torch.testing.assert_close(m2[0], mean[1, 3:], atol=1e-5, rtol=1e-4)
    if kind != 'cnn':      # memory: env 0's last output depends on its earlier frames
        with torch.no_grad():
            alone, _, _ = net.forward_seq(obs[:1, 3:], torch.zeros(1, t - 3, dtype=torch.bool),
                                          net.initial_state(1))
        assert float((alone[0, -1] - mean[0, -1]).abs().max()) > 1e-6


def test_parameter_counts_lstm_matches_gtrxl():
    counts = {k: R.parameter_counts(R.make_policy(k))[0] for k in R.POLICY_CLASSES}
    assert counts['cnn'] < counts['stack'] < counts['lstm']
    assert abs(counts['lstm'] - counts['gtrxl']) / counts['gtrxl'] < 0.02


def test_onnx_export_parity_and_runtime_state(tmp_path):
    from multicam_drive.models.train_rl import export_rl

    torch.manual_seed(1)
    net = R.make_policy('gtrxl')
    path = tmp_path / 'gtrxl_ppo.onnx'
    assert export_rl(net, path) < 1e-4
    rt = PolicyRuntime(path, expected_policy='gtrxl_ppo')
    state = rt.zero_state()
    assert set(state) == {'memory', 'memory_mask'}
    rng = np.random.default_rng(0)
    x1, x2 = (e2e.rl_normalise(rng.integers(0, 256, (1, 84, 84, 3), dtype=np.uint8))
              for _ in range(2))
    out1, state = rt.run_state(x1, state)
    out2, state = rt.run_state(x2, state)
    assert out1.shape == (1, 3, 2) and np.all(out1[0, 0] == out1[0, 2])   # no command branch
    assert state['memory_mask'].sum() == 2.0
    fresh, _ = rt.run_state(x2, rt.zero_state())        # the memory of x1 changes the output
    assert float(np.abs(fresh - out2).max()) > 1e-7
    with pytest.raises(ValueError, match='memory'):
        rt.run_state(x1, {'memory': np.zeros((1, 1, 1)), 'memory_mask': state['memory_mask']})


def test_ppo_smoke_run_writes_checkpoints_curves_and_onnx(tmp_path):
    from multicam_drive.models.train_rl import add_arguments, train_rl

    p = argparse.ArgumentParser()
    add_arguments(p)
    args = p.parse_args(['--policy', 'cnn', '--steps', '64', '--out', str(tmp_path),
                         '--envs', '1', '--rollout', '64', '--epochs', '1', '--minibatch',
                         '1', '--worlds', '1', '--no-progress'])
    out = train_rl(args)
    assert out['steps'] == 64 and out['max_abs_diff'] < 1e-4
    hist = json.loads((tmp_path / 'history.json').read_text())
    assert [h['steps'] for h in hist] == [64]
    assert np.isfinite(hist[0]['loss_critic']) and 0 <= hist[0]['clip_fraction'] <= 1
    assert (tmp_path / 'curves.png').stat().st_size > 1000
    assert PolicyRuntime(tmp_path / 'cnn_ppo.onnx').spec.name == 'cnn_ppo'
    # --resume continues the step count from last.pt
    args.steps, args.resume = 128, True
    assert train_rl(args)['steps'] == 128
    assert len(json.loads((tmp_path / 'history.json').read_text())) == 2
