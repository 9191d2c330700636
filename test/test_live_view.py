"""The live view: what it draws (core), that it converts nothing without a sink, the node's
subscriptions following a real Foxglove client over DDS, and ``demo --view`` streaming the
cameras, scans, indicators and commands to a client without slowing the closed loop."""
from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import claim_domain

from helpers.foxglove_client import free_port, mcap_message_counts, wait_for_port, watch
from helpers.proc_cpu import TreeCpu
from multicam_drive.core import live_view as lv
from multicam_drive.core.controller import Decision
from multicam_drive.core.indicators import Indicators

BIN = Path(sys.executable).parent


# ------------------------------------------------------------------ core: what is drawn

def test_bottom_line_scales_rows_to_the_image_and_colours_free_columns():
    rows = np.array([10.0, 31.0, 33.0, 127.0])          # H = 128: horizon at row 32
    line = lv.bottom_line(rows, 128, width=320, height=256)
    # column u at x = (u + 0.5) * 320 / 4; row r at y = (r + 0.5) * 256 / 128
    assert line.points[:, 0].tolist() == [40.0, 120.0, 200.0, 280.0]
    assert line.points[:, 1].tolist() == [21.0, 63.0, 67.0, 255.0]
    assert line.colors == [lv.GREEN, lv.GREEN, lv.RED, lv.RED]      # free: row <= 32.5
    assert lv.horizon_y(128, 256) == 64.0
    with pytest.raises(ValueError):
        lv.bottom_line(np.zeros(0), 128, 160, 128)


def test_decision_text_and_numbers():
    dec = Decision(branch='navigate', side='left', steering=0.3125, velocity_scale=0.8,
                   ratios=(0.3, 0.5, 0.2))
    assert lv.decision_text(dec) == ('navigate left | steer +0.31 | v 0.80 | '
                                     'L 0.30 C 0.50 R 0.20')
    keep = Decision(branch='keep', side='right', steering=-0.1, velocity_scale=1.0,
                    ratios=(0.0, 1.0, 0.0))
    assert lv.decision_text(keep, center_only=True).startswith('keep | steer -0.10')
    assert lv.decision_text(keep, center_only=True).endswith('| center only')
    nums = lv.decision_numbers(dec)
    assert nums['branch_id'] == 2.0 and nums['side_sign'] == 1.0
    assert nums['ratio_center'] == 0.5
    ind = Indicators(**{k: 0.5 for k in lv.INDICATOR_KEYS if k != 'center_only'})
    values = lv.indicator_values(ind, dec)
    assert set(values) == set(lv.INDICATOR_KEYS) | set(lv.DECISION_KEYS)
    assert set(values) <= set(lv.JSON_SCHEMAS['/indicators'][1]['properties'])
    assert lv.head_text('center', 0.25) == 'steer +0.25'
    assert lv.head_text('left', 0.75) == 'P(int) 0.75' and lv.head_text('right', None) == ''


def test_trail_spacing_bound_and_reset():
    trail = lv.Trail(spacing=0.1, max_points=5)
    assert trail.add(0.0, 0.0, 0.0)
    assert not trail.add(0.05, 0.0, 0.0)               # closer than the spacing
    for i in range(1, 10):
        trail.add(0.2 * i, 0.0, 0.0)
    assert len(trail.points) == 5 and trail.points[-1][0] == pytest.approx(1.8)
    assert trail.add(50.0, 0.0, 0.0) and len(trail.points) == 1      # a jump: new episode


def test_throttle_drops_frames_between_intervals():
    th = lv.Throttle(0.1)
    assert [th.ready('a', t) for t in (0.0, 0.05, 0.099, 0.1, 0.15, 0.25)] == \
        [True, False, False, True, False, True]
    assert th.ready('b', 0.05)                          # per key
    assert all(lv.Throttle(0.0).ready('a', t) for t in (0.0, 0.0, 0.0))


def test_diagnostic_lines():
    assert lv.diagnostic_level_name(0) == 'Info' and lv.diagnostic_level_name(2) == 'Error'
    line = lv.diagnostic_line('/perception', 1, 'slow', {'frames': '3', 'p50_ms': '40'})
    assert line == '[WARN] /perception: slow (frames=3, p50_ms=40)'


def test_shipped_layout_places_every_panel_and_reads_only_view_channels():
    root = Path(__file__).resolve().parents[1]
    layout = json.loads((root / 'docs' / 'foxglove' / 'layout.json').read_text())
    placed = []

    def walk(node):
        if isinstance(node, str):
            placed.append(node)
        else:
            walk(node['first'])
            walk(node['second'])

    walk(layout['layout'])
    assert sorted(placed) == sorted(layout['configById'])       # each panel once, all placed
    cfg = layout['configById']
    topics = set()
    for c in cfg.values():
        mode = c.get('imageMode') or {}
        topics |= {mode['imageTopic'], *mode.get('annotations', {})} if mode else set()
        topics |= {p['value'].split('.')[0] for p in c.get('paths', [])}
        topics |= {c[k].split('.')[0] for k in ('topicPath', 'path', 'topicToRender') if k in c}
        topics |= set(c.get('topics', {}))
    assert topics <= set(lv.CHANNELS), topics - set(lv.CHANNELS)
    assert {'/left/image', '/center/image', '/right/image', '/indicators', '/cmd_vel',
            '/decision', '/top_down', '/path'} <= topics
    # every plotted field is a number the view's JSON schema declares
    for c in cfg.values():
        for p in c.get('paths', []):
            topic, field = p['value'].split('.')
            assert lv.JSON_SCHEMAS[topic][1]['properties'][field]['type'] == 'number'


# ------------------------------------------------------------------ feeder: no sink, no work

def _messages():
    from multicam_drive.core.controller import Decision
    from multicam_drive.msg_bridges.control import diagnostics_msg, velocity_to_msg
    from multicam_drive.msg_bridges.image import numpy_to_image
    from multicam_drive.msg_bridges.results import (
        bottom_pixels_to_msg,
        indicators_to_msg,
        make_header,
        steering_to_msg,
    )
    from multicam_drive.msg_bridges.state import odometry_msg

    h = make_header(2_000_000_000, 'center_camera')
    rgb = np.random.default_rng(0).integers(0, 256, (128, 160, 3), dtype=np.uint8)
    rows = np.full(160, 60.0, np.float32)
    ind = Indicators(**{k: 0.5 for k in lv.INDICATOR_KEYS if k != 'center_only'})
    dec = Decision('keep', 'left', 0.1, 0.5, (0.0, 1.0, 0.0))
    return [('center/image', numpy_to_image(rgb, 'rgb8', h)),
            ('center/steering', steering_to_msg(0.2, h)),
            ('center/bottom_pixels', bottom_pixels_to_msg(rows, h)),
            ('indicators', indicators_to_msg(ind, dec, h)),
            ('cmd_vel', velocity_to_msg(0.5, 0.1)),
            ('odom', odometry_msg(1.0, 2.0, 0.5, 0.5, 0.1, make_header(2_000_000_000, 'odom'),
                                  'base_link')),
            ('/diagnostics', diagnostics_msg('/x', 0, 'ok', {'a': 1},
                                             make_header(2_000_000_000)))]


def test_feeder_converts_nothing_without_a_sink_and_everything_into_an_mcap(tmp_path):
    import foxglove

    from multicam_drive.view import foxglove as fv

    channels = fv.ViewChannels(foxglove.Context())
    feeder = fv.Feeder(channels, 128, max_rate_hz=0.0, scan_from_rows=True)
    assert feeder.wanted_sources() == set()
    for topic, msg in _messages():
        feeder.feed(topic, msg, 5)
    assert sum(channels.sent.values()) == 0             # no client, no MCAP: no conversion
    out = tmp_path / 'view.mcap'
    writer = fv.open_mcap(channels, str(out))
    assert feeder.wanted_sources() == set(feeder.sources)
    for topic, msg in _messages():
        feeder.feed(topic, msg, 5)
    writer.close()
    sent = {k: v for k, v in channels.sent.items() if v}
    assert sent == {'/center/image': 1, '/center/annotations': 1, '/center/scan': 1,
                    '/indicators': 1, '/decision': 1, '/cmd_vel': 1, '/odom': 1, '/tf': 1,
                    '/path': 1, '/diagnostics': 1}
    data = out.read_bytes()
    assert data[:8] == b'\x89MCAP0\r\n' and len(data) > 160 * 128 * 3
    assert b'foxglove.RawImage' in data and b'multicam_drive.Indicators' in data
    with pytest.raises(FileExistsError):                # never overwrites a recording
        fv.open_mcap(channels, str(out))


# ------------------------------------------------------------------ the node over DDS

def _count(node, topic: str) -> int:
    return node.count_subscribers(topic)


@pytest.mark.timeout(120)
def test_node_subscribes_only_while_a_client_watches(tmp_path):
    import rclpy

    from multicam_drive.view import foxglove as fv

    port = free_port()
    proc = subprocess.Popen([str(BIN / 'live_view'), '--ros-args', '-p', f'port:={port}'],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    rclpy.init()
    probe = rclpy.create_node('live_view_probe')
    try:
        assert wait_for_port(port, 60), 'live_view did not open its port'
        # the node's own /diagnostics publisher discovered: its endpoints are known here, so
        # the zero subscriber counts below are the node's, not discovery's
        deadline = time.monotonic() + 30.0
        while time.monotonic() < deadline and probe.count_publishers('/diagnostics') < 1:
            time.sleep(0.1)
        assert probe.count_publishers('/diagnostics') >= 1
        time.sleep(0.5)
        assert _count(probe, '/center/image') == 0 and _count(probe, '/cmd_vel') == 0
        ad = watch(port, advertised_only=True, timeout=20)
        assert set(ad['channels']) == set(lv.CHANNELS)
        assert ad['subprotocol'] == 'foxglove.sdk.v1'
        assert ad['channels']['/center/image']['schemaName'] == 'foxglove.RawImage'
        assert ad['channels']['/indicators']['encoding'] == 'json'

        import threading
        seen: list[int] = []

        def client():       # stays until the probe has seen the subscription (or 30 s)
            watch(port, ['/center/image'], want=10**6, timeout=30.0, until=lambda: seen)

        t = threading.Thread(target=client)
        t.start()
        deadline = time.monotonic() + 25.0
        while time.monotonic() < deadline and not seen:
            if _count(probe, '/center/image') == 1:
                seen.append(_count(probe, '/cmd_vel'))
            time.sleep(0.1)
        t.join()
        assert seen == [0], 'a client on /center/image subscribes that topic only'
        deadline = time.monotonic() + 20.0
        while time.monotonic() < deadline and _count(probe, '/center/image'):
            time.sleep(0.1)
        assert _count(probe, '/center/image') == 0, 'the subscription outlived the client'
    finally:
        probe.destroy_node()
        rclpy.try_shutdown()
        proc.terminate()
        out, _ = proc.communicate(timeout=20)
    assert proc.returncode == 0, out[-2000:]
    assert f'ws://127.0.0.1:{port}' in out
    assert f'layout {fv.layout_path()}' in out and fv.layout_path().is_file()


# ------------------------------------------------------------------ demo --view

def _demo(out: Path, *extra: str) -> subprocess.Popen:
    env = os.environ.copy()
    env['ROS_DOMAIN_ID'] = str(claim_domain())     # apart from this process's own nodes
    # every lock-stepped step answered even on a loaded machine, so the simulated control
    # rate measures the graph, not the CPU share this test got. 12 simulated seconds: the
    # lock-stepped demo runs faster than real time, and /path goes out at most twice a wall
    # second: in 8 s one run saw only 4 of them
    return subprocess.Popen([str(BIN / 'multicam-drive'), 'demo', '--out', str(out),
                             '--perception', 'oracle', '--seed', '0', '--scenario', 'simple',
                             '--duration', '12', '--no-video', '--json',
                             '--param', 'sim_vehicle.lockstep_timeout=3.0', *extra],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)


# The live view's CPU seconds per wall second (of one core) with a client on every stream
# and the run's view.mcap recording: its work is per wall second (max_rate_hz), so this
# does not move with how fast the lock-stepped graph gets through its steps
# (docs/live_view.md: 0.17 of a core on the 2-core development machine at load 3-4, about
# 0.26 in a fresh-clone CI run whose graph ran at half its wall rate)
VIEW_CPU_CORES = 0.35
STREAMS = ['/left/image', '/center/image', '/right/image', '/center/annotations',
           '/left/scan', '/center/scan', '/right/scan', '/indicators', '/decision',
           '/cmd_vel', '/command', '/odom', '/tf', '/path', '/top_down']


@pytest.mark.slow
@pytest.mark.timeout(420)
def test_demo_view_streams_to_a_foxglove_client_without_slowing_the_loop(tmp_path):
    base = _demo(tmp_path / 'base')
    out, err = base.communicate(timeout=200)
    assert base.returncode == 0, err[-3000:]
    rep_base = json.loads(out)

    port = free_port()
    proc = _demo(tmp_path / 'view', '--view', '--view-port', str(port))
    cpu = TreeCpu(proc.pid)
    marked: list[bool] = []

    window: list[float] = []

    def mark() -> bool:             # the CPU window opens once the client is subscribed
        if not marked:
            cpu.mark()
            window.append(time.monotonic())
            marked.append(True)
        return False

    try:
        assert wait_for_port(port, 120), 'the live view did not open its port'
        # connected for the whole run: the server closes when the demo stops its processes
        got = watch(port, STREAMS, want=10**9, timeout=180, until=mark)
    finally:
        out, err = proc.communicate(timeout=200)
        cpu.stop()
        window.append(time.monotonic())
    assert proc.returncode == 0, err[-3000:]
    rep = json.loads(out)
    assert 'live_view' in rep['processes']
    assert got['closed'], 'the client left before the run ended'
    assert set(got['channels']) == set(lv.CHANNELS)
    msgs = got['messages']
    short = {t: len(msgs.get(t, [])) for t in STREAMS if len(msgs.get(t, [])) < 5}
    assert not short, f'too few messages: {short}'
    for cam in ('left', 'center', 'right'):
        img = msgs[f'/{cam}/image'][-1][1]
        assert (img.width, img.height, img.encoding, img.step) == (160, 128, 'rgb8', 480)
        assert len(img.data) == 160 * 128 * 3 and len(set(img.data[::97])) > 5
    ann = msgs['/center/annotations'][-1][1]
    line = [p for p in ann.points if len(p.points) == 160]
    assert len(line) == 1 and all(0 <= q.y <= 128 for q in line[0].points)
    assert ann.texts and ann.texts[0].text.startswith('steer ')
    for cam in ('left', 'center', 'right'):
        scan = msgs[f'/{cam}/scan'][-1][1]
        assert len(scan.ranges) == 160 and all(0 < r <= 100 for r in scan.ranges)
        assert scan.start_angle < scan.end_angle
    for _, ind in msgs['/indicators']:
        assert all(math.isfinite(ind[k]) for k in lv.INDICATOR_KEYS + lv.DECISION_KEYS)
        assert 0.0 <= ind['Lc'] <= 1.0
    assert msgs['/decision'][-1][1]['branch'] in ('keep', 'avoid', 'navigate')
    v = [m['linear_x'] for _, m in msgs['/cmd_vel']]
    assert all(math.isfinite(x) and 0 <= x <= 1.0 for x in v) and max(v) > 0.3
    assert msgs['/command'][-1][1]['command'] in ('turn_left', 'go_forward', 'turn_right')
    top = msgs['/top_down'][-1][1]
    assert top.width > 200 and top.height > 200 and top.encoding == 'rgb8'
    assert len(msgs['/path'][-1][1].poses) >= 2
    # the run's recording next to its report, with the same channels (the layout opens it)
    recorded = mcap_message_counts(tmp_path / 'view' / 'view.mcap')
    assert set(recorded) <= set(lv.CHANNELS), set(recorded) - set(lv.CHANNELS)
    short = {t: recorded[t] for t in STREAMS if recorded[t] < 5}
    assert not short, f'too few messages recorded: {short}'
    # a client watching everything costs the lock-stepped loop no step
    assert rep['control_rate_sim_hz'] >= 0.95 * rep_base['control_rate_sim_hz'], \
        (rep['control_rate_sim_hz'], rep_base['control_rate_sim_hz'])
    # The wall rate of a lock-stepped run on a busy machine follows the CPU it gets, while the
    # view's work is per wall second (max_rate_hz): its cost is its CPU seconds per wall
    # second over the run with the client on every stream, a share of one core that does
    # not grow when the graph is slowed (its share of the graph's CPU seconds does).
    used = cpu.since_mark()
    view = sum(t for name, t in used.values() if '/live_view ' in name)
    graph = sum(t for name, t in used.values() if '/live_view ' not in name)
    assert view > 0 and graph > 0, used
    wall = window[-1] - window[0]
    cores = view / wall
    print(f"\nsim Hz {rep_base['control_rate_sim_hz']} -> {rep['control_rate_sim_hz']} "
          f"with a client; wall Hz {rep_base['control_rate_hz']} -> {rep['control_rate_hz']}; "
          f"view CPU {view:.2f} s in {wall:.2f} s ({cores:.2f} of a core; "
          f"{100 * view / (view + graph):.1f} % of the run's)")
    assert cores <= VIEW_CPU_CORES, (view, wall, graph, {n[:60]: t for n, t in used.values()})


# ------------------------------------------------------------------ a recorded bag

def test_view_converts_a_recorded_bag_into_the_live_view_channels(tmp_path):
    """A rosbag2 as ``bag record`` writes it, with the simulator's names (image_raw, the
    oracle's gt/ rows), becomes an MCAP with the live view's channels."""
    from rclpy.serialization import serialize_message
    from std_msgs.msg import String

    from multicam_drive.bags.rosbag2 import write_bag

    rename = {'center/image': '/center/image_raw', 'center/bottom_pixels':
              '/center/gt/bottom_pixels', 'center/steering': '/center/gt/steering'}
    types = {'center/image': 'sensor_msgs/msg/Image', 'center/steering':
             'sensor_msgs/msg/JointState', 'center/bottom_pixels': 'sensor_msgs/msg/Image',
             'indicators': 'sensor_msgs/msg/JointState', 'cmd_vel': 'geometry_msgs/msg/Twist',
             'odom': 'nav_msgs/msg/Odometry', '/diagnostics':
             'diagnostic_msgs/msg/DiagnosticArray'}
    records = []
    for i in range(3):
        for topic, msg in _messages():
            name = rename.get(topic, topic if topic.startswith('/') else '/' + topic)
            records.append((name, types[topic], 10**9 * (i + 1), serialize_message(msg)))
    records.append(('/unrelated', 'std_msgs/msg/String', 4 * 10**9,
                    serialize_message(String(data='x'))))
    bag = tmp_path / 'bag'
    write_bag(bag, records)
    out = tmp_path / 'view.mcap'
    r = subprocess.run([str(BIN / 'multicam-drive'), 'view', '--mcap', str(bag), '--out',
                        str(out), '--scan-from-rows'], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    assert '/center/image_raw -> center/image' in r.stderr
    assert '/center/gt/bottom_pixels -> center/bottom_pixels' in r.stderr
    assert '/unrelated' not in r.stderr.split('\n')[0]
    # 3 x (image, annotations, scan, indicators, decision, cmd_vel, odom, tf, path,
    # diagnostics); the path only grows when the robot moved (it did not)
    assert 'view: 28 messages written to' in r.stderr, r.stderr
    data = out.read_bytes()
    assert data[:8] == b'\x89MCAP0\r\n'
    for name in (b'/center/image', b'/center/annotations', b'/center/scan', b'/indicators',
                 b'/cmd_vel', b'/tf', b'/path'):
        assert name in data, name
    again = subprocess.run([str(BIN / 'multicam-drive'), 'view', '--mcap', str(bag), '--out',
                            str(out)], capture_output=True, text=True, timeout=120)
    assert again.returncode == 2 and 'never overwritten' in again.stderr


# ------------------------------------------------------------------ open hosts, busy ports

def test_is_loopback():
    from multicam_drive.view import foxglove as fv

    assert all(fv.is_loopback(h) for h in ('127.0.0.1', '127.3.0.9', '::1', 'localhost'))
    assert not any(fv.is_loopback(h) for h in ('0.0.0.0', '::', '192.168.1.20', 'robot.local',
                                                ''))


@pytest.mark.timeout(120)
def test_open_host_warns_and_a_busy_port_exits_2(tmp_path):
    """The node and ``view --mcap`` both warn before serving a host other machines reach, and
    a port already taken is one error line and exit status 2."""
    import socket

    from rclpy.serialization import serialize_message

    from multicam_drive.bags.rosbag2 import write_bag

    bag = tmp_path / 'bag'
    msg = next(m for t, m in _messages() if t == 'cmd_vel')
    write_bag(bag, [('/cmd_vel', 'geometry_msgs/msg/Twist', 10**9, serialize_message(msg))])
    with socket.socket() as busy:
        busy.bind(('0.0.0.0', 0))
        busy.listen()
        port = busy.getsockname()[1]
        r = subprocess.run([str(BIN / 'multicam-drive'), 'view', '--mcap', str(bag), '--host',
                            '0.0.0.0', '--port', str(port)], capture_output=True, text=True,
                           timeout=60)
        node = subprocess.run([str(BIN / 'live_view'), '--ros-args', '-p', 'host:=0.0.0.0',
                               '-p', f'port:={port}'], capture_output=True, text=True,
                              timeout=60)
        # `view` without --mcap is the live_view node, given its parameters on the command line
        live = subprocess.run([str(BIN / 'multicam-drive'), 'view', '--host', '0.0.0.0',
                               '--port', str(port)], capture_output=True, text=True, timeout=60)
    warning = 'host 0.0.0.0: the live view is open to other machines'
    assert r.returncode == 2, r.stderr[-2000:]
    assert f'warning: {warning}' in r.stderr
    assert f'error: cannot serve on 0.0.0.0:{port}' in r.stderr
    out = node.stdout + node.stderr
    assert node.returncode == 2, out[-2000:]
    assert warning in out and f'cannot serve on 0.0.0.0:{port}' in out
    assert 'Traceback' not in out
    out = live.stdout + live.stderr
    assert live.returncode == 2, out[-2000:]
    assert warning in out and f'cannot serve on 0.0.0.0:{port}' in out
