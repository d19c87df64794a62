"""Elastic-perfectly plastic von Mises (J2) model with radial return, tension positive.

Yield function, with ``s`` the stress deviator and ``c`` the yield stress in pure shear::

    f = sqrt(3 J2) - sqrt(3) c = sqrt(3/2) |s| - sqrt(3) c <= 0

i.e. ``|s| / sqrt(2) <= c``: in pure (simple) shear the shear stress saturates at ``c``, and the
uniaxial yield stress is ``sqrt(3) c``. ``c`` is the undrained shear strength of the Prandtl
punch problem, whose limit pressure is ``(2 + pi) c`` (the solver's verification test).

Update (associated flow, perfect plasticity, exact for a linear yield surface in ``|s|``): the
elastic trial ``s_tr`` of :func:`constitutive.linear_elastic.elastic_trial` (Hughes-Winget
rotation of the old stress plus ``C : D dt``) is scaled back onto the surface,
``s = s_tr sqrt(2) c / |s_tr|`` where ``|s_tr| > sqrt(2) c``; the pressure stays elastic. The
plastic multiplier is ``dlam = (|s_tr| - sqrt(2) c) / (2 G)`` and the equivalent plastic strain
``eps_p`` grows by ``sqrt(2/3) dlam`` (the usual ``sqrt(2/3 eps_p:eps_p)``).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from .base import (
    CONVERGED,
    STRESS_AND_VOID_RATIO,
    MaterialModel,
    State,
    UpdateResult,
    Variable,
    bound,
    check_bounds,
    check_finite,
    deviator,
    register,
)
from .linear_elastic import (
    advance_void_ratio,
    bulk_and_shear,
    check_kinematics,
    elastic_trial,
    lame,
    p_wave_speed,
)


@dataclasses.dataclass(frozen=True)
class VonMisesParameters:
    """J2 parameters (SI)."""

    E: float = bound(0.0, None, unit="Pa", doc="Young's modulus", default=1.0e6)
    nu: float = bound(-1.0, 0.5, doc="Poisson's ratio", default=0.3)
    c: float = bound(0.0, None, unit="Pa", default=1.0e3,
                     doc="yield stress in pure shear: sqrt(3 J2) = sqrt(3) c at yield")
    particle_density: float = bound(0.0, None, unit="kg/m3", doc="particle (solid) density",
                                    default=2000.0)

    def __post_init__(self):
        check_bounds(self, "von_mises")


@register("von_mises")
class VonMises(MaterialModel):
    """Elastic-perfectly plastic J2 with radial return; see the module docstring."""

    Parameters = VonMisesParameters

    def state_variables(self):
        return {**STRESS_AND_VOID_RATIO, "plastic_strain": Variable(())}

    def _extra_state(self, n):
        return {"plastic_strain": np.zeros(n)}

    def update(self, state: State, D, W, dt: float) -> UpdateResult:
        D, W = check_kinematics(state, D, W)
        p = self.params
        lam, G = lame(p.E, p.nu)
        trial = elastic_trial(state.stress, D, W, dt, lam, G)
        s = deviator(trial)
        norm = np.sqrt(np.einsum("nij,nij->n", s, s))
        limit = math.sqrt(2.0) * p.c
        over = norm > limit
        if over.any():
            scale = limit / norm[over]
            trial[over] -= (1.0 - scale)[:, None, None] * s[over]
            state.plastic_strain[over] += math.sqrt(2.0 / 3.0) * (norm[over] - limit) / (2.0 * G)
        state.stress = trial
        advance_void_ratio(state.void_ratio, D, dt)
        check_finite(self.name, state)
        return CONVERGED

    def yield_function(self, stress) -> np.ndarray:
        """``sqrt(3 J2) - sqrt(3) c`` in Pa (<= 0 admissible)."""
        s = deviator(np.asarray(stress, dtype=float))
        return np.sqrt(1.5 * np.einsum("nij,nij->n", s, s)) - math.sqrt(3.0) * self.params.c

    def wave_speed(self, state: State) -> np.ndarray:
        K, G = bulk_and_shear(self.params.E, self.params.nu)
        return p_wave_speed(K, G, self.bulk_density(state))
