"""Semantic-support layer: eq. 15-16 and the conflict reset against hand-computed values."""

from __future__ import annotations

import numpy as np
import pytest

from services.mapping.quantise import SEMANTIC_QUANT_ERROR, dequantise_semantic, quantise_semantic
from services.mapping.semantic import (
    SemanticLayer,
    SemanticParams,
    conflict_reset,
    support_decay,
    support_update,
)
from shared.grid import GridSpec

SPEC = GridSpec((0.0, 0.0), 0.05, (40, 60))
# Explicit paper values, so the hand-computed numbers below are checked against them.
PAPER = SemanticParams(rho=0.2, delta=0.99, conflict_occupancy=0.7, conflict_reset_value=0.5)


def _at(layer, xy):
    r, c = SPEC.world_to_cell(np.asarray(xy))
    return float(layer.support[r, c])


def test_three_observations_then_one_decay():
    layer = SemanticLayer(SPEC, PAPER)
    pt = np.array([[1.01, 0.51]])
    tick = layer.step(np.repeat(pt, 3, axis=0))
    # eq. 15 three times: 1 - 0.8^3 = 0.488; eq. 16: * 0.99
    assert _at(layer, pt[0]) == pytest.approx(0.488 * 0.99, abs=1e-6)
    assert tick.updates == 3 and tick.cells_updated == 1 and tick.active_cells == 1
    layer.step(np.zeros((0, 2)))
    assert _at(layer, pt[0]) == pytest.approx(0.488 * 0.99 * 0.99, abs=1e-6)


def test_sequential_closed_form_equals_repeated_updates():
    m = np.float32(0.3)
    seq = m
    for _ in range(4):
        seq = (1 - PAPER.rho) * seq + PAPER.rho
    assert support_update(m, 4, PAPER.rho) == pytest.approx(seq, abs=1e-6)
    a, b = SemanticLayer(SPEC, PAPER), SemanticLayer(SPEC, PAPER)
    pts = np.array([[1.01, 0.51], [1.01, 0.51], [2.01, 1.01]])
    a.observe(pts)
    for p in pts:
        b.observe(p[None])
    np.testing.assert_allclose(a.support, b.support, atol=1e-6)


def test_decay_is_eq16_and_cells_go_inactive():
    p = SemanticParams()
    layer = SemanticLayer(SPEC, p)
    layer.observe(np.array([[1.01, 0.51]]))
    n_inactive = int(np.ceil(np.log(p.active_threshold / p.rho) / np.log(p.delta)))
    for _ in range(n_inactive - 2):
        layer.decay()
    assert layer.active_cells() == 1
    for _ in range(4):
        layer.decay()
    assert layer.active_cells() == 0
    assert support_decay(np.float32(0.5), PAPER.delta) == pytest.approx(0.495)


def test_conflict_reset_applies_only_to_support_above_the_reset_value():
    m = np.array([[0.8, 0.3, 0.0, 0.8]], dtype=np.float32)
    occ = np.array([[0.9, 0.9, 0.9, 0.6]], dtype=np.float32)
    out, n = conflict_reset(m, occ, PAPER.conflict_occupancy, PAPER.conflict_reset_value)
    np.testing.assert_allclose(out, [[0.5, 0.3, 0.0, 0.8]])
    assert n == 1


def test_step_resets_conflicted_cells_after_decay():
    layer = SemanticLayer(SPEC, PAPER)
    pt = np.array([[1.01, 0.51]])
    occ = np.zeros(SPEC.shape, np.float32)
    r, c = SPEC.world_to_cell(pt[0])
    occ[r, c] = 0.9
    tick = layer.step(np.repeat(pt, 5, axis=0), occ)
    # 1 - 0.8^5 = 0.67232, * 0.99 = 0.6656 > 0.5: reset to 0.5
    assert _at(layer, pt[0]) == pytest.approx(0.5)
    assert tick.conflicts_reset == 1
    layer.step(np.zeros((0, 2)), occ)
    assert _at(layer, pt[0]) == pytest.approx(0.495)  # then it decays as any cell
    assert np.count_nonzero(layer.support) == 1  # no support created from nothing


def test_footprint_and_rejections():
    layer = SemanticLayer(SPEC, SemanticParams(footprint_radius_cells=1))
    tick = layer.step(np.array([[1.01, 0.51], [-3.0, 0.5]]))
    assert tick.cells_updated == 5 and tick.updates == 5  # plus-shaped disk of radius 1
    assert tick.rejected_outside == 1
    corner = SemanticLayer(SPEC, SemanticParams(footprint_radius_cells=1)).step(
        np.array([[0.01, 0.01]])
    )
    assert corner.cells_updated == 3
    with pytest.raises(ValueError, match="points_xy"):
        layer.observe(np.array([[np.nan, 0.0]]))
    with pytest.raises(ValueError, match="occupancy_probability"):
        layer.resolve_conflicts(np.zeros((3, 3)))


def test_activation_ratio_and_counters():
    layer = SemanticLayer(SPEC, PAPER)
    layer.step(np.array([[1.01, 0.51], [2.01, 0.51]]))
    assert layer.activation_ratio() == pytest.approx(2 / (40 * 60))
    assert layer.updates_total == 2 and layer.max_active_cells == 2
    layer.reset()
    assert layer.updates_total == 0 and layer.active_cells() == 0


def test_quantised_round_trip_error_bound():
    m = np.linspace(0.0, 1.0, 10001, dtype=np.float32).reshape(73, 137)
    q = quantise_semantic(m)
    assert q.dtype == np.uint8
    assert np.abs(dequantise_semantic(q) - m).max() <= SEMANTIC_QUANT_ERROR + 1e-7
    weak = np.array([0.0, 0.0015, 0.5], np.float32)
    kept = dequantise_semantic(quantise_semantic(weak, active_threshold=1e-3))
    assert (
        kept[0] == 0.0
        and kept[1] > 1e-3
        and kept[2] == pytest.approx(0.5, abs=SEMANTIC_QUANT_ERROR + 1e-7)
    )
    assert dequantise_semantic(quantise_semantic(weak))[1] == 0.0
    with pytest.raises(ValueError, match="uint8"):
        dequantise_semantic(np.zeros(3, np.int16))
