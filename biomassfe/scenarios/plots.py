"""PNG plots of hopper and silo discharges for a hopper designer (matplotlib).

Figures are drawn on :class:`matplotlib.figure.Figure` objects with an Agg canvas attached
explicitly, so nothing here selects a backend, imports pyplot or changes matplotlib's global
state; each function writes one PNG of ``FIGSIZE`` x ``DPI`` pixels and returns its path.

* :func:`plot_discharge`: m_t(t) with the steady window and its rate (thesis Fig. 2.11c, 3.3a,
  3.9a), optionally Eq. 4.5's slope;
* :func:`plot_outlet_profiles`: normalised density, speed and flux across the outlet (Fig. 2.11b);
* :func:`plot_mfi_map`: the MFI map over time and height (Fig. 4.3c, d);
* :func:`plot_rate_vs_width`: q_m against W with a reference and a +-20 % band (Fig. 2.12a);
* :func:`plot_chart`: a design chart, filled contours with an iso-line (Fig. 4.4b, 4.5b);
* :func:`plot_series`: simple comparison lines (q_m vs phi_w, Fig. 2.12b; vs moisture, Fig. 6.6c).
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

import numpy as np

from .metrics import BLACK, NO_MATERIAL, REGION_B, REGION_C, WHITE, MFIMap, SteadyFlow

__all__ = [
    "FIGSIZE",
    "DPI",
    "plot_discharge",
    "plot_outlet_profiles",
    "plot_mfi_map",
    "plot_rate_vs_width",
    "plot_chart",
    "plot_series",
]

FIGSIZE = (7.0, 4.5)
"""Figure size [in]."""
DPI = 120
"""Resolution [dots per inch]: PNGs are 840 x 540 pixels."""


def _figure():
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=FIGSIZE, dpi=DPI)
    FigureCanvasAgg(fig)
    return fig


def _save(fig, out) -> Path:
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, format="png", dpi=DPI)
    return out


def _fit_line(t, m, w: SteadyFlow) -> tuple[float, float]:
    """(value at t0, slope) of the window's line."""
    if math.isfinite(w.m0):
        return w.m0, w.q
    sel = (t >= w.t0) & (t <= w.t1)
    if sel.sum() >= 2:
        return float(np.polyval(np.polyfit(t[sel], m[sel], 1), w.t0)), w.q
    return float(np.interp(w.t0, t, m)), w.q


def plot_discharge(
    t,
    m,
    out,
    *,
    window: SteadyFlow | None,
    stages: Sequence[SteadyFlow] | None = None,
    reference_rate: float | None = None,
    label: str = "",
    title: str = "",
) -> Path:
    """Cumulative discharged mass m_t(t) [kg] against time [s], the steady window shaded with
    its fitted line and rate q_m in the legend (thesis sec. 3.2.2); stages (sec. 3.4.5) each with
    its own line; ``reference_rate`` [kg/s] (Eq. 4.5) as a dashed line of that slope through
    the middle of the window."""
    t = np.asarray(t, dtype=float)
    m = np.asarray(m, dtype=float)
    fig = _figure()
    ax = fig.add_subplot()
    ax.plot(t, m, color="0.25", lw=1.2, label=label or "simulated $m_t$")
    if window is not None:
        ax.axvspan(window.t0, window.t1, color="tab:blue", alpha=0.12,
                   label=f"steady window {window.t0:.2f}-{window.t1:.2f} s")
        m0, q = _fit_line(t, m, window)
        tt = np.array([window.t0, window.t1])
        ax.plot(tt, m0 + q * (tt - window.t0), color="tab:blue", lw=2.2,
                label=f"$q_m$ = {q:.3g} kg/s (local spread {window.q_std:.2g} kg/s)")
        if reference_rate is not None and math.isfinite(reference_rate):
            tm = 0.5 * (window.t0 + window.t1)
            mm = m0 + q * (tm - window.t0)
            tt = np.array([max(t[0], window.t0 - 0.1 * window.duration),
                           min(t[-1], window.t1 + 0.1 * window.duration)])
            ax.plot(tt, mm + reference_rate * (tt - tm), "--", color="tab:red", lw=1.5,
                    label=f"Eq. 4.5: {reference_rate:.3g} kg/s "
                          f"($q_m$/Eq. 4.5 = {q / reference_rate:.2f})")
    for i, st in enumerate(stages if stages is not None and len(stages) > 1 else ()):
        m0, q = _fit_line(t, m, st)
        tt = np.array([st.t0, st.t1])
        ax.plot(tt, m0 + q * (tt - st.t0), ":", lw=2.4, color=f"C{(i + 2) % 10}",
                label=f"stage {i + 1}: {q:.3g} kg/s")
    ax.set_xlabel("time since opening $t$ [s]")
    ax.set_ylabel("discharged mass $m_t$ [kg]")
    ax.set_title(title or "Cumulative discharged mass")
    ax.grid(alpha=0.3)
    ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    return _save(fig, out)


def _nanmax(a) -> float:
    a = np.asarray(a, dtype=float)
    return float(np.nanmax(a)) if np.isfinite(a).any() else math.nan


def plot_outlet_profiles(profiles: Mapping, out, *, title: str = "") -> Path:
    """Normalised bulk density, downward speed and flux rho v across the outlet against x / (W/2)
    (thesis Fig. 2.11b), from :func:`biomassfe.scenarios.metrics.outlet_profiles`; the
    integrated flux per unit depth in the legend."""
    x = np.asarray(profiles["x"], dtype=float)
    hw = float(profiles.get("half_width") or np.abs(x).max() or 1.0)
    xn = x / hw
    fig = _figure()
    ax = fig.add_subplot()
    ax.plot(xn, profiles["density_norm"], "s-", color="tab:green", ms=4,
            label=r"bulk density $\rho_b/\rho_{b,max}$"
                  f" (max {_nanmax(profiles['density']):.0f} kg/m$^3$)")
    ax.plot(xn, profiles["speed_norm"], "o-", color="tab:blue", ms=4,
            label=f"speed $v/v_{{max}}$ (max {_nanmax(profiles['speed']):.2g} m/s)")
    flux_label = r"flux $q_m/q_{m,max}$"
    if "flux_per_depth" in profiles:
        flux_label += f" (integral {profiles['flux_per_depth']:.3g} kg/s per m depth)"
    ax.plot(xn, profiles["flux_norm"], "^--", color="tab:red", ms=4, label=flux_label)
    ax.set_xlabel("position across the outlet $x/(W/2)$ [-] (0: centre line)")
    ax.set_ylabel("normalised value [-]")
    ax.set_ylim(0.0, 1.1)
    ax.set_xlim(min(0.0, xn.min()), max(1.0, xn.max()))
    win = profiles.get("window")
    sub = f" (averaged over {win[0]:.2f}-{win[1]:.2f} s)" if win is not None else ""
    ax.set_title((title or "Outlet profiles") + sub, fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(loc="lower left", fontsize=8)
    fig.tight_layout()
    return _save(fig, out)


def _edges(c: np.ndarray) -> np.ndarray:
    if c.size == 1:
        return np.array([c[0] - 0.5, c[0] + 0.5])
    mid = 0.5 * (c[1:] + c[:-1])
    return np.concatenate(([c[0] - (mid[0] - c[0])], mid, [c[-1] + (c[-1] - mid[-1])]))


def _outline(mask: np.ndarray, te: np.ndarray, ze: np.ndarray) -> list:
    """Segments along the cell edges that separate ``mask`` (n_t, n_z) cells from the others
    (or from the outside of the map)."""
    pad = np.pad(mask, 1)
    # edges between time neighbours: vertical lines at te[i]
    i, j = np.nonzero(pad[1:, 1:-1] != pad[:-1, 1:-1])
    vertical = np.stack([np.column_stack([te[i], ze[j]]), np.column_stack([te[i], ze[j + 1]])], 1)
    # edges between height neighbours: horizontal lines at ze[j]
    i, j = np.nonzero(pad[1:-1, 1:] != pad[1:-1, :-1])
    horizontal = np.stack([np.column_stack([te[i], ze[j]]),
                           np.column_stack([te[i + 1], ze[j]])], 1)
    return list(np.concatenate([vertical, horizontal]))


def plot_mfi_map(mfi_map: MFIMap, out, *, title: str = "") -> Path:
    """The MFI map (thesis Fig. 4.3c, d): MFI coloured from 0 (blue) to 1 (red) over time and
    normalised height; anomalies white (centre not flowing, discharged, or a negative wall
    speed) and black (MFI > 1); no material light grey; region C outlined in green. The
    representative MFI (the mean over region C) and the flow pattern are in the title."""
    from matplotlib.collections import LineCollection
    from matplotlib.colors import ListedColormap
    from matplotlib.patches import Patch

    from .metrics import flow_pattern, representative_mfi

    t = np.asarray(mfi_map.t, dtype=float)
    z = np.asarray(mfi_map.z, dtype=float)
    reg = np.asarray(mfi_map.region)
    te, ze = _edges(t), _edges(z)
    fig = _figure()
    ax = fig.add_subplot()
    coloured = (reg == REGION_C) | (reg == REGION_B)
    val = np.ma.masked_where(~coloured | ~np.isfinite(mfi_map.mfi),
                             np.clip(np.nan_to_num(mfi_map.mfi), 0.0, 1.0))
    pc = ax.pcolormesh(te, ze, val.T, cmap="jet", vmin=0.0, vmax=1.0, shading="flat")
    other = np.ma.masked_where(coloured, np.select(
        [reg == NO_MATERIAL, reg == WHITE, reg == BLACK], [0, 1, 2], default=0))
    ax.pcolormesh(te, ze, other.T, cmap=ListedColormap(["0.85", "white", "black"]), vmin=-0.5,
                  vmax=2.5, shading="flat")
    in_c = (reg == REGION_C).astype(float)
    handles = [Patch(facecolor="white", edgecolor="0.5", label="white: centre not flowing"),
               Patch(facecolor="black", label="black: MFI > 1"),
               Patch(facecolor="0.85", label="no material")]
    if in_c.any():
        ax.add_collection(LineCollection(_outline(in_c > 0, te, ze), colors="lime",
                                         linewidths=1.5))
        handles.append(Patch(facecolor="none", edgecolor="lime", lw=1.5, label="region C"))
    cb = fig.colorbar(pc, ax=ax)
    cb.set_label(r"MFI = $v_w/v_c$ [-]")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # an empty region C is said in the title
        rep = representative_mfi(mfi_map)
    summary = (f"representative MFI = {rep:.2f} ({flow_pattern(rep)})" if math.isfinite(rep)
               else "representative MFI undefined (region C empty)")
    ax.set_title((title + "\n" if title else "") + summary, fontsize=10)
    ax.set_xlabel("time since opening $t$ [s]")
    ax.set_ylabel("normalised height $z$ [-] (0: outlet, 1: top of hopper)")
    ax.set_ylim(min(0.0, ze[0]), max(1.0, ze[-1]))
    ax.legend(handles=handles, loc="upper right", fontsize=7, framealpha=0.9)
    fig.tight_layout()
    return _save(fig, out)


def _column(points, name: str, default=None) -> np.ndarray | None:
    """Field ``name`` of records (a sequence of mappings, a structured array or a mapping of
    arrays); ``default`` where a record lacks it; None when no record has it."""
    if isinstance(points, np.ndarray) and points.dtype.names:
        return np.asarray(points[name]) if name in points.dtype.names else None
    if isinstance(points, Mapping):
        return np.atleast_1d(np.asarray(points[name])) if name in points else None
    if not any(name in p for p in points):
        return None
    return np.array([p.get(name, default) for p in points])


def plot_rate_vs_width(
    points,
    out,
    *,
    reference: Callable[[np.ndarray], np.ndarray] | None = None,
    band: float = 0.2,
    title: str = "",
    reference_label: str = "Eq. 4.5",
) -> Path:
    """Simulated mass flow rate q_m [kg/s] against outlet width W [mm] (thesis Fig. 2.12a, 3.5)
    with a reference curve (e.g. Eq. 4.5 as a function of W in m) and its +-``band`` bounds.

    ``points``: records (dicts, a structured array or a dict of arrays) with "W" [m] and "q"
    [kg/s], optionally "q_std" [kg/s] (error bars) and "arching" (bool, drawn hollow)."""
    W = np.asarray(_column(points, "W"), dtype=float)
    q = np.asarray(_column(points, "q"), dtype=float)
    err = _column(points, "q_std", np.nan)
    err = None if err is None else np.nan_to_num(np.asarray(err, dtype=float))
    arch = _column(points, "arching", False)
    arch = np.zeros(W.size, bool) if arch is None else np.asarray(arch, dtype=bool)
    fig = _figure()
    ax = fig.add_subplot()
    flow = ~arch
    ax.errorbar(W[flow] * 1e3, q[flow], yerr=None if err is None else err[flow], fmt="o",
                color="tab:blue", capsize=3, label="simulated $q_m$")
    if arch.any():
        ax.plot(W[arch] * 1e3, q[arch], "o", mfc="none", color="tab:blue", label="arched")
    if reference is not None:
        lo, hi = float(np.nanmin(W)), float(np.nanmax(W))
        span = hi - lo if hi > lo else max(hi, 1e-3)
        grid = np.linspace(max(lo - 0.1 * span, 1e-6), hi + 0.1 * span, 200)
        ok, ref = np.zeros(grid.size, bool), np.full(grid.size, np.nan)
        for i, w in enumerate(grid):  # the reference may refuse small W (W <= k d50)
            try:
                ref[i] = float(reference(w))
                ok[i] = True
            except ValueError:
                pass
        gm = grid[ok] * 1e3
        ax.plot(gm, ref[ok], "-", color="tab:red", label=reference_label)
        if band:
            ax.fill_between(gm, ref[ok] * (1 - band), ref[ok] * (1 + band), color="tab:red",
                            alpha=0.12, label=f"{reference_label} $\\pm${band:.0%}")
            for s in (1 - band, 1 + band):
                ax.plot(gm, ref[ok] * s, "-.", color="tab:red", lw=0.8)
    ax.set_xlabel("outlet width $W$ [mm]")
    ax.set_ylabel("mass flow rate $q_m$ [kg/s]")
    ax.set_title(title or "Mass flow rate against outlet width")
    ax.set_ylim(bottom=0.0)
    ax.grid(alpha=0.3)
    ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    return _save(fig, out)


def plot_chart(
    x,
    y,
    values,
    out,
    *,
    xlabel: str,
    ylabel: str,
    level: float | None = None,
    cbar_label: str,
    title: str = "",
) -> Path:
    """A design chart (thesis Fig. 4.4b: MFI over phi_w-mu; Fig. 4.5b: W_cr): filled contours of
    ``values`` with the iso-line ``level`` (e.g. MFI = 0.3) and the simulated points marked.

    Either a regular grid (x (n_x,), y (n_y,), values (n_y, n_x)) or scattered points (x, y,
    values all (n,), triangulated; at least 3 points; points all on one line are drawn coloured
    by value, without contours). NaN values are left out.
    Labels should carry units, e.g. "wall friction angle $\\phi_w$ [deg]"."""
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    v = np.asarray(values, dtype=float)
    fig = _figure()
    ax = fig.add_subplot()
    if v.ndim == 2 and v.shape == (y.size, x.size):
        X, Y = np.meshgrid(x, y)
        vm = np.ma.masked_invalid(v)
        cf = ax.contourf(X, Y, vm, levels=14, cmap="viridis")
        if level is not None and np.nanmin(v) < level < np.nanmax(v):
            cs = ax.contour(X, Y, vm, levels=[level], colors="red", linewidths=2.0)
            ax.clabel(cs, fmt=f"{level:g}", fontsize=8)
        px, py = X.ravel(), Y.ravel()
    elif v.ndim == 1 and x.shape == y.shape == v.shape:
        ok = np.isfinite(x) & np.isfinite(y) & np.isfinite(v)
        if ok.sum() < 3:
            raise ValueError(f"a scattered chart needs at least 3 finite points; got {ok.sum()}")
        px, py = x[ok], y[ok]
        spread = np.column_stack([px - px.mean(), py - py.mean()])
        s_min = np.linalg.svd(spread, compute_uv=False)[-1]
        if s_min <= 1e-9 * max(float(np.abs(spread).max()), 1e-300):
            # the points lie on one line: nothing to contour; the points coloured by value
            cf = ax.scatter(px, py, c=v[ok], s=120, cmap="viridis", edgecolors="k", zorder=3)
            for xi, yi, vi in zip(px, py, v[ok], strict=True):
                ax.annotate(f"{vi:.3g}", (xi, yi), textcoords="offset points", xytext=(8, 6),
                            fontsize=8)
        else:
            cf = ax.tricontourf(px, py, v[ok], levels=14, cmap="viridis")
            if level is not None and v[ok].min() < level < v[ok].max():
                cs = ax.tricontour(px, py, v[ok], levels=[level], colors="red",
                                   linewidths=2.0)
                ax.clabel(cs, fmt=f"{level:g}", fontsize=8)
    else:
        raise ValueError(f"values must be (n_y, n_x) = {(y.size, x.size)} for a grid, or match "
                         f"x and y for scattered points; got {v.shape}")
    ax.plot(px, py, "k.", ms=4, label="simulated points")
    cb = fig.colorbar(cf, ax=ax)
    cb.set_label(cbar_label)
    if level is not None:
        ax.plot([], [], color="red", lw=2.0, label=f"iso-line {level:g}")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title or "Design chart")
    ax.legend(loc="upper right", fontsize=8, framealpha=0.9)
    fig.tight_layout()
    return _save(fig, out)


def plot_series(
    x,
    ys: Mapping[str, Sequence[float]],
    out,
    *,
    xlabel: str,
    ylabel: str,
    title: str = "",
    reference=None,
    reference_label: str = "reference",
) -> Path:
    """Comparison lines, one per label of ``ys`` over the common ``x`` (e.g. q_m against the
    wall friction angle, Fig. 2.12b, or against moisture content, Fig. 6.6c). ``reference``: a
    callable x -> y, an array over ``x``, or a pair (x_ref, y_ref), drawn dashed black."""
    x = np.asarray(x, dtype=float)
    fig = _figure()
    ax = fig.add_subplot()
    for i, (lab, y) in enumerate(ys.items()):
        y = np.asarray(y, dtype=float)
        if y.shape != x.shape:
            raise ValueError(f"series {lab!r} has {y.size} values for {x.size} x values")
        ax.plot(x, y, "o-", color=f"C{i % 10}", ms=4, label=str(lab))
    if reference is not None:
        if callable(reference):
            xr = np.linspace(np.nanmin(x), np.nanmax(x), 200)
            yr = np.array([float(reference(v)) for v in xr])
        elif isinstance(reference, tuple) and len(reference) == 2:
            xr, yr = (np.asarray(a, dtype=float) for a in reference)
        else:
            xr, yr = x, np.asarray(reference, dtype=float)
        ax.plot(xr, yr, "--", color="k", lw=1.2, label=reference_label)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return _save(fig, out)
