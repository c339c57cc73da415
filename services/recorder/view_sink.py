"""Where the recorder's Foxglove views go: into the episode log (when ``foxglove.enabled``)
and to the live server (when ``live.enabled`` and it started)."""

from __future__ import annotations

import logging
from collections import Counter

from services.recorder import foxglove as fx
from services.recorder.foxglove import FoxgloveParams, FoxgloveViews
from services.recorder.live import LiveParams, LiveView
from services.recorder.mcap_log import McapLog
from services.recorder.metrics import EpisodeMetrics, GroundTruth

log = logging.getLogger(__name__)


class ViewSink:
    """The views of an episode's messages, and the live server they also go to."""

    def __init__(self, params: FoxgloveParams, camera: bool, live: LiveParams):
        self.params = params
        self.camera = camera  # the camera's views, as the recorder's profile says
        self.views: FoxgloveViews | None = None
        self.log: McapLog | None = None
        self.static: list = []  # this episode's static views: /tf_static, the ground truth
        self.live_ns = 0  # the latest log time sent live: what a resend is stamped with
        self.rejected: Counter[str] = Counter()
        self.live: LiveView | None = None
        self.live_error: str | None = None
        if live.enabled:
            try:
                self.live = LiveView(live, {
                    topic: (name, fx.schema(name)) for topic, name in fx.TOPICS.items()
                    if camera or topic not in fx.CAMERA_TOPICS})
                log.info("recorder: live Foxglove views at %s", self.live.url)
            except Exception as exc:  # a port taken, say: record on without the live view
                self.live_error = f"live server on {live.host}:{live.port} did not start: {exc}"
                log.error("recorder: %s", self.live_error)

    def new_episode(self) -> None:
        """Views made anew for an episode; nothing is written until :meth:`start`."""
        self.views = FoxgloveViews(self.params, camera=self.camera)
        self.rejected = Counter()
        self.live_ns = 0

    def start(self, episode_log: McapLog | None, sensors, gt: GroundTruth,
              t0_ns: int, truth_to_log: bool) -> None:
        """Write the episode's static views (the mounts of ``sensors``, the sim's
        :class:`~sim_bridge.sensors.SensorParams`) at ``t0_ns`` into ``episode_log`` (the
        ground truth only where ``truth_to_log``: it is in a log's first segment) and send them
        live."""
        assert self.views is not None
        self.log = episode_log
        self.static = self.views.static(sensors, 0)
        self.emit(self.static, t0_ns)
        truth = self.views.ground_truth(gt.spec, gt.reachable, gt.doorway_centres_xy)
        self.emit(truth, t0_ns, to_log=truth_to_log)
        self.static += truth

    def message(self, topic: str, msg, t_ns: int, metrics: EpisodeMetrics) -> None:
        """The views of one message; the metrics are only read here, never changed."""
        to_log = self.log is not None and self.params.enabled
        if not to_log and self.live is None:
            return
        assert self.views is not None
        views = self.views.on_message(topic, msg, t_ns)
        if topic == "map/occupancy":  # coverage moves with the map
            views += self.views.doorway_metrics(metrics.running(), t_ns)
        if self.live is not None and self.live.resend_due():
            self.resend(t_ns)
        self.emit(views, t_ns, to_log=to_log)

    def idle(self) -> None:
        if self.live is not None and self.views is not None and self.live.resend_due():
            self.resend(self.live_ns)  # a viewer joined while nothing moves

    def resend(self, t_ns: int) -> None:
        """What a viewer that just subscribed would otherwise wait for or never get: the
        static views and the last grids (the protocol latches nothing)."""
        assert self.views is not None
        self.emit(self.static + list(self.views.latched.values()), t_ns, to_log=False)

    def emit(self, views: list, t_ns: int, to_log: bool = True) -> None:
        """Write ``views`` ``[(topic, schema, obj)]`` at log time ``t_ns`` into the log (when
        ``to_log`` and views are logged at all) and to the live server; a view JSON cannot
        carry (a NaN in a message that allows one) is counted by topic and dropped."""
        to_log = to_log and self.log is not None and self.params.enabled
        for topic, schema_name, obj in views:
            try:
                data = fx.to_json(obj)
            except ValueError:
                self.rejected[topic] += 1
                continue
            if to_log:
                self.log.view(topic, schema_name, t_ns, data)
            if self.live is not None:
                self.live.publish(topic, t_ns, data)
                self.live_ns = max(self.live_ns, t_ns)

    def close(self) -> None:
        if self.live is not None:
            self.live.close()
