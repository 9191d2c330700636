"""indicator_fusion: the three cameras' perception results -> navigation indicators.

Subscribes (relative names, remap freely):
  center/bottom_pixels, left/bottom_pixels, right/bottom_pixels   sensor_msgs/Image 32FC1
  center/steering                                                 sensor_msgs/JointState
  left/intersection, right/intersection                           sensor_msgs/JointState
  command    sensor_msgs/JointState  route command (turn_left | go_forward | turn_right)
  odom       nav_msgs/Odometry       forward speed (per frame: the newest sample stamped at
                                     or before the frame, multicam_drive.core.fusion.OdomHistory)
Publishes:
  indicators    sensor_msgs/JointState  Lc, L_l, L_r, G, M, window means, theta_l/r, the
                                        decision and its ratios (multicam_drive.msg_bridges.results)
  /diagnostics  diagnostic_msgs/DiagnosticArray
Parameters: image_height, alpha, beta, gamma, center_window, min_wc_rise, min_wc_window,
  column_spike, sigma, m_eps, avoid_hold, stamp_tolerance, side_timeout, sync_wait,
  command_timeout, odom_timeout, assumed_speed (see --ros-args -p name:=value).

A side camera silent for longer than side_timeout makes fusion fall back to the center-only
rule (logged once, ``center_only`` = 1 in the indicators, WARN in /diagnostics). Without
center frames nothing is published, so the controller's input goes stale and it stops.
Center stamps that jump back by more than 1 s (a bag loop, a restarted driver) restart the
frame matching (logged once per jump); a node clock that runs backwards (sim reset) does too.
"""
from __future__ import annotations

from functools import partial

from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import Odometry
from rclpy.node import Node
from sensor_msgs.msg import Image, JointState

from multicam_drive.core.controller import ControllerParams, decide, hold_of
from multicam_drive.core.fusion import SIDES, FrameMatcher, OdomHistory, fresh
from multicam_drive.core.indicators import FreeSpaceMemory, IndicatorParams, compute_indicators
from multicam_drive.drive_nodes.common import COMMAND_QOS, RESULT_QOS, FaultLog, declare, run_node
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

NS = 1_000_000_000
STAMP_JUMP_NS = NS   # center stamps this far behind the newest one = the source restarted


class IndicatorFusion(Node):
    def __init__(self):
        super().__init__('indicator_fusion')
        self.height = declare(self, 'image_height', 128, 'height H of the model input the '
                              'bottom-pixel rows refer to', 8, 4096)
        self.iparams = IndicatorParams(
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
        self.memory = FreeSpaceMemory(self.iparams.min_wc_rise,
                                      window=self.iparams.min_wc_window)
        self.cparams = ControllerParams(
            sigma=declare(self, 'sigma', 0.5, 'Lc below this = obstacle avoidance (keep equal '
                          'to drive_controller)', 0.0, 1.0),
            m_eps=declare(self, 'm_eps', 0.1, 'navigation threshold on M_l/M_r (keep equal to '
                          'drive_controller)', 0.0, 1.0),
            avoid_hold=declare(self, 'avoid_hold', 0.1,
                               'avoid branch keeps its side unless the other mean(W2) is larger '
                               'by more than this (keep equal to drive_controller)', 0.0, 1.0))
        self.decision = None   # the last published one: its avoid side holds (hold_of)
        tol = declare(self, 'stamp_tolerance', 0.05, 'max stamp difference (s) between '
                      'matched camera results', 0.0, 1.0)
        self.side_timeout = declare(self, 'side_timeout', 0.5, 'a side camera silent this long '
                                    '(s) -> center-only rule', 0.05, 10.0)
        wait = declare(self, 'sync_wait', 0.1, 'how long (s) a center frame waits for matching '
                       'side frames', 0.0, 1.0)
        self.command_timeout = declare(self, 'command_timeout', 2.0, 'route command older than '
                                       'this (s) -> go_forward', 0.1, 60.0)
        self.odom_timeout = declare(self, 'odom_timeout', 0.5, 'odometry older than this (s) '
                                    '-> assumed_speed', 0.05, 10.0)
        self.assumed_speed = declare(self, 'assumed_speed', 1.0, 'forward speed (m/s) used '
                                     'without fresh odometry (high = cautious)', 0.0, 10.0)
        self.matcher = FrameMatcher(int(tol * NS), int(self.side_timeout * NS), int(wait * NS))
        self.faults = FaultLog(self)
        self.command = ('go_forward', 0)
        self.odom = OdomHistory()
        self.fused = 0
        self.center_only = False
        self.last_fused_rx: int | None = None
        self.newest_center: int | None = None
        self.stamp_jumps = 0

        self.pub = self.create_publisher(JointState, 'indicators', RESULT_QOS)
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

    def _center_stamp(self, stamp_ns: int) -> None:
        """Restart matching when the center stamps jump back (else every later frame would
        count as older than the last fused one and be ignored until the stamps catch up)."""
        if self.newest_center is not None and stamp_ns < self.newest_center - STAMP_JUMP_NS:
            self.stamp_jumps += 1
            self.get_logger().warning(
                f'center stamps jumped back by {(self.newest_center - stamp_ns) / NS:.3f} s '
                '(bag loop or restarted source): frame matching restarted')
            self.matcher.reset()
            self.memory.reset()
            self.decision = None
            self.newest_center = stamp_ns
        self.newest_center = max(stamp_ns, self.newest_center or stamp_ns)

    def on_center_rows(self, msg: Image) -> None:
        def take(m):
            stamp, rows = msg_to_bottom_pixels(m, self.height)
            self._center_stamp(stamp.ns)
            self.matcher.add_center_rows(stamp.ns, stamp.frame_id, rows, self.now())
        self._guard(take, msg)

    def on_steering(self, msg: JointState) -> None:
        def take(m):
            stamp, s = msg_to_steering(m)
            self._center_stamp(stamp.ns)
            self.matcher.add_center_steering(stamp.ns, s, self.now())
        self._guard(take, msg)

    def on_side_rows(self, side: str, msg: Image) -> None:
        def take(m):
            stamp, rows = msg_to_bottom_pixels(m, self.height)
            self.matcher.add_side_rows(side, stamp.ns, rows, self.now())
        self._guard(take, msg)

    def on_side_prob(self, side: str, msg: JointState) -> None:
        def take(m):
            stamp, p = msg_to_intersection(m)
            self.matcher.add_side_probability(side, stamp.ns, p, self.now())
        self._guard(take, msg)

    def on_command(self, msg: JointState) -> None:
        try:
            _, cmd, _ = msg_to_command(msg)
        except BridgeError as exc:
            self.faults.report(exc.kind, str(exc))
            return
        self.command = (cmd, self.now())

    def on_odom(self, msg: Odometry) -> None:
        try:
            stamp, speed = odom_to_speed(msg)
            self.odom.add(stamp.ns, speed, self.now())
        except BridgeError as exc:
            self.faults.report(exc.kind, str(exc))

    def try_publish(self) -> None:
        now = self.now()
        frame = self.matcher.poll(now)
        if frame is None:
            return
        if frame.center_only != self.center_only:
            self.center_only = frame.center_only
            missing = [s for s in SIDES if self.matcher.side_missing(s, now)]
            if self.center_only:
                self.get_logger().warning(f'side camera(s) {missing} silent for > '
                                          f'{self.side_timeout} s: center-only rule')
            else:
                self.get_logger().info('both side cameras back: full three-camera rule')
        command = fresh(*self.command, now, self.command_timeout * NS, 'go_forward')
        speed = self.odom.speed_for(frame.stamp, now, self.odom_timeout * NS,
                                    self.assumed_speed)
        stamp_s = frame.stamp / NS
        ind = compute_indicators(frame.center, frame.left, frame.right, self.height, command,
                                 frame.p_left, frame.p_right, speed, self.iparams,
                                 self.memory.cap(stamp_s))
        self.memory.update(stamp_s, ind.min_Wc)
        decision = decide(ind, frame.steering, self.cparams, hold_of(self.decision))
        self.decision = decision
        self.pub.publish(indicators_to_msg(ind, decision, make_header(frame.stamp,
                                                                      frame.frame_id)))
        self.fused += 1
        self.last_fused_rx = now

    def publish_diagnostics(self) -> None:
        now = self.now()
        age = None if self.last_fused_rx is None else (now - self.last_fused_rx) / NS
        if age is None or age > self.side_timeout:
            level, text = DIAG_ERROR, 'no center-camera frames: nothing fused'
        elif self.center_only:
            level, text = DIAG_WARN, 'side camera missing: center-only rule'
        else:
            level, text = DIAG_OK, 'fusing three cameras'
        values = {'frames_fused': self.fused, 'center_only': int(self.center_only),
                  'last_fused_age_s': 'never' if age is None else f'{age:.3f}',
                  'approximate_matches': self.matcher.approximate_count,
                  'stamp_jumps': self.stamp_jumps,
                  **{f'rejected_{k}': n for k, n in self.faults.counts.items()}}
        self.diag_pub.publish(diagnostics_msg(self.get_fully_qualified_name(), level, text,
                                              values, make_header(now)))


def main(args=None):
    run_node(IndicatorFusion, args, help_text=__doc__)


if __name__ == '__main__':
    main()
