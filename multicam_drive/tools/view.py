"""``multicam-drive view``: watch the robot drive in Foxglove (or Lichtblick).

* ``view [--host H] [--port P] [--max-rate HZ] [--use-sim-time] [--mcap-out FILE]``: the
  ``live_view`` node (a Foxglove WebSocket server, ws://127.0.0.1:8765) on the running
  graph; open that address in Foxglove and import docs/foxglove/layout.json.
* ``view --mcap BAG --out FILE.mcap``: a recorded rosbag2 (``multicam-drive bag record``,
  ``ros2 bag record``) converted to an MCAP file with the live view's channels, so it opens
  in the same layout.
* ``view --mcap BAG [--rate R] [--loop]``: the same channels served over the WebSocket at the
  recorded pace (R times), converting only what a client subscribes to.

A bag's topics are matched to what the view reads by name (``/left/image`` or
``/left/image_raw``, ``/left/bottom_pixels`` or the simulator's ``/left/gt/bottom_pixels``,
...); ``--remap FROM:=TO`` names others. Errors print one line and exit 1 (bag) or 2 (usage).
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

# Other names a bag may have recorded a source under (the simulator's and the oracle's),
# tried when the view's own name is absent.
ALIASES: dict[str, tuple[str, ...]] = {
    **{f'{c}/image': (f'{c}/image_raw',) for c in ('left', 'center', 'right')},
    **{f'{c}/bottom_pixels': (f'{c}/gt/bottom_pixels',) for c in ('left', 'center', 'right')},
    'center/steering': ('center/gt/steering',),
    'left/intersection': ('left/gt/intersection',),
    'right/intersection': ('right/gt/intersection',),
    'command': ('gt/command',),
}



def add_view_arguments(parser: argparse.ArgumentParser, what: str = 'it drive') -> None:
    """``--view``, ``--view-host``, ``--view-port``: the live view next to a graph (the demo's,
    ``up``'s), on this computer only unless a host is given."""
    parser.add_argument('--view', action='store_true', help=f'also start live_view: watch {what} '
                        'in Foxglove at ws://HOST:PORT (docs/live_view.md)')
    parser.add_argument('--view-host', default='127.0.0.1', help='live view address '
                        '(default 127.0.0.1: this computer only)')
    parser.add_argument('--view-port', type=int, default=8765, help='live view port '
                        '(default 8765)')

def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``multicam-drive view``."""
    parser.add_argument('--host', default='127.0.0.1',
                        help='WebSocket address (default 127.0.0.1: this computer only)')
    parser.add_argument('--port', type=int, default=8765, help='WebSocket port (default 8765)')
    parser.add_argument('--max-rate', type=float, default=15.0, metavar='HZ',
                        help='live: frames per image channel and second (default 15)')
    parser.add_argument('--image-height', type=int, default=128,
                        help='model input height the bottom-pixel rows refer to (128)')
    parser.add_argument('--use-sim-time', action='store_true', help='live: on /clock')
    parser.add_argument('--scan-from-rows', action='store_true',
                        help='draw the scans from the bottom pixels (no perception running)')
    parser.add_argument('--mcap-out', default='', metavar='FILE',
                        help='live: also record every channel to this MCAP file')
    parser.add_argument('--mcap', default='', metavar='BAG',
                        help='a recorded rosbag2 (directory or .mcap) instead of the live '
                        'graph')
    parser.add_argument('--out', default='', metavar='FILE.mcap',
                        help='with --mcap: write the live view channels here and exit')
    parser.add_argument('--rate', type=float, default=1.0, help='with --mcap: play speed')
    parser.add_argument('--loop', action='store_true', help='with --mcap: play again at end')
    parser.add_argument('--remap', action='append', default=[], metavar='FROM:=TO',
                        help='with --mcap: bag topic FROM is the view\'s TO, e.g. '
                        '/cam0/image:=/left/image (repeatable)')


def run(args: argparse.Namespace) -> int:
    if not args.mcap:
        if args.out:
            print('error: --out needs --mcap BAG (live: --mcap-out FILE)', file=sys.stderr)
            return 2
        return _live(args)
    return _from_bag(args)


def _live(args: argparse.Namespace) -> int:
    """Replace this process with the live_view node (its console script), so Ctrl-C and
    SIGTERM reach the node itself."""
    import os

    from multicam_drive.graph import NodeSpec
    from multicam_drive.share import node_scripts_dir

    params = {'host': args.host, 'port': args.port, 'max_rate_hz': float(args.max_rate),
              'image_height': args.image_height, 'scan_from_rows': bool(args.scan_from_rows)}
    if args.use_sim_time:
        params['use_sim_time'] = True
    if args.mcap_out:
        params['mcap'] = args.mcap_out
    ros = NodeSpec('live_view', 'live_view', params=params).ros_args()
    script = node_scripts_dir() / 'live_view'
    if not script.exists():
        print(f'error: console script live_view is not installed ({script})', file=sys.stderr)
        return 1
    os.execv(str(script), [str(script), *ros])
    return 0                            # not reached


def match_topics(bag_topics: dict[str, str], wanted: list[str], remaps: dict[str, str]
                 ) -> dict[str, str]:
    """Bag topic -> the view's source topic (relative). ``bag_topics``: topic -> type."""
    out: dict[str, str] = {}
    for src, dst in remaps.items():
        if src in bag_topics:
            out[src] = dst.lstrip('/')
    taken = set(out.values())
    for source in wanted:
        if source in taken:
            continue
        for name in (source, *ALIASES.get(source, ())):
            topic = name if name.startswith('/') else '/' + name
            if topic in bag_topics and topic not in out:
                out[topic] = source
                break
    return out


def _from_bag(args: argparse.Namespace) -> int:
    from rclpy.serialization import deserialize_message

    from multicam_drive.bags.rosbag2 import BagError, open_reader, parse_remaps
    from multicam_drive.msg_bridges import BridgeError
    from multicam_drive.msg_bridges.types import msg_class
    from multicam_drive.view import foxglove as fv

    try:
        remaps = parse_remaps(args.remap)
    except ValueError as exc:
        print(f'error: {exc}', file=sys.stderr)
        return 2
    if args.out and Path(args.out).exists():
        print(f'error: {args.out} exists (an MCAP file is never overwritten)', file=sys.stderr)
        return 2
    try:
        reader = open_reader(args.mcap)
    except BagError as exc:
        print(f'error: {exc}', file=sys.stderr)
        return 1
    bag_topics = {c.topic: c.msgtype for c in reader.connections}
    channels = fv.ViewChannels()
    bag_clock = [0.0]
    feeder = fv.Feeder(channels, args.image_height,
                       0.0 if args.out else args.max_rate, args.scan_from_rows,
                       clock=lambda: bag_clock[0])
    matched = match_topics(bag_topics, list(feeder.sources), remaps)
    if not matched:
        print(f'error: {args.mcap}: none of its topics is one the live view shows '
              f'(it has {", ".join(sorted(bag_topics)) or "none"}); use --remap',
              file=sys.stderr)
        reader.close()
        return 1
    classes = {t: msg_class(feeder.sources[s].msg_type) for t, s in matched.items()}
    conns = [c for c in reader.connections if c.topic in matched]
    print(f'view: {len(matched)} bag topics -> the live view: '
          + ', '.join(f'{t} -> {s}' for t, s in sorted(matched.items())), file=sys.stderr)
    rejected: dict[str, int] = {}
    server = writer = None
    try:
        if args.out:
            writer = fv.open_mcap(channels, args.out)
        else:
            if not fv.is_loopback(args.host):
                print(f'warning: {fv.open_host_warning(args.host)}', file=sys.stderr)
            try:
                server = fv.start_server(channels, args.host, args.port)
            except Exception as exc:  # noqa: BLE001 - the SDK raises its own error types
                print(f'error: cannot serve on {args.host}:{args.port}: {exc}',
                      file=sys.stderr)
                return 2
            print(f'view: ws://{args.host}:{server.port} (Ctrl-C stops)', file=sys.stderr)
        while True:
            wall0 = time.monotonic()
            bag0 = None
            for conn, t_ns, raw in reader.messages(connections=conns):
                source = matched[conn.topic]
                bag_clock[0] = t_ns * 1e-9
                if server is not None:
                    bag0 = t_ns if bag0 is None else bag0
                    delay = (t_ns - bag0) * 1e-9 / max(args.rate, 1e-6) - \
                        (time.monotonic() - wall0)
                    if delay > 0:
                        time.sleep(delay)
                    if source not in feeder.wanted_sources():
                        continue
                try:
                    feeder.feed(source, deserialize_message(bytes(raw), classes[conn.topic]),
                                t_ns)
                except (BridgeError, ValueError) as exc:
                    kind = getattr(exc, 'kind', type(exc).__name__)
                    if kind not in rejected:
                        print(f'warning: {conn.topic}: skipped [{kind}]: {exc}',
                              file=sys.stderr)
                    rejected[kind] = rejected.get(kind, 0) + 1
            if writer is not None or not args.loop:
                break
    except KeyboardInterrupt:
        pass
    except Exception as exc:  # noqa: BLE001 - a corrupt bag or the SDK: one line
        print(f'error: {args.mcap}: {type(exc).__name__}: {exc}', file=sys.stderr)
        return 1
    finally:
        if writer is not None:
            writer.close()
        if server is not None:
            server.stop()
        reader.close()
    sent = sum(channels.sent.values())
    print(f'view: {sent} messages' + (f' written to {args.out}' if args.out else ' sent')
          + (f'; skipped {rejected}' if rejected else ''), file=sys.stderr)
    return 0
