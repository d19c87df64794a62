"""Particle compliance: soft, compressible particles in series with the skeleton.

Wood particles are porous and deform under the contact forces; the deformation of the grains
adds to the rearrangement of the skeleton, so the strain to reach a given stress (and the strain
to peak) is larger than a rigid-grain model predicts. The particles are an isotropic elastic
compliance in series with the skeleton::

    D = D_s + D_p,     D_p = C : sigma_jaumann_rate
    C = c (1/9 I (x) I + (1 + nu_p) / (3 (1 - 2 nu_p)) (II - 1/3 I (x) I))

so that ``c = 1/K_p`` is the compliance of the particle bulk modulus (``tr D_p = -p_rate / K_p``
in compression) and the deviatoric part follows with the particles' Poisson ratio
(``1/(2 G_p) = c (1 + nu_p) / (3 (1 - 2 nu_p))``). The fitted parameter is the compliance
``compliance_per_Pa = 1/K_p`` (switch-off 0: rigid particles; ``K_p = inf`` cannot be a bound).

The split is solved per step, implicitly and vectorised: find the skeleton strain increment
``x = D_s dt`` (Mandel 6-vector) with

    g(x) = x + C : dsigma_J(x) - D dt = 0

where ``dsigma_J(x)`` is the base model's own update over the step with ``D_s = x / dt``
(Jaumann increment: the spin part ``(W sigma - sigma W) dt`` at the mid-step stress is taken
off). Predictor: the rate form with the base's tangent ``L, N`` (read off its update or, for
the hypoplastic base, its compiled rate), ``(I + C L) x + C N |x| = D dt``, which is solved in
closed form (``x = u - |x| v``, a quadratic in ``|x|``). Newton iterations with the Jacobian
``I + C (L + N (x) x/|x|)`` then drive ``|g|`` below ``1e-11 |D dt|`` (points still iterating
only). Where particles are much softer than the skeleton this remains contractive, unlike a
fixed-point split. For the hypoplastic base the whole split is compiled
(:func:`~constitutive.extensions.kernels.compliance_update`: one-point calls of its update
kernel, finite-difference Jacobians after two iterations, step halving); any other base runs the
same algorithm in numpy (:meth:`ParticleCompliance.update_generic`, chord iterations). A root
that sits on a jump of an adaptive integrator's step map (where its number of substeps changes)
is accepted to that integrator's own resolution, ``c_max rtol |sigma|``.

Two void ratios. ``void_ratio`` follows the total deformation, ``1 + e = (1 + e0) exp(tr D
dt)`` (the plugin contract: the bulk density ``rho_p / (1 + e)`` stays the mass per volume, with
``rho_p`` the nominal particle density; it is the void ratio a laboratory computes from the bulk
density). The skeleton keeps its own, ``skeleton_void_ratio``, evolving with ``D_s`` only: the
packing of uniformly compressed particles is geometrically the same packing, so the base's
density factors (pyknotropy, limit void ratios) see the arrangement, not the particle volume.
Hence the peak strength of a drained test stays the base's and only the strain to reach it
grows. A step that would compress the material beyond its pore space (``void_ratio <= 0``:
far too compliant particles for the stress) raises :class:`~constitutive.base.UpdateError`.

``compliance_per_Pa = 0``: ``D_s = D``, the base update unchanged (bit for bit).
"""

from __future__ import annotations

import dataclasses
import math

import numba
import numpy as np

from ..base import State, UpdateError, UpdateResult, Variable, check_bounds
from ..hypoplastic import Hypoplastic
from .common import (
    ONE6,
    ExtendedModel,
    Mechanism,
    check_shapes,
    from_mandel,
    param,
    rate_tangent,
    to_mandel,
)
from .kernels import compliance_update

#: Newton tolerance on |g| relative to |D dt|, and the iterations allowed
TOL = 1e-11
MAX_ITERATIONS = 30


@dataclasses.dataclass(frozen=True)
class ParticleComplianceParameters:
    compliance_per_Pa: float = param(0.0, 1e-2, lo_open=False, default=0.0, switch_off=0.0,
                                     unit="1/Pa", doc="particle compliance 1/K_p (K_p: bulk "
                                     "modulus of the particles in the skeleton)", log=True,
                                     fit_lo=1e-9, fit_hi=1e-5)
    nu_p: float = param(-1.0, 0.5, default=0.3, doc="Poisson's ratio of the particles",
                        fit=False)

    def __post_init__(self):
        check_bounds(self, "extension particle_compliance")


def compliance_matrix(c: float, nu: float) -> np.ndarray:
    """Mandel 6x6 isotropic compliance with bulk compliance ``c`` and Poisson ratio ``nu``."""
    vol = np.outer(ONE6, ONE6) / 3.0
    dev = np.eye(6) - vol
    return c * (vol / 3.0 + (1.0 + nu) / (3.0 * (1.0 - 2.0 * nu)) * dev)


class ParticleCompliance(ExtendedModel):
    """Elastic particles in series with the base skeleton (module docstring)."""

    mechanism = "particle_compliance"
    Parameters = ParticleComplianceParameters
    applies_to = ("oedometer", "simple_shear", "isotropic", "triaxial")
    description = ("particle compliance (soft, compressible particles: more strain to reach "
                   "the same stress, strain to peak much larger)")

    def __init__(self, base, params=None, **values):
        super().__init__(base, params, **values)
        mp = self.mechanism_params
        self.c = float(mp.compliance_per_Pa)
        self.C = compliance_matrix(self.c, float(mp.nu_p))
        self.c_max = float(np.linalg.eigvalsh(self.C).max())

    def own_state_variables(self):
        return {"skeleton_void_ratio": Variable(())}

    def _own_initial_state(self, state: State):
        return {"skeleton_void_ratio": state.void_ratio.copy()}

    def _skeleton_view(self, state: State) -> State:
        """The state as the base sees it: same arrays, void ratio = the skeleton's."""
        fields = dict(state.fields)
        fields["void_ratio"] = fields.pop("skeleton_void_ratio")
        return State(**fields)

    def update(self, state: State, D, W, dt: float) -> UpdateResult:
        D, W = check_shapes(state, D, W)
        if self.c == 0.0:
            result = self._base_update(state, D, W, dt)
            state.skeleton_void_ratio[:] = state.void_ratio
            return result
        dt = float(dt)
        e0 = state.void_ratio.copy()
        view = self._skeleton_view(state)
        if isinstance(self.base, Hypoplastic):
            bp = self.base.params
            n_fail, bad = compliance_update(
                view.stress, view.void_ratio, D, W, dt, self.base._prm, self.C, self.c_max,
                bp.integrator == "adaptive", bp.rtol, int(bp.max_substeps), TOL,
                MAX_ITERATIONS, view.detached, view.substeps)
            if bad >= 0:
                raise UpdateError(
                    f"{self.name}: point {bad} left the admissible state (skeleton void ratio "
                    f"{view.void_ratio[bad]:.4g}) in a step of {dt:.3g} s with |D| = "
                    f"{np.linalg.norm(D[bad]):.3g} 1/s", bad)
            unconverged = int(n_fail)
        else:
            unconverged = self.update_generic(view, D, W, dt)
        i = _total_void_ratio(state.void_ratio, e0, D, dt)
        if i >= 0:
            raise UpdateError(
                f"{self.name}: point {i} compressed beyond its pore space (void ratio "
                f"{state.void_ratio[i]:.4g}) in a step of {dt:.3g} s; the particles are too "
                "compliant for this stress", i)
        self._check(state)
        return UpdateResult(unconverged=unconverged)

    def update_generic(self, view: State, D, W, dt: float) -> int:
        """The split for any base model, in numpy (the compiled kernel's algorithm; ``view``
        holds the skeleton void ratio as ``void_ratio``). Returns the count of points whose
        iteration missed its tolerance, plus one per base update that reported one."""
        n = view.n
        target = to_mandel(D) * dt
        L, N = rate_tangent(self.base, view)
        C = self.C
        A = np.eye(6) + C @ L  # (n, 6, 6)
        b = N @ C.T  # C N
        # predictor: (I + C L) x + C N |x| = D dt  ->  x = u - xi v, xi = |x|
        uv = np.linalg.solve(A, np.stack([target, b], axis=2))
        u, v = uv[..., 0], uv[..., 1]
        uu = np.einsum("nk,nk->n", u, u)
        uvd = np.einsum("nk,nk->n", u, v)
        vv = np.einsum("nk,nk->n", v, v)
        with np.errstate(invalid="ignore", divide="ignore"):
            xi = np.where(vv < 1.0, (-uvd + np.sqrt(uvd * uvd + (1.0 - vv) * uu))
                          / (1.0 - vv), np.sqrt(uu))
        xi = np.where(np.isfinite(xi), np.maximum(xi, 0.0), np.sqrt(uu))
        x = u - xi[:, None] * v
        # relative to the increment, but not below the round-off of C : dsigma (holds); a root
        # on a jump of an adaptive base integrator is resolved to its tolerance
        ns = np.linalg.norm(to_mandel(view.stress), axis=1)
        tol = TOL * np.linalg.norm(target, axis=1) + 1e-13 * self.c_max * ns + 1e-300
        bp = self.base.params
        tol_jump = tol + self.c_max * float(getattr(bp, "rtol", 0.0)) * (
            ns + float(getattr(bp, "p_floor", 0.0)))
        active = np.arange(n)
        result = view.copy()
        n_unconv = 0
        it = 0
        while active.size:
            it += 1
            xa = x[active]
            sub, dsig, base_result = self._trial(view, active, xa, W, dt)
            g = xa + dsig @ C.T - target[active]
            done = np.linalg.norm(g, axis=1) <= tol[active]
            last = it >= MAX_ITERATIONS
            if last:
                gnorm = np.linalg.norm(g, axis=1)
                n_unconv += int((gnorm > tol_jump[active]).sum())
                done[:] = True
            if done.any():
                result.put(active[done], sub.take(done))
                n_unconv += int(base_result.unconverged > 0)
            if last or done.all():
                break
            keep = ~done
            ia = active[keep]
            xk = xa[keep]
            nx = np.linalg.norm(xk, axis=1)
            xhat = xk / np.maximum(nx, 1e-300)[:, None]
            J = A[ia] + np.einsum("nk,nl->nkl", b[ia], xhat)
            x[ia] = xk - np.linalg.solve(J, g[keep][..., None])[..., 0]
            active = ia
        view.assign(result)
        return n_unconv

    def _trial(self, state: State, idx, x, W, dt):
        """The base update of points ``idx`` from ``state`` with ``D_s = x / dt``; returns the
        trial state, its Jaumann stress increment (Mandel) and the base's result."""
        sub = state.take(idx)
        s0 = sub.stress.copy()
        Wi = W[idx]
        base_result = self.base.update(sub, from_mandel(x) / dt, Wi, dt)
        mid = 0.5 * (s0 + sub.stress)
        spin = (Wi @ mid - mid @ Wi) * dt
        return sub, to_mandel(sub.stress - s0 - spin), base_result


@numba.njit(cache=True, error_model="numpy")
def _total_void_ratio(E, E0, Dm, dt):
    """:func:`~constitutive.extensions.common.kinematic_void_ratio` into ``E``, compiled
    (called once per update); returns the first point without pore space left, or -1."""
    bad = -1
    for i in range(E.shape[0]):
        E[i] = (1.0 + E0[i]) * math.exp((Dm[i, 0, 0] + Dm[i, 1, 1] + Dm[i, 2, 2]) * dt) - 1.0
        if bad < 0 and not E[i] > 0.0:
            bad = i
    return bad


#: what the diagnosis and its benchmark know of this mechanism (:mod:`constitutive.extensions`)
MECHANISM = Mechanism(
    model=ParticleCompliance,
    order=50,
    hints=("early peak",),
    strengths={"compliance_per_Pa": ("log", 5e-7, 2e-6)},
    label="particle")
