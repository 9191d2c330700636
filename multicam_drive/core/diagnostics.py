"""Node health as plain data: a :class:`Status` (level, message, key/values) and the rules
that combine statuses. No ROS: the nodes build statuses here and hand them to
``multicam_drive.drive_nodes.diagnostics.Updater``, which publishes them on /diagnostics
through msg_bridges (the only code that knows the message layout).

Levels are diagnostic_msgs/DiagnosticStatus's numbers (OK 0, WARN 1, ERROR 2, STALE 3);
a larger level is worse, so the worst of several is their maximum.
"""
from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field

import numpy as np

OK, WARN, ERROR, STALE = 0, 1, 2, 3
LEVELS = (OK, WARN, ERROR, STALE)


@dataclass(frozen=True)
class Status:
    """One node's health: ``level`` (OK / WARN / ERROR / STALE), a one-line ``message`` and
    key/values (each shown as text)."""

    level: int
    message: str
    values: Mapping[str, object] = field(default_factory=dict)

    def __post_init__(self):
        if self.level not in LEVELS:
            raise ValueError(f'diagnostic level must be one of {LEVELS}, got {self.level!r}')


def merge(*statuses: Status) -> Status:
    """One status from several checks: the worst level, the messages of the checks at that
    level (joined with '; ', so the reader sees every reason for it), and every key/value
    (a later status's value wins for the same key)."""
    if not statuses:
        raise ValueError('merge needs at least one status')
    worst = max(s.level for s in statuses)
    message = '; '.join(dict.fromkeys(s.message for s in statuses if s.level == worst))
    values: dict[str, object] = {}
    for s in statuses:
        values.update(s.values)
    return Status(worst, message, values)


def freshness(age_s: float | None, max_age_s: float, ok: str, missing: str,
              level: int = ERROR) -> Status:
    """OK (``ok``) when the last input is at most ``max_age_s`` old, else ``level`` with
    ``missing`` (also when there never was one: ``age_s`` None)."""
    if age_s is None or age_s > max_age_s:
        return Status(level, missing)
    return Status(OK, ok)


def age_text(age_s: float | None) -> str:
    """An input's age for a key/value: 'never' before the first one, else seconds."""
    return 'never' if age_s is None else f'{age_s:.3f}'


def timing_values(samples_ms: Iterable[float], prefix: str = 'infer_ms',
                  stats: tuple[str, ...] = ('mean', 'max', 'last')) -> dict[str, str]:
    """``{prefix_mean, prefix_max, prefix_last}`` of recent durations (ms), 'n/a' when there
    are none yet."""
    ms = np.asarray(list(samples_ms), dtype=np.float64)
    fns = {'mean': np.mean, 'max': np.max, 'last': lambda a: a[-1]}
    return {f'{prefix}_{s}': f'{fns[s](ms):.3f}' if ms.size else 'n/a' for s in stats}


def rejected_values(counts: Mapping[str, int]) -> dict[str, int]:
    """``rejected_<kind>``: how many inputs were rejected, per kind of fault."""
    return {f'rejected_{k}': n for k, n in dict(counts).items()}
