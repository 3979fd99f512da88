"""Road geometry of highway-env's ``intersection-v0`` in its own frame (pure numpy).

Frame (see docs/architecture.md, Interfaces): x right, y DOWN, heading measured from +x towards +y, metres / radians.
The numbers are those of ``highway_env/envs/intersection_env.py::_make_road``: lane width 4 m, lane
centres at +-2 m, approach lanes end at |coord| = 11 m, right-turn radius 9 m, left-turn radius 13 m,
approaches 100 m long, speed limit 10 m/s.

A :class:`Route` is a chain of straight and circular segments (the lane centre lines a car follows).
Its Frenet coordinates (progress ``s`` along the route, signed lateral offset ``e``, positive towards
the normal ``(-sin h, cos h)``, i.e. to the right of the direction of travel on screen) are written
once with an injectable math namespace (:data:`NUMPY_OPS` here) so that the optimiser can evaluate the
very same formulas on CasADi symbols without this module importing CasADi.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from types import SimpleNamespace
from typing import Any

import numpy as np

LANE_WIDTH = 4.0  # [m] AbstractLane.DEFAULT_WIDTH
RIGHT_TURN_RADIUS = LANE_WIDTH + 5.0  # [m] 9
LEFT_TURN_RADIUS = RIGHT_TURN_RADIUS + LANE_WIDTH  # [m] 13
OUTER_DISTANCE = RIGHT_TURN_RADIUS + LANE_WIDTH / 2  # [m] 11: where approach lanes end
ACCESS_LENGTH = 100.0  # [m]
SPEED_LIMIT = 10.0  # [m/s]
HYPOTHESES: tuple[str, ...] = ("straight", "left")  # order fixed by the contracts
HYPOTHESES_3WAY: tuple[str, ...] = ("straight", "left", "right")  # three-way intent (reach preset highway-3way)

#: numpy implementation of the operations the Frenet formulas need (CasADi's twin lives in the planner).
NUMPY_OPS = SimpleNamespace(
    sqrt=np.sqrt, atan2=np.arctan2, cos=np.cos, sin=np.sin, tan=np.tan, atan=np.arctan,
    fmin=np.minimum, fmax=np.maximum, if_else=lambda c, a, b: np.where(c, a, b),
)


def wrap_angle(a: np.ndarray | float) -> np.ndarray | float:
    """Wrap angles (rad) to [-pi, pi)."""
    return (np.asarray(a) + np.pi) % (2.0 * np.pi) - np.pi


@dataclass(frozen=True)
class LineSegment:
    """Straight lane centre line from ``start`` to ``end`` (m, highway-env frame)."""

    start: tuple[float, float]
    end: tuple[float, float]

    @property
    def length(self) -> float:
        return float(np.hypot(self.end[0] - self.start[0], self.end[1] - self.start[1]))

    @property
    def tangent(self) -> tuple[float, float]:
        L = self.length
        return ((self.end[0] - self.start[0]) / L, (self.end[1] - self.start[1]) / L)

    def pose(self, s: np.ndarray) -> np.ndarray:
        """Poses (..., 3) = (x, y, heading) at local arc length ``s`` (m, may extrapolate)."""
        tx, ty = self.tangent
        s = np.asarray(s, dtype=float)
        return np.stack([self.start[0] + s * tx, self.start[1] + s * ty,
                         np.full_like(s, np.arctan2(ty, tx))], axis=-1)

    def frenet(self, x: Any, y: Any, ops: Any = NUMPY_OPS) -> tuple[Any, Any]:
        """Local (s, e): projection on the infinite line; e > 0 towards (-ty, tx)."""
        tx, ty = self.tangent
        dx, dy = x - self.start[0], y - self.start[1]
        return dx * tx + dy * ty, -dx * ty + dy * tx

    def end_pose(self) -> tuple[float, float, float]:
        tx, ty = self.tangent
        return (self.end[0], self.end[1], float(np.arctan2(ty, tx)))

    @cached_property
    def _s_consts(self) -> tuple[float, float, float, float]:
        """(start x, start y, tx, ty): what :meth:`frenet_s` needs, computed once."""
        tx, ty = self.tangent
        return (self.start[0], self.start[1], tx, ty)

    def frenet_s(self, x: float, y: float) -> float:
        """Local s of one point (floats): the same number as ``frenet(x, y)[0]``, without the array overhead."""
        x0, y0, tx, ty = self._s_consts
        dx, dy = x - x0, y - y0
        return dx * tx + dy * ty


@dataclass(frozen=True)
class ArcSegment:
    """Circular lane centre line: ``centre + radius (cos phi, sin phi)``, phi from ``phase_start``
    to ``phase_end`` (rad; decreasing phase = counter-clockwise on screen = a left turn here)."""

    centre: tuple[float, float]
    radius: float
    phase_start: float
    phase_end: float

    @property
    def direction(self) -> float:
        return 1.0 if self.phase_end > self.phase_start else -1.0

    @property
    def length(self) -> float:
        return float(abs(self.phase_end - self.phase_start) * self.radius)

    def pose(self, s: np.ndarray) -> np.ndarray:
        s = np.asarray(s, dtype=float)
        phi = self.phase_start + self.direction * s / self.radius
        return np.stack([self.centre[0] + self.radius * np.cos(phi),
                         self.centre[1] + self.radius * np.sin(phi),
                         wrap_angle(phi + self.direction * np.pi / 2)], axis=-1)

    def frenet(self, x: Any, y: Any, ops: Any = NUMPY_OPS) -> tuple[Any, Any]:
        """Local (s, e). The angle is measured from the arc's mid phase so that no wrap occurs
        within +-pi of the arc (smooth on CasADi symbols). ``e`` keeps the line segments' sign."""
        mid = 0.5 * (self.phase_start + self.phase_end)
        dx, dy = x - self.centre[0], y - self.centre[1]
        u = dx * np.cos(mid) + dy * np.sin(mid)
        w = -dx * np.sin(mid) + dy * np.cos(mid)
        rel = ops.atan2(w, u)  # phase - mid
        s = self.direction * (rel - (self.phase_start - mid)) * self.radius
        r = ops.sqrt(dx * dx + dy * dy)
        # direction -1 (left turn on screen): the right-hand side (+e) is outside the circle
        e = -self.direction * (r - self.radius)
        return s, e

    def end_pose(self) -> tuple[float, float, float]:
        p = self.pose(np.array(self.length))
        return (float(p[0]), float(p[1]), float(p[2]))

    @cached_property
    def _s_consts(self) -> tuple[float, ...]:
        """(centre x, centre y, cos mid, sin mid, phase_start - mid, direction, radius), computed once."""
        mid = 0.5 * (self.phase_start + self.phase_end)
        return (self.centre[0], self.centre[1], np.cos(mid), np.sin(mid), self.phase_start - mid,
                self.direction, self.radius)

    def frenet_s(self, x: float, y: float) -> float:
        """Local s of one point (floats): the same number as ``frenet(x, y)[0]`` (same operations, numpy's
        arctan2), without the array overhead."""
        cx, cy, cm, sm, rel0, direction, radius = self._s_consts
        dx, dy = x - cx, y - cy
        u = dx * cm + dy * sm
        w = -dx * sm + dy * cm
        return direction * (np.arctan2(w, u) - rel0) * radius


Segment = LineSegment | ArcSegment


@dataclass(frozen=True)
class Route:
    """A chain of segments, G1-continuous at the joints, with highway-env lane ids for the world."""

    name: str
    segments: tuple[Segment, ...]
    lane_ids: tuple[tuple[str, str, int], ...] = field(default=())

    @property
    def offsets(self) -> np.ndarray:
        """Route arc length (m) at the start of each segment."""
        return np.concatenate([[0.0], np.cumsum([sg.length for sg in self.segments])[:-1]])

    @property
    def length(self) -> float:
        return float(sum(sg.length for sg in self.segments))

    def pose_at(self, s: np.ndarray | float) -> np.ndarray:
        """Poses (..., 3) at route arc length ``s`` (m); extrapolates straight beyond both ends."""
        s = np.asarray(s, dtype=float)
        offs = self.offsets
        idx = np.clip(np.searchsorted(offs, s, side="right") - 1, 0, len(self.segments) - 1)
        out = np.empty(s.shape + (3,))
        for i, sg in enumerate(self.segments):
            m = idx == i
            if np.any(m):
                out[m] = sg.pose(s[m] - offs[i])
        return out

    def frenet(self, x: Any, y: Any, ops: Any = NUMPY_OPS) -> tuple[Any, Any]:
        """Route (s, e) of points (m). The active segment is chosen by the half-planes normal to the
        route at its joints, so the result is continuous (C1 in ``e`` at tangent joints)."""
        offs = self.offsets
        s_out, e_out = self.segments[-1].frenet(x, y, ops)
        s_out = s_out + offs[-1]
        for i in range(len(self.segments) - 2, -1, -1):
            sg = self.segments[i]
            jx, jy, jh = sg.end_pose()
            past = (x - jx) * np.cos(jh) + (y - jy) * np.sin(jh) >= 0.0
            s_i, e_i = sg.frenet(x, y, ops)
            s_out = ops.if_else(past, s_out, s_i + offs[i])
            e_out = ops.if_else(past, e_out, e_i)
        return s_out, e_out

    @cached_property
    def _joints(self) -> tuple[tuple[float, float, float, float, float], ...]:
        """Per segment but the last: (joint x, joint y, cos h, sin h, offset) of :meth:`frenet`'s half-planes."""
        offs = self.offsets
        out = []
        for i, sg in enumerate(self.segments[:-1]):
            jx, jy, jh = sg.end_pose()
            out.append((jx, jy, np.cos(jh), np.sin(jh), offs[i]))
        return tuple(out)

    def frenet_s(self, x: float, y: float) -> float:
        """Route progress s (m) of ONE point (floats): the same number as ``float(frenet(x, y)[0])`` (the
        same operations on the same constants; the first segment whose joint half-plane the point is not
        past, else the last), at a fraction of the cost of the array version."""
        for i, (jx, jy, c, s, off) in enumerate(self._joints):
            if not (x - jx) * c + (y - jy) * s >= 0.0:
                return float(self.segments[i].frenet_s(x, y) + off)
        return float(self.segments[-1].frenet_s(x, y) + self.offsets[-1])


@dataclass(frozen=True)
class IntersectionGeometry:
    """The four-way intersection of ``intersection-v0`` (defaults = highway-env 1.12's numbers)."""

    lane_width: float = LANE_WIDTH
    right_turn_radius: float = RIGHT_TURN_RADIUS
    left_turn_radius: float = LEFT_TURN_RADIUS
    access_length: float = ACCESS_LENGTH
    speed_limit: float = SPEED_LIMIT

    def __post_init__(self) -> None:
        for name in ("lane_width", "right_turn_radius", "left_turn_radius", "access_length", "speed_limit"):
            v = getattr(self, name)
            if not np.isfinite(v) or v <= 0:
                raise ValueError(f"{name} must be a finite positive number, got {v!r}")

    @property
    def outer_distance(self) -> float:
        """|coordinate| (m) at which the approach lanes end (11 m)."""
        return self.right_turn_radius + self.lane_width / 2

    @property
    def lane_centre(self) -> float:
        return self.lane_width / 2

    def robot_route(self) -> Route:
        """Ego: from the south (x=+2, heading -pi/2), left turn to the west exit (y=-2, heading pi)."""
        c, o, a, R = self.lane_centre, self.outer_distance, self.access_length, self.left_turn_radius
        return Route(
            "robot-left",
            (LineSegment((c, a + o), (c, o)),
             ArcSegment((-R + c, R - c), R, 0.0, -np.pi / 2),
             LineSegment((-o, -c), (-a - o, -c))),
            (("o0", "ir0", 0), ("ir0", "il1", 0), ("il1", "o1", 0)),
        )

    def human_routes(self) -> dict[str, Route]:
        """Oncoming car from the north (x=-2, heading +pi/2): ``straight`` (to "o0") and ``left``
        (to "o3": arc centre (11, -11), exit y=+2 heading 0), in the contracts' hypothesis order."""
        c, o, a, R = self.lane_centre, self.outer_distance, self.access_length, self.left_turn_radius
        approach = LineSegment((-c, -a - o), (-c, -o))
        return {
            "straight": Route("human-straight",
                              (approach, LineSegment((-c, -o), (-c, o)), LineSegment((-c, o), (-c, a + o))),
                              (("o2", "ir2", 0), ("ir2", "il0", 0), ("il0", "o0", 0))),
            "left": Route("human-left",
                          (approach, ArcSegment((R - c, -R + c), R, np.pi, np.pi / 2),
                           LineSegment((o, c), (a + o, c))),
                          (("o2", "ir2", 0), ("ir2", "il3", 0), ("il3", "o3", 0))),
        }

    def human_routes_3way(self) -> dict[str, Route]:
        """:meth:`human_routes` plus ``right``: the right turn (radius 9 m around (-11, -11)) into the
        west exit "o1", the robot's own exit lane (y = -2, heading pi). Order: straight, left, right."""
        c, o, a = self.lane_centre, self.outer_distance, self.access_length
        approach = LineSegment((-c, -a - o), (-c, -o))
        return {
            **self.human_routes(),
            "right": Route("human-right",
                           (approach, ArcSegment((-o, -o), self.right_turn_radius, 0.0, np.pi / 2),
                            LineSegment((-o, -c), (-a - o, -c))),
                           (("o2", "ir2", 0), ("ir2", "il1", 0), ("il1", "o1", 0))),
        }

    def on_road(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """True where (x, y) (m) is drivable: the four two-lane arms (|x| or |y| <= lane width), and the
        square inside the approaches minus the corner blocks, whose curbs are the right-turn lanes'
        inner edges (radius right_turn_radius - lane_width/2 around (+-11, +-11))."""
        x, y = np.asarray(x, float), np.asarray(y, float)
        o, w = self.outer_distance, self.lane_width
        arms = (np.abs(x) <= w) | (np.abs(y) <= w)
        inner = (np.abs(x) <= o) & (np.abs(y) <= o)
        curb = self.right_turn_radius - w / 2
        corner_d = np.hypot(np.abs(x) - o, np.abs(y) - o)
        return arms | (inner & (corner_d >= curb))

    def corridor_half_width(self, car_width: float = 2.0, margin: float = 0.0) -> float:
        """Largest |lateral offset| (m) from a lane centre line that keeps a car of ``car_width``
        inside its lane, minus ``margin`` (the optimiser's road-limit constraint)."""
        hw = self.lane_width / 2 - car_width / 2 - margin
        if hw <= 0:
            raise ValueError(f"car_width + 2*margin must be < lane_width={self.lane_width}, got {car_width}, {margin}")
        return hw

    def conflict_point(self) -> tuple[float, float]:
        """Where the robot's left turn crosses the human's straight route (about (-2, 1.62))."""
        R, c = self.left_turn_radius, self.lane_centre
        cx, cy = -R + c, R - c
        dy = np.sqrt(R**2 - (-c - cx) ** 2)
        return (-c, float(cy - dy))
