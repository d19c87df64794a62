"""Denoised driving paths (:mod:`biomassfe.lab.denoise`): corners, holds, noise-free input."""

from __future__ import annotations

import numpy as np
import pytest

from biomassfe.lab.denoise import denoise_path

T = np.arange(1500.0) * 10.0
#: a stress program: ramp, hold, unload, reload, hold, unload (Pa against s)
CORNERS = [(0, 0.0), (2000, 50e3), (5000, 50e3), (6500, 12e3), (10000, 75e3), (12000, 75e3),
           (15000, 1e3)]
NOISE = 750.0


def program():
    kt, kv = zip(*CORNERS, strict=True)
    return np.interp(T, kt, kv)


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_corners_holds_and_error_of_a_noisy_stress_program(seed):
    clean = program()
    noisy = clean + np.random.default_rng(seed).normal(0.0, NOISE, T.size)
    d = denoise_path(noisy, T)
    assert d.applied and d.segments == 6 and d.holds == 2
    # the noise estimate, and the corners within two rows of the program's
    assert d.noise == pytest.approx(NOISE, rel=0.15)
    for got, want in zip(d.corners, [c[0] for c in CORNERS[1:-1]], strict=True):
        assert abs(got - want) <= 20.0
    # the path is far nearer the program than the recording is (RMS: noise/5 or better)
    assert np.sqrt(np.mean((d.values - clean) ** 2)) < NOISE / 5
    assert d.rms == pytest.approx(NOISE, rel=0.15)
    # holds are exactly constant: not one reversal to ratchet on
    for a, b in ((2100, 4900), (10100, 11900)):
        inside = d.values[(T > a) & (T < b)]
        assert np.ptp(inside) == 0.0


def test_noise_free_and_quantised_paths_are_left_as_recorded():
    clean = program()
    d = denoise_path(clean, T)
    assert not d.applied and np.array_equal(d.values, clean)
    ten_digits = np.array([float(f"{v:.10g}") for v in clean + 1e-3 * np.sin(T)])
    assert not denoise_path(ten_digits, T).applied


def test_monotonic_path_without_times_is_left_as_recorded():
    # a digitised curve: rows unevenly spaced along a monotonic path, no times
    rng = np.random.default_rng(4)
    v = np.cumsum(rng.uniform(0.0, 1e-3, 400))
    d = denoise_path(v)
    assert not d.applied and "monotonic" in d.reason
    # with times, the same scatter is noise about a constant rate
    assert denoise_path(v, np.arange(400.0)).applied


def test_stage_breaks_put_corners_at_the_last_row_of_each_stage():
    t = np.arange(300.0)
    clean = np.interp(t, [0, 100, 120, 140, 160, 180, 299], [0, 10, 9, 10, 9, 10, 30])
    noisy = clean + np.random.default_rng(0).normal(0.0, 0.15, t.size)
    d = denoise_path(noisy, t, breaks=(101, 121, 141, 161, 181))
    assert d.corners == (100.0, 120.0, 140.0, 160.0, 180.0)
    assert np.abs(d.values - clean).max() < 0.1
    # a short stage (fewer rows than a segment needs) is one straight segment
    d = denoise_path(noisy, t, breaks=(101, 102, 121))
    assert d.applied and 101.0 in d.corners


def test_too_few_rows_and_bad_input():
    assert not denoise_path(np.array([0.0, 1.0, 0.5]), np.arange(3.0)).applied
    with pytest.raises(ValueError, match="one length"):
        denoise_path(np.zeros(30), np.arange(29.0))
    d = denoise_path(np.r_[np.zeros(29), np.nan], np.arange(30.0))
    assert not d.applied and "non-finite" in d.reason
