"""The diagnosis: calibrate, test for structure, locate, attribute, decide.

:func:`diagnose` applies the decision rule below to a set of recordings and returns a
:class:`Diagnosis` whose :meth:`Diagnosis.as_dict` is the ``OUT.json`` contract::

    {"model", "verdict", "rmse_before", "rmse_after", "mismatch": [{file, axis, start, end,
     share}], "candidates": [{name, delta_bic, rmse, parameters}], ...}

Decision rule (each threshold a field of :class:`Settings`):

1. The base model is calibrated (bounded least squares, multi-start around the named set).
2. *Mismatch?* Each residual block (recording x compared column) is tested against its own
   difference-based noise estimate (:mod:`.stats`). No structured block -> ``none``.
3. *Screen*: every applicable mechanism's parameters are fitted with the base fixed at its
   calibrated values but free to compensate to first order (the residual is projected off the
   span of the base Jacobian), from a grid of start points, and ranked by delta BIC on the
   fitting rows; the mechanisms of the ``screen_refine`` best (all their forms) and those a
   signature points to are refined by least squares from their best grid point first. A
   mechanism with several forms (:data:`~biomassfe.diagnose.candidates.FORMS`: creep along
   proportional straining or along the stress, intergranular strain or a degradation curve)
   is a candidate per form.
4. *Refit*: the competitive candidates (screening delta BIC within a factor 2 of the best,
   at most ``refit_top``), and a mechanism a signature of the mismatch points to
   (:mod:`.signatures`), are refitted jointly with the base parameters, from the calibrated
   base and from the named set; delta BIC is then computed on all rows against the better of
   the calibrated base model and the refitted base with the mechanism switched off (so that a
   better-converged base cannot pass for a mechanism).
5. *Accept* the best refitted candidate whose delta BIC <= ``delta_bic_max`` (-10), which
   lowers the normalised RMSE by at least ``rmse_gain_min`` (a tenth) of its excess over the
   noise floor, removes at least ``local_gain_min`` (a quarter) of the misfit beyond noise
   *where the mismatch lives* (the located windows: a mechanism that improves elsewhere is
   not the explanation), and whose parameters, fitted on part of the data with the base fixed,
   remove at least ``heldout_gain_min`` (a quarter) of the misfit beyond noise of the rest:
   first the halves in time of every recording (train on one, score the other, both ways),
   then, as a second chance when the gain is spread over >= 2 recordings,
   leave-one-recording-out. A structured
   mismatch that no candidate explains -> ``unexplained``.

A candidate whose replays failed (at its screened or refitted point, or in a held-out fit) is
reported ``failed`` with the reason (file, row, time and cause) and no misfit, and is never
accepted; the optimisers' penalty for a failed replay appears in no output.

Every random choice is seeded from ``Settings.seed``.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from biomassfe.recordings import Recording, read_recording

from . import candidates as cand
from . import stats
from .fitting import (
    Evaluator,
    FitOutcome,
    ModelFactory,
    Param,
    ReplayFailure,
    base_params,
    base_start,
    fit,
    jacobian,
    rmse_of,
    scaled_vector,
    unscale_vector,
)
from .locate import Window, activity_summary, locate, main_windows
from .signatures import signatures

VERDICTS = ("none", "creep", "cohesion", "small_strain_stiffness", "rate_dependence",
            "particle_compliance", "wall_friction", "unexplained")


@dataclass
class Settings:
    """Budgets and thresholds of :func:`diagnose` (evaluations = replays of the whole set).

    ``time_budget_s``: the refits and held-out fits get budgets that fit into what is left
    of this time once the standard errors of an accepted candidate are set aside (measured
    cost of the candidate's evaluations, with floors that still make a fit), no further
    candidate is refitted once it has passed and the leave-one-recording-out second chance is
    skipped when it would overrun; the first :data:`MIN_REFITS` refits always run. None (the
    default) scales it with the data: :data:`BUDGET_MIN_S`, or :data:`BUDGET_PER_1000_ROWS_S`
    per thousand rows of all recordings where that is more.

    ``max_rows``: fitting rows per recording (evenly spread, plus the corners of the driven
    path); ``whole_rows`` for a recording replayed whole (driven along denoised paths), whose
    comparison at more rows costs nothing.
    """

    max_rows: int = 60
    whole_rows: int = 150
    base_budget: int = 60
    base_multistart: int = 6
    base_keep: int = 2
    screen_budget: int = 6
    screen_refine: int = 3
    refit_top: int = 3
    refit_budget: int = 44
    heldout_budget: int = 12
    time_budget_s: float | None = None
    delta_bic_max: float = -10.0
    heldout_gain_min: float = 0.25
    local_gain_min: float = 0.25
    rmse_gain_min: float = 0.10
    seed: int = 0


#: refits that run whatever the time budget (while none has been accepted): where the best
#: screened candidate fails its checks, the next one is still tried, so that a verdict does not
#: depend on how fast the machine is
MIN_REFITS = 2

#: the time budget of the refits (:class:`Settings`): at least this, or this per thousand rows
BUDGET_MIN_S = 51.0
BUDGET_PER_1000_ROWS_S = 7.0


def time_budget(cfg: Settings, recordings: Sequence[Recording]) -> float:
    """The refits' time budget for ``recordings`` (:class:`Settings`)."""
    if cfg.time_budget_s is not None:
        return float(cfg.time_budget_s)
    rows = sum(r.n for r in recordings)
    return max(BUDGET_MIN_S, BUDGET_PER_1000_ROWS_S * rows / 1000.0)


@dataclass
class Candidate:
    """One mechanism's screening and (if refitted) joint fit."""

    name: str
    description: str
    params: list[Param]
    switch_off: dict[str, float]
    defaults: dict[str, float] = field(default_factory=dict)
    form: dict[str, float] = field(default_factory=dict)
    form_label: str = ""
    screen_values: dict[str, float] = field(default_factory=dict)
    screen_base: dict[str, float] = field(default_factory=dict)
    screen_delta_bic: float = math.inf
    screen_rmse: float = math.nan
    refitted: bool = False
    values: dict[str, float] = field(default_factory=dict)
    base_values: dict[str, float] = field(default_factory=dict)
    delta_bic: float = math.inf
    rmse: float = math.nan
    n_eff: float = math.nan
    stderr: dict[str, float] = field(default_factory=dict)
    heldout: dict | None = None
    local_gain: float = math.nan
    rmse_gain: float = math.nan
    accepted: bool = False
    failed: str | None = None
    stderr_failed: str | None = None
    full_blocks: list[np.ndarray] | None = None
    evaluations: int = 0
    seconds_per_evaluation: float = 0.0

    @property
    def fixed(self) -> dict[str, float]:
        """Mechanism values not fitted: the switch-off values, then the form's."""
        return {**self.switch_off, **self.form}

    def as_dict(self) -> dict:
        dbic = self.delta_bic if self.refitted else self.screen_delta_bic
        rm = self.rmse if self.refitted else self.screen_rmse
        vals = {**self.form, **(self.values if self.refitted else self.screen_values)}
        return {"name": self.name, "delta_bic": _num(dbic), "rmse": _num(rm),
                "parameters": {k: float(v) for k, v in vals.items()},
                "form": self.form_label,
                "stderr": {k: _num(v) for k, v in self.stderr.items()},
                "stage": "refit" if self.refitted else "screen",
                "screen_delta_bic": _num(self.screen_delta_bic),
                "heldout": self.heldout, "accepted": self.accepted,
                "local_gain": _num(self.local_gain), "rmse_gain": _num(self.rmse_gain),
                "failed": self.failed, "stderr_failed": self.stderr_failed,
                "description": self.description}


def _num(v) -> float | None:
    v = float(v)
    return v if math.isfinite(v) else None


@dataclass
class Diagnosis:
    """Everything the diagnosis found (see :meth:`as_dict` for the JSON contract)."""

    model: str
    params_name: str
    verdict: str
    summary: str
    rmse_start: float
    rmse_before: float
    rmse_after: float
    recordings: list[Recording]
    names: list[str]
    columns: list[list[str]]
    base_values: dict[str, float]
    base_full: list[np.ndarray]
    block_stats: list[list[stats.BlockStats]]
    structured: bool
    windows: list[Window]
    mismatch: list[Window]
    activities: list[dict]
    signatures: list[dict]
    candidates: list[Candidate]
    accepted: Candidate | None
    factory_base: ModelFactory
    timing: dict
    settings: Settings

    def model_for(self, which: str):
        """``"base"`` (calibrated) or ``"augmented"`` (accepted mechanism, else the base)."""
        if which == "base" or self.accepted is None:
            return self.factory_base(self.base_values)
        c = self.accepted
        f = ModelFactory(self.model, self.factory_base.start, mechanism=c.name,
                         mechanism_names=[p.name for p in c.params],
                         mechanism_fixed=c.fixed)
        return f({**c.base_values, **c.values})

    def as_dict(self) -> dict:
        noise = [[s.as_dict() for s in per] for per in self.block_stats]
        return {
            "model": self.model,
            "params": self.params_name,
            "verdict": self.verdict,
            "summary": self.summary,
            "rmse_start": self.rmse_start,
            "rmse_before": self.rmse_before,
            "rmse_after": self.rmse_after,
            "mismatch": [w.as_dict() for w in self.mismatch],
            "candidates": [c.as_dict() for c in self.candidates],
            "structured": self.structured,
            "activities": self.activities,
            "signatures": self.signatures,
            "recordings": [{"file": n, "test": r.test, "rows": r.n, "columns": c,
                            "noise": nz, "driving": _driving(r)}
                           for n, r, c, nz in zip(self.names, self.recordings, self.columns,
                                                  noise, strict=True)],
            "base_parameters": self.base_values,
            "accepted": None if self.accepted is None else self.accepted.as_dict(),
            "timing": self.timing,
            "settings": dataclasses.asdict(self.settings),
        }


# -- helpers ---------------------------------------------------------------------------------
def _rows_of(blocks: Sequence[np.ndarray]) -> list[np.ndarray]:
    """The residual blocks as a flat list of rows (recording x column)."""
    return [row for b in blocks for row in b]


def _masked(blocks, masks) -> list[np.ndarray]:
    return [b[:, m] for b, m in zip(blocks, masks, strict=True) if m.any()]


def _noise_weighted(sigmas, blocks, masks=None) -> float:
    """The noise floor of :func:`_ssr_weighted`: mean over (recording, column) of sigma^2."""
    vals = []
    for i, b in enumerate(blocks):
        if masks is not None and not masks[i].any():
            continue
        vals.extend(np.square(sigmas[i][: b.shape[0]]))
    return float(np.mean(vals)) if vals else 0.0


def _ssr_weighted(blocks, masks=None) -> float:
    """Mean over (recording, column) of the mean squared residual (the fit's cost x 2)."""
    vals = []
    for i, b in enumerate(blocks):
        bb = b if masks is None else b[:, masks[i]]
        if bb.shape[1] == 0:
            continue
        vals.extend(np.mean(bb * bb, axis=1))
    return float(np.mean(vals)) if vals else math.nan


def _driving(rec: Recording) -> list[dict]:
    """The denoised driving channels of ``rec``'s replay (element tests; else none)."""
    from biomassfe.lab.replay import driving_paths

    try:
        return driving_paths(rec)
    except Exception:  # noqa: BLE001 - not an element test: its replayer drives it
        return []


def load_recordings(paths: Sequence) -> list[Recording]:
    """The recordings, without their seating rows (:func:`biomassfe.lab.replay.replay`)."""
    from biomassfe.lab.replay import without_seating

    return [without_seating(p if isinstance(p, Recording) else read_recording(p))
            for p in paths]


def _require_replays(ev: Evaluator, names, what: str) -> None:
    """Raise :class:`ReplayFailure` when a replay of the last full evaluation failed."""
    bad = [(n, f) for n, f in zip(names, ev.failures, strict=True) if f is not None]
    if bad:
        lines = "; ".join(f"{n}: {f}" for n, f in bad)
        raise ReplayFailure(f"{what} cannot replay {len(bad)} recording(s), so no verdict is "
                            f"built: {lines}")


# -- the diagnosis ---------------------------------------------------------------------------
def diagnose(recordings: Sequence, model: str = "hypoplastic",
             params="pine-as-ground", *, replayer=None, free: Sequence[str] | None = None,
             mechanisms: Sequence[str] | None = None, settings: Settings | None = None,
             names: Sequence[str] | None = None,
             progress: Callable[[str], None] | None = None) -> Diagnosis:
    """Diagnose the mismatch between ``model`` and ``recordings`` (module docstring).

    Args:
        recordings: :class:`~biomassfe.recordings.Recording` objects or paths.
        model: registered base model; ``params``: the named start set (or a mapping /
            dataclass).
        replayer: a :class:`~biomassfe.diagnose.replayer.Replayer` (default: element lab).
        free: base parameters to calibrate (default per model, see
            :data:`~biomassfe.diagnose.fitting.BASE_FREE`).
        mechanisms: candidate names (default: all applicable ones of the library).
        settings: budgets and thresholds.
        names: labels of the recordings in the output (default: file names).
        progress: called with a line of text after each step.
    """
    t_all = time.perf_counter()
    cfg = settings or Settings()
    say = progress or (lambda s: None)
    recs = load_recordings(recordings)
    cfg = dataclasses.replace(cfg, time_budget_s=time_budget(cfg, recs))
    if names is None:
        names = [Path(r.path).name if r.path else f"recording {i + 1}"
                 for i, r in enumerate(recs)]
    start = base_start(model, params)
    params_name = params if isinstance(params, str) else "custom"
    ev = Evaluator(recs, replayer, max_rows=cfg.max_rows, whole_rows=cfg.whole_rows)
    timing: dict = {}

    # 1-2: replay and calibrate the base model
    t0 = time.perf_counter()
    fac0 = ModelFactory(model, start)
    bps = base_params(model, start, free)
    start_vals = {p.name: float(getattr(start, p.name)) for p in bps}
    label = f"the base model ({model}, {params_name})"
    start_full = ev.blocks(_build(fac0, start_vals), "full")
    _require_replays(ev, names, label)
    base_fit = fit(fac0, ev, bps, start_vals, multistart=cfg.base_multistart,
                   keep=cfg.base_keep, budget=cfg.base_budget, seed=cfg.seed)
    base_values = base_fit.values
    base_full = ev.blocks(_build(fac0, base_values), "full")
    if any(f is not None for f in ev.failures):
        # the calibrated point fails where the start ran: keep the start
        base_values = dict(start_vals)
        base_full = ev.blocks(_build(fac0, base_values), "full")
        _require_replays(ev, names, label)
    if rmse_of(base_full) > rmse_of(start_full):
        # never worse than the start
        base_values, base_full = dict(start_vals), start_full
    rmse_start = rmse_of(start_full)
    rmse_before = rmse_of(base_full)
    timing["calibration_s"] = time.perf_counter() - t0
    say(f"calibrated {model} on {len(recs)} recording(s): RMSE {rmse_start:.4f} -> "
        f"{rmse_before:.4f} ({base_fit.n_evaluations} evaluations)")

    # 3: mismatch beyond noise?
    bstats = [[stats.block_stats(row) for row in b] for b in base_full]
    sigmas = [[s.sigma for s in per] for per in bstats]
    ev.noise = sigmas
    structured = any(s.structured for per in bstats for s in per)

    # 4: locate
    windows = locate(recs, base_full, sigmas, names)
    mismatch = main_windows(windows) if structured else []
    acts = activity_summary(recs, windows)
    sigs = signatures(recs, base_full, ev.columns, sigmas, names) if structured else []
    say("mismatch beyond noise: " + ("yes" if structured else "no"))

    # 5: attribute
    t0 = time.perf_counter()
    tests = sorted({r.test for r in recs})
    names_m = cand.applicable(tests, mechanisms)
    cands: list[Candidate] = []
    accepted = None
    if structured and names_m:
        hinted = [g["hint"] for g in sigs if g.get("hint")]
        cands = _screen(names_m, model, start, base_values, bps, fac0, ev, cfg, hinted)
        say("screened: " + ", ".join(f"{c.name} {c.screen_delta_bic:+.0f}" for c in cands))
        accepted = _refit_and_decide(cands, model, start, base_values, bps, base_full,
                                     base_fit, ev, cfg, say, start_vals, t_all, timing,
                                     hinted, mismatch, sigmas)
    timing["attribution_s"] = time.perf_counter() - t0
    if not structured:
        verdict = "none"
    elif accepted is None:
        verdict = "unexplained"
    else:
        verdict = accepted.name
    rmse_after = accepted.rmse if accepted is not None else rmse_before
    timing["total_s"] = time.perf_counter() - t_all
    timing["evaluations"] = ev.n_evaluations
    timing["full_evaluations"] = ev.n_full
    timing["replay_s"] = ev.seconds
    diag = Diagnosis(
        model=model, params_name=params_name, verdict=verdict, summary="",
        rmse_start=rmse_start, rmse_before=rmse_before, rmse_after=rmse_after,
        recordings=recs, names=list(names), columns=ev.columns, base_values=base_values,
        base_full=base_full, block_stats=bstats, structured=structured, windows=windows,
        mismatch=mismatch, activities=acts, signatures=sigs, candidates=cands,
        accepted=accepted,
        factory_base=fac0, timing=timing, settings=cfg)
    diag.summary = verdict_text(diag)
    return diag


def _build(factory, values):
    try:
        return factory(values)
    except Exception:  # noqa: BLE001 - an invalid combination: reported as a failed replay
        return None


def _screen(names_m, model, start, base_values, bps, fac0, ev: Evaluator,
            cfg: Settings, hinted: Sequence[str] = ()) -> list[Candidate]:
    """Screen every mechanism with the base parameters compensating to first order.

    With the base fixed, a mechanism that the calibration has already half absorbed (creep
    mimicked by a softer skeleton) looks useless. So the base Jacobian ``J`` at the calibrated
    point is computed once, and each mechanism's residual ``r(s)`` is scored after removing
    what a base-parameter change could absorb, ``P r(s)`` with ``P = I - J J^+``: a linearised
    joint fit at the cost of a mechanism-only fit. The mechanism parameters start from a grid
    (:func:`~biomassfe.diagnose.candidates.screening_grid`); the best grid points of the
    ``screen_refine`` best candidates, of the other forms of their mechanisms and of the
    mechanisms a signature points to are refined by least squares on the projected residual.
    """
    J, r0 = jacobian(fac0, ev, bps, base_values)
    U, S, Vt = np.linalg.svd(J, full_matrices=False)
    keep = S > (S[0] * 1e-3 if S.size else 0.0)
    Q = U[:, keep]
    pinv = (Vt[keep].T / S[keep]) @ U[:, keep].T
    u_b = np.array([p.to_u(base_values[p.name]) for p in bps])

    def project(v):
        return v - Q @ (Q.T @ v)

    # the reference is the base residual after the same projection: if the calibration
    # stopped short of its minimum, the projection alone would otherwise credit every
    # candidate with the base's remaining improvement
    base_rows = _rows_of(unscale_vector(ev, project(r0)))
    out = []
    jobs = [(name, label, form) for name in names_m for label, form in cand.forms(name)]

    def score(c, res):
        vec = scaled_vector(res.blocks)
        # the linearised joint optimum (unclipped: it ranks candidates); the clipped base
        # shift is one start of the joint refit
        pblocks = unscale_vector(ev, project(vec))
        du = np.clip(u_b - pinv @ vec, 0.0, 1.0) - u_b
        c.screen_values = res.values
        c.screen_base = {p.name: p.to_v(u_b[j] + du[j]) for j, p in enumerate(bps)}
        if res.failed is not None:
            c.failed = f"its replays failed at every screened point: {res.failed}"
            c.screen_rmse, c.screen_delta_bic = math.nan, math.inf
        else:
            c.failed = None
            c.screen_rmse = rmse_of(pblocks)
            c.screen_delta_bic, _ = stats.delta_bic(base_rows, _rows_of(pblocks),
                                                    len(c.params))
        c.evaluations += res.n_evaluations
        c.seconds_per_evaluation = res.seconds / max(res.n_evaluations, 1)

    factories = []
    for k, (name, label, form) in enumerate(jobs):
        mps, off, dflt = cand.parameters(name, label)
        c = Candidate(name=name, description=cand.description(name), params=mps,
                      switch_off=off, defaults=dflt, form=dict(form), form_label=label)
        fac = ModelFactory(model, start, mechanism=name, mechanism_names=[p.name for p in mps],
                           mechanism_fixed=c.fixed)
        grid = cand.screening_grid(mps, defaults=dflt)
        res = fit(fac, ev, mps, grid[0], fixed=base_values, multistart=len(grid),
                  extra_starts=grid[1:], keep=1, budget=len(grid), seed=cfg.seed + 101 + k,
                  project=project)
        score(c, res)
        out.append(c)
        factories.append(fac)
    # least-squares refinement of the best grid points: the mechanisms in contention only (the
    # others are neither refitted nor able to overtake them by a local step), every form of
    # them (one form's grid can miss where another's hits)
    ranked = sorted(range(len(out)), key=lambda i: out[i].screen_delta_bic)
    names = {out[i].name for i in ranked[: cfg.screen_refine]} | set(hinted)
    chosen = {i for i, c in enumerate(out) if c.name in names}
    for i in sorted(chosen):
        c = out[i]
        res = fit(factories[i], ev, c.params, c.screen_values, fixed=base_values,
                  budget=cfg.screen_budget, seed=cfg.seed + 201 + i, project=project)
        score(c, res)
    # a mechanism's forms stay separate candidates: the screen holds the base fixed, and a
    # wrong form can compensate the base's misfit there; the joint refit tells them apart
    out.sort(key=lambda c: c.screen_delta_bic)
    return out


def _refit(c: Candidate, model, start, base_values, start_vals, bps, base_full, ev, cfg, k):
    names_p = [p.name for p in c.params]
    fac = ModelFactory(model, start, mechanism=c.name, mechanism_names=names_p,
                       mechanism_fixed=c.fixed)
    _refit_fits(c, fac, names_p, base_values, start_vals, bps, base_full, ev, cfg, k)


def _refit_fits(c, fac, names_p, base_values, start_vals, bps, base_full, ev, cfg, k):
    # two starts, both refined: the calibrated base (which may already mimic the mechanism, a
    # local minimum) and the named set the calibration started from
    res = fit(fac, ev, list(bps) + list(c.params), {**base_values, **c.screen_values},
              extra_starts=[{**start_vals, **c.screen_values}], multistart=2, keep=2,
              budget=cfg.refit_budget, seed=cfg.seed + 201 + k)
    c.evaluations += res.n_evaluations
    # the cost near the fitted values (the screen's was an average over its grid), for the
    # budgets of the held-out check and the standard errors
    c.seconds_per_evaluation = res.seconds / max(res.n_evaluations, 1)
    c.base_values = {p.name: res.values[p.name] for p in bps}
    c.values = {p: res.values[p] for p in names_p}
    c.refitted = True
    c._factory = fac  # noqa: SLF001
    failed = res.failed
    if failed is None:
        full = ev.blocks(_build(fac, res.values), "full")
        failed = ev.failure()
    if failed is not None:
        # no misfit is built on failed replays: the candidate is reported as failed
        c.failed = f"replay failed at the refitted parameters: {failed}"
        c.delta_bic, c.rmse, c.full_blocks = math.inf, math.nan, None
        return
    # the refitted base with the mechanism off: a better-converged base is no mechanism
    off_full = ev.blocks(_build(fac, {**c.base_values, **c.switch_off}), "full")
    if ev.failure() is not None:
        off_full = base_full
    ref = _rows_of(base_full)
    if _ssr_weighted(off_full) < _ssr_weighted(base_full):
        ref = _rows_of(off_full)
    c.delta_bic, c.n_eff = stats.delta_bic(ref, _rows_of(full), len(names_p))
    c.rmse = rmse_of(full)
    c.full_blocks = full


def _refit_and_decide(cands, model, start, base_values, bps, base_full, base_fit, ev, cfg,
                      say, start_vals, t_start, timing, hinted=(), mismatch=(),
                      sigmas=None) -> Candidate | None:
    """Refit the competitive candidates jointly, then accept the best that passes.

    Competitive: negative screening delta BIC within a factor 2 of the best one's (at most
    ``refit_top``). If none of them passes, the next candidates with a screening delta BIC
    <= ``delta_bic_max`` are tried in turn (still at most ``refit_top`` refits in all).
    """
    order = [c for c in cands if c.screen_delta_bic < 0]
    # a mechanism a signature points to is refitted even if the linearised screen missed it
    # (its effect may need a large, nonlinear change of the base parameters)
    extra = [c for c in cands if c.name in hinted and c not in order and c.failed is None]
    if not order and not extra:
        return None
    top = order[0].screen_delta_bic if order else 0.0
    first = [c for c in order if c.screen_delta_bic <= 0.5 * top][: cfg.refit_top]
    first += [c for c in extra if len(first) < cfg.refit_top]
    rest = [c for c in order if c not in first and c.screen_delta_bic <= cfg.delta_bic_max]
    done: list[Candidate] = []

    def left(c) -> float:
        """Evaluations of candidate ``c`` that fit into what is left of the time budget, less
        those of the standard errors that follow its acceptance (a Jacobian: one evaluation
        per parameter and one at the fit)."""
        remaining = cfg.time_budget_s - (time.perf_counter() - t_start)
        return remaining / max(c.seconds_per_evaluation, 1e-3) - (len(bps) + len(c.params) + 1)

    def scaled(c, stage: str) -> Settings:
        # budgets shrink (to floors that still make a fit) when a slow mechanism would
        # otherwise overrun the time budget
        n = left(c)
        if stage == "refit":
            return dataclasses.replace(cfg, refit_budget=int(min(cfg.refit_budget,
                                                                 max(20, 0.5 * n))))
        grid = len(cand.screening_grid(c.params, strength=(0.2, 0.5, 0.8),
                                       defaults=c.defaults)) + 1  # + the joint fit's values
        hb = int(min(cfg.heldout_budget, max(8, (n - 2 * len(c.params) - 9) / 2 - grid)))
        return dataclasses.replace(cfg, heldout_budget=hb)

    def refit_all(group):
        for c in group:
            if len(done) >= cfg.refit_top:
                return
            if len(done) >= MIN_REFITS and time.perf_counter() - t_start > cfg.time_budget_s:
                timing["time_budget_reached"] = True
                say(f"time budget of {cfg.time_budget_s:g} s reached: {c.name} not refitted")
                return
            _refit(c, model, start, base_values, start_vals, bps, base_full, ev,
                   scaled(c, "refit"), len(done))
            done.append(c)
            say(f"refitted {c.name}: delta BIC {c.delta_bic:+.0f}, RMSE {c.rmse:.4f} "
                f"({c.evaluations} evaluations)")

    def decide(group):
        for c in sorted(group, key=lambda c: c.delta_bic):
            if (c.failed is not None or not c.delta_bic <= cfg.delta_bic_max
                    or c.heldout is not None):
                continue
            c.rmse_gain = _rmse_gain(c, base_full, sigmas)
            if c.rmse_gain < cfg.rmse_gain_min:
                say(f"{c.name} removes only {100 * c.rmse_gain:.0f} % of the RMSE beyond noise: "
                    "no real gain")
                continue
            c.local_gain = _local_gain(c, base_full, mismatch, sigmas)
            if c.local_gain < cfg.local_gain_min:
                say(f"{c.name} removes only {100 * c.local_gain:.0f} % of the misfit where the "
                    "mismatch lives: not its explanation")
                continue
            hcfg = scaled(c, "heldout")
            c.heldout = _heldout(c, base_full, base_fit, ev, hcfg,
                                 loro_ok=lambda c=c, h=hcfg: left(c) > 2 * (6 + h.heldout_budget)
                                 + 9)
            if c.heldout.get("failed") is not None:
                # a held-out check built on a failed replay is no evidence either way
                c.failed = f"held-out check ({c.heldout['kind']}): {c.heldout['failed']}"
                say(f"held-out check of {c.name} failed: {c.heldout['failed']}")
                continue
            say(f"held-out check of {c.name}: removes {100 * c.heldout['gain']:+.0f} % of the "
                f"held-out misfit beyond noise ({c.heldout['kind']})")
            if c.heldout["gain"] >= cfg.heldout_gain_min:
                c.accepted = True
                t_se = time.perf_counter()
                c.stderr, c.stderr_failed = _stderr(c, bps, ev)
                if c.stderr_failed is not None:
                    say(f"no standard errors of {c.name}: {c.stderr_failed}")
                timing["stderr_s"] = time.perf_counter() - t_se
                return c
        return None

    refit_all(first)
    got = decide(done)
    if got is None and rest:
        for c in rest:
            if len(done) >= cfg.refit_top or timing.get("time_budget_reached"):
                break
            refit_all([c])
            if c not in done:
                break
            got = decide([c])
            if got is not None:
                break
    return got


def _rmse_gain(c: Candidate, base_full, sigmas) -> float:
    """Share of the calibrated base's RMSE above the noise floor (the RMSE white noise of the
    estimated level would give) that the candidate removes."""
    base = rmse_of(base_full)
    if sigmas is None:
        return 1.0
    floor = float(np.mean([np.mean(s) for s in sigmas]))
    excess = base - floor
    if excess <= 0:
        return 1.0
    return (base - c.rmse) / excess


def _local_gain(c: Candidate, base_full, mismatch, sigmas) -> float:
    """Share of the base model's excess residual energy in the located mismatch windows that
    the candidate removes (1: all of it; a candidate that improves elsewhere scores low)."""
    from .locate import row_energy

    if not mismatch or sigmas is None:
        return 1.0
    e_b = e_c = 0.0
    for w in mismatch:
        k = w.recording
        a, b = w.rows
        e_b += float(row_energy(base_full[k], sigmas[k])[a:b + 1].sum())
        e_c += float(row_energy(c.full_blocks[k], sigmas[k])[a:b + 1].sum())
    return 1.0 - e_c / e_b if e_b > 0 else 0.0


def _heldout(c: Candidate, base_full, base_fit: FitOutcome, ev: Evaluator, cfg,
             loro_ok=lambda: True) -> dict:
    """Fit the mechanism's parameters (base fixed at the joint fit) on part of the data and
    score the rest against the base models (module docstring, step 5).

    First the two halves in time of every recording (train on one, score the other, both
    ways): every kind of test stays in the training set. If that gain is too small and the
    candidate's gain is spread over >= 2 recordings, leave-one-recording-out on the two that
    carry most of it. The reference on held-out rows is the better of the calibrated base
    model and the joint fit with the mechanism switched off.

    A fold whose fit replays no point of every recording makes the check ``failed`` (the
    reason; ``gain`` None): it is no number.
    """
    R = len(ev.fit)
    halves = []
    for r in ev.fit:
        t = np.asarray(r.columns.get("time_s", np.arange(r.n, dtype=float)), dtype=float)
        halves.append(t <= 0.5 * (t[0] + t[-1]))
    folds_t = [(halves, [~m for m in halves], "first halves"),
               ([~m for m in halves], halves, "second halves")]
    result = _score_folds(c, folds_t, base_fit, ev, cfg, seed=301)
    result["kind"] = "time halves"
    if result.get("failed") is not None or result["gain"] >= cfg.heldout_gain_min:
        return result
    g = []
    for b0, b1 in zip(base_full, c.full_blocks, strict=True):
        g.append(max(float(np.mean(np.mean(b0 * b0, axis=1)) - np.mean(np.mean(b1 * b1,
                                                                               axis=1))), 0.0))
    gt = sum(g) or 1.0
    carriers = [i for i in range(R) if g[i] / gt >= 0.15]
    if len(carriers) < 2 or not loro_ok():
        return result
    folds_r = []
    for i in sorted(carriers, key=lambda i: -g[i])[:2]:
        train = [np.full(r.n, j != i) for j, r in enumerate(ev.fit)]
        folds_r.append((train, [~m for m in train], f"recording {i + 1}"))
    loro = _score_folds(c, folds_r, base_fit, ev, cfg, seed=311)
    loro["kind"] = "leave-one-recording-out"
    loro["time_halves"] = result
    if loro.get("failed") is not None:
        return loro
    return loro if loro["gain"] > result["gain"] else {**result, "leave_one_out": loro}


def _score_folds(c: Candidate, folds, base_fit: FitOutcome, ev: Evaluator, cfg, seed: int
                 ) -> dict:
    fac = c._factory  # noqa: SLF001
    grid = cand.screening_grid(c.params, strength=(0.2, 0.5, 0.8), defaults=c.defaults)
    off_fit = ev.blocks(_build(fac, {**c.base_values, **c.switch_off}), "fit")
    refs = [b for b, bad in ((base_fit.blocks, base_fit.failed), (off_fit, ev.failure()))
            if bad is None]  # references whose replays all ran
    ho_aug, ho_ref, ho_noise, parts = 0.0, 0.0, 0.0, []
    for k, (train, test, label) in enumerate(folds):
        # the joint fit's values are one more start (a start, not a constraint: a training
        # optimum elsewhere is found and scored there): from the grid alone, a short fit on
        # half the rows can miss a strong mechanism that the joint fit has already pinned down,
        # and the held-out gain would then understate it
        res = fit(fac, ev, c.params, grid[0], fixed=c.base_values, masks=train,
                  multistart=len(grid) + 1, extra_starts=grid[1:] + [dict(c.values)], keep=1,
                  budget=len(grid) + 1 + cfg.heldout_budget, seed=cfg.seed + seed + k)
        c.evaluations += res.n_evaluations
        if res.failed is not None or not refs:
            why = res.failed if res.failed is not None else "no reference model replays"
            parts.append({"held_out": label, "failed": why})
            return {"gain": None, "folds": parts, "ssr_reduction": None,
                    "failed": f"fit without the {label}: {why}"}
        a = _ssr_weighted(res.blocks, test)
        r = min(_ssr_weighted(b, test) for b in refs)
        if not (math.isfinite(a) and math.isfinite(r)):
            continue
        nz = _noise_weighted(ev.noise, res.blocks, test) if ev.noise is not None else 0.0
        ho_aug += a
        ho_ref += r
        ho_noise += nz
        parts.append({"held_out": label, "rmse_ref": math.sqrt(r), "rmse_candidate":
                      math.sqrt(a), "rmse_noise": math.sqrt(nz), "parameters": res.values})
    # the share of the held-out misfit beyond noise that the candidate removes (the excess is
    # floored at a quarter of the misfit, so that a held-out part without structure cannot
    # turn a tiny change into a large gain)
    excess = max(ho_ref - ho_noise, 0.25 * ho_ref)
    gain = (ho_ref - ho_aug) / excess if excess > 0 else 0.0
    return {"gain": float(gain), "folds": parts,
            "ssr_reduction": float(1.0 - ho_aug / ho_ref) if ho_ref > 0 else 0.0}


def _stderr(c: Candidate, bps, ev: Evaluator) -> tuple[dict[str, float], str | None]:
    """Standard errors of the mechanism's parameters from a finite-difference Jacobian of the
    joint fit (fit rows), inflated for the autocorrelation of the residuals (n / n_eff); and
    why they are NaN, when a replay of the Jacobian failed (else None)."""
    from .fitting import FD_STEP

    fac = c._factory  # noqa: SLF001
    params = list(bps) + list(c.params)
    vals = {**c.base_values, **c.values}
    u = np.array([p.to_u(vals[p.name]) for p in params])

    failed = {}

    def blocks(uu):
        v = {p.name: p.to_v(x) for p, x in zip(params, uu, strict=True)}
        out = ev.blocks(_build(fac, v), "fit")
        if ev.failure() is not None:
            failed.setdefault("why", ev.failure())
        return out

    def vec(uu):
        return np.concatenate([b.ravel() for b in blocks(uu)])

    blocks0 = blocks(u)  # also the residuals whose autocorrelation gives n_eff
    f0 = np.concatenate([b.ravel() for b in blocks0])
    J = np.empty((f0.size, len(params)))
    for j in range(len(params)):
        h = FD_STEP if u[j] + FD_STEP <= 1.0 else -FD_STEP
        uj = u.copy()
        uj[j] += h
        J[:, j] = (vec(uj) - f0) / h
    if failed:
        return {q.name: math.nan for q in c.params}, f"replay failed: {failed['why']}"
    m, p = J.shape
    n_eff = sum(stats.n_effective(row) for b in blocks0 for row in b)
    s2 = float(f0 @ f0) / max(m - p, 1)
    try:
        JTJ = J.T @ J
        cov = s2 * np.linalg.pinv(JTJ) * (m / max(n_eff, 1.0))
    except np.linalg.LinAlgError:
        return {q.name: math.inf for q in c.params}, None
    out = {}
    for k, q in enumerate(params):
        if q.owner == "mechanism":
            out[q.name] = float(math.sqrt(max(cov[k, k], 0.0)) * abs(q.dv_du(u[k])))
    return out, None


# -- words -----------------------------------------------------------------------------------
_PLURAL = {"hold": ("load hold", "load holds"), "reversal": ("load reversal", "load reversals"),
           "unloading": ("unloading branch", "unloading branches"),
           "reloading": ("reloading branch", "reloading branches"),
           "loading": ("loading branch", "loading branches"),
           "start": ("start of shearing", "starts of shearing"),
           "pre-peak": ("pre-peak branch", "pre-peak branches"),
           "post-peak": ("post-peak branch", "post-peak branches"),
           "large strain": ("large-strain part", "large-strain parts")}
_NUMBERS = {1: "one", 2: "two", 3: "three", 4: "four", 5: "five", 6: "six"}


def where_text(diag: Diagnosis) -> str:
    """'the three load holds (91 % of the residual energy)'."""
    if not diag.mismatch:
        return "nowhere in particular"
    by: dict[str, list[Window]] = {}
    for w in diag.mismatch:
        by.setdefault(w.activity, []).append(w)
    act, ws = max(by.items(), key=lambda kv: sum(w.share for w in kv[1]))
    share = sum(w.share for w in ws)
    one, many = _PLURAL.get(act, (act, act))
    n = len(ws)
    what = f"the {one}" if n == 1 else f"the {_NUMBERS.get(n, str(n))} {many}"
    tags = sorted(set.intersection(*[set(w.tags) for w in ws]))  # shared by all of them
    if tags:
        what += f" ({', '.join(tags)})"
    files = sorted({w.file for w in ws})
    if len(files) == 1 and len(diag.recordings) > 1:
        what += f" of {files[0]}"
    return f"{what} ({100 * share:.0f} % of the residual energy)"


def _fmt(v: float) -> str:
    return f"{v:.3g}"


def verdict_text(diag: Diagnosis) -> str:
    blocks = [s for per in diag.block_stats for s in per]
    if diag.verdict == "none":
        pooled = sum(s.S * s.n for s in blocks) / max(sum(s.n for s in blocks), 1)
        zmax = max(s.z for s in blocks)
        noise = float(np.median([s.sigma for s in blocks]))
        return (f"No mismatch beyond noise: after calibration the residuals are white "
                f"(reduced chi-square {pooled:.2f} against the measured noise of "
                f"{100 * noise:.2g} % of range, largest lag-1 autocorrelation "
                f"{zmax:.1f} standard errors); normalised RMSE {diag.rmse_before:.3f}. "
                "Verdict: none.")
    where = f"Mismatch lives in {where_text(diag)}"
    if diag.verdict == "unexplained":
        scored = [c for c in diag.candidates
                  if math.isfinite(c.delta_bic if c.refitted else c.screen_delta_bic)]
        best = next((c for c in sorted(scored, key=lambda c: (
            c.delta_bic if c.refitted else c.screen_delta_bic))), None)
        why = ""
        if best is not None:
            d = best.delta_bic if best.refitted else best.screen_delta_bic
            why = f"; the best candidate, {best.name}, reaches delta BIC = {d:.0f}"
            if best.heldout is not None and best.heldout.get("failed") is not None:
                why += " but its held-out check failed to replay"
            elif best.heldout is not None:
                why += (f" but removes only {100 * best.heldout['gain']:.0f} % of the misfit "
                        "beyond noise on held-out data")
            elif math.isfinite(best.local_gain):
                why += (f" but removes only {100 * best.local_gain:.0f} % of the misfit beyond "
                        "noise where the mismatch lives")
            elif math.isfinite(best.rmse_gain):
                why += (f" but removes only {100 * best.rmse_gain:.0f} % of the RMSE beyond "
                        "noise")
        hinted = [g for g in diag.signatures if g.get("hint")]
        sig = ""
        if hinted:
            g = hinted[0]
            sig = (f"; its signature ({g['text']}) points to "
                   f"{g['hint'].replace('_', ' ')}, which the library's mechanism does not "
                   "reproduce here")
        return (f"{where}{sig}; no candidate mechanism explains it{why}. Normalised RMSE "
                f"{diag.rmse_before:.3f} after calibration. Verdict: unexplained.")
    c = diag.accepted
    vals = ", ".join(f"{k} = {_fmt(v)}" + (f" +- {_fmt(c.stderr[k])}" if k in c.stderr and
                                            math.isfinite(c.stderr[k]) else "")
                     for k, v in c.values.items())
    desc = c.description.rstrip(".")
    name = c.name.replace("_", " ") + (f" {c.form_label}" if c.form_label else "")
    return (f"{where}; the calibrated base model has no {desc}; adding {name} ({vals}) "
            f"lowers the normalised RMSE from {diag.rmse_before:.3f} to {diag.rmse_after:.3f} "
            f"(delta BIC = {c.delta_bic:.0f}).")
