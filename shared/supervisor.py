"""Running a stack under supervisord: render its configuration, start, query, stop.

A run folder holds everything of one stack: ``config.yaml`` (the fully resolved
configuration every process reads), ``supervisord.conf``, the control socket (mode 0700) and
``logs/``. Programs come from ``deploy/stack.yaml``; one whose module has no ``__main__`` yet
runs :mod:`shared.placeholder` instead.
"""

from __future__ import annotations

import importlib.util
import logging
import os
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
    issue: int | None = None
    optional: bool = False
    service: str = ""  # the name its liveliness token and queryables use, if not ``name``

    @property
    def service_name(self) -> str:
        return self.service or self.name

    def built(self) -> bool:
        """Whether the module can run: a plain module, or a package with ``__main__``."""
        try:
            spec = importlib.util.find_spec(self.module)
            if spec is None:
                return False
            if spec.submodule_search_locations is None:
                return True
            return importlib.util.find_spec(f"{self.module}.__main__") is not None
        except ModuleNotFoundError:
            return False


def programs(path: Path = STACK_FILE) -> list[Program]:
    data = yaml.safe_load(Path(path).read_text())
    return [Program(**p) for p in data["programs"]]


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
    """Write ``supervisord.conf`` for ``progs`` into ``run_dir``; returns its path."""
    run_dir = Path(run_dir).resolve()
    (run_dir / "logs").mkdir(parents=True, exist_ok=True)
    head = (DEPLOY_DIR / "supervisord.conf.tmpl").read_text()
    block = (DEPLOY_DIR / "program.conf.tmpl").read_text()
    config = run_dir / "config.yaml"
    parts = [head.format(run_dir=run_dir, repo=REPO_ROOT, robot=robot)]
    for p in progs:
        if p.built():
            command = f"{sys.executable} -m {p.module} --config {config}"
            autorestart, startsecs = "true", 1
        else:
            issue = f" --issue {p.issue}" if p.issue else ""
            command = f"{sys.executable} -m shared.placeholder --name {p.name} --module {p.module}{issue}"
            autorestart, startsecs = "false", 0
        parts.append(block.format(name=p.name, command=command, priority=p.priority,
                                  autorestart=autorestart, startsecs=startsecs, run_dir=run_dir))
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


def stop(run_dir: Path, timeout_s: float = 20.0) -> bool:
    """Stop every program and supervisord itself; True when it was up."""
    run_dir = Path(run_dir).resolve()
    if not is_up(run_dir):
        return False
    pidfile = run_dir / "supervisord.pid"
    pid = int(pidfile.read_text()) if pidfile.exists() else None
    rpc(run_dir).supervisor.shutdown()
    deadline = time.monotonic() + timeout_s
    while pid is not None and time.monotonic() < deadline:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            break
        time.sleep(0.1)
    return True
