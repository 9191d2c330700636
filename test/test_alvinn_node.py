"""e2e_policy running alvinn / alvinn_attention as a real process over DDS, on a tiny
ALVINN-contract ONNX model whose answer is known.

The tiny net's expectation is its own input; its steering bank is
(1 - m) G(5) + m G(24), m = the mean of retina column 25 clipped to [0, 1] (G(p) the output
bump at unit p), so the decoded steering is s(5) = 1 - 10/29 while column 25 is dark and
s(24) = 1 - 48/29 once a bright stripe lies there (image columns 125..129 are exactly retina
column 25). With attention a stripe that the previous frame's expectation did not hold is
filtered out (it steers left as before), until a gap in the stamps makes the node forget the
expectation: then the stripe passes and steers right.
"""
from __future__ import annotations

import numpy as np
import pytest
from conftest import NodeProcess, spin_until
from test_e2e_node import TIMEOUT, Rig

from multicam_drive.core import alvinn
from multicam_drive.msg_bridges.image import numpy_to_image
from multicam_drive.msg_bridges.results import make_header

pytestmark = pytest.mark.timeout(180)

W_LEFT = (1 - 10 / 29) * 1.5          # s(5) * max_yaw_rate
W_RIGHT = (1 - 48 / 29) * 1.5         # s(24) * max_yaw_rate


def _export(path, policy: str):
    import torch

    from multicam_drive.models.export import export_module

    g5 = torch.from_numpy(alvinn.gaussian(5.0))
    g24 = torch.from_numpy(alvinn.gaussian(24.0))

    class Tiny(torch.nn.Module):
        def forward(self, image):
            m = image[:, 0, :, 25].mean(dim=1).clamp(0, 1).view(-1, 1, 1)
            bank = (1 - m) * g5.view(1, 1, -1) + m * g24.view(1, 1, -1)
            steer = bank.expand(-1, 3, -1).contiguous()
            lane = bank[:, 0] * 1.0
            return steer, lane, image * 1.0

    export_module(Tiny().eval(), torch.zeros(1, 1, 30, 32), path, 'image',
                  ['outputs', 'lane_units', 'expected'], {'policy': policy, 'k': '30'})
    return path


@pytest.fixture(scope='module')
def tiny(tmp_path_factory):
    d = tmp_path_factory.mktemp('alvinn')
    return {'alvinn_attention': _export(d / 'e2e_alvinn_attention.onnx', 'alvinn_attention')}


def _frame(stamp: int, stripe: bool):
    img = np.full((128, 160, 3), 102, np.uint8)
    if stripe:
        img[:, 125:130] = 230
    return numpy_to_image(img, 'rgb8', header=make_header(stamp, 'center_camera'))


def _send(rig: Rig, stripe: bool, jump_ns: int = 50_000_000) -> float:
    before = len(rig.cmds)
    rig.stamp += jump_ns
    rig.img_pub.publish(_frame(rig.stamp, stripe))
    # the answer to this frame: the first non-zero command after it (a loaded machine can
    # let the node go stale between frames; its watchdog's zeros are not answers)
    assert spin_until(rig.node, lambda: any(c[2] != 0.0 for c in rig.cmds[before:]), 5.0)
    w = next(c[2] for c in rig.cmds[before:] if c[2] != 0.0)
    # the output limits step over the time between frames: give them the frame period
    spin_until(rig.node, lambda: False, 0.05)
    return w


def _start(model, policy):
    log = model.with_name(f'node_{policy}.log')
    return NodeProcess('e2e_policy', ['--ros-args', '-p', f'policy:={policy}', '-p',
                                      f'model:={model}', '-p', 'start_enabled:=true',
                                      '-p', f'timeout:={TIMEOUT}', '-p', 'max_accel:=20.0',
                                      '-p', 'max_yaw_accel:=100.0'], log)


def test_attention_filters_the_unexpected_stripe_until_a_gap(ros_node, tiny):
    policy = 'alvinn_attention'
    rig = Rig(ros_node)
    proc = _start(tiny[policy], policy)
    try:
        rig.wait_matched(proc)
        for _ in range(3):
            w = _send(rig, stripe=False)
        assert w == pytest.approx(W_LEFT, abs=0.02), proc.output()
        assert rig.cmds[-1][1] == pytest.approx(0.6, abs=1e-3)
        w_stripe = [_send(rig, stripe=True) for _ in range(3)]
        # the stripe was not expected: filtered out, frame after frame (the expectation is
        # the filtered input, which never holds it)
        assert w_stripe == pytest.approx([W_LEFT] * 3, abs=0.02), proc.output()
        # 1 s without frames: the expectation is forgotten, the stripe passes and steers
        w = _send(rig, stripe=True, jump_ns=1_000_000_000)
        assert w == pytest.approx(W_RIGHT, abs=0.05), proc.output()
        assert proc.alive()
    finally:
        proc.stop()
