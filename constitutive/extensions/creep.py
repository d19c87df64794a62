"""Creep: viscous time effects (secondary compression under sustained load, relaxation).

Under a constant effective stress a granular skeleton keeps compacting, with a strain growing
like the logarithm of time (Buisman 1936; Mesri & Godlewski 1977), slope ``C_alpha`` (the
secondary compression index, ``de / dlog10 t``)::

    eps(t) = C_alpha / (1 + e) * log10(1 + t / t_ref)

Formulation: a viscous (creep) strain rate ``D_c`` in series with the skeleton, which sees
``D_s = D - D_c`` through the base model's own update (Jaumann correction included there)::

    D_c = eps_c_rate * m,                    |m| = 1
    eps_c_rate = w(p) A / (ln 10 t_ref) 10^(-zeta / A),        A = C_alpha / (1 + e)
    zeta_rate = eps_c_rate - m : D_s,        zeta >= 0

``zeta`` (state variable ``aging_strain``) is the creep strain accumulated since the material
was last loaded onto its "young" reference line (Bjerrum's equivalent age is
``t_e = t_ref (10^(zeta/A) - 1)``). In a hold (``D_s = 0``) it integrates to the log-time law
above, with a creep rate decaying as ``1 / (t + t_ref)``; loading along ``m`` (skeleton
compression) rejuvenates the material (``zeta`` falls back towards 0, creep restarts after
each load increment, as in incremental oedometer tests), unloading ages it (creep nearly
stops in an unloaded, overconsolidated sample). In a strain hold the creep strain unloads the
skeleton: the stress relaxes.

Direction ``m``: the direction of *proportional straining* of the skeleton at the current
stress, i.e. the unit strain rate whose stress rate is parallel to the stress,
``L : m + N |m| = lambda sigma`` with ``lambda > 0`` (``L``, ``N`` the base's rate equation,
:func:`~constitutive.extensions.common.rate_tangent`). With ``a = L^-1 : sigma`` and
``b = L^-1 : N``, ``m = lambda a - b`` and ``|m| = 1`` fix ``lambda`` (a quadratic with one
positive root while ``|b| < 1``, i.e. inside Niemunis' bounding surface). So creep at a
sustained stress does not change the stress ratio: in an oedometer at its K0 state ``m`` is the
oedometric direction and K0 stays constant during secondary compression (Mesri & Castro 1987).
On the bounding surface (``|b| = 1``: critical/peak states) the quadratic's root is
``lambda = 0`` and ``m = -b`` is Niemunis' (2003) visco-hypoplastic flow rule, pure shear
creep at the critical state; beyond it (``|b| > 1``) ``m = -b / |b|``. Where ``L`` is singular
the direction falls back to the stress direction (``m = sigma / |sigma|``).

Not every granulate creeps at a constant K0: where the lateral stress relaxes during an
oedometric hold (or grows), the creep strain has a component off proportional straining. The
parameter ``omega`` in [0, 1] turns ``m`` towards the stress direction,
``m = unit((1 - omega) m_prop + omega sigma/|sigma|)``: ``omega = 0`` is the direction above,
``omega = 1`` an isotropic viscoplastic potential (creep strain coaxial and proportional to
the stress, the lateral creep strain of an oedometer taken up by the skeleton, so the radial
stress relaxes at constant axial stress). Detached points
(``p`` at the base's floor) carry no sustained load and do not creep:
``w(p) = 1 - exp(-(p - p_floor) / (10 p_floor))`` (1 above about 50 ``p_floor``).

Integration over a step ``dt`` (``A``, ``w`` from the start of the step, ``m`` from its stress
turned with the spin to mid-step, so the creep strain co-rotates with the material): with the
skeleton's strain rate along ``m``, ``s = m : D_s``, taken constant over the step, the aging
strain obeys ``zeta_rate = g(zeta) - s`` with ``g = k 10^(-zeta/A)``, ``k = w A/(ln10 t_ref)``,
which is linear in ``u = 10^(zeta/A)``: ``u_rate = (ln10/A)(k - s u)``. Its exact solution
(with ``zeta`` held at 0 once it gets there, where the creep rate stays ``k``) gives the creep
strain of the step, ``Delta eps_c = zeta(dt) - zeta + s dt``. Since ``s = m : D - Delta
eps_c / dt`` itself depends on the creep strain, the step solves this scalar equation per
point (monotone, bracketed by ``[0, k dt]``, Illinois iterations). In a stress hold
(``s = 0``) it is the exact log-time law at any step size, ``zeta* = A log10(10^(zeta/A) +
w dt / t_ref)``; under steady loading along ``m`` (``zeta`` pinned at 0) it is exact too, so
the response no longer depends on the driver's step where steps are long against ``t_ref``
(an explicit split with the hold advance under-counted the creep during loading: 1 % of a
simple-shear void-ratio range at ``t_ref = 0.7 s`` and 1e-3 strain steps). Then
``D_s = D - Delta eps_c / dt m`` and ``zeta = max(0, zeta + Delta eps_c - m : D_s dt)``. The
void ratio follows the total deformation (``1 + e = (1 + e0) exp(tr D dt)``, the contract):
creep compaction densifies.

``C_alpha = 0`` switches creep off: ``D_s = D`` and the base update runs unchanged (bit for
bit).
"""

from __future__ import annotations

import dataclasses
import math

import numba
import numpy as np

from ..base import State, UpdateError, UpdateResult, Variable, check_bounds
from ..hypoplastic import Hypoplastic
from .common import (
    ExtendedModel,
    Form,
    Mechanism,
    check_shapes,
    from_mandel,
    param,
    rate_tangent,
    to_mandel,
)
from .kernels import hypo_tangent, proportional_direction

LN10 = math.log(10.0)
SQ2 = math.sqrt(2.0)
_RS2 = 1.0 / SQ2
#: Mandel index of tensor component (a, b)
_MANDEL = np.array([[0, 3, 5], [3, 1, 4], [5, 4, 2]])


@dataclasses.dataclass(frozen=True)
class CreepParameters:
    C_alpha: float = param(0.0, 1.0, lo_open=False, default=0.0, switch_off=0.0,
                           doc="secondary compression index de/dlog10(t)", log=True,
                           fit_lo=1e-5, fit_hi=0.1)
    t_ref: float = param(1e-6, 1e9, default=10.0, unit="s",
                         doc="reference time: the creep rate just after a quick load is "
                             "C_alpha/((1+e) ln10 t_ref)", log=True, fit_lo=0.1, fit_hi=1e6)
    omega: float = param(0.0, 1.0, lo_open=False, hi_open=False, default=0.0,
                         doc="share of the stress direction in the creep direction (0: "
                             "proportional straining, K0 constant in an oedometric hold; 1: "
                             "coaxial with the stress)")

    def __post_init__(self):
        check_bounds(self, "extension creep")


class Creep(ExtendedModel):
    """Log-time creep in series with the base skeleton (module docstring)."""

    mechanism = "creep"
    Parameters = CreepParameters
    applies_to = ("oedometer", "simple_shear", "isotropic", "triaxial")
    description = ("creep (viscous time effects: strain grows under constant load, stress "
                   "relaxes at constant strain)")

    def __init__(self, base, params=None, **values):
        super().__init__(base, params, **values)
        self.C_alpha = float(self.mechanism_params.C_alpha)
        self.t_ref = float(self.mechanism_params.t_ref)
        self.omega = float(self.mechanism_params.omega)
        self.p_floor = float(getattr(base.params, "p_floor", 1.0))

    @property
    def time_scale_s(self) -> float | None:
        """The shortest time over which the response changes: ``t_ref`` (the creep rate of a
        young sample decays over it); None when creep is off. Drivers that coarsen their
        steps keep them shorter than this."""
        return self.t_ref if self.C_alpha > 0.0 else None

    #: the creep rate decays as ``1 / (t_ref + t)`` after a change of load: the time over
    #: which the response changes grows with the time since (drivers that coarsen their steps
    #: may lengthen them by a share of it)
    time_scale_ages = True

    def own_state_variables(self):
        return {"aging_strain": Variable(())}

    def _own_initial_state(self, state: State):
        return {"aging_strain": np.zeros(state.n)}

    def creep_direction(self, state: State) -> np.ndarray:
        """Unit creep direction ``m`` (n, 6), Mandel: proportional straining turned by
        ``omega`` towards the stress direction (module docstring)."""
        n = state.n
        m = np.empty((n, 6))
        if isinstance(self.base, Hypoplastic):
            # compiled in one call: the hypoplastic rate at +-E_k of every point, the direction
            _hypo_creep_direction(state.stress, state.void_ratio, self.base._prm, self.omega, m)
            return m
        sig = to_mandel(state.stress)
        L, N = rate_tangent(self.base, state)
        proportional_direction(np.ascontiguousarray(L), np.ascontiguousarray(N), sig, m)
        if self.omega > 0.0:
            _turn_towards_stress(sig, m, self.omega)
        return m

    def update(self, state: State, D, W, dt: float) -> UpdateResult:
        D, W = check_shapes(state, D, W)
        if self.C_alpha == 0.0:
            return self._base_update(state, D, W, dt)
        dt = float(dt)
        n = state.n
        e0 = state.void_ratio.copy()
        m = self.creep_direction(state)
        if W.any():
            # the direction turns with the material: take it at mid-step (objectivity)
            M = from_mandel(m)
            m = to_mandel(M + 0.5 * dt * (W @ M - M @ W))
            m /= np.linalg.norm(m, axis=1)[:, None]
        Ds = np.empty_like(D)
        step = np.empty(n)
        _creep_split(state.stress, e0, state.aging_strain, D, m, self.C_alpha, self.t_ref,
                     self.p_floor, dt, Ds, step)
        result = self._base_update(state, Ds, W, dt)
        bad = _creep_finish(state.void_ratio, e0, D, Ds, m, dt, state.aging_strain, step)
        if bad >= 0:
            raise UpdateError(f"{self.name}: non-finite creep state at point {bad} in a step of "
                              f"{dt:.3g} s", bad)
        return result


@numba.njit(cache=True, error_model="numpy")
def _hypo_creep_direction(S, E, prm, omega, m):
    """:meth:`Creep.creep_direction` of a hypoplastic base, into ``m``."""
    n = S.shape[0]
    sig = np.empty((n, 6))
    for i in range(n):
        sig[i, 0] = S[i, 0, 0]
        sig[i, 1] = S[i, 1, 1]
        sig[i, 2] = S[i, 2, 2]
        sig[i, 3] = S[i, 0, 1] * SQ2
        sig[i, 4] = S[i, 1, 2] * SQ2
        sig[i, 5] = S[i, 0, 2] * SQ2
    L = np.empty((n, 6, 6))
    N = np.empty((n, 6))
    hypo_tangent(S, E, prm, L, N)
    proportional_direction(L, N, sig, m)
    if omega > 0.0:
        _turn_towards_stress(sig, m, omega)


@numba.njit(cache=True, error_model="numpy")
def _turn_towards_stress(sig, m, omega):
    """``m <- (1 - omega) m + omega sig/|sig|``, normalised, per point (in place); the stress
    direction where the blend vanishes, 0 at zero stress."""
    for i in range(m.shape[0]):
        ns = 0.0
        for c in range(6):
            ns += sig[i, c] * sig[i, c]
        ns = math.sqrt(ns)
        nm = 0.0
        for c in range(6):
            u = sig[i, c] / ns if ns > 0.0 else 0.0
            m[i, c] = (1.0 - omega) * m[i, c] + omega * u
            nm += m[i, c] * m[i, c]
        nm = math.sqrt(nm)
        for c in range(6):
            if nm > 0.0:
                m[i, c] = m[i, c] / nm
            else:
                m[i, c] = sig[i, c] / ns if ns > 0.0 else 0.0


@numba.njit(cache=True, inline="always")
def _along(m, D, i):
    """``m : D`` at point ``i`` (``m`` Mandel, ``D`` a symmetric 3x3 tensor)."""
    return (m[i, 0] * D[i, 0, 0] + m[i, 1] * D[i, 1, 1] + m[i, 2] * D[i, 2, 2]
            + SQ2 * (m[i, 3] * D[i, 0, 1] + m[i, 4] * D[i, 1, 2] + m[i, 5] * D[i, 0, 2]))


@numba.njit(cache=True, error_model="numpy")
def _aging_advance(z0, k, a, s, dt):
    """Creep strain over ``dt`` of ``zeta_rate = k exp(-a zeta) - s`` (``s`` constant),
    ``zeta >= 0`` (module docstring)."""
    x0 = a * z0
    g0 = k * math.exp(-x0)
    y = -a * s * dt
    if y > 50.0:  # fast unloading along m: u grows exponentially
        x = x0 + y + math.log(1.0 - g0 / s)
    else:
        q = math.expm1(y) / y if abs(y) > 1e-12 else 1.0 + 0.5 * y
        x = x0 + math.log1p((g0 - s) * a * dt * q)
    if x >= 0.0:
        return x / a - z0 + s * dt
    # zeta reaches 0 at t1 (only when s > k) and stays there, creeping at k
    t1 = (x0 + math.log1p(-g0 / s) - math.log1p(-k / s)) / (a * s)
    t1 = min(max(t1, 0.0), dt)
    return -z0 + s * t1 + k * (dt - t1)


@numba.njit(cache=True, error_model="numpy")
def _creep_split(S, E, Z, Dm, m, C_alpha, t_ref, p_floor, dt, Ds, step):
    """Skeleton rate ``Ds = D - D_c`` and creep strain ``step`` of the step (module doc)."""
    for i in range(S.shape[0]):
        p = -(S[i, 0, 0] + S[i, 1, 1] + S[i, 2, 2]) / 3.0
        w = -math.expm1(-max(p - p_floor, 0.0) / (10.0 * p_floor))
        A = C_alpha / (1.0 + E[i])
        dc = 0.0
        if w > 0.0 and dt > 0.0:
            k = w * A / (LN10 * t_ref)
            a = LN10 / A
            c = _along(m, Dm, i)
            # root of f(dc) = dc - G(c - dc/dt) on [0, k dt]; f is increasing
            lo, hi = 0.0, k * dt
            flo = lo - _aging_advance(Z[i], k, a, c - lo / dt, dt)
            fhi = hi - _aging_advance(Z[i], k, a, c - hi / dt, dt)
            tol = 1e-13 * hi
            if flo >= 0.0:
                dc = lo
            elif fhi <= 0.0:
                dc = hi
            else:
                side = 0
                dc = lo
                for _it in range(100):
                    dc = (lo * fhi - hi * flo) / (fhi - flo)
                    f = dc - _aging_advance(Z[i], k, a, c - dc / dt, dt)
                    if abs(f) <= tol or hi - lo <= tol:
                        break
                    if f < 0.0:
                        lo, flo = dc, f
                        if side == -1:
                            fhi *= 0.5
                        side = -1
                    else:
                        hi, fhi = dc, f
                        if side == 1:
                            flo *= 0.5
                        side = 1
        step[i] = dc
        r = dc / dt if dt > 0.0 else 0.0
        for a_ in range(3):
            for b in range(3):
                kk = _MANDEL[a_, b]
                cc = m[i, kk] if a_ == b else m[i, kk] * _RS2
                Ds[i, a_, b] = Dm[i, a_, b] - r * cc


@numba.njit(cache=True, error_model="numpy")
def _creep_finish(E, E0, Dm, Ds, m, dt, Z, step):
    """Void ratio of the total deformation and the aging strain after the base update;
    returns the first point left non-finite, or -1."""
    bad = -1
    for i in range(E.shape[0]):
        E[i] = (1.0 + E0[i]) * math.exp((Dm[i, 0, 0] + Dm[i, 1, 1] + Dm[i, 2, 2]) * dt) - 1.0
        Z[i] = max(Z[i] + step[i] - _along(m, Ds, i) * dt, 0.0)
        if bad < 0 and not (math.isfinite(Z[i]) and E[i] > 0.0):
            bad = i
    return bad


#: what the diagnosis and its benchmark know of this mechanism (:mod:`constitutive.extensions`)
MECHANISM = Mechanism(
    model=Creep,
    order=10,
    # the creep direction decides whether an oedometric hold relaxes the radial stress,
    # which a recording of it shows directly; as a free third parameter it makes the fits
    # too slow for the diagnosis's time budget
    forms=(Form(label="along proportional straining", fixed={"omega": 0.0}),
           Form(label="along the stress", fixed={"omega": 1.0})),
    hints=("creep in holds",),
    strengths={"C_alpha": ("log", 0.008, 0.04), "t_ref": ("log", 5.0, 100.0)})
