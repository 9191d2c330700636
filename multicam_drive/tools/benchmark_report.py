"""The closed-loop benchmark's report from ``report.json`` (``multicam-drive evaluate``):
OUT/report.md (the paper's Table II layout per scenario, lane keeping, the extra metrics, the
avoidance rates and failure causes, failed episodes), OUT/bars.png, OUT/lane_keeping.png
(wrong-lane time by cause, stacked per policy, and centerline deviation) and
OUT/trajectories/<scenario>_<task>.png (one seed of each cell, every policy's path over the
world map). ROS-free; rebuilt from the JSON alone with ``multicam-drive evaluate
--report-only OUT``.
"""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from multicam_drive.tools import demo_report as report
from multicam_drive.tools.trajectory import read_trajectory

# Table II: (task, metric, header)
TABLE2_COLUMNS = (('no_map', 'driving_length_m', 'No Map: length (m)'),
                  ('no_map', 'driving_time_s', 'No Map: time (s)'),
                  ('with_map', 'interventions', 'With Map: interventions'),
                  ('with_map', 'missed_intersections', 'With Map: missed intersections'),
                  ('with_map', 'driving_time_s', 'With Map: time (s)'))
EXTRA_METRICS = (('route_completion', 'route completion', 3),
                 ('collisions_per_km', 'collisions / km', 2),
                 ('centerline_deviation_m', 'centerline dev. (m)', 3),
                 ('heading_deviation_deg', 'heading dev. (deg)', 2),
                 ('wrong_lane_s', 'wrong lane (s)', 2),
                 ('interventions', 'interventions', 2),
                 ('driving_length_m', 'length (m)', 1))
DIGITS = {'driving_length_m': 1, 'driving_time_s': 1, 'interventions': 2,
          'missed_intersections': 2}
# the wrong-lane split (multicam_drive.sim.drive_metrics): (cause, run key, label, colour)
WRONG_LANE_SPLIT = (('passing', 'wrong_lane_passing_s', 'passing an obstacle', '#4c9be8'),
                    ('junction', 'wrong_lane_junction_s', 'in a junction', '#f2b134'),
                    ('drift', 'wrong_lane_drift_s', 'drift', '#d9534f'))
AVOID_FAILURES = ('seen_late', 'wrong_side', 'lost_while_passing', 'too_little', 'stopped',
                  'unknown')
# BGR colours per policy for the trajectory plots (and matplotlib's cycle for the bars)
COLOURS = [(40, 40, 255), (255, 120, 0), (0, 200, 0), (0, 200, 255), (255, 0, 200),
           (200, 200, 0), (120, 60, 200), (0, 0, 0)]


def pm(mean, std, digits: int = 2) -> str:
    """``mean ± std`` (``–`` for no value)."""
    if mean is None:
        return '–'
    return f'{mean:.{digits}f} ± {0.0 if std is None else std:.{digits}f}'


def _cell(rep: dict, policy: str, task: str, scenario: str) -> dict | None:
    return rep.get('results', {}).get(policy, {}).get(task, {}).get(scenario)


def _policies(rep: dict) -> list[str]:
    return list(rep.get('config', {}).get('policies') or rep.get('results', {}))


def _scenarios(rep: dict) -> list[str]:
    return list(rep.get('config', {}).get('scenarios') or ('simple', 'complex'))


def _tasks(rep: dict) -> list[str]:
    return list(rep.get('config', {}).get('tasks') or ('no_map', 'with_map'))


def table2(rep: dict, scenario: str) -> str:
    """The Table II block of one scenario: rows = policies."""
    head = '| policy | ' + ' | '.join(h for _, _, h in TABLE2_COLUMNS) + ' |'
    lines = [head, '|' + '---|' * (len(TABLE2_COLUMNS) + 1)]
    for p in _policies(rep):
        cells = []
        for task, key, _ in TABLE2_COLUMNS:
            c = _cell(rep, p, task, scenario)
            cells.append(pm(c['mean'].get(key), c['std'].get(key), DIGITS[key]) if c else '–')
        lines.append(f'| {p} | ' + ' | '.join(cells) + ' |')
    return '\n'.join(lines)


def extra_table(rep: dict, task: str, scenario: str) -> str:
    """The other metrics of one task and scenario, with the run count and wall time."""
    cols = [h for _, h, _ in EXTRA_METRICS] + ['runs', 'wall s / episode']
    lines = ['| policy | ' + ' | '.join(cols) + ' |', '|' + '---|' * (len(cols) + 1)]
    for p in _policies(rep):
        c = _cell(rep, p, task, scenario)
        if c is None:
            continue
        cells = [pm(c['mean'].get(k), c['std'].get(k), d) for k, _, d in EXTRA_METRICS]
        w = (c.get('wall_time_s') or {}).get('mean')
        cells += [str(c['n']), '–' if w is None else f'{w:.1f}']
        lines.append(f'| {p} | ' + ' | '.join(cells) + ' |')
    return '\n'.join(lines)


def avoidance_table(rep: dict) -> str:
    """Avoidance rate per policy (rows) and obstacle kind (columns)."""
    av = rep.get('avoidance') or {}
    kinds = sorted({k for per in av.values() for k in per})
    lines = ['| policy | ' + ' | '.join(kinds) + ' | all |', '|' + '---|' * (len(kinds) + 2)]
    for p, per in av.items():
        cells, ok, n = [], 0, 0
        for k in kinds:
            c = per.get(k)
            if c is None:
                cells.append('–')
                continue
            cells.append(f'{c["avoided"]}/{c["n"]}')
            ok, n = ok + c['avoided'], n + c['n']
        cells.append(f'{100.0 * ok / n:.0f} %' if n else '–')
        lines.append(f'| {p} | ' + ' | '.join(cells) + ' |')
    return '\n'.join(lines)


def lane_split(cell: dict) -> dict:
    """A cell's wrong-lane time by cause, from its runs: ``n_split`` runs carry the split
    (episodes recorded before it have the total only, and are never given an invented one);
    ``split`` the mean seconds per cause over those runs (None without any), ``total`` the
    mean total over every run, ``centerline`` the mean centerline deviation."""
    runs = cell.get('runs') or []
    with_split = [r for r in runs if all(r.get(k) is not None
                                         for _, k, _, _ in WRONG_LANE_SPLIT)]
    split = None
    if with_split:
        split = {c: float(np.mean([r[k] for r in with_split]))
                 for c, k, _, _ in WRONG_LANE_SPLIT}
    total = cell.get('mean', {}).get('wrong_lane_s')
    return {'n': cell.get('n', len(runs)), 'n_split': len(with_split), 'split': split,
            'total': total, 'total_std': cell.get('std', {}).get('wrong_lane_s'),
            'centerline': cell.get('mean', {}).get('centerline_deviation_m'),
            'centerline_std': cell.get('std', {}).get('centerline_deviation_m')}


def lane_table(rep: dict, task: str, scenario: str) -> str:
    """Wrong-lane seconds per episode by cause and the centerline deviation, rows = policies.
    A cell whose episodes predate the split shows its total only."""
    cols = ['wrong lane (s)'] + [f'{lab} (s)' for _, _, lab, _ in WRONG_LANE_SPLIT] + \
        ['centerline dev. (m)', 'runs with split']
    lines = ['| policy | ' + ' | '.join(cols) + ' |', '|' + '---|' * (len(cols) + 1)]
    for p in _policies(rep):
        c = _cell(rep, p, task, scenario)
        if c is None:
            continue
        ls = lane_split(c)
        if ls['split'] is None:
            parts = ['total only'] * len(WRONG_LANE_SPLIT)
        else:
            parts = [f'{ls["split"][cause]:.2f}' for cause, _, _, _ in WRONG_LANE_SPLIT]
        cells = [pm(ls['total'], ls['total_std'], 2), *parts,
                 pm(ls['centerline'], ls['centerline_std'], 3), f'{ls["n_split"]}/{ls["n"]}']
        lines.append(f'| {p} | ' + ' | '.join(cells) + ' |')
    return '\n'.join(lines)


def avoidance_failure_table(rep: dict) -> str:
    """Failed avoidance runs per policy by cause (multicam_drive.sim.drive_metrics; runs
    recorded before the split: unknown)."""
    av = rep.get('avoidance') or {}
    lines = ['| policy | failed | ' + ' | '.join(AVOID_FAILURES) + ' |',
             '|' + '---|' * (len(AVOID_FAILURES) + 2)]
    for p, per in av.items():
        counts = dict.fromkeys(AVOID_FAILURES, 0)
        for c in per.values():
            for r in c.get('runs', []):
                if not r.get('avoided'):
                    why = r.get('avoid_failure') or 'unknown'
                    counts[why if why in counts else 'unknown'] += 1
        lines.append(f'| {p} | {sum(counts.values())} | '
                     + ' | '.join(str(counts[k]) for k in AVOID_FAILURES) + ' |')
    return '\n'.join(lines)


def _once(seen: set[str], name: str) -> str | None:
    """``name`` the first time (a legend entry), None after."""
    new = name not in seen
    seen.add(name)
    return name if new else None


def lane_keeping_png(rep: dict, path: str | Path) -> bool:
    """Wrong-lane seconds per episode by cause (stacked bars per policy; a cell without the
    split: one grey "total only" bar) over the centerline deviation per policy, one column
    per task and scenario. False (nothing written) without Table II results."""
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    policies = _policies(rep)
    panels = [(t, s) for t in _tasks(rep) for s in _scenarios(rep)
              if any(_cell(rep, p, t, s) for p in policies)]
    if not panels:
        return False
    fig, axes = plt.subplots(2, len(panels), figsize=(3.6 * len(panels), 6.0), squeeze=False)
    x = np.arange(len(policies))
    for col, (task, sc) in enumerate(panels):
        top, bottom = axes[0, col], axes[1, col]
        labelled: set[str] = set()
        for i, p in enumerate(policies):
            c = _cell(rep, p, task, sc)
            if c is None:
                continue
            ls = lane_split(c)
            if ls['split'] is None:
                if ls['total'] is not None:
                    top.bar(i, ls['total'], 0.7, color='#bbbbbb', hatch='//',
                            label=_once(labelled, 'total only'))
            else:
                base = 0.0
                for cause, _, lab, colour in WRONG_LANE_SPLIT:
                    v = ls['split'][cause]
                    top.bar(i, v, 0.7, bottom=base, color=colour, label=_once(labelled, lab))
                    base += v
            if ls['centerline'] is not None:
                bottom.bar(i, ls['centerline'], 0.7, yerr=ls['centerline_std'] or 0.0,
                           capsize=2, color='#5a5a8c')
        top.set_title(f'{task}, {sc}: wrong lane (s / episode)', fontsize=9)
        bottom.set_title('centerline deviation (m)', fontsize=9)
        for ax in (top, bottom):
            ax.set_xticks(x, policies, rotation=45, ha='right', fontsize=7)
        if top.get_legend_handles_labels()[0]:
            top.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return True


def markdown(rep: dict) -> str:
    cfg = rep.get('config', {})
    out = ['# Closed-loop benchmark (Table II)', '']
    if rep.get('results'):
        out += [f'{cfg.get("runs", "?")} runs per cell (world seeds '
                f'{cfg.get("seed_base", "?")}+i), {cfg.get("duration_s", "?")} s episodes, '
                f'lock-stepped simulation, perception {cfg.get("perception", "?")}; mean ± '
                'standard deviation (ddof 1) over the runs.', '']
    if cfg.get('perception') == 'oracle':
        out += ['**Oracle run** (exact labels / the simulator\'s route command): a test of '
                'the harness, not a result.', '']
    if cfg.get('domain', 'default') != 'default' or cfg.get('rig_file'):
        out += [f'Simulator domain **{cfg.get("domain", "default")}** (multicam_drive.sim.'
                f'domain), rig {cfg.get("rig_file") or "the simulated one"}.', '']
    if rep.get('results'):
        for sc in _scenarios(rep):
            out += [f'## {sc} scenario', '', table2(rep, sc), '']
        out += ['## Lane keeping', '',
                'Wrong-lane seconds per episode by cause (multicam_drive.sim.drive_metrics: '
                'passing an obstacle that blocks the lane within 4 m ahead to 2 m behind, '
                'inside a junction square grown by 1 m, drift: the rest) and the centerline '
                'deviation; episodes recorded before the split show the total only '
                '(lane_keeping.png).', '']
        for task in _tasks(rep):
            for sc in _scenarios(rep):
                if any(_cell(rep, p, task, sc) for p in _policies(rep)):
                    out += [f'### {task}, {sc}', '', lane_table(rep, task, sc), '']
        out += ['## Other metrics', '']
        for task in _tasks(rep):
            for sc in _scenarios(rep):
                out += [f'### {task}, {sc}', '', extra_table(rep, task, sc), '']
    if rep.get('avoidance'):
        out += ['## Avoidance rate (task avoid, obstacle 1-2 m ahead)', '',
                avoidance_table(rep), '', 'Failed runs by cause (seen late: no swerve before '
                'the gap fell below 0.5 m; wrong side: swerved toward the side with less room; '
                'lost while passing: hit it alongside; too little: hit its front after an '
                'early swerve; stopped: no collision, never passed; unknown: recorded before '
                'the split):', '', avoidance_failure_table(rep), '']
    failed = rep.get('failed') or []
    out += ['## Failed episodes', '']
    out += [f'- {f["episode"]}: {f["errors"][-1] if f.get("errors") else "?"}'
            for f in failed] or ['none']
    if rep.get('retried'):
        out += ['', f'{len(rep["retried"])} episode(s) succeeded on the retry: '
                + ', '.join(r['episode'] for r in rep['retried'])]
    if rep.get('wall_time_s') is not None:
        out += ['', f'{rep.get("episodes", "?")} episodes in {rep["wall_time_s"]:.0f} wall s '
                f'({cfg.get("workers", "?")} at a time).']
    return '\n'.join(out) + '\n'


def bars_png(rep: dict, path: str | Path) -> None:
    """Grouped bar chart of the Table II columns: one panel per column, a bar group per
    scenario, one bar per policy, error bars = std."""
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    policies, scenarios = _policies(rep), _scenarios(rep)
    fig, axes = plt.subplots(1, len(TABLE2_COLUMNS), figsize=(4 * len(TABLE2_COLUMNS), 3.6))
    width = 0.8 / max(len(policies), 1)
    for ax, (task, key, title) in zip(axes, TABLE2_COLUMNS):
        for i, p in enumerate(policies):
            means, stds = [], []
            for sc in scenarios:
                c = _cell(rep, p, task, sc)
                m = c['mean'].get(key) if c else None
                means.append(np.nan if m is None else m)
                stds.append(0.0 if not c or c['std'].get(key) is None else c['std'][key])
            ax.bar(np.arange(len(scenarios)) + (i - (len(policies) - 1) / 2) * width, means,
                   width, yerr=stds, label=p, capsize=2)
        ax.set_xticks(np.arange(len(scenarios)), scenarios)
        ax.set_title(title, fontsize=9)
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _runs_of(rep: dict, policy: str, task: str, scenario: str) -> list[dict]:
    c = _cell(rep, policy, task, scenario)
    return c['runs'] if c else []


def trajectory_plots(rep: dict, out_dir: str | Path) -> list[Path]:
    """OUT/trajectories/<scenario>_<task>.png: one seed of each cell, every policy's path
    (that seed) over its world map, with a legend. The seed is the one with the most readable
    trajectories (ties: the lowest run index), so a report merged from several calls whose
    older trajectory files are gone still draws every policy it can. Returns the files."""
    out_dir = Path(out_dir) / 'trajectories'
    written = []
    for task in _tasks(rep):
        for sc in _scenarios(rep):
            by_seed: dict[int, list] = {}
            order: dict[int, int] = {}
            for p in _policies(rep):
                for run in _runs_of(rep, p, task, sc):
                    order[run['seed']] = min(order.get(run['seed'], run['run']), run['run'])
                    traj = read_trajectory(Path(run['trajectory'])) \
                        if run.get('trajectory') else None
                    if traj is not None and len(traj) >= 2:
                        by_seed.setdefault(run['seed'], []).append((p, traj[:, 1:3]))
            if not by_seed:
                continue
            seed = min(by_seed, key=lambda sd: (-len(by_seed[sd]), order[sd]))
            paths = by_seed[seed]
            img = report.world_map(seed, sc, task)[:, :, ::-1].copy()     # BGR
            n = img.shape[0]
            for i, (p, xy) in enumerate(paths):
                pts = np.round(report.to_px(xy, n)).astype(np.int32)
                colour = COLOURS[i % len(COLOURS)]
                cv2.polylines(img, [pts], False, colour, 2, cv2.LINE_AA)
                y = 18 + 18 * i
                cv2.rectangle(img, (8, y - 10), (20, y), colour, -1)
                cv2.putText(img, p, (26, y), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1,
                            cv2.LINE_AA)
            cv2.putText(img, f'{sc} / {task}, seed {seed}', (8, n - 8),
                        cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
            out_dir.mkdir(parents=True, exist_ok=True)
            f = out_dir / f'{sc}_{task}.png'
            cv2.imwrite(str(f), img)
            written.append(f)
    return written


def write_all(rep: dict, out_dir: str | Path) -> None:
    """report.md, bars.png and lane_keeping.png (when there are Table II results) and the
    trajectory plots."""
    out_dir = Path(out_dir)
    (out_dir / 'report.md').write_text(markdown(rep))
    if rep.get('results'):
        bars_png(rep, out_dir / 'bars.png')
        lane_keeping_png(rep, out_dir / 'lane_keeping.png')
        trajectory_plots(rep, out_dir)
