"""perception: camera images -> bottom pixels, steering / intersection, a LaserScan.

One camera per process (role left | center | right, subscribes ``image``), or all three in
one process with one batched inference per stamp-matched triple (role all).

Subscribes (relative names):
  image                                    sensor_msgs/Image, any encoding msg_bridges
                                           converts, any size (resized to the model size)
  camera_info                              sensor_msgs/CameraInfo of the images: their
                                           intrinsics (scaled to the model size) for the
                                           scan (docs/rig.md); without one, the rig's
  role all: left/image, center/image, right/image and left/camera_info, ...
Publishes (with the image's header; role all: prefixed left/ center/ right/):
  bottom_pixels  sensor_msgs/Image 32FC1 1xW   bottom-pixel row per column (all roles)
  surprise       sensor_msgs/Image 32FC1 1xW   center camera with attention_model: how
                                               unexpected each column is (obstacle cue)
  steering       sensor_msgs/JointState        center camera
  intersection   sensor_msgs/JointState        side cameras
  scan           sensor_msgs/LaserScan         bottom pixels as ranges (flat ground), angles
                                               in scan_frame, +inf = free to the horizon
  debug_image    sensor_msgs/Image rgb8        with debug:=true: the frame with the
                                               bottom-pixel line and the head outputs
  /diagnostics   diagnostic_msgs/DiagnosticArray  per-frame inference time, counts
Parameters (multicam_drive.drive_nodes.params.PERCEPTION): role (center), model (default
  models/weights/perception.onnx), threads (1), runtime (auto: the fastest installed,
  multicam_drive.models.runtime.resolve_runtime; named in the start-up line),
  stamp_tolerance (s, role all), scan_frame (base_link), range_max (m), debug (false),
  rig_file ('' = none) and use_tf (true: tf when tf2_ros is importable) for the cameras'
  extrinsics (drive_nodes.rig_source);
  range_max may change while running (scan_frame is the frame the rig is looked up in, so it
  is fixed at start-up).

attention_model (an alvinn ONNX file; '' = off): the center camera's steering comes from a
second inference on the image filtered by the expectation that net formed from the previous
frame (forgotten after a 0.5 s stamp gap); the bottom pixels always come from the original
image, since for obstacles the unexpected is what matters.

A missing or unloadable model file: one error line naming the file, exit status 2. Bad images
are skipped with one throttled log line per kind of fault.
"""
from __future__ import annotations

import time
from collections import deque
from functools import partial

import numpy as np
from rclpy.node import Node
from sensor_msgs.msg import CameraInfo, Image, JointState, LaserScan

from multicam_drive.core.alvinn import ImageAttention
from multicam_drive.core.camera import CAMERA_NAMES, PinholeCamera
from multicam_drive.core.diagnostics import Status, age_text, freshness, timing_values
from multicam_drive.core.e2e import ALVINN_POLICIES
from multicam_drive.core.overlay import draw_overlay
from multicam_drive.core.scan import ScanGeometry
from multicam_drive.core.sources import TripleMatcher
from multicam_drive.drive_nodes.common import FaultLog, declare_params, run_node
from multicam_drive.drive_nodes.diagnostics import Updater
from multicam_drive.drive_nodes.params import PERCEPTION, help_text
from multicam_drive.drive_nodes.qos import RESULT_QOS, SENSOR_QOS
from multicam_drive.drive_nodes.rig_source import RigSource
from multicam_drive.drive_nodes.transport import CameraSubscription, camera_counts
from multicam_drive.models.errors import ModelFileError
from multicam_drive.models.runtime import PerceptionRuntime, PolicyRuntime
from multicam_drive.msg_bridges.image import image_to_rgb8, numpy_to_image
from multicam_drive.msg_bridges.results import (
    bottom_pixels_to_msg,
    intersection_to_msg,
    make_header,
    read_header,
    steering_to_msg,
    surprise_to_msg,
)
from multicam_drive.msg_bridges.scan import scan_to_msg

NS = 1_000_000_000


class Camera:
    """Publishers and scan geometry of one camera."""

    def __init__(self, node: Node, name: str, prefix: str, geometry: ScanGeometry,
                 debug: bool):
        self.name = name
        self.geometry = geometry
        self.rows_pub = node.create_publisher(Image, prefix + 'bottom_pixels', RESULT_QOS)
        topic = 'steering' if name == 'center' else 'intersection'
        self.head_pub = node.create_publisher(JointState, prefix + topic, RESULT_QOS)
        self.scan_pub = node.create_publisher(LaserScan, prefix + 'scan', SENSOR_QOS)
        self.debug_pub = (node.create_publisher(Image, prefix + 'debug_image', SENSOR_QOS)
                          if debug else None)
        self.surprise_pub = (node.create_publisher(Image, prefix + 'surprise', RESULT_QOS)
                             if name == 'center' else None)

    def geometry_for(self, camera: PinholeCamera) -> ScanGeometry:
        """The scan geometry of ``camera`` (rebuilt only when the rig or camera_info moved it)."""
        if camera != self.geometry.camera:
            self.geometry = ScanGeometry(camera, self.geometry.range_max)
        return self.geometry


class Perception(Node):
    def __init__(self):
        super().__init__('perception')
        self.p = p = declare_params(self, PERCEPTION, on_change=self.on_params)
        self.role = p.role
        self.runtime = PerceptionRuntime(p.model or None, p.threads, p.runtime)
        self.width, self.height = self.runtime.width, self.runtime.height
        self.faults = FaultLog(self)
        self.frames = 0
        self.infer_ms: deque[float] = deque(maxlen=200)
        self.last_rx: int | None = None
        names = CAMERA_NAMES if self.role == 'all' else (self.role,)
        self.attention = self._attention(p.attention_model) if 'center' in names else None
        self.attention_ms: deque[float] = deque(maxlen=200)
        self.rig = RigSource(self, names, self.width, self.height, self.faults, p.rig_file,
                             p.use_tf, p.scan_frame)
        self.cams: dict[str, Camera] = {}
        for name in names:
            prefix = f'{name}/' if self.role == 'all' else ''
            self.cams[name] = Camera(self, name, prefix,
                                     ScanGeometry(self.rig.camera(name), p.range_max), p.debug)
            self.create_subscription(CameraInfo, prefix + 'camera_info',
                                     partial(self.rig.on_camera_info, name), SENSOR_QOS)
        if self.role == 'all':
            self.matcher = TripleMatcher(CAMERA_NAMES, int(round(p.stamp_tolerance * NS)))
            # qos.CAMERA_SUB_QOS: newest frame only, whole (drive_nodes.transport)
            self.camera_subs = [CameraSubscription(self, Image, f'{name}/image',
                                                   partial(self.on_triple_part, name))
                                for name in names]
        else:
            self.camera_subs = [CameraSubscription(self, Image, 'image', self.on_image)]
        self.diagnostics = Updater(self, self.health, faults=self.faults)
        self.get_logger().info(f'role {self.role}: {self.runtime.path} '
                               f'({self.width}x{self.height}) on {self.runtime.runtime}'
                               + (' (auto)' if p.runtime == 'auto' else '')
                               + (f'; center steering through the attention filter of '
                                  f'{p.attention_model}' if self.attention is not None else ''))

    def _attention(self, path: str) -> ImageAttention | None:
        if not path:
            return None
        rt = PolicyRuntime(path, self.p.threads, runtime=self.p.runtime)
        if rt.policy not in ALVINN_POLICIES:
            raise ModelFileError(f'{path}: attention_model holds policy {rt.policy!r}, '
                                 f'expected one of {", ".join(ALVINN_POLICIES)}')
        return ImageAttention(lambda x: rt.run_all(x[None, None])['expected'][0, 0])

    def on_params(self, changed: dict) -> None:
        if 'range_max' in changed:
            for cam in self.cams.values():
                cam.geometry = ScanGeometry(cam.geometry.camera, changed['range_max'])

    def _rgb(self, msg: Image) -> np.ndarray:
        read_header(msg.header, 'image.header')
        return image_to_rgb8(msg, self.width, self.height)

    def _decode(self, msg: Image) -> np.ndarray | None:
        return self.faults.guard(self._rgb, msg)

    def on_image(self, msg: Image) -> None:
        rgb = self._decode(msg)
        if rgb is not None:
            self.process([self.role], [msg], [rgb])

    def on_triple_part(self, name: str, msg: Image) -> None:
        rgb = self._decode(msg)
        if rgb is None:
            return
        stamp = msg.header.stamp.sec * NS + msg.header.stamp.nanosec
        triple = self.matcher.add(name, stamp, (msg, rgb))
        if triple is not None:
            self.process(list(CAMERA_NAMES), [triple[n][1][0] for n in CAMERA_NAMES],
                         [triple[n][1][1] for n in CAMERA_NAMES])

    def process(self, names: list[str], msgs: list[Image], rgbs: list[np.ndarray]) -> None:
        t0 = time.perf_counter()
        batch, surprise = rgbs, None
        if self.attention is not None and 'center' in names:
            i = names.index('center')
            stamp = read_header(msgs[i].header).ns
            res = self.faults.guard(self.attention.step, rgbs[i], stamp, also=(ValueError,),
                                    kind='attention', on_reject=self.attention.reset)
            if res is not None:                    # else steer on the original image
                filtered, surprise = res
                batch = [*rgbs, filtered]          # the steering head's input: the last
            self.attention_ms.append((time.perf_counter() - t0) * 1e3)
        out = self.runtime.infer(np.stack(batch))
        self.infer_ms.append((time.perf_counter() - t0) * 1e3)
        self.frames += 1
        self.last_rx = self.get_clock().now().nanoseconds
        for i, (name, msg) in enumerate(zip(names, msgs)):
            cam = self.cams[name]
            header = msg.header
            rows = out.bottom_rows[i]
            cam.rows_pub.publish(bottom_pixels_to_msg(rows, header))
            if name == 'center':
                head = float(out.steering[len(rgbs) if len(batch) > len(rgbs) else i])
                cam.head_pub.publish(steering_to_msg(head, header))
                if surprise is not None:
                    cam.surprise_pub.publish(surprise_to_msg(surprise, header))
            else:
                head = float(out.p_intersection[i])
                cam.head_pub.publish(intersection_to_msg(head, header))
            # the scan costs about half an inference: only build it for a listener
            if cam.scan_pub.get_subscription_count() > 0:
                geometry = cam.geometry_for(self.rig.camera(name, (msg.width, msg.height)))
                scan = geometry.scan(rows, out.bottom_confidence[i])
                scan_header = make_header(header.stamp.sec * NS + header.stamp.nanosec,
                                          self.p.scan_frame)
                cam.scan_pub.publish(scan_to_msg(scan, scan_header))
            if cam.debug_pub is not None and cam.debug_pub.get_subscription_count() > 0:
                img = draw_overlay(rgbs[i], rows,
                                   steering=head if name == 'center' else None,
                                   p_intersection=None if name == 'center' else head)
                cam.debug_pub.publish(numpy_to_image(img, 'rgb8', header))

    def health(self) -> Status:
        now = self.get_clock().now().nanoseconds
        age = None if self.last_rx is None else (now - self.last_rx) / NS
        st = freshness(age, 2.0, f'inferring ({self.role})', 'no images: nothing inferred')
        values = {'role': self.role, 'model': str(self.runtime.path),
                  'runtime': self.runtime.runtime, 'frames': self.frames,
                  **timing_values(self.infer_ms), 'last_frame_age_s': age_text(age),
                  **(timing_values(self.attention_ms, 'attention_ms', ('mean',))
                     if self.attention is not None else {}),
                  **camera_counts(self.camera_subs)}
        if self.role == 'all':
            values['approximate_matches'] = self.matcher.approximate
        return Status(st.level, st.message, values)


def main(args=None):
    run_node(Perception, args, help_text=help_text(__doc__, PERCEPTION), fatal=(ModelFileError,))


if __name__ == '__main__':
    main()
