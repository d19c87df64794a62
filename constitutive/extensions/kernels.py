"""Compiled per-point kernels of the mechanisms that work on the hypoplastic rate equation.

They call the hypoplastic model's own compiled rate (:func:`constitutive.hypoplastic._rate`)
and update kernel with its packed parameters (``HypoplasticParameters.as_array``), so the
Gudehus-Bauer equations exist once. Component order of a point's stress, rate of deformation
and intergranular strain: ``xx, yy, zz, xy, yz, xz`` (tensor components, as in
:mod:`constitutive.hypoplastic`); tangents are returned in the Mandel basis.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from ..hypoplastic import _rate, _update_kernel

_RS2 = 1.0 / math.sqrt(2.0)
_SQ2 = math.sqrt(2.0)


@numba.njit(cache=True, error_model="numpy")
def _rate_dir(s, e, d, prm, out):
    """Jaumann stress rate (no spin) at stress ``s`` (6) for the strain rate ``d`` (6)."""
    r0, r1, r2, r3, r4, r5, _ = _rate(s[0], s[1], s[2], s[3], s[4], s[5], e, d[0], d[1],
                                      d[2], d[3], d[4], d[5], 0.0, 0.0, 0.0, prm)
    out[0] = r0
    out[1] = r1
    out[2] = r2
    out[3] = r3
    out[4] = r4
    out[5] = r5


@numba.njit(cache=True, error_model="numpy")
def _tangent_point(s, e, prm, L, N, d, rp, rm):
    """``L`` (6, 6) and ``N`` (6), Mandel, at stress ``s`` (6 tensor components)."""
    for k in range(6):
        for c in range(6):
            d[c] = 0.0
        d[k] = 1.0 if k < 3 else _RS2
        _rate_dir(s, e, d, prm, rp)
        d[k] = -d[k]
        _rate_dir(s, e, d, prm, rm)
        for c in range(6):
            w = 1.0 if c < 3 else _SQ2
            L[c, k] = 0.5 * (rp[c] - rm[c]) * w
            if k == 0:
                N[c] = 0.5 * (rp[c] + rm[c]) * w


@numba.njit(cache=True, error_model="numpy")
def _load6(S, i, s):
    """Tensor components (xx, yy, zz, xy, yz, xz) of the symmetric part of S[i]."""
    s[0] = S[i, 0, 0]
    s[1] = S[i, 1, 1]
    s[2] = S[i, 2, 2]
    s[3] = 0.5 * (S[i, 0, 1] + S[i, 1, 0])
    s[4] = 0.5 * (S[i, 1, 2] + S[i, 2, 1])
    s[5] = 0.5 * (S[i, 0, 2] + S[i, 2, 0])


@numba.njit(cache=True, error_model="numpy")
def hypo_tangent(S, E, prm, L, N):
    """``L`` (n, 6, 6) and ``N`` (n, 6), Mandel, of ``sigma_rate = L : D + N |D|`` (Table 2.1).

    From the rate at ``+E_k`` and ``-E_k`` for the six Mandel unit directions (the ``N`` term is
    even in ``D``). Points at or above the detachment floor are evaluated at the floor.
    """
    p_floor = prm[10]
    s = np.empty(6)
    d = np.zeros(6)
    rp = np.empty(6)
    rm = np.empty(6)
    for i in range(S.shape[0]):
        _load6(S, i, s)
        if s[0] + s[1] + s[2] > -3.0 * p_floor:
            for c in range(6):
                s[c] = -p_floor if c < 3 else 0.0
        _tangent_point(s, E[i], prm, L[i], N[i], d, rp, rm)


@numba.njit(cache=True, error_model="numpy")
def _solve6(A, b, x):
    """x = A^-1 b for a 6x6 system (Gaussian elimination, partial pivoting); False if
    singular. ``A`` and ``b`` are overwritten."""
    n = 6
    for c in range(n):
        p = c
        best = abs(A[c, c])
        for r in range(c + 1, n):
            if abs(A[r, c]) > best:
                best = abs(A[r, c])
                p = r
        if best == 0.0 or not math.isfinite(best):
            return False
        if p != c:
            for j in range(n):
                t = A[c, j]
                A[c, j] = A[p, j]
                A[p, j] = t
            t = b[c]
            b[c] = b[p]
            b[p] = t
        for r in range(c + 1, n):
            f = A[r, c] / A[c, c]
            if f != 0.0:
                for j in range(c, n):
                    A[r, j] -= f * A[c, j]
                b[r] -= f * b[c]
    for r in range(n - 1, -1, -1):
        acc = b[r]
        for j in range(r + 1, n):
            acc -= A[r, j] * x[j]
        x[r] = acc / A[r, r]
    return True


@numba.njit(cache=True, error_model="numpy")
def proportional_direction(L, N, sig, out):
    """Unit ``m`` (Mandel) with ``L : m + N |m| = lambda sig``, ``lambda >= 0`` (see
    :mod:`constitutive.extensions.creep`); ``-b/|b|`` beyond the bounding surface, the stress
    direction where ``L`` is singular."""
    A = np.empty((6, 6))
    rhs = np.empty(6)
    a = np.empty(6)
    b = np.empty(6)
    for i in range(L.shape[0]):
        ns = 0.0
        for c in range(6):
            ns += sig[i, c] * sig[i, c]
        ns = math.sqrt(ns)
        ok = ns > 0.0
        if ok:
            for r in range(6):
                for c in range(6):
                    A[r, c] = L[i, r, c]
                rhs[r] = sig[i, r]
            ok = _solve6(A, rhs, a)
        if ok:
            for r in range(6):
                for c in range(6):
                    A[r, c] = L[i, r, c]
                rhs[r] = N[i, r]
            ok = _solve6(A, rhs, b)
        if not ok:
            for c in range(6):
                out[i, c] = sig[i, c] / ns if ns > 0.0 else 0.0
            continue
        aa = 0.0
        ab = 0.0
        bb = 0.0
        for c in range(6):
            aa += a[c] * a[c]
            ab += a[c] * b[c]
            bb += b[c] * b[c]
        lam = 0.0
        if bb < 1.0 and aa > 0.0:
            disc = ab * ab - aa * (bb - 1.0)
            lam = max((ab + math.sqrt(max(disc, 0.0))) / aa, 0.0)
        nm = 0.0
        for c in range(6):
            out[i, c] = lam * a[c] - b[c]
            nm += out[i, c] * out[i, c]
        nm = math.sqrt(nm)
        if nm > 0.0 and math.isfinite(nm):
            for c in range(6):
                out[i, c] /= nm
        else:
            for c in range(6):
                out[i, c] = sig[i, c] / ns


# -- intergranular strain (Niemunis & Herle 1997) ---------------------------------------------
@numba.njit(cache=True, error_model="numpy")
def _ddot6(a, b):
    return (a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
            + 2.0 * (a[3] * b[3] + a[4] * b[4] + a[5] * b[5]))


@numba.njit(cache=True, error_model="numpy")
def _spin6(a, w0, w1, w2, out):
    """W a - a W for a symmetric ``a`` (6 components) and W = [[0,w0,w2],[-w0,0,w1],
    [-w2,-w1,0]] (the hypoplastic kernel's convention)."""
    out[0] = 2.0 * (w0 * a[3] + w2 * a[5])
    out[1] = 2.0 * (-w0 * a[3] + w1 * a[4])
    out[2] = 2.0 * (-w2 * a[5] - w1 * a[4])
    out[3] = w0 * (a[1] - a[0]) + w2 * a[4] + w1 * a[5]
    out[4] = w1 * (a[2] - a[1]) - w0 * a[5] - w2 * a[3]
    out[5] = w2 * (a[2] - a[0]) + w0 * a[4] - w1 * a[3]


@numba.njit(cache=True, error_model="numpy")
def _igs_rate(s, h, e, d, nd, w0, w1, w2, prm, igs, ks, kh, t1, t2, t3, t4, dh, hh):
    """Stress rate ``ks`` and intergranular-strain rate ``kh`` (both with the spin term).

    ``d`` is the unit direction of D and ``nd = |D|``. igs = (m_R, m_T, R, beta_r, chi, s).
    """
    m_R, m_T, R, beta_r, chi, sb = igs[0], igs[1], igs[2], igs[3], igs[4], igs[5]
    _spin6(s, w0, w1, w2, ks)
    _spin6(h, w0, w1, w2, kh)
    if nd == 0.0:
        return
    _rate_dir(s, e, d, prm, t1)
    for c in range(6):
        dh[c] = -d[c]
    _rate_dir(s, e, dh, prm, t2)
    # t1 <- L:d, t2 <- N
    for c in range(6):
        a = 0.5 * (t1[c] - t2[c])
        t2[c] = 0.5 * (t1[c] + t2[c])
        t1[c] = a
    hn = math.sqrt(_ddot6(h, h))
    rho = min(hn / R, 1.0)
    hd = 0.0
    y = 0.0
    have_h = hn > 1e-300 * R and rho > 0.0
    if have_h:
        for c in range(6):
            hh[c] = h[c] / hn
        hd = _ddot6(hh, d)
        y = rho**chi
        _rate_dir(s, e, hh, prm, t3)
        for c in range(6):
            dh[c] = -hh[c]
        _rate_dir(s, e, dh, prm, t4)
        for c in range(6):
            t3[c] = 0.5 * (t3[c] - t4[c])  # L : h_hat
    cL = y * m_T + (1.0 - y) * m_R
    if have_h and hd > 0.0:
        ch = y * (1.0 - m_T) * hd
        cN = sb * y * hd + (1.0 - sb)
        rb = rho**beta_r * hd
        for c in range(6):
            kh[c] += nd * (d[c] - hh[c] * rb)
    else:
        ch = y * (m_R - m_T) * hd
        cN = 1.0 - sb
        for c in range(6):
            kh[c] += nd * d[c]
    for c in range(6):
        v = cL * t1[c] + cN * t2[c]
        if have_h:
            v += ch * t3[c]
        ks[c] += nd * v


@numba.njit(cache=True, error_model="numpy")
def igs_update(S, E, H, Dm, Wm, dt, prm, igs, rtol, max_sub, stress_too, detached, nsub):
    """Advance stress and intergranular strain of every point over ``dt`` (in place).

    Modified-Euler (Heun) substepping with the hypoplastic kernel's error control on the stress
    (``rtol``), a 1e-3 error bound on ``h / R``, and substeps of at most ``R / (1 + beta_r)``
    of strain (the intergranular strain saturates over a strain of order R). Detachment as in
    :func:`constitutive.hypoplastic._update_kernel` (floor stress, ``h = 0``: a new contact
    network has no strain memory). With ``stress_too`` False only ``h`` is advanced (the stress
    is the base model's, already updated). Returns (points that hit ``max_sub``, first point
    left non-finite or with e <= 0, or -1).
    """
    p_floor = prm[10]
    floor_tr = -3.0 * p_floor
    R = igs[2]
    cap = R / (1.0 + igs[3])
    htol = 1e-3
    n_fail = 0
    first_bad = -1
    s = np.empty(6)
    h = np.empty(6)
    d = np.empty(6)
    su = np.empty(6)
    hu = np.empty(6)
    ka = np.empty(6)
    kha = np.empty(6)
    kb = np.empty(6)
    khb = np.empty(6)
    t1 = np.empty(6)
    t2 = np.empty(6)
    t3 = np.empty(6)
    t4 = np.empty(6)
    dh = np.empty(6)
    hh = np.empty(6)
    for i in range(S.shape[0]):
        s[0] = S[i, 0, 0]
        s[1] = S[i, 1, 1]
        s[2] = S[i, 2, 2]
        s[3] = 0.5 * (S[i, 0, 1] + S[i, 1, 0])
        s[4] = 0.5 * (S[i, 1, 2] + S[i, 2, 1])
        s[5] = 0.5 * (S[i, 0, 2] + S[i, 2, 0])
        h[0] = H[i, 0, 0]
        h[1] = H[i, 1, 1]
        h[2] = H[i, 2, 2]
        h[3] = 0.5 * (H[i, 0, 1] + H[i, 1, 0])
        h[4] = 0.5 * (H[i, 1, 2] + H[i, 2, 1])
        h[5] = 0.5 * (H[i, 0, 2] + H[i, 2, 0])
        d[0] = Dm[i, 0, 0]
        d[1] = Dm[i, 1, 1]
        d[2] = Dm[i, 2, 2]
        d[3] = 0.5 * (Dm[i, 0, 1] + Dm[i, 1, 0])
        d[4] = 0.5 * (Dm[i, 1, 2] + Dm[i, 2, 1])
        d[5] = 0.5 * (Dm[i, 0, 2] + Dm[i, 2, 0])
        w0 = 0.5 * (Wm[i, 0, 1] - Wm[i, 1, 0])
        w1 = 0.5 * (Wm[i, 1, 2] - Wm[i, 2, 1])
        w2 = 0.5 * (Wm[i, 0, 2] - Wm[i, 2, 0])
        nd = math.sqrt(_ddot6(d, d))
        if nd > 0.0:
            for c in range(6):
                d[c] /= nd
        trd = (Dm[i, 0, 0] + Dm[i, 1, 1] + Dm[i, 2, 2]) * dt
        e0 = E[i]
        det = False
        count = 0
        if not stress_too:
            # h alone: its rate does not depend on the stress; integrate along D (with spin)
            T = 0.0
            while T < 1.0:
                hf = 1.0 - T
                if nd > 0.0:
                    hf = min(hf, cap / (nd * dt))
                hdt = hf * dt
                _igs_h_rate(h, d, nd, w0, w1, w2, igs, kha, hh)
                for c in range(6):
                    hu[c] = h[c] + hdt * kha[c]
                _igs_h_rate(hu, d, nd, w0, w1, w2, igs, khb, hh)
                for c in range(6):
                    h[c] += 0.5 * hdt * (kha[c] + khb[c])
                _clip_h(h, R)
                T += hf
                count += 1
        else:
            if s[0] + s[1] + s[2] > floor_tr:
                for c in range(6):
                    s[c] = -p_floor if c < 3 else 0.0
            if e0 > prm[12]:
                det = True
            else:
                T = 0.0
                hf = 1.0
                while T < 1.0:
                    if hf > 1.0 - T:
                        hf = 1.0 - T
                    if nd > 0.0 and hf * nd * dt > cap:
                        hf = cap / (nd * dt)
                    hdt = hf * dt
                    ea = (1.0 + e0) * math.exp(trd * T) - 1.0
                    eb = (1.0 + e0) * math.exp(trd * (T + hf)) - 1.0
                    _igs_rate(s, h, ea, d, nd, w0, w1, w2, prm, igs, ka, kha, t1, t2, t3, t4,
                              dh, hh)
                    for c in range(6):
                        su[c] = s[c] + hdt * ka[c]
                        hu[c] = h[c] + hdt * kha[c]
                    count += 1
                    if su[0] + su[1] + su[2] > floor_tr:
                        if (hdt * (abs(ka[0]) + abs(ka[1]) + abs(ka[2])) < 3.0 * p_floor
                                or count > max_sub):
                            det = True
                            break
                        hf *= 0.25
                        continue
                    _igs_rate(su, hu, eb, d, nd, w0, w1, w2, prm, igs, kb, khb, t1, t2, t3,
                              t4, dh, hh)
                    es = 0.0
                    eh = 0.0
                    size = 0.0
                    for c in range(6):
                        su[c] = s[c] + 0.5 * hdt * (ka[c] + kb[c])
                        hu[c] = h[c] + 0.5 * hdt * (kha[c] + khb[c])
                        wgt = 1.0 if c < 3 else 2.0
                        q = kb[c] - ka[c]
                        es += wgt * q * q
                        q = khb[c] - kha[c]
                        eh += wgt * q * q
                        size += wgt * su[c] * su[c]
                    err = max(0.5 * hdt * math.sqrt(es) / (math.sqrt(size) + p_floor) / rtol,
                              0.5 * hdt * math.sqrt(eh) / R / htol)
                    if err <= 1.0 or count >= max_sub:
                        if count >= max_sub and err > 1.0:
                            n_fail += 1
                        for c in range(6):
                            s[c] = su[c]
                            h[c] = hu[c]
                        _clip_h(h, R)
                        T += hf
                        if s[0] + s[1] + s[2] > floor_tr:
                            det = True
                            break
                        if count >= max_sub:
                            hf = 1.0 - T
                            continue
                    fac = 0.9 * math.sqrt(1.0 / max(err, 1e-300))
                    hf *= min(2.0, max(0.1, fac))
            if det:
                for c in range(6):
                    s[c] = -p_floor if c < 3 else 0.0
                    h[c] = 0.0
            e = (1.0 + e0) * math.exp(trd) - 1.0
            if first_bad < 0 and not (math.isfinite(s[0] + s[1] + s[2] + s[3] + s[4] + s[5])
                                      and e > 0.0):
                first_bad = i
            detached[i] = det
            nsub[i] = count
            S[i, 0, 0] = s[0]
            S[i, 1, 1] = s[1]
            S[i, 2, 2] = s[2]
            S[i, 0, 1] = s[3]
            S[i, 1, 0] = s[3]
            S[i, 1, 2] = s[4]
            S[i, 2, 1] = s[4]
            S[i, 0, 2] = s[5]
            S[i, 2, 0] = s[5]
            E[i] = e
        if first_bad < 0 and not math.isfinite(h[0] + h[1] + h[2] + h[3] + h[4] + h[5]):
            first_bad = i
        H[i, 0, 0] = h[0]
        H[i, 1, 1] = h[1]
        H[i, 2, 2] = h[2]
        H[i, 0, 1] = h[3]
        H[i, 1, 0] = h[3]
        H[i, 1, 2] = h[4]
        H[i, 2, 1] = h[4]
        H[i, 0, 2] = h[5]
        H[i, 2, 0] = h[5]
    return n_fail, first_bad


@numba.njit(cache=True, error_model="numpy")
def _igs_h_rate(h, d, nd, w0, w1, w2, igs, kh, hh):
    """Intergranular-strain rate alone (Niemunis & Herle 1997, Eq. 3), with the spin term."""
    R, beta_r = igs[2], igs[3]
    _spin6(h, w0, w1, w2, kh)
    if nd == 0.0:
        return
    hn = math.sqrt(_ddot6(h, h))
    rho = min(hn / R, 1.0)
    hd = 0.0
    if hn > 1e-300 * R and rho > 0.0:
        for c in range(6):
            hh[c] = h[c] / hn
        hd = _ddot6(hh, d)
    if hd > 0.0:
        rb = rho**beta_r * hd
        for c in range(6):
            kh[c] += nd * (d[c] - hh[c] * rb)
    else:
        for c in range(6):
            kh[c] += nd * d[c]


@numba.njit(cache=True, error_model="numpy")
def _clip_h(h, R):
    """Keep |h| <= R (the exact evolution never leaves the ball; the explicit one may)."""
    hn = math.sqrt(_ddot6(h, h))
    if hn > R:
        f = R / hn
        for c in range(6):
            h[c] *= f


# -- per-point parameters (rate dependence) ---------------------------------------------------
@numba.njit(cache=True, error_model="numpy")
def update_per_point(S, E, Dm, Wm, dt, P, adaptive, rtol, max_sub, detached, nsub):
    """The hypoplastic update kernel with one packed parameter row ``P[i]`` per point."""
    n_fail = 0
    first_bad = -1
    for i in range(S.shape[0]):
        nf, bad = _update_kernel(S[i:i + 1], E[i:i + 1], Dm[i:i + 1], Wm[i:i + 1], dt, P[i],
                                 adaptive, rtol, max_sub, detached[i:i + 1], nsub[i:i + 1], False)
        n_fail += nf
        if bad >= 0 and first_bad < 0:
            first_bad = i
    return n_fail, first_bad


# -- particle compliance ----------------------------------------------------------------------
@numba.njit(cache=True, error_model="numpy")
def _split_residual(S, E, i, Wm, x, xt, C, dt, prm, adaptive, rtol, max_sub, S1, E1, D1, det1,
                    ns1, w, t1, t2, t3, g):
    """g = x + C : dsigma_J(x) - xt for point ``i`` (the hypoplastic kernel on a one-point
    copy ``S1``, ``E1``); returns (|g|, unconverged substepping, inadmissible)."""
    for a in range(3):
        for c in range(3):
            S1[0, a, c] = S[i, a, c]
    E1[0] = E[i]
    D1[0, 0, 0] = x[0] / dt
    D1[0, 1, 1] = x[1] / dt
    D1[0, 2, 2] = x[2] / dt
    D1[0, 0, 1] = D1[0, 1, 0] = x[3] * _RS2 / dt
    D1[0, 1, 2] = D1[0, 2, 1] = x[4] * _RS2 / dt
    D1[0, 0, 2] = D1[0, 2, 0] = x[5] * _RS2 / dt
    nf, bad = _update_kernel(S1, E1, D1, Wm[i:i + 1], dt, prm, adaptive, rtol, max_sub, det1,
                             ns1, False)
    if bad >= 0:
        return math.inf, nf, True
    # Jaumann increment: take off the spin at the mid-step stress
    _load6(S1, 0, t1)
    _load6(S, i, t2)
    for c in range(6):
        t3[c] = 0.5 * (t1[c] + t2[c])
    _spin6(t3, w[0], w[1], w[2], g)
    for c in range(6):
        t1[c] = (t1[c] - t2[c] - dt * g[c]) * (1.0 if c < 3 else _SQ2)
    gn = 0.0
    for r in range(6):
        acc = x[r] - xt[r]
        for k in range(6):
            acc += C[r, k] * t1[k]
        g[r] = acc
        gn += acc * acc
    gn = math.sqrt(gn)
    if not math.isfinite(gn):
        return math.inf, nf, True
    return gn, nf, False


@numba.njit(cache=True, error_model="numpy")
def compliance_update(S, E, Dm, Wm, dt, prm, C, c_max, adaptive, rtol, max_sub, tol, max_it,
                      detached, nsub):
    """Series split ``D = D_s + C : sigma_J_rate`` solved per point, hypoplastic skeleton.

    The algorithm of :mod:`constitutive.extensions.particle_compliance`: the closed-form rate
    predictor, then Newton on ``g(x) = x + C : dsigma_J(x) - D dt``, every trial a one-point call
    of the hypoplastic update kernel. The Jacobian is the rate form's ``I + C (L + N (x) x/|x|)``
    for the first iterations and then a finite difference of ``g`` itself (the step map of the
    adaptive integrator is not exactly the rate form); a step that makes ``|g|`` grow or the
    trial inadmissible is halved. Where the root sits on a jump of the adaptive integrator's step
    map (the number of substeps changes), the best iterate is accepted if its residual is within
    ``c_max rtol |sigma|``, the integrator's own resolution. ``E`` is the skeleton's void
    ratio; ``c_max`` the largest eigenvalue of ``C`` (round-off floor of the tolerance).
    Returns (points unconverged: Newton or substepping, first bad point or -1).
    """
    p_floor = prm[10]
    n_fail = 0
    first_bad = -1
    s = np.empty(6)
    d = np.zeros(6)
    rp = np.empty(6)
    rm = np.empty(6)
    t3 = np.empty(6)
    L = np.empty((6, 6))
    N = np.empty(6)
    A = np.empty((6, 6))
    J = np.empty((6, 6))
    b = np.empty(6)
    rhs = np.empty(6)
    u = np.empty(6)
    v = np.empty(6)
    x = np.empty(6)
    xp = np.empty(6)
    xh = np.empty(6)
    xb = np.zeros(6)
    step = np.zeros(6)
    xt = np.empty(6)
    g = np.empty(6)
    gh = np.empty(6)
    dx = np.empty(6)
    w = np.empty(3)
    S1 = np.empty((1, 3, 3))
    E1 = np.empty(1)
    D1 = np.empty((1, 3, 3))
    det1 = np.zeros(1, dtype=np.bool_)
    ns1 = np.zeros(1, dtype=np.int64)
    for i in range(S.shape[0]):
        _load6(S, i, s)
        if s[0] + s[1] + s[2] > -3.0 * p_floor:
            for c in range(6):
                s[c] = -p_floor if c < 3 else 0.0
        _tangent_point(s, E[i], prm, L, N, d, rp, rm)
        _load6(Dm, i, d)
        for c in range(6):
            xt[c] = d[c] * dt * (1.0 if c < 3 else _SQ2)
        for r in range(6):
            acc = 0.0
            for k in range(6):
                acc += C[r, k] * N[k]
            b[r] = acc
            for c in range(6):
                acc = 1.0 if r == c else 0.0
                for k in range(6):
                    acc += C[r, k] * L[k, c]
                A[r, c] = acc
        # predictor (rate form): (I + C L) x + C N |x| = D dt, x = u - xi v, xi = |x|
        for r in range(6):
            for c in range(6):
                J[r, c] = A[r, c]
            rhs[r] = xt[r]
        ok = _solve6(J, rhs, u)
        for r in range(6):
            for c in range(6):
                J[r, c] = A[r, c]
            rhs[r] = b[r]
        ok = ok and _solve6(J, rhs, v)
        if ok:
            uu = 0.0
            uv = 0.0
            vv = 0.0
            for c in range(6):
                uu += u[c] * u[c]
                uv += u[c] * v[c]
                vv += v[c] * v[c]
            xi = math.sqrt(uu)
            if vv < 1.0:
                xi = (-uv + math.sqrt(uv * uv + (1.0 - vv) * uu)) / (1.0 - vv)
            xi = max(xi, 0.0)
            for c in range(6):
                x[c] = u[c] - xi * v[c]
        else:
            for c in range(6):
                x[c] = xt[c]
        scale = 0.0
        ss = 0.0
        for c in range(6):
            scale += xt[c] * xt[c]
            ss += s[c] * s[c] * (1.0 if c < 3 else 2.0)
        # relative to the increment, but not below the round-off of C : dsigma (holds)
        tl = tol * math.sqrt(scale) + 1e-13 * c_max * math.sqrt(ss) + 1e-300
        w[0] = 0.5 * (Wm[i, 0, 1] - Wm[i, 1, 0])
        w[1] = 0.5 * (Wm[i, 1, 2] - Wm[i, 2, 1])
        w[2] = 0.5 * (Wm[i, 0, 2] - Wm[i, 2, 0])
        # the adaptive integrator's step map jumps (by about its tolerance) where the number of
        # substeps changes; a root sitting on such a jump is resolved to that level
        tl_jump = tl + c_max * rtol * (math.sqrt(ss) + p_floor)
        it = 0
        converged = False
        have_prev = False
        gprev = 0.0
        gbest = math.inf
        halvings = 0
        nf = 0
        bad = False
        while it < max_it:
            it += 1
            gn, nf, bad = _split_residual(S, E, i, Wm, x, xt, C, dt, prm, adaptive, rtol,
                                          max_sub, S1, E1, D1, det1, ns1, w, rp, rm, t3, g)
            if gn <= tl:
                converged = True
                break
            if gn < gbest:
                gbest = gn
                for c in range(6):
                    xb[c] = x[c]
            if it >= 6 and gbest <= tl_jump:
                break  # stuck on a jump of the step map, within its resolution
            if have_prev and not gn < gprev:
                # worse than the last iterate (or inadmissible): halve the last step
                halvings += 1
                if halvings > 6:
                    break
                for c in range(6):
                    step[c] *= 0.5
                    x[c] = xp[c] - step[c]
                continue
            halvings = 0
            if bad:
                # the predictor itself is inadmissible: shorten it
                for c in range(6):
                    x[c] *= 0.5
                continue
            nx = 0.0
            for c in range(6):
                nx += x[c] * x[c]
            nx = math.sqrt(nx)
            if it <= 2:
                for r in range(6):
                    for c in range(6):
                        J[r, c] = A[r, c] + (b[r] * x[c] / nx if nx > 0.0 else 0.0)
            else:
                # finite differences of g (the trial's S1 is overwritten; g is kept in rhs)
                hh = 1e-7 * nx + 1e-12 * math.sqrt(scale) + 1e-300
                for r in range(6):
                    rhs[r] = g[r]
                for c in range(6):
                    for k in range(6):
                        xh[k] = x[k]
                    xh[c] += hh
                    _split_residual(S, E, i, Wm, xh, xt, C, dt, prm, adaptive, rtol, max_sub,
                                    S1, E1, D1, det1, ns1, w, rp, rm, t3, gh)
                    for r in range(6):
                        J[r, c] = (gh[r] - rhs[r]) / hh
                for r in range(6):
                    g[r] = rhs[r]
            for r in range(6):
                rhs[r] = g[r]
            if not _solve6(J, rhs, dx):
                break
            for c in range(6):
                xp[c] = x[c]
                step[c] = dx[c]
                x[c] -= dx[c]
            gprev = gn
            have_prev = True
        if not converged:
            # the best iterate; converged if within the integrator's own resolution (the last
            # trial may also be a finite-difference one: recompute)
            converged = gbest <= tl_jump
            gn, nf, bad = _split_residual(S, E, i, Wm, xb, xt, C, dt, prm, adaptive, rtol,
                                          max_sub, S1, E1, D1, det1, ns1, w, rp, rm, t3, g)
        if not converged or nf > 0:
            n_fail += 1
        if bad and first_bad < 0:
            first_bad = i
        for a in range(3):
            for c in range(3):
                S[i, a, c] = S1[0, a, c]
        E[i] = E1[0]
        detached[i] = det1[0]
        nsub[i] = ns1[0]
    return n_fail, first_bad


# -- cache hygiene ----------------------------------------------------------------------------
def _flush_if_hypoplastic_changed() -> None:
    """Drop this module's cached kernels when ``hypoplastic.py`` changed.

    numba keys a cached kernel on its own source file only: a kernel here that calls the
    hypoplastic kernels would keep running their old compiled code after ``hypoplastic.py``
    is edited (checked with numba 0.56). A digest of that file is kept next to the cache; when
    it differs, the index of every kernel of this module is emptied before first use (numba's
    ``FunctionCache.flush``), so they compile again against the current equations.
    """
    import hashlib
    import os

    from .. import hypoplastic

    with open(hypoplastic.__file__, "rb") as fh:
        digest = hashlib.sha256(fh.read()).hexdigest()
    mine = [v for v in globals().values()
            if hasattr(v, "py_func") and getattr(v.py_func, "__module__", None) == __name__]
    try:
        path = os.path.join(mine[0]._cache._cache_path, "extensions_kernels.hypoplastic.sha256")
        old = None
        if os.path.exists(path):
            with open(path) as fh:
                old = fh.read().strip()
        if old != digest:
            for k in mine:
                k._cache.flush()
            with open(path, "w") as fh:
                fh.write(digest)
    except (AttributeError, IndexError, OSError):
        pass  # a cache this numba does not expose, or cannot write: nothing cached to go stale


_flush_if_hypoplastic_changed()
