"""Contingency planning in a highway-env intersection, with branch times from time-to-learn analysis."""

import reach  # noqa: F401,E402 - first: it chooses a writable numba cache before any kernel is compiled

__all__: list[str] = []
