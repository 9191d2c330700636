"""The camera rig: intrinsics and extrinsics of the three cameras, from calibration. ROS-free.

A rig names, for each of ``left``, ``center`` and ``right``:

* the optical frame (``frame_id``: the frame of its images and camera_info, REP-103 optical
  convention: z forward, x right, y down);
* its extrinsics, the pose of that optical frame in the base frame (``base_frame``, REP-105
  ``base_link``; its z = 0 plane must be the ground the flat-ground model assumes, so a
  ``base_link`` above the ground means ``base_footprint`` here): optical centre x, y,
  mount height z, and yaw (bearing of the optical axis, REP-103: positive = left) and
  downward pitch. Roll is not modelled: a transform with more than
  ``ROLL_TOLERANCE_DEG`` of roll is refused;
* its intrinsics: a calibrated K (at the calibration's resolution) or an ideal pinhole of
  ``hfov_deg``.

Where each part comes from, in one place (:meth:`CameraSpec.camera`): the intrinsics from
the camera's live camera_info when one has arrived, else the rig's calibrated K, else the
ideal pinhole of ``hfov_deg``; all are scaled to the model input size the bottom pixels
refer to. The extrinsics from tf when tf2_ros is importable and the transform is there (the
node replaces them with :meth:`Rig.with_extrinsics`), else from the rig file, else the
simulated rig's (:meth:`Rig.default`). A rig file is YAML (``config/rig_sim.yaml`` is the
simulated rig, ``docs/rig.md`` the format), loaded with ``yaml.safe_load`` and checked key by
key.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import yaml

from multicam_drive.core.camera import (
    CAMERA_NAMES,
    CAMERA_YAWS_DEG,
    HFOV_DEG,
    MOUNT_HEIGHT_M,
    Intrinsics,
    PinholeCamera,
)

ROLL_TOLERANCE_DEG = 1.0
DEFAULT_BASE_FRAME = 'base_link'
# the image frame_id the simulator stamps on each camera's images
SIM_FRAME_IDS = {name: f'{name}_camera' for name in CAMERA_NAMES}
# optical (x right, y down, z forward) -> camera body (x forward, y left, z up)
_OPTICAL_TO_BODY = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


class RigError(ValueError):
    """A rig file or transform that cannot describe a camera: names the key and value."""


@dataclass(frozen=True)
class Extrinsics:
    """Pose of a camera's optical frame in the base frame (metres, degrees)."""

    x_m: float = 0.0
    y_m: float = 0.0
    height_m: float = MOUNT_HEIGHT_M
    yaw_deg: float = 0.0
    # downward pitch; None = the pitch that puts the horizon on the top-quarter line
    pitch_deg: float | None = None

    def rotation(self, pitch_rad: float) -> np.ndarray:
        """3x3 rotation base <- optical for the given downward pitch (REP-103: a positive
        rotation about the base y axis tilts the optical axis down)."""
        y, p = math.radians(self.yaw_deg), pitch_rad
        rz = np.array([[math.cos(y), -math.sin(y), 0.0], [math.sin(y), math.cos(y), 0.0],
                       [0.0, 0.0, 1.0]])
        ry = np.array([[math.cos(p), 0.0, math.sin(p)], [0.0, 1.0, 0.0],
                       [-math.sin(p), 0.0, math.cos(p)]])
        return rz @ ry @ _OPTICAL_TO_BODY

    def quaternion(self, pitch_rad: float) -> tuple[float, float, float, float]:
        """(x, y, z, w) of :meth:`rotation`: the rotation of a static transform base ->
        optical frame."""
        return _matrix_to_quaternion(self.rotation(pitch_rad))


def extrinsics_from_transform(translation: tuple[float, float, float],
                              quaternion: tuple[float, float, float, float],
                              what: str = 'transform') -> Extrinsics:
    """Extrinsics from the pose of an optical frame in the base frame (a tf lookup
    base_frame -> optical frame): translation (x, y, z) m and rotation (x, y, z, w)."""
    t = [float(v) for v in translation]
    q = np.array([float(v) for v in quaternion])
    if not all(math.isfinite(v) for v in (*t, *q)):
        raise RigError(f'{what}: translation {t} / rotation {q.tolist()} must be finite')
    n = float(np.linalg.norm(q))
    if not 0.9 < n < 1.1:
        raise RigError(f'{what}: rotation {q.tolist()} is not a unit quaternion (norm {n:.4f})')
    r = _quaternion_to_matrix(q / n) @ _OPTICAL_TO_BODY.T      # base <- camera body
    yaw = math.degrees(math.atan2(r[1, 0], r[0, 0]))
    pitch = math.degrees(math.asin(max(-1.0, min(1.0, -r[2, 0]))))
    roll = math.degrees(math.atan2(r[2, 1], r[2, 2]))
    if abs(roll) > ROLL_TOLERANCE_DEG:
        raise RigError(f'{what}: the camera is rolled {roll:.2f} deg about its optical axis; '
                       f'the flat-ground model takes at most {ROLL_TOLERANCE_DEG} deg '
                       f'(is the frame an optical frame: z forward, x right, y down?)')
    if not t[2] > 0:
        raise RigError(f'{what}: mount height z = {t[2]!r} m: the optical centre must lie '
                       f'above the base frame\'s ground plane (z = 0)')
    return Extrinsics(x_m=t[0], y_m=t[1], height_m=t[2], yaw_deg=yaw, pitch_deg=pitch)


@dataclass(frozen=True)
class CameraSpec:
    """One camera of a rig, independent of the model input size."""

    frame_id: str
    extrinsics: Extrinsics
    hfov_deg: float = HFOV_DEG
    # calibrated K at its own resolution; None = the ideal pinhole of hfov_deg
    intrinsics: Intrinsics | None = None

    def camera(self, width: int, height: int, info: Intrinsics | None = None) -> PinholeCamera:
        """The model-size camera: intrinsics from ``info`` (a live camera_info, at the size
        of the images it describes) if given, else the calibrated K, else the ideal pinhole;
        scaled to ``width`` x ``height``."""
        k = info if info is not None else self.intrinsics
        e = self.extrinsics
        if k is not None and (k.width, k.height) != (width, height):
            k = k.scaled(width, height)
        return PinholeCamera(width=width, height=height, hfov_deg=self.hfov_deg,
                             yaw_deg=e.yaw_deg, mount_height_m=e.height_m,
                             offset_xy=(e.x_m, e.y_m), intrinsics=k, pitch_deg=e.pitch_deg)


@dataclass(frozen=True)
class Rig:
    """The three cameras, the base frame their extrinsics refer to, and where it came from."""

    cameras: tuple[tuple[str, CameraSpec], ...]
    base_frame: str = DEFAULT_BASE_FRAME
    source: str = 'built-in simulated rig'

    @classmethod
    def default(cls) -> Rig:
        """The simulated rig: 60 deg HFOV, yaws +60 / 0 / -60 deg, 0.5 m, horizon on the
        top-quarter line (``camera.rig``)."""
        return cls(tuple((n, CameraSpec(SIM_FRAME_IDS[n], Extrinsics(yaw_deg=CAMERA_YAWS_DEG[n])))
                         for n in CAMERA_NAMES))

    @property
    def is_default(self) -> bool:
        return self.cameras == Rig.default().cameras

    def spec(self, name: str) -> CameraSpec:
        return dict(self.cameras)[name]

    def camera(self, name: str, width: int, height: int,
               info: Intrinsics | None = None) -> PinholeCamera:
        return self.spec(name).camera(width, height, info)

    def models(self, width: int, height: int) -> dict[str, PinholeCamera]:
        """Every camera at the model input size (hashable values: indicators cache on them)."""
        return {n: s.camera(width, height) for n, s in self.cameras}

    def with_extrinsics(self, name: str, extrinsics: Extrinsics, source: str) -> Rig:
        """This rig with camera ``name`` moved (a tf lookup)."""
        cams = tuple((n, replace(s, extrinsics=extrinsics) if n == name else s)
                     for n, s in self.cameras)
        return replace(self, cameras=cams, source=source)

    def describe(self) -> str:
        """One line: where the rig came from and each camera's yaw / FOV / height."""
        parts = []
        for n, s in self.cameras:
            e = s.extrinsics
            fov = s.intrinsics.hfov_deg if s.intrinsics is not None else s.hfov_deg
            pitch = 'horizon at H/4' if e.pitch_deg is None else f'pitch {e.pitch_deg:g} deg'
            parts.append(f'{n}: yaw {e.yaw_deg:g} deg, hfov {fov:.4g} deg, height '
                         f'{e.height_m:g} m, {pitch}')
        return f'{self.source} ({"; ".join(parts)})'

    def static_transforms(self, width: int, height: int
                          ) -> list[tuple[str, str, tuple[float, float, float],
                                          tuple[float, float, float, float]]]:
        """(parent, child, translation, rotation xyzw) of each base -> optical transform, with
        the pitch the model-size camera uses (for a static tf publisher)."""
        out = []
        for _, s in self.cameras:
            e = s.extrinsics
            pitch = s.camera(width, height).pitch_rad
            out.append((self.base_frame, s.frame_id, (e.x_m, e.y_m, e.height_m),
                        e.quaternion(pitch)))
        return out


def load_rig(path: str | Path) -> Rig:
    """A rig YAML file (docs/rig.md): ``base_frame`` and ``cameras: {left, center, right}``."""
    p = Path(path)
    try:
        text = p.read_text()
    except OSError as exc:
        raise RigError(f'rig file {p}: cannot read it ({exc.strerror or exc})') from None
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise RigError(f'rig file {p}: not YAML ({exc})') from None
    where = f'rig file {p}'
    doc = _mapping(doc, where, {'base_frame', 'cameras'})
    base = doc.get('base_frame', DEFAULT_BASE_FRAME)
    if not isinstance(base, str) or not base:
        raise RigError(f'{where}: base_frame must be a frame name, got {base!r}')
    cams = _mapping(doc.get('cameras'), f'{where}: cameras', set(CAMERA_NAMES))
    missing = [n for n in CAMERA_NAMES if n not in cams]
    if missing:
        raise RigError(f'{where}: cameras lacks {missing} (a rig has left, center and right)')
    specs = tuple((n, _camera_spec(cams[n], f'{where}: cameras.{n}')) for n in CAMERA_NAMES)
    return Rig(specs, base, source=f'rig file {p}')


def _camera_spec(doc, where: str) -> CameraSpec:
    keys = {'frame_id', 'position_m', 'yaw_deg', 'pitch_deg', 'hfov_deg', 'camera_matrix'}
    doc = _mapping(doc, where, keys)
    for k in ('frame_id', 'position_m', 'yaw_deg'):
        if k not in doc:
            raise RigError(f'{where}: {k} is required')
    frame = doc['frame_id']
    if not isinstance(frame, str) or not frame:
        raise RigError(f'{where}.frame_id must be a frame name, got {frame!r}')
    pos = doc['position_m']
    if not (isinstance(pos, list) and len(pos) == 3):
        raise RigError(f'{where}.position_m must be [x, y, z] in metres, got {pos!r}')
    x, y, z = (_number(v, f'{where}.position_m[{i}]') for i, v in enumerate(pos))
    if not z > 0:
        raise RigError(f'{where}.position_m[2] (mount height) must be > 0 m, got {z!r}')
    yaw = _number(doc['yaw_deg'], f'{where}.yaw_deg', -180.0, 180.0)
    pitch = doc.get('pitch_deg')
    if pitch is not None:
        pitch = _number(pitch, f'{where}.pitch_deg', -89.0, 89.0)
    if 'hfov_deg' in doc and 'camera_matrix' in doc:
        raise RigError(f'{where}: give hfov_deg (ideal pinhole) or camera_matrix, not both')
    hfov = _number(doc.get('hfov_deg', HFOV_DEG), f'{where}.hfov_deg', 1.0, 179.0)
    k = _camera_matrix(doc['camera_matrix'], f'{where}.camera_matrix') \
        if 'camera_matrix' in doc else None
    return CameraSpec(frame, Extrinsics(x, y, z, yaw, pitch), hfov, k)


def _camera_matrix(doc, where: str) -> Intrinsics:
    doc = _mapping(doc, where, {'width', 'height', 'K'})
    w, h, kk = doc.get('width'), doc.get('height'), doc.get('K')
    if not (isinstance(w, int) and isinstance(h, int) and w > 0 and h > 0):
        raise RigError(f'{where}: width and height (the calibration resolution, px) must be '
                       f'positive integers, got {w!r} x {h!r}')
    if not (isinstance(kk, list) and len(kk) == 9):
        raise RigError(f'{where}.K must be the 9 values of the row-major 3x3 matrix '
                       f'[fx, 0, cx, 0, fy, cy, 0, 0, 1], got {kk!r}')
    kk = [_number(v, f'{where}.K[{i}]') for i, v in enumerate(kk)]
    return intrinsics_from_k(kk, w, h, where)


def intrinsics_from_k(k, width: int, height: int, where: str = 'K') -> Intrinsics:
    """Intrinsics of a row-major 3x3 camera matrix; refuses skew and a non-pinhole last row."""
    k = [float(v) for v in k]
    if k[1] != 0.0 or k[3] != 0.0 or k[6:] != [0.0, 0.0, 1.0]:
        raise RigError(f'{where}: {k} is not a pinhole matrix [fx, 0, cx, 0, fy, cy, 0, 0, 1] '
                       f'(skew and a projective last row are not modelled)')
    try:
        return Intrinsics(int(width), int(height), k[0], k[4], k[2], k[5])
    except ValueError as exc:
        raise RigError(f'{where}: {exc}') from None


def _mapping(doc, where: str, allowed: set[str]) -> dict:
    if not isinstance(doc, dict):
        raise RigError(f'{where}: expected a mapping, got {type(doc).__name__}')
    unknown = sorted(str(k) for k in doc if k not in allowed)
    if unknown:
        raise RigError(f'{where}: unknown key(s) {unknown}; allowed: {sorted(allowed)}')
    return doc


def _number(v, where: str, lo: float | None = None, hi: float | None = None) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise RigError(f'{where} must be a finite number, got {v!r}')
    if lo is not None and not lo <= v <= hi:
        raise RigError(f'{where} must lie in [{lo:g}, {hi:g}], got {v!r}')
    return float(v)


def _quaternion_to_matrix(q: np.ndarray) -> np.ndarray:
    x, y, z, w = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def _matrix_to_quaternion(r: np.ndarray) -> tuple[float, float, float, float]:
    # Shepperd's method: the largest of w, x, y, z first (no loss near 180 deg)
    tr = float(np.trace(r))
    if tr > 0:
        s = 2.0 * math.sqrt(tr + 1.0)
        w, x, y, z = 0.25 * s, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, \
            (r[1, 0] - r[0, 1]) / s
    elif r[0, 0] > r[1, 1] and r[0, 0] > r[2, 2]:
        s = 2.0 * math.sqrt(1.0 + r[0, 0] - r[1, 1] - r[2, 2])
        w, x, y, z = (r[2, 1] - r[1, 2]) / s, 0.25 * s, (r[0, 1] + r[1, 0]) / s, \
            (r[0, 2] + r[2, 0]) / s
    elif r[1, 1] > r[2, 2]:
        s = 2.0 * math.sqrt(1.0 + r[1, 1] - r[0, 0] - r[2, 2])
        w, x, y, z = (r[0, 2] - r[2, 0]) / s, (r[0, 1] + r[1, 0]) / s, 0.25 * s, \
            (r[1, 2] + r[2, 1]) / s
    else:
        s = 2.0 * math.sqrt(1.0 + r[2, 2] - r[0, 0] - r[1, 1])
        w, x, y, z = (r[1, 0] - r[0, 1]) / s, (r[0, 2] + r[2, 0]) / s, \
            (r[1, 2] + r[2, 1]) / s, 0.25 * s
    return float(x), float(y), float(z), float(w)
