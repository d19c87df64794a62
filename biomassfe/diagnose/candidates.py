"""The candidate mechanisms: what ``constitutive.extensions`` offers, as fittable parameters.

A mechanism (creep, cohesion, small-strain stiffness, rate dependence, particle compliance,
wall friction) is a plugin that wraps a base model (``extend(base, name, **values)``) and
declares its extra parameters with bounds, scaling and the value at which it switches off
(``mechanism_parameters(name)``). The diagnosis screens the mechanisms whose ``applies_to``
covers at least one of the recorded tests.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from .fitting import Param

#: at most this many parameters of a mechanism are fitted: the first declared ones (strength,
#: then scale); the others keep their defaults (they shape rather than size the effect and are
#: rarely identifiable from element tests)
MAX_FREE = 2
#: mechanisms that free a named set instead: the sharpness ``chi`` of the intergranular-strain
#: transition decides how quickly the stiffness after a reversal decays (gradually in a soft
#: granulate, late and suddenly in Niemunis & Herle's sands)
FREE_OF = {"small_strain_stiffness": ("m_R", "R", "chi"),
           # the degradation-curve law has no chi: its shape is fixed
           ("small_strain_stiffness", "as a degradation curve"): ("m_R", "R")}
#: lower bound given to a log-scaled parameter whose declared range starts at 0 (its
#: switch-off): this fraction of the upper bound
LOG_FLOOR = 1e-4

#: discrete shapes of a mechanism, each screened and refitted as a candidate of its own:
#: (label, values of parameters that are not fitted). The creep direction decides whether an
#: oedometric hold relaxes the radial stress, which a recording of it shows directly; as a
#: free third parameter it made the fits too slow for the time budget. The stiffness after a
#: reversal is either the intergranular strain's (elastic right after the reversal, back to
#: the base after a strain of a few R) or a degradation curve (the whole response, inelastic
#: part included, m_R times stiffer at the reversal, falling with the strain since it).
FORMS = {"creep": (("along proportional straining", {"omega": 0.0}),
                   ("along the stress", {"omega": 1.0})),
         "small_strain_stiffness": (("as intergranular strain", {"law": 0.0}),
                                    ("as a degradation curve", {"law": 1.0}))}


def forms(name: str) -> tuple[tuple[str, dict[str, float]], ...]:
    """The shapes of mechanism ``name`` to screen (:data:`FORMS`; one unlabelled otherwise)."""
    return FORMS.get(name, (("", {}),))


def library() -> dict[str, type]:
    """``constitutive.extensions.MECHANISMS`` (imported on first use)."""
    from constitutive.extensions import MECHANISMS

    return dict(MECHANISMS)


def description(name: str) -> str:
    return str(getattr(library()[name], "description", name))


def applies_to(name: str) -> tuple[str, ...]:
    return tuple(getattr(library()[name], "applies_to", ()))


def applicable(tests: Sequence[str], names: Sequence[str] | None = None) -> list[str]:
    """Mechanisms (in library order) that apply to at least one of ``tests`` and have a
    constitutive implementation."""
    lib = library()
    out = []
    for name in lib if names is None else names:
        if name not in lib:
            raise KeyError(f"unknown mechanism {name!r}; known: {sorted(lib)}")
        if not getattr(lib[name], "implemented", True):
            continue  # declared for other recordings (wall friction: hoppers), no model yet
        if set(applies_to(name)) & set(tests):
            out.append(name)
    return out


def parameters(name: str, form: str = "") -> tuple[list[Param], dict[str, float],
                                                   dict[str, float]]:
    """Free parameters of mechanism ``name`` (in its form labelled ``form``), its switch-off
    values and its defaults.

    The search range is the declared ``fit_lo``/``fit_hi`` where given (else the bounds);
    parameters declared ``fit=False`` (measured properties) are not freed and keep their
    defaults, and so do the fittable ones beyond the first :data:`MAX_FREE` (or those not
    named in :data:`FREE_OF`, under ``(name, form)`` first, then ``name``).
    """
    from constitutive.extensions import mechanism_parameters

    spec = mechanism_parameters(name)
    named = FREE_OF.get((name, form), FREE_OF.get(name))
    out, off, default = [], {}, {}
    for field, d in spec.items():
        if d.get("default") is not None:
            default[field] = float(d["default"])
        sw = d.get("switch_off")
        if sw is not None:
            off[field] = float(sw)
        chosen = field in named if named is not None else len(out) < MAX_FREE
        if not d.get("fit", True) or not chosen:
            continue
        lo = d.get("fit_lo", d.get("lo"))
        hi = d.get("fit_hi", d.get("hi"))
        if lo is None or hi is None or not (math.isfinite(lo) and math.isfinite(hi)):
            raise ValueError(f"mechanism {name!r}: parameter {field!r} needs a finite search "
                             f"range to be fitted, got ({lo}, {hi})")
        log = bool(d.get("log", False))
        lo_f = float(lo)
        if log and lo_f <= 0:
            lo_f = float(hi) * LOG_FLOOR
        out.append(Param(field, "mechanism", lo_f, float(hi), log, str(d.get("unit", "")),
                         str(d.get("doc", ""))))
    return out, off, default


def screening_starts(params: Sequence[Param], levels=(0.3, 0.55, 0.8)) -> list[dict]:
    """Start points for a mechanism's parameters: the diagonal of the unit box at ``levels``
    (switch-off values are no start: the misfit is often flat there)."""
    return [{p.name: p.to_v(u) for p in params} for u in levels]


def screening_grid(params: Sequence[Param], strength=(0.2, 0.45, 0.7, 0.95),
                   other=(0.3, 0.7), defaults: dict[str, float] | None = None) -> list[dict]:
    """Grid of start points: the first parameter (the mechanism's strength) at ``strength``
    levels of its unit range, every further parameter at the ``other`` levels (full factorial
    for two parameters, the diagonal beyond). With three or more parameters and ``defaults``
    (the declared values), the further parameters also start together at their defaults: the
    diagonal alone starts them only together at 0.3 and 0.7 of their ranges, never at the
    values declared for the mechanism's usual material."""
    import itertools

    if not params:
        return [{}]
    first, rest = params[0], list(params[1:])
    if not rest:
        combos = [()]
    elif len(rest) == 1:
        combos = [(u,) for u in other]
    else:
        combos = [tuple([u] * len(rest)) for u in other]
        if defaults is not None and all(p.name in defaults for p in rest):
            combos.append(tuple(p.to_u(defaults[p.name]) for p in rest))  # clipped to range
    out = []
    for us, uo in itertools.product(strength, combos):
        d = {first.name: first.to_v(us)}
        d.update({p.name: p.to_v(u) for p, u in zip(rest, uo, strict=True)})
        out.append(d)
    return out
