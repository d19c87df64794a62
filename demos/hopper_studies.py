"""The hopper studies of the thesis (chapters 2.5, 3, 4, 6), run with this project's solver.

Runs every sweep and critical-width search behind ``docs/hopper.md`` into ``--out`` (finished
cases are skipped, so the script continues where it stopped), then draws the comparison
figures and writes ``numbers.json`` with every figure quoted in the write-up::

    mpirun -n 2 .venv/bin/python demos/hopper_studies.py --out runs/studies      # everything
    .venv/bin/python demos/hopper_studies.py --out runs/studies --only outlet_width,mesh
    .venv/bin/python demos/hopper_studies.py --out runs/studies --report-only --docs docs/img

On two cores the whole set takes about four and a half hours (the sum of the runs' wall
times, 2026-12-25): the W_cr searches 3.7 hours of it, the seven new points of the chart
with c_t = 25 Pa one hour.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
SC = HERE / "scenarios"

#: name -> ("sweep", sweep file) or ("wcr", scenario file, overrides)
STUDIES = {
    "outlet_width": ("sweep", "sweep_outlet_width.toml"),
    "mesh": ("sweep", "sweep_mesh.toml"),
    "mesh_whole": ("sweep", "sweep_mesh_whole.toml"),
    "mohr_coulomb": ("sweep", "sweep_mohr_coulomb.toml"),
    "wall_friction": ("sweep", "sweep_wall_friction.toml"),
    "numerics": ("sweep", "sweep_numerics.toml"),
    "wcr_24.4": ("wcr", "arching_hopper.toml", []),
    "silo": ("run", "flat_silo.toml", []),
    "silo_h20": ("run", "flat_silo.toml", ["hopper.cell_size=0.02"]),
    "silo_h10": ("run", "flat_silo.toml", ["hopper.cell_size=0.01"]),
    # the residual heap with a tensile strength (docs/hopper.md, section 4b)
    "silo_ct25": ("run", "flat_silo.toml", ["material.tensile_strength=25.0"]),
    # the strength that stands the inclined plane's deposit at 44 deg (docs/inclined_plane.md)
    "silo_ct4": ("run", "flat_silo.toml", ["material.tensile_strength=4.0"]),
    "silo_ct4_h20": ("run", "flat_silo.toml", ["material.tensile_strength=4.0",
                                               "hopper.cell_size=0.02"]),
    "silo_ct4_h10": ("run", "flat_silo.toml", ["material.tensile_strength=4.0",
                                               "hopper.cell_size=0.01"]),
    "packing": ("sweep", "sweep_packing.toml"),
    "fill_mass": ("sweep", "sweep_fill_mass.toml"),
    "fill_mass_widths": ("sweep", "sweep_fill_mass_widths.toml"),
    "fill_mass_tensile21": ("sweep", "sweep_fill_mass_tensile21.toml"),
    "throughput": ("sweep", "sweep_throughput.toml"),
    "friction_angle": ("sweep", "sweep_friction_angle.toml"),
    "moisture": ("sweep", "sweep_moisture.toml"),
    "moisture_ensemble": ("sweep", "sweep_moisture_ensemble.toml"),
    "particle_density": ("sweep", "sweep_particle_density.toml"),
    "mfi_chart": ("sweep", "sweep_mfi_chart.toml"),
    "wcr_30": ("wcr", "arching_hopper.toml", ["hopper.half_angle_deg=30.0"]),
    "wcr_36": ("wcr", "arching_hopper.toml", ["hopper.half_angle_deg=36.0"]),
    "wcr_24.4_h20": ("wcr", "arching_hopper.toml", ["hopper.cell_size=0.02"]),
    "wcr_24.4_h10": ("wcr", "arching_hopper.toml", ["hopper.cell_size=0.01"]),
    # the outlet's cells halved (7.5 mm), the rest of the mesh the thesis's
    "wcr_24.4_out7.5": ("wcr", "arching_hopper.toml", ["hopper.outlet_refinement=0.5"]),
    # a tensile strength c_t (material.tensile_strength): the length c_t / (rho_0 g) an arch
    # needs, which a cohesionless bulk lacks; on 7.5, 5 and 2.5 mm outlet cells (searches to
    # +-0.5 mm from the bracket given last, m, and the extrapolation's widths where given)
    **{f"wcr_24.4_ct{c:g}_out7.5": ("wcr", "arching_hopper.toml",
                                     [f"material.tensile_strength={c!r}",
                                      "hopper.outlet_refinement=0.5"], 5e-4, lo, hi)
       for c, lo, hi in ((15.0, 0.012, 0.03), (17.0, 0.016, 0.026), (20.0, 0.014, 0.03))},
    "wcr_24.4_ct15_out5": ("wcr", "arching_hopper.toml", ["material.tensile_strength=15.0",
                                                          "hopper.outlet_refinement=0.3333"],
                           5e-4, 0.012, 0.03),
    # c_t = 25 Pa on 5 mm outlet cells (where c_t = 15 Pa's W_cr is within 9 % of its value
    # on 2.5 mm cells), at the three half angles of Fig. 3.6b
    **{f"wcr_{mu:g}_ct25_out5": ("wcr", "arching_hopper.toml",
                                 ["material.tensile_strength=25.0",
                                  "hopper.outlet_refinement=0.3333",
                                  f"hopper.half_angle_deg={mu!r}"], 5e-4, 0.014, 0.03)
       for mu in (24.4, 30.0, 36.0)},
    "wcr_24.4_ct21_out5": ("wcr", "arching_hopper.toml", ["material.tensile_strength=21.0",
                                                          "hopper.outlet_refinement=0.3333"],
                           5e-4, 0.014, 0.03, [0.03, 0.04, 0.05]),
    # the strength fitted to the thesis's W_cr at 24.4 deg, at the other two half angles of
    # Fig. 3.6b: what it predicts there
    **{f"wcr_{mu:g}_ct21_out5": ("wcr", "arching_hopper.toml",
                                 ["material.tensile_strength=21.0",
                                  "hopper.outlet_refinement=0.3333",
                                  f"hopper.half_angle_deg={mu!r}"], 5e-4, 0.014, 0.03)
       for mu in (30.0, 36.0)},
    # 19 and 21 Pa between 15 and 25 Pa: W_cr against c_t on 5 mm cells, whose line gives the
    # strength of the thesis's 20.5 mm (a fit to that result; not a value for the shipped set)
    "wcr_24.4_ct19_out5": ("wcr", "arching_hopper.toml", ["material.tensile_strength=19.0",
                                                          "hopper.outlet_refinement=0.3333"],
                           5e-4, 0.014, 0.03),
    "wcr_24.4_ct15_out2.5": ("wcr", "arching_hopper.toml", ["material.tensile_strength=15.0",
                                                            "hopper.outlet_refinement=0.16667"],
                             5e-4, 0.006, 0.014, [0.018, 0.024]),
    "tensile_strength": ("sweep", "sweep_tensile_strength.toml"),
    "outlet_width_tensile": ("sweep", "sweep_outlet_width_tensile.toml"),
    "mesh_tensile": ("sweep", "sweep_mesh_tensile.toml"),
    "outlet_width_tensile_air": ("sweep", "sweep_outlet_width_tensile_air.toml"),
    # the strength of the thesis's W_cr (21 Pa, fitted in section 4b) on the rate, dry and
    # with the pore air
    "outlet_width_tensile21": ("sweep", "sweep_outlet_width_tensile21.toml"),
    "outlet_width_tensile21_air": ("sweep", "sweep_outlet_width_tensile21_air.toml"),
    # the air in the pores (biomassfe.solver.pore_air), left out of the thesis's models
    "outlet_width_air": ("sweep", "sweep_outlet_width_air.toml"),
    "mesh_air": ("sweep", "sweep_mesh_air.toml"),
    "wcr_24.4_air": ("wcr", "arching_hopper.toml", ["material.pore_air=true"]),
}
#: the W_cr design chart (thesis Fig. 4.5b): a search per (mu, phi_w); at phi_w = 8.5 deg
#: the report takes wcr_24.4 and wcr_36 instead of repeating them
WCR_CHART = [(mu, pw) for mu in (24.4, 36.0, 45.0) for pw in (8.5, 20.0, 30.0)
             if not (pw == 8.5 and mu in (24.4, 36.0))]
for _mu, _pw in WCR_CHART:
    # the chart's searches to +-1 mm (the thesis's Fig. 4.5b is a contour map)
    STUDIES[f"wcr_chart_mu{_mu:g}_phiw{_pw:g}"] = (
        "wcr", "arching_hopper.toml", [f"hopper.half_angle_deg={_mu!r}",
                                       f"hopper.wall_friction_deg={_pw!r}"], 1e-3)
#: the same chart with a tensile strength, c_t = 25 Pa on 5 mm outlet cells, where W_cr has a
#: length (docs/hopper.md, section 4b); at phi_w = 8.5 deg the report takes wcr_*_ct25_out5
WCR_CHART_CT = [(mu, pw) for mu in (24.4, 36.0, 45.0) for pw in (8.5, 20.0, 30.0)
                if not (pw == 8.5 and mu in (24.4, 36.0))]
for _mu, _pw in WCR_CHART_CT:
    STUDIES[f"wcr_chart_ct25_mu{_mu:g}_phiw{_pw:g}"] = (
        "wcr", "arching_hopper.toml", ["material.tensile_strength=25.0",
                                       "hopper.outlet_refinement=0.3333",
                                       f"hopper.half_angle_deg={_mu!r}",
                                       f"hopper.wall_friction_deg={_pw!r}"], 1e-3, 0.014, 0.04)


def run_studies(out: Path, names: list[str], comm) -> None:
    # DOLFINx's first import initialises PETSc, a collective call on every rank: done here, on
    # all ranks, not inside a case that runs on rank 0 alone (the others would wait at the
    # barrier below while rank 0 waits for them in PETSc)
    import biomassfe.fem.compat  # noqa: F401
    from biomassfe.scenarios import config
    from biomassfe.scenarios.runner import RunFailed, run
    from biomassfe.scenarios.sweep import run_sweep
    from biomassfe.scenarios.wcr import critical_width

    for name in names:
        kind, file, *rest = STUDIES[name]
        folder = out / name
        if comm.rank == 0:
            print(f"== {name}", file=sys.stderr, flush=True)
        if kind == "sweep":
            run_sweep(SC / file, folder, progress=False, comm=comm)
        elif kind == "wcr":
            if (folder / "summary.json").is_file():
                continue
            try:
                critical_width(SC / file, folder, overrides=rest[0], comm=comm,
                               tol=rest[1] if len(rest) > 1 else 5e-4,
                               low=rest[2] if len(rest) > 2 else None,
                               high=rest[3] if len(rest) > 3 else None,
                               widths=rest[4] if len(rest) > 4 else None)
            except RuntimeError as exc:
                if comm.rank == 0:
                    (folder / "failed.txt").write_text(str(exc) + "\n")
                    print(f"   {name}: {exc}", file=sys.stderr, flush=True)
        else:
            if comm.rank == 0 and not (folder / "summary.json").is_file():
                sc = config.load(SC / file, rest[0] + ["output.render=true"])
                from mpi4py import MPI

                try:
                    run(sc, folder, overwrite=True, progress=False, comm=MPI.COMM_SELF,
                        quiet=True)
                except RunFailed as exc:
                    print(f"   {name}: {exc}", file=sys.stderr, flush=True)
            comm.barrier()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("runs/studies"))
    ap.add_argument("--only", default="", help="comma-separated study names")
    ap.add_argument("--report-only", action="store_true", help="no runs, only the report")
    ap.add_argument("--docs", type=Path, default=None, help="also copy the figures here")
    args = ap.parse_args(argv)
    from mpi4py import MPI

    comm = MPI.COMM_WORLD
    names = [n for n in args.only.split(",") if n] or list(STUDIES)
    unknown = set(names) - set(STUDIES)
    if unknown:
        print(f"unknown studies {sorted(unknown)}; known: {', '.join(STUDIES)}")
        return 2
    if not args.report_only:
        run_studies(args.out, names, comm)
    if comm.rank == 0:
        from hopper_report import report  # noqa: E402  (this folder)

        report(args.out, args.docs)
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(HERE))
    sys.exit(main())
