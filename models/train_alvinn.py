"""`multicam-drive train-e2e --policy alvinn|alvinn_attention`: ALVINN and its expectation head
(``multicam_drive.models.alvinn``) on a data set folder (docs/DATASET.md).

The retinas of the whole data set are computed once (they are tiny). Each sample is a frame t
of an episode at a random translation k_t in [-5, 5] columns (``core.alvinn.shift_columns``;
rows filled with their last pixel), its two predecessors at translations within +-1 column of their
successor's (no artificial jumps between consecutive inputs). The targets are translated with
the image. The expectation's target is the paper's 25 "next inputs": frames t-1 .. t+3 (centred
on the next frame t+1) each at translations k_t - 2 .. k_t + 2. The mean squared error
against 25 targets equals the error against their mean plus a constant, so the loss uses the
mean image: the same gradient at 1/25 of the cost. For alvinn_attention the input chain is
filtered online: frame t-2 unfiltered predicts t-1, which is filtered and predicts t, which is
filtered and trained on (one more filtered step than a single transition, so the network
learns on inputs filtered by an expectation that was itself formed from a filtered input, as
at run time). The filter runs in numpy (``core.alvinn``) between no-grad forward passes: one
definition for training and the runtime. Loss: MSE of both banks against their bumps (the
lane bank only where the marking is labelled) + MSE of the expectation. Adam, lr 1e-3,
batch 64.
"""
from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np
import torch

from multicam_drive.core import alvinn as core
from multicam_drive.core.e2e import ALVINN_POLICIES
from multicam_drive.models.alvinn import (
    HIDDEN,
    NETWORKS,
    Alvinn,
    Sequences,
    forward_np,
    lane_target,
    sequence_metrics,
    steering_target,
    torch_step,
)

ATTENTION_WARMUP = 0.3          # fraction of the steps trained unfiltered first
DEFAULT_STEPS = 1500
DEFAULT_LR = 1e-3
DEFAULT_BATCH = 64
PRED_STEPS = (-1, 0, 1, 2, 3)   # the 5 time steps of the 25 next inputs (t + 1 in the middle)
PRED_SHIFTS = (-2, -1, 0, 1, 2)  # and their 5 translations around the input's


def _filtered(net: Alvinn, prev: np.ndarray, x: np.ndarray) -> np.ndarray:
    """``x`` filtered by the expectation ``net`` forms from ``prev`` (both (B, 30, 32))."""
    expected = forward_np(net, prev)[2]
    return core.attend(x, core.saliency(expected, x))


def make_batch(seq: Sequences, t: np.ndarray, rng: np.random.Generator) -> dict:
    """The translated inputs of frames t-2, t-1, t, the task targets and the mean of the 25
    next inputs, for a batch of frame indices ``t``."""
    b = len(t)
    k = rng.integers(-core.MAX_SHIFT, core.MAX_SHIFT + 1, b)
    k1 = np.clip(k + rng.integers(-1, 2, b), -core.MAX_SHIFT, core.MAX_SHIFT)
    k2 = np.clip(k1 + rng.integers(-1, 2, b), -core.MAX_SHIFT, core.MAX_SHIFT)

    def shifted(idx, ks):
        return core.shift_columns(seq.retina[idx], ks)

    nxt = np.zeros((b, *core.RETINA), np.float32)
    for dt in PRED_STEPS:
        idx = seq.neighbour(t, dt)
        for dk in PRED_SHIFTS:
            nxt += shifted(idx, k + dk)
    nxt /= len(PRED_STEPS) * len(PRED_SHIFTS)
    lane = seq.lane_col[t]
    return {'x2': shifted(seq.neighbour(t, -2), k2), 'x1': shifted(seq.neighbour(t, -1), k1),
            'x': shifted(t, k), 'steer': steering_target(seq.steering[t], k),
            'command': seq.command[t], 'lane': lane_target(lane, k),
            'lane_mask': np.isfinite(lane), 'next': nxt}


def alvinn_loss(net: Alvinn, x, batch: dict) -> tuple[torch.Tensor, dict]:
    steer, lane, expected = net.heads(torch.from_numpy(np.ascontiguousarray(x))[:, None])
    b = len(x)
    s = steer[torch.arange(b), torch.from_numpy(batch['command'])]
    l_steer = ((s - torch.from_numpy(batch['steer'])) ** 2).mean()
    mask = torch.from_numpy(batch['lane_mask'])
    if bool(mask.any()):
        l_lane = ((lane[mask] - torch.from_numpy(batch['lane'])[mask]) ** 2).mean()
    else:
        l_lane = torch.zeros(())
    l_pred = ((expected[:, 0] - torch.from_numpy(batch['next'])) ** 2).mean()
    return l_steer + l_lane + l_pred, {'steer': float(l_steer.detach()),
                                       'lane': float(l_lane.detach()),
                                       'pred': float(l_pred.detach())}


def train_alvinn(args) -> dict:
    """``train-e2e --policy alvinn|alvinn_attention``: writes ``OUT/<policy>.pt``,
    ``history.json``, ``curves.png``; returns the summary (the caller exports ONNX)."""
    from multicam_drive.models.checkpoint import save_checkpoint
    from multicam_drive.models.data import Dataset, split_seeds
    from multicam_drive.models.errors import DatasetError
    from multicam_drive.models.train import write_curves

    name = args.policy
    if name not in ALVINN_POLICIES:
        raise ValueError(name)
    torch.set_num_threads(max(1, args.threads))
    torch.manual_seed(args.seed)
    data = Dataset(args.data)
    lane_rows = data.meta.get('lane_rows')
    train_seeds, val_seeds = split_seeds(data.seeds, args.val_fraction, args.seed)
    train = Sequences(data.subset(train_seeds), lane_rows)
    val = Sequences(data.subset(val_seeds), lane_rows)
    if len(train) == 0:
        raise DatasetError(f'{data.root}: no training frames')
    net = NETWORKS[name]()
    lr = args.lr if args.lr is not None else DEFAULT_LR
    opt = torch.optim.Adam(net.parameters(), lr=lr)
    b = args.batch if args.batch is not None else DEFAULT_BATCH
    if args.epochs:
        total_steps = args.epochs * max(1, len(train) // b)
    elif args.images:
        total_steps = max(1, math.ceil(args.images / b))
    else:
        total_steps = DEFAULT_STEPS
    n_evals = min(10, total_steps)
    eval_at = set(np.linspace(1, total_steps, n_evals).round().astype(int).tolist())
    warmup = int(ATTENTION_WARMUP * total_steps) if name == 'alvinn_attention' else None
    rng = np.random.default_rng(args.seed)
    out_dir = Path(args.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    history: list[dict] = []
    best_state, best = None, None
    seen, train_time, total, count = 0, 0.0, 0.0, 0
    for step in range(1, total_steps + 1):
        t0 = time.perf_counter()
        t = rng.integers(0, len(train), b)
        batch = make_batch(train, t, rng)
        x = batch['x']
        if warmup is not None and step > warmup:
            x1 = _filtered(net, batch['x2'], batch['x1'])
            x = _filtered(net, x1, x)
        net.train()
        loss, _ = alvinn_loss(net, x, batch)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        train_time += time.perf_counter() - t0
        seen += b
        total += float(loss.detach())
        count += 1
        if step in eval_at:
            net.eval()
            record = {'epoch': len(history) + 1, 'step': step, 'samples': seen,
                      'train_loss': total / count,
                      'images_per_s': round(seen / max(train_time, 1e-9), 2)}
            if len(val):
                m = sequence_metrics(torch_step(net), val,
                                     name == 'alvinn_attention', translate=False)
                record['val_loss'] = m['task_loss']
                record.update({f'val_{k}': v for k, v in m.items()
                               if isinstance(v, float) and math.isfinite(v) and k != 'task_loss'})
            history.append(record)
            total, count = 0.0, 0
            # attention: keep only weights trained with the filter (the warm-up's are not
            # the model that runs)
            eligible = warmup is None or step > warmup
            if eligible and (best is None or 'val_loss' not in record
                             or record['val_loss'] < best['val_loss']):
                best = record
                best_state = {k: v.detach().clone() for k, v in net.state_dict().items()}
            (out_dir / 'history.json').write_text(json.dumps({'policy': name,
                                                              'epochs': history}, indent=1))
            write_curves(out_dir / 'curves.png', [(name, history)])
            if not args.json:
                vals = ' '.join(f'{k}={v:.4g}' for k, v in record.items()
                                if k.startswith('val_') and isinstance(v, float))
                print(f'{name} step {step}/{total_steps}: train_loss='
                      f'{record["train_loss"]:.4g} {vals}', flush=True)
    if best_state is None:                      # attention with every eval in the warm-up
        best, best_state = history[-1], net.state_dict()
    net.load_state_dict(best_state)
    metrics = {k: v for k, v in best.items() if k.startswith('val_')}
    ckpt_path = out_dir / f'{name}.pt'
    save_checkpoint(ckpt_path, {
        'kind': 'e2e', 'config': net.config(), 'state_dict': net.state_dict(), 'policy': name,
        'seed': args.seed, 'train_seeds': train_seeds, 'val_seeds': val_seeds,
        'epoch': best['epoch'], 'steps': total_steps, 'samples': seen, 'init': None,
        'metrics': metrics, 'hidden': HIDDEN, 'attention_warmup_steps': warmup})
    return {'policy': name, 'out': str(out_dir), 'checkpoint': str(ckpt_path),
            'steps': total_steps, 'samples': seen, 'epochs': len(history),
            'selected_epoch': best['epoch'], 'images_per_s': seen / max(train_time, 1e-9),
            'train_seconds': train_time, 'train_frames': len(train), 'val_frames': len(val),
            'train_seeds': train_seeds, 'val_seeds': val_seeds, 'metrics': metrics,
            'lane_labels': train.has_lane}
