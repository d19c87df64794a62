"""Fitting model parameters to element-test recordings by simulation (thesis sec. 2.3.3).

Every recording is replayed through the single-element lab (:func:`biomassfe.lab.replay.replay`:
the same model object the solver uses) and compared column by column.

The misfit measure used throughout (and reported by ``biomassfe calibrate``)::

    RMSE = mean over recordings r and compared columns c of  rms(sim_rc - rec_rc) / range(rec_rc)

i.e. the root-mean-square error of each compared column divided by that column's recorded range
(max - min), averaged. A value of 0.05 means the model misses by 5 % of the measured span.
:func:`fit_parameters` minimises the sum of squares of the same normalised residuals (each
row of recording r, column c scaled by ``1/(range_rc sqrt(N_r C_r R))``, so that the cost is the
mean of the squared per-column RMSEs) with :func:`scipy.optimize.least_squares`.

Parameters are fitted in transformed variables
(:class:`~biomassfe.calibration.core.StartScaled`): ``ln`` for scale parameters such as ``h_s``
(which ranges over decades), the value divided by its start value otherwise, inside bounds
(:func:`~biomassfe.calibration.core.default_bounds`: the model's ``Parameters`` field bounds,
tightened to a physically sensible window around the start). A simulation that fails (invalid
parameter combination, non-finite stress, an error in the lab) gives the optimiser a large
finite residual (:data:`~biomassfe.calibration.core.PENALTY`), so it backs off instead of
crashing. That residual is the optimiser's alone: no reported RMSE is built on a failed replay.
Where one fails, the RMSE is None and the result says which recording failed and why (the
lab's message names the file, row, time and cause).

Two one-parameter steps of the thesis are built on the same machinery:
:func:`fit_beta_oedometer` (Fig. 2.4: ``beta`` from the density evolution in oedometer tests)
and :func:`biomassfe.calibration.ring_shear.fit_alpha_peak_strength` (Fig. 2.6).
"""

from __future__ import annotations

import dataclasses
import math
import time
import warnings
from collections.abc import Callable, Mapping, Sequence

import numpy as np
from scipy import optimize

import constitutive

from .core import (
    PENALTY,
    StartScaled,
    block_rmse,
    column_ranges,
    column_rms,
    covariance,
    default_bounds,
    field_meta,
    log_scaled,
    recording_scales,
    residual_block,
    resolve_start,
    scattered_starts,
)

__all__ = [
    "FitResult",
    "ScalarFit",
    "compare",
    "default_columns",
    "failure_reason",
    "fit_beta_oedometer",
    "fit_parameters",
    "fit_scalar",
    "fitting_rows",
    "rmse",
    "scalar_search",
    "simulate",
    "subsample",
]

# response columns worth comparing, per (test, driven quantity); the driven column and the
# kinematically redundant ones are left out (e.g. void_ratio follows volumetric_strain)
_RESPONSES = {
    ("triaxial", "axial_strain"): (("deviator_stress_Pa",), ("volumetric_strain", "void_ratio")),
    ("triaxial", "axial_stress"): (("axial_strain",), ("volumetric_strain", "void_ratio")),
    ("oedometer", "axial_stress"): (("void_ratio", "axial_strain"), ("radial_stress_Pa",)),
    ("oedometer", "axial_strain"): (("axial_stress_Pa",), ("radial_stress_Pa",)),
    ("isotropic", "mean_stress"): (("volumetric_strain", "void_ratio"),),
    ("isotropic", "volumetric_strain"): (("mean_stress_Pa",),),
    ("simple_shear", "shear_strain"): (("shear_stress_Pa",), ("void_ratio",)),
    ("simple_shear", "shear_stress"): (("shear_strain",), ("void_ratio",)),
}


def _lab():
    # imported lazily: the analytic calibration steps do not need the lab
    from biomassfe.lab import replay

    return replay


# -- recordings ------------------------------------------------------------------------------
def default_columns(rec) -> list[str]:
    """The response columns of ``rec`` compared by default (see ``_RESPONSES``).

    From each group the first column present is taken; columns with no range are dropped. A
    staged recording compares the response columns of each of its stages' controls.
    """
    groups = ()
    for st in rec.control_stages():
        more = _RESPONSES.get((rec.test, st.control.driven))
        if more is None:
            groups = tuple((c,) for c in rec.columns if c not in ("time_s", "stage"))
            break
        groups += tuple(g for g in more if g not in groups)
    out = []
    for group in groups:
        for c in group:
            if c in rec.columns and np.ptp(rec.columns[c]) > 0:
                out.append(c)
                break
    if not out:
        raise ValueError(f"recording {rec.path or rec.test!r} has no response column with a range"
                         f" to compare (columns: {list(rec.columns)})")
    return out


def fitting_rows(rec, max_rows: int | None):
    """``rec`` as fitted with at most about ``max_rows`` rows (:func:`subsample`).

    A recording whose driving channels are denoised (:func:`biomassfe.lab.replay.replay`) is
    subsampled from its denoised copy, the rows either side of every corner of the driven
    path kept (:func:`biomassfe.lab.replay.denoised_copy`): a subsample of the noisy rows
    would drive the model along the noise, with too few rows to denoise it. Where a denoised
    channel is not a column of its own (a triaxial's stresses), every row is fitted.
    """
    if max_rows is None or rec.n <= max_rows:
        return rec
    element = _lab()
    try:
        den = element.denoised_copy(rec)
        driven = bool(element.replay_program(element.without_seating(rec))[0].denoised)
    except Exception:  # noqa: BLE001 - the replay will say what is wrong with the recording
        den, driven = None, False
    if den is None:
        return rec if driven else subsample(rec, max_rows)
    copy, corners = den
    even = np.unique(np.round(np.linspace(0, copy.n - 1, max_rows)).astype(int))
    idx = np.unique(np.concatenate([even, corners]))
    return copy.copy(columns={k: np.asarray(v)[idx] for k, v in copy.columns.items()},
                     path=copy.path)


def subsample(rec, max_rows: int | None):
    """A copy of ``rec`` with at most ``max_rows`` rows, evenly spread, first and last kept.

    The lab integrates between rows with the model's own error control, so fewer rows make a
    replay faster at a small loss of accuracy (the comparison is then on those rows only).
    A staged recording keeps the last row of every stage too (where its control changes), so
    it may keep a few more.
    """
    if max_rows is None or rec.n <= max_rows:
        return rec
    if max_rows < 2:
        raise ValueError("max_rows must be at least 2")
    idx = np.unique(np.round(np.linspace(0, rec.n - 1, max_rows)).astype(int))
    if "stage" in rec.columns:
        ends = np.flatnonzero(np.diff(np.asarray(rec.columns["stage"])) != 0)
        idx = np.union1d(idx, ends)
    return rec.copy(columns={k: np.asarray(v)[idx] for k, v in rec.columns.items()},
                    path=rec.path)


def compare(sim, rec, columns: Sequence[str], ranges: np.ndarray | None = None) -> np.ndarray:
    """Per-column normalised RMSE (``rms(sim - rec) / range(rec)``) of ``sim`` against ``rec``."""
    ranges = column_ranges(rec, columns) if ranges is None else ranges
    out = np.empty(len(columns))
    for k, c in enumerate(columns):
        d = np.asarray(sim.columns[c], dtype=float) - np.asarray(rec.columns[c], dtype=float)
        out[k] = math.sqrt(float(np.mean(d * d))) / ranges[k]
    return out


def simulate(model, recordings: Sequence) -> list:
    """Replay each recording with ``model``; a failed replay is returned as the exception."""
    element = _lab()
    out = []
    for rec in recordings:
        try:
            with warnings.catch_warnings(), np.errstate(all="ignore"):
                warnings.simplefilter("ignore")
                sim = element.replay(model, rec)
            out.append(sim)
        except Exception as exc:  # noqa: BLE001 - any model or lab failure is reported as such
            out.append(exc)
    return out


def _label(rec, i: int) -> str:
    return str(rec.path) if rec.path else f"recording {i + 1}"


def failure_reason(sim, rec, columns: Sequence[str], i: int = 0) -> str | None:
    """Why the replay ``sim`` of ``rec`` (the ``i``-th recording) gives no misfit, or None.

    A failed replay (an exception: the lab's names the file, row, time and cause) or one with
    non-finite values in a compared column. The text starts with the recording's name.
    """
    label = _label(rec, i)
    if isinstance(sim, Exception):
        text = str(sim) or type(sim).__name__
    else:
        bad = [c for c in columns if not np.all(np.isfinite(np.asarray(sim.columns[c],
                                                                          dtype=float)))]
        if not bad:
            return None
        text = f"the replay gave non-finite values of {', '.join(bad)}"
    if text.startswith("<recording>"):  # the lab's name of a recording without a file
        text = text[len("<recording>"):].lstrip(": ")
    return text if text.startswith(label) else f"{label}: {text}"


def rmse(model, recordings: Sequence, columns=None,
         failures: list | None = None) -> tuple[float | None, list[float | None]]:
    """Overall and per-recording RMSE (module docstring) of ``model`` on ``recordings``.

    ``columns``: None (defaults per recording), a list used for all, or one list per recording.
    A recording whose replay failed has no RMSE (None), and then neither has the whole set;
    ``failures``, a list, receives per recording why its replay failed (None where it ran).
    """
    recordings = [_lab().without_seating(r) for r in recordings]
    cols = _columns_for(recordings, columns)
    sims = simulate(model, recordings)
    per, why = [], []
    for i, (rec, sim, c) in enumerate(zip(recordings, sims, cols, strict=True)):
        why.append(failure_reason(sim, rec, c, i))
        per.append(None if why[-1] is not None else float(np.mean(compare(sim, rec, c))))
    if failures is not None:
        failures[:] = why
    return _mean_or_none(per), per


def _mean_or_none(per: Sequence[float | None]) -> float | None:
    """The mean of ``per``, or None when one of them is None (a failed replay)."""
    return None if any(v is None for v in per) else float(np.mean(per))


def _failure_text(why: Sequence[str | None]) -> str | None:
    bad = [w for w in why if w is not None]
    return "; ".join(bad) if bad else None


def _columns_for(recordings, columns) -> list[list[str]]:
    if columns is None:
        return [default_columns(r) for r in recordings]
    if len(columns) and isinstance(columns[0], str):
        return [list(columns) for _ in recordings]
    if len(columns) != len(recordings):
        raise ValueError("columns: give one list for all recordings or one per recording")
    return [list(c) if c is not None else default_columns(r)
            for c, r in zip(columns, recordings, strict=True)]


@dataclasses.dataclass(frozen=True, kw_only=True)
class FitResult:
    """Outcome of :func:`fit_parameters` (values SI, angles in degrees).

    Attributes:
        model: registered model name.
        free: fitted parameter names; ``bounds`` their fitting bounds.
        start_params, start_values: the start parameter dataclass and its free values.
        params, values: the fitted parameter dataclass and its free values.
        stderr: standard error per free parameter from the Jacobian at the optimum,
            ``sqrt(diag(s^2 (J^T J)^-1))`` with ``s^2 = SSR/(m - p)``, mapped from the
            transformed variables (inf where the Jacobian is rank deficient).
        correlation: correlation matrix of the free parameters (same source).
        rmse, rmse_start: overall RMSE (module docstring) at the optimum and at the start;
            None where a replay failed (see ``failures``).
        rmse_per_recording, rmse_per_recording_start: per recording (None: its replay failed).
        rmse_per_column, rmse_per_column_start: per recording, the normalised RMSE of each
            compared column (in the order of ``columns``; None where the replay failed).
        columns: compared columns per recording.
        residuals: per recording, the normalised residual vector (sim - rec)/range, columns
            stacked in the order of ``columns`` (None where the replay failed).
        n_evaluations: simulations of the whole recording set (Jacobian columns included).
        history: one dict per evaluation: parameter values and the RMSE (None, with
            ``failed``, where a replay failed).
        starts: for each start of a multi-start, its start values, end values and cost (None,
            with ``failed``, where a replay at the end failed).
        success, message: from the best least-squares run.
        seconds: wall time.
        kept_start: the best run ended at a higher cost than the start's, or where a replay
            failed, so the start parameters are returned (``success`` False, ``message`` says
            so, ``stderr`` inf).
        failures, failures_start: per recording, why its replay with the returned (start)
            parameters failed, naming the recording, row, time and cause; None where it ran.
    """

    model: str
    free: list[str]
    bounds: dict[str, tuple[float, float]]
    start_params: object
    start_values: dict[str, float]
    params: object
    values: dict[str, float]
    stderr: dict[str, float]
    correlation: np.ndarray
    rmse: float | None
    rmse_start: float | None
    rmse_per_recording: list[float | None]
    rmse_per_recording_start: list[float | None]
    rmse_per_column: list[list[float] | None]
    rmse_per_column_start: list[list[float] | None]
    columns: list[list[str]]
    residuals: list[np.ndarray | None]
    n_evaluations: int
    history: list[dict]
    starts: list[dict]
    success: bool
    message: str
    seconds: float
    kept_start: bool = False
    failures: list[str | None] = dataclasses.field(default_factory=list)
    failures_start: list[str | None] = dataclasses.field(default_factory=list)

    def summary(self) -> dict:
        """A JSON-ready summary (no arrays)."""
        return {
            "model": self.model,
            "free": self.free,
            "start": self.start_values,
            "fitted": self.values,
            "stderr": self.stderr,
            "bounds": {k: list(v) for k, v in self.bounds.items()},
            "rmse_start": self.rmse_start,
            "rmse": self.rmse,
            "rmse_per_recording_start": self.rmse_per_recording_start,
            "rmse_per_recording": self.rmse_per_recording,
            "rmse_per_column_start": self.rmse_per_column_start,
            "rmse_per_column": self.rmse_per_column,
            "columns": self.columns,
            "n_evaluations": self.n_evaluations,
            "starts": self.starts,
            "success": self.success,
            "kept_start": self.kept_start,
            "failed": self.failures,
            "failed_start": self.failures_start,
            "message": self.message,
            "seconds": self.seconds,
        }


def _log_names(model_name: str, free: Sequence[str], bounds) -> set[str]:
    meta = field_meta(model_name)
    return {n for n in free if log_scaled(meta.get(n, {}).get("unit", ""), *bounds[n])}


def fit_parameters(
    model_name: str,
    recordings: Sequence,
    start_params=None,
    free: Sequence[str] = ("phi_c",),
    bounds: Mapping[str, tuple[float, float]] | None = None,
    columns=None,
    multistart: int = 1,
    seed: int = 0,
    weights: Sequence[float] | None = None,
    max_rows: int | None = 80,
    ties: Mapping[str, str] | None = None,
    max_nfev: int | None = None,
    diff_step: float = 2e-3,
    ftol: float = 1e-6,
    xtol: float = 1e-6,
    spread: float = 0.25,
    final_full: bool = True,
    callback: Callable[[dict], None] | None = None,
) -> FitResult:
    """Fit the ``free`` parameters of ``model_name`` to ``recordings`` by bounded least squares.

    Args:
        model_name: a registered constitutive model (``"hypoplastic"``).
        recordings: :class:`biomassfe.recordings.Recording` objects (any element test the lab
            replays).
        start_params: a parameter-set name (``"kfs-published"``), a mapping of field values, a
            ``Parameters`` instance or None for the defaults. Fixed parameters keep these values.
        free: names of the fitted fields.
        bounds: name -> (low, high) in parameter units; missing names get
            :func:`default_bounds`.
        columns: compared columns, as in :func:`rmse` (None: :func:`default_columns`).
        multistart: number of least-squares runs; the first starts from ``start_params``, the
            others from points drawn (seeded) around it, ``spread`` of the bound width away in
            the transformed variables. The best final cost wins.
        seed: seed of the multi-start generator.
        weights: one weight per recording (residuals multiplied by it; default 1).
        max_rows: subsample each recording to at most this many rows while fitting (None:
            all). The reported RMSE is recomputed on the full recordings if ``final_full``.
        ties: dependent -> leader: the dependent field keeps its start ratio to the leader
            (e.g. ``{"e_i0": "e_c0"}`` scales ``e_i0`` with a fitted ``e_c0``).
        max_nfev: budget of residual evaluations per least-squares run (scipy's meaning; a
            Jacobian costs one evaluation per free parameter on top). Default 30 per parameter.
        diff_step: relative finite-difference step (above the integrator's noise, ``rtol``).
        ftol, xtol: least-squares stopping tolerances.
        spread: multi-start spread (fraction of the transformed bound width).
        final_full: recompute RMSE and residuals on the full recordings at the end.
        callback: called with each history entry (for progress printing).

    Returns:
        :class:`FitResult`. Never raises for failed simulations: the optimiser gets
        :data:`PENALTY` for them, the result no RMSE of them (``failures`` says why).
    """
    t_start = time.perf_counter()
    free = list(free)
    if not free:
        raise ValueError("free: name at least one parameter to fit")
    if len(set(free)) != len(free):
        raise ValueError(f"free: parameters repeated in {free}")
    # seating rows (below the load a replay can follow) are not fitted
    recordings = [_lab().without_seating(r) for r in recordings]
    if not recordings:
        raise ValueError("no recordings to fit")
    start = resolve_start(model_name, start_params)
    ties = dict(ties or {})
    for dep, lead in ties.items():
        if dep in free:
            raise ValueError(f"ties: {dep!r} is tied to {lead!r} and cannot also be free")
        if not hasattr(start, lead) or not hasattr(start, dep):
            raise ValueError(f"ties: unknown parameter in {dep!r} -> {lead!r}")
    tie_ratio = {dep: getattr(start, dep) / getattr(start, lead) for dep, lead in ties.items()}
    bnd = default_bounds(model_name, start, free)
    for k, v in (bounds or {}).items():
        if k not in bnd:
            raise ValueError(f"bounds given for {k!r}, which is not free ({free})")
        lo, hi = float(v[0]), float(v[1])
        if not lo < hi:
            raise ValueError(f"bounds for {k!r}: low {lo} must be below high {hi}")
        bnd[k] = (lo, hi)
    start_values = {n: float(getattr(start, n)) for n in free}
    for n, (lo, hi) in bnd.items():
        if not lo <= start_values[n] <= hi:
            raise ValueError(f"start value {n} = {start_values[n]} outside bounds ({lo}, {hi})")
    tr = StartScaled(free, start_values, bnd, _log_names(model_name, free, bnd))

    cols = _columns_for(recordings, columns)
    w = np.ones(len(recordings)) if weights is None else np.asarray(weights, dtype=float)
    if w.shape != (len(recordings),) or np.any(w < 0):
        raise ValueError("weights: one non-negative number per recording")
    fit_recs = [fitting_rows(r, max_rows) for r in recordings]
    # ranges of the full data, so that subsampling does not change the normalisation
    ranges = [column_ranges(r, c) for r, c in zip(recordings, cols, strict=True)]
    nrows = [r.n for r in fit_recs]
    scales = recording_scales(nrows, [len(c) for c in cols], w)
    history: list[dict] = []
    counter = {"n": 0}
    model_cls = constitutive.model_class(model_name)

    def build(values: dict):
        kw = dict(values)
        for dep, lead in ties.items():
            kw[dep] = tie_ratio[dep] * kw.get(lead, getattr(start, lead))
        return model_cls(dataclasses.replace(start, **kw))

    def residual_blocks(values, recs):
        """Per recording: normalised residual (sim - rec)/range stacked by column, None where
        the replay failed; and per recording why it failed (None where it ran)."""
        try:
            model = build(values)
        except Exception as exc:  # noqa: BLE001 - invalid combination (ordering of e's, h_i <= 0)
            return [None] * len(recs), [f"invalid parameter combination: {exc}"] * len(recs)
        return _blocks_on(model, recs, cols, ranges)

    def blocks_rmse(blocks, recs):
        per = [None if b is None else block_rmse(b.reshape(len(c), rec.n))
               for b, rec, c in zip(blocks, recs, cols, strict=True)]
        return per, _mean_or_none(per)

    failed_at: dict[bytes, str] = {}  # optimiser points whose replays failed, and why

    def fun(u):
        values = dict(zip(free, map(float, tr.to_v(u)), strict=True))
        blocks, why = residual_blocks(values, fit_recs)
        counter["n"] += 1
        _, total = blocks_rmse(blocks, fit_recs)
        entry = {"eval": counter["n"], "values": values, "rmse": total}
        failed = _failure_text(why)
        if failed is not None:
            entry["failed"] = failed
            failed_at[np.asarray(u, dtype=float).tobytes()] = failed
        history.append(entry)
        if callback is not None:
            callback(entry)
        # the optimiser's view: a failed replay is PENALTY everywhere, residuals clipped
        return np.concatenate([
            (np.full(rec.n * len(c), PENALTY) if b is None else np.clip(b, -1e3, 1e3)) * sc
            for b, rec, c, sc in zip(blocks, fit_recs, cols, scales, strict=True)])

    u0 = tr.to_u([start_values[n] for n in free])
    f_start = fun(u0)
    cost_start = 0.5 * float(f_start @ f_start)
    starts_u = [u0] + scattered_starts(u0, tr.lo, tr.hi, max(0, multistart - 1), spread,
                                       np.random.default_rng(seed))
    if max_nfev is None:
        max_nfev = 30 * len(free)
    best = None
    best_failed = None
    starts_info = []
    for su in starts_u:
        su = np.clip(su, tr.lo + 1e-12 * np.abs(tr.lo), tr.hi - 1e-12 * np.abs(tr.hi))
        res = optimize.least_squares(fun, su, bounds=(tr.lo, tr.hi), method="trf",
                                     diff_step=diff_step, x_scale=1.0, ftol=ftol, xtol=xtol,
                                     gtol=1e-8, max_nfev=max_nfev)
        v = dict(zip(free, map(float, tr.to_v(res.x)), strict=True))
        end_failed = failed_at.get(np.asarray(res.x, dtype=float).tobytes())
        info = {"start": dict(zip(free, map(float, tr.to_v(su)), strict=True)),
                "fitted": v, "cost": None if end_failed else float(res.cost),
                "nfev": int(res.nfev), "message": str(res.message)}
        if end_failed:
            info["failed"] = end_failed
        starts_info.append(info)
        # an end where a replay failed is never preferred to one where all ran
        if best is None or (best_failed is not None and end_failed is None) or (
                (best_failed is None) == (end_failed is None) and res.cost < best.cost):
            best, best_failed = res, end_failed
    assert best is not None
    values = dict(zip(free, map(float, tr.to_v(best.x)), strict=True))
    message = str(best.message)
    success = bool(best.success)
    kept_start = bool(best.cost > cost_start or best_failed is not None)
    if best_failed is not None:
        message = (f"the optimiser ended where a replay failed ({best_failed}); the start "
                   "parameters are returned")
    elif kept_start:
        # never worse than the start: the optimiser's end is discarded
        message = (f"the optimiser ended worse than its start (cost {best.cost:.6g} > "
                   f"{cost_start:.6g}: {best.message}); the start parameters are returned")

    eval_recs = recordings if final_full else fit_recs
    blocks_start, why_start = residual_blocks(start_values, eval_recs)
    if kept_start:
        blocks_end, why_end = blocks_start, why_start
    else:
        blocks_end, why_end = residual_blocks(values, eval_recs)
        failed = _failure_text(why_end)
        if failed is not None:
            # no RMSE of parameters that cannot replay the recordings: keep the start
            kept_start = True
            message = (f"the fitted parameters cannot replay every recording ({failed}); the "
                       "start parameters are returned")
            blocks_end, why_end = blocks_start, why_start
    if kept_start:
        values = dict(start_values)
        success = False
    fitted = build(values).params

    # standard errors from the Jacobian at the optimum (transformed variables, then mapped)
    J = np.asarray(best.jac, dtype=float)
    p = J.shape[1]
    try:
        cov_u = covariance(J, float(np.sum(best.fun ** 2)))
        # the covariance in parameter units gives both the errors and the correlations
        dv = tr.dv_du(best.x)
        cov_v = cov_u * np.outer(dv, dv)
        sd = np.sqrt(np.maximum(np.diag(cov_v), 0.0))
        with np.errstate(invalid="ignore", divide="ignore"):
            corr = cov_v / np.outer(sd, sd)
    except np.linalg.LinAlgError:
        sd = np.full(p, math.inf)
        corr = np.full((p, p), np.nan)
    if kept_start or _near(failed_at, best.x, diff_step):
        # the Jacobian is of the optimiser's end, not of the start, or has a difference step
        # across a failed replay
        sd = np.full(p, math.inf)
        corr = np.full((p, p), np.nan)
    stderr = dict(zip(free, map(float, sd), strict=True))

    per_end, tot_end = blocks_rmse(blocks_end, eval_recs)
    per_start, tot_start = blocks_rmse(blocks_start, eval_recs)

    def by_column(blocks):
        return [None if b is None else column_rms(b.reshape(len(c), r.n)).tolist()
                for b, r, c in zip(blocks, eval_recs, cols, strict=True)]

    return FitResult(
        model=model_name, params=fitted, start_params=start, free=free, values=values,
        start_values=start_values, stderr=stderr, correlation=corr, rmse=tot_end,
        rmse_start=tot_start, rmse_per_recording=per_end, rmse_per_recording_start=per_start,
        rmse_per_column=by_column(blocks_end), rmse_per_column_start=by_column(blocks_start),
        residuals=list(blocks_end), columns=cols, n_evaluations=counter["n"],
        history=history, starts=starts_info, bounds=bnd, success=success,
        message=message, seconds=time.perf_counter() - t_start, kept_start=kept_start,
        failures=list(why_end), failures_start=list(why_start))


def _near(failed_at: Mapping[bytes, str], x: np.ndarray, diff_step: float) -> bool:
    """Whether a failed point lies one finite-difference step from ``x`` along one axis."""
    x = np.asarray(x, dtype=float)
    reach = 4.0 * diff_step * np.maximum(1.0, np.abs(x))
    for key in failed_at:
        d = np.abs(np.frombuffer(key, dtype=float) - x)
        if d.shape == x.shape and np.count_nonzero(d) == 1 and np.all(d <= reach):
            return True
    return False


def _blocks_on(model, recs, cols, ranges) -> tuple[list, list]:
    """Per recording the normalised residuals of ``model`` (None where the replay failed), and
    why each failed (None where it ran)."""
    sims = simulate(model, recs)
    blocks, why = [], []
    for i, (rec, sim, c, rg) in enumerate(zip(recs, sims, cols, ranges, strict=True)):
        why.append(failure_reason(sim, rec, c, i))
        if why[-1] is not None:
            blocks.append(None)
            continue
        blocks.append(residual_block(sim, rec, c, rg).ravel())
    return blocks, why


# -- step 4 of the thesis workflow: beta from oedometric density evolution -------------------
@dataclasses.dataclass(frozen=True, kw_only=True)
class ScalarFit:
    """A one-parameter fit: the value, its RMSE, and the scanned curve (value, RMSE).

    Values where a simulation failed are no candidates: their RMSE in ``scan`` is NaN. When
    every one failed, ``value`` is the start's, ``rmse`` None and ``failed`` says why.
    """

    name: str
    value: float
    rmse: float | None
    scan: np.ndarray
    n_evaluations: int
    failed: str | None = None

    def as_dict(self) -> dict:
        return {"name": self.name, "value": self.value, "rmse": self.rmse,
                "n_evaluations": self.n_evaluations, "failed": self.failed}


def scalar_search(score: Callable[[float], tuple[float | None, str | None]], name: str,
                  start_value: float, bounds: tuple[float, float], n_scan: int, xatol: float,
                  count: dict) -> ScalarFit:
    """Coarse scan of ``bounds``, then bounded Brent refinement around the best scanned value.

    ``score(v)`` is the misfit at ``v``, or ``(None, why)`` where a simulation failed; the
    optimiser sees :data:`PENALTY` there, the result only values that were scored.
    """
    lo, hi = map(float, bounds)
    if not lo < hi:
        raise ValueError(f"bounds ({lo}, {hi}) must increase")
    seen: dict[float, tuple[float | None, str | None]] = {}

    def f(v):
        seen[float(v)] = score(float(v))
        val = seen[float(v)][0]
        return PENALTY if val is None else val

    grid = np.linspace(lo, hi, max(n_scan, 3))
    for v in grid:
        f(v)
    vals = np.array([np.nan if seen[float(v)][0] is None else seen[float(v)][0] for v in grid])
    scan = np.column_stack([grid, vals])
    if np.all(np.isnan(vals)):
        why = next(w for _, w in seen.values() if w is not None)
        return ScalarFit(name=name, value=float(start_value), rmse=None, scan=scan,
                         n_evaluations=count["n"],
                         failed=f"no {name} in [{lo:g}, {hi:g}] simulates: {why}")
    k = int(np.nanargmin(vals))
    a, b = grid[max(k - 1, 0)], grid[min(k + 1, len(grid) - 1)]
    res = optimize.minimize_scalar(f, bounds=(a, b), method="bounded", options={"xatol": xatol})
    refined = seen.get(float(res.x), (None, None))[0]
    value, best = ((float(res.x), refined) if refined is not None and refined <= vals[k]
                   else (grid[k], vals[k]))
    return ScalarFit(name=name, value=float(value), rmse=float(best), scan=scan,
                     n_evaluations=count["n"])


def fit_scalar(model_name: str, recordings: Sequence, start_params, name: str,
               bounds: tuple[float, float], columns=None, max_rows: int | None = 60,
               n_scan: int = 7, xatol: float = 1e-3) -> ScalarFit:
    """Bounded one-parameter least squares by simulation: coarse scan, then Brent refinement.

    The thesis calibrated ``beta`` and ``alpha`` "by trial and error ... using the least-squares
    method" over a suite of values (sec. 2.3.3); the scan reproduces that, and
    :func:`scipy.optimize.minimize_scalar` (bounded) refines around the best scanned value.
    """
    start = resolve_start(model_name, start_params)
    cls = constitutive.model_class(model_name)
    recs = [fitting_rows(_lab().without_seating(r), max_rows) for r in recordings]
    cols = _columns_for(recs, columns)
    count = {"n": 0}

    def score(v):
        count["n"] += 1
        try:
            model = cls(dataclasses.replace(start, **{name: float(v)}))
        except Exception as exc:  # noqa: BLE001
            return None, f"{name} = {v:g}: invalid parameter combination: {exc}"
        sims = simulate(model, recs)
        why = [failure_reason(s, r, c, i)
               for i, (s, r, c) in enumerate(zip(sims, recs, cols, strict=True))]
        if any(w is not None for w in why):
            return None, f"{name} = {v:g}: {_failure_text(why)}"
        return float(np.mean([np.mean(compare(s, r, c))
                              for s, r, c in zip(sims, recs, cols, strict=True)])), None

    return scalar_search(score, name, float(getattr(start, name)), bounds, n_scan, xatol,
                         count)


def fit_beta_oedometer(recordings: Sequence, start_params, model_name: str = "hypoplastic",
                       bounds: tuple[float, float] = (0.1, 4.0), column: str | None = None,
                       max_rows: int | None = 60) -> ScalarFit:
    """``beta`` from the density evolution of oedometer tests (thesis sec. 2.3.3, Fig. 2.4).

    The oedometer recordings are replayed with the other parameters fixed at ``start_params``
    (``h_s, n, e_d0, e_c0, e_i0`` from the direct steps; ``phi_c``, ``alpha`` barely matter,
    as the thesis notes) and ``beta`` minimises the RMSE of the void ratio (equivalently the
    bulk density ``rho_p/(1 + e)``) over the loading history; for strain-controlled recordings
    the axial stress is compared instead.
    """
    for r in recordings:
        if r.test != "oedometer":
            raise ValueError(f"fit_beta_oedometer needs oedometer recordings, got {r.test!r}")
    if column is None:
        cols = None
    else:
        cols = [column]
    return fit_scalar(model_name, recordings, start_params, "beta", bounds, columns=cols,
                      max_rows=max_rows)
