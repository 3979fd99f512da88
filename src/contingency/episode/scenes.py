"""The scenes of the closed-loop experiments, selected by ``EpisodeConfig.scene``.

- ``highway`` (default): highway-env's ``intersection-v0`` (:mod:`contingency.sim.world`, y down);
- ``paper``: the reference's own intersection and protocol (:mod:`contingency.paper`).
"""
from __future__ import annotations

__all__ = ["SCENES"]

SCENES = ("highway", "paper")
