"""Offline SLAM replay: ``python -m services.slam.replay EPISODE.mcap [...]``.

Reads an episode's recorded ``sim/frame`` messages (scan, wheel odometry and the true pose of
each tick) and runs the scans and odometry through :class:`services.slam.slam.Slam` as the
SLAM service does (:mod:`services.slam.service`): one ``Slam`` built on the first scan's
geometry with the ``slam`` section of the configuration (the dataclass defaults, ``--config``
and ``--set`` as a run resolves them), each tick's scan and odometry fed in tick order, a tick
without a scan carried by the odometry (:meth:`~services.slam.slam.Slam.predict`), and a scan
it cannot take dead-reckoned on the last ``map -> odom`` correction. The estimate is
open-loop (the recorded robot drove on whatever pose the episode's stack had), which is a fair
test of the estimator: the scans and the odometry are what they would have been.

Per episode it prints the trajectory error against the truth, with no alignment (the map frame
is the start pose, as the stack's): ATE RMSE and max of the SLAM estimate and of the bare
odometry, the closures accepted and rejected, and the milliseconds per scan of the updates
(wall time, median, p95 and max). The last line is JSON, one object per episode under
``episodes``. ``--trace FILE.csv`` writes the per-tick error trace of the (last) episode:
tick, true pose, estimate, error, score, keyframe and loop flags.

A core-level tool: no Zenoh, no service.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from services.recorder.mcap_log import read_mcap
from services.slam.slam import Slam, SlamParams
from shared.schema import decode
from shared.se2 import compose

FRAME_TOPIC = "sim/frame"


@dataclass(frozen=True)
class EpisodeFrames:
    """An episode's frames in tick order: ``ticks`` ``(N,)`` int64, ``scans`` ``(N, B)``
    float32 metres (REP 117 codes), ``odom_xyyaw`` and ``true_xyyaw`` ``(N, 3)`` float64 (m,
    m, rad; odometry frame and world frame), and the scan geometry of the first scan:
    ``angles_rad`` ``(B,)`` float64 and the range limits in metres. ``scanned`` ``(N,)`` bool:
    the frame carries a scan (the lidar turns slower than the ticks); ``geometry_ok`` ``(N,)``
    bool: its scan has the first scan's geometry (the service refuses the others)."""

    ticks: np.ndarray
    scans: np.ndarray
    odom_xyyaw: np.ndarray
    true_xyyaw: np.ndarray
    angles_rad: np.ndarray
    range_min_m: float
    range_max_m: float
    geometry_ok: np.ndarray
    scanned: np.ndarray


def read_frames(path: str | Path) -> EpisodeFrames:
    """The ``sim/frame`` messages of an MCAP file (one per tick; a tick recorded twice keeps
    its first), in tick order. ValueError when it holds none."""
    frames: dict[int, object] = {}
    for msg in read_mcap(path, quiet=True):
        if msg.topic != FRAME_TOPIC:
            continue
        m = decode(msg.data)
        frames.setdefault(int(m.header.tick), m)
    if not frames:
        raise ValueError(f"{path} holds no {FRAME_TOPIC} messages")
    ticks = np.array(sorted(frames), dtype=np.int64)
    scanned = np.array([len(frames[int(t)].scan_m) > 0 for t in ticks])
    if not scanned.any():
        raise ValueError(f"{path} holds no {FRAME_TOPIC} message with a scan")
    first = frames[int(ticks[int(np.argmax(scanned))])]
    geometry = (len(first.scan_m), first.scan_angle_min_rad, first.scan_angle_increment_rad,
                first.scan_range_min_m, first.scan_range_max_m)
    beams = geometry[0]
    scans = np.full((len(ticks), beams), np.nan, dtype=np.float32)
    ok = np.zeros(len(ticks), dtype=bool)
    odom = np.empty((len(ticks), 3))
    true = np.empty((len(ticks), 3))
    for i, t in enumerate(ticks):
        m = frames[int(t)]
        odom[i] = m.odom_xyyaw
        true[i] = m.pose_xyyaw
        ok[i] = scanned[i] and (len(m.scan_m), m.scan_angle_min_rad, m.scan_angle_increment_rad,
                                m.scan_range_min_m, m.scan_range_max_m) == geometry
        if ok[i]:
            scans[i] = m.scan_m
    angles = geometry[1] + geometry[2] * np.arange(beams)
    return EpisodeFrames(ticks, scans, odom, true, angles, float(geometry[3]), float(geometry[4]), ok,
                         scanned)


@dataclass(frozen=True)
class Replay:
    """What a replay gives: ``estimate_xyyaw`` ``(N, 3)`` float64 the pose of every tick as
    the service would have published it (map frame = the start pose), ``score`` ``(N,)``
    float64 match scores, ``keyframe`` and ``loop_closed`` ``(N,)`` bool, ``update_ms``
    ``(N,)`` float64 wall time of each update, and the ``Slam`` at the end."""

    estimate_xyyaw: np.ndarray
    score: np.ndarray
    keyframe: np.ndarray
    loop_closed: np.ndarray
    update_ms: np.ndarray
    slam: Slam


def replay(frames: EpisodeFrames, params: SlamParams) -> Replay:
    """Run ``frames`` through a fresh :class:`Slam` with ``params`` as the service does
    (module docstring)."""
    n = len(frames.ticks)
    slam = Slam(frames.angles_rad, frames.range_min_m, frames.range_max_m, params)
    est = np.empty((n, 3))
    score = np.zeros(n)
    key = np.zeros(n, dtype=bool)
    closed = np.zeros(n, dtype=bool)
    ms = np.zeros(n)
    map_to_odom = np.zeros(3)
    for i in range(n):
        odom = frames.odom_xyyaw[i]
        if not frames.scanned[i]:  # between the lidar's scans
            out = slam.predict(odom)
            est[i], map_to_odom = out.pose_xyyaw, out.map_to_odom_xyyaw
            continue
        if not frames.geometry_ok[i]:
            est[i] = compose(map_to_odom, odom)  # the service's bad_scan: dead-reckoned
            continue
        t0 = time.perf_counter()
        try:
            out = slam.update(frames.scans[i], odom)
        except ValueError:
            est[i] = compose(map_to_odom, odom)
            continue
        ms[i] = 1e3 * (time.perf_counter() - t0)
        est[i], score[i], key[i], closed[i] = out.pose_xyyaw, out.score, out.keyframe, out.loop_closed
        map_to_odom = out.map_to_odom_xyyaw
    return Replay(est, score, key, closed, ms, slam)


def position_errors_m(estimate_xyyaw: np.ndarray, true_xyyaw: np.ndarray) -> np.ndarray:
    """``(N,)`` float64 metres between estimated and true positions (no alignment)."""
    d = np.asarray(estimate_xyyaw)[:, :2] - np.asarray(true_xyyaw)[:, :2]
    return np.hypot(d[:, 0], d[:, 1])


def yaw_errors_rad(estimate_xyyaw: np.ndarray, true_xyyaw: np.ndarray) -> np.ndarray:
    """``(N,)`` float64 absolute yaw error in radians, wrapped to ``[0, pi]``."""
    d = np.asarray(estimate_xyyaw)[:, 2] - np.asarray(true_xyyaw)[:, 2]
    return np.abs((d + math.pi) % (2 * math.pi) - math.pi)


def summary(frames: EpisodeFrames, run: Replay) -> dict:
    """The figures of one replay (module docstring), JSON-ready."""
    err = position_errors_m(run.estimate_xyyaw, frames.true_xyyaw)
    odom_err = position_errors_m(frames.odom_xyyaw, frames.true_xyyaw)
    yaw = yaw_errors_rad(run.estimate_xyyaw, frames.true_xyyaw)
    taken = run.update_ms[frames.geometry_ok]  # the ticks with a scan Slam took
    ms = taken[1:] if len(taken) > 1 else taken
    worst = int(np.argmax(err))
    return {
        "ticks": int(len(frames.ticks)),
        "ate_rmse_m": round(float(np.sqrt(np.mean(err ** 2))), 4),
        "ate_max_m": round(float(err.max()), 4),
        "ate_max_tick": int(frames.ticks[worst]),
        "final_error_m": round(float(err[-1]), 4),
        "yaw_rmse_rad": round(float(np.sqrt(np.mean(yaw ** 2))), 5),
        "odometry_ate_rmse_m": round(float(np.sqrt(np.mean(odom_err ** 2))), 4),
        "odometry_ate_max_m": round(float(odom_err.max()), 4),
        "keyframes": int(len(run.slam.keyframes().scan_index)),
        "closures": int(run.slam.closures),
        "closures_rejected": int(run.slam.rejected_closures),
        "ms_per_scan": round(float(np.median(ms)), 3),
        "ms_per_scan_p95": round(float(np.percentile(ms, 95)), 3),
        "ms_per_scan_max": round(float(ms.max()), 3),
    }


def write_trace(path: str | Path, frames: EpisodeFrames, run: Replay) -> None:
    """The per-tick error trace as CSV (module docstring)."""
    err = position_errors_m(run.estimate_xyyaw, frames.true_xyyaw)
    yaw = yaw_errors_rad(run.estimate_xyyaw, frames.true_xyyaw)
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["tick", "true_x_m", "true_y_m", "true_yaw_rad", "est_x_m", "est_y_m",
                    "est_yaw_rad", "error_m", "yaw_error_rad", "score", "keyframe", "loop_closed"])
        for i, t in enumerate(frames.ticks):
            w.writerow([int(t), *(f"{v:.5f}" for v in frames.true_xyyaw[i]),
                        *(f"{v:.5f}" for v in run.estimate_xyyaw[i]), f"{err[i]:.5f}",
                        f"{yaw[i]:.5f}", f"{run.score[i]:.4f}", int(run.keyframe[i]),
                        int(run.loop_closed[i])])


def load_params(config: str | None, sets: list[str]) -> SlamParams:
    """The ``slam`` section as a run resolves it: defaults < ``config`` < ``--set``."""
    from shared.config import load

    return load(config, sets=sets, sections={"slam": SlamParams}).slam


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("mcap", nargs="+", help="episode MCAP files")
    ap.add_argument("--config", help="a YAML config whose slam section to use (default: the defaults)")
    ap.add_argument("--set", dest="sets", action="append", default=[],
                    help="override, e.g. --set slam.resolution_m=0.05 (repeatable)")
    ap.add_argument("--trace", help="write the last episode's per-tick error trace to this CSV")
    args = ap.parse_args(argv)
    params = load_params(args.config, args.sets)
    results = []
    for path in args.mcap:
        frames = read_frames(path)
        run = replay(frames, params)
        s = {"mcap": str(path), **summary(frames, run)}
        results.append(s)
        print(f"{path}: ATE RMSE {s['ate_rmse_m']} m, max {s['ate_max_m']} m (tick {s['ate_max_tick']}), "
              f"odometry {s['odometry_ate_rmse_m']} / {s['odometry_ate_max_m']} m; "
              f"{s['keyframes']} keyframes, closures {s['closures']} accepted / "
              f"{s['closures_rejected']} rejected; {s['ms_per_scan']} ms per scan "
              f"(p95 {s['ms_per_scan_p95']}, max {s['ms_per_scan_max']})", flush=True)
        if args.trace:
            write_trace(args.trace, frames, run)
    rmse = [r["ate_rmse_m"] for r in results]
    out = {"episodes": results, "ate_rmse_median_m": round(float(np.median(rmse)), 4),
           "ate_rmse_worst_m": max(rmse), "ate_max_worst_m": max(r["ate_max_m"] for r in results)}
    print(json.dumps(out))
    return out


if __name__ == "__main__":
    sys.exit(0 if main() else 1)
