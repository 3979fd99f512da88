"""The ``contingency`` command.

``contingency run``: one closed-loop episode (planner vs simulated human), its record printed as text or
as one JSON object (``--json``), optionally a GIF (``--video``); ``--execution receding|commit`` picks
replanning every control period (default) or the plan-once contingency protocol
(:mod:`contingency.episode`).
``contingency table``: the driving results table (implemented in :mod:`contingency.report.table`, imported only
when that subcommand is used).
Bad input prints ``error: ...`` (naming the valid choices) and exits with status 2, without a traceback.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from typing import Sequence

__all__ = ["main", "build_parser"]


def _add_run_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--planner", required=True, help="planner name (see `contingency run --list`)")
    p.add_argument("--goal", required=True, choices=("straight", "left", "right"),
                   help="the human's true goal (right: three hypotheses, see --goals)")
    p.add_argument("--prior", type=float, default=None,
                   help='prior b("straight"), in (0, 1) (three goals: the rest split equally); '
                        'required unless --belief is given')
    p.add_argument("--goals", choices=("straight,left", "straight,left,right"), default=None,
                   help="the hypotheses (default straight,left; straight,left,right with --goal right "
                        "or a three-number --belief)")
    p.add_argument("--belief", default=None, metavar="B1,B2[,B3]",
                   help="the full initial belief over --goals, comma-separated, each in (0, 1), summing to 1 "
                        "(instead of --prior)")
    p.add_argument("--driver", required=True, help="simulated human driver name")
    p.add_argument("--seed", required=True, type=int, help="episode seed (integer >= 0)")
    p.add_argument("--robot-speed", type=float, default=6.0, help="robot initial speed, m/s (default 6)")
    p.add_argument("--human-speed", type=float, default=None, help="human speed, m/s (default: the model's)")
    p.add_argument("--duration", type=float, default=8.0, help="episode length limit, s (default 8)")
    p.add_argument("--human-start", default=None, metavar="X,Y,HEADING",
                   help="the human's start pose (x m, y m, heading rad, intersection frame); write it with '=' "
                        "(--human-start=-2,-25,1.5708) since a value starting with '-' is otherwise read as a flag "
                        "(default: the model's start)")
    p.add_argument("--admissible", choices=("state", "node"), default=None,
                   help="where the analysis' U^t evaluates P(u | x; g*): the human's exact state or the nearest "
                        "Q-grid node (default: the model preset's, state)")
    p.add_argument("--execution", choices=("receding", "commit"), default="receding",
                   help="receding: replan every control period (default); commit: plan once at t=0, execute the "
                        "shared segment, take the most likely hypothesis' branch at the branch time, open loop")
    p.add_argument("--scene", choices=("highway", "paper"), default="highway",
                   help="highway (default) or paper: the reference's Table I scene and protocol (use --driver "
                        "path-follower --execution commit and both speeds in [0, 6] m/s)")
    p.add_argument("--video", default=None, metavar="OUT.gif", help="write an animated GIF of the episode")
    p.add_argument("--json", action="store_true", help="print the record as one JSON object")
    p.add_argument("--traces", action="store_true", help="with --json: include per-step states and actions")


def build_parser(argv: Sequence[str] | None = None) -> argparse.ArgumentParser:
    """The argument parser; ``table``'s own arguments are added only when ``argv`` names ``table``."""
    parser = argparse.ArgumentParser(
        prog="contingency",
        description="Contingency planning at a highway-env intersection against simulated human drivers.",
    )
    sub = parser.add_subparsers(dest="command", metavar="{run,table}")
    run = sub.add_parser("run", help="run one closed-loop episode and print its record",
                         description="Run one closed-loop episode and print its record.")
    _add_run_arguments(run)
    table = sub.add_parser("table", help="run the sweep and print the driving results table",
                           description="Run (or resume) the sweep and print the driving results table.")
    args = list(sys.argv[1:] if argv is None else argv)
    positional = [a for a in args if not a.startswith("-")]
    if positional[:1] == ["table"]:
        from contingency.report.table import add_table_arguments

        add_table_arguments(table)
    return parser


def _print_text(d: dict) -> None:
    def fmt(v):
        if v is None:
            return "-"
        if isinstance(v, float):
            return f"{v:.3f}"
        return str(v)

    keys = ("collision", "min_distance_m", "goal_distance_m", "reached_goal", "time_to_goal_s",
            "confidence_reached_s", "branch_time_s", "solve_ms_median", "solve_ms_p95", "fallbacks",
            "steps", "duration_s", "end_reason", "elapsed_s")
    c = d["config"]
    belief = (f"belief {','.join(f'{v:g}' for v in c['belief0'])} over {','.join(c['goals'])}"
              if c.get("belief0") else f"prior b(straight)={c['prior']:g}")
    print(f"planner {c['planner']}  driver {c['driver']}  goal {c['goal']}  {belief}  seed {c['seed']}")
    for k in keys:
        print(f"  {k:22s} {fmt(d.get(k))}")
    if c.get("execution") == "commit":
        print(f"  {'execution':22s} commit")
        if d.get("chosen_branch") is None:
            print(f"  {'chosen_branch':22s} - (the plan never branched)")
        else:
            print(f"  {'chosen_branch':22s} {d['chosen_branch']} at {d['branch_taken_s']:.2f} s "
                  f"(b(straight)={d['belief_at_branch']:.3f})")
    for f in d.get("planner_failures", []):
        print(f"  planner failure at {f['time_s']:.1f} s: {f['error']}")
    b = d.get("belief", [])
    if b:
        print(f'  b("straight")          {b[0]:.3f} -> {b[-1]:.3f}')


def _hypotheses(args: argparse.Namespace) -> tuple[tuple, tuple | None, float]:
    """``(goals, belief0, prior)`` for EpisodeConfig from --goal, --goals, --prior and --belief."""
    from contingency.episode.config import GOALS, GOALS_3WAY

    belief = None
    if args.belief is not None:
        try:
            belief = tuple(float(v) for v in args.belief.split(","))
        except ValueError:
            raise ValueError(f"--belief must be comma-separated numbers, e.g. 0.2,0.2,0.6, got {args.belief!r}")
        if len(belief) not in (2, 3):
            raise ValueError(f"--belief takes 2 or 3 probabilities (one per goal), got {len(belief)}")
    if args.goals is not None:
        goals = tuple(args.goals.split(","))
    elif args.goal == "right" or (belief is not None and len(belief) == 3):
        goals = GOALS_3WAY
    else:
        goals = GOALS
    if belief is not None and len(belief) != len(goals):
        raise ValueError(f"--belief has {len(belief)} numbers but --goals names {len(goals)} goals "
                         f"({','.join(goals)})")
    if args.goal not in goals:
        raise ValueError(f"--goal {args.goal} is not one of --goals {','.join(goals)}")
    if belief is not None and args.prior is not None:
        raise ValueError("give either --prior or --belief, not both")
    if belief is None and args.prior is None:
        raise ValueError('--prior (b("straight") in (0, 1)) or --belief is required')
    if belief is not None and args.scene == "paper":
        raise ValueError("--belief is for the highway scene; the paper scene takes --prior")
    if len(goals) > 2 and args.scene == "paper":
        raise ValueError("the paper scene has two goals (straight, left); three goals need --scene highway")
    prior = belief[0] if belief is not None else args.prior
    return goals, belief, prior


def _human_start(text: str | None, goals: tuple) -> tuple | None:
    """``--human-start X,Y,HEADING`` as a pose, checked against the human model's grid (ValueError)."""
    if text is None:
        return None
    try:
        pose = tuple(float(v) for v in text.split(","))
    except ValueError:
        pose = ()
    if len(pose) != 3 or not all(math.isfinite(v) for v in pose):
        raise ValueError(f"--human-start must be three finite numbers X,Y,HEADING (m, m, rad), e.g. "
                         f"--human-start=-2,-25,1.5708; got {text!r}")
    from reach.scenarios.intersection import preset_config

    c = preset_config("highway" if len(goals) == 2 else "highway-3way")
    for name, v, (lo, hi) in (("x", pose[0], c.x_range), ("y", pose[1], c.y_range)):
        if not lo <= v <= hi:
            raise ValueError(f"--human-start {name} must be in [{lo:g}, {hi:g}] m (the human model's grid), got {v:g}")
    return pose


def _run(args: argparse.Namespace) -> int:
    from contingency.episode import EpisodeConfig, run_episode
    from contingency.report.outputs import cli_error
    from contingency.planners.registry import available_planners

    if args.scene == "paper":
        import contingency.paper.spline_search  # noqa: F401 - registers the paper's planner

    if args.planner not in available_planners():
        print(f"error: unknown planner {args.planner!r}; valid planners: {', '.join(available_planners())}",
              file=sys.stderr)
        return 2
    try:
        goals, belief0, prior = _hypotheses(args)
        if args.scene == "paper" and (args.human_start is not None or args.admissible is not None):
            raise ValueError("--human-start and --admissible are for the highway scene (the paper scene has its own "
                             "starts and the reference model)")
        cfg = EpisodeConfig(planner=args.planner, goal=args.goal, prior=prior, driver=args.driver,
                            seed=args.seed, robot_speed=args.robot_speed, human_speed=args.human_speed,
                            duration_s=args.duration, execution=args.execution, scene=args.scene,
                            goals=goals, belief0=belief0, human_start=_human_start(args.human_start, goals),
                            admissible=args.admissible)
        if args.video is not None:
            from contingency.report.outputs import check_output_file

            check_output_file(args.video, "--video")
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    try:
        rec = run_episode(cfg, video=args.video)
    except (ValueError, OSError) as exc:
        return cli_error(exc)
    except ImportError as exc:
        print(f"error: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 1
    d = rec.to_dict(traces=args.traces)
    if args.json:
        print(json.dumps(d, allow_nan=False))
    else:
        _print_text(d)
        if args.video:
            print(f"  video                  {args.video}")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``contingency`` console script; returns the exit status."""
    parser = build_parser(argv)
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 2
    if args.command == "run":
        return _run(args)
    from contingency.report.table import table_command

    try:
        return int(table_command(args) or 0)
    except OSError as exc:  # an output that failed while being written (checked before the sweep)
        print(f"error: {exc.filename or ''}: {exc.strerror or exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
