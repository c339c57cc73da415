"""The loop benchmark's arithmetic (services.runner.bench), on a hand-made runtime.json, its run
folder, and its one-line error."""

from __future__ import annotations

import pytest

from services.runner import bench as loop_bench
from services.runner.bench import (
    area_row,
    busy_ms,
    report_rows,
    run_folder,
    scaled_layout,
    summarise,
)
from services.runner.episode import EpisodeError
from sim_bridge.layouts.model import Layout


def test_shares_are_the_episodes_own_work_over_its_wall_time():
    runtime = {"wall_s": 10.0, "real_time_factor": 6.0, "services": {
        "sim": {"loop": {"count": 10, "mean_ms": 100.0}, "step_ms_total": 2000.0, "tick": 100,
                "tick_wall_ms": {"count": 100, "mean": 100.0, "p50": 90.0, "p95": 180.0}},
        "perception": {"loop": {"count": 50, "mean_ms": 40.0}}}}
    before = {"sim": 1000.0, "perception": 0.0}  # the stack's work before this episode
    assert busy_ms(runtime["services"])["sim"] == 3000.0
    out = summarise(runtime, before, 0.25, {"sim_bridge": 1.5, "perception": 0.4})
    assert out["stage_share_of_wall"]["sim"] == 0.2  # (3000 - 1000) ms over 10 s
    assert out["stage_share_of_wall"]["perception"] == 0.2
    assert out["stage_share_of_wall"]["mapping"] == 0.0
    assert out["cpu_ms_per_tick"] == {"perception": 4.0, "sim_bridge": 15.0}  # over 100 ticks
    assert out["ms_per_tick"]["p95"] == 180.0 and out["idle_cpu"] == 0.25


def _area(lay: Layout) -> float:
    x0, y0, x1, y1 = lay.bounds_m()
    return (x1 - x0) * (y1 - y0)


def test_scaled_layouts_have_the_area_factor(tmp_path):
    one = Layout.load(scaled_layout("house", 1, 1.0, tmp_path / "a1.json"))
    four = Layout.load(scaled_layout("house", 1, 4.0, tmp_path / "a4.json"))
    # Outer size ranges scale by 2 per axis; the same seed draws the same fraction of each.
    assert _area(four) / _area(one) == pytest.approx(4.0, rel=0.02)
    assert len(four.doorways) > len(one.doorways)


def test_area_row_counts_cells_from_the_mapping_status(tmp_path):
    runtime = {"real_time_factor": 5.0, "services": {
        "sim": {"tick_wall_ms": {"mean": 20.0, "p95": 30.0}},
        "mapping": {"grid": {"resolution_m": 0.05, "shape": [200, 300]}, "known_area_m2": 50.0}}}
    row = area_row(runtime, 2.0, tmp_path / "area2.json", {"coverage_final": 0.61234})
    assert row["grid_cells"] == 60_000 and row["known_cells"] == 20_000  # 50 m2 / 0.0025 m2
    assert row["coverage"] == 0.612 and row["ms_per_tick"]["mean"] == 20.0


def test_the_report_has_a_row_per_schedule_and_area():
    sched = {"real_time_factor": 5.9, "ms_per_tick": {"mean": 16.6, "p95": 34.0}, "idle_cpu": 0.23}
    area = {"area_factor": 2.0, "real_time_factor": 5.1, "ms_per_tick": None}
    assert report_rows({"pipelined": sched}, [area]) == [
        ("pipelined", 5.9, 16.6, 34.0, 0.23), ("area x2", 5.1, None, None, None)]


def test_run_folder_removes_a_temporary_folder_and_keeps_a_named_one(tmp_path):
    with run_folder(None) as temp:
        (temp / "stack").mkdir()
        (temp / "stack" / "log.txt").write_text("x")
        assert temp.is_dir()
    assert not temp.exists()
    named = tmp_path / "runs" / "bench"
    with run_folder(str(named)) as root:
        assert root == named.resolve() and root.is_dir()
        (root / "log.txt").write_text("x")
    assert (named / "log.txt").read_text() == "x"


def test_run_folder_removes_a_temporary_folder_when_the_bench_fails():
    with pytest.raises(RuntimeError), run_folder(None) as temp:
        raise RuntimeError("stack failed")
    assert not temp.exists()


def test_a_stack_that_never_comes_up_is_one_line_and_exit_code_1(tmp_path, monkeypatch, capsys):
    def failing(args, areas, root):
        raise EpisodeError(f"perception never came alive; see {root / 'stack' / 'logs'}")

    monkeypatch.setattr(loop_bench, "bench", failing)
    assert loop_bench.main(["--areas", "", "--out", str(tmp_path)]) == 1
    err = capsys.readouterr().err
    assert err == f"error: perception never came alive; see {tmp_path.resolve() / 'stack' / 'logs'}\n"
    # Without --out the folder the message names is gone by the time it is read: say so.
    assert loop_bench.main(["--areas", ""]) == 1
    err = capsys.readouterr().err
    assert err.startswith("error: perception never came alive; see ")
    assert err.endswith(" (a temporary folder, removed: --out DIR keeps the logs)\n")
