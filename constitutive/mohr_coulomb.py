"""Elastic-perfectly plastic Mohr-Coulomb model, non-associated, tension positive.

With the principal stresses ordered ``sigma_1 >= sigma_2 >= sigma_3`` (``sigma_3`` the most
compressive), friction angle ``phi``, dilation angle ``psi`` and cohesion ``c``::

    f = (sigma_1 - sigma_3) + (sigma_1 + sigma_3) sin(phi) - 2 c cos(phi)  <= 0
    g = (sigma_1 - sigma_3) + (sigma_1 + sigma_3) sin(psi)                  (plastic potential)

so in triaxial compression (``sigma_1 = sigma_2 = -p_cell``) the axial strength is
``p_cell (1 + sin phi)/(1 - sin phi) + 2 c cos phi / (1 - sin phi)`` (compression positive), and
on the main plane the plastic strain rate has ``tr(eps_p) / (eps_p1 - eps_p3) = sin(psi)``
(dilation positive).

Return mapping (de Souza Neto, Peric & Owen, *Computational Methods for Plasticity*, 2008,
sec. 8.2.2): the elastic trial of :func:`constitutive.linear_elastic.elastic_trial` (rotated old
stress plus ``C : D dt``) is decomposed spectrally (``numpy.linalg.eigh`` on all points at
once) and returned in principal-stress space, where isotropic elasticity keeps the principal
directions fixed. For perfect plasticity every return is closed form:

1. main plane, one multiplier, if the result keeps the order ``sigma_1 >= sigma_2 >= sigma_3``;
2. otherwise an edge, two multipliers: ``sigma_1 = sigma_2`` (triaxial-compression edge) or
   ``sigma_2 = sigma_3`` (triaxial-extension edge), chosen by which order the main-plane return
   would break first, ``(s1 - s2)/(1 + sin psi)`` against ``(s2 - s3)/(1 - sin psi)`` of the
   trial; valid if both multipliers are >= 0 and the cone is not passed;
3. otherwise the apex, ``sigma = c cot(phi) I`` (zero stress for a cohesionless material).

Optional tension cut-off ``tension_cutoff`` (Pa, >= 0): after the Mohr-Coulomb return each
principal stress is capped at the cut-off. This is a Rankine return whose flow direction is
``C^-1 e_i`` (the other principal stresses are left unchanged); capping the largest principal
stress only lowers ``f``, so the result stays admissible for both surfaces. ``None`` (default)
leaves only the apex ``c cot(phi)`` as the tensile limit.

Optional dilation cut-off ``dilation_cutoff`` (a void ratio): a constant ``psi > 0`` dilates a
shearing zone without end, where a granulate stops dilating at its critical state; from this
void ratio on the return uses ``psi = 0`` (the dilation cut-off of FLAC's Mohr-Coulomb practice,
there on porosity). ``None`` (default): ``psi`` always.

Internal variables: ``plastic_volumetric_strain`` (``tr eps_p``, dilation positive) and
``plastic_shear_strain`` (accumulated ``eps_p,max - eps_p,min`` of each increment, the
engineering maximum plastic shear strain).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from .base import (
    STRESS_AND_VOID_RATIO,
    MaterialModel,
    ParameterError,
    State,
    UpdateResult,
    Variable,
    bound,
    check_bounds,
    check_finite,
    register,
)
from .linear_elastic import (
    advance_void_ratio,
    bulk_and_shear,
    check_kinematics,
    elastic_trial,
    p_wave_speed,
)

# relative tolerance for "on the surface" and for the order checks of the return
_TOL = 1e-12


@dataclasses.dataclass(frozen=True, kw_only=True)
class MohrCoulombParameters:
    """Mohr-Coulomb parameters (SI, angles in degrees). Defaults: pine, sec. 2.5.1, psi = 5."""

    phi: float = bound(0.0, 90.0, unit="deg", doc="friction angle", default=39.2)
    psi: float = bound(0.0, 90.0, lo_open=False, unit="deg", doc="dilation angle (<= phi)",
                       default=5.0)
    c: float = bound(0.0, None, lo_open=False, unit="Pa", doc="cohesion", default=0.0)
    E: float = bound(0.0, None, unit="Pa", doc="Young's modulus", default=18.2e3)
    nu: float = bound(-1.0, 0.5, doc="Poisson's ratio", default=0.4)
    particle_density: float = bound(0.0, None, unit="kg/m3", doc="particle (solid) density",
                                    default=430.0)
    tension_cutoff: float | None = None  # Pa, >= 0; None: no cut-off besides the apex
    #: void ratio at which the dilation stops (psi = 0 from there on); None: psi always
    dilation_cutoff: float | None = None

    def __post_init__(self):
        check_bounds(self, "mohr_coulomb")
        if self.psi > self.phi:
            raise ParameterError("psi", self.psi, f"[0, phi] = [0, {self.phi}] deg",
                                 "mohr_coulomb")
        t = self.tension_cutoff
        if t is not None:
            try:
                ok = math.isfinite(float(t)) and float(t) >= 0.0
            except (TypeError, ValueError):
                ok = False
            if not ok:
                raise ParameterError("tension_cutoff", t, "None or [0, inf) Pa", "mohr_coulomb")
        e = self.dilation_cutoff
        if e is not None:
            try:
                ok = math.isfinite(float(e)) and float(e) > 0.0
            except (TypeError, ValueError):
                ok = False
            if not ok:
                raise ParameterError("dilation_cutoff", e, "None or (0, inf)", "mohr_coulomb")

    @property
    def apex(self) -> float:
        """Tensile apex of the cone, ``c cot(phi)`` (Pa, tension positive)."""
        return self.c / math.tan(math.radians(self.phi))


def _return_principal(sig, K, G, sphi, spsi, cc):
    """Return ordered principal trial stresses ``sig`` (m, 3), ``s1 >= s2 >= s3``, onto the cone.

    ``cc = 2 c cos(phi)``. Returns the returned principal stresses (m, 3) and a code per point:
    1 main plane, 2 compression edge (s1 = s2), 3 extension edge (s2 = s3), 4 apex.
    """
    lam = K - 2.0 * G / 3.0

    def elastic(v):  # D^e v in principal space
        v = np.asarray(v, dtype=float)
        return 2.0 * G * v + lam * v.sum()

    nfa = np.array([1.0 + sphi, 0.0, -(1.0 - sphi)])
    da = elastic([1.0 + spsi, 0.0, -(1.0 - spsi)])
    scale = np.abs(sig).max(axis=1) + abs(cc) + 1e-300
    tol = _TOL * scale

    fa = sig @ nfa - cc
    out = sig - (fa / (nfa @ da))[:, None] * da
    code = np.ones(sig.shape[0], dtype=np.int8)
    bad = (out[:, 0] < out[:, 1] - tol) | (out[:, 1] < out[:, 2] - tol)
    if not bad.any():
        return out, code

    s = sig[bad]
    fa_b = fa[bad]
    # which order the main-plane return breaks first
    comp = (s[:, 0] - s[:, 1]) / (1.0 + spsi) <= (s[:, 1] - s[:, 2]) / (1.0 - spsi)
    res = np.empty_like(s)
    ok = np.zeros(s.shape[0], dtype=bool)
    kinds = (
        # sigma_1 = sigma_2: second plane uses sigma_2 in place of sigma_1
        (comp, np.array([0.0, 1.0 + sphi, -(1.0 - sphi)]), [0.0, 1.0 + spsi, -(1.0 - spsi)], 2),
        # sigma_2 = sigma_3: second plane uses sigma_2 in place of sigma_3
        (~comp, np.array([1.0 + sphi, -(1.0 - sphi), 0.0]), [1.0 + spsi, -(1.0 - spsi), 0.0], 3),
    )
    sub_code = np.full(s.shape[0], 4, dtype=np.int8)
    for mask, nfb, ngb, k in kinds:
        if not mask.any():
            continue
        db = elastic(ngb)
        M = np.array([[nfa @ da, nfa @ db], [nfb @ da, nfb @ db]])
        rhs = np.stack([fa_b[mask], s[mask] @ nfb - cc], axis=1)
        gam = np.linalg.solve(M, rhs.T).T
        r = s[mask] - gam[:, :1] * da - gam[:, 1:] * db
        t = tol[bad][mask]
        if k == 2:
            order = r[:, 0] >= r[:, 2] - t
        else:
            order = r[:, 0] >= r[:, 1] - t
        valid = (gam[:, 0] >= -t) & (gam[:, 1] >= -t) & order
        idx = np.flatnonzero(mask)
        res[idx] = r
        ok[idx] = valid
        sub_code[idx[valid]] = k
    apex = cc / (2.0 * sphi)  # c cot(phi)
    res[~ok] = apex
    out[bad] = res
    code[bad] = sub_code
    return out, code


@dataclasses.dataclass(frozen=True)
class MohrCoulombResult(UpdateResult):
    """An update's result with the return each point took: ``return_type`` 0 elastic, 1 plane,
    2 compression edge, 3 extension edge, 4 apex, 5 tension cut-off only."""

    return_type: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0, np.int8))


@register("mohr_coulomb")
class MohrCoulomb(MaterialModel):
    """Non-associated elastic-perfectly plastic Mohr-Coulomb; see the module docstring."""

    Parameters = MohrCoulombParameters

    def state_variables(self):
        return {**STRESS_AND_VOID_RATIO, "plastic_volumetric_strain": Variable(()),
                "plastic_shear_strain": Variable(())}

    def _extra_state(self, n):
        return {"plastic_volumetric_strain": np.zeros(n), "plastic_shear_strain": np.zeros(n)}

    def _trig(self):
        p = self.params
        phi, psi = math.radians(p.phi), math.radians(p.psi)
        return math.sin(phi), math.cos(phi), math.sin(psi)

    def yield_function(self, stress) -> np.ndarray:
        """``f`` of the module docstring in Pa (<= 0 admissible), the largest of the 6 planes."""
        sphi, cphi, _ = self._trig()
        ev = np.linalg.eigvalsh(np.asarray(stress, dtype=float))
        s1, s3 = ev[:, 2], ev[:, 0]
        return (s1 - s3) + (s1 + s3) * sphi - 2.0 * self.params.c * cphi

    def update(self, state: State, D, W, dt: float) -> MohrCoulombResult:
        D, W = check_kinematics(state, D, W)
        p = self.params
        K, G = bulk_and_shear(p.E, p.nu)
        lam = K - 2.0 * G / 3.0
        sphi, cphi, spsi = self._trig()
        cc = 2.0 * p.c * cphi
        trial = elastic_trial(state.stress, D, W, dt, lam, G)
        ev, V = np.linalg.eigh(trial)  # ascending: ev[:, 0] is sigma_3
        sig = ev[:, ::-1]
        f = (sig[:, 0] - sig[:, 2]) + (sig[:, 0] + sig[:, 2]) * sphi - cc
        scale = np.abs(sig).max(axis=1) + abs(cc) + 1e-300
        plastic = f > _TOL * scale
        code = np.zeros(state.n, dtype=np.int8)
        new = sig.copy()
        if plastic.any():
            # no dilation once the void ratio has reached the cut-off (the critical state)
            loose = (np.zeros(state.n, dtype=bool) if p.dilation_cutoff is None
                     else state.void_ratio >= p.dilation_cutoff)
            for mask, sp in ((plastic & ~loose, spsi), (plastic & loose, 0.0)):
                if mask.any():
                    new[mask], code[mask] = _return_principal(sig[mask], K, G, sphi, sp, cc)
        if p.tension_cutoff is not None:
            cut = new[:, 0] > p.tension_cutoff
            if cut.any():
                new[cut] = np.minimum(new[cut], p.tension_cutoff)
                code[cut & (code == 0)] = 5
        changed = code > 0
        if changed.any():
            # plastic strain increment C^-1 (sigma_tr - sigma) in the principal frame
            v = sig[changed] - new[changed]
            m = v.mean(axis=1, keepdims=True)
            eps = (v - m) / (2.0 * G) + m / (3.0 * K)
            state.plastic_volumetric_strain[changed] += eps.sum(axis=1)
            state.plastic_shear_strain[changed] += eps.max(axis=1) - eps.min(axis=1)
            asc = new[changed][:, ::-1]
            Vc = V[changed]
            trial[changed] = np.einsum("nij,nj,nkj->nik", Vc, asc, Vc)
        state.stress = trial
        advance_void_ratio(state.void_ratio, D, dt)
        check_finite(self.name, state)
        return MohrCoulombResult(return_type=code)

    def wave_speed(self, state: State) -> np.ndarray:
        K, G = bulk_and_shear(self.params.E, self.params.nu)
        return p_wave_speed(K, G, self.bulk_density(state))
