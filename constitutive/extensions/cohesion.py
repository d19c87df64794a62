"""Cohesion: capillary bonding of moist particles as a tensile strength (stress shift).

Liquid bridges between moist particles pull them together with a pressure of the order of the
capillary suction times the saturation; macroscopically this acts like an isotropic
pre-stress: the skeleton carries the applied stress plus the bonding pressure ``c_t``. The base
model therefore works on the *shifted* stress (tension positive)::

    sigma_skeleton = sigma - c_t I          (shifted into compression by c_t)
    sigma_skeleton_rate = base rate at sigma_skeleton          (Jaumann, base's own update)

``c_t`` is the isotropic tensile strength (Pa, switch-off 0): the material carries an
isotropic tension up to ``c_t`` (less the base's detachment floor), its strength envelope is
shifted along the normal-stress axis (``tau = (sigma_n + c_t) tan phi`` at the critical state of
a frictional base, i.e. an apparent cohesion ``c = c_t tan phi``), and the shear/normal stress
ratio at the critical state rises at low normal stress. The base's pressure-dependent
quantities (hypoplastic barotropy and limit void ratios) see the shifted pressure.

An isotropic shift commutes with the spin (``W (sigma - c I) - (sigma - c I) W = W sigma -
sigma W``), so the base's Jaumann correction is the right one for ``sigma``. With ``c_t = 0``
the shift adds and removes exact zeros: the base model bit for bit.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ..base import State, UpdateResult, check_bounds
from .common import ExtendedModel, Mechanism, check_shapes, param


@dataclasses.dataclass(frozen=True)
class CohesionParameters:
    c_t: float = param(0.0, 1e7, lo_open=False, default=0.0, switch_off=0.0, unit="Pa",
                       doc="isotropic tensile strength from capillary bonding (stress shift)",
                       log=True, fit_lo=1.0, fit_hi=1e5)

    def __post_init__(self):
        check_bounds(self, "extension cohesion")


class Cohesion(ExtendedModel):
    """The base model on the stress shifted by ``-c_t I`` (module docstring)."""

    mechanism = "cohesion"
    Parameters = CohesionParameters
    applies_to = ("oedometer", "simple_shear", "isotropic", "triaxial")
    description = ("cohesion (capillary bonding of moist particles: a tensile strength, "
                   "higher shear strength at low normal stress)")

    def __init__(self, base, params=None, **values):
        super().__init__(base, params, **values)
        self.c_t = float(self.mechanism_params.c_t)

    def _shift(self, stress: np.ndarray, sign: float) -> None:
        if stress.flags.c_contiguous:
            # the diagonal as one strided view (one operation; the shift runs twice per
            # update, and an update of one point costs microseconds)
            diag = stress.reshape(-1, 9)[:, ::4]
            diag -= sign * self.c_t
            return
        for i in range(3):
            stress[:, i, i] -= sign * self.c_t

    def initial_state(self, n: int, stress, void_ratio) -> State:
        s = np.array(np.broadcast_to(np.asarray(stress, dtype=float), (n, 3, 3)))
        self._shift(s, 1.0)
        st = self.base.initial_state(n, s, void_ratio)
        self._shift(st.stress, -1.0)
        return st

    def update(self, state: State, D, W, dt: float) -> UpdateResult:
        D, W = check_shapes(state, D, W)
        self._shift(state.stress, 1.0)
        try:
            result = self._base_update(state, D, W, dt)
        finally:
            self._shift(state.stress, -1.0)
        self._check(state)
        return result

    def wave_speed(self, state: State) -> np.ndarray:
        shifted = state.copy()
        self._shift(shifted.stress, 1.0)
        return self.base.wave_speed(shifted)


#: what the diagnosis and its benchmark know of this mechanism (:mod:`constitutive.extensions`)
MECHANISM = Mechanism(
    model=Cohesion,
    order=20,
    hints=("low-stress strength",),
    strengths={"c_t": ("log", 600.0, 2500.0)})
