"""Figures (matplotlib, Agg): TTL maps and optimal trajectories of the intersection analysis."""
from __future__ import annotations

from pathlib import Path
from typing import Optional

import numpy as np


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _road(ax, model) -> None:
    c = model.config
    from .scenarios.intersection import off_road_fn

    xs = np.linspace(*c.x_range, 300)
    ys = np.linspace(*c.y_range, 300)
    X, Y = np.meshgrid(xs, ys)
    off = off_road_fn(c)(X, Y)
    ax.contourf(X, Y, off.astype(float), levels=[0.5, 1.5], colors=["0.75"], alpha=0.8)
    for g in c.goals:
        ax.plot(g.x, g.y, "*", ms=12, color="gold", mec="k")
        ax.annotate(g.name, (g.x, g.y), textcoords="offset points", xytext=(5, 5))
    ax.set_aspect("equal")
    ax.set_xlim(*c.x_range)
    ax.set_ylim(*c.y_range)
    if c.frame == "highway-env":
        ax.invert_yaxis()  # y points down on the simulator's screen
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)" + (" (down)" if c.frame == "highway-env" else ""))


def plot_intersection(model, out: Path, prior: float = 0.5, heading: Optional[float] = None, strategy: str = "max",
                      threshold: float = 0.27, confidence: float = 0.9, cache: bool = True) -> list[Path]:
    """Write ``ttl_map.png`` (TTL per goal over (x, y) at one heading and prior) and
    ``trajectories.png`` (the optimal human trajectory per true goal and b(g1) over time)."""
    plt = _plt()
    out.mkdir(parents=True, exist_ok=True)
    c = model.config
    sols = [model.solve(k, strategy, threshold, confidence, cache) for k in range(len(model.goal_names))]
    phi = c.start[2] if heading is None else heading
    gx, gy = model.grid.axes[0].nodes, model.grid.axes[1].nodes
    X, Y = np.meshgrid(gx, gy, indexing="ij")
    e0 = model.estimate(prior)
    pts = np.column_stack([X.ravel(), Y.ravel(), np.full(X.size, phi), np.tile(e0, (X.size, 1))])
    fig, axes = plt.subplots(1, len(sols) + 1, figsize=(5 * (len(sols) + 1), 4.5))
    ttls = []
    for k, (ax, sol) in enumerate(zip(axes, sols)):
        t = sol.ttl(pts).reshape(X.shape)
        ttls.append(t)
        _show_ttl(ax, X, Y, t, f"{'worst' if strategy == 'max' else 'best'}-case TTL, true goal {model.goal_names[k]}", model)
    _show_ttl(axes[-1], X, Y, np.maximum.reduce(ttls), "branch time = max over goals", model)
    fig.suptitle(f"{c.frame} frame, heading {np.degrees(phi):.0f} deg, prior b(g1) = {prior}, delta {threshold}")
    fig.tight_layout()
    f1 = out / "ttl_map.png"
    fig.savefig(f1, dpi=110)
    plt.close(fig)

    fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(11, 4.5))
    _road(ax0, model)
    z0 = model.joint_state(c.start, prior)
    for k, sol in enumerate(sols):
        tr = sol.trajectory(z0, stop_at_target=False)
        b = model.learner.to_belief(tr.states[:, 3:])[:, 0]
        ax0.plot(tr.states[:, 0], tr.states[:, 1], "-o", ms=3, label=f"true goal {model.goal_names[k]}")
        ax1.plot(tr.times_s, b, "-o", ms=3, label=f"true goal {model.goal_names[k]}")
        ttl = sol.ttl(z0[None])[0]
        if np.isfinite(ttl):
            ax1.axvline(ttl, ls=":", color=f"C{k}")
    ax1.axhline(confidence, color="k", ls="--", lw=0.8)
    ax1.axhline(1 - confidence, color="k", ls="--", lw=0.8)
    ax1.set_ylim(0, 1)
    ax1.set_xlabel("time (s)")
    ax1.set_ylabel(f"b({model.goal_names[0]})")
    ax1.set_title(("adversarial-but-legal" if strategy == "max" else "cooperative") + " human: belief")
    ax0.set_title("human trajectories")
    ax0.legend(fontsize=8)
    ax1.legend(fontsize=8)
    fig.tight_layout()
    f2 = out / "trajectories.png"
    fig.savefig(f2, dpi=110)
    plt.close(fig)
    return [f1, f2]


def _show_ttl(ax, X, Y, t, title, model) -> None:
    finite = np.where(np.isfinite(t), t, np.nan)
    m = ax.pcolormesh(X, Y, finite, shading="nearest", cmap="viridis")
    ax.figure.colorbar(m, ax=ax, label="TTL (s); blank = not within horizon")
    _road(ax, model)
    ax.plot(model.config.start[0], model.config.start[1], "rx", ms=9)
    ax.set_title(title, fontsize=9)


def plot_validation(model, results: dict, out: Path, preset: str) -> Path:
    """Grid TTL minus exact TTL (steps) at each validation sample over (x, y), one panel per goal."""
    plt = _plt()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    fig, axes = plt.subplots(1, len(results), figsize=(5.5 * len(results), 5), squeeze=False)
    for ax, (name, v) in zip(axes[0], results.items()):
        ok = v.determined
        err = v.error_steps
        sc = ax.scatter(v.z[ok, 0], v.z[ok, 1], c=np.clip(err[ok], -5, 5), cmap="coolwarm_r", vmin=-5, vmax=5, s=18,
                        edgecolors="k", linewidths=0.2)
        if (~ok).any():
            ax.scatter(v.z[~ok, 0], v.z[~ok, 1], marker="x", c="k", s=18, label="exact: over budget")
            ax.legend(loc="lower right", fontsize=8)
        bad = ok & (err <= -2)
        ax.set_title(f"{name}: grid TTL - exact TTL (steps)\noptimistic by >= 2 at {int(bad.sum())} of {int(ok.sum())}")
        ax.set_aspect("equal")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        if model.config.frame == "highway-env":
            ax.invert_yaxis()
        fig.colorbar(sc, ax=ax, label="grid TTL - exact TTL (steps; < 0 optimistic)")
    fig.tight_layout()
    path = out / f"validation_{preset}.png"
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
