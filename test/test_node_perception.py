"""perception as real processes over DDS, on seeded random networks exported to ONNX.

Single-role nodes run in namespaces /single/<role> (one with debug:=true), a role-all node in
/all. The test process publishes camera images and compares every output with
PerceptionRuntime run directly on the same image, and the scan with ScanGeometry.
"""
from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from conftest import BIN, NodeProcess, matched, publish_until, spin_until
from diagnostic_msgs.msg import DiagnosticArray
from sensor_msgs.msg import Image, JointState, LaserScan

from helpers.models_fixture import onnx_models  # noqa: F401  (pytest fixture)
from multicam_drive.core.camera import CAMERA_NAMES, CAMERA_YAWS_DEG, PinholeCamera
from multicam_drive.core.overlay import draw_overlay
from multicam_drive.core.scan import ScanGeometry
from multicam_drive.drive_nodes.qos import DIAGNOSTICS_QOS, RESULT_QOS, SENSOR_QOS
from multicam_drive.models.runtime import PerceptionRuntime
from multicam_drive.msg_bridges.image import image_to_numpy, image_to_rgb8, numpy_to_image
from multicam_drive.msg_bridges.results import (
    make_header,
    msg_to_bottom_pixels,
    msg_to_intersection,
    msg_to_steering,
)
from multicam_drive.msg_bridges.scan import msg_to_scan

pytestmark = pytest.mark.timeout(240)
NS = 1_000_000_000
W, H = 160, 128
GROUPS = ('single', 'all')


def stamp_of(msg) -> int:
    return msg.header.stamp.sec * NS + msg.header.stamp.nanosec


class Probe:
    """Image publishers and result collectors (keyed by topic, then stamp)."""

    def __init__(self, node):
        self.node = node
        self.pubs = {f'/{g}/{c}/image': node.create_publisher(Image, f'/{g}/{c}/image',
                                                              SENSOR_QOS)
                     for g in GROUPS for c in CAMERA_NAMES}
        self.got: dict[str, dict[int, object]] = {}
        self.subs: list = []
        self.diag: list[DiagnosticArray] = []
        for g in GROUPS:
            for c in CAMERA_NAMES:
                head = 'steering' if c == 'center' else 'intersection'
                for topic, typ, qos in (('bottom_pixels', Image, RESULT_QOS),
                                        (head, JointState, RESULT_QOS),
                                        ('scan', LaserScan, SENSOR_QOS)):
                    self._sub(f'/{g}/{c}/{topic}', typ, qos)
        self._sub('/single/center/debug_image', Image, SENSOR_QOS)
        node.create_subscription(DiagnosticArray, '/diagnostics', self.diag.append,
                                 DIAGNOSTICS_QOS)

    def _sub(self, topic, typ, qos):
        self.got[topic] = {}
        self.subs.append(self.node.create_subscription(
            typ, topic, lambda m, t=topic: self.got[t].__setitem__(stamp_of(m), m), qos))

    def wait_connected(self, timeout=30.0):
        ok = spin_until(self.node, lambda: all(p.get_subscription_count() > 0
                                               for p in self.pubs.values())
                        and matched(*self.subs), timeout)
        assert ok, 'perception nodes did not connect'

    def send(self, msgs: dict[str, Image], wanted: list[tuple[str, int]],
             timeout=15.0) -> None:
        """Publish (repeatedly: best effort) until every (topic, stamp) has arrived."""
        def publish() -> None:
            for topic, msg in msgs.items():
                self.pubs[topic].publish(msg)

        if publish_until(self.node, publish,
                         lambda: all(s in self.got[t] for t, s in wanted), timeout):
            return
        missing = [(t, s) for t, s in wanted if s not in self.got[t]]
        raise AssertionError(f'no answer on {missing}')


@pytest.fixture(scope='module')
def graph(onnx_models, tmp_path_factory):  # noqa: F811
    import rclpy
    from rclpy.context import Context

    logs = tmp_path_factory.mktemp('perception')
    model = str(onnx_models.perception)
    procs = {}
    for role in CAMERA_NAMES:
        extra = ['-p', 'debug:=true'] if role == 'center' else []
        procs[role] = NodeProcess('perception', [
            '--ros-args', '-r', f'__ns:=/single/{role}', '-p', f'role:={role}',
            '-p', f'model:={model}', *extra], logs / f'{role}.log')
    procs['all'] = NodeProcess('perception', [
        '--ros-args', '-r', '__ns:=/all', '-p', 'role:=all', '-p', f'model:={model}',
        '-p', 'stamp_tolerance:=0.01'], logs / 'all.log')
    ctx = Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node('perception_probe', context=ctx)
    probe = Probe(node)
    try:
        probe.wait_connected()
        # the runtime the nodes run by default (runtime:=auto)
        yield probe, procs, PerceptionRuntime(model, runtime='auto')
    finally:
        node.destroy_node()
        rclpy.shutdown(context=ctx)
        for p in procs.values():
            p.stop()


def wanted(group, cam, stamp) -> list[tuple[str, int]]:
    head = 'steering' if cam == 'center' else 'intersection'
    return [(f'/{group}/{cam}/{t}', stamp) for t in ('bottom_pixels', head, 'scan')]


def random_rgb(seed: int, shape=(H, W)) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (*shape, 3), dtype=np.uint8)


def check_outputs(probe, runtime, group, cam, stamp, frame_id, rgb):
    """Every output of camera ``cam`` of ``group`` for ``stamp`` equals the runtime's."""
    out = runtime.infer(rgb)
    pre = f'/{group}/{cam}/'
    rows_msg = probe.got[pre + 'bottom_pixels'][stamp]
    assert rows_msg.header.frame_id == frame_id
    _, rows = msg_to_bottom_pixels(rows_msg, H)
    np.testing.assert_array_equal(rows, out.bottom_rows[0])
    if cam == 'center':
        msg = probe.got[pre + 'steering'][stamp]
        assert msg_to_steering(msg)[1] == pytest.approx(float(out.steering[0]), abs=1e-5)
    else:
        msg = probe.got[pre + 'intersection'][stamp]
        assert msg_to_intersection(msg)[1] == pytest.approx(float(out.p_intersection[0]),
                                                            abs=1e-5)
    assert msg.header.frame_id == frame_id
    scan_stamp, scan = msg_to_scan(probe.got[pre + 'scan'][stamp])
    assert scan_stamp.ns == stamp and scan_stamp.frame_id == 'base_link'
    geom = ScanGeometry(PinholeCamera(yaw_deg=CAMERA_YAWS_DEG[cam]))
    want = geom.scan(out.bottom_rows[0], out.bottom_confidence[0])
    np.testing.assert_allclose(scan.ranges, want.ranges, rtol=1e-6)
    np.testing.assert_allclose(scan.intensities, want.intensities, atol=1e-6)
    assert scan.angle_min == pytest.approx(geom.angle_min, abs=1e-6)
    assert scan.angle_increment == pytest.approx(geom.angle_increment, abs=1e-7)
    assert scan.range_min == pytest.approx(geom.range_min, abs=1e-6)
    return out


def test_single_roles_match_the_runtime(graph):
    probe, _, runtime = graph
    for k, cam in enumerate(CAMERA_NAMES):
        rgb = random_rgb(k)
        stamp = (1000 + k) * NS + 123
        frame_id = f'{cam}_camera_optical'
        msg = numpy_to_image(rgb, 'rgb8', make_header(stamp, frame_id))
        probe.send({f'/single/{cam}/image': msg}, wanted('single', cam, stamp))
        out = check_outputs(probe, runtime, 'single', cam, stamp, frame_id, rgb)
        assert len(np.unique(out.bottom_rows[0])) > 10      # a non-trivial comparison


def test_any_encoding_and_size_is_converted_to_the_model_input(graph):
    probe, _, runtime = graph
    bgr = random_rgb(7, (480, 640))
    stamp = 1100 * NS + 5
    msg = numpy_to_image(bgr, 'bgr8', make_header(stamp, 'center_cam'))
    probe.send({'/single/center/image': msg}, wanted('single', 'center', stamp))
    check_outputs(probe, runtime, 'single', 'center', stamp, 'center_cam',
                  image_to_rgb8(msg, W, H))


def test_debug_image_is_the_overlay(graph):
    probe, _, runtime = graph
    rgb = random_rgb(11)
    stamp = 1200 * NS
    msg = numpy_to_image(rgb, 'rgb8', make_header(stamp, 'dbg'))
    probe.send({'/single/center/image': msg}, [('/single/center/debug_image', stamp)])
    dbg = probe.got['/single/center/debug_image'][stamp]
    assert (dbg.encoding, dbg.width, dbg.height, dbg.header.frame_id) == ('rgb8', W, H, 'dbg')
    out = runtime.infer(rgb)
    want = draw_overlay(rgb, out.bottom_rows[0], steering=float(out.steering[0]))
    np.testing.assert_array_equal(image_to_numpy(dbg), want)
    assert not np.array_equal(want, rgb)


def test_role_all_equals_three_single_role_nodes(graph):
    probe, _, runtime = graph
    # exact stamps, then stamps a few ms apart (stamp_tolerance 10 ms): each output keeps
    # its own image's stamp
    for case, offsets in enumerate(((0, 0, 0), (4_000_000, 0, -3_000_000))):
        base = (1300 + case) * NS
        msgs, want, imgs = {}, [], {}
        for k, (cam, off) in enumerate(zip(CAMERA_NAMES, offsets)):
            imgs[cam] = random_rgb(20 + 3 * case + k)
            for g in GROUPS:
                msgs[f'/{g}/{cam}/image'] = numpy_to_image(
                    imgs[cam], 'rgb8', make_header(base + off, f'{cam}_optical'))
                want += wanted(g, cam, base + off)
        probe.send(msgs, want)
        for cam, off in zip(CAMERA_NAMES, offsets):
            for g in GROUPS:
                check_outputs(probe, runtime, g, cam, base + off, f'{cam}_optical', imgs[cam])
            a = probe.got[f'/all/{cam}/bottom_pixels'][base + off]
            s = probe.got[f'/single/{cam}/bottom_pixels'][base + off]
            assert bytes(a.data) == bytes(s.data)


def test_role_all_does_not_pair_stamps_beyond_the_tolerance(graph):
    probe, _, _ = graph
    base = 1400 * NS
    msgs = {f'/all/{cam}/image': numpy_to_image(random_rgb(40 + k), 'rgb8',
                                                make_header(base + k * 50_000_000, cam))
            for k, cam in enumerate(CAMERA_NAMES)}      # 50 ms apart, tolerance 10 ms
    for _ in range(5):
        for topic, msg in msgs.items():
            probe.pubs[topic].publish(msg)
        spin_until(probe.node, lambda: False, 0.1)
    spin_until(probe.node, lambda: False, 0.5)
    assert not any(base + k * 50_000_000 in probe.got[f'/all/{cam}/bottom_pixels']
                   for k, cam in enumerate(CAMERA_NAMES))


def test_malformed_images_are_logged_once_per_kind_and_skipped(graph):
    probe, procs, runtime = graph
    good = random_rgb(50)
    bad = {
        'encoding': Image(encoding='bogus8', height=H, width=W, step=3 * W,
                          data=bytes(3 * W * H)),
        'size': Image(encoding='rgb8', height=H, width=W, step=3 * W,
                      data=bytes(3 * W * (H - 20))),
        'step': Image(encoding='rgb8', height=H, width=W, step=2 * W, data=bytes(2 * W * H)),
    }
    for _ in range(4):
        for msg in bad.values():
            msg.header = make_header(1500 * NS, 'bad')
            probe.pubs['/single/left/image'].publish(msg)
            spin_until(probe.node, lambda: False, 0.05)
    stamp = 1501 * NS
    probe.send({'/single/left/image': numpy_to_image(good, 'rgb8', make_header(stamp, 'ok'))},
               wanted('single', 'left', stamp))
    assert 1500 * NS not in probe.got['/single/left/bottom_pixels']
    check_outputs(probe, runtime, 'single', 'left', stamp, 'ok', good)
    assert procs['left'].alive()
    log = procs['left'].output()
    for kind in bad:
        assert log.count(f'rejected input [{kind}]') == 1, log
    assert 'bogus8' in log and 'truncated' in log and 'step: 320' in log


def test_diagnostics_report_inference_time(graph):
    probe, _, _ = graph
    probe.diag.clear()

    def found():
        for arr in probe.diag:
            for st in arr.status:
                vals = {kv.key: kv.value for kv in st.values}
                if st.name == '/single/center/perception' and vals.get('frames', '0') != '0':
                    return vals
        return None

    assert spin_until(probe.node, lambda: found() is not None, 5.0)
    vals = found()
    assert 0.0 < float(vals['infer_ms_mean']) < 5000.0
    assert float(vals['infer_ms_max']) >= float(vals['infer_ms_mean'])
    assert vals['role'] == 'center'


def _run(*args, timeout=60):
    return subprocess.run([str(BIN / 'perception'), *args], capture_output=True, text=True,
                          timeout=timeout)


def test_missing_or_bad_model_exits_2_with_one_line(tmp_path):
    missing = tmp_path / 'nope.onnx'
    r = _run('--ros-args', '-p', f'model:={missing}')
    assert r.returncode == 2
    lines = [ln for ln in (r.stdout + r.stderr).splitlines() if ln.strip()]
    assert len(lines) == 1 and str(missing) in lines[0] and 'no such file' in lines[0]
    bad = tmp_path / 'bad.onnx'
    bad.write_bytes(b'\x00garbage')
    r = _run('--ros-args', '-p', f'model:={bad}')
    assert r.returncode == 2 and 'Traceback' not in r.stderr
    assert str(bad) in r.stderr and 'not a loadable ONNX model' in r.stderr
    r = _run('--ros-args', '-p', 'role:=rear')
    assert r.returncode == 2 and 'role' in r.stderr and 'Traceback' not in r.stderr


def test_help_lists_topics_and_parameters():
    r = _run('--help', timeout=30)
    assert r.returncode == 0
    for word in ('bottom_pixels', 'scan', 'debug_image', 'stamp_tolerance', 'scan_frame'):
        assert word in r.stdout


def test_nodes_never_import_torch(onnx_models):  # noqa: F811
    code = ('import sys, numpy as np\n'
            'import multicam_drive.drive_nodes.perception\n'
            'import multicam_drive.drive_nodes.camera_ingest\n'
            'import multicam_drive.drive_nodes.route_command\n'
            'from multicam_drive.models.runtime import PerceptionRuntime, CommandRuntime\n'
            f'PerceptionRuntime({str(onnx_models.perception)!r}).infer('
            'np.zeros((128, 160, 3), np.uint8))\n'
            f'CommandRuntime({str(onnx_models.mapnet)!r}).infer(np.zeros((50, 50), np.uint8))\n'
            'print("torch" in sys.modules)\n')
    r = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == 'False'
