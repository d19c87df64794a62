"""Output of a run: XDMF fields for ParaView, probes and time series as CSV.

* :class:`FieldWriter` (a hook for :meth:`Solver.run`) writes, every ``every`` seconds of
  simulated time, one XDMF/HDF5 pair ``fields_NNNNN.xdmf`` on the current (moved or remeshed)
  mesh -- ParaView opens the numbered files as one time series -- with the nodal velocity and
  the cell fields: bulk density (kg/m^3, of the cell's anti-locking patch), void ratio,
  pressure ``p = -tr(sigma)/3`` (Pa, compression positive, the equilibrated patch pressure),
  von Mises deviatoric stress ``q`` (Pa), the stress ratio over its critical value ``M/M_c``
  (``M = q/p``; ``M_c`` from the plugin's critical friction, :func:`critical_stress_ratio`),
  with pore air (:mod:`biomassfe.solver.pore_air`) the air's gauge pressure
  ``air_pressure`` (Pa), and an ``active`` flag (0 for cells removed by an outlet).
  ``index.json`` lists file names and times.
* :class:`ProbeWriter` samples named probes (callables of the solver) every ``every_steps``
  into a CSV file, rank 0 writing.
* :func:`write_history` writes ``solver.history`` (time, step, dt, kinetic energy, discharged
  mass, reactions) as CSV.

Writing goes through DOLFINx (:func:`biomassfe.fem.compat.xdmf_file`), in parallel.
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from biomassfe.fem import compat


def critical_stress_ratio(model) -> float | None:
    """``M_c = q/p`` at critical state in triaxial compression, or None if the plugin has no
    friction: ``6 sin(phi) / (3 - sin(phi))`` from ``phi_c`` (hypoplastic) or ``phi``
    (Mohr-Coulomb); ``sqrt(3) mu_s`` for DP-mu(I) with the ``tau`` shear measure (``mu_s`` with
    ``q``)."""
    prm = getattr(model, "params", None)
    for name in ("phi_c", "phi"):
        phi = getattr(prm, name, None)
        if phi is not None:
            s = math.sin(math.radians(float(phi)))
            return 6.0 * s / (3.0 - s)
    mu_s = getattr(prm, "mu_s", None)
    if mu_s is not None:
        return float(mu_s) * (math.sqrt(3.0) if getattr(prm, "shear_measure", "tau") == "tau"
                              else 1.0)
    return None


def cell_fields(solver) -> dict[str, np.ndarray]:
    """The written cell fields of the active cells (see the module docstring)."""
    sig = solver.equilibrium_stress()
    p = -np.trace(sig, axis1=1, axis2=2) / 3.0
    dev = sig + p[:, None, None] * np.eye(3)
    q = np.sqrt(1.5 * np.einsum("nij,nij->n", dev, dev))
    # the density of the anti-locking patch: the cells of a pair trade volume freely (the
    # patch keeps the volume), so a single cell's mass over volume shows that as a checkerboard
    out = {"density": solver.patch_mean(solver.density()),
           "void_ratio": np.asarray(solver.state.void_ratio),
           "pressure": p, "deviatoric_stress": q}
    if getattr(solver, "pore_air", None) is not None:
        # the pore air's gauge pressure (Pa, the cell mean of the nodal field; negative:
        # suction, air drawn in), beside the skeleton's effective pressure above
        out["air_pressure"] = solver.p_air[solver.cells].mean(axis=1)
    mc = critical_stress_ratio(solver.model)
    if mc is not None:
        with np.errstate(divide="ignore", invalid="ignore"):
            out["stress_ratio"] = np.where(p > 0, q / np.where(p > 0, p, 1.0) / mc, 0.0)
    return out


@dataclass
class FieldWriter:
    """Hook: write fields every ``every`` seconds (and at the first call).

    Attributes:
        folder: output folder (created).
        every: s of simulated time between writes.
        written: ``(file name, time)`` of every write.
    """

    folder: str | Path
    every: float
    written: list = field(default_factory=list)
    _next: float = 0.0

    def __call__(self, solver) -> None:
        if solver.t + 1e-12 >= self._next:
            self.write(solver)
            self._next = solver.t + self.every

    def write(self, solver) -> Path:
        folder = Path(self.folder)
        if solver.comm.rank == 0:
            folder.mkdir(parents=True, exist_ok=True)
        if solver.comm.size > 1:
            solver.comm.barrier()
        dm = solver.dmesh
        dm.sync_geometry()
        mesh = dm.mesh
        V = dm.V
        u = compat.function(V, "velocity")
        vals = compat.function_values(u)
        vals[:] = 0.0
        vals[: 2 * dm.n_nodes] = solver.v.ravel()
        Q = compat.function_space(mesh, "DG", 0)
        dofs = compat.cell_dofs(Q)[:, 0]
        funcs = [u]
        active = np.zeros(compat.num_cells(mesh, ghosts=True))
        active[solver.dolfinx_cell] = 1.0
        fields = {"active": active}
        for name, values in cell_fields(solver).items():
            full = np.zeros(len(active))
            full[solver.dolfinx_cell] = values
            fields[name] = full
        for name, values in fields.items():
            f = compat.function(Q, name)
            arr = compat.function_values(f)
            n = min(len(dofs), len(values))
            arr[dofs[:n]] = values[:n]
            f.x.scatter_forward()
            funcs.append(f)
        name = f"fields_{len(self.written):05d}.xdmf"
        with compat.xdmf_file(solver.comm, folder / name, "w") as xdmf:
            xdmf.write_mesh(mesh)
            for f in funcs:
                xdmf.write_function(f, solver.t)
        self.written.append((name, solver.t))
        if solver.comm.rank == 0:
            (folder / "index.json").write_text(json.dumps(
                [{"file": n, "time_s": t} for n, t in self.written], indent=1))
        return folder / name


@dataclass
class ProbeWriter:
    """Hook: sample ``probes`` (name -> callable of the solver returning a number, evaluated
    on every rank, e.g. a reduction) every ``every_steps`` steps into ``path`` (CSV)."""

    path: str | Path
    probes: dict[str, Callable]
    every_steps: int = 10
    rows: list = field(default_factory=list)

    def __call__(self, solver) -> None:
        if solver.step % self.every_steps:
            return
        row = {"time_s": solver.t, "step": solver.step}
        row.update({k: float(fn(solver)) for k, fn in self.probes.items()})
        self.rows.append(row)
        if solver.comm.rank == 0:
            _write_csv(self.path, self.rows)


def write_history(solver, path) -> Path | None:
    """``solver.history`` as CSV (rank 0 writes; returns the path there, None elsewhere)."""
    if solver.comm.rank != 0:
        return None
    _write_csv(path, solver.history)
    return Path(path)


def _write_csv(path, rows) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    keys: list[str] = []
    for r in rows:
        keys += [k for k in r if k not in keys]
    with path.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=keys)
        w.writeheader()
        w.writerows(rows)


def point_probe(point, field: str = "velocity") -> Callable:
    """A probe of the node nearest to ``point`` (at the time of each sample): ``field`` is
    ``"velocity"`` (speed, m/s), ``"vx"``, ``"vy"``, ``"x"`` or ``"y"``."""
    point = np.asarray(point, dtype=float)

    def probe(solver):
        act = np.flatnonzero(solver.active & solver.owned)
        if act.size:
            d = np.linalg.norm(solver.x[act] - point, axis=1)
            i = act[np.argmin(d)]
            dist = float(d.min())
            value = {"velocity": float(np.linalg.norm(solver.v[i])), "vx": solver.v[i, 0],
                     "vy": solver.v[i, 1], "x": solver.x[i, 0], "y": solver.x[i, 1]}[field]
        else:
            dist, value = np.inf, 0.0
        if solver.comm.size == 1:
            return value
        pairs = solver.comm.allgather((dist, float(value)))
        return min(pairs)[1]

    return probe
