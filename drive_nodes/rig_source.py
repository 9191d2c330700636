"""Node plumbing for the rig (multicam_drive.core.rig): the ``rig_file`` and ``use_tf``
parameters (drive_nodes.params.RIG), each camera's camera_info, and extrinsics from tf when
tf2_ros is importable.

tf2_ros (and tf2_msgs) ship with a ROS install, not as PyPI wheels: without them the
extrinsics come from the rig file, and without a rig file from the simulated rig. With them
(and ``use_tf``), each camera's transform base_frame -> its optical frame (the frame_id of
its camera_info, else the rig's) is looked up every second until found, then kept (a rig
is static). Intrinsics: the newest valid camera_info of each camera and image size, used only
for images of that size. Where each value comes from is decided in ``rig.CameraSpec.camera``.
"""
from __future__ import annotations

from rclpy.exceptions import InvalidParameterValueException
from rclpy.node import Node
from sensor_msgs.msg import CameraInfo
from std_msgs.msg import Header

from multicam_drive.core.camera import Intrinsics, PinholeCamera
from multicam_drive.core.rig import Rig, RigError, load_rig
from multicam_drive.core.sources import crop_box
from multicam_drive.drive_nodes.common import FaultLog
from multicam_drive.drive_nodes.qos import RESULT_QOS, SENSOR_QOS
from multicam_drive.drive_nodes.tf2 import tf2_ros
from multicam_drive.msg_bridges.camera_info import (
    camera_info_to_intrinsics,
    has_distortion,
    scale_camera_info,
    transform_to_extrinsics,
)


class RigSource:
    """The current camera models of one node at the model input size ``width`` x ``height``."""

    def __init__(self, node: Node, names: tuple[str, ...], width: int, height: int,
                 faults: FaultLog, path: str = '', use_tf: bool = True,
                 base_frame: str | None = None):
        """``path`` and ``use_tf``: the node's ``rig_file`` and ``use_tf`` parameters
        (drive_nodes.params.RIG); ``base_frame``: the frame the node's outputs refer to
        (perception's scan_frame), which a rig file must use too."""
        self.node, self.names, self.width, self.height = node, names, width, height
        self.faults = faults
        try:
            self.rig = load_rig(path) if path else Rig.default()
        except RigError as exc:
            raise InvalidParameterValueException('rig_file', path, str(exc)) from None
        if base_frame is not None and path and self.rig.base_frame != base_frame:
            raise InvalidParameterValueException(
                'rig_file', path, f'its base_frame {self.rig.base_frame!r} differs from '
                f'scan_frame {base_frame!r}: the scans\' angles must refer to the rig\'s frame')
        self.base_frame = base_frame or self.rig.base_frame
        # camera -> {image size: the newest valid camera_info's intrinsics for that size}
        self.info: dict[str, dict[tuple[int, int], Intrinsics]] = {}
        self.frame_ids = {n: self.rig.spec(n).frame_id for n in names}
        self._distorted: set[str] = set()
        self._models: dict[tuple, object] = {}
        self._default = self.rig.is_default
        self._tf_pending = set(names) if use_tf and tf2_ros is not None else set()
        if self._tf_pending:
            self._buffer = tf2_ros.Buffer()
            self._listener = tf2_ros.TransformListener(self._buffer, node)
            self._tf_timer = node.create_timer(1.0, self._poll_tf)
            note = 'extrinsics from tf once published; until then '
        elif path:
            note = ''
        else:
            why = 'use_tf false' if not use_tf else 'tf2_ros not importable'
            note = f'no rig_file and no tf ({why}): '
        node.get_logger().info(f'rig: {note}{self.rig.describe()}; intrinsics from '
                               f'camera_info once it arrives')

    def on_camera_info(self, name: str, msg: CameraInfo) -> None:
        """A camera's camera_info: validated, kept (a bad one is logged and ignored)."""
        k = self.faults.guard(camera_info_to_intrinsics, msg, what=name)
        if k is None:
            return
        if msg.header.frame_id:
            self.frame_ids[name] = msg.header.frame_id
        if name not in self._distorted and has_distortion(msg):
            self._distorted.add(name)
            self.node.get_logger().warning(
                f'{name} camera_info has distortion {list(msg.d)}: the flat-ground model is '
                'a pinhole, so ranges away from the image centre are off; rectify upstream '
                '(image_proc) for exact ranges')
        sizes = self.info.setdefault(name, {})
        size = (k.width, k.height)
        if sizes.get(size) != k:
            if size not in sizes and len(sizes) >= 4:
                sizes.clear()
            sizes[size] = k
            cam = self.rig.camera(name, self.width, self.height, k)
            self.node.get_logger().info(
                f'{name} intrinsics from camera_info ({k.width}x{k.height}, fx {k.fx:g}): '
                f'{cam.width}x{cam.height} model input, hfov {cam.hfov_deg:.3f} deg')

    def camera(self, name: str, image_size: tuple[int, int] | None = None) -> PinholeCamera:
        """The model-size camera for an image of ``image_size`` (None: the model input
        size). Only a camera_info of that size is used: a driver's camera_info and
        camera_ingest's resized one may share a topic, and an image never takes the
        intrinsics of another resolution (logged, then the rig's)."""
        size = (self.width, self.height) if image_size is None else tuple(image_size)
        sizes = self.info.get(name, {})
        info = sizes.get(size)
        if info is None and sizes:
            have = ', '.join(f'{w}x{h}' for w, h in sizes)
            self.faults.report('camera_info', f'{name} camera_info is for {have} images, '
                               f'the image is {size[0]}x{size[1]}: using the rig\'s '
                               'intrinsics for it')
        key = (name, info, self.rig, self.width)
        if key not in self._models:
            if len(self._models) > 32:
                self._models.clear()
            self._models[key] = self.rig.camera(name, self.width, self.height, info)
        return self._models[key]

    def models(self, width: int) -> dict[str, PinholeCamera] | None:
        """Every camera for bottom-pixel rows ``width`` wide (the model input ``width`` x
        ``height``, whose camera_info camera_ingest publishes); None while they are the
        simulated rig's, so the default path is unchanged."""
        if self._default and not self.info:
            return None
        self.width = width
        return {n: self.camera(n) for n in self.names}

    def _poll_tf(self) -> None:
        """Look up each camera still without tf extrinsics; a transform not (yet) published
        is tried again next second. Every tf2 exception is caught: a timer callback that
        raises ends the node, and tf2 raises InvalidArgumentException for a frame id it
        cannot look up at all (empty, or a leading '/' that a camera_info may carry)."""
        from rclpy.time import Time

        for name in sorted(self._tf_pending):
            frame = self.frame_ids[name]
            try:
                t = self._buffer.lookup_transform(self.base_frame, frame, Time())
            except (tf2_ros.LookupException, tf2_ros.ConnectivityException,
                    tf2_ros.ExtrapolationException):
                continue
            except tf2_ros.TransformException as exc:
                self.faults.report('tf', f'{name}: tf lookup {self.base_frame} -> {frame!r} '
                                   f'refused ({type(exc).__name__}: {exc}); its extrinsics '
                                   'stay the rig\'s')
                continue
            ext = self.faults.guard(transform_to_extrinsics, t)
            if ext is None:
                continue
            self.rig = self.rig.with_extrinsics(name, ext, 'tf')
            self._default = False
            self._tf_pending.discard(name)
            if not self._tf_pending:
                self._tf_timer.cancel()
            self.node.get_logger().info(
                f'{name} extrinsics from tf {self.base_frame} -> {frame}: yaw '
                f'{ext.yaw_deg:.2f} deg, pitch {ext.pitch_deg:.2f} deg, height '
                f'{ext.height_m:.3f} m')


class CameraInfoRelay:
    """camera_ingest's camera_info: the driver's (``camera_info_raw``) made to match each
    resized image it publishes (``camera_info``, the image's header), for perception and
    fusion. A driver camera_info for another resolution than the images, or a malformed one,
    is refused by kind and nothing is published with those images (the readers then use the
    rig's intrinsics)."""

    def __init__(self, node: Node, width: int, height: int, crop: bool, faults: FaultLog):
        self.width, self.height, self.crop, self.faults = width, height, crop, faults
        self.raw: CameraInfo | None = None
        # (image size, the camera_info for it) until the next raw camera_info
        self._scaled: tuple[tuple[int, int] | None, CameraInfo | None] | None = None
        self.pub = node.create_publisher(CameraInfo, 'camera_info', RESULT_QOS)
        node.create_subscription(CameraInfo, 'camera_info_raw', self.on_raw, SENSOR_QOS)

    def on_raw(self, msg: CameraInfo) -> None:
        self.raw, self._scaled = msg, None

    def publish(self, header: Header, image_size: tuple[int, int] | None) -> None:
        """The camera_info of the image just published with ``header``; ``image_size`` is
        the driver image's (None: not known, a compressed frame)."""
        raw = self.raw
        if raw is None:
            return
        if self._scaled is None or self._scaled[0] != image_size:
            self._scaled = (image_size, self._scale(raw, image_size))
        out = self._scaled[1]
        if out is not None:
            out.header = header
            self.pub.publish(out)

    def _scale(self, raw: CameraInfo, image_size) -> CameraInfo | None:
        k = self.faults.guard(camera_info_to_intrinsics, raw)
        if k is None:
            return None
        if image_size is not None and (k.width, k.height) != tuple(image_size):
            self.faults.report('camera_info', f'camera_info is for {k.width}x{k.height} '
                               f'images, the image is {image_size[0]}x{image_size[1]}: '
                               'no camera_info published with it')
            return None
        box = crop_box(k.width, k.height, self.width, self.height) if self.crop else None
        return self.faults.guard(scale_camera_info, raw, self.width, self.height, box)
