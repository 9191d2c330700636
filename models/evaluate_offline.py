"""`multicam-drive evaluate-offline`: the paper's Table I on held-out world seeds.

Accuracy figures come from the shipped ONNX files through ``multicam_drive.models.runtime`` (what
the nodes
run): steering RMSE (center camera), intersection accuracy and F1 (side cameras, p > 0.5),
route-command accuracy and confusion matrix (MapNet; also with every route map rotated as a
heading off the road's by +-``--heading-offsets`` degrees sees it), bottom-pixel MAE in pixels (all
cameras, all columns). Speed: frames per second of one camera (batch 1) and of a triple
(batch 3) for torch eager and for ONNX Runtime, with the same thread count.

Shards whose world seed is in the ONNX metadata's ``train_seeds`` are skipped (training never
saw the rest) unless ``--all-seeds``.

``--policy NAME [--model e2e_NAME.onnx]`` evaluates an end-to-end baseline instead (through
``multicam_drive.models.runtime.PolicyRuntime``), on the output branch of each frame's route command
(``policy_metrics``): steering RMSE (clipped to [-1, 1]; DAVE: left - right) and three-bin
agreement (``multicam_drive.core.e2e.three_bin``) for the steering policies, DroNet collision
accuracy / precision / recall / F1 (logit > 0), MVE2E speed RMSE, five-action accuracy,
confusion matrix and per-class precision / recall / F1; plus ONNX Runtime FPS (batch 1).
``--policy alvinn|alvinn_attention``: ``evaluate_alvinn`` (episodes in order, the filter
online; ``lane_marking_error_px``, ``steering_rmse``, the obstacle cue; docs/alvinn).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from multicam_drive.models import COMMANDS
from multicam_drive.models.errors import DatasetError, ModelFileError

REQUIRED_KEYS = ('steering_rmse', 'intersection_accuracy', 'command_accuracy',
                 'bottom_pixel_mae_px', 'fps_torch', 'fps_onnxruntime')


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of `multicam-drive evaluate-offline`."""
    parser.add_argument('--data', required=True, help='data set folder (docs/DATASET.md)')
    parser.add_argument('--weights', default=None,
                        help='folder with perception.onnx and mapnet.onnx '
                             '(default models/weights)')
    parser.add_argument('--checkpoints', default=None,
                        help='train --out folder; its perception.pt is the torch-eager model '
                             'timed for fps_torch (default: same architecture, random weights; '
                             'speed does not depend on the weights)')
    parser.add_argument('--all-seeds', action='store_true',
                        help='also evaluate shards whose seed was used in training')
    parser.add_argument('--threads', type=int, default=2,
                        help='threads for both torch and ONNX Runtime (default 2)')
    parser.add_argument('--fps-seconds', type=float, default=2.0,
                        help='time spent on each FPS measurement (default 2 s)')
    parser.add_argument('--batch', type=int, default=32, help='frames per inference batch')
    parser.add_argument('--runtime', default='auto',
                        choices=('auto', 'onnxruntime', 'openvino', 'openvino-bf16'),
                        help='the runtime the figures come from (multicam_drive.models.runtime;'
                             ' auto = the fastest installed on this CPU); FPS is also timed on '
                             'ONNX Runtime (fps_onnxruntime) and on this one (fps_<runtime>)')
    parser.add_argument('--no-progress', action='store_true', help='no progress bar')
    parser.add_argument('--json', action='store_true', help='print the report as JSON')
    parser.add_argument('--heading-offsets', default='10,20', metavar='DEG,...',
                        help='also score MapNet on the route maps as seen with the heading '
                             'off the road by +-each angle (models.augment.rotate_maps_by; '
                             'the closed loop swings 5-12 deg a run); empty = off')
    parser.add_argument('--policy', default=None,
                        choices=('pilotnet', 'dronet', 'mve2e', 'dave', 'five_action',
                                 'alvinn', 'alvinn_attention'),
                        help='evaluate an end-to-end baseline policy instead')
    parser.add_argument('--model', default=None,
                        help='the policy ONNX file (default WEIGHTS/e2e_<policy>.onnx)')
    parser.add_argument('--figure', default=None, metavar='PNG',
                        help='alvinn_attention: also write the original / expected / filtered '
                             'triplets of the frames the filter changed most '
                             '(models.alvinn_figure)')


def run(args: argparse.Namespace) -> int:
    """Entry point; bad data or weights give one error line and exit status 2."""
    try:
        report = evaluate_policy(args) if args.policy else evaluate(args)
    except (ModelFileError, DatasetError) as exc:
        print(f'multicam-drive evaluate-offline: error: {exc}', file=sys.stderr)
        return 2
    if args.json or args.policy:
        print(json.dumps(report))
    else:
        _print_table(report)
    return 0


def _fps(fn, seconds: float) -> float:
    """Calls per second of ``fn``: 1 / the median call time over ``seconds`` (the median
    keeps a shared machine's load spikes out of the figure)."""
    for _ in range(3):
        fn()
    times: list[float] = []
    t_end = time.perf_counter() + seconds
    while True:
        t0 = time.perf_counter()
        fn()
        t1 = time.perf_counter()
        times.append(t1 - t0)
        if t1 >= t_end and len(times) >= 5:
            return float(1.0 / np.median(times))


def binary_metrics(pred: np.ndarray, label: np.ndarray) -> dict:
    """Accuracy, precision, recall and F1 of boolean predictions."""
    pred, label = pred.astype(bool), label.astype(bool)
    tp = int((pred & label).sum())
    fp = int((pred & ~label).sum())
    fn = int((~pred & label).sum())
    precision = tp / (tp + fp) if tp + fp else 0.0
    recall = tp / (tp + fn) if tp + fn else 0.0
    f1 = 2 * precision * recall / (precision + recall) if precision + recall else 0.0
    return {'accuracy': float((pred == label).mean()) if len(pred) else float('nan'),
            'precision': precision, 'recall': recall, 'f1': f1, 'positives': int(label.sum())}


def policy_metrics(name: str, outputs: np.ndarray, target: np.ndarray,
                   command: np.ndarray) -> dict:
    """Offline metrics of an e2e policy: raw ``outputs`` (N, 3, K), ``target`` and ``command``
    as ``multicam_drive.core.e2e.labels`` gives them; only the command's branch is scored."""
    from multicam_drive.core.e2e import ACTIONS, three_bin

    o = np.asarray(outputs, dtype=np.float64)[np.arange(len(command)), command]
    t = np.asarray(target)
    out: dict = {'frames': int(len(o))}
    if name == 'five_action':
        pred, true = o.argmax(1), t.astype(np.int64)
        confusion = np.zeros((len(ACTIONS), len(ACTIONS)), np.int64)
        np.add.at(confusion, (true, pred), 1)
        out['accuracy'] = float((pred == true).mean())
        per = {a: binary_metrics(pred == i, true == i) for i, a in enumerate(ACTIONS)}
        out['per_class'] = {a: {k: m[k] for k in ('precision', 'recall', 'f1', 'positives')}
                            for a, m in per.items()}
        present = [m['f1'] for m in per.values() if m['positives']]   # classes in the labels
        out['macro_f1'] = float(np.mean(present)) if present else float('nan')
        out['confusion'] = {'labels': list(ACTIONS), 'rows_true_cols_pred': confusion.tolist()}
        return out
    if name == 'dave':
        s_pred, s_true = np.clip(o[:, 0] - o[:, 1], -1, 1), t[:, 0] - t[:, 1]
    else:
        s_pred, s_true = np.clip(o[:, 0], -1, 1), t[:, 0]
    out['steering_rmse'] = float(np.sqrt(np.mean((s_pred - s_true) ** 2)))
    out['three_bin_agreement'] = float((three_bin(s_pred) == three_bin(s_true)).mean())
    if name == 'dronet':
        m = binary_metrics(o[:, 1] > 0, t[:, 1] > 0.5)
        out.update({f'collision_{k}': (float(v) if k != 'positives' else v)
                    for k, v in m.items()})
    if name == 'mve2e':
        out['speed_rmse'] = float(np.sqrt(np.mean((o[:, 1] - t[:, 1]) ** 2)))
    return out


def evaluate_policy(args: argparse.Namespace) -> dict:
    """The e2e report (``--policy``): ``policy_metrics`` on the held-out frames + FPS."""
    from tqdm import tqdm

    from multicam_drive.core.e2e import preprocess_batch
    from multicam_drive.models import default_weights_dir
    from multicam_drive.models.data import Dataset, load_frames, split_targets
    from multicam_drive.models.runtime import PolicyRuntime

    name = args.policy
    weights = Path(args.weights) if args.weights else default_weights_dir()
    model = Path(args.model) if args.model else weights / f'e2e_{name}.onnx'
    threads = max(1, args.threads)
    rt = PolicyRuntime(model, threads=threads, expected_policy=name,
                       runtime=getattr(args, 'runtime', 'onnxruntime'))
    data = Dataset(args.data)
    trained = set(rt.metadata.get('train_seeds') or [])
    seeds = data.seeds if args.all_seeds else [s for s in data.seeds if s not in trained]
    if not seeds:
        raise DatasetError(f'{data.root}: every world seed {data.seeds} was used in training '
                           '(pass --all-seeds to evaluate anyway)')
    split = data.subset(seeds)
    if rt.spec.name in ('alvinn', 'alvinn_attention'):
        return evaluate_alvinn(args, rt, data, split, seeds, trained, model)
    targets = split_targets(split, name)
    n = len(split)
    outs = []
    for i in tqdm(range(0, n, max(1, args.batch)), desc=f'evaluate-offline {name}',
                  unit='batch', disable=args.no_progress or None, leave=False):
        f = np.arange(i, min(i + args.batch, n))
        outs.append(rt.run_batch(preprocess_batch(name, load_frames(split, name, f))))
    report = {'policy': name, **policy_metrics(name, np.concatenate(outs), targets['target'],
                                               targets['command'])}
    x = preprocess_batch(name, load_frames(split, name, np.zeros(1, np.int64)))
    report[f"fps_{rt.runtime.replace('-', '_')}"] = _fps(lambda: rt.run(x), args.fps_seconds)
    report.update({'seeds': seeds, 'excluded_train_seeds': sorted(trained & set(data.seeds)),
                   'model': str(model), 'threads': threads, 'runtime': rt.runtime})
    return report


def evaluate_alvinn(args, rt, data, split, seeds, trained, model) -> dict:
    """ALVINN (``--policy alvinn|alvinn_attention``): each held-out episode run frame by
    frame in order, alvinn_attention filtering each retina with the previous frame's
    expectation (``multicam_drive.models.alvinn.sequence_metrics``): ``steering_rmse``,
    ``lane_marking_error_px`` (retina pixels; needs the data set's ``lane_u``), the same under
    a random walk of translations, the obstacle cue's precision / recall (``obstacle_cols``),
    and the cost per frame of the network and of the filter (ms)."""
    from multicam_drive.core import alvinn as core
    from multicam_drive.models.alvinn import Sequences, onnx_step, sequence_metrics

    seq = Sequences(split, data.meta.get('lane_rows'))
    step = onnx_step(rt)
    report = {'policy': rt.spec.name, 'attention': rt.spec.attention,
              **sequence_metrics(step, seq, rt.spec.attention)}
    x = seq.retina[0]
    filt = core.AttentionFilter()
    filt.update(step(x)[2])
    report['infer_ms'] = 1e3 / _fps(lambda: step(x), args.fps_seconds)
    report['filter_ms'] = 1e3 / _fps(lambda: filt.apply(x), args.fps_seconds)
    report['fps_onnxruntime'] = 1e3 / report['infer_ms']
    report.update({'seeds': seeds, 'excluded_train_seeds': sorted(trained & set(data.seeds)),
                   'distractors': bool(data.meta.get('distractors', False)),
                   'model': str(model), 'threads': max(1, args.threads),
                   'runtime': rt.runtime})
    if getattr(args, 'figure', None):
        from multicam_drive.models.alvinn_figure import write_figure
        from multicam_drive.models.data import CENTER

        report['figure'] = str(args.figure)
        report['figure_frames'] = write_figure(
            args.figure, step, seq,
            lambda f: split.images(f, np.full(len(f), CENTER)))
    return report


def evaluate(args: argparse.Namespace) -> dict:
    """Compute the report dict (see the module docstring)."""
    from tqdm import tqdm

    from multicam_drive.models import default_weights_dir
    from multicam_drive.models.data import CENTER, LEFT, RIGHT, Dataset
    from multicam_drive.models.runtime import CommandRuntime, PerceptionRuntime

    weights = Path(args.weights) if args.weights else default_weights_dir()
    threads = max(1, args.threads)
    runtime = getattr(args, 'runtime', 'onnxruntime')
    perc = PerceptionRuntime(weights / 'perception.onnx', threads=threads, runtime=runtime)
    cmd = CommandRuntime(weights / 'mapnet.onnx', threads=threads, runtime=runtime)
    data = Dataset(args.data)
    if (data.width, data.height) != (perc.width, perc.height):
        raise ModelFileError(f'{perc.path}: model input {perc.width}x{perc.height}, but the '
                             f'data set {data.root} has {data.width}x{data.height} images')
    trained = set(perc.metadata.get('train_seeds') or []) | set(
        cmd.metadata.get('train_seeds') or [])
    seeds = data.seeds if args.all_seeds else [s for s in data.seeds if s not in trained]
    if not seeds:
        raise DatasetError(f'{data.root}: every world seed {data.seeds} was used in training '
                           '(pass --all-seeds to evaluate anyway)')
    split = data.subset(seeds)
    n, w = len(split), split.width
    rows = np.empty((n, 3, w), np.float32)
    steer = np.empty(n, np.float32)
    p_int = np.empty((n, 3), np.float32)
    batches = range(0, n, max(1, args.batch))
    for i in tqdm(batches, desc='evaluate-offline', unit='batch',
                  disable=args.no_progress or None, leave=False):
        f = np.arange(i, min(i + args.batch, n))
        k = len(f)
        imgs = split.images(np.repeat(f, 3), np.tile(np.arange(3), k))
        o = perc.infer(imgs)
        rows[f] = o.bottom_rows.reshape(k, 3, w)
        steer[f] = o.steering.reshape(k, 3)[:, CENTER]
        p_int[f] = o.p_intersection.reshape(k, 3)
    lab = split.labels
    bottom_err = np.abs(rows - lab['bottom'].astype(np.float32))
    steering_rmse = float(np.sqrt(np.mean((steer - lab['steering']) ** 2)))
    side = [LEFT, RIGHT]
    inter = binary_metrics(p_int[:, side].reshape(-1) > 0.5,
                           lab['intersection'][:, side].reshape(-1) > 0)
    probs = cmd.infer(lab['route_map'])
    pred_cmd = probs.argmax(1)
    true_cmd = lab['command'].astype(np.int64)
    confusion = np.zeros((3, 3), np.int64)
    np.add.at(confusion, (true_cmd, pred_cmd), 1)
    rotated = heading_offset_accuracy(cmd, lab['route_map'], true_cmd, split.map_ego_row,
                                      _offsets(args.heading_offsets))

    fps = _measure_fps(args, perc, threads)
    report = {
        'steering_rmse': steering_rmse,
        'intersection_accuracy': inter['accuracy'],
        'intersection_f1': inter['f1'],
        'intersection_precision': inter['precision'],
        'intersection_recall': inter['recall'],
        'intersection_positives': inter['positives'],
        'command_accuracy': float((pred_cmd == true_cmd).mean()),
        'command_accuracy_heading_offset': rotated,
        'command_confusion': {'labels': list(COMMANDS), 'rows_true_cols_pred':
                              confusion.tolist()},
        'bottom_pixel_mae_px': float(bottom_err.mean()),
        'bottom_pixel_mae_px_per_camera': {
            name: float(bottom_err[:, c].mean()) for c, name in enumerate(('left', 'center',
                                                                           'right'))},
        **fps,
        'frames': n, 'seeds': seeds, 'excluded_train_seeds': sorted(trained & set(data.seeds)),
        'weights': str(weights), 'threads': threads, 'runtime': perc.runtime,
    }
    return report


def _offsets(text: str | None) -> list[float]:
    try:
        return [float(x) for x in (text or '').split(',') if x.strip()]
    except ValueError:
        raise DatasetError(f'--heading-offsets {text!r}: expected a comma list of '
                           'degrees') from None


def heading_offset_accuracy(cmd, maps: np.ndarray, true_cmd: np.ndarray, ego_row: float,
                            offsets_deg: list[float]) -> dict[str, float]:
    """MapNet's command accuracy on ``maps`` rotated about the vehicle's pixel by +-each
    offset (the crops a vehicle that far off the road's heading sees; labels unchanged):
    ``{'+10': acc, '-10': acc, ...}``."""
    if not offsets_deg:
        return {}
    import torch

    from multicam_drive.models.augment import rotate_maps_by

    out = {}
    m = torch.from_numpy(np.ascontiguousarray(maps))
    for d in offsets_deg:
        for sign in (1.0, -1.0):
            theta = torch.full((len(m),), math.radians(sign * d))
            probs = cmd.infer(rotate_maps_by(m, theta, ego_row).numpy())
            out[f'{sign * d:+g}'] = float((probs.argmax(1) == true_cmd).mean())
    return out


def _measure_fps(args, perc, threads: int) -> dict:
    import torch

    from multicam_drive.models.networks import PerceptionExport, PerceptionNet

    torch.set_num_threads(threads)
    if args.checkpoints:
        from multicam_drive.models.registry import load_model

        net, _ = load_model(Path(args.checkpoints) / 'perception.pt', 'perception')
        torch_weights = str(Path(args.checkpoints) / 'perception.pt')
    else:
        torch.manual_seed(0)
        net = PerceptionNet(perc.width, perc.height)
        torch_weights = 'random init (same architecture; speed only)'
    model = PerceptionExport(net).eval()
    rng = np.random.default_rng(0)
    out = {}
    inputs = {name: rng.integers(0, 256, (batch, perc.height, perc.width, 3), dtype=np.uint8)
              for name, batch in (('', 1), ('_triple', 3))}
    # torch first, then ONNX Runtime: ORT's worker threads spin after a run and would steal
    # the cores from torch if the two were interleaved
    with torch.no_grad():
        for name, x in inputs.items():
            xt = torch.from_numpy(x)
            out[f'fps_torch{name}'] = _fps(lambda xt=xt: model(xt), args.fps_seconds)
    from multicam_drive.models.runtime import PerceptionRuntime

    ort = perc if perc.runtime == 'onnxruntime' else PerceptionRuntime(
        perc.path, threads=threads, runtime='onnxruntime')
    for name, x in inputs.items():
        out[f'fps_onnxruntime{name}'] = _fps(lambda x=x: ort.infer(x), args.fps_seconds)
    if perc.runtime != 'onnxruntime':
        key = perc.runtime.replace('-', '_')
        for name, x in inputs.items():
            out[f'fps_{key}{name}'] = _fps(lambda x=x: perc.infer(x), args.fps_seconds)
    out['ort_speedup'] = out['fps_onnxruntime'] / out['fps_torch']
    out['ort_speedup_triple'] = out['fps_onnxruntime_triple'] / out['fps_torch_triple']
    out['torch_weights'] = torch_weights
    return out


def _print_table(r: dict) -> None:
    print(f'held-out seeds {r["seeds"]} ({r["frames"]} frames), threads {r["threads"]}, '
          f'runtime {r.get("runtime", "onnxruntime")}')
    print(f'  steering RMSE           {r["steering_rmse"]:.4f}   (paper 0.108)')
    print(f'  intersection accuracy   {100 * r["intersection_accuracy"]:.2f} %  '
          f'F1 {r["intersection_f1"]:.3f}   (paper 94.74 %)')
    print(f'  command accuracy        {100 * r["command_accuracy"]:.2f} %   (paper 94.74 %)')
    print(f'  confusion (rows true, cols pred {list(COMMANDS)}): '
          f'{r["command_confusion"]["rows_true_cols_pred"]}')
    if r.get('command_accuracy_heading_offset'):
        print('  command accuracy, heading off the road by: ' + ', '.join(
            f'{k} deg {100 * v:.2f} %' for k, v in r['command_accuracy_heading_offset'].items()))
    print(f'  bottom-pixel MAE        {r["bottom_pixel_mae_px"]:.2f} px   (paper 2.88 px)')
    print(f'  FPS one camera          torch {r["fps_torch"]:.1f}   ONNX Runtime '
          f'{r["fps_onnxruntime"]:.1f}   (x{r["ort_speedup"]:.2f})')
    print(f'  FPS triple              torch {r["fps_torch_triple"]:.1f}   ONNX Runtime '
          f'{r["fps_onnxruntime_triple"]:.1f}   (x{r["ort_speedup_triple"]:.2f})')
