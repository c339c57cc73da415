"""A user's own world: ``doorway run --layout FILE`` on the TurtleBot3 house SDF, and again on
the map that episode exported (map_server YAML); the file travels with the run folder."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
import yaml

from shared.config import REPO_ROOT

pytestmark = pytest.mark.slow

TB3_SDF = REPO_ROOT.parent / "shared" / "layouts" / "turtlebot3_house" / "model.sdf"


def doorway(*args, timeout=600):
    return subprocess.run([sys.executable, "-m", "shared.cli", *args], capture_output=True,
                          text=True, timeout=timeout)


def run_json(*args) -> dict:
    res = doorway("run", *args, "--json")
    assert res.returncode == 0, f"doorway run failed:\n{res.stdout[-3000:]}\n{res.stderr[-3000:]}"
    return json.loads(res.stdout.strip().splitlines()[-1])["metrics"]


def test_episodes_run_on_the_turtlebot3_house_and_on_its_exported_map(tmp_path):
    house = tmp_path / "house"
    m = run_json("--layout", str(TB3_SDF), "--window", "15", "--out", str(house))
    assert m["normal_termination"] and m["coverage_final"] > 0.02 and m["collisions"] == 0
    assert m["meta"]["layout"] == "turtlebot3_house" and m["goals_issued"] >= 1
    staged = house / "layout" / "model.sdf"
    assert staged.read_bytes() == TB3_SDF.read_bytes()
    conf = yaml.safe_load((house / "config.yaml").read_text())
    assert conf["run"]["layout_file"] == str(staged)

    again = tmp_path / "map"
    m2 = run_json("--layout", str(house / "map.yaml"), "--window", "10", "--out", str(again))
    assert m2["normal_termination"] and m2["coverage_final"] > 0 and m2["collisions"] == 0
    assert (again / "layout" / "map.yaml").exists() and (again / "layout" / "map.pgm").exists()


def test_a_layout_file_that_cannot_run_is_an_error_before_anything_starts(tmp_path):
    bad = tmp_path / "room.json"
    bad.write_text("{not json")
    res = doorway("run", "--layout", str(bad), "--window", "5", "--out", str(tmp_path / "x"),
                  timeout=60)
    # exit 2, one line, nothing written: validated before anything starts
    assert res.returncode == 2 and len(res.stderr.strip().splitlines()) == 1, res.stderr
    assert res.stderr.strip().startswith(f"error: cannot run layout {bad}")
    assert not (tmp_path / "x").exists()
