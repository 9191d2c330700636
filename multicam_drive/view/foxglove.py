"""The live view's Foxglove side: channels with the standard schemas, the WebSocket server,
and the feeder that turns the driving graph's ROS messages into channel messages.

Shared by the ``live_view`` node (live, over DDS) and ``multicam-drive view --mcap`` (a
recorded bag, streamed or written to an MCAP file), so a live run and a recording show the
same channels in the same layout (docs/foxglove/layout.json). What is drawn is decided in
:mod:`multicam_drive.core.live_view`; message layouts are read through msg_bridges only.

Nothing is converted for a channel no sink wants: :meth:`Feeder.wanted_sources` lists the
ROS topics behind the channels some client (or an MCAP writer) subscribes to, and the node
subscribes to those alone.
"""
from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import foxglove
import numpy as np
from foxglove import Channel, Schema
from foxglove.channels import (
    FrameTransformsChannel,
    ImageAnnotationsChannel,
    LaserScanChannel,
    LogChannel,
    PosesInFrameChannel,
    RawImageChannel,
)
from foxglove.messages import (
    Color,
    FrameTransform,
    FrameTransforms,
    ImageAnnotations,
    LaserScan,
    Log,
    LogLevel,
    Point2,
    PointsAnnotation,
    PointsAnnotationType,
    Pose,
    PosesInFrame,
    Quaternion,
    RawImage,
    TextAnnotation,
    Timestamp,
    Vector3,
)

from multicam_drive.core import live_view as lv
from multicam_drive.core.camera import CAMERA_NAMES, CAMERA_YAWS_DEG, PinholeCamera
from multicam_drive.core.hosts import is_loopback  # noqa: F401 - the nodes' and tools' name for it
from multicam_drive.core.scan import DEFAULT_RANGE_MAX_M, Scan, ScanGeometry
from multicam_drive.msg_bridges.control import msg_to_velocity, odom_to_twist
from multicam_drive.msg_bridges.diagnostics import msg_to_statuses
from multicam_drive.msg_bridges.image import image_to_numpy, image_to_rgb8
from multicam_drive.msg_bridges.path import msg_to_odom_pose, msg_to_path
from multicam_drive.msg_bridges.results import (
    msg_to_bottom_pixels,
    msg_to_command,
    msg_to_indicators,
    msg_to_intersection,
    msg_to_steering,
    read_header,
)
from multicam_drive.msg_bridges.scan import msg_to_scan
from multicam_drive.msg_bridges.state import msg_to_json

NS = 1_000_000_000
_TYPED = {'foxglove.RawImage': RawImageChannel, 'foxglove.ImageAnnotations':
          ImageAnnotationsChannel, 'foxglove.LaserScan': LaserScanChannel,
          'foxglove.FrameTransforms': FrameTransformsChannel,
          'foxglove.PosesInFrame': PosesInFrameChannel, 'foxglove.Log': LogChannel}
# RawImage encodings Foxglove's Image panel shows as they are; anything else goes out rgb8
PASSTHROUGH_ENCODINGS = ('rgb8', 'bgr8', 'rgba8', 'bgra8', 'mono8', 'mono16')


def display_array(msg) -> tuple[np.ndarray, str]:
    """An Image message as the array and encoding a RawImage channel sends: as it is for an
    encoding Foxglove shows, else converted to rgb8."""
    if msg.encoding in PASSTHROUGH_ENCODINGS:
        return image_to_numpy(msg), msg.encoding
    return image_to_rgb8(msg), 'rgb8'


def open_host_warning(host: str) -> str:
    """What the view says when it serves ``host``, reachable from other machines."""
    return (f'host {host}: the live view is open to other machines; anyone who reaches this '
            "port sees the cameras and the robot's position")


def _stamp(ns: int) -> Timestamp:
    return Timestamp(sec=int(ns // NS), nsec=int(ns % NS))


_COLORS: dict[tuple, Color] = {}


def _color(c) -> Color:
    """Foxglove's Color of an RGBA tuple, made once per colour (the line has one per column,
    15 times a second per camera)."""
    color = _COLORS.get(c)
    if color is None:
        color = _COLORS[c] = Color(r=c[0], g=c[1], b=c[2], a=c[3])
    return color


class ViewChannels:
    """Every channel of :data:`multicam_drive.core.live_view.CHANNELS` in one Foxglove
    context, and one method per kind of message."""

    def __init__(self, context: foxglove.Context | None = None):
        self.context = context if context is not None else foxglove.Context()
        self.by_topic: dict[str, object] = {}
        for topic, (schema, _) in lv.CHANNELS.items():
            if schema == 'json':
                name, js = lv.JSON_SCHEMAS[topic]
                self.by_topic[topic] = Channel(
                    topic, message_encoding='json', context=self.context,
                    schema=Schema(name=name, encoding='jsonschema',
                                  data=json.dumps(js).encode()))
            else:
                self.by_topic[topic] = _TYPED[schema](topic, context=self.context)
        self.sent: dict[str, int] = dict.fromkeys(lv.CHANNELS, 0)

    def wanted(self, topic: str) -> bool:
        """Some sink (a client's subscription, an MCAP writer) takes ``topic``."""
        return self.by_topic[topic].has_sinks()

    def _log(self, topic: str, msg, log_ns: int) -> None:
        self.by_topic[topic].log(msg, log_time=int(log_ns))
        self.sent[topic] += 1

    def image(self, topic: str, ns: int, frame_id: str, arr: np.ndarray, encoding: str
              ) -> None:
        a = np.ascontiguousarray(arr)
        h, w = a.shape[:2]
        self._log(topic, RawImage(timestamp=_stamp(ns), frame_id=frame_id, width=w, height=h,
                                  encoding=encoding, step=int(a.strides[0]),
                                  data=a.tobytes()), ns)

    def annotations(self, camera: str, ns: int, line: lv.LinePoints, horizon_y: float,
                    width: int, text: str) -> None:
        t = _stamp(ns)
        pts = [Point2(x=float(x), y=float(y)) for x, y in line.points]
        thickness = max(1.0, width / 160.0)
        horizon = PointsAnnotation(timestamp=t, type=PointsAnnotationType.LineList,
                                   points=[Point2(x=0.0, y=horizon_y),
                                           Point2(x=float(width), y=horizon_y)],
                                   outline_color=_color(lv.BLUE), thickness=thickness)
        bottom = PointsAnnotation(timestamp=t, type=PointsAnnotationType.LineStrip,
                                  points=pts, outline_colors=[_color(c) for c in line.colors],
                                  outline_color=_color(lv.RED), thickness=2 * thickness)
        texts = [TextAnnotation(timestamp=t, position=Point2(x=4.0, y=4.0), text=text,
                                font_size=max(10.0, width / 14.0),
                                text_color=_color(lv.WHITE),
                                background_color=Color(r=0.0, g=0.0, b=0.0, a=0.6))
                 ] if text else []
        self._log(f'/{camera}/annotations',
                  ImageAnnotations(points=[horizon, bottom], texts=texts), ns)

    def scan(self, camera: str, ns: int, frame_id: str, scan: Scan) -> None:
        n = len(scan.ranges)
        # Foxglove draws +inf (free to the horizon) as nothing; range_max shows the free
        # directions as the edge of what the camera sees
        ranges = np.where(np.isfinite(scan.ranges), scan.ranges, scan.range_max)
        self._log(f'/{camera}/scan', LaserScan(
            timestamp=_stamp(ns), frame_id=frame_id,
            pose=Pose(position=Vector3(x=0.0, y=0.0, z=0.0),
                      orientation=Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)),
            start_angle=float(scan.angle_min),
            end_angle=float(scan.angle_min + scan.angle_increment * max(n - 1, 0)),
            ranges=ranges.astype(float).tolist(),
            intensities=np.asarray(scan.intensities, float).tolist()), ns)

    def json(self, topic: str, ns: int, payload: dict) -> None:
        self._log(topic, payload, ns)

    def transform(self, ns: int, parent: str, child: str, x: float, y: float, yaw: float
                  ) -> None:
        qx, qy, qz, qw = lv.yaw_quaternion(yaw)
        self._log('/tf', FrameTransforms(transforms=[FrameTransform(
            timestamp=_stamp(ns), parent_frame_id=parent, child_frame_id=child,
            translation=Vector3(x=x, y=y, z=0.0),
            rotation=Quaternion(x=qx, y=qy, z=qz, w=qw))]), ns)

    def poses(self, topic: str, ns: int, frame_id: str, poses) -> None:
        out = []
        for x, y, yaw in poses:
            qx, qy, qz, qw = lv.yaw_quaternion(yaw)
            out.append(Pose(position=Vector3(x=float(x), y=float(y), z=0.0),
                            orientation=Quaternion(x=qx, y=qy, z=qz, w=qw)))
        self._log(topic, PosesInFrame(timestamp=_stamp(ns), frame_id=frame_id, poses=out), ns)

    def log(self, topic: str, ns: int, level: str, name: str, message: str) -> None:
        self._log(topic, Log(timestamp=_stamp(ns), level=getattr(LogLevel, level),
                             message=message, name=name), ns)


@dataclass(frozen=True)
class Source:
    """One ROS topic the view reads (relative name), its message type (a dotted import
    path), the QoS kind ('frame': images, 'scan', 'state': the newest result, 'log': each
    message, 'latched'), and the channels made from it."""

    topic: str
    msg_type: str
    qos: str
    channels: tuple[str, ...]


def sources(scan_from_rows: bool = False, stamped: bool = False) -> tuple[Source, ...]:
    """The ROS topics the view reads. ``scan_from_rows``: the scans are drawn from the
    bottom pixels with :class:`multicam_drive.core.scan.ScanGeometry` (for a graph without
    perception, which publishes the scans otherwise: the oracle simulator graph)."""
    img = 'sensor_msgs.msg.Image'
    js = 'sensor_msgs.msg.JointState'
    out = []
    for c in CAMERA_NAMES:
        head = 'center/steering' if c == 'center' else f'{c}/intersection'
        rows_for = (f'/{c}/annotations',) + ((f'/{c}/scan',) if scan_from_rows else ())
        out += [Source(f'{c}/image', img, 'frame', (f'/{c}/image', f'/{c}/annotations')),
                Source(f'{c}/bottom_pixels', img, 'state', rows_for),
                Source(head, js, 'state', (f'/{c}/annotations',))]
        if not scan_from_rows:
            out.append(Source(f'{c}/scan', 'sensor_msgs.msg.LaserScan', 'scan',
                              (f'/{c}/scan',)))
    out += [
        Source('indicators', js, 'state', ('/indicators', '/decision')),
        Source('command', js, 'state', ('/command',)),
        Source('cmd_vel', 'geometry_msgs.msg.TwistStamped' if stamped else
               'geometry_msgs.msg.Twist', 'state', ('/cmd_vel',)),
        Source('odom', 'nav_msgs.msg.Odometry', 'state', ('/odom', '/tf', '/path')),
        Source('plan', 'nav_msgs.msg.Path', 'latched', ('/plan',)),
        Source('route_map', img, 'frame', ('/route_map',)),
        Source('top_down', img, 'frame', ('/top_down',)),
        Source('/diagnostics', 'diagnostic_msgs.msg.DiagnosticArray', 'log',
               ('/diagnostics',)),
        Source('events', 'std_msgs.msg.String', 'log', ('/events',)),
        Source('episode_metrics', 'std_msgs.msg.String', 'latched', ('/episode_metrics',)),
    ]
    return tuple(out)


class Feeder:
    """ROS messages in, channel messages out. ``feed(source_topic, msg, now_ns)``; a bad
    message raises BridgeError (the caller's reject guard logs it) and sends nothing.

    ``image_height``: the model input height the bottom-pixel rows refer to;
    ``max_rate_hz``: frames (images, annotations, scans, maps, the path) per channel and
    wall second, newer ones dropped in between (0: all); ``clock``: wall seconds."""

    def __init__(self, channels: ViewChannels, image_height: int = 128,
                 max_rate_hz: float = 15.0, scan_from_rows: bool = False,
                 range_max: float = DEFAULT_RANGE_MAX_M, scan_frame: str = 'base_link',
                 stamped: bool = False, clock: Callable[[], float] | None = None):
        self.ch = channels
        self.image_height = int(image_height)
        self.throttle = lv.Throttle(1.0 / max_rate_hz if max_rate_hz > 0 else 0.0)
        self.path_throttle = lv.Throttle(0.5 if max_rate_hz > 0 else 0.0)
        self.scan_from_rows = bool(scan_from_rows)
        self.range_max = float(range_max)
        self.scan_frame = scan_frame
        self.sources = {s.topic: s for s in sources(scan_from_rows, stamped)}
        self.clock = clock or time.monotonic
        self.trail = lv.Trail()
        self.heads: dict[str, float] = {}
        self.image_size: dict[str, tuple[int, int]] = {}
        self.geometry: dict[str, ScanGeometry] = {}
        self._handlers = {'indicators': self._indicators, 'command': self._command,
                          'cmd_vel': self._cmd_vel, 'odom': self._odom, 'plan': self._plan,
                          'route_map': self._map_image, 'top_down': self._map_image,
                          '/diagnostics': self._diagnostics, 'events': self._events,
                          'episode_metrics': self._metrics}

    def wanted_sources(self) -> set[str]:
        """The ROS topics behind the channels some sink takes now."""
        return {t for t, s in self.sources.items() if any(self.ch.wanted(c) for c in s.channels)}

    def due(self, topic: str) -> bool:
        """Would a message on source ``topic`` be used now? For the frame sources (images,
        scans, maps) only while a channel made from it is wanted and its frame interval has
        passed, so a reader can skip even decoding a frame that would be dropped."""
        src = self.sources[topic]
        if src.qos not in ('frame', 'scan'):
            return any(self.ch.wanted(c) for c in src.channels)
        camera = topic.partition('/')[0]
        if camera in CAMERA_NAMES and src.qos == 'frame' and camera not in self.image_size:
            return True                 # the first frame gives the annotations their size
        now = self.clock()
        return any(self.ch.wanted(c) and self.throttle.peek(c, now) for c in src.channels
                   if c != f'/{camera}/annotations')

    def _due(self, key: str) -> bool:
        return self.ch.wanted(key) and self.throttle.ready(key, self.clock())

    def feed(self, topic: str, msg, now_ns: int) -> None:
        if not any(self.ch.wanted(c) for c in self.sources[topic].channels):
            return                      # nobody watches: not even decoded
        camera, _, leaf = topic.partition('/')
        if camera in CAMERA_NAMES:
            {'image': self._image, 'bottom_pixels': self._rows, 'steering': self._head,
             'intersection': self._head, 'scan': self._scan}[leaf](camera, msg)
        else:
            self._handlers[topic](topic, msg, now_ns)

    # -- cameras
    def _image(self, camera: str, msg) -> None:
        self.image_size[camera] = (int(msg.width), int(msg.height))
        key = f'/{camera}/image'
        if not self._due(key):
            return
        stamp = read_header(msg.header, 'image.header')
        arr, encoding = display_array(msg)
        self.ch.image(key, stamp.ns, stamp.frame_id, arr, encoding)

    def _rows(self, camera: str, msg) -> None:

        want_ann = self._due(f'/{camera}/annotations')
        want_scan = self.scan_from_rows and self._due(f'/{camera}/scan')
        if not (want_ann or want_scan):
            return
        stamp, rows = msg_to_bottom_pixels(msg, self.image_height)
        if want_ann:
            w, h = self.image_size.get(camera, (len(rows), self.image_height))
            line = lv.bottom_line(rows, self.image_height, w, h)
            self.ch.annotations(camera, stamp.ns, line, lv.horizon_y(self.image_height, h), w,
                                lv.head_text(camera, self.heads.get(camera)))
        if want_scan:
            geo = self.geometry.get(camera)
            if geo is None or geo.camera.width != len(rows):
                geo = self.geometry[camera] = ScanGeometry(PinholeCamera(
                    width=len(rows), height=self.image_height,
                    yaw_deg=CAMERA_YAWS_DEG[camera]), self.range_max)
            self.ch.scan(camera, stamp.ns, self.scan_frame, geo.scan(rows))

    def _head(self, camera: str, msg) -> None:

        _, value = (msg_to_steering if camera == 'center' else msg_to_intersection)(msg)
        self.heads[camera] = value

    def _scan(self, camera: str, msg) -> None:

        if self._due(f'/{camera}/scan'):
            stamp, scan = msg_to_scan(msg)
            self.ch.scan(camera, stamp.ns, stamp.frame_id or self.scan_frame, scan)

    # -- the rest
    def _indicators(self, topic: str, msg, now_ns: int) -> None:

        stamp, ind, dec = msg_to_indicators(msg)
        if self.ch.wanted('/indicators'):
            self.ch.json('/indicators', stamp.ns, lv.indicator_values(ind, dec))
        if self.ch.wanted('/decision'):
            self.ch.json('/decision', stamp.ns, lv.decision_message(ind, dec))

    def _command(self, topic: str, msg, now_ns: int) -> None:

        stamp, command, confidence = msg_to_command(msg)
        self.ch.json('/command', stamp.ns, {'command': command, 'confidence': confidence})

    def _cmd_vel(self, topic: str, msg, now_ns: int) -> None:

        v, w = msg_to_velocity(msg)
        self.ch.json('/cmd_vel', now_ns, {'linear_x': v, 'angular_z': w})

    def _odom(self, topic: str, msg, now_ns: int) -> None:
        pose = msg_to_odom_pose(msg)
        _, v, w = odom_to_twist(msg)
        ns, frame = pose.stamp.ns, pose.stamp.frame_id
        if self.ch.wanted('/odom'):
            self.ch.json('/odom', ns, {'x': pose.x, 'y': pose.y, 'yaw': pose.yaw, 'v': v,
                                       'w': w})
        if self.ch.wanted('/tf'):
            self.ch.transform(ns, frame, pose.child_frame_id or 'base_link', pose.x, pose.y,
                              pose.yaw)
        changed = self.trail.add(pose.x, pose.y, pose.yaw)
        if changed and self.ch.wanted('/path') and self.path_throttle.ready('/path',
                                                                             self.clock()):
            self.ch.poses('/path', ns, frame, list(self.trail.points))

    def _plan(self, topic: str, msg, now_ns: int) -> None:

        stamp, xy = msg_to_path(msg)
        step = max(1, len(xy) // 2000)       # 5 cm apart: every n-th keeps the message small
        xy = xy[::step]
        d = np.diff(xy, axis=0, append=xy[-1:] + (xy[-1:] - xy[-2:-1] if len(xy) > 1 else 0))
        yaw = np.arctan2(d[:, 1], d[:, 0])
        self.ch.poses('/plan', stamp.ns, stamp.frame_id,
                      [(x, y, a) for (x, y), a in zip(xy.tolist(), yaw.tolist())])

    def _map_image(self, topic: str, msg, now_ns: int) -> None:
        key = f'/{topic}'
        if not self._due(key):
            return
        stamp = read_header(msg.header, f'{topic}.header')
        arr, encoding = display_array(msg)
        self.ch.image(key, stamp.ns or now_ns, stamp.frame_id, arr, encoding)

    def _diagnostics(self, topic: str, msg, now_ns: int) -> None:

        stamp, statuses = msg_to_statuses(msg)
        for st in statuses:
            self.ch.log('/diagnostics', stamp.ns or now_ns, lv.diagnostic_level_name(st.level),
                        st.name, lv.diagnostic_line(st.name, st.level, st.message, st.values))

    def _events(self, topic: str, msg, now_ns: int) -> None:

        event = msg_to_json(msg)
        self.ch.log('/events', now_ns, 'Warning', 'sim_vehicle',
                    ', '.join(f'{k}={v}' for k, v in sorted(event.items())))

    def _metrics(self, topic: str, msg, now_ns: int) -> None:

        self.ch.json('/episode_metrics', now_ns, msg_to_json(msg))


def start_server(channels: ViewChannels, host: str = '127.0.0.1', port: int = 8765,
                 listener=None, name: str = 'multicam_drive live view'):
    """The WebSocket server on ``channels``' context. A small per-client backlog: a client
    that reads slower than the graph publishes loses old messages instead of building a
    queue in this process."""
    return foxglove.start_server(name=name, host=host, port=port, context=channels.context,
                                 server_listener=listener, message_backlog_size=64)


def layout_path() -> Path:
    """The shipped Foxglove layout (share/multicam_drive/foxglove/layout.json, or the
    checkout's docs/foxglove/layout.json)."""
    from multicam_drive.share import share_dir

    return share_dir('foxglove') / 'layout.json'


def open_mcap(channels: ViewChannels, path: str):
    """An MCAP writer taking every channel of ``channels`` (close it to finish the file).
    An existing file is refused, so a run never overwrites an earlier recording."""
    return foxglove.open_mcap(path, allow_overwrite=False, context=channels.context)
