"""What every stage of the diagnosis reads: the frozen :class:`Problem` and its :class:`Settings`.

The diagnosis (:func:`biomassfe.diagnose.pipeline.diagnose`) calibrates the base model, then
hands one :class:`Problem` to its stages, each a function returning a frozen result:
:func:`~biomassfe.diagnose.screening.screen_all` (a
:class:`~biomassfe.diagnose.screening.Screen` per mechanism and form),
:func:`~biomassfe.diagnose.refitting.refit` (a :class:`~biomassfe.diagnose.refitting.Refit`),
:func:`~biomassfe.diagnose.heldout.validate` (a :class:`~biomassfe.diagnose.heldout.Heldout`)
and :func:`~biomassfe.diagnose.decision.decide` (a
:class:`~biomassfe.diagnose.decision.Decision`). The wall-clock budget is the problem's
:class:`Clock`.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from biomassfe.calibration.core import Param

from .fitting import Evaluator, FitOutcome, ModelFactory
from .locate import Window


@dataclass(frozen=True, kw_only=True)
class Settings:
    """Budgets and thresholds of the diagnosis (evaluations = replays of the whole set).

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

    max_rows: int | None = 60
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


def time_budget(cfg: Settings, recordings: Sequence) -> float:
    """The refits' time budget for ``recordings`` (:class:`Settings`)."""
    if cfg.time_budget_s is not None:
        return float(cfg.time_budget_s)
    rows = sum(r.n for r in recordings)
    return max(BUDGET_MIN_S, BUDGET_PER_1000_ROWS_S * rows / 1000.0)


@dataclass(frozen=True, kw_only=True)
class Clock:
    """The diagnosis's wall-clock budget: ``budget_s`` seconds from ``start``
    (``time.perf_counter``)."""

    start: float
    budget_s: float

    def left_s(self) -> float:
        return self.budget_s - (time.perf_counter() - self.start)

    def spent(self) -> bool:
        return time.perf_counter() - self.start > self.budget_s


@dataclass(frozen=True, kw_only=True)
class Problem:
    """The calibrated base model against the recordings, and the rules of the diagnosis.

    ``start``: the parameter set the calibration started from, ``start_values`` its values of
    the calibrated parameters ``base_params``; ``base_values``, ``base_fit`` (on the fitting
    rows) and ``base_full`` (residual blocks on all rows) the calibrated base model. ``noise``:
    per recording the noise standard deviation of each compared column (normalised), None
    before it is estimated. ``mismatch``: the located windows; ``hinted``: the mechanisms the
    signatures of the mismatch point to. ``progress`` is told each step in a line of text.
    """

    model: str
    start: object
    evaluator: Evaluator
    base_params: Sequence[Param]
    start_values: Mapping[str, float]
    base_values: Mapping[str, float]
    base_fit: FitOutcome
    base_full: Sequence[np.ndarray]
    noise: Sequence[Sequence[float]] | None
    mismatch: Sequence[Window] = ()
    hinted: Sequence[str] = ()
    settings: Settings
    clock: Clock
    progress: Callable[[str], None] = lambda s: None

    def factory(self, mechanism: str | None = None, names: Sequence[str] = (),
                fixed: Mapping[str, float] | None = None) -> ModelFactory:
        """The model factory of the base (``mechanism`` None) or the base with ``mechanism``,
        whose parameters ``names`` are fitted and ``fixed`` are not."""
        if mechanism is None:
            return ModelFactory(self.model, self.start)
        return ModelFactory(self.model, self.start, mechanism=mechanism,
                            mechanism_names=list(names), mechanism_fixed=dict(fixed or {}))


def build(factory, values):
    """``factory(values)``, or None for an invalid combination (a failed replay)."""
    try:
        return factory(values)
    except Exception:  # noqa: BLE001 - an invalid combination: reported as a failed replay
        return None


def rows_of(blocks: Sequence[np.ndarray]) -> list[np.ndarray]:
    """The residual blocks as a flat list of rows (recording x column)."""
    return [row for b in blocks for row in b]


def noise_weighted(sigmas, blocks, masks=None) -> float:
    """The noise floor of :func:`ssr_weighted`: mean over (recording, column) of sigma^2."""
    vals = []
    for i, b in enumerate(blocks):
        if masks is not None and not masks[i].any():
            continue
        vals.extend(np.square(sigmas[i][: b.shape[0]]))
    return float(np.mean(vals)) if vals else 0.0


def ssr_weighted(blocks, masks=None) -> float:
    """Mean over (recording, column) of the mean squared residual (the fit's cost x 2)."""
    vals = []
    for i, b in enumerate(blocks):
        bb = b if masks is None else b[:, masks[i]]
        if bb.shape[1] == 0:
            continue
        vals.extend(np.mean(bb * bb, axis=1))
    return float(np.mean(vals)) if vals else math.nan


def evaluations_left(problem: Problem, seconds_per_evaluation: float, n_params: int) -> float:
    """Evaluations at ``seconds_per_evaluation`` that fit into what is left of the time
    budget, less those of the standard errors that follow an acceptance (a Jacobian: one
    evaluation per base and mechanism parameter (``n_params``) and one at the fit)."""
    return (problem.clock.left_s() / max(seconds_per_evaluation, 1e-3)
            - (len(problem.base_params) + n_params + 1))
