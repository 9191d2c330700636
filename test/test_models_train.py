"""`multicam-drive train`: a few steps of every stage, resume, repeatability, torchrun, and
clean errors for bad checkpoints. Tiny synthetic data at 64 x 48 to stay fast."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from multicam_drive.models.synthetic import make_synthetic_dataset
from multicam_drive.models.train import best_threshold
from multicam_drive.tools import cli

BIN = Path(sys.executable).parent
TINY = ['--batch-size', '8', '--no-progress', '--threads', '1']


@pytest.fixture(scope='module')
def tiny_data(tmp_path_factory) -> Path:
    return make_synthetic_dataset(tmp_path_factory.mktemp('data'), seeds=(1, 2, 3, 4, 5),
                                  frames=4, width=64, height=48)


def _train(data, out, *extra) -> int:
    return cli.main(['train', '--data', str(data), '--out', str(out), *TINY, *extra])


def test_every_stage_smoke(tiny_data, tmp_path, capsys):
    out = tmp_path / 'run'
    rc = _train(tiny_data, out, '--max-steps', '2', '--json')
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    summary = json.loads(captured.out.strip().splitlines()[-1])
    assert set(summary['stages']) == {'1', '2', '3'}
    assert all(summary['stages'][s]['steps'] == 2 for s in '123')
    assert summary['stage1_images_per_s'] > 0
    assert len(summary['val_seeds']) == 1 and len(summary['train_seeds']) == 4
    for name in ('stage1.pt', 'stage2.pt', 'stage3.pt', 'perception.pt', 'mapnet.pt',
                 'curves.png', 'history.json'):
        assert (out / name).is_file(), name
    s1 = torch.load(out / 'stage1.pt', weights_only=True)
    s2 = torch.load(out / 'stage2.pt', weights_only=True)
    final = torch.load(out / 'perception.pt', weights_only=True)
    assert final['config'] == {'arch': 'PerceptionNet', 'width': 64, 'height': 48}
    enc = [k for k in s1['state_dict'] if k.startswith('encoder.')]
    heads = [k for k in s1['state_dict'] if k.startswith(('steering.', 'intersection.'))]
    # stage 2 froze the encoder (weights and BN statistics) and trained the heads
    assert all(torch.equal(s1['state_dict'][k], s2['state_dict'][k]) for k in enc)
    calibrated = [k for k in heads if k != 'intersection.fc.bias']
    assert all(torch.equal(final['state_dict'][k], s2['state_dict'][k]) for k in enc + calibrated)
    # ... except the intersection bias, shifted by the threshold calibrated on validation
    shift = final['metrics']['val_intersection_logit_shift']
    assert torch.allclose(final['state_dict']['intersection.fc.bias'],
                          s2['state_dict']['intersection.fc.bias'] - shift)
    assert final['metrics']['val_intersection_accuracy_calibrated'] >= \
        final['metrics']['val_intersection_accuracy_uncalibrated']
    assert any(not torch.equal(s1['state_dict'][k], s2['state_dict'][k]) for k in heads)
    hist = json.loads((out / 'history.json').read_text())['epochs']
    assert [h['stage'] for h in hist] == [1, 2, 3]
    assert 0 <= hist[0]['val_bottom_mae_px'] <= 47
    assert 0 <= hist[1]['val_intersection_accuracy'] <= 1
    assert 0 <= hist[2]['val_command_accuracy'] <= 1
    assert 'train: rank 0/1 stage 1: 2 steps' in captured.err
    # the same folder exports and evaluates on the one seed training never saw
    assert cli.main(['export', '--checkpoints', str(out), '--out', str(out / 'onnx')]) == 0
    capsys.readouterr()
    # fp32 ONNX Runtime: the same arithmetic as training's torch validation (bf16, the
    # default where the CPU has it, flips near-tied rows of a barely trained network)
    assert cli.main(['evaluate-offline', '--data', str(tiny_data), '--weights',
                     str(out / 'onnx'), '--checkpoints', str(out), '--fps-seconds', '0.05',
                     '--threads', '1', '--no-progress', '--json',
                     '--runtime', 'onnxruntime']) == 0
    report = json.loads(capsys.readouterr().out)
    assert report['seeds'] == summary['val_seeds'] and report['frames'] == 4
    assert report['excluded_train_seeds'] == summary['train_seeds']
    assert report['bottom_pixel_mae_px'] == pytest.approx(hist[0]['val_bottom_mae_px'],
                                                          abs=1e-3)


def test_best_threshold_on_hand_made_logits():
    # positives at logits 2 and 3, negatives at -2, -1, 0.5, 1: the raw threshold 0 gets
    # 4 of 6 right, any threshold in (1, 2) all six; the midpoint 1.5 is chosen
    z = np.array([-2.0, -1.0, 0.5, 1.0, 2.0, 3.0])
    y = np.array([0, 0, 0, 0, 1, 1], bool)
    assert best_threshold(z, y) == (1.5, pytest.approx(4 / 6), 1.0)
    # already perfect at 0: no shift
    assert best_threshold(np.array([-1.0, 1.0]), np.array([False, True])) == (0.0, 1.0, 1.0)
    # all positive but every logit negative: the threshold moves below the lowest logit
    t, acc0, acc = best_threshold(np.array([-3.0, -2.0]), np.array([True, True]))
    assert (t < -3.0, acc0, acc) == (True, 0.0, 1.0)
    # a tie goes to the threshold nearest 0: -2 and 3 both get 2 of 3 right
    t, acc0, acc = best_threshold(np.array([-3.0, -1.0, 2.0]), np.array([False, True, False]))
    assert (t, acc0, acc) == (-2.0, pytest.approx(1 / 3), pytest.approx(2 / 3))
    assert best_threshold(np.array([]), np.array([], bool)) == (0.0, 0.0, 0.0)


def test_bad_stages_option(tiny_data, tmp_path, capsys):
    assert _train(tiny_data, tmp_path, '--stages', '1,4') == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["multicam-drive train: error: --stages '1,4': expected a comma list of 1, 2, 3"]


def test_resume_continues_the_same_run(tiny_data, tmp_path):
    straight, resumed = tmp_path / 'a', tmp_path / 'b'
    common = ['--stages', '1', '--seed', '3']
    assert _train(tiny_data, straight, *common, '--epochs-1', '2') == 0
    assert _train(tiny_data, resumed, *common, '--epochs-1', '1') == 0
    first = torch.load(resumed / 'stage1.pt', weights_only=True)
    assert first['epoch'] == 1 and first['done']
    assert _train(tiny_data, resumed, *common, '--epochs-1', '2', '--resume') == 0
    a = torch.load(straight / 'stage1.pt', weights_only=True)
    b = torch.load(resumed / 'stage1.pt', weights_only=True)
    assert a['epoch'] == b['epoch'] == 2 and a['step'] == b['step'] == 2 * first['step']
    for k, v in a['state_dict'].items():
        assert torch.equal(v, b['state_dict'][k]), k
    assert not torch.equal(first['state_dict']['bottom.duc.weight'],
                           b['state_dict']['bottom.duc.weight'])
    hist = json.loads((resumed / 'history.json').read_text())['epochs']
    assert [h['epoch'] for h in hist] == [1, 2]


def test_stage2_without_stage1_weights_fails_cleanly(tiny_data, tmp_path, capsys):
    rc = _train(tiny_data, tmp_path / 'empty', '--stages', '2', '--max-steps', '1')
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1
    assert 'stage1.pt: no such file' in err[0] and 'run --stages 1 first' in err[0]


def test_corrupt_resume_checkpoint_fails_cleanly(tiny_data, tmp_path, capsys):
    out = tmp_path / 'run'
    out.mkdir()
    (out / 'stage3.pt').write_bytes(b'PK\x03\x04 this is not a checkpoint')
    rc = _train(tiny_data, out, '--stages', '3', '--resume')
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and 'Traceback' not in err[0]
    assert 'stage3.pt: not a readable torch checkpoint' in err[0]


@pytest.mark.slow
def test_torchrun_two_ranks(tiny_data, tmp_path):
    out = tmp_path / 'ddp'
    env = {**os.environ, 'OMP_NUM_THREADS': '1'}
    proc = subprocess.run(
        [str(BIN / 'torchrun'), '--standalone', '--nproc_per_node', '2', '-m',
         'multicam_drive.tools.cli', 'train', '--data', str(tiny_data), '--out', str(out),
         '--max-steps', '2', *TINY], capture_output=True, text=True, timeout=240, env=env)
    assert proc.returncode == 0, proc.stderr[-3000:]
    for rank in (0, 1):
        for stage in (1, 2, 3):
            assert f'train: rank {rank}/2 stage {stage}: 2 steps' in proc.stderr
    summary = json.loads((out / 'train_summary.json').read_text())
    assert summary['world_size'] == 2
    ckpt = torch.load(out / 'perception.pt', weights_only=True)
    assert ckpt['config']['width'] == 64
    assert torch.load(out / 'stage1.pt', weights_only=True)['step'] == 2
    assert (out / 'mapnet.pt').is_file()


def test_best_validation_epoch_is_handed_on(tiny_data, tmp_path, capsys):
    out = tmp_path / 'run'
    assert _train(tiny_data, out, '--stages', '1', '--epochs-1', '3', '--lr', '3e-3',
                  '--json') == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    hist = json.loads((out / 'history.json').read_text())['epochs']
    losses = [h['val_loss'] for h in hist]
    best = 1 + losses.index(min(losses))
    assert summary['stages']['1']['selected_epoch'] == best
    assert summary['stages']['1']['val_loss'] == min(losses)
    final = torch.load(out / 'perception.pt', weights_only=True)['state_dict']
    chosen = torch.load(out / 'best_stage1.pt', weights_only=True)
    last = torch.load(out / 'stage1.pt', weights_only=True)
    assert chosen['epoch'] == best and last['epoch'] == 3
    assert all(torch.equal(v, chosen['state_dict'][k]) for k, v in final.items())
    same_as_last = all(torch.equal(v, last['state_dict'][k]) for k, v in final.items())
    assert same_as_last == (best == 3)


def test_turn_ahead_frames_are_left_out_of_the_steering_loss(tiny_data, tmp_path):
    """Every frame marked turn_ahead: stage 2 gets no steering gradient, so Adam leaves the
    steering head exactly as stage 1 left it (the intersection head still trains); with
    --no-mask-turn-ahead the same data trains it."""
    import shutil

    data = tmp_path / 'data'
    shutil.copytree(tiny_data, data)
    for f in data.glob('*.npz'):
        with np.load(f) as z:
            arrays = {k: z[k] for k in z.files}
        arrays['turn_ahead'] = np.ones(arrays['steering'].shape[0], np.uint8)
        np.savez(f, **arrays)
    runs = {}
    for name, extra in (('masked', ()), ('unmasked', ('--no-mask-turn-ahead',))):
        out = tmp_path / name
        assert _train(data, out, '--stages', '1,2', '--max-steps', '2', *extra) == 0
        s1 = torch.load(out / 'stage1.pt', weights_only=True)['state_dict']
        s2 = torch.load(out / 'stage2.pt', weights_only=True)['state_dict']
        runs[name] = {head: any(not torch.equal(s1[k], s2[k]) for k in s1
                                if k.startswith(head + '.'))
                      for head in ('steering', 'intersection')}
    assert runs['masked'] == {'steering': False, 'intersection': True}
    assert runs['unmasked'] == {'steering': True, 'intersection': True}


def test_init_starts_from_an_earlier_checkpoint(tiny_data, tmp_path):
    """--init loads every weight of an earlier perception.pt before stage 1 (lr 0: the
    trained weights stay exactly those; only BN running statistics move), and stands in
    for stage 1 when only stage 2 runs."""
    first = tmp_path / 'first'
    assert _train(tiny_data, first, '--stages', '1,2', '--max-steps', '2') == 0
    init = torch.load(first / 'perception.pt', weights_only=True)['state_dict']
    out = tmp_path / 'ft'
    assert _train(tiny_data, out, '--stages', '1', '--max-steps', '1', '--lr', '0',
                  '--init', str(first / 'perception.pt')) == 0
    got = torch.load(out / 'stage1.pt', weights_only=True)['state_dict']
    learned = [k for k in init if 'running_' not in k and 'num_batches' not in k]
    assert all(torch.equal(init[k], got[k]) for k in learned)
    fresh = tmp_path / 'fresh'
    assert _train(tiny_data, fresh, '--stages', '1', '--max-steps', '1', '--lr', '0') == 0
    other = torch.load(fresh / 'stage1.pt', weights_only=True)['state_dict']
    assert not all(torch.equal(init[k], other[k]) for k in learned)
    # stage 2 alone on the --init encoder (no stage1.pt in the new folder)
    heads = tmp_path / 'heads'
    assert _train(tiny_data, heads, '--stages', '2', '--max-steps', '1',
                  '--init', str(first / 'perception.pt')) == 0
    s2 = torch.load(heads / 'stage2.pt', weights_only=True)['state_dict']
    assert all(torch.equal(init[k], s2[k]) for k in learned if k.startswith('encoder.'))


def test_steering_head_refit_keeps_the_intersection_head(tiny_data, tmp_path, capsys):
    """--heads steering trains the steering head alone: the intersection head and its
    calibration stay the --init's, and the steering head comes out exactly as in a
    two-head run of the same seed (its loss and Adam state are its own)."""
    first = tmp_path / 'first'
    assert _train(tiny_data, first, '--stages', '1,2', '--max-steps', '2') == 0
    init = torch.load(first / 'perception.pt', weights_only=True)['state_dict']
    both, steer = tmp_path / 'both', tmp_path / 'steer'
    common = ['--stages', '2', '--max-steps', '3', '--seed', '5', '--init',
              str(first / 'perception.pt')]
    assert _train(tiny_data, both, *common) == 0
    assert _train(tiny_data, steer, *common, '--heads', 'steering') == 0
    a = torch.load(both / 'perception.pt', weights_only=True)
    b = torch.load(steer / 'perception.pt', weights_only=True)
    inter = [k for k in init if k.startswith('intersection.')]
    steering = [k for k in init if k.startswith('steering.') and 'running_' not in k
                and 'num_batches' not in k]
    assert all(torch.equal(init[k], b['state_dict'][k]) for k in inter)
    assert not all(torch.equal(init[k], a['state_dict'][k]) for k in inter)
    assert 'val_intersection_logit_shift' in a['metrics']
    assert 'val_intersection_logit_shift' not in b['metrics']
    assert not all(torch.equal(init[k], b['state_dict'][k]) for k in steering)
    for k in steering:
        assert torch.allclose(a['state_dict'][k], b['state_dict'][k], atol=1e-6), k
    capsys.readouterr()
    assert _train(tiny_data, tmp_path / 'bad', *common, '--heads', 'steering,bottom') == 2
    assert capsys.readouterr().err.strip() == (
        "multicam-drive train: error: --heads 'steering,bottom': expected a comma list of "
        'steering, intersection')


def test_init_from_an_exported_onnx(tiny_data, tmp_path, capsys):
    """--init perception.onnx fine-tunes exported (shipped) weights: the heads start as the
    exported ones (lr 0), the summary reports the rebuilt net against ONNX Runtime."""
    first = tmp_path / 'first'
    assert _train(tiny_data, first, '--stages', '1,2', '--max-steps', '2') == 0
    assert cli.main(['export', '--checkpoints', str(first), '--out', str(tmp_path / 'onnx'),
                     '--only', 'perception']) == 0
    init = torch.load(first / 'perception.pt', weights_only=True)['state_dict']
    out = tmp_path / 'ft'
    capsys.readouterr()
    assert _train(tiny_data, out, '--stages', '1', '--max-steps', '1', '--lr', '0', '--json',
                  '--init', str(tmp_path / 'onnx' / 'perception.onnx')) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary['init']['max_abs_diff'] < 1e-4
    assert summary['init']['bottom_rows_equal'] == 1.0
    got = torch.load(out / 'stage1.pt', weights_only=True)['state_dict']
    heads = [k for k in init if k.startswith(('bottom.', 'steering.', 'intersection.'))]
    assert heads and all(torch.equal(init[k], got[k]) for k in heads)
    rc = _train(tiny_data, tmp_path / 'bad', '--stages', '1', '--max-steps', '1',
                '--init', str(tmp_path / 'missing.onnx'))
    assert rc != 0 and 'missing.onnx: no such file' in capsys.readouterr().err
