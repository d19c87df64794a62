"""Wall time of the element-level diagnosis of 3-recording cases on one core.

Target (issue 4): the diagnosis of a 3-recording case runs in under 60 s on one core.

Cases (each three recordings, 1 % noise, started from ``pine-as-ground``):

* the full demo case (``demos/diagnose_concealed.py``: an oedometer with three holds and an
  unload-reload loop, two simple-shear tests; concealed creep);
* one benchmark case per mechanism of :mod:`biomassfe.diagnose.synthetic` (its first seed)
  and one control;
* ``age-creep-variant``: the slowest case of ``diagnose-benchmark --variants`` (age creep of
  :mod:`biomassfe.diagnose.variants` with ``t_0`` = 6 s, whose replays keep the lab's steps
  in most rows).

Printed per case: seconds, verdict, evaluations (replays of the whole set while fitting), full
resolution replays, the split into calibration and attribution, and the cost of one
evaluation. Single-threaded: the BLAS and numba thread counts are set to 1 before numpy loads.

Run: ``.venv/bin/python benchmarks/bench_diagnose.py [--cases demo,creep,...,control]``
(``--repeat 2`` runs each case twice and reports the faster, so that numba's first-call
compilation is not timed).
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
TARGET_S = 60.0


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


def _case_recordings(name: str):
    from biomassfe.diagnose.benchmark import case_specs
    from biomassfe.diagnose.synthetic import MECHANISMS, make_case

    if name == "age-creep-variant":
        from biomassfe.diagnose.variants import VARIANTS

        mech, idx = SLOWEST_VARIANT
        specs = case_specs(6, 0, mechanisms=list(VARIANTS), variant=True)
        spec = next(s for s in specs if s[0] == mech and s[2] == idx)
        return make_case(spec[0], spec[1], index=spec[2], variant=True).recordings
    specs = case_specs(1, 1)
    mech = None if name == "control" else name
    if mech is not None and mech not in MECHANISMS:
        raise SystemExit(f"unknown case {name!r}; known: demo, control, age-creep-variant, "
                         f"{', '.join(MECHANISMS)}")
    spec = next(s for s in specs if s[0] == mech)
    return make_case(spec[0], spec[1], index=spec[2]).recordings


def main(argv=None) -> int:
    from biomassfe.diagnose.pipeline import diagnose
    from biomassfe.diagnose.synthetic import MECHANISMS

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--cases", default="demo," + ",".join(MECHANISMS)
                    + ",control,age-creep-variant")
    ap.add_argument("--repeat", type=int, default=1)
    a = ap.parse_args(argv)
    rows = []
    print(f"{'case':24s} {'s':>6s} {'verdict':24s} {'evals':>5s} {'full':>4s} "
          f"{'calib s':>7s} {'attrib s':>8s} {'s/eval':>6s}")
    for name in [c.strip() for c in a.cases.split(",") if c.strip()]:
        recs = _demo_recordings() if name == "demo" else _case_recordings(name)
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
        print(f"{name:24s} {s:6.1f} {d.verdict:24s} {t['evaluations']:5d} "
              f"{t['full_evaluations']:4d} {t['calibration_s']:7.1f} {t['attribution_s']:8.1f} "
              f"{per:6.3f}", flush=True)
    worst = max(rows)
    print(f"\n{len(rows)} three-recording cases: median {statistics.median(rows):.1f} s, "
          f"max {worst:.1f} s on one core (target < {TARGET_S:g} s): "
          f"{'met' if worst < TARGET_S else 'NOT met'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
