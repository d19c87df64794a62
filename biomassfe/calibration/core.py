"""The fitting core of ``biomassfe calibrate`` and ``biomassfe diagnose``.

Both fit model parameters by replaying element-test recordings and scoring the normalised
residual ``(sim - rec) / range(rec)`` of each compared column. What they share lives here:

* the start parameters (:func:`resolve_start`) and the fitting bounds (:func:`default_bounds`);
* which parameters are fitted on a log scale (:func:`log_scaled`) and the two choices of
  optimisation variables: :class:`StartScaled` (relative to the start value, for scipy's own
  relative finite differences in :func:`biomassfe.calibration.fit.fit_parameters`) and the unit
  box of :class:`Param` (``u`` in [0, 1] over the bounds, for the fixed finite-difference step
  of :mod:`biomassfe.diagnose.fitting`);
* the residuals: :func:`column_ranges`, :func:`residual_block`, :func:`column_rms`,
  :func:`block_rmse`, and :data:`PENALTY` for a replay that failed;
* the least-squares problem: the weight of each recording in the residual vector
  (:func:`recording_scales`) and the seeded multi-starts (:func:`scattered_starts`);
* the derivatives and uncertainties: :func:`forward_differences`, :func:`covariance` and
  :func:`standard_errors`.

The diagnosis builds on the calibration, never the reverse; this module imports neither. The
layering of the packages is described in ``docs/architecture.md``.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

import constitutive
from constitutive.parametersets import resolve as resolve_parameters

__all__ = [
    "PENALTY",
    "Param",
    "StartScaled",
    "block_rmse",
    "column_ranges",
    "column_rms",
    "covariance",
    "default_bounds",
    "field_meta",
    "forward_differences",
    "log_scaled",
    "recording_scales",
    "residual_block",
    "resolve_start",
    "scattered_starts",
    "standard_errors",
]

#: normalised residual both optimisers give every compared value of a failed simulation (10
#: column ranges), so that they back off; never reported: a misfit of a failed replay is None
#: (or NaN), with the reason beside it
PENALTY = 10.0

#: J^T J with a larger condition number has no inverse worth reporting (inf standard errors)
COND_MAX = 1e14

# sensible fitting windows for the Gudehus-Bauer parameters, as (low, high) factors of the start
# value or absolute limits; applied inside the Parameters field bounds
_WINDOWS = {
    "phi_c": ("abs", 15.0, 65.0),
    "h_s": ("rel", 1e-2, 1e2),
    "n": ("abs", 0.05, 0.9),
    "e_d0": ("rel", 0.6, 1.4),
    "e_c0": ("rel", 0.7, 1.3),
    "e_i0": ("rel", 0.7, 1.5),
    "alpha": ("abs", 0.01, 1.5),
    "beta": ("abs", 0.05, 6.0),
}


# -- parameters ------------------------------------------------------------------------------
def resolve_start(model_name: str, params) -> object:
    """The start parameter dataclass of ``model_name``: from a set name or a ``[[set]]`` TOML
    file, a mapping of field values, a ``Parameters`` instance, or None (the defaults)."""
    cls = constitutive.model_class(model_name).Parameters
    if params is None:
        return cls()
    if isinstance(params, str):
        return resolve_parameters(params, model_name)[0]
    if isinstance(params, Mapping):
        return cls(**params)
    if isinstance(params, cls):
        return params
    raise TypeError(f"start parameters: a set name, a mapping or {cls.__name__}, got "
                    f"{type(params).__name__}")


def field_meta(model_name: str) -> dict[str, dict]:
    """The metadata (``unit``, ``doc``, bounds) of each field of ``model_name``'s parameters."""
    return {f.name: dict(f.metadata)
            for f in dataclasses.fields(constitutive.model_class(model_name).Parameters)}


def log_scaled(unit: str, lo: float, hi: float) -> bool:
    """Whether a parameter is fitted in the logarithm of its value: stresses (unit Pa), and
    positive ranges spanning more than a factor 50 (a scale known to a decade, not a value)."""
    return unit == "Pa" or (lo > 0 and hi / lo > 50.0)


def default_bounds(model_name: str, start, free: Sequence[str]) -> dict[str, tuple[float, float]]:
    """Fitting bounds: the ``Parameters`` field bounds tightened to a window around ``start``.

    Gudehus-Bauer parameters use the windows of ``_WINDOWS`` (e.g. ``phi_c`` 15-65 deg,
    ``h_s`` start/100 to start*100, ``e_c0`` +-30 %); other bounded fields use start/10 to
    start*10 for positive parameters, and their field bounds otherwise. Open field bounds are
    moved inside by a relative 1e-6.
    """
    cls = constitutive.model_class(model_name).Parameters
    field_bounds = constitutive.parameter_bounds(cls)
    out = {}
    for name in free:
        if name not in field_bounds:
            raise ValueError(f"{name!r} is not a bounded (fittable) parameter of {model_name}; "
                             f"fittable: {sorted(field_bounds)}")
        lo, hi = field_bounds[name]
        v = float(getattr(start, name))
        win = _WINDOWS.get(name)
        if win is not None:
            kind, a, b = win
            wlo, whi = (a * v, b * v) if kind == "rel" else (a, b)
        elif v > 0:
            wlo, whi = v / 10.0, v * 10.0
        else:
            wlo, whi = (-10.0 * max(abs(v), 1.0), 10.0 * max(abs(v), 1.0))
        lo_f = -math.inf if lo is None else lo + 1e-6 * max(abs(lo), 1e-12)
        hi_f = math.inf if hi is None else hi - 1e-6 * max(abs(hi), 1e-12)
        blo, bhi = max(wlo, lo_f), min(whi, hi_f)
        blo, bhi = min(blo, v), max(bhi, v)  # the start is always admissible
        out[name] = (float(blo), float(bhi))
    return out


@dataclass(frozen=True, kw_only=True)
class Param:
    """A free parameter in the unit box: ``u`` in [0, 1] over its bounds, logarithmically where
    ``log``, so that one finite-difference step in ``u`` is a comparable change for every
    parameter. ``owner`` says where it lives: ``"base"`` (the base model) or ``"mechanism"``."""

    name: str
    owner: str
    lo: float
    hi: float
    log: bool
    unit: str = ""
    doc: str = ""

    def __post_init__(self):
        if not (math.isfinite(self.lo) and math.isfinite(self.hi) and self.lo < self.hi):
            raise ValueError(f"parameter {self.name!r}: bounds ({self.lo}, {self.hi}) must be "
                             "finite and increasing")
        if self.log and self.lo <= 0:
            raise ValueError(f"parameter {self.name!r}: log scaling needs a positive lower "
                             f"bound, got {self.lo}")

    def to_u(self, v: float) -> float:
        v = min(max(float(v), self.lo), self.hi)
        if self.log:
            return math.log(v / self.lo) / math.log(self.hi / self.lo)
        return (v - self.lo) / (self.hi - self.lo)

    def to_v(self, u: float) -> float:
        u = min(max(float(u), 0.0), 1.0)
        if self.log:
            return float(self.lo * math.exp(u * math.log(self.hi / self.lo)))
        return float(self.lo + u * (self.hi - self.lo))

    def dv_du(self, u: float) -> float:
        if self.log:
            return self.to_v(u) * math.log(self.hi / self.lo)
        return self.hi - self.lo


class StartScaled:
    """Optimisation variables of order 1 relative to the start values ``v0``.

    Log-scaled parameters use ``u = 1 + ln(v / v0)``, the others ``u = v / s`` with
    ``s = |v0|`` (1 if ``v0 = 0``). Both make scipy's relative finite-difference step a relative
    change of the parameter. ``lo``, ``hi``: the bounds in ``u``.
    """

    def __init__(self, names: Sequence[str], start_values: Mapping[str, float],
                 bounds: Mapping[str, tuple[float, float]], log_names: set[str]):
        self.names = list(names)
        self.v0 = np.array([start_values[n] for n in names], dtype=float)
        self.log = np.array([n in log_names for n in names])
        self.scale = np.where(self.v0 != 0, np.abs(self.v0), 1.0)
        lo = np.array([bounds[n][0] for n in names], dtype=float)
        hi = np.array([bounds[n][1] for n in names], dtype=float)
        self.lo, self.hi = self.to_u(lo), self.to_u(hi)

    def to_u(self, v):
        v = np.asarray(v, dtype=float)
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(self.log, 1.0 + np.log(v / self.v0), v / self.scale)

    def to_v(self, u):
        u = np.asarray(u, dtype=float)
        return np.where(self.log, self.v0 * np.exp(u - 1.0), u * self.scale)

    def dv_du(self, u):
        return np.where(self.log, self.to_v(u), self.scale)


# -- residuals -------------------------------------------------------------------------------
def column_ranges(rec, cols: Sequence[str]) -> np.ndarray:
    """Recorded range of each column (its magnitude, or 1, where the column is flat): the
    normalisation of the residuals, so that a flat column does not divide by zero."""
    r = np.array([float(np.ptp(rec.columns[c])) for c in cols])
    for k, c in enumerate(cols):
        if r[k] <= 0:
            m = float(np.abs(rec.columns[c]).max())
            r[k] = m if m > 0 else 1.0
    return r


def residual_block(sim, rec, cols: Sequence[str], ranges: Sequence[float]) -> np.ndarray:
    """The ``(columns, rows)`` array of normalised residuals ``(sim - rec) / range``."""
    b = np.empty((len(cols), rec.n))
    for k, c in enumerate(cols):
        b[k] = (np.asarray(sim.columns[c], dtype=float)
                - np.asarray(rec.columns[c], dtype=float)) / ranges[k]
    return b


def column_rms(block: np.ndarray) -> np.ndarray:
    """The normalised RMSE of each column of a ``(columns, rows)`` residual block."""
    return np.sqrt(np.mean(block * block, axis=1))


def block_rmse(block: np.ndarray) -> float:
    """The misfit of one recording: the mean over its columns of :func:`column_rms`."""
    return float(np.mean(column_rms(block)))


# -- the least-squares problem ---------------------------------------------------------------
def recording_scales(rows: Sequence[int], ncols: Sequence[int],
                     weights: Sequence[float] | None = None) -> list[float]:
    """Per recording the factor of its normalised residuals in the optimiser's vector.

    ``w / sqrt(rows x columns x R)`` (``R``: the recordings with rows, ``w``: ``weights``,
    default 1), so that the cost, half the sum of squares, is half the mean over recordings of
    ``w^2`` times the mean of the squared per-column RMSEs: every recording counts alike,
    however many rows and columns it has.
    """
    R = max(sum(1 for n in rows if n > 0), 1)
    w = [1.0] * len(rows) if weights is None else weights
    return [w[i] / math.sqrt(max(rows[i], 1) * ncols[i] * R) for i in range(len(rows))]


def scattered_starts(u0: np.ndarray, lo, hi, count: int, spread: float,
                     rng: np.random.Generator) -> list[np.ndarray]:
    """``count`` starts around ``u0``, each variable moved by a uniform draw of up to ``spread``
    of its bound width ``hi - lo`` either way, clipped to the bounds."""
    width = np.asarray(hi, dtype=float) - np.asarray(lo, dtype=float)
    return [np.clip(u0 + spread * width * rng.uniform(-1.0, 1.0, size=np.shape(u0)), lo, hi)
            for _ in range(count)]


# -- derivatives and uncertainties -----------------------------------------------------------
def forward_differences(f: Callable[[np.ndarray], np.ndarray | None], u: np.ndarray,
                        f0: np.ndarray, step: float) -> np.ndarray:
    """Jacobian of ``f`` at ``u`` (unit-box variables, ``f0 = f(u)``) by one-sided differences.

    Each variable is stepped by ``step``, backwards where a forward step would leave [0, 1].
    ``f`` returns None where its evaluation failed: that column is zero (no difference is taken
    across a failed replay). Costs one evaluation per variable.
    """
    u = np.asarray(u, dtype=float)
    J = np.empty((f0.size, u.size))
    for j in range(u.size):
        h = step if u[j] + step <= 1.0 else -step
        uj = u.copy()
        uj[j] += h
        fj = f(uj)
        J[:, j] = 0.0 if fj is None else (fj - f0) / h
    return J


def covariance(J: np.ndarray, ssr: float, *, inflation: float = 1.0,
               pseudo_inverse: bool = False) -> np.ndarray:
    """Gauss-Newton covariance of the variables of ``J``: ``s^2 (J^T J)^-1 inflation``.

    ``J``: ``m x p`` Jacobian of the residuals; ``ssr``: their sum of squares at its point, so
    ``s^2 = ssr / (m - p)``. ``inflation`` widens it for autocorrelated residuals (``n / n_eff``).
    With the plain inverse a singular ``J^T J`` (condition number above :data:`COND_MAX`, or a
    non-finite result) raises :class:`numpy.linalg.LinAlgError`: some combination of the
    parameters is not determined by the data. ``pseudo_inverse`` uses the Moore-Penrose inverse
    instead, which keeps the determined directions finite.
    """
    m, p = J.shape
    s2 = ssr / max(m - p, 1)
    JTJ = J.T @ J
    if pseudo_inverse:
        return s2 * np.linalg.pinv(JTJ) * inflation
    cov = s2 * np.linalg.inv(JTJ) * inflation
    if not np.all(np.isfinite(cov)) or np.linalg.cond(JTJ) > COND_MAX:
        raise np.linalg.LinAlgError("J^T J is singular")
    return cov


def standard_errors(J: np.ndarray, ssr: float, dv_du: Sequence[float], *,
                    inflation: float = 1.0, pseudo_inverse: bool = False) -> np.ndarray:
    """Standard error of each parameter: ``sqrt(diag(cov))`` of :func:`covariance` in the
    variables of ``J``, times ``|dv/du|`` to parameter units; inf where it raises."""
    try:
        cov = covariance(J, ssr, inflation=inflation, pseudo_inverse=pseudo_inverse)
    except np.linalg.LinAlgError:
        return np.full(J.shape[1], math.inf)
    return np.sqrt(np.maximum(np.diag(cov), 0.0)) * np.abs(np.asarray(dv_du, dtype=float))
