"""The web server's socket probes: is a TCP port free, and which LAN addresses reach this machine.

They live here, not in nvmp/web/server.py, because only the I/O layer opens sockets.
"""

from __future__ import annotations

import socket


class PortBusyError(Exception):
    """The port cannot be listened on; the message says why, in one line."""


def check_port_free(host: str, port: int) -> None:
    """Fail clearly on a busy port: viser would silently move to the next free one."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as probe:
        # As the server itself will bind: a port whose last connections are in TIME_WAIT (a server
        # just stopped with tabs open) is free; on Linux one being listened on still is not.
        probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            probe.bind((host, port))
        except OSError as exc:
            raise PortBusyError(
                f"cannot listen on {host}:{port}: {exc.strerror or exc} (is another server running?)"
            ) from exc


def url_of(host: str, port: int) -> str:
    """Where a browser on this machine opens a server listening on host:port."""
    return f"http://{'127.0.0.1' if host in ('0.0.0.0', '') else host}:{port}"


def lan_addresses() -> list[str]:
    """IPv4 addresses of this machine that other machines on the LAN can reach."""
    found: set[str] = set()
    try:
        for info in socket.getaddrinfo(socket.gethostname(), None, socket.AF_INET):
            found.add(info[4][0])
    except OSError:
        pass
    try:  # the address of the interface that routes outward (no packet is sent)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.connect(("192.0.2.1", 9))
            found.add(s.getsockname()[0])
    except OSError:
        pass
    return sorted(a for a in found if not a.startswith("127."))
