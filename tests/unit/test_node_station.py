"""A sensor node's radio station on the simulated radio (sim_bridge.world.node_station).

A :class:`RadioMedium` between node n1 (index 2, 1 Mbit of data), two UAVs and the base, with
positions the test moves, R_con 200 m, c_sensor 2 Mbit/s: a hand-over takes 0.5 s of contact.
The UAVs' side is played with real AMPE-dialect frames as the companion's data reactor sends
them (empty poll, ACKNOWLEDGED / REFUSED_FULL reports).
"""

from __future__ import annotations

from typing import Any

import pytest

from protocol.codec import RadioFrame
from protocol.mavlink import ampe_dialect
from protocol.mavlink.messages import CustodyEvent, custody_report_message, data_message_id
from sim_bridge.world.node_station import NodeStation
from sim_bridge.world.radio import RadioMedium, RadioSettings

D = ampe_dialect()
DT_S = 0.02
DATA_BITS = 1.0e6
SETTINGS = RadioSettings(r_con_m=200.0, c_sensor_bps=2.0e6, c_max_bps=4.0e6, transmit_power_w=10.0,
                         max_age_s=5.0)
NEAR, FAR = (150.0, 0.0, -100.0), (900.0, 0.0, -100.0)


class Air:
    """The medium, the station, and what reached each UAV (time, frame)."""

    def __init__(self) -> None:
        self.pos = {"n1": (0.0, 0.0, -100.0), "u1": NEAR, "u2": FAR, "base": (0.0, 100.0, -100.0)}
        self.t_s = 0.0
        self.got: dict[str, list[tuple[float, RadioFrame]]] = {"u1": [], "u2": [], "base": []}
        self.medium = RadioMedium(SETTINGS, {"n1": "node", "u1": "uav", "u2": "uav", "base": "base"},
                                  position=lambda pid, _t: self.pos[pid], deliver=self._deliver)
        self.station = NodeStation(node_id="n1", node_index=2, data_bits=DATA_BITS, medium=self.medium,
                                   position=lambda _t: self.pos["n1"], first_seq=1000)
        self._seq = 0

    def _deliver(self, receiver: str, frame: RadioFrame) -> None:
        if receiver == "n1":
            self.station.receive(frame)
        else:
            self.got[receiver].append((self.t_s, frame))

    def send(self, uav: str, payload: bytes = b"") -> None:
        self._seq += 1
        self.medium.submit(RadioFrame(sender_id=uav, seq=self._seq, t_s=self.t_s, pos_ned_m=self.pos[uav],
                                      payload=payload, dest_id="n1"))

    def answer(self, uav: str, event: CustodyEvent) -> None:
        report = custody_report_message(D, message_id="msg-n1", node_index=2, holder_system_id=1, event=event,
                                        bits=DATA_BITS, time_s=self.t_s)
        self.send(uav, bytes(report.pack(D.MAVLink(None, srcSystem=1, srcComponent=191))))

    def run(self, seconds: float) -> None:
        for _ in range(round(seconds / DT_S)):
            self.t_s += DT_S
            self.station.step(self.t_s)  # the world's order: stations, then the radio
            self.medium.step(self.t_s, DT_S)

    def handovers(self, uav: str) -> list[tuple[float, Any]]:
        out = []
        for t, frame in self.got[uav]:
            (msg,) = D.MAVLink(None).parse_buffer(frame.payload)
            out.append((t, msg))
        return out


def test_poll_in_range_gets_the_message_after_data_bits_over_c_sensor() -> None:
    air = Air()
    air.send("u1")
    air.run(0.4)
    assert air.got["u1"] == [] and air.station.stats.handovers == 1  # on the air, not through
    air.run(0.3)
    ((t, msg),) = air.handovers("u1")
    assert t == pytest.approx(0.02 + DATA_BITS / SETTINGS.c_sensor_bps, abs=0.05)
    assert msg.get_type() == "AMPE_CUSTODY_REPORT" and msg.event == int(CustodyEvent.HANDED_OVER)
    assert (msg.message_id, msg.node_index, msg.bits) == (data_message_id("msg-n1"), 2, 1_000_000)
    assert msg.get_srcSystem() == air.station.system_id
    assert air.got["u1"][0][1].sender_id == "n1" and air.got["u1"][0][1].seq == 1001
    assert air.station.holding  # until the UAV acknowledges


def test_ack_passes_custody_once_and_later_polls_learn_who_took_it() -> None:
    """After custody passed, the holder's polls get nothing; another UAV's poll gets
    TAKEN_EARLIER naming the holder's system id (from its acknowledgement) and the hand-over
    time, in a frame without the data's bits on the air."""
    air = Air()
    air.send("u1")
    air.run(0.7)
    air.answer("u2", CustodyEvent.ACKNOWLEDGED)  # not the UAV it was offered to (and out of range)
    air.pos["u2"] = NEAR
    air.run(0.2)
    assert air.station.holding
    air.answer("u1", CustodyEvent.ACKNOWLEDGED)
    air.run(0.2)
    assert not air.station.holding and air.station.stats.handed_over_to == "u1"
    acked_s = air.station.stats.handed_over_s
    assert acked_s is not None
    air.send("u1")
    air.send("u2")
    air.run(0.1)  # far less than the 0.5 s the data would take
    assert len(air.got["u1"]) == 1 and air.station.stats.handovers == 1
    ((_t, told),) = air.handovers("u2")
    assert told.event == int(CustodyEvent.TAKEN_EARLIER) and told.holder_system_id == 1
    assert told.message_id == data_message_id("msg-n1") and told.time_ms == round(1000 * acked_s)


def test_interrupted_transfer_resumes_where_it_stopped() -> None:
    air = Air()
    air.send("u1")
    air.run(0.3)  # 0.28 s of the 0.5 s through
    air.pos["u1"] = FAR
    air.run(2.0)
    assert air.got["u1"] == []
    air.pos["u1"] = NEAR
    air.run(0.3)
    ((t, _msg),) = air.handovers("u1")
    assert t - 2.3 == pytest.approx(0.5 - 0.28, abs=0.05)  # only the remaining bits
    assert air.station.stats.handovers == 1


def test_transfer_waiting_past_max_age_restarts_on_the_next_poll() -> None:
    air = Air()
    air.send("u1")
    air.run(0.3)
    air.pos["u1"] = FAR
    air.run(SETTINGS.max_age_s + 1.0)  # dropped by the radio
    air.pos["u1"] = NEAR
    air.run(1.0)
    assert air.got["u1"] == []
    t_poll = air.t_s
    air.send("u1")
    air.run(0.7)
    ((t, _msg),) = air.handovers("u1")
    assert t - t_poll == pytest.approx(0.02 + 0.5, abs=0.05)  # from the first bit again
    assert air.station.stats.handovers == 2


def test_one_handover_on_the_air_at_a_time() -> None:
    air = Air()
    air.pos["u2"] = (0.0, 150.0, -100.0)
    air.send("u1")
    air.run(0.1)
    air.send("u2")
    air.send("u1")  # the companion polls again while the transfer is under way
    air.run(1.0)
    assert len(air.got["u1"]) == 1 and air.got["u2"] == []
    assert air.station.stats.polls == 3 and air.station.stats.handovers == 1


def test_delivered_but_unacknowledged_is_offered_to_the_next_poller_and_refusal_keeps_it() -> None:
    air = Air()
    air.send("u1")
    air.run(0.7)
    air.answer("u1", CustodyEvent.REFUSED_FULL)
    air.run(0.1)
    assert air.station.holding and air.station.stats.refusals == 1
    air.pos["u2"] = (0.0, 150.0, -100.0)
    air.send("u2")
    air.run(0.7)
    assert len(air.handovers("u2")) == 1
    air.answer("u2", CustodyEvent.ACKNOWLEDGED)
    air.run(0.1)
    assert air.station.stats.handed_over_to == "u2"


def test_poll_out_of_range_is_not_heard() -> None:
    air = Air()
    air.send("u2")  # 900 m away
    air.run(1.0)
    assert air.station.stats.polls == 0 and air.got["u2"] == []


def test_bad_data_size_is_refused() -> None:
    medium = Air().medium
    with pytest.raises(ValueError, match="n9: data_bits"):
        NodeStation(node_id="n9", node_index=0, data_bits=0.0, medium=medium,
                    position=lambda _t: (0.0, 0.0, 0.0), first_seq=0)
