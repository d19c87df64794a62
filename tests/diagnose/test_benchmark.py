"""The benchmark's bookkeeping and its truth models (biomassfe.diagnose.benchmark/variants).

Scoring is checked on hand-made results (exact counts); the differently written mechanisms of
``--variants`` must reduce to the base model when switched off (bit for bit, as the plugin
contract asks of every extension) and change the response when on.
"""

from __future__ import annotations

import numpy as np
import pytest

import constitutive
from biomassfe.diagnose.benchmark import case_specs, format_summary, summarise
from biomassfe.diagnose.variants import VARIANTS
from biomassfe.lab import programs
from biomassfe.lab.output import run_program

BASE = constitutive.get("hypoplastic", "pine-as-ground")


def _r(truth, verdict, before=0.02, after=0.01):
    return {"truth": truth, "verdict": verdict, "rmse_before": before, "rmse_after": after,
            "model_error_before": before, "model_error_after": after / 2, "seconds": 1.0,
            "localisation_precision": 0.5, "localisation_recall": 0.4}


def test_summary_counts():
    res = [_r("creep", "creep"), _r("creep", "unexplained", after=0.02), _r("cohesion",
           "cohesion"), _r("none", "none"), _r("none", "creep")]
    s = summarise(res, ("creep", "cohesion"))
    assert s["confusion"]["creep"]["creep"] == 1 and s["confusion"]["creep"]["unexplained"] == 1
    assert s["recovery"] == pytest.approx(2 / 3)
    assert s["false_alarms"] == pytest.approx(0.5)
    assert s["median_rmse_reduction"] == pytest.approx(0.5)
    text = format_summary(s)
    assert "confusion matrix" in text and "67 %" in text


def test_case_specs_are_seeded_and_distinct():
    a = case_specs(2, 2, seed=5)
    assert a == case_specs(2, 2, seed=5)
    assert len({s[1] for s in a}) == len(a)
    assert sum(s[0] is None for s in a) == 2


@pytest.mark.parametrize("name", list(VARIANTS))
def test_variants_switch_off_to_the_base(name):
    cls, draws = VARIANTS[name]
    off = {"creep": {"B": 0.0}, "cohesion": {"c_0": 0.0}, "rate_dependence": {"mu_v": 0.0},
           "small_strain_stiffness": {"m": 1.0}}[name]
    p = programs.oedometer((20e3, 5e3), e0=1.2, hold_s=(300.0, 0.0),
                           stress_rate_Pa_per_s=40.0, row_interval_s=30.0)
    base = run_program(BASE, p)
    a = run_program(cls(BASE, **off), p)
    for c in ("void_ratio", "radial_stress_Pa"):
        np.testing.assert_array_equal(a.columns[c], base.columns[c])
    on = {k: (lo * hi) ** 0.5 if kind == "log" else 0.5 * (lo + hi)
          for k, (kind, lo, hi) in draws.items()}
    b = run_program(cls(BASE, **on), p)
    assert np.max(np.abs(b.columns["void_ratio"] - base.columns["void_ratio"])) > 1e-4 or \
        np.max(np.abs(b.columns["radial_stress_Pa"] - base.columns["radial_stress_Pa"])) > 1.0
