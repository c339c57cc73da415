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

import dataclasses
import json
import logging
import os
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import zenoh

from services.recorder import episode_files as ef
from services.recorder import foxglove as fx
from services.recorder.foxglove import FoxgloveParams, FoxgloveViews
from services.recorder.live import LiveParams, LiveView
from services.recorder.mcap_log import (
    McapLog,
    McapParams,
    concat_mcap,
    is_complete,
    read_mcap,
    recover_mcap,
    sim_time_ns,
)
from services.recorder.metrics import (
    EpisodeMetrics,
    GroundTruth,
    MetricsParams,
    episode_problems,
    log_gaps,
    lost_ticks,
)
from shared import codec, keys
from shared.inbox import Inbox
from shared.params import Params, param
from shared.schema import Rejected, decode, for_topic, registered
from shared.service import LoopTimer, Service, main
from sim_bridge.sensors import CameraParams, LidarParams, SensorParams

RECENT_TICKS = 4  # messages of each topic kept by tick for recorder/latest {"tick": k}
log = logging.getLogger(__name__)

OTHER_KEYS = "<other keys>"  # the queue lane of keys no message schema names

# What ``replay`` answers: the inputs a restarted mapping rebuilds its layers from.
REPLAY_TOPICS = ("sim/frame", "perception/observations")

# Topics not published on every tick: finish does not wait for them.
SPARSE_TOPICS = ("sim/rgbd", "sim/episode")


@dataclass(frozen=True)
class Profile:
    """What a ``recorder.profile`` keeps beyond every per-tick bus message and the views."""

    raw_camera: bool  # sim/rgbd as received (95 % of a full log)
    camera_views: bool  # /camera/image/compressed, /camera/depth, /camera/calibration


PROFILES = {"full": Profile(raw_camera=True, camera_views=True),
            "default": Profile(raw_camera=False, camera_views=True),
            "light": Profile(raw_camera=False, camera_views=False)}
CAMERA_TOPIC = "sim/rgbd"


@dataclass(frozen=True)
class RecorderParams(Params):
    """The recorder service: metrics, the episode log and its Foxglove views."""

    metrics: MetricsParams = param(MetricsParams(), "how an episode is scored")
    profile: str = param(
        "default", "what the log keeps: full (every bus message raw, camera frames included: "
        "1.4 MB per sim second), default (every bus message raw but the camera's, which the "
        "views show as JPEG and a depth image), light (default without the camera views)",
        source="doorway-explorer", choices=PROFILES)
    mcap: McapParams = param(McapParams(), "the episode log")
    foxglove: FoxgloveParams = param(FoxgloveParams(), "Foxglove views written into the log")
    live: LiveParams = param(LiveParams(), "the Foxglove views served live over WebSocket")
    ground_truth_timeout_s: float = param(
        10.0, "wall time reset waits for the sim's ground truth", source="doorway-explorer")
    finish_wait_s: float = param(
        10.0, "wall time finish waits at most for the final tick's messages (a finish asking "
        "for longer waits this long: the recorder answers no query meanwhile)", source="doorway-explorer")
    status_timeout_s: float = param(
        2.0, "wall time finish waits for each service's status (runtime.json)",
        source="doorway-explorer")
    max_pending_per_topic: int = param(
        4096, "messages of one key the recorder holds unlogged; beyond, the oldest is dropped and "
        "counted (status raw_queue.dropped, and the episode then misses ticks)",
        source="doorway-explorer (docs/architecture.md Zenoh topology)")
    slice_s: float = param(
        0.05, "wall time of message processing between two looks at the query queue",
        source="doorway-explorer")
    niceness: int = param(
        10, "CPU niceness the recorder runs at (raised at start, never lowered): it is off "
        "the lockstep's path, so on a busy host the stages the sim waits for go first",
        source="doorway-explorer", ge=-20, le=19)

    @property
    def log_params(self) -> McapParams:
        """``mcap`` with the topics ``profile`` leaves out added to ``exclude_topics``."""
        dropped = () if PROFILES[self.profile].raw_camera else (CAMERA_TOPIC,)
        keep = tuple(self.mcap.exclude_topics)
        return dataclasses.replace(self.mcap, exclude_topics=keep + tuple(
            t for t in dropped if t not in keep))


def sensors_from_config(tree: object) -> tuple[SensorParams, str]:
    """The sim's sensor mounts from an episode's configuration ``tree`` (its ``sim.sensors``;
    the recorder does not load the sim's section, whose module needs SAPIEN), and where they
    came from: the defaults where the tree has none or holds what the params refuse."""
    node = tree.get("sim", {}).get("sensors") if isinstance(tree, dict) and isinstance(
        tree.get("sim"), dict) else None
    if not isinstance(node, dict):
        return SensorParams(), "defaults"
    try:
        cam, lidar = node.get("camera", {}), node.get("lidar", {})
        return SensorParams(camera=dataclasses.replace(CameraParams(), **cam),
                            lidar=dataclasses.replace(LidarParams(), **lidar)), "config"
    except (TypeError, ValueError) as exc:
        log.warning("recorder: sim.sensors of the episode's config refused (%s): /tf_static "
                    "from the defaults", exc)
        return SensorParams(), f"defaults ({str(exc)[:120]})"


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
        if self.params.niceness > current:
            os.nice(self.params.niceness - current)
        # Bounded by key like every service's inbox, but far deeper: the sim does not wait for
        # the recorder, and in a normal episode it must lag without losing a message.
        self._raw = Inbox(self.params.max_pending_per_topic)
        self.state = "idle"
        self.metrics: EpisodeMetrics | None = None
        self.views: FoxgloveViews | None = None
        self.log: McapLog | None = None
        self.out_dir: Path | None = None
        self.window_s: float | None = None
        self.meta: dict = {}
        self.last_ticks: dict[str, int] = {}
        self.episode_messages: Counter[str] = Counter()
        self.unknown_topics: Counter[str] = Counter()
        self.after_finish = 0
        self.processed = 0
        self.max_pending = 0
        self.reset_wall = 0.0
        self.replayed = 0
        self._replay_end_ns = 0
        self.message_timer = LoopTimer()
        self._held_ready: tuple[str, bytes] | None = None
        self._static: list = []  # this episode's static views: /tf_static, the ground truth
        self._live_ns = 0  # the latest log time sent live: what a resend is stamped with
        self.sensors_from = "defaults"
        self.views_rejected: Counter[str] = Counter()
        self.live: LiveView | None = None
        self.live_error: str | None = None
        if self.params.live.enabled:
            try:
                camera = PROFILES[self.params.profile].camera_views
                self.live = LiveView(self.params.live, {
                    topic: (name, fx.schema(name)) for topic, name in fx.TOPICS.items()
                    if camera or topic not in fx.CAMERA_TOPICS})
                log.info("recorder: live Foxglove views at %s", self.live.url)
            except Exception as exc:  # a port taken, say: record on without the live view
                self.live_error = f"live server on {self.params.live.host}:{self.params.live.port} " \
                                  f"did not start: {exc}"
                log.error("recorder: %s", self.live_error)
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
        self.latest: dict[str, bytes] = {}
        # The last few messages of each topic by tick: a service rejoining at tick k with an
        # input lagged by d (run.pipeline) needs that input of tick k - d, not the newest.
        self.recent: dict[str, dict[int, bytes]] = {}

    def teardown(self) -> None:
        self._raw_sub.undeclare()
        if self.live is not None:
            self.live.close()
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
        self.latest = {}
        self.recent = {}
        gt_tree = self._fetch_ground_truth()
        gt = GroundTruth.from_payload(gt_tree)
        sim_episode = str(gt_tree.get("episode", ""))
        if not self.episode:
            self.episode = sim_episode
        elif sim_episode != self.episode:
            raise ValueError(f"the sim holds episode {sim_episode!r}, not {self.episode!r}: "
                             "reset the sim with the same episode first")
        self.metrics = self._episode_metrics(gt)
        self.views = FoxgloveViews(self.params.foxglove,
                                   camera=PROFILES[self.params.profile].camera_views)
        sensors, self.sensors_from = sensors_from_config(request.get("config"))
        self.views_rejected = Counter()
        self._live_ns = 0
        window = request.get("window_s")
        self.window_s = float(window) if window is not None else None
        meta = request.get("meta", {})
        if not isinstance(meta, dict):
            raise ValueError("reset meta must be a JSON object")
        self.meta = meta
        self.last_ticks = {}
        self.episode_messages = Counter()
        self.sim_ended = False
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
        t0 = self._replay_end_ns if earlier else 0
        self._static = self.views.static(sensors, 0)
        self._emit(self._static, t0)
        truth = self.views.ground_truth(gt.spec, gt.reachable, gt.doorway_centres_xy)
        self._emit(truth, t0, log=not earlier)
        self._static += truth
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
            if not is_complete(path):
                tmp = path.with_name(path.name + ".recovering")
                recover_mcap(path, tmp, self.params.mcap)
                os.replace(tmp, path)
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
        if topic not in self.latest:
            raise ValueError(f"no {topic} recorded in episode {self.episode!r} yet")
        if tick is None:
            return self.latest[topic]
        if tick not in self.recent.get(topic, {}):
            raise ValueError(f"no {topic} of tick {tick} among the last {RECENT_TICKS} recorded")
        return self.recent[topic][tick]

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
        end_reason = request.get("end_reason")
        if not isinstance(end_reason, str) or not end_reason:
            raise ValueError("finish needs end_reason, e.g. \"window\", \"done\", \"timeout\"")
        final_tick = request.get("final_tick")
        if final_tick is not None and (isinstance(final_tick, bool)
                                       or not isinstance(final_tick, int)):
            raise ValueError(f"final_tick must be an integer, got {final_tick!r}")
        if final_tick is not None and final_tick < 0:
            raise ValueError(f"final_tick must be >= 0, got {final_tick}")
        topics = request.get("topics")
        if topics is not None and not (isinstance(topics, list)
                                       and all(isinstance(t, str) for t in topics)):
            raise ValueError("topics must be a list of topic names")
        wait_s = request.get("wait_s", self.params.finish_wait_s)
        if isinstance(wait_s, bool) or not isinstance(wait_s, (int, float)) or not wait_s >= 0:
            raise ValueError(f"wait_s must be a number >= 0, got {wait_s!r}")
        # Capped: the loop waits here, and status, latest and every other query wait with it.
        missing = self._wait_for(final_tick, topics, min(float(wait_s), self.params.finish_wait_s))
        metrics = self.metrics.final(end_reason, final_tick)
        sim = request.get("sim") if isinstance(request.get("sim"), dict) else None
        gaps = log_gaps(metrics, sim, self.run_params.max_lost_ticks)
        lost = lost_ticks(metrics, sim)
        problems = episode_problems(metrics, missing, gaps, self.run_params.max_degraded_ticks)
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
                        "messages": dict(sorted(self.episode_messages.items()))})
        runtime = self._runtime(missing)
        files: dict[str, str] = {}
        if self.out_dir is not None:
            files["metrics"] = str(ef.write_json(self.out_dir / ef.METRICS_FILE, metrics))
            t, c = self.metrics.curve(final_tick)
            files["coverage"] = str(ef.write_coverage_csv(self.out_dir / ef.COVERAGE_FILE, t, c))
        if self.log is not None:
            self.log.close()
            path = self._join_segments(segs) if len(segs) > 1 else self.log.path
            files["mcap"] = str(path)
            runtime["recorder"]["mcap_bytes"] = path.stat().st_size
        if self.out_dir is not None:
            files["runtime"] = str(ef.write_json(self.out_dir / ef.RUNTIME_FILE, runtime))
        self.state = "finished"
        return {"metrics": metrics, "missing": missing, "files": files,
                "runtime": {k: v for k, v in runtime.items() if k != "services"}}

    def _join_segments(self, segs: list[Path]) -> Path:
        """One ``episode.mcap`` from the segments of a recorder that restarted; the segments
        are removed once it is written (a kill meanwhile leaves them as they were)."""
        assert self.out_dir is not None
        dest = self.out_dir / ef.MCAP_FILE
        tmp = dest.with_name(dest.name + ".joining")
        concat_mcap(segs, tmp, self.params.mcap)
        os.replace(tmp, dest)
        for seg in segs[1:]:
            seg.unlink()
        return dest

    def _wait_for(self, final_tick: int | None, topics: list | None, wait_s: float) -> dict:
        """Process messages until every expected topic reached ``final_tick``; returns the
        laggards ``{topic: last tick seen}`` (empty when complete)."""
        deadline = time.monotonic() + max(wait_s, 0.0)
        while True:
            self._process_pending(budget_s=None)
            want = (list(topics) if topics else
                    [t for t in self.episode_messages if t not in SPARSE_TOPICS])
            target = final_tick if final_tick is not None else self.last_ticks.get("sim/frame", -1)
            missing = {t: self.last_ticks.get(t, -1) for t in sorted(want)
                       if self.last_ticks.get(t, -1) < target}
            # The sim announces the end after its last tick; without waiting for it, whether
            # the log holds it was a race, and identical episodes had different logs.
            if final_tick is not None and not topics and not self.sim_ended:
                missing["sim/episode"] = self.last_ticks.get("sim/episode", -1)
            if not missing or time.monotonic() >= deadline:
                if missing:
                    log.warning("finish: gave up waiting for tick %d of %s", target, missing)
                return missing
            item = self._raw.get(0.02)
            if item is not None:
                self._process(*item)

    def _runtime(self, missing: dict) -> dict:
        statuses = self._service_statuses()
        stages = {}
        for name, st in statuses.items():
            stages[name] = {"loop": st.get("loop"), "handler_errors": st.get("handler_errors"),
                            "rejected": st.get("rejected"), "sync": st.get("sync")}
        perception = statuses.get("perception", {}).get("latency", {})
        sim = statuses.get("sim", {})
        return {
            "episode": self.episode,
            "wall_s": round(time.monotonic() - self.reset_wall, 3),
            "real_time_factor": sim.get("real_time_factor"),
            "sim_step_ms": sim.get("step_ms"),
            "perception_detector_ms": perception.get("detector"),
            "perception_pipeline_ms": perception.get("pipeline"),
            "stages": stages,
            "missing": missing,
            "recorder": {"processed": self.processed, "max_pending": self.max_pending,
                         "loop": self.timer.to_dict(), "messages": self.message_timer.to_dict(),
                         "rejected": dict(self.rejected),
                         "unknown_topics": dict(self.unknown_topics),
                         "mcap_messages": dict(self.log.counts) if self.log else {},
                         "mcap_flushes": self.log.flushes if self.log else 0},
            "services": statuses,
        }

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
        if self.live is not None and self.views is not None and self.live.resend_due():
            self._resend(self._live_ns)  # a viewer joined while nothing moves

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
        try:
            msg = decode(payload, cls)
        except Rejected as exc:
            self._count_reject(topic, exc.reason)
            return
        if msg.header.robot != self.bus.robot:
            self._count_reject(topic, "wrong_robot")
            return
        if msg.header.episode != self.episode or self.state != "recording":
            # The sim announces an episode at its own reset, just before ours: whether that
            # reached us before or after our reset was a race, and identical episodes logged
            # different counts. The latest announcement waits for the reset it precedes.
            if topic == "sim/episode" and msg.state == "ready":
                self._held_ready = (key, payload)
                return
            if self.state == "finished" and msg.header.episode == self.episode:
                self.after_finish += 1
            else:
                self.other_episode += 1
            return
        if not replay and not self.horizon.admit(topic, msg.header.tick):  # shared.tick_horizon
            self._count_reject(topic, "future_tick")
            return
        t0 = time.perf_counter()
        self.processed += 1
        self.received[topic] += 1
        self.episode_messages[topic] += 1
        tick = msg.header.tick
        self.last_ticks[topic] = max(self.last_ticks.get(topic, -1), tick)
        self.latest[topic] = payload
        recent = self.recent.setdefault(topic, {})
        recent[tick] = payload
        if len(recent) > RECENT_TICKS:
            del recent[min(recent)]
        if topic == "sim/episode" and msg.state == "ended":
            self.sim_ended = True
        t_ns = sim_time_ns(msg.header.sim_time_s)
        try:
            assert self.metrics is not None and self.views is not None
            self.metrics.update(topic, msg)
            if not replay:
                if self.log is not None:
                    self.log.raw(topic, msg.header.schema, t_ns, payload)
                self._views(topic, msg, t_ns)
                if self.log is not None and topic == "sim/frame":
                    self.log.tick(msg.header.sim_time_s)
        except Exception:
            self.handler_errors += 1
            log.exception("recorder: %s of tick %d failed", topic, tick)
        if topic == "sim/frame":
            self.last_tick = max(self.last_tick, tick)
        self.message_timer.add((time.perf_counter() - t0) * 1e3)

    def _views(self, topic: str, msg, t_ns: int) -> None:
        """The Foxglove views of one message, into the log and to the live server; the
        metrics are only read here, never changed."""
        to_log = self.log is not None and self.params.foxglove.enabled
        if not to_log and self.live is None:
            return
        assert self.views is not None and self.metrics is not None
        views = self.views.on_message(topic, msg, t_ns)
        if topic == "map/occupancy":  # coverage moves with the map
            views += self.views.doorway_metrics(self.metrics.running(), t_ns)
        if self.live is not None and self.live.resend_due():
            self._resend(t_ns)
        self._emit(views, t_ns, log=to_log)

    def _resend(self, t_ns: int) -> None:
        """What a viewer that just subscribed would otherwise wait for or never get: the
        static views and the last grids (the protocol latches nothing)."""
        assert self.views is not None
        self._emit(self._static + list(self.views.latched.values()), t_ns, log=False)

    def _emit(self, views: list, t_ns: int, log: bool = True) -> None:
        """Write ``views`` ``[(topic, schema, obj)]`` at log time ``t_ns`` into the log (when
        ``log`` and views are logged at all) and to the live server; a view JSON cannot carry
        (a NaN in a message that allows one) is counted by topic and dropped."""
        log = log and self.log is not None and self.params.foxglove.enabled
        for topic, schema_name, obj in views:
            try:
                data = fx.to_json(obj)
            except ValueError:
                self.views_rejected[topic] += 1
                continue
            if log:
                self.log.view(topic, schema_name, t_ns, data)
            if self.live is not None:
                self.live.publish(topic, t_ns, data)
                self._live_ns = max(self._live_ns, t_ns)

    def _count_reject(self, topic: str, reason: str) -> None:
        self.rejected[reason] += 1
        self.rejected_by_topic[topic] += 1

    def status_extra(self) -> dict:
        return {
            "state": self.state,
            "pending": len(self._raw),
            "raw_queue": self._raw.stats(),
            "processed": self.processed,
            "replayed": self.replayed,
            "message_ms": self.message_timer.to_dict(),
            "after_finish_dropped": self.after_finish,
            "unknown_topics": dict(self.unknown_topics),
            "last_ticks": dict(sorted(self.last_ticks.items())),
            "live": self.metrics.live() if self.metrics is not None else None,
            "mcap": ({"path": str(self.log.path), "messages": sum(self.log.counts.values()),
                      "bytes_logged": sum(self.log.bytes.values()), "flushes": self.log.flushes,
                      "file_bytes": self.log.file_bytes, "capped": sum(self.log.capped.values()),
                      "closed": self.log.closed} if self.log is not None else None),
            "profile": self.params.profile,
            "tf_static_from": self.sensors_from,
            "views_rejected": dict(self.views_rejected),
            "live_url": self.live.url if self.live is not None else None,
            "live_error": self.live_error,
            "live_view": self.live.stats() if self.live is not None else None,
        }



if __name__ == "__main__":
    raise SystemExit(main(RecorderService))
