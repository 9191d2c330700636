"""``multicam-drive review DIR``: see and correct a data set's labels in a local web page.

Serves the page (multicam_drive/review/review.html) and its JSON API on http://127.0.0.1:PORT
and opens it in the default browser. Every correction is written into the data set's shard
at once (docs/DATASET.md: ``label_source_*`` = manual, ``label_confidence_*`` = 1), so
stopping with Ctrl-C loses nothing. The first line on stdout is the page's address.
"""
from __future__ import annotations

import argparse
import sys


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('dir', help='data set directory (meta.json + shard_*.npz)')
    parser.add_argument('--host', default='127.0.0.1',
                        help='address to serve on (default 127.0.0.1: this computer only)')
    parser.add_argument('--port', type=int, default=8770,
                        help='port (default 8770; 0 picks a free one)')
    parser.add_argument('--no-browser', action='store_true',
                        help='only serve the page; do not open a browser')


def open_host_warning(host: str) -> str:
    return (f'host {host}: the review page is open to other machines; anyone who reaches '
            'this port sees the camera frames and can change the labels')


def run(args: argparse.Namespace) -> int:
    from multicam_drive.core.hosts import is_loopback
    from multicam_drive.review.labels import ReviewError, ReviewSet
    from multicam_drive.review.server import make_server

    try:
        dataset = ReviewSet(args.dir)
    except ReviewError as exc:
        print(f'error: {exc}', file=sys.stderr)
        return 1
    if not is_loopback(args.host):
        print(f'warning: {open_host_warning(args.host)}', file=sys.stderr)
    try:
        server = make_server(dataset, args.host, args.port)
    except OSError as exc:
        print(f'error: cannot serve on {args.host}:{args.port}: {exc}', file=sys.stderr)
        return 2
    host, port = server.server_address[:2]
    shown = f'[{host}]' if ':' in host else host
    url = f'http://{shown}:{port}/'
    print(url, flush=True)
    print(f'review: {dataset.frames} frames of {args.dir} at {url} (Ctrl-C stops)',
          file=sys.stderr, flush=True)
    if not args.no_browser:
        import webbrowser

        webbrowser.open(url)
    try:
        server.serve_forever(poll_interval=0.2)
    except KeyboardInterrupt:
        pass
    finally:
        server.server_close()
    return 0
