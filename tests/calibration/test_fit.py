"""Round trips of the simulation-based fits: synthesise recordings through the lab with known
parameters, perturb the start, fit, and recover the parameters (thesis sec. 2.3.3 workflow).

Synthetic data: Karlsruhe fine sand (``kfs-published``), one loose oedometer to 20 MPa, drained
triaxial compression at 100/200/300 kPa at three densities, one simple shear at 100 kPa, each
through :func:`biomassfe.lab.output.run_program`, with seeded Gaussian noise of 0.5 % of each
compared column's range. Tolerances (why): phi_c 0.3 deg, alpha 0.02, beta 0.2 (each set by
the peak, critical and stiffness responses directly, standard errors ~0.05 deg / 0.002 /
0.05); h_s 10 % and n 0.03 (h_s and n are correlated at -0.98 over the tested pressures —
only the compression curve's combination is sharp — standard errors ~4 % and 0.005);
and every error within 4 standard errors, so the reported uncertainties are honest.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

import constitutive
from biomassfe.calibration.core import PENALTY
from biomassfe.calibration.fit import (
    default_columns,
    fit_beta_oedometer,
    fit_parameters,
    rmse,
    subsample,
)
from biomassfe.lab import programs
from biomassfe.lab.output import run_program

TRUE = constitutive.get("hypoplastic", "kfs-published")


def _noisy(rec, rng, level):
    cols = dict(rec.columns)
    for c in default_columns(rec):
        cols[c] = cols[c] + rng.normal(0.0, level * np.ptp(cols[c]), cols[c].shape)
    return rec.copy(columns=cols)


@pytest.fixture(scope="module")
def synthetic():
    progs = [
        programs.oedometer((20e6,), e0=1.0, rows_per_stage=30, max_stress_step=0.1),
        programs.triaxial_compression(100e3, 0.2, e0=0.72, rows_per_stage=40,
                                      max_strain_step=2.5e-3),
        programs.triaxial_compression(300e3, 0.2, e0=0.80, rows_per_stage=40,
                                      max_strain_step=2.5e-3),
        programs.triaxial_compression(200e3, 0.2, e0=0.90, rows_per_stage=40,
                                      max_strain_step=2.5e-3),
        programs.simple_shear(100e3, 0.4, e0=0.85, rows_per_stage=40, max_strain_step=5e-3),
    ]
    rng = np.random.default_rng(20160739)
    clean = [run_program(TRUE, p) for p in progs]
    return clean, [_noisy(r, rng, 0.005) for r in clean]


def test_round_trip_recovers_parameters(synthetic):
    _, noisy = synthetic
    start = dataclasses.replace(TRUE.params, phi_c=30.0, h_s=2000e6, n=0.34, alpha=0.25,
                                beta=1.5)
    free = ["phi_c", "h_s", "n", "alpha", "beta"]
    res = fit_parameters("hypoplastic", noisy, start, free=free, max_rows=20, seed=3)
    assert res.rmse_start > 0.15
    assert res.rmse < 0.006  # the noise floor is ~0.005 (0.5 % of the range, rms)
    assert all(v < 0.008 for v in res.rmse_per_recording)
    tol = {"phi_c": 0.3, "alpha": 0.02, "beta": 0.2, "n": 0.03}
    for name, t in tol.items():
        assert res.values[name] == pytest.approx(getattr(TRUE.params, name), abs=t), name
    assert res.values["h_s"] == pytest.approx(TRUE.params.h_s, rel=0.10)
    for name in free:
        err = abs(res.values[name] - getattr(TRUE.params, name))
        assert err < 4.0 * res.stderr[name] + 1e-12, (name, err, res.stderr[name])
    # the correlated pair: h_s and n trade off along the compression curve
    i, j = free.index("h_s"), free.index("n")
    assert res.correlation[i, j] < -0.8
    assert res.n_evaluations == len(res.history)
    assert [len(c) for c in res.rmse_per_column] == [len(c) for c in res.columns]
    assert res.params.phi_c == res.values["phi_c"]
    summary = res.summary()
    assert summary["fitted"]["beta"] == res.values["beta"]


def test_beta_from_oedometer_density_evolution(synthetic):
    # thesis Fig. 2.4: beta by least squares on the density evolution, others fixed
    clean, _ = synthetic
    start = dataclasses.replace(TRUE.params, beta=1.0)
    fit = fit_beta_oedometer([clean[0]], start, bounds=(0.5, 4.0))
    assert fit.value == pytest.approx(2.5, abs=0.05)
    assert fit.rmse < 2e-3


def test_failed_simulations_are_backed_off_and_not_reported(synthetic, monkeypatch):
    clean, _ = synthetic
    recs = [subsample(r, 10) for r in clean[1:3]]
    # an invalid combination (e_c0 above e_i0 = 1.212) is scored, not raised: seed 5 puts one
    # of the multi-starts there; the best run still finds the true e_c0
    res = fit_parameters("hypoplastic", recs, "kfs-published", free=["e_c0"],
                         bounds={"e_c0": (1.0, 1.5)}, max_rows=None, max_nfev=6, multistart=3,
                         spread=1.0, seed=5)
    assert any(s["start"]["e_c0"] > 1.212 for s in res.starts)
    failed = [h for h in res.history if "failed" in h]
    assert failed and all(h["rmse"] is None for h in failed)
    assert "invalid parameter combination" in failed[0]["failed"]
    assert PENALTY not in [h["rmse"] for h in res.history]
    assert math.isfinite(res.rmse) and res.values["e_c0"] == pytest.approx(1.054, abs=0.01)
    # a lab failure in one recording: that recording (and the set) has no RMSE, and says why
    from biomassfe.lab import replay as lab_replay

    real = lab_replay.replay

    def flaky(model, rec, **kw):
        if rec is recs[1]:
            raise lab_replay.ConvergenceError("simulated failure")
        return real(model, rec, **kw)

    monkeypatch.setattr(lab_replay, "replay", flaky)
    why: list = []
    total, per = rmse(TRUE, recs, failures=why)
    assert per[1] is None and per[0] < 0.05 and total is None
    assert why[0] is None and why[1] == "recording 2: simulated failure"


def test_multistart_is_seeded(synthetic):
    clean, _ = synthetic
    recs = [subsample(clean[1], 12)]
    kw = dict(free=["phi_c"], max_rows=None, multistart=3, max_nfev=4)
    a = fit_parameters("hypoplastic", recs, "kfs-published", seed=11, **kw)
    b = fit_parameters("hypoplastic", recs, "kfs-published", seed=11, **kw)
    assert [s["start"] for s in a.starts] == [s["start"] for s in b.starts]
    assert len(a.starts) == 3 and a.starts[0]["start"]["phi_c"] == pytest.approx(33.1)
    assert a.values["phi_c"] == pytest.approx(33.1, abs=0.05)
