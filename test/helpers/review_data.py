"""A tiny data set for the review page's tests: two shards of small frames, one written the
way `dataset from-bag` writes labels (label_source_* / label_confidence_*), one the way the
simulator does (no label keys), with values chosen so every filter has a known answer."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from multicam_drive.core.self_labels import SOURCES as LABEL_SOURCES

W, H = 64, 48
# the list `dataset from-bag` writes into meta.json, and the review page's default for a
# data set whose meta has none
SOURCES = list(LABEL_SOURCES)
BAG_FRAMES, SIM_FRAMES = 4, 3
# frame (of the from-bag shard) -> its confidence: 0.9 everywhere except one kind lowered
LOW = {1: ('bottom', 0.2), 3: ('intersection', 0.3)}


def _images(n: int, seed: int) -> np.ndarray:
    """Frames a person can tell apart: a bright 'road' below a horizon that moves per frame,
    the camera index as the red level."""
    rng = np.random.default_rng(seed)
    img = rng.integers(0, 40, (n, 3, H, W, 3), dtype=np.uint8)
    for i in range(n):
        img[i, :, H // 2 + i:, :, 1] = 160
        for c in range(3):
            img[i, c, :, :, 0] = 60 * (c + 1)
    return img


def _common(n: int, seed: int) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    return {
        'images': _images(n, seed),
        'bottom': rng.integers(H // 2, H - 4, (n, 3, W)).astype(np.int16),
        'intersection': (rng.random((n, 3)) < 0.3).astype(np.uint8),
        'steering': rng.uniform(-0.5, 0.5, n).astype(np.float32),
        'command': rng.integers(0, 3, n).astype(np.int8),
        'turn_ahead': np.zeros(n, np.uint8),
        'route_map': np.zeros((n, 50, 50), np.uint8),
        'speed': np.full(n, 0.8, np.float32),
        'pose': rng.normal(size=(n, 3)).astype(np.float32),
    }


def write_review_set(root: Path) -> Path:
    """The data set under ``root`` (returned); frames 0-3 from-bag, 4-6 simulator."""
    root.mkdir(parents=True, exist_ok=True)
    bag = _common(BAG_FRAMES, 1)
    n = BAG_FRAMES
    bag.update({
        'label_source_bottom': np.full((n, 3, W), SOURCES.index('driven'), np.uint8),
        'label_confidence_bottom': np.full((n, 3, W), 0.9, np.float32),
        'label_source_intersection': np.full((n, 3), SOURCES.index('path'), np.uint8),
        'label_confidence_intersection': np.full((n, 3), 0.9, np.float32),
        'label_source_steering': np.full(n, SOURCES.index('cmd_vel'), np.uint8),
        'label_confidence_steering': np.full(n, 0.9, np.float32),
        'label_source_command': np.full(n, SOURCES.index('path'), np.uint8),
        'label_confidence_command': np.full(n, 0.9, np.float32),
    })
    # frame 1: the left camera's line from the network, doubtful; frame 3: the right flag
    bag['label_source_bottom'][1, 0] = SOURCES.index('network')
    bag['label_confidence_bottom'][1, 0] = 0.2
    bag['label_confidence_intersection'][3, 2] = 0.3
    np.savez(root / 'shard_bag_000000.npz', **bag)
    np.savez(root / 'shard_simple_000001.npz', **_common(SIM_FRAMES, 2))
    meta = {'format': 'multicam_drive.dataset/1', 'width': W, 'height': H,
            'cameras': ['left', 'center', 'right'], 'commands': ['turn_left', 'go_forward',
                                                                 'turn_right'],
            'frames': BAG_FRAMES + SIM_FRAMES, 'labels': 'from_bag', 'label_sources': SOURCES,
            'shards': [{'file': 'shard_bag_000000.npz', 'seed': 0, 'scenario': 'bag',
                        'frames': BAG_FRAMES},
                       {'file': 'shard_simple_000001.npz', 'seed': 1, 'scenario': 'simple',
                        'frames': SIM_FRAMES}]}
    (root / 'meta.json').write_text(json.dumps(meta))
    return root
