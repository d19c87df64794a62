"""The report folder of a diagnosis: PNG figures (matplotlib, Agg) and a short ``report.md``.

* ``fit_<k>_<name>.png``: per recording, each compared column against time (or the driven
  quantity): the recording, the calibrated base model and the augmented model;
* ``residual_<k>_<name>.png``: the normalised residual of the base (and augmented) model with
  the located mismatch windows shaded and labelled;
* ``candidates.png``: delta BIC of every candidate (refitted ones solid, screened-only hatched),
  the acceptance line at ``delta_bic_max``;
* ``report.md``: verdict, numbers, tables, links to the figures.

The verdict's sentence (:func:`verdict_text`, the ``summary`` of the diagnosis) is written here
too: the words of the diagnosis live in this module.
"""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np

from .locate import Window, axis_of, axis_values


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _slug(name: str) -> str:
    s = re.sub(r"[^A-Za-z0-9]+", "_", Path(str(name)).stem).strip("_")
    return s[:40] or "recording"


def _curves(diag, k: int):
    """(axis name, x, {column: (recorded, base, augmented or None)})."""
    rec = diag.recordings[k]
    ax = axis_of(rec)
    x = axis_values(rec, ax)
    rng = [float(np.ptp(rec.columns[c])) or float(np.abs(rec.columns[c]).max()) or 1.0
           for c in diag.columns[k]]
    out = {}
    for j, c in enumerate(diag.columns[k]):
        y = np.asarray(rec.columns[c], dtype=float)
        base = y + diag.base_full[k][j] * rng[j]
        aug = None
        if diag.accepted is not None and diag.accepted.full_blocks is not None:
            aug = y + diag.accepted.full_blocks[k][j] * rng[j]
        out[c] = (y, base, aug)
    return ax, x, out


def plot_fit(diag, k: int, path: Path) -> Path:
    plt = _plt()
    ax_name, x, curves = _curves(diag, k)
    n = len(curves)
    fig, axes = plt.subplots(n, 1, figsize=(7.0, 2.6 * n + 0.6), sharex=True, squeeze=False)
    label_aug = f"base + {diag.accepted.name}" if diag.accepted is not None else None
    for a, (c, (y, base, aug)) in zip(axes[:, 0], curves.items(), strict=True):
        a.plot(x, y, ".", ms=2.5, color="0.35", label="recording")
        a.plot(x, base, "-", lw=1.4, color="tab:blue", label="base model (calibrated)")
        if aug is not None:
            a.plot(x, aug, "-", lw=1.4, color="tab:red", label=label_aug)
        a.set_ylabel(c)
        a.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=8, loc="best")
    axes[0, 0].set_title(f"{diag.names[k]} ({diag.recordings[k].test})")
    axes[-1, 0].set_xlabel(ax_name)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_residual(diag, k: int, path: Path) -> Path:
    plt = _plt()
    rec = diag.recordings[k]
    ax_name = axis_of(rec)
    x = axis_values(rec, ax_name)
    fig, a = plt.subplots(figsize=(7.0, 3.2))
    for w in diag.mismatch:
        if w.recording != k:
            continue
        a.axvspan(min(w.start, w.end), max(w.start, w.end), color="tab:orange", alpha=0.25,
                  lw=0)
        a.text(0.5 * (w.start + w.end), 1.0, f"{w.activity}\n{100 * w.share:.0f} %",
               transform=a.get_xaxis_transform(), ha="center", va="top", fontsize=7)
    for j, c in enumerate(diag.columns[k]):
        a.plot(x, diag.base_full[k][j], "-", lw=1.0, label=f"base: {c}")
        if diag.accepted is not None and diag.accepted.full_blocks is not None:
            a.plot(x, diag.accepted.full_blocks[k][j], ":", lw=1.0,
                   label=f"+{diag.accepted.name}: {c}")
    a.axhline(0.0, color="k", lw=0.6)
    a.set_xlabel(ax_name)
    a.set_ylabel("(model - recording) / range")
    a.set_title(f"residual, {diag.names[k]}: mismatch windows shaded", fontsize=10)
    a.legend(fontsize=7, loc="lower right")
    a.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_candidates(diag, path: Path) -> Path:
    plt = _plt()
    fig, a = plt.subplots(figsize=(6.5, 0.5 * max(len(diag.candidates), 1) + 1.6))
    names, vals, colors, hatches = [], [], [], []
    for c in diag.candidates:
        d = c.delta_bic if c.refitted else c.screen_delta_bic
        if not math.isfinite(d):
            continue
        label = c.name + (f", {c.form_label}" if c.form_label else "")
        names.append(label + ("" if c.refitted else " (screen)"))
        vals.append(d)
        colors.append("tab:red" if c.accepted else ("tab:blue" if c.refitted else "0.6"))
        hatches.append("" if c.refitted else "//")
    if names:
        # symmetric log scale: delta BIC spans from a few units to thousands
        bars = a.barh(range(len(names)), vals, color=colors)
        for b, h in zip(bars, hatches, strict=True):
            b.set_hatch(h)
        a.set_yticks(range(len(names)), names)
        a.set_xscale("symlog", linthresh=10.0)
        from matplotlib.ticker import FuncFormatter

        a.xaxis.set_major_formatter(FuncFormatter(lambda v, _pos: f"{v:g}"))
        a.invert_yaxis()
    else:
        a.text(0.5, 0.5, "no candidate screened\n(no mismatch beyond noise)", ha="center",
               va="center", transform=a.transAxes)
    a.axvline(diag.settings.delta_bic_max, color="k", ls="--", lw=0.8,
              label=f"accept: delta BIC <= {diag.settings.delta_bic_max:g}")
    a.axvline(0.0, color="k", lw=0.6)
    a.set_xlabel("delta BIC against the calibrated base model")
    a.set_title(f"candidate ranking; verdict: {diag.verdict}", fontsize=10)
    a.legend(fontsize=8, loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_report(diag, folder, *, json_name: str | None = "diagnosis.json") -> dict:
    """Write figures, ``report.md`` (and the JSON, unless ``json_name`` is None) into
    ``folder``; returns ``{kind: path}``."""
    out = Path(folder)
    out.mkdir(parents=True, exist_ok=True)
    files: dict = {"fits": [], "residuals": []}
    for k, name in enumerate(diag.names):
        s = _slug(name)
        files["fits"].append(str(plot_fit(diag, k, out / f"fit_{k + 1}_{s}.png")))
        files["residuals"].append(str(plot_residual(diag, k, out / f"residual_{k + 1}_{s}.png")))
    files["candidates"] = str(plot_candidates(diag, out / "candidates.png"))
    d = diag.as_dict()
    if json_name:
        p = out / json_name
        p.write_text(json.dumps(d, indent=2), encoding="utf-8")
        files["json"] = str(p)
    md = out / "report.md"
    md.write_text(_markdown(diag, files), encoding="utf-8")
    files["report"] = str(md)
    return files


def _markdown(diag, files) -> str:
    L = [f"# Diagnosis: {diag.verdict}", "", diag.summary, ""]
    L += [f"Base model `{diag.model}`, start set `{diag.params_name}`; normalised RMSE "
          f"(each column's rms residual over its recorded range, averaged): start "
          f"{diag.rmse_start:.4f}, calibrated {diag.rmse_before:.4f}, with the accepted "
          f"mechanism {diag.rmse_after:.4f}.", ""]
    L += ["## Recordings and noise", "",
          "| recording | test | column | noise (% range) | rms residual (% range) | "
          "reduced chi2 | lag-1 autocorr. | structured |", "|---|---|---|---|---|---|---|---|"]
    for name, rec, cols, per in zip(diag.names, diag.recordings, diag.columns, diag.block_stats,
                                    strict=True):
        for c, s in zip(cols, per, strict=True):
            L.append(f"| {name} | {rec.test} | {c} | {100 * s.sigma:.3g} | {100 * s.rms:.3g} | "
                     f"{s.S:.2f} | {s.rho1:.2f} | {'yes' if s.structured else 'no'} |")
    L += ["", "## Driving channels", "",
          "What each replay was driven with: the denoised path of every noisy driving channel "
          "(straight segments between the events the data show, holds exactly constant), or "
          "the recorded values.", ""]
    from .pipeline import _driving

    for name, rec in zip(diag.names, diag.recordings, strict=True):
        paths = _driving(rec)
        if not paths:
            L.append(f"- {name}: as recorded")
            continue
        for p in paths:
            where = "" if p["stages"] is None else f" (stages {p['stages']})"
            L.append(f"- {name}, {p['column']}{where}: noise {p['noise']:.3g}, "
                     f"{p['segments']} straight segments, {p['holds']} held constant, "
                     f"recorded - denoised RMS {p['rms']:.3g}")
    L += ["", "## Where the mismatch lives", ""]
    if diag.mismatch:
        L += ["| recording | activity | axis | from | to | share |", "|---|---|---|---|---|---|"]
        for w in diag.mismatch:
            L.append(f"| {w.file} | {w.label} | {w.axis} | {w.start:.4g} | {w.end:.4g} | "
                     f"{100 * w.share:.1f} % |")
    else:
        L.append("No structured mismatch beyond the noise.")
    if diag.signatures:
        L += ["", "Signatures (how the model misses, and the physics it points to):", ""]
        for g in diag.signatures:
            hint = f" -> {g.hint}" if g.hint else ""
            L.append(f"- {g.feature}: {g.text}{hint}")
    L += ["", "Residual energy by activity (share vs. fraction of rows):", ""]
    for a in diag.activities[:6]:
        L.append(f"- {a['activity']}: {100 * a['share']:.0f} % of the energy on "
                 f"{100 * a['row_fraction']:.0f} % of the rows")
    L += ["", "## Candidates", ""]
    if diag.candidates:
        L += ["| mechanism | stage | delta BIC | RMSE | parameters | held-out gain | accepted |",
              "|---|---|---|---|---|---|---|"]
        for c in diag.candidates:
            d = c.as_dict()
            pars = ", ".join(f"{k} = {v:.4g}" + (f" +- {c.stderr[k]:.2g}" if k in c.stderr
                                                 and math.isfinite(c.stderr[k]) else "")
                             for k, v in d["parameters"].items())
            ho = ("" if c.heldout is None or c.heldout.gain is None
                  else f"{100 * c.heldout.gain:.0f} %")
            dbic = "" if d["delta_bic"] is None else f"{d['delta_bic']:.1f}"
            rm = "" if d["rmse"] is None else f"{d['rmse']:.4f}"
            name = c.name + (f" ({c.form_label})" if c.form_label else "")
            L.append(f"| {name} | {d['stage']} | {dbic} | {rm} | {pars} | {ho} | "
                     f"{'yes' if c.accepted else ''} |")
        failed = [c for c in diag.candidates if c.failed is not None]
        if failed:
            L += ["", "Failed candidates (no misfit is reported for them):", ""]
            L += [f"- {c.name}" + (f" ({c.form_label})" if c.form_label else "")
                  + f": {c.failed}" for c in failed]
    else:
        L.append("Not screened: the calibrated base model leaves no structure to explain.")
    L += ["", "## Figures", ""]
    for p in files["fits"] + files["residuals"] + [files["candidates"]]:
        L.append(f"![{Path(p).stem}]({Path(p).name})")
    t = diag.timing
    L += ["", f"Time: {t.get('total_s', 0):.1f} s ({t.get('evaluations', 0)} replays of the set "
          f"while fitting, {t.get('full_evaluations', 0)} at full resolution).", ""]
    return "\n".join(L)


# -- the verdict in words --------------------------------------------------------------------
_PLURAL = {"hold": ("load hold", "load holds"), "reversal": ("load reversal", "load reversals"),
           "unloading": ("unloading branch", "unloading branches"),
           "reloading": ("reloading branch", "reloading branches"),
           "loading": ("loading branch", "loading branches"),
           "start": ("start of shearing", "starts of shearing"),
           "pre-peak": ("pre-peak branch", "pre-peak branches"),
           "post-peak": ("post-peak branch", "post-peak branches"),
           "large strain": ("large-strain part", "large-strain parts")}
_NUMBERS = {1: "one", 2: "two", 3: "three", 4: "four", 5: "five", 6: "six"}


def where_text(diag) -> str:
    """'the three load holds (91 % of the residual energy)'."""
    if not diag.mismatch:
        return "nowhere in particular"
    by: dict[str, list[Window]] = {}
    for w in diag.mismatch:
        by.setdefault(w.activity, []).append(w)
    act, ws = max(by.items(), key=lambda kv: sum(w.share for w in kv[1]))
    share = sum(w.share for w in ws)
    one, many = _PLURAL.get(act, (act, act))
    n = len(ws)
    what = f"the {one}" if n == 1 else f"the {_NUMBERS.get(n, str(n))} {many}"
    tags = sorted(set.intersection(*[set(w.tags) for w in ws]))  # shared by all of them
    if tags:
        what += f" ({', '.join(tags)})"
    files = sorted({w.file for w in ws})
    if len(files) == 1 and len(diag.recordings) > 1:
        what += f" of {files[0]}"
    return f"{what} ({100 * share:.0f} % of the residual energy)"


def _fmt(v: float) -> str:
    return f"{v:.3g}"


def verdict_text(diag) -> str:
    """The verdict of ``diag`` (a :class:`~biomassfe.diagnose.pipeline.Diagnosis`) in a few
    sentences: where the mismatch lives and what explains it, or why nothing does."""
    blocks = [s for per in diag.block_stats for s in per]
    if diag.verdict == "none":
        pooled = sum(s.S * s.n for s in blocks) / max(sum(s.n for s in blocks), 1)
        zmax = max(s.z for s in blocks)
        noise = float(np.median([s.sigma for s in blocks]))
        return (f"No mismatch beyond noise: after calibration the residuals are white "
                f"(reduced chi-square {pooled:.2f} against the measured noise of "
                f"{100 * noise:.2g} % of range, largest lag-1 autocorrelation "
                f"{zmax:.1f} standard errors); normalised RMSE {diag.rmse_before:.3f}. "
                "Verdict: none.")
    where = f"Mismatch lives in {where_text(diag)}"
    if diag.verdict == "unexplained":
        scored = [c for c in diag.candidates
                  if math.isfinite(c.delta_bic if c.refitted else c.screen_delta_bic)]
        best = next((c for c in sorted(scored, key=lambda c: (
            c.delta_bic if c.refitted else c.screen_delta_bic))), None)
        why = ""
        if best is not None:
            d = best.delta_bic if best.refitted else best.screen_delta_bic
            why = f"; the best candidate, {best.name}, reaches delta BIC = {d:.0f}"
            if best.heldout is not None and best.heldout.failed is not None:
                why += " but its held-out check failed to replay"
            elif best.heldout is not None:
                why += (f" but removes only {100 * best.heldout.gain:.0f} % of the misfit "
                        "beyond noise on held-out data")
            elif math.isfinite(best.local_gain):
                why += (f" but removes only {100 * best.local_gain:.0f} % of the misfit beyond "
                        "noise where the mismatch lives")
            elif math.isfinite(best.rmse_gain):
                why += (f" but removes only {100 * best.rmse_gain:.0f} % of the RMSE beyond "
                        "noise")
        hinted = [g for g in diag.signatures if g.hint]
        sig = ""
        if hinted:
            g = hinted[0]
            sig = (f"; its signature ({g.text}) points to {g.hint.replace('_', ' ')}, which "
                   "the library's mechanism does not reproduce here")
        return (f"{where}{sig}; no candidate mechanism explains it{why}. Normalised RMSE "
                f"{diag.rmse_before:.3f} after calibration. Verdict: unexplained.")
    c = diag.accepted
    vals = ", ".join(f"{k} = {_fmt(v)}" + (f" +- {_fmt(c.stderr[k])}" if k in c.stderr and
                                            math.isfinite(c.stderr[k]) else "")
                     for k, v in c.values.items())
    desc = c.description.rstrip(".")
    name = c.name.replace("_", " ") + (f" {c.form_label}" if c.form_label else "")
    return (f"{where}; the calibrated base model has no {desc}; adding {name} ({vals}) "
            f"lowers the normalised RMSE from {diag.rmse_before:.3f} to {diag.rmse_after:.3f} "
            f"(delta BIC = {c.delta_bic:.0f}).")
