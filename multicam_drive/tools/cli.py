"""`multicam-drive`: the one command for everything a user does.

Each subcommand lives in its own module exposing ``add_arguments(parser)`` and
``run(args) -> int``; modules are imported only when their subcommand runs, so ``--help``
stays fast and never imports torch or rclpy.
"""
from __future__ import annotations

import argparse
import importlib
import sys

from multicam_drive import __version__

# name -> (module under multicam_drive, one-line help). Order is the order shown in --help.
SUBCOMMANDS: dict[str, tuple[str, str]] = {
    'demo': ('tools.demo', 'simulator + every node as separate processes over DDS; '
             'writes a video and a report'),
    'up': ('tools.up', 'start the node graph for a real robot from a params file'),
    'dataset': ('sim.dataset', 'generate labelled frames in the simulator'),
    'sim': ('tools.sim_tools', 'simulator tools: snapshot | bench | expert-check'),
    'train': ('models.train', 'train the perception networks and MapNet (three stages)'),
    'train-e2e': ('models.train_e2e', 'train an end-to-end baseline policy (pilotnet, dronet, '
                  'mve2e, dave, five_action, alvinn, alvinn_attention)'),
    'train-rl': ('models.train_rl', 'train a lane-following policy by PPO in the lane gym '
                 '(cnn, stack, lstm, gtrxl; seed 004)'),
    'evaluate-rl': ('tools.evaluate_rl', "seed 004's evaluation of the PPO policies in the "
                    'lane gym (Tables 6.1-6.3)'),
    'export': ('models.export', 'export trained checkpoints to ONNX'),
    'evaluate-offline': ('models.evaluate_offline', 'Table I metrics on held-out data'),
    'evaluate': ('tools.evaluate', 'closed-loop benchmark: Table II, avoidance rate'),
    'bag': ('tools.bag', 'rosbag2 tools without a ROS install: record | play | info'),
    'view': ('tools.view', 'watch it drive in Foxglove: live view server, or a bag as MCAP'),
    'review': ('tools.review', 'see and correct a data set\'s labels in a local web page'),
    'bench': ('tools.bench_graph', 'pipeline throughput and latency over DDS'),
    'bench-core': ('tools.bench_core', 'time one fusion + controller core step'),
    'transport': ('tools.transport_bench', 'camera frames between processes: frames sent / '
                  'received per size, encoding and transport (docs/transport.md)'),
    'fuzz': ('tools.fuzz', 'malformed messages through msg_bridges and running nodes'),
    'soak': ('tools.soak', 'kill and restart nodes of the running graph: recovery trials, '
             'or a soak with random kills and camera dropouts'),
    'version': ('tools.cli', 'print the package version'),
}
# `<command> <word>` that another module runs: `dataset from-bag` labels a recorded drive
# while `dataset` alone generates labelled frames in the simulator
SUB_SUBCOMMANDS: dict[tuple[str, str], str] = {('dataset', 'from-bag'): 'tools.from_bag'}


def add_arguments(parser: argparse.ArgumentParser) -> None:  # for `version`
    del parser


def run(args: argparse.Namespace) -> int:  # for `version`
    del args
    print(f'multicam_drive {__version__}')
    return 0


def build_parser(argv: list[str]) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog='multicam-drive',
        description='Drive a robot from three cameras (multi-camera perception navigation).')
    parser.add_argument('--version', action='version', version=f'multicam_drive {__version__}')
    sub = parser.add_subparsers(dest='command', metavar='<command>')
    words = [a for a in argv if not a.startswith('-')]
    wanted = words[0] if words else None
    for name, (module_name, help_text) in SUBCOMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        if name == wanted:
            module_name = SUB_SUBCOMMANDS.get((name, words[1] if len(words) > 1 else ''),
                                              module_name)
            module = _load(module_name, name)
            module.add_arguments(p)
            p.set_defaults(_run=module.run)
    return parser


def _load(module_name: str, name: str):
    try:
        return importlib.import_module(f'multicam_drive.{module_name}')
    except ModuleNotFoundError as exc:
        if exc.name and module_name.startswith(exc.name):
            raise SystemExit(f'multicam-drive {name}: not available in this version '
                             f'({module_name} is not installed)') from None
        raise


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser(argv)
    args = parser.parse_args(argv)
    if not getattr(args, '_run', None):
        parser.print_help()
        return 0 if args.command is None else 2
    try:
        return int(args._run(args) or 0)
    except KeyboardInterrupt:
        return 130


if __name__ == '__main__':
    sys.exit(main())
