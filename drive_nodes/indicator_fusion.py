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
Parameters: image_height, alpha, beta, gamma, center_window, min_wc_rise, min_wc_window,
  column_spike, sigma, m_eps, avoid_hold, stamp_tolerance, side_timeout, sync_wait,
  command_timeout, odom_timeout, assumed_speed, rig_file and use_tf (the rig, as for
  perception: drive_nodes.rig_source) (see --ros-args -p name:=value).

The per-frame logic is multicam_drive.core.fusion.FusionPipeline; this node feeds it and
publishes its steps. A side camera silent for longer than side_timeout makes fusion fall
back to the center-only rule (logged once, ``center_only`` = 1 in the indicators, WARN in
/diagnostics). Without center frames nothing is published, so the controller's input goes
stale and it stops. Center stamps that jump back by more than 1 s (a bag loop, a restarted
driver) restart the pipeline (logged once per jump); a node clock that runs backwards (sim
reset) does too.
"""
from __future__ import annotations

from functools import partial

from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import Odometry
from rclpy.node import Node
from sensor_msgs.msg import CameraInfo, Image, JointState

from multicam_drive.core.camera import CAMERA_NAMES
from multicam_drive.core.controller import ControllerParams
from multicam_drive.core.fusion import NS, SIDES, FrameRejected, FusionConfig, FusionPipeline
from multicam_drive.core.indicators import IndicatorParams
from multicam_drive.drive_nodes.common import COMMAND_QOS, RESULT_QOS, FaultLog, declare, run_node
from multicam_drive.drive_nodes.qos import SENSOR_QOS
from multicam_drive.drive_nodes.rig_source import RigSource
from multicam_drive.msg_bridges import BridgeError
from multicam_drive.msg_bridges.control import (
    DIAG_ERROR,
    DIAG_OK,
    DIAG_WARN,
    diagnostics_msg,
    odom_to_speed,
)
from multicam_drive.msg_bridges.results import (
    indicators_to_msg,
    make_header,
    msg_to_bottom_pixels,
    msg_to_command,
    msg_to_intersection,
    msg_to_steering,
)


class IndicatorFusion(Node):
    def __init__(self):
        super().__init__('indicator_fusion')
        self.height = declare(self, 'image_height', 128, 'height H of the model input the '
                              'bottom-pixel rows refer to', 8, 4096)
        iparams = IndicatorParams(
            alpha=declare(self, 'alpha', 20.0, 'sigmoid gain of the safety indicators',
                          0.1, 200.0),
            beta=declare(self, 'beta', 0.25, 'longitudinal free-space threshold', 0.0, 1.0),
            gamma=declare(self, 'gamma', 0.15, 'lateral free-space threshold', 0.0, 1.0),
            center_window=declare(self, 'center_window', 1.0,
                                  'fraction of the center camera\'s columns (centred) in Wc, '
                                  'the window Lc takes its min over (METHOD.md: 0.5)',
                                  0.05, 1.0),
            min_wc_rise=declare(self, 'min_wc_rise', 1.0,
                                'the most min(Wc), the free space Lc reads, may rise per '
                                'second of frame stamps: one frame that misses a seen '
                                'obstacle does not lift Lc (0 = per-frame, METHOD.md)',
                                0.0, 100.0),
            min_wc_window=declare(self, 'min_wc_window', 1,
                                  'frames (odd) whose median min(Wc) the rise cap starts '
                                  'from (1 = the last frame; 3: a drop in one frame of three '
                                  'is not held)', 1, 15, step=2),
            column_spike=declare(self, 'column_spike', 20,
                                 'a bottom-quarter row in one column more than this many rows '
                                 'below both neighbours is read as its nearer neighbour (no '
                                 'obstacle is one column wide at the bumper; 0 = off, '
                                 'METHOD.md)', 0, 4096))
        cparams = ControllerParams(
            sigma=declare(self, 'sigma', 0.5, 'Algorithm 1: Lc below this = obstacle '
                          'avoidance', 0.0, 1.0),
            m_eps=declare(self, 'm_eps', 0.1, 'Algorithm 1: navigation threshold on '
                          'M_l/M_r', 0.0, 1.0),
            avoid_hold=declare(self, 'avoid_hold', 0.1,
                               'Algorithm 1: the avoid branch keeps its side unless the other '
                               'mean(W2) is larger by more than this', 0.0, 1.0))
        tol = declare(self, 'stamp_tolerance', 0.05, 'max stamp difference (s) between '
                      'matched camera results', 0.0, 1.0)
        side_timeout = declare(self, 'side_timeout', 0.5, 'a side camera silent this long '
                               '(s) -> center-only rule', 0.05, 10.0)
        wait = declare(self, 'sync_wait', 0.1, 'how long (s) a center frame waits for matching '
                       'side frames', 0.0, 1.0)
        command_timeout = declare(self, 'command_timeout', 2.0, 'route command older than '
                                  'this (s) -> go_forward', 0.1, 60.0)
        odom_timeout = declare(self, 'odom_timeout', 0.5, 'odometry older than this (s) '
                               '-> assumed_speed', 0.05, 10.0)
        assumed_speed = declare(self, 'assumed_speed', 1.0, 'forward speed (m/s) used '
                                'without fresh odometry (high = cautious)', 0.0, 10.0)
        rig_file = declare(self, 'rig_file', '', "rig YAML (docs/rig.md): the cameras' "
                           'frames, extrinsics and intrinsics; empty = tf (when tf2_ros is '
                           'importable) or the simulated rig', read_only=True)
        use_tf = declare(self, 'use_tf', True, "read each camera's extrinsics from tf (base "
                         'frame -> optical frame) when tf2_ros is importable', read_only=True)
        self.pipeline = FusionPipeline(FusionConfig(
            image_height=self.height, indicators=iparams, controller=cparams,
            stamp_tolerance=tol, side_timeout=side_timeout, sync_wait=wait,
            command_timeout=command_timeout, odom_timeout=odom_timeout,
            assumed_speed=assumed_speed))
        self.faults = FaultLog(self)
        self.rig = RigSource(self, CAMERA_NAMES, 160, self.height, self.faults, rig_file,
                             use_tf)

        self.pub = self.create_publisher(JointState, 'indicators', RESULT_QOS)
        for cam in CAMERA_NAMES:
            self.create_subscription(CameraInfo, f'{cam}/camera_info',
                                     partial(self.rig.on_camera_info, cam), SENSOR_QOS)
        self.diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self.create_subscription(Image, 'center/bottom_pixels', self.on_center_rows, RESULT_QOS)
        self.create_subscription(JointState, 'center/steering', self.on_steering, RESULT_QOS)
        for side in SIDES:
            self.create_subscription(Image, f'{side}/bottom_pixels',
                                     partial(self.on_side_rows, side), RESULT_QOS)
            self.create_subscription(JointState, f'{side}/intersection',
                                     partial(self.on_side_prob, side), RESULT_QOS)
        self.create_subscription(JointState, 'command', self.on_command, COMMAND_QOS)
        self.create_subscription(Odometry, 'odom', self.on_odom, 10)
        self.create_timer(0.02, self.try_publish)
        self.create_timer(1.0, self.publish_diagnostics)

    def now(self) -> int:
        return self.get_clock().now().nanoseconds

    def _guard(self, fn, msg) -> None:
        try:
            fn(msg)
        except BridgeError as exc:
            self.faults.report(exc.kind, str(exc))
            return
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
        self._guard(take, msg)

    def on_steering(self, msg: JointState) -> None:
        def take(m):
            stamp, s = msg_to_steering(m)
            self._jumped(self.pipeline.add_center_steering(stamp.ns, s, self.now()))
        self._guard(take, msg)

    def on_side_rows(self, side: str, msg: Image) -> None:
        def take(m):
            stamp, rows = msg_to_bottom_pixels(m, self.height)
            self.pipeline.add_side_rows(side, stamp.ns, rows, self.now())
        self._guard(take, msg)

    def on_side_prob(self, side: str, msg: JointState) -> None:
        def take(m):
            stamp, p = msg_to_intersection(m)
            self.pipeline.add_side_probability(side, stamp.ns, p, self.now())
        self._guard(take, msg)

    def on_command(self, msg: JointState) -> None:
        try:
            _, cmd, _ = msg_to_command(msg)
        except BridgeError as exc:
            self.faults.report(exc.kind, str(exc))
            return
        self.pipeline.set_command(cmd, self.now())

    def on_odom(self, msg: Odometry) -> None:
        try:
            stamp, speed = odom_to_speed(msg)
            self.pipeline.add_odom(stamp.ns, speed, self.now())
        except BridgeError as exc:
            self.faults.report(exc.kind, str(exc))

    def try_publish(self) -> None:
        try:
            step = self.pipeline.step(self.now())
        except FrameRejected as exc:
            self.faults.report(exc.kind, str(exc))
            return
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

    def publish_diagnostics(self) -> None:
        now = self.now()
        p = self.pipeline
        age = None if p.last_fused_rx is None else (now - p.last_fused_rx) / NS
        if age is None or age > p.config.side_timeout:
            level, text = DIAG_ERROR, 'no center-camera frames: nothing fused'
        elif p.center_only:
            level, text = DIAG_WARN, 'side camera missing: center-only rule'
        else:
            level, text = DIAG_OK, 'fusing three cameras'
        values = {'frames_fused': p.fused, 'center_only': int(p.center_only),
                  'last_fused_age_s': 'never' if age is None else f'{age:.3f}',
                  'approximate_matches': p.matcher.approximate_count,
                  'stamp_jumps': p.stamp_jumps,
                  **{f'rejected_{k}': n for k, n in self.faults.counts.items()}}
        self.diag_pub.publish(diagnostics_msg(self.get_fully_qualified_name(), level, text,
                                              values, make_header(now)))


def main(args=None):
    run_node(IndicatorFusion, args, help_text=__doc__)


if __name__ == '__main__':
    main()
