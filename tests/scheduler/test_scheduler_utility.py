from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from services.scheduler.utility import (
    UtilityParams,
    anchor_attraction,
    choose_target,
    exceeds_by_ratio,
    explore_lite_cost,
    frontier_utility,
    information_gain,
    normalise_by_max,
    score_candidates,
)
from shared.grid import GridSpec

P = UtilityParams()


def test_information_gain_counts_unknown_cells_in_the_disc():
    spec = GridSpec((0.0, 0.0), 1.0, (11, 11))
    unknown = np.ones((11, 11), bool)
    goals = np.array([[5, 5], [5, 5], [0, 0], [5, 5]])
    radii = (1.0, 1.5, 1.0)
    got = [information_gain(unknown, spec, goals[i : i + 1], r)[0] for i, r in enumerate(radii)]
    # r = 1: the cross of 5 cells; r = 1.5: the 3 x 3 square (corners at sqrt 2); at the grid
    # corner the cross keeps 3 cells.
    assert got == [5.0, 9.0, 3.0]
    unknown[5, 6] = False
    assert information_gain(unknown, spec, goals[3:], 1.0)[0] == 4.0


def test_information_gain_matches_a_brute_force_count_in_m2():
    rng = np.random.default_rng(0)
    spec = GridSpec((0.0, 0.0), 0.05, (120, 90))
    unknown = rng.random(spec.shape) < 0.4
    goals = np.array([[60, 45], [3, 80], [119, 0], [30, 10]])
    radius = P.sensor_radius_m / 2
    rr, cc = np.mgrid[0 : spec.rows, 0 : spec.cols]
    expected = []
    for r, c in goals:
        disc = (rr - r) ** 2 + (cc - c) ** 2 <= (radius / spec.resolution_m) ** 2
        expected.append((unknown & disc).sum() * spec.resolution_m**2)
    np.testing.assert_allclose(information_gain(unknown, spec, goals, radius), expected)


def test_eq14_is_the_best_active_anchor_by_hand():
    tau = P.tau_d_m
    goal = np.array([[0.0, 0.0]])
    q1, q2 = 0.7, 0.9
    # Every anchor given is active (the anchors' own flag picks them; see the service test).
    anchors = np.array([[1.0, 0.0, q1], [0.0, 3.0, q2]])
    expected = max(q1 * math.exp(-1.0 / tau), q2 * math.exp(-3.0 / tau))
    got = anchor_attraction(goal, anchors, tau)
    assert got[0] == pytest.approx(expected)
    # A low confidence is no reason to drop a given anchor: activity is not decided here.
    low = np.array([[0.0, 0.0, 0.1]])
    assert anchor_attraction(goal, low, tau)[0] == pytest.approx(0.1)
    assert anchor_attraction(goal, np.zeros((0, 3)), tau).tolist() == [0.0]


def test_eq13_by_hand():
    u = frontier_utility(np.array([0.8]), np.array([0.4]), np.array([0.5]), 1.0, 0.5, 3.0)
    assert u[0] == pytest.approx(0.8 - 0.2 + 1.5)


def test_normalisation_handles_single_and_zero_candidates():
    np.testing.assert_allclose(normalise_by_max(np.array([2.0, 4.0, 0.0])), [0.5, 1.0, 0.0])
    assert normalise_by_max(np.array([3.0])).tolist() == [1.0]
    assert normalise_by_max(np.array([0.0, 0.0])).tolist() == [0.0, 0.0]
    assert normalise_by_max(np.zeros(0)).shape == (0,)


def test_ratio_rule_on_both_sides_of_its_edge_for_any_sign():
    r, floor = P.retain_ratio, P.ratio_floor
    assert exceeds_by_ratio(1.0 * r, 1.0, r, floor)
    assert not exceeds_by_ratio(1.0 * r - 1e-6, 1.0, r, floor)
    # Negative reference: the same margin above it, not ratio * reference (which is lower).
    margin = (r - 1.0) * 1.0
    assert exceeds_by_ratio(-1.0 + margin, -1.0, r, floor)
    assert not exceeds_by_ratio(-1.0 + margin - 1e-6, -1.0, r, floor)
    assert not exceeds_by_ratio(r * -1.0, -1.0, r, floor)
    # Zero reference: the floor sets the margin.
    assert exceeds_by_ratio((r - 1.0) * floor, 0.0, r, floor)
    assert not exceeds_by_ratio((r - 1.0) * floor - 1e-9, 0.0, r, floor)


def two_candidates(info, cost, anchor, params=P):
    return score_candidates(
        np.array(info, float), np.array(cost, float), np.ones(2), np.array(anchor, float), params
    )


def test_retain_rule_keeps_an_anchor_target_only_above_the_ratio():
    # Candidate 0: I_n = 1, C_n = 0.5; candidate 1: I_n = 0.5, C_n = 1, and an anchor a.
    u_ref = P.lambda_info * 1.0 - P.lambda_cost * 0.5
    u_geo_1 = P.lambda_info * 0.5 - P.lambda_cost * 1.0
    edge = (P.retain_ratio * u_ref - u_geo_1) / P.lambda_anchor
    above = two_candidates([2.0, 1.0], [5.0, 10.0], [0.0, edge + 0.01])
    assert choose_target(above, P) == (1, 0, "anchor_bonus_retained")
    below = two_candidates([2.0, 1.0], [5.0, 10.0], [0.0, edge - 0.01])
    assert below.utility[1] > below.utility[0]  # the anchor did make it the argmax
    assert choose_target(below, P) == (0, 0, "anchor_bonus_below_retain_ratio")
    assert below.utility_geo[0] == pytest.approx(u_ref)


def test_retain_rule_with_negative_utilities():
    # No information anywhere: I_n = 0; C_n = 0.5 and 1, so U_ref = -0.25 (candidate 0).
    u_ref = -P.lambda_cost * 0.5
    u_geo_1 = -P.lambda_cost * 1.0
    edge = (u_ref + (P.retain_ratio - 1.0) * abs(u_ref) - u_geo_1) / P.lambda_anchor
    # Half the margin: above U_ref and above the naive U >= 1.2 U_ref, below the sound edge.
    a = (u_ref + 0.5 * (P.retain_ratio - 1.0) * abs(u_ref) - u_geo_1) / P.lambda_anchor
    t = two_candidates([0.0, 0.0], [1.0, 2.0], [0.0, a])
    assert t.utility[1] >= P.retain_ratio * u_ref and t.utility[1] > t.utility[0]
    assert choose_target(t, P)[2] == "anchor_bonus_below_retain_ratio"
    t = two_candidates([0.0, 0.0], [1.0, 2.0], [0.0, edge + 0.001])
    assert choose_target(t, P) == (1, 0, "anchor_bonus_retained")


def test_active_anchor_breaks_a_tie_between_equal_frontiers_and_none_does_not():
    goals = np.array([[0.0, 0.0], [4.0, 0.0]])
    for anchors, winner in ((np.array([[4.2, 0.0, 0.9]]), 1), (np.zeros((0, 3)), 0)):
        a = anchor_attraction(goals, anchors, P.tau_d_m)
        t = two_candidates([10.0, 10.0], [3.0, 3.0], a)
        assert choose_target(t, P)[0] == winner, anchors


def test_utility_strategy_ignores_anchors():
    p = dataclasses.replace(P, strategy="utility")
    t = two_candidates([10.0, 10.0], [3.0, 3.0], [0.0, 1.0], p)
    np.testing.assert_allclose(t.utility, t.utility_geo)
    assert choose_target(t, p) == (0, 0, "geometric")


def test_nearest_and_explore_lite_scores_by_hand():
    cost, size = np.array([2.0, 5.0]), np.array([1.0, 12.0])
    near = dataclasses.replace(P, strategy="nearest")
    t = score_candidates(np.array([1.0, 9.0]), cost, size, np.zeros(2), near)
    assert choose_target(t, near)[0] == 0
    lite = dataclasses.replace(P, strategy="explore_lite")
    # 3.0 * 2 - 1.0 * 1 = 5 against 3.0 * 5 - 1.0 * 12 = 3: the big far frontier is cheaper.
    hand = P.potential_scale * cost - P.gain_scale * size
    np.testing.assert_allclose(explore_lite_cost(cost, size, P.potential_scale, P.gain_scale), hand)
    t = score_candidates(np.array([1.0, 9.0]), cost, size, np.zeros(2), lite)
    assert choose_target(t, lite)[0] == int(np.argmin(hand)) == 1


def test_bad_parameters_and_anchors_raise():
    with pytest.raises(ValueError, match="strategy"):
        UtilityParams(strategy="greedy")
    with pytest.raises(ValueError, match="anchors"):
        anchor_attraction(np.zeros((1, 2)), np.zeros((2, 2)), 2.0)
    with pytest.raises(ValueError, match="non-finite"):
        anchor_attraction(np.zeros((1, 2)), np.array([[0.0, np.nan, 0.9]]), 2.0)
    with pytest.raises(ValueError, match="at least one"):
        choose_target(score_candidates(*(np.zeros(0) for _ in range(4)), P), P)
