"""``biomassfe element ...``: element tests and replays from the command line.

``biomassfe.cli`` calls :func:`register` with its subparsers; every ``element`` subcommand sets
``func(args) -> int`` (0 success, 1 the simulation failed, 2 invalid input). Examples::

    biomassfe element oedometer --e0 0.55 --levels 300kPa,10kPa --params karlsruhe-sand
    biomassfe element isotropic --e0 1.3 --to-pressure 100kPa
    biomassfe element triaxial --e0 0.8 --cell-pressure 100kPa --axial-strain 0.2 \\
        --params kfs-published
    biomassfe element simple-shear --e0 1.2 --normal-stress 5kPa --shear-strain 1 \\
        --pre-shear-normal-stress 10kPa --pre-shear-strain 1
    biomassfe element replay kfs_TMD1.csv --params kfs-published

Each writes ``<test>.csv`` (recording format) and ``<test>.png`` into ``--out`` (default
``outputs/element``; files of those names there are replaced) and prints a summary. Stresses
accept ``Pa``, ``kPa`` or ``MPa`` suffixes. ``--params`` takes a named set or a ``[[set]]``
TOML file such as the ``fitted.toml`` of ``biomassfe calibrate``. The input is checked before
anything runs (:mod:`biomassfe.cli_checks`): the parameters, ``--set`` keys, ``--e0`` (or the
recording's ``# e0:``) against the model's limits, and that ``--out`` can be written.
"""

from __future__ import annotations

import argparse
import re
import sys
import time
from pathlib import Path

import numpy as np

_UNITS = {"pa": 1.0, "kpa": 1e3, "mpa": 1e6}


def stress_value(text: str) -> float:
    """``"300kPa"`` -> 300000.0; a bare number is Pa."""
    m = re.fullmatch(r"\s*([-+0-9.eE]+)\s*([A-Za-z]*)\s*", str(text))
    if not m:
        raise argparse.ArgumentTypeError(f"{text!r} is not a stress (e.g. 300kPa, 3e5)")
    unit = m.group(2).lower() or "pa"
    if unit not in _UNITS:
        raise argparse.ArgumentTypeError(f"{text!r}: unit {m.group(2)!r} is not one of Pa, kPa, "
                                         "MPa")
    try:
        return float(m.group(1)) * _UNITS[unit]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a stress (e.g. 300kPa)") from None


def stress_list(text: str) -> list[float]:
    return [stress_value(t) for t in str(text).split(",") if t.strip()]


def float_list(text: str) -> list[float]:
    try:
        return [float(t) for t in str(text).split(",") if t.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a comma-separated list of numbers"
                                         ) from None


def _override(text: str) -> tuple[str, object]:
    if "=" not in text:
        raise argparse.ArgumentTypeError(f"{text!r}: expected KEY=VALUE (e.g. rtol=1e-6)")
    k, v = text.split("=", 1)
    try:
        return k.strip(), float(v)
    except ValueError:
        return k.strip(), v.strip()


def _model_options(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("model")
    g.add_argument("--model", default="hypoplastic", help="constitutive model (default: "
                   "%(default)s)")
    g.add_argument("--params", default="pine-as-ground", help="named parameter set or a "
                   "[[set]] TOML file, e.g. a fitted.toml of biomassfe calibrate (default: "
                   "%(default)s)")
    g.add_argument("--set", dest="overrides", action="append", type=_override, default=[],
                   metavar="KEY=VALUE", help="override a model parameter (repeatable), e.g. "
                   "--set rtol=1e-6 --set integrator=euler")
    p.add_argument("--out", default="outputs/element", help="output folder; files of the same "
                   "names there are replaced (default: %(default)s)")
    p.add_argument("--no-plot", action="store_true", help="write the CSV only")


def register(subparsers) -> argparse.ArgumentParser:
    """Add the ``element`` command (with its tests) to ``subparsers``; returns its parser."""
    p = subparsers.add_parser(
        "element", help="element tests at one material point, and replay of recordings",
        description="Element tests at one material point (oedometer, isotropic compression, "
        "drained triaxial, plane-strain simple shear) with the same constitutive model the "
        "solver uses, and replay of laboratory recordings.")
    sub = p.add_subparsers(dest="element_test", metavar="TEST", required=True)

    def common(q, e0=True):
        if e0:
            q.add_argument("--e0", type=float, required=True, help="initial void ratio")
            q.add_argument("--p0", type=stress_value, default=10.0,
                           help="initial isotropic pressure (default 10 Pa, thesis sec. 2.2.2)")
            q.add_argument("--rows", type=int, default=None,
                           help="rows per stage in the output")
        _model_options(q)
        q.set_defaults(func=run)

    q = sub.add_parser("oedometer", help="oedometric compression (radial strain zero)")
    q.add_argument("--levels", type=stress_list, default=[300e3, 10e3],
                   help="axial stresses visited in order (default 300kPa,10kPa: load and "
                   "unload)")
    q.add_argument("--control", choices=("stress", "strain"), default="stress")
    q.add_argument("--hold", type=float_list, default=[0.0],
                   help="hold after each level, s (one value or one per level)")
    q.add_argument("--K0", type=float, default=1.0, help="initial lateral/axial stress ratio")
    common(q)

    q = sub.add_parser("isotropic", help="isotropic compression")
    g = q.add_mutually_exclusive_group(required=True)
    g.add_argument("--to-pressure", type=stress_value, help="final mean pressure")
    g.add_argument("--to-volumetric-strain", type=float, help="final volumetric strain")
    q.add_argument("--control", choices=("stress", "strain"), default="stress")
    common(q)

    q = sub.add_parser("triaxial", help="drained triaxial compression or extension")
    q.add_argument("--cell-pressure", type=stress_value, required=True)
    q.add_argument("--axial-strain", type=float, default=0.2,
                   help="final axial strain, compression positive; negative = extension")
    q.add_argument("--extension", action="store_true",
                   help="triaxial extension (the axial strain magnitude is applied as "
                   "stretching)")
    q.add_argument("--consolidate", action="store_true",
                   help="consolidate isotropically from --p0 first (e0 is then before "
                   "consolidation)")
    common(q)

    q = sub.add_parser("simple-shear", help="plane-strain simple shear at constant normal "
                       "stress (ring-shear surrogate, thesis sec. 2.3.3)")
    q.add_argument("--normal-stress", type=stress_value, required=True)
    q.add_argument("--shear-strain", type=float, default=1.0)
    q.add_argument("--pre-shear-normal-stress", type=stress_value, default=None)
    q.add_argument("--pre-shear-strain", type=float, default=None)
    q.add_argument("--K0", type=float, default=1.0, help="initial lateral/normal stress ratio")
    common(q)

    q = sub.add_parser("replay", help="replay a recording with the model and compare")
    q.add_argument("recording", help="recording CSV (biomassfe format)")
    q.add_argument("--substeps-per-row", type=int, default=None,
                   help="driver steps between rows (default: automatic)")
    common(q, e0=False)
    return p


def _build_program(args):
    from . import programs as P

    rows = {} if args.rows is None else {"rows_per_stage": args.rows}
    t = args.element_test
    if t == "oedometer":
        hold = args.hold[0] if len(args.hold) == 1 else args.hold
        return P.oedometer(args.levels, e0=args.e0, p0_Pa=args.p0, K0=args.K0,
                           control=args.control, hold_s=hold, **rows)
    if t == "isotropic":
        return P.isotropic(e0=args.e0, p0_Pa=args.p0, to_pressure_Pa=args.to_pressure,
                           to_volumetric_strain=args.to_volumetric_strain,
                           control=args.control, **rows)
    if t == "triaxial":
        ea = -abs(args.axial_strain) if args.extension else args.axial_strain
        return P.triaxial(args.cell_pressure, ea, e0=args.e0, p0_Pa=args.p0,
                          consolidate=args.consolidate, **rows)
    if t == "simple-shear":
        return P.simple_shear(args.normal_stress, args.shear_strain, e0=args.e0, p0_Pa=args.p0,
                              K0=args.K0, pre_shear_normal_stress_Pa=args.pre_shear_normal_stress,
                              pre_shear_strain=args.pre_shear_strain, **rows)
    raise ValueError(f"unknown element test {t!r}")


def _fmt(name: str, v: float) -> str:
    if name.endswith("_Pa"):
        return f"{name[:-3]} {v / 1e3:.4g} kPa"
    return f"{name} {v:.4g}"


def compare(rec, model_rec) -> dict[str, tuple[float, float]]:
    """Per column: RMS and largest difference of the model from the recording, relative to
    the recorded range of the column (the seating rows of a replay left out)."""
    out = {}
    k = int(model_rec.meta.get("seating_rows", 0))  # seating rows are not compared
    for name, v in rec.columns.items():
        if name in ("time_s", "stage"):
            continue
        m = model_rec.columns[name][k:]
        v = v[k:]
        span = float(np.ptp(v)) or float(np.abs(v).max()) or 1.0
        d = m - v
        out[name] = (float(np.sqrt(np.mean(d**2)) / span), float(np.abs(d).max() / span))
    return out


def _print_control(rec) -> None:
    if not rec.staged:
        print(f"  control: {rec.control}")
    for k, text in rec.stage_controls().items():
        print(f"  control[{k}]: {text}")


def run(args) -> int:
    """Run one ``element`` subcommand; returns the exit status."""
    import constitutive
    from biomassfe.cli_checks import (
        check_e0,
        check_output_dir,
        check_recording_e0,
        resolve_params,
    )
    from biomassfe.recordings import RecordingError, read_recording, write_recording
    from constitutive import ParameterError

    from .driver import ConvergenceError
    from .output import run_program
    from .plot import plot_recording
    from .program import ProgramError
    from .replay import replay

    try:
        params, _ = resolve_params(args.model, args.params, args.overrides)
        out = check_output_dir(args.out, "--out")
        model = constitutive.get(args.model, params)
        label = f"{args.model}, {args.params}"
        if args.element_test == "replay":
            rec = read_recording(args.recording)
            check_recording_e0(params, rec, label)
        else:
            check_e0(params, args.e0, f"--e0 {args.e0:g}", label)
        t0 = time.perf_counter()
        if args.element_test == "replay":
            model_rec = replay(model, rec, substeps_per_row=args.substeps_per_row)
            elapsed = time.perf_counter() - t0
            stem = Path(args.recording).stem
            csv = out / f"{stem}_model.csv"
            write_recording(csv, model_rec)
            png = None
            if not args.no_plot:
                png = plot_recording([rec, model_rec], out / f"{stem}_replay.png",
                                     labels=[stem, f"model ({label})"])
            print(f"replay of {args.recording} ({rec.test}, {rec.n} rows) with {label}: "
                  f"{elapsed:.2f} s")
            _print_control(rec)
            if "seating_floor_Pa" in model_rec.meta:
                m = model_rec.meta
                print(f"  seating floor {m['seating_floor_Pa']:g} Pa: "
                      f"{int(m['seating_rows'])} seating row(s) not replayed, "
                      f"{int(m['floor_rows'])} later row(s) held at the floor")
            print("  column                 rms error   max error   (relative to the "
                  "recorded range)")
            for name, (rms, mx) in compare(rec, model_rec).items():
                print(f"  {name:<22s} {rms:9.3g}   {mx:9.3g}")
        else:
            program = _build_program(args)
            rec = run_program(model, program)
            elapsed = time.perf_counter() - t0
            stem = args.element_test.replace("-", "_")
            csv = out / f"{stem}.csv"
            write_recording(csv, rec)
            png = None
            if not args.no_plot:
                png = plot_recording(rec, out / f"{stem}.png", labels=[label])
            print(f"{program.name} with {label}: {rec.n} rows, {elapsed:.2f} s")
            _print_control(rec)
            final = ", ".join(_fmt(k, v[-1]) for k, v in rec.columns.items())
            print(f"  final: {final}")
        print(f"  wrote {csv}")
        if png is not None:
            print(f"        {png}")
        return 0
    except ConvergenceError as exc:
        print(f"error: the simulation failed: {exc}", file=sys.stderr)
        return 1
    except (RecordingError, ProgramError, ParameterError, KeyError, ValueError,
            OSError) as exc:
        msg = exc.args[0] if isinstance(exc, KeyError) and exc.args else exc
        print(f"error: {msg}", file=sys.stderr)
        return 2


def main(argv: list[str] | None = None) -> int:
    """Standalone entry: ``python -m biomassfe.lab.cli element ...``."""
    parser = argparse.ArgumentParser(prog="biomassfe")
    register(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
