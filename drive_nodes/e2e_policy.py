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
Parameters (multicam_drive.drive_nodes.params.E2E_POLICY): policy (pilotnet | dronet |
  mve2e | dave | five_action | alvinn | alvinn_attention | cnn_ppo | stack_ppo | lstm_ppo |
  gtrxl_ppo), model (default
  models/weights/e2e_<policy>.onnx), threads,
  runtime, stamp_tolerance, command_timeout, dt, and the controller's v_max, max_yaw_rate,
  max_accel, max_decel, max_yaw_accel, timeout, max_stamp_age, rate_hz, stamped, frame_id,
  start_enabled, zero_while_disabled (live as there; a new v_max or max_yaw_rate also
  rebuilds the law, which starts again from rest).

One cmd_vel per input frame (set): multicam_drive.core.e2e.preprocess ->
multicam_drive.models.runtime
PolicyRuntime -> the branch of the route command -> the policy's law (multicam_drive.core.e2e
make_law) -> output limits -> multicam_drive.core.controller.TargetSupervisor (stale -> zero,
e-stop wins, disabled until enable unless start_enabled). A bad image is rejected with one
throttled log line and answered with a zero command; the last command on shutdown is zero.
A missing or wrong model file: one error line naming it, exit status 2.

alvinn_attention filters each retina with the expectation the network formed from the
previous frame (multicam_drive.core.alvinn.AttentionFilter: forgotten after a 0.5 s stamp gap,
stamps running backwards or a rejected frame, so a new scene is never filtered by an old one).
The PPO lane policies (cnn_ppo, stack_ppo, lstm_ppo, gtrxl_ppo: center/image_raw, two wheel
speeds -> core.e2e.wheels_to_twist) carry their recurrent state (the frame stack, the LSTM's
h and c, the GTrXL memory) from frame to frame as the ONNX model's state inputs and outputs
(core.e2e.PolicyState: zeros again on the same events).
"""
from __future__ import annotations

import time
from collections import deque
from functools import partial

import numpy as np
from sensor_msgs.msg import Image, JointState

from multicam_drive.core import e2e
from multicam_drive.core.alvinn import AttentionFilter
from multicam_drive.core.controller import TargetSupervisor
from multicam_drive.core.diagnostics import timing_values
from multicam_drive.core.fusion import fresh
from multicam_drive.core.sources import TripleMatcher
from multicam_drive.drive_nodes.common import run_node
from multicam_drive.drive_nodes.drive_controller import SupervisedDriver, _final_zero
from multicam_drive.drive_nodes.params import E2E_POLICY, help_text
from multicam_drive.drive_nodes.qos import COMMAND_QOS
from multicam_drive.drive_nodes.transport import CameraSubscription, camera_counts
from multicam_drive.models.errors import ModelFileError
from multicam_drive.models.runtime import PolicyRuntime, default_policy_path
from multicam_drive.msg_bridges.image import image_to_rgb8
from multicam_drive.msg_bridges.results import msg_to_command, read_header

NS = 1_000_000_000
COMMANDS, GO_FORWARD = e2e.COMMANDS, e2e.GO_FORWARD


class E2EPolicy(SupervisedDriver):
    def __init__(self):
        super().__init__('e2e_policy', E2E_POLICY, TargetSupervisor)
        p = self.p
        self.policy = p.policy
        self.default_dt = p.dt
        self.spec = e2e.SPECS[self.policy]
        self.runtime = PolicyRuntime(p.model or default_policy_path(self.policy), p.threads,
                                     expected_policy=self.policy, runtime=p.runtime)
        self.law = self.make_law()
        # alvinn_attention: the previous frame's expected retina filters the next one
        self.attention = AttentionFilter() if self.spec.attention else None
        # the PPO lane policies: the state the model returned for the previous frame
        self.recurrent = (e2e.PolicyState(self.runtime.zero_state())
                          if self.runtime.state_names else None)
        self.command = (GO_FORWARD, None)     # (index, receive time)
        self.last_stamp: int | None = None
        self.frames = 0
        self.infer_ms: deque[float] = deque(maxlen=200)
        cams = self.spec.cameras
        self.matcher = (TripleMatcher(cams, int(round(p.stamp_tolerance * NS)))
                        if len(cams) > 1 else None)
        # qos.CAMERA_SUB_QOS: newest frame only, whole (drive_nodes.transport)
        self.camera_subs = [CameraSubscription(self, Image, e2e.CAMERA_TOPICS[cam],
                                               partial(self.on_image, cam)) for cam in cams]
        self.create_subscription(JointState, 'command', self.on_command, COMMAND_QOS)
        self.get_logger().info(f'{self.policy} on {", ".join(e2e.CAMERA_TOPICS[c] for c in cams)}'
                               f': {self.runtime.path} on {self.runtime.runtime}'
                               + (' (auto)' if p.runtime == 'auto' else ''))

    def make_law(self) -> e2e.Law:
        return e2e.make_law(self.policy, v_max=self.p.v_max, max_yaw_rate=self.p.max_yaw_rate,
                            dt=self.default_dt)

    def params_changed(self, changed: dict) -> None:
        if changed.keys() & {'v_max', 'max_yaw_rate'}:
            self.law = self.make_law()

    # -------------------------------------------------------------- inputs
    def on_command(self, msg: JointState) -> None:
        cmd = self.faults.guard(msg_to_command, msg)
        if cmd is not None:
            self.command = (COMMANDS.index(cmd[1]), self.now())

    def current_command(self) -> int:
        return fresh(*self.command, self.now(), self.p.command_timeout, GO_FORWARD)

    @staticmethod
    def _frame(msg: Image) -> tuple[int, np.ndarray]:
        return read_header(msg.header, 'image.header').ns, image_to_rgb8(msg)

    def on_image(self, cam: str, msg: Image) -> None:
        frame = self.faults.guard(self._frame, msg, on_reject=self.reject)
        if frame is None:
            return
        stamp, rgb = frame
        if self.matcher is None:
            self.process(stamp, [rgb])
            return
        group = self.matcher.add(cam, stamp, rgb)
        if group is not None:
            self.process(max(s for s, _ in group.values()),
                         [group[c][1] for c in self.spec.cameras])

    def reject(self) -> None:
        """Never drive on a bad frame: while driving, a zero command at once (it also keeps a
        lock-stepped simulator going) and the limits start again from rest. Disabled or
        e-stopped the node stays silent, as drive_controller does, so that teleop or nav2 can
        share cmd_vel (unless zero_while_disabled)."""
        self.sup.shaper.reset()
        self.law.reset()
        if self.attention is not None:
            self.attention.reset()
        if self.recurrent is not None:
            self.recurrent.reset()
        if self.sup.zeros_allowed():
            self.send(0.0, 0.0)

    # -------------------------------------------------------------- one frame
    def process(self, stamp: int, images: list[np.ndarray]) -> None:
        dt, restart = e2e.frame_dt(self.last_stamp, stamp, self.default_dt)
        if restart:
            self.law.reset()
            if self.recurrent is not None:
                self.recurrent.reset()
        self.last_stamp = stamp
        t0 = time.perf_counter()
        x = self.faults.guard(e2e.preprocess, self.policy, images, also=(ValueError,),
                              kind='image', on_reject=self.reject)
        if x is None:
            return
        if self.attention is not None:
            out = self.attend_and_run(x, stamp)
            if out is None:
                return
        elif self.recurrent is not None:
            out = self.run_recurrent(x, stamp)
            if out is None:
                return
        else:
            out = self.runtime.run(x)
        self.infer_ms.append((time.perf_counter() - t0) * 1e3)
        self.frames += 1
        # non-finite or misshaped outputs: never drive on them
        vw = self.faults.guard(lambda: self.law.step(e2e.branch(out, self.current_command()),
                                                     dt),
                               also=(ValueError,), kind='model', on_reject=self.reject)
        if vw is None:
            return
        self.sup.set_target(*vw, self.now(), stamp)
        self.stale_timer.reset()
        self.step()

    def attend_and_run(self, x: np.ndarray, stamp: int) -> np.ndarray | None:
        """Filter the retina with the last expectation, run the net, keep its new one (a
        non-finite expectation is rejected like a bad output: never filter with it)."""
        filtered, _ = self.attention.apply(x[0, 0], stamp)
        res = self.runtime.run_all(filtered[None, None])
        ok = self.faults.guard(lambda: self.attention.update(res['expected'][0, 0], stamp)
                               or True, also=(ValueError,), kind='model',
                               on_reject=self.reject)
        return None if ok is None else res['outputs'][0]

    def run_recurrent(self, x: np.ndarray, stamp: int) -> np.ndarray | None:
        """One step of a recurrent policy on its state; a non-finite next state is rejected
        like a bad output (and the state starts again from zeros)."""
        out, nxt = self.runtime.run_state(x, self.recurrent.current(stamp))
        ok = self.faults.guard(lambda: self.recurrent.update(nxt, stamp) or True,
                               also=(ValueError,), kind='model', on_reject=self.reject)
        return None if ok is None else out[0]

    def diagnostic_values(self) -> dict:
        return {'policy': self.policy, 'frames': self.frames,
                **camera_counts(self.camera_subs),
                'command': COMMANDS[self.current_command()],
                **timing_values(self.infer_ms, stats=('mean',))}


def main(args=None):
    run_node(E2EPolicy, args, on_shutdown=_final_zero, help_text=help_text(__doc__, E2E_POLICY),
             fatal=(ModelFileError,), driver_frames=True)


if __name__ == '__main__':
    main()
