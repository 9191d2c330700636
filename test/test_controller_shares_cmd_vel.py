"""drive_controller as a process over DDS, sharing cmd_vel with another driver (teleop,
nav2): disabled or e-stopped it sends exactly one zero twist and then nothing, even while
fusion's indicators keep coming; enabled again it drives at once; zero_while_disabled:=true
keeps the 20 Hz zero stream instead.

The controller runs with high rate limits (its output is the decision's target:
linear.x = velocity_scale * v_max, angular.z = steering * max_yaw_rate) and timeout 2 s, so
no stale zero can fall into the silent windows."""
from __future__ import annotations

import time

import numpy as np
import pytest
from conftest import matched, spin_until
from geometry_msgs.msg import Twist
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool

from multicam_drive.core.controller import decide
from multicam_drive.core.indicators import compute_indicators
from multicam_drive.drive_nodes.qos import COMMAND_QOS, RESULT_QOS
from multicam_drive.msg_bridges.results import indicators_to_msg, make_header

pytestmark = pytest.mark.timeout(120)
FREE = np.full(160, 32.0)
FAST = ('-p', 'max_accel:=20.0', '-p', 'max_decel:=50.0', '-p', 'max_yaw_accel:=100.0',
        '-p', 'timeout:=2.0', '-p', 'rate_hz:=20.0')


class _Rig:
    def __init__(self, node):
        self.node = node
        self.ind_pub = node.create_publisher(JointState, 'indicators', RESULT_QOS)
        self.enable_pub = node.create_publisher(Bool, 'enable', COMMAND_QOS)
        self.estop_pub = node.create_publisher(Bool, 'estop', COMMAND_QOS)
        self.cmds: list[tuple[float, float, float]] = []      # (receive time, v, w)
        self.sub = node.create_subscription(
            Twist, 'cmd_vel',
            lambda m: self.cmds.append((time.monotonic(), m.linear.x, m.angular.z)),
            COMMAND_QOS)
        # free road, network steering 0.4: keep branch, steering 0.4 * L_l (L_l ~ 1), Lc ~ 1
        self.ind = compute_indicators(FREE, FREE, FREE, 128, speed=1.0)
        self.decision = decide(self.ind, 0.4)

    def connected(self) -> bool:
        return all(p.get_subscription_count() > 0
                   for p in (self.ind_pub, self.enable_pub, self.estop_pub)) \
            and matched(self.sub)

    def feed(self, seconds: float, rate: float = 20.0) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            h = make_header(self.node.get_clock().now().nanoseconds, 'center_camera')
            self.ind_pub.publish(indicators_to_msg(self.ind, self.decision, h))
            spin_until(self.node, lambda: False, 1.0 / rate)

    def spin(self, seconds: float) -> None:
        spin_until(self.node, lambda: False, seconds)

    def after(self, t: float) -> list[tuple[float, float]]:
        return [(v, w) for rx, v, w in self.cmds if rx > t]

    def driving(self) -> bool:
        return bool(self.cmds) and self.cmds[-1][1] == pytest.approx(1.0, abs=1e-3) \
            and self.cmds[-1][2] == pytest.approx(0.4 * 1.5, abs=1e-3)

    def feed_until_driving(self, timeout: float = 5.0) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            self.feed(0.2)
            if self.driving():
                return True
        return False

    def quiet_then(self, publisher, value: bool, silent_s: float = 1.2) -> list:
        """Stop the feed, let its commands drain, publish ``value`` on ``publisher`` and
        feed for ``silent_s`` more: every cmd_vel received from the publish on."""
        self.spin(0.3)
        t = time.monotonic()
        publisher.publish(Bool(data=value))
        self.feed(silent_s)
        self.spin(0.2)
        return self.after(t)


def test_disabled_and_estop_send_one_zero_then_stay_silent(ros_node, start_node):
    ctrl = start_node('drive_controller', '--ros-args', '-p', 'start_enabled:=true', *FAST)
    rig = _Rig(ros_node)
    assert spin_until(ros_node, rig.connected, 20.0), ctrl.output()
    assert rig.feed_until_driving(), rig.cmds[-5:]

    # disabled while fusion keeps publishing: one zero, then >= 1 s of silence
    got = rig.quiet_then(rig.enable_pub, False)
    assert got == [(0.0, 0.0)], got
    rig.enable_pub.publish(Bool(data=True))
    assert rig.feed_until_driving(), rig.cmds[-5:]        # enabled again: it drives

    # e-stop: the same, and e-stop released drives again
    got = rig.quiet_then(rig.estop_pub, True)
    assert got == [(0.0, 0.0)], got
    # a repeated e-stop (a heartbeat of true) is no new state: nothing more is sent
    got = rig.quiet_then(rig.estop_pub, True, silent_s=0.6)
    assert got == [], got
    rig.estop_pub.publish(Bool(data=False))
    assert rig.feed_until_driving(), rig.cmds[-5:]
    assert ctrl.alive()


def test_zero_while_disabled_keeps_the_zero_stream(ros_node, start_node):
    """Disabled from the start with zero_while_disabled:=true: 20 Hz zeros while disabled
    (>= 15 in 1.2 s, none of them moving), whatever the inputs say."""
    ctrl = start_node('drive_controller', '--ros-args', '-p', 'zero_while_disabled:=true',
                      *FAST)
    rig = _Rig(ros_node)
    assert spin_until(ros_node, rig.connected, 20.0), ctrl.output()
    t = time.monotonic()
    rig.feed(1.2)
    got = rig.after(t)
    assert len(got) >= 15 and all(c == (0.0, 0.0) for c in got), got[:5]
    rig.enable_pub.publish(Bool(data=True))
    assert rig.feed_until_driving(), rig.cmds[-5:]
