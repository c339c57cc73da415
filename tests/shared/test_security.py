"""The secure profile's cores: the access-control table and the Zenoh settings it
yields, the certificates ``doorway certs`` makes, and the configuration rules (no
non-loopback endpoint without the profile; the profile only as clients over TLS)."""

from __future__ import annotations

import datetime
import fnmatch
import json
import os
import stat
import subprocess
import sys

import pytest
import yaml
from cryptography import x509
from cryptography.x509.oid import ExtendedKeyUsageOID

from shared import certs, supervisor
from shared import config as cfg
from shared.bus import BusParams, is_loopback, zenoh_config
from shared.security import CLI, GRANTS, READ_QUERIES, access_control, zenoh_settings

BUS = cfg.section_classes(["bus"])
SECURE = cfg.CONFIG_DIR / "secure.yaml"


@pytest.fixture(scope="module")
def certs_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("certs") / "certs"
    certs.make_certs(out, list(GRANTS), ["127.0.0.1", "10.77.0.1", "robot.lan"])
    return out


# ------------------------------------------------------------------ the table
def test_every_service_of_the_stack_and_the_cli_have_an_identity():
    names = {p.service_name for p in supervisor.programs()}
    assert set(GRANTS) == names | {CLI}
    assert [i for i, g in GRANTS.items() if g.control] == [CLI]


def _allowed(acl: dict, identity: str, message: str, key: str, flow: str = "ingress") -> bool:
    """Whether ``acl`` lets ``identity`` send ``message`` on the concrete ``key`` (Zenoh's
    rule: deny by default; allowed where a rule of one of its policies includes the key)."""
    rules = {r["id"]: r for r in acl["rules"]}
    for policy in acl["policies"]:
        if identity not in policy["subjects"]:
            continue
        for rid in policy["rules"]:
            r = rules[rid]
            if message in r["messages"] and flow in r["flows"] and any(
                    _includes(k, key) for k in r["key_exprs"]):
                return True
    return False


def _includes(pattern: str, key: str) -> bool:
    """Key-expression inclusion for concrete keys: ``*`` one chunk, ``**`` any chunks."""
    if pattern == "**":
        return True
    p, k = pattern.split("/"), key.split("/")
    if p[-1] == "**":
        return len(k) >= len(p) - 1 and all(fnmatch.fnmatchcase(a, b) for a, b in zip(k, p[:-1]))
    return len(p) == len(k) and all(b == "*" or a == b for a, b in zip(k, p))


def test_the_access_control_list_grants_each_identity_its_own_keys_only():
    acl = access_control("doorway", "tb3")
    assert acl["enabled"] and acl["default_permission"] == "deny"
    ids = [r["id"] for r in acl["rules"]]
    assert len(ids) == len(set(ids))
    assert {s["id"]: s["cert_common_names"] for s in acl["subjects"]} == {i: [i] for i in GRANTS}
    for policy in acl["policies"]:
        assert set(policy["rules"]) <= set(ids) and set(policy["subjects"]) <= set(GRANTS)
    k = "doorway/tb3/".__add__
    owners = {"nav/cmd_vel": "navigator", "nav/status": "navigator", "scheduler/goal": "scheduler",
              "sim/frame": "sim", "sim/rgbd": "sim", "sim/episode": "sim", "map/occupancy": "mapping",
              "anchors/state": "anchors", "perception/observations": "perception"}
    for topic, owner in owners.items():
        for identity in GRANTS:
            assert _allowed(acl, identity, "put", k(topic)) == (identity == owner), (identity, topic)
            assert _allowed(acl, identity, "declare_subscriber", k(topic))
            assert _allowed(acl, identity, "put", k(topic), flow="egress")  # everyone receives
    for identity, g in GRANTS.items():
        for other in GRANTS:
            if not GRANTS[other].service:
                continue
            own = GRANTS[other].service == g.service
            assert _allowed(acl, identity, "liveliness_token", k(f"{other}/alive")) == own
            assert _allowed(acl, identity, "declare_queryable", k(f"{other}/reset")) == own
            assert _allowed(acl, identity, "reply", k(f"{other}/status")) == own
            assert _allowed(acl, identity, "query", k(f"{other}/status"))
            assert _allowed(acl, identity, "query", k(f"{other}/config"))
            for leaf in ("reset", "configure", "finish", "start", "stop"):
                assert _allowed(acl, identity, "query", k(f"{other}/{leaf}")) == (identity == CLI)
        assert _allowed(acl, identity, "declare_liveliness_subscriber", k("*/alive"))
        assert _allowed(acl, identity, "liveliness_query", k("*/alive"))
        assert _allowed(acl, identity, "query", k("**")) == (identity == CLI)
    assert not _allowed(acl, "sim", "put", "doorway/tb4/sim/frame")  # another robot's stack
    assert not any(q.endswith(("/reset", "/configure", "/finish", "/start", "/stop")) for q in READ_QUERIES)


def test_zenoh_takes_the_settings_of_every_identity(certs_dir):
    import zenoh

    for identity in GRANTS:
        settings = zenoh_settings("doorway", "tb3", certs_dir, identity, as_router=identity == "router")
        assert settings["transport/link/protocols"] == ["tls"]
        assert settings["transport/link/tls/enable_mtls"] is True
        conf = zenoh.Config()
        for path, value in settings.items():
            conf.insert_json5(path, json.dumps(value))  # raises for a key Zenoh does not know
    router = zenoh_settings("doorway", "tb3", certs_dir, "router", as_router=True)
    assert router["transport/link/tls/listen_certificate"] == str(certs_dir / "router.pem")
    assert router["access_control"] == access_control("doorway", "tb3")
    assert "access_control" not in zenoh_settings("doorway", "tb3", certs_dir, "sim", as_router=False)


def test_a_missing_certificate_or_a_key_others_can_read_is_one_line(certs_dir, tmp_path):
    with pytest.raises(ValueError, match="no identity 'rogue'"):
        zenoh_settings("doorway", "tb3", certs_dir, "rogue", as_router=False)
    partial = tmp_path / "partial"
    certs.make_certs(partial, ["sim"], ["127.0.0.1"])
    with pytest.raises(ValueError, match=r"needs .*navigator\.pem .*`doorway certs --out"):
        zenoh_settings("doorway", "tb3", partial, "navigator", as_router=False)
    os.chmod(partial / "sim.key", 0o644)
    with pytest.raises(ValueError, match=r"readable by others \(mode 0644\): `chmod 600"):
        zenoh_settings("doorway", "tb3", partial, "sim", as_router=False)
    # a stack is not started on such a folder: one line naming the first identity it lacks
    from services.runner.episode import EpisodeError, check_identities
    from shared import config as cfg

    secure = cfg.load(cfg.REPO_ROOT / "deploy" / "config" / "secure.yaml",
                      sets=[f"bus.security.certs_dir={partial}"])
    with pytest.raises(EpisodeError, match=r"needs .*router\.pem"):
        check_identities(secure, ["router", "sim"])
    check_identities(secure.with_section("bus", cfg.load(None)["bus"]), ["router"])  # plain: no check


# ------------------------------------------------------------------ certificates
def test_certs_are_one_ca_and_one_identity_each_with_private_keys(certs_dir):
    assert stat.S_IMODE(certs_dir.stat().st_mode) == 0o700
    ca = x509.load_pem_x509_certificate((certs_dir / "ca.pem").read_bytes())
    now = datetime.datetime.now(datetime.timezone.utc)
    for identity in GRANTS:
        assert stat.S_IMODE((certs_dir / f"{identity}.key").stat().st_mode) == 0o600
        cert = x509.load_pem_x509_certificate((certs_dir / f"{identity}.pem").read_bytes())
        assert certs.common_name(cert) == identity
        assert certs.problems(cert, ca, identity, now) == []
        usage = cert.extensions.get_extension_for_class(x509.ExtendedKeyUsage).value
        # only the router's certificate may serve TLS, so no service's passes for the router's
        assert (ExtendedKeyUsageOID.SERVER_AUTH in usage) == (identity == "router")
    router = x509.load_pem_x509_certificate((certs_dir / "router.pem").read_bytes())
    assert certs.san_names(router) == ["127.0.0.1", "10.77.0.1", "robot.lan"]
    assert certs.san_names(x509.load_pem_x509_certificate((certs_dir / "sim.pem").read_bytes())) == []


def test_a_second_run_keeps_everything_and_completes_what_is_missing(tmp_path):
    out = tmp_path / "c"
    first = certs.make_certs(out, ["router", "sim"], ["127.0.0.1"])
    assert first.ca_issued and first.issued == ["router", "sim"]
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    again = certs.make_certs(out, ["router", "sim", "cli"], ["127.0.0.1"])
    assert not again.ca_issued and again.issued == ["cli"] and again.kept == ["router", "sim"]
    assert all((out / n).read_bytes() == b for n, b in before.items())  # nothing replaced
    ca = x509.load_pem_x509_certificate((out / "ca.pem").read_bytes())
    cli = x509.load_pem_x509_certificate((out / "cli.pem").read_bytes())
    cli.verify_directly_issued_by(ca)  # issued by the CA that was there


def test_a_folder_that_cannot_be_completed_without_replacing_a_file_is_one_line(tmp_path):
    out = tmp_path / "c"
    certs.make_certs(out, ["router", "sim"], ["127.0.0.1"])
    with pytest.raises(certs.CertError, match=r"router\.pem cannot stay: it does not name 10\.0\.0\.5"):
        certs.make_certs(out, ["router", "sim"], ["127.0.0.1", "10.0.0.5"])
    other = tmp_path / "other"
    certs.make_certs(other, ["sim"], ["127.0.0.1"])
    (out / "sim.pem").unlink()
    (out / "sim.pem").write_bytes((other / "sim.pem").read_bytes())
    with pytest.raises(certs.CertError, match=r"sim\.pem cannot stay: not issued by this folder's CA"):
        certs.make_certs(out, ["router", "sim"], ["127.0.0.1"])
    (out / "sim.key").unlink()
    with pytest.raises(certs.CertError, match="only half of sim"):
        certs.make_certs(out, ["router", "sim"], ["127.0.0.1"])
    (out / "sim.pem").unlink()
    (out / "ca.key").unlink()
    with pytest.raises(certs.CertError, match="lacks sim but has no ca.key"):
        certs.make_certs(out, ["router", "sim"], ["127.0.0.1"])


def test_doorway_certs_writes_the_folder_and_says_so_in_a_few_lines(tmp_path):
    out = tmp_path / "certs"
    cmd = [sys.executable, "-m", "shared.cli", "certs", "--out", str(out), "--router-address", "10.77.0.1"]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    assert "made a new CA; issued router, sim" in res.stdout and "10.77.0.1" in res.stdout
    assert sorted(p.name for p in out.iterdir()) == sorted(
        ["ca.pem", "ca.key", *(f"{i}.{s}" for i in GRANTS for s in ("pem", "key"))])
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    assert res.returncode == 0 and "issued nothing; kept router" in res.stdout
    res = subprocess.run([*cmd, "--router-address", "10.77.0.2"], capture_output=True, text=True, timeout=60)
    assert res.returncode == 1 and res.stderr.count("\n") == 1 and res.stderr.startswith("error: ")


# ------------------------------------------------------------------ configuration
@pytest.mark.parametrize("endpoint, loopback", [
    ("tcp/127.0.0.1:7447", True), ("tls/127.0.0.9:0", True), ("tcp/[::1]:7447", True),
    ("tcp/localhost:7447", True), ("unixsock-stream//tmp/z.sock", True),
    ("tcp/0.0.0.0:7447", False), ("tcp/[::]:7447", False), ("tcp/10.0.0.2:7447", False),
    ("tls/robot.lan:7447", False), ("tcp/127.0.0.1.evil.org:7447", False),
    ("ws/127.0.0.1:8000", False), ("tcp/127.0.0.1:7447#iface=lo", True),
])
def test_loopback_endpoints(endpoint, loopback):
    assert is_loopback(endpoint) is loopback


@pytest.mark.parametrize("key", ["listen", "connect", "router_listen"])
def test_a_non_loopback_endpoint_without_the_secure_profile_is_refused_at_load(key):
    with pytest.raises(cfg.ConfigError) as err:
        cfg.load(None, sets=[f"bus.{key}=[tcp/0.0.0.0:7447]"], sections=BUS)
    msg = str(err.value)
    assert "\n" not in msg and f"bus.{key}: tcp/0.0.0.0:7447 is not a loopback address" in msg
    assert "authenticates no one" in msg and "deploy/config/secure.yaml" in msg


def test_doorway_refuses_a_listener_on_every_interface_in_one_line(tmp_path):
    res = subprocess.run([sys.executable, "-m", "shared.cli", "config", "--set",
                          "bus.router_listen=[tcp/0.0.0.0:7447]"], capture_output=True, text=True,
                         timeout=60)
    assert res.returncode == 2 and res.stdout == ""
    assert res.stderr.count("\n") == 1 and "is not a loopback address" in res.stderr


def test_the_secure_profile_resolves_its_folder_and_refuses_what_would_bypass_it(certs_dir, monkeypatch):
    monkeypatch.chdir(certs_dir.parent)
    conf = cfg.load(SECURE, sections=BUS)  # certs_dir "certs", relative to this directory
    bus = conf["bus"]
    assert bus.security.enabled and bus.mode == "client"
    assert bus.security.certs_dir == str(certs_dir)  # absolute, as the run folder records it
    assert yaml.safe_load(conf.to_yaml())["bus"]["security"]["certs_dir"] == str(certs_dir)
    assert bus.with_router_port(7500).connect == ["tls/127.0.0.1:7500"]
    wide = cfg.load(SECURE, sets=["bus.router_listen=[tls/0.0.0.0:7500]",
                                  "bus.connect=[tls/10.77.0.1:7500]"], sections=BUS)["bus"]
    assert wide.router_listen == ["tls/0.0.0.0:7500"]  # across hosts: what the profile is for
    for sets, why in [
        (["bus.mode=peer"], "needs bus.mode client, not 'peer': a peer links"),
        (["bus.connect=[tcp/127.0.0.1:7500]"], "bus.connect: tcp/127.0.0.1:7500 is not a tls/"),
        (["bus.router_listen=[tcp/0.0.0.0:7500]"], "bus.router_listen: tcp/0.0.0.0:7500 is not a tls/"),
        (["bus.security.certs_dir=nowhere"], "has no ca.pem: `doorway certs --out"),
        (["bus.security.certs_dir="], "certs_dir is empty"),
    ]:
        with pytest.raises(cfg.ConfigError, match=why):
            cfg.load(SECURE, sets=sets, sections=BUS)
    with pytest.raises(ValueError, match="port 0"):
        zenoh_config(bus)


def test_the_plain_profile_is_the_default_and_unchanged():
    bus = BusParams()
    assert not bus.security.enabled and bus.mode == "peer"
    assert bus.with_router_port(7500).connect == ["tcp/127.0.0.1:7500"]
    conf = zenoh_config(bus.with_router_port(7500))
    assert json.loads(conf.get_json("transport/link/tls/enable_mtls")) in (None, False)
    assert json.loads(conf.get_json("transport/link/protocols")) is None  # tcp, as before
    assert json.loads(conf.get_json("access_control/enabled")) is False
    assert json.loads(conf.get_json("mode")) == "peer"
