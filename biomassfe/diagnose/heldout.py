"""The held-out check: are a refitted mechanism's parameters worth anything on unseen rows?

The mechanism's parameters are fitted (base fixed at the joint fit) on part of the data and
scored on the rest against the base models. First the two halves in time of every recording
(train on one, score the other, both ways): every kind of test stays in the training set. If
that gain is too small and the candidate's gain is spread over >= 2 recordings,
leave-one-recording-out on the two that carry most of it, where the time budget allows. The
reference on held-out rows is the better of the calibrated base model and the joint fit with
the mechanism switched off.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, replace

import numpy as np

from . import candidates as cand
from .fitting import fit
from .problem import Problem, build, evaluations_left, noise_weighted, ssr_weighted
from .refitting import Refit


@dataclass(frozen=True, kw_only=True)
class Fold:
    """One held-out part: its label, the RMSEs on it of the reference, the candidate fitted
    without it and the noise, and the fitted values; or why the fit without it failed."""

    held_out: str
    failed: str | None = None
    rmse_ref: float = math.nan
    rmse_candidate: float = math.nan
    rmse_noise: float = math.nan
    parameters: Mapping[str, float] | None = None

    def as_dict(self) -> dict:
        if self.failed is not None:
            return {"held_out": self.held_out, "failed": self.failed}
        return {"held_out": self.held_out, "rmse_ref": self.rmse_ref,
                "rmse_candidate": self.rmse_candidate, "rmse_noise": self.rmse_noise,
                "parameters": self.parameters}


@dataclass(frozen=True, kw_only=True)
class Heldout:
    """A held-out check of ``kind`` (``"time halves"`` or ``"leave-one-recording-out"``).

    ``gain``: the share of the held-out misfit beyond noise that the candidate removes;
    ``ssr_reduction``: of the held-out misfit. A fold whose fit replays no point of every
    recording makes the check ``failed`` (the reason; ``gain`` None): it is no number.
    ``time_halves``: the time-halves check that a leave-one-recording-out check replaced;
    ``leave_one_out``: the leave-one-recording-out check that did not beat the time halves.
    """

    kind: str
    gain: float | None
    folds: tuple[Fold, ...]
    ssr_reduction: float | None
    failed: str | None = None
    time_halves: Heldout | None = None
    leave_one_out: Heldout | None = None

    def as_dict(self) -> dict:
        out = {"gain": self.gain, "folds": [f.as_dict() for f in self.folds],
               "ssr_reduction": self.ssr_reduction}
        if self.failed is not None:
            out["failed"] = self.failed
        out["kind"] = self.kind
        if self.time_halves is not None:
            out["time_halves"] = self.time_halves.as_dict()
        if self.leave_one_out is not None:
            out["leave_one_out"] = self.leave_one_out.as_dict()
        return out


def heldout_budget(problem: Problem, r: Refit) -> int:
    """Evaluations of each held-out fit beyond its starts: :attr:`Settings.heldout_budget`,
    shrunk (to a floor that still makes a fit) when a slow mechanism would otherwise overrun
    the time budget."""
    params = r.screen.params
    n = evaluations_left(problem, r.seconds_per_evaluation, len(params))
    grid = len(cand.screening_grid(params, strength=(0.2, 0.5, 0.8),
                                   defaults=r.screen.defaults)) + 1  # + the joint fit's values
    return int(min(problem.settings.heldout_budget,
                   max(8, (n - 2 * len(params) - 9) / 2 - grid)))


def validate(problem: Problem, r: Refit) -> Heldout:
    """The held-out check of ``r`` (module docstring)."""
    ev = problem.evaluator
    budget = heldout_budget(problem, r)
    halves = []
    for rec in ev.fit:
        t = np.asarray(rec.columns.get("time_s", np.arange(rec.n, dtype=float)), dtype=float)
        halves.append(t <= 0.5 * (t[0] + t[-1]))
    folds_t = [(halves, [~m for m in halves], "first halves"),
               ([~m for m in halves], halves, "second halves")]
    result = _score_folds(problem, r, folds_t, budget, "time halves", seed=301)
    if result.failed is not None or result.gain >= problem.settings.heldout_gain_min:
        return result
    g = []
    for b0, b1 in zip(problem.base_full, r.full_blocks, strict=True):
        g.append(max(float(np.mean(np.mean(b0 * b0, axis=1)) - np.mean(np.mean(b1 * b1,
                                                                               axis=1))), 0.0))
    gt = sum(g) or 1.0
    carriers = [i for i in range(len(ev.fit)) if g[i] / gt >= 0.15]
    n_left = evaluations_left(problem, r.seconds_per_evaluation, len(r.screen.params))
    if len(carriers) < 2 or not n_left > 2 * (6 + budget) + 9:
        return result
    folds_r = []
    for i in sorted(carriers, key=lambda i: -g[i])[:2]:
        train = [np.full(rec.n, j != i) for j, rec in enumerate(ev.fit)]
        folds_r.append((train, [~m for m in train], f"recording {i + 1}"))
    loro = _score_folds(problem, r, folds_r, budget, "leave-one-recording-out", seed=311)
    loro = replace(loro, time_halves=result)
    if loro.failed is not None or loro.gain > result.gain:
        return loro
    return replace(result, leave_one_out=loro)


def _score_folds(problem: Problem, r: Refit, folds, budget: int, kind: str, seed: int
                 ) -> Heldout:
    ev, cfg, s = problem.evaluator, problem.settings, r.screen
    fac = s.factory(problem)
    grid = cand.screening_grid(s.params, strength=(0.2, 0.5, 0.8), defaults=s.defaults)
    off_fit = ev.blocks(build(fac, {**r.base_values, **s.switch_off}), "fit")
    base_fit = problem.base_fit
    refs = [b for b, bad in ((base_fit.blocks, base_fit.failed), (off_fit, ev.failure()))
            if bad is None]  # references whose replays all ran
    ho_aug, ho_ref, ho_noise, parts = 0.0, 0.0, 0.0, []
    for k, (train, test, label) in enumerate(folds):
        # the joint fit's values are one more start (a start, not a constraint: a training
        # optimum elsewhere is found and scored there): from the grid alone, a short fit on
        # half the rows can miss a strong mechanism that the joint fit has already pinned down,
        # and the held-out gain would then understate it
        res = fit(fac, ev, list(s.params), grid[0], fixed=r.base_values, masks=train,
                  multistart=len(grid) + 1, extra_starts=grid[1:] + [dict(r.values)], keep=1,
                  budget=len(grid) + 1 + budget, seed=cfg.seed + seed + k)
        if res.failed is not None or not refs:
            why = res.failed if res.failed is not None else "no reference model replays"
            parts.append(Fold(held_out=label, failed=why))
            return Heldout(kind=kind, gain=None, folds=tuple(parts), ssr_reduction=None,
                           failed=f"fit without the {label}: {why}")
        a = ssr_weighted(res.blocks, test)
        ref = min(ssr_weighted(b, test) for b in refs)
        if not (math.isfinite(a) and math.isfinite(ref)):
            continue
        nz = noise_weighted(ev.noise, res.blocks, test) if ev.noise is not None else 0.0
        ho_aug += a
        ho_ref += ref
        ho_noise += nz
        parts.append(Fold(held_out=label, rmse_ref=math.sqrt(ref), rmse_candidate=math.sqrt(a),
                          rmse_noise=math.sqrt(nz), parameters=res.values))
    # the share of the held-out misfit beyond noise that the candidate removes (the excess is
    # floored at a quarter of the misfit, so that a held-out part without structure cannot
    # turn a tiny change into a large gain)
    excess = max(ho_ref - ho_noise, 0.25 * ho_ref)
    gain = (ho_ref - ho_aug) / excess if excess > 0 else 0.0
    return Heldout(kind=kind, gain=float(gain), folds=tuple(parts),
                   ssr_reduction=float(1.0 - ho_aug / ho_ref) if ho_ref > 0 else 0.0)
