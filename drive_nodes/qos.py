"""Every QoS profile the package uses, each once, with the reason for its settings.

Import from here (nodes, tools, tests): ``from multicam_drive.drive_nodes.qos import
RESULT_QOS``. A profile used for two purposes has one definition and a second name, so the
two stay compatible and a change to one use is a one-line edit here.

Compatibility rule behind the choices: a RELIABLE writer matches BEST_EFFORT and RELIABLE
readers alike; a BEST_EFFORT writer matches only BEST_EFFORT readers. So writers are
reliable unless dropping is the point, and readers that must never queue are best effort.
"""
from __future__ import annotations

from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    QoSProfile,
    ReliabilityPolicy,
    qos_profile_sensor_data,
)


def _keep_last(depth: int, reliable: bool = True, latched: bool = False) -> QoSProfile:
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=ReliabilityPolicy.RELIABLE if reliable
                      else ReliabilityPolicy.BEST_EFFORT,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL if latched
                      else DurabilityPolicy.VOLATILE)

# Camera image subscriptions (camera_ingest's image_raw, perception's image, e2e_policy's
# cameras): the newest frame only (depth 1), so a slow consumer never builds a queue and
# always works on the latest frame. Reliable: Fast DDS sends a frame larger than 64 KB (UDP)
# or 512 KB (shared memory) in fragments, and a best-effort reader loses the whole frame with
# any one of them (1 of 20 640x480 frames at 2 Hz); a reliable one gets the missing fragment
# resent. drive_nodes.transport.CameraSubscription falls back to best effort for a driver
# that offers nothing else (docs/transport.md).
CAMERA_SUB_QOS = _keep_last(1)

# ROS's sensor-data profile (best effort, depth 5): camera_ingest's resized images, the
# scans and debug overlays, and readers that only watch a camera stream. Lossy on purpose:
# a lost frame is replaced by the next one.
SENSOR_QOS = qos_profile_sensor_data

# Per-frame results (bottom pixels, steering, intersection, indicators): small messages,
# reliable (compatible with any reader, nothing lost in lock-stepped runs), depth 5 so a
# slow reliable reader (a bag recorder on a loaded machine) gets a lost fragment resent
# before the sample is overwritten; depth-1 readers still see only the newest one.
RESULT_QOS = _keep_last(5)

# Camera publishers (the simulator's image_raw and route_map, test and benchmark probes):
# the same needs as the results (reliable matches sensor-data and reliable readers alike;
# depth 5 lets a reliable recorder recover a lost fragment), so the same profile.
CAMERA_PUB_QOS = RESULT_QOS

# Commands (cmd_vel, route command, estop, enable): reliable, depth 1: only the newest
# command matters and an old one must never be replayed after a newer one.
COMMAND_QOS = _keep_last(1)

# The bag player's /clock: the newest time only, reliable (rclpy's time source reads it
# with a depth of 1); the same settings as the commands.
CLOCK_QOS = COMMAND_QOS

# Latched results (episode_metrics): transient local, so a reader that joins after the
# episode ended still gets its one message.
LATCHED_QOS = _keep_last(1, latched=True)

# Streams where every sample counts, not only the newest (odometry, the simulator's
# /clock, events, /diagnostics): reliable with a short queue, rclpy's plain ``depth=10``.
QUEUED_QOS = _keep_last(10)
DIAGNOSTICS_QOS = QUEUED_QOS

# The live view's frame subscriptions (images, scans, maps; drive_nodes/live_view.py): the
# newest frame only, best effort, so it matches every writer and never has a writer resend a
# fragment for it: a viewer may miss a frame, the driving graph never works for one.
VIEW_QOS = _keep_last(1, reliable=False)
