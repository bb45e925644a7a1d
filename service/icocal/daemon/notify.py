"""sd_notify(3) without libsystemd: one datagram to $NOTIFY_SOCKET.

With ``Type=notify`` in the unit, systemd waits for ``READY=1`` before it counts
the service as started, so dependants start only once the buses are probed and
acquisition runs. Outside systemd the variable is unset and this does nothing.
"""

from __future__ import annotations

import logging
import os
import socket

log = logging.getLogger(__name__)

READY = "READY=1"
STOPPING = "STOPPING=1"


def notify(message: str) -> bool:
    """Send `message` to the service manager; False if there is none or it failed."""
    address = os.environ.get("NOTIFY_SOCKET")
    if not address:
        return False
    if address.startswith("@"):  # abstract namespace socket (sd_notify(3), NOTES)
        address = "\0" + address[1:]
    try:
        with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC) as sock:
            sock.connect(address)
            sock.sendall(message.encode("utf-8"))
    except OSError as exc:
        log.warning("sd_notify %r to %s failed: %s", message, address.lstrip("\0"), exc)
        return False
    return True
