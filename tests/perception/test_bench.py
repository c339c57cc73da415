from __future__ import annotations

import json

import numpy as np

from services.perception import bench


def test_bench_figures_with_a_stand_in_detector() -> None:
    calls = []

    def detector(rgb: np.ndarray, depth_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        calls.append(rgb.shape)
        return np.zeros((0, 4), np.float32), np.zeros(0, np.float32)

    fig = bench.bench_figures(detector, repeats=2)
    assert calls and calls[0] == (bench.CAM["height_px"], bench.CAM["width_px"], 3)
    assert (fig["candidates"], fig["gated"], fig["verified"]) == (5, 4, 3)
    assert fig["frame_total_ms"] == fig["process_frame_ms"] + fig["detector_ms"]
    assert all(fig[k] > 0 for k in ("heuristics_ms", "gate_ms", "position_ms", "detector_ms"))


def test_the_bench_camera_is_the_sims_default() -> None:
    from sim_bridge.sensors import CameraParams

    cam = CameraParams()
    assert {k: bench.CAM[k] for k in ("width_px", "height_px", "hfov_rad", "height_m")} == {
        "width_px": cam.width_px, "height_px": cam.height_px, "hfov_rad": cam.hfov_rad,
        "height_m": cam.height_m}


def test_cli_ends_with_a_json_line(capsys) -> None:
    bench.main(["--repeats", "2", "--no-detector"])
    last = capsys.readouterr().out.strip().splitlines()[-1]
    fig = json.loads(last)
    assert fig["detector_ms"] is None and fig["frame_total_ms"] == fig["process_frame_ms"]
