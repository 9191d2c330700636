"""sim_vehicle: the MuJoCo stand-in robot (multicam_drive.sim.SimEnv) on the ROS graph.

Subscribes: cmd_vel (geometry_msgs/Twist, or TwistStamped with stamped:=true).
Publishes (relative names):
  left|center|right/image_raw    sensor_msgs/Image rgb8 (stamp = sim time)
  left|center|right/camera_info  sensor_msgs/CameraInfo
  stereo/left|right/image_raw    the forward stereo pair (stereo:=true), rgb8, same QoS
  stereo/left|right/camera_info  (the right one's P has Tx = -fx * 0.11 m, ROS stereo style)
  odom                           nav_msgs/Odometry (ground-truth pose and twist)
  route_map                      sensor_msgs/Image mono8 50x50, 0/255, around the noisy GPS
  /clock                         rosgraph_msgs/Clock (publish_clock:=true)
  <cam>/gt/bottom_pixels, center/gt/steering, left|right/gt/intersection, gt/command
                                 exact labels, in the perception topics' layouts (an oracle
                                 for testing fusion + control without networks)
  top_down                       sensor_msgs/Image rgb8 map view (publish_top_down:=true)
  episode_metrics                std_msgs/String JSON (latched) when an episode ends
  events                         std_msgs/String JSON (interventions, collisions)
Parameters: seed, scenario (simple|complex), task (no_map|with_map|avoid), width, height,
  randomize, gps_noise_m, dt, mode (lockstep|realtime), rate_hz, lockstep_timeout,
  cmd_timeout, duration, episodes, exit_on_done, metrics_path, trajectory_path, stamped,
  wait_subscribers, stereo, obstacle_kind, obstacle_distance.

task:=avoid: one obstacle (obstacle_kind: box, cone, barricade, parked_car or pedestrian, a
person standing still) on the lane centre of a straight stretch, obstacle_distance (1-2 m) ahead
of the robot's front; the episode ends at the first collision, 2 m past the obstacle or after
15 s; the metrics gain avoided, obstacle_kind, obstacle_distance_m (multicam_drive.sim).

trajectory_path: at each episode end one JSON line {"episode", "t", "x", "y", "yaw"} (every
step of the episode, t in episode sim seconds) is appended there, for trajectory plots.

wait_subscribers:=N holds the first observation (and every step) until each camera image
(the stereo pair's too with stereo:=true), odom and /clock publisher has N matched
subscriptions at the DDS level, so a lock-stepped run that is recorded or measured loses no
frame to late discovery. wait_topics (comma-separated, e.g. 'center/image_raw,/clock')
narrows the watch to the topics a graph actually reads (a center-camera policy never
subscribes to the side cameras); an entry TOPIC=N waits for N subscriptions on that topic
(a topic with two readers, one of them a recorder that started first, needs N = 2:
multicam_drive.graph.wait_params writes these counts for the demo and benchmark graphs).

lockstep: one simulation step of dt per cmd_vel received (or, if none arrives within
lockstep_timeout wall seconds, one step with a zero command), so a run is deterministic and
as fast as the graph allows. realtime: a timer at rate_hz steps with the newest command (zero
once it is older than cmd_timeout).
"""
from __future__ import annotations

import json
import time
from pathlib import Path

from geometry_msgs.msg import Twist, TwistStamped
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import CameraInfo, Image, JointState
from std_msgs.msg import String

from multicam_drive.core.camera import CAMERA_NAMES, STEREO_NAMES
from multicam_drive.drive_nodes.common import (
    COMMAND_QOS,
    LATCHED_QOS,
    RESULT_QOS,
    SENSOR_PUB_QOS,
    FaultLog,
    declare,
    run_node,
)
from multicam_drive.graph import parse_wait_topics
from multicam_drive.msg_bridges import BridgeError
from multicam_drive.msg_bridges.control import msg_to_velocity
from multicam_drive.msg_bridges.image import numpy_to_image
from multicam_drive.msg_bridges.results import (
    bottom_pixels_to_msg,
    command_to_msg,
    intersection_to_msg,
    make_header,
    steering_to_msg,
)
from multicam_drive.msg_bridges.state import (
    camera_info_msg,
    clock_msg,
    json_msg,
    odometry_msg,
    route_map_to_msg,
)
from multicam_drive.sim import COMMANDS, SimEnv
from multicam_drive.sim.env import TASKS
from multicam_drive.sim.world import AVOID_DISTANCE_RANGE, AVOID_KINDS

NS = 1_000_000_000


class SimVehicle(Node):
    def __init__(self):
        super().__init__('sim_vehicle')
        seed = declare(self, 'seed', 0, 'world seed', 0, 2**31 - 1)
        scenario = declare(self, 'scenario', 'complex', 'simple | complex')
        task = declare(self, 'task', 'with_map', ' | '.join(TASKS))
        width = declare(self, 'width', 160, 'camera width (px)', 16, 1920)
        height = declare(self, 'height', 128, 'camera height (px)', 16, 1080)
        randomize = declare(self, 'randomize', True, 'domain randomisation')
        gps = declare(self, 'gps_noise_m', 1.0, 'route-map GPS noise (m)', 0.0, 20.0)
        self.dt = declare(self, 'dt', 0.05, 'simulation step (s)', 0.005, 0.5)
        self.mode = declare(self, 'mode', 'lockstep', 'lockstep | realtime')
        rate = declare(self, 'rate_hz', 20.0, 'realtime step rate (Hz)', 1.0, 200.0)
        self.lockstep_timeout = declare(self, 'lockstep_timeout', 0.5, 'wall seconds without '
                                        'cmd_vel before a zero-command step', 0.01, 10.0)
        self.cmd_timeout = declare(self, 'cmd_timeout', 0.5, 'realtime: commands older than '
                                   'this (s) count as zero', 0.01, 10.0)
        self.duration = declare(self, 'duration', 0.0, 'episode limit in sim seconds (0 = the '
                                "task's own)", 0.0, 3600.0)
        self.episodes = declare(self, 'episodes', 1, 'episodes to run', 1, 10000)
        self.exit_on_done = declare(self, 'exit_on_done', True, 'exit after the last episode')
        self.metrics_path = declare(self, 'metrics_path', '', 'write each episode\'s metrics '
                                    'JSON here (appended, one line each)')
        stamped = declare(self, 'stamped', False, 'cmd_vel is TwistStamped')
        self.wait_subscribers = declare(self, 'wait_subscribers', 0, 'hold the first '
                                        'observation until every camera, odom and clock '
                                        'publisher has this many matched subscriptions',
                                        0, 100)
        self.wait_topics = parse_wait_topics(declare(
            self, 'wait_topics', '', 'comma-separated topics wait_subscribers watches, each '
            'optionally TOPIC=N for its own count (empty: every camera image, odom and '
            'clock)'), self.wait_subscribers)
        self.publish_clock = declare(self, 'publish_clock', True, 'publish /clock')
        self.publish_top_down = declare(self, 'publish_top_down', False, 'publish top_down')
        self.trajectory_path = declare(self, 'trajectory_path', '', "append each episode's "
                                       'trajectory (t, x, y, yaw) here, one JSON line each')
        self.stereo = declare(self, 'stereo', False, 'render and publish the forward stereo '
                              'pair (stereo/left|right/image_raw)')
        kind = declare(self, 'obstacle_kind', 'box', 'task avoid: ' + ' | '.join(AVOID_KINDS))
        distance = declare(self, 'obstacle_distance', 1.5, 'task avoid: free gap from the '
                           "robot's front to the obstacle (m)", *AVOID_DISTANCE_RANGE)
        if scenario not in ('simple', 'complex') or task not in TASKS \
                or self.mode not in ('lockstep', 'realtime') or kind not in AVOID_KINDS:
            raise ValueError(f'scenario/task/mode/obstacle_kind must be simple|complex, '
                             f'{"|".join(TASKS)}, lockstep|realtime, {"|".join(AVOID_KINDS)}; '
                             f'got {scenario!r}, {task!r}, {self.mode!r}, {kind!r}')

        # MuJoCo's EGL context belongs to this (the spinning) thread: step only from callbacks
        self.env = SimEnv(seed, scenario, task, width, height, randomize, gps_noise_m=gps,
                          stereo=self.stereo, obstacle_kind=kind, obstacle_distance=distance)
        self.faults = FaultLog(self)
        self.episode = 0
        self.t_offset = 0.0       # sim time of earlier episodes: stamps stay monotonic
        self.cmd = (0.0, 0.0)
        self.cmd_rx = None
        self.last_pub_wall = time.monotonic()
        self.waiting = False
        self.steps = 0
        self.finished = False
        self.pubs_img = {c: self.create_publisher(Image, f'{c}/image_raw', SENSOR_PUB_QOS)
                         for c in CAMERA_NAMES}
        self.pubs_info = {c: self.create_publisher(CameraInfo, f'{c}/camera_info',
                                                   SENSOR_PUB_QOS) for c in CAMERA_NAMES}
        self.stereo_topics = {n: n.replace('_', '/') for n in STEREO_NAMES} if self.stereo \
            else {}          # stereo_left -> stereo/left
        for n, topic in self.stereo_topics.items():
            self.pubs_img[n] = self.create_publisher(Image, f'{topic}/image_raw', SENSOR_PUB_QOS)
            self.pubs_info[n] = self.create_publisher(CameraInfo, f'{topic}/camera_info',
                                                      SENSOR_PUB_QOS)
        self.infos = {c: self.env.camera_info(c) for c in self.pubs_img}
        self.pub_odom = self.create_publisher(Odometry, 'odom', 10)
        self.pub_map = self.create_publisher(Image, 'route_map', SENSOR_PUB_QOS)
        self.pub_clock = self.create_publisher(Clock, '/clock', 10)
        self.pub_gt_rows = {c: self.create_publisher(Image, f'{c}/gt/bottom_pixels', RESULT_QOS)
                            for c in CAMERA_NAMES}
        self.pub_gt_steer = self.create_publisher(JointState, 'center/gt/steering', RESULT_QOS)
        self.pub_gt_int = {c: self.create_publisher(JointState, f'{c}/gt/intersection',
                                                    RESULT_QOS) for c in ('left', 'right')}
        self.pub_gt_cmd = self.create_publisher(JointState, 'gt/command', COMMAND_QOS)
        self.pub_top = self.create_publisher(Image, 'top_down', SENSOR_PUB_QOS)
        self.pub_metrics = self.create_publisher(String, 'episode_metrics', LATCHED_QOS)
        self.pub_events = self.create_publisher(String, 'events', 10)
        self.create_subscription(TwistStamped if stamped else Twist, 'cmd_vel', self.on_cmd,
                                 COMMAND_QOS)
        self.held = self.env.reset(0)     # the first observation, until subscribers match
        self.trajectory = {k: [] for k in ('t', 'x', 'y', 'yaw')}
        self.record(self.held)
        self.watched = self.watched_publishers()
        self.hold_timer = self.create_timer(0.02, self.release_when_matched)
        self.release_when_matched()
        if self.mode == 'lockstep':
            self.create_timer(0.01, self.lockstep_watchdog)
        else:
            self.create_timer(1.0 / rate, self.realtime_step)
        self.get_logger().info(f'seed {seed} {scenario}/{task}, {self.mode}, dt {self.dt} s')

    # -------------------------------------------------------------- stepping
    def watched_publishers(self) -> list[tuple]:
        """(publisher, subscribers it waits for): ``wait_topics``, else the defaults with
        ``wait_subscribers``."""
        default = [*self.pubs_img.values(), self.pub_odom]
        if self.publish_clock:
            default.append(self.pub_clock)
        if not self.wait_topics:
            return [(p, self.wait_subscribers) for p in default]
        ns = self.get_namespace().rstrip('/')
        want = {t if t.startswith('/') else f'{ns}/{t}': n for t, n in self.wait_topics}
        watched = [(p, want[p.topic_name]) for p in self.publishers if p.topic_name in want]
        unknown = set(want) - {p.topic_name for p, _ in watched}
        if unknown:
            raise ValueError(f'wait_topics: this simulator publishes no {sorted(unknown)}')
        return watched

    def release_when_matched(self) -> None:
        """Publish the held first observation once every watched publisher is matched."""
        if self.held is None:
            return
        watched = self.watched
        if any(p.get_subscription_count() < n for p, n in watched):
            self.get_logger().info(
                'waiting for subscribers (have/want) on ' + ', '.join(
                    f'{p.topic_name}={p.get_subscription_count()}/{n}' for p, n in watched),
                throttle_duration_sec=5.0)
            return
        obs, self.held = self.held, None
        self.destroy_timer(self.hold_timer)
        self.publish_observation(obs)

    def on_cmd(self, msg) -> None:
        try:
            self.cmd = msg_to_velocity(msg)
        except BridgeError as exc:
            self.faults.report(exc.kind, str(exc))
            self.cmd = (0.0, 0.0)   # never drive on a bad message
        self.cmd_rx = time.monotonic()
        if self.mode == 'lockstep' and self.held is None:
            self.advance(*self.cmd)

    def lockstep_watchdog(self) -> None:
        if self.held is None and time.monotonic() - self.last_pub_wall > self.lockstep_timeout:
            self.advance(0.0, 0.0)

    def realtime_step(self) -> None:
        fresh = self.cmd_rx is not None and time.monotonic() - self.cmd_rx <= self.cmd_timeout
        self.advance(*(self.cmd if fresh else (0.0, 0.0)))

    def advance(self, v: float, w: float) -> None:
        if self.finished or self.held is not None:
            return
        obs = self.env.step(v, w, self.dt)
        self.steps += 1
        self.record(obs)
        if obs.events:
            self.pub_events.publish(json_msg({'time': self.t_offset + obs.time,
                                              'events': obs.events}))
        limit_hit = self.duration > 0 and obs.time >= self.duration - 1e-9
        if obs.done or limit_hit:
            self.finish_episode()
            return
        self.publish_observation(obs)

    def record(self, obs) -> None:
        """One trajectory sample (episode sim time, pose) for trajectory_path."""
        for k, v in zip(('t', 'x', 'y', 'yaw'), (obs.time, *obs.pose)):
            self.trajectory[k].append(round(float(v), 5))

    def finish_episode(self) -> None:
        m = self.env.metrics()
        m['episode'] = self.episode
        self.pub_metrics.publish(json_msg(m))
        if self.metrics_path:
            with open(Path(self.metrics_path), 'a') as f:
                f.write(json.dumps(m) + '\n')
        if self.trajectory_path:
            with open(Path(self.trajectory_path), 'a') as f:
                f.write(json.dumps({'episode': self.episode, **self.trajectory}) + '\n')
        self.trajectory = {k: [] for k in self.trajectory}
        self.get_logger().info(f'episode {self.episode} done: ' + json.dumps(
            {k: m[k] for k in ('driving_length_m', 'driving_time_s', 'interventions',
                               'missed_intersections', 'route_completion', 'avoided')
             if k in m}))
        self.t_offset += self.env.t + self.dt
        self.episode += 1
        if self.episode >= self.episodes:
            if self.exit_on_done:
                self.pub_metrics.wait_for_all_acked()
                raise SystemExit(0)
            self.finished = True   # idle: nothing more to simulate
            return
        obs = self.env.reset(self.episode)
        self.record(obs)
        self.publish_observation(obs)

    # -------------------------------------------------------------- publishing
    def publish_observation(self, obs) -> None:
        stamp = int(round((self.t_offset + obs.time) * NS))
        if self.publish_clock:
            self.pub_clock.publish(clock_msg(stamp))
        # odometry before the images: fusion takes the sample stamped with the frame, which
        # is then there before perception's results, live and in a recorded bag
        x, y, yaw = obs.pose
        self.pub_odom.publish(odometry_msg(x, y, yaw, obs.twist[0], obs.twist[1],
                                           make_header(stamp, 'odom')))
        for i, c in enumerate(CAMERA_NAMES):
            h = make_header(stamp, f'{c}_camera')
            self.pubs_img[c].publish(numpy_to_image(obs.images[c], 'rgb8', header=h))
            self.pubs_info[c].publish(camera_info_msg(self.infos[c], h))
            self.pub_gt_rows[c].publish(bottom_pixels_to_msg(obs.bottom[i], h))
            if c != 'center':
                self.pub_gt_int[c].publish(intersection_to_msg(float(obs.intersection[i]), h))
        for n in self.stereo_topics:
            h = make_header(stamp, f'{n}_camera')
            self.pubs_img[n].publish(numpy_to_image(obs.images[n], 'rgb8', header=h))
            self.pubs_info[n].publish(camera_info_msg(self.infos[n], h))
        hc = make_header(stamp, 'center_camera')
        self.pub_gt_steer.publish(steering_to_msg(float(obs.steering), hc))
        self.pub_gt_cmd.publish(command_to_msg(COMMANDS[obs.command], 1.0, hc))
        hb = make_header(stamp, 'base_link')
        self.pub_map.publish(route_map_to_msg(obs.route_map, hb))
        if self.publish_top_down:
            self.pub_top.publish(numpy_to_image(self.env.top_down(), 'rgb8', header=hb))
        self.last_pub_wall = time.monotonic()


def main(args=None):
    run_node(SimVehicle, args, help_text=__doc__, fatal=(ValueError,))


if __name__ == '__main__':
    main()
