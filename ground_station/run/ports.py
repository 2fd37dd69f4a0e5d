"""Free loopback ports for the processes of a run (``ampe fly``, the test and soak rigs).

A port is free "a moment ago": the kernel picks it for a probe socket that is closed at once,
so another process may take it before its user binds it. The users bind right after asking,
and a bind that fails says which port (never a silent share: nothing here or in the programs
sets ``SO_REUSEADDR``/``SO_REUSEPORT``).
"""

from __future__ import annotations

import socket

HOST = "127.0.0.1"
MAX_PORT = 65_535


def free_port(kind: socket.SocketKind) -> int:
    """A ``kind`` (``SOCK_DGRAM`` or ``SOCK_STREAM``) port on loopback the kernel just gave a probe."""
    with socket.socket(socket.AF_INET, kind) as probe:
        probe.bind((HOST, 0))
        return int(probe.getsockname()[1])


def free_tcp_port() -> int:
    """A TCP port on loopback (zenoh endpoints)."""
    return free_port(socket.SOCK_STREAM)


def free_udp_port() -> int:
    """A UDP port on loopback."""
    return free_port(socket.SOCK_DGRAM)


def udp_port_free(port: int) -> bool:
    """True when a UDP socket can bind ``port`` on loopback now."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        try:
            sock.bind((HOST, port))
        except OSError:
            return False
    return True


def free_udp_blocks(blocks: int, count: int, stride: int) -> list[int]:
    """``blocks`` base ports, each with ``count`` free UDP ports ``stride`` apart, all distinct
    (``ampe-sim``'s layout: vehicle k listens on ``base + stride * k``)."""
    chosen: list[int] = []
    taken: set[int] = set()
    while len(chosen) < blocks:
        base = free_udp_port()
        ports = [base + stride * k for k in range(count)]
        if ports[-1] > MAX_PORT or taken & set(ports) or not all(udp_port_free(p) for p in ports):
            continue
        chosen.append(base)
        taken.update(ports)
    return chosen
