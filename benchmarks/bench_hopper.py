"""Cost of the hopper product: the pilot hopper on one core and two ranks, and the W_cr search.

Parts (``--part``, default all), each printing figures and ratios:

* ``pilot``: ``demos/scenarios/pilot_hopper.toml`` as shipped (15 mm cells, the chapter 3
  resolution; settling, then up to 10 s of discharge, which ends when the hopper has run
  empty), without pictures and XDMF fields, on one core: wall time, simulated time, steps,
  cells, the cost per cell-step and its breakdown (the solver's timed parts, remeshing, the
  rest: sampling, stop rules, hooks), beside ``benchmarks/bench_solver.py``'s 0.42 us per
  cell-step at 2e4 cells.
* ``ranks``: the same run under ``mpirun -n 2`` (the mesh distributed by DOLFINx), speed-up.
* ``wcr``: ``biomassfe wcr demos/scenarios/arching_hopper.toml --tol 0.0005`` under
  ``mpirun -n 2`` (each round tries two widths at once), wall time and runs.
* ``air``: the pilot hopper with the air in the pores (``material.pore_air = true``,
  :mod:`biomassfe.solver.pore_air`) on one core, its cost and breakdown beside the dry run's
  (the ``pilot`` part, run first if it was not asked for).

Targets (the hopper issue): the pilot hopper under 90 s on one core; W_cr to +-0.5 mm in under
10 minutes on 2 ranks.

Run: ``.venv/bin/python benchmarks/bench_hopper.py [--part pilot,ranks,wcr]``. Timings depend
on the machine and its load; run it on quiet cores.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PILOT = ROOT / "demos" / "scenarios" / "pilot_hopper.toml"
ARCH = ROOT / "demos" / "scenarios" / "arching_hopper.toml"
PY = str(Path(sys.executable))
SOLVER_BENCH_US = 0.42  # bench_solver.py, hypoplastic flow at 2e4 cells (README)
QUIET = ["--set", "output.render=false", "--set", "run.fields_every=0",
         "--set", "output.plots=false", "--no-progress"]
MPI_ENV = {"OMPI_ALLOW_RUN_AS_ROOT": "1", "OMPI_ALLOW_RUN_AS_ROOT_CONFIRM": "1",
           "OMPI_MCA_rmaps_base_oversubscribe": "1",
           "PRTE_MCA_rmaps_default_mapping_policy": ":oversubscribe"}


def _env():
    env = dict(os.environ)
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "NUMBA_NUM_THREADS"):
        env.setdefault(var, "1")
    env.update(MPI_ENV)
    return env


def _run(cmd: list[str]) -> float:
    t0 = time.perf_counter()
    r = subprocess.run(cmd, env=_env(), capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if r.returncode != 0:
        print(r.stdout[-2000:], r.stderr[-4000:], sep="\n")
        raise SystemExit(f"failed: {' '.join(cmd)}")
    return wall


def run_scenario(path: Path, out: Path, ranks: int = 1, sets=()) -> dict:
    """``biomassfe run`` of one scenario without pictures, on ``ranks`` ranks; its summary
    with ``process_wall_s`` (start-up included)."""
    shutil.rmtree(out, ignore_errors=True)
    cmd = [PY, "-m", "biomassfe.cli", "run", str(path), "--out", str(out), *QUIET]
    for s in sets:
        cmd += ["--set", s]
    if ranks > 1:
        cmd = ["mpirun", "-n", str(ranks), *cmd]
    wall = _run(cmd)
    s = json.loads((out / "summary.json").read_text())
    s["process_wall_s"] = wall
    return s


def pilot(tmp: Path, ranks: int) -> dict:
    return run_scenario(PILOT, tmp / f"pilot_n{ranks}", ranks)


def report_cost(s: dict, label: str, simulated_s: float, phase: str = "discharge") -> None:
    """Wall time, steps, cells and the cost per cell-step of one scenario run with its
    breakdown, beside bench_solver's figure."""
    steps, cells = s["steps"], s["cells"]
    cell_steps = s["wall_s"] / s["cost_per_cell_step_s"]
    print(f"{label}: {s['wall_s']:.1f} s in the run ({s['process_wall_s']:.1f} s with start-up), "
          f"{simulated_s:.2f} s of {phase} until '{s['stop_reason']}', {steps} "
          f"steps, {cells} cells at the start, {cell_steps / steps:.0f} on average")
    us = 1e6 * s["cost_per_cell_step_s"]
    print(f"  cost per cell-step {us:.2f} us ({us / SOLVER_BENCH_US:.2f} x bench_solver's "
          f"{SOLVER_BENCH_US} us at 2e4 cells)")
    parts = dict(s["timings_s"])
    parts["remeshing (checks, gmsh, transfer)"] = s["remesh_s"]
    parts["rest (sampling, stop rules, hooks, output)"] = s["wall_s"] - sum(parts.values())
    for k, v in parts.items():
        print(f"    {k:45s} {v:7.2f} s  {100 * v / s['wall_s']:5.1f} %  "
              f"{1e6 * v / cell_steps:6.3f} us/cell-step")
    print(f"  {s['remeshes']} remeshes, {1e3 * s['remesh_s'] / max(s['remeshes'], 1):.0f} ms "
          "each")


def report_pilot(s: dict, label: str) -> None:
    report_cost(s, label, s["discharge_time_s"])
    print(f"  q_m = {s['q_m_kg_s']:.3f} kg/s")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--part", default="pilot,ranks,wcr,air")
    args = ap.parse_args(argv)
    parts = set(args.part.split(","))
    with tempfile.TemporaryDirectory(prefix="bench_hopper_") as d:
        tmp = Path(d)
        serial = None
        if parts & {"pilot", "ranks", "air"}:
            serial = pilot(tmp, 1)
            report_pilot(serial, "pilot hopper, 1 core")
            ok = serial["wall_s"] < 90.0
            print(f"  target: under 90 s on one core: {'met' if ok else 'NOT met'}")
        if "ranks" in parts:
            two = pilot(tmp, 2)
            report_pilot(two, "pilot hopper, 2 ranks")
            print(f"  speed-up of 2 ranks over 1: {serial['wall_s'] / two['wall_s']:.2f}")
        if "air" in parts:
            air = run_scenario(PILOT, tmp / "pilot_air", 1, sets=["material.pore_air=true"])
            report_pilot(air, "pilot hopper with pore air, 1 core")
            per = air["cost_per_cell_step_s"] / serial["cost_per_cell_step_s"]
            print(f"  against the dry run: {air['wall_s'] / serial['wall_s']:.2f} x the wall "
                  f"time, {per:.2f} x the cost per cell-step, q_m "
                  f"{air['q_m_kg_s'] / serial['q_m_kg_s']:.3f} x")
        if "wcr" in parts:
            out = tmp / "wcr"
            wall = _run(["mpirun", "-n", "2", PY, "-m", "biomassfe.cli", "wcr", str(ARCH),
                         "--out", str(out), "--tol", "0.0005"])
            s = json.loads((out / "summary.json").read_text())
            print(f"W_cr search, 2 ranks: W_cr = {1e3 * s['w_cr_m']:.2f} +- "
                  f"{1e3 * s['w_cr_tolerance_m']:.2f} mm (dichotomy), extrapolated "
                  f"{1e3 * (s['w_cr_extrapolated_m'] or float('nan')):.2f} mm; "
                  f"{len(s['runs'])} runs in {wall:.0f} s "
                  f"({'met' if wall < 600 else 'NOT met'}: under 10 minutes)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
