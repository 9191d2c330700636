"""How much each label counts in training: the rule, in plain numpy (no torch).

A data set written by ``multicam-drive dataset from-bag`` (or corrected on the review page)
carries, per label kind K in ``LABEL_KINDS``, ``label_source_K`` (a code into meta.json's
``label_sources``) and ``label_confidence_K`` in [0, 1] (docs/DATASET.md). Training weighs
every label's loss term by its confidence, and a label whose source is ``none`` (a
placeholder: no evidence for it) by 0. A shard without those arrays (the simulator's) is
every label source ``sim`` with confidence 1, so it trains exactly as an unweighted set.

Each loss is the weighted mean ``sum(w * loss) / max(sum(w), 1)``: with every weight 1 it is
the plain mean, a batch of doubtful labels moves the weights less than one of sure labels,
and a batch with no labels at all (every weight 0) contributes exactly nothing.
"""
from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from multicam_drive.core.self_labels import LABEL_KINDS, SOURCES
from multicam_drive.models.errors import DatasetError

WEIGHT_FLOOR = 1.0      # the weighted mean's denominator is at least this
# per-frame flags (docs/DATASET.md) of frames whose steering is not a lane-keeping label
NOT_LANE_KEEPING = ('avoid_demo', 'close_approach')


def kind_shape(kind: str, n: int, width: int) -> tuple[int, ...]:
    """The shape of one kind's label (and so of its source / confidence arrays)."""
    return {'bottom': (n, 3, width), 'intersection': (n, 3), 'steering': (n,),
            'command': (n,)}[kind]


def label_weights(arrays: dict[str, np.ndarray], n: int, width: int,
                  sources: Sequence[str] | None = None, where: str = 'shard'
                  ) -> dict[str, np.ndarray]:
    """float32 weight per label of one shard, per kind in ``LABEL_KINDS``: the label's
    confidence, 0 where its source is ``none``; 1 everywhere for a kind whose
    ``label_source_K`` / ``label_confidence_K`` arrays are absent. ``sources``: meta.json's
    ``label_sources`` (default the package's ``SOURCES``). DatasetError (naming ``where``)
    for arrays of the wrong shape, one array of a pair without the other, a confidence that
    is not a number in [0, 1], or a source code outside ``sources``."""
    names = list(sources) if sources is not None else list(SOURCES)
    none_code = names.index('none') if 'none' in names else None
    out: dict[str, np.ndarray] = {}
    for kind in LABEL_KINDS:
        shape = kind_shape(kind, n, width)
        src = arrays.get(f'label_source_{kind}')
        conf = arrays.get(f'label_confidence_{kind}')
        if src is None and conf is None:
            out[kind] = np.ones(shape, np.float32)
            continue
        if src is None or conf is None:
            have, lack = (('source', 'confidence') if conf is None
                          else ('confidence', 'source'))
            raise DatasetError(f'{where}: has label_{have}_{kind} but no label_{lack}_{kind}')
        src, conf = np.asarray(src), np.asarray(conf)
        for key, a in ((f'label_source_{kind}', src), (f'label_confidence_{kind}', conf)):
            if a.shape != shape:
                raise DatasetError(f'{where}: array {key!r} has shape {a.shape}, expected '
                                   f'{shape}')
        if not np.issubdtype(src.dtype, np.integer):
            raise DatasetError(f'{where}: label_source_{kind} has dtype {src.dtype}, expected '
                               'integer codes into meta.json label_sources')
        if src.size and (src.min() < 0 or src.max() >= len(names)):
            raise DatasetError(f'{where}: label_source_{kind} holds code {int(src.max())}, '
                               f'but label_sources names only {len(names)}')
        c = conf.astype(np.float32)
        if c.size and not (np.isfinite(c).all() and c.min() >= 0.0 and c.max() <= 1.0):
            bad = c[~(np.isfinite(c) & (c >= 0) & (c <= 1))][0]
            raise DatasetError(f'{where}: label_confidence_{kind} holds {bad}, expected a '
                               'confidence in [0, 1]')
        w = c.copy()
        if none_code is not None:
            w[src == none_code] = 0.0
        out[kind] = w
    # an avoidance demonstration's or a close approach's steering is the avoidance driver's
    # command at that pose, not a lane-keeping label (docs/DATASET.md): it trains no
    # steering head, while the frame's other labels count as usual
    for key in NOT_LANE_KEEPING:
        flag = arrays.get(key)
        if flag is None:
            continue
        flag = np.asarray(flag)
        if flag.shape != (n,):
            raise DatasetError(f'{where}: array {key!r} has shape {flag.shape}, expected {(n,)}')
        out['steering'] = np.where(flag > 0, 0.0, out['steering']).astype(np.float32)
    return out


def weighted_mean(values: np.ndarray, weights: np.ndarray) -> float:
    """``sum(w * v) / max(sum(w), WEIGHT_FLOOR)`` -- the reduction of every training loss
    (models/train.py computes the same on tensors)."""
    v = np.asarray(values, np.float64)
    w = np.broadcast_to(np.asarray(weights, np.float64), v.shape)
    return float((w * v).sum() / max(float(w.sum()), WEIGHT_FLOOR))
