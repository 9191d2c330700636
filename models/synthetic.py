"""A tiny synthetic data set in the exact `multicam_drive.dataset/1` format, for tests and
smoke runs only (the real data comes from the simulator, ``multicam-drive dataset``).

The images carry learnable cues: ground (grey) below each column's bottom-pixel row and a
reddish wall above it, a white lane stripe on the center camera whose offset encodes the
steering, a green patch where a side has an intersection; the route map is a path that turns
left, goes straight or turns right with the command.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from multicam_drive.models import COMMANDS, ROUTE_MAP_SIZE
from multicam_drive.models.data import FORMAT


def _route_map(command: int, size: int, rng: np.random.Generator) -> np.ndarray:
    m = np.zeros((size, size), np.uint8)
    c = size // 2 + int(rng.integers(-2, 3))
    turn_row = size // 2 + int(rng.integers(-6, 4))
    m[turn_row:, c - 1:c + 2] = 1
    if command == 0:
        m[turn_row - 1:turn_row + 2, :c + 1] = 1
    elif command == 2:
        m[turn_row - 1:turn_row + 2, c:] = 1
    else:
        m[:turn_row, c - 1:c + 2] = 1
    return m


def _frame(rng: np.random.Generator, width: int, height: int, size: int):
    h4 = height // 4
    bottom = np.empty((3, width), np.int16)
    images = np.empty((3, height, width, 3), np.uint8)
    inter = (rng.random(3) < 0.3).astype(np.uint8)
    steering = np.float32(np.clip(rng.normal(0, 0.4), -1, 1))
    rows = np.arange(height)[:, None]
    for cam in range(3):
        k = int(rng.integers(1, 4))
        knots = rng.integers(h4, height, size=k + 1)
        edges = np.linspace(0, width, k + 2).astype(int)
        b = np.full(width, h4, np.int16)
        for i in range(k + 1):
            b[edges[i]:edges[i + 1]] = knots[i] if rng.random() < 0.6 else h4
        bottom[cam] = b
        img = np.empty((height, width, 3), np.uint8)
        wall = rows <= b[None, :]
        img[:] = (110, 110, 110)
        img[wall] = (170, 60, 50)
        img[:h4] = (120, 160, 220)
        img[wall & (rows < h4)] = (170, 60, 50)
        if cam == 1:
            x = int(width / 2 - steering * width / 3)
            img[height * 3 // 4:, max(0, x - 2):x + 3] = 255
        if inter[cam]:
            img[height - height // 5:, width // 3:2 * width // 3] = (40, 200, 40)
        images[cam] = np.clip(img.astype(np.int16) + rng.integers(-8, 9, img.shape), 0, 255)
    command = int(rng.integers(0, 3))
    return images, bottom, inter, steering, command, _route_map(command, size, rng)


def make_synthetic_dataset(root: str | Path, seeds=(1, 2, 3, 4, 5), frames: int = 8,
                           width: int = 160, height: int = 128, scenario: str = 'simple',
                           rng_seed: int = 0, stereo: bool = False) -> Path:
    """Write ``len(seeds)`` shards of ``frames`` frames each into ``root``; returns ``root``.
    ``stereo`` adds the optional ``stereo`` pair: the center image shifted 2 px each way."""
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    size = ROUTE_MAP_SIZE
    entries = []
    for seed in seeds:
        rng = np.random.default_rng([rng_seed, seed])
        parts = [_frame(rng, width, height, size) for _ in range(frames)]
        name = f'shard_{scenario}_{seed:06d}.npz'
        images = np.stack([p[0] for p in parts])
        extra = {}
        if stereo:
            extra['stereo'] = np.stack([np.roll(images[:, 1], 2, axis=2),
                                        np.roll(images[:, 1], -2, axis=2)], axis=1)
        np.savez(root / name, **extra,
                 images=images,
                 bottom=np.stack([p[1] for p in parts]),
                 intersection=np.stack([p[2] for p in parts]),
                 steering=np.array([p[3] for p in parts], np.float32),
                 command=np.array([p[4] for p in parts], np.int8),
                 route_map=np.stack([p[5] for p in parts]),
                 speed=np.full(frames, 0.8, np.float32),
                 pose=np.zeros((frames, 3), np.float32))
        entries.append({'file': name, 'seed': int(seed), 'scenario': scenario, 'frames': frames})
    meta = {'format': FORMAT, 'width': width, 'height': height,
            'cameras': ['left', 'center', 'right'], 'camera_yaws_deg': [60, 0, -60],
            'hfov_deg': 60, 'route_map_size': size, 'route_map_ego_row': size // 2,
            'commands': list(COMMANDS),
            'frames': frames * len(seeds), 'shards': entries}
    (root / 'meta.json').write_text(json.dumps(meta, indent=1))
    return root
