"""`multicam-drive evaluate`: the closed-loop benchmark (the paper's Table II) over the node
graphs of :func:`multicam_drive.graph.eval_graph`.

For every policy x task x scenario, ``--runs`` episodes on worlds ``--seed-base + i``, each a
lock-stepped simulator + the policy's nodes as separate processes over DDS, on its own
ROS_DOMAIN_ID (``--workers`` episodes at a time). Each episode's metrics come from
sim_vehicle's ``metrics_path``, its trajectory from ``trajectory_path``. A failed episode
(a node died, no metrics, past its wall-time limit, or a graph that fell behind the
lock-stepped simulator) is retried once, then reported in ``failed`` (never silently
dropped). ``--avoidance`` adds the avoidance-rate test (task
avoid: ``--avoid-runs`` per obstacle kind, distances spread over 1-2 m).

Writes OUT/report.json, OUT/report.md, OUT/bars.png, OUT/trajectories/*.png
(multicam_drive.tools.benchmark_report) and OUT/episodes/<id>/ (metrics, trajectory, node logs);
``--report-only OUT`` rebuilds the report from OUT/report.json. ``--reuse REPORT`` takes
every planned episode that an earlier report.json holds (same policy, world, task) from it,
except the ``--rerun`` policies: rerun one policy, keep the committed baselines.
"""
from __future__ import annotations

import argparse
import json
import os
import queue
import shlex
import signal
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

from multicam_drive import graph
from multicam_drive.core.controller import STOPPING_LOG
from multicam_drive.sim.domain import add_domain_arguments
from multicam_drive.tools.demo import STOP_TIMEOUT_S, parse_params, ros_params_file

TASKS = ('no_map', 'with_map')
SCENARIOS = ('simple', 'complex')
# the metrics aggregated per cell (sim_vehicle's episode metrics keys)
METRICS = ('driving_length_m', 'driving_time_s', 'interventions', 'missed_intersections',
           'route_completion', 'collisions_per_km', 'centerline_deviation_m',
           'heading_deviation_deg', 'wrong_lane_s', 'wrong_lane_passing_s',
           'wrong_lane_junction_s', 'wrong_lane_drift_s')


def _avoid_constants() -> tuple[tuple[str, ...], tuple[float, float]]:
    from multicam_drive.sim import world

    return world.AVOID_KINDS, world.AVOID_DISTANCE_RANGE


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``multicam-drive evaluate``."""
    parser.add_argument('--policies', default=','.join(graph.EVAL_POLICIES),
                        help=f'comma list of {", ".join(graph.EVAL_POLICIES)} (default all)')
    parser.add_argument('--tasks', default=','.join(TASKS))
    parser.add_argument('--scenarios', default=','.join(SCENARIOS))
    parser.add_argument('--runs', type=int, default=10, help='episodes per cell (default 10)')
    parser.add_argument('--seed-base', type=int, default=100,
                        help='run i uses world seed SEED_BASE + i (default 100)')
    parser.add_argument('--workers', type=int, default=2, help='episodes in parallel')
    parser.add_argument('--ray', metavar='ADDRESS', default=None,
                        help='run the episodes as Ray tasks (multicam_drive.tools.ray_pool): '
                        'auto (the cluster this machine joined), local (a Ray instance '
                        'started here) or a cluster address; --workers = episodes in flight')
    parser.add_argument('--ray-cpus', type=float, default=1.0,
                        help='--ray: CPUs each episode task reserves on its worker (default 1)')
    parser.add_argument('--duration', type=float, default=120.0,
                        help='episode limit in simulated seconds (default 120)')
    parser.add_argument('--avoidance', action='store_true',
                        help='also run the avoidance-rate test (task avoid)')
    parser.add_argument('--distractors', action='store_true',
                        help='every episode on its seed\'s distractor world: extra lane-like '
                        'lines, bright road edges, shadows, patches, passing cars, a '
                        'reflection on the vehicle (sim.world.distract_world)')
    add_domain_arguments(parser)
    parser.add_argument('--avoid-policies', default=None, metavar='LIST',
                        help='policies of the avoidance test (default: --policies)')
    parser.add_argument('--avoid-runs', type=int, default=10,
                        help='avoidance episodes per obstacle kind (default 10)')
    parser.add_argument('--no-benchmark', action='store_true',
                        help='skip the Table II episodes (with --avoidance: only that test)')
    parser.add_argument('--perception', choices=('onnx', 'oracle'), default='onnx',
                        help='oracle: ours/sv on the exact labels, e2e on the simulator\'s '
                        'route command (a test of the harness, not a result)')
    parser.add_argument('--model', action='append', default=[], metavar='POLICY=FILE',
                        help='e2e model file for a policy (default models/weights/'
                        'e2e_<policy>.onnx; repeatable)')
    parser.add_argument('--threads', type=int, default=1, help='ONNX Runtime threads per node')
    parser.add_argument('--params', default=None, metavar='FILE',
                        help="ROS params file (default config/sim.yaml; '' for none)")
    parser.add_argument('--param', action='append', default=[], metavar='PROC.NAME=VALUE',
                        help='extra node parameter (repeatable)')
    parser.add_argument('--episode-timeout', type=float, default=0.0,
                        help='wall seconds per episode before it counts as failed '
                        '(default 60 + 20 x duration)')
    parser.add_argument('--out', default='eval_out', help='output folder (default eval_out)')
    parser.add_argument('--report-only', metavar='DIR', default=None,
                        help='rebuild the report of DIR/report.json and exit')
    parser.add_argument('--resume', action='store_true',
                        help='reuse every episode of OUT that already finished with the same '
                        'policy, world seed, scenario and task (an interrupted or extended run '
                        'goes on where it stopped)')
    parser.add_argument('--reuse', metavar='REPORT', default=None,
                        help="take each episode that has no result in OUT from this earlier "
                        "report.json where it holds the same policy, world seed, scenario and "
                        "task (e.g. docs/benchmark/report.json: rerun only your policy "
                        "against the committed baselines)")
    parser.add_argument('--rerun', default='', metavar='LIST',
                        help='policies --reuse never takes from REPORT: they run')
    parser.add_argument('--label', default='', metavar='NAME|POLICY=NAME,...',
                        help='report the (one) policy, or each POLICY named, under NAME: its '
                        'episodes and cells, so a run with --param (e.g. ours with another '
                        'perception setting) sits next to the plain policy in a --merge')
    parser.add_argument('--merge', nargs='+', default=[], metavar='DIR',
                        help='with --report-only OUT: OUT/report.json is written from the '
                        "reports of these runs (their cells side by side, each run's "
                        'configuration kept under merged_from)')
    parser.add_argument('--json', action='store_true', help='print report.json to stdout')


# ------------------------------------------------------------------- episodes

@dataclass
class Episode:
    """One episode to run: a cell (policy, task, scenario) and a run index."""

    policy: str
    task: str
    scenario: str
    run: int
    seed: int
    obstacle_kind: str = ''
    obstacle_distance: float = 0.0
    distractors: bool = False
    label: str = ''              # the name it is reported under (default: the policy)
    domain: str = 'default'      # the world's look (sim.domain)
    rig: str = ''                # the rig file's absolute path ('' = the simulated rig)

    @property
    def name(self) -> str:
        return self.label or self.policy

    @property
    def id(self) -> str:
        extra = f'_{self.obstacle_kind}' if self.obstacle_kind else ''
        return f'{self.name}_{self.task}_{self.scenario}{extra}_{self.run:02d}'


class EpisodeError(RuntimeError):
    pass


# set on Ctrl-C: every running episode stops its graph, no queued one starts
STOPPING = threading.Event()
# lock-step falls behind on a loaded machine: a frame slower than sim_vehicle's
# lockstep_timeout steps the world with a zero command, the driver's inputs age past its
# timeout in sim time, and from then on its watchdog zeros step the world while perception
# lags (an episode that overlapped another graph on 2 cores: 1354 stale transitions, 29.9 m
# in 120 s). A sound episode has one, when the simulator stops at its end.
MAX_STALE = 3
STALE_LINE = STOPPING_LOG.format(state='stale')


def stale_transitions(logs: Path) -> int:
    """How often the episode's driver (drive_controller or e2e_policy) went stale."""
    n = 0
    for name in ('drive_controller', 'e2e_policy'):
        path = logs / f'{name}.log'
        if path.is_file():
            n += path.read_text(errors='replace').count(STALE_LINE)
    return n


def plan(policies, tasks, scenarios, runs: int, seed_base: int, distractors: bool = False
         ) -> list[Episode]:
    """The Table II episodes, run index first: a run cut short (Ctrl-C, then ``--resume``
    later) has the same number of runs in every cell so far."""
    return [Episode(p, t, s, i, seed_base + i, distractors=distractors) for i in range(runs)
            for p in policies for t in tasks for s in scenarios]


def plan_avoidance(policies, runs: int, seed_base: int, kinds=None, distances=None
                   ) -> list[Episode]:
    """``runs`` avoid-task episodes per policy and obstacle kind, distances evenly spread
    over the task's range (1-2 m)."""
    k_default, d_range = _avoid_constants()
    kinds = k_default if kinds is None else kinds
    lo, hi = d_range if distances is None else distances
    ds = np.linspace(lo, hi, runs) if runs > 1 else np.array([(lo + hi) / 2])
    return [Episode(p, 'avoid', 'simple', i, seed_base + i, k, round(float(ds[i]), 3))
            for p in policies for k in kinds for i in range(runs)]


def run_episode(cfg: graph.EvalConfig, work: Path, domain_id: int, timeout_s: float) -> dict:
    """Run one episode; its metrics dict (+ ``trajectory`` path, ``wall_time_s``).
    Raises EpisodeError naming what failed (the group is always stopped)."""
    work.mkdir(parents=True, exist_ok=True)
    for name in ('metrics.jsonl', 'trajectory.json'):
        (work / name).unlink(missing_ok=True)
    specs = graph.eval_graph(cfg)
    env = graph.ros_env({**os.environ, 'ROS_DOMAIN_ID': str(domain_id)})
    group = graph.ProcessGroup(work / 'logs', env)
    sim = specs[-1]
    try:
        # all at once: the simulator holds its first frame until the policy's camera topics
        # are matched (wait_subscribers), and the nodes subscribe once their models load
        for s in specs:
            group.start(s)
        t_sim = time.monotonic()
        while sim.name not in group.exited():
            if (dead := group.unexpected_exit((sim.name,))) is not None:
                name, rc = dead
                raise EpisodeError(f'{name} exited during the episode (exit code {rc}): '
                                   f'{group.tail(name, 3)}')
            if time.monotonic() - t_sim > timeout_s:
                raise EpisodeError(f'episode not done after {timeout_s:g} wall s')
            if STOPPING.is_set():
                raise EpisodeError('interrupted')
            time.sleep(0.2)
        wall = time.monotonic() - t_sim
        rc = group.procs[sim.name].returncode
        if rc != 0:
            raise EpisodeError(f'sim_vehicle failed (exit code {rc}): {group.tail(sim.name, 3)}')
    except graph.StartError as exc:
        raise EpisodeError(str(exc)) from None
    finally:
        group.stop(timeout=STOP_TIMEOUT_S)
    lines = (work / 'metrics.jsonl').read_text().splitlines() \
        if (work / 'metrics.jsonl').is_file() else []
    if not lines:
        raise EpisodeError('sim_vehicle wrote no episode metrics')
    if (stale := stale_transitions(work / 'logs')) > MAX_STALE:
        raise EpisodeError(f'the graph fell behind the lock-stepped simulator: its driver went '
                           f'stale {stale} times (is another job sharing the cores?)')
    m = json.loads(lines[-1])
    m['wall_time_s'] = round(wall, 2)
    m['trajectory'] = str(work / 'trajectory.json') \
        if (work / 'trajectory.json').is_file() else None
    (work / 'result.json').write_text(json.dumps(m) + '\n')
    return m


def same_world(ep: Episode, m: dict) -> bool:
    """Do the metrics ``m`` come from ``ep``'s world (seed, scenario, task, distractors or
    not, look and rig; avoid: obstacle kind and distance)?"""
    same = (m.get('seed'), m.get('scenario'), m.get('task'), bool(m.get('distractors')),
            m.get('domain', 'default'), m.get('rig_file', '')) == \
        (ep.seed, ep.scenario, ep.task, ep.distractors, ep.domain, ep.rig)
    if ep.task == 'avoid':
        same = same and m.get('obstacle_kind') == ep.obstacle_kind and \
            abs(float(m.get('obstacle_distance_m') or 0.0) - ep.obstacle_distance) < 1e-6
    return same


def finished_result(ep: Episode, work: Path) -> dict | None:
    """The saved result of an episode that already ran with ``ep``'s world, or None."""
    try:
        m = json.loads((work / 'result.json').read_text())
    except (OSError, ValueError):
        return None
    return m if same_world(ep, m) else None


def reuse_results(report: dict, episodes: list[Episode], out: Path,
                  rerun: set[str] = frozenset()) -> int:
    """Write ``out/episodes/<id>/result.json`` for every episode of ``episodes`` (policy
    not in ``rerun``) that has no result there yet and whose run ``report`` (an earlier
    report.json) holds for the same world; ``finished_result`` then takes them as done. The
    trajectory is kept only where its file still exists. Returns how many were written."""
    by_id: dict[str, dict] = {}
    for policy, tasks in (report.get('results') or {}).items():
        for task, cells in tasks.items():
            for scenario, cell in cells.items():
                for r in cell.get('runs', []):
                    by_id[Episode(policy, task, scenario, r['run'], r['seed']).id] = r
    for policy, kinds in (report.get('avoidance') or {}).items():
        for kind, cell in kinds.items():
            for r in cell.get('runs', []):
                by_id[Episode(policy, 'avoid', r['scenario'], r['run'], r['seed'], kind).id] = r
    n = 0
    for ep in episodes:
        work = out / 'episodes' / ep.id
        m = by_id.get(ep.id)
        if ep.policy in rerun or m is None or not same_world(ep, m) or \
                finished_result(ep, work) is not None:
            continue
        m = dict(m)
        if m.get('trajectory') and not Path(m['trajectory']).is_file():
            m['trajectory'] = None
        work.mkdir(parents=True, exist_ok=True)
        (work / 'result.json').write_text(json.dumps(m) + '\n')
        n += 1
    return n


# ------------------------------------------------------------------- aggregation

def mean_std(values) -> tuple[float | None, float | None]:
    """Mean and sample standard deviation (ddof 1; 0 for one value) of the non-None values;
    (None, None) when there are none."""
    v = np.asarray([x for x in values if x is not None], dtype=np.float64)
    if v.size == 0:
        return None, None
    return float(v.mean()), float(v.std(ddof=1)) if v.size > 1 else 0.0


def aggregate(runs: list[dict], keys=METRICS) -> dict:
    """One cell: mean and std of each metric over its runs, the runs themselves."""
    mean, std = {}, {}
    for k in keys:
        mean[k], std[k] = mean_std(r.get(k) for r in runs)
    walls = [r['wall_time_s'] for r in runs if r.get('wall_time_s') is not None]
    return {'n': len(runs), 'mean': mean, 'std': std, 'runs': runs,
            'wall_time_s': {'mean': mean_std(walls)[0], 'total': float(sum(walls))}}


def avoidance_summary(runs: list[dict]) -> dict:
    """Avoidance rate (share of runs with ``avoided``), the failures by cause
    (``avoid_failure``, multicam_drive.sim.drive_metrics; runs recorded before the split
    count as ``unknown``) and the runs."""
    ok = [bool(r.get('avoided')) for r in runs]
    causes: dict[str, int] = {}
    for r in runs:
        if not r.get('avoided'):
            c = r.get('avoid_failure') or 'unknown'
            causes[c] = causes.get(c, 0) + 1
    return {'n': len(runs), 'avoided': int(sum(ok)), 'failures': causes,
            'rate': float(np.mean(ok)) if ok else None, 'runs': runs}


def build_results(done: dict[str, dict], episodes: list[Episode]) -> dict:
    """``results[policy][task][scenario]`` cells (and ``avoidance[policy][kind]``) from the
    finished episodes (episode id -> metrics)."""
    results: dict = {}
    avoid: dict = {}
    for ep in episodes:
        m = done.get(ep.id)
        if m is None:
            continue
        row = {'run': ep.run, 'seed': ep.seed, **m}
        if ep.task == 'avoid':
            row['obstacle_distance'] = ep.obstacle_distance
            avoid.setdefault(ep.name, {}).setdefault(ep.obstacle_kind, []).append(row)
        else:
            results.setdefault(ep.name, {}).setdefault(ep.task, {}).setdefault(
                ep.scenario, []).append(row)
    return {
        'results': {p: {t: {s: aggregate(r) for s, r in ts.items()} for t, ts in tasks.items()}
                    for p, tasks in results.items()},
        'avoidance': {p: {k: avoidance_summary(r) for k, r in kinds.items()}
                      for p, kinds in avoid.items()},
    }


def merge_reports(reports: list[dict], sources: list[str]) -> dict:
    """One report of several runs' reports (each a report.json): their cells side by side,
    the policies in run order; a policy two runs share must come from one of them (name the
    other with --label). ``config`` is the first run's, with every run's configuration and
    ``source`` under ``merged_from``."""
    out = {'config': dict(reports[0].get('config', {})), 'results': {}, 'avoidance': {},
           'failed': [], 'retried': [], 'episodes': 0, 'wall_time_s': 0.0}
    policies: list[str] = []
    for rep, src in zip(reports, sources):
        for key in ('results', 'avoidance'):
            for policy, cells in (rep.get(key) or {}).items():
                if policy in out[key]:
                    raise ValueError(f'{src}: {policy} is in two of the merged reports '
                                     '(run one of them with --label)')
                out[key][policy] = cells
        for policy in rep.get('config', {}).get('policies') or rep.get('results', {}):
            if policy not in policies:
                policies.append(policy)
        out['failed'] += rep.get('failed', [])
        out['retried'] += rep.get('retried', [])
        out['episodes'] += int(rep.get('episodes', 0))
        out['wall_time_s'] += float(rep.get('wall_time_s', 0.0))
    out['config']['policies'] = policies
    out['config']['merged_from'] = [{'source': src, **rep.get('config', {})}
                                    for rep, src in zip(reports, sources)]
    return out


# ------------------------------------------------------------------- the command

def _split(text: str, allowed: tuple[str, ...], what: str) -> list[str]:
    items = [x.strip() for x in text.split(',') if x.strip()]
    bad = [x for x in items if x not in allowed]
    if bad or not items:
        raise ValueError(f'--{what}: {", ".join(bad) or "(empty)"} not among '
                         f'{", ".join(allowed)}')
    return items


def _models(items: list[str]) -> dict[str, str]:
    out = {}
    for item in items:
        name, sep, path = item.partition('=')
        if not sep or name not in graph.E2E_POLICIES or not path:
            raise ValueError(f'--model {item!r}: expected POLICY=FILE with POLICY one of '
                             f'{", ".join(graph.E2E_POLICIES)}')
        out[name] = str(Path(path).resolve())
    return out


def _labels(text: str, policies: list[str]) -> dict[str, str]:
    """--label: ``NAME`` (the run has one policy) or ``POLICY=NAME,...`` -> {policy: name};
    a name is no policy's and names one policy."""
    if not text:
        return {}
    if '=' not in text:
        if len(policies) != 1:
            raise ValueError('--label NAME names the run of ONE policy; with more, '
                             'POLICY=NAME,...')
        text = f'{policies[0]}={text}'
    out = {}
    for item in text.split(','):
        policy, _, name = (x.strip() for x in item.partition('='))
        if policy not in policies or not name or name in graph.EVAL_POLICIES or \
                name in out.values():
            raise ValueError(f'--label {item!r}: POLICY must be one this run evaluates, NAME '
                             "new (no policy's, no other label's)")
        out[policy] = name
    return out


def run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from multicam_drive.tools import benchmark_report

    if args.report_only:
        out = Path(args.report_only)
        try:
            if args.merge:
                rep = merge_reports([json.loads((Path(d) / 'report.json').read_text())
                                     for d in args.merge], args.merge)
                out.mkdir(parents=True, exist_ok=True)
                (out / 'report.json').write_text(json.dumps(rep, indent=2) + '\n')
            rep = json.loads((out / 'report.json').read_text())
        except (OSError, ValueError) as exc:
            print(f'error: {exc}', file=sys.stderr)
            return 1
        benchmark_report.write_all(rep, out)
        print(benchmark_report.markdown(rep) if not args.json else json.dumps(rep, indent=2))
        return 0
    try:
        policies = _split(args.policies, graph.EVAL_POLICIES, 'policies')
        tasks = _split(args.tasks, TASKS, 'tasks')
        scenarios = _split(args.scenarios, SCENARIOS, 'scenarios')
        avoid_policies = policies if args.avoid_policies is None else \
            _split(args.avoid_policies, graph.EVAL_POLICIES, 'avoid-policies')
        models = _models(args.model)
        rerun = set(_split(args.rerun, graph.EVAL_POLICIES, 'rerun')) if args.rerun else set()
        extra = parse_params(args.param)
        if args.runs < 1 or args.workers < 1 or args.duration <= 0:
            raise ValueError('--runs, --workers and --duration must be positive')
        labels = _labels(args.label, sorted(set(policies) | set(avoid_policies)))
        if args.merge:
            raise ValueError('--merge needs --report-only OUT')
    except ValueError as exc:
        print(f'error: {exc}', file=sys.stderr)
        return 2
    out = Path(args.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    try:
        params_file = ros_params_file(args.params, out / 'logs')
    except graph.ConfigError as exc:
        print(f'error: {exc}', file=sys.stderr)
        return 2
    episodes = [] if args.no_benchmark else plan(policies, tasks, scenarios, args.runs,
                                                 args.seed_base, args.distractors)
    if args.avoidance:
        episodes += [replace(ep, distractors=args.distractors) for ep in
                     plan_avoidance(avoid_policies, args.avoid_runs, args.seed_base)]
    rig = str(Path(args.rig).resolve()) if args.rig else ''
    episodes = [replace(ep, label=labels.get(ep.policy, ''), domain=args.domain, rig=rig)
                for ep in episodes]
    timeout_s = args.episode_timeout or 60.0 + 20.0 * args.duration
    if args.reuse:
        try:
            earlier = json.loads(Path(args.reuse).read_text())
        except (OSError, ValueError) as exc:
            print(f'error: --reuse {args.reuse}: {exc}', file=sys.stderr)
            return 2
        n = reuse_results(earlier, episodes, out, rerun)
        print(f'evaluate: {n} episodes taken from {args.reuse}', file=sys.stderr)

    def config(ep: Episode) -> graph.EvalConfig:
        work = out / 'episodes' / ep.id
        cfg = graph.EvalConfig(
            policy=ep.policy, seed=ep.seed, scenario=ep.scenario, task=ep.task,
            duration=args.duration if ep.task != 'avoid' else 0.0, perception=args.perception,
            model=models.get(ep.policy, ''), threads=args.threads,
            metrics_path=str(work / 'metrics.jsonl'),
            trajectory_path=str(work / 'trajectory.json'), params_file=params_file,
            obstacle_kind=ep.obstacle_kind, obstacle_distance=ep.obstacle_distance,
            distractors=ep.distractors, domain=ep.domain, rig_file=ep.rig)
        names = {s.name for s in graph.eval_graph(cfg)}
        # --param PROC.NAME=VALUE applies to the graphs that have PROC
        cfg.extra_params = {p: dict(v) for p, v in extra.items() if p in names}
        return cfg

    try:
        procs = set()
        for ep in episodes:                     # every graph builds before anything starts
            procs |= {s.name for s in graph.eval_graph(config(ep))}
        unknown = sorted(set(extra) - procs)
        if unknown:
            raise ValueError(f'--param: no process {unknown[0]!r} in any graph '
                             f'(have: {", ".join(sorted(procs))})')
    except ValueError as exc:
        print(f'error: {exc}', file=sys.stderr)
        return 2
    runner = run_episode
    if args.ray:
        from multicam_drive.tools import ray_pool

        try:
            runner = ray_pool.EpisodeRunner(ray_pool.connect(args.ray), args.ray_cpus, STOPPING,
                                            run_episode, EpisodeError)
        except ray_pool.RayError as exc:
            print(f'error: {exc}', file=sys.stderr)
            return 2
    base = int(graph.ros_env()['ROS_DOMAIN_ID'])
    domains: queue.Queue[int] = queue.Queue()
    for i in range(args.workers):
        domains.put((base - 1 + i) % 100 + 1)

    def attempt(ep: Episode) -> tuple[Episode, dict | None, list[str]]:
        errors = []
        if (args.resume or args.reuse) and \
                (m := finished_result(ep, out / 'episodes' / ep.id)) is not None:
            return ep, m, errors
        for _ in range(2):                      # one retry
            if STOPPING.is_set():
                return ep, None, [*errors, 'interrupted']
            d = domains.get()
            try:
                return ep, runner(config(ep), out / 'episodes' / ep.id, d,
                                  timeout_s), errors
            except EpisodeError as exc:
                errors.append(str(exc))
            finally:
                domains.put(d)
        return ep, None, errors

    t0 = time.monotonic()
    done: dict[str, dict] = {}
    failed: list[dict] = []
    retried: list[dict] = []
    print(f'evaluate: {len(episodes)} episodes, {args.workers} at a time, ROS_DOMAIN_ID '
          f'{base}..; {out}', file=sys.stderr)
    STOPPING.clear()

    def _terminate(signum, frame):              # SIGTERM (a job manager) stops like Ctrl-C
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, _terminate)
    pool = ThreadPoolExecutor(max_workers=args.workers)
    try:
        with tqdm(total=len(episodes), unit='episode', desc='evaluate') as bar:
            futures = [pool.submit(attempt, ep) for ep in episodes]
            for fut in as_completed(futures):
                ep, m, errors = fut.result()
                if m is None:
                    failed.append({'episode': ep.id, **asdict(ep), 'errors': errors})
                    tqdm.write(f'FAILED {ep.id} (after a retry): {errors[-1]}', file=sys.stderr)
                else:
                    done[ep.id] = m
                    if errors:
                        retried.append({'episode': ep.id, 'errors': errors})
                bar.update(1)
    except KeyboardInterrupt:
        STOPPING.set()                          # running graphs stop, queued episodes skip
        pool.shutdown(wait=True, cancel_futures=True)
        print('interrupted: every episode graph stopped; --resume goes on from here',
              file=sys.stderr)
        return 130
    finally:
        signal.signal(signal.SIGTERM, previous)
    pool.shutdown()
    rep = {
        'config': {'policies': [labels.get(p, p) for p in policies],
                   'labels': labels, 'tasks': tasks, 'scenarios': scenarios,
                   'runs': args.runs, 'seed_base': args.seed_base, 'duration_s': args.duration,
                   'workers': args.workers, 'ray': args.ray, 'perception': args.perception,
                   'avoidance': bool(args.avoidance), 'avoid_runs': args.avoid_runs,
                   'distractors': bool(args.distractors),
                   'domain': args.domain, 'rig_file': rig,
                   'avoid_policies': avoid_policies if args.avoidance else [],
                   'reused_from': args.reuse, 'rerun': sorted(rerun),
                   'mode': 'lockstep', 'models': models,
                   'command_line': shlex.join(sys.argv)},
        **build_results(done, episodes),
        'failed': failed, 'retried': retried,
        'episodes': len(episodes), 'wall_time_s': round(time.monotonic() - t0, 2),
    }
    (out / 'report.json').write_text(json.dumps(rep, indent=2) + '\n')
    benchmark_report.write_all(rep, out)
    if args.json:
        print(json.dumps(rep, indent=2))
    else:
        print(benchmark_report.markdown(rep))
        print(f'wrote {out}/report.json, report.md, bars.png, trajectories/')
    return 1 if failed else 0
