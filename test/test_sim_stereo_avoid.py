"""The forward stereo pair, `dataset --stereo`, the avoid task and sim_vehicle's
trajectory_path (multicam_drive.sim, drive_nodes/sim_vehicle.py)."""
from __future__ import annotations

import json
import math
import os

os.environ.setdefault('MUJOCO_GL', 'egl')

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from multicam_drive.core.camera import STEREO_BASELINE_M, STEREO_NAMES, stereo_pair  # noqa: E402
from multicam_drive.sim import SimEnv  # noqa: E402
from multicam_drive.sim import world as W  # noqa: E402
from multicam_drive.sim.expert import Expert, StraightPolicy  # noqa: E402


def _best_shift(left: np.ndarray, right: np.ndarray, rows: slice, cols: np.ndarray,
                max_shift: int = 20) -> tuple[int, dict[int, float]]:
    """The horizontal shift d that best explains left(u) = right(u - d) in a window."""
    a = left.astype(np.float64)[rows][:, cols]
    err = {d: float(np.abs(a - right.astype(np.float64)[rows][:, cols - d]).mean())
           for d in range(-max_shift, max_shift + 1)}
    return min(err, key=err.get), err


def test_stereo_pair_sees_a_near_obstacle_with_positive_disparity():
    """A box 1.0 m ahead of the robot's front: it sits fx * B / Z px further right in
    stereo_left than in stereo_right (Z = camera to its near face), as a pinhole pair at
    +-0.055 m predicts; the wrong sign or no shift explains the images much worse."""
    with SimEnv(0, 'simple', task='avoid', obstacle_kind='box', obstacle_distance=1.0,
                stereo=True, randomize=False) as env:
        obs = env.reset()
        ob = env.course.obstacle
        info_l, info_r = env.camera_info('stereo_left'), env.camera_info('stereo_right')
    im = obs.images
    assert set(im) == {'left', 'center', 'right', *STEREO_NAMES}
    for n in STEREO_NAMES:
        assert im[n].shape == (128, 160, 3) and im[n].dtype == np.uint8
    assert np.abs(im['stereo_left'].astype(int) - im['stereo_right']).mean() > 2.0
    cam = stereo_pair()['stereo_left']
    z = env.course.near_s - env.course.start_s       # camera (robot centre) to the near face
    expect = cam.fx * STEREO_BASELINE_M / z
    assert 9.0 < expect < 14.0
    half = ob.half[1]                                # box along the lane: lateral half width
    cols = np.arange(int(cam.cx - cam.fx * half / z) - 8, int(cam.cx + cam.fx * half / z) + 9)
    rows = slice(cam.height // 4 + 4, int(cam.row_of_ground_distance(z)))
    d, err = _best_shift(im['stereo_left'], im['stereo_right'], rows, cols)
    assert abs(d - expect) <= 2.5, (d, expect)
    assert err[d] < 0.5 * err[0] and err[d] < 0.5 * err[-d], err
    # camera_info: same intrinsics as the center camera, ROS stereo Tx on the right one
    assert info_l['k'] == info_r['k'] == env.camera_info('center')['k']
    assert info_l['p'][3] == 0.0
    assert info_r['p'][3] == pytest.approx(-cam.fx * 0.11)
    assert info_l['offset_xy'] == [0.0, 0.055] and info_r['offset_xy'] == [0.0, -0.055]


def test_stereo_off_renders_three_cameras_and_on_changes_none_of_them():
    """Off: no stereo images and a three-camera renderer. On: the three cameras' images (with
    randomised gain and sensor noise) and the labels are exactly those of the env without it."""
    with SimEnv(4, 'complex') as off, SimEnv(4, 'complex', stereo=True) as on:
        assert off.renderer.n == 3 and on.renderer.n == 5
        for k in range(3):
            a = off.reset() if k == 0 else off.step(0.8, 0.3)
            b = on.reset() if k == 0 else on.step(0.8, 0.3)
            assert set(a.images) == {'left', 'center', 'right'}
            for c in a.images:
                assert np.array_equal(a.images[c], b.images[c]), (k, c)
            assert np.array_equal(a.bottom, b.bottom) and a.steering == b.steering


def test_dataset_stereo_writes_the_stereo_key(tmp_path, capsys):
    from multicam_drive.sim.dataset import load_shard, read_meta
    from multicam_drive.tools.cli import main

    out = tmp_path / 'd'
    assert main(['dataset', '--out', str(out), '--frames', '3', '--seed', '2', '--scenario',
                 'simple', '--workers', '1', '--every', '2', '--width', '64', '--height', '48',
                 '--stereo', '--json']) == 0
    capsys.readouterr()
    meta = read_meta(out)
    assert meta['stereo'] is True and meta['stereo_baseline_m'] == 0.11
    z = load_shard(out / meta['shards'][0]['file'])
    st = z['stereo']
    assert st.shape == (3, 2, 48, 64, 3) and st.dtype == np.uint8
    assert z['images'].shape == (3, 3, 48, 64, 3)
    assert np.abs(st[:, 0].astype(int) - st[:, 1]).mean() > 1.0     # a real pair, not copies
    assert st.std() > 10                                             # rendered, not zeros
    # without --stereo: no key, meta says so
    plain = tmp_path / 'p'
    assert main(['dataset', '--out', str(plain), '--frames', '1', '--seed', '2', '--scenario',
                 'simple', '--workers', '1', '--width', '64', '--height', '48']) == 0
    meta = read_meta(plain)
    assert meta['stereo'] is False and 'stereo' not in load_shard(plain / meta['shards'][0]['file'])


def _drive(env, policy) -> dict:
    obs = env.reset()
    while not obs.done:
        obs = env.step(*policy.act(env), 0.05)
    return env.metrics()


@pytest.mark.parametrize('distance', [1.0, 2.0])
@pytest.mark.parametrize('kind', W.AVOID_KINDS)
def test_expert_avoids_and_straight_collides(kind, distance):
    env = SimEnv(3, 'simple', task='avoid', obstacle_kind=kind, obstacle_distance=distance,
                 render=False)
    try:
        m = _drive(env, Expert())
        assert m['avoided'] is True and m['collisions'] == {} and m['interventions'] == 0, m
        assert m['obstacle_kind'] == kind and m['obstacle_distance_m'] == distance
        assert m['min_clearance_m'] > 0.05, m
        # it ended because it passed: 2 m past the obstacle's far side, well before 15 s
        assert float(env.route.s[env._prog]) >= env.course.pass_s
        assert m['driving_time_s'] < 12.0, m
        m = _drive(env, StraightPolicy())
        cls = 'pedestrian' if kind == 'pedestrian' else 'static'
        assert m['avoided'] is False and m['collisions'] == {cls: 1}, m
        # it hit the obstacle: about `distance` m of driving from the start
        assert distance - 0.05 < m['driving_length_m'] < distance + 0.3, m
    finally:
        env.close()


def test_avoid_course_geometry_and_determinism():
    """One obstacle on the lane centre, its near side exactly `distance` ahead of the robot's
    front, nothing else within 4 m (no cars, no pedestrians); the seed fixes the course."""
    base = W.make_world(7, 'complex')
    world, c = W.avoid_course(base, 'parked_car', 1.3)
    again, c2 = W.avoid_course(W.make_world(7, 'complex'), 'parked_car', 1.3)
    assert (c.obstacle.x, c.obstacle.y, c.obstacle.yaw) == (c2.obstacle.x, c2.obstacle.y,
                                                           c2.obstacle.yaw)
    _, c3 = W.avoid_course(base, 'cone', 2.0)
    assert c3.nodes == c.nodes                    # same stretch for every kind and distance
    assert world.cars == [] and world.pedestrians == [] and len(base.cars) > 0
    assert world.obstacles[-1] is c.obstacle and len(base.obstacles) > 0
    path = W.lane_path(world, c.nodes)
    assert (path.edge_of == 0).all() and np.allclose(path.curvature, 0.0)   # straight
    p0, hd = path.pts[0], float(path.heading[0])
    f, left = np.array([math.cos(hd), math.sin(hd)]), np.array([-math.sin(hd), math.cos(hd)])
    corners = W.obstacle_corners(c.obstacle) - p0
    along, lat = corners @ f, corners @ left
    assert abs(lat.mean()) < 0.03                                        # on the lane centre
    assert (along.min() - (c.start_s + W.EGO_HALF_L)) == pytest.approx(1.3, abs=0.06)
    span = path.pts[:path.index_at(c.pass_s) + 1]
    for o in world.obstacles[:-1]:
        assert np.linalg.norm(span - [o.x, o.y], axis=1).min() - max(o.half) > 4.0
    with pytest.raises(ValueError):
        W.avoid_course(base, 'chair', 1.5)
    with pytest.raises(ValueError):
        W.avoid_course(base, 'box', 2.5)


def test_avoid_ends_after_15_s_when_standing_still():
    """A robot that stops before the obstacle is no intervention: the episode runs to 15 s."""
    env = SimEnv(1, 'simple', task='avoid', obstacle_kind='cone', render=False)
    obs = env.reset()
    n = 0
    while not obs.done:
        obs = env.step(0.0, 0.0, 0.05)
        n += 1
    m = env.metrics()
    assert n == 300 and m['driving_time_s'] == pytest.approx(15.0), m
    assert m['avoided'] is False and m['interventions'] == 0 and m['route_completion'] is None


@pytest.fixture
def ros_node_62(monkeypatch, request):
    """The probe node and every node process of this test on a domain of their own."""
    from conftest import claim_domain

    monkeypatch.setenv('ROS_DOMAIN_ID', str(claim_domain()))
    return request.getfixturevalue('ros_node')


@pytest.mark.timeout(180)
def test_sim_vehicle_stereo_avoid_and_trajectory_over_dds(ros_node_62, start_node, tmp_path):
    """sim_vehicle task:=avoid stereo:=true wait_subscribers:=1: it holds its first frame until
    the stereo topics are matched too; driven straight over DDS it hits the cone, and the
    episode's trajectory (every step) is one JSON line in trajectory_path."""
    from conftest import spin_until
    from geometry_msgs.msg import Twist
    from nav_msgs.msg import Odometry
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import CameraInfo, Image

    from multicam_drive.drive_nodes.qos import COMMAND_QOS, SENSOR_QOS

    node = ros_node_62
    traj, metrics = tmp_path / 'traj.jsonl', tmp_path / 'metrics.jsonl'
    sim = start_node('sim_vehicle', '--ros-args', '-p', 'scenario:=simple', '-p', 'seed:=3',
                     '-p', 'task:=avoid', '-p', 'obstacle_kind:=cone',
                     '-p', 'obstacle_distance:=1.5', '-p', 'stereo:=true',
                     '-p', 'wait_subscribers:=1', '-p', 'lockstep_timeout:=2.0',
                     '-p', f'trajectory_path:={traj}', '-p', f'metrics_path:={metrics}')
    cmd = node.create_publisher(Twist, '/cmd_vel', COMMAND_QOS)
    stamps: list[int] = []

    def on_image(msg):
        stamps.append(msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec)
        t = Twist()
        t.linear.x = 0.8
        cmd.publish(t)

    keep = [node.create_subscription(Image, f'/{c}/image_raw', lambda m: None, SENSOR_QOS)
            for c in ('left', 'right')]
    keep += [node.create_subscription(Image, '/center/image_raw', on_image, SENSOR_QOS),
             node.create_subscription(Odometry, '/odom', lambda m: None, 10),
             node.create_subscription(Clock, '/clock', lambda m: None, 10)]
    stereo_left: list = []
    keep.append(node.create_subscription(Image, '/stereo/left/image_raw', stereo_left.append,
                                         SENSOR_QOS))
    assert spin_until(node, lambda: node.count_publishers('/stereo/right/image_raw') > 0, 90), \
        sim.output()
    spin_until(node, lambda: False, 1.5)
    assert stamps == [] and sim.alive(), sim.output()          # stereo/right is unmatched
    assert 'stereo/right/image_raw=0' in sim.output(), sim.output()
    infos: list = []
    keep += [node.create_subscription(Image, '/stereo/right/image_raw', lambda m: None,
                                      SENSOR_QOS),
             node.create_subscription(CameraInfo, '/stereo/right/camera_info', infos.append,
                                      SENSOR_QOS)]
    assert spin_until(node, lambda: sim.proc.poll() is not None, 120), sim.output()
    assert sim.proc.returncode == 0, sim.output()
    assert stamps and stamps[0] == 0, stamps
    im = stereo_left[0]
    assert (im.width, im.height, im.encoding) == (160, 128, 'rgb8')
    assert infos and infos[0].p[3] == pytest.approx(-infos[0].k[0] * 0.11)
    m = json.loads(metrics.read_text().splitlines()[-1])
    assert m['task'] == 'avoid' and m['obstacle_kind'] == 'cone' and m['avoided'] is False, m
    assert m['collisions'] == {'static': 1}, m
    # straight on at 0.8 m/s, never steering: the failure is "seen late"
    assert m['avoid_failure'] == 'seen_late' and m['avoid_swerve_gap_m'] is None, m
    lines = traj.read_text().splitlines()
    assert len(lines) == 1
    tr = json.loads(lines[0])
    assert tr['episode'] == 0 and \
        set(tr) == {'episode', 't', 'x', 'y', 'yaw', 'lat', 'wl', 'blk', 'cmd'}
    n = len(tr['t'])
    assert all(len(tr[k]) == n for k in ('x', 'y', 'yaw', 'lat', 'wl', 'blk', 'cmd'))
    # on the lane centre all the way: never in the wrong lane, so no blocker is looked up
    assert max(map(abs, tr['lat'])) < 0.01 and set(tr['wl']) == {0}
    assert set(tr['blk']) == {None}
    assert tr['t'][0] == 0.0 and np.allclose(np.diff(tr['t']), 0.05, atol=1e-4)
    assert tr['t'][-1] == pytest.approx(m['driving_time_s'], abs=1e-3)
    xy = np.stack([tr['x'], tr['y']], 1)
    step = np.linalg.norm(np.diff(xy, axis=0), axis=1)
    assert step.sum() == pytest.approx(m['driving_length_m'], rel=0.02)
    assert 1.4 < np.linalg.norm(xy[-1] - xy[0]) < 1.9         # straight into the cone
    assert np.ptp(tr['yaw']) < 1e-3


def test_expert_check_cli_runs_the_avoid_task(capsys):
    from multicam_drive.tools.cli import main

    for policy, avoided in (('expert', 2), ('straight', 0)):
        assert main(['sim', 'expert-check', '--seeds', '2', '--seed0', '5', '--task', 'avoid',
                     '--obstacle-kind', 'barricade', '--obstacle-distance', '1.0',
                     '--policy', policy, '--json']) == 0
        rep = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
        mean = rep['scenarios']['simple']['mean']
        assert mean['avoided'] == avoided and mean['episodes'] == 2, rep
        assert all(r['obstacle_kind'] == 'barricade' for r in
                   rep['scenarios']['simple']['episodes'])
