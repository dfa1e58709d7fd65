"""The secured bus of docs/operations.md, with the shipped configurations of deploy/zenoh/ on loopback.

Real processes throughout: ``glider router`` with the router template (mTLS, user/password, access control),
``glider sim`` and ``glider serve`` with the client templates, and sessions of this process for the viewer and
the attacker. Certificates are throwaway ones made here. The two-router test joins a vehicles' router and the
service's router through a TCP relay of this process, which the test cuts and restores.
"""
from __future__ import annotations

import asyncio
import dataclasses
import datetime
import ipaddress
import json
import os
import re
import signal
import subprocess
import sys
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import httpx2 as httpx
import pytest
import zenoh
from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import NameOID
from support import free_port, wait_for

from server import bus, schema

pytestmark = pytest.mark.timeout(150)

ROOT = Path(__file__).resolve().parents[2]
DEPLOY = ROOT / "deploy" / "zenoh"
ROLES = ("vehicle", "service", "viewer")
TOKEN = "secured-bus-test-token-0123456789"
LINK = re.compile(r"dashboard: http://127\.0\.0\.1:(\d+)/")


# --- throwaway PKI and accounts ------------------------------------------------------------------------------
def _name(cn: str) -> x509.Name:
    return x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, cn)])


def _write_key(key: ec.EllipticCurvePrivateKey, path: Path) -> None:
    path.write_bytes(key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                                       serialization.NoEncryption()))
    path.chmod(0o600)


def make_pki(tls: Path) -> None:
    """A CA and, signed by it, the router's certificate (for localhost) and one per client role."""
    tls.mkdir(parents=True)
    now = datetime.datetime.now(datetime.UTC)
    valid = {"not_valid_before": now - datetime.timedelta(minutes=5),
             "not_valid_after": now + datetime.timedelta(days=1)}
    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca = (x509.CertificateBuilder().subject_name(_name("glider-test-ca")).issuer_name(_name("glider-test-ca"))
          .public_key(ca_key.public_key()).serial_number(x509.random_serial_number())
          .not_valid_before(valid["not_valid_before"]).not_valid_after(valid["not_valid_after"])
          .add_extension(x509.BasicConstraints(ca=True, path_length=None), critical=True)
          .sign(ca_key, hashes.SHA256()))
    (tls / "ca.pem").write_bytes(ca.public_bytes(serialization.Encoding.PEM))
    san = x509.SubjectAlternativeName([x509.DNSName("localhost"),
                                       x509.IPAddress(ipaddress.ip_address("127.0.0.1"))])
    for cn in ("router", *ROLES):
        key = ec.generate_private_key(ec.SECP256R1())
        _write_key(key, tls / f"{cn}.key")
        cert = (x509.CertificateBuilder().subject_name(_name(cn)).issuer_name(ca.subject)
                .public_key(key.public_key()).serial_number(x509.random_serial_number())
                .not_valid_before(valid["not_valid_before"]).not_valid_after(valid["not_valid_after"])
                .add_extension(san, critical=False).sign(ca_key, hashes.SHA256()))
        (tls / f"{cn}.pem").write_bytes(cert.public_bytes(serialization.Encoding.PEM))


@pytest.fixture(scope="module")
def site(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """An ``/etc/glider`` of this test: certificates, the router's dictionary, one password file per role, and
    the shipped templates with their paths pointing here."""
    etc = tmp_path_factory.mktemp("etc-glider")
    make_pki(etc / "tls")
    passwords = {role: f"{role}-password-{os.urandom(8).hex()}" for role in ROLES}
    (etc / "zenoh-users.txt").write_text("".join(f"{r}:{p}\n" for r, p in passwords.items()))
    for role, password in passwords.items():
        (etc / f"{role}.password").write_text(password + "\n")
        (etc / f"{role}.password").chmod(0o600)
    (etc / "wrong.password").write_text("not-the-password-of-anyone\n")
    for template in DEPLOY.glob("*.json5"):
        (etc / template.name).write_text(template.read_text().replace("/etc/glider/", f"{etc}/"))
    return etc


def client_args(site: Path, role: str, router: str) -> list[str]:
    return ["--zenoh-config", str(site / f"{role}.json5"), "--zenoh-connect", router,
            "--zenoh-user", role, "--zenoh-password-file", str(site / f"{role}.password")]


def client_options(site: Path, role: str, router: str, password: str | None = None) -> bus.ZenohOptions:
    return bus.ZenohOptions(mode="client", connect=(router,), config_file=str(site / f"{role}.json5"),
                            user=role, password_file=str(site / (password or f"{role}.password")))


# --- real processes --------------------------------------------------------------------------------------------
@contextmanager
def glider(*args: str, env: dict[str, str] | None = None) -> Iterator[subprocess.Popen[str]]:
    """``glider ARGS`` in its own process group, stopped with SIGTERM."""
    proc = subprocess.Popen([sys.executable, "-m", "server", "--log-level", "WARNING", *args], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True,
                            env={**os.environ, **(env or {})})
    try:
        yield proc
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.communicate(timeout=15)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.communicate()


def service_url(proc: subprocess.Popen[str], timeout_s: float = 60.0) -> str:
    """The service's base URL, from the dashboard line it prints once uvicorn listens."""
    lines: list[str] = []
    threading.Thread(target=lambda: lines.extend(proc.stdout), daemon=True).start()  # type: ignore[arg-type]
    m = wait_for(lambda: next((m for line in list(lines) if (m := LINK.search(line))), None), timeout_s,
                 "the service's dashboard line")
    return f"http://127.0.0.1:{m.group(1)}"


def glider_row(http: httpx.Client, glider: str) -> dict | None:
    return next((g for g in http.get("/api/gliders").json() if g["glider"] == glider), None)


def put_weights(http: httpx.Client, glider: str, w1: float, w2: float) -> httpx.Response:
    return http.put(f"/api/gliders/{glider}/weights", json={"w1": w1, "w2": w2},
                    headers={"Authorization": f"Bearer {TOKEN}"})


class Listener:
    """A session of this process that keeps the telemetry and events of every glider it may see."""

    def __init__(self, opts: bus.ZenohOptions) -> None:
        self.session = bus.open_session(opts)
        self.telemetry: list[schema.Telemetry] = []
        self.events: list[schema.Event] = []
        self.session.declare_subscriber(schema.ALL_TELEMETRY, lambda s: self.telemetry.append(
            schema.Telemetry.model_validate_json(bus.payload_bytes(s))))
        self.session.declare_subscriber(schema.ALL_EVENTS, lambda s: self.events.append(
            schema.EVENT.validate_json(bus.payload_bytes(s))))

    def close(self) -> None:
        self.session.close()


# --- the shipped configurations ---------------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["router", *ROLES])
def test_every_shipped_config_loads_in_zenoh(name: str) -> None:
    """Zenoh 1.10 refuses unknown keys: a template that loads has no misspelt option."""
    conf = zenoh.Config.from_file(str(DEPLOY / f"{name}.json5"))
    assert json.loads(conf.get_json("scouting/multicast/enabled")) is False
    assert json.loads(conf.get_json("transport/link/tls/enable_mtls")) is True
    assert json.loads(conf.get_json("transport/auth/usrpwd/password")) is None, "no password is shipped"


def test_a_misspelt_key_is_refused_by_zenoh(tmp_path: Path) -> None:
    """The check above means something: the same loader rejects an unknown key."""
    bad = tmp_path / "bad.json5"
    bad.write_text((DEPLOY / "router.json5").read_text().replace("enable_mtls", "enable_mtsl"))
    with pytest.raises(zenoh.ZError):
        zenoh.Config.from_file(str(bad))


# --- one router: mTLS, user/password and access control ------------------------------------------------------
@pytest.fixture(scope="module")
def secured(site: Path) -> Iterator[dict]:
    """The router, one vehicle and the operator service, each with its own account, all over mTLS."""
    port = free_port()
    router = f"tls/localhost:{port}"
    with glider("router", "--zenoh-config", str(site / "router.json5"), "--zenoh-listen",
                f"tls/127.0.0.1:{port}"), \
         glider("sim", "--id", "sec-1", *client_args(site, "vehicle", router)) as vehicle, \
         glider("serve", "--port", "0", *client_args(site, "service", router), env={"GLIDER_TOKEN": TOKEN}) as svc:
        with httpx.Client(base_url=service_url(svc), timeout=10.0) as http:
            wait_for(lambda: (row := glider_row(http, "sec-1")) and not row["stale"], 60.0,
                     "the vehicle's telemetry at the service, through the router")
            yield {"router": router, "http": http, "vehicle": vehicle}


def test_the_service_steers_a_vehicle_through_the_secured_router(secured: dict) -> None:
    http = secured["http"]
    r = put_weights(http, "sec-1", 2.5, 0.4)
    assert r.status_code == 200, r.text
    assert r.json()["changes"]["w1"] == {"old": 1.0, "new": 2.5}
    detail = http.get("/api/gliders/sec-1").json()
    assert detail["config"]["glider"] == "sec-1", "the config queryable answers through the router"
    wait_for(lambda: http.get("/api/gliders/sec-1").json()["telemetry"]["w1"] == 2.5, 10.0, "w1 in force")


def test_a_viewer_reads_but_its_commands_never_reach_the_vehicle(secured: dict, site: Path) -> None:
    viewer = Listener(client_options(site, "viewer", secured["router"]))
    try:
        wait_for(lambda: any(t.glider == "sec-1" for t in viewer.telemetry), 20.0, "telemetry at the viewer")
        before = viewer.telemetry[-1].counters
        forged = schema.WeightsCmd(type="weights", id="viewer-forged", w1=999.0, w2=0.0)
        bus.put_json(viewer.session, schema.cmd_key("sec-1"), forged)
        # The probe: a command of the operator service, put after the viewer's through the same router.
        http = secured["http"]
        assert put_weights(http, "sec-1", 3.0, 0.1).status_code == 200
        probe_ack = wait_for(lambda: next((e for e in viewer.events if isinstance(e, schema.AckEvent)
                                           and e.ok and "w1" in e.changes and e.changes["w1"].new == 3.0), None),
                             10.0, "the service's ack, seen by the viewer")
        after = wait_for(lambda: next((t.counters for t in viewer.telemetry if t.t_s > probe_ack.t_s), None),
                         10.0, "telemetry after the probe was applied")
        assert after.cmds_ok == before.cmds_ok + 1, "the vehicle saw the service's command only"
        assert after.cmds_rejected == before.cmds_rejected
        assert not any(isinstance(e, schema.AckEvent) and e.cmd_id == "viewer-forged" for e in viewer.events)
        assert viewer.telemetry[-1].w1 == 3.0
    finally:
        viewer.close()


def impatient(site: Path, role: str, tmp_path: Path) -> Path:
    """The role's config, but giving up on the router after 3 s: the template waits for ever (a refused login
    retries like a router that is down), which in a test would hang instead of failing."""
    path = tmp_path / f"{role}-impatient.json5"
    path.write_text((site / f"{role}.json5").read_text().replace("client: -1", "client: 3000"))
    return path


def test_a_wrong_password_is_refused(secured: dict, site: Path, tmp_path: Path) -> None:
    conf = impatient(site, "viewer", tmp_path)
    opts = bus.ZenohOptions(mode="client", connect=(secured["router"],), config_file=str(conf), user="viewer",
                            password_file=str(site / "wrong.password"))
    with pytest.raises(zenoh.ZError):
        bus.open_session(opts)
    right = bus.open_session(dataclasses.replace(opts, password_file=str(site / "viewer.password")))
    right.close()  # the same options with the right password log in: the refusal was the password's


def test_a_client_without_a_certificate_is_refused(secured: dict, site: Path, tmp_path: Path) -> None:
    conf = json.loads(zenoh.Config.from_file(str(site / "viewer.json5")).get_json("transport/link/tls"))
    no_cert = tmp_path / "viewer-no-cert.json5"
    tls = {"root_ca_certificate": conf["root_ca_certificate"]}  # trusts the router, brings no certificate
    no_cert.write_text(json.dumps({"mode": "client", "connect": {"timeout_ms": {"client": 3000}},
                                   "transport": {"link": {"protocols": ["tls"], "tls": tls}}}))
    opts = bus.ZenohOptions(mode="client", connect=(secured["router"],), config_file=str(no_cert), user="viewer",
                            password_file=str(site / "viewer.password"))
    with pytest.raises(zenoh.ZError):
        bus.open_session(opts)


def test_a_weak_or_missing_password_file_is_refused_before_connecting(tmp_path: Path) -> None:
    short = tmp_path / "short.password"
    short.write_text("tooshort\n")
    with pytest.raises(ValueError, match="shorter than 16"):
        bus.zenoh_config(bus.ZenohOptions(mode="client", user="viewer", password_file=str(short)))
    with pytest.raises(ValueError, match="cannot read"):
        bus.zenoh_config(bus.ZenohOptions(mode="client", user="viewer", password_file=str(tmp_path / "none")))
    with pytest.raises(ValueError, match="go together"):
        bus.ZenohOptions(user="viewer")


# --- across machines: two routers, the link between them cut and restored ------------------------------------
class Relay:
    """A TCP relay on loopback (the link between two routers), which the test can cut and restore."""

    def __init__(self, target_port: int) -> None:
        self.port, self.target_port = free_port(), target_port
        self._loop = asyncio.new_event_loop()
        self._writers: list[asyncio.StreamWriter] = []
        threading.Thread(target=self._loop.run_forever, daemon=True).start()
        self._server = self._call(self._listen())

    def _call(self, coro):  # type: ignore[no-untyped-def]
        return asyncio.run_coroutine_threadsafe(coro, self._loop).result(10)

    async def _listen(self) -> asyncio.Server:
        return await asyncio.start_server(self._handle, "127.0.0.1", self.port)

    async def _pipe(self, r: asyncio.StreamReader, w: asyncio.StreamWriter) -> None:
        try:
            while data := await r.read(65536):
                w.write(data)
                await w.drain()
        except OSError:
            pass
        finally:
            w.close()

    async def _handle(self, r: asyncio.StreamReader, w: asyncio.StreamWriter) -> None:
        tr, tw = await asyncio.open_connection("127.0.0.1", self.target_port)
        self._writers += [w, tw]
        await asyncio.gather(self._pipe(r, tw), self._pipe(tr, w))

    def cut(self) -> None:
        async def cut() -> None:
            self._server.close()
            for w in self._writers:
                w.transport.abort()
            self._writers.clear()
            await self._server.wait_closed()
        self._call(cut())

    def restore(self) -> None:
        self._server = self._call(self._listen())

    def close(self) -> None:
        self.cut()
        self._loop.call_soon_threadsafe(self._loop.stop)


def test_vehicles_keep_steering_across_a_cut_router_link_and_resume_without_restart() -> None:
    ship_port, shore_port = free_port(), free_port()
    ship = f"tcp/127.0.0.1:{ship_port}"
    relay = Relay(ship_port)
    try:
        with glider("router", "--zenoh-listen", ship), \
             glider("router", "--zenoh-listen", f"tcp/127.0.0.1:{shore_port}",
                    "--zenoh-connect", f"tcp/127.0.0.1:{relay.port}"), \
             glider("sim", "--id", "far-1", "--zenoh-mode", "client", "--zenoh-connect", ship) as vehicle, \
             glider("serve", "--port", "0", "--zenoh-mode", "client", "--zenoh-connect",
                    f"tcp/127.0.0.1:{shore_port}", env={"GLIDER_TOKEN": TOKEN}) as svc:
            aboard = Listener(bus.ZenohOptions(mode="client", connect=(ship,)))  # a look at the ship's side
            try:
                with httpx.Client(base_url=service_url(svc), timeout=10.0) as http:
                    wait_for(lambda: (row := glider_row(http, "far-1")) and not row["stale"], 60.0,
                             "the vehicle at the shore service, through both routers")
                    assert put_weights(http, "far-1", 4.0, 0.3).status_code == 200

                    relay.cut()
                    wait_for(lambda: (row := glider_row(http, "far-1")) is None or row["stale"], 20.0,
                             "the service marks it stale")
                    raised = wait_for(lambda: {a["alarm"] for a in http.get("/api/alarms").json()
                                               if a["glider"] == "far-1"} & {"stale", "lost"}, 20.0,
                                      "a presence alarm for the vehicle behind the cut link")
                    seq_cut = aboard.telemetry[-1].seq
                    wait_for(lambda: aboard.telemetry[-1].seq >= seq_cut + 20, 20.0, "the vehicle steers on")
                    assert all(t.w1 == 4.0 and t.mode == "auto" for t in aboard.telemetry[-20:]), \
                        "on its last settings"
                    assert put_weights(http, "far-1", 5.0, 0.3).status_code in (404, 504), \
                        "no command reaches a vehicle behind a cut link"

                    relay.restore()
                    wait_for(lambda: (row := glider_row(http, "far-1")) and not row["stale"], 30.0,
                             "the vehicle fresh again at the service")
                    wait_for(lambda: not any(a["glider"] == "far-1" for a in http.get("/api/alarms").json()), 20.0,
                             f"the {raised} alarm to clear")
                    detail = http.get("/api/gliders/far-1").json()["telemetry"]
                    assert detail["seq"] > seq_cut + 20 and detail["w1"] == 4.0
                    assert put_weights(http, "far-1", 5.0, 0.3).status_code == 200
                    assert vehicle.poll() is None and svc.poll() is None, "nothing was restarted"
            finally:
                aboard.close()
    finally:
        relay.close()
