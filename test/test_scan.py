"""multicam_drive.core.scan (bottom pixels -> ranges) and multicam_drive.msg_bridges.scan
(LaserScan layout)."""
from __future__ import annotations

import math

import numpy as np
import pytest
from sensor_msgs.msg import LaserScan

from multicam_drive.core.camera import MOUNT_HEIGHT_M, PinholeCamera, rig
from multicam_drive.core.scan import ScanGeometry, column_ranges
from multicam_drive.msg_bridges import BridgeError
from multicam_drive.msg_bridges.results import make_header
from multicam_drive.msg_bridges.scan import msg_to_scan, scan_to_msg

W, H = 160, 128
FX = (W / 2) / math.tan(math.radians(30.0))          # 138.564 px
CY = (H - 1) / 2                                       # 63.5
PITCH = math.atan((CY - H / 4) / FX)                   # horizon on row 32


def hand_row(distance: float) -> float:
    """Row whose optical-axis ray meets flat ground ``distance`` ahead, by hand."""
    return CY + FX * math.tan(math.atan2(MOUNT_HEIGHT_M, distance) - PITCH)


def test_hand_computed_box_two_metres_ahead():
    # a box face 2 m ahead, square to the optical axis: on flat ground its foot is the
    # image row hand_row(2) = 66.47 in every column (a line parallel to the image x axis)
    row = hand_row(2.0)
    assert row == pytest.approx(66.472, abs=1e-3)
    scan = ScanGeometry(rig()['center']).scan(np.full(W, row))
    k = int(np.argmin(np.abs(scan.angles)))
    assert abs(scan.angles[k]) < scan.angle_increment
    assert scan.ranges[k] == pytest.approx(2.0, abs=0.01)
    # every ray of a flat face at x = 2 m: range = 2 / cos(angle)
    np.testing.assert_allclose(scan.ranges * np.cos(scan.angles), 2.0, atol=0.01)


@pytest.mark.parametrize('name', ['left', 'right'])
def test_side_camera_wall_in_vehicle_frame(name):
    cam = rig()[name]
    yaw = math.radians(cam.yaw_deg)
    scan = ScanGeometry(cam).scan(np.full(W, hand_row(3.0)))
    assert scan.angle_min == pytest.approx(yaw - math.atan(((W - 1) / 2) / FX))
    assert scan.angle_max == pytest.approx(yaw + math.atan(((W - 1) / 2) / FX))
    np.testing.assert_allclose(scan.ranges * np.cos(scan.angles - yaw), 3.0, atol=0.01)


def test_nearest_ground_is_range_min():
    # bottom row on the axis: 0.5 m / tan(pitch + atan(63.5 / fx)) = 0.6533 m
    near = MOUNT_HEIGHT_M / math.tan(PITCH + math.atan((H - 1 - CY) / FX))
    geom = ScanGeometry(rig()['center'])
    assert near == pytest.approx(0.6533, abs=1e-4)
    assert geom.range_min == pytest.approx(0.65)
    scan = geom.scan(np.full(W, H - 1.0))
    assert scan.ranges.min() == pytest.approx(near, abs=1e-4)
    assert np.all(scan.ranges >= geom.range_min)


def test_column_ranges_equal_camera_geometry_for_known_rows():
    cam = rig()['center']
    rows = np.random.default_rng(3).uniform(40, H - 1, W)
    az, rng = column_ranges(cam, rows)
    u = np.arange(W)
    np.testing.assert_allclose(rng, cam.ground_ranges(u, rows), rtol=1e-12)
    p = cam.ground_points(u, rows)
    np.testing.assert_allclose(az, np.arctan2(p[:, 1], p[:, 0]), rtol=1e-12)
    az_flat, _ = column_ranges(cam, np.full(W, 80.0))
    assert np.all(np.diff(az_flat) < 0)   # u to the right = decreasing (REP-103) azimuth


def test_resampled_ranges_match_ground_points_at_grid_angles():
    # a slanted wall: rows vary across the image; each grid ray must hit the ground polyline
    # of the columns' ground points, so range * (cos, sin) lies on that polyline
    cam = rig()['right']
    rows = np.linspace(50, 110, W)
    scan = ScanGeometry(cam).scan(rows)
    p = cam.ground_points(np.arange(W), rows)[::-1]
    az = np.arctan2(p[:, 1], p[:, 0])
    inside = (scan.angles > az[0]) & (scan.angles < az[-1])
    assert inside.sum() > W - 6
    x = scan.ranges[inside] * np.cos(scan.angles[inside])
    # x of the polyline at those azimuths, interpolated between the column points
    xs = np.interp(scan.angles[inside], az, p[:, 0])
    np.testing.assert_allclose(x, xs, atol=0.01)


def test_free_columns_are_inf_and_uniform_grid():
    geom = ScanGeometry(rig()['center'], range_max=20.0)
    rows = np.full(W, 90.0)
    rows[:40] = H / 4          # free to the horizon (top-quarter line)
    rows[40:50] = 20.0         # above the horizon: free too
    rows[50:60] = 33.0         # 1 px below the horizon: ~70 m, beyond range_max
    scan = geom.scan(rows)
    assert len(scan.ranges) == W and scan.ranges.dtype == np.float32
    assert np.all(np.diff(scan.angles) > 0)
    assert scan.angle_increment == pytest.approx((scan.angle_max - scan.angle_min) / (W - 1))
    # rays left of column 60's ground point (higher angle) see nothing, the others the
    # obstacle at row 90
    az, rng = column_ranges(rig()['center'], rows)
    assert np.all(np.isposinf(rng[:50])) and np.all(rng[50:60] > 70.0)
    assert np.all(rng[60:] < 20.0)
    left = scan.angles > az[60] + 1e-9
    assert left.sum() > 50 and np.all(np.isposinf(scan.ranges[left]))
    assert np.all(np.isfinite(scan.ranges[~left]))
    np.testing.assert_allclose(scan.ranges[~left].min(), rng[60:].min(), rtol=1e-4)
    assert np.all(scan.ranges[np.isfinite(scan.ranges)] <= 20.0)


def test_confidence_goes_to_intensities():
    geom = ScanGeometry(rig()['center'])
    scan = geom.scan(np.full(W, 80.0), np.linspace(0.0, 1.0, W))
    assert scan.intensities.shape == (W,)
    # column 0 (conf 0) is the leftmost = last ray; the grid spans the same angles
    assert scan.intensities[-1] == pytest.approx(0.0, abs=0.05)
    assert scan.intensities[0] == pytest.approx(1.0, abs=0.05)
    assert np.all(np.diff(scan.intensities) <= 1e-6)


def test_wrong_width_and_bad_range_max_raise():
    geom = ScanGeometry(PinholeCamera())
    with pytest.raises(ValueError, match='160 columns'):
        geom.scan(np.zeros(10))
    with pytest.raises(ValueError, match='range_max'):
        ScanGeometry(PinholeCamera(), range_max=0.0)


def test_laserscan_round_trip_keeps_inf_and_header():
    geom = ScanGeometry(rig()['left'])
    rows = np.full(W, 70.0)
    rows[:30] = 32.0
    scan = geom.scan(rows, np.full(W, 0.5))
    msg = scan_to_msg(scan, make_header(5_000_000_123, 'base_link'), scan_time=0.05)
    assert msg.header.frame_id == 'base_link' and msg.header.stamp.nanosec == 123
    assert msg.time_increment == 0.0 and msg.scan_time == pytest.approx(0.05)
    assert len(msg.ranges) == len(msg.intensities) == W
    stamp, back = msg_to_scan(msg)
    assert stamp.ns == 5_000_000_123
    np.testing.assert_array_equal(back.ranges, scan.ranges)
    assert np.isposinf(back.ranges).sum() == np.isposinf(scan.ranges).sum() > 20
    assert back.angle_min == pytest.approx(scan.angle_min, abs=1e-6)


def test_msg_to_scan_rejects_bad_layouts():
    good = scan_to_msg(ScanGeometry(PinholeCamera()).scan(np.full(W, 80.0)), make_header(1))
    cases = [('ranges', [float('nan')] * 5, 'nan', 'ranges'),
             ('angle_increment', 0.0, 'range', 'angle_increment'),
             ('range_max', -1.0, 'range', 'range_max'),
             ('intensities', [1.0, 2.0], 'shape', 'intensities')]
    for field, value, kind, word in cases:
        msg = LaserScan()
        for f in ('header', 'angle_min', 'angle_max', 'angle_increment', 'range_min',
                  'range_max', 'ranges', 'intensities'):
            setattr(msg, f, getattr(good, f))
        setattr(msg, field, value)
        with pytest.raises(BridgeError, match=word) as err:
            msg_to_scan(msg)
        assert err.value.kind == kind


def test_near_obstacle_at_the_image_edge_wins_over_the_background():
    # near the image edges a low (near) row has a wider azimuth than a high (far) row of
    # the same column, so the outline folds back: the far wall right of the near obstacle
    # covers some of the same angles; each ray must take the nearest return
    cam = rig()['center']
    rows = np.full(W, 120.0)
    rows[148:] = 50.0
    scan = ScanGeometry(cam).scan(rows)
    az, rng = column_ranges(cam, rows)
    assert az[148] > az[147]                               # folded
    both = (scan.angles < az[148]) & (scan.angles > az[147])
    assert both.sum() >= 4
    assert np.all(scan.ranges[both] < 1.0) and rng[148:].min() > 4.0
    for u in range(120, 147):
        k = int(np.argmin(np.abs(scan.angles - az[u])))
        assert scan.ranges[k] == pytest.approx(rng[u], rel=0.01)
