"""ALVINN and its expectation head (Baluja and Pomerleau), in torch: network, training and the
sequence metrics that training and ``evaluate-offline`` share.

The network: the ``multicam_drive.core.alvinn`` retina (1 x 30 x 32, the center camera's
downward crop) -> one hidden layer of ``HIDDEN`` tanh units -> three heads, all linear:

- ``outputs`` (N, 3, 30): steering as a Gaussian bump over 30 units, one bank per route
  command like every baseline of this package (the harness picks the command's bank; in
  lane keeping it is go_forward);
- ``lane_units`` (N, 30): the paper's own task, the lane marking's retina column in row 20;
- ``expected`` (N, 1, 30, 32): the next retina, predicted from the hidden layer *detached*
  (through its own hidden layer of ``PRED_HIDDEN`` tanh units, which the paper allows), so the
  hidden units are trained by the two tasks only and cannot encode what the tasks do not
  need: the distractors are not reconstructed, which is what makes them stand out.

``HIDDEN`` = 16: with 8 units the held-out lane-marking error of a 1500-step run was 1.02
retina px on distractor frames, with 16 0.76 (seed 0, both without the filter).

``alvinn`` and ``alvinn_attention`` are the same network. They differ in training and use:
alvinn_attention's input is filtered by the previous frame's expectation
(``core.alvinn.attend``), from ``ATTENTION_WARMUP`` of the training steps on (before that the
expectation is noise and would only degrade the inputs) and always at run time.

Training: ``multicam_drive.models.train_alvinn`` (``multicam-drive train-e2e --policy
alvinn|alvinn_attention``).
"""
from __future__ import annotations

import math

import numpy as np
import torch
from torch import nn

from multicam_drive.core import alvinn as core

HIDDEN = 16
PRED_HIDDEN = 64                # the expectation's own hidden layer
N_BRANCHES = 3
TRANSLATE_SEED = 12345           # the evaluation's random walk of translations


class Alvinn(nn.Module):
    policy = 'alvinn'
    output_names = ('outputs', 'lane_units', 'expected')

    def __init__(self):
        super().__init__()
        self.k = core.UNITS
        self.input_shape = (1, *core.RETINA)
        n_in = core.ROWS * core.COLS
        self.hidden = nn.Linear(n_in, HIDDEN)
        self.steer = nn.Linear(HIDDEN, N_BRANCHES * core.UNITS)
        self.lane = nn.Linear(HIDDEN, core.UNITS)
        self.expect = nn.Sequential(nn.Linear(HIDDEN, PRED_HIDDEN), nn.Tanh(),
                                    nn.Linear(PRED_HIDDEN, n_in))

    def config(self) -> dict:
        return {'arch': 'E2E', 'policy': self.policy}

    def features(self, x: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self.hidden(x.reshape(x.shape[0], -1)))

    def heads(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(steering banks (N, 3, 30), lane units (N, 30), expected (N, 1, 30, 32)); no
        gradient of the expectation reaches the hidden layer."""
        h = self.features(x)
        steer = self.steer(h).reshape(-1, N_BRANCHES, core.UNITS)
        expected = self.expect(h.detach()).reshape(-1, 1, *core.RETINA)
        return steer, self.lane(h), expected

    def forward(self, x):
        return self.steer(self.features(x)).reshape(-1, N_BRANCHES, core.UNITS)

    def export_module(self) -> nn.Module:
        return _Export(self)


class AlvinnAttention(Alvinn):
    policy = 'alvinn_attention'


class _Export(nn.Module):
    def __init__(self, net: Alvinn):
        super().__init__()
        self.net = net

    def forward(self, x):
        return self.net.heads(x)


NETWORKS = {'alvinn': Alvinn, 'alvinn_attention': AlvinnAttention}


# ---------------------------------------------------------------- data

class Sequences:
    """The retinas and labels of a split, frames in episode order: ``retina`` (N, 30, 32),
    ``steering``, ``command``, ``lane_col`` (retina columns, NaN where not labelled),
    ``obstacle`` (N, 32) bool (a center-camera obstacle column inside retina column j; all
    False without labels), ``has_obstacle_labels``, ``episode`` (N,) and per frame the first
    and last index of its episode."""

    def __init__(self, split, lane_rows=None):
        from multicam_drive.models.data import CENTER

        h, w = split.height, split.width
        ret, lane, obst, ep = [], [], [], []
        self.has_lane = False
        self.has_obstacle_labels = False
        row = core.retina_row_center(h)
        for i, shard in enumerate(split.shards):
            imgs = shard.arrays['images']
            ret.append(np.stack([core.retina(imgs[j, CENTER]) for j in range(shard.frames)]))
            ep.append(np.full(shard.frames, i, np.int64))
            col = np.full(shard.frames, np.nan)
            if 'lane_u' in shard.arrays and lane_rows:
                col = _lane_col(np.asarray(shard.arrays['lane_u'], np.float64), lane_rows,
                                row, w)
                self.has_lane = True
            lane.append(col)
            if 'obstacle_cols' in shard.arrays:
                oc = np.asarray(shard.arrays['obstacle_cols'])[:, CENTER] > 0       # (n, W)
                rc = core.retina_column_of(w)
                o = np.zeros((shard.frames, core.COLS), bool)
                for j in range(core.COLS):
                    o[:, j] = oc[:, rc == j].any(1)
                obst.append(o)
                self.has_obstacle_labels = True
            else:
                obst.append(np.zeros((shard.frames, core.COLS), bool))
        n = sum(len(r) for r in ret)
        self.retina = np.concatenate(ret) if n else np.zeros((0, *core.RETINA), np.float32)
        self.lane_col = np.concatenate(lane) if n else np.zeros(0)
        self.obstacle = np.concatenate(obst) if n else np.zeros((0, core.COLS), bool)
        self.episode = np.concatenate(ep) if n else np.zeros(0, np.int64)
        self.steering = np.asarray(split.labels['steering'], np.float64) if n else np.zeros(0)
        self.command = np.asarray(split.labels['command'], np.int64) if n else np.zeros(0,
                                                                                   np.int64)
        self.width = w
        starts = np.r_[0, np.flatnonzero(np.diff(self.episode)) + 1] if n else np.zeros(0, int)
        ends = np.r_[starts[1:], n] - 1 if n else np.zeros(0, int)
        self.first = np.zeros(n, np.int64)
        self.last = np.zeros(n, np.int64)
        for s, e in zip(starts, ends):
            self.first[s:e + 1], self.last[s:e + 1] = s, e
        self.episodes = list(zip(starts.tolist(), (ends + 1).tolist()))

    def __len__(self) -> int:
        return len(self.retina)

    def neighbour(self, t: np.ndarray, dt: int) -> np.ndarray:
        """Frame t + dt, held at its episode's ends."""
        return np.clip(t + dt, self.first[t], self.last[t])


def _lane_col(lane_u: np.ndarray, lane_rows, row: float, width: int) -> np.ndarray:
    """The lane marking's retina column at image row ``row`` (interpolated between the two
    labelled rows around it); NaN where either is NaN."""
    rows = list(lane_rows)
    r0 = int(math.floor(row))
    r1 = r0 + 1
    if r0 not in rows or r1 not in rows:
        return np.full(len(lane_u), np.nan)
    a = row - r0
    u = lane_u[:, rows.index(r0)] * (1 - a) + lane_u[:, rows.index(r1)] * a
    return core.image_to_retina_col(u, width)


def steering_target(s, k) -> np.ndarray:
    """Steering bumps of labels ``s`` seen translated by ``k`` columns."""
    u = np.clip(core.steering_to_unit(s) + np.asarray(k) * core.SHIFT_UNITS_PER_COL, 0,
                core.UNITS - 1)
    return core.gaussian(u)


def lane_target(col, k) -> np.ndarray:
    """Lane bumps of retina columns ``col`` translated by ``k`` (NaN -> zeros; masked)."""
    c = np.nan_to_num(np.asarray(col, np.float64) + np.asarray(k), nan=-100.0)
    return core.gaussian(core.col_to_unit(c))


# ---------------------------------------------------------------- metrics

def forward_np(net: Alvinn, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(steering banks, lane units, expected (B, 30, 32)) of retinas ``x`` (B, 30, 32)."""
    with torch.no_grad():
        s, lane, e = net.heads(torch.from_numpy(np.ascontiguousarray(x, np.float32))[:, None])
    return s.numpy(), lane.numpy(), e.numpy()[:, 0]


def torch_step(net: Alvinn):
    """``core.alvinn.run_sequence``'s step over the torch network."""
    def step(x):
        s, lane, e = forward_np(net, np.asarray(x)[None])
        return s[0], lane[0], e[0]
    return step



def translation_walk(n: int, rng: np.random.Generator) -> np.ndarray:
    """A random walk of translations in [-MAX_SHIFT, MAX_SHIFT], steps of at most 1."""
    k = np.zeros(n, np.int64)
    if n:
        k[0] = rng.integers(-core.MAX_SHIFT, core.MAX_SHIFT + 1)
    for i in range(1, n):
        k[i] = np.clip(k[i - 1] + rng.integers(-1, 2), -core.MAX_SHIFT, core.MAX_SHIFT)
    return k


def sequence_metrics(step, seq: Sequences, attention: bool, translate: bool = True,
                     surprise_threshold: float | None = None) -> dict:
    """Run ``step`` (``core.alvinn.run_sequence``'s) over every episode of ``seq`` and score:
    ``steering_rmse`` (the command's bank, decoded, against the label), ``task_loss`` (the
    training's task MSE), ``lane_marking_error_px`` (mean |decoded - labelled| lane column in
    retina pixels; ``_camera_px``: in camera pixels), with ``translate`` also
    ``lane_marking_error_px_translated`` (every episode seen under a random walk of
    translations, the labels moved with it), and the obstacle cue: precision / recall of
    retina columns whose ``column_surprise`` exceeds ``surprise_threshold`` against the
    center camera's obstacle columns."""
    thr = core.SURPRISE_THRESHOLD if surprise_threshold is None else surprise_threshold
    steer_err, lane_err, lane_err_t, loss = [], [], [], []
    sur, obst = [], []
    rng = np.random.default_rng(TRANSLATE_SEED)
    for a, b in seq.episodes:
        r = core.run_sequence(step, seq.retina[a:b], attention)
        cmd = seq.command[a:b]
        banks = r['steer'][np.arange(b - a), cmd]
        s_pred = np.clip(core.steering_from_units(banks), -1, 1)
        steer_err.append(s_pred - seq.steering[a:b])
        tgt = steering_target(seq.steering[a:b], 0)
        lane = seq.lane_col[a:b]
        ok = np.isfinite(lane)
        l2 = ((banks - tgt) ** 2).mean(1)
        if ok.any():
            l2 = l2 + np.where(ok, ((r['lane'] - lane_target(lane, 0)) ** 2).mean(1), 0.0)
            lane_err.append(np.abs(core.lane_col_from_units(r['lane'][ok]) - lane[ok]))
        loss.append(l2)
        sur.append(r['surprise'])
        obst.append(seq.obstacle[a:b])
        if translate and ok.any():
            k = translation_walk(b - a, rng)
            shifted = core.shift_columns(seq.retina[a:b], k)
            rt = core.run_sequence(step, shifted, attention)
            got = core.lane_col_from_units(rt['lane'][ok])
            lane_err_t.append(np.abs(got - (lane[ok] + k[ok])))
    out: dict = {'frames': int(len(seq))}
    e = np.concatenate(steer_err) if steer_err else np.zeros(0)
    out['steering_rmse'] = float(np.sqrt(np.mean(e ** 2))) if len(e) else float('nan')
    out['task_loss'] = float(np.mean(np.concatenate(loss))) if loss else float('nan')
    if lane_err:
        le = np.concatenate(lane_err)
        out['lane_marking_error_px'] = float(le.mean())
        out['lane_marking_error_camera_px'] = float(le.mean() * seq.width / core.COLS)
        out['lane_labelled_frames'] = int(len(le))
    else:
        out['lane_marking_error_px'] = None
    if lane_err_t:
        out['lane_marking_error_px_translated'] = float(np.concatenate(lane_err_t).mean())
    if seq.has_obstacle_labels and sur:
        s = np.concatenate(sur)
        o = np.concatenate(obst)
        valid = np.isfinite(s[:, 0])
        out['obstacle_cue'] = obstacle_cue(s[valid], o[valid], thr)
    return out


def obstacle_cue(surprise: np.ndarray, obstacle: np.ndarray, threshold: float,
                 sweep=(0.1, 0.15, 0.2, 0.25, 0.3, 0.4)) -> dict:
    """Precision / recall / F1 of surprising retina columns (> ``threshold``) against the
    obstacle columns, plus the same at each threshold of ``sweep``."""
    def pr(thr):
        p, lab = surprise > thr, obstacle
        tp, fp, fn = int((p & lab).sum()), int((p & ~lab).sum()), int((~p & lab).sum())
        prec = tp / (tp + fp) if tp + fp else 0.0
        rec = tp / (tp + fn) if tp + fn else 0.0
        f1 = 2 * prec * rec / (prec + rec) if prec + rec else 0.0
        return {'precision': prec, 'recall': rec, 'f1': f1}

    return {'threshold': threshold, **pr(threshold), 'columns': int(obstacle.size),
            'obstacle_columns': int(obstacle.sum()),
            'sweep': {f'{t:g}': pr(t) for t in sweep}}


def onnx_step(rt):
    """``core.alvinn.run_sequence``'s step over a PolicyRuntime of an alvinn ONNX file."""
    def step(x):
        o = rt.run_all(np.asarray(x, np.float32)[None, None])
        return o['outputs'][0], o['lane_units'][0], o['expected'][0, 0]
    return step


__all__ = ['Alvinn', 'AlvinnAttention', 'NETWORKS', 'Sequences', 'sequence_metrics',
           'obstacle_cue', 'onnx_step', 'steering_target', 'lane_target', 'forward_np']
