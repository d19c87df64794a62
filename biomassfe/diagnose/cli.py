"""``biomassfe diagnose`` and ``biomassfe diagnose-benchmark``.

::

    biomassfe diagnose REC.csv [REC2.csv ...] --model hypoplastic --params pine-as-ground \\
        --json OUT.json --report OUT_DIR [--mechanisms creep,cohesion] [--free phi_c,h_s]
        [--max-rows 60] [--seed 0] [--quiet]
    biomassfe diagnose-benchmark [--per-mechanism 6] [--controls 6] [--seed N] [--jobs 2]
        [--out DIR] [--quick] [--variants] [--profile lab|classic]

``diagnose`` prints a short plain-language verdict (and, unless ``--quiet``, a line per
step), writes the JSON contract of :meth:`biomassfe.diagnose.pipeline.Diagnosis.as_dict` to
``--json`` (an existing file is replaced) and figures plus ``report.md`` to ``--report`` (a
folder; files of the same names there are replaced). Exit code 0 on a verdict (any verdict), 2
for invalid input (an unreadable recording or one given twice, an unknown model or set, a
parameter file missing a parameter, an output path that cannot be written). The input is
checked before the diagnosis starts (:mod:`biomassfe.cli_checks`), so no verdict is lost to an
output path that cannot be written.

``diagnose-benchmark`` generates the synthetic cases (:mod:`biomassfe.diagnose.synthetic`),
diagnoses them and prints the confusion matrix and the figures; with ``--out`` it writes
``benchmark.json`` and ``benchmark.md``. Exit code 0 when it ran (the targets are reported,
not enforced: a benchmark measures).

``biomassfe/cli.py`` calls :func:`register` with its subparsers.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path


def register(subparsers) -> None:
    """Add ``diagnose`` and ``diagnose-benchmark`` to ``subparsers``."""
    p = subparsers.add_parser(
        "diagnose", help="find the physics a model misses in element-test recordings",
        description="Calibrate the base model on the recordings, decide whether a mismatch "
                    "beyond noise remains, locate it and attribute it to a candidate mechanism "
                    "(creep, cohesion, small-strain stiffness, rate dependence, particle "
                    "compliance) or say none / unexplained.",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("recordings", nargs="+", type=Path, help="recording CSV files")
    p.add_argument("--model", default="hypoplastic", help="base constitutive model")
    p.add_argument("--params", default="pine-as-ground",
                   help="start parameter set: a name or a [[set]] TOML file, e.g. a fitted.toml "
                        "of biomassfe calibrate (default: %(default)s)")
    p.add_argument("--json", type=Path, default=None,
                   help="write the diagnosis as JSON to this file (replaced if it exists)")
    p.add_argument("--report", type=Path, default=None,
                   help="write figures and report.md into this folder (files of the same names "
                        "are replaced)")
    p.add_argument("--mechanisms", default="",
                   help="comma-separated candidates (default: every applicable mechanism)")
    p.add_argument("--free", default="",
                   help="comma-separated base parameters to calibrate (default per model)")
    p.add_argument("--max-rows", type=int, default=None,
                   help="rows per recording used while fitting (default 60; 0: all)")
    p.add_argument("--seed", type=int, default=0, help="seed of every random choice")
    p.add_argument("--time-budget", type=float, default=None, metavar="S",
                   help="seconds the candidate refits, held-out checks and standard errors "
                        "may take in all (default: 51, or 7 per thousand rows of all the "
                        "recordings where that is more)")
    p.add_argument("--quiet", action="store_true", help="print the verdict only")
    p.set_defaults(func=run)

    b = subparsers.add_parser(
        "diagnose-benchmark", help="run the diagnosis on synthetic cases with a known truth",
        description="Generate recordings from a truth model with one hidden mechanism (random "
                    "strength, 1 % noise, lab-like programs) and controls without, diagnose "
                    "them, print the confusion matrix, recovery, false alarms, RMSE reduction "
                    "and localisation.")
    b.add_argument("--per-mechanism", type=int, default=6, help="cases per mechanism")
    b.add_argument("--controls", type=int, default=6, help="control cases (no mechanism)")
    b.add_argument("--mechanisms", default="", help="comma-separated subset of mechanisms")
    b.add_argument("--seed", type=int, default=20160739, help="benchmark seed")
    b.add_argument("--jobs", type=int, default=None,
                   help="worker processes (default: min(4, CPUs)); each case runs on one core")
    b.add_argument("--out", type=Path, default=None,
                   help="write benchmark.json and benchmark.md here")
    b.add_argument("--quick", action="store_true",
                   help="two cases per mechanism and two controls")
    b.add_argument("--variants", action="store_true",
                   help="hide mechanisms written differently from the library's "
                        "(biomassfe.diagnose.variants) instead of the library's own")
    b.add_argument("--profile", choices=("lab", "classic"), default="lab",
                   help="how the recordings are made: 'lab' (default: noise on every channel, "
                        "the driven ones too, staged programs from zero load, 1,000-2,300 rows"
                        " per recording, four recordings) or 'classic' (noise on the measured"
                        " columns only, a few hundred rows, three recordings)")
    b.set_defaults(func=run_benchmark)


def _settings(args):
    from biomassfe.cli_checks import check_max_rows

    from .problem import Settings

    s = Settings(seed=int(getattr(args, "seed", 0) or 0))
    max_rows = getattr(args, "max_rows", None)
    check_max_rows(max_rows)
    if max_rows is not None:
        s = dataclasses.replace(s, max_rows=int(max_rows) or None)
    budget = getattr(args, "time_budget", None)
    if budget is not None:
        if not budget > 0:
            raise ValueError(f"--time-budget = {budget!r} s; allowed: > 0")
        s = dataclasses.replace(s, time_budget_s=float(budget))
    return s


def run(args) -> int:
    from biomassfe.cli_checks import (
        check_output_dir,
        check_output_file,
        check_recording_e0,
        resolve_params,
    )
    from biomassfe.recordings import read_recordings

    from .fitting import ReplayFailure
    from .pipeline import diagnose
    from .report import write_report

    try:
        settings = _settings(args)
        if args.json is not None:
            check_output_file(args.json, "--json", inputs=args.recordings)
        if args.report is not None:
            check_output_dir(args.report, "--report")
        start, _ = resolve_params(args.model, args.params)
        recs = read_recordings(args.recordings)
        for rec in recs:
            check_recording_e0(start, rec, f"{args.model}, {args.params}")
    except ValueError as exc:  # RecordingError and UsageError included
        print(f"biomassfe diagnose: {exc}", file=sys.stderr)
        return 2
    mechs = [m.strip() for m in args.mechanisms.split(",") if m.strip()] or None
    free = [f.strip() for f in args.free.split(",") if f.strip()] or None
    say = None if args.quiet else (lambda s: print(f"  {s}", flush=True))
    t0 = time.perf_counter()
    try:
        diag = diagnose(recs, args.model, args.params, free=free, mechanisms=mechs,
                        settings=settings, progress=say)
    except ReplayFailure as exc:
        print(f"biomassfe diagnose: {exc}", file=sys.stderr)
        return 1
    except (KeyError, ValueError, TypeError) as exc:
        print(f"biomassfe diagnose: {exc}", file=sys.stderr)
        return 2
    print(diag.summary)
    if not args.quiet:
        print(f"  verdict: {diag.verdict}; {time.perf_counter() - t0:.1f} s")
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(diag.as_dict(), indent=2), encoding="utf-8")
        if not args.quiet:
            print(f"  wrote {args.json}")
    if args.report is not None:
        files = write_report(diag, args.report)
        if not args.quiet:
            print(f"  wrote {files['report']} and {len(files['fits']) * 2 + 1} figures")
    return 0


def run_benchmark(args) -> int:
    from .benchmark import default_jobs, format_summary, write_benchmark
    from .benchmark import run_benchmark as bench
    from .synthetic import MECHANISMS
    from .variants import VARIANTS

    default = list(VARIANTS) if args.variants else list(MECHANISMS)
    mechs = [m.strip() for m in args.mechanisms.split(",") if m.strip()] or default
    unknown = [m for m in mechs if m not in MECHANISMS]
    if unknown:
        print(f"biomassfe diagnose-benchmark: unknown mechanism(s) {unknown}; known: "
              f"{list(MECHANISMS)}", file=sys.stderr)
        return 2
    per, ctrl = (2, 2) if args.quick else (args.per_mechanism, args.controls)
    jobs = args.jobs or default_jobs()
    print(f"diagnosing {per * len(mechs) + ctrl} synthetic cases ({per} per mechanism, {ctrl} "
          f"controls) in {jobs} process(es)", flush=True)

    def progress(r):
        print(f"  {r['case']['name']:28s} truth {r['truth']:24s} verdict {r['verdict']:24s} "
              f"RMSE {r['rmse_before']:.4f} -> {r['rmse_after']:.4f}  {r['seconds']:.1f} s",
              flush=True)

    result = bench(per, ctrl, args.seed, jobs, mechs, progress=progress,
                   variant=args.variants, profile=args.profile)
    print()
    print(format_summary(result["summary"]))
    if args.out is not None:
        files = write_benchmark(result, args.out)
        print(f"wrote {files['json']} and {files['markdown']}")
    return 0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="biomassfe")
    sub = parser.add_subparsers(dest="command")
    register(sub)
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    return int(args.func(args))


if __name__ == "__main__":
    sys.exit(main())
