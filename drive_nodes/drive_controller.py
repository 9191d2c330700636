"""drive_controller: the decision of Algorithm 1 -> cmd_vel, with output limits and safety.

Subscribes (relative names): indicators (sensor_msgs/JointState from indicator_fusion: the
  indicators and the decision Algorithm 1 made on them, which this node acts on; its
  thresholds sigma, m_eps, avoid_hold are indicator_fusion's parameters), estop
  (std_msgs/Bool: true stops at once and holds until false), enable (std_msgs/Bool: gates
  driving; the node starts disabled unless start_enabled:=true).
Publishes: cmd_vel (geometry_msgs/Twist, or TwistStamped with stamped:=true), /diagnostics.
Parameters: v_max, max_yaw_rate, max_accel, max_decel, max_yaw_accel, timeout,
  max_stamp_age, rate_hz, stamped, frame_id, start_enabled, zero_while_disabled.

Fusion decides and this node only shapes and supervises, so Algorithm 1 runs once a frame,
on the frame's own center steering, with one set of thresholds and one held avoid side.

Zero velocity whenever the input is older than ``timeout`` (node clock; sim time with
use_sim_time; a one-shot timer re-armed by every input sends it the moment it goes stale;
then a watchdog at rate_hz keeps sending zeros while enabled); the last command on shutdown
is a zero twist. Disabled or e-stopped, one zero twist goes out and then nothing, so teleop
or nav2 can share cmd_vel (zero_while_disabled:=true: zeros at rate_hz there too).
A fresh indicators message produces one command at once (event-driven, so lock-stepped
simulation advances one step per frame).
"""
from __future__ import annotations

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import Twist, TwistStamped
from rclpy.clock import Clock, ClockType
from rclpy.duration import Duration
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool

from multicam_drive.core.controller import DriveSupervisor, ShaperParams
from multicam_drive.drive_nodes.common import COMMAND_QOS, RESULT_QOS, FaultLog, declare, run_node
from multicam_drive.msg_bridges import BridgeError
from multicam_drive.msg_bridges.control import (
    DIAG_ERROR,
    DIAG_OK,
    DIAG_WARN,
    diagnostics_msg,
    velocity_to_msg,
)
from multicam_drive.msg_bridges.results import make_header, msg_to_indicators


class SupervisedDriver(Node):
    """cmd_vel under a supervisor: the output limits, e-stop / enable, the stale timer, the
    watchdog and /diagnostics. Shared by drive_controller and e2e_policy; a subclass feeds
    ``self.sup`` and calls ``step()``."""

    def __init__(self, name: str, supervisor_factory):
        super().__init__(name)
        shaper = ShaperParams(
            v_max=declare(self, 'v_max', 1.0, 'top forward speed (m/s) at Lc = 1', 0.0, 5.0),
            max_yaw_rate=declare(self, 'max_yaw_rate', 1.5, 'yaw rate (rad/s) at steering 1',
                                 0.0, 10.0),
            max_accel=declare(self, 'max_accel', 1.0, 'speed-up limit (m/s^2)', 0.01, 20.0),
            max_decel=declare(self, 'max_decel', 2.0, 'slow-down limit (m/s^2)', 0.01, 50.0),
            max_yaw_accel=declare(self, 'max_yaw_accel', 6.0, 'yaw-rate change limit (rad/s^2)',
                                  0.01, 100.0))
        timeout = declare(self, 'timeout', 0.5, 'inputs older than this (s) -> zero velocity',
                          0.01, 10.0)
        rate = declare(self, 'rate_hz', 20.0, 'watchdog rate (Hz) for zero commands', 1.0,
                       500.0)
        self.stamped = declare(self, 'stamped', False, 'publish TwistStamped instead of Twist')
        self.frame_id = declare(self, 'frame_id', 'base_link', 'frame_id of TwistStamped')
        enabled = declare(self, 'start_enabled', False, 'drive without waiting for enable')
        max_age = declare(self, 'max_stamp_age', 0.0,
                          'inputs whose frame stamp is older than this (s) on the node clock '
                          '-> zero velocity, however late they arrived; 0 = off (stamps on '
                          'another clock)', 0.0, 10.0)
        zeros = declare(self, 'zero_while_disabled', False,
                        'keep sending zero twists at rate_hz while disabled or e-stopped '
                        '(false: one zero, then cmd_vel is left to other drivers)')
        self.sup = supervisor_factory(shaper, timeout, enabled, max_age, zeros)
        self.faults = FaultLog(self)
        self.state = 'starting'
        self.sent = 0
        self.pub = self.create_publisher(TwistStamped if self.stamped else Twist, 'cmd_vel',
                                         COMMAND_QOS)
        self.diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self.create_subscription(Bool, 'estop', self.on_estop, COMMAND_QOS)
        self.create_subscription(Bool, 'enable', self.on_enable, COMMAND_QOS)
        # the watchdog runs on the steady clock: zeros keep coming while /clock stands still,
        # and in a lock-stepped simulation a stale controller's zeros step the world at this
        # wall rate (not once per simulated step, which would outrun the pipeline for ever)
        self.create_timer(1.0 / rate, self.watchdog, clock=Clock(clock_type=ClockType.STEADY_TIME))
        # fires `timeout` after the newest input (reset on each one): the zero goes out at the
        # moment the inputs go stale, not up to one watchdog period later
        self.stale_timer = self.create_timer(timeout, self.watchdog)
        self.create_timer(1.0, self.publish_diagnostics)
        if not enabled:
            self.get_logger().info("disabled until std_msgs/Bool true arrives on 'enable'")

    def now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def send(self, v: float, w: float) -> None:
        header = make_header(self.get_clock().now().nanoseconds, self.frame_id) \
            if self.stamped else None
        self.pub.publish(velocity_to_msg(v, w, header))
        self.sent += 1

    def step(self, fresh_input: bool = True) -> None:
        """Send what the supervisor says (:meth:`DriveSupervisor.tick`), if anything."""
        out = self.sup.tick(self.now(), fresh_input)
        if self.sup.state != self.state and self.sup.state != 'driving':
            self.get_logger().warning(f'stopping: {self.sup.state}')
        self.state = self.sup.state
        if out is not None:
            self.send(out[0], out[1])

    def on_estop(self, msg: Bool) -> None:
        self.sup.set_estop(msg.data)
        if msg.data:
            self.step()

    def on_enable(self, msg: Bool) -> None:
        self.sup.set_enabled(msg.data)
        self.get_logger().info('enabled' if msg.data else 'disabled')
        if not msg.data:
            self.step()

    def watchdog(self) -> None:
        self.step(fresh_input=False)

    def diagnostic_values(self) -> dict:
        return {}

    def publish_diagnostics(self) -> None:
        level = {'driving': DIAG_OK, 'disabled': DIAG_OK, 'estop': DIAG_WARN}.get(
            self.state, DIAG_ERROR)
        values = {'state': self.state, 'commands_sent': self.sent,
                  **self.diagnostic_values(), 'enabled': int(self.sup.enabled),
                  'estop': int(self.sup.estopped),
                  **{f'rejected_{k}': n for k, n in self.faults.counts.items()}}
        self.diag_pub.publish(diagnostics_msg(self.get_fully_qualified_name(), level,
                                              self.state, values,
                                              make_header(self.get_clock().now().nanoseconds)))


class DriveController(SupervisedDriver):
    def __init__(self):
        super().__init__('drive_controller', DriveSupervisor)
        self.create_subscription(JointState, 'indicators', self.on_indicators, RESULT_QOS)

    def on_indicators(self, msg: JointState) -> None:
        try:
            stamp, _, decision = msg_to_indicators(msg)
        except BridgeError as exc:
            self.faults.report(exc.kind, str(exc))
            return
        self.sup.set_decision(decision, self.now(), stamp.ns)
        self.stale_timer.reset()
        self.step()

    def diagnostic_values(self) -> dict:
        d = self.sup.decision
        return {'branch': d.branch if d and self.sup.state == 'driving' else '-'}


def _final_zero(node: SupervisedDriver) -> None:
    node.send(0.0, 0.0)
    # reliable QoS: wait (bounded) until subscribers have the zero before going away
    node.pub.wait_for_all_acked(Duration(seconds=1.0))


def main(args=None):
    run_node(DriveController, args, on_shutdown=_final_zero, help_text=__doc__)


if __name__ == '__main__':
    main()
