"""Planners by name, for the CLI and the sweeps: ``make_planner("adaptive-ttl", oracle=...)``."""

from __future__ import annotations

import inspect
from typing import Any, Callable

from contingency.planners.base import Planner

_REGISTRY: dict[str, Callable[..., Planner]] = {}
_PLANS: dict[str, bool | None] = {}  # name -> returns a contingency plan (declared at registration)
_DESCRIPTIONS: dict[str, str] = {}

COMMIT_NEEDS_PLAN = "planner {name!r} returns no contingency plan; commit execution needs one: use --execution receding"


def register_planner(name: str, factory: Callable[..., Planner], *, overwrite: bool = False,
                     returns_contingency_plan: bool | None = None, description: str | None = None) -> None:
    """Make ``factory(**kw) -> Planner`` available as ``name``. Re-registering a name is an error
    unless ``overwrite=True``. ``returns_contingency_plan`` declares whether its planners return a
    :class:`~contingency.planners.base.Plan` (commit execution needs one); by default it is read from the
    factory (a :class:`Planner` subclass's class attribute). ``description``: one line for
    ``contingency list planners`` (default: the first line of the factory's docstring)."""
    if not isinstance(name, str) or not name:
        raise ValueError(f"planner name must be a non-empty string, got {name!r}")
    if not callable(factory):
        raise ValueError(f"factory for planner {name!r} must be callable, got {factory!r}")
    if name in _REGISTRY and not overwrite:
        raise ValueError(f"planner {name!r} is already registered (pass overwrite=True to replace it)")
    _REGISTRY[name] = factory
    _PLANS[name] = returns_contingency_plan
    _DESCRIPTIONS[name] = description or _first_line(getattr(factory, "__doc__", None))


def _first_line(doc: str | None) -> str:
    return " ".join((doc or "").strip().split("\n\n", 1)[0].split()).replace("``", "")


def planner_description(name: str) -> str:
    """One line about the planner registered as ``name`` ('' if none was given)."""
    return _DESCRIPTIONS.get(name, "")


def returns_contingency_plan(name: str) -> bool | None:
    """Whether the planner registered as ``name`` returns a contingency plan: as declared to
    :func:`register_planner`, else the factory's ``returns_contingency_plan`` attribute (``Planner``
    subclasses: ``False`` unless they say otherwise); ``None`` = not declared (a plain function)."""
    if name not in _REGISTRY:
        raise ValueError(f"unknown planner {name!r}; valid names: {', '.join(available_planners())}")
    declared = _PLANS.get(name)
    if declared is not None:
        return declared
    value = getattr(_REGISTRY[name], "returns_contingency_plan", None)
    return value if isinstance(value, bool) else None


def check_execution(name: str, execution: str) -> None:
    """ValueError, before anything runs, when ``execution`` is ``"commit"`` and the planner ``name``
    declares that it returns no contingency plan."""
    if execution == "commit" and returns_contingency_plan(name) is False:
        raise ValueError(COMMIT_NEEDS_PLAN.format(name=name))


def available_planners() -> tuple[str, ...]:
    """Registered planner names, sorted."""
    return tuple(sorted(_REGISTRY))


def make_planner(name: str, **kw: Any) -> Planner:
    """A new planner registered as ``name``, built with keyword arguments ``kw``."""
    try:
        factory = _REGISTRY[name]
    except KeyError:
        raise ValueError(f"unknown planner {name!r}; valid names: {', '.join(available_planners())}") from None
    try:
        sig = inspect.signature(factory)
    except (TypeError, ValueError):  # builtins without a signature: let the call decide
        return _checked(name, factory(**kw))
    try:
        sig.bind(**kw)
    except TypeError as exc:
        raise ValueError(f"planner {name!r}: {exc}; accepted keywords: {', '.join(sig.parameters) or 'none'}") from None
    return _checked(name, factory(**kw))


def _checked(name: str, obj: Any) -> Planner:
    """``obj`` if it is a :class:`Planner`, else a ValueError naming the planner and what its factory returned."""
    if not isinstance(obj, Planner):
        raise ValueError(f"planner {name!r}: its factory returned {type(obj).__name__}, not a Planner "
                         f"(subclass contingency.planners.base.Planner)")
    return obj
