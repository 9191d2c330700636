"""`multicam-drive soak`'s rules (ROS-free: rates, recovery, stalls, RSS growth, schedule,
pass / fail) and the transport every node runs on so that a restarted node is served:
the profile choice, and a real node process that maps no shared-memory segment."""
from __future__ import annotations

import re
import time
from pathlib import Path

import pytest

from multicam_drive.drive_nodes import transport
from multicam_drive.tools import soak_rules as soak


def test_counter_rate_from_diagnostics_samples():
    pts = [(10.0, 0), (11.0, 20), (12.0, 40), (13.0, 60)]
    assert soak.counter_rate(pts, 10.0, 13.0) == pytest.approx(20.0)
    assert soak.counter_rate(pts, 11.5, 13.0) is None        # one sample: no rate
    # a restarted process's counter starts again: measured from its first sample on
    reset = [(10.0, 500), (11.0, 520), (12.0, 3), (13.0, 13), (14.5, 28)]
    assert soak.counter_rate(reset, 10.0, 15.0) == pytest.approx(10.0)


def test_rates_of_two_counters_over_the_same_seconds():
    # the sender's samples are half a second out of phase with the receiver's
    sender = [(10.5, 0), (11.5, 20), (12.5, 40), (13.5, 60), (14.5, 80)]
    assert soak.counter_at(sender, 12.0) == pytest.approx(30.0)
    assert soak.counter_at(sender, 9.0) is None
    assert soak.rate_between(sender, 11.0, 14.0) == pytest.approx(20.0)
    assert soak.rate_between(sender, 11.0, 15.0) is None


def test_recovery_needs_the_restarted_output_then_driving():
    kill = 100.0
    outputs = [99.0, 104.0, 104.05]           # the killed node's last output, the new one's
    driving = [99.5, 103.0, 104.2, 104.3]     # 103.0: driving before the new node delivered
    assert soak.recovery_time(kill, outputs, driving) == pytest.approx(4.2)
    assert soak.recovery_time(kill, outputs, [99.5, 103.0]) is None
    assert soak.recovery_time(kill, [99.0], driving) is None
    assert soak.recovery_time(kill, [], driving, need_output=False) == pytest.approx(3.0)


def test_stalls_only_outside_fault_windows():
    driving = [float(t) for t in range(0, 30)] + [float(t) for t in range(40, 100)]
    # 30 -> 40 without driving: a fault from 29.5 recovered at 40 explains it
    assert soak.stalls(driving, 0.0, 99.0, [(29.5, 40.0)], gap_s=5.0) == []
    # no fault: a stall
    assert soak.stalls(driving, 0.0, 99.0, [], gap_s=5.0) == [(29.0, 40.0)]
    # a fault covering only 3 of the 11 s leaves 8 s unexplained
    assert soak.stalls(driving, 0.0, 99.0, [(29.0, 32.0)], gap_s=5.0) == [(29.0, 40.0)]
    # the end of the run counts as a gap edge
    assert soak.stalls(driving[:50], 0.0, 99.0, [], gap_s=5.0)[-1] == (59.0, 99.0)


def _stall(**over):
    """The context of a stall from 100 s to 106 s: the controller driving, the simulator
    at 20 Hz, nobody waiting for a CPU, unless ``over`` says otherwise."""
    kw = dict(cmds=[(99.0, True), (106.0, True)],
              controller=[(t, {'state': 'driving', 'branch': 'keep'}) for t in range(100, 107)],
              sim_steps=[100.0 + i / 20.0 for i in range(120)],
              waits={'perception': [(100.0 + t, 0.05 * t) for t in range(7)]},
              load=[(100.0, 3.5)], events=[], episode_ends=[])
    kw.update(over)
    return soak.stall_context(100.0, 106.0, **kw)


def test_every_stall_gets_a_cause_from_what_the_graph_and_the_world_did():
    ctx = _stall()
    assert ctx['sim_rate_hz'] == pytest.approx(20.0)
    assert ctx['cpu_wait_share'] == {'perception': pytest.approx(0.05)}
    assert (ctx['controller_states'], ctx['load_avg_1min']) == (['driving'], 3.5)
    # the controller drove, nothing sent, nothing waited, the world did nothing: a defect
    assert soak.classify_stall(ctx) == 'unexplained'
    # driving, sending zero commands (its decision: no free space ahead), then the
    # simulator's stuck intervention: a stop in the world
    stop = _stall(cmds=[(99.0, True), *((100.0 + i / 10, False) for i in range(60))])
    assert stop['cmd_vel_zero_sent'] == 59 and soak.classify_stall(stop) == 'stop_decision'
    assert soak.classify_stall(_stall(events=[(106.5, 'intervention:stuck')])) == \
        'stop_decision'
    # the controller stale (its inputs late) with perception waiting for a CPU 40 % of the
    # time, or the simulator at 6 Hz: starvation, not a hang
    stale = [(t, {'state': 'stale'}) for t in range(100, 107)]
    starved = _stall(controller=stale,
                     waits={'perception': [(100.0 + t, 0.4 * t) for t in range(7)]})
    assert starved['most_waiting'] == 'perception'
    assert soak.classify_stall(starved) == 'cpu_starved'
    slow = _stall(controller=stale, sim_steps=[100.0 + i / 6.0 for i in range(36)])
    assert slow['sim_rate_hz'] == pytest.approx(6.0) and soak.classify_stall(slow) == \
        'cpu_starved'
    # stale without starvation: the graph itself stopped delivering
    assert soak.classify_stall(_stall(controller=stale)) == 'unexplained'
    assert soak.classify_stall(_stall(controller=stale, episode_ends=[103.0])) == \
        'episode_end'
    assert soak.classify_stall(_stall(controller=stale,
                                      events=[(102.0, 'intervention:off_road')])) == \
        'intervention'
    # the report counts them by cause
    r = soak.soak_report(1.0, [], [(100.0, 106.0)], 0, {}, {}, 'shipped',
                         {'stall_detail': [{**starved, 'cause': 'cpu_starved'}]})
    assert (r['stalls'], r['stall_causes'], r['stalls_unexplained']) == \
        (1, ['cpu_starved'], 0)
    assert '1 stalls (cpu_starved)' in soak.format_soak(r)


def test_the_soak_page_reads_its_own_run(tmp_path):
    """The harness's records -> the stall table, and the page's Read from the figures."""
    import os
    from types import SimpleNamespace

    from multicam_drive.tools.soak_graph import run_queue_wait_s, stall_details

    assert run_queue_wait_s(os.getpid()) >= 0.0 and run_queue_wait_s(2 ** 30) is None
    h = SimpleNamespace(cmd_log=[(99.0, True), (103.0, False), (106.0, True)],
                        diags={'/drive_controller': [(101.0, {'state': 'driving',
                                                              'branch': 'keep'})]},
                        sim_steps=[100.0 + i / 20 for i in range(120)], waits={}, load=[],
                        events_log=[(106.2, 'intervention:stuck')], episode_ends=[])
    detail = stall_details(h, [(99.0, 106.0)], t_start=90.0)
    assert (detail[0]['cause'], detail[0]['start_s'], detail[0]['seconds']) == \
        ('stop_decision', 9.0, 7.0)
    fault = soak.Outcome('kill', 'route_command', 30.0, recovery_s=3.0, rate_after=19.0,
                         rate_sent=20.0, processed_after=15.0)
    r = soak.soak_report(30.0, [fault], [(99.0, 106.0)], 1, {'route_command': 0.1,
                         'sim_vehicle': 2.0}, {'route_command': [(0.0, 116.0)]}, 'shipped',
                         {'stall_detail': detail, 'cmd_vel_received': 10, 'nice': -10,
                          'sim_rate_hz': 19.5, 'load_avg_1min_median': 4.0,
                          'load_avg_1min_max': 9.0})
    page = soak.soak_markdown(r, 'nice -n -10 multicam-drive soak --minutes 30')
    assert '1 stall(s) by the 5 s rule (stop_decision: 1); 0 unexplained' in page
    assert '| 9.0 | 7.0 | stop_decision | driving | keep | 1 | 17.14 |' in page
    assert 'median 0.95, min 0.95; 0 of 1 kills under 0.9' in page
    assert '| 30.0 | kill | route_command | 0.0 | 3.0 | 0.95 | 0.75 |' in page
    assert 'nice -10' in page and 'load average median 4.0 (max 9.0)' in page
    r['rss_longest_run'] = {'route_command': {'run': 'route_command#2', 'minutes': 19.5,
                                              'growth_mb': 17.8}}
    assert 'largest growth was +17.8 MB (route_command#2, 19.5 minutes)' in \
        soak.soak_markdown(r, 'x')


def test_rss_growth_compares_first_and_last_windows():
    flat = [(t, 100.0 + (t % 3) * 0.1) for t in range(0, 1800, 10)]
    leak = [(t, 100.0 + t / 60.0) for t in range(0, 1800, 10)]     # 1 MB a minute
    g = soak.rss_growth({'flat': flat, 'leak': leak}, window_s=300.0, warmup_s=60.0)
    assert abs(g['flat']) <= 0.1
    assert 20.0 < g['leak'] < 30.0      # 30 min less warm-up and windows: ~24 MB


def test_rss_of_the_longest_run_tells_a_leak_from_restarts():
    # three incarnations, each flat at 90 MB after a smaller start: no leak inside any
    runs = {f'cam#{i}': [(600.0 * (i - 1) + t, 84.0 if t < 20 else 90.0)
                         for t in range(0, 590, 10)] for i in (1, 2, 3)}
    runs['sim#1'] = [(t, 200.0 + t / 60.0) for t in range(0, 1800, 10)]   # 1 MB a minute
    g = soak.rss_longest_run(runs)
    assert g['cam']['growth_mb'] == 0.0 and g['cam']['minutes'] == pytest.approx(9.7)
    assert g['sim']['run'] == 'sim#1' and 20.0 < g['sim']['growth_mb'] < 30.0


def test_memory_sample_counts_shared_pages_apart(tmp_path):
    """Touching pages of a mapped /dev/shm file raises VmRSS and RssShmem, not own memory
    (what a Fast DDS reader does with its writer's segment)."""
    import mmap
    import os

    from multicam_drive.tools.soak_graph import memory_sample

    status = 'Name:\tx\nVmRSS:\t   97280 kB\nRssAnon:\t 30000 kB\nRssShmem:\t    7168 kB\n'
    maps = ('7f00000000-7f02000000 rw-s 00000000 00:1a 12 /dev/shm/fastrtps_aa55\n'
            '7f02000000-7f02080000 rw-s 00000000 00:1a 13 /dev/shm/fastrtps_port7001\n'
            '7f03000000-7f03100000 r-xp 00000000 08:01 14 /usr/lib/libc.so.6\n')
    assert soak.memory_mb(status, maps) == {'rss': 95.0, 'shmem': 7.0, 'own': 88.0,
                                            'shm_mapped': 32.5}
    assert soak.memory_mb('Name:\tx\n') is None
    path = Path('/dev/shm') / f'multicam_drive_test_{os.getpid()}'
    size = 16 << 20
    try:
        with open(path, 'w+b') as f:
            f.truncate(size)
            before = memory_sample(os.getpid())
            m = mmap.mmap(f.fileno(), size)
            for off in range(0, 8 << 20, mmap.PAGESIZE):
                m[off] = 1
            after = memory_sample(os.getpid())
            m.close()
    finally:
        path.unlink()
    assert after['shmem'] - before['shmem'] >= 7.9
    assert after['shm_mapped'] - before['shm_mapped'] == pytest.approx(16.0, abs=0.11)
    assert abs(after['own'] - before['own']) < 2.0
    assert after['rss'] - before['rss'] >= 7.9
    assert memory_sample(2 ** 30) is None


def _series(minutes: float, mb, t0: float = 0.0) -> list[tuple[float, float]]:
    return [(t0 + t, round(mb(t), 1)) for t in range(0, int(minutes * 60) + 1, 10)]


def test_rss_flat_passes_a_flat_process_and_fails_camera_ingests_growth():
    flat = _series(30, lambda t: 170.5 + (t // 10 % 3) * 0.1)              # perception
    step = _series(30, lambda t: 88.0 + (1.7 if t > 400 else 0.0))         # pools, once
    leak = _series(19.5, lambda t: 88.0 + 17.8 * t / 1170.0, t0=140.0)     # 0.9 MB/min
    slow = _series(30, lambda t: 88.0 + 0.3 * t / 60.0)                    # 0.3 MB/min
    short = {f'cam#{i}': _series(4, lambda t: 84.0 if t < 20 else 90.0, t0=300.0 * i)
             for i in range(1, 6)}                                         # killed often
    runs = {'flat#1': flat, 'step#1': step, 'leak#2': leak, 'slow#1': slow, **short}
    by_process = {'flat': flat, 'step': step, 'leak': leak, 'slow': slow,
                  'cam': [p for k in short for p in short[k]]}
    f = soak.rss_flat(runs, soak.rss_growth(by_process))
    assert f['flat']['flat'] and abs(f['flat']['slope_mb_per_min']) < 0.01
    assert f['step']['flat'] and f['step']['growth_mb'] == 1.7
    assert not f['leak']['flat'] and f['leak']['slope_mb_per_min'] == pytest.approx(0.91,
                                                                                   abs=0.01)
    assert (f['leak']['run'], f['leak']['minutes']) == ('leak#2', 18.5)
    assert not f['slow']['flat'] and f['slow']['slope_mb_per_min'] == pytest.approx(0.3)
    assert f['cam']['slope_mb_per_min'] is None and f['cam']['flat']
    # shared memory mapped that piles up (a dead peer's segment left mapped each restart)
    piling = soak.rss_flat({'flat#1': flat}, {'flat': 0.0},
                           soak.rss_growth({'flat': _series(30, lambda t: 34.9 + 0.53 *
                                                            (t // 120))}))
    assert not piling['flat']['flat'] and piling['flat']['shm_mapped_growth_mb'] > 3.0


def test_memory_report_judges_the_robot_graph_and_the_page_says_it():
    flat = _series(30, lambda t: 85.6)
    shm = [(t, 85.6 + min(t / 60.0, 30.0), min(t / 60.0, 30.0), 34.9) for t, _ in flat]
    runs = {'drive_controller#1': flat, 'right/camera_ingest#1': flat,
            'sim_vehicle#1': _series(30, lambda t: 270.0 + t / 360.0)}
    per_process = {k.split('#')[0]: v for k, v in runs.items()}
    growth = soak.rss_growth(per_process)
    m = soak.memory_report(runs, growth, {'right/camera_ingest#1': shm,
                                          'drive_controller#1': [(t, v, 0.0, 0.0)
                                                                 for t, v in flat]})
    assert m['rss_flat'] and not m['rss_flat_by_process']['sim_vehicle']['flat']
    assert m['rss_shm_mb']['right/camera_ingest'] == {'rss_last': 115.6, 'shmem_last': 30.0,
                                                      'shmem_max': 30.0, 'mapped_max': 34.9}
    r = soak.soak_report(30.0, [], [], 0, growth, per_process, 'shipped',
                         {**m, 'cmd_vel_received': 1})
    page = soak.soak_markdown(r, 'x')
    assert 'RSS flat: yes, by the rule' in page and 'not flat: ' not in page
    assert 'The simulator (not a robot process, not judged): +4.0 MB, 0.167 MB/min' in page
    assert 'up to 30.0 MB (right/camera_ingest, of 34.9 MB' in page
    assert ('| right/camera_ingest | 115.6 | 30.0 (30.0) | 34.9 | 85.6 | +0.0 | 0.0 '
            '(right/camera_ingest#1, 29.0) | yes |') in page
    assert 'RSS flat: yes' in soak.format_soak(r)
    runs['drive_controller#1'] = _series(30, lambda t: 85.6 + t / 60.0)
    per_process = {k.split('#')[0]: v for k, v in runs.items()}
    growth = soak.rss_growth(per_process)
    m = soak.memory_report(runs, growth, {})
    assert not m['rss_flat']
    page = soak.soak_markdown(soak.soak_report(30.0, [], [], 0, growth, per_process, 'shipped',
                                               {**m, 'cmd_vel_received': 1}), 'x')
    assert 'RSS flat: no' in page and 'not flat: drive_controller' in page


def test_soak_schedule_is_seeded_spaced_and_covers_every_node():
    a, b = soak.soak_schedule(30, seed=3), soak.soak_schedule(30, seed=3)
    assert a == b and a != soak.soak_schedule(30, seed=4)
    gaps = [y.at_s - x.at_s for x, y in zip(a, a[1:])]
    assert min(gaps) >= 20.0 and max(gaps) <= 35.0
    assert a[-1].at_s < 30 * 60.0
    kills = {f.process for f in a if f.kind == 'kill'}
    assert kills == set(soak.SOAK_KILLS)
    drops = [f for f in a if f.kind == 'dropout']
    assert drops and all(f.process in soak.SOAK_DROPOUTS and 0.5 <= f.hold_s <= 3.0
                         for f in drops)


def test_outcome_passes_on_recovery_and_delivered_rate():
    ok = soak.Outcome('kill', 'perception', 0.0, recovery_s=4.0, rate_after=57.0,
                      rate_sent=60.0, rate_before=58.0)
    assert ok.delivered == pytest.approx(0.95) and ok.ok()
    # drives again, but the old writers deliver a third of their frames: a failure
    starved = soak.Outcome('kill', 'perception', 0.0, recovery_s=4.0, rate_after=20.0,
                           rate_sent=60.0)
    assert not starved.ok()
    assert not soak.Outcome('kill', 'perception', 0.0, recovery_s=None).ok()
    assert not soak.Outcome('kill', 'perception', 0.0, recovery_s=40.0, rate_after=60.0,
                            rate_sent=60.0).ok()
    assert soak.Outcome('dropout', 'left/camera_ingest', 0.0, recovery_s=1.0).ok()
    row = soak.trials_report('perception', [ok, starved], 'shipped')
    assert (row['trials'], row['ok'], row['recovery_s_median']) == (2, 1, 4.0)
    assert row['delivered_min'] == pytest.approx(0.333)
    assert row['delivered_measure'] == 'frames_arrived+frames_skipped'


def test_delivered_is_what_reached_the_reader_and_processing_lag_is_apart():
    # a restarted route_command that falls behind under load: 19.6 of the 20 maps a second
    # reach its reader, it processes 15.6 of them (the rest overwritten while busy)
    busy = soak.Outcome('kill', 'route_command', 0.0, recovery_s=3.0, rate_before=19.8,
                        sent_before=20.0, rate_after=19.6, rate_sent=20.0,
                        processed_after=15.6)
    assert busy.delivered == pytest.approx(0.98) and busy.processed == pytest.approx(0.78)
    assert busy.delivered_before == pytest.approx(0.99) and busy.ok()
    d = busy.as_dict()
    assert (d['delivered'], d['processed'], d['ok']) == (0.98, 0.78, True)
    # ... and one whose old senders reach it with only 8 of 20 a second fails, however
    # fast it processes them
    assert not soak.Outcome('kill', 'route_command', 0.0, recovery_s=3.0, rate_after=8.0,
                            rate_sent=20.0, processed_after=8.0).ok()
    row = soak.trials_report('route_command', [busy], 'shipped')
    assert row['processed_median'] == pytest.approx(0.78)
    assert row['delivered_measure'] == 'maps_arrived+maps_skipped'
    # every node's delivered counter is the same kind: <input>_arrived + <input>_skipped
    assert all(len(k) == 2 and k[0].endswith('_arrived') and k[1].endswith('_skipped')
               and k[0][:-8] == k[1][:-8] for k in soak.COUNTERS.values())
    assert soak.PROCESSED['drive_controller'] == ('indicators_arrived',)
    assert (soak.LOST['drive_controller'], soak.LOST['perception']) == \
        ('indicators_lost', 'lost_in_transport')
    assert all(soak.PROCESSED[p] == k[:1] for p, k in soak.COUNTERS.items())


def test_receive_count_counts_samples_overwritten_while_busy(ros_node):
    """A depth-1 reader not spun while 10 maps are published takes the last one: 2 arrived
    (the first and the last), 9 skipped, nothing lost; arrived + skipped = all 11 sent."""
    from conftest import spin_until
    from sensor_msgs.msg import Image

    from multicam_drive.drive_nodes.qos import COMMAND_QOS
    from multicam_drive.drive_nodes.transport import ReceiveCount

    seen = []
    rc = ReceiveCount(ros_node, Image, '/soak_receive_count', lambda m: seen.append(m.height),
                      COMMAND_QOS)
    pub = ros_node.create_publisher(Image, '/soak_receive_count', COMMAND_QOS)
    assert spin_until(ros_node, lambda: pub.get_subscription_count() == 1, 10.0)
    pub.publish(Image(height=1))
    assert spin_until(ros_node, lambda: rc.arrived == 1, 10.0)
    for i in range(2, 12):
        pub.publish(Image(height=i))
        assert pub.wait_for_all_acked(__import__('rclpy').duration.Duration(seconds=5.0))
    assert spin_until(ros_node, lambda: seen[-1] == 11, 10.0), seen
    assert (rc.arrived, rc.skipped, rc.lost) == (2, 9, 0), seen
    assert rc.values('maps') == {'maps_arrived': 2, 'maps_skipped': 9, 'maps_lost': 0}


def test_every_target_and_soak_process_has_a_counter_and_senders():
    for variant, process, topic in soak.TARGETS.values():
        assert variant in ('all', 'per-camera') and soak.COUNTERS[process]
        assert topic.startswith('/')
    for process in (*soak.SOAK_KILLS, 'center/perception'):
        assert process in soak.COUNTERS and soak.REFERENCES[process]
        assert all(p != process for p, _ in soak.REFERENCES[process])


# ------------------------------------------------------------------ the transport

def test_nodes_without_frames_get_udp_only_and_loopback_under_localhost():
    udp = str(transport.profile_path(transport.UDP_PROFILE_FILE))
    loop = str(transport.profile_path(transport.UDP_LOCALHOST_PROFILE_FILE))
    big = str(transport.profile_path())
    var = 'FASTRTPS_DEFAULT_PROFILES_FILE'
    assert transport.profile_env({}, large_frames=False) == {var: udp}
    assert transport.profile_env({'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SUBNET'},
                                 large_frames=False) == {var: udp}
    assert transport.profile_env({'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'},
                                 large_frames=False) == {
        var: loop, 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SYSTEM_DEFAULT'}
    # the frame publishers keep their shared-memory profile, whatever the range
    assert transport.profile_env({'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'}) == {var: big}
    # the user's choice wins: a profile file (even empty), another RMW, ROS_LOCALHOST_ONLY
    for user in ({var: ''}, {'FASTDDS_DEFAULT_PROFILES_FILE': '/x.xml'},
                 {'RMW_IMPLEMENTATION': 'rmw_cyclonedds_cpp'},
                 {'ROS_LOCALHOST_ONLY': '1', 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'}):
        assert transport.profile_env(user, large_frames=False) == {}, user
    for name in (transport.UDP_PROFILE_FILE, transport.UDP_LOCALHOST_PROFILE_FILE):
        text = Path(transport.profile_path(name)).read_text()
        assert '<type>UDPv4</type>' in text and 'SHM' not in text.split('-->', 1)[1]
        assert '<useBuiltinTransports>false</useBuiltinTransports>' in text


def _shm_segments(pid: int) -> set[str]:
    maps = Path(f'/proc/{pid}/maps').read_text()
    return set(re.findall(r'/dev/shm/(fastrtps_\S+|fast_datasharing\S*)', maps))


def test_a_node_maps_no_shared_memory_and_still_talks_to_shm_peers(start_node, ros_node):
    """indicator_fusion started as ``ros2 run`` starts it (LOCALHOST discovery from the
    environment, no profile variable) maps no Fast DDS shared memory; this test's own
    participant (LOCALHOST: shared memory + UDP, rmw's defaults) still discovers it and
    receives its /diagnostics over UDP."""
    from conftest import spin_until
    from diagnostic_msgs.msg import DiagnosticArray

    from multicam_drive.drive_nodes.qos import DIAGNOSTICS_QOS

    got = []
    ros_node.create_subscription(
        DiagnosticArray, '/diagnostics',
        lambda m: got.extend(s.name for s in m.status), DIAGNOSTICS_QOS)
    proc = start_node('indicator_fusion', '--ros-args', '-r', '__ns:=/soak_shm')
    assert spin_until(ros_node, lambda: '/soak_shm/indicator_fusion' in got, 30.0), \
        proc.output()[-800:]
    assert proc.alive()
    assert _shm_segments(proc.proc.pid) == set(), _shm_segments(proc.proc.pid)
    # and the test's participant does map shared memory: the check can see a segment
    deadline = time.monotonic() + 5.0
    while time.monotonic() < deadline and not _shm_segments(__import__('os').getpid()):
        time.sleep(0.1)
    assert _shm_segments(__import__('os').getpid())
