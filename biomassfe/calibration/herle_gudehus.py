"""Parameters read directly from index and compression tests (thesis sec. 2.3.2, Herle & Gudehus).

Each function implements one step of the thesis's calibration workflow, in SI units
(stress in Pa, compression positive, as in lab recordings; densities in kg/m3):

1. :func:`hs_n_from_oedometer` — granulate hardness ``h_s`` and exponent ``n`` from the void
   ratio - pressure curve of a loose oedometer test (Eq. 2.3), with the mean pressure from the
   vertical stress and an assumed ``K0`` (0.05 in the thesis, sec. 2.3.2).
2. :func:`e_d0_from_densest` — minimum void ratio at zero pressure ``e_d0`` from the densest
   states reached under load (Eq. 2.4), at the highest-pressure point.
3. :func:`e_c0_e_i0_from_index` — ``e_c0 ~ e_max`` from the loosest index density and
   ``e_i0 = ratio * e_max`` (ratio 1.2-1.3, Herle & Gudehus; sec. 2.3.3).
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from collections.abc import Sequence

import numpy as np

__all__ = [
    "HsNResult",
    "IndexResult",
    "EdResult",
    "e_c0_e_i0_from_index",
    "e_d0_from_densest",
    "hs_n_from_oedometer",
    "hs_n_from_recordings",
    "mean_stress_from_vertical",
    "oedometer_loading_branch",
    "void_ratio_from_density",
]

K0_THESIS = 0.05  # sec. 2.3.2: lateral/vertical stress ratio assumed for ground pine


def void_ratio_from_density(bulk_density, particle_density: float) -> np.ndarray:
    """Void ratio ``e = rho_p / rho_b - 1`` (sec. 2.3.2) from bulk densities (kg/m3)."""
    rho_b = np.asarray(bulk_density, dtype=float)
    if np.any(rho_b <= 0) or particle_density <= 0:
        raise ValueError("densities must be positive")
    return particle_density / rho_b - 1.0


def mean_stress_from_vertical(sigma_v, K0: float = K0_THESIS) -> np.ndarray:
    """Mean stress ``p = sigma_v (1 + 2 K0) / 3`` (Pa) in an oedometer with lateral ratio ``K0``.

    Only the vertical stress is measured in the thesis's oedometer; the lateral stress is
    ``K0 sigma_v`` with ``K0 = 0.05`` assumed from the very small Poisson ratio (sec. 2.3.2).
    """
    if not 0.0 <= K0 <= 1.5:
        raise ValueError(f"K0 = {K0} outside [0, 1.5]")
    return np.asarray(sigma_v, dtype=float) * (1.0 + 2.0 * K0) / 3.0


@dataclasses.dataclass(frozen=True, kw_only=True)
class HsNResult:
    """``h_s`` (Pa) and ``n`` from Eq. 2.3, averaged over point pairs, with their spread.

    ``pairs`` holds one row per pair used: ``(p1, p2, n, h_s)`` (Pa, Pa, -, Pa).
    """

    h_s: float
    n: float
    h_s_std: float
    n_std: float
    h_s_range: tuple[float, float]
    n_range: tuple[float, float]
    pairs: np.ndarray
    K0: float

    def as_dict(self) -> dict:
        return {"h_s": self.h_s, "n": self.n, "h_s_std": self.h_s_std, "n_std": self.n_std,
                "h_s_range": list(self.h_s_range), "n_range": list(self.n_range),
                "n_pairs": int(len(self.pairs)), "K0": self.K0}


def _tangents(e: np.ndarray, p: np.ndarray):
    """Compression index ``C_c = -de/d(ln p)`` between consecutive points (secant slopes).

    Returned at the mid-points in ``ln p`` with the mid-point void ratio, which makes the secant
    a second-order estimate of the tangent there.
    """
    lp = np.log(p)
    dlp = np.diff(lp)
    cc = -np.diff(e) / dlp
    p_mid = np.exp(0.5 * (lp[1:] + lp[:-1]))
    e_mid = 0.5 * (e[1:] + e[:-1])
    return e_mid, p_mid, cc


def hs_n_from_oedometer(void_ratio, sigma_v, K0: float = K0_THESIS, min_ratio: float = 2.0,
                        p_is_mean: bool = False) -> HsNResult:
    """Granulate hardness ``h_s`` and exponent ``n`` from oedometric loading (thesis Eq. 2.3).

    Herle & Gudehus (Eq. 2.3), for two points 1, 2 of the ``e - ln p`` curve with compression
    indices ``C_c = -de/d(ln p)``::

        n = ln(e_1 C_c2 / (e_2 C_c1)) / ln(p_2 / p_1),     h_s = 3 p (n e / C_c)^(1/n)

    which is exact for ``e = e_0 exp(-(3p/h_s)^n)``. ``C_c`` is taken from the secant between
    consecutive measured points (at their mid-point in ``ln p``); every pair of such mid-points
    whose pressures differ by at least ``min_ratio`` gives one ``(n, h_s)``, and the results are
    averaged as in the thesis (Fig. 2.2b: "different pairs of points ... are used ... and
    averaged"). ``h_s`` of a pair is the mean of its two end points' values.

    Args:
        void_ratio: void ratios of the loading branch (monotonic in stress), -.
        sigma_v: vertical stress (Pa, compression positive); the mean stress
            ``p = sigma_v (1 + 2 K0)/3`` (or ``sigma_v`` itself if ``p_is_mean``).
        K0: assumed lateral stress ratio (0.05 in the thesis, sec. 2.3.2).
        min_ratio: the least pressure ratio ``p_2/p_1`` of a pair (``ln(p2/p1)`` is the
            denominator of ``n``; close pairs amplify measurement noise).
        p_is_mean: ``sigma_v`` already holds the mean stress.

    Returns:
        :class:`HsNResult` with the averages, standard deviations and ranges over pairs.
    """
    e = np.asarray(void_ratio, dtype=float).ravel()
    s = np.asarray(sigma_v, dtype=float).ravel()
    if e.shape != s.shape or e.size < 3:
        raise ValueError("need at least 3 (void ratio, stress) points of equal count")
    p = s if p_is_mean else mean_stress_from_vertical(s, K0)
    keep = p > 0
    e, p = e[keep], p[keep]
    order = np.argsort(p)
    e, p = e[order], p[order]
    # merge repeated pressures (step-loaded tests record several readings per step)
    up, inv = np.unique(p, return_inverse=True)
    e = np.bincount(inv, weights=e) / np.bincount(inv)
    p = up
    e_m, p_m, cc = _tangents(e, p)
    ok = cc > 0
    e_m, p_m, cc = e_m[ok], p_m[ok], cc[ok]
    rows = []
    for i in range(len(p_m)):
        for j in range(i + 1, len(p_m)):
            if p_m[j] / p_m[i] < min_ratio:
                continue
            # Eq. 2.3 (n)
            n = math.log(e_m[i] * cc[j] / (e_m[j] * cc[i])) / math.log(p_m[j] / p_m[i])
            if not 0.0 < n < 1.5:
                continue
            # Eq. 2.3 (h_s), evaluated at both points of the pair
            h1 = 3.0 * p_m[i] * (n * e_m[i] / cc[i]) ** (1.0 / n)
            h2 = 3.0 * p_m[j] * (n * e_m[j] / cc[j]) ** (1.0 / n)
            rows.append((p_m[i], p_m[j], n, 0.5 * (h1 + h2)))
    if not rows:
        raise ValueError("no pair of points with a pressure ratio >= min_ratio gave 0 < n < 1.5;"
                         " the curve needs to span a wider pressure range")
    arr = np.array(rows)
    return _summarise(arr, K0)


def _summarise(arr: np.ndarray, K0: float) -> HsNResult:
    n = arr[:, 2]
    h = arr[:, 3]
    # h_s spans orders of magnitude across materials: average it geometrically
    return HsNResult(h_s=float(np.exp(np.mean(np.log(h)))), n=float(np.mean(n)),
                     h_s_std=float(np.std(h)), n_std=float(np.std(n)),
                     h_s_range=(float(h.min()), float(h.max())),
                     n_range=(float(n.min()), float(n.max())), pairs=arr, K0=K0)


def oedometer_loading_branch(recording) -> tuple[np.ndarray, np.ndarray]:
    """(void ratio, vertical stress Pa) of the first loading branch of an oedometer recording.

    The branch runs from the start to the first maximum of ``axial_stress_Pa``; unloading and
    reloading are dropped (Eq. 2.3 describes virgin compression).
    """
    cols = recording.columns
    for key in ("axial_stress_Pa", "void_ratio"):
        if key not in cols:
            raise ValueError(f"oedometer recording {recording.test!r} lacks column {key!r}")
    s = np.asarray(cols["axial_stress_Pa"], dtype=float)
    e = np.asarray(cols["void_ratio"], dtype=float)
    k = int(np.argmax(s))
    return e[: k + 1], s[: k + 1]


def hs_n_from_recordings(recordings: Sequence, K0: float = K0_THESIS,
                         min_ratio: float = 2.0, use_radial: bool = False) -> HsNResult:
    """Eq. 2.3 on replicate oedometer recordings, pooled over all tests and pairs (sec. 2.3.2).

    The thesis ran three replicates per sample and averaged ``h_s`` and ``n`` over tests and
    point pairs. With ``use_radial`` the measured ``radial_stress_Pa`` replaces the ``K0``
    assumption (``p = (sigma_a + 2 sigma_r)/3``).
    """
    rows = []
    for rec in recordings:
        e, s = oedometer_loading_branch(rec)
        if use_radial:
            k = len(s)
            p = (s + 2.0 * np.asarray(rec.columns["radial_stress_Pa"], dtype=float)[:k]) / 3.0
            res = hs_n_from_oedometer(e, p, K0=K0, min_ratio=min_ratio, p_is_mean=True)
        else:
            res = hs_n_from_oedometer(e, s, K0=K0, min_ratio=min_ratio)
        rows.append(res.pairs)
    if not rows:
        raise ValueError("no oedometer recordings given")
    return _summarise(np.vstack(rows), K0)


@dataclasses.dataclass(frozen=True)
class EdResult:
    """``e_d0`` (-) from Eq. 2.4 at the highest pressure, and the value at every point."""

    e_d0: float
    p_used: float
    per_point: np.ndarray

    def as_dict(self) -> dict:
        return {"e_d0": self.e_d0, "p_used_Pa": self.p_used,
                "per_point": [float(v) for v in self.per_point]}


def e_d0_from_densest(e_min, sigma_v, h_s: float, n: float, K0: float = K0_THESIS,
                      p_is_mean: bool = False) -> EdResult:
    """Minimum void ratio at zero pressure from the densest states under load (thesis Eq. 2.4).

    Eq. 2.4 with ``-sigma_kk = 3p``: ``e_d / e_d0 = exp(-(3p/h_s)^n)``, so
    ``e_d0 = e_min exp((3p/h_s)^n)``. Bauer notes the relation fails as the pressure goes to 0
    or infinity, so, as the thesis did, the point at the *highest* pressure is used; the
    per-point values show how consistent the data are with ``h_s, n``.

    Args:
        e_min: minimum void ratios (e.g. ``rho_p/rho_b,max - 1`` from vibratory table tests).
        sigma_v: applied vertical stress of each test (Pa); ``p = sigma_v (1 + 2 K0)/3``.
        h_s: granulate hardness (Pa), from :func:`hs_n_from_oedometer`.
        n: exponent, from the same.
        K0: lateral stress ratio assumed for the mean stress.
        p_is_mean: ``sigma_v`` already holds the mean stress.
    """
    e = np.atleast_1d(np.asarray(e_min, dtype=float))
    s = np.atleast_1d(np.asarray(sigma_v, dtype=float))
    if e.shape != s.shape:
        raise ValueError("e_min and sigma_v must have the same length")
    if h_s <= 0 or not 0 < n < 1.5:
        raise ValueError(f"invalid h_s={h_s}, n={n}")
    p = s if p_is_mean else mean_stress_from_vertical(s, K0)
    # Eq. 2.4
    per = e * np.exp((3.0 * np.maximum(p, 0.0) / h_s) ** n)
    k = int(np.argmax(p))
    return EdResult(e_d0=float(per[k]), p_used=float(p[k]), per_point=per)


@dataclasses.dataclass(frozen=True)
class IndexResult:
    """``e_max`` and the zero-pressure void ratios it gives: ``e_c0 = e_max``, ``e_i0``."""

    e_max: float
    e_c0: float
    e_i0: float
    ratio: float

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


def e_c0_e_i0_from_index(min_bulk_densities, particle_density: float,
                         ratio: float = 1.2) -> IndexResult:
    """``e_c0 ~ e_max`` from the loosest index packing, ``e_i0 = ratio e_max`` (sec. 2.3.2-2.3.3).

    The thesis poured samples several ways (funnel, tube, "rainfall") and took the loosest,
    ``e_max = rho_p / min(rho_b) - 1``; ``e_c0 ~ e_max`` (Herle & Gudehus) and
    ``e_i0 / e_max = 1.2 - 1.3`` (1.3 for as-ground, 1.2 for engineered pine).

    Args:
        min_bulk_densities: bulk densities of the loose preparations (kg/m3); the smallest wins.
        particle_density: ``rho_p`` (kg/m3).
        ratio: ``e_i0 / e_max``; a warning is issued outside 1.2-1.3.
    """
    rho = np.atleast_1d(np.asarray(min_bulk_densities, dtype=float))
    e_max = float(void_ratio_from_density(rho.min(), particle_density))
    if ratio <= 1.0:
        raise ValueError(f"e_i0/e_max ratio {ratio} must exceed 1")
    if not 1.2 - 1e-9 <= ratio <= 1.3 + 1e-9:
        warnings.warn(f"e_i0/e_max = {ratio} outside the 1.2-1.3 of Herle & Gudehus", stacklevel=2)
    return IndexResult(e_max=e_max, e_c0=e_max, e_i0=ratio * e_max, ratio=ratio)
