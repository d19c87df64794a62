"""Verification: the pore air's Darcy pressure (biomassfe.solver.pore_air).

A column of width B and height H in a box (walls at both sides and the base, sealed), open at
its top, dilating at a uniform rate theta: the air drawn in through the top obeys
``C p'' = theta`` with ``p(H) = 0`` and ``p'(0) = 0``, so ``p(y) = theta (y^2 - H^2) / (2 C)``,
``C = k / mu_a``. Source: Darcy's law and the air's mass balance. Linear triangles on an
unstructured mesh are not nodally exact for the quadratic answer: their error is O(h^2),
3.7e-4 of the base pressure measured at h = H / 12.5; the tolerance is 1e-3 of it. The same
in an (r, z) cylinder (the axis sealed, the answer independent of r) and, with the symmetry
line sealed instead of the left wall, in a half model.
"""

from __future__ import annotations

import numpy as np
import pytest

import constitutive
import meshes
from biomassfe.fem.distributed import DistributedMesh
from biomassfe.solver import Fix, PoreAir, RigidWall, Solver, SolverOptions, Stage
from biomassfe.solver.pore_air import DarcyPressure
from meshes import Wall

WIDTH, HEIGHT = 0.2, 0.5


def _column_pressure(make_rectangle, sides, axisymmetric=False, walls=("base", "right",
                                                                         "left"), h=0.04):
    from mpi4py import MPI

    mesh = make_rectangle(WIDTH, HEIGHT, h, sides=sides, axisymmetric=axisymmetric)
    dm = DistributedMesh(mesh, MPI.COMM_WORLD)
    air = PoreAir(particle_size=1.0e-3)
    e, theta = 0.8, 2.0
    # material on each wall's left
    segs = {"base": Wall((0.0, 0.0), (WIDTH, 0.0)), "right": Wall((WIDTH, 0.0), (WIDTH, HEIGHT)),
            "left": Wall((0.0, HEIGHT), (0.0, 0.0))}
    live = [RigidWall(segment=segs[w], name=w) for w in walls]
    darcy = DarcyPressure(air, dm)
    nc = len(dm.cells)
    p = darcy.solve(dm.x, dm.cells, np.full(nc, e), np.full(nc, theta), live, 1e-3)
    C = float(air.permeability(np.array([e]))[0]) / air.viscosity
    exact = theta * (dm.x[:, 1] ** 2 - HEIGHT ** 2) / (2.0 * C)
    return p, exact, theta * HEIGHT ** 2 / (2.0 * C)


def test_dilating_column_draws_air_through_its_top(make_rectangle):
    p, exact, base = _column_pressure(make_rectangle, ("base", "right", "free_surface", "left"))
    assert base > 100.0  # Pa: not a vanishing case
    assert np.abs(p - exact).max() < 1e-3 * base
    assert p.max() <= 1e-9 * base  # suction everywhere: the air flows in


def test_half_column_with_a_sealed_symmetry_line(make_rectangle):
    p, exact, base = _column_pressure(make_rectangle, ("base", "right", "free_surface",
                                                       "symmetry"), walls=("base", "right"))
    assert np.abs(p - exact).max() < 1e-3 * base


def test_axisymmetric_cylinder_draws_air_through_its_top(make_rectangle):
    """The r-weighted conductance is integrated at the centroid (one point): the error is
    O(h^2) still: 1.2e-3 of the base pressure at h = 0.04 m, 0.35 times that at h = 0.02 m
    (measured); halving h must cut it below 0.45 of that (first order: 0.5)."""
    errors = []
    for h in (0.04, 0.02):
        p, exact, base = _column_pressure(make_rectangle, ("base", "right", "free_surface",
                                                           "axis"),
                                          axisymmetric=True, walls=("base", "right"), h=h)
        errors.append(np.abs(p - exact).max() / base)
    assert errors[0] < 2e-3
    assert errors[1] < 0.45 * errors[0]


def test_a_side_opened_to_the_air_relieves_the_pressure(make_rectangle):
    """With the left side open as well the air also comes in sideways: less suction than the
    sealed column's at every node, and zero on the open side."""
    p, exact, base = _column_pressure(make_rectangle, ("base", "right", "free_surface", "left"),
                                      walls=("base", "right"))
    assert np.all(p >= exact - 1e-9 * base)
    assert p.min() > -0.9 * base


def test_kozeny_carman_permeability():
    air = PoreAir(particle_size=1.0e-3)
    e = 0.78
    n = e / (1 + e)
    assert air.permeability(np.array([e]))[0] == pytest.approx(1e-6 * n ** 3 / (180 * (1 - n) ** 2))
    with pytest.raises(ValueError, match="particle_size"):
        PoreAir(particle_size=0.0)
    with pytest.raises(ValueError, match="every"):
        PoreAir(particle_size=1e-3, every=0)


def test_pore_air_only_takes_energy_out_of_a_settling_column():
    """An elastic column on a base, held at its sides by prescribed velocities (not walls, so
    open to the air there as at its top), compacts under gravity and drives air out: the
    pressure is above atmospheric while it compacts, and the air's drag keeps the kinetic
    energy below the dry column's."""
    width, height = 0.2, 0.6
    mesh = meshes.column(width, height, 0.05)
    model = constitutive.get("linear_elastic", "linear-elastic-verification")

    def run(air):
        s = Solver(mesh, model, void_ratio=1.0,
                   fixes=[Fix(tags=("left", "right"), x=0.0, name="sides")],
                   walls=[RigidWall(segment=mesh.walls["base"], name="base")],
                   options=SolverOptions(), pore_air=air)
        ke, pmax = [], 0.0
        for _ in s.steps(Stage(name="drop", duration=0.05, gravity=(0.0, -9.81))):
            ke.append(s.kinetic_energy())
            pmax = max(pmax, float(s.p_air.max()))
        return s, np.array(ke), pmax

    dry, ke_dry, _ = run(None)
    # a fine powder (0.05 mm): the air's effect is large
    wet, ke_air, pmax = run(PoreAir(particle_size=5e-5))
    assert pmax > 0.0
    assert ke_air.max() < ke_dry.max()
    assert wet.total_mass() == pytest.approx(dry.total_mass(), rel=1e-12)


def _fine_column(particle_size):
    width, height = 0.2, 0.6
    mesh = meshes.column(width, height, 0.05)
    model = constitutive.get("linear_elastic", "linear-elastic-verification")
    return Solver(mesh, model, void_ratio=1.0,
                  fixes=[Fix(tags=("left", "right"), x=0.0, name="sides")],
                  walls=[RigidWall(segment=mesh.walls["base"], name="base")],
                  options=SolverOptions(), pore_air=PoreAir(particle_size=particle_size))


def test_the_step_keeps_below_the_airs_relaxation_time(monkeypatch):
    """The drag is explicit: a step longer than a cell's relaxation time rho_b k / mu_a is
    unstable. A powder fine enough (15 um) that its relaxation time is a third of the
    column's wave-speed step runs stably on the shorter step; with the limit taken away the
    same column blows up (the limit is what keeps it)."""
    from biomassfe.solver import SolverError

    s = _fine_column(1.5e-5)
    rho = float(s.density().mean())
    t_air = float(s.pore_air.relaxation_time(np.array([1.0]), np.array([rho]))[0])
    assert s.dt == pytest.approx(s.options.safety * t_air, rel=1e-6)
    s.run(Stage(name="drop", duration=0.05, gravity=(0.0, -9.81)))
    assert np.all(np.isfinite(s.v)) and np.abs(s.p_air).max() < 1e6

    monkeypatch.setattr(PoreAir, "relaxation_time", lambda self, e, rho: np.full(len(e), 1.0))
    unlimited = _fine_column(1.5e-5)
    assert unlimited.dt > 2.0 * t_air  # the wave-speed step alone
    with pytest.raises((SolverError, FloatingPointError, ValueError)):
        unlimited.run(Stage(name="drop", duration=0.05, gravity=(0.0, -9.81)))
        assert np.all(np.isfinite(unlimited.v)), "diverged without failing"
