"""The e2e baseline networks, their ONNX export, PolicyRuntime, `train-e2e` and
`evaluate-offline --policy` (tiny synthetic data, a few steps)."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from test_models_export import _perturb_bn

# the supervised networks (models.baselines); the PPO lane policies: test_rl_policies.py
from multicam_drive.core.e2e import SPECS, preprocess
from multicam_drive.core.e2e import SUPERVISED_POLICIES as POLICIES
from multicam_drive.models.baselines import FREEZE_LAYERS, build_policy
from multicam_drive.models.checkpoint import save_checkpoint
from multicam_drive.models.export import export_policy
from multicam_drive.models.networks import PerceptionNet
from multicam_drive.models.registry import load_model
from multicam_drive.models.runtime import ModelFileError, PolicyRuntime
from multicam_drive.models.synthetic import make_synthetic_dataset
from multicam_drive.models.train_e2e import collision_pos_weight, e2e_loss
from multicam_drive.tools import cli

pytestmark = pytest.mark.timeout(120)


@pytest.fixture(scope='module')
def data(tmp_path_factory) -> Path:
    return make_synthetic_dataset(tmp_path_factory.mktemp('e2e_data'), seeds=(1, 2, 3, 4, 5),
                                  frames=6, stereo=True)


@pytest.mark.parametrize('name', POLICIES)
def test_network_shapes(name):
    torch.manual_seed(0)
    net = build_policy(name).eval()
    x = torch.rand(2, *SPECS[name].input_shape)
    out = net(x)
    assert out.shape == (2, 3, SPECS[name].k)
    # one sample's output does not depend on the other samples of the batch (eval mode)
    torch.testing.assert_close(net(x[1:])[0], out[1], atol=1e-5, rtol=0)
    assert net.config() == {'arch': 'E2E', 'policy': name, **(
        {'freeze': 'none'} if name == 'five_action' else {})}


def test_published_layer_counts():
    pilot = build_policy('pilotnet')
    convs = [m for m in pilot.modules() if isinstance(m, torch.nn.Conv2d)]
    fcs = [m for m in pilot.modules() if isinstance(m, torch.nn.Linear)]
    assert [c.out_channels for c in convs] == [24, 36, 48, 64, 64]
    assert [f.out_features for f in fcs] == [100, 50, 10, 3]
    dronet = build_policy('dronet')
    assert dronet.stem[0].out_channels == 32
    dave = build_policy('dave')
    assert sum(p.numel() for p in dave.parameters()) < 100_000


@pytest.mark.parametrize('name', POLICIES)
def test_onnx_equals_torch(tmp_path, name):
    torch.manual_seed(1)
    net = build_policy(name)
    _perturb_bn(net, torch.Generator().manual_seed(2))
    path = tmp_path / f'e2e_{name}.onnx'
    diff = export_policy(net.eval(), path)
    assert diff < 1e-4
    rt = PolicyRuntime(path)
    assert (rt.policy, rt.k) == (name, SPECS[name].k)
    assert rt.metadata['cameras'] == list(SPECS[name].cameras)
    assert rt.metadata['input_shape'] == list(SPECS[name].input_shape)
    rng = np.random.default_rng(3)
    frames = rng.integers(0, 256, (3, len(SPECS[name].cameras), 128, 160, 3), dtype=np.uint8)
    x = np.concatenate([preprocess(name, list(f)) for f in frames])
    with torch.no_grad():
        ref = net(torch.from_numpy(x)).numpy()
    got = rt.run_batch(x)
    assert got.shape == (3, 3, SPECS[name].k)
    np.testing.assert_allclose(got, ref, atol=1e-4, rtol=0)
    np.testing.assert_allclose(rt.run(x[1]), ref[1], atol=1e-4, rtol=0)
    np.testing.assert_allclose(rt.run(x[2:3]), ref[2], atol=1e-4, rtol=0)
    with pytest.raises(ValueError):
        rt.run(x)                                   # three frames are not one


def test_runtime_rejects_bad_files(tmp_path):
    bad = tmp_path / 'e2e_pilotnet.onnx'
    bad.write_bytes(b'not an onnx file at all')
    with pytest.raises(ModelFileError, match='not a loadable ONNX model'):
        PolicyRuntime(bad)
    with pytest.raises(ModelFileError, match='no such file'):
        PolicyRuntime(tmp_path / 'missing.onnx')
    torch.manual_seed(0)
    good = tmp_path / 'e2e_dave.onnx'
    export_policy(build_policy('dave'), good)
    with pytest.raises(ModelFileError, match="holds policy 'dave', expected 'dronet'"):
        PolicyRuntime(good, expected_policy='dronet')


def test_runtime_rejects_perception_model(tmp_path):
    from helpers.models_fixture import export_random_models

    models = export_random_models(tmp_path)
    with pytest.raises(ModelFileError, match='metadata policy'):
        PolicyRuntime(models.perception)


def test_loss_only_on_the_command_branch():
    out = torch.zeros(2, 3, 2, requires_grad=True)
    target = torch.tensor([[0.5, 1.0], [-0.5, 0.0]])
    loss = e2e_loss('dronet', out, target, torch.tensor([0, 2]))
    loss.backward()
    g = out.grad.abs().sum(dim=2)
    assert g[0, 0] > 0 and g[1, 2] > 0
    assert g[0, 1] == g[0, 2] == g[1, 0] == g[1, 1] == 0
    # MSE(0, 0.5) and BCE(logit 0, y) = log 2 on each sample
    assert float(loss.detach()) == pytest.approx(0.25 + np.log(2), rel=1e-6)
    weighted = e2e_loss('dronet', out.detach(), target, torch.tensor([0, 2]), pos_weight=4.0)
    # sample 0 is a positive: BCE 4 log 2; sample 1 log 2
    assert float(weighted) == pytest.approx(0.25 + 2.5 * np.log(2), rel=1e-6)
    assert collision_pos_weight(np.array([[0.0, 1.0]] + [[0.0, 0.0]] * 3)) == 3.0
    assert collision_pos_weight(np.array([[0.0, 1.0]] + [[0.0, 0.0]] * 99)) == 20.0
    logits = torch.zeros(1, 3, 5)
    logits[0, 1, 3] = 10.0                          # confident rotate_left on go_forward
    assert float(e2e_loss('five_action', logits, torch.tensor([3]), torch.tensor([1]))) < 1e-3
    assert float(e2e_loss('five_action', logits, torch.tensor([3]), torch.tensor([0]))) > 1.5


def test_five_action_init_and_freeze(tmp_path):
    torch.manual_seed(5)
    perception = PerceptionNet(160, 128)
    ck = tmp_path / 'perception.pt'
    save_checkpoint(ck, {'kind': 'perception', 'config': perception.config(),
                         'state_dict': perception.state_dict()})
    net = build_policy('five_action', freeze='most')
    net.init_encoder_from(ck)
    for a, b in zip(net.encoder.state_dict().values(), perception.encoder.state_dict().values()):
        torch.testing.assert_close(a, b)
    frozen = {k: v.clone() for k, v in net.encoder.state_dict().items()}
    head = {k: v.clone() for k, v in net.head.state_dict().items()}
    opt = torch.optim.Adam([p for p in net.parameters() if p.requires_grad], lr=1e-2)
    net.train()
    loss = e2e_loss('five_action', net(torch.rand(4, 3, 128, 160)), torch.tensor([0, 1, 2, 3]),
                    torch.tensor([0, 1, 2, 1]))
    loss.backward()
    opt.step()
    for k, v in net.encoder.state_dict().items():   # weights and BN statistics unchanged
        torch.testing.assert_close(v, frozen[k])
    assert any(not torch.equal(v, head[k]) for k, v in net.head.state_dict().items())
    some = build_policy('five_action', freeze='some')
    trainable = [i for i, m in enumerate(some.encoder.features)
                 if all(p.requires_grad for p in m.parameters())]
    assert trainable == list(range(FREEZE_LAYERS['some'], len(some.encoder.features)))
    with pytest.raises(ModelFileError, match="holds a 'e2e' model"):
        save_checkpoint(tmp_path / 'x.pt', {'kind': 'e2e', 'config': net.config(),
                                            'state_dict': net.state_dict()})
        build_policy('five_action').init_encoder_from(tmp_path / 'x.pt')


@pytest.mark.parametrize('name', POLICIES)
def test_train_e2e_smoke(data, tmp_path, name, capsys):
    out = tmp_path / name
    rc = cli.main(['train-e2e', '--policy', name, '--data', str(data), '--out', str(out),
                   '--images', '32', '--batch', '16', '--no-progress', '--json'])
    assert rc == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary['steps'] == 2 and summary['samples'] == 32
    assert summary['val_seeds'] and set(summary['val_seeds']).isdisjoint(summary['train_seeds'])
    assert summary['onnx_max_abs_diff'] < 1e-4
    for f in (f'{name}.pt', 'history.json', 'curves.png', f'e2e_{name}.onnx', 'summary.json'):
        assert (out / f).is_file(), f
    hist = json.loads((out / 'history.json').read_text())['epochs']
    assert hist[-1]['step'] == 2 and np.isfinite(hist[-1]['train_loss'])
    assert np.isfinite(hist[-1]['val_loss'])
    net, ckpt = load_model(out / f'{name}.pt', 'e2e')
    assert ckpt['policy'] == name and net.policy == name
    rt = PolicyRuntime(out / f'e2e_{name}.onnx', expected_policy=name)
    assert rt.metadata['train_seeds'] == summary['train_seeds']
    rc = cli.main(['evaluate-offline', '--policy', name, '--data', str(data),
                   '--model', str(out / f'e2e_{name}.onnx'), '--fps-seconds', '0.05',
                   '--no-progress'])
    assert rc == 0
    report = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert report['seeds'] == summary['val_seeds'] and report['frames'] == 6
    key = 'accuracy' if name == 'five_action' else 'steering_rmse'
    assert 0 <= report[key] <= (1 if name == 'five_action' else 2)
    if name == 'five_action':
        conf = np.array(report['confusion']['rows_true_cols_pred'])
        assert conf.shape == (5, 5) and conf.sum() == 6
        assert report['accuracy'] == pytest.approx(np.trace(conf) / 6)
    if name == 'dronet':
        assert 0 <= report['collision_accuracy'] <= 1


def test_train_e2e_errors(tmp_path, capsys):
    plain = make_synthetic_dataset(tmp_path / 'plain', seeds=(1, 2), frames=2)
    rc = cli.main(['train-e2e', '--policy', 'dave', '--data', str(plain),
                   '--out', str(tmp_path / 'o'), '--images', '2'])
    assert rc == 2
    assert "'stereo' missing" in capsys.readouterr().err
    rc = cli.main(['train-e2e', '--policy', 'pilotnet', '--data', str(plain),
                   '--out', str(tmp_path / 'o'), '--freeze', 'most'])
    assert rc == 2
    assert 'five_action only' in capsys.readouterr().err
