"""A minimal Foxglove WebSocket client for tests: connect, read the advertised channels,
subscribe, and decode messageData frames (protobuf with the advertised descriptor set, or
JSON). It speaks the protocol on the wire, the way Foxglove and Lichtblick do, so a test
checks what a real viewer would receive."""
from __future__ import annotations

import asyncio
import base64
import json
import socket
import struct
import time

import websockets
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

# What Foxglove offers: the current name of the protocol (the SDK's server accepts only this
# one) and its original name.
SUBPROTOCOLS = ['foxglove.sdk.v1', 'foxglove.websocket.v1']
MESSAGE_DATA = 1


def free_port() -> int:
    with socket.socket() as s:
        s.bind(('127.0.0.1', 0))
        return s.getsockname()[1]


def wait_for_port(port: int, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        with socket.socket() as s:
            if s.connect_ex(('127.0.0.1', port)) == 0:
                return True
        time.sleep(0.2)
    return False


def _decoder(channel: dict):
    if channel['encoding'] == 'json':
        return lambda b: json.loads(b.decode())
    fds = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(channel['schema']))
    pool = descriptor_pool.DescriptorPool()
    for f in fds.file:
        pool.Add(f)
    cls = message_factory.GetMessageClass(pool.FindMessageTypeByName(channel['schemaName']))
    return cls.FromString


async def _session(url: str, topics: list[str] | None, want: int, timeout: float,
                   advertised_only: bool, decode: bool, until) -> dict:
    out = {'server_info': None, 'channels': {}, 'messages': {}, 'subprotocol': None,
           'closed': False}
    async with websockets.connect(url, subprotocols=SUBPROTOCOLS, compression=None,
                                  max_size=None, open_timeout=timeout) as ws:
        out['subprotocol'] = ws.subprotocol
        deadline = time.monotonic() + timeout
        by_sub: dict[int, tuple[str, object]] = {}
        subscribed = False
        while time.monotonic() < deadline and not (until is not None and until()):
            try:
                frame = await asyncio.wait_for(
                    ws.recv(), max(0.05, min(0.2, deadline - time.monotonic())))
            except TimeoutError:
                continue
            except websockets.ConnectionClosed:
                out['closed'] = True        # the server went away (its run ended)
                break
            if isinstance(frame, str):
                msg = json.loads(frame)
                if msg['op'] == 'serverInfo':
                    out['server_info'] = msg
                elif msg['op'] == 'advertise':
                    for ch in msg['channels']:
                        out['channels'][ch['topic']] = ch
                if advertised_only and out['channels']:
                    break
                if not subscribed and out['channels'] and not advertised_only:
                    names = topics if topics is not None else list(out['channels'])
                    subs = []
                    for i, name in enumerate(n for n in names if n in out['channels']):
                        ch = out['channels'][name]
                        by_sub[i + 1] = (name, _decoder(ch) if decode else len)
                        out['messages'][name] = []
                        subs.append({'id': i + 1, 'channelId': ch['id']})
                    await ws.send(json.dumps({'op': 'subscribe', 'subscriptions': subs}))
                    subscribed = True
                continue
            op, sub_id, log_ns = struct.unpack_from('<BIQ', frame)
            if op != MESSAGE_DATA or sub_id not in by_sub:
                continue
            name, _ = by_sub[sub_id]
            out['messages'][name].append((log_ns, frame[13:]))
            if topics is not None and all(len(out['messages'].get(t, [])) >= want
                                          for t in topics):
                break
    # decoded after the session, so the client's own work does not compete with the graph
    # it watches for the CPU while it runs
    for name, decode in by_sub.values():
        out['messages'][name] = [(t, decode(b)) for t, b in out['messages'][name]]
    return out


def watch(port: int, topics: list[str] | None = None, want: int = 3, timeout: float = 30.0,
          advertised_only: bool = False, decode: bool = True, until=None) -> dict:
    """Connect to ws://127.0.0.1:``port``, subscribe to ``topics`` (all when None) and collect
    until each has ``want`` messages or ``timeout`` s passed. Returns server_info, channels
    (topic -> advertised channel), messages (topic -> [(log_time_ns, decoded)]),
    subprotocol. ``decode`` False keeps each payload's size only (a client that costs this
    machine little, for rate measurements). ``until``: a callable; the client leaves as soon
    as it returns True."""
    return asyncio.run(_session(f'ws://127.0.0.1:{port}', topics, want, timeout,
                                advertised_only, decode, until))


def mcap_message_counts(path) -> dict[str, int]:
    """Topic -> message count of an MCAP file, from its summary (Channel and Statistics
    records), read with the format's own framing so a test needs no MCAP library."""
    data = open(path, 'rb').read()
    if data[:8] != b'\x89MCAP0\r\n':
        raise ValueError(f'{path}: not an MCAP file')
    pos, topics, counts = 8, {}, {}
    while pos + 9 <= len(data):
        op, length = struct.unpack_from('<BQ', data, pos)
        body = data[pos + 9:pos + 9 + length]
        pos += 9 + length
        if op == 0x04:                              # Channel: id, schema id, topic, ...
            cid, _, n = struct.unpack_from('<HHI', body)
            topics[cid] = body[8:8 + n].decode()
        elif op == 0x0B:                            # Statistics: ..., per-channel counts
            n, = struct.unpack_from('<I', body, 42)
            for off in range(46, 46 + n, 10):
                cid, count = struct.unpack_from('<HQ', body, off)
                counts[cid] = count
        elif op == 0x02:                            # Footer
            break
    return {topics[c]: counts.get(c, 0) for c in topics}
