"""The robot's body and limits, declared once for every process (config section ``robot``).

The sim collides the footprint with the scene and limits the commanded velocity; the navigator
plans with the footprint plus the clearance, checks its commands for collisions with the
footprint and commands no speed beyond the limits (its controller cruises at the top speed); the scheduler prices paths on the navigator's costmap; the ground truth's reachable
area is where the footprint plus the clearance fits. Every one of them takes these values from
this section, so changing the robot changes all of them together (docs/architecture.md, Robot).
"""

from __future__ import annotations

from dataclasses import dataclass

from shared.params import Params, param

TB3_MANUAL = "ROBOTIS e-Manual, TurtleBot3 Waffle specifications"
TB3_NAV2 = "turtlebot3_navigation2 param/waffle.yaml (velocity_smoother max_accel/max_decel)"


@dataclass(frozen=True)
class RobotParams(Params):
    """Limits and body of a TurtleBot3 Waffle."""

    max_linear_mps: float = param(
        0.26, "maximum |forward speed|: the sim's limit, the controller's cruise speed",
        source=TB3_MANUAL, finite=True, gt=0)
    max_angular_rps: float = param(
        1.82, "maximum |yaw rate|: the sim's limit, the controller's clamp", source=TB3_MANUAL,
        finite=True, gt=0)
    max_linear_accel_mps2: float = param(2.5, "maximum rate of speeding up", source=TB3_NAV2,
                                         finite=True, gt=0)
    max_linear_decel_mps2: float = param(2.5, "maximum rate of slowing down", source=TB3_NAV2,
                                         finite=True, gt=0)
    max_angular_accel_rps2: float = param(
        3.2, "maximum rate of change of yaw rate: the sim's limit, the controller's ramp into an "
        "in-place rotation", source=TB3_NAV2, finite=True, gt=0)
    footprint_radius_m: float = param(
        0.22, "collision circle around the robot centre: the sim's collisions, the controller's "
        "collision check", source="turtlebot3_navigation2 param/waffle.yaml (robot_radius)", finite=True, gt=0)
    clearance_m: float = param(
        0.05, "gap the planner keeps between the footprint and an obstacle: cells closer than "
        "footprint + clearance are not traversable for the navigator, the scheduler and the "
        "ground truth's reachable area", source="doorway-explorer (docs/architecture.md Robot)", finite=True, ge=0)
    squeeze_radius_m: float = param(
        1.0, "when no path or frontier is reachable at the clearance, the navigator and the "
        "scheduler plan again with the footprint alone within this distance of the robot: the "
        "way out of a pocket whose mapped exit narrowed (0 = never)",
        source="doorway-explorer (docs/architecture.md Robot)", finite=True, ge=0)

    @property
    def passage_radius_m(self) -> float:
        """Footprint plus clearance (m): the least distance to an obstacle at which the robot's
        centre may be planned, and the radius of the ground truth's reachable area."""
        return self.footprint_radius_m + self.clearance_m
