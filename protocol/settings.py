"""Layered program settings: flags over ``AMPE_*`` environment variables over a TOML file over defaults.

Every program has one pydantic-settings model (DESIGN.md). This module merges its sources in that
order and turns a bad value into one :class:`~protocol.errors.InputError` naming where the value
came from (``--flag``, ``AMPE_VAR`` or the file), the field and the reason.

Zenoh access beyond this machine: a program's model inherits :class:`ZenohAccessSettings` (next to
``BaseSettings``) and opens its session with :meth:`ZenohAccessSettings.zenoh_session`. Its fields
turn on TLS (``zenoh_tls_root_ca``, ``zenoh_tls_certificate``, ``zenoh_tls_private_key``,
``zenoh_tls_mutual``: use ``tls/host:port`` endpoints) and user/password access (``zenoh_user`` with
``zenoh_password_file`` to connect, ``zenoh_users_file`` of ``user:password`` lines to listen); the
secret files must be private to their owner (mode 0600). In a TOML settings file::

    zenoh = "tls/gs.example:7447"
    zenoh_tls_root_ca = "/etc/ampe/ca.pem"
    zenoh_user = "uav1"
    zenoh_password_file = "/etc/ampe/uav1.zenoh-password"

or as ``AMPE_ZENOH_TLS_ROOT_CA=...`` etc. :mod:`protocol.bus` refuses a clear-text endpoint off this
machine without user/password access.
"""

from __future__ import annotations

import os
import stat
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Literal, Self, TypeVar

from pydantic import BaseModel, Field, ValidationError, field_validator, model_validator

from protocol.bus import ZenohAuthSettings, ZenohSettings, ZenohTlsSettings
from protocol.errors import InputError

SettingsT = TypeVar("SettingsT", bound=BaseModel)


def read_config_file(config: Path | None) -> dict[str, Any]:
    """The key/values of a TOML settings file (empty without one); InputError if unreadable."""
    if config is None:
        return {}
    try:
        return tomllib.loads(config.read_text())
    except OSError as error:
        raise InputError(str(config), "", f"cannot read: {error.strerror or error}") from None
    except tomllib.TOMLDecodeError as error:
        raise InputError(str(config), "", f"not valid TOML: {error}") from None


def source_of(name: str, flags: Mapping[str, Any], config: Path | None, env_prefix: str,
              *, missing: bool = False) -> str:
    """Which source gave field ``name`` its value, as the user would name it in a fix.

    A ``missing`` required field names its flag: that is where the user supplies it.
    """
    if flags.get(name) is not None or missing:
        return "--" + name.replace("_", "-")
    if env_prefix + name.upper() in os.environ:
        return env_prefix + name.upper()
    return str(config) if config is not None else "settings"


def load_layered_settings(model: type[SettingsT], flags: Mapping[str, Any], config: Path | None,
                          *, env_prefix: str) -> SettingsT:
    """Build ``model`` from ``flags`` (``None`` = not given), the environment and ``config``.

    ``model`` reads ``env_prefix`` variables itself (pydantic-settings); file values that such a
    variable also sets are dropped so that the environment beats the file.
    """
    file_values = read_config_file(config)
    env_names = {key[len(env_prefix):].lower() for key in os.environ if key.startswith(env_prefix)}
    merged = {key: value for key, value in file_values.items() if key not in env_names}
    merged.update({key: value for key, value in flags.items() if value is not None})
    try:
        return model(**merged)
    except ValidationError as error:
        first = error.errors()[0]
        name = str(first["loc"][0]) if first["loc"] else ""
        reason = str(first["msg"]).removeprefix("Value error, ")
        where = source_of(name, flags, config, env_prefix, missing=first["type"] == "missing")
        raise InputError(where, name, reason) from None


def _readable_file(path: Path | None) -> Path | None:
    if path is not None and not path.is_file():
        raise ValueError(f"{path} is not a readable file")
    return path


def _private_file(path: Path | None) -> Path | None:
    """A secret file: it exists and only its owner may access it (mode 0600 or stricter)."""
    if _readable_file(path) is not None:
        assert path is not None  # narrowed above
        perms = stat.S_IMODE(path.stat().st_mode)
        if perms & 0o077:
            raise ValueError(f"{path} has mode {perms:04o}: group/other can access the secret; chmod 600 it")
    return path


class ZenohAccessSettings(BaseModel):
    """TLS and user/password fields for zenoh sessions that leave the machine (see the module docstring).

    The certificate/key pair is this side's identity both when it listens (a ``tls/`` endpoint
    needs one) and, with ``zenoh_tls_mutual``, when it connects (a mutual-TLS router asks for it).
    """

    zenoh_tls_root_ca: Path | None = Field(None, description="PEM CA certificate that verifies the other "
                                                             "side of tls/ endpoints")
    zenoh_tls_certificate: Path | None = Field(None, description="this side's PEM certificate (listening, "
                                                                 "or connecting with mutual TLS)")
    zenoh_tls_private_key: Path | None = Field(None, description="the certificate's PEM private key (0600)")
    zenoh_tls_mutual: bool = Field(False, description="mutual TLS: listening, admit only clients with a "
                                                      "certificate signed by zenoh_tls_root_ca; connecting, "
                                                      "present ours")
    zenoh_user: str | None = Field(None, description="zenoh user name presented when connecting")
    zenoh_password_file: Path | None = Field(None, description="file holding zenoh_user's password (0600)")
    zenoh_users_file: Path | None = Field(None, description="listening: accepted user:password lines (0600)")

    @field_validator("zenoh_tls_root_ca", "zenoh_tls_certificate")
    @classmethod
    def _certificate(cls, path: Path | None) -> Path | None:
        return _readable_file(path)

    @field_validator("zenoh_tls_private_key", "zenoh_password_file", "zenoh_users_file")
    @classmethod
    def _secret(cls, path: Path | None) -> Path | None:
        return _private_file(path)

    @model_validator(mode="after")
    def _pairs(self) -> Self:
        if (self.zenoh_user is None) != (self.zenoh_password_file is None):
            raise ValueError("zenoh_user and zenoh_password_file go together")
        if (self.zenoh_tls_certificate is None) != (self.zenoh_tls_private_key is None):
            raise ValueError("zenoh_tls_certificate and zenoh_tls_private_key go together")
        if self.zenoh_tls_mutual and (self.zenoh_tls_root_ca is None or self.zenoh_tls_certificate is None):
            raise ValueError("zenoh_tls_mutual needs zenoh_tls_root_ca and a certificate with its key")
        return self

    def zenoh_session(self, *, mode: Literal["peer", "client", "router"],
                      listen_endpoints: tuple[str, ...] = (), connect_endpoints: tuple[str, ...] = (),
                      connect_timeout_s: float = 10.0) -> ZenohSettings:
        """The :class:`~protocol.bus.ZenohSettings` of a session with these access settings."""
        tls = None
        if self.zenoh_tls_root_ca is not None or self.zenoh_tls_certificate is not None:
            identity = None if self.zenoh_tls_certificate is None else str(self.zenoh_tls_certificate)
            key = None if self.zenoh_tls_private_key is None else str(self.zenoh_tls_private_key)
            mutual = self.zenoh_tls_mutual
            tls = ZenohTlsSettings(
                root_ca_certificate=None if self.zenoh_tls_root_ca is None else str(self.zenoh_tls_root_ca),
                listen_certificate=identity, listen_private_key=key,
                connect_certificate=identity if mutual else None, connect_private_key=key if mutual else None,
                enable_mtls=mutual)
        auth = None
        if self.zenoh_user is not None or self.zenoh_users_file is not None:
            auth = ZenohAuthSettings(
                user=self.zenoh_user, password=self._password(),
                dictionary_file=None if self.zenoh_users_file is None else str(self.zenoh_users_file))
        return ZenohSettings(mode=mode, listen_endpoints=listen_endpoints,
                             connect_endpoints=connect_endpoints, connect_timeout_s=connect_timeout_s,
                             tls=tls, auth=auth)

    def _password(self) -> str | None:
        path = self.zenoh_password_file
        if path is None:
            return None
        try:
            password = path.read_text().strip()
        except OSError as error:
            raise InputError(str(path), "zenoh_password_file", f"cannot read: {error.strerror}") from None
        if not password:
            raise InputError(str(path), "zenoh_password_file", "the file is empty")
        return password
