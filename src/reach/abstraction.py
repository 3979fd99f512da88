"""Over-approximation of the remaining TTL game from an exact frontier (see :mod:`reach.bounds`)."""
from __future__ import annotations


class AbstractionUnavailable(ValueError):
    """The system, query or learner offers no sound box model (the bound path then proves nothing)."""


def abstract_ttl_steps(system, query, front, k, steps, tol, max_boxes):
    raise AbstractionUnavailable("no box model")
