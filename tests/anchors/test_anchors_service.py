"""The anchors service over real Zenoh on loopback, against the core run in-process."""

from __future__ import annotations

import numpy as np
from bus_helpers import Collector

from services.anchors.anchors import AnchorParams, AnchorSet
from services.anchors.service import AnchorsService
from shared.messages import AnchorsState, Header, Observations
from shared.schema import encode


def observations(tick, points, s_det, s_geo, camera=True):
    n = len(points)
    return Observations(
        header=Header(tick=tick, sim_time_s=tick * 0.1, episode="ep1"), camera_tick=camera,
        points_xy=np.asarray(points, np.float64).reshape(-1, 2),
        s_det=np.full(n, s_det, np.float32), s_geo=np.full(n, s_geo, np.float32),
        r_depth=np.ones(n, np.float32), r_plane=np.ones(n, np.float32),
        rejected_boxes_xyxy=np.zeros((0, 4), np.float32), rejected_reasons=[])


def test_anchor_state_per_tick_matches_the_core(loopback):
    params = AnchorParams()
    loopback.add(AnchorsService(params, loopback.bus))
    client = loopback.connect()
    assert loopback.query("doorway/tb3/anchors/reset", {"episode": "ep1"}) == {"anchors": 0}
    out = Collector(client, "doorway/tb3/anchors/state", AnchorsState)
    ref = AnchorSet(params)
    ticks = []
    for k in range(12):
        camera = k % 2 == 0
        pts = [[1.0, 2.0], [4.0, 0.5]] if camera and k < 8 else []
        ticks.append(observations(k, pts, 0.9, 0.8, camera))
    # A message of an older episode must be ignored, not joined.
    stale = observations(3, [[9.0, 9.0]], 0.9, 0.9)
    stale.header.episode = "old"
    client.put("doorway/tb3/perception/observations", encode(stale))
    for m in ticks:
        client.put("doorway/tb3/perception/observations", encode(m))
        if m.camera_tick:
            ref.update(m.points_xy, m.s_det.astype(np.float64), m.s_geo.astype(np.float64))
    got = out.wait(12)
    out.close()
    assert [g.header.tick for g in got] == list(range(12))
    last, want = got[-1], ref.state()
    np.testing.assert_allclose(last.q, want.q)
    np.testing.assert_allclose(last.p_xy, want.p)
    assert last.misses.tolist() == want.misses.tolist()
    # Fused score 0.6*0.9 + 0.4*0.8 = 0.86; q after four matched cycles: 0.86 (1 - 0.7^4) ... x 0.3
    s = 0.6 * 0.9 + 0.4 * 0.8
    q = 0.3 * s
    for _ in range(3):
        q = 0.7 * q + 0.3 * s
    np.testing.assert_allclose(got[6].q, [q, q], rtol=1e-6)
    status = loopback.query("doorway/tb3/anchors/status")
    assert status["cycles"] == 6 and status["anchors"] == 2 and status["other_episode_dropped"] == 1
