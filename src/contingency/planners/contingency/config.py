"""Settings of the contingency optimiser: :class:`ContingencyConfig` and its :class:`CostWeights` (m, s, rad)."""
from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace
from typing import Any

import numpy as np

from contingency.road.geometry import HYPOTHESES, IntersectionGeometry
from contingency.road.footprints import VEHICLE_LENGTH, VEHICLE_WIDTH, DiscFootprint


__all__ = ["ContingencyConfig", "CostWeights"]

_SOLVER_FIELDS = ("solver", "rti_iterations", "rti_converge", "rti_backoff", "rti_cold", "rti_cold_iterations", "rti_tol", "rti_qp", "rti_cold_shooting",
                  "rti_cold_converge", "rti_rescue", "rti_merit", "rti_damping", "rti_library_iterations",
                  "rti_library_converge", "rti_library_candidates")  # not the NLP's


@dataclass(frozen=True)
class CostWeights:
    """Weights of the per-branch cost J (SI units squared)."""

    lateral: float = 1.0  # per m^2 of lateral offset, per step
    speed: float = 0.2  # per (m/s)^2 of (v - v_ref), per step
    progress: float = 1.0  # per m of route progress at the horizon's end (rewarded)
    accel: float = 0.05  # per (m/s^2)^2
    steer: float = 0.5  # per rad^2
    accel_rate: float = 0.2  # per (m/s^2)^2 change between steps
    steer_rate: float = 5.0  # per rad^2 change between steps
    branch_reg: float = 1.0  # masked-out branch offsets D (keeps them well-posed)

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if not (np.isfinite(v) and v >= 0):
                raise ValueError(f"weight {f.name} must be finite and >= 0, got {v!r}")


@dataclass(frozen=True)
class ContingencyConfig:
    """Optimiser configuration. Defaults: dt 0.2 s (5 Hz replanning = 2 steps of the ``highway`` human
    model's 0.1 s), 2 Euler frames of 0.1 s per step (the closed-loop world then integrates with the
    very same frames, so plans execute exactly), N = 30 (6 s: at 6-8 m/s the robot covers the 20 m
    left-turn arc plus a 20-25 m approach; the reference's 8 s would cost ~1/3 more per solve)."""

    dt: float = 0.2
    horizon_steps: int = 30
    substeps: int = 2
    v_max: float = 10.0
    v_ref: float = 8.0
    a_min: float = -5.0
    a_max: float = 3.0
    steer_max: float = math.pi / 4
    discs: int = 3
    collision: str = "capsule"  # robot discs vs human capsule | "pairs": every disc pair | "softmin" of pairs
    softmin_tau: float = 0.25  # [m^2] softmin temperature: at most tau*log(discs^2) below the true min
    margin: float = 0.5  # [m] beyond the covering shapes: prediction error, and highway-env flags a
    #                      crash already when the cars would touch within one frame at their velocities
    margin_rate: float = 0.1  # [m/s] extra clearance per second of lead time (0.6 m at 6 s)
    corridor_margin: float = 0.0  # [m] shrinks the road-limit corridor
    slack_penalty: float = 1e4  # per m^2 of collision-constraint slack; any slack > 1e-6 = failure
    belief_floor: float = 1e-3  # cost weight floor of a branch (conditioning)
    prune_belief: float = 1e-2  # hypotheses with belief below this are not planned against
    warm_start: bool = True  # shifted previous primal solution as the initial guess
    warm_duals: bool = True  # ... and its shifted multipliers (Ipopt warm_start_init_point)
    warm_mu_init: float = 1e-3
    max_iter: int = 60  # deterministic cap of warm solves (they take 3-10); failures cost at most this
    max_iter_cold: int = 200  # cap of cold solves (first call, or warm start disabled)
    max_wall_s: float = 10.0  # safety net only (a wall-clock limit would make episodes machine-dependent)
    weights: CostWeights = field(default_factory=CostWeights)
    geometry: IntersectionGeometry = field(default_factory=IntersectionGeometry)
    hypotheses: tuple[str, ...] = HYPOTHESES
    ipopt: tuple[tuple[str, Any], ...] = ()  # extra Ipopt options, e.g. (("mu_strategy", "adaptive"),)
    tree_form: str = "auto"  # "offset": U_g = U0 + (1-m) D_g | "compact" (see nlp) | "auto": compact iff >= 3 hypotheses
    goal_progress_m: float | None = None  # None: reward progress; else [m] route arc length of a goal:
    #                                       cost progress * |s_N - goal| (smoothed) instead (paper scene)
    solver: str = "ipopt"  # "ipopt": the tree NLP to convergence | "rti": real-time iterations (see .rti)
    rti_iterations: int = 3  # at most this many Gauss-Newton SQP steps per warm replan ("rti")
    rti_converge: float = math.inf  # a warm replan stops at the first plan within rti_tol whose step moved
    #                                 no control by more than this (m/s^2, rad); inf: the first plan within
    #                                 rti_tol (one step, mostly); else the last plan within rti_tol
    rti_cold: str = "ipopt"  # cold plans (no previous plan to shift): "ipopt" (the plan solver "ipopt"
    #                          makes: plan-once tables stay identical) | "sqp" (damped SQP, below)
    rti_cold_iterations: int = 30  # at most this many QPs of an "sqp" cold plan (then its last plan within
    #                                rti_tol, else Ipopt's)
    rti_backoff: float = 0.02  # [m^2] the QPs' clearance and road rows are tightened by this: absorbs one
    #                           step's linearisation error, so that most replans meet the true rows after one
    #                           step (planner_bench, full trees: 0.005 -> 60 % of replans in one step, 0.05 %
    #                           median cost gap; 0.02 -> 77 %, 0.35 %; 0.05 -> 94 %, 0.7 %; no fallbacks)
    rti_tol: float = 1e-3  # a plan violating any constraint by more than this (m, m^2, m/s, rad) -> Ipopt
    rti_cold_shooting: str = "single"  # cold plans start from: "multiple" the collision-free guess itself
    #                                      (states free, dynamics closed by the QPs) | "single" its rollout
    #                                      under route-tracking controls
    rti_cold_converge: float = 0.1  # "sqp" cold plans: done at the first plan within rti_tol whose step moved
    #                                 no entry by more than this (m, rad, m/s; paper scene: cost 0.4 % over
    #                                 Ipopt's, median); inf: the first plan within rti_tol (fast, but 2-3x
    #                                 Ipopt's cost there, and harder replans after it)
    rti_merit: float = 100.0  # cold plans: weight of the violations (m^2, m, m/s, rad) in the L1 merit that
    #                          decides whether a step is taken
    rti_damping: float = 1e-2  # cold plans: initial Levenberg-Marquardt damping added to the QP Hessian
    #                           (/4 after a taken step, x4 after a refused one)
    rti_library_iterations: int = 5  # rti_cold="library": at most this many QPs of the merit-steered SQP
    #                                  from the nearest entry
    rti_library_converge: float = 1e-3  # ... done at the first plan within rti_tol whose step moved no
    #                                    entry by more than this (m, rad, m/s); else the last within rti_tol
    rti_library_candidates: int = 3  # ... from the nearest entry, else (its QP failed or no plan within
    #                                  rti_tol) the next nearest, this many in all, then Ipopt
    rti_rescue: int = 10  # a warm replan that misses rti_tol gets at most this many QPs of the cold plans'
    #                       merit-steered SQP from the same shifted plan (done as rti_cold_converge says, else
    #                       its last plan within rti_tol) before Ipopt plans; 0: straight to Ipopt
    rti_qp: str = "riccati"  # QP solver: "riccati" (ocp_qp: numba Riccati IPM) | "hpipm", "osqp" (CasADi conic)
    set_capsules: int = 0  # 0: path predictions (one pose per step and hypothesis); M >= 1: set predictions,
    #                        each hypothesis' occupancy cover at every step as M inflated capsules (pose +
    #                        inflation rho: the human's capsule grown by rho covers every pose of its cluster)

    def __post_init__(self) -> None:
        def need(cond: bool, msg: str) -> None:
            if not cond:
                raise ValueError(msg)
        need(np.isfinite(self.dt) and 0.01 <= self.dt <= 2.0, f"dt must be in [0.01, 2] s, got {self.dt!r}")
        need(isinstance(self.horizon_steps, int) and 2 <= self.horizon_steps <= 200,
             f"horizon_steps must be an integer in [2, 200], got {self.horizon_steps!r}")
        need(isinstance(self.substeps, int) and 1 <= self.substeps <= 20,
             f"substeps must be an integer in [1, 20], got {self.substeps!r}")
        need(0 < self.v_max <= 40 and 0 <= self.v_ref <= self.v_max,
             f"need 0 < v_max <= 40 and 0 <= v_ref <= v_max, got {self.v_max!r}, {self.v_ref!r}")
        need(self.a_min < 0 < self.a_max, f"need a_min < 0 < a_max, got {self.a_min!r}, {self.a_max!r}")
        need(0 < self.steer_max < math.pi / 2, f"steer_max must be in (0, pi/2), got {self.steer_max!r}")
        need(self.margin >= 0 and self.corridor_margin >= 0 and self.margin_rate >= 0, "margins must be >= 0")
        need(0 < self.belief_floor < 0.1, f"belief_floor must be in (0, 0.1), got {self.belief_floor!r}")
        need(0 <= self.prune_belief < 0.5, f"prune_belief must be in [0, 0.5), got {self.prune_belief!r}")
        need(isinstance(self.max_iter, int) and self.max_iter >= 1, "max_iter must be an integer >= 1")
        need(isinstance(self.max_iter_cold, int) and self.max_iter_cold >= 1, "max_iter_cold must be an integer >= 1")
        need(self.max_wall_s > 0, "max_wall_s must be > 0")
        need(len(self.hypotheses) >= 1, "hypotheses must not be empty")
        need(self.collision in ("capsule", "softmin", "pairs"),
             f"collision must be 'capsule', 'pairs' or 'softmin', got {self.collision!r}")
        need(self.tree_form in ("auto", "offset", "compact"),
             f"tree_form must be 'auto', 'offset' or 'compact', got {self.tree_form!r}")
        need(0 < self.softmin_tau <= 2.0, f"softmin_tau must be in (0, 2] m^2, got {self.softmin_tau!r}")
        need(self.solver in ("ipopt", "rti"), f"solver must be 'ipopt' or 'rti', got {self.solver!r}")
        need(isinstance(self.rti_iterations, int) and 1 <= self.rti_iterations <= 50,
             f"rti_iterations must be an integer in [1, 50], got {self.rti_iterations!r}")
        need(isinstance(self.rti_cold_iterations, int) and 1 <= self.rti_cold_iterations <= 200,
             f"rti_cold_iterations must be an integer in [1, 200], got {self.rti_cold_iterations!r}")
        need(np.isfinite(self.rti_tol) and 1e-9 <= self.rti_tol <= 1e-1,
             f"rti_tol must be in [1e-9, 0.1], got {self.rti_tol!r}")
        need(np.isfinite(self.rti_backoff) and 0 <= self.rti_backoff <= 1.0,
             f"rti_backoff must be in [0, 1] m^2, got {self.rti_backoff!r}")
        need(self.rti_converge > 0, f"rti_converge must be > 0 (inf allowed), got {self.rti_converge!r}")
        need(self.rti_cold_converge > 0, f"rti_cold_converge must be > 0 (inf allowed), got {self.rti_cold_converge!r}")
        need(np.isfinite(self.rti_merit) and self.rti_merit > 0, f"rti_merit must be finite and > 0, got {self.rti_merit!r}")
        need(np.isfinite(self.rti_damping) and 0 <= self.rti_damping <= 1e6,
             f"rti_damping must be in [0, 1e6], got {self.rti_damping!r}")
        need(self.rti_cold in ("ipopt", "sqp", "library"),
             f"rti_cold must be 'ipopt', 'sqp' or 'library', got {self.rti_cold!r}")
        need(isinstance(self.rti_library_iterations, int) and 1 <= self.rti_library_iterations <= 50,
             f"rti_library_iterations must be an integer in [1, 50], got {self.rti_library_iterations!r}")
        need(isinstance(self.rti_library_candidates, int) and 1 <= self.rti_library_candidates <= 20,
             f"rti_library_candidates must be an integer in [1, 20], got {self.rti_library_candidates!r}")
        need(self.rti_library_converge > 0,
             f"rti_library_converge must be > 0 (inf allowed), got {self.rti_library_converge!r}")
        need(self.rti_cold_shooting in ("multiple", "single"),
             f"rti_cold_shooting must be 'multiple' or 'single', got {self.rti_cold_shooting!r}")
        need(isinstance(self.rti_rescue, int) and 0 <= self.rti_rescue <= 50,
             f"rti_rescue must be an integer in [0, 50], got {self.rti_rescue!r}")
        need(self.rti_qp in ("hpipm", "osqp", "riccati"),
             f"rti_qp must be 'riccati', 'hpipm' or 'osqp', got {self.rti_qp!r}")
        need(isinstance(self.set_capsules, int) and not isinstance(self.set_capsules, bool)
             and 0 <= self.set_capsules <= 8, f"set_capsules must be an integer in [0, 8], got {self.set_capsules!r}")
        need(self.set_capsules == 0 or (self.solver == "ipopt" and self.collision == "capsule"),
             "set predictions (set_capsules >= 1) need solver='ipopt' and collision='capsule' "
             f"(got solver={self.solver!r}, collision={self.collision!r})")
        DiscFootprint(VEHICLE_LENGTH, VEHICLE_WIDTH, self.discs)  # validates discs
        self.geometry.corridor_half_width(VEHICLE_WIDTH, self.corridor_margin)  # validates the margin

    def nlp_key(self) -> "ContingencyConfig":
        """This configuration with the solver fields at their defaults: what the tree NLP depends on."""
        return replace(self, **{f.name: f.default for f in fields(self) if f.name in _SOLVER_FIELDS})
