"""``multicam-drive bag``: rosbag2 tools without a ROS install (record | play | info | convert).

* ``bag record --out BAG [--storage mcap|sqlite3] [--duration S] TOPIC... | --all``
* ``bag play BAG [--rate R] [--loop] [--start S] [--remap FROM:=TO ...] [--topics T ...]
  [--clock]``
* ``bag info BAG [--json]``
* ``bag convert SRC.bag DST [--storage mcap|sqlite3]`` (ROS 1 -> rosbag2, like rosbags-convert)

Errors (missing / truncated / corrupted bag, absent topic, ...) print one line naming the
file and the problem and exit 1. rclpy is imported only by ``record`` and ``play``.
"""
from __future__ import annotations

import argparse
import json
import sys

from multicam_drive.bags.rosbag2 import STORAGES, BagError, bag_info, convert_ros1, format_info


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the ``record``/``play``/``info``/``convert`` sub-subcommands."""
    sub = parser.add_subparsers(dest='bag_command', metavar='<record|play|info|convert>')

    rec = sub.add_parser('record', help='record topics to a rosbag2')
    rec.add_argument('topics', nargs='*', metavar='TOPIC', help='topics to record')
    rec.add_argument('--all', '-a', action='store_true', dest='all_topics',
                     help='record every topic (except /rosout, /parameter_events)')
    rec.add_argument('--out', '-o', required=True, help='output bag directory (must not exist)')
    rec.add_argument('--storage', '-s', choices=sorted(STORAGES), default='mcap')
    rec.add_argument('--duration', '-d', type=float, default=None,
                     help='stop after this many seconds (default: until Ctrl-C / SIGTERM)')
    rec.add_argument('--discovery-timeout', type=float, default=10.0,
                     help='warn when a named topic has no publisher after this many seconds')
    rec.add_argument('--metadata-version', type=int, choices=(8, 9), default=9)

    play = sub.add_parser('play', help='publish a bag on its recorded schedule')
    play.add_argument('bag', help='bag directory (or .mcap / .db3 file)')
    play.add_argument('--rate', '-r', type=float, default=1.0, help='speed factor (default 1)')
    play.add_argument('--loop', '-l', action='store_true', help='repeat until Ctrl-C')
    play.add_argument('--start', type=float, default=0.0, metavar='S',
                      help='start S seconds into the bag')
    play.add_argument('--remap', nargs='+', action='extend', default=[], metavar='FROM:=TO',
                      help='publish topic FROM on TO')
    play.add_argument('--topics', nargs='+', action='extend', default=None, metavar='TOPIC',
                      help='play only these topics (each must be in the bag)')
    play.add_argument('--clock', action='store_true', help='publish /clock from bag time')
    play.add_argument('--clock-hz', type=float, default=40.0)
    play.add_argument('--wait', type=float, default=5.0, metavar='S',
                      help='wait up to S seconds for a subscriber on every topic (default 5)')
    play.add_argument('--subscribers', nargs='+', action='extend', default=[],
                      metavar='TOPIC=N',
                      help='during --wait, wait for N matched subscribers on TOPIC (as '
                           'published, after --remap) instead of one, e.g. /clock=3 for three '
                           'nodes on sim time')
    play.add_argument('--delay', type=float, default=0.5, metavar='S',
                      help='then sleep S seconds more before the first message (default 0.5)')
    play.add_argument('--quiet', '-q', action='store_true')

    info = sub.add_parser('info', help='storage, duration, start/end, counts per topic')
    info.add_argument('bag')
    info.add_argument('--json', action='store_true', help='print JSON')

    conv = sub.add_parser('convert', help='convert a ROS 1 .bag to a rosbag2')
    conv.add_argument('src')
    conv.add_argument('dst')
    conv.add_argument('--storage', '-s', choices=sorted(STORAGES), default='mcap')
    parser.set_defaults(_bag_parser=parser)


def run(args: argparse.Namespace) -> int:
    """Dispatch; a :class:`BagError` becomes one line on stderr and exit status 1."""
    cmd = getattr(args, 'bag_command', None)
    if cmd is None:
        args._bag_parser.print_help()
        return 2
    try:
        if cmd == 'info':
            info = bag_info(args.bag)
            print(json.dumps(info.to_dict(), indent=2) if args.json else format_info(info))
            return 0
        if cmd == 'convert':
            convert_ros1(args.src, args.dst, args.storage)
            print(f'converted {args.src} -> {args.dst} ({args.storage})')
            return 0
        if cmd == 'play':
            from multicam_drive.bags.player import play
            from multicam_drive.drive_nodes.transport import apply_profile

            apply_profile()      # a camera bag's frames: whole over shared memory
            return play(args.bag, rate=args.rate, loop=args.loop, start_s=args.start,
                        remaps=args.remap, topics=args.topics, clock=args.clock,
                        clock_hz=args.clock_hz, wait_s=args.wait, delay_s=args.delay,
                        subscribers=args.subscribers, quiet=args.quiet)
        if cmd == 'record':
            from multicam_drive.bags.recorder import record

            return record(args.out, args.topics, args.all_topics, args.storage,
                          args.duration, args.discovery_timeout, args.metadata_version)
    except BagError as exc:
        print(f'multicam-drive bag {cmd}: error: {exc}', file=sys.stderr)
        return 1
    return 2
