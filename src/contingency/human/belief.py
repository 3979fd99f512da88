"""The robot's belief over the human's goal, learnt from the human's OBSERVED motion.

:class:`BeliefTracker` is the one place that turns two observed human states (x, y, phi) (intersection
frame, m, rad, ``model.dt`` s apart) into a belief update with ``reach``'s own learner
(``model.learner``, the object the TTL analysis is about).

Observation model (per step, from ``x`` to the observed ``x'``):

1. **Exact**: if one model action ``u`` reproduces ``x'`` from ``x`` exactly (``model.step``, error
   ``|dp| + |dphi| <= exact_atol``), the update is ``learner.update(e, x, u)``: bit for bit the update
   the episode loop always did (``observed_action``). The scripted drivers (sampled from the model)
   are always explained exactly.
2. **Otherwise** (a driver that is not the model: IDM, lane drift, late decider, ...): the observed
   displacement has likelihood ``P(x' | x, g) = sum_u P(u | x, g) N(x'; x_u, Sigma)`` under each goal
   ``g``, where ``x_u`` is the model's successor of action ``u`` *at the human's observed speed*
   ``v = |p' - p| / dt`` (the model's actions are curvatures ``omega_u / v_model``, so a car that drives
   slower turns its heading less per step and a stopped car reveals nothing), and ``Sigma`` is a
   diagonal Gaussian: ``position_std_m`` on x and y, ``heading_std_rad`` on the heading change. The
   Gaussian factor does not depend on ``g``, so the update is the Bayes step with likelihood
   ``sum_u w_u P(u | x, g)`` (``w`` = the normalised Gaussian weights of the successors), applied with
   ``learner.update_likelihood``. Every Dubins successor moves along the held heading, so for models
   without a STOP action only the heading change tells the actions apart.

Per step the tracker also records the nearest model action (exact, else the largest weight), its
likelihood ``P(u_obs | x, g_true)``, whether it lies in ``U^t = {u : P(u | x, g_true) >= threshold}``
(the set the worst-case TTL assumes; 1e-12 tolerance, as the adversarial driver's legality check), and
the distance from the observation to the nearest successor at the MODEL's speed (position m, heading
rad): how far the human is from anything the model can do.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["ObservationNoise", "Observation", "BeliefTracker", "U_T_TOL"]

U_T_TOL = 1e-12
"""Tolerance of the ``U^t`` membership test (the adversarial driver's legality check uses the same)."""


@dataclass(frozen=True)
class ObservationNoise:
    """Noise of the observation model (see the module docstring).

    ``heading_std_rad``: std of the heading change (rad); the default 0.02 rad is a little under half the
    0.046 rad between neighbouring successors of the ``highway`` preset (6 m/s, curvature 1/13 m, 0.1 s).
    ``position_std_m``: std of each position coordinate (m). ``exact_atol``: error (m + rad) below which
    an observation counts as exactly one model action.
    """

    heading_std_rad: float = 0.02
    position_std_m: float = 0.1
    exact_atol: float = 1e-6

    def __post_init__(self) -> None:
        for name in ("heading_std_rad", "position_std_m", "exact_atol"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {v!r}")


@dataclass(frozen=True)
class Observation:
    """One observed step: the nearest model action, whether it explained the step exactly, the
    weights over actions (one-hot when exact), ``P(u_obs | x, g_true)``, ``U^t`` membership, and the
    distance to the nearest model successor at the model's speed (position m, heading rad)."""

    action: int
    exact: bool
    weights: np.ndarray
    likelihood_true: float | None
    inside_ut: bool | None
    residual_position_m: float
    residual_heading_rad: float
    observed_speed: float


def _wrap(a: np.ndarray) -> np.ndarray:
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


@dataclass
class BeliefTracker:
    """Belief over ``model.goal_names`` learnt with ``model.learner`` from observed human states.

    ``prior``: the belief at t = 0 (K,) or b(goal 0) for two goals, entries in (0, 1).
    ``true_goal``: index of the human's true goal (for ``P(u_obs | x, g_true)`` and ``U^t``; None = not
    recorded). ``threshold``: the delta of ``U^t``.
    """

    model: object
    prior: object
    true_goal: int | None = None
    threshold: float = 0.27
    noise: ObservationNoise = field(default_factory=ObservationNoise)
    observations: list = field(init=False, default_factory=list)

    def __post_init__(self) -> None:
        b = np.atleast_1d(np.asarray(self.prior, dtype=float))
        if b.size == 1:
            b = np.array([b[0], 1.0 - b[0]])
        self.learner = self.model.learner
        self.e = self.learner.from_belief(b)
        k = len(tuple(self.model.goal_names))
        if self.true_goal is not None and not 0 <= int(self.true_goal) < k:
            raise ValueError(f"true_goal must be an index in [0, {k}), got {self.true_goal!r}")
        if not (np.isfinite(self.threshold) and 0.0 <= self.threshold <= 1.0):
            raise ValueError(f"threshold must be in [0, 1], got {self.threshold!r}")
        rates = np.asarray(self.model.turn_rates, dtype=float)
        speed = float(self.model.speed)
        # curvature of each action (1/m); a STOP action (beyond the turn rates) has none
        self._curv = rates / speed if speed > 0 else np.zeros_like(rates)

    @property
    def belief(self) -> np.ndarray:
        """The current belief (K,)."""
        return self.learner.to_belief(self.e)[0]

    def observe(self, x_prev: np.ndarray, x_next: np.ndarray) -> Observation:
        """Update the belief with the human's move from ``x_prev`` to ``x_next`` (3,) and record it."""
        x0 = np.asarray(x_prev, dtype=float).reshape(1, 3)
        x1 = np.asarray(x_next, dtype=float).reshape(3)
        if not (np.all(np.isfinite(x0)) and np.all(np.isfinite(x1))):
            raise ValueError(f"observed states must be finite, got {x0[0].tolist()} -> {x1.tolist()}")
        p = np.asarray(self.model.likelihood(x0), dtype=float)[0]  # (n_u, K)
        n_u = p.shape[0]
        cand = np.asarray(self.model.step(np.repeat(x0, n_u, axis=0), np.arange(n_u)), dtype=float)
        dpos = np.linalg.norm(cand[:, :2] - x1[None, :2], axis=1)
        dphi = np.abs(_wrap(cand[:, 2] - x1[2]))
        err = dpos + dphi
        nearest = int(np.argmin(err))
        dt = float(self.model.dt)
        v_obs = float(np.linalg.norm(x1[:2] - x0[0, :2]) / dt)
        if err[nearest] <= self.noise.exact_atol:  # today's update, exactly
            u, exact = nearest, True
            w = np.zeros(n_u)
            w[u] = 1.0
            self.e = self.learner.update(self.e, x0, np.array([u]))
        else:
            w = self._weights(x0[0], x1, v_obs, n_u)
            u, exact = int(np.argmax(w)), False
            self.e = self.learner.update_likelihood(self.e, (w @ p)[None])
        lt = inside = None
        if self.true_goal is not None:
            lt = float(p[u, int(self.true_goal)])
            inside = bool(lt >= self.threshold - U_T_TOL)
        obs = Observation(u, exact, w, lt, inside, float(dpos[nearest]), float(dphi[nearest]), v_obs)
        self.observations.append(obs)
        return obs

    def nearest_action(self, x_prev: np.ndarray, x_next: np.ndarray) -> int:
        """The model action that best explains the move (as ``observe`` picks it), without updating."""
        x0 = np.asarray(x_prev, dtype=float).reshape(1, 3)
        x1 = np.asarray(x_next, dtype=float).reshape(3)
        n_u = np.asarray(self.model.likelihood(x0)).shape[1]
        cand = np.asarray(self.model.step(np.repeat(x0, n_u, axis=0), np.arange(n_u)), dtype=float)
        err = np.linalg.norm(cand[:, :2] - x1[None, :2], axis=1) + np.abs(_wrap(cand[:, 2] - x1[2]))
        if err.min() <= self.noise.exact_atol:
            return int(np.argmin(err))
        v_obs = float(np.linalg.norm(x1[:2] - x0[0, :2]) / float(self.model.dt))
        return int(np.argmax(self._weights(x0[0], x1, v_obs, n_u)))

    def _weights(self, x0: np.ndarray, x1: np.ndarray, v_obs: float, n_u: int) -> np.ndarray:
        """Normalised Gaussian weights of the model's successors at the observed speed (n_u,)."""
        dt = float(self.model.dt)
        n_turn = len(self._curv)
        heading_change = np.zeros(n_u)
        moves = np.zeros(n_u, dtype=bool)
        heading_change[:n_turn] = self._curv * v_obs * dt
        moves[:n_turn] = True
        succ = np.repeat(x0[None, :2], n_u, axis=0)
        succ[moves] += v_obs * dt * np.array([np.cos(x0[2]), np.sin(x0[2])])
        d_head = _wrap((x1[2] - x0[2]) - heading_change)
        d_pos = np.sum((succ - x1[None, :2]) ** 2, axis=1)
        log_w = -0.5 * d_head**2 / self.noise.heading_std_rad**2 - 0.5 * d_pos / self.noise.position_std_m**2
        log_w -= log_w.max()
        w = np.exp(log_w)
        return w / w.sum()

    def summary(self) -> dict:
        """Per-episode numbers: steps observed, share explained exactly, share inside ``U^t``, the
        observation's distance to the nearest model successor (max/mean, position m and heading rad)
        and the per-step ``P(u_obs | x, g_true)``."""
        obs = self.observations
        pos = [o.residual_position_m for o in obs]
        head = [o.residual_heading_rad for o in obs]
        ins = [o.inside_ut for o in obs if o.inside_ut is not None]
        return {
            "observed_steps": len(obs),
            "observed_exact_share": (sum(o.exact for o in obs) / len(obs)) if obs else None,
            "inside_ut_share": (sum(ins) / len(ins)) if ins else None,
            "observation_residual_max_m": max(pos) if pos else None,
            "observation_residual_mean_m": float(np.mean(pos)) if pos else None,
            "observation_residual_heading_max_rad": max(head) if head else None,
            "observed_action_likelihoods": [o.likelihood_true for o in obs],
        }

