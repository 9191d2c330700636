"""/diagnostics for a node, in the diagnostic_updater style: the node injects itself,
the health is plain data.

Use::

    from multicam_drive.core.diagnostics import OK, ERROR, Status
    self.diagnostics = Updater(self, self.health, faults=self.faults)

    def health(self) -> Status:
        return Status(OK, 'publishing', {'frames': self.frames})

``Updater(node, produce, faults=None, hardware_id='multicam_drive', period_s=1.0)`` creates
the /diagnostics publisher (DIAGNOSTICS_QOS) and a timer on the node's clock (sim time with
use_sim_time) that calls ``produce()`` every ``period_s`` and publishes its
:class:`~multicam_drive.core.diagnostics.Status` under the node's fully qualified name,
with ``rejected_<kind>`` counts of ``faults`` (a :class:`FaultLog`) appended.
``update()`` publishes at once. :class:`ReceiveCount` is the one count of what reached a
node's input subscription (for its /diagnostics: ``<name>_arrived``, ``<name>_skipped``,
``<name>_lost``), the same figure the camera readers give. The status rules (merge,
freshness, timing stats) are in :mod:`multicam_drive.core.diagnostics`; the message layout
in msg_bridges.control.
"""
from __future__ import annotations

import os
from collections.abc import Callable

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.node import Node
from rclpy.qos import QoSProfile

from multicam_drive.core.diagnostics import Status, rejected_values
from multicam_drive.core.sources import SequenceGaps
from multicam_drive.drive_nodes.qos import DIAGNOSTICS_QOS
from multicam_drive.msg_bridges.control import diagnostics_msg
from multicam_drive.msg_bridges.results import make_header


class Updater:
    """Publishes ``produce()`` on /diagnostics every ``period_s`` (see the module doc)."""

    def __init__(self, node: Node, produce: Callable[[], Status], faults=None,
                 hardware_id: str = 'multicam_drive', period_s: float = 1.0):
        self._node = node
        self._produce = produce
        self._faults = faults
        self.hardware_id = hardware_id
        self.pub = node.create_publisher(DiagnosticArray, '/diagnostics', DIAGNOSTICS_QOS)
        self.timer = node.create_timer(period_s, self.update)

    def status(self) -> Status:
        """The node's status now, with the rejected-input counts."""
        st = self._produce()
        if self._faults is None:
            return st
        return Status(st.level, st.message, {**st.values, **rejected_values(self._faults.counts)})

    def update(self) -> None:
        st = self.status()
        now = self._node.get_clock().now().nanoseconds
        self.pub.publish(diagnostics_msg(self._node.get_fully_qualified_name(), st.level,
                                         st.message, dict(st.values), make_header(now),
                                         self.hardware_id))


class ReceiveCount:
    """One input subscription of a node and the count of what reached it: ``arrived``
    (the callback ran), ``skipped`` (samples overwritten in the reader's history while the
    node was busy: the gaps in the writer's sequence numbers less what DDS reported lost)
    and ``lost`` (DDS's message-lost count). arrived + skipped is what the transport
    delivered, whatever the node then did with it: a node that falls behind under load
    skips, a transport that drops loses, and the two are told apart (soak's delivered
    rate is this figure; docs/faults.md). Under the EventsExecutor, which gives no message
    info, ``skipped`` is None."""

    def __init__(self, node: Node, msg_type, topic: str, callback: Callable[[object], None],
                 qos: QoSProfile):
        self.callback = callback
        self.arrived = 0
        self.lost = 0
        self._gaps = SequenceGaps()
        self._with_info = os.environ.get('MULTICAM_DRIVE_EXECUTOR', '') != 'events'
        self.subscription = node.create_subscription(
            msg_type, topic, self._on_info if self._with_info else self._on_msg, qos,
            event_callbacks=SubscriptionEventCallbacks(message_lost=self._on_lost))

    @property
    def skipped(self) -> int | None:
        return max(0, self._gaps.missed - self.lost) if self._with_info else None

    def _on_msg(self, msg) -> None:
        self.arrived += 1
        self.callback(msg)

    def _on_info(self, msg, info) -> None:
        self._gaps.add(info.get('publication_sequence_number') if isinstance(info, dict)
                       else None)
        self._on_msg(msg)

    def _on_lost(self, info) -> None:
        self.lost += int(info.total_count_change)

    def values(self, name: str) -> dict[str, int | str]:
        """``<name>_arrived``, ``<name>_skipped`` and ``<name>_lost`` for /diagnostics."""
        skipped = self.skipped
        return {f'{name}_arrived': self.arrived,
                f'{name}_skipped': 'n/a (events executor)' if skipped is None else skipped,
                f'{name}_lost': self.lost}
