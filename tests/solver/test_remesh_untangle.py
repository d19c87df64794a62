"""A free surface that has folded through itself (the Lagrangian mesh has no self-contact) is
cut at the crossing before remeshing: the fold goes, the material's outline stays."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import meshes
from biomassfe.solver.remesh import _loop_area, untangle_loop


def test_a_fold_of_the_free_surface_is_cut_at_the_crossing():
    # unit-ish block whose free surface (tag 3) runs left, dips and folds back over itself
    xy = np.array([[0, 0], [1, 0], [1, 1], [0.3, 1.0], [0.5, 0.8], [0.7, 1.2], [0, 1.1]], float)
    tags = np.array([1, 2, 3, 3, 3, 3, 4])
    with np.testing.assert_raises(meshes.GeometryError):
        meshes.mesh_polygon([xy], [tags], 0.2)
    out, t = untangle_loop(xy, tags)
    # segments 2 ((1,1)-(0.3,1)) and 4 ((0.5,0.8)-(0.7,1.2)) cross at (0.6, 1.0)
    assert any(np.allclose(p, [0.6, 1.0]) for p in out)
    # what is left: the block under the surface (1, 0)-(1, 1)-(0.6, 1)-(0.7, 1.2)-(0, 1.1)
    expected = np.array([[0, 0], [1, 0], [1, 1], [0.6, 1.0], [0.7, 1.2], [0, 1.1]])
    assert abs(_loop_area(out) - _loop_area(expected)) < 1e-12
    assert sorted(t.tolist()) == [1, 2, 3, 3, 3, 4]
    mesh = meshes.mesh_polygon([out], [t], 0.2)
    assert mesh.n_cells > 0


def test_a_simple_loop_is_left_alone():
    xy = np.array([[0, 0], [1, 0], [1, 1], [0, 1.0]])
    out, t = untangle_loop(xy, np.arange(4))
    assert np.array_equal(out, xy) and t.tolist() == [0, 1, 2, 3]


def test_a_loop_touching_another_is_dropped_the_larger_kept():
    from biomassfe.solver.remesh import separate_loops

    big = np.array([[0, 0], [1, 0], [1, 1], [0, 1.0]])
    crumb = np.array([[1.0, 0.4], [1.1, 0.4], [1.1, 0.5], [1.0, 0.5]])  # touches big's side
    far = np.array([[3.0, 0], [3.2, 0], [3.2, 0.2], [3.0, 0.2]])
    polys, tags = separate_loops([crumb, big, far], [np.zeros(4)] * 3, gap=1e-3)
    assert len(polys) == 2
    assert any(np.array_equal(p, big) for p in polys)
    assert any(np.array_equal(p, far) for p in polys)


@pytest.mark.parametrize(("small", "kept"), [((0.995, 0.1, 1.9, 0.9, 18), 0.9),
                                             ((0.995, 0.4, 1.2, 0.6, 10), 0.75)],
                         ids=["72 %", "4 %"])
def test_two_bodies_that_touch_are_both_kept_the_smaller_parted(small, kept):
    """The deposit on a ramp and what is left in the box come within the gap of each other:
    dropping the smaller would remove 49 % of the material in one remesh. A body far smaller
    than the other (the front of a deposit that came apart, 8 % of the material) is parted
    too, not dropped as a crumb."""
    from biomassfe.solver.remesh import _loop_area, _loop_distance, separate_loops

    def square(x0, y0, x1, y1, n):  # counter-clockwise, n vertices a side (a mesh's boundary)
        s = np.linspace(0.0, 1.0, n, endpoint=False)[:, None]
        c = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])
        return np.vstack([c[k] + s * (c[(k + 1) % 4] - c[k]) for k in range(4)])

    a = square(0.0, 0.0, 1.0, 1.0, 20)
    b = square(*small)  # 5 mm inside a's right side
    gap = 0.02
    polys, tags = separate_loops([b, a], [np.arange(len(b)), np.arange(len(a))], gap=gap)
    assert len(polys) == 2
    assert any(np.array_equal(p, a) for p in polys)
    parted = next(p for p in polys if not np.array_equal(p, a))
    assert _loop_distance(parted, a) >= gap
    # it gave up a strip of one or two boundary segments along the contact, not itself
    assert kept * _loop_area(b) < _loop_area(parted) < _loop_area(b)


def test_two_bodies_on_one_wall_line_are_not_taken_for_touching():
    """The deposit on a ramp and what is left in the box lie on one line, the ramp's, their
    base nodes projected onto it by the contact. Two such base segments 0.68 m apart (taken
    from a run's remesh) are collinear to round-off: their crossing parameters came out as
    0 / 0 = 0 with a denominator of 3e-20, i.e. a crossing, and the smaller body was stripped
    of vertices until nothing was left of three quarters of it (20 % of the material in one
    remesh). Parallel segments do not cross; the bodies are as far apart as they are."""
    from biomassfe.solver.remesh import _crossings, _loop_distance, separate_loops

    a0, a1 = np.array([0.4235672005557655, -0.2856996842299681]), np.array(
        [0.43993183016589776, -0.29673776627697407])
    b0, b1 = np.array([-0.15392753031081116, 0.10382543017116294]), np.array(
        [-0.13748777856565095, 0.09273667760427723])

    def body(p0, p1, thick):  # a block standing on the segment, counter-clockwise
        e = (p1 - p0) / np.linalg.norm(p1 - p0)
        n = np.array([-e[1], e[0]])
        return np.array([p0, p1, p1 + thick * n, p0 + thick * n])

    assert not _crossings(a0[None], a1[None], b0[None], b1[None])[2].any()
    a, b = body(a0, a1, 0.01), body(b0, b1, 0.01)
    assert _loop_distance(a, b) == pytest.approx(0.6768, abs=1e-4)
    polys, _ = separate_loops([a, b], [np.ones(4, int)] * 2, 0.001)
    assert len(polys) == 2
    np.testing.assert_array_equal(polys[0], a)
    np.testing.assert_array_equal(polys[1], b)
    # segments that do cross still do, at any angle down to a few degrees
    for deg in (90.0, 10.0, 2.0):
        t = np.radians(deg)
        c1 = 0.5 * np.array([np.cos(t), np.sin(t)])
        c0 = -c1
        s, u, hit = _crossings(np.array([[-1.0, 0.0]]), np.array([[1.0, 0.0]]), c0[None], c1[None])
        assert hit[0, 0] and s[0, 0] == pytest.approx(0.5) and u[0, 0] == pytest.approx(0.5)


def test_a_detached_fragment_below_a_cell_goes_as_dilute_not_into_slivers():
    """A splash of material far thinner than a cell, flying clear of the rest, would be
    meshed again as it is at every remesh, in slivers micrometres thick whose stable step
    stops the run. It is removed before the remesh and its mass booked as dilute."""
    pytest.importorskip("dolfinx")
    import constitutive
    from biomassfe.solver import Solver
    from biomassfe.solver.remesh import _bodies, remesh

    h = 0.05
    block = meshes.column(0.2, 0.2, h)
    # a thin wedge (tip angle ~0.1 deg, 60 um thick at most) 0.3 m away, in sliver cells
    pts = np.array([[0.5, 0.5], [0.52, 0.50002], [0.54, 0.50004], [0.56, 0.50006],
                    [0.5, 0.50012], [0.52, 0.50011], [0.54, 0.50010]])
    sliver = np.array([[0, 1, 5], [0, 5, 4], [1, 2, 6], [1, 6, 5], [2, 3, 6]])
    n = len(block.points)
    mesh = dataclasses.replace(
        block, points=np.vstack([block.points, pts]),
        cells=np.vstack([block.cells, sliver + n]),
        cell_tags=np.concatenate([block.cell_tags, np.full(len(sliver), block.cell_tags[0])]))
    labels = _bodies(mesh.cells)
    assert len(np.unique(labels)) == 2
    model = constitutive.get("linear_elastic", "linear-elastic-verification")
    s = Solver(mesh, model, void_ratio=1.0)
    m0 = s.total_mass()
    far = s.x[s.cells].mean(axis=1)[:, 0] > 0.4  # the solver numbers the cells its own way
    assert far.sum() == len(sliver)
    frag = s.cell_mass[far].sum()
    assert frag > 0
    remesh(s, h)
    assert s.n_cells < mesh.n_cells and s.x[s.cells][:, :, 1].max() < 0.3  # the block only
    assert abs(s.dilute - frag) < 1e-12 * m0
    assert abs(s.total_mass() + s.dilute - m0) < 1e-9 * m0


def test_cutting_thin_features_then_the_crossings_they_make_leaves_a_simple_loop():
    # the free surface of a DP-mu(I) deposit on the 29.5 deg ramp (a last good state, 2 cm
    # cells): simple as it is; dropping its thin features at 0.4 h joins two vertices across
    # a fold, and the remesh failed there at every gap; cutting the crossings after the thin
    # features leaves a loop that can be meshed
    from pathlib import Path

    from biomassfe.solver.remesh import clean_loop
    from meshes.remesh import _check_simple

    data = np.load(Path(__file__).parent.parent / "data" / "dp_ramp_surface_loop.npz")
    xy, tags, h = data["xy"], data["tags"], float(data["h"])
    _check_simple([xy], h)
    cleaned, ctags = clean_loop(xy, tags, 0.4 * h)
    with pytest.raises(meshes.GeometryError, match="meets"):
        _check_simple([cleaned], h)
    simple, stags = untangle_loop(cleaned, ctags)
    _check_simple([simple], h)
    assert len(simple) == len(stags) and len(simple) > 0.8 * len(cleaned)
    assert abs(_loop_area(simple)) == pytest.approx(abs(_loop_area(xy)), rel=0.05)


def test_a_remesh_that_keeps_the_mass_cell_by_cell_reports_what_it_handed_on():
    """A uniform block with a thin tongue (2 mm thick, 0.2 m long), remeshed with
    ``local_mass``: the new cells along the tongue overlap the old ones differently, and
    what some receive beyond the block's own density (the densest old cell) goes on to
    their neighbours, none of which has room, and finally over the sample. The report says
    how much; the mass is kept to round-off and no cell ends denser than the block by more
    than what was spread."""
    pytest.importorskip("dolfinx")
    import constitutive
    from biomassfe.solver import Solver
    from biomassfe.solver.remesh import remesh

    h = 0.05
    loop = np.array([[0, 0], [0.2, 0], [0.2, 0.196], [0.4, 0.1985], [0.2, 0.198], [0.2, 0.2],
                     [0, 0.2]])
    mesh = meshes.mesh_polygon([loop], [[1] * len(loop)], h, names={"free_surface": 1})
    s = Solver(mesh, constitutive.get("hypoplastic", "pine-as-ground"), void_ratio=1.0)
    m0 = s.total_mass()
    tongue = float(s.cell_mass[s.x[s.cells].mean(axis=1)[:, 0] > 0.2].sum())
    rep = remesh(s, h, local_mass=True)
    assert 0.0 < rep.handed_on <= tongue / m0
    assert 0.0 < rep.spread <= rep.handed_on
    assert abs(s.total_mass() - m0) < 1e-12 * m0 and s.dilute == 0.0
    assert s.state.void_ratio.min() >= 2.0 / (1.0 + rep.spread) - 1.0 - 1e-12  # e_old = 1


def test_the_printed_summary_names_a_remesh_that_cut_a_large_part():
    """A remesh that cut a thin part of the domain and handed its mass on (a thin layer at
    the end of a ramp: 42 % of the area in one remesh of a DP-mu(I) run) is named in the
    summary a run prints, with its time and size; a small one is not."""
    from biomassfe.scenarios.cli import CUT_NOTE_SHARE, cut_note

    for share, shown in ((0.37, True), (0.5 * CUT_NOTE_SHARE, False)):
        s = {"remesh_handed_on": {"remeshes": 3, "max_share": share, "max_at_s": 14.56,
                                  "max_area_change": -0.42, "max_spread_share": 0.28}}
        note = cut_note(s)
        assert (note is not None) == shown
        if shown:
            assert "t = 14.6 s cut 42 %" in note and "37 % of the mass" in note
    assert cut_note({}) is None  # a run without the record (an older summary)
