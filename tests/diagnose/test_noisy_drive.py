"""Replays of recordings with noise on the driven channels (the generator's lab profile).

For every kind of benchmark case (the first of each mechanism and a control: a staged
oedometer from zero load with holds, a loop and small cycles, unloaded to almost zero; a
simple shear with its consolidation recorded; a second shear and an isotropic compression from
zero load; 1,000-2,300 rows each, noise on every channel), the truth's replay of the noisy
recording -- as the diagnosis replays it -- matches its replay of the noise-free twin within the
1 % noise level on every compared column. Driven as recorded (no denoising), the same replays
ratchet far off (a quarter of the range and more), so the comparison can fail.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import constitutive
from biomassfe.calibration.fit import default_columns
from biomassfe.diagnose.benchmark import case_specs
from biomassfe.diagnose.replayer import ElementReplayer
from biomassfe.diagnose.synthetic import make_case
from biomassfe.lab.replay import driving_paths, replay, without_seating

NOISE = 0.01
CASES = case_specs(1, 1)


def truth_model(case):
    start = constitutive.load_parameters(case.base_set, model="hypoplastic")
    base = dataclasses.replace(start, **{k: v for k, v in case.truth_base.items()
                                         if hasattr(start, k)})
    model = constitutive.model_class("hypoplastic")(base)
    if case.mechanism:
        from constitutive.extensions import extend

        model = extend(model, case.mechanism, **case.truth_extra)
    return model


def misfits(model, noisy, clean, **kw):
    """Per compared column: (RMS, max) of the noisy replay minus the clean one, of range."""
    rec = without_seating(noisy, None) if kw.get("denoise", True) else noisy
    sim = ElementReplayer().replay(model, rec) if not kw else replay(model, rec, **kw)
    twin = replay(model, clean, denoise=False)
    k = noisy.n - sim.n
    out = {}
    for c in default_columns(noisy):
        d = (sim.columns[c] - twin.columns[c][k:]) / float(np.ptp(clean.columns[c]))
        out[c] = (float(np.sqrt(np.mean(d * d))), float(np.abs(d).max()))
    return out


@pytest.fixture(scope="module", params=CASES, ids=lambda s: s[0] or "control")
def case(request):
    mech, seed, index = request.param[:3]
    c = make_case(mech, seed, index=index)
    return c, truth_model(c)


def test_lab_profile_recordings(case):
    c, _ = case
    assert len(c.recordings) == 4
    assert all(900 <= r.n <= 2400 for r in c.recordings)
    oed = c.recordings[0]
    assert oed.test == "oedometer" and len(oed.stage_controls()) >= 10
    # noise on the driven channels too: the prescribed axial stress is not smooth in a hold
    stages = np.asarray(oed.columns["stage"])
    hold = np.asarray(oed.columns["axial_stress_Pa"])[stages == 2]
    assert np.std(hold) > 0.003 * np.ptp(oed.columns["axial_stress_Pa"])
    # zero load at the start (a reading within the noise of zero) and almost zero at the end
    a = np.asarray(oed.columns["axial_stress_Pa"])
    assert abs(a[0]) < 0.05 * np.ptp(a) and a[-1] < 0.05 * np.ptp(a)


def test_noisy_drive_replays_like_its_noise_free_twin(case):
    c, model = case
    for noisy, clean in zip(c.recordings, c.clean, strict=True):
        for col, (rms, worst) in misfits(model, noisy, clean).items():
            assert rms <= NOISE, (c.name, noisy.path, col, rms)
            assert worst <= 3 * NOISE, (c.name, noisy.path, col, worst)


def test_driving_along_the_noise_ratchets(case):
    # the same replay driven along the recorded (noisy) values: the oedometer's holds, loop
    # and cycles ratchet the strain far beyond the noise
    c, model = case
    oed = misfits(model, c.recordings[0], c.clean[0], denoise=False)
    assert max(rms for rms, _ in oed.values()) > 5 * NOISE


def test_driving_paths_name_what_was_denoised(case):
    c, _ = case
    oed = c.recordings[0]
    paths = {p["column"]: p for p in driving_paths(oed)}
    n = len(oed.stage_controls())
    assert paths["axial_strain"]["stages"] == "1"
    stress = paths["axial_stress_Pa"]
    assert stress["stages"] == f"2-{n}" and stress["segments"] == n - 1
    assert stress["holds"] >= 3  # the three load holds
    # the noise estimate against the generator's 1 % of the range
    assert stress["noise"] == pytest.approx(0.01 * np.ptp(oed.columns["axial_stress_Pa"]),
                                            rel=0.3)


def test_calibration_subsample_follows_the_denoised_path(case):
    # calibrate fits a subsample: of the denoised copy, corners kept, so that its replay is
    # the full replay at those rows (a subsample of the noisy rows ratchets on the noise)
    from biomassfe.calibration.fit import fitting_rows, subsample

    c, model = case
    oed = without_seating(c.recordings[0])
    sub = fitting_rows(oed, 60)
    assert 60 <= sub.n < oed.n
    full = replay(model, oed)
    t_full = np.asarray(full.columns["time_s"])
    idx = np.searchsorted(t_full, np.asarray(sub.columns["time_s"]))
    assert np.array_equal(t_full[idx], sub.columns["time_s"])
    part = replay(model, sub)
    noisy_part = replay(model, subsample(oed, sub.n))
    err = max(np.abs(part.columns[col] - full.columns[col][idx]).max()
              / float(np.ptp(oed.columns[col])) for col in default_columns(oed))
    # the plain subsample of the noisy rows, for comparison
    t_n = np.searchsorted(t_full, np.asarray(noisy_part.columns["time_s"]))
    worst = max(np.abs(noisy_part.columns[col] - full.columns[col][t_n]).max()
                / float(np.ptp(oed.columns[col])) for col in default_columns(oed))
    # measured: 0.0009 at most, against 0.006-0.056 for the subsample of the noisy rows
    assert err < 0.002
    assert worst > max(3.0 * err, 0.005)


def test_fitting_rows_are_not_picked_by_the_noise(case):
    # the diagnosis fits at evenly spread rows plus the rows either side of the driven path's
    # corners. Read off the noisy channels, the "corners" were the 40 largest noise spikes:
    # two thirds of the fitting rows, the driven columns' noise there about twice its RMS.
    # With the denoised paths' corners, the noise at the fitting rows is the noise anywhere.
    from biomassfe.diagnose.fitting import corner_rows, fit_rows
    from biomassfe.lab.replay import denoised_copy

    c, _ = case
    for rec in c.recordings:
        r = without_seating(rec)
        den, corners = denoised_copy(r)
        rows = fit_rows(r, 60)
        even = np.unique(np.round(np.linspace(0, r.n - 1, 60)).astype(int))
        assert set(even) <= set(rows) and set(rows) - set(even) <= set(corners)
        for col in default_columns(r):
            dev = np.asarray(r.columns[col]) - np.asarray(den.columns[col])
            if np.count_nonzero(dev) < r.n // 2:
                continue  # a response column (not denoised; its start row may be set)
            spread = float(np.sqrt(np.mean(dev ** 2)))
            assert float(np.sqrt(np.mean(dev[rows] ** 2))) < 1.3 * spread, (r.test, col)
            # the rows the noisy channels call corners, for comparison
            spikes = corner_rows(r)
            assert float(np.sqrt(np.mean(dev[spikes] ** 2))) > 1.5 * spread, (r.test, col)


def test_recordings_replayed_whole_are_compared_at_more_rows(case):
    # their replay is the cost, not the rows it is compared at: a calibration compared at 60
    # rows of a 2,000-row shear can leave a structured void-ratio misfit that makes a control
    # `unexplained`; at 150 rows it does not
    from biomassfe.diagnose.fitting import Evaluator

    c, _ = case
    recs = [without_seating(r) for r in c.recordings]
    ev = Evaluator(recs, max_rows=60, whole_rows=150)
    ev60 = Evaluator(recs, max_rows=60)
    assert any(ev.whole)
    for rows, rows60, whole, r in zip(ev.rows, ev60.rows, ev.whole, recs, strict=True):
        if whole:
            even = np.unique(np.round(np.linspace(0, r.n - 1, 150)).astype(int))
            assert set(even) <= set(rows) and len(rows) > len(rows60)
        else:
            assert list(rows) == list(rows60)
