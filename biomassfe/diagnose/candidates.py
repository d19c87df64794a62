"""The candidate mechanisms: what ``constitutive.extensions`` offers, as fittable parameters.

A mechanism (creep, cohesion, small-strain stiffness, rate dependence, particle compliance,
wall friction) is a plugin that wraps a base model (``extend(base, name, **values)``) and
declares its extra parameters with bounds, scaling and the value at which it switches off
(``mechanism_parameters(name)``). The diagnosis screens the mechanisms whose ``applies_to``
covers at least one of the recorded tests, in the forms and with the free parameters their
declarations name (:data:`constitutive.extensions.REGISTRY`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from biomassfe.calibration.core import Param
from constitutive.extensions import MECHANISMS, Form, declared, mechanism_parameters

#: at most this many parameters of a mechanism are fitted when it names no free set
#: (:attr:`constitutive.extensions.Mechanism.free`): the first declared ones
MAX_FREE = 2
#: lower bound given to a log-scaled parameter whose declared range starts at 0 (its
#: switch-off): this fraction of the upper bound
LOG_FLOOR = 1e-4


def forms(name: str) -> tuple[Form, ...]:
    """The shapes of mechanism ``name`` to screen, each a candidate of its own."""
    return declared(name).forms


def description(name: str) -> str:
    return str(getattr(declared(name).model, "description", name))


def applies_to(name: str) -> tuple[str, ...]:
    return tuple(getattr(declared(name).model, "applies_to", ()))


def applicable(tests: Sequence[str], names: Sequence[str] | None = None) -> list[str]:
    """Mechanisms (in library order) that apply to at least one of ``tests`` and have a
    constitutive implementation."""
    out = []
    for name in MECHANISMS if names is None else names:
        if name not in MECHANISMS:
            raise KeyError(f"unknown mechanism {name!r}; known: {sorted(MECHANISMS)}")
        if not getattr(MECHANISMS[name], "implemented", True):
            continue  # declared for other recordings (wall friction: hoppers), no model yet
        if set(applies_to(name)) & set(tests):
            out.append(name)
    return out


def parameters(name: str, form: Form | None = None) -> tuple[list[Param], dict[str, float],
                                                          dict[str, float]]:
    """Free parameters of mechanism ``name`` (in its shape ``form``), its switch-off values and
    its defaults.

    The search range is the declared ``fit_lo``/``fit_hi`` where given (else the bounds);
    parameters declared ``fit=False`` (measured properties) are not freed and keep their
    defaults, and so do the fittable ones not named free by the form or else the mechanism
    (:class:`constitutive.extensions.Mechanism`), or, where neither names them, those beyond
    the first :data:`MAX_FREE`.
    """
    spec = mechanism_parameters(name)
    named = form.free if form is not None and form.free is not None else declared(name).free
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
        out.append(Param(name=field, owner="mechanism", lo=lo_f, hi=float(hi), log=log,
                         unit=str(d.get("unit", "")), doc=str(d.get("doc", ""))))
    return out, off, default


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
