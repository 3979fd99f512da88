"""Plug-in planners that misbehave (imported by sweeps through ``imports = ["tests.helpers.bad_input_plugins"]``)."""
from __future__ import annotations

import os
import sys

from contingency.planners.base import Planner, PlannerDiagnostics, PlannerOutput
from contingency.planners.registry import available_planners, register_planner


class ExitPlanner(Planner):
    """Calls ``sys.exit(3)`` from ``compute_plan``."""

    def name(self) -> str:
        return "bi-exit"

    def compute_plan(self, inp):
        sys.exit(3)


class RaisePlanner(Planner):
    """Raises a ``KeyError`` from ``compute_plan``."""

    def name(self) -> str:
        return "bi-raise"

    def compute_plan(self, inp):
        raise KeyError("no such lane")


class CoastPlanner(Planner):
    """Keeps its speed (a well-behaved plug-in)."""

    def name(self) -> str:
        return "bi-coast"

    def compute_plan(self, inp):
        return PlannerOutput(0.0, 0.0, None, PlannerDiagnostics())


class StoppedPlanner(Planner):
    """Reports Ipopt's ``User_Requested_Stop`` (what a solve stopped by a swallowed interrupt returns)."""

    def name(self) -> str:
        return "bi-stopped"

    def compute_plan(self, inp):
        return PlannerOutput(0.0, 0.0, None, PlannerDiagnostics(status="User_Requested_Stop", success=False,
                                                                fallback="brake"))


class ChattyPlanner(CoastPlanner):
    """Prints to stdout at every plan (a plug-in's debugging output)."""

    def name(self) -> str:
        return "bi-print"

    def compute_plan(self, inp):
        print(f"planning at t = {inp.time_s:.1f} s")
        return super().compute_plan(inp)


class KeyboardInterruptPlanner(Planner):
    """Raises ``KeyboardInterrupt`` itself from ``compute_plan`` (no signal arrived)."""

    def name(self) -> str:
        return "bi-kbd"

    def compute_plan(self, inp):
        raise KeyboardInterrupt("a plug-in's own KeyboardInterrupt")


class HardExitPlanner(Planner):
    """Ends its process with ``os._exit(0)`` from ``compute_plan`` (no Python frame survives it)."""

    def name(self) -> str:
        return "bi-hard-exit"

    def compute_plan(self, inp):
        os._exit(0)


BUILT: list[int] = []  # one entry per call of the counting factory


def _counting_factory():
    BUILT.append(1)
    return CoastPlanner()


def _exit_factory():
    sys.exit(4)


for _name, _factory in [("bi-exit", ExitPlanner), ("bi-raise", RaisePlanner), ("bi-coast", CoastPlanner), ("bi-stopped", StoppedPlanner),
                        ("bi-print", ChattyPlanner), ("bi-kbd", KeyboardInterruptPlanner),
                        ("bi-hard-exit", HardExitPlanner),
                        ("bi-count", _counting_factory),
                        ("bi-int", lambda: 42), ("bi-none", lambda: None), ("bi-exit-factory", _exit_factory)]:
    if _name not in available_planners():
        register_planner(_name, _factory)
