"""``doorway run`` (the main job) and ``doorway experiment`` (the paired protocol)."""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path

log = logging.getLogger(__name__)

DEMO_WINDOW_S = 300.0


def _conf(args: argparse.Namespace, variant: str | None, extra_sets: list[str]):
    from shared import config as cfg

    return cfg.load(args.config or cfg.DEFAULT_FILE, variant, [*args.set, *extra_sets])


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
    return sets


def cmd_run(args: argparse.Namespace) -> int:
    from services.runner.episode import EpisodeError, default_out_dir, run_episode

    conf = _conf(args, args.variant, _run_sets(args))
    out = Path(args.out) if args.out else default_out_dir(conf)
    attach = Path(args.attach).resolve() if args.attach else None
    print(f"episode -> {out}", file=sys.stderr)
    try:
        ep = run_episode(conf, out, attach=attach, keep_up=args.keep_up, progress=not args.json)
    except EpisodeError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    m = ep.metrics
    if args.json:
        print(json.dumps({"out_dir": str(ep.out_dir), "wall_s": round(ep.wall_s, 1), "metrics": m}))
        return 0 if m.get("normal_termination") else 1
    print(f"{ep.end_reason}: {m['sim_time_s']:.0f} s sim in {ep.wall_s:.0f} s wall; "
          f"coverage {100 * m['coverage_final']:.1f}% of the reachable area, "
          f"{m['goals_succeeded']} goals succeeded, {m['goals_aborted']} aborted, "
          f"{m['collisions']} collisions; anchors {m['anchors_active_final']} active "
          f"(precision {m['anchor_precision_final']}, recall {m['anchor_recall_final']})")
    print(f"wrote {ep.out_dir}: metrics.json, report.png, coverage.png, map.pgm/yaml, episode.mcap, logs/")
    return 0 if m.get("normal_termination") else 1


def cmd_experiment(args: argparse.Namespace) -> int:
    from services.experiment import experiment as ex
    from services.runner.episode import EpisodeError, run_episode, start_stack
    from shared import supervisor
    from shared.config import REPO_ROOT

    variants = args.variants.split(",")
    if args.layout:
        layouts = [str(Path(args.layout).resolve())]
    else:
        families = (args.families or args.family or "house").split(",")
        layouts = ex.family_layouts(families, args.layouts, first=args.first_layout)
    n = args.runs if args.runs else args.pairs
    plan = ex.plan_pairs(layouts, n, arms=variants, first_seed=args.first_seed)
    default_name = f"experiment-{'-'.join(variants)}-{layouts[0].split(':')[0] if ':' in layouts[0] else Path(layouts[0]).stem}"
    root = Path(args.out) if args.out else REPO_ROOT / "runs" / default_name
    root.mkdir(parents=True, exist_ok=True)
    print(f"experiment -> {root}: {len(plan)} episodes", file=sys.stderr)
    from tqdm import tqdm

    bar = tqdm(total=len(plan), unit="episode")
    failed = []
    for variant in variants:
        todo = [e for e in plan if e.variant == variant]
        if all(ex.is_finished(ex.episode_dir(root, e.variant, e.layout, e.seed)) for e in todo):
            bar.update(len(todo))
            continue
        stack_dir = root / variant / "stack"
        conf = _conf(args, variant, [f"run.window_s={args.window}"] if args.window else [])
        try:
            start_stack(conf, stack_dir)
        except EpisodeError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 1
        try:
            def one(ep: ex.PlannedEpisode, folder: Path, variant=variant, stack_dir=stack_dir) -> None:
                sets = [*layout_sets(ep.layout), f"run.seed={ep.seed}"]
                if args.window:
                    sets.append(f"run.window_s={args.window}")
                run_episode(_conf(args, variant, sets), folder, attach=stack_dir, progress=False)

            report = ex.run_plan(todo, root, one, progress=lambda i, k, e, outcome: bar.update(1))
            failed += report.failed
        finally:
            supervisor.stop(stack_dir)
    bar.close()
    for ep, err in failed:
        print(f"failed: {ep}: {err}", file=sys.stderr)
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
    return 1 if failed else 0


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", help="YAML configuration (default deploy/config/default.yaml)")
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
    p.add_argument("--out", help="run folder (default runs/<time>-<episode>)")
    p.add_argument("--attach", help="use the stack already up in this run folder")
    p.add_argument("--keep-up", action="store_true", help="leave the stack running afterwards")
    p.add_argument("--free-run", action="store_true", help="step against the wall clock, not in lockstep")
    p.add_argument("--json", action="store_true", help="print the result as JSON, no progress bar")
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
