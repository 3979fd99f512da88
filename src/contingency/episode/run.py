"""One episode by scene (:func:`run_episode`); see :mod:`contingency.episode` for the closed loop."""
from __future__ import annotations

from typing import Any

from contingency.episode.config import EpisodeConfig
from contingency.episode.record import EpisodeRecord
from contingency.episode.scenes import SCENES

__all__ = ["run_episode"]


def run_episode(cfg: EpisodeConfig, video: str | None = None, *, model: Any = None, oracle: Any = None) -> EpisodeRecord:
    """Run one episode of ``cfg.scene`` and return its record; ``video`` = path of a GIF to write.

    ``model``/``oracle`` override the ``reach`` human model (default ``build_model("highway")`` at
    ``cfg.human_speed``) and the TTL oracle (default ``ttl_oracle(model)``, built only if needed).
    """
    if not isinstance(cfg, EpisodeConfig):
        raise ValueError(f"cfg must be an EpisodeConfig, got {type(cfg).__name__}")
    return SCENES[cfg.scene].run(cfg, video, model=model, oracle=oracle)
