"""Cost of the chapter 5 inclined plane and the sec. 2.4 intruder test, beside the solver's.

Parts (``--part``, default all), each printing figures and ratios:

* ``ramp``: ``demos/scenarios/inclined_plane.toml`` as shipped (theta = 34 deg, h0 = 0.31 m,
  2 cm cells, the thesis's resolution of sec. 5.2.2; settling, then the flow until it stops or
  ``run.discharge_time``), without pictures and XDMF fields, on one core: wall time, simulated
  time, steps, cells, the cost per cell-step and its breakdown, beside
  ``benchmarks/bench_solver.py``'s 0.42 us per cell-step at 2e4 cells.
* ``ranks``: the same run under ``mpirun -n 2``, and the speed-up.
* ``intruder``: ``demos/scenarios/intruder.toml`` as shipped (5 mm cells, 40 mm of travel), one
  core.

``--set KEY=VALUE`` (repeatable) changes every run (e.g. ``--set run.discharge_time=2`` for a
shorter measurement; the cost per cell-step does not depend on it).

Run: ``.venv/bin/python benchmarks/bench_ramp.py [--part ramp,ranks,intruder]``. Timings
depend on the machine and its load; run it on quiet cores.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

from bench_hopper import ROOT, report_cost, run_scenario

RAMP = ROOT / "demos" / "scenarios" / "inclined_plane.toml"
INTRUDER = ROOT / "demos" / "scenarios" / "intruder.toml"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--part", default="ramp,ranks,intruder")
    ap.add_argument("--set", action="append", default=[], dest="sets", metavar="KEY=VALUE")
    args = ap.parse_args(argv)
    parts = set(args.part.split(","))
    with tempfile.TemporaryDirectory(prefix="bench_ramp_") as d:
        tmp = Path(d)
        serial = None
        if parts & {"ramp", "ranks"}:
            serial = run_scenario(RAMP, tmp / "ramp_n1", 1, args.sets)
            report_cost(serial, "inclined plane, 1 core", serial["flow_time_s"], "flow")
            print(f"  h_stop {serial['h_stop_m']}, h_std {serial['h_std_m']}, v_top "
                  f"{serial['v_top_m_s']}, flow kind {serial['flow_kind']}")
        if "ranks" in parts:
            two = run_scenario(RAMP, tmp / "ramp_n2", 2, args.sets)
            report_cost(two, "inclined plane, 2 ranks", two["flow_time_s"], "flow")
            print(f"  speed-up of 2 ranks over 1: {serial['wall_s'] / two['wall_s']:.2f}")
        if "intruder" in parts:
            s = run_scenario(INTRUDER, tmp / "intruder", 1, args.sets)
            travel_s = s["force_curve"][-1][0] / s["intruder_speed_m_s"]
            report_cost(s, "intruder shear test, 1 core", travel_s, "intrusion")
            print(f"  peak force {s['peak_force_N']:.1f} N at {1e3 * s['peak_at_m']:.1f} mm, "
                  f"residual {s['residual_force_N']:.1f} N, weight above the intruder "
                  f"{s['weight_above_intruder_N']:.1f} N")
    return 0


if __name__ == "__main__":
    sys.exit(main())
