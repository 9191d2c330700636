"""indicator_fusion + drive_controller as real processes over DDS.

The test process publishes synthetic per-camera perception results (as perception nodes
would) and reads cmd_vel. The controller runs with very high rate limits so its output equals
Algorithm 1's target: linear.x = Lc * v_max, angular.z = steering * max_yaw_rate, with
v_max = 1 m/s and max_yaw_rate = 1.5 rad/s. Expected values are the hand-computed cases of
test_indicators_controller.py, docs/method.md's worked cases, so fusion runs with the paper's Wc
(``center_window:=0.5``) and its per-frame Lc (``min_wc_rise:=0.0``); the package defaults
(the whole camera, a rate limit on min(Wc)'s rise) are covered in
test_indicators_controller.py).
"""
from __future__ import annotations

import time

import numpy as np
import pytest
from conftest import NodeProcess, matched, spin_until
from geometry_msgs.msg import Twist
from nav_msgs.msg import Odometry
from sensor_msgs.msg import Image, JointState
from std_msgs.msg import Bool

from multicam_drive.drive_nodes.qos import COMMAND_QOS, QUEUED_QOS, RESULT_QOS
from multicam_drive.msg_bridges.results import (
    INDICATOR_FIELDS,
    bottom_pixels_to_msg,
    command_to_msg,
    intersection_to_msg,
    make_header,
    steering_to_msg,
)

W, H = 160, 128
FREE = 32.0
YAW = 1.5
TIMEOUT = 0.5
WATCHDOG_HZ = 20.0

pytestmark = pytest.mark.timeout(240)


def rows(v):
    return np.full(W, float(v))


class Rig:
    """Publishers standing in for three perception nodes, plus cmd_vel / indicators probes."""

    def __init__(self, node):
        self.node = node
        self.pubs = {t: node.create_publisher(Image if t.endswith('bottom_pixels') else
                                              JointState, t, RESULT_QOS)
                     for t in ('center/bottom_pixels', 'center/steering', 'left/bottom_pixels',
                               'left/intersection', 'right/bottom_pixels',
                               'right/intersection')}
        self.cmd_pub = node.create_publisher(JointState, 'command', COMMAND_QOS)
        self.odom_pub = node.create_publisher(Odometry, 'odom', QUEUED_QOS)
        self.estop_pub = node.create_publisher(Bool, 'estop', COMMAND_QOS)
        self.cmds: list[tuple[float, float, float]] = []   # (receive time, v, w)
        self.indicators: list[JointState] = []
        self.subs = [node.create_subscription(Twist, 'cmd_vel', self._on_cmd, COMMAND_QOS),
                     node.create_subscription(JointState, 'indicators', self.indicators.append,
                                              RESULT_QOS)]

    def _on_cmd(self, msg: Twist) -> None:
        self.cmds.append((time.monotonic(), msg.linear.x, msg.angular.z))

    def wait_connected(self, timeout=20.0) -> None:
        ok = spin_until(self.node, lambda: all(p.get_subscription_count() > 0 for p in
                                               [*self.pubs.values(), self.cmd_pub,
                                                self.odom_pub, self.estop_pub])
                        and matched(*self.subs), timeout)
        assert ok, 'fusion/controller did not connect'

    def publish(self, center, left=None, right=None, s_p=0.0, p_left=0.0, p_right=0.0,
                command=None, speed=None, sides=('left', 'right')) -> None:
        stamp = self.node.get_clock().now().nanoseconds
        if command is not None:
            self.cmd_pub.publish(command_to_msg(command, 1.0, make_header(stamp)))
        if speed is not None:
            o = Odometry()
            o.twist.twist.linear.x = float(speed)
            self.odom_pub.publish(o)
        for side, r, p in (('left', left, p_left), ('right', right, p_right)):
            if side in sides:
                h = make_header(stamp, f'{side}_camera')
                self.pubs[f'{side}/bottom_pixels'].publish(bottom_pixels_to_msg(
                    rows(FREE) if r is None else r, h))
                self.pubs[f'{side}/intersection'].publish(intersection_to_msg(p, h))
        h = make_header(stamp, 'center_camera')
        self.pubs['center/steering'].publish(steering_to_msg(s_p, h))
        self.pubs['center/bottom_pixels'].publish(bottom_pixels_to_msg(center, h))
        self.last_publish = time.monotonic()

    def drive(self, seconds: float = 0.6, rate: float = 20.0, **scene) -> tuple[float, float]:
        """Publish the scene at ``rate`` for ``seconds``; return the steady-state (v, w): the
        median of the last 5 commands, so one safety zero from a CPU stall on a loaded machine
        does not decide the case."""
        self.cmds.clear()
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.publish(**scene)
            spin_until(self.node, lambda: False, 1.0 / rate)
        spin_until(self.node, lambda: False, 0.1)
        assert self.cmds, 'no cmd_vel received'
        tail = np.array([(v, w) for _, v, w in self.cmds[-5:]])
        return float(np.median(tail[:, 0])), float(np.median(tail[:, 1]))


@pytest.fixture(scope='module')
def graph(tmp_path_factory):
    import rclpy
    from rclpy.context import Context

    logs = tmp_path_factory.mktemp('nodes')
    # docs/method.md's worked cases: the paper's Wc (the middle half) and its navigate branch,
    # entered wherever M_i > m_eps, theta_t alone (nav_bearing 0, nav_follow_net 0;
    # test_navigate_gate.py has the defaults')
    fusion = NodeProcess('indicator_fusion', [
        '--ros-args', '-p', 'side_timeout:=0.4', '-p', 'odom_timeout:=5.0',
        '-p', 'assumed_speed:=1.0', '-p', 'center_window:=0.5', '-p', 'min_wc_rise:=0.0',
        '-p', 'nav_bearing:=0.0', '-p', 'nav_follow_net:=0.0',
        '-p', 'nav_slow:=0.0'],
        logs / 'fusion.log')
    controller = NodeProcess('drive_controller', [
        '--ros-args', '-p', 'start_enabled:=true', '-p', 'v_max:=1.0',
        '-p', f'max_yaw_rate:={YAW}', '-p', 'max_accel:=20.0', '-p', 'max_decel:=50.0',
        '-p', 'max_yaw_accel:=100.0', '-p', f'timeout:={TIMEOUT}',
        '-p', f'rate_hz:={WATCHDOG_HZ}'], logs / 'controller.log')
    ctx = Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node('fusion_controller_probe', context=ctx)
    rig = Rig(node)
    try:
        rig.wait_connected()
        rig.drive(0.5, center=rows(FREE), speed=1.0)  # warm up
        yield rig, fusion, controller
    finally:
        node.destroy_node()
        rclpy.shutdown(context=ctx)
        for p in (fusion, controller):
            p.stop()


def test_clear_road_keeps_lane(graph):
    rig, *_ = graph
    v, w = rig.drive(center=rows(FREE), left=rows(FREE), right=rows(FREE), s_p=0.2, speed=1.0,
                     command='go_forward')
    assert v == pytest.approx(1.0, abs=1e-3)
    assert w == pytest.approx(0.2 * YAW, abs=1e-3)
    names = list(rig.indicators[-1].name)
    assert tuple(names) == INDICATOR_FIELDS
    ind = dict(zip(names, rig.indicators[-1].position))
    assert ind['branch'] == 0 and ind['center_only'] == 0
    assert rig.indicators[-1].header.frame_id == 'center_camera'


def _obstacle():
    c = rows(FREE)
    c[40:120] = 110.0
    return c


def test_obstacle_ahead_turns_to_the_freer_side(graph):
    rig, *_ = graph
    v, w = rig.drive(center=_obstacle(), left=rows(FREE), right=rows(100.0), speed=1.0)
    assert v == pytest.approx(0.19447, abs=2e-3)
    assert w == pytest.approx(0.3906 * YAW, abs=3e-3)
    v, w = rig.drive(center=_obstacle(), left=rows(100.0), right=rows(FREE), speed=1.0)
    assert w == pytest.approx(-0.3906 * YAW, abs=3e-3)


def test_turn_left_at_intersection(graph):
    rig, *_ = graph
    v, w = rig.drive(center=rows(FREE), left=rows(FREE), right=rows(90.0), p_left=0.9,
                     command='turn_left', speed=1.0)
    assert v == pytest.approx(1.0, abs=1e-3)
    assert w == pytest.approx(0.1921 * YAW, abs=3e-3)
    rig.drive(0.2, center=rows(FREE), command='go_forward', speed=1.0)


def test_blocked_everywhere_stops_and_slow_speed_raises_lateral_safety(graph):
    rig, *_ = graph
    v, _ = rig.drive(center=rows(120.0), left=rows(120.0), right=rows(120.0), speed=0.3)
    assert v == pytest.approx(0.02857, abs=1e-3)
    left = rows(FREE)
    left[80:] = 124.0
    _, w_fast = rig.drive(center=rows(FREE), left=left, right=rows(FREE), s_p=0.5, speed=0.9)
    _, w_slow = rig.drive(center=rows(FREE), left=left, right=rows(FREE), s_p=0.5, speed=0.2)
    assert w_fast == pytest.approx(0.5 * 0.18566 * YAW, abs=3e-3)
    assert w_slow == pytest.approx(0.5 * 0.88566 * YAW, abs=3e-3)


def test_inputs_stop_then_cmd_vel_is_zero_within_timeout_plus_one_period(graph):
    rig, *_ = graph
    rig.drive(center=rows(FREE), s_p=0.2, speed=1.0)
    last_input = rig.last_publish
    assert rig.cmds[-1][1] > 0.9
    rig.cmds.clear()
    spin_until(rig.node, lambda: any(v == 0.0 and w == 0.0 for _, v, w in rig.cmds), 3.0)
    zero_at = next(t for t, v, w in rig.cmds if v == 0.0 and w == 0.0)
    # the stale timer fires `timeout` after the newest input: not early, at most DDS late
    assert TIMEOUT - 0.05 <= zero_at - last_input <= TIMEOUT + 0.06
    # and it keeps sending zeros while inputs stay absent
    rig.cmds.clear()
    spin_until(rig.node, lambda: False, 0.3)
    assert len(rig.cmds) >= 3 and all(v == 0.0 and w == 0.0 for _, v, w in rig.cmds)


def test_estop_stops_at_once_and_holds(graph):
    rig, *_ = graph
    assert rig.drive(center=rows(FREE), speed=1.0)[0] > 0.9
    t0 = time.monotonic()
    rig.cmds.clear()
    rig.estop_pub.publish(Bool(data=True))
    spin_until(rig.node, lambda: bool(rig.cmds) and rig.cmds[-1][1] == 0.0, 2.0)
    assert rig.cmds and rig.cmds[-1][1] == 0.0
    assert rig.cmds[-1][0] - t0 < 0.2
    spin_until(rig.node, lambda: False, 0.2)
    rig.cmds.clear()
    # fresh inputs: still stopped, and silent (the one zero said it; cmd_vel is free for
    # another driver)
    end = time.monotonic() + 0.6
    while time.monotonic() < end:
        rig.publish(center=rows(FREE), speed=1.0)
        spin_until(rig.node, lambda: False, 0.05)
    assert rig.cmds == [] and rig.indicators, rig.cmds[:5]
    rig.estop_pub.publish(Bool(data=False))
    assert rig.drive(0.4, center=rows(FREE), speed=1.0)[0] > 0.9


def test_side_camera_missing_falls_back_to_center_only(graph):
    rig, fusion, _ = graph
    rig.drive(0.8, center=rows(FREE), left=rows(FREE), right=rows(FREE), speed=1.0,
              sides=('right',))
    ind = dict(zip(rig.indicators[-1].name, rig.indicators[-1].position))
    assert ind['center_only'] == 1.0
    assert 'center-only rule' in fusion.output()
    rig.drive(0.4, center=rows(FREE), speed=1.0)
    ind = dict(zip(rig.indicators[-1].name, rig.indicators[-1].position))
    assert ind['center_only'] == 0.0


def test_malformed_messages_are_logged_and_skipped(graph):
    rig, fusion, controller = graph
    bad = bottom_pixels_to_msg(rows(FREE), make_header(1))
    bad.encoding = 'rgb8'
    nan = bottom_pixels_to_msg(np.full(W, np.nan), make_header(2))
    short = bottom_pixels_to_msg(rows(FREE), make_header(3))
    short.data = bytes(short.data[:10])
    for m in (bad, nan, short):
        rig.pubs['center/bottom_pixels'].publish(m)
    rig.pubs['center/steering'].publish(steering_to_msg(float('nan'), make_header(4)))
    bogus = JointState(name=['turn_around'], position=[1.0])
    rig.cmd_pub.publish(bogus)
    spin_until(rig.node, lambda: False, 0.5)
    # still alive and driving on good data
    v, w = rig.drive(center=rows(FREE), s_p=0.2, speed=1.0, command='go_forward')
    assert (v, w) == pytest.approx((1.0, 0.2 * YAW), abs=1e-3)
    assert fusion.alive() and controller.alive()
    log = fusion.output()
    for kind in ('encoding', 'nan', 'size', 'command'):
        assert f'rejected input [{kind}]' in log, kind
    assert "bottom_pixels.encoding must be 32FC1, got 'rgb8'" in log
