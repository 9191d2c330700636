"""Reading the trajectory file ``sim_vehicle`` writes for an episode: a leaf module, so the
benchmark report reads trajectories without importing the benchmark runner."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np


def read_trajectory(path: Path) -> np.ndarray | None:
    """(N, 4) t, x, y, yaw from sim_vehicle's trajectory file (JSON lines ``{"episode", "t",
    "x", "y", "yaw"}``, JSON or NPZ), else None."""
    try:
        if path.suffix == '.npz':
            with np.load(path) as z:
                d = {k: z[k] for k in z.files}
        else:       # JSON, or JSON lines (one per episode): the last episode's
            lines = path.read_text().strip().splitlines()
            d = json.loads(lines[-1])
    except (OSError, ValueError, IndexError):
        return None
    if isinstance(d, dict) and 'samples' in d:
        d = d['samples']
    if isinstance(d, dict):
        if all(k in d for k in ('x', 'y')):
            n = len(d['x'])
            cols = [d.get('t', np.arange(n)), d['x'], d['y'], d.get('yaw', np.zeros(n))]
            return np.asarray(np.stack([np.asarray(c, np.float64) for c in cols], 1))
        for key in ('trajectory', 'txyy', 'pose'):
            if key in d:
                d = d[key]
                break
    a = np.asarray(d, dtype=np.float64)
    return a if a.ndim == 2 and a.shape[1] >= 3 else None
