"""Figures and numbers of the inclined-plane sweeps (thesis chapter 5) for docs/inclined_plane.md.

Reads the sweep folders that ``biomassfe sweep`` wrote for the two models and the I_0 study:

    cd demos/scenarios
    mpirun -n 2 biomassfe sweep sweep_inclined_plane.toml --out ../../runs/ramp_sweep_full
    mpirun -n 2 biomassfe sweep sweep_inclined_plane_dp.toml --out ../../runs/ramp_dp_full
    mpirun -n 2 biomassfe sweep sweep_inclined_plane_dp_i0.toml --out ../../runs/ramp_dp_i0
    E=sweep_inclined_plane_34_ensemble
    mpirun -n 2 biomassfe sweep $E.toml --out ../../runs/ramp_34_ensemble
    mpirun -n 2 biomassfe sweep ${E}_dp.toml --out ../../runs/ramp_34_ensemble_dp
    cd ../.. && .venv/bin/python demos/ramp_report.py

and draws, beside what the thesis states (its plotted points are not published as data):

* ``ramp_models_h_stop.png``: the stopping thickness along the ramp for each angle, the mean
  over the gate openings with their range as bars (Fig. 5.5a), and h_stop at the middle
  against the angle (Fig. 5.6c), both models;
* ``ramp_froude.png``: Fr against h_std / h_stop with a least-squares line per model, beside
  the thesis's DP-mu(I) slope 0.214 (Fig. 5.7a), over the runs whose deposit at the middle
  is at least half a cell thick (a thinner one is not resolved);
* ``ramp_dp_i0.png``: DP-mu(I) with I_0 from the low to the high end of Table 5.2's range
  (Fig. 5.8): h_stop and the top velocity against the angle;
* ``ramp_34_ensemble.png``: the 34 deg case at each gate opening run with the charge 0.1 %
  apart (``sweep_inclined_plane_34_ensemble*.toml``): every draw's h_stop and h_std at the
  middle, their mean and spread, both models.
* ``ramp_omega.png``: the deposit's surface angle omega against the ramp's angle (Fig. 5.6d),
  every stopped case of the grids and ensembles, beside the thesis's ~44 deg (the pine's
  angle of repose, sec. 5.3.4). Runs whose summary predates the measure of the deposit's
  surface (``omega_downhill_half_deg`` absent) are measured again, with the same function,
  on their last checkpoint, where that checkpoint's deposit is the final one (its thickness
  at the six layers within a quarter of a cell of the summary's h_stop).
* With ``--gb-tensile`` (``sweep_inclined_plane_tensile.toml``) the G-B grid with a tensile
  strength is a third model in the figures above; with ``--tensile-scan`` (one or more of
  ``sweep_inclined_plane_tensile_scan.toml``, ``sweep_inclined_plane_tensile_low.toml``,
  at one gate) ``ramp_omega_tensile.png`` draws omega
  against c_t at the scan's gate opening, with the grids' runs at that gate.
* With ``--gb-tensile-beside`` (``sweep_inclined_plane_tensile4.toml``) that grid is drawn
  beside the cohesionless G-B grid in ``ramp_ct<c_t>_h_stop.png``, ``_froude.png`` and
  ``_omega.png``, the figures above for the two alone; ``--dp-tensile-beside``
  (``sweep_inclined_plane_dp_tensile4.toml``) likewise for DP-mu(I), ``ramp_dp_ct<c_t>_*.png``.
* With ``--side-walls`` (``sweep_inclined_plane_side_walls.toml``) ``ramp_side_walls.png``
  draws the deposit, omega, h_stop and the mass past the ramp's end against the side walls'
  drag 2 tan(phi_s) / B.

A case that failed or did not stop is left out of a figure and listed; nothing is filled in.
The numbers go to stdout as JSON.
"""

from __future__ import annotations

import argparse
import csv
import json
import tomllib
from pathlib import Path

import numpy as np

#: thesis sec. 5.3.5: slope of Fr against h_std / h_stop for DP-mu(I) (Fig. 5.7a)
THESIS_SLOPE = 0.214
MIDDLE = 0.61


def _float(v):
    try:
        x = float(v)
    except (TypeError, ValueError):
        return None
    return x if np.isfinite(x) else None


def cases(folder: Path) -> list[dict]:
    """Every case of a sweep folder: its table row, with the summary's profiles where it ran."""
    table = folder / "table.csv"
    if not table.is_file():
        return []
    out = []
    with table.open() as f:
        for row in csv.DictReader(f):
            s = folder / "cases" / row["case"] / "summary.json"
            summary = json.loads(s.read_text()) if s.is_file() else {}
            resolved = folder / "cases" / row["case"] / "scenario.toml"
            ramp = tomllib.loads(resolved.read_text())["ramp"] if resolved.is_file() else {}
            cell = ramp.get("cell_size")
            # the angle is a grid key of the grids, a fixed one of the ensembles
            theta = row.get("ramp.angle_deg") or ramp.get("angle_deg")
            out.append({"row": row, "summary": summary, "folder": folder / "cases" / row["case"],
                        "theta": float(theta),
                        # likewise the gate
                        "h0": _float(row.get("ramp.gate_opening_m") or ramp.get("gate_opening_m")),
                        "I_0": _float(row.get("material.I_0")),
                        "cell_size": cell,
                        "ok": row["status"] == "ok",
                        "stopped": row["status"] == "ok"
                        and row["stop_reason"] in ("stopped", "empty")})
    return out


def _value(c, key):
    return _float(c["row"].get(key))


def left_out(cs) -> list[str]:
    """The cases a figure cannot use, with why."""
    out = []
    for c in cs:
        if not c["ok"]:
            status = c["row"].get("status", "failed")
            why = c["row"].get("error", "")[:90]
            out.append(f"{c['row']['case']}: {status}" + (f" ({why})" if why else ""))
        elif not c["stopped"]:
            out.append(f"{c['row']['case']}: not stopped by the end of the run")
    return out


def resolved_deposit(c) -> bool:
    """A stopped case whose deposit at the middle is at least half a cell thick: a thinner
    h_stop is below what the mesh resolves, and h_std / h_stop from it is noise."""
    h = _value(c, "h_stop_m")
    return (c["stopped"] and h is not None and c["cell_size"] is not None
            and h >= 0.5 * c["cell_size"])


def froude_fit(cs) -> dict | None:
    """Least squares Fr = beta h_std / h_stop + gamma over the cases with a resolved
    deposit (:func:`resolved_deposit`)."""
    pts = [(_value(c, "h_std_over_h_stop"), _value(c, "froude")) for c in cs
           if resolved_deposit(c)]
    pts = [(x, y) for x, y in pts if x is not None and y is not None]
    if len(pts) < 4:  # a line through three points says nothing of its shape
        return {"points": len(pts), "slope": None, "intercept": None, "r": None}
    x, y = np.array(pts).T
    A = np.stack([x, np.ones_like(x)], axis=1)
    (beta, gamma), *_ = np.linalg.lstsq(A, y, rcond=None)
    r = float(np.corrcoef(x, y)[0, 1]) if np.std(x) > 0 and np.std(y) > 0 else None
    return {"points": len(pts), "slope": float(beta), "intercept": float(gamma), "r": r,
            "x_range": [float(x.min()), float(x.max())]}


def _empty(c) -> bool:
    """The run ended with less than 1 % of the material on the rig: no deposit, h_stop = 0."""
    return c["ok"] and c["row"]["stop_reason"] == "empty"


def by_angle(cs, key):
    """{theta: (mean, min, max, n)} of ``key`` over the stopped cases (h0 varies); an empty
    rig has h_stop = 0."""
    out = {}
    for th in sorted({c["theta"] for c in cs}):
        v = [0.0 if key == "h_stop_m" and _empty(c) else _value(c, key)
             for c in cs if c["theta"] == th and c["stopped"]]
        v = [x for x in v if x is not None]
        if v:
            out[th] = (float(np.mean(v)), float(min(v)), float(max(v)), len(v))
    return out


def profiles(cs):
    """{theta: (x, mean, min, max)} of the h_stop profiles over the stopped cases."""
    out = {}
    for th in sorted({c["theta"] for c in cs}):
        rows = [[0.0] * 6 if _empty(c) else c["summary"].get("h_stop_profile_m") for c in cs
                if c["theta"] == th and c["stopped"]]
        rows = [r for r in rows if r]
        if rows:
            x = np.asarray(cs[0]["summary"].get("layers_m") or np.linspace(0, 1.22, 6))
            a = np.array(rows, dtype=float)
            out[th] = (x, a.mean(0), a.min(0), a.max(0))
    return out


#: the pine's angle of repose, which the thesis's omega equals (sec. 5.3.4, 6.3.3)
THESIS_OMEGA = 44.0
#: the label of a G-B grid run with a tensile strength whose summaries do not name it
TENSILE = "G-B, with a tensile strength"


def omega(c) -> tuple[float | None, str]:
    """omega of a stopped case [deg] close to the ramp's end, and where it came from."""
    s = c["summary"]
    if not c["stopped"] or c["row"].get("stop_reason") != "stopped":
        return None, "not stopped"
    if "omega_downhill_half_deg" in s:
        return s.get("omega_deg"), "summary"
    from biomassfe.scenarios.ramp import END_SPAN, deposit_surface_angle

    folder = c["folder"]
    ck = folder / "checkpoint.npz"
    if not ck.is_file() or not s.get("h_stop_profile_m"):
        return None, "no checkpoint"
    with np.load(ck, allow_pickle=True) as z:
        meta = json.loads(str(z["meta"]))
        pts = z["points"][np.unique(z["cells"])]
    p = meta["params"]
    ss = pts @ np.array([p["tangent_x"], p["tangent_y"]])
    nn = pts @ np.array([p["normal_x"], p["normal_y"]])
    cell, L = c["cell_size"], p["ramp_length"]
    # the checkpoint is the last one written (up to run.checkpoint_every before the end):
    # use it only where its deposit is the final one
    layers = np.linspace(0.0, L, len(s["h_stop_profile_m"]))
    thick = [max(0.0, nn[np.abs(ss - x) <= 0.5 * cell].max(initial=0.0)) for x in layers]
    if np.max(np.abs(np.array(thick) - np.array(s["h_stop_profile_m"]))) > 0.25 * cell:
        return None, "checkpoint before the deposit came to rest"
    return deposit_surface_angle(ss, nn, c["theta"], L, cell, END_SPAN * L), "checkpoint"


def fig_omega(groups: dict, path: Path) -> None:
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6.4, 4.6), dpi=110)
    ax = fig.add_subplot(111)
    styles = {"G-B hypoplastic": ("^", "tab:blue"), "DP-mu(I)": ("o", "tab:orange")}
    for name, pts in groups.items():
        if not pts:
            continue
        marker, colour = styles.get(name, ("s", "tab:green"))
        th, om = np.array(pts).T
        jitter = {"G-B hypoplastic": -0.25, "DP-mu(I)": 0.25}.get(name, 0.0)
        ax.plot(th + jitter, om, marker, color=colour, mfc="none", label=name)
    ax.axhline(THESIS_OMEGA, color="k", lw=1.0, label="thesis: ~44 deg at every angle")
    lim = np.array([28.0, 41.0])
    ax.plot(lim, lim, ":", color="0.5", lw=0.8, label="omega = theta (the ramp's own angle)")
    ax.set_xlim(*lim)
    top = max([THESIS_OMEGA] + [o for pts in groups.values() for _, o in pts])
    ax.set_ylim(lim[0] - 2.0, top + 2.0)
    ax.set_xlabel("ramp angle theta [deg]")
    ax.set_ylabel("omega [deg]")
    ax.set_title("surface angle after stopping, close to the ramp's end\n(thesis Fig. 5.6d; "
                 "each point one run)", fontsize=9)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)


def _tensile_strength(c) -> float:
    f = c["folder"] / "scenario.toml"
    return float(tomllib.loads(f.read_text())["material"].get("tensile_strength", 0.0))


def tensile_scan(scan: list, models: dict, more_gb: list) -> list[dict]:
    """omega and h_stop of the stopped G-B runs at the scan's gate opening, by (theta, c_t):
    the scan's runs, and the grids' (c_t = 0 and the tensile grid) at the same gate."""
    # the gate is a fixed key of the scan, not a grid key: read it from a case
    f = scan[0]["folder"] / "scenario.toml"
    h0 = float(tomllib.loads(f.read_text())["ramp"]["gate_opening_m"])
    pool = [dict(c, h0=h0) for c in scan]
    pool += [c for k, cs in models.items() if k.startswith("G-B") for c in cs]
    pool += [c for folder in more_gb for c in cases(folder)]
    rows = {}
    for c in pool:
        if c["h0"] is None or abs(c["h0"] - h0) > 1e-9:
            continue
        if (c["folder"] / "scenario.toml").is_file() and _side_walls(c)[0] > 0.0:
            continue  # the side-wall sweep's runs with walls
        om, why = omega(c)
        if om is None:
            continue
        key = (c["theta"], _tensile_strength(c))
        if key not in rows or why == "summary":
            rows[key] = {"theta_deg": c["theta"], "tensile_strength_Pa": key[1],
                         "gate_opening_m": h0, "cell_size_m": c["cell_size"],
                         "omega_deg": round(om, 1),
                         "omega_downhill_half_deg": c["summary"].get("omega_downhill_half_deg"),
                         "h_stop_m": _value(c, "h_stop_m"),
                         "h_stop_mean_m": float(np.mean(c["summary"]["h_stop_profile_m"]))
                         if c["summary"].get("h_stop_profile_m") else None,
                         "left_ramp_kg_per_m": _float(c["summary"].get("left_ramp_kg_per_m")),
                         "from": why}
    return [rows[k] for k in sorted(rows)]


def fig_tensile_scan(rows: list, path: Path) -> None:
    from matplotlib.figure import Figure

    fig = Figure(figsize=(11.0, 4.4), dpi=100)
    ax, bx = fig.subplots(1, 2)
    for th, colour in ((29.5, "tab:blue"), (34.0, "tab:orange"), (37.0, "tab:green"),
                       (40.0, "tab:red")):
        sub = sorted((r for r in rows if r["theta_deg"] == th),
                     key=lambda r: r["tensile_strength_Pa"])
        if not sub:
            continue
        ct = np.array([r["tensile_strength_Pa"] for r in sub])
        ax.plot(ct, [r["omega_deg"] for r in sub], "o-", color=colour,
                label=f"theta = {th:g} deg, close to the end")
        half = [(r["tensile_strength_Pa"], r["omega_downhill_half_deg"]) for r in sub
                if r["omega_downhill_half_deg"] is not None]
        if half:
            ax.plot(*np.array(half).T, "s--", mfc="none", color=colour,
                    label=f"theta = {th:g} deg, downhill half")
        mean = [(r["tensile_strength_Pa"], 1e3 * r["h_stop_mean_m"]) for r in sub
                if r["h_stop_mean_m"] is not None]
        if mean:
            bx.plot(*np.array(mean).T, "o-", color=colour,
                    label=f"theta = {th:g} deg, mean of the six layers")
    ax.axhline(THESIS_OMEGA, color="k", lw=1.0, label="thesis: ~44 deg")
    ax.set_xlabel("tensile strength c_t [Pa]")
    ax.set_ylabel("omega [deg]")
    cells = ", ".join(f"{100 * h:g}" for h in sorted({r["cell_size_m"] for r in rows}))
    ax.set_title(f"G-B deposit's surface angle against c_t, h0 = {rows[0]['gate_opening_m']:g} "
                 f"m, {cells} cm cells\n(thesis sec. 5.3.4; c_t not measured)", fontsize=9)
    bx.set_xlabel("tensile strength c_t [Pa]")
    bx.set_ylabel("h_stop [mm]")
    bx.set_title("stopping thickness (the thesis's falls with theta, Fig. 5.6c)", fontsize=9)
    ax.legend(fontsize=7, ncol=2)
    bx.legend(fontsize=8)
    for a in (ax, bx):
        a.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path)


def _side_walls(c) -> tuple[float, float]:
    """(friction_deg, spacing_m) of a run's side walls, from its resolved scenario."""
    ramp = tomllib.loads((c["folder"] / "scenario.toml").read_text())["ramp"]
    return float(ramp.get("side_wall_friction_deg", 0.0)), float(ramp.get("side_wall_spacing",
                                                                           0.3048))


def side_wall_rows(cs: list) -> list[dict]:
    """One row per stopped run of the side-wall sweep: its walls, the plates' drag coefficient
    2 tan(phi_s) / B [1/m] (the body force per unit of -sigma_zz), and what the deposit gave."""
    rows = []
    for c in cs:
        if not c["stopped"]:
            continue
        phi, b = _side_walls(c)
        s = c["summary"]
        om, _ = omega(c)
        rows.append({"theta_deg": c["theta"], "side_wall_friction_deg": phi,
                     "side_wall_spacing_m": b,
                     "drag_per_m": 2.0 * np.tan(np.radians(phi)) / b,
                     "stop_reason": c["row"]["stop_reason"],
                     "omega_deg": None if om is None else round(om, 1),
                     "omega_downhill_half_deg": _float(s.get("omega_downhill_half_deg")),
                     "h_stop_mm": round(1e3 * s["h_stop_m"], 1),
                     "h_stop_profile_mm": [round(1e3 * h, 1) for h in s["h_stop_profile_m"]],
                     "h_stop_mean_mm": round(1e3 * float(np.mean(s["h_stop_profile_m"])), 1),
                     "h_std_mm": round(1e3 * s["h_std_m"], 1),
                     "v_top_m_s": _float(s.get("v_top_m_s")),
                     "v_runout_m_s": _float(s.get("v_runout_m_s")),
                     "left_ramp_kg_per_m": round(s["left_ramp_kg_per_m"], 2),
                     "charge_kg_per_m": round(s["charge_kg_per_m"], 2),
                     "flow_time_s": _float(s.get("flow_time_s")),
                     "wall_s": _float(s.get("wall_s"))})
    return sorted(rows, key=lambda r: (r["theta_deg"], r["drag_per_m"]))


def fig_side_walls(rows: list, path: Path) -> None:
    from matplotlib import colormaps
    from matplotlib.figure import Figure

    fig = Figure(figsize=(10.0, 7.4), dpi=100)
    axs = fig.subplots(2, 2)
    colours = {29.5: "tab:blue", 34.0: "tab:orange", 37.0: "tab:green", 40.0: "tab:red"}
    thetas = sorted({r["theta_deg"] for r in rows})
    ax = axs[0, 0]
    shown = [r for r in rows if r["theta_deg"] == thetas[0]]
    cmap = colormaps["viridis"]
    top = max(r["drag_per_m"] for r in shown) or 1.0
    for r in shown:
        x = np.linspace(0.0, 1.22, len(r["h_stop_profile_mm"]))
        label = (f"{r['side_wall_friction_deg']:g} deg, B = {r['side_wall_spacing_m']:g} m"
                 if r["drag_per_m"] > 0 else "no side walls")
        ax.plot(x, r["h_stop_profile_mm"], "o-", color=cmap(0.85 * r["drag_per_m"] / top),
                label=label)
    ax.set_xlabel("x along the ramp [m]")
    ax.set_ylabel("h_stop [mm]")
    ax.set_title(f"deposit along the ramp, theta = {thetas[0]:g} deg (Fig. 5.5a)", fontsize=9)
    ax.legend(fontsize=7)
    for ax, key, label in ((axs[0, 1], "omega_deg", "omega [deg]"),
                           (axs[1, 0], "h_stop_mean_mm", "h_stop [mm]"),
                           (axs[1, 1], "left_ramp_kg_per_m", "left the ramp's end [kg/m]")):
        for th in thetas:
            pts = [(r["drag_per_m"], r[key]) for r in rows
                   if r["theta_deg"] == th and r[key] is not None]
            if pts:
                d, y = np.array(pts).T
                tail = ", mean of the six layers" if key == "h_stop_mean_mm" else ""
                ax.plot(d, y, "o-", color=colours.get(th, "k"),
                        label=f"theta = {th:g} deg{tail}")
            if key == "h_stop_mean_mm":
                d, y = np.array([(r["drag_per_m"], r["h_stop_mm"]) for r in rows
                                 if r["theta_deg"] == th]).T
                ax.plot(d, y, "o--", color=colours.get(th, "k"), mfc="none", lw=0.8,
                        label=f"theta = {th:g} deg, at x = 0.61 m")
        ax.set_xlabel("side walls' drag 2 tan(phi_s) / B [1/m]")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    axs[0, 1].axhline(THESIS_OMEGA, color="k", lw=1.0, label="thesis: ~44 deg")
    axs[0, 1].legend(fontsize=7)
    axs[0, 1].set_title("surface angle after stopping (sec. 5.3.4)", fontsize=9)
    axs[1, 0].set_title("stopping thickness (Fig. 5.5a, 5.6c)", fontsize=9)
    axs[1, 1].set_title("material past the ramp's end", fontsize=9)
    fig.suptitle("G-B with the ramp's side walls (2-D section plus their Coulomb friction on "
                 "-sigma_zz), h0 = 0.31 m", fontsize=10)
    fig.tight_layout()
    fig.savefig(path)


def beside(ct: list, gb: list, gb_omega: list, out: Path, model: str = "G-B hypoplastic",
           short: str = "G-B", prefix: str = "ramp") -> dict:
    """A grid with a tensile strength beside the same model's cohesionless one, in figures of
    its own (``<prefix>_ct<c_t>_h_stop.png``, ``_froude.png``, ``_omega.png``) and numbers;
    ``gb_omega`` is the cohesionless (theta, omega) of ``ramp_omega.png`` (grid, ensemble and
    reruns) of ``model``."""
    c_t = _tensile_strength(ct[0])
    name = f"{short}, c_t = {c_t:g} Pa"
    pair = {model: gb, name: ct} if gb else {name: ct}
    fits = {k: froude_fit(v) for k, v in pair.items()}
    stem = f"{prefix}_ct{c_t:g}"
    fig_h_stop(pair, out / f"{stem}_h_stop.png")
    fig_froude(pair, fits, out / f"{stem}_froude.png")
    groups = {model: gb_omega,
              name: [(c["theta"], om) for c in ct if (om := omega(c)[0]) is not None]}
    fig_omega(groups, out / f"{stem}_omega.png")
    rows = []
    for c in sorted(ct, key=lambda c: (c["theta"], c["h0"])):
        s = c["summary"]
        row = {"theta_deg": c["theta"], "h0_m": c["h0"], "status": c["row"]["status"],
               "stop_reason": c["row"].get("stop_reason")}
        if c["stopped"]:
            row.update({"h_stop_mm": round(1e3 * s["h_stop_m"], 1),
                        "h_stop_profile_mm": [round(1e3 * h, 1) for h in s["h_stop_profile_m"]],
                        "h_std_mm": round(1e3 * s["h_std_m"], 1),
                        "v_top_m_s": _float(s.get("v_top_m_s")),
                        "v_runout_m_s": _float(s.get("v_runout_m_s")),
                        "froude": _float(s.get("froude")),
                        "h_std_over_h_stop": _float(s.get("h_std_over_h_stop")),
                        "flow_kind": s.get("flow_kind"), "omega_deg": omega(c)[0],
                        "omega_downhill_half_deg": _float(s.get("omega_downhill_half_deg")),
                        "left_ramp_kg_per_m": _float(s.get("left_ramp_kg_per_m")),
                        "recoveries": len(s.get("recoveries", [])),
                        "mass_balance_error": _float(s.get("mass_balance_error")),
                        "wall_s": _float(s.get("wall_s"))})
        rows.append(row)
    return {"tensile_strength_Pa": c_t, "froude_fit": fits, "left_out": left_out(ct),
            "h_stop_middle_mm": {k: {f"{th:g}": [round(1e3 * x, 1) for x in v[:3]] + [v[3]]
                                     for th, v in by_angle(cs, "h_stop_m").items()}
                                 for k, cs in pair.items()},
            "rows": rows}


def fig_h_stop(models: dict, path: Path) -> None:
    from matplotlib.figure import Figure

    fig = Figure(figsize=(12.0, 4.4), dpi=110)
    ax, bx = fig.add_subplot(121), fig.add_subplot(122)
    styles = {"G-B hypoplastic": ("^", "-"), "DP-mu(I)": ("o", "--")}
    colours = {29.5: "tab:blue", 34.0: "tab:orange", 37.0: "tab:green", 40.0: "tab:red"}
    for name, cs in models.items():
        marker, line = styles.get(name, ("s", ":"))
        for th, (x, m, lo, hi) in profiles(cs).items():
            ax.errorbar(x, 1e3 * m, yerr=[1e3 * (m - lo), 1e3 * (hi - m)], marker=marker,
                        linestyle=line, color=colours.get(th, "k"), capsize=3,
                        label=f"{name}, {th:g} deg")
        mid = by_angle(cs, "h_stop_m")
        if mid:
            th = np.array(list(mid))
            m, lo, hi = (np.array([mid[t][k] for t in th]) for k in range(3))
            bx.errorbar(th, 1e3 * m, yerr=[1e3 * (m - lo), 1e3 * (hi - m)], marker=marker,
                        linestyle=line, capsize=3, label=name)
    ax.set_xlabel("x along the ramp [m]")
    ax.set_ylabel("h_stop [mm]")
    ax.set_title("stopping thickness along the ramp (thesis Fig. 5.5a);\n"
                 "mean over h0 = 0.25-0.35 m, bars: their range", fontsize=9)
    ax.legend(fontsize=6, ncol=2)
    bx.axvline(37.0, color="0.6", lw=0.8)
    bx.set_xlabel("ramp angle theta [deg]")
    bx.set_ylabel(f"h_stop at x = {MIDDLE} m [mm]")
    bx.set_title("at the middle of the ramp (thesis Fig. 5.6c; plane flow from ~37 deg)",
                 fontsize=9)
    bx.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)


def fig_froude(models: dict, fits: dict, path: Path) -> None:
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6.4, 4.6), dpi=110)
    ax = fig.add_subplot(111)
    sc = None
    for (name, cs), marker in zip(models.items(), ("^", "o", "s", "D"), strict=False):
        pts = [(_value(c, "h_std_over_h_stop"), _value(c, "froude"), c["theta"]) for c in cs
               if resolved_deposit(c)]
        pts = [p for p in pts if p[0] is not None and p[1] is not None]
        if not pts:
            continue
        x, y, th = np.array(pts).T
        sc = ax.scatter(x, y, c=th, marker=marker, cmap="viridis", vmin=29.5, vmax=40,
                        label=name, edgecolors="k", linewidths=0.4)
        f = fits.get(name)
        if f and f["slope"] is not None:
            xs = np.linspace(f["x_range"][0], f["x_range"][1], 2)
            ax.plot(xs, f["slope"] * xs + f["intercept"], "k--" if "DP" in name else "k:",
                    lw=1, label=f"{name}: slope {f['slope']:.3f} (r = {f['r']:.2f})")
            if "DP" in name:
                xm, ym = float(np.mean(x)), float(np.mean(y))
                ax.plot(xs, ym + THESIS_SLOPE * (xs - xm), color="tab:red", lw=1,
                        label=f"thesis DP-mu(I) slope {THESIS_SLOPE} (through our mean)")
    if sc is not None:
        fig.colorbar(sc, ax=ax, label="theta [deg]")
    ax.set_xlabel("h_std / h_stop")
    ax.set_ylabel("Fr = v_top / sqrt(g h_std)")
    ax.set_title("Froude scaling (thesis Fig. 5.7a), runs with h_stop >= half a cell",
                 fontsize=9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path)


def fig_i0(cs, path: Path) -> None:
    from matplotlib.figure import Figure

    fig = Figure(figsize=(11.0, 4.2), dpi=110)
    ax, bx = fig.add_subplot(121), fig.add_subplot(122)
    for k, i0 in enumerate(sorted({c["I_0"] for c in cs if c["I_0"] is not None})):
        # every angle of the study; one that did not stop is a gap in the line, not bridged
        sub = sorted((c for c in cs if c["I_0"] == i0), key=lambda c: c["theta"])
        th = [c["theta"] for c in sub]

        def values(key, scale=1.0, sub=sub):
            out = []
            for c in sub:
                v = _value(c, key) if c["stopped"] else None
                out.append(np.nan if v is None else scale * v)
            return out

        colour = f"C{k}"
        hs = [0.0 if (c["stopped"] and _value(c, "h_stop_m") is None) else v
              for c, v in zip(sub, values("h_stop_m", 1e3), strict=True)]
        ax.plot(th, hs, "o-", color=colour, label=f"I_0 = {i0:g}")
        bx.plot(th, values("v_top_m_s"), "o-", color=colour, label=f"I_0 = {i0:g} (top)")
        bx.plot(th, values("v_runout_m_s"), "x:", color=colour,
                label=f"I_0 = {i0:g} (run-out)")
    ax.set_xlabel("ramp angle theta [deg]")
    ax.set_ylabel(f"h_stop at x = {MIDDLE} m [mm]")
    ax.set_title("DP-mu(I) with one I_0 for every angle (thesis Fig. 5.8b);\n"
                 "Table 5.2's calibrated I_0 runs from 3e-4 to 8e-3 with theta", fontsize=9)
    ax.legend(fontsize=8)
    bx.set_xlabel("ramp angle theta [deg]")
    bx.set_ylabel("velocity [m/s]")
    bx.set_title("steady top velocity and run-out velocity (thesis Fig. 5.8c)", fontsize=9)
    bx.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path)


def ensemble(cs) -> dict:
    """Per gate opening of an ensemble (the same case with the charge 0.1 % apart): the
    stopping and steady thicknesses at the middle of every draw, their mean and standard
    deviation over the draws that stopped; an empty rig has h_stop = 0."""
    out = {}
    for h0 in sorted({c["h0"] for c in cs if c["h0"] is not None}):
        sub = [c for c in cs if c["h0"] == h0]
        stopped = [c for c in sub if c["stopped"]]
        hs = [0.0 if _empty(c) else _value(c, "h_stop_m") for c in stopped]
        hd = [_value(c, "h_std_m") for c in sub if c["ok"]]
        hs = [x for x in hs if x is not None]
        hd = [x for x in hd if x is not None]
        out[f"{h0:g}"] = {
            "draws": len(sub), "stopped": len(stopped),
            "failed": sum(1 for c in sub if not c["ok"]),
            "h_stop_mm": [round(1e3 * x, 1) for x in hs],
            "h_stop_mean_mm": round(1e3 * float(np.mean(hs)), 1) if hs else None,
            "h_stop_std_mm": round(1e3 * float(np.std(hs, ddof=1)), 1) if len(hs) > 1 else None,
            "h_std_mm": [round(1e3 * x, 1) for x in hd],
            "h_std_mean_mm": round(1e3 * float(np.mean(hd)), 1) if hd else None,
            "h_std_std_mm": round(1e3 * float(np.std(hd, ddof=1)), 1) if len(hd) > 1 else None,
            "v_runout_m_s": [_value(c, "v_runout_m_s") for c in sub if c["ok"]]}
    return out


def fig_ensemble(ens: dict, path: Path) -> None:
    """h_stop and h_std at the middle against h0: every draw, and the mean with one standard
    deviation, per model."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(11.0, 4.2), dpi=110)
    ax, bx = fig.add_subplot(121), fig.add_subplot(122)
    for (name, per_gate), (marker, dx) in zip(ens.items(), (("^", -0.002), ("o", 0.002)),
                                              strict=False):
        for axis, key in ((ax, "h_stop"), (bx, "h_std")):
            h0 = np.array([float(g) for g in per_gate])
            for g, d in zip(h0, per_gate.values(), strict=True):
                axis.plot(np.full(len(d[f"{key}_mm"]), g + dx), d[f"{key}_mm"], marker,
                          mfc="none", color="0.5", ms=5)
            m = np.array([np.nan if d[f"{key}_mean_mm"] is None else d[f"{key}_mean_mm"]
                          for d in per_gate.values()])
            sd = np.array([0.0 if d[f"{key}_std_mm"] is None else d[f"{key}_std_mm"]
                           for d in per_gate.values()])
            axis.errorbar(h0 + dx, m, yerr=sd, marker=marker, capsize=3,
                          label=f"{name}: mean +- 1 sd of the draws")
    ax.set_title("34 deg: stopping thickness at x = 0.61 m against the gate opening\n"
                 "(thesis Fig. 5.5a: G-B nearly independent of h0, DP-mu(I) varying)",
                 fontsize=9)
    ax.set_ylabel("h_stop [mm]")
    bx.set_title("34 deg: steady-flow thickness at x = 0.61 m", fontsize=9)
    bx.set_ylabel("h_std [mm]")
    for axis in (ax, bx):
        axis.set_xlabel("gate opening h0 [m]")
        axis.legend(fontsize=7)
        axis.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--gb", type=Path, default=Path("runs/ramp_sweep_full"))
    ap.add_argument("--dp", type=Path, default=Path("runs/ramp_dp_full"))
    ap.add_argument("--i0", type=Path, default=Path("runs/ramp_dp_i0"))
    ap.add_argument("--ensemble-gb", type=Path, default=Path("runs/ramp_34_ensemble"))
    ap.add_argument("--ensemble-dp", type=Path, default=Path("runs/ramp_34_ensemble_dp"))
    ap.add_argument("--omega-gb", type=Path, nargs="*", default=[],
                    help="more G-B sweep folders for the omega figure (reruns of grid cases "
                    "with omega in their summary take the place of the grid's)")
    ap.add_argument("--omega-dp", type=Path, nargs="*", default=[])
    ap.add_argument("--tensile-scan", type=Path, nargs="*", default=[],
                    help="G-B runs over material.tensile_strength at one gate "
                    "(sweep_inclined_plane_tensile_scan.toml, ..._tensile_low.toml): omega "
                    "against c_t")
    ap.add_argument("--gb-tensile", type=Path, default=None,
                    help="the G-B grid with a tensile strength "
                    "(sweep_inclined_plane_tensile.toml), drawn as a third model")
    for flag, what, sweep, stem in (
            ("--gb-tensile-beside", "another G-B grid", "tensile4", "ramp"),
            ("--dp-tensile-beside", "DP-mu(I)'s grid", "dp_tensile4", "ramp_dp")):
        ap.add_argument(flag, type=Path, default=None,
                        help=f"{what} with a tensile strength (sweep_inclined_plane_{sweep}"
                        ".toml), drawn beside its cohesionless grid in figures of its own: "
                        f"{stem}_ct<c_t>_h_stop.png, _froude.png, _omega.png")
    ap.add_argument("--side-walls", type=Path, default=None,
                    help="G-B runs with the ramp's side walls "
                    "(sweep_inclined_plane_side_walls.toml): ramp_side_walls.png")
    ap.add_argument("--out", type=Path, default=Path("docs/img"))
    args = ap.parse_args(argv)
    models = {name: cases(folder) for name, folder in
              (("G-B hypoplastic", args.gb), ("DP-mu(I)", args.dp))}
    if args.gb_tensile is not None and cases(args.gb_tensile):
        ct = cases(args.gb_tensile)
        c_t = next((tomllib.loads(f.read_text())["material"].get("tensile_strength")
                    for c in ct if (f := c["folder"] / "scenario.toml").is_file()), None)
        models[TENSILE if c_t is None else f"G-B, c_t = {c_t:g} Pa"] = ct
    models = {k: v for k, v in models.items() if v}
    i0 = cases(args.i0)
    if i0:  # the set's own I_0 = 9e-4 at the same gate, from the DP grid
        same_gate = [dict(c, I_0=9e-4) for c in models.get("DP-mu(I)", [])
                     if c["h0"] is not None and abs(c["h0"] - 0.31) < 1e-9]
        i0 = i0 + [c for c in same_gate if c["theta"] in {x["theta"] for x in i0}]
    numbers = {"left_out": {k: left_out(v) for k, v in {**models, "I_0 study": i0}.items()}}
    fits = {k: froude_fit(v) for k, v in models.items()}
    numbers["froude_fit"] = fits
    numbers["h_stop_middle_mm"] = {
        k: {f"{th:g}": [round(1e3 * x, 1) for x in v[:3]] + [v[3]]
            for th, v in by_angle(cs, "h_stop_m").items()} for k, cs in models.items()}
    args.out.mkdir(parents=True, exist_ok=True)
    if models:
        fig_h_stop(models, args.out / "ramp_models_h_stop.png")
        fig_froude(models, fits, args.out / "ramp_froude.png")
    if i0:
        fig_i0(i0, args.out / "ramp_dp_i0.png")
        numbers["I_0_study"] = [
            {"theta": c["theta"], "I_0": c["I_0"], "stopped": c["stopped"],
             "h_stop_mm": None if _value(c, "h_stop_m") is None
             else round(1e3 * _value(c, "h_stop_m"), 1),
             "v_top_m_s": _value(c, "v_top_m_s"), "v_runout_m_s": _value(c, "v_runout_m_s")}
            for c in i0]
    ens_cases = {name: cases(folder) for name, folder in
                 (("G-B hypoplastic", args.ensemble_gb), ("DP-mu(I)", args.ensemble_dp))}
    ens_cases = {k: v for k, v in ens_cases.items() if v}
    if ens_cases:
        numbers["ensemble_34deg"] = {k: ensemble(v) for k, v in ens_cases.items()}
        numbers["left_out"].update({f"ensemble {k}": left_out(v) for k, v in ens_cases.items()})
        fig_ensemble(numbers["ensemble_34deg"], args.out / "ramp_34_ensemble.png")
    groups, source = {}, {}
    more = {"G-B hypoplastic": args.omega_gb, "DP-mu(I)": args.omega_dp}
    for name in ["G-B hypoplastic", "DP-mu(I)"] + [m for m in models if m.startswith("G-B,")]:
        best = {}
        extra = [c for folder in more.get(name, []) for c in cases(folder)]
        for c in models.get(name, []) + ens_cases.get(name, []) + extra:
            om, why = omega(c)
            # one point per run: the same case rerun (the same angle, gate and charge) is
            # the same run (a run is deterministic); its summary's omega is the final state's
            rho = c["summary"].get("initial_density_kg_m3")
            key = (c["theta"], c["h0"], None if rho is None else round(rho, 6))
            if om is None:
                source[why] = source.get(why, 0) + 1
                continue
            if key not in best or why == "summary":
                best[key] = (c["theta"], om, why)
        for _, _, why in best.values():
            source[why] = source.get(why, 0) + 1
        groups[name] = [(t, o) for t, o, _ in best.values()]
    if any(groups.values()):
        numbers["omega_deg"] = {
            k: {f"{th:g}": [round(o, 1) for t, o in v if t == th]
                for th in sorted({t for t, _ in v})} for k, v in groups.items()}
        numbers["omega_from"] = source
        fig_omega(groups, args.out / "ramp_omega.png")
    if args.gb_tensile_beside is not None and cases(args.gb_tensile_beside):
        numbers["beside"] = beside(cases(args.gb_tensile_beside), models.get("G-B hypoplastic", []),
                                   groups.get("G-B hypoplastic", []), args.out)
    if args.dp_tensile_beside is not None and cases(args.dp_tensile_beside):
        numbers["beside_dp"] = beside(cases(args.dp_tensile_beside), models.get("DP-mu(I)", []),
                                      groups.get("DP-mu(I)", []), args.out, model="DP-mu(I)",
                                      short="DP-mu(I)", prefix="ramp_dp")
    scan_cases = [c for folder in args.tensile_scan for c in cases(folder)]
    if scan_cases:
        scan = tensile_scan(scan_cases, models, more["G-B hypoplastic"]
                            + [f for f in (args.side_walls, args.gb_tensile_beside)
                               if f is not None])
        numbers["omega_against_tensile_strength"] = scan
        fig_tensile_scan(scan, args.out / "ramp_omega_tensile.png")
    if args.side_walls is not None and cases(args.side_walls):
        sw = cases(args.side_walls)
        numbers["side_walls"] = side_wall_rows(sw)
        numbers["left_out"]["side walls"] = left_out(sw)
        if numbers["side_walls"]:
            fig_side_walls(numbers["side_walls"], args.out / "ramp_side_walls.png")
    print(json.dumps(numbers, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
