"""The run report's summary of an episode log: anchors by their peak over the episode."""

from __future__ import annotations

import numpy as np

from services.recorder.mcap_log import McapLog
from services.runner.report import episode_summary
from shared.messages import AnchorsState
from shared.schema import Header, encode


def _state(tick: int, ids, p, q, active) -> AnchorsState:
    n = len(ids)
    return AnchorsState(
        header=Header(tick=tick, sim_time_s=0.1 * tick),
        ids=np.asarray(ids, np.int64),
        labels=["doorway"] * n,
        p_xy=np.asarray(p, np.float64).reshape(n, 2),
        q=np.asarray(q, np.float64),
        visible=np.zeros(n, bool),
        misses=np.zeros(n, np.int32),
        active=np.asarray(active, bool),
    )


def test_summary_keeps_every_anchor_with_its_peak_confidence_and_last_position(tmp_path):
    path = tmp_path / "episode.mcap"
    log = McapLog(path)
    states = [
        _state(1, [0], [[1.0, 2.0]], [0.3], [False]),
        _state(2, [0, 1], [[1.1, 2.0], [5.0, 5.0]], [0.65, 0.2], [True, False]),
        _state(3, [0, 1], [[1.2, 2.0], [5.0, 5.5]], [0.5, 0.25], [False, False]),
        _state(4, [1], [[5.0, 6.0]], [0.1], [False]),  # anchor 0 removed
    ]
    for s in states:
        log.raw("anchors/state", "anchors/state@1", s.header.tick * 100_000_000, encode(s))
    log.close()
    a = episode_summary(path)["anchors"]
    np.testing.assert_allclose(a["p_xy"], [[1.2, 2.0], [5.0, 6.0]])
    np.testing.assert_allclose(a["q_peak"], [0.65, 0.25])
    assert a["was_active"].tolist() == [True, False]


def test_summary_of_a_log_without_anchors_has_none(tmp_path):
    path = tmp_path / "episode.mcap"
    McapLog(path).close()
    a = episode_summary(path)["anchors"]
    assert a["p_xy"].shape == (0, 2) and a["q_peak"].shape == (0,)
