"""The gymnasium view of a several-human scene (``IntersectionEnv(n_humans=2, scene=...)`` builds it): the agent
drives the ego, each human is driven by its driver, and one Bayes learner per human learns its goal online, as in
:func:`contingency.multi.episode.run_multi_episode` (the same step: :func:`contingency.multi.episode.advance`).
Frame: highway-env's intersection frame (x right, y down); m, s, rad.

Observation (float32, ``5 + sum_i (5 + K_i) + 1`` numbers, clipped to the space's bounds): [0:5] ego x, y (m),
cos, sin of its heading, speed (m/s); then per human i (scene order): x, y (m), cos, sin of its heading, speed
(m/s), and the robot's belief over its K_i goals (the human's goal names, ``info["goal_names"]``); last the time
since reset (s). ``two-oncoming``: 5 + 7 + 7 + 1 = 20 numbers; ``oncoming-crossing``: 5 + 7 + 8 + 1 = 21;
``platoon-crossing``: 5 + 7 + 7 + 8 + 1 = 28.
Action and reward as :class:`contingency.gym_env.IntersectionEnv` (the ego's route progress / 10, minus 5 on
a collision with any human). ``info``: true_goals, crashed, min_distance_m (per human), human_gap_m.
"""
from __future__ import annotations

import numpy as np
from gymnasium import spaces

from contingency.episode.config import EpisodeConfig
from contingency.multi.episode import advance, episode_humans, episode_world
from contingency.multi.scenes import scene_humans

__all__ = ["MultiHumanCore"]


class MultiHumanCore:
    """What :class:`contingency.gym_env.IntersectionEnv` holds for a several-human scene: the spaces, and the
    reset, observation and step of the humans' world."""

    def __init__(self, scene: str, goals: tuple | None, prior: float, drivers: str, robot_speed: float,
                 human_speed: float | None, threshold: float) -> None:
        self.slots = scene_humans(scene)
        self.scene, self.goals, self.prior, self.drivers = scene, goals, float(prior), drivers
        self.robot_speed, self.human_speed, self.threshold = float(robot_speed), human_speed, float(threshold)
        EpisodeConfig(planner="safeguard-all", scene=scene, goal=",".join(goals) if goals else "straight",
                      driver=drivers, prior=self.prior, threshold=self.threshold)  # checked now, not at reset
        n = 5 + sum(5 + len(h.goals) for h in self.slots) + 1
        hi = np.full(n, 200.0, dtype=np.float32)
        lo = -hi
        i = 5
        hi[2:4], lo[2:4], lo[4], hi[4] = 1, -1, -40, 40
        for h in self.slots:
            hi[i + 2:i + 4], lo[i + 2:i + 4], lo[i + 4], hi[i + 4] = 1, -1, 0, 40
            hi[i + 5:i + 5 + len(h.goals)], lo[i + 5:i + 5 + len(h.goals)] = 1, 0
            i += 5 + len(h.goals)
        lo[-1], hi[-1] = 0, 1e4
        self.observation_space = spaces.Box(lo, hi, dtype=np.float32)
        self.humans = self.world = None

    def reset(self, rng: np.random.Generator) -> dict:
        goals = self.goals or tuple(h.goals[int(rng.integers(len(h.goals)))] for h in self.slots)
        cfg = EpisodeConfig(planner="safeguard-all", scene=self.scene, goal=",".join(goals), driver=self.drivers,
                            prior=self.prior, seed=int(rng.integers(2**31 - 1)), robot_speed=self.robot_speed,
                            human_speed=self.human_speed, threshold=self.threshold)
        self.cfg, self.true_goals = cfg, goals
        self.humans = episode_humans(cfg)
        self.world = episode_world(cfg, self.humans)
        self.k = 0
        return {"true_goals": list(goals), "goal_names": [list(h.goals) for h in self.slots]}

    def obs(self) -> np.ndarray:
        r, w = self.world.robot_state, self.world
        parts = [r[0], r[1], np.cos(r[2]), np.sin(r[2]), r[3]]
        for h, x, v in zip(self.humans, w.human_states, w.speeds):
            parts += [x[0], x[1], np.cos(x[2]), np.sin(x[2]), v, *h.tracker.belief]
        o = np.array(parts + [w.time_s], dtype=np.float64)
        return np.clip(o, self.observation_space.low, self.observation_space.high).astype(np.float32)

    def step(self, a: float, d: float):
        step = advance(self.world, self.humans, a, d, self.k, self.cfg.confidence)
        self.k += 1
        info = {"true_goals": list(self.true_goals), "crashed": step.crashed,
                "min_distance_m": [float(v) for v in step.min_distance_m], "human_gap_m": step.human_gap_m}
        return step, info

