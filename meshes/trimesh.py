"""Plain-numpy triangle mesh handed from the generators to the FE layer and the remesher.

The mesh covers the *material* only: rigid walls, gates and lids are analytic bodies in the
solver and travel alongside the mesh as :class:`Wall` segments.

Orientation conventions (used by the solver for normals and by the remesher for loops):

- cells are counter-clockwise in the (x, y) or (r, z) plane, so every cell has positive area;
- boundary facets are ordered like the edge of the cell they bound, i.e. with the material on
  their left; the outward unit normal of facet (a, b) is ``(dy, -dx) / |ab|``;
- wall segments ``Wall(p0, p1)`` are ordered the same way (material on the left), so
  :attr:`Wall.normal` points from the wall into the material.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from .errors import GeometryError

if TYPE_CHECKING:  # pragma: no cover
    from .remesh import BoundaryLoops

__all__ = ["Refinement", "TriMesh", "Wall"]


@dataclass(frozen=True)
class Refinement:
    """Local mesh refinement: size ``size`` at the feature, growing linearly to ``h``.

    Attributes
    ----------
    size : float
        Target element size at the feature [m], > 0 (a size above ``h`` has no effect).
    radius : float
        Distance from the feature [m] at which the size is back to ``h``.
    tags : tuple of int
        Facet tags whose boundary segments attract the refinement (e.g. the outlet).
    points : tuple of (float, float)
        Points [m] that attract the refinement (e.g. the edge of the intruder).
    """

    size: float
    radius: float
    tags: tuple[int, ...] = ()
    points: tuple[tuple[float, float], ...] = ()

    @classmethod
    def along(cls, p0, p1, size: float, radius: float) -> Refinement:
        """A refinement attracted by the straight segment ``p0``-``p1`` in space, sampled by
        points half a ``size`` apart (the distance to the samples is within ``size / 4`` of
        the distance to the segment).

        Unlike ``tags``, which name facets of the material, the segment stays where it is
        while the material moves: a remesh after the outlet's material has flowed away
        still refines the outlet.
        """
        a, b = np.asarray(p0, dtype=float), np.asarray(p1, dtype=float)
        n = max(1, math.ceil(2.0 * float(np.hypot(*(b - a))) / float(size)))
        pts = a + np.linspace(0.0, 1.0, n + 1)[:, None] * (b - a)
        return cls(size=float(size), radius=float(radius),
                   points=tuple((float(x), float(y)) for x, y in pts))


class Wall(NamedTuple):
    """A straight rigid-wall segment, ordered with the material on its left.

    Unpacks like a plain pair of points: ``p0, p1 = mesh.walls["wall_right"]``. Coordinates are
    metres, (x, y) for plane strain, (r, z) for axisymmetric meshes.
    """

    p0: tuple[float, float]
    p1: tuple[float, float]

    @property
    def length(self) -> float:
        """Segment length [m]."""
        return math.dist(self.p0, self.p1)

    @property
    def tangent(self) -> tuple[float, float]:
        """Unit vector from ``p0`` to ``p1``."""
        dx, dy = self.p1[0] - self.p0[0], self.p1[1] - self.p0[1]
        n = math.hypot(dx, dy)
        return (dx / n, dy / n)

    @property
    def normal(self) -> tuple[float, float]:
        """Unit normal pointing from the wall into the material (the left normal)."""
        tx, ty = self.tangent
        return (-ty, tx)


@dataclass(kw_only=True)
class TriMesh:
    """Linear triangle mesh of the material domain with physical tags.

    Attributes
    ----------
    points : (n, 2) float ndarray
        Node coordinates [m]: (x, y) for plane strain, (r, z) with r >= 0 for axisymmetric.
    cells : (m, 3) int ndarray
        Counter-clockwise triangles (node indices, positive area).
    cell_tags : (m,) int ndarray
        Physical tag of each cell (``names["material"]``).
    facets : (k, 2) int ndarray
        Tagged boundary segments, ordered with the material on the left.
    facet_tags : (k,) int ndarray
        Physical tag of each facet.
    names : dict[str, int]
        Physical name -> tag. Several names may share one tag (the hopper's ``"gate"`` is its
        ``"outlet"``). Only groups present on the mesh are listed.
    axisymmetric : bool
        True if the coordinates are (r, z) of an axisymmetric half-plane.
    walls : dict[str, Wall]
        Rigid bodies the solver builds analytically, by name (may include walls not yet touched
        by the material, e.g. the ramp downstream of the gate).
    params : dict[str, float]
        Resolved geometry numbers of the generator (SI units), e.g. the fill height a fill mass
        led to; informative only.
    h : float or None
        Target element size the mesh was made with [m] (the remesher's default).
    refine : tuple of Refinement
        Local refinements the mesh was made with (the remesher's default).
    """

    points: np.ndarray
    cells: np.ndarray
    cell_tags: np.ndarray
    facets: np.ndarray
    facet_tags: np.ndarray
    names: dict[str, int]
    axisymmetric: bool = False
    walls: dict[str, Wall] = field(default_factory=dict)
    params: dict[str, float] = field(default_factory=dict)
    h: float | None = None
    refine: tuple[Refinement, ...] = ()

    def __post_init__(self) -> None:
        self.points = np.ascontiguousarray(self.points, dtype=float)
        self.cells = np.ascontiguousarray(self.cells, dtype=np.int64)
        self.cell_tags = np.ascontiguousarray(self.cell_tags, dtype=np.int64)
        self.facets = np.ascontiguousarray(self.facets, dtype=np.int64).reshape(-1, 2)
        self.facet_tags = np.ascontiguousarray(self.facet_tags, dtype=np.int64)
        if self.points.ndim != 2 or self.points.shape[1] != 2:
            raise GeometryError("points", self.points.shape, "shape (n, 2)")
        if self.cells.ndim != 2 or self.cells.shape[1] != 3:
            raise GeometryError("cells", self.cells.shape, "shape (m, 3)")
        if self.cell_tags.shape != (len(self.cells),):
            raise GeometryError("cell_tags", self.cell_tags.shape, f"shape ({len(self.cells)},)")
        if self.facet_tags.shape != (len(self.facets),):
            raise GeometryError("facet_tags", self.facet_tags.shape, f"shape ({len(self.facets)},)")
        n = len(self.points)
        for name, idx in (("cells", self.cells), ("facets", self.facets)):
            if idx.size and (idx.min() < 0 or idx.max() >= n):
                raise GeometryError(name, f"indices in [{idx.min()}, {idx.max()}]", f"[0, {n})")

    # ------------------------------------------------------------------ sizes
    @property
    def n_points(self) -> int:
        """Number of nodes."""
        return len(self.points)

    @property
    def n_cells(self) -> int:
        """Number of triangles."""
        return len(self.cells)

    def cell_areas(self) -> np.ndarray:
        """Signed area of each cell [m^2] (positive for counter-clockwise cells)."""
        a, b, c = (self.points[self.cells[:, i]] for i in range(3))
        return 0.5 * (
            (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
        )

    def area(self) -> float:
        """Total cross-section area [m^2] (the r-z area for axisymmetric meshes)."""
        return float(self.cell_areas().sum())

    def volume(self, depth: float = 1.0) -> float:
        """Material volume [m^3].

        Plane strain: area times ``depth`` [m]. Axisymmetric: the solid of revolution,
        ``2 pi sum(A_c r_c)`` with the centroid radius of each cell (Pappus, exact for
        triangles); ``depth`` is ignored.
        """
        if self.axisymmetric:
            r_c = self.points[self.cells, 0].mean(axis=1)
            return float(2.0 * math.pi * np.sum(self.cell_areas() * r_c))
        return self.area() * float(depth)

    def edges(self) -> np.ndarray:
        """Unique undirected edges ``(e, 2)`` of the triangulation (sorted node pairs)."""
        e = np.sort(self.cells[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
        return np.unique(e, axis=0)

    def edge_lengths(self) -> np.ndarray:
        """Length of every unique edge [m]."""
        e = self.edges()
        return np.linalg.norm(self.points[e[:, 1]] - self.points[e[:, 0]], axis=1)

    def quality(self, kind: str = "min_angle") -> np.ndarray:
        """Per-cell shape quality.

        Parameters
        ----------
        kind : {"min_angle", "radius_ratio"}
            ``"min_angle"``: smallest interior angle [deg] (60 for an equilateral triangle).
            ``"radius_ratio"``: ``2 r_in / r_circ`` in (0, 1], 1 for an equilateral triangle.
        """
        p = self.points[self.cells]
        la = np.linalg.norm(p[:, 1] - p[:, 2], axis=1)
        lb = np.linalg.norm(p[:, 2] - p[:, 0], axis=1)
        lc = np.linalg.norm(p[:, 0] - p[:, 1], axis=1)
        if kind == "min_angle":
            # The smallest angle faces the shortest side; law of cosines, clipped for round-off.
            lengths = np.stack([la, lb, lc], axis=1)
            lengths.sort(axis=1)
            s, m, big = lengths[:, 0], lengths[:, 1], lengths[:, 2]
            cos = np.clip((m * m + big * big - s * s) / (2.0 * m * big), -1.0, 1.0)
            return np.degrees(np.arccos(cos))
        if kind == "radius_ratio":
            area = np.abs(self.cell_areas())
            semi = 0.5 * (la + lb + lc)
            r_in = area / semi
            r_circ = la * lb * lc / (4.0 * area)
            return 2.0 * r_in / r_circ
        raise GeometryError("kind", kind, "'min_angle' or 'radius_ratio'")

    # ------------------------------------------------------------------ tags
    def tag(self, name: str) -> int:
        """Physical tag of ``name`` (KeyError listing the known names if absent)."""
        try:
            return self.names[name]
        except KeyError:
            raise KeyError(f"no physical group {name!r}; known: {sorted(self.names)}") from None

    def facets_of(self, name: str) -> np.ndarray:
        """Facets ``(k, 2)`` carrying the tag of ``name``."""
        return self.facets[self.facet_tags == self.tag(name)]

    def cells_of(self, name: str) -> np.ndarray:
        """Cells ``(m, 3)`` carrying the tag of ``name``."""
        return self.cells[self.cell_tags == self.tag(name)]

    def facet_length(self, name: str) -> float:
        """Total length [m] of the facets tagged ``name``."""
        f = self.facets_of(name)
        return float(np.linalg.norm(self.points[f[:, 1]] - self.points[f[:, 0]], axis=1).sum())

    def boundary_polylines(self, default_tag: int | None = None) -> BoundaryLoops:
        """Closed boundary loops with segment tags; see :func:`meshes.remesh.boundary_polylines`."""
        from .remesh import boundary_polylines

        return boundary_polylines(self, default_tag=default_tag)
