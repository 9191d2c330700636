"""`multicam-drive soak`: SIGKILL and restart nodes of the running robot graph and measure
how it comes back (docs/faults.md, "Restarting a killed node").

Two modes, both on the robot graph (:func:`multicam_drive.graph.robot_graph`: camera_ingest
x3, perception, route_command, indicator_fusion, drive_controller) driven by the simulator
in real time (``sim_vehicle mode:=realtime``, 20 Hz cameras, the shipped weights):

* ``--trials N --node NAME``: N kill-and-restart trials of one node (:data:`TARGETS`); per
  trial the recovery time (SIGKILL -> the restarted node's first output seen by the graph
  *and* a nonzero ``cmd_vel`` after it) and the delivered rate: what reached the restarted
  node's input reader after the restart (its /diagnostics ``<input>_arrived`` +
  ``<input>_skipped``, :func:`~multicam_drive.tools.soak_rules.received`), over what its old
  senders sent over the same seconds (1.0 = the old processes deliver it all they send);
  what it processed is reported beside it (``processed``);
* ``--minutes M``: the closed loop for M minutes with random kills (every node but the
  simulator), restarts after a random delay and camera dropouts (a camera_ingest stopped
  with SIGSTOP for a while, then SIGCONT), reporting kills, recoveries, stalls,
  interventions, the RSS growth of every node and whether RSS stayed flat
  (:func:`~multicam_drive.tools.soak_rules.rss_flat`, on each process's own memory: RSS
  less the Fast DDS shared-memory pages it maps; docs/faults.md says why); it exits 1 on a
  stall, an unrecovered fault or RSS not flat.

Nothing is watched from a participant created after a kill: the harness's one node (the
"user": it sends ``enable`` and reads ``cmd_vel``, /diagnostics, the simulator's events and
the restarted node's output) is created before the first process starts, as a robot's
fusion and controller are when perception restarts. The controller comes back disabled, so
after its restart the harness sends ``enable`` once its /diagnostics say ``disabled``, as a
user would (again after 2 s if still disabled).

The rules, statistics and reports are in :mod:`multicam_drive.tools.soak_rules` (ROS-free,
unit-tested in test/test_soak.py); :mod:`multicam_drive.tools.soak_graph` runs the graph.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

from multicam_drive.tools.soak_rules import TARGETS, format_soak, format_trials, soak_markdown

# ------------------------------------------------------------------ command line

def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('--minutes', type=float, default=None,
                        help='soak: the closed loop for this long with random kills and '
                        'camera dropouts')
    parser.add_argument('--trials', type=int, default=None,
                        help='kill-and-restart trials of --node')
    parser.add_argument('--node', choices=tuple(TARGETS), default='perception',
                        help='the node --trials kills (perception_center: the per-camera '
                        'graph\'s center perception)')
    parser.add_argument('--seed', type=int, default=0, help='fault schedule and world seed')
    parser.add_argument('--transport', default='shipped', metavar='shipped|fastdds-default|FILE',
                        help='shipped: what `ros2 run` gives (the package\'s Fast DDS '
                        'profiles); fastdds-default: Fast DDS\'s own defaults '
                        '(FASTRTPS_DEFAULT_PROFILES_FILE empty); a Fast DDS XML file: that '
                        'profile in every process, for comparison')
    parser.add_argument('--work-dir', default=None, help='node logs (default: a temp folder)')
    parser.add_argument('--out', default=None, help='also write the JSON report here')
    parser.add_argument('--md', default=None,
                        help='soak: also write the report page (figures, Read, stalls, RSS, '
                        'every fault) here, e.g. docs/soak/report.md')
    parser.add_argument('--json', action='store_true', help='print the JSON report')


def soak_command(args: argparse.Namespace) -> str:
    """The command line that made a soak report, for its page."""
    nice = os.nice(0)
    parts = [*(['nice', '-n', str(nice)] if nice else []), 'multicam-drive', 'soak',
             '--minutes', f'{args.minutes:g}', '--seed', str(args.seed)]
    if args.transport != 'shipped':
        parts += ['--transport', args.transport]
    for flag, v in (('--out', args.out), ('--md', args.md)):
        if v:
            parts += [flag, v]
    return ' '.join(parts)


def run(args: argparse.Namespace) -> int:
    if (args.minutes is None) == (args.trials is None):
        print('soak: error: give --minutes N (soak) or --trials N --node NAME',
              file=sys.stderr)
        return 2
    from multicam_drive.tools import soak_graph

    if args.trials is not None:
        report = soak_graph.run_trials(args.node, args.trials, args.seed, args.transport,
                                       args.work_dir)
        text, ok = format_trials(report), report['ok'] == report['trials']
    else:
        report = soak_graph.run_soak(args.minutes, args.seed, args.transport, args.work_dir)
        text = format_soak(report)
        ok = (report['stalls'] == 0 and report['recovered'] == len(report['faults'])
              and report['rss_flat'])
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps(report, indent=1) + '\n')
    if args.md and args.minutes is not None:
        Path(args.md).parent.mkdir(parents=True, exist_ok=True)
        Path(args.md).write_text(soak_markdown(report, soak_command(args)))
    print(json.dumps(report, indent=1) if args.json else text)
    return 0 if ok else 1
