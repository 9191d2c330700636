"""``/diagnostics`` (diagnostic_msgs/DiagnosticArray) -> plain statuses, for readers that
show them (the live view); the writer side is :func:`multicam_drive.msg_bridges.control.
diagnostics_msg`."""
from __future__ import annotations

from dataclasses import dataclass

from diagnostic_msgs.msg import DiagnosticArray

from multicam_drive.msg_bridges.errors import BridgeError
from multicam_drive.msg_bridges.results import Stamp, read_header

MAX_STATUSES = 1024


@dataclass(frozen=True)
class StatusReport:
    """One DiagnosticStatus: level 0 OK, 1 WARN, 2 ERROR, 3 STALE."""

    name: str
    level: int
    message: str
    values: dict[str, str]


def msg_to_statuses(msg: DiagnosticArray) -> tuple[Stamp, list[StatusReport]]:
    """The array's stamp and statuses. BridgeError ``stamp`` (bad header), ``shape`` (more
    than MAX_STATUSES statuses), ``range`` (a level outside 0..3)."""
    stamp = read_header(msg.header, 'diagnostics.header')
    if len(msg.status) > MAX_STATUSES:
        raise BridgeError('shape', f'diagnostics has {len(msg.status)} statuses, at most '
                                   f'{MAX_STATUSES} are read')
    out = []
    for i, st in enumerate(msg.status):
        level = st.level if isinstance(st.level, int) else int.from_bytes(st.level, 'little')
        if level not in (0, 1, 2, 3):
            raise BridgeError('range', f'diagnostics.status[{i}].level = {level} is not '
                                       '0..3 (OK, WARN, ERROR, STALE)')
        out.append(StatusReport(str(st.name), level, str(st.message),
                                {str(kv.key): str(kv.value) for kv in st.values}))
    return stamp, out
