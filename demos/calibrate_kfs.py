"""Calibrating the Gudehus-Bauer model on real triaxial tests: Karlsruhe fine sand.

The data are the 25 drained triaxial compression tests TMD1..TMD25 of

    T. Wichtmann and T. Triantafyllidis, "An experimental database for the development,
    calibration and verification of constitutive models for sand with focus to cyclic
    loading: Part I", Acta Geotechnica 11 (2016) 739-761,

shipped with biomassfe in ``biomassfe/data/kfs_triaxial`` (five densities, e0 = 0.70 .. 1.00
at the start of shearing, times five cell pressures of about 50, 100, 200, 300 and 400 kPa).

The start is the hypoplastic set published for this sand (``kfs-published``: phi_c = 33.1 deg,
h_s = 4000 MPa, n = 0.27, e_d0 = 0.677, e_c0 = 1.054, e_i0 = 1.212, alpha = 0.14, beta = 2.5).
That set was made for von Wolffersdorff's version of hypoplasticity (Matsuoka-Nakai critical
surface, stiffness scaled by 1/(s_hat : s_hat)) and is used here with the Gudehus-Bauer form of
the thesis (Table 2.1), which is stiffer in shear for the same numbers; recalibrating is the
point of the exercise.

Each test is replayed through the single-element lab with its recorded axial strain and the
cell pressure held (:func:`biomassfe.lab.replay.replay`); the misfit is the RMSE of the
deviator stress and the volumetric strain, each divided by its recorded range, averaged over
the two columns and the 25 tests (:mod:`biomassfe.calibration.fit`). Recordings are subsampled
to 40 rows while fitting; the reported RMSEs use every row.

What drained triaxial tests identify (the free parameters, :data:`FREE`):

* ``phi_c`` — the stress ratio at large strain,
* ``alpha`` — the peak above it, growing with density,
* ``beta`` and ``h_s`` — the stiffness and its dependence on density (``f_e``) and pressure,
* ``e_c0`` — where contraction turns into dilation, through ``e_c(p) = e_c0 exp(-(3p/h_s)^n)``;
  ``e_i0`` is tied to it at the published ratio (it only scales the stiffness through ``f_b``
  here, and no test is near the loosest state).

What they do not identify, so they stay at the published (oedometer and index-test) values:

* ``n`` — over 50-400 kPa, ``(3p/h_s)^n`` is small and ``n`` trades off with ``h_s`` and
  ``e_c0`` along the same ``e_c(p)`` curve (correlation -0.98 when freed: the fit drifts along
  the valley with no gain); it needs oedometer tests over decades of pressure (Eq. 2.3),
* ``e_d0`` — it enters only through ``f_d = ((e - e_d)/(e_c - e_d))^alpha`` and trades off with
  ``alpha``; it is an index property (the densest packing, Eq. 2.4).

Result (one core, 66 evaluations, about 100 s for the fit and 2 minutes in all): the mean RMSE
falls from 0.164 (published set) to 0.103, and every one of the 25 tests improves, with
phi_c = 31.3 deg, h_s = 1840 MPa, e_c0 = 1.087 (e_i0 = 1.249), alpha = 0.27, beta = 0.88. The gain
is all in the volumetric strain (RMSE 0.237 -> 0.094: the published set dilates about half as
much as the sand does in this model); the deviator stress gets slightly worse on average
(0.092 -> 0.111): the fitted set overshoots the peaks of the densest tests (TMD16, TMD21 by up to
50 %) and reaches the critical state of the loosest ones too early. With equal weight on the two
columns this is the Gudehus-Bauer model's best compromise: without intergranular strain it
cannot match both the slow mobilisation of q and the dilatancy with one set. Freeing ``n`` and
``e_d0`` as well reaches 0.097 only by drifting along the valleys described above.

Run ``python demos/calibrate_kfs.py --out runs/kfs`` for the tables (``report.txt``,
``rmse_per_test.csv``, ``parameters.csv``), the fitted set (``fitted.toml``) and the figures
``kfs_q_eps.png`` (deviator stress) and ``kfs_ev_eps.png`` (volumetric strain): recording,
published set and fitted set for each test.
"""

from __future__ import annotations

import csv
import json
import time
from pathlib import Path

import numpy as np

import constitutive
from biomassfe.calibration import fit_parameters, kfs_recordings
from biomassfe.calibration.cli import parameters_toml

MODEL = "hypoplastic"
START = "kfs-published"
FREE = ("phi_c", "alpha", "beta", "h_s", "e_c0")
TIES = {"e_i0": "e_c0"}
QUICK_TESTS = (1, 13, 25)
PARAMS = ("phi_c", "h_s", "n", "e_d0", "e_c0", "e_i0", "alpha", "beta")


def main(out_dir, quick: bool = False) -> dict:
    """Fit the KFS tests and write ``fitted.toml``, ``summary.json`` and two tables.

    ``quick`` uses three tests, 12 rows each and a token budget (for the test suite). Returns a
    dict with the :class:`~biomassfe.calibration.FitResult` (``"fit"``), the recordings, the
    per-test rows and the parameter rows.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    tests = QUICK_TESTS if quick else tuple(range(1, 26))
    recs = kfs_recordings(tests)
    t0 = time.perf_counter()
    res = fit_parameters(MODEL, recs, START, free=FREE, ties=TIES,
                         max_rows=12 if quick else 40, max_nfev=2 if quick else None, seed=0)
    seconds = time.perf_counter() - t0

    published = res.start_params
    fitted = res.params
    per_test = []
    for k, (i, r) in enumerate(zip(tests, recs, strict=True)):
        row = {"test": f"TMD{i}", "e0": r.e0, "cell_pressure_kPa": r.meta["cell_pressure_Pa"] / 1e3,
               "rmse_published": res.rmse_per_recording_start[k],
               "rmse_fitted": res.rmse_per_recording[k]}
        # the two compared columns separately: q (deviator stress) and eps_v
        for c, short in (("deviator_stress_Pa", "q"), ("volumetric_strain", "ev")):
            j = res.columns[k].index(c)
            row[f"{short}_published"] = res.rmse_per_column_start[k][j]
            row[f"{short}_fitted"] = res.rmse_per_column[k][j]
        per_test.append(row)
    param_rows = []
    for name in PARAMS:
        scale = 1e-6 if name == "h_s" else 1.0
        sd = res.stderr.get(name)
        param_rows.append({
            "parameter": name + (" [MPa]" if name == "h_s" else " [deg]" if name == "phi_c"
                                 else ""),
            "published": getattr(published, name) * scale,
            "fitted": getattr(fitted, name) * scale,
            "stderr": None if sd is None or not np.isfinite(sd) else sd * scale,
            "status": "free" if name in FREE else ("tied to e_c0" if name in TIES else "fixed"),
        })

    with (out / "rmse_per_test.csv").open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(per_test[0]))
        w.writeheader()
        w.writerows(per_test)
    with (out / "parameters.csv").open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(param_rows[0]))
        w.writeheader()
        w.writerows(param_rows)
    (out / "fitted.toml").write_text(parameters_toml(
        fitted, name="kfs-gb-fitted", model=MODEL, material="Karlsruhe fine sand",
        source="biomassfe demos/calibrate_kfs.py on Wichtmann & Triantafyllidis (2016) "
               f"TMD{tests[0]}..TMD{tests[-1]}",
        keys=PARAMS + ("particle_density",),
        comment=f"RMSE {res.rmse_start:.4f} (published) -> {res.rmse:.4f} (fitted)"))
    summary = {"tests": [f"TMD{i}" for i in tests], "free": list(FREE), "ties": TIES,
               "rmse_published": res.rmse_start, "rmse_fitted": res.rmse,
               "published": {p: getattr(published, p) for p in PARAMS},
               "fitted": {p: getattr(fitted, p) for p in PARAMS},
               "stderr": {k: (v if np.isfinite(v) else None) for k, v in res.stderr.items()},
               "per_test": per_test, "n_evaluations": res.n_evaluations,
               "seconds": seconds, "message": res.message}
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return {"fit": res, "recordings": recs, "tests": tests, "per_test": per_test,
            "parameters": param_rows, "seconds": seconds}


def report(result: dict) -> str:
    """The two tables as text: parameters side by side, and RMSE per test."""
    res = result["fit"]
    lines = [f"{'parameter':<14s} {'published':>11s} {'fitted':>11s} {'+-':>9s}  status"]
    for row in result["parameters"]:
        sd = "" if row["stderr"] is None else f"{row['stderr']:.3g}"
        lines.append(f"{row['parameter']:<14s} {row['published']:>11.4g} {row['fitted']:>11.4g} "
                     f"{sd:>9s}  {row['status']}")
    lines += ["", "RMSE per test (column RMSE / column range; published -> fitted)",
              f"{'test':<6s} {'e0':>6s} {'sigma_c kPa':>11s} {'mean':>15s} {'q':>15s} "
              f"{'eps_v':>15s}"]
    for row in result["per_test"]:
        pairs = "".join(f" {row[a]:>6.4f}->{row[b]:<6.4f}" for a, b in (
            ("rmse_published", "rmse_fitted"), ("q_published", "q_fitted"),
            ("ev_published", "ev_fitted")))
        lines.append(f"{row['test']:<6s} {row['e0']:>6.3f} {row['cell_pressure_kPa']:>11.1f}"
                     + pairs)
    rows = result["per_test"]
    lines.append(f"{'mean':<25s}" + "".join(
        f" {np.mean([r[a] for r in rows]):>6.4f}->{np.mean([r[b] for r in rows]):<6.4f}"
        for a, b in (("rmse_published", "rmse_fitted"), ("q_published", "q_fitted"),
                     ("ev_published", "ev_fitted"))))
    better = sum(r["rmse_fitted"] < r["rmse_published"] for r in result["per_test"])
    lines += ["", f"mean RMSE: published {res.rmse_start:.4f}, fitted {res.rmse:.4f} "
                  f"({better}/{len(result['per_test'])} tests improved; {res.n_evaluations} "
                  f"evaluations, {result['seconds']:.0f} s)"]
    return "\n".join(lines)


def plot(result: dict, out_dir) -> list[Path]:
    """Multi-panel q - eps_a and eps_v - eps_a figures: recording, published set, fitted set."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from biomassfe.calibration import simulate

    res = result["fit"]
    recs = result["recordings"]
    cls = constitutive.model_class(MODEL)
    sims = {"published": simulate(cls(res.start_params), recs),
            "fitted": simulate(cls(res.params), recs)}
    n = len(recs)
    ncol = 5 if n >= 5 else n
    nrow = int(np.ceil(n / ncol))
    paths = []
    for column, label, fname in (("deviator_stress_Pa", "q [kPa]", "kfs_q_eps.png"),
                                 ("volumetric_strain", "eps_v [%]", "kfs_ev_eps.png")):
        scale = 1e-3 if column.endswith("_Pa") else 100.0
        fig, axes = plt.subplots(nrow, ncol, figsize=(3.0 * ncol, 2.4 * nrow), squeeze=False,
                                 sharex=True)
        for k, rec in enumerate(recs):
            ax = axes[k // ncol][k % ncol]
            ea = rec.columns["axial_strain"] * 100.0
            ax.plot(ea, rec.columns[column] * scale, "k.", ms=1.5, label="recording")
            for name, style in (("published", "--"), ("fitted", "-")):
                sim = sims[name][k]
                if isinstance(sim, Exception):  # a failed replay is simply not drawn
                    continue
                ax.plot(sim.columns["axial_strain"] * 100.0, sim.columns[column] * scale, style,
                        lw=1.2, label=name)
            ax.set_title(f"TMD{result['tests'][k]}: e0 {rec.e0:.2f}, "
                         f"{rec.meta['cell_pressure_Pa'] / 1e3:.0f} kPa", fontsize=8)
            ax.tick_params(labelsize=7)
            if k % ncol == 0:
                ax.set_ylabel(label, fontsize=8)
            if k // ncol == nrow - 1:
                ax.set_xlabel("eps_a [%]", fontsize=8)
        for k in range(n, nrow * ncol):
            axes[k // ncol][k % ncol].axis("off")
        axes[0][0].legend(fontsize=7)
        fig.suptitle(f"Karlsruhe fine sand (Wichtmann & Triantafyllidis 2016): mean RMSE "
                     f"published {res.rmse_start:.3f}, fitted {res.rmse:.3f}", fontsize=10)
        fig.tight_layout()
        path = Path(out_dir) / fname
        fig.savefig(path, dpi=110)
        plt.close(fig)
        paths.append(path)
    return paths


if __name__ == "__main__":
    import argparse

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=Path("runs/calibrate_kfs"))
    ap.add_argument("--quick", action="store_true", help="three tests, token budget")
    a = ap.parse_args()
    result = main(a.out, quick=a.quick)
    text = report(result)
    print(text)
    (a.out / "report.txt").write_text(text + "\n")
    for p in plot(result, a.out):
        print(f"wrote {p}")
    print(f"wrote {a.out / 'fitted.toml'}, {a.out / 'summary.json'}, rmse_per_test.csv, "
          "parameters.csv, report.txt")
