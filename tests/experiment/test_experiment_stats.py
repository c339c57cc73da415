"""Paired statistics against hand-computed values."""

from __future__ import annotations

import numpy as np
import pytest

from services.experiment import stats


def run(layout: str, seed: int, **metrics) -> dict:
    base = {"schema": "metrics@1", "end_reason": "window", "normal_termination": True,
            "window_s": 300.0, "meta": {"layout": layout, "seed": seed}}
    return {**base, **metrics}


def test_sign_test_of_eight_wins_and_two_losses_drops_ties():
    d = np.array([1.0] * 8 + [-1.0] * 2 + [0.0])
    out = stats.sign_test(d)
    assert (out["wins"], out["losses"], out["ties"]) == (8, 2, 1)
    # 2 * (C(10,0) + C(10,1) + C(10,2)) / 2^10
    assert out["sign_p"] == 112 / 1024 == 0.109375
    assert stats.sign_test(np.zeros(3))["sign_p"] is None


def test_wilcoxon_exact_and_all_zero():
    # Ranks 1..8, the only negative difference has rank 8: T = 8; 25 of the 256 sign patterns
    # have a negative-rank sum <= 8, so the two-sided exact p is 50 / 256.
    d = np.array([1, 2, 3, 4, 5, 6, 7, -8], np.float64)
    assert stats.wilcoxon_p(d) == pytest.approx(50 / 256, abs=1e-12)
    assert stats.wilcoxon_p(np.zeros(4)) is None
    # Zero differences are dropped (zero_method="wilcox"): same p as without them.
    assert stats.wilcoxon_p(np.append(d, [0.0, 0.0])) == pytest.approx(50 / 256, abs=1e-12)


def test_bootstrap_interval_is_seeded_and_brackets_the_mean():
    d = np.array([0.0, 1.0, 2.0, 5.0])
    a = stats.bootstrap_ci(d, np.random.default_rng(7), 2000)
    b = stats.bootstrap_ci(d, np.random.default_rng(7), 2000)
    assert a == b and a[0] < d.mean() < a[1]
    assert 0.0 <= a[0] and a[1] <= 5.0
    assert stats.bootstrap_ci(np.full(5, 0.25), np.random.default_rng(0), 100) == (0.25, 0.25)


def test_paired_table_rows_by_hand():
    base = [run("L", 1, activation_ratio=0.1, completed_goals=3, t90_s=100.0),
            run("L", 2, activation_ratio=0.2, completed_goals=1, t90_s=None),
            run("L", 3, activation_ratio=0.3, completed_goals=2, t90_s=150.0,
                normal_termination=False, end_reason="timeout")]
    prop = [run("L", 3, activation_ratio=0.5, completed_goals=4, t90_s=None),  # other order
            run("L", 1, activation_ratio=0.2, completed_goals=3, t90_s=90.0),
            run("L", 2, activation_ratio=0.2, completed_goals=2, t90_s=120.0),
            run("L", 9, activation_ratio=0.9)]  # no partner: left out
    t = stats.paired_table(base, prop, n_boot=500)
    assert t["n_pairs"] == 3 and t["unpaired"] == {"baseline": 0, "proposed": 1}
    rows = {r["key"]: r for r in t["rows"]}
    act = rows["activation_ratio"]
    b = act["arms"]["baseline"]
    assert b["mean"] == pytest.approx(0.2) and b["sd"] == pytest.approx(0.1) and b["median"] == 0.2
    pr = act["paired"]
    assert pr["differences"] == pytest.approx([0.1, 0.0, 0.2])
    assert pr["mean_diff"] == pytest.approx(0.1)
    assert (pr["wins"], pr["ties"], pr["losses"]) == (2, 1, 0)
    assert pr["sign_p"] == 0.5  # binomtest(2, 2)
    assert pr["wilcoxon_p"] == pytest.approx(0.5)  # ranks 1, 2 both positive: 2 * 1/4
    nt = rows["normal_termination"]
    assert nt["arms"]["baseline"]["sum"] == 2 and nt["arms"]["proposed"]["sum"] == 3
    t90 = rows["t90_s"]
    assert t90["censored"] == {"baseline": 1, "proposed": 1}
    # baseline (100, 300 censored, 150), proposed (90, 120, 300 censored)
    assert t90["paired"]["differences"] == pytest.approx([-10.0, -180.0, 150.0])
    prec = rows["anchor_precision_final"]
    assert prec["paired"]["n"] == 0 and prec["paired"]["mean_diff"] is None
    md = stats.to_markdown(t)
    assert "| Normal terminations | 2/3 | 3/3 |" in md
    assert "| Winning pairs (proposed > baseline) | 2/3 (ties 1) |" in md
    assert "| Two-sided exact sign test | p = 0.5 |" in md
    assert "1 not reached" in md
    assert stats.to_json(t) == stats.to_json(stats.paired_table(base, prop, n_boot=500))


def test_positional_pairing_needs_equal_lengths():
    a = [{"activation_ratio": 0.1}, {"activation_ratio": 0.2}]
    b = [{"activation_ratio": 0.3}]
    with pytest.raises(ValueError, match="cannot pair 2 runs with 1"):
        stats.paired_table(a, b)
    with pytest.raises(ValueError, match="not a number"):
        stats.row_values([{"coverage_final": "high"}], stats.OUR_ROWS[0])


def test_variants_table_means_and_differences_to_the_baseline():
    runs = {
        "baseline": [run("L", s, activation_ratio=v, coverage_final=0.5)
                     for s, v in [(1, 0.1), (2, 0.3)]],
        "proposed": [run("L", s, activation_ratio=v, coverage_final=0.7)
                     for s, v in [(1, 0.2), (2, 0.6)]],
        "reduced_gate": [run("L", 1, activation_ratio=0.1, coverage_final=0.4)],
    }
    t = stats.variants_table(runs, n_boot=200)
    v = t["variants"]
    assert v["baseline"]["rows"]["activation_ratio"]["mean"] == pytest.approx(0.2)
    vs = v["proposed"]["rows"]["activation_ratio"]["vs_baseline"]
    assert vs["mean_diff"] == pytest.approx(0.2)
    rg = v["reduced_gate"]
    assert rg["pairs_with_baseline"] == 1
    assert rg["rows"]["coverage_final"]["vs_baseline"]["mean_diff"] == pytest.approx(-0.1)
    assert "vs_baseline" not in v["baseline"]["rows"]["coverage_final"]
    md = stats.to_markdown(t)
    assert md.startswith("## Table 5") and "| reduced_gate | 1 |" in md
    with pytest.raises(ValueError, match="baseline variant"):
        stats.variants_table({"proposed": runs["proposed"]})
