"""Same-run peer of ``planner_bench.py --peer do-mpc``: do-mpc's multi-stage (scenario-tree) MPC on the
very problems the benchmark's warm Ipopt planner solved as full two-branch trees.

The do-mpc problem is the tree NLP of ``contingency.planners.contingency.nlp`` written in do-mpc's terms:

- model (discrete): state (x, y, heading, speed), control (acceleration, steering), the same kinematic
  bicycle (``bicycle_step`` with the configured dt and substeps) on CasADi symbols;
- uncertain parameter ``hyp`` in {0, 1} (which hypothesis), robust horizon 1: do-mpc branches at stage 0
  into one scenario per hypothesis. do-mpc's robust horizon r branches at EVERY stage < r (2^r scenarios,
  the controls of stages 1..r-1 no longer shared), which is not the contingency tree; the tree's shared
  controls 1..k_b-1 are therefore tied by equality rows added through do-mpc's ``prepare_nlp`` /
  ``nlp_cons`` / ``create_nlp`` (one do-mpc MPC per branch step k_b). Shared states are then one
  trajectory (the dynamics do not depend on ``hyp``), and scenario h's states clear prediction h at
  every step: the shared segment clears both, branch h clears h, as in the tree;
- cost: scenario weight 2 w_h (do-mpc averages its 2 scenarios) times the branch cost J (lateral offset
  to the route and speed to v_ref on the stage state, acceleration and steering, their rates via
  ``set_rterm`` against do-mpc's previous control, the route progress at the end in ``mterm``);
- constraints (do-mpc's ``set_nl_cons`` acts on stage k's state and control, so the rows are written on
  the successor state f(x_k, u_k), i.e. on states 1..N as the tree NLP): robot discs vs the human's
  capsule with the lead-time margin (soft, do-mpc's linear slack penalty = our slack penalty), the road
  limit (hard); speed and control bounds as do-mpc bounds.

Variants: ``peer`` = do-mpc as shipped (its default Ipopt options, output suppressed; its own warm
start, the previous solution and multipliers unshifted; per scenario first from ``set_initial_guess``);
``peer_tuned`` = the same NLP with our Ipopt options (``_TreeNLP._ipopt_options``: cold for a scenario's
first problem, warm after) and our warm start (previous primal and multipliers shifted by the elapsed
steps); ``peer_tuned_fixed`` = ``peer_tuned`` with do-mpc's unused variables (scenario 1's copies of
stage 0's state and control, which enter no row and no cost term) fixed by their bounds, which about
halves the warm iterations. A solve succeeds if Ipopt reports success and the solution, mapped onto our tree NLP's decision
vector (slack 0), meets every row of our NLP within 1e-6 (the planner's own acceptance).
"""
from __future__ import annotations

import math
import time
import warnings
from typing import Any, Sequence

import casadi as ca
import numpy as np

from contingency.planners.contingency import ContingencyConfig, _nlp_for
from contingency.planners.contingency.nlp import CASADI_OPS
from contingency.road.bicycle import bicycle_step
from contingency.road.footprints import VEHICLE_LENGTH, VEHICLE_WIDTH, CapsuleFootprint, DiscFootprint

PEER_TOL = 1e-6  # max violation of our NLP's rows at a peer solution that counts as solved (ours: the same)


def unpack_params(p: np.ndarray, N: int, K: int) -> dict[str, Any]:
    """The tree NLP's parameter vector (``_TreeNLP.pack_params``) as (x0, u_prev, preds (K, N+1, 3), w, k_b)."""
    p = np.asarray(p, dtype=float).ravel()
    o = 6 + 3 * K * (N + 1)
    preds = p[6:o].reshape(K, N + 1, 3)
    shared = p[o + K:o + K + N + 1]
    return {"x0": p[:4], "u_prev": p[4:6], "preds": preds, "w": p[o:o + K], "shared": shared,
            "kb": int(round(shared.sum())) - 1}


def _do_mpc() -> Any:
    """do-mpc, imported quietly (it warns that its optional PyTorch feature is unavailable)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        import do_mpc
    return do_mpc


def _model(cfg: ContingencyConfig) -> Any:
    """do-mpc's discrete model: the bicycle, tvp (both predictions at the successor step, weights, clearance)."""
    do_mpc = _do_mpc()
    m = do_mpc.model.Model("discrete")
    x = [m.set_variable("_x", n) for n in ("px", "py", "psi", "v")]
    u = [m.set_variable("_u", n) for n in ("a", "delta")]
    m.set_variable("_tvp", "pred", shape=(6, 1))  # stage k: hypothesis 0's and 1's pose at step k + 1
    m.set_variable("_tvp", "w", shape=(2, 1))
    m.set_variable("_tvp", "dmin2", shape=(1, 1))  # squared clearance needed at step k + 1
    m.set_variable("_p", "hyp")
    nxt = bicycle_step(x, u, cfg.dt, cfg.substeps, VEHICLE_LENGTH, CASADI_OPS)
    for n, e in zip(("px", "py", "psi", "v"), nxt):
        m.set_rhs(n, e)
    m.setup()
    return m


def _stage_terms(cfg: ContingencyConfig, m: Any) -> dict[str, Any]:
    """Symbolic pieces over the model's variables: weight, successor state, costs and constraint rows."""
    w, hyp = m.tvp["w"], m.p["hyp"]
    route = cfg.geometry.robot_route()
    x, u = [m.x[n] for n in ("px", "py", "psi", "v")], [m.u["a"], m.u["delta"]]
    nxt = bicycle_step(x, u, cfg.dt, cfg.substeps, VEHICLE_LENGTH, CASADI_OPS)
    pr = m.tvp["pred"]
    hx, hy, hpsi = ((1 - hyp) * pr[i] + hyp * pr[3 + i] for i in range(3))  # hyp in {0, 1}
    fp, cap = DiscFootprint(VEHICLE_LENGTH, VEHICLE_WIDTH, cfg.discs), CapsuleFootprint()
    if cfg.collision != "capsule":
        raise ValueError("the do-mpc peer writes the capsule collision model only")
    d2 = [cap.distance2(cx, cy, hx, hy, hpsi, CASADI_OPS) for cx, cy in fp.centres(nxt[0], nxt[1], nxt[2], CASADI_OPS)]
    _, e_next = route.frenet(nxt[0], nxt[1], CASADI_OPS)
    s, e = route.frenet(x[0], x[1], CASADI_OPS)
    hw = cfg.geometry.corridor_half_width(VEHICLE_WIDTH, cfg.corridor_margin)
    return {"wt": 2.0 * ((1 - hyp) * w[0] + hyp * w[1]), "s": s, "e": e, "x": x, "u": u,
            "clear": m.tvp["dmin2"] - ca.vertcat(*d2), "road": e_next ** 2 - hw ** 2}


def build_mpc(cfg: ContingencyConfig, kb: int, nlpsol_opts: dict | None = None) -> Any:
    """do-mpc MPC of the two-branch tree with branch step ``kb`` (shared controls 0..kb-1)."""
    do_mpc = _do_mpc()
    if len(cfg.hypotheses) != 2 or cfg.goal_progress_m is not None:
        raise ValueError("the do-mpc peer covers the two-hypothesis tree with the progress reward")
    mdl = _model(cfg)
    t, wt = _stage_terms(cfg, mdl), cfg.weights
    mpc = do_mpc.controller.MPC(mdl)
    mpc.settings.n_horizon, mpc.settings.t_step, mpc.settings.n_robust = cfg.horizon_steps, cfg.dt, 1
    mpc.settings.store_full_solution = False
    mpc.settings.supress_ipopt_output()
    if nlpsol_opts is not None:
        mpc.settings.nlpsol_opts.update(nlpsol_opts)
    run = wt.lateral * t["e"] ** 2 + wt.speed * (t["x"][3] - cfg.v_ref) ** 2
    lterm = t["wt"] * (run + wt.accel * t["u"][0] ** 2 + wt.steer * t["u"][1] ** 2)
    mpc.set_objective(lterm=lterm, mterm=t["wt"] * (run - wt.progress * t["s"]))
    du = [t["u"][0] - mpc.u_prev["a"], t["u"][1] - mpc.u_prev["delta"]]
    mpc.set_rterm(rterm=t["wt"] * (wt.accel_rate * du[0] ** 2 + wt.steer_rate * du[1] ** 2))
    mpc.bounds["lower", "_x", "v"], mpc.bounds["upper", "_x", "v"] = 0.0, cfg.v_max
    mpc.bounds["lower", "_u", "a"], mpc.bounds["upper", "_u", "a"] = cfg.a_min, cfg.a_max
    mpc.bounds["lower", "_u", "delta"], mpc.bounds["upper", "_u", "delta"] = -cfg.steer_max, cfg.steer_max
    mpc.set_nl_cons("clear", t["clear"], ub=0.0, soft_constraint=True, penalty_term_cons=cfg.slack_penalty)
    mpc.set_nl_cons("road", t["road"], ub=0.0)
    mpc.set_uncertainty_values(hyp=np.array([0.0, 1.0]))
    tvp = mpc.get_tvp_template()
    mpc.set_tvp_fun(lambda _t: tvp)
    with warnings.catch_warnings():  # do-mpc's bound check calls numpy on CasADi values (a FutureWarning)
        warnings.simplefilter("ignore", FutureWarning)
        mpc.prepare_nlp()
    for k in range(1, kb):  # non-anticipativity of the shared controls beyond stage 0 (do-mpc shares u_0)
        row = mpc.opt_x["_u", k, 0] - mpc.opt_x["_u", k, 1]
        mpc.nlp_cons.append(row)
        mpc.nlp_cons_lb.append(np.zeros(row.shape))
        mpc.nlp_cons_ub.append(np.zeros(row.shape))
    mpc.create_nlp()
    mpc.peer_layout = _layout(mpc, cfg.horizon_steps, kb)
    return mpc


def _layout(mpc: Any, N: int, kb: int) -> dict[str, np.ndarray]:
    """Flat indices into do-mpc's decision and parameter vectors (states, controls, slack, tvp)."""
    fx, fp = mpc.opt_x_num.f, mpc.opt_p_num.f
    X = np.array([[fx["_x", k, s, -1] for k in range(N + 1)] for s in range(2)])  # (2, N+1, 4)
    U = np.array([[fx["_u", k, s] for k in range(N)] for s in range(2)])  # (2, N, 2)
    n_eps = len(mpc.opt_x_num["_eps", :, 0])
    E = np.array([[fx["_eps", k, s] for k in range(n_eps)] for s in range(2)])
    pred = np.array([fp["_tvp", k, "pred"] for k in range(N + 1)])
    w = np.array([fp["_tvp", k, "w"] for k in range(N + 1)])
    dmin = np.array([fp["_tvp", k, "dmin2"] for k in range(N + 1)]).reshape(N + 1)
    n_g = int(mpc.nlp["g"].shape[0])
    rows = (n_g - 4 - 2 * max(kb - 1, 0)) // (2 * N)  # constraint rows per (stage, scenario) block
    if 4 + 2 * N * rows + 2 * max(kb - 1, 0) != n_g:
        raise RuntimeError("unexpected do-mpc constraint layout")
    return {"X": X, "U": U, "E": E, "pred": pred, "w": w, "dmin2": dmin, "x0": np.array(fp["_x0"]),
            "u_prev": np.array(fp["_u_prev"]), "hyp": np.array([fp["_p", c, "hyp"] for c in range(2)]).ravel(),
            "rows": rows, "n_x": int(mpc.nlp["x"].shape[0]), "n_g": n_g, "N": N}


def fill_params(mpc: Any, cfg: ContingencyConfig, prob: dict) -> np.ndarray:
    """do-mpc's parameter vector of one recorded problem (and sets it as ``mpc.opt_p_num``)."""
    L, N = mpc.peer_layout, cfg.horizon_steps
    q = unpack_params(prob["p"], N, 2)
    nlp = _nlp_for(cfg)
    reach_m = nlp.footprint.radius + CapsuleFootprint().radius
    dmin2 = (reach_m + cfg.margin + cfg.margin_rate * cfg.dt * np.arange(1, N + 2)) ** 2  # stage k: step k + 1
    v = np.zeros(int(mpc.opt_p_num.master.shape[0]))
    v[L["x0"]], v[L["u_prev"]], v[L["hyp"]] = q["x0"], q["u_prev"], [0.0, 1.0]
    nxt = np.minimum(np.arange(N + 1) + 1, N)
    v[L["pred"]] = np.hstack([q["preds"][0][nxt], q["preds"][1][nxt]])
    v[L["w"]] = q["w"][None, :]
    v[L["dmin2"]] = dmin2
    mpc.opt_p_num.master = ca.DM(v)
    return v


def to_tree_x(mpc: Any, cfg: ContingencyConfig, xvec: np.ndarray, kb: int) -> np.ndarray:
    """A do-mpc solution as our tree NLP's decision vector (offset form, slack 0): scenario h = branch h."""
    L, N = mpc.peer_layout, cfg.horizon_steps
    xvec = np.asarray(xvec, dtype=float).ravel()
    Xs = [xvec[L["X"][s, 1:]].T for s in range(2)]  # (4, N)
    Us = [xvec[L["U"][s]].T for s in range(2)]  # (2, N)
    Us[1][:, 0] = Us[0][:, 0]  # do-mpc's stage 0 has one control (scenario 1's slot is unused)
    m = (np.arange(1, N + 1) <= kb).astype(float)
    return _nlp_for(cfg).pack(Xs, Us[0], [(1 - m) * (Us[1] - Us[0])])


def check(mpc: Any, cfg: ContingencyConfig, prob: dict, xvec: np.ndarray) -> tuple[float, float]:
    """(max violation of our NLP's rows, our objective) at a do-mpc solution mapped onto our tree."""
    nlp = _nlp_for(cfg)
    x = to_tree_x(mpc, cfg, xvec, unpack_params(prob["p"], cfg.horizon_steps, 2)["kb"])
    g = nlp.constraints(x, prob["p"])
    viol = float(max(np.max(nlp.lbg - g, initial=0.0), np.max(g - nlp.ubg, initial=0.0)))
    return viol, float(nlp.f_fun(x, prob["p"]))


def _no_slack(cfg: ContingencyConfig, x: np.ndarray) -> np.ndarray:
    """Our solution with its collision slack set to 0: Ipopt's bound relaxation leaves it at -1e-8 (m^2), which
    times the penalty 1e4 on 60 entries is -0.006 in the objective; the peer's is compared at slack 0 too."""
    nlp = _nlp_for(cfg)
    out = np.array(x, dtype=float).ravel()
    out[nlp.offsets[-2]:] = 0.0
    return out


def _shift_index(L: dict, j: int) -> tuple[np.ndarray, np.ndarray]:
    """Gather indices moving do-mpc's primal (and bound multipliers) and constraint multipliers j stages on."""
    N, R = L["N"], L["rows"]
    ix = np.arange(L["n_x"])
    for s in range(2):
        ix[L["X"][s].ravel()] = L["X"][s][np.minimum(np.arange(N + 1) + j, N)].ravel()
        ix[L["U"][s].ravel()] = L["U"][s][np.minimum(np.arange(N) + j, N - 1)].ravel()
        ne = len(L["E"][s])
        ix[L["E"][s].ravel()] = L["E"][s][np.minimum(np.arange(ne) + j, ne - 1)].ravel()
    ig = np.arange(L["n_g"])
    blocks = 4 + np.arange(2 * N * R).reshape(N, 2, R)
    ig[blocks.ravel()] = blocks[np.minimum(np.arange(N) + j, N - 1)].ravel()
    return ix, ig


def _extend_tail(L: dict, cfg: ContingencyConfig, x: np.ndarray, j: int) -> np.ndarray:
    """A guess shifted j stages: its last j stages rolled out by the bicycle (no acceleration, steering held),
    as our planner extends its own shifted guess."""
    N = L["N"]
    for s in range(2):
        for k in range(max(N - j, 0), N):
            u = np.array([0.0, x[L["U"][s, k, 1]]])
            x[L["U"][s, k]] = u
            nxt = np.array(bicycle_step(x[L["X"][s, k]], u, cfg.dt, cfg.substeps))
            nxt[3] = np.clip(nxt[3], 0.0, cfg.v_max)
            x[L["X"][s, k + 1]] = nxt
    return x


def _solve_shipped(mpc: Any, cfg: ContingencyConfig, prob: dict, first: bool) -> dict:
    """do-mpc as shipped: ``solve()`` from its own last solution (``set_initial_guess`` at a scenario start)."""
    q = unpack_params(prob["p"], cfg.horizon_steps, 2)
    fill_params(mpc, cfg, prob)
    if first:
        mpc.x0, mpc.u0 = q["x0"], np.zeros(2)
        mpc.set_initial_guess()
    t0, c0 = time.perf_counter(), time.process_time()
    mpc.solve()
    ms, cpu = (time.perf_counter() - t0) * 1e3, (time.process_time() - c0) * 1e3
    return {"ms": ms, "cpu": cpu, "ok": bool(mpc.solver_stats.get("success", False)),
            "iter": int(mpc.solver_stats.get("iter_count", 0)), "x": np.array(mpc.opt_x_num.master).ravel()}


def _tuned_solvers(mpc: Any, cfg: ContingencyConfig) -> tuple[Any, Any]:
    """do-mpc's NLP with our solver construction: (cold, warm) Ipopt with our options."""
    ipopt, warm = _nlp_for(cfg)._ipopt_options(cfg)
    common = {"expand": True, "print_time": False, "calc_lam_p": False}
    return (ca.nlpsol("peer_cold", "ipopt", mpc.nlp, dict(common, ipopt=ipopt)),
            ca.nlpsol("peer_warm", "ipopt", mpc.nlp, dict(common, ipopt=warm)))


def _solve_tuned(mpc: Any, solvers: tuple, cfg: ContingencyConfig, prob: dict, last: dict | None,
                 fixed: bool = False) -> dict:
    """do-mpc's NLP with our Ipopt options and warm start (last solution shifted; cold at a scenario start).
    ``fixed``: do-mpc's unused variables (scenario 1's copies of stage 0's state and control, in no row and
    no cost term: Ipopt regularises its KKT matrix for them) fixed at 0 by their bounds."""
    q = unpack_params(prob["p"], cfg.horizon_steps, 2)
    p = fill_params(mpc, cfg, prob)
    L = mpc.peer_layout
    bounds = {"lbx": np.array(mpc._lb_opt_x.cat).ravel(), "ubx": np.array(mpc._ub_opt_x.cat).ravel(),
              "lbg": np.array(mpc.nlp_cons_lb).ravel(), "ubg": np.array(mpc.nlp_cons_ub).ravel()}
    unused = np.r_[L["X"][1, 0], L["U"][1, 0]] if fixed else np.zeros(0, dtype=int)
    bounds["lbx"][unused] = bounds["ubx"][unused] = 0.0
    if last is None:
        mpc.x0, mpc.u0 = q["x0"], np.zeros(2)
        mpc.set_initial_guess()
        solver, start = solvers[0], {"x0": np.array(mpc.opt_x_num.master).ravel()}
    else:
        j = prob["step"] - last["step"]
        ix, ig = _shift_index(L, j)
        solver, start = solvers[1], {"x0": _extend_tail(L, cfg, last["x"][ix], j), "lam_x0": last["lam_x"][ix],
                                     "lam_g0": last["lam_g"][ig]}
    start["x0"][unused] = 0.0
    t0, c0 = time.perf_counter(), time.process_time()
    r = solver(p=p, **bounds, **start)
    ms, cpu = (time.perf_counter() - t0) * 1e3, (time.process_time() - c0) * 1e3
    st = solver.stats()
    return {"ms": ms, "cpu": cpu, "ok": bool(st.get("success", False)), "iter": int(st.get("iter_count", 0)),
            "x": np.array(r["x"]).ravel(), "lam_x": np.array(r["lam_x"]).ravel(),
            "lam_g": np.array(r["lam_g"]).ravel(), "step": prob["step"]}


def solve_all(problems: Sequence[dict], cfg: ContingencyConfig) -> dict[str, list[dict]]:
    """Every variant on every recorded problem, in order (warm starts within a scenario's run of problems):
    "peer" (as shipped), "peer_tuned" (our options and warm start), "peer_tuned_fixed" (also unused fixed).

    A problem: {"p": our parameter vector, "x": our solution, "scenario": index, "step": replan step, "ms"}."""
    shipped: dict[int, Any] = {}
    tuned: dict[int, tuple] = {}
    out: dict[str, list[dict]] = {"peer": [], "peer_tuned": [], "peer_tuned_fixed": []}
    prev: dict[str, Any] = {"key": None, "step": 0, "peer_tuned": None, "peer_tuned_fixed": None}
    for prob in problems:
        kb = unpack_params(prob["p"], cfg.horizon_steps, 2)["kb"]
        if kb not in shipped:
            shipped[kb] = build_mpc(cfg, kb)
            m = build_mpc(cfg, kb)
            tuned[kb] = (m, _tuned_solvers(m, cfg))
        key = (prob["scenario"], kb)
        first = prev["key"] != key or prob["step"] - prev["step"] >= cfg.horizon_steps
        r = _solve_shipped(shipped[kb], cfg, prob, first)
        r["viol"], r["f"] = check(shipped[kb], cfg, prob, r["x"])
        out["peer"].append(r)
        m, solvers = tuned[kb]
        for name in ("peer_tuned", "peer_tuned_fixed"):
            rt = _solve_tuned(m, solvers, cfg, prob, None if first else prev[name], fixed=name.endswith("fixed"))
            rt["viol"], rt["f"] = check(m, cfg, prob, rt["x"])
            out[name].append(rt)
            prev[name] = rt if rt["ok"] else None  # after a failure: the next one cold
        prev.update(key=key, step=prob["step"])
    return out


def peer_keys(problems: Sequence[dict], cfg: ContingencyConfig) -> dict:
    """The benchmark's peer_* keys: timings, success rates, speedups against our warm Ipopt on the same
    problems, and the cost gap (our tree objective at the peer's solution vs at ours, slack 0)."""
    do_mpc = _do_mpc()
    res = solve_all(problems, cfg)
    ours, ours_cpu = np.array([p["ms"] for p in problems]), np.array([p.get("cpu", math.nan) for p in problems])
    f_ours = np.array([float(_nlp_for(cfg).f_fun(_no_slack(cfg, p["x"]), p["p"])) for p in problems])
    out: dict[str, Any] = {"peer": f"do-mpc {do_mpc.__version__}", "peer_solves": len(problems),
                           "peer_ours_median_ms": round(float(np.median(ours)), 3) if len(ours) else None,
                           "peer_ours_median_cpu_ms": round(float(np.median(ours_cpu)), 3) if len(ours) else None}
    for name, rs in res.items():
        ms = np.array([r["ms"] for r in rs])
        ok = np.array([r["ok"] and r["viol"] <= PEER_TOL for r in rs], dtype=bool)
        gap = np.array([(r["f"] - f) / max(abs(f), 1.0) for r, f in zip(rs, f_ours)])
        med = float(np.median(ms)) if len(ms) else math.nan
        out |= {f"{name}_median_ms": round(med, 3), f"{name}_p95_ms": round(float(np.percentile(ms, 95)), 3)
                if len(ms) else None, f"{name}_success_rate": round(float(np.mean(ok)), 4) if len(ok) else None,
                f"{name}_median_iterations": float(np.median([r["iter"] for r in rs])) if rs else None,
                f"{name}_cost_gap_median": float(f"{np.median(gap[ok]):.3g}") if ok.any() else None,
                f"{name}_max_violation": float(np.max([r["viol"] for r in rs])) if rs else None}
        suffix = name[len("peer"):]
        out[f"speedup_vs_peer{suffix}"] = round(med / float(np.median(ours)), 2) if len(ours) else None
        cpu = float(np.median([r["cpu"] for r in rs])) if rs else math.nan
        out[f"{name}_median_cpu_ms"] = round(cpu, 3) if rs else None
        out[f"cpu_speedup_vs_peer{suffix}"] = round(cpu / float(np.median(ours_cpu)), 2) if len(ours) else None
    return out
