"""The rig over DDS: perception's scans follow a camera_info of another FOV (and a rig file),
and refuse a bad camera_info or rig file by name; real processes, seeded random networks."""
from __future__ import annotations

import math
import subprocess

import numpy as np
import pytest
from conftest import BIN, NodeProcess, matched, publish_until, spin_until
from sensor_msgs.msg import CameraInfo, Image, JointState, LaserScan

from helpers.models_fixture import onnx_models  # noqa: F401  (pytest fixture)
from multicam_drive.core.camera import CAMERA_NAMES, Intrinsics, PinholeCamera
from multicam_drive.core.rig import load_rig
from multicam_drive.core.scan import ScanGeometry
from multicam_drive.drive_nodes.qos import RESULT_QOS, SENSOR_QOS
from multicam_drive.msg_bridges.camera_info import intrinsics_to_camera_info
from multicam_drive.msg_bridges.image import numpy_to_image
from multicam_drive.msg_bridges.results import (
    bottom_pixels_to_msg,
    intersection_to_msg,
    make_header,
    msg_to_bottom_pixels,
    msg_to_indicators,
    steering_to_msg,
)
from multicam_drive.msg_bridges.scan import msg_to_scan

pytestmark = pytest.mark.timeout(240)
NS = 1_000_000_000
W, H = 160, 128
IW, IH = 640, 512                                     # the driver's images
HALF60 = math.atan(79.5 / (80.0 / math.tan(math.radians(30.0))))    # 27.35 deg
HALF70 = math.atan(79.5 / (80.0 / math.tan(math.radians(35.0))))    # 34.83 deg
FX70_640 = 320.0 / math.tan(math.radians(35.0))                      # 457.0 px at 640
RIG_70 = """\
base_frame: base_link
cameras:
  left:   {frame_id: l, position_m: [0.0, 0.0, 0.30], yaw_deg: 55.0, hfov_deg: 70.0}
  center: {frame_id: c, position_m: [0.0, 0.0, 0.30], yaw_deg: 0.0, hfov_deg: 70.0}
  right:  {frame_id: r, position_m: [0.0, 0.0, 0.30], yaw_deg: -55.0, hfov_deg: 70.0}
"""


def stamp_of(msg) -> int:
    return msg.header.stamp.sec * NS + msg.header.stamp.nanosec


class FusionFeed:
    """Feeds indicator_fusion in namespace ``ns`` one frame at a time (every camera's bottom
    pixels and heads, optionally camera_info messages) and collects its indicators by stamp."""

    def __init__(self, node, ns: str, info_cameras: tuple[str, ...] = ()):
        self.node = node
        self.rows = {'center': np.full(W, H / 4, np.float32), 'left': window_rows(0),
                     'right': window_rows(W - W // 4)}
        self.pubs = {c: node.create_publisher(Image, f'/{ns}/{c}/bottom_pixels', RESULT_QOS)
                     for c in CAMERA_NAMES}
        self.heads = {c: node.create_publisher(
            JointState, f'/{ns}/{c}/{"steering" if c == "center" else "intersection"}',
            RESULT_QOS) for c in CAMERA_NAMES}
        self.infos = {c: node.create_publisher(CameraInfo, f'/{ns}/{c}/camera_info', RESULT_QOS)
                      for c in info_cameras}
        self.got: dict[int, object] = {}
        self.sub = node.create_subscription(JointState, f'/{ns}/indicators', lambda m: (
            self.got.__setitem__(stamp_of(m), msg_to_indicators(m)[1])), RESULT_QOS)

    def connected(self) -> bool:
        pubs = [*self.pubs.values(), *self.heads.values(), *self.infos.values()]
        return matched(self.sub) and all(p.get_subscription_count() > 0 for p in pubs)

    def fuse(self, stamp: int, infos: dict[str, CameraInfo] | None = None):
        """Publish the frame ``stamp`` (again, until fused) and return its indicators."""
        def publish():
            h = make_header(stamp, 'base_link')
            for c, msg in (infos or {}).items():
                self.infos[c].publish(msg)
            for c in CAMERA_NAMES:
                self.pubs[c].publish(bottom_pixels_to_msg(self.rows[c], h))
            self.heads['center'].publish(steering_to_msg(0.0, h))
            self.heads['left'].publish(intersection_to_msg(0.0, h))
            self.heads['right'].publish(intersection_to_msg(0.0, h))
        assert publish_until(self.node, publish, lambda: stamp in self.got, 15.0), stamp
        return self.got[stamp]


class Probe:
    def __init__(self, node, cams: dict[str, str]):
        """``cams``: camera name -> its topic namespace."""
        self.node = node
        self.images = {c: node.create_publisher(Image, f'{ns}/image', SENSOR_QOS)
                       for c, ns in cams.items()}
        self.infos = {c: node.create_publisher(CameraInfo, f'{ns}/camera_info', RESULT_QOS)
                      for c, ns in cams.items()}
        self.scans: dict[str, dict[int, LaserScan]] = {c: {} for c in cams}
        self.rows: dict[str, dict[int, Image]] = {c: {} for c in cams}
        self.subs = []
        for c, ns in cams.items():
            self.subs.append(node.create_subscription(
                LaserScan, f'{ns}/scan', lambda m, c=c: self.scans[c].__setitem__(
                    stamp_of(m), m), SENSOR_QOS))
            self.subs.append(node.create_subscription(
                Image, f'{ns}/bottom_pixels', lambda m, c=c: self.rows[c].__setitem__(
                    stamp_of(m), m), RESULT_QOS))

    def connect(self, timeout=30.0):
        pubs = [*self.images.values(), *self.infos.values()]
        assert spin_until(self.node, lambda: all(p.get_subscription_count() > 0 for p in pubs)
                          and matched(*self.subs), timeout), 'perception did not connect'

    def frame(self, cams, stamp: int, info: CameraInfo | None = None, timeout=15.0):
        """Publish each camera's image (and ``info`` before it) until its scan and bottom
        pixels of ``stamp`` arrive; returns {cam: (Scan, rows)}."""
        rgb = np.random.default_rng(stamp % 1000).integers(0, 256, (IH, IW, 3), np.uint8)

        def publish():
            for c in cams:
                if info is not None:
                    info.header = make_header(stamp, 'cam')
                    self.infos[c].publish(info)
                self.images[c].publish(numpy_to_image(rgb, 'rgb8', make_header(stamp, 'cam')))

        def done():
            return all(stamp in self.scans[c] and stamp in self.rows[c] for c in cams)

        assert publish_until(self.node, publish, done, timeout), f'no scan for {stamp}'
        return {c: (msg_to_scan(self.scans[c][stamp])[1],
                    msg_to_bottom_pixels(self.rows[c][stamp], H)[1]) for c in cams}


@pytest.fixture
def probe_node():
    import rclpy
    from rclpy.context import Context

    ctx = Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node('rig_probe', context=ctx)
    try:
        yield node
    finally:
        node.destroy_node()
        rclpy.shutdown(context=ctx)


def test_scan_angles_follow_camera_info(onnx_models, probe_node, tmp_path):  # noqa: F811
    proc = NodeProcess('perception', ['--ros-args', '-r', '__ns:=/ci/center', '-p',
                                      'role:=center', '-p', f'model:={onnx_models.perception}'],
                       tmp_path / 'perception.log')
    try:
        probe = Probe(probe_node, {'center': '/ci/center'})
        probe.connect()
        # no camera_info yet: the simulated rig's 60 deg
        scan, _ = probe.frame(['center'], 10 * NS)['center']
        assert scan.angle_max == pytest.approx(HALF60, abs=1e-6)
        # a camera_info for another image size only is not used for these images
        small = intrinsics_to_camera_info(Intrinsics(320, 256, 100.0, 100.0, 159.5, 127.5),
                                          make_header(0, 'cam'))
        for n in range(20):
            scan, _ = probe.frame(['center'], (11 + n) * NS, small)['center']
            assert scan.angle_max == pytest.approx(HALF60, abs=1e-6)
            if 'camera_info is for 320x256 images, the image is 640x512' in proc.output():
                break
        assert 'camera_info is for 320x256 images, the image is 640x512' in proc.output()
        # a 70 deg camera at 640 x 512: every later scan spans +-34.83 deg
        k70 = Intrinsics(IW, IH, FX70_640, FX70_640, 319.5, 255.5)
        info = intrinsics_to_camera_info(k70, make_header(0, 'cam'))
        for n in range(20):
            scan, rows = probe.frame(['center'], (40 + n) * NS, info)['center']
            if scan.angle_max != pytest.approx(HALF60, abs=1e-6):
                break
        assert scan.angle_max == pytest.approx(HALF70, abs=1e-6)
        assert scan.angle_min == pytest.approx(-HALF70, abs=1e-6)
        assert scan.angle_increment == pytest.approx(2 * HALF70 / (W - 1), abs=1e-7)
        want = ScanGeometry(PinholeCamera(W, H, intrinsics=k70.scaled(W, H))).scan(rows)
        np.testing.assert_allclose(scan.ranges, want.ranges, rtol=1e-6)
        # an uncalibrated camera's zeros are refused by name; the 70 deg intrinsics stay, and
        # so they do beside a camera_info of another size (a driver's and camera_ingest's
        # may share a topic)
        for n, msg in enumerate((CameraInfo(), small)):
            scan, _ = probe.frame(['center'], (70 + n) * NS, msg)['center']
            assert scan.angle_max == pytest.approx(HALF70, abs=1e-6)
        assert proc.alive()
        log = proc.output()
        assert 'built-in simulated rig' in log, log
        assert log.count('rejected input [center.size]') == 1 and 'uncalibrated camera' in log, log
        assert 'center intrinsics from camera_info (640x512' in log, log
    finally:
        proc.stop()


def test_role_all_scans_follow_a_rig_file(onnx_models, probe_node, tmp_path):  # noqa: F811
    path = tmp_path / 'rig70.yaml'
    path.write_text(RIG_70)
    rig = load_rig(path)
    proc = NodeProcess('perception', ['--ros-args', '-r', '__ns:=/rf', '-p', 'role:=all',
                                      '-p', f'model:={onnx_models.perception}',
                                      '-p', f'rig_file:={path}'], tmp_path / 'all.log')
    try:
        probe = Probe(probe_node, {c: f'/rf/{c}' for c in CAMERA_NAMES})
        probe.connect()
        got = probe.frame(CAMERA_NAMES, 30 * NS)
        for cam, yaw in (('left', 55.0), ('center', 0.0), ('right', -55.0)):
            scan, rows = got[cam]
            assert scan.angle_min == pytest.approx(math.radians(yaw) - HALF70, abs=1e-6)
            assert scan.angle_max == pytest.approx(math.radians(yaw) + HALF70, abs=1e-6)
            want = ScanGeometry(rig.camera(cam, W, H)).scan(rows)
            np.testing.assert_allclose(scan.ranges, want.ranges, rtol=1e-6)
            assert scan.range_min == pytest.approx(0.30)     # 0.3055 m floored
        assert f'rig file {path}' in proc.output()
    finally:
        proc.stop()


def test_bad_rig_file_stops_the_node_with_one_line(onnx_models, tmp_path):  # noqa: F811
    path = tmp_path / 'bad.yaml'
    path.write_text(RIG_70.replace('position_m: [0.0, 0.0, 0.30], yaw_deg: 0.0',
                                   'position_m: [0.0, 0.0, 0.0], yaw_deg: 0.0'))
    run = subprocess.run([str(BIN / 'perception'), '--ros-args', '-p', 'role:=center',
                          '-p', f'model:={onnx_models.perception}', '-p',
                          f'rig_file:={path}'], capture_output=True, text=True, timeout=60)
    assert run.returncode == 2, run.stderr
    assert 'cameras.center.position_m[2] (mount height) must be > 0 m' in run.stderr
    assert 'Traceback' not in run.stderr
    missing = subprocess.run([str(BIN / 'perception'), '--ros-args', '-p', 'role:=center',
                              '-p', f'model:={onnx_models.perception}', '-p',
                              f'rig_file:={tmp_path / "none.yaml"}'],
                             capture_output=True, text=True, timeout=60)
    assert missing.returncode == 2 and 'cannot read it' in missing.stderr


def test_rig_tf_refuses_cleanly_without_tf2():
    pytest.importorskip('rclpy')
    try:
        import tf2_ros  # noqa: F401
        pytest.skip('tf2_ros is importable here: rig_tf publishes instead of refusing')
    except ImportError:
        pass
    import sys
    run = subprocess.run([sys.executable, '-m', 'multicam_drive.drive_nodes.rig_tf'],
                         capture_output=True, text=True, timeout=60)
    assert run.returncode == 2 and 'tf2_ros is not importable' in run.stderr


def window_rows(start: int) -> np.ndarray:
    """Blocked at the bumper except 40 columns free to the horizon from ``start``."""
    rows = np.full(W, H - 1.0, np.float32)
    rows[start:start + W // 4] = H / 4
    return rows


def test_fusion_bearings_follow_the_rig_file_and_camera_info(probe_node, tmp_path):

    path = tmp_path / 'rig70.yaml'
    path.write_text(RIG_70)
    proc = NodeProcess('indicator_fusion', ['--ros-args', '-r', '__ns:=/fu', '-p',
                                            f'rig_file:={path}'], tmp_path / 'fusion.log')
    node = probe_node
    try:
        feed = FusionFeed(node, 'fu', info_cameras=('left',))
        assert spin_until(node, feed.connected, 30.0)
        fuse = feed.fuse

        # the first frames may fuse before a side camera's first result: center-only
        ind = next(i for i in (fuse((1 + n) * NS) for n in range(8)) if not i.center_only)
        fx70 = 80.0 / math.tan(math.radians(35.0))
        assert math.degrees(ind.theta_l) == pytest.approx(
            55.0 + math.degrees(math.atan(60.0 / fx70)), abs=1e-4)       # 82.7065 deg
        assert math.degrees(ind.theta_r) == pytest.approx(-82.7065, abs=1e-4)
        # the left camera's camera_info (model size, fx 100): 55 + atan(60 / 100) = 85.96 deg
        k = intrinsics_to_camera_info(Intrinsics(W, H, 100.0, 100.0, 79.5, 63.5),
                                      make_header(0, 'l'))
        for n in range(20):
            ind = fuse((10 + n) * NS, {'left': k})
            if abs(math.degrees(ind.theta_l) - 82.7065) > 1e-3:
                break
        assert not ind.center_only
        assert math.degrees(ind.theta_l) == pytest.approx(
            55.0 + math.degrees(math.atan(0.6)), abs=1e-4)
        assert math.degrees(ind.theta_r) == pytest.approx(-82.7065, abs=1e-4)
        assert proc.alive()
    finally:
        proc.stop()


@pytest.mark.parametrize('crop', [False, True])
def test_camera_ingest_republishes_a_matching_camera_info(probe_node, tmp_path, crop):
    from multicam_drive.msg_bridges.camera_info import camera_info_to_intrinsics

    ns = f'/ing{int(crop)}'
    proc = NodeProcess('camera_ingest', ['--ros-args', '-r', f'__ns:={ns}', '-p',
                                         f'crop:={str(crop).lower()}'],
                       tmp_path / 'ingest.log')
    node = probe_node
    try:
        raw = node.create_publisher(Image, f'{ns}/image_raw', SENSOR_QOS)
        info_raw = node.create_publisher(CameraInfo, f'{ns}/camera_info_raw', RESULT_QOS)
        images: dict[int, Image] = {}
        infos: dict[int, CameraInfo] = {}
        subs = [node.create_subscription(Image, f'{ns}/image', lambda m: images.__setitem__(
                    stamp_of(m), m), SENSOR_QOS),
                node.create_subscription(CameraInfo, f'{ns}/camera_info',
                                         lambda m: infos.__setitem__(stamp_of(m), m),
                                         SENSOR_QOS)]
        assert spin_until(node, lambda: matched(*subs) and raw.get_subscription_count() > 0
                          and info_raw.get_subscription_count() > 0, 30.0)
        # a 640 x 480 driver camera, principal point off centre
        k = Intrinsics(640, 480, 400.0, 401.0, 330.0, 250.0)
        bgr = np.random.default_rng(3).integers(0, 256, (480, 640, 3), np.uint8)
        stamp = 40 * NS + 9

        def publish():
            h = make_header(stamp, 'left_optical')
            info_raw.publish(intrinsics_to_camera_info(k, h))
            raw.publish(numpy_to_image(bgr, 'bgr8', h))

        assert publish_until(node, publish, lambda: stamp in infos and stamp in images, 15.0)
        img, info = images[stamp], infos[stamp]
        assert (info.width, info.height) == (img.width, img.height) == (W, H)
        assert info.header.frame_id == img.header.frame_id == 'left_optical'
        got = camera_info_to_intrinsics(info)
        # crop: 640x480 -> the centred 600x480 (x0 = 20) first, then 600 -> 160 and 480 -> 128
        want = (k.cropped(20, 0, 600, 480) if crop else k).scaled(W, H)
        assert (got.width, got.height) == (want.width, want.height)
        assert (got.fx, got.fy, got.cx, got.cy) == pytest.approx(
            (want.fx, want.fy, want.cx, want.cy))
        sx = W / (600 if crop else 640)
        assert got.fx == pytest.approx(400.0 * sx)
        assert got.cx == pytest.approx(((330.0 - (20 if crop else 0)) + 0.5) * sx - 0.5)
        assert list(info.p[:3]) == pytest.approx([got.fx, 0.0, got.cx])
        # a camera_info for another resolution is refused by name, not republished
        stamp2 = 41 * NS

        def publish_wrong():
            h = make_header(stamp2, 'left_optical')
            info_raw.publish(intrinsics_to_camera_info(Intrinsics(320, 240, 200.0, 200.0,
                                                                  160.0, 120.0), h))
            raw.publish(numpy_to_image(bgr, 'bgr8', h))

        assert publish_until(node, publish_wrong, lambda: stamp2 in images, 15.0)
        spin_until(node, lambda: False, 0.5)
        assert stamp2 not in infos
        assert 'camera_info is for 320x240 images, the image is 640x480' in proc.output()
        assert proc.alive()
    finally:
        proc.stop()
