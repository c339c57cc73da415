from __future__ import annotations

import math

import numpy as np
import pytest

from services.anchors.anchors import AnchorParams, AnchorSet, associate, fused_score, lifecycle
from shared.params import describe

P = AnchorParams()
NONE = np.zeros((0, 2))


def observe(anchors: AnchorSet, xy, s: float | list[float], labels=None) -> np.ndarray:
    """One cycle with observations whose s_det = s_geo = s."""
    xy = np.asarray(xy, dtype=float).reshape(-1, 2)
    s_arr = np.broadcast_to(np.asarray(s, dtype=float), (len(xy),))
    return anchors.update(xy, s_arr, s_arr, labels)


def miss(anchors: AnchorSet, cycles: int = 1) -> None:
    for _ in range(cycles):
        anchors.update(NONE, np.zeros(0), np.zeros(0))


def fused(s: float) -> float:
    return P.w_det * s + P.w_geo * s


def test_all_defaults_come_from_table1() -> None:
    assert {r["source"] for r in describe(AnchorParams)} == {"Table 1"}


def test_fused_score() -> None:
    s = fused_score(np.array([0.9, 0.5]), np.array([0.4, 1.0]), P)
    assert s.tolist() == pytest.approx([P.w_det * 0.9 + P.w_geo * 0.4, P.w_det * 0.5 + P.w_geo])


def test_creation_then_matching() -> None:
    a = AnchorSet(P)
    ids = observe(a, [1.0, 2.0], 0.8)
    st = a.state()
    assert ids.tolist() == [0] and st.id.tolist() == [0] and st.label.tolist() == ["doorway"]
    q0 = P.beta * fused(0.8)
    assert st.q[0] == pytest.approx(q0)
    assert st.misses[0] == 0 and st.visible[0] and not st.active[0]

    ids = observe(a, [1.2, 2.1], 0.5)  # within tau_m: same anchor, latest position
    st = a.state()
    assert ids.tolist() == [0] and len(st) == 1
    assert st.q[0] == pytest.approx(P.lambda_ * q0 + P.beta * fused(0.5))
    assert st.p[0].tolist() == pytest.approx([1.2, 2.1])


def test_steady_state_and_activation_edge() -> None:
    s_on = P.active_q + 0.1
    q_star = P.beta * s_on / (1.0 - P.lambda_)
    assert q_star == pytest.approx(s_on)  # lambda + beta = 1: q* = s
    # q_n = s (1 - lambda^(n+1)) after n+1 observations; first active when that reaches active_q.
    n_expected = math.ceil(math.log(1.0 - P.active_q / s_on) / math.log(P.lambda_))
    a = AnchorSet(P)
    first_active = None
    for n in range(1, 61):
        observe(a, [0.0, 0.0], s_on)
        st = a.state()
        assert st.q[0] == pytest.approx(s_on * (1.0 - P.lambda_**n))
        if st.active[0] and first_active is None:
            first_active = n
    assert first_active == n_expected
    assert a.state().q[0] == pytest.approx(q_star, abs=1e-6)

    b = AnchorSet(P)
    s_off = P.active_q - 0.01
    for _ in range(200):
        observe(b, [0.0, 0.0], s_off)
        assert not b.state().active[0]
    assert b.state().q[0] == pytest.approx(s_off, abs=1e-9)


def test_exactly_at_the_threshold_is_active() -> None:
    q = np.array([P.active_q, np.nextafter(P.active_q, 0.0)])
    assert lifecycle(q, np.zeros(2, np.int64), P)[1].tolist() == [True, False]


def test_decay_starts_exactly_at_m0() -> None:
    a = AnchorSet(P)
    observe(a, [0.0, 0.0], 0.9)
    q0 = a.state().q[0]
    for m in range(1, P.decay_after_misses + 10):
        miss(a)
        st = a.state()
        assert st.misses[0] == m
        expected = q0 if m < P.decay_after_misses else q0 * P.gamma ** (m - P.decay_after_misses + 1)
        assert st.q[0] == pytest.approx(expected, rel=1e-12)


def test_decay_deactivates_an_active_anchor() -> None:
    a = AnchorSet(P)
    for _ in range(40):
        observe(a, [0.0, 0.0], 0.9)
    q = a.state().q[0]
    assert a.state().active[0]
    # Misses needed until gamma^k q < active_q, plus the m0 - 1 free misses before decay.
    k = math.floor(math.log(P.active_q / q) / math.log(P.gamma)) + 1
    miss(a, P.decay_after_misses - 1 + k - 1)
    assert a.state().active[0]
    miss(a)
    assert not a.state().active[0]


def test_visible_and_removal_edges() -> None:
    a = AnchorSet(P)
    observe(a, [0.0, 0.0], 0.9)
    miss(a, P.recent_misses)
    assert a.state().visible[0]
    miss(a)
    assert not a.state().visible[0] and len(a.state()) == 1
    miss(a, P.remove_after_misses - P.recent_misses - 2)
    assert a.state().misses.tolist() == [P.remove_after_misses - 1]
    miss(a)
    assert len(a.state()) == 0


def test_a_match_resets_misses() -> None:
    a = AnchorSet(P)
    observe(a, [0.0, 0.0], 0.9)
    miss(a, P.decay_after_misses + 3)
    q = a.state().q[0]
    observe(a, [0.1, 0.0], 0.9)
    st = a.state()
    assert st.misses[0] == 0 and st.q[0] == pytest.approx(P.lambda_ * q + P.beta * fused(0.9))
    miss(a)
    assert a.state().q[0] == pytest.approx(st.q[0])  # counting restarts: no decay


def test_two_anchors_association_and_positions() -> None:
    a = AnchorSet(P)
    assert observe(a, [[0.0, 0.0], [2.0, 0.0]], 0.8).tolist() == [0, 1]
    # Given in the other order, each observation goes to its own anchor.
    ids = observe(a, [[2.1, 0.1], [0.2, -0.1]], [0.6, 0.7])
    assert ids.tolist() == [1, 0]
    st = a.state()
    assert st.id.tolist() == [0, 1]
    assert np.allclose(st.p, [[0.2, -0.1], [2.1, 0.1]])
    q0 = P.beta * fused(0.8)
    assert st.q.tolist() == pytest.approx(
        [P.lambda_ * q0 + P.beta * fused(0.7), P.lambda_ * q0 + P.beta * fused(0.6)]
    )
    # Beyond tau_m from both: a new anchor with the next id; the others miss.
    ids = observe(a, [1.0, 0.0], 0.5)
    assert ids.tolist() == [2]
    st = a.state()
    assert st.id.tolist() == [0, 1, 2] and st.misses.tolist() == [1, 1, 0]


def test_one_observation_per_anchor_nearest_wins() -> None:
    a = AnchorSet(P)
    observe(a, [0.0, 0.0], 0.8)
    ids = observe(a, [[0.3, 0.0], [0.1, 0.0]], 0.8)
    assert ids.tolist() == [1, 0]  # the nearer one matches, the other starts an anchor
    assert np.allclose(a.state().p, [[0.1, 0.0], [0.3, 0.0]])


def test_match_radius_is_strict() -> None:
    a = AnchorSet(P)
    observe(a, [0.0, 0.0], 0.8)
    ids = observe(a, [P.match_radius_m, 0.0], 0.8)
    assert ids.tolist() == [1]


def test_class_must_agree() -> None:
    a = AnchorSet(P)
    observe(a, [0.0, 0.0], 0.8)
    ids = observe(a, [0.1, 0.0], 0.8, labels=["window"])
    st = a.state()
    assert ids.tolist() == [1] and st.label.tolist() == ["doorway", "window"]


def test_assignment_maximises_matches() -> None:
    # Nearest-first would give o1 to anchor A and leave o2 unmatched.
    anchors = np.array([[0.0, 0.0], [0.7, 0.0]])
    obs = np.array([[0.3, 0.0], [-0.45, 0.0]])
    lab = np.array(["doorway"] * 2, dtype=object)
    ai, oi = associate(anchors, lab, obs, lab, P)
    assert sorted(zip(ai.tolist(), oi.tolist(), strict=True)) == [(0, 1), (1, 0)]


def test_deterministic_and_reset() -> None:
    rng = np.random.default_rng(11)
    seq = [(rng.uniform(0, 3, (rng.integers(0, 4), 2)), rng.uniform(0, 1)) for _ in range(60)]
    states = []
    for _ in range(2):
        a = AnchorSet(P)
        for xy, s in seq:
            observe(a, xy, s)
        states.append(a.state())
    for f in ("id", "p", "q", "misses", "visible", "active"):
        assert np.array_equal(getattr(states[0], f), getattr(states[1], f))
    a.reset()
    assert len(a.state()) == 0
    assert observe(a, [0.0, 0.0], 0.5).tolist() == [0]


def test_bad_observations_raise() -> None:
    a = AnchorSet(P)
    with pytest.raises(ValueError, match="p_xy"):
        a.update(np.zeros((2, 3)), np.zeros(2), np.zeros(2))
    with pytest.raises(ValueError, match="s_det"):
        a.update(np.zeros((2, 2)), np.zeros(1), np.zeros(2))
    with pytest.raises(ValueError, match="s_geo"):
        a.update(np.zeros((1, 2)), np.zeros(1), np.array([1.5]))
    with pytest.raises(ValueError, match="finite"):
        a.update(np.array([[np.nan, 0.0]]), np.zeros(1), np.zeros(1))
    with pytest.raises(ValueError, match="labels"):
        a.update(np.zeros((1, 2)), np.zeros(1), np.zeros(1), labels=["a", "b"])
    assert len(a.state()) == 0
