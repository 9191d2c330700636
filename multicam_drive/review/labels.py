"""The review page's data: a data set's labels per frame, the filters, hand corrections and
the atomic shard rewrite. Plain numpy, no HTTP and no ROS, so every rule is tested directly.

A frame is addressed by its index over the whole set (shards in ``meta.json`` order, frames
in shard order). Per label kind K (``bottom``, ``intersection``, ``steering``, ``command``)
a shard may hold ``label_source_K`` (uint8 codes into ``meta['label_sources']``) and
``label_confidence_K`` (float32 in [0, 1]) of the label's own shape (docs/DATASET.md). A
shard without them (a simulator set) reads as source ``sim``, confidence 1.

A correction marks exactly the labels the person changed as source ``manual`` with
confidence 1: a dragged bottom-pixel line only in the columns dragged over, an intersection
flag only for the camera toggled. Training then tells hand labels from automatic ones, and
the filter stops listing a frame once its doubtful labels were looked at.
"""
from __future__ import annotations

import json
import os
import tempfile
import threading
import zipfile
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from multicam_drive.core.self_labels import LABEL_KINDS as KINDS
from multicam_drive.core.self_labels import SOURCES as DEFAULT_LABEL_SOURCES
from multicam_drive.sim.dataset import FORMAT

# DEFAULT_LABEL_SOURCES: the source names in code order, the list `dataset from-bag` writes
# into meta.json; used for a set whose meta.json has none (a simulator set), and meta.json's
# own list is read in preference whenever present
MANUAL = 'manual'
SIMULATOR = 'sim'
UNLABELLED = 'none'
# the label arrays a correction may change; turn_ahead follows command's source and confidence
EDITABLE = ('bottom', 'intersection', 'command', 'turn_ahead')
DEFAULT_THRESHOLD = 0.5
CACHED_SHARDS = 3           # whole shards (images included) kept in memory at once


class ReviewError(ValueError):
    """A request the data set cannot take: ``kind`` names the rule, the text says why."""

    def __init__(self, kind: str, msg: str):
        super().__init__(msg)
        self.kind = kind


def source_key(kind: str) -> str:
    return f'label_source_{kind}'


def confidence_key(kind: str) -> str:
    return f'label_confidence_{kind}'


@dataclass(frozen=True)
class FrameRef:
    index: int          # over the whole set
    shard: int          # position in meta['shards']
    row: int            # frame inside the shard


def frame_confidence(conf: dict[str, np.ndarray]) -> np.ndarray:
    """One confidence per frame for the low-confidence filter: the least confident label kind,
    where a camera's bottom-pixel line counts as the mean over its columns (one doubtful column
    at the image edge should not flag every frame) and the least confident camera counts.
    ``conf[K]``: the shard's ``label_confidence_K``, (N, ...)."""
    parts = [conf['bottom'].mean(axis=2).min(axis=1), conf['intersection'].min(axis=1),
             conf['steering'], conf['command']]
    return np.min(np.stack([np.asarray(p, np.float32) for p in parts]), axis=0)


def frame_sources(src: dict[str, np.ndarray], n_sources: int) -> np.ndarray:
    """(N, n_sources) bool: which sources any label of each frame comes from."""
    n = len(src['steering'])
    out = np.zeros((n, n_sources), bool)
    for kind in KINDS:
        codes = np.asarray(src[kind]).reshape(n, -1).astype(np.int64)
        rows = np.repeat(np.arange(n), codes.shape[1])
        out[rows, np.clip(codes.ravel(), 0, n_sources - 1)] = True
    return out


def select_frames(confidence: np.ndarray, sources: np.ndarray, label_sources: list[str],
                  below: float | None = None, source: str = '') -> np.ndarray:
    """Indices of the frames the filter shows: confidence below ``below`` (None: any), and
    any label from ``source`` (empty: any)."""
    keep = np.ones(len(confidence), bool)
    if below is not None:
        keep &= confidence < float(below)
    if source:
        if source not in label_sources:
            raise ReviewError('unknown_source', f'source {source!r} is not one of '
                              f'{", ".join(label_sources)}')
        keep &= sources[:, label_sources.index(source)]
    return np.flatnonzero(keep)


def load_npz(path: Path, keys: tuple[str, ...] | None = None) -> dict[str, np.ndarray]:
    """The arrays of a shard (``keys``: only those present of them), read without pickle: a
    data set never holds objects, and a file that does is refused, not run."""
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files if keys is None or k in keys}
    except FileNotFoundError:
        raise ReviewError('bad_shard', f'{path}: the shard meta.json lists is missing') from None
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
        raise ReviewError('bad_shard', f'{path}: not a readable shard ({exc})') from None


def _write_atomic(path: Path, mode: str, write) -> None:
    """Call ``write(file)`` so a reader (or a crash) sees the old file or the new one, never
    half of one: a temporary file in the same folder, flushed, then renamed over it."""
    fd, tmp = tempfile.mkstemp(prefix=f'.{path.name}.', suffix='.tmp', dir=path.parent)
    try:
        with os.fdopen(fd, mode) as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def save_npz_atomic(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """A shard, written atomically (:func:`_write_atomic`)."""
    _write_atomic(path, 'wb', lambda f: np.savez(f, **arrays))


def write_json_atomic(path: Path, obj: dict) -> None:
    """meta.json, written atomically (:func:`_write_atomic`)."""
    _write_atomic(path, 'w', lambda f: f.write(json.dumps(obj, indent=1)))


def default_labels(arrays: dict[str, np.ndarray], code: int) -> dict[str, np.ndarray]:
    """The label_* arrays of a shard that has none: every label from source ``code``,
    confidence 1 (the simulator's exact labels)."""
    out = {}
    for kind in KINDS:
        shape = arrays[kind].shape
        out[source_key(kind)] = np.full(shape, code, np.uint8)
        out[confidence_key(kind)] = np.ones(shape, np.float32)
    return out


class ReviewSet:
    """A data set opened for review. Thread-safe: the server's request threads share it."""

    def __init__(self, directory: str | Path):
        self.dir = Path(directory)
        meta_path = self.dir / 'meta.json'
        try:
            self.meta = json.loads(meta_path.read_text())
        except FileNotFoundError:
            raise ReviewError('no_dataset', f'{self.dir}: no meta.json (not a data set: '
                              'multicam-drive dataset or dataset from-bag writes one)') from None
        except json.JSONDecodeError as exc:
            raise ReviewError('bad_meta', f'{meta_path}: not JSON ({exc})') from None
        if self.meta.get('format') != FORMAT:
            raise ReviewError('bad_meta', f'{meta_path}: format {self.meta.get("format")!r} '
                              f'is not {FORMAT!r}')
        self.width, self.height = int(self.meta['width']), int(self.meta['height'])
        self.commands = list(self.meta.get('commands', ['turn_left', 'go_forward',
                                                        'turn_right']))
        self.cameras = list(self.meta.get('cameras', ['left', 'center', 'right']))
        self.label_sources = list(self.meta.get('label_sources', DEFAULT_LABEL_SOURCES))
        self.shards = list(self.meta['shards'])
        if not self.shards:
            raise ReviewError('empty', f'{self.dir}: the data set has no shards')
        self._lock = threading.RLock()
        self._cache: OrderedDict[int, dict[str, np.ndarray]] = OrderedDict()
        self._summary: list[tuple[np.ndarray, np.ndarray] | None] = [None] * len(self.shards)
        counts = [int(s['frames']) for s in self.shards]
        self._starts = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)

    # -- addressing ------------------------------------------------------------------------

    @property
    def frames(self) -> int:
        return int(self._starts[-1])

    def ref(self, index: int) -> FrameRef:
        if not 0 <= int(index) < self.frames:
            raise ReviewError('no_frame', f'frame {index} is not in the data set '
                              f'(0..{self.frames - 1})')
        shard = int(np.searchsorted(self._starts, int(index), side='right') - 1)
        return FrameRef(int(index), shard, int(index) - int(self._starts[shard]))

    def _path(self, shard: int) -> Path:
        return self.dir / self.shards[shard]['file']

    def code(self, name: str) -> int:
        """The code of source ``name``; 'manual' and 'sim' are added to the list when absent."""
        if name not in self.label_sources:
            self.label_sources.append(name)
        return self.label_sources.index(name)

    # -- reading ---------------------------------------------------------------------------

    def _arrays(self, shard: int) -> dict[str, np.ndarray]:
        with self._lock:
            if shard in self._cache:
                self._cache.move_to_end(shard)
                return self._cache[shard]
            arrays = load_npz(self._path(shard))
            n = int(self.shards[shard]['frames'])
            for kind in ('images', *KINDS):
                if kind not in arrays:
                    raise ReviewError('bad_shard', f'{self._path(shard)}: no {kind!r} array')
                if len(arrays[kind]) != n:
                    raise ReviewError('bad_shard', f'{self._path(shard)}: {kind} has '
                                      f'{len(arrays[kind])} frames, meta.json says {n}')
            self._cache[shard] = arrays
            while len(self._cache) > CACHED_SHARDS:
                self._cache.popitem(last=False)
            return arrays

    def _labels_of(self, arrays: dict[str, np.ndarray]) -> tuple[dict, dict]:
        """(sources, confidences) per kind; a shard without them: sim, 1."""
        src, conf = {}, {}
        for kind in KINDS:
            if source_key(kind) in arrays and confidence_key(kind) in arrays:
                src[kind] = arrays[source_key(kind)]
                conf[kind] = arrays[confidence_key(kind)]
                for key, arr in ((source_key(kind), src[kind]),
                                 (confidence_key(kind), conf[kind])):
                    if arr.shape != arrays[kind].shape:
                        raise ReviewError('bad_shard', f'{key} has shape {arr.shape}, '
                                          f'{kind} {arrays[kind].shape}')
            else:
                src[kind] = np.full(arrays[kind].shape, self.code(SIMULATOR), np.uint8)
                conf[kind] = np.ones(arrays[kind].shape, np.float32)
        return src, conf

    def _shard_summary(self, shard: int) -> tuple[np.ndarray, np.ndarray]:
        """(frame confidence (n,), frame sources (n, n_sources)) of one shard, reading only its
        label arrays (np.load reads an npz member on access), so the filter over a large set
        never loads its images."""
        with self._lock:
            cached = self._summary[shard]
            if cached is not None and cached[1].shape[1] == len(self.label_sources):
                return cached
            if shard in self._cache:
                arrays = self._cache[shard]
            else:
                arrays = load_npz(self._path(shard), (
                    *KINDS, *(source_key(k) for k in KINDS), *(confidence_key(k) for k in KINDS)))
                missing = [k for k in KINDS if k not in arrays]
                if missing:
                    raise ReviewError('bad_shard', f'{self._path(shard)}: no '
                                      f'{", ".join(missing)} array')
            src, conf = self._labels_of(arrays)
            out = (frame_confidence(conf), frame_sources(src, len(self.label_sources)))
            self._summary[shard] = out
            return out

    def list_frames(self, below: float | None = None, source: str = '') -> dict:
        """The frames the filter shows, with each one's confidence, in set order."""
        with self._lock:
            confs, srcs = [], []
            for shard in range(len(self.shards)):
                c, s = self._shard_summary(shard)
                confs.append(c)
                srcs.append(s)
            n_src = len(self.label_sources)
            sources = np.concatenate([np.pad(s, ((0, 0), (0, n_src - s.shape[1])))
                                      for s in srcs])
            confidence = np.concatenate(confs)
            picked = select_frames(confidence, sources, self.label_sources, below, source)
            return {'total': self.frames, 'frames': picked.tolist(),
                    'confidence': [round(float(confidence[i]), 4) for i in picked]}

    def image(self, index: int, camera: int) -> np.ndarray:
        """RGB (H, W, 3) of one camera of one frame."""
        if not 0 <= int(camera) < 3:
            raise ReviewError('no_camera', f'camera {camera} is not 0 (left), 1 (center) '
                              'or 2 (right)')
        ref = self.ref(index)
        return self._arrays(ref.shard)['images'][ref.row, int(camera)]

    def frame(self, index: int) -> dict:
        """Everything the page shows of one frame (JSON-ready)."""
        ref = self.ref(index)
        with self._lock:
            arrays = self._arrays(ref.shard)
            src, conf = self._labels_of(arrays)
            r = ref.row
            conf_now = frame_confidence({k: v[r:r + 1] for k, v in conf.items()})[0]
            info = self.shards[ref.shard]
            return {
                'index': ref.index, 'shard': info['file'], 'row': r,
                'scenario': info.get('scenario', ''), 'seed': info.get('seed'),
                'bottom': arrays['bottom'][r].astype(int).tolist(),
                'intersection': arrays['intersection'][r].astype(int).tolist(),
                'command': int(arrays['command'][r]),
                'turn_ahead': int(arrays['turn_ahead'][r]) if 'turn_ahead' in arrays else 0,
                'steering': round(float(arrays['steering'][r]), 4),
                'source': {k: np.asarray(src[k][r]).astype(int).tolist() for k in KINDS},
                'confidence': {k: np.round(np.asarray(conf[k][r], np.float64), 3).tolist()
                               for k in KINDS},
                'frame_confidence': round(float(conf_now), 4),
            }

    def describe(self) -> dict:
        return {'dir': str(self.dir), 'frames': self.frames, 'width': self.width,
                'height': self.height, 'cameras': self.cameras, 'commands': self.commands,
                'label_sources': self.label_sources, 'manual': self.code(MANUAL),
                'min_row': self.height // 4, 'max_row': self.height - 1,
                'threshold': DEFAULT_THRESHOLD, 'labels': self.meta.get('labels', 'simulator')}

    # -- correcting ------------------------------------------------------------------------

    def _check_edit(self, edit: dict) -> dict:
        """The edit as arrays, every value checked; ReviewError names the first bad one."""
        unknown = sorted(set(edit) - {*EDITABLE, 'accept'})
        if unknown:
            raise ReviewError('unknown_field', f'cannot edit {", ".join(unknown)}; editable: '
                              f'{", ".join(EDITABLE)} (and accept)')
        out: dict = {}
        if 'bottom' in edit:
            # {camera: {column: row}}: only the columns a person dragged over
            cols = edit['bottom']
            if not isinstance(cols, dict):
                raise ReviewError('bad_bottom', 'bottom must map camera -> {column: row}')
            out['bottom'] = {}
            for cam, rows in cols.items():
                c = _int(cam, 'bottom camera', 0, 2)
                if not isinstance(rows, dict):
                    raise ReviewError('bad_bottom', f'bottom[{cam}] must map column -> row')
                out['bottom'][c] = {_int(col, 'bottom column', 0, self.width - 1):
                                    _int(row, 'bottom row', self.height // 4, self.height - 1)
                                    for col, row in rows.items()}
        if 'intersection' in edit:
            flags = edit['intersection']
            if not isinstance(flags, dict):
                raise ReviewError('bad_intersection', 'intersection must map camera -> 0 | 1')
            out['intersection'] = {_int(c, 'intersection camera', 0, 2):
                                   _int(v, 'intersection flag', 0, 1) for c, v in flags.items()}
        if 'command' in edit:
            out['command'] = _int(edit['command'], 'command', 0, len(self.commands) - 1)
        if 'turn_ahead' in edit:
            out['turn_ahead'] = _int(edit['turn_ahead'], 'turn_ahead', 0, 1)
        if 'accept' in edit:
            if not isinstance(edit['accept'], bool):
                raise ReviewError('bad_accept', 'accept must be true or false')
            out['accept'] = edit['accept']
        if not out:
            raise ReviewError('empty_edit', 'the edit changes nothing')
        return out

    def apply(self, index: int, edit: dict) -> dict:
        """Apply a person's correction to one frame and save its shard; returns the frame."""
        ref = self.ref(index)
        checked = self._check_edit(edit)
        with self._lock:
            arrays = dict(self._arrays(ref.shard))
            had_labels = all(source_key(k) in arrays for k in KINDS)
            manual = self.code(MANUAL)
            if not had_labels:
                arrays.update(default_labels(arrays, self.code(SIMULATOR)))
            changed = {k: arrays[k].copy() for k in
                       (*EDITABLE, *(source_key(k) for k in KINDS),
                        *(confidence_key(k) for k in KINDS)) if k in arrays}
            r = ref.row
            if 'turn_ahead' in checked and 'turn_ahead' not in changed:
                changed['turn_ahead'] = np.zeros(len(arrays['command']), np.uint8)

            def mark(kind, where=()):
                changed[source_key(kind)][(r, *where)] = manual
                changed[confidence_key(kind)][(r, *where)] = 1.0

            if checked.get('accept'):
                # an unlabelled value (source none) is a placeholder, nothing to accept: it
                # stays unlabelled until a person sets it
                unlabelled = self.code(UNLABELLED)
                for kind in KINDS:
                    src, conf = changed[source_key(kind)], changed[confidence_key(kind)]
                    keep = src[r] != unlabelled
                    src[r] = np.where(keep, manual, src[r])
                    conf[r] = np.where(keep, 1.0, conf[r])
            for cam, cols in checked.get('bottom', {}).items():
                idx = np.fromiter(cols.keys(), np.int64)
                changed['bottom'][r, cam, idx] = np.fromiter(cols.values(), np.int64)
                mark('bottom', (cam, idx))
            for cam, flag in checked.get('intersection', {}).items():
                changed['intersection'][r, cam] = flag
                mark('intersection', (cam,))
            if 'command' in checked:
                changed['command'][r] = checked['command']
                mark('command')
            if 'turn_ahead' in checked:
                changed['turn_ahead'][r] = checked['turn_ahead']
                mark('command')
            arrays.update(changed)
            save_npz_atomic(self._path(ref.shard), arrays)
            self._cache[ref.shard] = arrays
            self._summary[ref.shard] = None
            if self.meta.get('label_sources') != self.label_sources:
                self.meta['label_sources'] = list(self.label_sources)
                write_json_atomic(self.dir / 'meta.json', self.meta)
            return self.frame(index)


def _int(value, what: str, lo: int, hi: int) -> int:
    """``value`` as an int in [lo, hi] (JSON object keys arrive as strings)."""
    try:
        if isinstance(value, bool) or (isinstance(value, float) and not value.is_integer()):
            raise ValueError
        v = int(value)
    except (TypeError, ValueError):
        raise ReviewError(f'bad_{what.split()[0]}', f'{what} {value!r} is not an integer'
                          ) from None
    if not lo <= v <= hi:
        raise ReviewError(f'bad_{what.split()[0]}', f'{what} {v} is outside [{lo}, {hi}]')
    return v
