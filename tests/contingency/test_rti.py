"""Real-time iterations (ContingencyConfig.solver = "rti"): every accepted plan meets the full nonlinear
constraints (checked here independently of CasADi: numpy rollout, numpy clearances, numpy road offsets),
its cost is within a small gap of Ipopt's optimum of the very same problem, the Ipopt fallback triggers
when the iterations cannot meet the constraints, and the plans are deterministic."""
from __future__ import annotations

import math

import numpy as np
import pytest

from contingency.human.prediction import RouteFollowingPredictor
from contingency.planners.base import PlannerInput
from contingency.planners.contingency import ContingencyConfig, ContingencyPlanner
from contingency.road.bicycle import bicycle_step, rollout
from contingency.road.footprints import VEHICLE_WIDTH, collision_clearance
from contingency.road.geometry import HYPOTHESES_3WAY, IntersectionGeometry


def _closed_loop(planner: ContingencyPlanner, steps: int, goal: str, hyps: tuple[str, ...],
                 pred: RouteFollowingPredictor, ry: float = 30.0, rv: float = 7.0, hy: float = -25.0):
    """planner_bench's loop (robot by the bicycle, human on its true route, Bayes belief); yields
    (input, output, planner) after every plan."""
    cfg = planner.config
    x = np.array([2.0, ry, -math.pi / 2, rv])
    h = np.array([-2.0, hy, math.pi / 2])
    b = np.full(len(hyps), 1.0 / len(hyps))
    hist = [h]
    for k in range(steps):
        inp = PlannerInput(k * cfg.dt, x, np.array(hist[-10:]), b)
        out = planner.plan(inp)
        yield inp, out
        x = np.array(bicycle_step(x, [out.acceleration, out.steering], cfg.dt, cfg.substeps))
        x[3] = max(x[3], 0.0)
        one = pred.predict(h, 1, cfg.dt)
        h = pred.predict(h, 1, cfg.dt)[goal][1]
        like = np.array([math.exp(-0.5 * (((one[g][1, 2] - h[2] + math.pi) % (2 * math.pi) - math.pi) / 0.05) ** 2)
                         for g in hyps])
        b = np.clip(b * like / max(float(np.sum(b * like)), 1e-300), 1e-9, 1.0)
        b = b / b.sum()
        hist.append(h)


def _record(cfg: ContingencyConfig, steps: int, goal: str, pred: RouteFollowingPredictor):
    pl = ContingencyPlanner(predictor=pred, config=cfg)
    rec = []
    for inp, out in _closed_loop(pl, steps, goal, cfg.hypotheses, pred):
        rec.append((inp, out, dict(pl.last_tree), pl._last, out.diagnostics.status))
    return pl, rec


@pytest.fixture(scope="module")
def two_way():
    cfg = ContingencyConfig(solver="rti")
    return cfg, _record(cfg, 16, "left", RouteFollowingPredictor(6.0))


@pytest.fixture(scope="module")
def three_way():
    hyps = tuple(HYPOTHESES_3WAY)
    cfg = ContingencyConfig(solver="rti", hypotheses=hyps)
    pred = RouteFollowingPredictor(6.0, hypotheses=hyps, routes=IntersectionGeometry().human_routes_3way())
    return cfg, _record(cfg, 8, "right", pred)


def _check_full_constraints(cfg: ContingencyConfig, inp: PlannerInput, out, tree: dict, dyn_tol: float) -> None:
    """The plan against the nonlinear constraints, evaluated with numpy only (dynamics within ``dyn_tol`` m)."""
    x0 = np.array(inp.robot_state, float)
    x0[3] = max(x0[3], 0.0)
    kb = out.diagnostics.k_b
    route = cfg.geometry.robot_route()
    hw = cfg.geometry.corridor_half_width(VEHICLE_WIDTH, cfg.corridor_margin)
    t = cfg.dt * np.arange(1, cfg.horizon_steps + 1)
    shared = None
    for h, (X, U) in tree.items():
        assert np.max(np.abs(rollout(x0, U, cfg.dt, cfg.substeps) - X)) <= dyn_tol  # executes as planned
        btol = 1e-9 if dyn_tol <= 1e-9 else 1e-7  # Ipopt relaxes bounds by 1e-8 (bound_relax_factor)
        assert np.all(U[:, 0] >= cfg.a_min - btol) and np.all(U[:, 0] <= cfg.a_max + btol)
        assert np.all(np.abs(U[:, 1]) <= cfg.steer_max + btol)
        assert np.all(X[1:, 3] >= -btol) and np.all(X[1:, 3] <= cfg.v_max + btol)
        _, e = route.frenet(X[1:, 0], X[1:, 1])
        assert np.all(np.abs(e) <= hw + 1e-3)
        clear = collision_clearance(X[1:], out.plan.predictions[h][1:], cfg.collision, cfg.discs, cfg.margin)
        assert np.all(clear >= cfg.margin_rate * t - 1e-3), (h, float(np.min(clear - cfg.margin_rate * t)))
        if shared is None:
            shared = X[: kb + 1]
        else:  # non-anticipativity: every branch starts with the same shared segment (RTI: bit-identical)
            assert np.max(np.abs(X[: kb + 1] - shared)) <= (0.0 if dyn_tol <= 1e-9 else 1e-6)
    for h, P in out.plan.predictions.items():  # the shared segment clears every hypothesis
        if h in tree and kb >= 1:
            clear = collision_clearance(shared[1:], P[1: kb + 1], cfg.collision, cfg.discs, cfg.margin)
            assert np.all(clear >= cfg.margin_rate * t[:kb] - 1e-3)


@pytest.mark.parametrize("case", ["two_way", "three_way"])
def test_rti_plans_meet_the_full_constraints(case, request):
    cfg, (pl, rec) = request.getfixturevalue(case)
    rti_plans = 0
    for inp, out, tree, last, status in rec:
        assert out.diagnostics.success, status
        # RTI states are the rollout itself; Ipopt's meet the dynamics within its tolerance
        _check_full_constraints(cfg, inp, out, tree, 1e-9 if status == "rti" else 1e-6)
        rti_plans += status == "rti"
    assert rec[0][4] == "Solve_Succeeded"  # the cold first plan is Ipopt's (rti_cold="ipopt")
    assert rti_plans >= len(rec) - 2  # at most one warm replan needed the Ipopt fallback
    assert pl.rti_solves == len(rec) - 1 and pl.rti_fallbacks == pl.rti_solves - rti_plans
    assert sum(len(r[2]) == len(cfg.hypotheses) for r in rec) >= 3  # full trees were planned


@pytest.mark.parametrize("case", ["two_way", "three_way"])
def test_rti_cost_is_close_to_ipopts_optimum(case, request):
    cfg, (pl, rec) = request.getfixturevalue(case)
    gaps = []
    for inp, out, tree, last, status in rec:
        if status != "rti":
            continue
        nlp = pl._nlp_for(last.hyps)
        f_rti = float(nlp.f_fun(last.x, last.p))
        res = nlp.cold(x0=last.x, p=last.p, lbg=nlp.lbg, ubg=nlp.ubg)
        assert nlp.cold.stats()["success"]
        f_opt = float(nlp.f_fun(res["x"], last.p))
        gaps.append((f_rti - f_opt) / max(abs(f_opt), 1.0))
    gaps = np.array(gaps)
    assert len(gaps) >= 5
    # one SQP step per replan is not converged: a few per cent in the first replans of a tree, then < 1 %
    assert np.median(gaps) <= 2e-2 and np.max(gaps) <= 0.1, gaps
    assert np.min(gaps) >= -1e-4  # Ipopt, started at the RTI plan, never ends worse than it


def _surprise(cfg: ContingencyConfig):
    """A planner's first plan, then the replan that follows with a human 11 m closer than predicted: one
    SQP step from the shifted plan (which now overlaps its prediction) cannot restore every clearance (2 m
    closer still, the problem would be infeasible for Ipopt too). Returns (planner, input, output)."""
    pl = ContingencyPlanner(predictor=RouteFollowingPredictor(6.0), config=cfg)
    x = np.array([2.0, 20.0, -math.pi / 2, 7.0])
    b = np.array([0.5, 0.5])
    first = pl.plan(PlannerInput(0.0, x, np.array([[-2.0, -30.0, math.pi / 2]]), b))
    assert first.diagnostics.success and pl.rti_fallbacks == 0 and pl.rti_rescues == 0
    x1 = np.array(bicycle_step(x, [first.acceleration, first.steering], cfg.dt, cfg.substeps))
    inp = PlannerInput(cfg.dt, x1, np.array([[-2.0, -18.0, math.pi / 2]]), b)
    return pl, inp, pl.plan(inp)


def test_rti_falls_back_to_ipopt_when_the_iterations_cannot_meet_the_constraints():
    """Without the rescue, the replan the SQP step cannot bring within the constraints is Ipopt's, from
    the same guess (a feasible problem: Ipopt succeeds)."""
    pl, _, out = _surprise(ContingencyConfig(solver="rti", rti_iterations=1, rti_rescue=0))
    assert pl.rti_fallbacks == 1 and pl.rti_rescues == 0
    assert out.diagnostics.status.startswith("rti-violation") and "ipopt: Solve_Succeeded" in out.diagnostics.status
    assert out.diagnostics.success and pl.last_constraint_violation() <= 1e-6  # Ipopt's acceptance


def test_rti_rescue_plans_the_replan_ipopt_would_have():
    """With the rescue (the default), the same replan comes from the merit-steered SQP instead of Ipopt:
    counted, no fallback, every nonlinear constraint met (numpy check), cost within 1 % of Ipopt's optimum."""
    cfg = ContingencyConfig(solver="rti", rti_iterations=1)
    pl, inp, out = _surprise(cfg)
    assert pl.rti_rescues == 1 and pl.rti_fallbacks == 0
    assert out.diagnostics.success and out.diagnostics.status == "rti"
    _check_full_constraints(cfg, inp, out, dict(pl.last_tree), 1e-9)
    last = pl._last
    nlp = pl._nlp_for(last.hyps)
    res = nlp.cold(x0=last.x, p=last.p, lbg=nlp.lbg, ubg=nlp.ubg)
    f_opt, f = float(nlp.f_fun(res["x"], last.p)), float(nlp.f_fun(last.x, last.p))
    assert (f - f_opt) / max(abs(f_opt), 1.0) <= 0.01


def test_rti_is_deterministic():
    outs = []
    for _ in range(2):
        pl = ContingencyPlanner(predictor=RouteFollowingPredictor(6.0), config=ContingencyConfig(solver="rti"))
        run = list(_closed_loop(pl, 6, "straight", ("straight", "left"), RouteFollowingPredictor(6.0)))
        outs.append([(o.acceleration, o.steering, o.diagnostics.status, o.diagnostics.iterations) for _, o in run])
    assert outs[0] == outs[1]


@pytest.mark.parametrize("field,value", [("solver", "sqp"), ("rti_iterations", 0), ("rti_tol", 1.0),
                                         ("rti_qp", "gurobi"), ("rti_cold_iterations", 2.5), ("rti_cold", "warm"),
                                         ("rti_cold_shooting", "double"), ("rti_cold_converge", 0.0),
                                         ("rti_merit", float("nan")), ("rti_damping", -1.0), ("rti_rescue", -1),
                                         ("rti_rescue", 2.5)])
def test_rti_settings_are_validated(field, value):
    with pytest.raises(ValueError, match=field):
        ContingencyConfig(**{field: value})


COLD_STARTS = [(ry, rv, hy) for ry in (20.0, 40.0) for rv in (3.0, 9.0) for hy in (-15.0, -35.0)]


@pytest.mark.parametrize("shooting", ["multiple", "single"])
def test_sqp_cold_plans_meet_the_full_constraints(shooting):
    """rti_cold="sqp": the first plan of a closed loop comes from the damped SQP (no Ipopt), meets every
    nonlinear constraint (numpy check), and the warm replans that follow bring its cost to Ipopt's."""
    cfg = ContingencyConfig(solver="rti", rti_cold="sqp", rti_cold_shooting=shooting)
    pred = RouteFollowingPredictor(6.0)
    sqp_plans, cold_gaps = 0, []
    for ry, rv, hy in COLD_STARTS:
        pl = ContingencyPlanner(predictor=pred, config=cfg)
        run = _closed_loop(pl, 6, "left", cfg.hypotheses, pred, ry=ry, rv=rv, hy=hy)
        inp, out = next(run)
        assert out.diagnostics.success
        sqp_plans += out.diagnostics.status == "rti"
        _check_full_constraints(cfg, inp, out, dict(pl.last_tree), 1e-9 if out.diagnostics.status == "rti" else 1e-6)
        cold_gaps.append(_gap_to_ipopt(pl))
        for inp, out in run:
            assert out.diagnostics.success
            _check_full_constraints(cfg, inp, out, dict(pl.last_tree), 1e-9 if out.diagnostics.status == "rti" else 1e-6)
        assert _gap_to_ipopt(pl) <= 0.05  # five replans later: within 5 % of Ipopt's optimum
    assert sqp_plans == len(COLD_STARTS)
    # rti_cold_converge: the cold plans themselves are close to Ipopt's optimum of the same problem
    assert max(cold_gaps) <= 0.02 and np.median(cold_gaps) <= 0.005, cold_gaps


def _gap_to_ipopt(pl: ContingencyPlanner) -> float:
    """Relative cost of the planner's last plan over Ipopt's optimum of the very same problem (from it)."""
    last = pl._last
    nlp = pl._nlp_for(last.hyps)
    res = nlp.cold(x0=last.x, p=last.p, lbg=nlp.lbg, ubg=nlp.ubg)
    assert nlp.cold.stats()["success"]
    f_opt, f = float(nlp.f_fun(res["x"], last.p)), float(nlp.f_fun(last.x, last.p))
    return (f - f_opt) / max(abs(f_opt), 1.0)


def test_sqp_cold_steps_only_lower_the_merit(monkeypatch):
    """The merit-steered SQP: per QP, the full step, then 1/2, 1/4, 1/8 of it; the first length that lowers
    the L1 merit is taken (the full one: damping / 4 for the next QP; a shorter one: damping kept), none:
    the step is refused and the next QP's damping is 4x."""
    cfg = ContingencyConfig(solver="rti", rti_cold="sqp", rti_cold_converge=1e-3)
    pl = ContingencyPlanner(predictor=RouteFollowingPredictor(6.0), config=cfg)
    chain = pl._rti_for(pl._nlp).chain
    qps = []  # per QP: [damping, merit at its start, [(length, merit of that trial point), ...]]
    real_direction, real_trial, real_merit = chain.direction, chain.trial, chain.merit

    def direction(w, p, damping=0.0):
        qps.append([damping, real_merit(w, p, cfg.rti_merit), []])
        return real_direction(w, p, damping)

    def trial(w, dw, p, alpha=1.0, rollout=True):
        wn = real_trial(w, dw, p, alpha, rollout)
        qps[-1][2].append((alpha, real_merit(wn, p, cfg.rti_merit)))
        return wn
    monkeypatch.setattr(chain, "direction", direction)
    monkeypatch.setattr(chain, "trial", trial)
    out = pl.plan(PlannerInput(0.0, np.array([2.0, 30.0, -math.pi / 2, 7.0]), np.array([[-2.0, -25.0, math.pi / 2]]),
                               np.array([0.5, 0.5])))
    assert out.diagnostics.success and out.diagnostics.status == "rti"
    assert len(qps) >= 3
    current = qps[0][1]
    for (lam, start, trials), nxt in zip(qps, qps[1:] + [None]):
        assert start == pytest.approx(current, rel=1e-12)  # each QP starts where the last taken step ended
        assert [a for a, _ in trials] == [1.0, 0.5, 0.25, 0.125][:len(trials)]
        lower = [i for i, (_, m) in enumerate(trials) if m < start]
        assert lower in ([], [len(trials) - 1])  # the trials stop at the first length that lowers the merit
        if lower:
            current = trials[-1][1]
        if nxt is not None:
            want = (lam * 4 if not lower else lam / 4 if trials[-1][0] == 1.0 else lam)
            assert nxt[0] == pytest.approx(want)
    assert current < qps[0][1]
    assert any(len(t) > 1 for _, _, t in qps)  # the line search shortened some step


def test_sqp_cold_plan_stops_at_an_infeasible_qp(monkeypatch):
    """A cold SQP plan whose QP is infeasible (the robot at 4 m/s in the paper scene: the linearised rows
    cannot all be met) hands over to Ipopt after that one QP: more damping cannot make it feasible."""
    from contingency.episode.config import EpisodeConfig
    from contingency.paper.protocol import _branch_time, _planner
    from contingency.paper.scene import PAPER, to_highway_frame
    cfg = EpisodeConfig(scene="paper", planner="heuristic", prior=0.5, driver="path-follower", robot_speed=4.0,
                        human_speed=0.01, execution="commit")
    pl, frame = _planner(cfg, 0.01, _branch_time(cfg, {}), {"config": {"solver": "rti", "rti_cold": "sqp"}})
    assert frame == "highway"
    chain = pl._rti_for(pl._nlp).chain
    statuses = []  # the stage-QP solver's status of each QP
    real = chain.direction

    def direction(*a, **k):
        out = real(*a, **k)
        statuses.append(chain.qp_status)
        return out
    monkeypatch.setattr(chain, "direction", direction)
    start = np.array([*PAPER.robot_start, 4.0])
    out = pl.plan(PlannerInput(0.0, to_highway_frame(start[None])[0],
                               to_highway_frame(np.asarray(PAPER.human_start, float)[None]), np.array([0.5, 0.5])))
    assert out.diagnostics.status.startswith("rti-qp-infeasible; ipopt: Solve_Succeeded")
    # a factorisation failure (status 2) is retried with more damping; the first infeasible QP (4) ends it
    assert statuses[-1] == 4 and set(statuses[:-1]) <= {1, 2, 3} and len(statuses) < pl.config.rti_cold_iterations
    assert pl.rti_fallbacks == 1 and out.diagnostics.success


def test_a_cold_rti_plan_is_ipopts_plan():
    """rti_cold="ipopt" (the default): a planner's first plan is bit for bit the Ipopt planner's, so a
    plan-once protocol (the commit table, the paper table) gives identical rows with either solver."""
    inp = PlannerInput(0.0, np.array([2.0, 30.0, -math.pi / 2, 7.0]), np.array([[-2.0, -25.0, math.pi / 2]]),
                       np.array([0.3, 0.7]))
    outs = []
    for solver in ("ipopt", "rti"):
        pl = ContingencyPlanner(predictor=RouteFollowingPredictor(6.0), config=ContingencyConfig(solver=solver))
        out = pl.plan(inp)
        outs.append((out.acceleration, out.steering, out.diagnostics.status, out.diagnostics.iterations,
                     {h: (X.tobytes(), U.tobytes()) for h, (X, U) in pl.last_tree.items()}))
        assert pl.rti_solves == 0
    assert outs[0] == outs[1]


def test_planners_sharing_a_chain_keep_their_own_iteration_settings():
    """The chain is built once per NLP and QP solver; each planner's iteration settings stay its own."""
    inp = PlannerInput(0.0, np.array([2.0, 30.0, -math.pi / 2, 7.0]), np.array([[-2.0, -25.0, math.pi / 2]]),
                       np.array([0.5, 0.5]))
    a = ContingencyPlanner(predictor=RouteFollowingPredictor(6.0), config=ContingencyConfig(solver="rti"))
    b = ContingencyPlanner(predictor=RouteFollowingPredictor(6.0),
                           config=ContingencyConfig(solver="rti", rti_cold="sqp", rti_cold_iterations=1))
    assert a._rti_for(a._nlp).chain is b._rti_for(b._nlp).chain
    a.plan(inp)
    out = b.plan(inp)
    assert a.rti_solves == 0 and b.rti_solves == 1  # a's cold plan is Ipopt's, b's the SQP's (one QP)
    assert out.diagnostics.iterations >= 1 and (out.diagnostics.status == "rti" or "ipopt" in out.diagnostics.status)
