"""The ``doorway`` command: bring a stack up and down, look at its state, run episodes.

Each area of the project may add its own subcommands through a ``register(subparsers)``
function in a module listed in :data:`EXTENSIONS` (layouts, maps, the detector ...).
"""

from __future__ import annotations

import argparse
import base64
import dataclasses
import importlib
import importlib.util
import json
import logging
import os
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
    "training.detector.cli",
    "services.recorder.cli",
    "services.runner.cli",
    "shared.certs_cli",
)


# --------------------------------------------------------------------- helpers
def _run_dir(arg: str | None) -> Path | None:
    if arg:
        return Path(arg).resolve()
    return LATEST.resolve() if LATEST.exists() else None


def stack_folder(args: argparse.Namespace) -> Path | None:
    """The run folder a command names: ``--run``; without it runs/latest, unless
    ``--router-port`` names the stack (whose folder, if any, is then unknown)."""
    if getattr(args, "router_port", None) and not getattr(args, "run", None):
        return None
    return _run_dir(getattr(args, "run", None))


def bus_for(args: argparse.Namespace):
    """The bus settings of the stack a command names: the ``config.yaml`` of the run folder
    (``--run``, default runs/latest) whose stack is running, with ``--router-port`` (on
    127.0.0.1) overriding its router. Raises :class:`shared.supervisor.NoStack` (one line)
    when no live stack is named."""
    from shared import supervisor

    port = getattr(args, "router_port", None)
    run = stack_folder(args)
    bus_only = cfg.section_classes(["bus"])
    if port:  # a stack named by its port, perhaps not started from a run folder here
        conf_file = run / "config.yaml" if run and (run / "config.yaml").is_file() else None
        return cfg.load(conf_file, sections=bus_only)["bus"].with_router_port(port)
    if run is None:
        raise supervisor.NoStack("no stack named and no runs/latest: pass --run DIR (the run "
                                 "folder of `doorway up` or `doorway run --keep-up`)")
    return cfg.load(supervisor.live_stack(run), sections=bus_only)["bus"]


def port_arg(text: str) -> int:
    """argparse type of a router port: an integer in 1..65535."""
    try:
        port = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"a port must be an integer, got {text!r}") from None
    if not 1 <= port <= 65535:
        raise argparse.ArgumentTypeError(f"a port must be in 1..65535, got {port}")
    return port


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
    from shared.bus import resolve_router_port

    conf = cfg.load(args.config or None, args.variant, [*args.set, *live_sets(args)])
    conf = conf.with_section("bus", resolve_router_port(conf["bus"], args.router_port))
    robot = conf["bus"].robot
    run = Path(args.run_dir).resolve() if args.run_dir else RUNS_DIR / f"{datetime.now():%Y%m%d-%H%M%S}-{robot}"
    # What a query may name (an episode's out_dir, its layout file) lies in the run folder,
    # unless the configuration names another folder.
    root = Path(conf["run"].out_root).resolve() if conf["run"].out_root else run
    conf = conf.with_section("run", dataclasses.replace(conf["run"], out_root=str(root)))
    progs = supervisor.select(supervisor.programs(), args.only.split(",") if args.only else None)
    try:  # before anything is written: a live stack's folder and a taken port stay as they are
        supervisor.check_modules(progs)
        supervisor.check_can_start(run, conf["bus"].router_listen)
    except (supervisor.MissingModule, supervisor.StackBusy) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    run.mkdir(parents=True, exist_ok=True)
    (run / "config.yaml").write_text(conf.to_yaml())
    supervisor.render(run, progs, robot)
    supervisor.start(run)
    if not args.run_dir:  # a folder the user named is theirs; runs/latest is for the default ones
        RUNS_DIR.mkdir(exist_ok=True)
        if LATEST.is_symlink() or LATEST.exists():
            LATEST.unlink()
        LATEST.symlink_to(run)
    missing = wait_alive(conf["bus"], [p.service_name for p in progs], args.timeout)
    print(f"stack up in {run}, router on {', '.join(conf['bus'].router_listen)}")
    for p in progs:
        print(f"  {p.service_name:<12} {'NOT ALIVE' if p.service_name in missing else 'alive'}")
    if missing:
        print(f"error: {', '.join(missing)} never came alive; see {run / 'logs'}", file=sys.stderr)
        return 1
    if args.live:
        print(f"live view: {live_view(conf['bus'])}")
    return 0


def live_sets(args: argparse.Namespace) -> list[str]:
    """``--live``: the recorder serves its Foxglove views over WebSocket (recorder.live)."""
    return ["recorder.live.enabled=true"] if getattr(args, "live", False) else []


def live_view(bus) -> str:
    """Where the recorder's live Foxglove server listens (``ws://...``), or why it does not."""
    replies = query(bus, keys.service_key("recorder", "status", bus.robot, bus.prefix))
    st = replies[0][1] if replies and isinstance(replies[0][1], dict) else {}
    return st.get("live_url") or f"not serving ({st.get('live_error') or 'no recorder status'})"


def cmd_down(args: argparse.Namespace) -> int:
    from shared import supervisor

    run = _run_dir(args.run)
    if run is None:
        print("error: no stack named and no runs/latest: pass --run DIR", file=sys.stderr)
        return 1
    if not run.is_dir():
        print(f"error: no run folder {run}", file=sys.stderr)
        return 1
    if not supervisor.stop(run):
        print(f"error: no stack is running in {run}", file=sys.stderr)
        return 1
    print(f"stack in {run} stopped")
    return 0


def expected_services(run: Path | None) -> list[str]:
    """The services a stack should have alive: the programs its supervisord runs, or
    the default stack's when it does not answer (a stack named by its port)."""
    import xmlrpc.client

    from shared import supervisor

    progs = supervisor.programs()
    try:
        running = {p["name"] for p in supervisor.processes(run)} if run is not None else None
    except (OSError, xmlrpc.client.Error):
        running = None
    chosen = [p for p in progs if p.name in running] if running else supervisor.select(progs, None)
    return [p.service_name for p in chosen]


def cmd_status(args: argparse.Namespace) -> int:
    from shared import supervisor

    bus = bus_for(args)
    run = stack_folder(args)
    names = alive(bus, timeout_s=args.timeout)
    expected = expected_services(run)
    report: dict[str, Any] = {"robot": bus.robot, "router": bus.connect, "alive": names,
                              "missing": [n for n in expected if n not in names], "services": {}}
    for name in names:
        replies = query(bus, keys.service_key(name, "status", bus.robot, bus.prefix), timeout_s=args.timeout)
        report["services"][name] = replies[0][1] if replies else {"error": "no status reply"}
    procs: dict[str, dict] = {}
    if run is not None and supervisor.is_up(run):
        by_program = {p.name: p.service_name for p in supervisor.programs()}
        procs = {by_program.get(p["name"], p["name"]): {"state": p["statename"], "pid": p["pid"]}
                 for p in supervisor.processes(run)}
        report["supervisor"] = procs
    rc = 1 if report["missing"] else 0
    if args.json:
        print(json.dumps(report, indent=1))
        return rc
    print(f"robot {bus.robot} on {', '.join(bus.connect)}: {len(names)} service(s) alive"
          + (f", missing {', '.join(report['missing'])}" if report["missing"] else ""))
    for name in [*expected, *sorted((set(names) | set(procs)) - set(expected))]:
        st = report["services"].get(name, {})
        sup = procs.get(name, {})
        print(f"  {name:<12} {'alive' if name in names else 'MISSING':<8} {sup.get('state', ''):<9} "
              f"tick {st.get('last_tick', '-'):<6} rejected {sum(st.get('rejected', {}).values()) if st else '-'}")
    denied = report["services"].get("router", {}).get("security", {}).get("denied")
    if denied is not None:
        who = ", ".join(f"{i} {n}" for i, n in denied["by_identity"].items())
        print(f"  access control: {denied['total']} denied" + (f" ({who}; --json for what)" if who else ""))
    return rc


def cmd_state(args: argparse.Namespace) -> int:
    bus = bus_for(args)
    try:
        payload = json.loads(args.payload) if args.payload else None
    except json.JSONDecodeError as exc:
        print(f"error: --payload is not JSON: {exc}", file=sys.stderr)
        return 2
    replies = query(bus, args.key, payload, timeout_s=args.timeout)
    if not replies:
        print(f"error: no reply for {args.key} within {args.timeout:g} s (`doorway status` lists "
              "the services; their queryables are <prefix>/<robot>/<service>/<leaf>)",
              file=sys.stderr)
        return 1
    for key, value in replies:  # JSON Lines: one reply per line
        print(json.dumps({"key": key, "value": value}))
    return 0


def cmd_config(args: argparse.Namespace) -> int:
    conf = cfg.load(args.config or None, args.variant, args.set)
    print(conf.to_yaml(), end="")
    return 0


# ------------------------------------------------------------------------ main
class OneLineParser(argparse.ArgumentParser):
    """A usage error is one line (and exit 2), like every other error of the command."""

    def error(self, message: str):
        self.exit(2, f"error: {message} (see `{self.prog} --help`)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(prog="doorway", description=__doc__.splitlines()[0])
    parser.add_argument("--log-level", default="WARNING")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=OneLineParser)

    def conf_args(p: argparse.ArgumentParser) -> None:
        p.add_argument("--config", help="YAML configuration file (default: none, the params' defaults)")
        p.add_argument("--variant", help="named overlay from deploy/config/variants.yaml")
        p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a key")

    def bus_args(p: argparse.ArgumentParser) -> None:
        p.add_argument("--run", help="run folder of the stack (default runs/latest)")
        p.add_argument("--router-port", type=port_arg,
                       help="router port on 127.0.0.1 (overrides the run folder's)")
        p.add_argument("--timeout", type=float, default=2.0, help="seconds to wait for replies")

    p = sub.add_parser("up", help="start the stack under supervisord")
    conf_args(p)
    p.add_argument("--only", help="comma-separated programs instead of the default stack")
    p.add_argument("--run-dir", help="run folder (default runs/<time>-<robot>)")
    p.add_argument("--router-port", type=port_arg,
                   help="router port on 127.0.0.1 (default: a free one, recorded in the run folder)")
    p.add_argument("--timeout", type=float, default=30.0, help="seconds to wait for liveliness")
    p.add_argument("--live", action="store_true", help="serve the Foxglove views live over "
                   "WebSocket on 127.0.0.1 (recorder.live; the URL is printed)")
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
    from shared.supervisor import NoStack

    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=args.log_level.upper(), format="%(levelname)s %(name)s: %(message)s")
    # Libraries' own warnings (Python warnings, OpenCV's log) are for --log-level INFO/DEBUG:
    # a user's terminal gets this project's one-line messages only.
    quiet = logging.getLogger().getEffectiveLevel() > logging.INFO
    logging.captureWarnings(True)
    logging.getLogger("py.warnings").setLevel(logging.ERROR if quiet else logging.NOTSET)
    if quiet and "cv2" in sys.modules:
        sys.modules["cv2"].utils.logging.setLogLevel(sys.modules["cv2"].utils.logging.LOG_LEVEL_ERROR)
    elif quiet:
        os.environ.setdefault("OPENCV_LOG_LEVEL", "ERROR")  # read when cv2 is first imported
    try:
        return int(args.func(args) or 0)
    except cfg.ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except NoStack as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt as exc:  # Ctrl-C (or SIGTERM in `run`): one line, no traceback
        print(str(exc) or "interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
