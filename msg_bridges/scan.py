"""``multicam_drive.core.scan.Scan`` <-> ``sensor_msgs/LaserScan``.

Layout: angles in the header's frame (``scan_frame``, the vehicle frame), counter-clockwise
from ``angle_min`` in steps of ``angle_increment``; ``ranges`` in metres with +inf = no
return (REP 117); ``intensities`` = the bottom-pixel confidence (0..1) of each ray, or empty;
``time_increment`` = 0 (all rays come from one exposure); ``scan_time`` = the frame period if
known, else 0.
"""
from __future__ import annotations

import math

import numpy as np
from sensor_msgs.msg import LaserScan
from std_msgs.msg import Header

from multicam_drive.core.scan import Scan
from multicam_drive.msg_bridges.errors import BridgeError
from multicam_drive.msg_bridges.results import Stamp, read_header

MAX_RAYS = 65536


def scan_to_msg(scan: Scan, header: Header, scan_time: float = 0.0) -> LaserScan:
    """A LaserScan with ``header`` (keep the source image's stamp; frame_id = scan frame)."""
    msg = LaserScan(header=header)
    msg.angle_min = float(scan.angle_min)
    msg.angle_max = float(scan.angle_max)
    msg.angle_increment = float(scan.angle_increment)
    msg.time_increment = 0.0
    msg.scan_time = float(scan_time)
    msg.range_min = float(scan.range_min)
    msg.range_max = float(scan.range_max)
    msg.ranges = np.asarray(scan.ranges, dtype=np.float32).tolist()
    msg.intensities = np.asarray(scan.intensities, dtype=np.float32).tolist()
    return msg


def msg_to_scan(msg: LaserScan) -> tuple[Stamp, Scan]:
    """Validated (stamp, Scan) of a LaserScan (for consumers and tests)."""
    stamp = read_header(msg.header)
    ranges = np.asarray(msg.ranges, dtype=np.float32)
    inten = np.asarray(msg.intensities, dtype=np.float32)
    n = ranges.shape[0]
    if not 1 <= n <= MAX_RAYS:
        raise BridgeError('shape', f'scan.ranges has {n} values, expected 1..{MAX_RAYS}')
    if inten.shape[0] not in (0, n):
        raise BridgeError('shape', f'scan.intensities has {inten.shape[0]} values, expected '
                                   f'0 or len(ranges) = {n}')
    for name in ('angle_min', 'angle_max', 'angle_increment', 'range_min', 'range_max'):
        v = float(getattr(msg, name))
        if not math.isfinite(v):
            raise BridgeError('nan', f'scan.{name} must be finite, got {v!r}')
    if n > 1 and not msg.angle_increment > 0:
        raise BridgeError('range', f'scan.angle_increment must be > 0, got '
                                   f'{msg.angle_increment!r}')
    if not 0 <= msg.range_min < msg.range_max:
        raise BridgeError('range', f'scan.range_min {msg.range_min!r} / range_max '
                                   f'{msg.range_max!r}: need 0 <= range_min < range_max')
    if np.isnan(ranges).any():
        bad = int(np.flatnonzero(np.isnan(ranges))[0])
        raise BridgeError('nan', f'scan.ranges[{bad}] is NaN')
    return stamp, Scan(float(msg.angle_min), float(msg.angle_max),
                       float(msg.angle_increment), float(msg.range_min),
                       float(msg.range_max), ranges, inten)
