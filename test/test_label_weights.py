"""Training weighs each label by its source and confidence (models/label_weights.py), and
fine-tunes MapNet from the shipped ONNX file. Tiny synthetic sets at 64 x 48 (MapNet's route
maps at the shipped 50 x 50) to stay fast."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from multicam_drive.core.self_labels import SOURCE, SOURCES
from multicam_drive.models import default_weights_dir
from multicam_drive.models.data import Dataset
from multicam_drive.models.errors import DatasetError
from multicam_drive.models.label_weights import label_weights, weighted_mean
from multicam_drive.models.runtime import CommandRuntime
from multicam_drive.models.synthetic import make_synthetic_dataset
from multicam_drive.models.train import weighted_loss
from multicam_drive.tools import cli

TINY = ['--batch-size', '8', '--no-progress', '--threads', '1', '--max-steps', '1',
        '--no-curves']
W = 64


def test_weight_rule_with_numbers():
    n = 2
    src = np.array([[[SOURCE['none'], SOURCE['network'], SOURCE['driven']] + [0] * (W - 3)]
                    * 3] * n, np.uint8)
    conf = np.zeros((n, 3, W), np.float32)
    conf[..., :3] = [0.9, 0.7, 0.3]      # a confidence beside source none still counts 0
    arrays = {'label_source_bottom': src, 'label_confidence_bottom': conf,
              'label_source_steering': np.array([SOURCE['cmd_vel'], SOURCE['none']], np.uint8),
              'label_confidence_steering': np.array([0.5, 1.0], np.float32)}
    w = label_weights(arrays, n, W, SOURCES)
    assert w['bottom'][0, 0, :4].tolist() == pytest.approx([0.0, 0.7, 0.3, 0.0])
    assert w['steering'].tolist() == [0.5, 0.0]
    # kinds without label_* arrays: every label source sim, confidence 1
    assert w['command'].tolist() == [1.0, 1.0] and w['intersection'].shape == (n, 3)
    assert float(w['intersection'].min()) == 1.0
    # the code of 'none' is read from the set's own list
    renamed = label_weights(arrays, n, W, ['network', 'none', *SOURCES[2:]])
    assert renamed['steering'].tolist() == [0.5, 1.0]
    # the reduction: sum(w v) / max(sum(w), 1); numpy and torch agree
    assert weighted_mean([1.0, 2.0, 3.0], [0.0, 0.5, 1.0]) == pytest.approx(4.0 / 1.5)
    assert weighted_mean([5.0, 7.0], [0.25, 0.25]) == pytest.approx(3.0)
    assert weighted_mean([5.0, 7.0], [0.0, 0.0]) == 0.0
    v, wt = torch.tensor([1.0, 2.0, 3.0]), torch.tensor([0.0, 0.5, 1.0])
    assert float(weighted_loss(v, wt)) == pytest.approx(4.0 / 1.5)


def test_avoidance_frames_train_no_steering():
    """A close approach's or an avoidance demonstration's steering is the avoidance driver's
    turn away: it must not teach lane keeping, while its bottom pixels still count."""
    n = 4
    sim = {'close_approach': np.array([0, 1, 0, 0], np.uint8),
           'avoid_demo': np.array([0, 0, 1, 0], np.uint8)}
    w = label_weights(sim, n, W, SOURCES)
    assert w['steering'].tolist() == [1.0, 0.0, 0.0, 1.0]
    assert float(w['bottom'].min()) == 1.0 and float(w['intersection'].min()) == 1.0
    # with confidences: the flag wins over a sure label, a plain frame keeps its confidence
    conf = {**sim, 'label_source_steering': np.full(n, SOURCE['cmd_vel'], np.uint8),
            'label_confidence_steering': np.array([0.5, 1.0, 1.0, 0.25], np.float32)}
    assert label_weights(conf, n, W, SOURCES)['steering'].tolist() == [0.5, 0.0, 0.0, 0.25]
    with pytest.raises(DatasetError, match=r"shard: array 'close_approach' has shape \(3,\)"):
        label_weights({'close_approach': np.zeros(3, np.uint8)}, n, W, SOURCES)


@pytest.mark.parametrize('bad, message', [
    ({'label_source_command': np.zeros(2, np.uint8)}, 'no label_confidence_command'),
    ({'label_source_command': np.zeros(3, np.uint8),
      'label_confidence_command': np.ones(3, np.float32)}, "shape (3,), expected (2,)"),
    ({'label_source_command': np.zeros(2, np.uint8),
      'label_confidence_command': np.array([0.5, 1.5], np.float32)}, 'holds 1.5'),
    ({'label_source_command': np.array([0, len(SOURCES)], np.uint8),
      'label_confidence_command': np.ones(2, np.float32)}, f'holds code {len(SOURCES)}'),
])
def test_bad_label_arrays_name_the_shard(bad, message):
    with pytest.raises(DatasetError, match='shard_x.npz') as err:
        label_weights(bad, 2, W, SOURCES, 'shard_x.npz')
    assert message in str(err.value)


def _with_labels(src_root: Path, dst: Path, placeholder: int) -> Path:
    """A copy of the synthetic set as from-bag writes one: every odd frame's labels (and a
    third of every bottom line) source none, confidence 0, their values ``placeholder``."""
    meta = json.loads((src_root / 'meta.json').read_text())
    dst.mkdir()
    for entry in meta['shards']:
        with np.load(src_root / entry['file'], allow_pickle=False) as z:
            a = {k: z[k] for k in z.files}
        n = len(a['steering'])
        none = np.arange(n) % 2 == 1
        a['bottom'][none] = placeholder % 48
        a['bottom'][:, :, ::3] = (placeholder * 7) % 48
        a['intersection'][none] = placeholder % 2
        a['steering'][none] = 0.9 if placeholder % 2 else -0.9
        a['command'][none] = placeholder % 3
        a['route_map'][none] = placeholder % 2
        shapes = {'bottom': (n, 3, W), 'intersection': (n, 3), 'steering': (n,),
                  'command': (n,)}
        for kind, shape in shapes.items():
            src = np.full(shape, SOURCE['network'], np.uint8)
            conf = np.full(shape, 0.8, np.float32)
            src[none], conf[none] = SOURCE['none'], 0.0
            if kind == 'bottom':
                src[:, :, ::3], conf[:, :, ::3] = SOURCE['none'], 0.0
            a[f'label_source_{kind}'], a[f'label_confidence_{kind}'] = src, conf
        np.savez(dst / entry['file'], **a)
    meta['label_sources'] = list(SOURCES)
    (dst / 'meta.json').write_text(json.dumps(meta))
    return dst


def _run(data: Path, out: Path, *extra: str) -> dict:
    assert cli.main(['train', '--data', str(data), '--out', str(out), *TINY, *extra]) == 0
    return {k: torch.load(out / f'{k}.pt', weights_only=True)['state_dict']
            for k in ('perception', 'mapnet')}


def test_unlabelled_entries_teach_nothing(tmp_path):
    """Two from-bag-like sets that differ only in the values of their source-none labels
    (and of their route maps, which MapNet only reads with the command) train every stage to
    the same weights, to the bit; a set whose labels are all unlabelled is refused."""
    base = make_synthetic_dataset(tmp_path / 'sim', seeds=(1, 2, 3), frames=4, width=W,
                                  height=48)
    a = _run(_with_labels(base, tmp_path / 'a', 5), tmp_path / 'ra')
    b = _run(_with_labels(base, tmp_path / 'b', 12), tmp_path / 'rb')
    for kind in a:
        learned = [k for k in a[kind] if 'num_batches' not in k]
        assert all(torch.equal(a[kind][k], b[kind][k]) for k in learned), kind
    # the placeholders differ, so without the weights the runs would not agree
    ds_a, ds_b = Dataset(tmp_path / 'a'), Dataset(tmp_path / 'b')
    assert not np.array_equal(ds_a.shards[0].arrays['bottom'], ds_b.shards[0].arrays['bottom'])
    split = ds_a.subset(ds_a.seeds)
    assert split.weights['steering'].tolist() == pytest.approx([0.8, 0.0] * 6)
    # nothing labelled at all: one error line, no training on placeholders
    empty = tmp_path / 'empty'
    _with_labels(base, empty, 3)
    for f in empty.glob('shard_*.npz'):
        with np.load(f, allow_pickle=False) as z:
            arr = {k: z[k] for k in z.files}
        arr['label_source_bottom'][:] = SOURCE['none']
        arr['label_confidence_bottom'][:] = 0.0
        np.savez(f, **arr)
    assert cli.main(['train', '--data', str(empty), '--out', str(tmp_path / 're'), *TINY,
                     '--stages', '1']) == 2


def test_sim_set_trains_as_an_unweighted_one(tmp_path):
    """A simulator set (no label_* arrays) and the same set with every label written out as
    source sim, confidence 1, give the same losses and weights."""
    base = make_synthetic_dataset(tmp_path / 'sim', seeds=(1, 2, 3), frames=4, width=W,
                                  height=48)
    explicit = tmp_path / 'explicit'
    explicit.mkdir()
    meta = json.loads((base / 'meta.json').read_text())
    for entry in meta['shards']:
        with np.load(base / entry['file'], allow_pickle=False) as z:
            arr = {k: z[k] for k in z.files}
        for kind in ('bottom', 'intersection', 'steering', 'command'):
            arr[f'label_source_{kind}'] = np.full(arr[kind].shape, SOURCE['sim'], np.uint8)
            arr[f'label_confidence_{kind}'] = np.ones(arr[kind].shape, np.float32)
        np.savez(explicit / entry['file'], **arr)
    (explicit / 'meta.json').write_text(json.dumps({**meta, 'label_sources': list(SOURCES)}))
    a = _run(base, tmp_path / 'ra')
    b = _run(explicit, tmp_path / 'rb')
    ha = json.loads((tmp_path / 'ra' / 'history.json').read_text())['epochs']
    hb = json.loads((tmp_path / 'rb' / 'history.json').read_text())['epochs']
    assert [h['train_loss'] for h in ha] == [h['train_loss'] for h in hb]
    assert all(torch.equal(a['perception'][k], b['perception'][k]) for k in a['perception'])


def test_mapnet_init_from_the_shipped_onnx(tmp_path, capsys):
    """--init models/weights/mapnet.onnx: the loss before the first step is the shipped
    model's own (ONNX Runtime) on the validation maps; the fine-tune writes mapnet.onnx."""
    data = make_synthetic_dataset(tmp_path / 'sim', seeds=(1, 2, 3, 4, 5), frames=6, width=W,
                                  height=48)
    shipped = default_weights_dir() / 'mapnet.onnx'
    capsys.readouterr()
    assert cli.main(['train', '--data', str(data), '--out', str(tmp_path / 'ft'), *TINY,
                     '--stages', '3', '--init', str(shipped), '--json']) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary['init_mapnet']['max_abs_diff'] < 1e-5
    assert summary['lr'] == 5e-5 and summary['epochs']['3'] == 10
    ds = Dataset(data)
    val = ds.subset(summary['val_seeds'])
    probs = CommandRuntime(shipped).infer(val.labels['route_map'])
    y = val.labels['command'].astype(np.int64)
    ce = float(-np.log(probs[np.arange(len(y)), y]).mean())
    assert summary['stages']['3']['init_val_loss'] == pytest.approx(ce, abs=1e-5)
    assert summary['onnx'] == {'mapnet': str(tmp_path / 'ft' / 'mapnet.onnx')}
    assert CommandRuntime(tmp_path / 'ft' / 'mapnet.onnx').infer(val.labels['route_map']).shape \
        == (len(y), 3)
    # a perception file handed to --init twice is a usage error
    rc = cli.main(['train', '--data', str(data), '--out', str(tmp_path / 'x'), *TINY,
                   '--init', str(default_weights_dir()), '--init',
                   str(default_weights_dir() / 'perception.onnx')])
    assert rc == 2 and 'two perception files' in capsys.readouterr().err


def test_exact_labels_replace_the_self_supervised_ones():
    """from-bag --exact-labels (for comparison only): the gt values with source sim,
    confidence 1; where the bag has no exact label, source none over the kept placeholder."""
    from multicam_drive.tools.from_bag import exact_label_arrays

    arrays = {'bottom': np.full((2, 3, 4), 50, np.int16),
              'intersection': np.zeros((2, 3), np.uint8),
              'steering': np.array([0.1, 0.2], np.float32), 'command': np.ones(2, np.int8),
              'turn_ahead': np.array([0, 1], np.uint8)}
    bottom = np.full((2, 3, 4), 70.4)
    bottom[1, 2] = -1
    exact = {'bottom': bottom, 'intersection': np.array([[1, -1, 0], [0, -1, 1]]),
             'steering': np.array([-0.3, np.nan]), 'command': np.array([0, -1])}
    out = exact_label_arrays(arrays, exact)
    S = SOURCE
    assert out['bottom'][0, 0].tolist() == [70] * 4 and out['bottom'][1, 2].tolist() == [50] * 4
    assert out['bottom'].dtype == np.int16
    assert out['label_source_bottom'][1, 2].tolist() == [S['none']] * 4
    assert out['label_confidence_bottom'][0].min() == 1.0
    assert out['intersection'].tolist() == [[1, 0, 0], [0, 0, 1]]
    assert out['label_source_intersection'][:, 1].tolist() == [S['none']] * 2
    assert out['steering'].tolist() == pytest.approx([-0.3, 0.2])
    assert out['label_confidence_steering'].tolist() == [1.0, 0.0]
    assert out['command'].tolist() == [0, 1] and out['turn_ahead'].tolist() == [0, 1]
    with pytest.raises(ValueError, match='no exact command'):
        exact_label_arrays(arrays, {k: v for k, v in exact.items() if k != 'command'})
