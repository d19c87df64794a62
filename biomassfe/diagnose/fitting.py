"""Fitting any model factory (a base model, optionally extended by a mechanism) to recordings.

:func:`biomassfe.calibration.fit.fit_parameters` fits the fields of one *registered* model; the
diagnosis must also fit a base model wrapped by a mechanism of ``constitutive.extensions``
(base fields and mechanism fields together, or the mechanism fields alone with the base fixed),
on all rows or on a held-out subset of rows. This module does that generic fit on the fitting
core both share (:mod:`biomassfe.calibration.core`: start parameters, bounds, the unit-box
:class:`~biomassfe.calibration.core.Param`, residual blocks, finite differences, standard
errors) and the calibration's choice of compared columns
(:func:`~biomassfe.calibration.fit.default_columns`), so its RMSE (each compared column's rms
residual divided by its recorded range, averaged over columns, then over recordings) is the one
``biomassfe calibrate`` reports.

Failed replays. The optimiser sees :data:`~biomassfe.calibration.core.PENALTY` for a replay that
failed (so it backs off); nothing else does. :attr:`Evaluator.failures` says why each replay of
the last evaluation failed, a :class:`FitOutcome` whose best point has a failed replay says so in
``failed`` (and has no RMSE), and a fit prefers any point whose replays all ran.

Cost. One replay of an element test costs tens of milliseconds (the lab's Python driver, not the
model), so the diagnosis is planned in *evaluations* (one replay of every recording):

* rows are subsampled to ``max_rows`` per recording, keeping the corners of the loading path
  (reversals, the start and end of holds) so that the replayed path is the recorded one;
* least squares (:func:`scipy.optimize.least_squares`, trust-region reflective, bounded) gets a
  Jacobian by finite differences only at the start and every :data:`FD_REFRESH`-th iteration;
  in between it is Broyden-updated from the steps taken (one evaluation per iteration instead of
  ``1 + p``);
* a hard evaluation budget ends a run with the best point seen.

Variables. Every free parameter is mapped to ``u`` in [0, 1] over its bounds
(:class:`~biomassfe.calibration.core.Param`), logarithmically for scale parameters
(:func:`~biomassfe.calibration.core.log_scaled`), so a finite-difference step of
:data:`FD_STEP` is a comparable change for every parameter.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from scipy import optimize

import constitutive
from biomassfe.calibration.core import (
    PENALTY,
    Param,
    block_rmse,
    column_ranges,
    default_bounds,
    field_meta,
    forward_differences,
    log_scaled,
    recording_scales,
    residual_block,
    scattered_starts,
    standard_errors,
)
from biomassfe.calibration.fit import default_columns, subsample
from biomassfe.recordings import QUANTITY_COLUMNS

from . import stats
from .replayer import ReplayerSet, as_replayer_set

#: finite-difference step in the unit variables u (fraction of the bound width)
FD_STEP = 4e-3
#: recompute the finite-difference Jacobian every this many iterations (Broyden in between)
FD_REFRESH = 4
#: fields of a base model never fitted (integration and bookkeeping settings)
NOT_FITTED = {"particle_density", "p_floor", "integrator", "rtol", "max_substeps"}

# the columns a recording's loading program reads, per (test, driven or 'recorded' quantity)
_PATH_COLUMNS = QUANTITY_COLUMNS


class ReplayFailure(RuntimeError):
    """A model the diagnosis must build on cannot replay a recording: no verdict is built."""


# -- parameters ------------------------------------------------------------------------------
#: default free parameters and ties of the base models the diagnosis knows; other models free
#: every bounded field outside NOT_FITTED
BASE_FREE = {
    "hypoplastic": (("phi_c", "h_s", "n", "e_c0", "alpha", "beta"),
                    {"e_d0": "e_c0", "e_i0": "e_c0"}),
}


def base_params(model_name: str, start, free: Sequence[str] | None = None) -> list[Param]:
    """Free base parameters with the calibration's bounds (:func:`default_bounds`)."""
    if free is None:
        free = default_free(model_name)
    bnd = default_bounds(model_name, start, list(free))
    meta = field_meta(model_name)
    out = []
    for name in free:
        lo, hi = bnd[name]
        unit = meta.get(name, {}).get("unit", "")
        out.append(Param(name=name, owner="base", lo=lo, hi=hi, log=log_scaled(unit, lo, hi),
                         unit=unit, doc=meta.get(name, {}).get("doc", "")))
    return out


def default_free(model_name: str) -> list[str]:
    if model_name in BASE_FREE:
        return list(BASE_FREE[model_name][0])
    cls = constitutive.model_class(model_name).Parameters
    return [n for n in constitutive.parameter_bounds(cls) if n not in NOT_FITTED]


def default_ties(model_name: str) -> dict[str, str]:
    return dict(BASE_FREE.get(model_name, ((), {}))[1])


class ModelFactory:
    """Builds a model from a dict of free values: base fields (ties applied), then the mechanism.

    ``mechanism`` is a name of ``constitutive.extensions.MECHANISMS`` or None; mechanism fields
    not in ``values`` keep ``mechanism_fixed`` (default: the extension's defaults, i.e. off).
    """

    def __init__(self, base_name: str, start, *, ties: Mapping[str, str] | None = None,
                 mechanism: str | None = None, mechanism_names: Sequence[str] = (),
                 mechanism_fixed: Mapping[str, float] | None = None):
        self.base_name = base_name
        self.start = start
        self.cls = constitutive.model_class(base_name)
        self.ties = dict(default_ties(base_name) if ties is None else ties)
        self.tie_ratio = {dep: getattr(start, dep) / getattr(start, lead)
                          for dep, lead in self.ties.items()}
        self.mechanism = mechanism
        self.mechanism_names = set(mechanism_names)
        self.mechanism_fixed = dict(mechanism_fixed or {})

    def split(self, values: Mapping[str, float]) -> tuple[dict, dict]:
        base = {k: float(v) for k, v in values.items() if k not in self.mechanism_names}
        mech = dict(self.mechanism_fixed)
        mech.update({k: float(v) for k, v in values.items() if k in self.mechanism_names})
        return base, mech

    def base_parameters(self, values: Mapping[str, float]):
        base, _ = self.split(values)
        kw = dict(base)
        for dep, lead in self.ties.items():
            if dep not in kw:
                kw[dep] = self.tie_ratio[dep] * kw.get(lead, getattr(self.start, lead))
        return dataclasses.replace(self.start, **kw)

    def __call__(self, values: Mapping[str, float]):
        model = self.cls(self.base_parameters(values))
        if self.mechanism is None:
            return model
        from constitutive.extensions import extend

        _, mech = self.split(values)
        return extend(model, self.mechanism, **mech)


# -- rows and residuals ----------------------------------------------------------------------
def path_columns(rec) -> list[str]:
    """The recorded columns the loading program of ``rec`` follows (in any of its stages)."""
    try:
        controls = [st.control for st in rec.control_stages()]
    except Exception:  # noqa: BLE001 - a recording the element lab does not know
        return []
    cols = []
    for ctl in controls:
        cols += _PATH_COLUMNS.get((rec.test, ctl.driven), ())
        for q, mode in ctl.constraints.items():
            if mode == "recorded":
                cols += _PATH_COLUMNS.get((rec.test, q), ())
    return [c for c in dict.fromkeys(cols) if c in rec.columns]


def corner_rows(rec, limit: int = 40) -> np.ndarray:
    """Rows where the loading path bends: reversals, the start and end of holds.

    The slope of each path column against time (row number without ``time_s``) is compared
    between the two intervals meeting at a row; a change of more than a fifth of the largest
    slope marks a corner. At most ``limit`` corners, the sharpest first.
    """
    n = rec.n
    if n < 3:
        return np.arange(n)
    t = np.asarray(rec.columns.get("time_s", np.arange(n, dtype=float)), dtype=float)
    dt = np.maximum(np.diff(t), 1e-300)
    score = np.zeros(n)
    for c in path_columns(rec):
        v = np.asarray(rec.columns[c], dtype=float)
        s = np.diff(v) / dt
        big = float(np.max(np.abs(s))) or 1.0
        jump = np.abs(np.diff(s)) / big
        score[1:-1] = np.maximum(score[1:-1], jump)
    cand = np.flatnonzero(score > 0.2)
    if cand.size > limit:
        cand = cand[np.argsort(-score[cand])[:limit]]
    return np.sort(cand)


def fit_rows(rec, max_rows: int | None) -> np.ndarray:
    """Row indices used while fitting: evenly spread (as :func:`subsample`), plus the corners
    of the loading path and the rows either side of them.

    Where the replay follows denoised driving paths, the corners are those of the denoised
    paths (:func:`biomassfe.lab.replay.denoised_copy`). Read off the noisy channels, every
    noise spike would look like a corner: the sharpest 40 of them would make two thirds of the
    fitting rows of a noisy 2,000-row recording its noisiest rows, and a fit that scores well on
    them can make the whole recording worse.
    """
    n = rec.n
    if max_rows is None or n <= max_rows:
        return np.arange(n)
    base = np.unique(np.round(np.linspace(0, n - 1, max_rows)).astype(int))
    extra = _denoised_corner_rows(rec)
    if extra is None:
        c = corner_rows(rec)
        extra = np.concatenate([c - 1, c, c + 1]) if c.size else np.array([], dtype=int)
    idx = np.unique(np.concatenate([base, extra[(extra >= 0) & (extra < n)]]))
    return idx


def _denoised_corner_rows(rec) -> np.ndarray | None:
    """The rows either side of the corners of ``rec``'s denoised driving paths, or None where
    its replay is not driven along denoised paths written into its columns."""
    if rec.test not in ("oedometer", "triaxial", "isotropic", "simple_shear"):
        return None
    from biomassfe.lab.replay import denoised_copy

    try:
        den = denoised_copy(rec)
    except Exception:  # noqa: BLE001 - the replay itself will say what is wrong
        return None
    if den is None or den[0].n != rec.n:  # (seating rows: not the rows of rec)
        return None
    return np.asarray(den[1], dtype=int)


def take_rows(rec, idx: np.ndarray):
    """A copy of ``rec`` with rows ``idx`` (``subsample`` when they are its even spread)."""
    if len(idx) == rec.n:
        return rec
    even = np.unique(np.round(np.linspace(0, rec.n - 1, len(idx))).astype(int))
    if len(even) == len(idx) and np.array_equal(even, idx):
        return subsample(rec, len(idx))
    return rec.copy(columns={k: np.asarray(v)[idx] for k, v in rec.columns.items()},
                    path=rec.path)


def _denoised_drive(rec) -> bool:
    """Whether an element replay of ``rec`` follows a denoised driving path."""
    if rec.test not in ("oedometer", "triaxial", "isotropic", "simple_shear"):
        return False
    from biomassfe.lab.replay import replay_program

    try:
        return bool(replay_program(rec)[0].denoised)
    except Exception:  # noqa: BLE001 - the replay itself will say what is wrong
        return False


class Evaluator:
    """Replays recordings with a model and returns normalised residual blocks.

    ``full``: the recordings; ``fit``: their fitting rows (:func:`fit_rows`). A recording
    whose replay follows a denoised driving path is replayed whole while fitting (a fast
    replay) and compared at its fitting rows: its fitting rows alone would drive the model
    along the noisy values (and too few rows to denoise them). Residuals are
    ``(sim - rec) / range`` with the range of the full recorded column; a failed replay (or one
    with non-finite values) gives :data:`PENALTY` everywhere, for the optimiser only:
    :attr:`failures` says which replays of the last call failed and why, and no misfit built on
    them is reported. ``n_evaluations`` counts replays of the whole set.
    """

    def __init__(self, recordings: Sequence, replayer=None, columns=None,
                 max_rows: int | None = 80, whole_rows: int | None = None):
        self.full = list(recordings)
        if not self.full:
            raise ValueError("no recordings")
        self.replayer: ReplayerSet = as_replayer_set(replayer)
        self.replayer.check(self.full)
        if columns is None:
            self.columns = [default_columns(r) for r in self.full]
        elif len(columns) and isinstance(columns[0], str):
            self.columns = [[c for c in columns if c in r.columns] for r in self.full]
        else:
            self.columns = [list(c) if c is not None else default_columns(r)
                            for c, r in zip(columns, self.full, strict=True)]
        for r, c in zip(self.full, self.columns, strict=True):
            if not c:
                raise ValueError(f"{r.path or r.test}: no column to compare")
        self.ranges = [column_ranges(r, c) for r, c in zip(self.full, self.columns, strict=True)]
        drive = [_denoised_drive(r) for r in self.full]
        # a recording replayed whole is compared at more rows for nothing: the replay is the
        # cost, not the rows it is compared at
        self.rows = [fit_rows(r, max(max_rows, whole_rows)
                              if d and max_rows is not None and whole_rows is not None
                              else max_rows)
                     for r, d in zip(self.full, drive, strict=True)]
        self.fit = [take_rows(r, i) for r, i in zip(self.full, self.rows, strict=True)]
        #: recordings replayed whole while fitting (their fitting rows taken from the replay):
        #: those driven along denoised paths, which a subsample of the noisy rows would lose
        self.whole = [d and len(i) < r.n
                      for r, d, i in zip(self.full, drive, self.rows, strict=True)]
        #: per recording of the last :meth:`simulate`, why its replay failed (None: it ran)
        self.failures: list[str | None] = []
        self.n_evaluations = 0
        self.n_full = 0
        self.seconds = 0.0
        #: per recording, the noise standard deviation of each compared column (normalised),
        #: once the diagnosis has estimated it
        self.noise: list[list[float]] | None = None

    def recordings(self, which: str) -> list:
        return self.fit if which == "fit" else self.full

    def simulate(self, model, which: str = "fit") -> list:
        """Replays (or the exception of a failed one) of the ``which`` recordings."""
        t0 = time.perf_counter()
        out = []
        for i, rec in enumerate(self.recordings(which)):
            try:
                if which == "fit" and self.whole[i]:
                    sim = self.replayer.replay(model, self.full[i], fast=True)
                    out.append(take_rows(sim, self.rows[i]))
                else:
                    out.append(self.replayer.replay(model, rec, fast=which == "fit"))
            except Exception as exc:  # noqa: BLE001 - any model or lab failure is a misfit
                out.append(exc)
        self.failures = [str(x) or type(x).__name__ if isinstance(x, Exception) else None
                         for x in out]
        self.seconds += time.perf_counter() - t0
        if which == "fit":
            self.n_evaluations += 1
        else:
            self.n_full += 1
        return out

    def blocks_of(self, sims: Sequence, which: str = "fit") -> list[np.ndarray]:
        """Per recording a ``(columns, rows)`` array of normalised residuals."""
        out = []
        for i, (rec, sim, cols, rg) in enumerate(zip(self.recordings(which), sims, self.columns,
                                                     self.ranges, strict=True)):
            if isinstance(sim, Exception):
                out.append(np.full((len(cols), rec.n), PENALTY))
                continue
            b = residual_block(sim, rec, cols, rg)
            bad = [c for c, row in zip(cols, b, strict=True) if not np.all(np.isfinite(row))]
            if bad:
                self.failures[i] = (f"{rec.path or rec.test}: the replay gave non-finite values "
                                    f"of {', '.join(bad)}")
                out.append(np.full((len(cols), rec.n), PENALTY))
                continue
            out.append(np.clip(b, -1e3, 1e3))
        return out

    def failure(self) -> str | None:
        """Why replays of the last evaluation failed (one text for all of them), or None."""
        bad = [f for f in self.failures if f is not None]
        return "; ".join(dict.fromkeys(bad)) if bad else None

    def blocks(self, model, which: str = "fit") -> list[np.ndarray]:
        if model is None:
            self.failures = ["invalid parameter combination"] * len(self.recordings(which))
            return [np.full((len(c), r.n), PENALTY)
                    for r, c in zip(self.recordings(which), self.columns, strict=True)]
        return self.blocks_of(self.simulate(model, which), which)


def scaled_vector(blocks: Sequence[np.ndarray]) -> np.ndarray:
    """The fit's residual vector: fit-row blocks scaled by ``1/sqrt(rows x columns x R)``."""
    R = len(blocks)
    return np.concatenate([(b / math.sqrt(b.shape[1] * b.shape[0] * R)).ravel()
                           for b in blocks])


def unscale_vector(ev: Evaluator, vec: np.ndarray) -> list[np.ndarray]:
    """Inverse of :func:`scaled_vector` (fit-row blocks)."""
    R = len(ev.fit)
    out, k = [], 0
    for rec, cols in zip(ev.fit, ev.columns, strict=True):
        m = len(cols) * rec.n
        out.append(vec[k:k + m].reshape(len(cols), rec.n) * math.sqrt(m * R))
        k += m
    return out


def jacobian(factory, ev: Evaluator, params: Sequence[Param], values: Mapping[str, float],
             fixed: Mapping[str, float] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Finite-difference Jacobian ``d scaled_vector / d u`` at ``values`` (1 + p evaluations);
    returns ``(J, f0)``. A column whose step fails to replay is zero (no difference is taken
    across a failed replay); a failed replay at ``values`` raises :class:`ReplayFailure`."""
    fixed = dict(fixed or {})
    u = np.array([p.to_u(values[p.name]) for p in params])

    def vec(uu):
        v = dict(fixed)
        v.update({p.name: p.to_v(x) for p, x in zip(params, uu, strict=True)})
        try:
            model = factory(v)
        except Exception:  # noqa: BLE001
            model = None
        return scaled_vector(ev.blocks(model, "fit"))

    def stepped(uu):
        fj = vec(uu)
        return None if ev.failure() is not None else fj

    f0 = vec(u)
    if ev.failure() is not None:
        raise ReplayFailure(f"the model cannot replay the fitting rows: {ev.failure()}")
    return forward_differences(stepped, u, f0, FD_STEP), f0


def stderr_at(factory, ev: Evaluator, params: Sequence[Param], values: Mapping[str, float]
              ) -> tuple[dict[str, float], str | None]:
    """Standard errors of ``params`` at ``values`` (a fit's point), and why they are NaN.

    From a finite-difference Jacobian of the unscaled fit-row residuals (1 + p evaluations),
    the Gauss-Newton covariance with the pseudo-inverse, inflated by ``n / n_eff`` for the
    autocorrelation of the residuals (:func:`biomassfe.diagnose.stats.n_effective` of each
    column); see :func:`biomassfe.calibration.core.standard_errors`. Where a replay of the
    Jacobian failed every error is NaN and the text says why (else it is None).
    """
    params = list(params)
    u = np.array([p.to_u(values[p.name]) for p in params])
    failed = {}

    def blocks(uu):
        v = {p.name: p.to_v(x) for p, x in zip(params, uu, strict=True)}
        try:
            model = factory(v)
        except Exception:  # noqa: BLE001 - an invalid combination: reported as a failed replay
            model = None
        out = ev.blocks(model, "fit")
        if ev.failure() is not None:
            failed.setdefault("why", ev.failure())
        return out

    blocks0 = blocks(u)  # also the residuals whose autocorrelation gives n_eff
    f0 = np.concatenate([b.ravel() for b in blocks0])
    J = forward_differences(lambda uu: np.concatenate([b.ravel() for b in blocks(uu)]), u, f0,
                            FD_STEP)
    if failed:
        return {q.name: math.nan for q in params}, f"replay failed: {failed['why']}"
    n_eff = sum(stats.n_effective(row) for b in blocks0 for row in b)
    sd = standard_errors(J, float(f0 @ f0), [q.dv_du(x) for q, x in zip(params, u, strict=True)],
                         inflation=J.shape[0] / max(n_eff, 1.0), pseudo_inverse=True)
    return {q.name: float(s) for q, s in zip(params, sd, strict=True)}, None


def rmse_of(blocks: Sequence[np.ndarray], masks: Sequence[np.ndarray] | None = None) -> float:
    """Mean over recordings of the mean over columns of ``rms(residual)`` (normalised RMSE)."""
    per = rmse_per(blocks, masks)
    return float(np.mean(per)) if per else math.nan


def rmse_per(blocks: Sequence[np.ndarray], masks: Sequence[np.ndarray] | None = None
             ) -> list[float]:
    out = []
    for i, b in enumerate(blocks):
        m = None if masks is None else masks[i]
        bb = b if m is None else b[:, m]
        if bb.shape[1] == 0:
            continue
        out.append(block_rmse(bb))
    return out


# -- least squares ---------------------------------------------------------------------------
class _Budget(Exception):
    pass


def _limited(f, count, local):
    """``f`` that stops a least-squares run once ``count['n']`` reaches ``local['limit']``."""

    def g(u):
        if count["n"] >= local["limit"]:
            raise _Budget
        return f(u)

    return g


@dataclass(frozen=True, kw_only=True)
class FitOutcome:
    """A fit: values of the free parameters, the fit-row residual blocks and the cost.

    ``failed``: why a replay at ``values`` failed, when no evaluated point replayed every
    recording; then ``rmse`` is NaN and ``blocks`` (the optimiser's) and ``cost`` are no misfit.
    """

    values: dict[str, float]
    params: list[Param]
    cost: float
    rmse: float
    blocks: list[np.ndarray]
    n_evaluations: int
    seconds: float = 0.0
    failed: str | None = None


def fit(factory: Callable[[Mapping[str, float]], object], ev: Evaluator, params: Sequence[Param],
        start: Mapping[str, float], *, fixed: Mapping[str, float] | None = None,
        masks: Sequence[np.ndarray] | None = None, multistart: int = 1, keep: int = 1,
        spread: float = 0.2, seed: int = 0, budget: int = 40, extra_starts=(),
        ftol: float = 1e-4, project: Callable[[np.ndarray], np.ndarray] | None = None
        ) -> FitOutcome:
    """Bounded least squares of the fit-row residuals over ``params``.

    Args:
        factory: values (free and ``fixed``) -> model.
        ev: the :class:`Evaluator`.
        params: the free parameters; ``start`` their start values.
        fixed: further values passed to the factory unchanged.
        masks: per recording a boolean mask of the fit rows to use (held-out fits).
        multistart: candidate starts: ``start``, ``extra_starts`` and seeded random points
            ``spread`` of the unit box around ``start``; each costs one evaluation, the ``keep``
            best are refined.
        budget: evaluations allowed in all (screening of starts included).
        project: optional linear map applied to the residual vector before it is minimised
            (the screening's projection that lets the base parameters compensate to first
            order); ``blocks`` of the outcome stay unprojected.

    The residual vector is scaled per recording by ``1/sqrt(rows x columns x recordings)``, so
    the cost is half the mean of squared per-column RMSEs (the calibration's weighting). The
    outcome is the cheapest point whose replays all ran (``failed`` says why, when none did).
    """
    t0 = time.perf_counter()
    params = list(params)
    fixed = dict(fixed or {})
    recs = ev.fit
    R = len(recs)
    ncols = [len(c) for c in ev.columns]
    if masks is None:
        masks = [np.ones(r.n, dtype=bool) for r in recs]
    rows = [int(m.sum()) for m in masks]
    used = [i for i in range(R) if rows[i] > 0]
    scales = recording_scales(rows, ncols)
    count = {"n": 0}
    best = {"cost": math.inf, "u": None, "blocks": None, "failed": "no point evaluated"}
    cache: dict[bytes, np.ndarray] = {}

    def values_of(u) -> dict:
        v = dict(fixed)
        v.update({p.name: p.to_v(x) for p, x in zip(params, u, strict=True)})
        return v

    def residual(u) -> np.ndarray:
        key = np.asarray(u, dtype=float).tobytes()
        if key in cache:
            return cache[key]
        if count["n"] >= budget:
            raise _Budget
        count["n"] += 1
        try:
            model = factory(values_of(u))
        except Exception:  # noqa: BLE001 - an invalid combination (e.g. e_d0 >= e_c0)
            model = None
        blocks = ev.blocks(model, "fit")
        failed = ev.failure()
        vec = np.concatenate([(blocks[i][:, masks[i]] * scales[i]).ravel() for i in used])
        if project is not None:
            vec = project(vec)
        cost = 0.5 * float(vec @ vec)
        # a point whose replays all ran beats any with a failed one
        if (failed is None, -cost) > (best["failed"] is None, -best["cost"]):
            best.update(cost=cost, u=np.array(u, dtype=float), blocks=blocks, failed=failed)
        cache[key] = vec
        if len(cache) > 64:
            cache.pop(next(iter(cache)))
        return vec

    p = len(params)
    jstate = {"J": None, "u": None, "f": None, "calls": 0}

    def jac(u):
        u = np.asarray(u, dtype=float)
        f = residual(u)
        st = jstate
        st["calls"] += 1
        if st["J"] is None or st["calls"] % FD_REFRESH == 1 or FD_REFRESH == 1:
            J = forward_differences(residual, u, f, FD_STEP)
        else:
            du = u - st["u"]
            nn = float(du @ du)
            J = st["J"]
            if nn > 0:
                J = J + np.outer(f - st["f"] - J @ du, du) / nn
        st.update(J=J, u=u.copy(), f=f.copy())
        return J

    u0 = np.array([p_.to_u(start[p_.name]) for p_ in params])
    starts = [u0]
    for s in extra_starts:
        starts.append(np.array([p_.to_u(s.get(p_.name, start[p_.name])) for p_ in params]))
    starts += scattered_starts(u0, 0.0, 1.0, max(0, multistart - len(starts)), spread,
                               np.random.default_rng(seed))
    if p == 0:
        residual(np.zeros(0))
    else:
        scored = []
        try:
            for su in starts:
                vec = residual(su)
                scored.append((0.5 * float(vec @ vec), su))
        except _Budget:
            pass
        scored.sort(key=lambda x: x[0])
        chosen = scored[:max(keep, 1)]
        for r_i, (_, su) in enumerate(chosen):
            jstate.update(J=None, calls=0)
            # each refined start gets an equal share of what is left
            share = (budget - count["n"]) // (len(chosen) - r_i)
            local = {"limit": count["n"] + share}
            try:
                optimize.least_squares(_limited(residual, count, local), su,
                                       jac=_limited(jac, count, local), bounds=(0.0, 1.0),
                                       method="trf", x_scale=1.0, ftol=ftol, xtol=1e-4,
                                       gtol=1e-8, max_nfev=budget)
            except _Budget:
                pass
            if count["n"] >= budget:
                break
    u_best = best["u"] if best["u"] is not None else u0
    blocks = best["blocks"]
    failed = best["failed"]
    return FitOutcome(values={p_.name: p_.to_v(x) for p_, x in zip(params, u_best, strict=True)},
                      params=params, cost=best["cost"],
                      rmse=math.nan if failed else rmse_of(blocks, masks),
                      blocks=blocks, n_evaluations=count["n"],
                      seconds=time.perf_counter() - t0, failed=failed)
