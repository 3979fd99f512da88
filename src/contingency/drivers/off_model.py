"""Simulated humans the ``reach`` analysis did NOT assume (registered in :mod:`contingency.drivers.registry`).

Every driver of :mod:`contingency.drivers.model` draws its actions from the robot's own model. These
do not:

- ``idm``: highway-env's own ``IDMVehicle`` (intelligent driver model + highway-env's lane-following
  steering controller) on the route of its true goal (``o2 -> o0`` straight, ``o2 -> o3`` left). It
  drives in a private highway-env ``Road`` (same network as the world) next to a stand-in for the robot
  (a plain ``Vehicle`` put at the robot's observed pose and speed at the start of every step and moving
  straight at that speed during it), so its longitudinal control slows down, brakes and stops for the
  robot when the robot is in its lane ahead. The private road has no right-of-way rules (the
  human's straight lane has priority over the robot's left turn in highway-env's rules anyway) and no
  collision response (the world detects collisions). highway-env's kinematics would let the car
  reverse when the IDM brakes hard at standstill; its speed is clipped at 0 after every frame (the
  only change to highway-env's behaviour). Parameters are drawn per seed (instance
  attributes only; no highway-env class attribute is ever written), uniformly from
  :data:`IDM_PARAMETER_RANGES`; ``target_speed`` is a factor of the model's speed.
- ``late-decider``: drives the straight lane centre at the model's speed and commits to its goal only
  at a seeded decision point, the lane distance ``y`` uniformly in :data:`LATE_DECISION_Y_RANGE` (the
  left-turn lane leaves the straight one at y = -11 m). A left-turner then pursues its goal's lane (pure
  pursuit, curvature at most 1/6 m). Before the decision it looks exactly like a straight driver.
- ``lane-drift``: follows its goal's lane with a seeded sinusoidal lateral offset inside the lane
  (amplitude :data:`DRIFT_AMPLITUDE_RANGE`, wavelength :data:`DRIFT_WAVELENGTH_RANGE`, starting at 0)
  and a speed ``v_model (1 + a sin(2 pi t / T + theta))`` with ``a`` in :data:`DRIFT_SPEED_RANGE` (so
  within +-30 %) and ``T`` in :data:`DRIFT_SPEED_PERIOD_RANGE`.
- ``beta-mismatch`` / ``beta-mismatch-3``: the Boltzmann human with its own rationality ``beta_h`` = 0.3
  / 3 instead of the model's ``beta``: ``P_h(u) ∝ P(u | x, g)^(beta_h / beta)`` (exact, since
  ``P ∝ exp(beta Q)``), sampled with its own seeded stream.

The first three move freely (``moves_freely = True``): they answer ``next_state(x_h, b, k, robot_state)``
with the human's pose (x, y, phi) one model step later, which the world plays back
(``IntersectionWorld.advance`` with a pose); the robot observes only that pose
(:class:`contingency.human.belief.BeliefTracker`). Frame: highway-env intersection frame (x right, y down);
m, s, rad.
"""

from __future__ import annotations

import math
from abc import abstractmethod
from typing import Any, Callable

import numpy as np

from contingency.drivers.model import Driver

__all__ = [
    "MotionDriver",
    "IDMDriver",
    "LateDeciderDriver",
    "LaneDriftDriver",
    "BetaMismatchDriver",
    "BetaMismatch3Driver",
    "IDM_PARAMETER_RANGES",
    "LATE_DECISION_Y_RANGE",
    "DRIFT_AMPLITUDE_RANGE",
    "DRIFT_WAVELENGTH_RANGE",
    "DRIFT_SPEED_RANGE",
    "DRIFT_SPEED_PERIOD_RANGE",
    "GOAL_EXITS",
]

IDM_PARAMETER_RANGES: dict[str, tuple[float, float]] = {
    "target_speed_factor": (0.8, 1.2),  # x the model's speed (m/s)
    "COMFORT_ACC_MAX": (2.0, 4.0),  # m/s^2 (highway-env default 3)
    "COMFORT_ACC_MIN": (-6.0, -3.0),  # m/s^2 (default -5)
    "TIME_WANTED": (1.0, 2.0),  # s (default 1.5)
    "DISTANCE_WANTED": (8.0, 12.0),  # m, jam distance incl. the car length (default 5 + 5)
    "DELTA": (3.5, 4.5),  # (highway-env's own DELTA_RANGE)
}
"""Per-seed uniform ranges of the ``idm`` driver's parameters."""

LATE_DECISION_Y_RANGE = (-15.0, -7.0)
"""y (m) of the ``late-decider``'s decision point on the straight lane (the human drives towards +y)."""
LATE_MAX_CURVATURE = 1.0 / 6.0  # 1/m, the late left-turner's tightest turn
DRIFT_AMPLITUDE_RANGE = (0.2, 0.8)  # m (the car stays in its 4 m lane: |offset| <= 1 m)
DRIFT_WAVELENGTH_RANGE = (20.0, 40.0)  # m
DRIFT_SPEED_RANGE = (0.1, 0.3)  # relative amplitude of the speed variation
DRIFT_SPEED_PERIOD_RANGE = (2.0, 6.0)  # s
PURSUIT_MAX_CURVATURE = 0.25  # 1/m

GOAL_EXITS = {"straight": "o0", "left": "o3"}
"""highway-env destination node of each goal of the oncoming human (from ``o2``)."""


def _uniform(rng: np.random.Generator, lo_hi: tuple[float, float]) -> float:
    return float(rng.uniform(lo_hi[0], lo_hi[1]))


class MotionDriver(Driver):
    """A driver that moves freely: ``next_state`` returns the pose one model step ahead."""

    moves_freely = True

    @abstractmethod
    def next_state(self, x_h: np.ndarray, belief: np.ndarray, step: int,
                   robot_state: np.ndarray | None = None) -> np.ndarray:
        """The human's pose (x, y, phi) (3,) after one model step from ``x_h`` (3,); ``robot_state`` =
        (x, y, heading, speed) of the robot now (drivers that react to it need it)."""

    def act(self, x_h: np.ndarray, belief: np.ndarray, step: int) -> int:
        raise ValueError(f"driver {self.name!r} moves freely (not by the model's actions): "
                         f"call next_state(x_h, belief, step, robot_state)")


# ---- path following (late-decider, lane-drift) ----------------------------------------------------------
def _human_routes():
    from contingency.road.geometry import IntersectionGeometry

    return IntersectionGeometry().human_routes()


def _pursuit_step(x: np.ndarray, route, offset: Callable[[float], float], speed: float, dt: float,
                  max_curvature: float, n_sub: int = 4) -> np.ndarray:
    """Pure pursuit of ``route`` shifted laterally by ``offset(s)`` (m) at ``speed`` for ``dt`` s
    (``n_sub`` arc-integrated substeps, look-ahead max(4 m, 1 s))."""
    x = np.asarray(x, dtype=float).copy()
    h = dt / n_sub
    look = max(4.0, speed * 1.0)
    for _ in range(n_sub):
        s, _e = route.frenet(x[0], x[1])
        st = float(s) + look
        px, py, ph = route.pose_at(st)
        off = offset(st)
        tx, ty = px - off * math.sin(ph), py + off * math.cos(ph)
        dx, dy = tx - x[0], ty - x[1]
        lx = math.cos(x[2]) * dx + math.sin(x[2]) * dy
        ly = -math.sin(x[2]) * dx + math.cos(x[2]) * dy
        kappa = 2.0 * ly / max(lx * lx + ly * ly, 1e-9)
        kappa = min(max(kappa, -max_curvature), max_curvature)
        mid = x[2] + 0.5 * kappa * speed * h
        x[0] += speed * h * math.cos(mid)
        x[1] += speed * h * math.sin(mid)
        x[2] = (x[2] + kappa * speed * h) % (2 * math.pi)
    return x


class LateDeciderDriver(MotionDriver):
    """Straight lane centre at the model's speed, its goal's lane only after a seeded decision point."""

    name = "late-decider"

    def reset(self) -> None:
        super().reset()
        self.decision_y = _uniform(self.rng, LATE_DECISION_Y_RANGE)
        self.decided_at: int | None = None
        self._routes = _human_routes()

    def next_state(self, x_h, belief, step, robot_state=None) -> np.ndarray:
        x = np.asarray(x_h, dtype=float)
        if self.decided_at is None and x[1] >= self.decision_y:
            self.decided_at = int(step)
        route = self._routes[self.ctx.goal if self.decided_at is not None else "straight"]
        return _pursuit_step(x, route, lambda s: 0.0, float(self.model.speed), float(self.model.dt),
                             LATE_MAX_CURVATURE)


class LaneDriftDriver(MotionDriver):
    """Its goal's lane with a seeded lateral drift inside the lane and a speed varying within +-30 %."""

    name = "lane-drift"

    def reset(self) -> None:
        super().reset()
        r = self.rng
        self.amplitude = _uniform(r, DRIFT_AMPLITUDE_RANGE) * (1.0 if r.random() < 0.5 else -1.0)
        self.wavelength = _uniform(r, DRIFT_WAVELENGTH_RANGE)
        self.speed_amplitude = _uniform(r, DRIFT_SPEED_RANGE)
        self.speed_period = _uniform(r, DRIFT_SPEED_PERIOD_RANGE)
        self.speed_phase = float(r.uniform(0.0, 2 * math.pi))
        self._route = _human_routes()[self.ctx.goal]
        self._s0: float | None = None

    def speed_at(self, t: float) -> float:
        """Speed (m/s) at time ``t`` (s) since the start."""
        v0 = float(self.model.speed)
        return v0 * (1.0 + self.speed_amplitude * math.sin(2 * math.pi * t / self.speed_period + self.speed_phase))

    def offset_at(self, s: float) -> float:
        """Lateral offset (m) from the lane centre at route arc length ``s`` (m)."""
        return self.amplitude * math.sin(2 * math.pi * (s - self._s0) / self.wavelength)

    def next_state(self, x_h, belief, step, robot_state=None) -> np.ndarray:
        x = np.asarray(x_h, dtype=float)
        if self._s0 is None:
            self._s0 = float(self._route.frenet(x[0], x[1])[0])
        dt = float(self.model.dt)
        v = 0.5 * (self.speed_at(step * dt) + self.speed_at((step + 1) * dt))
        return _pursuit_step(x, self._route, self.offset_at, v, dt, PURSUIT_MAX_CURVATURE)


# ---- highway-env's IDM ---------------------------------------------------------------------------------
class IDMDriver(MotionDriver):
    """highway-env's ``IDMVehicle`` on its true goal's route, reacting to a stand-in of the robot."""

    name = "idm"
    frames_per_step = 2  # private simulator frames per model step

    def reset(self) -> None:
        super().reset()
        r = self.rng
        self.params = {k: _uniform(r, v) for k, v in IDM_PARAMETER_RANGES.items()}
        self._road = None
        self.vehicle = None
        self._proxy = None

    def _build(self, x: np.ndarray, robot_state: np.ndarray | None) -> None:
        from highway_env.road.road import Road
        from highway_env.vehicle.behavior import IDMVehicle
        from highway_env.vehicle.kinematics import Vehicle

        from contingency.sim.world import make_intersection_network

        road = Road(network=make_intersection_network(), np_random=np.random.default_rng(self.ctx.seed),
                    record_history=False)
        v0 = float(self.model.speed)
        car = IDMVehicle(road, [float(x[0]), float(x[1])], heading=float(x[2]), speed=v0,
                         target_speed=v0 * self.params["target_speed_factor"], enable_lane_change=False)
        for k in ("COMFORT_ACC_MAX", "COMFORT_ACC_MIN", "TIME_WANTED", "DISTANCE_WANTED", "DELTA"):
            setattr(car, k, float(self.params[k]))  # instance attributes: the class keeps its defaults
        car.plan_route_to(GOAL_EXITS[self.ctx.goal])
        vehicles = [car]
        if robot_state is not None:
            proxy = Vehicle(road, [float(robot_state[0]), float(robot_state[1])], heading=float(robot_state[2]),
                            speed=float(robot_state[3]))
            proxy.collidable = False  # instance attribute; collisions are the world's business
            self._proxy = proxy
            vehicles.append(proxy)
        road.vehicles = vehicles
        self._road, self.vehicle = road, car

    def next_state(self, x_h, belief, step, robot_state=None) -> np.ndarray:
        x = np.asarray(x_h, dtype=float)
        if self._road is None:
            self._build(x, robot_state)
        if self._proxy is not None and robot_state is not None:
            p = self._proxy
            p.position = np.array([float(robot_state[0]), float(robot_state[1])])
            p.heading, p.speed = float(robot_state[2]), max(float(robot_state[3]), 0.0)
            p.action = {"acceleration": 0.0, "steering": 0.0}
            p.on_state_update()
        dt = float(self.model.dt) / self.frames_per_step
        c = self.vehicle
        for _ in range(self.frames_per_step):
            self._road.act()
            self._road.step(dt)
            if c.speed < 0.0:  # highway-env's Vehicle may reverse under IDM braking; a driver stops instead
                c.speed = 0.0
        return np.array([c.position[0], c.position[1], c.heading % (2 * math.pi)], dtype=float)


# ---- Boltzmann with the wrong beta ---------------------------------------------------------------------
def _model_beta(model: Any) -> float:
    return float(getattr(getattr(model, "config", None), "beta", 1.0))


class BetaMismatchDriver(Driver):
    """The model's Boltzmann human with its own rationality ``beta_h`` (``human_beta``)."""

    name = "beta-mismatch"
    human_beta = 0.3

    def probabilities_h(self, x_h: np.ndarray) -> np.ndarray:
        """``P_h(u | x_h, g_true) ∝ P(u | x_h, g_true)^(beta_h / beta)`` (n_u,)."""
        p = self.probabilities(x_h)
        with np.errstate(divide="ignore"):
            z = (self.human_beta / _model_beta(self.model)) * np.log(p)
        z = z - np.max(z)
        q = np.exp(z)
        return q / q.sum()

    def act(self, x_h: np.ndarray, belief: np.ndarray, step: int) -> int:
        q = self.probabilities_h(x_h)
        if not (np.all(np.isfinite(q)) and q.sum() > 0):
            raise ValueError(f"likelihood at x_h={np.asarray(x_h).tolist()} is not a distribution: {q.tolist()}")
        return int(self.rng.choice(self.n_actions, p=q))


class BetaMismatch3Driver(BetaMismatchDriver):
    """``beta-mismatch`` with ``beta_h = 3`` (more rational than the model assumes)."""

    name = "beta-mismatch-3"
    human_beta = 3.0
