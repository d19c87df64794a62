"""Mesh a polygonal domain from its tagged boundary, and extract that boundary from a mesh.

This is the core every generator uses (each rig cross-section is a polygon with tagged sides)
and what the remesher calls when cells distort: take the current material boundary of a deformed
mesh with :func:`boundary_polylines`, hand it to :func:`mesh_polygon`, and the new mesh has the
same domain (every boundary vertex is kept, new nodes lie on the old segments) and the same facet
tags (a new node on a tagged segment splits it into pieces carrying that tag)::

    new = mesh_polygon(*boundary_polylines(old))     # or simply remesh(old)

Loops: the outer boundary of each material region runs counter-clockwise, holes clockwise
(orientation is fixed up automatically from nesting). Segment ``j`` of a loop joins vertex ``j``
to vertex ``j + 1`` (cyclically) and carries ``tags[j]``; tag 0 means untagged (no facet is
written for it).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import NamedTuple

import numba
import numpy as np

from . import tags as _tags
from ._gmsh import MeshingError, mesh_loops
from .errors import GeometryError, check_positive, check_real
from .trimesh import Refinement, TriMesh, Wall

__all__ = [
    "BoundaryLoops",
    "Refinement",
    "boundary_polylines",
    "inside_polygon",
    "mesh_polygon",
    "polygon_area",
    "remesh",
]


class BoundaryLoops(NamedTuple):
    """What :func:`boundary_polylines` returns; unpacks into :func:`mesh_polygon`'s arguments.

    Attributes
    ----------
    polylines : list of (n_i, 2) float arrays
        Closed loops (outer CCW, holes CW); the first vertex is not repeated at the end.
    tags : list of (n_i,) int arrays
        Tag of segment ``j`` (vertex ``j`` to ``j + 1``) of each loop.
    h : float
        Median boundary segment length of the source mesh [m].
    names : dict[str, int]
        Physical names of the source mesh.
    axisymmetric : bool
        Whether the source mesh is an (r, z) half-plane.
    """

    polylines: list[np.ndarray]
    tags: list[np.ndarray]
    h: float
    names: dict[str, int]
    axisymmetric: bool


def mesh_polygon(
    polylines: Sequence[np.ndarray],
    tags: Sequence[Sequence[int]],
    h: float | None = None,
    names: Mapping[str, int] | None = None,
    axisymmetric: bool = False,
    *,
    refine: Sequence[Refinement] = (),
    simplify_tol: float = 0.0,
    walls: Mapping[str, Wall] | None = None,
    params: Mapping[str, float] | None = None,
    max_cells: int = 2_000_000,
    smoothing: int | None = None,
) -> TriMesh:
    """Triangulate the region bounded by closed, tagged polylines.

    Parameters
    ----------
    polylines : sequence of (n_i, 2) array_like
        Closed loops of vertices [m], the first vertex not repeated. Any number of disjoint
        regions, each with any number of holes; loops must not touch or cross.
    tags : sequence of (n_i,) array_like of int
        Facet tag of each segment (``>= 0``; 0 = untagged, not written as a facet).
    h : float, optional
        Target element size [m]; default the median segment length of the polylines.
    names : mapping, optional
        Physical name -> tag; ``names["material"]`` is the cell tag (default 1). Only names
        whose tag occurs on the new mesh are kept.
    axisymmetric : bool
        The loops are (r, z) with ``r >= 0``.
    refine : sequence of Refinement
        Local refinements (by facet tag and/or point).
    simplify_tol : float
        Remove a vertex when it lies within this distance [m] of the chord joining its kept
        neighbours and both its segments carry the same tag (tag changes and corners stay). 0
        (default) keeps every vertex, so the domain is reproduced exactly; a positive value
        coarsens a finely resolved, nearly straight boundary. The area a loop gains or loses
        in all stays within ``simplify_tol * h / 4`` (vertices whose removal would take it
        further are kept): on a boundary that bulges one way, e.g. a spreading free surface,
        every removal cuts off area of the same sign, and repeated remeshing would
        accumulate it.
    walls, params : mapping, optional
        Passed through to the returned mesh.
    max_cells : int
        Refuse (GeometryError on ``h``) if the estimated number of triangles exceeds this.
    smoothing : int, optional
        gmsh Laplacian smoothing passes (default 2, as the generators); each pass costs about a
        fifth of the meshing time and moves interior nodes only.

    Returns
    -------
    TriMesh

    Raises
    ------
    GeometryError
        For malformed or self-intersecting loops, negative tags, bad sizes, or loops gmsh
        cannot mesh (its messages in the error).
    """
    loops, loop_tags = _clean_loops(polylines, tags)
    scale = _scale(loops)
    if axisymmetric:
        rmin = min(float(xy[:, 0].min()) for xy in loops)
        if rmin < -1e-12 * scale:
            raise GeometryError("polylines", f"min r = {rmin:g}", "r >= 0 for an axisymmetric mesh")
    if simplify_tol:
        tol = _check_nonneg("simplify_tol", simplify_tol)
        h_ref = float(h) if h is not None else float(
            np.median(np.concatenate([_seg_lengths(xy) for xy in loops])))
        budget = 0.25 * tol * h_ref
        simplified = [_simplify(xy, t, tol, budget)
                      for xy, t in zip(loops, loop_tags, strict=True)]
        loops = [s[0] for s in simplified]
        loop_tags = [s[1] for s in simplified]
    _check_simple(loops, scale)
    surfaces, loops, loop_tags = _nest(loops, loop_tags)

    if h is None:
        h = float(np.median(np.concatenate([_seg_lengths(xy) for xy in loops])))
    h = check_positive("h", h)
    area = polygon_area(loops)
    min_size = min([h] + [float(r.size) for r in refine])
    estimate = 2.31 * area / min_size**2
    if estimate > max_cells:
        raise GeometryError(
            "h",
            h,
            f"sizes giving at most max_cells={max_cells} triangles (estimate {estimate:.3g})",
        )

    curve_ref, point_ref = [], []
    for k, r in enumerate(refine):
        # A size above h has no effect (the background size is min(h, refinements)).
        size = check_positive(f"refine[{k}].size", r.size)
        radius = check_positive(f"refine[{k}].radius", r.radius)
        if r.tags:
            wanted = {int(t) for t in r.tags}
            segs = [
                (i, j)
                for i, t in enumerate(loop_tags)
                for j in np.flatnonzero(np.isin(t, list(wanted))).tolist()
            ]
            curve_ref.append((segs, size, radius))
        for p in r.points:
            point_ref.append(((float(p[0]), float(p[1])), size, radius))

    try:
        points, cells, segments, source = mesh_loops(loops, surfaces, h, curve_ref, point_ref,
                                                     smoothing=smoothing)
    except MeshingError as exc:
        raise GeometryError("polylines", f"{len(loops)} loop(s)",
                            f"loops gmsh can mesh (it said: {exc})") from exc

    seg_tags = np.array([loop_tags[i][j] for i, j in source], dtype=np.int64)
    keep = seg_tags > 0
    names = dict(names) if names is not None else {"material": _tags.MATERIAL}
    cell_tag = int(names.get("material", _tags.MATERIAL))
    names.setdefault("material", cell_tag)
    facets, facet_tags = segments[keep], seg_tags[keep]
    order = np.lexsort((facets[:, 0], facet_tags))  # deterministic, grouped by tag
    facets, facet_tags = facets[order], facet_tags[order]
    present = set(np.unique(facet_tags).tolist()) | {cell_tag}
    names = {n: int(t) for n, t in names.items() if int(t) in present}
    return TriMesh(
        points=points,
        cells=cells,
        cell_tags=np.full(len(cells), cell_tag, dtype=np.int64),
        facets=facets,
        facet_tags=facet_tags,
        names=names,
        axisymmetric=bool(axisymmetric),
        walls=dict(walls or {}),
        params=dict(params or {}),
        h=h,
        refine=tuple(refine),
    )


def boundary_polylines(mesh: TriMesh, default_tag: int | None = None) -> BoundaryLoops:
    """Closed boundary loops of a mesh with the facet tag of every segment.

    Parameters
    ----------
    mesh : TriMesh
        Any mesh with counter-clockwise cells (deformed or not).
    default_tag : int, optional
        Tag for boundary edges that carry no facet tag. Default: the mesh's ``free_surface``
        tag if it has one (a boundary nobody tagged is material exposed by flow, i.e. free),
        else 0 (untagged).

    Returns
    -------
    BoundaryLoops
        ``(polylines, tags, h, names, axisymmetric)``; outer loops counter-clockwise (largest
        first), holes clockwise, each loop starting at a vertex where the tag changes.

    Raises
    ------
    GeometryError
        If the boundary is not a set of disjoint simple loops (two loops share a vertex).
    """
    if default_tag is None:
        default_tag = mesh.names.get("free_surface", _tags.UNTAGGED)
    n = mesh.n_points
    directed = mesh.cells[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    key = directed[:, 0] * n + directed[:, 1]
    rev = directed[:, 1] * n + directed[:, 0]
    bnd = directed[~np.isin(rev, key)]
    starts, counts = np.unique(bnd[:, 0], return_counts=True)
    if np.any(counts > 1):
        v = int(starts[np.argmax(counts > 1)])
        raise GeometryError(
            "mesh",
            f"boundary vertex {v} at {mesh.points[v].tolist()}",
            "a boundary made of disjoint simple loops (two loops meet at this vertex)",
        )
    nxt = np.full(n, -1, dtype=np.int64)
    nxt[bnd[:, 0]] = bnd[:, 1]

    und = np.sort(mesh.facets, axis=1)
    fkeys = und[:, 0] * n + und[:, 1]
    forder = np.argsort(fkeys)
    fkeys, ftags = fkeys[forder], mesh.facet_tags[forder]

    visited = np.zeros(n, dtype=bool)
    loops, loop_tags = [], []
    for s in bnd[:, 0]:
        if visited[s]:
            continue
        ring = [int(s)]
        visited[s] = True
        v = int(nxt[s])
        while v != s:
            if v < 0 or visited[v]:
                raise GeometryError("mesh", f"boundary vertex {v}", "closed boundary loops")
            ring.append(v)
            visited[v] = True
            v = int(nxt[v])
        idx = np.asarray(ring, dtype=np.int64)
        a, b = idx, np.roll(idx, -1)
        k = np.minimum(a, b) * n + np.maximum(a, b)
        pos = np.clip(np.searchsorted(fkeys, k), 0, max(len(fkeys) - 1, 0))
        found = (fkeys[pos] == k) if len(fkeys) else np.zeros(len(k), dtype=bool)
        t = np.where(found, ftags[pos] if len(fkeys) else 0, default_tag).astype(np.int64)
        # Start at a tag change so that the first vertex is a corner of the tagging.
        change = np.flatnonzero(t != np.roll(t, 1))
        first = int(change[0]) if len(change) else 0
        loops.append(mesh.points[np.roll(idx, -first)].copy())
        loop_tags.append(np.roll(t, -first))

    order = sorted(range(len(loops)), key=lambda i: -_signed_area(loops[i]))
    lengths = np.linalg.norm(mesh.points[bnd[:, 1]] - mesh.points[bnd[:, 0]], axis=1)
    return BoundaryLoops(
        polylines=[loops[i] for i in order],
        tags=[loop_tags[i] for i in order],
        h=float(np.median(lengths)),
        names=dict(mesh.names),
        axisymmetric=mesh.axisymmetric,
    )


def remesh(
    mesh: TriMesh,
    h: float | None = None,
    *,
    refine: Sequence[Refinement] | None = None,
    simplify_tol: float = 0.0,
    default_tag: int | None = None,
) -> TriMesh:
    """Re-mesh the current domain of ``mesh``, keeping tags, walls, params and axisymmetry.

    Parameters
    ----------
    mesh : TriMesh
        The (deformed) mesh.
    h : float, optional
        Target size [m]; default the size ``mesh`` was made with (``mesh.h``), else the median
        boundary segment length of ``mesh``.
    refine : sequence of Refinement, optional
        Default the refinements ``mesh`` was made with (``mesh.refine``). Point refinements are
        fixed in space: pass new ones when the feature moved (e.g. the intruder edge).
    simplify_tol : see :func:`mesh_polygon`.
    default_tag : see :func:`boundary_polylines`.
    """
    loops = boundary_polylines(mesh, default_tag=default_tag)
    return mesh_polygon(
        loops.polylines,
        loops.tags,
        h if h is not None else (mesh.h if mesh.h is not None else loops.h),
        loops.names,
        loops.axisymmetric,
        refine=mesh.refine if refine is None else refine,
        simplify_tol=simplify_tol,
        walls=mesh.walls,
        params=mesh.params,
    )


# --------------------------------------------------------------------------- polygon helpers
def _check_nonneg(name: str, value: float) -> float:
    """``value`` as a float, ``0 <= value < inf``."""
    return check_real(name, value, 0.0, math.inf, lo_open=False)


def _signed_area(xy: np.ndarray) -> float:
    x, y = xy[:, 0], xy[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y))


def polygon_area(polylines: Sequence[np.ndarray]) -> float:
    """Area [m^2] enclosed by loops oriented outer CCW / holes CW (sum of signed areas)."""
    return float(sum(_signed_area(np.asarray(xy, dtype=float)) for xy in polylines))


def _seg_lengths(xy: np.ndarray) -> np.ndarray:
    return np.linalg.norm(np.roll(xy, -1, axis=0) - xy, axis=1)


def _scale(loops: Sequence[np.ndarray]) -> float:
    allp = np.concatenate(loops)
    return float(np.linalg.norm(allp.max(axis=0) - allp.min(axis=0)))


def _clean_loops(
    polylines: Sequence[np.ndarray], tags: Sequence[Sequence[int]]
) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Validate shapes and tags; drop zero-length segments and a repeated closing vertex."""
    if len(polylines) == 0:
        raise GeometryError("polylines", "[]", "at least one closed loop")
    if len(tags) != len(polylines):
        raise GeometryError("tags", f"{len(tags)} arrays", f"one per loop ({len(polylines)})")
    loops, loop_tags = [], []
    for i, (xy, t) in enumerate(zip(polylines, tags, strict=True)):
        xy = np.asarray(xy, dtype=float)
        t = np.asarray(t)
        if xy.ndim != 2 or xy.shape[1] != 2 or len(xy) < 3:
            raise GeometryError(f"polylines[{i}]", f"shape {xy.shape}", "shape (n >= 3, 2)")
        if not np.all(np.isfinite(xy)):
            raise GeometryError(f"polylines[{i}]", "non-finite coordinates", "finite values")
        if t.shape != (len(xy),) or (t.size and not np.issubdtype(t.dtype, np.integer)):
            raise GeometryError(
                f"tags[{i}]",
                f"shape {t.shape} dtype {t.dtype}",
                f"{len(xy)} integers, one per segment",
            )
        if np.any(t < 0):
            raise GeometryError(f"tags[{i}]", int(t.min()), "tags >= 0 (0 = untagged)")
        loops.append(xy)
        loop_tags.append(t.astype(np.int64))
    eps = 1e-12 * _scale(loops)
    out_xy, out_t = [], []
    for i, (xy, t) in enumerate(zip(loops, loop_tags, strict=True)):
        # A zero-length segment j merges vertex j+1 into vertex j; the next segment's tag wins.
        short = _seg_lengths(xy) <= eps
        if np.all(short):
            raise GeometryError(f"polylines[{i}]", "all vertices coincide", "a proper loop")
        keep_vertex = ~np.roll(short, 1)
        keep_seg = ~short
        xy2, t2 = xy[keep_vertex], t[keep_seg]
        # Realign: vertex k of the kept set starts the kept segment that follows it.
        vidx = np.flatnonzero(keep_vertex)
        sidx = np.flatnonzero(keep_seg)
        # Segment following kept vertex v is the first kept segment with index >= v.
        pos = np.searchsorted(sidx, vidx) % len(sidx)
        t2 = t[sidx[pos]]
        if len(xy2) < 3 or abs(_signed_area(xy2)) <= eps * _scale(loops):
            raise GeometryError(
                f"polylines[{i}]",
                f"{len(xy2)} distinct vertices",
                "a loop enclosing a positive area",
            )
        out_xy.append(xy2)
        out_t.append(t2)
    return out_xy, out_t


def _simplify(xy: np.ndarray, t: np.ndarray, tol: float, area_budget: float = math.inf
              ) -> tuple[np.ndarray, np.ndarray]:
    """Drop vertices within ``tol`` of the chord of their kept neighbours (same tag both sides)
    while the loop's net area change stays within ``area_budget``."""
    n = len(xy)
    change = np.flatnonzero(t != np.roll(t, 1))  # vertices where the tag changes
    start = int(change[0]) if len(change) else 0
    order = (np.arange(n) + start) % n
    p, tt = np.ascontiguousarray(xy[order], dtype=float), np.ascontiguousarray(t[order])
    kept_idx = _simplify_kernel(p, tt.astype(np.int64), float(tol), float(area_budget))
    out_xy, out_t = p[kept_idx], tt[kept_idx]
    if len(out_xy) < 3:
        return xy, t
    return out_xy, out_t


@numba.njit(cache=True)
def _run_area(p, first, last, end):
    """Signed area enclosed by the path ``p[first] .. p[last], p[end]`` and the chord back
    to ``p[first]`` (shoelace): what the loop loses (or, negative, gains) when the chord
    replaces the path; one sign convention along a loop, so the runs' areas add up."""
    a = 0.0
    x0, y0 = p[first, 0], p[first, 1]
    for j in range(first, last):
        a += (p[j, 0] - x0) * (p[j + 1, 1] - y0) - (p[j + 1, 0] - x0) * (p[j, 1] - y0)
    a += (p[last, 0] - x0) * (p[end, 1] - y0) - (p[end, 0] - x0) * (p[last, 1] - y0)
    return 0.5 * a


@numba.njit(cache=True)
def _simplify_kernel(p, tt, tol, area_budget):
    """Indices of the kept vertices of the greedy pass of :func:`_simplify` (compiled loop).

    ``tt[k]`` is the tag of segment ``p[k] -> p[k+1]``; a vertex is kept where the tag changes,
    where dropping it would move one of the vertices dropped since the last kept one further
    than ``tol`` from the chord (or outside its span), or where the area cut off by the
    chord, added to that of the runs already dropped, would exceed ``area_budget``.
    """
    n = p.shape[0]
    kept = np.empty(n, dtype=np.int64)
    kept[0] = 0
    m = 1
    cut = 0.0  # signed area of the runs dropped so far
    for k in range(1, n):
        nxt = (k + 1) % n
        last = kept[m - 1]
        if tt[k] != tt[k - 1]:
            cut += _run_area(p, last, k - 1, k)
            kept[m] = k
            m += 1
            continue
        ax, ay = p[last, 0], p[last, 1]
        abx, aby = p[nxt, 0] - ax, p[nxt, 1] - ay
        lab = math.hypot(abx, aby)
        ok = lab > 0.0
        for j in range(last + 1, k + 1):
            if not ok:
                break
            cx, cy = p[j, 0] - ax, p[j, 1] - ay
            d = abs(abx * cy - aby * cx) / lab
            s = (cx * abx + cy * aby) / (lab * lab)
            ok = d <= tol and s > 0.0 and s < 1.0
        if ok and abs(cut + _run_area(p, last, k, nxt)) <= area_budget:
            continue
        cut += _run_area(p, last, k - 1, k)
        kept[m] = k
        m += 1
    return kept[:m]


def _point_seg_dist(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    ab = b - a
    denom = np.einsum("ij,ij->i", ab, ab)
    s = np.clip(np.einsum("ij,ij->i", p - a, ab) / np.where(denom > 0, denom, 1.0), 0.0, 1.0)
    return np.linalg.norm(p - (a + s[:, None] * ab), axis=1)


def _orient(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    return (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])


def _check_simple(loops: Sequence[np.ndarray], scale: float) -> None:
    """Raise GeometryError if any two non-adjacent segments cross or touch."""
    p = np.concatenate(loops)
    q = np.concatenate([np.roll(xy, -1, axis=0) for xy in loops])
    loop_id = np.concatenate([np.full(len(xy), i) for i, xy in enumerate(loops)])
    seg_id = np.concatenate([np.arange(len(xy)) for xy in loops])
    size = np.concatenate([np.full(len(xy), len(xy)) for xy in loops])
    # Sweep along the longer extent: a pair can meet only if their intervals overlap.
    ext = p.max(axis=0) - p.min(axis=0)
    ax = int(np.argmax(ext))
    lo = np.minimum(p[:, ax], q[:, ax])
    hi = np.maximum(p[:, ax], q[:, ax])
    eps = 1e-10 * scale
    order = np.argsort(lo, kind="stable")
    lo_s, hi_s = lo[order], hi[order]
    end = np.searchsorted(lo_s, hi_s + eps, side="right")
    n = len(order)
    chunk = 200_000
    counts = np.maximum(end - np.arange(n) - 1, 0)
    i0 = 0
    while i0 < n:
        # Gather pairs (i, j), i < j < end[i], for as many i as fit in one chunk.
        csum = np.cumsum(counts[i0:])
        i1 = i0 + max(1, int(np.searchsorted(csum, chunk, side="right")))
        i1 = min(i1, n)
        ii = np.repeat(np.arange(i0, i1), counts[i0:i1])
        if len(ii):
            first = np.repeat(np.arange(i0, i1) + 1, counts[i0:i1])
            offs = np.arange(len(ii)) - np.repeat(
                np.cumsum(counts[i0:i1]) - counts[i0:i1], counts[i0:i1]
            )
            jj = first + offs
            a, b = order[ii], order[jj]
            same = loop_id[a] == loop_id[b]
            m = size[a]
            adjacent = same & (
                ((seg_id[a] + 1) % m == seg_id[b]) | ((seg_id[b] + 1) % m == seg_id[a])
            )
            a, b = a[~adjacent], b[~adjacent]
            if len(a):
                o1, o2 = _orient(p[a], q[a], p[b]), _orient(p[a], q[a], q[b])
                o3, o4 = _orient(p[b], q[b], p[a]), _orient(p[b], q[b], q[a])
                cross = (o1 * o2 < 0) & (o3 * o4 < 0)
                d = np.minimum.reduce(
                    [
                        _point_seg_dist(p[a], p[b], q[b]),
                        _point_seg_dist(q[a], p[b], q[b]),
                        _point_seg_dist(p[b], p[a], q[a]),
                        _point_seg_dist(q[b], p[a], q[a]),
                    ]
                )
                bad = cross | (d <= eps)
                if np.any(bad):
                    k = int(np.argmax(bad))
                    raise GeometryError(
                        "polylines",
                        f"segment {seg_id[a[k]]} of loop {loop_id[a[k]]} meets segment "
                        f"{seg_id[b[k]]} of loop {loop_id[b[k]]} near {p[a[k]].tolist()}",
                        "closed loops that neither cross nor touch",
                    )
        i0 = i1


def inside_polygon(points: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """Even-odd test of each of ``points`` ``(n, 2)`` against the closed loop ``xy``."""
    p = np.atleast_2d(np.asarray(points, dtype=float))
    a = np.asarray(xy, dtype=float)
    b = np.roll(a, -1, axis=0)
    x, y = p[:, :1], p[:, 1:2]
    cond = (a[None, :, 1] > y) != (b[None, :, 1] > y)
    dy = np.where(cond, b[None, :, 1] - a[None, :, 1], 1.0)
    xint = a[None, :, 0] + (y - a[None, :, 1]) * (b[None, :, 0] - a[None, :, 0]) / dy
    return np.count_nonzero(cond & (x < xint), axis=1) % 2 == 1


def _inside(pt: np.ndarray, xy: np.ndarray) -> bool:
    return bool(inside_polygon(pt, xy)[0])


def _nest(
    loops: list[np.ndarray], loop_tags: list[np.ndarray]
) -> tuple[list[list[int]], list[np.ndarray], list[np.ndarray]]:
    """Group loops into surfaces (outer + holes) and orient outer CCW, holes CW."""
    n = len(loops)
    depth = [sum(_inside(loops[i][0], loops[j]) for j in range(n) if j != i) for i in range(n)]
    parent: list[int | None] = [None] * n
    for i in range(n):
        if depth[i] % 2 == 1:  # a hole: its parent is the containing loop one level up
            cands = [
                j for j in range(n) if depth[j] == depth[i] - 1 and _inside(loops[i][0], loops[j])
            ]
            parent[i] = cands[0]
    out_xy, out_t = [], []
    for i in range(n):
        xy, t = loops[i], loop_tags[i]
        want_ccw = depth[i] % 2 == 0
        if (_signed_area(xy) > 0) != want_ccw:
            xy, t = xy[::-1].copy(), np.roll(t[::-1], -1)
        out_xy.append(xy)
        out_t.append(t)
    surfaces = [
        [i] + [k for k in range(n) if parent[k] == i] for i in range(n) if depth[i] % 2 == 0
    ]
    return surfaces, out_xy, out_t
