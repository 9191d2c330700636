"""Camera-sized frames between processes arrive whole (drive_nodes.transport).

A usb_cam-like publisher in a process of its own (reliable, depth 10, Fast DDS defaults: it
does not load the package's profile) sends 30 frames at 30 Hz of each size to camera_ingest,
to perception (seeded random ONNX model) and to e2e_policy (pilotnet, seeded random ONNX
model: it reads the driver's full-size frames) in their default configuration, and a 600 KB
JPEG to a camera_ingest started with ``transport:=compressed -r image_raw:=/left_camera/
image_raw``, with a perception on its output (multicam_drive.tools.transport_bench does the
counting; ``multicam-drive transport`` prints the same counts as a table).

"Nothing lost in transport": every node's ``lost_in_transport`` (the frames DDS reported
lost) is 0, the last frame of each size came out of every node, and from the first frame a
node took on, the frames that reached its callback + the frames its depth-1 reader
overwrote while it was busy (sequence-number gaps) = the frames sent. A busy node skipping
a frame (newest frame only) is by design and not a loss. The old settings
(best-effort subscriptions, no profile) lose most of those frames, and the counter sees it.
"""
from __future__ import annotations

import os

import pytest

from helpers.models_fixture import onnx_models, onnx_pilotnet  # noqa: F401  (pytest fixtures)
from multicam_drive.drive_nodes import transport
from multicam_drive.tools import transport_bench as tb

PHASES = [tb.Phase(640, 480, 'rgb8'), tb.Phase(1280, 720, 'bgr8'),
          tb.Phase(1920, 1080, 'yuyv'),
          tb.Phase(*tb.BAG_JPEG, 'jpeg', noise=34)]     # a camera bag's 600 KB JPEG


def test_large_frames_arrive_whole(onnx_models, onnx_pilotnet, tmp_path):  # noqa: F811
    rows, diag = tb.measure('after', PHASES, str(onnx_models.perception), log_dir=tmp_path,
                            e2e_model=str(onnx_pilotnet))
    jpeg = rows[-1]
    assert 560_000 <= jpeg.bytes <= 640_000, jpeg.bytes
    for row in rows:
        p = row.phase
        names = (('camera_ingest', 'perception') if p.transport == 'raw'
                 else ('camera_ingest_jpeg', 'perception_jpeg'))
        what = f'{p.width}x{p.height} {p.encoding}: out {row.out}, lost {row.lost}'
        assert row.sent == 30, what
        for name in names:
            # per row from the diagnostics between rows (absent: none came in time); the
            # totals below are the nodes' own final counts
            assert row.lost.get(name, 0) == 0, what
            assert row.last_out[name], what           # the newest frame always arrives
            assert row.out[name] >= 1, what
        if p.transport == 'raw':                      # e2e_policy: no stamped output
            assert row.lost.get('e2e_policy', 0) == 0, what
    for name in ('camera_ingest', 'perception', 'e2e_policy', 'camera_ingest_jpeg',
                 'perception_jpeg'):
        assert diag[name]['lost_in_transport'] == '0', (name, diag[name])
    # from the first frame a node took on (or later: the probe may have missed that output),
    # every frame sent either reached its callback or was overwritten in the depth-1 reader
    # while it worked (a sequence-number gap, by design), up to the last one sent
    raw_sent = sum(r.sent for r in rows if r.phase.transport == 'raw')
    for name, sent, first in (
            ('camera_ingest', raw_sent, rows[0].first_out['camera_ingest']),
            ('perception', raw_sent, rows[0].first_out['perception']),
            ('camera_ingest_jpeg', jpeg.sent, jpeg.first_out['camera_ingest_jpeg'])):
        d = diag[name]
        taken = int(d['frames_arrived']) + int(d['frames_skipped'])
        assert sent - first <= taken <= sent, (name, d, first)
    # e2e_policy's cmd_vel carries no frame stamp, so where its first frame was is not seen:
    # it idles until the stream starts, so it takes one of the first few; every frame of
    # all three sizes from there on reached its callback or was overwritten while it worked
    d = diag['e2e_policy']
    taken = int(d['frames_arrived']) + int(d['frames_skipped'])
    assert raw_sent - 5 <= taken <= raw_sent, d
    assert int(d['frames']) >= 1, d                   # and the policy ran on them
    ing = diag['camera_ingest']           # its own count of the same frames agrees
    assert int(ing['frames_in']) == int(ing['frames_arrived'])
    # the compressed frames came through /left_camera/image_raw/compressed, the remapped
    # base topic + /compressed (image_transport), and reached perception downstream
    assert jpeg.out['camera_ingest_jpeg'] >= 1 and jpeg.out['perception_jpeg'] >= 1


def test_old_settings_lose_frames_and_the_counter_sees_it(tmp_path):
    """The same 640x480 stream with the old settings (best-effort subscription via
    qos_overrides, no profile): DDS reports frames lost, and fewer come out."""
    rows, diag = tb.measure('before', [tb.Phase(640, 480, 'rgb8')], '', log_dir=tmp_path,
                            readers=('camera_ingest',))
    row = rows[0]
    assert row.out['camera_ingest'] < row.sent, row
    assert int(diag['camera_ingest']['lost_in_transport']) > 0, diag


def test_profile_gives_best_effort_readers_whole_frames(tmp_path):
    """The shipped profile exported for the driver: a best-effort reader (as rviz is) of its
    640x480 frames gets them whole, nothing reported lost."""
    rows, diag = tb.measure('profile', [tb.Phase(640, 480, 'rgb8')], '', log_dir=tmp_path,
                            readers=('camera_ingest',))
    row = rows[0]
    assert row.last_out['camera_ingest'], row
    assert int(diag['camera_ingest']['lost_in_transport']) == 0, diag


def test_best_effort_driver_gets_a_best_effort_subscription(tmp_path):
    """A driver publishing with the sensor-data QoS (best effort) is incompatible with a
    reliable reader: camera_ingest switches to best effort for it and says so once."""
    rows, _diag = tb.measure('after', [tb.Phase(320, 240, 'rgb8')], '', log_dir=tmp_path,
                             publisher_reliability='best_effort', readers=('camera_ingest',))
    assert rows[0].out['camera_ingest'] >= 20, rows[0]      # 320x240 fits one fragment
    log = (tmp_path / 'after' / 'camera_ingest.log').read_text()
    assert log.count('offers best effort only') == 1, log


def test_profile_env(monkeypatch):
    """The shipped profile is applied unless the user chose one (even an empty one) or
    another RMW; it is a readable Fast DDS profile with a 32 MB shared-memory segment."""
    path = transport.profile_path()
    assert path.is_file() and '<segment_size>33554432</segment_size>' in path.read_text()
    assert transport.profile_env({}) == {'FASTRTPS_DEFAULT_PROFILES_FILE': str(path)}
    assert transport.profile_env({'RMW_IMPLEMENTATION': 'rmw_fastrtps_cpp'}) != {}
    for user in ({'FASTRTPS_DEFAULT_PROFILES_FILE': '/my.xml'},
                 {'FASTDDS_DEFAULT_PROFILES_FILE': '/my.xml'},
                 {'FASTRTPS_DEFAULT_PROFILES_FILE': ''},
                 {'RMW_IMPLEMENTATION': 'rmw_cyclonedds_cpp'}):
        assert transport.profile_env(user) == {}, user
    env = {'ROS_DOMAIN_ID': '3'}
    assert transport.apply_profile(env) == {'FASTRTPS_DEFAULT_PROFILES_FILE': str(path)}
    assert env['FASTRTPS_DEFAULT_PROFILES_FILE'] == str(path)
    assert transport.apply_profile(env) == {}       # second call: the user's choice now
    monkeypatch.delenv('FASTRTPS_DEFAULT_PROFILES_FILE', raising=False)
    monkeypatch.delenv('FASTDDS_DEFAULT_PROFILES_FILE', raising=False)
    assert transport.profile_env() == {'FASTRTPS_DEFAULT_PROFILES_FILE': str(path)}
    assert 'FASTRTPS_DEFAULT_PROFILES_FILE' not in os.environ


@pytest.mark.parametrize('w,h,encoding', [(640, 480, 'yuyv'), (64, 48, 'nv21'),
                                          (64, 48, 'nv24'), (64, 48, 'uyvy')])
def test_publisher_frames_are_valid(w, h, encoding):
    """The bench's frames are valid images of their encoding (what the nodes convert)."""
    from multicam_drive.msg_bridges.image import image_to_rgb8

    msg = tb.frame_message(tb.Phase(w, h, encoding))
    assert image_to_rgb8(msg).shape == (h, w, 3)
