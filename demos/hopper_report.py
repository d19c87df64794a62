"""Figures and numbers of the hopper studies (``demos/hopper_studies.py``) for docs/hopper.md.

Reads the study folders, draws each figure beside what the thesis reports (its equations,
bands and quoted values; the thesis's own plotted points are not published as data) and writes
``numbers.json``. A study that has not run (or failed) is reported as missing, never filled.
"""

from __future__ import annotations

import json
import shutil
import tomllib
from pathlib import Path

import numpy as np


def _cases(folder: Path) -> list[dict]:
    """The finished cases of a sweep folder: summary.json + the varied keys."""
    out = []
    for case in sorted((folder / "cases").glob("*")) if (folder / "cases").is_dir() else []:
        f = case / "summary.json"
        if not f.is_file():
            continue
        s = json.loads(f.read_text())
        s["_folder"] = case
        s["_scenario"] = _resolved(case)
        out.append(s)
    return out


def _resolved(case: Path) -> dict:
    import tomllib

    f = case / "scenario.toml"
    return tomllib.loads(f.read_text()) if f.is_file() else {}


def _ok(cases):
    return [c for c in cases if c.get("status") == "ok"]


def _history(case: Path) -> tuple[np.ndarray, np.ndarray]:
    data = np.genfromtxt(case / "history.csv", delimiter=",", names=True)
    return np.atleast_1d(data["t_s"]), np.atleast_1d(data["m_t_kg"])


def _fig():
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6.4, 4.2), dpi=120)
    return fig, fig.add_subplot(111)


def _save(fig, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path)
    return path


def _eq45(W, mu, phi_c=47.3, rho_p=430.0, d50=1e-3, L=0.4):
    from biomassfe.scenarios.design import throughput

    return throughput(W, L=L, mu_deg=mu, phi_c_deg=phi_c, rho_p=rho_p, d50=d50)


def _eq45_band(ax, ww) -> None:
    """Eq. 4.5 at mu = 30 deg over the widths ``ww`` (m) with the thesis's +-20 % band."""
    ax.plot(1e3 * ww, _eq45(ww, 30.0), "r-", label="Eq. 4.5 (thesis)")
    ax.fill_between(1e3 * ww, 0.8 * _eq45(ww, 30.0), 1.2 * _eq45(ww, 30.0), color="r",
                    alpha=0.12, label="Eq. 4.5 +-20 % (the thesis's band, Fig. 2.12a)")


def report(out: Path, docs: Path | None = None) -> dict:
    out = Path(out)
    figs = out / "figures"
    figs.mkdir(parents=True, exist_ok=True)
    numbers: dict = {}
    made: list[Path] = []
    for name, fn in SECTIONS:
        try:
            res = fn(out, figs)
        except (FileNotFoundError, ValueError) as exc:
            res = {"missing": f"{type(exc).__name__}: {exc}"}
        if res is None:
            res = {"missing": "not run"}
        made += res.pop("_figures", [])
        numbers[name] = res
    (out / "numbers.json").write_text(json.dumps(numbers, indent=1, default=float) + "\n")
    if docs is not None:
        docs.mkdir(parents=True, exist_ok=True)
        for p in made:
            shutil.copy(p, docs / f"hopper_{p.name}")
    return numbers


# --------------------------------------------------------------------------- sections
def outlet_width(out, figs):
    cases = _ok(_cases(out / "outlet_width"))
    if not cases:
        return None
    W = np.array([c["_scenario"]["hopper"]["outlet_width"] for c in cases])
    q = np.array([c["q_m_kg_s"] for c in cases])
    order = np.argsort(W)
    W, q = W[order], q[order]
    ref = _eq45(W, 30.0)
    slope, icpt = np.polyfit(W, q, 1)
    r = np.corrcoef(W, q)[0, 1]
    fig, ax = _fig()
    ww = np.linspace(0.02, 0.11, 100)
    _eq45_band(ax, ww)
    ax.plot(1e3 * W, q, "bo", label="this solver (G-B, pine as-ground)")
    ax.plot(1e3 * ww, slope * ww + icpt, "b--", lw=0.8, label="line through ours")
    ax.set_xlabel("outlet width W [mm]")
    ax.set_ylabel("q_m [kg/s] (whole rig, L = 0.4 m)")
    ax.set_title("q_m against W, mu = 30 deg, phi_w = 8.5 deg")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    return {"W_m": W.tolist(), "q_m_kg_s": q.tolist(), "eq_4_5_kg_s": ref.tolist(),
            "ratio": (q / ref).tolist(), "line_slope_kg_s_per_m": slope,
            "line_intercept_W_m": -icpt / slope, "line_r": r,
            "_figures": [_save(fig, figs / "q_vs_W.png")]}


def mesh(out, figs):
    """q_m against the cell size over a 3 s window (``mesh``) and over the whole discharge
    (``mesh_whole``)."""
    res = {}
    for name in ("mesh", "mesh_whole"):
        cases = _ok(_cases(out / name))
        if not cases:
            continue
        h = [c["_scenario"]["hopper"]["cell_size"] for c in cases]
        res[name] = {"cell_size_m": h, "q_m_kg_s": [c["q_m_kg_s"] for c in cases],
                     "window_s": [c["q_m_window_s"] for c in cases],
                     "cells": [c["cells"] for c in cases],
                     "wall_s": [c["wall_s"] for c in cases],
                     "q_m_std_kg_s": [c["q_m_std_kg_s"] for c in cases]}
    return res or None


def mohr_coulomb(out, figs):
    cases = _ok(_cases(out / "mohr_coulomb"))
    if not cases:
        return None
    fig, ax = _fig()
    res = {}
    for c in cases:
        t, m = _history(c["_folder"])
        label = c["params"] + (" (G-B)" if c["model"] == "hypoplastic" else " (M-C)")
        ax.plot(t, m, label=f"{label}: {c['q_m_kg_s']:.2f} kg/s")
        res[c["params"]] = c["q_m_kg_s"]
    tt = np.linspace(0, 3, 10)
    ax.plot(tt, 2.99 * tt, "k:", label="Eq. 4.5 slope, 2.99 kg/s (~ the experiment)")
    ax.set_xlabel("time since opening [s]")
    ax.set_ylabel("discharged mass m_t [kg]")
    ax.set_title("G-B and Mohr-Coulomb, W = 60 mm, mu = 30 deg (thesis Fig. 2.11c)")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    res["_figures"] = [_save(fig, figs / "mohr_coulomb.png")]
    return res


def wall_friction(out, figs):
    cases = _ok(_cases(out / "wall_friction"))
    if not cases:
        return None
    pw = np.array([c["_scenario"]["hopper"]["wall_friction_deg"] for c in cases])
    o = np.argsort(pw)
    pw = pw[o]
    q = np.array([cases[i]["q_m_kg_s"] for i in o])
    mfi = np.array([np.nan if cases[i]["mfi"] is None else cases[i]["mfi"] for i in o])
    fig, ax = _fig()
    ax.plot(pw, q, "bo-", label="q_m, this solver")
    ax.axhline(3.0, color="r", ls=":", label="thesis: ~3 kg/s above 3 deg (Fig. 2.12b)")
    ax.set_xlabel("wall friction angle phi_w [deg]")
    ax.set_ylabel("q_m [kg/s]")
    ax2 = ax.twinx()
    ax2.plot(pw, mfi, "gs--", label="MFI")
    ax2.axhline(0.3, color="g", ls=":", lw=0.8)
    ax2.set_ylabel("mass flow index [-] (0.3: funnel below)")
    ax2.set_ylim(0, 1)
    ax.legend(loc="lower left", fontsize=8)
    ax2.legend(loc="upper right", fontsize=8)
    ax.set_title("W = 60 mm, mu = 30 deg")
    ax.grid(alpha=0.3)
    return {"phi_w_deg": pw.tolist(), "q_m_kg_s": q.tolist(), "mfi": mfi.tolist(),
            "pattern": [cases[i].get("flow_pattern") for i in o],
            "_figures": [_save(fig, figs / "wall_friction.png")]}


def numerics(out, figs):
    cases = _ok(_cases(out / "numerics"))
    if not cases:
        return None
    res = {}
    for c in cases:
        r, h = c["_scenario"]["run"], c["_scenario"]["hopper"]
        if r["settle_start"] == "unstressed":
            key = "unstressed_settle"
        elif h.get("side_wall_friction_deg", 0.0) > 0.0:
            key = f"side_plates_{h['side_wall_friction_deg']:g}deg"
        elif r["time_step_safety"] != 0.7:
            key = f"safety_{r['time_step_safety']:g}"
        elif abs(h["initial_density"] - 241.6) > 1e-9:
            key = f"density_{h['initial_density']:g}"
        else:
            key = "reference"
        res[key] = {"q_m_kg_s": c["q_m_kg_s"], "window_s": c["q_m_window_s"],
                    "steps": c["steps"], "wall_s": c["wall_s"]}
    ref = res.get("reference", {}).get("q_m_kg_s")
    if ref:
        for key, v in res.items():
            if isinstance(v, dict) and key != "reference":
                v["change"] = v["q_m_kg_s"] / ref - 1.0
        scatter = [v["q_m_kg_s"] for k, v in res.items() if k.startswith("density_")]
        if scatter:
            qs = np.array(scatter + [ref])
            res["scatter_relative"] = float(qs.std(ddof=1) / qs.mean()) if len(qs) > 1 else None
    return res


def _wcr(out, name):
    f = out / name / "summary.json"
    if not f.is_file():
        return None
    return json.loads(f.read_text())


def critical_width(out, figs):
    res = {}
    fig, ax = _fig()
    for name, mu in (("wcr_24.4", 24.4), ("wcr_30", 30.0), ("wcr_36", 36.0)):
        s = _wcr(out, name)
        if s is None:
            continue
        res[name] = {"mu_deg": mu, "w_cr_m": s["w_cr_m"], "tol_m": s["w_cr_tolerance_m"],
                     "w_cr_extrapolated_m": s["w_cr_extrapolated_m"],
                     "w_cr_extrapolated_stderr_m": s["w_cr_extrapolated_stderr_m"],
                     # searches written before biomassfe wcr recorded it: from their runs
                     "widest_arching_m": s.get("widest_arching_m") or max(
                         (r["width_m"] for r in s["runs"] if r["status"] == "ok"
                          and r["arching"]), default=None),
                     "runs": len(s["runs"]), "wall_s": s["wall_s"]}
        pts = [(r["width_m"], r["q_m_kg_s"], r["arching"]) for r in s["runs"]
               if r["status"] == "ok"]
        ww = np.array([p[0] for p in pts])
        qq = np.array([p[1] for p in pts])
        aa = np.array([p[2] for p in pts])
        (line,) = ax.plot(1e3 * ww[~aa], qq[~aa], "o", label=f"mu = {mu:g} deg, flowing")
        ax.plot(1e3 * ww[aa], qq[aa], "x", color=line.get_color(),
                label=f"arching; W_cr = {1e3 * s['w_cr_m']:.1f} mm")
    # the same search on other meshes: W_cr against the cell size at the outlet (the summary's
    # outlet_cell_m; for searches written before it was recorded, from a run's scenario)
    cells = []
    for name in ("wcr_24.4_h20", "wcr_24.4", "wcr_24.4_h10", "wcr_24.4_out7.5"):
        s = _wcr(out, name)
        if s is None:
            continue
        res.setdefault("mesh", {})[name] = s["w_cr_m"]
        cell, bulk = s.get("outlet_cell_m"), None
        resolved = Path(s["runs"][0]["folder"]) / "scenario.toml" if s["runs"] else None
        if resolved is not None and resolved.is_file():
            g = tomllib.loads(resolved.read_text())["hopper"]
            bulk = g["cell_size"]
            cell = cell or g["cell_size"] * g["outlet_refinement"]
        if cell is not None:
            cells.append((cell, s["w_cr_m"], s["w_cr_tolerance_m"],
                          s.get("widest_arching_m") or s["w_cr_m"], bulk or np.nan))
    if not res:
        return None
    ax.axvline(20.5, color="r", ls=":", label="thesis W_cr = 20.5 mm (mu = 24.4 deg)")
    ax.set_xlabel("outlet width W [mm]")
    ax.set_ylabel("q_m [kg/s]")
    ax.set_title("critical outlet width: dichotomy runs (thesis Fig. 3.4, 3.6b)")
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    res["_figures"] = [_save(fig, figs / "critical_width.png")]
    if len(cells) >= 2:
        fig, ax = _fig()
        c = np.array(sorted(cells))
        ax.errorbar(1e3 * c[:, 0], 1e3 * c[:, 1], yerr=1e3 * c[:, 2], fmt="o", capsize=3,
                    label="W_cr (dichotomy), mu = 24.4 deg")
        ax.plot(1e3 * c[:, 0], 1e3 * c[:, 3], "v", mfc="none", color="tab:blue",
                label="widest width that arched")
        for x, y, bulk in zip(c[:, 0], c[:, 1], c[:, 4], strict=True):
            if np.isfinite(bulk):
                ax.annotate(f"{1e3 * bulk:g} mm cells", (1e3 * x, 1e3 * y), fontsize=7,
                            xytext=(6, -10), textcoords="offset points")
        ax.axhline(20.5, color="r", ls=":", label="thesis: 20.5 mm (15 mm cells)")
        lim = 1.1e3 * max(c[:, 0].max(), 0.02)
        ax.plot([0.0, lim], [0.0, lim], color="0.6", lw=0.8, label="W = one outlet cell")
        ax.set_xlim(0.0, lim)
        ax.set_ylim(0.0, 1.2e3 * max(c[:, 3].max(), 0.0205))
        ax.set_xlabel("cell size at the outlet [mm]")
        ax.set_ylabel("W_cr [mm]")
        ax.set_title("the critical width follows the mesh at the outlet", fontsize=10)
        ax.legend(fontsize=7)
        ax.grid(alpha=0.3)
        res["outlet_cell_m"] = c[:, 0].tolist()
        res["_figures"].append(_save(fig, figs / "wcr_mesh.png"))
    return res


#: the searches with a tensile strength: (study, c_t in Pa, cells at the outlet in m, mu)
TENSILE_SEARCHES = (("wcr_24.4", 0.0, 0.015, 24.4), ("wcr_24.4_out7.5", 0.0, 0.0075, 24.4),
                    ("wcr_24.4_ct15_out7.5", 15.0, 0.0075, 24.4),
                    ("wcr_24.4_ct17_out7.5", 17.0, 0.0075, 24.4),
                    ("wcr_24.4_ct20_out7.5", 20.0, 0.0075, 24.4),
                    ("wcr_24.4_ct15_out5", 15.0, 0.005, 24.4),
                    ("wcr_24.4_ct15_out2.5", 15.0, 0.0025, 24.4),
                    ("wcr_24.4_ct19_out5", 19.0, 0.005, 24.4),
                    ("wcr_24.4_ct21_out5", 21.0, 0.005, 24.4),
                    ("wcr_30_ct21_out5", 21.0, 0.005, 30.0),
                    ("wcr_36_ct21_out5", 21.0, 0.005, 36.0),
                    ("wcr_24.4_ct25_out5", 25.0, 0.005, 24.4),
                    ("wcr_30_ct25_out5", 25.0, 0.005, 30.0),
                    ("wcr_36_ct25_out5", 25.0, 0.005, 36.0))


def _wcr_against_strength(ax, res: dict) -> None:
    """W_cr against c_t at mu = 24.4 deg, per outlet cell size, beside the thesis's 20.5 +-
    0.5 mm (Fig. 3.4); where the cells are no larger than every point's cohesive length
    c_t / (rho_0 g) and there are three strengths or more, the least-squares line and the
    strength at which it gives 20.5 mm (stored in ``res["wcr_against_c_t"]``)."""
    pts = {}
    for r in res.values():
        if r["mu_deg"] == 24.4 and r["tensile_strength_Pa"] > 0.0:
            pts.setdefault(r["outlet_cell_m"], []).append((r["tensile_strength_Pa"], r))
    ax.axhspan(20.0, 21.0, color="r", alpha=0.15, label="thesis 20.5 +- 0.5 mm")
    marks = {0.0075: "s", 0.005: "o", 0.0025: "^"}
    fits = {}
    for cell in sorted(pts, reverse=True):
        ps = sorted(pts[cell], key=lambda t: t[0])
        c = np.array([t[0] for t in ps])
        w = np.array([1e3 * t[1]["w_cr_m"] for t in ps])
        tol = np.array([1e3 * t[1]["tol_m"] for t in ps])
        line = ax.errorbar(c, w, yerr=tol, fmt=marks.get(cell, "d") + "-", ms=6, capsize=3,
                           label=f"dichotomy, {1e3 * cell:g} mm outlet cells")
        ext = [(t[0], 1e3 * t[1]["w_cr_extrapolated_m"]) for t in ps
               if t[1]["w_cr_extrapolated_m"] is not None]
        if ext:
            ax.plot(*zip(*ext, strict=True), marks.get(cell, "d"), mfc="none", ms=9,
                    color=line[0].get_color(), label=f"q_m-W line, {1e3 * cell:g} mm cells")
        resolved = cell <= min(t[1]["cohesive_length_m"] or 0.0 for t in ps)
        if c.size >= 3 and resolved:
            slope, icpt = np.polyfit(c, w, 1)
            cc = np.array([0.0, 1.05 * c.max()])
            ax.plot(cc, icpt + slope * cc, ":", color=line[0].get_color(),
                    label=f"line, {1e3 * cell:g} mm cells: 20.5 mm at "
                          f"{(20.5 - icpt) / slope:.1f} Pa")
            fits[f"{cell:g}"] = {"slope_mm_per_Pa": float(slope), "intercept_mm": float(icpt),
                                 "c_t_for_20.5_mm_Pa": float((20.5 - icpt) / slope),
                                 "points": len(c)}
    res["wcr_against_c_t"] = fits
    ax.set_xlabel("tensile strength c_t [Pa]")
    ax.set_ylabel("W_cr [mm]")
    ax.set_xlim(0.0, None)
    ax.set_ylim(0.0, None)
    ax.set_title("W_cr against the strength, mu = 24.4 deg (Fig. 3.4)", fontsize=9)
    ax.legend(fontsize=7, loc="upper left")
    ax.grid(alpha=0.3)


def _wcr_against_half_angle(out: Path, searches: list[dict]):
    """W_cr against the half angle (thesis Fig. 3.6b) per tensile strength on 5 mm outlet
    cells, beside the cohesionless searches on the thesis's mesh; None with fewer than two
    half angles for every strength."""
    series = {}
    for r in searches:
        if r["outlet_cell_m"] == 0.005 and r["tensile_strength_Pa"] > 0.0:
            series.setdefault(r["tensile_strength_Pa"], []).append(r)
    cohesionless = [(mu, _wcr(out, name)) for name, mu in
                    (("wcr_24.4", 24.4), ("wcr_30", 30.0), ("wcr_36", 36.0))]
    cohesionless = [(mu, s) for mu, s in cohesionless if s is not None]
    series = {c: sorted(v, key=lambda r: r["mu_deg"]) for c, v in series.items()
              if len({r["mu_deg"] for r in v}) >= 2}
    if not series:
        return None
    fig, ax = _fig()
    for c_t in sorted(series):
        v = series[c_t]
        mu = [r["mu_deg"] for r in v]
        line = ax.errorbar(mu, [1e3 * r["w_cr_m"] for r in v],
                           yerr=[1e3 * r["tol_m"] for r in v], fmt="o-", capsize=3,
                           label=f"c_t = {c_t:g} Pa, 5 mm outlet cells (dichotomy)")
        ext = [(r["mu_deg"], 1e3 * r["w_cr_extrapolated_m"]) for r in v
               if r["w_cr_extrapolated_m"] is not None]
        if ext:
            ax.plot(*zip(*ext, strict=True), "d", mfc="none", color=line[0].get_color(),
                    label=f"c_t = {c_t:g} Pa, q_m-W line")
    if cohesionless:
        ax.plot([mu for mu, _ in cohesionless], [1e3 * s["w_cr_m"] for _, s in cohesionless],
                "x--", color="0.4", label="cohesionless, the thesis's 15 mm mesh")
    ax.errorbar([24.4], [20.5], yerr=[0.5], fmt="*", ms=11, color="r", capsize=3,
                label="thesis, 24.4 deg (Fig. 3.4)")
    ax.set_xlabel("hopper half angle mu [deg]")
    ax.set_ylabel("W_cr [mm]")
    ax.set_ylim(0.0, None)
    ax.set_title("W_cr against the half angle (thesis Fig. 3.6b), phi_w = 8.5 deg", fontsize=9)
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    return fig


def _cohesive_length(folder: Path, c_t: float) -> float | None:
    """c_t / (rho_0 g) from the charging density of a search's first run (for a search
    written before ``biomassfe wcr`` recorded it)."""
    runs = sorted((folder / "runs").glob("*/summary.json"))
    if c_t <= 0.0 or not runs:
        return None
    return c_t / (json.loads(runs[0].read_text())["initial_density_kg_m3"] * 9.81)


def tensile_strength(out, figs):
    """W_cr with a tensile strength c_t (every run's verdict against W, per search) and what
    c_t does to the pilot hopper's rate (sweep ``tensile_strength``)."""
    res, rows = {}, []
    for name, c_t, cell, mu in TENSILE_SEARCHES:
        s = _wcr(out, name)
        if s is None:
            continue
        runs = [r for r in s["runs"] if r["status"] == "ok"]
        res[name] = {"tensile_strength_Pa": c_t, "outlet_cell_m": cell, "mu_deg": mu,
                     "w_cr_m": s["w_cr_m"],
                     "tol_m": s["w_cr_tolerance_m"], "widest_arching_m": max(
                         (r["width_m"] for r in runs if r["arching"]), default=None),
                     "w_cr_extrapolated_m": s["w_cr_extrapolated_m"],
                     "w_cr_extrapolated_stderr_m": s["w_cr_extrapolated_stderr_m"],
                     "cohesive_length_m": s.get("cohesive_length_m") or _cohesive_length(
                         out / name, c_t),
                     "runs": len(runs), "wall_s": s["wall_s"]}
        rows.append((f"c_t = {c_t:g} Pa, {1e3 * cell:g} mm cells"
                     + (f", mu = {mu:g}" if mu != 24.4 else ""), s, runs))
    cases = _ok(_cases(out / "tensile_strength"))
    series = {name: {c["_scenario"]["hopper"]["outlet_width"]: c["q_m_kg_s"]
                     for c in _ok(_cases(out / name))}
              for name in ("outlet_width", "outlet_width_air", "outlet_width_tensile",
                           "outlet_width_tensile_air", "outlet_width_tensile21",
                           "outlet_width_tensile21_air")}
    if not rows and not cases and not series["outlet_width_tensile"]:
        return None
    from matplotlib.figure import Figure

    fig = Figure(figsize=(18.5, 4.8), dpi=120)
    ax, bx, cx, dx = (fig.add_subplot(1, 4, k) for k in (1, 2, 3, 4))
    _wcr_against_strength(dx, res)
    for k, (_label, s, runs) in enumerate(rows):
        w = np.array([1e3 * r["width_m"] for r in runs])
        a = np.array([r["arching"] for r in runs])
        ax.plot(w[~a], np.full((~a).sum(), k), "o", mfc="none", color="tab:blue",
                label="flowed" if k == 0 else None)
        ax.plot(w[a], np.full(a.sum(), k), "x", color="tab:red",
                label="arched" if k == 0 else None)
        ax.plot([1e3 * s["w_cr_m"]] * 2, [k - 0.3, k + 0.3], "k-", lw=2,
                label="W_cr (dichotomy)" if k == 0 else None)
        if s["w_cr_extrapolated_m"] is not None:
            ax.plot(1e3 * s["w_cr_extrapolated_m"], k, "d", color="tab:green",
                    label="W_cr (q_m-W line)" if k == 0 else None)
    ax.axvline(20.5, color="r", ls=":", label="thesis 20.5 mm")
    ax.set_yticks(range(len(rows)), [r[0] for r in rows], fontsize=7)
    ax.set_xlabel("outlet width W [mm]")
    ax.set_xlim(0.0, 60.0)
    ax.set_ylim(-0.5, len(rows) + 1.2)  # room for the legend above the rows
    ax.set_title("arching: each run of each search (mu = 24.4 deg unless said)", fontsize=9)
    ax.legend(fontsize=7, loc="upper center", ncol=3)
    ax.grid(alpha=0.3)
    ww = np.linspace(0.02, 0.11, 100)
    _eq45_band(bx, ww)
    styles = {"outlet_width": ("bo", "dry, cohesionless (the thesis's model)"),
              "outlet_width_air": ("gs", "pore air, cohesionless"),
              "outlet_width_tensile": ("m^", "dry, c_t = 17 Pa"),
              "outlet_width_tensile_air": ("kv", "pore air, c_t = 17 Pa"),
              "outlet_width_tensile21": ("c<", "dry, c_t = 21 Pa (W_cr = 20.5 mm)"),
              "outlet_width_tensile21_air": ("r>", "pore air, c_t = 21 Pa")}
    for name, pts in series.items():
        if not pts:
            continue
        W = np.array(sorted(pts))
        q = np.array([pts[w] for w in W])
        bx.plot(1e3 * W, q, styles[name][0], label=styles[name][1])
        res[name] = {"W_m": W.tolist(), "q_m_kg_s": q.tolist(),
                     "over_eq_4_5": (q / _eq45(W, 30.0) - 1.0).tolist()}
    bx.set_xlabel("outlet width W [mm]")
    bx.set_ylabel("q_m [kg/s] (whole rig, L = 0.4 m)")
    bx.set_title("q_m against W, mu = 30 deg", fontsize=9)
    bx.legend(fontsize=7)
    bx.grid(alpha=0.3)
    if cases:
        ct = np.array([float(_get(c, "material.tensile_strength") or 0.0) for c in cases])
        q = np.array([c["q_m_kg_s"] for c in cases])
        ref = np.array([c["eq_4_5_kg_s"] for c in cases])
        order = np.argsort(ct)
        cx.plot(ct[order], q[order], "o-", label="this solver, W = 60 mm, 15 mm cells")
        mesh_cases = _ok(_cases(out / "mesh_tensile"))
        if mesh_cases:
            for c in mesh_cases:
                h = c["_scenario"]["hopper"]["cell_size"]
                cx.plot(_get(c, "material.tensile_strength"), c["q_m_kg_s"], "s", mfc="none",
                        label=f"c_t = 17 Pa, {1e3 * h:g} mm cells")
            res["mesh_tensile"] = {f"{c['_scenario']['hopper']['cell_size']:g}": c["q_m_kg_s"]
                                   for c in mesh_cases}
        cx.axhline(ref[0], color="r", label="Eq. 4.5")
        cx.axhspan(0.8 * ref[0], 1.2 * ref[0], color="r", alpha=0.12, label="Eq. 4.5 +-20 %")
        cx.set_xlabel("tensile strength c_t [Pa]")
        cx.set_ylabel("q_m [kg/s]")
        cx.set_ylim(0.0, 1.15 * max(q.max(), 1.2 * ref[0]))
        cx.set_title("the pilot hopper's rate (W = 60 mm)", fontsize=9)
        cx.legend(fontsize=7)
        cx.grid(alpha=0.3)
        res["pilot_q_m"] = {f"{c:g}": {"q_m_kg_s": float(v), "over_eq_4_5": float(v / r - 1.0)}
                            for c, v, r in zip(ct[order], q[order], ref[order], strict=True)}
    res["_figures"] = [_save(fig, figs / "wcr_tensile.png")]
    half = _wcr_against_half_angle(out, [res[n] for n, *_ in TENSILE_SEARCHES if n in res])
    if half is not None:
        res["_figures"].append(_save(half, figs / "wcr_half_angle.png"))
    return res


def pore_air(out, figs):
    """The studies with the air in the pores (biomassfe.solver.pore_air) beside the dry
    ones: q_m against W, its mesh convergence and W_cr at mu = 24.4 deg."""
    wet = {c["_scenario"]["hopper"]["outlet_width"]: c
           for c in _ok(_cases(out / "outlet_width_air"))}
    if not wet:
        return None
    dry = {c["_scenario"]["hopper"]["outlet_width"]: c for c in _ok(_cases(out / "outlet_width"))}
    W = np.array(sorted(wet))
    q = np.array([wet[w]["q_m_kg_s"] for w in W])
    ref = _eq45(W, 30.0)
    res = {"W_m": W.tolist(), "q_m_kg_s": q.tolist(), "ratio_to_eq_4_5": (q / ref).tolist(),
           "ratio_to_dry": [wet[w]["q_m_kg_s"] / dry[w]["q_m_kg_s"] if w in dry else None
                            for w in W],
           "wall_s": [wet[w]["wall_s"] for w in W],
           "wall_s_dry": [dry[w]["wall_s"] if w in dry else None for w in W]}
    fig, ax = _fig()
    ww = np.linspace(0.02, 0.11, 100)
    _eq45_band(ax, ww)
    if dry:
        Wd = np.array(sorted(dry))
        ax.plot(1e3 * Wd, [dry[w]["q_m_kg_s"] for w in Wd], "bo",
                label="dry (the thesis's model)")
    ax.plot(1e3 * W, q, "gs", label="with the pores' air (Darcy, Kozeny-Carman, d50 = 1 mm)")
    ax.set_xlabel("outlet width W [mm]")
    ax.set_ylabel("q_m [kg/s] (whole rig, L = 0.4 m)")
    ax.set_title("q_m against W with and without the pore air, mu = 30 deg")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    res["_figures"] = [_save(fig, figs / "pore_air.png")]
    mesh_cases = _ok(_cases(out / "mesh_air"))
    if mesh_cases:
        res["mesh"] = {f"{c['_scenario']['hopper']['cell_size']:g}": c["q_m_kg_s"]
                       for c in mesh_cases}
    s = _wcr(out, "wcr_24.4_air")
    if s is not None:
        res["w_cr_24.4_m"] = s["w_cr_m"]
        res["w_cr_24.4_tol_m"] = s["w_cr_tolerance_m"]
        res["w_cr_24.4_runs"] = len(s["runs"])
    return res


def _simple_shear_friction(normal_stress_Pa: float = 1e3) -> float:
    """The model's critical-state friction on the shear plane in plane-strain simple shear,
    atan(tau / sigma_n) at a shear strain of 1 [deg]: the angle a steadily flowing surface
    layer can stand at (phi_c = 47.3 deg is a triaxial angle)."""
    import constitutive
    from biomassfe.lab import programs
    from biomassfe.lab.driver import run_element

    model = constitutive.get("hypoplastic", "pine-as-ground")
    hist = run_element(model, programs.simple_shear(normal_stress_Pa, 1.0, e0=1.1))
    S = np.asarray(hist.stress)[-1]
    return float(np.degrees(np.arctan(abs(S[0, 1]) / abs(S[1, 1]))))


def _final_mesh(case: Path):
    with np.load(case / "checkpoint.npz", allow_pickle=True) as d:
        return d["points"], d["cells"], d["state_void_ratio"]


def silo(out, figs):
    f = out / "silo" / "summary.json"
    if not f.is_file():
        return None
    s = json.loads(f.read_text())
    if s.get("status") != "ok":
        return {"status": s.get("status"), "error": s.get("error")}
    # the same silo with 20 and 10 mm cells, where they ran
    meshes = {}
    for name, h in (("silo_h20", 0.02), ("silo", 0.015), ("silo_h10", 0.01)):
        g = out / name / "summary.json"
        if g.is_file() and json.loads(g.read_text()).get("status") == "ok":
            meshes[h] = (out / name, json.loads(g.read_text()))
    shear = _simple_shear_friction()
    from matplotlib.figure import Figure

    fig = Figure(figsize=(11.0, 4.2), dpi=120)
    ax, bx = fig.add_subplot(121), fig.add_subplot(122)
    for h, (case, c) in sorted(meshes.items()):
        t, m = _history(case)
        heap = (f"heap {c['heap_angle_deg']:.1f} deg" if c.get("heap_angle_deg") is not None
                else f"ended '{c['stop_reason']}', no heap measured")
        ax.plot(t, m, label=f"{1e3 * h:.0f} mm cells: q_m = {c['q_m_kg_s']:.2f} kg/s, {heap}")
    ax.set_xlabel("time since opening [s]")
    ax.set_ylabel("discharged mass m_t [kg]")
    ax.set_title("flat silo, W = 70 mm, 28 kg (thesis Fig. 3.3c)")
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    tp, x, x1, y1, y0 = _heap_panel(bx, out / "silo")
    fig.colorbar(tp, ax=bx, label="void ratio e")
    xx = np.array([0.5 * 0.07, x1])
    measured = ([(s["heap_angle_deg"], "k-", "measured")]
                if s.get("heap_angle_deg") is not None else [])
    for ang, style, what in measured + [(shear, "r--", "the model's simple-shear friction"),
                                        (47.3, "r:", "phi_c (triaxial), the thesis's heap")]:
        bx.plot(xx, y1 - (x1 - xx) * np.tan(np.radians(ang)), style, lw=1.2,
                label=f"{ang:.1f} deg: {what}")
    bx.set_xlim(0.0, float(x[:, 0].max()) * 1.02)
    bx.set_ylim(y0 - 0.01, y0 + 0.3)
    bx.set_aspect("equal")
    bx.set_xlabel("x [m] (right half; the outlet edge at 35 mm)")
    bx.set_ylabel("y [m]")
    bx.set_title("the residual heap at the end (15 mm cells)")
    bx.legend(fontsize=7, loc="upper left")
    # the 15 mm silo with a tensile strength (silo_ct<c_t>), where they ran
    strengths, finals = {}, [(0.0, out / "silo", s)]
    for g in sorted(out.glob("silo_ct*/summary.json")):
        c = json.loads(g.read_text())
        sc = _resolved(g.parent)
        c_t = sc.get("material", {}).get("tensile_strength", 0.0)
        h = sc.get("hopper", {}).get("cell_size")
        if c.get("status") == "ok":
            strengths[g.parent.name] = {
                "tensile_strength_Pa": c_t, "cell_size_m": h,
                "heap_angle_deg": c.get("heap_angle_deg"), "q_m_kg_s": c["q_m_kg_s"],
                "discharged_kg": c["discharged_kg"], "stop_reason": c["stop_reason"],
                "wall_s": c["wall_s"]}
            if h == 0.015:  # the figure: the silo's own mesh
                finals.append((c_t, g.parent, c))
    figures = [_save(fig, figs / "silo.png")]
    if len(finals) > 1:
        figures.append(_silo_heaps(sorted(finals, key=lambda f: f[0]),
                                   figs / "silo_tensile.png"))
    return {"q_m_kg_s": s["q_m_kg_s"], "stages_kg_s": s["q_m_stages_kg_s"],
            "with_tensile_strength": strengths,
            "heap_angle_deg": s.get("heap_angle_deg"), "stop_reason": s["stop_reason"],
            "discharged_kg": s["discharged_kg"], "charge_kg": s["charge_kg"],
            "simple_shear_friction_deg": shear,
            "mesh": {f"{1e3 * h:.0f} mm": {"q_m_kg_s": c["q_m_kg_s"],
                                            "heap_angle_deg": c.get("heap_angle_deg"),
                                            "stop_reason": c["stop_reason"],
                                            "cells": c["cells"], "wall_s": c["wall_s"]}
                     for h, (_, c) in sorted(meshes.items())},
            "_figures": figures}


def _heap_panel(ax, case: Path):
    """A silo run's final cells coloured by void ratio on ``ax``; returns the mappable, the
    points, and where a heap line starts: the top of the heap at the bin wall (x1, y1), and
    the floor y0."""
    x, cells, e = _final_mesh(case)
    tp = ax.tripcolor(x[:, 0], x[:, 1], cells, facecolors=e, cmap="viridis", vmin=0.4,
                      vmax=1.4, edgecolors="k", linewidth=0.1)
    x1 = float(x[:, 0].max())
    y1 = float(x[x[:, 0] > x1 - 0.01, 1].max())
    return tp, x, x1, y1, float(x[:, 1].min())


def _silo_heaps(finals, path: Path) -> Path:
    """The final states of the 15 mm silo without and with a tensile strength, each with the
    line its heap angle was fitted as, drawn from the top of the heap at the bin wall."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(4.0 * len(finals), 4.0), dpi=110)
    for i, (c_t, case, c) in enumerate(finals):
        ax = fig.add_subplot(1, len(finals), i + 1)
        _, _, x1, y1, y0 = _heap_panel(ax, case)
        xx = np.array([0.035, x1])
        ang = c.get("heap_angle_deg")
        if ang is not None:
            ax.plot(xx, y1 - (x1 - xx) * np.tan(np.radians(ang)), "r-", lw=1.2,
                    label=f"fitted {ang:.1f} deg")
            ax.legend(fontsize=7, loc="upper left")
        ax.set_ylim(y0 - 0.01, y0 + 0.32)
        ax.set_aspect("equal")
        ax.set_xlabel("x [m]")
        ax.set_title(f"c_t = {c_t:g} Pa: {c['discharged_kg']:.1f} of {c['charge_kg']:.0f} kg out",
                     fontsize=9)
    fig.suptitle("the flat silo's residual heap, 15 mm cells (colour: void ratio; thesis: "
                 "near phi_c = 47.3 deg)", fontsize=9)
    return _save(fig, path)


def _curves(out, figs, name, key, label, title, fname):
    cases = _ok(_cases(out / name))
    if not cases:
        return None
    fig, ax = _fig()
    res = {}
    for c in sorted(cases, key=lambda c: _get(c, key)):
        t, m = _history(c["_folder"])
        v = _get(c, key)
        ax.plot(t, m, label=f"{label} = {v:g}: {c['q_m_kg_s']:.2f} kg/s")
        res[f"{v:g}"] = {"q_m_kg_s": c["q_m_kg_s"], "q_m_std_kg_s": c["q_m_std_kg_s"],
                         "stages_kg_s": c["q_m_stages_kg_s"]}
    ax.set_xlabel("time since opening [s]")
    ax.set_ylabel("discharged mass m_t [kg]")
    ax.set_title(title)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    res["_figures"] = [_save(fig, figs / fname)]
    return res


def _get(case, dotted):
    table, k = dotted.split(".")
    return case["_scenario"][table][k]


def packing(out, figs):
    return _curves(out, figs, "packing", "hopper.initial_density", "rho_i [kg/m3]",
                   "30 kg charge, mu = 30 deg, W = 60 mm (thesis Fig. 3.7a)", "packing.png")


def fill_mass(out, figs):
    return _curves(out, figs, "fill_mass", "hopper.fill_mass", "M [kg]",
                   "mu = 24.4 deg, W = 70 mm (thesis Fig. 3.9a)", "fill_mass.png")


def _stage_rates(c) -> dict:
    """The rate while the bin still holds material and after it has run down into the hopper
    (thesis sec. 3.4.5: the first stage ends when the top surface reaches the hopper-bin
    junction). The split is by mass: the bin holds M - M_h, with M_h the hopper part's
    cross-section at the charging density times the depth (``meshes.hopper_area``); the
    settled charge is denser, so the bin empties a little earlier, and the first stage is fitted
    up to 0.8 (M - M_h) discharged, the second from M - M_h + 0.05 M to the steady window's
    end, each only where it lasts 0.5 s."""
    from meshes.hopper import hopper_area

    h = c["_scenario"]["hopper"]
    mu, W, B = h["half_angle_deg"], h["outlet_width"], h["bin_width"]
    L = h["axial_length"]
    yb = 0.5 * B / np.tan(np.radians(mu))
    m_hop = c["initial_density_kg_m3"] * hopper_area(mu, W, B, yb) * L
    M = c["charge_kg"]
    t, m = _history(c["_folder"])
    t0, t1 = c["q_m_window_s"]
    m_bin = M - m_hop

    def fit(sel):
        if np.count_nonzero(sel) < 5 or np.ptp(t[sel]) < 0.5:
            return None, None
        return float(np.polyfit(t[sel], m[sel], 1)[0]), [float(t[sel][0]), float(t[sel][-1])]

    live = (t >= t0) & (t <= t1)
    q1, w1 = fit(live & (m <= 0.8 * m_bin)) if m_bin > 0.0 else (None, None)
    q2, w2 = fit(live & (m >= max(m_bin, 0.0) + 0.05 * M))
    return {"W_m": W, "M_kg": M, "hopper_part_kg": round(m_hop, 2), "bin_kg": round(m_bin, 2),
            "q_m_kg_s": c["q_m_kg_s"], "first_stage_kg_s": q1, "first_stage_window_s": w1,
            "second_stage_kg_s": q2, "second_stage_window_s": w2}


def fill_mass_stages(out, figs):
    """Fig. 3.9b-c: the two stages' rates against the charged mass, at every width run."""
    cases = _ok(_cases(out / "fill_mass")) + _ok(_cases(out / "fill_mass_widths"))
    if not cases:
        return None
    rows = sorted((_stage_rates(c) for c in cases), key=lambda r: (r["W_m"], r["M_kg"]))
    fig, ax = _fig()
    for i, W in enumerate(sorted({r["W_m"] for r in rows})):
        sub = [r for r in rows if r["W_m"] == W]
        colour = f"C{i}"
        for key, style, name in (("first_stage_kg_s", "o-", "1st stage"),
                                 ("second_stage_kg_s", "s--", "2nd stage")):
            pts = [(r["M_kg"], r[key]) for r in sub if r[key] is not None]
            if pts:
                ax.plot(*np.array(pts).T, style, color=colour, mfc="none" if "2nd" in name
                        else colour, label=f"W = {1e3 * W:g} mm, {name}")
    ax.set_xlabel("charged mass M [kg]")
    ax.set_ylabel("q_m [kg/s]")
    ax.set_title("the two stages against the charge, mu = 24.4 deg (thesis Fig. 3.9b-c:\n"
                 "the 1st falls with M at every W, the 2nd stages overlap)", fontsize=9)
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    return {"rows": rows, "_figures": [_save(fig, figs / "fill_mass_stages.png")]}


def particle_density(out, figs):
    cases = _ok(_cases(out / "particle_density"))
    if not cases:
        return None
    fig, ax = _fig()
    res = {}
    for params in sorted({c["params"] for c in cases}):
        cs = sorted([c for c in cases if c["params"] == params],
                    key=lambda c: _get(c, "hopper.outlet_width"))
        W = np.array([_get(c, "hopper.outlet_width") for c in cs])
        q = np.array([c["q_m_kg_s"] for c in cs])
        ax.plot(1e3 * W, q, "o-", label=params)
        res[params] = {"W_m": W.tolist(), "q_m_kg_s": q.tolist()}
    ax.set_xlabel("outlet width W [mm]")
    ax.set_ylabel("q_m [kg/s]")
    ax.set_title("particle-density sets of Table 3.1, mu = 30 deg (thesis Fig. 3.8a)")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    res["_figures"] = [_save(fig, figs / "particle_density.png")]
    return res


def mfi_chart(out, figs):
    cases = _ok(_cases(out / "mfi_chart"))
    cases = [c for c in cases if c.get("mfi") is not None]
    if len(cases) < 3:
        return None
    from biomassfe.scenarios import plots

    mu = np.array([_get(c, "hopper.half_angle_deg") for c in cases])
    pw = np.array([_get(c, "hopper.wall_friction_deg") for c in cases])
    mfi = np.array([c["mfi"] for c in cases])
    p = plots.plot_chart(pw, mu, mfi, figs / "mfi_chart.png", xlabel="wall friction phi_w "
                         "[deg]", ylabel="half angle mu [deg]", level=0.3,
                         cbar_label="MFI [-]", title="mass flow index, W = 60 mm "
                         "(thesis Fig. 4.4b)")
    return {"points": [{"mu_deg": a, "phi_w_deg": b, "mfi": c} for a, b, c in
                       zip(mu.tolist(), pw.tolist(), mfi.tolist(), strict=True)],
            "_figures": [p]}


def wcr_chart(out, figs):
    pts = {}
    for d in sorted(out.glob("wcr_chart_mu*")):
        s = _wcr(out, d.name)
        if s is None:
            continue
        mu = float(d.name.split("_mu")[1].split("_")[0])
        pw = float(d.name.split("_phiw")[1])
        pts[(mu, pw)] = s["w_cr_m"]
    # the searches of section 4 are the chart's points at phi_w = 8.5 deg (the same scenario,
    # to +-0.5 mm instead of +-1 mm): used where the chart has no search of its own there
    for name, mu in (("wcr_24.4", 24.4), ("wcr_30", 30.0), ("wcr_36", 36.0)):
        s = _wcr(out, name)
        if s is not None and (mu, 8.5) not in pts:
            pts[(mu, 8.5)] = s["w_cr_m"]
    pts = [(m, w, c) for (m, w), c in sorted(pts.items())]
    if len(pts) < 3:
        return None if not pts else {"points": pts}
    from biomassfe.scenarios import plots

    a = np.array(pts)
    p = plots.plot_chart(a[:, 1], a[:, 0], 1e3 * a[:, 2], figs / "wcr_chart.png",
                         xlabel="wall friction phi_w [deg]", ylabel="half angle mu [deg]",
                         cbar_label="W_cr [mm]", title="critical outlet width (thesis "
                         "Fig. 4.5b)")
    return {"points": [{"mu_deg": m, "phi_w_deg": w, "w_cr_m": c} for m, w, c in pts],
            "_figures": [p]}


def wcr_chart_tensile(out, figs):
    # the chart again with c_t = 25 Pa on 5 mm outlet cells (section 4b), where W_cr has a
    # length; at phi_w = 8.5 deg the section-4b searches to +-0.5 mm are its points
    pts = {}
    for d in sorted(out.glob("wcr_chart_ct25_mu*")):
        s = _wcr(out, d.name)
        if s is not None:
            mu = float(d.name.split("_mu")[1].split("_")[0])
            pts[(mu, float(d.name.split("_phiw")[1]))] = s
    for mu in (24.4, 30.0, 36.0):
        s = _wcr(out, f"wcr_{mu:g}_ct25_out5")
        if s is not None and (mu, 8.5) not in pts:
            pts[(mu, 8.5)] = s
    if not pts:
        return None
    rows = [{"mu_deg": m, "phi_w_deg": w, "w_cr_m": s["w_cr_m"],
             "w_cr_tolerance_m": s["w_cr_tolerance_m"],
             "widest_arching_m": s.get("widest_arching_m"), "monotonic": s.get("monotonic"),
             "w_cr_extrapolated_m": s.get("w_cr_extrapolated_m"),
             "runs": len(s.get("runs", [])), "wall_s": s.get("wall_s")}
            for (m, w), s in sorted(pts.items())]
    # the strength as the searches recorded it (every point of the chart has the same one)
    res = {"tensile_strength_Pa": sorted({s.get("tensile_strength_Pa") for s in pts.values()},
                                         key=str),
           "points": rows}
    if len(rows) >= 3:
        from biomassfe.scenarios import plots

        a = np.array([[r["mu_deg"], r["phi_w_deg"], r["w_cr_m"]] for r in rows])
        res["_figures"] = [plots.plot_chart(
            a[:, 1], a[:, 0], 1e3 * a[:, 2], figs / "wcr_chart_tensile.png",
            xlabel="wall friction phi_w [deg]", ylabel="half angle mu [deg]",
            cbar_label="W_cr [mm]", title="critical outlet width, c_t = 25 Pa, 5 mm outlet "
            "cells (thesis Fig. 4.5b)")]
    return res


def throughput(out, figs):
    from biomassfe.scenarios.design import fit_throughput

    # Eq. 4.2 is a law of flowing discharge: arched runs are left out (and listed); a run that
    # two sweeps share (the same mu, W, phi_c) counts once
    pts, arched, seen = [], [], set()
    for name in ("throughput", "friction_angle", "outlet_width"):
        for c in _ok(_cases(out / name)):
            sc = c["_scenario"]
            mat = sc["material"]
            p = {"W": sc["hopper"]["outlet_width"], "L": sc["hopper"]["axial_length"],
                 "mu_deg": sc["hopper"]["half_angle_deg"], "phi_c_deg": mat.get("phi_c", 47.3),
                 "rho_p": 430.0, "d50": mat.get("d50", 1e-3), "q": c["q_m_kg_s"]}
            key = (p["mu_deg"], p["W"], p["phi_c_deg"])
            if key in seen:
                continue
            seen.add(key)
            (arched if c.get("arching") else pts).append(p)
    if len(pts) < 4:
        return None
    free = ["a"]
    fixed = {}
    for coef, key, thesis_value in (("b", "mu_deg", -0.55), ("c", "phi_c_deg", -0.43)):
        if len({p[key] for p in pts}) > 1:
            free.append(coef)
        else:  # one value for every point: confounded with a, kept at the thesis's
            fixed[coef] = thesis_value
    fit = fit_throughput(pts, fit=tuple(free), fixed=fixed or None)
    thesis = fit_throughput(pts, fit=())
    fig, ax = _fig()
    q = np.array([p["q"] for p in pts])
    cols = {k: np.array([p[k] for p in pts], float) for k in pts[0] if k != "q"}
    args = {"L": cols["L"], "mu_deg": cols["mu_deg"], "phi_c_deg": cols["phi_c_deg"],
            "rho_p": cols["rho_p"], "d50": cols["d50"]}
    q45 = _throughput_at(cols["W"], args)
    qfit = _throughput_at(cols["W"], args, a=fit.a, b=fit.b, c=fit.c)
    ax.plot(q45, q, "rx", label=f"Eq. 4.5 (thesis a, b, c): MAPE {thesis.mape:.0f} %")
    ax.plot(qfit, q, "bo", mfc="none",
            label=f"Eq. 4.2 refit: a = {fit.a:.3f}, b = {fit.b:.2f}, c = {fit.c:.2f}")
    lim = [0, 1.1 * q.max()]
    ax.plot(lim, lim, "k-", lw=0.8)
    ax.set_xlabel("predicted q_m [kg/s]")
    ax.set_ylabel("simulated q_m [kg/s]")
    ax.set_title(f"throughput, {len(pts)} runs (thesis Eq. 4.2 / 4.5, Fig. 4.6)")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    return {"n": len(pts), "fitted": free, "fixed": fixed, "a": fit.a, "b": fit.b, "c": fit.c,
            "a_stderr": fit.a_stderr, "b_stderr": fit.b_stderr, "c_stderr": fit.c_stderr,
            "rmse_kg_s": fit.rmse, "mape_percent": fit.mape, "r2": fit.r2,
            "eq_4_5_mape_percent": thesis.mape, "eq_4_5_rmse_kg_s": thesis.rmse,
            "points": pts, "arched_left_out": arched,
            "_figures": [_save(fig, figs / "throughput_fit.png")]}


def _throughput_at(W, args, **coef):
    from biomassfe.scenarios.design import throughput

    return np.array([throughput(w, L=l, mu_deg=m, phi_c_deg=p, rho_p=r, d50=d, **coef)
                     for w, l, m, p, r, d in zip(W, args["L"], args["mu_deg"],
                                                 args["phi_c_deg"], args["rho_p"], args["d50"],
                                                 strict=True)])


def moisture(out, figs):
    # the 28 kg sweep and, where run, the ensemble of charges 0.7-1.4 % off it: every draw a
    # point, the mean over the draws of each set with its standard error
    cases = _ok(_cases(out / "moisture")) + _ok(_cases(out / "moisture_ensemble"))
    if not cases:
        return None
    cases = sorted(cases, key=lambda c: c["moisture_content"])
    mc = np.array([c["moisture_content"] for c in cases])
    q = np.array([c["q_m_kg_s"] for c in cases])
    qs = np.array([c["effective_solid_q_m_kg_s"] for c in cases])
    qv = np.array([c.get("q_V_m3_s", np.nan) for c in cases], dtype=float)
    charge = [_get(c, "hopper.fill_mass") for c in cases]
    sets = np.unique(mc)
    stats = {}
    for key, v in (("q_m_kg_s", q), ("effective_solid_q_m_kg_s", qs), ("q_V_m3_s", qv)):
        mean = [float(v[mc == m].mean()) for m in sets]
        n = [int((mc == m).sum()) for m in sets]
        se = [float(v[mc == m].std(ddof=1) / np.sqrt(k)) if k > 1 else None
              for m, k in zip(sets, n, strict=True)]
        stats[key] = {"mean": mean, "stderr": se, "draws": n}
    fig, ax = _fig()
    for key, v, style, label in (
            ("q_m_kg_s", q, "bo", "total q_m"),
            ("effective_solid_q_m_kg_s", qs, "gs", "effective solid flux q_m / (1 + MC) "
             "(Eq. 6.3)")):
        ax.plot(100 * mc, v, style, ms=3, alpha=0.45)
        st = stats[key]
        err = [e if e is not None else 0.0 for e in st["stderr"]]
        lo, hi = min(st["draws"]), max(st["draws"])
        n = f"{lo}" if lo == hi else f"{lo}-{hi}"
        ax.errorbar(100 * sets, st["mean"], yerr=err, fmt=style + "-", capsize=3,
                    label=f"{label}:\nmean of {n} draws (charges {min(charge):g}-"
                    f"{max(charge):g} kg) +- s.e.")
    ax.axvline(30, color="k", ls=":", label="fibre saturation point (30 %)")
    ax.set_xlabel("moisture content [%]")
    ax.set_ylabel("q_m [kg/s]")
    ax.set_title("mu = 45 deg, W = 60 mm, no-slip walls (thesis Fig. 6.6c-d)")
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    base = sorted(_ok(_cases(out / "moisture")), key=lambda c: c["moisture_content"])
    return {"moisture_content": [float(m) for m in sets],
            "mean": stats,
            "draws": [{"moisture_content": c["moisture_content"],
                       "fill_mass_kg": m,
                       "q_m_kg_s": c["q_m_kg_s"],
                       "effective_solid_q_m_kg_s": c["effective_solid_q_m_kg_s"],
                       "q_V_m3_s": c.get("q_V_m3_s")}
                      for c, m in zip(cases, charge, strict=True)],
            "charge_28kg": {"q_m_kg_s": [c["q_m_kg_s"] for c in base],
                            "effective_solid_q_m_kg_s": [c["effective_solid_q_m_kg_s"]
                                                         for c in base],
                            "q_V_m3_s": [c.get("q_V_m3_s") for c in base],
                            "effective_solid_q_V_m3_s": [c.get("effective_solid_q_V_m3_s")
                                                         for c in base]},
            "_figures": [_save(fig, figs / "moisture.png")]}


SECTIONS = [
    ("outlet_width", outlet_width), ("mesh", mesh), ("mohr_coulomb", mohr_coulomb),
    ("wall_friction", wall_friction), ("numerics", numerics),
    ("critical_width", critical_width), ("silo", silo), ("packing", packing),
    ("fill_mass", fill_mass), ("fill_mass_stages", fill_mass_stages),
    ("particle_density", particle_density),
    ("mfi_chart", mfi_chart), ("wcr_chart", wcr_chart),
    ("wcr_chart_tensile", wcr_chart_tensile), ("throughput", throughput),
    ("moisture", moisture), ("pore_air", pore_air), ("tensile_strength", tensile_strength),
]


