"""The real-time iterations' QP solvers on the very same chain QPs: ours (``rti_qp="riccati"``,
:mod:`contingency.planners.contingency.ocp_qp`) against HPIPM through CasADi's ``conic`` (its "speed" mode,
as ``rti_qp="hpipm"`` calls it), and HPIPM capped at one iteration (what its interface costs per call).

The QP: the first SQP step's, for a planner at the intersection approach (robot 30 m before the
crossing at 7 m/s, human 25 m before it, belief uniform) after its first plan, its branch offsets moved
by 0.05 so that the step is a real one; two hypotheses (12 states, 4 controls, 30 stages) and three (18,
6). Prints ONE JSON object: per case the median ms of ``--repeats`` calls and the iterations of each
solver, ``speedup`` = HPIPM median / ours, and the largest difference of the two solutions.

    python experiments/benchmarks/qp_bench.py [--repeats 300]
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time

import casadi as ca
import numpy as np

from contingency.human.prediction import RouteFollowingPredictor
from contingency.planners.base import PlannerInput
from contingency.planners.contingency import ContingencyConfig, ContingencyPlanner
from contingency.road.geometry import HYPOTHESES, HYPOTHESES_3WAY, IntersectionGeometry


def chain_qp(hyps: tuple[str, ...]):
    """(chain, QP arguments in the order ``chain.qp`` takes them) of the case in the module docstring."""
    routes = IntersectionGeometry().human_routes_3way() if "right" in hyps else None
    pl = ContingencyPlanner(predictor=RouteFollowingPredictor(6.0, hypotheses=hyps, routes=routes),
                            config=ContingencyConfig(hypotheses=hyps, solver="rti"))
    x, h = np.array([2.0, 30.0, -math.pi / 2, 7.0]), np.array([-2.0, -25.0, math.pi / 2])
    pl.plan(PlannerInput(0.0, x, h[None, :], np.full(len(hyps), 1.0 / len(hyps))))
    last, rti = pl._last, pl._rti_for(pl._nlp)
    ch = rti.chain
    w = rti.start_from_blocks(last.U0, [D + 0.05 for D in last.Ds], last.p)
    H, grad, A, g = (np.array(v, copy=True) for v in ch.qp_data(w, last.p))
    lbx, ubx = ch.lbw - w, ch.ubw - w
    lbx[ch._z(0)] = ubx[ch._z(0)] = 0.0
    return ch, (H, grad, A, ch.lbg - g, ch.ubg - g, lbx, ubx)


def _hpipm(ch, iter_max: int):
    return ca.conic("bench_hpipm", "hpipm", {"h": ch.h_sp, "a": ch.a_sp},
                    {"error_on_fail": False, "print_time": False, "N": ch.N, "nx": [ch.nz] * (ch.N + 1),
                     "nu": [ch.nc] * ch.N + [0], "ng": ch._stage_rows, "inf": 1e4,
                     "hpipm": {"mode": "speed", "iter_max": iter_max}})


def _median_ms(f, repeats: int) -> float:
    f()
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        f()
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts)) * 1e3


def case(hyps: tuple[str, ...], repeats: int) -> dict:
    ch, args = chain_qp(hyps)
    H, grad, A, lba, uba, lbx, ubx = args
    ours = ch.qp  # the default rti_qp: StageQP
    ms_ours = _median_ms(lambda: ours(*args), repeats)
    x_ours, it_ours = ours(*args)[0].copy(), ours.stats()["iter_count"]
    kw = dict(h=ca.DM(ch.h_sp, H), g=grad, a=ca.DM(ch.a_sp, A), lba=lba, uba=uba, lbx=lbx, ubx=ubx)
    hp, hp1 = _hpipm(ch, 100), _hpipm(ch, 1)
    ms_hp = _median_ms(lambda: hp(**kw), repeats)
    x_hp = np.array(hp(**kw)["x"]).ravel()
    ms_hp1 = _median_ms(lambda: hp1(**kw), repeats)
    return {"states": ch.nz, "controls": ch.nc, "stages": ch.N, "median_ms_ours": round(ms_ours, 4),
            "iterations_ours": int(it_ours), "success_ours": bool(ours.stats()["success"]),
            "median_ms_hpipm": round(ms_hp, 4), "iterations_hpipm": int(hp.stats()["iter_count"]),
            "success_hpipm": bool(hp.stats()["success"]), "median_ms_hpipm_one_iteration": round(ms_hp1, 4),
            "speedup": round(ms_hp / ms_ours, 2), "max_abs_solution_difference": float(np.max(np.abs(x_ours - x_hp)))}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=300, help="timed calls per solver and case (>= 10)")
    a = ap.parse_args(argv)
    if a.repeats < 10:
        ap.error("--repeats must be >= 10")
    out = {"two_branch": case(tuple(HYPOTHESES), a.repeats), "three_branch": case(tuple(HYPOTHESES_3WAY), a.repeats),
           "repeats": a.repeats, "load_avg_1min": round(os.getloadavg()[0], 2)}
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
