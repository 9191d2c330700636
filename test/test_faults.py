"""Faults in the running graph, each over real processes and DDS.

* a side camera stops -> fusion's center-only rule within side_timeout, flagged in the
  indicators and WARN in /diagnostics;
* the center camera stops, or its perception process is SIGKILLed -> cmd_vel zero within
  0.5 s (controller timeout 0.35 s + one 20 Hz watchdog period);
* the controller is SIGKILLed and restarted -> disabled until ``enable`` (the default
  start_enabled:=false), never a stale command, not even when enabled without fresh inputs;
* a camera floods at 33x its rate -> bounded latency, flat memory, frames dropped and the
  drop count in camera_ingest's /diagnostics;
* clock jumps (sim time reset; a bag loop restarting the stamps) -> no crash, zero commands
  until fresh inputs, then driving again;
* perception misses a seen obstacle for one frame -> Lc stays low (min_wc_rise), no speed-up.

Perception runs the seeded random ONNX network (test/models_fixture.py); its outputs are
arbitrary but deterministic, so "driving" is any nonzero cmd_vel and "stopped" is (0, 0).
"""
from __future__ import annotations

import signal
import time
from contextlib import contextmanager

import numpy as np
import pytest
from conftest import NodeProcess, matched, spin_until
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import Twist
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Image, JointState
from std_msgs.msg import Bool

from helpers.models_fixture import onnx_models  # noqa: F401  (pytest fixture)
from multicam_drive.core.camera import CAMERA_NAMES
from multicam_drive.drive_nodes.common import COMMAND_QOS, RESULT_QOS, SENSOR_QOS
from multicam_drive.graph import rss_mb
from multicam_drive.msg_bridges.image import numpy_to_image
from multicam_drive.msg_bridges.results import (
    bottom_pixels_to_msg,
    intersection_to_msg,
    make_header,
    steering_to_msg,
)

pytestmark = pytest.mark.timeout(240)
NS = 1_000_000_000
W, H = 160, 128
CTRL_TIMEOUT = 0.35
RG = '/rg'   # namespace of the fusion + controller graphs fed with synthetic results
IN_RG = ['-r', f'__ns:={RG}']
FAST = ['-p', 'max_accel:=20.0', '-p', 'max_decel:=50.0', '-p', 'max_yaw_accel:=100.0',
        '-p', 'rate_hz:=20.0']
LATEST = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                    reliability=ReliabilityPolicy.BEST_EFFORT)


class Probe:
    """The test's node: camera / result publishers, cmd_vel + indicators + diagnostics."""

    def __init__(self, node, ns: str = ''):
        self.node = node
        self.ex = SingleThreadedExecutor(context=node.context)
        self.ex.add_node(node)
        self.cams = {c: node.create_publisher(Image, f'{ns}/{c}/image', SENSOR_QOS)
                     for c in CAMERA_NAMES}
        # cmd_vel as (received, v, w, sent): both on time.monotonic()'s scale; ``sent`` from
        # the DDS source timestamp. Under load a command can reach the probe long after it
        # was sent: what a node sent after an event is judged by ``sent``, how soon the
        # probe saw a zero by ``received``.
        self.cmds: list[tuple[float, float, float, float]] = []
        self.indicators: list[tuple[float, dict]] = []
        self.diags: list[tuple[float, object]] = []
        self.subs = [
            node.create_subscription(Twist, f'{ns}/cmd_vel', self._on_cmd, COMMAND_QOS),
            node.create_subscription(JointState, f'{ns}/indicators', self._on_indicators,
                                     RESULT_QOS)]
        node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag, 50)
        rng = np.random.default_rng(5)
        self.images = {c: numpy_to_image(rng.integers(0, 256, (H, W, 3), dtype=np.uint8),
                                         'rgb8') for c in CAMERA_NAMES}

    @staticmethod
    def _sent(info: dict) -> float:
        """When the message was sent, on this process's monotonic clock (DDS source time)."""
        return time.monotonic() - max(0.0, (time.time_ns() - info['source_timestamp']) / NS)

    def _on_cmd(self, m: Twist, info: dict) -> None:
        self.cmds.append((time.monotonic(), m.linear.x, m.angular.z, self._sent(info)))

    def _on_indicators(self, m: JointState) -> None:
        """(received, {name: value, ..., 'stamp_ns': the fused frame's stamp})."""
        d = dict(zip(m.name, m.position))
        d['stamp_ns'] = m.header.stamp.sec * NS + m.header.stamp.nanosec
        self.indicators.append((time.monotonic(), d))

    def _on_diag(self, m: DiagnosticArray, info: dict) -> None:
        sent = self._sent(info)
        self.diags.extend((sent, s) for s in m.status)

    def sent_after(self, t: float) -> list[tuple[float, float]]:
        """(v, w) of the commands sent after ``t`` (monotonic)."""
        return [(v, w) for _, v, w, sent in self.cmds if sent > t]

    def spin(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.ex.spin_once(timeout_sec=0.005)

    def connected(self) -> bool:
        """Every camera publisher has a reader and cmd_vel and indicators a writer."""
        return all(p.get_subscription_count() > 0 for p in self.cams.values()) \
            and matched(*self.subs)

    def until(self, pred, timeout: float) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if pred():
                return True
            self.ex.spin_once(timeout_sec=0.005)
        return pred()

    def feed(self, seconds: float, cams=CAMERA_NAMES, rate: float = 20.0) -> float:
        """Publish camera frames (one stamp per triple) at ``rate``; returns the time of the
        last publication."""
        end = time.monotonic() + seconds
        last = time.monotonic()
        while time.monotonic() < end:
            h = make_header(self.node.get_clock().now().nanoseconds)
            for c in cams:
                msg = self.images[c]
                msg.header = make_header(h.stamp.sec * NS + h.stamp.nanosec, f'{c}_camera')
                self.cams[c].publish(msg)
            last = time.monotonic()
            self.spin(1.0 / rate)
        return last

    def first_zero_after(self, t: float) -> float | None:
        return next((tc for tc, v, w, _ in self.cmds if tc >= t and v == 0.0 and w == 0.0), None)

    def diag(self, name: str, since: float) -> list:
        """The statuses of ``name`` sent after ``since`` (monotonic)."""
        return [s for t, s in self.diags if t >= since and s.name == name]


def driving(probe: Probe) -> bool:
    return bool(probe.cmds) and any(v != 0.0 or w != 0.0 for _, v, w, _ in probe.cmds[-3:])


def _context_node(name: str):
    import rclpy
    from rclpy.context import Context

    ctx = Context()
    rclpy.init(context=ctx)
    return ctx, rclpy.create_node(name, context=ctx)


def _close(probe: Probe, ctx, procs: dict) -> None:
    """Tear down a probe's node and context, then stop the graph's processes."""
    import rclpy

    probe.ex.remove_node(probe.node)
    probe.node.destroy_node()
    rclpy.shutdown(context=ctx)
    for p in procs.values():
        p.stop()


@pytest.fixture(scope='module')
def chain(onnx_models, tmp_path_factory):  # noqa: F811
    """perception x3 -> indicator_fusion -> drive_controller (enabled), camera images from
    the test."""
    logs = tmp_path_factory.mktemp('faults')
    procs = {c: NodeProcess('perception', ['--ros-args', '-r', f'__ns:=/{c}', '-p',
                                           f'role:={c}', '-p',
                                           f'model:={onnx_models.perception}'],
                            logs / f'perception_{c}.log') for c in CAMERA_NAMES}
    procs['fusion'] = NodeProcess('indicator_fusion', ['--ros-args', '-p', 'side_timeout:=0.5'],
                                  logs / 'fusion.log')
    procs['controller'] = NodeProcess('drive_controller', [
        '--ros-args', '-p', 'start_enabled:=true', '-p', f'timeout:={CTRL_TIMEOUT}', *FAST],
        logs / 'controller.log')
    ctx, node = _context_node('faults_probe')
    probe = Probe(node)
    try:
        assert probe.until(probe.connected, 40.0), {n: p.output()[-500:]
                                                    for n, p in procs.items()}
        probe.cmds.clear()
        probe.feed(1.0)
        assert probe.until(lambda: driving(probe), 10.0) or (probe.feed(2.0) and driving(probe))
        yield probe, procs, logs, onnx_models
    finally:
        _close(probe, ctx, procs)


def test_side_camera_stops_center_only_rule_flagged(chain):
    probe, procs, *_ = chain
    probe.feed(0.5)
    assert probe.indicators and probe.indicators[-1][1]['center_only'] == 0.0
    assert driving(probe)
    t_stop = time.monotonic()
    probe.indicators.clear()
    probe.feed(2.2, cams=('center', 'right'))          # the left camera has stopped
    first = next((t for t, d in probe.indicators if d['center_only'] == 1.0), None)
    assert first is not None, 'fusion never fell back to the center-only rule'
    assert first - t_stop <= 0.5 + 0.2                  # side_timeout + a frame or two
    assert all(d['center_only'] == 1.0 for t, d in probe.indicators if t > first + 0.1)
    assert driving(probe)                               # the center-only rule still drives
    warn = probe.diag('/indicator_fusion', t_stop + 0.6)
    assert warn, 'no fusion diagnostics'
    assert warn[-1].level == DiagnosticStatus.WARN, warn[-1]
    assert warn[-1].message == 'side camera missing: center-only rule'
    assert {kv.key: kv.value for kv in warn[-1].values}['center_only'] == '1'
    assert "side camera(s) ['left'] silent" in procs['fusion'].output()
    probe.indicators.clear()
    probe.feed(0.6)                                     # back: the three-camera rule
    assert probe.indicators[-1][1]['center_only'] == 0.0


def test_center_camera_stops_zero_within_half_a_second(chain):
    probe, *_ = chain
    probe.feed(0.6)
    assert driving(probe)
    t_last = probe.feed(0.05, cams=('center', 'left', 'right'))
    probe.feed(1.0, cams=('left', 'right'))             # the center camera has stopped
    zero = probe.first_zero_after(t_last)
    assert zero is not None and zero - t_last <= 0.5, (zero, t_last)
    assert all(v == 0.0 and w == 0.0 for t, v, w, _ in probe.cmds if t >= zero)
    probe.feed(0.6)
    assert driving(probe), 'did not drive again once the center camera came back'


def test_center_perception_sigkill_zero_within_half_a_second(chain):
    probe, procs, logs, models = chain
    # precondition (not the bound under test): driving again after the previous test's
    # camera outage; on a loaded CI machine 0.6 s of frames was once not enough
    assert feed_until_driving(probe, 15.0), procs['center'].output()[-500:]
    procs['center'].proc.send_signal(signal.SIGKILL)
    t_kill = time.monotonic()
    probe.feed(1.0)
    zero = probe.first_zero_after(t_kill)
    assert zero is not None and zero - t_kill <= 0.5, (zero, t_kill)
    assert all(v == 0.0 and w == 0.0 for t, v, w, _ in probe.cmds if t >= zero)
    assert procs['fusion'].alive() and procs['controller'].alive()
    # a restarted perception brings driving back. Seen from a fresh participant (camera
    # driver + observer): Fast DDS's shared-memory transport can stall a participant that
    # was talking to a SIGKILLed process for good (eProsima/Fast-DDS#5469). In 3 of 12 runs
    # here the old probe delivered nothing to any perception, left included, and received
    # nothing for 25 s, through a second restart too, while a new participant in the same
    # process got 55-60 of 60 frames through the restarted perception. What is under test is
    # the graph (fusion, controller, a new perception), not that DDS bug; zero velocity
    # meanwhile is what the part above checks.
    procs['center'].stop()
    procs['center'] = NodeProcess('perception', [
        '--ros-args', '-r', '__ns:=/center', '-p', 'role:=center', '-p',
        f'model:={models.perception}'], logs / 'perception_center_2.log')
    ctx, node = _context_node('faults_probe_after_kill')
    fresh = Probe(node)
    try:
        assert fresh.until(fresh.connected, 40.0), procs['center'].output()[-500:]
        assert feed_until_driving(fresh, 30.0), procs['center'].output()[-500:]
    finally:
        _close(fresh, ctx, {})


def feed_until_driving(probe: Probe, timeout: float) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        probe.feed(0.5)
        if driving(probe):
            return True
    return False


# ----------------------------------------------------------------- controller restart

class ResultRig:
    """Synthetic perception results (free road, steering 0.3) for fusion + controller."""

    def __init__(self, probe: Probe, ns: str):
        node = probe.node
        self.probe, self.ns = probe, ns
        self.pubs = {t: node.create_publisher(Image if t.endswith('bottom_pixels') else
                                              JointState, ns + t, RESULT_QOS)
                     for t in ('/center/bottom_pixels', '/center/steering',
                               '/left/bottom_pixels', '/left/intersection',
                               '/right/bottom_pixels', '/right/intersection')}
        self.enable = node.create_publisher(Bool, f'{ns}/enable', COMMAND_QOS)
        self.clock = node.create_publisher(Clock, '/clock', 10)
        self.sim_ns: int | None = None

    def publish(self, stamp_ns: int, center: np.ndarray | None = None) -> None:
        """One frame of results: free road, and ``center``'s rows on the center camera."""
        rows = np.full(W, 32.0)
        for side in ('left', 'right'):
            h = make_header(stamp_ns, f'{side}_camera')
            self.pubs[f'/{side}/bottom_pixels'].publish(bottom_pixels_to_msg(rows, h))
            self.pubs[f'/{side}/intersection'].publish(intersection_to_msg(0.0, h))
        h = make_header(stamp_ns, 'center_camera')
        self.pubs['/center/steering'].publish(steering_to_msg(0.3, h))
        self.pubs['/center/bottom_pixels'].publish(
            bottom_pixels_to_msg(rows if center is None else center, h))

    def feed(self, seconds: float, rate: float = 20.0, stamp0: int | None = None,
             sim: bool = False, center: np.ndarray | None = None) -> int:
        """Results at ``rate``; stamps = wall clock, or a bag-like sequence from ``stamp0``,
        or (``sim``) the simulated clock, advanced and published on /clock each frame.
        Returns the number of frames published."""
        end = time.monotonic() + seconds
        i = 0
        while time.monotonic() < end:
            if sim:
                self.sim_ns += int(NS / rate)
                c = Clock()
                c.clock.sec, c.clock.nanosec = divmod(self.sim_ns, NS)
                self.clock.publish(c)
                stamp = self.sim_ns
            elif stamp0 is not None:
                stamp = stamp0 + i * int(NS / rate)
            else:
                stamp = self.probe.node.get_clock().now().nanoseconds
            self.publish(stamp, center)
            i += 1
            self.probe.spin(1.0 / rate)
        return i


@contextmanager
def _result_graph(name: str, ns: str):
    """A probe node with a ResultRig on ``ns`` and a dict for the graph's processes, which
    are stopped when the block ends."""
    ctx, node = _context_node(name)
    probe = Probe(node, ns)
    procs: dict[str, NodeProcess] = {}
    try:
        yield probe, ResultRig(probe, ns), procs
    finally:
        _close(probe, ctx, procs)


@pytest.fixture
def results_graph(tmp_path):
    with _result_graph('faults_results_probe', RG) as (probe, rig, procs):
        yield probe, rig, procs, tmp_path


def _wait_graph(probe: Probe, rig: ResultRig, procs, clock_subs: int = 0) -> None:
    """Until fusion and controller on the rig's namespace are matched both ways: the rig's
    publishers have subscribers, ``clock_subs`` nodes listen to /clock, and a cmd_vel (the
    controller's watchdog zeros) has reached the probe. A publisher counted in the graph is
    not yet a matched subscription: under load the first commands can take a while."""
    t0 = time.monotonic()
    ok = probe.until(lambda: all(p.get_subscription_count() > 0 for p in rig.pubs.values())
                     and rig.enable.get_subscription_count() > 0
                     and rig.clock.get_subscription_count() >= clock_subs
                     and matched(*probe.subs)
                     and any(t > t0 for t, *_ in probe.cmds), 30.0)
    assert ok, {n: p.output()[-400:] for n, p in procs.items()}


def _state(probe: Probe, procs: dict) -> dict:
    """What a failed assertion on the results graph should show."""
    return {'cmds': probe.cmds[-5:], 'indicators': len(probe.indicators),
            'last_indicators': probe.indicators[-1:],
            'diagnostics': [(s.name, s.message) for _, s in probe.diags[-4:]],
            **{n: p.output()[-800:] for n, p in procs.items()}}


def feed_until_full_speed(probe, rig, timeout: float = 5.0) -> bool:
    """Feed fresh results (0.6 s at least) until the last cmd_vel is v = 1, w = 0.45."""
    end = time.monotonic() + timeout
    rig.feed(0.6)
    while time.monotonic() < end:
        if probe.cmds and abs(probe.cmds[-1][1] - 1.0) < 1e-3 \
                and abs(probe.cmds[-1][2] - 0.45) < 1e-3:
            return True
        rig.feed(0.2)
    return False


def test_controller_killed_and_restarted_comes_back_disabled(results_graph):
    probe, rig, procs, tmp = results_graph
    ctrl_args = ['--ros-args', *IN_RG, '-p', f'timeout:={CTRL_TIMEOUT}', *FAST]  # disabled
    procs['fusion'] = NodeProcess('indicator_fusion', ['--ros-args', *IN_RG],
                                  tmp / 'fusion.log')
    procs['ctrl'] = NodeProcess('drive_controller', ctrl_args, tmp / 'ctrl.log')
    _wait_graph(probe, rig, procs)
    rig.feed(0.5)
    assert probe.cmds and not driving(probe)            # disabled at start
    rig.enable.publish(Bool(data=True))
    # enabled with fresh inputs: full speed (a loaded machine may stall the feed for longer
    # than the 0.35 s timeout, which zeroes and re-ramps: feed until it settles, 5 s at most)
    assert feed_until_full_speed(probe, rig), probe.cmds[-5:]
    assert probe.cmds[-1][1] == pytest.approx(1.0, abs=1e-3)
    assert probe.cmds[-1][2] == pytest.approx(0.3 * 1.5, abs=1e-3)

    procs['ctrl'].proc.send_signal(signal.SIGKILL)
    procs['ctrl'].stop()
    rig.feed(0.3)
    t_restart = time.monotonic()
    procs['ctrl2'] = NodeProcess('drive_controller', ctrl_args, tmp / 'ctrl2.log')
    assert probe.until(lambda: probe.sent_after(t_restart), 30.0)
    rig.feed(1.5)                                       # fresh inputs, yet disabled
    after = probe.sent_after(t_restart)
    assert len(after) >= 10 and all(c == (0.0, 0.0) for c in after), after[:5]
    assert "disabled until std_msgs/Bool true arrives on 'enable'" in procs['ctrl2'].output()
    # the restarted node's /diagnostics writer (1 Hz) may be matched later than its cmd_vel
    assert probe.until(lambda: probe.diag(f'{RG}/drive_controller', t_restart), 10.0)
    states = [s.message for s in probe.diag(f'{RG}/drive_controller', t_restart)]
    assert set(states) == {'disabled'}, states
    # enabled while the inputs are stale: still no command from old data. Stale means
    # nothing from fusion for longer than the timeout: a loaded fusion may still publish its
    # backlog after the feed stopped, and what arrives counts as fresh (stop 11 CI rerun)
    assert probe.until(lambda: probe.indicators and time.monotonic() - probe.indicators[-1][0]
                       > CTRL_TIMEOUT + 0.3, 10.0)
    t_enable = time.monotonic()
    rig.enable.publish(Bool(data=True))
    probe.spin(0.5)
    stale = probe.sent_after(t_enable)
    assert stale and all(c == (0.0, 0.0) for c in stale), stale[:5]
    assert feed_until_full_speed(probe, rig), probe.cmds[-5:]    # fresh inputs: drives
    assert probe.cmds[-1][1] == pytest.approx(1.0, abs=1e-3)


# ----------------------------------------------------------------- a missed obstacle

@pytest.mark.parametrize('rise', [None, 0.0], ids=['default', 'per_frame'])
def test_one_frame_that_misses_an_obstacle_does_not_drive_into_it(tmp_path, rise):
    """An obstacle across the center camera (row 110: min(Wc) = 0.17895, Lc = 0.1945), then
    one frame in which perception misses it (a free road), then the obstacle again; stamps
    50 ms apart (a 20 Hz camera). With the default min_wc_rise (1.0 /s) that frame may lift
    min(Wc) by 0.05 only: 0.22895, Lc = sigmoid(20 (0.22895 - 0.25)) = 0.3963, still the
    avoid branch, and the speed stays under 0.45 m/s. Per frame (min_wc_rise 0, METHOD.md)
    the same frame reads Lc = 1: the keep branch, its decision at full speed toward the
    obstacle."""
    # its own namespace per case: nothing of these graphs can reach the later tests' /rg
    ns = f'/miss_{"default" if rise is None else "per_frame"}'
    with _result_graph('faults_miss_probe', ns) as (probe, rig, procs):
        extra = [] if rise is None else ['-p', f'min_wc_rise:={rise}']
        procs['fusion'] = NodeProcess('indicator_fusion', [
            '--ros-args', '-r', f'__ns:={ns}', *extra], tmp_path / 'fusion.log')
        procs['ctrl'] = NodeProcess('drive_controller', [
            '--ros-args', '-r', f'__ns:={ns}', '-p', 'start_enabled:=true',
            '-p', f'timeout:={CTRL_TIMEOUT}', *FAST], tmp_path / 'ctrl.log')
        _wait_graph(probe, rig, procs)
        _miss_case(probe, rig, procs, rise)


def _miss_case(probe: Probe, rig: ResultRig, procs: dict, rise) -> None:
    blocked = np.full(W, 110.0)
    frame = NS // 20
    t0 = probe.node.get_clock().now().nanoseconds
    n = rig.feed(1.0, stamp0=t0, center=blocked)
    assert probe.indicators, procs['fusion'].output()[-500:]
    assert probe.indicators[-1][1]['Lc'] == pytest.approx(0.19450, abs=1e-4)
    t_miss = time.monotonic()
    missed = t0 + n * frame
    rig.publish(missed)                                          # the missed frame
    # the next frame only once fusion has fused this one: fusion takes the newest complete
    # frame, so on a loaded machine a frame still queued when the next arrives is skipped
    # (right for a robot, but then this case would test nothing; CI stop 13 saw that)
    assert probe.until(lambda: any(d['stamp_ns'] == missed for _, d in probe.indicators),
                       5.0), _state(probe, procs)
    probe.spin(0.05)
    rig.feed(0.5, stamp0=t0 + (n + 1) * frame, center=blocked)
    lc = [d['Lc'] for t, d in probe.indicators if t > t_miss]
    scale = [d['velocity_scale'] for t, d in probe.indicators if t > t_miss]
    v = [v for _, v, _, sent in probe.cmds if sent > t_miss]
    assert lc and v
    if rise is None:
        assert max(lc) == pytest.approx(0.3963, abs=1e-3), lc
        assert max(scale) < 0.45 and max(v) < 0.45, (scale, v)
    else:
        # the decision asks for full speed (how much of it cmd_vel reaches in one frame
        # depends on the controller's rate limit and tick timing)
        assert max(lc) > 0.99 and max(scale) > 0.99, (lc, scale)
        assert max(v) > 0.2, v
    assert lc[-1] == pytest.approx(0.19450, abs=1e-4)


# ----------------------------------------------------------------- clock jumps

def test_sim_time_reset_no_crash_no_stale_driving(results_graph):
    probe, rig, procs, tmp = results_graph
    sim = [*IN_RG, '-p', 'use_sim_time:=true']
    procs['fusion'] = NodeProcess('indicator_fusion', ['--ros-args', *sim], tmp / 'fusion.log')
    procs['ctrl'] = NodeProcess('drive_controller', [
        '--ros-args', *sim, '-p', 'start_enabled:=true', '-p', f'timeout:={CTRL_TIMEOUT}',
        *FAST], tmp / 'ctrl.log')
    _wait_graph(probe, rig, procs, clock_subs=2)
    rig.sim_ns = 100 * NS
    rig.feed(1.0, sim=True)
    assert driving(probe), _state(probe, procs)
    # 1) sim time reset to 0 (a new episode): the old inputs are dropped, nothing drives
    #    from them; fresh frames on the new clock drive again
    rig.sim_ns = 0
    t_jump = time.monotonic()
    c = Clock()
    rig.clock.publish(c)
    probe.spin(0.3)
    jumped = probe.sent_after(t_jump + 0.05)
    assert all(cmd == (0.0, 0.0) for cmd in jumped), jumped[:5]
    rig.feed(1.0, sim=True)
    assert driving(probe), ('no driving after the sim-time reset', _state(probe, procs))
    for name, p in procs.items():
        assert p.alive() and 'Traceback' not in p.output(), (name, p.output()[-800:])


def test_bag_loop_stamps_jump_back_no_crash_drives_again(results_graph):
    probe, rig, procs, tmp = results_graph
    procs['fusion2'] = NodeProcess('indicator_fusion', ['--ros-args', *IN_RG],
                                   tmp / 'fusion2.log')
    procs['ctrl2'] = NodeProcess('drive_controller', [
        '--ros-args', *IN_RG, '-p', 'start_enabled:=true', '-p', f'timeout:={CTRL_TIMEOUT}',
        *FAST], tmp / 'ctrl2.log')
    _wait_graph(probe, rig, procs)
    now = probe.node.get_clock().now().nanoseconds
    rig.feed(1.0, stamp0=now)
    assert driving(probe)
    probe.cmds.clear()
    probe.indicators.clear()
    rig.feed(1.5, stamp0=now - 30 * NS)                 # the loop: stamps jump back
    assert driving(probe), ('fusion ignored the looped bag for good', len(probe.indicators))
    assert 'center stamps jumped back by 30.' in procs['fusion2'].output()
    for name, p in procs.items():
        if name in ('fusion2', 'ctrl2'):
            assert p.alive(), (name, p.output()[-500:])
        assert 'Traceback' not in p.output(), (name, p.output()[-800:])


# ----------------------------------------------------------------- camera flood

def test_camera_flood_bounded_latency_flat_memory_drops_reported(onnx_models, tmp_path):  # noqa: F811
    import rclpy

    # its own namespace: the module's `chain` (perception x3, fusion, controller) is still up
    # and on /center it ran inference on every flooded frame too (CI: 5 outputs in 4 s)
    ingest = NodeProcess('camera_ingest', ['--ros-args', '-r', '__ns:=/flood'],
                         tmp_path / 'ingest.log')
    perc = NodeProcess('perception', ['--ros-args', '-r', '__ns:=/flood', '-p',
                                      'role:=center', '-p',
                                      f'model:={onnx_models.perception}'],
                       tmp_path / 'perception.log')
    ctx, node = _context_node('flood_probe')
    ex = None
    try:
        raw = node.create_publisher(Image, '/flood/image_raw', SENSOR_QOS)
        lat: list[tuple[float, float]] = []
        out = node.create_subscription(Image, '/flood/bottom_pixels', lambda m: lat.append(
            (time.time(), time.time() - (m.header.stamp.sec + m.header.stamp.nanosec * 1e-9))),
            LATEST)
        diags: list = []
        node.create_subscription(DiagnosticArray, '/diagnostics', lambda m: diags.extend(
            s for s in m.status if s.name == '/flood/camera_ingest'), 50)
        assert spin_until(node, lambda: raw.get_subscription_count() > 0
                          and matched(out), 40.0)
        ex = SingleThreadedExecutor(context=ctx)
        ex.add_node(node)
        bgr = np.random.default_rng(2).integers(0, 256, (256, 320, 3), dtype=np.uint8)
        msg = numpy_to_image(bgr, 'bgr8')
        rate = 1000.0                                   # 33x a 30 Hz camera
        sent = 0
        rss: dict[str, list[float]] = {'ingest': [], 'perception': []}
        t0 = time.time()
        next_rss = t0 + 1.0
        while time.time() - t0 < 4.0:
            msg.header = make_header(int(time.time() * NS), 'center_camera')
            raw.publish(msg)
            sent += 1
            while time.time() < t0 + sent / rate:
                ex.spin_once(timeout_sec=0.0005)
            if time.time() >= next_rss:
                next_rss += 1.0
                rss['ingest'].append(rss_mb(ingest.proc.pid))
                rss['perception'].append(rss_mb(perc.proc.pid))
        end = time.monotonic() + 2.5                    # one more diagnostics period
        while time.monotonic() < end:
            ex.spin_once(timeout_sec=0.01)
        late = [d for t, d in lat if t - t0 > 1.0]
        assert len(late) >= 20, (sent, len(lat))
        assert float(np.median(late)) < 0.1 and float(np.percentile(late, 90)) < 0.25, late
        assert len(lat) < 0.8 * sent, (len(lat), sent)  # frames were dropped on the way
        for name, series in rss.items():                # memory flat: no queue grows
            assert max(series) - series[0] < 15.0, (name, series)
        values = {kv.key: kv.value for kv in diags[-1].values}
        frames_in, dropped = int(values['frames_in']), int(values['dropped'])
        assert dropped > 0, values                       # the drops are reported ...
        assert frames_in + dropped <= sent, (values, sent)  # ... and never over-counted
        assert ingest.alive() and perc.alive()
    finally:
        if ex is not None:
            ex.remove_node(node)
        node.destroy_node()
        rclpy.shutdown(context=ctx)
        ingest.stop()
        perc.stop()
