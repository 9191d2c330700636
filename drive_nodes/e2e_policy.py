"""e2e_policy: an end-to-end baseline (PilotNet, DroNet, MVE2E, DAVE-2 stereo, five-action)
camera images -> cmd_vel, with the controller's safety.

Subscribes (relative names; which cameras depends on the policy):
  center/image_raw                        pilotnet, dronet, five_action (sensor_msgs/Image)
  left|center|right/image_raw             mve2e (matched by stamp)
  stereo/left/image_raw, stereo/right/image_raw   dave (matched by stamp)
  command   sensor_msgs/JointState  route command (go_forward when none or older than
            command_timeout): picks the network's output branch
  estop, enable  std_msgs/Bool, as drive_controller
Publishes: cmd_vel (geometry_msgs/Twist, or TwistStamped with stamped:=true), /diagnostics.
Parameters: policy (pilotnet | dronet | mve2e | dave | five_action), model (default
  models/weights/e2e_<policy>.onnx), threads, stamp_tolerance, command_timeout, and the
  controller's v_max, max_yaw_rate, max_accel, max_decel, max_yaw_accel, timeout,
  max_stamp_age, rate_hz, stamped, frame_id, start_enabled.

One cmd_vel per input frame (set): multicam_drive.core.e2e.preprocess ->
multicam_drive.models.runtime
PolicyRuntime -> the branch of the route command -> the policy's law (multicam_drive.core.e2e
make_law) -> output limits -> multicam_drive.core.controller.TargetSupervisor (stale -> zero,
e-stop wins, disabled until enable unless start_enabled). A bad image is rejected with one
throttled log line and answered with a zero command; the last command on shutdown is zero.
A missing or wrong model file: one error line naming it, exit status 2.
"""
from __future__ import annotations

import time
from collections import deque
from functools import partial

import numpy as np
from rclpy.exceptions import InvalidParameterValueException
from sensor_msgs.msg import Image, JointState

from multicam_drive.core import e2e
from multicam_drive.core.controller import TargetSupervisor
from multicam_drive.core.fusion import fresh
from multicam_drive.core.sources import TripleMatcher
from multicam_drive.drive_nodes.common import COMMAND_QOS, declare, run_node
from multicam_drive.drive_nodes.drive_controller import SupervisedDriver, _final_zero
from multicam_drive.drive_nodes.perception import IMAGE_QOS
from multicam_drive.models.errors import ModelFileError
from multicam_drive.models.runtime import PolicyRuntime, default_policy_path
from multicam_drive.msg_bridges import BridgeError
from multicam_drive.msg_bridges.image import image_to_rgb8
from multicam_drive.msg_bridges.results import msg_to_command, read_header

NS = 1_000_000_000
COMMANDS, GO_FORWARD = e2e.COMMANDS, e2e.GO_FORWARD


class E2EPolicy(SupervisedDriver):
    def __init__(self):
        super().__init__('e2e_policy', TargetSupervisor)
        self.policy = declare(self, 'policy', 'pilotnet', 'pilotnet | dronet | mve2e | dave | '
                              'five_action', read_only=True)
        if self.policy not in e2e.POLICIES:
            raise InvalidParameterValueException('policy', self.policy,
                                                 f'must be one of {e2e.POLICIES}')
        model = declare(self, 'model', '', 'policy ONNX file (empty = the shipped '
                        'models/weights/e2e_<policy>.onnx)', read_only=True)
        threads = declare(self, 'threads', 1, 'ONNX Runtime intra-op threads', 1, 64,
                          read_only=True)
        tol = declare(self, 'stamp_tolerance', 0.0, 'max stamp difference (s) of the '
                      'cameras of one frame (0 = exact)', 0.0, 1.0)
        self.command_timeout = declare(self, 'command_timeout', 2.0, 'route command older '
                                       'than this (s) -> go_forward', 0.1, 60.0)
        self.default_dt = declare(self, 'dt', 0.05, "the law's step (s) for the first frame "
                                  '(then the stamp difference)', 0.001, 1.0)
        self.spec = e2e.SPECS[self.policy]
        self.runtime = PolicyRuntime(model or default_policy_path(self.policy), threads,
                                     expected_policy=self.policy)
        shaper = self.sup.shaper.params
        self.law = e2e.make_law(self.policy, v_max=shaper.v_max,
                                max_yaw_rate=shaper.max_yaw_rate, dt=self.default_dt)
        self.command = (GO_FORWARD, None)     # (index, receive time)
        self.last_stamp: int | None = None
        self.frames = 0
        self.infer_ms: deque[float] = deque(maxlen=200)
        cams = self.spec.cameras
        self.matcher = TripleMatcher(cams, int(round(tol * NS))) if len(cams) > 1 else None
        for cam in cams:
            self.create_subscription(Image, e2e.CAMERA_TOPICS[cam], partial(self.on_image, cam),
                                     IMAGE_QOS)
        self.create_subscription(JointState, 'command', self.on_command, COMMAND_QOS)
        self.get_logger().info(f'{self.policy} on {", ".join(e2e.CAMERA_TOPICS[c] for c in cams)}'
                               f': {self.runtime.path}')

    # -------------------------------------------------------------- inputs
    def on_command(self, msg: JointState) -> None:
        try:
            _, name, _ = msg_to_command(msg)
        except BridgeError as exc:
            self.faults.report(exc.kind, str(exc))
            return
        self.command = (COMMANDS.index(name), self.now())

    def current_command(self) -> int:
        return fresh(*self.command, self.now(), self.command_timeout, GO_FORWARD)

    def on_image(self, cam: str, msg: Image) -> None:
        try:
            stamp = read_header(msg.header, 'image.header').ns
            rgb = image_to_rgb8(msg)
        except BridgeError as exc:
            self.faults.report(exc.kind, str(exc))
            self.reject()
            return
        if self.matcher is None:
            self.process(stamp, [rgb])
            return
        group = self.matcher.add(cam, stamp, rgb)
        if group is not None:
            self.process(max(s for s, _ in group.values()),
                         [group[c][1] for c in self.spec.cameras])

    def reject(self) -> None:
        """Never drive on a bad frame: a zero command at once (it also keeps a lock-stepped
        simulator going) and the limits start again from rest."""
        self.sup.shaper.reset()
        self.law.reset()
        self.send(0.0, 0.0)

    # -------------------------------------------------------------- one frame
    def process(self, stamp: int, images: list[np.ndarray]) -> None:
        if self.last_stamp is not None and stamp < self.last_stamp:
            self.law.reset()            # sim reset / bag loop: the law's memory is stale
        dt = self.default_dt if self.last_stamp is None or stamp <= self.last_stamp \
            else min((stamp - self.last_stamp) / NS, 0.25)
        self.last_stamp = stamp
        t0 = time.perf_counter()
        try:
            x = e2e.preprocess(self.policy, images)
        except ValueError as exc:
            self.faults.report('image', str(exc))
            self.reject()
            return
        out = self.runtime.run(x)
        self.infer_ms.append((time.perf_counter() - t0) * 1e3)
        self.frames += 1
        try:
            v, w = self.law.step(e2e.branch(out, self.current_command()), dt)
        except ValueError as exc:       # non-finite or misshaped outputs: never drive on them
            self.faults.report('model', str(exc))
            self.reject()
            return
        self.sup.set_target(v, w, self.now(), stamp)
        self.stale_timer.reset()
        self.step()

    def diagnostic_values(self) -> dict:
        ms = np.asarray(self.infer_ms, dtype=np.float64)
        return {'policy': self.policy, 'frames': self.frames,
                'command': COMMANDS[self.current_command()],
                'infer_ms_mean': f'{ms.mean():.3f}' if ms.size else 'n/a'}


def main(args=None):
    run_node(E2EPolicy, args, on_shutdown=_final_zero, help_text=__doc__,
             fatal=(ModelFileError,))


if __name__ == '__main__':
    main()
