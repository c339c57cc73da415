"""The semantic layer as ``map/semantic`` carries it (services.mapping.semantic_output) and the
grid a reset's bounds give (services.mapping.map_extent), no bus."""

from __future__ import annotations

import numpy as np
import pytest
from test_mapping_caches import ROOM, _episode_inputs

from services.mapping.map_extent import grid_of
from services.mapping.occupancy import OccupancyGrid, OccupancyParams, integrate_scan
from services.mapping.quantise import SEMANTIC_LEVELS, quantise_semantic
from services.mapping.semantic import SemanticLayer, SemanticParams
from services.mapping.semantic_output import SemanticOutput
from shared.messages import Header, MapOccupancy
from shared.schema import array_spec

SPEC = OccupancyParams().grid_for(ROOM)
INPUTS = [(frame, obs) for frame, obs, _ in _episode_inputs(12)]  # points on ticks 1..5, 7..11
HDR = Header(tick=9, sim_time_s=0.9, episode="e")


def output(enabled: bool = True) -> SemanticOutput:
    return SemanticOutput(SemanticLayer(SPEC, SemanticParams()), enabled)


def test_a_cycle_runs_against_the_occupancy_of_its_own_tick_and_its_wire_grid_is_kept():
    sem, grid = output(), OccupancyGrid(SPEC)
    ref, ref_grid = SemanticLayer(SPEC, SemanticParams()), OccupancyGrid(SPEC)
    for frame, _ in INPUTS[:3]:  # camera ticks 0 and 2; the observations come after tick 2
        integrate_scan(grid, frame)
        sem.scanned(frame.header.tick, frame.camera_tick, grid)
    assert sorted(sem.pairing.probability) == [0, 2]
    for frame, _ in INPUTS[:3]:
        integrate_scan(ref_grid, frame)
    np.testing.assert_array_equal(sem.pairing.probability[2], ref_grid.probability())
    expected = ref.step(np.asarray(INPUTS[2][1].points_xy), ref_grid.probability())
    assert sem.observations(0, INPUTS[0][1], occupancy_tick=2)  # no points on tick 0
    assert (sem.cycles, sem.updates_last) == (1, 0)
    assert sem.observations(1, INPUTS[1][1], occupancy_tick=2)  # no camera tick: no cycle
    assert sem.cycles == 1
    wire = sem.wire()[0]
    assert sem.observations(2, INPUTS[2][1], occupancy_tick=2)
    assert (sem.cycles, sem.updates_last) == (2, expected.updates) and expected.updates == 6
    np.testing.assert_array_equal(sem.layer.support, ref.support)
    grid_wire, active = sem.wire()
    assert grid_wire is not wire and grid_wire is sem.wire()[0]  # made by the cycle, then kept
    assert not grid_wire.flags.writeable and active == expected.active_cells > 0
    np.testing.assert_array_equal(grid_wire, quantise_semantic(ref.support, SemanticParams().active_threshold))
    msg = sem.message(HDR)
    assert (msg.header, msg.origin_xy_m, msg.resolution_m, msg.scale) == (
        HDR, SPEC.origin_xy_m, SPEC.resolution_m, 1.0 / SEMANTIC_LEVELS)
    assert (msg.active_cells, msg.updates) == (active, 6) and msg.grid is grid_wire
    st = sem.status()
    assert list(st) == ["semantic_cycles", "semantic_updates_total", "semantic_updates_last",
                        "semantic_late", "semantic_stale", "active_cells", "max_active_cells",
                        "activation_ratio"]
    assert (st["semantic_cycles"], st["semantic_updates_total"], st["active_cells"]) == (2, 6, active)
    assert st["activation_ratio"] == active / SPEC.rows / SPEC.cols


def test_early_repeated_and_late_observations():
    sem, grid = output(), OccupancyGrid(SPEC)
    frame, obs = INPUTS[2]
    assert not sem.observations(2, obs, occupancy_tick=None)  # before any scan: held
    assert sem.pairing.early == {2: obs} and sem.cycles == 0
    integrate_scan(grid, frame)
    sem.scanned(2, True, grid)
    assert sem.pairing.occupancy_out(2, 3) is obs
    assert sem.observations(2, obs, occupancy_tick=2) and sem.updates_last == 6
    assert not sem.observations(2, obs, occupancy_tick=2)  # a repeat: dropped
    assert sem.pairing.stale == 1 and sem.cycles == 1
    # Tick 4's occupancy was never kept (its scan went in elsewhere): no cycle on a guess, and
    # the tick reports no updates.
    assert sem.observations(4, INPUTS[4][1], occupancy_tick=4)
    assert (sem.pairing.late, sem.cycles, sem.updates_last) == (1, 1, 0)


def test_switched_off_nothing_is_kept_and_no_cycle_runs():
    sem, grid = output(enabled=False), OccupancyGrid(SPEC)
    frame, obs = INPUTS[2]
    integrate_scan(grid, frame)
    sem.scanned(2, True, grid)
    assert sem.pairing.probability == {}
    assert sem.observations(2, obs, occupancy_tick=2)  # map/semantic still goes out
    assert (sem.cycles, sem.updates_last, sem.pairing.late) == (0, 0, 0)
    grid_wire, active = sem.wire()
    assert active == 0 and not grid_wire.any() and grid_wire.shape == SPEC.shape


def test_a_reset_grid_covers_its_bounds_or_says_what_was_wrong():
    params = OccupancyParams()
    assert grid_of([0, 0, 5.0, 3], params) == params.grid_for((0.0, 0.0, 5.0, 3.0))
    for bad in (None, [0, 0, 5], [0, 0, "5", 3], [True, 0, 5, 3], [0, 0, float("nan"), 3],
                [5, 0, 0, 3], [0, 3, 5, 3]):
        with pytest.raises(ValueError, match=r"^mapping reset needs bounds_m \[xmin, ymin, xmax"):
            grid_of(bad, params)
    cap = array_spec(MapOccupancy, "grid").max_elements
    side = (cap ** 0.5) * params.resolution_m  # a square grid of about cap cells, plus margins
    with pytest.raises(ValueError, match=rf"grid, above the {cap} cells map/occupancy may carry$"):
        grid_of([0, 0, side, side], params)
