"""The thesis's design equations (biomassfe.scenarios.design): Eq. 4.2 / 4.5, its fit, and the two
methods for the critical outlet width. Each test states its source and tolerance."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from biomassfe.scenarios import design as D

PINE = dict(L=0.4, mu_deg=30.0, phi_c_deg=47.3, rho_p=430.0, d50=1.0e-3)


def test_throughput_eq_4_5_pine_60_mm():
    # Eq. 4.5 by hand: 0.31 * 430 * sqrt(9.81) * (0.4 - 2.5e-3) * (0.06 - 2.5e-3)^1.5
    #                  * tan(30 deg)^-0.55 * tan(47.3 deg)^-0.43 = 2.99 kg/s (sec. 2.5.2: ~3 kg/s)
    by_hand = (0.31 * 430.0 * 9.81 ** 0.5 * 0.3975 * 0.0575 ** 1.5
               * math.tan(math.pi / 6) ** -0.55 * math.tan(math.radians(47.3)) ** -0.43)
    assert by_hand == pytest.approx(2.99, rel=0.005)
    q = D.throughput(0.06, **PINE)
    assert isinstance(q, float)
    assert q == pytest.approx(by_hand, rel=1e-12)
    assert q == pytest.approx(2.99, rel=0.005)


def test_throughput_vectorised_and_scaling():
    W = np.array([0.03, 0.06, 0.09])
    q = D.throughput(W, **PINE)
    assert q.shape == (3,)
    # (W - k d50)^1.5 scaling at fixed everything else
    assert q[2] / q[1] == pytest.approx((0.0875 / 0.0575) ** 1.5, rel=1e-12)
    mu = np.array([24.4, 30.0, 36.0])
    q_mu = D.throughput(0.06, L=0.4, mu_deg=mu, phi_c_deg=47.3, rho_p=430.0, d50=1e-3)
    assert np.all(np.diff(q_mu) < 0)  # slender hoppers discharge faster (sec. 4.3.3)


def test_throughput_refuses_outlet_within_particle_size():
    with pytest.raises(ValueError, match="W - k\\*d50"):
        D.throughput(0.002, **PINE)
    with pytest.raises(ValueError, match="L - k\\*d50"):
        D.throughput(0.06, L=0.002, mu_deg=30, phi_c_deg=47.3, rho_p=430, d50=1e-3)
    with pytest.raises(ValueError, match="mu_deg"):
        D.throughput(0.06, L=0.4, mu_deg=90, phi_c_deg=47.3, rho_p=430, d50=1e-3)


def grid_points(a=0.25, b=-0.7, c=-0.3, k=2.5, phis=(30.0, 40.0, 47.3)):
    pts = []
    for mu, W, phi in itertools.product((20.0, 24.4, 30.0, 36.0), (0.03, 0.05, 0.07), phis):
        q = D.throughput(W, L=0.4, mu_deg=mu, phi_c_deg=phi, rho_p=430.0, d50=1e-3, a=a, b=b,
                         c=c, k=k)
        pts.append(dict(W=W, L=0.4, mu_deg=mu, phi_c_deg=phi, rho_p=430.0, d50=1e-3, q=q))
    return pts


@pytest.mark.parametrize("loss", ["log", "linear"])
def test_fit_throughput_recovers_coefficients(loss):
    # noiseless points made with a = 0.25, b = -0.7, c = -0.3 (not Eq. 4.5's): recovered to 1 %
    fit = D.fit_throughput(grid_points(), loss=loss)
    assert fit.a == pytest.approx(0.25, rel=0.01)
    assert fit.b == pytest.approx(-0.7, rel=0.01)
    assert fit.c == pytest.approx(-0.3, rel=0.01)
    assert fit.rmse < 1e-8 and fit.mape < 1e-6 and fit.r2 == pytest.approx(1.0, abs=1e-12)
    assert fit.n == 36 and fit.fitted == ("a", "b", "c")
    assert fit.a_stderr < 1e-6


def test_fit_throughput_structured_array_and_noise():
    # 5 % multiplicative noise (seeded): coefficients within a few standard errors, MAPE ~ 4 %
    rng = np.random.default_rng(12)
    pts = grid_points()
    fields = ("W", "L", "mu_deg", "phi_c_deg", "rho_p", "d50", "q")
    arr = np.array([tuple(p[f] for f in fields) for p in pts], dtype=[(f, float) for f in fields])
    arr["q"] *= np.exp(rng.normal(0.0, 0.05, arr.size))
    fit = D.fit_throughput(arr)
    for name, true in (("b", -0.7), ("c", -0.3)):
        assert abs(getattr(fit, name) - true) < 4 * getattr(fit, f"{name}_stderr")
    assert 2.0 < fit.mape < 7.0
    assert fit.r2 > 0.95


def test_fit_throughput_constant_phi_c_needs_c_fixed():
    pts = grid_points(c=-0.43, phis=(47.3,))
    with pytest.raises(ValueError, match="c cannot be fitted.*phi_c = 47.3"):
        D.fit_throughput(pts)
    fit = D.fit_throughput(pts, fit=("a", "b"))  # c fixed at Eq. 4.5's -0.43
    assert fit.c == -0.43 and math.isnan(fit.c_stderr)
    assert fit.a == pytest.approx(0.25, rel=0.01)
    assert fit.b == pytest.approx(-0.7, rel=0.01)
    fit = D.fit_throughput(pts, fit=("a", "b"), fixed={"c": -0.2})
    assert fit.c == -0.2 and fit.r2 == pytest.approx(1.0)  # absorbed by a exactly


def test_scores_hand_example():
    # observed 1, 2, 3, 4 kg/s, predicted 1.1, 1.8, 3.3, 4.0:
    # RMSE = sqrt((0.01 + 0.04 + 0.09 + 0) / 4) = 0.18708; MAPE = (10 + 10 + 10 + 0) / 4 = 7.5 %;
    # R^2 = 1 - 0.14 / 5 = 0.972
    rmse, mape, r2 = D.throughput_scores([1, 2, 3, 4], [1.1, 1.8, 3.3, 4.0])
    assert rmse == pytest.approx(math.sqrt(0.035), rel=1e-12)
    assert mape == pytest.approx(7.5, rel=1e-12)
    assert r2 == pytest.approx(0.972, rel=1e-12)
    # and through fit_throughput with nothing fitted (scoring Eq. 4.5 as on the fir set)
    pts = grid_points(a=0.31, b=-0.55, c=-0.43)[:4]
    factors = np.array([1 / 1.1, 1 / 0.9, 1.0, 1 / 1.2])  # Eq. 4.5 off by +10, -10, 0, +20 %
    for p, f in zip(pts, factors, strict=True):
        p["q"] *= f
    fit = D.fit_throughput(pts, fit=())
    assert fit.mape == pytest.approx(100 * np.mean(np.abs(1 / factors - 1)), rel=1e-9)


def test_critical_width_by_extrapolation():
    # q = 100 (W - 0.02): intercept 0.02 m exactly; with noise the error bar covers it
    W = np.array([0.03, 0.04, 0.05, 0.06])
    w_cr, se = D.critical_width_by_extrapolation(W, 100 * (W - 0.02))
    assert w_cr == pytest.approx(0.02, abs=1e-12)
    assert se == pytest.approx(0.0, abs=1e-9)
    w2, se2 = D.critical_width_by_extrapolation(W[:2], 100 * (W[:2] - 0.02))
    assert w2 == pytest.approx(0.02) and math.isnan(se2)
    rng = np.random.default_rng(13)
    q = 100 * (W - 0.02) + rng.normal(0, 0.1, W.size)
    w_cr, se = D.critical_width_by_extrapolation(W, q)
    assert 0.0 < se < 0.005 and abs(w_cr - 0.02) < 4 * se
    with pytest.raises(ValueError, match="at least 2"):
        D.critical_width_by_extrapolation([0.03], [1.0])
    with pytest.raises(ValueError, match="slope"):
        D.critical_width_by_extrapolation([0.03, 0.04], [2.0, 1.0])
    # rates that rise too slowly to fall to zero above W = 0 give no critical width
    # (18.7 and 23.3 mm at 0.59 and 0.69 kg/s: the line meets the axis at -8.7 mm)
    with pytest.raises(ValueError, match="not above zero"):
        D.critical_width_by_extrapolation([0.01867, 0.02333], [0.590, 0.691])


def test_dichotomy_converges_within_tol():
    # sec. 3.2.3 / 4.3.2: true W_cr = 20.5 mm, start 10 mm (arches) and 60 mm (flows), tol 1 mm
    w_true, tol = 0.0205, 1e-3
    flowing, arching = [0.06], [0.01]
    steps = 0
    while (w := D.dichotomy_next(flowing, arching, tol)) is not None:
        (flowing if w >= w_true else arching).append(w)
        steps += 1
        assert steps < 20
    assert steps == math.ceil(math.log2(0.05 / tol))
    w_cr, half = D.critical_width_by_dichotomy(flowing, arching)
    assert half <= tol / 2
    assert abs(w_cr - w_true) <= half
    assert D.dichotomy_next([0.021], [0.0205], tol) is None


def test_dichotomy_flags_inconsistent_outcomes():
    with pytest.raises(ValueError, match="0.03 m arched but W = 0.025 m"):
        D.dichotomy_next([0.025, 0.06], [0.01, 0.03], 1e-3)
    with pytest.raises(ValueError, match="at least one flowing and one arching"):
        D.dichotomy_next([0.06], [], 1e-3)
    with pytest.raises(ValueError, match="tol"):
        D.dichotomy_next([0.06], [0.01], 0.0)
