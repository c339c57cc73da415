"""Per-frame perception latency: ``python -m services.perception.bench``.

Times, on an analytic 320x240 depth frame of a doorway with five candidate boxes, the image
heuristics, the geometry gate and the position core, and the whole ``process_frame``; and the
detector when ``services.perception.detector`` exposes ``load_detector()`` returning a callable
``(rgb (H, W, 3) uint8, depth_m (H, W) float32) -> (boxes (N, 4), scores (N,))`` (or an
object with such a ``detect``), timed on colour and depth as the service runs it.
Prints the report of :func:`shared.bench.print_report`. The budget: detector +
heuristics + gate <= 12 ms per frame.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Callable

import numpy as np
import yaml

from services.perception import geometry_gate, heuristics, position
from services.perception.camera import camera_to_world, intrinsics_from_hfov
from services.perception.pipeline import PerceptionParams, process_frame
from services.perception.synthetic import DoorwayScene, doorway_box, render_depth
from shared.bench import measure_ms, print_report
from shared.config import REFERENCE_FILE

# The default stack's camera, so the bench times the frames the stack really sees. Read from
# the generated reference configuration (equal to the sim's defaults: a test checks it), as
# the service reads K from each image: perception never imports the sim.
CAM = yaml.safe_load(REFERENCE_FILE.read_text())["sim"]["sensors"]["camera"]

Detector = Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]  # (rgb, depth_m)


def bench_frame(seed: int = 0) -> dict:
    """A synthetic frame: rgb, depth_m, K, T_world_cam, five candidate boxes and scores."""
    rng = np.random.default_rng(seed)
    K = intrinsics_from_hfov(CAM["width_px"], CAM["height_px"], CAM["hfov_rad"])
    T = camera_to_world(0.0, 0.0, 0.1, CAM["height_m"])
    scene = DoorwayScene(3.2, 0.4, np.pi / 2 + 0.3)
    shape = (CAM["height_px"], CAM["width_px"])
    depth = render_depth(scene, K, T, shape, noise_sigma_m=0.01, rng=rng)
    box = doorway_box(scene, K, T, shape)
    boxes = np.array(
        [
            box,
            box + np.array([-3, 2, 4, -2], np.float32),  # a second, looser detection
            [20.0, 150.0, 90.0, 230.0],  # floor
            [230.0, 10.0, 290.0, 120.0],  # plain wall
            [0.0, 20.0, 40.0, 140.0],  # cut by the left edge
        ],
        dtype=np.float32,
    )
    scores = np.array([0.92, 0.7, 0.5, 0.45, 0.6], dtype=np.float32)
    rgb = rng.integers(0, 256, (*shape, 3), dtype=np.uint8)
    return dict(rgb=rgb, depth_m=depth, K=K, T_world_cam=T, boxes=boxes, scores=scores)


def median_ms(fn: Callable[[], object], repeats: int) -> float:
    return measure_ms(fn, repeats).median_ms


def load_detector() -> tuple[Detector | None, str]:
    """The shipped detector if its package offers ``load_detector()``, else (None, why)."""
    try:
        pkg = importlib.import_module("services.perception.detector")
    except ImportError as e:
        return None, f"detector not yet available ({e})"
    loader = getattr(pkg, "load_detector", None)
    if loader is None:
        return None, "detector not yet available (services.perception.detector has no load_detector)"
    det = loader()
    return (det.detect if hasattr(det, "detect") else det), "services.perception.detector"


def bench_figures(detector: Detector | None = None, repeats: int = 200) -> dict:
    """Median milliseconds per stage on the bench frame; ``detector_ms`` is None without one."""
    f = bench_frame()
    params = PerceptionParams()
    depth, K, T, boxes, scores = f["depth_m"], f["K"], f["T_world_cam"], f["boxes"], f["scores"]
    shape = depth.shape
    ok = heuristics.screen_boxes(boxes, shape, params.heuristics) == heuristics.OK
    screened = boxes[ok]
    gates = [geometry_gate.gate(b, depth, K, T, params.gate) for b in screened]
    passed = [b for b, g in zip(screened, gates, strict=True) if g.passed]
    rng_ = (params.gate.depth_min_m, params.gate.depth_max_m)

    figures = {
        "candidates": int(len(boxes)),
        "gated": int(len(screened)),
        "verified": int(len(passed)),
        "heuristics_ms": median_ms(
            lambda: heuristics.screen_boxes(boxes, shape, params.heuristics), repeats
        ),
        "gate_ms": median_ms(
            lambda: [geometry_gate.gate(b, depth, K, T, params.gate) for b in screened], repeats
        ),
        "position_ms": median_ms(
            lambda: [position.locate(b, depth, K, T, params.position, rng_) for b in passed],
            repeats,
        ),
        "process_frame_ms": median_ms(
            lambda: process_frame(boxes, scores, depth, K, T, params), repeats
        ),
        "detector_ms": None,
    }
    if detector is not None:
        if "torch" in sys.modules:
            sys.modules["torch"].set_num_threads(1)  # the budget is for one CPU thread
        figures["detector_ms"] = median_ms(
            lambda: detector(f["rgb"], f["depth_m"]), max(repeats // 4, 20)
        )
    core = figures["process_frame_ms"]
    figures["frame_total_ms"] = core + (figures["detector_ms"] or 0.0)
    return figures


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=200, help="timed runs per stage")
    ap.add_argument("--no-detector", action="store_true", help="skip loading the detector")
    args = ap.parse_args(argv)
    detector, note = (None, "detector skipped (--no-detector)")
    if not args.no_detector:
        detector, note = load_detector()
    fig = bench_figures(detector, repeats=args.repeats)
    rows = [
        ("heuristics", fig["heuristics_ms"]),
        ("geometry gate (all gated)", fig["gate_ms"]),
        ("position (verified)", fig["position_ms"]),
        ("process_frame (all of it)", fig["process_frame_ms"]),
        ("detector", fig["detector_ms"]),
        ("frame total", fig["frame_total_ms"]),
    ]
    print_report(f"perception bench: 320x240 analytic frame, {fig['candidates']} candidates "
                 f"({fig['gated']} past heuristics, {fig['verified']} verified), "
                 f"median of {args.repeats} runs", ("median ms",), rows,
                 {k: (round(v, 4) if isinstance(v, float) else v) for k, v in fig.items()},
                 notes=[f"detector: {note}"])

if __name__ == "__main__":
    main()
