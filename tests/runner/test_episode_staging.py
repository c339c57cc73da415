"""What the runner puts into a run folder besides the recorder's files: the layout file the
episode ran from, and the stack's log lines of that episode only."""

from __future__ import annotations

import numpy as np
import pytest

from services.runner import episode as ep
from shared import config as cfg
from shared.grid import GridSpec
from sim_bridge.layouts.families import generate
from sim_bridge.layouts.map_import import export_map_yaml


def test_a_layout_file_is_copied_into_the_run_folder_and_named_by_its_config(tmp_path):
    src = tmp_path / "mine" / "room.json"
    src.parent.mkdir()
    generate("compact", 3).save(src)
    conf = cfg.load(None, None, [f"run.layout_file={src}"])
    out = tmp_path / "run"
    staged = ep.stage_layout(conf, out)
    assert staged["run"].layout_file == str(out / "layout" / "room.json")
    assert (out / "layout" / "room.json").read_bytes() == src.read_bytes()
    assert staged["sim"] is conf["sim"] and conf["run"].layout_file == str(src)
    # Staging the staged configuration again is a no-op; without a file, nothing to do.
    assert ep.stage_layout(staged, out)["run"].layout_file == staged["run"].layout_file
    plain = cfg.load(None, None, [])
    assert ep.stage_layout(plain, out) is plain


def test_a_map_yaml_travels_with_its_image(tmp_path):
    occ = np.full((60, 80), -1, np.int8)
    occ[10:50, 10:70] = 0
    occ[10, 10:70] = occ[49, 10:70] = 100
    occ[10:50, 10] = occ[10:50, 69] = 100
    export_map_yaml(occ, GridSpec((0.0, 0.0), 0.05, occ.shape), tmp_path / "exported")
    conf = cfg.load(None, None, [f"run.layout_file={tmp_path / 'exported' / 'map.yaml'}"])
    staged = ep.stage_layout(conf, tmp_path / "run")
    assert staged["run"].layout_file.endswith("run/layout/map.yaml")
    assert (tmp_path / "run" / "layout" / "map.pgm").read_bytes() == (
        tmp_path / "exported" / "map.pgm").read_bytes()


def test_a_layout_that_cannot_be_loaded_is_an_episode_error(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text("[1, 2")
    with pytest.raises(ep.EpisodeError, match=f"cannot run layout {bad}"):
        ep.stage_layout(cfg.load(None, None, [f"run.layout_file={bad}"]), tmp_path / "run")
    missing = tmp_path / "missing.sdf"
    with pytest.raises(ep.EpisodeError, match="does not exist"):
        ep.stage_layout(cfg.load(None, None, [f"run.layout_file={missing}"]), tmp_path / "run")


def test_an_episode_folder_keeps_the_log_lines_of_its_own_episode(tmp_path):
    stack = tmp_path / "stack"
    (stack / "logs").mkdir(parents=True)
    (stack / "logs" / "sim.log").write_text("episode 1\n")
    start = ep._log_sizes(stack)
    with (stack / "logs" / "sim.log").open("a") as f:
        f.write("episode 2\n")
    (stack / "logs" / "new.log").write_text("first line\n")
    out = tmp_path / "run2"
    ep._collect_logs(stack, out, start)
    assert (out / "logs" / "sim.log").read_text() == "episode 2\n"
    assert (out / "logs" / "new.log").read_text() == "first line\n"
