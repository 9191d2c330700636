"""The tf code paths of the rig, over real node processes, with a stub tf2_ros.

tf2_ros has no PyPI wheel, so these tests put ``test/helpers/stub_tf2`` on the nodes'
PYTHONPATH: a stand-in for tf2_ros's Python API (Buffer.lookup_transform answering from a
JSON table, TransformListener, StaticTransformBroadcaster recording what it sends, tf2's
exception classes and frame-id checks). What is exercised: RigSource's tf lookups and what the
nodes make of the answer (perception's scans, indicator_fusion's bearings), and rig_tf's
static transforms. What is not: the DDS delivery of /tf and /tf_static, and tf2's buffer
itself; those need a ROS install."""
from __future__ import annotations

import json
import math
import os
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import NodeProcess, spin_until
from test_node_rig import (  # noqa: F401  (probe_node: a pytest fixture)
    HALF60,
    HALF70,
    NS,
    RIG_70,
    FusionFeed,
    Probe,
    probe_node,
    window_rows,
)

from helpers.models_fixture import onnx_models  # noqa: F401  (pytest fixture)
from multicam_drive.core.camera import CAMERA_NAMES, Intrinsics, PinholeCamera
from multicam_drive.core.scan import ScanGeometry
from multicam_drive.msg_bridges.camera_info import intrinsics_to_camera_info
from multicam_drive.msg_bridges.results import make_header

pytestmark = pytest.mark.timeout(240)
W, H = 160, 128
STUB = Path(__file__).parent / 'helpers' / 'stub_tf2'
REPO = Path(__file__).resolve().parents[1]
# optical (z forward, x right, y down) -> body (x forward, y left, z up): ROS's usual
# camera-optical quaternion, roll -90 deg then yaw -90 deg
Q_OPTICAL = (-0.5, 0.5, -0.5, 0.5)


def qmul(a, b):
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (aw * bx + ax * bw + ay * bz - az * by, aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw, aw * bw - ax * bx - ay * by - az * bz)


def rotate(q, v):
    x, y, z, w = qmul(qmul(q, (*v, 0.0)), (-q[0], -q[1], -q[2], q[3]))
    return np.array([x, y, z])


def camera_quaternion(yaw_deg: float, pitch_deg: float):
    """base <- optical frame of a camera yawed left by ``yaw_deg`` and pitched down by
    ``pitch_deg``: yaw about z, then pitch about y (positive = nose down), then optical."""
    y, p = math.radians(yaw_deg) / 2, math.radians(pitch_deg) / 2
    return qmul(qmul((0.0, 0.0, math.sin(y), math.cos(y)), (0.0, math.sin(p), 0.0, math.cos(p))),
                Q_OPTICAL)


def axes(yaw_deg: float, pitch_deg: float):
    """The optical z (forward) and x (right) axes in the base frame, by hand."""
    y, p = math.radians(yaw_deg), math.radians(pitch_deg)
    return (np.array([math.cos(p) * math.cos(y), math.cos(p) * math.sin(y), -math.sin(p)]),
            np.array([math.sin(y), -math.cos(y), 0.0]))


def test_the_test_quaternion_is_the_hand_pose():
    for yaw, pitch in ((0.0, 0.0), (55.0, 14.0), (-55.0, 14.0), (10.0, 12.8)):
        q = camera_quaternion(yaw, pitch)
        z, x = axes(yaw, pitch)
        np.testing.assert_allclose(rotate(q, (0.0, 0.0, 1.0)), z, atol=1e-12)
        np.testing.assert_allclose(rotate(q, (1.0, 0.0, 0.0)), x, atol=1e-12)


class StubTf:
    """The stub's table (what tf would answer) and record (what was broadcast)."""

    def __init__(self, tmp_path: Path, monkeypatch):
        self.table, self.sent_path = tmp_path / 'tf.json', tmp_path / 'sent.jsonl'
        old = os.environ.get('PYTHONPATH', '')
        monkeypatch.setenv('PYTHONPATH', os.pathsep.join(p for p in (str(STUB), old) if p))
        monkeypatch.setenv('STUB_TF2_TABLE', str(self.table))
        monkeypatch.setenv('STUB_TF2_SENT', str(self.sent_path))

    def answer(self, parent: str, cams: dict[str, tuple[float, float, float]]):
        """``cams``: child frame -> (yaw deg, pitch deg, height m), at x = y = 0."""
        self.table.write_text(json.dumps({'transforms': [
            {'parent': parent, 'child': c, 'translation': [0.0, 0.0, h],
             'rotation': list(camera_quaternion(yaw, pitch))}
            for c, (yaw, pitch, h) in cams.items()]}))

    def sent(self) -> list[dict]:
        if not self.sent_path.exists():
            return []
        return [json.loads(line) for line in self.sent_path.read_text().splitlines()]


@pytest.fixture
def stub_tf(tmp_path, monkeypatch) -> StubTf:
    return StubTf(tmp_path, monkeypatch)


def test_stub_answers_like_tf2(stub_tf):
    """The stub's own contract, in this process: the pose, its inverse, tf2's exceptions."""
    import importlib.util

    # loaded under another name: this pytest process must not see a tf2_ros afterwards
    spec = importlib.util.spec_from_file_location('stub_tf2_ros', STUB / 'tf2_ros' / '__init__.py')
    tf2_ros = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(tf2_ros)
    stub_tf.answer('base_link', {'cam': (30.0, 10.0, 0.4)})
    buf = tf2_ros.Buffer()
    t = buf.lookup_transform('base_link', 'cam', None)
    assert (t.header.frame_id, t.child_frame_id) == ('base_link', 'cam')
    assert t.transform.translation.z == 0.4
    inv = buf.lookup_transform('cam', 'base_link', None)
    q = inv.transform.rotation
    tr = inv.transform.translation
    # the base origin seen from the camera: the camera's optical centre is 0.4 m above it
    np.testing.assert_allclose(rotate((q.x, q.y, q.z, q.w), (0.0, 0.0, 0.4))
                               + [tr.x, tr.y, tr.z], 0.0, atol=1e-12)
    for frame, exc in (('/cam', tf2_ros.InvalidArgumentException),
                       ('', tf2_ros.InvalidArgumentException),
                       ('nope', tf2_ros.LookupException)):
        with pytest.raises(exc):
            buf.lookup_transform('base_link', frame, None)
        assert issubclass(exc, tf2_ros.TransformException)


def scans_until(probe: Probe, cams, start: int, moved, tries: int = 25):
    """Frames from ``start`` s until ``moved(scan)`` holds for every camera's scan (the stub
    is polled once a second); returns the last {cam: (scan, rows)}."""
    for n in range(tries):
        got = probe.frame(cams, (start + n) * NS)
        if all(moved(c, got[c][0]) for c in cams):
            return got
        time.sleep(0.2)
    return got


def test_perception_scans_follow_tf_not_the_defaults(onnx_models, probe_node, stub_tf,  # noqa: F811
                                                     tmp_path):
    """No rig file: the built-in rig's frames (left_camera, ...) answered by tf with yaws
    +-55 deg, 0.30 m, 14 deg pitch; every scan's angles, ranges and range_min follow tf."""
    tf = {'left': (55.0, 14.0, 0.30), 'center': (0.0, 14.0, 0.30), 'right': (-55.0, 14.0, 0.30)}
    stub_tf.answer('base_link', {f'{c}_camera': v for c, v in tf.items()})
    proc = NodeProcess('perception', ['--ros-args', '-r', '__ns:=/tfa', '-p', 'role:=all',
                                      '-p', f'model:={onnx_models.perception}',
                                      '-p', 'use_tf:=true'], tmp_path / 'perception.log')
    try:
        probe = Probe(probe_node, {c: f'/tfa/{c}' for c in CAMERA_NAMES})
        probe.connect()
        first = probe.frame(CAMERA_NAMES, 10 * NS)
        got = scans_until(probe, CAMERA_NAMES, 11, lambda c, s: s.angle_min == pytest.approx(
            math.radians(tf[c][0]) - HALF60, abs=1e-6))
        for cam, (yaw, pitch, height) in tf.items():
            scan, rows = got[cam]
            assert scan.angle_min == pytest.approx(math.radians(yaw) - HALF60, abs=1e-6)
            assert scan.angle_max == pytest.approx(math.radians(yaw) + HALF60, abs=1e-6)
            want = ScanGeometry(PinholeCamera(W, H, hfov_deg=60.0, yaw_deg=yaw,
                                              mount_height_m=height, pitch_deg=pitch)).scan(rows)
            np.testing.assert_allclose(scan.ranges, want.ranges, rtol=1e-6)
            assert scan.range_min == pytest.approx(want.range_min, rel=1e-6)
        # the simulated rig's (60 deg yaws) before tf was polled, unless tf was that fast
        default = {'left': 60.0, 'center': 0.0, 'right': -60.0}
        assert all(first[c][0].angle_min == pytest.approx(
            math.radians(y) - HALF60, abs=1e-6) or first[c][0].angle_min == pytest.approx(
            math.radians(tf[c][0]) - HALF60, abs=1e-6) for c, y in default.items())
        log = proc.output()
        for cam, (yaw, _, _) in tf.items():
            assert (f'{cam} extrinsics from tf base_link -> {cam}_camera: yaw {yaw:.2f} deg, '
                    'pitch 14.00 deg, height 0.300 m') in log, log
        assert proc.alive()
    finally:
        proc.stop()


@pytest.mark.parametrize('use_tf', [True, False])
def test_tf_wins_over_the_rig_file(onnx_models, probe_node, stub_tf, tmp_path,  # noqa: F811
                                   use_tf):
    """A rig file (70 deg, yaw 0, 0.30 m on frame c) and tf answering base_link -> c with
    yaw 10 deg, 0.45 m, 14 deg pitch: with use_tf the extrinsics are tf's and the
    intrinsics stay the rig file's; with use_tf false the rig file's stay, tf or not."""
    path = tmp_path / 'rig70.yaml'
    path.write_text(RIG_70)
    stub_tf.answer('base_link', {'c': (10.0, 14.0, 0.45)})
    proc = NodeProcess('perception', ['--ros-args', '-r', '__ns:=/tfb', '-p', 'role:=center',
                                      '-p', f'model:={onnx_models.perception}',
                                      '-p', f'rig_file:={path}',
                                      '-p', f'use_tf:={str(use_tf).lower()}'],
                       tmp_path / 'perception.log')
    try:
        probe = Probe(probe_node, {'center': '/tfb'})
        probe.connect()
        yaw = 10.0 if use_tf else 0.0
        t0 = time.monotonic()
        got = scans_until(probe, ['center'], 20, lambda c, s: s.angle_min == pytest.approx(
            math.radians(yaw) - HALF70, abs=1e-6) and time.monotonic() - t0 > 2.5)  # two tf polls
        scan, rows = got['center']
        assert scan.angle_min == pytest.approx(math.radians(yaw) - HALF70, abs=1e-6)
        assert scan.angle_max == pytest.approx(math.radians(yaw) + HALF70, abs=1e-6)
        cam = (PinholeCamera(W, H, hfov_deg=70.0, yaw_deg=10.0, mount_height_m=0.45,
                             pitch_deg=14.0) if use_tf else
               PinholeCamera(W, H, hfov_deg=70.0, yaw_deg=0.0, mount_height_m=0.30))
        want = ScanGeometry(cam).scan(rows)
        np.testing.assert_allclose(scan.ranges, want.ranges, rtol=1e-6)
        assert scan.range_min == pytest.approx(want.range_min, rel=1e-6)
        assert ('center extrinsics from tf base_link -> c' in proc.output()) is use_tf
        assert proc.alive()
    finally:
        proc.stop()


def test_fusion_bearings_follow_tf_and_survive_a_frame_tf2_refuses(probe_node,  # noqa: F811
                                                                   stub_tf, tmp_path):
    """indicator_fusion, no rig file: the left camera_info names left_camera_optical_frame,
    which tf answers with yaw 55 deg, so theta_l follows tf; the right one names
    '/right_camera_optical_frame', a frame id tf2 refuses to look up
    (InvalidArgumentException): the node says so and stays up, theta_r the built-in rig's."""

    stub_tf.answer('base_link', {'left_camera_optical_frame': (55.0, 14.0, 0.30),
                                 'right_camera_optical_frame': (-40.0, 14.0, 0.30)})
    proc = NodeProcess('indicator_fusion', ['--ros-args', '-r', '__ns:=/tff', '-p',
                                            'use_tf:=true'], tmp_path / 'fusion.log')
    node = probe_node
    try:
        feed = FusionFeed(node, 'tff', info_cameras=('left', 'right'))
        fx60 = 80.0 / math.tan(math.radians(30.0))
        k60 = Intrinsics(W, H, fx60, fx60, 79.5, 63.5)
        frames = {'left': 'left_camera_optical_frame', 'right': '/right_camera_optical_frame'}
        assert spin_until(node, feed.connected, 30.0)

        def fuse(stamp: int):
            return feed.fuse(stamp, {c: intrinsics_to_camera_info(k60, make_header(stamp, f))
                                     for c, f in frames.items()})

        side = math.degrees(math.atan(60.0 / fx60))                     # 23.41 deg
        ind = None
        for n in range(30):
            ind = fuse((1 + n) * NS)
            if not ind.center_only and abs(math.degrees(ind.theta_l) - (55.0 + side)) < 1e-4 \
                    and 'rejected input [tf]' in proc.output():
                break
            time.sleep(0.2)
        assert not ind.center_only
        assert math.degrees(ind.theta_l) == pytest.approx(55.0 + side, abs=1e-4)  # 78.41
        assert math.degrees(ind.theta_r) == pytest.approx(-(60.0 + side), abs=1e-4)
        log = proc.output()
        assert "'/right_camera_optical_frame' refused (InvalidArgumentException" in log, log
        assert "cannot start with a '/'" in log
        assert 'left extrinsics from tf base_link -> left_camera_optical_frame: yaw 55.00' in log
        assert 'right extrinsics from tf' not in log
        assert proc.alive()
    finally:
        proc.stop()


RIG_OFFSET = """\
base_frame: base_footprint
cameras:
  left:   {frame_id: left_camera_optical_frame, position_m: [0.10, 0.08, 0.30],
           yaw_deg: 55.0, pitch_deg: 14.0, hfov_deg: 70.0}
  center: {frame_id: center_camera_optical_frame, position_m: [0.12, 0.0, 0.30],
           yaw_deg: 0.0, hfov_deg: 70.0}
  right:  {frame_id: right_camera_optical_frame, position_m: [0.10, -0.08, 0.30],
           yaw_deg: -55.0, hfov_deg: 70.0}
"""


def pitch_for_horizon_at_quarter(hfov_deg: float) -> float:
    """The downward pitch that puts the flat-ground horizon on row H/4 of the 160 x 128
    model input: tan(pitch) = (cy - H/4) / fy, cy = 63.5."""
    fy = 80.0 / math.tan(math.radians(hfov_deg / 2))
    return math.degrees(math.atan((63.5 - 32.0) / fy))


@pytest.mark.parametrize('rig', ['rig_sim', 'offset'])
def test_rig_tf_sends_the_rigs_transforms(stub_tf, tmp_path, rig):
    """rig_tf hands the static broadcaster exactly the rig's transforms: REP-105 parent (the
    rig's base_frame), the optical frames as children, the positions, and rotations whose
    optical z / x axes point where the yaw and pitch say. The stub records them; that they
    reach /tf_static over DDS is not tested here."""
    if rig == 'rig_sim':
        path = REPO / 'config' / 'rig_sim.yaml'
        base = 'base_link'
        want = {'left_camera': ((0.0, 0.0, 0.5), 60.0, pitch_for_horizon_at_quarter(60.0)),
                'center_camera': ((0.0, 0.0, 0.5), 0.0, pitch_for_horizon_at_quarter(60.0)),
                'right_camera': ((0.0, 0.0, 0.5), -60.0, pitch_for_horizon_at_quarter(60.0))}
        assert pitch_for_horizon_at_quarter(60.0) == pytest.approx(12.81, abs=5e-3)
    else:
        path = tmp_path / 'rig.yaml'
        path.write_text(RIG_OFFSET)
        base = 'base_footprint'
        p70 = pitch_for_horizon_at_quarter(70.0)                          # 15.41 deg
        want = {'left_camera_optical_frame': ((0.10, 0.08, 0.30), 55.0, 14.0),
                'center_camera_optical_frame': ((0.12, 0.0, 0.30), 0.0, p70),
                'right_camera_optical_frame': ((0.10, -0.08, 0.30), -55.0, p70)}
    proc = NodeProcess('rig_tf', ['--ros-args', '-p', f'rig_file:={path}'],
                       tmp_path / 'rig_tf.log')
    try:
        deadline = time.monotonic() + 30.0
        while len(stub_tf.sent()) < 3 and time.monotonic() < deadline and proc.alive():
            time.sleep(0.1)
        time.sleep(0.3)                     # anything sent after the three shows up too
        sent = stub_tf.sent()
        assert proc.alive(), proc.output()
        assert '/tf_static: rig file' in proc.output()
    finally:
        proc.stop()
    assert len(sent) == 3, sent
    assert {t['child'] for t in sent} == set(want)
    for t in sent:
        assert t['parent'] == base
        assert t['stamp_ns'] > 0
        xyz, yaw, pitch = want[t['child']]
        assert t['translation'] == pytest.approx(xyz, abs=1e-12)
        q = t['rotation']
        assert math.fsum(v * v for v in q) == pytest.approx(1.0, abs=1e-12)
        z, x = axes(yaw, pitch)
        np.testing.assert_allclose(rotate(q, (0.0, 0.0, 1.0)), z, atol=1e-9)
        np.testing.assert_allclose(rotate(q, (1.0, 0.0, 0.0)), x, atol=1e-9)
