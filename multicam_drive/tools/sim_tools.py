"""`multicam-drive sim`: simulator tools ``snapshot | bench | expert-check``.

- ``snapshot --seed S --scenario X --out F.png``: the three cameras side by side with their
  bottom-pixel labels drawn, the route-map crop, and a top-down map (vehicle, obstacles, route).
- ``bench [--json] [--steps N]``: lock-stepped ``SimEnv.step`` rate with three RGB +
  three segmentation renders and all labels: ``{"sim_steps_per_s": ...}``.
- ``expert-check --seeds 20 --scenario X --task with_map [--policy expert|straight] [--json]``:
  full episodes on seeds 0..N-1 and their metrics table (mean row last); ``--task avoid
  --obstacle-kind K --obstacle-distance D`` runs the avoid task (the mean row counts
  ``avoided`` episodes).
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time

import numpy as np

from multicam_drive.sim.env import METRIC_KEYS, TASKS
from multicam_drive.sim.world import AVOID_KINDS


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest='sim_command', metavar='<sim command>')
    p = sub.add_parser('snapshot', help='cameras + labels + top-down map to a PNG')
    p.add_argument('--seed', type=int, default=0)
    p.add_argument('--scenario', choices=('simple', 'complex'), default='simple')
    p.add_argument('--out', required=True)
    p.add_argument('--steps', type=int, default=60,
                   help='expert steps (0.05 s) to drive before the picture')
    p.add_argument('--width', type=int, default=160)
    p.add_argument('--height', type=int, default=128)
    p.add_argument('--distractors', action='store_true',
                   help="the seed's distractor world (sim.world.distract_world)")
    from multicam_drive.sim.domain import add_domain_arguments

    add_domain_arguments(p)
    p.set_defaults(_sim=_snapshot)
    p = sub.add_parser('bench', help='lock-stepped simulator steps per second')
    p.add_argument('--steps', type=int, default=400)
    p.add_argument('--seed', type=int, default=0)
    p.add_argument('--scenario', choices=('simple', 'complex'), default='complex')
    p.add_argument('--width', type=int, default=160)
    p.add_argument('--height', type=int, default=128)
    p.add_argument('--json', action='store_true')
    p.set_defaults(_sim=_bench)
    p = sub.add_parser('expert-check', help='run a policy over many seeds; metrics table')
    p.add_argument('--seeds', type=int, default=20, help='number of seeds (0..N-1 + --seed0)')
    p.add_argument('--seed0', type=int, default=0)
    p.add_argument('--scenario', choices=('simple', 'complex', 'both'), default='simple')
    p.add_argument('--task', choices=TASKS, default='with_map')
    p.add_argument('--obstacle-kind', choices=AVOID_KINDS, default='box', help='task avoid')
    p.add_argument('--obstacle-distance', type=float, default=1.5,
                   help='task avoid: free gap ahead of the robot, 1-2 m')
    p.add_argument('--policy', choices=('expert', 'straight'), default='expert')
    p.add_argument('--json', action='store_true')
    p.add_argument('--json-out', help='also write the JSON report to this file')
    p.set_defaults(_sim=_expert_check)


def run(args: argparse.Namespace) -> int:
    fn = getattr(args, '_sim', None)
    if fn is None:
        print('usage: multicam-drive sim {snapshot,bench,expert-check} ...', file=sys.stderr)
        return 2
    return int(fn(args) or 0)


# ----------------------------------------------------------------------------- snapshot
def snapshot_image(seed: int, scenario: str, steps: int = 60, width: int = 160,
                   height: int = 128, distractors: bool = False, domain: str = 'default',
                   rig: str = '') -> np.ndarray:
    """The snapshot picture (RGB uint8) of ``seed``'s world after ``steps`` expert steps:
    bottom-pixel labels in red (magenta where an obstacle ends the free space), the center
    camera's lane-marking label (``lane_u``) as green dots."""
    import cv2

    from multicam_drive.core.camera import CAMERA_NAMES
    from multicam_drive.core.rig import load_rig
    from multicam_drive.sim.env import COMMANDS, SimEnv
    from multicam_drive.sim.expert import Expert

    env = SimEnv(seed, scenario, task='with_map', width=width, height=height,
                 distractors=distractors, domain=domain,
                 cameras=load_rig(rig) if rig else None)
    try:
        ex = Expert()
        obs = env.reset()
        for _ in range(steps):
            if obs.done:
                break
            v, om = ex.act(env)
            obs = env.step(v, om, 0.05)
        scale = max(1, int(round(320 / width)))
        tiles = []
        for k, name in enumerate(CAMERA_NAMES):
            im = cv2.resize(obs.images[name], (width * scale, height * scale),
                            interpolation=cv2.INTER_NEAREST)
            pts = np.stack([np.arange(width) * scale + scale // 2,
                            obs.bottom[k].astype(np.int64) * scale + scale // 2], 1)
            cv2.polylines(im, [pts.astype(np.int32)], False, (255, 0, 0), 2)
            for x, y in pts[obs.obstacle_cols[k].astype(bool)]:
                cv2.circle(im, (int(x), int(y)), max(scale // 2, 1), (255, 0, 255), -1)
            if name == 'center':
                for r, u in zip(env.lane_rows[::4], obs.lane_u[::4]):
                    if np.isfinite(u):
                        cv2.circle(im, (int(u * scale + scale / 2), r * scale + scale // 2),
                                   max(scale // 2, 1) + 1, (0, 255, 0), -1)
            cv2.line(im, (0, height * scale // 4), (width * scale, height * scale // 4),
                     (255, 255, 0), 1)
            tag = f'{name}  intersection={int(obs.intersection[k])}'
            cv2.putText(im, tag, (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (255, 255, 255), 2)
            tiles.append(im)
        top_row = np.concatenate(tiles, 1)
        wtot = top_row.shape[1]
        hmap = 540
        td = env.top_down(px_per_m=hmap / env.world.size)
        td = cv2.resize(td, (hmap, hmap), interpolation=cv2.INTER_AREA)
        rm = cv2.resize(obs.route_map * 255, (250, 250), interpolation=cv2.INTER_NEAREST)
        rm = np.stack([rm] * 3, -1)
        panel = np.full((hmap, wtot - hmap, 3), 30, np.uint8)
        panel[10:260, 10:260] = rm
        cam = env.cams['center']
        lines = [f'seed {seed}  scenario {scenario}  t={obs.time:.1f}s  domain {domain}',
                 f'cameras {cam.mount_height_m:g} m high, {cam.hfov_deg:.0f} deg FOV, yaws '
                 f"+-{env.cams['left'].yaw_deg:g} deg",
                 f'command: {COMMANDS[obs.command]}',
                 f'steering label: {obs.steering:+.3f}',
                 f'speed {obs.twist[0]:.2f} m/s  yaw rate {obs.twist[1]:+.2f} rad/s',
                 'red: bottom pixels (magenta: obstacle), green: lane_u',
                 'yellow: H/4 line' + ('; distractor world' if distractors else ''),
                 'map: route cyan, goal magenta, robot blue,',
                 '  obstacles orange, pedestrians yellow, cars purple']
        for i, t in enumerate(lines):
            cv2.putText(panel, t, (10, 290 + 26 * i), cv2.FONT_HERSHEY_SIMPLEX, 0.5,
                        (230, 230, 230), 1)
        bottom_row = np.concatenate([td, panel], 1)
        return np.concatenate([top_row, bottom_row], 0)
    finally:
        env.close()


def _snapshot(args: argparse.Namespace) -> int:
    import cv2

    img = snapshot_image(args.seed, args.scenario, args.steps, args.width, args.height,
                         args.distractors, args.domain, args.rig)
    if not cv2.imwrite(args.out, cv2.cvtColor(img, cv2.COLOR_RGB2BGR)):
        print(f'sim snapshot: could not write {args.out}', file=sys.stderr)
        return 1
    print(f'wrote {args.out} ({img.shape[1]}x{img.shape[0]})')
    return 0


# ----------------------------------------------------------------------------- bench
def bench(steps: int = 400, seed: int = 0, scenario: str = 'complex', width: int = 160,
          height: int = 128) -> dict:
    """Time lock-stepped ``SimEnv.step`` (renders + labels + contacts) under the expert."""
    from multicam_drive.sim.env import SimEnv
    from multicam_drive.sim.expert import Expert

    env = SimEnv(seed, scenario, task='with_map', width=width, height=height)
    try:
        ex = Expert()
        env.reset()
        times = []
        episode = 0
        for _ in range(steps):
            v, om = ex.act(env)
            t0 = time.perf_counter()
            obs = env.step(v, om, 0.05)
            times.append(time.perf_counter() - t0)
            if obs.done:
                episode += 1
                env.reset(episode)
        t = np.array(times[min(10, len(times) // 10):])
        return {'sim_steps_per_s': round(float(1.0 / t.mean()), 2),
                'step_ms_mean': round(float(t.mean() * 1e3), 3),
                'step_ms_p95': round(float(np.percentile(t, 95) * 1e3), 3),
                'steps': steps, 'width': width, 'height': height, 'cameras': 3,
                'scenario': scenario}
    finally:
        env.close()


def _bench(args: argparse.Namespace) -> int:
    r = bench(args.steps, args.seed, args.scenario, args.width, args.height)
    if args.json:
        print(json.dumps(r))
    else:
        print(f"sim_steps_per_s {r['sim_steps_per_s']}  (mean {r['step_ms_mean']} ms, "
              f"p95 {r['step_ms_p95']} ms per step, 3 cameras {r['width']}x{r['height']})")
    return 0


# ----------------------------------------------------------------------------- expert-check
def run_episode(seed: int, scenario: str, task: str, policy: str, **kw) -> dict:
    """One full episode without rendering (metrics do not depend on the cameras); ``kw``
    goes to SimEnv (obstacle_kind, obstacle_distance for task avoid)."""
    from multicam_drive.sim.env import SimEnv
    from multicam_drive.sim.expert import Expert, StraightPolicy

    env = SimEnv(seed, scenario, task=task, render=False, **kw)
    pol = Expert() if policy == 'expert' else StraightPolicy()
    obs = env.reset()
    while not obs.done:
        v, om = pol.act(env)
        obs = env.step(v, om, 0.05)
    return env.metrics()


def summarize(rows: list[dict]) -> dict:
    """Mean of each metric key over episodes (None values skipped)."""
    out = {}
    for k in METRIC_KEYS:
        vals = [r[k] for r in rows if r.get(k) is not None]
        out[k] = round(float(np.mean(vals)), 4) if vals else None
    out['episodes'] = len(rows)
    out['goal_reached'] = sum(bool(r.get('goal_reached')) for r in rows)
    if any('avoided' in r for r in rows):
        out['avoided'] = sum(bool(r.get('avoided')) for r in rows)
    return out


def _expert_check(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    scenarios = ('simple', 'complex') if args.scenario == 'both' else (args.scenario,)
    report = {'policy': args.policy, 'task': args.task, 'scenarios': {}}
    for sc in scenarios:
        rows = []
        for s in tqdm(range(args.seed0, args.seed0 + args.seeds), desc=f'{sc} {args.policy}',
                      unit='episode', file=sys.stderr):
            kw = dict(obstacle_kind=args.obstacle_kind,
                      obstacle_distance=args.obstacle_distance) if args.task == 'avoid' else {}
            rows.append(run_episode(s, sc, args.task, args.policy, **kw))
        report['scenarios'][sc] = {'episodes': rows, 'mean': summarize(rows)}
    if args.json_out:
        with open(args.json_out, 'w') as f:
            json.dump(report, f, indent=1)
    if args.json:
        print(json.dumps(report))
        return 0
    short = {'driving_length_m': 'len_m', 'driving_time_s': 'time_s', 'interventions': 'interv',
             'missed_intersections': 'missed', 'route_completion': 'route',
             'collisions_per_km': 'coll/km', 'centerline_deviation_m': 'dev_m',
             'heading_deviation_deg': 'head_deg', 'wrong_lane_s': 'wrong_s',
             'min_clearance_m': 'clear_m'}
    for sc, rep in report['scenarios'].items():
        print(f'\n{args.policy} policy, {args.task}, {sc} scenario')
        print('seed  ' + ' '.join(f'{short[k]:>8}' for k in METRIC_KEYS))
        for r in rep['episodes'] + [dict(rep['mean'], seed='mean')]:
            cells = []
            for k in METRIC_KEYS:
                v = r.get(k)
                cells.append(f'{"-":>8}' if v is None or (isinstance(v, float) and
                                                        math.isnan(v)) else f'{v:8.3g}')
            print(f'{str(r["seed"]):>4}  ' + ' '.join(cells))
        if 'avoided' in rep['mean']:
            print(f"avoided {rep['mean']['avoided']} of {rep['mean']['episodes']} "
                  f'({args.obstacle_kind} at {args.obstacle_distance} m)')
    return 0
