"""Compiled per-point DP-mu(I) stress update used by :class:`constitutive.dp_mu_i.DPMuI`.

The equations are those of :mod:`constitutive.dp_mu_i`, term for term; their readable numpy
statement is :func:`constitutive.dp_mu_i.update_numpy`, which the tests compare with this kernel
and the benchmark times against it. Either shear measure is handled (``"tau"`` and ``"q"`` only
change the constants ``kappa`` and ``rate_factor``):

* ``D`` symmetrised and ``W`` made skew as in ``check_kinematics``;
* ``K, G`` from ``E(p_n) = max(E_min, E_ref (max(p_n, 0)/p_ref)^m)`` at the stored stress,
  ``lambda = K - 2G/3``;
* trial ``R sigma_n R^T + lambda tr(D dt) I + 2 G D dt`` with the Hughes-Winget rotation
  ``R = I + 2 (A + A^2)/(1 + |a|^2)``, ``A = W dt/2`` (skipped where ``W = 0``: ``R = I``);
* ``gamma_dot = rate_factor |dev D|``, ``mu`` from ``u = gamma_dot d sqrt(rho_p)``,
  ``v = I_0 sqrt(max(p, 0))``: ``mu_s + (mu_2 - mu_s) u/(u + v)`` (``mu_s`` where ``u + v = 0``);
* plastic where ``F_tr > tol (tau_tr + mu_s |p_tr| + 1e-300)``; apex where
  ``p_tr + K tan(psi) tau_tr / (2 G kappa^2) <= 0`` (stress 0, plastic shear strain
  ``+= sqrt(2) |s_tr| / (2G)``); otherwise the bracketed Newton iteration on ``dlam`` of
  ``return_map`` (same start, bracket, bisection rule, stopping test, iteration count) and the
  radial return ``sigma = -p I + (tau/tau_tr) s_tr``, plastic shear strain
  ``+= sqrt(2) kappa dlam``;
* the tension cut-off: where the largest eigenvalue of the deviator, ``2 sqrt(J2/3) cos(theta)``
  with ``cos(3 theta) = (3 sqrt(3)/2) J3 / J2^(3/2)`` (skipped where ``sqrt(2/3) |s| <= p``, its
  upper bound), exceeds ``p > 0``, the deviator is scaled by ``p / lambda_max``, plastic shear
  strain ``+= sqrt(2) |s| (1 - p/lambda_max) / (2G)``;
* with ``rate_measure = "plastic"`` the trial is tested with ``u = 0`` (``mu_s``) and the
  iteration takes ``u = c_u dlam``, ``c_u = plastic_rate_factor d sqrt(rho_p) / dt``, with the
  term ``- p (mu_2 - mu_s) v c_u / (u + v)^2`` in ``dF/ddlam``;
* ``1 + e <- (1 + e) exp(dt tr D)``; where ``e > e_max`` the stress is 0, ``mu = mu(p = 0)``;
* with the densest limit, where ``0 < e < e_d0 exp(-(3p/h_s)^n_d)``, ``p_d - p`` is added to the
  pressure, ``p_d = h_s/3 (ln(e_d0/e))^(1/n_d)``; a void ratio not in ``(0, inf)`` is flagged;
* ``mu`` stored at the final pressure, ``inertial_number = gamma_dot d sqrt(rho_p/p)`` (0 where
  ``p <= 0``), ``newton_iterations`` (0 for elastic and apex points).

The kernel updates the state arrays in place, one point at a time, and copies each point's old
values into ``saved`` as it reads them, so that the caller can put the state back when the step
fails (a return that did not converge, a non-finite result). That costs one streamed write per
point, where writing the results to scratch arrays and copying them over on success would cost
a write, a read and a second write.
"""

from __future__ import annotations

import math

import numba
import numpy as np

#: the state fields the kernel writes, in the order of ``State`` (and of ``check_finite``)
FIELDS = ("stress", "void_ratio", "mu", "inertial_number", "plastic_shear_strain",
          "newton_iterations")
#: columns of ``saved``: 9 stress components, then one per further field
N_SAVED = 14


def packed(prm, densest: bool = False) -> np.ndarray:
    """The constants of the kernel, each computed as the numpy statement computes it
    (``densest``: :attr:`constitutive.dp_mu_i.DPMuI.densest_limit`)."""
    return np.array([
        prm.E_ref,                               # 0
        prm.p_ref,                               # 1
        prm.E_exponent,                          # 2
        prm.E_min,                               # 3
        3.0 * (1.0 - 2.0 * prm.nu),              # 4  K = E / c[4]
        2.0 * (1.0 + prm.nu),                    # 5  G = E / c[5]
        prm.d,                                   # 6
        math.sqrt(prm.particle_density),         # 7  u = gamma_dot d sqrt(rho_p)
        prm.particle_density,                    # 8
        prm.I_0,                                 # 9
        prm.mu_s,                                # 10
        prm.mu_2 - prm.mu_s,                     # 11
        math.tan(math.radians(prm.psi)),         # 12
        prm.kappa ** 2,                          # 13
        math.sqrt(2.0) * prm.kappa,              # 14
        prm.rate_factor,                         # 15
        prm.tol,                                 # 16
        float(int(prm.max_iterations)),          # 17
        prm.kappa,                               # 18 tau = kappa |s|
        prm.e_max,                               # 19 out of contact above
        1.0 if prm.rate_measure == "plastic" else 0.0,  # 20 mu(I) of the return's own rate
        prm.plastic_rate_factor,                 # 21 gamma_dot_p dt / dlam
        prm.e_d0 if densest else 0.0,            # 22 densest line (0: none)
        prm.h_s,                                 # 23
        prm.n_d,                                 # 24
    ])


@numba.njit(cache=True, error_model="numpy")
def _friction(p, u, I_0, mu_s, dmu):
    """``mu(I(p))`` and ``p dmu/dp`` as ``constitutive.dp_mu_i.friction``, one point."""
    v = I_0 * math.sqrt(max(p, 0.0))
    w = u + v
    if w > 0.0:
        return mu_s + dmu * (u / w), -0.5 * dmu * u * v / (w * w)
    return mu_s + dmu * 0.0, 0.0


@numba.njit(cache=True, error_model="numpy")
def update_kernel(S, E, MU, INR, EPS, IT, Dm, Wm, dt, c, saved, bad):
    """Advance every point over ``dt`` in place, its old values copied to ``saved[i]``.

    Returns (points whose return did not converge, first such point or -1). ``bad[k]`` gets
    the first point whose field ``k`` of ``FIELDS`` is not finite, or -1.
    """
    E_ref, p_ref, m, E_min = c[0], c[1], c[2], c[3]
    cK, cG = c[4], c[5]
    d, sqrt_rho, rho, I_0, mu_s, dmu = c[6], c[7], c[8], c[9], c[10], c[11]
    tan_psi, kappa2, sqrt2_kappa, rate_factor, tol = c[12], c[13], c[14], c[15], c[16]
    n_max = int(c[17])
    kappa = c[18]
    e_max = c[19]
    plastic_rate = c[20] != 0.0
    rate_per_dlam = c[21] / dt if plastic_rate and dt != 0.0 else 0.0
    c_u = rate_per_dlam * d * sqrt_rho
    e_d0, h_s, n_d = c[22], c[23], c[24]
    sqrt2_3 = math.sqrt(2.0 / 3.0)
    sqrt2 = math.sqrt(2.0)
    half_dt = 0.5 * dt
    n_fail = 0
    first_fail = -1
    for k in range(5):
        bad[k] = -1
    for i in range(S.shape[0]):
        s00 = S[i, 0, 0]
        s01 = S[i, 0, 1]
        s02 = S[i, 0, 2]
        s10 = S[i, 1, 0]
        s11 = S[i, 1, 1]
        s12 = S[i, 1, 2]
        s20 = S[i, 2, 0]
        s21 = S[i, 2, 1]
        s22 = S[i, 2, 2]
        saved[i, 0] = s00
        saved[i, 1] = s01
        saved[i, 2] = s02
        saved[i, 3] = s10
        saved[i, 4] = s11
        saved[i, 5] = s12
        saved[i, 6] = s20
        saved[i, 7] = s21
        saved[i, 8] = s22
        saved[i, 9] = E[i]
        saved[i, 10] = MU[i]
        saved[i, 11] = INR[i]
        saved[i, 12] = EPS[i]
        saved[i, 13] = IT[i]
        # check_kinematics: symmetric part of D, skew part of W
        d00 = Dm[i, 0, 0]
        d11 = Dm[i, 1, 1]
        d22 = Dm[i, 2, 2]
        d01 = 0.5 * (Dm[i, 0, 1] + Dm[i, 1, 0])
        d02 = 0.5 * (Dm[i, 0, 2] + Dm[i, 2, 0])
        d12 = 0.5 * (Dm[i, 1, 2] + Dm[i, 2, 1])
        w01 = 0.5 * (Wm[i, 0, 1] - Wm[i, 1, 0])
        w02 = 0.5 * (Wm[i, 0, 2] - Wm[i, 2, 0])
        w12 = 0.5 * (Wm[i, 1, 2] - Wm[i, 2, 1])

        # Algorithm 1, line 2: moduli at the stored pressure
        p_n = -(s00 + s11 + s22) / 3.0
        Y = max(E_min, E_ref * (max(p_n, 0.0) / p_ref) ** m)
        K = Y / cK
        G = Y / cG
        lam = K - 2.0 * G / 3.0

        # line 3: rotated old stress (Hughes-Winget) ...
        if w01 != 0.0 or w02 != 0.0 or w12 != 0.0:
            x = half_dt * w01  # A = W dt / 2 = [[0, x, y], [-x, 0, z], [-y, -z, 0]]
            y = half_dt * w02
            z = half_dt * w12
            cr = 2.0 / (1.0 + (x * x + y * y + z * z))
            r00 = 1.0 - cr * (x * x + y * y)
            r11 = 1.0 - cr * (x * x + z * z)
            r22 = 1.0 - cr * (y * y + z * z)
            r01 = cr * (x - y * z)
            r10 = cr * (-x - y * z)
            r02 = cr * (y + x * z)
            r20 = cr * (-y + x * z)
            r12 = cr * (z - x * y)
            r21 = cr * (-z - x * y)
            # T = R sigma
            t00 = r00 * s00 + r01 * s10 + r02 * s20
            t01 = r00 * s01 + r01 * s11 + r02 * s21
            t02 = r00 * s02 + r01 * s12 + r02 * s22
            t10 = r10 * s00 + r11 * s10 + r12 * s20
            t11 = r10 * s01 + r11 * s11 + r12 * s21
            t12 = r10 * s02 + r11 * s12 + r12 * s22
            t20 = r20 * s00 + r21 * s10 + r22 * s20
            t21 = r20 * s01 + r21 * s11 + r22 * s21
            t22 = r20 * s02 + r21 * s12 + r22 * s22
            # sigma <- T R^T
            s00 = t00 * r00 + t01 * r01 + t02 * r02
            s01 = t00 * r10 + t01 * r11 + t02 * r12
            s02 = t00 * r20 + t01 * r21 + t02 * r22
            s10 = t10 * r00 + t11 * r01 + t12 * r02
            s11 = t10 * r10 + t11 * r11 + t12 * r12
            s12 = t10 * r20 + t11 * r21 + t12 * r22
            s20 = t20 * r00 + t21 * r01 + t22 * r02
            s21 = t20 * r10 + t21 * r11 + t22 * r12
            s22 = t20 * r20 + t21 * r21 + t22 * r22
        # ... plus C(p_n) : D dt
        e00 = d00 * dt
        e11 = d11 * dt
        e22 = d22 * dt
        le = lam * (e00 + e11 + e22)
        g2 = 2.0 * G
        s00 += le + g2 * e00
        s11 += le + g2 * e11
        s22 += le + g2 * e22
        h01 = g2 * (d01 * dt)
        h02 = g2 * (d02 * dt)
        h12 = g2 * (d12 * dt)
        s01 += h01
        s10 += h01
        s02 += h02
        s20 += h02
        s12 += h12
        s21 += h12

        # shear rate gamma_dot = rate_factor |dev D|
        trD = d00 + d11 + d22
        m3 = trD / 3.0
        a0 = d00 - m3
        a1 = d11 - m3
        a2 = d22 - m3
        gd = rate_factor * math.sqrt(a0 * a0 + a1 * a1 + a2 * a2
                                     + 2.0 * (d01 * d01 + d02 * d02 + d12 * d12))
        u = gd * d * sqrt_rho
        # the rate mu(I) sees: the total one, or the return's own (0 while elastic)
        u_mu = 0.0 if plastic_rate else u
        gd_mu = 0.0 if plastic_rate else gd

        # trial invariants
        tr3 = (s00 + s11 + s22) / 3.0
        p_tr = -tr3
        q00 = s00 - tr3
        q11 = s11 - tr3
        q22 = s22 - tr3
        ns = math.sqrt(q00 * q00 + q11 * q11 + q22 * q22 + s01 * s01 + s10 * s10
                       + s02 * s02 + s20 * s20 + s12 * s12 + s21 * s21)
        tau_tr = kappa * ns
        mu, _ = _friction(p_tr, u_mu, I_0, mu_s, dmu)
        F = tau_tr - mu * p_tr
        scale = tau_tr + mu_s * abs(p_tr) + 1e-300
        it = 0
        p_new = p_tr
        unloaded = False  # the apex, or out of contact: zero stress below
        if F > tol * scale:
            h = 2.0 * G * kappa2
            a = K * tan_psi
            if p_tr + a * tau_tr / h <= 0.0:
                # apex: grains out of contact carry no load
                unloaded = True
                p_new = 0.0
                gd_mu = gd  # all of the shear released: the total rate either way
                EPS[i] += sqrt2 * ns / (2.0 * G)
            else:
                # bracketed Newton iteration on dlam (return_map)
                dl = 0.0
                lo = 0.0
                hi = tau_tr / h
                ok = False
                for k in range(n_max + 1):
                    p = p_tr + a * dl
                    tau = tau_tr - h * dl
                    if plastic_rate:
                        u_mu = c_u * dl
                    mu, p_dmu = _friction(p, u_mu, I_0, mu_s, dmu)
                    Fk = tau - mu * p
                    if abs(Fk) / scale <= tol:
                        ok = True
                        break
                    if k == n_max:
                        break
                    if Fk > 0.0:
                        lo = dl
                    if Fk < 0.0:
                        hi = dl
                    dF = -h - a * (mu + p_dmu)
                    if plastic_rate:  # - p dmu/du du/ddlam
                        v = I_0 * math.sqrt(max(p, 0.0))
                        w = u_mu + v
                        if w > 0.0:
                            dF -= p * dmu * v * c_u / (w * w)
                    step = dl - Fk / dF
                    if step <= lo or step >= hi:
                        step = 0.5 * (lo + hi)
                    dl = step
                    it += 1
                if not ok:
                    n_fail += 1
                    if first_fail < 0:
                        first_fail = i
                p = p_tr + a * dl
                tau = tau_tr - h * dl
                ratio = tau / tau_tr
                s00 = -p + ratio * q00
                s11 = -p + ratio * q11
                s22 = -p + ratio * q22
                s01 = ratio * s01
                s10 = ratio * s10
                s02 = ratio * s02
                s20 = ratio * s20
                s12 = ratio * s12
                s21 = ratio * s21
                p_new = p
                if plastic_rate:
                    u_mu = c_u * dl
                    gd_mu = rate_per_dlam * dl
                mu, _ = _friction(p, u_mu, I_0, mu_s, dmu)
                EPS[i] += sqrt2_kappa * dl
        # tension cut-off: no principal stress in tension, the deviator scaled at fixed p
        if p_new > 0.0:
            b00 = s00 + p_new
            b11 = s11 + p_new
            b22 = s22 + p_new
            nb2 = (b00 * b00 + b11 * b11 + b22 * b22 + s01 * s01 + s10 * s10
                   + s02 * s02 + s20 * s20 + s12 * s12 + s21 * s21)
            nb = math.sqrt(nb2)
            if sqrt2_3 * nb > p_new:
                x01 = 0.5 * (s01 + s10)
                x02 = 0.5 * (s02 + s20)
                x12 = 0.5 * (s12 + s21)
                J2 = 0.5 * nb2
                J3 = (b00 * (b11 * b22 - x12 * x12) - x01 * (x01 * b22 - x12 * x02)
                      + x02 * (x01 * x12 - b11 * x02))
                r = 1.5 * math.sqrt(3.0) * J3 / (J2 * math.sqrt(J2))
                r = min(1.0, max(-1.0, r))
                top = 2.0 * math.sqrt(J2 / 3.0) * math.cos(math.acos(r) / 3.0)
                if top > p_new:
                    f = p_new / top
                    s00 = -p_new + f * b00
                    s11 = -p_new + f * b11
                    s22 = -p_new + f * b22
                    s01 = f * s01
                    s10 = f * s10
                    s02 = f * s02
                    s20 = f * s20
                    s12 = f * s12
                    s21 = f * s21
                    EPS[i] += sqrt2 * nb * (1.0 - f) / (2.0 * G)
        e = (1.0 + E[i]) * math.exp(dt * trD) - 1.0
        E[i] = e
        if unloaded or e > e_max:
            # at the apex, or looser than the grains bear load at: no stress
            s00 = 0.0
            s01 = 0.0
            s02 = 0.0
            s10 = 0.0
            s11 = 0.0
            s12 = 0.0
            s20 = 0.0
            s21 = 0.0
            s22 = 0.0
            p_new = 0.0
            mu, _ = _friction(0.0, u, I_0, mu_s, dmu)
        if e_d0 > 0.0 and e > 0.0:
            # denser than the densest packing at its pressure: the densest line's pressure
            p_cur = -(s00 + s11 + s22) / 3.0
            if e < e_d0 * math.exp(-((3.0 * max(p_cur, 0.0) / h_s) ** n_d)):
                p_d = h_s / 3.0 * math.log(e_d0 / e) ** (1.0 / n_d)
                s00 -= p_d - p_cur
                s11 -= p_d - p_cur
                s22 -= p_d - p_cur
                p_new = p_d
        S[i, 0, 0] = s00
        S[i, 0, 1] = s01
        S[i, 0, 2] = s02
        S[i, 1, 0] = s10
        S[i, 1, 1] = s11
        S[i, 1, 2] = s12
        S[i, 2, 0] = s20
        S[i, 2, 1] = s21
        S[i, 2, 2] = s22
        MU[i] = mu
        inr = gd_mu * d * math.sqrt(rho / p_new) if p_new > 0.0 else 0.0
        INR[i] = inr
        IT[i] = it
        # x * 0 is NaN exactly where x is not finite (a plain sum could overflow)
        z = (s00 * 0.0 + s01 * 0.0 + s02 * 0.0 + s10 * 0.0 + s11 * 0.0 + s12 * 0.0
             + s20 * 0.0 + s21 * 0.0 + s22 * 0.0)
        if z != z and bad[0] < 0:
            bad[0] = i
        if not (0.0 < e < math.inf) and bad[1] < 0:  # not finite, or denser than the grains
            bad[1] = i
        if not math.isfinite(mu) and bad[2] < 0:
            bad[2] = i
        if not math.isfinite(inr) and bad[3] < 0:
            bad[3] = i
        if not math.isfinite(EPS[i]) and bad[4] < 0:
            bad[4] = i
    return n_fail, first_fail
