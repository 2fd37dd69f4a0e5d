"""Zenoh access control really exercised: a TLS router, a mutual-TLS router and a user/password router
on loopback, real sessions that get in and exchange messages, and sessions that are refused.

Certificates are made per test module with the ``openssl`` command line (a CA, a certificate for
``localhost``/127.0.0.1 signed by it, a client certificate, and a second CA nobody trusts).
A refused client cannot open its session (zenoh gives up after ``connect_timeout_s``); a refused
*peer* opens but stays alone, and nothing it publishes reaches the router.
"""

from __future__ import annotations

import shutil
import subprocess
import threading
from dataclasses import dataclass
from pathlib import Path

import pytest
from pydantic_settings import BaseSettings, SettingsConfigDict

from protocol.bus import BusError, ZenohAuthSettings, ZenohBus, ZenohSettings, ZenohTlsSettings
from protocol.errors import InputError
from protocol.settings import ZenohAccessSettings, load_layered_settings

OPENSSL = shutil.which("openssl")
pytestmark = pytest.mark.skipif(OPENSSL is None, reason="needs the openssl command line")

WAIT_S = 10.0
REFUSED_TIMEOUT_S = 1.0  # how long a refused client keeps trying before its session fails


@dataclass(frozen=True)
class Pki:
    """PEM files: ``ca`` signs ``server`` (localhost, 127.0.0.1) and ``client``; ``rogue_ca`` nothing."""

    ca: Path
    server_cert: Path
    server_key: Path
    client_cert: Path
    client_key: Path
    rogue_ca: Path


def _openssl(*args: str, cwd: Path) -> None:
    assert OPENSSL is not None
    proc = subprocess.run([OPENSSL, *args], cwd=cwd, capture_output=True, text=True, timeout=30)
    assert proc.returncode == 0, f"openssl {' '.join(args)}: {proc.stderr}"


def _make_ca(directory: Path, name: str) -> tuple[Path, Path]:
    cert, key = directory / f"{name}.pem", directory / f"{name}.key"
    _openssl("req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes",
             "-keyout", key.name, "-out", cert.name, "-days", "2", "-subj", f"/CN={name}", cwd=directory)
    return cert, key


def _make_leaf(directory: Path, name: str, ca: tuple[Path, Path], extensions: str) -> tuple[Path, Path]:
    cert, key, csr, ext = (directory / f"{name}{suffix}" for suffix in (".pem", ".key", ".csr", ".ext"))
    ext.write_text(extensions)
    _openssl("req", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes",
             "-keyout", key.name, "-out", csr.name, "-subj", f"/CN={name}", cwd=directory)
    _openssl("x509", "-req", "-in", csr.name, "-CA", ca[0].name, "-CAkey", ca[1].name, "-CAcreateserial",
             "-out", cert.name, "-days", "2", "-extfile", ext.name, cwd=directory)
    return cert, key


@pytest.fixture(scope="module")
def pki(tmp_path_factory: pytest.TempPathFactory) -> Pki:
    directory = tmp_path_factory.mktemp("pki")
    ca = _make_ca(directory, "ampe-test-ca")
    rogue_ca, _ = _make_ca(directory, "rogue-ca")
    leaf = "basicConstraints=CA:FALSE\nkeyUsage=digitalSignature\n"
    server = _make_leaf(directory, "localhost", ca,
                        leaf + "extendedKeyUsage=serverAuth\nsubjectAltName=DNS:localhost,IP:127.0.0.1\n")
    client = _make_leaf(directory, "uav1", ca, leaf + "extendedKeyUsage=clientAuth\n")
    return Pki(ca=ca[0], server_cert=server[0], server_key=server[1], client_cert=client[0],
               client_key=client[1], rogue_ca=rogue_ca)


class Inbox:
    """Payloads received on one subscription; a test waits for a given payload."""

    def __init__(self) -> None:
        self.payloads: list[bytes] = []
        self._cond = threading.Condition()

    def __call__(self, _key: str, payload: bytes) -> None:
        with self._cond:
            self.payloads.append(payload)
            self._cond.notify_all()

    def arrived(self, payload: bytes, *, within_s: float) -> bool:
        with self._cond:
            return self._cond.wait_for(lambda: payload in self.payloads, timeout=within_s)

    def wait_for(self, payload: bytes, reason: str) -> None:
        ok = self.arrived(payload, within_s=WAIT_S)
        assert ok, f"timed out waiting for {reason}; got {self.payloads[-5:]}"


def _client(endpoint: str, *, tls: ZenohTlsSettings | None = None,
            auth: ZenohAuthSettings | None = None) -> ZenohSettings:
    return ZenohSettings(mode="client", connect_endpoints=(endpoint,), connect_timeout_s=REFUSED_TIMEOUT_S,
                         tls=tls, auth=auth)


def _assert_exchange(router: ZenohBus, client: ZenohBus, tag: bytes) -> Inbox:
    """Messages flow both ways between ``router`` and ``client``; returns the router's inbox."""
    up, down = Inbox(), Inbox()
    router.subscribe("ampe/secure/up", up)
    client.subscribe("ampe/secure/down", down)
    for direction, sender, inbox in (("up", client, up), ("down", router, down)):
        payload = tag + b"-" + direction.encode()
        # A new subscription needs a moment to reach the other side: repeat until one arrives.
        for _ in range(int(WAIT_S / 0.05)):
            sender.publish(f"ampe/secure/{direction}", payload)
            if inbox.arrived(payload, within_s=0.05):
                break
        inbox.wait_for(payload, f"{tag!r} {direction}")
    return up


def _assert_refused(settings: ZenohSettings) -> None:
    with pytest.raises(BusError, match="Unable to connect"):
        ZenohBus.open(settings).close()


def _assert_intruder_peer_isolated(router: ZenohBus, inbox: Inbox, settings: ZenohSettings,
                                   authorised: ZenohBus) -> None:
    """A peer with ``settings`` opens (peers keep retrying) but never joins: what it publishes is lost."""
    peer = ZenohBus.open(ZenohSettings(mode="peer", connect_endpoints=settings.connect_endpoints,
                                       connect_timeout_s=REFUSED_TIMEOUT_S, tls=settings.tls,
                                       auth=settings.auth))
    try:
        for _ in range(20):
            peer.publish("ampe/secure/up", b"intruder")
        authorised.publish("ampe/secure/up", b"after-intruder")
        inbox.wait_for(b"after-intruder", "the authorised client's message after the intruder's")
        assert list(peer.session.info.routers_zid()) == [] and list(peer.session.info.peers_zid()) == []
    finally:
        peer.close()
    assert b"intruder" not in inbox.payloads


def _tls_router(pki: Pki, endpoint: str, *, mutual: bool = False) -> ZenohBus:
    return ZenohBus.open(ZenohSettings(mode="router", listen_endpoints=(endpoint,), tls=ZenohTlsSettings(
        root_ca_certificate=str(pki.ca), listen_certificate=str(pki.server_cert),
        listen_private_key=str(pki.server_key), enable_mtls=mutual)))


def test_tls_router_admits_only_clients_that_trust_its_ca(pki: Pki, free_tcp_port: int) -> None:
    endpoint = f"tls/localhost:{free_tcp_port}"
    router = _tls_router(pki, endpoint)
    try:
        trusted = ZenohBus.open(_client(endpoint, tls=ZenohTlsSettings(root_ca_certificate=str(pki.ca))))
        try:
            inbox = _assert_exchange(router, trusted, b"tls")
            rogue = _client(endpoint, tls=ZenohTlsSettings(root_ca_certificate=str(pki.rogue_ca)))
            _assert_refused(rogue)
            _assert_refused(_client(endpoint))  # the system's CAs only: the test CA is not among them
            _assert_intruder_peer_isolated(router, inbox, rogue, trusted)
        finally:
            trusted.close()
    finally:
        router.close()


def test_mutual_tls_router_refuses_a_client_without_a_certificate(pki: Pki, free_tcp_port: int) -> None:
    endpoint = f"tls/127.0.0.1:{free_tcp_port}"
    router = _tls_router(pki, endpoint, mutual=True)
    try:
        with_cert = ZenohTlsSettings(root_ca_certificate=str(pki.ca), enable_mtls=True,
                                     connect_certificate=str(pki.client_cert),
                                     connect_private_key=str(pki.client_key))
        client = ZenohBus.open(_client(endpoint, tls=with_cert))
        try:
            inbox = _assert_exchange(router, client, b"mtls")
            no_cert = _client(endpoint, tls=ZenohTlsSettings(root_ca_certificate=str(pki.ca)))
            _assert_refused(no_cert)
            _assert_intruder_peer_isolated(router, inbox, no_cert, client)
            # zenoh would silently not present a certificate given without enable_mtls
            with pytest.raises(BusError, match="enable_mtls"):
                ZenohTlsSettings(root_ca_certificate=str(pki.ca), connect_certificate=str(pki.client_cert),
                                 connect_private_key=str(pki.client_key))
        finally:
            client.close()
    finally:
        router.close()


def test_user_password_router_refuses_wrong_unknown_and_missing_credentials(
        tmp_path: Path, free_tcp_port: int) -> None:
    users = tmp_path / "users"
    users.write_text("uav1:s3cret\nuav2:other\n")
    endpoint = f"tcp/127.0.0.1:{free_tcp_port}"
    router = ZenohBus.open(ZenohSettings(mode="router", listen_endpoints=(endpoint,),
                                         auth=ZenohAuthSettings(dictionary_file=str(users))))
    try:
        client = ZenohBus.open(_client(endpoint, auth=ZenohAuthSettings(user="uav1", password="s3cret")))
        try:
            inbox = _assert_exchange(router, client, b"usrpwd")
            wrong = _client(endpoint, auth=ZenohAuthSettings(user="uav1", password="other"))
            _assert_refused(wrong)
            _assert_refused(_client(endpoint, auth=ZenohAuthSettings(user="intruder", password="s3cret")))
            _assert_refused(_client(endpoint))
            _assert_intruder_peer_isolated(router, inbox, wrong, client)
        finally:
            client.close()
    finally:
        router.close()


@pytest.mark.parametrize("locator", ["tcp/192.0.2.7:7447", "tcp/0.0.0.0:7447", "udp/10.1.2.3:7447",
                                     "tcp/gs.example:7447", "tcp/[2001:db8::1]:7447"])
def test_a_clear_text_endpoint_off_the_machine_needs_user_password(locator: str) -> None:
    with pytest.raises(BusError, match="leaves this machine unprotected"):
        ZenohSettings(mode="client", connect_endpoints=(locator,))
    with pytest.raises(BusError, match="leaves this machine unprotected"):
        ZenohSettings(mode="router", listen_endpoints=(locator,))
    ZenohSettings(mode="client", connect_endpoints=(locator,), auth=ZenohAuthSettings(user="u", password="p"))
    ZenohSettings(mode="client", connect_endpoints=(locator.replace("tcp/", "tls/").replace("udp/", "tls/"),))
    loopback = ("tcp/127.0.0.1:7447", "tcp/[::1]:7447", "tcp/localhost:7447")
    ZenohSettings(mode="client", connect_endpoints=loopback)


class ProgramSettings(ZenohAccessSettings, BaseSettings):
    """A program's settings model with the zenoh access fields, as the companion's would have."""

    model_config = SettingsConfigDict(env_prefix="AMPE_TEST_", extra="forbid", frozen=True)

    zenoh: str


def _secret(path: Path, text: str, mode: int = 0o600) -> Path:
    path.write_text(text)
    path.chmod(mode)
    return path


def test_settings_file_turns_on_tls_and_user_password(pki: Pki, tmp_path: Path, free_tcp_port: int) -> None:
    endpoint = f"tls/localhost:{free_tcp_port}"
    users = _secret(tmp_path / "users", "uav1:s3cret\n")
    password = _secret(tmp_path / "uav1.password", "s3cret\n")
    key = _secret(tmp_path / "server.key", pki.server_key.read_text())
    gs_file, uav_file = tmp_path / "gs.toml", tmp_path / "uav1.toml"
    gs_file.write_text(f'zenoh = "{endpoint}"\nzenoh_tls_root_ca = "{pki.ca}"\n'
                       f'zenoh_tls_certificate = "{pki.server_cert}"\nzenoh_tls_private_key = "{key}"\n'
                       f'zenoh_users_file = "{users}"\n')
    uav_file.write_text(f'zenoh = "{endpoint}"\nzenoh_tls_root_ca = "{pki.ca}"\nzenoh_user = "uav1"\n'
                        f'zenoh_password_file = "{password}"\n')
    gs = load_layered_settings(ProgramSettings, {}, gs_file, env_prefix="AMPE_TEST_")
    uav = load_layered_settings(ProgramSettings, {}, uav_file, env_prefix="AMPE_TEST_")
    uav_session = uav.zenoh_session(mode="client", connect_endpoints=(uav.zenoh,),
                                    connect_timeout_s=REFUSED_TIMEOUT_S)
    assert uav_session.auth is not None and uav_session.auth.password == "s3cret"
    router = ZenohBus.open(gs.zenoh_session(mode="router", listen_endpoints=(gs.zenoh,)))
    try:
        client = ZenohBus.open(uav_session)
        try:
            _assert_exchange(router, client, b"settings")
        finally:
            client.close()
        # The same file without the password: the router's user list refuses the session.
        uav_file.write_text(f'zenoh = "{endpoint}"\nzenoh_tls_root_ca = "{pki.ca}"\n')
        anonymous = load_layered_settings(ProgramSettings, {}, uav_file, env_prefix="AMPE_TEST_")
        _assert_refused(anonymous.zenoh_session(mode="client", connect_endpoints=(endpoint,),
                                                connect_timeout_s=REFUSED_TIMEOUT_S))
    finally:
        router.close()


def test_bad_access_settings_name_the_field(pki: Pki, tmp_path: Path) -> None:
    loose = _secret(tmp_path / "loose.password", "s3cret", mode=0o644)
    file = tmp_path / "uav.toml"
    cases = {
        f'zenoh_user = "uav1"\nzenoh_password_file = "{loose}"\n': ("zenoh_password_file", "mode 0644"),
        'zenoh_user = "uav1"\n': ("", "zenoh_user and zenoh_password_file go together"),
        f'zenoh_tls_root_ca = "{tmp_path / "missing.pem"}"\n': ("zenoh_tls_root_ca", "not a readable file"),
        f'zenoh_tls_certificate = "{pki.client_cert}"\n': ("", "go together"),
    }
    for body, (field, reason) in cases.items():
        file.write_text('zenoh = "tcp/127.0.0.1:7447"\n' + body)
        with pytest.raises(InputError) as caught:
            load_layered_settings(ProgramSettings, {}, file, env_prefix="AMPE_TEST_")
        assert caught.value.field == field and reason in caught.value.reason, (body, str(caught.value))
