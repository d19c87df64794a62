"""Checkpoints: the whole solver state in one file, to restart on any number of ranks.

A checkpoint holds, in the global numbering (gathered on rank 0): the current node positions
and half-step velocities, the active cells (connectivity, plugin state, fixed masses), the
facet tags and walls of the mesh, the time, step, time steps, discharged mass, gravity, the
displacement of every moving wall and the history rows. It is a numpy ``.npz`` file (no
pickles) with the metadata as a JSON string.

:func:`restart` rebuilds a :class:`~biomassfe.solver.explicit.Solver` from it; the model, the
walls, fixes, loads and sinks are passed again (they are code, not data), and the walls get
their recorded displacements back. The same function writes the "last good state" that the
solver leaves behind when a run fails (:class:`~biomassfe.solver.stability.SolverError`).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from meshes import TriMesh, Wall

FORMAT = 1


def _gather_cells(solver, cells_local, cell_gid, cell_mass, state, theta):
    local = {"gid": cell_gid, "cells": solver.dmesh.node_gid[cells_local], "mass": cell_mass,
             "theta": theta}
    if solver._patch_global is not None:
        local["patch"] = solver._patch_global[cell_gid]
    for nm in state.names():
        local["state:" + nm] = getattr(state, nm)
    parts = solver.comm.gather(local, root=0) if solver.comm.size > 1 else [local]
    if solver.comm.rank != 0:
        return None
    merged = {k: np.concatenate([p[k] for p in parts]) for k in local}
    order = np.argsort(merged["gid"])
    return {k: v[order] for k, v in merged.items()}


def _write(solver, path, x, v, cells_local, cell_gid, cell_mass, state, theta, meta) -> None:
    from .remesh import active_trimesh

    dm = solver.dmesh
    xg = dm.gather_nodes(x)
    vg = dm.gather_nodes(v)
    merged = _gather_cells(solver, cells_local, cell_gid, cell_mass, state, theta)
    if solver.comm.rank != 0:
        solver.comm.barrier()
        return
    tm = dm.trimesh
    mesh, used = active_trimesh(tm, xg, merged["cells"], tm.axisymmetric)
    arrays = {
        "points": mesh.points, "cells": mesh.cells, "facets": mesh.facets,
        "facet_tags": mesh.facet_tags, "velocity": vg[used], "cell_mass": merged["mass"],
        "theta": merged["theta"],
    }
    if "patch" in merged:
        arrays["patch"] = merged["patch"]
    state_names = [k[6:] for k in merged if k.startswith("state:")]
    for nm in state_names:
        arrays["state_" + nm] = merged["state:" + nm]
    meta = dict(meta)
    meta.update({
        "format": FORMAT, "names": mesh.names, "axisymmetric": bool(mesh.axisymmetric),
        "walls": {k: [list(w.p0), list(w.p1)] for k, w in mesh.walls.items()},
        "params": mesh.params, "h": mesh.h, "state_names": state_names,
        "model": getattr(solver.model, "name", ""),
    })
    arrays["meta"] = np.array(json.dumps(meta))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".part.npz")
    np.savez_compressed(tmp, **arrays)
    tmp.replace(path)
    if solver.comm.size > 1:
        solver.comm.barrier()


def _meta(solver, t, step, dt, dt_prev, discharged, walls) -> dict:
    return {
        "time": t, "step": step, "dt": dt, "dt_prev": dt_prev, "dt0": solver.dt0,
        "discharged": discharged, "gravity": solver.gravity.tolist(),
        "wall_states": {w.name: st for w, st in zip(solver.walls, walls, strict=True)},
        "history": solver.history, "remeshes": solver.remeshes, "dilute": solver.dilute,
    }


def save_checkpoint(solver, path) -> Path:
    """Write the solver's current state to ``path`` (collective; rank 0 writes)."""
    meta = _meta(solver, solver.t, solver.step, solver.dt, solver.dt_prev, solver.discharged,
                 [w.state() for w in solver.walls])
    _write(solver, path, solver.x, solver.v, solver.cells, solver.cell_gid, solver.cell_mass,
           solver.state, solver._theta, meta)
    return Path(path)


def save_snapshot(solver, snap, path) -> Path:
    """Write an in-memory snapshot (the last good state) like a checkpoint. Called on every
    rank when the run fails collectively (every failure goes through the dt reduction)."""
    meta = _meta(solver, snap.t, snap.step, snap.dt, snap.dt_prev, snap.discharged, snap.walls)
    _write(solver, path, snap.x, snap.v, snap.cells, snap.cell_gid, snap.cell_mass,
           snap.state, np.zeros(len(snap.cell_gid)), meta)
    return Path(path)


def load(path) -> tuple[TriMesh, dict, dict]:
    """``(mesh, arrays, meta)`` of a checkpoint file."""
    with np.load(path, allow_pickle=False) as data:
        arrays = {k: data[k] for k in data.files}
    meta = json.loads(str(arrays.pop("meta")))
    if meta.get("format") != FORMAT:
        raise ValueError(f"{path}: checkpoint format {meta.get('format')!r}, expected {FORMAT}")
    walls = {k: Wall(tuple(p0), tuple(p1)) for k, (p0, p1) in meta["walls"].items()}
    mesh = TriMesh(arrays["points"], arrays["cells"],
                   np.full(len(arrays["cells"]), meta["names"].get("material", 1)),
                   arrays["facets"], arrays["facet_tags"], meta["names"],
                   meta["axisymmetric"], walls, meta["params"], meta["h"])
    return mesh, arrays, meta


def restart(path, model, *, comm=None, **solver_kwargs):
    """A Solver continuing the run saved in ``path``.

    ``solver_kwargs`` are the Solver's other arguments (walls, fixes, loads, sinks, options);
    walls named in the checkpoint get their displacement back.
    """
    from constitutive import State

    from .explicit import Solver

    mesh, arrays, meta = load(path)
    state = State(**{nm: arrays["state_" + nm] for nm in meta["state_names"]})
    s = Solver(mesh, model, state=state, velocity=arrays["velocity"],
               cell_mass=arrays["cell_mass"], gravity=meta["gravity"], comm=comm,
               patches=arrays.get("patch"), **solver_kwargs)
    s.t = float(meta["time"])
    s.step = int(meta["step"])
    s.dt = float(meta["dt"])
    s.dt_prev = float(meta["dt_prev"])
    s.dt0 = meta["dt0"]
    s.discharged = float(meta["discharged"])
    s.history = list(meta["history"])
    s.remeshes = int(meta.get("remeshes", 0))
    s.dilute = float(meta.get("dilute", 0.0))
    for w in s.walls:
        if w.name in meta["wall_states"]:
            w.restore(meta["wall_states"][w.name])
    s._theta[:] = arrays["theta"][s.cell_gid]  # the bulk viscosity of the last step
    s._internal_force()  # the force at the restart time (loads, gravity at t)
    return s
