"""route_map_from_path: a global plan (nav_msgs/Path, e.g. nav2's) and odometry -> the
heading-up route map route_command (MapNet) reads, drawn as the simulator draws its own
(multicam_drive.core.route_map).

Subscribes (relative names):
  plan        nav_msgs/Path       the route, positions in its header.frame_id (reliable,
                                  volatile: matches nav2's planner and a latched publisher)
  odom        nav_msgs/Odometry   the robot's pose, in its header.frame_id
Publishes:
  route_map   sensor_msgs/Image mono8 50x50, 0/255, heading up, one per odom sample at up
              to rate_hz, stamped with the odom sample, frame its child_frame_id
Parameters: rate_hz (20, the simulator's), odom_timeout (0.5 s, by the odom stamp against
  this node's clock), plan_timeout (0 = a plan holds until the next; > 0: a plan received
  longer ago is stale), use_tf (true), transform_from / transform_to / transform_x, _y, _yaw
  (the pose of frame transform_from in transform_to: a fixed transform for a robot without
  tf).

A plan in another frame than odom's (nav2's global plan is in ``map``, odometry in ``odom``,
and map -> odom moves as localisation corrects the drift) is moved into the odom frame by
the transform plan frame -> odom frame that tf holds, looked up at each update (the latest
one tf has) when use_tf is true and tf2_ros is importable (a ROS install; it has no PyPI
wheel). A fixed transform given for that pair of frames wins over tf: it is set for this
robot on purpose. One start-up line says whether tf is used.

Nothing is published without a plan, with a stale plan or odom, with a plan whose frame
differs from odom's and no transform is known, or when the tf lookup fails (any tf2
exception: an unknown frame, no connection, no transform yet): route_command then sends no
command, and indicator_fusion drives on go_forward once its command_timeout has passed. Bad
messages (empty plan, non-finite positions, a pose in another frame, no frame) are rejected
with one throttled line per kind of fault (plan.<kind>, odom.<kind>, tf, tf.<kind>, or why
there is no map: no_plan, stale_plan, stale_odom, frame); the last good plan stays in use.
"""
from __future__ import annotations

from nav_msgs.msg import Odometry, Path
from rclpy.node import Node
from sensor_msgs.msg import Image

from multicam_drive.core.route_map import PathRouteMap, Skip
from multicam_drive.drive_nodes.common import FaultLog, declare_params, run_node
from multicam_drive.drive_nodes.params import ROUTE_MAP_FROM_PATH, help_text
from multicam_drive.drive_nodes.qos import COMMAND_QOS
from multicam_drive.drive_nodes.tf2 import tf2_ros
from multicam_drive.msg_bridges.path import msg_to_odom_pose, msg_to_path, transform_to_pose2d
from multicam_drive.msg_bridges.results import make_header
from multicam_drive.msg_bridges.state import route_map_to_msg


class RouteMapFromPath(Node):
    def __init__(self):
        super().__init__('route_map_from_path')
        p = declare_params(self, ROUTE_MAP_FROM_PATH)
        src, dst = p.transform_from, p.transform_to
        tf = (p.transform_x, p.transform_y, p.transform_yaw)
        if bool(src) != bool(dst):
            raise ValueError('transform_from and transform_to are set together (got '
                             f'{src!r}, {dst!r})')
        self.core = PathRouteMap(p.rate_hz, p.odom_timeout, p.plan_timeout,
                                 {(src, dst): tf} if src else {})
        self.faults = FaultLog(self)
        self._tf_buffer = None
        if p.use_tf and tf2_ros is not None:
            self._tf_buffer = tf2_ros.Buffer()
            self._tf_listener = tf2_ros.TransformListener(self._tf_buffer, self)
            note = 'a plan in another frame than odom\'s is moved by tf (the latest transform)'
        else:
            why = 'use_tf false' if not p.use_tf else 'tf2_ros not importable'
            note = f'tf not used ({why}): a plan in another frame than odom\'s needs ' \
                   'transform_from / transform_to'
        fixed = f'; fixed transform {src} -> {dst} {tf} (wins over tf)' if src else ''
        self.get_logger().info(f'route map: {note}{fixed}')
        self.pub = self.create_publisher(Image, 'route_map', COMMAND_QOS)
        self.create_subscription(Path, 'plan', self.on_plan, COMMAND_QOS)
        # the newest pose only: a backlog would be drawn around poses already left behind
        self.create_subscription(Odometry, 'odom', self.on_odom, COMMAND_QOS)

    def now_ns(self) -> int:
        return self.get_clock().now().nanoseconds

    def on_plan(self, msg: Path) -> None:
        got = self.faults.guard(msg_to_path, msg, what='plan')
        if got is None:
            return
        stamp, pts = got
        self.core.set_plan(stamp.frame_id, pts, self.now_ns())
        self.get_logger().info(f'plan: {len(pts)} poses in {stamp.frame_id!r}',
                               throttle_duration_sec=10.0)

    def on_odom(self, msg: Odometry) -> None:
        odom = self.faults.guard(msg_to_odom_pose, msg, what='odom')
        if odom is None:
            return
        frame = odom.stamp.frame_id
        moved = None
        plan_frame = self.core.lookup_frame(frame)
        if plan_frame is not None and self._tf_buffer is not None:
            moved = self.lookup(plan_frame, frame)
            if moved is None:
                return
        crop = self.faults.guard(self.core.update, frame, odom.stamp.ns,
                                 (odom.x, odom.y, odom.yaw), self.now_ns(), moved,
                                 also=(Skip,))
        if crop is not None:
            header = make_header(odom.stamp.ns, odom.child_frame_id or 'base_link')
            self.pub.publish(route_map_to_msg(crop, header))

    def lookup(self, plan_frame: str, frame: str) -> tuple[float, float, float] | None:
        """The pose of ``plan_frame`` in ``frame`` from tf (the latest transform, no wait:
        a callback must not block), or None after one throttled line. Every tf2 exception
        is caught, including InvalidArgumentException for a frame id tf2 cannot look up at
        all (a leading '/'): a callback that raises ends the node."""
        from rclpy.time import Time

        try:
            t = self._tf_buffer.lookup_transform(frame, plan_frame, Time())
        except tf2_ros.TransformException as exc:
            self.faults.report('tf', f'tf lookup {plan_frame!r} -> {frame!r} failed '
                               f'({type(exc).__name__}: {exc}): no route map')
            return None
        return self.faults.guard(transform_to_pose2d, t, what='tf')


def main(args=None):
    run_node(RouteMapFromPath, args,
             help_text=help_text(__doc__, ROUTE_MAP_FROM_PATH), fatal=(ValueError,))


if __name__ == '__main__':
    main()
