"""The ``[material]`` table resolved: a constitutive model with its parameters and attributes.

Shared by every scenario. The numbers a scenario needs besides the model itself -- particle
density, the critical (or only) friction angle for the throughput Eq. 4.5, the limit void
ratios for a relative packing, the moisture content for the effective solid flux
(Eqs. 6.3-6.4) -- are read here from the model's parameters once.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import constitutive
from constitutive.base import ParameterError
from constitutive.extensions import extend
from constitutive.parametersets import ParameterSet, resolve

from .config import MaterialTable, Scenario, ScenarioError


@dataclass(frozen=True, kw_only=True)
class Material:
    """A resolved material.

    Attributes:
        model: the constitutive plugin (``constitutive.get``).
        name: the plugin name; ``set_name``: the parameter set's name; ``source``: where the set
            comes from (a thesis table, or a file).
        particle_density: kg/m^3.
        friction_deg: the friction angle that sets the flowing resistance: ``phi_c``
            (hypoplastic), ``phi`` (Mohr-Coulomb), ``atan(mu_s)`` (DP-mu(I)); None if the model
            has none.
        limit_void_ratios: ``(e_d0, e_c0, e_i0)`` where the model has them (hypoplastic).
        moisture_content: fraction, or None.
        d50: m, median particle size (Eq. 4.5).
    """

    model: Any
    name: str
    set_name: str
    source: str
    particle_density: float
    friction_deg: float | None
    limit_void_ratios: tuple[float, float, float] | None
    moisture_content: float | None
    d50: float

    def parameters(self) -> dict:
        """The resolved parameters as plain values (for summary.json)."""
        out = {}
        for f in dataclasses.fields(self.model.params):
            v = getattr(self.model.params, f.name)
            out[f.name] = v if isinstance(v, (int, float, str, bool)) or v is None else str(v)
        out.update(getattr(self.model, "extra", {}))  # a mechanism's own (c_t of cohesion)
        return out


def _friction(params) -> float | None:
    for name in ("phi_c", "phi"):
        v = getattr(params, name, None)
        if v is not None:
            return float(v)
    mu_s = getattr(params, "mu_s", None)
    return None if mu_s is None else math.degrees(math.atan(float(mu_s)))


def resolve_material(sc: Scenario) -> Material:
    """Build the model of ``sc.material``; every failure is a :class:`ScenarioError` naming
    the key of ``[material]`` that caused it."""
    tab: MaterialTable = sc.material
    src = sc.source or None
    if tab.model not in constitutive.available():
        raise ScenarioError("material.model", tab.model,
                            "one of " + ", ".join(constitutive.available()), src)
    try:
        params, ps = resolve(tab.params, tab.model, base=sc.folder)
    except (KeyError, FileNotFoundError) as exc:
        raise ScenarioError("material.params", tab.params,
                            f"a named set of {tab.model} or an existing [[set]] TOML file "
                            f"({exc.args[0] if exc.args else exc})", src) from None
    except ParameterError as exc:
        raise ScenarioError(f"material.params ({exc.field})", exc.value, exc.allowed,
                            src) from None
    except (ValueError, OSError) as exc:
        raise ScenarioError("material.params", tab.params, str(exc), src) from None
    overrides = dict(tab.overrides)
    known = {f.name: f for f in dataclasses.fields(type(params))}
    for k, v in overrides.items():
        if k not in known:
            raise ScenarioError(f"material.{k}", v, f"a parameter of {tab.model}: "
                                + ", ".join(known) + " (or a key of [material]: "
                                + ", ".join(MaterialTable.OWN) + ")", src)
    try:
        params = dataclasses.replace(params, **overrides)
        model = constitutive.get(tab.model, params)
    except ParameterError as exc:
        key = f"material.{exc.field}" if exc.field in overrides else \
            f"material.params ({exc.field})"
        raise ScenarioError(key, exc.value, exc.allowed, src) from None
    except (TypeError, ValueError) as exc:
        raise ScenarioError("material", overrides, str(exc), src) from None
    if tab.tensile_strength > 0.0:
        model = extend(model, "cohesion", c_t=tab.tensile_strength)
    limits = None
    if all(hasattr(params, k) for k in ("e_d0", "e_c0", "e_i0")):
        limits = (float(params.e_d0), float(params.e_c0), float(params.e_i0))
    mc = tab.moisture_content if tab.moisture_content is not None else ps.moisture_content
    return Material(model=model, name=tab.model, set_name=ps.name, source=_source(ps),
                    particle_density=float(params.particle_density),
                    friction_deg=_friction(params), limit_void_ratios=limits,
                    moisture_content=mc, d50=float(tab.d50))


def _source(ps: ParameterSet) -> str:
    return ps.source if ps.source else ps.file


def charging_void_ratio(g, mat: Material, table: str, src: str | None) -> tuple[float, str]:
    """The void ratio a rig is charged at, from ``g.initial_density``, ``initial_void_ratio``
    or ``initial_packing`` (relative packing xi = (e - e_d0)/(e_c0 - e_d0), thesis sec. 4.3.1;
    default xi = 0.5 for a model with limit void ratios), and how it was given. Refused: a
    density at or above the particle density, a void ratio looser than the loosest packing
    e_i0 or denser than half of e_d0."""
    rho_p = mat.particle_density
    if g.initial_density is not None:
        if g.initial_density >= rho_p:
            raise ScenarioError(f"{table}.initial_density", g.initial_density,
                                f"(0, {rho_p:g}) kg/m3 (below the particle density)", src)
        e0, how = rho_p / g.initial_density - 1.0, "initial_density"
    elif g.initial_void_ratio is not None:
        e0, how = g.initial_void_ratio, "initial_void_ratio"
    else:
        if mat.limit_void_ratios is None:
            key = "initial_packing" if g.initial_packing is not None else "initial_density"
            raise ScenarioError(f"{table}.{key}", g.initial_packing, "initial_density or "
                                f"initial_void_ratio: {mat.name} has no limit void ratios to "
                                "define a relative packing", src)
        ed0, ec0, _ = mat.limit_void_ratios
        xi = 0.5 if g.initial_packing is None else g.initial_packing
        e0, how = ed0 + xi * (ec0 - ed0), f"initial_packing xi = {xi:g}"
    if mat.limit_void_ratios is not None:
        ed0, _, ei0 = mat.limit_void_ratios
        if not ed0 * 0.5 < e0 <= ei0:
            key = how if how in ("initial_density", "initial_void_ratio") else "initial_packing"
            raise ScenarioError(f"{table}.{key}", getattr(g, key), f"a charging void ratio in "
                                f"({ed0 * 0.5:g}, {ei0:g}] (here e0 = {e0:.4g}; e_i0 = {ei0:g} "
                                f"is the loosest packing of {mat.set_name})", src)
    return float(e0), how
