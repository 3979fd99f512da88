"""Geometric episode metrics: car footprints and the signed distance between them.

The implementation lives in :mod:`contingency.footprints` (every collision shape and distance in one
module); this module keeps the old import path working.
"""

from __future__ import annotations

from contingency.footprints import (  # noqa: F401 (re-exports)
    CAR_LENGTH_M,
    CAR_WIDTH_M,
    _as_polygon,
    _edge_normals,
    _points_to_segments,
    footprint,
    polygon_signed_distance,
    signed_distance,
)

__all__ = ["footprint", "signed_distance", "polygon_signed_distance"]
