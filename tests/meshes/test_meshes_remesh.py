"""Remeshing from tagged boundary loops: the domain and its tags survive the round trip."""

from __future__ import annotations

import numpy as np
import pytest

from meshes import (
    FACET_TAGS,
    GeometryError,
    Refinement,
    TriMesh,
    boundary_polylines,
    column,
    hopper,
    mesh_polygon,
    polygon_area,
    ramp,
    remesh,
    shear_cell,
)

SQUARE = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
HOLE = np.array([[0.3, 0.3], [0.3, 0.6], [0.6, 0.6], [0.6, 0.3]])  # clockwise


def _lengths(m):
    return {n: m.facet_length(n) for n in m.names if n != "material"}


def _sheared(m: TriMesh, gamma: float) -> TriMesh:
    """The same mesh after a simple shear x += gamma * y (area preserving)."""
    p = m.points.copy()
    p[:, 0] += gamma * p[:, 1]
    return TriMesh(points=p, cells=m.cells, cell_tags=m.cell_tags, facets=m.facets,
                   facet_tags=m.facet_tags, names=m.names, axisymmetric=m.axisymmetric)


@pytest.mark.parametrize(
    "make",
    [
        lambda: hopper(30.0, 0.06, h=0.05),
        lambda: hopper(30.0, 0.06, h=0.05, half=True),
        lambda: shear_cell(h=0.012),
        lambda: ramp(34.0, fill_height=0.5, h=0.05),
        lambda: column(0.2, 0.1, 0.02),
    ],
)
def test_round_trip_keeps_area_and_tags(make, check_mesh):
    m = make()
    loops = boundary_polylines(m)
    assert polygon_area(loops.polylines) == pytest.approx(m.area(), rel=1e-12)
    again = mesh_polygon(*loops)
    assert again.area() == pytest.approx(m.area(), rel=1e-9)
    assert again.names == m.names and again.axisymmetric == m.axisymmetric
    assert _lengths(again) == pytest.approx(_lengths(m), rel=1e-9)
    check_mesh(again)


def test_sheared_mesh_remeshes_to_the_same_polygon(check_mesh):
    m = hopper(30.0, 0.06, h=0.05, half=True)
    s = _sheared(m, 0.3)
    loops = boundary_polylines(s)
    new = mesh_polygon(*loops[:2], h=0.05, names=loops.names)
    assert new.area() == pytest.approx(polygon_area(loops.polylines), rel=1e-9)
    assert new.area() == pytest.approx(m.area(), rel=1e-9)  # simple shear keeps the area
    assert _lengths(new) == pytest.approx(_lengths(s), rel=1e-9)
    check_mesh(new, 0.05)


def test_new_nodes_inherit_the_tag_of_their_segment():
    m = column(0.2, 0.1, 0.025)
    s = _sheared(m, 0.5)
    fine = remesh(s, h=0.008)
    assert len(fine.facets) > 2 * len(s.facets)
    for name in s.names:
        if name == "material":
            continue
        segs = s.points[s.facets_of(name)]  # (k, 2, 2) old tagged segments
        for p in fine.points[fine.facets_of(name)].reshape(-1, 2):
            a, b = segs[:, 0], segs[:, 1]
            ab = b - a
            u = np.clip(np.einsum("ij,ij->i", p - a, ab) / np.einsum("ij,ij->i", ab, ab), 0, 1)
            d = np.linalg.norm(p - (a + u[:, None] * ab), axis=1)
            assert d.min() < 1e-12, name


def test_stretched_boundary_is_not_split_in_halves():
    # gmsh would cut a segment of 1.15 h into two of 0.58 h; the remesher rounds instead.
    m = column(0.2, 0.1, 0.02)
    p = m.points * [1.15, 1.0]
    s = TriMesh(points=p, cells=m.cells, cell_tags=m.cell_tags, facets=m.facets,
                facet_tags=m.facet_tags, names=m.names, h=m.h)
    r = remesh(s)
    f = r.facets_of("base")
    seg = np.linalg.norm(r.points[f[:, 1]] - r.points[f[:, 0]], axis=1)
    assert np.median(seg) == pytest.approx(1.15 * 0.02, rel=0.05)
    assert r.n_cells < 1.4 * m.n_cells


def test_remesh_carries_walls_params_and_sizing():
    m = hopper(30.0, 0.06, h=0.05, half=True)
    r = remesh(m)
    assert r.walls == m.walls and r.params == m.params
    assert r.h == m.h == 0.05 and r.refine == m.refine


def test_untagged_boundary_becomes_free_surface():
    m = column(0.2, 0.1, 0.02)
    keep = m.facet_tags != m.names["free_surface"]
    bare = TriMesh(points=m.points, cells=m.cells, cell_tags=m.cell_tags, facets=m.facets[keep],
                   facet_tags=m.facet_tags[keep], names=m.names)
    loops = boundary_polylines(bare)
    new = mesh_polygon(*loops)
    assert new.facet_length("free_surface") == pytest.approx(0.2, rel=1e-9)
    no_free = {k: v for k, v in m.names.items() if k != "free_surface"}
    bare2 = TriMesh(points=m.points, cells=m.cells, cell_tags=m.cell_tags,
                    facets=m.facets[keep], facet_tags=m.facet_tags[keep], names=no_free)
    tags = np.concatenate(boundary_polylines(bare2).tags)
    assert np.count_nonzero(tags == 0) > 0  # left untagged: no facets written for them
    assert len(mesh_polygon(*boundary_polylines(bare2)).facets) < len(new.facets)


def test_hole_and_orientation_fix(check_mesh):
    tags = [np.array([1, 2, 3, 4]), np.full(4, 5)]
    names = {"material": 1, "a": 1, "b": 2, "c": 3, "d": 4, "hole": 5}
    m = mesh_polygon([SQUARE, HOLE], tags, 0.05, names)
    assert m.area() == pytest.approx(1.0 - 0.09, rel=1e-9)
    assert m.facet_length("hole") == pytest.approx(1.2, rel=1e-9)
    # Same domain with the outer loop given clockwise and the hole counter-clockwise.
    flipped = mesh_polygon(
        [SQUARE[::-1], HOLE[::-1]], [np.roll(tags[0][::-1], -1), tags[1]], 0.05, names
    )
    assert flipped.area() == pytest.approx(m.area(), rel=1e-9)
    assert _lengths(flipped) == pytest.approx(_lengths(m), rel=1e-9)
    # The loops of the holed mesh come back as outer CCW + hole CW.
    loops = boundary_polylines(m)
    assert [np.sign(polygon_area([p])) for p in loops.polylines] == [1.0, -1.0]
    check_mesh(m, 0.05)


def test_disjoint_regions():
    far = SQUARE + [2.0, 0.0]
    m = mesh_polygon([SQUARE, far], [np.ones(4, int), np.ones(4, int)], 0.1)
    assert m.area() == pytest.approx(2.0, rel=1e-9)
    assert len(boundary_polylines(m).polylines) == 2


def test_simplify_drops_collinear_vertices_only_within_a_tag():
    t = np.linspace(0.0, 1.0, 11)[:-1]
    side = [np.c_[t, 0 * t], np.c_[1 + 0 * t, t], np.c_[1 - t, 1 + 0 * t], np.c_[0 * t, 1 - t]]
    xy = np.concatenate(side)
    tags = np.repeat([1, 1, 2, 3], 10)
    m = mesh_polygon([xy], [tags], 0.2, {"material": 1, "a": 1, "b": 2, "c": 3}, simplify_tol=1e-9)
    assert m.area() == pytest.approx(1.0, rel=1e-9)
    # The two sides tagged 1 meet at a corner that must stay, so lengths are exact.
    assert _lengths(m) == pytest.approx({"a": 2.0, "b": 1.0, "c": 1.0}, rel=1e-9)
    assert m.n_points < mesh_polygon([xy], [tags], 0.2).n_points


def test_simplify_keeps_the_area_of_a_bulging_boundary_within_its_budget():
    # a circle (R = 1, 400 vertices): every chord cuts area off the same way, so dropping all
    # vertices within tol of a chord loses 0.1 % of it (repeated remeshing of a convex free
    # surface would accumulate that); with the budget the area changes by at most
    # tol * h / 4 in all
    from meshes.remesh import _simplify

    a = np.linspace(0.0, 2 * np.pi, 400, endpoint=False)
    xy = np.c_[np.cos(a), np.sin(a)]
    tags = np.ones(400, int)
    exact = polygon_area([xy])
    tol, h = 1e-3, 0.05
    free, _ = _simplify(xy, tags, tol)  # no budget
    assert exact - polygon_area([free]) > 100 * 0.25 * tol * h
    m = mesh_polygon([xy], [tags], h, simplify_tol=tol)
    assert abs(m.area() - exact) <= 0.25 * tol * h * (1 + 1e-9)
    # a boundary with structure in both directions (a square with a +-tol/2 zigzag) loses
    # and gains alternately: most of its vertices still go (all but the corners without
    # the budget)
    t = np.linspace(0.0, 1.0, 201)[:-1]
    zig = 0.5 * tol * (-1.0) ** np.arange(200)
    sq = np.concatenate([np.c_[t, zig], np.c_[1 - zig, t], np.c_[1 - t, 1 + zig],
                         np.c_[zig, 1 - t]])
    kept, _ = _simplify(sq, np.ones(800, int), tol, 0.25 * tol * h)
    assert len(kept) < 0.25 * len(sq)
    assert abs(polygon_area([kept]) - polygon_area([sq])) <= 0.25 * tol * h * (1 + 1e-9)


def test_duplicate_vertex_is_merged():
    xy = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    m = mesh_polygon([xy], [np.array([1, 9, 2, 3, 4])], 0.2)
    assert m.area() == pytest.approx(1.0, rel=1e-9)
    assert 9 not in m.facet_tags  # the zero-length segment's tag has nowhere to go


def test_refinement_by_tag():
    tags = [np.array([1, 2, 2, 2])]
    m = mesh_polygon([SQUARE], tags, 0.1, refine=[Refinement(0.02, 0.3, tags=(1,))])
    f = m.facets[m.facet_tags == 1]
    seg = np.linalg.norm(m.points[f[:, 1]] - m.points[f[:, 0]], axis=1)
    assert np.median(seg) < 0.03


@pytest.mark.parametrize(
    ("polylines", "tags"),
    [
        ([np.array([[0, 0], [1, 1], [1, 0], [0, 1.0]])], [np.ones(4, int)]),  # bow tie
        ([SQUARE, SQUARE * 0.5 + [0.5, 0.25]], [np.ones(4, int)] * 2),  # loops cross
        (
            [SQUARE, np.array([[1.0, 0.5], [1.5, 0.4], [1.5, 0.6]])],
            [np.ones(4, int), np.ones(3, int)],
        ),
        ([SQUARE[:2]], [np.ones(2, int)]),  # too few vertices
        ([SQUARE], [np.array([1, 2, 3])]),  # tag count
        ([SQUARE], [np.array([1, -2, 3, 4])]),  # negative tag
    ],
)
def test_bad_polylines_rejected(polylines, tags):
    with pytest.raises(GeometryError):
        mesh_polygon(polylines, tags, 0.1)


def test_pinched_boundary_rejected():
    # Two triangles that share only a vertex: not a set of simple loops.
    p = np.array([[0, 0], [1, 0], [0.5, 0.5], [1, 1], [0, 1.0]])
    m = TriMesh(
        points=p,
        cells=np.array([[0, 1, 2], [2, 3, 4]]),
        cell_tags=np.ones(2, int),
        facets=np.zeros((0, 2), int),
        facet_tags=np.zeros(0, int),
        names={"material": 1},
    )
    with pytest.raises(GeometryError) as err:
        boundary_polylines(m)
    assert err.value.argument == "mesh"


def test_axisymmetric_loop_must_stay_at_r_ge_0():
    with pytest.raises(GeometryError):
        mesh_polygon([SQUARE - [0.5, 0.0]], [np.ones(4, int)], 0.1, axisymmetric=True)


def test_tag_registry_is_shared():
    assert hopper(30.0, 0.06, h=0.05).names["free_surface"] == FACET_TAGS["free_surface"]
    assert column(0.2, 0.1, 0.02).names["free_surface"] == FACET_TAGS["free_surface"]
