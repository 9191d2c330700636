"""`multicam-drive train`: the three training stages (docs/method.md, "Training").

1. encoder + bottom-pixel head, on every camera's images (softmax CE per column);
2. encoder frozen; steering head (MSE, center images; no flip, see --flip-steering) and
   intersection head (BCE, side images plus center images of intersections as positives);
3. MapNet on the route map (softmax CE; hflip swaps turn_left and turn_right).

Adam (lr 1e-4), batch 32, random brightness + salt-and-pepper on camera images, 20 % of the
world seeds held out for validation. Each epoch ends with a checkpoint ``stage<N>.pt``
(``--resume`` continues from it, bit-for-bit the same run as without the interruption), the
final weights ``perception.pt`` / ``mapnet.pt``, ``history.json`` and ``curves.png``.

Runs unchanged under ``torchrun`` (DistributedDataParallel, gloo): the batch of 32 is split
over the ranks, rank 0 validates and writes the files.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

from multicam_drive.models.errors import DatasetError, ModelFileError

# Without --epochs*, each stage runs as many epochs as fit its image budget (at least 2, at
# most 30): stage 1 counts trained images (all cameras), stage 2 images through the frozen
# encoder (steering + intersection batches). Sized for the 60-minute target on 2 CPU cores
# (stage 1 ~50 img/s, stage 2 ~200 img/s, measured); stage 3 (MapNet) is cheap.
IMAGE_BUDGET = {1: 90_000, 2: 150_000}
ONNX_CALIBRATION_IMAGES = 256   # --init *.onnx: images that rebuild the BatchNorms
DEFAULT_EPOCHS_3 = 50
MAP_SHIFT = 3
MAP_ROTATE_DEG = 20.0
EPOCH_RANGE = (2, 30)
STAGE_NAMES = {1: 'bottom_pixel', 2: 'steering_intersection', 3: 'mapnet'}
LR = 1e-4
# With --init (fine-tuning shipped or earlier weights on a few minutes of a robot's own
# drive): a lower learning rate and few epochs, so that the network moves towards the new
# data without forgetting what it learned on many more frames, and the ONNX files the nodes
# load are written into --out. Each applies only where its option is not given.
FINETUNE_LR = 5e-5
FINETUNE_EPOCHS = {1: 2, 2: 3, 3: 10}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of `multicam-drive train`."""
    parser.add_argument('--data', required=True, help='data set folder (docs/DATASET.md)')
    parser.add_argument('--out', required=True, help='folder for checkpoints and curves')
    parser.add_argument('--stages', default='1,2,3', help='comma list of stages (default 1,2,3)')
    parser.add_argument('--epochs', type=int, default=None,
                        help='epochs for every stage (default: stages 1 and 2 fit an image '
                             f'budget of {IMAGE_BUDGET} images, stage 3 {DEFAULT_EPOCHS_3})')
    for s in (1, 2, 3):
        parser.add_argument(f'--epochs-{s}', type=int, default=None,
                            help=f'epochs of stage {s}')
    parser.add_argument('--map-shift', type=int, default=MAP_SHIFT, metavar='PX',
                        help='stage 3: translate each route map by up to PX pixels (both '
                             f'axes; the label stays exact; default {MAP_SHIFT}, 0 = off)')
    parser.add_argument('--map-rotate', type=float, default=MAP_ROTATE_DEG, metavar='DEG',
                        help='stage 3: rotate each route map by up to DEG degrees about the '
                             'vehicle\'s pixel (a heading off the road\'s; the label stays '
                             f'exact; default {MAP_ROTATE_DEG:g}, 0 = off)')
    parser.add_argument('--flip-steering', action=argparse.BooleanOptionalAction, default=False,
                        help='stage 2: mirror steering samples, negating the label (default '
                             'off: only bottom-pixel samples are flipped; a mirrored road '
                             'drives on the left, so the flip teaches "keep whichever lane you '
                             'are in" and the net steers into the opposite lane once past the '
                             'centre line)')
    parser.add_argument('--mask-turn-ahead', action=argparse.BooleanOptionalAction,
                        default=True,
                        help='stage 2: leave frames labelled turn_ahead (docs/DATASET.md) out '
                             'of the steering loss (default on: the label turns for a junction '
                             'the center image shows as a straight road or a side opening, so '
                             'the net learned to turn into side roads it should pass)')
    parser.add_argument('--heads', default='steering,intersection',
                        help='stage 2: comma list of the heads it trains (default both). '
                             '"steering" refits the steering head alone on a changed encoder '
                             'and keeps the intersection head and its calibration as they '
                             'were; the batches and their augmentation are those of a '
                             'two-head run of the same seed, so that head comes out the same')
    parser.add_argument('--batch-size', type=int, default=32)
    parser.add_argument('--lr', type=float, default=None,
                        help=f'Adam learning rate (default {LR:g}; {FINETUNE_LR:g} with --init)')
    parser.add_argument('--seed', type=int, default=0, help='one seed makes the run repeatable')
    parser.add_argument('--val-fraction', type=float, default=0.2,
                        help='fraction of world seeds held out for validation')
    parser.add_argument('--init', action='append', default=[], metavar='FILE_OR_DIR',
                        help='fine-tune: start from these weights instead of random ones '
                             '(repeatable): a perception or MapNet .onnx (such as the shipped '
                             'models/weights/perception.onnx, mapnet.onnx) or .pt of an earlier '
                             'run, or a folder holding perception.* and mapnet.* (e.g. '
                             'models/weights). The kind is read from the file. Changes the '
                             f'defaults to lr {FINETUNE_LR:g}, epochs '
                             f'{", ".join(f"{k}: {v}" for k, v in FINETUNE_EPOCHS.items())} '
                             '(stage: epochs) and --export; each validation stage also reports '
                             'the initial weights\' figures (init_val_*) before any step')
    parser.add_argument('--export', action=argparse.BooleanOptionalAction, default=None,
                        help='write perception.onnx / mapnet.onnx (what the nodes and evaluate '
                             'load: --param perception.model=..., route_command.model=...) of '
                             'the trained networks into --out (default: on with --init)')
    parser.add_argument('--resume', action='store_true',
                        help='continue from the stage checkpoints in --out')
    parser.add_argument('--max-steps', type=int, default=None,
                        help='stop each stage after N optimiser steps (smoke runs)')
    parser.add_argument('--threads', type=int, default=None,
                        help='torch threads per process (default 2, 1 per rank under torchrun)')
    parser.add_argument('--channels-last', action=argparse.BooleanOptionalAction, default=True,
                        help='channels_last memory format for stage 1 (default on: measured '
                             '~5 %% faster on 2 CPU cores, and DDP gradient buckets match)')
    parser.add_argument('--select', choices=('best', 'last'), default='best',
                        help='weights each stage hands on (to the next stage and to '
                             'perception.pt / mapnet.pt): the epoch with the lowest validation '
                             'loss (default) or the last epoch')
    parser.add_argument('--compile', action='store_true',
                        help='torch.compile the stage-1 model (about 90 s of compiling; '
                             'measured 1.2-2x faster steps on 2 CPU cores)')
    parser.add_argument('--no-progress', action='store_true', help='no progress bars')
    parser.add_argument('--curves', action=argparse.BooleanOptionalAction, default=True,
                        help='redraw curves.png after every epoch (default on; drawing it takes '
                             'about a second, more than a smoke run\'s steps)')
    parser.add_argument('--json', action='store_true', help='print the summary as JSON')


def run(args: argparse.Namespace) -> int:
    """Entry point; returns the exit status (2 with one error line for bad data/weights)."""
    try:
        return _Trainer(args).train()
    except (DatasetError, ModelFileError) as exc:
        print(f'multicam-drive train: error: {exc}', file=sys.stderr)
        return 2
    except UsageError as exc:
        print(f'multicam-drive train: error: {exc}', file=sys.stderr)
        return 2


class UsageError(ValueError):
    """A bad option value (reported as one line, exit status 2)."""


def _parse_stages(text: str) -> list[int]:
    try:
        stages = sorted({int(s) for s in text.split(',') if s.strip()})
    except ValueError:
        raise UsageError(f'--stages {text!r}: expected a comma list of 1, 2, 3') from None
    if not stages or any(s not in (1, 2, 3) for s in stages):
        raise UsageError(f'--stages {text!r}: expected a comma list of 1, 2, 3')
    return stages


STAGE2_HEADS = ('steering', 'intersection')


def _parse_heads(text: str) -> tuple[str, ...]:
    names = {t.strip() for t in text.split(',') if t.strip()}
    heads = tuple(h for h in STAGE2_HEADS if h in names)
    if names - set(STAGE2_HEADS) or not heads:
        raise UsageError(f'--heads {text!r}: expected a comma list of '
                         f'{", ".join(STAGE2_HEADS)}')
    return heads


class _Trainer:
    def __init__(self, args: argparse.Namespace):
        self.args = args
        self.stages = _parse_stages(args.stages)
        self.heads = _parse_heads(args.heads)
        self.epochs: dict[int, int] = {}
        if args.batch_size < 1:
            raise UsageError(f'--batch-size {args.batch_size}: must be >= 1')
        self.out = Path(args.out)
        self.calibration: dict = {}
        self.init = resolve_init(args.init)     # kind -> file
        self.finetune = bool(self.init)
        self.lr = args.lr if args.lr is not None else (FINETUNE_LR if self.finetune else LR)
        self.export = args.export if args.export is not None else self.finetune

    # ------------------------------------------------------------------ setup
    def _setup(self) -> None:
        import torch

        from multicam_drive.models.data import Dataset, split_seeds

        self.world = int(os.environ.get('WORLD_SIZE', '1'))
        self.rank = int(os.environ.get('RANK', '0'))
        if self.world > 1:
            import torch.distributed as dist

            dist.init_process_group('gloo')
            self.rank, self.world = dist.get_rank(), dist.get_world_size()
        threads = self.args.threads or max(1, 2 // self.world)
        torch.set_num_threads(threads)
        if self.args.batch_size < self.world:
            raise UsageError(f'--batch-size {self.args.batch_size} is smaller than the '
                             f'{self.world} ranks')
        self.data = Dataset(self.args.data)
        self.train_seeds, self.val_seeds = split_seeds(self.data.seeds, self.args.val_fraction,
                                                       self.args.seed)
        self.train_split = self.data.subset(self.train_seeds)
        self.val_split = self.data.subset(self.val_seeds)
        if len(self.train_split) < self.world:
            raise DatasetError(f'{self.data.root}: {len(self.train_split)} training frames, '
                               f'fewer than the {self.world} ranks')
        n = len(self.train_split)
        per_epoch = {1: 3 * n, 2: 2 * self.args.batch_size * max(1, n // self.args.batch_size)}
        for s in (1, 2, 3):
            given = getattr(self.args, f'epochs_{s}') or self.args.epochs
            if given:
                self.epochs[s] = given
            elif self.finetune:
                self.epochs[s] = FINETUNE_EPOCHS[s]
            elif s == 3:
                self.epochs[s] = DEFAULT_EPOCHS_3
            else:
                self.epochs[s] = int(np.clip(round(IMAGE_BUDGET[s] / per_epoch[s]), *EPOCH_RANGE))
        if self.rank == 0:
            self.out.mkdir(parents=True, exist_ok=True)
        self.history: list[dict] = []
        hist_path = self.out / 'history.json'
        if self.args.resume and hist_path.is_file():
            self.history = json.loads(hist_path.read_text()).get('epochs', [])

    def _log(self, msg: str) -> None:
        if self.rank == 0 and not self.args.json:
            print(msg, flush=True)

    def _barrier(self) -> None:
        if self.world > 1:
            import torch.distributed as dist

            dist.barrier()

    # ------------------------------------------------------------------ main
    def train(self) -> int:
        import torch

        from multicam_drive.models.networks import MapNet, PerceptionNet

        self._setup()
        summary: dict = {'out': str(self.out), 'world_size': self.world,
                         'train_seeds': self.train_seeds, 'val_seeds': self.val_seeds,
                         'train_frames': len(self.train_split),
                         'val_frames': len(self.val_split),
                         'epochs': {str(k): v for k, v in self.epochs.items()}, 'stages': {}}
        net = None
        if 1 in self.stages or 2 in self.stages:
            torch.manual_seed(self.args.seed)
            try:
                net = PerceptionNet(self.data.width, self.data.height)
            except ValueError as exc:
                raise DatasetError(f'{self.data.root / "meta.json"}: {exc}') from None
            if 'perception' in self.init:
                summary['init'] = self._init_perception(net)
        if 1 in self.stages:
            summary['stages']['1'] = self._run_stage(1, net)
        if 2 in self.stages:
            if 1 not in self.stages:
                self._load_prerequisite(net)
            summary['stages']['2'] = self._run_stage(2, net)
        if 3 in self.stages:
            torch.manual_seed(self.args.seed + 3)
            mapnet = MapNet(self.data.map_size)
            if 'mapnet' in self.init:
                summary['init_mapnet'] = self._init_mapnet(mapnet)
            summary['stages']['3'] = self._run_stage(3, mapnet)
        if '1' in summary['stages']:
            summary['stage1_images_per_s'] = summary['stages']['1']['images_per_s']
        summary['lr'] = self.lr
        if self.export and self.rank == 0:
            summary['onnx'] = self._export(summary['stages'])
        if self.rank == 0:
            (self.out / 'train_summary.json').write_text(json.dumps(summary, indent=1))
            if self.args.json:
                print(json.dumps(summary))
        if self.world > 1:
            import torch.distributed as dist

            dist.barrier()
            dist.destroy_process_group()
        return 0

    def _init_perception(self, net) -> dict | str:
        """Load ``--init`` into ``net``: a perception.pt, or a perception.onnx (the shipped
        weights; multicam_drive.models.onnx_import rebuilds its folded BatchNorms from training
        images)."""
        from multicam_drive.models.checkpoint import load_checkpoint, load_state

        path = self.init['perception']
        if path.suffix != '.onnx':
            load_state(net, load_checkpoint(path, 'perception')['state_dict'], path)
            self._log(f'perception net initialised from {path}')
            return str(path)
        from multicam_drive.models.onnx_import import perception_from_onnx

        rng = np.random.default_rng(self.args.seed)
        n = min(ONNX_CALIBRATION_IMAGES, len(self.train_split))
        frames = np.sort(rng.choice(len(self.train_split), n, replace=False))
        images = self.train_split.images(frames, rng.integers(0, 3, n))
        rebuilt, report = perception_from_onnx(path, images)
        if report['config'] != net.config():
            raise ModelFileError(f'{path}: holds {report["config"]}, the data set needs '
                                 f'{net.config()}')
        load_state(net, rebuilt.state_dict(), path)
        self._log(f'perception net initialised from {path} (BatchNorm rebuilt on {n} training '
                  f'images; max |torch - onnx| {report["max_abs_diff"]:.1e}, bottom rows equal '
                  f'{report["bottom_rows_equal"]:.4f})')
        return {'path': str(path), **report}

    def _init_mapnet(self, net) -> dict | str:
        """Load the MapNet ``--init``: a mapnet.pt, or a mapnet.onnx (its folded BatchNorms
        rebuilt from training route maps, as for perception)."""
        from multicam_drive.models.checkpoint import load_checkpoint, load_state

        path = self.init['mapnet']
        if path.suffix != '.onnx':
            load_state(net, load_checkpoint(path, 'mapnet')['state_dict'], path)
            self._log(f'MapNet initialised from {path}')
            return str(path)
        from multicam_drive.models.onnx_import import mapnet_from_onnx

        rng = np.random.default_rng(self.args.seed + 3)
        n = min(ONNX_CALIBRATION_IMAGES, len(self.train_split))
        frames = np.sort(rng.choice(len(self.train_split), n, replace=False))
        rebuilt, report = mapnet_from_onnx(path, self.train_split.labels['route_map'][frames])
        if report['config'] != net.config():
            raise ModelFileError(f'{path}: holds {report["config"]}, the data set needs '
                                 f'{net.config()}')
        load_state(net, rebuilt.state_dict(), path)
        self._log(f'MapNet initialised from {path} (BatchNorm rebuilt on {n} training route '
                  f'maps; max |torch - onnx| {report["max_abs_diff"]:.1e})')
        return {'path': str(path), **report}

    def _export(self, stages: dict) -> dict:
        """perception.onnx / mapnet.onnx in --out of what this run trained."""
        from multicam_drive.models.export import export_checkpoint

        done = {}
        for kind, trained in (('perception', '1' in stages or '2' in stages),
                              ('mapnet', '3' in stages)):
            if trained:
                r = export_checkpoint(self.out / f'{kind}.pt', self.out / f'{kind}.onnx', kind)
                done[kind] = r['onnx']
                self._log(f'exported {r["onnx"]} (max |onnx - torch| {r["max_abs_diff"]:.1e})')
        return done

    def _load_prerequisite(self, net) -> None:
        from multicam_drive.models.checkpoint import load_checkpoint, load_state

        names = ('stage1.pt', 'perception.pt')
        if self.args.select == 'best':
            names = ('best_stage1.pt', *names)
        for name in names:
            path = self.out / name
            if path.is_file():
                ckpt = load_checkpoint(path, 'perception')
                load_state(net, ckpt['state_dict'], path)
                return
        if 'perception' in self.init:     # the --init weights' encoder is the frozen one
            return
        raise ModelFileError(f'{self.out / "stage1.pt"}: no such file (stage 2 trains on the '
                             'frozen stage-1 encoder; run --stages 1 first, or --init)')

    # ------------------------------------------------------------------ stages
    def _run_stage(self, stage: int, net) -> dict:
        import torch

        from multicam_drive.models.checkpoint import load_checkpoint, load_state

        params = self._trainable(stage, net)
        opt = torch.optim.Adam(params, lr=self.lr)
        path = self.out / f'stage{stage}.pt'
        start_epoch, step, done, ips = 0, 0, False, None
        if self.args.resume and path.is_file():
            ckpt = load_checkpoint(path, 'mapnet' if stage == 3 else 'perception')
            load_state(net, ckpt['state_dict'], path)
            try:
                opt.load_state_dict(ckpt['optimizer'])
            except (KeyError, ValueError, RuntimeError) as exc:
                raise ModelFileError(f'{path}: optimizer state does not match stage {stage} '
                                     f'({exc})') from None
            start_epoch, step = int(ckpt['epoch']), int(ckpt['step'])
            cap = self.args.max_steps
            done = start_epoch >= self.epochs[stage] or (cap is not None and step >= cap)
            ips = ckpt.get('images_per_s')
            self._log(f'stage {stage}: resumed from {path} after epoch {start_epoch}'
                      + (' (done)' if done else ''))
        self.history = [h for h in self.history
                        if h['stage'] != stage or h['epoch'] <= start_epoch]
        init_val = {}
        if (start_epoch == 0 and self.rank == 0
                and ('mapnet' if stage == 3 else 'perception') in self.init):
            # the initial weights on the validation frames, before any step: what the
            # fine-tune is measured against
            init_val = {f'init_{k}': v for k, v in self._validate(stage, net).items()}
            vals = ' '.join(f'{k}={v:.4g}' for k, v in init_val.items())
            self._log(f'stage {stage} before fine-tuning: {vals}')
        model = self._wrap(stage, net)
        epochs = self.epochs[stage]
        samples_seen, train_time = 0, 0.0
        epoch = start_epoch
        while not done and epoch < epochs:
            t0 = time.perf_counter()
            loss, n_samples, step, hit_cap = self._train_epoch(stage, net, model, opt, epoch,
                                                               step)
            train_time += time.perf_counter() - t0
            samples_seen += n_samples
            epoch += 1
            done = hit_cap or epoch >= epochs
            val = self._validate(stage, net) if self.rank == 0 else {}
            total_samples = n_samples * self.world
            ips = samples_seen * self.world / max(train_time, 1e-9)
            record = {'stage': stage, 'epoch': epoch, 'step': step, 'train_loss': loss,
                      'images_per_s': round(ips, 2), 'samples': total_samples, **val}
            self.history.append(record)
            if self.rank == 0:
                self._save_stage(path, stage, net, opt, epoch, step, done, ips)
                best = self._best_epoch(stage)
                if self.args.select == 'last' or best is None or best == epoch:
                    self._save_final(stage, net)
                if best == epoch:
                    self._save_best(stage, net, epoch)
                self._write_curves()
                vals = ' '.join(f'{k}={v:.4g}' for k, v in val.items()
                                if isinstance(v, float))
                self._log(f'stage {stage} epoch {epoch}/{epochs}: train_loss={loss:.4g} '
                          f'{vals} ({ips:.1f} samples/s)')
            self._barrier()
        print(f'train: rank {self.rank}/{self.world} stage {stage}: {step} steps, '
              f'{samples_seen} samples on this rank', file=sys.stderr, flush=True)
        self._barrier()
        best_path = self.out / f'best_stage{stage}.pt'
        best = self._best_epoch(stage)
        if (self.args.select == 'best' and best is not None and best != epoch
                and best_path.is_file()):
            ckpt = load_checkpoint(best_path, 'mapnet' if stage == 3 else 'perception')
            load_state(net, ckpt['state_dict'], best_path)
            self._log(f'stage {stage}: handing on epoch {best} (lowest validation loss)')
        calibrated = (stage == 2 and 'intersection' in self.heads
                      and self._calibrate_intersection(net))
        if self.rank == 0 and (calibrated or not (self.out / ('mapnet.pt' if stage == 3 else
                                                               'perception.pt')).is_file()):
            self._save_final(stage, net)
        last = next((h for h in reversed(self.history) if h['stage'] == stage), {})
        if self.args.select == 'best' and best is not None:
            last = next(h for h in self.history if h['stage'] == stage and h['epoch'] == best)
        return {'name': STAGE_NAMES[stage], 'epochs': epoch, 'steps': step,
                'selected_epoch': best if self.args.select == 'best' and best else epoch,
                'images_per_s': ips, 'checkpoint': str(path), **init_val,
                **{k: v for k, v in last.items() if k.startswith('val_')}}

    def _calibrate_intersection(self, net) -> bool:
        """Shift the intersection head's output bias so that the decision threshold p = 0.5
        maximises the side-camera accuracy on the validation seeds.

        Stage 2 adds the center camera's intersection frames as extra positives (side-camera
        positives are scarce), so the training prior of "intersection" is higher than a side
        camera's: the raw head over-calls intersections. The shift is one scalar folded into
        ``fc.bias`` (the exported graph is unchanged); every rank computes the same value from
        the same validation frames. Returns False (nothing changed) without validation frames.
        """
        import torch

        from multicam_drive.models.networks import normalize_images

        split = self.val_split
        if len(split) == 0:
            return False
        net.eval()
        logits, labels = [], []
        with torch.no_grad():
            for i in range(0, len(split), 32):
                f = np.arange(i, min(i + 32, len(split)))
                for cam in (0, 2):
                    x = normalize_images(torch.from_numpy(split.images(f, np.full(len(f), cam))))
                    keep = split.weights['intersection'][f, cam] > 0
                    logits.append(net.intersection(net.encoder(x))[:, 0].numpy()[keep])
                    labels.append(split.labels['intersection'][f, cam][keep] > 0)
        z, y = np.concatenate(logits), np.concatenate(labels)
        shift, acc0, acc = best_threshold(z, y)
        with torch.no_grad():
            net.intersection.fc.bias -= float(shift)
        self.calibration = {'val_intersection_logit_shift': float(shift),
                            'val_intersection_accuracy_uncalibrated': acc0,
                            'val_intersection_accuracy_calibrated': acc}
        self._log(f'stage 2: intersection threshold calibrated on the validation seeds: logit '
                  f'shift {shift:+.3f}, side-camera accuracy {acc0:.4f} -> {acc:.4f}')
        return True

    def _trainable(self, stage: int, net) -> list:
        if stage == 1:
            return list(net.encoder.parameters()) + list(net.bottom.parameters())
        if stage == 2:
            for name in ('encoder', *STAGE2_HEADS):
                if name not in self.heads:
                    getattr(net, name).requires_grad_(False)
            return [p for h in self.heads for p in getattr(net, h).parameters()]
        return list(net.parameters())

    def _wrap(self, stage: int, net):
        import torch
        from torch import nn

        if stage == 1:
            if self.args.channels_last:
                net.encoder.to(memory_format=torch.channels_last)

            class Stage1(nn.Module):
                def __init__(self, n):
                    super().__init__()
                    self.encoder, self.bottom = n.encoder, n.bottom

                def forward(self, x):
                    return self.bottom(self.encoder(x))

            model = Stage1(net)
        elif stage == 2:
            class Stage2(nn.Module):
                def __init__(self, n):
                    super().__init__()
                    self.steering, self.intersection = n.steering, n.intersection

                def forward(self, fs, fi):
                    return self.steering(fs)[:, 0], self.intersection(fi)[:, 0]

            model = Stage2(net)
        else:
            model = net
        if self.world > 1:
            from torch.nn.parallel import DistributedDataParallel

            model = DistributedDataParallel(model)
        if stage == 1 and self.args.compile:
            model = torch.compile(model)
        return model

    # ------------------------------------------------------------------ one epoch
    def _samples(self, stage: int, split) -> dict:
        """The training samples of ``stage``; a sample whose labels all weigh 0 (source
        ``none``, models/label_weights.py) is left out, as it could teach nothing."""
        n = len(split)
        frames = np.arange(n)
        w = split.weights
        if stage == 1:
            f, c = np.repeat(frames, 3), np.tile(np.arange(3), n)
            keep = w['bottom'][f, c].max(axis=1, initial=0.0) > 0 if n else np.zeros(0, bool)
            return {'frames': f[keep], 'cams': c[keep]}
        if stage == 2:
            inter = split.labels['intersection']
            pos_center = frames[(inter[:, 1] > 0) & (w['intersection'][:, 1] > 0)]
            f_i = np.concatenate([frames, frames, pos_center])
            c_i = np.concatenate([np.zeros(n, int), np.full(n, 2), np.ones(len(pos_center),
                                                                           int)])
            keep = w['intersection'][f_i, c_i] > 0
            f_i, c_i = f_i[keep], c_i[keep]
            return {'frames': frames[w['steering'] > 0],
                    'inter_frames': f_i, 'inter_cams': c_i,
                    'inter_labels': inter[f_i, c_i].astype(np.float32),
                    'inter_weights': w['intersection'][f_i, c_i]}
        return {'frames': frames[w['command'] > 0]}

    def _steer_weight(self, split, frames: np.ndarray) -> np.ndarray:
        """Per-frame weight of the steering loss: the label's weight, and 0 for turn_ahead
        frames when masked (also where turn_ahead is unknown, its command unlabelled: the
        frame may be one)."""
        w = split.weights['steering'][frames]
        if not self.args.mask_turn_ahead:
            return w
        ahead = (split.labels['turn_ahead'][frames] > 0) | (split.weights['command'][frames]
                                                            <= 0)
        return np.where(ahead, 0.0, w).astype(np.float32)

    def _batch_plan(self, n: int, rng: np.random.Generator) -> list[np.ndarray]:
        b = self.args.batch_size
        perm = rng.permutation(n)
        steps = max(1, n // b)
        return [perm[s * b:(s + 1) * b][self.rank::self.world] for s in range(steps)]

    def _train_epoch(self, stage, net, model, opt, epoch, step):
        import torch
        import torch.nn.functional as F
        from tqdm import tqdm

        from multicam_drive.models.augment import (
            augment_images,
            flip_bottom,
            rotate_maps,
            shift_maps,
        )
        from multicam_drive.models.networks import normalize_images

        seed = [self.args.seed, stage, epoch]
        rng = np.random.default_rng(seed)
        gen = torch.Generator().manual_seed(int(np.random.default_rng(seed + [self.rank])
                                                .integers(2**62)))
        split = self.train_split
        s = self._samples(stage, split)
        if len(s['frames']) == 0:
            raise DatasetError(f'{self.data.root}: stage {stage} ({STAGE_NAMES[stage]}) has no '
                               'labelled training frame (every label of its kind has source '
                               'none or confidence 0)')
        plan = self._batch_plan(len(s['frames']), rng)
        if stage == 2:
            n_i = len(s['inter_frames'])
            reps = math.ceil(len(plan) * self.args.batch_size / max(n_i, 1)) + 1
            inter_perm = np.concatenate([rng.permutation(n_i) for _ in range(reps)])
            per = self.args.batch_size
            inter_plan = [inter_perm[k * per:(k + 1) * per][self.rank::self.world]
                          for k in range(len(plan))]
            net.encoder.eval()
        model.train()
        if stage == 2:
            net.encoder.eval()
        cap = self.args.max_steps
        total, count, seen = 0.0, 0, 0
        hit_cap = False
        bar = tqdm(plan, desc=f'stage {stage} epoch {epoch + 1}/{self.epochs[stage]}',
                   unit='batch', leave=False, dynamic_ncols=True,
                   disable=self.rank != 0 or self.args.no_progress or None)
        for k, idx in enumerate(bar):
            if cap is not None and step >= cap:
                hit_cap = True
                break
            if stage == 1:
                frames, cams = s['frames'][idx], s['cams'][idx]
                x = torch.from_numpy(split.images(frames, cams))
                y = torch.from_numpy(split.labels['bottom'][frames, cams].astype(np.int64))
                wb = torch.from_numpy(split.weights['bottom'][frames, cams])
                flip = torch.rand(len(idx), generator=gen) < 0.5
                x = augment_images(x, gen, flip)
                y = flip_bottom(y, flip).clamp_(0, split.height - 1)
                wb = flip_bottom(wb, flip)
                x = normalize_images(x)
                if self.args.channels_last:
                    x = x.contiguous(memory_format=torch.channels_last)
                loss = weighted_loss(F.cross_entropy(model(x), y, reduction='none'), wb)
            elif stage == 2:
                frames = s['frames'][idx]
                ii = inter_plan[k]
                xs = torch.from_numpy(split.images(frames, np.ones(len(frames), int)))
                ys = torch.from_numpy(split.labels['steering'][frames].astype(np.float32))
                ws = torch.from_numpy(self._steer_weight(split, frames))
                xi = torch.from_numpy(split.images(s['inter_frames'][ii], s['inter_cams'][ii]))
                yi = torch.from_numpy(s['inter_labels'][ii])
                wi = torch.from_numpy(s['inter_weights'][ii])
                flip = (torch.rand(len(frames), generator=gen) < 0.5) & self.args.flip_steering
                xs = augment_images(xs, gen, flip)
                ys = torch.where(flip, -ys, ys)
                xi = augment_images(xi, gen, torch.zeros(len(ii), dtype=torch.bool))
                with torch.no_grad():
                    f = net.encoder(normalize_images(torch.cat([xs, xi])))
                ps, pi = model(f[:len(frames)], f[len(frames):])
                loss = 0.0
                if 'steering' in self.heads:
                    loss = loss + weighted_loss((torch.tanh(ps) - ys) ** 2, ws)
                if 'intersection' in self.heads:
                    loss = loss + weighted_loss(F.binary_cross_entropy_with_logits(
                        pi, yi, reduction='none'), wi)
            else:
                frames = s['frames'][idx]
                m = torch.from_numpy(split.labels['route_map'][frames].astype(np.float32))
                y = torch.from_numpy(split.labels['command'][frames].astype(np.int64))
                wc = torch.from_numpy(split.weights['command'][frames])
                flip = torch.rand(len(idx), generator=gen) < 0.5
                m = torch.where(flip[:, None, None], m.flip(2), m)
                m = rotate_maps(m, gen, self.args.map_rotate, split.map_ego_row)
                m = shift_maps(m, gen, self.args.map_shift)
                y = torch.where(flip, 2 - y, y)
                loss = weighted_loss(F.cross_entropy(model(m[:, None]), y, reduction='none'),
                                     wc)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            step += 1
            total += float(loss.detach())
            count += 1
            seen += len(idx)
            if count % 10 == 0 or count == 1:
                bar.set_postfix(loss=f'{total / count:.4f}')
        else:
            hit_cap = cap is not None and step >= cap
        bar.close()
        return total / max(count, 1), seen, step, hit_cap

    # ------------------------------------------------------------------ validation
    def _validate(self, stage: int, net) -> dict:
        """Validation metrics on the held-out seeds (rank 0)."""
        import torch
        import torch.nn.functional as F

        from multicam_drive.models.networks import normalize_images

        split = self.val_split
        if len(split) == 0:
            return {}
        net.eval()
        s = self._samples(stage, split)
        out: dict = {}
        with torch.no_grad():
            if stage == 1:
                losses, errs, wts = [], [], []
                for i in range(0, len(s['frames']), 64):
                    f, c = s['frames'][i:i + 64], s['cams'][i:i + 64]
                    x = normalize_images(torch.from_numpy(split.images(f, c)))
                    y = torch.from_numpy(split.labels['bottom'][f, c].astype(np.int64))
                    logits = net.bottom(net.encoder(x))
                    losses.append(F.cross_entropy(logits, y, reduction='none'))
                    errs.append((logits.argmax(1) - y).abs().float())
                    wts.append(torch.from_numpy(split.weights['bottom'][f, c]))
                if not wts:
                    return {}
                wts = torch.cat(wts)
                out['val_loss'] = float(weighted_loss(torch.cat(losses), wts))
                out['val_bottom_mae_px'] = float(weighted_loss(torch.cat(errs), wts))
            elif stage == 2:
                sq, wts, wall, wint, correct = [], [], [], [], []
                for i in range(0, len(split), 32):
                    f = np.arange(i, min(i + 32, len(split)))
                    imgs = np.concatenate([split.images(f, np.full(len(f), c)) for c in range(3)])
                    _, st, it = net(normalize_images(torch.from_numpy(imgs)))
                    n = len(f)
                    sq.append((torch.tanh(st[n:2 * n]) - torch.from_numpy(
                        split.labels['steering'][f].astype(np.float32))) ** 2)
                    wts.append(torch.from_numpy(self._steer_weight(split, f)))
                    wall.append(torch.from_numpy(split.weights['steering'][f]))
                    lab = split.labels['intersection'][f][:, [0, 2]].T.reshape(-1)
                    wint.append(torch.from_numpy(
                        split.weights['intersection'][f][:, [0, 2]].T.reshape(-1)))
                    pred = torch.cat([it[:n], it[2 * n:]]) > 0
                    correct.append(torch.from_numpy(pred.numpy() == (lab > 0)).float())
                sq, wts = torch.cat(sq), torch.cat(wts)
                # the loss's frames (turn_ahead left out with --mask-turn-ahead), and all
                out['val_steering_rmse'] = float(weighted_loss(sq, wts).sqrt())
                out['val_steering_rmse_all'] = float(weighted_loss(sq, torch.cat(wall)).sqrt())
                out['val_intersection_accuracy'] = float(weighted_loss(torch.cat(correct),
                                                                       torch.cat(wint)))
                out['val_loss'] = out['val_steering_rmse'] ** 2 + (1 - out[
                    'val_intersection_accuracy'])
            else:
                m = torch.from_numpy(split.labels['route_map'].astype(np.float32))[:, None]
                y = torch.from_numpy(split.labels['command'].astype(np.int64))
                w = torch.from_numpy(split.weights['command'])
                logits = net(m)
                out['val_loss'] = float(weighted_loss(F.cross_entropy(logits, y,
                                                                      reduction='none'), w))
                out['val_command_accuracy'] = float(weighted_loss(
                    (logits.argmax(1) == y).float(), w))
        return out

    # ------------------------------------------------------------------ files
    def _save_stage(self, path, stage, net, opt, epoch, step, done, ips) -> None:
        from multicam_drive.models.checkpoint import save_checkpoint

        save_checkpoint(path, {
            'kind': 'mapnet' if stage == 3 else 'perception', 'config': net.config(),
            'state_dict': net.state_dict(), 'optimizer': opt.state_dict(), 'stage': stage,
            'epoch': epoch, 'epochs': self.epochs[stage], 'step': step, 'done': done,
            'seed': self.args.seed, 'images_per_s': ips,
            'train_seeds': self.train_seeds, 'val_seeds': self.val_seeds})
        (self.out / 'history.json').write_text(json.dumps({'epochs': self.history}, indent=1))

    def _best_epoch(self, stage: int) -> int | None:
        """The epoch of ``stage`` with the lowest validation loss (first on ties), if any."""
        hs = [h for h in self.history if h['stage'] == stage and 'val_loss' in h]
        return min(hs, key=lambda h: (h['val_loss'], h['epoch']))['epoch'] if hs else None

    def _save_best(self, stage, net, epoch) -> None:
        from multicam_drive.models.checkpoint import save_checkpoint

        save_checkpoint(self.out / f'best_stage{stage}.pt', {
            'kind': 'mapnet' if stage == 3 else 'perception', 'config': net.config(),
            'state_dict': net.state_dict(), 'epoch': epoch})

    def _save_final(self, stage, net) -> None:
        from multicam_drive.models.checkpoint import save_checkpoint

        name = 'mapnet.pt' if stage == 3 else 'perception.pt'
        last = next((h for h in reversed(self.history) if h['stage'] == stage), {})
        best = self._best_epoch(stage)
        if self.args.select == 'best' and best is not None:
            last = next(h for h in self.history if h['stage'] == stage and h['epoch'] == best)
        save_checkpoint(self.out / name, {
            'kind': 'mapnet' if stage == 3 else 'perception', 'config': net.config(),
            'state_dict': net.state_dict(), 'stages': [stage] if stage == 3 else
            list(range(1, stage + 1)), 'seed': self.args.seed,
            'train_seeds': self.train_seeds, 'val_seeds': self.val_seeds,
            'metrics': {**{k: v for k, v in last.items() if k.startswith('val_')},
                        **(self.calibration if stage == 2 else {})}})

    def _write_curves(self) -> None:
        if not self.args.curves:
            return
        # a panel for each stage this run trains or has history of (not empty ones)
        shown = [st for st in (1, 2, 3)
                 if st in self.stages or any(h['stage'] == st for h in self.history)]
        write_curves(self.out / 'curves.png',
                     [(f'stage {stage}: {STAGE_NAMES[stage]}',
                       [h for h in self.history if h['stage'] == stage]) for stage in shown])


def weighted_loss(values, weights):
    """``sum(w * v) / max(sum(w), WEIGHT_FLOOR)`` on tensors: every loss's reduction, the
    rule of multicam_drive.models.label_weights.weighted_mean (with every weight 1, the mean)."""
    from multicam_drive.models.label_weights import WEIGHT_FLOOR

    w = weights.to(values.dtype)
    return (values * w).sum() / w.sum().clamp(min=WEIGHT_FLOOR)


INIT_KINDS = ('perception', 'mapnet')


def resolve_init(paths: list[str]) -> dict[str, Path]:
    """``--init`` values -> {kind: file}: a file's kind from its ONNX metadata or checkpoint,
    a folder's ``perception`` / ``mapnet`` files (``.pt`` where both are there: the trained
    state itself). ModelFileError for a missing or unknown file, UsageError for one kind
    given twice."""
    out: dict[str, Path] = {}

    def add(kind: str, path: Path) -> None:
        if kind in out:
            raise UsageError(f'--init: two {kind} files ({out[kind]}, {path})')
        out[kind] = path

    for text in paths or []:
        path = Path(text)
        if path.is_dir():
            found = [(k, next((path / f'{k}{ext}' for ext in ('.pt', '.onnx')
                               if (path / f'{k}{ext}').is_file()), None)) for k in INIT_KINDS]
            if not any(f for _, f in found):
                raise ModelFileError(f'{path}: holds no perception or mapnet .onnx / .pt')
            for kind, f in found:
                if f is not None:
                    add(kind, f)
        elif not path.is_file():
            raise ModelFileError(f'{path}: no such file (expected a perception or mapnet '
                                 '.onnx / .pt, or a folder of them)')
        elif path.suffix == '.onnx':
            add(_onnx_kind(path), path)
        else:
            from multicam_drive.models.checkpoint import load_checkpoint

            kind = load_checkpoint(path)['kind']
            if kind not in INIT_KINDS:
                raise ModelFileError(f'{path}: holds a {kind!r} model, expected perception or '
                                     'mapnet')
            add(kind, path)
    return out


def _onnx_kind(path: Path) -> str:
    import onnx

    try:
        model = onnx.load(str(path), load_external_data=False)
    except Exception as exc:  # truncated protobuf, not an ONNX file ...
        raise ModelFileError(f'{path}: not a readable ONNX model: {exc}') from None
    kind = {p.key: p.value for p in model.metadata_props}.get('kind')
    if kind not in INIT_KINDS:
        raise ModelFileError(f'{path}: kind {kind!r}, expected perception or mapnet (an ONNX '
                             'file written by multicam-drive export or train)')
    return kind


def best_threshold(logits: np.ndarray, labels: np.ndarray) -> tuple[float, float, float]:
    """The logit threshold that classifies ``labels`` (bool) best from ``logits``, as
    ``(threshold, accuracy at 0, accuracy at threshold)``. Candidates are 0 and the midpoints
    between sorted logits; ties go to the candidate closest to 0."""
    z = np.asarray(logits, np.float64)
    y = np.asarray(labels, bool)
    if len(z) == 0:
        return 0.0, 0.0, 0.0
    correct0 = int(((z > 0) == y).sum())
    order = np.argsort(z)
    zs, ys = z[order], y[order]
    # threshold between zs[k-1] and zs[k]: predict positive for indices >= k
    pos_above = np.concatenate([np.cumsum(ys[::-1])[::-1], [0]])       # positives at >= k
    neg_below = np.concatenate([[0], np.cumsum(~ys)])                  # negatives at < k
    correct = pos_above + neg_below
    cand = np.concatenate([[zs[0] - 1.0], (zs[1:] + zs[:-1]) / 2, [zs[-1] + 1.0]])
    best = correct.max()
    if correct0 >= best:
        return 0.0, correct0 / len(z), correct0 / len(z)
    ks = np.nonzero(correct == best)[0]
    t = float(cand[ks[np.argmin(np.abs(cand[ks]))]])
    return t, correct0 / len(z), float(((z > t) == y).mean())


def write_curves(path: Path, panels: list[tuple[str, list[dict]]]) -> None:
    """One panel per (title, epoch records with ``epoch``, ``train_loss`` and optionally
    ``val_loss``): train and validation loss against the epoch, saved as a PNG."""
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(panels), figsize=(4 * len(panels), 3.5), squeeze=False)
    for ax, (title, hs) in zip(axes[0], panels):
        ax.set_title(title)
        ax.set_xlabel('epoch')
        if hs:
            ep = [h['epoch'] for h in hs]
            ax.plot(ep, [h['train_loss'] for h in hs], 'o-', label='train loss')
            if 'val_loss' in hs[0]:
                ax.plot(ep, [h['val_loss'] for h in hs], 's-', label='val loss')
            ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)
