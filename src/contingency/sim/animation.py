"""Animation of an episode: the scene (road, cars, the shared segment and branch plans, the human
predictions) beside the belief over time, drawn with matplotlib (Agg, no display) and saved as a GIF.

Frame: highway-env intersection frame, drawn with y pointing down as on highway-env's screen.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from contingency.road.footprints import footprint

__all__ = ["render_scene", "render_multi_scene", "write_gif", "write_multi_gif"]

VIEW_M = 28.0  # half width of the scene view (m)
GOAL_COLOURS = {"straight": "tab:blue", "left": "tab:orange", "right": "tab:green"}


def _road_polygons(network) -> list[np.ndarray]:
    polys = []
    for _from, tos in network.graph.items():
        for _to, lanes in tos.items():
            for lane in lanes:
                s = np.linspace(0.0, lane.length, max(2, int(lane.length / 1.0)))
                w = lane.width_at(0.0) / 2
                left = np.array([lane.position(si, -w) for si in s])
                right = np.array([lane.position(si, w) for si in s])
                polys.append(np.vstack([left, right[::-1]]))
    return polys


def _draw_road(ax, world) -> None:
    import matplotlib.patches as mpatches  # late: a heavy library, loaded only when a figure is drawn

    if not hasattr(world, "_road_polys_cache"):
        world._road_polys_cache = _road_polygons(world.network)
    for poly in world._road_polys_cache:
        ax.add_patch(mpatches.Polygon(poly, closed=True, facecolor="0.82", edgecolor="none", zorder=0))
    ax.plot(*world.goal, marker="*", color="tab:green", markersize=12, zorder=2)


def _frame_axes(ax) -> None:
    ax.set_xlim(-VIEW_M, VIEW_M)
    ax.set_ylim(VIEW_M, -VIEW_M)  # y down, as on highway-env's screen
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])


def _draw_scene(ax, world, robot: np.ndarray, human: np.ndarray, plan: Any = None) -> None:
    import matplotlib.patches as mpatches  # late: a heavy library, loaded only when a figure is drawn

    _draw_road(ax, world)
    if plan is not None:
        sh = np.asarray(plan.shared.states)
        for name, br in plan.branches.items():
            st = np.asarray(br.states)
            ax.plot(st[:, 0], st[:, 1], "--", color=GOAL_COLOURS.get(name, "k"), lw=1.5, zorder=3,
                    label=f"branch {name}")
        ax.plot(sh[:, 0], sh[:, 1], "-", color="tab:green", lw=3, zorder=4, label="shared segment")
        for name, pred in (plan.predictions or {}).items():
            pr = np.asarray(pred)
            ax.plot(pr[:, 0], pr[:, 1], ":", color=GOAL_COLOURS.get(name, "k"), lw=2, zorder=3,
                    label=f"human if {name}")
    for pose, colour, label in ((robot[:3], "tab:green", "robot"), (human[:3], "tab:red", "human")):
        ax.add_patch(mpatches.Polygon(footprint(*pose), closed=True, facecolor=colour, edgecolor="k",
                                      alpha=0.9, zorder=5, label=label))
    _frame_axes(ax)


HUMAN_COLOURS = ("tab:red", "tab:purple", "tab:brown")  # humans 0, 1, 2 of a several-human scene


def _draw_multi_scene(ax, world, robot: np.ndarray, humans: np.ndarray, plan: Any = None) -> None:
    """Several humans: every leaf of the nested tree (dashed; the controls all leaves still share, thick), each
    human's predictions per kept goal (dotted, in the human's colour), the cars."""
    import matplotlib.patches as mpatches  # late: a heavy library, loaded only when a figure is drawn

    _draw_road(ax, world)
    if plan is not None:
        states = np.asarray(plan.states)
        for l, name in enumerate(plan.names):
            ax.plot(states[l, :, 0], states[l, :, 1], "--", lw=1.2, zorder=3, color=f"C{l % 10}", label=f"leaf {name}")
        k = int(min(plan.tree.steps))  # every leaf shares the first min_i k_i controls: the same states
        ax.plot(states[0, :k + 1, 0], states[0, :k + 1, 1], "-", color="tab:green", lw=3, zorder=4,
                label="shared by every leaf")
        for i, preds in enumerate(plan.predictions):
            for goal, pred in preds.items():
                pr = np.asarray(pred)
                ax.plot(pr[:, 0], pr[:, 1], ":", color=HUMAN_COLOURS[i % len(HUMAN_COLOURS)], lw=1.5, zorder=3)
    ax.add_patch(mpatches.Polygon(footprint(*robot[:3]), closed=True, facecolor="tab:green", edgecolor="k",
                                  alpha=0.9, zorder=5, label="robot"))
    for i, pose in enumerate(np.asarray(humans)):
        ax.add_patch(mpatches.Polygon(footprint(*pose[:3]), closed=True, facecolor=HUMAN_COLOURS[i % len(HUMAN_COLOURS)],
                                      edgecolor="k", alpha=0.9, zorder=5, label=f"human {i}"))
    _frame_axes(ax)


def _draw_belief(ax, times: Sequence[float], beliefs: Sequence[float], t_now: float, duration: float,
                 confidence: float | None, goal: str | None) -> None:
    t = np.asarray(times)
    b = np.asarray(beliefs)
    m = t <= t_now + 1e-9
    ax.plot(t[m], b[m], color=GOAL_COLOURS["straight"], lw=2, label='b("straight")')
    ax.plot(t[m], 1 - b[m], color=GOAL_COLOURS["left"], lw=2, label='b("left")')
    if confidence is not None:
        ax.axhline(confidence, color="k", ls=":", lw=1, label=f"confidence {confidence:g}")
    ax.set_xlim(0, max(duration, 1e-6))
    ax.set_ylim(-0.02, 1.02)
    ax.set_xlabel("time (s)")
    ax.set_title(f"belief (true goal: {goal})" if goal else "belief")
    ax.legend(loc="lower left", fontsize=7)


def render_scene(world, belief: np.ndarray | None = None, plan: Any = None, dpi: int = 80) -> np.ndarray:
    """RGB image (H, W, 3) uint8 of the world's current scene (and the belief as a bar, if given)."""
    import matplotlib  # late: a heavy library, loaded only when a figure is drawn

    matplotlib.use("Agg", force=False)
    from matplotlib.figure import Figure

    fig = Figure(figsize=(5, 5), dpi=dpi)
    ax = fig.add_subplot(1, 1, 1)
    _draw_scene(ax, world, world.robot_state, world.human_state, plan)
    if belief is not None:
        ax.set_title(f't = {world.time_s:.1f} s   b("straight") = {float(belief[0]):.2f}')
    return _to_rgb(fig)


def render_multi_scene(world, beliefs: Sequence[np.ndarray] = (), plan: Any = None, dpi: int = 80) -> np.ndarray:
    """RGB image (H, W, 3) uint8 of a several-human world's scene (``beliefs``: each human's, its first goal's
    probability in the title; ``plan``: a nested tree plan to draw)."""
    import matplotlib  # late: a heavy library, loaded only when a figure is drawn

    matplotlib.use("Agg", force=False)
    from matplotlib.figure import Figure

    fig = Figure(figsize=(5, 5), dpi=dpi)
    ax = fig.add_subplot(1, 1, 1)
    _draw_multi_scene(ax, world, world.robot_state, world.human_states, plan)
    b = "  ".join(f"b{i} = {float(np.asarray(v)[0]):.2f}" for i, v in enumerate(beliefs))
    ax.set_title(f"t = {world.time_s:.1f} s   {b}".rstrip(), fontsize=9)
    return _to_rgb(fig)


def _to_rgb(fig) -> np.ndarray:
    from matplotlib.backends.backend_agg import FigureCanvasAgg  # late: a heavy library, loaded only when a figure is drawn

    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    return np.asarray(canvas.buffer_rgba())[..., :3].copy()


def _save_gif(path: str, images: list[np.ndarray], fps: int) -> str:
    """``images`` as an animated GIF at ``path``, through a temporary file and a rename (as every output): a
    write that fails (ulimit -f, a full disk) leaves no truncated GIF, and its error names the file."""
    import imageio.v2 as imageio  # late: heavy libraries, loaded only when a GIF is written

    final = Path(path)
    tmp = final.with_name(f".{final.stem}.{os.getpid()}.tmp.gif")
    try:
        imageio.mimsave(tmp, images, duration=1.0 / fps, loop=0)
        os.replace(tmp, final)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        if exc.filename:
            raise
        raise OSError(exc.errno, exc.strerror or str(exc), str(final)) from exc
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


def _check_frames(frames: list, fps: int) -> None:
    if not frames:
        raise ValueError("frames must not be empty")
    if not (isinstance(fps, int) and 1 <= fps <= 60):
        raise ValueError(f"fps must be an integer in [1, 60], got {fps!r}")


def _animate(path: str, frames: list[dict], fps: int, dpi: int, draw_scene, draw_belief, legend_size: int) -> str:
    """The GIF of ``frames`` (checked by the caller): per frame the scene (``draw_scene(ax, n, frame)``, then its time and legend)
    beside the belief panel (``draw_belief(ax, frame)``)."""
    from matplotlib.figure import Figure  # late: a heavy library, loaded only when a GIF is written

    images = []
    for n, fr in enumerate(frames):
        fig = Figure(figsize=(9, 4.5), dpi=dpi)
        ax_scene = fig.add_axes([0.01, 0.02, 0.5, 0.9])
        ax_b = fig.add_axes([0.6, 0.14, 0.37, 0.75])
        draw_scene(ax_scene, n, fr)
        ax_scene.set_title(f"t = {fr['time_s']:.1f} s")
        handles, labels = ax_scene.get_legend_handles_labels()
        if handles:
            ax_scene.legend(handles, labels, loc="upper right", fontsize=legend_size)
        draw_belief(ax_b, fr)
        images.append(_to_rgb(fig))
    return _save_gif(path, images, fps)


def write_multi_gif(path: str, frames: list[dict], world, beliefs: tuple[Sequence[float], Sequence[Sequence[float]]],
                    goal_names: Sequence[Sequence[str]], true_goals: Sequence[str] = (), confidence: float | None = 0.9,
                    fps: int = 10, dpi: int = 70) -> str:
    """An animated GIF of a several-human episode: ``frames`` (dicts with time_s, robot (4,), humans (H, 3), plan
    (a nested :class:`~contingency.multi.planner.TreePlan` or None)); ``beliefs`` = (times, per human the
    belief of its first goal at those times); ``goal_names[i]``: human i's goals. The scene beside each human's
    belief."""
    _check_frames(frames, fps)
    times, per_human = beliefs
    t = np.asarray(times, dtype=float)
    duration = float(t.max()) if len(t) else 0.0
    robot_xy = np.array([np.asarray(fr["robot"])[:2] for fr in frames])
    human_xy = np.array([np.asarray(fr["humans"])[:, :2] for fr in frames])  # (frames, H, 2)

    def scene(ax, n, fr):
        _draw_multi_scene(ax, world, np.asarray(fr["robot"]), np.asarray(fr["humans"]), fr.get("plan"))
        ax.plot(robot_xy[: n + 1, 0], robot_xy[: n + 1, 1], color="tab:green", lw=1, alpha=0.6, zorder=2)
        for i in range(human_xy.shape[1]):
            ax.plot(human_xy[: n + 1, i, 0], human_xy[: n + 1, i, 1], lw=1, alpha=0.6, zorder=2,
                    color=HUMAN_COLOURS[i % len(HUMAN_COLOURS)])

    def belief(ax, fr):
        m = t <= fr["time_s"] + 1e-9
        for i, b in enumerate(per_human):
            true = f", true {true_goals[i]}" if i < len(true_goals) else ""
            ax.plot(t[m], np.asarray(b, dtype=float)[m], lw=2, color=HUMAN_COLOURS[i % len(HUMAN_COLOURS)],
                    label=f'human {i}: b("{goal_names[i][0]}"){true}')
        if confidence is not None:
            ax.axhline(confidence, color="k", ls=":", lw=1, label=f"confidence {confidence:g}")
            ax.axhline(1 - confidence, color="k", ls=":", lw=1)
        ax.set_xlim(0, max(duration, 1e-6))
        ax.set_ylim(-0.02, 1.02)
        ax.set_xlabel("time (s)")
        ax.set_title("belief of each human's first goal")
        ax.legend(loc="lower left", fontsize=6)

    return _animate(path, frames, fps, dpi, scene, belief, legend_size=5)


def write_gif(path: str, frames: list[dict], world, beliefs: tuple[Sequence[float], Sequence[float]],
              goal: str | None = None, confidence: float | None = 0.9, fps: int = 10, dpi: int = 70) -> str:
    """Write an animated GIF of ``frames`` (dicts with time_s, robot, human, plan, belief) to ``path``."""
    _check_frames(frames, fps)
    times, bvals = beliefs
    duration = float(max(times)) if len(times) else 0.0
    robot_xy = np.array([np.asarray(fr["robot"])[:2] for fr in frames])
    human_xy = np.array([np.asarray(fr["human"])[:2] for fr in frames])

    def scene(ax, i, fr):
        _draw_scene(ax, world, np.asarray(fr["robot"]), np.asarray(fr["human"]), fr.get("plan"))
        ax.plot(robot_xy[: i + 1, 0], robot_xy[: i + 1, 1], color="tab:green", lw=1, alpha=0.6, zorder=2)
        ax.plot(human_xy[: i + 1, 0], human_xy[: i + 1, 1], color="tab:red", lw=1, alpha=0.6, zorder=2)

    return _animate(path, frames, fps, dpi, scene,
                    lambda ax, fr: _draw_belief(ax, times, bvals, fr["time_s"], duration, confidence, goal),
                    legend_size=6)
