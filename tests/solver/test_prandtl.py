"""Verification 3: Prandtl's strip footing on a von Mises (Tresca) material, plane strain.

A smooth rigid footing of width B = 2b is pushed into a weightless half-space of undrained
strength c; the limit pressure is ``(2 + pi) c`` (Prandtl 1920; e.g. Chen, Limit Analysis and
Soil Plasticity, 1975). Plastic flow is isochoric, so plain linear triangles lock and
overestimate the limit; the patch (the solver's default) and nodal mean dilatations must not.
Tolerance: 5 % on the pressure at a footing settlement of 10-12 % of b; the plain
element must be off by more than 10 %. Half of the problem is modelled (symmetry at x = 0);
the footing is a prescribed vertical velocity on its nodes (horizontal motion free: smooth).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import constitutive
import meshes
from biomassfe.solver import Fix, Solver, SolverOptions, Stage
from meshes import Refinement
from meshes import tags as T

HALF_WIDTH = 0.5
SPEED = 0.05  # m/s; inertia rho v^2 = 2.5 Pa against c = 1 kPa
RAMP = 0.1  # s


def footing_mesh(h_fine=0.03, h=0.2, width=2.5, depth=1.5):
    b = HALF_WIDTH
    verts = np.array([(0, 0), (width, 0), (width, depth), (b, depth), (0, depth)])
    sides = ["base", "right", "free_surface", "lid", "symmetry"]
    return meshes.mesh_polygon([verts], [np.array([T.FACET_TAGS[s] for s in sides])], h,
                               T.names_for(*sides),
                               refine=[Refinement(h_fine, 1.0, points=((b, depth),))])


def footing_speed(t):
    return -SPEED * min(t / RAMP, 1.0)


def settlement(t):
    return SPEED * (t - RAMP / 2) if t > RAMP else SPEED * t * t / (2 * RAMP)


def limit_pressure(mesh, volumetric, final_settlement=0.06):
    model = constitutive.get("von_mises", "von-mises-verification")
    s = Solver(mesh, model, void_ratio=1.0,
               fixes=[Fix(tags=("symmetry",), x=0.0, name="symmetry"),
                      Fix(tags=("right",), x=0.0, name="right"),
                      Fix(tags=("base",), y=0.0, name="base"),
                      Fix(tags=("lid",), y=footing_speed, name="footing")],
               options=SolverOptions(volumetric=volumetric, record_every=20))
    s.run(Stage(name="load", duration=(final_settlement + SPEED * RAMP / 2) / SPEED, damping=0.3))
    t = np.array([r["time_s"] for r in s.history])
    p = np.array([r["footing_fy_N"] for r in s.history]) / HALF_WIDTH
    d = np.array([settlement(ti) for ti in t])
    late = d >= 0.1 * HALF_WIDTH
    return float(np.mean(p[late])) / model.params.c


@pytest.fixture(scope="module")
def mesh():
    return footing_mesh()


@pytest.mark.parametrize("volumetric", ["patch", "nodal"])
def test_anti_locking_triangles_reach_the_prandtl_limit(mesh, volumetric):
    ratio = limit_pressure(mesh, volumetric)
    assert ratio == pytest.approx(2.0 + math.pi, rel=0.05)


def test_plain_triangles_lock(mesh):
    ratio = limit_pressure(mesh, "cell")
    assert ratio > 1.10 * (2.0 + math.pi)
