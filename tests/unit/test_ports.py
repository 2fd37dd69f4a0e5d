"""Ports a run hands to a program started later stay taken until that program starts."""

from __future__ import annotations

import errno
import socket

from ground_station.run.ports import HOST, HeldUdpBlocks


def _bind_errno(port: int) -> int:
    """0 when a UDP socket can bind ``port`` on loopback now, else the bind's errno."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        try:
            sock.bind((HOST, port))
        except OSError as error:
            return error.errno or -1
    return 0


def test_held_ports_are_refused_to_others_until_released() -> None:
    stride, count = 10, 3
    with HeldUdpBlocks(2, count, stride) as held:
        ports = [base + stride * k for base in held.bases for k in range(count)]
        assert len(set(ports)) == 2 * count
        assert [_bind_errno(p) for p in ports] == [errno.EADDRINUSE] * len(ports)
        held.release()
        assert [_bind_errno(p) for p in ports] == [0] * len(ports)


def test_release_is_idempotent_and_the_context_releases() -> None:
    with HeldUdpBlocks(1, 2, 10) as held:
        base = held.bases[0]
        assert _bind_errno(base) == errno.EADDRINUSE
    held.release()
    assert _bind_errno(base) == 0 and _bind_errno(base + 10) == 0
