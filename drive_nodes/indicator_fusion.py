"""indicator_fusion: the three cameras' perception results -> navigation indicators and
Algorithm 1's decision on them (once a frame; drive_controller acts on it).

Subscribes (relative names, remap freely):
  center/bottom_pixels, left/bottom_pixels, right/bottom_pixels   sensor_msgs/Image 32FC1
  center/steering                                                 sensor_msgs/JointState
  left/intersection, right/intersection                           sensor_msgs/JointState
  command    sensor_msgs/JointState  route command (turn_left | go_forward | turn_right)
  odom       nav_msgs/Odometry       forward speed (per frame: the newest sample stamped at
                                     or before the frame, multicam_drive.core.fusion.OdomHistory)
  center/camera_info, left/camera_info, right/camera_info   sensor_msgs/CameraInfo: the
                                     intrinsics theta_l / theta_r take (docs/rig.md)
Publishes:
  indicators    sensor_msgs/JointState  Lc, L_l, L_r, G, M, window means, theta_l/r, the
                                        decision (branch, side, steering, velocity scale)
                                        and its ratios (multicam_drive.msg_bridges.results)
  /diagnostics  diagnostic_msgs/DiagnosticArray
Parameters (multicam_drive.drive_nodes.params.INDICATOR_FUSION): image_height, alpha, beta,
  gamma, center_window, min_wc_rise, min_wc_window, column_spike, reference_rig, sigma, m_eps,
  avoid_hold, nav_bearing, nav_follow_net, nav_slow, nav_turn_hold, avoid_after,
  stamp_tolerance, side_timeout, sync_wait, command_timeout, odom_timeout, assumed_speed,
  rig_file and use_tf (the rig, as for perception: drive_nodes.rig_source). All but
  image_height and the rig may change while running (the next frame uses them).

The per-frame logic is multicam_drive.core.fusion.FusionPipeline; this node feeds it and
publishes its steps. A side camera silent for longer than side_timeout makes fusion fall
back to the center-only rule (logged once, ``center_only`` = 1 in the indicators, WARN in
/diagnostics). Without center frames nothing is published, so the controller's input goes
stale and it stops. Center stamps that jump back by more than 1 s (a bag loop, a restarted
driver) restart the pipeline (logged once per jump); a node clock that runs backwards (sim
reset) does too.
"""
from __future__ import annotations

from dataclasses import fields
from functools import partial

from nav_msgs.msg import Odometry
from rclpy.node import Node
from sensor_msgs.msg import CameraInfo, Image, JointState

from multicam_drive.core.camera import CAMERA_NAMES
from multicam_drive.core.controller import ControllerParams
from multicam_drive.core.diagnostics import ERROR, OK, WARN, Status, age_text
from multicam_drive.core.fusion import NS, SIDES, FrameRejected, FusionConfig, FusionPipeline
from multicam_drive.core.indicators import IndicatorParams
from multicam_drive.drive_nodes.common import FaultLog, Params, declare_params, run_node
from multicam_drive.drive_nodes.diagnostics import Updater
from multicam_drive.drive_nodes.params import INDICATOR_FUSION, by_name, help_text
from multicam_drive.drive_nodes.qos import COMMAND_QOS, QUEUED_QOS, RESULT_QOS, SENSOR_QOS
from multicam_drive.drive_nodes.rig_source import RigSource
from multicam_drive.drive_nodes.transport import ReceiveCount
from multicam_drive.msg_bridges.control import odom_to_speed
from multicam_drive.msg_bridges.results import (
    indicators_to_msg,
    make_header,
    msg_to_bottom_pixels,
    msg_to_command,
    msg_to_intersection,
    msg_to_steering,
)


def fusion_config(p: Params) -> FusionConfig:
    """The pipeline's configuration from the node's parameter values (the table's names
    are the dataclasses' field names)."""
    names = by_name(INDICATOR_FUSION)

    def pick(cls, **nested):
        return cls(**{f.name: getattr(p, f.name) for f in fields(cls) if f.name in names},
                   **nested)

    return pick(FusionConfig, indicators=pick(IndicatorParams), controller=pick(ControllerParams))


class IndicatorFusion(Node):
    def __init__(self):
        super().__init__('indicator_fusion')
        self.p = p = declare_params(
            self, INDICATOR_FUSION,
            on_change=lambda changed: self.pipeline.configure(fusion_config(self.p)))
        self.height = p.image_height
        self.pipeline = FusionPipeline(fusion_config(p))
        self.faults = FaultLog(self)
        self.rig = RigSource(self, CAMERA_NAMES, 160, self.height, self.faults, p.rig_file,
                             p.use_tf)

        self.pub = self.create_publisher(JointState, 'indicators', RESULT_QOS)
        for cam in CAMERA_NAMES:
            self.create_subscription(CameraInfo, f'{cam}/camera_info',
                                     partial(self.rig.on_camera_info, cam), SENSOR_QOS)
        # the center results drive the frame rate: what reaches this reader is counted
        self.center_in = ReceiveCount(self, Image, 'center/bottom_pixels', self.on_center_rows,
                                      RESULT_QOS)
        self.create_subscription(JointState, 'center/steering', self.on_steering, RESULT_QOS)
        for side in SIDES:
            self.create_subscription(Image, f'{side}/bottom_pixels',
                                     partial(self.on_side_rows, side), RESULT_QOS)
            self.create_subscription(JointState, f'{side}/intersection',
                                     partial(self.on_side_prob, side), RESULT_QOS)
        self.create_subscription(JointState, 'command', self.on_command, COMMAND_QOS)
        self.create_subscription(Odometry, 'odom', self.on_odom, QUEUED_QOS)
        self.create_timer(0.02, self.try_publish)
        self.diagnostics = Updater(self, self.health, faults=self.faults)

    def now(self) -> int:
        return self.get_clock().now().nanoseconds

    def _accept(self, take, msg) -> None:
        """One input through the guard (``take`` returns True once it is in); an accepted
        input may complete a frame."""
        if self.faults.guard(take, msg):
            self.try_publish()

    def _jumped(self, jump_ns: int | None) -> None:
        if jump_ns is not None:
            self.get_logger().warning(
                f'center stamps jumped back by {jump_ns / NS:.3f} s (bag loop or restarted '
                'source): frame matching restarted')

    def on_center_rows(self, msg: Image) -> None:
        def take(m):
            stamp, rows = msg_to_bottom_pixels(m, self.height)
            self.pipeline.cameras = self.rig.models(rows.shape[-1])
            self._jumped(self.pipeline.add_center_rows(stamp.ns, stamp.frame_id, rows,
                                                       self.now()))
            return True
        self._accept(take, msg)

    def on_steering(self, msg: JointState) -> None:
        def take(m):
            stamp, s = msg_to_steering(m)
            self._jumped(self.pipeline.add_center_steering(stamp.ns, s, self.now()))
            return True
        self._accept(take, msg)

    def on_side_rows(self, side: str, msg: Image) -> None:
        def take(m):
            stamp, rows = msg_to_bottom_pixels(m, self.height)
            self.pipeline.add_side_rows(side, stamp.ns, rows, self.now())
            return True
        self._accept(take, msg)

    def on_side_prob(self, side: str, msg: JointState) -> None:
        def take(m):
            stamp, p = msg_to_intersection(m)
            self.pipeline.add_side_probability(side, stamp.ns, p, self.now())
            return True
        self._accept(take, msg)

    def on_command(self, msg: JointState) -> None:
        got = self.faults.guard(msg_to_command, msg)
        if got is not None:
            self.pipeline.set_command(got[1], self.now())

    def on_odom(self, msg: Odometry) -> None:
        got = self.faults.guard(odom_to_speed, msg)
        if got is not None:
            self.pipeline.add_odom(got[0].ns, got[1], self.now())

    def try_publish(self) -> None:
        step = self.faults.guard(self.pipeline.step, self.now(), also=(FrameRejected,))
        if step is None:
            return
        if step.center_only_changed and step.center_only:
            self.get_logger().warning(f'side camera(s) {list(step.missing)} silent for > '
                                      f'{self.pipeline.config.side_timeout} s: center-only '
                                      'rule')
        elif step.center_only_changed:
            self.get_logger().info('both side cameras back: full three-camera rule')
        self.pub.publish(indicators_to_msg(step.indicators, step.decision, make_header(
            step.frame.stamp, step.frame.frame_id)))

    def health(self) -> Status:
        p = self.pipeline
        age = None if p.last_fused_rx is None else (self.now() - p.last_fused_rx) / NS
        if age is None or age > p.config.side_timeout:
            level, text = ERROR, 'no center-camera frames: nothing fused'
        elif p.center_only:
            level, text = WARN, 'side camera missing: center-only rule'
        else:
            level, text = OK, 'fusing three cameras'
        return Status(level, text, {
            'frames_fused': p.fused, **self.center_in.values('center_rows'),
            'center_only': int(p.center_only),
            'last_fused_age_s': age_text(age), 'approximate_matches': p.matcher.approximate_count,
            'stamp_jumps': p.stamp_jumps})


def main(args=None):
    run_node(IndicatorFusion, args, help_text=help_text(__doc__, INDICATOR_FUSION))


if __name__ == '__main__':
    main()
