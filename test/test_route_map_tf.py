"""route_map_from_path's tf lookups, over a real node process, with a stub tf2_ros.

tf2_ros has no PyPI wheel, so the node process gets ``test/helpers/stub_tf2`` on its
PYTHONPATH: a stand-in for tf2_ros's Python API (Buffer.lookup_transform answering from a
JSON table, with tf2's inverse lookups and exception classes). The table holds nav2's usual
tree, map -> odom (odom's pose in map, as localisation publishes it), so the node's lookup
odom <- map is answered by the inverse. What is exercised: that the node asks tf for the
plan frame's pose in the odom frame, moves the plan by it, that a fixed transform given as
parameters wins over tf, and that a failed lookup is one rejection line and no route map;
what is not: the DDS delivery of /tf and tf2's buffer itself (those need a ROS install).
"""
from __future__ import annotations

import importlib.util
import json
import math
import os
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import NodeProcess, matched, spin_until

from multicam_drive.core.route_map import RouteMapper, transform_points
from multicam_drive.msg_bridges.path import msg_to_odom_pose, path_to_msg, transform_to_pose2d
from multicam_drive.msg_bridges.results import make_header
from multicam_drive.msg_bridges.state import odometry_msg

pytestmark = pytest.mark.timeout(120)
NS = 1_000_000_000
STUB = Path(__file__).parent / 'helpers' / 'stub_tf2'
ODOM_IN_MAP = (1.1, -2.3, 0.6)         # what the table answers for map -> odom
SITE = (0.4, 0.9, -0.25)               # the fixed transform site -> odom (parameters)
SITE_IN_TF = (-3.0, 4.0, 1.2)          # and what tf would say for it: must not be used


def _quat(yaw: float) -> list[float]:
    return [0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)]


def _stub_tf2_ros():
    """The stub, loaded under another name: this pytest process must not see a tf2_ros."""
    spec = importlib.util.spec_from_file_location('stub_tf2_ros_rm',
                                                  STUB / 'tf2_ros' / '__init__.py')
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_route_map_follows_tf_and_refuses_a_failed_lookup(tmp_path, monkeypatch):
    """A plan in map, odometry in odom, tf answering map -> odom with an offset and a yaw:
    the route map is the core's crop of the plan moved into odom (pixel for pixel); a plan
    in site (a fixed transform given, tf answering otherwise) uses the fixed one; a plan in
    a frame tf does not know gives one 'tf' rejection line and no route map, and the node
    goes on (a plan in map again gives route maps again)."""
    import rclpy
    from nav_msgs.msg import Odometry
    from nav_msgs.msg import Path as PathMsg
    from rclpy.context import Context
    from sensor_msgs.msg import Image

    from multicam_drive.drive_nodes.qos import COMMAND_QOS, LATCHED_QOS
    from multicam_drive.msg_bridges.image import image_to_numpy

    table = tmp_path / 'tf.json'
    table.write_text(json.dumps({'transforms': [
        {'parent': 'map', 'child': 'odom', 'translation': [*ODOM_IN_MAP[:2], 0.0],
         'rotation': _quat(ODOM_IN_MAP[2])},
        {'parent': 'odom', 'child': 'site', 'translation': [*SITE_IN_TF[:2], 0.0],
         'rotation': _quat(SITE_IN_TF[2])}]}))
    old = os.environ.get('PYTHONPATH', '')
    monkeypatch.setenv('PYTHONPATH', os.pathsep.join(p for p in (str(STUB), old) if p))
    monkeypatch.setenv('STUB_TF2_TABLE', str(table))
    # what the node will be told: the stub's own answer, through the same bridge
    tf2 = _stub_tf2_ros()
    map_in_odom = transform_to_pose2d(tf2.Buffer().lookup_transform('odom', 'map', None))
    x, y, a = ODOM_IN_MAP                         # the inverse of odom's pose in map, by hand
    hand = (-(math.cos(a) * x + math.sin(a) * y), math.sin(a) * x - math.cos(a) * y, -a)
    assert map_in_odom == pytest.approx(hand, abs=1e-12)

    proc = NodeProcess('route_map_from_path', [
        '--ros-args', '-r', '__ns:=/rmtf', '-p', 'transform_from:=site',
        '-p', 'transform_to:=odom', '-p', f'transform_x:={SITE[0]}',
        '-p', f'transform_y:={SITE[1]}', '-p', f'transform_yaw:={SITE[2]}'],
        tmp_path / 'route_map_from_path.log')
    ctx = Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node('route_map_tf_probe', context=ctx)
    got: dict[int, np.ndarray] = {}
    try:
        plans = node.create_publisher(PathMsg, '/rmtf/plan', LATCHED_QOS)
        odoms = node.create_publisher(Odometry, '/rmtf/odom', 10)
        sub = node.create_subscription(
            Image, '/rmtf/route_map', lambda m: got.__setitem__(
                m.header.stamp.sec * NS + m.header.stamp.nanosec, image_to_numpy(m)),
            COMMAND_QOS)
        assert spin_until(node, lambda: matched(sub) and plans.get_subscription_count() > 0
                          and odoms.get_subscription_count() > 0, 30.0), proc.output()

        # a gentle arc in map, which the robot (in odom) stands on
        s = np.linspace(0.0, 30.0, 601)
        arc = np.stack([s, 0.002 * s ** 2], axis=1)

        def odom(pose):
            msg = odometry_msg(*pose, 0.5, 0.0,
                               make_header(node.get_clock().now().nanoseconds, 'odom'))
            p = msg_to_odom_pose(msg)
            return msg, p.stamp.ns, (p.x, p.y, p.yaw)

        def drive_until(frame: str, pts, want_of, timeout: float = 10.0):
            """Send the plan in ``frame`` and odometry every 0.2 s until a route map equal to
            ``want_of(pose)`` comes; the last (stamp -> (route map, the crop wanted))."""
            plan = path_to_msg(pts, make_header(0, frame))
            end = time.monotonic() + timeout
            sent: dict[int, np.ndarray] = {}
            while time.monotonic() < end:
                plans.publish(plan)
                msg, stamp, pose = odom(pose_in_odom)
                sent[stamp] = want_of(pose)
                odoms.publish(msg)
                spin_until(node, lambda stamp=stamp: stamp in got, 0.2)
                done = [k for k in sent if k in got and np.array_equal(got[k] > 0, sent[k] > 0)]
                if done:
                    return got[done[-1]], sent[done[-1]]
            answered = [k for k in sent if k in got]
            raise AssertionError(f'no matching route map in {timeout} s ({len(answered)} '
                                 f'others came): {proc.output()}')

        # the robot in odom on the arc moved by tf, 8 m along it, heading along it
        on = transform_points(arc[160:162], map_in_odom)
        heading = math.atan2(*(on[1] - on[0])[::-1])
        pose_in_odom = (float(on[0, 0]), float(on[0, 1]) + 0.3, heading + 0.05)

        moved = transform_points(arc, map_in_odom)
        img, want = drive_until('map', arc, lambda p: RouteMapper(moved).crop(p))
        assert (img > 0).sum() > 60
        unmoved = RouteMapper(arc).crop(pose_in_odom)
        assert not np.array_equal(want, unmoved)          # the transform mattered

        fixed = transform_points(arc, SITE)
        img, want = drive_until('site', arc, lambda p: RouteMapper(fixed).crop(p))
        by_tf = RouteMapper(transform_points(arc, SITE_IN_TF)).crop(pose_in_odom)
        assert not np.array_equal(want, by_tf)

        # a frame tf does not know: one rejection line, nothing published
        plan = path_to_msg(arc, make_header(0, 'earth'))

        def rejected() -> bool:
            return ("rejected input [tf]" in proc.output()
                    and "tf lookup 'earth' -> 'odom' failed (LookupException" in proc.output())

        end = time.monotonic() + 10.0
        while time.monotonic() < end and not rejected():
            plans.publish(plan)
            odoms.publish(odom(pose_in_odom)[0])
            spin_until(node, lambda: False, 0.2)
        assert rejected(), proc.output()
        after: list[int] = []
        for _ in range(8):
            msg, stamp, _ = odom(pose_in_odom)
            after.append(stamp)
            odoms.publish(msg)
            spin_until(node, lambda: False, 0.2)
        assert not [s for s in after if s in got]
        assert proc.alive()
        drive_until('map', arc, lambda p: RouteMapper(moved).crop(p))
        log = proc.output()
        assert 'moved by tf (the latest transform); fixed transform site -> odom' in log, log
    finally:
        node.destroy_node()
        rclpy.shutdown(context=ctx)
        proc.stop()
