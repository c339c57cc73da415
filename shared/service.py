"""The base of every process on the bus: liveliness, status, config, reset, a work loop.

Zenoh runs callbacks on its own threads. Here a subscriber callback only decodes, validates
and enqueues; a queryable callback only enqueues. All work, replies included, happens on the
service's own loop thread, so a service's state is never touched by two threads at once.
A message that fails validation is counted under its reason and dropped; a handler that
raises is logged and counted; neither stops the service.
"""

from __future__ import annotations

import argparse
import copy
import json
import logging
import math
import os
import signal
import sys
import threading
import time
import uuid
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, ClassVar, TypeVar

import zenoh

from shared import codec, keys
from shared.bus import CONTROL_PRIORITY, BusParams, open_session
from shared.config import to_tree
from shared.inbox import Inbox
from shared.run_params import RunParams
from shared.schema import Header, Message, Rejected, decode, encode, for_topic
from shared.supervisor import NoStack
from shared.sync import Gap, TickSync
from shared.tick_horizon import FRAME_TOPIC, TickHorizon

log = logging.getLogger(__name__)

M = TypeVar("M", bound=Message)

CONTROL_LEAVES = ("status", "config", "reset", "configure")


@dataclass
class _Item:
    kind: str  # "msg" | "query"
    topic: str
    payload: Any
    handler: Callable


class LoopTimer:
    """Running statistics of how long handler work takes, in milliseconds."""

    def __init__(self) -> None:
        self.count = 0
        self.total_ms = 0.0
        self.max_ms = 0.0
        self.last_ms = 0.0

    def add(self, ms: float) -> None:
        self.count += 1
        self.total_ms += ms
        self.last_ms = ms
        self.max_ms = max(self.max_ms, ms)

    def to_dict(self) -> dict:
        mean = self.total_ms / self.count if self.count else 0.0
        return {"count": self.count, "mean_ms": round(mean, 3), "max_ms": round(self.max_ms, 3),
                "last_ms": round(self.last_ms, 3)}


# Every message of the episode carries its id (Header.episode): a reset may not make it large.
MAX_EPISODE_ID = 200


class Service:
    """Subclass, set ``NAME``, declare inputs in :meth:`setup`, do work in handlers.

    Handlers registered with :meth:`subscribe` receive decoded, validated messages on the loop
    thread. :meth:`on_tick_idle` runs whenever the queue is empty for ``idle_period_s``.
    Control queries (``reset``, ``configure``) carry a JSON payload and get a JSON reply.
    """

    NAME: ClassVar[str] = ""
    SECTION: ClassVar[str] = ""  # its own config section; empty: NAME
    SESSION_AS_ROUTER: ClassVar[bool] = False
    # Whether the tick horizon follows sim/frame (subscribed for it when the service's own
    # inputs leave it out); the sim's horizon is its own frames.
    HORIZON_FROM_FRAMES: ClassVar[bool] = True
    EXTRA_SECTIONS: ClassVar[tuple[str, ...]] = ()  # other config sections this service reads
    idle_period_s: float = 0.05
    # Set by main(): the service is its own process, not one of a test's threads, so what it
    # sets for its process (the recorder's niceness) is its own to set.
    own_process: bool = False

    def __init__(self, params: Any, bus: BusParams, config_tree: dict | None = None,
                 run: RunParams | None = None, extra_params: dict[str, Any] | None = None):
        if not self.NAME:
            raise TypeError(f"{type(self).__name__} must set NAME")
        self.params = params
        self.bus = bus
        self.run_params = run if run is not None else RunParams()
        self.extra_params = dict(extra_params or {})
        self.sync_timeout_s = self.run_params.sync_timeout_s
        self.config_tree = config_tree if config_tree is not None else {self.NAME: to_tree(params)}
        self._inbox = Inbox(self.run_params.queue_max_per_topic)
        self._trimmed_at = time.monotonic()
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self.received: Counter[str] = Counter()
        self.published: Counter[str] = Counter()
        self.rejected: Counter[str] = Counter()
        self.rejected_by_topic: Counter[str] = Counter()
        self.handler_errors = 0
        self.last_tick = -1
        self.timer = LoopTimer()
        self.started_wall = time.time()
        # Which process this is: a service whose link went and came back (its router restarted,
        # a network dropped) is the same instance and kept its state; a restarted one is not.
        self.instance = uuid.uuid4().hex[:16]
        self.session: zenoh.Session | None = None
        self._declared: list[Any] = []
        self._publishers: dict[str, Any] = {}
        self.episode = ""
        # The sim's tick when a restarted service is reset back into its episode under way
        # (the request's ``rejoin_tick``, set by _reset); None for an episode from its start.
        self.rejoin_tick: int | None = None
        self.other_episode = 0
        self.gaps: Counter[str] = Counter()
        self._sync: TickSync | None = None
        self._optional: tuple[str, ...] = ()
        self._join_handler: Callable[[int, dict[str, Message]], None] | None = None
        self._join_requires: Callable[[int, dict[str, Any]], Any] | None = None
        self._join_subscribers: dict[str, Any] = {}
        # The robot pose this episode's stages work with (run.pose_source, shared.pose_source):
        # the stack's, then each reset's (episode_pose_source).
        self.pose_source = self.run_params.pose_source
        self.horizon = TickHorizon(self.run_params.tick_horizon_ticks)
        self._topics: set[str] = set()

    # ----------------------------------------------------------------- wiring
    def key(self, topic: str) -> str:
        return keys.topic_key(topic, self.bus.robot, self.bus.prefix)

    def subscribe(self, topic: str, msg_type: type[Message], handler: Callable[[Message], None]) -> Any:
        """Deliver validated ``msg_type`` messages on ``topic`` to ``handler`` in the loop;
        returns the subscriber."""
        assert self.session is not None

        def on_sample(sample: zenoh.Sample) -> None:
            msg = self.checked(topic, sample.payload.to_bytes(), msg_type)
            if msg is not None:
                self._inbox.put(topic, _Item("msg", topic, msg, handler))

        sub = self.session.declare_subscriber(self.key(topic), on_sample)
        self._declared.append(sub)
        self._topics.add(topic)
        return sub

    def join(self, topics: dict[str, int], handler: Callable[[int, dict[str, Message]], None],
             requires: Callable[[int, dict[str, Any]], Any] | None = None,
             optional: tuple[str, ...] = ()) -> None:
        """Subscribe to ``topics`` (topic -> lag in ticks) and call ``handler(tick, msgs)``
        once per tick whose inputs are all in (see :class:`shared.sync.TickSync`).

        A tick that times out lacking only ``optional`` topics is handled with what came
        (the handler sees those keys absent). Messages of another episode are dropped and counted.
        Empty ``topics`` join nothing yet (:meth:`set_join_topics` may, at a reset).
        """
        self._optional = tuple(optional)
        self._join_handler = handler
        self._join_requires = requires
        self.set_join_topics(topics)

    def set_join_topics(self, topics: dict[str, int]) -> None:
        """Join ``topics`` (topic -> lag) from now on with the handler :meth:`join` set (at a
        reset, between episodes: what is pending is dropped): a topic not joined before is
        subscribed to, one no longer joined is unsubscribed from, so that a service joins no
        input its episode does not use (the SLAM service takes no frame while
        ``run.pose_source`` is odometry). Subscribing takes a few milliseconds to reach the
        publishers, which the reset's reply and the resets after it leave before the sim starts."""
        assert self._join_handler is not None, "join() first"
        if self._sync is not None and topics == self._sync.topics:
            return
        for topic in [t for t in self._join_subscribers if t not in topics]:
            sub = self._join_subscribers.pop(topic)
            self._declared.remove(sub)
            self._topics.discard(topic)
            sub.undeclare()
        for topic in topics:
            if topic not in self._join_subscribers:
                self._join_subscribers[topic] = self.subscribe(
                    topic, for_topic(topic), lambda m, t=topic: self._on_joined_input(t, m))
        self._sync = (TickSync(topics, self.sync_timeout_s, requires=self._join_requires)
                      if topics else None)

    def _on_joined_input(self, topic: str, msg: Message) -> None:
        if msg.header.episode != self.episode:
            self.other_episode += 1
            return
        if self._sync is None or topic not in self._sync.topics:
            return  # queued before the join let the topic go (set_join_topics)
        assert self._join_handler is not None
        fired, gaps = self._sync.add(topic, msg.header.tick, msg, time.monotonic())
        self._count_gaps(gaps)
        self._handle_joined(fired)

    def _handle_joined(self, fired: list) -> None:
        assert self._join_handler is not None
        for joined in fired:
            self.last_tick = joined.tick
            self._join_handler(joined.tick, joined.msgs)

    def _count_gaps(self, gaps: list[Gap]) -> None:
        for g in gaps:
            self.gaps[g.reason] += 1
            if self.gaps[g.reason] <= 3:
                log.warning("%s: gave up on tick %d (%s), missing %s", self.NAME, g.tick, g.reason, g.missing)

    def header(self, tick: int, sim_time_s: float, frame_id: str = "map") -> Header:
        """A header for an output of ``tick``, stamped with this robot and episode."""
        return Header(robot=self.bus.robot, tick=tick, sim_time_s=sim_time_s, frame_id=frame_id,
                      episode=self.episode)

    def queryable(self, leaf: str, handler: Callable[[dict], Any], urgent: bool = False) -> None:
        """Answer ``<prefix>/<robot>/<NAME>/<leaf>``; ``handler(request) -> dict | bytes``.
        An ``urgent`` query (read-only: it changes nothing a message's handling depends on) is
        answered before any queued message (:class:`shared.inbox.Inbox`)."""
        assert self.session is not None
        key = keys.service_key(self.NAME, leaf, self.bus.robot, self.bus.prefix)

        def on_query(query: zenoh.Query) -> None:
            self._inbox.put(key, _Item("query", key, query, handler), urgent=urgent)

        self._declared.append(self.session.declare_queryable(key, on_query))

    def publish(self, topic: str, msg: Message) -> bytes:
        """Put ``msg`` on ``topic``; returns its encoded payload."""
        assert self.session is not None
        pub = self._publishers.get(topic)
        if pub is None:
            # Nothing a service publishes may vanish unseen on the way (bus.block_when_congested).
            cc = (zenoh.CongestionControl.BLOCK if self.bus.block_when_congested
                  else zenoh.CongestionControl.DROP)
            pub = self._publishers[topic] = self.session.declare_publisher(
                self.key(topic), congestion_control=cc)
        payload = encode(msg)
        pub.put(payload)
        self.published[topic] += 1
        if topic == FRAME_TOPIC:  # the sim's own frames are its horizon
            self.horizon.admit(topic, msg.header.tick)
        return payload

    def fetch_recorded(self, topic: str, msg_type: type[M], timeout_s: float,
                       tick: int | None = None) -> M:
        """The recorder's last message of this episode on ``topic`` (``recorder/latest``), or
        its message of ``tick``: what a restarted service rejoining its episode starts from.
        ``ValueError`` (one line) when there is none: no recorder answered, it answered an
        error, or not of this episode."""
        request = {"topic": topic} if tick is None else {"topic": topic, "tick": tick}
        msg = decode(self._ask_recorder("latest", request, timeout_s), msg_type)
        if msg.header.episode != self.episode:
            raise ValueError(f"the recorder's {topic} is of episode {msg.header.episode!r}")
        return msg

    def fetch_replay(self, topics: list[str], timeout_s: float) -> list[tuple[str, Message]]:
        """Every message of this episode on ``topics`` the recorder has logged, in the order
        logged (``recorder/replay``): what a restarted service rebuilds its state from.
        ``ValueError`` (one line) as :meth:`fetch_recorded`; a malformed entry is one too."""
        items = codec.unpack(self._ask_recorder("replay", {"topics": list(topics)}, timeout_s))
        if not isinstance(items, list):
            raise ValueError("recorder/replay did not answer a list")
        out = []
        for item in items:
            if not (isinstance(item, list) and len(item) == 2 and item[0] in topics):
                raise ValueError(f"recorder/replay answered an entry of another form: {str(item)[:60]}")
            msg = decode(item[1], for_topic(item[0]))
            if msg.header.episode == self.episode and msg.header.robot == self.bus.robot:
                out.append((item[0], msg))
        return out

    def _ask_recorder(self, leaf: str, request: dict, timeout_s: float) -> bytes:
        assert self.session is not None
        key = keys.service_key("recorder", leaf, self.bus.robot, self.bus.prefix)
        replies = list(self.session.get(key, payload=json.dumps(request).encode(), timeout=timeout_s,
                                        priority=CONTROL_PRIORITY))
        if not replies:
            raise ValueError(f"no recorder answered {key} within {timeout_s:g} s")
        if replies[0].ok is None:
            raise ValueError(replies[0].err.payload.to_bytes().decode(errors="replace"))
        return replies[0].ok.payload.to_bytes()

    def checked(self, topic: str, payload: bytes, msg_type: type[M]) -> M | None:
        """``payload`` on ``topic`` decoded and validated as a ``msg_type`` of this robot, or
        None: then counted under its reason and dropped. Safe on Zenoh's threads."""
        try:
            msg = decode(payload, msg_type)
        except Rejected as exc:
            self._reject(topic, exc)
            return None
        except Exception as exc:  # never let anything escape into Zenoh's thread
            self._reject(topic, Rejected("malformed", repr(exc)))
            return None
        if msg.header.robot != self.bus.robot:
            self._reject(topic, Rejected("wrong_robot", f"header.robot {msg.header.robot[:40]!r}, "
                                                        f"this is {self.bus.robot!r}"))
            return None
        return msg

    def _reject(self, topic: str, exc: Rejected) -> None:
        with self._lock:
            self.rejected[exc.reason] += 1
            self.rejected_by_topic[topic] += 1
            n = self.rejected[exc.reason]
        if n <= 3 or n % 100 == 0:
            log.warning("%s: dropped a message on %s (%s, %d so far)", self.NAME, topic, exc, n)

    # ------------------------------------------------------- subclass surface
    def setup(self) -> None:
        """Declare subscriptions, publishers and extra queryables."""

    def on_reset(self, request: dict) -> dict:
        """Start a new episode; returns a JSON-able reply."""
        return {}

    def on_configure(self, request: dict) -> dict:
        """Apply a runtime configuration change; returns a JSON-able reply."""
        raise ValueError(f"{self.NAME} does not accept runtime configuration")

    def on_reconfigure(self, changed: list[str]) -> None:
        """Rebuild what depends on the config sections ``changed`` (``self.params`` and
        ``self.extra_params`` hold the new values) before an episode that names another
        configuration; a service that cannot raises, and the reset fails."""
        raise ValueError(
            f"{self.NAME} cannot change {', '.join(changed)} between episodes: restart the stack "
            "with that configuration")

    def on_idle(self, now_wall_s: float) -> None:
        """Periodic work when no input is pending (timeouts, free-run stepping)."""

    def status_extra(self) -> dict:
        """Service-specific status fields."""
        return {}

    def teardown(self) -> None:
        """Release what :meth:`setup` acquired beyond Zenoh declarations."""

    # ------------------------------------------------------------- status
    def status(self) -> dict:
        with self._lock:
            rejected = dict(self.rejected)
            rejected_topics = dict(self.rejected_by_topic)
        return {
            "service": self.NAME,
            "robot": self.bus.robot,
            "alive": True,
            "uptime_s": round(time.time() - self.started_wall, 3),
            "instance": self.instance,
            "last_tick": self.last_tick,
            "received": dict(self.received),
            "published": dict(self.published),
            "rejected": rejected,
            "rejected_by_topic": rejected_topics,
            "handler_errors": self.handler_errors,
            "episode": self.episode,
            "other_episode_dropped": self.other_episode,
            "sync": ({"fired": self._sync.fired, "stale": self._sync.stale, "gaps": dict(self.gaps),
                      "partial": self._sync.partial}
                     if self._sync is not None else None),
            "loop": self.timer.to_dict(),
            "queue": self._inbox.stats(),
            "tick_horizon": {"newest_frame": self.horizon.newest_frame, "limit": self.horizon.limit,
                             "refused": self.horizon.refused, "jumps": self.horizon.jumps},
            **self._robot_status(),
            **self.status_extra(),
        }

    def _robot_status(self) -> dict:
        """The robot body a service works with (config section ``robot``), where it reads it."""
        robot = self.extra_params.get("robot")
        if robot is None:
            return {}
        return {"robot": {"footprint_radius_m": robot.footprint_radius_m,
                          "clearance_m": robot.clearance_m,
                          "passage_radius_m": robot.passage_radius_m}}

    # --------------------------------------------------------------- loop
    def stop(self) -> None:
        self._stop.set()

    def _dispatch(self, item: _Item) -> None:
        t0 = time.perf_counter()
        if item.kind == "msg":
            h = item.payload.header
            # Only this episode's ticks are bounded: another episode's messages are the
            # handlers' to drop and count (other_episode).
            if h.episode == self.episode and not self.horizon.admit(item.topic, h.tick):
                self._reject(item.topic, Rejected(
                    "future_tick", f"tick {h.tick} is past {self.horizon.limit} (newest sim/frame "
                                   f"{self.horizon.newest_frame} + {self.horizon.window})"))
                return
            self.received[item.topic] += 1
            try:
                item.handler(item.payload)
            except Exception:
                self.handler_errors += 1
                log.exception("%s: handler for %s failed", self.NAME, item.topic)
        else:
            self._answer(item)
        self.timer.add((time.perf_counter() - t0) * 1000.0)

    def _answer(self, item: _Item) -> None:
        query: zenoh.Query = item.payload
        try:
            raw = query.payload.to_bytes() if query.payload is not None else b""
            request = json.loads(raw) if raw.strip() else {}
            if not isinstance(request, dict):
                raise ValueError("request payload must be a JSON object")
            reply = item.handler(request)
            body = reply if isinstance(reply, (bytes, bytearray)) else to_json(reply).encode()
            query.reply(item.topic, bytes(body))
        except Exception as exc:
            self.handler_errors += 1
            log.warning("%s: query %s failed: %s", self.NAME, item.topic, exc)
            try:
                query.reply_err(json.dumps({"error": str(exc)}).encode())
            except Exception:
                log.exception("%s: could not send the error reply", self.NAME)
        finally:
            query.drop()

    def run(self) -> int:
        """Open the session, serve until stopped, close everything. Returns an exit code."""
        try:  # a client (the secure profile) waits here for its router, until stopped
            self.session = open_session(self.bus, as_router=self.SESSION_AS_ROUTER,
                                        identity=self.NAME, router_wait_s=math.inf,
                                        stop=self._stop)
        except NoStack:
            if self._stop.is_set():
                return 0
            raise
        token = None
        try:
            self.queryable("status", lambda req: self.status(), urgent=True)
            self.queryable("config", lambda req: self.config_tree, urgent=True)
            self.queryable("reset", self._reset)
            self.queryable("configure", self.on_configure)
            self.setup()
            if self._topics and FRAME_TOPIC not in self._topics and self.HORIZON_FROM_FRAMES:
                # A service fed only by other stages (anchors) still needs the sim's tick to
                # bound theirs (shared.tick_horizon); _dispatch moves the horizon.
                self.subscribe(FRAME_TOPIC, for_topic(FRAME_TOPIC), lambda msg: None)
            token = self.session.liveliness().declare_token(
                keys.alive_key(self.NAME, self.bus.robot, self.bus.prefix)
            )
            log.info("%s alive as %s", self.NAME, keys.alive_key(self.NAME, self.bus.robot, self.bus.prefix))
            while not self._stop.is_set():
                item = self._inbox.get(self.idle_period_s)
                if item is None:
                    self._idle()
                    continue
                self._dispatch(item)
                if self._inbox.empty():
                    self._idle()
        finally:
            self._close(token)
        return 0

    def _reset(self, request: dict) -> dict:
        """Every reset names its episode; joined inputs of other episodes are ignored. A reset
        may carry the episode's resolved configuration (``config``, a tree as
        :meth:`shared.config.Config.to_tree` gives), so that one stack serves episodes of
        several variants (:meth:`_episode_config`)."""
        episode = request.get("episode", "")
        if not isinstance(episode, str) or len(episode) > MAX_EPISODE_ID:
            raise ValueError(f"reset episode must be a string of at most {MAX_EPISODE_ID} "
                             f"characters, got {str(episode)[:60]!r}")
        if request.get("config") is not None:
            self._episode_config(request["config"])
        before = (self.episode, self.last_tick, copy.deepcopy(self.horizon), self.rejoin_tick,
                  self.pose_source)
        self.pose_source = self.episode_pose_source(request)
        self.episode = episode
        self.last_tick = -1
        self.horizon.reset()
        rejoin = request.get("rejoin_tick")
        self.rejoin_tick = (rejoin if isinstance(rejoin, int) and not isinstance(rejoin, bool)
                            and rejoin > 0 else None)
        if self.rejoin_tick is not None:
            self.horizon.start_at(self.rejoin_tick)  # a restarted service joins an episode under way
        if self._sync is not None:
            self._sync.reset()
        try:
            reply = self.on_reset(request)
        except Exception:  # a refused reset leaves the running episode's id and horizon
            self.episode, self.last_tick, self.horizon, self.rejoin_tick, self.pose_source = before
            raise
        if self.rejoin_tick is not None:
            caught = self._catch_up(self.rejoin_tick)
            if isinstance(reply, dict):
                reply = {**reply, "caught_up": caught}
        return reply

    def episode_pipeline(self, request: dict):
        """The tick schedule (:class:`shared.run_params.PipelineParams`) of the episode a
        reset names: its configuration's ``run.pipeline``, else the stack's."""
        return self._episode_run_value(request, "pipeline")

    def episode_pose_source(self, request: dict) -> str:
        """The robot pose (``run.pose_source``, :mod:`shared.pose_source`) of the episode a
        reset names: its configuration's, else the stack's."""
        return self._episode_run_value(request, "pose_source")

    def _episode_run_value(self, request: dict, name: str) -> Any:
        """Key ``name`` of the ``run`` section of the configuration a reset carries, else the
        stack's: the keys of ``run`` that say how an episode's ticks are joined."""
        from shared import config as cfg

        tree = request.get("config")
        if isinstance(tree, dict) and isinstance(tree.get("run"), dict) and name in tree["run"]:
            try:
                return getattr(cfg.section_from_tree("run", {name: tree["run"][name]}), name)
            except cfg.ConfigError as exc:
                raise ValueError(f"reset config: {exc}") from exc
        return getattr(self.run_params, name)

    def _catch_up(self, tick: int) -> list[str]:
        """Feed a service rejoining its episode at ``tick`` the inputs of that tick which were
        published before it was back, as the recorder holds them (``recorder/latest``): the sim
        held at ``tick``, waiting for what this service answers to it (docs/architecture.md
        "Restarts"). Returns the topics fed; an input the recorder lacks is simply not fed."""
        if self._sync is None:
            return []
        fed = []
        for topic, lag in self._sync.topics.items():
            if tick - lag < 0:
                continue
            try:
                msg = self.fetch_recorded(topic, for_topic(topic), self.run_params.rejoin_fetch_timeout_s,
                                          tick=tick - lag)
            except ValueError:
                continue
            if msg.header.tick == tick - lag and msg.header.robot == self.bus.robot:
                self._on_joined_input(topic, msg)
                fed.append(topic)
        if fed:
            log.info("%s: caught up with tick %d from the recorder (%s)", self.NAME, tick, ", ".join(fed))
        return fed

    def _episode_config(self, tree: Any) -> None:
        """Take this service's sections of an episode's configuration ``tree`` (sections it
        leaves out stay): a no-op when they equal the running ones, else :meth:`on_reconfigure`
        with the new values (the old ones are kept when it raises)."""
        from shared import config as cfg

        if not isinstance(tree, dict):
            raise ValueError("reset config must be a mapping of config sections")
        own = self.SECTION or self.NAME
        names = [own, *self.EXTRA_SECTIONS]
        current = {own: self.params, **{n: self.extra_params.get(n) for n in self.EXTRA_SECTIONS}}
        try:
            # A section the tree leaves out stays as it is.
            new = {n: cfg.section_from_tree(n, tree[n]) if n in tree else current[n] for n in names}
        except cfg.ConfigError as exc:
            raise ValueError(f"reset config: {exc}") from exc
        old_params, old_extra, old_tree = self.params, dict(self.extra_params), self.config_tree
        changed = [n for n in names if new[n] != current[n]]
        if not changed:
            return
        self.params = new[own]
        self.extra_params.update({n: new[n] for n in self.EXTRA_SECTIONS})
        self.config_tree = {**self.config_tree, **{n: to_tree(new[n]) for n in names}}
        try:
            self.on_reconfigure(changed)
        except Exception:
            self.params, self.extra_params, self.config_tree = old_params, old_extra, old_tree
            raise
        log.info("%s: reconfigured %s for episode", self.NAME, ", ".join(changed))

    def _idle(self) -> None:
        now = time.monotonic()
        if now - self._trimmed_at > TRIM_PERIOD_S:
            self._trimmed_at = now
            trim_heap()
        if self._sync is not None:
            fired, gaps = self._sync.expire(now, self._optional)
            self._count_gaps(gaps)
            try:
                self._handle_joined(fired)
            except Exception:
                self.handler_errors += 1
                log.exception("%s: handling a partial tick failed", self.NAME)
        try:
            self.on_idle(now)
        except Exception:
            self.handler_errors += 1
            log.exception("%s: idle work failed", self.NAME)

    def _close(self, token: Any) -> None:
        try:
            self.teardown()
        except Exception:
            log.exception("%s: teardown failed", self.NAME)
        for d in [token, *self._declared, *self._publishers.values()]:
            if d is None:
                continue
            try:
                d.undeclare()
            except Exception:
                log.debug("undeclare failed", exc_info=True)
        self._declared.clear()
        self._publishers.clear()
        if self.session is not None:
            self.session.close()
            self.session = None
        log.info("%s stopped", self.NAME)


def _plain(obj: Any) -> Any:
    """JSON-ready data: numpy values as Python ones, NaN and infinities as null (strict JSON,
    which every client can parse)."""
    import math

    import numpy as np

    if isinstance(obj, dict):
        return {str(k): _plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _plain(obj.tolist())
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def to_json(obj: Any) -> str:
    """Strict JSON of a reply (see :func:`_plain`)."""
    return json.dumps(_plain(obj), allow_nan=False)


def add_common_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", help="YAML configuration file (default: none, the params' defaults)")
    parser.add_argument("--variant", help="named overlay from deploy/config/variants.yaml")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="override one key, e.g. scheduler.utility.lambda_anchor=0")
    parser.add_argument("--log-level", default="INFO")


def from_config(cls: type[Service], conf: Any, section: str | None = None) -> Service:
    """The service of class ``cls`` configured by ``conf`` (a :class:`shared.config.Config`
    holding at least ``bus``, ``run``, its own section and its ``EXTRA_SECTIONS``), as its
    process builds it; not yet running."""
    section = section or cls.SECTION or cls.NAME
    return cls(conf[section], conf["bus"], conf.to_tree(), run=conf["run"],
               extra_params={n: conf[n] for n in cls.EXTRA_SECTIONS})


PR_SET_PDEATHSIG = 1  # linux/prctl.h
TRIM_PERIOD_S = 2.0
_LIBC = None


def _libc():
    """The C library, loaded once; raises OSError where it cannot be."""
    global _LIBC
    import ctypes

    if _LIBC is None:
        _LIBC = ctypes.CDLL(None, use_errno=True)
    return _LIBC


def trim_heap() -> None:
    """Give the heap's free pages back to the system (glibc ``malloc_trim``): what a burst of
    messages left free in the allocator's arenas would otherwise stay resident (measured:
    tests/shared/test_flood.py). Nothing where the C library has no ``malloc_trim``."""
    try:
        _libc().malloc_trim(0)
    except (OSError, AttributeError):
        pass


def die_with_parent(sig: int = signal.SIGTERM) -> bool:
    """Have the kernel send ``sig`` to this process when its parent (supervisord) dies, so a
    killed supervisord leaves no service behind; True where the kernel supports it (Linux).
    A parent that died between the two calls here already reparented us: then the signal is
    sent at once."""
    parent = os.getppid()
    try:
        if _libc().prctl(PR_SET_PDEATHSIG, int(sig), 0, 0, 0) != 0:
            return False
    except (OSError, AttributeError):
        return False
    if os.getppid() != parent:
        os.kill(os.getpid(), sig)
    return True


def main(cls: type[Service], section: str | None = None, argv: list[str] | None = None) -> int:
    """Entry point of a service process: parse arguments, load config, serve until signalled."""
    from shared import config as cfg

    parser = argparse.ArgumentParser(prog=f"python -m {cls.__module__.rsplit('.', 1)[0]}")
    add_common_args(parser)
    args = parser.parse_args(argv)
    logging.basicConfig(level=args.log_level.upper(),
                        format=f"%(asctime)s {cls.NAME} %(levelname)s %(name)s: %(message)s")
    section = section or cls.SECTION or cls.NAME
    names = dict.fromkeys(["bus", "run", section, *cls.EXTRA_SECTIONS])
    from shared.bus import zenoh_config

    try:  # a configuration this process cannot run with: one line, exit 2
        conf = cfg.load(args.config or None, args.variant, args.set,
                        sections=cfg.section_classes(names))
        zenoh_config(conf["bus"], as_router=cls.SESSION_AS_ROUTER, identity=cls.NAME)
    except ValueError as exc:  # ConfigError included
        print(f"error: {exc}", file=sys.stderr)
        return 2
    service = from_config(cls, conf, section)
    service.own_process = True
    die_with_parent()
    # Zenoh's threads take the GIL for every message they enqueue, and a query waits behind
    # the messages received before it: at Python's 5 ms the loop held them off long enough
    # for status to take up to 180 ms under a flood (tests/shared/test_flood.py).
    sys.setswitchinterval(service.run_params.gil_switch_interval_s)

    def on_signal(signum, _frame):
        log.info("%s: signal %d, stopping", cls.NAME, signum)
        service.stop()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    return service.run()
