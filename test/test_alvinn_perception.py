"""perception with ``attention_model`` as a real process over DDS, on two tiny ONNX files:
a perception-contract net whose steering is the mean red of image columns 125..129 (rows 64
and below: inside the retina's crop) / 255 and
whose bottom-pixel row of column u is the red of pixel (100, u) / 4, and an ALVINN-contract
net whose expectation is its own (filtered) input.

A stripe that appears on a uniform road (gray 102) is unexpected: the steering head sees the
image with the stripe moved to the road's colour, so it steers 102 / 255 as on the plain road
(230 / 255 on the stripe image, which the bottom pixels, taken from the original, still see),
and ``surprise`` is high exactly in the stripe's columns.
"""
from __future__ import annotations

import numpy as np
import pytest
from conftest import NodeProcess, matched, spin_until
from sensor_msgs.msg import Image, JointState
from test_alvinn_node import _export

from multicam_drive.drive_nodes.qos import RESULT_QOS, SENSOR_QOS
from multicam_drive.msg_bridges.image import numpy_to_image
from multicam_drive.msg_bridges.results import (
    make_header,
    msg_to_bottom_pixels,
    msg_to_steering,
    msg_to_surprise,
)

pytestmark = pytest.mark.timeout(180)


def _img(stripe: bool) -> np.ndarray:
    img = np.full((128, 160, 3), 102, np.uint8)
    if stripe:
        img[:, 125:130] = 230
    return img


def _tiny_perception(path):
    import torch

    from multicam_drive.models.export import export_module

    class Tiny(torch.nn.Module):
        def forward(self, images):
            red = images[..., 0].float()
            steering = red[:, 64:, 125:130].mean(dim=(1, 2)) / 255.0
            rows = red[:, 100, :] / 4.0
            return rows, torch.ones_like(rows), steering, steering * 0.0

    export_module(Tiny().eval(), torch.zeros(1, 128, 160, 3, dtype=torch.uint8), path,
                  'images', ['bottom_rows', 'bottom_confidence', 'steering', 'p_intersection'],
                  {'kind': 'perception'})
    return path


def test_filter_in_front_of_the_steering_head(ros_node, tmp_path):
    tiny = _export(tmp_path / 'e2e_alvinn_attention.onnx', 'alvinn_attention')
    perception = _tiny_perception(tmp_path / 'perception.onnx')
    got: dict[str, dict[int, object]] = {'steering': {}, 'surprise': {}, 'bottom_pixels': {}}
    decode = {'steering': msg_to_steering, 'surprise': msg_to_surprise,
              'bottom_pixels': lambda m: msg_to_bottom_pixels(m, 128)}

    def keep(topic, msg):
        stamp, value = decode[topic](msg)
        got[topic][stamp.ns] = value

    pub = ros_node.create_publisher(Image, '/att/image', SENSOR_QOS)
    subs = [ros_node.create_subscription(JointState if t == 'steering' else Image, f'/att/{t}',
                                         lambda m, t=t: keep(t, m), RESULT_QOS)
            for t in got]
    proc = NodeProcess('perception', ['--ros-args', '-r', '__ns:=/att', '-p', 'role:=center',
                                      '-p', f'model:={perception}', '-p',
                                      f'attention_model:={tiny}'], tmp_path / 'p.log')
    try:
        assert spin_until(ros_node, lambda: pub.get_subscription_count() > 0
                          and all(matched(s) for s in subs), 30.0), proc.output()
        stamps = []
        for k, stripe in enumerate([False, False, True, True]):
            stamp = 1_000_000_000 + k * 50_000_000
            stamps.append(stamp)
            pub.publish(numpy_to_image(_img(stripe), 'rgb8', make_header(stamp, 'cam')))
            assert spin_until(ros_node, lambda s=stamp: s in got['steering']
                              and s in got['bottom_pixels'], 10.0), proc.output()
        spin_until(ros_node, lambda: len(got['surprise']) >= 3, 3.0)
        assert f'attention filter of {tiny}' in proc.output()
        s = [got['steering'][t] for t in stamps]
        # the steering head never sees the unexpected stripe
        assert s == pytest.approx([102 / 255] * 4, abs=1e-4), proc.output()
        # the bottom pixels do
        rows = got['bottom_pixels'][stamps[2]]
        assert rows[125:130] == pytest.approx([230 / 4] * 5) and rows[0] == 102 / 4
        # no surprise without an expectation (first frame); then high in the stripe only
        assert stamps[0] not in got['surprise'] and stamps[1] in got['surprise']
        sur = got['surprise'][stamps[2]]
        assert sur.shape == (160,) and sur[125:130].min() > 0.9 and sur[:115].max() < 1e-3
        assert got['surprise'][stamps[1]].max() < 1e-3
    finally:
        proc.stop()
