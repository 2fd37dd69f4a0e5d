"""The companion's settings carry zenoh access (user/password, TLS) into the session it opens."""

from __future__ import annotations

from pathlib import Path

import pytest

from companion.daemon.settings import load_settings
from protocol.errors import InputError

SCENARIO = Path(__file__).resolve().parents[2] / "scenarios" / "thesis_static.toml"


def _password_file(tmp_path: Path, mode: int) -> Path:
    path = tmp_path / "zenoh.password"
    path.write_text("s3cret\n")
    path.chmod(mode)
    return path


def test_user_and_password_from_the_settings_file_reach_the_session(tmp_path: Path) -> None:
    password = _password_file(tmp_path, 0o600)
    config = tmp_path / "companion.toml"
    config.write_text(f'zenoh_user = "uav1"\nzenoh_password_file = "{password}"\n')
    settings = load_settings({"scenario": SCENARIO, "uav": "uav1", "zenoh": "tcp/10.0.0.2:7447"}, config)
    session = settings.zenoh_session(mode="client", connect_endpoints=(settings.zenoh or "",))
    assert session.auth is not None
    assert (session.auth.user, session.auth.password) == ("uav1", "s3cret")
    assert session.connect_endpoints == ("tcp/10.0.0.2:7447",)


def test_a_password_file_others_can_read_is_refused_naming_the_field(tmp_path: Path) -> None:
    password = _password_file(tmp_path, 0o644)
    with pytest.raises(InputError) as caught:
        load_settings({"scenario": SCENARIO, "uav": "uav1", "zenoh_user": "uav1",
                       "zenoh_password_file": password}, None)
    assert caught.value.field == "zenoh_password_file"
