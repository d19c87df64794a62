"""Replay: a recording's loading program re-run through a model.

:func:`replay` reads the path from the recording's ``# control:`` line (or its
``# control[k]:`` lines, stage by stage) and its controlled columns, drives the model along it
(:func:`replay_program`, :func:`biomassfe.lab.driver.run_element`) and returns a recording of
the same rows and columns holding the model's values.

Two things stand between a laboratory recording and its program. The model has no stiffness
at zero load, so a stress-driven test that starts there is replayed from its *seating floor*
(:func:`seating`, :func:`without_seating`); and a transducer reads the prescribed quantity
with noise, so a noisy driving channel is driven along its *denoised path*
(:mod:`biomassfe.lab.denoise`). :func:`auto_substeps` is the one rule for the driver steps
between two rows; :func:`replay_columns` turns a replay's history into the recording's
columns (also for the coarse replays :mod:`biomassfe.diagnose.replayer` runs while fitting).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from biomassfe.recordings import STAGE_COLUMN, Recording, RecordingError

from .driver import ConvergenceError, run_element
from .output import history_columns, model_meta
from .program import FLAT_POSITION, P0_DEFAULT, Control, LoadStage, Program, ProgramError

#: replay's automatic substeps: at most this nominal strain, or this relative stress change,
#: per driver step
AUTO_STRAIN_STEP = 1e-3
AUTO_STRESS_STEP = 0.05


def auto_substeps(kinds, table: np.ndarray, start: np.ndarray, p_min: float = P0_DEFAULT,
                  max_substeps: int = 1000, *, strain_step: float = AUTO_STRAIN_STEP,
                  stress_step: float = AUTO_STRESS_STEP) -> tuple[int, ...]:
    """Driver steps per row so that no step drives more than ``strain_step`` of nominal strain
    (default :data:`AUTO_STRAIN_STEP`) or a relative stress change of ``stress_step``
    (:data:`AUTO_STRESS_STEP`)."""
    path = np.vstack([start, table])
    inc = np.abs(np.diff(path, axis=0))
    size = np.maximum(np.maximum(np.abs(path[1:]), np.abs(path[:-1])), p_min)
    stress = np.array([k == "stress" for k in kinds])
    need = np.where(stress, inc / size / stress_step, inc / strain_step)
    n = np.ceil(need.max(axis=1) - 1e-9).astype(int)
    return tuple(int(x) for x in np.clip(n, 1, max_substeps))


#: the seating floor is at least this many noise standard deviations of the driven stress
SEATING_NOISE_FACTOR = 3.0
#: rows a recording needs for its noise to be estimated (:func:`noise_level`)
NOISE_MIN_ROWS = 20
# stress-driven tests that may start (and end) at zero load: the driven stress column
_SEATED = {("oedometer", "axial_stress"): "axial_stress_Pa",
           ("isotropic", "mean_stress"): "mean_stress_Pa"}
# the column holding the volumetric strain, per test (the oedometer's radial strain is zero)
_VOLUMETRIC = {"oedometer": "axial_strain", "isotropic": "volumetric_strain",
               "triaxial": "volumetric_strain"}


@dataclass(frozen=True, kw_only=True)
class Seating:
    """Where a stress-driven recording is below the load the model can follow.

    Attributes:
        column: the driven stress column (None: the recording is not stress driven from
            zero load, and nothing below applies).
        floor_Pa: the seating floor, ``max(p_min, SEATING_NOISE_FACTOR * noise_Pa)``, or
            ``max(p_min, F)`` where the header gives ``# seating_floor_Pa: F``.
        noise_Pa: the noise standard deviation of the driven column (:func:`noise_level`).
        rows: leading rows whose driven stress is below the floor (seating): the replay
            starts at the first row at or above the floor; these rows are neither replayed
            nor fitted.
        clamped: later rows whose driven stress is below the floor (unloading to zero): a
            replay along the denoised path follows it down to ``P0_DEFAULT`` there; one along
            the recorded values is held at the floor.
    """

    column: str | None
    floor_Pa: float
    noise_Pa: float
    rows: int
    clamped: tuple[int, ...]


def noise_level(values, times=None) -> float:
    """Noise standard deviation of a sampled signal, from its departures from the straight line
    through the neighbouring rows (in ``times``, default the row index); 0 for fewer than
    :data:`NOISE_MIN_ROWS` rows (a few load steps, where the path cannot be told from noise).

    A load ramp at a constant rate lies on such lines, so corners and steps aside only the
    noise departs from them; the median absolute departure (scaled to a deviation of white
    noise) leaves the corners out.
    """
    v = np.asarray(values, dtype=float)
    if v.size < NOISE_MIN_ROWS:
        return 0.0
    t = np.arange(v.size, dtype=float) if times is None else np.asarray(times, dtype=float)
    span = t[2:] - t[:-2]
    if (span <= 0).any():
        return 0.0
    w = (t[1:-1] - t[:-2]) / span
    d = v[1:-1] - ((1.0 - w) * v[:-2] + w * v[2:])
    mad = float(np.median(np.abs(d - np.median(d))))
    gain = float(np.median(np.sqrt(1.0 + (1.0 - w) ** 2 + w ** 2)))
    return 1.4826 * mad / gain


def seating(recording: Recording, p_min: float = P0_DEFAULT, *, denoise: bool = True
            ) -> Seating:
    """The seating of ``recording`` (see :class:`Seating` and :func:`replay`).

    In a staged recording the noise is that of the stages driven by the stress, and the floor
    holds in them (the first stage's rows below it are the seating when that stage is one).
    With ``denoise`` the rows below the floor are those of the driven stress's denoised path
    (:mod:`biomassfe.lab.denoise`), the path a replay follows: the first noisy reading above
    the floor can lie well below it on the loading path, and a replay started there would
    start too loose for its stress.
    """
    stages = recording.control_stages()
    seated = [st for st in stages if (recording.test, st.control.driven) in _SEATED]
    col = _SEATED[(recording.test, seated[0].control.driven)] if seated else None
    if col is None or col not in recording.columns:
        return Seating(column=None, floor_Pa=float(p_min), noise_Pa=0.0, rows=0, clamped=())
    v = np.asarray(recording.columns[col], dtype=float)
    t = recording.columns.get("time_s")
    if len(stages) > 1:
        # the noise of the stress where it was prescribed (elsewhere it is a response)
        idx = np.concatenate([np.arange(st.start, st.stop) for st in seated])
        noise = noise_level(v[idx], None if t is None else np.asarray(t)[idx])
    else:
        noise = noise_level(v, t)
    given = recording.meta.get("seating_floor_Pa")
    if isinstance(given, float) and math.isfinite(given) and given > 0:
        floor = max(float(p_min), given)
    else:
        floor = max(float(p_min), SEATING_NOISE_FACTOR * noise)
    if denoise:
        from biomassfe.lab.denoise import denoise_path

        v = v.copy()
        for lo, hi, inner in _stage_runs(stages, seated):
            v[lo:hi] = denoise_path(v[lo:hi], None if t is None else np.asarray(t)[lo:hi],
                                    inner).values
    above = np.flatnonzero(v >= floor * (1.0 - 1e-6))  # a floor written to 10 digits
    if float(recording.meta.get("seating_rows", 0.0) or 0.0) > 0:
        # without_seating() made this recording: its seating is gone (a fresh denoised path of
        # the rows kept may dip below the floor at the start; its targets are raised to it)
        above = np.concatenate([[0], above[above > 0]])
    if len(stages) > 1:
        low = v < floor * (1.0 - 1e-6)
        k = int(above[0]) if seated[0] is stages[0] and above.size else 0
        k = min(k, stages[0].stop - 1)  # the seating lies in the first stage
        clamped = tuple(int(i) for st in seated for i in range(max(st.start, k), st.stop)
                        if low[i])
        return Seating(column=col, floor_Pa=floor, noise_Pa=noise, rows=k, clamped=clamped)
    if above.size == 0 or above[0] >= v.size - 1:
        raise RecordingError(
            f"column {col!r} stays below the seating floor {floor:g} Pa "
            f"(max(p_min = {p_min:g} Pa, {SEATING_NOISE_FACTOR:g} x noise {noise:.3g} Pa)) "
            "in all rows but the last: there is no loading to replay", path=recording.path,
            column=col)
    k = int(above[0])
    clamped = tuple(int(i) for i in np.flatnonzero(v[k:] < floor * (1.0 - 1e-6)) + k)
    return Seating(column=col, floor_Pa=floor, noise_Pa=noise, rows=k, clamped=clamped)


def _index_runs(flags) -> list[tuple[int, int]]:
    """``(first, last)`` index of each run of consecutive true ``flags``."""
    out, start = [], None
    for k, f in enumerate(list(flags) + [False]):
        if f and start is None:
            start = k
        elif not f and start is not None:
            out.append((start, k - 1))
            start = None
    return out


def _stage_runs(stages, chosen) -> list[tuple[int, int, tuple[int, ...]]]:
    """``(first row, end row, stage starts inside)`` of each run of consecutive stages of
    ``chosen``."""
    flags = [any(st is c for c in chosen) for st in stages]
    return [(stages[i].start, stages[j].stop,
             tuple(stages[k].start - stages[i].start for k in range(i + 1, j + 1)))
            for i, j in _index_runs(flags)]


def replay_start(recording: Recording, p_min: float = P0_DEFAULT) -> tuple[int, float, float]:
    """``(row, void ratio, mean pressure)`` where a replay of ``recording`` starts.

    The row is the first after the seating (:func:`seating`); the void ratio there is the
    ``void_ratio`` column's, else ``e0 - (1 + e0) volumetric_strain``, else ``# e0:``; the
    pressure is the start state's mean stress (compression positive, Pa).
    """
    seat = seating(recording, p_min)
    rec = without_seating(recording, seat)
    prog, _ = replay_program(rec, substeps_per_row=1, p_min=p_min)
    p = -float(np.trace(prog.initial_local_stress())) / 3.0
    return seat.rows, float(rec.e0), p


def without_seating(recording: Recording, seat: Seating | None = None) -> Recording:
    """``recording`` without its seating rows (:func:`seating`), ``# e0:`` moved to the first
    row kept; the recording itself where there are none."""
    seat = seating(recording) if seat is None else seat
    k = seat.rows
    if k == 0:
        return recording
    cols = {name: np.asarray(v)[k:].copy() for name, v in recording.columns.items()}
    e0 = recording.e0
    vol = _VOLUMETRIC.get(recording.test)
    kept = recording.copy(columns=cols, path=recording.path)
    if vol in recording.columns:
        # from the strain, as the replay's strain offset is (replay_program): the void ratio
        # and the strains of the replay then agree as e0 - (1 + e0) eps_v
        e_k = e0 - (1.0 + e0) * _start_value(kept, vol)
    elif "void_ratio" in recording.columns:
        e_k = _start_value(kept, "void_ratio")
    else:
        e_k = e0
    out = recording.copy(columns=cols, path=recording.path)
    out.meta["e0"] = e_k
    out.meta["seating_floor_Pa"] = float(seat.floor_Pa)
    out.meta["seating_rows"] = float(k)
    return out


def replay_program(recording: Recording, *, substeps_per_row: int | None = None,
                   p_min: float = P0_DEFAULT, denoise: bool = True) -> tuple[Program, dict]:
    """The program that reproduces ``recording``'s loading (see :func:`replay`).

    ``recording`` must start at or above its seating floor (:func:`without_seating`); driven
    stress targets of later rows below the floor are raised to it. A staged recording gives
    one program stage per recording stage, each under its own control; the automatic substeps
    (``substeps_per_row`` None) are :func:`auto_substeps`'. ``denoise``: drive the model with the
    denoised paths of the driving channels (:mod:`biomassfe.lab.denoise`), stage by stage;
    ``Program.denoised`` says which were denoised and how. Returns the program and the strain
    offsets of the first row.
    """
    rec = recording
    seat = seating(rec, p_min, denoise=denoise)
    # a recording without_seating() made may start a little below the floor on another path
    # (raw readings, or the denoised path of the rows kept): its targets are raised to it
    if seat.rows and "seating_rows" not in rec.meta:
        raise ProgramError(f"the first {seat.rows} row(s) of {rec.path or 'the recording'} are "
                           f"below the seating floor {seat.floor_Pa:g} Pa of {seat.column}; "
                           "replay without_seating(recording)")
    if substeps_per_row is not None and not (
            isinstance(substeps_per_row, (int, np.integer)) and substeps_per_row >= 1):
        raise ProgramError(f"substeps_per_row = {substeps_per_row!r} is invalid; allowed: an "
                           "integer >= 1, or None (automatic)")
    n = rec.n
    if n < 2:
        raise RecordingError("replay needs at least two rows", path=rec.path)
    parts = rec.control_stages()
    offsets: dict = {}
    targets = []
    notes: list = []
    t = rec.columns.get("time_s")
    times = np.asarray(t, dtype=float) if t is not None else np.arange(n, dtype=float)
    runs = _driven_runs(rec, parts, seat.floor_Pa) if denoise else {}
    raised: dict = {}
    floored: set = set()
    for i, part in enumerate(parts):
        # a 'constant' constraint without its header key holds the stage-start row's value
        smooth = _Smoother(None if t is None else times, runs, i, notes, raised)
        kinds, table, spin, start = _replay_targets(rec, part.control, seat.floor_Pa,
                                                    max(part.start - 1, 0), offsets, smooth)
        if seat.column is not None:
            # rows of this stage whose driven stress was raised to a floor
            floored.update(r for r in raised.get(seat.column, ()) if part.start <= r
                           < part.stop and r > 0)
            raised.clear()
        targets.append((kinds, table))
        if part is parts[0]:
            sa0, sr0, tau0 = start
    if float(rec.meta.get("seating_rows", 0.0) or 0.0) > 0:
        # a recording without its seating rows: its strains are still measured from the
        # seating's first row, and the replay's response strains start from the kept first
        # row's (the intercept of the first rows, so that one noisy value does not shift all)
        for name in _STRAIN_COLUMNS:
            if name in rec.columns and name not in offsets:
                offsets[name] = _start_value(rec, name)
    if sa0 is None or sr0 is None or (sa0 + 2.0 * sr0) / 3.0 < p_min:
        sa0 = sr0 = p_min if sa0 is None or sa0 < p_min else sa0
        if (sa0 + 2 * sr0) / 3 < p_min:
            sa0 = sr0 = p_min
    s0 = -np.diag([sa0, sr0, sr0])
    s0[0, 1] = s0[1, 0] = -tau0
    stages = []
    for part, (kinds, table) in zip(parts, targets, strict=True):
        # rows a .. b-1, reached from row a-1 (the previous stage's end, or the start)
        a, b = max(part.start, 1), part.stop
        if b <= a:
            continue  # a first stage of the start row alone
        T = float(times[b - 1] - times[a - 1])
        fr = tuple(((times[a:b] - times[a - 1]) / T).tolist())
        fr = fr[:-1] + (1.0,)
        ctrl = tuple(Control(k, target=0.0) for k in kinds)
        if substeps_per_row is None:
            if a == 1:
                start = np.where(np.array(kinds) == "stress", s0.reshape(9)[FLAT_POSITION], 0.0)
            else:
                start = table[a - 1]
            subs = auto_substeps(kinds, table[a:b], start, p_min)
        else:
            subs = int(substeps_per_row)
        name = "replay" if part.number is None else f"replay stage {part.number}"
        stages.append(LoadStage(duration_s=T, controls=ctrl, row_fractions=fr, substeps=subs,
                                shear_spin=spin, table=table[a:b], name=name))
    prog = Program(test=rec.test, stages=tuple(stages), e0=rec.e0, control=rec.control,
                   columns=tuple(rec.columns), initial_stress=s0, name="replay",
                   denoised=tuple(notes), meta={"floor_rows": float(len(floored))})
    return prog, offsets


_STRAIN_COLUMNS = ("axial_strain", "volumetric_strain", "shear_strain")


def _start_value(rec: Recording, name: str, rows: int | None = None) -> float:
    """The value of column ``name`` at the first row, from the parabola through the first
    ``rows`` rows (default: a twentieth of the recording, 5 to 40; the line through them
    where there are fewer than 6), so that the noise of one row does not set it."""
    if rows is None:
        rows = int(np.clip(rec.n // 20, 8, 40))
    v = np.asarray(rec.columns[name], dtype=float)[:rows]
    if v.size < 3:
        return float(v[0])
    t = rec.columns.get("time_s")
    x = (np.asarray(t, dtype=float)[:rows] if t is not None else np.arange(v.size, dtype=float))
    x = (x - x[0]) / max(float(x[-1] - x[0]), 1e-300)
    A = np.vstack([np.ones(v.size), x] + ([x * x] if v.size >= 6 else [])).T
    coef, *_ = np.linalg.lstsq(A, v, rcond=None)
    return float(coef[0])


def _driven_runs(rec: Recording, parts, floor_Pa: float) -> dict:
    """Where each driving channel is denoised: ``(name, part index) -> (first row, end row,
    stage starts inside, label)`` for every run of consecutive stages driven by the channel
    (a load-controlled hold, loop and cycles are one run with a corner at each stage change,
    so that short stages share the noise estimate of the run)."""
    asked = []
    for part in parts:
        names: list = []

        def note(name, values, names=names):
            names.append(name)
            return np.asarray(values, dtype=float)

        _replay_targets(rec, part.control, floor_Pa, max(part.start - 1, 0), {}, note)
        asked.append(set(names))
    runs: dict = {}
    for name in set().union(*asked):
        for i, j in _index_runs([name in a for a in asked]):
            lo, hi = parts[i].start, parts[j].stop
            inner = tuple(parts[k].start - lo for k in range(i + 1, j + 1))
            nums = [parts[k].number for k in (i, j)]
            label = None if nums[0] is None else (
                f"{nums[0]}" if i == j else f"{nums[0]}-{nums[1]}")
            for k in range(i, j + 1):
                runs[(name, k)] = (lo, hi, inner, label)
    return runs


#: rows the noise of a measured start value is estimated from
START_NOISE_ROWS = 40


def _measured_start(rec: Recording, name: str) -> float | None:
    """The start value of a measured (response) column: its first value, or None (not known:
    zero load) where that is within three noise deviations (of the first
    :data:`START_NOISE_ROWS` rows) of zero.

    A stress reads noise around zero at the start of a test from zero load (the shear stress
    of a consolidation, the stresses of a strain-driven oedometer): a model started from that
    noise (a shear stress of a few pascals at a few hundred pascals of normal stress, an
    axial stress of 700 Pa where it was 10 Pa) starts in a state the material never was in,
    and remembers it.
    """
    v = np.asarray(rec.columns[name], dtype=float)
    t = rec.columns.get("time_s")
    x = np.asarray(t, dtype=float) if t is not None else np.arange(v.size, dtype=float)
    noise = noise_level(v[:START_NOISE_ROWS], x[:START_NOISE_ROWS])
    return None if abs(float(v[0])) <= 3.0 * noise else float(v[0])


class _Smoother:
    """The denoised path of a driving channel over its run of stages (:func:`_driven_runs`,
    :func:`replay_program`); the other rows keep the recorded values."""

    def __init__(self, times, runs: dict, part: int, notes: list, raised: dict):
        self.times, self.runs, self.part, self.notes = times, runs, part, notes
        self.applied: set = set()  # channels denoised in this stage
        self.raised = raised  # channel -> rows whose target was raised to a floor

    def __call__(self, name: str, values) -> np.ndarray:
        v = np.array(values, dtype=float)
        run = self.runs.get((name, self.part))
        if run is None:
            return v
        from biomassfe.lab.denoise import denoise_path

        lo, hi, inner, label = run
        d = denoise_path(v[lo:hi], None if self.times is None else self.times[lo:hi], inner)
        if d.applied:
            v[lo:hi] = d.values
            self.applied.add(name)
            if not any(n[0] == name and n[1] == label for n in self.notes):
                self.notes.append((name, label, d))
        return v


def _floored(smooth, name: str, values, floor_Pa: float) -> np.ndarray:
    """A driven stress at or above its floor: the seating floor where it is driven as
    recorded; ``P0_DEFAULT`` where its denoised path is followed (the noise no longer drives
    it towards zero, and the model unloads along the path down to where it has stiffness)."""
    v = smooth(name, values)
    floor = P0_DEFAULT if name in getattr(smooth, "applied", ()) else floor_Pa
    floor = min(floor, floor_Pa)
    low = v < floor * (1.0 - 1e-6)
    if hasattr(smooth, "raised"):
        smooth.raised[name] = smooth.raised.get(name, set()) | set(
            np.flatnonzero(low).tolist())
    return np.maximum(v, floor)


def _replay_targets(rec: Recording, ctl, floor_Pa: float, first: int, offsets: dict,
                    smooth=None):
    """Targets of every row of ``rec`` under the control ``ctl`` (:func:`replay_program`).

    Returns ``(kinds, table, spin, (sa0, sr0, tau0))``: the control kind of each component,
    the ``(n, 6)`` targets (nominal strain from row 0, or stress, tension positive), the
    shear spin and the start stresses of row 0 (compression positive; None where unknown).
    ``first`` is the row whose value a ``constant`` constraint without its header key holds;
    the strain offsets of row 0 are added to ``offsets``. ``smooth(name, values)`` gives the
    path a recorded driving channel is replayed along (default: as recorded).
    """
    if smooth is None:
        def smooth(name, values):
            return np.asarray(values, dtype=float)
    test = rec.test
    n = rec.n
    meta = rec.meta
    col = rec.columns.get
    kinds = ["strain"] * 6
    table = np.zeros((n, 6))  # targets at every row (row 0 unused)
    sa0 = sr0 = None  # initial axial / radial stress, compression positive
    tau0 = 0.0
    spin = None

    def nominal(name):
        v = smooth(name, rec.column(name))
        offsets[name] = float(v[0])
        return (1.0 - v) / (1.0 - v[0]) - 1.0

    if test in ("oedometer", "triaxial"):
        p = col("mean_stress_Pa")
        q = col("deviator_stress_Pa")
        if ctl.driven == "axial_strain":
            table[:, 0] = nominal("axial_strain")
        else:
            kinds[0] = "stress"
            table[:, 0] = -(_floored(smooth, "axial_stress_Pa", rec.column("axial_stress_Pa"),
                                     floor_Pa)
                            if test == "oedometer"
                            else smooth("axial_stress_Pa", rec.column("mean_stress_Pa")
                                        + 2.0 / 3.0 * q))
        if test == "triaxial":
            kinds[1] = kinds[2] = "stress"
            if ctl.constraints["radial_stress"] == "constant":
                radial = np.full(n, float(meta["cell_pressure_Pa"]))
            else:
                radial = smooth("radial_stress_Pa", rec.column("mean_stress_Pa")
                                - rec.column("deviator_stress_Pa") / 3.0)
            table[:, 1] = table[:, 2] = -radial
            if p is not None and q is not None:
                p_0 = float(p[0])
                q_0 = _measured_start(rec, "deviator_stress_Pa") or 0.0
                sa0, sr0 = p_0 + 2.0 * q_0 / 3.0, p_0 - q_0 / 3.0
            else:
                sa0 = sr0 = float(meta["cell_pressure_Pa"])
        else:
            if ctl.driven == "axial_stress":
                sa0 = max(-float(table[0, 0]), floor_Pa)
            elif col("axial_stress_Pa") is not None:
                sa0 = _measured_start(rec, "axial_stress_Pa")
            if col("radial_stress_Pa") is not None:
                sr0 = _measured_start(rec, "radial_stress_Pa")
            if sr0 is None and sa0 is not None:
                sr0 = float(meta.get("K0", 1.0)) * sa0
    elif test == "isotropic":
        if ctl.driven == "mean_stress":
            kinds[0] = kinds[1] = kinds[2] = "stress"
            table[:, 0] = table[:, 1] = table[:, 2] = -_floored(
                smooth, "mean_stress_Pa", rec.column("mean_stress_Pa"), floor_Pa)
        else:
            v = smooth("volumetric_strain", rec.column("volumetric_strain"))
            offsets["volumetric_strain"] = float(v[0])
            table[:, 0] = table[:, 1] = table[:, 2] = ((1.0 - v) / (1.0 - v[0])) ** (1 / 3) - 1
        if ctl.driven == "mean_stress":
            sa0 = sr0 = -float(table[0, 0])
        elif col("mean_stress_Pa") is not None:
            sa0 = _measured_start(rec, "mean_stress_Pa")
            sr0 = sa0
    elif test == "simple_shear":
        spin = "xy"
        kinds[0] = "stress"
        if ctl.constraints["normal_stress"] == "recorded":
            normal = smooth("normal_stress_Pa", rec.column("normal_stress_Pa"))
        elif "normal_stress_Pa" in meta:
            normal = np.full(n, float(meta["normal_stress_Pa"]))
        else:
            normal = np.full(n, float(rec.column("normal_stress_Pa")[first]))
        table[:, 0] = -normal
        sa0 = float(normal[0]) if ctl.constraints["normal_stress"] == "recorded" or \
            col("normal_stress_Pa") is None else float(col("normal_stress_Pa")[0])
        sr0 = float(meta.get("K0", 1.0)) * sa0
        if ctl.driven == "shear_strain":
            g = smooth("shear_strain", rec.column("shear_strain"))
            offsets["shear_strain"] = float(g[0])
            table[:, 3] = -(g - g[0])
        else:
            kinds[3] = "stress"
            table[:, 3] = -smooth("shear_stress_Pa", rec.column("shear_stress_Pa"))
        if kinds[3] == "stress":
            tau0 = -float(table[0, 3])
        elif col("shear_stress_Pa") is not None:
            tau0 = _measured_start(rec, "shear_stress_Pa") or 0.0
    else:  # validate() refuses other tests
        raise RecordingError(f"replay of {test!r} recordings is not supported", path=rec.path)
    return kinds, table, spin, (sa0, sr0, tau0)


def replay(model, recording: Recording, *, substeps_per_row: int | None = None,
           denoise: bool = True) -> Recording:
    """Reproduce ``recording``'s loading program with ``model``.

    The ``# control:`` line and the controlled columns define the path (e.g. a drained
    triaxial recording drives its ``axial_strain`` with the radial stress held at
    ``cell_pressure_Pa``; a stress-controlled oedometer drives ``axial_stress_Pa`` with zero
    radial strain, holds included). A staged recording (a ``stage`` column and one
    ``# control[k]:`` line per stage) is replayed stage by stage, each under its own control
    from the state where the previous stage ended; a row's stage drives the step from the row
    before it, so the path has no jump at a stage boundary. Rows are one unit of time apart
    when there is no ``time_s`` column. The start is the first replayed row's stress
    (``# K0:`` or isotropic where the lateral stress was not measured; at least 10 Pa
    isotropic) and void ratio.

    Zero load. The model has no stiffness at zero stress, so a stress-driven test
    (oedometer driven by ``axial_stress_Pa``, isotropic by ``mean_stress_Pa``) that starts at
    zero load (seating) or is unloaded to zero is replayed above a *seating floor*
    (:func:`seating`): ``max(10 Pa, 3 x the noise deviation of the driven column)``
    (:func:`noise_level`: 0 for a noise-free recording, whose floor is then 10 Pa), or
    ``max(10 Pa, F)`` with a ``# seating_floor_Pa: F`` header line.

    * Seating: the leading rows below the floor are not replayed. The replay starts at the
      first row at or above it, from that row's stress and void ratio (the ``void_ratio``
      column, else ``e0 - (1 + e0) volumetric_strain``); the model rows of the seating repeat
      that start state and are not fitted (``biomassfe.calibration`` and
      ``biomassfe.diagnose`` drop them, :func:`without_seating`).
    * Unloading below the floor: with ``denoise`` (a noisy driven stress) the model follows
      the denoised unloading down to 10 Pa (``P0_DEFAULT``), below which it has no stiffness;
      driven as recorded, the driven stress follows the recording down to the floor and is
      held there while the recorded stress goes on to zero, and the rebound below the floor
      is not modelled. The rows stay in the comparison, so that what is not modelled shows
      as a misfit instead of being hidden.

    The returned header says ``# seating_rows:``, ``# seating_floor_Pa:`` and
    ``# floor_rows:`` (rows whose driven stress was raised to a floor) where a floor applied.

    Noise on the driving channels. A transducer reads the prescribed quantity with noise too,
    and a model driven along every noisy reversal ratchets (its stress drifts in a hold, its
    void ratio compacts in shear). With ``denoise`` (the default) each driving channel whose
    noise is measurable is replaced, stage by stage, by its denoised path
    (:mod:`biomassfe.lab.denoise`: straight segments between the events the data show, held
    exactly where the data hold); the header line ``# denoised:`` says which and how (noise,
    segments, holds, recorded - denoised RMS). Noise-free channels are driven as recorded.

    ``substeps_per_row``: driver steps between two rows; None (default) takes as many as
    keep every step below 1e-3 nominal strain and 5 % relative stress change
    (:func:`auto_substeps`), i.e. one step per row for densely sampled recordings.

    Returns a recording with the same rows and columns, holding the model's values (the
    controlled columns reproduce the recorded ones, above the floor). Header keys are copied,
    with the model's name and parameters added. A failed step raises
    :class:`ConvergenceError` naming the file, the row (1-based, with its line in the file)
    and the time it was driving towards.
    """
    seat = seating(recording, denoise=denoise)
    rec = without_seating(recording, seat)
    k = seat.rows
    prog, offsets = replay_program(rec, substeps_per_row=substeps_per_row, denoise=denoise)
    cols = replay_columns(model, recording, rec, k, prog, offsets)
    meta = dict(recording.meta)
    meta.update(model_meta(model))
    meta["particle_density_kg_m3"] = recording.meta.get(
        "particle_density_kg_m3", meta.get("particle_density_kg_m3"))
    if meta["particle_density_kg_m3"] is None:
        del meta["particle_density_kg_m3"]
    if seat.column is not None and (k or seat.clamped):
        meta["seating_rows"] = float(k)
        meta["seating_floor_Pa"] = float(seat.floor_Pa)
        meta["floor_rows"] = float(prog.meta.get("floor_rows", len(seat.clamped)))
    if prog.denoised:
        meta["denoised"] = denoising_summary(prog)
    if recording.path:
        meta["replay_of"] = str(recording.path)
    return Recording(test=recording.test, meta=meta, columns=cols)


def replay_columns(model, recording: Recording, rec: Recording, seating_rows: int,
                   prog: Program, offsets: dict, *,
                   rows: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """Run a replay program; returns the columns of the replayed recording.

    ``rec`` is ``recording`` less its ``seating_rows`` seating rows (:func:`without_seating`),
    ``prog`` and ``offsets`` are what :func:`replay_program` made of ``rec``. The program drives
    to every row of ``rec``, or to its ``rows`` alone, and then the values at the other rows are
    interpolated in time. The seating rows hold the start state; ``time_s`` and ``stage`` are the
    recording's. A failed step raises :class:`ConvergenceError` naming the file, the row and its
    time.
    """
    k = seating_rows
    st = model.initial_state(1, prog.initial_local_stress(), prog.e0)
    try:
        hist = run_element(model, prog, st)
    except ConvergenceError as exc:
        raise _replay_failure(recording, rec, k, exc) from exc
    cols = history_columns(hist, list(rec.columns), offsets=offsets)
    if rows is not None:
        t = rec.columns.get("time_s")
        times = np.asarray(t, dtype=float) if t is not None else np.arange(rec.n, dtype=float)
        driven_to = times[np.asarray(rows)]
    for name, v in cols.items():
        if name in ("time_s", STAGE_COLUMN):
            cols[name] = np.asarray(recording.columns[name], dtype=float).copy()
        else:
            at_rows = v if rows is None else np.interp(times, driven_to, v)
            cols[name] = np.concatenate([np.full(k, v[0]), at_rows])
    return cols


#: driving channels that are recording columns themselves (a triaxial's driven axial or
#: radial stress is computed from the mean and deviator stress columns, which are responses)
_PLAIN_DRIVEN = {("oedometer", "axial_stress_Pa"), ("oedometer", "axial_strain"),
                 ("triaxial", "axial_strain"), ("isotropic", "mean_stress_Pa"),
                 ("isotropic", "volumetric_strain"), ("simple_shear", "shear_strain"),
                 ("simple_shear", "normal_stress_Pa"), ("simple_shear", "shear_stress_Pa")}


def denoised_copy(recording: Recording) -> tuple[Recording, np.ndarray] | None:
    """``recording`` (without seating rows, :func:`without_seating`) with each denoised
    driving column replaced by its denoised path, and the rows either side of every corner of
    those paths (a subsample that keeps them replays the same path). None where nothing is
    denoised, or where a denoised channel is not a column of its own (a triaxial's stresses).
    """
    rec = without_seating(recording)
    parts = rec.control_stages()
    seat = seating(rec)
    runs = _driven_runs(rec, parts, seat.floor_Pa)
    t = rec.columns.get("time_s")
    cols = {k: np.array(v, dtype=float) for k, v in rec.columns.items()}
    corners: set = set()
    done: set = set()
    from biomassfe.lab.denoise import denoise_path

    for (name, _), (lo, hi, inner, _) in runs.items():
        if (name, lo) in done:
            continue
        done.add((name, lo))
        if (rec.test, name) not in _PLAIN_DRIVEN:
            # a channel computed from response columns: denoised, it cannot be written back
            values = np.asarray(rec.columns["mean_stress_Pa"], dtype=float) + (
                2.0 / 3.0 if name == "axial_stress_Pa" else -1.0 / 3.0) * np.asarray(
                rec.columns["deviator_stress_Pa"], dtype=float)
            if denoise_path(values[lo:hi], None if t is None else np.asarray(t)[lo:hi],
                            inner).applied:
                return None
            continue
        d = denoise_path(cols[name][lo:hi], None if t is None else np.asarray(t)[lo:hi],
                         inner)
        if not d.applied:
            continue
        cols[name][lo:hi] = d.values
        x = np.asarray(t, dtype=float)[lo:hi] if t is not None else np.arange(hi - lo,
                                                                               dtype=float)
        for c in d.corners:
            j = int(np.searchsorted(x, c))
            corners.update(r for r in range(lo + j - 1, lo + j + 2) if lo <= r < hi)
        corners.update({lo, hi - 1})
    if not corners:
        return None
    # measured start values the full recording reads as zero load stay zero in a subsample
    # (whose first rows span too much of the test to estimate their noise)
    driven = {name for name, part in runs if part == 0}  # driven in the first stage
    for name in ("axial_stress_Pa", "radial_stress_Pa", "mean_stress_Pa", "deviator_stress_Pa",
                 "shear_stress_Pa"):
        if name in cols and name not in driven and _measured_start(rec, name) is None:
            cols[name][0] = 0.0
    return rec.copy(columns=cols, path=rec.path), np.array(sorted(corners), dtype=int)


def driving_paths(recording: Recording) -> list[dict]:
    """How a replay drives ``recording``: per denoised driving channel ``{"column", "stages",
    "noise", "segments", "holds", "rms", "corners_s"}`` (stages: None for a one-control
    recording, else ``"k"`` or ``"j-k"``); empty where every channel is driven as recorded."""
    seat = seating(recording)
    prog, _ = replay_program(without_seating(recording, seat))
    return [{"column": name, "stages": number, "noise": float(d.noise),
             "segments": int(d.segments), "holds": int(d.holds), "rms": float(d.rms),
             "corners_s": [float(c) for c in d.corners]}
            for name, number, d in prog.denoised]


def denoising_summary(prog: Program) -> str:
    """One line naming every denoised driving channel of a replay program and how."""
    parts = []
    for name, number, d in prog.denoised:
        unit = "Pa" if name.endswith("_Pa") else ""
        where = name if number is None else f"{name} (stage {number})"
        where = where.replace("(stage ", "(stages ") if "-" in str(number) else where
        parts.append(f"{where}: {d.describe(unit)}")
    return "; ".join(parts)


def _replay_failure(recording: Recording, rec: Recording, k: int,
                    exc: ConvergenceError) -> ConvergenceError:
    """``exc`` restated with the file, the row and its time (``rec`` is ``recording`` less its
    ``k`` seating rows)."""
    if exc.t is None:
        return exc
    t = rec.columns.get("time_s")
    times = np.asarray(t, dtype=float) if t is not None else np.arange(rec.n, dtype=float)
    rel = times - times[0]
    j = int(min(np.searchsorted(rel, exc.t - 1e-9 * max(abs(exc.t), 1.0)), rec.n - 1))
    row = j + k
    line = None if recording.lines is None else recording.lines["rows"][row]
    where = str(recording.path) if recording.path else "<recording>"
    if line is not None:
        where += f":{line}"
    return ConvergenceError(f"{where}: row {row + 1}, t = {times[j]:g} s: {exc}",
                            t=exc.t, row=row)
