"""Wall time of the element-level diagnosis on one core.

Targets: a 4-recording case of 1,500-2,000 rows per recording (noise on every channel, staged
programs from zero load: the generator's lab profile) finishes within 90 s on one core; the
3-recording cases of a few hundred rows (``--profile classic``) within 60 s.

Cases (started from ``pine-as-ground``):

* the full demo case (``demos/diagnose_concealed.py``: an oedometer with three holds and an
  unload-reload loop, two simple-shear tests; concealed creep; noise on every channel);
* one benchmark case per mechanism of :mod:`biomassfe.diagnose.synthetic` (its first seed)
  and one control, in the chosen profile (default ``lab``: four recordings of 1,000-2,300
  rows);
* ``age-creep-variant``: the slowest case of ``diagnose-benchmark --variants`` (age creep of
  :mod:`biomassfe.diagnose.variants` with ``t_0`` = 6 s, whose replays keep the lab's steps
  in most rows).

Printed per case: recordings and rows, seconds, verdict, evaluations (replays of the whole set
while fitting), full resolution replays, the split into calibration and attribution, and the
cost of one evaluation. Single-threaded: the BLAS and numba thread counts are set to 1 before
numpy loads.

Run: ``.venv/bin/python benchmarks/bench_diagnose.py [--cases demo,creep,...,control]
[--profile lab|classic] [--rows 2000]`` (``--rows`` fixes every lab-profile recording's
rows, e.g. at the upper end of the target's 1,500-2,000; ``--repeat 2`` runs each case twice
and reports the faster, so that numba's first-call compilation is not timed).
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

ROOT = Path(__file__).resolve().parents[1]
TARGET_S = {"lab": 90.0, "classic": 60.0}


def _demo_recordings():
    import importlib.util
    import tempfile

    from biomassfe.recordings import read_recording

    spec = importlib.util.spec_from_file_location("diagnose_concealed",
                                                  ROOT / "demos" / "diagnose_concealed.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    tmp = Path(tempfile.mkdtemp(prefix="bench_diagnose_"))
    return [read_recording(p) for p in mod.record(tmp, small=False)]


#: the slowest variant case: (mechanism, case index) as ``diagnose-benchmark --variants``
#: numbers them (its mechanisms in the order of ``variants.VARIANTS``)
SLOWEST_VARIANT = ("creep", 4)


def _case_recordings(name: str, profile: str = "lab", rows=None):
    from biomassfe.diagnose.benchmark import case_specs
    from biomassfe.diagnose.synthetic import MECHANISMS, make_case

    rows_kw = {} if rows is None else {"rows": (rows, rows)}
    if name == "age-creep-variant":
        from biomassfe.diagnose.variants import VARIANTS

        mech, idx = SLOWEST_VARIANT
        specs = case_specs(6, 0, mechanisms=list(VARIANTS), variant=True)
        spec = next(s for s in specs if s[0] == mech and s[2] == idx)
        return make_case(spec[0], spec[1], index=spec[2], variant=True,
                         profile=profile, **rows_kw).recordings
    specs = case_specs(1, 1)
    mech = None if name == "control" else name
    if mech is not None and mech not in MECHANISMS:
        raise SystemExit(f"unknown case {name!r}; known: demo, control, age-creep-variant, "
                         f"{', '.join(MECHANISMS)}")
    spec = next(s for s in specs if s[0] == mech)
    return make_case(spec[0], spec[1], index=spec[2], profile=profile, **rows_kw).recordings


def main(argv=None) -> int:
    from biomassfe.diagnose.pipeline import diagnose
    from biomassfe.diagnose.synthetic import MECHANISMS

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--cases", default="demo," + ",".join(MECHANISMS)
                    + ",control,age-creep-variant")
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--profile", choices=("lab", "classic"), default="lab")
    ap.add_argument("--rows", type=int, default=None,
                    help="rows of every lab-profile recording (default: drawn from "
                         "1,000-2,000; the oedometer's holds add some)")
    a = ap.parse_args(argv)
    rows = []
    print(f"{'case':24s} {'recs':>4s} {'rows':>5s} {'s':>6s} {'verdict':24s} {'evals':>5s} "
          f"{'full':>4s} {'calib s':>7s} {'attrib s':>8s} {'s/eval':>6s}")
    for name in [c.strip() for c in a.cases.split(",") if c.strip()]:
        recs = (_demo_recordings() if name == "demo"
                else _case_recordings(name, a.profile, a.rows))
        best = None
        for _ in range(max(1, a.repeat)):
            t0 = time.perf_counter()
            d = diagnose(recs, "hypoplastic", "pine-as-ground")
            s = time.perf_counter() - t0
            if best is None or s < best[0]:
                best = (s, d)
        s, d = best
        t = d.timing
        per = t["replay_s"] / max(t["evaluations"] + 3 * t["full_evaluations"], 1)
        rows.append(s)
        print(f"{name:24s} {len(recs):4d} {sum(r.n for r in recs):5d} {s:6.1f} "
              f"{d.verdict:24s} {t['evaluations']:5d} "
              f"{t['full_evaluations']:4d} {t['calibration_s']:7.1f} {t['attribution_s']:8.1f} "
              f"{per:6.3f}", flush=True)
    worst = max(rows)
    target = TARGET_S[a.profile]
    print(f"\n{len(rows)} cases ({a.profile} profile): median {statistics.median(rows):.1f} s, "
          f"max {worst:.1f} s on one core (target < {target:g} s): "
          f"{'met' if worst < target else 'NOT met'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
