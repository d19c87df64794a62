"""``biomassfe run``, ``biomassfe sweep`` and ``biomassfe wcr``.

Exit codes: 0 done, 1 the simulation failed (summary.json says where and why), 2 invalid
input (nothing was run; the message names the file, key, value and allowed range), 130
interrupted (Ctrl-C; the last checkpoint is kept).
"""

from __future__ import annotations

import sys
from pathlib import Path


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "run", help="run a scenario file (hopper discharge, ...)",
        description="Run a scenario file into an output folder: progress bar, summary.json, "
        "history.csv, XDMF fields, plots and pictures. Example: biomassfe run "
        "demos/scenarios/pilot_hopper.toml --out runs/pilot --set hopper.outlet_width=0.04")
    p.add_argument("scenario", nargs="?", help="scenario TOML file")
    p.add_argument("--out", type=Path, help="output folder (new or empty, or --resume)")
    p.add_argument("--set", dest="overrides", action="append", default=[],
                   metavar="TABLE.KEY=VALUE", help="override a key (repeatable), e.g. "
                   "hopper.outlet_width=0.04 or material.integrator=euler")
    p.add_argument("--resume", action="store_true",
                   help="continue the run in --out from its last checkpoint")
    p.add_argument("--overwrite", action="store_true",
                   help="replace the results already in --out")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--keys", action="store_true",
                   help="list every scenario key with its default and range, and exit")
    p.set_defaults(func=_run)

    s = subparsers.add_parser(
        "sweep", help="run a grid of scenario variants (a sweep file)",
        description="Run every case of a sweep file (a scenario and the keys to vary) into "
        "DIR/cases/, then DIR/table.csv and the charts. Under mpirun the cases are spread "
        "over the ranks (or each case over all ranks: [sweep] parallel = \"each\"). Finished "
        "cases are skipped on a restart.")
    s.add_argument("sweep", help="sweep TOML file")
    s.add_argument("--out", type=Path, required=True, help="output folder")
    s.add_argument("--overwrite", action="store_true", help="run finished cases again")
    s.add_argument("--no-progress", action="store_true", help="no progress bars")
    s.set_defaults(func=_sweep)

    w = subparsers.add_parser(
        "wcr", help="critical outlet width of a hopper scenario (dichotomy + extrapolation)",
        description="The critical outlet width W_cr of a hopper scenario by the dichotomy "
        "method (thesis sec. 3.2.3) and by extrapolating the q_m-W line (sec. 3.4.1).")
    w.add_argument("scenario", help="hopper scenario TOML file")
    w.add_argument("--out", type=Path, required=True, help="output folder")
    w.add_argument("--tol", type=float, default=5e-4, help="half width of the final bracket, "
                   "m (default %(default)s)")
    w.add_argument("--low", type=float, default=None, help="first arching guess, m")
    w.add_argument("--high", type=float, default=None, help="first flowing guess, m")
    w.add_argument("--widths", default=None, help="comma-separated flowing widths (m) for the "
                   "extrapolation (default 1.5, 2, 2.5, 3 x W_cr)")
    w.add_argument("--set", dest="overrides", action="append", default=[],
                   metavar="TABLE.KEY=VALUE", help="override a scenario key (repeatable)")
    w.set_defaults(func=_wcr)


def _err(msg: str) -> int:
    print(f"biomassfe: error: {msg}", file=sys.stderr)
    return 2


def _run(args) -> int:
    from . import config
    from .config import ScenarioError
    from .runner import RunFailed, run

    if args.keys:
        print(config.reference())
        return 0
    if not args.scenario or args.out is None:
        return _err("run needs a SCENARIO file and --out DIR (see biomassfe run --help)")
    try:
        # a resumed run checks that only run.* and output.* keys differ from the resolved
        # scenario it started with (DIR/scenario.toml, which loads as it is)
        sc = config.load(args.scenario, args.overrides)
        summary = run(sc, args.out, resume=args.resume, overwrite=args.overwrite,
                      progress=not args.no_progress)
    except ScenarioError as exc:
        return _err(str(exc))
    except RunFailed as exc:
        print(f"biomassfe: the simulation failed: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("biomassfe: interrupted", file=sys.stderr)
        return 130
    _print_summary(summary, args.out)
    return 0


#: a remesh that handed on more than this share of the mass is named in the printed summary
CUT_NOTE_SHARE = 0.05


def cut_note(s: dict) -> str | None:
    """What to tell of a run's largest remesh cut (``summary.json`` ``remesh_handed_on``), if
    it handed on more than :data:`CUT_NOTE_SHARE` of the mass."""
    cut = s.get("remesh_handed_on") or {}
    if cut.get("max_share", 0.0) <= CUT_NOTE_SHARE:
        return None
    area = cut.get("max_area_change")
    size = f"{-100 * area:.0f} % of the material's area" if area is not None else "a part"
    return (f"a remesh at t = {cut['max_at_s']:.3g} s cut {size} (tongues, folds or crumbs "
            f"its boundary lost) and handed {100 * cut['max_share']:.0f} % of the mass on to "
            "the cells around")


def _print_summary(s: dict, out) -> None:
    from mpi4py import MPI

    from .runner import experiment_class

    if MPI.COMM_WORLD.rank != 0:
        return
    air, c_t = s.get("pore_air"), s.get("parameters", {}).get("c_t")
    extras = (f", pore air (d = {1e3 * air['particle_size_m']:.2g} mm)" if air else "") + \
        (f", tensile strength {c_t:g} Pa" if c_t else "")
    lines = [f"{s['scenario']}: {s['model']} ({s['params']}){extras}, {s['cells']} cells, "
             f"{s['steps']} steps, {s['wall_s']:.1f} s wall, stopped: {s['stop_reason']}"]
    lines += experiment_class(s["kind"]).summary_lines(s)
    note = cut_note(s)
    if note:
        lines.append(f"  note: {note}")
    lines.append(f"  results in {out}/ (summary.json, history.csv, plots/, pictures/, fields/)")
    print("\n".join(lines))


def _sweep(args) -> int:
    from .config import ScenarioError
    from .sweep import run_sweep

    try:
        rows = run_sweep(args.sweep, args.out, progress=not args.no_progress,
                         overwrite=args.overwrite)
    except ScenarioError as exc:
        return _err(str(exc))
    except KeyboardInterrupt:
        print("biomassfe: interrupted; run the same command again to continue", file=sys.stderr)
        return 130
    if rows:
        bad = [r for r in rows if r.get("status") != "ok"]
        print(f"{len(rows) - len(bad)}/{len(rows)} cases done; table: {args.out}/table.csv")
        if bad:
            print("failed or not run: " + ", ".join(r["case"] for r in bad))
            return 1
    return 0


def _wcr(args) -> int:
    from .config import ScenarioError
    from .wcr import critical_width

    widths = None
    if args.widths:
        try:
            widths = [float(x) for x in args.widths.split(",") if x.strip()]
        except ValueError:
            return _err(f"--widths {args.widths!r}: expected comma-separated widths in m")
    try:
        s = critical_width(args.scenario, args.out, tol=args.tol, low=args.low, high=args.high,
                           widths=widths, overrides=args.overrides)
    except ScenarioError as exc:
        return _err(str(exc))
    except RuntimeError as exc:
        print(f"biomassfe: wcr: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("biomassfe: interrupted; run the same command again to continue", file=sys.stderr)
        return 130
    from mpi4py import MPI

    if MPI.COMM_WORLD.rank == 0:
        from .wcr import _error_text

        ext = s["w_cr_extrapolated_m"]
        print(f"W_cr = {1e3 * s['w_cr_m']:.2f} +- {1e3 * s['w_cr_tolerance_m']:.2f} mm "
              f"(dichotomy)" + ("" if ext is None else f"; {1e3 * ext:.2f} mm "
                                f"{_error_text(s['w_cr_extrapolated_stderr_m'])} (q_m-W "
                                "line)") + f"; {len(s['runs'])} runs, {s['wall_s']:.0f} s; "
              f"{args.out}/summary.json")
    return 0
