"""Parameters of an episode run (the runner's own section of the configuration)."""

from __future__ import annotations

from dataclasses import dataclass

from shared.params import param


@dataclass(frozen=True)
class RunParams:
    """What episode to run and how the stack steps through it."""

    family: str = param("house", "procedural layout family when no layout file is given")
    seed: int = param(1, "layout seed; also seeds start pose choice and sensor noise")
    layout_file: str = param("", "layout JSON, Gazebo SDF or map_server YAML instead of a family")
    start_index: int = param(0, "which of the layout's start poses to use")
    window_s: float = param(300.0, "episode length in sim time")
    lockstep: bool = param(True, "step the sim only after the navigator answered each tick")
    lockstep_timeout_s: float = param(1.0, "wall time the sim waits for a command before a zero command")
    realtime_factor: float = param(1.0, "free-run only: sim seconds per wall second")
    sync_timeout_s: float = param(2.0, "wall time a service waits for a tick's inputs before a gap")
