"""The stage-wise QP solver (contingency.planners.contingency.ocp_qp) against independent QP solvers: CasADi's
active-set qpOASES on random stage QPs, and HPIPM on the real-time iterations' own chain QPs."""
from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest

from contingency.planners.contingency import ContingencyConfig, ContingencyPlanner
from contingency.planners.contingency.ocp_qp import StageQP
from contingency.planners.base import PlannerInput


def _random_stage_qp(rng: np.random.Generator, N: int, nx: int, nu: int, n_rows: int):
    """A feasible convex QP in the chain layout [x_0, u_0, ..., x_N] (x_0 fixed at 0): stage-block-diagonal
    PSD Hessian (+ small ridge), sparse random dynamics, n_rows inequality rows on each x_k (k >= 1), box
    bounds on u; the bounds are set around a random dynamics-consistent point so that some rows bind."""
    n, st = nx + nu, nx + nu
    n_w = N * st + nx
    H = np.zeros((n_w, n_w))
    for k in range(N + 1):
        m = nx if k == N else n
        M = rng.normal(size=(m, m))
        a = k * st
        H[a:a + m, a:a + m] = M @ M.T * rng.uniform(0.1, 2.0) + 1e-6 * np.eye(m)
    q = rng.normal(size=n_w) * 3
    Amask = rng.random((nx, nx)) < 0.5
    Bmask = rng.random((nx, nu)) < 0.6
    Cmask = rng.random((n_rows, nx)) < 0.6
    rows, lba, uba, kinds = [], [], [], []
    y = np.zeros(n_w)
    for k in range(N):  # a dynamics-consistent reference point y
        y[k * st + nx:(k + 1) * st] = rng.normal(size=nu)
    As = [np.where(Amask, rng.normal(size=(nx, nx)) * 0.6, 0.0) for _ in range(N)]
    Bs = [np.where(Bmask, rng.normal(size=(nx, nu)), 0.0) for _ in range(N)]
    bs = [rng.normal(size=nx) * 0.1 for _ in range(N)]
    for k in range(N):
        x, u = y[k * st:k * st + nx], y[k * st + nx:(k + 1) * st]
        y[(k + 1) * st:(k + 1) * st + nx] = As[k] @ x + Bs[k] @ u + bs[k]
    for k in range(N + 1):
        if k < N:  # gap rows: A x_k + B u_k - x_{k+1} = -b
            for r in range(nx):
                row = np.zeros(n_w)
                row[k * st:k * st + nx] = As[k][r]
                row[k * st + nx:(k + 1) * st] = Bs[k][r]
                row[(k + 1) * st + r] = -1.0
                rows.append(row), lba.append(-bs[k][r]), uba.append(-bs[k][r]), kinds.append((k, 0))
        if k >= 1:
            C = np.where(Cmask, rng.normal(size=(n_rows, nx)), 0.0)
            for r in range(n_rows):
                row = np.zeros(n_w)
                row[k * st:k * st + nx] = C[r]
                v = row @ y
                if r % 2 == 0:  # lower bound, binding at y for some rows
                    lo = v - rng.uniform(0, 0.5) if rng.random() < 0.7 else v
                    rows.append(row), lba.append(lo), uba.append(np.inf), kinds.append((k, 1))
                else:
                    rows.append(row), lba.append(-np.inf), uba.append(v + rng.uniform(0, 0.5)), kinds.append((k, 1))
    A = np.array(rows)
    lbx, ubx = np.full(n_w, -np.inf), np.full(n_w, np.inf)
    lbx[:nx] = ubx[:nx] = 0.0
    for k in range(N):
        u = slice(k * st + nx, (k + 1) * st)
        lbx[u], ubx[u] = y[u] - rng.uniform(0.0, 1.0, nu), y[u] + rng.uniform(0.0, 1.0, nu)
    return H, q, A, np.array(lba), np.array(uba), lbx, ubx, np.array(kinds)


def _solve_stage(H, q, A, lba, uba, lbx, ubx, kinds, N, nx, nu):
    Hd, Ad = ca.DM(H), ca.DM(A)
    Hs, As = ca.sparsify(Hd), ca.sparsify(Ad)
    solver = StageQP(Hs.sparsity(), As.sparsity(), N, nx, nu, kinds, lbx, ubx)
    x = solver(np.array(Hs.nonzeros()), q, np.array(As.nonzeros()), lba, uba, lbx, ubx)[0]
    return x, solver.stats()


@pytest.mark.parametrize("seed", range(12))
def test_random_stage_qps_match_qpoases(seed: int) -> None:
    rng = np.random.default_rng(seed)
    N, nx, nu = int(rng.integers(3, 9)), int(rng.integers(2, 6)), int(rng.integers(1, 4))
    H, q, A, lba, uba, lbx, ubx, kinds = _random_stage_qp(rng, N, nx, nu, n_rows=int(rng.integers(1, 4)))
    x, st = _solve_stage(H, q, A, lba, uba, lbx, ubx, kinds, N, nx, nu)
    assert st["success"], st
    ref = ca.conic("ref", "qpoases", {"h": ca.Sparsity.dense(*H.shape), "a": ca.Sparsity.dense(*A.shape)},
                   {"printLevel": "none", "error_on_fail": False})
    res = ref(h=H, g=q, a=A, lba=lba, uba=uba, lbx=lbx, ubx=ubx)
    assert ref.stats()["success"]
    xr = np.array(res["x"]).ravel()
    f = lambda v: 0.5 * v @ H @ v + q @ v  # noqa: E731
    scale = max(1.0, float(np.max(np.abs(xr))))
    assert np.max(np.abs(x - xr)) <= 1e-4 * scale
    assert f(x) <= f(xr) + 1e-6 * max(1.0, abs(f(xr)))
    # feasible: dynamics exactly (rows with lba == uba), inequalities and bounds within 1e-7
    g = A @ x
    assert np.all(g >= lba - 1e-7) and np.all(g <= uba + 1e-7)
    assert np.all(x >= lbx - 1e-7) and np.all(x <= ubx + 1e-7)


def _random_family(seed: int):
    rng = np.random.default_rng(seed)
    N, nx, nu = int(rng.integers(3, 9)), int(rng.integers(2, 6)), int(rng.integers(1, 4))
    return (N, nx, nu), _random_stage_qp(rng, N, nx, nu, n_rows=int(rng.integers(1, 4)))


def _qpoases(H, q, A, lba, uba, lbx, ubx) -> np.ndarray:
    ref = ca.conic("ref", "qpoases", {"h": ca.Sparsity.dense(*H.shape), "a": ca.Sparsity.dense(*A.shape)},
                   {"printLevel": "none", "error_on_fail": False})
    res = ref(h=H, g=q, a=A, lba=lba, uba=uba, lbx=lbx, ubx=ubx)
    assert ref.stats()["success"]
    return np.array(res["x"]).ravel()


@pytest.mark.slow
def test_two_thousand_random_stage_qps_solved_on_any_cpu() -> None:
    """0 failures over 2,000 random stage QPs of the family above: where the interior point stalls (which QPs
    depends on the CPU's floating point), the HPIPM fallback solves the QP, to qpOASES's answer."""
    fell_back = []
    for seed in range(2000):
        (N, nx, nu), (H, q, A, lba, uba, lbx, ubx, kinds) = _random_family(seed)
        x, st = _solve_stage(H, q, A, lba, uba, lbx, ubx, kinds, N, nx, nu)
        assert st["success"], (seed, st)
        if st["fallback"]:
            fell_back.append(seed)
            xr = _qpoases(H, q, A, lba, uba, lbx, ubx)
            assert np.max(np.abs(x - xr)) <= 1e-4 * max(1.0, float(np.max(np.abs(xr)))), seed
    assert len(fell_back) <= 40, fell_back  # a rare path: 14 of 2,000 on an AMD EPYC


@pytest.mark.parametrize("seed", [2325, 4909])
def test_a_false_infeasibility_verdict_is_checked_by_hpipm(seed: int) -> None:
    """Feasible by construction, yet the interior point stalls at the boundary and says infeasible (status 4)
    on these seeds (on an AMD EPYC): HPIPM solves them, to qpOASES's answer."""
    (N, nx, nu), (H, q, A, lba, uba, lbx, ubx, kinds) = _random_family(seed)
    x, st = _solve_stage(H, q, A, lba, uba, lbx, ubx, kinds, N, nx, nu)
    assert st["success"], (seed, st)
    xr = _qpoases(H, q, A, lba, uba, lbx, ubx)
    assert np.max(np.abs(x - xr)) <= 1e-4 * max(1.0, float(np.max(np.abs(xr))))


def test_fallback_to_hpipm_is_exercised_and_matches_qpoases() -> None:
    """An interior point held to 2 iterations cannot converge: StageQP hands the QP to HPIPM, says so in its
    stats, counts it, and returns qpOASES's answer."""
    for seed in (0, 1, 2):
        (N, nx, nu), (H, q, A, lba, uba, lbx, ubx, kinds) = _random_family(seed)
        Hs, As = ca.sparsify(ca.DM(H)), ca.sparsify(ca.DM(A))
        solver = StageQP(Hs.sparsity(), As.sparsity(), N, nx, nu, kinds, lbx, ubx, iter_max=2)
        x = solver(np.array(Hs.nonzeros()), q, np.array(As.nonzeros()), lba, uba, lbx, ubx)[0]
        st = solver.stats()
        assert st["success"] and st["fallback"] and st["ipm_status"] == 1, st
        assert (solver.fallbacks, solver.failures) == (1, 0)
        xr = _qpoases(H, q, A, lba, uba, lbx, ubx)
        assert np.max(np.abs(x - xr)) <= 1e-6 * max(1.0, float(np.max(np.abs(xr))))
        off = StageQP(Hs.sparsity(), As.sparsity(), N, nx, nu, kinds, lbx, ubx, iter_max=2, fallback=False)
        off(np.array(Hs.nonzeros()), q, np.array(As.nonzeros()), lba, uba, lbx, ubx)
        assert not off.stats()["success"] and off.failures == 1


def test_a_stage_coupling_hessian_is_refused() -> None:
    H = np.ones((5, 5))  # couples stage 0 ([x0, u0] = 3 entries) and stage 1 (x1 = 2)
    A = np.zeros((2, 5))
    A[0, 0], A[0, 3], A[1, 4] = 1.0, -1.0, -1.0
    with pytest.raises(ValueError, match="couples stages"):
        StageQP(ca.sparsify(ca.DM(H)).sparsity(), ca.sparsify(ca.DM(A)).sparsity(), 1, 2, 1,
                np.array([(0, 0), (0, 0)]), np.zeros(5), np.zeros(5))


def _chain_qp(hyps: tuple[str, ...]):
    """The first real-time iteration's QP of a planner at the intersection (two or three hypotheses)."""
    from contingency.human.prediction import RouteFollowingPredictor
    from contingency.road.geometry import IntersectionGeometry
    routes = IntersectionGeometry().human_routes_3way() if "right" in hyps else None
    pred = RouteFollowingPredictor(6.0, hypotheses=hyps, routes=routes)
    pl = ContingencyPlanner(predictor=pred, config=ContingencyConfig(hypotheses=hyps, solver="rti"))
    x = np.array([2.0, 30.0, -math.pi / 2, 7.0])
    h = np.array([-2.0, -25.0, math.pi / 2])
    b = np.full(len(hyps), 1.0 / len(hyps))
    out = pl.plan(PlannerInput(0.0, x, h[None, :], b))
    assert out.diagnostics.success
    last = pl._last
    rti = pl._rti_for(pl._nlp)
    ch = rti.chain
    w = rti.start_from_blocks(last.U0, [D + 0.05 for D in last.Ds], last.p)  # off the optimum: a real step
    H, grad, A, g = (np.array(v, copy=True) for v in ch.qp_data(w, last.p))
    lbx, ubx = ch.lbw - w, ch.ubw - w
    lbx[ch._z(0)] = ubx[ch._z(0)] = 0.0
    return ch, (H, grad, A, ch.lbg - g, ch.ubg - g, lbx, ubx)


@pytest.mark.parametrize("hyps", [("straight", "left"), ("straight", "left", "right")])
def test_chain_qp_matches_hpipm(hyps) -> None:
    ch, args = _chain_qp(hyps)
    H, grad, A, lba, uba, lbx, ubx = args
    x = ch.qp(*args)[0].copy()
    assert ch.qp.stats()["success"]
    ref = ca.conic("ref", "hpipm", {"h": ch.h_sp, "a": ch.a_sp},
                   {"error_on_fail": False, "print_time": False, "N": ch.N, "nx": [ch.nz] * (ch.N + 1),
                    "nu": [ch.nc] * ch.N + [0], "ng": ch._stage_rows, "inf": 1e4,
                    "hpipm": {"mode": "robust", "iter_max": 200}})
    r = ref(h=ca.DM(ch.h_sp, H), g=grad, a=ca.DM(ch.a_sp, A), lba=lba, uba=uba, lbx=lbx, ubx=ubx)
    assert ref.stats()["success"]
    xr = np.array(r["x"]).ravel()
    Hd = ca.DM(ch.h_sp, H).full()
    f = lambda v: 0.5 * v @ Hd @ v + grad @ v  # noqa: E731
    assert np.max(np.abs(x - xr)) <= 1e-4 * max(1.0, float(np.max(np.abs(xr))))
    assert abs(f(x) - f(xr)) <= 1e-6 * max(1.0, abs(f(xr)))
    g = ca.DM(ch.a_sp, A).full() @ x
    assert np.all(g >= lba - 1e-7) and np.all(g <= uba + 1e-7)


def test_an_infeasible_stage_qp_is_reported_not_solved():
    """Contradictory bounds on one control (lower 1 above upper 0): qpOASES calls the QP infeasible; the
    solver stops early with status 4 (stalled steps) instead of returning a point."""
    rng = np.random.default_rng(3)
    N, nx, nu = 5, 3, 2
    H, q, A, lba, uba, lbx, ubx, kinds = _random_stage_qp(rng, N, nx, nu, n_rows=2)
    j = 2 * (nx + nu) + nx  # stage 2's first control
    lbx[j], ubx[j] = 1.0 + abs(lbx[j]), -1.0 - abs(ubx[j])
    x, st = _solve_stage(H, q, A, lba, uba, lbx, ubx, kinds, N, nx, nu)
    assert not st["success"] and st["status"] == 4 and st["iter_count"] < 50, st
