"""A SIGKILLed node restarted into the running graph: it drives again, and the old
processes deliver it their whole stream, observed only by participants that were there
before the kill.

The graph, as ``multicam-drive up`` starts it: this test's probe (the camera driver and the
user: one image_raw at 20 Hz that all three cameras read, cmd_vel, /diagnostics) ->
camera_ingest x3 -> perception (role all) -> indicator_fusion -> drive_controller, each its
own process, all started once. Perception is SIGKILLed and restarted twice; each time the
test waits for a nonzero cmd_vel sent after the restart, then compares, over the same
seconds, the frames the new perception's readers got (arrived + overwritten while busy)
with the frames the three old camera_ingest processes sent. With Fast DDS's shared memory
between the processes (``FASTRTPS_DEFAULT_PROFILES_FILE=`` makes this test run so) the
restarted perception got 56 % of them, and 133 reported lost; the nodes run Fast DDS on
UDP only (drive_nodes/transport.py), and it gets them all.
"""
from __future__ import annotations

import signal
import time

import numpy as np
import pytest
from conftest import NodeProcess, matched
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import Twist
from rclpy.executors import SingleThreadedExecutor
from sensor_msgs.msg import Image

from helpers.models_fixture import onnx_models  # noqa: F401  (pytest fixture)
from multicam_drive.drive_nodes.qos import CAMERA_PUB_QOS, COMMAND_QOS, DIAGNOSTICS_QOS
from multicam_drive.msg_bridges.image import numpy_to_image
from multicam_drive.msg_bridges.results import make_header
from multicam_drive.tools.soak_rules import rate_between

pytestmark = pytest.mark.timeout(180)
NS = 1_000_000_000
RC = '/rc'
RESTARTS = 2
DRIVE_AGAIN_S = 20.0      # a restart on a loaded 2-core machine: model load, discovery
WINDOW_S = 2.5            # delivered frames are compared over at least this long
ON_TIME_S = 1.25          # a status this soon after the one before was sent on time
CAMS = ('left', 'center', 'right')


class Driver:
    """The probe: camera driver (image_raw), user (cmd_vel, /diagnostics)."""

    def __init__(self, node):
        self.node = node
        self.ex = SingleThreadedExecutor(context=node.context)
        self.ex.add_node(node)
        self.pub = node.create_publisher(Image, f'{RC}/center/image_raw', CAMERA_PUB_QOS)
        self.cmds: list[tuple[float, float, float]] = []       # (sent, v, w)
        self.diags: list[tuple[float, str, dict]] = []         # (sent, name, values)
        self.sub = node.create_subscription(Twist, f'{RC}/cmd_vel', self._on_cmd, COMMAND_QOS)
        node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag,
                                 DIAGNOSTICS_QOS)
        rng = np.random.default_rng(11)
        self.image = numpy_to_image(rng.integers(0, 256, (128, 160, 3), dtype=np.uint8),
                                    'rgb8')

    @staticmethod
    def _sent(info) -> float:
        """Send time on this process's monotonic clock (DDS source timestamp)."""
        return time.monotonic() - max(0.0, (time.time_ns() - info['source_timestamp']) / NS)

    def _on_cmd(self, m: Twist, info) -> None:
        self.cmds.append((self._sent(info), m.linear.x, m.angular.z))

    def _on_diag(self, m: DiagnosticArray, info) -> None:
        t = self._sent(info)
        self.diags.extend((t, s.name, {kv.key: kv.value for kv in s.values})
                          for s in m.status)

    def feed(self, seconds: float, rate: float = 20.0) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.image.header = make_header(self.node.get_clock().now().nanoseconds,
                                            'center_camera')
            self.pub.publish(self.image)
            stop = time.monotonic() + 1.0 / rate
            while time.monotonic() < stop:
                self.ex.spin_once(timeout_sec=0.005)

    def driving_since(self, t: float) -> bool:
        return any((v, w) != (0.0, 0.0) for sent, v, w in self.cmds if sent > t)

    def counter(self, name: str, keys: tuple[str, ...], t0: float, t1: float
                ) -> list[tuple[float, int]]:
        return [(t, sum(int(v[k]) for k in keys)) for t, n, v in self.diags
                if n == name and t0 <= t <= t1 and all(k in v for k in keys)]


def _window(driver: Driver, since: float) -> tuple | None:
    """The first and last of the restarted perception's statuses since ``since`` that were
    sent on time (within ON_TIME_S of the one before), at least WINDOW_S apart and inside
    every camera_ingest's statuses (read at those times); None until there are such.

    The 1 Hz status timer and the camera callbacks share the node's executor: a status sent
    after the process was starved of CPU for longer than that counts only the frames taken
    before it (the frames overwritten meanwhile count at the next take), so it would read
    as frames not delivered."""
    now = time.monotonic()
    pts = driver.counter(f'{RC}/perception', ('frames_arrived', 'frames_skipped'), since, now)
    lo, hi = since, now
    for c in CAMS:
        ingest = driver.counter(f'{RC}/{c}/camera_ingest', ('frames_out',), since, now)
        if not ingest:
            return None
        lo, hi = max(lo, ingest[0][0]), min(hi, ingest[-1][0])
    # the statuses inside the seconds every camera_ingest's statuses cover, so the frames
    # sent are read over the same window (a status before the first of a camera_ingest's
    # would keep the window from ever starting)
    on_time = [b for a, b in zip(pts, pts[1:]) if b[0] - a[0] <= ON_TIME_S and lo <= b[0] <= hi]
    if len(on_time) < 2 or on_time[-1][0] - on_time[0][0] < WINDOW_S:
        return None
    return on_time[0], on_time[-1]


@pytest.fixture
def graph(onnx_models, tmp_path, ros_node):  # noqa: F811
    driver = Driver(ros_node)
    specs = {
        **{f'{c}_ingest': ('camera_ingest', ['--ros-args', '-r', f'__ns:={RC}/{c}', '-r',
                                             f'image_raw:={RC}/center/image_raw'])
           for c in CAMS},
        'perception': ('perception', ['--ros-args', '-r', f'__ns:={RC}', '-p', 'role:=all',
                                      '-p', f'model:={onnx_models.perception}',
                                      '-p', 'threads:=1']),
        'fusion': ('indicator_fusion', ['--ros-args', '-r', f'__ns:={RC}']),
        'controller': ('drive_controller', ['--ros-args', '-r', f'__ns:={RC}', '-p',
                                            'start_enabled:=true']),
    }
    procs: dict[str, NodeProcess] = {}
    starts = [0]

    def start(name: str) -> None:
        script, args = specs[name]
        starts[0] += 1
        procs[name] = NodeProcess(script, args, tmp_path / f'{name}_{starts[0]}.log')

    for name in specs:
        start(name)
    try:
        yield driver, procs, start
    finally:
        for p in procs.values():
            p.stop()


def test_restarted_perception_drives_again_and_gets_every_frame(graph):
    driver, procs, start = graph
    end = time.monotonic() + 60.0
    while time.monotonic() < end and not (matched(driver.sub) and driver.driving_since(0.0)):
        driver.feed(0.5)
    assert driver.driving_since(0.0), {n: p.output()[-400:] for n, p in procs.items()}
    for restart in range(RESTARTS):
        procs['perception'].proc.send_signal(signal.SIGKILL)
        procs['perception'].proc.wait(10)
        start('perception')
        t_restart = time.monotonic()
        end = t_restart + DRIVE_AGAIN_S
        while time.monotonic() < end and not driver.driving_since(t_restart):
            driver.feed(0.25)
        assert driver.driving_since(t_restart), (restart, procs['perception'].output()[-600:])
        t_back = time.monotonic()
        # polled with a deadline: the new process's /diagnostics can reach the probe later
        # than its results reach fusion
        end = time.monotonic() + DRIVE_AGAIN_S
        while time.monotonic() < end and _window(driver, t_back) is None:
            driver.feed(0.5)
        window = _window(driver, t_back)
        assert window is not None, (restart, driver.counter(
            f'{RC}/perception', ('frames_arrived',), t_back, time.monotonic()))
        (t0, got0), (t1, got1) = window
        got = (got1 - got0) / (t1 - t0)
        sent = sum(rate_between(driver.counter(f'{RC}/{c}/camera_ingest', ('frames_out',),
                                               t_back, time.monotonic()), t0, t1)
                   for c in CAMS)
        assert sent >= 30.0, sent           # the old camera_ingest processes kept publishing
        assert got >= 0.9 * sent, (restart, got, sent, window)
        # none lost on the way once it runs (a reader that joins mid-stream may count the
        # samples before it as lost at the start)
        lost = driver.counter(f'{RC}/perception', ('lost_in_transport',), t0, t1)
        assert lost[-1][1] == lost[0][1], lost
        assert all(p.alive() for n, p in procs.items() if n != 'perception')
