"""The simulator on another rig (SimEnv(cameras=...)): MuJoCo's cameras are the rig's, so the
rendered bottom pixel of a box lies on the hand-computed row of the 70 deg / 0.30 m camera;
the default is the simulated rig, model and labels unchanged."""
from __future__ import annotations

import math
import os

os.environ.setdefault('MUJOCO_GL', 'egl')

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from test_sim_labels import _box, _lane_world  # noqa: E402

from multicam_drive.core.rig import load_rig  # noqa: E402
from multicam_drive.sim.env import SimEnv  # noqa: E402

H = 128
RIG_70 = """\
cameras:
  left:   {frame_id: l, position_m: [0.0, 0.0, 0.30], yaw_deg: 55.0, hfov_deg: 70.0}
  center: {frame_id: c, position_m: [0.0, 0.0, 0.30], yaw_deg: 0.0, hfov_deg: 70.0}
  right:  {frame_id: r, position_m: [0.0, 0.0, 0.30], yaw_deg: -55.0, hfov_deg: 70.0}
"""
FX70 = 80.0 / math.tan(math.radians(35.0))
PITCH70 = math.atan((63.5 - H / 4) / FX70)


@pytest.fixture(scope='module')
def rig70(tmp_path_factory):
    p = tmp_path_factory.mktemp('rig') / 'rig70.yaml'
    p.write_text(RIG_70)
    return load_rig(p)


@pytest.fixture(scope='module')
def box_env70(rig70):
    world, box_centre, d, yaw = _lane_world(_box)
    env = SimEnv(4, 'simple', task='with_map', randomize=False, world=world, cameras=rig70)
    yield env, box_centre, d, yaw
    env.close()


def test_mujoco_cameras_are_the_rigs(box_env70):
    env = box_env70[0]
    m = env.model
    for name, yaw in (('left', 55.0), ('center', 0.0), ('right', -55.0)):
        i = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, name)
        # vertical FOV of a 70 deg HFOV 160 x 128 pinhole: 2 atan(64 / 114.25) = 58.5 deg
        assert m.cam_fovy[i] == pytest.approx(math.degrees(2 * math.atan(64 / FX70)),
                                              abs=1e-5)
        np.testing.assert_allclose(m.cam_pos[i], [0.0, 0.0, 0.30])
        assert env.cams[name].yaw_deg == yaw


@pytest.mark.parametrize('distance', [1.2, 2.0, 3.0])
def test_rendered_box_bottom_is_the_hand_computed_row(box_env70, distance):
    env, centre, d, yaw = box_env70
    face = centre - d * 0.15
    pose = face - d * distance
    obs = env.set_pose(pose[0], pose[1], yaw)
    # 0.30 m high, pitched 15.41 deg down: the ground `distance` ahead, by hand
    expected = 63.5 + FX70 * math.tan(math.atan2(0.30, distance) - PITCH70)
    if distance == 2.0:
        assert expected == pytest.approx(49.708, abs=1e-3)
    rows = obs.bottom[1, np.arange(72, 88)].astype(float)
    assert np.all(np.abs(rows - expected) <= 1.0), (rows, expected)


def test_a_calibrated_off_centre_camera_is_refused(tmp_path):
    p = tmp_path / 'k.yaml'
    p.write_text(RIG_70.replace('yaw_deg: 0.0, hfov_deg: 70.0', 'yaw_deg: 0.0, camera_matrix: '
                                '{width: 640, height: 480, K: [400, 0, 330, 0, 400, 250, 0, 0, '
                                '1]}'))
    with pytest.raises(ValueError, match='renders ideal pinholes only'):
        SimEnv(4, 'simple', render=False, cameras=load_rig(p))
