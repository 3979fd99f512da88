"""The sweep specs that ship with the package (``driving_table.toml``, ``driving_table_quick.toml``, ``paper_table.toml``, ...).

They are package data, found with :func:`config_path` whether the package is installed or run from a
source checkout; ``experiments/<name>.toml`` in the checkout are links to these files.
"""
from __future__ import annotations

from importlib import resources
from pathlib import Path

__all__ = ["config_path", "shipped_configs"]


def shipped_configs() -> list[str]:
    """Names (without ``.toml``) of the sweep specs shipped with the package."""
    return sorted(p.name[:-5] for p in resources.files(__name__).iterdir() if p.name.endswith(".toml"))


def config_path(name: str) -> Path:
    """Path of the shipped sweep spec ``name`` (e.g. ``"driving_table_quick"``); a spec not shipped
    here but present as ``experiments/<name>.toml`` of a source checkout is found there."""
    stem = name[:-5] if name.endswith(".toml") else name
    shipped = resources.files(__name__) / f"{stem}.toml"
    if shipped.is_file():
        return Path(str(shipped))
    checkout = Path(__file__).resolve().parents[3] / "experiments" / f"{stem}.toml"
    if checkout.is_file():
        return checkout
    raise ValueError(f"no sweep spec {stem!r}; shipped: {shipped_configs()}")
