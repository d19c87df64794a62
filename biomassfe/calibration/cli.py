"""``biomassfe calibrate``: fit model parameters to recordings and write the fitted set.

::

    biomassfe calibrate REC.csv [REC.csv ...] --model hypoplastic --params kfs-published \\
        --free phi_c,h_s,n --out DIR [--bounds h_s=1e9:1e10] [--tie e_i0=e_c0] \\
        [--max-rows 80] [--multistart 1] [--seed 0] [--max-nfev N] [--oedometer-hs-n]

Writes into ``DIR``: ``fitted.toml`` (a ``[[set]]`` table in the format of
``constitutive/parameters/*.toml``; copy it there to use the set by name), ``summary.json``
(parameters, standard errors, RMSE before and after, per recording) and ``fit_<recording>.png``
(recording vs start vs fitted). ``--params`` also accepts such a TOML file. With
``--oedometer-hs-n`` the Herle-Gudehus estimate of ``h_s`` and ``n`` (thesis Eq. 2.3) from the
oedometer recordings among the inputs is reported too (and, with ``--start-from-analytic``,
used as the start); without ``--free`` only the analytic steps run.

The input is checked before any fitting (:mod:`biomassfe.cli_checks`): ``--out`` must be a
folder that can be written (files of the names above there are replaced), every recording must
be valid and given once, ``--columns`` must name columns of every recording, ``--params`` must
give every parameter of the model, and each ``# e0:`` must lie within the start set's limits.

The lead's ``biomassfe/cli.py`` calls :func:`register` with its subparsers; ``python -m
biomassfe.calibration.cli ...`` runs the same command stand-alone.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
from pathlib import Path

import numpy as np

import constitutive


def register(subparsers) -> argparse.ArgumentParser:
    """Add ``calibrate`` to ``subparsers``; its ``func(args)`` returns the exit code."""
    p = subparsers.add_parser(
        "calibrate", help="fit material parameters to element-test recordings",
        description="Fit material parameters to element-test recordings by simulation and "
                    "write the fitted set (thesis sec. 2.3; see biomassfe.calibration).",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    add_arguments(p)
    p.set_defaults(func=run)
    return p


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("recordings", nargs="+", type=Path, help="recording CSV files")
    p.add_argument("--model", default="hypoplastic", help="registered constitutive model")
    p.add_argument("--params", default=None,
                   help="start parameter set: a name (constitutive.parameter_sets) or a TOML file")
    p.add_argument("--free", default="",
                   help="comma-separated parameters to fit, e.g. phi_c,h_s,n (none: analytic only)")
    p.add_argument("--bounds", default="",
                   help="NAME=LO:HI,... fitting bounds in parameter units (default: field bounds, "
                        "tightened)")
    p.add_argument("--tie", default="",
                   help="DEP=LEAD,... keep DEP at its start ratio to LEAD (e.g. e_i0=e_c0)")
    p.add_argument("--columns", default="",
                   help="comma-separated columns to compare (default: the response columns)")
    p.add_argument("--max-rows", type=int, default=80,
                   help="subsample each recording to this many rows while fitting (0: all)")
    p.add_argument("--multistart", type=int, default=1, help="number of least-squares starts")
    p.add_argument("--seed", type=int, default=0, help="seed of the multi-start points")
    p.add_argument("--max-nfev", type=int, default=None,
                   help="residual evaluations per start (default 30 per free parameter)")
    p.add_argument("--weights", default="", help="comma-separated weight per recording")
    p.add_argument("--name", default=None, help="name of the fitted set (default: START-fitted)")
    p.add_argument("--out", type=Path, default=Path("calibration-out"),
                   help="output folder; files of the same names there are replaced")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    p.add_argument("--oedometer-hs-n", action="store_true",
                   help="also estimate h_s and n from the oedometer recordings (Eq. 2.3)")
    p.add_argument("--K0", type=float, default=0.05,
                   help="lateral stress ratio assumed by --oedometer-hs-n (thesis: 0.05)")
    p.add_argument("--start-from-analytic", action="store_true",
                   help="start the fit from the --oedometer-hs-n values of h_s and n")
    p.add_argument("--quiet", action="store_true", help="print only the summary lines")


# -- parameter files -------------------------------------------------------------------------
def load_start(model: str, spec: str | None):
    """The start parameters: None (defaults), a set name, or a TOML file of ``[[set]]`` tables
    (:func:`biomassfe.cli_checks.resolve_params`: a file must give every parameter)."""
    from biomassfe.cli_checks import resolve_params

    params, ps = resolve_params(model, spec)
    if ps is None:
        return params, None
    named = spec in constitutive.parameter_sets()
    return params, {"name": ps.name, "keys": list(ps.values), "material": ps.material,
                    "source": ps.source if named else ps.file}


def _fmt(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        return repr(float(f"{float(v):.6g}"))
    return json.dumps(str(v))


def parameters_toml(params, *, name: str, model: str, material: str, source: str,
                    keys=None, comment: str = "") -> str:
    """A ``[[set]]`` table in the format of ``constitutive/parameters/*.toml``.

    ``keys``: fields to write (default: every field); Pa-valued fields of at least 1 MPa are
    written with the ``_MPa`` suffix and those of at least 1 kPa with ``_kPa``, as the
    thesis files do; angles stay in degrees.
    """
    meta = {f.name: dict(f.metadata) for f in dataclasses.fields(params)}
    names = [f.name for f in dataclasses.fields(params)]
    if keys is not None:
        names = [n for n in names if n in set(keys)]
    lines = []
    for c in comment.splitlines():
        lines.append(f"# {c}".rstrip())
    lines += ["[[set]]", f"name = {json.dumps(name)}", f"model = {json.dumps(model)}",
              f"material = {json.dumps(material)}", f"source = {json.dumps(source)}",
              "[set.parameters]"]
    for n in names:
        v = getattr(params, n)
        if meta[n].get("unit") == "Pa" and isinstance(v, float) and abs(v) >= 1e3:
            if abs(v) >= 1e6:
                lines.append(f"{n}_MPa = {_fmt(v / 1e6)}")
            else:
                lines.append(f"{n}_kPa = {_fmt(v / 1e3)}")
        else:
            lines.append(f"{n} = {_fmt(v)}")
    return "\n".join(lines) + "\n"


def _parse_pairs(text: str) -> dict[str, str]:
    out = {}
    for item in filter(None, (t.strip() for t in text.split(","))):
        if "=" not in item:
            raise ValueError(f"expected NAME=VALUE, got {item!r}")
        k, v = item.split("=", 1)
        out[k.strip()] = v.strip()
    return out


def _parse_bounds(text: str) -> dict[str, tuple[float, float]]:
    out = {}
    for k, v in _parse_pairs(text).items():
        if ":" not in v:
            raise ValueError(f"--bounds {k}={v}: expected LO:HI")
        lo, hi = v.split(":", 1)
        out[k] = (float(lo), float(hi))
    return out


# -- plots -----------------------------------------------------------------------------------
_X_AXIS = {"triaxial": "axial_strain", "oedometer": "axial_stress_Pa",
           "simple_shear": "shear_strain", "isotropic": "mean_stress_Pa"}


def plot_fit(path: Path, rec, sims: dict, columns, title: str = "") -> None:
    """One PNG: each compared column against the test's x column; ``sims`` label -> recording."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    xname = _X_AXIS.get(rec.test, "time_s")
    if xname not in rec.columns:
        xname = next(iter(rec.columns))
    fig, axes = plt.subplots(1, len(columns), figsize=(4.2 * len(columns), 3.4), squeeze=False)
    for ax, c in zip(axes[0], columns, strict=True):
        ax.plot(rec.columns[xname], rec.columns[c], "k.", ms=3, label="recording")
        for (label, sim), style in zip(sims.items(), ("--", "-", ":", "-."), strict=False):
            if sim is None or isinstance(sim, Exception):
                continue
            ax.plot(sim.columns[xname], sim.columns[c], style, lw=1.5, label=label)
        ax.set_xlabel(xname)
        ax.set_ylabel(c)
        if xname.endswith("_Pa") and np.all(rec.columns[xname] > 0):
            ax.set_xscale("log")
    axes[0][0].legend(fontsize=8)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


# -- the command -----------------------------------------------------------------------------
def run(args: argparse.Namespace) -> int:
    """Run ``biomassfe calibrate``; returns the exit code (0 ok, 2 bad input)."""
    from biomassfe.cli_checks import (
        UsageError,
        check_max_rows,
        check_output_dir,
        check_recording_e0,
    )
    from biomassfe.recordings import RecordingError, read_recordings

    from . import fit as fitmod
    from .herle_gudehus import hs_n_from_recordings

    say = (lambda *a: None) if args.quiet else print
    try:
        check_max_rows(args.max_rows)
        check_output_dir(args.out, "--out")
        start, start_info = load_start(args.model, args.params)
        recs = read_recordings(args.recordings)
        free = [f.strip() for f in args.free.split(",") if f.strip()]
        bounds = _parse_bounds(args.bounds)
        ties = _parse_pairs(args.tie)
        columns = [c.strip() for c in args.columns.split(",") if c.strip()] or None
        for c in columns or ():
            for p, rec in zip(args.recordings, recs, strict=True):
                if c not in rec.columns:
                    raise UsageError(f"--columns {c}: no column {c!r} in {p}; it has "
                                     f"{list(rec.columns)}")
        label = f"{args.model}, {args.params or 'default parameters'}"
        for rec in recs:
            check_recording_e0(start, rec, label)
        weights = [float(w) for w in args.weights.split(",") if w.strip()] or None
    except (RecordingError, ValueError, KeyError, TypeError, OSError) as exc:
        print(f"biomassfe calibrate: {exc}", file=sys.stderr)
        return 2
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    summary: dict = {"model": args.model, "start_set": start_info["name"] if start_info else None,
                     "recordings": [str(p) for p in args.recordings]}

    if args.oedometer_hs_n or args.start_from_analytic:
        oed = [r for r in recs if r.test == "oedometer"]
        if not oed:
            print("biomassfe calibrate: --oedometer-hs-n needs oedometer recordings",
                  file=sys.stderr)
            return 2
        try:
            hn = hs_n_from_recordings(oed, K0=args.K0)
        except ValueError as exc:
            print(f"biomassfe calibrate: Eq. 2.3: {exc}", file=sys.stderr)
            return 2
        summary["analytic"] = {"hs_n": hn.as_dict()}
        print(f"Eq. 2.3 (K0 = {args.K0:g}, {len(hn.pairs)} pairs): h_s = {hn.h_s:.5g} Pa "
              f"(range {hn.h_s_range[0]:.4g}..{hn.h_s_range[1]:.4g}), n = {hn.n:.4f} "
              f"(range {hn.n_range[0]:.4f}..{hn.n_range[1]:.4f})")
        if args.start_from_analytic:
            start = dataclasses.replace(start, h_s=hn.h_s, n=hn.n)

    if not free:
        (out / "summary.json").write_text(json.dumps(_clean(summary), indent=2) + "\n")
        if "analytic" not in summary:
            print("biomassfe calibrate: nothing to do: give --free or --oedometer-hs-n",
                  file=sys.stderr)
            return 2
        return 0

    def progress(entry):
        if entry["eval"] % 10 == 0:
            say(f"  evaluation {entry['eval']}: RMSE {_rmse_text(entry['rmse'])}")

    try:
        res = fitmod.fit_parameters(
            args.model, recs, start, free=free, bounds=bounds or None, columns=columns,
            multistart=args.multistart, seed=args.seed, weights=weights,
            max_rows=args.max_rows or None, ties=ties or None, max_nfev=args.max_nfev,
            callback=progress)
    except (ValueError, TypeError) as exc:
        print(f"biomassfe calibrate: {exc}", file=sys.stderr)
        return 2

    base = start_info["name"] if start_info else "default"
    name = args.name or f"{base}-fitted"
    keys = None
    if start_info:
        keys = set(start_info["keys"]) | set(free) | set(ties)
    rmse_line = (f"RMSE (per column / column range) {_rmse_text(res.rmse_start)} -> "
                 f"{_rmse_text(res.rmse)} on {len(recs)} recordings")
    comment = (f"Fitted by biomassfe calibrate ({', '.join(free)} free) from {base}.\n"
               f"{rmse_line}.")
    toml_text = parameters_toml(
        res.params, name=name, model=args.model,
        material=start_info["material"] if start_info else "",
        source=f"biomassfe calibrate on {len(recs)} recordings, start {base}", keys=keys,
        comment=comment)
    (out / "fitted.toml").write_text(toml_text)
    summary.update(res.summary())
    summary["params"] = {f.name: getattr(res.params, f.name)
                         for f in dataclasses.fields(res.params)}
    summary["per_recording"] = [
        {"recording": str(p), "rmse_start": a, "rmse": b, "failed": f}
        for p, a, b, f in zip(args.recordings, res.rmse_per_recording_start,
                              res.rmse_per_recording, res.failures, strict=True)]
    summary["name"] = name
    (out / "summary.json").write_text(json.dumps(_clean(summary), indent=2) + "\n")

    if not args.no_plots:
        cls = constitutive.model_class(args.model)
        m_start, m_fit = cls(res.start_params), cls(res.params)
        sims_start = fitmod.simulate(m_start, recs)
        sims_fit = fitmod.simulate(m_fit, recs)
        for i, rec in enumerate(recs):
            stem = Path(args.recordings[i]).stem
            plot_fit(out / f"fit_{stem}.png", rec,
                     {"start": sims_start[i], "fitted": sims_fit[i]}, res.columns[i],
                     title=f"{stem}: RMSE {_rmse_text(res.rmse_per_recording_start[i], 3)}"
                           f" -> {_rmse_text(res.rmse_per_recording[i], 3)}")

    print(f"{args.model}: fitted {', '.join(free)} on {len(recs)} recordings "
          f"({res.n_evaluations} evaluations, {res.seconds:.1f} s)")
    for n in free:
        sd = res.stderr[n]
        sd_s = f" +- {sd:.3g}" if math.isfinite(sd) else " (not identifiable)"
        print(f"  {n:>8s}: {res.start_values[n]:.5g} -> {res.values[n]:.5g}{sd_s}")
    print(f"  {rmse_line}")
    if res.kept_start:
        print(f"  {res.message}")
    for p, a, b in zip(args.recordings, res.rmse_per_recording_start, res.rmse_per_recording,
                       strict=True):
        say(f"    {Path(p).name}: {_rmse_text(a)} -> {_rmse_text(b)}")
    for why in dict.fromkeys(w for w in res.failures_start + res.failures if w is not None):
        print(f"  replay failed: {why}")
    print(f"  wrote {out / 'fitted.toml'}, {out / 'summary.json'}"
          + ("" if args.no_plots else f" and {len(recs)} PNG plots"))
    return 0


def _rmse_text(v, digits: int = 4) -> str:
    """An RMSE, or 'failed' where a replay failed (no number is made up for it)."""
    return "failed" if v is None else f"{v:.{digits}f}"


def _clean(v):
    """JSON-ready copy: arrays to lists, non-finite numbers to None (strict JSON)."""
    if isinstance(v, dict):
        return {str(k): _clean(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_clean(x) for x in v]
    if isinstance(v, np.ndarray):
        return _clean(v.tolist())
    if isinstance(v, (np.floating, np.integer)):
        v = v.item()
    if isinstance(v, float):
        return v if math.isfinite(v) else None
    if v is None or isinstance(v, (bool, int, str)):
        return v
    return str(v)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="biomassfe")
    sub = parser.add_subparsers(dest="command", required=True)
    register(sub)
    args = parser.parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
