"""Faults in the running graph, each over real processes and DDS.

* a side camera stops -> fusion's center-only rule within side_timeout, flagged in the
  indicators and WARN in /diagnostics;
* the center camera stops, or its perception process is SIGKILLed -> cmd_vel zero within
  0.5 s (controller timeout 0.35 s + one 20 Hz watchdog period); a restarted perception
  driving again through the old processes is test/test_restart_recovery.py;
* the controller is SIGKILLed and restarted -> disabled until ``enable`` (the default
  start_enabled:=false), never a stale command, not even when enabled without fresh inputs;
* a camera floods at 33x its rate -> bounded latency, flat memory, frames dropped and the
  drop count in camera_ingest's /diagnostics;
* clock jumps (sim time reset; a bag loop restarting the stamps) -> no crash, zero commands
  until fresh inputs, then driving again;
* perception misses a seen obstacle for one frame -> Lc stays low (min_wc_rise), no speed-up.

Perception runs the seeded random ONNX network (test/helpers/models_fixture.py); its outputs
are arbitrary but deterministic, so "driving" is any nonzero cmd_vel and "stopped" is (0, 0).

Every test starts from a known state, whatever ran before it: the camera-chain tests share
one module graph that :meth:`Chain.reset` restores and checks (every process up, a probe no
SIGKILL has touched, driving on three cameras); the other tests start processes of their own
in namespaces of their own.
"""
from __future__ import annotations

import os
import signal
import time
from contextlib import contextmanager

import numpy as np
import pytest
from conftest import NodeProcess, matched, spin_until
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import Twist
from rclpy.executors import SingleThreadedExecutor
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Image, JointState
from std_msgs.msg import Bool

from helpers.models_fixture import onnx_models  # noqa: F401  (pytest fixture)
from multicam_drive.core.camera import CAMERA_NAMES
from multicam_drive.drive_nodes.qos import COMMAND_QOS, QUEUED_QOS, RESULT_QOS, SENSOR_QOS, VIEW_QOS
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
LATEST = VIEW_QOS    # the newest frame only, best effort: a reader that never queues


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
        self.last_stamp: int | None = None     # of the newest frame :meth:`feed` published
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
            self.last_stamp = self.node.get_clock().now().nanoseconds
            for c in cams:
                msg = self.images[c]
                msg.header = make_header(self.last_stamp, f'{c}_camera')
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


class Chain:
    """perception x3 -> indicator_fusion -> drive_controller (enabled), camera images from
    the test's probe: started once for the module, brought to one known state before each
    test by :meth:`reset`."""

    def __init__(self, models, logs):
        self.logs = logs
        self.args = {c: ('perception', ['--ros-args', '-r', f'__ns:=/{c}', '-p', f'role:={c}',
                                        '-p', f'model:={models.perception}'])
                     for c in CAMERA_NAMES}
        self.args['fusion'] = ('indicator_fusion', ['--ros-args', '-p', 'side_timeout:=0.5'])
        self.args['controller'] = ('drive_controller', [
            '--ros-args', '-p', 'start_enabled:=true', '-p', f'timeout:={CTRL_TIMEOUT}',
            *FAST])
        self.procs: dict[str, NodeProcess] = {}
        self.starts = 0
        self.ctx = self.probe = None
        for name in self.args:
            self.start(name)

    def start(self, name: str) -> None:
        """(Re)start one process of the chain."""
        if name in self.procs:
            self.procs[name].stop()
        script, args = self.args[name]
        self.starts += 1
        self.procs[name] = NodeProcess(script, args, self.logs / f'{name}_{self.starts}.log')

    def kill(self, name: str) -> float:
        """SIGKILL one process; returns when (monotonic)."""
        self.procs[name].proc.send_signal(signal.SIGKILL)
        self.procs[name].proc.wait(10)
        return time.monotonic()

    def new_probe(self) -> Probe:
        """A probe on a new DDS participant, connected to every camera reader and to cmd_vel
        and indicators."""
        if self.probe is not None:
            _close(self.probe, self.ctx, {})
        self.ctx, node = _context_node(f'faults_probe_{self.starts}')
        self.probe = Probe(node)
        assert self.probe.until(self.probe.connected, 40.0), self.outputs()
        return self.probe

    def outputs(self) -> dict:
        return {n: p.output()[-500:] for n, p in self.procs.items()}

    def reset(self) -> Probe:
        """Every process running (a dead one restarted), connected to the module's one
        probe, the chain driving on all three cameras (the newest indicators fused without
        the center-only rule), and the probe's logs emptied: the state each chain test
        starts from, whatever ran before. The probe stays the same participant throughout,
        as a robot's camera driver and controller do when a node restarts."""
        dead = [n for n, p in self.procs.items() if not p.alive()]
        for name in dead:
            self.start(name)
        probe = self.probe
        assert probe.until(probe.connected, 40.0), self.outputs()
        probe.cmds.clear()
        probe.indicators.clear()
        probe.diags.clear()
        end = time.monotonic() + 30.0
        while time.monotonic() < end and not three_camera_driving(probe):
            probe.feed(0.5)
        assert three_camera_driving(probe), ('chain not driving on three cameras', dead,
                                             probe.cmds[-3:], probe.indicators[-1:],
                                             self.outputs())
        probe.cmds.clear()
        probe.indicators.clear()
        probe.diags.clear()
        return probe

    def close(self) -> None:
        if self.probe is not None:
            _close(self.probe, self.ctx, {})
        for p in self.procs.values():
            p.stop()


def three_camera_driving(probe: Probe) -> bool:
    """Driving, and the indicators of the newest frame fed were fused from all three
    cameras (not the center-only rule)."""
    return driving(probe) and any(d['stamp_ns'] == probe.last_stamp
                                  and d['center_only'] == 0.0 for _, d in probe.indicators)


@pytest.fixture(scope='module')
def chain_graph(onnx_models, tmp_path_factory):  # noqa: F811
    graph = Chain(onnx_models, tmp_path_factory.mktemp('faults'))
    try:
        graph.new_probe()
        yield graph
    finally:
        graph.close()


@pytest.fixture
def chain(chain_graph) -> Chain:
    """The module's chain, reset to its known state (asserted) for this test."""
    chain_graph.reset()
    return chain_graph


def test_side_camera_stops_center_only_rule_flagged(chain):
    probe, procs = chain.probe, chain.procs
    t_stop = time.monotonic()
    probe.feed(2.2, cams=('center', 'right'))          # the left camera has stopped
    first = next((t for t, d in probe.indicators if d['center_only'] == 1.0), None)
    assert first is not None, 'fusion never fell back to the center-only rule'
    assert first - t_stop <= 0.5 + 0.2                  # side_timeout + a frame or two
    later = [d['center_only'] for t, d in probe.indicators if t > first + 0.1]
    # 2.2 s of 20 Hz frames, the fallback within 0.7 s: some 30 frames after it
    assert len(later) >= 10 and set(later) == {1.0}, later
    assert driving(probe)                               # the center-only rule still drives
    warn = probe.diag('/indicator_fusion', t_stop + 0.6)
    assert warn, 'no fusion diagnostics'
    assert warn[-1].level == DiagnosticStatus.WARN, warn[-1]
    assert warn[-1].message == 'side camera missing: center-only rule'
    assert {kv.key: kv.value for kv in warn[-1].values}['center_only'] == '1'
    assert "side camera(s) ['left'] silent" in procs['fusion'].output()
    probe.feed(0.6)                                     # back: the three-camera rule
    assert probe.until(lambda: three_camera_driving(probe), 5.0), probe.indicators[-3:]


def test_center_camera_stops_zero_within_half_a_second(chain):
    probe = chain.probe
    t_last = probe.feed(0.05, cams=('center', 'left', 'right'))
    probe.feed(1.0, cams=('left', 'right'))             # the center camera has stopped
    zero = probe.first_zero_after(t_last)
    assert zero is not None and zero - t_last <= 0.5, (zero, t_last)
    after = [(v, w) for t, v, w, _ in probe.cmds if t >= zero]
    # stale while enabled: the watchdog's zeros at 20 Hz for the rest of the second
    assert len(after) >= 5 and set(after) == {(0.0, 0.0)}, after
    probe.feed(0.6)
    assert probe.until(lambda: driving(probe), 5.0), \
        'did not drive again once the center camera came back'


def test_center_perception_sigkill_zero_within_half_a_second(chain):
    probe, procs = chain.probe, chain.procs
    t_kill = chain.kill('center')
    probe.feed(1.0)
    zero = probe.first_zero_after(t_kill)
    assert zero is not None and zero - t_kill <= 0.5, (zero, t_kill)
    after = [(v, w) for t, v, w, _ in probe.cmds if t >= zero]
    assert len(after) >= 5 and set(after) == {(0.0, 0.0)}, after
    assert procs['fusion'].alive() and procs['controller'].alive()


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
        self.clock = node.create_publisher(Clock, '/clock', QUEUED_QOS)
        self.sim_ns: int | None = None

    def publish(self, stamp_ns: int, center: np.ndarray | None = None,
                steering: float = 0.3) -> None:
        """One frame of results: free road, and ``center``'s rows on the center camera."""
        rows = np.full(W, 32.0)
        for side in ('left', 'right'):
            h = make_header(stamp_ns, f'{side}_camera')
            self.pubs[f'/{side}/bottom_pixels'].publish(bottom_pixels_to_msg(rows, h))
            self.pubs[f'/{side}/intersection'].publish(intersection_to_msg(0.0, h))
        h = make_header(stamp_ns, 'center_camera')
        self.pubs['/center/steering'].publish(steering_to_msg(steering, h))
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
                stamp = self.tick(int(NS / rate))
            elif stamp0 is not None:
                stamp = stamp0 + i * int(NS / rate)
            else:
                stamp = self.probe.node.get_clock().now().nanoseconds
            self.publish(stamp, center)
            i += 1
            self.probe.spin(1.0 / rate)
        return i

    def tick(self, dt_ns: int) -> int:
        """Advance the simulated clock by ``dt_ns`` and publish it on /clock; its new time."""
        self.sim_ns += dt_ns
        self.publish_clock(self.sim_ns)
        return self.sim_ns

    def publish_clock(self, t_ns: int) -> None:
        c = Clock()
        c.clock.sec, c.clock.nanosec = divmod(t_ns, NS)
        self.clock.publish(c)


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
    # disabled at start (the default); zeros at 20 Hz while disabled, so that what the
    # controller sends while disabled reaches the probe and is checked: by default a
    # disabled controller sends one zero and then leaves cmd_vel to other drivers
    ctrl_args = ['--ros-args', *IN_RG, '-p', f'timeout:={CTRL_TIMEOUT}',
                 '-p', 'zero_while_disabled:=true', *FAST]
    procs['fusion'] = NodeProcess('indicator_fusion', ['--ros-args', *IN_RG],
                                  tmp / 'fusion.log')
    procs['ctrl'] = NodeProcess('drive_controller', ctrl_args, tmp / 'ctrl.log')
    _wait_graph(probe, rig, procs)
    rig.feed(0.5)
    before = [(v, w) for _, v, w, _ in probe.cmds]
    assert len(before) >= 5 and set(before) == {(0.0, 0.0)}, before[-5:]  # disabled at start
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
    assert len(after) >= 10 and set(after) == {(0.0, 0.0)}, after[:5]
    assert "disabled until std_msgs/Bool true arrives on 'enable'" in procs['ctrl2'].output()
    # the restarted node's /diagnostics writer (1 Hz) may be matched later than its cmd_vel
    assert probe.until(lambda: probe.diag(f'{RG}/drive_controller', t_restart), 10.0)
    states = [s.message for s in probe.diag(f'{RG}/drive_controller', t_restart)]
    assert set(states) == {'disabled'}, states
    # enabled while the inputs are stale: still no command from old data. Stale means
    # nothing from fusion for longer than the timeout: a loaded fusion may still publish its
    # backlog after the feed stopped, and what arrives counts as fresh
    assert probe.until(lambda: probe.indicators and time.monotonic() - probe.indicators[-1][0]
                       > CTRL_TIMEOUT + 0.3, 10.0)
    t_enable = time.monotonic()
    rig.enable.publish(Bool(data=True))
    probe.spin(0.5)
    stale = probe.sent_after(t_enable)
    # stale while enabled: the watchdog's zeros, 20 Hz for 0.5 s
    assert len(stale) >= 3 and set(stale) == {(0.0, 0.0)}, stale[:5]
    assert feed_until_full_speed(probe, rig), probe.cmds[-5:]    # fresh inputs: drives
    assert probe.cmds[-1][1] == pytest.approx(1.0, abs=1e-3)


# ----------------------------------------------------------------- a missed obstacle

@pytest.mark.parametrize('rise', [None, 0.0], ids=['default', 'per_frame'])
def test_one_frame_that_misses_an_obstacle_does_not_drive_into_it(tmp_path, rise):
    """An obstacle across the center camera (row 110: min(Wc) = 0.17895, Lc = 0.1945), then
    one frame in which perception misses it (a free road), then the obstacle again; stamps
    50 ms apart (a 20 Hz camera). With the default min_wc_rise (1.0 /s) that frame may lift
    min(Wc) by 0.05 only: 0.22895, Lc = sigmoid(20 (0.22895 - 0.25)) = 0.3963, still the
    avoid branch, and the speed stays under 0.45 m/s. Per frame (min_wc_rise 0, the
    method's own rule) the same frame reads Lc = 1: the keep branch, its decision at full
    speed toward the obstacle."""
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

    def fused(stamp: int) -> bool:
        return any(d['stamp_ns'] == stamp for _, d in probe.indicators)

    # each frame only once fusion has fused the one before: fusion takes the newest complete
    # frame, so on a loaded machine a frame still queued when the next arrives is skipped
    # (right for a robot, but then this case would test nothing). The pause before the
    # missed frame keeps its command at least a frame period after the previous one at the
    # controller, as a 20 Hz camera does, though the controller may see the previous frame
    # later than the probe: the speed-up limit (20 m/s^2) lets a command rise by 1 m/s in
    # 50 ms but by 5 mm/s only when two frames reach the controller 0.25 ms apart
    assert probe.until(lambda: fused(t0 + (n - 1) * frame), 5.0), _state(probe, procs)
    assert probe.indicators[-1][1]['Lc'] == pytest.approx(0.19450, abs=1e-4)
    probe.spin(0.1)
    t_miss = time.monotonic()
    missed = t0 + n * frame
    rig.publish(missed)                                          # the missed frame
    assert probe.until(lambda: fused(missed), 5.0), _state(probe, procs)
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

def driving_since(probe: Probe, t: float) -> bool:
    """A nonzero command among the last three sent after ``t`` (monotonic)."""
    return any(c != (0.0, 0.0) for c in probe.sent_after(t)[-3:])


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
    # the episode's last frame steers the other way, so its command is known when it comes
    # (w below the 0.45 rad/s of steering 0.3): then fusion and the controller have nothing
    # of the old episode left to send (on a clock that stands still an enabled controller
    # with fresh input sends nothing more), and what is sent after the reset answers the
    # reset alone
    probe.spin(0.1)
    t_last = time.monotonic()
    last = rig.tick(NS // 20)
    rig.publish(last, steering=-0.3)
    assert probe.until(lambda: any(d['stamp_ns'] == last for _, d in probe.indicators)
                       and any(w < 0.44 for _, w in probe.sent_after(t_last)), 10.0), \
        _state(probe, procs)
    assert driving(probe), _state(probe, procs)
    # 1) sim time reset to 0 (a new episode, its simulator paused at the start): the old
    #    input is dropped, nothing drives from it: the stale controller's watchdog zeros.
    #    /clock is best effort: it is sent again until the controller answers, as a paused
    #    simulator keeps publishing its clock
    rig.sim_ns = 0
    t_jump = time.monotonic()
    end = t_jump + 5.0
    while time.monotonic() < end and not probe.sent_after(t_jump):
        rig.publish_clock(0)
        probe.spin(0.05)
    probe.spin(0.3)
    jumped = probe.sent_after(t_jump)
    assert len(jumped) >= 3 and set(jumped) == {(0.0, 0.0)}, (jumped[:5], _state(probe, procs))
    # 2) fresh frames on the new clock drive again
    t_fresh = time.monotonic()
    rig.feed(1.0, sim=True)
    assert probe.until(lambda: driving_since(probe, t_fresh), 5.0), (
        'no driving after the sim-time reset', _state(probe, procs))
    for name, p in procs.items():
        assert p.alive() and 'Traceback' not in p.output(), (name, p.output()[-800:])


def test_bag_loop_stamps_jump_back_no_crash_drives_again(results_graph):
    probe, rig, procs, tmp = results_graph
    procs['fusion'] = NodeProcess('indicator_fusion', ['--ros-args', *IN_RG],
                                  tmp / 'fusion.log')
    procs['ctrl'] = NodeProcess('drive_controller', [
        '--ros-args', *IN_RG, '-p', 'start_enabled:=true', '-p', f'timeout:={CTRL_TIMEOUT}',
        *FAST], tmp / 'ctrl.log')
    _wait_graph(probe, rig, procs)
    now = probe.node.get_clock().now().nanoseconds
    t_feed = time.monotonic()
    rig.feed(1.0, stamp0=now)
    assert probe.until(lambda: driving_since(probe, t_feed), 5.0), _state(probe, procs)
    t_loop = time.monotonic()
    looped = now - 30 * NS
    rig.feed(1.5, stamp0=looped)                        # the loop: stamps jump back
    assert probe.until(lambda: driving_since(probe, t_loop) and any(
        looped <= d['stamp_ns'] < now for _, d in probe.indicators), 5.0), (
        'fusion ignored the looped bag for good', _state(probe, procs))
    assert 'center stamps jumped back by 30.' in procs['fusion'].output()
    for name, p in procs.items():
        assert p.alive() and 'Traceback' not in p.output(), (name, p.output()[-800:])


# ----------------------------------------------------------------- camera flood

def test_camera_flood_bounded_latency_flat_memory_drops_reported(onnx_models, tmp_path):  # noqa: F811
    import rclpy

    # its own namespace: the module's chain (perception x3, fusion, controller) is still up,
    # and its /center perception would run inference on every flooded frame too, starving
    # this one of CPU on a small machine
    # both nodes share one CPU, so that the flood outruns them on any machine: on two fast
    # idle cores of their own they kept up with 80 % of it and had nothing to drop, and
    # the drops and their count would go untested
    one_cpu = {max(os.sched_getaffinity(0))}
    ingest = NodeProcess('camera_ingest', ['--ros-args', '-r', '__ns:=/flood'],
                         tmp_path / 'ingest.log', cpus=one_cpu)
    perc = NodeProcess('perception', ['--ros-args', '-r', '__ns:=/flood', '-p',
                                      'role:=center', '-p',
                                      f'model:={onnx_models.perception}'],
                       tmp_path / 'perception.log', cpus=one_cpu)
    ctx, node = _context_node('flood_probe')
    ex = None
    try:
        raw = node.create_publisher(Image, '/flood/image_raw', SENSOR_QOS)
        lat: list[tuple[float, float]] = []
        out = node.create_subscription(Image, '/flood/bottom_pixels', lambda m: lat.append(
            (time.time(), time.time() - (m.header.stamp.sec + m.header.stamp.nanosec * 1e-9))),
            LATEST)
        diags: list = []            # (sent: DDS source timestamp, time.time() ns; status)
        node.create_subscription(DiagnosticArray, '/diagnostics', lambda m, info: diags.extend(
            (info['source_timestamp'], s) for s in m.status
            if s.name == '/flood/camera_ingest'), 50)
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
        # the counts once every flooded frame is in: a status sent 0.2 s after the flood
        # (1 Hz: at most 1.2 s; the frames still queued are taken by then)
        t_end_ns = time.time_ns() + 200_000_000
        end = time.monotonic() + 5.0
        while time.monotonic() < end and not (diags and diags[-1][0] > t_end_ns):
            ex.spin_once(timeout_sec=0.01)
        assert diags and diags[-1][0] > t_end_ns, diags[-1:]
        late = [d for t, d in lat if t - t0 > 1.0]
        assert len(late) >= 20, (sent, len(lat))
        assert float(np.median(late)) < 0.1 and float(np.percentile(late, 90)) < 0.25, late
        assert len(lat) < 0.8 * sent, (len(lat), sent)  # frames were dropped on the way
        for name, series in rss.items():                # memory flat: no queue grows
            assert max(series) - series[0] < 15.0, (name, series)
        values = {kv.key: kv.value for kv in diags[-1][1].values}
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
