"""msg_bridges: the only code that knows ROS message layouts.

Every function converts between a standard ROS message and plain numpy / dataclasses, and
raises :class:`BridgeError` (one type, a message naming field and value) on bad input.
"""
from multicam_drive.msg_bridges.errors import BridgeError

__all__ = ['BridgeError']
