"""The sim's reset request, checked before the scene changes: a refused reset leaves the last
episode as it was. ``resume`` is the state a restarted sim goes on from (docs/architecture.md
"Restarts")."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from shared.run_params import RunParams
from shared.schema import MAX_TICK
from sim_bridge.layouts.model import Layout


@dataclass(frozen=True)
class EpisodeRequest:
    """What a reset names, the stack's run parameters filling what it leaves out."""

    family: str
    layout_seed: int
    seed: int
    layout_file: str  # confined to the stack's folder where the request names another
    start_index: int  # < 0: the seed picks the start pose
    window_s: float
    timeout_s: float
    lockstep: bool


def episode_request(request: dict, rp: RunParams, tick_s: float) -> EpisodeRequest:
    """The episode ``request`` names (``ValueError``, one line, on a field of another form)."""
    family = request.get("family", rp.family)
    layout_seed = integer(request, "layout_seed", rp.layout_seed)
    seed = integer(request, "seed", rp.seed)
    layout_file = request.get("layout_file", rp.layout_file)
    if layout_file and layout_file != rp.layout_file:  # named by the query: in the stack's folder
        if not isinstance(layout_file, str):
            raise ValueError(f"layout_file must be a path string, got {type(layout_file).__name__}")
        layout_file = str(rp.confine(layout_file, "layout_file"))
    start_index = integer(request, "start_index", rp.start_index)
    window_s = positive(request, "window_s", rp.window_s, most=MAX_TICK * tick_s)
    timeout_s = positive(request, "lockstep_timeout_s", rp.lockstep_timeout_s, most=3600.0)
    return EpisodeRequest(family, layout_seed, seed, layout_file, start_index, window_s, timeout_s,
                          bool(request.get("lockstep", rp.lockstep)))


def load_layout(req: EpisodeRequest) -> Layout:
    """The layout ``req`` names: its file, else the one its family generates from its layout
    seed."""
    from sim_bridge.layouts.cli import load_layout_arg

    if req.layout_file:
        return load_layout_arg(path=req.layout_file)
    return load_layout_arg(family=req.family, seed=req.layout_seed)


def resume_state(value) -> dict | None:
    """The ``resume`` field of a reset, checked: None for a plain reset."""
    if value is None:
        return None
    if not isinstance(value, dict):
        raise ValueError("reset: resume must be an object {tick, pose_xyyaw, odom_xyyaw, "
                         "collisions, degraded_ticks}")
    out = {k: integer(value, k, -1) for k in ("tick", "collisions", "degraded_ticks")}
    if not 0 < out["tick"] <= MAX_TICK or out["collisions"] < 0 or out["degraded_ticks"] < 0:
        raise ValueError(f"reset: resume tick must be in 1..{MAX_TICK} and counts >= 0, got "
                         f"{str(out)[:80]}")
    for k in ("pose_xyyaw", "odom_xyyaw"):
        v = value.get(k)
        if (not isinstance(v, list) or len(v) != 3
                or not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v)
                or not np.isfinite(v).all()):
            raise ValueError(f"reset: resume {k} must be 3 finite numbers, got {str(v)[:60]!r}")
        out[k] = np.array(v, dtype=np.float64)
    goals = value.get("goal_states", {})  # the scheduler's decisions the resumed tick waits for
    if (not isinstance(goals, dict) or len(goals) > 8
            or not all(isinstance(k, str) and k.isdigit() and isinstance(g, str) and len(g) <= 16
                       for k, g in goals.items())):
        raise ValueError(f"reset: resume goal_states must map at most 8 ticks to states, got "
                         f"{str(goals)[:60]!r}")
    out["goal_states"] = {int(k): g for k, g in goals.items()}
    return out


def integer(request: dict, key: str, default: int) -> int:
    value = request.get(key, default)
    if isinstance(value, bool) or not isinstance(value, int):
        raise ValueError(f"reset: {key} must be an integer, got {str(value)[:40]!r}")
    return value


def positive(request: dict, key: str, default: float, most: float) -> float:
    """A finite number in (0, most] from ``request`` (seconds, in the sim's reset)."""
    value = request.get(key, default)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0 < value <= most:
        raise ValueError(f"reset: {key} must be a number in (0, {most:g}] s, got {str(value)[:40]!r}")
    return float(value)
