"""Velocity commands, odometry and diagnostics <-> standard messages.

* ``cmd_vel``: ``geometry_msgs/Twist`` (or ``TwistStamped``): ``linear.x`` = forward speed
  m/s, ``angular.z`` = yaw rate rad/s, positive = LEFT (REP-103); other fields zero.
* ``odom``: ``nav_msgs/Odometry``; the forward speed is ``twist.twist.linear.x``.
* ``/diagnostics``: ``diagnostic_msgs/DiagnosticArray`` with one ``DiagnosticStatus`` per
  node (name = the node's name, values = key/value strings).
"""
from __future__ import annotations

import math

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Twist, TwistStamped
from nav_msgs.msg import Odometry
from std_msgs.msg import Header

from multicam_drive.msg_bridges.errors import BridgeError
from multicam_drive.msg_bridges.results import Stamp, read_header


def velocity_to_msg(v: float, w: float, header: Header | None = None
                    ) -> Twist | TwistStamped:
    """A Twist, or a TwistStamped when ``header`` is given."""
    t = Twist()
    t.linear.x = float(v)
    t.angular.z = float(w)
    if header is None:
        return t
    return TwistStamped(header=header, twist=t)


def msg_to_velocity(msg: Twist | TwistStamped) -> tuple[float, float]:
    """(linear.x, angular.z) of a Twist or TwistStamped; BridgeError on non-finite values."""
    if isinstance(msg, TwistStamped):
        read_header(msg.header, 'cmd_vel.header')
        msg = msg.twist
    v, w = float(msg.linear.x), float(msg.angular.z)
    for name, val in (('linear.x', v), ('angular.z', w)):
        if not math.isfinite(val):
            raise BridgeError('nan', f'cmd_vel.{name} must be finite, got {val!r}')
    return v, w


def odom_to_speed(msg: Odometry) -> tuple[Stamp, float]:
    """(the header's stamp, the forward speed ``twist.twist.linear.x``)."""
    stamp = read_header(msg.header, 'odom.header')
    v = float(msg.twist.twist.linear.x)
    if not math.isfinite(v):
        raise BridgeError('nan', f'odom.twist.twist.linear.x must be finite, got {v!r}')
    return stamp, v


def odom_to_twist(msg: Odometry) -> tuple[Stamp, float, float]:
    """(the header's stamp, the forward speed ``twist.twist.linear.x``, the yaw rate
    ``twist.twist.angular.z``), both finite."""
    stamp, v = odom_to_speed(msg)
    w = float(msg.twist.twist.angular.z)
    if not math.isfinite(w):
        raise BridgeError('nan', f'odom.twist.twist.angular.z must be finite, got {w!r}')
    return stamp, v, w


def diagnostics_msg(name: str, level: int, message: str, values: dict[str, object],
                    header: Header, hardware_id: str = 'multicam_drive') -> DiagnosticArray:
    """A one-status DiagnosticArray; ``level`` is multicam_drive.core.diagnostics.OK ... STALE
    (the numbers of diagnostic_msgs' levels)."""
    status = DiagnosticStatus(level=bytes([level]), name=name, message=message,
                              hardware_id=hardware_id,
                              values=[KeyValue(key=str(k), value=str(v))
                                      for k, v in values.items()])
    return DiagnosticArray(header=header, status=[status])
