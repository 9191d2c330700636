"""`multicam-drive transport`: camera frames between processes, counted (a benchmark and the
measurement behind docs/transport.md).

A usb_cam-like publisher in a process of its own (reliable, depth 10; it loads the package's
Fast DDS profile only in the ``profile`` and ``both`` configurations, as a user's camera
driver does only when the user exports it) sends ``--frames``
frames at ``--hz`` for each frame size x encoding (raw ``sensor_msgs/Image``) and, per size,
as JPEG (``sensor_msgs/CompressedImage``), plus a 1280x960 JPEG of about 600 KB (a camera
bag's frame). The readers, each a separate process started as ``ros2 run`` would:

* ``camera_ingest`` on the raw topic (``/bench/image_raw``), ``perception`` on the same
  raw topic (``-r image:=/bench/image_raw``) and ``e2e_policy`` (pilotnet, which reads the
  driver's full-size centre camera: ``-r center/image_raw:=/bench/image_raw``);
* ``camera_ingest`` with ``transport:=compressed`` and ``-r image_raw:=/left_camera/image_raw``
  (so it reads ``/left_camera/image_raw/compressed``, image_transport's convention) and a
  ``perception`` on its output.

Printed per row: frames sent, frames out of each camera_ingest and perception (counted by
stamp from their outputs), the frames that reached e2e_policy's callback (its cmd_vel
carries no frame stamp, so its own ``frames_arrived`` counts them), the frames each skipped
because it was busy when they arrived (``frames_skipped``: depth 1, newest frame only, by
design) and the frames DDS reported lost on the way into each (``lost_in_transport``), all
from their /diagnostics.

Configurations (``--configs``): ``before`` = the old settings: best-effort camera
subscriptions (through the standard ``qos_overrides`` parameters), no profile anywhere
(``FASTRTPS_DEFAULT_PROFILES_FILE`` set empty); ``after`` = what a user gets (reliable camera
subscriptions; the driver still without the profile); ``profile`` = best-effort readers (as
rviz is) of a driver started with the shipped profile exported: what the profile alone buys;
``both`` = the defaults and a driver with the profile (the recommended setup).

``multicam-drive transport --profile`` prints the shipped profile's path, for::

    export FASTRTPS_DEFAULT_PROFILES_FILE=$(multicam-drive transport --profile)
"""
from __future__ import annotations

import argparse
import json
import os
import queue
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

NS = 1_000_000_000
SIZES = ((640, 480), (1280, 720), (1920, 1080))
ENCODINGS = ('rgb8', 'bgr8', 'yuyv')
RAW_TOPIC = '/bench/image_raw'
JPEG_BASE = '/left_camera/image_raw'
JPEG_TOPIC = JPEG_BASE + '/compressed'
#: a camera bag's JPEG: 1280x960, about 600 KB a message
BAG_JPEG = (1280, 960)
PHASE_GAP_S = 1.5
CONFIGS = ('before', 'after', 'profile', 'both')
#: the readers of the driver's raw topic, in the table's order
RAW_READERS = ('camera_ingest', 'perception', 'e2e_policy')
JPEG_READERS = ('camera_ingest_jpeg', 'perception_jpeg')


@dataclass(frozen=True)
class Phase:
    """One row: ``frames`` frames of one size and encoding (or ``jpeg``) at ``hz``."""

    width: int
    height: int
    encoding: str          # rgb8 | bgr8 | yuyv | ... for raw, 'jpeg' for compressed
    frames: int = 30
    hz: float = 30.0
    noise: int = 0         # jpeg: noise amplitude (sets the compressed size)

    @property
    def transport(self) -> str:
        return 'compressed' if self.encoding == 'jpeg' else 'raw'

    @property
    def topic(self) -> str:
        return JPEG_TOPIC if self.transport == 'compressed' else RAW_TOPIC


def default_phases(frames: int, hz: float, sizes=SIZES, encodings=ENCODINGS) -> list[Phase]:
    """Every size x encoding raw, every size as JPEG, then the 600 KB bag JPEG."""
    out = [Phase(w, h, e, frames, hz) for (w, h) in sizes for e in encodings]
    out += [Phase(w, h, 'jpeg', frames, hz) for (w, h) in sizes]
    out.append(Phase(*BAG_JPEG, 'jpeg', frames, hz, noise=34))
    return out


def stamp_of(phase_index: int, frame: int) -> int:
    """The stamp of frame ``frame`` of phase ``phase_index``: one second per phase."""
    return (100 + phase_index) * NS + frame


# --------------------------------------------------------------------------- the publisher
def frame_message(phase: Phase, seed: int = 0):
    """The message the publisher sends for ``phase`` (its header is set per frame)."""
    import cv2
    from sensor_msgs.msg import CompressedImage, Image

    rng = np.random.default_rng(seed)
    w, h = phase.width, phase.height
    if phase.transport == 'compressed':
        y, x = np.mgrid[0:h, 0:w]
        base = np.stack([x * 255 // w, y * 255 // h, (x + y) * 255 // (w + h)], -1)
        amp = phase.noise or 8
        img = np.clip(base + rng.integers(-amp, amp + 1, (h, w, 3)), 0, 255).astype(np.uint8)
        ok, buf = cv2.imencode('.jpg', img, [cv2.IMWRITE_JPEG_QUALITY, 90])
        msg = CompressedImage(format='bgr8; jpeg compressed bgr8')
        msg.data = buf.tobytes()
        return msg
    from multicam_drive.msg_bridges import encodings as enc

    _rows, step, nbytes = enc.layout(phase.encoding, w, h)
    msg = Image(width=w, height=h, encoding=phase.encoding, step=step)
    msg.data = rng.integers(0, 256, nbytes, dtype=np.uint8).tobytes()
    return msg


def publish(phases: list[Phase], readers: dict[str, int], match_timeout: float,
            reliability: str = 'reliable') -> int:
    """The camera driver: a plain rclpy process (this one must not load the profile);
    ``reliability`` 'best_effort' plays a driver with the sensor-data QoS."""
    import rclpy
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import CompressedImage, Image

    from multicam_drive.msg_bridges.results import make_header

    qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,   # usb_cam's publisher
                     reliability=(ReliabilityPolicy.BEST_EFFORT if reliability == 'best_effort'
                                  else ReliabilityPolicy.RELIABLE),
                     durability=DurabilityPolicy.VOLATILE)
    rclpy.init()
    node = rclpy.create_node('bench_camera')
    pubs = {RAW_TOPIC: node.create_publisher(Image, RAW_TOPIC, qos),
            JPEG_TOPIC: node.create_publisher(CompressedImage, JPEG_TOPIC, qos)}
    end = time.monotonic() + match_timeout
    while any(pubs[t].get_subscription_count() < n for t, n in readers.items()):
        if time.monotonic() > end:
            print(json.dumps({'error': 'readers not matched', 'matched': {
                t: pubs[t].get_subscription_count() for t in readers}}), flush=True)
            return 1
        rclpy.spin_once(node, timeout_sec=0.05)
    time.sleep(0.5)
    for k, phase in enumerate(phases):
        msg = frame_message(phase, seed=k)
        pub = pubs[phase.topic]
        t0 = time.monotonic()
        for i in range(phase.frames):
            msg.header = make_header(stamp_of(k, i), 'camera')
            pub.publish(msg)
            nxt = t0 + (i + 1) / phase.hz
            while (left := nxt - time.monotonic()) > 0:
                time.sleep(min(left, 0.01))
        print(json.dumps({'phase': k, 'sent': phase.frames, 'bytes': len(msg.data)}),
              flush=True)
        time.sleep(PHASE_GAP_S)
    print(json.dumps({'done': True}), flush=True)
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


# --------------------------------------------------------------------------- the readers
@dataclass
class Row:
    phase: Phase
    sent: int = 0
    bytes: int = 0
    out: dict[str, int] = field(default_factory=dict)
    lost: dict[str, int] = field(default_factory=dict)
    #: frames the node's depth-1 reader overwrote while it was busy (by design)
    skipped: dict[str, int] = field(default_factory=dict)
    #: frames that reached the node's callback (its frames_arrived)
    arrived: dict[str, int] = field(default_factory=dict)
    #: whether the phase's last frame came out (a reliable depth-1 reader always gets it)
    last_out: dict[str, bool] = field(default_factory=dict)
    #: the index of the phase's first frame that came out (None: none did)
    first_out: dict[str, int | None] = field(default_factory=dict)


def node_specs(config: str, model: str, e2e_model: str = '') -> dict:
    """The reader processes: name -> graph.NodeSpec (``model``: perception's ONNX file,
    ``e2e_model`` e2e_policy's pilotnet one; empty: the shipped one)."""
    from multicam_drive.graph import NodeSpec

    before = config in ('before', 'profile')

    def params(topic: str, **more) -> dict:
        if model and more.pop('with_model', False):
            more['model'] = model
        if before:
            more[f'qos_overrides.{topic}.subscription.reliability'] = 'best_effort'
        return more

    e2e = {'policy': 'pilotnet', **({'model': e2e_model} if e2e_model else {})}
    return {
        'camera_ingest': NodeSpec('camera_ingest', 'camera_ingest', 'bench',
                                  params(RAW_TOPIC)),
        'perception': NodeSpec('perception', 'perception', 'benchp',
                               params(RAW_TOPIC, with_model=True), [('image', RAW_TOPIC)]),
        'e2e_policy': NodeSpec('e2e_policy', 'e2e_policy', 'benche', params(RAW_TOPIC, **e2e),
                               [('center/image_raw', RAW_TOPIC)]),
        'camera_ingest_jpeg': NodeSpec('camera_ingest_jpeg', 'camera_ingest', 'benchz',
                                       params(JPEG_TOPIC, transport='compressed'),
                                       [('image_raw', JPEG_BASE)]),
        'perception_jpeg': NodeSpec('perception_jpeg', 'perception', 'benchz',
                                    params('/benchz/image', with_model=True)),
    }


#: reader name -> (output topic, its type, the /diagnostics status name); e2e_policy's
#: cmd_vel carries no frame stamp (None: counted from its /diagnostics only)
OUTPUTS = {'camera_ingest': ('/bench/image', 'Image', '/bench/camera_ingest'),
           'perception': ('/benchp/bottom_pixels', 'Image', '/benchp/perception'),
           'e2e_policy': (None, None, '/benche/e2e_policy'),
           'camera_ingest_jpeg': ('/benchz/image', 'Image', '/benchz/camera_ingest'),
           'perception_jpeg': ('/benchz/bottom_pixels', 'Image', '/benchz/perception')}


def reader_env(config: str, base: dict | None = None) -> dict:
    """The readers' environment: ``before`` sets the profile variable empty (Fast DDS
    defaults, and run_node leaves a variable the user set alone)."""
    from multicam_drive import graph
    from multicam_drive.drive_nodes.transport import PROFILE_VARS

    env = graph.ros_env(base)
    for v in PROFILE_VARS:
        env.pop(v, None)
    if config in ('before', 'profile', 'both'):
        env[PROFILE_VARS[0]] = ''       # the readers: no profile (run_node adds none either)
    return env


def publisher_env(config: str, base: dict | None = None) -> dict:
    """The camera driver's environment: Fast DDS defaults, or with ``config`` 'profile' the
    shipped profile exported."""
    from multicam_drive import graph
    from multicam_drive.drive_nodes.transport import PROFILE_VARS, profile_path

    env = graph.ros_env(base)
    for v in PROFILE_VARS:
        env.pop(v, None)
    if config in ('profile', 'both'):
        env[PROFILE_VARS[0]] = str(profile_path())
    return env


class _Probe:
    """Counts each reader's outputs by stamp and keeps its latest /diagnostics values."""

    def __init__(self, readers: tuple[str, ...] = tuple(OUTPUTS)):
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.context import Context
        from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import Image

        self.ctx = Context()
        rclpy.init(context=self.ctx)
        self.node = rclpy.create_node(f'transport_probe_{os.getpid()}', context=self.ctx)
        deep = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=500,
                          reliability=ReliabilityPolicy.RELIABLE)
        self.stamps: dict[str, set[int]] = {name: set() for name in readers}
        self.diag: dict[str, dict[str, str]] = {}
        self.subs = {}
        for name in readers:
            topic = OUTPUTS[name][0]
            if topic is None:
                continue
            self.subs[name] = self.node.create_subscription(
                Image, topic, lambda m, n=name: self.stamps[n].add(
                    m.header.stamp.sec * NS + m.header.stamp.nanosec), deep)
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag, deep)
        from rclpy.executors import SingleThreadedExecutor

        self.executor = SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(self.node)

    def _on_diag(self, msg) -> None:
        for st in msg.status:
            self.diag[st.name] = {kv.key: kv.value for kv in st.values}

    def spin(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while (left := end - time.monotonic()) > 0:
            self.executor.spin_once(timeout_sec=min(left, 0.05))

    def matched(self) -> bool:
        """Every output matched, and a /diagnostics status from each reader without one."""
        return (all(s.get_publisher_count() > 0 for s in self.subs.values())
                and all(OUTPUTS[n][2] in self.diag for n in self.stamps if n not in self.subs))

    def count(self, name: str, key: str) -> int | None:
        """A counter from reader ``name``'s latest /diagnostics (None: not reported)."""
        v = self.diag.get(OUTPUTS[name][2], {}).get(key)
        return int(v) if v is not None and v.isdigit() else None

    def close(self) -> None:
        import rclpy

        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.shutdown(context=self.ctx)


def _reader_lines(stream, q: queue.Queue) -> None:
    for line in stream:
        q.put(line)
    q.put(None)


def measure(config: str, phases: list[Phase], model: str, start_timeout: float = 60.0,
            log_dir: Path | None = None, publisher_reliability: str = 'reliable',
            readers: tuple[str, ...] = tuple(OUTPUTS), e2e_model: str = ''
            ) -> tuple[list[Row], dict[str, dict[str, str]]]:
    """Start ``readers`` (names of :data:`OUTPUTS`) with ``config``, run the publisher
    through ``phases``, count. Returns the rows and each reader's last /diagnostics values.
    ``Row.out`` of e2e_policy is the frames that reached its callback (``frames_arrived``);
    its ``last_out`` and ``first_out`` are not known (no stamped output)."""
    from multicam_drive import graph

    env = reader_env(config)
    domain = env['ROS_DOMAIN_ID']
    log_dir = Path(tempfile.mkdtemp(prefix='transport_bench_')) if log_dir is None else log_dir
    group = graph.ProcessGroup(log_dir / config, env=env)
    probe = pub = None
    saved = {k: os.environ.get(k) for k in ('ROS_DOMAIN_ID', 'ROS_AUTOMATIC_DISCOVERY_RANGE')}
    try:
        os.environ['ROS_DOMAIN_ID'] = domain
        os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = env['ROS_AUTOMATIC_DISCOVERY_RANGE']
        for name, spec in node_specs(config, model, e2e_model).items():
            if name in readers:
                group.start(spec)
        probe = _Probe(readers)
        end = time.monotonic() + start_timeout
        while not probe.matched():
            if (gone := group.unexpected_exit()) is not None:
                raise graph.StartError(gone[0], f'exited with {gone[1]} at start-up '
                                       f'(log: {group.log_path(gone[0])})')
            if time.monotonic() > end:
                raise graph.StartError('readers', f'outputs not matched in {start_timeout} s')
            probe.spin(0.1)
        probe.spin(1.0)
        pub_env = publisher_env(config)
        pub_env['ROS_DOMAIN_ID'] = domain
        spec = json.dumps({'phases': [asdict(p) for p in phases],
                           'readers': {
                               RAW_TOPIC: len(set(RAW_READERS) & set(readers)),
                               JPEG_TOPIC: int('camera_ingest_jpeg' in readers)},
                           'reliability': publisher_reliability})
        pub = subprocess.Popen([sys.executable, '-m', 'multicam_drive.tools.transport_bench',
                                '--publish', spec], env=pub_env, stdout=subprocess.PIPE,
                               text=True)
        lines: queue.Queue = queue.Queue()
        threading.Thread(target=_reader_lines, args=(pub.stdout, lines), daemon=True).start()
        rows = [Row(p) for p in phases]
        counters = {'lost': 'lost_in_transport', 'skipped': 'frames_skipped',
                    'arrived': 'frames_arrived'}
        last = {(name, c): 0 for name in readers for c in counters}
        pending: list[tuple[float, int]] = []
        timeout = time.monotonic() + start_timeout + sum(
            p.frames / p.hz + PHASE_GAP_S + 2.0 for p in phases)
        done = False
        while not (done and not pending):
            if time.monotonic() > timeout:
                raise graph.StartError('publisher', 'did not finish')
            probe.spin(0.05)
            while not lines.empty():
                line = lines.get()
                if line is None:
                    done = True
                    break
                ev = json.loads(line)
                if 'error' in ev:
                    raise graph.StartError('publisher', line.strip())
                if 'phase' in ev:
                    rows[ev['phase']].sent, rows[ev['phase']].bytes = ev['sent'], ev['bytes']
                    # diagnostics come once a second: read the counters 1.3 s later
                    pending.append((time.monotonic() + 1.3, ev['phase']))
                done = done or ev.get('done', False)
            while pending and time.monotonic() >= pending[0][0]:
                _, k = pending.pop(0)
                for name in readers:
                    for attr, key in counters.items():
                        now = probe.count(name, key)
                        if now is not None:
                            getattr(rows[k], attr)[name] = now - last[name, attr]
                            last[name, attr] = now
        pub.wait(timeout=10)
        probe.spin(1.2)      # the last diagnostics
        for k, row in enumerate(rows):
            lo, hi = stamp_of(k, 0), stamp_of(k, row.phase.frames)
            for name in readers:
                if name not in probe.subs:
                    row.out[name] = row.arrived.get(name, 0)
                    continue
                got = [s - lo for s in probe.stamps[name] if lo <= s < hi]
                row.out[name] = len(got)
                row.last_out[name] = hi - 1 - lo in got
                row.first_out[name] = min(got) if got else None
        return rows, {name: dict(probe.diag.get(OUTPUTS[name][2], {})) for name in readers}
    finally:
        if probe is not None:
            probe.close()
        if pub is not None and pub.poll() is None:
            pub.kill()
            pub.wait(5)
        group.stop()
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _reader_columns(row: Row) -> list[str]:
    """camera_ingest, perception, e2e_policy (``-`` for JPEG rows: it reads raw frames), then
    skipped and lost as ingest/perc./e2e."""
    names = RAW_READERS if row.phase.transport == 'raw' else JPEG_READERS + ('',)

    def cell(values: dict, n: str) -> str:
        return str(values.get(n, '?')) if n else '-'

    return [cell(row.out, n) for n in names] + [
        '/'.join(cell(getattr(row, a), n) for n in names) for a in ('skipped', 'lost')]


def format_table(results: dict[str, list[Row]]) -> str:
    """A markdown table: one line per phase, the configs side by side."""
    configs = list(results)
    head = ['frame', 'encoding', 'transport', 'KB', 'sent']
    for c in configs:
        head += [f'{c}: camera_ingest', f'{c}: perception', f'{c}: e2e_policy (arrived)',
                 f'{c}: skipped (ingest/perc./e2e)', f'{c}: lost (ingest/perc./e2e)']
    lines = ['| ' + ' | '.join(head) + ' |', '|' + '---|' * len(head)]
    for k, row in enumerate(results[configs[0]]):
        p = row.phase
        cells = [f'{p.width}x{p.height}', p.encoding, p.transport, f'{row.bytes / 1024:.0f}',
                 str(row.sent)]
        for c in configs:
            cells += _reader_columns(results[c][k])
        lines.append('| ' + ' | '.join(cells) + ' |')
    return '\n'.join(lines)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('--profile', action='store_true',
                        help="print the shipped Fast DDS profile's path and exit")
    parser.add_argument('--configs', default='before,after',
                        help='comma-separated: before (best-effort subscriptions, no '
                        'profile), after (the defaults), profile (best-effort readers, the '
                        'driver with the shipped profile), both (the defaults, the driver '
                        'with the profile)')
    parser.add_argument('--frames', type=int, default=30, help='frames per row')
    parser.add_argument('--hz', type=float, default=30.0, help='publish rate')
    parser.add_argument('--model', default='', help='perception ONNX file (default: the '
                        'shipped one)')
    parser.add_argument('--e2e-model', default='', help="e2e_policy's pilotnet ONNX file "
                        '(default: the shipped one)')
    parser.add_argument('--json', default=None, help='also write the counts here')


def run(args: argparse.Namespace) -> int:
    from multicam_drive import graph
    from multicam_drive.drive_nodes.transport import profile_path

    if args.profile:
        print(profile_path())
        return 0
    configs = [c.strip() for c in args.configs.split(',') if c.strip()]
    bad = [c for c in configs if c not in CONFIGS]
    if bad or not configs:
        print(f'multicam-drive transport: error: --configs: unknown {bad}', file=sys.stderr)
        return 2
    phases = default_phases(args.frames, args.hz)
    results = {}
    try:
        for c in configs:
            results[c] = measure(c, phases, args.model, e2e_model=args.e2e_model)[0]
    except graph.StartError as exc:
        print(f'multicam-drive transport: error: {exc}', file=sys.stderr)
        return 1
    print(format_table(results))
    if args.json:
        Path(args.json).write_text(json.dumps(
            {c: [{**asdict(r.phase), 'sent': r.sent, 'bytes': r.bytes, 'out': r.out,
                  'skipped': r.skipped, 'lost': r.lost, 'arrived': r.arrived}
                 for r in rows]
             for c, rows in results.items()}, indent=1))
    return 0


def _publish_main(spec: str) -> int:
    cfg = json.loads(spec)
    return publish([Phase(**p) for p in cfg['phases']], cfg['readers'],
                   cfg.get('match_timeout', 60.0), cfg.get('reliability', 'reliable'))


if __name__ == '__main__':
    if len(sys.argv) == 3 and sys.argv[1] == '--publish':
        raise SystemExit(_publish_main(sys.argv[2]))
    raise SystemExit('usage: multicam-drive transport [--profile] (this module runs the '
                     'benchmark publisher with --publish SPEC)')
