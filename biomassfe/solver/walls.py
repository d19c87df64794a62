"""Rigid analytic walls with kinematic Coulomb contact, and prescribed nodal velocities.

Walls
-----
A :class:`RigidWall` is a straight segment (a :class:`meshes.Wall`, material on its left, unit
normal ``n`` pointing into the material) that may translate with a prescribed velocity (sliding
hopper walls, a piston, a lid) and may be removed at a given time (a gate). Contact is
kinematic, enforced on the velocities after the explicit update, like Abaqus/Explicit's
kinematic contact: a node whose predicted position would cross the wall gets the normal
velocity that puts it exactly on the wall at the end of the step,

    v_n <- v_wall_n - g / dt          (g: the node's gap at the start of the step)

which is an inward impulse ``m dv_n`` (a node already behind the wall is pushed back no faster
than it moves, so that a small penetration at a wall's end cannot turn into an unbounded kick
as the step shrinks); the tangential relative velocity is then reduced by at
most ``tan(phi_w) dv_n`` (Coulomb friction in impulse form: stick if that stops it, else slide
with the friction impulse opposing the slip), or zeroed for a no-slip wall. Contact is
unilateral (no tension): a node moving away is left alone. The wall's reaction is the sum of
the impulses over the owned nodes divided by the step.

Candidates are all nodes on the material side of the wall line (gap ``>= -capture``) whose
projection falls on the segment; ``capture`` (default: a third of the median edge length)
tolerates the small penetration of a node that arrives at a wall's end.

Prescribed velocities
---------------------
:class:`Fix` prescribes velocity components of the nodes on tagged facets (symmetry lines,
the axis, a smooth or rough footing, the base of an incline): ``x=0.0`` holds the x velocity,
``y=lambda t: -v0`` drives it. A fix may be released at a time (the gate of the inclined plane
of thesis sec. 5.2.2 is a release of constraints). Reactions are reported like a wall's.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numba
import numpy as np

from meshes import Wall

Value = float | Callable[[float], float] | None


def _value(v: Value, t: float) -> float | None:
    if v is None:
        return None
    return float(v(t)) if callable(v) else float(v)


@dataclass(kw_only=True)
class RigidWall:
    """A rigid straight wall.

    Attributes:
        segment: the wall's position at ``t = t0`` (material on its left).
        name: for reports (reaction forces are keyed by it).
        friction_deg: wall friction angle phi_w, deg (0 = frictionless).
        no_slip: stick whatever the normal impulse (a rough, glued base).
        velocity: ``(vx, vy)`` m/s, constant, or a callable ``t -> (vx, vy)``; the wall is
            translated by its integral from ``t0``.
        t0: s, the time at which the wall is at ``segment``.
        open_at: s; the wall is removed from this time on (a gate); None = never.
        capture: m; nodes up to this far behind the wall line still count as touching (None:
            the solver sets a third of the median edge length).
    """

    segment: Wall
    name: str = "wall"
    friction_deg: float = 0.0
    no_slip: bool = False
    velocity: tuple[float, float] | Callable[[float], tuple[float, float]] = (0.0, 0.0)
    t0: float = 0.0
    open_at: float | None = None
    capture: float | None = None
    _offset: np.ndarray = field(default_factory=lambda: np.zeros(2), init=False, repr=False)
    _t_offset: float = field(default=0.0, init=False, repr=False)

    def __post_init__(self):
        if not (0.0 <= self.friction_deg < 90.0):
            raise ValueError(f"RigidWall {self.name!r}: friction_deg = {self.friction_deg!r}; "
                             "allowed: [0, 90)")
        self._t_offset = self.t0
        p0 = np.asarray(self.segment.p0, dtype=float)
        p1 = np.asarray(self.segment.p1, dtype=float)
        if np.allclose(p0, p1):
            raise ValueError(f"RigidWall {self.name!r}: the segment has zero length")

    @property
    def mu(self) -> float:
        return math.tan(math.radians(self.friction_deg))

    def velocity_at(self, t: float) -> np.ndarray:
        v = self.velocity(t) if callable(self.velocity) else self.velocity
        return np.asarray(v, dtype=float)

    def active(self, t: float) -> bool:
        return self.open_at is None or t < self.open_at

    def advance(self, t_from: float, dt: float) -> None:
        """Translate the wall over ``[t_from, t_from + dt]`` (midpoint velocity)."""
        if t_from < self._t_offset:
            return
        if callable(self.velocity) or self.velocity[0] or self.velocity[1]:
            self._offset = self._offset + dt * self.velocity_at(t_from + 0.5 * dt)
        self._t_offset = t_from + dt

    def points(self) -> tuple[np.ndarray, np.ndarray]:
        """Current end points."""
        p0 = np.asarray(self.segment.p0, dtype=float) + self._offset
        p1 = np.asarray(self.segment.p1, dtype=float) + self._offset
        return p0, p1

    def state(self) -> dict:
        """What a checkpoint must keep (the displacement so far)."""
        return {"offset": self._offset.tolist(), "t_offset": self._t_offset}

    def restore(self, data: dict) -> None:
        self._offset = np.asarray(data["offset"], dtype=float)
        self._t_offset = float(data["t_offset"])


@numba.njit(cache=True)
def _contact(x, v, active, mass, owned, p0x, p0y, tx, ty, length, vwx, vwy, dt, capture, mu,
             no_slip, impulse):
    nx, ny = -ty, tx
    tol = 1e-9 * length
    count = 0
    for a in range(x.shape[0]):
        if not active[a]:
            continue
        rx, ry = x[a, 0] - p0x, x[a, 1] - p0y
        gap = rx * nx + ry * ny
        if gap < -capture:
            continue
        s = rx * tx + ry * ty
        if s < -tol or s > length + tol:
            continue
        ux, uy = v[a, 0] - vwx, v[a, 1] - vwy
        vn = ux * nx + uy * ny
        if gap + dt * vn >= 0.0:
            continue
        vn_new = -gap / dt
        if gap < 0.0:
            # already behind the wall (it came round the wall's end, or a remesh left it
            # there): stop the penetration and push back no faster than the node moves, so
            # the push cannot grow as the step shrinks (-gap/dt would inject energy without
            # bound)
            vn_new = max(vn, min(vn_new, math.sqrt(ux * ux + uy * uy)))
        dvn = vn_new - vn
        vtx, vty = ux - vn * nx, uy - vn * ny
        if no_slip:
            keep = 0.0
        else:
            speed = np.sqrt(vtx * vtx + vty * vty)
            budget = mu * dvn
            keep = 1.0 - budget / speed if speed > budget else 0.0
        new_x = vwx + vn_new * nx + keep * vtx
        new_y = vwy + vn_new * ny + keep * vty
        if owned[a]:
            impulse[0] += mass[a] * (new_x - v[a, 0])
            impulse[1] += mass[a] * (new_y - v[a, 1])
            count += 1
        v[a, 0] = new_x
        v[a, 1] = new_y
    return count


def enforce_wall(wall: RigidWall, x: np.ndarray, v: np.ndarray, active: np.ndarray,
                 mass: np.ndarray, owned: np.ndarray, dt: float, t: float, capture: float,
                 impulse: np.ndarray) -> int:
    """Apply the kinematic contact of one wall to ``v`` in place (see the module docstring).

    Args:
        x: ``(nodes, 2)`` positions at the start of the step.
        v: ``(nodes, 2)`` velocities after the explicit update (to be corrected).
        active: ``(nodes,)`` bool, nodes that carry mass.
        mass: ``(nodes,)`` nodal masses; ``owned``: bool, the nodes this rank owns.
        dt: the step over which ``x`` will advance with ``v``.
        t: time at the start of the step (the wall's position is taken there).
        capture: tolerated penetration, m.
        impulse: ``(2,)`` accumulator of ``m dv`` over the owned nodes touched (the wall's
            impulse on the material).

    Returns:
        The number of owned nodes in contact.
    """
    p0, p1 = wall.points()
    seg = p1 - p0
    length = float(np.hypot(*seg))
    tx, ty = seg / length
    vw = wall.velocity_at(t + 0.5 * dt)
    return int(_contact(x, v, active, mass, owned, float(p0[0]), float(p0[1]), float(tx),
                        float(ty), length, float(vw[0]), float(vw[1]), float(dt),
                        float(capture), float(wall.mu), bool(wall.no_slip), impulse))


@numba.njit(cache=True)
def _contact_all(x, v, active, mass, owned, geo, no_slip, dt, sweeps, impulse, counts):
    """Every wall of ``geo`` (rows: p0x, p0y, tx, ty, length, vwx, vwy, capture, mu) in turn,
    ``sweeps`` times (a node in a corner meets two walls); ``counts[k]`` is the largest number
    of owned nodes wall k touched in a sweep."""
    for _ in range(sweeps):
        for k in range(geo.shape[0]):
            g = geo[k]
            n = _contact(x, v, active, mass, owned, g[0], g[1], g[2], g[3], g[4], g[5], g[6],
                         dt, g[7], g[8], no_slip[k], impulse[k])
            if n > counts[k]:
                counts[k] = n


def enforce_walls(walls, x: np.ndarray, v: np.ndarray, active: np.ndarray, mass: np.ndarray,
                  owned: np.ndarray, dt: float, t: float, capture: float,
                  impulse: np.ndarray) -> np.ndarray:
    """:func:`enforce_wall` for several walls at once, in one compiled call (twice over when
    there are several walls). ``impulse``: ``(len(walls), 2)`` accumulators; returns the number
    of owned nodes each wall touched."""
    k = len(walls)
    geo = np.empty((k, 9))
    flags = np.zeros(k, dtype=np.bool_)
    for j, w in enumerate(walls):
        p0, p1 = w.points()
        seg = p1 - p0
        length = math.hypot(seg[0], seg[1])
        vw = w.velocity_at(t + 0.5 * dt)
        geo[j] = (p0[0], p0[1], seg[0] / length, seg[1] / length, length, vw[0], vw[1],
                  capture if w.capture is None else w.capture, w.mu)
        flags[j] = w.no_slip
    counts = np.zeros(k, dtype=np.int64)
    _contact_all(x, v, active, mass, owned, geo, flags, float(dt), 2 if k > 1 else 1, impulse,
                 counts)
    return counts


@numba.njit(cache=True)
def prescribe_velocity(v, nodes, set_x, vx, set_y, vy, mass, owned, impulse):
    """Set the x (``set_x > 0``) and y (``set_y > 0``) velocity of ``nodes``; add ``m dv`` over
    the owned ones to ``impulse``."""
    for a in nodes:
        dx = vx - v[a, 0] if set_x > 0.0 else 0.0
        dy = vy - v[a, 1] if set_y > 0.0 else 0.0
        if owned[a]:
            impulse[0] += mass[a] * dx
            impulse[1] += mass[a] * dy
        v[a, 0] += dx
        v[a, 1] += dy


@dataclass(kw_only=True)
class Fix:
    """Prescribed velocity components on the nodes of tagged facets (or a node predicate).

    Attributes:
        tags: facet names whose nodes are constrained, e.g. ``("symmetry",)``, ``("axis",)``.
        x, y: the prescribed velocity component (m/s), a number, a callable of time, or None
            (free).
        name: for reports (reactions are keyed by it).
        where: optional predicate on the initial coordinates ``(n, 2) -> (n,) bool`` selecting
            nodes instead of (or in addition to, intersected with) ``tags``.
        release_at: s; the constraint is dropped from this time on; None = never.
        start_at: s; the constraint holds from this time on (a lid ring fixed after a
            preload); None = from the start.
    """

    tags: tuple[str, ...] = ()
    x: Value = None
    y: Value = None
    name: str = "fix"
    where: Callable[[np.ndarray], np.ndarray] | None = None
    release_at: float | None = None
    start_at: float | None = None

    def active(self, t: float) -> bool:
        return (self.release_at is None or t < self.release_at) and (
            self.start_at is None or t >= self.start_at)

    def values(self, t: float) -> tuple[float | None, float | None]:
        return _value(self.x, t), _value(self.y, t)


@dataclass(frozen=True)
class SideWalls:
    """Friction of the two flat plates that bound a plane-strain slice out of plane.

    A plane-strain model of a rig of finite depth (the hopper's 0.4 m between steel plates,
    thesis sec. 4.2.2) leaves out the friction of those plates. Each plate carries the normal
    stress ``-sigma_zz`` of the material against it and resists the in-plane motion with a
    Coulomb traction ``tan(phi_s) (-sigma_zz)``, opposite to the velocity. Averaged over the
    depth ``spacing`` this is a body force of at most ``2 tan(phi_s) (-sigma_zz) / spacing`` per
    unit volume, applied like a wall's friction in impulse form: it slows a moving node by at
    most that impulse and holds a node it can stop (stick).

    Attributes:
        friction_deg: plate friction angle phi_s, deg, in [0, 90).
        spacing: m, the distance between the plates (the rig's depth L), > 0.
    """

    friction_deg: float
    spacing: float

    def __post_init__(self):
        if not (0.0 <= self.friction_deg < 90.0):
            raise ValueError(f"SideWalls.friction_deg = {self.friction_deg!r}; allowed: [0, 90)")
        if not self.spacing > 0.0:
            raise ValueError(f"SideWalls.spacing = {self.spacing!r}; allowed: (0, inf) m")

    @property
    def mu(self) -> float:
        return math.tan(math.radians(self.friction_deg))


@numba.njit(cache=True)
def side_friction_forces(cells, stress, volume, coefficient, out):
    """``out[a] +=`` a third of each cell's largest side-plate friction force, N per unit depth
    of the model: ``coefficient * max(-sigma_zz, 0) * volume`` with ``coefficient = 2 tan(phi_s)
    / spacing`` (``out`` zeroed by the caller)."""
    for e in range(cells.shape[0]):
        s = -stress[e, 2, 2]
        if s <= 0.0:
            continue
        share = coefficient * s * volume[e] / 3.0
        for k in range(3):
            out[cells[e, k]] += share


@numba.njit(cache=True)
def apply_side_friction(v, budget, inv_mass, dt):
    """Reduce each node's speed by at most ``dt budget / m`` (Coulomb impulse opposite to the
    velocity); a node it can stop is stopped. In place."""
    for a in range(v.shape[0]):
        dv = dt * budget[a] * inv_mass[a]
        if dv <= 0.0:
            continue
        s = math.sqrt(v[a, 0] * v[a, 0] + v[a, 1] * v[a, 1])
        if s <= dv:
            v[a, 0] = 0.0
            v[a, 1] = 0.0
        else:
            k = 1.0 - dv / s
            v[a, 0] *= k
            v[a, 1] *= k
