"""Speed benchmark of the reach backward solver: prints ONE JSON object.

Workload: a Dubins human (x, y bounded, heading periodic) watched by a log-odds Bayes learner over two
goals with a Boltzmann likelihood, 3 turn-rate controls, 20 steps, worst case (``max``) over the
controls likely under goal 0, target b(goal 0) >= 0.9, multilinear interpolation. The same recurrence
is solved by a plain NumPy + ``scipy.interpolate.RegularGridInterpolator`` baseline on the same grid.

    python experiments/benchmarks/reach_bench.py                 # 41x41x30x20 (1.0 M states) + 5 M RSS run
    python experiments/benchmarks/reach_bench.py --quick         # small grid, seconds (smoke run)
    python experiments/benchmarks/reach_bench.py --json-out bench.json

Cold times run in fresh subprocesses: once with ``NUMBA_CACHE_DIR`` pointed at an empty temporary
directory (numba compiles) and once more with the directory it filled (numba loads its cache).
Keys are described in ``experiments/benchmarks/README.md``.
"""
from __future__ import annotations

import argparse
import importlib.util
import json
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time

import numpy as np

SHAPE = (41, 41, 30, 20)
BIG_SHAPE = (71, 71, 50, 20)  # 5.04 M states
QUICK_SHAPE = (21, 21, 16, 12)
QUICK_BIG_SHAPE = (31, 31, 24, 16)
STEPS = 20
HALF_WIDTH = 7.75  # m
SPEED = 5.0  # m/s
OMEGA = 2.5  # rad/s: turn-rate controls {-OMEGA, 0, +OMEGA}
BETA = 4.0  # Boltzmann rationality
LOOKAHEAD = 1.5  # m: Q(x, u; g) = -|position + LOOKAHEAD * heading after u - g|
GOALS = np.array([[-6.5, 1.83], [-1.83, -6.5]])
LOGODDS = 6.0  # estimate axis: log(b0 / b1) in [-LOGODDS, LOGODDS]
CONFIDENCE = 0.9
DELTA = 0.3  # admissible controls: P(u | x; goal 0) >= DELTA (the worst-case TTL is finite at ~98 % of the
#              nodes; 0.1, the "original" workload, admits a control that does not move the belief towards
#              goal 0 at almost every node, so the target set never grows)
DELTA_ORIGINAL = 0.1


# ---- the workload (plain numpy; no dependency on the driving code) ---------------------------------
def workload(shape=SHAPE, delta: float = DELTA):
    """``(system, grid, query)`` of the benchmark on a grid of ``shape`` = (n_x, n_y, n_heading, n_belief),
    admissible controls P(u | x; goal 0) >= ``delta``."""
    import reach

    nx, ny, nphi, ne = shape
    grid = reach.Grid.from_axes(
        [reach.Axis(-HALF_WIDTH, HALF_WIDTH, nx, name="x"), reach.Axis(-HALF_WIDTH, HALF_WIDTH, ny, name="y"),
         reach.Axis(0.0, 2 * np.pi, nphi, periodic=True, name="heading")],
        [reach.Axis(-LOGODDS, LOGODDS, ne, name="logodds")])
    dt = grid.axes[0].spacing / 6.0  # about 0.83 cells per step at SPEED: not grid-aligned
    omega = np.array([-OMEGA, 0.0, OMEGA])

    def dynamics(x, u):
        out = np.empty_like(x)
        out[:, 0] = x[:, 0] + SPEED * dt * np.cos(x[:, 2])
        out[:, 1] = x[:, 1] + SPEED * dt * np.sin(x[:, 2])
        out[:, 2] = x[:, 2] + omega[u] * dt
        return out

    def likelihood(x):
        heading = x[:, 2:3] + omega[None, :] * dt
        px = x[:, 0:1] + LOOKAHEAD * np.cos(heading)
        py = x[:, 1:2] + LOOKAHEAD * np.sin(heading)
        q = -np.hypot(px[:, :, None] - GOALS[None, None, :, 0], py[:, :, None] - GOALS[None, None, :, 1])
        p = np.exp(BETA * (q - q.max(axis=1, keepdims=True)))
        return p / p.sum(axis=1, keepdims=True)  # (N, 3 controls, 2 goals)

    learner = reach.BayesLearner(likelihood, 2, "logodds")
    system = reach.JointSystem(dynamics, learner, 3, 3, likelihood=likelihood, dt=dt, name="dubins-bench")
    query = reach.Query(reach.BeliefTarget(0, CONFIDENCE), reach.LikelyControls(0, delta), "max",
                        on_empty="most-likely")
    return system, grid, query


# ---- the baseline: plain NumPy + scipy RegularGridInterpolator ------------------------------------
def baseline_solve(system, grid, query, steps):
    """``values[k] = V^{T-k}`` by 4D ``RegularGridInterpolator`` (linear) at the exact next states.

    Out-of-grid rule as the engine's default: bounded coordinates are clipped onto the grid, periodic
    ones wrapped (the periodic axis is padded with a copy of its first node). A node without an
    admissible control keeps ``l``. Returns ``(values (steps+1, states) float32, wall seconds of the
    steps, CPU seconds of the steps)``.
    """
    from scipy.interpolate import RegularGridInterpolator

    z = grid.points()
    d = grid.state_dim
    adm = query.admissible(grid.physical_grid_points(), system)
    adm_nodes = np.repeat(adm, grid.n_estimate, axis=0)  # (states, n_u)
    l = np.asarray(query.target(z, system), dtype=np.float64).astype(np.float32)
    axes_nodes = []
    for a in grid.axes:
        axes_nodes.append(np.append(a.nodes, a.hi) if a.periodic else a.nodes)
    nxt = []
    for u in range(system.n_controls):
        q = np.concatenate([system.dynamics(z[:, :d], u), system.learner.update(z[:, d:], z[:, :d], u)], axis=1)
        for k, a in enumerate(grid.axes):
            q[:, k] = np.mod(q[:, k] - a.lo, a.hi - a.lo) + a.lo if a.periodic else np.clip(q[:, k], a.lo, a.hi)
        nxt.append(q)
    maximize = query.strategy == "max"
    values = np.empty((steps + 1, grid.states), dtype=np.float32)
    values[0] = l
    t0, c0 = time.perf_counter(), _cpu_s()
    for k in range(1, steps + 1):
        v = values[k - 1].astype(np.float64).reshape(grid.shape)
        for ax, a in enumerate(grid.axes):
            if a.periodic:
                v = np.concatenate([v, np.take(v, [0], axis=ax)], axis=ax)
        rgi = RegularGridInterpolator(axes_nodes, v, method="linear", bounds_error=False, fill_value=None)
        best = np.full(grid.states, -np.inf if maximize else np.inf)
        for u in range(system.n_controls):
            vu = rgi(nxt[u])
            vu = np.where(adm_nodes[:, u], vu, best)
            best = np.maximum(best, vu) if maximize else np.minimum(best, vu)
        moved = adm_nodes.any(axis=1)
        values[k] = np.where(moved, np.minimum(l, best), l).astype(np.float32)
    return values, time.perf_counter() - t0, _cpu_s() - c0


# ---- measurements ------------------------------------------------------------------------------------
def _rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux: kB


def _cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def _numba_info() -> dict:
    import numba

    from reach import kernels

    hits = sum(sum(f.stats.cache_hits.values()) for f in (kernels.backup, kernels.estimate_stencils))
    misses = sum(sum(f.stats.cache_misses.values()) for f in (kernels.backup, kernels.estimate_stencils))
    try:
        layer = numba.threading_layer()
    except ValueError:
        layer = None
    return {"numba_cache_hits": hits, "numba_cache_misses": misses, "numba_threads": numba.get_num_threads(),
            "threading_layer": layer}


def child(shape, steps, delta: float = DELTA) -> dict:
    """One solve in this (fresh) process: time of the first ``reach.solve`` and peak RSS."""
    t0 = time.perf_counter()
    import reach

    system, grid, query = workload(shape, delta)
    t1 = time.perf_counter()
    sol = reach.solve(system, grid, query, steps)
    t2 = time.perf_counter()
    return {"import_and_setup_s": t1 - t0, "solve_s": t2 - t1, "loop_s": sol.stats.solve_s,
            "precompute_s": sol.stats.precompute_s, "states": grid.states, "backups": sol.stats.backups,
            "peak_rss_mb": _rss_mb(), **_numba_info()}


def child_three_way(quick: bool) -> dict:
    """The ``highway-3way`` 5-D solve (x, y, heading, two log-odds) of one goal by the compact
    solver with the preset's scheme (arrival times), warm (numba compiled, Q tables cached), in this
    process; then the generic ``reach.solve`` and the compact value scheme on a small 5-D grid (both fit
    in memory there) for a same-run ratio, and the arrival scheme's time over the value scheme's there."""
    import reach
    from reach.compact import solve_compact
    from reach.scenarios.intersection import build_model

    kw = dict(n_xy=(21, 23), n_heading=36, n_belief=11, steps=20, q_n_xy=None, q_n_heading=None) if quick else {}
    from reach.scenarios.intersection_3way import SCHEMES

    m = build_model("highway-3way", **kw)
    q = m.query(0, "max")
    scheme = SCHEMES[m.config.solver]
    solve_compact(m.system, m.grid, q, 2, scheme=scheme)  # compile (or load numba's cache)
    t0 = time.perf_counter()
    sol = solve_compact(m.system, m.grid, q, m.config.steps, scheme=scheme)
    wall = time.perf_counter() - t0
    out = {"grid_shape": list(m.grid.shape), "states": int(m.grid.states), "steps": m.config.steps, "scheme": scheme,
           "solve_s_warm": wall, "backup_loop_s_warm": sol.stats.solve_s, "backups": sol.stats.backups,
           "backups_per_s": sol.stats.backups / sol.stats.solve_s, "peak_rss_mb": _rss_mb(),
           "hit_map_mb": sol.hit.nbytes / 2**20, "float32_all_layers_mb": 4 * (m.config.steps + 1) * m.grid.states / 2**20}
    small = build_model("highway-3way", n_xy=(21, 23), n_heading=36, n_belief=11, steps=12, q_n_xy=None, q_n_heading=None)
    qs = small.query(0, "max")
    reach.solve(small.system, small.grid, qs, 2)
    solve_compact(small.system, small.grid, qs, 2, clamp="box")
    t0 = time.perf_counter()
    gen = reach.solve(small.system, small.grid, qs, 12)
    t_gen = time.perf_counter() - t0
    t0 = time.perf_counter()
    com = solve_compact(small.system, small.grid, qs, 12, clamp="box")
    t_com = time.perf_counter() - t0
    solve_compact(small.system, small.grid, qs, 2, scheme="arrival")
    t0 = time.perf_counter()
    solve_compact(small.system, small.grid, qs, 12, scheme="arrival")
    out["small_arrival_over_value_time"] = (time.perf_counter() - t0) / t_com
    k = reach.kernels.first_hit(gen.values, 0.0)
    out["small_grid_shape"] = list(small.grid.shape)
    out["small_generic_solve_s"] = t_gen
    out["small_compact_solve_s"] = t_com
    out["speedup_vs_generic"] = t_gen / t_com
    out["small_first_hit_agreement"] = float(np.mean(np.where(k < 0, 255, k) == com.hit))
    return out


def run_child(shape, steps, cache_dir=None, delta: float = DELTA) -> dict:
    """Run :func:`child` in a fresh interpreter (``cache_dir``: its ``NUMBA_CACHE_DIR``)."""
    env = dict(os.environ) if cache_dir is None else dict(os.environ, NUMBA_CACHE_DIR=cache_dir)
    cmd = [sys.executable, os.path.abspath(__file__), "--child", ",".join(map(str, shape)), "--steps", str(steps),
           "--delta", repr(delta)]
    res = subprocess.run(cmd, env=env, capture_output=True, text=True, check=False)
    if res.returncode != 0:
        raise RuntimeError(f"benchmark child failed ({res.returncode}):\n{res.stderr[-4000:]}")
    return json.loads(res.stdout.strip().splitlines()[-1])


def _args(argv):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small grids and few repeats (a smoke run, seconds)")
    ap.add_argument("--json-out", help="also write the JSON object to this file")
    ap.add_argument("--shape", help="grid shape n_x,n_y,n_heading,n_belief (default 41,41,30,20)")
    ap.add_argument("--big-shape", help="shape of the peak-RSS run (default 71,71,50,20 = 5.04 M states)")
    ap.add_argument("--no-big", action="store_true", help="skip the big peak-RSS run")
    ap.add_argument("--steps", type=int, default=STEPS)
    ap.add_argument("--repeats", type=int, default=None, help="warm repeats (default 7, quick 3)")
    ap.add_argument("--baseline-steps", type=int, default=None,
                    help="steps the scipy baseline solves (default 2, quick 2); its rate is per backup")
    ap.add_argument("--no-three-way", action="store_true", help="skip the highway-3way 5-D case (key three_way)")
    ap.add_argument("--workload", choices=["informative", "original"], default="informative",
                    help=f"admissible controls P(u|x;g0) >= {DELTA} (informative: the worst-case TTL is finite at "
                         f"most nodes) or >= {DELTA_ORIGINAL} (original: the target set hardly grows)")
    ap.add_argument("--peer", choices=["hj"], default=None,
                    help="also solve with a peer on the same grid (optional; needs the peer installed): hj = "
                         "hj_reachability + jax, see peer_hj.py (keys peer_*, speedup_vs_peer*)")
    ap.add_argument("--child", help=argparse.SUPPRESS)
    ap.add_argument("--delta", type=float, default=DELTA, help=argparse.SUPPRESS)
    ap.add_argument("--child-three-way", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.peer == "hj" and importlib.util.find_spec("hj_reachability") is None:
        ap.error("--peer hj needs the hj_reachability package (and jax); it is not a dependency of this project")
    return args


def _cold(out: dict, shape, steps, delta: float) -> None:
    """Fresh processes, first with an empty numba cache (compiles), then with the cache it wrote."""
    with tempfile.TemporaryDirectory(prefix="reach-bench-numba-") as cache_dir:
        cold = run_child(shape, steps, cache_dir, delta)
        cached = run_child(shape, steps, cache_dir, delta)
    out["solve_s_cold"] = cold["solve_s"]
    out["solve_s_cold_compile"] = cold["solve_s"]
    out["solve_s_cold_cached"] = cached["solve_s"]
    out["numba_cache_cold_process"] = {"hits": cold["numba_cache_hits"], "misses": cold["numba_cache_misses"]}
    out["numba_cache_second_process"] = {"hits": cached["numba_cache_hits"], "misses": cached["numba_cache_misses"]}
    out["import_s_cold_cached"] = cached["import_and_setup_s"]
    out["peak_rss_mb"] = cached["peak_rss_mb"]


def _warm(out: dict, system, grid, query, steps: int, repeats: int):
    """This process, after one solve: medians of ``repeats`` solves, and the loop on one thread."""
    import numba
    import reach

    sol = reach.solve(system, grid, query, steps)
    walls, loops, pres, loop_cpu = [], [], [], []
    cpu0 = _cpu_s()
    for _ in range(repeats):
        c1 = _cpu_s()
        t0 = time.perf_counter()
        sol = reach.solve(system, grid, query, steps)
        walls.append(time.perf_counter() - t0)
        loops.append(sol.stats.solve_s)
        loop_cpu.append(_cpu_s() - c1)
        pres.append(sol.stats.precompute_s)
    backups = sol.stats.backups
    out["admissible_fraction"] = backups / (steps * grid.states * system.n_controls)
    out["backups"] = backups
    out["solve_s_warm"] = float(np.median(walls))
    out["solve_s_warm_min"] = float(np.min(walls))
    out["precompute_s_warm"] = float(np.median(pres))
    out["backup_loop_s_warm"] = float(np.median(loops))
    out["backups_per_s"] = backups / out["backup_loop_s_warm"]
    out["backups_per_s_incl_precompute"] = backups / out["solve_s_warm"]
    out["repeats"] = repeats
    out["cpu_s_per_wall_s_warm"] = (_cpu_s() - cpu0) / float(np.sum(walls))  # 2.0 = both cores ours
    out["backups_per_cpu_s_incl_precompute"] = backups / float(np.median(loop_cpu))
    # the same backups on one thread (how much the second core adds on this machine right now)
    tr = reach.build_transitions(system, grid)
    threads = numba.get_num_threads()
    numba.set_num_threads(1)
    one = [reach.solve(system, grid, query, steps, transitions=tr).stats.solve_s for _ in range(max(2, repeats // 2))]
    numba.set_num_threads(threads)
    out["backups_per_s_1_thread"] = backups / float(np.median(one))
    return sol


def _informativeness(out: dict, sol, grid) -> None:
    """How much the answer says: share of nodes whose value the backups changed, and the worst-case TTL
    (first step whose value is <= 0, i.e. the target is reached) over the nodes."""
    from reach import kernels

    k = kernels.first_hit(np.asarray(sol.values, dtype=np.float64), 0.0)
    steps = sol.values.shape[0] - 1
    finite = k >= 0
    out["value_changed_share"] = float(np.mean(sol.values[-1] != sol.values[0]))
    out["ttl_finite_share"] = float(np.mean(finite))
    out["ttl_in_target_share"] = float(np.mean(k == 0))
    out["ttl_finite_share_outside_target"] = float(np.sum(k > 0) / max(int(np.sum(k != 0)), 1))
    out["ttl_steps_histogram"] = np.bincount(k[finite], minlength=steps + 1).tolist()  # index = steps; then inf
    out["ttl_inf_nodes"] = int(np.sum(~finite))
    out["ttl_steps_quantiles_finite_outside_target"] = (
        {q: float(np.percentile(k[k > 0], q)) for q in (10, 50, 90)} if np.any(k > 0) else None)


def _baseline(out: dict, system, grid, query, sol, steps: int, b_steps: int) -> None:
    """The scipy baseline on the same grid, fewer steps; compared per backup."""
    backups = out["backups"]
    bvals, b_s, b_cpu = baseline_solve(system, grid, query, b_steps)
    b_backups = backups * b_steps / steps
    out["baseline"] = "numpy + scipy.interpolate.RegularGridInterpolator (linear, 4D, exact next states precomputed)"
    out["baseline_steps"] = b_steps
    out["baseline_extrapolated"] = (f"baseline solved {b_steps} of {steps} steps; its rate is per backup and "
                                    f"baseline_solve_s_extrapolated = its time x {steps}/{b_steps}")
    out["baseline_solve_s_extrapolated"] = b_s * steps / b_steps
    out["baseline_backups_per_s"] = b_backups / b_s
    out["speedup_vs_baseline"] = out["backups_per_s"] / out["baseline_backups_per_s"]
    out["speedup_vs_baseline_incl_precompute"] = out["backups_per_s_incl_precompute"] / out["baseline_backups_per_s"]
    # per CPU second (less sensitive to how much of the shared machine each phase got): the engine's
    # CPU includes its precompute; the baseline's only its steps
    out["baseline_backups_per_cpu_s"] = b_backups / b_cpu
    out["speedup_vs_baseline_per_cpu_s_incl_precompute"] = out["backups_per_cpu_s_incl_precompute"] / out["baseline_backups_per_cpu_s"]
    out["max_abs_diff_vs_baseline"] = float(np.max(np.abs(bvals - sol.values[: b_steps + 1])))
    out["max_abs_value"] = float(np.max(np.abs(sol.values[: b_steps + 1])))


def _big_and_three_way(out: dict, args, big, steps: int, delta: float) -> None:
    if not args.no_big:  # big run: its own process, so peak RSS is its own (numba cache already warm)
        bigres = run_child(big, steps, delta=delta)
        out["big_grid_shape"] = list(big)
        out["big_states"] = bigres["states"]
        out["big_peak_rss_mb"] = bigres["peak_rss_mb"]
        out["big_solve_s_cold_cached"] = bigres["solve_s"]
        out["big_backups_per_s"] = bigres["backups"] / bigres["loop_s"]

    if not args.no_three_way:  # its own process (peak RSS of the 5-D solve alone)
        cmd = [sys.executable, __file__, "--child-three-way"] + (["--quick"] if args.quick else [])
        res = subprocess.run(cmd, capture_output=True, text=True, check=True)
        tw = json.loads(res.stdout.strip().splitlines()[-1])
        out["three_way"] = {k: tw[k] for k in ("states", "solve_s_warm", "peak_rss_mb", "backups_per_s")}
        out["three_way_detail"] = tw


def main(argv=None) -> dict:
    args = _args(argv)
    if args.child_three_way:
        print(json.dumps(child_three_way(args.quick)))
        return {}
    if args.child:
        print(json.dumps(child(tuple(int(s) for s in args.child.split(",")), args.steps, args.delta)))
        return {}
    import numba

    shape = tuple(int(s) for s in args.shape.split(",")) if args.shape else (QUICK_SHAPE if args.quick else SHAPE)
    big = tuple(int(s) for s in args.big_shape.split(",")) if args.big_shape else (
        QUICK_BIG_SHAPE if args.quick else BIG_SHAPE)
    repeats = args.repeats or (3 if args.quick else 7)
    steps = args.steps
    delta = DELTA if args.workload == "informative" else DELTA_ORIGINAL
    out = {"grid_shape": list(shape), "states": int(np.prod(shape)), "controls": 3, "steps": steps,
           "workload": f"{args.workload}: Dubins (x, y bounded, heading periodic) + log-odds Bayes belief over 2 "
                       f"goals, Boltzmann likelihood, strategy max over {{u: P(u|x;g0) >= {delta}}}, multilinear"}
    load0 = os.getloadavg()[0]
    _cold(out, shape, steps, delta)
    system, grid, query = workload(shape, delta)
    sol = _warm(out, system, grid, query, steps, repeats)
    _informativeness(out, sol, grid)
    _baseline(out, system, grid, query, sol, steps, min(steps, args.baseline_steps or 2))
    if args.peer == "hj":  # experiments/benchmarks/peer_hj.py: hj_reachability in its own process
        here = os.path.dirname(os.path.abspath(__file__))
        spec = importlib.util.spec_from_file_location("peer_hj", os.path.join(here, "peer_hj.py"))
        peer_hj = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(peer_hj)
        peer_hj.add_to(out, shape, steps, delta, sol.values)
    del sol
    _big_and_three_way(out, args, big, steps, delta)
    out["targets"] = {"backups_per_s >= 60e6": out["backups_per_s"] >= 60e6,
                      "speedup_vs_baseline >= 30": out["speedup_vs_baseline"] >= 30,
                      "big_peak_rss_mb < 2048": (out.get("big_peak_rss_mb", np.inf) < 2048) if not args.no_big else None}
    out["machine"] = {"cpus": os.cpu_count(), "numba_threads": numba.get_num_threads(),
                      "threading_layer": _numba_info()["threading_layer"], "numba": numba.__version__,
                      "numpy": np.__version__, "python": platform.python_version(),
                      "OMP_WAIT_POLICY": os.environ.get("OMP_WAIT_POLICY"),
                      "loadavg_1min_start": load0, "loadavg_1min_end": os.getloadavg()[0]}
    text = json.dumps(out, indent=1)
    print(text)
    if args.json_out:
        with open(args.json_out, "w") as fh:
            fh.write(text + "\n")
    return out


if __name__ == "__main__":
    main()
