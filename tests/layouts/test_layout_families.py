"""Properties of the procedural layout families over many seeds."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import ndimage

from sim_bridge.layouts import ground_truth as gtm
from sim_bridge.layouts.families import FAMILIES, FamilyParams, generate
from sim_bridge.layouts.model import DISTRACTOR_KINDS, DOORWAY_STYLES, Layout

SEEDS = range(50)
GT = gtm.GroundTruthParams()
FP = FamilyParams()


@pytest.fixture(scope="module")
def layouts() -> dict[str, list[tuple[Layout, gtm.GroundTruth]]]:
    """50 layouts per family with their ground truth at the full 0.05 m resolution."""
    out = {}
    for fam in FAMILIES:
        out[fam] = []
        for seed in SEEDS:
            layout = generate(fam, seed)
            out[fam].append((layout, gtm.compute(layout, GT)))
    return out


def _rooms(layout: Layout, truth: gtm.GroundTruth) -> list[np.ndarray]:
    """The rooms as the walls make them: free regions of at least 1.5 m2 inside the building
    once every doorway is shut, furniture left out (it may wall off pockets, not rooms)."""
    shell = Layout("shell", walls=layout.walls, doorways=layout.doorways)
    shut = gtm.rasterize(shell, truth.spec, GT, doorways_closed=True)
    labels, n = ndimage.label(~shut)
    border = np.unique(np.concatenate([labels[0], labels[-1], labels[:, 0], labels[:, -1]]))
    sizes = np.bincount(labels.ravel(), minlength=n + 1) * GT.resolution_m**2
    sizes[border] = 0
    sizes[0] = 0
    return [labels == k for k in np.flatnonzero(sizes >= 1.5)]


@pytest.mark.parametrize("family", FAMILIES)
def test_every_doorway_reachable_from_both_sides(layouts, family):
    for layout, truth in layouts[family]:
        sides = gtm.doorway_sides_reachable(layout, truth.reachable, truth.spec, GT)
        assert sides.shape == (len(layout.doorways), 2)
        assert sides.all(), f"{layout.name}: doorways {np.flatnonzero(~sides.all(axis=1))} blocked"


@pytest.mark.parametrize("family", FAMILIES)
def test_every_room_reachable_and_room_counts(layouts, family):
    counts = []
    for layout, truth in layouts[family]:
        rooms = _rooms(layout, truth)
        counts.append(len(rooms))
        for k, room in enumerate(rooms):
            assert (room & truth.reachable).any(), f"{layout.name}: room {k} unreachable"
    if family == "house":
        # Rooms plus the corridor.
        assert min(counts) >= FP.house_min_rooms + 1
    else:
        lo, hi = FP.apartment_rooms if family == "apartment" else FP.compact_rooms
        assert lo <= min(counts) and max(counts) <= hi
        assert len(set(counts)) > 1, "room count never varies with the seed"


@pytest.mark.parametrize("family", FAMILIES)
def test_start_poses_free_and_connected(layouts, family):
    for layout, truth in layouts[family]:
        assert len(layout.start_poses) >= 3
        xy = np.array([p[:2] for p in layout.start_poses])
        rc = truth.spec.world_to_cell(xy)
        assert truth.reachable[rc[:, 0], rc[:, 1]].all(), layout.name
        clear = gtm.clearance_m(truth.occupied, truth.spec.resolution_m)[rc[:, 0], rc[:, 1]]
        assert (clear >= GT.robot_radius_m + FP.start_clearance_m - GT.resolution_m).all()
        assert all(-math.pi <= p[2] <= math.pi for p in layout.start_poses)


@pytest.mark.parametrize("family", FAMILIES)
def test_doorway_widths_styles_and_counts(layouts, family):
    styles = set()
    for layout, _ in layouts[family]:
        widths = np.array([d.width_m for d in layout.doorways])
        assert len(widths) >= 1
        assert (widths >= FP.doorway_width_m[0]).all() and (widths <= FP.doorway_width_m[1]).all()
        styles |= {d.style for d in layout.doorways}
        assert {d.style for d in layout.doorways} <= set(DOORWAY_STYLES)
        if family == "house":
            assert len(layout.doorways) >= 8
            assert len({d.style for d in layout.doorways}) >= 2, layout.name
    assert styles == set(DOORWAY_STYLES)


@pytest.mark.parametrize("family", FAMILIES)
def test_outer_walls_closed(layouts, family):
    """Without the outside exclusion the robot still cannot reach the grid border."""
    open_gt = gtm.GroundTruthParams(exclude_outside=False)
    for layout, truth in layouts[family][:10]:
        reach = gtm.compute(layout, open_gt).reachable
        assert np.array_equal(reach, truth.reachable)
        assert not (reach[0].any() or reach[-1].any() or reach[:, 0].any() or reach[:, -1].any())


def test_house_extent_in_range(layouts):
    (wx, wy) = FP.house_size_m
    for layout, _ in layouts["house"]:
        xs = [v for w in layout.walls for v in (w.x0, w.x1)]
        ys = [v for w in layout.walls for v in (w.y0, w.y1)]
        assert wx[0] <= max(xs) - min(xs) <= wx[1]
        assert wy[0] <= max(ys) - min(ys) <= wy[1]


@pytest.mark.parametrize("family", FAMILIES)
def test_furniture_off_walls_and_distractors(layouts, family):
    kinds = set()
    for layout, truth in layouts[family]:
        walls = gtm.rasterize(Layout("w", walls=layout.walls), truth.spec, GT)
        items = gtm.rasterize(Layout("f", furniture=layout.furniture, cylinders=layout.cylinders,
                                     distractors=layout.distractors), truth.spec, GT)
        assert not (walls & items).any(), layout.name
        assert len(layout.furniture) + len(layout.cylinders) >= 2
        for b in layout.distractors:
            assert b.kind in DISTRACTOR_KINDS
            if b.kind in ("picture", "window"):
                # Hung on a wall, above the robot: never an obstacle.
                assert b.z_m >= GT.robot_height_m and min(b.sx_m, b.sy_m) <= 0.05
            else:
                assert b.z_m == 0.0
        kinds |= {b.kind for b in layout.distractors}
    assert {"wardrobe", "picture", "window"} <= kinds


@pytest.mark.parametrize("family", FAMILIES)
def test_colours_vary_with_seed(layouts, family):
    floors = {layout.floor_color for layout, _ in layouts[family]}
    walls = {layout.walls[0].color for layout, _ in layouts[family]}
    frames = {d.frame_color for layout, _ in layouts[family] for d in layout.doorways}
    assert len(floors) == len(SEEDS) and len(walls) == len(SEEDS)
    assert len(frames) > len(SEEDS)


@pytest.mark.parametrize("family", FAMILIES)
def test_deterministic_and_seed_dependent(layouts, family):
    first = layouts[family][0][0]
    assert generate(family, 0).to_json() == first.to_json()
    texts = {layout.to_json() for layout, _ in layouts[family]}
    assert len(texts) == len(SEEDS)


@pytest.mark.parametrize("family", FAMILIES)
def test_json_round_trip(layouts, family, tmp_path):
    layout = layouts[family][3][0]
    back = Layout.from_json(layout.to_json())
    assert back == layout
    path = tmp_path / "l.json"
    layout.save(path)
    assert Layout.load(path).to_json() == layout.to_json()


def test_bad_arguments():
    with pytest.raises(ValueError, match="unknown layout family"):
        generate("castle", 1)
    with pytest.raises(ValueError, match="non-negative int"):
        generate("house", -1)
    with pytest.raises(ValueError, match="non-negative int"):
        generate("house", 1.5)  # type: ignore[arg-type]
