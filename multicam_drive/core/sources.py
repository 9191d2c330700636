"""Frame sources and frame plumbing for the camera nodes (ROS-free).

* :func:`prepare_frame` - optional centre crop to the model aspect, then ``cv2.INTER_AREA``
  resize to the model size.
* :class:`LatestSlot` - a thread-safe latest-only slot: a writer overwrites, a reader takes
  the newest; frames overwritten before being taken are counted as dropped.
* :func:`open_source` - a V4L2 device (``/dev/videoN``), a video file or an image folder
  (sorted files, paced at ``rate_hz``, optionally looping) as a :class:`FrameSource`.
* :class:`CaptureThread` - reads a source as fast as it delivers (paced for files) into a
  slot, stamping each frame with the capture time.
* :class:`TripleMatcher` - groups left/center/right frames whose stamps match (exactly or
  within a tolerance) for one batched inference.
"""
from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

IMAGE_SUFFIXES = ('.png', '.jpg', '.jpeg', '.bmp', '.ppm', '.pgm', '.tif', '.tiff', '.webp')
VIDEO_SUFFIXES = ('.mp4', '.avi', '.mkv', '.mov', '.webm', '.m4v', '.mpg', '.mpeg')


class SourceError(ValueError):
    """A local source cannot be opened or a frame cannot be read. ``kind`` tags the fault."""

    def __init__(self, kind: str, message: str):
        super().__init__(message)
        self.kind = kind


def crop_box(w: int, h: int, width: int, height: int) -> tuple[int, int, int, int]:
    """(x0, y0, cw, ch): the centred window of a ``w`` x ``h`` frame with the aspect of
    ``width`` x ``height`` (the whole frame when it has it already). camera_ingest moves the
    camera_info's principal point by the same window."""
    want = width / height
    if w / h > want:              # too wide: cut the sides
        cw = max(1, int(round(h * want)))
        return (w - cw) // 2, 0, cw, h
    if w / h < want:              # too tall: cut top and bottom
        ch = max(1, int(round(w / want)))
        return 0, (h - ch) // 2, w, ch
    return 0, 0, w, h


def prepare_frame(rgb: np.ndarray, width: int, height: int, crop: bool = False) -> np.ndarray:
    """Model input from an HxWx3 frame: centre crop to ``width/height`` aspect (if ``crop``,
    :func:`crop_box`), then INTER_AREA resize to ``width`` x ``height``. Returns a
    C-contiguous uint8 array."""
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise SourceError('shape', f'frame: expected uint8 (H, W, 3), got {rgb.dtype} '
                                   f'{rgb.shape}')
    h, w = rgb.shape[:2]
    if crop:
        x0, y0, cw, ch = crop_box(w, h, width, height)
        rgb = rgb[y0:y0 + ch, x0:x0 + cw]
    if rgb.shape[1] != width or rgb.shape[0] != height:
        rgb = cv2.resize(rgb, (width, height), interpolation=cv2.INTER_AREA)
    return np.ascontiguousarray(rgb)


class SequenceGaps:
    """Frames lost between a publisher and us: the gaps in its publication sequence numbers
    (DDS numbers each writer's samples 1, 2, ...). A lower number than the last one is a
    restarted publisher and starts a new baseline, not a gap."""

    def __init__(self):
        self.missed = 0
        self._last: int | None = None

    def add(self, seq: int | None) -> None:
        """One received sample's number (None or 0: unknown, ignored)."""
        if not seq:
            return
        if self._last is not None and seq > self._last + 1:
            self.missed += seq - self._last - 1
        self._last = seq


class LatestSlot:
    """Latest-only hand-over between a capture thread and a publisher."""

    def __init__(self):
        self._lock = threading.Lock()
        self._item: tuple[Any, int] | None = None
        self.written = 0
        self.taken = 0
        self.dropped = 0

    def put(self, frame: Any, stamp_ns: int) -> None:
        """Store a frame; an untaken older frame is dropped (counted)."""
        with self._lock:
            if self._item is not None:
                self.dropped += 1
            self._item = (frame, int(stamp_ns))
            self.written += 1

    def take(self) -> tuple[Any, int] | None:
        """The newest (frame, stamp_ns) not yet taken, or None."""
        with self._lock:
            item, self._item = self._item, None
            if item is not None:
                self.taken += 1
            return item


class FrameSource:
    """A local source of RGB frames. ``read()`` -> HxWx3 uint8 RGB, or None at the end;
    raises SourceError for a bad frame (the caller skips it). ``period`` = pacing (s), 0 for a
    device that paces itself."""

    period: float = 0.0
    name: str = ''

    def read(self) -> np.ndarray | None:
        raise NotImplementedError

    def close(self) -> None:
        """Release the device or file."""


class FolderSource(FrameSource):
    """Sorted image files of a folder, paced at ``rate_hz``; ``loop`` restarts at the end."""

    def __init__(self, folder: str | Path, rate_hz: float, loop: bool = False):
        self.folder = Path(folder)
        self.files = sorted(p for p in self.folder.iterdir()
                            if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES)
        if not self.files:
            raise SourceError('open', f'{self.folder}: no image files '
                                      f'({", ".join(IMAGE_SUFFIXES)})')
        if not rate_hz > 0:
            raise SourceError('open', f'rate_hz must be > 0 for an image folder, got {rate_hz}')
        self.period = 1.0 / rate_hz
        self.loop = loop
        self.index = 0
        self.name = str(self.folder)

    def read(self) -> np.ndarray | None:
        if self.index >= len(self.files):
            if not self.loop:
                return None
            self.index = 0
        path = self.files[self.index]
        self.index += 1
        bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if bgr is None:
            raise SourceError('decode', f'{path}: not a readable image')
        return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


class CaptureSource(FrameSource):
    """A video file or a V4L2 device through ``cv2.VideoCapture``."""

    def __init__(self, spec: str, rate_hz: float, loop: bool = False, device: bool = False):
        self.spec, self.loop, self.device, self.name = spec, loop, device, spec
        api = cv2.CAP_V4L2 if device else cv2.CAP_ANY
        self.cap = cv2.VideoCapture(spec, api)
        if not self.cap.isOpened():
            raise SourceError('open', f'{spec}: cannot open as a '
                                      f'{"V4L2 device" if device else "video file"}')
        if device:
            self.period = 0.0   # the driver paces frames; we take the newest
        else:
            fps = float(self.cap.get(cv2.CAP_PROP_FPS) or 0.0)
            rate = rate_hz if rate_hz > 0 else fps
            self.period = 1.0 / rate if rate > 0 else 1.0 / 30.0

    def read(self) -> np.ndarray | None:
        ok, bgr = self.cap.read()
        if not ok and self.loop and not self.device:
            self.cap.set(cv2.CAP_PROP_POS_FRAMES, 0)
            ok, bgr = self.cap.read()
        if not ok:
            if self.device:
                raise SourceError('read', f'{self.spec}: device returned no frame')
            return None
        if bgr is None or bgr.ndim != 3 or bgr.shape[2] != 3:
            raise SourceError('decode', f'{self.spec}: frame has shape '
                                        f'{None if bgr is None else bgr.shape}')
        return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)

    def close(self) -> None:
        self.cap.release()


def open_source(spec: str, rate_hz: float = 30.0, loop: bool = False) -> FrameSource:
    """A V4L2 device path (``/dev/video*``), an image folder or a video file."""
    path = Path(spec)
    if spec.startswith('/dev/video'):
        return CaptureSource(spec, rate_hz, loop, device=True)
    if path.is_dir():
        return FolderSource(path, rate_hz, loop)
    if path.is_file():
        return CaptureSource(spec, rate_hz, loop, device=False)
    raise SourceError('open', f'{spec}: no such device, folder or video file')


class CaptureThread(threading.Thread):
    """Reads ``source`` into ``slot`` until stopped or the source ends.

    ``clock_ns()`` stamps each frame at capture; ``transform(rgb)`` (e.g. prepare_frame) runs
    in this thread; ``on_fault(kind, message)`` is called for each bad frame (skipped).
    """

    def __init__(self, source: FrameSource, slot: LatestSlot, clock_ns: Callable[[], int],
                 transform: Callable[[np.ndarray], np.ndarray] | None = None,
                 on_fault: Callable[[str, str], None] | None = None):
        super().__init__(daemon=True, name=f'capture:{source.name}')
        self.source, self.slot, self.clock_ns = source, slot, clock_ns
        self.transform = transform
        self.on_fault = on_fault
        self.stop_event = threading.Event()
        self.ended = False
        self.faults = 0

    def run(self) -> None:
        next_t = time.monotonic()
        try:
            while not self.stop_event.is_set():
                if self.source.period > 0:
                    delay = next_t - time.monotonic()
                    if delay > 0 and self.stop_event.wait(delay):
                        break
                    next_t = max(next_t + self.source.period, time.monotonic() - 1.0)
                try:
                    frame = self.source.read()
                    if frame is None:
                        self.ended = True
                        break
                    stamp = self.clock_ns()
                    if self.transform is not None:
                        frame = self.transform(frame)
                except SourceError as exc:
                    self.faults += 1
                    if self.on_fault is not None:
                        self.on_fault(exc.kind, str(exc))
                    if self.source.period <= 0:
                        self.stop_event.wait(0.05)   # a failing device: do not spin
                    continue
                self.slot.put(frame, stamp)
        finally:
            self.source.close()

    def stop(self, timeout: float = 2.0) -> None:
        self.stop_event.set()
        self.join(timeout)


@dataclass
class _Pending:
    stamp_ns: int
    item: Any


class TripleMatcher:
    """Match one frame per camera (``names``) by stamp, within ``tolerance_ns``.

    ``add(name, stamp_ns, item)`` returns ``{name: (stamp_ns, item)}`` when a complete set
    is available (the newest complete set; older pending frames are discarded), else None.
    Each camera keeps at most ``depth`` pending frames.
    """

    def __init__(self, names: tuple[str, ...] = ('left', 'center', 'right'),
                 tolerance_ns: int = 0, depth: int = 4):
        self.names = tuple(names)
        self.tolerance_ns = int(tolerance_ns)
        self.pending: dict[str, deque[_Pending]] = {n: deque(maxlen=depth) for n in self.names}
        self.matched = 0
        self.approximate = 0

    def add(self, name: str, stamp_ns: int, item: Any) -> dict[str, tuple[int, Any]] | None:
        if name not in self.pending:
            raise KeyError(f'unknown camera {name!r}; expected one of {self.names}')
        self.pending[name].append(_Pending(int(stamp_ns), item))
        # try the newest frames of the camera that just arrived first
        for cand in reversed(self.pending[name]):
            chosen = {name: cand}
            for other in self.names:
                if other == name:
                    continue
                best = min(self.pending[other], key=lambda p: abs(p.stamp_ns - cand.stamp_ns),
                           default=None)
                if best is None or abs(best.stamp_ns - cand.stamp_ns) > self.tolerance_ns:
                    break
                chosen[other] = best
            else:
                for n, p in chosen.items():
                    q = self.pending[n]
                    while q and q[0] is not p:
                        q.popleft()
                    q.popleft()
                self.matched += 1
                if len({p.stamp_ns for p in chosen.values()}) > 1:
                    self.approximate += 1
                return {n: (chosen[n].stamp_ns, chosen[n].item) for n in self.names}
        return None
