"""How the recorder finishes an episode, apart from the bus: the ``finish`` request checked,
what the wait for the final tick still lacks, and the runtime report (``runtime.json``)
assembled from the services' statuses."""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass

log = logging.getLogger(__name__)

# Topics not published on every tick: finish does not wait for them.
SPARSE_TOPICS = ("sim/rgbd", "sim/episode")


@dataclass(frozen=True)
class FinishRequest:
    end_reason: str
    final_tick: int | None  # None: the newest sim/frame recorded
    topics: list[str] | None  # None: every per-tick topic of the episode
    wait_s: float  # capped: the loop waits, and every query with it
    sim: dict | None  # the sim's own counts, which the log is checked against


def finish_request(request: dict, most_wait_s: float) -> FinishRequest:
    """The finish ``request`` checked (``ValueError``, one line); its wait at most
    ``most_wait_s`` (``recorder.finish_wait_s``)."""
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
    wait_s = request.get("wait_s", most_wait_s)
    if isinstance(wait_s, bool) or not isinstance(wait_s, (int, float)) or not wait_s >= 0:
        raise ValueError(f"wait_s must be a number >= 0, got {wait_s!r}")
    sim = request.get("sim") if isinstance(request.get("sim"), dict) else None
    return FinishRequest(end_reason, final_tick, topics, min(float(wait_s), most_wait_s), sim)


def laggards(final_tick: int | None, topics: list[str] | None, last_ticks: dict[str, int],
             seen: list[str], sim_ended: bool) -> dict[str, int]:
    """The topics finish still waits for, ``{topic: last tick recorded}`` (-1: none): those
    ``topics`` (default: every one ``seen`` in the episode but :data:`SPARSE_TOPICS`) short of
    ``final_tick`` (default: the newest ``sim/frame``), and ``sim/episode`` while the sim's
    ``ended`` announcement is not in (only with ``final_tick`` and no ``topics``)."""
    want = list(topics) if topics else [t for t in seen if t not in SPARSE_TOPICS]
    target = final_tick if final_tick is not None else last_ticks.get("sim/frame", -1)
    missing = {t: last_ticks.get(t, -1) for t in sorted(want) if last_ticks.get(t, -1) < target}
    # The sim announces the end after its last tick; without waiting for it, whether the log
    # holds it was a race, and identical episodes had different logs.
    if final_tick is not None and not topics and not sim_ended:
        missing["sim/episode"] = last_ticks.get("sim/episode", -1)
    return missing


def service_statuses(replies: dict[str, list[bytes]]) -> dict[str, dict]:
    """The services' ``status`` replies ``{name: [payload, ...]}`` as JSON by name, the last
    that parses; a reply that does not is logged and left out."""
    out = {}
    for name, payloads in replies.items():
        for payload in payloads:
            try:
                out[name] = json.loads(payload)
            except ValueError:
                log.warning("status of %s is not JSON", name)
    return out


def runtime_report(episode: str, wall_s: float, statuses: dict[str, dict], missing: dict,
                   recorder: dict) -> dict:
    """``runtime.json``: each stage's loop, errors, rejections and joins from its ``status``
    in ``statuses``, the sim's pace and perception's latency, what finish lacked, and the
    ``recorder``'s own counts."""
    stages = {name: {"loop": st.get("loop"), "handler_errors": st.get("handler_errors"),
                     "rejected": st.get("rejected"), "sync": st.get("sync")}
              for name, st in statuses.items()}
    perception = statuses.get("perception", {}).get("latency", {})
    sim = statuses.get("sim", {})
    return {
        "episode": episode,
        "wall_s": round(wall_s, 3),
        "real_time_factor": sim.get("real_time_factor"),
        "sim_step_ms": sim.get("step_ms"),
        "perception_detector_ms": perception.get("detector"),
        "perception_pipeline_ms": perception.get("pipeline"),
        "stages": stages,
        "missing": missing,
        "recorder": recorder,
        "services": statuses,
    }
