"""Drucker-Prager-mu(I) model (thesis sec. 5.2.3, Table 5.1, Eq. 5.1-5.2, Algorithm 1).

Tension positive; ``p = -tr(sigma)/3`` (compression positive), ``s`` the stress deviator.

Formulation (Table 5.1, with the shear measure discussed below)::

    tau = |s| / sqrt(2)                                  shear stress measure   (T1, see below)
    gamma_dot = sqrt(2) |dev D|                          shear rate             (T2)
    I = gamma_dot d sqrt(rho_p / p)                      inertial number        (T3)
    mu(I) = mu_s + (mu_2 - mu_s) / (I_0 / I + 1)         friction coefficient   (T7)
    F = tau - mu(I) p  <= 0                              yield function         (T6)
    G = tau - tan(psi) p                                 plastic potential      (T4)
    d eps_p = d lambda dG/dsigma                         flow rule              (T8)
    sigma = lambda(p) tr(eps_e) I + 2 G(p) eps_e         elasticity, E = E(p)   (T5)
    de/dt = (1 + e) tr D

Shear measure (which stress measure ``mu`` multiplies). Table 5.1 writes
``q = sqrt(3/2) |s|`` and ``F = q - mu p``. In simple shear ``q = sqrt(3) tau``, so with that
reading a material with ``mu_s = tan 39.2 deg`` would flow in simple shear, and down an
incline, at ``tau / p = mu_s / sqrt(3) = 0.47`` (25 deg). That contradicts where ``mu_s`` comes
from -- the ring-shear critical states ``tau_c = sigma_v tan(phi_c)`` of sec. 2.3.2, a ratio of
shear to normal stress -- and the inclined-plane results of sec. 5.3.4 (flow stops at 29.5-37
deg, plane flow only near the friction angle). The usual mu(I) convention (GDR MiDi 2004,
Jop, Forterre & Pouliquen 2006), which the Bagnold solution on an incline checks, is
``tau / p = mu(I)`` in steady simple shear. We therefore use by default
(``shear_measure = "tau"``)::

    tau = |s| / sqrt(2) = q / sqrt(3),     gamma_dot = sqrt(2) |dev D|

With ``D = gamma_dot/2 (e_x e_y + e_y e_x)``, ``gamma_dot`` is the engineering shear rate, and in
steady simple shear (stress coaxial with ``D``) ``|s| / sqrt(2)`` is the shear stress ``tau_xy``,
so ``tau_xy / p = mu(I)`` exactly. ``shear_measure = "q"`` is the literal Table 5.1 reading,
``F = sqrt(3/2)|s| - mu p`` with ``gamma_dot = sqrt(2) eps_s_dot = (2/sqrt(3)) |dev D|``
(``eps_s`` of T2); it gives ``q / p = mu`` and ``tau / p = mu / sqrt(3)`` in simple shear.

Elasticity E(p). Fig. 5.3(d) is not tabulated; E(p) is derived here from the oedometer
behaviour of the hypoplastic ``pine-as-ground`` set (Table 2.3), which was calibrated on the
oedometer tests of the same pine::

    E(p) = max(E_min, E_ref (p / p_ref)^m),   E_ref = 18.2 kPa at p_ref = 1 kPa, m = 0.74,
    E_min = 600 Pa,   nu = 0.4 (Table 5.2)

Derivation: a single hypoplastic point is compressed oedometrically (axial strain only) from
an isotropic 10 Pa at the loosest packing ``e_0 = e_c0 = 1.06`` (sec. 2.3.2: loose specimens);
its loading tangent ``M = d sigma_v / d eps_v`` is converted to ``E = M (1+nu)(1-2nu)/(1-nu)``,
the Young's modulus an elastic DP point with ``nu = 0.4`` needs to follow the same
``sigma_v``-``eps_v`` curve, and taken at that point's own mean pressure
``p = sigma_v (1 + 2 nu/(1-nu)) / 3`` (an oedometric DP point stays elastic, K0 = nu/(1-nu)).
A least-squares fit of ``log E`` against ``log p`` over ``sigma_v`` = 0.2-50 kPa gives the
values above within 6 % (11 % over 0.05-100 kPa); ``m = 0.74`` is close to the hypoplastic
barotropy exponent ``1 - n = 0.70``. ``E_min = E(10 Pa)``, the smallest stress the thesis
starts hypoplastic runs from (sec. 2.2.2), keeps a stiffness at the free surface.
``tests/constitutive/test_dp_mu_i.py`` repeats the derivation. Note the loading stiffness
includes the irreversible compaction of the granulate; the DP model treats it as elastic.

Stress update (Algorithm 1). ``E, G, lambda`` from the stored stress (line 2); the elastic
trial is the Hughes-Winget rotated old stress plus ``C(p_n) : D dt`` (line 3, see
:mod:`constitutive.linear_elastic`); ``gamma_dot`` is the total deviatoric rate of the step.
If ``F_tr > 0`` the residual of Eq. 5.1, written in stress invariants,
``r = (p - p_tr - K tan(psi) dlam,  tau - tau_tr + 2 G k^2 dlam,  F(p, tau))`` with
``k = d tau / d|s|``, is driven to zero by the Newton iteration of Eq. 5.2 on ``x = (p, tau,
dlam)``. The first two rows are linear, so after the first iteration they hold exactly and the
Newton step reduces to ``dlam <- dlam - F / F'`` on ``F(dlam) = tau(dlam) - mu(I(p(dlam)))
p(dlam)``, which decreases strictly in ``dlam`` on ``[0, tau_tr / (2 G k^2)]``; the iteration is
kept in that bracket (bisection if a step leaves it), runs only on the points not yet
converged, stops at ``|F| <= tol (tau_tr + mu_s |p_tr|)`` and raises
:class:`ReturnMappingError` after ``max_iterations``. With ``psi = 0`` the pressure does not
change in the return, ``mu`` is fixed and one iteration is exact; with ``psi > 0`` the
iteration converges quadratically. The deviator is scaled radially, ``s = s_tr tau / tau_tr``.

Zero pressure and tension (apex). ``mu(I)`` is evaluated as ``mu_s + (mu_2 - mu_s) u / (u + v)``
with ``u = gamma_dot d sqrt(rho_p)``, ``v = I_0 sqrt(p)`` -- the same as T7, with no division by
``p`` or ``I``; ``I -> inf`` (``mu -> mu_2``) as ``p -> 0`` under shear and ``mu = mu_s`` at
``gamma_dot = 0``. A trial state whose return would reach ``tau = 0`` at ``p <= 0``
(``p_tr + K tan(psi) tau_tr / (2 G k^2) <= 0``; for ``psi = 0`` simply ``p_tr <= 0``) goes to the
apex: the stress is set to zero (grains out of contact carry no load). The stored inertial
number is 0 where ``p = 0`` (undefined there).

No principal stress in tension (cut-off). A cohesionless granulate carries no tension in any
direction, but the cone ``tau <= mu p`` holds states with a tensile principal stress as soon as
``mu`` exceeds ``sqrt(3)/2 = 0.866`` (a deviator of triaxial-extension shape, ``s`` along
``diag(-1, -1, 2)``, reaches ``sigma_max = 0`` at ``tau / p = sqrt(3)/2``; one of
triaxial-compression shape, along ``diag(1, 1, -2)``, at ``sqrt(3)``; plane simple shear at 1).
Table 5.2's ``mu_2 = tan 56 deg = 1.48`` is above that in the ``"tau"`` measure (in the literal
``"q"`` reading, ``q/p = mu`` stays below the triaxial-extension bound 1.5, so Table 5.1's cone
never reaches tension). A flowing surface layer, where ``p`` is small and ``mu -> mu_2``, then
carries tension, and every release of that tension through the apex dilates it: on the chapter
5 ramp half the material spread past a third of its charging density. So after the return the
deviator is scaled at fixed ``p``, ``s <- s p / lambda_max(s)`` where its largest eigenvalue
exceeds ``p`` (``sigma_max = 0``): the radial return onto the intersection of the cone and the
cut-off (both are star-shaped about the hydrostatic axis in the deviatoric plane),
volume-preserving like the ``psi = 0`` flow rule, the released deviator booked as plastic shear
strain ``sqrt(2) |ds| / (2 G)``.

Out of contact (``e_max``). Grains spread looser than they pack in steady flow have no
load-bearing skeleton: the separated phase of Dunatunga & Kamrin (2015, J. Fluid Mech. 779),
stress-free below the critical density, connected again once compacted back to it. After the
void ratio is advanced, a point with ``e > e_max`` has zero stress, ``mu = mu(p = 0)`` and
``I = 0``; compacted back below ``e_max`` it builds stress again from zero. Without it, a
point that dilated through the apex would be compacted elastically from whatever density it
had reached and carry load at a density the grains cannot bear load at, and a flowing layer
loosens step by step (every apex release dilates it, elastic reloading does not undo it: DP
has no contractancy). The pine set takes ``e_max = e_c0 = 1.06`` (209 kg/m3), the critical
void ratio at vanishing pressure of the hypoplastic set of the same pine (Table 2.3), the
density of steady shear flow where the pressure goes to zero.

Densest packing (``e_d0, h_s, n_d``; :attr:`DPMuI.densest_limit`). DP-mu(I)'s stress depends
on the pressure alone, not on the density, so nothing in it resists compaction: a point that
loses its pressure (at the apex, out of contact) is compacted again from zero stress, where
E(p) is softest. At the no-slip base of the chapter 5 ramp, where a thin layer is sheared at
near-zero pressure, points went down to a void ratio of 0.1 at 50 Pa and then past the grains'
density (solid fraction 1.02), which stopped the 34 deg runs at a remesh. With the limit on, a
point denser than the densest packing at its pressure, ``e < e_d(p) = e_d0 exp(-(3p/h_s)^n_d)``,
takes the pressure of the densest line at its void ratio, ``p_d = h_s/3 (ln(e_d0/e))^(1/n_d)``
(added to its stress isotropically, which keeps it inside the cone and the cut-off), as
:attr:`constitutive.hypoplastic.Hypoplastic.densest_limit` does for the same failure. The pine
set takes the densest line of the hypoplastic pine-as-ground set (Table 2.3: e_d0 = 0.50,
h_s = 187.6 kPa, n = 0.30), the set its E(p) was derived from. The limit is off by default (a
lab specimen may be packed denser than the fitted e_d0); flows of a charge looser than ``e_d0``
turn it on (:class:`biomassfe.scenarios.experiment.Experiment`). A void ratio that still
reaches 0 raises :class:`~constitutive.base.UpdateError` naming the point.

Shear rate of mu(I) (``rate_measure``). Table 5.1 defines ``gamma_dot`` as the total deviatoric
rate (``"total"``, the default). An explicit step must then also resolve the viscous diffusion
of the rate-dependent stress (:func:`biomassfe.solver.stability.effective_viscosity`), whose
tangent viscosity is largest at ``I -> 0``: on the 34 deg ramp a small cell near zero pressure
held the step at 1.7e-6 s for thousands of steps, 90 times below its elastic limit.
``"plastic"`` takes the shear rate of the return itself, ``gamma_dot_p = plastic_rate_factor
dlam / dt`` (as Dunatunga & Kamrin 2015 do), in the same bracketed Newton iteration (``F(dlam) =
tau_tr - 2 G kappa^2 dlam - mu(I(p, gamma_dot_p(dlam))) p`` still decreases strictly in
``dlam``; the trial is plastic where ``tau_tr > mu_s p_tr``). In steady flow the elastic rate
vanishes and both give the same stress (tested in simple shear and on the Bagnold layer); in a
transient the plastic rate lags the total one, and the stress over a step follows the strain
increment through the elastic trial, so the elastic step limit is the whole limit.

State variables: ``mu`` (mobilised friction coefficient ``mu(I)`` of the last step),
``inertial_number``, ``plastic_shear_strain`` (accumulated ``sqrt(2) |dev d eps_p|``, the
engineering plastic shear strain in simple shear) and ``newton_iterations`` of the last step.

Implementation. ``DPMuI.update`` runs a compiled (numba) per-point kernel,
``constitutive/_dp_mu_i_kernel.py``, as the hypoplastic plugin does. :func:`update_numpy` states
the same algorithm as numpy array operations; it is the readable reference, not a path the
plugin takes: ``tests/constitutive/test_dp_mu_i_kernel.py`` checks that both give the same
state (1e-10 relative) and the same errors, and ``benchmarks/bench_constitutive.py`` times
both. A step that fails -- a return that does not converge (:class:`ReturnMappingError`) or a
non-finite result (:class:`~constitutive.base.UpdateError`, naming the field and the first
point) -- raises and leaves the plugin's state as it was before the step; an update never
returns a NaN.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from . import _dp_mu_i_kernel as _kernel
from .base import (
    CONVERGED,
    I3,
    RESET,
    STRESS_AND_VOID_RATIO,
    MaterialModel,
    ParameterError,
    PointError,
    State,
    UpdateError,
    UpdateResult,
    Variable,
    bound,
    check_bounds,
    check_finite,
    deviator,
    register,
    trace,
)
from .linear_elastic import advance_void_ratio, check_kinematics, elastic_trial, p_wave_speed

_MEASURES = ("tau", "q")
_RATES = ("total", "plastic")


class ReturnMappingError(PointError, RuntimeError):
    """The local Newton iteration did not converge within ``max_iterations`` (``point``: the
    first point that did not)."""


@dataclasses.dataclass(frozen=True, kw_only=True)
class DPMuIParameters:
    """DP-mu(I) parameters (SI, angles in degrees). Defaults: pine, Table 5.2 (see module)."""

    E_ref: float = bound(0.0, None, unit="Pa", doc="Young's modulus at p_ref", default=18.2e3)
    p_ref: float = bound(0.0, None, unit="Pa", doc="reference mean pressure of E(p)",
                         default=1.0e3)
    E_exponent: float = bound(0.0, 1.0, lo_open=False, hi_open=False,
                              doc="exponent m of E = E_ref (p/p_ref)^m", default=0.74)
    E_min: float = bound(0.0, None, unit="Pa", doc="floor of E(p)", default=600.0)
    nu: float = bound(-1.0, 0.5, doc="Poisson's ratio", default=0.4)
    d: float = bound(0.0, None, unit="m", doc="mean particle size", default=0.82e-3)
    particle_density: float = bound(0.0, None, unit="kg/m3", doc="particle density",
                                    default=430.0)
    I_0: float = bound(0.0, None, doc="inertial coefficient", default=0.0009)
    mu_s: float = bound(0.0, None, doc="quasi-static friction coefficient", default=0.8156)
    mu_2: float = bound(0.0, None, doc="upper friction coefficient (> mu_s)", default=1.4826)
    psi: float = bound(0.0, 90.0, lo_open=False, unit="deg", doc="dilation angle", default=0.0)
    e_max: float = bound(0.0, None, doc="void ratio above which the grains are out of contact "
                         "(no stress)", default=1.06)
    e_d0: float = bound(0.0, None, lo_open=False, doc="void ratio of the densest packing at "
                        "zero pressure (0: no densest state)", default=0.50)
    h_s: float = bound(0.0, None, unit="Pa", doc="granular hardness of the densest "
                       "compression line", default=187.6e3)
    n_d: float = bound(0.0, None, doc="exponent of the densest compression line", default=0.30)
    shear_measure: str = "tau"
    rate_measure: str = "total"
    tol: float = bound(0.0, 1e-6, hi_open=False, doc="relative tolerance of the return",
                       default=1e-12)
    max_iterations: int = bound(0.0, None, doc="Newton iterations allowed per step", default=50)

    def __post_init__(self):
        check_bounds(self, "dp_mu_i")
        if self.mu_2 <= self.mu_s:
            raise ParameterError("mu_2", self.mu_2, f"(mu_s, inf) = ({self.mu_s:g}, inf)",
                                 "dp_mu_i")
        if self.shear_measure not in _MEASURES:
            raise ParameterError("shear_measure", self.shear_measure, f"one of {_MEASURES}",
                                 "dp_mu_i")
        if self.rate_measure not in _RATES:
            raise ParameterError("rate_measure", self.rate_measure, f"one of {_RATES}",
                                 "dp_mu_i")

    # derived constants -------------------------------------------------------------------
    @property
    def kappa(self) -> float:
        """``d tau / d|s|``: 1/sqrt(2) for "tau", sqrt(3/2) for "q"."""
        return 1.0 / math.sqrt(2.0) if self.shear_measure == "tau" else math.sqrt(1.5)

    @property
    def rate_factor(self) -> float:
        """``gamma_dot / |dev D|``: sqrt(2) for "tau", 2/sqrt(3) for "q" (sqrt(2) eps_s_dot)."""
        return math.sqrt(2.0) if self.shear_measure == "tau" else 2.0 / math.sqrt(3.0)

    @property
    def plastic_rate_factor(self) -> float:
        """``gamma_dot_p dt / dlam``: the shear rate of ``D_p = (dlam/dt) dG/dsigma`` in the
        measure of :attr:`rate_factor` (``|dev dG/dsigma| = kappa``): 1 for "tau", sqrt(2)
        for "q"."""
        return self.rate_factor * self.kappa

    def youngs_modulus(self, p):
        """``E(p) = max(E_min, E_ref (p/p_ref)^m)`` in Pa, ``p`` mean pressure (Pa)."""
        x = np.maximum(np.asarray(p, dtype=float), 0.0) / self.p_ref
        return np.maximum(self.E_min, self.E_ref * x**self.E_exponent)

    def moduli(self, p):
        """``(K, G)`` in Pa at mean pressure ``p``."""
        E = self.youngs_modulus(p)
        return E / (3.0 * (1.0 - 2.0 * self.nu)), E / (2.0 * (1.0 + self.nu))

    def friction_coefficient(self, I):
        """Eq. T7, ``mu_s + (mu_2 - mu_s) / (I_0/I + 1)`` (``I`` = 0 gives ``mu_s``)."""
        I = np.asarray(I, dtype=float)
        with np.errstate(divide="ignore"):
            return self.mu_s + (self.mu_2 - self.mu_s) / (self.I_0 / I + 1.0)

    def inertial_number(self, gamma_dot, p):
        """Eq. T3, ``gamma_dot d sqrt(rho_p / p)``; 0 where ``p <= 0``."""
        p = np.asarray(p, dtype=float)
        pos = p > 0.0
        return np.where(pos, gamma_dot * self.d * np.sqrt(self.particle_density
                                                          / np.where(pos, p, 1.0)), 0.0)


def friction(prm: DPMuIParameters, p, gamma_dot):
    """``mu(I(p))`` and ``p dmu/dp`` without dividing by ``p`` or ``I`` (module docstring)."""
    u = gamma_dot * prm.d * math.sqrt(prm.particle_density)
    v = prm.I_0 * np.sqrt(np.maximum(p, 0.0))
    w = u + v
    live = w > 0.0
    ws = np.where(live, w, 1.0)
    dmu = prm.mu_2 - prm.mu_s
    mu = prm.mu_s + dmu * np.where(live, u / ws, 0.0)
    p_dmu = np.where(live, -0.5 * dmu * u * v / (ws * ws), 0.0)
    return mu, p_dmu


def return_map(prm: DPMuIParameters, p_tr, tau_tr, gamma_dot, K, G, history=None,
               dt: float | None = None):
    """Implicit return of trial invariants onto ``F = tau - mu(I(p)) p = 0`` (Eq. 5.1-5.2).

    All arguments are ``(m,)`` arrays (``K``, ``G`` may be scalars); ``tau_tr = kappa |s_tr|``
    in the chosen shear measure, ``p_tr > 0`` or the return must reach the cone (the apex is
    decided by the caller). ``rate_measure = "plastic"`` takes the shear rate of the return
    itself, ``plastic_rate_factor dlam / dt`` (``dt`` required), instead of ``gamma_dot``.
    Returns ``(p, tau, dlam, iterations, converged)``. If ``history``
    is a list, the relative residual ``|F| / (tau_tr + mu_s |p_tr|)`` of every point is
    appended after each evaluation (iteration 0 is the trial).
    """
    p_tr = np.asarray(p_tr, dtype=float)
    tau_tr = np.asarray(tau_tr, dtype=float)
    m = p_tr.shape[0]
    gamma_dot = np.broadcast_to(np.asarray(gamma_dot, dtype=float), (m,))
    K = np.broadcast_to(np.asarray(K, dtype=float), (m,))
    G = np.broadcast_to(np.asarray(G, dtype=float), (m,))
    a = K * math.tan(math.radians(prm.psi))  # dp/ddlam
    h = 2.0 * G * prm.kappa**2  # -dtau/ddlam
    # u = gamma_dot d sqrt(rho_p) of friction(): fixed, or c_u dlam from the plastic rate
    plastic_rate = prm.rate_measure == "plastic"
    rate_per_dlam = prm.plastic_rate_factor / dt if plastic_rate and dt else 0.0
    c_u = rate_per_dlam * prm.d * math.sqrt(prm.particle_density)
    scale = tau_tr + prm.mu_s * np.abs(p_tr) + 1e-300

    dlam = np.zeros(m)
    lo = np.zeros(m)
    hi = tau_tr / h
    iters = np.zeros(m, dtype=np.int64)
    res_all = np.full(m, np.inf)
    act = np.arange(m)
    converged = np.zeros(m, dtype=bool)
    n_max = int(prm.max_iterations)
    for k in range(n_max + 1):
        dl = dlam[act]
        p = p_tr[act] + a[act] * dl
        tau = tau_tr[act] - h[act] * dl
        gd = rate_per_dlam * dl if plastic_rate else gamma_dot[act]
        mu, p_dmu = friction(prm, p, gd)
        F = tau - mu * p
        res = np.abs(F) / scale[act]
        res_all[act] = res
        if history is not None:
            history.append(res_all.copy())
        done = res <= prm.tol
        converged[act[done]] = True
        keep = ~done
        act, dl, F, mu, p_dmu = act[keep], dl[keep], F[keep], mu[keep], p_dmu[keep]
        if act.size == 0 or k == n_max:
            break
        # keep the root bracketed: F decreases strictly in dlam
        lo[act] = np.where(F > 0.0, dl, lo[act])
        hi[act] = np.where(F < 0.0, dl, hi[act])
        dF = -h[act] - a[act] * (mu + p_dmu)
        if plastic_rate:  # - p dmu/du du/ddlam, dmu/du = (mu_2 - mu_s) v / (u + v)^2
            pk = p[keep]
            v = prm.I_0 * np.sqrt(np.maximum(pk, 0.0))
            w = c_u * dl + v
            dF = dF - np.where(w > 0.0, pk * (prm.mu_2 - prm.mu_s) * v * c_u
                               / np.where(w > 0.0, w * w, 1.0), 0.0)
        step = dl - F / dF
        l_, h_ = lo[act], hi[act]
        step = np.where((step <= l_) | (step >= h_), 0.5 * (l_ + h_), step)
        dlam[act] = step
        iters[act] += 1
    p = p_tr + a * dlam
    tau = tau_tr - h * dlam
    return p, tau, dlam, iters, converged


def update_numpy(model: DPMuI, state: State, D, W, dt: float) -> None:
    """``model.update(state, D, W, dt)`` written as numpy array statements.

    This is the readable statement of the equations of the module docstring (Algorithm 1:
    elastic trial, then :func:`return_map` on the plastic points, the apex rule for the rest,
    then the tension cut-off and the out-of-contact rule)
    that the compiled kernel of ``DPMuI.update`` evaluates point by point;
    ``tests/constitutive/test_dp_mu_i_kernel.py`` checks that both give the same state and
    the same errors, and ``benchmarks/bench_constitutive.py`` times both. It is not used by
    the plugin. Unlike the plugin it leaves a non-finite result in ``state`` when it raises
    ``FloatingPointError``; a :class:`ReturnMappingError` is raised before anything is written.
    """
    D, W = check_kinematics(state, D, W)
    prm = model.params
    K, G = prm.moduli(-trace(state.stress) / 3.0)  # Algorithm 1, line 2
    trial = elastic_trial(state.stress, D, W, dt, K - 2.0 * G / 3.0, G)
    gd = model.shear_rate(D)
    plastic_rate = prm.rate_measure == "plastic"
    # the rate mu(I) sees: the total one, or the return's own (0 for a point that stays elastic)
    gd_mu = np.zeros(state.n) if plastic_rate else gd.copy()
    p_tr = -trace(trial) / 3.0
    s = deviator(trial)
    ns = np.sqrt(np.einsum("nij,nij->n", s, s))
    tau_tr = prm.kappa * ns
    mu, _ = friction(prm, p_tr, gd_mu)
    F = tau_tr - mu * p_tr
    plastic = F > prm.tol * (tau_tr + prm.mu_s * np.abs(p_tr) + 1e-300)
    iters = np.zeros(state.n, dtype=np.int64)
    p_new = p_tr.copy()
    if plastic.any():
        ip = np.flatnonzero(plastic)
        h = 2.0 * G[ip] * prm.kappa**2
        p_star = p_tr[ip] + K[ip] * math.tan(math.radians(prm.psi)) * tau_tr[ip] / h
        apex = p_star <= 0.0
        ia, ic = ip[apex], ip[~apex]
        if ic.size:
            p, tau, dlam, it, ok = return_map(prm, p_tr[ic], tau_tr[ic], gd[ic], K[ic],
                                              G[ic], dt=dt)
            if not ok.all():
                bad = ic[~ok]
                first = int(bad[0])
                raise ReturnMappingError(
                    f"dp_mu_i: return mapping did not converge in {prm.max_iterations} "
                    f"iterations at {bad.size} point(s), first point {first}", first)
            ratio = tau / tau_tr[ic]
            trial[ic] = -p[:, None, None] * I3 + ratio[:, None, None] * s[ic]
            p_new[ic] = p
            if plastic_rate and dt > 0.0:
                gd_mu[ic] = prm.plastic_rate_factor * dlam / dt
            mu[ic], _ = friction(prm, p, gd_mu[ic])
            state.plastic_shear_strain[ic] += math.sqrt(2.0) * prm.kappa * dlam
            iters[ic] = it
        if ia.size:
            trial[ia] = 0.0
            p_new[ia] = 0.0
            gd_mu[ia] = gd[ia]  # all of the shear released: the total rate either way
            mu[ia], _ = friction(prm, np.zeros(ia.size), gd[ia])
            state.plastic_shear_strain[ia] += math.sqrt(2.0) * ns[ia] / (2.0 * G[ia])
    # no principal stress in tension: scale the deviator at fixed p onto sigma_max = 0
    dev = deviator(trial)
    top = np.linalg.eigvalsh(dev)[:, -1]
    cut = (p_new > 0.0) & (top > p_new)
    if cut.any():
        ic = np.flatnonzero(cut)
        factor = p_new[ic] / top[ic]
        trial[ic] = -p_new[ic, None, None] * I3 + factor[:, None, None] * dev[ic]
        norm = np.sqrt(np.einsum("nij,nij->n", dev[ic], dev[ic]))
        state.plastic_shear_strain[ic] += math.sqrt(2.0) * norm * (1.0 - factor) / (2.0 * G[ic])
    advance_void_ratio(state.void_ratio, D, dt)
    # looser than any packing the grains can form: out of contact, no stress
    loose = state.void_ratio > prm.e_max
    if loose.any():
        trial[loose] = 0.0
        p_new[loose] = 0.0
        mu[loose], _ = friction(prm, np.zeros(int(loose.sum())), gd[loose])
    # denser than the densest packing at its pressure: the pressure of the densest line
    if model.densest_limit and prm.e_d0 > 0.0:
        e = state.void_ratio
        p_cur = -trace(trial) / 3.0
        e_d = prm.e_d0 * np.exp(-(3.0 * np.maximum(p_cur, 0.0) / prm.h_s) ** prm.n_d)
        dense = (e > 0.0) & (e < e_d)
        if dense.any():
            p_d = prm.h_s / 3.0 * np.log(prm.e_d0 / e[dense]) ** (1.0 / prm.n_d)
            trial[dense] -= (p_d - p_cur[dense])[:, None, None] * I3
            p_new[dense] = p_d
    state.stress = trial
    state.mu = mu
    state.inertial_number = prm.inertial_number(gd_mu, p_new)
    state.newton_iterations = iters
    check_finite(model.name, state)
    spent = np.flatnonzero(state.void_ratio <= 0.0)
    if spent.size:
        i = int(spent[0])
        raise UpdateError(f"{model.name}: void ratio {state.void_ratio[i]:.4g} <= 0 (compacted "
                          f"past the grains' density) at point {i} after update", i)


@register("dp_mu_i")
class DPMuI(MaterialModel):
    """Drucker-Prager-mu(I) with implicit return mapping; see the module docstring."""

    Parameters = DPMuIParameters

    def __init__(self, params=None, **overrides):
        super().__init__(params, **overrides)
        self._densest = False
        self._constants = _kernel.packed(self.params, self._densest)

    @property
    def densest_limit(self) -> bool:
        """A point denser than the densest packing at its pressure, ``e < e_d(p)``, takes the
        pressure of the densest line (module docstring). Off by default, as
        :attr:`constitutive.hypoplastic.Hypoplastic.densest_limit`: flows of a charge looser
        than ``e_d0`` turn it on (:class:`biomassfe.scenarios.experiment.Experiment`)."""
        return self._densest

    @densest_limit.setter
    def densest_limit(self, on: bool) -> None:
        self._densest = bool(on)
        self._constants = _kernel.packed(self.params, self._densest)

    def state_variables(self):
        # ``newton_iterations`` of the last update is a diagnostic: every update rewrites it
        return {**STRESS_AND_VOID_RATIO, "mu": Variable(()), "inertial_number": Variable(()),
                "plastic_shear_strain": Variable(()), "newton_iterations": Variable((), RESET)}

    def _extra_state(self, n):
        return {"mu": np.full(n, self.params.mu_s), "inertial_number": np.zeros(n),
                "plastic_shear_strain": np.zeros(n),
                "newton_iterations": np.zeros(n, dtype=np.int64)}

    def yield_function(self, stress, D) -> np.ndarray:
        """``F = tau - mu(I) p`` in Pa for the stress and the rate of deformation ``D`` (with
        ``rate_measure = "plastic"``, the plastic rate of deformation)."""
        prm = self.params
        stress = np.asarray(stress, dtype=float)
        s = deviator(stress)
        tau = prm.kappa * np.sqrt(np.einsum("nij,nij->n", s, s))
        p = -trace(stress) / 3.0
        mu, _ = friction(prm, p, self.shear_rate(D))
        return tau - mu * p

    def shear_rate(self, D) -> np.ndarray:
        """``gamma_dot`` (1/s) of the chosen shear measure from the rate of deformation."""
        dD = deviator(np.asarray(D, dtype=float))
        return self.params.rate_factor * np.sqrt(np.einsum("nij,nij->n", dD, dD))

    def update(self, state: State, D, W, dt: float) -> UpdateResult:
        """Advance ``state`` over ``dt`` with the compiled kernel (equations: module docstring).

        On a return that does not converge (:class:`ReturnMappingError`) or a non-finite
        result (:class:`~constitutive.base.UpdateError`, naming the field and the first point)
        the state is put back as it was before the step.
        """
        shape = state.stress.shape
        D = np.ascontiguousarray(D, dtype=float)
        W = np.ascontiguousarray(W, dtype=float)
        if D.shape != shape or W.shape != shape:
            raise ValueError(f"D {D.shape} and W {W.shape} must match stress {shape}")
        prm = self.params
        given = [state.fields[k] for k in _kernel.FIELDS]
        arrays = [np.ascontiguousarray(a, dtype=np.int64 if k == "newton_iterations" else float)
                  for k, a in zip(_kernel.FIELDS, given, strict=True)]
        saved = np.empty((state.n, _kernel.N_SAVED))
        bad = np.empty(5, dtype=np.int64)
        n_fail, first = _kernel.update_kernel(*arrays, D, W, float(dt), self._constants,
                                              saved, bad)
        error = None
        if n_fail:
            error = ReturnMappingError(
                f"dp_mu_i: return mapping did not converge in {prm.max_iterations} "
                f"iterations at {n_fail} point(s), first point {first}", first)
        else:
            for name, i in zip(_kernel.FIELDS, bad, strict=False):
                if i >= 0:
                    e = arrays[1][i]
                    what = (f"void ratio {e:.4g} <= 0 (compacted past the grains' density)"
                            if name == "void_ratio" and np.isfinite(e) else f"non-finite {name}")
                    error = UpdateError(f"{self.name}: {what} at point {i} after update", i)
                    break
        if error is not None:
            n = state.n
            old = [saved[:, :9].reshape(n, 3, 3)] + [saved[:, 9 + k] for k in range(5)]
            for a, b in zip(arrays, old, strict=True):
                a[...] = b
        for a, b in zip(given, arrays, strict=True):
            if a is not b:  # the kernel worked on a contiguous copy
                a[...] = b
        if error is not None:
            raise error
        return CONVERGED

    def wave_speed(self, state: State) -> np.ndarray:
        """The P-wave speed at the point's moduli and density. A point out of contact (``e >
        e_max``) carries no stress and builds it again only once compacted to ``e_max``, so its
        speed is the one at that density: a cell a remesh left nearly empty (a notch of the
        boundary it closed holds a thousandth of its neighbour's density, or less) reached
        5e5-1.7e6 m/s on a 34 deg ramp, a step 3e4-1e5 times below the first one, and stopped
        the run."""
        K, G = self.params.moduli(-trace(state.stress) / 3.0)
        rho = self.bulk_density(state)
        if self.params.e_max > 0.0:
            rho = np.maximum(rho, self.params.particle_density / (1.0 + self.params.e_max))
        return p_wave_speed(K, G, rho)
