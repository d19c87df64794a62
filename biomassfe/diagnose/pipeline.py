"""The diagnosis: calibrate, test for structure, locate, attribute, decide.

:func:`diagnose` applies the decision rule below to a set of recordings and returns a
:class:`Diagnosis` whose :meth:`Diagnosis.as_dict` is the ``OUT.json`` contract::

    {"model", "verdict", "rmse_before", "rmse_after", "mismatch": [{file, axis, start, end,
     share}], "candidates": [{name, delta_bic, rmse, parameters}], ...}

Decision rule (each threshold a field of :class:`~biomassfe.diagnose.problem.Settings`):

1. The base model is calibrated (bounded least squares, multi-start around the named set).
2. *Mismatch?* Each residual block (recording x compared column) is tested against its own
   difference-based noise estimate (:mod:`.stats`). No structured block -> ``none``.
3. *Screen* (:mod:`.screening`): every applicable mechanism's parameters are fitted with the
   base fixed at its calibrated values but free to compensate to first order (the residual is
   projected off the span of the base Jacobian), from a grid of start points, and ranked by
   delta BIC on the fitting rows; the mechanisms of the ``screen_refine`` best (all their
   forms) and those a signature points to are refined by least squares from their best grid
   point first. A mechanism declared with several forms
   (:class:`constitutive.extensions.Mechanism`: creep along proportional straining or along
   the stress, intergranular strain or a degradation curve) is a candidate per form.
4. *Refit* (:mod:`.refitting`, :mod:`.decision`): the competitive candidates (screening delta
   BIC within a factor 2 of the best, at most ``refit_top``), and a mechanism a signature of
   the mismatch points to (:mod:`.signatures`), are refitted jointly with the base parameters,
   from the calibrated base and from the named set; delta BIC is then computed on all rows
   against the better of the calibrated base model and the refitted base with the mechanism
   switched off (so that a better-converged base cannot pass for a mechanism).
5. *Accept* (:mod:`.decision`, :mod:`.heldout`) the best refitted candidate whose delta BIC
   <= ``delta_bic_max`` (-10), which lowers the normalised RMSE by at least ``rmse_gain_min``
   (a tenth) of its excess over the noise floor, removes at least ``local_gain_min`` (a
   quarter) of the misfit beyond noise *where the mismatch lives* (the located windows: a
   mechanism that improves elsewhere is not the explanation), and whose parameters, fitted on
   part of the data with the base fixed, remove at least ``heldout_gain_min`` (a quarter) of
   the misfit beyond noise of the rest: first the halves in time of every recording (train on
   one, score the other, both ways), then, as a second chance when the gain is spread over
   >= 2 recordings, leave-one-recording-out. A structured mismatch that no candidate explains
   -> ``unexplained``.

A candidate whose replays failed (at its screened or refitted point, or in a held-out fit) is
reported ``failed`` with the reason (file, row, time and cause) and no misfit, and is never
accepted; the optimisers' penalty for a failed replay appears in no output.

Every random choice is seeded from ``Settings.seed``. The stages read one frozen
:class:`~biomassfe.diagnose.problem.Problem`; the words of the verdict are
:mod:`.report`'s.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from biomassfe.calibration.core import resolve_start
from biomassfe.recordings import Recording, read_recording
from constitutive.extensions import MECHANISMS

from . import candidates as cand
from . import stats
from .decision import Candidate, decide
from .fitting import Evaluator, ModelFactory, ReplayFailure, base_params, fit, rmse_of
from .locate import Window, activity_summary, locate, main_windows
from .problem import Clock, Problem, Settings, build, time_budget
from .report import verdict_text
from .screening import screen_all
from .signatures import Signature, signatures

#: the verdicts: ``none`` (no mismatch beyond noise), a mechanism, or ``unexplained``
VERDICTS = ("none", *MECHANISMS, "unexplained")


@dataclass(frozen=True, kw_only=True)
class Diagnosis:
    """Everything the diagnosis found (see :meth:`as_dict` for the JSON contract).

    ``timing``: seconds of the steps and counts of the evaluations, as reported.
    """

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
    signatures: list[Signature]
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
            "signatures": [g.as_dict() for g in self.signatures],
            "recordings": [{"file": n, "test": r.test, "rows": r.n, "columns": c,
                            "noise": nz, "driving": _driving(r)}
                           for n, r, c, nz in zip(self.names, self.recordings, self.columns,
                                                  noise, strict=True)],
            "base_parameters": self.base_values,
            "accepted": None if self.accepted is None else self.accepted.as_dict(),
            "timing": self.timing,
            "settings": dataclasses.asdict(self.settings),
        }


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
    start = resolve_start(model, params)
    params_name = params if isinstance(params, str) else "custom"
    ev = Evaluator(recs, replayer, max_rows=cfg.max_rows, whole_rows=cfg.whole_rows)
    timing: dict = {}

    # 1-2: replay and calibrate the base model
    t0 = time.perf_counter()
    fac0 = ModelFactory(model, start)
    bps = base_params(model, start, free)
    start_vals = {p.name: float(getattr(start, p.name)) for p in bps}
    label = f"the base model ({model}, {params_name})"
    start_full = ev.blocks(build(fac0, start_vals), "full")
    _require_replays(ev, names, label)
    base_fit = fit(fac0, ev, bps, start_vals, multistart=cfg.base_multistart,
                   keep=cfg.base_keep, budget=cfg.base_budget, seed=cfg.seed)
    base_values = base_fit.values
    base_full = ev.blocks(build(fac0, base_values), "full")
    if any(f is not None for f in ev.failures):
        # the calibrated point fails where the start ran: keep the start
        base_values = dict(start_vals)
        base_full = ev.blocks(build(fac0, base_values), "full")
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
        problem = Problem(model=model, start=start, evaluator=ev, base_params=bps,
                          start_values=start_vals, base_values=base_values, base_fit=base_fit,
                          base_full=base_full, noise=sigmas, mismatch=mismatch,
                          hinted=[g.hint for g in sigs if g.hint], settings=cfg,
                          clock=Clock(start=t_all, budget_s=cfg.time_budget_s), progress=say)
        screens = screen_all(problem, names_m)
        say("screened: " + ", ".join(f"{s.name} {s.delta_bic:+.0f}" for s in screens))
        decision = decide(problem, screens)
        cands, accepted = list(decision.candidates), decision.accepted
        if decision.budget_reached:
            timing["time_budget_reached"] = True
        if decision.stderr_s is not None:
            timing["stderr_s"] = decision.stderr_s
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
        accepted=accepted, factory_base=fac0, timing=timing, settings=cfg)
    return dataclasses.replace(diag, summary=verdict_text(diag))
