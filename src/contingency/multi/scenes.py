"""The scenes with several humans (``EpisodeConfig.scene``): who drives where, in highway-env's intersection.

Every human is a Dubins car of a ``reach`` highway preset on one approach (:mod:`reach.scenarios.approaches`):
its start is given in its approach's own frame (the north one, where the presets live) and rotated to the
world; its goals are its preset's (``highway``: straight, left; ``highway-3way``: straight, left, right).

- ``two-oncoming``: a platoon of two oncoming cars on the north approach, the leader at (-2, -25) (the
  single-human scenes' start) and the follower 10 m behind it at (-2, -35), both at the preset's speed (the
  ``highway-long`` preset: ``highway`` with the approach 12 m longer, so the follower starts on its grid).
  The follower keeps its distance because both drive the Dubins model at one fixed speed: along the shared
  lane their arc-length gap stays 10 m whatever either does (neither can brake or speed up), and once their
  paths part it only grows; the episode records the smallest footprint distance between the two
  (``human_gap_min_m``), and ``tests/multi`` checks it stays positive for every pair of goals and the rational,
  worst-case and noisily-rational drivers.
- ``oncoming-crossing``: the oncoming car on the north approach at (-2, -25) (the single-human start, 6 m/s), and
  a car on the west approach (start (-25, 2), heading east, 3 m/s) that goes straight across the robot's left
  turn, turns left (north exit) or right (south exit): three goals (the ``highway-3way`` preset rotated by three
  quarter turns). Its speed keeps the two humans apart for every pair of goals (it reaches the oncoming car's
  lane 3 s after that car has passed); ``human_gap_min_m`` is recorded here too.
- ``platoon-crossing``: three humans, the ``two-oncoming`` platoon and the crossing car of ``oncoming-crossing``
  started 3 m farther back (-28, 2) (its preset grid's edge), so that it reaches the oncoming lanes 4 s after the
  leader and 2.3 s after the follower: the three keep apart for every triple of goals (``tests/multi``). Its
  nested tree has 2 x 2 x 3 = 12 leaves before pruning.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["HumanSlot", "MULTI_SCENES", "MULTI_PLANNERS", "scene_humans", "scene_goals"]

MULTI_PLANNERS = ("safeguard-all", "heuristic", "max-ttl", "adaptive-ttl", "joint-branch")
"""The planners of the several-human scenes (:class:`contingency.multi.planner.MultiHumanPlanner`)."""

_GOALS = {"highway": ("straight", "left"), "highway-long": ("straight", "left"),
          "highway-3way": ("straight", "left", "right")}


@dataclass(frozen=True)
class HumanSlot:
    """One human of a scene: its approach, its start in that approach's own (north) frame, its preset."""

    approach: str
    start: tuple[float, float, float]
    preset: str = "highway"
    speed: float | None = None  # m/s; None: the episode's human_speed (None there: the preset's 6 m/s)

    @property
    def goals(self) -> tuple[str, ...]:
        return _GOALS[self.preset]


MULTI_SCENES: dict[str, tuple[HumanSlot, ...]] = {
    "two-oncoming": (HumanSlot("north", (-2.0, -25.0, math.pi / 2), "highway-long"),
                     HumanSlot("north", (-2.0, -35.0, math.pi / 2), "highway-long")),
    "oncoming-crossing": (HumanSlot("north", (-2.0, -25.0, math.pi / 2)),
                          HumanSlot("west", (-2.0, -25.0, math.pi / 2), "highway-3way", 3.0)),
    "platoon-crossing": (HumanSlot("north", (-2.0, -25.0, math.pi / 2), "highway-long"),
                         HumanSlot("north", (-2.0, -35.0, math.pi / 2), "highway-long"),
                         HumanSlot("west", (-2.0, -28.0, math.pi / 2), "highway-3way", 3.0)),
}
"""Scene name -> its humans (see the module docstring)."""


def scene_humans(scene: str) -> tuple[HumanSlot, ...]:
    """The humans of a several-human scene (ValueError naming the scenes)."""
    if scene not in MULTI_SCENES:
        raise ValueError(f"scene {scene!r} has no several humans; those that do: {', '.join(MULTI_SCENES)}")
    return MULTI_SCENES[scene]


def scene_goals(scene: str) -> tuple[tuple[str, ...], ...]:
    """Each human's goal names."""
    return tuple(h.goals for h in scene_humans(scene))
