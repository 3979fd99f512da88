"""Gymnasium view of the intersection world (``contingency/Intersection-v0``, registered by
:mod:`contingency.sim.world`): the agent drives the ego, a simulated human drives the other car, and the
robot's belief is learnt by the same :class:`contingency.human.belief.BeliefTracker` as in
:func:`contingency.episode.run.run_episode` (and, as there, no longer updated once the human is inside its
true goal's region). Frame: highway-env's intersection frame (x right, y down); m, s, rad.
"""
from __future__ import annotations

from dataclasses import replace

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from reach.scenarios.intersection import ttl_oracle

from contingency.drivers.model import DriverContext
from contingency.drivers.registry import available_drivers, make_driver
from contingency.episode.step import ClosedLoop
from contingency.human.belief import BeliefTracker
from contingency.human.model import DEFAULT_THRESHOLD, load_human_model, start_pose
from contingency.multi.gym_env import MultiHumanCore
from contingency.multi.scenes import MULTI_SCENES
from contingency.sim.animation import render_multi_scene, render_scene
from contingency.sim.world import IntersectionWorld, WorldConfig, model_step_fn

__all__ = ["IntersectionEnv"]


class IntersectionEnv(gym.Env):
    """Gymnasium view of the world: the agent drives the ego, a simulated human drives the other car.

    Registered as ``contingency/Intersection-v0`` (``gym.make("contingency.gym_env:contingency/Intersection-v0")``).
    Frame: highway-env's intersection frame, x right, y down, heading from +x towards +y (clockwise on
    screen); m, s, rad. The ego comes from the south (heading -pi/2) and turns left to the west exit; the
    human comes from the north (heading +pi/2). One step = one human-model step (``model.dt``, 0.1 s).

    Action: Box[-1, 1]^2 mapped linearly to [0] acceleration in ``acceleration_range`` (m/s^2, default
    [-6, 3]) and [1] steering angle in ``steering_range`` (rad, default [-pi/4, pi/4]) of highway-env's
    kinematic bicycle (length 5 m), held for one step.
    Observation (float32, 12, clipped to the space's bounds):
    [0] ego x (m), [1] ego y (m), [2] cos(ego heading), [3] sin(ego heading), [4] ego speed (m/s),
    [5] human x (m), [6] human y (m), [7] cos(human heading), [8] sin(human heading), [9] human speed (m/s),
    [10] the robot's online belief b("straight") (from the observed human motion by
    :class:`contingency.human.belief.BeliefTracker`, the learner ``reach`` analyses), [11] time since reset (s).
    Reward: the ego's route progress this step (m, arc length along its left-turn route) / 10, minus 5 on
    a collision. Terminated on a collision (highway-env's crash flag) or when the ego passes its goal
    within its lane; truncated at ``duration_s``. ``info``: true_goal, human_action (-1 for drivers that
    move freely), observed_action, crashed, min_distance_m (signed footprint distance, m).
    ``goal=None`` draws the human's true goal from ``np_random`` at each reset. Without ``world_config``
    the human starts at the model's start (``model.human_start`` or ``model.config.start``).
    highway-env's own ``intersection-v0`` (which gymnasium calls out of date) is never created: the road
    is rebuilt from its lane classes (see docs/gym.md).
    ``threshold``: the delta of ``U^t`` for the belief tracker and the adversarial driver (give the one
    ``oracle`` was built with). One step is :class:`contingency.episode.step.ClosedLoop`'s, as in
    ``run_episode``.
    ``n_humans`` > 1 (with ``scene``, default ``two-oncoming`` for two, ``platoon-crossing`` for three): the scene's humans, each with its own
    driver and Bayes learner; observation, ``goal`` and ``driver`` as in :mod:`contingency.multi.gym_env`.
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
        threshold: float = DEFAULT_THRESHOLD,
        n_humans: int = 1,
        scene: str | None = None,
    ) -> None:
        self._multi = None
        if n_humans != 1 or scene is not None:  # several humans: contingency.multi.gym_env
            self._init_multi(n_humans, scene, goal, prior, driver, robot_speed, human_speed, duration_s, model,
                             oracle, world_config, render_mode, threshold)
            return
        self.model = model if model is not None else load_human_model(human_speed)
        names = tuple(self.model.goal_names)
        if goal is not None and goal not in names:
            raise ValueError(f"goal must be one of {names} or None, got {goal!r}")
        if isinstance(prior, (bool, np.bool_)) or not isinstance(prior, (int, float, np.number)) \
                or not (np.isfinite(prior) and 0 < prior < 1):
            raise ValueError(f"prior must lie in the open interval (0, 1), got {prior}")
        if driver not in available_drivers():
            raise ValueError(f"unknown driver {driver!r}; valid drivers: {', '.join(available_drivers())}")
        if isinstance(duration_s, (bool, np.bool_)) or not isinstance(duration_s, (int, float, np.number)) \
                or not (np.isfinite(duration_s) and 0 < duration_s <= 120):
            raise ValueError(f"duration_s must be in (0, 120] s, got {duration_s}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or None, got {render_mode!r}")
        if world_config is None:  # the human starts where the model does (as in run_episode)
            start = start_pose(self.model)
            wkw = {} if start is None else {"human_start": start}
            world_config = WorldConfig(robot_speed=robot_speed, **wkw)
        base = world_config
        if abs(base.model_dt - float(self.model.dt)) > 1e-12:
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
        self._tracker = None

    def _init_multi(self, n_humans, scene, goal, prior, driver, robot_speed, human_speed, duration_s, model, oracle,
                    world_config, render_mode, threshold) -> None:
        """``n_humans`` > 1: the scene's humans (``scene``, default two-oncoming for two, platoon-crossing for three), observation of
        :mod:`contingency.multi.gym_env`; ``goal``: None (drawn per human at each reset) or one per human,
        comma-separated; ``driver``: one, or one per human comma-separated."""
        if isinstance(n_humans, bool) or not isinstance(n_humans, int) or n_humans < 1:
            raise ValueError(f"n_humans must be a positive integer, got {n_humans!r}")
        scene = scene or {2: "two-oncoming", 3: "platoon-crossing"}.get(n_humans)
        if scene not in MULTI_SCENES or len(MULTI_SCENES[scene]) != n_humans:
            fits = [n for n, hs in MULTI_SCENES.items() if len(hs) == n_humans] or "none"
            raise ValueError(f"n_humans={n_humans} needs a scene of that many humans ({fits}), got scene={scene!r}")
        if model is not None or oracle is not None or world_config is not None:
            raise ValueError("n_humans > 1: each human builds its own model; model, oracle and world_config are "
                             "for one human")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or None, got {render_mode!r}")
        if isinstance(duration_s, (bool, np.bool_)) or not isinstance(duration_s, (int, float, np.number)) \
                or not (np.isfinite(duration_s) and 0 < duration_s <= 120):
            raise ValueError(f"duration_s must be in (0, 120] s, got {duration_s}")
        goals = None if goal is None else tuple(g.strip() for g in str(goal).split(","))
        self._multi = MultiHumanCore(scene, goals, prior, driver, robot_speed, human_speed, threshold)
        self.duration_s, self.render_mode = float(duration_s), render_mode
        self.action_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        self.observation_space = self._multi.observation_space
        self._driver = None

    def _obs(self) -> np.ndarray:
        if self._multi is not None:
            return self._multi.obs()
        r = self.world.robot_state
        h = self.world.human_state
        b = self._tracker.belief
        o = np.array([r[0], r[1], np.cos(r[2]), np.sin(r[2]), r[3], h[0], h[1], np.cos(h[2]), np.sin(h[2]),
                      self.world.human_speed, b[0], self.world.time_s], dtype=np.float64)
        return np.clip(o, self.observation_space.low, self.observation_space.high).astype(np.float32)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Draw the true goal (if not fixed), seed the driver and the world from ``np_random``."""
        super().reset(seed=seed)
        if self._multi is not None:
            info = self._multi.reset(self.np_random)
            self.world, self._driver = self._multi.world, True
            self._s = self.world.progress()[0]
            return self._obs(), info
        names = tuple(self.model.goal_names)
        self.true_goal = self.goal or names[int(self.np_random.integers(len(names)))]
        oracle = self.oracle
        if oracle is None and self.driver_name == "adversarial":
            oracle = self.oracle = ttl_oracle(self.model, threshold=self.threshold)
        ctx = DriverContext(self.model, self.true_goal, int(self.np_random.integers(2**31 - 1)), oracle,
                            threshold=self.threshold)
        self._driver = make_driver(self.driver_name, ctx)
        self.world.reset(int(self.np_random.integers(2**31 - 1)))
        goal_index = names.index(self.true_goal)
        self._tracker = BeliefTracker(self.model, np.array([self.prior, 1.0 - self.prior]), goal_index, self.threshold)
        self._loop = ClosedLoop(self.world, self._driver, self._tracker, self.model, goal_index)
        self._s = self.world.progress()[0]
        return self._obs(), {"true_goal": self.true_goal}

    def step(self, action):
        if self._driver is None:
            raise RuntimeError("reset() must be called before step()")
        try:
            arr = np.asarray(action)
            if arr.dtype.kind not in "biuf":  # complex, strings, objects: no real action (a cast would drop parts)
                raise TypeError
            act = arr.astype(float)
        except (TypeError, ValueError):
            act = np.full(0, np.nan)
        if act.size != 2 or not np.all(np.isfinite(act)):
            raise ValueError(f"action must be 2 finite numbers in [-1, 1] (acceleration, steering), got {action!r}")
        act = np.clip(act.reshape(2), -1.0, 1.0)
        (alo, ahi), (slo, shi) = self.world.config.acceleration_range, self.world.config.steering_range
        a = alo + (act[0] + 1.0) / 2.0 * (ahi - alo)
        d = slo + (act[1] + 1.0) / 2.0 * (shi - slo)
        if self._multi is not None:  # several humans: contingency.multi.episode.advance
            out, info = self._multi.step(a, d)
            return self._reward_and_flags(out, info)
        step = self._loop.step(a, d)  # the closed-loop step of run_episode (contingency.episode.step)
        out = step.world
        info = {"true_goal": self.true_goal, "human_action": step.human_action, "observed_action": step.observed_action,
                "crashed": out.crashed,
                "min_distance_m": out.min_distance_m}
        return self._reward_and_flags(out, info)

    def _reward_and_flags(self, out, info: dict):
        """(observation, reward, terminated, truncated, info) after a world step ``out`` (see the class doc)."""
        s = self.world.progress()[0]
        reward = (s - self._s) / 10.0 - 5.0 * float(out.crashed)
        self._s = s
        terminated = bool(out.crashed or self.world.reached_goal())
        truncated = bool(self.world.time_s >= self.duration_s - 1e-9)
        return self._obs(), float(reward), terminated, truncated, info

    def render(self):
        """An RGB frame (H, W, 3) of the scene, drawn with matplotlib (``render_mode="rgb_array"``)."""
        if self.render_mode != "rgb_array":
            return None
        if self._multi is not None:  # several humans: each in its colour, each one's belief in the title
            if self._multi.world is None:
                raise RuntimeError("reset() must be called before render()")
            return render_multi_scene(self._multi.world, [h.tracker.belief for h in self._multi.humans])
        if self._tracker is None:
            raise RuntimeError("reset() must be called before render()")
        b = self._tracker.belief
        return render_scene(self.world, belief=b)
