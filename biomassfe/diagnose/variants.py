"""Mechanisms written differently: truth models for ``diagnose-benchmark --variants``.

The diagnosis will meet recordings made independently of this project, with physics that
nobody wrote the way ``constitutive.extensions`` does. To measure that, the benchmark can hide
these *variants* instead of the library's mechanisms. Each is a small wrapper of the base model
with its own law (none is a candidate of the diagnosis; the verdict must still name the
physics):

``creep`` -> :class:`AgeCreep`
    time-hardening creep along the *stress* direction, ``eps_c_rate = B / ((1 + e) (a + t_0))``,
    with an age ``a`` that decays (by a factor e per 0.1 % of growth) while the stress norm
    grows beyond its largest value so far and counts time otherwise (the library's is
    strain-hardening along the proportional-straining direction, Bjerrum's equivalent age);
``cohesion`` -> :class:`DecayingCohesion`
    a bonding pre-stress that breaks with shearing, ``c(xi) = c_0 exp(-xi / xi_0)``, ``xi`` the
    accumulated deviatoric strain (the library's is constant);
``rate_dependence`` -> :class:`ViscousOverstress`
    a viscous stress in series-parallel with the skeleton, ``sigma = sigma_s + eta dev D``,
    ``eta = mu_v p (gamma_dot / gamma_ref)^k / gamma_dot``: a shear stress growing like a
    small power of the shear rate (the library's raises the friction angle with the inertial
    number);
``small_strain_stiffness`` -> :class:`StiffnessDecay`
    the base's stress increment multiplied by ``1 + (m - 1) exp(-s / s_0)``, ``s`` the strain
    path since the last reversal of the strain increment (the library's is Niemunis & Herle's
    intergranular strain).

All are explicit (evaluated at the start of each step), meet the plugin contract and reduce to
the base when their strength is zero (``B``, ``c_0``, ``mu_v``) or one (``m``). Each class
declares the verdict it stands for (``verdict``) and the strengths the benchmark draws it at
(``draws``); the strength ranges give a calibrated-base misfit of the order of the main benchmark's
(1.2-3 times the 1 % noise; the age creep is much stronger per unit ``B`` than the library's
per unit ``C_alpha``, hence its smaller range).
"""

from __future__ import annotations

import math

import numpy as np

from constitutive.base import MaterialModel, State, Variable

I3 = np.eye(3)


def _p(stress):
    return -np.einsum("nii->n", stress) / 3.0


def _dev_norm(D):
    tr = np.einsum("nii->n", D)
    dev = D - tr[:, None, None] / 3.0 * I3
    return dev, np.sqrt(np.einsum("nij,nij->n", dev, dev))


class _Wrapper(MaterialModel):
    variant = ""
    #: the mechanism of the library whose physics this law writes differently
    verdict = ""
    #: the benchmark's strengths: parameter -> ("log" | "lin", low, high)
    draws: dict[str, tuple[str, float, float]] = {}

    def __init__(self, base, **values):
        self.base = base
        self.params = base.params
        self.values = dict(values)
        self.name = f"{base.name}+{self.variant}"

    def own(self, n) -> dict:
        return {}

    def state_variables(self):
        out = dict(self.base.state_variables())
        out.update({k: Variable(v.shape[1:]) for k, v in self.own(1).items()})
        return out

    def initial_state(self, n, stress, void_ratio) -> State:
        st = self.base.initial_state(n, stress, void_ratio)
        f = dict(st.fields)
        f.update(self.own(n))
        return State(**f)

    def wave_speed(self, state):
        return self.base.wave_speed(state)

    def _base(self, state, D, W, dt):
        return self.base.update(state, D, W, dt)


class AgeCreep(_Wrapper):
    """Time-hardening creep along the stress direction (module docstring)."""

    variant = "age_creep"
    verdict = "creep"
    draws = {"B": ("log", 5e-4, 2e-3), "t_0": ("log", 5.0, 100.0)}

    def __init__(self, base, B=0.01, t_0=20.0):
        super().__init__(base, B=B, t_0=t_0)
        self.B, self.t_0 = float(B), float(t_0)

    def own(self, n):
        return {"creep_age": np.zeros(n), "stress_norm": np.zeros(n)}

    def update(self, state, D, W, dt):
        if self.B == 0.0:
            return self._base(state, D, W, dt)
        s = state.stress
        ns = np.sqrt(np.einsum("nij,nij->n", s, s))
        # loading beyond the largest stress so far rejuvenates (smoothly: the age decays by a
        # factor e per 0.1 % of new stress), unloading and holds let the material age
        growth = np.maximum(ns / np.maximum(state.stress_norm, 1e-300) - 1.0, 0.0)
        age = state.creep_age * np.exp(-growth / 1e-3)
        e0 = state.void_ratio.copy()
        w = -np.expm1(-np.maximum(_p(s) - 1.0, 0.0) / 10.0)
        # the creep strain of the step, integrated exactly for a constant age origin
        d = self.B / (1.0 + e0) * w * np.log((age + dt + self.t_0) / (age + self.t_0))
        direction = s / np.maximum(ns, 1e-300)[:, None, None]  # compression: tr < 0
        Dc = direction * (d / dt)[:, None, None]
        result = self._base(state, D - Dc, W, dt)
        state.void_ratio[:] = (1.0 + e0) * np.exp(np.einsum("nii->n", D) * dt) - 1.0
        state.creep_age[:] = age + dt
        state.stress_norm[:] = np.maximum(state.stress_norm, ns)
        return result


class DecayingCohesion(_Wrapper):
    """A bonding pre-stress broken by shearing (module docstring)."""

    variant = "decaying_cohesion"
    verdict = "cohesion"
    draws = {"c_0": ("log", 300.0, 1200.0), "xi_0": ("log", 0.1, 0.5)}

    def __init__(self, base, c_0=1000.0, xi_0=0.05):
        super().__init__(base, c_0=c_0, xi_0=xi_0)
        self.c_0, self.xi_0 = float(c_0), float(xi_0)

    def own(self, n):
        return {"bond_strain": np.zeros(n)}

    def c(self, xi):
        return self.c_0 * np.exp(-xi / self.xi_0)

    def initial_state(self, n, stress, void_ratio):
        s = np.array(np.broadcast_to(np.asarray(stress, dtype=float), (n, 3, 3)))
        s = s - self.c_0 * I3
        st = self.base.initial_state(n, s, void_ratio)
        st.stress[...] = st.stress + self.c_0 * I3
        f = dict(st.fields)
        f.update(self.own(n))
        return State(**f)

    def update(self, state, D, W, dt):
        if self.c_0 == 0.0:
            return self._base(state, D, W, dt)
        xi = state.bond_strain.copy()
        c_old = self.c(xi)
        _, nd = _dev_norm(D)
        xi_new = xi + math.sqrt(2.0) * nd * dt
        state.stress[...] = state.stress - c_old[:, None, None] * I3
        result = self._base(state, D, W, dt)
        state.stress[...] = state.stress + self.c(xi_new)[:, None, None] * I3
        state.bond_strain[:] = xi_new
        return result


class ViscousOverstress(_Wrapper):
    """A viscous shear stress growing with a small power of the shear rate (docstring)."""

    variant = "viscous_overstress"
    verdict = "rate_dependence"
    draws = {"mu_v": ("log", 0.04, 0.1), "k": ("lin", 0.2, 0.4)}

    def __init__(self, base, mu_v=0.05, k=0.1, gamma_ref=1e-3):
        super().__init__(base, mu_v=mu_v, k=k, gamma_ref=gamma_ref)
        self.mu_v, self.k, self.g_ref = float(mu_v), float(k), float(gamma_ref)

    def own(self, n):
        return {"skeleton_stress": np.zeros((n, 3, 3))}

    def initial_state(self, n, stress, void_ratio):
        st = super().initial_state(n, stress, void_ratio)
        st.skeleton_stress[...] = st.stress
        return st

    def update(self, state, D, W, dt):
        if self.mu_v == 0.0:
            result = self._base(state, D, W, dt)
            state.skeleton_stress[...] = state.stress
            return result
        state.stress[...] = state.skeleton_stress
        result = self._base(state, D, W, dt)
        sk = state.stress.copy()
        state.skeleton_stress[...] = sk
        dev, nd = _dev_norm(D)
        gdot = math.sqrt(2.0) * nd
        with np.errstate(divide="ignore", invalid="ignore"):
            eta = np.where(gdot > 0, self.mu_v * _p(sk) * (gdot / self.g_ref) ** self.k
                           / gdot, 0.0)
        state.stress[...] = sk + (2.0 * eta)[:, None, None] * dev / math.sqrt(2.0)
        return result


class StiffnessDecay(_Wrapper):
    """A stiffness multiplier decaying with the strain path since the last reversal."""

    variant = "stiffness_decay"
    verdict = "small_strain_stiffness"
    draws = {"m": ("lin", 4.0, 8.0), "s_0": ("log", 3e-3, 1e-2)}

    def __init__(self, base, m=4.0, s_0=1e-3):
        super().__init__(base, m=m, s_0=s_0)
        self.m, self.s_0 = float(m), float(s_0)

    def own(self, n):
        return {"path_since_reversal": np.full(n, 1.0), "last_D": np.zeros((n, 3, 3))}

    def update(self, state, D, W, dt):
        if self.m == 1.0:
            return self._base(state, D, W, dt)
        prev = state.last_D
        dot = np.einsum("nij,nij->n", D, prev)
        s = np.where(dot < 0.0, 0.0, state.path_since_reversal)
        f = 1.0 + (self.m - 1.0) * np.exp(-s / self.s_0)
        s0 = state.stress.copy()
        result = self._base(state, D, W, dt)
        state.stress[...] = s0 + f[:, None, None] * (state.stress - s0)
        nD = np.sqrt(np.einsum("nij,nij->n", D, D))
        state.path_since_reversal[:] = s + nD * dt
        moving = nD > 0
        state.last_D[moving] = D[moving]
        return result


#: verdict name -> (variant class, strength draws: parameter -> ("log"|"lin", low, high))
VARIANTS = {cls.verdict: (cls, cls.draws)
            for cls in (AgeCreep, DecayingCohesion, ViscousOverstress, StiffnessDecay)}
