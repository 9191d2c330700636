"""The review page's HTTP side: the one static page and a JSON API over a :class:`ReviewSet`.

Standard library only (``http.server``): the page is for one person on one data set, so a
threaded server is plenty, and nothing new has to be installed on a robot's computer.

API (every answer JSON unless an image):

- ``GET /api/meta``: image size, cameras, commands, source names, the row range of a line;
- ``GET /api/frames?below=0.5&source=network``: the frames the filter shows (both optional);
- ``GET /api/frame/<i>``: one frame's labels, their sources and confidences;
- ``GET /api/image/<i>/<camera>.png``: one camera's image of frame i (0 left, 1 center, 2 right);
- ``POST /api/frame/<i>`` with ``{"bottom": {cam: {col: row}}, "intersection": {cam: 0|1},
  "command": k, "turn_ahead": 0|1, "accept": true}`` (any subset): saves the correction into
  the shard and answers the frame as saved.

A request the data set cannot take answers 400 with ``{"error": kind, "message": ...}`` and
one log line per kind and minute, so a misbehaving client cannot flood the terminal.
"""
from __future__ import annotations

import json
import re
import socket
import sys
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from urllib.parse import parse_qs, urlparse

import cv2

from multicam_drive.review.labels import ReviewError, ReviewSet

MAX_BODY = 1 << 20                  # a full frame's correction is a few kB
LOG_EVERY_S = 60.0
_FRAME = re.compile(r'^/api/frame/(\d+)$')
_IMAGE = re.compile(r'^/api/image/(\d+)/([0-2])\.png$')


def page_path() -> Path:
    from multicam_drive.share import share_dir

    return share_dir('review') / 'review.html'


class _Throttle:
    """At most one log line per kind and ``LOG_EVERY_S``, with the count left out meanwhile."""

    def __init__(self, stream=None):
        self.stream = stream
        self.last: dict[str, float] = {}
        self.skipped: dict[str, int] = {}
        self.lock = threading.Lock()

    def __call__(self, kind: str, text: str) -> None:
        now = time.monotonic()
        with self.lock:
            if now - self.last.get(kind, -1e18) < LOG_EVERY_S:
                self.skipped[kind] = self.skipped.get(kind, 0) + 1
                return
            self.last[kind] = now
            more = self.skipped.pop(kind, 0)
        extra = f' ({more} more since the last)' if more else ''
        print(f'review: rejected [{kind}]: {text}{extra}', file=self.stream or sys.stderr,
              flush=True)


class ReviewHandler(BaseHTTPRequestHandler):
    server_version = 'multicam-drive-review'
    dataset: ReviewSet
    page: bytes
    warn: _Throttle

    def log_message(self, format, *args):  # noqa: A002 - the base class's signature
        pass                                # one line per request would bury the rejections

    def _send(self, status: int, body: bytes, ctype: str) -> None:
        self.send_response(status)
        self.send_header('Content-Type', ctype)
        self.send_header('Content-Length', str(len(body)))
        self.send_header('Cache-Control', 'no-store')
        self.end_headers()
        self.wfile.write(body)

    def _json(self, obj, status: int = 200) -> None:
        self._send(status, json.dumps(obj).encode(), 'application/json')

    def _reject(self, kind: str, message: str, status: int = 400) -> None:
        self.warn(kind, f'{self.command} {self.path}: {message}')
        self._json({'error': kind, 'message': message}, status)

    def do_GET(self):  # noqa: N802 - http.server's name
        url = urlparse(self.path)
        try:
            if url.path in ('/', '/index.html'):
                return self._send(200, self.page, 'text/html; charset=utf-8')
            if url.path == '/favicon.ico':         # browsers ask; the page has none
                return self._send(204, b'', 'image/x-icon')
            if url.path == '/api/meta':
                return self._json(self.dataset.describe())
            if url.path == '/api/frames':
                q = parse_qs(url.query)
                below = q.get('below', [''])[0]
                try:
                    threshold = float(below) if below else None
                except ValueError:
                    raise ReviewError('bad_below', f'below={below!r} is not a number') from None
                return self._json(self.dataset.list_frames(threshold, q.get('source', [''])[0]))
            m = _FRAME.match(url.path)
            if m:
                return self._json(self.dataset.frame(int(m.group(1))))
            m = _IMAGE.match(url.path)
            if m:
                rgb = self.dataset.image(int(m.group(1)), int(m.group(2)))
                ok, png = cv2.imencode('.png', cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
                if not ok:
                    raise ReviewError('encode', 'the image could not be encoded as PNG')
                return self._send(200, png.tobytes(), 'image/png')
            return self._reject('not_found', f'no such page or API {url.path!r}', 404)
        except ReviewError as exc:
            return self._reject(exc.kind, str(exc), 404 if exc.kind == 'no_frame' else 400)

    def do_POST(self):  # noqa: N802 - http.server's name
        url = urlparse(self.path)
        m = _FRAME.match(url.path)
        if not m:
            return self._reject('not_found', f'cannot POST to {url.path!r}', 404)
        try:
            length = int(self.headers.get('Content-Length', '0'))
        except ValueError:
            return self._reject('bad_length', 'Content-Length is not a number')
        if not 0 < length <= MAX_BODY:
            return self._reject('bad_length', f'a correction has 1..{MAX_BODY} bytes, '
                                f'not {length}')
        try:
            edit = json.loads(self.rfile.read(length))
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            return self._reject('bad_json', f'the body is not JSON ({exc})')
        if not isinstance(edit, dict):
            return self._reject('bad_json', 'the body must be a JSON object')
        try:
            return self._json(self.dataset.apply(int(m.group(1)), edit))
        except ReviewError as exc:
            return self._reject(exc.kind, str(exc), 404 if exc.kind == 'no_frame' else 400)


def make_server(dataset: ReviewSet, host: str = '127.0.0.1', port: int = 0,
                log_stream=None) -> ThreadingHTTPServer:
    """A server for ``dataset`` bound to ``host:port`` (port 0: a free one), not yet serving."""
    handler = type('BoundReviewHandler', (ReviewHandler,), {
        'dataset': dataset, 'page': page_path().read_bytes(), 'warn': _Throttle(log_stream)})
    cls = ThreadingHTTPServer
    if ':' in host:                       # an IPv6 address (::1, ::)
        cls = type('ReviewServer6', (ThreadingHTTPServer,), {'address_family': socket.AF_INET6})
    server = cls((host, port), handler)
    server.daemon_threads = True
    return server
