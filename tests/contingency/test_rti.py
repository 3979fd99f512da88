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


def test_rti_falls_back_to_ipopt_when_the_iterations_cannot_meet_the_constraints():
    """A human that appears 11 m closer than predicted: one SQP step from the shifted plan (which now
    overlaps its prediction) cannot restore every clearance, so Ipopt plans, from the same guess (a
    feasible problem: Ipopt succeeds; 2 m closer still, it would be infeasible for Ipopt too)."""
    cfg = ContingencyConfig(solver="rti", rti_iterations=1)
    pl = ContingencyPlanner(predictor=RouteFollowingPredictor(6.0), config=cfg)
    x = np.array([2.0, 20.0, -math.pi / 2, 7.0])
    b = np.array([0.5, 0.5])
    first = pl.plan(PlannerInput(0.0, x, np.array([[-2.0, -30.0, math.pi / 2]]), b))
    assert first.diagnostics.success and pl.rti_fallbacks == first.diagnostics.status.count("ipopt")
    before = pl.rti_fallbacks
    x1 = np.array(bicycle_step(x, [first.acceleration, first.steering], cfg.dt, cfg.substeps))
    out = pl.plan(PlannerInput(cfg.dt, x1, np.array([[-2.0, -18.0, math.pi / 2]]), b))
    assert pl.rti_fallbacks == before + 1
    assert out.diagnostics.status.startswith("rti-violation") and "ipopt: Solve_Succeeded" in out.diagnostics.status
    assert out.diagnostics.success and pl.last_constraint_violation() <= 1e-6  # Ipopt's acceptance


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
                                         ("rti_merit", float("nan")), ("rti_damping", -1.0)])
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
    sqp_plans = 0
    for ry, rv, hy in COLD_STARTS:
        pl = ContingencyPlanner(predictor=pred, config=cfg)
        run = _closed_loop(pl, 6, "left", cfg.hypotheses, pred, ry=ry, rv=rv, hy=hy)
        inp, out = next(run)
        assert out.diagnostics.success
        sqp_plans += out.diagnostics.status == "rti"
        _check_full_constraints(cfg, inp, out, dict(pl.last_tree), 1e-9 if out.diagnostics.status == "rti" else 1e-6)
        for inp, out in run:
            assert out.diagnostics.success
            _check_full_constraints(cfg, inp, out, dict(pl.last_tree), 1e-9 if out.diagnostics.status == "rti" else 1e-6)
        last = pl._last
        nlp = pl._nlp_for(last.hyps)
        res = nlp.cold(x0=last.x, p=last.p, lbg=nlp.lbg, ubg=nlp.ubg)
        f_opt, f_rti = float(nlp.f_fun(res["x"], last.p)), float(nlp.f_fun(last.x, last.p))
        assert (f_rti - f_opt) / max(abs(f_opt), 1.0) <= 0.05  # five replans later: within 5 % of Ipopt's
    assert sqp_plans == len(COLD_STARTS)


def test_sqp_cold_steps_only_lower_the_merit(monkeypatch):
    """Every step the damped SQP takes lowers the L1 merit; refused steps raise the damping."""
    cfg = ContingencyConfig(solver="rti", rti_cold="sqp", rti_cold_converge=1e-3)
    pl = ContingencyPlanner(predictor=RouteFollowingPredictor(6.0), config=cfg)
    chain = pl._rti_for(pl._nlp).chain
    seen = []
    real_step, real_merit = chain.step, chain.merit

    def step(w, p, rollout=True, damping=0.0):
        out = real_step(w, p, rollout, damping)
        seen.append((real_merit(w, p, cfg.rti_merit), real_merit(out[0], p, cfg.rti_merit), damping))
        return out
    monkeypatch.setattr(chain, "step", step)
    out = pl.plan(PlannerInput(0.0, np.array([2.0, 30.0, -math.pi / 2, 7.0]), np.array([[-2.0, -25.0, math.pi / 2]]),
                               np.array([0.5, 0.5])))
    assert out.diagnostics.success and out.diagnostics.status == "rti"
    assert len(seen) >= 3
    current = seen[0][0]
    for (before, after, damping), nxt in zip(seen, seen[1:] + [None]):
        assert before == pytest.approx(current, rel=1e-12)  # the step starts where the last taken one ended
        if after < before:
            current = after
            if nxt is not None:
                assert nxt[2] == pytest.approx(damping / 4)
        elif nxt is not None:
            assert nxt[2] == pytest.approx(damping * 4)
    assert current < seen[0][0]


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
