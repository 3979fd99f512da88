"""One closed-loop episode: planner vs simulated human in the highway-env world, belief learnt online.

Per model step (``model.dt`` s, 0.1 s for the ``highway`` preset), in this order:
1. at the start of each control period (the planner's ``config.dt`` when it is a multiple of the model
   step, else every model step) the planner gets the robot state, the observed human history and the
   current belief, and returns the controls to hold for the period (an exception or a non-finite
   control is caught, recorded in ``planner_failures`` and replaced by the brake fallback: steering 0,
   the strongest braking that does not reverse);
2. the driver picks the human's action from the true goal (it may read the belief: the adversary does);
3. the world advances (``n_substeps`` highway-env frames); collisions are highway-env's ``crashed`` flag;
4. the robot observes the human's new state and updates its belief with ``model.learner`` (the very
   learner object ``reach`` analyses) through :class:`contingency.belief.BeliefTracker`: exactly
   today's ``learner.update`` with the inferred action when a model action explains the move (every
   driver sampled from the model), else the likelihood of the observed motion (drivers that move
   freely: ``idm``, ``late-decider``, ``lane-drift``; they return a pose, not an action).

Where the guarantee holds: ``inside_ut_share`` is the share of observed steps whose (nearest) model
action lies in ``U^t = {u : P(u | x, g_true) >= threshold}``; for the TTL branch-time policies
(``max-ttl``, ``adaptive-ttl``) ``branch_time_used_s`` is the branch time of the first planner call
(t = 0: the worst-case TTL from the start) and ``guarantee_held`` says whether the belief reached
``confidence`` on the true goal no later than that (None: no finite TTL, or the episode ended before
it without confidence).

Execution (``EpisodeConfig.execution``):
- ``"receding"`` (default): the closed loop above; the planner replans every control period with the
  current belief, so a branch that turns out wrong is simply re-planned away (no commitment).
- ``"commit"``: the contingency-plan protocol the paper evaluates (its planner planned once and each plan
  was evaluated against the true human). The planner is called ONCE, at t = 0; the robot executes the
  plan's shared segment exactly (``k_b`` controls of the planner's period), then, at the branch instant
  ``t_b = k_b * period``, takes the branch of the most likely hypothesis under the belief learnt by then
  (``argmax b``, the first hypothesis on an exact tie) and executes that branch open loop to the plan's
  end. The episode ends there (``end_reason="plan-end"``) unless it ended earlier. The belief is still
  learnt every step (it decides the branch and is recorded). Recorded: ``chosen_branch``,
  ``belief_at_branch`` (b("straight") at ``t_b``) and ``branch_taken_s`` (``t_b``). A plan whose shared
  segment is the whole horizon (safeguard-all) never branches (``chosen_branch=None``). A planner that
  returns no plan at t = 0 (failure or a plan-less planner) brakes for the whole episode.

Once the human enters its true goal's region (``model.human.in_goal``), the analysed model has ended:
the human then keeps its lane (the zero turn rate) and the belief is no longer updated (past the
goal the Q-functions describe nothing). The episode ends at a collision, when the robot passes its
goal (``stop_at_goal``), or at ``duration_s`` (``end_reason``: "collision", "goal", "duration", or
"plan-end" in commit mode).
Frame: highway-env intersection frame (x right, y down); m, s, rad.
"""

from __future__ import annotations

import inspect
import math
import time
from dataclasses import asdict, dataclass, field
from typing import Any, Mapping

import numpy as np

from contingency.belief import BeliefTracker
from contingency.drivers import DriverContext, available_drivers, make_driver
from contingency.human_model import in_goal, load_human_model, start_pose
from contingency.world import IntersectionWorld, WorldConfig, model_step_fn

__all__ = ["EpisodeConfig", "EpisodeRecord", "run_episode", "get_oracle", "TIMING_FIELDS"]

GOALS = ("straight", "left")
GOALS_3WAY = ("straight", "left", "right")  # EpisodeConfig(goals=GOALS_3WAY): three-way intent (issue 14)
EXECUTIONS = ("receding", "commit")
TTL_PLANNERS = ("max-ttl", "adaptive-ttl")
"""Planners whose branch time is the worst-case TTL (``branch_time_used_s``, ``guarantee_held``)."""
TIMING_FIELDS = ("solve_ms_median", "solve_ms_p95", "solve_ms_max", "wall_ms_median", "elapsed_s")
"""Record fields that measure wall time (they differ between otherwise identical runs)."""


def _check_range(name: str, value: float, lo: float, hi: float, open_lo: bool = False) -> float:
    br = "(" if open_lo else "["
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ValueError(f"{name} must be a number in {br}{lo}, {hi}], got {value!r}")
    v = float(value)
    ok = np.isfinite(v) and (v > lo if open_lo else v >= lo) and v <= hi
    if not ok:
        raise ValueError(f"{name} must be in {br}{lo}, {hi}], got {value!r}")
    return v


def _is_int(value: Any) -> bool:
    """An integer that is not a bool (floats with an integer value are accepted, as before)."""
    if isinstance(value, (bool, np.bool_)):
        return False
    if isinstance(value, (int, np.integer)):
        return True
    return isinstance(value, (float, np.floating)) and math.isfinite(value) and float(value).is_integer()


@dataclass(frozen=True)
class EpisodeConfig:
    """One episode. Speeds in m/s, times in s; ``prior`` = b("straight") at t = 0 (open interval (0, 1)).

    ``goal``: the human's true goal. ``human_speed=None``: the model preset's speed.
    ``confidence``: belief level in the true goal whose first crossing is recorded; with ``threshold``
    (the legal set ``U^t = {u : P(u | x, g*) >= threshold}``) it also configures the TTL oracle.
    ``planner_options``: keyword arguments for ``make_planner`` (stored sorted, as pairs).
    ``n_substeps``: simulator frames per model step; None = chosen so that the planner's Euler frames
    are whole numbers of simulator frames (see ``_timing``).
    ``human_start``: (x, y, phi) of the human; None = the model's start (``model.config.start``).
    ``robot_start``: (x, y, heading) of the robot; None = ``WorldConfig``'s default (see
    :data:`contingency.world.DEFAULT_ROBOT_START`).
    ``execution``: "receding" (replan every control period, the default) or "commit" (plan once at
    t = 0, execute the shared segment, take the argmax-belief branch at the branch time, open loop);
    see the module docstring.
    ``scene``: "highway" (default, this module) or "paper" (the reference's Table I scene and protocol,
    :mod:`contingency.paper_episode`; speeds are the cars' initial speeds there).
    """

    planner: str = "max-ttl"
    goal: str = "straight"
    prior: float = 0.5
    driver: str = "noisily-rational"
    seed: int = 0
    robot_speed: float = 6.0
    human_speed: float | None = None
    duration_s: float = 8.0
    confidence: float = 0.9
    threshold: float = 0.27
    n_substeps: int | None = None
    background_cars: int = 0
    stop_at_goal: bool = True
    human_start: tuple | None = None
    robot_start: tuple | None = None
    planner_options: tuple = ()
    execution: str = "receding"
    scene: str = "highway"
    goals: tuple = GOALS  # the hypotheses: GOALS, or GOALS_3WAY (reach preset "highway-3way")
    belief0: tuple | None = None  # initial belief over ``goals``; None: (prior, 1 - prior), or for three
    #                               goals b(straight) = prior and the rest split equally

    def __post_init__(self) -> None:
        from contingency.scenes import SCENES

        if self.scene not in SCENES:
            raise ValueError(f"scene must be one of {SCENES}, got {self.scene!r}")
        if self.execution not in EXECUTIONS:
            raise ValueError(f"execution must be one of {EXECUTIONS}, got {self.execution!r}")
        if not isinstance(self.planner, str) or not self.planner:
            raise ValueError(f"planner must be a non-empty name, got {self.planner!r}")
        goals = (self.goals,) if isinstance(self.goals, str) else tuple(str(g) for g in self.goals)
        if goals not in (GOALS, GOALS_3WAY):
            raise ValueError(f"goals must be {list(GOALS)} or {list(GOALS_3WAY)}, got {list(goals)!r}")
        object.__setattr__(self, "goals", goals)
        if self.goal not in goals:
            raise ValueError(f"goal must be one of {goals}, got {self.goal!r}")
        if self.belief0 is not None:
            b0 = np.asarray(self.belief0, dtype=float).ravel()
            if b0.shape != (len(goals),) or not np.all(np.isfinite(b0) & (b0 > 0) & (b0 < 1)) \
                    or abs(b0.sum() - 1.0) > 1e-6:
                raise ValueError(f"belief0 must be {len(goals)} probabilities in (0, 1) summing to 1, "
                                 f"got {self.belief0!r}")
            object.__setattr__(self, "belief0", tuple(float(v) for v in b0 / b0.sum()))
            object.__setattr__(self, "prior", float(b0[0] / b0.sum()))
        if (isinstance(self.prior, (bool, np.bool_)) or not isinstance(self.prior, (int, float, np.number))
                or not 0.0 < float(self.prior) < 1.0):
            raise ValueError(f"prior must lie in the open interval (0, 1), got {self.prior!r}")
        object.__setattr__(self, "prior", float(self.prior))
        if self.driver not in available_drivers():
            raise ValueError(f"unknown driver {self.driver!r}; valid drivers: {', '.join(available_drivers())}")
        if not _is_int(self.seed) or not 0 <= self.seed < 2**63:
            raise ValueError(f"seed must be an integer in [0, 2**63), got {self.seed!r}")
        object.__setattr__(self, "seed", int(self.seed))
        object.__setattr__(self, "robot_speed", _check_range("robot_speed", self.robot_speed, 0.0, 20.0))
        if self.human_speed is not None:
            object.__setattr__(self, "human_speed", _check_range("human_speed", self.human_speed, 0.0, 20.0, True))
        object.__setattr__(self, "duration_s", _check_range("duration_s", self.duration_s, 0.0, 120.0, True))
        object.__setattr__(self, "confidence", _check_range("confidence", self.confidence, 0.5, 1.0, True))
        if not self.confidence < 1.0:
            raise ValueError(f"confidence must be in (0.5, 1), got {self.confidence!r}")
        object.__setattr__(self, "threshold", _check_range("threshold", self.threshold, 0.0, 1.0))
        if self.n_substeps is not None and (not _is_int(self.n_substeps) or not 1 <= self.n_substeps <= 100):
            raise ValueError(f"n_substeps must be None (auto) or an integer in [1, 100], got {self.n_substeps!r}")
        if not _is_int(self.background_cars) or not 0 <= self.background_cars <= 20:
            raise ValueError(f"background_cars must be an integer in [0, 20], got {self.background_cars!r}")
        if not isinstance(self.stop_at_goal, (bool, np.bool_)):
            raise ValueError(f"stop_at_goal must be true or false, got {self.stop_at_goal!r}")
        object.__setattr__(self, "stop_at_goal", bool(self.stop_at_goal))
        for name in ("human_start", "robot_start"):
            pose = getattr(self, name)
            if pose is not None:
                try:
                    arr = np.asarray(pose, dtype=float)
                except (TypeError, ValueError):
                    arr = np.full(0, np.nan)
                if arr.shape != (3,) or not np.all(np.isfinite(arr)):
                    raise ValueError(f"{name} must be None or a finite (x m, y m, heading rad), got {pose!r}")
                object.__setattr__(self, name, tuple(float(v) for v in arr))
        opts = self.planner_options
        if isinstance(opts, Mapping):
            opts = tuple(sorted(opts.items()))
        try:
            opts = tuple((str(k), v) for k, v in opts)
        except (TypeError, ValueError):
            raise ValueError("planner_options must be a mapping or (name, value) pairs") from None
        object.__setattr__(self, "planner_options", opts)

    def to_dict(self) -> dict:
        """JSON-able dict of the configuration (``planner_options`` as a dict)."""
        d = asdict(self)
        d["planner_options"] = dict(self.planner_options)
        if self.goals == GOALS and self.belief0 is None:  # two-goal records stay as they were
            d.pop("goals")
            d.pop("belief0")
        return d

    def initial_belief(self) -> np.ndarray:
        """The belief over ``goals`` at t = 0 (see ``belief0``)."""
        if self.belief0 is not None:
            return np.array(self.belief0)
        if len(self.goals) == 2:
            return np.array([self.prior, 1.0 - self.prior])
        rest = (1.0 - self.prior) / (len(self.goals) - 1)
        return np.array([self.prior] + [rest] * (len(self.goals) - 1))


def _json_time(t: float | None) -> float | None:
    return None if t is None or not math.isfinite(t) else float(t)


@dataclass
class EpisodeRecord:
    """What one episode measured. Distances in m (signed: negative = footprints overlap), times in s.

    ``branch_times_s`` holds the planner's branch time at every step (``None`` = infinite: never
    branch); ``branch_time_s`` is the one used at the first step. ``belief`` is b("straight") at
    ``times_s``. Trajectories are ``robot_states`` (x, y, heading, speed) and ``human_states``
    (x, y, phi) at ``times_s``; ``human_actions``, ``observed_actions`` and ``applied_controls``
    (the robot's (acceleration m/s^2, steering rad) as the simulator applied them) per step.
    Commit execution: ``chosen_branch`` (hypothesis name, None if the plan never branched),
    ``belief_at_branch`` (b("straight") when the branch was taken) and ``branch_taken_s``.
    ``end_reason``: "collision", "goal", "duration" or "plan-end". ``fallback_events``: one
    {time_s, fallback, status} per planner call that returned its own fallback (the solver status says why).
    ``human_actions`` is -1 at every step of a driver that moves freely (no model action).
    Where the guarantee holds (:class:`contingency.belief.BeliefTracker`): ``inside_ut_share``,
    ``guarantee_held``, ``branch_time_used_s`` (module docstring); ``observed_exact_share`` (share of
    steps a model action explains exactly), ``observation_residual_max_m`` / ``_mean_m`` /
    ``observation_residual_heading_max_rad`` (distance from the observation to the nearest model
    successor at the model's speed) and ``observed_action_likelihoods`` (``P(u_obs | x, g_true)`` per
    observed step, kept with ``traces=False``).
    """

    config: dict
    collision: bool
    collision_time_s: float | None
    min_distance_m: float
    goal_distance_m: float
    reached_goal: bool
    time_to_goal_s: float | None
    confidence_reached_s: float | None
    branch_time_s: float | None
    branch_times_s: list
    solve_ms_median: float | None
    solve_ms_p95: float | None
    solve_ms_max: float | None
    wall_ms_median: float | None
    solver_successes: int
    fallbacks: int
    fallback_kinds: dict
    fallback_events: list
    planner_failures: list
    driver_fallback_steps: int
    human_goal_reached_s: float | None
    steps: int
    duration_s: float
    sim_dt_s: float
    control_period_s: float
    plan_exact_execution: bool
    times_s: list
    belief: list
    human_actions: list
    observed_actions: list
    robot_states: list
    human_states: list
    elapsed_s: float
    execution: str = "receding"
    end_reason: str = "duration"
    chosen_branch: str | None = None
    belief_at_branch: float | None = None
    branch_taken_s: float | None = None
    applied_controls: list = field(default_factory=list)
    # humans the analysis did not assume (contingency.belief; see the module docstring)
    inside_ut_share: float | None = None
    guarantee_held: bool | None = None
    branch_time_used_s: float | None = None
    observed_exact_share: float | None = None
    observation_residual_max_m: float | None = None
    observation_residual_mean_m: float | None = None
    observation_residual_heading_max_rad: float | None = None
    observed_action_likelihoods: list = field(default_factory=list)
    frames: list = field(default_factory=list, repr=False)

    def to_dict(self, traces: bool = True) -> dict:
        """JSON-able dict (no NaN/inf: an infinite or missing time is ``None``); ``traces=False`` drops
        the per-step lists except the belief."""
        d = {k: v for k, v in self.__dict__.items() if k != "frames"}
        if not traces:
            for k in ("robot_states", "human_states", "human_actions", "observed_actions", "branch_times_s",
                      "applied_controls"):
                d.pop(k)
        return d


# ---- the TTL oracle (built once per model and settings, per process) -------------------------------------
_ORACLES: dict = {}


def get_oracle(model, **kw: Any):
    """``reach``'s TTL oracle for ``model`` (cached per process by model identity and keyword arguments)."""
    key = (id(model), tuple(sorted(kw.items())))
    if key not in _ORACLES:
        from reach.scenarios.intersection import ttl_oracle

        _ORACLES[key] = (model, ttl_oracle(model, **kw))
    return _ORACLES[key][1]


def _build_planner(cfg: EpisodeConfig, model, oracle_factory):
    """``make_planner(cfg.planner, **options)``, adding ``oracle``/``model`` if the factory takes them."""
    from contingency.planners.registry import _REGISTRY, available_planners, make_planner

    if cfg.planner not in available_planners():
        raise ValueError(f"unknown planner {cfg.planner!r}; valid planners: {', '.join(available_planners())}")
    kw = dict(cfg.planner_options)
    try:
        params = inspect.signature(_REGISTRY[cfg.planner]).parameters
    except (TypeError, ValueError):
        params = {}
    takes_kwargs = any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values())
    if len(cfg.goals) != 2 and "config" in params:  # three-way: the tree gets one branch per goal
        c = kw.get("config") or {}
        if isinstance(c, dict) and "hypotheses" not in c:
            kw["config"] = {**c, "hypotheses": list(cfg.goals)}
    if "oracle" in params and "oracle" not in kw:
        kw["oracle"] = oracle_factory()
    if "model" in params and "model" not in kw and not takes_kwargs:
        kw["model"] = model
    return make_planner(cfg.planner, **kw)


def _brake(state: np.ndarray, dt: float, a_min: float) -> tuple[float, float]:
    """Steering 0 and the strongest deceleration (>= a_min) that stops without reversing within dt."""
    return max(a_min, -max(state[3], 0.0) / dt), 0.0


BELIEF_EPS = 1e-9


def _planner_belief(b: np.ndarray) -> np.ndarray:
    """The belief handed to planners: clipped to [BELIEF_EPS, 1 - BELIEF_EPS] and renormalised.

    Bayes updates with a zero-probability action saturate a float belief at exactly 0/1; the TTL
    oracle (log-odds coordinates) rejects that, and 1e-9 changes no planner's weighting.
    """
    from reach.learners import clip_belief

    return clip_belief(b, BELIEF_EPS)


def _timing(planner, model_dt: float, n_substeps: int | None) -> tuple[int, int, bool]:
    """Control period (in model steps), simulator frames per model step, and whether the planner's own
    Euler frames coincide with the simulator's (then its plans execute exactly as predicted).

    The planner's period and frames come from ``planner.config.dt`` / ``.substeps`` when it has them.
    ``n_substeps=None`` picks the fewest frames per model step that also divide the planner's frame.
    """
    cfg = getattr(planner, "config", None)
    p_dt = getattr(cfg, "dt", None)
    p_sub = getattr(cfg, "substeps", None)
    period = 1
    if p_dt is not None:
        r = float(p_dt) / model_dt
        if abs(r - round(r)) < 1e-9 and round(r) >= 1:
            period = int(round(r))
    if n_substeps is not None:
        n = int(n_substeps)
    elif p_dt is None or p_sub is None:
        n = 2
    else:
        frame = float(p_dt) / int(p_sub)
        n = next((m for m in range(1, 21) if abs((f := frame / (model_dt / m)) - round(f)) < 1e-9), 2)
    exact = False
    if p_dt is not None and p_sub is not None:
        exact = abs(float(p_dt) / int(p_sub) - model_dt / n) < 1e-12 and abs(period * model_dt - float(p_dt)) < 1e-9
    return period, n, exact


def _commit_tree(plan, control_dt: float, names: tuple) -> tuple[np.ndarray, dict]:
    """The controls of a contingency ``plan`` for commit execution: shared (k_b, 2) and one (n, 2) array
    per hypothesis (all branches equally long). Raises ValueError when there is no plan, a hypothesis
    has no branch, or the plan's controls are not ``control_dt`` apart (they could not be executed as
    planned)."""
    if plan is None:
        raise ValueError("commit execution needs a contingency plan; the planner returned plan=None")
    missing = [h for h in names if h not in plan.branches]
    if missing:
        raise ValueError(f"commit execution: the plan has no branch for hypotheses {missing}")
    shared = np.asarray(plan.shared.controls, dtype=float).reshape(-1, 2)
    branches = {h: np.asarray(plan.branches[h].controls, dtype=float).reshape(-1, 2) for h in names}
    if len({len(v) for v in branches.values()}) != 1:
        raise ValueError("commit execution: the plan's branches have different lengths")
    times = [np.asarray(plan.shared.times_s, float)] + [np.asarray(plan.branches[h].times_s, float)
                                                         for h in names]
    for t in times:
        if len(t) > 1 and np.max(np.abs(np.diff(t) - control_dt)) > 1e-9:
            raise ValueError(f"commit execution: the plan's controls are {np.diff(t)[0]:.4g} s apart, not the "
                             f"control period {control_dt:.4g} s (a whole number of model steps)")
    if not (np.all(np.isfinite(shared)) and all(np.all(np.isfinite(v)) for v in branches.values())):
        raise ValueError("commit execution: the plan has non-finite controls")
    return shared, branches


def _branch_len(tree: tuple) -> int:
    return len(next(iter(tree[1].values()))) if tree[1] else 0


def _percentile(xs: list, q: float) -> float | None:
    return float(np.percentile(xs, q)) if xs else None


def run_episode(cfg: EpisodeConfig, video: str | None = None, *, model=None, oracle=None) -> EpisodeRecord:
    """Run one closed-loop episode and return its record; ``video`` = path of a GIF to write.

    ``model``/``oracle`` override the ``reach`` human model (default ``build_model("highway")`` at
    ``cfg.human_speed``) and the TTL oracle (default ``ttl_oracle(model)``, built only if needed).
    """
    from contingency.planners.base import PlannerInput

    if not isinstance(cfg, EpisodeConfig):
        raise ValueError(f"cfg must be an EpisodeConfig, got {type(cfg).__name__}")
    if cfg.scene == "paper":
        from contingency.paper_episode import run_paper_episode

        return run_paper_episode(cfg)
    t_start = time.perf_counter()
    if model is None:
        model = load_human_model(cfg.human_speed) if len(cfg.goals) == 2 else \
            load_human_model(cfg.human_speed, preset="highway-3way")
    if tuple(model.goal_names) != cfg.goals and len(cfg.goals) != 2:
        raise ValueError(f"goals {list(cfg.goals)} do not match the model's goals {list(model.goal_names)}")
    dt = float(model.dt)
    goal_index = tuple(model.goal_names).index(cfg.goal)
    oracle_box: list = [oracle]

    def oracle_factory():
        if oracle_box[0] is None:
            oracle_box[0] = get_oracle(model, threshold=cfg.threshold, confidence=cfg.confidence)
        return oracle_box[0]

    planner = _build_planner(cfg, model, oracle_factory)
    planner.reset()
    period, n_sub, exact = _timing(planner, dt, cfg.n_substeps)
    human_start = cfg.human_start or start_pose(model)
    wkw = {} if human_start is None else {"human_start": tuple(np.asarray(human_start, float))}
    if cfg.robot_start is not None:
        wkw["robot_start"] = cfg.robot_start
    wcfg = WorldConfig(robot_speed=cfg.robot_speed, model_dt=dt, n_substeps=n_sub,
                       background_cars=cfg.background_cars, **wkw)
    world = IntersectionWorld(wcfg, model_step_fn(model), float(model.speed))
    world.reset(cfg.seed)
    driver = make_driver(cfg.driver, DriverContext(model, cfg.goal, cfg.seed, oracle_factory))

    b0 = cfg.initial_belief()
    tracker = BeliefTracker(model, b0, goal_index, cfg.threshold)
    free = bool(getattr(driver, "moves_freely", False))
    x_h = world.human_state
    history = [x_h]
    times, beliefs = [0.0], [float(cfg.prior)]
    robot_states, human_states = [world.robot_state.tolist()], [x_h.tolist()]
    human_actions, seen_actions, branch_times = [], [], []
    solve_ms, wall_ms, failures, frames = [], [], [], []
    fallback_kinds: dict[str, int] = {}
    fallback_events: list[dict] = []
    successes = 0
    min_dist = world.distance()
    collision, collision_t, time_to_goal = False, None, None
    conf_t = 0.0 if b0[goal_index] >= cfg.confidence else None
    n_steps = int(round(cfg.duration_s / dt))
    a_min = wcfg.acceleration_range[0]

    a_cmd, d_cmd, braking = 0.0, 0.0, False
    human_goal_t = None
    keep_lane = int(np.argmin(np.abs(np.asarray(model.turn_rates, dtype=float))))
    commit = cfg.execution == "commit"
    names = tuple(model.goal_names)
    tree = None  # commit: (shared controls (k_b, 2), {hypothesis: branch controls (n, 2)})
    chosen, b_branch, t_branch = None, None, None
    end_reason = "duration"
    applied = []

    for k in range(n_steps):
        b = tracker.belief
        rs = world.robot_state
        plan = None
        j = k // period  # index of the control period (commit: of the plan's control)
        if commit and tree is not None and j >= len(tree[0]) + _branch_len(tree):
            end_reason = "plan-end"
            break
        if k % period == 0 and (not commit or k == 0):
            braking, recorded = False, False
            try:
                inp = PlannerInput(time_s=world.time_s, robot_state=np.concatenate([rs[:3], [max(rs[3], 0.0)]]),
                                   human_history=np.array(history), belief=_planner_belief(b))
                out = planner.plan(inp)
                a_cmd, d_cmd = float(out.acceleration), float(out.steering)
                if not (math.isfinite(a_cmd) and math.isfinite(d_cmd)):
                    raise ValueError(f"planner returned a non-finite control ({a_cmd}, {d_cmd})")
                diag = out.diagnostics
                plan = out.plan
                solve_ms.append(float(diag.solve_ms))
                wall_ms.append(float(diag.wall_ms))
                successes += bool(diag.success)
                branch_times.append(_json_time(diag.branch_time_s))
                recorded = True
                if diag.fallback:
                    fallback_kinds[diag.fallback] = fallback_kinds.get(diag.fallback, 0) + 1
                    fallback_events.append({"time_s": world.time_s, "fallback": str(diag.fallback),
                                            "status": str(diag.status)})
                if commit:
                    if plan is None and diag.fallback:  # the planner's own fallback: no tree to commit to
                        braking = True
                    else:
                        tree = _commit_tree(plan, period * dt, names)
            except Exception as exc:  # noqa: BLE001 - any planner failure: record it, brake, go on
                failures.append({"time_s": world.time_s, "error": f"{type(exc).__name__}: {exc}"})
                fallback_kinds["brake"] = fallback_kinds.get("brake", 0) + 1
                if not recorded:
                    branch_times.append(None)
                braking = True
        if commit and tree is not None and not braking:
            shared_u, branches_u = tree
            kb = len(shared_u)
            if j < kb:
                a_cmd, d_cmd = (float(v) for v in shared_u[j])
            else:
                if chosen is None:  # the branch instant: argmax belief (first hypothesis on a tie)
                    chosen, b_branch, t_branch = names[int(np.argmax(b))], float(b[0]), world.time_s
                a_cmd, d_cmd = (float(v) for v in branches_u[chosen][j - kb])
        a, d = _brake(rs, dt, a_min) if braking else (a_cmd, d_cmd)
        a = max(a, -max(rs[3], 0.0) / dt)  # never reverse: the planners' model keeps speed >= 0
        if video is not None:
            frames.append({"time_s": world.time_s, "robot": rs.copy(), "human": x_h.copy(),
                           "plan": plan if plan is not None else (frames[-1]["plan"] if frames else None),
                           "belief": b.copy()})

        if free:  # a pose one step ahead (it keeps following its lane past its goal)
            u = driver.next_state(x_h, b, k, rs)
        else:
            u = driver.act(x_h, b, k) if human_goal_t is None else keep_lane
        step = world.advance(a, d, u)
        if human_goal_t is None:
            u_seen = tracker.observe(x_h, step.human_state).action
        else:
            u_seen = tracker.nearest_action(x_h, step.human_state)
        x_h = step.human_state
        history.append(x_h)
        b_new = tracker.belief

        times.append(step.time_s)
        beliefs.append(float(b_new[0]))
        robot_states.append(step.robot_state.tolist())
        human_states.append(x_h.tolist())
        human_actions.append(-1 if free else int(u))
        seen_actions.append(int(u_seen))
        min_dist = min(min_dist, step.min_distance_m)
        if conf_t is None and b_new[goal_index] >= cfg.confidence:
            conf_t = step.time_s
        if human_goal_t is None and in_goal(model, x_h, goal_index):
            human_goal_t = step.time_s
        applied.append([float(v) for v in step.applied_action])
        if step.crashed:
            collision, collision_t, end_reason = True, step.time_s, "collision"
            break
        if time_to_goal is None and world.reached_goal():
            time_to_goal = step.time_s
            if cfg.stop_at_goal:
                end_reason = "goal"
                break

    if video is not None:
        from contingency.animation import write_gif

        frames.append({"time_s": world.time_s, "robot": world.robot_state, "human": x_h.copy(), "plan": None,
                       "belief": tracker.belief})
        write_gif(video, frames, world, beliefs=(times, beliefs), goal=cfg.goal)

    obs = tracker.summary()
    bt_used = None
    if cfg.planner in TTL_PLANNERS and branch_times:
        bt_used = branch_times[0]
    held = None
    if bt_used is not None:
        if conf_t is not None and conf_t <= bt_used + 1e-9:
            held = True
        elif world.time_s >= bt_used - 1e-9:
            held = False
    return EpisodeRecord(
        config=cfg.to_dict(),
        collision=collision,
        collision_time_s=collision_t,
        min_distance_m=float(min_dist),
        goal_distance_m=world.goal_distance(),
        reached_goal=time_to_goal is not None,
        time_to_goal_s=time_to_goal,
        confidence_reached_s=conf_t,
        branch_time_s=branch_times[0] if branch_times else None,
        branch_times_s=branch_times,
        solve_ms_median=_percentile(solve_ms, 50),
        solve_ms_p95=_percentile(solve_ms, 95),
        solve_ms_max=max(solve_ms) if solve_ms else None,
        wall_ms_median=_percentile(wall_ms, 50),
        solver_successes=successes,
        fallbacks=sum(fallback_kinds.values()),
        fallback_kinds=fallback_kinds,
        fallback_events=fallback_events,
        planner_failures=failures,
        driver_fallback_steps=int(getattr(driver, "fallback_steps", 0)),
        human_goal_reached_s=human_goal_t,
        steps=len(human_actions),
        duration_s=world.time_s,
        sim_dt_s=wcfg.sim_dt,
        control_period_s=period * dt,
        plan_exact_execution=exact,
        times_s=times,
        belief=beliefs,
        human_actions=human_actions,
        observed_actions=seen_actions,
        robot_states=robot_states,
        human_states=human_states,
        elapsed_s=time.perf_counter() - t_start,
        execution=cfg.execution,
        end_reason=end_reason,
        chosen_branch=chosen,
        belief_at_branch=b_branch,
        branch_taken_s=t_branch,
        applied_controls=applied,
        inside_ut_share=obs["inside_ut_share"],
        guarantee_held=held,
        branch_time_used_s=bt_used,
        observed_exact_share=obs["observed_exact_share"],
        observation_residual_max_m=obs["observation_residual_max_m"],
        observation_residual_mean_m=obs["observation_residual_mean_m"],
        observation_residual_heading_max_rad=obs["observation_residual_heading_max_rad"],
        observed_action_likelihoods=obs["observed_action_likelihoods"],
        frames=frames,
    )
