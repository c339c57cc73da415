from __future__ import annotations

import pytest

from shared import keys


def test_key_layout():
    assert keys.topic_key("anchors/state") == "doorway/tb3/anchors/state"
    assert keys.alive_key("mapping", robot="r2", prefix="lab") == "lab/r2/mapping/alive"
    assert keys.all_alive("r2") == "doorway/r2/*/alive"
    assert keys.split("doorway/tb3/sim/frame") == ("doorway", "tb3", "sim", "frame")


@pytest.mark.parametrize("bad", ["sim", "sim/frame/x", "sim/*", "sim/$x"])
def test_bad_topics_refused(bad):
    with pytest.raises(ValueError):
        keys.topic_key(bad)


def test_bad_robot_refused():
    with pytest.raises(ValueError, match="robot"):
        keys.topic_key("sim/frame", robot="a/b")
