"""Scenario runs under mpirun -n 2: one hopper run with its mesh distributed over the ranks,
and a sweep whose cases are spread over the ranks (one case each)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

pytest.importorskip("dolfinx")
MPI = pytest.importorskip("mpi4py.MPI")

from biomassfe.scenarios import config  # noqa: E402
from biomassfe.scenarios.runner import run  # noqa: E402
from biomassfe.scenarios.sweep import run_sweep  # noqa: E402

DEMOS = Path(__file__).resolve().parents[2] / "demos" / "scenarios"
COARSE = ["hopper.cell_size=0.03", "hopper.fill_height=0.45", "run.settle_time=0.5",
          "run.settle_speed=0.005", "run.discharge_time=0.5", "run.fields_every=0.25",
          "output.render=false", "output.plots=false"]


def _shared_tmp(tmp_path_factory, name):
    comm = MPI.COMM_WORLD
    path = str(tmp_path_factory.mktemp(name)) if comm.rank == 0 else None
    return Path(comm.bcast(path, root=0))


def test_a_hopper_run_with_its_mesh_on_two_ranks(tmp_path_factory):
    comm = MPI.COMM_WORLD
    out = _shared_tmp(tmp_path_factory, "hopper2")
    sc = config.load(DEMOS / "pilot_hopper.toml", COARSE)
    s = run(sc, out / "run", progress=False, quiet=True)
    assert s["ranks"] == comm.size
    assert s["q_m_kg_s"] > 0 and not s["arching"]
    assert abs(s["mass_balance_error"]) < 5e-3  # discharged + left = charged
    if comm.rank == 0:
        assert (out / "run" / "fields" / "index.json").is_file()
        assert json.loads((out / "run" / "summary.json").read_text())["status"] == "ok"


def test_a_sweep_spreads_its_cases_over_the_ranks(tmp_path_factory):
    out = _shared_tmp(tmp_path_factory, "sweep2")
    sw = out / "sweep.toml"
    if MPI.COMM_WORLD.rank == 0:
        sw.write_text(
            f'[sweep]\nscenario = "{DEMOS / "pilot_hopper.toml"}"\nparallel = "cases"\n'
            "[sweep.set]\n" + "".join(f'"{k.split("=")[0]}" = {k.split("=", 1)[1]}\n'
                                      for k in COARSE)
            + '[sweep.grid]\n"hopper.outlet_width" = [0.06, 0.09]\n')
    MPI.COMM_WORLD.barrier()
    rows = run_sweep(sw, out / "out", progress=False)
    if MPI.COMM_WORLD.rank == 0:
        assert [r["status"] for r in rows] == ["ok", "ok"]
        q = [r["q_m_kg_s"] for r in rows]
        assert q[1] > q[0]
