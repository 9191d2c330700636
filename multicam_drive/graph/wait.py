"""The simulator's start hold: which topics it waits for, with how many readers, before its
first lock-stepped frame (``sim_vehicle``'s ``wait_topics``), and the parser of the
``TOPIC=N`` form shared with ``bag play --subscribers``."""
from __future__ import annotations


def wait_params(topics: dict[str, int], clock_readers: int) -> dict:
    """sim_vehicle holds its first frame until each of ``topics`` has as many matched
    subscribers as its count (the nodes of the graph that read it, a recorder included) and
    /clock ``clock_readers`` (one per sim-time node, :func:`sim_time_nodes`): every reader
    is connected before the first step, so no frame is lost and no watchdog zero steps the
    world while a node is still starting. A count of 1 is not enough where the recorder also
    reads a topic: a recorder that started first would release the world while fusion is
    still subscribing. Entries are ``TOPIC=N`` as in ``bag play --subscribers``."""
    counts = {**topics, '/clock': clock_readers}
    return {'wait_subscribers': 1, 'wait_topics': ','.join(
        t if n == 1 else f'{t}={n}' for t, n in counts.items())}




def parse_topic_count(spec: str, default: int | None = None, minimum: int = 0
                      ) -> tuple[str, int]:
    """``'TOPIC=N'`` -> ``(TOPIC, N)``; a bare ``'TOPIC'`` -> ``(TOPIC, default)`` where a
    default is given. The one reader of this form (``bag play --subscribers``,
    sim_vehicle's ``wait_topics``); raises ValueError naming the bad entry."""
    text = spec.strip()
    topic, sep, n = text.rpartition('=')
    if not sep:
        topic = text
    if not topic or (sep and not (n.isdigit() and int(n) >= minimum)) \
            or (not sep and default is None):
        form = 'TOPIC=N' if default is None else 'TOPIC or TOPIC=N'
        raise ValueError(f'{spec!r} is not {form} with N >= {minimum}')
    return topic, int(n) if sep else default


def parse_wait_topics(text: str, default: int) -> list[tuple[str, int]]:
    """sim_vehicle's ``wait_topics`` (:func:`wait_params`): ``'a,b=2'`` ->
    ``[('a', default), ('b', 2)]``; raises ValueError on a bad entry."""
    try:
        return [parse_topic_count(t, default) for t in text.split(',') if t.strip()]
    except ValueError as exc:
        raise ValueError(f'wait_topics: {exc}') from None
