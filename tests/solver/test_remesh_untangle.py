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
    [(out, t)] = untangle_loop(xy, tags)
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
    [(out, t)] = untangle_loop(xy, np.arange(4))
    assert np.array_equal(out, xy) and t.tolist() == [0, 1, 2, 3]


def test_a_layer_pinched_where_its_surface_meets_the_base_stays_two_bodies():
    """A thin layer on a ramp whose free surface came down onto the base at one point (a
    surface node held on the ramp by the contact): the loop touches itself there. It is two
    bodies side by side, and both stay (keeping the larger alone dropped 43 % of the material
    in one remesh); a fold, whose part lies inside the rest, still goes."""
    # base from x = 0 to 1 (tag 1), the right end, the surface back (tag 3) coming down to
    # the base at x = 0.4, the left end
    xy = np.array([[0.0, 0.0], [0.2, 0.0], [0.4, 0.0], [0.6, 0.0], [0.8, 0.0], [1.0, 0.0],
                   [1.0, 0.02], [0.7, 0.02], [0.4, 0.0], [0.1, 0.015], [0.0, 0.015]])
    tags = np.array([1, 1, 1, 1, 1, 2, 3, 3, 3, 3, 4])
    parts = untangle_loop(xy, tags)
    assert len(parts) == 2
    areas = sorted(_loop_area(p) for p, _ in parts)
    assert sum(areas) == pytest.approx(_loop_area(xy), rel=1e-12)
    assert areas[0] == pytest.approx(0.5 * 0.4 * 0.015 + 0.1 * 0.015 * 0.5, rel=1e-9)
    for p, t in parts:
        assert len(p) == len(t)
        assert meshes.mesh_polygon([p], [t], 0.05).n_cells > 0
    # the same layer's surface dipping 1 mm below the base instead: the lens under the base
    # turns the other way and goes, the two bodies stay
    dip = xy.copy()
    dip[8] = [0.4, -0.001]
    parts = untangle_loop(dip, tags)
    assert len(parts) == 2
    x1, x2 = 0.4 - 0.3 * 0.001 / 0.016, 0.4 + 0.3 * 0.001 / 0.021  # where it crosses y = 0
    lens = 0.5 * (x2 - x1) * 0.001  # the signed area of the loop counts it negative
    assert sum(_loop_area(p) for p, _ in parts) == pytest.approx(_loop_area(dip) + lens,
                                                                 rel=1e-9)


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


def test_a_parted_body_that_would_cross_itself_is_untangled():
    """Two bodies near the end of a ramp (the boundaries of a DP-mu(I) run's remesh at
    t = 17.3 s): parting the smaller dropped a vertex whose neighbours' new segment crossed
    the loop, gmsh refused the loop at every gap, the remesh was skipped again and again and
    a sliver 7 um thick stopped the run. The parted loop is untangled, as a cleaned one is."""
    import importlib

    from biomassfe.solver.remesh import _first_self_crossing, _loop_distance, separate_loops

    big = np.array([
        [0.827751796734161, -0.5502465256191478],
        [0.8265257607294179, -0.5375489477153637],
        [0.8078060161366416, -0.5322626309252442],
        [0.7908262683030441, -0.5201417124526729],
        [0.7734970679363716, -0.5096339539045932],
        [0.7596472136277299, -0.5024393275810644],
        [0.7469922538056952, -0.4941553369169621],
        [0.7338854769245852, -0.48683499362616084],
        [0.714962587999188, -0.4718244186955919],
        [0.7010240503101268, -0.4588081829913834],
        [0.6801157760048473, -0.44739413735702294],
        [0.6676484002395138, -0.4370236743491915],
        [0.6623394425748413, -0.42799116808808674],
        [0.6430645818782171, -0.41595179083272626],
        [0.6203397255153926, -0.40469120407037923],
        [0.5975548182847413, -0.38999691719884366],
        [0.5997402901037051, -0.4045299335684968],
        [0.6155488886553689, -0.41519296793093696],
        [0.6313574872071321, -0.42585600229344406],
        [0.6471660857588877, -0.43651903665594605],
        [0.662974684310671, -0.44718207101846674],
        [0.6787832828624196, -0.45784510538096407],
        [0.6945918814141456, -0.46850813974344613],
        [0.7104004799658841, -0.4791711741059365],
        [0.7262090785176905, -0.48983420846847275],
        [0.742017677069423, -0.5004972428309592],
        [0.7578262756212171, -0.5111602771934871],
        [0.7736348741729445, -0.5218233115559702],
        [0.7894434727248, -0.5324863459185395],
        [0.8052520712766379, -0.543149380281097],
        [0.8210606698284746, -0.5538124146436538],
        [0.8368692683803132, -0.5644754490062117],
        [0.8526778669321659, -0.5751384833687792],
        [0.8684864654840182, -0.5858015177313465],
        [0.884295064035868, -0.596464552093912],
        [0.9001036625876816, -0.6071275864564531],
        [0.9159122611394849, -0.6177906208189873],
        [0.9343183697417524, -0.628835835932408],
        [0.9141882971813312, -0.6074444721121925],
        [0.8952888188250356, -0.5939713329365414],
        [0.8817954389763148, -0.5844027701887067],
        [0.862114213383956, -0.5763532178395506],
        [0.8575305463098056, -0.5653301888295924],
    ])
    small = np.array([
        [1.0138484960719207, -0.678630110323625],
        [1.0056956693768955, -0.666282853770713],
        [0.9832287687899892, -0.6466082809762126],
        [0.9754074952471273, -0.6329593532866656],
        [0.9603153736795923, -0.6320667908646974],
        [0.9434003794038376, -0.6249682597645383],
        [0.9432911632351677, -0.605577482298726],
        [0.9288280465726572, -0.6265024280953714],
        [0.9452824343962415, -0.6376010528218073],
        [0.9617368222198259, -0.6486996775482433],
        [0.9781912100432907, -0.6597983022745987],
        [0.9946455978667698, -0.6708969270009636],
        [1.0110999856902345, -0.681995551727319],
    ])
    gap = 0.001
    assert _loop_distance(big, small) == 0.0  # they touch
    polys, _ = separate_loops([big, small], [np.ones(len(big), int), np.ones(len(small), int)],
                              gap)
    assert len(polys) == 2
    check_simple = importlib.import_module("meshes.remesh")._check_simple
    for p in polys:
        assert _first_self_crossing(p) is None
        check_simple([p], 1.0)  # what mesh_polygon requires (raises GeometryError)
    assert _loop_distance(polys[0], polys[1]) >= gap
    # the small body kept most of itself
    assert 0.7 * _loop_area(small) < _loop_area(polys[1]) < _loop_area(small)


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
    [(simple, stags)] = untangle_loop(cleaned, ctags)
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
