"""`multicam-drive demo`: a real short oracle run over DDS (report, trajectory, video), a node
that dies at start-up, a missing model file; and the report helpers on known numbers."""
from __future__ import annotations

import functools
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import claim_domain

from helpers.models_fixture import onnx_models  # noqa: F401  (pytest fixture)
from multicam_drive.tools import demo
from multicam_drive.tools import demo_report as report

BIN = Path(sys.executable).parent
METRIC_KEYS = ('interventions', 'missed_intersections', 'driving_length_m', 'driving_time_s',
               'route_completion', 'collisions_per_km', 'centerline_deviation_m',
               'heading_deviation_deg', 'wrong_lane_s', 'min_clearance_m')
PIPELINE_KEYS = ('control_rate_hz', 'perception_latency_ms', 'latency_ms_p50',
                 'latency_ms_p99', 'rss_mb', 'perception_mode', 'command_line', 'seed',
                 'scenario', 'task', 'wall_time_s')


@functools.cache
def _demo_domain() -> int:
    return claim_domain()


def run_demo(out: Path, *args: str, timeout: float = 200) -> subprocess.CompletedProcess:
    """The demo CLI on a ROS domain of its own (never this test process's): a node another
    test left behind, or its endpoints that discovery still holds, cannot reach the demo's
    root-namespace topics (/cmd_vel steps the lock-stepped world)."""
    env = os.environ.copy()
    env['ROS_DOMAIN_ID'] = str(_demo_domain())
    return subprocess.run([str(BIN / 'multicam-drive'), 'demo', '--out', str(out), *args],
                          capture_output=True, text=True, timeout=timeout, env=env)


def processes_mentioning(text: str) -> list[int]:
    """Live processes whose command line contains ``text`` (to prove nothing was left)."""
    pids = []
    for p in Path('/proc').iterdir():
        if p.name.isdigit():
            try:
                if text in (p / 'cmdline').read_bytes().decode(errors='replace'):
                    pids.append(int(p.name))
            except OSError:
                pass
    return pids


@pytest.mark.slow
@pytest.mark.timeout(240)
def test_short_oracle_demo_writes_a_sane_report(tmp_path):
    out = tmp_path / 'run'
    r = run_demo(out, '--perception', 'oracle', '--seed', '0', '--scenario', 'simple',
                 '--duration', '8', '--json')
    assert r.returncode == 0, r.stderr[-3000:]
    rep = json.loads(r.stdout)
    assert rep == json.loads((out / 'report.json').read_text())
    for k in METRIC_KEYS + PIPELINE_KEYS:
        assert k in rep, k
    assert rep['interventions'] == 0, rep
    assert rep['missed_intersections'] == 0
    assert rep['driving_time_s'] == pytest.approx(8.0, abs=0.06)
    assert 5.0 < rep['driving_length_m'] < 12.0          # v_max 1 m/s for 8 s
    assert rep['control_rate_hz'] > 5
    assert rep['control_rate_sim_hz'] == pytest.approx(20.0, rel=0.1)   # one per 0.05 s step
    assert rep['first_fused_s'] == 0.0      # the held first frame reaches fusion (wait_topics)
    assert rep['perception_mode'] == 'oracle' and rep['perception_latency_ms'] is None
    assert 0 < rep['latency_ms_p50'] <= rep['latency_ms_p99'] < 1000
    assert rep['latency_samples'] > 100
    assert set(rep['rss_mb']) == {'demo_recorder', 'indicator_fusion', 'drive_controller',
                                  'sim_vehicle'}
    assert all(20 < mb < 2000 for mb in rep['rss_mb'].values()), rep['rss_mb']
    assert rep['seed'] == 0 and rep['scenario'] == 'simple' and rep['task'] == 'with_map'
    assert rep['ros_domain_id'] != int(os.environ['ROS_DOMAIN_ID'])     # its own domain
    assert '--duration 8' in rep['command_line']
    md = (out / 'report.md').read_text()
    assert '| interventions | 0 |' in md and '| rss_mb sim_vehicle |' in md
    import cv2
    traj = cv2.imread(str(out / 'trajectory.png'))
    assert traj is not None and traj.shape[0] == traj.shape[1] > 200
    # the driven path is drawn in red (BGR 40, 40, 255) along the recorded odometry
    assert int(np.sum((traj[:, :, 2] > 230) & (traj[:, :, 0] < 80) & (traj[:, :, 1] < 80))) > 50
    import imageio.v2 as imageio
    video = out / 'run.mp4'
    assert 10_000 < video.stat().st_size < 10_000_000
    reader = imageio.get_reader(str(video))
    n = reader.count_frames()
    assert 70 <= n <= 82                                # every 2nd of 160 steps
    assert reader.get_data(0).shape == (576, 960, 3)
    reader.close()
    assert 'sim_vehicle' not in rep['stopped_by_sigkill']     # it exits by itself
    assert processes_mentioning(str(out)) == []


@pytest.mark.slow
@pytest.mark.timeout(240)
def test_onnx_demo_runs_the_networks_over_dds(tmp_path, onnx_models):  # noqa: F811
    """The onnx graph on seeded random networks: it will not drive well, but every frame
    goes camera -> perception -> fusion -> controller -> cmd_vel and the report has
    perception's inference time."""
    out = tmp_path / 'onnx'
    r = run_demo(out, '--perception', 'onnx', '--perception-model', str(onnx_models.perception),
                 '--mapnet-model', str(onnx_models.mapnet), '--scenario', 'simple',
                 '--duration', '4', '--no-video', '--json',
                 # every step answered even when a cold machine's first inferences take
                 # over 0.5 s (at 0.5 s a loaded machine answered 16.25 commands per
                 # simulated second of the 20)
                 '--param', 'sim_vehicle.lockstep_timeout=3.0')
    assert r.returncode == 0, r.stderr[-3000:]
    rep = json.loads(r.stdout)
    assert rep['perception_mode'] == 'onnx'
    assert set(rep['processes']) == {'demo_recorder', 'perception', 'route_command',
                                     'indicator_fusion', 'drive_controller', 'sim_vehicle'}
    assert set(rep['rss_mb']) == set(rep['processes'])
    assert 0 < rep['perception_latency_ms'] < 1000
    assert rep['latency_ms_p50'] > rep['perception_latency_ms'] * 0.5
    assert rep['latency_samples'] > 50                  # 80 steps, each answered
    assert rep['control_rate_sim_hz'] == pytest.approx(20.0, rel=0.1)
    # steps before the first fused frame ran on the watchdog's zeros: at most 8 of the 80
    # (the bound the rate assertion held before it counted from that frame on)
    assert rep['first_fused_s'] <= 0.4, rep['first_fused_s']
    assert rep['driving_time_s'] == pytest.approx(4.0, abs=0.06)
    assert processes_mentioning(str(out)) == []


@pytest.mark.timeout(120)
def test_node_dying_at_start_up_stops_the_demo_and_names_it(tmp_path):
    out = tmp_path / 'bad'
    r = run_demo(out, '--perception', 'oracle', '--duration', '5', '--no-video',
                 '--param', 'drive_controller.v_max=99.0', timeout=100)
    assert r.returncode == 1
    assert 'error: drive_controller: exited during start-up (exit code 2)' in r.stderr
    assert 'v_max' in r.stderr                          # the node's own message, from its log
    assert 'all other processes stopped' in r.stderr
    assert not (out / 'report.json').exists()
    assert not (out / 'logs' / 'sim_vehicle.log').exists()   # the simulator never started
    assert processes_mentioning(str(out)) == []


def test_missing_model_in_onnx_mode_is_one_clear_error(tmp_path):
    r = run_demo(tmp_path / 'x', '--perception', 'onnx', '--perception-model',
                 str(tmp_path / 'nope.onnx'), timeout=60)
    assert r.returncode == 2
    assert f'model file {tmp_path / "nope.onnx"} does not exist' in r.stderr
    assert not list((tmp_path / 'x').glob('logs/*.log'))     # nothing was started


def test_auto_picks_onnx_only_when_both_models_exist(tmp_path, capsys):
    p, m = tmp_path / 'p.onnx', tmp_path / 'm.onnx'
    assert demo.resolve_perception('auto', str(p), str(m)) == 'oracle'
    assert 'ORACLE demo' in capsys.readouterr().err
    p.write_bytes(b'x')
    assert demo.resolve_perception('auto', str(p), str(m)) == 'oracle'
    m.write_bytes(b'x')
    assert demo.resolve_perception('auto', str(p), str(m)) == 'onnx'
    assert demo.resolve_perception('oracle', '', '') == 'oracle'


def test_param_option_parses_typed_values():
    assert demo.parse_params(['drive_controller.v_max=0.8', 'drive_controller.stamped=true',
                              'left/perception.role=left']) == {
        'drive_controller': {'v_max': 0.8, 'stamped': True},
        'left/perception': {'role': 'left'}}
    with pytest.raises(ValueError, match='PROC.NAME=VALUE'):
        demo.parse_params(['v_max=1'])


# ------------------------------------------------------------------- report helpers

MS = 1_000_000


def synthetic_recording() -> dict:
    """Three frames 50 ms apart; frame k received at 1000 + 100 k ms (wall), its indicators
    published 4 ms later and the answering cmd_vel 6 + k ms after receipt."""
    rec = {'image_rx_ns': {}, 'indicators': {}, 'cmd_vel': [], 'odom': {}}
    for k in range(3):
        stamp = 50 * MS * k
        rx = (1000 + 100 * k) * MS
        rec['image_rx_ns'][str(stamp)] = rx
        rec['indicators'][str(stamp)] = [rx + 4 * MS, []]
        rec['cmd_vel'].append([rx + (6 + k) * MS, rx + (7 + k) * MS, 0.5, 0.1 * k])
        rec['odom'][str(stamp)] = [float(k), 2.0 * k, 0.0, 1.0, 0.0]
    rec['cmd_vel'].insert(0, [900 * MS, 900 * MS, 0.0, 0.0])   # a watchdog zero before
    return rec


def test_latency_pairs_each_frame_with_the_command_after_its_indicators():
    rec = synthetic_recording()
    assert report.latencies_ms(rec) == pytest.approx([6.0, 7.0, 8.0])
    a = report.answers(rec)
    assert a[50 * MS][1:3] == (0.5, pytest.approx(0.1))
    wall, sim = report.control_rates(rec, driving_time_s=0.15)
    # the episode's 3 commands, 1006 ms to 1208 ms; not the watchdog zero at 900 ms
    assert wall == pytest.approx(2 / 0.202)
    assert sim == pytest.approx(3 / 0.15)
    assert report.first_fused_s(rec) == 0.0
    # a slow start: the first two frames (0, 50 ms) stepped on watchdog zeros and were never
    # fused; the rate counts the simulated seconds from the first fused frame (100 ms) on
    late = synthetic_recording()
    late['indicators'] = {str(int(k) + 100 * MS): v for k, v in late['indicators'].items()}
    assert report.first_fused_s(late) == pytest.approx(0.1)
    assert report.control_rates(late, driving_time_s=0.25)[1] == pytest.approx(3 / 0.15)
    assert report.first_fused_s({'indicators': {}}) is None
    rep = report.build_report({'interventions': 0, 'driving_time_s': 0.15}, rec,
                              {'perception_mode': 'oracle'}, {'sim_vehicle': 200.0})
    assert rep['latency_ms_p50'] == 7.0 and rep['latency_ms_p99'] == pytest.approx(7.98)
    assert rep['perception_latency_ms'] is None and rep['rss_mb'] == {'sim_vehicle': 200.0}
    table = report.format_table(rep)
    assert 'latency_ms_p50' in table and 'sim_vehicle 200' in table


def test_map_pixels_are_north_up():
    px = report.to_px(np.array([[0.0, 0.0], [10.0, 20.0]]), n=528, px_per_m=12.0)
    assert px.tolist() == [[0.0, 527.0], [120.0, 287.0]]
    base = np.zeros((100, 100, 3), np.uint8)
    img = report.draw_path(base, np.array([[1.0, 1.0], [6.0, 1.0]]), None, px_per_m=10.0)
    row = 99 - 10
    assert img[row, 10:60, 0].min() > 200 and img[50, :, 0].max() == 0


def test_compose_frame_layout():
    imgs = [np.full((128, 160, 3), 80, np.uint8) for _ in range(3)]
    rows = np.full((3, 160), 100.0)
    fields = ('Lc', 'L_l', 'L_r', 'G_l', 'G_r', 'Mc', 'M_l', 'M_r', 'speed', 'branch', 'side',
              'steering', 'velocity_scale', 'ratio_left', 'ratio_center', 'ratio_right')
    ind = dict.fromkeys(fields, 0.5)
    f = report.compose_frame(imgs, rows, ind, 'turn_left', (0.5, 0.2),
                             np.zeros((528, 528, 3), np.uint8), 3.0)
    assert f.shape == (576, 960, 3)
    assert tuple(f[200, 5]) == (255, 30, 30)       # bottom-pixel row 100 -> row 200 at 2x
