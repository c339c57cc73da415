"""The anchors service: perception/observations in, anchors/state out, once per tick.

One update cycle (eq. 7-12) runs per processed camera frame; on the other ticks the state is
republished unchanged, so that downstream stages can join every tick.
"""

from __future__ import annotations

import numpy as np

from services.anchors.anchors import AnchorParams, AnchorSet
from shared.messages import AnchorsState, Observations
from shared.service import Service, main


class AnchorsService(Service):
    NAME = "anchors"
    params: AnchorParams

    def setup(self) -> None:
        self.anchors = AnchorSet(self.params)
        self.cycles = 0
        self.created_total = 0
        self.join({"perception/observations": 0}, self.on_tick)

    def on_reset(self, request: dict) -> dict:
        self.anchors.reset()
        self.cycles = 0
        return {"anchors": 0}

    def on_tick(self, tick: int, msgs: dict) -> None:
        obs: Observations = msgs["perception/observations"]
        if obs.camera_tick:
            self.anchors.update(np.asarray(obs.points_xy), np.asarray(obs.s_det, np.float64),
                                np.asarray(obs.s_geo, np.float64))
            self.cycles += 1
        st = self.anchors.state()
        self.publish("anchors/state", AnchorsState(
            header=self.header(tick, obs.header.sim_time_s),
            ids=st.id.astype(np.int64), labels=[str(x) for x in st.label],
            p_xy=st.p.astype(np.float64).reshape(-1, 2), q=st.q.astype(np.float64),
            visible=st.visible.astype(bool), misses=st.misses.astype(np.int32),
            active=st.active.astype(bool)))

    def status_extra(self) -> dict:
        st = self.anchors.state()
        return {"cycles": self.cycles, "anchors": len(st), "active": int(st.active.sum()),
                "visible": int(st.visible.sum())}


if __name__ == "__main__":
    raise SystemExit(main(AnchorsService))
