"""``sensor_msgs/CameraInfo`` <-> :class:`multicam_drive.core.camera.Intrinsics`, and
``geometry_msgs/TransformStamped`` -> :class:`multicam_drive.core.rig.Extrinsics`.

Layout read: ``width`` x ``height`` is the calibration resolution, ``k`` the row-major 3x3
camera matrix (no skew), ``binning_x/y`` (0 or 1 = none) and ``roi`` (all zero = the full
image) the sub-sampling and window of the published image. The intrinsics returned are those
of the image as published: K moved by the ROI offset, then divided by the binning (pixel
centres at integers: u -> (u + 0.5) / b - 0.5). ``d`` is not applied: the flat-ground model is
a pinhole, so a distorted camera's ranges are only right near the principal point
(:func:`has_distortion` lets a node say so once).

Layout written (:func:`scale_camera_info`, for an image resized to ``width`` x ``height``
after an optional crop): K and P scaled (``P[3]``, the stereo ``-fx * B``, with fx), ``d`` and
``r`` kept, binning and ROI cleared (the resized image is the full image), the header given.
"""
from __future__ import annotations

import math

import numpy as np
from geometry_msgs.msg import TransformStamped
from sensor_msgs.msg import CameraInfo, RegionOfInterest
from std_msgs.msg import Header

from multicam_drive.core.camera import Intrinsics
from multicam_drive.core.rig import Extrinsics, RigError, extrinsics_from_transform
from multicam_drive.msg_bridges.errors import BridgeError

MAX_SIDE = 65536


def camera_info_to_intrinsics(msg: CameraInfo) -> Intrinsics:
    """Validated intrinsics of the image ``msg`` describes (ROI and binning applied)."""
    w, h = int(msg.width), int(msg.height)
    if not (0 < w <= MAX_SIDE and 0 < h <= MAX_SIDE):
        raise BridgeError('size', f'camera_info.width x height = {w} x {h}: need 1..{MAX_SIDE} '
                                  '(an uncalibrated camera publishes zeros)')
    k = np.asarray(msg.k, dtype=np.float64).reshape(-1)
    if k.shape[0] != 9:
        raise BridgeError('shape', f'camera_info.k has {k.shape[0]} values, expected 9')
    if not np.isfinite(k).all():
        raise BridgeError('nan', f'camera_info.k must be finite, got {k.tolist()}')
    if k[1] != 0.0 or k[3] != 0.0 or k[6:].tolist() != [0.0, 0.0, 1.0]:
        raise BridgeError('camera_info', f'camera_info.k = {k.tolist()} is not a pinhole '
                                         'matrix [fx, 0, cx, 0, fy, cy, 0, 0, 1] (skew and '
                                         'a projective last row are not modelled)')
    fx, fy, cx, cy = float(k[0]), float(k[4]), float(k[2]), float(k[5])
    roi = msg.roi
    if roi.width or roi.height or roi.x_offset or roi.y_offset:
        if not (roi.width > 0 and roi.height > 0 and roi.x_offset + roi.width <= w
                and roi.y_offset + roi.height <= h):
            raise BridgeError('camera_info', f'camera_info.roi {roi.x_offset},{roi.y_offset} '
                                             f'{roi.width}x{roi.height} does not lie in the '
                                             f'{w} x {h} image')
        cx, cy, w, h = cx - roi.x_offset, cy - roi.y_offset, int(roi.width), int(roi.height)
    bx, by = max(1, int(msg.binning_x)), max(1, int(msg.binning_y))
    if bx > 1 or by > 1:
        fx, fy = fx / bx, fy / by
        cx, cy = (cx + 0.5) / bx - 0.5, (cy + 0.5) / by - 0.5
        w, h = w // bx, h // by
    try:
        return Intrinsics(w, h, fx, fy, cx, cy)
    except ValueError as exc:
        raise BridgeError('camera_info', f'camera_info: {exc}') from None


def has_distortion(msg: CameraInfo) -> bool:
    """Any non-zero distortion coefficient (the pinhole model does not undo it)."""
    d = np.asarray(msg.d, dtype=np.float64)
    return bool(d.size and np.any(d != 0.0))


def intrinsics_to_camera_info(k: Intrinsics, header: Header) -> CameraInfo:
    """An undistorted (plumb_bob, D = 0) camera_info of ``k`` (a rig file's calibration)."""
    msg = CameraInfo(header=header, width=int(k.width), height=int(k.height))
    msg.distortion_model = 'plumb_bob'
    msg.d = [0.0] * 5
    msg.k = [k.fx, 0.0, k.cx, 0.0, k.fy, k.cy, 0.0, 0.0, 1.0]
    msg.r = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
    msg.p = [k.fx, 0.0, k.cx, 0.0, 0.0, k.fy, k.cy, 0.0, 0.0, 0.0, 1.0, 0.0]
    return msg


def scale_camera_info(msg: CameraInfo, width: int, height: int,
                      crop: tuple[int, int, int, int] | None = None,
                      header: Header | None = None) -> CameraInfo:
    """The camera_info of ``msg``'s image after cropping to ``crop`` = (x0, y0, w, h) (in
    the published image's pixels; None = no crop) and resizing to ``width`` x ``height``.
    Validates ``msg`` first (:func:`camera_info_to_intrinsics`)."""
    src = camera_info_to_intrinsics(msg)
    bx, by = max(1, int(msg.binning_x)), max(1, int(msg.binning_y))
    x_off, y_off = float(msg.roi.x_offset), float(msg.roi.y_offset)
    p = np.asarray(msg.p, dtype=np.float64).reshape(-1)
    if p.shape[0] != 12 or not np.isfinite(p).all():
        raise BridgeError('shape', f'camera_info.p must be 12 finite values, got {p.tolist()}')
    w, h = src.width, src.height
    if crop is not None:
        x0, y0, cw, ch = (int(v) for v in crop)
        if not (0 <= x0 and 0 <= y0 and cw > 0 and ch > 0 and x0 + cw <= w and y0 + ch <= h):
            raise BridgeError('camera_info', f'crop {crop} does not lie in the {w} x {h} image')
    else:
        x0, y0, cw, ch = 0, 0, w, h
    sx, sy = width / cw, height / ch
    k = src.cropped(x0, y0, cw, ch).scaled(width, height)
    out = CameraInfo(header=msg.header if header is None else header,
                     width=int(width), height=int(height))
    out.distortion_model = msg.distortion_model
    out.d = list(msg.d)
    out.r = list(np.asarray(msg.r, dtype=np.float64))
    out.k = [k.fx, 0.0, k.cx, 0.0, k.fy, k.cy, 0.0, 0.0, 1.0]

    def col(c: float, off: float, b: int, c0: int, s: float) -> float:   # same as K's
        return ((((c - off) + 0.5) / b - 0.5 - c0) + 0.5) * s - 0.5

    out.p = [p[0] / bx * sx, 0.0, col(p[2], x_off, bx, x0, sx), p[3] / bx * sx,
             0.0, p[5] / by * sy, col(p[6], y_off, by, y0, sy), p[7] / by * sy,
             0.0, 0.0, 1.0, p[11]]
    out.binning_x = out.binning_y = 0
    out.roi = RegionOfInterest()
    return out


def transform_to_extrinsics(msg: TransformStamped) -> Extrinsics:
    """Extrinsics of a base_frame -> optical frame transform (a tf2 lookup's result)."""
    t, q = msg.transform.translation, msg.transform.rotation
    what = f'transform {msg.header.frame_id!r} -> {msg.child_frame_id!r}'
    try:
        return extrinsics_from_transform((t.x, t.y, t.z), (q.x, q.y, q.z, q.w), what)
    except RigError as exc:
        raise BridgeError('transform', str(exc)) from None


def extrinsics_to_transform(parent: str, child: str, translation, rotation,
                            header: Header) -> TransformStamped:
    """A TransformStamped parent -> child (a static rig transform, ``Rig.static_transforms``)."""
    msg = TransformStamped(header=header, child_frame_id=child)
    msg.header.frame_id = parent
    t, q = msg.transform.translation, msg.transform.rotation
    t.x, t.y, t.z = (float(v) for v in translation)
    q.x, q.y, q.z, q.w = (float(v) for v in rotation)
    if not all(math.isfinite(v) for v in (t.x, t.y, t.z, q.x, q.y, q.z, q.w)):
        raise BridgeError('nan', f'transform {parent} -> {child} must be finite')
    return msg
