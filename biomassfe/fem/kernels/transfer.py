"""Transfer of nodal fields and cell state from an old mesh to a remeshed one.

After :func:`meshes.remesh` has rebuilt the current material domain, the solver moves its fields
onto the new mesh with two calls (plain numpy and numba, no DOLFINx)::

    new = meshes.remesh(old)
    loc = PointLocator(old.points, old.cells)            # optional: shared by both calls
    v_new = transfer_nodal(old, new, {"v": v}, locator=loc)["v"]
    state_new, mass_new, report = transfer_cell_state(
        old, new, state, model.state_variables(),
        particle_density=model.params.particle_density, cell_mass=cell_mass, locator=loc)

Both take the fields in the TriMesh node and cell order.

Nodal fields (velocity) are interpolated linearly (barycentric coordinates from
:class:`PointLocator`, a uniform bucket grid searched in compiled loops): exact for fields
linear in space. A new node outside the old domain takes the value at its projection.

Cell state (one material point per linear triangle) is carried as each array declares
(:class:`constitutive.base.Variable`). ``"mean"`` arrays (stresses, internal variables) take
the volume-weighted mean ``f_j = sum_i w_ij f_i / sum_i w_ij`` over the old cells ``i`` that new
cell ``j`` overlaps, where ``w_ij`` is the exact volume of the intersection of the two cells,
clipped on the fly per pair (``depth dA`` plane strain, ``2 pi r dA`` axisymmetric; no
supermesh is stored): a constant state is kept exactly, a smooth one with an error of the
order of the cell size. ``"majority"`` flags take the weighted majority; ``"reset"`` arrays
(diagnostic counters of the last update) start from zero.

Mass. The ``"solid_fraction"`` array, the void ratio, is not averaged as such: what carries
mass is the solid fraction ``1 / (1 + e)`` (the bulk density over ``rho_p``), whose
volume-weighted average keeps the mass to round-off where the new mesh fills the old polygon;
``e`` is recovered from it. With ``conservative="global"`` (default) the new solid fractions are
then scaled by ``M_before / M_after_raw`` so that the total mass is kept to round-off whatever
the domains (a new mesh reaching past the old boundary spreads the old mass over it); the factor
is reported in :class:`TransferReport` and logged. With ``conservative="local"`` each old cell
hands its mass to the new cells overlapping it instead, in proportion to the overlap: the total
is kept exactly and a change of the domain stays where it happened (a new cell's part beyond
the old boundary holds nothing; what a new boundary cut off goes into the cells beside the cut,
and on into their neighbours as far as none gets denser than the densest old cell,
:class:`_LocalRemap`). The solver's fixed cell masses (see :mod:`biomassfe.fem.kernels.mass`),
if passed, are transferred the same way as the density ``m_e / V_e`` and corrected to the same
total.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal, NamedTuple

import numba
import numpy as np

from constitutive.base import MAJORITY, MEAN, RESET, SOLID_FRACTION, State, Variable

if TYPE_CHECKING:  # pragma: no cover
    from meshes import TriMesh

__all__ = [
    "CellTransfer",
    "Location",
    "PointLocator",
    "TransferReport",
    "transfer_cell_state",
    "transfer_nodal",
]

logger = logging.getLogger(__name__)

TWO_PI = 2.0 * math.pi
#: Barycentric tolerance below which a point counts as inside a cell (on its edge).
INSIDE_TOL = 1e-12


#: barycentric coordinates of the centroid, the state's one point in a linear triangle
_CENTROID = np.full((1, 3), 1.0 / 3.0)


# --------------------------------------------------------------------------- point location
class Location(NamedTuple):
    """Where query points lie in a triangle mesh.

    Attributes
    ----------
    cell : (q,) int ndarray
        Containing cell (for a point outside: the cell nearest to it).
    barycentric : (q, 3) float ndarray
        Barycentric coordinates in that cell (for a point outside: of its projection onto the
        cell, so all >= 0); they reproduce the point to round-off when it is inside.
    distance : (q,) float ndarray
        Distance [m] from the point to the cell: 0 inside (or on an edge, to a relative
        tolerance of 1e-12), else how far the point was moved onto the old domain.
    """

    cell: np.ndarray
    barycentric: np.ndarray
    distance: np.ndarray

    @property
    def outside(self) -> np.ndarray:
        """Mask of the points found outside the mesh (and projected onto it)."""
        return self.distance > 0.0


@numba.njit(cache=True)
def _bin_range(lo, hi, origin, step, n):
    i0 = int(math.floor((lo - origin) / step))
    i1 = int(math.floor((hi - origin) / step))
    return min(max(i0, 0), n - 1), min(max(i1, 0), n - 1)


@numba.njit(cache=True)
def _build_grid(boxes, x0, y0, hx, hy, nx, ny):
    """CSR lists of the items whose box ``(xmin, xmax, ymin, ymax)`` overlaps each bin.

    Bin ``(i, j)`` is number ``j * nx + i``; returns ``(offsets, items)``.
    """
    m = boxes.shape[0]
    rng = np.empty((m, 4), dtype=np.int64)
    count = np.zeros(nx * ny + 1, dtype=np.int64)
    for e in range(m):
        i0, i1 = _bin_range(boxes[e, 0], boxes[e, 1], x0, hx, nx)
        j0, j1 = _bin_range(boxes[e, 2], boxes[e, 3], y0, hy, ny)
        rng[e, 0], rng[e, 1], rng[e, 2], rng[e, 3] = i0, i1, j0, j1
        for j in range(j0, j1 + 1):
            for i in range(i0, i1 + 1):
                count[j * nx + i + 1] += 1
    offsets = np.cumsum(count)
    items = np.empty(offsets[-1], dtype=np.int64)
    fill = offsets[:-1].copy()
    for e in range(m):
        for j in range(rng[e, 2], rng[e, 3] + 1):
            for i in range(rng[e, 0], rng[e, 1] + 1):
                b = j * nx + i
                items[fill[b]] = e
                fill[b] += 1
    return offsets, items


@numba.njit(cache=True)
def _barycentric(px, py, ax, ay, bx, by, cx, cy):
    """Barycentric coordinates of p in (a, b, c); NaN for a degenerate cell."""
    a2 = (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)
    if a2 == 0.0:
        return np.nan, np.nan, np.nan
    l1 = ((cx - px) * (ay - py) - (cy - py) * (ax - px)) / a2
    l2 = ((ax - px) * (by - py) - (ay - py) * (bx - px)) / a2
    return 1.0 - l1 - l2, l1, l2


@numba.njit(cache=True)
def _segment(px, py, ax, ay, bx, by):
    """Squared distance from p to segment ab and the parameter t of the closest point."""
    dx, dy = bx - ax, by - ay
    den = dx * dx + dy * dy
    t = ((px - ax) * dx + (py - ay) * dy) / den if den > 0.0 else 0.0
    t = min(max(t, 0.0), 1.0)
    ex, ey = ax + t * dx - px, ay + t * dy - py
    return ex * ex + ey * ey, t


@numba.njit(cache=True)
def _locate(
    points,
    cells,
    offsets,
    items,
    seg,
    seg_offsets,
    seg_items,
    x0,
    y0,
    hx,
    hy,
    nx,
    ny,
    query,
    tol,
    cell,
    bary,
    dist,
):
    """Containing (else nearest) cell of every query point, in place.

    ``seg`` ``(k, 3)``: boundary edges as (cell, local start vertex, local end vertex),
    listed per bin in ``seg_offsets``/``seg_items``: the point of a mesh nearest to a point
    outside it lies on its boundary.
    """
    for q in range(query.shape[0]):
        px, py = query[q, 0], query[q, 1]
        i = min(max(int(math.floor((px - x0) / hx)), 0), nx - 1)
        j = min(max(int(math.floor((py - y0) / hy)), 0), ny - 1)
        b = j * nx + i
        # 1) the cell of this bin that holds p most deeply (largest smallest coordinate).
        best, best_e = -np.inf, -1
        for k in range(offsets[b], offsets[b + 1]):
            e = items[k]
            n0, n1, n2 = cells[e, 0], cells[e, 1], cells[e, 2]
            l0, l1, l2 = _barycentric(
                px,
                py,
                points[n0, 0],
                points[n0, 1],
                points[n1, 0],
                points[n1, 1],
                points[n2, 0],
                points[n2, 1],
            )
            mn = min(l0, min(l1, l2))
            if mn > best:
                best, best_e = mn, e
                bary[q, 0], bary[q, 1], bary[q, 2] = l0, l1, l2
        if best_e >= 0 and best >= -tol:
            cell[q] = best_e
            dist[q] = 0.0
            continue
        # 2) outside: nearest boundary edge, searching rings of bins until no unseen bin can
        # hold a nearer one.
        best_d2 = np.inf
        r = 0
        while True:
            for jj in range(j - r, j + r + 1):
                if jj < 0 or jj >= ny:
                    continue
                edge_row = jj == j - r or jj == j + r
                ii = i - r
                while ii <= i + r:
                    if 0 <= ii < nx:
                        bb = jj * nx + ii
                        for k in range(seg_offsets[bb], seg_offsets[bb + 1]):
                            s = seg_items[k]
                            e, la, lb = seg[s, 0], seg[s, 1], seg[s, 2]
                            na, nb = cells[e, la], cells[e, lb]
                            d2, t = _segment(
                                px, py, points[na, 0], points[na, 1], points[nb, 0], points[nb, 1]
                            )
                            if d2 < best_d2:
                                best_d2 = d2
                                cell[q] = e
                                bary[q, 0], bary[q, 1], bary[q, 2] = 0.0, 0.0, 0.0
                                bary[q, la] = 1.0 - t
                                bary[q, lb] = t
                    ii += 1 if edge_row else 2 * r  # interior rows: only the two ends
            bound = np.inf  # distance from p to the nearest bin not yet searched
            if i - r > 0:
                bound = min(bound, px - (x0 + (i - r) * hx))
            if i + r < nx - 1:
                bound = min(bound, x0 + (i + r + 1) * hx - px)
            if j - r > 0:
                bound = min(bound, py - (y0 + (j - r) * hy))
            if j + r < ny - 1:
                bound = min(bound, y0 + (j + r + 1) * hy - py)
            if best_d2 < np.inf and best_d2 <= bound * bound:
                break
            if bound == np.inf:  # the whole grid has been searched
                break
            r += 1
        dist[q] = math.sqrt(best_d2)


def _boxes(p: np.ndarray) -> np.ndarray:
    """Bounding boxes ``(xmin, xmax, ymin, ymax)`` of point groups ``(m, k, 2)``."""
    return np.column_stack([p[..., 0].min(1), p[..., 0].max(1), p[..., 1].min(1), p[..., 1].max(1)])


class PointLocator:
    """Point location in a fixed triangle mesh through a uniform bucket grid.

    The grid is built once (about one bin per cell, each cell listed in the bins its bounding
    box overlaps); a query tests the cells of the point's bin and, for the rare point outside
    the mesh, searches rings of bins for the nearest boundary edge (a second grid of those).
    Compiled, linear in the number of queries.

    Parameters
    ----------
    points : (n, 2) float array_like
        Node coordinates [m].
    cells : (m, 3) int array_like
        Triangles, consistently oriented (either way); a degenerate cell is only found as the
        nearest cell of a point outside.
    """

    def __init__(self, points: np.ndarray, cells: np.ndarray) -> None:
        self.points = np.ascontiguousarray(points, dtype=float)
        self.cells = np.ascontiguousarray(cells, dtype=np.int64)
        if self.points.ndim != 2 or self.points.shape[1] != 2:
            raise ValueError(f"points: shape {self.points.shape}; expected (n, 2)")
        if self.cells.ndim != 2 or self.cells.shape[1] != 3 or len(self.cells) == 0:
            raise ValueError(f"cells: shape {self.cells.shape}; expected (m >= 1, 3)")
        used = self.points[np.unique(self.cells)]
        lo, hi = used.min(axis=0), used.max(axis=0)
        span = hi - lo
        pad = 1e-9 * max(float(span.max()), 1e-300)
        lo, span = lo - pad, span + 2 * pad
        p = self.points[self.cells]
        area = 0.5 * np.abs(
            (p[:, 1, 0] - p[:, 0, 0]) * (p[:, 2, 1] - p[:, 0, 1])
            - (p[:, 1, 1] - p[:, 0, 1]) * (p[:, 2, 0] - p[:, 0, 0])
        )
        m = len(self.cells)
        # Bin side ~ the mean cell size, but never more bins than about 2 per cell.
        side = max(math.sqrt(float(area.sum()) / m), math.sqrt(span[0] * span[1] / (2.0 * m)))
        self.nx = max(1, min(int(math.ceil(span[0] / side)), 4 * m))
        self.ny = max(1, min(int(math.ceil(span[1] / side)), 4 * m))
        self.x0, self.y0 = float(lo[0]), float(lo[1])
        self.hx, self.hy = float(span[0] / self.nx), float(span[1] / self.ny)
        self.offsets, self.items = _build_grid(
            _boxes(p), self.x0, self.y0, self.hx, self.hy, self.nx, self.ny
        )
        # Boundary edges (no twin in the opposite direction), for points outside the mesh.
        n = len(self.points)
        local = np.array([[0, 1], [1, 2], [2, 0]])
        directed = self.cells[:, local].reshape(-1, 2)
        key = directed[:, 0] * n + directed[:, 1]
        bnd = np.flatnonzero(~np.isin(directed[:, 1] * n + directed[:, 0], key))
        self.segments = np.column_stack([bnd // 3, local[bnd % 3]]).astype(np.int64)
        self.seg_offsets, self.seg_items = _build_grid(
            _boxes(self.points[directed[bnd]]),
            self.x0,
            self.y0,
            self.hx,
            self.hy,
            self.nx,
            self.ny,
        )

    def __call__(self, query: np.ndarray, tol: float = INSIDE_TOL) -> Location:
        """Locate ``query`` points ``(q, 2)`` [m]; see :class:`Location`.

        ``tol`` is the barycentric tolerance for a point on an edge to count as inside.
        """
        query = np.ascontiguousarray(query, dtype=float).reshape(-1, 2)
        nq = len(query)
        cell = np.full(nq, -1, dtype=np.int64)
        bary = np.zeros((nq, 3))
        dist = np.zeros(nq)
        if not np.all(np.isfinite(query)):
            raise ValueError("query: non-finite coordinates")
        _locate(
            self.points,
            self.cells,
            self.offsets,
            self.items,
            self.segments,
            self.seg_offsets,
            self.seg_items,
            self.x0,
            self.y0,
            self.hx,
            self.hy,
            self.nx,
            self.ny,
            query,
            float(tol),
            cell,
            bary,
            dist,
        )
        return Location(cell, bary, dist)


# --------------------------------------------------------------------------- nodal fields
def _check_meshes(old_mesh: TriMesh, new_mesh: TriMesh) -> None:
    """Refuse inverted or collapsed cells: the old mesh would overlap itself (a computation
    never carries on after an inverted cell) and the averages would count material twice."""
    for label, mesh in (("old_mesh", old_mesh), ("new_mesh", new_mesh)):
        area = mesh.cell_areas()
        if np.any(area <= 0.0):
            c = int(np.argmin(area))
            raise ValueError(
                f"{label}: cell {c} at {mesh.points[mesh.cells[c]].mean(axis=0).tolist()} has "
                f"area {area[c]:.3e} m^2; a transfer needs counter-clockwise cells of positive area"
            )


def transfer_nodal(
    old_mesh: TriMesh,
    new_mesh: TriMesh,
    fields: Mapping[str, np.ndarray],
    *,
    locator: PointLocator | None = None,
) -> dict[str, np.ndarray]:
    """Interpolate nodal fields linearly from ``old_mesh`` to the nodes of ``new_mesh``.

    Parameters
    ----------
    old_mesh, new_mesh : TriMesh
        The deformed mesh the fields live on and the new mesh of its domain.
    fields : mapping of str to (n_old, ...) array_like
        Nodal fields (e.g. the velocity ``(n_old, 2)`` [m/s]); any trailing shape.
    locator : PointLocator, optional
        A locator of ``old_mesh`` to reuse.

    Returns
    -------
    dict of str to (n_new, ...) ndarray
        The fields at the new nodes, exact for fields linear in space. A new node outside the old
        domain (round-off on the rebuilt boundary) takes the value at its projection.
    """
    _check_meshes(old_mesh, new_mesh)
    loc = (locator or PointLocator(old_mesh.points, old_mesh.cells))(new_mesh.points)
    nodes = old_mesh.cells[loc.cell]  # (n_new, 3)
    out = {}
    for name, values in fields.items():
        arr = np.asarray(values)
        if arr.shape[:1] != (old_mesh.n_points,):
            raise ValueError(f"{name}: shape {arr.shape}; expected ({old_mesh.n_points}, ...)")
        flat = arr.reshape(len(arr), -1).astype(float, copy=False)
        new = np.matmul(loc.barycentric[:, None, :], flat[nodes])[:, 0]
        out[name] = new.reshape((new_mesh.n_points, *arr.shape[1:]))
    return out


# --------------------------------------------------------------------------- overlaps
@numba.njit(cache=True)
def _clip(B, src, n, S, ax, ay, bx, by):
    """Clip the convex polygon ``B[src, :, :n]`` to the left of the line a -> b.

    The result goes to ``B[1 - src]``; ``S`` is scratch space. Returns its vertex count.
    """
    dst = 1 - src
    dx, dy = bx - ax, by - ay
    n_in = 0
    for i in range(n):
        S[i] = dx * (B[src, 1, i] - ay) - dy * (B[src, 0, i] - ax)
        if S[i] >= 0.0:
            n_in += 1
    if n_in == 0:
        return 0
    if n_in == n:
        for i in range(n):
            B[dst, 0, i], B[dst, 1, i] = B[src, 0, i], B[src, 1, i]
        return n
    m = 0
    for i in range(n):
        j = i + 1 if i + 1 < n else 0
        si, sj = S[i], S[j]
        if si >= 0.0:
            B[dst, 0, m], B[dst, 1, m] = B[src, 0, i], B[src, 1, i]
            m += 1
        if (si >= 0.0) != (sj >= 0.0):
            t = si / (si - sj)
            B[dst, 0, m] = B[src, 0, i] + t * (B[src, 0, j] - B[src, 0, i])
            B[dst, 1, m] = B[src, 1, i] + t * (B[src, 1, j] - B[src, 1, i])
            m += 1
    return m


@numba.njit(cache=True)
def _overlap_area(B, S, t0x, t0y, t1x, t1y, t2x, t2y, o0x, o0y, o1x, o1y, o2x, o2y):
    """Area and ``int x dA`` of triangle t (CCW) intersected with triangle o (CCW)."""
    B[0, 0, 0], B[0, 1, 0] = t0x, t0y
    B[0, 0, 1], B[0, 1, 1] = t1x, t1y
    B[0, 0, 2], B[0, 1, 2] = t2x, t2y
    n = _clip(B, 0, 3, S, o0x, o0y, o1x, o1y)
    if n < 3:
        return 0.0, 0.0
    n = _clip(B, 1, n, S, o1x, o1y, o2x, o2y)
    if n < 3:
        return 0.0, 0.0
    n = _clip(B, 0, n, S, o2x, o2y, o0x, o0y)
    if n < 3:
        return 0.0, 0.0
    ar = 0.0
    mx = 0.0
    for a in range(n):
        a1 = a + 1 if a + 1 < n else 0
        cr = B[1, 0, a] * B[1, 1, a1] - B[1, 0, a1] * B[1, 1, a]
        ar += cr
        mx += (B[1, 0, a] + B[1, 0, a1]) * cr
    return 0.5 * ar, mx / 6.0


@numba.njit(cache=True)
def _overlaps(old_pts, old_cells, offsets, items, x0, y0, hx, hy, nx, ny, new_pts, new_cells):
    """Exact overlaps of every new cell with the old cells (clipping, no supermesh kept).

    Returns ``(new, old, area, moment)``: one row per overlapping pair, sorted by new cell, with
    the overlap area [m^2] and its first moment ``int x dA`` [m^3] (x = r when axisymmetric).
    A new cell that overlaps no old cell gets one row with old cell -1 and zero area.
    """
    n_new = new_cells.shape[0]
    cap = 16 * n_new + 16
    tgt = np.empty(cap, dtype=np.int64)
    src = np.empty(cap, dtype=np.int64)
    area = np.empty(cap)
    mom = np.empty(cap)
    stamp = np.full(old_cells.shape[0], -1, dtype=np.int64)
    # A triangle clipped by three half-planes has at most 6 vertices; round-off near collinear
    # points can at worst double the count per clip (3 -> 24), so 32 slots always suffice.
    B = np.empty((2, 2, 32))
    S = np.empty(32)
    k = 0
    for c in range(n_new):
        # Work relative to the first vertex of the new cell (less cancellation in the sums).
        sx, sy = new_pts[new_cells[c, 0], 0], new_pts[new_cells[c, 0], 1]
        t1x, t1y = new_pts[new_cells[c, 1], 0] - sx, new_pts[new_cells[c, 1], 1] - sy
        t2x, t2y = new_pts[new_cells[c, 2], 0] - sx, new_pts[new_cells[c, 2], 1] - sy
        if t1x * t2y - t1y * t2x < 0.0:
            t1x, t1y, t2x, t2y = t2x, t2y, t1x, t1y
        txl, txh = min(0.0, min(t1x, t2x)), max(0.0, max(t1x, t2x))
        tyl, tyh = min(0.0, min(t1y, t2y)), max(0.0, max(t1y, t2y))
        i0, i1 = _bin_range(sx + txl, sx + txh, x0, hx, nx)
        j0, j1 = _bin_range(sy + tyl, sy + tyh, y0, hy, ny)
        found = False
        for j in range(j0, j1 + 1):
            for i in range(i0, i1 + 1):
                b = j * nx + i
                for t in range(offsets[b], offsets[b + 1]):
                    e = items[t]
                    if stamp[e] == c:
                        continue
                    stamp[e] = c
                    n0, n1, n2 = old_cells[e, 0], old_cells[e, 1], old_cells[e, 2]
                    o0x, o0y = old_pts[n0, 0] - sx, old_pts[n0, 1] - sy
                    o1x, o1y = old_pts[n1, 0] - sx, old_pts[n1, 1] - sy
                    o2x, o2y = old_pts[n2, 0] - sx, old_pts[n2, 1] - sy
                    if (
                        max(o0x, max(o1x, o2x)) <= txl
                        or min(o0x, min(o1x, o2x)) >= txh
                        or max(o0y, max(o1y, o2y)) <= tyl
                        or min(o0y, min(o1y, o2y)) >= tyh
                    ):
                        continue
                    o = (o1x - o0x) * (o2y - o0y) - (o1y - o0y) * (o2x - o0x)
                    if o == 0.0:
                        continue
                    if o < 0.0:  # clip against the cell taken counter-clockwise
                        o1x, o1y, o2x, o2y = o2x, o2y, o1x, o1y
                    ar, mx = _overlap_area(
                        B, S, 0.0, 0.0, t1x, t1y, t2x, t2y, o0x, o0y, o1x, o1y, o2x, o2y
                    )
                    if ar <= 0.0:
                        continue
                    if k == cap:
                        cap *= 2
                        tgt, src = _grow_int(tgt, cap), _grow_int(src, cap)
                        area, mom = _grow(area, cap), _grow(mom, cap)
                    tgt[k], src[k], area[k] = c, e, ar
                    mom[k] = mx + sx * ar
                    k += 1
                    found = True
        if not found:
            if k == cap:
                cap *= 2
                tgt, src = _grow_int(tgt, cap), _grow_int(src, cap)
                area, mom = _grow(area, cap), _grow(mom, cap)
            tgt[k], src[k], area[k], mom[k] = c, -1, 0.0, 0.0
            k += 1
    return tgt[:k], src[:k], area[:k], mom[:k]


@numba.njit(cache=True)
def _grow(a, cap):
    out = np.empty(cap)
    out[: a.shape[0]] = a
    return out


@numba.njit(cache=True)
def _grow_int(a, cap):
    out = np.empty(cap, dtype=np.int64)
    out[: a.shape[0]] = a
    return out


# --------------------------------------------------------------------------- cell state
@dataclass(frozen=True, kw_only=True)
class TransferReport:
    """What a state transfer did to the mass and where it had to extrapolate.

    Attributes
    ----------
    mass_before : float
        Mass on the old mesh [kg]: the sum of the cell masses if they were passed, else
        ``rho_p sum V / (1 + e)`` (per ``depth`` of slice; per revolution if axisymmetric).
    mass_after_raw : float
        The same on the new mesh before the global correction [kg].
    mass_after : float
        After the correction [kg] (``mass_before`` to round-off with ``"global"``).
    correction : float
        Factor applied to the new densities, ``mass_before / mass_after_raw`` (1.0 with
        ``conservative="none"``).
    void_ratio_correction : float
        Factor applied to the new solid fractions ``1 / (1 + e)`` (equal to ``correction``
        unless cell masses were passed; 1.0 with ``"none"`` or without a void ratio).
    uncovered : float
        Fraction of the new volume that lies outside the old domain (its state is that of the
        nearest old material); round-off when the new mesh fills the old boundary polygon.
    n_outside : int
        New nodes outside the old domain.
    max_projection : float
        Largest distance [m] from such a point to the old domain: how far any state had to be
        carried (round-off for a rebuilt boundary, more if the domains differ).
    n_pairs : int
        Overlapping (new, old) pairs the averages were taken over.
    over_cap : float
        With ``conservative="local"``: the share of the mass the new cells beside a cut
        received beyond the densest old cell's density and handed on (0 otherwise).
    spread : float
        The part of it the neighbours could not hold, spread over the whole sample.
    """

    mass_before: float
    mass_after_raw: float
    mass_after: float
    correction: float
    void_ratio_correction: float
    uncovered: float
    n_outside: int
    max_projection: float
    n_pairs: int
    over_cap: float = 0.0
    spread: float = 0.0

    @property
    def raw_drift(self) -> float:
        """Relative mass change without the correction, ``mass_after_raw / mass_before - 1``."""
        return self.mass_after_raw / self.mass_before - 1.0

    def __str__(self) -> str:
        return (
            f"state transfer: mass {self.mass_before:.9g} kg -> "
            f"{self.mass_after:.9g} kg (raw {self.mass_after_raw:.9g} kg, drift "
            f"{self.raw_drift:+.2e}, correction x{self.correction:.12f}); uncovered "
            f"{self.uncovered:.1e}, {self.n_outside} points outside the old domain by <= "
            f"{self.max_projection:.1e} m"
            + (f"; {self.over_cap:.1e} of the mass over the densest old cell handed on, "
               f"{self.spread:.1e} of it over the whole sample" if self.over_cap else "")
        )


class CellTransfer(NamedTuple):
    """Result of :func:`transfer_cell_state`.

    Attributes
    ----------
    state : State
        The declared state of the new cells.
    cell_mass : (m_new,) float ndarray or None
        New cell masses [kg] if old ones were passed.
    report : TransferReport
    """

    state: State
    cell_mass: np.ndarray | None
    report: TransferReport


def _cell_volumes(mesh: TriMesh, depth: float) -> np.ndarray:
    """Volume [m^3] of each cell: its area times ``2 pi r`` at the centroid (axisymmetric) or
    the slice ``depth``."""
    area = mesh.cell_areas()[:, None]
    if mesh.axisymmetric:
        centroid = np.matmul(_CENTROID, mesh.points[mesh.cells])  # (cells, 1, 2)
        return (area * (TWO_PI * centroid[..., 0])).reshape(-1)
    return (area * float(depth)).reshape(-1)


class _Pairs(NamedTuple):
    """Averaging weights: target ``tgt`` receives ``w`` [m^3] of source ``src`` (sorted by tgt)."""

    tgt: np.ndarray
    src: np.ndarray
    w: np.ndarray
    n_tgt: int

    @property
    def starts(self) -> np.ndarray:
        return np.flatnonzero(np.r_[True, self.tgt[1:] != self.tgt[:-1]])


class _Averager:
    """Weighted means over the pairs of every target (``np.add.reduceat`` on sorted pairs)."""

    def __init__(self, pairs: _Pairs) -> None:
        self.pairs = pairs
        self.starts = pairs.starts
        if len(self.starts) != pairs.n_tgt:
            raise ValueError("a new cell received no old state")
        self.wsum = np.add.reduceat(pairs.w, self.starts)
        if np.any(self.wsum <= 0):
            raise ValueError("a new cell received no weight")

    def mean(self, values: np.ndarray) -> np.ndarray:
        flat = values.reshape(len(values), -1)[self.pairs.src] * self.pairs.w[:, None]
        out = np.add.reduceat(flat, self.starts, axis=0) / self.wsum[:, None]
        return out.reshape((self.pairs.n_tgt, *values.shape[1:]))


#: with ``conservative="local"``, the share of its nearest old cell's density a new cell wholly
#: outside the old domain gets (a void the remesh closed holds next to no material)
UNCOVERED_SHARE = 1e-3
#: with ``conservative="local"``, how many rings of neighbours around a new cell that received
#: more than it can hold take its excess before the rest is spread over the whole sample
LOCAL_RINGS = 3


def _cell_adjacency(cells: np.ndarray):
    """Sparse (n, n) 0/1 matrix of the cells that share an edge."""
    from scipy import sparse

    from .patches import cell_neighbours

    cells = np.asarray(cells)
    nb = cell_neighbours(cells, int(cells.max()) + 1 if len(cells) else 0)
    rows = np.repeat(np.arange(len(cells)), 3)
    cols = nb.ravel()
    inner = cols >= 0
    n = len(cells)
    return sparse.csr_matrix((np.ones(int(inner.sum())), (rows[inner], cols[inner])),
                             shape=(n, n))


class _LocalRemap:
    """``conservative="local"``: an extensive quantity of the old cells (mass, solid volume)
    handed to the new cells. Each old cell gives its whole amount to the new cells that
    overlap it, in proportion to the overlap, so the total is kept exactly and a change of
    the domain stays where it happened: the material of a tongue or a fold the new boundary
    cut off goes into the new cells beside it, and the part of a new cell beyond the old
    boundary (a crack or a notch it closed) holds nothing. An old cell no new cell overlaps
    (a crumb left out) gives its amount to the new cell nearest to its centroid; a new cell
    wholly outside the old domain gets :data:`UNCOVERED_SHARE` of its nearest old cell's
    density (next to nothing, so that its void ratio is defined). No new cell is made denser
    than the densest old cell (:meth:`cap`)."""

    def __init__(self, old_mesh, new_mesh, pairs: _Pairs, fallback, v_old, v_new):
        real = ~np.asarray(fallback, dtype=bool)
        self.tgt, self.src, w = pairs.tgt[real], pairs.src[real], pairs.w[real]
        self.n_new = new_mesh.n_cells
        covered = np.bincount(self.src, weights=w, minlength=old_mesh.n_cells)
        self.share = w / covered[self.src]
        self.gone = np.flatnonzero(covered <= 0.0)
        self.home = np.empty(0, dtype=np.int64)
        if len(self.gone):
            centre = old_mesh.points[old_mesh.cells[self.gone]].mean(axis=1)
            self.home = PointLocator(new_mesh.points, new_mesh.cells)(centre).cell
        self.empty_tgt = pairs.tgt[~real]
        self.empty_src = pairs.src[~real]
        self.v_old, self.v_new = np.asarray(v_old), np.asarray(v_new)
        self.adjacency = _cell_adjacency(np.asarray(new_mesh.cells))
        #: what the last :meth:`cap` did: (excess, kept in the rings, spread over the sample)
        #: as fractions of the total
        self.spill = (0.0, 0.0, 0.0)

    def __call__(self, amount: np.ndarray) -> np.ndarray:
        amount = np.asarray(amount, dtype=float)
        out = np.bincount(self.tgt, weights=self.share * amount[self.src],
                          minlength=self.n_new)
        np.add.at(out, self.home, amount[self.gone])
        floor = UNCOVERED_SHARE * amount[self.empty_src] / self.v_old[self.empty_src]
        np.add.at(out, self.empty_tgt, floor * self.v_new[self.empty_tgt])
        return out

    def cap(self, amount: np.ndarray, densest: float) -> np.ndarray:
        """``amount`` (per new cell) with no cell denser than ``densest`` (amount per volume,
        the densest old cell's), the total kept exactly.

        A cell over the limit (one beside a cut that received the cut-off part) keeps the
        limit and hands the excess on to its neighbours, in proportion to the room they have
        below the limit (a full neighbour passes it further), over :data:`LOCAL_RINGS`
        rings. What the rings cannot hold is spread over the whole sample, first into the
        room left anywhere, in proportion to it; only if no cell has room left is every cell
        scaled by one factor, the global correction on the excess alone. So a remesh cannot
        raise the densest solid fraction except by that last factor, ``1 + (what did not
        fit) / total``: remesh after remesh, no cell ratchets towards a void ratio of zero
        (a cap relative to the densest cell let one rise 10 % per remesh, and a dense hopper
        charge reached e = 0 that way)."""
        amount = np.array(amount, dtype=float)
        total = float(amount.sum())
        if total <= 0.0:
            return amount
        limit = densest * self.v_new
        excess = np.maximum(amount - limit, 0.0)
        first = float(excess.sum())
        if first <= 1e-14 * total:
            self.spill = (0.0, 0.0, 0.0)
            return amount
        amount -= excess
        adj = self.adjacency
        for _ in range(LOCAL_RINGS):
            room = np.maximum(limit - amount, 0.0)
            # a full neighbour takes a trace so that the excess can pass through it
            weight = room + 1e-9 * limit
            reach = adj @ weight
            has = (excess > 0) & (reach > 0)
            flow = np.zeros_like(excess)
            flow[has] = excess[has] / reach[has]
            amount += weight * (adj.T @ flow)
            excess[has] = 0.0
            excess += np.maximum(amount - limit, 0.0)
            amount = np.minimum(amount, limit)
        left = float(excess.sum())
        if left > 0.0:
            room = np.maximum(limit - amount, 0.0)
            free = float(room.sum())
            if free >= left:
                amount += room * (left / free)
            else:
                amount += room
                amount *= total / float(amount.sum())
        amount *= total / float(amount.sum())  # round-off of the passes
        self.spill = (first / total, (first - left) / total, left / total)
        return amount

    @staticmethod
    def densest(phi_old: np.ndarray) -> float:
        """The solid fraction no new cell may exceed: the densest old cell's (see
        :meth:`cap`)."""
        return float(phi_old.max())


def _overlap_pairs(
    old_mesh: TriMesh, new_mesh: TriMesh, locator: PointLocator, depth: float
) -> tuple[_Pairs, float, np.ndarray]:
    """Pairs of overlapping cells weighted by the overlap volume; the uncovered fraction; and
    which pairs stand in for an overlap (a new cell wholly outside the old domain takes the
    nearest old cell's state)."""
    tgt, src, area, mom = _overlaps(
        locator.points,
        locator.cells,
        locator.offsets,
        locator.items,
        locator.x0,
        locator.y0,
        locator.hx,
        locator.hy,
        locator.nx,
        locator.ny,
        np.ascontiguousarray(new_mesh.points),
        np.ascontiguousarray(new_mesh.cells),
    )
    w = TWO_PI * mom if new_mesh.axisymmetric else area * float(depth)
    v_new = _cell_volumes(new_mesh, depth)
    covered = np.bincount(tgt, weights=w, minlength=new_mesh.n_cells)
    uncovered = float(max(v_new.sum() - covered.sum(), 0.0) / v_new.sum())
    lost = src < 0
    if np.any(lost):  # a new cell wholly outside the old domain: the nearest old cell's state
        centre = new_mesh.points[new_mesh.cells[tgt[lost]]].mean(axis=1)
        src = src.copy()
        w = w.copy()
        src[lost] = locator(centre).cell
        w[lost] = v_new[tgt[lost]]
    return _Pairs(tgt, src, w, new_mesh.n_cells), uncovered, lost


def transfer_cell_state(
    old_mesh: TriMesh,
    new_mesh: TriMesh,
    state: State,
    declared: Mapping[str, Variable],
    *,
    particle_density: float = 1.0,
    cell_mass: np.ndarray | None = None,
    conservative: Literal["global", "local", "none"] = "global",
    depth: float = 1.0,
    locator: PointLocator | None = None,
) -> CellTransfer:
    """Carry the cell state of ``old_mesh`` onto ``new_mesh`` (see the module docstring).

    Parameters
    ----------
    old_mesh, new_mesh : TriMesh
        The deformed mesh the state lives on and the new mesh of its domain.
    state : State
        Plugin state on ``old_mesh``, one row per cell in the TriMesh cell order.
    declared : mapping of str to Variable
        ``model.state_variables()``: the trailing shape of every array and how it transfers.
        The state must hold exactly these arrays (an undeclared one would be lost silently),
        and at most one of them is the ``"solid_fraction"`` (the void ratio).
    particle_density : float
        ``rho_p`` [kg/m^3] that turns solid volumes into masses (the default 1.0 reports solid
        volumes [m^3]); it cancels out of the transferred void ratio.
    cell_mass : (n_old_cells,) float array_like, optional
        The solver's fixed cell masses [kg]; transferred as the density ``m_e / V_e`` and
        returned for the new cells.
    conservative : {"global", "local", "none"}
        ``"global"``: scale the new densities (solid fractions, cell masses) so the total mass
        equals the old one; ``"local"``: each old cell's mass goes to the new cells that overlap
        it, in proportion to the overlap (:class:`_LocalRemap`); ``"none"``: keep the raw
        averages.
    depth : float
        Out-of-plane thickness [m] of a plane-strain slice (masses only; ignored when
        axisymmetric, where the volume element is ``2 pi r``).
    locator : PointLocator, optional
        A locator of ``old_mesh`` to reuse.

    Returns
    -------
    CellTransfer
        ``(state, cell_mass, report)``; the report is also logged (INFO).

    Raises
    ------
    ValueError
        For a state that does not match ``declared`` or the mesh, an unknown option, a cell of
        non-positive area, a non-positive new density, a new void ratio of zero or below, or a
        non-finite result.
    """
    if conservative not in ("global", "local", "none"):
        raise ValueError(f"conservative = {conservative!r}; allowed: 'global', 'local', 'none'")
    if old_mesh.axisymmetric != new_mesh.axisymmetric:
        raise ValueError("old_mesh and new_mesh differ in axisymmetry")
    _check_meshes(old_mesh, new_mesh)
    if set(state.fields) != set(declared):
        raise ValueError(
            f"state holds {sorted(state.fields)} but the model declares {sorted(declared)}"
        )
    for name, var in declared.items():
        arr = state.fields[name]
        if arr.shape != (old_mesh.n_cells, *tuple(var.shape)):
            raise ValueError(
                f"state.{name}: shape {arr.shape}; expected {(old_mesh.n_cells, *var.shape)}"
            )
    carriers = [name for name, var in declared.items() if var.transfer == SOLID_FRACTION]
    if len(carriers) > 1:
        raise ValueError(f"state: {carriers} all declare the solid fraction; at most one may")
    void_ratio = carriers[0] if carriers else None
    loc = locator or PointLocator(old_mesh.points, old_mesh.cells)

    pairs, uncovered, fallback = _overlap_pairs(old_mesh, new_mesh, loc, depth)
    where = loc(new_mesh.points)
    avg = _Averager(pairs)
    new_fields: dict[str, np.ndarray] = {}
    for name, var in declared.items():
        arr = state.fields[name]
        if var.transfer == MEAN:
            new_fields[name] = avg.mean(arr.astype(float, copy=False)).astype(arr.dtype)
        elif var.transfer == MAJORITY:
            new_fields[name] = avg.mean(arr.astype(float)) >= 0.5
        elif var.transfer == RESET:
            new_fields[name] = np.zeros((new_mesh.n_cells, *var.shape), dtype=arr.dtype)

    # Mass: average the solid fraction 1/(1+e) (bulk density / rho_p), then correct globally.
    v_old = _cell_volumes(old_mesh, depth)
    v_new = _cell_volumes(new_mesh, depth)
    rho_p = float(particle_density)
    e_mass = (math.nan, math.nan, 1.0)
    remap = None
    if void_ratio is not None:
        phi_old = 1.0 / (1.0 + np.asarray(state.fields[void_ratio], dtype=float))
        if conservative == "local":
            remap = _LocalRemap(old_mesh, new_mesh, pairs, fallback, v_old, v_new)
            phi_cap = remap.densest(phi_old)
            phi_new = remap.cap(remap(phi_old * v_old), phi_cap) / v_new
        else:
            phi_new = avg.mean(phi_old)
        before, raw = rho_p * float(phi_old @ v_old), rho_p * float(phi_new @ v_new)
        fac = before / raw if conservative == "global" else 1.0
        phi_new *= fac
        if np.any(phi_new <= 0):
            raise ValueError(f"{void_ratio}: the transferred solid fraction is not positive")
        if np.any(phi_new >= 1.0):
            bad = np.flatnonzero(phi_new >= 1.0)
            raise ValueError(f"{void_ratio}: the transfer would leave {len(bad)} new cells "
                             f"(the first: {bad[0]}) with no voids (solid fraction "
                             f"{phi_new[bad].max():.4g} >= 1; densest old cell "
                             f"{phi_old.max():.4g})")
        new_fields[void_ratio] = (1.0 / phi_new - 1.0).astype(state.fields[void_ratio].dtype)
        e_mass = (before, raw, fac)

    new_mass = None
    masses = e_mass
    if cell_mass is not None:
        m_old = np.asarray(cell_mass, dtype=float).reshape(-1)
        if m_old.shape != (old_mesh.n_cells,):
            raise ValueError(f"cell_mass: shape {m_old.shape}; expected ({old_mesh.n_cells},)")
        rho_old = m_old / v_old
        if conservative == "local":
            if void_ratio is None:
                remap = _LocalRemap(old_mesh, new_mesh, pairs, fallback, v_old, v_new)
            new_mass = remap.cap(remap(m_old), float(rho_old.max()))
        else:
            new_mass = avg.mean(rho_old) * v_new
        before, raw = float(m_old.sum()), float(new_mass.sum())
        fac = before / raw if conservative == "global" else 1.0
        new_mass *= fac
        masses = (before, raw, fac)

    out = State(**{name: new_fields[name] for name in declared})
    for name, arr in out.fields.items():
        if np.issubdtype(arr.dtype, np.floating) and not np.all(np.isfinite(arr)):
            raise ValueError(f"state.{name}: non-finite values after the transfer")
    if new_mass is not None:
        after = float(new_mass.sum())
    elif void_ratio is not None:
        after = rho_p * float((1.0 / (1.0 + out.fields[void_ratio])) @ v_new)
    else:
        after = math.nan
    report = TransferReport(
        mass_before=masses[0],
        mass_after_raw=masses[1],
        mass_after=after,
        correction=masses[2],
        void_ratio_correction=e_mass[2],
        uncovered=uncovered,
        n_outside=int(np.count_nonzero(where.outside)),
        max_projection=float(where.distance.max(initial=0.0)),
        n_pairs=len(pairs.w),
        over_cap=remap.spill[0] if remap is not None else 0.0,
        spread=remap.spill[2] if remap is not None else 0.0,
    )
    logger.info("%s", report)
    return CellTransfer(out, new_mass, report)
