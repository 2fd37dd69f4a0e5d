"""The ground station's saved state (ground_station.run.station_state): it reads back what was
written (plans, records, missions), a bad file is an error naming file and field (never a
silent fresh start), and an interrupted write leaves the previous state whole; a restarted
station checks each vehicle's mission against the record (ground_station.run.station)."""

from __future__ import annotations

import os
from dataclasses import replace
from pathlib import Path

import pytest

from ground_station.agent.planner import ReplanRecord
from ground_station.agent.uplink import UplinkRecord
from ground_station.planning.fast import FastPlanner
from ground_station.planning.problem import problem_from_scenario
from ground_station.run import station_state
from ground_station.run.station import check_mission
from ground_station.run.station_state import HeldMission, StationState, StationStateError
from ground_station.uplink import MissionResult, TransferReport
from protocol.mission import MissionItem, mission_crc32
from protocol.scenario import load_scenario

SCENARIO = Path(__file__).resolve().parents[2] / "scenarios" / "thesis_static.toml"


def _state(plan_ids: tuple[int, ...]) -> StationState:
    replan = ReplanRecord(
        index=1, started_s=40.0, collected_s=45.0, reason="initial plan", method="fast", planner_wall_s=0.1,
        adopted=True, plan_id=1, makespan_s=300.0, gap=None, visits={"uav1": ("n1", "n3")},
    )  # fmt: skip
    upload = UplinkRecord(
        uav_id="uav1", plan_id=1, started_s=45.0, finished_s=47.0, result="success", operation="upload",
        items=7, mission_crc32=0x1234ABCD, start_seq=1, mode_set=True, frames_sent=20, retransmissions=1,
        detail="", visits=("n1", "n3"),
    )  # fmt: skip
    return StationState(
        plan_ids=plan_ids,
        current_plan_id=plan_ids[-1],
        abandoned=("n4",),
        collected_by={"n1": "uav1"},
        missions={"uav1": HeldMission(plan_id=1, crc32=0x1234ABCD, items=7)},
        replans=(replan,),
        uplinks=(upload,),
    )


def test_what_is_saved_reads_back_equal(tmp_path: Path) -> None:
    scenario = load_scenario(SCENARIO)
    plan = FastPlanner().plan(problem_from_scenario(scenario), time_limit_s=0.5)
    state = _state((plan.plan_id,))
    station_state.save(tmp_path, [plan], state, None)
    loaded = station_state.load(tmp_path)
    assert loaded is not None
    back, plans = loaded
    assert back == state
    assert plans == {plan.plan_id: plan}
    assert sorted(p.name for p in (tmp_path / "station").iterdir()) == ["state.json"]  # no temporary left


def test_no_state_is_none_and_a_bad_one_names_file_and_field(tmp_path: Path) -> None:
    assert station_state.load(tmp_path) is None
    path = tmp_path / "station" / "state.json"
    path.parent.mkdir()
    path.write_text('{"plan_ids": [1], "current_plan_id": "one"}')
    with pytest.raises(StationStateError) as err:
        station_state.load(tmp_path)
    assert str(path) in str(err.value) and "current_plan_id" in str(err.value)
    path.write_text('{"plan_ids": [1, 2], "current_plan_id": 2}')
    with pytest.raises(StationStateError, match=r"plan-1\.json"):
        station_state.load(tmp_path)


def test_a_write_cut_short_leaves_the_previous_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = tmp_path / "station" / "state.json"
    station_state.write_atomic(path, b'{"old": true}')

    def crash(_src: object, _dst: object) -> None:
        raise OSError("killed before the rename")

    monkeypatch.setattr(os, "replace", crash)
    with pytest.raises(OSError, match="killed"):
        station_state.write_atomic(path, b'{"new": tru')
    assert path.read_bytes() == b'{"old": true}'


def _download(
    items: tuple[MissionItem, ...], result: MissionResult = MissionResult.SUCCESS
) -> TransferReport:
    return TransferReport(operation="download", result=result, duration_s=0.1, items=items)


def test_a_vehicle_mission_is_verified_by_length_and_crc() -> None:
    """The restarted station trusts its record only if the vehicle holds exactly that mission."""
    items = tuple(
        MissionItem(
            seq=k, frame=6, command=16, x_lat_e7=634_305_000 + 1000 * k, y_lon_e7=103_951_000, z_m=100.0
        )
        for k in range(4)
    )
    recorded = HeldMission(plan_id=3, crc32=mission_crc32(items), items=len(items))
    assert check_mission(recorded, _download(items)).held == recorded
    moved = (*items[:3], replace(items[3], x_lat_e7=items[3].x_lat_e7 + 1))  # one waypoint 1 cm off
    verdict = check_mission(recorded, _download(moved))
    assert verdict.held is None and "not plan 3's" in verdict.text
    assert check_mission(recorded, _download(items[:3])).held is None
    failed = check_mission(recorded, _download((), MissionResult.TIMEOUT))
    assert failed.held is None and failed.text.startswith("download failed")
    assert check_mission(None, _download(items)).held is None
