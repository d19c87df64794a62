"""Robustness: failures stop the run with a located message after writing the last good state;
a checkpoint restarts the run where it stopped; XDMF/CSV output is written.

(Source: the solver's robustness and output requirements; tolerances are round-off for the
restart, which is rebuilt from the saved arrays only.)
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

import constitutive
import meshes
from biomassfe.solver import Fix, RigidWall, SinkLine, Solver, SolverError, SolverOptions, Stage
from biomassfe.solver.checkpoint import load, restart, save_checkpoint
from biomassfe.solver.output import FieldWriter, ProbeWriter, point_probe, write_history
from meshes import Wall


@pytest.fixture(scope="module")
def column():
    return meshes.column(0.1, 0.1, 0.01)


def _bodies(mesh):
    return dict(walls=[RigidWall(segment=mesh.walls["base"], name="base", friction_deg=15.0),
                       RigidWall(segment=Wall((0.2, 0.1), (-0.2, 0.1)), name="lid",
                                 velocity=(0.0, -0.01))],
                fixes=[Fix(tags=("left", "right"), x=0.0, name="sides")])


def test_unstable_step_stops_with_location_and_writes_last_good_state(column, tmp_path):
    model = constitutive.get("linear_elastic", "linear-elastic-verification")
    rng = np.random.default_rng(3)
    probe = Solver(column, model, void_ratio=1.0)
    path = tmp_path / "last_good.npz"
    s = Solver(column, model, void_ratio=1.0, velocity=1e-4 * rng.normal(size=(column.n_points, 2)),
               options=SolverOptions(dt=3.0 * probe.dt, snapshot_every=5,
                                     failure_path=str(path)))
    with pytest.raises(SolverError) as info:
        s.run(Stage(name="unstable", duration=1.0))
    err = info.value
    text = str(err)
    assert "step" in text and "t =" in text and "likely cause" in text
    assert err.where is not None and len(err.where) == 2
    assert err.snapshot == str(path) and path.exists()
    mesh, arrays, meta = load(path)
    assert meta["step"] < err.step and np.all(np.isfinite(arrays["state_stress"]))
    assert mesh.n_cells == column.n_cells


def test_a_failed_material_update_is_located_at_the_cell_of_its_point(column):
    base = constitutive.get("linear_elastic", "linear-elastic-verification")

    class BreaksAtPointSeven(type(base)):
        calls = 0

        def update(self, state, D, W, dt):
            result = super().update(state, D, W, dt)
            self.calls += 1
            if self.calls == 3:
                raise constitutive.UpdateError("breaks at point 7", 7)
            return result

    s = Solver(column, BreaksAtPointSeven(base.params), void_ratio=1.0, gravity=(0, -9.81))
    with pytest.raises(SolverError, match="material update failed: breaks at point 7") as info:
        s.run(Stage(name="fall", duration=1.0))
    assert info.value.step == 3
    assert info.value.where == pytest.approx(s.centroid[7].tolist(), abs=0.0)


def test_restart_continues_the_run(column, tmp_path):
    model = constitutive.get("hypoplastic", "pine-as-ground")
    a = Solver(column, model, void_ratio=1.0, stress=-100.0 * np.eye(3), gravity=(0, -9.81),
               **_bodies(column))
    a.run(Stage(name="first", duration=0.02))
    ck = save_checkpoint(a, tmp_path / "ck.npz")
    a.run(Stage(name="second", duration=0.02))
    b = restart(ck, model, **_bodies(column))
    assert b.t == pytest.approx(0.02 * (1 - 1e-9), abs=1e-9) and b.step < a.step
    # what a failure right after the restart writes is the restarted state, not t = 0
    assert (b.last_good.t, b.last_good.step) == (b.t, b.step)
    b.run(Stage(name="second", duration=0.02))
    assert b.step == a.step
    ga, gb = a.dmesh.gather_nodes(a.x), b.dmesh.gather_nodes(b.x)
    np.testing.assert_allclose(gb, ga, atol=1e-12)
    sa = a.dmesh.gather_cells(a.state.stress, a.cell_gid)
    sb = b.dmesh.gather_cells(b.state.stress, b.cell_gid)
    np.testing.assert_allclose(sb, sa, rtol=0, atol=1e-9 * np.abs(sa).max())
    assert b.wall("lid").points()[0][1] == pytest.approx(a.wall("lid").points()[0][1])


def test_a_checkpoint_keeps_the_mesh_refinements(column, tmp_path):
    """A run resumed or recovered from a checkpoint remeshes with the refinements it was made
    with (the hopper's outlet line): they travel in the checkpoint."""
    import dataclasses

    from meshes import Refinement

    refine = (Refinement.along((0.0, 0.0), (0.02, 0.0), 0.005, 0.05),
              Refinement(0.01, 0.03, tags=(3,)))
    mesh = dataclasses.replace(column, refine=refine)
    model = constitutive.get("hypoplastic", "pine-as-ground")
    a = Solver(mesh, model, void_ratio=1.0, stress=-100.0 * np.eye(3), gravity=(0, -9.81),
               **_bodies(mesh))
    a.run(Stage(name="first", duration=0.005))
    back, _, _ = load(save_checkpoint(a, tmp_path / "ck.npz"))
    assert back.refine == refine
    assert restart(tmp_path / "ck.npz", model, **_bodies(mesh)).dmesh.trimesh.refine == refine


def test_fields_probes_and_history_are_written(column, tmp_path):
    model = constitutive.get("hypoplastic", "pine-as-ground")
    s = Solver(column, model, void_ratio=1.0, stress=-100.0 * np.eye(3), gravity=(0, -9.81),
               fixes=[Fix(tags=("left", "right"), x=0.0, name="sides")],
               sinks=[SinkLine((0.0, -0.01))])
    fields = FieldWriter(tmp_path / "fields", every=0.02)
    probes = ProbeWriter(tmp_path / "probes.csv", {"top": point_probe((0.0, 0.1), "vy"),
                                                   "discharged": lambda s: s.discharged})
    s.run(Stage(name="fall", duration=0.06), hooks=[fields, probes])
    write_history(s, tmp_path / "history.csv")
    index = json.loads((tmp_path / "fields" / "index.json").read_text())
    assert len(index) >= 3
    assert all((tmp_path / "fields" / e["file"]).exists() for e in index)
    h5py = pytest.importorskip("h5py")
    with h5py.File(tmp_path / "fields" / index[-1]["file"].replace(".xdmf", ".h5")) as f:
        assert {"velocity", "density", "void_ratio", "pressure", "deviatoric_stress",
                "stress_ratio", "active"} <= set(f["Function"])
    assert s.discharged > 0.0
    assert s.total_mass() + s.discharged == pytest.approx(0.01 * 430.0 / 2.0, rel=1e-12)
    rows = (tmp_path / "probes.csv").read_text().splitlines()
    assert rows[0].startswith("time_s,step,top,discharged") and len(rows) > 5
    assert (tmp_path / "history.csv").read_text().startswith("step,time_s,dt_s")


def test_step_parts_are_timed_within_the_stage_time(column):
    from biomassfe.solver.explicit import TIMED_PARTS

    model = constitutive.get("hypoplastic", "pine-as-ground")
    s = Solver(column, model, void_ratio=1.0, stress=-100.0 * np.eye(3), gravity=(0, -9.81),
               **_bodies(column))
    assert set(s.timings) == set(TIMED_PARTS) and not any(s.timings.values())
    s.run(Stage(name="timed", duration=1.0, max_steps=50))
    used = [k for k in TIMED_PARTS if k != "pore air"]  # no pore air in this run
    parts = np.array([s.timings[k] for k in used])
    assert np.all(parts > 0.0) and s.timings["pore air"] == 0.0
    assert parts.sum() <= s.wall_clock
    assert s.cost_per_cell_step() == pytest.approx(s.wall_clock / (50 * s.n_cells))


def test_a_failure_while_setting_up_on_a_new_mesh_writes_the_old_meshes_last_good_state(
        column, tmp_path):
    # the step collapses on the new mesh before its first snapshot: what is written is the
    # last good state of the mesh it was taken on (its node and cell numbers), not a mix
    from biomassfe.fem.distributed import DistributedMesh

    model = constitutive.get("linear_elastic", "linear-elastic-verification")
    path = tmp_path / "last_good.npz"
    s = Solver(column, model, void_ratio=1.0, gravity=(0, -9.81),
               options=SolverOptions(failure_path=str(path), dt_collapse=0.5))
    s.run(Stage(name="fall", duration=5 * s.dt))
    good_step = s.last_good.step
    new = meshes.column(0.1, 0.1, 0.02)
    points = new.points.copy()
    corner = new.cells[0]
    points[corner[2]] = 0.5 * (points[corner[0]] + points[corner[1]]) + 1e-6  # a sliver
    new = dataclasses.replace(new, points=points)
    n = new.n_cells
    state = model.initial_state(n, np.zeros((n, 3, 3)), 1.0)
    with pytest.raises(SolverError, match="collapsed") as info:
        s.rebuild(DistributedMesh(new, s.comm), state=state, velocity=np.zeros((new.n_points, 2)),
                  cell_mass=np.full(n, 1e-3))
    assert info.value.snapshot == str(path)
    mesh, arrays, meta = load(path)
    assert meta["step"] == good_step
    assert mesh.n_cells == column.n_cells and mesh.n_points == column.n_points


def test_a_state_no_mesh_can_carry_stops_the_run_at_the_remesh(column, tmp_path):
    # a cell compacted past the grains' density (solid fraction > 1) cannot be handed to a new
    # mesh: the remesh stops the run with a SolverError (located in time, the last good state
    # written), which a scenario's recovery can act on, instead of an unhandled ValueError
    from biomassfe.solver.remesh import remesh

    model = constitutive.get("linear_elastic", "linear-elastic-verification")
    path = tmp_path / "last_good.npz"
    s = Solver(column, model, void_ratio=1.0, gravity=(0, -9.81),
               options=SolverOptions(failure_path=str(path)))
    s.run(Stage(name="fall", duration=5 * s.dt))
    s.state.void_ratio[3] = -0.02
    cells = s.n_cells
    with pytest.raises(SolverError, match="remesh: void_ratio: .* no voids") as info:
        remesh(s, 0.01)
    err = info.value
    assert err.step == s.step and err.time == s.t and "compacted past" in str(err)
    assert err.snapshot == str(path) and path.exists()
    assert s.n_cells == cells  # the solver is left on its mesh


def test_a_new_mesh_too_small_for_the_mass_is_a_remesh_to_skip(column, monkeypatch):
    # the old state is sound (solid fraction 0.67) but the new mesh holds half its area: the
    # mass would need a solid fraction of 1.33. That mesh is refused as a GeometryError (a
    # Remesher with on_failure="skip" keeps the old mesh and tries again later), not a
    # failure of the run
    import biomassfe.solver.remesh as rm

    model = constitutive.get("linear_elastic", "linear-elastic-verification")
    s = Solver(column, model, void_ratio=0.5, gravity=(0, -9.81))
    half = meshes.column(0.1, 0.05, 0.01)
    monkeypatch.setattr(rm, "_mesh_with_retries", lambda *a, **k: half)
    cells = s.n_cells
    with pytest.raises(meshes.GeometryError, match="50.0% of the material's area"):
        rm.remesh(s, 0.01)
    assert s.n_cells == cells


def test_older_snapshots_are_kept_and_restart_with_their_own_bookings(column, tmp_path):
    """The solver keeps a snapshot at least ``snapshot_every`` steps older than its last good
    state (for a recovery that has to go back further), and a snapshot written later restarts
    with what had been removed as dilute by its own step, so nothing removed after it is
    counted twice."""
    from biomassfe.solver.checkpoint import save_snapshot

    model = constitutive.get("hypoplastic", "pine-as-ground")
    opts = SolverOptions(snapshot_every=20)
    a = Solver(column, model, void_ratio=1.0, stress=-100.0 * np.eye(3), gravity=(0, -9.81),
               options=opts, **_bodies(column))
    a.run(Stage(name="first", duration=0.02))
    old = a.older_good
    assert old is not None and a.last_good.step - old.step >= 20
    assert a.last_good.step - old.step < 40  # the newest one that old, not the first
    booked = a.dilute
    a.dilute = booked + 0.5  # removed after the snapshot
    save_snapshot(a, old, tmp_path / "old.npz")
    b = restart(tmp_path / "old.npz", model, **_bodies(column))
    assert b.t == pytest.approx(old.t) and b.dilute == pytest.approx(old.dilute)
    assert b.dilute == pytest.approx(booked)
