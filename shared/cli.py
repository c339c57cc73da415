"""The ``doorway`` command: bring a stack up and down, look at its state, run episodes.

Each area of the project may add its own subcommands through a ``register(subparsers)``
function in a module listed in :data:`EXTENSIONS` (layouts, maps, the detector ...).
"""

from __future__ import annotations

import argparse
import base64
import importlib
import importlib.util
import json
import logging
import sys
import time
from datetime import datetime
from pathlib import Path
from typing import Any

from shared import config as cfg
from shared import keys
from shared.config import REPO_ROOT

log = logging.getLogger("doorway")

RUNS_DIR = REPO_ROOT / "runs"
LATEST = RUNS_DIR / "latest"

# A one-shot client queries right after opening; see shared.bus.open_session.
CLIENT_SETTLE_S = 0.1

EXTENSIONS = (
    "sim_bridge.layouts.cli",
    "services.mapping.cli",
    "services.perception.detector.cli",
    "services.recorder.cli",
    "services.runner.cli",
)


# --------------------------------------------------------------------- helpers
def _run_dir(arg: str | None) -> Path | None:
    if arg:
        return Path(arg).resolve()
    return LATEST.resolve() if LATEST.exists() else None


def bus_for(args: argparse.Namespace):
    """The bus settings a CLI command uses: the run folder's config, else the defaults."""
    run = _run_dir(getattr(args, "run", None))
    conf_file = run / "config.yaml" if run and (run / "config.yaml").exists() else cfg.DEFAULT_FILE
    bus = cfg.load(conf_file, sections=cfg.section_classes(["bus"]))["bus"]
    if getattr(args, "router_port", None):
        bus = bus.with_router_port(args.router_port)
    return bus


def _decode_reply(payload: bytes) -> Any:
    """A reply as JSON-able data: JSON as is, a bus message as a summary, else base64."""
    try:
        return json.loads(payload)
    except (UnicodeDecodeError, json.JSONDecodeError):
        pass
    from shared.schema import Rejected, decode

    try:
        msg = decode(payload)
    except Rejected:
        return {"bytes": len(payload), "base64": base64.b64encode(payload[:4096]).decode()}
    return message_summary(msg)


def message_summary(msg: Any) -> dict:
    """A message as JSON: small arrays in full, large ones by shape, dtype and range."""
    import dataclasses

    import numpy as np

    out: dict[str, Any] = {}
    for f in dataclasses.fields(msg):
        v = getattr(msg, f.name)
        if dataclasses.is_dataclass(v):
            out[f.name] = dataclasses.asdict(v)
        elif isinstance(v, np.ndarray):
            if v.size <= 64:
                out[f.name] = v.tolist()
            else:
                finite = v[np.isfinite(v)] if v.dtype.kind == "f" else v
                out[f.name] = {"shape": list(v.shape), "dtype": v.dtype.name,
                               "min": finite.min().item() if finite.size else None,
                               "max": finite.max().item() if finite.size else None}
        else:
            out[f.name] = v
    return out


def query(bus, selector: str, payload: dict | None = None, timeout_s: float = 3.0) -> list[tuple[str, Any]]:
    """``(key, decoded reply)`` for every reply to a Zenoh get on ``selector``."""
    from shared.bus import CONTROL_PRIORITY, open_session

    session = open_session(bus, settle_s=CLIENT_SETTLE_S)
    try:
        body = json.dumps(payload).encode() if payload is not None else None
        out = []
        for reply in session.get(selector, payload=body, timeout=timeout_s, priority=CONTROL_PRIORITY):
            if reply.ok is not None:
                out.append((str(reply.ok.key_expr), _decode_reply(reply.ok.payload.to_bytes())))
            else:
                out.append((selector, {"error": _decode_reply(reply.err.payload.to_bytes())}))
        return out
    finally:
        session.close()


def alive(bus, timeout_s: float = 2.0, settle_s: float = 0.5) -> list[str]:
    """Names of the services whose liveliness token is present.

    A liveliness get right after opening can miss tokens of peers this session has not yet
    linked to; a history subscriber sees them as they arrive, so collect for ``settle_s``.
    """
    import threading

    from shared.bus import open_session

    names: set[str] = set()
    lock = threading.Lock()

    def on_token(sample) -> None:
        with lock:
            name = keys.split(str(sample.key_expr))[2]
            (names.add if str(sample.kind).endswith("PUT") else names.discard)(name)

    session = open_session(bus, settle_s=CLIENT_SETTLE_S)
    try:
        sel = keys.all_alive(bus.robot, bus.prefix)
        sub = session.liveliness().declare_subscriber(sel, on_token, history=True)
        for reply in session.liveliness().get(sel, timeout=timeout_s):
            if reply.ok is not None:
                with lock:
                    names.add(keys.split(str(reply.ok.key_expr))[2])
        time.sleep(settle_s)
        sub.undeclare()
        with lock:
            return sorted(names)
    finally:
        session.close()


def wait_alive(bus, names: list[str], timeout_s: float) -> list[str]:
    """Wait until every named service is alive; returns those still missing at the deadline."""
    import threading

    from shared.bus import open_session

    seen: set[str] = set()
    changed = threading.Event()

    def on_token(sample) -> None:
        name = keys.split(str(sample.key_expr))[2]
        if str(sample.kind).endswith("PUT"):
            seen.add(name)
        else:
            seen.discard(name)
        changed.set()

    session = open_session(bus)
    try:
        sub = session.liveliness().declare_subscriber(
            keys.all_alive(bus.robot, bus.prefix), on_token, history=True)
        deadline = time.monotonic() + timeout_s
        while [n for n in names if n not in seen] and time.monotonic() < deadline:
            changed.wait(0.2)
            changed.clear()
        sub.undeclare()
        return [n for n in names if n not in seen]
    finally:
        session.close()


# -------------------------------------------------------------------- commands
def cmd_up(args: argparse.Namespace) -> int:
    from shared import supervisor

    sets = list(args.set)
    if args.router_port:
        ep = f"tcp/127.0.0.1:{args.router_port}"
        sets += [f"bus.connect=[{ep}]", f"bus.router_listen=[{ep}]"]
    conf = cfg.load(args.config or cfg.DEFAULT_FILE, args.variant, sets)
    robot = conf["bus"].robot
    run = Path(args.run_dir).resolve() if args.run_dir else RUNS_DIR / f"{datetime.now():%Y%m%d-%H%M%S}-{robot}"
    try:  # before anything is written: a live stack's folder and a taken port stay as they are
        supervisor.check_can_start(run, conf["bus"].router_listen)
    except supervisor.StackBusy as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    run.mkdir(parents=True, exist_ok=True)
    (run / "config.yaml").write_text(conf.to_yaml())
    progs = supervisor.select(supervisor.programs(), args.only.split(",") if args.only else None)
    supervisor.render(run, progs, robot)
    supervisor.start(run)
    if not args.run_dir:  # a folder the user named is theirs; runs/latest is for the default ones
        RUNS_DIR.mkdir(exist_ok=True)
        if LATEST.is_symlink() or LATEST.exists():
            LATEST.unlink()
        LATEST.symlink_to(run)
    built = [p.service_name for p in progs if p.built()]
    missing = wait_alive(conf["bus"], built, args.timeout)
    print(f"stack up in {run}")
    for p in progs:
        state = "not built yet" if not p.built() else ("alive" if p.service_name not in missing else "NOT ALIVE")
        print(f"  {p.name:<12} {state}")
    if missing:
        print(f"error: {', '.join(missing)} never came alive; see {run / 'logs'}", file=sys.stderr)
        return 1
    return 0


def cmd_down(args: argparse.Namespace) -> int:
    from shared import supervisor

    run = _run_dir(args.run)
    if run is None or not supervisor.stop(run):
        print("no stack is up" + (f" in {run}" if run else ""))
        return 0
    print(f"stack in {run} stopped")
    return 0


def cmd_status(args: argparse.Namespace) -> int:
    from shared import supervisor

    bus = bus_for(args)
    names = alive(bus, timeout_s=args.timeout)
    report: dict[str, Any] = {"robot": bus.robot, "alive": names, "services": {}}
    for name in names:
        replies = query(bus, keys.service_key(name, "status", bus.robot, bus.prefix), timeout_s=args.timeout)
        report["services"][name] = replies[0][1] if replies else {"error": "no status reply"}
    run = _run_dir(args.run)
    if run is not None and supervisor.is_up(run):
        report["supervisor"] = {p["name"]: {"state": p["statename"], "pid": p["pid"]}
                                for p in supervisor.processes(run)}
    if args.json:
        print(json.dumps(report, indent=1))
        return 0
    print(f"robot {bus.robot}: {len(names)} service(s) alive")
    procs = report.get("supervisor", {})
    for name in sorted(set(names) | set(procs)):
        st = report["services"].get(name, {})
        sup = procs.get(name, {})
        print(f"  {name:<12} {'alive' if name in names else '-':<6} {sup.get('state', ''):<9} "
              f"tick {st.get('last_tick', '-'):<6} rejected {sum(st.get('rejected', {}).values()) if st else '-'}")
    return 0


def cmd_state(args: argparse.Namespace) -> int:
    bus = bus_for(args)
    payload = json.loads(args.payload) if args.payload else None
    replies = query(bus, args.key, payload, timeout_s=args.timeout)
    if not replies:
        print(f"no reply for {args.key}", file=sys.stderr)
        return 1
    for key, value in replies:
        print(json.dumps({"key": key, "value": value}, indent=1))
    return 0


def cmd_config(args: argparse.Namespace) -> int:
    conf = cfg.load(args.config or cfg.DEFAULT_FILE, args.variant, args.set)
    print(conf.to_yaml(), end="")
    return 0


# ------------------------------------------------------------------------ main
def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="doorway", description=__doc__.splitlines()[0])
    parser.add_argument("--log-level", default="WARNING")
    sub = parser.add_subparsers(dest="command", required=True)

    def conf_args(p: argparse.ArgumentParser) -> None:
        p.add_argument("--config", help="YAML configuration (default deploy/config/default.yaml)")
        p.add_argument("--variant", help="named overlay from deploy/config/variants.yaml")
        p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a key")

    def bus_args(p: argparse.ArgumentParser) -> None:
        p.add_argument("--run", help="run folder of the stack (default runs/latest)")
        p.add_argument("--router-port", type=int, help="router port on 127.0.0.1 (overrides the run's)")
        p.add_argument("--timeout", type=float, default=2.0, help="seconds to wait for replies")

    p = sub.add_parser("up", help="start the stack under supervisord")
    conf_args(p)
    p.add_argument("--only", help="comma-separated programs instead of the default stack")
    p.add_argument("--run-dir", help="run folder (default runs/<time>-<robot>)")
    p.add_argument("--router-port", type=int, help="router port on 127.0.0.1")
    p.add_argument("--timeout", type=float, default=30.0, help="seconds to wait for liveliness")
    p.set_defaults(func=cmd_up)

    p = sub.add_parser("down", help="stop the stack")
    p.add_argument("--run", help="run folder (default runs/latest)")
    p.set_defaults(func=cmd_down)

    p = sub.add_parser("status", help="liveliness and each service's status")
    bus_args(p)
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_status)

    p = sub.add_parser("state", help="query any Zenoh key or selector; replies as JSON")
    bus_args(p)
    p.add_argument("key")
    p.add_argument("--payload", help="JSON payload of the query")
    p.set_defaults(func=cmd_state)

    p = sub.add_parser("config", help="print the resolved configuration")
    conf_args(p)
    p.set_defaults(func=cmd_config)

    for mod in EXTENSIONS:
        try:
            found = importlib.util.find_spec(mod) is not None
        except ModuleNotFoundError:
            found = False
        if found:
            importlib.import_module(mod).register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=args.log_level.upper(), format="%(levelname)s %(name)s: %(message)s")
    try:
        return int(args.func(args) or 0)
    except cfg.ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as exc:  # Ctrl-C (or SIGTERM in `run`): one line, no traceback
        print(str(exc) or "interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
