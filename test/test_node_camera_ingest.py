"""camera_ingest as real processes over DDS: driver topics (raw and compressed), an image
folder at its rate, bad frames, and a flood that must not build a queue."""
from __future__ import annotations

import subprocess
import time

import cv2
import numpy as np
import pytest
from conftest import BIN, NodeProcess, matched, publish_until, spin_until
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.executors import SingleThreadedExecutor
from sensor_msgs.msg import CompressedImage, Image

from multicam_drive.drive_nodes.qos import DIAGNOSTICS_QOS, SENSOR_QOS, VIEW_QOS
from multicam_drive.msg_bridges.image import (
    compressed_to_rgb8,
    image_to_numpy,
    numpy_to_compressed,
    numpy_to_image,
)
from multicam_drive.msg_bridges.results import make_header

pytestmark = pytest.mark.timeout(240)
NS = 1_000_000_000
W, H = 160, 128
LATEST = VIEW_QOS    # the newest frame only, best effort: a reader that never queues


def stamp_of(msg) -> int:
    return msg.header.stamp.sec * NS + msg.header.stamp.nanosec


class Probe:
    def __init__(self, node):
        self.node = node
        self.raw = node.create_publisher(Image, '/raw/image_raw', SENSOR_QOS)
        self.jpeg = node.create_publisher(CompressedImage, '/jpeg/image_raw/compressed',
                                          SENSOR_QOS)
        self.got: dict[str, list[tuple[float, Image]]] = {}
        self.subs = []
        for ns in ('raw', 'jpeg', 'folder'):
            topic = f'/{ns}/image'
            self.got[topic] = []
            self.subs.append(node.create_subscription(
                Image, topic, lambda m, t=topic: self.got[t].append((time.time(), m)),
                SENSOR_QOS))
        # (array, when it was sent: DDS source timestamp, time.time() ns)
        self.diag: list[tuple[DiagnosticArray, int]] = []
        node.create_subscription(DiagnosticArray, '/diagnostics', lambda m, info:
                                 self.diag.append((m, info['source_timestamp'])), DIAGNOSTICS_QOS)

    def status(self, name: str, after_ns: int, timeout: float = 5.0) -> dict[str, str]:
        """The values of the first status ``name`` sent after ``after_ns`` (time.time() ns)."""
        def find():
            for arr, sent_ns in self.diag:
                for st in arr.status:
                    if st.name == name and sent_ns > after_ns:
                        return {kv.key: kv.value for kv in st.values}
            return None

        assert spin_until(self.node, lambda: find() is not None, timeout), name
        return find()

    def by_stamp(self, topic: str, stamp: int):
        return next((m for _, m in self.got[topic] if stamp_of(m) == stamp), None)

    def send(self, pub, msg, topic, timeout=10.0):
        stamp = stamp_of(msg)
        if publish_until(self.node, lambda: pub.publish(msg),
                         lambda: self.by_stamp(topic, stamp) is not None, timeout):
            return self.by_stamp(topic, stamp)
        raise AssertionError(f'no image on {topic} for stamp {stamp}')


@pytest.fixture(scope='module')
def folder(tmp_path_factory):
    """12 frames 320x200 whose green channel = 20 * index; magenta side bands that a centre
    crop to 1.25 (250x200) removes."""
    d = tmp_path_factory.mktemp('frames')
    for i in range(12):
        rgb = np.zeros((200, 320, 3), np.uint8)
        rgb[:, 35:285, 1] = 20 * i
        rgb[:, :35] = rgb[:, 285:] = (255, 0, 255)
        cv2.imwrite(str(d / f'{i:04d}.png'), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    return d


@pytest.fixture(scope='module')
def graph(folder, tmp_path_factory):
    import rclpy
    from rclpy.context import Context

    logs = tmp_path_factory.mktemp('ingest')
    procs = {
        'raw': NodeProcess('camera_ingest', ['--ros-args', '-r', '__ns:=/raw'],
                           logs / 'raw.log'),
        'jpeg': NodeProcess('camera_ingest', ['--ros-args', '-r', '__ns:=/jpeg',
                                              '-p', 'transport:=compressed'],
                            logs / 'jpeg.log'),
        'folder': NodeProcess('camera_ingest', [
            '--ros-args', '-r', '__ns:=/folder', '-p', f'source:={folder}',
            '-p', 'rate_hz:=10.0', '-p', 'loop:=true', '-p', 'crop:=true',
            '-p', 'frame_id:=folder_cam'], logs / 'folder.log'),
    }
    ctx = Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node('ingest_probe', context=ctx)
    probe = Probe(node)
    try:
        ok = spin_until(node, lambda: probe.raw.get_subscription_count() > 0
                        and probe.jpeg.get_subscription_count() > 0
                        and matched(*probe.subs), 30.0)
        assert ok, 'camera_ingest nodes did not connect'
        yield probe, procs
    finally:
        node.destroy_node()
        rclpy.shutdown(context=ctx)
        for p in procs.values():
            p.stop()


def test_bgr8_driver_image_becomes_rgb8_model_size(graph):
    probe, _ = graph
    bgr = np.random.default_rng(0).integers(0, 256, (480, 640, 3), dtype=np.uint8)
    stamp = 2000 * NS + 77
    msg = numpy_to_image(bgr, 'bgr8', make_header(stamp, 'left_camera_optical'))
    out = probe.send(probe.raw, msg, '/raw/image')
    assert (out.encoding, out.width, out.height, out.step) == ('rgb8', W, H, 3 * W)
    assert out.header.frame_id == 'left_camera_optical'
    want = cv2.resize(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), (W, H),
                      interpolation=cv2.INTER_AREA)
    np.testing.assert_array_equal(image_to_numpy(out), want)


def test_jpeg_compressed_image(graph):
    probe, _ = graph
    rgb = np.zeros((480, 640, 3), np.uint8)
    rgb[:, :320] = (200, 30, 30)
    rgb[:, 320:] = (20, 40, 220)
    stamp = 2001 * NS
    msg = numpy_to_compressed(rgb, 'jpeg', 'rgb8', make_header(stamp, 'center_optical'))
    out = probe.send(probe.jpeg, msg, '/jpeg/image')
    assert (out.encoding, out.width, out.height) == ('rgb8', W, H)
    assert out.header.frame_id == 'center_optical'
    got = image_to_numpy(out)
    np.testing.assert_array_equal(got, compressed_to_rgb8(msg, W, H))
    assert np.abs(got[64, 20].astype(int) - (200, 30, 30)).max() < 12
    assert np.abs(got[64, 140].astype(int) - (20, 40, 220)).max() < 12


def test_bad_frames_are_logged_once_per_kind_and_skipped(graph):
    probe, procs = graph
    bad = [Image(encoding='bogus8', height=4, width=4, step=12, data=bytes(48)),
           Image(encoding='bgr8', height=480, width=640, step=1920, data=bytes(1000))]
    for _ in range(3):
        for m in bad:
            m.header = make_header(2002 * NS)
            probe.raw.publish(m)
            spin_until(probe.node, lambda: False, 0.05)
        broken = CompressedImage(header=make_header(2002 * NS), format='jpeg',
                                 data=b'\xff\xd8 not really a jpeg')
        probe.jpeg.publish(broken)
        spin_until(probe.node, lambda: False, 0.05)
    good = numpy_to_image(np.zeros((48, 64, 3), np.uint8), 'bgr8',
                          make_header(2003 * NS, 'x'))
    probe.send(probe.raw, good, '/raw/image')
    assert probe.by_stamp('/raw/image', 2002 * NS) is None
    assert procs['raw'].alive() and procs['jpeg'].alive()
    assert spin_until(probe.node, lambda: 'rejected input [decode]' in procs['jpeg'].output(),
                      5.0)
    raw_log = procs['raw'].output()
    assert raw_log.count('rejected input [encoding]') == 1, raw_log
    assert raw_log.count('rejected input [size]') == 1, raw_log
    assert procs['jpeg'].output().count('rejected input [decode]') == 1


def test_image_folder_plays_at_its_rate(graph):
    probe, _ = graph
    got = probe.got['/folder/image']
    assert spin_until(probe.node, lambda: len(got) >= 16, 10.0)
    frames = [m for _, m in got]
    assert all(m.header.frame_id == 'folder_cam' and m.encoding == 'rgb8'
               and (m.width, m.height) == (W, H) for m in frames)
    imgs = [image_to_numpy(m) for m in frames]
    # the crop removed the magenta bands: the red channel is zero everywhere
    assert max(int(im[..., 0].max()) for im in imgs) == 0
    index = [int(round(im[64, 80, 1] / 20)) for im in imgs]
    steps = [(b - a) % 12 for a, b in zip(index, index[1:])]
    # in order and looping (best effort on loopback: allow a rare lost frame, no repeats)
    assert 0 not in steps and steps.count(1) >= 0.8 * len(steps), index
    stamps = np.array([stamp_of(m) for m in frames]) * 1e-9
    period = np.diff(stamps)
    assert np.all(period > 0)
    assert float(np.median(period)) == pytest.approx(0.1, abs=0.02)
    rx = np.array([t for t, _ in got])
    assert float(np.median(np.diff(rx))) == pytest.approx(0.1, abs=0.03)


def test_folder_diagnostics_count_frames(graph):
    """The folder source's counts add up: each frame read is published or counted dropped
    (overwritten in the latest-only slot before the publisher took it), the node published
    at least what the probe received before the status was sent, and at 10 Hz against a
    40 Hz poll next to nothing is dropped."""
    probe, _ = graph
    got = probe.got['/folder/image']
    assert spin_until(probe.node, lambda: len(got) >= 10, 10.0), len(got)
    probe.diag.clear()

    def status():
        for arr, sent_ns in probe.diag:
            for st in arr.status:
                if st.name == '/folder/camera_ingest':
                    return {kv.key: kv.value for kv in st.values}, sent_ns
        return None

    assert spin_until(probe.node, lambda: status() is not None, 5.0)
    v, sent_ns = status()
    frames_in, frames_out, dropped = (int(v[k]) for k in ('frames_in', 'frames_out', 'dropped'))
    received = sum(1 for t, _ in got if t * 1e9 < sent_ns)
    assert frames_out >= received >= 10, (v, received)
    # frames_in counts what was read up to just after the publisher's last take: each one
    # published, dropped, or (one at most) read in that instant and not yet taken; a drop
    # needs the 40 Hz poll to miss two 10 Hz frames
    assert 0 <= frames_in - frames_out <= dropped + 1, v
    assert dropped <= frames_in // 10, v


def test_flood_does_not_build_a_queue(graph):
    """640x480 bgr8 as fast as the test can publish for 3 s: the latency of what comes out
    (receive time - source stamp) stays bounded instead of growing with a backlog. The
    flooded frames are counted once each in /diagnostics: reached the callback (frames_in =
    frames_arrived), overwritten while busy (dropped = frames_skipped) or lost on the way
    (lost_in_transport: the test's publisher is best effort), never more than were sent."""
    probe, _ = graph
    got = probe.got['/raw/image']
    got.clear()
    probe.diag.clear()
    before = probe.status('/raw/camera_ingest', time.time_ns())
    # a shallow probe subscription so the probe's own queue does not count
    lat: list[tuple[float, float]] = []
    probe.node.create_subscription(
        Image, '/raw/image',
        lambda m: lat.append((time.time(), time.time() - stamp_of(m) * 1e-9)), LATEST)
    bgr = np.random.default_rng(1).integers(0, 256, (480, 640, 3), dtype=np.uint8)
    msg = numpy_to_image(bgr, 'bgr8')
    assert spin_until(probe.node, lambda: probe.node.count_publishers('/raw/image') > 0, 5.0)
    sent = 0
    executor = SingleThreadedExecutor(context=probe.node.context)
    executor.add_node(probe.node)
    try:
        t0 = time.time()
        while time.time() - t0 < 3.0:
            msg.header = make_header(int(time.time() * NS), 'flood')
            probe.raw.publish(msg)
            sent += 1
            executor.spin_once(timeout_sec=0.0)
    finally:
        executor.remove_node(probe.node)
    spin_until(probe.node, lambda: False, 0.5)
    # a status sent once every flooded frame is in (1 Hz: within about a second)
    after = probe.status('/raw/camera_ingest', time.time_ns() + 200_000_000)
    delta = {k: int(after[k]) - int(before[k]) for k in
             ('frames_in', 'frames_arrived', 'dropped', 'frames_skipped', 'lost_in_transport')}
    assert delta['frames_in'] == delta['frames_arrived'] >= 5, (delta, sent)
    assert delta['dropped'] == delta['frames_skipped'], delta
    # a lost frame is a gap in the sequence numbers too: counted in dropped as well it
    # would be counted twice, and the sum would pass what was sent by thousands (a flood
    # loses about as many 900 KB frames as it delivers). The slack: a copy that an earlier
    # test's publish_until resent after the one the node answered, lost after the node's
    # last receipt, has its loss counted before the flood and its gap in it
    assert delta['frames_arrived'] + delta['dropped'] + delta['lost_in_transport'] <= (
        sent + 5), (delta, sent)
    late = [d for t, d in lat if t - t0 > 1.5]
    assert len(late) >= 5, (sent, len(lat))
    # a backlog makes the latency grow through the flood (a depth-1000 reader: up to ~1 s,
    # median ~0.5 s); latest-only keeps it at a few ms
    assert float(np.median(late)) < 0.2, (sent, len(lat), late)
    assert float(np.percentile(late, 90)) < 0.4, (sent, len(lat), late)


def test_bad_source_or_transport_exits_2_with_one_line(tmp_path):
    for params, words in (([f'source:={tmp_path / "nope"}'], ('nope', 'no such device')),
                          (['transport:=foo'], ('transport', 'one of raw, compressed', "'foo'"))):
        r = subprocess.run([str(BIN / 'camera_ingest'), '--ros-args',
                            *[a for p in params for a in ('-p', p)]],
                           capture_output=True, text=True, timeout=60)
        lines = [ln for ln in (r.stdout + r.stderr).splitlines() if ln.strip()]
        assert r.returncode == 2 and len(lines) == 1, r.stderr
        assert all(w in lines[0] for w in words), lines[0]
