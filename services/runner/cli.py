"""``doorway run`` (the main job), ``doorway experiment`` (the paired protocol) and
``doorway benchmark`` (every strategy on a suite of layouts, with failure labels)."""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from pathlib import Path

log = logging.getLogger(__name__)

DEMO_WINDOW_S = 300.0
# For --help only (importing the benchmark module takes a second); a test checks them against
# services.experiment.benchmark.SUITES and DEFAULT_VARIANTS.
BENCHMARK_SUITES = "report, tune, smoke"
BENCHMARK_VARIANTS = "nearest,explore_lite,baseline,proposed"


def _conf(args: argparse.Namespace, variant: str | None, extra_sets: list[str]):
    from shared import config as cfg

    return cfg.load(args.config or None, variant, [*args.set, *extra_sets])


def layout_sets(layout: str) -> list[str]:
    """``--set`` items selecting a layout reference: ``house:3`` or a layout file."""
    family, sep, seed = layout.partition(":")
    if sep and seed.isdigit() and not Path(layout).exists():
        return [f"run.family={family}", f"run.layout_seed={seed}", "run.layout_file="]
    return [f"run.layout_file={Path(layout).resolve()}"]


def _run_sets(args: argparse.Namespace) -> list[str]:
    sets = []
    if args.layout:
        sets.append(f"run.layout_file={Path(args.layout).resolve()}")
    if args.family:
        sets.append(f"run.family={args.family}")
    if args.seed is not None:
        sets += [f"run.layout_seed={args.seed}", f"run.seed={args.seed}"]
    if args.episode_seed is not None:
        sets.append(f"run.seed={args.episode_seed}")
    if args.window is not None:
        sets.append(f"run.window_s={args.window}")
    if args.free_run:
        sets.append("run.lockstep=false")
    from shared.cli import live_sets

    return [*sets, *live_sets(args)]


def cmd_run(args: argparse.Namespace) -> int:
    from services.runner.episode import (
        EpisodeError,
        attached_bus,
        check_layout,
        default_out_dir,
        interrupt_on_signals,
        run_episode,
    )

    interrupt_on_signals()  # shared.cli.main reports the interruption in one line
    conf = _conf(args, args.variant, _run_sets(args))
    check_layout(conf["run"].family, conf["run"].layout_file)
    attach = Path(args.attach).resolve() if args.attach else None
    # An attached stack writes episodes only into its own folder (run.out_root).
    out = Path(args.out) if args.out else default_out_dir(conf, under=attach)
    if attach is not None:
        try:  # a folder without a live stack, an --out outside it: one line, nothing written
            attached_bus(attach, out.resolve())
        except EpisodeError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 1
    print(f"episode -> {out}", file=sys.stderr)
    try:
        ep = run_episode(conf, out, attach=attach, keep_up=args.keep_up, progress=not args.json)
    except EpisodeError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    m = ep.metrics
    rc = 0 if m.get("normal_termination") and not m.get("problems") else 1
    if args.json:
        print(json.dumps({"out_dir": str(ep.out_dir), "wall_s": round(ep.wall_s, 1), "metrics": m}))
        return rc
    print(f"{ep.end_reason}: {m['sim_time_s']:.0f} s sim in {ep.wall_s:.0f} s wall; "
          f"coverage {100 * m['coverage_final']:.1f}% of the reachable area, "
          f"{m['goals_succeeded']} goals succeeded, {m['goals_aborted']} aborted, "
          f"{m['collisions']} collisions; anchors {m['anchors_active_final']} active "
          f"(precision {m['anchor_precision_final']}, recall {m['anchor_recall_final']})")
    print(f"wrote {ep.out_dir}: metrics.json, report.png, coverage.png, map.pgm/yaml, episode.mcap, logs/")
    if m.get("problems"):
        print(f"not a clean episode: {'; '.join(m['problems'])}", file=sys.stderr)
    return rc


def beyond_stepping_s(out_dir: Path, episode_wall_s: float) -> float | None:
    """An episode's wall time beyond the sim's stepping (reset, start, finish, the metrics and
    the report): ``episode_wall_s`` less its sim time over its real-time factor, from its
    ``runtime.json``; None when that is missing."""
    try:
        runtime = json.loads((out_dir / "runtime.json").read_text())
        stepping = runtime["services"]["sim"]["sim_time_s"] / runtime["real_time_factor"]
    except (OSError, ValueError, KeyError, TypeError, ZeroDivisionError):
        return None
    return episode_wall_s - stepping


def cmd_experiment(args: argparse.Namespace) -> int:
    from services.experiment import experiment as ex
    from services.runner.episode import (
        EpisodeError,
        check_layout,
        interrupt_on_signals,
        run_episode,
        start_stack,
    )
    from shared import supervisor
    from shared.config import REPO_ROOT

    interrupt_on_signals()
    for name, least in (("pairs", 1), ("runs", 1), ("layouts", 1), ("first_layout", 0),
                        ("first_seed", 0)):
        value = getattr(args, name)
        if value is not None and value < least:
            from shared.config import ConfigError

            raise ConfigError(f"--{name.replace('_', '-')} must be >= {least}, got {value}")
    variants = args.variants.split(",")
    for variant in variants:  # an unknown variant or bad value: one line before anything starts
        _conf(args, variant, [f"run.window_s={args.window}"] if args.window is not None else [])
    if args.layout:
        check_layout("", args.layout)
        layouts = [str(Path(args.layout).resolve())]
    else:
        families = (args.families or args.family or "house").split(",")
        for family in families:
            check_layout(family, "")
        layouts = ex.family_layouts(families, args.layouts, first=args.first_layout)
    n = args.runs if args.runs else args.pairs
    plan = ex.plan_pairs(layouts, n, arms=variants, first_seed=args.first_seed)
    default_name = f"experiment-{'-'.join(variants)}-{layouts[0].split(':')[0] if ':' in layouts[0] else Path(layouts[0]).stem}"
    root = Path(args.out) if args.out else REPO_ROOT / "runs" / default_name
    root.mkdir(parents=True, exist_ok=True)
    print(f"experiment -> {root}: {len(plan)} episodes", file=sys.stderr)
    from shared.progress import progress

    bar = progress(len(plan), "episodes")
    failed = []
    overheads: list[float | None] = []  # each episode's wall time beyond the sim's stepping
    for variant in variants:
        todo = [e for e in plan if e.variant == variant]
        if all(ex.is_finished(ex.episode_dir(root, e.variant, e.layout, e.seed)) for e in todo):
            bar.update(len(todo))
            continue
        stack_dir = root / variant / "stack"
        conf = _conf(args, variant, [f"run.window_s={args.window}"] if args.window else [])
        try:
            start_stack(conf, stack_dir, out_root=root)
        except EpisodeError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 1
        try:
            def one(ep: ex.PlannedEpisode, folder: Path, variant=variant, stack_dir=stack_dir) -> None:
                sets = [*layout_sets(ep.layout), f"run.seed={ep.seed}"]
                if args.window:
                    sets.append(f"run.window_s={args.window}")
                t0 = time.monotonic()
                done = run_episode(_conf(args, variant, sets), folder, attach=stack_dir, progress=False)
                overheads.append(beyond_stepping_s(done.out_dir, time.monotonic() - t0))

            report = ex.run_plan(todo, root, one, progress=lambda i, k, e, outcome: bar.update(1))
            failed += report.failed
        finally:
            supervisor.stop(stack_dir)
    bar.close()
    for ep, err in failed:
        print(f"failed: {ep}: {err}", file=sys.stderr)
    known = [o for o in overheads if o is not None]
    if known:
        later = known[1:] or known
        print(f"time beyond stepping per episode: {known[0]:.1f} s the first, then mean "
              f"{sum(later) / len(later):.1f} s, at most {max(later):.1f} s ({len(known)} episodes)",
              file=sys.stderr)
    window = args.window or _conf(args, None, [])["run"].window_s
    if len(variants) == 2 and not args.runs:
        written = ex.summarise(root, (variants[0], variants[1]), window_s=window)
    else:
        written = ex.summarise_variants(root, variants, baseline=variants[0], window_s=window)
    for path in written.values():
        print(f"wrote {path}")
    table = next((p for k, p in written.items() if k.endswith(".md")), None)
    if table is not None and not args.quiet:
        print(Path(table).read_text())
    unclean = [(e, m["problems"]) for e in plan
               if (m := ex.read_metrics(ex.episode_dir(root, e.variant, e.layout, e.seed)))
               and m.get("problems")]
    for e, problems in unclean:
        print(f"not a clean episode: {e.variant} {e.layout} seed {e.seed}: {'; '.join(problems)}",
              file=sys.stderr)
    return 1 if failed or unclean else 0


def _router_sets(bus, port: int) -> list[str]:
    """``--set`` items putting the router of ``bus`` on loopback ``port``, as
    :meth:`shared.bus.BusParams.with_router_port` does (over TLS in the secure profile)."""
    b = bus.with_router_port(port)
    return [f"bus.router_listen=[{','.join(b.router_listen)}]", f"bus.connect=[{','.join(b.connect)}]"]


# Sections a running service takes from an episode's reset (on_reconfigure); variants that
# differ only in these (and the per-episode run section) share one stack.
RECONFIGURABLE_SECTIONS = ("scheduler", "navigator", "run")


def stack_groups(confs: dict) -> dict[str, str]:
    """Variant -> the first variant of its stack group: variants whose configurations agree
    outside :data:`RECONFIGURABLE_SECTIONS` run on one stack, each episode's reset carrying its
    own configuration (``shared.service.Service._episode_config``)."""
    groups: dict[str, str] = {}
    first_of: dict[str, str] = {}
    for v, conf in confs.items():
        tree = {k: t for k, t in conf.to_tree().items() if k not in RECONFIGURABLE_SECTIONS}
        key = json.dumps(tree, sort_keys=True, default=str)
        groups[v] = first_of.setdefault(key, v)
    return groups


class _Stacks:
    """One stack per stack group (:func:`stack_groups`), started on first use and kept for all
    of its episodes; a stack is dropped after a failed episode (its state is unknown) and
    started afresh for the next."""

    MAX_START_FAILURES = 2
    DIR = "stacks"  # under the benchmark folder

    def __init__(self, root: Path, confs: dict):
        self.root, self.confs = root, confs
        self.group = stack_groups(confs)
        self.up: dict[str, Path] = {}
        self.start_failures: dict[str, int] = {}

    def folder(self, variant: str) -> Path:
        return self.root / self.DIR / self.group[variant]

    def ensure(self, variant: str) -> Path:
        from services.runner.episode import EpisodeError, start_stack
        from shared import supervisor

        g = self.group[variant]
        if g in self.up:
            return self.up[g]
        d = self.folder(variant)
        if self.start_failures.get(g, 0) >= self.MAX_START_FAILURES:
            raise EpisodeError(f"the {g} stack did not start ({self.MAX_START_FAILURES} "
                               f"tries); see {d / 'logs'}")
        if supervisor.stack_processes(d):  # left running in this folder by a failed start
            supervisor.stop(d)
        try:
            start_stack(self.confs[g], d, out_root=self.root)
        except Exception as exc:
            self.start_failures[g] = self.start_failures.get(g, 0) + 1
            raise EpisodeError(f"the {g} stack did not start: {exc}") from exc
        self.up[g] = d
        return d

    def drop(self, variant: str) -> None:
        from shared import supervisor

        d = self.up.pop(self.group[variant], None)
        if d is not None:
            try:
                supervisor.stop(d)
            except Exception:  # noqa: BLE001 - a stack that is gone is stopped
                log.warning("could not stop the stack in %s", d, exc_info=True)

    def stop_all(self) -> None:
        for g in list(self.up):
            self.drop(g)


def _faster_of(args: argparse.Namespace) -> tuple[str, ...]:
    """``--faster-of``'s variants, in order."""
    return tuple(v.strip() for v in args.faster_of.split(",") if v.strip()) if args.faster_of else ()


def _benchmark_summarise(args: argparse.Namespace, bm, notes=()) -> int:
    root = Path(args.out)
    variants = [v.strip() for v in args.variants.split(",")] if args.variants else None
    try:
        written = bm.summarise_benchmark(root, variants=variants, reference=args.reference,
                                         notes=notes, faster=_faster_of(args))
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    for path in written.values():
        print(f"wrote {path}")
    if not args.quiet:
        s = json.loads(written[bm.SUMMARY_JSON].read_text())
        for v, fams in s["tables"].items():
            g = fams[bm.ALL]
            labels = ", ".join(f"{k} {n}" for k, n in g["labels"].items() if n)
            print(f"{v}: {g['ok']}/{g['episodes']} ok ({labels or 'no episodes'})")
    return 0


def cmd_benchmark(args: argparse.Namespace) -> int:
    from services.experiment import benchmark as bm
    from services.experiment import experiment as ex
    from shared import config as cfg
    from shared import supervisor
    from shared.config import REPO_ROOT

    if args.summarise_only:
        if not args.out:
            print("error: --summarise-only needs --out DIR (the benchmark folder)", file=sys.stderr)
            return 2
        if not Path(args.out).is_dir():
            print(f"error: no benchmark folder {args.out}", file=sys.stderr)
            return 2
        return _benchmark_summarise(args, bm)
    try:
        req = bm.resolve_request(
            suite=args.suite, families=args.families, seeds=args.seeds, layouts=args.layout,
            tb3=args.tb3, variants=args.variants, window=args.window,
            episode_seed=args.episode_seed, reference=args.reference,
            known_variants=cfg.variants())
        port = None  # each stack on a free port, recorded in its folder
        if args.port != "auto":
            try:
                port = int(args.port)
            except ValueError:
                raise bm.BenchmarkInputError(
                    f"--port must be an integer or auto, got {args.port!r}") from None
            if not 1024 <= port <= 65535 - len(req.variants) + 1:
                raise bm.BenchmarkInputError(
                    f"--port must be in 1024..{65536 - len(req.variants)} (one port per "
                    f"variant from it), got {port}")
        if args.faster_of:
            bm.check_faster_of(_faster_of(args), req.variants)
    except bm.BenchmarkInputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    for w in req.warnings:
        print(w, file=sys.stderr)
    from services.runner.episode import interrupt_on_signals

    interrupt_on_signals()
    name = req.suite or "custom"
    root = Path(args.out) if args.out else REPO_ROOT / "runs" / f"benchmark-{name}"
    defaults = ["recorder.profile=full"] if args.keep_rgbd else []  # full: sim/rgbd raw too
    config = args.config or None

    user_bus = cfg.load(config, None, args.set, sections=cfg.section_classes(["bus"]))["bus"]

    def stack_sets(i: int) -> list[str]:
        # defaults < the user's --set < what the benchmark fixes (the window)
        routers = _router_sets(user_bus, port + i) if port is not None else []
        return [*routers, *defaults, *args.set, f"run.window_s={req.window_s}"]

    # Every variant's configuration resolves before anything starts (ConfigError: exit 2).
    # Variants that one stack can serve share it and its port (stack_groups).
    group = stack_groups({v: cfg.load(config, v, stack_sets(0)) for v in req.variants})
    firsts = list(dict.fromkeys(group.values()))
    index = {v: firsts.index(group[v]) for v in req.variants}
    confs = {v: cfg.load(config, v, stack_sets(index[v])) for v in req.variants}
    try:
        plan_rec = bm.merge_plan(bm.read_plan(root), bm.plan_record(req, args.set))
    except bm.BenchmarkInputError as exc:
        print(f"error: {exc} ({root})", file=sys.stderr)
        return 2
    plan = bm.plan_benchmark(req.layouts, req.variants, req.episode_seed)
    todo = [e for e in plan if not ex.is_finished(ex.episode_dir(root, e.variant, e.layout, e.seed))]
    for left in sorted((root / _Stacks.DIR).glob("*")):  # of a benchmark here that was killed
        if supervisor.stop(left):
            print(f"stopped the stack left running in {left}", file=sys.stderr)
    busy = [] if port is None else sorted(
        {port + index[v] for v in req.variants if any(e.variant == v for e in todo)
         and supervisor.busy_endpoints([f"tcp/127.0.0.1:{port + index[v]}"])})
    if busy:
        print(f"error: port {busy[0]} on 127.0.0.1 is in use (another stack?); pick another "
              f"--port (stack i of the benchmark routes on --port + i)", file=sys.stderr)
        return 2
    root.mkdir(parents=True, exist_ok=True)
    bm.write_plan(root, plan_rec)
    print(f"benchmark -> {root}: {len(plan)} episodes ({len(todo)} to run), "
          f"{len(req.layouts)} layouts x {len(req.variants)} variants, window {req.window_s:g} s, "
          f"{len(firsts)} stack(s)" + (f" on ports {port}..{port + len(firsts) - 1}" if port else
                                     ", each on a free port"), file=sys.stderr)
    from services.runner.episode import run_episode
    from shared.progress import progress

    stacks = _Stacks(root, confs)
    families = {e["layout"]: e["family"] for e in plan_rec["layouts"]}
    bar = progress(len(plan), "episodes")

    def one(ep: ex.PlannedEpisode, folder: Path) -> None:
        stack_dir = stacks.ensure(ep.variant)
        sets = [*stack_sets(index[ep.variant]), *layout_sets(ep.layout), f"run.seed={ep.seed}"]
        try:
            run_episode(cfg.load(config, ep.variant, sets), folder, attach=stack_dir,
                        progress=False)
        except Exception:
            stacks.drop(ep.variant)
            raise

    def started(ep: ex.PlannedEpisode) -> None:
        bar.set_description_str(f"{ep.variant} {ex.layout_slug(ep.layout)}")

    def done(i: int, n: int, ep: ex.PlannedEpisode, outcome: str, label) -> None:
        what = f"{label.label}" + (" (done before)" if outcome == "skipped" else "")
        bar.set_postfix_str(f"last: {ep.variant} {ex.layout_slug(ep.layout)} {what}")
        bar.update(1)

    try:
        report = bm.run_benchmark(plan, root, one, families=families, on_start=started,
                                  on_done=done)
    finally:
        bar.close()
        if stacks.up:
            print(f"stopping {len(stacks.up)} stack(s)", file=sys.stderr)
        stacks.stop_all()
    for ep, err in report.failed:
        rec = bm.read_label(ex.episode_dir(root, ep.variant, ep.layout, ep.seed)) or {}
        print(f"crashed: {ep.variant} {ep.layout} seed {ep.seed}: {rec.get('reason', err)}",
              file=sys.stderr)
    rc = _benchmark_summarise(args, bm, notes=req.warnings)
    return rc or (1 if report.failed else 0)


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", help="YAML configuration file (default: none, the params' defaults)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a key")
    p.add_argument("--window", type=float, help="episode length in sim seconds (default run.window_s)")


def register(sub) -> None:
    p = sub.add_parser("run", help="run one exploration episode on a fresh stack (the main job)")
    _common(p)
    p.add_argument("--variant", help="named overlay, e.g. baseline or proposed")
    p.add_argument("--family", help="procedural layout family (house, apartment, compact)")
    p.add_argument("--seed", type=int, help="layout seed, also the episode seed")
    p.add_argument("--episode-seed", type=int, help="episode seed only (start pose and noise)")
    p.add_argument("--layout", help="layout file (.json, .sdf or map_server .yaml) instead of a family")
    p.add_argument("--out", help="run folder (default runs/<time>-<episode>; with --attach, "
                   "inside the attached folder)")
    p.add_argument("--attach", help="use the stack already up in this run folder (the episode "
                   "goes into a folder inside it)")
    p.add_argument("--keep-up", action="store_true", help="leave the stack running afterwards")
    p.add_argument("--free-run", action="store_true", help="step against the wall clock, not in lockstep")
    p.add_argument("--json", action="store_true", help="print the result as JSON, no progress bar")
    p.add_argument("--live", action="store_true", help="serve the Foxglove views live over "
                   "WebSocket on 127.0.0.1 while the episode runs (the URL is printed)")
    p.set_defaults(func=cmd_run)

    e = sub.add_parser("experiment", help="the paired same-condition protocol (Tables 4 and 5)")
    _common(e)
    e.add_argument("--variants", default="baseline,proposed", help="comma-separated; the first is the reference")
    e.add_argument("--pairs", type=int, default=10, help="pairs per layout (two variants: Table 4)")
    e.add_argument("--runs", type=int, help="runs per variant and layout (Table 5)")
    e.add_argument("--family", help="layout family (default house)")
    e.add_argument("--families", help="comma-separated families, with --layouts per family")
    e.add_argument("--layouts", type=int, default=1, help="procedural layouts per family")
    e.add_argument("--first-layout", type=int, default=1, help="first layout seed")
    e.add_argument("--first-seed", type=int, default=1, help="episode seed of pair 0")
    e.add_argument("--layout", help="a layout file instead of families")
    e.add_argument("--out", help="experiment folder (default runs/experiment-...)")
    e.add_argument("--quiet", action="store_true")
    e.set_defaults(func=cmd_experiment)

    b = sub.add_parser("benchmark", help="every strategy on a suite of layouts: failure labels, "
                       "tables, paired comparisons, a figure")
    b.add_argument("--config", help="YAML configuration file (default: none, the params' defaults)")
    b.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a key in every stack and episode")
    b.add_argument("--suite", help=f"named suite: {BENCHMARK_SUITES} (services/experiment/"
                   "benchmark.py SUITES)")
    b.add_argument("--families", help="comma-separated families (with --seeds) instead of a suite")
    b.add_argument("--seeds", help="layout seeds of each family: A-B, A or A,B,C-D")
    b.add_argument("--layout", action="append", default=[], metavar="FILE",
                   help="a layout file (or family:seed) to add; repeatable")
    b.add_argument("--tb3", action="store_true", help="add the TurtleBot3 house (../shared/layouts)")
    b.add_argument("--variants", help=f"comma-separated (default {BENCHMARK_VARIANTS})")
    b.add_argument("--reference", help="compare each variant with this one (default the last), "
                   "or 'all' for every pair")
    b.add_argument("--faster-of", metavar="A,B",
                   help="also compare every other variant with the faster of these, pair by pair "
                   "(e.g. baseline,proposed: a new strategy against the faster published arm)")
    b.add_argument("--window", help="episode length in sim seconds (default the suite's, or 600)")
    b.add_argument("--episode-seed", help="start pose and noise seed, the same in every variant "
                   "(default 1)")
    b.add_argument("--out", help="benchmark folder (default runs/benchmark-<suite>)")
    b.add_argument("--port", default="auto", help="router port of the first stack; stack i "
                   "uses PORT + i (default auto: each stack on a free port)")
    b.add_argument("--keep-rgbd", action="store_true",
                   help="log sim/rgbd raw in episode.mcap too (recorder.profile=full; by default "
                   "the camera is kept as JPEG and depth views only)")
    b.add_argument("--summarise-only", action="store_true",
                   help="only label and summarise what --out holds; run nothing")
    b.add_argument("--quiet", action="store_true")
    b.set_defaults(func=cmd_benchmark)
