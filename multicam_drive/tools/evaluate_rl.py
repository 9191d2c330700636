"""`multicam-drive evaluate-rl`: seed 004's evaluation (Tables 6.1-6.3) of the PPO lane
policies in the lane gym (``multicam_drive.sim.lane_gym``).

Each policy drives ``--seconds`` (20 s = 600 steps) from ``--starts`` start poses (episodes
0..N-1 of the world: a start edge and direction each, no perturbation) on one held-out world
of each family (``--world-seed``; training uses seeds 0..7), through its ONNX file and
``PolicyRuntime.run_state`` exactly as ``e2e_policy`` runs it (the action's mean, the state
carried from frame to frame). An episode that leaves the road ends there (the crash reward is
in its cumulative reward). Per episode: cumulative reward, heading deviation (deg, mean
|error|), centerline deviation (m, mean |offset| from the right lane's centre), speed (m/s,
mean), time in the wrong lane (s), driven distance (m), driven lane distance (m, the speed
along the lane integrated), steps; per policy the inference time per step (ms,
preprocessing + ONNX Runtime on one thread). ``--baselines`` drives center-camera supervised
baselines of ``core.e2e`` (e.g. pilotnet, five_action) on the same episodes through their own
laws, and ``expert`` the privileged lane-centre controller (the gym's pose, no camera).

Writes OUT/eval.json (every episode, the summaries, Table 6.1's parameter counts) and
OUT/table.md (mean +- 2 std, as the seed's tables); episodes are appended to
OUT/episodes.jsonl as they finish, so an interrupted run keeps what it measured.
"""
from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import numpy as np

METRICS = (('reward', 'cumulative reward [-]', 1), ('heading_deg', 'heading deviation [deg]', 2),
           ('centerline_m', 'centerline deviation [m]', 2), ('speed', 'speed [m/s]', 2),
           ('wrong_lane_s', 'in wrong lane [s]', 2), ('distance_m', 'driven distance [m]', 2),
           ('lane_distance_m', 'driven lane distance [m]', 2))


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from multicam_drive.core.e2e import RL_POLICIES

    parser.add_argument('--policies', default=','.join(RL_POLICIES),
                        help=f'comma list of {", ".join(RL_POLICIES)}')
    parser.add_argument('--model', action='append', default=[], metavar='POLICY=PATH',
                        help='ONNX file of a policy (default models/weights/e2e_<policy>.onnx; '
                        'repeatable)')
    parser.add_argument('--baselines', default='', help='comma list of center-camera '
                        'supervised policies (pilotnet, dronet, five_action, alvinn) and/or '
                        'expert, driven on the same episodes')
    parser.add_argument('--families', default='easy,hard')
    parser.add_argument('--starts', type=int, default=10, help='start poses per family')
    parser.add_argument('--seconds', type=float, default=20.0)
    parser.add_argument('--world-seed', type=int, default=100,
                        help='the held-out world of each family')
    parser.add_argument('--threads', type=int, default=1, help='ONNX Runtime threads')
    parser.add_argument('--out', required=True, help='output folder')
    parser.add_argument('--runs', default='', help='comma list of train-rl output folders: '
                        'their learning curves in one figure (OUT/learning_curves.png) and '
                        'budgets (OUT/budget.md)')
    parser.add_argument('--curves-only', action='store_true',
                        help='only the --runs figure and budgets, no episodes')


class _Onnx:
    """A policy as e2e_policy runs it: preprocess, ONNX step (with state), branch, law."""

    def __init__(self, name: str, path, threads: int):
        from multicam_drive.core import e2e
        from multicam_drive.models.runtime import PolicyRuntime
        from multicam_drive.sim import lane_gym as G

        self.name, self.e2e = name, e2e
        self.rt = PolicyRuntime(path, threads, expected_policy=name)
        self.law = e2e.make_law(name, v_max=G.V_MAX, max_yaw_rate=G.YAW_RATE_MAX, dt=G.DT)
        self.rl = name in e2e.RL_POLICIES

    def reset(self) -> None:
        self.state = self.rt.zero_state()
        self.law.reset()

    def act(self, raw: np.ndarray, env) -> tuple[tuple[float, float] | np.ndarray, float]:
        """(wheel action (RL) or (v, w) (a supervised law), inference ms)."""
        t0 = time.perf_counter()
        x = self.e2e.preprocess(self.name, [raw])
        if self.rt.state_names:
            out, self.state = self.rt.run_state(x, self.state)
            out = out[0]
        else:
            out = self.rt.run(x)
        ms = (time.perf_counter() - t0) * 1e3
        row = self.e2e.branch(out, None)
        if self.rl:
            return np.asarray(row, np.float64), ms
        return self.law.step(row), ms


class _Expert:
    """The privileged reference: steer back to the lane centre from the gym's pose."""

    rl = False

    def reset(self) -> None:
        pass

    def act(self, raw, env):
        lat, err, _ = env.lane_pose()
        w = float(np.clip(-1.5 * lat - 2.5 * err, -1.5, 1.5))
        return (0.6, w), 0.0


def run_episode(policy, env, family: str, world_seed: int, episode: int, steps: int) -> dict:
    from multicam_drive.core import e2e
    from multicam_drive.sim import lane_gym as G

    policy.reset()
    raw, info = env.reset(options={'family': family, 'world_seed': world_seed,
                                   'episode': episode})
    rec = {'reward': 0.0, 'heading': [], 'lat': [], 'speed': [], 'wrong': 0, 'lane_m': 0.0,
           'ms': []}
    terminated = False
    n = 0
    while n < steps:
        n += 1
        a, ms = policy.act(raw, env)
        if n > 1:          # the first call of an episode also warms the session's caches
            rec['ms'].append(ms)
        if policy.rl:
            raw, r, terminated, _, info = env.step(a)
        else:        # a supervised law's (v, w): the wheel action that gives it
            v, w = a
            left = v / G.V_MAX - w / (2 * G.YAW_RATE_MAX)
            right = v / G.V_MAX + w / (2 * G.YAW_RATE_MAX)
            raw, r, terminated, _, info = env.step(np.array([2 * left - 1, 2 * right - 1]))
        rec['reward'] += r
        rec['heading'].append(abs(info['heading_err_rad']))
        rec['lat'].append(abs(info['lat_m']))
        rec['speed'].append(info['speed'])
        rec['wrong'] += int(info['wrong_lane'])
        rec['lane_m'] += info['lane_speed'] * G.DT
        if terminated:
            break
    m = env.sim.metrics()
    del e2e
    return {'family': family, 'world_seed': world_seed, 'episode': episode, 'steps': n,
            'left_road': bool(terminated), 'reward': round(rec['reward'], 3),
            'heading_deg': round(math.degrees(float(np.mean(rec['heading']))), 3),
            'centerline_m': round(float(np.mean(rec['lat'])), 4),
            'speed': round(float(np.mean(rec['speed'])), 4),
            'wrong_lane_s': round(rec['wrong'] * G.DT, 3),
            'distance_m': round(float(m['driving_length_m']), 3),
            'lane_distance_m': round(rec['lane_m'], 3),
            'infer_ms': round(float(np.mean(rec['ms'])), 4) if policy.rl or rec['ms'] else None,
            'infer_ms_all': [round(x, 4) for x in rec['ms']]}


def summarise(episodes: list[dict]) -> dict:
    """{family: {metric: [mean, 2 std]}} (+ inference ms over every step, + runs left the
    road)."""
    out: dict[str, dict] = {}
    for fam in sorted({e['family'] for e in episodes}):
        eps = [e for e in episodes if e['family'] == fam]
        s = {k: [float(np.mean([e[k] for e in eps])), 2 * float(np.std([e[k] for e in eps]))]
             for k, _, _ in METRICS}
        ms = [x for e in eps for x in e.get('infer_ms_all', [])]
        if ms:
            s['infer_ms'] = [float(np.mean(ms)), 2 * float(np.std(ms))]
        s['left_road'] = sum(e['left_road'] for e in eps)
        s['runs'] = len(eps)
        out[fam] = s
    return out


def table_md(summary: dict, params: dict, meta: dict) -> str:
    names = list(summary)
    fams = sorted({f for s in summary.values() for f in s})
    lines = [f'Seed 004\'s evaluation in the lane gym: {meta["starts"]} start poses x '
             f'{meta["seconds"]:g} s on world {meta["world_seed"]} of each family '
             '(mean +- 2 std).', '',
             '| metric | map | ' + ' | '.join(names) + ' |',
             '|---|---|' + '---|' * len(names)]
    for key, label, nd in METRICS:
        for fam in fams:
            cells = [f'{summary[n][fam][key][0]:.{nd}f} +- {summary[n][fam][key][1]:.{nd}f}'
                     if fam in summary[n] else '-' for n in names]
            lines.append(f'| {label} | {fam} | ' + ' | '.join(cells) + ' |')
    for fam in fams:
        cells = [f'{summary[n][fam]["left_road"]} / {summary[n][fam]["runs"]}'
                 if fam in summary[n] else '-' for n in names]
        lines.append(f'| left the road (runs) | {fam} | ' + ' | '.join(cells) + ' |')
    lines += ['', '| inference per step [ms] | map | ' + ' | '.join(names) + ' |',
              '|---|---|' + '---|' * len(names)]
    for fam in fams:
        cells = [f'{summary[n][fam]["infer_ms"][0]:.2f} +- {summary[n][fam]["infer_ms"][1]:.2f}'
                 if fam in summary[n] and 'infer_ms' in summary[n][fam] else '-'
                 for n in names]
        lines.append(f'| inference | {fam} | ' + ' | '.join(cells) + ' |')
    if params:
        lines += ['', '| parameters | ' + ' | '.join(params) + ' |',
                  '|---|' + '---|' * len(params),
                  '| total = learnable | ' + ' | '.join(f'{v / 1e6:.3f} M'
                                                       for v in params.values()) + ' |']
    return '\n'.join(lines) + '\n'


def learning_curves(runs: list[Path], out: Path) -> str:
    """The runs' mean episode reward against env steps in one figure; returns the budget
    table (markdown): env steps, wall and process CPU time, best mean episode reward."""
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(10, 3.4))
    lines = ['| policy | env steps | wall (s) | CPU (s) | best mean episode reward (last 20) |',
             '|---|---|---|---|---|']
    for run_dir in runs:
        hist = json.loads((run_dir / 'history.json').read_text())
        name = run_dir.name
        s = [h['steps'] for h in hist]
        for a, key in zip(ax, ('mean_reward', 'mean_length')):
            a.plot(s, [h[key] if h[key] is not None else np.nan for h in hist], label=name)
        best = max((h['mean_reward'] for h in hist if h['mean_reward'] is not None),
                   default=float('nan'))
        lines.append(f'| {name} | {hist[-1]["steps"]} | {hist[-1]["wall_s"]:.0f} | '
                     f'{sum(h["cpu_s"] for h in hist):.0f} | {best:.1f} |')
    ax[0].set_ylabel('mean episode reward (last 20)')
    ax[1].set_ylabel('mean episode length (steps)')
    for a in ax:
        a.set_xlabel('env steps')
        a.legend()
    fig.tight_layout()
    fig.savefig(out / 'learning_curves.png', dpi=90)
    plt.close(fig)
    md = '\n'.join(lines) + '\n'
    (out / 'budget.md').write_text(md)
    return md


def run(args) -> int:
    from multicam_drive.core import e2e
    from multicam_drive.models.runtime import default_policy_path
    from multicam_drive.sim import lane_gym as G

    names = [p for p in args.policies.split(',') if p]
    baselines = [p for p in args.baselines.split(',') if p]
    for p in names:
        if p not in e2e.RL_POLICIES:
            raise SystemExit(f'evaluate-rl: unknown policy {p!r} (one of '
                             f'{", ".join(e2e.RL_POLICIES)})')
    for p in baselines:
        if p != 'expert' and (p not in e2e.SUPERVISED_POLICIES
                              or e2e.SPECS[p].cameras != ('center',)):
            raise SystemExit(f'evaluate-rl: baseline {p!r} is not a center-camera policy')
    models = dict(m.split('=', 1) for m in args.model)
    fams = [f for f in args.families.split(',') if f]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if args.runs:
        print(learning_curves([Path(r) for r in args.runs.split(',') if r], out))
    if args.curves_only:
        return 0
    steps = int(round(args.seconds * G.FPS))
    params = {}
    try:
        from multicam_drive.models.rl_policies import NAMES, make_policy, parameter_counts
        kinds = {v: k for k, v in NAMES.items()}
        params = {n: parameter_counts(make_policy(kinds[n]))[0] for n in names}
    except ImportError:        # torch absent (a robot install): no Table 6.1
        pass
    env = G.LaneFollowEnv('easy', seeds=[args.world_seed], perturb_start=False,
                          max_steps=steps)
    log = (out / 'episodes.jsonl').open('a')
    episodes: dict[str, list[dict]] = {}
    meta = {'starts': args.starts, 'seconds': args.seconds, 'world_seed': args.world_seed,
            'families': fams, 'steps_per_s': G.FPS}
    try:
        for name in names + baselines:
            pol = _Expert() if name == 'expert' else _Onnx(
                name, models.get(name) or default_policy_path(name), args.threads)
            for fam in fams:
                for ep in range(args.starts):
                    r = run_episode(pol, env, fam, args.world_seed, ep, steps)
                    r['policy'] = name
                    episodes.setdefault(name, []).append(r)
                    log.write(json.dumps({k: v for k, v in r.items() if k != 'infer_ms_all'})
                              + '\n')
                    log.flush()
                    print(f'{name} {fam} {ep}: reward {r["reward"]:.1f}, {r["steps"]} steps, '
                          f'{r["infer_ms"]:.2f} ms', flush=True)
            # after each policy: a long run cut short keeps the tables of those it finished
            md = _write(out, episodes, params, meta)
    finally:
        log.close()
        env.close()
    print(md)
    return 0


def _write(out: Path, episodes: dict, params: dict, meta: dict) -> str:
    summary = {n: summarise(e) for n, e in episodes.items()}
    slim = {n: [{k: v for k, v in e.items() if k != 'infer_ms_all'} for e in eps]
            for n, eps in episodes.items()}
    (out / 'eval.json').write_text(json.dumps({'config': meta, 'parameters': params,
                                               'summary': summary, 'episodes': slim},
                                              indent=1))
    md = table_md(summary, {n: v for n, v in params.items() if n in summary}, meta)
    (out / 'table.md').write_text(md)
    return md
