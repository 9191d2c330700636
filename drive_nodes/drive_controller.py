"""drive_controller: the decision of Algorithm 1 -> cmd_vel, with output limits and safety.

Subscribes (relative names): indicators (sensor_msgs/JointState from indicator_fusion: the
  indicators and the decision Algorithm 1 made on them, which this node acts on; its
  thresholds sigma, m_eps, avoid_hold are indicator_fusion's parameters), estop
  (std_msgs/Bool: true stops at once and holds until false), enable (std_msgs/Bool: gates
  driving; the node starts disabled unless start_enabled:=true).
Publishes: cmd_vel (geometry_msgs/Twist, or TwistStamped with stamped:=true), /diagnostics.
Parameters (multicam_drive.drive_nodes.params.DRIVE_CONTROLLER): v_max, max_yaw_rate,
  max_accel, max_decel, max_yaw_accel, timeout, max_stamp_age, rate_hz, stamped, frame_id,
  start_enabled, zero_while_disabled. The output limits (v_max ... max_yaw_accel),
  max_stamp_age, frame_id and zero_while_disabled may change while running (ros2 param set,
  or any rcl_interfaces/srv/SetParameters client): the next command uses them, the speed
  moving to a lower v_max at max_decel.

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

from dataclasses import fields

from geometry_msgs.msg import Twist, TwistStamped
from rclpy.clock import Clock, ClockType
from rclpy.duration import Duration
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool

from multicam_drive.core.controller import STOPPING_LOG, DriveSupervisor, ShaperParams
from multicam_drive.core.diagnostics import ERROR, OK, WARN, Status
from multicam_drive.drive_nodes.common import FaultLog, declare_params, run_node
from multicam_drive.drive_nodes.diagnostics import Updater
from multicam_drive.drive_nodes.params import DRIVE_CONTROLLER, Table, help_text
from multicam_drive.drive_nodes.qos import COMMAND_QOS, RESULT_QOS
from multicam_drive.drive_nodes.transport import ReceiveCount
from multicam_drive.msg_bridges.control import velocity_to_msg
from multicam_drive.msg_bridges.results import make_header, msg_to_indicators

SHAPER_FIELDS = tuple(f.name for f in fields(ShaperParams))


class SupervisedDriver(Node):
    """cmd_vel under a supervisor: the output limits, e-stop / enable, the stale timer, the
    watchdog and /diagnostics. Shared by drive_controller and e2e_policy (``table``: the
    node's parameters, SUPERVISED_DRIVER's among them); a subclass feeds ``self.sup`` and
    calls ``step()``, and may override ``params_changed`` for its own live parameters."""

    def __init__(self, name: str, table: Table, supervisor_factory):
        super().__init__(name)
        self.p = p = declare_params(self, table, on_change=self.on_params)
        self.stamped = p.stamped
        self.sup = supervisor_factory(self.shaper_params(), p.timeout, p.start_enabled,
                                      p.max_stamp_age, p.zero_while_disabled)
        self.faults = FaultLog(self)
        self.state = 'starting'
        self.sent = 0
        self.pub = self.create_publisher(TwistStamped if self.stamped else Twist, 'cmd_vel',
                                         COMMAND_QOS)
        self.create_subscription(Bool, 'estop', self.on_estop, COMMAND_QOS)
        self.create_subscription(Bool, 'enable', self.on_enable, COMMAND_QOS)
        # the watchdog runs on the steady clock: zeros keep coming while /clock stands still,
        # and in a lock-stepped simulation a stale controller's zeros step the world at this
        # wall rate (not once per simulated step, which would outrun the pipeline for ever)
        self.create_timer(1.0 / p.rate_hz, self.watchdog,
                          clock=Clock(clock_type=ClockType.STEADY_TIME))
        # fires `timeout` after the newest input (reset on each one): the zero goes out at the
        # moment the inputs go stale, not up to one watchdog period later
        self.stale_timer = self.create_timer(p.timeout, self.watchdog)
        self.diagnostics = Updater(self, self.health, faults=self.faults)
        if not p.start_enabled:
            self.get_logger().info("disabled until std_msgs/Bool true arrives on 'enable'")

    def shaper_params(self) -> ShaperParams:
        return ShaperParams(**{name: getattr(self.p, name) for name in SHAPER_FIELDS})

    def on_params(self, changed: dict) -> None:
        """Accepted parameter changes, applied before the next command."""
        if changed.keys() & set(SHAPER_FIELDS):
            self.sup.shaper.params = self.shaper_params()
        self.sup.max_stamp_age = self.p.max_stamp_age
        self.sup.zero_while_disabled = self.p.zero_while_disabled
        self.params_changed(changed)

    def params_changed(self, changed: dict) -> None:
        """A subclass's own live parameters (after the supervisor's are applied)."""

    def now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def send(self, v: float, w: float) -> None:
        header = make_header(self.get_clock().now().nanoseconds, self.p.frame_id) \
            if self.stamped else None
        self.pub.publish(velocity_to_msg(v, w, header))
        self.sent += 1

    def step(self, fresh_input: bool = True) -> None:
        """Send what the supervisor says (:meth:`DriveSupervisor.tick`), if anything."""
        out = self.sup.tick(self.now(), fresh_input)
        if self.sup.state != self.state and self.sup.state != 'driving':
            self.get_logger().warning(STOPPING_LOG.format(state=self.sup.state))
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

    def health(self) -> Status:
        level = {'driving': OK, 'disabled': OK, 'estop': WARN}.get(self.state, ERROR)
        return Status(level, self.state, {
            'state': self.state, 'commands_sent': self.sent, **self.diagnostic_values(),
            'enabled': int(self.sup.enabled), 'estop': int(self.sup.estopped)})


class DriveController(SupervisedDriver):
    def __init__(self):
        super().__init__('drive_controller', DRIVE_CONTROLLER, DriveSupervisor)
        self.indicators_in = ReceiveCount(self, JointState, 'indicators', self.on_indicators,
                                          RESULT_QOS)

    def on_indicators(self, msg: JointState) -> None:
        got = self.faults.guard(msg_to_indicators, msg)
        if got is None:
            return
        stamp, _, decision = got
        self.sup.set_decision(decision, self.now(), stamp.ns)
        self.stale_timer.reset()
        self.step()

    def diagnostic_values(self) -> dict:
        d = self.sup.decision
        return {'branch': d.branch if d and self.sup.state == 'driving' else '-',
                **self.indicators_in.values('indicators')}


def _final_zero(node: SupervisedDriver) -> None:
    node.send(0.0, 0.0)
    # reliable QoS: wait (bounded) until subscribers have the zero before going away
    node.pub.wait_for_all_acked(Duration(seconds=1.0))


def main(args=None):
    run_node(DriveController, args, on_shutdown=_final_zero,
             help_text=help_text(__doc__, DRIVE_CONTROLLER))


if __name__ == '__main__':
    main()
