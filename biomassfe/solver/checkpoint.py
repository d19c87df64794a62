"""Checkpoints: the whole solver state in one file, to restart on any number of ranks.

A checkpoint holds, in the global numbering (gathered on rank 0): the current node positions
and half-step velocities, the active cells (connectivity, plugin state, fixed masses), the
facet tags, walls and local refinements of the mesh, the time, step, time steps, discharged
mass, gravity, the displacement of every moving wall and the history rows. It is a numpy
``.npz`` file (no pickles) with the metadata as a JSON string.

:func:`restart` rebuilds a :class:`~biomassfe.solver.explicit.Solver` from it; the model, the
walls, fixes, loads and sinks are passed again (they are code, not data), and the walls get
their recorded displacements back. The same function writes the "last good state" that the
solver leaves behind when a run fails (:class:`~biomassfe.solver.stability.SolverError`).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from meshes import Refinement, TriMesh, Wall

FORMAT = 1


def _gather_cells(solver, snap, theta):
    # the snapshot's own mesh: it may predate a remesh that failed while setting up
    local = {"gid": snap.cell_gid, "cells": snap.dmesh.node_gid[snap.cells],
             "mass": snap.cell_mass, "theta": theta}
    if snap.patch is not None:
        local["patch"] = snap.patch
    for nm in snap.state.names():
        local["state:" + nm] = getattr(snap.state, nm)
    parts = solver.comm.gather(local, root=0) if solver.comm.size > 1 else [local]
    if solver.comm.rank != 0:
        return None
    merged = {k: np.concatenate([p[k] for p in parts]) for k in local}
    order = np.argsort(merged["gid"])
    return {k: v[order] for k, v in merged.items()}


def _write(solver, path, snap, theta, meta) -> None:
    from .remesh import active_trimesh

    dm = snap.dmesh
    xg = dm.gather_nodes(snap.x)
    vg = dm.gather_nodes(snap.v)
    merged = _gather_cells(solver, snap, theta)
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
        # the mesh's local refinements, the remesher's default after a restart too
        "refine": [{"size": r.size, "radius": r.radius, "tags": list(r.tags),
                    "points": [list(q) for q in r.points]} for r in tm.refine],
    })
    arrays["meta"] = np.array(json.dumps(meta))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".part.npz")
    np.savez_compressed(tmp, **arrays)
    tmp.replace(path)
    if solver.comm.size > 1:
        solver.comm.barrier()


def _meta(solver, snap) -> dict:
    return {
        "time": snap.t, "step": snap.step, "dt": snap.dt, "dt_prev": snap.dt_prev,
        "dt0": solver.dt0, "discharged": snap.discharged, "gravity": solver.gravity.tolist(),
        "wall_states": {w.name: st for w, st in zip(solver.walls, snap.walls, strict=True)},
        "history": solver.history, "remeshes": solver.remeshes, "dilute": snap.dilute,
    }


def save_checkpoint(solver, path) -> Path:
    """Write the solver's current state to ``path`` (collective; rank 0 writes)."""
    snap = solver.snapshot()
    _write(solver, path, snap, solver.dilatation_rate, _meta(solver, snap))
    return Path(path)


def save_snapshot(solver, snap, path) -> Path:
    """Write a :class:`~biomassfe.solver.explicit.Snapshot` (the last good state) like a
    checkpoint. Called on every rank when the run fails collectively (every failure goes
    through the dt reduction). The snapshot holds no dilatation rate: the restart's first
    step has no bulk viscosity from the step before."""
    _write(solver, path, snap, np.zeros(len(snap.cell_gid)), _meta(solver, snap))
    return Path(path)


def load(path) -> tuple[TriMesh, dict, dict]:
    """``(mesh, arrays, meta)`` of a checkpoint file."""
    with np.load(path, allow_pickle=False) as data:
        arrays = {k: data[k] for k in data.files}
    meta = json.loads(str(arrays.pop("meta")))
    if meta.get("format") != FORMAT:
        raise ValueError(f"{path}: checkpoint format {meta.get('format')!r}, expected {FORMAT}")
    walls = {k: Wall(tuple(p0), tuple(p1)) for k, (p0, p1) in meta["walls"].items()}
    mesh = TriMesh(points=arrays["points"], cells=arrays["cells"],
                   cell_tags=np.full(len(arrays["cells"]), meta["names"].get("material", 1)),
                   facets=arrays["facets"], facet_tags=arrays["facet_tags"], names=meta["names"],
                   axisymmetric=meta["axisymmetric"], walls=walls, params=meta["params"],
                   h=meta["h"],
                   refine=tuple(Refinement(size=r["size"], radius=r["radius"],
                                           tags=tuple(r["tags"]),
                                           points=tuple(tuple(q) for q in r["points"]))
                                for r in meta.get("refine", [])))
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
    s.restore(time=meta["time"], step=meta["step"], dt=meta["dt"], dt_prev=meta["dt_prev"],
              dt0=meta["dt0"], discharged=meta["discharged"], dilute=meta.get("dilute", 0.0),
              remeshes=meta.get("remeshes", 0), history=meta["history"],
              wall_states=meta["wall_states"], dilatation_rate=arrays["theta"])
    return s
