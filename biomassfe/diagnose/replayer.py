"""How a recording is re-run through a model: the only place the diagnosis meets a simulation.

The diagnosis (noise, location, attribution, report) only ever sees recordings: the user's and
the simulated ones a :class:`Replayer` returns. A replayer for element tests drives one material
point through the single-element lab (:func:`biomassfe.lab.element.replay`); hopper and
inclined-plane recordings will get their own replayers (a scenario run that writes the same
columns) without any change elsewhere.
"""

from __future__ import annotations

import warnings
from collections.abc import Iterable, Sequence
from typing import Protocol, runtime_checkable

import numpy as np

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

    ``replay(model, rec)`` is :func:`biomassfe.lab.element.replay` (driver steps of at most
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
    exact one; 0.05 % at ``10 s`` with the guard). A fast replay that fails is repeated
    exactly. Statistics and the reported RMSE always use the exact replay.
    """

    name = "element"
    tests = ("oedometer", "triaxial", "isotropic", "simple_shear")
    supports_fast = True

    def supports(self, recording: Recording) -> bool:
        return recording.test in self.tests

    def replay(self, model, recording: Recording, *, fast: bool = False) -> Recording:
        from biomassfe.lab import element

        recording = clean_start(recording)
        with warnings.catch_warnings(), np.errstate(all="ignore"):
            warnings.simplefilter("ignore")
            if fast:
                try:
                    return _fast_replay(element, model, recording)
                except Exception:  # noqa: BLE001 - coarse steps failed: the lab's own steps
                    pass
            return element.replay(model, recording)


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


def _fast_replay(element, model, rec: Recording) -> Recording:
    """:func:`biomassfe.lab.element.replay` with coarser driver steps (same program)."""
    import dataclasses

    prog, offsets = element.replay_program(rec, max_step=(FAST_STRAIN_STEP, FAST_STRESS_STEP))
    tau = getattr(model, "time_scale_s", None)
    t = rec.columns.get("time_s")
    if tau is not None and t is not None:
        # rows whose coarse steps would outlast the model's time scale keep the lab's steps
        t = np.asarray(t, dtype=float)
        exact_prog = None
        stages = []
        a = 1  # the stage's first row
        for i, stage in enumerate(prog.stages):
            subs = np.array(stage.substeps)
            b = a + len(subs)
            slow = np.diff(t[a - 1:b]) / subs > TIME_SCALE_SHARE * tau
            if slow.any():
                if exact_prog is None:
                    exact_prog, _ = element.replay_program(rec)
                exact = np.array(exact_prog.stages[i].substeps)
                subs = np.where(slow, np.maximum(subs, exact), subs)
                stage = dataclasses.replace(stage, substeps=tuple(int(x) for x in subs))
            stages.append(stage)
            a = b
        prog = dataclasses.replace(prog, stages=tuple(stages))
    s0 = prog.initial_local_stress()
    st = model.initial_state(1, s0, prog.e0)
    hist = element.simulate(model, prog, st)
    t = rec.columns.get("time_s")
    if t is not None:
        hist.time = np.asarray(t, dtype=float).copy()
    cols = element.history_columns(hist, list(rec.columns), offsets=offsets)
    return Recording(test=rec.test, meta=dict(rec.meta), columns=cols)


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
