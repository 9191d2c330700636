"""drive_controller alone, as a process: TwistStamped output, start disabled until `enable`,
/diagnostics, a zero twist as the last command on shutdown (SIGINT and SIGTERM), and
parameters changed live through the real parameter service."""
from __future__ import annotations

import signal

import numpy as np
import pytest
from conftest import matched, spin_until
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import Twist, TwistStamped
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool

from multicam_drive.core.controller import decide
from multicam_drive.core.indicators import compute_indicators
from multicam_drive.drive_nodes.qos import COMMAND_QOS, DIAGNOSTICS_QOS, RESULT_QOS
from multicam_drive.msg_bridges.results import indicators_to_msg, make_header

pytestmark = pytest.mark.timeout(120)
FREE = np.full(160, 32.0)


class _Feed:
    """The controller's one input, fusion's indicators with their decision; ``feed(n,
    age_s)`` sends n frames of free road decided with steering 0.4 at 20 Hz, stamped
    ``age_s`` before now."""

    def __init__(self, ros_node):
        self.node = ros_node
        self.ind_pub = ros_node.create_publisher(JointState, 'indicators', RESULT_QOS)
        self.ind = compute_indicators(FREE, FREE, FREE, 128, speed=1.0)

    def matched(self) -> bool:
        return self.ind_pub.get_subscription_count() > 0

    def __call__(self, n: int, age_s: float = 0.0) -> None:
        for _ in range(n):
            stamp = self.node.get_clock().now().nanoseconds - int(age_s * 1e9)
            h = make_header(stamp, 'center_camera')
            self.ind_pub.publish(indicators_to_msg(self.ind, decide(self.ind, 0.4), h))
            spin_until(self.node, lambda: False, 0.05)


@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM])
def test_disabled_until_enable_then_zero_twist_on_shutdown(ros_node, start_node, sig):
    ctrl = start_node('drive_controller', '--ros-args', '-p', 'stamped:=true',
                      '-p', 'frame_id:=base_footprint', '-p', 'max_accel:=20.0',
                      '-p', 'max_yaw_accel:=100.0')
    got: list[TwistStamped] = []
    diags: list[DiagnosticArray] = []
    cmd_sub = ros_node.create_subscription(TwistStamped, 'cmd_vel', got.append, COMMAND_QOS)
    ros_node.create_subscription(DiagnosticArray, '/diagnostics', diags.append,
                             DIAGNOSTICS_QOS)
    feed = _Feed(ros_node)
    enable_pub = ros_node.create_publisher(Bool, 'enable', COMMAND_QOS)
    assert spin_until(ros_node, lambda: feed.matched()
                      and enable_pub.get_subscription_count() > 0
                      and matched(cmd_sub), 20.0), ctrl.output()

    feed(10)
    # disabled: at most the one zero it sent on starting (cmd_vel is left to other drivers)
    assert len(got) <= 1 and all(m.twist.linear.x == 0.0 for m in got), 'drove while disabled'
    enable_pub.publish(Bool(data=True))
    spin_until(ros_node, lambda: False, 0.2)
    got.clear()
    feed(25)  # 1.25 s: at least one 1 Hz diagnostics message while driving
    assert got[-1].twist.linear.x == pytest.approx(1.0, abs=1e-3)
    assert got[-1].twist.angular.z == pytest.approx(0.4 * 1.5, abs=1e-3)
    assert got[-1].header.frame_id == 'base_footprint'
    states = [s.message for d in diags for s in d.status if s.name == '/drive_controller']
    assert 'driving' in states, states
    got.clear()
    assert ctrl.stop(sig) == 0
    spin_until(ros_node, lambda: bool(got) and got[-1].twist.linear.x == 0.0, 2.0)
    assert got, 'nothing received at shutdown'
    last = got[-1].twist
    assert (last.linear.x, last.angular.z) == (0.0, 0.0)


def test_max_stamp_age_zero_for_old_frames_however_fresh_their_arrival(ros_node, start_node):
    """Frames stamped 1 s ago, arriving now (a backlog delivered late), drive nothing with
    max_stamp_age:=0.3; the same frames stamped now drive."""
    ctrl = start_node('drive_controller', '--ros-args', '-p', 'start_enabled:=true',
                      '-p', 'max_stamp_age:=0.3', '-p', 'max_accel:=20.0',
                      '-p', 'max_yaw_accel:=100.0')
    got: list[Twist] = []
    cmd_sub = ros_node.create_subscription(Twist, 'cmd_vel', got.append, COMMAND_QOS)
    feed = _Feed(ros_node)
    assert spin_until(ros_node, lambda: feed.matched() and matched(cmd_sub), 20.0), \
        ctrl.output()
    feed(20, 1.0)
    assert len(got) >= 10 and all(m.linear.x == 0.0 and m.angular.z == 0.0 for m in got), \
        [m.linear.x for m in got]
    got.clear()
    feed(20, 0.0)
    assert got and got[-1].linear.x == pytest.approx(1.0, abs=1e-3), ctrl.output()
    assert ctrl.stop(signal.SIGINT) == 0


def _set(ros_node, client, **values):
    """One SetParameters call over the real parameter service: [(successful, reason)]."""
    from rcl_interfaces.srv import SetParameters
    from rclpy.parameter import Parameter

    req = SetParameters.Request(parameters=[Parameter(k, value=v).to_parameter_msg()
                                            for k, v in values.items()])
    future = client.call_async(req)
    assert spin_until(ros_node, future.done, 10.0), 'no answer from the parameter service'
    return [(r.successful, r.reason) for r in future.result().results]


def test_live_parameters_change_the_speed_and_refuse_bad_values(ros_node, start_node):
    """v_max set through /drive_controller/set_parameters scales cmd_vel at once; a value
    outside the table's range and a read-only parameter are refused with a reason, and
    leave the command as it was."""
    from rcl_interfaces.srv import SetParameters

    ctrl = start_node('drive_controller', '--ros-args', '-p', 'start_enabled:=true',
                      '-p', 'max_accel:=20.0', '-p', 'max_decel:=50.0',
                      '-p', 'max_yaw_accel:=100.0')
    got: list[Twist] = []
    cmd_sub = ros_node.create_subscription(Twist, 'cmd_vel', got.append, COMMAND_QOS)
    feed = _Feed(ros_node)
    client = ros_node.create_client(SetParameters, '/drive_controller/set_parameters')
    assert spin_until(ros_node, lambda: feed.matched() and matched(cmd_sub)
                      and client.service_is_ready(), 20.0), ctrl.output()
    feed(10)
    assert got[-1].linear.x == pytest.approx(1.0, abs=1e-3)
    assert got[-1].angular.z == pytest.approx(0.4 * 1.5, abs=1e-3)

    assert _set(ros_node, client, v_max=0.4, max_yaw_rate=0.5) == [(True, ''), (True, '')]
    got.clear()
    feed(10)
    assert got[-1].linear.x == pytest.approx(0.4, abs=1e-3), [m.linear.x for m in got]
    assert got[-1].angular.z == pytest.approx(0.4 * 0.5, abs=1e-3)

    [(ok, reason)] = _set(ros_node, client, v_max=9.0)
    assert not ok and 'v_max' in reason and 'range' in reason and '5' in reason, reason
    [(ok, reason)] = _set(ros_node, client, timeout=2.0)
    assert not ok and 'read-only' in reason and 'timeout' in reason, reason
    [(ok, reason)] = _set(ros_node, client, v_max='fast')
    assert not ok and 'type' in reason, reason
    got.clear()
    feed(10)
    assert got[-1].linear.x == pytest.approx(0.4, abs=1e-3), [m.linear.x for m in got]
    assert ctrl.stop(signal.SIGINT) == 0
