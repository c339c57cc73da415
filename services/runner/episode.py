"""Run one episode on a stack: bring it up (or attach), reset every service, step to the end,
collect what the recorder measured, write the run folder, take the stack down.

Nothing here computes a metric or draws a map from scratch: the recorder measures, the
mapping service exports, :mod:`services.runner.report` draws from what was recorded.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import logging
import shutil
import signal
import sys
import threading
import time
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from typing import Any

from services.recorder.metrics import INTERRUPTED_END_REASON
from shared import config as cfg
from shared import keys, supervisor
from shared.bus import CONTROL_PRIORITY, BusParams, open_session, resolve_router_port
from shared.cli import CLIENT_SETTLE_S, RUNS_DIR, wait_alive

log = logging.getLogger(__name__)

# Reset order: the recorder first (it fetches ground truth and must see tick 0), then the
# consumers, the sim last so that nothing of the new episode is published before all listen.
RESET_ORDER = ("recorder", "slam", "perception", "anchors", "mapping", "navigator", "scheduler")
# Services that a reset puts back into a running episode after a restart (docs/architecture.md
# "Restarts"); a restarted sim is resumed instead (_resume_sim).
REJOINABLE = ("recorder", "slam", "perception", "anchors", "mapping", "navigator", "scheduler")


class EpisodeError(RuntimeError):
    """The stack could not run the episode; the message says what to look at."""


class EpisodeInterrupted(KeyboardInterrupt):
    """The episode was interrupted (SIGINT, SIGTERM, SIGHUP); what ran was measured where the
    recorder could still answer, and the stack was stopped as after any episode. A
    KeyboardInterrupt, so that loops over episodes that go on after a failed one stop here."""


@dataclass
class Episode:
    """What one finished episode left behind."""

    out_dir: Path
    metrics: dict
    end_reason: str
    wall_s: float


class Bus:
    """One client session for the runner's queries."""

    def __init__(self, bus: BusParams):
        self.params = bus
        self.session = open_session(bus, settle_s=CLIENT_SETTLE_S)

    def key(self, service: str, leaf: str) -> str:
        return keys.service_key(service, leaf, self.params.robot, self.params.prefix)

    def ask(self, service: str, leaf: str, payload: dict | None = None, timeout_s: float = 30.0) -> Any:
        """Query ``<service>/<leaf>``; JSON replies decoded, bytes returned as they are."""
        body = json.dumps(payload).encode() if payload is not None else None
        replies = list(self.session.get(self.key(service, leaf), payload=body, timeout=timeout_s,
                                        priority=CONTROL_PRIORITY))
        if not replies:
            raise EpisodeError(f"{service} did not answer {leaf} within {timeout_s:g} s")
        r = replies[0]
        if r.ok is None:
            raise EpisodeError(f"{service}/{leaf} failed: {r.err.payload.to_bytes().decode(errors='replace')}")
        raw = r.ok.payload.to_bytes()
        try:
            return json.loads(raw)
        except (UnicodeDecodeError, json.JSONDecodeError):
            return raw

    def close(self) -> None:
        self.session.close()


def start_stack(conf: cfg.Config, run_dir: Path, timeout_s: float = 60.0,
                out_root: Path | None = None) -> cfg.Config:
    """Write the run folder's config, start supervisord, wait for every service; returns the
    configuration the stack runs with: its router on a free port where ``conf`` leaves the
    port to be chosen (:func:`shared.bus.resolve_router_port`), and ``run.out_root``, the only
    folder its services write episodes into or read layouts from: ``out_root`` (an experiment's
    folder), else the configuration's own, else ``run_dir``. Raises :class:`EpisodeError` (one
    line) before anything is written where :func:`check_can_start` refuses, and naming the
    services that never came alive."""
    progs = supervisor.select(supervisor.programs(), None)
    check_identities(conf, [p.service_name for p in progs])
    conf = conf.with_section("bus", resolve_router_port(conf["bus"]))
    root = out_root or conf["run"].out_root or run_dir  # a configured root is kept
    conf = conf.with_section("run", dataclasses.replace(conf["run"], out_root=str(Path(root).resolve())))
    check_can_start(conf, run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "config.yaml").write_text(conf.to_yaml())
    supervisor.render(run_dir, progs, conf["bus"].robot)
    supervisor.start(run_dir)
    names = [p.service_name for p in progs]
    missing = wait_alive(conf["bus"], names, timeout_s)
    if missing:
        supervisor.stop(run_dir)
        raise EpisodeError(f"{', '.join(missing)} never came alive; see {run_dir / 'logs'}")
    return conf


def check_identities(conf: cfg.Config, services: list[str]) -> None:
    """In the secure profile, :class:`EpisodeError` (one line) before anything starts when a
    service's or the CLI's certificate is missing, rather than "never came alive" a minute
    later with the reason in that service's log."""
    sec = conf["bus"].security
    if not sec.enabled:
        return
    from shared.security import CLI, identity_files

    for identity in [*services, CLI]:
        try:
            identity_files(sec.certs_dir, identity)
        except ValueError as exc:
            raise EpisodeError(str(exc)) from exc


def attached_bus(run_dir: Path, out_dir: Path | None = None) -> BusParams:
    """The bus settings of the live stack in ``run_dir`` (its ``config.yaml``); an
    :class:`EpisodeError` (one line) when the folder holds no live stack, or when ``out_dir``
    lies outside the folder that stack writes into (``run.out_root``)."""
    try:
        conf_file = supervisor.live_stack(run_dir)
    except supervisor.NoStack as exc:
        raise EpisodeError(str(exc)) from exc
    conf = cfg.load(conf_file, sections=cfg.section_classes(["bus", "run"]))
    if out_dir is not None:
        try:
            conf["run"].confine(str(out_dir), "--out")
        except ValueError as exc:
            raise EpisodeError(f"{exc}: the stack in {run_dir} writes episodes only there") from exc
    return conf["bus"]


def check_can_start(conf: cfg.Config, run_dir: Path) -> None:
    """:class:`EpisodeError` (one line) when a stack for ``run_dir`` must not start: a program
    of the stack has no runnable module (:func:`shared.supervisor.check_modules`), one runs
    there already, or the router's endpoint is taken (:func:`shared.supervisor.check_can_start`)."""
    try:
        supervisor.check_modules(supervisor.select(supervisor.programs(), None))
        supervisor.check_can_start(run_dir, conf["bus"].router_listen)
    except (supervisor.MissingModule, supervisor.StackBusy) as exc:
        raise EpisodeError(str(exc)) from exc


LAYOUT_DIR = "layout"


def check_layout(family: str, layout_file: str) -> None:
    """:class:`shared.config.ConfigError` (one line; the CLI exits 2) for a layout that cannot
    run, before anything starts: an unknown family, or a layout file that is missing or does
    not load."""
    from sim_bridge.layouts.cli import load_layout_arg
    from sim_bridge.layouts.families import FAMILIES

    if layout_file:
        path = Path(layout_file)
        if not path.is_file():
            raise cfg.ConfigError(f"no layout file {path}")
        try:
            load_layout_arg(path=path.resolve())
        except ValueError as exc:
            raise cfg.ConfigError(f"cannot run layout {path}: {exc}") from exc
    elif family not in FAMILIES:
        raise cfg.ConfigError(f"unknown layout family {family!r}; choose one of {', '.join(FAMILIES)}")


def stage_layout(conf: cfg.Config, out_dir: Path) -> cfg.Config:
    """The configuration with its layout file copied into ``out_dir/layout/`` (a map_server
    YAML together with its image) and ``run.layout_file`` pointing at the copy, so that the run
    folder holds everything the episode was run from. Without a layout file, ``conf`` itself.
    The file is loaded once here, so that a file that cannot be run is an
    :class:`EpisodeError` before any stack starts."""
    import yaml

    from sim_bridge.layouts.cli import load_layout_arg

    run = conf["run"]
    if not run.layout_file:
        return conf
    src = Path(run.layout_file).resolve()
    try:
        load_layout_arg(path=src)
    except ValueError as exc:
        raise EpisodeError(f"cannot run layout {src}: {exc}") from exc
    dest_dir = Path(out_dir).resolve() / LAYOUT_DIR
    dest = dest_dir / src.name
    if dest != src:
        dest_dir.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(src, dest)
        if src.suffix.lower() in (".yaml", ".yml"):
            image = Path(str((yaml.safe_load(src.read_text()) or {}).get("image", "")))
            if str(image) and not image.is_absolute():
                (dest_dir / image).parent.mkdir(parents=True, exist_ok=True)
                shutil.copyfile(src.parent / image, dest_dir / image)
    return conf.with_section("run", dataclasses.replace(run, layout_file=str(dest)))


def episode_id(conf: cfg.Config) -> str:
    run = conf["run"]
    layout = Path(run.layout_file).stem if run.layout_file else f"{run.family}{run.layout_seed}"
    return f"{conf.variant or 'default'}-{layout}-s{run.seed}"


def run_episode(conf: cfg.Config, out_dir: Path, *, attach: Path | None = None, keep_up: bool = False,
                progress: bool = True, wall_timeout_s: float = 3600.0) -> Episode:
    """Run the episode ``conf['run']`` describes and write ``out_dir``; see the module doc."""
    out_dir = Path(out_dir).resolve()
    run_dir = attach if attach is not None else out_dir
    if attach is None:  # before anything is written; and a stack that is not ours stays up
        check_can_start(conf, run_dir)
    else:  # the episode talks to the stack where it listens, whatever conf's bus says
        conf = conf.with_section("bus", attached_bus(attach, out_dir))
    out_dir.mkdir(parents=True, exist_ok=True)
    conf = stage_layout(conf, out_dir)
    t0 = time.monotonic()
    log_start = _log_sizes(run_dir)
    bus = None
    try:
        if attach is None:
            conf = start_stack(conf, run_dir)
        bus = Bus(conf["bus"])
        ep = _drive(bus, conf, out_dir, progress, wall_timeout_s)
    except KeyboardInterrupt:  # a second one skips the metrics; the stack still stops below
        metrics = _finish_interrupted(bus) if bus is not None else None
        raise EpisodeInterrupted(
            "interrupted; " + (f"metrics of the {metrics['sim_time_s']:.0f} s of sim time that "
                               f"ran in {out_dir / 'metrics.json'}" if metrics else
                               "nothing was measured")) from None
    finally:
        with _signals_held():
            if bus is not None:
                bus.close()
            if attach is None and not keep_up:
                supervisor.stop(run_dir)
            _collect_logs(run_dir, out_dir, log_start)
    ep.wall_s = time.monotonic() - t0
    return ep


INTERRUPT_SIGNALS = ("SIGINT", "SIGTERM", "SIGHUP")


@contextlib.contextmanager
def _signals_held():
    """Ignore further interrupts while an interrupted episode stops its stack (every step is
    bounded by a timeout): a second Ctrl-C must not leave processes behind."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    sigs = [getattr(signal, n) for n in INTERRUPT_SIGNALS]
    old = {s: signal.signal(s, signal.SIG_IGN) for s in sigs}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def interrupt_on_signals() -> None:
    """SIGTERM and SIGHUP end an episode as Ctrl-C does (KeyboardInterrupt in the main thread)."""
    for name in INTERRUPT_SIGNALS[1:]:
        signal.signal(getattr(signal, name), signal.default_int_handler)


def _finish_interrupted(bus: Bus) -> dict | None:
    """Stop the sim and have the recorder write the metrics of what ran (end reason
    ``interrupted``, so ``normal_termination`` is false); None when either does not answer."""
    try:
        sim = bus.ask("sim", "stop", {}, timeout_s=3.0)
    except EpisodeError:
        return None
    return _finish_as(bus, INTERRUPTED_END_REASON, sim.get("tick") if isinstance(sim, dict) else None)


def _finish_as(bus: Bus, end_reason: str, final_tick: int | None) -> dict | None:
    """The recorder's metrics of what ran up to ``final_tick``, ended by ``end_reason`` (not a
    normal end); None when it does not answer."""
    try:
        done = bus.ask("recorder", "finish", {"end_reason": end_reason, "final_tick": final_tick,
                                              "wait_s": 1.0}, timeout_s=5.0)
    except EpisodeError:
        return None
    return done.get("metrics") if isinstance(done, dict) else None


def _drive(bus: Bus, conf: cfg.Config, out_dir: Path, progress: bool, wall_timeout_s: float) -> Episode:
    run = conf["run"]
    eid = episode_id(conf)
    (out_dir / "config.yaml").write_text(conf.to_yaml())
    # Every reset carries the episode's configuration: a stack started with another variant's
    # serves this episode with this one's (shared.service.Service._episode_config).
    tree = conf.to_tree()
    request = {"episode": eid, "family": run.family, "layout_seed": run.layout_seed, "seed": run.seed,
               "layout_file": run.layout_file, "start_index": run.start_index,
               "window_s": run.window_s, "lockstep": run.lockstep,
               "lockstep_timeout_s": run.lockstep_timeout_s, "config": tree}
    info = bus.ask("sim", "reset", request, timeout_s=120.0)
    meta = {"variant": conf.variant or "default", "layout": info["layout_name"],
            "family": info["family"], "layout_seed": info["layout_seed"], "seed": run.seed,
            "start_index": info["start_index"]}
    common = {**info, "episode": eid, "out_dir": str(out_dir), "meta": meta, "config": tree}
    for name in RESET_ORDER:
        bus.ask(name, "reset", common)
    instances = {name: _instance(bus, name) for name in ("router", *RESET_ORDER)}
    if conf["recorder"].live.enabled:
        from shared.cli import live_view

        print(f"live view: {live_view(bus.params)}", file=sys.stderr)
    watch = _Liveliness(bus)
    back: set[str] = set()  # services whose token went and came back, not yet seen to
    bus.ask("sim", "start", {})
    t_wall = time.monotonic()
    bar = _progress(run.window_s) if progress else None
    try:
        last_tick = 0
        while True:
            try:
                sim = bus.ask("sim", "status", timeout_s=10.0)
            except EpisodeError:  # gone, or late: _resume_sim tells which
                sim = {"state": "gone"}
            if sim["state"] not in ("running", "ended"):  # gone, or restarted without an episode
                sim = _resume_sim(bus, request, last_tick, run.rejoin_wait_s, out_dir, run.pipeline)
            last_tick = sim["tick"]
            # Back: a token that came back, or one the sim holds for (when the router restarts,
            # the runner's own link goes with everyone's and it may see no token go or come).
            back.update(watch.returned())
            back.update(sim.get("held_for", ()))
            back.discard("sim")  # resumed above, when its status said so
            for name in sorted(back):
                now = _instance(bus, name, timeout_s=1.0)
                if now is None:  # not answering yet: next time round
                    continue
                back.discard(name)
                if now == instances.get(name):
                    log.warning("%s is back at tick %s, the same process: only its link went, "
                                "and it kept its state", name, sim.get("tick"))
                else:
                    _rejoin(bus, name, common, sim)
                    instances[name] = _instance(bus, name)
                if name in run.hold_for:  # the sim held the episode meanwhile
                    bus.ask("sim", "start", {"release": name})
            if bar is not None:
                _advance(bar, sim, bus)
            if sim["state"] == "ended":
                break
            if time.monotonic() - t_wall > wall_timeout_s:
                bus.ask("sim", "stop", {})
                raise EpisodeError(f"episode did not end within {wall_timeout_s:g} s of wall time")
            time.sleep(0.5)
    finally:
        watch.close()
        if bar is not None:
            bar.close()
    end_reason = sim["end_reason"]
    # The sim's own counts, for the recorder to check its log against (metrics "problems").
    counts = {"tick": sim["tick"], "degraded_ticks": sim.get("degraded_ticks")}
    done = bus.ask("recorder", "finish", {"end_reason": end_reason, "final_tick": sim["tick"],
                                          "sim": counts}, timeout_s=60.0)
    if done.get("missing"):
        log.warning("recorder finished without the last ticks of %s", done["missing"])
    _export_map(bus, out_dir)
    from services.runner.report import write_report

    write_report(out_dir, bus.ask("sim", "ground_truth"), title=eid)
    return Episode(out_dir, done["metrics"], end_reason, 0.0)


class _Liveliness:
    """Services whose liveliness token came back after it was gone: restarted processes.
    The Zenoh callback only records; :meth:`returned` is called from the runner's loop."""

    def __init__(self, bus: Bus):
        self._lock = threading.Lock()
        self._gone: set[str] = set()
        self._back: list[str] = []

        def on_token(sample) -> None:
            name = keys.split(str(sample.key_expr))[2]
            with self._lock:
                if str(sample.kind).endswith("DELETE"):
                    self._gone.add(name)
                elif name in self._gone:
                    self._gone.discard(name)
                    self._back.append(name)

        self._sub = bus.session.liveliness().declare_subscriber(
            keys.all_alive(bus.params.robot, bus.params.prefix), on_token)

    def is_gone(self, name: str) -> bool:
        with self._lock:
            return name in self._gone

    def returned(self) -> list[str]:
        with self._lock:
            back, self._back = self._back, []
        return back

    def close(self) -> None:
        self._sub.undeclare()


def _resume_sim(bus: Bus, request: dict, last_tick: int, wait_s: float, out_dir: Path,
                pipeline) -> dict:
    """A killed sim, restarted by supervisord, goes on with the episode: reset with ``resume``
    at the tick after the recorder's last frame (its pose, odometry, collisions, and the
    degraded ticks the recorder counted), then started. Returns its status. Waits at most
    ``wait_s`` for it to come back; otherwise, or if it cannot resume, the recorder writes the
    metrics of what ran and :class:`EpisodeError` says so in one line."""
    from shared.messages import SimFrame
    from shared.schema import decode

    deadline = time.monotonic() + wait_s
    while True:
        try:
            sim = bus.ask("sim", "status", timeout_s=2.0)
            if sim["state"] in ("running", "ended"):  # it only answered late
                return sim
            break
        except EpisodeError:
            if time.monotonic() > deadline:
                done = _finish_as(bus, "sim_died", last_tick)
                raise EpisodeError(
                    f"the sim died at tick {last_tick} and did not come back within {wait_s:g} s "
                    "(run.rejoin_wait_s); see its log" + (
                        f"; metrics of what ran in {out_dir / 'metrics.json'}" if done else "")) from None
            time.sleep(0.5)
    try:
        frame = decode(bus.ask("recorder", "latest", {"topic": "sim/frame"}, timeout_s=10.0), SimFrame)
        live = (bus.ask("recorder", "status", timeout_s=10.0).get("live") or {})
        resume = {"tick": frame.header.tick + 1, "pose_xyyaw": frame.pose_xyyaw.tolist(),
                  "odom_xyyaw": frame.odom_xyyaw.tolist(), "collisions": int(frame.collisions),
                  "degraded_ticks": int(live.get("degraded_ticks", 0)),
                  "goal_states": _recorded_goals(bus, frame.header.tick + 1, pipeline)}
        bus.ask("sim", "reset", {**request, "resume": resume}, timeout_s=120.0)
        started = bus.ask("sim", "start", {})
    except (EpisodeError, ValueError) as exc:
        done = _finish_as(bus, "sim_restarted", last_tick)
        raise EpisodeError(
            f"the sim restarted at tick {last_tick} and could not resume the episode ({exc}); it "
            "ends there" + (f"; metrics of what ran in {out_dir / 'metrics.json'}" if done else "")) from None
    log.warning("sim restarted; resumed the episode at tick %d from the recorder's last frame",
                started["tick"])
    return bus.ask("sim", "status", timeout_s=10.0)


def _recorded_goals(bus: Bus, tick: int, pipeline) -> dict[str, str]:
    """The scheduler's decisions of the ticks before ``tick`` that the sim, resumed at
    ``tick``, waits for (run.pipeline.goal_to_sim_ticks), as the recorder holds them."""
    from shared.messages import SchedulerGoal
    from shared.schema import decode

    out = {}
    for t in range(max(0, tick - pipeline.goal_to_sim_ticks), tick):
        try:
            raw = bus.ask("recorder", "latest", {"topic": "scheduler/goal", "tick": t}, timeout_s=5.0)
            out[str(t)] = decode(raw, SchedulerGoal).state
        except (EpisodeError, ValueError):
            continue  # the sim waits for it, and steps degraded after its timeout
    return out


def _instance(bus: Bus, name: str, timeout_s: float = 5.0) -> str | None:
    """Which process serves ``name`` now (its status's ``instance``), or None when it does not
    answer."""
    try:
        st = bus.ask(name, "status", timeout_s=timeout_s)
    except EpisodeError:
        return None
    return st.get("instance") if isinstance(st, dict) else None


def _rejoin(bus: Bus, name: str, common: dict, sim: dict) -> None:
    """Reset a restarted service into the running episode, its tick horizon at the sim's
    tick (``rejoin_tick``, :meth:`shared.service.Service._reset`)."""
    if name == "router":  # it holds no state; the peers kept their direct links
        log.info("router restarted at tick %s", sim.get("tick"))
        return
    if name not in REJOINABLE:
        log.warning("%s restarted at tick %s: it cannot rejoin the episode (what it held is lost)",
                    name, sim.get("tick"))
        return
    try:  # the recorder and the mapping replay the log first; the sim holds meanwhile
        bus.ask(name, "reset", {**common, "rejoin_tick": sim["tick"]}, timeout_s=120.0)
    except EpisodeError as exc:
        log.warning("%s restarted at tick %s and did not take the reset: %s", name, sim["tick"], exc)
        return
    log.warning("%s restarted; reset into the episode at tick %s", name, sim["tick"])


def _progress(window_s: float):
    from shared.progress import progress

    return progress(round(window_s, 1), "sim s",
                    bar_format="{l_bar}{bar}| {n:.1f}/{total:.0f} sim s {postfix}")


def _advance(bar, sim: dict, bus: Bus) -> None:
    try:
        rec = bus.ask("recorder", "status", timeout_s=5.0)
    except EpisodeError:
        rec = {}
    live = rec.get("live") or {}
    bar.n = round(sim.get("sim_time_s", 0.0), 1)
    bar.set_postfix_str(
        f"coverage {100 * (live.get('coverage_final') or 0.0):.0f}% "
        f"goals {live.get('goals_succeeded', 0)} anchors {live.get('anchors_active_final', 0)} "
        f"rtf {sim.get('real_time_factor') or 0:.2f}")
    bar.refresh()


def _export_map(bus: Bus, out_dir: Path) -> None:
    from shared.grid import GridSpec
    from shared.messages import MapOccupancy
    from shared.schema import decode
    from sim_bridge.layouts.map_import import export_map_yaml

    occ = decode(bus.ask("mapping", "map"), MapOccupancy)
    export_map_yaml(occ.grid, GridSpec.of(occ), out_dir)


def _log_sizes(run_dir: Path) -> dict[str, int]:
    """Bytes in each of the stack's log files now: where this episode's lines begin."""
    logs = Path(run_dir) / "logs"
    return {p.name: p.stat().st_size for p in logs.glob("*") if p.is_file()} if logs.is_dir() else {}


def _collect_logs(run_dir: Path, out_dir: Path, start: dict[str, int]) -> None:
    """Copy what the stack's processes logged during the episode (from ``start``, the sizes
    at its beginning) into ``out_dir/logs``: an attached stack serves many episodes, and each
    episode folder keeps its own lines only."""
    logs = Path(run_dir) / "logs"
    if not logs.is_dir() or Path(run_dir).resolve() == out_dir.resolve():
        return
    dest = out_dir / "logs"
    dest.mkdir(parents=True, exist_ok=True)
    for p in sorted(logs.glob("*")):
        if not p.is_file():
            continue
        with p.open("rb") as f:
            offset = start.get(p.name, 0)
            f.seek(offset if offset <= p.stat().st_size else 0)  # rotated or truncated: all
            (dest / p.name).write_bytes(f.read())


def default_out_dir(conf: cfg.Config, under: Path | None = None) -> Path:
    """``runs/<time>-<episode>``, or that name inside ``under`` (an attached stack's folder)."""
    return (under or RUNS_DIR) / f"{datetime.now():%Y%m%d-%H%M%S}-{episode_id(conf)}"
