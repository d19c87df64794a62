"""The pilot hopper of thesis chapter 2 discharged, beside the thesis's throughput Eq. 4.5.

``make demo`` runs this: as-ground loblolly pine, a 30 deg wedge hopper with a 0.6 m bin,
W = 60 mm, carbon-steel walls (phi_w = 8.5 deg), filled to 0.68 m, 0.4 m deep
(``demos/scenarios/pilot_hopper.toml``), until it has run empty. It prints q_m beside
Eq. 4.5 and the thesis's measurement and writes the run folder (summary.json, history.csv,
plots/, pictures/ with the velocity and density fields and an animation, fields/ for
ParaView)::

    .venv/bin/python demos/hopper_discharge.py [--out runs/pilot_hopper] [--set KEY=VALUE ...]

About a minute on one core.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

SCENARIO = Path(__file__).resolve().parent / "scenarios" / "pilot_hopper.toml"


def discharge(out: str | Path, overrides=(), progress: bool = True) -> dict:
    """Run the pilot hopper into ``out`` (replacing an earlier demo run there)."""
    from biomassfe.scenarios import config
    from biomassfe.scenarios.runner import run

    sc = config.load(SCENARIO, list(overrides))
    return run(sc, out, overwrite=True, progress=progress)


def table(s: dict) -> str:
    """q_m beside Eq. 4.5 and the measured rate (sec. 2.5.2: about 3 kg/s at W = 60 mm)."""
    q, ref = s["q_m_kg_s"], s["eq_4_5_kg_s"]
    t0, t1 = s["q_m_window_s"]
    rows = [("this run (G-B, as-ground pine)", q),
            ("thesis Eq. 4.5 (fit to experiments and its simulations)", ref),
            ("thesis measurement, sec. 2.5.2 (about)", 3.0)]
    lines = ["", "| | q_m [kg/s] | against Eq. 4.5 |", "|---|---|---|"]
    for name, v in rows:
        lines.append(f"| {name} | {v:.2f} | {100 * (v / ref - 1):+.0f} % |")
    lines.append("")
    lines.append(f"steady window {t0:.2f}-{t1:.2f} s, discharged {s['discharged_kg']:.1f} of "
                 f"{s['charge_kg']:.1f} kg, mass balance {s['mass_balance_error']:.1e}, MFI "
                 f"{s['mfi']:.2f} ({s['flow_pattern']}), {s['cells']} cells, {s['steps']} "
                 f"steps, {s['wall_s']:.0f} s")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="the pilot hopper of thesis chapter 2")
    ap.add_argument("--out", type=Path, default=Path("runs/pilot_hopper"))
    ap.add_argument("--set", dest="overrides", action="append", default=[],
                    metavar="TABLE.KEY=VALUE")
    args = ap.parse_args(argv)
    from biomassfe.scenarios.config import ScenarioError
    from biomassfe.scenarios.runner import RunFailed

    try:
        s = discharge(args.out, args.overrides)
    except ScenarioError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except RunFailed as exc:
        print(f"the simulation failed: {exc}", file=sys.stderr)
        return 1
    print(table(s))
    print(f"\nplots: {args.out}/plots/, pictures: {args.out}/pictures/, summary: "
          f"{args.out}/summary.json")
    return 0


if __name__ == "__main__":
    sys.exit(main())
