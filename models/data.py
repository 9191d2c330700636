"""Reading a `multicam_drive.dataset/1` folder (docs/DATASET.md) for training and evaluation.

Plain numpy. Shards are uncompressed ``.npz`` files; their ``images`` arrays are memory-mapped
straight out of the zip member (no copy into RAM), the small label arrays are loaded. The
validation split is by world seed (whole shards), never by frame.
"""
from __future__ import annotations

import json
import math
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from multicam_drive.core.e2e import labels, spec
from multicam_drive.models.errors import DatasetError

FORMAT = 'multicam_drive.dataset/1'
CAMERAS = ('left', 'center', 'right')
LEFT, CENTER, RIGHT = 0, 1, 2
LABEL_KEYS = ('bottom', 'intersection', 'steering', 'command', 'route_map')


def load_npz_mmap(path: Path, mmap_keys: tuple[str, ...] = ('images',)) -> dict[str, np.ndarray]:
    """Arrays of an ``np.savez`` file; members in ``mmap_keys`` are memory-mapped read-only
    when stored uncompressed (else loaded)."""
    out: dict[str, np.ndarray] = {}
    try:
        with zipfile.ZipFile(path) as zf, open(path, 'rb') as fh:
            for info in zf.infolist():
                key = info.filename[:-4] if info.filename.endswith('.npy') else info.filename
                if key in mmap_keys and info.compress_type == zipfile.ZIP_STORED:
                    fh.seek(info.header_offset)
                    local = fh.read(30)
                    name_len = int.from_bytes(local[26:28], 'little')
                    extra_len = int.from_bytes(local[28:30], 'little')
                    fh.seek(info.header_offset + 30 + name_len + extra_len)
                    version = np.lib.format.read_magic(fh)
                    read_header = (np.lib.format.read_array_header_1_0 if version == (1, 0)
                                   else np.lib.format.read_array_header_2_0)
                    shape, fortran, dtype = read_header(fh)
                    out[key] = np.memmap(path, dtype=dtype, mode='r', offset=fh.tell(),
                                         shape=shape, order='F' if fortran else 'C')
                else:
                    with zf.open(info) as member:
                        out[key] = np.lib.format.read_array(member, allow_pickle=False)
    except (OSError, zipfile.BadZipFile, ValueError, EOFError) as exc:
        raise DatasetError(f'{path}: not a readable .npz shard ({exc})') from None
    return out


@dataclass
class Shard:
    """One episode of one world seed."""

    file: Path
    seed: int
    scenario: str
    arrays: dict[str, np.ndarray] = field(repr=False)

    @property
    def frames(self) -> int:
        return int(self.arrays['steering'].shape[0])


class Dataset:
    """An opened data set folder: ``meta``, ``width``, ``height`` and the list of ``shards``."""

    def __init__(self, root: str | Path):
        self.root = Path(root)
        meta_path = self.root / 'meta.json'
        try:
            self.meta = json.loads(meta_path.read_text())
        except FileNotFoundError:
            raise DatasetError(f'{meta_path}: no such file (expected a '
                               f'{FORMAT} data set folder)') from None
        except (OSError, ValueError) as exc:
            raise DatasetError(f'{meta_path}: not readable JSON ({exc})') from None
        if self.meta.get('format') != FORMAT:
            raise DatasetError(f'{meta_path}: format is {self.meta.get("format")!r}, '
                               f'expected {FORMAT!r}')
        try:
            self.width = int(self.meta['width'])
            self.height = int(self.meta['height'])
            self.map_size = int(self.meta.get('route_map_size', 50))
            # the vehicle's row in the route crop (data sets written before the key: the
            # simulator's 35)
            self.map_ego_row = float(self.meta.get('route_map_ego_row', 35))
            entries = list(self.meta['shards'])
        except (KeyError, TypeError, ValueError) as exc:
            raise DatasetError(f'{meta_path}: missing or bad field {exc}') from None
        if not entries:
            raise DatasetError(f'{meta_path}: "shards" is empty')
        self.shards = [self._open_shard(e) for e in entries]

    def _open_shard(self, entry: dict) -> Shard:
        path = self.root / entry['file']
        arrays = load_npz_mmap(path, ('images', 'stereo'))
        n = arrays.get('steering', np.zeros(0)).shape[0]
        h, w, s = self.height, self.width, self.map_size
        expected = {'images': ((n, 3, h, w, 3), np.uint8), 'bottom': ((n, 3, w), None),
                    'intersection': ((n, 3), None), 'steering': ((n,), None),
                    'command': ((n,), None), 'route_map': ((n, s, s), None)}
        for key, (shape, dtype) in expected.items():
            a = arrays.get(key)
            if a is None:
                raise DatasetError(f'{path}: array {key!r} missing')
            if a.shape != shape or (dtype is not None and a.dtype != dtype):
                raise DatasetError(f'{path}: array {key!r} has shape {a.shape} dtype {a.dtype},'
                                   f' expected {shape}' + (f' {np.dtype(dtype)}' if dtype else ''))
        if 'turn_ahead' in arrays and arrays['turn_ahead'].shape != (n,):
            raise DatasetError(f"{path}: array 'turn_ahead' has shape "
                               f"{arrays['turn_ahead'].shape}, expected {(n,)}")
        return Shard(path, int(entry['seed']), str(entry.get('scenario', '')), arrays)

    @property
    def seeds(self) -> list[int]:
        return sorted({s.seed for s in self.shards})

    def subset(self, seeds) -> Split:
        """The frames of every shard whose world seed is in ``seeds``."""
        wanted = set(int(s) for s in seeds)
        return Split([s for s in self.shards if s.seed in wanted], self.width, self.height,
                     self.map_ego_row, self.meta.get('label_sources'))


def split_seeds(seeds: list[int], val_fraction: float = 0.2,
                seed: int = 0) -> tuple[list[int], list[int]]:
    """Split world seeds into (train, val); ``val_fraction`` of them (at least one when there
    are two or more) go to validation, chosen reproducibly from ``seed``."""
    seeds = sorted(set(int(s) for s in seeds))
    if len(seeds) < 2 or val_fraction <= 0:
        return seeds, []
    n_val = min(len(seeds) - 1, max(1, int(math.ceil(val_fraction * len(seeds) - 1e-9))))
    order = np.random.default_rng(seed).permutation(len(seeds))
    val = sorted(seeds[i] for i in order[:n_val])
    return [s for s in seeds if s not in val], val


class Split:
    """Frames of a set of shards: labels concatenated in memory, images fetched on demand."""

    def __init__(self, shards: list[Shard], width: int, height: int, map_ego_row: float,
                 label_sources: list[str] | None = None):
        from multicam_drive.models.label_weights import label_weights

        self.shards = shards
        self.width, self.height = width, height
        self.map_ego_row = map_ego_row
        self.seeds = sorted({s.seed for s in shards})
        if shards:
            self.labels = {k: np.concatenate([np.asarray(s.arrays[k]) for s in shards])
                           for k in LABEL_KEYS}
            # optional (older data sets lack it): all 0
            self.labels['turn_ahead'] = np.concatenate(
                [np.asarray(s.arrays['turn_ahead'], np.uint8) if 'turn_ahead' in s.arrays
                 else np.zeros(s.frames, np.uint8) for s in shards])
            self._shard_of = np.concatenate(
                [np.full(s.frames, i, np.int32) for i, s in enumerate(shards)])
            self._local = np.concatenate([np.arange(s.frames, dtype=np.int64) for s in shards])
            # per label kind, how much each label counts in training (models/label_weights.py)
            per = [label_weights(s.arrays, s.frames, width, label_sources, str(s.file))
                   for s in shards]
            self.weights = {k: np.concatenate([p[k] for p in per]) for k in per[0]}
        else:
            self.weights = {}
            self.labels = {}
            self._shard_of = np.zeros(0, np.int32)
            self._local = np.zeros(0, np.int64)

    def __len__(self) -> int:
        return int(self._shard_of.shape[0])

    def concat(self, key: str) -> np.ndarray:
        """Every shard's (small) array ``key`` concatenated in frame order (e.g. ``speed``);
        DatasetError naming the shard when one lacks it."""
        for shard in self.shards:
            if key not in shard.arrays:
                raise DatasetError(f'{shard.file}: array {key!r} missing')
        return np.concatenate([np.asarray(s.arrays[key]) for s in self.shards])

    def frame_arrays(self, key: str, frames: np.ndarray) -> np.ndarray:
        """Rows ``frames`` of every shard's array ``key`` (e.g. ``speed``, ``stereo``),
        stacked; DatasetError naming the shard when one lacks it."""
        rows = []
        for f in np.asarray(frames, dtype=np.int64):
            shard = self.shards[self._shard_of[f]]
            if key not in shard.arrays:
                raise DatasetError(f'{shard.file}: array {key!r} missing')
            rows.append(shard.arrays[key][self._local[f]])
        return np.stack(rows) if rows else np.zeros(0)

    def images(self, frames: np.ndarray, cams: np.ndarray) -> np.ndarray:
        """uint8 (B, H, W, 3) images for frame indices ``frames`` and camera indices ``cams``."""
        out = np.empty((len(frames), self.height, self.width, 3), np.uint8)
        for j, (f, c) in enumerate(zip(frames, cams)):
            out[j] = self.shards[self._shard_of[f]].arrays['images'][self._local[f], c]
        return out


# ------------------------------------------- what an end-to-end policy reads

def load_frames(split, name: str, frames: np.ndarray) -> np.ndarray:
    """uint8 (B, ncam, H, W, 3) images of ``frames`` in the policy's camera order."""
    frames = np.asarray(frames, dtype=np.int64)
    cams = spec(name).cameras
    if cams == ('stereo_left', 'stereo_right'):
        try:
            return split.frame_arrays('stereo', frames)
        except DatasetError as exc:
            raise DatasetError(f'{exc} ({name} needs the forward stereo pair: make the data set '
                               'with multicam-drive dataset --stereo)') from None
    return np.stack([split.images(frames, np.full(len(frames), CAMERAS.index(c)))
                     for c in cams], axis=1)


def split_targets(split, name: str) -> dict[str, np.ndarray]:
    """``multicam_drive.core.e2e.labels`` of every frame of ``split``."""
    arrays = {k: split.labels[k] for k in ('steering', 'command', 'bottom')}
    arrays['height'] = split.height
    if name in ('mve2e', 'five_action'):
        arrays['speed'] = split.concat('speed')
    return labels(name, arrays)
