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


@pytest.mark.timeout(180)
def test_sim_vehicle_publishes_the_rigs_camera_info(tmp_path, start_node, ros_node):
    """sim_vehicle with rig_file: each camera's camera_info is the 70 deg rig's K, and its
    images and camera_info carry the rig's frame_id; a rig MuJoCo cannot render stops it
    with one line naming rig_file."""
    from conftest import spin_until
    from sensor_msgs.msg import CameraInfo, Image

    from multicam_drive.drive_nodes.qos import SENSOR_QOS

    path = tmp_path / 'rig70.yaml'
    path.write_text(RIG_70)
    sim = start_node('sim_vehicle', '--ros-args', '-r', '__ns:=/simrig', '-p', 'seed:=0',
                     '-p', 'scenario:=simple', '-p', 'lockstep_timeout:=0.1',
                     '-p', 'publish_clock:=false', '-p', f'rig_file:={path}')
    infos: dict[str, CameraInfo] = {}
    frames: dict[str, str] = {}
    subs = []
    for c in ('left', 'center', 'right'):
        subs.append(ros_node.create_subscription(
            CameraInfo, f'/simrig/{c}/camera_info', lambda m, c=c: infos.setdefault(c, m),
            SENSOR_QOS))
        subs.append(ros_node.create_subscription(
            Image, f'/simrig/{c}/image_raw',
            lambda m, c=c: frames.setdefault(c, m.header.frame_id), SENSOR_QOS))
    assert spin_until(ros_node, lambda: len(infos) == 3 and len(frames) == 3, 90), sim.output()
    for c, frame in (('left', 'l'), ('center', 'c'), ('right', 'r')):
        info = infos[c]
        assert (info.width, info.height) == (160, 128)
        assert list(info.k) == pytest.approx([FX70, 0.0, 79.5, 0.0, FX70, 63.5, 0.0, 0.0, 1.0])
        assert list(info.p) == pytest.approx([FX70, 0.0, 79.5, 0.0, 0.0, FX70, 63.5, 0.0,
                                              0.0, 0.0, 1.0, 0.0])
        assert info.header.frame_id == frames[c] == frame
    assert FX70 == pytest.approx(114.252, abs=1e-3)
    assert sim.alive()
    bad = tmp_path / 'k.yaml'
    bad.write_text(RIG_70.replace('yaw_deg: 0.0, hfov_deg: 70.0', 'yaw_deg: 0.0, camera_matrix: '
                                  '{width: 640, height: 480, K: [400, 0, 330, 0, 400, 250, 0, '
                                  '0, 1]}'))
    refused = start_node('sim_vehicle', '--ros-args', '-r', '__ns:=/simrig_bad',
                         '-p', f'rig_file:={bad}')
    assert refused.proc.wait(90) == 2, refused.output()
    assert 'rig_file' in refused.output() and 'renders ideal pinholes only' in refused.output()
    assert 'Traceback' not in refused.output()
