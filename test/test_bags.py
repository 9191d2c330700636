"""`multicam-drive bag record | play | info | convert` over real DDS (subprocesses).

Bags in the formats ros2 jazzy writes (mcap with metadata v9, sqlite3 with v8, files named
``<bag>_0.<ext>``, ``ros_distro: jazzy``, offered QoS profiles) are made with rosbags' Writer;
a ROS 1 bag is written with ``rosbags.rosbag1.Writer`` and converted. The test process
subscribes with ``raw=True`` so received bytes are compared exactly with the bag's.

Timing tolerance: with d = publish time (DDS source timestamp of the player's write) - (bag time
offset / play rate) for each message, the spread max(d) - min(d) over all messages must be
below TIMING_TOL_S (75 ms).
"""
from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest
from conftest import matched, spin_until

from multicam_drive.bags.rosbag2 import (
    BagError,
    PlaybackClock,
    bag_info,
    convert_ros1,
    make_qos,
    parse_remaps,
    parse_subscribers,
    play_qos,
    record_qos,
    should_record,
    write_bag,
)

BIN = Path(sys.executable).parent
CLI = str(BIN / 'multicam-drive')
TIMING_TOL_S = 0.075
T0 = 1_765_000_000_000_000_000
IMAGE = 'sensor_msgs/msg/Image'
TWIST = 'geometry_msgs/msg/Twist'
CLOCK = 'rosgraph_msgs/msg/Clock'
# irregular gaps (ms) so a player that ignores the schedule cannot pass by accident
OFFSETS_MS = [0, 30, 45, 120, 160, 175, 260, 300, 390, 420, 480, 600]


def _image(i: int, w: int = 64, h: int = 48):
    from sensor_msgs.msg import Image

    m = Image()
    m.header.stamp.sec, m.header.frame_id = i, f'cam{i % 3}'
    m.height, m.width, m.encoding, m.step = h, w, 'rgb8', 3 * w
    m.data = bytes((i * 7 + k) % 256 for k in range(3 * w * h))
    return m


def _twist(i: int):
    from geometry_msgs.msg import Twist

    m = Twist()
    m.linear.x, m.angular.z = 0.1 * i, -0.05 * i
    return m


def _messages() -> list[tuple[str, str, int, bytes]]:
    """12 images and 12 twists, interleaved, on the irregular schedule above."""
    from rclpy.serialization import serialize_message

    out = []
    for i, ms in enumerate(OFFSETS_MS):
        t = T0 + ms * 1_000_000
        out.append(('/bagtest/cam', IMAGE, t, serialize_message(_image(i))))
        out.append(('/bagtest/cmd', TWIST, t + 10_000_000, serialize_message(_twist(i))))
    assert len({m[2] for m in out}) == len(out)  # no ties: play order is unambiguous
    return sorted(out, key=lambda m: m[2])


def _as_ros2_record(bag: Path) -> Path:
    """Give a rosbags-written bag the file layout ros2 bag record (jazzy) produces."""
    from ruamel.yaml import YAML

    yaml = YAML(typ='safe')
    meta_path = bag / 'metadata.yaml'
    meta = yaml.load(meta_path.read_text())
    info = meta['rosbag2_bagfile_information']
    old = info['relative_file_paths'][0]
    new = f'{bag.name}_0{Path(old).suffix}'
    (bag / old).rename(bag / new)
    info['relative_file_paths'] = [new]
    info['files'][0]['path'] = new
    info['ros_distro'] = 'jazzy'
    with meta_path.open('w') as f:
        yaml.dump(meta, f)
    return bag


def _recorded_qos():
    """Offered QoS as ros2 bag records it from DDS (history unknown, depth 0)."""
    cam = make_qos('best_effort', 'volatile', 0, 'unknown')
    cmd = make_qos('reliable', 'transient_local', 0, 'unknown')
    return {'/bagtest/cam': [cam], '/bagtest/cmd': [cmd]}


@pytest.fixture(scope='module')
def bags(tmp_path_factory) -> dict[str, tuple[Path, list]]:
    """name -> (bag dir, expected messages in play order)."""
    root = tmp_path_factory.mktemp('bags')
    msgs = _messages()
    out = {}
    mcap = root / 'rec_mcap'
    write_bag(mcap, msgs, 'mcap', 9, qos=_recorded_qos())
    out['mcap'] = (_as_ros2_record(mcap), msgs)
    sql = root / 'rec_sqlite3'
    write_bag(sql, msgs, 'sqlite3', 8, qos=_recorded_qos())
    out['sqlite3'] = (_as_ros2_record(sql), msgs)
    out['ros1'] = _ros1_bag(root)
    return out


def _ros1_bag(root: Path) -> tuple[Path, list]:
    """A ROS 1 bag (rosbag1.Writer) converted to rosbag2; expected = the converted bytes."""
    import numpy as np
    from rosbags.rosbag1 import Writer
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS1_NOETIC)
    T = ts.types
    src = root / 'ros1.bag'
    with Writer(src) as w:
        cc = w.add_connection('/bagtest/cmd', TWIST, typestore=ts)
        ci = w.add_connection('/bagtest/cam', IMAGE, typestore=ts)
        for i, ms in enumerate(OFFSETS_MS[:8]):
            t = T0 + ms * 1_000_000
            v = T['geometry_msgs/msg/Vector3']
            w.write(cc, t, ts.serialize_ros1(T[TWIST](linear=v(x=0.1 * i, y=0.0, z=0.0),
                                                     angular=v(x=0.0, y=0.0, z=-0.05 * i)),
                                             TWIST))
            hdr = T['std_msgs/msg/Header'](seq=i, stamp=T['builtin_interfaces/msg/Time'](
                sec=i, nanosec=0), frame_id='cam')
            img = T[IMAGE](header=hdr, height=4, width=4, encoding='mono8', is_bigendian=0,
                           step=4, data=np.arange(16, dtype=np.uint8) + i)
            w.write(ci, t + 5_000_000, ts.serialize_ros1(img, IMAGE))
    dst = root / 'ros1_converted'
    convert_ros1(src, dst, 'mcap')
    with Reader(dst) as r:
        expected = [(c.topic, c.msgtype, t, bytes(d)) for c, t, d in r.messages()]
    return dst, expected


def _subscribe(node, topics: dict[str, str], got: list) -> list:
    """Raw subscriptions: images best effort, others reliable; (topic, publish time, bytes)
    appended to got. The publish time is DDS's source timestamp (the player's write), so the
    schedule checks measure the player, not this test's executor. Returns them."""
    from geometry_msgs.msg import Twist
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import Image

    classes = {IMAGE: Image, TWIST: Twist, CLOCK: Clock}
    subs = []
    for name, msgtype in topics.items():
        rel = (ReliabilityPolicy.BEST_EFFORT if msgtype == IMAGE
               else ReliabilityPolicy.RELIABLE)
        subs.append(node.create_subscription(
            classes[msgtype], name,
            lambda data, info, n=name: got.append(
                (n, (info.get('source_timestamp') or time.time_ns()) * 1e-9, data)),
            QoSProfile(depth=200, reliability=rel), raw=True))
    return subs


def _gated(topics) -> tuple[str, ...]:
    """Player options that hold playback until each topic has two matched subscribers: the
    test's own and the second one :func:`_open_gate` adds. No --delay: the reader's side of
    the test's own subscriptions has matched before the gate opens."""
    return ('--wait', '30', '--delay', '0', '--subscribers', *[f'{t}=2' for t in topics])


def _open_gate(node, subs: list, topics: dict[str, str], proc) -> None:
    """Once the test's subscriptions ``subs`` are matched with the player's writers (the
    reader's side of discovery, which the player cannot see and which can lag its own
    side by seconds on a loaded machine: a sample sent before is lost to the reader), add
    the second subscriber per topic that lets the player start (:func:`_gated`)."""
    assert spin_until(node, lambda: matched(*subs), 30), proc.output()
    _subscribe(node, topics, [])


def _play(node, start_node, bag: Path, topics: dict[str, str], n_expected: int,
          *args: str, timeout: float = 20.0, gate: bool = True) -> tuple[list, int, str]:
    got: list = []
    subs = _subscribe(node, topics, got)
    proc = start_node('multicam-drive', 'bag', 'play', str(bag), *args,
                      *(_gated(topics) if gate else ()))
    if gate:
        _open_gate(node, subs, topics, proc)
    offered: dict[str, str] = {}  # topic -> the player's offered reliability

    def done() -> bool:
        for t in topics:
            if t not in offered and (infos := node.get_publishers_info_by_topic(t)):
                offered[t] = infos[0].qos_profile.reliability.name
        return not proc.alive() and len(got) >= n_expected

    spin_until(node, done, timeout)
    spin_until(node, lambda: False, 0.2)  # anything extra would show up here
    rc = proc.stop()
    return got, rc, proc.log_path.read_text() + f'\noffered: {dict(sorted(offered.items()))}'


def _check_schedule(got: list, expected: list, rate: float) -> None:
    """Every message exactly once, each topic in recorded order, timing as scheduled.

    Across topics, messages a few ms apart may be handed to the test's callbacks in either
    order (one executor, several subscriptions), so global order is checked through timing:
    with d = publish time - bag_offset / rate, max(d) - min(d) < TIMING_TOL_S.
    """
    for topic in {e[0] for e in expected}:
        assert [d for n, _, d in got if n == topic] == [
            e[3] for e in expected if e[0] == topic], topic
    assert len(got) == len(expected)
    index = {(e[0], e[3]): k for k, e in enumerate(expected)}
    assert len(index) == len(expected)  # messages are unique, so arrivals map back
    b0 = expected[0][2]
    d = [g[1] - (expected[index[(g[0], g[2])]][2] - b0) / 1e9 / rate for g in got]
    assert max(d) - min(d) < TIMING_TOL_S, (max(d) - min(d), d)


# --------------------------------------------------------------------------- pure parts


def test_playback_clock_and_remaps():
    c = PlaybackClock(bag0_ns=1_000, wall0_ns=50, rate=2.0)
    assert c.due(1_000) == 50 and c.due(3_000) == 1_050 and c.bag_time(1_050) == 3_000
    with pytest.raises(ValueError):
        PlaybackClock(0, 0, rate=0.0)
    assert parse_remaps(['/a:=/b', 'c:=d']) == {'/a': '/b', '/c': '/d'}
    with pytest.raises(ValueError, match='FROM:=TO'):
        parse_remaps(['/a=/b'])
    assert parse_subscribers(['/clock=3', 'cam/image=1']) == {'/clock': 3, '/cam/image': 1}
    for bad in ('/clock', '/clock=0', '/clock=two', '=2', '/clock=-1'):
        with pytest.raises(ValueError, match='TOPIC=N'):
            parse_subscribers([bad])


def test_qos_rules():
    rel = make_qos('reliable', 'volatile', 0, 'unknown')
    be = make_qos('best_effort', 'volatile', 0, 'unknown')
    latched = make_qos('reliable', 'transient_local', 1)
    # play: recorded offers win; else sensor types best effort, others reliable
    assert play_qos(IMAGE, []).reliability.name == 'BEST_EFFORT'
    assert play_qos('sensor_msgs/msg/LaserScan', []).reliability.name == 'BEST_EFFORT'
    assert play_qos(TWIST, []).reliability.name == 'RELIABLE'
    assert play_qos(IMAGE, [rel]).reliability.name == 'RELIABLE'
    assert play_qos(TWIST, [rel, be]).reliability.name == 'BEST_EFFORT'
    q = play_qos(TWIST, [latched])
    assert q.durability.name == 'TRANSIENT_LOCAL' and q.depth == 10
    # record (as ros2 bag record): reliable only if every publisher is, for every type;
    # with no publisher seen yet, sensor types best effort, others reliable
    assert record_qos(IMAGE, [rel]).reliability.name == 'RELIABLE'
    assert record_qos(IMAGE, [rel, be]).reliability.name == 'BEST_EFFORT'
    assert record_qos(IMAGE, []).reliability.name == 'BEST_EFFORT'
    assert record_qos(TWIST, []).reliability.name == 'RELIABLE'
    assert record_qos(TWIST, [rel]).reliability.name == 'RELIABLE'
    assert record_qos(TWIST, [rel, be]).reliability.name == 'BEST_EFFORT'
    assert record_qos(IMAGE, [rel]).depth == record_qos(TWIST, [rel]).depth >= 100


def test_record_topic_selection():
    assert should_record('/a', ['/a'], False) and not should_record('/b', ['/a'], False)
    assert should_record('/cam/left', [], True)
    for hidden in ('/rosout', '/parameter_events', '/nav/_action/status', '/_hidden'):
        assert not should_record(hidden, [], True), hidden
    assert should_record('/rosout', ['/rosout'], True)  # named explicitly: recorded


def test_info_json(bags):
    for name in ('mcap', 'sqlite3'):
        bag, msgs = bags[name]
        r = subprocess.run([CLI, 'bag', 'info', str(bag), '--json'], capture_output=True,
                           text=True, timeout=30)
        assert r.returncode == 0, r.stderr
        d = json.loads(r.stdout)
        assert d['storage'] == name and d['version'] == (9 if name == 'mcap' else 8)
        assert d['ros_distro'] == 'jazzy'
        assert d['message_count'] == 24
        assert d['start_ns'] == T0 and d['end_ns'] == T0 + 610_000_000
        assert d['duration_s'] == pytest.approx(0.61)
        counts = {t['name']: (t['type'], t['count']) for t in d['topics']}
        assert counts == {'/bagtest/cam': (IMAGE, 12), '/bagtest/cmd': (TWIST, 12)}
        cmd = next(t for t in d['topics'] if t['name'] == '/bagtest/cmd')
        assert cmd['offered_qos'][0]['durability'] == 'transient_local'
        assert len(msgs) == 24
    text = subprocess.run([CLI, 'bag', 'info', str(bags['ros1'][0])], capture_output=True,
                          text=True, timeout=30).stdout
    assert 'Messages:          16' in text and 'Duration:          0.305s' in text


# --------------------------------------------------------------------------- errors


def _bag_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([CLI, 'bag', *args], capture_output=True, text=True, timeout=30)


def _damage(tmp_path: Path, bag: Path, how: str) -> Path:
    import shutil

    dst = tmp_path / f'{bag.name}_{how}'
    if dst.exists():
        return dst
    shutil.copytree(bag, dst)
    f = next(p for p in dst.iterdir() if p.suffix in {'.mcap', '.db3'})
    b = bytearray(f.read_bytes())
    if how == 'truncated':
        f.write_bytes(b[:len(b) // 2])
    elif how == 'garbage':
        b[len(b) // 3:len(b) // 3 + 400] = b'\xab' * 400
        b[:64] = b'\xab' * 64
        f.write_bytes(bytes(b))
    elif how == 'count':  # metadata promises more messages than the storage holds
        meta = dst / 'metadata.yaml'
        meta.write_text(meta.read_text().replace('message_count: 12', 'message_count: 13', 1))
    return dst


def test_errors_one_line_nonzero(bags, tmp_path):
    mcap, sql = bags['mcap'][0], bags['sqlite3'][0]
    cases = {
        'missing': (['play', str(tmp_path / 'nope')], 'does not exist'),
        'no metadata': (['play', str(tmp_path)], 'metadata.yaml is missing'),
        'mcap truncated': (['play', str(_damage(tmp_path, mcap, 'truncated'))], 'bag'),
        'mcap garbage': (['play', str(_damage(tmp_path, mcap, 'garbage'))], 'bag'),
        'sqlite truncated': (['play', str(_damage(tmp_path, sql, 'truncated'))], 'malformed'),
        'sqlite garbage': (['play', str(_damage(tmp_path, sql, 'garbage'))], 'database'),
        'count mismatch': (['play', str(_damage(tmp_path, mcap, 'count'))], 'truncated bag'),
        'absent topic': (['play', str(mcap), '--topics', '/bagtest/cam', '/lidar'],
                         'topic(s) not in bag: /lidar'),
        'subscribers on a topic not played': (
            ['play', str(mcap), '--topics', '/bagtest/cmd', '--subscribers', '/bagtest/cam=2'],
            '--subscribers names topics not played: /bagtest/cam'),
        'bad subscribers': (['play', str(mcap), '--subscribers', '/bagtest/cam=0'],
                            "bad --subscribers '/bagtest/cam=0'"),
        'info truncated': (['info', str(_damage(tmp_path, sql, 'truncated'))], 'malformed'),
        'record over existing': (['record', '--out', str(mcap), '/bagtest/cmd'], 'exists already'),
        'ros1 unconverted': (['play', str(tmp_path.parent / 'nothing.bag')], 'does not exist'),
    }
    custom = tmp_path / 'custom_type'
    write_bag(custom, [('/x', 'foo_msgs/msg/Bar', T0, b'\x00\x01\x00\x00')], 'mcap')
    cases['type not installed'] = (['play', str(custom)], 'foo_msgs/msg/Bar is not installed')
    # all at once: each is a process of its own that fails before touching anything shared
    with ThreadPoolExecutor(len(cases)) as pool:
        results = dict(zip(cases, pool.map(lambda c: _bag_cli(*c[0]), cases.values())))
    for name, (args, needle) in cases.items():
        r = results[name]
        lines = r.stderr.strip().splitlines()
        assert r.returncode == 1, (name, r.returncode, r.stderr)
        assert len(lines) == 1, (name, r.stderr)
        target = args[1] if args[0] != 'record' else str(mcap)
        assert target in lines[0] and needle in lines[0], (name, lines[0])
        assert 'playing' not in r.stdout, name  # failed before any publisher existed
    assert bag_info(mcap).message_count == 24  # the existing bag was not touched
    with pytest.raises(BagError, match='ROS 1 bag'):
        bag_info(Path(bags['ros1'][0]).parent / 'ros1.bag')


# --------------------------------------------------------------------------- play


@pytest.mark.parametrize('name,rate', [('mcap', 1.0), ('sqlite3', 1.0), ('ros1', 1.0),
                                       ('mcap', 2.0)])
def test_play_order_and_timing(bags, ros_node, start_node, name, rate):
    bag, expected = bags[name]
    got, rc, out = _play(ros_node, start_node, bag,
                         {'/bagtest/cam': IMAGE, '/bagtest/cmd': TWIST},
                         len(expected), '--rate', str(rate))
    assert rc == 0, out
    # images: sensor-data QoS (by type for the converted bag, as recorded for the others)
    assert "offered: {'/bagtest/cam': 'BEST_EFFORT', '/bagtest/cmd': 'RELIABLE'}" in out, out
    assert len(got) == len(expected), out
    _check_schedule(got, expected, rate)
    assert f'played {len(expected)} messages' in out


def test_play_remap_topics_clock_qos(bags, ros_node, start_node):
    from rclpy.qos import DurabilityPolicy
    from rosgraph_msgs.msg import Clock

    bag, msgs = bags['mcap']
    expected = [m for m in msgs if m[0] == '/bagtest/cmd']
    clocks: list[int] = []
    clock_sub = ros_node.create_subscription(
        Clock, '/clock', lambda m: clocks.append(m.clock.sec * 10**9 + m.clock.nanosec), 100)
    qos_seen = []

    def durability_seen() -> bool:
        infos = ros_node.get_publishers_info_by_topic('/bagtest/robot/cmd')
        qos_seen.extend(i.qos_profile.durability for i in infos)
        return bool(infos)

    got: list = []
    played = {'/bagtest/robot/cmd': TWIST, '/clock': CLOCK}
    subs = _subscribe(ros_node, {'/bagtest/robot/cmd': TWIST, '/bagtest/cam': IMAGE,
                                 '/bagtest/cmd': TWIST}, got)
    proc = start_node('multicam-drive', 'bag', 'play', str(bag),
                      '--remap', '/bagtest/cmd:=/bagtest/robot/cmd', '--topics', '/bagtest/cmd',
                      '--clock', *_gated(played))
    assert spin_until(ros_node, durability_seen, 15)
    _open_gate(ros_node, [subs[0], clock_sub], played, proc)
    spin_until(ros_node, lambda: not proc.alive() and len(got) >= len(expected), 20)
    spin_until(ros_node, lambda: False, 0.2)
    assert proc.stop() == 0, proc.log_path.read_text()
    # only the selected topic, only under its new name, bytes and schedule as recorded
    assert {n for n, _, _ in got} == {'/bagtest/robot/cmd'}
    _check_schedule(got, [('/bagtest/robot/cmd', *m[1:]) for m in expected], 1.0)
    # the bag's recorded offered QoS (transient local) is what the player offers
    assert qos_seen[0] == DurabilityPolicy.TRANSIENT_LOCAL
    # /clock: bag time, never going backwards, ending at the last message's stamp
    assert len(clocks) >= len(expected)
    assert clocks == sorted(clocks)
    assert clocks[0] >= T0 and clocks[-1] == expected[-1][2]


def test_play_waits_for_the_subscribers_asked_for(bags, ros_node, start_node):
    """--subscribers /bagtest/cmd=2 with one subscriber: the player waits the whole --wait,
    says which topic had too few, then plays everything. The wait is the default 5 s: the
    player's side of discovery must find the test's subscribers within it, and on a loaded
    machine that can take more than 3 s."""
    bag, expected = bags['mcap']
    t0 = time.monotonic()
    got, rc, out = _play(ros_node, start_node, bag,
                         {'/bagtest/cam': IMAGE, '/bagtest/cmd': TWIST}, len(expected),
                         '--wait', '5', '--delay', '0', '--subscribers', '/bagtest/cmd=2',
                         gate=False)
    assert rc == 0, out
    assert 'too few subscribers after 5s on: /bagtest/cmd (1 of 2); playing anyway' in out, \
        out
    assert '/bagtest/cam (' not in out, out                 # one asked for, one there
    assert time.monotonic() - t0 >= 5.0
    assert len(got) == len(expected), out


def test_play_loop_and_start(bags, ros_node, start_node):
    bag, msgs = bags['sqlite3']
    # --start 0.25 s: the first message played is the one at 260 ms
    tail = [m for m in msgs if m[2] >= T0 + 250_000_000]
    got: list = []
    topics = {'/bagtest/cam': IMAGE, '/bagtest/cmd': TWIST}
    subs = _subscribe(ros_node, topics, got)
    proc = start_node('multicam-drive', 'bag', 'play', str(bag), '--loop', '--start', '0.25',
                      '--rate', '2', *_gated(topics))
    _open_gate(ros_node, subs, topics, proc)
    need = {t: 2 * sum(1 for m in tail if m[0] == t) for t in ('/bagtest/cam', '/bagtest/cmd')}
    assert spin_until(ros_node, lambda: all(
        sum(1 for g in got if g[0] == t) >= k for t, k in need.items()), 20), proc.output()
    assert proc.stop(signal.SIGTERM) == 0
    passes: list[list] = [[], []]
    for topic in ('/bagtest/cam', '/bagtest/cmd'):
        mine = [g for g in got if g[0] == topic]
        k = sum(1 for m in tail if m[0] == topic)
        assert len(mine) >= 2 * k
        passes[0] += mine[:k]
        passes[1] += mine[k:2 * k]
    for p in passes:  # each pass: the tail of the bag, in order, on schedule
        _check_schedule(sorted(p, key=lambda g: g[1]), tail, 2.0)


# --------------------------------------------------------------------------- record


@pytest.mark.parametrize('storage,sig,select', [('mcap', signal.SIGINT, 'topics'),
                                                ('sqlite3', signal.SIGTERM, '--all')])
def test_record_reads_back(tmp_path, ros_node, start_node, storage, sig, select):
    from geometry_msgs.msg import Twist
    from rclpy.qos import qos_profile_sensor_data
    from rclpy.serialization import deserialize_message
    from rosbags.rosbag2 import Reader
    from sensor_msgs.msg import Image

    out = tmp_path / f'recorded_{storage}'
    pub_img = ros_node.create_publisher(Image, '/bagtest/rec/cam', qos_profile_sensor_data)
    pub_cmd = ros_node.create_publisher(Twist, '/bagtest/rec/cmd', 10)
    topics = ['/bagtest/rec/cam', '/bagtest/rec/cmd'] if select == 'topics' else ['--all']
    proc = start_node('multicam-drive', 'bag', 'record', '--out', str(out), '--storage', storage,
                      *topics)
    assert spin_until(ros_node, lambda: pub_img.get_subscription_count() > 0
                      and pub_cmd.get_subscription_count() > 0, 20), proc.output()
    spin_until(ros_node, lambda: False, 0.3)  # recorder side of discovery settles
    sent = {'/bagtest/rec/cam': [], '/bagtest/rec/cmd': []}
    for i in range(15):
        img, cmd = _image(i), _twist(i)
        pub_img.publish(img)
        pub_cmd.publish(cmd)
        sent['/bagtest/rec/cam'].append(img)
        sent['/bagtest/rec/cmd'].append(cmd)
        spin_until(ros_node, lambda: False, 0.03)
    spin_until(ros_node, lambda: False, 0.5)
    assert proc.stop(sig) == 0, proc.log_path.read_text()
    log = proc.log_path.read_text()
    assert '/bagtest/rec/cam=15' in log and '/bagtest/rec/cmd=15' in log, log

    info = bag_info(out)
    counts = {t.name: t.count for t in info.topics}
    assert info.storage == storage and info.message_count == sum(counts.values())
    assert {k: v for k, v in counts.items() if k.startswith('/bagtest/rec/')} == {
        '/bagtest/rec/cam': 15, '/bagtest/rec/cmd': 15}
    assert '/rosout' not in counts and '/parameter_events' not in counts
    cmd_qos = next(t for t in info.topics if t.name == '/bagtest/rec/cmd').offered_qos
    cam_qos = next(t for t in info.topics if t.name == '/bagtest/rec/cam').offered_qos
    assert cmd_qos[0]['reliability'] == 'reliable'
    assert cam_qos[0]['reliability'] == 'best_effort'
    with Reader(out) as r:
        got = {'/bagtest/rec/cam': [], '/bagtest/rec/cmd': []}
        stamps = []
        for c, t, d in r.messages(connections=[c for c in r.connections
                                               if c.topic.startswith('/bagtest/rec/')]):
            cls = Image if c.msgtype == IMAGE else Twist
            got[c.topic].append(deserialize_message(bytes(d), cls))
            stamps.append(t)
        assert all(c.digest.startswith('RIHS01_') for c in r.connections)
    assert got == sent  # field by field (CDR padding bytes may differ from rclpy's)
    assert stamps == sorted(stamps) and stamps[-1] - stamps[0] < 5e9
    if storage == 'mcap':  # message definitions embedded for ros2 bag / Foxglove
        data = next(out.glob('*.mcap')).read_bytes()
        assert b'uint32 height' in data and b'float64 x' in data


def test_record_duration_ends_with_finished_bag(tmp_path):
    out = tmp_path / 'empty'
    t = time.monotonic()
    r = _bag_cli('record', '--out', str(out), '--duration', '1.0', '--discovery-timeout', '0.5',
                 '/nobody/publishes')
    assert r.returncode == 0, r.stderr
    assert 1.0 <= time.monotonic() - t < 15
    assert 'no publisher after 0.5s on: /nobody/publishes' in r.stdout
    info = bag_info(out)
    assert info.message_count == 0 and info.storage == 'mcap' and info.version == 9


def test_record_stop_keeps_what_arrived(tmp_path, ros_node, start_node):
    """A recorder behind its publisher (a burst faster than it writes) is stopped as soon as
    the burst is delivered (every sample acknowledged by its reader): every message is in
    the bag, none lost in the reader's queue."""
    from geometry_msgs.msg import Twist
    from rclpy.duration import Duration
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    out = tmp_path / 'burst'
    pub = ros_node.create_publisher(Twist, '/bagtest/burst', QoSProfile(
        depth=100, reliability=ReliabilityPolicy.RELIABLE))
    proc = start_node('multicam-drive', 'bag', 'record', '--out', str(out), '/bagtest/burst')
    assert spin_until(ros_node, lambda: pub.get_subscription_count() > 0, 20), proc.output()
    n = 90
    for i in range(n):
        pub.publish(_twist(i))
    assert pub.wait_for_all_acked(Duration(seconds=10))
    assert proc.stop(signal.SIGINT) == 0, proc.log_path.read_text()
    log = proc.log_path.read_text()
    assert f'/bagtest/burst={n}' in log, log
    assert {t.name: t.count for t in bag_info(out).topics} == {'/bagtest/burst': n}
