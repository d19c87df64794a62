"""Isotropic linear (hypo)elasticity, and the elastic pieces every baseline model shares.

Rate form, tension positive::

    sigma_jaumann = lambda tr(D) I + 2 G D,      lambda = E nu / ((1 + nu)(1 - 2 nu)),
                                                 G = E / (2 (1 + nu))
    de/dt = (1 + e) tr D

Objective update. The Jaumann rate ``sigma_dot = sigma_jaumann + W sigma - sigma W`` is
integrated over a step by rotating the old stress with the Hughes-Winget (Cayley) rotation
``R = (I - W dt/2)^-1 (I + W dt/2)`` and then adding the co-rotational increment::

    sigma_new = R sigma_old R^T + dt (lambda tr D I + 2 G D)

To first order in ``dt`` this is ``sigma + dt (C:D + W sigma - sigma W)``; unlike that forward
Euler form, ``R`` is exactly orthogonal, so a rigid spin leaves every stress invariant
unchanged (rotation angle ``2 atan(|w| dt / 2)`` per step instead of ``|w| dt``). The same
rotation and the same elastic trial are used by ``von_mises``, ``mohr_coulomb`` and ``dp_mu_i``.

The void ratio is advanced with the exact solution for a constant ``D`` over the step,
``1 + e_new = (1 + e) exp(dt tr D)``, so ``1 + e`` follows the volume ratio ``J`` of the
motion and can never turn negative.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .base import (
    CONVERGED,
    I3,
    MaterialModel,
    State,
    UpdateResult,
    bound,
    check_bounds,
    check_finite,
    register,
    trace,
)


# -- shared elastic helpers (vectorised over the leading point index) -----------------------
def lame(E, nu):
    """Lame constants ``(lambda, G)`` in Pa from Young's modulus ``E`` (Pa) and Poisson's ratio."""
    G = E / (2.0 * (1.0 + nu))
    lam = E * nu / ((1.0 + nu) * (1.0 - 2.0 * nu))
    return lam, G


def bulk_and_shear(E, nu):
    """Bulk and shear moduli ``(K, G)`` in Pa."""
    return E / (3.0 * (1.0 - 2.0 * nu)), E / (2.0 * (1.0 + nu))


def p_wave_speed(K, G, rho):
    """``sqrt((K + 4G/3) / rho)`` in m/s (the stable-time-step wave speed)."""
    return np.sqrt((K + 4.0 * G / 3.0) / rho)


def check_kinematics(state: State, D, W):
    """``D`` (symmetrised) and ``W`` (skew part) as float arrays shaped like the stress."""
    D = np.asarray(D, dtype=float)
    W = np.asarray(W, dtype=float)
    shape = state.stress.shape
    if D.shape != shape or W.shape != shape:
        raise ValueError(f"D {D.shape} and W {W.shape} must match stress {shape}")
    return 0.5 * (D + np.swapaxes(D, 1, 2)), 0.5 * (W - np.swapaxes(W, 1, 2))


def spin_rotation(W, dt: float) -> np.ndarray:
    """Hughes-Winget rotation ``(I - A)^-1 (I + A)``, ``A = W dt / 2``, for skew ``W`` (n,3,3).

    Closed form for a skew ``A`` with axial vector ``a``: ``I + 2 (A + A^2) / (1 + |a|^2)``.
    """
    A = 0.5 * dt * W
    a2 = 0.5 * np.einsum("nij,nij->n", A, A)
    return I3 + (2.0 / (1.0 + a2))[:, None, None] * (A + A @ A)


def rotate_stress(stress, W, dt: float) -> np.ndarray:
    """The old stress carried along with the spin: ``R sigma R^T`` (a new array)."""
    if not np.any(W):
        return np.array(stress, dtype=float, copy=True)
    R = spin_rotation(W, dt)
    return R @ stress @ np.swapaxes(R, 1, 2)


def hooke(strain, lam, G) -> np.ndarray:
    """``lambda tr(eps) I + 2 G eps``; ``lam`` and ``G`` scalars or ``(n,)`` arrays."""
    lam = np.asarray(lam, dtype=float)
    G = np.asarray(G, dtype=float)
    if lam.ndim:
        lam = lam[:, None, None]
    if G.ndim:
        G = G[:, None, None]
    return lam * trace(strain)[:, None, None] * I3 + 2.0 * G * strain


def elastic_trial(stress, D, W, dt: float, lam, G) -> np.ndarray:
    """Trial stress: the rotated old stress plus the elastic response to ``D dt``."""
    return rotate_stress(stress, W, dt) + hooke(D * dt, lam, G)


def advance_void_ratio(void_ratio: np.ndarray, D, dt: float) -> None:
    """``1 + e <- (1 + e) exp(dt tr D)`` in place (exact for constant D over the step)."""
    void_ratio[...] = (1.0 + void_ratio) * np.exp(dt * trace(D)) - 1.0


# -- the model -----------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class LinearElasticParameters:
    """Isotropic Hooke parameters (SI)."""

    E: float = bound(0.0, None, unit="Pa", doc="Young's modulus", default=1.0e6)
    nu: float = bound(-1.0, 0.5, doc="Poisson's ratio", default=0.3)
    particle_density: float = bound(0.0, None, unit="kg/m3", doc="particle (solid) density",
                                    default=2000.0)

    def __post_init__(self):
        check_bounds(self, "linear_elastic")

    @property
    def lame(self) -> tuple[float, float]:
        return lame(self.E, self.nu)

    @property
    def bulk_and_shear(self) -> tuple[float, float]:
        return bulk_and_shear(self.E, self.nu)


@register("linear_elastic")
class LinearElastic(MaterialModel):
    """Isotropic hypoelasticity with the Jaumann rate; see the module docstring."""

    Parameters = LinearElasticParameters

    def update(self, state: State, D, W, dt: float) -> UpdateResult:
        D, W = check_kinematics(state, D, W)
        lam, G = self.params.lame
        state.stress = elastic_trial(state.stress, D, W, dt, lam, G)
        advance_void_ratio(state.void_ratio, D, dt)
        check_finite(self.name, state)
        return CONVERGED

    def wave_speed(self, state: State) -> np.ndarray:
        K, G = self.params.bulk_and_shear
        return p_wave_speed(K, G, self.bulk_density(state))
