"""rclpy side of ``multicam-drive bag play``: publish a rosbag2's messages on their schedule.

Everything about the bag (opening, checking, selecting topics, QoS choice, the schedule)
is in :mod:`multicam_drive.bags.rosbag2`; this module creates the publishers and publishes the
already-serialized CDR bytes (``Publisher.publish(bytes)`` -> ``publish_raw``), so nothing
is deserialised on play. The whole bag is read once before anything is published, so a
truncated or corrupted bag fails with one line and publishes nothing.
"""
from __future__ import annotations

import signal
import time
from collections.abc import Sequence

from multicam_drive.bags.rosbag2 import (
    BagError,
    PlaybackClock,
    PlayTopic,
    iter_messages,
    open_reader,
    parse_remaps,
    parse_subscribers,
    qostime_to_ns,
    select_topics,
    verify,
)
from multicam_drive.msg_bridges import types

ACK_WAIT_S = 1.0    # at the end, how long to wait for reliable subscribers' acks
CHUNK_S = 0.02      # longest sleep between stop-flag checks


def msg_class(msgtype: str, path: str = ''):
    """The installed Python class for ``pkg/msg/Name``; :class:`BagError` if absent."""
    try:
        return types.msg_class(msgtype)
    except LookupError as e:
        raise BagError(path, str(e)) from None


def to_rclpy_qos(q):
    """rosbags :class:`Qos` -> rclpy ``QoSProfile`` (same enum values as rmw)."""
    from rclpy.duration import Duration
    from rclpy.qos import (
        DurabilityPolicy,
        HistoryPolicy,
        LivelinessPolicy,
        QoSProfile,
        ReliabilityPolicy,
    )

    kw = {}
    for key in ('deadline', 'lifespan', 'liveliness_lease_duration'):
        ns = qostime_to_ns(getattr(q, key))
        if ns is not None:
            kw[key] = Duration(nanoseconds=ns)
    return QoSProfile(history=HistoryPolicy(q.history.value), depth=max(1, q.depth),
                      reliability=ReliabilityPolicy(q.reliability.value),
                      durability=DurabilityPolicy(q.durability.value),
                      liveliness=LivelinessPolicy(q.liveliness.value), **kw)


class _Stop:
    flag = False

    @classmethod
    def set(cls, signum, frame):  # noqa: ARG003
        del signum, frame
        cls.flag = True


def play(bag: str, rate: float = 1.0, loop: bool = False, start_s: float = 0.0,
         remaps: Sequence[str] = (), topics: Sequence[str] | None = None,
         clock: bool = False, clock_hz: float = 40.0, wait_s: float = 5.0,
         delay_s: float = 0.5, subscribers: Sequence[str] = (), quiet: bool = False) -> int:
    """Play ``bag``; returns the exit status. Raises :class:`BagError` before publishing.

    Waits up to ``wait_s`` for a subscriber on every topic (``subscribers``: ``TOPIC=N``
    entries asking for N on that published topic: one matched /clock reader says nothing of
    the other nodes on sim time), then ``delay_s`` more (the subscriber's side of
    discovery: a sample sent before the reader has matched the writer is lost to it), then
    publishes each message at its bag time / ``rate``.
    """
    if not rate > 0:
        raise BagError(bag, f'--rate must be > 0, got {rate}')
    try:
        remap = parse_remaps(remaps)
        wanted = parse_subscribers(subscribers)
    except ValueError as exc:
        raise BagError(bag, str(exc)) from None
    reader = open_reader(bag)
    try:
        selected, conns = select_topics(reader, bag, topics, remap)
        classes = {t.name: msg_class(t.type, bag) for t in selected}
        unknown = sorted(set(wanted) - {t.out_name for t in selected}
                         - ({'/clock'} if clock else set()))
        if unknown:
            raise BagError(bag, f'--subscribers names topics not played: {", ".join(unknown)}')
        total = verify(reader, bag, conns)
        start_ns = reader.start_time + int(round(start_s * 1e9)) if total else 0
        return _publish(reader, conns, selected, classes, start_ns, rate, loop, clock,
                        clock_hz, wait_s, delay_s, wanted, quiet)
    finally:
        reader.close()


def _publish(reader, conns, selected: list[PlayTopic], classes, start_ns: int, rate: float,
             loop: bool, clock: bool, clock_hz: float, wait_s: float, delay_s: float,
             wanted: dict[str, int], quiet: bool) -> int:
    import rclpy
    from rclpy.context import Context
    from rclpy.signals import SignalHandlerOptions

    from multicam_drive.drive_nodes.qos import CLOCK_QOS

    _Stop.flag = False
    old = {s: signal.signal(s, _Stop.set) for s in (signal.SIGINT, signal.SIGTERM)}
    ctx = Context()
    rclpy.init(args=[], context=ctx, signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node('bag_player', context=ctx)
    log = (lambda m: None) if quiet else (lambda m: print(m, flush=True))
    try:
        pubs = {t.name: node.create_publisher(classes[t.name], t.out_name, to_rclpy_qos(t.qos))
                for t in selected}
        clock_pub = None
        if clock:
            from rosgraph_msgs.msg import Clock

            clock_pub = node.create_publisher(Clock, '/clock', CLOCK_QOS)
        for t in selected:
            log(f'playing {t.name}' + (f' -> {t.out_name}' if t.out_name != t.name else '')
                + f' [{t.type}] {t.count} msgs, {t.qos.reliability.name.lower()}')
        # bounded wait for one subscriber on every topic (or as many as --subscribers says)
        waits = [(t.out_name, pubs[t.name]) for t in selected]
        if clock_pub is not None:
            waits.append(('/clock', clock_pub))

        def short() -> list[str]:
            have = [(name, p.get_subscription_count(), wanted.get(name, 1)) for name, p in waits]
            return [f'{name} ({n} of {need})' for name, n, need in have if n < need]

        deadline = time.monotonic() + wait_s
        while time.monotonic() < deadline and not _Stop.flag and short():
            time.sleep(0.02)
        unmatched = short()
        if unmatched:
            log(f'too few subscribers after {wait_s:g}s on: {", ".join(unmatched)}; '
                'playing anyway')
        time.sleep(max(0.0, delay_s))
        n = 0
        t0 = time.monotonic()
        while not _Stop.flag:
            n += _play_once(reader, conns, pubs, clock_pub, start_ns, rate, clock_hz)
            if not loop:
                break
        played_s = time.monotonic() - t0
        # reliable subscribers: wait (bounded, ACK_WAIT_S in all) until delivered, /clock
        # included: its last sample is the bag time sim-time nodes are left at
        ack_deadline = time.monotonic() + ACK_WAIT_S
        for p in [*pubs.values(), *([clock_pub] if clock_pub is not None else [])]:
            left = ack_deadline - time.monotonic()
            if left <= 0 or not p.wait_for_all_acked(rclpy.duration.Duration(seconds=left)):
                break
        log(f'played {n} messages in {played_s:.3f}s'
            + (' (interrupted)' if _Stop.flag else ''))
        return 0
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
        for s, h in old.items():
            signal.signal(s, h)


def _play_once(reader, conns, pubs, clock_pub, start_ns: int, rate: float,
               clock_hz: float) -> int:
    """One pass through the bag on its schedule; returns the number published."""
    sched = None
    clock_period = int(1e9 / clock_hz) if clock_pub is not None and clock_hz > 0 else 0
    next_clock = 0
    n = 0
    for topic, stamp, data in iter_messages(reader, conns, start_ns or None):
        now = time.monotonic_ns()
        if sched is None:
            sched = PlaybackClock(start_ns or stamp, now, rate)
        due = sched.due(stamp)
        while not _Stop.flag:
            now = time.monotonic_ns()
            if clock_period and now >= next_clock:
                _send_clock(clock_pub, min(sched.bag_time(now), stamp))
                next_clock = now + clock_period
            if now >= due:
                break
            wake = due if not clock_period else min(due, next_clock)
            time.sleep(min(CHUNK_S, max(0.0, (wake - now) / 1e9)))
        if _Stop.flag:
            break
        if clock_pub is not None:
            _send_clock(clock_pub, stamp)
        pubs[topic].publish(data)
        n += 1
    return n


def _send_clock(pub, stamp_ns: int) -> None:
    from rosgraph_msgs.msg import Clock

    msg = Clock()
    msg.clock.sec, msg.clock.nanosec = divmod(int(stamp_ns), 1_000_000_000)
    pub.publish(msg)
