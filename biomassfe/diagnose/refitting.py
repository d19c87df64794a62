"""The refit: a screened candidate fitted jointly with the base parameters, and scored.

Delta BIC is computed on all rows against the better of the calibrated base model and the
refitted base with the mechanism switched off, so that a better-converged base cannot pass for
a mechanism.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, replace

import numpy as np

from . import stats
from .fitting import fit, rmse_of, stderr_at
from .problem import Problem, build, evaluations_left, rows_of, ssr_weighted
from .screening import Screen


@dataclass(frozen=True, kw_only=True)
class Refit:
    """A screened candidate fitted jointly with the base.

    ``base_values``/``values``: the fitted base and mechanism values; ``delta_bic``, ``rmse``,
    ``n_eff`` (effective sample size) and ``full_blocks`` (residual blocks on all rows) at them;
    ``failed``: why a replay at them failed (then ``delta_bic`` is inf, ``rmse`` NaN and
    ``full_blocks`` None: no misfit is built on a failed replay). ``evaluations`` counts the
    screen's too; ``seconds_per_evaluation`` is the cost near the fitted values (the screen's
    was an average over its grid), for the budgets of the held-out check.
    """

    screen: Screen
    base_values: Mapping[str, float]
    values: Mapping[str, float]
    delta_bic: float
    rmse: float
    n_eff: float
    full_blocks: list[np.ndarray] | None
    failed: str | None
    evaluations: int
    seconds_per_evaluation: float

    @property
    def name(self) -> str:
        return self.screen.name


def refit_budget(problem: Problem, s: Screen) -> int:
    """The refit's evaluations: :attr:`Settings.refit_budget`, shrunk (to a floor that still
    makes a fit) when a slow mechanism would otherwise overrun the time budget."""
    n = evaluations_left(problem, s.seconds_per_evaluation, len(s.params))
    return int(min(problem.settings.refit_budget, max(20, 0.5 * n)))


def refit(problem: Problem, s: Screen, k: int) -> Refit:
    """Fit ``s`` jointly with the base parameters (``k``: how many refits ran before)."""
    ev, bps, cfg = problem.evaluator, problem.base_params, problem.settings
    fac = s.factory(problem)
    names_p = [p.name for p in s.params]
    # two starts, both refined: the calibrated base (which may already mimic the mechanism, a
    # local minimum) and the named set the calibration started from
    res = fit(fac, ev, list(bps) + list(s.params), {**problem.base_values, **s.values},
              extra_starts=[{**problem.start_values, **s.values}], multistart=2, keep=2,
              budget=refit_budget(problem, s), seed=cfg.seed + 201 + k)
    r = Refit(screen=s, base_values={p.name: res.values[p.name] for p in bps},
              values={p: res.values[p] for p in names_p}, delta_bic=math.inf, rmse=math.nan,
              n_eff=math.nan, full_blocks=None, failed=None,
              evaluations=s.evaluations + res.n_evaluations,
              seconds_per_evaluation=res.seconds / max(res.n_evaluations, 1))
    failed = res.failed
    if failed is None:
        full = ev.blocks(build(fac, res.values), "full")
        failed = ev.failure()
    if failed is not None:
        return replace(r, failed=f"replay failed at the refitted parameters: {failed}")
    # the refitted base with the mechanism off: a better-converged base is no mechanism
    off_full = ev.blocks(build(fac, {**r.base_values, **s.switch_off}), "full")
    if ev.failure() is not None:
        off_full = problem.base_full
    ref = rows_of(problem.base_full)
    if ssr_weighted(off_full) < ssr_weighted(problem.base_full):
        ref = rows_of(off_full)
    dbic, n_eff = stats.delta_bic(ref, rows_of(full), len(names_p))
    return replace(r, delta_bic=dbic, n_eff=n_eff, rmse=rmse_of(full), full_blocks=full)


def standard_errors(problem: Problem, r: Refit) -> tuple[dict[str, float], str | None]:
    """Standard errors of the mechanism's parameters at the joint fit's point
    (:func:`biomassfe.diagnose.fitting.stderr_at`: a finite-difference Jacobian of the fit rows,
    inflated for the autocorrelation of the residuals), and why they are NaN, when a replay of
    the Jacobian failed (else None)."""
    se, why = stderr_at(r.screen.factory(problem), problem.evaluator,
                        list(problem.base_params) + list(r.screen.params),
                        {**r.base_values, **r.values})
    return {q.name: se[q.name] for q in r.screen.params}, why
