"""Small-strain stiffness: stiff response after load reversals (intergranular strain).

Hypoplasticity alone gives the same tangent right after a reversal as on a long reloading path,
so unload-reload loops come out too soft and cyclic loading ratchets. The intergranular strain
of Niemunis & Herle (1997) is a strain-like memory ``h`` of the recent deformation (the
deformation of the interface layer between grains). With ``rho = |h| / R`` and
``h_hat = h / |h|``, the stress rate is (their Eq. 4, ``L`` and ``N`` of the base rate equation
``sigma_rate = L : D + N |D|``)::

    y = rho^chi,    m_T = (m_R + 3) / 4
    h_hat : D > 0:  sigma_rate = [y m_T + (1 - y) m_R] L : D + y (1 - m_T) L : h_hat (h_hat : D)
                                 + (s y (h_hat : D) + (1 - s) |D|) N
    h_hat : D <= 0: sigma_rate = [y m_T + (1 - y) m_R] L : D + y (m_R - m_T) L : h_hat (h_hat : D)
                                 + (1 - s) |D| N
    h_rate = (I - h_hat (x) h_hat rho^beta_r) : D   (h_hat : D > 0),   = D   otherwise

plus the spin terms of the Jaumann rate on ``sigma`` and on ``h`` (``h`` is a strain-like
tensor of the material and turns with it). ``|h| <= R`` always.

Behaviour: after a 180 deg reversal (``h`` against ``D``) the stiffness is ``m_R L``; after a
90 deg change ``m_T L``; with continued monotonic straining (``rho -> 1``, ``h_hat -> D/|D|``)
the response returns to the base model's within a strain of a few ``R``.

``s`` blends the mobilisation of the ``N`` term between the base model (``s = 0``: ``N |D|``)
and Niemunis & Herle (``s = 1``: ``y (h_hat : D) N`` loading, 0 on reversal). It is tied to the
reversal multiplier, ``s = min(1, m_R - 1)``, and ``m_T`` is tied to it as above (which gives the
``m_R = 5, m_T = 2`` of Niemunis & Herle's sands). So for ``m_R >= 2`` the model *is* Niemunis &
Herle's, and ``m_R = 1`` (switch-off) gives ``m_T = 1, s = 0``: every added term vanishes and the
rate is the base's, ``L : D + N |D|``. There the stress update is the base model's own update
(bit for bit); ``h`` still evolves with the deformation.

``L : X`` and ``N`` are read off the base's compiled rate at ``+X`` and ``-X`` (the ``N`` term is
even in ``D``: ``L : X = (r(X) - r(-X)) / 2``, ``N |X| = (r(X) + r(-X)) / 2``), so the
Gudehus-Bauer equations exist once (``constitutive.extensions.kernels``). Integration:
modified Euler with the base's error control on the stress, a bound on the error of ``h/R``
and substeps of at most ``R / (1 + beta_r)`` strain; detachment as in the base kernel
(floor stress; a detached point forgets ``h``).

Initial state: ``h = R sigma / |sigma|`` (fully mobilised along the initial stress, as after
the proportional consolidation that produced it), ``0`` at a detached point.

Second law, ``law = 1``: a *degradation curve* with a Masing-type reversal rule (the way
small-strain stiffness is described in soil dynamics: the tangent stiffness falls from its
small-strain value with the strain since the last reversal, Hardin & Drnevich 1972; Masing
1926). The base's (corotational) stress increment of each step is multiplied by::

    f = 1 + (m_R - 1) / (1 + |Delta| / R)^2

where ``Delta`` (state ``strain_since_reversal``, a strain-like tensor turning with the
material) is the strain accumulated since the last reversal, taken at mid-step, and a reversal
is a strain increment pointing back against it (``D : Delta < 0``), which restarts ``Delta``
from zero. So right after a reversal the response is ``m_R`` times the base's (its inelastic
part included, unlike the intergranular strain, where a reversal is elastic), the excess
stiffness falls to a quarter at ``|Delta| = R`` and to a few per cent beyond ``5 R``. Only
``m_R`` and ``R`` act; ``m_R = 1`` is the base's own update bit for bit; a point the base
detaches (stress at its floor) keeps the base's stress. Initial state:
``Delta`` = one unit of strain along the initial stress direction (the consolidation that
produced the stress, long past: ``f - 1 < (m_R - 1) R^2``).
"""

from __future__ import annotations

import dataclasses
import math

import numba
import numpy as np

from ..base import ParameterError, State, UpdateError, UpdateResult, Variable, check_bounds
from ..hypoplastic import Hypoplastic
from .common import ExtendedModel, Form, Mechanism, check_shapes, param
from .kernels import igs_update


@dataclasses.dataclass(frozen=True, kw_only=True)
class SmallStrainParameters:
    m_R: float = param(1.0, 20.0, lo_open=False, default=1.0, switch_off=1.0,
                       doc="stiffness multiplier after a 180 deg strain reversal "
                           "(m_T = (m_R + 3)/4 after a 90 deg change)", fit_lo=1.0,
                       fit_hi=10.0)
    R: float = param(1e-5, 1e-2, default=1e-4,
                     doc="intergranular strain amplitude (size of the elastic range)",
                     log=True, fit_lo=2e-5, fit_hi=1e-2)
    beta_r: float = param(0.0, 20.0, default=0.5, doc="exponent of the evolution of h",
                          fit_lo=0.05, fit_hi=5.0)
    chi: float = param(0.0, 20.0, default=6.0,
                       doc="exponent of the interpolation in rho = |h|/R", fit_lo=1.0,
                       fit_hi=12.0)
    law: float = param(0.0, 1.0, lo_open=False, hi_open=False, default=0.0, fit=False,
                       doc="0: intergranular strain (Niemunis & Herle); 1: degradation curve "
                           "with the strain since the last reversal (module docstring)")

    def __post_init__(self):
        check_bounds(self, "extension small_strain_stiffness")
        if self.law not in (0.0, 1.0):
            raise ParameterError("law", self.law, "0 (intergranular strain) or 1 (degradation "
                                 "curve)", "extension small_strain_stiffness")


class SmallStrainStiffness(ExtendedModel):
    """Niemunis-Herle intergranular strain on a hypoplastic base (module docstring)."""

    mechanism = "small_strain_stiffness"
    Parameters = SmallStrainParameters
    applies_to = ("oedometer", "simple_shear", "isotropic", "triaxial")
    description = "small-strain stiffness (stiff response after load reversals)"
    requires = Hypoplastic

    def __init__(self, base, params=None, **values):
        super().__init__(base, params, **values)
        p = self.mechanism_params
        m_T = (p.m_R + 3.0) / 4.0
        s = min(1.0, p.m_R - 1.0)
        self.m_T = m_T
        self._igs = np.array([p.m_R, m_T, p.R, p.beta_r, p.chi, s], dtype=float)
        self._off = p.m_R == 1.0
        self.law = int(p.law)

    def own_state_variables(self):
        if self.mechanism_params.law == 1.0:  # called by the wrapper's __init__
            return {"strain_since_reversal": Variable((3, 3))}
        return {"intergranular_strain": Variable((3, 3))}

    def _own_initial_state(self, state: State):
        s = state.stress
        ns = np.sqrt(np.einsum("nij,nij->n", s, s))
        unit = s / np.maximum(ns, 1e-300)[:, None, None]
        det = getattr(state, "detached", np.zeros(state.n, dtype=bool))
        if self.law == 1:
            unit[ns == 0] = 0.0
            return {"strain_since_reversal": unit}
        h = self.mechanism_params.R * unit
        h[det | (ns == 0)] = 0.0
        return {"intergranular_strain": h}

    def degradation(self, size: np.ndarray) -> np.ndarray:
        """Multiplier ``f`` of law 1 at ``|Delta| = size`` (module docstring)."""
        p = self.mechanism_params
        return 1.0 + (p.m_R - 1.0) / (1.0 + np.asarray(size) / p.R) ** 2

    def _update_degradation(self, state: State, D, W, dt: float) -> UpdateResult:
        # compiled before and after the base update: in the element lab an update of one point
        # costs microseconds, which numpy's call overhead would double
        dt = float(dt)
        delta = state.strain_since_reversal
        n = state.n
        f = np.empty(n)
        spin_d = np.empty((n, 3, 3))
        p = self.mechanism_params
        _reversal_start(D, W, delta, dt, float(p.m_R), float(p.R), f, spin_d)
        if self._off:
            result = self._base_update(state, D, W, dt)
        else:
            s0 = state.stress.copy()
            result = self._base_update(state, D, W, dt)
            # a detached point keeps the base's floor stress
            _degrade_increment(state.stress, s0, W, f, state.detached, dt)
        _advance_since_reversal(delta, D, spin_d, dt)
        return result

    def update(self, state: State, D, W, dt: float) -> UpdateResult:
        D, W = check_shapes(state, D, W)
        if self.law == 1:
            return self._update_degradation(state, D, W, dt)
        base = self.base
        bp = base.params
        if self._off:
            # m_R = 1: the base's update gives the stress (and the count); the kernel only
            # advances the intergranular strain
            result = self._base_update(state, D, W, dt)
            _, bad = igs_update(state.stress, state.void_ratio, state.intergranular_strain,
                                D, W, float(dt), base._prm, self._igs, bp.rtol,
                                int(bp.max_substeps), False, state.detached, state.substeps)
        else:
            n_fail, bad = igs_update(state.stress, state.void_ratio, state.intergranular_strain,
                                     D, W, float(dt), base._prm, self._igs, bp.rtol,
                                     int(bp.max_substeps), True, state.detached,
                                     state.substeps)
            result = UpdateResult(unconverged=int(n_fail))
        if bad >= 0:
            raise UpdateError(
                f"{self.name}: point {bad} left the admissible state (void ratio "
                f"{state.void_ratio[bad]:.4g}, stress trace {np.trace(state.stress[bad]):.4g} Pa)"
                f" in a step of {dt:.3g} s with |D| = {np.linalg.norm(D[bad]):.3g} 1/s", bad)
        return result

    def wave_speed(self, state: State) -> np.ndarray:
        # the stiffest response is m_R times the base's tangent
        return self.base.wave_speed(state) * np.sqrt(self.mechanism_params.m_R)


@numba.njit(cache=True, error_model="numpy")
def _corotation(W, X, i, dt, out):
    """``out = (W X - X W) dt`` at point ``i``: the co-rotation of the tensor ``X`` over the
    step (Jaumann)."""
    for a in range(3):
        for b in range(3):
            wx = 0.0
            xw = 0.0
            for k in range(3):
                wx += W[i, a, k] * X[i, k, b]
                xw += X[i, a, k] * W[i, k, b]
            out[a, b] = (wx - xw) * dt


@numba.njit(cache=True, error_model="numpy")
def _reversal_start(D, W, delta, dt, m_R, R, f, spin_d):
    """Law 1 before the base update: ``Delta`` restarts where ``D : Delta < 0``; ``spin_d``
    is its Jaumann spin term over the step and ``f`` the multiplier at mid-step."""
    for i in range(D.shape[0]):
        dot = 0.0
        for a in range(3):
            for b in range(3):
                dot += D[i, a, b] * delta[i, a, b]
        if dot < 0.0:
            for a in range(3):
                for b in range(3):
                    delta[i, a, b] = 0.0
        _corotation(W, delta, i, dt, spin_d[i])
        size = 0.0
        for a in range(3):
            for b in range(3):
                mid = delta[i, a, b] + 0.5 * (D[i, a, b] * dt + spin_d[i, a, b])
                size += mid * mid
        f[i] = 1.0 + (m_R - 1.0) / (1.0 + math.sqrt(size) / R) ** 2


@numba.njit(cache=True, error_model="numpy")
def _degrade_increment(S, S0, W, f, detached, dt):
    """Law 1 after the base update: the co-rotated stress increment scaled by ``f``
    (detached points keep the base's stress)."""
    spin = np.empty((3, 3))
    for i in range(S.shape[0]):
        if detached[i]:
            continue
        _corotation(W, S0, i, dt, spin)
        for a in range(3):
            for b in range(3):
                S[i, a, b] = S0[i, a, b] + spin[a, b] + f[i] * (S[i, a, b] - S0[i, a, b]
                                                                - spin[a, b])


@numba.njit(cache=True, error_model="numpy")
def _advance_since_reversal(delta, D, spin_d, dt):
    for i in range(D.shape[0]):
        for a in range(3):
            for b in range(3):
                delta[i, a, b] += D[i, a, b] * dt + spin_d[i, a, b]


#: what the diagnosis and its benchmark know of this mechanism (:mod:`constitutive.extensions`)
MECHANISM = Mechanism(
    model=SmallStrainStiffness,
    order=30,
    # the stiffness after a reversal is either the intergranular strain's (elastic right
    # after the reversal, back to the base after a strain of a few R) or a degradation
    # curve (the whole response, inelastic part included, m_R times stiffer at the
    # reversal, falling with the strain since it), whose shape is fixed: it has no chi
    forms=(Form(label="as intergranular strain", fixed={"law": 0.0}),
           Form(label="as a degradation curve", fixed={"law": 1.0}, free=("m_R", "R"))),
    # the sharpness chi of the intergranular-strain transition decides how quickly the
    # stiffness after a reversal decays (gradually in a soft granulate, late and suddenly
    # in Niemunis & Herle's sands)
    free=("m_R", "R", "chi"),
    hints=("soft unloading",),
    strengths={"m_R": ("lin", 4.0, 8.0), "R": ("log", 2e-4, 1e-3)},
    label="small_strain")
