"""`multicam-drive bench`: pipeline throughput and latency over DDS (a benchmark, not a test).

Plays a three-camera bag (``--bag``, or one generated on the fly in the simulator) as fast as
the graph accepts it through camera_ingest x3 -> perception (x3, or one ``role all`` with
``--perception all``) -> indicator_fusion -> drive_controller (``start_enabled:=true``), all
separate processes over DDS, and prints:

* ``triples_per_s``: pipelined phase (``--inflight`` triples in flight), and
  ``triples_per_s_lockstep`` (one triple in flight: each waits for its cmd_vel);
* ``latency_ms_p50`` / ``latency_ms_p99``: wall time from publishing a triple (restamped
  with the bench's clock) to receiving the cmd_vel it causes, in the lock-step phase (the
  controller answers each fresh indicators message at once: the first cmd_vel that arrives
  after the indicators message whose stamp names the triple answers it; commands the
  controller's own timer sends in between answer nothing, see :func:`pair_commands`);
  ``pipelined_latency_ms_*`` the same with ``--inflight`` triples in flight;
* ``perception_ms_<runtime>`` / ``perception_triple_ms_<runtime>``: one frame (batch 1) and
  one triple (batch 3) of the bag's frames, 1 thread, for torch and every installed runtime
  (``onnxruntime``, ``openvino``, ``openvino_bf16``: multicam_drive.models.runtime) in
  turn, the same frames and weights for all; ``ort_speedup`` = torch / ONNX Runtime a frame;
  ``runtime``: the one the graph's perception ran (``--runtime``, default auto);
* ``rss_mb``: peak resident memory per node process; ``sim_steps_per_s`` of the simulator;
* ``cpu_ms_per_triple`` / ``cpu_ms_per_triple_lockstep``: CPU time (user + system, from
  /proc) each node process and the bench's own publisher (``bench``) spent per published
  triple in the pipelined / lock-step phase: where the milliseconds go, process by process
  (the sum over processes / the core count bounds the throughput).

``--ingest off`` leaves camera_ingest out: perception reads the cameras' ``image_raw``
itself (it converts and resizes any Image; docs/speed.md measures both).

Weights: ``--model`` (an ONNX file, with ``--checkpoint`` for the torch side), else the
shipped ``models/weights/perception.onnx`` (+ ``perception.pt`` next to it if present), else
a seeded random PerceptionNet exported here (torch then times that very network).
Without a checkpoint for a given ONNX file, torch times a random-weight network of the same
architecture and the JSON says so (``torch_weights``).

Errors (a bag that is missing, corrupt or lacks the camera topics; a bad model file; a node
that dies at start-up) print one line naming the file / node and exit 1.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

CAMERAS = ('left', 'center', 'right')
TOPICS = tuple(f'/{c}/image_raw' for c in CAMERAS)
IMAGE_TYPE = 'sensor_msgs/msg/Image'
SEED = 1234
NS = 1_000_000_000


class BenchError(RuntimeError):
    """A problem that ends the bench with one line (names the file or node)."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``multicam-drive bench``."""
    parser.add_argument('--bag', default=None, help='three-camera bag (topics '
                        f'{", ".join(TOPICS)}, {IMAGE_TYPE}); default: generate one')
    parser.add_argument('--frames', type=int, default=40,
                        help='generated bag: simulator steps (triples) to record')
    parser.add_argument('--triples', type=int, default=300,
                        help='triples timed in each phase (the bag is looped, restamped)')
    parser.add_argument('--warmup', type=int, default=20, help='untimed triples first')
    parser.add_argument('--inflight', type=int, default=3,
                        help='pipelined phase: triples in flight at once')
    parser.add_argument('--perception', choices=('per-camera', 'all'), default='per-camera',
                        help='three perception processes, or one batched role-all process')
    parser.add_argument('--ingest', choices=('on', 'off'), default='on',
                        help='camera_ingest x3 in front of perception, or perception reading '
                        'image_raw itself')
    parser.add_argument('--executor', choices=('events', 'single'), default='events',
                        help="nodes' executor: rclpy's C++ EventsExecutor or the default "
                        'SingleThreadedExecutor (MULTICAM_DRIVE_EXECUTOR)')
    parser.add_argument('--model', default=None, help='perception ONNX file')
    parser.add_argument('--runtime', default='auto',
                        choices=('auto', 'onnxruntime', 'openvino', 'openvino-bf16'),
                        help="the perception nodes' runtime (auto = the fastest installed)")
    parser.add_argument('--checkpoint', default=None,
                        help='perception.pt holding the same weights (torch timing)')
    parser.add_argument('--infer-repeats', type=int, default=60,
                        help='frames timed per runtime for the ORT vs torch figure')
    parser.add_argument('--sim-steps', type=int, default=150,
                        help='simulator steps timed for sim_steps_per_s (0 = skip)')
    # 0.5 s: drive_controller's own input timeout (params.py), the age at which a robot
    # stops for want of fresh indicators; a longer wait lets a few triples the graph
    # dropped (newest-only readers) hold every in-flight slot and stall the phase
    parser.add_argument('--timeout', type=float, default=0.5,
                        help='a triple with no cmd_vel after this many seconds is lost')
    parser.add_argument('--work-dir', default=None,
                        help='bag, models and node logs (default: a new temp folder)')
    parser.add_argument('--json', action='store_true', help='print JSON only')


# ------------------------------------------------------------------ pure helpers

def latency_summary(latencies_s: list[float]) -> dict:
    """p50 / p99 / mean / max in ms of a list of latencies in seconds (None when empty)."""
    if not latencies_s:
        return {'latency_ms_p50': None, 'latency_ms_p99': None, 'latency_ms_mean': None,
                'latency_ms_max': None}
    ms = np.asarray(latencies_s, dtype=np.float64) * 1e3
    return {'latency_ms_p50': round(float(np.percentile(ms, 50)), 3),
            'latency_ms_p99': round(float(np.percentile(ms, 99)), 3),
            'latency_ms_mean': round(float(ms.mean()), 3),
            'latency_ms_max': round(float(ms.max()), 3)}


REORDER_S = 0.001


def pair_commands(inds: list[tuple[int, float]], cmd_times: list[float],
                  sent: dict[int, float]) -> dict[int, float]:
    """Latency (s) per triple stamp: the indicators message (stamp, arrival time) is
    answered by the first cmd_vel that arrives after it (or at most ``REORDER_S`` before: the
    probe's one executor may take two messages that are both waiting in either order) and
    after the triple was published (``sent``: stamp -> publish time; other stamps are not
    the bench's).

    By arrival, not by count: an indicators message the controller skips (its reader keeps
    the newest) or a watchdog zero would shift every later pair of a count by one; here an
    error stays with the one triple.
    """
    out = {}
    j = 0
    for stamp, t_ind in sorted(inds, key=lambda x: x[1]):
        if stamp not in sent or stamp in out:
            continue
        t0 = max(t_ind - REORDER_S, sent[stamp])
        while j < len(cmd_times) and cmd_times[j] < t0:
            j += 1
        if j == len(cmd_times):
            break
        out[stamp] = cmd_times[j] - sent[stamp]
    return out


def cpu_seconds(pid: int) -> float | None:
    """User + system CPU time (s) of a live process, from /proc/<pid>/stat."""
    try:
        fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')
    except (OSError, ValueError, IndexError):
        return None


def cpu_per_triple(before: dict[str, float], after: dict[str, float],
                   triples: int) -> dict[str, float]:
    """ms of CPU per triple per process between two :func:`cpu_seconds` snapshots, and
    their ``total``."""
    out = {k: round((after[k] - before[k]) / max(1, triples) * 1e3, 3)
           for k in before if k in after}
    out['total'] = round(sum(out.values()), 3)
    return out


def generate_bag(path: Path, frames: int, seed: int = 0, width: int = 160,
                 height: int = 128) -> Path:
    """A small three-camera bag from the simulator (expert driving, rgb8 at ``width`` x
    ``height``, 20 Hz stamps)."""
    from rclpy.serialization import serialize_message
    from tqdm import tqdm

    from multicam_drive.bags.rosbag2 import write_bag
    from multicam_drive.msg_bridges.image import numpy_to_image
    from multicam_drive.msg_bridges.results import make_header
    from multicam_drive.sim import SimEnv
    from multicam_drive.sim.expert import Expert

    env = SimEnv(seed, 'simple', task='with_map', width=width, height=height)
    records = []
    try:
        ex = Expert()
        env.reset()
        t0 = 1_000 * NS
        for i in tqdm(range(frames), desc='simulating bag', unit='step', leave=False,
                      disable=None):
            obs = env.step(*ex.act(env), 0.05)
            stamp = t0 + i * 50_000_000
            for cam in CAMERAS:
                msg = numpy_to_image(obs.images[cam], 'rgb8',
                                     make_header(stamp, f'{cam}_camera'))
                records.append((f'/{cam}/image_raw', IMAGE_TYPE, stamp,
                                serialize_message(msg)))
    finally:
        env.close()
    write_bag(path, records)
    return path


def read_triples(path: str | Path) -> list[tuple]:
    """The bag's (left, center, right) Image messages, matched by header stamp.

    Raises :class:`multicam_drive.bags.rosbag2.BagError` (file + problem) for a missing, corrupt or
    truncated bag, camera topics that are absent or of the wrong type, or no complete triple.
    """
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import Image

    from multicam_drive.bags.rosbag2 import BagError, open_reader, select_topics, verify

    reader = open_reader(path)
    try:
        selected, conns = select_topics(reader, path, list(TOPICS), {})
        wrong = [f'{t.name} is {t.type}' for t in selected if t.type != IMAGE_TYPE]
        if wrong:
            raise BagError(path, f'camera topics must be {IMAGE_TYPE}: {", ".join(wrong)}')
        verify(reader, path, conns)
        by_stamp: dict[int, dict[str, Image]] = {}
        for c, _t, data in reader.messages(connections=conns):
            try:
                msg = deserialize_message(bytes(data), Image)
            except Exception as exc:  # noqa: BLE001 - any CDR failure = corrupt record
                raise BagError(path, f'{c.topic}: record is not a valid {IMAGE_TYPE}: '
                                     f'{exc}') from None
            ns = msg.header.stamp.sec * NS + msg.header.stamp.nanosec
            by_stamp.setdefault(ns, {})[c.topic.split('/')[1]] = msg
    finally:
        reader.close()
    triples = [tuple(d[c] for c in CAMERAS) for _, d in sorted(by_stamp.items())
               if len(d) == 3]
    if not triples:
        raise BagError(path, 'no complete camera triple (left, center, right with one '
                             'header stamp)')
    return triples


def resolve_models(model: str | None, checkpoint: str | None, work: Path) -> dict:
    """ONNX path + the torch module with the same weights (or a random one, flagged)."""
    import torch

    from multicam_drive.models.networks import PerceptionExport, PerceptionNet
    from multicam_drive.models.runtime import PerceptionRuntime, default_perception_path

    if model is None and default_perception_path().is_file():
        model = str(default_perception_path())
        pt = default_perception_path().with_suffix('.pt')
        checkpoint = checkpoint or (str(pt) if pt.is_file() else None)
    if model is None:
        from multicam_drive.models.export import export_module

        torch.manual_seed(SEED)
        net = PerceptionNet(160, 128).eval()
        onnx_path = work / 'perception_random.onnx'
        example = torch.randint(0, 256, (3, 128, 160, 3), dtype=torch.uint8,
                                generator=torch.Generator().manual_seed(SEED))
        export_module(PerceptionExport(net).eval(), example, onnx_path, 'images',
                      ['bottom_rows', 'bottom_confidence', 'steering', 'p_intersection'],
                      {'format': 'multicam_drive.onnx/1', 'kind': 'perception',
                       'config': {'random_init_seed': SEED}})
        return {'onnx': onnx_path, 'torch': PerceptionExport(net).eval(),
                'torch_weights': f'same as the ONNX file (random init, seed {SEED}; no '
                                 'trained weights shipped)'}
    runtime = PerceptionRuntime(model)   # ModelFileError names the file
    if checkpoint:
        from multicam_drive.models.registry import load_model

        net, _ = load_model(checkpoint, 'perception')
        return {'onnx': Path(model), 'torch': PerceptionExport(net).eval(),
                'torch_weights': f'same weights ({checkpoint})'}
    torch.manual_seed(SEED)
    net = PerceptionNet(runtime.width, runtime.height).eval()
    return {'onnx': Path(model), 'torch': PerceptionExport(net).eval(),
            'torch_weights': 'random init of the same architecture (no checkpoint for '
                             f'{model}); speed only'}


def _ms_per_call(fn, batches: list[np.ndarray]) -> float:
    """Mean ms of ``fn(batch)`` over ``batches`` after five untimed calls."""
    for b in batches[:5]:
        fn(b)
    t0 = time.perf_counter()
    for b in batches:
        fn(b)
    return (time.perf_counter() - t0) / len(batches) * 1e3


def time_perception(onnx_path: Path, torch_module, frames: np.ndarray, repeats: int) -> dict:
    """ms per frame (batch 1) and per triple (batch 3), 1 thread, of torch eager and every
    installed runtime on the same ``frames`` (consecutive frames = the bag's triples)."""
    import torch

    from multicam_drive.models.runtime import PerceptionRuntime, installed_runtimes

    torch.set_num_threads(1)
    n = max(1, repeats)
    ones = [frames[i % len(frames)][None] for i in range(n)]
    k = max(1, len(frames) // 3)
    threes = [frames[3 * (i % k):3 * (i % k) + 3] for i in range(n)]
    out: dict = {}
    # torch first: ORT's worker threads would spin and steal the core if interleaved
    with torch.no_grad():
        def run_torch(b):
            return torch_module(torch.from_numpy(b))

        out['perception_ms_torch'] = round(_ms_per_call(run_torch, ones), 3)
        out['perception_triple_ms_torch'] = round(_ms_per_call(run_torch, threes), 3)
    for name in installed_runtimes():
        rt = PerceptionRuntime(onnx_path, threads=1, runtime=name)
        key = name.replace('-', '_')
        out[f'perception_ms_{key}'] = round(_ms_per_call(rt.infer, ones), 3)
        out[f'perception_triple_ms_{key}'] = round(_ms_per_call(rt.infer, threes), 3)
        del rt
    out['ort_speedup'] = round(out['perception_ms_torch'] / out['perception_ms_onnxruntime'], 2)
    out.update({'perception_threads': 1, 'perception_frames_timed': n})
    return out


# ------------------------------------------------------------------ the graph

def graph_specs(onnx_path: Path, perception: str, runtime: str = 'auto',
                ingest: bool = True) -> list:
    """camera_ingest x3 (``ingest``; else perception reads image_raw), perception (x3 or
    role all), fusion, controller (enabled)."""
    from multicam_drive.graph import NodeSpec

    specs = ([NodeSpec(f'{c}/camera_ingest', 'camera_ingest', c) for c in CAMERAS]
             if ingest else [])
    params = {'model': str(onnx_path), 'runtime': runtime}
    if perception == 'all':
        remaps = [] if ingest else [(f'{c}/image', f'{c}/image_raw') for c in CAMERAS]
        specs.append(NodeSpec('perception', 'perception', '', {'role': 'all', **params},
                              remaps=remaps))
    else:
        remaps = [] if ingest else [('image', 'image_raw')]
        specs += [NodeSpec(f'{c}/perception', 'perception', c, {'role': c, **params},
                           remaps=remaps) for c in CAMERAS]
    # the bench's triples carry one exact stamp: fuse exactly matched frames only
    specs.append(NodeSpec('indicator_fusion', 'indicator_fusion', '',
                          {'stamp_tolerance': 0.0}))
    specs.append(NodeSpec('drive_controller', 'drive_controller', '',
                          {'start_enabled': True, 'timeout': 1.0}))
    return specs


class _Probe:
    """The bench's own node: camera publishers, indicators + cmd_vel subscribers."""

    def __init__(self):
        import rclpy
        from geometry_msgs.msg import Twist
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import Image, JointState

        from multicam_drive.drive_nodes.qos import CAMERA_PUB_QOS

        self.ctx = Context()
        rclpy.init(args=[], context=self.ctx)
        self.node = rclpy.create_node('bench_probe', context=self.ctx)
        self.pubs = [self.node.create_publisher(Image, t, CAMERA_PUB_QOS) for t in TOPICS]
        self.ind_stamps: list[int] = []
        self.ind_times: list[float] = []
        self.cmd_times: list[float] = []
        # every message, none overwritten while the probe publishes: the pairing needs them
        record = QoSProfile(depth=200, history=HistoryPolicy.KEEP_LAST,
                            reliability=ReliabilityPolicy.RELIABLE)
        self.node.create_subscription(JointState, '/indicators', self._on_ind, record)
        self.node.create_subscription(Twist, '/cmd_vel', self._on_cmd, record)
        self.executor = SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(self.node)

    def _on_ind(self, msg) -> None:
        self.ind_stamps.append(msg.header.stamp.sec * NS + msg.header.stamp.nanosec)
        self.ind_times.append(time.perf_counter())

    def _on_cmd(self, msg) -> None:
        del msg
        self.cmd_times.append(time.perf_counter())

    def spin(self, seconds: float) -> None:
        end = time.perf_counter() + seconds
        while True:
            self.executor.spin_once(timeout_sec=max(0.0, min(0.005, end - time.perf_counter())))
            if time.perf_counter() >= end:
                return

    def connected(self) -> bool:
        return (all(p.get_subscription_count() > 0 for p in self.pubs)
                and self.node.count_publishers('/cmd_vel') > 0
                and self.node.count_publishers('/indicators') > 0)

    def publish(self, triple, stamp_ns: int) -> float:
        sec, nsec = divmod(stamp_ns, NS)
        for pub, msg in zip(self.pubs, triple):
            msg.header.stamp.sec, msg.header.stamp.nanosec = sec, nsec
            pub.publish(msg)
        return time.perf_counter()

    def close(self) -> None:
        import rclpy

        self.node.destroy_node()
        rclpy.try_shutdown(context=self.ctx)


def run_phase(probe: _Probe, triples: list, count: int, inflight: int, timeout: float,
              group, rss: dict, check_alive) -> dict:
    """Publish ``count`` triples keeping ``inflight`` in flight; latency per answered one."""
    from tqdm import tqdm

    from multicam_drive.graph import rss_mb

    probe.spin(0.3)                     # quiescent: no triple in flight
    probe.ind_stamps.clear()
    probe.ind_times.clear()
    probe.cmd_times.clear()

    def cpu_now() -> dict[str, float]:
        got = {name: cpu_seconds(p.pid) for name, p in group.procs.items()}
        got['bench'] = time.process_time()
        return {k: v for k, v in got.items() if v is not None}

    cpu0 = cpu_now()
    sent: dict[int, float] = {}
    pending: dict[int, float] = {}
    answered: dict[int, float] = {}
    lost = 0
    stamp = time.time_ns()
    t_start = time.perf_counter()
    last_rss = 0.0
    with tqdm(total=count, desc=f'bench (in flight {inflight})', unit='triple', leave=False,
              disable=None) as bar:
        i = 0
        while i < count or pending:
            if i < count and len(pending) < inflight:
                stamp = max(stamp + 1_000_000, time.time_ns())
                t = probe.publish(triples[i % len(triples)], stamp)
                sent[stamp] = pending[stamp] = t
                i += 1
                continue
            probe.executor.spin_once(timeout_sec=0.002)
            new = pair_commands(list(zip(probe.ind_stamps, probe.ind_times)),
                                probe.cmd_times, sent)
            newest = max(new, default=None)
            now = time.perf_counter()
            for s in list(pending):
                if s in new:
                    answered[s] = new[s]
                    del pending[s]
                    bar.update()
                elif now - pending[s] > timeout or (newest is not None and s < newest):
                    del pending[s]       # dropped on the way (or never answered)
                    lost += 1
                    bar.update()
            if now - last_rss > 0.5:
                last_rss = now
                check_alive()
                for name, p in group.procs.items():
                    v = rss_mb(p.pid)
                    if v is not None:
                        rss[name] = max(rss.get(name, 0.0), round(v, 1))
    elapsed = time.perf_counter() - t_start
    cpu = cpu_per_triple(cpu0, cpu_now(), count)
    done = len(answered)
    return {'triples': count, 'answered': done, 'lost': lost, 'elapsed_s': round(elapsed, 3),
            'cpu_ms_per_triple': cpu,
            'triples_per_s': round(done / elapsed, 2) if elapsed > 0 else None,
            **latency_summary(list(answered.values()))}


def run_graph(args, triples: list, onnx_path: Path, work: Path) -> dict:
    """Start the graph, warm up, run the lock-step and the pipelined phase."""
    from multicam_drive import graph

    env = graph.ros_env()
    env['MULTICAM_DRIVE_EXECUTOR'] = args.executor
    os.environ.update({k: env[k] for k in ('ROS_AUTOMATIC_DISCOVERY_RANGE', 'ROS_DOMAIN_ID')})
    group = graph.ProcessGroup(work / 'logs', env)
    rss: dict[str, float] = {}

    def check_alive() -> None:
        if (dead := group.unexpected_exit()) is not None:
            name, rc = dead
            raise BenchError(f'node {name} exited (code {rc}): {group.tail(name, 3)}')

    probe = None
    try:
        for spec in graph_specs(onnx_path, args.perception, args.runtime,
                                args.ingest == 'on'):
            group.start(spec)
        probe = _Probe()
        deadline = time.monotonic() + 60.0
        while not probe.connected():
            check_alive()
            if time.monotonic() > deadline:
                raise BenchError('the graph did not connect within 60 s (logs in '
                                 f'{work / "logs"})')
            probe.spin(0.1)
        # warm-up: until cmd_vel answers triples (all six perception outputs are flowing)
        stamp = time.time_ns()
        got = 0
        deadline = time.monotonic() + 60.0
        while got < max(3, args.warmup):
            check_alive()
            if time.monotonic() > deadline:
                raise BenchError('no cmd_vel answered the warm-up triples within 60 s')
            stamp = max(stamp + 1_000_000, time.time_ns())
            n0 = len(probe.ind_stamps)
            probe.publish(triples[got % len(triples)], stamp)
            probe.spin(0.1)
            got += len(probe.ind_stamps) > n0 and probe.ind_stamps[-1] == stamp
        lock = run_phase(probe, triples, args.triples, 1, args.timeout, group, rss,
                         check_alive)
        pipe = run_phase(probe, triples, args.triples, max(1, args.inflight), args.timeout,
                         group, rss, check_alive)
        return {'lockstep': lock, 'pipelined': pipe, 'rss_mb': rss}
    finally:
        if probe is not None:
            probe.close()
        group.stop(timeout=10.0)


def run(args: argparse.Namespace) -> int:
    """Run the bench; print the figures (JSON with ``--json``). 1 on a bad input / node."""
    from multicam_drive.bags.rosbag2 import BagError
    from multicam_drive.models.errors import ModelFileError
    from multicam_drive.models.runtime import resolve_runtime

    os.environ.setdefault('OMP_NUM_THREADS', '1')
    try:
        # inputs are checked before anything is written (a bad bag or model leaves no folder)
        triples = read_triples(args.bag) if args.bag else None
        if args.model:
            from multicam_drive.models.runtime import PerceptionRuntime

            PerceptionRuntime(args.model)
        work = Path(args.work_dir) if args.work_dir else Path(tempfile.mkdtemp(
            prefix='multicam_drive_bench_'))
        work.mkdir(parents=True, exist_ok=True)
        bag = Path(args.bag) if args.bag else work / 'bench_bag'
        if triples is None:
            if not bag.exists():
                generate_bag(bag, max(1, args.frames))
            triples = read_triples(bag)
        models = resolve_models(args.model, args.checkpoint, work)
        frames = np.stack([_rgb(m) for t in triples for m in t])
        timing = time_perception(models['onnx'], models['torch'], frames, args.infer_repeats)
        del models['torch']
        sim = {}
        if args.sim_steps > 0:
            from multicam_drive.tools.sim_tools import bench as sim_bench

            s = sim_bench(args.sim_steps, 0, 'complex')
            sim = {'sim_steps_per_s': s['sim_steps_per_s'], 'sim_scenario': s['scenario']}
        g = run_graph(args, triples, models['onnx'], work)
    except (BagError, ModelFileError, BenchError) as exc:
        print(f'multicam-drive bench: error: {exc}', file=sys.stderr)
        return 1
    lock, pipe = g['lockstep'], g['pipelined']
    result = {
        'triples_per_s': pipe['triples_per_s'],
        'triples_per_s_lockstep': lock['triples_per_s'],
        'latency_ms_p50': lock['latency_ms_p50'], 'latency_ms_p99': lock['latency_ms_p99'],
        'latency_ms_mean': lock['latency_ms_mean'], 'latency_ms_max': lock['latency_ms_max'],
        'pipelined_latency_ms_p50': pipe['latency_ms_p50'],
        'pipelined_latency_ms_p99': pipe['latency_ms_p99'],
        **timing, 'torch_weights': models['torch_weights'],
        'rss_mb': g['rss_mb'], 'cpu_ms_per_triple': pipe['cpu_ms_per_triple'],
        'cpu_ms_per_triple_lockstep': lock['cpu_ms_per_triple'], **sim,
        'lost_lockstep': lock['lost'], 'lost_pipelined': pipe['lost'],
        'triples_timed': args.triples, 'inflight': args.inflight,
        'perception': args.perception, 'ingest': args.ingest, 'executor': args.executor,
        'runtime': resolve_runtime(args.runtime), 'bag': str(bag),
        'bag_triples': len(triples),
        'model': str(models['onnx']), 'cpu_count': os.cpu_count(),
    }
    if args.json:
        print(json.dumps(result))
    else:
        _print_table(result)
    return 0


def _rgb(msg) -> np.ndarray:
    from multicam_drive.msg_bridges.image import image_to_rgb8

    return np.ascontiguousarray(image_to_rgb8(msg, 160, 128))


def _print_table(r: dict) -> None:
    print(f"pipeline ({r['perception']} perception, camera_ingest {r['ingest']}, "
          f"{r['executor']} executor, "
          f"{r['triples_timed']} triples): "
          f"{r['triples_per_s']} triples/s pipelined (in flight {r['inflight']}), "
          f"{r['triples_per_s_lockstep']} lock-step")
    print(f"latency camera publish -> cmd_vel: p50 {r['latency_ms_p50']} ms, "
          f"p99 {r['latency_ms_p99']} ms (lost {r['lost_lockstep']} / {r['lost_pipelined']})")
    print(f"perception one frame: ONNX Runtime {r['perception_ms_onnxruntime']} ms, torch "
          f"{r['perception_ms_torch']} ms (x{r['ort_speedup']}; torch: {r['torch_weights']})")
    print('perception ms a frame / a triple (1 thread): ' + ', '.join(
        f"{k[len('perception_ms_'):]} {v} / {r['perception_triple_ms_' + k[14:]]}"
        for k, v in r.items() if k.startswith('perception_ms_'))
        + f"; the graph ran {r['runtime']}")
    print('rss_mb: ' + ', '.join(f'{k} {v}' for k, v in r['rss_mb'].items()))
    print('CPU ms a triple (pipelined): ' + ', '.join(
        f'{k} {v}' for k, v in r['cpu_ms_per_triple'].items()))
    if 'sim_steps_per_s' in r:
        print(f"sim_steps_per_s {r['sim_steps_per_s']} ({r['sim_scenario']})")
