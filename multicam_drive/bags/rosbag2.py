"""rosbag2 reading, writing and play scheduling without a ROS install (pure Python, no rclpy).

Built on the ``rosbags`` library. Bags are written the way ``ros2 bag record`` on Jazzy
writes them: a directory with ``metadata.yaml`` (version 9 by default, 8 on request) and one
storage file (``.mcap`` with ``ros2msg`` message definitions and type hashes, or ``.db3``),
with each topic's offered QoS profiles. Everything here raises :class:`BagError` with the
file and the problem in one line; the rclpy plumbing lives in ``multicam_drive.bags.player`` and
``multicam_drive.bags.recorder``.
"""
from __future__ import annotations

import os
import shutil
import sys
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

from rosbags.interfaces import (
    Connection,
    ConnectionExtRosbag2,
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)
from rosbags.rosbag2 import Reader, ReaderError, StoragePlugin, Writer, WriterError

from multicam_drive.graph import parse_topic_count

# Types played (and recorded) with sensor-data QoS: best effort, volatile, keep last.
SENSOR_TYPES = frozenset({
    'sensor_msgs/msg/Image', 'sensor_msgs/msg/CompressedImage',
    'sensor_msgs/msg/CameraInfo', 'sensor_msgs/msg/LaserScan',
})
# rmw's "infinite" duration as ros2 bag writes it into metadata.yaml.
INFINITE = QosTime(2147483647, 4294967295)
ZERO = QosTime(0, 0)
STORAGES = {'mcap': StoragePlugin.MCAP, 'sqlite3': StoragePlugin.SQLITE3}
SENSOR_DEPTH = 5
RELIABLE_DEPTH = 10
RECORD_DEPTH = 100  # subscriber-side queue while the writer catches up
SKIP_ALL = frozenset({'/rosout', '/parameter_events'})


class BagError(Exception):
    """A bag that cannot be read / written / played. ``str()`` is the one-line report."""

    def __init__(self, path: str | os.PathLike, problem: str):
        self.path = str(path)
        self.problem = problem
        super().__init__(f'{self.path}: {problem}')


# --------------------------------------------------------------------------- QoS


def make_qos(reliability: str = 'reliable', durability: str = 'volatile', depth: int = 10,
             history: str = 'keep_last') -> Qos:
    """A rosbags :class:`Qos` from plain names (``'reliable'``/``'best_effort'``, ...)."""
    return Qos(history=QosHistory[history.upper()], depth=int(depth),
               reliability=QosReliability[reliability.upper()],
               durability=QosDurability[durability.upper()],
               deadline=INFINITE, lifespan=INFINITE,
               liveliness=QosLiveliness.AUTOMATIC, liveliness_lease_duration=INFINITE,
               avoid_ros_namespace_conventions=False)


def _adapt(offered: Sequence[Qos], depth: int, default_reliability: str) -> Qos:
    """One profile compatible with every offered one (the rosbag2 adaptation rule).

    Reliable only if every publisher offers reliable; transient-local only if every
    publisher offers it; otherwise best effort / volatile. No offers -> the default.
    """
    if not offered:
        return make_qos(default_reliability, 'volatile', depth)
    reliable = all(q.reliability == QosReliability.RELIABLE for q in offered)
    latched = all(q.durability == QosDurability.TRANSIENT_LOCAL for q in offered)
    return make_qos('reliable' if reliable else 'best_effort',
                    'transient_local' if latched else 'volatile', depth)


def record_qos(msgtype: str, offered: Sequence[Qos]) -> Qos:
    """The subscription profile the recorder uses for a topic: adapted to the publishers'
    offers with a deep queue, as ``ros2 bag record`` does: reliable when every publisher
    offers reliable (nothing is lost on a loaded machine), else best effort. Before any
    publisher is seen, sensor types (images, camera info, scans) default to best effort.
    """
    default = 'best_effort' if msgtype in SENSOR_TYPES else 'reliable'
    return _adapt(offered, RECORD_DEPTH, default)


def play_qos(msgtype: str, offered: Sequence[Qos]) -> Qos:
    """The publisher profile the player uses for a topic.

    The offered QoS recorded in the bag's metadata wins when present (adapted across the
    recorded publishers; depth at least 10 so a burst is not overwritten before delivery).
    Otherwise sensor-data QoS for :data:`SENSOR_TYPES` and reliable for everything else.
    """
    if offered:
        depth = max([RELIABLE_DEPTH] + [q.depth for q in offered
                                        if q.history == QosHistory.KEEP_LAST])
        return _adapt(offered, depth, 'reliable')
    if msgtype in SENSOR_TYPES:
        return make_qos('best_effort', 'volatile', SENSOR_DEPTH)
    return make_qos('reliable', 'volatile', RELIABLE_DEPTH)


def duration_to_qostime(ns: int | None) -> QosTime:
    """Nanoseconds (None or >= 2**62 meaning infinite) -> :class:`QosTime`."""
    if ns is None or ns >= 2**62 or ns < 0:
        return INFINITE
    return QosTime(int(ns // 1_000_000_000), int(ns % 1_000_000_000))


def qostime_to_ns(t: QosTime) -> int | None:
    """:class:`QosTime` -> nanoseconds; None for the infinite sentinel (and for 0)."""
    if (t.sec, t.nsec) in {(INFINITE.sec, INFINITE.nsec), (0, 0)}:
        return None
    return t.sec * 1_000_000_000 + t.nsec


def should_record(topic: str, wanted: Sequence[str], all_topics: bool) -> bool:
    """Whether the recorder subscribes ``topic``.

    Named topics always; with ``--all`` every topic except hidden ones (a name component
    starting with ``_``, e.g. action internals) and /rosout, /parameter_events (the
    recorder's own logging would feed itself), as ``ros2 bag record --all`` does.
    """
    if topic in wanted:
        return True
    if not all_topics or topic in SKIP_ALL:
        return False
    return not any(part.startswith('_') for part in topic.split('/'))


# --------------------------------------------------------------------------- info


@dataclass
class TopicSummary:
    """One topic of a bag."""

    name: str
    type: str
    count: int
    serialization_format: str = 'cdr'
    offered_qos: list[dict] = field(default_factory=list)


@dataclass
class BagInfo:
    """What ``bag info`` reports."""

    path: str
    storage: str
    version: int | None
    ros_distro: str | None
    start_ns: int
    end_ns: int
    duration_s: float
    message_count: int
    topics: list[TopicSummary]

    def to_dict(self) -> dict:
        """A JSON-ready dict (start/end in ns and seconds)."""
        d = asdict(self)
        d['start_s'] = self.start_ns / 1e9
        d['end_s'] = self.end_ns / 1e9
        return d


def _qos_dict(q: Qos) -> dict:
    return {'history': q.history.name.lower(), 'depth': q.depth,
            'reliability': q.reliability.name.lower(),
            'durability': q.durability.name.lower()}


def _read_metadata_fields(path: Path) -> tuple[str, int | None]:
    """(storage identifier, version) straight from metadata.yaml."""
    from ruamel.yaml import YAML

    meta = YAML(typ='safe').load((path / 'metadata.yaml').read_text())
    info = meta['rosbag2_bagfile_information']
    return str(info.get('storage_identifier', '')), info.get('version')


def open_reader(path: str | os.PathLike) -> Reader:
    """Open a rosbag2 (directory, or a bare ``.mcap``/``.db3``) or raise :class:`BagError`."""
    p = Path(path)
    if not p.exists():
        raise BagError(p, 'no such bag (file or directory does not exist)')
    if p.is_file() and p.suffix == '.bag':
        raise BagError(p, 'this is a ROS 1 bag; convert it first with '
                          '`multicam-drive bag convert SRC.bag DST`')
    if p.is_dir() and not (p / 'metadata.yaml').exists():
        raise BagError(p, 'not a rosbag2: metadata.yaml is missing')
    try:
        reader = Reader(p)
        reader.open()
    except (ReaderError, FileNotFoundError, OSError, ValueError, KeyError) as exc:
        raise BagError(p, f'cannot open bag: {_one_line(exc)}') from None
    except Exception as exc:  # noqa: BLE001 - a corrupt file can fail anywhere in the parser
        raise BagError(p, f'corrupted bag: {type(exc).__name__}: {_one_line(exc)}') from None
    return reader


def _one_line(exc: BaseException) -> str:
    return ' '.join(str(exc).split()) or type(exc).__name__


def _storage_of(reader: Reader, path: Path) -> tuple[str, int | None]:
    if path.is_dir():
        try:
            return _read_metadata_fields(path)
        except Exception:  # noqa: BLE001 - reader already validated it; best effort
            return '', None
    return {'.mcap': 'mcap', '.db3': 'sqlite3'}.get(path.suffix, path.suffix), None


def bag_info(path: str | os.PathLike) -> BagInfo:
    """Storage, duration, start/end and per-topic counts, from the bag's metadata."""
    p = Path(path)
    reader = open_reader(p)
    try:
        storage, version = _storage_of(reader, p)
        topics: dict[tuple[str, str], TopicSummary] = {}
        for c in reader.connections:
            key = (c.topic, c.msgtype)
            ext = c.ext if isinstance(c.ext, ConnectionExtRosbag2) else None
            t = topics.setdefault(key, TopicSummary(
                c.topic, c.msgtype, 0,
                ext.serialization_format if ext else 'cdr'))
            t.count += c.msgcount
            if ext:
                t.offered_qos.extend(_qos_dict(q) for q in ext.offered_qos_profiles)
        count = reader.message_count
        start = reader.start_time if count else 0
        end = reader.end_time - 1 if count else 0  # rosbags' end is exclusive (+1 ns)
        return BagInfo(str(p), storage, version, reader.ros_distro, start, end,
                       (end - start) / 1e9, count, sorted(topics.values(),
                                                         key=lambda t: t.name))
    finally:
        reader.close()


def _stamp(ns: int) -> str:
    return f'{ns // 1_000_000_000}.{ns % 1_000_000_000:09d}'


def format_info(info: BagInfo) -> str:
    """Human-readable ``bag info`` text (like ``ros2 bag info``)."""
    lines = [
        f'Files:             {info.path}',
        f'Storage id:        {info.storage}' + (f' (metadata v{info.version})'
                                                if info.version else ''),
        f'Duration:          {info.duration_s:.3f}s',
        f'Start:             {_stamp(info.start_ns)}',
        f'End:               {_stamp(info.end_ns)}',
        f'Messages:          {info.message_count}',
        'Topic information:',
    ]
    width = max((len(t.name) for t in info.topics), default=0)
    for t in info.topics:
        lines.append(f'  {t.name:<{width}}  {t.type:<32} {t.count:>8} msgs')
    return '\n'.join(lines)


# --------------------------------------------------------------------------- reading


@dataclass
class PlayTopic:
    """One topic to play: source name, output name (after remap), type, QoS."""

    name: str
    out_name: str
    type: str
    qos: Qos
    count: int


def parse_remaps(remaps: Iterable[str]) -> dict[str, str]:
    """``['/a:=/b', ...]`` -> ``{'/a': '/b'}``; raises ValueError naming a bad entry."""
    out: dict[str, str] = {}
    for r in remaps:
        src, sep, dst = r.partition(':=')
        if not sep or not src or not dst:
            raise ValueError(f'bad --remap {r!r}: expected FROM:=TO')
        out[_abs(src)] = _abs(dst)
    return out


def parse_subscribers(specs: Iterable[str]) -> dict[str, int]:
    """``['/clock=3', ...]`` -> ``{'/clock': 3}`` (matched subscribers to wait for on a
    published topic); raises ValueError naming a bad entry."""
    out: dict[str, int] = {}
    for spec in specs:
        try:
            topic, count = parse_topic_count(spec, minimum=1)
        except ValueError as exc:
            raise ValueError(f'bad --subscribers {exc}') from None
        out[_abs(topic)] = count
    return out


def _abs(name: str) -> str:
    return name if name.startswith('/') else '/' + name


def select_topics(reader: Reader, path: str | os.PathLike, topics: Sequence[str] | None,
                  remaps: dict[str, str]) -> tuple[list[PlayTopic], list[Connection]]:
    """The topics to play and their connections; raises if a requested topic is absent."""
    conns = list(reader.connections)
    present = {c.topic for c in conns}
    if topics:
        wanted = [_abs(t) for t in topics]
        missing = [t for t in wanted if t not in present]
        if missing:
            raise BagError(path, f'topic(s) not in bag: {", ".join(missing)} '
                                 f'(bag has: {", ".join(sorted(present)) or "none"})')
        conns = [c for c in conns if c.topic in wanted]
    if not conns:
        raise BagError(path, 'bag has no topics to play')
    by_topic: dict[str, PlayTopic] = {}
    for c in conns:
        offered = c.ext.offered_qos_profiles if isinstance(c.ext, ConnectionExtRosbag2) else []
        t = by_topic.get(c.topic)
        if t is None:
            by_topic[c.topic] = PlayTopic(c.topic, remaps.get(c.topic, c.topic), c.msgtype,
                                          play_qos(c.msgtype, offered), c.msgcount)
        elif t.type != c.msgtype:
            raise BagError(path, f'topic {c.topic} has two types: {t.type}, {c.msgtype}')
        else:
            t.count += c.msgcount
    return list(by_topic.values()), conns


def verify(reader: Reader, path: str | os.PathLike, conns: Sequence[Connection]) -> int:
    """Read every selected message once; raise :class:`BagError` on a truncated/corrupt bag.

    Checks that the storage can be read to its end and that the per-topic counts equal the
    ones in metadata.yaml. Returns the number of messages.
    """
    from tqdm import tqdm

    counts: dict[int, int] = {}
    expected = sum(c.msgcount for c in conns)
    try:
        with tqdm(total=expected, desc='checking bag', unit='msg', leave=False,
                  disable=None if expected > 5000 else True) as bar:
            for c, _t, _data in reader.messages(connections=conns):
                counts[c.id] = counts.get(c.id, 0) + 1
                bar.update()
    except Exception as exc:  # noqa: BLE001 - any parse failure means a corrupt storage file
        raise BagError(path, f'corrupted or truncated bag: {type(exc).__name__}: '
                             f'{_one_line(exc)}') from None
    for c in conns:
        if Path(path).is_dir() and counts.get(c.id, 0) != c.msgcount:
            raise BagError(path, f'truncated bag: topic {c.topic} has {counts.get(c.id, 0)} '
                                 f'messages, metadata.yaml says {c.msgcount}')
    return sum(counts.values())


def iter_messages(reader: Reader, conns: Sequence[Connection], start_ns: int | None = None
                  ) -> Iterator[tuple[str, int, bytes]]:
    """(topic, timestamp ns, serialized CDR bytes) in timestamp order from ``start_ns``."""
    for c, t, data in reader.messages(connections=conns, start=start_ns):
        yield c.topic, t, bytes(data)


class PlaybackClock:
    """Maps bag time to wall time: ``wall = wall0 + (bag - bag0) / rate``.

    Pure arithmetic on integer nanoseconds, so the schedule is unit-testable; the player
    sleeps until :meth:`due` of each message.
    """

    def __init__(self, bag0_ns: int, wall0_ns: int, rate: float = 1.0):
        if not rate > 0:
            raise ValueError(f'rate must be > 0, got {rate}')
        self.bag0 = bag0_ns
        self.wall0 = wall0_ns
        self.rate = rate

    def due(self, bag_ns: int) -> int:
        """Wall time (ns) at which the message stamped ``bag_ns`` is published."""
        return self.wall0 + round((bag_ns - self.bag0) / self.rate)

    def bag_time(self, wall_ns: int) -> int:
        """Bag time (ns) corresponding to ``wall_ns`` (for /clock)."""
        return self.bag0 + round((wall_ns - self.wall0) * self.rate)


# --------------------------------------------------------------------------- writing


def _share_dirs() -> list[Path]:
    dirs = [Path(p) / 'share' for p in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep)
            if p]
    dirs.append(Path(sys.prefix) / 'share')
    return dirs


def _typestore():
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_JAZZY)


def _register_from_share(store, msgtype: str, depth: int = 0) -> bool:
    """Register ``msgtype`` (and its dependencies) from installed ``.msg`` files."""
    from rosbags.typesys import get_types_from_msg

    if depth > 20:
        return False
    pkg, _, name = msgtype.partition('/msg/')
    for share in _share_dirs():
        f = share / pkg / 'msg' / f'{name}.msg'
        if f.exists():
            types = get_types_from_msg(f.read_text(), msgtype)
            store.register(types)
            for dep in _field_types(types[msgtype]):
                if dep not in store.fielddefs:
                    _register_from_share(store, dep, depth + 1)
            return True
    return False


def _field_types(typedef) -> list[str]:
    """Message type names referenced by a rosbags type definition tuple."""
    out: list[str] = []

    def walk(node):
        if isinstance(node, tuple):
            if len(node) == 2 and isinstance(node[1], str) and '/msg/' in node[1]:
                out.append(node[1])
            for n in node:
                walk(n)
        elif isinstance(node, list):
            for n in node:
                walk(n)
    walk(typedef)
    return out


class BagWriter:
    """A rosbag2 being recorded: topics added as they are discovered, messages appended.

    ``close()`` writes metadata.yaml (a finished, ``ros2 bag``-readable bag);
    ``abort()`` removes the directory so nothing half-written is left behind.
    """

    def __init__(self, path: str | os.PathLike, storage: str = 'mcap', version: int = 9):
        self.path = Path(path)
        if storage not in STORAGES:
            raise BagError(self.path, f'unknown storage {storage!r} (mcap or sqlite3)')
        if self.path.exists():
            raise BagError(self.path, 'output exists already; not overwriting')
        self.storage = storage
        self._store = _typestore()
        self._writer = Writer(self.path, version=version, storage_plugin=STORAGES[storage])
        self._conns: dict[str, Connection] = {}
        self.counts: dict[str, int] = {}
        try:
            self._writer.open()
        except (WriterError, OSError) as exc:
            raise BagError(self.path, f'cannot create bag: {_one_line(exc)}') from None

    @property
    def topics(self) -> dict[str, str]:
        """topic -> type of the topics added so far."""
        return {t: c.msgtype for t, c in self._conns.items()}

    def msgdef(self, msgtype: str, rihs01: str | None = None) -> tuple[str, str]:
        """(ros2msg definition text, RIHS01 hash) for a type; '' if it cannot be found."""
        if msgtype not in self._store.fielddefs:
            _register_from_share(self._store, msgtype)
        try:
            text, _ = self._store.generate_msgdef(msgtype, ros_version=2)
            digest = self._store.hash_rihs01(msgtype)
        except Exception:  # noqa: BLE001 - unknown type: store without a definition
            return '', rihs01 or ''
        return text, digest

    def add_topic(self, topic: str, msgtype: str, offered: Sequence[Qos] = (),
                  rihs01: str | None = None) -> None:
        """Register a topic (once) with its publishers' offered QoS profiles."""
        if topic in self._conns:
            return
        text, digest = self.msgdef(msgtype, rihs01)
        self._conns[topic] = self._writer.add_connection(
            topic, msgtype, msgdef=text, rihs01=digest or 'unknown',
            offered_qos_profiles=list(offered))
        self.counts[topic] = 0

    def write(self, topic: str, timestamp_ns: int, data: bytes) -> None:
        """Append one serialized message received at ``timestamp_ns``."""
        self._writer.write(self._conns[topic], int(timestamp_ns), data)
        self.counts[topic] += 1

    def close(self) -> None:
        """Finish the bag (index + metadata.yaml)."""
        self._writer.close()

    def abort(self) -> None:
        """Drop the bag entirely."""
        try:
            self._writer.abort()
        finally:
            shutil.rmtree(self.path, ignore_errors=True)


def write_bag(path: str | os.PathLike, messages: Iterable[tuple[str, str, int, bytes]],
              storage: str = 'mcap', version: int = 9,
              qos: dict[str, Sequence[Qos]] | None = None) -> None:
    """Write ``(topic, type, timestamp_ns, cdr_bytes)`` records to a new bag in one go."""
    w = BagWriter(path, storage, version)
    try:
        for topic, msgtype, t, data in messages:
            w.add_topic(topic, msgtype, (qos or {}).get(topic, ()))
            w.write(topic, t, data)
        w.close()
    except BaseException:
        w.abort()
        raise


def convert_ros1(src: str | os.PathLike, dst: str | os.PathLike, storage: str = 'mcap',
                 version: int = 9) -> None:
    """Convert a ROS 1 ``.bag`` to a rosbag2 directory (what ``rosbags-convert`` does)."""
    from rosbags.convert import ConverterError, convert

    src, dst = Path(src), Path(dst)
    if not src.exists():
        raise BagError(src, 'no such bag (file does not exist)')
    if dst.exists():
        raise BagError(dst, 'output exists already; not overwriting')
    try:
        convert([src], dst, storage, version, None, 'file', None, None, [], [], [], [])
    except ConverterError as exc:
        shutil.rmtree(dst, ignore_errors=True)
        raise BagError(src, f'cannot convert: {_one_line(exc)}') from None
