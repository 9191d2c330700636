"""rclpy side of ``multicam-drive bag record``: raw subscriptions written to a rosbag2.

Topic types and the publishers' offered QoS come from the ROS graph (polled, so topics that
appear later are picked up too); messages arrive as serialized bytes (``raw=True``) and go
straight into :class:`multicam_drive.bags.rosbag2.BagWriter` with their receive time. SIGINT,
SIGTERM or ``--duration`` end the recording with a finished bag (metadata.yaml written); an
error while recording removes the partial bag.
"""
from __future__ import annotations

import signal
import time
from collections.abc import Sequence

from multicam_drive.bags.player import msg_class, to_rclpy_qos
from multicam_drive.bags.rosbag2 import (
    BagError,
    BagWriter,
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    duration_to_qostime,
    record_qos,
    should_record,
)

DISCOVERY_PERIOD_S = 0.1
DRAIN_QUIET_S = 0.05    # on stop: taken until nothing is ready for this long ...
DRAIN_MAX_S = 2.0       # ... or for this long at most


class _Stop:
    flag = False

    @classmethod
    def set(cls, signum, frame):
        del signum, frame
        cls.flag = True


def offered_qos(infos) -> list[Qos]:
    """rclpy ``TopicEndpointInfo`` list -> rosbags :class:`Qos` list (for metadata.yaml)."""
    out = []
    for i in infos:
        q = i.qos_profile
        out.append(Qos(
            history=QosHistory(int(q.history)), depth=int(q.depth),
            reliability=QosReliability(int(q.reliability)),
            durability=QosDurability(int(q.durability)),
            deadline=duration_to_qostime(_ns(q.deadline)),
            lifespan=duration_to_qostime(_ns(q.lifespan)),
            liveliness=QosLiveliness(int(q.liveliness)),
            liveliness_lease_duration=duration_to_qostime(_ns(q.liveliness_lease_duration)),
            avoid_ros_namespace_conventions=bool(q.avoid_ros_namespace_conventions)))
    return out


def _ns(d) -> int | None:
    ns = getattr(d, 'nanoseconds', None)
    return None if ns is None or ns == 0 else int(ns)


def record(out: str, topics: Sequence[str] = (), all_topics: bool = False,
           storage: str = 'mcap', duration: float | None = None,
           discovery_timeout: float = 10.0, version: int = 9) -> int:
    """Record until SIGINT/SIGTERM or ``duration`` seconds; returns the exit status."""
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions

    wanted = [t if t.startswith('/') else '/' + t for t in topics]
    if not wanted and not all_topics:
        raise BagError(out, 'no topics to record (name some or pass --all)')
    writer = BagWriter(out, storage, version)
    _Stop.flag = False
    old = {s: signal.signal(s, _Stop.set) for s in (signal.SIGINT, signal.SIGTERM)}
    ctx = Context()
    rclpy.init(args=[], context=ctx, signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node('bag_recorder', context=ctx)
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(node)
    subs = {}
    ok = False
    try:
        t_start = time.monotonic()
        warned = False
        next_discovery = 0.0
        print(f'recording to {out} ({storage}); waiting for '
              + ('all topics' if all_topics else ', '.join(wanted)), flush=True)
        while not _Stop.flag:
            now = time.monotonic()
            if duration is not None and now - t_start >= duration:
                break
            if now >= next_discovery:
                next_discovery = now + DISCOVERY_PERIOD_S
                _discover(node, writer, subs, wanted, all_topics)
                if (not warned and now - t_start > discovery_timeout
                        and (missing := [t for t in wanted if t not in subs])):
                    warned = True
                    print(f'warning: no publisher after {discovery_timeout:g}s on: '
                          f'{", ".join(missing)} (still waiting)', flush=True)
            executor.spin_once(timeout_sec=0.02)
        _drain(executor, writer)
        ok = True
    except Exception as exc:  # noqa: BLE001 - one line, partial bag removed below
        raise BagError(out, f'recording failed: {type(exc).__name__}: {exc}') from None
    finally:
        for s in subs.values():
            if s is not None:
                node.destroy_subscription(s)
        executor.remove_node(node)
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
        for s, h in old.items():
            signal.signal(s, h)
        if ok:
            writer.close()
        else:
            writer.abort()
    n = sum(writer.counts.values())
    print(f'recorded {n} messages on {len(writer.counts)} topics to {out}: '
          + ', '.join(f'{t}={c}' for t, c in writer.counts.items()), flush=True)
    return 0


def _drain(executor, writer: BagWriter) -> None:
    """Write what has arrived but not been taken yet: the executor takes one message a spin,
    so a recorder behind its publishers (a loaded machine) holds a queue in its readers, and
    ending without taking it would lose the recording's last messages."""
    end = time.monotonic() + DRAIN_MAX_S
    while time.monotonic() < end:
        before = sum(writer.counts.values())
        executor.spin_once(timeout_sec=DRAIN_QUIET_S)
        if sum(writer.counts.values()) == before:
            return


def _discover(node, writer: BagWriter, subs: dict, wanted: list[str], all_topics: bool) -> None:
    """Subscribe every wanted topic that now has a publisher with a known type."""
    for name, types in node.get_topic_names_and_types():
        if name in subs or not types:
            continue
        if not should_record(name, wanted, all_topics):
            continue
        msgtype = types[0]
        infos = node.get_publishers_info_by_topic(name)
        if not infos:
            continue
        offered = offered_qos(infos)
        try:
            cls = msg_class(msgtype, writer.path)
        except BagError as exc:
            print(f'warning: skipping {name}: {exc.problem}', flush=True)
            subs[name] = None
            continue
        digest = str(infos[0].topic_type_hash)
        writer.add_topic(name, msgtype, offered, None if digest == 'INVALID' else digest)
        qos = record_qos(msgtype, offered)

        def callback(data: bytes, topic: str = name) -> None:
            writer.write(topic, time.time_ns(), data)

        subs[name] = node.create_subscription(cls, name, callback, to_rclpy_qos(qos), raw=True)
        print(f'subscribed {name} [{msgtype}] {qos.reliability.name.lower()}', flush=True)
