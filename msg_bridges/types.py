"""Message classes by name: the one lookup the bag tools and the live view share."""
from __future__ import annotations

import importlib


def msg_class(name: str):
    """The installed Python class of a message type named ``pkg/msg/Name`` (rosbag2,
    ``ros2 topic``), ``pkg/Name`` or ``pkg.msg.Name`` (Python); :class:`LookupError`
    naming the missing module where it is not installed."""
    try:  # rosidl_runtime_py where a ROS install provides it; else import by name
        from rosidl_runtime_py.utilities import get_message

        return get_message(name)
    except (ImportError, AttributeError, ValueError, ModuleNotFoundError):
        pass
    if '/' in name:
        pkg, _, cls = name.partition('/msg/')
        if not cls:
            pkg, _, cls = name.partition('/')
    else:
        pkg, _, cls = name.partition('.msg.')
    try:
        return getattr(importlib.import_module(f'{pkg}.msg'), cls)
    except (ImportError, AttributeError, ValueError):
        raise LookupError(f'message type {name} is not installed '
                          f'(no Python module {pkg}.msg.{cls})') from None
