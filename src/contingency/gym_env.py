"""Gymnasium view of the intersection world (``contingency/Intersection-v0``, registered by
:mod:`contingency.sim.world`): the agent drives the ego, a simulated human drives the other car, and the
robot's belief is learnt by the same :class:`contingency.human.belief.BeliefTracker` as in
:func:`contingency.episode.run_episode` (and, as there, no longer updated once the human is inside its
true goal's region). Frame: highway-env's intersection frame (x right, y down); m, s, rad.
"""
from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from contingency.human.model import in_goal as human_in_goal
from contingency.human.model import load_human_model, start_pose
from contingency.sim.world import IntersectionWorld, WorldConfig, model_step_fn

__all__ = ["IntersectionEnv"]


class IntersectionEnv(gym.Env):
    """Gymnasium view of the world: the agent drives the ego, a simulated human drives the other car.

    Action: Box[-1, 1]^2 mapped linearly to (acceleration in ``acceleration_range`` m/s^2, steering in
    ``steering_range`` rad), held for one model step (``model.dt`` s).
    Observation (float32, 12): ego x, y, cos h, sin h, speed; human x, y, cos phi, sin phi, speed;
    the robot's online belief b("straight") (``model.learner`` through
    :class:`contingency.human.belief.BeliefTracker`, from the observed human motion); time (s).
    Reward: route progress of the ego this step / 10 m, minus 5 on a collision.
    Terminated on a collision or when the ego passes its goal; truncated at ``duration_s``.
    ``goal=None`` draws the human's true goal from ``np_random`` at each reset. Without ``world_config``
    the human starts at the model's start (``model.human_start`` or ``model.config.start``).
    ``threshold``: delta of ``U^t = {u : P(u | x; g*) >= delta}`` (the adversarial driver's legality and the
    tracker's ``inside_ut`` test).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(
        self,
        goal: str | None = None,
        prior: float = 0.5,
        driver: str = "noisily-rational",
        robot_speed: float = 6.0,
        human_speed: float | None = None,
        duration_s: float = 8.0,
        model=None,
        oracle=None,
        world_config: WorldConfig | None = None,
        render_mode: str | None = None,
        threshold: float = 0.27,
    ) -> None:
        from contingency.drivers.registry import available_drivers

        self.model = model if model is not None else load_human_model(human_speed)
        names = tuple(self.model.goal_names)
        if goal is not None and goal not in names:
            raise ValueError(f"goal must be one of {names} or None, got {goal!r}")
        if not (np.isfinite(prior) and 0 < prior < 1):
            raise ValueError(f"prior must lie in the open interval (0, 1), got {prior}")
        if driver not in available_drivers():
            raise ValueError(f"unknown driver {driver!r}; valid drivers: {', '.join(available_drivers())}")
        if not (np.isfinite(duration_s) and 0 < duration_s <= 120):
            raise ValueError(f"duration_s must be in (0, 120] s, got {duration_s}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or None, got {render_mode!r}")
        if world_config is None:  # the human starts where the model does (as in run_episode)
            start = start_pose(self.model)
            wkw = {} if start is None else {"human_start": start}
            world_config = WorldConfig(robot_speed=robot_speed, **wkw)
        base = world_config
        if abs(base.model_dt - float(self.model.dt)) > 1e-12:
            from dataclasses import replace

            base = replace(base, model_dt=float(self.model.dt))
        self.world = IntersectionWorld(base, model_step_fn(self.model), float(self.model.speed))
        self.goal, self.prior, self.driver_name, self.duration_s = goal, float(prior), driver, float(duration_s)
        self.oracle = oracle
        if isinstance(threshold, bool) or not isinstance(threshold, (int, float)) or not 0.0 <= threshold <= 1.0:
            raise ValueError(f"threshold must be a number in [0, 1], got {threshold!r}")
        self.threshold = float(threshold)
        self.render_mode = render_mode
        self.action_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        hi = np.array([200, 200, 1, 1, 40, 200, 200, 1, 1, 40, 1, 1e4], dtype=np.float32)
        lo = -hi
        lo[[4, 9, 10, 11]] = (-40, 0, 0, 0)
        self.observation_space = spaces.Box(lo, hi, dtype=np.float32)
        self._driver = None

    def _obs(self) -> np.ndarray:
        r = self.world.robot_state
        h = self.world.human_state
        b = self._tracker.belief
        o = np.array([r[0], r[1], np.cos(r[2]), np.sin(r[2]), r[3], h[0], h[1], np.cos(h[2]), np.sin(h[2]),
                      self.world.human_speed, b[0], self.world.time_s], dtype=np.float64)
        return np.clip(o, self.observation_space.low, self.observation_space.high).astype(np.float32)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Draw the true goal (if not fixed), seed the driver and the world from ``np_random``."""
        from contingency.drivers.model import DriverContext
        from contingency.drivers.registry import make_driver

        super().reset(seed=seed)
        names = tuple(self.model.goal_names)
        self.true_goal = self.goal or names[int(self.np_random.integers(len(names)))]
        oracle = self.oracle
        if oracle is None and self.driver_name == "adversarial":
            from reach.scenarios.intersection import ttl_oracle

            oracle = self.oracle = ttl_oracle(self.model, threshold=self.threshold)
        ctx = DriverContext(self.model, self.true_goal, int(self.np_random.integers(2**31 - 1)), oracle,
                            threshold=self.threshold)
        self._driver = make_driver(self.driver_name, ctx)
        self.world.reset(int(self.np_random.integers(2**31 - 1)))
        from contingency.human.belief import BeliefTracker

        self._tracker = BeliefTracker(self.model, np.array([self.prior, 1.0 - self.prior]), names.index(self.true_goal),
                                      self.threshold)
        self._s = self.world.progress()[0]
        self._human_goal_reached = False
        self._keep_lane = int(np.argmin(np.abs(np.asarray(self.model.turn_rates, dtype=float))))
        return self._obs(), {"true_goal": self.true_goal}

    def step(self, action):
        if self._driver is None:
            raise RuntimeError("reset() must be called before step()")
        act = np.clip(np.asarray(action, dtype=float).reshape(2), -1.0, 1.0)
        (alo, ahi), (slo, shi) = self.world.config.acceleration_range, self.world.config.steering_range
        a = alo + (act[0] + 1.0) / 2.0 * (ahi - alo)
        d = slo + (act[1] + 1.0) / 2.0 * (shi - slo)
        x_h = self.world.human_state
        b = self._tracker.belief
        if getattr(self._driver, "moves_freely", False):  # idm, late-decider, lane-drift: a pose, not an action
            target = self._driver.next_state(x_h, b, self.world.steps, self.world.robot_state)
            out = self.world.advance(a, d, target)
            u = -1
        else:
            u = self._keep_lane if self._human_goal_reached else self._driver.act(x_h, b, self.world.steps)
            out = self.world.advance(a, d, u)
        if self._human_goal_reached:  # as run_episode: past its goal the model describes nothing
            u_seen = self._tracker.nearest_action(x_h, out.human_state)
        else:  # the belief from the observed motion (contingency.human.belief)
            u_seen = self._tracker.observe(x_h, out.human_state).action
        self._human_goal_reached = self._human_goal_reached or human_in_goal(
            self.model, out.human_state, tuple(self.model.goal_names).index(self.true_goal))
        s = self.world.progress()[0]
        reward = (s - self._s) / 10.0 - 5.0 * float(out.crashed)
        self._s = s
        terminated = bool(out.crashed or self.world.reached_goal())
        truncated = bool(self.world.time_s >= self.duration_s - 1e-9)
        info = {"true_goal": self.true_goal, "human_action": u, "observed_action": int(u_seen), "crashed": out.crashed,
                "min_distance_m": out.min_distance_m}
        return self._obs(), float(reward), terminated, truncated, info

    def render(self):
        """An RGB frame (H, W, 3) of the scene, drawn with matplotlib (``render_mode="rgb_array"``)."""
        if self.render_mode != "rgb_array":
            return None
        from contingency.sim.animation import render_scene

        b = self._tracker.belief
        return render_scene(self.world, belief=b)
