"""Gudehus-Bauer hypoplasticity (thesis sec. 2.2, Table 2.1), tension positive.

Rate equation (Table 2.1), with ``s_hat = sigma / tr(sigma)`` and ``s_hat* = s_hat - I/3``::

    sigma_jaumann = f_s [ a1^2 D + s_hat (s_hat : D) + f_d a1 (s_hat + s_hat*) |D| ]
    1/a1 = c1 + c2 |s_hat*| (1 + cos 3 theta)
    c1 = sqrt(3/8) (3 - sin phi_c) / sin phi_c,   c2 = 3/8 (3 + sin phi_c) / sin phi_c
    cos 3 theta = -sqrt(6) tr(s_hat*^3) / |s_hat*|^3          (-1 in triaxial compression)
    e_i/e_i0 = e_c/e_c0 = e_d/e_d0 = exp(-(-tr sigma / h_s)^n)
    f_d = ((e - e_d)/(e_c - e_d))^alpha,   f_e = (e_c/e)^beta
    f_b = (e_i0/e_c0)^beta h_s/(n h_i) (1 + e_i)/e_i (-tr sigma/h_s)^(1-n),   f_s = f_b f_e
    h_i = 1/c1^2 + 1/3 - ((e_i0 - e_d0)/(e_c0 - e_d0))^alpha / (c1 sqrt 3)
    de/dt = (1 + e) tr D   (integrated exactly over a step: 1 + e = (1 + e0) exp(tr D dt))

``h_i`` carries a minus sign before the alpha term (Table 2.1 prints a plus): only with the
minus sign does isotropic compression from the loosest state follow ``e = e_i(p)``, which
``tests/constitutive/test_hypoplastic.py`` checks.

Time integration. ``update`` advances the stress with the rate above plus the Jaumann spin
term ``W sigma - sigma W`` (D and W held constant over the step):

* ``integrator="euler"``: one forward-Euler step, as in the thesis (its VUMAT); the result
  depends on the step size (sec. 2.5.1),
* ``integrator="adaptive"``: modified Euler (Heun) substepping with a local error estimate,
  per point, until the relative stress error of each substep is below ``rtol``. The result then
  converges as ``rtol`` shrinks and no longer depends on the solver's step size.

Vanishing stress (free surface, free fall below an outlet). The model is singular at zero
stress (``s_hat = sigma / tr sigma``). A point whose mean pressure would fall below ``p_floor``
is *detached*: its stress is set to the isotropic floor ``-p_floor I`` (grains out of contact
carry no load; the floor keeps the barotropy factor defined), and its ``detached`` flag is set.
Its void ratio keeps following the kinematics exactly. A point looser than the loosest packing
at the floor pressure, ``e > e_i(p_floor)`` (material spread out in free fall), stays detached
and carries no load until compression brings its void ratio back to ``e_i(p_floor)``: only
then do the grains touch again and the model resumes from the floor stress. In the state
factors the void ratio is clipped to ``[e_d(p), e_i(p)]`` so ``f_d`` and ``f_e`` stay real.
With :attr:`Hypoplastic.densest_limit` (flows of a loose charge) a point denser than the
densest state at its pressure, ``e < e_d(p)``, gets the pressure at which its void ratio is the
densest one, ``p_d = h_s / 3 (ln(e_d0 / e))^(1/n)``.
An update never returns NaN: a state that cannot be continued (void ratio <= 0, overflow)
raises :class:`~constitutive.base.UpdateError` naming the point.
"""

from __future__ import annotations

import dataclasses
import math

import numba
import numpy as np

from .base import (
    MAJORITY,
    RESET,
    STRESS_AND_VOID_RATIO,
    MaterialModel,
    ParameterError,
    State,
    UpdateError,
    UpdateResult,
    Variable,
    bound,
    check_bounds,
    register,
)

_INTEGRATORS = ("euler", "adaptive")


@dataclasses.dataclass(frozen=True, kw_only=True)
class HypoplasticParameters:
    """Gudehus-Bauer parameters (SI, angles in degrees) and integration settings."""

    phi_c: float = bound(0.0, 90.0, unit="deg", doc="critical friction angle (triaxial)",
                         default=47.3)
    h_s: float = bound(0.0, None, unit="Pa", doc="granulate hardness", default=187.6e3)
    n: float = bound(0.0, 1.0, doc="pressure-sensitivity exponent", default=0.30)
    e_d0: float = bound(0.0, None, doc="minimum void ratio at zero pressure", default=0.50)
    e_c0: float = bound(0.0, None, doc="critical void ratio at zero pressure", default=1.06)
    e_i0: float = bound(0.0, None, doc="maximum void ratio at zero pressure", default=1.38)
    alpha: float = bound(0.0, None, lo_open=False, doc="peak-critical exponent", default=0.3)
    beta: float = bound(0.0, None, lo_open=False, doc="stiffness exponent", default=1.0)
    particle_density: float = bound(0.0, None, unit="kg/m3", default=430.0)
    p_floor: float = bound(0.0, None, unit="Pa", doc="detachment pressure", default=1.0)
    integrator: str = "adaptive"
    rtol: float = bound(0.0, 0.1, hi_open=False, doc="substep tolerance", default=1e-4)
    max_substeps: int = bound(0.0, None, doc="substeps allowed per point and step",
                              default=10000)

    def __post_init__(self):
        check_bounds(self, "hypoplastic")
        if not self.e_d0 < self.e_c0 < self.e_i0:
            bad = "e_c0" if self.e_c0 <= self.e_d0 else "e_i0" if self.e_i0 <= self.e_c0 else "e_d0"
            raise ParameterError(
                bad, getattr(self, bad),
                f"e_d0 < e_c0 < e_i0 (got e_d0={self.e_d0}, e_c0={self.e_c0}, e_i0={self.e_i0})",
                "hypoplastic")
        if self.h_i <= 0.0:
            raise ParameterError(
                "alpha", self.alpha,
                "values giving h_i > 0 (isotropic stiffness of the loosest state), here "
                f"h_i = {self.h_i:.4g}", "hypoplastic")
        if self.integrator not in _INTEGRATORS:
            raise ParameterError("integrator", self.integrator, f"one of {_INTEGRATORS}",
                                 "hypoplastic")

    # derived constants -------------------------------------------------------------------
    @property
    def c1(self) -> float:
        s = math.sin(math.radians(self.phi_c))
        return math.sqrt(3.0 / 8.0) * (3.0 - s) / s

    @property
    def c2(self) -> float:
        s = math.sin(math.radians(self.phi_c))
        return 3.0 / 8.0 * (3.0 + s) / s

    @property
    def h_i(self) -> float:
        r = ((self.e_i0 - self.e_d0) / (self.e_c0 - self.e_d0)) ** self.alpha
        return 1.0 / self.c1**2 + 1.0 / 3.0 - r / (self.c1 * math.sqrt(3.0))

    def limit_void_ratios(self, p):
        """(e_d, e_c, e_i) at mean pressure ``p`` (Pa, compression positive), Table 2.1."""
        f = np.exp(-((3.0 * np.maximum(p, 0.0) / self.h_s) ** self.n))
        return self.e_d0 * f, self.e_c0 * f, self.e_i0 * f

    def as_array(self) -> np.ndarray:
        """Packed constants for the compiled kernels."""
        k_b = (self.e_i0 / self.e_c0) ** self.beta * self.h_s / (self.n * self.h_i)
        e_i_floor = float(self.limit_void_ratios(self.p_floor)[2])
        return np.array([self.c1, self.c2, self.h_s, self.n, self.e_d0, self.e_c0, self.e_i0,
                         self.alpha, self.beta, self.h_i, self.p_floor, k_b, e_i_floor],
                        dtype=float)


# -- compiled per-point kernels ---------------------------------------------------------------
# Parameters are packed in ``prm`` (see HypoplasticParameters.as_array). A point's stress is
# kept as 6 scalars (xx, yy, zz, xy, yz, xz), the rate of deformation likewise, and the spin as
# 3 scalars (w_xy, w_yz, w_xz) with W = [[0, wxy, wxz], [-wxy, 0, wyz], [-wxz, -wyz, 0]].

@numba.njit(cache=True, error_model="numpy")
def _factors(tr, e, prm):
    """Stiffness f_s and density factor f_d at trace ``tr`` < 0 and void ratio ``e``."""
    h_s, n, e_d0, e_c0, e_i0, alpha, beta, k_b = (prm[2], prm[3], prm[4], prm[5], prm[6],
                                                  prm[7], prm[8], prm[11])
    x = -tr / h_s
    xn = math.exp(n * math.log(x))  # x**n, one log for both powers of x
    f = math.exp(-xn)
    e_d = e_d0 * f
    e_c = e_c0 * f
    e_i = e_i0 * f
    ee = min(max(e, e_d), e_i)
    f_d = ((ee - e_d) / (e_c - e_d)) ** alpha
    f_e = (e_c / ee) ** beta
    # k_b = (e_i0/e_c0)^beta h_s / (n h_i); x^(1-n) = x / x^n
    f_b = k_b * (1.0 + e_i) / e_i * (x / xn)
    return f_b * f_e, f_d


@numba.njit(cache=True, error_model="numpy")
def _rate(s0, s1, s2, s3, s4, s5, e, d0, d1, d2, d3, d4, d5, w0, w1, w2, prm):
    """Stress rate (Jaumann + spin) and void-ratio rate at one point."""
    c1 = prm[0]
    c2 = prm[1]
    tr = s0 + s1 + s2
    f_s, f_d = _factors(tr, e, prm)
    # normalised stress and its deviator
    h0 = s0 / tr
    h1 = s1 / tr
    h2 = s2 / tr
    h3 = s3 / tr
    h4 = s4 / tr
    h5 = s5 / tr
    t0 = h0 - 1.0 / 3.0
    t1 = h1 - 1.0 / 3.0
    t2 = h2 - 1.0 / 3.0
    ns2 = t0 * t0 + t1 * t1 + t2 * t2 + 2.0 * (h3 * h3 + h4 * h4 + h5 * h5)
    if ns2 > 1e-30:
        det = (t0 * (t1 * t2 - h4 * h4) - h3 * (h3 * t2 - h4 * h5) + h5 * (h3 * h4 - t1 * h5))
        # tr(t^3) = 3 det(t) for a traceless tensor
        c3 = -3.0 * math.sqrt(6.0) * det / (ns2 * math.sqrt(ns2))
        c3 = min(max(c3, -1.0), 1.0)
        a1 = 1.0 / (c1 + c2 * math.sqrt(ns2) * (1.0 + c3))
    else:
        a1 = 1.0 / c1
    hd = h0 * d0 + h1 * d1 + h2 * d2 + 2.0 * (h3 * d3 + h4 * d4 + h5 * d5)
    nd = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2 + 2.0 * (d3 * d3 + d4 * d4 + d5 * d5))
    a2 = a1 * a1
    g = f_d * a1 * nd
    r0 = f_s * (a2 * d0 + h0 * hd + g * (h0 + t0))
    r1 = f_s * (a2 * d1 + h1 * hd + g * (h1 + t1))
    r2 = f_s * (a2 * d2 + h2 * hd + g * (h2 + t2))
    r3 = f_s * (a2 * d3 + h3 * hd + g * (2.0 * h3))
    r4 = f_s * (a2 * d4 + h4 * hd + g * (2.0 * h4))
    r5 = f_s * (a2 * d5 + h5 * hd + g * (2.0 * h5))
    # spin: (W s - s W), W = [[0, w0, w2], [-w0, 0, w1], [-w2, -w1, 0]]
    r0 += 2.0 * (w0 * s3 + w2 * s5)
    r1 += 2.0 * (-w0 * s3 + w1 * s4)
    r2 += 2.0 * (-w2 * s5 - w1 * s4)
    r3 += w0 * (s1 - s0) + w2 * s4 + w1 * s5
    r4 += w1 * (s2 - s1) - w0 * s5 - w2 * s3
    r5 += w2 * (s2 - s0) + w0 * s4 - w1 * s3
    edot = (1.0 + e) * (d0 + d1 + d2)
    return r0, r1, r2, r3, r4, r5, edot


@numba.njit(cache=True, error_model="numpy")
def _update_kernel(S, E, Dm, Wm, dt, prm, adaptive, rtol, max_sub, detached, nsub, densest):
    """Advance every point over ``dt`` (``densest``: the densest-state limit of
    :attr:`Hypoplastic.densest_limit`).

    Returns (points that hit ``max_sub`` above ``rtol``, index of the first point whose new
    state is not finite or has e <= 0, or -1).
    """
    p_floor = prm[10]
    n_fail = 0
    first_bad = -1
    for i in range(S.shape[0]):
        s0 = S[i, 0, 0]
        s1 = S[i, 1, 1]
        s2 = S[i, 2, 2]
        s3 = 0.5 * (S[i, 0, 1] + S[i, 1, 0])
        s4 = 0.5 * (S[i, 1, 2] + S[i, 2, 1])
        s5 = 0.5 * (S[i, 0, 2] + S[i, 2, 0])
        e = E[i]
        d0 = Dm[i, 0, 0]
        d1 = Dm[i, 1, 1]
        d2 = Dm[i, 2, 2]
        d3 = 0.5 * (Dm[i, 0, 1] + Dm[i, 1, 0])
        d4 = 0.5 * (Dm[i, 1, 2] + Dm[i, 2, 1])
        d5 = 0.5 * (Dm[i, 0, 2] + Dm[i, 2, 0])
        w0 = 0.5 * (Wm[i, 0, 1] - Wm[i, 1, 0])
        w1 = 0.5 * (Wm[i, 1, 2] - Wm[i, 2, 1])
        w2 = 0.5 * (Wm[i, 0, 2] - Wm[i, 2, 0])
        det = False
        floor_tr = -3.0 * p_floor
        if s0 + s1 + s2 > floor_tr:
            # a detached point re-enters the model from the isotropic floor
            s0 = -p_floor
            s1 = -p_floor
            s2 = -p_floor
            s3 = 0.0
            s4 = 0.0
            s5 = 0.0
        count = 0
        if e > prm[12]:
            # looser than the loosest packing at the floor pressure: grains out of contact
            # (e.g. after free fall); they touch again once compression brings e down to it
            det = True
        elif not adaptive:
            r0, r1, r2, r3, r4, r5, ed = _rate(s0, s1, s2, s3, s4, s5, e, d0, d1, d2, d3, d4, d5,
                                               w0, w1, w2, prm)
            s0 += dt * r0
            s1 += dt * r1
            s2 += dt * r2
            s3 += dt * r3
            s4 += dt * r4
            s5 += dt * r5
            e += dt * ed
            count = 1
            if s0 + s1 + s2 > floor_tr:
                det = True
        else:
            T = 0.0
            h = 1.0
            while T < 1.0:
                if h > 1.0 - T:
                    h = 1.0 - T
                hdt = h * dt
                a0, a1_, a2, a3, a4, a5, ea = _rate(s0, s1, s2, s3, s4, s5, e, d0, d1, d2, d3,
                                                    d4, d5, w0, w1, w2, prm)
                u0 = s0 + hdt * a0
                u1 = s1 + hdt * a1_
                u2 = s2 + hdt * a2
                u3 = s3 + hdt * a3
                u4 = s4 + hdt * a4
                u5 = s5 + hdt * a5
                ue = e + hdt * ea
                count += 1
                if u0 + u1 + u2 > floor_tr:
                    # even the Euler predictor leaves the admissible range
                    if h * dt * (abs(a0) + abs(a1_) + abs(a2)) < 3.0 * p_floor or count > max_sub:
                        s0, s1, s2, s3, s4, s5, e = u0, u1, u2, u3, u4, u5, ue
                        det = True
                        break
                    h *= 0.25
                    continue
                b0, b1, b2, b3, b4, b5, eb = _rate(u0, u1, u2, u3, u4, u5, ue, d0, d1, d2, d3,
                                                   d4, d5, w0, w1, w2, prm)
                v0 = s0 + 0.5 * hdt * (a0 + b0)
                v1 = s1 + 0.5 * hdt * (a1_ + b1)
                v2 = s2 + 0.5 * hdt * (a2 + b2)
                v3 = s3 + 0.5 * hdt * (a3 + b3)
                v4 = s4 + 0.5 * hdt * (a4 + b4)
                v5 = s5 + 0.5 * hdt * (a5 + b5)
                ve = e + 0.5 * hdt * (ea + eb)
                q0 = b0 - a0
                q1 = b1 - a1_
                q2 = b2 - a2
                q3 = b3 - a3
                q4 = b4 - a4
                q5 = b5 - a5
                err = 0.5 * hdt * math.sqrt(q0 * q0 + q1 * q1 + q2 * q2
                                            + 2.0 * (q3 * q3 + q4 * q4 + q5 * q5))
                size = math.sqrt(v0 * v0 + v1 * v1 + v2 * v2
                                 + 2.0 * (v3 * v3 + v4 * v4 + v5 * v5)) + p_floor
                rel = err / size
                if rel <= rtol or count >= max_sub:
                    if count >= max_sub and rel > rtol:
                        n_fail += 1
                    s0, s1, s2, s3, s4, s5, e = v0, v1, v2, v3, v4, v5, ve
                    T += h
                    if s0 + s1 + s2 > floor_tr:
                        det = True
                        break
                    if count >= max_sub:
                        # finish the rest of the step in one go; flagged above
                        h = 1.0 - T
                        continue
                fac = 0.9 * math.sqrt(rtol / max(rel, 1e-300))
                h *= min(2.0, max(0.1, fac))
        if det:
            s0 = -p_floor
            s1 = -p_floor
            s2 = -p_floor
            s3 = 0.0
            s4 = 0.0
            s5 = 0.0
        # the void ratio follows the kinematics exactly, 1 + e = (1 + e0) exp(tr D t), whether
        # the point stayed in contact or detached part-way through the step
        e = (1.0 + E[i]) * math.exp((d0 + d1 + d2) * dt) - 1.0
        if densest and 0.0 < e < prm[4]:
            # denser than the densest state at its pressure, e < e_d(p): the pressure of the
            # densest compression line at this void ratio, p_d = h_s / 3 (ln(e_d0 / e))^(1/n)
            p = -(s0 + s1 + s2) / 3.0
            if e < prm[4] * math.exp(-math.exp(prm[3] * math.log(max(3.0 * p, 1e-300) / prm[2]))):
                p_d = prm[2] / 3.0 * math.exp(math.log(math.log(prm[4] / e)) / prm[3])
                s0 -= p_d - p
                s1 -= p_d - p
                s2 -= p_d - p
                det = False
        if first_bad < 0 and not (math.isfinite(s0 + s1 + s2 + s3 + s4 + s5) and e > 0.0):
            first_bad = i
        detached[i] = det
        nsub[i] = count
        S[i, 0, 0] = s0
        S[i, 1, 1] = s1
        S[i, 2, 2] = s2
        S[i, 0, 1] = s3
        S[i, 1, 0] = s3
        S[i, 1, 2] = s4
        S[i, 2, 1] = s4
        S[i, 0, 2] = s5
        S[i, 2, 0] = s5
        E[i] = e
    return n_fail, first_bad


@numba.njit(cache=True, error_model="numpy")
def _wave_speed_kernel(S, E, prm, rho_p, out):
    """Upper bound of the P-wave speed from the incremental stiffness (unit |D|)."""
    c1 = prm[0]
    p_floor = prm[10]
    for i in range(S.shape[0]):
        tr = min(S[i, 0, 0] + S[i, 1, 1] + S[i, 2, 2], -3.0 * p_floor)
        e = E[i]
        f_s, f_d = _factors(tr, e, prm)
        ns2 = 0.0
        nh2 = 0.0
        for a in range(3):
            for b in range(3):
                h = S[i, a, b] / tr
                nh2 += h * h
                t = h - (1.0 / 3.0 if a == b else 0.0)
                ns2 += t * t
        a1 = 1.0 / c1  # the largest a1 (c2 term >= 0) bounds the stiffness
        stiff = f_s * (a1 * a1 + nh2 + f_d * a1 * (math.sqrt(nh2) + math.sqrt(ns2)))
        rho = rho_p / (1.0 + e)
        out[i] = math.sqrt(stiff / rho)


def rate_numpy(params: HypoplasticParameters, stress, void_ratio, D, W=None):
    """Stress rate (Pa/s) and void-ratio rate (1/s) of Table 2.1, in plain tensor form.

    This is the readable numpy statement of the equations that the compiled kernel evaluates
    component by component; tests cross-check the two and the benchmark times both. It does
    not apply the detachment rule: ``-tr(stress)/3`` must exceed ``p_floor``.
    """
    sig = np.asarray(stress, dtype=float)
    e = np.asarray(void_ratio, dtype=float)
    D = np.asarray(D, dtype=float)
    n = sig.shape[0]
    W = np.zeros((n, 3, 3)) if W is None else np.asarray(W, dtype=float)
    I = np.eye(3)
    tr = np.einsum("nii->n", sig)
    sh = sig / tr[:, None, None]
    ss = sh - I / 3.0
    ns = np.sqrt(np.einsum("nij,nij->n", ss, ss))
    t3 = np.einsum("nij,njk,nki->n", ss, ss, ss)
    with np.errstate(invalid="ignore", divide="ignore"):
        cos3 = np.where(ns > 1e-15, -np.sqrt(6.0) * t3 / np.maximum(ns, 1e-300) ** 3, -1.0)
    cos3 = np.clip(cos3, -1.0, 1.0)
    a1 = 1.0 / (params.c1 + params.c2 * ns * (1.0 + cos3))
    x = -tr / params.h_s
    f = np.exp(-(x**params.n))
    e_d, e_c, e_i = params.e_d0 * f, params.e_c0 * f, params.e_i0 * f
    ee = np.clip(e, e_d, e_i)
    f_d = ((ee - e_d) / (e_c - e_d)) ** params.alpha
    f_e = (e_c / ee) ** params.beta
    f_b = ((params.e_i0 / params.e_c0) ** params.beta * params.h_s / (params.n * params.h_i)
           * (1.0 + e_i) / e_i * x ** (1.0 - params.n))
    f_s = f_b * f_e
    hd = np.einsum("nij,nij->n", sh, D)
    nd = np.sqrt(np.einsum("nij,nij->n", D, D))
    jaumann = f_s[:, None, None] * (
        (a1**2)[:, None, None] * D + sh * hd[:, None, None]
        + (f_d * a1 * nd)[:, None, None] * (sh + ss))
    sdot = jaumann + W @ sig - sig @ W
    edot = (1.0 + e) * np.einsum("nii->n", D)
    return sdot, edot


@register("hypoplastic")
class Hypoplastic(MaterialModel):
    """Gudehus-Bauer hypoplastic model; see the module docstring for the equations."""

    Parameters = HypoplasticParameters

    def __init__(self, params=None, **overrides):
        super().__init__(params, **overrides)
        self._prm = self.params.as_array()
        #: a point compacted below the densest state at its pressure (``e < e_d(p)``) gets the
        #: pressure of the densest compression line at its void ratio, ``p_d = h_s / 3
        #: (ln(e_d0 / e))^(1/n)`` (off by default, as in the lab: a dense sand is often
        #: recorded below the fitted e_d0). Flows of a material charged looser than e_d0 turn
        #: it on (:class:`biomassfe.scenarios.experiment.Experiment`): at near-zero pressure,
        #: at the no-slip base of a thin flowing layer, a point that keeps detaching under
        #: shear loses its pressure each time and is compacted again from the floor, where it
        #: is soft, down to a void ratio of zero (a ramp at 37 deg, 4 s into the flow)
        self.densest_limit = False

    def state_variables(self):
        # ``substeps`` counts the substeps of the last update at each point (a diagnostic:
        # every update rewrites it, none reads it)
        return {**STRESS_AND_VOID_RATIO, "detached": Variable((), MAJORITY),
                "substeps": Variable((), RESET)}

    def _extra_state(self, n):
        return {"detached": np.zeros(n, dtype=bool), "substeps": np.zeros(n, dtype=np.int64)}

    def initial_state(self, n, stress, void_ratio) -> State:
        state = super().initial_state(n, stress, void_ratio)
        p = -np.trace(state.stress, axis1=1, axis2=2) / 3.0
        low = p < self.params.p_floor
        if low.any():
            # the model cannot start from zero stress (thesis sec. 2.2.2 used 10 Pa)
            state.stress[low] = -self.params.p_floor * np.eye(3)
            state.detached[low] = True
        return state

    def limit_void_ratios(self, state: State):
        """(e_d, e_c, e_i) at each point's current mean pressure."""
        p = -np.trace(state.stress, axis1=1, axis2=2) / 3.0
        return self.params.limit_void_ratios(p)

    def update(self, state: State, D, W, dt: float) -> UpdateResult:
        """Advance ``state`` over ``dt``; ``unconverged`` counts the substeps accepted at
        ``max_substeps`` above ``rtol``."""
        D = np.ascontiguousarray(D, dtype=float)
        W = np.ascontiguousarray(W, dtype=float)
        if D.shape != state.stress.shape or W.shape != state.stress.shape:
            raise ValueError(f"D {D.shape} and W {W.shape} must match stress "
                             f"{state.stress.shape}")
        p = self.params
        n_fail, bad = _update_kernel(state.stress, state.void_ratio, D, W, float(dt), self._prm,
                                     p.integrator == "adaptive", p.rtol, int(p.max_substeps),
                                     state.detached, state.substeps, self.densest_limit)
        if bad >= 0:
            raise UpdateError(
                f"hypoplastic: point {bad} left the admissible state (void ratio "
                f"{state.void_ratio[bad]:.4g}, stress trace {np.trace(state.stress[bad]):.4g} Pa) "
                f"in a step of {dt:.3g} s with |D| = {np.linalg.norm(D[bad]):.3g} 1/s; "
                "the compression exceeds what the grains can take or the step is too large", bad)
        return UpdateResult(unconverged=int(n_fail))

    def wave_speed(self, state: State) -> np.ndarray:
        out = np.empty(state.n)
        _wave_speed_kernel(state.stress, state.void_ratio, self._prm,
                           float(self.params.particle_density), out)
        return out
