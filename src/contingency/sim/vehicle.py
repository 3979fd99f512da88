"""A highway-env car that moves exactly by a discrete-time Dubins model (the human that ``reach`` analyses).

Frame: highway-env intersection frame (x right, y down, heading from +x towards +y); m, s, rad.
The car is told one action index per model step (``command``, which evaluates ``step_fn(x, u)``); the
world then calls ``step(sim_dt)`` ``n_substeps`` times. At the end of the model step the state is set to
``step_fn(x, u)`` exactly (no accumulation of rounding); in between, the car moves linearly from x to
x' with the heading it held before the turn, which is the model's own convention (position moves first,
then the heading turns; a STOP action keeps it in place).
Right-of-way rules, IDM and the bicycle kinematics never act on it; collisions are flagged (``crashed``)
but do not push it: its motion is scripted.
"""

from __future__ import annotations

from typing import Callable

import numpy as np
from highway_env.vehicle.kinematics import Vehicle

__all__ = ["DubinsHumanVehicle", "StepFn", "observed_action"]

StepFn = Callable[[np.ndarray, int], np.ndarray]
"""Exact model step: state (3,) [x m, y m, phi rad] and action index -> next state (3,)."""


class DubinsHumanVehicle(Vehicle):
    """Scripted human car; state (x, y, phi) advanced by ``step_fn`` once per model step of ``model_dt`` s."""

    def __init__(
        self,
        road,
        state: np.ndarray,
        speed: float,
        step_fn: StepFn,
        model_dt: float,
        n_substeps: int = 1,
    ) -> None:
        state = np.asarray(state, dtype=float)
        if state.shape != (3,) or not np.all(np.isfinite(state)):
            raise ValueError(f"state must be a finite (x, y, phi), got {state!r}")
        if not (np.isfinite(speed) and speed >= 0):
            raise ValueError(f"speed must be a finite value >= 0 m/s, got {speed}")
        if not (np.isfinite(model_dt) and model_dt > 0):
            raise ValueError(f"model_dt must be > 0 s, got {model_dt}")
        if int(n_substeps) != n_substeps or n_substeps < 1:
            raise ValueError(f"n_substeps must be an integer >= 1, got {n_substeps}")
        super().__init__(road, state[:2].copy(), heading=float(state[2]), speed=float(speed))
        self.step_fn = step_fn
        self.model_dt = float(model_dt)
        self.n_substeps = int(n_substeps)
        self.sim_dt = self.model_dt / self.n_substeps
        self._state = state.copy()  # exact model state at the last completed model step
        self._start = state.copy()
        self._u: int | None = None
        self._k = 0
        self.color = (200, 50, 50)

    @property
    def state(self) -> np.ndarray:
        """Exact model state (3,) at the last completed model step (copy)."""
        return self._state.copy()

    @property
    def pending_action(self) -> int | None:
        """Action index of the model step in progress (-1: a ``command_state`` step), None between model steps."""
        return self._u

    def command(self, u: int) -> None:
        """Start a model step with action index ``u``; allowed only between model steps."""
        if self._u is not None:
            raise RuntimeError("command() called before the previous model step was completed")
        nxt = np.asarray(self.step_fn(self._state.copy(), int(u)), dtype=float)
        if nxt.shape != (3,) or not np.all(np.isfinite(nxt)):
            raise ValueError(f"step_fn must return a finite (3,) state, got {nxt!r}")
        self._u = int(u)
        self._start = self._state.copy()
        self._end = nxt
        self._k = 0
        # the model's own speed over this step (0 for a STOP action), for highway-env's collision checks
        self.speed = float(np.linalg.norm(nxt[:2] - self._start[:2]) / self.model_dt)

    def command_state(self, next_state: np.ndarray) -> None:
        """Start a model step that ends at ``next_state`` (x m, y m, phi rad) instead of at a model
        successor: the motion of a driver that is not the ``reach`` model (``drivers_extra``). Between
        frames the car moves linearly with its heading held, as in ``command``; allowed only between
        model steps."""
        if self._u is not None:
            raise RuntimeError("command_state() called before the previous model step was completed")
        nxt = np.asarray(next_state, dtype=float).reshape(-1)
        if nxt.shape != (3,) or not np.all(np.isfinite(nxt)):
            raise ValueError(f"next_state must be a finite (x, y, phi), got {next_state!r}")
        self._u = -1  # a free-motion step (no model action)
        self._start = self._state.copy()
        self._end = nxt.copy()
        self._k = 0
        self.speed = float(np.linalg.norm(nxt[:2] - self._start[:2]) / self.model_dt)

    def act(self, action: dict | str | None = None) -> None:
        """Ignore highway-env's action interface: the human follows only ``command``."""

    def predict_trajectory_constant_speed(self, times: np.ndarray) -> tuple[list[np.ndarray], list[float]]:
        """Straight-line prediction at the current heading (used by highway-env's right-of-way checks)."""
        d = self.speed * np.asarray(times, dtype=float)
        direction = np.array([np.cos(self.heading), np.sin(self.heading)])
        return [self.position + t * direction for t in d], [self.heading] * len(d)

    def step(self, dt: float) -> None:
        """Advance one simulator frame of ``dt`` s (must equal ``model_dt / n_substeps``)."""
        if self._u is None:
            raise RuntimeError("step() called without a command() for this model step")
        if abs(dt - self.sim_dt) > 1e-9 * max(1.0, self.sim_dt):
            raise ValueError(f"dt must equal model_dt / n_substeps = {self.sim_dt} s, got {dt}")
        self._k += 1
        if self._k == self.n_substeps:  # the model's state, exactly
            self._state = self._end
            self.position = self._end[:2].copy()
            self.heading = float(self._end[2])
            self._u = None
        else:  # along the segment the model step moves on, heading held (position moves before the turn)
            f = self._k / self.n_substeps
            self.position = self._start[:2] + f * (self._end[:2] - self._start[:2])
            self.heading = float(self._start[2])
        if self.impact is not None:  # scripted: flag the crash, do not push the car
            self.crashed = True
            self.impact = None
        self.on_state_update()


def observed_action(model, x_prev: np.ndarray, x_next: np.ndarray, atol: float = 1e-6) -> int:
    """The action index the human took between two observed model states (3,) (robot's observation).

    The turn-rate set is finite, so the action is identified by the heading change; it is checked by
    re-simulating ``model.step`` (an observation no action explains raises ValueError).
    """
    x0 = np.asarray(x_prev, dtype=float).reshape(1, 3)
    x1 = np.asarray(x_next, dtype=float).reshape(3)
    n_u = len(model.turn_rates)
    cand = np.asarray(model.step(np.repeat(x0, n_u, axis=0), np.arange(n_u)), dtype=float)
    dpos = np.linalg.norm(cand[:, :2] - x1[None, :2], axis=1)
    dphi = np.abs((cand[:, 2] - x1[2] + np.pi) % (2 * np.pi) - np.pi)
    err = dpos + dphi
    u = int(np.argmin(err))
    if err[u] > atol:
        raise ValueError(f"no action of the model explains the observed step {x0[0].tolist()} -> {x1.tolist()}")
    return u
