"""The screen: every applicable mechanism, in each of its forms, fitted cheaply and ranked.

With the base fixed, a mechanism that the calibration has already half absorbed (creep
mimicked by a softer skeleton) looks useless. So the base Jacobian ``J`` at the calibrated
point is computed once (:class:`Projection`), and each mechanism's residual ``r(s)`` is scored
after removing what a base-parameter change could absorb, ``P r(s)`` with ``P = I - J J^+``: a
linearised joint fit at the cost of a mechanism-only fit. The mechanism parameters start from a
grid (:func:`~biomassfe.diagnose.candidates.screening_grid`); the best grid points of the
``screen_refine`` best candidates, of the other forms of their mechanisms and of the mechanisms
a signature points to are refined by least squares on the projected residual
(:func:`screen_all`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace

import numpy as np

from biomassfe.calibration.core import Param
from constitutive.extensions import Form

from . import candidates as cand
from . import stats
from .fitting import FitOutcome, ModelFactory, fit, jacobian, rmse_of, scaled_vector, unscale_vector
from .problem import Problem, rows_of


@dataclass(frozen=True, kw_only=True)
class Screen:
    """One mechanism in one form, fitted with the base held at its calibrated values.

    ``params``: its free parameters; ``switch_off``/``defaults``: the declared values;
    ``values``: the screened values, ``base``: the base values the linearised joint fit moves
    to (a start of the refit); ``delta_bic``/``rmse``: on the projected fitting rows (inf/NaN
    when ``failed``, why its replays failed at every screened point).
    """

    name: str
    form: Form
    description: str
    params: tuple[Param, ...]
    switch_off: Mapping[str, float]
    defaults: Mapping[str, float]
    values: Mapping[str, float]
    base: Mapping[str, float]
    delta_bic: float
    rmse: float
    failed: str | None
    evaluations: int
    seconds_per_evaluation: float

    @property
    def fixed(self) -> dict[str, float]:
        """Mechanism values not fitted: the switch-off values, then the form's."""
        return {**self.switch_off, **self.form.fixed}

    def factory(self, problem: Problem) -> ModelFactory:
        return problem.factory(self.name, [p.name for p in self.params], self.fixed)


@dataclass(frozen=True, kw_only=True)
class Projection:
    """``P = I - J J^+`` at the calibrated base point, and what it needs.

    ``Q``: an orthonormal basis of the span of the base Jacobian ``J`` (singular values above
    a thousandth of the largest); ``pinv``: ``J^+``; ``u_base``: the calibrated base values in
    unit coordinates; ``base_rows``: the base residual after the same projection.
    """

    Q: np.ndarray
    pinv: np.ndarray
    u_base: np.ndarray
    base_rows: list[np.ndarray]

    def __call__(self, v: np.ndarray) -> np.ndarray:
        return v - self.Q @ (self.Q.T @ v)


def projection(problem: Problem) -> Projection:
    ev, bps = problem.evaluator, problem.base_params
    J, r0 = jacobian(problem.factory(), ev, bps, problem.base_values)
    U, S, Vt = np.linalg.svd(J, full_matrices=False)
    keep = S > (S[0] * 1e-3 if S.size else 0.0)
    Q = U[:, keep]

    def project(v):
        return v - Q @ (Q.T @ v)

    # the reference is the base residual after the same projection: if the calibration
    # stopped short of its minimum, the projection alone would otherwise credit every
    # candidate with the base's remaining improvement
    return Projection(Q=Q, pinv=(Vt[keep].T / S[keep]) @ U[:, keep].T,
                      u_base=np.array([p.to_u(problem.base_values[p.name]) for p in bps]),
                      base_rows=rows_of(unscale_vector(ev, project(r0))))


def _scored(problem: Problem, proj: Projection, s: Screen, res: FitOutcome) -> Screen:
    """``s`` at the fit ``res``, scored on the projected residual."""
    ev, bps = problem.evaluator, problem.base_params
    vec = scaled_vector(res.blocks)
    # the linearised joint optimum (unclipped: it ranks candidates); the clipped base
    # shift is one start of the joint refit
    pblocks = unscale_vector(ev, proj(vec))
    u_b = proj.u_base
    du = np.clip(u_b - proj.pinv @ vec, 0.0, 1.0) - u_b
    base = {p.name: p.to_v(u_b[j] + du[j]) for j, p in enumerate(bps)}
    if res.failed is not None:
        failed = f"its replays failed at every screened point: {res.failed}"
        rmse, dbic = math.nan, math.inf
    else:
        failed = None
        rmse = rmse_of(pblocks)
        dbic, _ = stats.delta_bic(proj.base_rows, rows_of(pblocks), len(s.params))
    return replace(s, values=res.values, base=base, failed=failed, rmse=rmse, delta_bic=dbic,
                   evaluations=s.evaluations + res.n_evaluations,
                   seconds_per_evaluation=res.seconds / max(res.n_evaluations, 1))


def screen(problem: Problem, proj: Projection, name: str, form: Form, seed: int) -> Screen:
    """Mechanism ``name`` in ``form``, fitted from its grid of start points."""
    mps, off, dflt = cand.parameters(name, form)
    s = Screen(name=name, form=form, description=cand.description(name), params=tuple(mps),
               switch_off=off, defaults=dflt, values={}, base={}, delta_bic=math.inf,
               rmse=math.nan, failed=None, evaluations=0, seconds_per_evaluation=0.0)
    grid = cand.screening_grid(mps, defaults=dflt)
    res = fit(s.factory(problem), problem.evaluator, mps, grid[0], fixed=problem.base_values,
              multistart=len(grid), extra_starts=grid[1:], keep=1, budget=len(grid),
              seed=seed, project=proj)
    return _scored(problem, proj, s, res)


def refine(problem: Problem, proj: Projection, s: Screen, seed: int) -> Screen:
    """``s`` refined by least squares from its screened values."""
    res = fit(s.factory(problem), problem.evaluator, list(s.params), s.values,
              fixed=problem.base_values, budget=problem.settings.screen_budget, seed=seed,
              project=proj)
    return _scored(problem, proj, s, res)


def screen_all(problem: Problem, names: Sequence[str]) -> list[Screen]:
    """Every form of every mechanism of ``names``, best (lowest delta BIC) first."""
    cfg = problem.settings
    proj = projection(problem)
    jobs = [(name, form) for name in names for form in cand.forms(name)]
    out = [screen(problem, proj, name, form, cfg.seed + 101 + k)
           for k, (name, form) in enumerate(jobs)]
    # least-squares refinement of the best grid points: the mechanisms in contention only (the
    # others are neither refitted nor able to overtake them by a local step), every form of
    # them (one form's grid can miss where another's hits)
    ranked = sorted(range(len(out)), key=lambda i: out[i].delta_bic)
    chosen = {out[i].name for i in ranked[: cfg.screen_refine]} | set(problem.hinted)
    out = [refine(problem, proj, s, cfg.seed + 201 + i) if s.name in chosen else s
           for i, s in enumerate(out)]
    # a mechanism's forms stay separate candidates: the screen holds the base fixed, and a
    # wrong form can compensate the base's misfit there; the joint refit tells them apart
    out.sort(key=lambda s: s.delta_bic)
    return out
