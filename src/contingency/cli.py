"""The ``contingency`` command.

``contingency run``: one closed-loop episode (planner vs simulated human), its record printed as text or
as one JSON object (``--json``), optionally a GIF (``--video``); ``--execution receding|commit`` picks
replanning every control period (default) or the plan-once contingency protocol
(:mod:`contingency.episode`).
``contingency table``: the driving results table (implemented in :mod:`contingency.report.table`, imported only
when that subcommand is used).
``contingency list planners|drivers|scenes``: the registered names, one line each.
``--import MODULE`` (run, table, list) imports a plug-in first; the current folder is searched.
Bad input prints ``error: ...`` (naming the valid choices) and exits with status 2, without a traceback.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import Any, Sequence

from reach.cli import HelpFormatter

from contingency.multi.scenes import MULTI_SCENES  # light: the scenes' names and humans
from contingency.road.geometry import HYPOTHESES, HYPOTHESES_3WAY  # light: numpy only

__all__ = ["main", "build_parser", "import_plugins"]

SCENES = {"highway": "highway-env's intersection-v0 road (x right, y down); the default",
          "paper": "the paper's own intersection and Table I protocol (paper frame, x right, y up)",
          "two-oncoming": "two humans: an oncoming platoon (leader at y = -25 m, follower 10 m behind), 6 m/s each",
          "oncoming-crossing": "two humans: an oncoming car (y = -25 m, 6 m/s) and one from the west approach "
                               "(straight, left or right; 3 m/s)",
          "platoon-crossing": "three humans: the two-oncoming platoon and a car from the west approach (3 m/s, "
                              "starting 3 m farther back than in oncoming-crossing)"}


def _add_import_argument(p: argparse.ArgumentParser) -> None:
    p.add_argument("--import", dest="imports", action="append", default=[], metavar="MODULE",
                   help="import this plug-in module first (repeatable; the current folder is searched), "
                        "e.g. --import my_planner for ./my_planner.py")


def import_plugins(modules: Sequence[str]) -> None:
    """Import plug-in modules by name (they register planners/drivers); the current folder is searched
    after the installed packages. ValueError naming the module if one cannot be imported."""
    from contingency.sweep.runners import import_modules

    try:
        import_modules(modules)
    except ValueError as exc:
        raise ValueError(str(exc).replace("imports: ", "--import: ", 1)) from None


def _names(kind: str) -> str:
    """Registered names for --help (imports the registries: only when help is asked for)."""
    if kind == "planners":
        from contingency.planners import available_planners
        return ", ".join(available_planners())
    from contingency.drivers.registry import available_drivers
    return ", ".join(available_drivers())


def _add_run_arguments(p: argparse.ArgumentParser, helping: bool = False) -> None:
    planners = f": one of {_names('planners')} or a plug-in's" if helping else ""
    drivers = f": one of {_names('drivers')} or a plug-in's" if helping else ""
    p.add_argument("--planner", required=True,
                   help=f"planner name{planners} (`contingency list planners`)")
    p.add_argument("--goal", required=True,
                   help="the human's true goal: straight, left or right (three hypotheses, see --goals); several "
                        "humans: one per human, comma-separated (e.g. straight,left)")
    p.add_argument("--prior", type=float, default=None,
                   help='prior b("straight"), in (0, 1) (three goals: the rest split equally); '
                        'required unless --belief is given')
    p.add_argument("--goals", choices=("straight,left", "straight,left,right"), default=None, metavar="GOALS",
                   help="the hypotheses: straight,left or straight,left,right (default straight,left; "
                        "straight,left,right with --goal right or a three-number --belief)")
    p.add_argument("--belief", default=None, metavar="B1,B2[,B3]",
                   help="the full initial belief over --goals, comma-separated, each in (0, 1), summing to 1 "
                        "(instead of --prior)")
    p.add_argument("--priors", default=None, metavar="P1,P2",
                   help='several humans: each one\'s prior b("straight"), comma-separated (default: --prior for all)')
    p.add_argument("--driver", required=True, help=f"simulated human driver{drivers} (`contingency list drivers`); "
                                                   "several humans: one, or one per human comma-separated")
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
    p.add_argument("--solver", choices=("ipopt", "rti"), default=None,
                   help="the contingency planners' solver: ipopt (Ipopt to convergence, the default) or rti (one "
                        "Gauss-Newton SQP step per replan from the shifted previous plan, re-checked; see "
                        "docs/performance.md)")
    p.add_argument("--prediction", choices=("path", "set"), default="path",
                   help="what the contingency planners keep clear of: path (one predicted path per goal, the "
                        "paper's; default) or set (the occupancy cover of every human whose every action is "
                        "likely, U^t: the humans the branch time is certified for)")
    p.add_argument("--scene", choices=tuple(SCENES), default="highway",
                   help="highway (default); paper: the reference's Table I scene and protocol (use --driver "
                        "path-follower --execution commit and both speeds in [0, 6] m/s); two-oncoming, "
                        "oncoming-crossing: two humans (`contingency list scenes`)")
    p.add_argument("--video", default=None, metavar="OUT.gif", help="write an animated GIF of the episode")
    p.add_argument("--json", action="store_true", help="print the record as one JSON object")
    p.add_argument("--traces", action="store_true", help="with --json: include per-step states and actions")
    _add_import_argument(p)


def build_parser(argv: Sequence[str] | None = None) -> argparse.ArgumentParser:
    """The argument parser; ``table``'s own arguments are added only when ``argv`` names ``table``."""
    parser = argparse.ArgumentParser(
        prog="contingency",
        description="Contingency planning at a highway-env intersection against simulated human drivers.",
        formatter_class=HelpFormatter,
    )
    sub = parser.add_subparsers(dest="command", metavar="{run,table,list,export}")
    args = list(sys.argv[1:] if argv is None else argv)
    helping = "-h" in args or "--help" in args
    run = sub.add_parser("run", help="run one closed-loop episode and print its record",
                         description="Run one closed-loop episode and print its record. Frame: highway-env's "
                                     "intersection (x right, y down); m, s, m/s.", formatter_class=HelpFormatter)
    _add_run_arguments(run, helping=helping and args[:1] == ["run"])
    table = sub.add_parser("table", help="run the sweep and print the driving results table",
                           description="Run (or resume) the sweep and print the driving results table.",
                           formatter_class=HelpFormatter)
    lst = sub.add_parser("list", help="the registered planners, drivers or scenes, one line each",
                         description="The registered planners, drivers or scenes, one line each "
                                     "(with --import, a plug-in's too).", formatter_class=HelpFormatter)
    lst.add_argument("what", nargs="?", choices=("planners", "drivers", "scenes"), default=None,
                     help="what to list (default: all three)")
    _add_import_argument(lst)
    exp = sub.add_parser("export", help="one row per stored episode (config and record fields), for pandas",
                         description="Write one row per episode of an episode store (sqlite, written by "
                                     "contingency table): key.*, config.* and record.* columns (see "
                                     "docs/driving.md, Per-episode results).", formatter_class=HelpFormatter)
    exp.add_argument("store", help="the episode store, e.g. results/driving_table_quick/episodes.sqlite")
    exp.add_argument("--format", choices=("csv", "parquet"), default="csv", help="csv (default) or parquet "
                     "(needs pandas and pyarrow)")
    exp.add_argument("--out", default=None, help="output file (default: episodes.csv / episodes.parquet beside "
                     "the store)")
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


def _multi_priors(args: argparse.Namespace) -> tuple[float, tuple | None]:
    """Several humans: (prior, priors) from --prior and --priors (ValueError naming the flag)."""
    if args.goals is not None or args.belief is not None:
        raise ValueError(f"--goals and --belief are for one human; scene {args.scene} gives each human its "
                         "approach's goals (use --priors)")
    if args.priors is None:
        if args.prior is None:
            raise ValueError('--prior (every human\'s b("straight") in (0, 1)) or --priors is required')
        return args.prior, None
    try:
        pri = tuple(float(v) for v in args.priors.split(","))
    except ValueError:
        raise ValueError(f"--priors must be comma-separated numbers, e.g. 0.3,0.7, got {args.priors!r}") from None
    return pri[0], pri


def _hypotheses(args: argparse.Namespace) -> tuple[tuple, tuple | None, float]:
    """``(goals, belief0, prior)`` for EpisodeConfig from --goal, --goals, --prior and --belief."""
    if args.priors is not None:
        raise ValueError(f"--priors is for the scenes of several humans ({', '.join(MULTI_SCENES)}); give --prior")
    if args.goal not in HYPOTHESES_3WAY:
        raise ValueError(f"--goal must be one of {', '.join(HYPOTHESES_3WAY)}, got {args.goal!r}")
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
        goals = HYPOTHESES_3WAY
    else:
        goals = HYPOTHESES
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


def _list(args: argparse.Namespace) -> int:
    """``contingency list [planners|drivers|scenes]``: name and one line each (no argument: all three)."""
    if args.what is None:
        for what in ("planners", "drivers", "scenes"):
            print(f"{what}:")
            args.what = what
            _list(args)
            if what != "scenes":
                print()
        return 0
    if args.what == "scenes":
        rows = list(SCENES.items())
    elif args.what == "planners":
        import contingency.paper.spline_search  # noqa: F401 - registers the paper's planner
        from contingency.planners.registry import available_planners, planner_description, returns_contingency_plan

        rows = [(n, (planner_description(n) or "(no description)") + ("" if returns_contingency_plan(n) is not False
                                              else "" if "receding" in planner_description(n)
                                              else " (no plan: receding execution only)"))
                for n in available_planners()]
        _print_rows(rows)
        from contingency.multi.registry import available_multi_planners, multi_planner_description

        print(f"several humans (scenes {', '.join(MULTI_SCENES)}):")
        _print_rows([(n, multi_planner_description(n) or "(no description)") for n in available_multi_planners()],
                    "  ")
        return 0
    else:
        from contingency.drivers.registry import available_drivers
        from contingency.drivers.registry import _REGISTRY

        def doc(n: str) -> str:
            d = " ".join((getattr(_REGISTRY[n], "__doc__", None) or "").strip().split("\n\n", 1)[0].split())
            return d.replace("``", "").split(". ", 1)[0].rstrip(".") or "(no description)"  # the first sentence
        rows = [(n, doc(n)) for n in available_drivers()]
    _print_rows(rows)
    return 0


def _print_rows(rows: list, indent: str = "") -> None:
    width = max(len(n) for n, _ in rows)
    for n, d in rows:
        print(f"{indent}{n:<{width}}  {d}".rstrip())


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
    # the subcommands import the planning stack (CasADi, highway-env, numba: ~2 s) when they run, so that
    # --help and argument errors answer at once; nothing here dodges an import cycle (tests/test_import_graph.py)
    from contingency.episode.config import EpisodeConfig
    from contingency.episode.isolated import EpisodeProcessDied, run_episode_isolated
    from contingency.episode.run import run_episode
    from contingency.episode.setup import check_planner
    from contingency.report.outputs import cli_error
    from contingency.planners.registry import available_planners

    if args.scene not in MULTI_SCENES and args.planner not in available_planners():  # (several humans: EpisodeConfig)
        print(f"error: unknown planner {args.planner!r}; valid planners: {', '.join(available_planners())}",
              file=sys.stderr)
        return 2
    try:
        if args.scene in MULTI_SCENES:
            if args.human_start is not None:
                raise ValueError(f"--human-start is for one human; scene {args.scene} places its humans")
            goals, belief0, (prior, priors) = HYPOTHESES, None, _multi_priors(args)
        else:
            (goals, belief0, prior), priors = _hypotheses(args), None
        if args.scene == "paper" and (args.human_start is not None or args.admissible is not None):
            raise ValueError("--human-start and --admissible are for the highway scene (the paper scene has its own "
                             "starts and the reference model)")
        cfg = EpisodeConfig(planner=args.planner, goal=args.goal, prior=prior, driver=args.driver,
                            seed=args.seed, robot_speed=args.robot_speed, human_speed=args.human_speed,
                            duration_s=args.duration, execution=args.execution, scene=args.scene,
                            goals=goals, belief0=belief0, priors=priors,
                            human_start=_human_start(args.human_start, goals),
                            admissible=args.admissible, prediction=args.prediction,
                            planner_options={"config": {"solver": args.solver}} if args.solver else ())
        isolate = _plugin_code(args)
        if not isolate:  # plug-in code: the child process checks (and builds) the planner, once
            check_planner(cfg)
        if args.video is not None:
            from contingency.report.outputs import check_output_file

            if not str(args.video).lower().endswith(".gif"):
                raise ValueError(f"--video {args.video}: the file name must end in .gif (an animated GIF)")
            check_output_file(args.video, "--video")
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    from contingency import interrupts

    try:
        with interrupts.handling():
            if isolate:  # plug-in code: in a child process, so that os._exit() or a crash is reported
                rec = run_episode_isolated(cfg, video=args.video, imports=args.imports, quiet_stdout=args.json)
            else:
                rec = run_episode(cfg, video=args.video)
            interrupts.check()
    except KeyboardInterrupt:
        print("interrupted; the episode was not finished and nothing was recorded", file=sys.stderr)
        return interrupts.INTERRUPT_EXIT
    except SystemExit as exc:  # a plug-in's sys.exit() while the planner was built: a failed episode
        print(f"error: the episode failed: planner {args.planner!r} raised SystemExit({exc.code})", file=sys.stderr)
        return 1
    except OSError as exc:
        done = getattr(exc, "record", None)  # the GIF failed after the episode finished: print its record too
        if done is not None:
            _print_record(done, args, video=False)
        return cli_error(exc)
    except ValueError as exc:
        return cli_error(exc)
    except ImportError as exc:
        print(f"error: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 1
    except EpisodeProcessDied as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    _print_record(rec, args, video=bool(args.video))
    return 0


def _plugin_code(args: argparse.Namespace) -> bool:
    """Whether the episode runs code of an ``--import`` module: the planner's or a driver's factory defined
    there (those episodes run in a child process, :mod:`contingency.episode.isolated`)."""
    if not args.imports:
        return False
    from contingency.drivers.registry import _REGISTRY as drivers
    from contingency.planners.registry import _REGISTRY as planners

    factories = [planners.get(args.planner)] + [drivers.get(d.strip()) for d in str(args.driver).split(",")]
    mods = [str(getattr(f, "__module__", "") or "") for f in factories if f is not None]
    return any(m == imp or m.startswith(imp + ".") for m in mods for imp in args.imports)


def _print_record(rec: Any, args: argparse.Namespace, video: bool) -> None:
    d = rec.to_dict(traces=args.traces)
    if args.json:
        from contingency.report.outputs import print_json

        print_json(d)
    else:
        _print_text(d)
        if video:
            print(f"  video                  {args.video}")


def _export(args: argparse.Namespace) -> int:
    from contingency.report.export import export_store
    from contingency.report.outputs import check_output_file

    out = args.out or str(Path(args.store).with_name(f"episodes.{args.format}"))
    try:
        check_output_file(out, "--out")
        n = export_store(args.store, out, args.format)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"error: {exc.filename or out}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    print(f"{n} episodes written to {out}", file=sys.stderr)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``contingency`` console script; returns the exit status. With ``--json`` whatever
    a plug-in prints goes to stderr: stdout holds the one JSON object only. SIGINT at any moment (while
    the libraries load, while a figure is drawn) is one line and exit 130: stored episodes and outputs
    already written stay (every output is written whole or not at all)."""
    try:
        return _main(argv)
    except KeyboardInterrupt as exc:
        from contingency.interrupts import INTERRUPT_EXIT

        msg = str(exc) if str(exc).startswith("interrupted;") else "interrupted; run again to resume"
        print(msg, file=sys.stderr)
        return INTERRUPT_EXIT


def _main(argv: Sequence[str] | None) -> int:
    from reach.mpl_backend import check_backend

    check_backend()  # before anything imports matplotlib (an invalid MPLBACKEND makes that import raise)
    from contingency.report import outputs

    parser = build_parser(argv)
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 2
    saved = sys.stdout
    wants_json = bool(getattr(args, "json", False))
    if wants_json:
        outputs.JSON_STREAM, sys.stdout = saved, sys.stderr
    try:
        return _dispatch(args)
    finally:
        if wants_json:
            sys.stdout, outputs.JSON_STREAM = saved, None


def _dispatch(args: argparse.Namespace) -> int:
    try:
        import_plugins(getattr(args, "imports", None) or [])
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.command == "run":
        return _run(args)
    if args.command == "list":
        return _list(args)
    if args.command == "export":
        return _export(args)
    from contingency.report.table import table_command

    try:
        return int(table_command(args) or 0)
    except OSError as exc:  # an output that failed while being written (checked before the sweep)
        from contingency.report.outputs import os_error_line

        print(os_error_line(exc), file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
