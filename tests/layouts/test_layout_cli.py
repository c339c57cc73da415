"""``doorway layout`` subcommands through a small argparse parser, and the drawing."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pytest

from shared.grid import GridSpec
from sim_bridge.layouts.cli import load_layout_arg, register
from sim_bridge.layouts.draw import draw_layout
from sim_bridge.layouts.families import generate
from sim_bridge.layouts.map_import import export_map_yaml
from sim_bridge.layouts.model import Layout

TB3 = Path(__file__).resolve().parents[3] / "shared" / "layouts" / "turtlebot3_house" / "model.sdf"
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _run(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="doorway")
    register(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(argv)
    return args.func(args)


def test_show_family_writes_png_and_json(tmp_path, capsys):
    png, js = tmp_path / "c.png", tmp_path / "c.json"
    assert _run(["layout", "show", "--family", "compact", "--seed", "3", "-o", str(png), "--json", str(js)]) == 0
    assert png.read_bytes()[:8] == PNG_MAGIC and png.stat().st_size > 10_000
    assert Layout.load(js).to_json() == generate("compact", 3).to_json()
    assert "doorways" in capsys.readouterr().out


def test_show_json_to_stdout_and_file_argument(tmp_path, capsys):
    src = tmp_path / "a.json"
    generate("apartment", 4).save(src)
    assert _run(["layout", "show", str(src), "-o", str(tmp_path / "a.png"), "--json", "--no-ground-truth"]) == 0
    assert Layout.from_json(capsys.readouterr().out).to_json() == src.read_text()


def test_import_sdf_and_map(tmp_path, capsys):
    if not TB3.is_file():
        pytest.skip(f"{TB3} not present")
    out = tmp_path / "tb3.json"
    assert _run(["layout", "import", str(TB3), "-o", str(out)]) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["walls"] == len(Layout.load(out).walls) == 32
    grid = np.zeros((40, 40), dtype=np.int8)
    grid[[0, -1], :] = 100
    grid[:, [0, -1]] = 100
    _, yml = export_map_yaml(grid, GridSpec((0.0, 0.0), 0.05, (40, 40)), tmp_path)
    assert _run(["layout", "import", str(yml), "-o", str(tmp_path / "m.json")]) == 0
    assert len(Layout.load(tmp_path / "m.json").walls) == 4


def test_errors_exit_2(tmp_path, capsys):
    assert _run(["layout", "show", "-o", str(tmp_path / "x.png")]) == 2
    assert "--family" in capsys.readouterr().err
    assert _run(["layout", "import", str(tmp_path / "nope.sdf"), "-o", str(tmp_path / "x.json")]) == 2
    with pytest.raises(SystemExit):
        _run(["layout", "show", "--family", "castle", "-o", "x.png"])


def test_load_layout_arg_choices(tmp_path):
    assert load_layout_arg("house", 1).to_json() == generate("house", 1).to_json()
    assert load_layout_arg("compact").seed == 0
    with pytest.raises(ValueError, match="not both"):
        load_layout_arg("house", 1, tmp_path / "x.json")
    odd = tmp_path / "x.txt"
    odd.write_text("hello")
    with pytest.raises(ValueError, match="unknown layout file type"):
        load_layout_arg(path=odd)
    broken = tmp_path / "x.json"
    broken.write_text("{}")
    with pytest.raises(ValueError, match="not a layout JSON"):
        load_layout_arg(path=broken)


def test_draw_without_start_poses(tmp_path):
    layout = generate("compact", 1)
    layout.start_poses = []
    out = draw_layout(layout, tmp_path / "sub" / "n.png")
    assert out.read_bytes()[:8] == PNG_MAGIC
