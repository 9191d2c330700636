"""sim_vehicle: the MuJoCo stand-in robot (multicam_drive.sim.SimEnv) on the ROS graph.

Subscribes: cmd_vel (geometry_msgs/Twist, or TwistStamped with stamped:=true).
Publishes (relative names):
  left|center|right/image_raw    sensor_msgs/Image rgb8 (stamp = sim time)
  left|center|right/camera_info  sensor_msgs/CameraInfo
  stereo/left|right/image_raw    the forward stereo pair (stereo:=true), rgb8, same QoS
  stereo/left|right/camera_info  (the right one's P has Tx = -fx * 0.11 m, ROS stereo style)
  odom                           nav_msgs/Odometry (ground-truth pose and twist)
  route_map                      sensor_msgs/Image mono8 50x50, 0/255, around the noisy GPS
  plan                           nav_msgs/Path, the route (lane centre, 5 cm apart) in the
                                 odom frame, latched, sent again whenever the route changes
                                 (a missed junction's re-plan, a new episode): what
                                 route_map_from_path draws route_map from instead
  /clock                         rosgraph_msgs/Clock (publish_clock:=true)
  <cam>/gt/bottom_pixels, center/gt/steering, left|right/gt/intersection, gt/command
                                 exact labels, in the perception topics' layouts (an oracle
                                 for testing fusion + control without networks)
  top_down                       sensor_msgs/Image rgb8 map view (publish_top_down:=true)
  episode_metrics                std_msgs/String JSON (latched) when an episode ends
  events                         std_msgs/String JSON (interventions, collisions)
Parameters (multicam_drive.drive_nodes.params.SIM_VEHICLE): seed, scenario
  (simple|complex), task (no_map|with_map|avoid), width, height, randomize, gps_noise_m, dt,
  mode (lockstep|realtime), rate_hz, lockstep_timeout, cmd_timeout (these two may change
  while running), duration, episodes, exit_on_done, metrics_path, trajectory_path, stamped,
  wait_subscribers, wait_topics, publish_clock, publish_top_down, stereo, obstacle_kind,
  obstacle_distance, rig_file, distractors (the lane-keeping distractor worlds), domain
  (the world's look, multicam_drive.sim.domain),
  expert_drive.

expert_drive:=true: after each observation the privileged expert (multicam_drive.sim.expert)
publishes its command on cmd_vel, where a person's joystick would, and the simulator steps on
it like on any other command: a recorded drive then holds a driver's cmd_vel on the wire
(multicam-drive demo --driver expert --record DIR). The command goes out with a queue of 10,
not the controller's 1: a lock-stepped drive can outpace a bag recorder on a loaded machine,
and a reader one command behind would lose it from a queue of one.

rig_file (docs/rig.md): the three cameras are the rig file's (FOV, yaw, pitch, position,
mount height; ideal pinholes only, as MuJoCo renders them), so a shifted rig can be simulated;
each camera's images and camera_info carry its frame_id and camera_info its K. Without one,
the simulated rig, frames left_camera, center_camera, right_camera.

task:=avoid: one obstacle (obstacle_kind: box, cone, barricade, parked_car or pedestrian, a
person standing still) on the lane centre of a straight stretch, obstacle_distance (1-2 m) ahead
of the robot's front; the episode ends at the first collision, 2 m past the obstacle or after
15 s; the metrics gain avoided, obstacle_kind, obstacle_distance_m (multicam_drive.sim).

trajectory_path: at each episode end one JSON line {"episode", "t", "x", "y", "yaw", "lat",
"wl", "blk", "cmd"} (every step of the episode, t in episode sim seconds; lat the lateral
offset from the lane centre, wl the wrong-lane cause code 0 none, 1 passing, 2 junction,
3 drift, blk the gap to an obstacle blocking the lane or null: multicam_drive.sim.drive_metrics;
cmd the route command label, an index into COMMANDS) is appended there, for trajectory plots
and the wrong-lane split.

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
from nav_msgs.msg import Path as PathMsg
from rclpy.duration import Duration
from rclpy.exceptions import InvalidParameterValueException
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import CameraInfo, Image, JointState
from std_msgs.msg import String

from multicam_drive.core.camera import CAMERA_NAMES, STEREO_NAMES
from multicam_drive.core.rig import SIM_FRAME_IDS, RigError, load_rig
from multicam_drive.drive_nodes.common import FaultLog, declare_params, run_node
from multicam_drive.drive_nodes.params import SIM_VEHICLE, help_text
from multicam_drive.drive_nodes.qos import (
    CAMERA_PUB_QOS,
    COMMAND_QOS,
    LATCHED_QOS,
    QUEUED_QOS,
    RESULT_QOS,
)
from multicam_drive.graph.wait import parse_wait_topics
from multicam_drive.msg_bridges.control import msg_to_velocity, velocity_to_msg
from multicam_drive.msg_bridges.image import numpy_to_image
from multicam_drive.msg_bridges.path import path_to_msg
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

NS = 1_000_000_000
PLAN_ACK_TIMEOUT_S = 1.0  # wall seconds a new plan may take to reach its readers

TOP_DOWN_HZ = 5.0        # top_down frames per wall second, at most


class SimVehicle(Node):
    def __init__(self):
        super().__init__('sim_vehicle')
        self.p = p = declare_params(self, SIM_VEHICLE)
        self.dt, self.mode, self.duration, self.episodes = p.dt, p.mode, p.duration, p.episodes
        self.exit_on_done, self.metrics_path = p.exit_on_done, p.metrics_path
        self.wait_subscribers = p.wait_subscribers
        self.wait_topics = parse_wait_topics(p.wait_topics, p.wait_subscribers)
        self.publish_clock, self.publish_top_down = p.publish_clock, p.publish_top_down
        self.trajectory_path, self.stereo = p.trajectory_path, p.stereo

        try:
            rig = load_rig(p.rig_file) if p.rig_file else None
        except RigError as exc:
            raise InvalidParameterValueException('rig_file', p.rig_file, str(exc)) from None
        # the frame of each camera's images and camera_info: the rig's, which perception's tf
        # lookup and rig_tf use too
        self.frame_ids = dict(SIM_FRAME_IDS) if rig is None else {
            c: rig.spec(c).frame_id for c in CAMERA_NAMES}
        # MuJoCo's EGL context belongs to this (the spinning) thread: step only from callbacks
        try:
            self.env = SimEnv(p.seed, p.scenario, p.task, p.width, p.height, p.randomize,
                              gps_noise_m=p.gps_noise_m, stereo=p.stereo,
                              obstacle_kind=p.obstacle_kind,
                              obstacle_distance=p.obstacle_distance, cameras=rig,
                              distractors=p.distractors, domain=p.domain)
        except ValueError as exc:
            if rig is None:
                raise
            # a rig MuJoCo cannot render (an off-centre or non-square calibrated K)
            raise InvalidParameterValueException('rig_file', p.rig_file, str(exc)) from None
        if rig is not None:
            self.get_logger().info(f'cameras: {rig.describe()}')
        self.faults = FaultLog(self)
        self.episode = 0
        self.t_offset = 0.0       # sim time of earlier episodes: stamps stay monotonic
        self.cmd = (0.0, 0.0)
        self.cmd_rx = None
        self.last_pub_wall = time.monotonic()
        self.top_down_wall = -1e9
        self.waiting = False
        self.steps = 0
        self.finished = False
        self.pubs_img = {c: self.create_publisher(Image, f'{c}/image_raw', CAMERA_PUB_QOS)
                         for c in CAMERA_NAMES}
        self.pubs_info = {c: self.create_publisher(CameraInfo, f'{c}/camera_info',
                                                   CAMERA_PUB_QOS) for c in CAMERA_NAMES}
        self.stereo_topics = {n: n.replace('_', '/') for n in STEREO_NAMES} if self.stereo \
            else {}          # stereo_left -> stereo/left
        for n, topic in self.stereo_topics.items():
            self.pubs_img[n] = self.create_publisher(Image, f'{topic}/image_raw', CAMERA_PUB_QOS)
            self.pubs_info[n] = self.create_publisher(CameraInfo, f'{topic}/camera_info',
                                                      CAMERA_PUB_QOS)
        self.infos = {c: self.env.camera_info(c) for c in self.pubs_img}
        self.pub_odom = self.create_publisher(Odometry, 'odom', QUEUED_QOS)
        self.pub_map = self.create_publisher(Image, 'route_map', CAMERA_PUB_QOS)
        self.pub_plan = self.create_publisher(PathMsg, 'plan', LATCHED_QOS)
        self.plan_route = None     # the route last sent on plan
        self.pub_clock = self.create_publisher(Clock, '/clock', QUEUED_QOS)
        self.pub_gt_rows = {c: self.create_publisher(Image, f'{c}/gt/bottom_pixels', RESULT_QOS)
                            for c in CAMERA_NAMES}
        self.pub_gt_steer = self.create_publisher(JointState, 'center/gt/steering', RESULT_QOS)
        self.pub_gt_int = {c: self.create_publisher(JointState, f'{c}/gt/intersection',
                                                    RESULT_QOS) for c in ('left', 'right')}
        self.pub_gt_cmd = self.create_publisher(JointState, 'gt/command', COMMAND_QOS)
        self.pub_top = self.create_publisher(Image, 'top_down', CAMERA_PUB_QOS)
        self.pub_metrics = self.create_publisher(String, 'episode_metrics', LATCHED_QOS)
        self.pub_events = self.create_publisher(String, 'events', QUEUED_QOS)
        self.create_subscription(TwistStamped if p.stamped else Twist, 'cmd_vel', self.on_cmd,
                                 COMMAND_QOS)
        self.expert = self.pub_expert = None
        if p.expert_drive:
            from multicam_drive.sim.expert import Expert

            self.expert = Expert()
            self.pub_expert = self.create_publisher(TwistStamped if p.stamped else Twist,
                                                    'cmd_vel', QUEUED_QOS)
        self.held = self.env.reset(0)     # the first observation, until subscribers match
        self.trajectory = {k: [] for k in ('t', 'x', 'y', 'yaw', 'lat', 'wl', 'blk', 'cmd')}
        self.record(self.held)
        self.watched = self.watched_publishers()
        self.hold_timer = self.create_timer(0.02, self.release_when_matched)
        self.release_when_matched()
        if self.mode == 'lockstep':
            self.create_timer(0.01, self.lockstep_watchdog)
        else:
            self.create_timer(1.0 / p.rate_hz, self.realtime_step)
        self.get_logger().info(f'seed {p.seed} {p.scenario}/{p.task}, {self.mode}, '
                               f'dt {self.dt} s')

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
        # never drive on a bad message: a rejected one counts as a zero command
        self.cmd = self.faults.guard(msg_to_velocity, msg) or (0.0, 0.0)
        self.cmd_rx = time.monotonic()
        if self.mode == 'lockstep' and self.held is None:
            self.advance(*self.cmd)

    def lockstep_watchdog(self) -> None:
        if self.held is None and time.monotonic() - self.last_pub_wall > self.p.lockstep_timeout:
            self.advance(0.0, 0.0)

    def realtime_step(self) -> None:
        fresh = self.cmd_rx is not None and time.monotonic() - self.cmd_rx <= self.p.cmd_timeout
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
        """One trajectory sample (episode sim time, pose; the lane state SimEnv.lane_state:
        lateral offset, wrong-lane cause code, gap to a lane blocker; the route command
        label) for trajectory_path."""
        for k, v in zip(('t', 'x', 'y', 'yaw'), (obs.time, *obs.pose)):
            self.trajectory[k].append(round(float(v), 5))
        lat, code, gap = self.env.lane_state
        self.trajectory['lat'].append(round(lat, 4))
        self.trajectory['wl'].append(code)
        self.trajectory['blk'].append(None if gap is None else round(gap, 3))
        self.trajectory['cmd'].append(int(obs.command))

    def finish_episode(self) -> None:
        m = self.env.metrics()
        m['episode'] = self.episode
        if self.p.rig_file:
            m['rig_file'] = self.p.rig_file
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
        if self.env.route is not self.plan_route:    # before odom: its crop needs this route
            self.plan_route = self.env.route
            self.pub_plan.publish(path_to_msg(self.plan_route.pts, make_header(stamp, 'odom'),
                                              self.plan_route.heading))
            # delivered before this step's odom: a reader that took the odom first would
            # have no plan (or the old route) for it
            self.pub_plan.wait_for_all_acked(Duration(seconds=PLAN_ACK_TIMEOUT_S))
        # odometry before the images: fusion takes the sample stamped with the frame, which
        # is then there before perception's results, live and in a recorded bag
        x, y, yaw = obs.pose
        self.pub_odom.publish(odometry_msg(x, y, yaw, obs.twist[0], obs.twist[1],
                                           make_header(stamp, 'odom')))
        for i, c in enumerate(CAMERA_NAMES):
            h = make_header(stamp, self.frame_ids[c])
            self.pubs_img[c].publish(numpy_to_image(obs.images[c], 'rgb8', header=h))
            self.pubs_info[c].publish(camera_info_msg(self.infos[c], h))
            self.pub_gt_rows[c].publish(bottom_pixels_to_msg(obs.bottom[i], h))
            if c != 'center':
                self.pub_gt_int[c].publish(intersection_to_msg(float(obs.intersection[i]), h))
        for n in self.stereo_topics:
            h = make_header(stamp, f'{n}_camera')
            self.pubs_img[n].publish(numpy_to_image(obs.images[n], 'rgb8', header=h))
            self.pubs_info[n].publish(camera_info_msg(self.infos[n], h))
        hc = make_header(stamp, self.frame_ids['center'])
        self.pub_gt_steer.publish(steering_to_msg(float(obs.steering), hc))
        self.pub_gt_cmd.publish(command_to_msg(COMMANDS[obs.command], 1.0, hc))
        hb = make_header(stamp, 'base_link')
        self.pub_map.publish(route_map_to_msg(obs.route_map, hb))
        # the map view costs a render and a frame of ~0.8 MB: only for a reader (the live
        # view subscribes while a client watches it), at most TOP_DOWN_HZ frames per wall
        # second (a lock-stepped run steps faster than anyone watches)
        if self.publish_top_down and self.pub_top.get_subscription_count() > 0 \
                and time.monotonic() - self.top_down_wall >= 1.0 / TOP_DOWN_HZ:
            self.top_down_wall = time.monotonic()
            self.pub_top.publish(numpy_to_image(self.env.top_down(), 'rgb8', header=hb))
        if self.expert is not None:      # last: the command answers this observation
            v, w = self.expert.act(self.env)
            self.pub_expert.publish(velocity_to_msg(v, w, hb if self.p.stamped else None))
        self.last_pub_wall = time.monotonic()


def main(args=None):
    # its cameras are camera-sized frames (up to 1920x1080): drive_nodes.transport's profile
    run_node(SimVehicle, args, help_text=help_text(__doc__, SIM_VEHICLE), fatal=(ValueError,),
             large_frames=True)


if __name__ == '__main__':
    main()
