"""Same-run peer of ``reach_bench.py``: the benchmark's workload solved by hj_reachability (``--peer hj``).

hj_reachability (JAX) is NOT a dependency of this project; this module imports it only inside the
child process it starts. The peer solves the continuous-time Hamilton-Jacobi PDE of the same problem on
the SAME grid (same bounds and node counts, heading periodic; hj's
``Grid.from_lattice_parameters_and_boundary_conditions`` places exactly reach's nodes) for the same
horizon in seconds (``steps * dt``):

* dynamics: the Dubins kinematics ``(v cos h, v sin h, omega_u)`` and, for the log-odds coordinate, the
  benchmark's discrete Bayes update divided by dt, ``(log P(u|x;g0) - log P(u|x;g1)) / dt``;
* controls: the discrete admissible set ``{u : P(u|x;g0) >= delta}`` (the most likely control where it is
  empty, as reach's ``on_empty="most-likely"``). hj's ``ControlAndDisturbanceAffineDynamics`` needs a box;
  :class:`LikelyControlsDubins` is a plain ``hj.Dynamics`` whose optimal control is, per grid point, the
  admissible control maximising ``grad V . f`` (the human avoids the target, as reach's ``max``);
* target: reach's own ``l`` (``logit(confidence) - log-odds``, <= 0 where b(g0) >= confidence) on the nodes;
* a backward reachable tube (``hamiltonian_postprocessor=backwards_reachable_tube``), from t = 0 to
  ``-steps * dt``, with ``SolverSettings`` at its cheapest setting (first-order upwind, forward Euler =
  ``with_accuracy("low")``) and at its default (WENO5 + TVD-RK3), global Lax-Friedrichs, CFL 0.75.

Timing: per setting one call over a negligible horizon first (JAX traces and XLA compiles; the horizon is
a traced argument, so the full-horizon call that follows reuses the compiled program), then the timed
full-horizon call(s). The peer runs in its own process (its peak RSS is its own) on one core: XLA flags
:data:`XLA_FLAGS_1_THREAD` and, as XLA's CPU runtime still used a second thread under them, the
process pinned to one CPU (``os.sched_setaffinity``). Agreement with reach: the share of nodes where
"inside hj's tube" (final value <= 0) equals "reach's worst-case TTL is finite within the horizon" --
different discretisations (continuous-time PDE vs the discrete-time recurrence), so it is reported,
not asserted.

    python experiments/benchmarks/peer_hj.py --shape 21,21,16,12 --steps 20 --delta 0.3 --out v.npz  # the child
"""
from __future__ import annotations

import argparse
import importlib.util
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
XLA_FLAGS_1_THREAD = "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"
SETTINGS = ("cheapest", "default")
_TINY32 = 1e-30  # float32 floor of a likelihood before its log (reach uses 1e-300 in float64; P >= 0.05 here)


def available() -> bool:
    return importlib.util.find_spec("hj_reachability") is not None


def _bench():
    spec = importlib.util.spec_from_file_location("reach_bench_for_peer", HERE / "reach_bench.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux: kB


def _cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


# ---- the peer (runs in the child; imports jax) ------------------------------------------------------
def make_dynamics(bench, dt: float, delta: float):
    """The workload's continuous-time dynamics over (x, y, heading, log-odds) with the discrete
    admissible control set, as an ``hj.Dynamics``."""
    import hj_reachability as hj
    import jax.numpy as jnp

    omega = jnp.array([-bench.OMEGA, 0.0, bench.OMEGA])
    goals = jnp.asarray(bench.GOALS)

    class LikelyControlsDubins(hj.Dynamics):
        """Controls: indices of the turn rates; admissible: P(u|x;g0) >= delta (else the most likely)."""

        def __init__(self):
            super().__init__("max", "min", hj.sets.Box(jnp.array([-bench.OMEGA]), jnp.array([bench.OMEGA])),
                             hj.sets.Box(jnp.zeros(1), jnp.zeros(1)))

        def rates(self, state):
            """``(f (3 controls, 4), admissible (3,))`` at one state."""
            x, y, h = state[0], state[1], state[2]
            heading = h + omega * dt
            px = x + bench.LOOKAHEAD * jnp.cos(heading)
            py = y + bench.LOOKAHEAD * jnp.sin(heading)
            q = -jnp.hypot(px[:, None] - goals[None, :, 0], py[:, None] - goals[None, :, 1])  # (u, g)
            p = jnp.exp(bench.BETA * (q - q.max(axis=0, keepdims=True)))
            p = p / p.sum(axis=0, keepdims=True)  # P(u | x; g), normalised over the controls
            lp = jnp.log(jnp.maximum(p, _TINY32))
            ones = jnp.ones(3)
            f = jnp.stack([bench.SPEED * jnp.cos(h) * ones, bench.SPEED * jnp.sin(h) * ones, omega,
                           (lp[:, 0] - lp[:, 1]) / dt], axis=1)
            adm = p[:, 0] >= delta
            adm = jnp.where(jnp.any(adm), adm, jnp.arange(3) == jnp.argmax(p[:, 0]))
            return f, adm

        def __call__(self, state, control, disturbance, time):
            return self.rates(state)[0][control]

        def optimal_control_and_disturbance(self, state, time, grad_value):
            f, adm = self.rates(state)
            h = jnp.where(adm, f @ grad_value, -jnp.inf)
            return jnp.argmax(h), jnp.zeros(1)

        def partial_max_magnitudes(self, state, time, value, grad_value_box):
            f, adm = self.rates(state)
            return jnp.max(jnp.where(adm[:, None], jnp.abs(f), 0.0), axis=0)

    return LikelyControlsDubins()


def solver_settings(name: str):
    import hj_reachability as hj

    post = hj.solver.backwards_reachable_tube
    if name == "cheapest":  # first-order upwind + forward Euler
        return hj.SolverSettings.with_accuracy("low", hamiltonian_postprocessor=post)
    if name == "default":  # WENO5 + TVD-RK3 (the SolverSettings defaults)
        return hj.SolverSettings(hamiltonian_postprocessor=post)
    raise ValueError(name)


def peer_solve(shape, steps: int, delta: float, settings=SETTINGS, repeats: int = 1) -> tuple[dict, dict]:
    """In this process: ``(timings, {setting: final value (shape,) float32})``."""
    t0 = time.perf_counter()
    import jax
    import jax.numpy as jnp
    import hj_reachability as hj
    import_s = time.perf_counter() - t0

    bench = _bench()
    system, grid, query = bench.workload(shape, delta)
    horizon = steps * system.dt
    lo = np.array([a.lo for a in grid.axes])
    hi = np.array([a.hi for a in grid.axes])
    periodic = tuple(k for k, a in enumerate(grid.axes) if a.periodic)
    hgrid = hj.Grid.from_lattice_parameters_and_boundary_conditions(hj.sets.Box(lo, hi), tuple(shape),
                                                                    periodic_dims=periodic)
    for a, cv in zip(grid.axes, hgrid.coordinate_vectors):  # the same nodes
        if not np.allclose(np.asarray(cv), a.nodes, atol=1e-5 * (a.hi - a.lo)):
            raise RuntimeError(f"hj grid axis {a.name} differs from reach's")
    l = np.asarray(query.target(grid.points(), system), dtype=np.float64).reshape(grid.shape)
    dyn = make_dynamics(bench, system.dt, delta)
    v0 = jnp.asarray(l, dtype=jnp.float32)
    times = jnp.array([0.0, -horizon])
    times_warmup = jnp.array([0.0, -horizon * 1e-6])  # one CFL step at most: compiles the same program
    res = {"peer": f"hj_reachability {hj.__version__}", "peer_jax": jax.__version__, "peer_import_s": import_s,
           "peer_horizon_s": horizon, "peer_dt_reach_s": system.dt, "peer_states": int(np.prod(shape)),
           "peer_xla_flags": os.environ.get("XLA_FLAGS"), "peer_devices": [str(d) for d in jax.devices()]}
    finals = {}
    for name in settings:
        ss = solver_settings(name)
        key = "" if name == "cheapest" else f"_{name}"
        t0 = time.perf_counter()
        hj.solve(ss, dyn, hgrid, times_warmup, v0, progress_bar=False).block_until_ready()
        res[f"peer_compile_s{key}"] = time.perf_counter() - t0
        walls, cpus = [], []
        for _ in range(repeats):
            c0, t0 = _cpu_s(), time.perf_counter()
            v = hj.solve(ss, dyn, hgrid, times, v0, progress_bar=False).block_until_ready()
            walls.append(time.perf_counter() - t0)
            cpus.append(_cpu_s() - c0)
        res[f"peer_solve_s{key}"] = float(np.median(walls))
        res[f"peer_cpu_s{key}"] = float(np.median(cpus))
        res[f"peer_cpu_s_per_wall_s{key}"] = float(np.sum(cpus) / np.sum(walls))
        final = np.asarray(v[-1], dtype=np.float32)
        if not np.all(np.isfinite(final)):
            raise RuntimeError(f"hj_reachability ({name}): non-finite values")
        finals[name] = final
    res["peer_peak_rss_mb"] = _rss_mb()
    return res, finals


# ---- the parent side (no jax) ----------------------------------------------------------------------
def run_child(shape, steps: int, delta: float, settings=SETTINGS, repeats: int = 1) -> tuple[dict, dict]:
    """:func:`peer_solve` in a fresh interpreter (the same one), XLA on one thread."""
    env = dict(os.environ)
    flags = env.get("XLA_FLAGS", "")
    env["XLA_FLAGS"] = flags if XLA_FLAGS_1_THREAD in flags else (flags + " " + XLA_FLAGS_1_THREAD).strip()
    env.setdefault("JAX_PLATFORMS", "cpu")
    src = str(HERE.parents[1] / "src")  # this checkout's reach, whatever the interpreter has installed
    env["PYTHONPATH"] = os.pathsep.join([src] + ([env["PYTHONPATH"]] if env.get("PYTHONPATH") else []))
    with tempfile.TemporaryDirectory(prefix="reach-bench-hj-") as tmp:
        npz = os.path.join(tmp, "values.npz")
        cmd = [sys.executable, str(HERE / "peer_hj.py"), "--shape", ",".join(map(str, shape)), "--steps", str(steps),
               "--delta", repr(delta), "--settings", ",".join(settings), "--repeats", str(repeats), "--out", npz]
        r = subprocess.run(cmd, env=env, capture_output=True, text=True, check=False)
        if r.returncode != 0:
            raise RuntimeError(f"hj_reachability peer failed ({r.returncode}):\n{r.stderr[-4000:]}")
        res = json.loads(r.stdout.strip().splitlines()[-1])
        with np.load(npz) as z:
            finals = {k: z[k] for k in z.files}
    return res, finals


def agreement(finals: dict, reach_values: np.ndarray, shape) -> dict:
    """Share of nodes where hj's tube membership (final value <= 0) equals reach's finite worst-case TTL."""
    from reach import kernels

    finite = (kernels.first_hit(np.asarray(reach_values, dtype=np.float64), 0.0) >= 0).reshape(shape)
    out = {}
    for name, v in finals.items():
        key = "" if name == "cheapest" else f"_{name}"
        inside = np.asarray(v).reshape(shape) <= 0.0
        out[f"peer_agreement_share{key}"] = float(np.mean(inside == finite))
        out[f"peer_tube_share{key}"] = float(np.mean(inside))
        out[f"peer_only_share{key}"] = float(np.mean(inside & ~finite))  # in hj's tube, reach's TTL infinite
        out[f"reach_only_share{key}"] = float(np.mean(finite & ~inside))
    return out


def add_to(out: dict, shape, steps: int, delta: float, reach_values: np.ndarray, settings=SETTINGS,
           repeats: int = 1) -> dict:
    """Run the peer (child process) and add its keys to the benchmark's ``out`` (needs ``solve_s_warm``)."""
    res, finals = run_child(shape, steps, delta, settings, repeats)
    out.update(res)
    out.update(agreement(finals, reach_values, shape))
    for name in settings:
        key = "" if name == "cheapest" else f"_{name}"
        out[f"speedup_vs_peer{key}"] = res[f"peer_solve_s{key}"] / out["solve_s_warm"]
        if out.get("backups_per_cpu_s_incl_precompute"):  # CPU seconds of a whole warm reach.solve (median)
            reach_cpu_s = out["backups"] / out["backups_per_cpu_s_incl_precompute"]
            out[f"speedup_vs_peer_per_cpu_s{key}"] = res[f"peer_cpu_s{key}"] / reach_cpu_s
    out["peer_detail"] = (
        "hj_reachability on the same grid and horizon (steps * dt s), continuous time: Dubins + log-odds rate "
        "(discrete Bayes update / dt), control = the admissible (P(u|x;g0) >= delta) turn rate maximising "
        "grad V . f, backward reachable tube; settings: cheapest = first-order upwind + forward Euler, default "
        "= WENO5 + TVD-RK3 (both global Lax-Friedrichs, CFL 0.75); own process pinned to one CPU (XLA single-thread flags too); "
        "peer_compile_s = first call over a negligible horizon (trace + XLA compile); peer_solve_s = full "
        "horizon, warm; speedup_vs_peer = peer_solve_s / solve_s_warm (reach on its numba threads), "
        "_per_cpu_s: the CPU seconds of each (less sensitive to how much of a shared machine each got); "
        "agreement = share of nodes where 'hj value <= 0' equals 'reach worst-case TTL finite'")
    return out


def pin_one_cpu() -> int | None:
    """Restrict this process to one CPU (XLA's CPU runtime still ran a second thread under the flags)."""
    if not hasattr(os, "sched_setaffinity"):
        return None
    cpu = max(os.sched_getaffinity(0))
    os.sched_setaffinity(0, {cpu})
    return cpu


def main(argv=None) -> None:
    cpu = pin_one_cpu()  # before jax starts its threads
    ap = argparse.ArgumentParser(description="hj_reachability peer of reach_bench.py (child process)")
    ap.add_argument("--shape", required=True)
    ap.add_argument("--steps", type=int, required=True)
    ap.add_argument("--delta", type=float, required=True)
    ap.add_argument("--settings", default=",".join(SETTINGS))
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--out", required=True, help="npz of the final values, one array per setting")
    a = ap.parse_args(argv)
    res, finals = peer_solve(tuple(int(s) for s in a.shape.split(",")), a.steps, a.delta,
                             tuple(a.settings.split(",")), a.repeats)
    res["peer_cpu_affinity"] = None if cpu is None else [cpu]
    np.savez(a.out, **finals)
    print(json.dumps(res))


if __name__ == "__main__":
    main()
