"""`multicam-drive bench-core`: time one fusion + controller core step (indicators,
Algorithm 1, output shaping) on random bottom-pixel rows. Prints the figure; not a test."""
from __future__ import annotations

import argparse
import json
import time

import numpy as np

from multicam_drive.core.controller import CommandShaper, decide, target_command
from multicam_drive.core.indicators import compute_indicators


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('--steps', type=int, default=20000, help='timed steps')
    parser.add_argument('--width', type=int, default=160)
    parser.add_argument('--height', type=int, default=128)
    parser.add_argument('--json', action='store_true', help='print JSON only')


def run(args: argparse.Namespace) -> int:
    rng = np.random.default_rng(0)
    w, h = args.width, args.height
    frames = rng.uniform(h / 4, h - 1, size=(64, 3, w))
    commands = ('turn_left', 'go_forward', 'turn_right')
    shaper = CommandShaper()

    def one(i: int) -> None:
        f = frames[i % 64]
        ind = compute_indicators(f[1], f[0], f[2], h, commands[i % 3], 0.7, 0.3, 0.8)
        d = decide(ind, 0.1)
        shaper.shape(*target_command(d, 1.0, 1.5), 0.033)

    for i in range(500):
        one(i)
    t0 = time.perf_counter()
    for i in range(args.steps):
        one(i)
    ms = (time.perf_counter() - t0) / args.steps * 1e3
    result = {'core_step_ms': round(ms, 4), 'steps': args.steps, 'width': w, 'height': h}
    print(json.dumps(result) if args.json else
          f'fusion + controller core step: {ms:.4f} ms ({args.steps} steps, {w}x{h})')
    return 0
