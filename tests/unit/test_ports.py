"""Ports a run hands to a program started later stay taken until that program starts."""

from __future__ import annotations

import errno
import socket

import pytest

from ground_station.run.ports import HOST, HeldUdpBlocks


def _bind(port: int) -> socket.socket:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sock.bind((HOST, port))
    except OSError:
        sock.close()
        raise
    return sock


def test_held_ports_are_refused_to_others_until_released() -> None:
    stride, count = 10, 3
    with HeldUdpBlocks(2, count, stride) as held:
        ports = [base + stride * k for base in held.bases for k in range(count)]
        assert len(set(ports)) == 2 * count
        for port in ports:
            with pytest.raises(OSError) as refused:
                _bind(port)
            assert refused.value.errno == errno.EADDRINUSE
        held.release()
        for port in ports:
            _bind(port).close()


def test_release_is_idempotent_and_the_context_releases() -> None:
    with HeldUdpBlocks(1, 2, 10) as held:
        base = held.bases[0]
    held.release()
    _bind(base).close()
    _bind(base + 10).close()
