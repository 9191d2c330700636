"""live_view: the driving graph in Foxglove (or Lichtblick) while it drives.

A Foxglove WebSocket server (the Foxglove SDK) on ``host``:``port`` (127.0.0.1:8765; any
other host logs a warning: everyone who reaches it sees the cameras). Open
``ws://127.0.0.1:8765`` in Foxglove and import docs/foxglove/layout.json (docs/live_view.md).

Subscribes (relative names, remap freely), each only while a client subscribes to a channel
made from it (nothing is received or converted otherwise: the graph pays nothing without a
viewer), newest message only:
  left|center|right/image           sensor_msgs/Image (perception's input)
  left|center|right/bottom_pixels   sensor_msgs/Image 32FC1 (the line drawn on the image)
  center/steering, left|right/intersection   sensor_msgs/JointState (the overlay text)
  left|center|right/scan            sensor_msgs/LaserScan (scan_from_rows:=false)
  indicators, command               sensor_msgs/JointState
  cmd_vel                           geometry_msgs/Twist (TwistStamped with stamped:=true)
  odom, plan                        nav_msgs/Odometry, nav_msgs/Path
  route_map, top_down               sensor_msgs/Image
  /diagnostics                      diagnostic_msgs/DiagnosticArray
  events, episode_metrics           std_msgs/String JSON (the simulator)
Channels (multicam_drive.core.live_view.CHANNELS): /<cam>/image, /<cam>/annotations,
  /<cam>/scan, /indicators, /decision, /command, /cmd_vel, /odom, /tf, /path, /plan,
  /route_map, /top_down, /diagnostics, /events, /episode_metrics.
Publishes: /diagnostics (clients, subscribed topics, messages sent).
Parameters (multicam_drive.drive_nodes.params.LIVE_VIEW): host, port, image_height,
  max_rate_hz (dynamic), scan_from_rows, range_max, scan_frame, stamped, mcap.

A port in use: one error line, exit status 2. Bad messages are skipped with one throttled
log line per kind of fault.
"""
from __future__ import annotations

from rclpy.callback_groups import CallbackGroup
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.serialization import deserialize_message

from multicam_drive.core.diagnostics import OK, WARN, Status
from multicam_drive.drive_nodes.common import FaultLog, declare_params, run_node
from multicam_drive.drive_nodes.diagnostics import Updater
from multicam_drive.drive_nodes.params import LIVE_VIEW, help_text
from multicam_drive.drive_nodes.qos import (
    COMMAND_QOS,
    DIAGNOSTICS_QOS,
    LATCHED_QOS,
    VIEW_QOS,
)
from multicam_drive.msg_bridges.types import msg_class

try:    # foxglove-sdk is pip-only (no rosdep key): say so in one line instead of a traceback
    from multicam_drive.view import foxglove as fv
except ModuleNotFoundError as exc:
    if exc.name != 'foxglove':
        raise
    fv = None

# How often the node compares what clients subscribe to with its ROS subscriptions (wall
# seconds): a new viewer sees data within this, and it never runs on the data path.
SYNC_PERIOD_S = 0.25
# Every subscription keeps the newest message only, serialized, and is read by one poll timer
# at max_rate_hz (POLL_PERIOD_S without a limit) instead of a callback per message: a
# lock-stepped simulation publishes faster than a viewer needs, and Python's executor costs
# more per callback than the conversion itself, so the view's CPU is bounded by its own
# rate, not the graph's. A message is decoded only when the view will send it (Feeder.due).
# Frames best effort; results and commands reliable; /diagnostics and the events a short
# queue (several nodes publish at once; each message is shown); latched topics (the plan,
# the episode metrics) transient local, so a viewer that connects late still gets them.
QOS = {'frame': VIEW_QOS, 'scan': VIEW_QOS, 'state': COMMAND_QOS, 'log': DIAGNOSTICS_QOS,
       'latched': LATCHED_QOS}
POLL_PERIOD_S = 0.01            # max_rate_hz 0: read every 10 ms
# The kinds whose every message is shown; of the others only the newest per poll
EVERY_MESSAGE = ('log', 'latched')


class Polled(CallbackGroup):
    """The live view's subscriptions: never waited on by the executor (the poll timer takes
    their messages), so a message costs one C-level take, not an executor round."""

    def can_execute(self, entity) -> bool:
        return False

    def beginning_execution(self, entity) -> bool:
        return False

    def ending_execution(self, entity) -> None:
        pass


class ServerError(RuntimeError):
    """The WebSocket server could not start (port in use, bad host)."""


class Clients:
    """The Foxglove server's listener: which clients subscribe to something (for
    /diagnostics; the subscriptions themselves are read from the channels)."""

    def __init__(self):
        self.subscriptions: dict[int, int] = {}

    def on_subscribe(self, client, channel) -> None:
        self.subscriptions[client.id] = self.subscriptions.get(client.id, 0) + 1

    def on_unsubscribe(self, client, channel) -> None:
        n = self.subscriptions.get(client.id, 0) - 1
        if n > 0:
            self.subscriptions[client.id] = n
        else:
            self.subscriptions.pop(client.id, None)


class LiveView(Node):
    def __init__(self):
        super().__init__('live_view')
        self.p = p = declare_params(self, LIVE_VIEW, on_change=self.on_params)
        self.faults = FaultLog(self)
        self.channels = fv.ViewChannels()
        self.feeder = fv.Feeder(self.channels, p.image_height, p.max_rate_hz,
                                p.scan_from_rows, p.range_max, p.scan_frame, p.stamped)
        self.viewers = Clients()
        if not fv.is_loopback(p.host):
            self.get_logger().warning(fv.open_host_warning(p.host))
        try:
            self.server = fv.start_server(self.channels, p.host, p.port, self.viewers)
        except Exception as exc:  # noqa: BLE001 - the SDK raises its own error types
            raise ServerError(f'cannot serve on {p.host}:{p.port}: {exc}') from None
        self.mcap = None
        if p.mcap:
            try:
                self.mcap = fv.open_mcap(self.channels, p.mcap)
            except Exception as exc:  # noqa: BLE001
                self.server.stop()
                raise ServerError(f'mcap {p.mcap}: {exc}') from None
        self.subs: dict[str, object] = {}
        self.polled = Polled()
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.timer = self.create_timer(SYNC_PERIOD_S, self.sync, clock=steady)
        self.poll_timer = self.create_timer(self._pace(p.max_rate_hz), self.poll, clock=steady)
        self.diagnostics = Updater(self, self.health, faults=self.faults)
        self.get_logger().info(f'live view on ws://{p.host}:{self.server.port} '
                               f'(open it in Foxglove; layout {fv.layout_path()})'
                               + (f', recording {p.mcap}' if p.mcap else ''))

    def _pace(self, rate: float) -> float:
        """The poll period for ``rate`` frames a second. The poll timer paces every channel;
        the feeder's frame limit is set to half a period so a timer tick that comes a little
        early still sends its frame."""
        period = 1.0 / rate if rate > 0 else POLL_PERIOD_S
        self.feeder.throttle.min_interval_s = 0.5 * period if rate > 0 else 0.0
        return period

    def on_params(self, changed: dict) -> None:
        if 'max_rate_hz' in changed:
            self.poll_timer.timer_period_ns = int(self._pace(changed['max_rate_hz']) * 1e9)

    def sync(self) -> None:
        """Subscribe to the ROS topics some client (or the MCAP file) wants, drop the rest."""
        wanted = self.feeder.wanted_sources()
        for topic in set(self.subs) - wanted:
            self.destroy_subscription(self.subs.pop(topic))
        for topic in wanted - set(self.subs):
            src = self.feeder.sources[topic]
            cls = msg_class(src.msg_type)
            self.subs[topic] = self.create_subscription(
                cls, topic, _never_called, QOS[src.qos], raw=True,
                callback_group=self.polled)

    def poll(self) -> None:
        """Take what arrived on each subscription since the last poll (serialized) and feed
        the newest (every one for the log and latched kinds) if the view will send it."""
        for topic, sub in list(self.subs.items()):
            taken = []
            with sub.handle:
                while (got := sub.handle.take_message(sub.msg_type, True)) is not None:
                    taken.append(got[0])
            if not taken or not self.feeder.due(topic):
                continue
            if self.feeder.sources[topic].qos not in EVERY_MESSAGE:
                taken = taken[-1:]
            for data in taken:
                self.on_msg(topic, deserialize_message(data, sub.msg_type))

    def on_msg(self, topic: str, msg) -> None:
        self.faults.guard(self.feeder.feed, topic, msg, self.get_clock().now().nanoseconds,
                          also=(ValueError,))

    def health(self) -> Status:
        clients = len(self.viewers.subscriptions)
        values = {'url': f'ws://{self.p.host}:{self.server.port}', 'clients': clients,
                  'subscribed_topics': ' '.join(sorted(self.subs)) or '-',
                  'messages_sent': sum(self.channels.sent.values())}
        if self.p.host and not fv.is_loopback(self.p.host):
            return Status(WARN, f'serving {clients} client(s), open to other machines', values)
        return Status(OK, f'serving {clients} client(s)', values)

    def close(self) -> None:
        if self.mcap is not None:
            self.mcap.close()
        self.server.stop()


def _never_called(msg) -> None:
    """The callback of a polled subscription (the executor never runs it)."""


def main(args=None):
    if fv is None:
        raise SystemExit('live_view: error: the Foxglove SDK is not installed: '
                         'pip install foxglove-sdk (docs/install.md)')
    run_node(LiveView, args, on_shutdown=lambda node: node.close(),
             help_text=help_text(__doc__, LIVE_VIEW), fatal=(ServerError,))


if __name__ == '__main__':
    main()
