"""``multicam-drive dataset from-bag BAG --out DIR``: a data set (docs/DATASET.md) from a
recorded drive, without hand labels.

The bag gives the camera triples, camera_info, odometry and the driver's cmd_vel
(:mod:`multicam_drive.bags.drive`); :func:`multicam_drive.core.self_labels.label_drive`
turns the drive into labels, each with its source and confidence (the ``label_source_*`` /
``label_confidence_*`` keys), combined with the current perception network's confident
predictions (``--model``, default the shipped weights; ``--no-network`` for the drive's
evidence alone). The route map is the bag's ``/route_map`` where it has one (a robot's
route_map_from_path, the simulator's), else drawn from the driven path itself, the route the
robot took. The simulator's exact label topics (``gt``) are never read for the labels: with
``--json`` they only score them (``label_bottom_mae_px``, ``label_steering_rmse``,
``label_intersection_accuracy``, ``label_command_accuracy``, ``labelled_fraction``).
``--exact-labels`` is for that comparison too: it writes the same frames with the gt labels in
place of the self-supervised ones, so that a fine-tune on each shows what self-supervision
costs; a robot's bag has no gt topics.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

FRAMES_PER_SHARD = 200


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('from_bag', choices=('from-bag',), metavar='from-bag',
                        help='label a recorded drive')
    parser.add_argument('bag', nargs='+', help='rosbag2 directory of a drive (multicam-drive '
                        'bag record, or demo --record); several drives make one data set')
    parser.add_argument('--out', required=True, help='output data set directory (must not '
                        'exist or be empty)')
    parser.add_argument('--every', type=int, default=4,
                        help='keep every k-th camera triple (default 4: 5 Hz from a 20 Hz '
                        'drive, like the simulator data sets)')
    parser.add_argument('--width', type=int, default=160)
    parser.add_argument('--height', type=int, default=128)
    parser.add_argument('--rig', default='', metavar='FILE',
                        help='rig YAML (docs/rig.md) of the cameras; default the simulated '
                        "rig. The bag's camera_info intrinsics win where present")
    parser.add_argument('--model', default='', help='perception ONNX whose confident '
                        'predictions become pseudo-labels (default the shipped '
                        'models/weights/perception.onnx)')
    parser.add_argument('--no-network', action='store_true',
                        help="the drive's evidence alone, no pseudo-labels")
    parser.add_argument('--no-appearance', action='store_true',
                        help="no road-appearance model: the bottom pixels from the drive's "
                        'bounds and the network alone (the driven corridor\'s end where the '
                        'network is not trusted)')
    parser.add_argument('--traffic', choices=('right', 'left'), default='right',
                        help="the road model's side of the lane's centre line: right-hand "
                        'traffic (default) has it on the left of the robot, left-hand on the '
                        'right; a long narrow strip of paint there is not the road\'s edge')
    parser.add_argument('--steering', choices=('cmd_vel', 'odometry'), default='cmd_vel',
                        help='steering from the commands (default) or from the odometry '
                        'path (pure pursuit on the driven path)')
    parser.add_argument('--frames-per-shard', type=int, default=FRAMES_PER_SHARD)
    parser.add_argument('--max-frames', type=int, default=None)
    parser.add_argument('--image-topic', default='/{camera}/image_raw',
                        help='image topics, {camera} = left | center | right')
    parser.add_argument('--camera-info-topic', default='/{camera}/camera_info')
    parser.add_argument('--odom-topic', default='/odom')
    parser.add_argument('--cmd-vel-topic', default='/cmd_vel')
    parser.add_argument('--route-map-topic', default='/route_map')
    parser.add_argument('--threads', type=int, default=1, help='ONNX Runtime threads')
    parser.add_argument('--json', action='store_true', help='print the summary (and the '
                        "label quality, where the bag has the simulator's exact labels) "
                        'as JSON')
    parser.add_argument('--exact-labels', action='store_true',
                        help="for comparison only (a simulated drive's bag): write the "
                             "simulator's exact labels (the gt topics) in place of the "
                             'self-supervised ones, on the same frames with the same images, '
                             'route maps and turn_ahead; source sim, confidence 1, or none '
                             'where the bag has no exact label for it (the center camera\'s '
                             'intersection)')


def driven_route_maps(frame_t: np.ndarray, odom_t: np.ndarray, odom_pose: np.ndarray
                      ) -> np.ndarray:
    """(N, 50, 50) route crops of the driven path around each frame's pose, drawn the way
    the simulator and route_map_from_path draw theirs."""
    from multicam_drive.core.route_map import DRAW_STEP_M, arc_length, draw_route_map, window
    from multicam_drive.core.self_labels import interp_poses

    xy = odom_pose[:, :2]
    s = arc_length(xy)
    # points about DRAW_STEP_M apart along the path (the crop's rasterisation depends on it)
    pick = np.unique(np.searchsorted(s, np.arange(0.0, s[-1] + 1e-9, DRAW_STEP_M)))
    pick = pick[pick < len(s)]
    pts, ps = xy[pick], s[pick]
    pose = interp_poses(frame_t, odom_t, odom_pose)
    fs = np.interp(frame_t, odom_t, s)
    out = np.zeros((len(frame_t), 50, 50), np.uint8)
    for i in range(len(frame_t)):
        k = int(np.clip(np.searchsorted(ps, fs[i]), 0, len(ps) - 1))
        lo, hi = window(ps, k)
        out[i] = draw_route_map(pts[lo:hi + 1], pose[i])
    return out


def network_outputs(images: np.ndarray, model: str, threads: int) -> dict[str, np.ndarray]:
    """The perception network on every image: bottom_rows, bottom_confidence (N, 3, W),
    p_intersection (N, 3)."""
    from multicam_drive.models.runtime import PerceptionRuntime

    rt = PerceptionRuntime(model or None, threads=threads)
    n, _, h, w, _ = images.shape
    if (rt.height, rt.width) != (h, w):
        raise ValueError(f'{rt.path}: the network reads {rt.width}x{rt.height} images, the '
                         f'data set is {w}x{h} (--width/--height)')
    flat = images.reshape(n * 3, h, w, 3)
    rows, conf, pint = [], [], []
    for a in range(0, len(flat), 96):
        o = rt.infer(flat[a:a + 96])
        rows.append(o.bottom_rows)
        conf.append(o.bottom_confidence)
        pint.append(o.p_intersection)
    return {'bottom_rows': np.concatenate(rows).reshape(n, 3, w),
            'bottom_confidence': np.concatenate(conf).reshape(n, 3, w),
            'p_intersection': np.concatenate(pint).reshape(n, 3)}


def write_dataset(out: Path, drives: list[tuple[np.ndarray, dict[str, np.ndarray]]],
                  meta: dict, per_shard: int) -> list[dict]:
    """Shards of at most ``per_shard`` consecutive frames of one drive each (seed = the
    shard's index, so the training split by seed keeps stretches of a drive whole), and
    meta.json."""
    out.mkdir(parents=True, exist_ok=True)
    shards = []
    for d, (images, arrays) in enumerate(drives):
        for a in range(0, len(images), per_shard):
            b = min(len(images), a + per_shard)
            k = len(shards)
            name = f'shard_bag_{k:06d}.npz'
            np.savez(out / name, images=images[a:b],
                     **{key: v[a:b] for key, v in arrays.items()})
            shards.append({'file': name, 'seed': k, 'scenario': 'bag', 'frames': b - a,
                           'drive': d})
    meta = {**meta, 'frames': int(sum(s['frames'] for s in shards)), 'shards': shards}
    (out / 'meta.json').write_text(json.dumps(meta, indent=1))
    return shards


def exact_label_arrays(arrays: dict[str, np.ndarray], exact: dict[str, np.ndarray]
                       ) -> dict[str, np.ndarray]:
    """``arrays`` (a drive's shard arrays) with bottom, intersection, steering and command
    replaced by the simulator's exact labels ``exact`` (DriveRecording.exact: -1 / NaN where a
    frame has none): source sim, confidence 1 where there is one, else source none,
    confidence 0 and the self-supervised value kept as the placeholder."""
    from multicam_drive.core import self_labels as sl

    missing = [k for k in sl.LABEL_KINDS if k not in exact]
    if missing:
        raise ValueError(f'--exact-labels: the bag has no exact {", ".join(missing)} labels '
                         '(gt topics; only a simulated drive recorded with multicam-drive demo '
                         '--record has them)')
    out = dict(arrays)
    for kind in sl.LABEL_KINDS:
        e = np.asarray(exact[kind])
        have = np.isfinite(e) & (e >= 0) if kind != 'steering' else np.isfinite(e)
        value = np.where(have, np.rint(e) if kind != 'steering' else e,
                         arrays[kind]).astype(arrays[kind].dtype)
        out[kind] = value
        out[f'label_source_{kind}'] = np.where(have, sl.SOURCE['sim'],
                                               sl.SOURCE['none']).astype(np.uint8)
        out[f'label_confidence_{kind}'] = have.astype(np.float32)
    return out


def label_bag(bag: str, args: argparse.Namespace, rig) -> dict:
    """One drive: read, run the network, label; raises BagError / ValueError."""
    from multicam_drive.bags.drive import Topics, read_drive
    from multicam_drive.core import self_labels as sl
    from multicam_drive.core.camera import CAMERA_NAMES

    topics = Topics(image=args.image_topic, camera_info=args.camera_info_topic,
                    odom=args.odom_topic, cmd_vel=args.cmd_vel_topic,
                    route_map=args.route_map_topic)
    drive = read_drive(bag, args.width, args.height, args.every, topics, args.max_frames)
    cams = {c: rig.camera(c, args.width, args.height, drive.intrinsics[c])
            for c in CAMERA_NAMES}
    net = None if args.no_network else network_outputs(drive.images, args.model, args.threads)
    labels, info = sl.label_drive(drive.frame_t, drive.odom_t, drive.odom_pose,
                                  drive.odom_twist, drive.cmd, cams, net, args.steering,
                                  None if args.no_appearance else drive.images,
                                  args.traffic)
    route = drive.route_map
    route_source = 'bag' if route is not None else 'driven_path'
    if route is None:
        route = driven_route_maps(drive.frame_t, drive.odom_t, drive.odom_pose)
    pose = sl.interp_poses(drive.frame_t, drive.odom_t, drive.odom_pose).astype(np.float32)
    arrays = {**labels.shard_arrays(), 'route_map': route,
              'speed': np.interp(drive.frame_t, drive.odom_t,
                                 drive.odom_twist[:, 0]).astype(np.float32),
              'pose': pose, 'stamp': drive.frame_t.astype(np.float64)}
    return {'drive': drive, 'cams': cams, 'net': net, 'labels': labels, 'arrays': arrays,
            'summary': {'bag': str(bag), **drive.counts, **info,
                        'route_map_source': route_source, 'rejected': drive.rejected}}


def _concat(parts: list, cls):
    from dataclasses import fields

    return cls(*[np.concatenate([getattr(p, f.name) for p in parts])
                 for f in fields(cls)])


def run(args: argparse.Namespace) -> int:
    from multicam_drive.bags.rosbag2 import BagError
    from multicam_drive.core import self_labels as sl
    from multicam_drive.core.camera import CAMERA_NAMES
    from multicam_drive.core.rig import Rig, RigError, load_rig
    from multicam_drive.core.route_map import MAP_EGO_ROW, MAP_SIZE
    from multicam_drive.models.data import FORMAT

    out = Path(args.out)
    if out.exists() and any(out.iterdir()):
        print(f'error: --out {out}: exists and is not empty', file=sys.stderr)
        return 2
    if args.every < 1 or args.frames_per_shard < 1:
        print('error: --every and --frames-per-shard must be >= 1', file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    try:
        rig = load_rig(args.rig) if args.rig else Rig.default()
    except (RigError, OSError) as exc:
        print(f'error: --rig: {exc}', file=sys.stderr)
        return 2
    done = []
    for bag in args.bag:
        try:
            done.append(label_bag(bag, args, rig))
            if args.exact_labels:
                done[-1]['arrays'] = exact_label_arrays(done[-1]['arrays'],
                                                        done[-1]['drive'].exact)
        except BagError as exc:
            print(f'error: {exc}', file=sys.stderr)
            return 1
        except (ValueError, OSError) as exc:
            print(f'error: {bag}: {exc}', file=sys.stderr)
            return 2
    cams = done[0]['cams']
    meta = {'format': FORMAT, 'width': args.width, 'height': args.height,
            'cameras': list(CAMERA_NAMES),
            'camera_yaws_deg': [round(cams[c].yaw_deg, 3) for c in CAMERA_NAMES],
            'hfov_deg': round(cams['center'].hfov_deg, 3), 'route_map_size': MAP_SIZE,
            'route_map_ego_row': MAP_EGO_ROW, 'stereo': False,
            'commands': list(sl.COMMANDS),
            'labels': 'from_bag_exact' if args.exact_labels else 'from_bag',
            'label_sources': list(sl.SOURCES),
            'bags': [str(Path(b).resolve()) for b in args.bag],
            'route_map_source': sorted({d['summary']['route_map_source'] for d in done}),
            'steering_source': args.steering,
            'network': None if args.no_network else str(args.model or 'shipped'),
            'appearance': not args.no_appearance, 'traffic': args.traffic}
    shards = write_dataset(out, [(d['drive'].images, d['arrays']) for d in done], meta,
                           args.frames_per_shard)
    labels = _concat([d['labels'] for d in done], sl.Labels)
    summary = {'out': str(out), 'frames': int(len(labels.steering)), 'shards': len(shards),
               'driven_m': round(sum(d['summary']['driven_m'] for d in done), 2),
               'drives': [d['summary'] for d in done]}
    exact_keys = set.intersection(*[set(d['drive'].exact) for d in done])
    if exact_keys:
        exact = {k: np.concatenate([d['drive'].exact[k] for d in done]) for k in exact_keys}
        net_rows = None if args.no_network else np.concatenate(
            [d['net']['bottom_rows'] for d in done])
        summary.update(sl.label_quality(labels, exact, net_rows))
    else:
        summary.update(sl.label_quality(labels, {}))
    summary['seconds'] = round(time.perf_counter() - t0, 2)
    if args.json:
        print(json.dumps(summary, indent=1))
    else:
        print(f'wrote {summary["frames"]} frames in {len(shards)} shards to {out} '
              f'({summary["driven_m"]} m driven in {len(done)} drive(s), labelled fraction '
              f'{summary["labelled_fraction"]:.3f}) in {summary["seconds"]} s')
    return 0
