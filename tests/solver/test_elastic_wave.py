"""Verification 1: elastic waves in a bar, and the stable time step.

* Fundamental mode of a fixed-free bar in uniaxial strain (lateral velocity held): the period
  is ``4 L / c`` with ``c = sqrt((K + 4G/3) / rho)`` (P-wave speed). Source: 1-D wave equation;
  tolerance 2 % on ``c``; the discretisation error at 40 cells per length is
  ~1e-4.
* Stability: the largest stable step of the central-difference scheme is ``2 / omega_max``,
  ``omega_max^2`` the largest eigenvalue of ``M^-1 K``, measured here by an eigen solver on the
  solver's own force operator. A step 5 % above it must blow up, 5 % below it must not, and the
  solver's own step (``SolverOptions.safety`` times the element estimate) must lie below it.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import constitutive
from biomassfe.solver import Fix, Solver, SolverError, SolverOptions, Stage

scipy_linalg = pytest.importorskip("scipy.sparse.linalg")

E0 = 1.0  # void ratio: bulk density rho_p / 2 = 1000 kg/m3


@pytest.fixture(scope="module")
def elastic():
    return constitutive.get("linear_elastic", "linear-elastic-verification")


def p_wave_speed(model, e0=E0):
    K, G = model.params.bulk_and_shear
    return math.sqrt((K + 4.0 * G / 3.0) / (model.params.particle_density / (1.0 + e0)))


def everywhere(x):
    return np.ones(len(x), dtype=bool)


@pytest.mark.parametrize("volumetric", ["patch", "nodal", "cell"])
def test_bar_fundamental_mode_gives_p_wave_speed(make_rectangle, elastic, volumetric):
    L, H = 1.0, 0.05
    mesh = make_rectangle(L, H, 0.025)
    c = p_wave_speed(elastic)
    v0 = 1e-3

    def mode(x):
        return np.stack([v0 * np.sin(0.5 * np.pi * x[:, 0] / L), 0.0 * x[:, 0]], axis=1)

    s = Solver(mesh, elastic, void_ratio=E0, velocity=mode,
               fixes=[Fix(tags=("left",), x=0.0, name="clamp"),
                      Fix(where=everywhere, y=0.0, name="uniaxial")],
               options=SolverOptions(volumetric=volumetric, bulk_viscosity=(0.0, 0.0)))
    tip = np.flatnonzero(np.isclose(s.x0[:, 0], L))
    ts, vs = [], []
    for _ in s.steps(Stage(name="free vibration", duration=3.0 * 4.0 * L / c)):
        ts.append(s.t - 0.5 * s.dt_prev)  # the velocities are at half steps
        vs.append(s.v[tip, 0].mean())
    ts, vs = np.array(ts), np.array(vs)
    i = np.flatnonzero(np.sign(vs[:-1]) * np.sign(vs[1:]) < 0)
    crossings = ts[i] - vs[i] * (ts[i + 1] - ts[i]) / (vs[i + 1] - vs[i])
    period = 2.0 * np.mean(np.diff(crossings))
    c_measured = 4.0 * L / period
    assert len(crossings) >= 5
    assert c_measured == pytest.approx(c, rel=0.02)


def _critical_step(solver) -> float:
    """``2 / omega_max`` of the solver's linearised force operator (at rest, zero stress)."""
    s = solver
    x0 = s.x.copy()
    rest = s.state.copy()
    eps = 1e-9  # s: the probe step; u = v * eps is a tiny displacement
    m = s.mass
    n = len(m)

    def stiffness(y):
        # y = M^{1/2} u  ->  M^{-1/2} K u   (a symmetric operator)
        u = (y.reshape(n, 2) / np.sqrt(m)[:, None])
        scale = 1e-9 / max(np.abs(u).max(), 1e-300)  # keep the probe displacement tiny (linear)
        u = u * scale
        s.x[:] = x0
        s.state.assign(rest)
        s.v[:] = u / eps
        s.f[:] = 0.0
        s.dt, s.dt_prev = eps, 0.0
        s._advance(0.0)
        s._internal_force()
        return (-s.f / np.sqrt(m)[:, None]).ravel() / scale

    op = scipy_linalg.LinearOperator((2 * n, 2 * n), matvec=stiffness, dtype=float)
    lam = scipy_linalg.eigsh(op, k=1, which="LA", return_eigenvectors=False, tol=1e-6,
                             v0=np.random.default_rng(0).normal(size=2 * n))[0]
    return 2.0 / math.sqrt(lam)


def _grows(mesh, model, dt, volumetric, steps=600) -> bool:
    rng = np.random.default_rng(1)
    v0 = 1e-6 * rng.normal(size=(mesh.n_points, 2))
    s = Solver(mesh, model, void_ratio=E0, velocity=v0,
               options=SolverOptions(dt=dt, volumetric=volumetric, bulk_viscosity=(0.0, 0.0)))
    ke0 = s.kinetic_energy()
    try:
        s.run(Stage(name="free", duration=steps * dt * (1 + 1e-9)))
    except SolverError:
        return True
    return s.kinetic_energy() > 1e4 * ke0


@pytest.mark.parametrize("volumetric", ["patch", "nodal", "cell"])
def test_step_above_the_stable_limit_blows_up_below_does_not(make_rectangle, elastic,
                                                             volumetric):
    mesh = make_rectangle(0.2, 0.1, 0.025)
    probe = Solver(mesh, elastic, void_ratio=E0,
                   options=SolverOptions(volumetric=volumetric, bulk_viscosity=(0.0, 0.0)))
    own_step = probe.dt
    dt_crit = _critical_step(probe)
    assert own_step < dt_crit
    assert not _grows(mesh, elastic, 0.95 * dt_crit, volumetric)
    assert _grows(mesh, elastic, 1.05 * dt_crit, volumetric)
