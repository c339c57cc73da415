"""The recorder's parameters load through the project's configuration like every section."""

from __future__ import annotations

import pytest

from services.recorder.service import RecorderParams
from shared import config as cfg


def test_nested_recorder_params_accept_overrides_and_refuse_unknown_keys():
    conf = cfg.load(None, sets=["recorder.metrics.anchor_match_radius_m=0.4",
                                "recorder.mcap.exclude_topics=[sim/rgbd]",
                                "recorder.metrics.coverage_thresholds=[0.5, 0.9]"],
                    sections={"recorder": RecorderParams})
    p = conf["recorder"]
    assert p.metrics.anchor_match_radius_m == 0.4
    assert p.mcap.exclude_topics == ("sim/rgbd",)
    assert p.metrics.coverage_thresholds == (0.5, 0.9)
    assert p.foxglove == RecorderParams().foxglove
    with pytest.raises(cfg.ConfigError, match="unknown config key 'recorder.metrics.radius'"):
        cfg.load(None, sets=["recorder.metrics.radius=1"], sections={"recorder": RecorderParams})
