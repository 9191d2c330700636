"""multicam_drive.core.sources (frame preparation, latest-only slot, local sources, triple
matching) and multicam_drive.core.overlay, ROS-free."""
from __future__ import annotations

import time

import cv2
import numpy as np
import pytest

from multicam_drive.core.overlay import GREEN, RED, draw_overlay
from multicam_drive.core.sources import (
    CaptureThread,
    FolderSource,
    LatestSlot,
    SourceError,
    TripleMatcher,
    open_source,
    prepare_frame,
)


def test_prepare_frame_crops_to_the_model_aspect_then_resizes():
    img = np.zeros((480, 640, 3), np.uint8)
    img[:, :20] = 255           # outside the centre 600 x 480 crop (aspect 160/128 = 1.25)
    img[:, 620:] = 255
    out = prepare_frame(img, 160, 128, crop=True)
    assert out.shape == (128, 160, 3) and out.dtype == np.uint8
    assert out.max() == 0
    plain = prepare_frame(img, 160, 128)
    assert plain[:, 0].min() == 255
    np.testing.assert_array_equal(plain, cv2.resize(img, (160, 128),
                                                    interpolation=cv2.INTER_AREA))
    tall = np.zeros((400, 200, 3), np.uint8)
    tall[:20] = 255            # 200 x 160 centre crop cuts 120 rows top and bottom
    assert prepare_frame(tall, 160, 128, crop=True).max() == 0
    with pytest.raises(SourceError, match='uint8'):
        prepare_frame(np.zeros((4, 4), np.uint8), 160, 128)


def test_latest_slot_keeps_the_newest_and_counts_drops():
    slot = LatestSlot()
    assert slot.take() is None
    for i in range(5):
        slot.put(i, 100 + i)
    assert slot.take() == (4, 104)
    assert slot.take() is None
    assert (slot.written, slot.taken, slot.dropped) == (5, 1, 4)


def _folder(tmp_path, n=4, shape=(60, 80)):
    for i in range(n):
        img = np.full((*shape, 3), 10 * i, np.uint8)
        img[..., 2] = 200          # BGR red channel: the frame is RGB (200, 10i, 10i)
        cv2.imwrite(str(tmp_path / f'frame_{i:03d}.png'), img)
    (tmp_path / 'notes.txt').write_text('not an image')
    return tmp_path


def test_folder_source_plays_sorted_files_and_loops(tmp_path):
    src = open_source(str(_folder(tmp_path)), rate_hz=20.0, loop=True)
    assert isinstance(src, FolderSource) and src.period == pytest.approx(0.05)
    firsts = [int(src.read()[0, 0, 1]) for _ in range(6)]
    assert firsts == [0, 10, 20, 30, 0, 10]
    assert src.read()[0, 0, 0] == 200            # RGB order
    once = FolderSource(tmp_path, 20.0, loop=False)
    assert [once.read() is None for _ in range(5)] == [False] * 4 + [True]


def test_open_source_errors(tmp_path):
    with pytest.raises(SourceError, match='no such device'):
        open_source(str(tmp_path / 'missing'))
    with pytest.raises(SourceError, match='no image files'):
        open_source(str(tmp_path))
    (tmp_path / 'x.mp4').write_bytes(b'not a video')
    with pytest.raises(SourceError, match='cannot open'):
        open_source(str(tmp_path / 'x.mp4'))


def test_video_file_source(tmp_path):
    path = tmp_path / 'clip.avi'
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*'MJPG'), 25.0, (64, 48))
    for i in range(5):
        writer.write(np.full((48, 64, 3), 40 * i, np.uint8))
    writer.release()
    src = open_source(str(path), rate_hz=0.0)
    assert src.period == pytest.approx(1 / 25.0)
    frames = [src.read() for _ in range(6)]
    assert [f is None for f in frames] == [False] * 5 + [True]
    assert [int(round(f.mean() / 40)) for f in frames[:5]] == [0, 1, 2, 3, 4]


def test_capture_thread_paces_and_skips_bad_frames(tmp_path):
    folder = _folder(tmp_path, n=3)
    (folder / 'frame_001.png').write_bytes(b'corrupt')          # a bad frame in the middle
    faults: list[str] = []
    slot = LatestSlot()
    got: list[tuple[int, int]] = []

    class Recorder(LatestSlot):
        def put(self, frame, stamp_ns):
            got.append((int(frame[0, 0, 1]), stamp_ns))
            slot.put(frame, stamp_ns)

    t = CaptureThread(FolderSource(folder, 20.0), Recorder(), time.monotonic_ns,
                      transform=lambda f: prepare_frame(f, 16, 16),
                      on_fault=lambda k, m: faults.append(k))
    t0 = time.monotonic()
    t.start()
    t.join(3.0)
    assert t.ended and not t.is_alive()
    assert [g[0] for g in got] == [0, 20]
    assert faults == ['decode']
    # three reads paced at 20 Hz: the last one >= 0.1 s after the start
    assert (got[1][1] * 1e-9 - t0) >= 0.09
    assert slot.take()[0].shape == (16, 16, 3)


def test_triple_matcher_exact_and_tolerance():
    m = TripleMatcher(tolerance_ns=0)
    assert m.add('left', 100, 'l') is None
    assert m.add('center', 100, 'c') is None
    out = m.add('right', 100, 'r')
    assert out == {'left': (100, 'l'), 'center': (100, 'c'), 'right': (100, 'r')}
    assert m.approximate == 0
    # a 3 ns offset does not match exactly...
    m.add('left', 200, 'l2')
    m.add('center', 200, 'c2')
    assert m.add('right', 203, 'r2') is None
    # ...but within a tolerance it does; older pending frames are discarded
    t = TripleMatcher(tolerance_ns=5)
    t.add('left', 50, 'old')
    t.add('left', 200, 'l')
    t.add('center', 201, 'c')
    assert t.add('right', 197, 'r') == {'left': (200, 'l'), 'center': (201, 'c'),
                                        'right': (197, 'r')}
    assert t.approximate == 1 and all(not q for q in t.pending.values())
    with pytest.raises(KeyError, match='unknown camera'):
        t.add('rear', 1, None)


def test_overlay_draws_the_bottom_pixel_line_and_keeps_the_input():
    img = np.full((128, 160, 3), 90, np.uint8)
    rows = np.full(160, 100.0)
    rows[:10] = 32.0            # free columns
    out = draw_overlay(img, rows, steering=0.5)
    assert out.shape == img.shape and img.max() == 90 == img.min()
    assert tuple(out[100, 80]) == RED and tuple(out[101, 80]) == RED
    assert tuple(out[32, 5]) == GREEN
    assert tuple(out[60, 80]) == (90, 90, 90)     # untouched between line and text
    side = draw_overlay(img, rows, p_intersection=0.7)
    assert not np.array_equal(side[:20], out[:20])   # different text
    with pytest.raises(ValueError, match='160 columns'):
        draw_overlay(img, rows[:5])
