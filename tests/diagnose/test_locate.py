"""Activity windows read from a recording (biomassfe.diagnose.locate).

Recordings from the element lab: a stress-controlled oedometer of pine (pine-as-ground, thesis
sec. 2.3) with a load hold and an unload-reload loop, and a drained triaxial test of dense
Karlsruhe fine sand (kfs-published) with a peak. The labels are exact facts of the loading
program, so they are asserted exactly; shares are fractions of a whole and must sum to 1.
"""

from __future__ import annotations

import numpy as np
import pytest

import constitutive
from biomassfe.diagnose import locate
from biomassfe.lab import programs
from biomassfe.lab.output import run_program

MODEL = constitutive.get("hypoplastic", "pine-as-ground")


@pytest.fixture(scope="module")
def oedometer():
    p = programs.oedometer((20e3, 5e3, 40e3), e0=1.2, hold_s=(600.0, 0.0, 0.0),
                           stress_rate_Pa_per_s=20.0, row_interval_s=40.0)
    return run_program(MODEL, p)


def test_oedometer_activities(oedometer):
    rec = oedometer
    acts = locate.activities(rec)
    t = rec.columns["time_s"]
    s = rec.columns["axial_stress_Pa"]
    # the hold: 20 kPa held from t = 1000 s for 600 s
    hold = np.array([a == "hold" for a in acts])
    assert hold.any()
    assert np.all(np.abs(s[hold] - 20e3) < 1.0)
    assert t[hold].min() > 999.0 and t[hold].max() <= 1600.0 + 1e-6
    # after the hold the stress reverses: the first quarter of the unloading is a reversal
    i = int(np.flatnonzero(hold)[-1]) + 1
    assert acts[i] == "reversal"
    assert "unloading" in acts and "reloading" in acts and "loading" in acts
    # reloading below the earlier maximum, loading beyond it
    for a, v in zip(acts, s, strict=True):
        if a == "reloading":
            assert v < 20e3 + 1.0
    segs = locate.segments(rec)
    assert segs[0][0] == 0 and segs[-1][1] == rec.n - 1
    assert all(b[0] == a[1] + 1 for a, b in zip(segs[:-1], segs[1:], strict=True))
    assert any("low stress" in tags for *_, tags in segs)


def test_triaxial_phases():
    # dense Karlsruhe fine sand: a peak, then softening towards the critical state
    kfs = constitutive.get("hypoplastic", "kfs-published")
    rec = run_program(kfs, programs.triaxial_compression(100e3, 0.25, e0=0.70,
                                                         rows_per_stage=80))
    acts = locate.activities(rec)
    q = rec.columns["deviator_stress_Pa"]
    k = int(np.argmax(q))
    assert acts[0] == "start"
    assert acts[k] == "pre-peak"
    assert acts[-1] == "large strain"
    assert "post-peak" in acts


def test_window_shares(oedometer):
    rec = oedometer
    rng = np.random.default_rng(1)
    block = rng.normal(0.0, 0.01, (2, rec.n))
    hold = np.array([a == "hold" for a in locate.activities(rec)])
    block[0, hold] += 0.05  # the misfit lives in the hold
    ws = locate.locate([rec], [block], [[0.01, 0.01]], ["oed.csv"])
    assert abs(sum(w.share for w in ws) - 1.0) < 1e-9
    top = locate.main_windows(ws)
    assert top[0].activity == "hold" and top[0].share > 0.8
    assert top[0].axis == "time_s" and top[0].file == "oed.csv"
