"""demo_recorder: records what the demo report and video need (plumbing only).

Subscribes (relative names; remap like indicator_fusion, e.g. to the simulator's gt topics):
  left|center|right/image_raw     sensor_msgs/Image  (receive time per stamp; every
                                  frame_stride-th triple kept as JPEG for the video)
  left|center|right/bottom_pixels sensor_msgs/Image 32FC1 (kept frames)
  indicators                      sensor_msgs/JointState (every frame)
  command                         sensor_msgs/JointState route command
  cmd_vel                         geometry_msgs/Twist (publish and receive wall times)
  odom                            nav_msgs/Odometry (the driven path)
  episode_metrics                 std_msgs/String JSON (latched)
  /diagnostics                    perception's inference times (infer_ms_last)
Writes into out_dir: ``recording.json`` (the numbers) and ``frames.npz`` (kept frames) when
the episode's metrics arrive and again on shutdown; ``progress.json`` (sim time, publisher
counts of the inputs, done) every 0.3 wall seconds. Latencies and rates are computed from
these by multicam_drive.tools.demo_report.
Parameters (multicam_drive.drive_nodes.params.DEMO_RECORDER): out_dir, frame_stride,
  keep_images, image_height, jpeg_quality.
Rejected messages are counted per kind of fault (``rejected`` in recording.json), with one
throttled log line per kind.
"""
from __future__ import annotations

import json
import os
import time
from functools import partial
from pathlib import Path

import cv2
import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import Twist
from nav_msgs.msg import Odometry
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from sensor_msgs.msg import Image, JointState
from std_msgs.msg import String

from multicam_drive.core.camera import CAMERA_NAMES
from multicam_drive.drive_nodes.common import FaultLog, declare_params, run_node
from multicam_drive.drive_nodes.params import DEMO_RECORDER, help_text
from multicam_drive.drive_nodes.qos import (
    COMMAND_QOS,
    DIAGNOSTICS_QOS,
    LATCHED_QOS,
    QUEUED_QOS,
    RESULT_QOS,
    SENSOR_QOS,
)
from multicam_drive.msg_bridges.control import msg_to_velocity
from multicam_drive.msg_bridges.image import image_to_rgb8
from multicam_drive.msg_bridges.results import (
    INDICATOR_FIELDS,
    msg_to_bottom_pixels,
    msg_to_command,
    read_header,
)
from multicam_drive.msg_bridges.state import msg_to_json, odometry_to_pose


def _times(info) -> tuple[int, int]:
    """(source, received) wall timestamps (ns) of a message; now() where DDS gives none."""
    now = time.time_ns()
    if isinstance(info, dict):
        return int(info.get('source_timestamp') or now), int(info.get('received_timestamp')
                                                              or now)
    return now, now


class DemoRecorder(Node):
    def __init__(self):
        super().__init__('demo_recorder')
        p = declare_params(self, DEMO_RECORDER)
        self.out = Path(p.out_dir)
        self.stride, self.keep_images = p.frame_stride, p.keep_images
        self.height, self.quality = p.image_height, p.jpeg_quality
        self.out.mkdir(parents=True, exist_ok=True)
        self.image_rx: dict[int, int] = {}        # center stamp -> receive wall ns
        self.seen: dict[int, int] = {}            # stamp -> index among distinct stamps
        self.kept: dict[int, dict] = {}           # stamp -> {'jpeg': {cam: bytes}, 'rows': {}}
        self.ind: dict[int, tuple[int, list[float]]] = {}
        self.cmds: list[tuple[int, int, float, float]] = []
        self.odom: dict[int, list[float]] = {}
        self.command: dict[int, str] = {}
        self.infer_ms: list[float] = []
        self.metrics: dict | None = None
        self.faults = FaultLog(self)
        self.sim_time = 0.0
        self.last_progress = 0.0
        # the graph's outputs this recorder reads: progress.json reports how many writers each
        # is matched with (DDS endpoint matching, which can lag the graph's discovery)
        self.watched: dict[str, object] = {}
        for c in CAMERA_NAMES:
            self.create_subscription(Image, f'{c}/image_raw', partial(self.on_image, c),
                                     SENSOR_QOS)
            self.watched[f'{c}/bottom_pixels'] = self.create_subscription(
                Image, f'{c}/bottom_pixels', partial(self.on_rows, c), RESULT_QOS)
        self.watched['indicators'] = self.create_subscription(
            JointState, 'indicators', self.on_indicators, RESULT_QOS)
        self.watched['command'] = self.create_subscription(
            JointState, 'command', self.on_command, COMMAND_QOS)
        self.watched['cmd_vel'] = self.create_subscription(Twist, 'cmd_vel', self.on_cmd,
                                                           COMMAND_QOS)
        self.create_subscription(Odometry, 'odom', self.on_odom, QUEUED_QOS)
        self.create_subscription(String, 'episode_metrics', self.on_metrics, LATCHED_QOS)
        self.create_subscription(DiagnosticArray, '/diagnostics', self.on_diag, DIAGNOSTICS_QOS)
        # wall-clock timer: progress and graph matching are reported before sim time starts
        self.create_timer(0.3, lambda: self.write_progress(force=True),
                          clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.write_progress(force=True)

    def _index(self, stamp: int) -> int:
        if stamp not in self.seen:
            self.seen[stamp] = len(self.seen)
        return self.seen[stamp]

    def on_image(self, cam: str, msg: Image, info=None) -> None:
        _, rx = _times(info)
        stamp = self.faults.guard(lambda: read_header(msg.header).ns)
        if stamp is None:
            return
        if cam == 'center':
            self.image_rx[stamp] = rx
        if not (self.keep_images and self._index(stamp) % self.stride == 0):
            return
        rgb = self.faults.guard(image_to_rgb8, msg)
        if rgb is None:
            return
        ok, buf = cv2.imencode('.jpg', cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR),
                               [cv2.IMWRITE_JPEG_QUALITY, int(self.quality)])
        if ok:
            self.kept.setdefault(stamp, {'jpeg': {}, 'rows': {}})['jpeg'][cam] = buf.tobytes()

    def on_rows(self, cam: str, msg: Image) -> None:
        got = self.faults.guard(msg_to_bottom_pixels, msg, self.height)
        if got is None:
            return
        stamp, rows = got
        if self._index(stamp.ns) % self.stride == 0:
            self.kept.setdefault(stamp.ns, {'jpeg': {}, 'rows': {}})['rows'][cam] = \
                [round(float(r), 2) for r in rows]

    def on_indicators(self, msg: JointState, info=None) -> None:
        src, _ = _times(info)
        stamp = self.faults.guard(lambda: read_header(msg.header).ns)
        if stamp is None:
            return
        if tuple(msg.name) == INDICATOR_FIELDS:
            self.ind[stamp] = (src, [float(v) for v in msg.position])

    def on_command(self, msg: JointState) -> None:
        got = self.faults.guard(msg_to_command, msg)
        if got is not None:
            self.command[got[0].ns] = got[1]

    def on_cmd(self, msg: Twist, info=None) -> None:
        src, rx = _times(info)
        got = self.faults.guard(msg_to_velocity, msg)
        if got is None:
            return
        v, w = got
        if self.odom:   # the episode has begun: the controller's zeros while the simulator
            self.cmds.append((src, rx, v, w))   # builds its world are not control

    def on_odom(self, msg: Odometry) -> None:
        got = self.faults.guard(lambda: (read_header(msg.header).ns, *odometry_to_pose(msg)))
        if got is None:
            return
        stamp, x, y, yaw = got
        self.odom[stamp] = [x, y, yaw, float(msg.twist.twist.linear.x),
                            float(msg.twist.twist.angular.z)]
        self.sim_time = stamp * 1e-9
        self.write_progress()

    def on_diag(self, msg: DiagnosticArray) -> None:
        for st in msg.status:
            if 'perception' not in st.name:
                continue
            for kv in st.values:
                if kv.key == 'infer_ms_last':
                    try:
                        self.infer_ms.append(float(kv.value))
                    except ValueError:
                        pass

    def on_metrics(self, msg: String) -> None:
        metrics = self.faults.guard(msg_to_json, msg)
        if metrics is not None:
            self.metrics = metrics
            self.dump()

    def write_progress(self, force: bool = False) -> None:
        now = time.monotonic()
        if force or now - self.last_progress > 0.3:
            self.last_progress = now
            tmp = self.out / 'progress.json.tmp'
            pubs = {t: sub.get_publisher_count() for t, sub in self.watched.items()}
            tmp.write_text(json.dumps({'sim_time': self.sim_time, 'publishers': pubs,
                                       'done': self.metrics is not None}))
            os.replace(tmp, self.out / 'progress.json')

    def dump(self) -> None:
        """Write recording.json and frames.npz (atomically: tmp file, then rename)."""
        rec = {
            'indicator_fields': list(INDICATOR_FIELDS),
            'image_rx_ns': {str(k): v for k, v in sorted(self.image_rx.items())},
            'indicators': {str(k): v for k, v in sorted(self.ind.items())},
            'cmd_vel': self.cmds,
            'odom': {str(k): v for k, v in sorted(self.odom.items())},
            'command': {str(k): v for k, v in sorted(self.command.items())},
            'perception_infer_ms': self.infer_ms,
            'metrics': self.metrics,
            'rejected': dict(self.faults.counts),
        }
        tmp = self.out / 'recording.json.tmp'
        tmp.write_text(json.dumps(rec))
        stamps = sorted(s for s, k in self.kept.items()
                        if len(k['jpeg']) == len(CAMERA_NAMES))
        if stamps:
            blobs, offsets, rows = [], [0], []
            width = None
            for s in stamps:
                for c in CAMERA_NAMES:
                    blobs.append(np.frombuffer(self.kept[s]['jpeg'][c], np.uint8))
                    offsets.append(offsets[-1] + blobs[-1].size)
                    r = self.kept[s]['rows'].get(c)
                    width = width or (len(r) if r else None)
                    rows.append(r)
            width = width or 1
            rows_a = np.array([r if r and len(r) == width else [np.nan] * width for r in rows],
                              np.float32).reshape(len(stamps), len(CAMERA_NAMES), width)
            ftmp = self.out / 'frames.tmp.npz'
            np.savez(ftmp, stamps=np.array(stamps, np.int64), jpeg=np.concatenate(blobs),
                     offsets=np.array(offsets, np.int64), rows=rows_a)
            os.replace(ftmp, self.out / 'frames.npz')
        os.replace(tmp, self.out / 'recording.json')
        self.write_progress(force=True)


def main(args=None):
    run_node(DemoRecorder, args, on_shutdown=lambda n: n.dump(),
             help_text=help_text(__doc__, DEMO_RECORDER))


if __name__ == '__main__':
    main()
