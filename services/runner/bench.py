"""The loop benchmark: one fixed episode, stepped with the default (pipelined)
schedule and with the strict one (every ``run.pipeline`` lag 0), on one stack started once.

Prints the report of :func:`shared.bench.print_report`, its JSON line holding per schedule the
real-time factor, the wall time per tick (mean, median, 95th percentile: the sim's period from frame to frame),
each stage's share of the episode's wall time (the time its handlers took during the episode,
and the sim's stepping, over the wall time: shares over 1 in sum mean stages ran side by side),
the machine's idle CPU while the episode ran (from ``/proc/stat``), and each process's CPU
time per tick (``/proc/<pid>/stat``; the whole episode, its reset and finish included).

Then the cost-growth row: the same episode (default schedule) in the same family and seed
generated at 1x, 2x and 4x the outer area (``house_size_m`` and its kin scaled by the square
root of the factor on each axis: more and larger rooms), with the map's cells and the cells
known at the end beside the ms per tick. The 1x point is stepped again, not taken from the
schedules' run: that was the stack's first episode, and the row's points share their conditions. Run as ``python -m services.runner.bench [--window S]
[--areas 1,2,4] [--set KEY=VALUE ...] [--out DIR]``: the episodes' logs stay in ``DIR``, or
without it in a temporary folder removed at the end.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import math
import os
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

from services.runner.episode import EpisodeError, run_episode, start_stack
from shared import config as cfg
from shared import supervisor
from shared.bench import print_report
from sim_bridge.layouts.families import FamilyParams, generate

STRICT = ["run.pipeline.map_to_navigator_ticks=0", "run.pipeline.goal_to_navigator_ticks=0",
          "run.pipeline.goal_to_sim_ticks=0", "run.pipeline.anchors_to_scheduler_ticks=0"]
SCHEDULES = {"pipelined": [], "strict": STRICT}
STAGES = ("sim", "slam", "perception", "anchors", "mapping", "scheduler", "navigator", "recorder", "router")


def cpu_times() -> tuple[float, float]:
    """``(idle, total)`` jiffies of all CPUs since boot (``/proc/stat``'s ``cpu`` line)."""
    with open("/proc/stat") as f:
        fields = [float(x) for x in f.readline().split()[1:]]
    return fields[3] + fields[4], sum(fields[:8])  # idle + iowait; user .. steal


def process_cpu_s(stack_dir: Path) -> dict[str, float]:
    """CPU seconds (user + system) each program of the stack has used so far, from
    ``/proc/<pid>/stat``."""
    tick = os.sysconf("SC_CLK_TCK")
    out = {}
    for p in supervisor.processes(stack_dir):
        try:
            with open(f"/proc/{p['pid']}/stat") as f:
                fields = f.read().rsplit(")", 1)[1].split()
        except OSError:
            continue
        out[p["name"]] = (float(fields[11]) + float(fields[12])) / tick  # utime, stime
    return out


def busy_ms(statuses: dict) -> dict[str, float]:
    """Each stage's work so far, in ms, from its status: its handlers' total time, and for the
    sim its stepping (physics and rendering) as well."""
    out = {}
    for name in STAGES:
        st = statuses.get(name) or {}
        loop = st.get("loop") or {}
        out[name] = loop.get("count", 0) * loop.get("mean_ms", 0.0) + st.get("step_ms_total", 0.0)
    return out


def statuses(bus) -> dict:
    from shared import keys
    from shared.cli import query

    out = {}
    for name in STAGES:
        replies = query(bus, keys.service_key(name, "status", bus.robot, bus.prefix), timeout_s=5.0)
        out[name] = replies[0][1] if replies and isinstance(replies[0][1], dict) else {}
    return out


def summarise(runtime: dict, before: dict[str, float], idle_fraction: float,
              cpu_s: dict[str, float]) -> dict:
    """The benchmark's figures of one episode from its ``runtime.json``, each stage's work
    before it (:func:`busy_ms`) and each process's CPU seconds during it."""
    wall_s = float(runtime["wall_s"])
    sim = runtime["services"].get("sim", {})
    after = busy_ms(runtime["services"])
    ticks = max(int(sim.get("tick", 0)), 1)  # the frames stepped: tick 0 is the start
    shares = {name: round(max(after[name] - before.get(name, 0.0), 0.0) / 1e3 / wall_s, 3) for name in STAGES}
    return {"real_time_factor": runtime.get("real_time_factor"),
            "ms_per_tick": sim.get("tick_wall_ms"), "stage_share_of_wall": shares,
            "idle_cpu": round(idle_fraction, 3), "wall_s": wall_s,
            "cpu_ms_per_tick": {name: round(1e3 * s / ticks, 2) for name, s in sorted(cpu_s.items())}}


def scaled_layout(family: str, seed: int, factor: float, path: Path) -> Path:
    """Write to ``path`` the layout of ``family`` and ``seed`` generated with its outer size
    ranges scaled by ``sqrt(factor)`` on each axis (``factor`` times the area); returns ``path``."""
    p = FamilyParams()
    s = math.sqrt(float(factor))
    field = f"{family}_size_m"
    sizes = getattr(p, field)
    lay = generate(family, seed, dataclasses.replace(p, **{field: tuple((lo * s, hi * s) for lo, hi in sizes)}))
    path.parent.mkdir(parents=True, exist_ok=True)
    lay.save(path)
    return path


def area_row(runtime: dict, factor: float, layout_path: Path, ep_metrics: dict) -> dict:
    """One entry of the cost-growth row from an episode's ``runtime.json``."""
    sim = runtime["services"].get("sim", {})
    mapping = runtime["services"].get("mapping", {})
    grid = mapping.get("grid")  # None: the mapping never had a map (no cells to count)
    cells = int(grid["shape"][0]) * int(grid["shape"][1]) if grid else 0
    known = round(float(mapping.get("known_area_m2") or 0.0) / float(grid["resolution_m"]) ** 2) if grid else 0
    return {"area_factor": factor, "layout": layout_path.name, "grid_cells": cells,
            "known_cells": known, "real_time_factor": runtime.get("real_time_factor"),
            "ms_per_tick": sim.get("tick_wall_ms"), "coverage": round(float(ep_metrics.get("coverage_final", 0.0)), 3)}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m services.runner.bench", description=__doc__)
    parser.add_argument("--family", default="house")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--window", type=float, default=120.0, help="sim seconds")
    parser.add_argument("--out", help="folder for the runs, kept (default: a temporary one, removed)")
    parser.add_argument("--areas", default="1,2,4",
                        help="area factors of the cost-growth row, comma-separated ('' for none)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="override a key for the stack and every episode (repeatable)")
    args = parser.parse_args(argv)
    try:
        areas = [float(a) for a in args.areas.split(",") if a.strip()]
        if any(not (math.isfinite(a) and a > 0) for a in areas):
            raise ValueError
    except ValueError:
        parser.error(f"--areas must be positive numbers separated by commas, got {args.areas!r}")
    with run_folder(args.out) as root:
        try:
            return bench(args, areas, root)
        except EpisodeError as exc:  # a stack that never came up, an episode that failed
            kept = "" if args.out else " (a temporary folder, removed: --out DIR keeps the logs)"
            print(f"error: {exc}{kept}", file=sys.stderr)
            return 1


@contextlib.contextmanager
def run_folder(out: str | None) -> Iterator[Path]:
    """The folder the bench's runs go into: ``out`` (created, and kept), or without it a
    temporary one, removed when the bench ends (each run leaves about 25 MB of logs there)."""
    if out:
        root = Path(out).resolve()
        root.mkdir(parents=True, exist_ok=True)
        yield root
        return
    with tempfile.TemporaryDirectory(prefix="doorway-bench-", ignore_cleanup_errors=True) as tmp:
        yield Path(tmp).resolve()


def bench(args: argparse.Namespace, areas: list[float], root: Path) -> int:
    """Step the schedules' episodes and the cost-growth row in ``root``; print the report."""
    common = [f"run.family={args.family}", f"run.layout_seed={args.seed}", f"run.seed={args.seed}",
              f"run.window_s={args.window}", "recorder.mcap.exclude_topics=[sim/rgbd]", *args.set]
    stack_dir = root / "stack"
    conf = start_stack(cfg.load(None, sets=common), stack_dir)
    results: dict[str, dict] = {}
    growth: list[dict] = []
    try:
        for name, sets in SCHEDULES.items():
            episode_conf = cfg.load(None, sets=[*common, *sets])
            before = busy_ms(statuses(conf["bus"]))
            cpu0 = process_cpu_s(stack_dir)
            idle0, total0 = cpu_times()
            t0 = time.monotonic()
            ep = run_episode(episode_conf, stack_dir / name, attach=stack_dir, progress=False)
            idle1, total1 = cpu_times()
            cpu1 = process_cpu_s(stack_dir)
            cpu = {n: cpu1[n] - cpu0[n] for n in cpu1 if n in cpu0}
            runtime = json.loads((ep.out_dir / "runtime.json").read_text())
            results[name] = summarise(runtime, before, (idle1 - idle0) / max(total1 - total0, 1.0), cpu)
            # Progress, on stderr: the report comes once every episode has run.
            print(f"{name}: episode {time.monotonic() - t0:.1f} s, coverage "
                  f"{ep.metrics.get('coverage_final', 0):.3f}", file=sys.stderr)
        for factor in areas:
            path = scaled_layout(args.family, args.seed, factor, stack_dir / "layouts" / f"area{factor:g}.json")
            ep = run_episode(cfg.load(None, sets=[*common, f"run.layout_file={path}"]),
                             stack_dir / f"area{factor:g}", attach=stack_dir, progress=False)
            row = area_row(json.loads((ep.out_dir / "runtime.json").read_text()), factor, path, ep.metrics)
            growth.append(row)
            print(f"area x{factor:g}: {row['grid_cells']} cells, {row['known_cells']} known at the end",
                  file=sys.stderr)
    finally:
        supervisor.stop(stack_dir)
    print_report(f"loop bench, {args.family}{args.seed}, {args.window:g} s sim window",
                 ("real-time", "ms/tick", "p95 ms", "idle CPU"), report_rows(results, growth),
                 {"layout": f"{args.family}{args.seed}", "window_s": args.window,
                  "bus": conf["bus"].router_listen, "schedules": results, "area_growth": growth})
    return 0


def report_rows(results: dict[str, dict], growth: list[dict]) -> list[tuple]:
    """The report's table: a row per schedule, then one per point of the cost-growth row."""
    def row(name: str, r: dict, idle: float | None) -> tuple:
        tick = r.get("ms_per_tick") or {}
        return name, r.get("real_time_factor"), tick.get("mean"), tick.get("p95"), idle

    return ([row(name, r, r["idle_cpu"]) for name, r in results.items()]
            + [row(f"area x{g['area_factor']:g}", g, None) for g in growth])


if __name__ == "__main__":
    raise SystemExit(main())
