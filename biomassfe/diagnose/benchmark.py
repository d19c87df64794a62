"""``biomassfe diagnose-benchmark``: the diagnosis on cases where the truth is known.

Cases come from :mod:`biomassfe.diagnose.synthetic` (a hidden mechanism at a random strength,
1 % noise, lab-like programs; controls with perturbed base parameters and no mechanism). Every
case is diagnosed from the named set exactly as a user's recordings would be. Reported:

* the confusion matrix (rows: the truth, columns: the verdict);
* *recovery*: the fraction of mechanism cases whose verdict names the hidden mechanism
  (target >= 90 %);
* *false alarms*: the fraction of controls whose verdict is not ``none`` (target <= 5 %);
* *RMSE reduction* on mechanism cases, ``1 - rmse_after / rmse_before``: against the noisy
  recordings (what the user sees; bounded by the 1 % noise floor) and against the noise-free
  truth (the model error removed), medians (target >= 50 %);
* *localisation*: of the located mismatch windows, the share-weighted fraction of rows that lie
  in the true windows (where the hidden mechanism changes the response,
  :func:`~biomassfe.diagnose.synthetic.true_rows`), and the fraction of true rows the windows
  cover;
* time per case (one core each).

With ``variant=True`` (``--variants``) the hidden mechanisms are the differently written laws
of :mod:`biomassfe.diagnose.variants` (time-hardening creep, cohesion broken by shearing, a
viscous overstress, a decaying stiffness multiplier) -- the stand-in for recordings made
independently of this project. Cases run in ``jobs`` worker processes; every number follows
from ``seed``.
"""

from __future__ import annotations

import json
import math
import os
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict

import numpy as np

from constitutive.extensions import DECLARED

from .pipeline import diagnose
from .problem import Settings
from .synthetic import MECHANISMS, make_case

TARGETS = {"recovery": 0.90, "false_alarms": 0.05, "rmse_reduction": 0.50}


def case_specs(per_mechanism: int = 6, controls: int = 6, seed: int = 20160739,
               mechanisms: Sequence[str] = MECHANISMS, variant: bool = False,
               profile: str = "lab") -> list[tuple]:
    """``(mechanism or None, case seed, index, variant, profile)`` for every case."""
    out: list[tuple] = []
    for m_i, m in enumerate(mechanisms):
        for i in range(per_mechanism):
            out.append((m, seed + 1000 * (m_i + 1) + i, i, variant, profile))
    for i in range(controls):
        out.append((None, seed + i, i, variant, profile))
    return out


def _model_error(rec_noisy, clean, blocks, cols) -> float:
    """RMSE (normalised as the diagnosis does) of a model's replay against the clean truth."""
    per = []
    k = clean.n - rec_noisy.n  # the seating rows the diagnosis left out
    for j, c in enumerate(cols):
        y = np.asarray(rec_noisy.columns[c], dtype=float)
        rg = float(np.ptp(y)) or 1.0
        sim = y + blocks[j] * rg
        d = (sim - np.asarray(clean.columns[c], dtype=float)[k:]) / rg
        per.append(math.sqrt(float(np.mean(d * d))))
    return float(np.mean(per))


def run_case(spec, settings: Settings | None = None) -> dict:
    """Make and diagnose one case; returns a JSON-ready dict of what the benchmark scores."""
    mechanism, seed, index = spec[:3]
    variant = bool(spec[3]) if len(spec) > 3 else False
    profile = spec[4] if len(spec) > 4 else "lab"
    t0 = time.perf_counter()
    case = make_case(mechanism, seed, index=index, variant=variant, profile=profile)
    t_make = time.perf_counter() - t0
    t0 = time.perf_counter()
    diag = diagnose(case.recordings, "hypoplastic", case.base_set,
                    settings=settings or Settings())
    t_diag = time.perf_counter() - t0
    out = {"case": case.as_dict(), "truth": mechanism or "none", "verdict": diag.verdict,
           "rmse_before": diag.rmse_before, "rmse_after": diag.rmse_after,
           "seconds": t_diag, "seconds_make": t_make, "summary": diag.summary,
           "candidates": [c.as_dict() for c in diag.candidates],
           "mismatch": [w.as_dict() for w in diag.mismatch],
           "evaluations": diag.timing.get("evaluations")}
    # model error against the noise-free truth, base and augmented
    before, after = [], []
    for k, (rec, clean) in enumerate(zip(diag.recordings, case.clean, strict=True)):
        cols = diag.columns[k]
        before.append(_model_error(rec, clean, diag.base_full[k], cols))
        aug = diag.accepted.full_blocks[k] if diag.accepted is not None else diag.base_full[k]
        after.append(_model_error(rec, clean, aug, cols))
    out["model_error_before"] = float(np.mean(before))
    out["model_error_after"] = float(np.mean(after))
    # localisation against the true windows
    if mechanism is not None and diag.mismatch:
        num = den = 0.0
        covered = [np.zeros(r.n, dtype=bool) for r in diag.recordings]
        # the true rows of the rows the diagnosis kept (seating rows left out)
        kept = [t[len(t) - r.n:] for t, r in zip(case.true_rows, diag.recordings, strict=True)]
        for w in diag.mismatch:
            tr = kept[w.recording]
            a, b = w.rows
            frac = float(tr[a:b + 1].mean()) if b >= a else 0.0
            num += w.share * frac
            den += w.share
            covered[w.recording][a:b + 1] = True
        n_true = sum(int(t.sum()) for t in kept)
        hit = sum(int((c & t).sum()) for c, t in zip(covered, kept, strict=True))
        out["localisation_precision"] = num / den if den > 0 else None
        out["localisation_recall"] = hit / n_true if n_true else None
    return out


def _median(v):
    v = [x for x in v if x is not None and math.isfinite(x)]
    return float(np.median(v)) if v else None


def summarise(results: Sequence[dict], mechanisms: Sequence[str] = MECHANISMS) -> dict:
    """Confusion matrix and the benchmark's figures from :func:`run_case` results."""
    truths = list(mechanisms) + ["none"]
    verdicts = list(mechanisms) + ["none", "unexplained"]
    extra = sorted({r["verdict"] for r in results} - set(verdicts))
    verdicts += extra
    matrix = {t: {v: 0 for v in verdicts} for t in truths}
    for r in results:
        matrix.setdefault(r["truth"], {v: 0 for v in verdicts})
        matrix[r["truth"]][r["verdict"]] = matrix[r["truth"]].get(r["verdict"], 0) + 1
    mech = [r for r in results if r["truth"] != "none"]
    ctrl = [r for r in results if r["truth"] == "none"]
    recovery = (sum(r["verdict"] == r["truth"] for r in mech) / len(mech)) if mech else None
    false_alarms = (sum(r["verdict"] != "none" for r in ctrl) / len(ctrl)) if ctrl else None
    red_obs = [1.0 - r["rmse_after"] / r["rmse_before"] for r in mech if r["rmse_before"] > 0]
    red_model = [1.0 - r["model_error_after"] / r["model_error_before"] for r in mech
                 if r["model_error_before"] > 0]
    per_mech = {}
    for m in mechanisms:
        rs = [r for r in mech if r["truth"] == m]
        if rs:
            per_mech[m] = {"cases": len(rs),
                           "recovered": sum(r["verdict"] == m for r in rs),
                           "median_rmse_reduction": _median(
                               [1 - r["rmse_after"] / r["rmse_before"] for r in rs]),
                           "median_model_error_reduction": _median(
                               [1 - r["model_error_after"] / r["model_error_before"]
                                for r in rs]),
                           "median_localisation_precision": _median(
                               [r.get("localisation_precision") for r in rs])}
    times = [r["seconds"] for r in results]
    return {
        "cases": len(results), "mechanism_cases": len(mech), "controls": len(ctrl),
        "confusion": matrix, "verdicts": verdicts,
        "recovery": recovery, "false_alarms": false_alarms,
        "median_rmse_reduction": _median(red_obs),
        "median_model_error_reduction": _median(red_model),
        "median_localisation_precision": _median([r.get("localisation_precision")
                                                  for r in mech]),
        "median_localisation_recall": _median([r.get("localisation_recall") for r in mech]),
        "per_mechanism": per_mech,
        "seconds_median": _median(times), "seconds_max": max(times) if times else None,
        "targets": TARGETS,
    }


def run_benchmark(per_mechanism: int = 6, controls: int = 6, seed: int = 20160739,
                  jobs: int = 1, mechanisms: Sequence[str] = MECHANISMS,
                  settings: Settings | None = None,
                  progress: Callable[[dict], None] | None = None,
                  variant: bool = False, profile: str = "lab") -> dict:
    """Run every case (in ``jobs`` processes) and summarise; returns ``{"summary", "cases"}``.

    ``variant``: hide the mechanisms as written differently (:mod:`.variants`).
    ``profile``: how the recordings are made (:data:`.synthetic.PROFILES`).
    """
    specs = case_specs(per_mechanism, controls, seed, mechanisms, variant, profile)
    results: list[dict] = []
    t0 = time.perf_counter()
    if jobs <= 1:
        for s in specs:
            r = run_case(s, settings)
            results.append(r)
            if progress:
                progress(r)
    else:
        with ProcessPoolExecutor(max_workers=jobs) as pool:
            futs = [pool.submit(run_case, s, settings) for s in specs]
            for f in futs:
                try:
                    r = f.result()
                except BaseException:
                    # a case that raised stops the benchmark now, not after all the others
                    pool.shutdown(wait=False, cancel_futures=True)
                    raise
                results.append(r)
                if progress:
                    progress(r)
    summary = summarise(results, mechanisms)
    summary["wall_seconds"] = time.perf_counter() - t0
    summary["jobs"] = jobs
    summary["seed"] = seed
    summary["variant"] = variant
    summary["profile"] = profile
    summary["settings"] = asdict(settings or Settings())
    return {"summary": summary, "cases": results}


def format_summary(s: dict) -> str:
    """The confusion matrix and the figures as plain text."""
    verdicts = s["verdicts"]
    short = {v: DECLARED[v].short if v in DECLARED else v for v in verdicts}
    w = max(len(x) for x in list(short.values()) + ["truth \\ verdict"]) + 1
    lines = ["confusion matrix (rows: hidden truth, columns: verdict)",
             "truth \\ verdict".ljust(w) + "".join(short[v].rjust(w) for v in verdicts)]
    for t, row in s["confusion"].items():
        lines.append(short.get(t, t).ljust(w) + "".join(str(row.get(v, 0)).rjust(w)
                                                        for v in verdicts))

    def pct(x):
        return "n/a" if x is None else f"{100 * x:.0f} %"

    tg = s["targets"]
    lines += [
        "",
        f"hidden-mechanism recovery: {pct(s['recovery'])} of {s['mechanism_cases']} "
        f"(target >= {pct(tg['recovery'])})",
        f"false alarms on controls:  {pct(s['false_alarms'])} of {s['controls']} "
        f"(target <= {pct(tg['false_alarms'])})",
        f"median RMSE reduction:     {pct(s['median_rmse_reduction'])} against the noisy "
        f"recordings, {pct(s['median_model_error_reduction'])} of the model error against the "
        f"noise-free truth (target >= {pct(tg['rmse_reduction'])})",
        f"localisation:              {pct(s['median_localisation_precision'])} of the located "
        f"mismatch (share-weighted) lies in the true windows; the windows cover "
        f"{pct(s['median_localisation_recall'])} of the true rows (medians)",
        f"time per case:             median {s['seconds_median']:.1f} s, max "
        f"{s['seconds_max']:.1f} s (one core each; {s.get('jobs', 1)} jobs, wall "
        f"{s.get('wall_seconds', 0):.0f} s)",
        "",
        "per mechanism: recovered / cases, median RMSE reduction (noisy / model error), "
        "localisation precision",
    ]
    for m, d in s["per_mechanism"].items():
        lines.append(f"  {m:24s} {d['recovered']}/{d['cases']}  {pct(d['median_rmse_reduction'])}"
                     f" / {pct(d['median_model_error_reduction'])}  "
                     f"{pct(d['median_localisation_precision'])}")
    return "\n".join(lines)


def write_benchmark(result: dict, folder) -> dict:
    """``benchmark.json`` and ``benchmark.md`` into ``folder``."""
    from pathlib import Path

    out = Path(folder)
    out.mkdir(parents=True, exist_ok=True)
    p = out / "benchmark.json"
    p.write_text(json.dumps(result, indent=2, default=float), encoding="utf-8")
    md = out / "benchmark.md"
    lines = ["# Diagnosis benchmark", "", "```", format_summary(result["summary"]), "```", "",
             "| case | suite | truth | verdict | RMSE before | after | model error before | "
             "after | seconds |", "|---|---|---|---|---|---|---|---|---|"]
    for r in result["cases"]:
        lines.append(f"| {r['case']['name']} | {r['case'].get('suite', '')} | {r['truth']} | "
                     f"{r['verdict']} | {r['rmse_before']:.4f} | {r['rmse_after']:.4f} | "
                     f"{r['model_error_before']:.4f} | {r['model_error_after']:.4f} | "
                     f"{r['seconds']:.1f} |")
    md.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return {"json": str(p), "markdown": str(md)}


def default_jobs() -> int:
    return max(1, min(os.cpu_count() or 1, 4))
