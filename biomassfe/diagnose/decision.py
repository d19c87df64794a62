"""The decision: which screened candidates are refitted, and which one, if any, is accepted.

Refitted are the competitive candidates (negative screening delta BIC within a factor 2 of the
best one's, at most ``refit_top``) and a mechanism a signature points to. If none of them
passes, the next candidates with a screening delta BIC <= ``delta_bic_max`` are tried in turn
(still at most ``refit_top`` refits in all), while the time budget lasts; the first
:data:`~biomassfe.diagnose.problem.MIN_REFITS` refits run whatever the budget. Accepted is the
best refitted candidate whose delta BIC <= ``delta_bic_max``, which lowers the normalised RMSE
by ``rmse_gain_min`` of its excess over the noise floor, removes ``local_gain_min`` of the
misfit beyond noise where the mismatch lives, and passes the held-out check
(:mod:`.heldout`) with a gain >= ``heldout_gain_min``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from dataclasses import dataclass, field, replace

import numpy as np

from biomassfe.calibration.core import Param

from .fitting import rmse_of
from .heldout import Heldout, validate
from .locate import row_energy
from .problem import MIN_REFITS, Problem
from .refitting import Refit, refit, standard_errors
from .screening import Screen


@dataclass(frozen=True, kw_only=True)
class Candidate:
    """One screened candidate and what became of it: its refit (None: not refitted), the
    checks it went through (``rmse_gain``, ``local_gain``, ``heldout``; NaN / None where it
    did not get that far), whether it was accepted and the standard errors of an accepted
    one's parameters (``stderr_failed``: why they are NaN)."""

    screen: Screen
    refit: Refit | None = None
    rmse_gain: float = math.nan
    local_gain: float = math.nan
    heldout: Heldout | None = None
    accepted: bool = False
    stderr: Mapping[str, float] = field(default_factory=dict)
    stderr_failed: str | None = None

    @property
    def name(self) -> str:
        return self.screen.name

    @property
    def description(self) -> str:
        return self.screen.description

    @property
    def form_label(self) -> str:
        return self.screen.form.label

    @property
    def params(self) -> tuple[Param, ...]:
        return self.screen.params

    @property
    def fixed(self) -> dict[str, float]:
        return self.screen.fixed

    @property
    def refitted(self) -> bool:
        return self.refit is not None

    @property
    def screen_delta_bic(self) -> float:
        return self.screen.delta_bic

    @property
    def delta_bic(self) -> float:
        """The refit's delta BIC on all rows (inf: not refitted)."""
        return self.refit.delta_bic if self.refit is not None else math.inf

    @property
    def rmse(self) -> float:
        return self.refit.rmse if self.refit is not None else math.nan

    @property
    def values(self) -> Mapping[str, float]:
        return self.refit.values if self.refit is not None else {}

    @property
    def base_values(self) -> Mapping[str, float]:
        return self.refit.base_values if self.refit is not None else {}

    @property
    def full_blocks(self) -> list[np.ndarray] | None:
        return self.refit.full_blocks if self.refit is not None else None

    @property
    def failed(self) -> str | None:
        """Why the candidate's replays failed (its held-out check's, its refit's or its
        screen's), else None: a failed candidate has no misfit and is never accepted."""
        if self.heldout is not None and self.heldout.failed is not None:
            return f"held-out check ({self.heldout.kind}): {self.heldout.failed}"
        if self.refit is not None:
            return self.refit.failed
        return self.screen.failed

    def as_dict(self) -> dict:
        dbic = self.delta_bic if self.refitted else self.screen_delta_bic
        rm = self.rmse if self.refitted else self.screen.rmse
        vals = {**self.screen.form.fixed,
                **(self.values if self.refitted else self.screen.values)}
        return {"name": self.name, "delta_bic": _num(dbic), "rmse": _num(rm),
                "parameters": {k: float(v) for k, v in vals.items()},
                "form": self.form_label,
                "stderr": {k: _num(v) for k, v in self.stderr.items()},
                "stage": "refit" if self.refitted else "screen",
                "screen_delta_bic": _num(self.screen_delta_bic),
                "heldout": None if self.heldout is None else self.heldout.as_dict(),
                "accepted": self.accepted,
                "local_gain": _num(self.local_gain), "rmse_gain": _num(self.rmse_gain),
                "failed": self.failed, "stderr_failed": self.stderr_failed,
                "description": self.description}


def _num(v) -> float | None:
    v = float(v)
    return v if math.isfinite(v) else None


@dataclass(frozen=True, kw_only=True)
class Decision:
    """Every candidate (in screening order) and the accepted one (None: none passed).

    ``budget_reached``: a refit was skipped because the time budget was spent;
    ``stderr_s``: the seconds the accepted candidate's standard errors took.
    """

    candidates: tuple[Candidate, ...]
    accepted: Candidate | None
    budget_reached: bool = False
    stderr_s: float | None = None


def rmse_gain(problem: Problem, r: Refit) -> float:
    """Share of the calibrated base's RMSE above the noise floor (the RMSE white noise of the
    estimated level would give) that the refit removes."""
    base = rmse_of(problem.base_full)
    if problem.noise is None:
        return 1.0
    floor = float(np.mean([np.mean(s) for s in problem.noise]))
    excess = base - floor
    if excess <= 0:
        return 1.0
    return (base - r.rmse) / excess


def local_gain(problem: Problem, r: Refit) -> float:
    """Share of the base model's excess residual energy in the located mismatch windows that
    the refit removes (1: all of it; a candidate that improves elsewhere scores low)."""
    sigmas = problem.noise
    if not problem.mismatch or sigmas is None:
        return 1.0
    e_b = e_c = 0.0
    for w in problem.mismatch:
        k = w.recording
        a, b = w.rows
        e_b += float(row_energy(problem.base_full[k], sigmas[k])[a:b + 1].sum())
        e_c += float(row_energy(r.full_blocks[k], sigmas[k])[a:b + 1].sum())
    return 1.0 - e_c / e_b if e_b > 0 else 0.0


def judge(problem: Problem, r: Refit) -> Candidate:
    """``r`` through the checks of acceptance in turn (module docstring), up to the first it
    fails; ``accepted`` when it passes them all (its standard errors not yet computed)."""
    cfg, say, c = problem.settings, problem.progress, Candidate(screen=r.screen, refit=r)
    c = replace(c, rmse_gain=rmse_gain(problem, r))
    if c.rmse_gain < cfg.rmse_gain_min:
        say(f"{c.name} removes only {100 * c.rmse_gain:.0f} % of the RMSE beyond noise: "
            "no real gain")
        return c
    c = replace(c, local_gain=local_gain(problem, r))
    if c.local_gain < cfg.local_gain_min:
        say(f"{c.name} removes only {100 * c.local_gain:.0f} % of the misfit where the "
            "mismatch lives: not its explanation")
        return c
    ho = validate(problem, r)
    c = replace(c, heldout=ho)
    if ho.failed is not None:
        # a held-out check built on a failed replay is no evidence either way
        say(f"held-out check of {c.name} failed: {ho.failed}")
        return c
    say(f"held-out check of {c.name}: removes {100 * ho.gain:+.0f} % of the held-out misfit "
        f"beyond noise ({ho.kind})")
    return replace(c, accepted=ho.gain >= cfg.heldout_gain_min)


def decide(problem: Problem, screens: list[Screen]) -> Decision:
    """Refit and judge the screened candidates ``screens`` (best first) as the module
    docstring says."""
    cfg, say = problem.settings, problem.progress
    order = [s for s in screens if s.delta_bic < 0]
    # a mechanism a signature points to is refitted even if the linearised screen missed it
    # (its effect may need a large, nonlinear change of the base parameters)
    extra = [s for s in screens if s.name in problem.hinted and s not in order
             and s.failed is None]
    # what became of each screen (keyed by identity: a screen holds dicts, which do not hash)
    out = {id(s): Candidate(screen=s) for s in screens}

    def result(accepted=None, budget_reached=False, stderr_s=None) -> Decision:
        return Decision(candidates=tuple(out[id(s)] for s in screens), accepted=accepted,
                        budget_reached=budget_reached, stderr_s=stderr_s)

    if not order and not extra:
        return result()
    top = order[0].delta_bic if order else 0.0
    first = [s for s in order if s.delta_bic <= 0.5 * top][: cfg.refit_top]
    first += [s for s in extra if len(first) < cfg.refit_top]
    rest = [s for s in order if s not in first and s.delta_bic <= cfg.delta_bic_max]
    done: list[Refit] = []
    budget_reached = False

    def refit_all(group: list[Screen]) -> None:
        nonlocal budget_reached
        for s in group:
            if len(done) >= cfg.refit_top:
                return
            if len(done) >= MIN_REFITS and problem.clock.spent():
                budget_reached = True
                say(f"time budget of {problem.clock.budget_s:g} s reached: {s.name} not "
                    "refitted")
                return
            r = refit(problem, s, len(done))
            done.append(r)
            out[id(s)] = Candidate(screen=s, refit=r)
            say(f"refitted {r.name}: delta BIC {r.delta_bic:+.0f}, RMSE {r.rmse:.4f} "
                f"({r.evaluations} evaluations)")

    def judge_all(group: list[Refit]) -> Candidate | None:
        for r in sorted(group, key=lambda r: r.delta_bic):
            if r.failed is not None or not r.delta_bic <= cfg.delta_bic_max:
                continue
            c = judge(problem, r)
            out[id(r.screen)] = c
            if c.accepted:
                return c
        return None

    refit_all(first)
    got = judge_all(done)
    if got is None:
        for s in rest:
            if len(done) >= cfg.refit_top or budget_reached:
                break
            n = len(done)
            refit_all([s])
            if len(done) == n:
                break
            got = judge_all([done[-1]])
            if got is not None:
                break
    if got is None:
        return result(budget_reached=budget_reached)
    t_se = time.perf_counter()
    stderr, why = standard_errors(problem, got.refit)
    if why is not None:
        say(f"no standard errors of {got.name}: {why}")
    got = replace(got, stderr=stderr, stderr_failed=why)
    out[id(got.screen)] = got
    return result(got, budget_reached, time.perf_counter() - t_se)
