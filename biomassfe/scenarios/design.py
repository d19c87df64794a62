"""The thesis's hopper design equations (pure numpy/scipy).

* :func:`throughput`: the wedge-hopper throughput of thesis Eq. 4.2, with the fitted
  coefficients of Eq. 4.5 as defaults (sec. 4.3.3-4.3.4);
* :func:`fit_throughput`: fitting Eq. 4.2's coefficients to simulated or measured rates, with
  RMSE, MAPE and R^2 as the thesis reports them (sec. 4.3.3);
* :func:`critical_width_by_extrapolation`: W_cr as the W-axis intercept of the q_m-W line
  (sec. 3.2.3, 3.4.1);
* :func:`dichotomy_next` and :func:`critical_width_by_dichotomy`: the dichotomy method for W_cr
  (sec. 3.2.3, 4.3.2).

SI units throughout: W, L, d50 in m, rho_p in kg/m^3, q in kg/s, angles in degrees.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

__all__ = [
    "throughput",
    "ThroughputFit",
    "fit_throughput",
    "throughput_scores",
    "critical_width_by_extrapolation",
    "dichotomy_next",
    "critical_width_by_dichotomy",
]

EQ_4_5 = {"a": 0.31, "b": -0.55, "c": -0.43, "k": 2.5}
"""The fitted coefficients of thesis Eq. 4.5 (sec. 4.3.3)."""

_FIELDS = ("W", "L", "mu_deg", "phi_c_deg", "rho_p", "d50", "q")


def _scalar_or_array(a: np.ndarray):
    return float(a) if np.ndim(a) == 0 else a


def throughput(
    W,
    *,
    L=0.4,
    mu_deg,
    phi_c_deg,
    rho_p,
    d50,
    a: float = 0.31,
    b: float = -0.55,
    c: float = -0.43,
    k: float = 2.5,
    g: float = 9.81,
):
    """Mass flow rate of a wedge-shaped hopper, thesis Eq. 4.2 (Eq. 4.5 with the defaults):

        q_m = a rho_p sqrt(g) (L - k d50) (W - k d50)^1.5 tan^b(mu) tan^c(phi_c)

    after the British Materials Handling Board form for coarse solids; k d50 is the empty
    annulus a particle of size d50 leaves along the edges.

    Args:
        W: outlet width [m] (array allowed; broadcast with the others).
        L: outlet length in the axial direction [m] (0.4 m on the thesis rig).
        mu_deg: hopper half angle from the vertical [deg], in (0, 90).
        phi_c_deg: critical-state friction angle [deg], in (0, 90).
        rho_p: particle density [kg/m^3] (430 for loblolly pine, 425 for Douglas fir).
        d50: mean particle size [m].
        a, b, c: fitted coefficients (Eq. 4.5: 0.31, -0.55, -0.43).
        k: particle-shape factor (2.5).
        g: gravity [m/s^2].

    Returns:
        q_m [kg/s], a float for scalar input, else an array.

    Raises:
        ValueError: W - k d50 <= 0 or L - k d50 <= 0 (the argument is named), or an input out
            of range.
    """
    arrays = np.broadcast_arrays(*(np.asarray(v, dtype=float)
                                   for v in (W, L, mu_deg, phi_c_deg, rho_p, d50)))
    W_, L_, mu, phi, rho, d = arrays
    for name, v in zip(("W", "L", "mu_deg", "phi_c_deg", "rho_p", "d50"), arrays, strict=True):
        if not np.all(np.isfinite(v)):
            raise ValueError(f"{name} must be finite; got {v}")
    if not (math.isfinite(k) and k >= 0.0 and math.isfinite(g) and g > 0.0):
        raise ValueError(f"k must be >= 0 and g > 0; got k = {k}, g = {g}")
    if np.any(d < 0.0):
        raise ValueError(f"d50 must be >= 0 m; got {d50}")
    if np.any(rho <= 0.0):
        raise ValueError(f"rho_p must be > 0 kg/m^3; got {rho_p}")
    for name, v in (("mu_deg", mu), ("phi_c_deg", phi)):
        if np.any((v <= 0.0) | (v >= 90.0)):
            raise ValueError(f"{name} must be in (0, 90) deg (Eq. 4.2 uses its tangent); got {v}")
    w_eff, l_eff = W_ - k * d, L_ - k * d
    if np.any(w_eff <= 0.0):
        i = np.unravel_index(int(np.argmin(w_eff)), w_eff.shape)
        raise ValueError(f"W - k*d50 must be > 0 (Eq. 4.2's effective outlet width); got "
                         f"W = {W_[i]:g} m with k*d50 = {k * d[i]:g} m")
    if np.any(l_eff <= 0.0):
        i = np.unravel_index(int(np.argmin(l_eff)), l_eff.shape)
        raise ValueError(f"L - k*d50 must be > 0 (Eq. 4.2's effective outlet length); got "
                         f"L = {L_[i]:g} m with k*d50 = {k * d[i]:g} m")
    q = (a * rho * math.sqrt(g) * l_eff * w_eff ** 1.5
         * np.tan(np.radians(mu)) ** b * np.tan(np.radians(phi)) ** c)
    return _scalar_or_array(q)


def throughput_scores(q_observed, q_predicted) -> tuple[float, float, float]:
    """(RMSE [kg/s], MAPE [%], R^2) of predicted against observed rates, as reported in thesis
    sec. 4.3.3 (all in linear space: RMSE = sqrt(mean (p - o)^2), MAPE = 100 mean |p - o| / |o|,
    R^2 = 1 - sum (p - o)^2 / sum (o - mean o)^2)."""
    o = np.asarray(q_observed, dtype=float).ravel()
    p = np.asarray(q_predicted, dtype=float).ravel()
    if o.shape != p.shape or o.size == 0:
        raise ValueError(f"need observed and predicted rates of one non-zero length; got "
                         f"{o.size} and {p.size}")
    if np.any(o == 0.0):
        raise ValueError("MAPE needs non-zero observed rates")
    res = p - o
    rmse = float(np.sqrt(np.mean(res ** 2)))
    mape = float(100.0 * np.mean(np.abs(res) / np.abs(o)))
    sst = float(((o - o.mean()) ** 2).sum())
    r2 = 1.0 - float((res ** 2).sum()) / sst if sst > 0.0 else math.nan
    return rmse, mape, r2


@dataclass(frozen=True, kw_only=True)
class ThroughputFit:
    """Coefficients of Eq. 4.2 fitted by :func:`fit_throughput` and their scores.

    Attributes:
        a, b, c: coefficients (fixed ones as given).
        k, g: the shape factor and gravity used.
        a_stderr, b_stderr, c_stderr: standard errors (NaN for fixed coefficients, or when
            there are no more points than fitted coefficients).
        rmse: root-mean-square error [kg/s]; mape: mean absolute percentage error [%];
        r2: coefficient of determination [-], all on q in linear space (sec. 4.3.3).
        n: number of points; fitted: names of the fitted coefficients; loss: "log"/"linear".
    """

    a: float
    b: float
    c: float
    k: float
    a_stderr: float
    b_stderr: float
    c_stderr: float
    rmse: float
    mape: float
    r2: float
    n: int
    fitted: tuple[str, ...]
    loss: str = "log"
    g: float = 9.81
    residuals: np.ndarray = field(default_factory=lambda: np.zeros(0), repr=False,
                                  compare=False)

    def predict(self, W, *, L=0.4, mu_deg, phi_c_deg, rho_p, d50):
        """Eq. 4.2 with these coefficients [kg/s]."""
        return throughput(W, L=L, mu_deg=mu_deg, phi_c_deg=phi_c_deg, rho_p=rho_p, d50=d50,
                          a=self.a, b=self.b, c=self.c, k=self.k, g=self.g)


def _columns(points) -> dict[str, np.ndarray]:
    """The fields of ``points`` as float arrays: a sequence of mappings, a structured array or
    a mapping of arrays."""
    if isinstance(points, np.ndarray) and points.dtype.names:
        names = points.dtype.names
        missing = [f for f in _FIELDS if f not in names]
        if missing:
            raise ValueError(f"points lack the field(s) {missing}; need {list(_FIELDS)}")
        return {f: np.asarray(points[f], dtype=float).ravel() for f in _FIELDS}
    if isinstance(points, Mapping):
        missing = [f for f in _FIELDS if f not in points]
        if missing:
            raise ValueError(f"points lack the field(s) {missing}; need {list(_FIELDS)}")
        cols = {f: np.atleast_1d(np.asarray(points[f], dtype=float)).ravel() for f in _FIELDS}
        n = max(v.size for v in cols.values())
        return {f: np.broadcast_to(v, (n,)).astype(float) for f, v in cols.items()}
    if isinstance(points, Sequence):
        for i, p in enumerate(points):
            missing = [f for f in _FIELDS if f not in p]
            if missing:
                raise ValueError(f"point {i} lacks the field(s) {missing}; need {list(_FIELDS)}")
        return {f: np.array([float(p[f]) for p in points]) for f in _FIELDS}
    raise ValueError("points must be a sequence of mappings, a structured array or a mapping "
                     "of arrays")


def fit_throughput(
    points,
    *,
    fit: Sequence[str] = ("a", "b", "c"),
    fixed: Mapping[str, float] | None = None,
    loss: str = "log",
) -> ThroughputFit:
    """Fit the coefficients of Eq. 4.2 to measured or simulated rates (thesis sec. 4.3.3).

    The thesis minimised a loss by gradient descent (a = 0.31, b = -0.55, c = -0.43 on the pine
    set). Here ``loss="log"`` (default) is linear least squares on ln q, which is exact for
    ln a, b and c (Eq. 4.2 is linear in them after the logarithm) and weighs relative errors
    equally; ``loss="linear"`` then minimises the squared error in q itself (scipy), starting
    from the log-space solution. Standard errors come from the residual variance and the
    (Gauss-Newton) normal matrix; a's through the delta method in log space.

    Args:
        points: records with W [m], L [m], mu_deg, phi_c_deg [deg], rho_p [kg/m^3], d50 [m] and
            q [kg/s] > 0: a sequence of dicts, a structured array or a dict of arrays.
        fit: names of the coefficients to fit, a subset of ("a", "b", "c"); empty to only
            score the fixed equation on the points.
        fixed: values of the others (and of "k", "g"); defaults are Eq. 4.5's.
        loss: "log" or "linear".

    Raises:
        ValueError: a coefficient cannot be identified from the points (c with one phi_c for
            all points, b with one mu), too few points, q <= 0, or unknown names.
    """
    fit = tuple(fit)
    unknown = [f for f in fit if f not in ("a", "b", "c")]
    if unknown or len(set(fit)) != len(fit):
        raise ValueError(f"fit must name distinct coefficients among 'a', 'b', 'c'; got {fit}")
    if loss not in ("log", "linear"):
        raise ValueError(f"loss must be 'log' or 'linear'; got {loss!r}")
    values = dict(EQ_4_5, g=9.81)
    for name, v in (fixed or {}).items():
        if name not in values:
            raise ValueError(f"fixed names an unknown coefficient {name!r}; known: "
                             f"{sorted(values)}")
        if name in fit:
            raise ValueError(f"{name!r} is both fitted and fixed")
        values[name] = float(v)
    col = _columns(points)
    n = col["q"].size
    q = col["q"]
    if not np.all(np.isfinite(q)) or np.any(q <= 0.0):
        i = int(np.flatnonzero(~(np.isfinite(q) & (q > 0.0)))[0])
        raise ValueError(f"q must be > 0 for every point (point {i} has q = {q[i]:g} kg/s; "
                         f"leave arching points out of a throughput fit)")
    if n < max(1, len(fit)):
        raise ValueError(f"need at least {len(fit)} points to fit {fit}; got {n}")

    k, g = values["k"], values["g"]
    # validates every point (W - k d50 > 0, angles, ...) with unit coefficients
    base = np.asarray(throughput(col["W"], L=col["L"], mu_deg=col["mu_deg"],
                                 phi_c_deg=col["phi_c_deg"], rho_p=col["rho_p"], d50=col["d50"],
                                 a=1.0, b=0.0, c=0.0, k=k, g=g), dtype=float)
    x_mu = np.log(np.tan(np.radians(col["mu_deg"])))
    x_phi = np.log(np.tan(np.radians(col["phi_c_deg"])))
    design_cols = {"a": np.ones(n), "b": x_mu, "c": x_phi}
    y = np.log(q) - np.log(base)
    for name in ("a", "b", "c"):
        if name not in fit:
            y = y - (math.log(values[name]) if name == "a" else values[name] * design_cols[name])
    _check_identifiable(fit, design_cols, col)

    coef = {}
    se = {"a": math.nan, "b": math.nan, "c": math.nan}
    if fit:
        X = np.column_stack([design_cols[f] for f in fit])
        beta, *_ = np.linalg.lstsq(X, y, rcond=None)
        for f, v in zip(fit, beta, strict=True):
            coef[f] = float(math.exp(v)) if f == "a" else float(v)
        if loss == "linear":
            coef, jac, res = _linear_refine(fit, coef, values, base, x_mu, x_phi, q)
        else:
            jac, res = X, y - X @ beta
        dof = n - len(fit)
        if dof > 0:
            s2 = float(res @ res) / dof
            cov = s2 * np.linalg.pinv(jac.T @ jac)
            for j, f in enumerate(fit):
                sd = float(math.sqrt(max(cov[j, j], 0.0)))
                # a is fitted as ln a in log space (delta method: se(a) = a se(ln a))
                se[f] = coef[f] * sd if (f == "a" and loss == "log") else sd
    values.update(coef)
    pred = values["a"] * base * np.exp(values["b"] * x_mu + values["c"] * x_phi)
    rmse, mape, r2 = throughput_scores(q, pred)
    return ThroughputFit(a=values["a"], b=values["b"], c=values["c"], k=k,
                         a_stderr=se["a"], b_stderr=se["b"], c_stderr=se["c"], rmse=rmse,
                         mape=mape, r2=r2, n=n, fitted=fit, loss=loss, g=g,
                         residuals=pred - q)


def _check_identifiable(fit, design_cols, col) -> None:
    source = {"b": ("mu_deg", "mu"), "c": ("phi_c_deg", "phi_c")}
    for name in ("b", "c"):
        if name not in fit:
            continue
        x = design_cols[name]
        field_name, symbol = source[name]
        constant = np.ptp(x) <= 1e-12 * max(1.0, float(np.abs(x).max()))
        if constant and ("a" in fit or np.abs(x).max() <= 1e-12):
            v = float(col[field_name][0])
            raise ValueError(
                f"{name} cannot be fitted: every point has {symbol} = {v:g} deg, so "
                f"tan^{name}({symbol}) is one constant factor confounded with a; fix it "
                f"(fixed={{'{name}': {EQ_4_5[name]}}}) or add points with other {symbol}")
    if len(fit) > 1:
        X = np.column_stack([design_cols[f] for f in fit])
        if np.linalg.matrix_rank(X) < len(fit):
            raise ValueError(f"the coefficients {fit} cannot all be identified from these "
                             f"points (mu and phi_c vary together); fix one of them")


def _linear_refine(fit, coef, values, base, x_mu, x_phi, q):
    from scipy.optimize import least_squares

    def model(p):
        v = dict(values)
        v.update(dict(zip(fit, p, strict=True)))
        return v["a"] * base * np.exp(v["b"] * x_mu + v["c"] * x_phi)

    p0 = np.array([coef[f] for f in fit])
    sol = least_squares(lambda p: model(p) - q, p0, method="lm", xtol=1e-14, ftol=1e-14)
    return dict(zip(fit, map(float, sol.x), strict=True)), sol.jac, sol.fun


def critical_width_by_extrapolation(W, q) -> tuple[float, float]:
    """Critical outlet width W_cr as the W-axis intercept of the least-squares q_m-W line
    (thesis sec. 3.2.3 and 3.4.1: the extrapolating method, which agrees with the dichotomy).

    Args:
        W: outlet widths of flowing runs [m] (at least 2, not all equal).
        q: their mass flow rates [kg/s].

    Returns:
        (W_cr [m], standard error [m]) with the error from the delta method on the line's
        covariance (residual variance, n - 2 degrees of freedom); NaN for 2 points.

    Raises:
        ValueError: fewer than 2 points, all W equal, a slope <= 0 (no intercept) or an
            intercept at W <= 0 (the points do not fall towards a critical width).
    """
    W = np.asarray(W, dtype=float).ravel()
    q = np.asarray(q, dtype=float).ravel()
    if W.shape != q.shape:
        raise ValueError(f"W and q must have one length; got {W.size} and {q.size}")
    if W.size < 2:
        raise ValueError(f"need at least 2 flowing points to extrapolate W_cr; got {W.size}")
    if not (np.all(np.isfinite(W)) and np.all(np.isfinite(q))):
        raise ValueError("W and q must be finite")
    if np.ptp(W) <= 0.0:
        raise ValueError("need at least 2 different widths W")
    X = np.column_stack([np.ones_like(W), W])
    (alpha, beta), *_ = np.linalg.lstsq(X, q, rcond=None)
    if not beta > 0.0:
        raise ValueError(f"the q-W line must rise with W to cross the W axis; slope = "
                         f"{beta:g} kg/s/m")
    w_cr = float(-alpha / beta)
    if not w_cr > 0.0:
        raise ValueError(f"the q-W line meets the W axis at W = {1e3 * w_cr:.2f} mm, not above "
                         "zero: the rates do not fall towards a critical width")
    if W.size == 2:
        return w_cr, math.nan
    res = q - X @ np.array([alpha, beta])
    s2 = float(res @ res) / (W.size - 2)
    cov = s2 * np.linalg.inv(X.T @ X)
    grad = np.array([-1.0 / beta, alpha / beta ** 2])
    return w_cr, float(math.sqrt(max(grad @ cov @ grad, 0.0)))


def _widths(name: str, values) -> np.ndarray:
    a = np.atleast_1d(np.asarray(values, dtype=float)).ravel()
    if not np.all(np.isfinite(a)) or np.any(a <= 0.0):
        raise ValueError(f"{name} must be finite widths > 0 m; got {values}")
    return a


def dichotomy_next(flowing_widths, arching_widths, tol: float) -> float | None:
    """The next outlet width to simulate in the dichotomy method for W_cr (thesis sec. 3.2.3):
    the midpoint of the largest arching and the smallest flowing width, or None when they are
    within ``tol`` (W_cr is then :func:`critical_width_by_dichotomy`).

    Args:
        flowing_widths: widths that flowed [m] (at least one).
        arching_widths: widths that arched [m] (at least one).
        tol: the resolution wanted [m], > 0 (the thesis stops at 1 mm).

    Raises:
        ValueError: a list is empty, tol <= 0, or some arching width is not smaller than some
            flowing width (the inconsistent pair is named).
    """
    if not (math.isfinite(tol) and tol > 0.0):
        raise ValueError(f"tol must be > 0 m; got {tol}")
    lo, hi = _bracket(flowing_widths, arching_widths)
    if hi - lo <= tol:
        return None
    return 0.5 * (lo + hi)


def _bracket(flowing_widths, arching_widths) -> tuple[float, float]:
    flowing = _widths("flowing_widths", flowing_widths) if np.size(flowing_widths) else None
    arching = _widths("arching_widths", arching_widths) if np.size(arching_widths) else None
    if flowing is None or arching is None:
        raise ValueError("the dichotomy needs at least one flowing and one arching width "
                         "(start from a wide outlet that flows and a narrow one that arches)")
    lo, hi = float(arching.max()), float(flowing.min())
    if lo >= hi:
        raise ValueError(f"inconsistent outcomes: W = {lo:g} m arched but W = {hi:g} m, not "
                         f"wider, flowed")
    return lo, hi


def critical_width_by_dichotomy(flowing_widths, arching_widths) -> tuple[float, float]:
    """W_cr from the dichotomy (thesis sec. 4.3.2): the average of the largest arching and the
    smallest flowing width, with half their distance as the error bound (e.g. 20.5 +- 0.5 mm).

    Returns:
        (W_cr [m], half range [m]).
    """
    lo, hi = _bracket(flowing_widths, arching_widths)
    return 0.5 * (lo + hi), 0.5 * (hi - lo)
