"""perception: camera images -> bottom pixels, steering / intersection, a LaserScan.

One camera per process (role left | center | right, subscribes ``image``), or all three in
one process with one batched inference per stamp-matched triple (role all).

Subscribes (relative names):
  image                                    sensor_msgs/Image, any encoding msg_bridges
                                           converts, any size (resized to the model size)
  role all: left/image, center/image, right/image
Publishes (with the image's header; role all: prefixed left/ center/ right/):
  bottom_pixels  sensor_msgs/Image 32FC1 1xW   bottom-pixel row per column (all roles)
  steering       sensor_msgs/JointState        center camera
  intersection   sensor_msgs/JointState        side cameras
  scan           sensor_msgs/LaserScan         bottom pixels as ranges (flat ground), angles
                                               in scan_frame, +inf = free to the horizon
  debug_image    sensor_msgs/Image rgb8        with debug:=true: the frame with the
                                               bottom-pixel line and the head outputs
  /diagnostics   diagnostic_msgs/DiagnosticArray  per-frame inference time, counts
Parameters: role (center), model (default models/weights/perception.onnx), threads (1),
  stamp_tolerance (s, role all), scan_frame (base_link), range_max (m), debug (false).

A missing or unloadable model file: one error line naming the file, exit status 2. Bad images
are skipped with one throttled log line per kind of fault.
"""
from __future__ import annotations

import time
from collections import deque
from functools import partial

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.exceptions import InvalidParameterValueException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Image, JointState, LaserScan

from multicam_drive.core.camera import CAMERA_NAMES, CAMERA_YAWS_DEG, PinholeCamera
from multicam_drive.core.overlay import draw_overlay
from multicam_drive.core.scan import DEFAULT_RANGE_MAX_M, ScanGeometry
from multicam_drive.core.sources import TripleMatcher
from multicam_drive.drive_nodes.common import RESULT_QOS, SENSOR_QOS, FaultLog, declare, run_node
from multicam_drive.models.errors import ModelFileError
from multicam_drive.models.runtime import PerceptionRuntime
from multicam_drive.msg_bridges import BridgeError
from multicam_drive.msg_bridges.control import DIAG_ERROR, DIAG_OK, diagnostics_msg
from multicam_drive.msg_bridges.image import image_to_rgb8, numpy_to_image
from multicam_drive.msg_bridges.results import (
    bottom_pixels_to_msg,
    intersection_to_msg,
    make_header,
    read_header,
    steering_to_msg,
)
from multicam_drive.msg_bridges.scan import scan_to_msg

ROLES = (*CAMERA_NAMES, 'all')
NS = 1_000_000_000
# newest frame only: a slow inference never builds a queue
IMAGE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                       reliability=ReliabilityPolicy.BEST_EFFORT,
                       durability=DurabilityPolicy.VOLATILE)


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


class Perception(Node):
    def __init__(self):
        super().__init__('perception')
        self.role = declare(self, 'role', 'center', 'left | center | right | all (one '
                            'process, batched inference of the three cameras)', read_only=True)
        if self.role not in ROLES:
            raise InvalidParameterValueException('role', self.role, f'must be one of {ROLES}')
        model = declare(self, 'model', '', 'perception ONNX file (empty = the shipped '
                        'models/weights/perception.onnx)', read_only=True)
        threads = declare(self, 'threads', 1, 'ONNX Runtime intra-op threads', 1, 64,
                          read_only=True)
        tol = declare(self, 'stamp_tolerance', 0.0, 'role all: max stamp difference (s) of '
                      'a matched triple (0 = exact)', 0.0, 1.0)
        self.scan_frame = declare(self, 'scan_frame', 'base_link', 'frame_id of the scans '
                                  '(the vehicle frame the angles refer to)')
        range_max = declare(self, 'range_max', DEFAULT_RANGE_MAX_M, 'scan range_max (m); '
                            'farther ground points = no return', 0.1, 1000.0)
        debug = declare(self, 'debug', False, 'publish debug_image overlays')
        self.runtime = PerceptionRuntime(model or None, threads)
        self.width, self.height = self.runtime.width, self.runtime.height
        self.faults = FaultLog(self)
        self.frames = 0
        self.infer_ms: deque[float] = deque(maxlen=200)
        self.last_rx: int | None = None
        names = CAMERA_NAMES if self.role == 'all' else (self.role,)
        self.cams: dict[str, Camera] = {}
        for name in names:
            cam = PinholeCamera(width=self.width, height=self.height,
                                yaw_deg=CAMERA_YAWS_DEG[name])
            prefix = f'{name}/' if self.role == 'all' else ''
            self.cams[name] = Camera(self, name, prefix, ScanGeometry(cam, range_max), debug)
        if self.role == 'all':
            self.matcher = TripleMatcher(CAMERA_NAMES, int(round(tol * NS)))
            for name in names:
                self.create_subscription(Image, f'{name}/image', partial(self.on_triple_part,
                                                                         name), IMAGE_QOS)
        else:
            self.create_subscription(Image, 'image', self.on_image, IMAGE_QOS)
        self.diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self.create_timer(1.0, self.publish_diagnostics)
        self.get_logger().info(f'role {self.role}: {self.runtime.path} '
                               f'({self.width}x{self.height})')

    def _decode(self, msg: Image) -> np.ndarray | None:
        try:
            read_header(msg.header, 'image.header')
            return image_to_rgb8(msg, self.width, self.height)
        except BridgeError as exc:
            self.faults.report(exc.kind, str(exc))
            return None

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
        out = self.runtime.infer(np.stack(rgbs))
        self.infer_ms.append((time.perf_counter() - t0) * 1e3)
        self.frames += 1
        self.last_rx = self.get_clock().now().nanoseconds
        for i, (name, msg) in enumerate(zip(names, msgs)):
            cam = self.cams[name]
            header = msg.header
            rows = out.bottom_rows[i]
            cam.rows_pub.publish(bottom_pixels_to_msg(rows, header))
            if name == 'center':
                head = float(out.steering[i])
                cam.head_pub.publish(steering_to_msg(head, header))
            else:
                head = float(out.p_intersection[i])
                cam.head_pub.publish(intersection_to_msg(head, header))
            # the scan costs about half an inference: only build it for a listener
            if cam.scan_pub.get_subscription_count() > 0:
                scan = cam.geometry.scan(rows, out.bottom_confidence[i])
                scan_header = make_header(header.stamp.sec * NS + header.stamp.nanosec,
                                          self.scan_frame)
                cam.scan_pub.publish(scan_to_msg(scan, scan_header))
            if cam.debug_pub is not None and cam.debug_pub.get_subscription_count() > 0:
                img = draw_overlay(rgbs[i], rows,
                                   steering=head if name == 'center' else None,
                                   p_intersection=None if name == 'center' else head)
                cam.debug_pub.publish(numpy_to_image(img, 'rgb8', header))

    def publish_diagnostics(self) -> None:
        now = self.get_clock().now().nanoseconds
        ms = np.asarray(self.infer_ms, dtype=np.float64)
        age = None if self.last_rx is None else (now - self.last_rx) / NS
        if age is None or age > 2.0:
            level, text = DIAG_ERROR, 'no images: nothing inferred'
        else:
            level, text = DIAG_OK, f'inferring ({self.role})'
        values = {'role': self.role, 'model': str(self.runtime.path), 'frames': self.frames,
                  'infer_ms_mean': f'{ms.mean():.3f}' if ms.size else 'n/a',
                  'infer_ms_max': f'{ms.max():.3f}' if ms.size else 'n/a',
                  'infer_ms_last': f'{ms[-1]:.3f}' if ms.size else 'n/a',
                  'last_frame_age_s': 'never' if age is None else f'{age:.3f}',
                  **{f'rejected_{k}': n for k, n in self.faults.counts.items()}}
        if self.role == 'all':
            values['approximate_matches'] = self.matcher.approximate
        self.diag_pub.publish(diagnostics_msg(self.get_fully_qualified_name(), level, text,
                                              values, make_header(now)))


def main(args=None):
    run_node(Perception, args, help_text=__doc__, fatal=(ModelFileError,))


if __name__ == '__main__':
    main()
