"""camera_ingest: one camera -> model-size rgb8 images (run one per camera, in a namespace
left | center | right).

Source (parameter ``source``):
  topic (default)  subscribes image_raw (sensor_msgs/Image, any encoding msg_bridges
                   converts) or, with transport:=compressed, image_raw/compressed
                   (sensor_msgs/CompressedImage) — image_transport's convention: the
                   compressed topic is the remapped image_raw name + /compressed, so
                   -r image_raw:=/left_camera/image_raw reads
                   /left_camera/image_raw/compressed; stamp and frame_id are kept.
                   Reliable, depth 1 (drive_nodes.transport: large frames arrive whole):
                   only the newest frame is processed, a flood never builds a queue.
  /dev/videoN      a V4L2 device
  <file>           a video file (paced at rate_hz, or the file's rate when rate_hz is 0)
  <folder>         an image folder: sorted files played at rate_hz, loop:=true repeats
  camera_info_raw  topic source: the driver's sensor_msgs/CameraInfo (remap it to the
                   driver's camera_info); republished as camera_info, see below
  Local sources: a capture thread writes a latest-only slot, a timer publishes the newest
  frame; stamp = capture time on the node clock, frame_id = the frame_id parameter; frames
  overwritten before publishing are counted as dropped (in /diagnostics).
Publishes:
  image         sensor_msgs/Image rgb8, width x height (optional centre crop to that aspect
                first, then cv2.INTER_AREA resize)
  camera_info   sensor_msgs/CameraInfo of each image (topic source, once camera_info_raw
                arrived): the image's header, K and P scaled to it (docs/rig.md)
  /diagnostics  diagnostic_msgs/DiagnosticArray  frames in / out / dropped, rejected frames
                (dropped: frames overwritten before they were used, by design: a local
                source's latest-only slot, or the topic source's depth-1 reader while the
                node was busy, the same count as frames_skipped); topic source also
                frames_arrived / frames_skipped / lost_in_transport
                (drive_nodes.transport.camera_counts): frames that reached the callback /
                were overwritten while busy (n/a under the EventsExecutor, which cannot
                deliver message info) / DDS reported lost on the way (0 with a reliable
                subscription; never part of dropped)
Parameters (multicam_drive.drive_nodes.params.CAMERA_INGEST): source, transport (raw |
  compressed), width (160), height (128), crop (false), rate_hz (30), loop (false),
  frame_id (camera; may change while running).

Bad frames (unsupported encoding, truncated data, undecodable JPEG, unreadable file) are
skipped with one throttled log line per kind of fault.
"""
from __future__ import annotations

from rclpy.exceptions import InvalidParameterValueException
from rclpy.node import Node
from sensor_msgs.msg import CompressedImage, Image

from multicam_drive.core.diagnostics import WARN, Status, age_text, freshness
from multicam_drive.core.sources import (
    CaptureThread,
    LatestSlot,
    SourceError,
    open_source,
    prepare_frame,
)
from multicam_drive.drive_nodes.common import FaultLog, declare_params, run_node
from multicam_drive.drive_nodes.diagnostics import Updater
from multicam_drive.drive_nodes.params import CAMERA_INGEST, help_text
from multicam_drive.drive_nodes.qos import CAMERA_PUB_QOS
from multicam_drive.drive_nodes.rig_source import CameraInfoRelay
from multicam_drive.drive_nodes.transport import CameraSubscription, camera_counts
from multicam_drive.msg_bridges.image import compressed_to_rgb8, image_to_rgb8, numpy_to_image
from multicam_drive.msg_bridges.results import make_header, read_header

NS = 1_000_000_000


class CameraIngest(Node):
    def __init__(self):
        super().__init__('camera_ingest')
        self.p = p = declare_params(self, CAMERA_INGEST)
        self.source_spec = p.source
        self.width, self.height, self.crop = p.width, p.height, p.crop
        self.faults = FaultLog(self)
        self.frames_in = 0
        self.frames_out = 0
        self.last_out: int | None = None
        self.capture: CaptureThread | None = None
        self.slot: LatestSlot | None = None
        # reliable: perception's camera subscription is reliable (drive_nodes.transport)
        self.pub = self.create_publisher(Image, 'image', CAMERA_PUB_QOS)
        self.camera: CameraSubscription | None = None
        self.info_relay: CameraInfoRelay | None = None
        if self.source_spec == 'topic':
            self.info_relay = CameraInfoRelay(self, self.width, self.height, self.crop,
                                              self.faults)
            if p.transport == 'compressed':
                # image_transport: <base topic after remapping>/compressed
                topic = self.resolve_topic_name('image_raw') + '/compressed'
                self.camera = CameraSubscription(self, CompressedImage, topic,
                                                 self.on_compressed)
            else:
                self.camera = CameraSubscription(self, Image, 'image_raw', self.on_image)
        else:
            try:
                source = open_source(self.source_spec, p.rate_hz, p.loop)
            except SourceError as exc:
                raise InvalidParameterValueException('source', self.source_spec,
                                                     str(exc)) from None
            self.slot = LatestSlot()
            self.capture = CaptureThread(
                source, self.slot, lambda: self.get_clock().now().nanoseconds,
                transform=lambda rgb: prepare_frame(rgb, self.width, self.height, self.crop),
                on_fault=self.faults.report)
            poll_hz = min(500.0, max(50.0, 4.0 * p.rate_hz))
            self.create_timer(1.0 / poll_hz, self.publish_latest)
            self.capture.start()
            self.get_logger().info(f'playing {self.source_spec}')
        self.diagnostics = Updater(self, self.health, faults=self.faults)

    def _publish(self, rgb, header) -> None:
        self.pub.publish(numpy_to_image(rgb, 'rgb8', header))
        self.frames_out += 1
        self.last_out = self.get_clock().now().nanoseconds

    def _decode(self, convert, msg):
        read_header(msg.header, 'image_raw.header')
        if self.crop:
            return prepare_frame(convert(msg), self.width, self.height, crop=True)
        return convert(msg, self.width, self.height)

    def _convert(self, convert, msg) -> None:
        self.frames_in += 1
        rgb = self.faults.guard(self._decode, convert, msg, also=(SourceError,))
        if rgb is not None:
            self._publish(rgb, msg.header)
            if self.info_relay is not None:
                self.info_relay.publish(msg.header, (msg.width, msg.height)
                                        if isinstance(msg, Image) else None)

    def on_image(self, msg: Image) -> None:
        self._convert(image_to_rgb8, msg)

    def on_compressed(self, msg: CompressedImage) -> None:
        self._convert(compressed_to_rgb8, msg)

    def publish_latest(self) -> None:
        item = self.slot.take()
        if item is None:
            return
        rgb, stamp = item
        self.frames_in = self.slot.written
        self._publish(rgb, make_header(stamp, self.p.frame_id))

    def health(self) -> Status:
        now = self.get_clock().now().nanoseconds
        age = None if self.last_out is None else (now - self.last_out) / NS
        if self.capture is not None and self.capture.ended:
            level, text = WARN, f'source {self.source_spec} ended'
        else:
            fresh = freshness(age, 2.0, 'publishing', 'no frames')
            level, text = fresh.level, fresh.message
        # one count of the frames overwritten before use: the slot's, or the camera
        # subscription's (lost frames are its lost_in_transport, not dropped)
        counts = {} if self.camera is None else camera_counts([self.camera])
        return Status(level, text, {
            'source': self.source_spec, 'frames_in': self.frames_in,
            'frames_out': self.frames_out,
            'dropped': self.slot.dropped if self.slot is not None else counts['frames_skipped'],
            **counts, 'last_frame_age_s': age_text(age)})

    def destroy_node(self):
        if self.capture is not None:
            self.capture.stop()
        return super().destroy_node()


def main(args=None):
    run_node(CameraIngest, args, help_text=help_text(__doc__, CAMERA_INGEST), driver_frames=True)


if __name__ == '__main__':
    main()
