"""`multicam-drive train-e2e`: train one end-to-end baseline policy
(multicam_drive.models.baselines).

``--policy`` pilotnet | dronet | mve2e | dave | five_action, on a data set folder
(docs/DATASET.md; dave needs the optional ``stereo`` pair, ``multicam-drive dataset --stereo``).
``alvinn`` and ``alvinn_attention`` train in their own loop
(``multicam_drive.models.train_alvinn``: episodes in order, shifts, the expectation head;
batch 64, lr 1e-3, 1500 steps by default) and end here with the same files.
Targets come from ``multicam_drive.core.e2e.labels``; only the output branch of the frame's route
command gets the loss (CIL): MSE for steering, speed and DAVE's two outputs, BCE for DroNet's
collision logit (positives weighted by negatives / positives of the training labels, at most
20: ~2 % of the frames are positives), cross-entropy for the five actions (each action
weighed by ``balanced_class_weight`` with ``--balance-classes``). Adam, batch 32,
lr 1e-4. The camera images get random brightness + salt-and-pepper noise
(``multicam_drive.models.augment``) and, for half of the samples, the policy's mirror
(``multicam_drive.core.e2e.mirror``: images flipped, outer cameras swapped, steering negated,
turn_left <-> turn_right, ...), then ``preprocess_batch``, the same preprocessing the runtime
uses. 20 % of the world seeds are held out for validation
(``multicam_drive.models.data.split_seeds``);
validation runs after every epoch and at the end, and the weights of the lowest validation
loss are kept.

Writes ``OUT/<policy>.pt`` (checkpoint kind ``e2e``), ``history.json``, ``curves.png``,
``summary.json`` and ``OUT/e2e_<policy>.onnx`` (``multicam_drive.models.export.export_e2e``).

Budget: ``--images N`` training samples (frames; one sample is all the policy's cameras) unless
``--epochs`` is given. The default, ``DEFAULT_IMAGES`` = 6400 samples (200 steps of 32; 2/3 of
an epoch of data/train2's 48 training seeds), is the same for all five policies and is sized
so that the slowest, five_action with its whole MobileNetV2 encoder trained, takes <= 6
minutes on this project's 2 CPU cores. Measured on data/train2 (the whole step: images out of
the shards, mirror, augmentation, preprocessing, forward, backward, Adam; median of 8 steps
of 32, the machine shared with 3 other jobs, load ~5, so +-30 %), samples/s:

| policy | 1 thread | 2 threads |
|---|---|---|
| pilotnet | 164-184 | 34-42 |
| dronet | 68-71 | 16-21 |
| mve2e | 75 | 83 |
| dave (synthetic stereo, same sizes) | 322 | 106 |
| five_action, freeze none / some / most | 24 / 49 / 71 | 5-47 / 115 / 200 |

Under that load two torch threads fight over the cores, hence ``--threads 1`` by default. At
the default budget: five_action ~4.5 min of steps, dronet and mve2e ~1.5 min, pilotnet ~40 s,
dave ~20 s, plus ~20 s of setup, validation on ``DEFAULT_VAL_FRAMES`` = 1200 evenly spaced
held-out frames and the ONNX export.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from multicam_drive.core.e2e import ALVINN_POLICIES
from multicam_drive.models.data import load_frames, split_targets
from multicam_drive.models.errors import DatasetError, ModelFileError

DEFAULT_IMAGES = 6400
DEFAULT_BATCH = 32
DEFAULT_LR = 1e-4
DEFAULT_VAL_FRAMES = 1200
VAL_BATCH = 64
MAX_POS_WEIGHT = 20.0
MAX_CLASS_WEIGHT = 10.0


class UsageError(ValueError):
    """A bad option value (one error line, exit status 2)."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of `multicam-drive train-e2e`."""
    from multicam_drive.core.e2e import SUPERVISED_POLICIES
    from multicam_drive.models.baselines import FREEZE

    # the RL policies train in the lane gym (train-rl)
    parser.add_argument('--policy', required=True, choices=SUPERVISED_POLICIES)
    parser.add_argument('--data', required=True, help='data set folder (docs/DATASET.md)')
    parser.add_argument('--out', required=True, help='output folder')
    parser.add_argument('--images', type=int, default=None,
                        help=f'training samples to train on (default {DEFAULT_IMAGES}, the same '
                             'for every policy); ignored with --epochs')
    parser.add_argument('--epochs', type=int, default=None, help='full epochs instead')
    parser.add_argument('--batch', type=int, default=None,
                        help=f'samples per step (default {DEFAULT_BATCH}; alvinn 64)')
    parser.add_argument('--lr', type=float, default=None,
                        help=f'Adam learning rate (default {DEFAULT_LR:g}; alvinn 1e-3)')
    parser.add_argument('--seed', type=int, default=0, help='one seed makes the run repeatable')
    parser.add_argument('--val-fraction', type=float, default=0.2,
                        help='fraction of world seeds held out for validation')
    parser.add_argument('--max-val-frames', type=int, default=DEFAULT_VAL_FRAMES,
                        help='validate on at most N evenly spaced held-out frames (default '
                             f'{DEFAULT_VAL_FRAMES}; 0 = all)')
    parser.add_argument('--init', default=None,
                        help='five_action: perception checkpoint (or perception.onnx) whose '
                             'encoder initialises it')
    parser.add_argument('--freeze', choices=FREEZE, default=None,
                        help='five_action: encoder layers kept fixed (default none)')
    parser.add_argument('--balance-classes', action='store_true',
                        help='five_action: weigh each action\'s cross-entropy by the square root '
                             'of its inverse training frequency (balanced_class_weight)')
    parser.add_argument('--threads', type=int, default=1,
                        help='torch threads (default 1: on the shared 2-core machine 1 thread '
                             'measured 1.5-5x faster than 2)')
    parser.add_argument('--no-export', action='store_true', help='skip the ONNX export')
    parser.add_argument('--no-progress', action='store_true', help='no progress bar')
    parser.add_argument('--json', action='store_true', help='print the summary as JSON')


def run(args: argparse.Namespace) -> int:
    """Entry point; bad data, weights or options give one error line and exit status 2."""
    try:
        summary = train_e2e(args)
    except (DatasetError, ModelFileError, UsageError) as exc:
        print(f'multicam-drive train-e2e: error: {exc}', file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(summary))
    else:
        val = ' '.join(f'{k}={v:.4g}' for k, v in summary['metrics'].items()
                       if isinstance(v, float))
        print(f'{summary["policy"]}: {summary["samples"]} samples, {summary["steps"]} steps, '
              f'{summary["images_per_s"]:.1f} samples/s; {val}; {summary["checkpoint"]}'
              + (f', {summary["onnx"]}' if summary.get('onnx') else ''))
    return 0


# ---------------------------------------------------------------- loss

def branch_outputs(out, command):
    """(N, 3, K) -> (N, K): the branch of each frame's command."""
    import torch

    return out[torch.arange(out.shape[0]), command]


def e2e_loss(name: str, out, target, command, pos_weight: float | None = None,
             class_weight=None):
    """The policy's loss on the command branch (see the module docstring); ``pos_weight``
    weighs DroNet's (rare) collision positives in the BCE, ``class_weight`` (a (5,) tensor)
    each action's cross-entropy (``--balance-classes``)."""
    import torch
    import torch.nn.functional as F

    o = branch_outputs(out, command)
    if name == 'five_action':
        return F.cross_entropy(o, target, weight=class_weight)
    if name == 'dronet':
        pw = None if pos_weight is None else torch.tensor(float(pos_weight))
        return F.mse_loss(o[:, 0], target[:, 0]) + F.binary_cross_entropy_with_logits(
            o[:, 1], target[:, 1], pos_weight=pw)
    return F.mse_loss(o, target)


def balanced_class_weight(target: np.ndarray, cap: float = MAX_CLASS_WEIGHT) -> np.ndarray:
    """five_action: float32 (5,) weights sqrt(N / (5 n_c)) of the training labels, each
    mirror pair (left / right) pooled as the mirror augmentation pools them, at most ``cap``.
    The square root: the rotate classes are ~1 % of the frames, full inverse frequency would
    let a handful of frames steer every step."""
    from multicam_drive.core.e2e import ACTIONS, MIRROR_ACTION

    k = len(ACTIONS)
    n = np.bincount(np.asarray(target, dtype=np.int64), minlength=k).astype(np.float64)
    n = (n + n[MIRROR_ACTION]) / 2.0
    w = np.sqrt(n.sum() / (k * np.maximum(n, 1.0)))
    return np.minimum(w, cap).astype(np.float32)


def collision_pos_weight(target: np.ndarray) -> float | None:
    """DroNet: negatives / positives of the training collision labels, clipped to
    [1, MAX_POS_WEIGHT] (None for other policies' targets)."""
    if target.ndim != 2 or target.shape[1] != 2:
        return None
    p = float(np.mean(target[:, 1]))
    return float(np.clip((1 - p) / max(p, 1e-6), 1.0, MAX_POS_WEIGHT))


# ---------------------------------------------------------------- training

def _build(args, train=None):
    from multicam_drive.models.baselines import build_policy

    if args.policy != 'five_action' and (args.init or args.freeze):
        raise UsageError('--init and --freeze apply to --policy five_action only')
    if args.policy == 'five_action':
        net = build_policy('five_action', freeze=args.freeze or 'none')
        if args.init and Path(args.init).suffix == '.onnx':
            _init_encoder_from_onnx(net, Path(args.init), train, args.seed)
        elif args.init:
            net.init_encoder_from(args.init)
        return net
    return build_policy(args.policy)


def _init_encoder_from_onnx(net, path: Path, train, seed: int) -> dict:
    """five_action's encoder from a perception.onnx (the shipped weights: its encoder is the
    bottom-pixel stage's, stage 2 keeps it frozen). The exporter folded the BatchNorms, so
    ``onnx_import`` rebuilds them from training images first (as ``train --init`` does)."""
    from multicam_drive.models.checkpoint import load_state
    from multicam_drive.models.onnx_import import perception_from_onnx
    from multicam_drive.models.train import ONNX_CALIBRATION_IMAGES

    rng = np.random.default_rng(seed)
    n = min(ONNX_CALIBRATION_IMAGES, len(train))
    frames = np.sort(rng.choice(len(train), n, replace=False))
    rebuilt, report = perception_from_onnx(path, train.images(frames, rng.integers(0, 3, n)))
    load_state(net.encoder, rebuilt.encoder.state_dict(), path)
    return report


def _predict(net, split, name: str, frames: np.ndarray) -> np.ndarray:
    """Raw outputs (N, 3, K) of ``net`` on ``frames`` of ``split``."""
    import torch

    from multicam_drive.core.e2e import preprocess_batch

    net.eval()
    outs = []
    with torch.no_grad():
        for i in range(0, len(frames), VAL_BATCH):
            f = frames[i:i + VAL_BATCH]
            x = torch.from_numpy(preprocess_batch(name, load_frames(split, name, f)))
            outs.append(net(x).numpy())
    return np.concatenate(outs)


def _validate(net, split, name: str, targets: dict, max_frames: int | None,
              pos_weight: float | None) -> dict:
    import torch

    from multicam_drive.models.evaluate_offline import policy_metrics

    if len(split) == 0:
        return {}
    frames = np.arange(len(split))
    if max_frames and len(frames) > max_frames:     # evenly spaced, the same every epoch
        frames = np.linspace(0, len(split) - 1, max_frames).round().astype(np.int64)
    out = _predict(net, split, name, frames)
    target, command = targets['target'][frames], targets['command'][frames]
    loss = e2e_loss(name, torch.from_numpy(out), torch.from_numpy(target),
                    torch.from_numpy(command), pos_weight)
    metrics = policy_metrics(name, out, target, command)
    return {'val_loss': float(loss), **{f'val_{k}': v for k, v in metrics.items()
                                        if isinstance(v, float)}}


def train_e2e(args: argparse.Namespace) -> dict:
    """Train, save, export; returns the summary dict."""
    import torch
    from tqdm import tqdm

    from multicam_drive.core.e2e import mirror, preprocess_batch
    from multicam_drive.models.augment import augment_images
    from multicam_drive.models.checkpoint import save_checkpoint
    from multicam_drive.models.data import Dataset, split_seeds
    from multicam_drive.models.train import write_curves

    if args.batch is not None and args.batch < 1:
        raise UsageError(f'--batch {args.batch}: must be >= 1')
    if args.images is not None and args.images < 1:
        raise UsageError(f'--images {args.images}: must be >= 1')
    if args.epochs is not None and args.epochs < 1:
        raise UsageError(f'--epochs {args.epochs}: must be >= 1')
    name = args.policy
    if name in ALVINN_POLICIES:          # its own data (retina sequences) and loop
        from multicam_drive.models.train_alvinn import train_alvinn

        if args.init or args.freeze:
            raise UsageError('--init and --freeze apply to --policy five_action only')
        summary = train_alvinn(args)
        return _finish(args, Path(args.out), name, Path(summary['checkpoint']), summary)
    torch.set_num_threads(max(1, args.threads))
    torch.manual_seed(args.seed)
    data = Dataset(args.data)
    train_seeds, val_seeds = split_seeds(data.seeds, args.val_fraction, args.seed)
    train, val = data.subset(train_seeds), data.subset(val_seeds)
    if len(train) == 0:
        raise DatasetError(f'{data.root}: no training frames')
    t_train, t_val = split_targets(train, name), split_targets(val, name)
    load_frames(train, name, np.zeros(1, np.int64))          # fail early without stereo
    pos_weight = collision_pos_weight(t_train['target']) if name == 'dronet' else None
    class_weight = None
    if getattr(args, 'balance_classes', False):
        if name != 'five_action':
            raise UsageError('--balance-classes applies to --policy five_action only')
        class_weight = torch.from_numpy(balanced_class_weight(t_train['target']))
    net = _build(args, train)
    out_dir = Path(args.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    opt = torch.optim.Adam([p for p in net.parameters() if p.requires_grad],
                           lr=args.lr if args.lr is not None else DEFAULT_LR)

    b = args.batch or DEFAULT_BATCH
    per_epoch = max(1, len(train) // b)
    if args.epochs:
        total_steps = args.epochs * per_epoch
    else:
        total_steps = max(1, math.ceil((args.images or DEFAULT_IMAGES) / b))
    n_epochs = math.ceil(total_steps / per_epoch)
    gen = torch.Generator().manual_seed(args.seed)
    history: list[dict] = []
    best_state, best_epoch = None, None
    step, seen, train_time = 0, 0, 0.0
    for epoch in range(n_epochs):
        rng = np.random.default_rng([args.seed, epoch])
        perm = rng.permutation(len(train))
        plan = [perm[s * b:(s + 1) * b] for s in range(min(per_epoch, total_steps - step))]
        net.train()
        total, count = 0.0, 0
        t0 = time.perf_counter()
        bar = tqdm(plan, desc=f'{name} epoch {epoch + 1}/{n_epochs}', unit='batch',
                   leave=False, dynamic_ncols=True, disable=args.no_progress or None)
        for idx in bar:
            frames = load_frames(train, name, idx)
            target, command = t_train['target'][idx], t_train['command'][idx]
            flip = rng.random(len(idx)) < 0.5
            if flip.any():
                frames, target, command = frames.copy(), target.copy(), command.copy()
                frames[flip], target[flip], command[flip] = mirror(
                    name, frames[flip], target[flip], command[flip])
            shape = frames.shape
            x = augment_images(torch.from_numpy(frames.reshape(-1, *shape[2:])), gen)
            x = torch.from_numpy(preprocess_batch(name, x.numpy().reshape(shape)))
            loss = e2e_loss(name, net(x), torch.from_numpy(target), torch.from_numpy(command),
                            pos_weight, class_weight)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            step += 1
            seen += len(idx)
            total += float(loss.detach())
            count += 1
            if count % 10 == 0 or count == 1:
                bar.set_postfix(loss=f'{total / count:.4f}')
        bar.close()
        train_time += time.perf_counter() - t0
        record = {'epoch': epoch + 1, 'step': step, 'samples': seen,
                  'train_loss': total / max(count, 1),
                  'images_per_s': round(seen / max(train_time, 1e-9), 2),
                  **_validate(net, val, name, t_val, args.max_val_frames, pos_weight)}
        history.append(record)
        if (best_epoch is None or 'val_loss' not in record
                or record['val_loss'] < history[best_epoch - 1]['val_loss']):
            best_epoch = epoch + 1
            best_state = {k: v.detach().clone() for k, v in net.state_dict().items()}
        (out_dir / 'history.json').write_text(json.dumps({'policy': name, 'epochs': history},
                                                         indent=1))
        write_curves(out_dir / 'curves.png', [(f'{name}', history)])
        if not args.json:
            vals = ' '.join(f'{k}={v:.4g}' for k, v in record.items()
                            if k.startswith('val_') and isinstance(v, float))
            print(f'{name} epoch {epoch + 1}/{n_epochs}: train_loss={record["train_loss"]:.4g} '
                  f'{vals} ({record["images_per_s"]:.1f} samples/s)', flush=True)
    net.load_state_dict(best_state)
    best = history[best_epoch - 1]
    metrics = {k: v for k, v in best.items() if k.startswith('val_')}
    ckpt_path = out_dir / f'{name}.pt'
    save_checkpoint(ckpt_path, {
        'kind': 'e2e', 'config': net.config(), 'state_dict': net.state_dict(), 'policy': name,
        'seed': args.seed, 'train_seeds': train_seeds, 'val_seeds': val_seeds,
        'epoch': best_epoch, 'steps': step, 'samples': seen, 'init': args.init,
        'collision_pos_weight': pos_weight,
        'class_weight': None if class_weight is None else class_weight.tolist(),
        'metrics': metrics})
    summary = {'policy': name, 'out': str(out_dir), 'checkpoint': str(ckpt_path),
               'steps': step, 'samples': seen, 'epochs': n_epochs, 'selected_epoch': best_epoch,
               'images_per_s': seen / max(train_time, 1e-9), 'train_seconds': train_time,
               'train_frames': len(train), 'val_frames': len(val), 'train_seeds': train_seeds,
               'val_seeds': val_seeds, 'metrics': metrics}
    if name == 'five_action':       # the class balance it trained on (before the mirror)
        from multicam_drive.core.e2e import ACTIONS

        summary['train_actions'] = dict(zip(ACTIONS, np.bincount(
            t_train['target'], minlength=len(ACTIONS)).tolist()))
        if class_weight is not None:
            summary['class_weight'] = dict(zip(ACTIONS, class_weight.tolist()))
    return _finish(args, out_dir, name, ckpt_path, summary)


def _finish(args, out_dir: Path, name: str, ckpt_path: Path, summary: dict) -> dict:
    """Export the checkpoint to ONNX (unless --no-export) and write summary.json."""
    if not args.no_export:
        from multicam_drive.models.export import export_e2e

        res = export_e2e(ckpt_path, out_dir / f'e2e_{name}.onnx')
        summary['onnx'] = res['onnx']
        summary['onnx_max_abs_diff'] = res['max_abs_diff']
    (out_dir / 'summary.json').write_text(json.dumps(summary, indent=1))
    return summary
