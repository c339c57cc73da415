"""What an experiment prints of each episode's time beyond stepping."""

from __future__ import annotations

import json

from services.runner.cli import beyond_stepping_s


def test_time_beyond_stepping_is_the_episodes_wall_less_its_sim_time_over_its_speed(tmp_path):
    (tmp_path / "runtime.json").write_text(json.dumps(
        {"real_time_factor": 5.0, "services": {"sim": {"sim_time_s": 30.0}}}))
    assert beyond_stepping_s(tmp_path, 10.0) == 4.0  # 30 sim s at 5x: 6 s of stepping
    (tmp_path / "runtime.json").write_text(json.dumps({"real_time_factor": None, "services": {}}))
    assert beyond_stepping_s(tmp_path, 10.0) is None
    assert beyond_stepping_s(tmp_path / "missing", 10.0) is None
