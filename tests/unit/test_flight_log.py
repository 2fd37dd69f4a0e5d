"""The companion's flight log format: what is written reads back; a kill mid-line loses only
that line; anything else malformed is refused naming the line and field."""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from protocol.errors import InputError
from protocol.flight_log import Channel, FlightLogWriter, read_flight_log

INPUTS = (Channel(name="elevator_rad", lo=-0.3, hi=0.3, trim=0.02),
          Channel(name="throttle_01", lo=0.0, hi=1.0))
STATES = (Channel(name="airspeed_m_s", lo=12.0, hi=28.0, trim=19.0), Channel(name="altitude_m"))


def two_steps(path: Path) -> None:
    log = FlightLogWriter(path, uav_id="uav2", formulation="thesis", dt_s=0.25, inputs=INPUTS, states=STATES)
    log.record(0.0, (19.0, 100.0), (0.02, 0.4), feedback_s=0.0005, prepare_s=None)
    log.record(0.25, (19.5, math.nan), (0.05, 0.6), feedback_s=0.0007, prepare_s=0.0011)
    log.close()


def test_a_log_reads_back_as_written(tmp_path: Path) -> None:
    path = tmp_path / "companions" / "uav2.flight.jsonl"
    two_steps(path)
    log = read_flight_log(path)
    assert (log.uav_id, log.formulation, log.dt_s) == ("uav2", "thesis", 0.25)
    assert log.inputs == INPUTS and log.states == STATES
    assert log.t_s.tolist() == [0.0, 0.25]
    assert log.input_values.tolist() == [[0.02, 0.4], [0.05, 0.6]]
    assert log.state_values[0].tolist() == [19.0, 100.0] and np.isnan(log.state_values[1, 1])
    assert log.feedback_ms == pytest.approx([0.5, 0.7])
    assert np.isnan(log.prepare_ms[0]) and log.prepare_ms[1] == pytest.approx(1.1)


def test_a_last_line_cut_short_is_left_out(tmp_path: Path) -> None:
    path = tmp_path / "uav2.jsonl"
    two_steps(path)
    text = path.read_text()
    path.write_text(text + '{"t_s": 0.5, "states": [19.')
    assert read_flight_log(path).t_s.tolist() == [0.0, 0.25]


def test_a_restarted_companion_appends_and_its_line_cut_short_is_left_out(tmp_path: Path) -> None:
    """A companion killed mid-line and started again: both lives' steps read back, in order, and
    the cut line is dropped; a restart with another NMPC (other channels) is refused."""
    path = tmp_path / "uav2.jsonl"
    two_steps(path)
    with path.open("a") as f:
        f.write('{"t_s": 0.5, "states": [19.')
    log = FlightLogWriter(path, uav_id="uav2", formulation="thesis", dt_s=0.25, inputs=INPUTS, states=STATES)
    log.record(7.0, (18.0, 99.0), (0.0, 0.3), feedback_s=0.0004, prepare_s=0.001)
    log.close()
    assert read_flight_log(path).t_s.tolist() == [0.0, 0.25, 7.0]
    other = FlightLogWriter(path, uav_id="uav2", formulation="thesis", dt_s=0.25, inputs=INPUTS[:1],
                            states=STATES)
    other.close()
    with pytest.raises(InputError) as err:
        read_flight_log(path)
    assert err.value.field == f"line {len(path.read_text().splitlines())}"


@pytest.mark.parametrize(
    ("edit", "field"),
    [
        (lambda lines: ['{"kind": "step"}', *lines[1:]], "line 1.kind"),
        (lambda lines: [lines[0].replace('"hi": 0.3', '"hi": "high"'), *lines[1:]], "line 1.inputs[0].hi"),
        (lambda lines: [*lines[:2], lines[2].replace("[0.05, 0.6]", "[0.05]")], "line 3.inputs"),
        (lambda lines: [lines[0], "not json", lines[2]], "line 2"),
        (lambda lines: [*lines[:2], lines[2].replace('"t_s": 0.25', '"t_s": true')], "line 3.t_s"),
    ],
)
def test_a_malformed_log_is_refused_naming_the_line_and_field(
    tmp_path: Path, edit: Callable[[list[str]], list[str]], field: str
) -> None:
    path = tmp_path / "uav2.jsonl"
    two_steps(path)
    path.write_text("\n".join(edit(path.read_text().splitlines())) + "\n")
    with pytest.raises(InputError) as err:
        read_flight_log(path)
    assert err.value.file == str(path) and err.value.field == field


def test_a_step_of_the_wrong_shape_is_not_written(tmp_path: Path) -> None:
    log = FlightLogWriter(tmp_path / "l.jsonl", uav_id="u", formulation="thesis", dt_s=0.25, inputs=INPUTS,
                          states=STATES)
    with pytest.raises(ValueError, match="2 states and 1 inputs"):
        log.record(0.0, (19.0, 100.0), (0.1,), feedback_s=0.001, prepare_s=None)
    log.close()
    assert read_flight_log(tmp_path / "l.jsonl").t_s.size == 0
