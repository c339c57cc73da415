"""Running a stack under supervisord: render its configuration, start, query, stop.

A run folder holds everything of one stack: ``config.yaml`` (the fully resolved
configuration every process reads), ``supervisord.conf``, the control socket (mode 0700) and
``logs/``. Programs come from ``deploy/stack.yaml``; one whose module cannot run is an error
before anything starts (:func:`check_modules`), so a renamed module never becomes a process
that exits 0.

Every process of a stack names its run folder on its command line (``-c <run>/supervisord.conf``,
``--config <run>/config.yaml``), so :func:`stack_processes` finds them in ``/proc`` even when
supervisord is gone (killed, or its socket removed) and :func:`stop` ends them all.
"""

from __future__ import annotations

import contextlib
import errno
import importlib.util
import logging
import os
import signal
import socket
import subprocess
import sys
import time
import xmlrpc.client
from dataclasses import dataclass
from pathlib import Path

import yaml
from supervisor.xmlrpc import SupervisorTransport

from shared.config import REPO_ROOT

log = logging.getLogger(__name__)

DEPLOY_DIR = REPO_ROOT / "deploy"
STACK_FILE = DEPLOY_DIR / "stack.yaml"


@dataclass(frozen=True)
class Program:
    name: str
    module: str
    priority: int
    optional: bool = False
    service: str = ""  # the name its liveliness token and queryables use, if not ``name``

    @property
    def service_name(self) -> str:
        return self.service or self.name

    def runnable(self) -> bool:
        """Whether ``python -m <module>`` can run: a plain module, or a package with ``__main__``."""
        try:
            spec = importlib.util.find_spec(self.module)
            if spec is None:
                return False
            if spec.submodule_search_locations is None:
                return True
            return importlib.util.find_spec(f"{self.module}.__main__") is not None
        except ModuleNotFoundError:
            return False


class MissingModule(ValueError):
    """A program of ``deploy/stack.yaml`` names a module that ``python -m`` cannot run."""


def check_modules(progs: list[Program]) -> None:
    """Raise :class:`MissingModule` (one line) naming every program whose module cannot run."""
    missing = [f"{p.name} ({p.module})" for p in progs if not p.runnable()]
    if missing:
        raise MissingModule(f"no runnable module for program(s) {', '.join(missing)} of {STACK_FILE.name}: "
                            "python -m <module> needs a module or a package with __main__")


def programs(path: Path = STACK_FILE) -> list[Program]:
    data = yaml.safe_load(Path(path).read_text())
    return [Program(**p) for p in data["programs"]]


def stack_services(path: Path | None = None) -> list[str]:
    """The names the default stack's services go by on the bus (every program of
    ``deploy/stack.yaml`` but the optional ones), in start order."""
    return [p.service_name for p in select(programs(path or STACK_FILE), None)]


def select(progs: list[Program], only: list[str] | None) -> list[Program]:
    """The default stack, or exactly the named programs (which may include optional ones)."""
    if not only:
        return [p for p in progs if not p.optional]
    names = {p.name for p in progs}
    unknown = [n for n in only if n not in names]
    if unknown:
        raise ValueError(f"unknown program(s) {unknown}; known: {sorted(names)}")
    return [p for p in progs if p.name in only]


def render(run_dir: Path, progs: list[Program], robot: str) -> Path:
    """Write ``supervisord.conf`` for ``progs`` into ``run_dir``; returns its path. Raises
    :class:`MissingModule` before writing anything when a program's module cannot run."""
    check_modules(progs)
    run_dir = Path(run_dir).resolve()
    (run_dir / "logs").mkdir(parents=True, exist_ok=True)
    head = (DEPLOY_DIR / "supervisord.conf.tmpl").read_text()
    block = (DEPLOY_DIR / "program.conf.tmpl").read_text()
    config = run_dir / "config.yaml"
    parts = [head.format(run_dir=run_dir, repo=REPO_ROOT, robot=robot)]
    for p in progs:
        command = f"{sys.executable} -m {p.module} --config {config}"
        parts.append(block.format(name=p.name, command=command, priority=p.priority, run_dir=run_dir))
    conf = run_dir / "supervisord.conf"
    conf.write_text("".join(parts))
    return conf


def rpc(run_dir: Path) -> xmlrpc.client.ServerProxy:
    """An XML-RPC proxy to the run's supervisord over its unix socket."""
    sock = Path(run_dir).resolve() / "supervisor.sock"
    return xmlrpc.client.ServerProxy(
        "http://127.0.0.1", transport=SupervisorTransport(None, None, f"unix://{sock}")
    )


def is_up(run_dir: Path) -> bool:
    try:
        return rpc(run_dir).supervisor.getState()["statename"] == "RUNNING"
    except (OSError, xmlrpc.client.Error):
        return False


def start(run_dir: Path, timeout_s: float = 10.0) -> None:
    """Start supervisord for a rendered run folder and wait until it answers."""
    run_dir = Path(run_dir).resolve()
    if is_up(run_dir):
        raise RuntimeError(f"a stack is already up in {run_dir}")
    conf = run_dir / "supervisord.conf"
    subprocess.run([sys.executable, "-m", "supervisor.supervisord", "-c", str(conf)], check=True,
                   cwd=REPO_ROOT, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if is_up(run_dir):
            return
        time.sleep(0.1)
    raise RuntimeError(f"supervisord did not come up; see {run_dir / 'logs' / 'supervisord.log'}")


def processes(run_dir: Path) -> list[dict]:
    """supervisord's view of every program: name, statename, pid, exitstatus ..."""
    return rpc(run_dir).supervisor.getAllProcessInfo()


def stack_processes(run_dir: Path) -> list[int]:
    """The pids of processes whose command line names this run folder's ``supervisord.conf``
    or ``config.yaml``: supervisord and every program it started, whoever their parent is now.
    The caller's own process is left out."""
    run_dir = Path(run_dir).resolve()
    wanted = {str(run_dir / "supervisord.conf").encode(), str(run_dir / "config.yaml").encode()}
    pids = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        try:
            argv = (entry / "cmdline").read_bytes().split(b"\0")
        except OSError:  # gone meanwhile, or not ours to read
            continue
        if wanted.intersection(argv):
            pids.append(int(entry.name))
    return sorted(pids)


def _kill_all(pids: list[int], timeout_s: float) -> list[int]:
    """SIGTERM ``pids``, SIGKILL what is left after ``timeout_s``; returns the pids signalled."""
    signalled = []
    for sig, wait_s in ((signal.SIGTERM, timeout_s), (signal.SIGKILL, 2.0)):
        for pid in pids:
            try:
                os.kill(pid, sig)
                signalled.append(pid)
            except ProcessLookupError:
                pass
        deadline = time.monotonic() + wait_s
        while pids and time.monotonic() < deadline:
            pids = [p for p in pids if _alive(p)]
            time.sleep(0.05)
        if not pids:
            break
    return sorted(set(signalled))


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie child of the caller counts as gone
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except (OSError, IndexError):
        return False


def busy_endpoints(endpoints: list[str]) -> list[str]:
    """The listen endpoints (``tcp/HOST:PORT`` and the like) some process already holds.

    An endpoint on an address this host does not have (another host's, a namespace's) is not
    checked here: the router reports it when it starts."""
    from shared.bus import split_endpoint

    busy = []
    for ep in endpoints:
        try:
            parts = split_endpoint(ep)
        except ValueError:
            parts = None
        if parts is None:
            continue
        proto, host, port = parts
        kind = socket.SOCK_DGRAM if proto in ("udp", "quic") else socket.SOCK_STREAM
        try:
            infos = socket.getaddrinfo(host, port, type=kind)
        except socket.gaierror:
            continue
        family, _, _, _, addr = infos[0]
        with socket.socket(family, kind) as s:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # TIME_WAIT is not "in use"
            try:
                s.bind(addr)
            except OSError as exc:
                if exc.errno == errno.EADDRINUSE:
                    busy.append(str(ep))
    return busy


class NoStack(RuntimeError):
    """A command named a run folder that holds no live stack (the message is one line)."""


def live_stack(run_dir: Path) -> Path:
    """The ``config.yaml`` of the stack running in ``run_dir``: the bus settings every command
    naming the folder uses. :class:`NoStack` when the folder does not exist, is not a run
    folder, or no process of its stack runs on this host."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise NoStack(f"no run folder {run_dir}")
    conf = run_dir.resolve() / "config.yaml"
    if not conf.is_file():
        raise NoStack(f"{run_dir} is not a run folder (no config.yaml)")
    if not stack_processes(run_dir):
        raise NoStack(f"no stack is running in {run_dir} (`doorway up` starts one)")
    return conf


class StackBusy(RuntimeError):
    """A stack cannot start: its run folder has live processes or its router port is taken."""


def check_can_start(run_dir: Path, router_listen: list[str]) -> None:
    """Raise :class:`StackBusy` (one line) when a stack for ``run_dir`` must not start:
    processes of a stack still run in that folder, or the router's endpoint is in use.
    Called before anything is written or started."""
    run_dir = Path(run_dir).resolve()
    pids = stack_processes(run_dir)
    if pids:
        raise StackBusy(f"a stack is already running in {run_dir} (pids {', '.join(map(str, pids))}); "
                        f"`doorway down --run {run_dir}` ends it")
    busy = busy_endpoints(list(router_listen))
    if busy:
        raise StackBusy(f"router endpoint {', '.join(busy)} is in use by another process; choose "
                        "another port (--router-port, or --set bus.router_listen=[...] bus.connect=[...])")


def stop(run_dir: Path, timeout_s: float = 20.0) -> bool:
    """Stop every program and supervisord itself; True when anything of the stack was running.

    Through supervisord when it answers; then every process still naming the run folder
    (supervisord killed, programs orphaned) is sent SIGTERM, and SIGKILL if it stays."""
    run_dir = Path(run_dir).resolve()
    was_up = is_up(run_dir)
    if was_up:
        pidfile = run_dir / "supervisord.pid"
        try:
            pid = int(pidfile.read_text()) if pidfile.exists() else None
        except ValueError:
            pid = None
        try:
            children = [p["pid"] for p in processes(run_dir) if p.get("pid")]
            rpc(run_dir).supervisor.shutdown()
        except (OSError, xmlrpc.client.Error) as exc:
            log.warning("supervisord in %s did not take the shutdown: %s", run_dir, exc)
            children = []
        # supervisord stops its programs one after the other, about a second each (a service
        # closes its Zenoh session); shutting down, it restarts none, so all are told at once.
        for child in children:
            with contextlib.suppress(ProcessLookupError):
                os.kill(child, signal.SIGTERM)
        deadline = time.monotonic() + timeout_s
        while pid is not None and time.monotonic() < deadline and _alive(pid):
            time.sleep(0.1)
    leftovers = stack_processes(run_dir)
    if leftovers:
        log.warning("ending %d process(es) of the stack in %s that supervisord did not: %s",
                    len(leftovers), run_dir, leftovers)
        _kill_all(leftovers, timeout_s=5.0)
    return was_up or bool(leftovers)
