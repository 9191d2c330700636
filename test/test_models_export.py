"""`multicam-drive export`, the ONNX Runtime wrappers and `multicam-drive evaluate-offline`."""
from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from multicam_drive.models.checkpoint import save_checkpoint
from multicam_drive.models.data import Dataset
from multicam_drive.models.networks import MapNet, MapNetExport, PerceptionExport, PerceptionNet
from multicam_drive.models.runtime import CommandRuntime, ModelFileError, PerceptionRuntime
from multicam_drive.models.synthetic import make_synthetic_dataset
from multicam_drive.tools import cli


def _perturb_bn(net: torch.nn.Module, gen: torch.Generator) -> None:
    """Non-trivial BatchNorm statistics, so export must fold them correctly."""
    for m in net.modules():
        if isinstance(m, torch.nn.BatchNorm2d):
            m.running_mean.copy_(0.1 * torch.randn(m.running_mean.shape, generator=gen))
            m.running_var.copy_(0.5 + torch.rand(m.running_var.shape, generator=gen))


def _checkpoints(folder: Path, width: int, height: int, train_seeds=(1, 2, 4, 5)) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    gen = torch.Generator().manual_seed(width)
    torch.manual_seed(width)
    net, mapnet = PerceptionNet(width, height), MapNet(50)
    _perturb_bn(net, gen)
    _perturb_bn(mapnet, gen)
    for kind, n in (('perception', net), ('mapnet', mapnet)):
        save_checkpoint(folder / f'{kind}.pt', {'kind': kind, 'config': n.config(),
                                                'state_dict': n.state_dict(),
                                                'train_seeds': list(train_seeds)})
    return folder


@pytest.fixture(scope='module')
def exported(tmp_path_factory) -> tuple[Path, Path]:
    base = tmp_path_factory.mktemp('export')
    ck = _checkpoints(base / 'ck', 160, 128)
    assert cli.main(['export', '--checkpoints', str(ck), '--out', str(base / 'onnx')]) == 0
    return ck, base / 'onnx'


@pytest.fixture(scope='module')
def data160(tmp_path_factory) -> Path:
    return make_synthetic_dataset(tmp_path_factory.mktemp('d160'), seeds=(1, 2, 3, 4, 5),
                                  frames=3)


def _torch_perception(ck: Path) -> PerceptionExport:
    ckpt = torch.load(ck / 'perception.pt', weights_only=True)
    net = PerceptionNet(ckpt['config']['width'], ckpt['config']['height'])
    net.load_state_dict(ckpt['state_dict'])
    return PerceptionExport(net).eval()


@pytest.mark.parametrize('batch', [1, 3])
def test_onnx_perception_equals_torch(exported, data160, batch):
    ck, onnx_dir = exported
    rt = PerceptionRuntime(onnx_dir / 'perception.onnx')
    assert (rt.width, rt.height) == (160, 128)
    assert rt.metadata['train_seeds'] == [1, 2, 4, 5]
    split = Dataset(data160).subset([3])
    images = split.images(np.zeros(batch, int), np.arange(batch) % 3)
    out = rt.infer(images)
    with torch.no_grad():
        ref = [t.numpy() for t in _torch_perception(ck)(torch.from_numpy(images))]
    got = [out.bottom_rows, out.bottom_confidence, out.steering, out.p_intersection]
    for name, r, g in zip(('bottom_rows', 'bottom_confidence', 'steering', 'p_intersection'),
                          ref, got):
        assert g.dtype == np.float32 and g.shape == r.shape, name
        np.testing.assert_allclose(g, r, atol=1e-4, rtol=0, err_msg=name)
    assert out.bottom_rows.shape == (batch, 160)
    assert np.all((out.steering >= -1) & (out.steering <= 1))
    assert np.all((out.p_intersection >= 0) & (out.p_intersection <= 1))


def test_onnx_mapnet_equals_torch(exported, data160):
    ck, onnx_dir = exported
    rt = CommandRuntime(onnx_dir / 'mapnet.onnx')
    maps = Dataset(data160).subset([1, 2]).labels['route_map']
    probs = rt.infer(maps)
    ckpt = torch.load(ck / 'mapnet.pt', weights_only=True)
    net = MapNet(50)
    net.load_state_dict(ckpt['state_dict'])
    with torch.no_grad():
        ref = MapNetExport(net.eval())(torch.from_numpy(maps)).numpy()
    assert probs.shape == (len(maps), 3) and probs.dtype == np.float32
    np.testing.assert_allclose(probs, ref, atol=1e-4, rtol=0)
    np.testing.assert_allclose(probs.sum(1), 1.0, atol=1e-5)


def test_other_input_size_exports(tmp_path):
    ck = _checkpoints(tmp_path / 'ck', 224, 192)
    assert cli.main(['export', '--checkpoints', str(ck), '--out', str(tmp_path),
                     '--only', 'perception']) == 0
    rt = PerceptionRuntime(tmp_path / 'perception.onnx')
    assert (rt.width, rt.height) == (224, 192)
    images = np.random.default_rng(0).integers(0, 256, (2, 192, 224, 3), dtype=np.uint8)
    out = rt.infer(images)
    with torch.no_grad():
        ref = _torch_perception(ck)(torch.from_numpy(images))
    assert out.bottom_rows.shape == (2, 224)
    np.testing.assert_allclose(out.bottom_confidence, ref[1].numpy(), atol=1e-4, rtol=0)
    with pytest.raises(ValueError, match=r'expected uint8 \(N, 192, 224, 3\)'):
        rt.infer(images[:, :128, :160])


def test_bad_onnx_files_raise_model_file_error(exported, tmp_path):
    _, onnx_dir = exported
    with pytest.raises(ModelFileError, match='nothere.onnx: no such file'):
        PerceptionRuntime(tmp_path / 'nothere.onnx')
    corrupt = tmp_path / 'corrupt.onnx'
    corrupt.write_bytes(b'\x08\x07garbage' * 50)
    with pytest.raises(ModelFileError, match='corrupt.onnx: not a loadable ONNX model'):
        PerceptionRuntime(corrupt)
    with pytest.raises(ModelFileError, match=r"mapnet.onnx: inputs/outputs do not match: "
                                             r"expected input 'images'"):
        PerceptionRuntime(onnx_dir / 'mapnet.onnx')
    with pytest.raises(ModelFileError, match=r"perception.onnx: .*expected input 'route_map'"):
        CommandRuntime(onnx_dir / 'perception.onnx')


def test_bad_checkpoints_exit_cleanly(tmp_path, capsys):
    ck = _checkpoints(tmp_path / 'ck', 160, 128)
    # mismatched: a 160x128 state dict under a 224x192 config
    bad = torch.load(ck / 'perception.pt', weights_only=True)
    bad['config'] = {'arch': 'PerceptionNet', 'width': 224, 'height': 192}
    torch.save(bad, ck / 'perception.pt')
    rc = cli.main(['export', '--checkpoints', str(ck), '--out', str(tmp_path / 'o')])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1
    assert 'perception.pt: weights do not match PerceptionNet(width=224, height=192)' in err[0]
    assert 'size mismatch' in err[0]
    (ck / 'perception.pt').write_bytes(b'not a zip file at all')
    rc = cli.main(['export', '--checkpoints', str(ck), '--out', str(tmp_path / 'o')])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and 'perception.pt: not a readable torch checkpoint' in err[0]
    shutil.copy(ck / 'mapnet.pt', ck / 'perception.pt')
    rc = cli.main(['export', '--checkpoints', str(ck), '--out', str(tmp_path / 'o')])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and "holds a 'mapnet' model, expected 'perception'" in err[0]


def test_evaluate_offline_report(exported, data160, capsys):
    ck, onnx_dir = exported
    rc = cli.main(['evaluate-offline', '--data', str(data160), '--weights', str(onnx_dir),
                   '--checkpoints', str(ck), '--fps-seconds', '0.05', '--no-progress',
                   '--threads', '1', '--json'])
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    report = json.loads(captured.out)
    for key in ('steering_rmse', 'intersection_accuracy', 'command_accuracy',
                'bottom_pixel_mae_px', 'fps_torch', 'fps_onnxruntime', 'intersection_f1',
                'command_confusion', 'fps_torch_triple', 'fps_onnxruntime_triple'):
        assert key in report and report[key] is not None, key
    assert report['seeds'] == [3] and report['frames'] == 3  # seeds 1, 2, 4, 5 were trained on
    assert report['excluded_train_seeds'] == [1, 2, 4, 5]
    assert 0 <= report['intersection_accuracy'] <= 1 and 0 <= report['command_accuracy'] <= 1
    assert 0 <= report['bottom_pixel_mae_px'] <= 127 and 0 <= report['steering_rmse'] <= 2
    assert sum(map(sum, report['command_confusion']['rows_true_cols_pred'])) == 3
    rot = report['command_accuracy_heading_offset']
    assert set(rot) == {'+10', '-10', '+20', '-20'} and all(0 <= v <= 1 for v in rot.values())
    assert all(math.isfinite(report[k]) and report[k] > 0 for k in ('fps_torch',
                                                                     'fps_onnxruntime'))
    # the reported MAE is the runtime's own error on those frames (the runtime it names)
    split = Dataset(data160).subset([3])
    rt = PerceptionRuntime(onnx_dir / 'perception.onnx', runtime=report['runtime'])
    rows = rt.infer(split.images(np.repeat(np.arange(3), 3), np.tile(np.arange(3), 3)))
    mae = np.abs(rows.bottom_rows.reshape(3, 3, 160) - split.labels['bottom']).mean()
    assert report['bottom_pixel_mae_px'] == pytest.approx(float(mae), abs=1e-4)


def test_evaluate_offline_refuses_trained_seeds(exported, tmp_path, capsys):
    _, onnx_dir = exported
    data = make_synthetic_dataset(tmp_path / 'd', seeds=(1, 2), frames=2)
    rc = cli.main(['evaluate-offline', '--data', str(data), '--weights', str(onnx_dir),
                   '--json'])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and 'was used in training' in err[0]


class _MeanColumnCommand:
    """A stand-in MapNet: turn_left / go_forward / turn_right by the mean column of the route
    pixels ahead of the vehicle (rows above 35): < 22, 22-27, > 27."""

    def infer(self, maps: np.ndarray) -> np.ndarray:
        out = np.zeros((len(maps), 3), np.float32)
        for i, m in enumerate(maps):
            c = np.nonzero(m[:35])[1].mean()
            out[i, 0 if c < 22 else 2 if c > 27 else 1] = 1.0
        return out


def test_heading_offset_accuracy_rotates_about_the_vehicle():
    """A straight route ahead (label go_forward) stays ahead at 5 deg off; at 20 deg its far
    end swings 12 px sideways, so the stand-in reads a turn on both signs."""
    from multicam_drive.models.evaluate_offline import heading_offset_accuracy

    maps = np.zeros((4, 50, 50), np.uint8)
    maps[:, 0:50, 24:26] = 1
    acc = heading_offset_accuracy(_MeanColumnCommand(), maps, np.ones(4, np.int64), 35.0,
                                  [5.0, 20.0])
    assert acc == {'+5': 1.0, '-5': 1.0, '+20': 0.0, '-20': 0.0}
    assert heading_offset_accuracy(_MeanColumnCommand(), maps, np.ones(4, np.int64), 35.0,
                                   []) == {}


def test_onnx_import_rebuilds_a_trainable_network(exported, data160):
    """--init perception.onnx: the folded encoder BatchNorms are rebuilt from a calibration
    batch, so the rebuilt net computes what the ONNX file computes in eval mode, and in
    train mode on that batch (batch statistics = the rebuilt running statistics)."""
    from multicam_drive.models.onnx_import import perception_from_onnx

    ck, onnx_dir = exported
    split = Dataset(data160).subset([1, 2, 3])
    n = len(split)
    images = split.images(np.arange(n), np.arange(n) % 3)
    net, report = perception_from_onnx(onnx_dir / 'perception.onnx', images)
    assert report['config'] == {'arch': 'PerceptionNet', 'width': 160, 'height': 128}
    assert report['calibration_images'] == n
    assert report['max_abs_diff'] < 1e-4 and report['bottom_rows_equal'] == 1.0
    orig = _torch_perception(ck).net
    state, ref = net.state_dict(), orig.state_dict()
    heads = [k for k in ref if not k.startswith('encoder.')]
    assert all(torch.equal(state[k], ref[k]) for k in heads)
    x = torch.from_numpy(images)
    from multicam_drive.models.networks import normalize_images

    with torch.no_grad():
        want = orig.encoder(normalize_images(x))
        got_eval = net.eval().encoder(normalize_images(x))
        got_train = net.train().encoder(normalize_images(x))
    np.testing.assert_allclose(got_eval.numpy(), want.numpy(), atol=1e-4, rtol=0)
    np.testing.assert_allclose(got_train.numpy(), want.numpy(), atol=1e-3, rtol=0)
    with pytest.raises(ModelFileError, match="kind 'mapnet', expected 'perception'"):
        perception_from_onnx(onnx_dir / 'mapnet.onnx', images)
