"""Verification 2: an elastic column settling under gravity between frictionless walls.

At rest the vertical stress at a material point is the weight of the material above it per
unit area, ``sigma_yy = -rho_0 g d_0`` with ``d_0`` its initial depth and ``rho_0`` the initial
bulk density (mass per area is conserved; the walls carry no shear). Source: statics; tolerance
1 % of the base stress ``rho_0 g H`` in every cell, for the stress in equilibrium
with the nodal forces (``Solver.equilibrium_stress``), taken as its mean over the cell's
anti-locking patch (where the patch pressure lives) for ``volumetric="patch"``. The base
reaction must carry the weight.
"""

from __future__ import annotations

import numpy as np
import pytest

import constitutive
import meshes
from biomassfe.solver import Fix, KineticEnergyStop, RigidWall, Solver, SolverOptions, Stage

G = 9.81


@pytest.mark.parametrize("volumetric", ["patch", "nodal", "cell"])
def test_settled_column_carries_its_weight(volumetric):
    width, height = 0.2, 1.0
    mesh = meshes.column(width, height, 0.05)
    model = constitutive.get("linear_elastic", "linear-elastic-verification")
    e0 = 1.0
    rho0 = model.params.particle_density / (1.0 + e0)
    s = Solver(mesh, model, void_ratio=e0,
               fixes=[Fix(tags=("left", "right"), x=0.0, name="sides")],
               walls=[RigidWall(segment=mesh.walls["base"], name="base")],
               options=SolverOptions(volumetric=volumetric))
    s.run(Stage(name="settle", duration=3.0, damping=0.7, gravity=(0.0, -G), gravity_ramp=0.2,
                stop=KineticEnergyStop(1e-12, min_time=0.5)))
    depth0 = height - s.x0[s.cells][:, :, 1].mean(axis=1)
    syy = s.patch_mean(s.equilibrium_stress()[:, 1, 1])
    exact = s.patch_mean(-rho0 * G * depth0)
    base_stress = rho0 * G * height
    assert np.abs(syy - exact).max() < 0.01 * base_stress
    weight = rho0 * width * height * G
    assert s.total_mass() == pytest.approx(rho0 * width * height, rel=1e-12)
    assert s.reactions["base"][1] == pytest.approx(-weight, rel=1e-3)


def test_axisymmetric_cylinder_under_gravity_and_surcharge():
    """The same statics in an (r, z) cylinder with a surcharge q on its top: ``sigma_zz =
    -(q + rho_0 g d_0)``, the base carries the weight plus ``q pi R^2``. Checks the hoop terms
    of the axisymmetric forces and the pressure load."""
    from biomassfe.solver import Pressure

    radius, height, q = 0.2, 0.5, 2.0e3
    mesh = meshes.oedometer(radius, height, 0.04)  # facets base, wall, lid, axis
    model = constitutive.get("linear_elastic", "linear-elastic-verification")
    e0 = 1.0
    rho0 = model.params.particle_density / (1.0 + e0)
    s = Solver(mesh, model, void_ratio=e0,
               fixes=[Fix(tags=("axis",), x=0.0, name="axis"),
                      Fix(tags=("wall",), x=0.0, name="wall"),
                      Fix(tags=("base",), y=0.0, name="base")],
               loads=[Pressure(("lid",), q, name="surcharge")])
    s.run(Stage(name="settle", duration=3.0, damping=0.7, gravity=(0.0, -G), gravity_ramp=0.2,
                stop=KineticEnergyStop(1e-12, min_time=0.5)))
    depth0 = height - s.x0[s.cells][:, :, 1].mean(axis=1)
    szz = s.patch_mean(s.equilibrium_stress()[:, 1, 1])
    exact = s.patch_mean(-(q + rho0 * G * depth0))
    assert np.abs(szz - exact).max() < 0.01 * (q + rho0 * G * height)
    weight = rho0 * np.pi * radius**2 * height * G
    assert s.reactions["base"][1] == pytest.approx(-(weight + q * np.pi * radius**2), rel=1e-3)
