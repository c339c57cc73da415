"""Evaluating the detector: AP@0.5, precision and recall at the paper's threshold, PR curve,
latency.

Frames come from a stored split (default ``test``), from freshly rendered layouts of a family
and seed range, or from an imported layout file. Each frame is run through the shipped code path
(:meth:`Detector.raw`: network, decoding, NMS) keeping scores down to
:attr:`DecodeParams.min_score`, so one pass traces the whole precision-recall curve; the numbers
at the confidence threshold are those of :meth:`Detector.detect`. Latency is the median wall
time of :meth:`Detector.detect` on one CPU thread.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np

from services.perception.detector.model import Detector, count_macs
from services.perception.detector.nms import nms
from shared.bench import measure_ms
from sim_bridge.sensors import CameraParams, apply_depth_noise
from training.detector.dataset import (
    DATA_DIR,
    TB3,
    DataParams,
    FrameSet,
    concat,
    family_layout,
    file_layout,
    layout_seed,
    load_split,
    render_layouts,
)
from training.detector.metrics import DetectionTally

log = logging.getLogger(__name__)


def observed_depth(fs: FrameSet, i: int, camera: CameraParams | None = None) -> np.ndarray:
    """Frame ``i``'s depth as the simulator publishes it: the stored noise-free depth with the
    sensor's axial noise (:func:`sim_bridge.sensors.apply_depth_noise`), seeded by the frame's
    index and pose so that every evaluation sees the same noise. ``(H, W)`` float32 metres."""
    camera = CameraParams() if camera is None else camera
    seed = np.random.SeedSequence([int(i), *np.asarray(fs.poses[i], np.float32).view(np.uint32)])
    return apply_depth_noise(fs.depth_m(i), camera, np.random.default_rng(seed))


def tally_frames(
    detector: Detector,
    fs: FrameSet,
    use_depth: bool = True,
    groups: list[str] | None = None,
    index: np.ndarray | None = None,
    batch: int = 16,
) -> tuple[DetectionTally, dict[str, DetectionTally]]:
    """Detections (scores >= the decode floor, after NMS) of frames ``index`` of ``fs`` (default
    all), in batches, matched to their labels; with ``use_depth`` the detector gets
    :func:`observed_depth`, else colour only.

    Returns the tally of those frames and, when ``groups`` names a group per frame of ``fs``,
    one tally per group.
    """
    labels, difficult = fs.frame_labels()
    index = np.arange(len(fs)) if index is None else np.asarray(index)
    tally = DetectionTally()
    by_group: dict[str, DetectionTally] = {}
    for k in range(0, len(index), batch):
        idx = index[k : k + batch]
        depth = np.stack([observed_depth(fs, int(i)) for i in idx]) if use_depth else None
        dets = detector.forward_batch(fs.rgb[idx], depth, detector.decode_params.min_score)
        for i, (b, s) in zip(idx, dets, strict=True):
            keep = nms(b, s, detector.thresholds.nms_iou)
            tallies = [tally]
            if groups is not None:
                tallies.append(by_group.setdefault(groups[i], DetectionTally()))
            for t in tallies:
                t.add(b[keep], s[keep], labels[i], difficult[i])
    return tally, by_group


def frame_families(fs: FrameSet) -> list[str]:
    """The layout family of every frame of a concatenated frame set."""
    return [m["family"] for m in fs.meta["layouts"] for _ in range(m["frames"])]


def latency_ms(
    detector: Detector, frames: np.ndarray, depths: np.ndarray | None, repeats: int = 100
) -> float:
    """Median wall milliseconds of ``detect`` on one torch thread, cycling over ``frames``
    (N, H, W, 3) and ``depths`` (N, H, W) metres (or None)."""
    import torch

    k = iter(range(1 << 62))

    def once() -> None:
        i = next(k) % len(frames)
        detector.detect(frames[i], None if depths is None else depths[i])

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        return measure_ms(once, repeats, warmup=5).median_ms
    finally:
        torch.set_num_threads(before)


def summarise(detector: Detector, tally: DetectionTally) -> dict:
    """AP@0.5 and the precision/recall at the detector's confidence threshold."""
    at = detector.thresholds.confidence
    op = tally.at(at)
    return {
        "frames": tally.n_frames,
        "doorways": tally.n_gt,
        "ap50": tally.ap(),
        "threshold": at,
        "precision": op["precision"],
        "recall": op["recall"],
        "tp": op["tp"],
        "fp": op["fp"],
        "fn": op["fn"],
    }


def plot_pr(tally: DetectionTally, threshold: float, path: Path, title: str) -> None:
    """Write the precision-recall curve with the operating point at ``threshold`` as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    s, r, p = tally.curve()
    env = np.maximum.accumulate(p[::-1])[::-1] if len(p) else p
    fig, ax = plt.subplots(figsize=(5, 4), dpi=120)
    ax.plot(r, p, lw=0.8, color="0.6", label="precision")
    ax.plot(r, env, lw=1.6, color="C0", label=f"interpolated (AP@0.5 = {tally.ap():.3f})")
    op = tally.at(threshold)
    ax.plot(
        [op["recall"]],
        [op["precision"]],
        "o",
        color="C3",
        label=f"confidence {threshold}: P {op['precision']:.3f}, R {op['recall']:.3f}",
    )
    ax.set_xlim(0, 1.0)
    ax.set_ylim(0, 1.02)
    ax.set_xlabel("recall")
    ax.set_ylabel("precision")
    ax.set_title(title, fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(loc="lower left", fontsize=7)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)


def _frames_for(args) -> tuple[FrameSet, str, bool]:
    """The frames an ``eval`` invocation asks for, a title, and whether to break the numbers
    down by family."""
    params = DataParams()
    if args.family:
        seeds = args.seeds if args.seeds is not None else range(*params.test_seeds)
        layouts = [family_layout(args.family, s) for s in seeds]
        n = args.frames or params.frames(args.family)
        sets = render_layouts(
            layouts,
            [n] * len(layouts),
            [layout_seed(args.family, s, 0) for s in seeds],
            lightings=1,
            atlas=False,
        )
        return (
            concat(sets),
            f"{args.family} seeds {seeds.start}-{seeds.stop - 1} (fresh renders)",
            False,
        )
    if args.layout:
        layout = file_layout(args.layout)
        n = args.frames or params.tb3_frames
        fs = render_layouts([layout], [n], [layout_seed(TB3, 0, 0)], lightings=1, atlas=False)[0]
        return fs, f"{Path(args.layout).name} (fresh renders)", False
    split = args.split or "test"
    root = Path(args.data) if args.data else DATA_DIR
    return load_split(root, split), f"split {split} of {root}", split != TB3


def run_eval(args) -> dict:
    """``doorway detector eval``: numbers (printed unless ``--json``), PR curve into ``--out``."""
    detector = Detector.load(args.weights)
    fs, title, split_by_family = _frames_for(args)
    if len(fs) == 0:
        raise ValueError("no frames to evaluate")
    use_depth = detector.params.depth_input and not getattr(args, "no_depth", False)
    groups = frame_families(fs) if split_by_family else None
    tally, by_family = tally_frames(detector, fs, use_depth, groups)
    out = {"source": title, **summarise(detector, tally)}
    title += ", RGB-D" if use_depth else ", RGB only"
    out["per_family"] = {f: summarise(detector, t) for f, t in sorted(by_family.items())}
    n = min(len(fs), 50)
    depths = np.stack([observed_depth(fs, i) for i in range(n)]) if use_depth else None
    out["depth_input"] = bool(use_depth)
    out["latency_ms"] = latency_ms(detector, fs.rgb[:n], depths)
    out["gmacs"] = count_macs(detector.net) / 1e9
    if args.out:
        od = Path(args.out)
        od.mkdir(parents=True, exist_ok=True)
        plot_pr(
            tally, detector.thresholds.confidence, od / "pr_curve.png", f"doorway detector, {title}"
        )
        (od / "metrics.json").write_text(json.dumps(out, indent=1))
        out["pr_curve"] = str(od / "pr_curve.png")
    if not args.json:
        print(f"doorway detector on {title}")
        print(
            f"{'set':12s} {'frames':>7s} {'doorways':>9s} {'AP@0.5':>7s} {'P@thr':>7s} "
            f"{'R@thr':>7s} {'FP':>5s}"
        )
        rows = [("all", out), *out["per_family"].items()]
        for name, r in rows:
            print(
                f"{name:12s} {r['frames']:7d} {r['doorways']:9d} {r['ap50']:7.3f} "
                f"{r['precision']:7.3f} "
                f"{r['recall']:7.3f} {r['fp']:5d}"
            )
        print(f"confidence threshold {out['threshold']}, NMS IoU {detector.thresholds.nms_iou}")
        print(
            f"latency {out['latency_ms']:.2f} ms per 320x240 frame (median, 1 thread); "
            f"{out['gmacs']:.3f} GMAC = {2 * out['gmacs']:.3f} GFLOPs"
        )
        if args.out:
            print(f"PR curve: {out['pr_curve']}")
    return out
