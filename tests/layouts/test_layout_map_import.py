"""map_server pgm + yaml export and import."""

from __future__ import annotations

import numpy as np
import pytest
import yaml

from shared.grid import GridSpec
from sim_bridge.layouts import ground_truth as gtm
from sim_bridge.layouts.families import generate
from sim_bridge.layouts.map_import import (
    MapYamlParams,
    export_map_yaml,
    import_map_yaml,
    occupied_rectangles,
    read_map_yaml,
)

MP = MapYamlParams()


def _grid_of(layout) -> tuple[np.ndarray, GridSpec]:
    spec = gtm.grid_spec(layout)
    occ = gtm.rasterize(layout, spec)
    grid = np.where(occ, 100, 0).astype(np.int8)
    grid[:5, :] = -1  # a strip of unknown
    return grid, spec


def test_round_trip_of_a_generated_layout(tmp_path):
    layout = generate("compact", 2)
    grid, spec = _grid_of(layout)
    pgm, yml = export_map_yaml(grid, spec, tmp_path, "compact2")
    back, back_spec = read_map_yaml(yml)
    assert back_spec == spec
    assert np.array_equal(back, grid)
    imported = import_map_yaml(yml)
    # The extruded walls rasterize to exactly the occupied cells again.
    assert np.array_equal(gtm.rasterize(imported, spec), grid == 100)
    assert len(imported.walls) < (grid == 100).sum() / 4
    truth = gtm.compute(imported)
    rc = truth.spec.world_to_cell(np.array([p[:2] for p in imported.start_poses]))
    assert len(imported.start_poses) == MP.start_pose_count
    assert truth.reachable[rc[:, 0], rc[:, 1]].all()


def test_file_format_is_what_map_server_reads(tmp_path):
    grid = np.zeros((3, 4), dtype=np.int8)
    grid[0, 0] = 100  # bottom-left cell of the map
    grid[2, 3] = -1  # top-right
    grid[1, 1] = 40  # between the thresholds: unknown in trinary
    spec = GridSpec((-2.0, 1.5), 0.1, (3, 4))
    pgm, yml = export_map_yaml(grid, spec, tmp_path)
    assert (pgm.name, yml.name) == ("map.pgm", "map.yaml")
    data = pgm.read_bytes()
    assert data.startswith(b"P5\n")
    header_end = data.index(b"\n255\n") + 5
    assert b"\n4 3\n" in data[:header_end]
    pixels = np.frombuffer(data[header_end:], dtype=np.uint8).reshape(3, 4)
    # Image row 0 is the top of the map: the grid's last row.
    assert pixels.tolist() == [[254, 254, 254, 205], [254, 205, 254, 254], [0, 254, 254, 254]]
    meta = yaml.safe_load(yml.read_text())
    assert meta == {
        "image": "map.pgm", "mode": "trinary", "resolution": 0.1, "origin": [-2.0, 1.5, 0.0],
        "negate": 0, "occupied_thresh": MP.occupied_thresh, "free_thresh": MP.free_thresh,
    }
    back, _ = read_map_yaml(yml)
    assert back.tolist() == [[100, 0, 0, 0], [0, -1, 0, 0], [0, 0, 0, -1]]


def test_negate_and_scale_modes(tmp_path):
    grid = np.array([[0, 100], [100, 0]], dtype=np.int8)
    spec = GridSpec((0.0, 0.0), 0.05, (2, 2))
    _, yml = export_map_yaml(grid, spec, tmp_path)
    meta = yaml.safe_load(yml.read_text())
    meta["negate"] = 1
    yml.write_text(yaml.safe_dump(meta))
    back, _ = read_map_yaml(yml)
    assert back.tolist() == [[100, 0], [0, 100]]
    meta["negate"], meta["mode"] = 0, "raw"
    yml.write_text(yaml.safe_dump(meta))
    back, _ = read_map_yaml(yml)
    # Raw: pixel 254 and 0 are taken literally; 254 > 100 is unknown.
    assert back.tolist() == [[-1, 0], [0, -1]]


def test_rectangles_tile_the_mask_exactly():
    rng = np.random.default_rng(5)
    mask = rng.random((40, 50)) < 0.3
    mask[5:30, 10] = True  # a vertical bar: one rectangle, not 25 runs
    rects = occupied_rectangles(mask)
    cover = np.zeros(mask.shape, dtype=int)
    for r0, c0, r1, c1 in rects:
        cover[r0:r1, c0:c1] += 1
    assert cover.max() == 1 and np.array_equal(cover == 1, mask)
    bar = np.zeros((30, 30), bool)
    bar[3:27, 7] = True
    bar[10, 0:30] = True
    assert len(occupied_rectangles(bar)) == 3
    assert occupied_rectangles(np.zeros((4, 4), bool)).shape == (0, 4)


def test_bad_inputs(tmp_path, capfd):
    spec = GridSpec((0.0, 0.0), 0.05, (2, 2))
    with pytest.raises(ValueError, match="does not match"):
        export_map_yaml(np.zeros((3, 2), np.int8), spec, tmp_path)
    with pytest.raises(ValueError, match="-1 \\(unknown\\) or 0..100"):
        export_map_yaml(np.full((2, 2), 101, np.int16), spec, tmp_path)
    with pytest.raises(ValueError, match="integer"):
        export_map_yaml(np.zeros((2, 2)), spec, tmp_path)
    with pytest.raises(ValueError, match="does not exist"):
        read_map_yaml(tmp_path / "none.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("image: x.pgm\nresolution: 0.05\n")
    with pytest.raises(ValueError, match="missing key"):
        read_map_yaml(bad)
    bad.write_text("image: x.pgm\nresolution: 0.05\norigin: [0, 0, 0]\n")
    with pytest.raises(ValueError, match="no map image .*x.pgm"):
        read_map_yaml(bad)
    for content in (b"", b"not an image"):  # there, but no image: said without OpenCV's warning
        (tmp_path / "x.pgm").write_bytes(content)
        with pytest.raises(ValueError, match="cannot read map image .*x.pgm"):
            read_map_yaml(bad)
    assert "WARN" not in capfd.readouterr().err
    _, yml = export_map_yaml(np.zeros((2, 2), np.int8), spec, tmp_path, "empty")
    with pytest.raises(ValueError, match="no occupied cells"):
        import_map_yaml(yml)
