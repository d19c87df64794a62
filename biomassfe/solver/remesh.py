"""Remeshing of the deformed material and transfer of the solver state.

When cells distort (the smallest angle of a cell falls below a threshold) the current material
domain is meshed again and the run goes on on the new mesh:

1. gather the active cells, node positions and velocities, the plugin state and the cell
   masses on rank 0 (in the global numbering of :class:`~biomassfe.fem.distributed.
   DistributedMesh`);
2. rebuild a :class:`meshes.TriMesh` of the active cells, keeping the facet tags (a boundary
   edge nobody tagged -- e.g. exposed by removed cells -- becomes ``free_surface``), and mesh
   its boundary again with :func:`meshes.remesh` (every boundary vertex is kept, so the domain is
   the same up to ``simplify_tol``);
3. transfer (:mod:`biomassfe.fem.kernels.transfer`), each state array as the model declares it
   (:class:`constitutive.base.Variable`): each new cell takes the volume-weighted mean of the
   old cells it overlaps (exact intersection volumes) -- stresses, internal variables, the
   solid fraction ``1/(1+e)`` and the density of the fixed cell masses, so the raw mass is
   kept to round-off where the new mesh fills the old domain; flags go by majority, diagnostic
   counters start from zero; node velocities are interpolated linearly. With
   ``conserve_mass`` what remains (the area a boundary simplification or a cut fold changed)
   is closed by one global factor, reported as the transfer's mass error;
4. redistribute the new mesh over the ranks and continue on it (:meth:`Solver.rebuild
   <biomassfe.solver.explicit.Solver.rebuild>`).

Walls, fixes (re-selected by their tags, ``where`` predicates on the current coordinates),
loads, sinks, time, step, discharged mass and history carry over.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

import meshes
from meshes import TriMesh


def active_trimesh(template: TriMesh, points: np.ndarray, cells_gid: np.ndarray,
                   axisymmetric: bool) -> tuple[TriMesh, np.ndarray]:
    """The TriMesh of the active cells (compact node numbering) and the old node gid of
    each new node. Facets keep the template's tags where they are still boundary edges."""
    used = np.unique(cells_gid)
    compact = np.full(len(points), -1, dtype=np.int64)
    compact[used] = np.arange(len(used))
    cells = compact[cells_gid]
    n = len(used)
    directed = cells[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    key = directed[:, 0] * n + directed[:, 1]
    rev = directed[:, 1] * n + directed[:, 0]
    boundary = directed[~np.isin(rev, key)]
    f = compact[template.facets] if len(template.facets) else np.empty((0, 2), np.int64)
    ok = (f >= 0).all(axis=1)
    f, ftags = f[ok], template.facet_tags[ok]
    bkey = set((boundary[:, 0] * n + boundary[:, 1]).tolist())
    keep = np.array([a * n + b in bkey for a, b in f.tolist()], dtype=bool)
    f, ftags = (f[keep], ftags[keep]) if len(f) else (f, ftags)
    mesh = TriMesh(points=points[used], cells=cells,
                   cell_tags=np.full(len(cells), template.names.get("material", 1)),
                   facets=f, facet_tags=ftags, names=dict(template.names),
                   axisymmetric=axisymmetric, walls=dict(template.walls),
                   params=dict(template.params), h=template.h, refine=template.refine)
    return mesh, used


def unpinch(mesh: TriMesh) -> TriMesh:
    """Give every vertex where two parts of the material touch at a point (cells joined by a
    vertex but by no edge: a crumb hanging by a corner, a loop closing on itself) one copy per
    edge-connected fan of cells around it, so that the boundary is a set of simple loops that
    may touch (which the remesh's retries then resolve) but share no vertex."""
    cells = mesh.cells
    n = mesh.n_points
    directed = cells[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    key = directed[:, 0] * n + directed[:, 1]
    rev = directed[:, 1] * n + directed[:, 0]
    bnd = directed[~np.isin(rev, key)]
    starts, counts = np.unique(bnd[:, 0], return_counts=True)
    pinched = starts[counts > 1]
    if not len(pinched):
        return mesh
    points = [mesh.points]
    cells = cells.copy()
    copies: dict[int, list[int]] = {}
    nxt = n
    for v in pinched.tolist():
        fan = np.flatnonzero((cells == v).any(axis=1))
        # cells of the fan are neighbours when they share an edge through v
        others = {int(c): set(cells[c][cells[c] != v].tolist()) for c in fan}
        group = {int(c): -1 for c in fan}
        g = 0
        for c in others:
            if group[c] >= 0:
                continue
            stack = [c]
            group[c] = g
            while stack:
                a = stack.pop()
                for b in others:
                    if group[b] < 0 and others[a] & others[b]:
                        group[b] = g
                        stack.append(b)
            g += 1
        for c, k in group.items():
            if k > 0:
                row = cells[c]
                row[row == v] = nxt + k - 1
        if g > 1:
            points.append(np.repeat(mesh.points[v][None, :], g - 1, axis=0))
            copies[v] = list(range(nxt, nxt + g - 1))
            nxt += g - 1
    if nxt == n:
        return mesh
    # a tagged facet through a copied vertex now belongs to the copy's cells
    edges = {tuple(sorted(e)) for e in cells[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2).tolist()}
    facets = mesh.facets.copy()
    for i, (a, b) in enumerate(facets.tolist()):
        if tuple(sorted((a, b))) in edges:
            continue
        for a2 in [a] + copies.get(a, []):
            for b2 in [b] + copies.get(b, []):
                if tuple(sorted((a2, b2))) in edges:
                    facets[i] = (a2, b2)
    return TriMesh(points=np.vstack(points), cells=cells, cell_tags=mesh.cell_tags,
                   facets=facets, facet_tags=mesh.facet_tags, names=dict(mesh.names),
                   axisymmetric=mesh.axisymmetric, walls=dict(mesh.walls),
                   params=dict(mesh.params), h=mesh.h, refine=mesh.refine)


#: the state variable whose solid fraction the transfer keeps below 1
VOID_RATIO = "void_ratio"


@dataclass
class TransferFailed:
    """Rank 0's word to every rank that the state could not be transferred (its reason)."""

    message: str


@dataclass(kw_only=True)
class RemeshReport:
    """One remesh: when, sizes, and the transfer's mass error before any correction."""

    step: int
    time: float
    cells_before: int
    cells_after: int
    mass_before: float
    mass_transferred: float
    #: with ``local_mass``: the share of the mass that cells beside a cut received beyond the
    #: densest old cell's density and handed on to their neighbours, and the part of it that
    #: went over the whole sample (:class:`biomassfe.fem.kernels.transfer.TransferReport`)
    handed_on: float = 0.0
    spread: float = 0.0
    #: the material's area [m^2] before and after (a cut of the boundary's thin features
    #: shows as a loss)
    area_before: float = 0.0
    area_after: float = 0.0

    @property
    def mass_error(self) -> float:
        """Relative mass change of the transfer (before the conserving correction)."""
        return self.mass_transferred / self.mass_before - 1.0


def _free_released(mesh: TriMesh, solver) -> None:
    """Facets named like a removed wall or a released fix are free surface now (in place)."""
    free = mesh.names.get("free_surface")
    if free is None:
        return
    gone = {w.name for w in solver.walls if not w.active(solver.t)}
    gone |= {fx.name for fx in solver.fixes
             if fx.release_at is not None and solver.t >= fx.release_at}
    gone |= {w.name for w in solver.walls if w.name in mesh.names and w.open_at is not None
             and solver.t >= w.open_at}
    tags = [mesh.names[nm] for nm in gone if nm in mesh.names and nm != "free_surface"]
    if tags:
        mesh.facet_tags[np.isin(mesh.facet_tags, tags)] = free


def _segment_distances(xy: np.ndarray) -> np.ndarray:
    """``(n, n)`` distance from vertex i to segment j (vertex j to j+1) of a closed loop."""
    a = xy
    b = np.roll(xy, -1, axis=0)
    ab = b - a
    L2 = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-300)
    ap = xy[:, None, :] - a[None, :, :]
    t = np.clip(np.einsum("ijk,jk->ij", ap, ab) / L2[None, :], 0.0, 1.0)
    closest = a[None, :, :] + t[..., None] * ab[None, :, :]
    return np.linalg.norm(xy[:, None, :] - closest, axis=2)


def clean_loop(xy: np.ndarray, tags: np.ndarray, gap: float) -> tuple[np.ndarray, np.ndarray]:
    """Drop boundary vertices closer than ``gap`` to a segment of the loop they do not belong
    to: folds of a free surface, needle tips and tongues thinner than ``gap``, which a mesh of
    the loop could only fill with slivers. The area removed is about ``gap`` times the length
    of the features; the first such vertex (closest to its segment) goes first."""
    xy, tags = np.asarray(xy, float), np.asarray(tags)
    while len(xy) > 3:
        n = len(xy)
        d = _segment_distances(xy)
        idx = np.arange(n)
        d[idx, idx] = np.inf  # segment starting at the vertex
        d[idx, (idx - 1) % n] = np.inf  # segment ending at the vertex
        worst = np.unravel_index(np.argmin(d), d.shape)
        if d[worst] >= gap:
            break
        xy, tags = _drop_vertex(xy, tags, int(worst[0]))
    return xy, tags


def _drop_vertex(xy: np.ndarray, tags: np.ndarray, i: int) -> tuple[np.ndarray, np.ndarray]:
    """The loop without vertex ``i``: segment i-1 now runs to vertex i+1 with the tag of the
    longer of the two it replaces (always the first one's would creep a wall's tag along a
    free surface by a segment at every remesh)."""
    n = len(xy)
    keep = np.ones(n, dtype=bool)
    keep[i] = False
    prev, nxt = (i - 1) % n, (i + 1) % n
    if np.linalg.norm(xy[nxt] - xy[i]) > np.linalg.norm(xy[i] - xy[prev]):
        tags = tags.copy()
        tags[prev] = tags[i]
    return xy[keep], tags[keep]


def _part(xy: np.ndarray, tags: np.ndarray, other: np.ndarray,
          gap: float) -> tuple[np.ndarray, np.ndarray] | None:
    """Loop ``xy`` without its vertices inside loop ``other`` or closer than ``gap`` to it,
    the one inside or nearest first, until the two keep ``gap`` apart (two bodies of material
    that came into contact: the Lagrangian mesh has no contact, so one passes into the
    other; the sliver given up is about ``gap`` times the contact's length). None when too
    little of the loop is left."""
    xy, tags = np.asarray(xy, float), np.asarray(tags)
    inside = meshes.inside_polygon(xy, other)  # the other loop stays as it is
    while len(xy) > 3:
        if _loop_distance(xy, other) >= gap:
            return xy, tags
        d = np.where(inside, -1.0, _segment_distances_to(xy, other))
        i = int(np.argmin(d))
        xy, tags = _drop_vertex(xy, tags, i)
        inside = np.delete(inside, i)
    return None


def _loop_area(xy: np.ndarray) -> float:
    x, y = xy[:, 0], xy[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y))


#: segments whose directions differ by less than this (the sine of the angle) count as
#: parallel in :func:`_crossings`
PARALLEL = 1e-9


def _crossings(a0: np.ndarray, a1: np.ndarray, b0: np.ndarray, b1: np.ndarray):
    """Pairwise crossing parameters of segments a (rows) and b (columns): (s, u, hit) arrays
    of shape (len(a), len(b)); hit where both parameters lie in [0, 1].

    Segments parallel to within :data:`PARALLEL` (the sine of the angle between them) do not
    cross: two pieces of a boundary that lie on one wall line (the bases of two bodies of
    material on a ramp, projected onto it by the contact) are collinear to round-off, and
    their parameters are then 0 / 0 in all but name (a denominator of 1e-20 over numerators
    of exactly 0 read as a crossing at the segments' starts). Whether such segments touch is
    a matter of distance, which the callers measure apart."""
    r = (a1 - a0)[:, None, :]
    q = (b1 - b0)[None, :, :]
    w = b0[None, :, :] - a0[:, None, :]
    den = r[..., 0] * q[..., 1] - r[..., 1] * q[..., 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        s = (w[..., 0] * q[..., 1] - w[..., 1] * q[..., 0]) / den
        u = (w[..., 0] * r[..., 1] - w[..., 1] * r[..., 0]) / den
    scale = np.linalg.norm(r, axis=-1) * np.linalg.norm(q, axis=-1)
    hit = ((np.abs(den) > PARALLEL * scale) & (s >= 0.0) & (s <= 1.0) & (u >= 0.0)
           & (u <= 1.0))
    return s, u, hit


def _first_self_crossing(xy: np.ndarray, chunk: int = 256):
    """The first pair (i, j), i < j not adjacent, of crossing segments of a closed loop and
    the crossing point, or None (vectorised in row chunks)."""
    n = len(xy)
    a0, a1 = xy, np.roll(xy, -1, axis=0)
    idx = np.arange(n)
    for lo in range(0, n, chunk):
        rows = idx[lo:lo + chunk]
        s, _, hit = _crossings(a0[rows], a1[rows], a0, a1)
        jj = idx[None, :]
        ii = rows[:, None]
        adjacent = (jj <= ii + 1) | ((ii == 0) & (jj == n - 1))
        hit &= ~adjacent
        if hit.any():
            r, c = np.unravel_index(int(np.argmax(hit)), hit.shape)
            i, j = int(rows[r]), int(c)
            return i, j, a0[i] + s[r, c] * (a1[i] - a0[i])
    return None


def untangle_loop(xy: np.ndarray, tags: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """The simple loops a closed loop that crosses itself is made of (the Lagrangian mesh has
    no self-contact, so parts of its boundary that meet pass through each other).

    At each crossing of segments i and j the loop splits in two, the crossing point a vertex
    of both. A part that lies inside the other is a fold (a free surface that fell onto
    itself, the material there counted twice) and goes; a part that turns the other way is
    the lens between two faces that crossed and goes too. Two parts side by side, turning the
    loop's way, are two bodies: a thin layer whose free surface came down onto the base at a
    point (a node of the surface held on the ramp by the contact) is pinched into two, and
    both stay, where keeping only the larger dropped the rest of the layer (43 % of the
    material in one remesh of a 34 deg ramp). Returns ``[(xy, tags), ...]``: the loop itself
    when it is simple; an empty list when nothing with area is left.
    """
    xy, tags = np.asarray(xy, float), np.asarray(tags)
    sign = 1.0 if _loop_area(xy) >= 0.0 else -1.0  # outer loops CCW, holes CW
    out, stack = [], [(xy, tags)]
    for _ in range(2 * len(xy) + 8):
        if not stack:
            break
        xy, tags = stack.pop()
        hit = _first_self_crossing(xy) if len(xy) >= 4 else None
        if hit is None:
            if len(xy) >= 3 and sign * _loop_area(xy) > 0.0:
                out.append((xy, tags))
            continue
        i, j, p = hit
        # the loop splits at p into v0..vi p v(j+1).. (segments i and j cut at p) and
        # p v(i+1)..vj
        a = (np.vstack([xy[: i + 1], p[None, :], xy[j + 1:]]),
             np.concatenate([tags[: i + 1], tags[j:j + 1], tags[j + 1:]]))
        b = (np.vstack([p[None, :], xy[i + 1:j + 1]]),
             np.concatenate([tags[i:i + 1], tags[i + 1:j], tags[j:j + 1]]))
        same = [part for part in (a, b) if sign * _loop_area(part[0]) > 0.0]
        if len(same) == 2:
            if _mostly_inside(b[0][1:], a[0]):  # the crossing point is on both
                same = [a]
            elif _mostly_inside(np.delete(a[0], i + 1, axis=0), b[0]):
                same = [b]
        elif not same:  # both turn the other way: keep the larger, as a fold's cut would
            same = [max((a, b), key=lambda part: abs(_loop_area(part[0])))]
        stack.extend(same)
    else:
        raise RuntimeError("untangle_loop did not finish")  # every split removes a crossing
    return out


def _mostly_inside(points: np.ndarray, loop: np.ndarray) -> bool:
    """Whether most of ``points`` lie inside the closed ``loop``."""
    return len(points) > 0 and float(np.mean(meshes.inside_polygon(points, loop))) > 0.5


def _loop_distance(a: np.ndarray, b: np.ndarray) -> float:
    """Smallest distance between the vertices of one closed loop and the segments of the
    other, both ways (0 where they cross)."""
    _, _, hit = _crossings(a, np.roll(a, -1, axis=0), b, np.roll(b, -1, axis=0))
    if hit.any():
        return 0.0
    return float(min(_segment_distances_to(a, b).min(), _segment_distances_to(b, a).min()))


def _segment_distances_to(points: np.ndarray, loop: np.ndarray) -> np.ndarray:
    """``(len(points),)`` distance of each point to the nearest segment of a closed loop."""
    a = loop
    b = np.roll(loop, -1, axis=0)
    ab = b - a
    L2 = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-300)
    ap = points[:, None, :] - a[None, :, :]
    t = np.clip(np.einsum("ijk,jk->ij", ap, ab) / L2[None, :], 0.0, 1.0)
    closest = a[None, :, :] + t[..., None] * ab[None, :, :]
    return np.linalg.norm(points[:, None, :] - closest, axis=2).min(axis=1)


def separate_loops(polys: list, tags: list, gap: float) -> tuple[list, list]:
    """Of two boundary loops that touch or come closer than ``gap``, the smaller goes where it
    is a void that has reached the boundary (a hole, clockwise: it is filled). Of two bodies of
    material the smaller gives up the vertices that reach into the other or within ``gap`` of
    it (:func:`_part`), whatever its size, and goes only when too little of it is left (a
    crumb of a few vertices; the remesh hands its mass on): the deposit on a ramp and what is
    left in the box, or the front of a deposit that has come apart from the rest (8 % of the
    material in one run, dropped whole when bodies under a tenth of the other's area were
    dropped as crumbs). Loops that keep apart are left alone."""
    polys, tags = list(polys), list(tags)
    changed = True
    while changed and len(polys) > 1:
        changed = False
        signed = [_loop_area(np.asarray(p)) for p in polys]
        areas = [abs(a) for a in signed]
        for i in range(len(polys)):
            for j in range(i + 1, len(polys)):
                if _loop_distance(np.asarray(polys[i]), np.asarray(polys[j])) >= gap:
                    continue
                k, other = (i, j) if areas[i] < areas[j] else (j, i)
                parted = None
                if signed[k] > 0 and signed[other] > 0:
                    parted = _part(polys[k], tags[k], np.asarray(polys[other]), gap)
                    if parted is not None:
                        # a dropped vertex's new segment can cross the loop (as in clean_loop's
                        # case), and gmsh refuses a loop that crosses itself
                        parted = untangle_loop(*parted) or None
                if parted is None:
                    del polys[k], tags[k]
                else:
                    polys[k], tags[k] = parted[0]
                    polys.extend(part[0] for part in parted[1:])
                    tags.extend(part[1] for part in parted[1:])
                changed = True
                break
            if changed:
                break
    return polys, tags


def _min_altitude(mesh: TriMesh) -> float:
    p = mesh.points[mesh.cells]
    a2 = np.abs(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]))
    edges = np.stack([np.linalg.norm(p[:, k] - p[:, (k + 1) % 3], axis=1) for k in range(3)])
    return float((a2 / edges.max(axis=0)).min())


def _mesh_with_retries(old: TriMesh, h: float, refine, simplify_tol: float,
                       gap: float, smoothing: int | None = None) -> TriMesh:
    """Mesh the boundary of ``old`` again (:func:`meshes.mesh_polygon`). The boundary is kept
    as it is unless that fails (it folds onto itself) or leaves a cell thinner than ``gap``;
    then :func:`untangle_loop` cuts the folds of a boundary that crosses itself,
    :func:`clean_loop` the thin features (and :func:`untangle_loop` again the crossings that
    dropping their vertices made) and :func:`separate_loops` a loop that touches another, with
    a gap doubling up to ``8 gap``."""
    loops = meshes.boundary_polylines(unpinch(old))
    trial_gaps = [0.0, gap, 2 * gap, 4 * gap, 8 * gap]
    for attempt, g in enumerate(trial_gaps):
        polys, tags = [], []
        for xy, t in zip(loops.polylines, loops.tags, strict=True):
            if g <= 0:
                polys.append(xy)
                tags.append(t)
                continue
            for uxy, ut in untangle_loop(xy, t):
                # a dropped vertex's new segment can cross the loop: cut that too
                for cxy, ct in untangle_loop(*clean_loop(uxy, ut, g)):
                    polys.append(cxy)
                    tags.append(ct)
        if g > 0:
            polys, tags = separate_loops(polys, tags, g)
        last = attempt == len(trial_gaps) - 1
        try:
            new = meshes.mesh_polygon(polys, tags, h, loops.names, loops.axisymmetric,
                                      refine=old.refine if refine is None else refine,
                                      simplify_tol=simplify_tol, walls=old.walls,
                                      params=old.params, smoothing=smoothing)
        except meshes.GeometryError:
            if last:
                raise
            continue
        if last or gap <= 0 or _min_altitude(new) >= gap:
            return new
    raise AssertionError("unreachable")


#: a detached body of material thinner than this many h on average (twice its area over its
#: perimeter) and smaller than h^2 is a splash no cell can resolve: a remesh would mesh it again
#: as it is, in slivers whose stable step stops the run (a small but sound cell, a few hundredths
#: of h^2 coming off a flow's front, is some 0.1 h thick and stays)
FRAGMENT_THICKNESS = 0.01


def _cell_edges(cells: np.ndarray) -> np.ndarray:
    """The three edges of every cell, each as a sorted node pair: edge k of cell i is row
    ``k * len(cells) + i``."""
    return np.sort(np.concatenate([cells[:, [0, 1]], cells[:, [1, 2]], cells[:, [2, 0]]]), axis=1)


def _bodies(cells: np.ndarray) -> np.ndarray:
    """Label of the body (cells connected through shared edges) each cell belongs to."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    n = len(cells)
    edges = _cell_edges(cells)
    owner = np.tile(np.arange(n), 3)
    order = np.lexsort((edges[:, 1], edges[:, 0]))
    e, o = edges[order], owner[order]
    shared = np.flatnonzero(np.all(e[1:] == e[:-1], axis=1))
    graph = coo_matrix((np.ones(len(shared)), (o[shared], o[shared + 1])), shape=(n, n))
    return connected_components(graph, directed=False)[1]


def drop_fragments(solver, h: float) -> float:
    """Remove the detached bodies of material thinner than :data:`FRAGMENT_THICKNESS` h
    (collective), booking their mass in ``solver.dilute``, as material too thin to be a
    continuum; returns the mass removed (kg, for the whole run's depth)."""
    dm = solver.dmesh
    x = dm.gather_nodes(solver.x)
    parts = solver.comm.gather((solver.cell_gid, dm.node_gid[solver.cells]), root=0) \
        if solver.comm.size > 1 else [(solver.cell_gid, dm.node_gid[solver.cells])]
    drop = None
    if solver.comm.rank == 0:
        gid = np.concatenate([p[0] for p in parts])
        cells = np.concatenate([p[1] for p in parts])
        label = _bodies(cells)
        q = x[cells]
        area = 0.5 * np.abs(np.cross(q[:, 1] - q[:, 0], q[:, 2] - q[:, 0]))
        body_area = np.bincount(label, weights=area)
        # the perimeter: the edges only one cell has
        edges = _cell_edges(cells)
        _, first, count = np.unique(edges, axis=0, return_index=True, return_counts=True)
        outer = first[count == 1]
        length = np.linalg.norm(x[edges[outer, 0]] - x[edges[outer, 1]], axis=1)
        perimeter = np.bincount(label[outer % len(cells)], weights=length,
                                minlength=len(body_area))
        thickness = 2.0 * body_area / np.maximum(perimeter, 1e-300)
        small = (thickness < FRAGMENT_THICKNESS * h) & (body_area < h * h)
        # never the whole material
        drop = gid[small[label]] if small.any() and not small.all() else gid[:0]
    if solver.comm.size > 1:
        drop = solver.comm.bcast(drop, root=0)
    if solver.dmesh.allreduce(len(drop)) == 0:
        return 0.0
    mask = np.isin(solver.cell_gid, drop)
    mass = float(solver.dmesh.allreduce(float(solver.cell_mass[mask].sum())))
    solver.dilute += mass
    solver.remove_cells(mask)
    return mass


def remesh(solver, h: float | None = None, refine=None, simplify_tol: float = 0.0,
           conserve_mass: bool = True, min_gap: float = 0.05,
           smoothing: int | None = None, local_mass: bool = False) -> RemeshReport:
    """Remesh ``solver``'s current material domain and transfer its state (collective).

    ``min_gap`` (in units of ``h``): if the boundary folds onto itself or the new mesh has a
    cell thinner than this, boundary features thinner than it are cut off
    (:func:`clean_loop`); ``simplify_tol`` in m and ``smoothing`` (gmsh smoothing passes), see
    :func:`meshes.mesh_polygon`. ``local_mass``: keep the mass cell by cell
    (``conservative="local"`` of :func:`~biomassfe.fem.kernels.transfer.transfer_cell_state`:
    each old cell's mass goes to the new cells overlapping it) instead of by one global factor.
    Detached bodies thinner than :data:`FRAGMENT_THICKNESS` h are removed first
    (:func:`drop_fragments`, booked as dilute).
    """
    from biomassfe.fem.distributed import DistributedMesh

    drop_fragments(solver, h if h is not None else (solver.dmesh.trimesh.h or solver.h_median))
    dm = solver.dmesh
    comm = solver.comm
    tm = dm.trimesh
    x = dm.gather_nodes(solver.x)
    v = dm.gather_nodes(solver.v)
    names = solver.state.names()
    local = {
        "gid": solver.cell_gid,
        "cells": dm.node_gid[solver.cells],
        "mass": solver.cell_mass,
        "density": solver.cell_mass / solver.volume,
    }
    for nm in names:
        local["state:" + nm] = getattr(solver.state, nm)
    parts = comm.gather(local, root=0) if comm.size > 1 else [local]
    payload = None
    if comm.rank == 0:
        merged = {k: np.concatenate([p[k] for p in parts]) for k in local}
        order = np.argsort(merged["gid"])
        merged = {k: val[order] for k, val in merged.items()}
        old, used = active_trimesh(tm, x, merged["cells"], tm.axisymmetric)
        _free_released(old, solver)
        if h is None:
            h = tm.h if tm.h is not None else float(np.median(old.edge_lengths()))
        try:
            new = _mesh_with_retries(old, h, refine, simplify_tol, min_gap * h, smoothing)
        except meshes.GeometryError as exc:
            new = exc  # every rank raises it after the broadcast
    if comm.rank == 0 and not isinstance(new, meshes.GeometryError):
        from biomassfe.fem.kernels.transfer import PointLocator, transfer_cell_state, transfer_nodal
        from constitutive import State

        locator = PointLocator(old.points, old.cells)
        old_state = State(**{nm: merged["state:" + nm] for nm in names})
        try:
            moved = transfer_cell_state(
                old, new, old_state, solver.model.state_variables(),
                particle_density=float(getattr(solver.model.params, "particle_density", 1.0)),
                cell_mass=merged["mass"],
                conservative=("local" if local_mass else "global") if conserve_mass else "none",
                depth=solver.depth, locator=locator)
        except ValueError as exc:  # a cell with no voids
            phi_max = float(np.max(1.0 / (1.0 + merged[f"state:{VOID_RATIO}"]))) \
                if f"state:{VOID_RATIO}" in merged else 0.0
            if phi_max >= 1.0:  # the old state itself: no mesh can carry it
                payload = TransferFailed(str(exc))
            else:  # this mesh lost too much of the material's area to hold its mass
                a_old, a_new = float(old.cell_areas().sum()), float(new.cell_areas().sum())
                payload = meshes.GeometryError(
                    "remesh", f"a mesh with {a_new / a_old:.1%} of the material's area",
                    f"one that holds its mass below the densest old cell ({exc})")
        else:
            v_new = transfer_nodal(old, new, {"v": v[used]}, locator=locator)["v"]
            report = moved.report
            cells_new = {nm: moved.state.fields[nm] for nm in names}
            payload = (new, cells_new, v_new, moved.cell_mass, float(report.mass_before),
                       float(report.mass_after_raw), len(merged["gid"]),
                       float(report.over_cap), float(report.spread),
                       float(old.cell_areas().sum()), float(new.cell_areas().sum()))
    elif comm.rank == 0:
        payload = new
    if comm.size > 1:
        payload = comm.bcast(payload, root=0)
    if isinstance(payload, meshes.GeometryError):
        raise payload
    if isinstance(payload, TransferFailed):
        # the state itself is beyond repair: a failure of the run (kept, and recoverable from
        # the last good state), not a mesh to skip
        raise solver._error(f"remesh: {payload.message}",
                            cause="a cell compacted past the grains' density before the remesh")
    (new, cells_new, v_new, mass_new, m_before, m_after, n_before, handed_on, spread,
     area_before, area_after) = payload
    from constitutive import State

    state = State(**{nm: np.asarray(cells_new[nm]) for nm in names})
    solver.rebuild(DistributedMesh(new, comm), state=state, velocity=v_new, cell_mass=mass_new)
    return RemeshReport(step=solver.step, time=solver.t, cells_before=int(n_before),
                        cells_after=new.n_cells, mass_before=m_before, mass_transferred=m_after,
                        handed_on=handed_on, spread=spread, area_before=area_before,
                        area_after=area_after)


def min_angle(solver) -> float:
    """Smallest interior angle of the active cells over all ranks, degrees."""
    from biomassfe.fem.kernels.kinematics import smallest_angle

    local = float(smallest_angle(solver.x, solver.cells)) if solver.n_cells else 180.0
    return float(solver.dmesh.allreduce(local, "min"))


@dataclass(kw_only=True)
class Remesher:
    """A hook for :meth:`Solver.run`: remesh when cells get too distorted.

    Attributes:
        h: target element size, m (default: the size the mesh was made with).
        min_angle_deg: remesh when the smallest cell angle falls below this ...
        relative: ... and below this fraction of the smallest angle of the last fresh mesh.
            A domain with a sharp corner (the thin front of a spreading deposit) cannot be
            meshed with angles above the corner's; without this rule a fresh mesh below
            ``min_angle_deg`` would be remeshed again at every check.
        every: also remesh every this many steps (None: only on distortion).
        check_every: look at the cell shapes every this many steps.
        refine: local refinements (default: the mesh's own).
        simplify_tol: m; boundary vertices within this of the chord of their neighbours are
            dropped (default ``0.02 h``), so that the boundary does not accumulate vertices;
            the net area change of a loop stays within ``simplify_tol * h / 4``.
        conserve_mass: rescale the transferred masses to the old total (module docstring).
        local_mass: keep the mass cell by cell instead (:func:`remesh`): where a thin, fast
            layer is remeshed (a flow down a ramp) the cleaning of its boundary changes its
            area by up to a third in one remesh, and the one global factor then compacted or
            loosened the whole sample (x0.25-x2.5 in one remesh, past the grains' density
            after a few hundred).
        min_gap: cut off boundary features thinner than this many ``h`` when they would
            leave slivers (:func:`remesh`).
        smoothing: gmsh smoothing passes of each new mesh (None: the generators' 2). 0 saves a
            third of the meshing time but leaves more cells thinner than ``min_gap``, whose
            removal changes the mass (a collapsing column without the conserving correction:
            0.25 % over 30 remeshes instead of 0.015 %).
        on_failure: ``"raise"`` a domain that cannot be meshed again (its boundary touches
            itself, e.g. a free surface folding onto a symmetry line), or ``"skip"``: keep the
            current mesh, which is still valid, and try again ten steps later (recorded in
            ``failures``). A mesh that then inverts stops the solver as usual.
        reports: one :class:`RemeshReport` per remesh.
        failures: ``(step, time, message)`` of every skipped remesh.
        seconds: wall-clock seconds spent in this hook (quality checks and remeshes).
    """

    h: float | None = None
    min_angle_deg: float = 20.0
    relative: float = 0.7
    every: int | None = None
    check_every: int = 20
    refine: tuple | None = None
    simplify_tol: float | None = None
    conserve_mass: bool = True
    local_mass: bool = False
    min_gap: float = 0.05
    smoothing: int | None = None
    on_failure: str = "raise"
    reports: list = field(default_factory=list)
    failures: list = field(default_factory=list)
    seconds: float = 0.0
    # step of the last remesh (or failed try), smallest angle of the last fresh mesh, and the
    # step before which a failed remesh is not tried again
    _last: int = field(default=0, init=False, repr=False)
    _fresh: float = field(default=180.0, init=False, repr=False)
    _retry_at: int = field(default=0, init=False, repr=False)

    def __call__(self, solver) -> None:
        due = self.every is not None and solver.step - self._last >= self.every
        if not due and solver.step % self.check_every:
            return
        if not due and solver.step < self._retry_at:
            return  # a remesh failed a moment ago: the boundary needs to move first
        t0 = time.perf_counter()
        try:
            self._check(solver, due)
        finally:
            self.seconds += time.perf_counter() - t0

    def _check(self, solver, due: bool) -> None:
        if not due and min_angle(solver) >= min(self.min_angle_deg,
                                                self.relative * self._fresh):
            return
        h = self.h if self.h is not None else solver.dmesh.trimesh.h
        tol = self.simplify_tol if self.simplify_tol is not None else 0.02 * (
            h if h is not None else solver.h_median)
        try:
            report = remesh(solver, h, self.refine, tol, self.conserve_mass, self.min_gap,
                            self.smoothing, self.local_mass)
        except meshes.GeometryError as exc:
            if self.on_failure != "skip":
                raise
            self.failures.append((solver.step, solver.t, str(exc)))
            self._last = solver.step
            self._retry_at = solver.step + 10
            return
        self.reports.append(report)
        self._last = solver.step
        self._fresh = min_angle(solver)

    @property
    def count(self) -> int:
        return len(self.reports)
