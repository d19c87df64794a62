"""Run a scenario into a folder: ``biomassfe run SCENARIO.toml --out DIR``.

The folder (``DIR``) receives, as the run goes:

* ``scenario.toml``: the resolved scenario (every key, defaults included),
* ``checkpoint.npz`` every ``run.checkpoint_every`` s of simulated time and at the end of
  settling, with ``samples.npz`` (what the recorder measured) and ``state.json`` (the phase);
  ``biomassfe run SCENARIO.toml --out DIR --resume`` continues from there,
* ``fields/fields_NNNNN.xdmf`` (ParaView) every ``run.fields_every`` s,
* at the end: ``summary.json``, ``history.csv`` (t, m_t, ...), ``plots/*.png`` (matplotlib) and
  ``pictures/*.png`` plus an animation (pyvista, off-screen).

A run that fails (an unstable step, an inverted cell, a material update that diverged) or is
interrupted (Ctrl-C) keeps everything written so far, writes ``summary.json`` with
``"status": "failed"`` (or ``"interrupted"``), the error with its step, time and place, and
*no* results: no rate, no verdict, no plot is built on a run that did not finish. It prints
how to resume from the last checkpoint. An existing results folder is never overwritten
unless ``overwrite`` is asked for.
"""

from __future__ import annotations

import csv
import json
import math
import shutil
import sys
import time
from pathlib import Path

import numpy as np

from . import config
from .config import Scenario, ScenarioError
from .progress import Progress

#: files a run writes (an ``--overwrite`` removes only these)
OUTPUTS = ("scenario.toml", "summary.json", "history.csv", "checkpoint.npz", "samples.npz",
           "state.json", "last_good.npz", "fields", "plots", "pictures")


class RunFailed(RuntimeError):
    """The simulation failed; ``summary`` is what summary.json says."""

    def __init__(self, message: str, summary: dict):
        super().__init__(message)
        self.summary = summary


def experiment_class(kind: str, source=None):
    """The experiment class of a scenario kind (hopper, ramp, intruder)."""
    if kind == "hopper":
        from .hopper import HopperDischarge

        return HopperDischarge
    if kind == "ramp":
        from .ramp import RampFlow

        return RampFlow
    if kind == "intruder":
        from .intruder import IntruderShear

        return IntruderShear
    raise ScenarioError("geometry", kind, "a scenario kind this version runs: hopper, "
                        "ramp, intruder", source)


def experiment(sc: Scenario):
    """The experiment object of a scenario's kind."""
    return experiment_class(sc.kind, sc.source or None)(sc)


def check_resumed_scenario(sc: Scenario, out: Path) -> None:
    """A resumed run continues the saved state: every key outside ``[run]`` and ``[output]``
    must be what ``out/scenario.toml`` (the resolved scenario the run started with) says; the
    first that is not is a :class:`ScenarioError` naming it, both values and the saved file."""
    saved_file = out / "scenario.toml"
    if not saved_file.is_file():
        return
    import tomllib

    saved = config.read_toml(saved_file)
    given = tomllib.loads(config.dump(_self_contained(sc)))
    for table in sorted(set(saved) | set(given)):
        if table in ("run", "output"):
            continue
        a, b = saved.get(table, {}), given.get(table, {})
        for key in sorted(set(a) | set(b)):
            if _differs(a.get(key), b.get(key)):
                raise ScenarioError(
                    f"{table}.{key}", b.get(key),
                    f"{a.get(key)!r}, as in {saved_file} (the run being resumed; give the "
                    "same scenario and --set values it was started with)", "--resume")


def _self_contained(sc: Scenario) -> Scenario:
    """``sc`` with a parameter file given relative to the scenario made absolute, so that the
    resolved scenario a run folder keeps loads from there."""
    import dataclasses

    import constitutive

    spec = sc.material.params
    path = Path(spec)
    if spec in constitutive.parameter_sets() or path.is_absolute():
        return sc
    full = (sc.folder / path).resolve()
    if not full.is_file():
        return sc
    return dataclasses.replace(sc, material=dataclasses.replace(sc.material, params=str(full)))


def _differs(a, b) -> bool:
    if isinstance(a, (int, float)) and isinstance(b, (int, float)) \
            and not isinstance(a, bool) and not isinstance(b, bool):
        return not np.isclose(float(a), float(b), rtol=1e-12, atol=0.0)
    if isinstance(a, list) and isinstance(b, list):
        return len(a) != len(b) or any(_differs(x, y) for x, y in zip(a, b, strict=True))
    return a != b


def prepare_folder(out: Path, *, resume: bool, overwrite: bool, comm=None) -> None:
    """Check (and on rank 0 create) the run folder; refuse to clobber results."""
    rank = 0 if comm is None else comm.rank
    if out.exists() and not out.is_dir():
        raise ScenarioError("--out", str(out), "a folder (this is an existing file)")
    if resume:
        if not (out / "checkpoint.npz").is_file() or not (out / "state.json").is_file():
            raise ScenarioError("--resume", str(out), "a run folder with checkpoint.npz and "
                                "state.json (none here: start without --resume)")
        return
    if out.is_dir() and any(out.iterdir()):
        ours = [p for p in out.iterdir() if p.name in OUTPUTS]
        if ours and not overwrite:
            raise ScenarioError("--out", str(out), "an empty or new folder: it holds results "
                                f"({', '.join(sorted(p.name for p in ours))}); use --resume "
                                "to continue, --overwrite to replace them, or another --out")
        if rank == 0:
            for p in ours:
                shutil.rmtree(p) if p.is_dir() else p.unlink()
    if rank == 0:
        try:
            out.mkdir(parents=True, exist_ok=True)
            probe = out / ".write-test"
            probe.write_text("")
            probe.unlink()
        except OSError as exc:
            raise ScenarioError("--out", str(out), f"a writable folder ({exc.strerror})") \
                from None
    if comm is not None and comm.size > 1:
        comm.barrier()


def _json_default(o):
    if isinstance(o, (np.floating, np.integer, np.bool_)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON: {type(o).__name__}")


def write_json(path: Path, data: dict) -> None:
    tmp = path.with_name(path.name + ".part")
    tmp.write_text(json.dumps(data, indent=2, default=_json_default, allow_nan=False) + "\n")
    tmp.replace(path)


def _finite(obj):
    """Replace non-finite floats by None (JSON has no NaN; a missing number is None)."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _finite(obj.tolist())
    if isinstance(obj, np.floating):
        return _finite(float(obj))
    return obj


def write_history(path: Path, samples: dict[str, np.ndarray], columns: dict[str, str]) -> None:
    """The scalar time series as CSV (``columns``: sample name -> CSV header)."""
    names = [k for k in columns if k in samples and samples[k].ndim == 1]
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow([columns[k] for k in names])
        for row in zip(*(samples[k] for k in names), strict=True):
            w.writerow([f"{v:.9g}" for v in row])


class _Checkpointer:
    def __init__(self, out: Path, exp, every: float):
        self.out = out
        self.exp = exp
        self.every = every
        self.next = None

    def due(self, t: float) -> bool:
        return self.every > 0 and self.next is not None and t >= self.next

    def save(self, solver, phase: str, phase_t0: float | None) -> None:
        """Checkpoint inside ``phase`` (started at ``phase_t0``), or at its start (None)."""
        from biomassfe.solver.checkpoint import save_checkpoint

        save_checkpoint(solver, self.out / "checkpoint.npz")
        if solver.comm.rank == 0:
            np.savez_compressed(self.out / "samples.part.npz", **self.exp.samples.arrays())
            (self.out / "samples.part.npz").replace(self.out / "samples.npz")
            write_json(self.out / "state.json", {
                "phase": phase, "phase_t0": phase_t0, "time": solver.t,
                "experiment": self.exp.state(), "remeshes": solver.remeshes})
        self.next = solver.t + self.every if self.every > 0 else None


def run(sc: Scenario, out: str | Path, *, resume: bool = False, overwrite: bool = False,
        progress: bool | None = None, comm=None, quiet: bool = False) -> dict:
    """Run ``sc`` into ``out`` and return ``summary.json``'s content.

    Raises :class:`ScenarioError` for bad input (before anything runs), :class:`RunFailed`
    when the simulation failed beyond ``run.max_recoveries`` (summary.json then says so), and
    ``KeyboardInterrupt`` on Ctrl-C (the last checkpoint is kept as it was: the interrupted
    step may be half done).
    """
    from biomassfe.solver import SolverError
    from biomassfe.solver.checkpoint import restart
    from biomassfe.solver.output import FieldWriter
    from biomassfe.solver.remesh import Remesher

    if comm is None:
        from mpi4py import MPI

        comm = MPI.COMM_WORLD
    out = Path(out)
    exp = experiment(sc)  # validates material and geometry before any folder is touched
    if comm.size > 1:
        # the solver distributes rank 0's mesh; every rank must hold the same tags and walls
        exp.mesh = comm.bcast(exp.mesh if comm.rank == 0 else None, root=0)
    prepare_folder(out, resume=resume, overwrite=overwrite, comm=comm)
    if resume:
        check_resumed_scenario(sc, out)
    rank0 = comm.rank == 0
    r = sc.run
    show = r.progress if progress is None else progress
    say = (lambda *a: None) if quiet or not rank0 else (
        lambda *a: print(*a, file=sys.stderr, flush=True))
    if rank0 and not resume:
        header = (f"resolved scenario of {sc.source or '(no file)'}; every key with its value "
                  "(defaults included); resume with: biomassfe run THIS_FILE --out "
                  "THIS_FOLDER --resume")
        (out / "scenario.toml").write_text(config.dump(_self_contained(sc), header))
    failure = out / "last_good.npz"
    phases = exp.phases()
    start_phase, phase_t0 = 0, None
    wall0 = time.perf_counter()
    if resume:
        state = json.loads((out / "state.json").read_text())
        names = [n for n, _ in phases]
        start_phase = names.index(state["phase"])
        exp.restore(state["experiment"])
        solver = restart(out / "checkpoint.npz", exp.material.model, comm=comm,
                         **exp.solver_kwargs(failure))
        if exp.main_t0 is not None:
            with np.load(out / "samples.npz") as data:
                exp.samples = type(exp.samples).from_arrays(data)
            exp.samples.truncate(solver.t - exp.main_t0)
        phase_t0 = state["phase_t0"]
        say(f"resuming {sc.name or 'run'} at t = {solver.t:.4g} s ({state['phase']})")
    else:
        solver = exp.make_solver(failure, comm=comm)
    cells0 = int(solver.dmesh.allreduce(solver.n_cells))
    remesher = Remesher(min_angle_deg=r.remesh_min_angle_deg,
                        check_every=max(1, r.remesh_check_every), on_failure="skip",
                        local_mass=exp.remesh_local_mass)
    fields = FieldWriter(out / "fields", r.fields_every) if r.fields_every > 0 else None
    ckpt = _Checkpointer(out, exp, r.checkpoint_every)
    stop_reason = "time"
    main = phases[-1][0]
    recoveries: list[dict] = []
    totals = _Totals()
    try:
        for k in range(start_phase, len(phases)):
            name, stage = phases[k]
            if phase_t0 is None or k > start_phase:
                phase_t0 = solver.t
                exp.on_phase(name, solver)
            done = solver.t - phase_t0
            remaining = stage.duration - done
            if remaining <= 0:
                continue
            if done > 0:  # a resumed phase: the rest of it, nothing released twice
                stage.duration = remaining
                stage.release = ()
            bar = Progress(name, stage.duration + done, enabled=show, rank=comm.rank)
            is_main = name == main
            next_sample = solver.t if is_main else math.inf
            if is_main:
                ckpt.next = solver.t + r.checkpoint_every
            t_end = solver.t + stage.duration
            while True:
                try:
                    for _ in solver.steps(stage):
                        remesher(solver)
                        if not is_main:
                            bar.update(solver.t - phase_t0, lambda sv=solver: {
                                "rms speed": f"{exp.rms_speed(sv):.2g} m/s"})
                            continue
                        if solver.t >= next_sample - 1e-12:
                            exp.sample(solver)
                            next_sample += r.record_every
                            reason = exp.should_stop(solver)
                            if reason:
                                stop_reason = reason
                                break
                        if fields is not None:
                            fields(solver)
                        if ckpt.due(solver.t):
                            ckpt.save(solver, name, phase_t0)
                        bar.update(solver.t - phase_t0,
                                   lambda sv=solver: exp.progress_figures(sv))
                    break
                except SolverError as exc:
                    if len(recoveries) >= r.max_recoveries or not exc.snapshot:
                        raise
                    totals.add(solver)
                    again = bool(recoveries) and abs(exc.time - recoveries[-1]["time_s"]) \
                        < REPEAT_WINDOW_S
                    solver = _recover(exp, solver, exc, failure, comm, remesher, r,
                                      back_further=again, not_before=phase_t0)
                    recoveries.append({"time_s": exc.time, "step": exc.step,
                                       "where": exc.where, "error": str(exc),
                                       "resumed_at_s": solver.t})
                    say(f"[{name}] recovered from: {exc}\n  (back to t = {solver.t:.4g} s, "
                        f"remeshed, step safety {solver.options.safety:g})")
                    if is_main and exp.main_t0 is not None:
                        exp.samples.truncate(solver.t - exp.main_t0)
                        next_sample = solver.t
                    if fields is not None:
                        fields.written = [w for w in fields.written if w[1] <= solver.t]
                        fields._next = solver.t
                    stage.duration = max(t_end - solver.t, 1e-12)
                    stage.release = ()
            bar.close(f"done at t = {solver.t - phase_t0:.4g} s ({solver.step} steps, "
                      f"{time.perf_counter() - wall0:.1f} s wall)")
            if not is_main:
                # at the start of the next phase (not begun: on resume it begins afresh)
                ckpt.save(solver, phases[k + 1][0], None)
                phase_t0 = None
        if not exp.samples.t or exp.samples.t[-1] < solver.t - exp.main_t0 - 1e-12:
            exp.sample(solver)
        if fields is not None:
            fields.write(solver)
    except SolverError as exc:
        summary = _failed(sc, exp, solver, out, "failed", str(exc), exc, wall0,
                          recoveries=recoveries)
        if rank0:
            _hint(out, sc, say, failed=True)
        raise RunFailed(str(exc), summary) from exc
    except KeyboardInterrupt:
        # the step that was interrupted may be half done: keep the last checkpoint as it is
        _failed(sc, exp, solver, out, "interrupted", "interrupted (Ctrl-C)", None, wall0,
                recoveries=recoveries)
        if rank0:
            _hint(out, sc, say, failed=False)
        raise
    wall = time.perf_counter() - wall0
    totals.add(solver)
    summary, extras = exp.summary(solver, stop_reason)
    summary = {"status": "ok", "scenario": sc.name, "kind": sc.kind, **summary,
               "model": exp.material.name, "params": exp.material.set_name,
               "parameters": exp.material.parameters(),
               "parameter_source": exp.material.source,
               "pore_air": (None if exp.pore_air is None else
                            {"particle_size_m": exp.pore_air.particle_size,
                             "viscosity_Pa_s": exp.pore_air.viscosity}),
               "cells": cells0, "cells_end": int(solver.dmesh.allreduce(solver.n_cells)),
               "steps": solver.step, "remeshes": solver.remeshes, "ranks": comm.size,
               "wall_s": wall, "cost_per_cell_step_s": totals.cost_per_cell_step(),
               "timings_s": totals.timings, "remesh_s": remesher.seconds,
               "remesh_skipped": len(remesher.failures),
               "remesh_handed_on": _handed_on(remesher.reports), "recoveries": recoveries}
    summary = _finite(summary)
    if rank0:
        write_json(out / "summary.json", summary)
        write_history(out / "history.csv", exp.samples.arrays(), exp.history_columns)
        if sc.output.plots:
            exp.plot(out / "plots", extras, summary)
    if sc.output.render and fields is not None and rank0:
        _render(exp, out, sc, solver, say)
    return summary


def _handed_on(reports) -> dict:
    """What the remeshes that keep the mass cell by cell moved because of cuts: how many
    handed mass on beyond the densest old cell, the largest share of the mass one of them
    handed on, and the largest share that went over the whole sample."""
    moved = [r for r in reports if r.handed_on > 0.0]
    top = max(moved, key=lambda r: r.handed_on, default=None)
    return {"remeshes": len(moved),
            "max_share": top.handed_on if top else 0.0,
            "max_at_s": top.time if top else None,
            "max_area_change": (top.area_after / top.area_before - 1.0
                                if top and top.area_before > 0 else None),
            "max_spread_share": max((r.spread for r in moved), default=0.0)}


class _Totals:
    """Steps, timings and cell-steps summed over the solvers of a run (a recovery continues on
    a new solver)."""

    def __init__(self):
        self.timings: dict[str, float] = {}
        self.wall = 0.0
        self.cell_steps = 0

    def add(self, solver) -> None:
        """Add a solver that has finished (each solver once)."""
        for k, v in solver.timings.items():
            self.timings[k] = self.timings.get(k, 0.0) + v
        self.wall += solver.wall_clock
        self.cell_steps += solver.cell_steps

    def cost_per_cell_step(self) -> float:
        return self.wall / max(self.cell_steps, 1.0)


#: a failure within this many seconds of the one before is "the same place again"
REPEAT_WINDOW_S = 0.01


def _recover(exp, solver, exc, failure: Path, comm, remesher, r, back_further=False,
             not_before=-math.inf):
    """A solver continuing from the last good state before ``exc`` (the in-memory snapshot the
    failed solver wrote), remeshed at once and with half the step safety, so that the run takes
    another numerical path past the place where it failed. With ``back_further`` (the run
    failed again where it failed before) it goes back to the older snapshot instead
    (:attr:`Solver.older_good`, some hundreds of steps earlier), since the last good state may
    already hold what fails. The failure is not a result: the run goes on only from a state
    that was good, and the summary lists every recovery."""
    import dataclasses

    from biomassfe.solver.checkpoint import restart, save_snapshot
    from biomassfe.solver.remesh import remesh

    kwargs = exp.solver_kwargs(failure)
    kwargs["options"] = dataclasses.replace(kwargs["options"],
                                            safety=0.5 * solver.options.safety)
    path, older = exc.snapshot, solver.older_good
    good = solver.last_good
    if older is not None and (older.t <= not_before or good is None or older.t >= good.t):
        older = None  # from the stage before this one or its start (before its release)
    if back_further and older is not None:
        path = Path(failure).with_name(Path(failure).stem + "_older.npz")
        save_snapshot(solver, older, path)
        older = None
    new = restart(path, exp.material.model, comm=comm, **kwargs)
    if path != exc.snapshot and comm.rank == 0:
        Path(path).unlink(missing_ok=True)
    if older is not None:
        new.keep_older(older)  # a further failure may go back there
    # the step is judged against the run's first one at the same safety: halving the safety
    # halves every step, so a cell that was just above the collapse limit is not below it now
    if new.dt0 is not None:
        new.dt0 *= kwargs["options"].safety / solver.options.safety
    try:
        h = new.dmesh.trimesh.h
        remesh(new, h, None, 0.02 * (h or new.h_median), True, remesher.min_gap,
               local_mass=remesher.local_mass)
    except Exception as err:  # a remesh that cannot be made now: go on on the snapshot's mesh
        if comm.rank == 0:
            print(f"recovery: no remesh ({err})", file=sys.stderr)
    remesher._retry_at = 0
    remesher._fresh = 180.0
    remesher._last = new.step
    return new


def _render(exp, out: Path, sc: Scenario, solver, say) -> None:
    from . import render

    ok, why = render.available()
    if not ok:
        say(f"pictures skipped: {why}")
        return
    walls = exp.wall_segments(solver)
    times = list(sc.output.render_times) or None
    if times is not None and exp.main_t0 is not None:
        times = [exp.main_t0 + t for t in times]
    mirror = exp.mirror
    fields = ("velocity", "density") + (("air_pressure",) if exp.pore_air else ())
    render.render_fields(out / "fields", out / "pictures", times=times, mirror_x=mirror,
                         walls=walls, title=sc.name, fields=fields)
    if sc.output.animation:
        render.render_animation(out / "fields", out / "pictures" / "discharge.gif",
                                mirror_x=mirror, walls=walls)


def _failed(sc, exp, solver, out: Path, status: str, message: str, exc, wall0, *,
            recoveries=()) -> dict:
    summary = {"status": status, "scenario": sc.name, "kind": sc.kind, "error": message,
               "step": getattr(exc, "step", solver.step),
               "time_s": getattr(exc, "time", solver.t),
               "where": getattr(exc, "where", None),
               "last_good_state": getattr(exc, "snapshot", None),
               "checkpoint": str(out / "checkpoint.npz") if (out / "checkpoint.npz").exists()
               else None,
               "wall_s": time.perf_counter() - wall0,
               # the failures recovered from before this one (run.max_recoveries)
               "recoveries": list(recoveries)}
    summary = _finite(summary)
    if solver.comm.rank == 0:
        write_json(out / "summary.json", summary)
        if exp.samples.t:
            write_history(out / "history.csv", exp.samples.arrays(), exp.history_columns)
    return summary


def _hint(out: Path, sc: Scenario, say, *, failed: bool) -> None:
    if (out / "checkpoint.npz").exists():
        extra = (" (with e.g. --set run.time_step_safety=0.35 to retry more carefully)"
                 if failed else "")
        say(f"kept what was written in {out}; resume from the last checkpoint with:\n"
            f"  biomassfe run {out / 'scenario.toml'} --out {out} --resume{extra}")
    else:
        say(f"kept what was written in {out}; no checkpoint was written yet: run again")
