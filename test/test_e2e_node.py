"""e2e_policy as a real process over DDS, on a tiny PilotNet-contract ONNX model whose output
is known: per branch (turn_left, go_forward, turn_right) s = (0.2, 0.5, -0.4) + mean(Y) - 0.4,
so a uniform gray 102 image (Y = 0.4) gives exactly the branch constant.

PilotNet's law: v = 0.6 v_max, w = clip(s) max_yaw_rate (v_max 1, max_yaw_rate 1.5); the
limits are set high so the output equals the law's target from the second frame on.
"""
from __future__ import annotations

import time

import numpy as np
import pytest
from conftest import NodeProcess, matched, spin_until
from geometry_msgs.msg import Twist
from sensor_msgs.msg import Image, JointState

from multicam_drive.drive_nodes.qos import CAMERA_PUB_QOS, COMMAND_QOS
from multicam_drive.msg_bridges.image import numpy_to_image
from multicam_drive.msg_bridges.results import command_to_msg, make_header

pytestmark = pytest.mark.timeout(180)

BRANCHES = (0.2, 0.5, -0.4)
TIMEOUT = 0.4


@pytest.fixture(scope='module')
def tiny_pilotnet(tmp_path_factory):
    import torch

    from multicam_drive.models.export import export_module

    class Tiny(torch.nn.Module):
        def forward(self, image):
            y = image[:, 0].mean(dim=(1, 2)).view(-1, 1, 1)
            return torch.tensor(BRANCHES).view(1, 3, 1) + y - 0.4

    path = tmp_path_factory.mktemp('e2e') / 'e2e_pilotnet.onnx'
    export_module(Tiny().eval(), torch.zeros(1, 3, 66, 200), path, 'image', ['outputs'],
                  {'policy': 'pilotnet', 'k': '1'})
    return path


def _gray(value: int, stamp_ns: int) -> Image:
    img = np.full((128, 160, 3), value, np.uint8)
    return numpy_to_image(img, 'rgb8', header=make_header(stamp_ns, 'center_camera'))


class Rig:
    def __init__(self, node):
        self.node = node
        self.img_pub = node.create_publisher(Image, 'center/image_raw', CAMERA_PUB_QOS)
        self.cmd_pub = node.create_publisher(JointState, 'command', COMMAND_QOS)
        self.cmds: list[tuple[float, float, float]] = []
        self.cmd_sub = node.create_subscription(Twist, 'cmd_vel', lambda m: self.cmds.append(
            (time.monotonic(), m.linear.x, m.angular.z)), COMMAND_QOS)
        self.stamp = 1_000_000_000

    def frames(self, n: int, value: int = 102, period: float = 0.05, msg=None) -> None:
        """Publish n frames and wait for each frame's answer."""
        for _ in range(n):
            before = len(self.cmds)
            self.stamp += 50_000_000
            self.img_pub.publish(msg if msg is not None else _gray(value, self.stamp))
            spin_until(self.node, lambda b=before: len(self.cmds) > b, 2.0)
            spin_until(self.node, lambda: False, period)

    def wait_matched(self, proc: NodeProcess) -> None:
        assert spin_until(self.node, lambda: self.img_pub.get_subscription_count() > 0
                          and matched(self.cmd_sub), 30.0), proc.output()


def _start(tiny, *extra):
    from pathlib import Path

    log = Path(tiny).with_name(f'node_{time.monotonic_ns()}.log')
    return NodeProcess('e2e_policy', ['--ros-args', '-p', 'policy:=pilotnet', '-p',
                                      f'model:={tiny}', '-p', 'start_enabled:=true',
                                      '-p', f'timeout:={TIMEOUT}', '-p', 'max_accel:=20.0',
                                      '-p', 'max_yaw_accel:=100.0', *extra], log)


def test_images_in_expected_cmd_vel_branch_by_command_stale_bad_image_shutdown(
        ros_node, tiny_pilotnet):
    rig = Rig(ros_node)
    proc = _start(tiny_pilotnet)
    try:
        rig.wait_matched(proc)
        # no command yet: go_forward -> s 0.5
        rig.frames(4)
        assert len(rig.cmds) >= 4, proc.output()
        _, v, w = rig.cmds[-1]
        assert v == pytest.approx(0.6, abs=1e-4) and w == pytest.approx(0.75, abs=1e-4)
        # the image reaches the network: gray 153 (Y = 0.6) adds 0.2 -> s 0.7
        rig.frames(3, value=153)
        assert rig.cmds[-1][2] == pytest.approx(0.7 * 1.5, abs=1e-3)
        # a route command picks its branch: turn_right -> s -0.4
        rig.cmd_pub.publish(command_to_msg('turn_right', 1.0, make_header(rig.stamp)))
        spin_until(ros_node, lambda: False, 0.3)
        rig.frames(4)
        assert rig.cmds[-1][2] == pytest.approx(-0.6, abs=1e-3)
        assert rig.cmds[-1][1] == pytest.approx(0.6, abs=1e-4)

        # stale: no frames -> zero within timeout (+ slack), then zeros keep coming
        t_last = time.monotonic()
        n0 = len(rig.cmds)
        assert spin_until(ros_node, lambda: any(c[1] == 0.0 and c[2] == 0.0
                                                for c in rig.cmds[n0:]), 3.0)
        first_zero = next(c for c in rig.cmds[n0:] if c[1] == 0.0 and c[2] == 0.0)
        assert first_zero[0] - t_last < TIMEOUT + 0.35
        spin_until(ros_node, lambda: False, 0.3)
        assert all(c[1] == 0.0 and c[2] == 0.0 for c in rig.cmds[-3:])

        # driving again, then a bad image (wrong step): zero at once, no crash
        rig.frames(4)
        assert rig.cmds[-1][1] > 0.5
        bad = _gray(102, rig.stamp + 50_000_000)
        bad.step = 7
        n1 = len(rig.cmds)
        rig.frames(1, msg=bad)
        assert rig.cmds[n1:] and rig.cmds[n1][1:] == (0.0, 0.0)
        assert proc.alive()
        rig.frames(3)
        assert rig.cmds[-1][1] == pytest.approx(0.6, abs=1e-4), 'drives on good frames again'
        assert 'rejected input [' in proc.output()

        # shutdown: the last command is zero
        n2 = len(rig.cmds)
        assert proc.stop() == 0
        spin_until(ros_node, lambda: len(rig.cmds) > n2 and rig.cmds[-1][1:] == (0.0, 0.0),
                   3.0)
        assert rig.cmds[-1][1:] == (0.0, 0.0)
    finally:
        proc.stop()


def test_estop_wins_and_wrong_model_exits_2(ros_node, tiny_pilotnet, tmp_path):
    from std_msgs.msg import Bool

    rig = Rig(ros_node)
    estop = ros_node.create_publisher(Bool, 'estop', COMMAND_QOS)
    proc = _start(tiny_pilotnet)
    try:
        rig.wait_matched(proc)
        rig.frames(3)
        assert rig.cmds[-1][1] > 0.5
        assert spin_until(ros_node, lambda: estop.get_subscription_count() > 0, 10.0)
        n = len(rig.cmds)
        estop.publish(Bool(data=True))
        spin_until(ros_node, lambda: len(rig.cmds) > n, 2.0)
        spin_until(ros_node, lambda: False, 0.3)
        assert [c[1:] for c in rig.cmds[n:]] == [(0.0, 0.0)]   # one zero at once
        n = len(rig.cmds)
        rig.frames(3)
        # e-stopped, frames drive nothing and send nothing: cmd_vel is left to other drivers
        assert len(rig.cmds) == n, rig.cmds[n:]
    finally:
        proc.stop()
    # a model of another policy: one line naming the file, exit 2
    wrong = NodeProcess('e2e_policy', ['--ros-args', '-p', 'policy:=dronet', '-p',
                                       f'model:={tiny_pilotnet}'], tmp_path / 'wrong.log')
    wrong.proc.wait(30)
    assert wrong.proc.returncode == 2
    assert str(tiny_pilotnet) in wrong.output() and "expected 'dronet'" in wrong.output()
    wrong.stop()


@pytest.fixture(scope='module')
def counting_lstm(tmp_path_factory):
    """An lstm_ppo file whose state counts frames: h_out = h + 1, and the right wheel's
    action -1 + 0.2 h (w = 0.15 rad/s per frame already seen), so cmd_vel shows the state."""
    import warnings

    import onnx
    import torch

    from multicam_drive.core import e2e

    class Count(torch.nn.Module):
        def forward(self, image, h, c):
            right = -1.0 + 0.2 * h[:, :1] + 0.0 * image.mean()
            row = torch.cat([torch.full_like(right, -1.0), right], dim=1)
            return row[:, None, :].expand(-1, 3, -1), h + 1.0, c

    path = tmp_path_factory.mktemp('rl') / 'e2e_lstm_ppo.onnx'
    z = torch.zeros(1, e2e.LSTM_HIDDEN)
    with warnings.catch_warnings():
        warnings.simplefilter('ignore')
        torch.onnx.export(Count(), (torch.zeros(1, 3, 84, 84), z, z), str(path),
                          input_names=['image', 'h', 'c'],
                          output_names=['outputs', 'h_out', 'c_out'], dynamo=False,
                          dynamic_axes={n: {0: 'batch'} for n in
                                        ('image', 'h', 'c', 'outputs', 'h_out', 'c_out')})
    model = onnx.load(str(path))
    for k, v in (('policy', 'lstm_ppo'), ('k', '2')):
        entry = model.metadata_props.add()
        entry.key, entry.value = k, v
    onnx.save(model, str(path))
    return path


def test_recurrent_state_carried_and_reset_on_gap_backwards_and_bad_frame(
        ros_node, counting_lstm):
    rig = Rig(ros_node)
    # a long stale timeout: no zero between two frames of a loaded machine muddles the count
    proc = _start(counting_lstm, '-p', 'policy:=lstm_ppo', '-p', 'timeout:=3.0')

    def yaw_rates(n):
        """The yaw rate answering each of n frames."""
        out = []
        for _ in range(n):
            rig.frames(1)
            out.append(round(rig.cmds[-1][2], 3))
        return out

    def settle(quiet: float = 0.5, limit: float = 15.0) -> None:
        """Wait until cmd_vel has been quiet for `quiet` s: the answer to the last frame is in."""
        end = time.monotonic() + limit
        while time.monotonic() < end:
            n = len(rig.cmds)
            spin_until(ros_node, lambda: False, quiet)
            if len(rig.cmds) == n:
                return
        raise AssertionError(f'cmd_vel never went quiet: {rig.cmds[-5:]}')

    try:
        rig.wait_matched(proc)
        # one frame first: until it is answered the node is stale and its watchdog sends
        # zeros, which a frame's wait would take for the frame's answer (and a loaded
        # machine's first inference is slow); fresh inputs silence the watchdog
        rig.frames(1)
        settle()
        rig.stamp += 1_000_000_000                                   # a 1 s gap: forgotten
        assert yaw_rates(3) == [0.0, 0.15, 0.3], proc.output()      # the state counts
        rig.stamp += 1_000_000_000                                   # a 1 s gap: forgotten
        assert yaw_rates(2) == [0.0, 0.15]
        rig.stamp -= 2_000_000_000                                   # stamps backwards
        assert yaw_rates(2) == [0.0, 0.15]
        bad = _gray(102, rig.stamp + 50_000_000)
        bad.step = 7
        rig.frames(1, msg=bad)                                       # rejected: forgotten
        assert rig.cmds[-1][1:] == (0.0, 0.0)
        assert yaw_rates(2) == [0.0, 0.15]
        assert proc.alive()
    finally:
        proc.stop()
