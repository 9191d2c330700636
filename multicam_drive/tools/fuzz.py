"""`multicam-drive fuzz`: malformed messages through msg_bridges and into running nodes.

Two kinds of generated input, both from one ``random.Random`` (so hypothesis can drive the
same generators in the tests, ``test/test_fuzz_bridges.py``):

* **faults** (:func:`make_fault`): a valid message of one topic with one deliberate defect
  of a named kind: wrong / unknown encoding, width/height/step that do not fit, truncated or
  oversized data, NaN / inf values, out-of-range values, absurd stamps (negative sec,
  nanosec >= 1e9), unknown route commands, wrong names / lengths, corrupt, truncated or
  empty JPEG/PNG payloads, unknown compressed formats. Every one must be rejected by its
  bridge with ``BridgeError`` (never accepted, never another exception), and a running node
  must log it under a kind and never drive from it.
* **noise** (:func:`make_noise`): every field random (valid values included); the bridge
  must either return a result or raise ``BridgeError``; anything else is a crash.

``--count N`` messages go through the bridges in-process (:func:`fuzz_bridges`), and
``--node-count M`` faults are published into running nodes (:func:`fuzz_nodes`):
camera_ingest (raw and compressed), perception, indicator_fusion and drive_controller
(started enabled, so a command driven by a bad message would show as a nonzero cmd_vel).
Result: crashes, accepted faults, nonzero commands, nodes that died, and per node and kind
the number of ``rejected input [kind]`` log lines (throttled: one per kind per 5 s).
"""
from __future__ import annotations

import argparse
import json
import math
import random
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

W, H = 160, 128
NS = 1_000_000_000
LOG_PERIOD_S = 5.0   # FaultLog's throttle period

#: topic kind -> the bridge that decodes it (what the consuming node calls)
TOPICS = ('camera', 'compressed', 'bottom_pixels', 'steering', 'intersection', 'command',
          'indicators', 'odom')


# ------------------------------------------------------------------ decoders

def decoders() -> dict[str, Callable]:
    """Topic kind -> ``decode(msg)`` exactly as the consuming node decodes it."""
    from multicam_drive.msg_bridges.control import odom_to_speed
    from multicam_drive.msg_bridges.image import compressed_to_rgb8, image_to_rgb8
    from multicam_drive.msg_bridges.results import (
        msg_to_bottom_pixels,
        msg_to_command,
        msg_to_indicators,
        msg_to_intersection,
        msg_to_steering,
        read_header,
    )

    def camera(m):
        read_header(m.header, 'image.header')
        return image_to_rgb8(m, W, H)

    def compressed(m):
        read_header(m.header, 'image_raw.header')
        return compressed_to_rgb8(m, W, H)

    return {'camera': camera, 'compressed': compressed,
            'bottom_pixels': lambda m: msg_to_bottom_pixels(m, H),
            'steering': msg_to_steering, 'intersection': msg_to_intersection,
            'command': msg_to_command, 'indicators': msg_to_indicators,
            'odom': odom_to_speed}


# ------------------------------------------------------------------ valid messages

def _header(r: random.Random, frame_id: str = 'camera'):
    from multicam_drive.msg_bridges.results import make_header

    return make_header(r.randrange(1, 2_000_000_000) * NS + r.randrange(NS), frame_id)


def valid_message(topic: str, r: random.Random):
    """A valid message of ``topic`` (random content)."""
    from nav_msgs.msg import Odometry

    from multicam_drive.msg_bridges.image import numpy_to_compressed, numpy_to_image
    from multicam_drive.msg_bridges.results import (
        bottom_pixels_to_msg,
        command_to_msg,
        indicators_to_msg,
        intersection_to_msg,
        steering_to_msg,
    )

    h = _header(r)
    rng = np.random.default_rng(r.randrange(1 << 30))
    if topic == 'camera':
        enc = r.choice(['rgb8', 'bgr8', 'mono8', 'rgba8', 'bgr16', 'mono16'])
        n = {'rgb8': 3, 'bgr8': 3, 'mono8': 1, 'rgba8': 4, 'bgr16': 3, 'mono16': 1}[enc]
        dt = np.uint16 if enc.endswith('16') else np.uint8
        shape = (r.randrange(8, 64), r.randrange(8, 64)) + ((n,) if n > 1 else ())
        return numpy_to_image(rng.integers(0, 255, shape).astype(dt), enc, h)
    if topic == 'compressed':
        img = rng.integers(0, 255, (r.randrange(8, 48), r.randrange(8, 48), 3), dtype=np.uint8)
        return numpy_to_compressed(img, r.choice(['jpeg', 'png']), 'rgb8', h)
    if topic == 'bottom_pixels':
        return bottom_pixels_to_msg(rng.uniform(0, H - 1, W), h)
    if topic == 'steering':
        return steering_to_msg(r.uniform(-1, 1), h)
    if topic == 'intersection':
        return intersection_to_msg(r.uniform(0, 1), h)
    if topic == 'command':
        return command_to_msg(r.choice(['turn_left', 'go_forward', 'turn_right']),
                              r.uniform(0, 1), h)
    if topic == 'indicators':
        from multicam_drive.core.controller import decide
        from multicam_drive.core.indicators import compute_indicators

        c, lft, rgt = (rng.uniform(H / 4, H - 1, W) for _ in range(3))
        ind = compute_indicators(c, lft, rgt, H, 'go_forward', speed=1.0)
        return indicators_to_msg(ind, decide(ind, r.uniform(-1, 1)), h)
    if topic == 'odom':
        o = Odometry(header=h)
        o.twist.twist.linear.x = r.uniform(-1, 2)
        return o
    raise ValueError(f'unknown topic kind {topic!r}')


# ------------------------------------------------------------------ faults

_BAD_FLOATS = (math.nan, math.inf, -math.inf)
_BAD_ENCODINGS = ('', 'rgb9', 'RGB8', 'jpeg', 'bgr8 ', '8UC9', '32FC0', 'yuv999', 'x' * 300,
                  'mono8 ', 'bayer_xyzw8', '\u00e9ncoding')


def _bad_stamp(msg, r: random.Random) -> None:
    if r.random() < 0.5:
        msg.header.stamp.sec = -r.randrange(1, 1 << 31)
    else:
        msg.header.stamp.nanosec = r.randrange(NS, 1 << 32)


def _corrupt_payload(data: bytes, r: random.Random, codec: str) -> bytes:
    """Bytes that no decoder can read as an image (guaranteed: verified by the caller)."""
    choice = r.randrange(4)
    if choice == 0:
        return data[:r.randrange(0, min(len(data), 40))]            # truncated header
    if choice == 1:
        return bytes(r.randrange(256) for _ in range(r.randrange(1, 400)))   # garbage
    if choice == 2:                                                   # magic destroyed
        b = bytearray(data)
        for i in range(min(8, len(b))):
            b[i] ^= 0xFF
        return bytes(b)
    # valid header, body cut (PNG keeps IHDR; JPEG keeps SOI..SOF)
    return data[:max(1, len(data) // (4 if codec == 'png' else 8))]


def make_fault(topic: str, r: random.Random):
    """``(message, kind)``: a ``topic`` message with one defect the bridge must reject;
    ``kind`` is the family (the node's log tag may be more specific, e.g. 'range')."""
    from multicam_drive.msg_bridges.image import compressed_to_numpy

    msg = valid_message(topic, r)
    if topic in ('camera', 'bottom_pixels'):
        faults = ['encoding', 'step', 'truncated', 'oversized', 'width', 'stamp']
        faults += ['nan', 'range', 'height'] if topic == 'bottom_pixels' else ['zero_size']
        f = r.choice(faults)
        if f == 'encoding':
            msg.encoding = r.choice(_BAD_ENCODINGS if topic == 'camera' else
                                    ('rgb8', 'mono8', '32FC2', '64FC1', '', '16UC1'))
        elif f == 'step':
            msg.step = r.randrange(0, max(1, msg.step))
        elif f == 'truncated':
            msg.data = bytes(msg.data[:r.randrange(0, len(msg.data))])
            if topic == 'camera' and r.random() < 0.3:
                msg.data = b''
        elif f == 'oversized':
            msg.data = bytes(msg.data) + bytes(r.randrange(1, 5000))
            if topic == 'bottom_pixels':   # extra bytes are ignored there: make W lie
                msg.width = msg.width + r.randrange(1, 100)
                msg.step = 4 * msg.width
                msg.data = bytes(msg.data[:4 * (msg.width - 1)])
        elif f == 'width':
            msg.width = r.choice([0, 1 << 20, msg.width * 2 + 1]) if topic == 'camera' \
                else r.choice([0, 1, 3, 100_000])
        elif f == 'zero_size':
            msg.height = 0
        elif f == 'height':
            msg.height = r.choice([0, 2, 128])
        elif f == 'stamp':
            _bad_stamp(msg, r)
        elif f == 'nan':
            rows = np.frombuffer(bytes(msg.data), '<f4').copy()
            rows[r.randrange(rows.size)] = r.choice(_BAD_FLOATS)
            msg.data = rows.tobytes()
        elif f == 'range':
            rows = np.frombuffer(bytes(msg.data), '<f4').copy()
            rows[r.randrange(rows.size)] = r.choice([-1.0, -1e30, float(H), 1e30])
            msg.data = rows.tobytes()
        return msg, 'stamp' if f == 'stamp' else f
    if topic == 'compressed':
        f = r.choice(['payload', 'payload', 'empty', 'format', 'stamp'])
        if f == 'payload':
            codec = 'png' if 'png' in msg.format else 'jpeg'
            for _ in range(20):
                data = _corrupt_payload(bytes(msg.data), r, codec)
                try:
                    probe = type(msg)(format=msg.format, data=data)
                    compressed_to_numpy(probe)
                except Exception:  # noqa: BLE001 - undecodable: what we want
                    msg.data = data
                    break
            else:
                msg.data = b''
        elif f == 'empty':
            msg.data = b''
        elif f == 'format':
            msg.format = r.choice(['gif', 'rgb8; webp compressed bgr8', 'compressedDepth png',
                                   'rgb8; jpeg squeezed', 'nope8; jpeg compressed bgr8'])
        else:
            _bad_stamp(msg, r)
        return msg, f
    if topic == 'odom':
        msg.twist.twist.linear.x = r.choice(_BAD_FLOATS)
        return msg, 'nan'
    # JointState layouts
    f = r.choice(['nan', 'name', 'length', 'empty', 'stamp', 'range'])
    n = len(msg.position)
    if f == 'nan':
        pos = list(msg.position)
        pos[r.randrange(n)] = r.choice(_BAD_FLOATS)
        msg.position = pos
    elif f == 'name':
        names = list(msg.name)
        names[0] = r.choice(['turn_around', 'steer', '', 'STEERING', 'go_backward', 'x' * 99])
        msg.name = names
    elif f == 'length':
        msg.position = list(msg.position) + [0.0] * r.randrange(1, 4)
    elif f == 'empty':
        msg.name, msg.position = [], []
    elif f == 'stamp':
        _bad_stamp(msg, r)
    else:
        pos = list(msg.position)
        if topic == 'indicators':
            pos[list(msg.name).index('branch')] = r.choice([3.0, -1.0, 7.0])
        else:
            pos[0] = r.choice([1.5, -2.0, 1e9, -0.5] if topic != 'steering' else [1.5, -3.0])
        msg.position = pos
    if topic == 'command' and f == 'name':
        f = 'command'
    return msg, f


# ------------------------------------------------------------------ noise

def make_noise(topic: str, r: random.Random):
    """A message of ``topic``'s type with random fields (valid combinations possible)."""
    from nav_msgs.msg import Odometry
    from sensor_msgs.msg import CompressedImage, Image, JointState

    from multicam_drive.msg_bridges import encodings as enc

    known = list(enc.NAMED_ENCODINGS + enc.GENERIC_ENCODINGS)
    h = _header(r, r.choice(['', 'camera', 'x' * 200]))
    if r.random() < 0.1:
        h.stamp.sec = -r.randrange(1, 1 << 31)
    if topic in ('camera', 'bottom_pixels'):
        m = Image(header=h)
        m.encoding = r.choice(known + list(_BAD_ENCODINGS))
        m.height = r.choice([0, 1, 2, r.randrange(1, 70), 1 << 16])
        m.width = r.choice([0, 1, 3, 4, r.randrange(1, 200), 160, 1 << 16])
        m.step = r.choice([0, m.width, m.width * 3, m.width * 4, r.randrange(0, 1000)])
        m.is_bigendian = r.randrange(2)
        size = r.choice([0, m.height * m.step, r.randrange(0, 20_000)])
        size = min(size, 200_000)
        if topic == 'bottom_pixels' and r.random() < 0.5:
            vals = np.array([r.choice([r.uniform(-10, 140), *_BAD_FLOATS])
                             for _ in range(max(1, size // 4))], '<f4')
            m.data = vals.tobytes()
        else:
            m.data = r.randbytes(size)
        return m
    if topic == 'compressed':
        m = CompressedImage(header=h)
        m.format = r.choice(['', 'jpeg', 'png', 'rgb8; jpeg compressed bgr8', 'bmp', 'tiff',
                             'mono16; png compressed mono16', 'x', ';', 'jpeg compressed'])
        base = valid_message('compressed', r).data if r.random() < 0.5 else b''
        data = bytearray(bytes(base) or r.randbytes(r.randrange(0, 2000)))
        for _ in range(r.randrange(0, 8)):
            if data:
                data[r.randrange(len(data))] = r.randrange(256)
        if data and r.random() < 0.3:
            data = data[:r.randrange(len(data))]
        m.data = bytes(data)
        return m
    if topic == 'odom':
        o = Odometry(header=h)
        o.twist.twist.linear.x = r.choice([r.uniform(-1e6, 1e6), *_BAD_FLOATS])
        return o
    m = JointState(header=h)
    names = ['steering', 'p_intersection', 'turn_left', 'go_forward', 'turn_right', '', 'bogus']
    n = r.randrange(0, 4)
    if topic == 'indicators' and r.random() < 0.5:
        v = valid_message('indicators', r)
        m.name = list(v.name)
        m.position = [p if r.random() > 0.1 else r.choice([*_BAD_FLOATS, 1e9, -1e9])
                      for p in v.position]
    else:
        m.name = [r.choice(names) for _ in range(n)]
        m.position = [r.choice([r.uniform(-2, 2), *_BAD_FLOATS])
                      for _ in range(n if r.random() < 0.8 else r.randrange(0, 4))]
    return m


# ------------------------------------------------------------------ bridge fuzzing

def check_one(decode: Callable, msg, must_reject: bool) -> str:
    """``'rejected:<kind>'``, ``'accepted'`` or ``'crash:<Exception>: ...'``."""
    from multicam_drive.msg_bridges import BridgeError

    try:
        decode(msg)
    except BridgeError as exc:
        if not isinstance(exc.kind, str) or not exc.kind or not str(exc):
            return f'crash:BridgeError without kind/message ({exc.kind!r})'
        return f'rejected:{exc.kind}'
    except Exception as exc:  # noqa: BLE001 - exactly what the fuzzer looks for
        return f'crash:{type(exc).__name__}: {str(exc)[:200]}'
    return 'accepted-fault' if must_reject else 'accepted'


def fuzz_bridges(count: int, seed: int = 0, progress: bool = True) -> dict:
    """``count`` generated messages (half faults, half noise) through the bridges."""
    from tqdm import tqdm

    r = random.Random(seed)
    dec = decoders()
    out = {'messages': 0, 'faults': 0, 'noise': 0, 'rejected': 0, 'accepted': 0,
           'crashes': [], 'accepted_faults': [], 'kinds': {}}
    for i in tqdm(range(count), desc='fuzz bridges', unit='msg', leave=False,
                  disable=not progress or None):
        topic = TOPICS[i % len(TOPICS)]
        fault = i % 2 == 0
        if fault:
            msg, family = make_fault(topic, r)
        else:
            msg, family = make_noise(topic, r), 'noise'
        res = check_one(dec[topic], msg, fault)
        out['messages'] += 1
        out['faults' if fault else 'noise'] += 1
        if res.startswith('crash'):
            out['crashes'].append(f'{topic}/{family}: {res[6:]}')
        elif res == 'accepted-fault':
            out['accepted_faults'].append(f'{topic}/{family}')
        elif res == 'accepted':
            out['accepted'] += 1
        else:
            out['rejected'] += 1
            key = f'{topic}:{res[9:]}'
            out['kinds'][key] = out['kinds'].get(key, 0) + 1
    return out


# ------------------------------------------------------------------ node fuzzing

#: where each topic kind is published in the fuzzed graph, and which node logs it
NODE_TOPICS = {
    'camera': ('/raw/image_raw', 'raw/camera_ingest'),
    'compressed': ('/jpeg/image_raw/compressed', 'jpeg/camera_ingest'),
    'perception': ('/cam/image', 'cam/perception'),
    'bottom_pixels': ('/center/bottom_pixels', 'indicator_fusion'),
    'steering': ('/center/steering', 'indicator_fusion'),
    'intersection': ('/left/intersection', 'indicator_fusion'),
    'command': ('/command', 'indicator_fusion'),
    'odom': ('/odom', 'indicator_fusion'),
    'indicators': ('/indicators', 'drive_controller'),
}


def node_specs(model: Path) -> list:
    """The fuzzed processes: two ingests (raw, compressed), perception, fusion, controller."""
    from multicam_drive.graph import NodeSpec

    return [NodeSpec('raw/camera_ingest', 'camera_ingest', 'raw'),
            NodeSpec('jpeg/camera_ingest', 'camera_ingest', 'jpeg',
                     {'transport': 'compressed'}),
            NodeSpec('cam/perception', 'perception', 'cam',
                     {'role': 'center', 'model': str(model)}),
            NodeSpec('indicator_fusion', 'indicator_fusion', '', {},
                     [('indicators', '/indicators_out')]),
            NodeSpec('drive_controller', 'drive_controller', '',
                     {'start_enabled': True})]


def count_log_lines(text: str) -> dict[str, int]:
    """``rejected input [kind]`` lines per kind in a node's log."""
    import re

    out: dict[str, int] = {}
    for kind in re.findall(r'rejected input \[([^\]]+)\]', text):
        out[kind] = out.get(kind, 0) + 1
    return out


def fuzz_nodes(count: int, model: Path, work: Path, seed: int = 0, rate_hz: float = 400.0,
               progress: bool = True) -> dict:
    """Publish ``count`` faults into running nodes; check nothing died, nothing drove,
    bad frames produced no output, and the log holds throttled lines per kind."""
    import os

    import rclpy
    from geometry_msgs.msg import Twist
    from nav_msgs.msg import Odometry
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from sensor_msgs.msg import CompressedImage, Image, JointState
    from tqdm import tqdm

    from multicam_drive import graph
    from multicam_drive.drive_nodes.qos import CAMERA_PUB_QOS, COMMAND_QOS, RESULT_QOS, SENSOR_QOS

    env = graph.ros_env()
    os.environ.update({k: env[k] for k in ('ROS_AUTOMATIC_DISCOVERY_RANGE', 'ROS_DOMAIN_ID')})
    group = graph.ProcessGroup(work / 'logs', env)
    types = {'camera': Image, 'compressed': CompressedImage, 'perception': Image,
             'bottom_pixels': Image, 'steering': JointState, 'intersection': JointState,
             'command': JointState, 'odom': Odometry, 'indicators': JointState}
    ctx = Context()
    node = None
    result = {'node_messages': 0, 'nonzero_cmd_vel': 0, 'cmd_vel': 0, 'outputs_from_bad': 0,
              'died': {}, 'log_lines': {}, 'sent_by_topic': {}}
    try:
        for spec in node_specs(model):
            group.start(spec)
        rclpy.init(args=[], context=ctx)
        node = rclpy.create_node('fuzz_probe', context=ctx)
        ex = SingleThreadedExecutor(context=ctx)
        ex.add_node(node)
        pubs = {}
        for kind, (topic, _) in NODE_TOPICS.items():
            qos = CAMERA_PUB_QOS if kind in ('camera', 'compressed', 'perception') else (
                COMMAND_QOS if kind == 'command' else RESULT_QOS)
            pubs[kind] = node.create_publisher(types[kind], topic, qos)
        cmds: list[tuple[float, float]] = []
        outputs: list[str] = []
        node.create_subscription(Twist, '/cmd_vel',
                                 lambda m: cmds.append((m.linear.x, m.angular.z)), COMMAND_QOS)
        node.create_subscription(Image, '/raw/image', lambda m: outputs.append('raw'),
                                 SENSOR_QOS)
        node.create_subscription(Image, '/jpeg/image', lambda m: outputs.append('jpeg'),
                                 SENSOR_QOS)
        node.create_subscription(JointState, '/cam/steering',
                                 lambda m: outputs.append('perception'), RESULT_QOS)
        node.create_subscription(JointState, '/indicators_out',
                                 lambda m: outputs.append('indicators'), RESULT_QOS)
        deadline = time.monotonic() + 60
        while not all(p.get_subscription_count() > 0 for p in pubs.values()):
            ex.spin_once(timeout_sec=0.05)
            if group.exited() or time.monotonic() > deadline:
                raise RuntimeError(f'fuzzed nodes did not start: exited {group.exited()}; '
                                   f'logs in {work / "logs"}')
        end = time.monotonic() + 1.0
        while time.monotonic() < end:            # the reader side of discovery
            ex.spin_once(timeout_sec=0.05)
        outputs.clear()
        r = random.Random(seed)
        kinds = list(NODE_TOPICS)
        t0 = time.monotonic()
        for i in tqdm(range(count), desc='fuzz nodes', unit='msg', leave=False,
                      disable=not progress or None):
            kind = kinds[i % len(kinds)]
            msg, _family = make_fault('camera' if kind == 'perception' else kind, r)
            pubs[kind].publish(msg)
            result['sent_by_topic'][kind] = result['sent_by_topic'].get(kind, 0) + 1
            result['node_messages'] += 1
            ex.spin_once(timeout_sec=0.0)
            while time.monotonic() < t0 + (i + 1) / rate_hz:
                ex.spin_once(timeout_sec=0.001)
        end = time.monotonic() + 1.5
        while time.monotonic() < end:
            ex.spin_once(timeout_sec=0.05)
        duration = time.monotonic() - t0
        result['duration_s'] = round(duration, 2)
        result['cmd_vel'] = len(cmds)
        result['nonzero_cmd_vel'] = sum(1 for v, w in cmds if v != 0.0 or w != 0.0)
        result['outputs_from_bad'] = len(outputs)
        result['output_topics'] = sorted(set(outputs))
        result['died'] = group.exited()
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown(context=ctx)
        group.stop(timeout=10.0)
    max_lines = math.ceil(result.get('duration_s', 0) / LOG_PERIOD_S) + 1
    for name in group.procs:
        text = group.log_path(name).read_text(errors='replace')
        result['log_lines'][name] = count_log_lines(text)
        if 'Traceback' in text:
            result['died'][name] = result['died'].get(name, 'traceback in log')
    result['max_lines_per_kind_allowed'] = max_lines
    result['over_throttled'] = {n: {k: c for k, c in d.items() if c > max_lines}
                                for n, d in result['log_lines'].items()
                                if any(c > max_lines for c in d.values())}
    return result


# ------------------------------------------------------------------ CLI

def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``multicam-drive fuzz``."""
    parser.add_argument('--count', type=int, default=10_000,
                        help='messages through the bridges (half faults, half noise)')
    parser.add_argument('--node-count', type=int, default=2_000,
                        help='faults published into running nodes (0 = skip)')
    parser.add_argument('--seed', type=int, default=0)
    parser.add_argument('--model', default=None, help='perception ONNX for the perception '
                        'node (default: shipped, else a seeded random export)')
    parser.add_argument('--work-dir', default=None, help='node logs (default: temp folder)')
    parser.add_argument('--json', action='store_true', help='print JSON only')


def run(args: argparse.Namespace) -> int:
    """0 when nothing crashed, no fault was accepted and nothing drove; else 1."""
    work = Path(args.work_dir) if args.work_dir else Path(tempfile.mkdtemp(
        prefix='multicam_drive_fuzz_'))
    work.mkdir(parents=True, exist_ok=True)
    t0 = time.monotonic()
    b = fuzz_bridges(args.count, args.seed)
    report = {'bridge_messages': b['messages'], 'bridge_faults': b['faults'],
              'bridge_noise': b['noise'], 'rejected': b['rejected'],
              'accepted_noise': b['accepted'], 'crashes': len(b['crashes']),
              'crash_examples': b['crashes'][:5], 'accepted_faults': len(b['accepted_faults']),
              'accepted_fault_examples': b['accepted_faults'][:5],
              'rejected_kinds': dict(sorted(b['kinds'].items()))}
    ok = not b['crashes'] and not b['accepted_faults']
    if args.node_count > 0:
        from multicam_drive.tools.bench_graph import resolve_models

        model = resolve_models(args.model, None, work)['onnx']
        n = fuzz_nodes(args.node_count, model, work, args.seed)
        report.update({k: n[k] for k in ('node_messages', 'cmd_vel', 'nonzero_cmd_vel',
                                         'outputs_from_bad', 'died', 'log_lines',
                                         'max_lines_per_kind_allowed', 'over_throttled',
                                         'duration_s')})
        ok = ok and not n['nonzero_cmd_vel'] and not n['outputs_from_bad'] \
            and not n['died'] and not n['over_throttled']
    report['total_messages'] = report['bridge_messages'] + report.get('node_messages', 0)
    report['ok'] = ok
    report['seconds'] = round(time.monotonic() - t0, 1)
    if args.json:
        print(json.dumps(report))
    else:
        print(f"fuzz: {report['total_messages']} messages ({b['messages']} through bridges, "
              f"{report.get('node_messages', 0)} into nodes): crashes {report['crashes']}, "
              f"accepted faults {report['accepted_faults']}, nonzero cmd_vel "
              f"{report.get('nonzero_cmd_vel', '-')}, nodes died "
              f"{report.get('died', '-') or 0} -> {'OK' if ok else 'FAIL'}")
        for name, kinds in report.get('log_lines', {}).items():
            print(f'  {name}: ' + ', '.join(f'[{k}] x{c}' for k, c in sorted(kinds.items())))
    if not ok:
        print(json.dumps({k: report[k] for k in ('crash_examples', 'accepted_fault_examples')}),
              file=sys.stderr)
    return 0 if ok else 1
