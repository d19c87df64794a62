"""How a recording is re-run through a model: the only place the diagnosis meets a simulation.

The diagnosis (noise, location, attribution, report) only ever sees recordings: the user's and
the simulated ones a :class:`Replayer` returns. A replayer for element tests drives one material
point through the single-element lab (:func:`biomassfe.lab.replay.replay`); hopper and
inclined-plane recordings will get their own replayers (a scenario run that writes the same
columns) without any change elsewhere.
"""

from __future__ import annotations

import hashlib
import math
import warnings
from collections.abc import Iterable, Sequence
from typing import Protocol, runtime_checkable

import numpy as np

from biomassfe.lab import replay as lab_replay
from biomassfe.lab.program import FLAT_POSITION, P0_DEFAULT
from biomassfe.recordings import Recording


class ReplayError(RuntimeError):
    """No replayer can re-run a recording."""


@runtime_checkable
class Replayer(Protocol):
    """Given a model and a recording, re-run the recording's loading program.

    ``replay`` returns a :class:`~biomassfe.recordings.Recording` with the same rows and
    columns, holding the model's values (the prescribed columns reproduce the recorded ones);
    it raises on failure (a failed simulation is then scored as a large misfit).
    """

    name: str

    def supports(self, recording: Recording) -> bool: ...

    def replay(self, model, recording: Recording) -> Recording: ...


class ElementReplayer:
    """Element tests (oedometer, triaxial, isotropic, simple shear) through the element lab.

    ``replay(model, rec)`` is :func:`biomassfe.lab.replay.replay` (driver steps of at most
    1e-3 nominal strain or 5 % relative stress change). ``replay(model, rec, fast=True)``, used
    while fitting, allows :data:`FAST_STRAIN_STEP` of strain per driver step (the stress limit
    stays the lab's): 2-3 times faster on strain-driven tests and within 1e-3 of each column's
    range of the exact replay for the base model and every mechanism of
    ``constitutive.extensions`` (a tenth of a typical 1 % noise). The stress step is not
    coarsened because the creep extension's response to stress-controlled loading depends on
    the driver's step (2.7 % of the range at 15 % stress steps). Nor is the strain step
    coarsened in the rows where a coarse step would last longer than
    :data:`TIME_SCALE_SHARE` of the model's shortest time scale (``model.time_scale_s``, the
    creep's ``t_ref``): those rows keep the lab's steps (coarse steps had put a simple-shear
    replay with creep 2 % (``t_ref = 0.7 s``) and 0.8 % (``10 s``) of the range, RMS, off the
    exact one; 0.05 % at ``10 s`` with the guard). Where the time scale ages
    (``model.time_scale_ages``: log-time creep, whose rate decays as ``1 / (t_ref + t)``
    after a change of load) a step may also last a quarter of the time since the load last
    changed: in the holds of a laboratory oedometer 2.3 times fewer model updates, 3.3e-4 of
    the range RMS off the exact replay. A fast replay that fails is repeated
    exactly. Statistics and the reported RMSE always use the exact replay.
    """

    name = "element"
    tests = ("oedometer", "triaxial", "isotropic", "simple_shear")
    supports_fast = True

    def supports(self, recording: Recording) -> bool:
        return recording.test in self.tests

    def replay(self, model, recording: Recording, *, fast: bool = False) -> Recording:
        recording = clean_start(recording)
        with warnings.catch_warnings(), np.errstate(all="ignore"):
            warnings.simplefilter("ignore")
            if fast:
                try:
                    return _fast_replay(model, recording)
                except Exception:  # noqa: BLE001 - coarse steps failed: the lab's own steps
                    pass
            return lab_replay.replay(model, recording)


#: measured (not prescribed) stress columns whose first row sets the replay's start state
_START_COLUMNS = {"oedometer": ("radial_stress_Pa", "axial_stress_Pa"),
                  "triaxial": ("deviator_stress_Pa", "mean_stress_Pa"),
                  "simple_shear": ("shear_stress_Pa", "normal_stress_Pa"),
                  "isotropic": ("mean_stress_Pa",)}


def clean_start(rec: Recording, rows: int = 5) -> Recording:
    """``rec`` with a start state that measurement noise cannot spoil.

    The lab starts a replay from the first row's stresses. A measured (not prescribed) stress
    column's first value carries the full noise, which at the low seating stress of a loose
    sample can mean an absurd stress ratio (a radial stress 25 times the axial one) and a
    failed replay. So the first value of each measured stress column is replaced by the
    intercept of a straight line through the first ``rows`` rows, and the start is kept
    physical: lateral/axial stress ratio of an oedometer in [0.2, 2], triaxial
    ``|q| <= 1.5 p``, simple-shear ``|tau| <= 0.5 sigma_n``. Prescribed columns and all other
    rows are unchanged.
    """
    from biomassfe.diagnose.fitting import path_columns

    names = [c for c in _START_COLUMNS.get(rec.test, ()) if c in rec.columns]
    driven = set(path_columns(rec))
    todo = [c for c in names if c not in driven]
    if not todo or rec.n < rows + 1:
        return rec
    t = np.asarray(rec.columns.get("time_s", np.arange(rec.n, dtype=float)), dtype=float)
    cols = dict(rec.columns)
    for c in todo:
        v = np.array(cols[c], dtype=float)
        A = np.vstack([np.ones(rows), t[:rows] - t[0]]).T
        coef, *_ = np.linalg.lstsq(A, v[:rows], rcond=None)
        v[0] = float(coef[0])
        cols[c] = v
    if rec.test == "oedometer" and "radial_stress_Pa" in cols and "axial_stress_Pa" in cols:
        a = abs(float(cols["axial_stress_Pa"][0]))
        r = cols["radial_stress_Pa"]
        r[0] = float(np.clip(r[0], 0.2 * a, 2.0 * a)) if a > 0 else r[0]
    if rec.test == "triaxial" and "deviator_stress_Pa" in cols and "mean_stress_Pa" in cols:
        p0 = abs(float(cols["mean_stress_Pa"][0]))
        cols["deviator_stress_Pa"][0] = float(np.clip(cols["deviator_stress_Pa"][0], -1.5 * p0,
                                                      1.5 * p0))
    if rec.test == "simple_shear" and "shear_stress_Pa" in cols:
        sn = float(cols["normal_stress_Pa"][0]) if "normal_stress_Pa" in cols else float(
            rec.meta.get("normal_stress_Pa", 0.0))
        cols["shear_stress_Pa"][0] = float(np.clip(cols["shear_stress_Pa"][0], -0.5 * abs(sn),
                                                   0.5 * abs(sn)))
    return rec.copy(columns=cols, path=rec.path)


#: driver step limits of the fast replay used while fitting (nominal strain, relative stress)
FAST_STRAIN_STEP = 5e-3
FAST_STRESS_STEP = 0.05
#: a coarse step may last at most this share of the model's time scale
TIME_SCALE_SHARE = 0.25


#: a model whose time scale ages (``model.time_scale_ages``) may take longer steps the longer
#: the load has not changed (:func:`_kept_rows`)
AGING = True

#: rows a fast replay drives the model to: a row is kept where the driven quantities have moved
#: by this nominal strain or relative stress since the last kept row, at every corner of the
#: driven path and at the end of every stage; the model's values at the rows between are
#: interpolated in time
KEEP_STRAIN = 2e-3
KEEP_STRESS = 0.05
#: a target's second difference below this share of its range is no corner (a denoised path is
#: straight between its corners to rounding)
CORNER_TOLERANCE = 1e-7


_kept_cache: dict[bytes, np.ndarray] = {}
_KEPT_CACHE_SIZE = 256


def _kept_rows(stage, start: np.ndarray, t_start: float, times: np.ndarray, max_dt: float,
               p_min: float, ages: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Rows (of the stage's own) a fast replay drives to (see :data:`KEEP_STRAIN`), from the
    targets ``start`` at ``t_start``, and the longest a driver step may last on the way to
    each of them: ``max_dt``, plus :data:`TIME_SCALE_SHARE` of the time since the driven
    quantities last changed (a corner, or a move by :data:`KEEP_STRAIN` / :data:`KEEP_STRESS`)
    where the model's time scale ``ages`` (log-time creep, whose rate decays as
    ``1 / (t_ref + t)`` after a change of load).

    They depend on the program and the model's time scale only, and a fit replays one
    program many times: they are cached (a row-by-row scan, a third of a fast replay's time
    on recordings of 2,000 rows).
    """
    table = np.asarray(stage.table, dtype=float)
    m = table.shape[0]
    if m <= 2:
        return np.arange(m), np.full(m, max_dt)
    kinds = np.array([c.kind == "stress" for c in stage.controls])
    key = hashlib.blake2b(b"|".join([
        table.tobytes(), np.asarray(start, dtype=float).tobytes(),
        np.asarray(times, dtype=float).tobytes(), kinds.tobytes(),
        repr((float(t_start), float(max_dt), float(p_min), bool(ages))).encode()]),
        digest_size=16).digest()
    hit = _kept_cache.get(key)
    if hit is None:
        hit = _scan_kept_rows(table, kinds, start, t_start, times, max_dt, p_min, ages)
        if len(_kept_cache) >= _KEPT_CACHE_SIZE:
            _kept_cache.pop(next(iter(_kept_cache)))
        _kept_cache[key] = hit
    return hit[0].copy(), hit[1].copy()


def _scan_kept_rows(table, kinds, start, t_start, times, max_dt, p_min, ages=False):
    m = table.shape[0]
    path = np.vstack([start, table])
    t = np.concatenate([[t_start], times])
    scale = np.maximum(np.ptp(path, axis=0), 1e-300)
    dt = np.maximum(np.diff(t), 1e-300)
    slope = np.diff(path, axis=0) / dt[:, None]
    bend = np.abs(slope[1:] - slope[:-1]) * (0.5 * (dt[1:] + dt[:-1]))[:, None] / scale
    corner = np.zeros(m, dtype=bool)
    corner[:-1] = (bend > CORNER_TOLERANCE).any(axis=1)
    keep = np.zeros(m, dtype=bool)
    keep[-1] = True
    allow = np.full(m, max_dt)
    ref = path[0]
    t_ref = t_event = t[0]
    for r in range(m):
        x = path[r + 1]
        moved = np.where(kinds, np.abs(x - ref) / np.maximum(np.maximum(np.abs(x), np.abs(ref)),
                                                             p_min) / KEEP_STRESS,
                         np.abs(x - ref) / KEEP_STRAIN)
        if ages:
            allow[r] = max_dt + TIME_SCALE_SHARE * (t_ref - t_event)
        if keep[r] or corner[r] or moved.max() >= 1.0 or t[r + 1] - t_ref > allow[r]:
            keep[r] = True
            ref, t_ref = x, t[r + 1]
            if corner[r] or moved.max() >= 1.0:  # the load changed: creep is young again
                t_event = t[r + 1]
    rows = np.flatnonzero(keep)
    return rows, allow[rows]


def _fast_replay(model, recording: Recording) -> Recording:
    """:func:`biomassfe.lab.replay.replay` with coarser driver steps, to fewer rows.

    The program is the replay's own (denoised paths included). Within each stage the model
    is driven to the rows :func:`_kept_rows` keeps, with driver steps of at most
    :data:`FAST_STRAIN_STEP` / :data:`FAST_STRESS_STEP` (the lab's steps where a coarse step
    would outlast :data:`TIME_SCALE_SHARE` of the model's time scale, and rows never further
    apart in time than that); the values at the other rows are interpolated in time
    (:func:`biomassfe.lab.replay.replay_columns`).
    """
    import dataclasses

    seat = lab_replay.seating(recording)
    rec = lab_replay.without_seating(recording, seat)
    prog, offsets = lab_replay.replay_program(rec)
    tau = getattr(model, "time_scale_s", None)
    max_dt = TIME_SCALE_SHARE * tau if tau is not None else math.inf
    ages = AGING and tau is not None and bool(getattr(model, "time_scale_ages", False))
    t = rec.columns.get("time_s")
    times = np.asarray(t, dtype=float) if t is not None else np.arange(rec.n, dtype=float)
    stages = []
    kept_rows = [0]
    a = 1  # the stage's first row
    start = None
    s0 = prog.initial_local_stress()
    for stage in prog.stages:
        m = len(stage.row_fractions)
        kinds = [c.kind for c in stage.controls]
        if start is None:
            start = np.where(np.array(kinds) == "stress", s0.reshape(9)[FLAT_POSITION], 0.0)
        rows, allow = _kept_rows(stage, start, times[a - 1], times[a:a + m], max_dt,
                                 P0_DEFAULT, ages)
        table = np.asarray(stage.table, dtype=float)[rows]
        fr = tuple(float(stage.row_fractions[r]) for r in rows[:-1]) + (1.0,)
        subs = lab_replay.auto_substeps(kinds, table, start, P0_DEFAULT,
                                        strain_step=FAST_STRAIN_STEP,
                                        stress_step=FAST_STRESS_STEP)
        if max_dt < math.inf:
            # rows whose coarse steps would outlast the model's time scale keep finer steps
            dt = np.diff(np.concatenate([[times[a - 1]], times[a + rows]]))
            exact = lab_replay.auto_substeps(kinds, table, start, P0_DEFAULT)
            subs = tuple(int(max(s_, e_) if d_ / s_ > a_ else s_)
                         for s_, e_, d_, a_ in zip(subs, exact, dt, allow, strict=True))
        stages.append(dataclasses.replace(stage, row_fractions=fr, substeps=subs, table=table))
        kept_rows += (a + rows).tolist()
        # the next stage's first row is counted from this stage's last target, also for a
        # component whose control kind changes there (a stress start for a strain target or
        # the reverse): that over-counts the switch row's steps, which is what a switch needs.
        # Measured on 40 lab-profile recordings (synthetic.make_case seeds 0-9): fast against
        # exact replay at most 1.6e-4 of each column's range; starting such a component from
        # the stage's own first target instead gives up to 4.0e-2 (an oedometer)
        start = np.asarray(stage.table, dtype=float)[-1]
        a += m
    prog = dataclasses.replace(prog, stages=tuple(stages))
    cols = lab_replay.replay_columns(model, recording, rec, seat.rows, prog, offsets,
                                     rows=np.asarray(kept_rows))
    return Recording(test=recording.test, meta=dict(recording.meta), columns=cols)


class ReplayerSet:
    """Chooses, per recording, the first replayer that supports it."""

    def __init__(self, replayers: Iterable[Replayer] | None = None):
        self.replayers = list(replayers) if replayers is not None else [ElementReplayer()]

    def for_recording(self, recording: Recording) -> Replayer:
        for rp in self.replayers:
            if rp.supports(recording):
                return rp
        names = [rp.name for rp in self.replayers]
        raise ReplayError(f"no replayer for a {recording.test!r} recording "
                          f"({recording.path or 'in memory'}); available: {names}")

    def check(self, recordings: Sequence[Recording]) -> None:
        for r in recordings:
            self.for_recording(r)

    def replay(self, model, recording: Recording, *, fast: bool = False) -> Recording:
        rp = self.for_recording(recording)
        if fast and getattr(rp, "supports_fast", False):
            return rp.replay(model, recording, fast=True)
        return rp.replay(model, recording)


def as_replayer_set(replayer) -> ReplayerSet:
    """``None`` (element lab), one replayer, a list of them, or a :class:`ReplayerSet`."""
    if replayer is None:
        return ReplayerSet()
    if isinstance(replayer, ReplayerSet):
        return replayer
    if isinstance(replayer, (list, tuple)):
        return ReplayerSet(replayer)
    return ReplayerSet([replayer])
