"""The exploration benchmark: labels, planning, resume, summaries and the CLI, no real stack."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from services.experiment import benchmark as bm
from services.experiment import experiment as ex
from services.recorder import episode_files as ef
from services.recorder.metrics import METRICS_SCHEMA, time_to_coverage


# ---------------------------------------------------------------------------- helpers
def metrics(**kw) -> dict:
    m = {"schema": METRICS_SCHEMA, "end_reason": "window", "normal_termination": True,
         "complete": True, "window_s": 300.0, "sim_time_s": 300.0, "coverage_final": 0.0,
         "t90_s": None, "goals_issued": 10, "goals_succeeded": 8, "goals_aborted": 1,
         "goals_canceled": 1, "collisions": 0, "degraded_ticks": 0, "path_length_m": 20.0}
    m.update(kw)
    return m


def ticks(end_s: float = 300.0) -> np.ndarray:
    """Sample times every 0.1 s, exact to the decimal (k / 10)."""
    return np.arange(int(round(end_s * 10)) + 1) / 10.0


def stall_curve(flat_ticks: int) -> tuple[np.ndarray, np.ndarray]:
    """0.005/s up to 100 s (0.5), a jump to 0.6 held for ``flat_ticks`` ticks, a jump to 0.65,
    then 0.001/s: no stretch but the plateau lasts 5 s or more without a 0.005 gain."""
    t = ticks()
    k = np.arange(t.size)
    end = 1000 + flat_ticks
    c = np.where(k < 1000, 0.005 * t, np.where(k < end, 0.6, 0.65 + 0.001 * (t - end / 10)))
    return t, c


def rising(final: float = 0.8, end_s: float = 300.0) -> tuple[np.ndarray, np.ndarray]:
    t = ticks(end_s)
    return t, final * t / end_s


# ---------------------------------------------------------------------------- labels
def test_ok_when_t90_is_set():
    t = ticks()
    c = np.minimum(0.95, 0.95 * t / 250.0)
    t90 = time_to_coverage(t, c, 0.9)
    lab = bm.label_episode(metrics(coverage_final=0.95, t90_s=t90), (t, c))
    assert lab.label == "ok"
    assert t90 == pytest.approx(236.8, abs=0.05)
    assert "90 % coverage at 236.8 s" in lab.reason


def test_early_done_below_90_percent():
    t, c = rising(0.82, 200.0)
    m = metrics(end_reason="done", sim_time_s=200.0, coverage_final=0.82)
    lab = bm.label_episode(m, (t, c))
    assert lab.label == "early_done"
    assert "done at 200.0 s with coverage 0.820 < 0.9" in lab.reason


def test_stalled_at_the_60_s_boundary():
    t, c = stall_curve(600)  # 60.0 s on the plateau: stalled (>= 60 s)
    m = metrics(coverage_final=float(c[-1]))
    assert bm.longest_stall(t, c, 300.0) == pytest.approx((60.0, 100.0))
    lab = bm.label_episode(m, (t, c))
    assert lab.label == "stalled"
    assert "for 60.0 s from 100.0 s" in lab.reason
    t, c = stall_curve(599)  # 59.9 s: not a stall, still gaining at the end of the window
    assert bm.longest_stall(t, c, 300.0)[0] == pytest.approx(59.9)
    assert bm.label_episode(metrics(coverage_final=float(c[-1])), (t, c)).label == "window"


def test_no_gain_means_less_than_0_005_absolute():
    t, c = stall_curve(700)
    creep = c.copy()
    plateau = (t >= 100) & (t < 170)
    creep[plateau] += 0.004 * (t[plateau] - 100) / 70  # +0.004 over 70 s: still no gain
    assert bm.label_episode(metrics(), (t, creep)).label == "stalled"
    step = c.copy()
    step[(t >= 135) & (t < 170)] += 0.006  # a 0.006 gain half way: two 35 s stretches
    assert bm.longest_stall(t, step, 300.0)[0] == pytest.approx(35.0)
    assert bm.label_episode(metrics(), (t, step)).label == "window"


def test_the_stall_may_run_to_the_end_of_the_episode():
    t = ticks(250.0)
    c = np.minimum(0.7, 0.7 * t / 180.0)  # flat from 180 s; the window ends at 250 s
    m = metrics(sim_time_s=250.0, coverage_final=0.7)
    # from 178.8 s (0.6961) the best coverage never gains 0.005 again: 71.2 s to the end
    assert bm.longest_stall(t, c, 250.0) == pytest.approx((71.2, 178.8))
    assert bm.label_episode(m, (t, c)).label == "stalled"


def test_aborts_when_more_than_half_of_the_goals_aborted():
    t, c = rising(0.8)
    lab = bm.label_episode(metrics(coverage_final=0.8, goals_issued=12, goals_aborted=7), (t, c))
    assert lab.label == "aborts"
    assert "7 of 12 issued goals aborted" in lab.reason
    half = bm.label_episode(metrics(coverage_final=0.8, goals_issued=12, goals_aborted=6), (t, c))
    assert half.label == "window"  # exactly half is not more than half
    assert bm.label_episode(metrics(goals_issued=0, goals_aborted=0), (t, c)).label == "window"


def test_window_when_still_gaining():
    t, c = rising(0.8)
    lab = bm.label_episode(metrics(coverage_final=0.8), (t, c))
    assert lab.label == "window"
    assert "window ended at 300.0 s with coverage 0.800" in lab.reason
    assert lab.details["longest_stall_s"] == pytest.approx(1.9, abs=0.01)  # 0.005 / (0.8/300)


def test_crashed():
    t = ticks()
    c = np.minimum(0.95, 0.95 * t / 250.0)
    assert bm.label_episode(None, error="RuntimeError: boom").reason == \
        "no valid metrics.json: RuntimeError: boom"
    lab = bm.label_episode(metrics(end_reason="stopped", normal_termination=False), (t, c))
    assert lab.label == "crashed" and "'stopped'" in lab.reason
    # crashed wins over ok: 90 % was reached, but the recording lacks the final ticks
    lab = bm.label_episode(metrics(t90_s=236.8, coverage_final=0.95, complete=False), (t, c))
    assert lab.label == "crashed" and "complete false" in lab.reason


def test_precedence_ok_early_done_stalled_aborts():
    t, c = stall_curve(1000)  # a 100 s plateau ...
    many_aborts = {"goals_issued": 12, "goals_aborted": 10}
    assert bm.label_episode(metrics(t90_s=280.0, **many_aborts), (t, c)).label == "ok"
    done = metrics(end_reason="done", **many_aborts)
    assert bm.label_episode(done, (t, c)).label == "early_done"
    assert bm.label_episode(metrics(**many_aborts), (t, c)).label == "stalled"
    assert bm.LABELS == ("crashed", "ok", "early_done", "stalled", "aborts", "window")


def test_label_params_are_validated():
    assert bm.LabelParams().stall_s == 60.0
    with pytest.raises(ValueError, match="stall_s"):
        bm.LabelParams(stall_s=0)


# ---------------------------------------------------------------------------- planning
def test_suites_and_planning_order(monkeypatch, tmp_path):
    req = bm.resolve_request(suite="smoke", variants="nearest,proposed", known_variants=KNOWN)
    assert req.layouts == ("house:1", "apartment:1", "compact:1")
    assert req.reference == "proposed" and req.episode_seed == 1
    plan = bm.plan_benchmark(req.layouts, req.variants, req.episode_seed)
    assert [(e.layout, e.variant, e.seed) for e in plan[:4]] == [
        ("house:1", "nearest", 1), ("house:1", "proposed", 1),
        ("apartment:1", "nearest", 1), ("apartment:1", "proposed", 1)]
    sdf = tmp_path / "turtlebot3_house" / "model.sdf"
    sdf.parent.mkdir()
    sdf.write_text("<sdf/>")
    monkeypatch.setattr(bm, "TB3_HOUSE", sdf)
    rep = bm.resolve_request(suite="report", known_variants=KNOWN, window="600")
    assert len(rep.layouts) == 31 and rep.layouts[:3] == ("house:1000", "apartment:1000",
                                                          "compact:1000")
    assert rep.layouts[-1] == str(sdf) and rep.variants == bm.DEFAULT_VARIANTS
    assert bm.layout_family(rep.layouts[-1]) == "turtlebot3_house"
    monkeypatch.setattr(bm, "TB3_HOUSE", tmp_path / "absent.sdf")
    tune = bm.resolve_request(suite="tune", known_variants=KNOWN)
    assert len(tune.layouts) == 15 and tune.layouts[-1] == "compact:104"
    assert tune.warnings and "absent" in tune.warnings[0]
    assert bm.parse_seeds("1,3,5-7") == (1, 3, 5, 6, 7)
    fam = bm.resolve_request(families="compact", seeds="4-5", known_variants=KNOWN)
    assert fam.layouts == ("compact:4", "compact:5") and fam.window_s == 600.0


def test_families_match_the_layout_families_and_the_cli_help():
    from services.runner import cli
    from sim_bridge.layouts.families import FAMILIES

    assert bm.FAMILIES == FAMILIES
    assert cli.BENCHMARK_SUITES == ", ".join(bm.SUITES)
    assert cli.BENCHMARK_VARIANTS == ",".join(bm.DEFAULT_VARIANTS)


KNOWN = ("nearest", "explore_lite", "baseline", "proposed", "reduced_gate")

# T90 per (variant, layout); None: never reached 0.9 (coverage 0.8 at the end of the window).
T90 = {"nearest": {"house:1": 100.0, "house:2": 200.0, "house:3": None,
                   "compact:1": 300.0, "compact:2": None},
       "proposed": {"house:1": 80.0, "house:2": 150.0, "house:3": 250.0,
                    "compact:1": 200.0, "compact:2": 400.0}}
T90["baseline"] = T90["nearest"]
WINDOW = 600.0


def fake_episode(calls: list, fail: set = frozenset(), t90s: dict = T90):
    def run(ep: ex.PlannedEpisode, folder: Path) -> None:
        calls.append((ep.variant, ep.layout))
        if ep.layout in fail:
            raise RuntimeError(f"sim could not load {ep.layout}")
        t90 = t90s[ep.variant][ep.layout]
        t = np.arange(0.0, WINDOW + 0.5, 1.0)
        c = (np.minimum(0.95, 0.9 * t / t90) if t90 is not None else 0.8 * t / WINDOW)
        ef.write_coverage_csv(folder / ef.COVERAGE_FILE, t, c)
        k = int(ep.layout.split(":")[1])
        m = metrics(window_s=WINDOW, sim_time_s=WINDOW, coverage_final=float(c[-1]),
                    t90_s=time_to_coverage(t, c, 0.9), collisions=k, path_length_m=10.0 * k,
                    goals_issued=10, goals_aborted=1, activation_ratio=0.01 * k,
                    odom_ate_rmse_m=0.1 * k, ate_rmse_m=None, map_precision=1 - 0.01 * k,
                    map_recall=None, meta={"variant": ep.variant})
        if ep.variant == "proposed":  # the one with SLAM
            m["goal_switches"] = {"anchor": k, "blacklist": 1}
            m.update(ate_rmse_m=0.01 * k, map_recall=0.9)
        ef.write_json(folder / ef.METRICS_FILE, m)

    return run


LAYOUTS = ("house:1", "house:2", "house:3", "compact:1", "compact:2")


def make_benchmark(root: Path, variants=("nearest", "proposed"), fail: set = frozenset()):
    req = bm.resolve_request(layouts=LAYOUTS, variants=",".join(variants), window=WINDOW,
                             known_variants=KNOWN)
    bm.write_plan(root, bm.plan_record(req, []))
    plan = bm.plan_benchmark(req.layouts, req.variants)
    calls: list = []
    done: list = []
    rep = bm.run_benchmark(plan, root, fake_episode(calls, fail),
                           on_done=lambda i, n, e, o, lab: done.append((e.variant, o, lab.label)))
    return plan, rep, calls, done


def test_resume_reruns_only_what_has_no_valid_metrics(tmp_path):
    plan, rep, calls, done = make_benchmark(tmp_path, fail={"compact:2"})
    assert len(calls) == 10 and len(rep.ran) == 8 and len(rep.failed) == 2
    assert done[0] == ("nearest", "ran", "ok") and done[-1] == ("proposed", "failed", "crashed")
    crash = json.loads((ex.episode_dir(tmp_path, "nearest", "compact:2", 1)
                        / bm.LABEL_FILE).read_text())
    assert crash["label"] == "crashed" and crash["failed_run"]
    assert "RuntimeError: sim could not load compact:2" in crash["reason"]
    assert "Traceback" in crash["traceback"]
    m_file = ex.episode_dir(tmp_path, "nearest", "house:3", 1) / ef.METRICS_FILE
    before = m_file.read_bytes()
    lab = json.loads((m_file.parent / bm.LABEL_FILE).read_text())
    assert lab["label"] == "window" and lab["params"]["stall_s"] == 60.0
    calls.clear()
    rep = bm.run_benchmark(plan, tmp_path, fake_episode(calls))
    assert calls == [("nearest", "compact:2"), ("proposed", "compact:2")]
    assert len(rep.skipped) == 8 and len(rep.ran) == 2
    assert m_file.read_bytes() == before  # metrics.json is never modified
    records, pending = bm.collect(tmp_path, bm.read_plan(tmp_path))
    assert len(records) == 10 and not pending


def test_summary_tables_and_comparisons(tmp_path):
    make_benchmark(tmp_path)
    written = bm.summarise_benchmark(tmp_path, n_boot=500)
    assert set(written) == {"benchmark.json", "benchmark.md", "benchmark.png"}  # no Table 4
    assert written["benchmark.png"].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    s = json.loads(written["benchmark.json"].read_text())
    near, prop = s["tables"]["nearest"], s["tables"]["proposed"]
    h = near["house"]
    assert h["episodes"] == 3 and h["ok"] == 2 and h["success_rate"] == pytest.approx(2 / 3)
    assert h["labels"] == {"crashed": 0, "ok": 2, "early_done": 0, "stalled": 0, "aborts": 0,
                           "window": 1}
    assert (h["t90_ok_s"]["median"], h["t90_ok_s"]["q25"], h["t90_ok_s"]["q75"]) == \
        pytest.approx((150.0, 125.0, 175.0))
    # censored: 100, 200, 600 -> median 200, IQR 150 .. 400 (the 75th involves the window)
    hc = h["t90_censored_s"]
    assert (hc["median"], hc["q25"], hc["q75"]) == pytest.approx((200.0, 150.0, 400.0))
    assert hc["lower_bound"] == {"q25": False, "median": False, "q75": True}
    a = near["all"]
    assert a["success_rate"] == pytest.approx(3 / 5)
    assert a["t90_ok_s"]["median"] == pytest.approx(200.0)
    assert a["t90_censored_s"]["median"] == pytest.approx(300.0)  # 100 200 300 600 600
    assert a["coverage_min"] == pytest.approx(0.8)
    assert a["collisions_sum"] == 1 + 2 + 3 + 1 + 2
    assert a["path_length_mean_m"] == pytest.approx(10.0 * 9 / 5)
    assert a["goals_issued_mean"] == 10 and a["goal_switches_mean"] is None
    assert prop["all"]["success_rate"] == 1.0
    assert prop["all"]["t90_ok_s"]["median"] == pytest.approx(200.0)  # 80 150 200 250 400
    assert prop["all"]["goal_switches_mean"] == pytest.approx((9 + 5) / 5)
    # Localization (k = 1 2 3 1 2 over the layouts): SLAM's only where it ran.
    assert a["slam_runs"] == 0 and a["ate_rmse_median_m"] is None and a["ate_rmse_max_m"] is None
    assert (a["odom_ate_rmse_median_m"], a["odom_ate_rmse_max_m"]) == pytest.approx((0.2, 0.3))
    assert a["map_recall_mean"] is None
    p = prop["all"]
    assert p["slam_runs"] == 5
    assert (p["ate_rmse_median_m"], p["ate_rmse_max_m"]) == pytest.approx((0.02, 0.03))
    assert (p["map_precision_mean"], p["map_precision_min"]) == pytest.approx((0.982, 0.97))
    assert (p["map_recall_mean"], p["map_recall_min"]) == pytest.approx((0.9, 0.9))
    row = next(e for e in s["episodes"] if (e["variant"], e["layout"]) == ("proposed", "house-3"))
    assert (row["ate_rmse_m"], row["odom_ate_rmse_m"], row["rpe_trans_m"]) == pytest.approx(
        (0.03, 0.3, None))
    comp = next(c for c in s["comparisons"] if c["family"] == "all")
    assert (comp["a"], comp["b"], comp["n_pairs"]) == ("nearest", "proposed", 5)
    assert (comp["b_faster"], comp["a_faster"], comp["ties"]) == (5, 0, 0)
    assert comp["sign_p"] == pytest.approx(0.0625)  # 2 * 0.5 ** 5
    ta = np.array([300, 600, 100, 200, 600.0])  # compact-1, compact-2, house-1, -2, -3
    tb = np.array([200, 400, 80, 150, 250.0])
    assert comp["t90_ratio_geomean"] == pytest.approx(math.exp(np.log(tb / ta).mean()))
    lo, hi = comp["t90_ratio_ci95"]
    assert lo <= comp["t90_ratio_geomean"] <= hi < 1
    assert comp["coverage_diff_mean"] == pytest.approx((0.95 - 0.8) * 2 / 5)
    assert {c["family"] for c in s["comparisons"]} == {"all", "house", "compact"}
    md = written["benchmark.md"].read_text()
    assert "| nearest | house | 3 | 2/3 (67 %) | 0 | 2 | 0 | 0 | 0 | 1 |" in md
    assert "| 150 [125, 175] (n=2) | 200 [150, ≥400] |" in md
    assert "| house-3 | house | nearest | `window` | 0.8 |" in md
    assert "| 0.02 / 0.03 (n=5) | 0.2 / 0.3 | 0.982 / 0.97 | 0.9 / 0.9 |" in md
    assert "| n/a / n/a (n=0) | 0.2 / 0.3 | 0.982 / 0.97 | n/a / n/a |" in md
    assert "| 0.03 | 0.3 | 0.97 / 0.9 |" in md  # proposed on house-3
    assert md.index("## Paired comparisons") < md.index("## Episodes")


def test_a_plan_reference_outside_the_chosen_variants_falls_back_to_the_last(tmp_path):
    make_benchmark(tmp_path)  # its plan names nearest and proposed, reference proposed
    s = json.loads(bm.summarise_benchmark(tmp_path, variants=["nearest"], n_boot=100)[
        "benchmark.json"].read_text())
    assert s["reference"] == "nearest" and list(s["tables"]) == ["nearest"]
    with pytest.raises(ValueError, match="reference 'proposed' is not one of"):
        bm.summarise_benchmark(tmp_path, variants=["nearest"], reference="proposed")


def test_table4_when_baseline_and_proposed_ran(tmp_path):
    make_benchmark(tmp_path, variants=("baseline", "proposed"), fail={"compact:2"})
    written = bm.summarise_benchmark(tmp_path, n_boot=300)
    assert {"table4.md", "table4.json", "fig4.png"} <= set(written)
    t4 = json.loads(written["table4.json"].read_text())
    assert t4["n_pairs"] == 4  # experiment.summarise reads the benchmark's folders
    md = written["benchmark.md"].read_text()
    assert "## Table 4 (experiment.summarise): baseline vs proposed, 4 pairs" in md
    assert "| compact-2 | compact | baseline | `crashed` |" in md


# ---------------------------------------------------------------------------- CLI
@pytest.fixture
def no_stack(monkeypatch):
    from services.runner import episode

    def boom(*a, **k):
        raise AssertionError("a stack was started")

    monkeypatch.setattr(episode, "start_stack", boom)
    monkeypatch.setattr(episode, "run_episode", boom)


@pytest.mark.parametrize("argv, message", [
    (["--suite", "nightly"], "error: unknown suite 'nightly'; choose one of report, tune, smoke"),
    (["--suite", "smoke", "--variants", "nearest,warp"], "error: unknown variant 'warp'"),
    (["--families", "house", "--seeds", "10-x"], "error: malformed --seeds '10-x'"),
    (["--families", "house", "--seeds", "9-3"], "error: malformed --seeds '9-3'"),
    (["--suite", "smoke", "--window", "0"], "error: --window must be > 0 sim seconds, got '0'"),
    (["--suite", "smoke", "--window", "-5"], "error: --window must be > 0"),
    (["--suite", "smoke", "--families", "house"], "error: give --suite or --families"),
    (["--families", "castle", "--seeds", "1"], "error: unknown family 'castle'"),
    (["--suite", "smoke", "--reference", "baseline", "--variants", "nearest,proposed"],
     "error: --reference 'baseline' is not one of the variants"),
    (["--suite", "smoke", "--port", "80"], "error: --port must be in 1024.."),
    ([], "error: nothing to run"),
])
def test_cli_argument_errors(argv, message, tmp_path, capsys, no_stack):
    from shared.cli import main

    assert main(["benchmark", *argv, "--out", str(tmp_path / "b")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(message) and "\n" not in err and "Traceback" not in err
    assert not (tmp_path / "b").exists()


def test_cli_summarise_only(tmp_path, capsys, no_stack):
    from shared.cli import main

    make_benchmark(tmp_path)
    (tmp_path / "benchmark.md").unlink(missing_ok=True)
    assert main(["benchmark", "--summarise-only", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "nearest: 3/5 ok (ok 3, window 2)" in out and (tmp_path / "benchmark.md").exists()
    assert main(["benchmark", "--summarise-only", "--out", str(tmp_path / "none")]) == 2


def test_variants_that_differ_in_the_scheduler_only_share_a_stack():
    from services.runner.cli import stack_groups
    from shared import config as cfg

    names = ["nearest", "explore_lite", "baseline", "proposed", "reduced_gate", "no_gate"]
    groups = stack_groups({v: cfg.load(None, v) for v in names})
    assert groups == {"nearest": "nearest", "explore_lite": "nearest", "baseline": "nearest",
                      "proposed": "nearest", "reduced_gate": "reduced_gate", "no_gate": "no_gate"}


def test_cli_runs_one_stack_for_the_strategies_and_resumes(tmp_path, monkeypatch, capsys, free_port):
    """The CLI with the stack and episode faked: the strategies share one stack (each reset
    carries its variant's configuration), the user's --set in every episode, sim/rgbd left out
    of the log, a crash restarts the stack."""
    from services.runner import episode
    from shared import supervisor
    from shared.cli import main

    starts: list = []
    stops: list = []
    episodes: list = []
    crashed: list = []

    def start_stack(conf, run_dir, timeout_s=60.0, out_root=None):
        assert out_root == out  # its services write episodes only into the benchmark's folder
        starts.append((conf.variant, conf["bus"].router_listen, Path(run_dir)))
        return []

    def run_episode(conf, folder, *, attach=None, progress=True, **kw):
        run = conf["run"]
        episodes.append((conf.variant, run.family, attach, conf["bus"].connect,
                         run.lockstep_timeout_s, conf["recorder"].log_params.exclude_topics))
        if run.family == "apartment" and conf.variant == "proposed" and not crashed:
            crashed.append(folder)
            raise RuntimeError("the sim fell over")
        layout = f"{run.family}:{run.layout_seed}"
        fake = fake_episode([], t90s={"nearest": {layout: 100.0}, "proposed": {layout: 90.0}})
        fake(ex.PlannedEpisode(conf.variant, layout, run.seed, 0), Path(folder))

    monkeypatch.setattr(episode, "start_stack", start_stack)
    monkeypatch.setattr(episode, "run_episode", run_episode)
    monkeypatch.setattr(supervisor, "stop", lambda d, *a, **k: stops.append(Path(d)) or True)
    monkeypatch.setattr(supervisor, "is_up", lambda d: False)
    monkeypatch.setattr(bm, "TB3_HOUSE", tmp_path / "absent.sdf")
    conf_file = tmp_path / "empty.yaml"
    conf_file.write_text("{}\n")
    out = tmp_path / "bench"
    argv = ["benchmark", "--config", str(conf_file), "--suite", "smoke", "--variants",
            "nearest,proposed", "--window", "30", "--out", str(out), "--port", str(free_port),
            "--set", "run.lockstep_timeout_s=2", "--quiet"]
    assert main(argv) == 1  # one crashed episode
    port = [f"tcp/127.0.0.1:{free_port}"]
    assert [(v, ports) for v, ports, _ in starts] == [
        ("nearest", port), ("nearest", port)]  # restarted after the crash
    assert starts[0][2] == out / "stacks" / "nearest"
    assert len(episodes) == 6
    assert [e[0] for e in episodes[:2]] == ["nearest", "proposed"]
    assert all(e[2] == out / "stacks" / "nearest" and e[3] == port for e in episodes)
    assert all(e[4] == 2 and e[5] == ("sim/rgbd",) for e in episodes)
    assert stops == [out / "stacks" / "nearest"] * 2
    s = json.loads((out / "benchmark.json").read_text())
    assert s["tables"]["proposed"]["all"]["labels"]["crashed"] == 1
    assert s["window_s"] == 30.0
    md = (out / "benchmark.md").read_text()
    assert "| apartment-1 | apartment | proposed | `crashed` |" in md
    assert "RuntimeError: the sim fell over" in md
    # Resuming runs only the crashed episode, and a different window is refused.
    starts.clear()
    episodes.clear()
    assert main(argv) == 0
    assert [(e[0], e[1]) for e in episodes] == [("proposed", "apartment")]
    assert [s[0] for s in starts] == ["nearest"]
    capsys.readouterr()
    assert main([*argv[:-1], "--window", "60"]) == 2
    assert "holds a benchmark with window 30.0" in capsys.readouterr().err


def record(variant: str, layout: str, t90: float | None, family: str = "house") -> bm.EpisodeRecord:
    m = metrics(t90_s=t90, coverage_final=0.95 if t90 is not None else 0.5)
    return bm.EpisodeRecord(variant, layout, family, 1, Path("."), m, None, bm.Label("ok", ""))


def test_faster_of_takes_each_pairs_faster_episode_and_drops_incomplete_pairs():
    recs = [record("baseline", "house-1", 100.0), record("proposed", "house-1", 80.0),
            record("baseline", "house-2", 90.0), record("proposed", "house-2", None),  # 300 s
            record("baseline", "house-3", 70.0), record("proposed", "house-3", 70.0),
            record("baseline", "house-4", 50.0)]  # no proposed: no pair
    best = bm.faster_of(recs, ("baseline", "proposed"), 300.0)
    name = "faster of baseline, proposed"
    assert [(r.variant, r.layout, r.metrics["t90_s"]) for r in best] == [
        (name, "house-1", 80.0), (name, "house-2", 90.0), (name, "house-3", 70.0)]
    assert best[2].metrics is recs[4].metrics  # the tie goes to the one listed first
    assert recs[0].variant == "baseline"  # the records themselves are left as they were


def test_the_faster_of_two_arms_is_compared_with_every_other_one():
    recs = [record("baseline", "house-1", 100.0), record("proposed", "house-1", 80.0),
            record("rooms", "house-1", 40.0),
            record("baseline", "house-2", 90.0), record("proposed", "house-2", 120.0),
            record("rooms", "house-2", 135.0),
            record("baseline", "house-3", 200.0), record("proposed", "house-3", 100.0),
            record("rooms", "house-3", 50.0)]
    s = bm.summarise_records(recs, variants=["baseline", "proposed", "rooms"], families=["house"],
                             window_s=300.0, reference="rooms", n_boot=200,
                             faster=("baseline", "proposed"))
    assert s["faster_of"] == ["baseline", "proposed"]
    comp = next(c for c in s["comparisons"] if c["a"] == "faster of baseline, proposed")
    assert (comp["b"], comp["n_pairs"], comp["b_faster"], comp["a_faster"]) == ("rooms", 3, 2, 1)
    # per pair rooms / faster: 40 / 80, 135 / 90, 50 / 100 -> 0.5, 1.5, 0.5
    assert comp["t90_ratio_median"] == pytest.approx(0.5)
    assert comp["t90_ratio_geomean"] == pytest.approx((0.5 * 1.5 * 0.5) ** (1 / 3))
    assert [c["a"] for c in s["comparisons"]].count("faster of baseline, proposed") == 1
    even = bm.summarise_records(recs[3:], variants=["baseline", "proposed", "rooms"],
                                families=["house"], window_s=300.0, reference="rooms", n_boot=200,
                                faster=("baseline", "proposed"))
    two = next(c for c in even["comparisons"] if c["a"] == "faster of baseline, proposed")
    assert two["t90_ratio_median"] == pytest.approx((1.5 + 0.5) / 2)  # 135 / 90, 50 / 100
    with pytest.raises(ValueError, match="two or more of the variants"):
        bm.summarise_records(recs, variants=["baseline", "proposed", "rooms"], families=["house"],
                             window_s=300.0, reference="rooms", faster=("baseline", "nearest"))
    md = bm.to_markdown(s)
    assert "| faster of baseline, proposed | rooms | **all** | 3 | 2 / 1 / 0 |" in md
