"""route_command as a real process over DDS on a seeded random MapNet exported to ONNX:
its command is the runtime's argmax with that probability, with the map's header."""
from __future__ import annotations

import subprocess

import numpy as np
import pytest
from conftest import BIN, NodeProcess, matched, publish_until, spin_until
from sensor_msgs.msg import Image, JointState

from helpers.models_fixture import onnx_models  # noqa: F401  (pytest fixture)
from multicam_drive.drive_nodes.qos import COMMAND_QOS
from multicam_drive.models.runtime import COMMANDS, CommandRuntime
from multicam_drive.msg_bridges.image import numpy_to_image
from multicam_drive.msg_bridges.results import make_header, msg_to_command

pytestmark = pytest.mark.timeout(180)
NS = 1_000_000_000


def stamp_of(msg) -> int:
    return msg.header.stamp.sec * NS + msg.header.stamp.nanosec


@pytest.fixture(scope='module')
def graph(onnx_models, tmp_path_factory):  # noqa: F811
    import rclpy
    from rclpy.context import Context

    logs = tmp_path_factory.mktemp('route')
    procs = {
        'plain': NodeProcess('route_command', [
            '--ros-args', '-r', '__ns:=/plain', '-p', f'model:={onnx_models.mapnet}'],
            logs / 'plain.log'),
        'thr': NodeProcess('route_command', [
            '--ros-args', '-r', '__ns:=/thr', '-p', f'model:={onnx_models.mapnet}',
            '-p', 'threshold:=128.0'], logs / 'thr.log'),
    }
    ctx = Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node('route_probe', context=ctx)
    pubs = {n: node.create_publisher(Image, f'/{n}/route_map', COMMAND_QOS) for n in procs}
    got: dict[str, dict[int, JointState]] = {n: {} for n in procs}
    subs = [node.create_subscription(JointState, f'/{n}/command',
                                     lambda m, n=n: got[n].__setitem__(stamp_of(m), m),
                                     COMMAND_QOS) for n in procs]
    try:
        ok = spin_until(node, lambda: all(p.get_subscription_count() > 0
                                          for p in pubs.values())
                        and matched(*subs), 30.0)
        assert ok, 'route_command did not connect'
        # the runtime the node runs by default (runtime:=auto)
        yield node, pubs, got, procs, CommandRuntime(onnx_models.mapnet, runtime='auto')
    finally:
        node.destroy_node()
        rclpy.shutdown(context=ctx)
        for p in procs.values():
            p.stop()


def route_maps():
    """Three hand-drawn routes (0/1) turning left, going straight and turning right."""
    maps = []
    for kind in ('left', 'straight', 'right'):
        m = np.zeros((50, 50), np.uint8)
        m[25:50, 24:27] = 1                       # from the robot (bottom centre) ahead
        if kind == 'left':
            m[24:27, 0:27] = 1
        elif kind == 'right':
            m[24:27, 24:50] = 1
        else:
            m[0:25, 24:27] = 1
        maps.append(m)
    return maps


def exchange(node, pub, got, msg, timeout=10.0) -> JointState:
    """Publish ``msg`` (again every 0.5 s: a reader that matches the writer late skips what
    was sent before, reliable or not) until its command comes."""
    stamp = stamp_of(msg)
    assert publish_until(node, lambda: pub.publish(msg), lambda: stamp in got, timeout, 0.5), \
        f'no command for {stamp}'
    return got[stamp]


def test_command_is_the_runtime_argmax(graph):
    node, pubs, got, _, runtime = graph
    for k, m in enumerate(route_maps()):
        probs = runtime.infer(m)[0]
        want = COMMANDS[int(np.argmax(probs))]
        for scale, offset in ((255, 0), (1, 10)):               # 0/255 and 0/1 maps
            stamp = (3000 + 20 * k + offset) * NS + 9
            msg = numpy_to_image(m * scale, 'mono8', make_header(stamp, 'map'))
            out = exchange(node, pubs['plain'], got['plain'], msg)
            st, cmd, conf = msg_to_command(out)
            assert (st.ns, st.frame_id) == (stamp, 'map')
            assert cmd == want
            assert conf == pytest.approx(float(probs.max()), abs=1e-6)


def test_threshold_binarises(graph):
    node, pubs, got, _, runtime = graph
    rng = np.random.default_rng(5)
    m = rng.choice(np.array([0, 100, 255], np.uint8), size=(50, 50))
    stamp = 3100 * NS
    out = exchange(node, pubs['thr'], got['thr'], numpy_to_image(m, 'mono8',
                                                                  make_header(stamp)))
    probs = runtime.infer((m > 128).astype(np.uint8))[0]
    _, cmd, conf = msg_to_command(out)
    assert cmd == COMMANDS[int(np.argmax(probs))]
    assert conf == pytest.approx(float(probs.max()), abs=1e-6)
    # the same map through the threshold-0 node sees 100 as route too: other probabilities
    out0 = exchange(node, pubs['plain'], got['plain'], numpy_to_image(m, 'mono8',
                                                                       make_header(stamp)))
    probs0 = runtime.infer((m > 0).astype(np.uint8))[0]
    assert msg_to_command(out0)[2] == pytest.approx(float(probs0.max()), abs=1e-6)
    assert abs(float(probs0.max()) - float(probs.max())) > 1e-6


def test_bad_maps_are_logged_and_skipped(graph):
    node, pubs, got, procs, _ = graph
    for bad in (numpy_to_image(np.zeros((40, 50), np.uint8), 'mono8', make_header(3200 * NS)),
                numpy_to_image(np.zeros((50, 50, 3), np.uint8), 'rgb8',
                               make_header(3200 * NS))):
        pubs['plain'].publish(bad)
        spin_until(node, lambda: False, 0.3)
    good = numpy_to_image(route_maps()[1], 'mono8', make_header(3201 * NS))
    exchange(node, pubs['plain'], got['plain'], good)
    assert 3200 * NS not in got['plain']
    assert procs['plain'].alive()
    log = procs['plain'].output()
    assert 'rejected input [size]' in log and '40x50' not in log and '50x40' in log
    assert 'rejected input [encoding]' in log


def test_missing_model_exits_2_with_one_line(tmp_path):
    missing = tmp_path / 'mapnet.onnx'
    r = subprocess.run([str(BIN / 'route_command'), '--ros-args', '-p', f'model:={missing}'],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    lines = [ln for ln in (r.stdout + r.stderr).splitlines() if ln.strip()]
    assert len(lines) == 1 and str(missing) in lines[0]
