"""The one place that talks to gmsh: a re-entrant session and mesh extraction.

Every generator meshes a polygon through :func:`mesh_loops`, which

- works whether or not the caller has gmsh initialised: it initialises and finalises gmsh itself
  when nobody else did, and otherwise meshes in a fresh model, removes it afterwards, makes the
  caller's model current again and restores every option it changed;
- is deterministic: one thread, fixed algorithm (Frontal-Delaunay) and random seed;
- keeps gmsh quiet (``General.Terminal = 0``) and usable after an error (``finally`` blocks).

gmsh is imported lazily: importing it resets the SIGINT handler, which a user who only builds
``TriMesh`` objects (or runs the solver on a stored mesh) should not pay for.
"""

from __future__ import annotations

import itertools
import math
import os
import sys
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from typing import Any

import numpy as np

# Options set for every meshing call (and restored afterwards when the caller owns gmsh).
_OPTIONS: dict[str, float] = {
    "General.Terminal": 0,
    "General.Verbosity": 2,
    "General.NumThreads": 1,
    # report errors instead of throwing them: gmsh meshes the surfaces inside an OpenMP region,
    # and an exception thrown there terminates the process (a remesh that fails must instead
    # come back as an error the remesher can retry on); mesh_loops reads them from the logger
    "General.AbortOnError": 0,
    "Mesh.Algorithm": 6,  # Frontal-Delaunay: good triangle shapes, deterministic in serial
    "Mesh.RandomSeed": 1,
    "Mesh.ElementOrder": 1,
    "Mesh.RecombineAll": 0,
    "Mesh.MeshSizeFromPoints": 0,
    "Mesh.MeshSizeFromCurvature": 0,
    # Interior sizes are also interpolated from the boundary discretisation, so that a remeshed
    # polygon with densely spaced boundary vertices grades smoothly into the interior.
    "Mesh.MeshSizeExtendFromBoundary": 1,
    "Mesh.MeshSizeMin": 0,
    "Mesh.MeshSizeMax": 1e22,
    "Mesh.Smoothing": 2,
    "Mesh.SaveAll": 0,
}

_counter = itertools.count()


class MeshingError(RuntimeError):
    """gmsh could not mesh the loops it was given (its own error messages)."""


def _gmsh_initialized(gmsh: Any) -> bool:
    """Whether the gmsh API is initialised (gmsh 4.8 has no ``gmsh.isInitialized``).

    ``gmsh.model.list()`` returns ``[]`` before the first initialisation and raises after a
    finalisation, printing an error to stderr; that print is silenced here.
    """
    sys.stderr.flush()
    saved = os.dup(2)
    try:
        with open(os.devnull, "w") as devnull:
            os.dup2(devnull.fileno(), 2)
            try:
                return len(gmsh.model.list()) > 0
            except Exception:
                return False
    finally:
        os.dup2(saved, 2)
        os.close(saved)


@contextmanager
def gmsh_session() -> Iterator[Any]:
    """Yield the gmsh module with a fresh, current model and this package's options.

    Safe to nest inside a caller's own gmsh session: that session, its current model and its
    options are left as they were, also when meshing fails.
    """
    import gmsh

    owner = not _gmsh_initialized(gmsh)
    previous_model: str | None = None
    saved: dict[str, float] = {}
    if owner:
        gmsh.initialize(readConfigFiles=False)
    else:
        previous_model = gmsh.model.getCurrent()
        saved = {name: gmsh.option.getNumber(name) for name in _OPTIONS}
    model = f"biomassfe_meshes_{next(_counter)}"
    try:
        for name, value in _OPTIONS.items():
            gmsh.option.setNumber(name, value)
        gmsh.model.add(model)
        yield gmsh
    finally:
        if owner:
            gmsh.finalize()
        else:
            try:
                if model in gmsh.model.list():
                    gmsh.model.setCurrent(model)
                    gmsh.model.remove()
            finally:
                for name, value in saved.items():
                    gmsh.option.setNumber(name, value)
                if previous_model is not None and previous_model in gmsh.model.list():
                    gmsh.model.setCurrent(previous_model)


def _set_sampling(gmsh: Any, field: int, n: int) -> None:
    """Points per curve of a Distance field (the option is "Sampling" from gmsh 4.11 on).

    Chosen by version, not by trying one name and catching the error: gmsh reports errors
    here without raising (``General.AbortOnError`` is 0), so a wrong name would go unnoticed.
    """
    version = (int(gmsh.GMSH_API_VERSION_MAJOR), int(gmsh.GMSH_API_VERSION_MINOR))
    name = "Sampling" if version >= (4, 11) else "NumPointsPerCurve"
    gmsh.model.mesh.field.setNumber(field, name, n)


def mesh_loops(
    loops: Sequence[np.ndarray],
    surfaces: Sequence[Sequence[int]],
    h: float,
    curve_refinements: Sequence[tuple[Sequence[tuple[int, int]], float, float]] = (),
    point_refinements: Sequence[tuple[tuple[float, float], float, float]] = (),
    smoothing: int | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Mesh plane surfaces bounded by closed polygonal loops with gmsh.

    Parameters
    ----------
    loops : sequence of (n_i, 2) arrays
        Vertices of each closed loop (segment j joins vertex j to vertex j+1, cyclically).
    surfaces : sequence of sequences of int
        For each surface, the loop indices: the outer loop first, then its holes.
    h : float
        Target element size away from refinements [m].
    curve_refinements : sequence of (segments, size, radius)
        ``segments`` lists ``(loop, segment)`` pairs; the size is ``size`` on them and grows
        linearly to ``h`` at distance ``radius``.
    point_refinements : sequence of (point, size, radius)
        Same, around points.
    smoothing : int, optional
        Laplacian smoothing passes of gmsh (default that of this package's options, 2).

    Returns
    -------
    points : (n, 2) float
        Node coordinates of the nodes used by triangles, numbered compactly.
    cells : (m, 3) int
        Triangles, counter-clockwise.
    segments : (k, 2) int
        Boundary mesh segments, ordered with the material on the left.
    segment_source : (k, 2) int
        ``(loop, segment)`` of the polygon segment each mesh segment lies on.
    """
    with gmsh_session() as gmsh:
        geo = gmsh.model.geo
        curve_of: dict[tuple[int, int], int] = {}
        loop_tags = []
        lengths: dict[int, float] = {}
        for i, xy in enumerate(loops):
            pts = [geo.addPoint(float(x), float(y), 0.0) for x, y in xy]
            n = len(pts)
            curves = []
            for j in range(n):
                c = geo.addLine(pts[j], pts[(j + 1) % n])
                curve_of[(i, j)] = c
                lengths[c] = float(np.hypot(*(xy[(j + 1) % n] - xy[j])))
                curves.append(c)
            loop_tags.append(geo.addCurveLoop(curves))
        surface_tags = [geo.addPlaneSurface([loop_tags[k] for k in s]) for s in surfaces]
        geo.synchronize()

        if smoothing is not None:
            gmsh.option.setNumber("Mesh.Smoothing", int(smoothing))
        field = gmsh.model.mesh.field
        fields = []
        # the size h everywhere is the upper bound of the size (a constant MathEval field
        # would say the same at twice the meshing time); refinements go in a background field
        gmsh.option.setNumber("Mesh.MeshSizeMax", float(h))
        for segs, size, radius in curve_refinements:
            curves = sorted({curve_of[s] for s in segs})
            if not curves:
                continue
            dist = field.add("Distance")
            field.setNumbers(dist, "CurvesList", curves)
            longest = max(lengths[c] for c in curves)
            _set_sampling(gmsh, dist, int(min(4000, max(4, math.ceil(4 * longest / size)))))
            fields.append(_threshold(field, dist, size, h, radius))
        for (px, py), size, radius in point_refinements:
            dist = field.add("MathEval")
            field.setString(dist, "F", f"Sqrt((x-({px!r}))^2+(y-({py!r}))^2)")
            fields.append(_threshold(field, dist, size, h, radius))
        if fields:
            fmin = field.add("Min")
            field.setNumbers(fmin, "FieldsList", fields)
            field.setAsBackgroundMesh(fmin)

        # gmsh splits a curve into ceil(length / size) pieces, so a remeshed boundary whose
        # segments were stretched a little beyond h would come back at h/2. Short curves (the
        # polyline segments of a remesh) get round(length / size) pieces instead; long ones
        # (a generator's sides) are left to gmsh, which grades them along the size field.
        mids, lens, ids = [], [], []
        for (i, j), c in curve_of.items():
            xy = loops[i]
            mids.append(0.5 * (xy[j] + xy[(j + 1) % len(xy)]))
            lens.append(lengths[c])
            ids.append(c)
        size = size_at(np.array(mids), h, loops, curve_refinements, point_refinements)
        lens_a = np.array(lens)
        short = lens_a < 2.5 * size
        pieces = np.maximum(1, np.rint(lens_a / size)).astype(int)
        for c, n in zip(np.array(ids)[short], pieces[short], strict=True):
            gmsh.model.mesh.setTransfiniteCurve(int(c), int(n) + 1)

        gmsh.logger.start()
        try:
            gmsh.model.mesh.generate(2)
            errors = [m for m in gmsh.logger.get() if m.startswith("Error")]
        finally:
            gmsh.logger.stop()
        if errors:
            raise MeshingError("; ".join(errors))

        node_tags, coords, _ = gmsh.model.mesh.getNodes()
        node_tags = np.asarray(node_tags, dtype=np.int64)
        coords = np.asarray(coords, dtype=float).reshape(-1, 3)[:, :2]
        tri = []
        for s in surface_tags:
            types, _, conn = gmsh.model.mesh.getElements(2, s)
            for t, c in zip(types, conn, strict=True):
                if t != 2:  # 3-node triangle
                    raise RuntimeError(f"gmsh returned element type {t} in a surface")
                tri.append(np.asarray(c, dtype=np.int64).reshape(-1, 3))
        seg, src = [], []
        for key, c in curve_of.items():
            types, _, conn = gmsh.model.mesh.getElements(1, c)
            for t, e in zip(types, conn, strict=True):
                if t != 1:  # 2-node line
                    raise RuntimeError(f"gmsh returned element type {t} on a curve")
                e = np.asarray(e, dtype=np.int64).reshape(-1, 2)
                seg.append(e)
                src.append(np.tile(np.asarray(key, dtype=np.int64), (len(e), 1)))

    cells_g = np.concatenate(tri) if tri else np.zeros((0, 3), dtype=np.int64)
    segs_g = np.concatenate(seg) if seg else np.zeros((0, 2), dtype=np.int64)
    source = np.concatenate(src) if src else np.zeros((0, 2), dtype=np.int64)

    # Compact renumbering over the nodes that triangles use (drops geometry-only nodes).
    lookup = np.full(node_tags.max() + 1, -1, dtype=np.int64)
    lookup[node_tags] = np.arange(len(node_tags))
    used = np.unique(cells_g)
    new_index = np.full(node_tags.max() + 1, -1, dtype=np.int64)
    new_index[used] = np.arange(len(used))
    points = coords[lookup[used]]
    cells = new_index[cells_g]
    segments = new_index[segs_g]
    if segments.size and segments.min() < 0:
        raise MeshingError("gmsh produced a boundary segment whose nodes no triangle uses")

    cells = orient_ccw(points, cells)
    segments = orient_facets(cells, segments, len(points))
    return points, cells, segments, source


def size_at(
    x: np.ndarray,
    h: float,
    loops: Sequence[np.ndarray],
    curve_refinements: Sequence[tuple[Sequence[tuple[int, int]], float, float]] = (),
    point_refinements: Sequence[tuple[tuple[float, float], float, float]] = (),
) -> np.ndarray:
    """Target size at points ``x`` (n, 2): the numpy twin of the background field."""
    size = np.full(len(x), float(h))
    for segs, s_min, radius in curve_refinements:
        if not segs:
            continue
        a = np.array([loops[i][j] for i, j in segs])
        b = np.array([loops[i][(j + 1) % len(loops[i])] for i, j in segs])
        d = np.full(len(x), np.inf)
        for k in range(0, len(a), 64):  # chunks keep the (n, 64, 2) temporaries small
            ak, bk = a[k : k + 64], b[k : k + 64]
            ab = bk - ak
            rel = x[:, None, :] - ak[None]
            t = np.einsum("nkd,kd->nk", rel, ab) / np.einsum("kd,kd->k", ab, ab)
            foot = ak[None] + np.clip(t, 0.0, 1.0)[..., None] * ab[None]
            d = np.minimum(d, np.linalg.norm(x[:, None, :] - foot, axis=2).min(axis=1))
        size = np.minimum(size, s_min + (h - s_min) * np.clip(d / radius, 0.0, 1.0))
    for (px, py), s_min, radius in point_refinements:
        d = np.hypot(x[:, 0] - px, x[:, 1] - py)
        size = np.minimum(size, s_min + (h - s_min) * np.clip(d / radius, 0.0, 1.0))
    return size


def _threshold(field: Any, dist: int, size: float, h: float, radius: float) -> int:
    t = field.add("Threshold")
    field.setNumber(t, "InField", dist)
    field.setNumber(t, "SizeMin", float(size))
    field.setNumber(t, "SizeMax", float(h))
    field.setNumber(t, "DistMin", 0.0)
    field.setNumber(t, "DistMax", float(radius))
    return t


def orient_ccw(points: np.ndarray, cells: np.ndarray) -> np.ndarray:
    """Return ``cells`` with clockwise triangles flipped to counter-clockwise."""
    a, b, c = (points[cells[:, i]] for i in range(3))
    signed = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    if np.any(signed == 0.0):
        # a mesh that cannot be used, like one gmsh reports an error for (the remesher tries
        # again; a run does not stop on it)
        raise MeshingError("gmsh produced a degenerate (zero-area) triangle")
    out = cells.copy()
    flip = signed < 0
    out[flip, 1], out[flip, 2] = cells[flip, 2], cells[flip, 1]
    return out


def orient_facets(cells: np.ndarray, facets: np.ndarray, n_points: int) -> np.ndarray:
    """Order each boundary facet like the edge of its (CCW) cell: material on the left."""
    if len(facets) == 0:
        return facets
    directed = cells[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    keys = np.sort(directed[:, 0] * n_points + directed[:, 1])
    fkey = facets[:, 0] * n_points + facets[:, 1]
    pos = np.clip(np.searchsorted(keys, fkey), 0, len(keys) - 1)
    forward = keys[pos] == fkey
    out = facets.copy()
    out[~forward] = facets[~forward][:, ::-1]
    return out
