"""The route crop from a nav_msgs/Path: core (multicam_drive.core.route_map) against the
simulator's own route_map, the Path bridge, the route_map_from_path node over DDS, and a
With Map episode driven from the simulator's plan instead of its crop."""
from __future__ import annotations

import math
import re

import numpy as np
import pytest
from conftest import NodeProcess, matched, publish_until, spin_until

from multicam_drive.core.route_map import (
    LOST_M,
    MAP_EGO_ROW,
    MAP_SIZE,
    PathRouteMap,
    RouteMapper,
    Skip,
    draw_route_map,
    planar_pose,
    transform_points,
)
from multicam_drive.msg_bridges import BridgeError
from multicam_drive.msg_bridges.path import (
    msg_to_odom_pose,
    msg_to_path,
    path_to_msg,
    transform_to_pose2d,
)
from multicam_drive.msg_bridges.results import make_header
from multicam_drive.msg_bridges.state import odometry_msg

NS = 1_000_000_000
pytestmark = pytest.mark.timeout(240)


def line(p0, p1, step=0.05) -> np.ndarray:
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    n = max(int(math.ceil(np.linalg.norm(p1 - p0) / step)), 1)
    return p0 + (p1 - p0) * (np.arange(n + 1) / n)[:, None]


# ------------------------------------------------------------------ core vs the simulator

def _agreement(gps_noise_m: float, steps: int = 700, every: int = 5) -> dict:
    """Drive the expert through seeds 0-3 (with_map, complex) and compare, every ``every``
    steps, the simulator's route_map with the crop of its route sent through a nav_msgs/Path
    (the bridge both ways) and drawn by RouteMapper around the same (GPS) pose, the window
    placed by the true position as the simulator places it."""
    from multicam_drive.models.runtime import CommandRuntime
    from multicam_drive.sim import SimEnv
    from multicam_drive.sim.expert import Expert

    runtime = CommandRuntime()          # the shipped models/weights/mapnet.onnx
    same_px, iou, same_cmd, routes = [], [], [], 0
    for seed in range(4):
        env = SimEnv(seed, 'complex', 'with_map', render=False, gps_noise_m=gps_noise_m)
        obs, expert, mapper, sent = env.reset(0), Expert(), RouteMapper(), None
        for step in range(steps):
            if env.route is not sent:
                sent = env.route
                _, pts = msg_to_path(path_to_msg(sent.pts, make_header(0, 'odom'),
                                                 sent.heading))
                mapper.set_route(pts)
                routes += 1
            if step % every == 0:
                sim, ours = obs.route_map, mapper.crop(env.gps_pose(), at=(env.x, env.y))
                same_px.append(float((sim == ours).mean()))
                union = int((sim | ours).sum())
                iou.append(int((sim & ours).sum()) / union if union else 1.0)
                same_cmd.append(int(np.argmax(runtime.infer(sim)[0]))
                                == int(np.argmax(runtime.infer(ours)[0])))
            obs = env.step(*expert.act(env), 0.05)
            if obs.done:
                break
    return {'poses': len(same_cmd), 'routes': routes,
            'pixels_equal_mean': float(np.mean(same_px)), 'pixels_equal_min': min(same_px),
            'iou_min': min(iou), 'command_agreement': float(np.mean(same_cmd))}


@pytest.mark.parametrize('gps_noise_m', [0.0, 1.0])
def test_crop_from_path_is_the_simulators_route_map(gps_noise_m):
    a = _agreement(gps_noise_m)
    print(f'gps_noise_m {gps_noise_m}: {a}')
    assert a['poses'] >= 4 * 130 and a['routes'] >= 4
    # the same drawing of the same points: pixel for pixel
    assert a['pixels_equal_min'] == 1.0 and a['iou_min'] == 1.0
    assert a['command_agreement'] == 1.0


def test_crop_after_a_missed_junctions_replan():
    """The expert is sent down another exit at the route's first junction: the simulator
    counts the miss and re-plans from there, and the crop drawn from the new route (a
    fresh RouteMapper search) is still the simulator's, pixel for pixel."""
    from multicam_drive.sim import SimEnv
    from multicam_drive.sim import world as W
    from multicam_drive.sim.expert import Expert

    for seed in range(3):
        env = SimEnv(seed, 'complex', 'with_map', render=False, gps_noise_m=1.0)
        obs, expert, mapper, sent, routes, crops = env.reset(0), Expert(), RouteMapper(), \
            None, 0, 0
        junction, planned, _ = env._passages[0]
        seq = env.route.nodes
        k = seq.index(junction)
        other = next(n for n in env.world.adj[junction] if n not in (planned, seq[k - 1]))
        expert._route_id, expert._pts = id(env.route), W.lane_path(
            env.world, seq[:k + 1] + [other]).pts
        for step in range(900):
            if env.route is not sent:
                sent, routes = env.route, routes + 1
                mapper.set_route(sent.pts)
            if step % 3 == 0:
                ours = mapper.crop(env.gps_pose(), at=(env.x, env.y))
                assert np.array_equal(obs.route_map, ours), (seed, step)
                crops += 1
            obs = env.step(*expert.act(env), 0.05)
            if obs.done:
                break
        assert env.metrics()['missed_intersections'] == 1 and routes == 2, seed
        assert crops >= 250


def test_straight_route_hand_computed():
    """A route along +x; the robot at x = 10 heading +x: the line (OpenCV's 2 px line about
    column 24.5: columns 24-26) runs up the middle from 4 m behind (row 35 + 4 / 0.4 = 45)
    to the top edge; heading +y (left of +x), the same route is a horizontal line about the
    ego row, on the robot's right, from 10 px left of the centre to the right edge."""
    pts = line((0.0, 0.0), (40.0, 0.0))
    ahead = RouteMapper(pts).crop((10.0, 0.0, 0.0))
    rows, cols = np.nonzero(ahead)
    assert set(cols.tolist()) == {24, 25, 26}
    assert rows.min() == 0 and rows.max() in (45, 46)
    assert ahead[:45, 24:27].all()
    side = RouteMapper(pts).crop((10.0, 0.0, math.pi / 2))
    rows, cols = np.nonzero(side)
    assert set(rows.tolist()) == {MAP_EGO_ROW - 1, MAP_EGO_ROW, MAP_EGO_ROW + 1}
    assert cols.max() == MAP_SIZE - 1 and cols.min() in (13, 14)
    assert ahead.dtype == np.uint8 and set(np.unique(ahead)) == {0, 1}


def test_progress_follows_the_passage_being_driven():
    """Out along y = 0 and back along y = -1 (a U-turn): driving back 0.2 m off the return
    lane, the windowed search stays on the return leg (the outbound one is 0.8 m away, well
    within reach); a fresh route is found at its first passage near the robot, not at a
    later one that comes back, and a robot far from its window is searched for afresh."""
    out = line((0.0, 0.0), (20.0, 0.0))
    back = line((20.0, -1.0), (0.0, -1.0))
    route = np.concatenate([out, back])
    m = RouteMapper(route)
    for x in np.arange(0.0, 20.0, 0.5):
        m.locate((x, 0.0))
    for x in np.arange(20.0, 4.0, -0.5):
        k = m.locate((x, -0.8))
    assert m.s[k] == pytest.approx(20.0 + 1.0 + 15.5, abs=0.05)   # the return leg, x = 4.5
    fresh = RouteMapper(route)
    assert fresh.s[fresh.locate((4.5, -0.8))] == pytest.approx(4.5, abs=0.05)
    far = RouteMapper(route)
    far.locate((10.0, 0.0))
    assert far.s[far.locate((10.0, 40.0))] == pytest.approx(10.0, abs=0.05)  # lost: nearest
    assert LOST_M < 40.0


def test_draw_stride_follows_the_point_spacing():
    assert RouteMapper(line((0, 0), (30, 0), 0.05)).stride == 4
    assert RouteMapper(line((0, 0), (30, 0), 0.1)).stride == 2
    assert RouteMapper(line((0, 0), (30, 0), 1.0)).stride == 1
    one = RouteMapper(np.array([[1.0, 0.0]]))
    assert one.stride == 1 and one.crop((0.0, 0.0, 0.0)).shape == (MAP_SIZE, MAP_SIZE)
    # a sparse route (1 m) draws the same straight line as a dense one
    dense = RouteMapper(line((0, 0), (30, 0), 0.05)).crop((10.0, 0.2, 0.1))
    sparse = RouteMapper(line((0, 0), (30, 0), 1.0)).crop((10.0, 0.2, 0.1))
    assert (dense != sparse).sum() <= 4


def test_transform_points_and_frames():
    pts = np.array([[1.0, 0.0], [0.0, 2.0]])
    got = transform_points(pts, (10.0, 5.0, math.pi / 2))
    np.testing.assert_allclose(got, [[10.0, 6.0], [8.0, 5.0]], atol=1e-12)
    plan = line((0.0, 0.0), (30.0, 0.0))
    src = PathRouteMap(transforms={('map', 'odom'): (2.0, 1.0, 0.3)})
    src.set_plan('map', plan, 0)
    pose = (5.0, 3.0, 0.4)
    want = RouteMapper(transform_points(plan, (2.0, 1.0, 0.3))).crop(pose)
    assert np.array_equal(src.update('odom', 0, pose, 0), want)
    with pytest.raises(Skip) as e:
        src.update('world', NS, pose, NS)
    assert e.value.kind == 'frame' and "'map'" in str(e.value) and "'world'" in str(e.value)


def test_planar_pose_of_a_transform():
    """The ground-plane pose of a 3-D transform: yaw about z, also when the quaternion is
    not normalised or carries a small roll (a tilted odom frame), and no pose for NaN."""
    yaw = 0.7
    q = (0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))
    assert planar_pose((1.5, -2.0, 0.3), q) == pytest.approx((1.5, -2.0, yaw), abs=1e-12)
    assert planar_pose((0, 0, 0), [3.0 * v for v in q])[2] == pytest.approx(yaw, abs=1e-12)
    r = 0.02                                           # yaw, then a roll of 0.02 rad
    roll = (math.sin(r / 2), 0.0, 0.0, math.cos(r / 2))
    qz = (0.0, 0.0, math.sin(-2.5 / 2), math.cos(-2.5 / 2))
    qx = (qz[3] * roll[0], qz[2] * roll[0], qz[2] * roll[3], qz[3] * roll[3])   # qz * roll
    assert planar_pose((0, 0, 0), qx)[2] == pytest.approx(-2.5, abs=1e-9)
    for bad in (((np.nan, 0.0, 0.0), q), ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 0.0))):
        with pytest.raises(ValueError):
            planar_pose(*bad)
    from geometry_msgs.msg import TransformStamped

    t = TransformStamped(child_frame_id='map')
    t.header.frame_id = 'odom'
    t.transform.translation.x, t.transform.translation.y = 3.2, -1.7
    t.transform.rotation.z, t.transform.rotation.w = q[2], q[3]
    assert transform_to_pose2d(t) == pytest.approx((3.2, -1.7, yaw), abs=1e-12)
    t.transform.rotation.w = float('inf')
    with pytest.raises(BridgeError) as e:
        transform_to_pose2d(t)
    assert e.value.kind == 'nan' and "'odom' -> 'map'" in str(e.value)


def test_looked_up_transform_moves_the_plan():
    """A plan in map, odometry in odom: the crop is the plan moved by the transform passed
    for the update (tf's), which is asked for only when no fixed transform is given (a fixed
    one wins); a new transform keeps the progress point on a route that passes twice."""
    plan = line((0.0, 0.0), (30.0, 0.0))
    src = PathRouteMap()
    assert src.lookup_frame('odom') is None                     # no plan yet
    src.set_plan('map', plan, 0)
    assert src.lookup_frame('odom') == 'map' and src.lookup_frame('map') is None
    with pytest.raises(Skip) as e:
        src.update('odom', 0, (5.0, 3.0, 0.4), 0)
    assert e.value.kind == 'frame'
    pose = (5.0, 3.0, 0.4)
    for k, tf in enumerate(((2.0, 1.0, 0.3), (2.5, 0.8, 0.35))):  # localisation moved map
        want = RouteMapper(transform_points(plan, tf)).crop(pose)
        got = src.update('odom', k * NS, pose, k * NS, tf)
        assert np.array_equal(got, want) and got.sum() > 50
    assert not np.array_equal(got, RouteMapper(plan).crop(pose))
    fixed = PathRouteMap(transforms={('map', 'odom'): (2.0, 1.0, 0.3)})
    fixed.set_plan('map', plan, 0)
    assert fixed.lookup_frame('odom') is None
    assert np.array_equal(fixed.update('odom', 0, pose, 0, (-4.0, 9.0, 2.0)),
                          RouteMapper(transform_points(plan, (2.0, 1.0, 0.3))).crop(pose))
    # out along y = 0, back along y = -1: on the return leg at x = 4.5, a transform update
    # keeps the robot on the return leg (a fresh search would put it on the outbound one)
    route = np.concatenate([line((0.0, 0.0), (20.0, 0.0)), line((20.0, -1.0), (0.0, -1.0))])
    uturn = PathRouteMap(rate_hz=1000.0)
    uturn.set_plan('map', route, 0)
    t = 0
    for x in [*np.arange(0.0, 20.0, 0.5), *np.arange(20.0, 4.0, -0.5)]:
        y = 0.0 if t < 40 else -0.8
        uturn.update('odom', t * NS // 100, (x, y, 0.0), t * NS // 100, (0.0, 0.0, 0.0))
        t += 1
    k0 = uturn.mapper.progress
    uturn.update('odom', t * NS // 100, (4.5, -0.8, 0.0), t * NS // 100, (0.0, 0.01, 0.0))
    assert uturn.mapper.s[uturn.mapper.progress] > 20.0 and uturn.mapper.s[k0] > 20.0


def test_path_route_map_gates():
    plan = line((0.0, 0.0), (30.0, 0.0))
    src = PathRouteMap(rate_hz=20.0, odom_timeout_s=0.5, plan_timeout_s=2.0)
    with pytest.raises(Skip) as e:
        src.update('odom', 0, (1.0, 0.0, 0.0), 0)
    assert e.value.kind == 'no_plan'
    src.set_plan('odom', plan, 0)
    # 20 Hz odometry: every sample; 100 Hz: every fifth
    got = [src.update('odom', k * NS // 20, (1.0, 0.0, 0.0), k * NS // 20) is not None
           for k in range(10)]
    assert all(got)
    t0 = 10 * NS // 20
    got = [src.update('odom', t0 + k * NS // 100, (1.0, 0.0, 0.0), t0 + k * NS // 100)
           is not None for k in range(1, 11)]
    assert got == [True, False, False, False, False] * 2
    with pytest.raises(Skip) as e:                  # odometry 0.6 s old
        src.update('odom', NS, (1.0, 0.0, 0.0), NS + 600_000_000)
    assert e.value.kind == 'stale_odom'
    with pytest.raises(Skip) as e:                  # the plan received 2.1 s ago
        src.update('odom', 2_100_000_000, (1.0, 0.0, 0.0), 2_100_000_000)
    assert e.value.kind == 'stale_plan'
    src.set_plan('odom', plan, 2_100_000_000)
    assert src.update('odom', 2_200_000_000, (1.0, 0.0, 0.0), 2_200_000_000) is not None
    with pytest.raises(ValueError):
        src.mapper.crop((float('nan'), 0.0, 0.0))


# ------------------------------------------------------------------ the bridge

def test_path_bridge_round_trip_and_rejects():
    pts = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 2.5]])
    msg = path_to_msg(pts, make_header(7 * NS + 5, 'map'))
    stamp, back = msg_to_path(msg)
    assert (stamp.ns, stamp.frame_id) == (7 * NS + 5, 'map')
    np.testing.assert_array_equal(back, pts)
    q = msg.poses[1].pose.orientation               # heading along the path: +y
    assert 2 * math.atan2(q.z, q.w) == pytest.approx(math.pi / 2)

    def kind_of(m) -> tuple[str, str]:
        with pytest.raises(BridgeError) as e:
            msg_to_path(m)
        return e.value.kind, str(e.value)

    assert kind_of(path_to_msg(np.zeros((0, 2)), make_header(0, 'map')))[0] == 'empty'
    assert kind_of(path_to_msg(pts, make_header(0, '')))[0] == 'frame'
    bad = path_to_msg(np.concatenate([pts, [[np.nan, 1.0]]]), make_header(0, 'map'))
    assert kind_of(bad) == ('nan', 'plan.poses[3].pose.position must be finite, got '
                                   '(nan, 1.0)')
    mixed = path_to_msg(pts, make_header(0, 'map'))
    mixed.poses[2].header.frame_id = 'odom'
    kind, text = kind_of(mixed)
    assert kind == 'frame' and 'poses[2]' in text and "'odom'" in text
    mixed.poses[2].header.frame_id = ''             # a pose may leave its frame empty
    assert len(msg_to_path(mixed)[1]) == 3

    odom = msg_to_odom_pose(odometry_msg(1.0, 2.0, 0.5, 0.0, 0.0, make_header(3, 'odom')))
    assert (odom.stamp.ns, odom.stamp.frame_id, odom.child_frame_id) == (3, 'odom',
                                                                          'base_link')
    assert (odom.x, odom.y, odom.yaw) == pytest.approx((1.0, 2.0, 0.5))
    with pytest.raises(BridgeError) as e:
        msg_to_odom_pose(odometry_msg(1.0, 2.0, 0.5, 0.0, 0.0, make_header(3, '')))
    assert e.value.kind == 'frame'
    with pytest.raises(BridgeError) as e:
        msg_to_odom_pose(odometry_msg(np.nan, 2.0, 0.5, 0.0, 0.0, make_header(3, 'odom')))
    assert e.value.kind == 'nan'


# ------------------------------------------------------------------ the node over DDS

@pytest.fixture(scope='module')
def node_graph(tmp_path_factory):
    """Two route_map_from_path processes: 'plain' (defaults) and 'tf' (a map -> odom
    transform, plan_timeout 1 s), and a probe that sends plans and odometry."""
    import rclpy
    from nav_msgs.msg import Odometry, Path
    from rclpy.context import Context
    from sensor_msgs.msg import Image

    from multicam_drive.drive_nodes.qos import COMMAND_QOS, LATCHED_QOS

    logs = tmp_path_factory.mktemp('route_map_from_path')
    procs = {
        'plain': NodeProcess('route_map_from_path', ['--ros-args', '-r', '__ns:=/plain'],
                             logs / 'plain.log'),
        'tf': NodeProcess('route_map_from_path', [
            '--ros-args', '-r', '__ns:=/tf', '-p', 'transform_from:=map',
            '-p', 'transform_to:=odom', '-p', 'transform_x:=2.0', '-p', 'transform_y:=1.0',
            '-p', 'transform_yaw:=0.3', '-p', 'plan_timeout:=1.0'], logs / 'tf.log'),
    }
    ctx = Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node('route_map_probe', context=ctx)
    plans = {n: node.create_publisher(Path, f'/{n}/plan', LATCHED_QOS) for n in procs}
    odoms = {n: node.create_publisher(Odometry, f'/{n}/odom', 10) for n in procs}
    got: dict[str, dict[int, Image]] = {n: {} for n in procs}
    subs = [node.create_subscription(
        Image, f'/{n}/route_map',
        lambda m, n=n: got[n].__setitem__(m.header.stamp.sec * NS + m.header.stamp.nanosec,
                                          m), COMMAND_QOS) for n in procs]
    try:
        ok = spin_until(node, lambda: matched(*subs) and all(
            p.get_subscription_count() > 0 for p in (*plans.values(), *odoms.values())), 30.0)
        assert ok, 'route_map_from_path did not connect'
        yield node, plans, odoms, got, procs
    finally:
        node.destroy_node()
        rclpy.shutdown(context=ctx)
        for p in procs.values():
            p.stop()


def _odom(node, x, y, yaw, frame='odom', age_s=0.0):
    now = node.get_clock().now().nanoseconds - int(age_s * NS)
    return odometry_msg(x, y, yaw, 0.5, 0.0, make_header(now, frame)), now


def _send(node, plans, odoms, got, name, plan, pose, frame='odom', age_s=0.0,
          timeout=10.0) -> tuple[int | None, list[int]]:
    """Publish ``plan`` (if any) and fresh odometry every 0.3 s until a route map stamped
    with one of the odometry samples comes (its stamp) or ``timeout`` passes (None)."""
    sent: list[int] = []

    def publish():
        if plan is not None:
            plans[name].publish(plan)
        msg, stamp = _odom(node, *pose, frame=frame, age_s=age_s)
        sent.append(stamp)
        odoms[name].publish(msg)

    def answered():
        return any(s in got[name] for s in sent)

    publish_until(node, publish, answered, timeout, 0.3)
    return next((s for s in sent if s in got[name]), None), sent


def test_node_publishes_the_crop_with_the_odom_header(node_graph):
    from multicam_drive.msg_bridges.image import image_to_numpy

    node, plans, odoms, got, procs = node_graph
    plan_pts = line((0.0, 0.0), (30.0, 0.0)) + [0.0, 0.3]
    plan = path_to_msg(plan_pts, make_header(0, 'odom'))
    pose = (6.0, 0.0, 0.2)
    stamp, _ = _send(node, plans, odoms, got, 'plain', plan, pose)
    assert stamp is not None, 'no route_map'
    msg = got['plain'][stamp]
    assert msg.header.frame_id == 'base_link' and (msg.width, msg.height) == (50, 50)
    assert msg.encoding == 'mono8'
    img = image_to_numpy(msg)
    assert set(np.unique(img)) == {0, 255}
    assert np.array_equal(img // 255, RouteMapper(plan_pts).crop(pose))

    # the transform node: a plan in 'map', 2 m / 1 m / 0.3 rad from odom
    stamp, _ = _send(node, plans, odoms, got, 'tf', path_to_msg(plan_pts, make_header(0, 'map')),
                     pose)
    assert stamp is not None, 'no route_map through the transform'
    want = RouteMapper(transform_points(plan_pts, (2.0, 1.0, 0.3))).crop(pose)
    assert np.array_equal(image_to_numpy(got['tf'][stamp]) // 255, want)


def test_node_rejects_bad_input_and_keeps_running(node_graph):
    from nav_msgs.msg import Path

    node, plans, odoms, got, procs = node_graph
    good = path_to_msg(line((0.0, 0.0), (30.0, 0.0)), make_header(0, 'odom'))
    assert _send(node, plans, odoms, got, 'plain', good, (3.0, 0.0, 0.0))[0] is not None
    # a plan in another frame, no transform known: nothing while it is the plan
    in_map = path_to_msg(line((0.0, 0.0), (30.0, 0.0)), make_header(0, 'map'))
    stamp, sent = _send(node, plans, odoms, got, 'plain', in_map, (3.0, 0.0, 0.0),
                        timeout=2.0)
    assert stamp is None and len(sent) >= 5
    # bad plans are rejected and the last good one stays in use: the map comes back with
    # the good plan, and stays with an empty or NaN plan after it
    assert _send(node, plans, odoms, got, 'plain', good, (3.0, 0.0, 0.0))[0] is not None
    nan_plan = path_to_msg(np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [np.inf, 0.0]]),
                           make_header(0, 'odom'))
    for bad in (Path(header=make_header(0, 'odom')), nan_plan):
        assert _send(node, plans, odoms, got, 'plain', bad, (3.0, 0.0, 0.0))[0] is not None
    # NaN and stale odometry: no map
    assert _send(node, plans, odoms, got, 'plain', None, (float('nan'), 0.0, 0.0),
                 timeout=1.5)[0] is None
    assert _send(node, plans, odoms, got, 'plain', None, (3.0, 0.0, 0.0), age_s=2.0,
                 timeout=1.5)[0] is None
    assert procs['plain'].alive()
    log = procs['plain'].output()

    def logged(kind: str, text: str) -> bool:
        return re.search(rf'rejected input \[{re.escape(kind)}\] \(x\d+ so far\): '
                         + re.escape(text), log) is not None

    assert logged('frame', "the plan is in frame 'map', odom in 'odom', and no transform")
    assert logged('plan.empty', 'plan has no poses')
    assert logged('plan.nan', 'plan.poses[3].pose.position must be finite, got (inf, 0.0)')
    assert logged('odom.nan', 'odom pose must be finite')
    assert logged('stale_odom', 'odom is 2.')
    assert log.count('rejected input [frame]') == 1


def test_node_stale_plan_gives_nothing(node_graph):
    node, plans, odoms, got, procs = node_graph
    plan = path_to_msg(line((0.0, 0.0), (30.0, 0.0)), make_header(0, 'map'))
    assert _send(node, plans, odoms, got, 'tf', plan, (3.0, 0.0, 0.0))[0] is not None
    spin_until(node, lambda: False, 1.3)        # the plan ages past plan_timeout (1.0 s)
    assert _send(node, plans, odoms, got, 'tf', None, (3.0, 0.0, 0.0), timeout=1.5)[0] is None
    assert 'rejected input [stale_plan]' in procs['tf'].output()
    assert _send(node, plans, odoms, got, 'tf', plan, (3.0, 0.0, 0.0))[0] is not None
    assert procs['tf'].alive()


def test_draw_route_map_is_the_simulators():
    from multicam_drive.sim import env

    assert env.draw_route_map is draw_route_map
    assert (env.MAP_SIZE, env.MAP_SCALE, env.MAP_EGO_ROW) == (50, 0.4, 35)


# ------------------------------------------------------------------ the graph and an episode

def test_path_route_source_graph():
    """route_source='path': route_map_from_path and route_command start, the simulator's
    crop is moved off route_map (nothing reads it), fusion takes MapNet's command instead
    of the label even with oracle perception, and the simulator waits for the plan and
    odom readers."""
    from multicam_drive import graph

    specs = {s.name: s for s in graph.sim_graph(graph.DemoConfig(perception='oracle',
                                                                  route_source='path'))}
    assert {'route_map_from_path', 'route_command'} <= set(specs)
    sim = specs['sim_vehicle']
    assert ('route_map', 'sim/route_map') in sim.remaps
    assert all(a != 'command' for a, _ in specs['indicator_fusion'].remaps)
    assert all(a != 'command' for a, _ in specs['demo_recorder'].remaps)
    watch = dict(t.partition('=')[::2] for t in sim.params['wait_topics'].split(','))
    assert watch['plan'] == '' and watch['odom'] == '3'        # fusion, recorder, ours
    assert 'route_map' not in watch and 'gt/command' not in watch
    assert watch['/clock'] == str(len(specs) - 1)
    plain = {s.name: s for s in graph.sim_graph(graph.DemoConfig(perception='oracle'))}
    assert 'route_map_from_path' not in plain and not plain['sim_vehicle'].remaps
    assert ('command', 'gt/command') in plain['indicator_fusion'].remaps
    onnx = {s.name: s for s in graph.sim_graph(graph.DemoConfig(perception='onnx',
                                                                 route_source='path'))}
    assert [s for s in onnx if s == 'route_command'] == ['route_command']
    for policy in ('ours', 'pilotnet'):
        ev = {s.name: s for s in graph.eval_graph(graph.EvalConfig(policy=policy,
                                                                    route_source='path'))}
        assert 'route_map_from_path' in ev and 'route_command' in ev
        assert ('route_map', 'sim/route_map') in ev['sim_vehicle'].remaps
    with pytest.raises(ValueError, match='route_source'):
        graph.sim_graph(graph.DemoConfig(route_source='gps'))


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_with_map_episode_driven_from_the_plan(tmp_path):
    """Seed 1 simple With Map (a 54 m route through three junctions) on the demo graph with
    oracle perception and the route map drawn from the simulator's nav_msgs/Path by
    route_map_from_path: MapNet's commands take every junction as planned and the robot
    reaches the goal without an intervention."""
    import json

    from test_demo import run_demo

    out = tmp_path / 'run'
    r = run_demo(out, '--perception', 'oracle', '--seed', '1', '--scenario', 'simple',
                 '--task', 'with_map', '--route-source', 'path', '--duration', '120',
                 '--no-video', '--json', timeout=280)
    assert r.returncode == 0, r.stderr[-3000:]
    rep = json.loads(r.stdout)
    print({k: rep[k] for k in ('goal_reached', 'missed_intersections', 'interventions',
                               'driving_time_s', 'driving_length_m', 'wall_time_s')})
    assert 'route_map_from_path' in rep['processes'] and 'route_command' in rep['processes']
    assert rep['goal_reached'] is True and rep['route_completion'] == 1.0
    assert rep['missed_intersections'] == 0 and rep['interventions'] == 0
    assert rep['driving_time_s'] < 90.0
    rec = json.loads((out / 'recording.json').read_text())
    commands = set(rec['command'].values())
    assert {'turn_left', 'turn_right'} <= commands, commands   # MapNet's, from the maps
    log = (out / 'logs' / 'route_map_from_path.log').read_text()
    assert 'rejected input' not in log and "poses in 'odom'" in log, log[-2000:]
