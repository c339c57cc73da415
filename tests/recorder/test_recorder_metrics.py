"""The episode metrics core against hand-computed values."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.recorder.metrics import (
    EpisodeMetrics,
    GroundTruth,
    MetricsParams,
    count_free,
    covered_cells,
    inside_cells,
    match_anchors,
    path_length,
    reachable_lookup,
    threshold_key,
    time_to_coverage,
    wire_active_cells,
)
from services.scheduler.frontiers import FrontierParams
from shared import codec
from shared.grid import GridSpec

GT_SPEC = GridSpec((0.0, 0.0), 0.1, (10, 10))


def crafted_truth(doorways=((0.0, 0.0), (3.0, 0.0), (6.0, 0.0))) -> GroundTruth:
    """A 6 x 6 block of reachable cells: centres x, y in {0.25, 0.35, ..., 0.75}."""
    reach = np.zeros(GT_SPEC.shape, np.uint8)
    reach[2:8, 2:8] = 1
    return GroundTruth.of(GT_SPEC, reach, np.array(doorways, np.float64))


# A finer map grid with another origin: a ground-truth centre (x, y) falls in map cell
# col = floor((x + 0.21) / 0.05), row = floor((y - 0.08) / 0.05), never on a cell edge.
MAP_SPEC = GridSpec((-0.21, 0.08), 0.05, (30, 30))


def crafted_map() -> np.ndarray:
    free = FrontierParams().free_threshold
    m = np.full(MAP_SPEC.shape, -1, np.int8)
    m[:, :14] = 0  # x < 0.49: the reachable columns x = 0.25, 0.35, 0.45 -> 18 cells
    m[3, :] = 60  # the reachable row y = 0.25 is not free -> 15 cells
    m[5, 9] = free  # (0.25, 0.35) exactly at the threshold still counts
    m[7, 11] = free + 1  # (0.35, 0.45) just above it does not -> 14 cells
    return m


def test_coverage_resamples_the_map_by_world_coordinates():
    gt = crafted_truth()
    lookup = reachable_lookup(gt, MAP_SPEC)
    assert lookup.shape == (36,) and (lookup >= 0).all()
    em = EpisodeMetrics(gt)
    em.on_occupancy(0, 0.0, np.full(MAP_SPEC.shape, -1, np.int8), MAP_SPEC)
    em.on_occupancy(1, 0.1, crafted_map(), MAP_SPEC)
    t, c = em.curve()
    np.testing.assert_array_equal(t, [0.0, 0.1])
    np.testing.assert_array_equal(c, [0.0, 14 / 36])
    out = em.final("window")
    assert out["coverage_final"] == 14 / 36
    assert out["reachable_cells"] == 36
    assert math.isclose(out["covered_area_m2"], 14 * 0.01)


def test_reachable_cells_outside_the_map_count_but_never_cover():
    gt = crafted_truth()
    # A map of only the left half of the world: x in [0, 0.5), all known free.
    half = GridSpec((0.0, 0.0), 0.05, (20, 10))
    lookup = reachable_lookup(gt, half)
    assert (lookup < 0).sum() == 18
    em = EpisodeMetrics(gt)
    em.on_occupancy(0, 0.0, np.zeros(half.shape, np.int8), half)
    assert em.final()["coverage_final"] == 0.5


def test_time_to_coverage_interpolates_between_the_samples_around_the_threshold():
    t = np.array([0.0, 1.0, 2.0, 3.0])
    c = np.array([0.0, 0.4, 0.85, 0.95])
    assert time_to_coverage(t, c, 0.9) == pytest.approx(2.5)
    assert time_to_coverage(t, c, 0.5) == pytest.approx(1.0 + 0.1 / 0.45)
    assert time_to_coverage(t, c, 0.95) == pytest.approx(3.0)
    assert time_to_coverage(t, c, 0.96) is None
    assert time_to_coverage(t + 5.0, c + 0.6, 0.5) == 5.0  # reached by the first sample
    assert threshold_key(0.9) == "t90_s" and threshold_key(0.95) == "t95_s"


def test_path_length_of_a_square_and_duplicates_ignored():
    assert path_length(np.array([[0, 0], [1, 0], [1, 1], [0, 1], [0, 0]])) == 4.0
    em = EpisodeMetrics(crafted_truth())
    corners = [(0, 0), (1, 0), (1, 1), (0, 1), (0, 0)]
    for k, (x, y) in enumerate(corners):
        assert em.on_frame(k, 0.1 * k, np.array([x, y, 0.0]), collisions=k // 3, degraded=k == 2,
                           camera_tick=k % 2 == 0)
    assert not em.on_frame(2, 0.2, np.array([5.0, 5.0, 0.0]), 0, False, False)  # duplicate tick
    out = em.final("done")
    assert out["path_length_m"] == 4.0
    assert out["collisions"] == 1 and out["degraded_ticks"] == 1
    assert out["ticks"] == 5 and out["final_tick"] == 4 and out["normal_termination"]
    cut = em.final("timeout", final_tick=2)  # the cut keeps frames 0..2: 2 m
    assert cut["path_length_m"] == 2.0 and cut["ticks"] == 3 and not cut["normal_termination"]


def test_anchor_precision_recall_with_a_far_false_positive_and_a_doorway_claimed_twice():
    doors = np.array([[0.0, 0.0], [3.0, 0.0], [6.0, 0.0]])
    anchors = np.array([[0.1, 0.0], [-0.2, 0.1], [3.3, 0.2], [10.0, 10.0], [6.0, 0.0]])
    active = np.array([True, True, True, True, False])
    radius = MetricsParams().anchor_match_radius_m
    m = match_anchors(anchors[active], doors, radius)
    assert (m.matched, m.anchors, m.doorways) == (2, 4, 3)
    assert m.precision == 0.5 and m.recall == pytest.approx(2 / 3)
    assert sorted(map(tuple, m.pairs.tolist())) == [(0, 0), (2, 1)]  # the nearer claimant wins


def test_anchor_matching_maximises_matches_not_greedy_nearest():
    # Anchor a sits between doorways B and C; anchor d reaches only B. Greedy a->B leaves d
    # unmatched; the optimal assignment matches both.
    doors = np.array([[1.0, 0.0], [1.9, 0.0]])
    anchors = np.array([[1.45, 0.0], [0.6, 0.0]])
    m = match_anchors(anchors, doors, MetricsParams().anchor_match_radius_m)
    assert m.matched == 2
    assert match_anchors(np.zeros((0, 2)), doors, 0.5).precision is None
    assert match_anchors(anchors, np.zeros((0, 2)), 0.5).recall is None


def test_anchor_time_average_uses_camera_ticks_only():
    em = EpisodeMetrics(crafted_truth())
    one = np.array([[0.0, 0.1]])
    two = np.array([[0.0, 0.1], [10.0, 10.0]])
    three = np.array([[0.0, 0.1], [3.0, 0.1], [6.0, 0.0]])
    states = [one, three, two, three]  # ticks 0..3; camera ticks 0 and 2
    for k, p in enumerate(states):
        em.on_frame(k, 0.1 * k, np.zeros(3), 0, False, camera_tick=k % 2 == 0)
        em.on_anchors(k, p, np.ones(len(p), bool))
    out = em.final("window")
    # tick 0: P 1/1, R 1/3; tick 2: P 1/2, R 1/3; the last state (tick 3): P 3/3, R 3/3
    assert out["anchor_precision_mean"] == pytest.approx(0.75)
    assert out["anchor_recall_mean"] == pytest.approx(1 / 3)
    assert out["anchor_precision_final"] == 1.0 and out["anchor_recall_final"] == 1.0
    assert out["anchors_active_final"] == 3 and out["doorways"] == 3


def test_activation_observations_updates_and_goals():
    em = EpisodeMetrics(crafted_truth())
    for k, (active, updates) in enumerate([(5, 4), (12, 7), (3, 0)]):
        g = np.zeros((10, 10), np.uint8)
        g.flat[:active] = 1  # level 1 = support 1/255, above the epsilon
        em.on_semantic(k, active, updates, g, 1 / 255)
        em.on_observations(k, [2, 0, 1][k], camera_tick=True)
        em.on_nav_status(k, succeeded_total=k, aborted_total=1, canceled_total=0)
        em.on_goal(k, "goal" if k < 2 else "done", goal_id=[1, 2, 2][k])
    out = em.final("window")
    assert out["activation_ratio"] == 0.12 and out["activation_ratio_wire"] == 0.12
    assert out["max_active_cells"] == 12 and out["semantic_grid_cells"] == 100
    assert out["semantic_updates"] == 11 and out["verified_observations"] == 3
    assert out["goals_succeeded"] == out["completed_goals"] == 2 and out["goals_aborted"] == 1
    assert out["goals_issued"] == 2
    assert em.final("window", final_tick=0)["activation_ratio"] == 0.05


def test_goal_switches_are_counted_once_per_new_goal_by_reason():
    em = EpisodeMetrics(crafted_truth())
    decisions = [("goal", 1, "new_goal:initial|geometric"), ("goal", 1, "hold|geometric"),
                 ("goal", 2, "hysteresis_switch|geometric"), ("goal", 2, "hold|geometric"),
                 ("goal", 3, "new_goal:vanished|nearest"), ("goal", 4, "new_goal:succeeded"),
                 ("goal", 5, "new_goal:no_progress"), ("goal", 6, "new_goal:vanished"),
                 ("done", -1, "done")]
    for k, (state, gid, reason) in enumerate(decisions):
        em.on_goal(k, state, gid, reason)
    out = em.final("done")
    assert out["goal_switches"] == {"better_goal": 1, "frontier_gone": 2, "no_progress": 1}
    assert out["goals_issued"] == 6
    assert em.final("done", final_tick=3)["goal_switches"] == {
        "better_goal": 1, "frontier_gone": 0, "no_progress": 0}


def test_ground_truth_from_the_sims_payload_and_bad_input():
    reach = np.zeros(GT_SPEC.shape, np.uint8)
    reach[1, 1] = 1
    payload = codec.unpack(codec.pack({
        "episode": "e", "spec": GT_SPEC.to_dict(), "reachable": reach,
        "occupied": np.zeros(GT_SPEC.shape, np.uint8), "doorway_centres_xy": np.zeros((2, 2)),
        "doorway_widths_m": np.ones(2), "doorway_directions_rad": np.zeros(2),
        "doorway_styles": ["open", "framed"]}))
    gt = GroundTruth.from_payload(payload)
    assert gt.reachable_cells == 1 and gt.doorway_centres_xy.shape == (2, 2)
    with pytest.raises(ValueError, match="reachable has shape"):
        GroundTruth.of(GT_SPEC, np.zeros((3, 3)), np.zeros((0, 2)))
    with pytest.raises(ValueError, match="lacks 'spec'"):
        GroundTruth.from_payload({"reachable": reach, "doorway_centres_xy": []})
    with pytest.raises(ValueError, match="coverage_thresholds"):
        MetricsParams(coverage_thresholds=(0.9, 0.5))
    em = EpisodeMetrics(gt)
    with pytest.raises(ValueError, match="its spec says"):
        em.on_occupancy(0, 0.0, np.zeros((3, 3), np.int8), MAP_SPEC)


def test_episode_problems_name_each_way_an_episode_is_not_clean():
    from services.recorder.metrics import episode_problems, log_gaps

    clean = {"normal_termination": True, "end_reason": "window", "final_tick": 99, "ticks": 100,
             "degraded_ticks": 3}
    sim = {"tick": 99, "degraded_ticks": 3}
    assert episode_problems(clean, {}, log_gaps(clean, sim), max_degraded=3) == []
    assert log_gaps(clean, sim) == [] and log_gaps(clean, None) == []
    assert episode_problems(clean, {}, log_gaps(clean, sim), max_degraded=2) == [
        "3 degraded ticks, above run.max_degraded_ticks 2"]
    holed = {**clean, "ticks": 97, "normal_termination": False, "end_reason": "interrupted"}
    gaps = log_gaps(holed, {"tick": 99, "degraded_ticks": 7})
    assert episode_problems(holed, {"map/occupancy": 95}, gaps, 50) == [
        "ended by interrupted, not by its window or done",
        "never reached the final tick: map/occupancy (last 95)",
        "the log holds 97 frames up to tick 99; the sim stepped ticks 0..99: 3 lost, above "
        "run.max_lost_ticks 0",
        "the sim counted 7 degraded ticks, the log 3 and 3 frames are lost"]
    # A killed recorder loses what it had not written: within the budget, and its lost frames
    # may hold the degraded ticks the log lacks (3 + 3 >= 5), not more (3 + 3 < 7).
    from services.recorder.metrics import lost_ticks

    assert lost_ticks(holed, {"tick": 99}) == 3 and lost_ticks(holed, None) == 0
    assert log_gaps(holed, {"tick": 99, "degraded_ticks": 5}, max_lost=3) == []
    assert log_gaps(holed, {"tick": 99, "degraded_ticks": 7}, max_lost=3) == [
        "the sim counted 7 degraded ticks, the log 3 and 3 frames are lost"]
    assert log_gaps(clean, {"tick": 98, "degraded_ticks": 3}, max_lost=20) == [
        "the log holds 100 frames up to tick 99; the sim stepped ticks 0..98"]


@pytest.mark.parametrize("free", [0, 50, 100])
def test_counting_free_cells_agrees_with_the_two_sided_test(free):
    rng = np.random.default_rng(free)
    occ = rng.integers(-128, 128, MAP_SPEC.shape).astype(np.int8)
    occ[rng.random(MAP_SPEC.shape) < 0.3] = -1
    lookup = reachable_lookup(crafted_truth(), MAP_SPEC)
    lookup[::5] = -1  # some centres outside the map
    vals = occ.ravel()[lookup[lookup >= 0]]
    want = int(np.count_nonzero((vals >= 0) & (vals <= free)))
    assert covered_cells(occ, lookup, free) == want
    assert count_free(occ, inside_cells(lookup), free) == want
    assert count_free(occ.astype(np.int16), inside_cells(lookup), free) == want  # any dtype


@pytest.mark.parametrize("scale, eps", [(1 / 255, 0.05), (1 / 255, 0.0), (0.0, 0.05), (0.0, -1.0),
                                        (-1 / 255, -0.5), (1e-9, 0.05), (1.0, 254.5), (1.0, 255.0)])
def test_the_wire_recount_by_level_agrees_with_the_product_per_cell(scale, eps):
    g = np.random.default_rng(1).integers(0, 256, (40, 30)).astype(np.uint8)
    g[0, :4] = (0, 12, 13, 255)
    want = int(np.count_nonzero(g.astype(np.float64) * scale > eps))
    assert wire_active_cells(g, scale, eps) == want
    assert wire_active_cells(g.astype(np.int32), scale, eps) == want


def test_coverage_follows_a_map_whose_spec_changes_and_changes_back():
    """The map's cells of the reachable centres are kept per map spec: a map that grows or
    moves must be looked up anew, and so must the first spec again."""
    gt = crafted_truth()
    grown = GridSpec((-0.26, 0.03), 0.05, (32, 31))  # one more column and row on the low side
    em = EpisodeMetrics(gt)
    maps = [(MAP_SPEC, crafted_map()), (grown, np.pad(crafted_map(), ((1, 1), (1, 0)))),
            (MAP_SPEC, np.zeros(MAP_SPEC.shape, np.int8))]
    for k, (spec, occ) in enumerate(maps):
        em.on_occupancy(k, 0.1 * k, occ, spec)
    fresh = []
    for spec, occ in maps:
        one = EpisodeMetrics(gt)
        one.on_occupancy(0, 0.0, occ, spec)
        fresh.append(one.final()["coverage_final"])
    assert fresh == [14 / 36, 14 / 36, 1.0]
    np.testing.assert_array_equal(em.curve()[1], fresh)
