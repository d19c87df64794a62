"""Verification 8: the explicit solver on two ranks agrees with the serial run to round-off.

Each rank runs the same problem twice: on ``COMM_WORLD`` (the mesh distributed by DOLFINx)
and alone on ``COMM_SELF`` (the whole mesh); node positions, velocities and cell stresses,
gathered in the input numbering, must agree to 1e-10 relative (only the order of the nodal
sums differs). tests/conftest.py marks this folder ``mpi`` and skips it outside mpirun.
"""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("dolfinx")
MPI = pytest.importorskip("mpi4py.MPI")

import constitutive  # noqa: E402
import meshes  # noqa: E402
from biomassfe.solver import (  # noqa: E402
    Fix,
    Pressure,
    RigidWall,
    SinkLine,
    Solver,
    Stage,
)
from meshes import Wall  # noqa: E402
from meshes import tags as T  # noqa: E402


def _polygon(verts, sides, h, axisymmetric=False):
    comm = MPI.COMM_WORLD
    mesh = None
    if comm.rank == 0:  # gmsh on rank 0, as the DOLFINx demos do
        mesh = meshes.mesh_polygon([np.asarray(verts, float)],
                                   [np.array([T.FACET_TAGS[s] for s in sides])], h,
                                   T.names_for(*sides), axisymmetric)
    return comm.bcast(mesh, root=0)


def _gathered(s):
    dm = s.dmesh
    return (dm.gather_nodes(s.x), dm.gather_nodes(s.v),
            dm.gather_cells(s.state.stress, s.cell_gid), s.reactions, s.discharged)


def _compare(build):
    par = _gathered(build(MPI.COMM_WORLD))
    ser = _gathered(build(MPI.COMM_SELF))
    if MPI.COMM_WORLD.rank != 0:
        return ser
    for a, b in zip(par[:3], ser[:3], strict=True):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-10 * np.abs(b).max())
    for name, r in ser[3].items():
        np.testing.assert_allclose(par[3][name], r, rtol=1e-10, atol=1e-12)
    assert par[4] == pytest.approx(ser[4], rel=1e-12)
    return ser


def test_runs_on_several_ranks():
    assert MPI.COMM_WORLD.size >= 2


def test_footing_on_frictional_floor_matches_serial():
    mesh = _polygon([(0, 0), (0.4, 0), (0.4, 0.2), (0.1, 0.2), (0, 0.2)],
                    ["base", "right", "free_surface", "lid", "left"], 0.02)
    model = constitutive.get("von_mises", "von-mises-verification")

    def build(comm):
        s = Solver(mesh, model, void_ratio=1.0, gravity=(2.0, -9.81), comm=comm,
                   walls=[RigidWall(segment=Wall((-1, 0), (1, 0)), name="floor",
                                    friction_deg=25.0)],
                   fixes=[Fix(tags=("lid",), y=-0.05, name="footing")])
        assert s.total_mass() == pytest.approx(1000.0 * 0.08, rel=1e-12)
        return s.run(Stage(name="press", duration=0.05, damping=0.1))

    _compare(build)


def test_axisymmetric_hypoplastic_with_surcharge_and_sink_matches_serial():
    mesh = _polygon([(0, 0), (0.1, 0), (0.1, 0.1), (0, 0.1)],
                    ["base", "wall", "lid", "axis"], 0.01, axisymmetric=True)
    model = constitutive.get("hypoplastic", "pine-as-ground")

    def build(comm):
        s = Solver(mesh, model, void_ratio=1.0, stress=-100.0 * np.eye(3), comm=comm,
                   gravity=(0.0, -9.81),
                   fixes=[Fix(tags=("axis",), x=0.0, name="axis")],
                   walls=[RigidWall(segment=Wall((0.1, -1.0), (0.1, 1.0)), name="wall",
                                    friction_deg=15.0)],
                   loads=[Pressure(("lid",), 500.0, name="surcharge")],
                   sinks=[SinkLine((0.0, -0.005))])
        return s.run(Stage(name="fall", duration=0.08))

    serial = _compare(build)
    assert serial[4] > 0.0  # the sink removed cells and booked their mass


def test_checkpoint_from_two_ranks_restarts_on_one(tmp_path_factory):
    from biomassfe.solver.checkpoint import restart, save_checkpoint

    comm = MPI.COMM_WORLD
    mesh = _polygon([(0, 0), (0.1, 0), (0.1, 0.1), (0, 0.1)],
                    ["base", "right", "free_surface", "left"], 0.01)
    model = constitutive.get("hypoplastic", "pine-as-ground")

    def bodies():
        return dict(walls=[RigidWall(segment=Wall((-1, 0), (1, 0)), name="floor",
                                     friction_deg=15.0)],
                    fixes=[Fix(tags=("left", "right"), x=0.0, name="sides")])

    path = comm.bcast(str(tmp_path_factory.mktemp("ck") / "ck.npz") if comm.rank == 0
                      else None, root=0)
    a = Solver(mesh, model, void_ratio=1.0, stress=-100.0 * np.eye(3), gravity=(0, -9.81),
               comm=comm, **bodies())
    a.run(Stage(name="first", duration=0.01))
    save_checkpoint(a, path)
    a.run(Stage(name="second", duration=0.01))
    xa = a.dmesh.gather_nodes(a.x)
    if comm.rank == 0:
        b = restart(path, model, comm=MPI.COMM_SELF, **bodies())
        b.run(Stage(name="second", duration=0.01))
        assert b.step == a.step
        np.testing.assert_allclose(b.dmesh.gather_nodes(b.x), xa, atol=1e-12)


def test_remeshing_on_two_ranks_keeps_the_mass():
    from biomassfe.solver.remesh import remesh

    mesh = _polygon([(0, 0), (0.1, 0), (0.1, 0.1), (0, 0.1)],
                    ["base", "right", "free_surface", "left"], 0.01)
    model = constitutive.get("hypoplastic", "pine-as-ground")
    s = Solver(mesh, model, void_ratio=1.0, stress=-100.0 * np.eye(3), gravity=(0, -9.81),
               walls=[RigidWall(segment=Wall((-1, 0), (1, 0)), name="floor", friction_deg=15.0)])
    s.run(Stage(name="slump", duration=0.02))
    m0 = s.total_mass()
    for _ in range(3):
        report = remesh(s, 0.008, conserve_mass=False)
        assert abs(report.mass_error) < 1e-3
        s.run(Stage(name="slump", duration=0.01))
    assert abs(s.total_mass() / m0 - 1.0) < 3e-3
    assert s.remeshes == 3 and np.all(np.isfinite(s.state.stress))


def test_pore_air_on_two_ranks_matches_serial():
    """The pore air's pressure is solved whole on every rank from the gathered cells: a
    slumping block with a fine powder's permeability (0.1 mm) matches the serial run."""
    from biomassfe.solver import PoreAir

    mesh = _polygon([(0, 0), (0.1, 0), (0.1, 0.1), (0, 0.1)],
                    ["base", "right", "free_surface", "left"], 0.01)
    model = constitutive.get("hypoplastic", "pine-as-ground")
    pressures = {}

    def build(comm):
        s = Solver(mesh, model, void_ratio=1.0, stress=-100.0 * np.eye(3), comm=comm,
                   gravity=(0.0, -9.81), pore_air=PoreAir(particle_size=1e-4),
                   walls=[RigidWall(segment=Wall((-1, 0), (1, 0)), name="floor",
                                    friction_deg=15.0)])
        s.run(Stage(name="slump", duration=0.02))
        pressures[comm.size] = s.dmesh.gather_nodes(s.p_air)
        return s

    _compare(build)
    if MPI.COMM_WORLD.rank == 0:
        par, ser = pressures[MPI.COMM_WORLD.size], pressures[1]
        assert np.abs(ser).max() > 1.0  # Pa: the air does act
        np.testing.assert_allclose(par, ser, rtol=0, atol=1e-9 * np.abs(ser).max())
