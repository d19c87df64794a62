"""Remeshing transfer (biomassfe.fem.kernels.transfer): point location, nodal fields, state.

Every check has an answer known in closed form (a brute-force search, a field in the discrete
space, a conserved total, the volume of a solid of revolution); each states its tolerance. The
deformed meshes are generator meshes whose nodes are sheared and jittered (seeded), then rebuilt
by :func:`meshes.remesh`, as the solver does when cells distort.
"""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np
import pytest

import constitutive
import meshes
from biomassfe.fem.kernels.transfer import PointLocator, transfer_cell_state, transfer_nodal
from constitutive.base import MAJORITY, RESET, SOLID_FRACTION, State, Variable

RHO_P = 1500.0  # kg/m^3, a particle density of wood (any value: it scales the masses only)
DECLARED = {"stress": Variable((3, 3)), "void_ratio": Variable((), SOLID_FRACTION),
            "plastic": Variable((), MAJORITY), "visits": Variable((), RESET),
            "alpha": Variable((2,))}


def _deformed(mesh: meshes.TriMesh, gamma: float = 0.0, jitter: float = 0.0, seed: int = 0):
    """``mesh`` with nodes sheared (x += gamma y) and interior nodes jittered by up to ``jitter``
    times their shortest edge in each direction."""
    rng = np.random.default_rng(seed)
    x = mesh.points.copy()
    edges = mesh.edges()
    size = np.full(mesh.n_points, np.inf)
    np.minimum.at(size, edges.ravel(), np.repeat(mesh.edge_lengths(), 2))
    inner = np.setdiff1d(np.arange(mesh.n_points), _boundary_nodes(mesh))
    x[inner] += jitter * size[inner, None] * rng.uniform(-1.0, 1.0, (len(inner), 2))
    x[:, 0] += gamma * x[:, 1]
    out = dataclasses.replace(mesh, points=x)
    assert out.cell_areas().min() > 0.0
    return out


def _boundary_nodes(mesh: meshes.TriMesh) -> np.ndarray:
    n = mesh.n_points
    d = mesh.cells[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    bnd = d[~np.isin(d[:, 1] * n + d[:, 0], d[:, 0] * n + d[:, 1])]
    return np.unique(bnd)


def _centroids(mesh: meshes.TriMesh) -> np.ndarray:
    return mesh.points[mesh.cells].mean(axis=1)


def _state(n: int, stress, void_ratio, plastic=None, visits=None) -> State:
    return State(
        stress=np.broadcast_to(stress, (n, 3, 3)).astype(float),
        void_ratio=np.broadcast_to(void_ratio, (n,)).astype(float),
        plastic=np.zeros(n, bool) if plastic is None else plastic,
        visits=np.zeros(n, np.int64) if visits is None else visits,
        alpha=np.ones((n, 2)),
    )


def _linear_stress(x: np.ndarray) -> np.ndarray:
    """A symmetric stress linear in (x, y) [Pa]: a geostatic gradient plus a tilt and shear."""
    s = np.zeros((len(x), 3, 3))
    s[:, 0, 0] = -2e3 - 4e3 * (2.0 - x[:, 1]) + 500.0 * x[:, 0]
    s[:, 1, 1] = -1e3 - 8e3 * (2.0 - x[:, 1])
    s[:, 2, 2] = -3e3 * (2.0 - x[:, 1])
    s[:, 0, 1] = s[:, 1, 0] = 1e3 * x[:, 0] - 300.0 * x[:, 1]
    return s


@pytest.fixture(scope="module")
def sheared_column():
    """(old, new): a jittered, sheared 1 m x 2 m column (h = 0.05 m) and its remesh."""
    old = _deformed(meshes.column(1.0, 2.0, 0.05), gamma=0.2, jitter=0.2, seed=1)
    return old, meshes.remesh(old)


# --------------------------------------------------------------------------- locate
def test_locate_matches_brute_force(sheared_column):
    """Exact against testing every cell: containing cell inside, nearest distance outside."""
    old, _ = sheared_column
    rng = np.random.default_rng(2)
    p = old.points[old.cells]
    lo, hi = old.points.min(axis=0) - 0.1, old.points.max(axis=0) + 0.1
    random = rng.uniform(lo, hi, (800, 2))
    edges = old.edges()[rng.choice(len(old.edges()), 400, replace=False)]
    nodes_mid = np.concatenate([old.points, old.points[edges].mean(axis=1)])
    query = np.concatenate([random, nodes_mid])
    where = PointLocator(old.points, old.cells)(query)
    cell, bary, dist = where.cell, where.barycentric, where.distance

    a, b, c = p[None, :, 0], p[None, :, 1], p[None, :, 2]
    q = query[:, None, :]

    def orient(u, v, w):
        return (v[..., 0] - u[..., 0]) * (w[..., 1] - u[..., 1]) - (v[..., 1] - u[..., 1]) * (
            w[..., 0] - u[..., 0]
        )

    lam = (
        np.stack([orient(q, b, c), orient(a, q, c), orient(a, b, q)], -1)
        / orient(a, b, c)[..., None]
    )
    depth = lam.min(axis=-1)  # (query, cells): >= 0 inside the cell
    inside = depth.max(axis=1) >= -1e-12
    n_rand = len(random)
    # Random points inside: the unique containing cell (ties have probability zero).
    assert np.array_equal(cell[:n_rand][inside[:n_rand]], depth[:n_rand].argmax(1)[inside[:n_rand]])
    # Nodes and edge midpoints: a cell that contains them (to 1e-12 in barycentric terms).
    assert inside[n_rand:].all()
    assert depth[np.arange(len(query)), cell][inside].min() >= -1e-12
    # Every point is reproduced by its barycentric coordinates (inside to round-off).
    back = np.einsum("qa,qak->qk", bary, old.points[old.cells[cell]])
    assert np.abs(back - query)[inside].max() <= 1e-14 * 2.0
    assert np.all(dist[inside] == 0.0)

    # Outside: the distance to the nearest cell, and the point moved onto it.
    def seg(u, v):
        d = v - u
        t = np.clip(((q - u) * d).sum(-1) / (d * d).sum(-1), 0.0, 1.0)
        return np.linalg.norm(u + t[..., None] * d - q, axis=-1)

    nearest = np.minimum(np.minimum(seg(a, b), seg(b, c)), seg(c, a)).min(axis=1)
    out = ~inside
    assert out.sum() > 50
    assert np.allclose(dist[out], nearest[out], rtol=1e-12, atol=1e-15)
    assert np.allclose(np.linalg.norm(back - query, axis=1)[out], nearest[out], atol=1e-14)
    assert np.all(bary >= 0.0) or np.all(bary[out] >= 0.0)


# --------------------------------------------------------------------------- nodal fields
def test_linear_nodal_field_is_exact():
    """Linear interpolation reproduces a linear velocity at every new node to 1e-12."""
    old = _deformed(meshes.hopper(30.0, 0.1, h=0.03), gamma=0.1, jitter=0.25, seed=3)
    new = meshes.remesh(old)

    def field(x):
        return np.column_stack([0.3 - 1.2 * x[:, 0] + 0.7 * x[:, 1], -2.0 + 0.4 * x[:, 0]])

    out = transfer_nodal(old, new, {"v": field(old.points), "T": old.points[:, 1] * 3.0})
    assert out["v"].shape == (new.n_points, 2) and out["T"].shape == (new.n_points,)
    assert np.abs(out["v"] - field(new.points)).max() <= 1e-12
    assert np.abs(out["T"] - 3.0 * new.points[:, 1]).max() <= 1e-12


# --------------------------------------------------------------------------- cell state
def test_constant_state_is_exact(sheared_column):
    """A uniform state (stress, void ratio, flags) arrives unchanged, counters reset; raw mass
    exact."""
    old, new = sheared_column
    sig = np.array([[-5e3, 1e3, 0.0], [1e3, -8e3, 0.0], [0.0, 0.0, -4e3]])
    n = old.n_cells
    st = _state(n, sig, 0.9, plastic=np.ones(n, bool), visits=np.full(n, 7))
    res = transfer_cell_state(old, new, st, DECLARED, particle_density=RHO_P)
    out = res.state
    assert np.abs(out.stress - sig).max() <= 1e-12 * 8e3
    assert np.abs(out.void_ratio - 0.9).max() <= 1e-12
    assert out.plastic.all() and np.all(out.visits == 0) and out.visits.dtype == np.int64
    assert np.allclose(out.alpha, 1.0, rtol=1e-14)
    # Same polygon, uniform density: the mass (rho_p / 1.9 * area) is kept without correction.
    m = RHO_P / 1.9 * old.area()
    assert res.report.mass_before == pytest.approx(m, rel=1e-12)
    assert abs(res.report.raw_drift) <= 1e-12 and res.report.max_projection <= 1e-12
    assert res.report.uncovered <= 1e-12


def test_linear_stress_error_falls_with_refinement():
    """A linear stress (exact mean per old cell) is carried with error O(h): rate > 0.8."""
    errors, sizes = [], []
    for h in (0.1, 0.05, 0.025):
        old = _deformed(meshes.column(1.0, 2.0, h), gamma=0.3, jitter=0.3, seed=4)
        new = meshes.remesh(old)
        st = _state(old.n_cells, _linear_stress(_centroids(old)), 1.0)
        out = transfer_cell_state(old, new, st, DECLARED).state
        diff = out.stress - _linear_stress(_centroids(new))
        a = new.cell_areas()
        errors.append(math.sqrt(np.sum(a * np.sum(diff**2, axis=(1, 2))) / a.sum()))
        sizes.append(h)
    rates = np.log(np.array(errors[:-1]) / errors[1:]) / np.log(np.array(sizes[:-1]) / sizes[1:])
    fitted = np.polyfit(np.log(sizes), np.log(errors), 1)[0]
    print(
        f"linear stress: L2 errors {np.round(errors, 2)} Pa, rates {np.round(rates, 2)}, "
        f"fitted {fitted:.2f}"
    )
    assert errors[-1] < 50.0  # Pa, against gradients of 0.3-8 kPa/m at h = 2.5 cm
    assert fitted > 0.8 and rates.min() > 0.8


def test_mass_of_piecewise_constant_density_on_hopper():
    """Cell-wise random void ratio on a jittered hopper: raw drift at round-off (exact
    overlaps); with the global correction the mass is kept to 1e-12."""
    raw_tol = 1e-12
    old = _deformed(meshes.hopper(30.0, 0.1, h=0.02), gamma=0.05, jitter=0.25, seed=5)
    new = meshes.remesh(old)
    rng = np.random.default_rng(6)
    e = rng.uniform(0.6, 1.6, old.n_cells)
    st = _state(old.n_cells, np.zeros((3, 3)), e)
    res = transfer_cell_state(old, new, st, DECLARED, particle_density=RHO_P)
    rep = res.report
    print(rep)
    assert rep.mass_before == pytest.approx(RHO_P * np.sum(old.cell_areas() / (1 + e)), rel=1e-13)
    assert abs(rep.raw_drift) < raw_tol
    assert abs(rep.mass_after / rep.mass_before - 1.0) <= 1e-12
    assert rep.correction == pytest.approx(1.0, abs=raw_tol)
    m_new = RHO_P * np.sum(new.cell_areas() / (1.0 + res.state.void_ratio))
    assert m_new == pytest.approx(rep.mass_before, rel=1e-12)
    raw = transfer_cell_state(
        old, new, st, DECLARED, particle_density=RHO_P, conservative="none"
    )
    assert raw.report.correction == 1.0
    assert raw.report.mass_after == pytest.approx(rep.mass_after_raw, rel=1e-13)
    # Averaging keeps the void ratio within the old range (a bounded, monotone transfer) ...
    e_raw = raw.state.void_ratio
    assert e.min() - 1e-9 <= e_raw.min() <= e_raw.max() <= e.max() + 1e-9
    # ... and the global correction scales every solid fraction 1 / (1 + e) by one factor, so
    # the range moves with it (by round-off here, where the domains coincide).
    c = rep.void_ratio_correction
    lo, hi = (1.0 + e.min()) / c - 1.0, (1.0 + e.max()) / c - 1.0
    assert lo - 1e-9 <= res.state.void_ratio.min() <= res.state.void_ratio.max() <= hi + 1e-9
    assert res.state.void_ratio == pytest.approx((1.0 + e_raw) / c - 1.0, rel=1e-12)


def test_twenty_remesh_cycles_of_a_sheared_column():
    """20 shear + remesh + transfer cycles: mass to 1e-12, raw drift at round-off per cycle.

    The stress of a smooth initial state is advected with the material (here a pure shear of
    the nodes, no constitutive update), so after the cycles it must still match the initial field
    at the material points; the transfer's smoothing is reported and bounded.
    """
    mesh = meshes.column(1.0, 2.0, 0.06)
    rng = np.random.default_rng(7)
    e0 = rng.uniform(0.7, 1.3, mesh.n_cells)  # cell-wise constant

    def smooth(x):
        s = np.zeros((len(x), 3, 3))
        s[:, 0, 0] = -4e3 * (1.0 + np.sin(2.0 * x[:, 0]) * np.cos(1.5 * x[:, 1]))
        s[:, 1, 1] = -6e3 * (2.0 - x[:, 1]) - 1e3
        s[:, 0, 1] = s[:, 1, 0] = 1e3 * np.sin(x[:, 1])
        return s

    st = _state(mesh.n_cells, smooth(_centroids(mesh)), e0)
    cell_mass = RHO_P / (1.0 + e0) * mesh.cell_areas()
    m0 = cell_mass.sum()
    gamma, drifts = 0.04, []
    for k in range(20):
        old = _deformed(mesh, gamma=gamma, jitter=0.1, seed=100 + k)
        mesh = meshes.remesh(old)
        res = transfer_cell_state(
            old, mesh, st, DECLARED, particle_density=RHO_P, cell_mass=cell_mass
        )
        # The void-ratio mass rho_p V / (1 + e) is kept from old to new mesh as well (the
        # jitter changes it between cycles: it moves nodes, not material, at fixed e).
        m_e_old = RHO_P * np.sum(old.cell_areas() / (1.0 + st.void_ratio))
        st, cell_mass = res.state, res.cell_mass
        m_e_new = RHO_P * np.sum(mesh.cell_areas() / (1.0 + st.void_ratio))
        assert m_e_new == pytest.approx(m_e_old, rel=1e-12)
        drifts.append(res.report.raw_drift)
        assert res.report.mass_before == pytest.approx(m0, rel=1e-12)
    assert cell_mass.sum() == pytest.approx(m0, rel=1e-12)
    assert max(map(abs, drifts)) < 1e-12  # exact overlaps: round-off
    # Material coordinates of the new centroids: undo the accumulated shear (jitter moves only
    # mesh nodes, not material, as a remesh would not; its effect is part of the error below).
    x = _centroids(mesh).copy()
    x[:, 0] -= 20 * gamma * x[:, 1]
    exact = smooth(x)
    a = mesh.cell_areas()
    err = math.sqrt(np.sum(a * np.sum((st.stress - exact) ** 2, axis=(1, 2))) / a.sum())
    scale = math.sqrt(np.sum(a * np.sum(exact**2, axis=(1, 2))) / a.sum())
    print(
        f"20 cycles: raw drift per cycle max {max(map(abs, drifts)):.1e}; stress L2 error "
        f"{err / scale:.2%}"
    )
    assert err / scale < 0.05


def test_axisymmetric_mass_matches_solid_of_revolution():
    """Frustum r <= R(z): V = pi H (R1^2 + R1 R2 + R2^2) / 3 (uniform), and a radial density.

    Solid fraction phi = a + b r: M = 2 pi rho_p int_0^H (a R^2 / 2 + b R^3 / 3) dz, with
    int R^k dz = H (R2^(k+1) - R1^(k+1)) / ((k + 1)(R2 - R1)); one-point cells are O(h^2) off.
    """
    r1, r2, height, h = 0.1, 0.3, 0.4, 0.015
    poly = np.array([[0.0, 0.0], [r1, 0.0], [r2, height], [0.0, height]])
    mesh = meshes.mesh_polygon([poly], [np.array([1, 2, 3, 4])], h, axisymmetric=True)
    old = _deformed(mesh, jitter=0.25, seed=8)
    new = meshes.remesh(old)
    assert new.axisymmetric
    vol = math.pi * height * (r1**2 + r1 * r2 + r2**2) / 3.0
    res = transfer_cell_state(
        old, new, _state(old.n_cells, 0.0, 1.5), DECLARED, particle_density=RHO_P
    )
    assert res.report.mass_before == pytest.approx(RHO_P / 2.5 * vol, rel=1e-12)
    assert res.report.mass_after_raw == pytest.approx(RHO_P / 2.5 * vol, rel=1e-12)

    a, b = 0.3, 1.0  # phi = 0.3 at the axis, 0.6 at r = 0.3 m

    def ik(k):
        return height * (r2 ** (k + 1) - r1 ** (k + 1)) / ((k + 1) * (r2 - r1))

    exact = 2.0 * math.pi * RHO_P * (a * ik(2) / 2.0 + b * ik(3) / 3.0)
    phi = a + b * _centroids(old)[:, 0]
    st = _state(old.n_cells, 0.0, 1.0 / phi - 1.0)
    res = transfer_cell_state(
        old, new, st, DECLARED, particle_density=RHO_P, conservative="none"
    )
    rep = res.report
    # Averaging the same data by area alone (as if plane) biases the density towards the axis;
    # the 2 pi r weighting is what keeps the raw mass.
    flat = transfer_cell_state(
        dataclasses.replace(old, axisymmetric=False),
        dataclasses.replace(new, axisymmetric=False),
        st,
        DECLARED,
    )
    phi_flat = 1.0 / (1.0 + flat.state.void_ratio)
    m_flat = RHO_P * 2 * math.pi * np.sum(new.cell_areas() * _centroids(new)[:, 0] * phi_flat)
    print(
        f"axisymmetric: exact {exact:.6f} kg, before {rep.mass_before:.6f}, raw "
        f"after {rep.mass_after_raw:.6f} (drift {rep.raw_drift:+.1e}; area-weighted "
        f"{m_flat / rep.mass_before - 1.0:+.1e})"
    )
    assert rep.mass_before == pytest.approx(exact, rel=1e-3)
    assert rep.mass_after_raw == pytest.approx(exact, rel=1e-3)
    assert abs(rep.raw_drift) < 1e-12
    assert abs(m_flat / rep.mass_before - 1.0) > 2.0 * abs(rep.raw_drift)


def test_new_domain_larger_than_old():
    """A new mesh reaching 0.1 m past the old top: nearest-material fill, reported, finite.

    The uncovered fraction is the extra area over the new area, 0.1 / 2.1; the farthest new node
    lies 0.1 m from the old domain.
    """
    old = meshes.column(1.0, 2.0, 0.05)
    new = meshes.column(1.0, 2.1, 0.05)
    sig = np.diag([-1e3, -2e3, -1.5e3])
    res = transfer_cell_state(old, new, _state(old.n_cells, sig, 0.8), DECLARED)
    rep = res.report
    assert rep.uncovered == pytest.approx(0.1 / 2.1, rel=1e-12)
    assert rep.max_projection == pytest.approx(0.1, rel=1e-12) and rep.n_outside > 10
    assert np.abs(res.state.stress - sig).max() <= 1e-12 * 2e3
    # Raw, the uniform void ratio is kept and the mass grows by 0.1 / 2; the global correction
    # spreads the old mass over the new volume instead: 1 + e = 1.8 * 2.1 / 2.
    assert rep.raw_drift == pytest.approx(0.05, rel=1e-12)
    assert rep.mass_after == pytest.approx(rep.mass_before, rel=1e-12)
    assert np.allclose(res.state.void_ratio, 1.8 * 2.1 / 2.0 - 1.0, rtol=1e-12)
    raw = transfer_cell_state(
        old, new, _state(old.n_cells, sig, 0.8), DECLARED, conservative="none"
    )
    assert np.allclose(raw.state.void_ratio, 0.8, rtol=1e-12)
    v = transfer_nodal(old, new, {"v": old.points})["v"]
    top = new.points[:, 1] > 2.0
    assert np.allclose(v[top, 1], 2.0, rtol=0, atol=1e-12)  # projected onto the old top


def _masses(mesh, rho):
    return rho * mesh.cell_areas()


@pytest.mark.parametrize("top_new", [2.1, 1.997])
def test_local_conservation_keeps_each_cells_mass_where_the_domain_changed(top_new):
    """A remesh whose boundary moved (closed a crack: the new domain reaches 0.1 m past the
    old top; cut a tongue: it ends 3 mm below it) on a column whose top 0.3 m is looser
    (e = 1.0 over 0.8). ``"global"`` rescales every cell of the column by the same factor;
    ``"local"`` keeps the mass exactly and the change where it happened: the band past the
    old top holds (next to) nothing, the material cut off goes into the loose cells beside
    the cut, and no cell gets denser than the densest old one."""
    from biomassfe.fem.kernels.transfer import UNCOVERED_SHARE

    old = meshes.column(1.0, 2.0, 0.05)
    new = meshes.column(1.0, top_new, 0.05)
    sig = np.diag([-1e3, -2e3, -1.5e3])
    e0, e_top, rho_p = 0.8, 1.0, 430.0
    e_old = np.where(_centroids(old)[:, 1] > 1.7, e_top, e0)
    m_old = old.cell_areas() * rho_p / (1 + e_old)
    res = {c: transfer_cell_state(old, new, _state(old.n_cells, sig, e_old), DECLARED,
                                  particle_density=rho_p, cell_mass=m_old, conservative=c)
           for c in ("global", "local")}
    y = _centroids(new)[:, 1]
    far = y < 1.6
    loc, glob = res["local"], res["global"]
    # the global factor moves every cell; the local remap leaves the cells away from the
    # change exactly as they were
    assert np.abs(glob.state.void_ratio[far] - e0).min() > 1e-4
    assert np.abs(loc.state.void_ratio[far] - e0).max() < 1e-12
    assert np.allclose(loc.cell_mass[far], new.cell_areas()[far] * rho_p / (1 + e0),
                       rtol=1e-12)
    assert np.allclose(loc.state.stress, sig, rtol=0, atol=1e-9)
    phi = 1.0 / (1.0 + loc.state.void_ratio)
    solid = float(phi @ new.cell_areas()) * rho_p
    assert phi.max() <= 1.0 / (1 + e0) * (1 + 1e-12)  # never denser than the densest old
    if top_new > 2.0:  # past the old top: next to no material there, the mass kept
        beyond = new.points[new.cells][:, :, 1].min(axis=1) >= 2.0 - 1e-12  # wholly past it
        assert np.all(phi[beyond] <= 1.0001 * UNCOVERED_SHARE / (1 + e_top))
        extra = UNCOVERED_SHARE * 0.1 / 2.0 * (1 + e0) / (1 + e_top)  # the empty band's floor
        assert loc.cell_mass.sum() == pytest.approx(m_old.sum(), rel=1.01 * extra)
        assert solid == pytest.approx(m_old.sum(), rel=1.01 * extra)
    else:  # cut: the mass kept to round-off, the loose cells beside the cut denser
        assert loc.cell_mass.sum() == pytest.approx(m_old.sum(), rel=1e-12)
        assert solid == pytest.approx(m_old.sum(), rel=1e-12)
        assert phi[y > 1.95].max() > 1.03 / (1 + e_top)
        assert np.abs(loc.state.void_ratio[(y > 1.75) & (y < 1.9)] - e_top).max() < 1e-12
    assert loc.report.correction == 1.0


def test_a_cut_through_a_uniformly_dense_sample_is_spread_over_it():
    """Every cell at the densest state: what a cut takes off fits nowhere below the limit, so
    it goes to every cell by one factor (the global correction on the excess alone), and the
    densest solid fraction rises by exactly the share cut off (3 mm of 2 m), not more."""
    old = meshes.column(1.0, 2.0, 0.05)
    new = meshes.column(1.0, 1.997, 0.05)
    e0, rho_p = 0.8, 430.0
    m_old = old.cell_areas() * rho_p / (1 + e0)
    out = transfer_cell_state(old, new, _state(old.n_cells, 0.0, e0), DECLARED,
                              particle_density=rho_p, cell_mass=m_old, conservative="local")
    phi = 1.0 / (1.0 + out.state.void_ratio)
    assert float(phi @ new.cell_areas()) * rho_p == pytest.approx(m_old.sum(), rel=1e-12)
    assert phi.max() == pytest.approx(2.0 / 1.997 / (1 + e0), rel=1e-9)
    assert phi.min() == pytest.approx(phi.max(), rel=1e-9)


def _chain_remap(n: int):
    """A bare local remap over ``n`` unit cells in a row, each the neighbour of the next."""
    from scipy import sparse

    from biomassfe.fem.kernels.transfer import _LocalRemap

    remap = _LocalRemap.__new__(_LocalRemap)
    remap.v_new = np.ones(n)
    i = np.arange(n - 1)
    remap.adjacency = sparse.csr_matrix((np.ones(2 * (n - 1)), (np.r_[i, i + 1], np.r_[i + 1, i])),
                                        shape=(n, n))
    return remap


# --------------------------------------------------------------------------- options, errors
@pytest.mark.parametrize("name", constitutive.available())
def test_every_plugin_state_transfers(name, sheared_column):
    """Each registered model's declared state arrives with its names, shapes and dtypes; a
    uniform initial state is kept (stress to 1e-12, flags and counters exactly)."""
    old, new = sheared_column
    model = constitutive.get(name)
    sig = np.diag([-2e3, -5e3, -2e3])
    st = model.initial_state(old.n_cells, sig, 0.9)
    loc = PointLocator(old.points, old.cells)
    res = transfer_cell_state(
        old,
        new,
        st,
        model.state_variables(),
        locator=loc,
        particle_density=model.params.particle_density,
    )
    out = res.state
    for field, var in model.state_variables().items():
        assert out.fields[field].shape == (new.n_cells, *var.shape)
        assert out.fields[field].dtype == st.fields[field].dtype
        first = st.fields[field][0]
        assert np.allclose(out.fields[field], first, rtol=1e-12, atol=1e-12 * np.abs(sig).max())
    assert np.allclose(out.void_ratio, 0.9, rtol=1e-12)
    v = transfer_nodal(old, new, {"v": old.points}, locator=loc)["v"]
    assert np.abs(v - new.points).max() <= 1e-12


def test_bad_inputs_are_refused(sheared_column):
    old, new = sheared_column
    st = _state(old.n_cells, 0.0, 1.0)
    with pytest.raises(ValueError, match="declares"):
        transfer_cell_state(old, new, st, {"stress": (3, 3), "void_ratio": ()})
    with pytest.raises(ValueError, match="conservative"):
        transfer_cell_state(old, new, st, DECLARED, conservative="exact")
    with pytest.raises(ValueError, match="shape"):
        transfer_cell_state(old, new, st.take(slice(0, 10)), DECLARED)
    with pytest.raises(ValueError, match="shape"):
        transfer_nodal(old, new, {"v": np.zeros((3, 2))})
    folded = dataclasses.replace(old, cells=old.cells.copy())
    folded.cells[5] = folded.cells[5, ::-1]  # one inverted cell: the mesh overlaps itself
    with pytest.raises(ValueError, match="cell 5 .* area"):
        transfer_cell_state(folded, new, st, DECLARED)
    with pytest.raises(ValueError, match="cell 5 .* area"):
        transfer_nodal(folded, new, {"v": old.points})


def test_cost_of_one_transfer_on_twenty_thousand_cells():
    """Report the wall time of one transfer (~2e4 cells); well below 1 s."""
    old = _deformed(meshes.column(1.0, 2.0, 0.0145), gamma=0.1, jitter=0.2, seed=10)
    new = meshes.remesh(old)
    st = _state(old.n_cells, _linear_stress(_centroids(old)), 1.0)
    mass = np.ones(old.n_cells)
    transfer_cell_state(old, new, st, DECLARED, cell_mass=mass)  # compile and warm up
    best_state = best_nodal = math.inf
    for _ in range(3):
        t0 = time.perf_counter()
        transfer_cell_state(old, new, st, DECLARED, cell_mass=mass)
        t1 = time.perf_counter()
        transfer_nodal(old, new, {"v": old.points})
        t2 = time.perf_counter()
        best_state, best_nodal = min(best_state, t1 - t0), min(best_nodal, t2 - t1)
    print(
        f"transfer on {old.n_cells} -> {new.n_cells} cells: state {best_state * 1e3:.0f} ms, "
        f"velocity {best_nodal * 1e3:.0f} ms"
    )
    assert 1.5e4 < old.n_cells < 3e4
    assert best_state + best_nodal < 2.0  # generous for a loaded CI machine; ~0.1 s expected


def test_local_cap_keeps_the_excess_near_and_cannot_ratchet():
    """The cap of the local remap: the limit is the densest old cell itself (no margin), an
    overloaded cell's excess goes to the neighbours with room, the nearest first, and cells
    farther than the rings stay as they were; the total is kept. Applied remesh after
    remesh to a cell that receives cut-off material every time, the densest solid fraction
    does not rise at all while there is room, and by no more than the share that did not fit
    once there is none (a cap of 10 % above the densest cell ratcheted a dense hopper charge
    to e = 0)."""
    from biomassfe.fem.kernels.transfer import LOCAL_RINGS, _LocalRemap

    phi = np.array([0.6, 0.55, 0.5])
    assert _LocalRemap.densest(phi) == 0.6
    n = 12
    remap = _chain_remap(n)
    amount = np.full(n, 0.4)
    amount[0] = 0.9  # beside a cut: 0.3 over the limit of 0.6
    capped = remap.cap(amount, 0.6)
    assert capped.sum() == pytest.approx(amount.sum(), rel=1e-12)
    assert capped.max() <= 0.6 * (1 + 1e-12)
    assert capped[1] == pytest.approx(0.6, rel=1e-9)  # the nearest neighbour filled first
    assert capped[2] == pytest.approx(0.5, rel=1e-6)  # then the next, with what is left
    assert np.allclose(capped[LOCAL_RINGS + 1:], 0.4, rtol=0, atol=1e-9)  # beyond: untouched
    assert remap.spill[2] < 1e-9  # nothing left for the whole sample but a trace

    # no room within the rings: the rest into the room left anywhere, in proportion to it
    full = np.full(n, 0.6)
    full[0], full[-1] = 0.9, 0.3
    capped = remap.cap(full, 0.6)
    assert capped.sum() == pytest.approx(full.sum(), rel=1e-12)
    assert capped[-1] == pytest.approx(0.6, rel=1e-6) and capped.max() <= 0.6 * (1 + 1e-12)

    # every cell at the limit: one factor over all, the densest rising by what did not fit
    state = np.full(n, 0.6)
    for _ in range(50):
        densest = state.max()  # the old cells' densest
        state[0] += 0.006  # 0.1 % of the total cut off into one cell at every remesh
        state = remap.cap(state, densest)
    total = 0.6 * n + 50 * 0.006
    assert state.sum() == pytest.approx(total, rel=1e-12)
    assert state.max() == pytest.approx(state.min(), rel=1e-9)  # spread, not crammed
    assert state.max() == pytest.approx(total / n, rel=1e-9)  # +4 %, where 10 % a remesh was x117


def test_a_transfer_never_leaves_a_cell_without_voids(sheared_column):
    """A void ratio of zero or below is no state of a granular material: a transfer that
    would produce one is refused with the count of such cells (here forced: an old state
    at e = -0.05 everywhere, carried over as it is)."""
    old, new = sheared_column
    e = np.full(old.n_cells, -0.05)
    with pytest.raises(ValueError, match="no voids"):
        transfer_cell_state(old, new, _state(old.n_cells, 0.0, e), DECLARED,
                            conservative="none")
    ok = transfer_cell_state(old, new, _state(old.n_cells, 0.0, np.full(old.n_cells, 0.8)),
                             DECLARED, conservative="local")
    assert np.all(ok.state.void_ratio > 0.0)
