"""Contingency planning in a highway-env intersection, with branch times from time-to-learn analysis."""

__all__: list[str] = []
