"""Cost of the explicit solver per cell and step: materials, scaling, breakdown, remeshing, MPI.

Parts (``--part``, default all), each printing figures and ratios:

* ``materials``: wall-clock time per cell-step at about ``--cells`` cells (default 2e4) of a
  plane-strain column settling under gravity (frictional base, side constraints, local damping),
  with a do-nothing material (the solver's own cost: kinematics, patch mean dilatation, forces,
  contact, time step) and with each shipped plugin, and, for comparison, one DOLFINx step done
  the library way (an ``Expression`` for grad(v) at the quadrature points plus
  ``assemble_vector`` of ``sigma : grad(w)`` on the moved mesh).
* ``scaling``: plane-strain hypoplastic flow (pine-as-ground, forward Euler) -- the first
  ``--steps`` steps after the side wall of a geostatic 1 m x 1 m column is removed -- at 2e3,
  2e4 and 1e5 cells, with the breakdown of ``Solver.timings`` (velocity update and contact,
  kinematics, constitutive update, internal forces, time step, the rest) and the cost ratio to
  the smallest size (linear growth: cost per cell-step flat).
* ``collapse``: the column collapse of ``tests/solver/test_column_collapse.py`` (sand-like
  DP-mu(I), a = 1, h = 4 mm, remeshing on distortion at 15 deg, checked every 20 steps) run
  to rest: the share of the run spent in the remesher (quality checks, gmsh, state transfer).
* ``ranks``: the scaling case at ``--cells`` cells under ``mpirun -n 1`` and ``-n 2``
  (the mesh distributed by DOLFINx), speed-up of two ranks over one.

Targets (issue "Geometry and the explicit solver"): at most 0.6 us per cell-step at 2e4 cells
on one core with the constitutive update included; cost linear in the cells; remeshing under
15 % of the column-collapse run; two ranks at least 1.6 times faster than one.

Run: ``.venv/bin/python benchmarks/bench_solver.py [--part scaling] [--cells 2e4] [--steps 200]``.
Timings depend on the load of the machine; run it on quiet cores.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import subprocess
import sys
import time

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402

import constitutive  # noqa: E402
import meshes  # noqa: E402
from biomassfe.solver import Fix, KineticEnergyStop, RigidWall, Solver, Stage  # noqa: E402
from biomassfe.solver.explicit import TIMED_PARTS  # noqa: E402
from biomassfe.solver.remesh import Remesher  # noqa: E402


class NullModel:
    """A plugin that does nothing (measures the solver alone)."""

    name = "null"

    def __init__(self, base):
        self.base = base
        self.params = base.params

    def initial_state(self, *args):
        return self.base.initial_state(*args)

    def bulk_density(self, state):
        return self.base.bulk_density(state)

    def update(self, state, D, W, dt):
        pass

    def wave_speed(self, state):
        return np.full(state.n, 40.0)


def models():
    el = constitutive.get("linear_elastic", "linear-elastic-verification")
    return [
        ("solver only (null model)", NullModel(el)),
        ("linear_elastic", el),
        ("hypoplastic euler", constitutive.get("hypoplastic", "pine-as-ground",
                                               integrator="euler")),
        ("hypoplastic adaptive", constitutive.get("hypoplastic", "pine-as-ground")),
        ("dp_mu_i", constitutive.get("dp_mu_i", "pine-dp-mu-i")),
    ]


def solver_cost(mesh, model, steps: int) -> tuple[float, int]:
    s = Solver(mesh, model, void_ratio=1.0, stress=-1.0e3 * np.eye(3), gravity=(0.0, -9.81),
               fixes=[Fix(tags=("left", "right"), x=0.0, name="sides")],
               walls=[RigidWall(segment=mesh.walls["base"], name="base", friction_deg=15.0)])
    s.run(Stage(name="warm-up", duration=10.0, max_steps=5, damping=0.5))  # numba compilation
    t0 = time.perf_counter()
    s.run(Stage(name="timed", duration=1e3, max_steps=steps, damping=0.5))
    return (time.perf_counter() - t0) / steps / s.n_cells, s.n_cells


def dolfinx_cost(mesh, repeats: int) -> float:
    """Seconds per cell of one expression evaluation of grad(v) plus one force assembly."""
    import ufl
    from mpi4py import MPI

    from biomassfe.fem import compat
    from biomassfe.fem.distributed import DistributedMesh

    dm = DistributedMesh(mesh, MPI.COMM_SELF)
    V = dm.V
    vel = compat.function(V, "v")
    vel.x.array[:] = np.random.default_rng(0).normal(size=vel.x.array.shape)
    Q = compat.quadrature_space(dm.mesh, 1, (2, 2))
    sigma = compat.function(Q, "sigma")
    w = ufl.TestFunction(V)
    dx = compat.quadrature_measure(dm.mesh, 1)
    force = compat.form(ufl.inner(sigma, ufl.grad(w)) * dx)
    points, _ = compat.quadrature_points(dm.mesh, 1)
    grad = compat.expression(ufl.grad(vel), points)
    vec = compat.create_vector(force)
    compat.assemble_vector(force, vec)
    compat.eval_expression(grad, dm.mesh)
    t0 = time.perf_counter()
    for _ in range(repeats):
        dm.mesh.geometry.x[:, 0] += 1e-12  # the mesh moves every step
        g = compat.eval_expression(grad, dm.mesh)
        compat.set_quadrature_values(sigma, g)
        compat.assemble_vector(force, vec)
    return (time.perf_counter() - t0) / repeats / dm.n_cells


def _column(cells: float, comm=None):
    """A 1 m x 1 m column of about ``cells`` triangles, meshed on rank 0 and broadcast."""
    h = math.sqrt(2.3 / cells)  # ~ 2.3 / h^2 triangles in a unit square
    if comm is None or comm.size == 1:
        return meshes.column(1.0, 1.0, h), h
    mesh = meshes.column(1.0, 1.0, h) if comm.rank == 0 else None
    return comm.bcast(mesh, root=0), h


def hypoplastic_flow(mesh, steps: int, comm=None) -> dict:
    """Time ``steps`` steps of the collapse of a geostatic hypoplastic column (see module)."""
    model = constitutive.get("hypoplastic", "pine-as-ground", integrator="euler")
    rho = model.params.particle_density / 2.0  # e = 1

    def geostatic(c):
        sig = np.zeros((len(c), 3, 3))
        sig[:, 1, 1] = -rho * 9.81 * (1.0 - c[:, 1]) - 10.0
        sig[:, 0, 0] = sig[:, 2, 2] = 0.5 * sig[:, 1, 1]
        return sig

    kw = {} if comm is None else {"comm": comm}
    s = Solver(mesh, model, void_ratio=1.0, stress=geostatic, gravity=(0.0, -9.81),
               fixes=[Fix(tags=("left",), x=0.0, name="left")],
               walls=[RigidWall(segment=mesh.walls["base"], name="base", friction_deg=30.0),
                      RigidWall(segment=mesh.walls["right"], name="right")], **kw)
    # numba compilation
    s.run(Stage(name="warm-up", duration=10.0, max_steps=5, release=("right",)))
    before = dict(s.timings)
    if comm is not None:
        comm.Barrier()
    t0 = time.perf_counter()
    s.run(Stage(name="flow", duration=10.0, max_steps=steps))
    wall = time.perf_counter() - t0
    parts = {k: s.timings[k] - before[k] for k in TIMED_PARTS}
    parts["rest"] = wall - sum(parts.values())
    n_cells = s.n_cells
    if comm is not None and comm.size > 1:
        wall = comm.allreduce(wall, op=_mpi_max())
        n_cells = comm.allreduce(n_cells)
    return {"cells": n_cells, "steps": steps, "wall_s": wall, "parts_s": parts,
            "us_per_cell_step": wall / steps / n_cells * 1e6}


def _mpi_max():
    from mpi4py import MPI

    return MPI.MAX


def part_scaling(sizes, steps: int) -> None:
    print(f"\nscaling: plane-strain hypoplastic flow (Euler), {steps} steps, one core")
    names = list(TIMED_PARTS) + ["rest"]
    short = {"velocity update and contact": "contact", "kinematics": "kinem.",
             "constitutive update": "constit.", "internal forces": "forces",
             "time step": "dt", "rest": "rest"}
    print(f"{'cells':>8s} {'us/cell-step':>13s} {'ratio':>6s}  " +
          " ".join(f"{short[n]:>8s}" for n in names) + "   (share of the step)")
    base = None
    for n in sizes:
        mesh, _ = _column(n)
        r = hypoplastic_flow(mesh, steps)
        cost = r["us_per_cell_step"]
        base = base or cost
        shares = " ".join(f"{r['parts_s'][k] / r['wall_s']:8.1%}" for k in names)
        flag = "  (> 0.6 target)" if 1e4 <= r["cells"] <= 4e4 and cost > 0.6 else ""
        print(f"{r['cells']:8d} {cost:13.3f} {cost / base:6.2f}  {shares}{flag}")


def part_collapse() -> None:
    sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "tests",
                                    "solver"))
    from test_column_collapse import column_solver, sand

    s = column_solver(1.0, 0.004, model=sand(), rough_base=True)
    remesher = Remesher(min_angle_deg=15.0, check_every=20)  # as the runout test
    t0 = time.perf_counter()
    s.run(Stage(name="collapse", duration=1.0, release=("right",),
                stop=KineticEnergyStop(1e-3, min_time=0.3)), hooks=[remesher])
    wall = time.perf_counter() - t0
    share = remesher.seconds / wall
    flag = "" if share < 0.15 else "  (> 15 % target)"
    print(f"\ncollapse: a = 1, h = 4 mm, {s.n_cells} cells, {s.step} steps to rest at t = "
          f"{s.t:.3f} s: {wall:.1f} s, {remesher.count} remeshes taking {remesher.seconds:.1f} s "
          f"= {share:.1%} of the run{flag}")


def _worker(cells: float, steps: int) -> None:
    from mpi4py import MPI

    comm = MPI.COMM_WORLD
    mesh, _ = _column(cells, comm)
    r = hypoplastic_flow(mesh, steps, comm)
    if comm.rank == 0:
        print("RESULT " + json.dumps(r), flush=True)


def part_ranks(cells: float, steps: int) -> None:
    mpirun = shutil.which("mpirun")
    if mpirun is None:
        print("\nranks: no mpirun on PATH, skipped")
        return
    env = dict(os.environ, OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1",
               OMPI_MCA_rmaps_base_oversubscribe="1")
    walls = {}
    print(f"\nranks: the scaling case at {cells:.0f} cells, {steps} steps")
    for n in (1, 2):
        out = subprocess.run([mpirun, "-n", str(n), sys.executable, os.path.abspath(__file__),
                              "--worker", "--cells", str(cells), "--steps", str(steps)],
                             env=env, capture_output=True, text=True, check=False)
        line = [x for x in out.stdout.splitlines() if x.startswith("RESULT ")]
        if out.returncode or not line:
            print(f"  mpirun -n {n} failed:\n{out.stdout[-2000:]}{out.stderr[-2000:]}")
            return
        r = json.loads(line[0][7:])
        walls[n] = r["wall_s"]
        print(f"  {n} rank(s): {r['wall_s']:.2f} s, {r['us_per_cell_step']:.3f} us per cell-step "
              f"(wall time x ranks / cells / steps: {r['us_per_cell_step'] * n:.3f})")
    speedup = walls[1] / walls[2]
    flag = "" if speedup >= 1.6 else "  (< 1.6 target)"
    print(f"  speed-up of 2 ranks over 1: {speedup:.2f}{flag}")


def part_materials(cells: float, steps: int) -> None:
    mesh, h = _column(cells)
    print(f"materials: column 1 m x 1 m, h = {h:.4g} m: {mesh.n_cells} cells, "
          f"{mesh.n_points} nodes, {steps} steps, one core")
    print(f"{'material':28s} {'us / cell-step':>15s}")
    for name, model in models():
        cost, _ = solver_cost(mesh, model, steps)
        flag = "" if cost <= 0.6e-6 or name.startswith("solver") else "  (> 0.6 target)"
        print(f"{name:28s} {cost * 1e6:15.3f}{flag}")
    try:
        d = dolfinx_cost(mesh, max(5, steps // 20))
        print(f"{'DOLFINx grad(v) + assembly':28s} {d * 1e6:15.3f}   (kinematics + forces only)")
    except Exception as exc:  # the comparison is informative only
        print(f"DOLFINx comparison skipped: {exc}")


PARTS = ("materials", "scaling", "collapse", "ranks")


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--part", choices=PARTS + ("all",), default="all")
    ap.add_argument("--cells", type=float, default=2e4)
    ap.add_argument("--sizes", default="2e3,2e4,1e5", help="cell counts of the scaling part")
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.worker:
        _worker(args.cells, args.steps)
        return
    parts = PARTS if args.part == "all" else (args.part,)
    if "materials" in parts:
        part_materials(args.cells, args.steps)
    if "scaling" in parts:
        part_scaling([float(x) for x in args.sizes.split(",")], args.steps)
    if "collapse" in parts:
        part_collapse()
    if "ranks" in parts:
        part_ranks(args.cells, args.steps)


if __name__ == "__main__":
    main()
