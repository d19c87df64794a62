"""Is a residual noise or structure? Noise level, whiteness, effective sample size, BIC.

Every function here works on one *block*: the normalised residual ``r = (sim - rec) / range`` of
one compared column of one recording, in row order (rows are ordered in time, or in the driven
quantity for step-loaded tests). The estimates do not care what simulation made ``sim``.

Noise level (difference-based, robust). A smooth misfit ``g`` plus white noise ``eps`` of
standard deviation ``sigma`` has second differences ``r[i-1] - 2 r[i] + r[i+1]`` that are, away
from the few kinks of ``g`` (load reversals, the start of a hold), pure noise of variance
``6 sigma^2``: the curvature of ``g`` between neighbouring rows is negligible when the rows are
dense. The median absolute deviation of the second differences is robust to the kinks::

    sigma_hat = 1.4826 MAD(d2) / sqrt(6)

(Rice 1984; Gasser, Sroka & Jennen-Steinmetz 1986, in its robust form). It is *not* fooled by a
smooth structured misfit, which inflates the plain residual variance instead. So

    S = mean(r^2) / sigma_hat^2

is a reduced chi-square against the measured noise: about 1 for white residuals, >> 1 when a
structured misfit rides on the noise. ``sigma_hat`` is floored at :data:`SIGMA_FLOOR` of the
column range (noise-free synthetic data would otherwise divide by zero).

Whiteness. The lag-1 autocorrelation ``rho1 = sum r_i r_{i+1} / sum r_i^2`` of white residuals
is about ``N(0, 1/n)``; a smooth misfit drives it towards 1. ``z = rho1 sqrt(n)`` is its
standardised value; the Durbin-Watson statistic ``DW = sum (dr)^2 / sum r^2 ~ 2 (1 - rho1)`` and
the Wald-Wolfowitz runs test on the signs of ``r`` are reported alongside (a smooth misfit has
few, long runs of one sign).

A block is *structured* when ``z >= Z_CRIT`` (4) and ``S >= S_CRIT`` (1.25). The
autocorrelation test carries the power: for white residuals of 40-350 rows the 99.9th
percentile of ``z`` is below 3 (seeded simulation, 2000 blocks each), so ``z >= 4`` is no
accident of the noise. ``S`` is a far noisier statistic (its 95th percentile under white noise is
1.6 for 80 rows, 1.26 for 350 rows), so it only asks that the structure be worth explaining:
a correlated part carrying at least a quarter of the noise variance (correlated but tiny
residuals, e.g. from integration error, are no missing physics). Thresholds are module
constants; ``biomassfe diagnose-benchmark`` measures their false-alarm rate on controls.

Effective number of independent residuals. Residuals that are autocorrelated carry less
information than their count; for an AR(1) process with lag-1 correlation ``rho`` the variance
of a mean is that of ``n_eff = n (1 - rho) / (1 + rho)`` independent values. Rows subsampled or
recorded densely therefore do not inflate the evidence: ``rho`` is measured on the residuals the
BIC is computed from, clipped to ``[0, RHO_MAX]``.

BIC with a block-wise Gaussian likelihood of unknown variance::

    BIC = sum_b n_eff_b ln(SSR_b / n_b) + k ln(sum_b n_eff_b)

and ``delta BIC`` of a candidate against the base model uses the candidate's ``n_eff`` (if it
explains the structure its residuals are white and every row counts; if it leaves structure the
correlated rows count as fewer). The block variances are free, so the comparison is independent
of how columns are normalised.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass

import numpy as np

#: sigma_hat is floored at this fraction of the column range (normalised units)
SIGMA_FLOOR = 1e-5
#: reduced chi-square against the difference-based noise above which a block may be structured
#: (a structured part carrying at least a quarter of the noise variance)
S_CRIT = 1.25
#: standardised lag-1 autocorrelation above which a block may be structured
Z_CRIT = 4.0
#: largest lag-1 autocorrelation used for n_eff (n_eff >= n (1 - RHO_MAX) / (1 + RHO_MAX))
RHO_MAX = 0.98
#: SSR floor per residual (normalised units^2) in log-likelihoods, so exact fits stay finite
SSR_FLOOR = SIGMA_FLOOR**2


def noise_sigma(r: np.ndarray) -> float:
    """Robust difference-based noise standard deviation of ``r`` (module docstring)."""
    r = np.asarray(r, dtype=float)
    if r.size < 5:
        return float(max(np.std(r), SIGMA_FLOOR))
    d2 = r[:-2] - 2.0 * r[1:-1] + r[2:]
    mad = float(np.median(np.abs(d2 - np.median(d2))))
    return max(1.4826 * mad / math.sqrt(6.0), SIGMA_FLOOR)


def lag1(r: np.ndarray) -> float:
    """Lag-1 autocorrelation ``sum r_i r_{i+1} / sum r_i^2`` (not demeaned: an offset is
    structure too)."""
    r = np.asarray(r, dtype=float)
    den = float(np.dot(r, r))
    if r.size < 3 or den <= 0.0:
        return 0.0
    return float(np.dot(r[:-1], r[1:]) / den)


def runs_z(r: np.ndarray) -> float:
    """Wald-Wolfowitz runs test on the signs of ``r``: ``(expected - observed) / sd`` (positive
    when there are too few runs, i.e. structure)."""
    s = np.sign(np.asarray(r, dtype=float))
    s = s[s != 0]
    n1, n2 = int((s > 0).sum()), int((s < 0).sum())
    n = n1 + n2
    if n1 == 0 or n2 == 0:
        return math.inf if n > 10 else 0.0
    runs = 1 + int((s[1:] != s[:-1]).sum())
    mu = 2.0 * n1 * n2 / n + 1.0
    var = 2.0 * n1 * n2 * (2.0 * n1 * n2 - n) / (n * n * (n - 1.0))
    return float((mu - runs) / math.sqrt(var)) if var > 0 else 0.0


def n_effective(r: np.ndarray) -> float:
    """Effective number of independent residuals, ``n (1 - rho) / (1 + rho)``."""
    n = np.asarray(r).size
    rho = min(max(lag1(r), 0.0), RHO_MAX)
    return float(n * (1.0 - rho) / (1.0 + rho))


@dataclass(frozen=True, kw_only=True)
class BlockStats:
    """Noise and structure statistics of one residual block (module docstring)."""

    n: int
    rms: float
    sigma: float
    S: float
    rho1: float
    z: float
    dw: float
    runs_z: float
    n_eff: float
    structured: bool

    def as_dict(self) -> dict:
        d = asdict(self)
        return {k: (float(v) if isinstance(v, (float, np.floating)) and math.isfinite(v)
                    else (None if isinstance(v, float) else v)) for k, v in d.items()}


def block_stats(r: np.ndarray, sigma: float | None = None) -> BlockStats:
    """Statistics of block ``r``; ``sigma`` overrides the difference-based noise estimate."""
    r = np.asarray(r, dtype=float)
    n = int(r.size)
    sig = noise_sigma(r) if sigma is None else max(float(sigma), SIGMA_FLOOR)
    ms = float(np.mean(r * r)) if n else 0.0
    S = ms / sig**2
    rho = lag1(r)
    z = rho * math.sqrt(max(n, 1))
    den = float(np.dot(r, r))
    dw = float(np.sum(np.diff(r) ** 2) / den) if den > 0 else 2.0
    structured = bool(S >= S_CRIT and z >= Z_CRIT)
    return BlockStats(n=n, rms=math.sqrt(ms), sigma=sig, S=S, rho1=rho, z=z, dw=dw,
                      runs_z=runs_z(r), n_eff=n_effective(r), structured=structured)


def log_likelihood_term(blocks: Sequence[np.ndarray], n_eff: Sequence[float]) -> float:
    """``sum_b n_eff_b ln(SSR_b / n_b)`` (the -2 ln L of the BIC, up to a constant)."""
    out = 0.0
    for r, ne in zip(blocks, n_eff, strict=True):
        r = np.asarray(r, dtype=float)
        out += ne * math.log(float(np.mean(r * r)) + SSR_FLOOR)
    return out


def delta_bic(base_blocks: Sequence[np.ndarray], cand_blocks: Sequence[np.ndarray],
              extra_parameters: int) -> tuple[float, float]:
    """``BIC(candidate) - BIC(base)`` and the effective count ``sum n_eff`` used.

    Both block lists are the same residual blocks (recording x column, full rows) of the two
    models; ``n_eff`` comes from the candidate's residuals (module docstring).
    """
    ne = [n_effective(r) for r in cand_blocks]
    N = float(sum(ne))
    d = (log_likelihood_term(cand_blocks, ne) - log_likelihood_term(base_blocks, ne)
         + extra_parameters * math.log(max(N, 2.0)))
    return float(d), N
