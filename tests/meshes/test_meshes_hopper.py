"""Hopper generator: analytic areas and lengths of the wedge + bin polygon (thesis sec. 2.5.1)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from meshes import GeometryError, hopper, hopper_area

H = 0.04  # coarse on purpose: every test stays well under a second


def _rig(mu: float, w: float, b: float = 0.6, fill: float = 0.68):
    """Independent statement of the cross-section: tip at y = 0, outlet at W/(2 tan mu)."""
    t = math.tan(math.radians(mu))
    y0, yb = w / (2 * t), b / (2 * t)
    area = 0.5 * (w + b) * (yb - y0) + b * (fill - yb)
    return y0, yb, area


def test_area_and_lengths_full(check_mesh, check_walls):
    mu, w = 30.0, 0.06
    m = hopper(mu, w, h=H)
    y0, yb, area = _rig(mu, w)
    assert m.area() == pytest.approx(area, rel=1e-9)
    wall = (0.6 - w) / (2 * math.sin(math.radians(mu)))
    expected = {
        "outlet": w,
        "gate": w,
        "wall_left": wall,
        "wall_right": wall,
        "bin_left": 0.68 - yb,
        "bin_right": 0.68 - yb,
        "free_surface": 0.6,
    }
    assert set(m.names) == set(expected) | {"material"}
    for name, length in expected.items():
        assert m.facet_length(name) == pytest.approx(length, rel=1e-9), name
    assert m.names["gate"] == m.names["outlet"]
    assert m.params["outlet_height"] == pytest.approx(y0)
    check_mesh(m, H)
    check_walls(m)


def test_half_model_is_half(check_mesh, check_walls):
    mu, w = 30.0, 0.06
    full, half = hopper(mu, w, h=H), hopper(mu, w, h=H, half=True)
    assert half.area() == pytest.approx(full.area() / 2, rel=1e-9)
    assert not any(n.endswith("_left") for n in half.names)
    assert half.facet_length("outlet") == pytest.approx(w / 2, rel=1e-9)
    y0 = half.params["outlet_height"]
    assert half.facet_length("symmetry") == pytest.approx(0.68 - y0, rel=1e-9)
    assert np.all(half.points[half.facets_of("symmetry")][..., 0] == 0.0)
    assert half.points[:, 0].min() == 0.0
    check_mesh(half, H)
    check_walls(half)


def test_flat_bottom_silo(check_mesh, check_walls):
    m = hopper(90.0, 0.07, h=H, fill_height=0.5)
    assert m.area() == pytest.approx(0.6 * 0.5, rel=1e-9)
    assert m.facet_length("wall_left") == pytest.approx((0.6 - 0.07) / 2, rel=1e-9)
    assert m.facet_length("bin_right") == pytest.approx(0.5, rel=1e-9)
    assert m.params["outlet_height"] == 0.0 and m.params["bin_bottom"] == 0.0
    check_mesh(m, H)
    check_walls(m)


def test_fill_below_bin_is_a_trapezoid(check_mesh):
    mu, w, fill = 30.0, 0.06, 0.3
    m = hopper(mu, w, h=H, fill_height=fill)
    t = math.tan(math.radians(mu))
    y0 = w / (2 * t)
    top = 2 * fill * t
    assert m.area() == pytest.approx(0.5 * (w + top) * (fill - y0), rel=1e-9)
    assert "bin_left" not in m.names and "bin_right" not in m.names
    assert m.facet_length("free_surface") == pytest.approx(top, rel=1e-9)
    check_mesh(m, H)


def test_fill_by_mass():
    # Chapter 3 charges a fixed mass (~29 kg) into the 0.4 m deep rig.
    mass, rho, depth = 29.0, 200.0, 0.4
    m = hopper(24.4, 0.0577, wall_length=0.7, fill_mass=mass, bulk_density=rho, h=H)
    assert m.area() == pytest.approx(mass / (rho * depth), rel=1e-9)
    assert m.params["fill_mass"] == pytest.approx(mass, rel=1e-12)
    half = hopper(24.4, 0.0577, fill_mass=mass, bulk_density=rho, h=H, half=True)
    assert half.area() == pytest.approx(mass / (rho * depth) / 2, rel=1e-9)
    # A mass that stays in the wedge inverts the quadratic branch.
    small = hopper(30.0, 0.06, fill_mass=2.0, bulk_density=rho, axial_length=1.0, h=H)
    assert small.area() == pytest.approx(2.0 / rho, rel=1e-9)
    assert small.params["fill_height"] < small.params["bin_bottom"]


def test_hopper_area_matches_mesh_for_several_angles():
    for mu in (15.0, 45.0, 60.0, 89.0):
        m = hopper(mu, 0.05, h=0.05, fill_height=None)
        assert m.area() == pytest.approx(hopper_area(mu, 0.05, 0.6, m.params["fill_height"]))


def test_outlet_refinement_makes_edges_smaller():
    def outlet_edges(m):
        e = m.edges()
        mid = 0.5 * (m.points[e[:, 0]] + m.points[e[:, 1]])
        near = np.hypot(mid[:, 0], mid[:, 1] - m.params["outlet_height"]) < 0.05
        return np.linalg.norm(m.points[e[near, 1]] - m.points[e[near, 0]], axis=1)

    fine = hopper(30.0, 0.06, h=0.03, refine_outlet=0.4, refine_radius=0.15)
    plain = hopper(30.0, 0.06, h=0.03, refine_outlet=1.0)
    assert np.median(outlet_edges(fine)) < 0.6 * 0.03
    assert np.median(outlet_edges(fine)) < 0.7 * np.median(outlet_edges(plain))
    assert not plain.refine and fine.refine


def test_outlet_refinement_outlives_the_outlet_facets():
    """The refinement is the outlet line in space: once the gate has opened, the outlet's
    facets are free surface (the material that carried them has left), and a remesh still
    refines the outlet; a refinement by the outlet's tag no longer would."""
    from meshes import Refinement, remesh

    def outlet_edges(m):
        e = m.edges()
        mid = 0.5 * (m.points[e[:, 0]] + m.points[e[:, 1]])
        near = np.hypot(mid[:, 0], mid[:, 1] - m.params["outlet_height"]) < 0.04
        return np.median(np.linalg.norm(m.points[e[near, 1]] - m.points[e[near, 0]], axis=1))

    m = hopper(30.0, 0.06, h=0.03, refine_outlet=0.4, refine_radius=0.15, half=True)
    (r,) = m.refine
    assert not r.tags
    pts = np.array(r.points)
    y0 = m.params["outlet_height"]
    np.testing.assert_allclose(pts[:, 1], y0)
    assert pts[:, 0].min() == 0.0 and pts[:, 0].max() == pytest.approx(0.03)
    assert np.diff(np.sort(pts[:, 0])).max() <= 0.5 * r.size + 1e-12
    # a mesh of the same hopper whose boundary no longer carries the fine outlet nodes (a
    # remesh keeps every boundary vertex), after the gate opened: the outlet's facets are
    # free surface now, as the solver's remesh makes them
    later = hopper(30.0, 0.06, h=0.03, refine_outlet=1.0, half=True)
    later.facet_tags[later.facet_tags == later.names["outlet"]] = later.names["free_surface"]
    again = remesh(later, refine=m.refine)
    by_tag = remesh(later, refine=(Refinement(r.size, r.radius, tags=(m.names["outlet"],)),))
    assert outlet_edges(again) < 0.6 * 0.03
    assert outlet_edges(by_tag) > 0.8 * 0.03
    assert outlet_edges(again) < 0.7 * outlet_edges(by_tag)


def test_refinement_along_a_segment():
    from meshes import Refinement

    r = Refinement.along((0.0, 0.0), (0.3, 0.4), 0.02, 0.1)
    pts = np.array(r.points)
    assert (r.size, r.radius, r.tags) == (0.02, 0.1, ())
    np.testing.assert_allclose(pts[[0, -1]], [[0.0, 0.0], [0.3, 0.4]])
    np.testing.assert_allclose(np.cross(pts, [0.3, 0.4]), 0.0, atol=1e-15)  # on the line
    gaps = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    assert gaps.max() <= 0.01 + 1e-12 and len(pts) == 51


def test_walls_for_the_solver():
    mu, w = 30.0, 0.06
    m = hopper(mu, w, wall_length=0.6, h=H)
    assert set(m.walls) == {"wall_left", "wall_right", "bin_left", "bin_right", "outlet", "gate"}
    p0, p1 = m.walls["wall_right"]  # unpacks like a pair of points
    assert p0 == pytest.approx((w / 2, m.params["outlet_height"]))
    assert m.walls["wall_right"].length == pytest.approx(0.6)  # the sliding plate
    # The wall line passes through the hopper tip (0, 0): the walls slide along their lines.
    t = m.walls["wall_right"].tangent
    assert p0[0] * t[1] - p0[1] * t[0] == pytest.approx(0.0, abs=1e-12)
    assert m.walls["wall_left"].normal[0] > 0 and m.walls["wall_right"].normal[0] < 0
    assert m.walls["bin_right"].length == pytest.approx(0.6)


def test_deterministic():
    a, b = hopper(30.0, 0.06, h=H), hopper(30.0, 0.06, h=H)
    assert np.array_equal(a.points, b.points) and np.array_equal(a.cells, b.cells)
    assert np.array_equal(a.facets, b.facets) and np.array_equal(a.facet_tags, b.facet_tags)


@pytest.mark.parametrize(
    ("kwargs", "argument"),
    [
        (dict(half_angle_deg=0.0, outlet_width=0.06), "half_angle_deg"),
        (dict(half_angle_deg=95.0, outlet_width=0.06), "half_angle_deg"),
        (dict(half_angle_deg=-5.0, outlet_width=0.06), "half_angle_deg"),
        (dict(half_angle_deg=float("nan"), outlet_width=0.06), "half_angle_deg"),
        (dict(half_angle_deg=30.0, outlet_width=-0.06), "outlet_width"),
        (dict(half_angle_deg=30.0, outlet_width=0.6), "outlet_width"),
        (dict(half_angle_deg=30.0, outlet_width=0.06, bin_width=-1.0), "bin_width"),
        (dict(half_angle_deg=30.0, outlet_width=0.06, bin_height=0.0), "bin_height"),
        (dict(half_angle_deg=30.0, outlet_width=0.06, fill_height=0.02), "fill_height"),
        (dict(half_angle_deg=30.0, outlet_width=0.06, fill_height=2.0), "fill_height"),
        (
            dict(half_angle_deg=30.0, outlet_width=0.06, fill_height=0.5, fill_mass=20.0),
            "fill_mass",
        ),
        (dict(half_angle_deg=30.0, outlet_width=0.06, fill_mass=20.0), "bulk_density"),
        (
            dict(half_angle_deg=30.0, outlet_width=0.06, fill_mass=1e4, bulk_density=200.0),
            "fill_mass",
        ),
        (dict(half_angle_deg=30.0, outlet_width=0.06, wall_length=0.5), "wall_length"),
        (dict(half_angle_deg=30.0, outlet_width=0.06, h=0.0), "h"),
        (dict(half_angle_deg=30.0, outlet_width=0.06, refine_outlet=1.5), "refine_outlet"),
        (dict(half_angle_deg=30.0, outlet_width=0.06, h=1e-5), "h"),  # far too many cells
        (dict(half_angle_deg="30", outlet_width=0.06), "half_angle_deg"),
    ],
)
def test_bad_arguments(kwargs, argument):
    with pytest.raises(GeometryError) as err:
        hopper(**kwargs)
    assert err.value.argument == argument
    assert argument in str(err.value) and isinstance(err.value, ValueError)
