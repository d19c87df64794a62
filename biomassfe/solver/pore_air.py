"""The air in the pores of a bulk solid: Darcy flow through the moving skeleton.

A bulk that dilates must draw air into its pores, one that compacts must drive it out. For
grains as fine and light as milled wood (d50 about 1 mm, particle density 430 kg/m3) the
pressure it takes is not small beside the bulk's weight: where a discharging hopper's charge
loosens from 242 to about 220 kg/m3 over the last outlet width, the air drawn in through the
outlet needs a pressure gradient of the order of a tenth of rho_b g. The solid skeleton feels
that gradient as a body force against its motion.

With the grains and the air incompressible at these pressures and the air's inertia left out
(its density is 1/200 of the bulk's), the air's mass balance and Darcy's law for the flux
relative to the skeleton, ``q = -(k / mu_a) grad p``, give one elliptic equation for the gauge
pressure ``p`` at every instant:

    div((k / mu_a) grad p) = div v_s     in the material,
    p = 0                              on a surface open to the atmosphere,
    (k / mu_a) dp/dn = 0               on a wall, a symmetry line or an axis.

The mixture's momentum balance then carries the total stress ``sigma' - p I`` (tension
positive), the constitutive model the effective stress ``sigma'``; the coupling only takes
energy out of the motion (its power is ``b^T K^-1 b >= 0`` below). The permeability is
Kozeny-Carman's for a bed of grains of size ``d`` at porosity ``n = e / (1 + e)``:
``k = d^2 n^3 / (180 (1 - n)^2)`` (Carman 1937, with ``d`` the median size: for chips,
whose specific surface is larger than a sphere's of the same sieve size, an upper bound on
the permeability and so a lower bound on the air's effect).

Discretisation, on the solver's linear triangles: ``p`` is linear (nodal), the dilatation the
cell's anti-locked volumetric strain rate ``theta``; ``K p = -b`` with ``K_ij = int (k/mu_a)
grad N_i . grad N_j`` and ``b_i = int theta N_i``, the open boundary nodes fixed at zero. The
internal force takes the cell mean of ``p`` into the mean stress, the transpose of ``b``'s map,
so the discrete power balance holds. The system is small at the sizes this couples to (a
hopper's 1e3 nodes): every rank assembles and solves it whole (its owned cells' entries are
gathered), with a sparse LU factorisation renewed every ``PoreAir.every`` steps and solved
with the dilatation of every step (renewed every step or every 10 steps, the pilot hopper's
q_m over 3 s differs by 0.6 %; every 20 steps by 4.5 %, so 10 it is).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: dynamic viscosity of air at 20 C, Pa s
AIR_VISCOSITY = 1.81e-5
#: Kozeny-Carman constant for beds of grains (Carman 1937)
KOZENY_CARMAN = 180.0
#: boundary tags through which no air passes besides the walls (symmetry lines, axes)
SEALED_TAGS = ("symmetry", "axis")


@dataclass(frozen=True)
class PoreAir:
    """Air in the pores (module docstring).

    Attributes:
        particle_size: m, the grain size ``d`` of Kozeny-Carman's permeability (> 0).
        viscosity: Pa s, the air's dynamic viscosity (> 0).
        every: assemble and factorise the conductance, and find the open boundary, every
            this many steps (>= 1); the pressure is solved for at every step with the step's
            dilatation. Geometry and permeability change over many steps.
    """

    particle_size: float
    viscosity: float = AIR_VISCOSITY
    every: int = 10

    def __post_init__(self):
        if not self.particle_size > 0.0:
            raise ValueError(f"PoreAir.particle_size = {self.particle_size!r}; allowed: "
                             "(0, inf) m")
        if not self.viscosity > 0.0:
            raise ValueError(f"PoreAir.viscosity = {self.viscosity!r}; allowed: (0, inf) Pa s")
        if not (isinstance(self.every, int) and self.every >= 1):
            raise ValueError(f"PoreAir.every = {self.every!r}; allowed: an integer >= 1")

    def permeability(self, void_ratio: np.ndarray) -> np.ndarray:
        """Kozeny-Carman permeability, m^2, at the void ratios ``e`` (>= 0)."""
        e = np.maximum(np.asarray(void_ratio, dtype=float), 0.0)
        n = e / (1.0 + e)
        return self.particle_size ** 2 * n ** 3 / (KOZENY_CARMAN * (1.0 - n) ** 2)

    def relaxation_time(self, void_ratio: np.ndarray, bulk_density: np.ndarray) -> np.ndarray:
        """``rho_b k / mu_a``, s, per cell: the time in which the air's drag stops a volume
        change of the cell's own size. The drag is applied explicitly, so a step longer than
        this is unstable (measured: a 19 mm outlet, compacted cells with e near 0.05, whose k
        is 2,000 times the pine's at e = 0.78 lower, crushed to e = 0 within a millisecond);
        at the pine's charging state it is 0.02 s, 200 times the hopper's step."""
        return (np.asarray(bulk_density, dtype=float) * self.permeability(void_ratio)
                / self.viscosity)


def _area_weight(x, cells, axisymmetric):
    """Cell areas and the volume weight of each (its centroid's r for an axisymmetric mesh,
    per radian of revolution; 1 in plane strain, per unit depth)."""
    p = x[cells]  # (c, 3, 2)
    a2 = ((p[:, 1, 0] - p[:, 0, 0]) * (p[:, 2, 1] - p[:, 0, 1])
          - (p[:, 2, 0] - p[:, 0, 0]) * (p[:, 1, 1] - p[:, 0, 1]))
    weight = p[:, :, 0].mean(axis=1) if axisymmetric else np.ones(len(cells))
    return 0.5 * a2, weight


def _conductance(x, cells, conductivity, axisymmetric):
    """Per cell the 3 x 3 matrix ``int C w grad N_i . grad N_j`` of ``K p = -b``."""
    p = x[cells]
    area, weight = _area_weight(x, cells, axisymmetric)
    b = np.stack([p[:, 1, 1] - p[:, 2, 1], p[:, 2, 1] - p[:, 0, 1],
                  p[:, 0, 1] - p[:, 1, 1]], axis=1)  # dN/dx * 2A
    c = np.stack([p[:, 2, 0] - p[:, 1, 0], p[:, 0, 0] - p[:, 2, 0],
                  p[:, 1, 0] - p[:, 0, 0]], axis=1)  # dN/dy * 2A
    with np.errstate(divide="ignore", invalid="ignore"):
        scale = np.where(area > 0.0, conductivity * weight / (4.0 * area), 0.0)
    return scale[:, None, None] * (b[:, :, None] * b[:, None, :] + c[:, :, None] * c[:, None, :])


def _distance_to_segment(pts, p0, p1):
    d = p1 - p0
    length2 = float(d @ d)
    s = np.clip(((pts - p0) @ d) / length2, 0.0, 1.0)
    foot = p0 + s[:, None] * d
    return np.hypot(*(pts - foot).T)


class DarcyPressure:
    """The pore-air pressure on one solver's mesh (module docstring); rebuilt with it.

    Args:
        air: the :class:`PoreAir` settings.
        dmesh: the solver's :class:`~biomassfe.fem.distributed.DistributedMesh`.
    """

    def __init__(self, air: PoreAir, dmesh):
        self.air = air
        self.dmesh = dmesh
        tm = dmesh.trimesh
        tags = [tm.names[t] for t in SEALED_TAGS if t in tm.names]
        sealed = tm.facets[np.isin(tm.facet_tags, tags)] if tags else np.empty((0, 2), int)
        #: global nodes on a symmetry line or an axis (no flux across them)
        self.sealed_gid = np.unique(sealed)
        self.n_global = tm.n_points
        #: the factorised conductance of the free nodes (None: not yet, or no free node)
        self._lu = None
        self._free = None
        #: no boundary open to the atmosphere (or a singular conductance): no pressure
        self._trapped = False

    def _gather(self, *arrays):
        comm = self.dmesh.comm
        if comm.size == 1:
            return arrays
        parts = comm.allgather(arrays)
        return tuple(np.concatenate([p[i] for p in parts]) for i in range(len(arrays)))

    def _topology(self, cells):
        """What depends on the cells only (kept until they change: a removal, a remesh)."""
        dm = self.dmesh
        n = self.n_global
        (gcells,) = self._gather(dm.node_gid[cells])
        # the boundary: edges of exactly one cell
        edges = np.sort(gcells[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
        key = edges[:, 0] * n + edges[:, 1]
        uniq, counts = np.unique(key, return_counts=True)
        bedge = np.stack([uniq[counts == 1] // n, uniq[counts == 1] % n], axis=1)
        bnd = np.unique(bedge)
        used = np.zeros(n, dtype=bool)
        used[gcells.ravel()] = True
        self._topo = {
            "cells": cells, "gcells": gcells, "bedge": bedge, "bnd": bnd, "used": used,
            "sealed": np.isin(bnd, self.sealed_gid),
            "rows": np.repeat(gcells, 3, axis=1).ravel(),
            "cols": np.tile(gcells, (1, 3)).ravel(),
            "flat": gcells.ravel(),
        }
        return self._topo

    def solve(self, x, cells, void_ratio, theta, walls, capture, refresh=True,
              volume=None) -> np.ndarray:
        """Nodal gauge pressure, Pa, at the solver's local nodes (collective).

        ``x``, ``cells``: the solver's local coordinates and owned cells; ``void_ratio``,
        ``theta``: per owned cell; ``walls``: the active :class:`RigidWall` s, whose contact
        seals a boundary node; ``capture``: m, the distance up to which a node touches one.
        ``refresh``: assemble and factorise the conductance and find the open boundary again
        (otherwise the last factorisation is solved with the new dilatation; a change of the
        cells always refreshes). ``volume``: optional, the cells' areas times their weight
        (per unit depth; per radian about the axis), where the caller has them. A region with
        no boundary open to the atmosphere gives non-finite values (the caller stops): its air
        would be trapped, which this model does not describe."""
        dm = self.dmesh
        topo = getattr(self, "_topo", None)
        if topo is None or topo["cells"] is not cells:
            topo = self._topology(cells)
            refresh = True
        if refresh or self._lu is None:
            self._factorise(x, cells, void_ratio, walls, capture)
        if self._trapped:
            return np.full(len(dm.node_gid), np.nan)
        n = self.n_global
        p = np.zeros(n)
        free = self._free
        if free.any():
            if volume is None:
                area, weight = _area_weight(x, cells, dm.axisymmetric)
                volume = area * weight
            (src,) = self._gather(theta * volume / 3.0)
            rhs = np.bincount(topo["flat"], weights=np.repeat(src, 3), minlength=n)
            p[free] = self._lu.solve(-rhs[free])
        return p[dm.node_gid]

    def _factorise(self, x, cells, void_ratio, walls, capture) -> None:
        from scipy.sparse import csc_matrix
        from scipy.sparse.linalg import splu

        dm = self.dmesh
        air = self.air
        topo = self._topo
        conductivity = air.permeability(void_ratio) / air.viscosity
        ke = _conductance(x, cells, conductivity, dm.axisymmetric)
        own = slice(0, dm.n_owned)
        ke, node_g, node_x = self._gather(ke, dm.node_gid[own], x[own])
        n = self.n_global
        bedge, bnd = topo["bedge"], topo["bnd"]
        pts = np.zeros((n, 2))
        pts[node_g] = node_x
        pts = pts[bnd]
        # a boundary edge is sealed when both its nodes are (against a wall, on a symmetry
        # line or an axis); the nodes of every other boundary edge are open to the atmosphere
        # (where a free surface meets a wall the node is open)
        sealed = topo["sealed"].copy()
        for w in walls:
            p0, p1 = w.points()
            reach = capture if w.capture is None else w.capture
            near = _distance_to_segment(pts, p0, p1) <= reach
            # behind the wall line, within its length, counts as touching too
            t = p1 - p0
            behind = (t[0] * (pts[:, 1] - p0[1]) - t[1] * (pts[:, 0] - p0[0])) < 0.0
            along = ((pts - p0) @ t) / float(t @ t)
            sealed |= near | (behind & (along >= 0.0) & (along <= 1.0))
        node_sealed = np.zeros(n, dtype=bool)
        node_sealed[bnd[sealed]] = True
        open_edges = ~(node_sealed[bedge[:, 0]] & node_sealed[bedge[:, 1]])
        fixed = np.zeros(n, dtype=bool)
        fixed[bedge[open_edges].ravel()] = True
        free = topo["used"] & ~fixed
        self._free = free
        self._lu = None
        self._trapped = bool(free.any() and not fixed.any())
        if not free.any() or self._trapped:
            return
        idx = np.full(n, -1, dtype=np.int64)
        nf = int(free.sum())
        idx[free] = np.arange(nf)
        rows, cols = idx[topo["rows"]], idx[topo["cols"]]
        keep = (rows >= 0) & (cols >= 0)
        K = csc_matrix((ke.ravel()[keep], (rows[keep], cols[keep])), shape=(nf, nf))
        try:
            # the conductance is symmetric positive definite: a symmetric ordering and no
            # pivoting (measured on a hopper's 755 unknowns: 1.6 ms against 2.3 ms with
            # pivoting and 2.8 ms with the default COLAMD)
            self._lu = splu(K, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                            options={"SymmetricMode": True})
        except RuntimeError:  # singular: a region sealed from the atmosphere
            self._trapped = True
