"""The drivers by name: ``make_driver(name, ctx)``, ``register_driver``, ``available_drivers``.

Built in: the model's drivers (:mod:`contingency.drivers.model`: ``noisily-rational``, ``rational``,
``adversarial``, ``path-follower``), the human who realises the exact worst case
(:mod:`contingency.drivers.worst_case`: ``worst-case``), the likely human who steers towards the robot
(:mod:`contingency.drivers.collision_seeking`: ``collision-seeking``) and the humans the analysis did not assume
(:mod:`contingency.drivers.off_model`: ``idm``, ``late-decider``, ``lane-drift``, ``beta-mismatch``,
``beta-mismatch-3``). Add your own with ``register_driver("name", factory)``; a factory takes a
:class:`~contingency.drivers.model.DriverContext` and returns a :class:`~contingency.drivers.model.Driver`.
"""

from __future__ import annotations

from typing import Callable

from contingency.drivers.model import (AdversarialDriver, Driver, DriverContext, NoisilyRationalDriver,
                                       PathFollowerDriver, RationalDriver)
from contingency.drivers.off_model import (BetaMismatch3Driver, BetaMismatchDriver, IDMDriver, LaneDriftDriver,
                                           LateDeciderDriver)
from contingency.drivers.collision_seeking import CollisionSeekingDriver
from contingency.drivers.worst_case import WorstCaseDriver

__all__ = ["DriverFactory", "register_driver", "make_driver", "available_drivers"]

DriverFactory = Callable[[DriverContext], Driver]
_REGISTRY: dict[str, DriverFactory] = {}


def register_driver(name: str, factory: DriverFactory, *, overwrite: bool = False) -> None:
    """Make ``factory(ctx) -> Driver`` available as ``name`` (to ``make_driver``, the CLI and sweeps)."""
    if not isinstance(name, str) or not name.strip():
        raise ValueError(f"driver name must be a non-empty string, got {name!r}")
    if not callable(factory):
        raise ValueError(f"driver factory for {name!r} must be callable")
    if name in _REGISTRY and not overwrite:
        raise ValueError(f"driver {name!r} is already registered (pass overwrite=True to replace it)")
    _REGISTRY[name] = factory


def available_drivers() -> list[str]:
    """Registered driver names, sorted."""
    return sorted(_REGISTRY)


def make_driver(name: str, ctx: DriverContext) -> Driver:
    """Build the driver registered as ``name``; unknown names raise ValueError listing the valid ones."""
    if name not in _REGISTRY:
        raise ValueError(f"unknown driver {name!r}; valid drivers: {', '.join(available_drivers())}")
    driver = _REGISTRY[name](ctx)
    if not callable(getattr(driver, "act", None)):
        raise ValueError(f"driver factory {name!r} returned {type(driver).__name__}, which has no act() method")
    return driver


for _cls in (NoisilyRationalDriver, RationalDriver, AdversarialDriver, PathFollowerDriver, WorstCaseDriver,
             CollisionSeekingDriver,
             IDMDriver, LateDeciderDriver, LaneDriftDriver, BetaMismatchDriver, BetaMismatch3Driver):
    register_driver(_cls.name, _cls)
