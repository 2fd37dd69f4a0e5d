"""Free loopback ports for the processes of a run (``ampe fly``, the test and soak rigs).

A port from :func:`free_port` is free "a moment ago": the kernel picks it for a probe socket that
is closed at once, so another process may take it before its user binds it. Ports a run hands to
a program started later (``ampe-sim``'s vehicle ports) are therefore held bound by
:class:`HeldUdpBlocks` until just before that program starts: meanwhile the link emulators and the
bus bind port 0, and the kernel cannot give them a held port. A bind that fails says which port
(never a silent share: nothing here or in the programs sets ``SO_REUSEADDR``/``SO_REUSEPORT``).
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


class HeldUdpBlocks:
    """``blocks`` base ports, each with ``count`` free UDP ports ``stride`` apart, all distinct
    (``ampe-sim``'s layout: vehicle k listens on ``base + stride * k``), bound by this process
    until :meth:`release`."""

    def __init__(self, blocks: int, count: int, stride: int) -> None:
        self.bases: list[int] = []
        self._held: dict[int, socket.socket] = {}
        try:
            while len(self.bases) < blocks:
                self._hold_block(count, stride)
        except BaseException:
            self.release()
            raise

    def _hold_block(self, count: int, stride: int) -> None:
        """Hold one more block, or none when a port of it is out of range or taken."""
        base = free_udp_port()
        ports = [base + stride * k for k in range(count)]
        if ports[-1] > MAX_PORT or self._held.keys() & set(ports):
            return
        block: dict[int, socket.socket] = {}
        for port in ports:
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            try:
                sock.bind((HOST, port))
            except OSError:
                sock.close()
                for taken in block.values():
                    taken.close()
                return
            block[port] = sock
        self._held.update(block)
        self.bases.append(base)

    def release(self) -> None:
        """Unbind every held port, for the program they were chosen for to bind them."""
        for sock in self._held.values():
            sock.close()
        self._held.clear()

    def __enter__(self) -> HeldUdpBlocks:
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()
