"""The recorder service: every message of its robot in, the episode log and metrics out.

Not part of the lockstep chain: it may lag, but processes every message. One wildcard
subscriber on ``<prefix>/<robot>/**`` takes the raw payloads; its Zenoh callback only enqueues
``(key, bytes)``. The loop decodes and validates each message (rejections are counted by
reason, as everywhere), logs its raw bytes to the MCAP file, feeds the metrics and writes the
Foxglove views, in slices of ``slice_s`` so that queries are answered meanwhile.

Queryables besides the common ones:

- ``reset`` ``{"episode", "out_dir", "window_s", "meta": {...}}``: fetches the sim's
  ``ground_truth`` (the sim must be reset first), opens ``<out_dir>/episode.mcap``. With
  ``rejoin_tick`` (a restarted recorder, put back into its episode by the runner), the log
  segments already in ``out_dir`` are made whole (:func:`~services.recorder.mcap_log.recover_mcap`)
  and replayed into the metrics, and recording goes on in a new segment.
- ``latest`` ``{"topic"}``: the last message on a topic recorded in this episode.
- ``finish`` ``{"end_reason", "final_tick", "wait_s", "topics", "sim"}``: waits (bounded) until
  every per-tick topic of the episode reached ``final_tick`` and, with ``final_tick`` and no
  ``topics``, the sim's ``ended`` announcement arrived, writes ``metrics.json``,
  ``coverage.csv`` and ``runtime.json``, closes the log (joining its segments into one
  ``episode.mcap``), and answers the metrics.
- ``status``: live metrics (coverage, goals, anchors ...) besides the common fields, and
  ``live_url`` (``ws://127.0.0.1:<port>``) while the live Foxglove server runs.

What the log keeps is ``profile``'s (:data:`PROFILES`): every per-tick bus message raw (the
metrics' replay of a restarted recorder, ``replay`` for a restarted mapping and the run
folder's report read them), the camera's raw frames only in ``full``, and the Foxglove views
(:mod:`services.recorder.foxglove`), those of the camera except in ``light``. The views also go
to the live server (``live``, :mod:`services.recorder.live`) when it is enabled.
"""

from __future__ import annotations

import json
import logging
import os
import time
from collections import Counter
from pathlib import Path

import zenoh

from services.recorder import episode_files as ef
from services.recorder import metrics as em
from services.recorder.finish import finish_request, laggards, runtime_report
from services.recorder.mcap_log import McapLog, read_mcap, sim_time_ns
from services.recorder.metrics import EpisodeMetrics, GroundTruth
from services.recorder.params import PROFILES, RecorderParams, sensors_from_config
from services.recorder.recorded import AFTER_FINISH, HOLD_READY, TAKE, Recorded, admission
from services.recorder.view_sink import ViewSink
from shared import codec, keys
from shared.inbox import Inbox
from shared.schema import Rejected, for_topic, registered
from shared.service import LoopTimer, Service, main

__all__ = ["RecorderParams", "RecorderService", "sensors_from_config"]

log = logging.getLogger(__name__)

OTHER_KEYS = "<other keys>"  # the queue lane of keys no message schema names

# What ``replay`` answers: the inputs a restarted mapping rebuilds its layers from.
REPLAY_TOPICS = ("sim/frame", "perception/observations")


class RecorderService(Service):
    NAME = "recorder"
    # The thresholds the metrics recount with are those services' own (mapping.semantic,
    # scheduler.frontier), read from the configuration as theirs are.
    EXTRA_SECTIONS = ("mapping", "scheduler")
    params: RecorderParams
    idle_period_s = 0.005

    def setup(self) -> None:
        assert self.session is not None
        current = os.nice(0)
        if self.own_process and self.params.niceness > current:
            os.nice(self.params.niceness - current)  # this thread, the loop: Zenoh's keep theirs
        # Bounded by key like every service's inbox, but far deeper: the sim does not wait for
        # the recorder, and in a normal episode it must lag without losing a message.
        self._raw = Inbox(self.params.max_pending_per_topic)
        self.state = "idle"
        self.metrics: EpisodeMetrics | None = None
        self.log: McapLog | None = None
        self.out_dir: Path | None = None
        self.window_s: float | None = None
        self.meta: dict = {}
        self.recorded = Recorded()
        self.unknown_topics: Counter[str] = Counter()
        self.after_finish = 0
        self.processed = 0
        self.max_pending = 0
        self.reset_wall = 0.0
        self.replayed = 0
        self._replay_end_ns = 0
        self.message_timer = LoopTimer()
        self._held_ready: tuple[str, bytes] | None = None
        self.sensors_from = "defaults"
        self.sink = ViewSink(self.params.foxglove, PROFILES[self.params.profile].camera_views,
                             self.params.live)
        selector = f"{self.bus.prefix}/{self.bus.robot}/**"

        # One lane per topic a message schema names, one for every other key: made-up keys
        # must not add lanes without bound.
        known = {f"{self.bus.prefix}/{self.bus.robot}/{name.rsplit('@', 1)[0]}"
                 for name in registered()}

        def on_sample(sample: zenoh.Sample) -> None:
            key = str(sample.key_expr)
            self._raw.put(key if key in known else OTHER_KEYS, (key, sample.payload.to_bytes()))

        self._raw_sub = self.session.declare_subscriber(selector, on_sample)
        self.queryable("finish", self.on_finish)
        self.queryable("latest", self.on_latest)
        self.queryable("replay", self.on_replay)

    def teardown(self) -> None:
        self._raw_sub.undeclare()
        self.sink.close()
        if self.log is not None and not self.log.closed:
            log.warning("recorder stopping with episode %s unfinished: closing its log",
                        self.episode)
            self.log.close()

    # ------------------------------------------------------------------ control
    def on_reconfigure(self, changed: list[str]) -> None:
        # The metrics are built anew at every reset from the sections they read; the
        # recorder's own section shapes its log and live server, made once at start.
        rest = [n for n in changed if n not in self.EXTRA_SECTIONS]
        if rest:
            super().on_reconfigure(rest)

    def _episode_metrics(self, gt: GroundTruth) -> EpisodeMetrics:
        mapping, scheduler = self.extra_params.get("mapping"), self.extra_params.get("scheduler")
        return EpisodeMetrics(gt, self.params.metrics,
                              semantic=mapping.semantic if mapping is not None else None,
                              frontier=scheduler.frontier if scheduler is not None else None)

    def on_reset(self, request: dict) -> dict:
        out = request.get("out_dir")  # refused before anything of the episode changes
        if out is not None and not isinstance(out, str):
            raise ValueError(f"out_dir must be a path string, got {type(out).__name__}")
        out_dir = self.run_params.confine(out, "out_dir") if out else None
        if self.log is not None and not self.log.closed:
            log.warning("reset while episode was still recording: its log is closed unfinished")
            self.log.close()
        self.state = "resetting"
        self._drain_stale()
        self.recorded = Recorded()
        gt_tree = self._fetch_ground_truth()
        gt = GroundTruth.from_payload(gt_tree)
        sim_episode = str(gt_tree.get("episode", ""))
        if not self.episode:
            self.episode = sim_episode
        elif sim_episode != self.episode:
            raise ValueError(f"the sim holds episode {sim_episode!r}, not {self.episode!r}: "
                             "reset the sim with the same episode first")
        self.metrics = self._episode_metrics(gt)
        self.sink.new_episode()
        sensors, self.sensors_from = sensors_from_config(request.get("config"))
        window = request.get("window_s")
        self.window_s = float(window) if window is not None else None
        meta = request.get("meta", {})
        if not isinstance(meta, dict):
            raise ValueError("reset meta must be a JSON object")
        self.meta = meta
        self.after_finish = self.processed = self.max_pending = 0
        self.reset_wall = time.monotonic()
        self.out_dir = out_dir
        self.log = None
        self.replayed = 0
        earlier = (ef.segments(self.out_dir)
                   if self.out_dir is not None and self.rejoin_tick is not None else [])
        if earlier:
            self.state = "recording"  # the replay goes through _process, without logging
            self.replayed = self._replay(earlier)
        if self.out_dir is not None:
            self.out_dir.mkdir(parents=True, exist_ok=True)
            if not earlier:  # a new episode's log: no segment of an earlier one may join it
                for stale in ef.segments(self.out_dir)[1:]:
                    stale.unlink()
            self.log = McapLog(ef.segment_path(self.out_dir, len(earlier)), self.params.log_params)
            self.log.metadata("episode", {"episode": self.episode, "segment": str(len(earlier)),
                                          "profile": self.params.profile,
                                          **{k: json.dumps(v) for k, v in meta.items()}})
        # A rejoining recorder's segment gets the mounts again (at the tick it rejoins, so that
        # the joined log stays in time order); the ground truth is in the first segment.
        self.sink.start(self.log, sensors, gt, self._replay_end_ns if earlier else 0,
                        truth_to_log=not earlier)
        self.state = "recording"
        held, self._held_ready = self._held_ready, None
        if held is not None:
            self._process(*held)
        if earlier:
            log.warning("recorder: rejoined episode %s at tick %s: replayed %d messages of %d log "
                        "segment(s), recording on in %s", self.episode, self.rejoin_tick, self.replayed,
                        len(earlier), self.log.path if self.log else None)
        return {"episode": self.episode, "doorways": len(gt.doorway_centres_xy),
                "reachable_cells": gt.reachable_cells, "replayed": self.replayed,
                "reachable_area_m2": gt.reachable_cells * gt.spec.resolution_m**2,
                "mcap": str(self.log.path) if self.log else None}

    def _replay(self, paths: list[Path]) -> int:
        """Feed the bus messages of an episode's earlier log segments to the metrics (a
        restarted recorder's state is what it had written); a segment its killed writer left
        without a summary is rewritten whole first. Returns the messages replayed."""
        n = 0
        self._replay_end_ns = 0
        prefix = f"{self.bus.prefix}/{self.bus.robot}"
        known = registered()
        for path in paths:
            ef.make_whole(path, self.params.mcap)
            for m in read_mcap(path):
                if m.schema in known:
                    self._process(f"{prefix}/{m.topic}", m.data, replay=True)
                    n += 1
                    self._replay_end_ns = max(self._replay_end_ns, m.log_time_ns)
        return n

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

    def on_latest(self, request: dict) -> bytes:
        """The last message of this episode on ``request["topic"]``, as received (or, given
        ``request["tick"]``, that tick's, among the last RECENT_TICKS): what a restarted service
        re-seeds itself from, and the inputs of the tick it rejoins at."""
        topic, tick = request.get("topic"), request.get("tick")
        if not isinstance(topic, str):
            raise ValueError(f"latest needs a topic, got {str(topic)[:60]!r}")
        if tick is not None and (not isinstance(tick, int) or isinstance(tick, bool)):
            raise ValueError(f"latest: tick must be an integer, got {str(tick)[:60]!r}")
        self._process_pending(budget_s=1.0)  # what came before the question counts
        return self.recorded.message(topic, tick, self.episode)

    def on_replay(self, request: dict) -> bytes:
        """msgpack ``[[topic, payload], ...]``: every message of this episode on
        ``request["topics"]`` (some of :data:`REPLAY_TOPICS`) that its log holds, in the order
        logged, after what was queued is logged and the log flushed."""
        topics = request.get("topics")
        if (not isinstance(topics, list) or not topics
                or any(t not in REPLAY_TOPICS for t in topics)):
            raise ValueError(f"replay takes topics among {list(REPLAY_TOPICS)}, got {str(topics)[:80]}")
        if self.state != "recording" or self.out_dir is None or self.log is None:
            raise ValueError(f"no episode log to replay in state {self.state!r}")
        self._process_pending(budget_s=1.0)
        self.log.flush()
        wanted = set(topics)
        out = [[m.topic, m.data] for seg in ef.segments(self.out_dir)
               for m in read_mcap(seg, quiet=True) if m.topic in wanted]
        return codec.pack(out)

    def on_finish(self, request: dict) -> dict:
        if self.state != "recording" or self.metrics is None:
            raise ValueError(f"finish in state {self.state!r}: reset an episode first")
        req = finish_request(request, self.params.finish_wait_s)
        final_tick, sim = req.final_tick, req.sim
        missing = self._wait_for(final_tick, req.topics, req.wait_s)
        metrics = self.metrics.final(req.end_reason, final_tick)
        gaps = em.log_gaps(metrics, sim, self.run_params.max_lost_ticks)
        lost = em.lost_ticks(metrics, sim)
        problems = em.episode_problems(metrics, missing, gaps, self.run_params.max_degraded_ticks)
        if self.log is not None and self.log.capped:
            problems.append(
                f"the log reached recorder.mcap.max_bytes ({self.log.params.max_bytes} bytes) at "
                f"sim time {self.log.capped_at_ns / 1e9:.1f} s: {sum(self.log.capped.values())} "
                "messages after it are not in episode.mcap (raise the cap, or record with "
                "recorder.profile light)")
        segs = ef.segments(self.out_dir) if self.out_dir is not None else []
        metrics.update({"complete": not missing and not gaps and not lost, "lost_ticks": lost,
                        "log_segments": len(segs),
                        "problems": problems, "window_s": self.window_s, "meta": self.meta,
                        "messages": dict(sorted(self.recorded.messages.items()))})
        runtime = self._runtime(missing)
        files: dict[str, str] = {}
        if self.out_dir is not None:
            files["metrics"] = str(ef.write_json(self.out_dir / ef.METRICS_FILE, metrics))
            t, c = self.metrics.curve(final_tick)
            files["coverage"] = str(ef.write_coverage_csv(self.out_dir / ef.COVERAGE_FILE, t, c))
        if self.log is not None:
            self.log.close()
            path = ef.join_segments(self.out_dir, segs, self.params.mcap) if len(segs) > 1 else self.log.path
            files["mcap"] = str(path)
            runtime["recorder"]["mcap_bytes"] = path.stat().st_size
        if self.out_dir is not None:
            files["runtime"] = str(ef.write_json(self.out_dir / ef.RUNTIME_FILE, runtime))
        self.state = "finished"
        return {"metrics": metrics, "missing": missing, "files": files,
                "runtime": {k: v for k, v in runtime.items() if k != "services"}}

    def _wait_for(self, final_tick: int | None, topics: list | None, wait_s: float) -> dict:
        """Process messages until every expected topic reached ``final_tick``; returns the
        laggards ``{topic: last tick seen}`` (empty when complete)."""
        deadline = time.monotonic() + max(wait_s, 0.0)
        while True:
            self._process_pending(budget_s=None)
            r = self.recorded
            missing = laggards(final_tick, topics, r.last_ticks, list(r.messages), r.sim_ended)
            if not missing or time.monotonic() >= deadline:
                if missing:
                    target = final_tick if final_tick is not None else r.last_ticks.get("sim/frame", -1)
                    log.warning("finish: gave up waiting for tick %d of %s", target, missing)
                return missing
            item = self._raw.get(0.02)
            if item is not None:
                self._process(*item)

    def _runtime(self, missing: dict) -> dict:
        statuses = self._service_statuses()
        return runtime_report(self.episode, time.monotonic() - self.reset_wall, statuses, missing, {
            "processed": self.processed, "max_pending": self.max_pending,
            "loop": self.timer.to_dict(), "messages": self.message_timer.to_dict(),
            "rejected": dict(self.rejected), "unknown_topics": dict(self.unknown_topics),
            "mcap_messages": dict(self.log.counts) if self.log else {},
            "mcap_flushes": self.log.flushes if self.log else 0})

    def _service_statuses(self) -> dict[str, dict]:
        """Every other live service's ``status`` reply, asked all at once.

        The names are the default stack's (``deploy/stack.yaml``) and those of the liveliness
        tokens found: a liveliness query from a busy peer does not always see every token in time.
        """
        from shared import supervisor

        assert self.session is not None
        timeout = self.params.status_timeout_s
        names = set(supervisor.stack_services())
        for reply in self.session.liveliness().get(keys.all_alive(self.bus.robot, self.bus.prefix),
                                                   timeout=timeout):
            if reply.ok is not None:
                names.add(keys.split(str(reply.ok.key_expr))[2])
        names.discard(self.NAME)
        pending = {n: self.session.get(
            keys.service_key(n, "status", self.bus.robot, self.bus.prefix), timeout=timeout)
            for n in sorted(names)}
        out = {}
        for name, replies in pending.items():
            for reply in replies:
                if reply.ok is not None:
                    try:
                        out[name] = json.loads(reply.ok.payload.to_bytes())
                    except ValueError:
                        log.warning("status of %s is not JSON", name)
        return out

    # ------------------------------------------------------------------ messages
    def on_idle(self, now_wall_s: float) -> None:
        self._process_pending(budget_s=self.params.slice_s)
        self.sink.idle()

    def _process_pending(self, budget_s: float | None) -> None:
        end = time.perf_counter() + budget_s if budget_s is not None else None
        self.max_pending = max(self.max_pending, len(self._raw))
        while end is None or time.perf_counter() < end:
            item = self._raw.get(0.0)
            if item is None:
                return
            self._process(*item)

    def _drain_stale(self) -> None:
        """Messages queued before a reset belong to the previous episode or none."""
        while (item := self._raw.get(0.0)) is not None:
            self._process(*item)

    def _process(self, key: str, payload: bytes, replay: bool = False) -> None:
        """Decode, check and take one message: metrics, then (unless ``replay``: a message of
        an earlier log segment) the log and the Foxglove views."""
        parts = key.split("/")
        if len(parts) != 4 or parts[2] == self.NAME:
            return
        topic = f"{parts[2]}/{parts[3]}"
        try:
            cls = for_topic(topic)
        except KeyError:
            self.unknown_topics[topic] += 1
            return
        msg = self.checked(topic, payload, cls)
        if msg is None:
            return
        is_episode = topic == "sim/episode"
        verdict = admission(self.state, self.episode, msg.header.episode, topic,
                            msg.state if is_episode else None)
        if verdict != TAKE:
            if verdict == HOLD_READY:
                self._held_ready = (key, payload)
            elif verdict == AFTER_FINISH:
                self.after_finish += 1
            else:
                self.other_episode += 1
            return
        tick = msg.header.tick
        if not replay and not self.horizon.admit(topic, tick):  # shared.tick_horizon
            self._reject(topic, Rejected("future_tick", f"tick {tick} is past {self.horizon.limit}"))
            return
        t0 = time.perf_counter()
        self.processed += 1
        self.received[topic] += 1
        self.recorded.take(topic, tick, payload, ended=is_episode and msg.state == "ended")
        t_ns = sim_time_ns(msg.header.sim_time_s)
        try:
            assert self.metrics is not None and self.sink.views is not None
            self.metrics.update(topic, msg)
            if not replay:
                if self.log is not None:
                    self.log.raw(topic, msg.header.schema, t_ns, payload)
                self.sink.message(topic, msg, t_ns, self.metrics)
                if self.log is not None and topic == "sim/frame":
                    self.log.tick(msg.header.sim_time_s)
        except Exception:
            self.handler_errors += 1
            log.exception("recorder: %s of tick %d failed", topic, tick)
        if topic == "sim/frame":
            self.last_tick = max(self.last_tick, tick)
        self.message_timer.add((time.perf_counter() - t0) * 1e3)

    def status_extra(self) -> dict:
        live = self.sink.live
        return {
            "state": self.state,
            "pending": len(self._raw),
            "raw_queue": self._raw.stats(),
            "processed": self.processed,
            "replayed": self.replayed,
            "message_ms": self.message_timer.to_dict(),
            "after_finish_dropped": self.after_finish,
            "unknown_topics": dict(self.unknown_topics),
            "last_ticks": dict(sorted(self.recorded.last_ticks.items())),
            "live": self.metrics.live() if self.metrics is not None else None,
            "mcap": ({"path": str(self.log.path), "messages": sum(self.log.counts.values()),
                      "bytes_logged": sum(self.log.bytes.values()), "flushes": self.log.flushes,
                      "file_bytes": self.log.file_bytes, "capped": sum(self.log.capped.values()),
                      "closed": self.log.closed} if self.log is not None else None),
            "profile": self.params.profile,
            "tf_static_from": self.sensors_from,
            "views_rejected": dict(self.sink.rejected),
            "live_url": live.url if live is not None else None,
            "live_error": self.sink.live_error,
            "live_view": live.stats() if live is not None else None,
        }



if __name__ == "__main__":
    raise SystemExit(main(RecorderService))
