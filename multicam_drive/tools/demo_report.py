"""The demo's outputs from a recording (ROS-free): report.json, report.md, trajectory.png,
run.mp4.

A recording is what ``multicam_drive.drive_nodes.sim.demo_recorder`` writes: ``recording.json``
(per-stamp
indicators with their publish times, camera receive times, every cmd_vel with its publish and
receive times, odometry, route commands, perception inference times, the episode metrics)
and ``frames.npz`` (every n-th camera triple as JPEG with its bottom-pixel rows).

Latency (``latency_ms_p50/p99``): for each camera frame, wall time from its receipt (the
recorder's receive timestamp of ``center/image_raw``) to the publish time of the first
cmd_vel published after the frame's ``indicators`` message (the command that answers it).
"""
from __future__ import annotations

import bisect
import json
import math
from pathlib import Path

import cv2
import numpy as np

from multicam_drive.core.camera import CAMERA_NAMES

BRANCH_NAMES = ('keep', 'avoid', 'navigate')
PX_PER_M = 12.0


# ------------------------------------------------------------------- numbers

def load_recording(out_dir: str | Path) -> dict:
    """``recording.json`` of a run (with ``{}`` where it is missing)."""
    p = Path(out_dir) / 'recording.json'
    return json.loads(p.read_text()) if p.is_file() else {}


def percentile(values, q: float) -> float | None:
    """The q-th percentile (0..100) or None for no values."""
    v = np.asarray([x for x in values if x is not None and math.isfinite(x)], np.float64)
    return None if v.size == 0 else float(np.percentile(v, q))


def answers(rec: dict) -> dict[int, tuple[float, float, float, float]]:
    """stamp -> (latency_ms, v, w, cmd publish ns): for each indicators message, the first
    cmd_vel published after it."""
    cmds = sorted(rec.get('cmd_vel', []))
    src = [c[0] for c in cmds]
    rx = {int(k): v for k, v in rec.get('image_rx_ns', {}).items()}
    out = {}
    for k, (ind_src, _) in rec.get('indicators', {}).items():
        s = int(k)
        i = bisect.bisect_left(src, ind_src)
        if i >= len(cmds):
            continue
        c_src, _, v, w = cmds[i]
        lat = (c_src - rx[s]) * 1e-6 if s in rx else float('nan')
        if not 0 <= lat < 5000:
            lat = float('nan')
        out[s] = (lat, v, w, c_src)
    return out


def latencies_ms(rec: dict) -> list[float]:
    """Frame received -> answering cmd_vel, ms, one per answered frame."""
    return [a[0] for a in answers(rec).values() if math.isfinite(a[0])]


def first_fused_s(rec: dict) -> float | None:
    """Sim time (s) of the first frame fusion fused, as its indicators' stamp: the steps
    before it ran on the watchdog's zeros while the graph's first frame went through."""
    stamps = [int(k) for k in rec.get('indicators', {})]
    return min(stamps) * 1e-9 if stamps else None


def control_rates(rec: dict, driving_time_s: float | None) -> tuple[float | None, float | None]:
    """(cmd_vel per wall second, cmd_vel per simulated second) over the episode from the
    first indicators message on, both: the watchdog's zeros before it (a slow start sent 46
    of them) are no control steps, and the simulated seconds before the first fused frame
    (:func:`first_fused_s`, reported apart) had no frame to answer."""
    cmds = sorted(rec.get('cmd_vel', []))
    first = min((v[0] for v in rec.get('indicators', {}).values()), default=None)
    if first is not None:
        cmds = [c for c in cmds if c[0] >= first]
    if len(cmds) < 2:
        return None, None
    span = (cmds[-1][0] - cmds[0][0]) * 1e-9
    wall = (len(cmds) - 1) / span if span > 0 else None
    sim_span = (driving_time_s or 0.0) - (first_fused_s(rec) or 0.0)
    sim = len(cmds) / sim_span if sim_span > 0 else None
    return wall, sim


def poses(rec: dict) -> np.ndarray:
    """(N, 5) x, y, yaw, v, omega in stamp order."""
    od = rec.get('odom', {})
    rows = [od[k] for k in sorted(od, key=int)]
    return np.asarray(rows, np.float64).reshape(-1, 5)


def build_report(metrics: dict, rec: dict, meta: dict, rss_mb: dict) -> dict:
    """report.json: the sim's episode metrics + pipeline figures + run metadata."""
    lat = latencies_ms(rec)
    wall_hz, sim_hz = control_rates(rec, metrics.get('driving_time_s'))
    infer = rec.get('perception_infer_ms') or []
    r = dict(metrics)
    r.update({
        'control_rate_hz': _round(wall_hz, 2),
        'control_rate_sim_hz': _round(sim_hz, 2),
        'first_fused_s': _round(first_fused_s(rec), 3),
        'perception_latency_ms': _round(percentile(infer, 50), 2)
        if meta.get('perception_mode') == 'onnx' else None,
        'latency_ms_p50': _round(percentile(lat, 50), 2),
        'latency_ms_p99': _round(percentile(lat, 99), 2),
        'latency_samples': len(lat),
        'rss_mb': dict(rss_mb),
    })
    r.update(meta)
    return r


def _round(v, n):
    return None if v is None else round(float(v), n)


TABLE_KEYS = ('interventions', 'missed_intersections', 'driving_length_m', 'driving_time_s',
              'route_completion', 'centerline_deviation_m', 'collisions_per_km',
              'control_rate_hz', 'perception_latency_ms', 'latency_ms_p50', 'latency_ms_p99',
              'perception_mode', 'wall_time_s')


def _fmt(v) -> str:
    if isinstance(v, float):
        return f'{v:.3g}' if abs(v) < 1000 else f'{v:.0f}'
    if isinstance(v, dict):
        return ', '.join(f'{k} {_fmt(x)}' for k, x in v.items())
    return 'n/a' if v is None else str(v)


def format_table(report: dict) -> str:
    """The compact figure table printed at the end of a demo."""
    keys = [k for k in TABLE_KEYS if k in report] + ['rss_mb']
    w = max(len(k) for k in keys)
    return '\n'.join(f'{k:<{w}}  {_fmt(report.get(k))}' for k in keys)


def write_markdown(report: dict, path: str | Path) -> None:
    """report.md: every report key as a table row."""
    lines = ['# multicam_drive demo report', '',
             f'`{report.get("command_line", "")}`', '', '| key | value |', '|---|---|']
    for k, v in report.items():
        if k == 'command_line':
            continue
        if k == 'rss_mb' and isinstance(v, dict):
            for n, mb in v.items():
                lines.append(f'| rss_mb {n} | {_fmt(mb)} |')
            continue
        lines.append(f'| {k} | {_fmt(v)} |')
    Path(path).write_text('\n'.join(lines) + '\n')


# ------------------------------------------------------------------- pictures

def world_map(seed: int, scenario: str, task: str, px_per_m: float = PX_PER_M) -> np.ndarray:
    """The SimEnv top-down map (RGB) of a seed's world (no rendering context needed)."""
    from multicam_drive.sim import SimEnv

    env = SimEnv(seed, scenario, task, render=False)
    try:
        return env.top_down(px_per_m)
    finally:
        env.close()


def to_px(xy: np.ndarray, n: int, px_per_m: float = PX_PER_M) -> np.ndarray:
    """World (x, y) metres -> top-down pixel (col, row) (north up, n x n image)."""
    xy = np.asarray(xy, np.float64).reshape(-1, 2)
    return np.stack([xy[:, 0] * px_per_m, n - 1 - xy[:, 1] * px_per_m], axis=1)


def draw_path(base: np.ndarray, path_xy: np.ndarray, pose=None,
              px_per_m: float = PX_PER_M) -> np.ndarray:
    """The map with the driven path (and the vehicle at ``pose`` = x, y, yaw)."""
    img = np.ascontiguousarray(base.copy())
    n = img.shape[0]
    if len(path_xy) >= 2:
        pts = np.round(to_px(path_xy, n, px_per_m)).astype(np.int32)
        cv2.polylines(img, [pts], False, (255, 40, 40), 2, cv2.LINE_AA)
    if pose is not None:
        x, y, yaw = pose
        c, s = math.cos(yaw), math.sin(yaw)
        tri = np.array([[0.6, 0], [-0.4, 0.35], [-0.4, -0.35]]) @ np.array([[c, -s], [s, c]]).T
        poly = np.round(to_px(tri + [x, y], n, px_per_m)).astype(np.int32)
        cv2.fillPoly(img, [poly], (255, 255, 255))
        cv2.polylines(img, [poly], True, (0, 0, 0), 1)
    return img


def trajectory_png(path: str | Path, base: np.ndarray, rec: dict,
                   px_per_m: float = PX_PER_M) -> None:
    """trajectory.png: the driven path (red) over the world's top-down map."""
    p = poses(rec)
    img = draw_path(base, p[:, :2], p[-1, :3] if len(p) else None, px_per_m)
    cv2.imwrite(str(path), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))


def _text(img, text, org, scale=0.5, color=(255, 255, 255), outline=True):
    if outline:
        cv2.putText(img, text, org, cv2.FONT_HERSHEY_SIMPLEX, scale, (0, 0, 0), 3, cv2.LINE_AA)
    cv2.putText(img, text, org, cv2.FONT_HERSHEY_SIMPLEX, scale, color, 1, cv2.LINE_AA)


def compose_frame(images: list[np.ndarray], rows: np.ndarray | None, ind: dict | None,
                  command: str | None, cmd: tuple[float, float] | None, map_img: np.ndarray,
                  sim_time: float, scale: int = 2, panel_h: int = 320) -> np.ndarray:
    """One video frame: the three cameras (bottom-pixel line in red) side by side, then the
    indicators / decision / command / velocity text and the top-down map."""
    cams = []
    for i, im in enumerate(images):
        im = np.ascontiguousarray(im.copy())
        if rows is not None and np.all(np.isfinite(rows[i])):
            h = im.shape[0]
            pts = np.stack([np.arange(rows.shape[1]), np.clip(rows[i], 0, h - 1)], 1)
            cv2.polylines(im, [np.round(pts).astype(np.int32)], False, (255, 30, 30), 1)
        im = cv2.resize(im, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)
        _text(im, CAMERA_NAMES[i], (6, 18))
        cams.append(im)
    top = np.concatenate(cams, axis=1)
    width = top.shape[1]
    mp = cv2.resize(map_img, (panel_h, panel_h), interpolation=cv2.INTER_AREA)
    panel = np.full((panel_h, width - panel_h, 3), 24, np.uint8)
    lines = [f't = {sim_time:6.2f} s   route command: {command or "-"}']
    if cmd is not None:
        lines.append(f'cmd_vel  v = {cmd[0]:+.2f} m/s   w = {cmd[1]:+.2f} rad/s')
    if ind:
        branch = BRANCH_NAMES[int(round(ind.get('branch', 0)))]
        side = 'left' if ind.get('side', 1) > 0 else 'right'
        lines += [
            f'Lc {ind["Lc"]:.2f}   L_l {ind["L_l"]:.2f}   L_r {ind["L_r"]:.2f}',
            f'Mc {ind["Mc"]:.2f}   M_l {ind["M_l"]:.2f}   M_r {ind["M_r"]:.2f}',
            f'G_l {ind["G_l"]:.2f}   G_r {ind["G_r"]:.2f}   speed {ind["speed"]:.2f}',
            f'branch: {branch}' + (f' ({side})' if branch != 'keep' else '')
            + ('   [center only]' if ind.get('center_only', 0) >= 0.5 else ''),
            f'ratios l/c/r {ind["ratio_left"]:.2f} / {ind["ratio_center"]:.2f} / '
            f'{ind["ratio_right"]:.2f}',
            f'steering {ind["steering"]:+.2f}   velocity scale {ind["velocity_scale"]:.2f}',
        ]
    else:
        lines.append('(no indicators for this frame)')
    for i, t in enumerate(lines):
        _text(panel, t, (12, 30 + 34 * i), 0.6, outline=False)
    bottom = np.concatenate([panel, mp], axis=1)
    return np.concatenate([top, bottom], axis=0)


def load_frames(out_dir: str | Path) -> dict | None:
    """frames.npz as {'stamps', 'jpeg', 'offsets', 'rows'} or None."""
    p = Path(out_dir) / 'frames.npz'
    if not p.is_file():
        return None
    with np.load(p) as z:
        return {k: z[k] for k in z.files}


def decode_triple(frames: dict, i: int) -> list[np.ndarray]:
    """RGB images of kept frame ``i``."""
    out = []
    for c in range(len(CAMERA_NAMES)):
        j = i * len(CAMERA_NAMES) + c
        buf = frames['jpeg'][frames['offsets'][j]:frames['offsets'][j + 1]]
        out.append(cv2.cvtColor(cv2.imdecode(buf, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB))
    return out


def write_video(path: str | Path, frames: dict, rec: dict, base: np.ndarray, fps: float = 10.0,
                px_per_m: float = PX_PER_M, progress: bool = True) -> int:
    """run.mp4 from the kept frames; returns the number of frames written."""
    import imageio.v2 as imageio
    from tqdm import tqdm

    fields = rec.get('indicator_fields', [])
    inds = {int(k): dict(zip(fields, v[1])) for k, v in rec.get('indicators', {}).items()}
    ans = answers(rec)
    od = {int(k): v for k, v in rec.get('odom', {}).items()}
    cmd_stamps = sorted(int(k) for k in rec.get('command', {}))
    commands = {int(k): v for k, v in rec.get('command', {}).items()}
    odom_stamps = sorted(od)
    t0 = odom_stamps[0] if odom_stamps else 0
    path_xy: list[list[float]] = []
    oi = 0
    stamps = frames['stamps']
    writer = imageio.get_writer(str(path), fps=fps, codec='libx264', quality=6,
                                macro_block_size=16, ffmpeg_log_level='error')
    n = 0
    try:
        for i in tqdm(range(len(stamps)), desc='video', unit='frame', disable=not progress):
            s = int(stamps[i])
            while oi < len(odom_stamps) and odom_stamps[oi] <= s:
                path_xy.append(od[odom_stamps[oi]][:2])
                oi += 1
            pose = od.get(s, od[odom_stamps[oi - 1]] if oi else None)
            ci = bisect.bisect_right(cmd_stamps, s) - 1
            command = commands[cmd_stamps[ci]] if ci >= 0 else None
            a = ans.get(s)
            mp = draw_path(base, np.asarray(path_xy).reshape(-1, 2),
                           pose[:3] if pose else None, px_per_m)
            frame = compose_frame(decode_triple(frames, i), frames['rows'][i], inds.get(s),
                                  command, (a[1], a[2]) if a else None, mp,
                                  (s - t0) * 1e-9)
            writer.append_data(frame)
            n += 1
    finally:
        writer.close()
    return n
