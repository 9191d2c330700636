"""The triplet figure of ALVINN's expectation filter (``evaluate-offline --policy
alvinn_attention --figure PNG``): for the held-out frames the filter changed most (at least
``MIN_APART`` frames apart), one row each of the center camera image, the original retina at
t, the retina expected from frame t-1 and the filtered retina the network saw, in the
retinas' [-1, 1] scale (black -1, the road's gray 0 mid-gray, white +1).
"""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from multicam_drive.core import alvinn as core

SCALE = 6            # retina pixels -> figure pixels
ROWS_SHOWN = 4
MIN_APART = 15       # frames between two rows (not four views of one distractor)
PAD = 6


def pick_frames(step, seq, rows: int = ROWS_SHOWN) -> list[tuple[int, np.ndarray, np.ndarray]]:
    """(frame, expected from t-1, filtered input) of the ``rows`` frames whose input the
    filter changed most, in frame order."""
    cands = []
    for a, b in seq.episodes:
        r = core.run_sequence(step, seq.retina[a:b], True)
        removed = np.abs(seq.retina[a:b] - r['inputs']).sum((1, 2))
        for t in range(1, b - a):
            cands.append((float(removed[t]), a + t, r['expected'][t - 1], r['inputs'][t]))
    cands.sort(key=lambda c: -c[0])
    picked: list = []
    for c in cands:
        if all(abs(c[1] - p[1]) >= MIN_APART for p in picked):
            picked.append(c)
        if len(picked) == rows:
            break
    return [(f, e, x) for _, f, e, x in sorted(picked, key=lambda c: c[1])]


def _retina_rgb(x: np.ndarray) -> np.ndarray:
    g = ((np.clip(x, -1, 1) + 1) * 127.5).astype(np.uint8)
    g = cv2.resize(g, (core.COLS * SCALE, core.ROWS * SCALE), interpolation=cv2.INTER_NEAREST)
    return cv2.cvtColor(g, cv2.COLOR_GRAY2RGB)


def write_figure(path: str | Path, step, seq, camera_images) -> list[int]:
    """Write the PNG; ``camera_images(frames)`` gives the center images (RGB) of frames.
    Returns the frames shown."""
    picked = pick_frames(step, seq)
    if not picked:
        raise ValueError('no frames to show (episodes of one frame only)')
    h = core.ROWS * SCALE
    rows = []
    cams = camera_images(np.array([f for f, _, _ in picked]))
    for (f, expected, filtered), cam in zip(picked, cams):
        cam = cv2.resize(cam, (int(round(cam.shape[1] * h / cam.shape[0])), h))
        pad = np.full((h, PAD, 3), 255, np.uint8)
        rows.append(np.concatenate([cam, pad, _retina_rgb(seq.retina[f]), pad,
                                    _retina_rgb(expected), pad, _retina_rgb(filtered)], 1))
    gap = np.full((PAD, rows[0].shape[1], 3), 255, np.uint8)
    body = np.concatenate([x for r in rows for x in (r, gap)][:-1], 0)
    head = np.full((22, body.shape[1], 3), 255, np.uint8)
    w_cam = rows[0].shape[1] - 3 * (core.COLS * SCALE + PAD)
    step_x = core.COLS * SCALE + PAD
    for x, text in ((4, 'center camera'), (w_cam + PAD + 4, 'original retina t'),
                    (w_cam + PAD + step_x + 4, 'expected t (from t-1)'),
                    (w_cam + PAD + 2 * step_x + 4, 'filtered (net input)')):
        cv2.putText(head, text, (x, 15), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1,
                    cv2.LINE_AA)
    img = np.concatenate([head, body], 0)
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), cv2.cvtColor(img, cv2.COLOR_RGB2BGR)):
        raise OSError(f'{path}: could not write the PNG')
    return [f for f, _, _ in picked]
