"""Rate dependence: friction rising with the inertial number (mu(I)-like).

In dense granular flow the friction coefficient grows with the inertial number, the ratio of
the time a grain takes to fall into a hole under the confining pressure to the time the shear
takes to move it out of it (GDR MiDi 2004; Jop, Forterre & Pouliquen 2006; the DP-mu(I) model
of thesis sec. 5.2.3, :mod:`constitutive.dp_mu_i`)::

    I = gamma_dot d sqrt(rho_p / p),         gamma_dot = sqrt(2) |dev D|
    phi_c(I) = phi_c + dphi I / (I_0 + I)

``gamma_dot`` is the engineering shear rate in simple shear (as in dp_mu_i), ``d`` the mean
particle size (a measured property, not fitted by default), ``rho_p`` the base's particle
density, ``p = -tr(sigma)/3`` (at least the base's ``p_floor``). ``dphi`` (deg, switch-off 0)
is the rise of the critical friction angle from the quasi-static value to the fast-flow limit,
``I_0`` the inertial number of half the rise.

The base hypoplastic model is evaluated with a per-point critical friction angle: ``phi_c``
enters its rate equation only through ``c1``, ``c2`` and ``h_i`` (with ``k_b`` built from
``h_i``), so every point gets its own packed parameter row (``HypoplasticParameters.as_array``
with those four constants recomputed) and the hypoplastic update kernel runs on it
(:func:`constitutive.extensions.kernels.update_per_point`: the base's own integrator, spin and
detachment, compiled, no Python loop). ``I`` is taken from the stress at the start of the step
and the step's ``D`` (explicit in the rate; the lab's Newton iteration sees the dependence on
``D``). Points with ``I = 0`` (no shear) and every point when ``dphi = 0`` use the base's row as
it is: with ``dphi = 0`` the model is the base bit for bit. The critical stress ratio then
follows ``phi_c(I)``: the model is rate dependent where the base is not.
"""

from __future__ import annotations

import dataclasses
import math

import numba
import numpy as np

from ..base import ParameterError, State, UpdateError, UpdateResult, Variable, check_bounds
from ..hypoplastic import Hypoplastic, _wave_speed_kernel
from .common import ExtendedModel, Mechanism, check_shapes, param
from .kernels import update_per_point


@dataclasses.dataclass(frozen=True)
class RateParameters:
    dphi: float = param(0.0, 40.0, lo_open=False, default=0.0, switch_off=0.0, unit="deg",
                        doc="rise of the critical friction angle at large inertial number",
                        fit_lo=0.0, fit_hi=20.0)
    I_0: float = param(1e-9, 10.0, default=9e-4,
                       doc="inertial number of half the rise (thesis sec. 5.3.6: 0.0009)",
                       log=True, fit_lo=1e-6, fit_hi=1.0)
    d: float = param(0.0, 1.0, default=0.82e-3, unit="m",
                     doc="mean particle size (thesis Table 5.2: 0.82 mm)", fit=False)

    def __post_init__(self):
        check_bounds(self, "extension rate_dependence")


def packed_rows(base: Hypoplastic, phi: np.ndarray) -> np.ndarray:
    """Packed hypoplastic parameter rows (n, 13) for critical friction angles ``phi`` (deg)."""
    p = base.params
    P = np.repeat(base._prm[None, :], phi.shape[0], axis=0)
    s = np.sin(np.radians(phi))
    c1 = math.sqrt(3.0 / 8.0) * (3.0 - s) / s
    c2 = 3.0 / 8.0 * (3.0 + s) / s
    r = ((p.e_i0 - p.e_d0) / (p.e_c0 - p.e_d0)) ** p.alpha
    h_i = 1.0 / c1**2 + 1.0 / 3.0 - r / (c1 * math.sqrt(3.0))
    k_b = (p.e_i0 / p.e_c0) ** p.beta * p.h_s / (p.n * h_i)
    changed = phi != p.phi_c
    P[changed, 0] = c1[changed]
    P[changed, 1] = c2[changed]
    P[changed, 9] = h_i[changed]
    P[changed, 11] = k_b[changed]
    return P


class RateDependence(ExtendedModel):
    """Hypoplasticity with ``phi_c(I)`` per point (module docstring)."""

    mechanism = "rate_dependence"
    Parameters = RateParameters
    applies_to = ("simple_shear", "triaxial", "oedometer")
    description = ("rate dependence (friction rising with shear rate: inertial number "
                   "I = gamma_dot d sqrt(rho_p/p))")
    requires = Hypoplastic

    def __init__(self, base, params=None, **values):
        super().__init__(base, params, **values)
        mp = self.mechanism_params
        bp = base.params
        top = bp.phi_c + mp.dphi
        if top >= 90.0:
            raise ParameterError("dphi", mp.dphi, f"phi_c + dphi < 90 deg (phi_c = {bp.phi_c:g})",
                                 "extension rate_dependence")
        if mp.dphi > 0.0 and packed_rows(base, np.array([top]))[0, 9] <= 0.0:
            raise ParameterError("dphi", mp.dphi, "values keeping h_i > 0 at phi_c + dphi",
                                 "extension rate_dependence")
        self.dphi = float(mp.dphi)
        self._k = mp.d * math.sqrt(bp.particle_density)  # I = k gamma_dot / sqrt(p)
        # constants of packed_rows (compiled per point in the update: in the element lab an
        # update of one point costs microseconds, which numpy's call overhead would double)
        self._r = ((bp.e_i0 - bp.e_d0) / (bp.e_c0 - bp.e_d0)) ** bp.alpha
        self._kb = (bp.e_i0 / bp.e_c0) ** bp.beta
        # the wave speed is not monotonic in phi_c: bound it by the largest of a few samples
        self._wave_rows = packed_rows(base, np.linspace(bp.phi_c, top, 5))

    def own_state_variables(self):
        return {"inertial_number": Variable(())}

    def _own_initial_state(self, state: State):
        return {"inertial_number": np.zeros(state.n)}

    def friction_angle(self, stress: np.ndarray, D: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(phi_c(I) in deg, I) of every point for the rate of deformation ``D``."""
        tr = np.einsum("nii->n", D)
        dev = D - tr[:, None, None] / 3.0 * np.eye(3)
        gdot = math.sqrt(2.0) * np.sqrt(np.einsum("nij,nij->n", dev, dev))
        p = np.maximum(-np.einsum("nii->n", stress) / 3.0, self.base.params.p_floor)
        I = self._k * gdot / np.sqrt(p)
        return self.base.params.phi_c + self.dphi * I / (self.mechanism_params.I_0 + I), I

    def update(self, state: State, D, W, dt: float) -> UpdateResult:
        D, W = check_shapes(state, D, W)
        if self.dphi == 0.0:
            return self._base_update(state, D, W, dt)
        bp = self.base.params
        n = state.n
        P = np.empty((n, self.base._prm.shape[0]))
        I = np.empty(n)
        _rows_at_rate(state.stress, D, self.base._prm, self._k, bp.p_floor, bp.phi_c, self.dphi,
                      self.mechanism_params.I_0, self._r, self._kb, bp.h_s, bp.n, P, I)
        n_fail, bad = update_per_point(state.stress, state.void_ratio, D, W, float(dt), P,
                                       bp.integrator == "adaptive", bp.rtol,
                                       int(bp.max_substeps), state.detached, state.substeps)
        state.inertial_number[:] = I
        if bad >= 0:
            raise UpdateError(
                f"{self.name}: point {bad} left the admissible state (void ratio "
                f"{state.void_ratio[bad]:.4g}, stress trace {np.trace(state.stress[bad]):.4g} Pa)"
                f" in a step of {dt:.3g} s with |D| = {np.linalg.norm(D[bad]):.3g} 1/s", bad)
        return UpdateResult(unconverged=int(n_fail))

    def wave_speed(self, state: State) -> np.ndarray:
        # an upper bound over phi_c .. phi_c + dphi (sampled; the variation is a few per cent)
        out = np.empty(state.n)
        best = np.zeros(state.n)
        for row in self._wave_rows:
            _wave_speed_kernel(state.stress, state.void_ratio, row,
                               float(self.base.params.particle_density), out)
            np.maximum(best, out, out=best)
        return best


@numba.njit(cache=True, error_model="numpy")
def _rows_at_rate(S, Dm, prm, k, p_floor, phi_c, dphi, I_0, r, kb, h_s, n_exp, P, I):
    """:meth:`RateDependence.friction_angle` and :func:`packed_rows` per point: ``I`` and the
    packed hypoplastic rows ``P`` at ``phi_c(I)``."""
    c13 = math.sqrt(3.0 / 8.0)
    sq3 = math.sqrt(3.0)
    for i in range(S.shape[0]):
        tr = Dm[i, 0, 0] + Dm[i, 1, 1] + Dm[i, 2, 2]
        dd = 0.0
        for a in range(3):
            for b in range(3):
                v = Dm[i, a, b] - (tr / 3.0 if a == b else 0.0)
                dd += v * v
        gdot = math.sqrt(2.0) * math.sqrt(dd)
        p = max(-(S[i, 0, 0] + S[i, 1, 1] + S[i, 2, 2]) / 3.0, p_floor)
        inert = k * gdot / math.sqrt(p)
        I[i] = inert
        phi = phi_c + dphi * inert / (I_0 + inert)
        for c in range(prm.shape[0]):
            P[i, c] = prm[c]
        if phi != phi_c:
            s = math.sin(math.radians(phi))
            c1 = c13 * (3.0 - s) / s
            h_i = 1.0 / c1**2 + 1.0 / 3.0 - r / (c1 * sq3)
            P[i, 0] = c1
            P[i, 1] = 3.0 / 8.0 * (3.0 + s) / s
            P[i, 9] = h_i
            P[i, 11] = kb * h_s / (n_exp * h_i)


#: what the diagnosis and its benchmark know of this mechanism (:mod:`constitutive.extensions`)
MECHANISM = Mechanism(
    model=RateDependence,
    order=40,
    hints=("rate effect",),
    strengths={"dphi": ("lin", 8.0, 20.0), "I_0": ("log", 1e-6, 5e-6)},
    label="rate")
