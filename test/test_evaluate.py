"""`multicam-drive evaluate`: the benchmark graphs, the aggregation, the report layout, and a
tiny run through the real node graph (simulator + nodes over DDS)."""
from __future__ import annotations

import functools
import json

import numpy as np
import pytest
from conftest import claim_domain
from test_e2e_node import tiny_pilotnet  # noqa: F401  (pytest fixture)

from multicam_drive import graph
from multicam_drive.tools import benchmark_report, evaluate
from multicam_drive.tools.cli import main


@functools.cache
def eval_domains() -> int:
    """The first of four consecutive domains no other test process holds: evaluate runs its
    workers' graphs on the domains from ROS_DOMAIN_ID on, each on its own."""
    return claim_domain(4)

pytestmark = pytest.mark.timeout(240)


# ------------------------------------------------------------------- graphs

def _by_name(specs):
    return {s.name: s for s in specs}


def test_ours_graph_is_the_demo_graph_without_the_recorder():
    cfg = graph.EvalConfig(policy='ours', seed=7, task='with_map', duration=30.0,
                           metrics_path='/x/m.jsonl', trajectory_path='/x/t.json')
    specs = graph.eval_graph(cfg)
    demo = graph.sim_graph(graph.DemoConfig(seed=7, task='with_map', duration=30.0,
                                            perception='onnx', metrics_path='/x/m.jsonl'))
    assert [s.name for s in specs] == [s.name for s in demo if s.script != 'demo_recorder']
    sim = specs[-1].params
    assert specs[-1].script == 'sim_vehicle'
    assert (sim['seed'], sim['mode'], sim['trajectory_path']) == (7, 'lockstep', '/x/t.json')
    # held until the graph reads every camera, odom and the route map, and its four sim-time
    # nodes (perception, route_command, fusion, controller) read /clock
    assert sim['wait_subscribers'] == 1
    assert sim['wait_topics'] == ('left/image_raw,center/image_raw,right/image_raw,odom,'
                                  'route_map,/clock=4')
    assert 'stereo' not in sim


def test_sv_graph_runs_center_perception_only_and_no_side_inputs():
    specs = _by_name(graph.eval_graph(graph.EvalConfig(policy='sv')))
    assert [n for n in specs if n.endswith('perception')] == ['center/perception']
    assert specs['center/perception'].params['role'] == 'center'
    sim = specs['sim_vehicle'].params                   # the side cameras are never read
    assert (sim['wait_subscribers'], sim['wait_topics']) == \
        (1, 'center/image_raw,odom,route_map,/clock=4')
    dave = _by_name(graph.eval_graph(graph.EvalConfig(policy='dave')))['sim_vehicle'].params
    assert dave['stereo'] and dave['wait_topics'] == \
        'stereo/left/image_raw,stereo/right/image_raw,route_map,/clock=2'
    nomap = graph.eval_graph(graph.EvalConfig(policy='dave', task='no_map'))[-1].params
    assert nomap['wait_topics'] == 'stereo/left/image_raw,stereo/right/image_raw,/clock'
    oracle = _by_name(graph.eval_graph(graph.EvalConfig(policy='sv', perception='oracle')))
    remapped = {a for a, _ in oracle['indicator_fusion'].remaps}
    assert 'center/bottom_pixels' in remapped and 'left/bottom_pixels' not in remapped
    assert 'right/intersection' not in remapped


@pytest.mark.parametrize('policy', graph.E2E_POLICIES)
def test_e2e_graphs(policy):
    specs = graph.eval_graph(graph.EvalConfig(policy=policy, task='with_map',
                                              model='/m.onnx'))
    assert [s.script for s in specs] == ['route_command', 'e2e_policy', 'sim_vehicle']
    e = specs[1].params
    assert (e['policy'], e['model'], e['start_enabled'], e['use_sim_time']) == \
        (policy, '/m.onnx', True, True)
    assert specs[-1].params.get('stereo', False) == (policy == 'dave')
    no_map = graph.eval_graph(graph.EvalConfig(policy=policy, task='no_map'))
    assert [s.script for s in no_map] == ['e2e_policy', 'sim_vehicle']
    oracle = graph.eval_graph(graph.EvalConfig(policy=policy, perception='oracle'))
    assert [s.script for s in oracle] == ['e2e_policy', 'sim_vehicle']
    assert oracle[0].remaps == [('command', 'gt/command')]


def test_avoid_graph_and_plan():
    specs = graph.eval_graph(graph.EvalConfig(policy='five_action', task='avoid',
                                              obstacle_kind='cone', obstacle_distance=1.5))
    sim = specs[-1].params
    assert (sim['task'], sim['obstacle_kind'], sim['obstacle_distance']) == ('avoid', 'cone',
                                                                            1.5)
    assert [s.script for s in specs] == ['e2e_policy', 'sim_vehicle']
    eps = evaluate.plan_avoidance(['five_action'], 10, 100, kinds=('box', 'cone'))
    assert len(eps) == 20 and len({e.id for e in eps}) == 20
    d = [e.obstacle_distance for e in eps if e.obstacle_kind == 'box']
    assert d[0] == 1.0 and d[-1] == 2.0 and np.all(np.diff(d) > 0)


def test_unknown_policy_and_param_process_are_errors():
    with pytest.raises(ValueError, match='unknown policy'):
        graph.eval_graph(graph.EvalConfig(policy='nope'))
    with pytest.raises(ValueError, match='no process'):
        graph.eval_graph(graph.EvalConfig(policy='pilotnet',
                                          extra_params={'drive_controller': {'v_max': 1.0}}))


def test_avoid_policies_error_names_the_bad_one(tmp_path, capsys):
    rc = main(['evaluate', '--avoidance', '--avoid-policies', 'ours,nope', '--out',
               str(tmp_path)])
    assert rc == 2 and '--avoid-policies: nope not among ours, sv' in capsys.readouterr().err


# ------------------------------------------------------------------- aggregation, report

def test_mean_std_and_aggregate_on_hand_made_metrics():
    runs = [{'driving_length_m': 10.0, 'interventions': 1, 'route_completion': None,
             'wall_time_s': 30.0},
            {'driving_length_m': 14.0, 'interventions': 3, 'route_completion': None,
             'wall_time_s': 50.0}]
    c = evaluate.aggregate(runs)
    assert c['n'] == 2
    assert c['mean']['driving_length_m'] == 12.0
    assert c['std']['driving_length_m'] == pytest.approx(np.sqrt(8.0))   # ddof 1
    assert c['mean']['interventions'] == 2.0
    assert c['mean']['route_completion'] is None        # no_map: no route
    assert c['mean']['wrong_lane_s'] is None            # missing key
    assert c['wall_time_s'] == {'mean': 40.0, 'total': 80.0}
    assert evaluate.mean_std([5.0]) == (5.0, 0.0)


def test_build_results_groups_cells_and_avoidance():
    eps = [evaluate.Episode('ours', 'no_map', 'simple', i, 100 + i) for i in range(2)]
    eps += [evaluate.Episode('dave', 'avoid', 'simple', 0, 100, 'cone', 1.0),
            evaluate.Episode('dave', 'avoid', 'simple', 1, 101, 'cone', 2.0)]
    done = {eps[0].id: {'driving_length_m': 3.0}, eps[1].id: {'driving_length_m': 5.0},
            eps[2].id: {'avoided': True}, eps[3].id: {'avoided': False}}
    r = evaluate.build_results(done, eps)
    assert r['results']['ours']['no_map']['simple']['mean']['driving_length_m'] == 4.0
    assert [x['seed'] for x in r['results']['ours']['no_map']['simple']['runs']] == [100, 101]
    assert r['avoidance']['dave']['cone']['rate'] == 0.5


def _hand_report():
    def cell(mean, std):
        return {'n': 3, 'mean': mean, 'std': std, 'runs': [], 'wall_time_s': {'mean': 12.5}}

    return {'config': {'policies': ['ours', 'pilotnet'], 'tasks': ['no_map', 'with_map'],
                       'scenarios': ['simple'], 'runs': 3, 'seed_base': 100,
                       'duration_s': 120.0, 'perception': 'onnx'},
            'results': {'ours': {
                'no_map': {'simple': cell({'driving_length_m': 95.25, 'driving_time_s': 120.0},
                                          {'driving_length_m': 3.5, 'driving_time_s': 0.0})},
                'with_map': {'simple': cell({'interventions': 0.333, 'missed_intersections': 1.0,
                                             'driving_time_s': 80.04},
                                            {'interventions': 0.577, 'missed_intersections': 0.0,
                                             'driving_time_s': 5.0})}}},
            'avoidance': {'five_action': {'box': {'n': 10, 'avoided': 7},
                                          'cone': {'n': 10, 'avoided': 9}}},
            'failed': [{'episode': 'pilotnet_no_map_simple_02', 'errors': ['boom']}]}


def test_markdown_table2_layout_on_hand_made_numbers():
    md = benchmark_report.markdown(_hand_report())
    lines = md.splitlines()
    i = lines.index('## simple scenario')
    assert lines[i + 2] == ('| policy | No Map: length (m) | No Map: time (s) | With Map: '
                            'interventions | With Map: missed intersections | With Map: time (s) |')
    assert lines[i + 4] == ('| ours | 95.2 ± 3.5 | 120.0 ± 0.0 | 0.33 ± 0.58 | 1.00 ± 0.00 '
                            '| 80.0 ± 5.0 |')
    assert lines[i + 5] == '| pilotnet | – | – | – | – | – |'
    assert '| five_action | 7/10 | 9/10 | 80 % |' in lines
    assert '- pilotnet_no_map_simple_02: boom' in lines
    assert '| ours | – | – | – | – | – | – | 95.2 ± 3.5 | 3 | 12.5 |' in lines   # no_map extra


# ------------------------------------------------------------------- the real graph

def test_tiny_run_through_the_real_graph(tmp_path, monkeypatch, tiny_pilotnet):  # noqa: F811
    """ours + sv on the oracle and pilotnet on a tiny model (s = 0.5 on go_forward, 0.2 /
    -0.4 on the turns; v = 0.6), one 5 s episode each over DDS: sane numbers, the report
    files, and --report-only rebuilds the same markdown."""
    monkeypatch.setenv('ROS_DOMAIN_ID', str(eval_domains()))   # the workers' first domain
    out = tmp_path / 'eval'
    rc = main(['evaluate', '--policies', 'ours,sv,pilotnet', '--tasks', 'with_map',
               '--scenarios', 'simple', '--runs', '1', '--duration', '5', '--perception',
               'oracle', '--model', f'pilotnet={tiny_pilotnet}', '--seed-base', '3',
               '--out', str(out)])
    assert rc == 0
    rep = json.loads((out / 'report.json').read_text())
    assert rep['failed'] == [] and rep['episodes'] == 3
    # the tiny pilotnet drives at 0.6 m/s (after the 1 m/s^2 ramp), turning: it leaves the
    # lane, so its numbers differ from the oracle's
    p = rep['results']['pilotnet']['with_map']['simple']['mean']
    assert p['driving_time_s'] == pytest.approx(5.0, abs=0.06)
    assert 1.5 < p['driving_length_m'] < 3.05
    for policy in ('ours', 'sv'):
        c = rep['results'][policy]['with_map']['simple']
        assert c['n'] == 1 and set(evaluate.METRICS) <= set(c['mean'])
        run = c['runs'][0]
        assert run['seed'] == 3 and run['scenario'] == 'simple' and run['task'] == 'with_map'
        assert c['mean']['driving_time_s'] == pytest.approx(5.0, abs=0.06)
        # the oracle drives: 1-5 m in 5 s at up to 1 m/s, on the route, no intervention
        assert 1.0 < c['mean']['driving_length_m'] <= 5.05
        assert c['mean']['interventions'] == 0
        assert 0.0 < c['mean']['route_completion'] < 0.5
        assert c['std']['driving_length_m'] == 0.0
        assert 0 < run['wall_time_s'] < 60
        assert evaluate.stale_transitions(out / 'episodes' / f'{policy}_with_map_simple_00' /
                                          'logs') <= evaluate.MAX_STALE
    fusion_log = (out / 'episodes' / 'sv_with_map_simple_00' / 'logs' /
                  'indicator_fusion.log').read_text()
    assert 'center-only rule' in fusion_log
    md = (out / 'report.md').read_text()
    assert '| ours | – | – | 0.00 ± 0.00 | 0.00 ± 0.00 | 5.0 ± 0.0 |' in md
    assert (out / 'bars.png').stat().st_size > 1000
    (out / 'report.md').unlink()
    assert main(['evaluate', '--report-only', str(out)]) == 0
    assert (out / 'report.md').read_text() == md
    # --resume reuses the finished episodes (no graph starts: their logs stay as they were)
    # and reruns one whose saved world differs
    logs = out / 'episodes' / 'ours_with_map_simple_00' / 'logs' / 'sim_vehicle.log'
    before = logs.stat().st_mtime_ns
    stale = out / 'episodes' / 'sv_with_map_simple_00' / 'result.json'
    stale.write_text(json.dumps({**json.loads(stale.read_text()), 'seed': 99}))
    rc = main(['evaluate', '--policies', 'ours,sv', '--tasks', 'with_map', '--scenarios',
               'simple', '--runs', '1', '--duration', '5', '--perception', 'oracle',
               '--seed-base', '3', '--out', str(out), '--resume'])
    assert rc == 0 and logs.stat().st_mtime_ns == before
    again = json.loads((out / 'report.json').read_text())
    assert again['results']['ours'] == rep['results']['ours']
    assert json.loads(stale.read_text())['seed'] == 3            # rerun on its own world


def test_stale_transitions_flag_a_graph_that_fell_behind(tmp_path):
    """The driver logs 'stopping: stale' on each transition (SupervisedDriver.step); a sound
    lock-stepped episode has one, at its end. Counted over drive_controller and e2e_policy."""
    from multicam_drive.core.controller import STOPPING_LOG

    assert evaluate.STALE_LINE == STOPPING_LOG.format(state='stale') == 'stopping: stale'
    logs = tmp_path / 'logs'
    logs.mkdir()
    assert evaluate.stale_transitions(logs) == 0
    line = '[WARN] [1.0] [drive_controller]: stopping: stale\n'
    (logs / 'drive_controller.log').write_text('[INFO] [0.5] [drive_controller]: enabled\n'
                                               + line)
    assert evaluate.stale_transitions(logs) == 1 <= evaluate.MAX_STALE
    (logs / 'e2e_policy.log').write_text(line.replace('drive_controller', 'e2e_policy') * 3)
    (logs / 'sim_vehicle.log').write_text(line * 9)           # not a driver: not counted
    assert evaluate.stale_transitions(logs) == 4 > evaluate.MAX_STALE


def test_failed_episode_is_retried_then_reported(tmp_path, monkeypatch):
    monkeypatch.setenv('ROS_DOMAIN_ID', str(eval_domains()))
    out = tmp_path / 'eval'
    rc = main(['evaluate', '--policies', 'pilotnet', '--tasks', 'no_map', '--scenarios',
               'simple', '--runs', '1', '--duration', '2', '--model',
               f'pilotnet={tmp_path / "missing.onnx"}', '--out', str(out)])
    assert rc == 1
    rep = json.loads((out / 'report.json').read_text())
    assert rep['results'] == {}
    (f,) = rep['failed']
    assert f['episode'] == 'pilotnet_no_map_simple_00' and len(f['errors']) == 2
    assert 'e2e_policy exited during the episode (exit code 2)' in f['errors'][0]
    assert 'missing.onnx' in f['errors'][0]
    assert '- pilotnet_no_map_simple_00: e2e_policy exited' in (out / 'report.md').read_text()


def test_sigterm_stops_every_graph_and_resume_goes_on(tmp_path, monkeypatch):
    """SIGTERM (or Ctrl-C) in the middle of an episode: exit 130 within seconds, no node left
    running; nothing half-done is saved, so --resume would rerun that episode."""
    import os
    import signal
    import subprocess
    import sys
    import time

    monkeypatch.setenv('ROS_DOMAIN_ID', str(eval_domains()))
    out = tmp_path / 'eval'
    proc = subprocess.Popen(
        [sys.executable, '-m', 'multicam_drive.tools.cli', 'evaluate', '--policies', 'ours',
         '--tasks', 'no_map', '--scenarios', 'simple', '--runs', '2', '--duration', '120',
         '--perception', 'oracle', '--out', str(out)],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        env={**os.environ, 'MUJOCO_GL': 'egl'})
    sim_log = out / 'episodes' / 'ours_no_map_simple_00' / 'logs' / 'sim_vehicle.log'
    deadline = time.monotonic() + 90
    while time.monotonic() < deadline and 'dt 0.05 s' not in (
            sim_log.read_text(errors='replace') if sim_log.is_file() else ''):
        time.sleep(0.2)
    assert proc.poll() is None, proc.communicate()[0]
    time.sleep(2.0)                                  # the episode is under way
    t0 = time.monotonic()
    proc.send_signal(signal.SIGTERM)
    text = proc.communicate(timeout=60)[0]
    assert proc.returncode == 130, text
    assert time.monotonic() - t0 < 30, text
    assert 'interrupted' in text
    left = subprocess.run(['pgrep', '-f', str(out)], capture_output=True, text=True).stdout
    assert left.strip() == '', left                  # every node of both graphs stopped
    assert not list(out.glob('episodes/*/result.json'))


def test_reuse_takes_earlier_runs_except_the_rerun_policies(tmp_path, monkeypatch):
    """--reuse REPORT: the baselines' episodes come from an earlier report.json and are not
    run (pilotnet's model file is missing, so running it would fail the episode)."""
    from multicam_drive.tools.evaluate import plan, plan_avoidance, reuse_results

    run = {'seed': 100, 'scenario': 'simple', 'task': 'no_map', 'driving_length_m': 12.5,
           'driving_time_s': 20.0, 'interventions': 1, 'wall_time_s': 3.0,
           'trajectory': str(tmp_path / 'gone.json')}
    avoid = {'seed': 100, 'scenario': 'simple', 'task': 'avoid', 'avoided': True,
             'obstacle_kind': 'cone', 'obstacle_distance_m': 1.0, 'trajectory': None}
    earlier = {'results': {'pilotnet': {'no_map': {'simple': {'runs': [dict(run, run=0)]}}},
                           'ours': {'no_map': {'simple': {'runs': [dict(run, run=0)]}}}},
               'avoidance': {'dronet': {'cone': {'runs': [dict(avoid, run=0)]}}}}
    eps = plan(['pilotnet', 'ours'], ['no_map'], ['simple'], 1, 100) + \
        plan_avoidance(['dronet'], 1, 100, kinds=['cone'], distances=(1.0, 1.0))
    out = tmp_path / 'o'
    assert reuse_results(earlier, eps, out, rerun={'ours'}) == 2
    got = json.loads((out / 'episodes' / 'pilotnet_no_map_simple_00' / 'result.json').read_text())
    assert got['driving_length_m'] == 12.5 and got['trajectory'] is None   # its file is gone
    assert (out / 'episodes' / 'dronet_avoid_simple_cone_00' / 'result.json').is_file()
    assert not (out / 'episodes' / 'ours_no_map_simple_00').exists()
    assert reuse_results(earlier, eps, out) == 1        # ours now; the others are there
    other_world = plan(['pilotnet'], ['no_map'], ['simple'], 1, 200)
    assert reuse_results(earlier, other_world, out) == 0

    (tmp_path / 'earlier.json').write_text(json.dumps(earlier))
    monkeypatch.setenv('ROS_DOMAIN_ID', str(eval_domains()))
    out2 = tmp_path / 'o2'
    rc = main(['evaluate', '--policies', 'pilotnet', '--tasks', 'no_map', '--scenarios',
               'simple', '--runs', '1', '--model', f'pilotnet={tmp_path / "missing.onnx"}',
               '--reuse', str(tmp_path / 'earlier.json'), '--out', str(out2)])
    assert rc == 0
    rep = json.loads((out2 / 'report.json').read_text())
    cell = rep['results']['pilotnet']['no_map']['simple']
    assert cell['mean']['driving_length_m'] == 12.5 and rep['failed'] == []
    assert rep['config']['reused_from'] == str(tmp_path / 'earlier.json')
    rc = main(['evaluate', '--policies', 'pilotnet', '--tasks', 'no_map', '--runs', '1',
               '--reuse', str(tmp_path / 'earlier.json'), '--rerun', 'bogus', '--out',
               str(out2)])
    assert rc == 2
