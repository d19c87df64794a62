"""Stable time step of the explicit central-difference scheme, and the checks that stop a run.

Time step (Courant-Friedrichs-Lewy with bulk viscosity, as in LS-DYNA's element rule)::

    dt = safety * min_e  l_e / (Q_e + sqrt(Q_e^2 + c_e^2)),
    Q_e = b1 c_e + b2^2 l_e |theta_e| + eta_e / (rho_e l_e)

with ``l_e`` the smallest altitude of the triangle (twice its area over its longest edge, the
width a dilatational wave must cross), ``c_e`` the plugin's wave speed, ``theta_e < 0`` the
volumetric strain rate (that term only in compression) and ``eta_e`` the tangent viscosity of
a rate-dependent material (:func:`effective_viscosity`; zero for rate-independent ones).
With ``safety = 1`` and no viscosity this lies below the largest stable step of lumped linear
triangles, by a factor 1.2-1.3 for the plain element and 1.7-1.9 with a mean dilatation
(measured on unstructured meshes); the default 0.7 leaves room for the mesh to distort and
the material to stiffen within a step (``tests/solver/test_elastic_wave.py`` measures the true
limit with an eigen solver on the solver's own force operator).

A run stops -- raising :class:`SolverError` with the step, the time, the cell or node, its
coordinates and the likely cause -- on a non-finite value, an inverted cell or a time step that
collapsed to a small fraction of the first one (a cell being crushed or a wave speed running
away); the solver writes its last good state before raising.
"""

from __future__ import annotations

import numpy as np


class SolverError(RuntimeError):
    """The explicit run cannot go on; the message names step, time, location and cause."""

    def __init__(self, message: str, *, step: int, time: float, where=None, cause: str = "",
                 snapshot: str | None = None):
        self.step = step
        self.time = time
        self.where = where
        self.cause = cause
        self.snapshot = snapshot
        text = f"step {step}, t = {time:.6g} s: {message}"
        if cause:
            text += f"; likely cause: {cause}"
        if snapshot:
            text += f"; last good state written to {snapshot}"
        super().__init__(text)


def effective_viscosity(model, state) -> np.ndarray | None:
    """Tangent shear viscosity ``d tau / d gamma_dot`` (Pa s) of a rate-dependent model, or None.

    An explicit step must also resolve viscous diffusion: a material whose stress follows the
    rate (a flowing mu(I) point: ``tau = mu(I) p`` at the return) is stable only for ``dt <~
    rho l^2 / (2 eta)``, which for slow dense flow can be far below the elastic limit (a pine
    layer 5 cm deep on a 45 deg incline, 2.5 mm cells: eta ~ 40 Pa s, dt ~ 2e-5 s against
    2e-4 s). The elastic predictor of the return does not cap this: a falling shear rate lowers
    the stress at once.

    A plugin may provide ``viscosity(state) -> (n,)``; for ``dp_mu_i`` (thesis Table 5.1), which
    does not, it is derived here from Eq. T3/T7 at the stored mean pressure and inertial
    number, ``eta = (mu_2 - mu_s) I_0 d sqrt(rho_p p) / (I_0 + I)^2`` (the derivative of
    ``mu(I) p`` with respect to the shear rate), at the points on the yield surface (zero at
    the others, which respond elastically).

    ``dp_mu_i`` with ``rate_measure = "plastic"`` has none: its mu(I) takes the plastic shear
    rate of the return itself, so the stress over a step follows the strain increment through
    the elastic trial, with a tangent no stiffer than ``G``, and the elastic limit is the whole
    limit (``tests/solver/test_incline.py`` runs the Bagnold layer that way).
    """
    own = getattr(model, "viscosity", None)
    if callable(own):
        return np.asarray(own(state), dtype=float)
    if getattr(model, "name", "") == "dp_mu_i":
        prm = model.params
        if getattr(prm, "rate_measure", "total") == "plastic":
            return None
        sig = state.stress
        p = np.maximum(-np.trace(sig, axis1=1, axis2=2) / 3.0, 0.0)
        inertial = np.asarray(state.inertial_number, dtype=float)
        eta = ((prm.mu_2 - prm.mu_s) * prm.I_0 * prm.d * np.sqrt(prm.particle_density * p)
               / (prm.I_0 + inertial) ** 2)
        # only points on the yield surface respond viscously; elastic ones follow E(p)
        dev = sig + p[:, None, None] * np.eye(3)
        tau = prm.kappa * np.sqrt(np.einsum("nij,nij->n", dev, dev))
        flowing = tau >= (1.0 - 1e-6) * np.asarray(state.mu) * p
        return np.where(flowing, eta, 0.0)
    return None


def stable_time_step(altitude: np.ndarray, wave_speed: np.ndarray, theta: np.ndarray,
                     linear: float, quadratic: float,
                     diffusivity: np.ndarray | None = None) -> tuple[float, int]:
    """Element-wise critical step and the controlling cell (local index; -1 if no cells).

    Args:
        altitude: ``(cells,)`` smallest altitude, m.
        wave_speed: ``(cells,)`` dilatational wave speed, m/s.
        theta: ``(cells,)`` volumetric strain rate ``tr D``, 1/s (the bulk viscosity acts in
            compression, ``theta < 0``).
        linear, quadratic: bulk viscosity coefficients ``b1``, ``b2``.
        diffusivity: optional ``(cells,)`` kinematic viscosity ``eta / rho`` of a rate-dependent
            material, m^2/s; adds ``nu / l`` to ``Q``, so that without a wave speed the step is
            ``l^2 / (2 nu)``: the 1-D explicit diffusion limit for a cell as thick as its
            smallest altitude (a periodic mu(I) layer of right triangles goes unstable at about
            twice that, ``tests/solver/test_incline.py``).
    """
    if altitude.size == 0:
        return np.inf, -1
    q = linear * wave_speed + quadratic**2 * altitude * np.maximum(-theta, 0.0)
    if diffusivity is not None:
        with np.errstate(divide="ignore", invalid="ignore"):
            q = q + np.where(altitude > 0, diffusivity / altitude, 0.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        dt = altitude / (q + np.sqrt(q * q + wave_speed * wave_speed))
    dt = np.where(np.isfinite(dt), dt, np.inf)
    e = int(np.argmin(dt))
    return float(dt[e]), e


def first_nonfinite(*arrays: np.ndarray) -> int:
    """Row index of the first non-finite entry over arrays of equal row count, or -1."""
    for a in arrays:
        bad = ~np.isfinite(a.reshape(len(a), -1)).all(axis=1)
        if bad.any():
            return int(np.flatnonzero(bad)[0])
    return -1
