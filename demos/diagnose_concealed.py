"""Model-discrepancy diagnosis on recordings with a concealed mechanism.

A lab tests a loose, moist wood chip material: an oedometer with an unload-reload loop and
load holds, and plane-strain simple shear. The material creeps, which the Gudehus-Bauer model
(thesis ch. 2) cannot do. Nobody tells the diagnosis; it gets the recordings (1 % noise) and
the named parameter set ``pine-as-ground`` as a start, which the material does not match
either (its hardness, exponent, friction angle and alpha differ by 10-30 %).

The loop (``biomassfe.diagnose``):

1. replay each recording's loading program (its ``# control:`` line) in the element lab;
2. calibrate the base model (bounded, multi-start from the named set): the calibration hides
   much of the creep in a softer skeleton, so the mismatch is *concealed*;
3. test the residuals against their own noise (difference-based estimate, lag-1
   autocorrelation): structure remains;
4. locate it in windows labelled by what the material was doing (holds, reversals, ...);
5. screen creep, cohesion, small-strain stiffness, rate dependence and particle compliance,
   refit the best jointly with the base, accept with delta BIC <= -10 and a gain on held-out
   data;
6. write the report: recording vs base vs augmented model, residuals with the located windows
   shaded, the candidate ranking.

``main(out_dir, small=False)`` writes the recordings, ``diagnosis.json`` and the report into
``out_dir`` and returns the diagnosis; it asserts that the verdict names the hidden mechanism.
``small=True`` (the test) uses two short recordings. ``python demos/diagnose_concealed.py
[--out DIR] [--small]`` prints the verdict (default folder ``outputs/diagnose_concealed``).
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import numpy as np

import constitutive
from biomassfe.diagnose.pipeline import diagnose
from biomassfe.diagnose.report import write_report
from biomassfe.diagnose.synthetic import add_noise
from biomassfe.lab import programs
from biomassfe.lab.output import run_program
from biomassfe.recordings import read_recording, write_recording

START = "pine-as-ground"
#: the material: pine-as-ground perturbed, plus creep (log-time, C_alpha = de/dlog10 t)
CREEP = {"C_alpha": 0.015, "t_ref": 30.0}


def material(creep: bool = True):
    """The truth the lab's sample follows (not shown to the diagnosis); ``creep=False`` is
    the same material without creep (the control of the test)."""
    from constitutive.extensions import extend

    s = constitutive.load_parameters(START, model="hypoplastic")
    base = constitutive.model_class("hypoplastic")(dataclasses.replace(
        s, h_s=s.h_s * 1.3, n=s.n + 0.03, phi_c=s.phi_c - 2.0, alpha=s.alpha * 0.85))
    return extend(base, "creep", **CREEP) if creep else base


def lab_programs(small: bool) -> list:
    """The lab's tests: oedometer with loop and holds, simple shear (two for the full demo)."""
    if small:
        return [programs.oedometer((15e3, 4e3, 30e3), e0=1.22, hold_s=(900.0, 0.0, 900.0),
                                   stress_rate_Pa_per_s=20.0, row_interval_s=60.0),
                programs.simple_shear(5e3, 0.3, e0=1.18, rows_per_stage=30,
                                      shear_rate_per_s=1e-3)]
    return [programs.oedometer((20e3, 5e3, 40e3, 60e3, 10e3), e0=1.22,
                               hold_s=(1200.0, 0.0, 1200.0, 1200.0, 0.0),
                               stress_rate_Pa_per_s=20.0, row_interval_s=30.0),
            programs.simple_shear(5e3, 0.35, e0=1.18, rows_per_stage=80,
                                  shear_rate_per_s=1e-3),
            programs.simple_shear(20e3, 0.35, e0=1.18, rows_per_stage=80,
                                  shear_rate_per_s=1e-3)]


def record(out: Path, small: bool, seed: int = 11, creep: bool = True) -> list[Path]:
    """Run the lab's tests on the material, add 1 % noise, write the CSV recordings."""
    truth = material(creep)
    rng = np.random.default_rng(seed)
    paths = []
    for k, prog in enumerate(lab_programs(small)):
        rec = add_noise(run_program(truth, prog), rng, 0.01)
        for key in ("model", "model_parameters", "program"):
            rec.meta.pop(key, None)  # the lab does not know the model
        rec.meta["material"] = "moist wood chips (demo)"
        p = out / f"{k + 1}_{prog.test}.csv"
        write_recording(p, rec)
        paths.append(p)
    return paths


def main(out_dir="outputs/diagnose_concealed", small: bool = False):
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = record(out, small)
    recs = [read_recording(p) for p in paths]  # what a user brings: files
    t0 = time.perf_counter()
    diag = diagnose(recs, "hypoplastic", START, progress=lambda s: print(f"  {s}"))
    seconds = time.perf_counter() - t0
    files = write_report(diag, out / "report", json_name=None)
    (out / "diagnosis.json").write_text(__import__("json").dumps(diag.as_dict(), indent=2))
    print(diag.summary)
    print(f"  {seconds:.1f} s; report: {files['report']}")
    assert diag.verdict == "creep", f"the concealed creep was not found: {diag.summary}"
    return diag


if __name__ == "__main__":
    import argparse

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default="outputs/diagnose_concealed")
    ap.add_argument("--small", action="store_true", help="two short recordings (the test)")
    a = ap.parse_args()
    main(a.out, a.small)
