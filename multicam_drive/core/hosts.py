"""Which addresses only this machine reaches: the one rule every server of the package (the
live view, the review page) uses to decide whether to warn that it is open to others."""
from __future__ import annotations

import ipaddress


def is_loopback(host: str) -> bool:
    """True for a host only this machine reaches (127.0.0.0/8, ::1, 'localhost')."""
    if host == 'localhost':
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False
