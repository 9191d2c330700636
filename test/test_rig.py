"""The rig from calibration (multicam_drive.core.rig, msg_bridges.camera_info): another FOV,
yaws and mount height move the scan angles, the ranges and the indicators' bearings to
hand-computed values; the shipped rig file is the simulated rig exactly."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from geometry_msgs.msg import TransformStamped
from sensor_msgs.msg import CameraInfo, RegionOfInterest

from multicam_drive.core.camera import Intrinsics, PinholeCamera, rig
from multicam_drive.core.indicators import compute_indicators
from multicam_drive.core.rig import (
    Extrinsics,
    Rig,
    RigError,
    extrinsics_from_transform,
    load_rig,
)
from multicam_drive.core.scan import ScanGeometry
from multicam_drive.core.sources import crop_box
from multicam_drive.msg_bridges import BridgeError
from multicam_drive.msg_bridges.camera_info import (
    camera_info_to_intrinsics,
    extrinsics_to_transform,
    has_distortion,
    intrinsics_to_camera_info,
    scale_camera_info,
    transform_to_extrinsics,
)
from multicam_drive.msg_bridges.results import make_header

ROOT = Path(__file__).resolve().parents[1]
W, H = 160, 128
# the test rig: 70 deg HFOV, side cameras at +-55 deg, 0.30 m high
FX70 = 80.0 / math.tan(math.radians(35.0))             # 114.2518 px
CX, CY = 79.5, 63.5
PITCH70 = math.atan((CY - H / 4) / FX70)               # horizon on row 32: 15.414 deg
HALF70 = math.atan(CX / FX70)                          # 34.8314 deg
HEIGHT = 0.30

RIG_70 = """\
base_frame: base_link
cameras:
  left:   {frame_id: left_optical, position_m: [0.0, 0.0, 0.30], yaw_deg: 55.0, hfov_deg: 70.0}
  center: {frame_id: center_optical, position_m: [0.0, 0.0, 0.30], yaw_deg: 0.0, hfov_deg: 70.0}
  right:  {frame_id: right_optical, position_m: [0.0, 0.0, 0.30], yaw_deg: -55.0,
           hfov_deg: 70.0}
"""


def write(tmp_path, text: str, name: str = 'rig.yaml') -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


@pytest.fixture
def rig70(tmp_path) -> Rig:
    return load_rig(write(tmp_path, RIG_70))


def hand_row(distance: float, pitch: float = PITCH70) -> float:
    """Row of the ground line ``distance`` ahead (0.30 m camera, fx = fy = FX70), by hand."""
    return CY + FX70 * math.tan(math.atan2(HEIGHT, distance) - pitch)


def test_shipped_rig_file_is_the_simulated_rig_exactly():
    r = load_rig(ROOT / 'config' / 'rig_sim.yaml')
    assert r.is_default and r.base_frame == 'base_link'
    assert r.models(W, H) == rig(W, H)                   # field by field, so the same floats
    assert Rig.default().models(320, 256) == rig(320, 256)
    assert {n: s.frame_id for n, s in r.cameras} == {
        'left': 'left_camera', 'center': 'center_camera', 'right': 'right_camera'}


def test_scan_angles_follow_fov_and_yaw(rig70):
    assert math.degrees(HALF70) == pytest.approx(34.8314, abs=1e-4)
    for name, yaw_deg in (('left', 55.0), ('center', 0.0), ('right', -55.0)):
        geom = ScanGeometry(rig70.camera(name, W, H))
        yaw = math.radians(yaw_deg)
        assert geom.angle_min == pytest.approx(yaw - HALF70, abs=1e-12)
        assert geom.angle_max == pytest.approx(yaw + HALF70, abs=1e-12)
        assert geom.angle_increment == pytest.approx(2 * HALF70 / (W - 1), abs=1e-12)
        # the default rig's span is +-27.35 deg: 70 deg is really wider
        assert geom.angle_max - geom.angle_min > math.radians(69.0)


@pytest.mark.parametrize('name,yaw_deg', [('center', 0.0), ('left', 55.0), ('right', -55.0)])
def test_wall_ranges_under_the_new_height(rig70, name, yaw_deg):
    # a wall 2 m ahead of the camera, square to its axis: its foot is row 49.708 in every
    # column (0.30 m high, pitch 15.41 deg); every ray's range is 2 / cos(angle - yaw)
    row = hand_row(2.0)
    assert row == pytest.approx(49.708, abs=1e-3)
    scan = ScanGeometry(rig70.camera(name, W, H)).scan(np.full(W, row))
    yaw = math.radians(yaw_deg)
    np.testing.assert_allclose(scan.ranges, 2.0 / np.cos(scan.angles - yaw), rtol=2e-3)
    # the same rows on the simulated rig (0.5 m, 60 deg, pitch 12.81 deg) read 4.00 m ahead
    fx60 = 80.0 / math.tan(math.radians(30.0))
    sim_near = 0.5 / math.tan(math.atan((CY - H / 4) / fx60) + math.atan((row - CY) / fx60))
    assert sim_near == pytest.approx(4.001, abs=1e-3)
    sim = ScanGeometry(rig(W, H)['center']).scan(np.full(W, row))
    assert sim.ranges * np.cos(sim.angles) == pytest.approx(np.full(W, sim_near), rel=2e-3)


def test_nearest_ground_under_the_new_height(rig70):
    near = HEIGHT / math.tan(PITCH70 + math.atan((H - 1 - CY) / FX70))
    assert near == pytest.approx(0.3055, abs=1e-4)
    geom = ScanGeometry(rig70.camera('center', W, H))
    assert geom.range_min == pytest.approx(0.30)
    assert geom.scan(np.full(W, H - 1.0)).ranges.min() == pytest.approx(near, abs=1e-4)


def test_given_pitch_moves_the_horizon(tmp_path):
    text = RIG_70.replace('yaw_deg: 0.0, hfov_deg: 70.0', 'yaw_deg: 0.0, hfov_deg: 70.0, '
                          'pitch_deg: 10.0')
    cam = load_rig(write(tmp_path, text)).camera('center', W, H)
    assert cam.horizon_row == pytest.approx(CY - FX70 * math.tan(math.radians(10.0)))
    assert cam.horizon_row == pytest.approx(43.354, abs=1e-3)
    geom = ScanGeometry(cam)
    assert np.isinf(geom.scan(np.full(W, 43.0)).ranges).all()      # above the horizon: free
    row = hand_row(2.0, math.radians(10.0))
    assert row == pytest.approx(60.570, abs=1e-3)
    scan = geom.scan(np.full(W, row))
    np.testing.assert_allclose(scan.ranges, 2.0 / np.cos(scan.angles), rtol=2e-3)


def window_rows(start: int) -> np.ndarray:
    """Blocked at the bumper except 40 columns free to the horizon from ``start``."""
    rows = np.full(W, H - 1.0, np.float32)
    rows[start:start + W // 4] = H / 4
    return rows


def test_w3_bearings_follow_the_rig(rig70):
    center = np.full(W, H / 4, np.float32)
    left, right = window_rows(0), window_rows(W - W // 4)
    ind = compute_indicators(center, left, right, H, cameras=rig70.models(W, H))
    # W3_l is columns [0, 40) of the left camera: centre column 19.5
    want_l = math.radians(55.0) + math.atan((CX - 19.5) / FX70)
    want_r = math.radians(-55.0) + math.atan((CX - 139.5) / FX70)
    assert math.degrees(want_l) == pytest.approx(82.7065, abs=1e-4)
    assert ind.theta_l == pytest.approx(want_l, abs=1e-12)
    assert ind.theta_r == pytest.approx(want_r, abs=1e-12)
    assert ind.mean_W3_l == pytest.approx(1.0) and ind.mean_W3_r == pytest.approx(1.0)
    # the simulated rig puts the same window at 60 + atan(60 / 138.56) = 83.41 deg
    sim = compute_indicators(center, left, right, H)
    assert math.degrees(sim.theta_l) == pytest.approx(
        60.0 + math.degrees(math.atan(60.0 / 138.5641)), abs=1e-3)
    # center-only: the window slides over the center camera's left half
    only = compute_indicators(window_rows(0), None, None, H, cameras=rig70.models(W, H))
    assert only.theta_l == pytest.approx(math.atan((CX - 19.5) / FX70), abs=1e-12)


def test_calibrated_k_scaled_to_the_model_input(tmp_path):
    text = RIG_70.replace(
        'yaw_deg: 0.0, hfov_deg: 70.0',
        'yaw_deg: 0.0, camera_matrix: {width: 640, height: 480, '
        'K: [400.0, 0.0, 330.0, 0.0, 400.0, 250.0, 0.0, 0.0, 1.0]}')
    cam = load_rig(write(tmp_path, text)).camera('center', W, H)
    # x: 640 -> 160 (s = 1/4), y: 480 -> 128 (s = 4/15); pixel centres: (c + 0.5) s - 0.5
    assert (cam.fx, cam.fy) == pytest.approx((100.0, 400.0 * 128 / 480))
    assert (cam.cx, cam.cy) == pytest.approx((82.125, 250.5 * 128 / 480 - 0.5))
    geom = ScanGeometry(cam)
    assert math.degrees(geom.angle_max) == pytest.approx(39.3946, abs=1e-4)   # column 0
    assert math.degrees(geom.angle_min) == pytest.approx(-37.5513, abs=1e-4)  # column 159


def test_intrinsics_scaling_keeps_a_centred_principal_point_centred():
    k = Intrinsics.ideal(640, 512, 60.0)
    s = k.scaled(W, H)
    assert (s.cx, s.cy) == ((W - 1) / 2, (H - 1) / 2)
    assert s.hfov_deg == pytest.approx(60.0)
    assert PinholeCamera(W, H, intrinsics=s).fx == pytest.approx(rig()['center'].fx)
    c = k.cropped(40, 0, 560, 512)
    assert (c.width, c.cx) == (560, 319.5 - 40)
    with pytest.raises(ValueError, match='scale them first'):
        PinholeCamera(W, H, intrinsics=k)


@pytest.mark.parametrize('text,match', [
    ('cameras: {left: {}}', r'cameras lacks \[.center., .right.\]'),
    (RIG_70.replace('hfov_deg: 70.0}', 'hfov: 70.0}', 1), r"unknown key\(s\) \['hfov'\]"),
    (RIG_70.replace('[0.0, 0.0, 0.30], yaw_deg: 55.0', '[0.0, 0.0, -0.1], yaw_deg: 55.0'),
     r'mount height\) must be > 0 m'),
    (RIG_70.replace('yaw_deg: 55.0', 'yaw_deg: 255.0'), r'yaw_deg must lie in \[-180, 180\]'),
    (RIG_70.replace('yaw_deg: 0.0, hfov_deg: 70.0', 'yaw_deg: 0.0, hfov_deg: 70.0, '
                    'camera_matrix: {width: 1, height: 1, K: [1, 0, 0, 0, 1, 0, 0, 0, 1]}'),
     'not both'),
    (RIG_70.replace('yaw_deg: 0.0, hfov_deg: 70.0', 'yaw_deg: 0.0, camera_matrix: '
                    '{width: 640, height: 480, K: [400, 3, 330, 0, 400, 250, 0, 0, 1]}'),
     'not a pinhole matrix'),
    ('- just\n- a list\n', 'expected a mapping, got list'),
    ('cameras: [', 'not YAML'),
])
def test_bad_rig_files_are_refused_by_name(tmp_path, text, match):
    with pytest.raises(RigError, match=match):
        load_rig(write(tmp_path, text))


def test_missing_rig_file_is_refused():
    with pytest.raises(RigError, match='cannot read it'):
        load_rig('/nonexistent/rig.yaml')


def test_static_transforms_round_trip_through_extrinsics(rig70):
    for (parent, child, t, q), (name, spec) in zip(rig70.static_transforms(W, H),
                                                   rig70.cameras):
        assert parent == 'base_link' and child == spec.frame_id
        e = extrinsics_from_transform(t, q)
        assert e.yaw_deg == pytest.approx(spec.extrinsics.yaw_deg, abs=1e-9)
        assert e.pitch_deg == pytest.approx(math.degrees(PITCH70), abs=1e-9)
        assert e.height_m == pytest.approx(HEIGHT)
        msg = extrinsics_to_transform(parent, child, t, q, make_header(0))
        assert transform_to_extrinsics(msg) == e
        # the optical z axis (forward) in the base frame: yaw, then PITCH70 down
        r = spec.extrinsics.rotation(PITCH70)
        y = math.radians(spec.extrinsics.yaw_deg)
        np.testing.assert_allclose(r[:, 2], [math.cos(PITCH70) * math.cos(y),
                                             math.cos(PITCH70) * math.sin(y),
                                             -math.sin(PITCH70)], atol=1e-12)
        np.testing.assert_allclose(r[:, 0], [math.sin(y), -math.cos(y), 0.0], atol=1e-12)
        assert name in ('left', 'center', 'right')


def test_transform_with_roll_or_below_ground_is_refused():
    rolled = Extrinsics(yaw_deg=0.0).rotation(0.0) @ np.array(
        [[math.cos(0.1), -math.sin(0.1), 0], [math.sin(0.1), math.cos(0.1), 0], [0, 0, 1]])
    from multicam_drive.core.rig import _matrix_to_quaternion
    with pytest.raises(RigError, match='rolled 5.73 deg'):
        extrinsics_from_transform((0, 0, 0.5), _matrix_to_quaternion(rolled))
    msg = extrinsics_to_transform('base_link', 'cam', (0, 0, -0.2),
                                  Extrinsics().quaternion(0.1), make_header(0))
    with pytest.raises(BridgeError, match='mount height') as exc:
        transform_to_extrinsics(msg)
    assert exc.value.kind == 'transform'
    with pytest.raises(RigError, match='not a unit quaternion'):
        extrinsics_from_transform((0, 0, 0.5), (0, 0, 0, 0.2))
    assert isinstance(msg, TransformStamped)


def info_msg(w=640, h=480, k=(400.0, 0.0, 330.0, 0.0, 400.0, 250.0, 0.0, 0.0, 1.0),
             **kw) -> CameraInfo:
    m = CameraInfo(header=make_header(5, 'cam_optical'), width=w, height=h)
    m.k = list(k)
    m.p = [k[0], 0.0, k[2], -20.0, 0.0, k[4], k[5], 0.0, 0.0, 0.0, 1.0, 0.0]
    for key, v in kw.items():
        setattr(m, key, v)
    return m


def test_camera_info_to_intrinsics_with_roi_and_binning():
    assert camera_info_to_intrinsics(info_msg()) == Intrinsics(640, 480, 400.0, 400.0,
                                                               330.0, 250.0)
    roi = camera_info_to_intrinsics(info_msg(roi=RegionOfInterest(
        x_offset=100, y_offset=40, width=400, height=300)))
    assert roi == Intrinsics(400, 300, 400.0, 400.0, 230.0, 210.0)
    binned = camera_info_to_intrinsics(info_msg(binning_x=2, binning_y=2))
    assert binned == Intrinsics(320, 240, 200.0, 200.0, 164.75, 124.75)
    assert not has_distortion(info_msg())
    assert has_distortion(info_msg(d=[0.1, 0.0, 0.0, 0.0, 0.0]))


@pytest.mark.parametrize('msg,kind,match', [
    (info_msg(w=0, h=0, k=(0.0,) * 9), 'size', 'uncalibrated camera publishes zeros'),
    (info_msg(k=(400.0, 0.0, float('nan'), 0.0, 400.0, 250.0, 0.0, 0.0, 1.0)), 'nan',
     'must be finite'),
    (info_msg(k=(400.0, 2.0, 330.0, 0.0, 400.0, 250.0, 0.0, 0.0, 1.0)), 'camera_info',
     'not a pinhole matrix'),
    (info_msg(k=(-400.0, 0.0, 330.0, 0.0, 400.0, 250.0, 0.0, 0.0, 1.0)), 'camera_info',
     'fx and fy must be > 0'),
    (info_msg(w=320, h=240), 'camera_info', 'outside the 320 x 240 image'),
    (info_msg(roi=RegionOfInterest(x_offset=600, y_offset=0, width=100, height=10)),
     'camera_info', 'does not lie in'),
])
def test_bad_camera_info_is_refused_by_kind(msg, kind, match):
    with pytest.raises(BridgeError, match=match) as exc:
        camera_info_to_intrinsics(msg)
    assert exc.value.kind == kind


def test_scale_camera_info_matches_the_resized_image():
    out = scale_camera_info(info_msg(d=[0.1, 0.0, 0.0, 0.0, 0.0]), W, H)
    assert (out.width, out.height) == (W, H)
    assert out.header.frame_id == 'cam_optical' and out.header.stamp.nanosec == 5
    assert camera_info_to_intrinsics(out) == Intrinsics(640, 480, 400.0, 400.0, 330.0,
                                                        250.0).scaled(W, H)
    np.testing.assert_allclose(out.k, [100.0, 0, 82.125, 0, 400 * 128 / 480,
                                       250.5 * 128 / 480 - 0.5, 0, 0, 1])
    np.testing.assert_allclose(out.p, [100.0, 0, 82.125, -5.0, 0, 400 * 128 / 480,
                                       250.5 * 128 / 480 - 0.5, 0, 0, 0, 1, 0])
    assert list(out.d) == [0.1, 0.0, 0.0, 0.0, 0.0]
    # a centre crop 640x480 -> 600x480 (aspect 1.25) first: cx 330 -> 310
    assert crop_box(640, 480, W, H) == (20, 0, 600, 480)
    assert crop_box(640, 640, W, H) == (0, 64, 640, 512)
    assert crop_box(640, 512, W, H) == (0, 0, 640, 512)
    crop = scale_camera_info(info_msg(), W, H, crop=crop_box(640, 480, W, H))
    k = camera_info_to_intrinsics(crop)
    assert k.fx == pytest.approx(400.0 * W / 600) and k.cx == pytest.approx(310.5 * W / 600
                                                                               - 0.5)
    assert crop.p[2] == pytest.approx(k.cx) and crop.p[6] == pytest.approx(k.cy)
    with pytest.raises(BridgeError, match='does not lie in'):
        scale_camera_info(info_msg(), W, H, crop=(100, 0, 600, 480))


def test_rig_intrinsics_to_camera_info_round_trip():
    k = Intrinsics(W, H, 100.0, 106.0, 82.125, 66.3)
    msg = intrinsics_to_camera_info(k, make_header(1, 'x'))
    assert camera_info_to_intrinsics(msg) == k and not has_distortion(msg)
