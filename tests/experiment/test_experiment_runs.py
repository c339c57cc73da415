"""Planning, resuming and summarising an experiment with a fake episode function."""

from __future__ import annotations

import json

import numpy as np
import pytest

from services.experiment import experiment as ex
from services.recorder import episode_files as ef
from services.recorder.metrics import METRICS_SCHEMA


def fake_episode(calls: list):
    """Writes synthetic metrics: the proposed arm activates more, covers faster."""

    def run_episode(ep: ex.PlannedEpisode, folder):
        calls.append(ep)
        bonus = 0.01 if ep.variant == "proposed" else 0.0
        ratio = 0.02 + 0.001 * ep.seed + bonus
        t = np.arange(0.0, 60.1, 0.1)
        c = np.minimum(1.0, t / (50.0 if ep.variant == "proposed" else 70.0))
        ef.write_coverage_csv(folder / ef.COVERAGE_FILE, t, c)
        ef.write_json(folder / ef.METRICS_FILE, {
            "schema": METRICS_SCHEMA, "end_reason": "window", "normal_termination": True,
            "window_s": 60.0, "activation_ratio": ratio, "coverage_final": float(c[-1]),
            "t90_s": 45.0 if ep.variant == "proposed" else None, "completed_goals": ep.seed,
            "meta": {"variant": ep.variant}})

    return run_episode


def test_plan_orders_whole_pairs_and_names_folders(tmp_path):
    plan = ex.plan_pairs(["house:1", "layouts/my room.json"], pairs=2)
    assert [(e.variant, e.layout, e.seed, e.pair) for e in plan[:4]] == [
        ("baseline", "house:1", 1, 0), ("proposed", "house:1", 1, 0),
        ("baseline", "house:1", 2, 1), ("proposed", "house:1", 2, 1)]
    assert len(plan) == 8
    want = tmp_path / "proposed" / "house-1" / "seed-002"
    assert ex.episode_dir(tmp_path, "proposed", "house:1", 2) == want
    assert ex.layout_slug("layouts/my room.json") == "my-room"
    assert ex.family_layouts(["house", "compact"], 2) == [
        "house:1", "house:2", "compact:1", "compact:2"]
    with pytest.raises(ValueError, match="pairs must be >= 1"):
        ex.plan_pairs(["house:1"], 0)


def test_run_resumes_and_summarise_writes_tables_and_figures(tmp_path):
    calls: list = []
    plan = ex.plan_pairs(["compact:1"], pairs=3)
    seen = []
    rep = ex.run_plan(plan, tmp_path, fake_episode(calls),
                      progress=lambda i, n, e, o: seen.append((i, n, o)))
    assert len(rep.ran) == 6 and not rep.skipped and not rep.failed
    assert seen[-1] == (6, 6, "ran")
    # A second run skips everything; a broken metrics.json is run again, alone.
    (ex.episode_dir(tmp_path, "proposed", "compact:1", 2) / ef.METRICS_FILE).write_text("{broken")
    calls.clear()
    rep = ex.run_plan(plan, tmp_path, fake_episode(calls))
    assert [(e.variant, e.seed) for e in calls] == [("proposed", 2)]
    assert len(rep.skipped) == 5 and len(rep.ran) == 1
    written = ex.summarise(tmp_path, n_boot=300)
    assert set(written) == {"table4.md", "table4.json", "fig4.png", "coverage.png"}
    for p in written.values():
        assert p.exists() and p.stat().st_size > 0
    assert written["fig4.png"].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    t4 = json.loads(written["table4.json"].read_text())
    assert t4["n_pairs"] == 3
    act = next(r for r in t4["rows"] if r["key"] == "activation_ratio")
    assert act["paired"]["mean_diff"] == pytest.approx(0.01)
    assert act["paired"]["wins"] == 3 and act["paired"]["sign_p"] == 0.25  # binomtest(3, 3)
    t90 = next(r for r in t4["rows"] if r["key"] == "t90_s")
    assert t90["censored"] == {"baseline": 3, "proposed": 0}
    assert t90["paired"]["mean_diff"] == pytest.approx(45.0 - 60.0)
    assert "| Normal terminations | 3/3 | 3/3 |" in written["table4.md"].read_text()


def test_failures_are_reported_and_the_rest_still_run(tmp_path):
    calls: list = []
    good = fake_episode(calls)

    def flaky(ep, folder):
        if ep.variant == "proposed" and ep.seed == 1:
            raise RuntimeError("stack never came up")
        if ep.seed == 2 and ep.variant == "baseline":
            return  # writes nothing
        good(ep, folder)

    rep = ex.run_plan(ex.plan_pairs(["compact:1"], pairs=2), tmp_path, flaky)
    assert len(rep.ran) == 2
    assert [(e.variant, e.seed) for e, _ in rep.failed] == [("proposed", 1), ("baseline", 2)]
    assert "stack never came up" in rep.failed[0][1] and "no valid metrics.json" in rep.failed[1][1]
    with pytest.raises(RuntimeError):
        ex.run_plan(ex.plan_pairs(["compact:1"], pairs=1), tmp_path / "x", flaky, keep_going=False)


def test_summarise_variants_writes_table5(tmp_path):
    calls: list = []
    plan = ex.plan_pairs(["compact:1"], pairs=2, arms=("baseline", "proposed", "reduced_gate"))
    ex.run_plan(plan, tmp_path, fake_episode(calls))
    written = ex.summarise_variants(tmp_path, ["proposed", "reduced_gate"], n_boot=200)
    t5 = json.loads(written["table5.json"].read_text())
    assert list(t5["variants"]) == ["baseline", "proposed", "reduced_gate"]
    vs = t5["variants"]["proposed"]["rows"]["activation_ratio"]["vs_baseline"]
    assert vs["mean_diff"] == pytest.approx(0.01)
    assert written["coverage_variants.png"].exists()
