"""Critical-state friction angle and peak exponent from ring-shear data (thesis sec. 2.3.3).

Steps 5 and 6 of the thesis workflow, in SI units (stress in Pa, compression positive):

* :func:`ring_shear_friction_angle` — the Mohr-Coulomb line ``tau_c = sigma_v tan(phi_rs)``
  through the measured critical states (Fig. 2.5b-c),
* the map from the ring-shear angle ``phi_rs`` to the triaxial ``phi_c`` that the model uses,
  either with Eq. 2.6 at a given Lode angle (:func:`biomassfe.calibration.lode.phi_tc_from_phi_rs`)
  or, as the thesis actually did, by simulation (:func:`phi_c_from_ring_shear_simulation`):
  the shear zone of the ring shear behaves like a single element in plane-strain simple shear
  at constant normal stress, so ``phi_c`` is the value for which the simulated critical stress
  ratio ``tau / sigma_n`` equals ``tan(phi_rs)``,
* :func:`fit_alpha_peak_strength` — ``alpha`` from the peak strengths ``tau_p`` of dense samples
  (Fig. 2.6) by a bounded scalar fit of simulated simple-shear peaks.

Every simulation goes through the single-element lab: the simple shear is the lab's
:func:`biomassfe.lab.programs.simple_shear` (oedometric consolidation, then shear at constant
normal stress with zero lateral strain), so there is one definition of simple shear.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import numpy as np
from scipy import optimize

import constitutive

from .core import resolve_start
from .fit import ScalarFit, scalar_search
from .lode import lode_angle

__all__ = [
    "CriticalShear",
    "PhiMapping",
    "RingShearLine",
    "critical_stress_ratio",
    "fit_alpha_peak_strength",
    "peak_stress_ratio",
    "phi_c_from_ring_shear_simulation",
    "ring_shear_friction_angle",
    "simple_shear_history",
]


@dataclasses.dataclass(frozen=True)
class RingShearLine:
    """Mohr-Coulomb line through ring-shear critical states: ``tau = c + sigma tan(phi)``."""

    phi: float  # deg
    cohesion: float  # Pa (0 when forced through the origin)
    r2: float

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


def ring_shear_friction_angle(sigma_v, tau_c, through_origin: bool = True) -> RingShearLine:
    """Friction angle of the critical states ``(sigma_v, tau_c)`` (Pa, Pa), thesis Fig. 2.5b-c.

    The thesis linearises the critical-state points with the Mohr-Coulomb law
    ``tau_c = sigma_v tan(phi_c^rs)``, i.e. a least-squares line through the origin
    (``tan phi = sum(sigma tau) / sum(sigma^2)``); ``through_origin=False`` also fits a cohesion.
    """
    s = np.asarray(sigma_v, dtype=float).ravel()
    t = np.asarray(tau_c, dtype=float).ravel()
    if s.shape != t.shape or s.size < (1 if through_origin else 2):
        raise ValueError("need matching sigma_v and tau_c arrays (>= 2 points for a cohesion)")
    if np.any(s <= 0):
        raise ValueError("normal stresses must be positive (compression positive, Pa)")
    if through_origin:
        slope = float(np.dot(s, t) / np.dot(s, s))
        c = 0.0
    else:
        slope, c = (float(v) for v in np.polyfit(s, t, 1))
    pred = c + slope * s
    ss_tot = float(np.sum((t - t.mean()) ** 2))
    r2 = 1.0 - float(np.sum((t - pred) ** 2)) / ss_tot if ss_tot > 0 else 1.0
    return RingShearLine(phi=math.degrees(math.atan(slope)), cohesion=c, r2=r2)


def simple_shear_history(model, sigma_n: float, e0: float, shear_strain: float = 2.0,
                         rows: int = 60, pre_shear_normal_stress: float | None = None,
                         pre_shear_strain: float | None = None):
    """Plane-strain simple shear at constant normal stress ``sigma_n`` (Pa).

    The lab's :func:`biomassfe.lab.programs.simple_shear`: oedometric consolidation from
    10 Pa at void ratio ``e0`` to the normal stress, then shear by ``shear_strain``; with
    ``pre_shear_normal_stress`` (Pa) and ``pre_shear_strain`` the pre-shear of Fig. 2.5(a)
    comes first. Steps are ``shear_strain / (2 rows)`` (the model's substepping controls the
    accuracy within them). Returns the lab's :class:`~biomassfe.lab.program.History` of the
    *last* shearing stage only (stress tensors, tension positive; ``x`` normal, ``y`` shear).
    """
    from biomassfe.lab import programs
    from biomassfe.lab.driver import run_element

    if sigma_n <= 0 or e0 <= 0 or shear_strain <= 0:
        raise ValueError("sigma_n, e0 and shear_strain must be positive")
    prog = programs.simple_shear(
        float(sigma_n), float(shear_strain), e0=float(e0), rows_per_stage=int(rows),
        max_strain_step=min(0.1, float(shear_strain) / (2.0 * rows)),
        pre_shear_normal_stress_Pa=pre_shear_normal_stress, pre_shear_strain=pre_shear_strain)
    hist = run_element(model, prog)
    last = hist.stage == hist.stage[-1]
    hist.stress = hist.stress[last]
    hist.void_ratio = hist.void_ratio[last]
    return hist


@dataclasses.dataclass(frozen=True, kw_only=True)
class CriticalShear:
    """The end of a long simple shear: ``tau/sigma_n``, the Lode angle (deg), void ratio."""

    ratio: float
    lode_angle: float
    void_ratio: float
    drift: float  # relative change of the ratio over the last 20 % of the shear
    shear_strain: float


def _stress_ratios(hist, measure: str = "tau/sigma_n") -> np.ndarray:
    s = hist.stress
    if measure == "tau/sigma_n":
        return s[:, 0, 1] / s[:, 0, 0]  # both tension positive: the signs cancel
    if measure == "tau/p":
        return s[:, 0, 1] / (np.trace(s, axis1=1, axis2=2) / 3.0)
    raise ValueError(f"measure {measure!r}: allowed 'tau/sigma_n' or 'tau/p'")


def critical_stress_ratio(model, sigma_n: float = 5e3, e0: float | None = None,
                          shear_strain: float = 2.0, rows: int = 60, tol: float = 2e-3,
                          max_strain: float = 16.0, measure: str = "tau/sigma_n"
                          ) -> CriticalShear:
    """Critical state of plane-strain simple shear at constant ``sigma_n`` (Pa).

    Starts from void ratio ``e0`` before consolidation (default: the critical void ratio
    ``e_c`` at the 10 Pa start, which shortens the transient) and doubles the shear strain
    until ``tau/sigma_n`` changes by less than ``tol`` (relative) over the last 20 % of the
    shear, up to ``max_strain``.
    ``measure``: ``"tau/sigma_n"`` (shear over normal stress) or ``"tau/p"`` (over mean stress).
    """
    p = model.params
    if e0 is None:
        e0 = float(p.limit_void_ratios(10.0)[1])
    g = shear_strain
    while True:
        hist = simple_shear_history(model, sigma_n, e0, g, rows)
        r = np.abs(_stress_ratios(hist, measure))
        k = int(0.8 * (len(r) - 1))
        drift = abs(r[-1] - r[k]) / max(abs(r[-1]), 1e-12)
        if drift <= tol or 2.0 * g > max_strain:
            break
        g *= 2.0
    theta = float(lode_angle(hist.stress[-1]))
    return CriticalShear(ratio=float(r[-1]), lode_angle=theta,
                         void_ratio=float(hist.void_ratio[-1]), drift=float(drift),
                         shear_strain=float(g))


@dataclasses.dataclass(frozen=True, kw_only=True)
class PhiMapping:
    """``phi_c`` (deg, triaxial) whose simulated simple-shear critical ratio is ``tan(phi_rs)``."""

    phi_rs: float
    phi_c: float
    ratio: float
    lode_angle: float
    n_simulations: int

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


def phi_c_from_ring_shear_simulation(phi_rs: float, params="pine-as-ground",
                                     model_name: str = "hypoplastic", sigma_n: float = 5e3,
                                     bracket: tuple[float, float] | None = None,
                                     xtol: float = 0.01, measure: str = "tau/sigma_n",
                                     **shear) -> PhiMapping:
    """Triaxial ``phi_c`` from a ring-shear angle by single-element simulation (sec. 2.3.3).

    The thesis found that the stress state in the shear zone of a 3D ring-shear model matches
    a single element in plane-strain simple shear, and mapped the measured ``phi_c^rs`` to the
    model's ``phi_c^tc`` with such simulations. Here ``phi_c`` is the root of
    ``tau/sigma_n (phi_c) = tan(phi_rs)``, ``tau/sigma_n`` being the simulated critical stress
    ratio (:func:`critical_stress_ratio`), found by Brent's method within ``bracket`` (default
    ``(phi_rs - 5, 75)`` deg). The other parameters come from ``params`` (a set name, mapping or
    dataclass); ``alpha`` and the densities barely matter at the critical state.

    ``measure`` is the simulated quantity set equal to ``tan(phi_rs)``: ``"tau/sigma_n"`` (the
    ring shear's own definition, the default) or ``"tau/p"`` (shear stress over the mean stress,
    a diagnostic variant).

    Finding (``tests/calibration/test_ring_shear.py``), with the thesis's pine parameters:
    ``tau/sigma_n`` maps 39.2 -> 50.7 deg (as-ground) and 40.8 -> 54.8 deg (engineered), not
    the thesis's 47.3 / 49.6 deg; ``"tau/p"`` gives 47.8 / 51.9 deg. The critical state of
    plane-strain simple shear reached by this model has a Lode angle of 0 deg (not 20 deg), and
    ``tau/sigma_n`` grows only slowly with ``phi_c`` (about 0.4 deg per deg near 47 deg), which
    is why a 1.6 deg difference in ``phi_rs`` becomes 4 deg in ``phi_c``. For soft pine the
    ratio also depends a little on ``sigma_n`` (38.3 deg at 1 kPa, 37.6 deg at 20 kPa for
    ``phi_c`` = 47.3): the Jaumann spin term is not small against the stiffness when
    ``(3p/h_s)^n`` ~ 0.5. The thesis's numbers are reproduced by Eq. 2.6 with the opposite sign
    of the Lode angle (:mod:`.lode`), not by this simulation.
    """
    start = resolve_start(model_name, params)
    cls = constitutive.model_class(model_name)
    target = math.tan(math.radians(phi_rs))
    count = {"n": 0}
    last: dict = {}

    def g(phi):
        count["n"] += 1
        model = cls(dataclasses.replace(start, phi_c=float(phi)))
        cs = critical_stress_ratio(model, sigma_n=sigma_n, measure=measure, **shear)
        last[float(phi)] = cs
        return cs.ratio - target

    lo, hi = bracket if bracket is not None else (max(phi_rs - 5.0, 5.0), 75.0)
    glo, ghi = g(lo), g(hi)
    if glo * ghi > 0:
        raise ValueError(f"the simulated critical ratio does not reach tan({phi_rs} deg) = "
                         f"{target:.4f} for phi_c in [{lo}, {hi}] deg (ends: "
                         f"{glo + target:.4f}, {ghi + target:.4f})")
    phi = optimize.brentq(g, lo, hi, xtol=xtol)
    cs = last.get(float(phi)) or critical_stress_ratio(
        cls(dataclasses.replace(start, phi_c=float(phi))), sigma_n=sigma_n, measure=measure,
        **shear)
    return PhiMapping(phi_rs=float(phi_rs), phi_c=float(phi), ratio=cs.ratio,
                      lode_angle=cs.lode_angle, n_simulations=count["n"])


def peak_stress_ratio(model, sigma_n: float, e0: float, shear_strain: float = 0.3,
                      rows: int = 40, pre_shear_normal_stress: float | None = None,
                      pre_shear_strain: float | None = None) -> float:
    """Largest ``tau/sigma_n`` of simple shear at constant ``sigma_n`` (Pa).

    ``e0`` is the void ratio before the oedometric consolidation to ``sigma_n`` (or to the
    pre-shear normal stress, see :func:`simple_shear_history`); the peak is taken over the
    last shearing stage.
    """
    hist = simple_shear_history(model, sigma_n, e0, shear_strain, rows,
                                pre_shear_normal_stress, pre_shear_strain)
    return float(np.max(np.abs(_stress_ratios(hist))))


def fit_alpha_peak_strength(sigma_v: Sequence[float], tau_p: Sequence[float], e0,
                            params="pine-as-ground", model_name: str = "hypoplastic",
                            bounds: tuple[float, float] = (0.02, 1.0), shear_strain: float = 0.3,
                            n_scan: int = 7, xatol: float = 2e-3,
                            pre_shear_normal_stress=None,
                            pre_shear_strain: float | None = None) -> ScalarFit:
    """``alpha`` from simple-shear peak strengths of dense samples (thesis sec. 2.3.3, Fig. 2.6).

    Each ``(sigma_v, tau_p)`` pair (Pa) is simulated as simple shear at constant ``sigma_v``
    from void ratio ``e0`` before consolidation (one value, or one per pair), optionally after
    the pre-shear of Fig. 2.5(a) (``pre_shear_normal_stress``: one value or one per pair, Pa;
    ``pre_shear_strain``), which is how the thesis's samples became dense; ``alpha``
    minimises the RMSE of ``tau_p / sigma_v`` (a coarse scan over ``bounds`` as in the
    thesis's "suite of values", then a bounded Brent refinement). Values of ``alpha`` that
    make the parameters invalid (``h_i <= 0``) or a simulation fail are no candidates (the
    optimiser backs off them; ``ScalarFit.failed`` says why when every one fails).
    ``ScalarFit.rmse`` is in units of the stress ratio.
    """
    s = np.asarray(sigma_v, dtype=float).ravel()
    t = np.asarray(tau_p, dtype=float).ravel()
    if s.shape != t.shape or s.size == 0:
        raise ValueError("sigma_v and tau_p must be matching non-empty arrays")
    e = np.broadcast_to(np.asarray(e0, dtype=float), s.shape)
    pre = (np.broadcast_to(np.asarray(pre_shear_normal_stress, dtype=float), s.shape)
           if pre_shear_normal_stress is not None else [None] * s.size)
    start = resolve_start(model_name, params)
    cls = constitutive.model_class(model_name)
    meas = t / s
    count = {"n": 0}

    def score(a):
        count["n"] += 1
        try:
            model = cls(dataclasses.replace(start, alpha=float(a)))
            sim = np.array([peak_stress_ratio(model, si, ei, shear_strain,
                                              pre_shear_normal_stress=None if pi is None
                                              else float(pi), pre_shear_strain=pre_shear_strain)
                            for si, ei, pi in zip(s, e, pre, strict=True)])
        except Exception as exc:  # noqa: BLE001 - invalid alpha or failed simulation
            return None, f"alpha = {a:g}: {str(exc) or type(exc).__name__}"
        if not np.all(np.isfinite(sim)):
            return None, f"alpha = {a:g}: a simulated peak stress ratio is not finite"
        return float(np.sqrt(np.mean((sim - meas) ** 2))), None

    return scalar_search(score, "alpha", float(start.alpha), bounds, n_scan, xatol, count)
