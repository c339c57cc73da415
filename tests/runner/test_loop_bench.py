"""The loop benchmark's arithmetic (services.runner.bench), on a hand-made runtime.json."""

from __future__ import annotations

from services.runner.bench import busy_ms, summarise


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
