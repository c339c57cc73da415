"""The secure profile over real Zenoh on loopback: the router and the echo service
as real processes (``python -m ... --config``) with their own certificates, and test sessions
as other identities. A client without a valid certificate gets no session; a client holding
another service's certificate cannot put the navigator's, the scheduler's or the sim's topics,
cannot declare another's liveliness token or queryable, and cannot send control queries."""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import yaml
import zenoh

from shared import certs
from shared import config as cfg
from shared.bus import open_session, zenoh_config
from shared.security import GRANTS
from shared.supervisor import NoStack

K = "doorway/tb3/"


@pytest.fixture(scope="module")
def secure(tmp_path_factory):
    """A router and an echo service in the secure profile; yields their bus settings."""
    import socket

    root = tmp_path_factory.mktemp("secure")
    certs.make_certs(root / "certs", list(GRANTS), ["127.0.0.1"])
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    ep = f"tls/127.0.0.1:{port}"
    conf = cfg.load(cfg.CONFIG_DIR / "secure.yaml", sets=[
        f"bus.security.certs_dir={root / 'certs'}", f"bus.connect=[{ep}]", f"bus.router_listen=[{ep}]"])
    (root / "config.yaml").write_text(conf.to_yaml())
    procs = []
    for module in ("shared.router", "shared.echo"):
        log = (root / f"{module}.log").open("w")
        procs.append(subprocess.Popen([sys.executable, "-m", module, "--config", str(root / "config.yaml")],
                                      stdout=log, stderr=subprocess.STDOUT))
    bus = conf["bus"]
    cli = open_session(bus, settle_s=0.2)
    try:
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            alive = {str(r.ok.key_expr) for r in cli.liveliness().get(f"{K}*/alive", timeout=1) if r.ok}
            if {f"{K}router/alive", f"{K}echo/alive"} <= alive:
                break
            time.sleep(0.2)
        else:
            pytest.fail("router and echo never came alive: " + (root / "shared.echo.log").read_text()[-2000:])
        yield bus, cli, root
    finally:
        cli.close()
        for p in procs:
            p.terminate()
        for p in procs:
            p.wait(timeout=10)


def _raw_client(port_ep: str, ca: Path, cert: tuple[Path, Path] | None, proto: str = "tls") -> zenoh.Config:
    c = zenoh.Config()
    c.insert_json5("mode", '"client"')
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("connect/endpoints", json.dumps([port_ep.replace("tls/", f"{proto}/")]))
    c.insert_json5("connect/timeout_ms", "2000")
    c.insert_json5("transport/link/tls/root_ca_certificate", json.dumps(str(ca)))
    if cert is not None:
        c.insert_json5("transport/link/tls/enable_mtls", "true")
        c.insert_json5("transport/link/tls/connect_certificate", json.dumps(str(cert[0])))
        c.insert_json5("transport/link/tls/connect_private_key", json.dumps(str(cert[1])))
    return c


def test_a_client_without_a_valid_certificate_gets_no_session(secure, tmp_path):
    bus, _cli, root = secure
    ep, ca = bus.connect[0], root / "certs" / "ca.pem"
    forged = tmp_path / "forged"  # a CA of its own, and a "navigator" certificate from it
    certs.make_certs(forged, ["navigator", "cli"], ["127.0.0.1"])
    attempts = {
        "TLS, no certificate": _raw_client(ep, ca, None),
        "plain TCP": _raw_client(ep, ca, None, proto="tcp"),
        "another CA's navigator": _raw_client(ep, ca, (forged / "navigator.pem", forged / "navigator.key")),
    }
    for what, conf in attempts.items():
        with pytest.raises(zenoh.ZError):
            zenoh.open(conf).close()
            pytest.fail(f"{what}: got a session")
    # the same through the project's own session factory: one line, after connect_wait_s
    import dataclasses

    rogue_bus = dataclasses.replace(bus, security=dataclasses.replace(
        bus.security, certs_dir=str(forged), connect_wait_s=1.0))
    t0 = time.monotonic()
    with pytest.raises(NoStack, match="no router answered at tls/127.0.0.1") as err:
        open_session(rogue_bus)
    assert "\n" not in str(err.value) and time.monotonic() - t0 < 10
    # and the genuine certificate, as a control
    zenoh.open(_raw_client(ep, ca, (root / "certs" / "cli.pem", root / "certs" / "cli.key"))).close()


class Inbox:
    def __init__(self, session, key: str):
        self.got: list[tuple[str, bytes]] = []
        self._lock = threading.Lock()
        self.sub = session.declare_subscriber(key, self._on)

    def _on(self, sample) -> None:
        with self._lock:
            self.got.append((str(sample.key_expr), sample.payload.to_bytes()))

    def payloads(self) -> list[bytes]:
        with self._lock:
            return [p for _, p in self.got]


def router_denials(cli) -> dict:
    st = [json.loads(r.ok.payload.to_bytes()) for r in cli.get(f"{K}router/status", timeout=2) if r.ok][0]
    return st["security"]["denied"]


def test_another_services_certificate_cannot_drive_the_robot(secure):
    bus, cli, _root = secure
    before = router_denials(cli)
    sessions = {i: open_session(bus, identity=i, settle_s=0.2)
                for i in ("sim", "navigator", "scheduler", "perception")}
    try:
        sim, nav, sched, rogue = (sessions[i] for i in ("sim", "navigator", "scheduler", "perception"))
        # the sim listens for commands and goals, a navigator for the sim's topics
        to_sim = Inbox(sim, f"{K}nav/cmd_vel"), Inbox(sim, f"{K}scheduler/goal")
        to_nav = Inbox(nav, f"{K}sim/**")
        time.sleep(0.5)
        forged = {"nav/cmd_vel": b"rogue-cmd", "scheduler/goal": b"rogue-goal", "sim/frame": b"rogue-frame",
                  "sim/episode": b"rogue-episode", "sim/rgbd": b"rogue-rgbd"}
        for topic, payload in forged.items():
            rogue.put(K + topic, payload)
        # the owners' own puts arrive: the rogue's would have, had the router let them through
        nav.put(f"{K}nav/cmd_vel", b"nav-cmd")
        sched.put(f"{K}scheduler/goal", b"sched-goal")
        sim.put(f"{K}sim/frame", b"sim-frame")
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline and not (to_sim[0].payloads() and to_sim[1].payloads()
                                                   and to_nav.payloads()):
            time.sleep(0.05)
        time.sleep(0.5)  # anything the rogue sent first has had ample time to arrive too
        assert to_sim[0].payloads() == [b"nav-cmd"]
        assert to_sim[1].payloads() == [b"sched-goal"]
        assert to_nav.payloads() == [b"sim-frame"]

        def replies(session, key, payload=None):
            body = json.dumps(payload).encode() if payload is not None else None
            return [json.loads(r.ok.payload.to_bytes()) for r in session.get(key, payload=body, timeout=2.0)
                    if r.ok is not None]

        assert replies(cli, f"{K}echo/reset", {"episode": "cli-episode"}) == [{"reset": True}]
        for session in (rogue, sim, nav):  # another service's certificate: control queries denied
            assert replies(session, f"{K}echo/reset", {"episode": "rogue-episode"}) == []
            assert replies(session, f"{K}echo/configure", {}) == []
            assert replies(session, f"{K}**") == []  # a wildcard that covers reset
        assert replies(rogue, f"{K}echo/status")[0]["episode"] == "cli-episode"  # read-only: open
        # nor may it pass for another service: its liveliness token or its queryables
        token = rogue.liveliness().declare_token(f"{K}navigator/alive")
        fake = rogue.declare_queryable(f"{K}echo/status", lambda q: q.reply(q.key_expr, b'{"fake": 1}'))
        time.sleep(0.5)
        alive = {str(r.ok.key_expr) for r in cli.liveliness().get(f"{K}*/alive", timeout=1.0) if r.ok}
        assert f"{K}navigator/alive" not in alive and f"{K}echo/alive" in alive
        assert [r.get("service") for r in replies(cli, f"{K}echo/status")] == ["echo"]
        token.undeclare()
        fake.undeclare()
        # the router counted each of these, once, under the certificate that sent it
        expected = {f"perception Put {K}{t}": 1 for t in forged}
        for who in ("perception", "sim", "navigator"):
            expected |= {f"{who} Query {K}echo/reset": 1, f"{who} Query {K}echo/configure": 1,
                         f"{who} Query {K}**": 1}
        expected |= {f"perception Liveliness Token {K}navigator/alive": 1,
                     f"perception Declare Queryable {K}echo/status": 1}
        after = router_denials(cli)
        grown = {k: n - before["by_kind"].get(k, 0) for k, n in after["by_kind"].items()
                 if n != before["by_kind"].get(k, 0)}
        assert grown == expected
        assert after["total"] - before["total"] == sum(expected.values()) == 16
        assert after["by_identity"]["perception"] - before["by_identity"].get("perception", 0) == 10
    finally:
        for s in sessions.values():
            s.close()


def test_the_router_says_it_enforces_the_profile_and_the_run_config_refers_to_the_keys(secure):
    bus, cli, root = secure
    st = [json.loads(r.ok.payload.to_bytes()) for r in cli.get(f"{K}router/status", timeout=2) if r.ok][0]
    assert st["listen"] == bus.router_listen and st["listen"][0].startswith("tls/")
    assert st["security"]["profile"] == "secure" and set(st["security"]["identities"]) == set(GRANTS)
    written = yaml.safe_load((root / "config.yaml").read_text())["bus"]["security"]
    assert written["certs_dir"] == str(root / "certs")  # a reference, not a copy of any key
    assert "BEGIN" not in (root / "config.yaml").read_text()
    assert zenoh_config(bus, identity="sim")  # each identity's files are found by name


def test_a_service_waits_for_a_late_router_and_still_stops_on_sigterm(secure, tmp_path):
    import signal
    import socket

    _bus, _cli, root = secure
    with socket.socket() as s:  # a port no router listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    conf = yaml.safe_load((root / "config.yaml").read_text())
    conf["bus"]["connect"] = conf["bus"]["router_listen"] = [f"tls/127.0.0.1:{port}"]
    (tmp_path / "config.yaml").write_text(yaml.safe_dump(conf))
    proc = subprocess.Popen([sys.executable, "-m", "shared.echo", "--config", str(tmp_path / "config.yaml")],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    time.sleep(4.0)
    assert proc.poll() is None  # still waiting for its router, not failed
    t0 = time.monotonic()
    proc.send_signal(signal.SIGTERM)
    out, _ = proc.communicate(timeout=10)
    assert proc.returncode == 0 and time.monotonic() - t0 < 3.0, out[-2000:]
    assert "Traceback" not in out and "no router at" in out


def test_a_service_certificate_cannot_pass_for_the_router(secure):
    """Every certificate is the CA's, so clients tell the router by its own: only it has the
    server usage and names the address they dial."""
    import dataclasses
    import socket

    bus, _cli, root = secure
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        ep = f"tls/127.0.0.1:{s.getsockname()[1]}"
    bus = dataclasses.replace(bus, connect=[ep], router_listen=[ep], security=dataclasses.replace(
        bus.security, connect_wait_s=2.0))
    fake = zenoh_config(bus, as_router=True, identity="router")
    fake.insert_json5("transport/link/tls/listen_certificate", json.dumps(str(root / "certs" / "sim.pem")))
    fake.insert_json5("transport/link/tls/listen_private_key", json.dumps(str(root / "certs" / "sim.key")))
    router = zenoh.open(fake)
    try:
        with pytest.raises(NoStack, match="no router answered"):
            open_session(bus, identity="navigator").close()
    finally:
        router.close()
