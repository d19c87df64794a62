"""Verification 5: steady uniform flow of a DP-mu(I) layer down a rough incline (Bagnold).

A layer of depth h on a no-slip base inclined at theta flows steadily when mu_s < tan(theta) <
mu_2. Uniform flow has ``tau / p = tan(theta)`` at every depth, so the inertial number is the
constant ``I* = I_0 (tan(theta) - mu_s) / (mu_2 - tan(theta))`` (thesis Table 5.1, T3/T7), and
with ``p = rho g cos(theta) (h - y)`` the velocity is Bagnold's profile (GDR MiDi 2004; Jop,
Forterre & Pouliquen 2006)::

    v(y) = 2/3 (I*/d) sqrt(rho g cos(theta) / rho_p) (h^{3/2} - (h - y)^{3/2})

Tolerance 5 % of the surface speed at every node. The layer is a periodic strip
(left and right nodes paired) whose mesh is Lagrangian across the layer and fixed along it
(``ale_fixed``), exact for a flow uniform along the slope. I_0, d and rho_p are the pine set's
(Table 5.2); the elasticity E(p) is made 100 times stiffer because Bagnold's solution is
the rigid-plastic limit: with the pine's soft E(p) the hypoelastic normal-stress differences
(~tau / 2G, 4 % of p) shift mu by 2 % and, mu being steep in I near tan(theta), the speed by 20 %.
The friction coefficients are those of glass beads (mu_s = 0.38, mu_2 = 0.64; Jop, Forterre &
Pouliquen 2006), at theta = 27 deg: with the pine's mu_s = 0.82 a uniform flow needs tan(theta)
between 0.82 and 1, where a cohesionless layer's Mohr circle nearly touches zero stress, and
at the free surface (p -> 0) the velocity fluctuations' normal-stress differences take the top
cells to the tension cut-off (``constitutive.dp_mu_i``), which lets them slide; the glass-bead
cone (mu_2 < sqrt(3)/2) never reaches it, so this checks mu(I) alone.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import constitutive
from biomassfe.solver import Fix, Solver, SolverError, SolverOptions, Stage
from meshes import TriMesh
from meshes import tags as T

G = 9.81
DEPTH = 0.05
THETA = 27.0


def periodic_strip(width: float, height: float, nx: int, ny: int) -> TriMesh:
    """A structured strip of nx x ny squares cut along alternating diagonals."""
    xs, ys = np.linspace(0.0, width, nx + 1), np.linspace(0.0, height, ny + 1)
    X, Y = np.meshgrid(xs, ys)
    points = np.stack([X.ravel(), Y.ravel()], axis=1)

    def node(i, j):
        return j * (nx + 1) + i

    cells = []
    for j in range(ny):
        for i in range(nx):
            a, b, c, d = node(i, j), node(i + 1, j), node(i + 1, j + 1), node(i, j + 1)
            cells += [(a, b, c), (a, c, d)] if (i + j) % 2 == 0 else [(a, b, d), (b, c, d)]
    base = [(node(i, 0), node(i + 1, 0)) for i in range(nx)]
    top = [(node(i + 1, ny), node(i, ny)) for i in range(nx)]
    tags = [T.FACET_TAGS["base"]] * nx + [T.FACET_TAGS["free_surface"]] * nx
    return TriMesh(points=points, cells=np.array(cells), cell_tags=np.ones(len(cells), dtype=int),
                   facets=np.array(base + top), facet_tags=np.array(tags),
                   names=T.names_for("base", "free_surface"))


def bagnold(y, h, rho, prm, theta):
    tan = math.tan(theta)
    i_star = prm.I_0 * (tan - prm.mu_s) / (prm.mu_2 - tan)
    scale = 2.0 / 3.0 * i_star / prm.d * math.sqrt(rho * G * math.cos(theta)
                                                   / prm.particle_density)
    return scale * (h**1.5 - (h - y) ** 1.5)


def layer(rate_measure, ny=40, nx=2, **options):
    """The periodic glass-bead layer on its rough base, held by a gate (see module)."""
    width = DEPTH / ny * nx
    model = constitutive.get("dp_mu_i", "pine-dp-mu-i", E_ref=1.82e6, E_min=6.0e4, mu_s=0.38,
                             mu_2=0.64, rate_measure=rate_measure)
    th = math.radians(THETA)
    e0 = 1.0
    rho = model.params.particle_density / (1.0 + e0)

    def isotropic(c):
        s = np.zeros((len(c), 3, 3))
        s[:, 0, 0] = s[:, 1, 1] = s[:, 2, 2] = -rho * G * math.cos(th) * (DEPTH - c[:, 1])
        return s

    return Solver(periodic_strip(width, DEPTH, nx, ny), model, void_ratio=e0, stress=isotropic,
                  gravity=(G * math.sin(th), -G * math.cos(th)),
                  fixes=[Fix(tags=("base",), x=0.0, y=0.0, name="rough base"),
                         Fix(where=lambda x: np.ones(len(x), dtype=bool), x=0.0, name="gate")],
                  options=SolverOptions(periodic=width, ale_fixed=(True, False), **options))


@pytest.mark.parametrize("rate_measure", ["total", "plastic"])
def test_layer_reaches_the_bagnold_profile(rate_measure):
    # the free-surface node is within 8 % at 20 cells, 2.7 % at 40; with mu(I) of the plastic
    # rate the same profile needs no viscous step limit (14,416 steps here against 31,011)
    s = layer(rate_measure)
    prm = s.model.params
    th = math.radians(THETA)
    s.run(Stage(name="settle", duration=0.05, damping=0.7))
    column = np.flatnonzero(np.isclose(s.x0[:, 0], 0.0))
    column = column[np.argsort(s.x0[column, 1])]
    surface = []
    for _ in s.steps(Stage(name="flow", duration=0.1, release=("gate",))):
        surface.append((s.t, s.v[column[-1], 0]))
    surface = np.array(surface)
    y, v = s.x[column, 1], s.v[column, 0]
    h = y.max()
    expected = bagnold(y, h, float(np.mean(s.density())), prm, th)
    # steady: the surface speed changed by less than 0.5 % over the last 10 ms
    earlier = surface[np.searchsorted(surface[:, 0], s.t - 0.01), 1]
    assert v[-1] == pytest.approx(earlier, rel=0.005)
    assert np.abs(v - expected).max() < 0.05 * expected[-1]


def test_a_step_held_down_by_the_viscous_limit_is_named_as_such():
    # Table 5.1's mu(I) of the total rate: as the layer starts to flow the viscous limit of
    # its bottom cells takes the step below 0.7 of the first one, and the failure says that
    # this is the limit, not a crushed cell; mu(I) of the plastic rate has no such limit and
    # keeps the elastic step
    s = layer("total", dt_collapse=0.7)
    s.run(Stage(name="settle", duration=0.05, damping=0.7))
    with pytest.raises(SolverError, match="the viscous limit of the rate-dependent material"):
        s.run(Stage(name="flow", duration=0.05, release=("gate",)))
    p = layer("plastic", dt_collapse=0.7)
    p.run(Stage(name="settle", duration=0.05, damping=0.7))
    p.run(Stage(name="flow", duration=0.05, release=("gate",)))
    assert p.dt > 0.99 * p.dt0
