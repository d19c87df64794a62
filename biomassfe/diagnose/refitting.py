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
from .fitting import FD_STEP, fit, rmse_of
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
    """Standard errors of the mechanism's parameters from a finite-difference Jacobian of the
    joint fit (fit rows), inflated for the autocorrelation of the residuals (n / n_eff); and
    why they are NaN, when a replay of the Jacobian failed (else None)."""
    ev = problem.evaluator
    mps = r.screen.params
    fac = r.screen.factory(problem)
    params = list(problem.base_params) + list(mps)
    vals = {**r.base_values, **r.values}
    u = np.array([p.to_u(vals[p.name]) for p in params])

    failed = {}

    def blocks(uu):
        v = {p.name: p.to_v(x) for p, x in zip(params, uu, strict=True)}
        out = ev.blocks(build(fac, v), "fit")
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
        return {q.name: math.nan for q in mps}, f"replay failed: {failed['why']}"
    m, p = J.shape
    n_eff = sum(stats.n_effective(row) for b in blocks0 for row in b)
    s2 = float(f0 @ f0) / max(m - p, 1)
    try:
        JTJ = J.T @ J
        cov = s2 * np.linalg.pinv(JTJ) * (m / max(n_eff, 1.0))
    except np.linalg.LinAlgError:
        return {q.name: math.inf for q in mps}, None
    out = {}
    for k, q in enumerate(params):
        if q.owner == "mechanism":
            out[q.name] = float(math.sqrt(max(cov[k, k], 0.0)) * abs(q.dv_du(u[k])))
    return out, None
