"""The critical outlet width W_cr: ``biomassfe wcr SCENARIO.toml --out DIR [--tol 0.0005]``.

Two methods, as in thesis sec. 3.2.3 and 3.4.1:

* **Dichotomy.** Runs at two widths, one arching and one flowing (the bracket is widened until
  it holds), then narrowed until the arching and flowing widths are within ``2 tol``; W_cr is
  their mean with ``+- tol``. A run is *arching* when its rate is more than ten times below
  the flowing reference (Eq. 4.5; sec. 3.3.2) with material over the outlet. Each bracketing
  run stops as soon as it has arched, or as flowing once it has flowed for
  ``run.decide_after`` seconds (``run.stop_when_decided``; the thesis held each opening 30 s in
  the experiment, and its simulations ran about 10 s). With K MPI ranks each round tries K
  widths at once, evenly spaced inside the bracket (a (K+1)-section).
* **Extrapolation.** Full runs at flowing widths (default 1.5, 2, 2.5 and 3 times the dichotomy
  W_cr), a least-squares line through (W, q_m), and its intersection with the W axis.

``DIR/summary.json`` has ``w_cr_m``, ``w_cr_bounds_m``, ``w_cr_extrapolated_m`` (with its
standard error), ``widest_arching_m`` and ``monotonic`` (near its threshold a discharge is
chaotic: a width above the dichotomy's W_cr may arch too, found by the extrapolation runs or
the bracket; every run wider than ``widest_arching_m`` flowed, the bound a design wants) and
every run made (width, rate, verdict, folder); every run folder is kept under ``DIR/runs/``.

A continuum of cohesionless grains has no length of its own to set the span of an arch: its
W_cr follows the mesh at the outlet (at mu = 24.4 deg 6.5 mm with 7.5 mm outlet cells, 33 mm
with 15 mm cells throughout; ``docs/hopper.md``, section 4). The summary gives that size
(``outlet_cell_m``) and W_cr in cells of it; compare such W_cr only between searches on the
same mesh. A tensile strength ``material.tensile_strength`` = c_t gives the bulk the length
``c_t / (rho_0 g)`` (``cohesive_length_m``, rho_0 the charging density): an arch of span W
carries its weight, of order rho g W per unit area, by a strength of order c_t.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

from . import config
from .config import ScenarioError


def _error_text(err: float | None) -> str:
    """'+- 1.23 mm' for a standard error [m]; a line through two points has none."""
    if err is None or not np.isfinite(err):
        return "(a line through two points: no error estimate)"
    return f"+- {1e3 * err:.2f} mm"


def _runs_dir(out: Path, width: float, tag: str) -> Path:
    return out / "runs" / f"{tag}_W{1e3 * width:.3f}mm"


def _one(sc_data, source, overrides, width, out, tag, comm, decided):
    from .runner import RunFailed, run

    folder = _runs_dir(out, width, tag)
    extra = [f"hopper.outlet_width={width!r}"]
    if decided:
        extra += ["run.stop_when_decided=true", "output.render=false", "run.fields_every=0"]
    sc = config.from_dict(sc_data, source=source, overrides=list(overrides) + extra,
                          name=f"{Path(source).stem}/W={1e3 * width:.3f}mm")
    done = folder / "summary.json"
    if done.is_file():
        data = json.loads(done.read_text())
        if data.get("status") == "ok":
            return _record(width, data, folder, tag)
    try:
        data = run(sc, folder, overwrite=True, progress=False, comm=comm, quiet=True)
    except RunFailed as exc:
        return {"width_m": width, "status": "failed", "error": str(exc), "folder": str(folder),
                "role": tag}
    return _record(width, data, folder, tag)


def _record(width, data, folder, tag) -> dict:
    return {"width_m": width, "status": "ok", "q_m_kg_s": data["q_m_kg_s"],
            "arching": bool(data["arching"]), "stop_reason": data.get("stop_reason"),
            "folder": str(folder), "role": tag, "wall_s": data.get("wall_s"),
            "initial_density_kg_m3": data.get("initial_density_kg_m3")}


def critical_width(path: str | Path, out: str | Path, *, tol: float = 5e-4,
                   low: float | None = None, high: float | None = None,
                   widths: list[float] | None = None, overrides=(), comm=None,
                   say=None) -> dict:
    """Run the dichotomy and the extrapolation; returns (and writes) the summary."""
    from mpi4py import MPI

    from .design import critical_width_by_extrapolation

    comm = comm or MPI.COMM_WORLD
    # DOLFINx's PETSc initialises collectively over all ranks: import it on every rank now,
    # before the ranks go their own ways (a rank whose cases are all done would otherwise sit
    # in a barrier while another initialises PETSc, and both would wait for ever)
    import biomassfe.fem.compat  # noqa: F401
    size, rank = comm.size, comm.rank
    say = say or (lambda *a: print(*a, file=sys.stderr, flush=True) if rank == 0 else None)
    path = Path(path)
    out = Path(out)
    if not tol > 0:
        raise ScenarioError("--tol", tol, "(0, inf) m")
    data = config.read_toml(path)
    sc = config.from_dict(data, source=str(path), overrides=overrides, name=path.stem)
    if sc.kind != "hopper":
        raise ScenarioError("geometry", sc.kind, "a [hopper] scenario", str(path))
    g = sc.geometry
    w_max = 0.9 * g.bin_width
    h_out = g.cell_size * g.outlet_refinement
    lo = low if low is not None else max(2 * h_out, 0.004)
    hi = high if high is not None else min(max(8 * lo, 0.06), w_max)
    if not 0 < lo < hi < g.bin_width:
        raise ScenarioError("--low/--high", [lo, hi], f"0 < low < high < bin_width "
                            f"({g.bin_width:g} m)", str(path))
    if rank == 0:
        out.mkdir(parents=True, exist_ok=True)
    comm.barrier()
    t0 = time.perf_counter()
    runs: list[dict] = []

    def evaluate(ws, tag, decided=True):
        """Run the widths ws spread over the ranks; every rank gets every record."""
        if size > 1:
            mine = [w for i, w in enumerate(ws) if i % size == rank]
            res = [_one(data, str(path), overrides, w, out, tag, MPI.COMM_SELF, decided)
                   for w in mine]
            allres = comm.allgather(res)
            res = [r for part in allres for r in part]
        else:
            res = [_one(data, str(path), overrides, w, out, tag, comm, decided) for w in ws]
        res.sort(key=lambda r: r["width_m"])
        for r in res:
            if r["status"] != "ok":
                raise RuntimeError(f"W = {1e3 * r['width_m']:.3f} mm: the run failed "
                                   f"({r['error']}); see {r['folder']}")
            say(f"[wcr] W = {1e3 * r['width_m']:.3f} mm: "
                f"{'arching' if r['arching'] else 'flowing'} (q = {r['q_m_kg_s']:.3g} kg/s)")
        runs.extend(res)
        return res

    def bracket():
        """(widest arching width below the narrowest flowing one, narrowest flowing width)
        over every run so far (None where there is none)."""
        flow = [r["width_m"] for r in runs if not r["arching"]]
        hi_ = min(flow) if flow else None
        arch = [r["width_m"] for r in runs if r["arching"] and (hi_ is None or
                                                                r["width_m"] < hi_)]
        if flow and any(r["arching"] and r["width_m"] > hi_ for r in runs):
            say("[wcr] note: arching above the narrowest flowing width (not monotonic); the "
                "bracket uses the narrowest flowing width")
        return (max(arch) if arch else None), hi_

    # bracket: an arching low and a flowing high
    evaluate([lo, hi], "bracket")
    a, f = bracket()
    while a is None:
        lo = 0.5 * (f if f is not None else lo)
        if lo < 1e-3:
            raise RuntimeError(f"no arching down to W = {1e3 * lo:.2f} mm: no critical width "
                               "above 1 mm")
        evaluate([lo], "bracket")
        a, f = bracket()
    while f is None:
        hi = min(2 * hi, w_max)
        evaluate([hi], "bracket")
        a, f = bracket()
        if f is None and hi >= w_max:
            raise RuntimeError(f"arching up to W = {1e3 * hi:.1f} mm (0.9 of the bin width)")
    lo, hi = a, f
    while hi - lo > 2 * tol:
        k = size
        evaluate([lo + (hi - lo) * (i + 1) / (k + 1) for i in range(k)], "dichotomy")
        lo, hi = bracket()
    w_cr = 0.5 * (lo + hi)
    say(f"[wcr] dichotomy: W_cr = {1e3 * w_cr:.2f} +- {1e3 * 0.5 * (hi - lo):.2f} mm")
    ws = widths or [f * w_cr for f in (1.5, 2.0, 2.5, 3.0)]
    ws = [w for w in ws if w < w_max]
    ext = evaluate(ws, "extrapolation", decided=False)
    flowing = [r for r in ext if not r["arching"]]
    w_ext, w_err, note = None, None, None
    if len(flowing) >= 2:
        try:
            w_ext, w_err = critical_width_by_extrapolation(
                np.array([r["width_m"] for r in flowing]),
                np.array([r["q_m_kg_s"] for r in flowing]))
            say(f"[wcr] extrapolated: W_cr = {1e3 * w_ext:.2f} mm " + _error_text(w_err))
        except ValueError as exc:
            note = f"no extrapolation: {exc}"
    else:
        note = (f"no extrapolation: {len(flowing)} of {len(ext)} extrapolation runs flowed "
                "(at least 2 needed)")
    if note:
        say(f"[wcr] {note}")
    # a designer's bound: every run wider than the widest one that arched flowed
    widest = max(r["width_m"] for r in runs if r["arching"])
    monotonic = widest < hi
    if not monotonic:
        say(f"[wcr] not monotonic: W = {1e3 * widest:.2f} mm arched, above the dichotomy's "
            f"W_cr; every run wider than that flowed")
    c_t = sc.material.tensile_strength
    length = None
    if c_t > 0.0:
        from .hopper import G

        rho0 = runs[0]["initial_density_kg_m3"]
        length = c_t / (rho0 * G)
        say(f"[wcr] W_cr = {1e3 * w_cr:.2f} mm = {w_cr / length:.2f} c_t / (rho_0 g), with "
            f"c_t / (rho_0 g) = {1e3 * length:.2f} mm the length the tensile strength c_t = "
            f"{c_t:g} Pa gives an arch; {w_cr / h_out:.2f} outlet cells of {1e3 * h_out:.2f} mm")
    else:
        say(f"[wcr] W_cr = {w_cr / h_out:.2f} outlet cells of {1e3 * h_out:.2f} mm: it follows "
            f"the mesh at the outlet (a cohesionless bulk has no length to set it; "
            f"material.tensile_strength gives one; docs/hopper.md, section 4)")
    summary = {"w_cr_m": w_cr, "w_cr_tolerance_m": 0.5 * (hi - lo), "w_cr_bounds_m": [lo, hi],
               "outlet_cell_m": h_out, "w_cr_in_outlet_cells": w_cr / h_out,
               "tensile_strength_Pa": c_t, "cohesive_length_m": length,
               "widest_arching_m": widest, "monotonic": monotonic,
               "w_cr_extrapolated_m": w_ext, "w_cr_extrapolated_stderr_m": w_err,
               "extrapolation_note": note,
               "tol_m": tol, "ranks": size, "wall_s": time.perf_counter() - t0,
               "scenario": str(path), "overrides": list(overrides), "runs": runs}
    if rank == 0:
        from .runner import _finite, write_json

        write_json(out / "summary.json", _finite(summary))
        _plot(out, runs, w_cr, w_ext)
    return summary


def _plot(out: Path, runs: list[dict], w_cr: float, w_ext: float | None) -> None:
    from . import plots

    pts = [{"W": r["width_m"], "q": r["q_m_kg_s"]} for r in runs if r["status"] == "ok"]
    plots.plot_rate_vs_width(pts, out / "rate_vs_width.png", reference=None,
                             title=f"W_cr = {1e3 * w_cr:.2f} mm (dichotomy)"
                             + ("" if w_ext is None else f", {1e3 * w_ext:.2f} mm (line)"))
