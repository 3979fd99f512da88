"""The scenes of the closed-loop experiments by name (``EpisodeConfig.scene``, names in
:data:`contingency.episode.config.SCENE_NAMES`):

- ``highway`` (default): highway-env's ``intersection-v0`` (:mod:`contingency.episode.highway`, y down);
- ``paper``: the reference's own intersection and Table I protocol (:mod:`contingency.paper.protocol`);
- ``two-oncoming``, ``oncoming-crossing``, ``platoon-crossing``: several humans (:mod:`contingency.multi.scenes`,
  :mod:`contingency.multi.episode`).

A scene runs an episode (``run(cfg, video, model=, oracle=) -> EpisodeRecord``) and builds what its
episodes need before a sweep starts (``warm(cfg) -> dict``).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

from contingency.episode.config import SCENE_NAMES, EpisodeConfig
from contingency.episode.highway import run_highway_episode, warm_highway_episode
from contingency.episode.record import EpisodeRecord
from contingency.multi.episode import run_multi_episode, warm_multi_episode
from contingency.multi.scenes import MULTI_SCENES
from contingency.paper.protocol import run_paper_episode, warm_paper_episode

__all__ = ["Scene", "SCENES"]


@dataclass(frozen=True)
class Scene:
    """A scene by name: how it runs one episode and how it warms up."""

    name: str
    run: Callable[..., EpisodeRecord]
    warm: Callable[[EpisodeConfig], dict[str, Any]]


SCENES: dict[str, Scene] = {s.name: s for s in (Scene("highway", run_highway_episode, warm_highway_episode),
                                                Scene("paper", run_paper_episode, warm_paper_episode),
                                                *(Scene(n, run_multi_episode, warm_multi_episode) for n in MULTI_SCENES))}
if tuple(SCENES) != SCENE_NAMES:  # the config validates against SCENE_NAMES: both name the same scenes
    raise ImportError(f"SCENES {tuple(SCENES)} differ from EpisodeConfig's SCENE_NAMES {SCENE_NAMES}")
