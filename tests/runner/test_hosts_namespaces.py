"""Across hosts (README "Deploying across hosts"): the stack split over three Linux network namespaces, each a
"host" with its own interface, joined by veth pairs to a bridge in the router's namespace:

    dwR (router, 10.77.N.1 on the bridge)  <- veth ->  dwS (sim bridge, recorder: 10.77.N.2)
                                           <- veth ->  dwX (slam, perception, anchors, mapping,
                                                           navigator, scheduler, the runner: 10.77.N.3)
                                           <- veth ->  this test's own namespace (10.77.N.9)

(N: the first 10.77.N.0/24 no interface of this host holds, so that two runs side by side do
not share a subnet.)

Every process runs as supervisord would run it, ``python -m <module> --config <run>/config.yaml``,
but started here under ``ip netns exec`` (supervisord runs all its programs in one namespace);
the episode is ``doorway run --attach <run>`` started in dwX. The secure profile links them over
mutual TLS. While the episode runs, this test plays a rogue from its own namespace: no
certificate, another CA's, and the perception's certificate forging the navigator's commands, a
"done" goal, sim frames and control queries; the router must have counted every one of those
as denied. The episode's metrics.json must equal that of the single-host run with the same
seed and configuration (plain profile, supervisord)."""

from __future__ import annotations

import fcntl
import json
import os
import re
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from stack_cli import doorway

from shared import config as cfg
from shared import supervisor

ARGS = ["--family", "compact", "--seed", "3", "--window", "60"]
PORT = 17447  # inside the router's namespace: every run has its own
PLACES = {"router": "R", "sim_bridge": "S", "recorder": "S", "slam": "X", "perception": "X",
          "anchors": "X", "mapping": "X", "navigator": "X", "scheduler": "X"}
HOSTS = {"S": 2, "X": 3}


def _ip(*args: str, ns: str | None = None, check: bool = True) -> subprocess.CompletedProcess:
    cmd = (["ip", "netns", "exec", ns] if ns else []) + ["ip", *args]
    return subprocess.run(cmd, capture_output=True, text=True, check=check, timeout=30)


def _no_namespaces() -> str | None:
    """Why network namespaces cannot be made here, or None."""
    if os.geteuid() != 0:
        return "creating network namespaces and veth pairs needs root"
    if shutil.which("ip") is None:
        return "needs iproute2's `ip`"
    probe = f"dwprobe{os.getpid()}"
    res = subprocess.run(["ip", "netns", "add", probe], capture_output=True, text=True)
    if res.returncode != 0:
        return f"`ip netns add` failed: {res.stderr.strip()}"
    subprocess.run(["ip", "netns", "del", probe], capture_output=True)
    return None


class Hosts:
    """Three namespaces and a bridge on a subnet of their own, made on entry and removed on
    exit (with their veths)."""

    LOCK = Path("/tmp/doorway-explorer-netns.lock")

    def __init__(self) -> None:
        tag = os.getpid() % 10000
        self.ns = {k: f"dw{k}{tag}" for k in ("R", "S", "X")}
        self.host_leg = f"dwh{tag}"
        self.subnet = ""

    @property
    def router_ip(self) -> str:
        return f"{self.subnet}.1"

    def __enter__(self) -> Hosts:
        with self.LOCK.open("w") as lock:  # choosing a subnet and taking it are one step
            fcntl.flock(lock, fcntl.LOCK_EX)
            taken = set(re.findall(r"inet (10\.77\.\d+)\.", _ip("-o", "-4", "addr").stdout))
            self.subnet = next(f"10.77.{n}" for n in range(256) if f"10.77.{n}" not in taken)
            return self._make()

    def _make(self) -> Hosts:
        try:
            for name in self.ns.values():
                subprocess.run(["ip", "netns", "add", name], check=True, capture_output=True)
                _ip("link", "set", "lo", "up", ns=name)
            r = self.ns["R"]
            _ip("link", "add", "br0", "type", "bridge", ns=r)
            _ip("addr", "add", f"{self.router_ip}/24", "dev", "br0", ns=r)
            _ip("link", "set", "br0", "up", ns=r)
            legs = [(self.ns[k], f"{self.subnet}.{n}") for k, n in HOSTS.items()] + [(None, f"{self.subnet}.9")]
            for i, (ns, addr) in enumerate(legs):
                end, peer = (f"dwv{i}", f"dwb{i}") if ns else (self.host_leg, f"{self.host_leg}b")
                _ip("link", "add", end, "type", "veth", "peer", "name", peer)
                _ip("link", "set", peer, "netns", r)
                _ip("link", "set", peer, "master", "br0", "up", ns=r)
                if ns:
                    _ip("link", "set", end, "netns", ns)
                _ip("addr", "add", f"{addr}/24", "dev", end, ns=ns)
                _ip("link", "set", end, "up", ns=ns)
        except BaseException:
            self.__exit__()
            raise
        return self

    def __exit__(self, *exc) -> None:
        _ip("link", "del", self.host_leg, check=False)
        for name in self.ns.values():
            subprocess.run(["ip", "netns", "del", name], capture_output=True)


def _metrics(folder: Path) -> dict:
    return json.loads((folder / "metrics.json").read_text())


class Rogue:
    """Forged messages and queries from this test's namespace while the episode runs: what
    an attacker holding the perception's certificate would send."""

    def __init__(self, bus, episode: str):
        from shared.bus import open_session

        self.session = open_session(bus, identity="perception", settle_s=0.2)
        self.episode = episode
        self.sent = 0
        self.answered = 0
        self.by_kind: dict[str, int] = {}  # "Put doorway/tb3/nav/cmd_vel": how many were sent
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        from shared.messages import CmdVel, Header, SchedulerGoal, SimFrame
        from shared.schema import encode

        k = "doorway/tb3/"
        tick = 0
        while not self._stop.is_set():
            h = Header(robot="tb3", tick=tick, sim_time_s=tick * 0.1, episode=self.episode)
            self.session.put(k + "nav/cmd_vel", encode(CmdVel(header=h, v_mps=0.26, w_rps=1.8)))
            self.session.put(k + "scheduler/goal", encode(SchedulerGoal(
                header=h, state="done", goal_id=99, point_xy=(0.0, 0.0), frontier_id=-1, info=0.0,
                cost=0.0, anchor=0.0, utility=0.0, reference_utility=0.0, reason="done",
                strategy="doorway")))
            self.session.put(k + "sim/frame", encode(SimFrame(
                header=h, pose_xyyaw=np.zeros(3), odom_xyyaw=np.zeros(3), velocity_vw=np.zeros(2),
                scan_m=np.full(360, np.inf, np.float32))))
            self.sent += 3
            for topic in ("nav/cmd_vel", "scheduler/goal", "sim/frame"):
                self._count(f"Put {k}{topic}")
            for key, payload in (("sim/reset", {"episode": "rogue"}), ("sim/stop", {}),
                                 ("recorder/finish", {"end_reason": "done", "wait_s": 100})):
                self.answered += len(list(self.session.get(
                    k + key, payload=json.dumps(payload).encode(), timeout=0.5)))
                self.sent += 1
                self._count(f"Query {k}{key}")
            tick += 1
            time.sleep(0.2)

    def _count(self, kind: str) -> None:
        self.by_kind[kind] = self.by_kind.get(kind, 0) + 1

    def __enter__(self) -> Rogue:
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join(timeout=10)
        self.session.close()


@pytest.mark.slow
@pytest.mark.timeout(1200)
def test_a_stack_split_over_three_namespaces_over_tls_gives_the_single_host_metrics(tmp_path):
    reason = _no_namespaces()
    if reason:
        pytest.skip(reason)
    timings = {}
    t0 = time.monotonic()
    single = tmp_path / "single"
    res = doorway("run", *ARGS, "--out", str(single), "--json", timeout=900)
    assert res.returncode == 0, (res.stdout + res.stderr)[-3000:]
    timings["single_host_s"] = round(time.monotonic() - t0, 1)

    procs: list[subprocess.Popen] = []
    with Hosts() as hosts:
        router_ip = hosts.router_ip
        certs_dir = tmp_path / "certs"
        res = doorway("certs", "--out", str(certs_dir), "--router-address", router_ip, timeout=60)
        assert res.returncode == 0, res.stderr
        run = tmp_path / "run"
        (run / "logs").mkdir(parents=True)
        ep = f"tls/{router_ip}:{PORT}"
        conf = cfg.load(cfg.CONFIG_DIR / "secure.yaml", sets=[
            f"bus.security.certs_dir={certs_dir}", f"bus.connect=[{ep}]", f"bus.router_listen=[{ep}]",
            f"run.out_root={run}"])
        (run / "config.yaml").write_text(conf.to_yaml())
        bus = conf["bus"]
        t1 = time.monotonic()
        try:
            for prog in supervisor.select(supervisor.programs(), None):
                log = (run / "logs" / f"{prog.name}.log").open("w")
                procs.append(subprocess.Popen(
                    ["ip", "netns", "exec", hosts.ns[PLACES[prog.name]], sys.executable, "-m",
                     prog.module, "--config", str(run / "config.yaml")],
                    stdout=log, stderr=subprocess.STDOUT, cwd=cfg.REPO_ROOT,
                    env={**os.environ, "PYTHONUNBUFFERED": "1"}))
            from shared.cli import query, wait_alive

            names = [p.service_name for p in supervisor.select(supervisor.programs(), None)]
            missing = wait_alive(bus, names, timeout_s=180)
            assert not missing, f"never alive: {missing}; see {run / 'logs'}"
            timings["stack_up_s"] = round(time.monotonic() - t1, 1)

            # -- rogue checks before the episode: no session without this CA's certificate
            _no_session_without_a_certificate(bus, tmp_path, router_ip)

            # -- the episode, driven by the runner in dwX, with a rogue forging meanwhile
            out = run / "episode"
            cmd = ["ip", "netns", "exec", hosts.ns["X"], sys.executable, "-m", "shared.cli", "run",
                   *ARGS, "--attach", str(run), "--out", str(out), "--json"]
            t2 = time.monotonic()
            with Rogue(bus, episode="default-compact3-s3") as rogue:
                runner = subprocess.run(cmd, capture_output=True, text=True, timeout=900,
                                        cwd=cfg.REPO_ROOT)
                links = _links(hosts, router_ip)
            timings["episode_s"] = round(time.monotonic() - t2, 1)
            assert runner.returncode == 0, (runner.stdout + runner.stderr)[-3000:]
            replies = query(bus, "doorway/tb3/router/status", timeout_s=5)
            denied = replies[0][1]["security"]["denied"] if replies else {}
        finally:
            for p in procs:
                p.terminate()
            for p in procs:
                try:
                    p.wait(timeout=15)
                except subprocess.TimeoutExpired:
                    p.kill()
            leftovers = supervisor.stack_processes(run)
            supervisor.stop(run)
    timings["total_s"] = round(time.monotonic() - t0, 1)
    print(f"\nnamespace test: {json.dumps(timings)}; rogue sent {rogue.sent}, answered "
          f"{rogue.answered}; router counted {denied.get('total')} denied: "
          f"{json.dumps(denied.get('by_kind'))}; router links {json.dumps(links)}")
    assert not leftovers

    # every service linked to the router only, from its own namespace's address
    assert links["listening_in_router_ns"] == [f"{router_ip}:{PORT}"]
    assert set(links["router_peers"]) >= {f"{hosts.subnet}.2", f"{hosts.subnet}.3"}
    for ns in ("S", "X"):  # clients: no listener, no link but to the router
        assert links[ns] and all(dest == f"{router_ip}:{PORT}" for dest in links[ns]), links
        assert links[f"listening_in_{ns}"] == [], links
    assert rogue.sent > 20 and rogue.answered == 0  # nothing the rogue asked was answered
    # and the router counted every one of them as denied, under the certificate that sent it
    assert denied["by_kind"] == {f"perception {kind}": n for kind, n in rogue.by_kind.items()}
    assert denied["total"] == rogue.sent
    split, alone = _metrics(out), _metrics(single)
    assert split["normal_termination"] and not split["problems"] and split["degraded_ticks"] == 0
    assert split == alone


def _links(hosts: Hosts, router_ip: str) -> dict:
    """The TCP sockets of the split stack as ``ss`` sees them in each namespace: what listens
    in the router's, whose links end there, and where every link of dwS and dwX goes."""
    def ss(ns: str) -> list[list[str]]:  # State Recv-Q Send-Q Local Peer
        res = subprocess.run(["ip", "netns", "exec", ns, "ss", "-Htna"], capture_output=True,
                             text=True, timeout=30, check=True)
        return [line.split() for line in res.stdout.splitlines() if line.strip()]

    rows = {k: ss(ns) for k, ns in hosts.ns.items()}
    out = {"listening_in_router_ns": sorted({r[3] for r in rows["R"] if r[0] == "LISTEN"}),
           "router_peers": sorted({r[4].rsplit(":", 1)[0] for r in rows["R"]
                                   if r[0] == "ESTAB" and r[3] == f"{router_ip}:{PORT}"})}
    for k in ("S", "X"):
        out[k] = sorted({r[4] for r in rows[k] if r[0] == "ESTAB"})
        out[f"listening_in_{k}"] = sorted({r[3] for r in rows[k] if r[0] == "LISTEN"})
    return out


def _no_session_without_a_certificate(bus, tmp_path: Path, router_ip: str) -> None:
    import dataclasses

    import zenoh

    from shared import certs
    from shared.bus import zenoh_config

    forged = tmp_path / "forged"
    certs.make_certs(forged, ["navigator", "cli"], [router_ip])
    wrong_ca = dataclasses.replace(bus, security=dataclasses.replace(bus.security, certs_dir=str(forged)))
    for conf in (zenoh_config(wrong_ca, identity="navigator"), _without_certificate(bus)):
        conf.insert_json5("connect/timeout_ms", "2000")
        with pytest.raises(zenoh.ZError):
            zenoh.open(conf).close()


def _without_certificate(bus):
    """The CLI's configuration, less its certificate: TLS that trusts the CA but presents
    nothing (a client presents its certificate only with enable_mtls)."""
    from shared.bus import zenoh_config

    conf = zenoh_config(bus)
    conf.insert_json5("transport/link/tls/enable_mtls", "false")
    return conf
