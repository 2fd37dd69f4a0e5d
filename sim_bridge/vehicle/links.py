"""Several MAVLink links of one vehicle seen as one (an autopilot's telemetry ports).

The group routes between its links as an autopilot does (:mod:`.routing`): what a peer on one
link sends for a peer on another (the ground station's plan for the companion, the companion's
reports for the ground station) is forwarded there, and only what is for the autopilot itself
comes out of :meth:`LinkGroup.receive` (or :meth:`LinkGroup.receive_tagged`, which says
which link each message came in on, so that the autopilot answers on that link and keeps its
telemetry streams per link, as ArduPilot does per telemetry port).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from protocol.mavlink.endpoint import MavEndpoint
from sim_bridge.vehicle.routing import Router
from sim_bridge.vehicle.udp import MavUdpEndpoint


class LinkGroup:
    """Receives from every endpoint (in order), routes between them, sends on all of them.

    The autopilot's identity is the first endpoint's ``source_ids``.
    """

    def __init__(self, endpoints: Sequence[MavUdpEndpoint | SignedLink]) -> None:
        if not endpoints:
            raise ValueError("a link group needs at least one endpoint")
        self.endpoints = tuple(endpoints)
        sysid, compid = self.endpoints[0].source_ids
        self.router = Router(sysid=sysid, compid=compid, n_links=len(self.endpoints))

    @property
    def channels(self) -> int:
        """How many links the group has (channel ``i`` is ``endpoints[i]``)."""
        return len(self.endpoints)

    def receive(self) -> list[Any]:
        """Messages waiting on any endpoint that the autopilot handles; the rest are forwarded."""
        return [msg for _channel, msg in self.receive_tagged()]

    def receive_tagged(self) -> list[tuple[int, Any]]:
        """Like :meth:`receive`, each message with the index of the link it came in on."""
        out: list[tuple[int, Any]] = []
        for index, ep in enumerate(self.endpoints):
            for msg in ep.receive():
                decision = self.router.route(msg, index)
                for other in decision.forward_to:
                    self.endpoints[other].forward(msg)
                if decision.local:
                    out.append((index, msg))
        return out

    def send(self, msg: Any) -> None:
        """Send ``msg`` on every endpoint."""
        for ep in self.endpoints:
            ep.send(msg)

    def send_on(self, channel: int, msg: Any) -> None:
        """Send ``msg`` on link ``channel`` only (an answer, or that link's telemetry stream)."""
        self.endpoints[channel].send(msg)

    def close(self) -> None:
        """Close every endpoint."""
        for ep in self.endpoints:
            ep.close()


class SignedLink:
    """A vehicle link on a signed :class:`protocol.mavlink.endpoint.MavEndpoint` (listen mode).

    The endpoint checks every frame's signature and signs what it sends; it answers the last
    station whose frame it accepted, so this is the link for one ground station (the long-range
    radio, through the link emulator). Until a signed frame has arrived there is nobody to send
    to and telemetry is dropped, as a radio with no peer would.
    """

    def __init__(self, endpoint: MavEndpoint) -> None:
        self.endpoint = endpoint

    @property
    def port(self) -> int:
        """The bound UDP port."""
        return self.endpoint.local_address[1]

    @property
    def source_ids(self) -> tuple[int, int]:
        """``(sysid, compid)`` this link sends as."""
        mav = self.endpoint.mav
        return int(mav.srcSystem), int(mav.srcComponent)

    def receive(self) -> list[Any]:
        """Accepted (signed) messages waiting on the socket."""
        out: list[Any] = []
        while (msg := self.endpoint.recv(0.0)) is not None:
            out.append(msg)
        return out

    def send(self, msg: Any) -> None:
        """Sign and send ``msg`` to the station, if one has spoken."""
        if self.endpoint.peer is not None:
            self.endpoint.send(msg)

    def forward(self, msg: Any) -> None:
        """Send a message received on another link, signed here but under its sender's ids.

        The station requires signatures, so the original bytes cannot pass as they are: the
        frame is packed again with the sender's system and component ids and this link's key.
        """
        if self.endpoint.peer is None:
            return
        mav = self.endpoint.mav
        own = mav.srcSystem, mav.srcComponent
        mav.srcSystem, mav.srcComponent = msg.get_srcSystem(), msg.get_srcComponent()
        try:
            self.endpoint.send(msg)
        finally:
            mav.srcSystem, mav.srcComponent = own

    def close(self) -> None:
        """Close the endpoint (its signing timestamp is stored)."""
        self.endpoint.close()
