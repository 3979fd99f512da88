"""Planners by name, for the CLI and the sweeps: ``make_planner("adaptive-ttl", oracle=...)``."""

from __future__ import annotations

import inspect
from typing import Any, Callable

from contingency.planners.base import Planner

_REGISTRY: dict[str, Callable[..., Planner]] = {}


def register_planner(name: str, factory: Callable[..., Planner], *, overwrite: bool = False) -> None:
    """Make ``factory(**kw) -> Planner`` available as ``name``. Re-registering a name is an error
    unless ``overwrite=True``."""
    if not isinstance(name, str) or not name:
        raise ValueError(f"planner name must be a non-empty string, got {name!r}")
    if not callable(factory):
        raise ValueError(f"factory for planner {name!r} must be callable, got {factory!r}")
    if name in _REGISTRY and not overwrite:
        raise ValueError(f"planner {name!r} is already registered (pass overwrite=True to replace it)")
    _REGISTRY[name] = factory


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
        return factory(**kw)
    try:
        sig.bind(**kw)
    except TypeError as exc:
        raise ValueError(f"planner {name!r}: {exc}; accepted keywords: {', '.join(sig.parameters) or 'none'}") from None
    return factory(**kw)
