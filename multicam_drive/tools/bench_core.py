"""`multicam-drive bench-core`: time one fusion + controller core step on random
bottom-pixel rows, the work the two nodes do per frame without ROS: FusionPipeline (frame
matching, free-space memory, indicators, Algorithm 1) and the controller's
DriveSupervisor.tick (output shaping and safety). Prints the figure; not a test."""
from __future__ import annotations

import argparse
import json
import time

import numpy as np

from multicam_drive.core.controller import DriveSupervisor
from multicam_drive.core.fusion import NS, FusionConfig, FusionPipeline


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('--steps', type=int, default=20000, help='timed steps')
    parser.add_argument('--width', type=int, default=160)
    parser.add_argument('--height', type=int, default=128)
    parser.add_argument('--json', action='store_true', help='print JSON only')


def run(args: argparse.Namespace) -> int:
    rng = np.random.default_rng(0)
    w, h = args.width, args.height
    frames = rng.uniform(h / 4, h - 1, size=(64, 3, w)).astype(np.float32)
    commands = ('turn_left', 'go_forward', 'turn_right')
    fusion = FusionPipeline(FusionConfig(image_height=h))
    sup = DriveSupervisor(enabled=True)
    period = NS // 20

    def one(i: int) -> None:
        f, t = frames[i % 64], i * period
        fusion.set_command(commands[i % 3], t)
        fusion.add_odom(t, 0.8, t)
        for k, side in ((0, 'left'), (2, 'right')):
            fusion.add_side_rows(side, t, f[k], t)
            fusion.add_side_probability(side, t, 0.7 if k == 0 else 0.3, t)
        fusion.add_center_steering(t, 0.1, t)
        fusion.add_center_rows(t, 'center_camera', f[1], t)
        step = fusion.step(t)
        sup.set_decision(step.decision, t / NS, t)
        sup.tick(t / NS, fresh_input=True)

    for i in range(500):
        one(i)
    t0 = time.perf_counter()
    for i in range(500, 500 + args.steps):
        one(i)
    ms = (time.perf_counter() - t0) / args.steps * 1e3
    result = {'core_step_ms': round(ms, 4), 'steps': args.steps, 'width': w, 'height': h}
    print(json.dumps(result) if args.json else
          f'fusion + controller core step: {ms:.4f} ms ({args.steps} steps, {w}x{h})')
    return 0
