"""The fitting core shared by the calibration and the diagnosis (biomassfe.calibration.core).

Checked against closed forms: a straight-line regression for the covariance and standard errors
(its ordinary-least-squares errors), linear functions for the finite differences (exact up to
round-off), and hand-made recordings for the residuals.
"""

from __future__ import annotations

import dataclasses
import math
from types import SimpleNamespace

import numpy as np
import pytest

import constitutive
from biomassfe.calibration import core

TRUE = constitutive.get("hypoplastic", "kfs-published")


def test_param_transforms_round_trip():
    p = core.Param(name="h_s", owner="base", lo=1e3, hi=1e7, log=True)
    q = core.Param(name="phi_c", owner="base", lo=15.0, hi=65.0, log=False)
    for par, v in ((p, 187.6e3), (q, 47.3)):
        assert math.isclose(par.to_v(par.to_u(v)), v, rel_tol=1e-12)
        assert 0.0 <= par.to_u(v) <= 1.0
        u = par.to_u(v)
        slope = (par.to_v(u + 1e-7) - par.to_v(u - 1e-7)) / 2e-7
        assert par.dv_du(u) == pytest.approx(slope, rel=1e-6)
    with pytest.raises(ValueError, match="positive lower bound"):
        core.Param(name="c", owner="mechanism", lo=0.0, hi=1.0, log=True)
    with pytest.raises(ValueError, match="finite and increasing"):
        core.Param(name="c", owner="mechanism", lo=1.0, hi=1.0, log=False)


def test_start_scaled_variables_are_one_at_the_start():
    start = {"phi_c": 33.1, "h_s": 4e9}
    bounds = {"phi_c": (15.0, 65.0), "h_s": (4e7, 4e11)}
    tr = core.StartScaled(["phi_c", "h_s"], start, bounds, {"h_s"})
    u0 = tr.to_u([33.1, 4e9])
    np.testing.assert_allclose(u0, [1.0, 1.0], rtol=1e-15)
    np.testing.assert_allclose(tr.to_v(tr.to_u([20.0, 1e8])), [20.0, 1e8], rtol=1e-13)
    np.testing.assert_allclose([tr.lo[1], tr.hi[1]], [1.0 + math.log(1e-2), 1.0 + math.log(1e2)])
    # a relative step in u is a relative step of the parameter (log) or of its start (linear)
    np.testing.assert_allclose(tr.dv_du(u0), [33.1, 4e9])


def test_log_scaled_rule():
    assert core.log_scaled("Pa", -1.0, 1.0)
    assert core.log_scaled("", 1.0, 51.0)
    assert not core.log_scaled("", 1.0, 50.0)
    assert not core.log_scaled("deg", 0.0, 1e3)


def test_default_bounds_are_tightened_and_admit_the_start():
    b = core.default_bounds("hypoplastic", TRUE.params, ["phi_c", "h_s", "n", "e_c0", "beta"])
    assert b["phi_c"] == (15.0, 65.0)
    assert b["h_s"] == pytest.approx((4e7, 4e11))
    assert b["e_c0"][0] < 1.054 < b["e_c0"][1]
    with pytest.raises(ValueError, match="fittable"):
        core.default_bounds("hypoplastic", TRUE.params, ["integrator"])


def test_resolve_start_takes_every_form():
    cls = constitutive.model_class("hypoplastic").Parameters
    assert core.resolve_start("hypoplastic", None) == cls()
    assert core.resolve_start("hypoplastic", "kfs-published") == TRUE.params
    assert core.resolve_start("hypoplastic", TRUE.params) is TRUE.params
    fields = dataclasses.asdict(TRUE.params)
    assert core.resolve_start("hypoplastic", fields) == TRUE.params
    with pytest.raises(TypeError, match="a set name"):
        core.resolve_start("hypoplastic", 3.0)


def _rec(**cols):
    cols = {k: np.asarray(v, dtype=float) for k, v in cols.items()}
    return SimpleNamespace(columns=cols, n=len(next(iter(cols.values()))))


def test_residuals_are_normalised_by_the_recorded_range():
    rec = _rec(a=[0.0, 1.0, 4.0], flat=[2.0, 2.0, 2.0], zero=[0.0, 0.0, 0.0])
    sim = _rec(a=[0.0, 2.0, 4.0], flat=[2.0, 3.0, 2.0], zero=[0.0, 0.0, 1.0])
    rg = core.column_ranges(rec, ["a", "flat", "zero"])
    np.testing.assert_array_equal(rg, [4.0, 2.0, 1.0])  # a flat column: its magnitude, or 1
    b = core.residual_block(sim, rec, ["a", "flat", "zero"], rg)
    np.testing.assert_array_equal(b, [[0.0, 0.25, 0.0], [0.0, 0.5, 0.0], [0.0, 0.0, 1.0]])
    rms = core.column_rms(b)
    np.testing.assert_allclose(rms, [0.25, 0.5, 1.0] / np.sqrt(3.0))
    assert core.block_rmse(b) == pytest.approx(float(np.mean(rms)))


def test_forward_differences_of_a_linear_map():
    A = np.array([[1.0, -2.0], [0.5, 3.0], [4.0, 0.0]])

    def f(u):
        return A @ u

    u = np.array([0.2, 1.0])  # the second at its upper bound: stepped backwards
    J = core.forward_differences(f, u, f(u), 1e-3)
    np.testing.assert_allclose(J, A, rtol=1e-9)
    # a failed evaluation gives a zero column, not a difference across the failure
    J = core.forward_differences(lambda uu: None if uu[1] != u[1] else f(uu), u, f(u), 1e-3)
    np.testing.assert_allclose(J[:, 0], A[:, 0], rtol=1e-9)
    assert np.all(J[:, 1] == 0.0)


def _line_fit(seed=1, n=30):
    rng = np.random.default_rng(seed)
    x = np.linspace(0.0, 1.0, n)
    y = 2.0 + 3.0 * x + rng.normal(0.0, 0.1, n)
    X = np.column_stack([np.ones(n), x])
    coef = np.linalg.lstsq(X, y, rcond=None)[0]
    r = X @ coef - y
    return X, r


def test_standard_errors_are_those_of_ordinary_least_squares():
    X, r = _line_fit()
    n, p = X.shape
    ssr = float(r @ r)
    ols = np.sqrt(np.diag(ssr / (n - p) * np.linalg.inv(X.T @ X)))
    np.testing.assert_allclose(core.standard_errors(X, ssr, [1.0, 1.0]), ols, rtol=1e-12)
    np.testing.assert_allclose(core.standard_errors(X, ssr, [1.0, 1.0], pseudo_inverse=True),
                               ols, rtol=1e-10)
    # variables scaled by dv/du, and a covariance inflated by 4 (n_eff = n / 4): errors x 2
    np.testing.assert_allclose(core.standard_errors(X, ssr, [-3.0, 0.5], inflation=4.0),
                               2.0 * ols * [3.0, 0.5], rtol=1e-12)
    np.testing.assert_allclose(core.covariance(X, ssr), ssr / (n - p) * np.linalg.inv(X.T @ X),
                               rtol=1e-12)


def test_standard_errors_of_an_undetermined_combination():
    X, r = _line_fit()
    X = np.column_stack([X, 2.0 * X[:, 1]])  # the third variable only doubles the second
    ssr = float(r @ r)
    with pytest.raises(np.linalg.LinAlgError):
        core.covariance(X, ssr)
    assert np.all(np.isinf(core.standard_errors(X, ssr, [1.0, 1.0, 1.0])))
    # the pseudo-inverse keeps the determined intercept at its error
    se = core.standard_errors(X, ssr, [1.0, 1.0, 1.0], pseudo_inverse=True)
    X2, _ = _line_fit()
    ols = np.sqrt(ssr / (X.shape[0] - 3) * np.linalg.inv(X2.T @ X2)[0, 0])
    assert np.all(np.isfinite(se)) and se[0] == pytest.approx(ols, rel=1e-8)


def test_recording_scales_make_the_cost_a_mean_over_recordings():
    rng = np.random.default_rng(4)
    blocks = [rng.normal(size=(2, 30)), rng.normal(size=(1, 7))]
    scales = core.recording_scales([30, 7], [2, 1])
    vec = np.concatenate([(b * s).ravel() for b, s in zip(blocks, scales, strict=True)])
    mean_sq = np.mean([np.mean(core.column_rms(b) ** 2) for b in blocks])
    assert float(vec @ vec) == pytest.approx(mean_sq, rel=1e-12)
    # weights multiply; a recording without rows counts for none of the others' share
    assert core.recording_scales([30, 7], [2, 1], [2.0, 1.0])[0] == pytest.approx(2 * scales[0])
    assert core.recording_scales([30, 0], [2, 1])[0] == pytest.approx(1 / math.sqrt(60))


def test_scattered_starts_are_seeded_and_inside_the_bounds():
    u0 = np.array([0.5, 0.9])
    a = core.scattered_starts(u0, 0.0, 1.0, 20, 0.2, np.random.default_rng(1))
    b = core.scattered_starts(u0, 0.0, 1.0, 20, 0.2, np.random.default_rng(1))
    assert len(a) == 20 and all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
    a = np.array(a)
    assert np.all(np.abs(a - u0) <= 0.2 + 1e-15) and np.all((a >= 0.0) & (a <= 1.0))
    assert a[:, 1].max() == 1.0  # 0.9 + up to 0.2: clipped
    wide = np.array(core.scattered_starts(u0, np.zeros(2), np.array([1.0, 10.0]), 20, 0.2,
                                          np.random.default_rng(1)))
    assert np.abs(wide[:, 1] - 0.9).max() > 0.2  # a fifth of a width of 10
