"""The recorder service: every message of its robot in, the episode log and metrics out.

Not part of the lockstep chain: it may lag, but processes every message. One wildcard
subscriber on ``<prefix>/<robot>/**`` takes the raw payloads; its Zenoh callback only enqueues
``(key, bytes)``. The loop decodes and validates each message (rejections are counted by
reason, as everywhere) and hands it to the episode's recording
(:mod:`services.recorder.recording`: the metrics, the log and the Foxglove views), in slices
of ``slice_s`` so that queries are answered meanwhile.

Queryables besides the common ones (:class:`~services.recorder.recording.Recording` answers):

- ``reset`` ``{"episode", "out_dir", "window_s", "meta": {...}}``: fetches the sim's
  ``ground_truth`` (the sim must be reset first), opens ``<out_dir>/episode.mcap``; with
  ``rejoin_tick`` (a restarted recorder), its earlier log segments are replayed first.
- ``latest`` ``{"topic", "tick"}``: the last message on a topic recorded in this episode.
- ``replay`` ``{"topics"}``: every message of this episode on those topics that its log holds.
- ``finish`` ``{"end_reason", "final_tick", "wait_s", "topics", "sim"}``: waits (bounded) for
  the final tick, writes ``metrics.json``, ``coverage.csv`` and ``runtime.json``, closes the
  log, and answers the metrics.
- ``status``: live metrics (coverage, goals, anchors ...) besides the common fields, and
  ``live_url`` (``ws://127.0.0.1:<port>``) while the live Foxglove server runs.
"""

from __future__ import annotations

import os

import zenoh

from services.recorder.finish import service_statuses
from services.recorder.params import RecorderParams, sensors_from_config
from services.recorder.recorded import OTHER_EPISODE, TAKE
from services.recorder.recording import Recording, episode_truth
from shared import codec, keys
from shared.schema import Rejected
from shared.service import LoopTimer, Service, main

__all__ = ["RecorderParams", "RecorderService", "sensors_from_config"]


class RecorderService(Service):
    NAME = "recorder"
    # The thresholds the metrics recount with are those services' own (mapping.semantic,
    # scheduler.frontier, navigator.costmap), read from the configuration as theirs are.
    EXTRA_SECTIONS = ("mapping", "scheduler", "navigator")
    params: RecorderParams
    idle_period_s = 0.005

    def setup(self) -> None:
        assert self.session is not None
        current = os.nice(0)
        if self.own_process and self.params.niceness > current:
            os.nice(self.params.niceness - current)  # this thread, the loop: Zenoh's keep theirs
        prefix = f"{self.bus.prefix}/{self.bus.robot}"
        self.rec = Recording(self.params, self.run_params, prefix, self._process, LoopTimer())

        def on_sample(sample: zenoh.Sample) -> None:
            self.rec.queue.put(str(sample.key_expr), sample.payload.to_bytes())

        self._raw_sub = self.session.declare_subscriber(f"{prefix}/**", on_sample)
        self.queryable("finish", self.on_finish)
        self.queryable("latest", lambda request: self.rec.latest(request, self.episode))
        self.queryable("replay", lambda request: codec.pack(self.rec.replay(request)))

    def teardown(self) -> None:
        self._raw_sub.undeclare()
        self.rec.close(self.episode)

    def on_reconfigure(self, changed: list[str]) -> None:
        # The metrics are built anew at every reset from the sections they read; the
        # recorder's own section shapes its log and live server, made once at start.
        rest = [n for n in changed if n not in self.EXTRA_SECTIONS]
        if rest:
            super().on_reconfigure(rest)

    def on_reset(self, request: dict) -> dict:
        out_dir = self.rec.begin(request)
        gt, self.episode = episode_truth(self._fetch_ground_truth(), self.episode)
        return self.rec.start(request, self.episode, out_dir, gt, self.rejoin_tick, self.extra_params)

    def _fetch_ground_truth(self) -> dict:
        assert self.session is not None
        key = keys.service_key("sim", "ground_truth", self.bus.robot, self.bus.prefix)
        errors = []
        for reply in self.session.get(key, timeout=self.params.ground_truth_timeout_s):
            if reply.ok is not None:
                tree = codec.unpack(reply.ok.payload.to_bytes())
                if not isinstance(tree, dict):
                    raise ValueError(f"{key} answered {type(tree).__name__}, not a map")
                return tree
            errors.append(reply.err.payload.to_bytes().decode(errors="replace"))
        if errors:
            raise ValueError(f"{key} answered an error: {errors[0]}")
        raise ValueError(f"no answer from {key} within {self.params.ground_truth_timeout_s} s: "
                         "is the sim bridge up and reset?")

    def on_finish(self, request: dict) -> dict:
        req = self.rec.finish_request(request)
        missing = self.rec.wait_for(req)
        return self.rec.finish(req, missing, self.episode, self._service_statuses,
                               loop=self.timer.to_dict(), rejected=dict(self.rejected))

    def _service_statuses(self) -> dict[str, dict]:
        """Every other live service's ``status`` reply, asked all at once: the default stack's
        (``deploy/stack.yaml``) and those whose liveliness tokens are found (a liveliness query
        from a busy peer does not always see every token in time)."""
        from shared import supervisor

        assert self.session is not None
        timeout, robot, prefix = self.params.status_timeout_s, self.bus.robot, self.bus.prefix
        names = set(supervisor.stack_services()) | {
            keys.split(str(reply.ok.key_expr))[2] for reply in self.session.liveliness().get(
                keys.all_alive(robot, prefix), timeout=timeout) if reply.ok is not None}
        pending = {n: self.session.get(keys.service_key(n, "status", robot, prefix), timeout=timeout)
                   for n in sorted(names - {self.NAME})}
        return service_statuses({n: [r.ok.payload.to_bytes() for r in replies if r.ok is not None]
                                 for n, replies in pending.items()})

    def on_idle(self, now_wall_s: float) -> None:
        self.rec.idle()

    def _process(self, key: str, payload: bytes, replay: bool = False) -> None:
        """Decode and check one message, counted as every service counts its own, and hand it
        to the recording (``replay``: a message of an earlier log segment)."""
        if (found := self.rec.topic_of(key, self.NAME)) is None:
            return
        topic, cls = found
        if (msg := self.checked(topic, payload, cls)) is None:
            return
        tick = msg.header.tick
        verdict = self.rec.admit(key, payload, topic, msg, self.episode)
        if verdict != TAKE:
            if verdict == OTHER_EPISODE:
                self.other_episode += 1
            return
        if not replay and not self.horizon.admit(topic, tick):  # shared.tick_horizon
            self._reject(topic, Rejected("future_tick", f"tick {tick} is past {self.horizon.limit}"))
            return
        self.received[topic] += 1
        if not self.rec.take(topic, payload, msg, replay):
            self.handler_errors += 1
        if topic == "sim/frame":
            self.last_tick = max(self.last_tick, tick)

    def status_extra(self) -> dict:
        return self.rec.status()


if __name__ == "__main__":
    raise SystemExit(main(RecorderService))
