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
``update()`` publishes at once. What reached a node's input subscription (for its
/diagnostics: ``<name>_arrived``, ``<name>_skipped``, ``<name>_lost``) is counted by
:class:`multicam_drive.drive_nodes.transport.ReceiveCount`, the camera readers' base. The
status rules (merge,
freshness, timing stats) are in :mod:`multicam_drive.core.diagnostics`; the message layout
in msg_bridges.control.
"""
from __future__ import annotations

from collections.abc import Callable

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.node import Node

from multicam_drive.core.diagnostics import Status, rejected_values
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
