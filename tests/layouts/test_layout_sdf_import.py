"""Gazebo SDF import: the TurtleBot3 house and small hand-written models."""

from __future__ import annotations

import logging
import math
from pathlib import Path

import numpy as np
import pytest

from sim_bridge.layouts import ground_truth as gtm
from sim_bridge.layouts.sdf_import import SdfImportParams, import_sdf

TB3 = Path(__file__).resolve().parents[3] / "shared" / "layouts" / "turtlebot3_house" / "model.sdf"
PARAMS = SdfImportParams()

# Doorway gaps read off the SDF by hand: link pose + offset of the lintel box between the two jambs
# (the lintel is 0.9 m wide in every one), and the gap in the low front wall Wall_108.
EXPECTED_DOORWAYS = [
    (2.3, 3.1 + 1.5325, 0.5 * math.pi),  # Wall_104
    (6.2 + 0.019471, -0.175, 0.0),  # Wall_106
    (2.29994, 0.37506 + 0.028002, 0.5 * math.pi),  # Wall_91 (link yaw -pi/2)
    (-6.325 + 0.015777, 0.925, 0.0),  # Wall_98
    (-1.37512 + 0.5 * (2.04 + 2.94), -0.17488, 0.0),  # Wall_108, between its two pieces
]


@pytest.fixture(scope="module")
def house():
    if not TB3.is_file():
        pytest.skip(f"{TB3} not present")
    return import_sdf(TB3)


def test_tb3_house_walls_and_extent(house):
    # 24 wall links; the pieces that stand on the floor and are tall (sills and low walls
    # included, lintels and headers not) make 32 walls.
    assert len(house.walls) == 32
    corners = []
    for w in house.walls:
        u = np.array([w.x1 - w.x0, w.y1 - w.y0]) / math.hypot(w.x1 - w.x0, w.y1 - w.y0)
        n = 0.5 * w.thickness_m * np.array([-u[1], u[0]])
        corners += [(w.x0, w.y0) + n, (w.x0, w.y0) - n, (w.x1, w.y1) + n, (w.x1, w.y1) - n]
    extent = np.ptp(np.array(corners), axis=0)
    assert extent == pytest.approx([15.0, 10.7], abs=0.3)
    assert all(w.thickness_m == pytest.approx(0.15) for w in house.walls)


def test_tb3_house_doorways(house):
    widths = np.array([d.width_m for d in house.doorways])
    assert len(widths) >= 3
    assert ((widths >= PARAMS.doorway_gap_m[0]) & (widths <= PARAMS.doorway_gap_m[1])).all()
    found = np.array([(d.cx, d.cy) for d in house.doorways])
    for x, y, direction in EXPECTED_DOORWAYS:
        k = int(np.argmin(np.hypot(found[:, 0] - x, found[:, 1] - y)))
        assert np.hypot(*(found[k] - (x, y))) < 0.05, (x, y)
        assert house.doorways[k].width_m == pytest.approx(0.9, abs=0.01)
        assert abs(math.remainder(house.doorways[k].direction_rad - direction, math.pi)) < 0.01
    assert len(house.doorways) == len(EXPECTED_DOORWAYS)
    assert {d.style for d in house.doorways} == {"open"}
    # Lintels sit at 2 m over the four interior doorways.
    assert sorted(d.height_m for d in house.doorways)[-1] == pytest.approx(2.0)


def test_tb3_house_furniture_lintels_and_meshes(house, caplog):
    kinds = {b.kind for b in house.furniture}
    assert kinds == {"furniture", "wall"}
    lintels = [b for b in house.furniture if b.kind == "wall"]
    assert all(b.z_m >= gtm.GroundTruthParams().robot_height_m for b in lintels)
    # The four table legs (r = 0.02 m) are the only cylinders.
    assert len(house.cylinders) == 4 and all(c.radius_m == pytest.approx(0.02) for c in house.cylinders)
    with caplog.at_level(logging.WARNING):
        import_sdf(TB3)
    meshes = [r for r in caplog.records if "mesh" in r.getMessage()]
    assert len(meshes) == 4  # mailbox, two trash cans, marble table


def test_tb3_house_start_poses_inside(house):
    truth = gtm.compute(house)
    area = truth.reachable_area_m2
    assert 60.0 < area < 15.0 * 10.7
    rc = truth.spec.world_to_cell(np.array([p[:2] for p in house.start_poses]))
    assert len(house.start_poses) >= 3 and truth.reachable[rc[:, 0], rc[:, 1]].all()
    assert import_sdf(TB3).start_poses == house.start_poses
    framed = import_sdf(TB3, frame_doorways=True)
    assert {d.style for d in framed.doorways} == {"framed"}


SMALL = """<?xml version="1.0"?>
<sdf version="1.6">
  <model name="small">
    <link name="Wall_a">
      <pose>0 0 0 0 0 0</pose>
      <collision name="left"><pose>-1.5 0 1 0 0 0</pose><geometry><box><size>2 0.1 2</size></box></geometry></collision>
      <collision name="right"><pose>1.5 0 1 0 0 0</pose><geometry><box><size>2 0.1 2</size></box></geometry></collision>
      <collision name="lintel"><pose>0 0 2.1 0 0 0</pose><geometry><box><size>1 0.1 0.2</size></box></geometry></collision>
    </link>
    <link name="Wall_b">
      <pose>0 3 0 0 0 1.5707963</pose>
      <visual name="v"><pose>1 0 1 0 0 0</pose><geometry><box><size>1 0.1 2</size></box></geometry></visual>
      <visual name="w"><pose>-1 0 1 0 0 0</pose><geometry><box><size>1 0.1 2</size></box></geometry></visual>
    </link>
    <link name="Wall_c">
      <collision name="a"><pose>0 -4 1 0 0 0</pose><geometry><box><size>2 0.1 2</size></box></geometry></collision>
      <collision name="b"><pose>3.2 -4 1 0 0 0</pose><geometry><box><size>2 0.1 2</size></box></geometry></collision>
      <collision name="across"><pose>1.6 -4 1 0 0 1.5707963</pose><geometry><box><size>1 0.1 2</size></box></geometry></collision>
    </link>
    <link name="post"><collision name="c"><pose>5 5 0.5 0 0 0</pose><geometry><cylinder><radius>0.1</radius><length>1</length></cylinder></geometry></collision></link>
    <link name="lamp"><collision name="c"><pose>6 5 1.5 0 0 0</pose><geometry><cylinder><radius>0.1</radius><length>1</length></cylinder></geometry></collision></link>
    <link name="thing"><collision name="m"><pose>7 5 0 0 0 0</pose><geometry><mesh><uri>model://small/cube.obj</uri><scale>2 2 2</scale></mesh></geometry></collision></link>
    <model name="shelf">
      <pose>3 3 0 0 0 1.5707963</pose>
      <link name="l"><collision name="back"><pose>1 0 0.6 0 0 0</pose><geometry><box><size>0.9 0.02 1.2</size></box></geometry></collision></link>
    </model>
  </model>
</sdf>
"""


def test_small_model_rules(tmp_path):
    model_dir = tmp_path / "small"
    model_dir.mkdir()
    (model_dir / "cube.obj").write_text("v -0.1 -0.2 0\nv 0.1 0.2 0.5\nv 0 0 0.25\nf 1 2 3\n")
    path = model_dir / "model.sdf"
    path.write_text(SMALL)
    layout = import_sdf(path, frame_doorways=True)
    # Wall_a: 2 + Wall_b: 2 + Wall_c: 3 (the crossing piece is a wall too).
    assert len(layout.walls) == 7
    assert len(layout.doorways) == 2
    a = min(layout.doorways, key=lambda d: abs(d.cy))
    assert (a.cx, a.cy, a.width_m, a.direction_rad) == pytest.approx((0.0, 0.0, 1.0, 0.0))
    assert a.height_m == pytest.approx(2.0) and a.style == "framed"
    b = max(layout.doorways, key=lambda d: d.cy)
    # Wall_b, rotated by the link pose: pieces at y = 3 +- 1, 1 m long, so the gap is 1 m.
    assert (b.cx, b.cy, b.width_m, b.direction_rad) == pytest.approx((0.0, 3.0, 1.0, 0.5 * math.pi), abs=1e-6)
    assert b.height_m == pytest.approx(2.0)  # no lintel: the default
    # Wall_c's 1.2 m gap has a wall across it: no doorway there.
    assert all(d.cy > -1 for d in layout.doorways)
    lintel = [f for f in layout.furniture if f.kind == "wall"]
    assert len(lintel) == 1 and lintel[0].z_m == pytest.approx(2.0)
    # The shelf's back panel is tall and thin but belongs to a nested model: furniture,
    # posed by model pose then link geometry pose: (3, 3) + R(90 deg) (1, 0) = (3, 4).
    shelf = [f for f in layout.furniture if f.kind == "furniture" and f.sz_m == pytest.approx(1.2)]
    assert len(shelf) == 1 and (shelf[0].cx, shelf[0].cy) == pytest.approx((3.0, 4.0), abs=1e-6)
    # The mesh resolves: its bounding box scaled by 2.
    mesh = [f for f in layout.furniture if f.cx == pytest.approx(7.0)]
    assert len(mesh) == 1 and (mesh[0].sx_m, mesh[0].sy_m, mesh[0].sz_m) == pytest.approx((0.4, 0.8, 1.0))
    # The floor post is a cylinder; the lamp above the robot is dropped.
    assert [(c.cx, c.cy) for c in layout.cylinders] == [pytest.approx((5.0, 5.0))]


def test_bad_files(tmp_path):
    with pytest.raises(ValueError, match="does not exist"):
        import_sdf(tmp_path / "missing.sdf")
    bad = tmp_path / "bad.sdf"
    bad.write_text("<sdf><model name='x'>")
    with pytest.raises(ValueError, match="well-formed"):
        import_sdf(bad)
    bad.write_text("<urdf/>")
    with pytest.raises(ValueError, match="expected <sdf>"):
        import_sdf(bad)
    bad.write_text("<sdf><model name='x'><link name='l'><collision name='c'><geometry><box><size>1 1</size></box></geometry></collision></link></model></sdf>")
    with pytest.raises(ValueError, match="needs 3 numbers"):
        import_sdf(bad)
    bad.write_text("<sdf><model name='x'><link name='l'><collision name='c'><geometry><box><size>1 1 0.1</size></box></geometry></collision></link></model></sdf>")
    with pytest.raises(ValueError, match="no walls"):
        import_sdf(bad)
