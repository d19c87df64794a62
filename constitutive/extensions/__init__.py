"""Candidate mechanisms for the diagnosis: constitutive extensions of a base model.

Each mechanism is a real constitutive extension with its own parameters, wrapping a base model
(the plugin contract of :mod:`constitutive.base`): the extended model meets the whole plugin
contract (``initial_state``, ``update`` with the Jaumann correction inside, vectorised,
``wave_speed``, ``state_variables``), so the solver and the element lab use it unchanged. Every
mechanism has a parameter value at which it switches off, and there it reproduces the base
model exactly.

>>> import constitutive
>>> from constitutive.extensions import MECHANISMS, extend, mechanism_parameters
>>> base = constitutive.get("hypoplastic", "pine-as-ground")
>>> model = extend(base, "creep", C_alpha=0.01, t_ref=60.0)

The mechanisms are creep, cohesion, small-strain stiffness, rate dependence and particle
compliance (``wall_friction`` is a reserved name without a model); each module's docstring
gives its equations.

A mechanism is one module of this package: its parameters, its model class and, at the end,
its ``MECHANISM``, a :class:`Mechanism` saying what the diagnosis (``biomassfe.diagnose``) and
its benchmark need to know of it: the forms it is screened in, the parameters a fit frees, the
signatures of a mismatch that point to it and the strengths at which the benchmark hides it.
:data:`REGISTRY` collects every module's declaration, in their declared order; the verdicts, the
candidates' forms and free parameters, the signatures' hints, the benchmark's strengths and
labels are all read from it (``docs/diagnosis.md``, "Adding a mechanism in one file").
"""

from __future__ import annotations

import importlib
import pkgutil

from ..base import MaterialModel
from .common import ExtendedModel, Form, Mechanism, describe_parameters


def _discover() -> tuple[Mechanism, ...]:
    """Every module of this package that declares a ``MECHANISM``, in the declared order."""
    found = []
    for info in pkgutil.iter_modules(__path__):
        module = importlib.import_module(f"{__name__}.{info.name}")
        declared = getattr(module, "MECHANISM", None)
        if isinstance(declared, Mechanism):
            found.append(declared)
    found.sort(key=lambda m: m.order)
    for a, b in zip(found, found[1:], strict=False):
        if a.order == b.order or a.name == b.name:
            raise RuntimeError(f"mechanisms {a.name!r} and {b.name!r} share an order or a name")
    return tuple(found)


#: every mechanism, in the order the diagnosis screens them and the benchmark lists them
REGISTRY: tuple[Mechanism, ...] = _discover()

#: mechanism name -> class (``.Parameters``, ``.applies_to``, ``.description``, ``.implemented``)
MECHANISMS: dict[str, type] = {m.name: m.model for m in REGISTRY}
#: mechanism name -> its declaration
DECLARED: dict[str, Mechanism] = {m.name: m for m in REGISTRY}


def declared(name: str) -> Mechanism:
    """The declaration of mechanism ``name``."""
    try:
        return DECLARED[name]
    except KeyError:
        raise KeyError(f"unknown mechanism {name!r}; available: {sorted(MECHANISMS)}") from None


def mechanism_parameters(name: str) -> dict[str, dict]:
    """The parameters of mechanism ``name``: field -> {"lo", "hi", "switch_off", "unit", "doc",
    "default", "log", "fit", "fit_lo", "fit_hi", "lo_open", "hi_open"}.

    ``lo``/``hi`` are the allowed range (``lo_open``/``hi_open`` say whether the ends are
    excluded), ``switch_off`` the value at which the mechanism is off (None for a parameter that
    only shapes it), ``default`` the value when not given (the switch-off value for the
    parameter that switches it), ``log`` whether to fit in log scale, ``fit`` False for a
    measured property a fit should leave alone (``d``, ``nu_p``), ``fit_lo``/``fit_hi`` the
    range worth searching (positive where ``log``: the switch-off 0 is reached by leaving the
    mechanism out).
    """
    return describe_parameters(declared(name).model.Parameters)


def extend(base_model: MaterialModel, name: str, **values) -> MaterialModel:
    """``base_model`` with mechanism ``name``; parameters not given take their defaults (the
    switch-off values for the switching parameters).

    The result has ``.base``, ``.mechanism`` (the name), ``.extra`` (dict of the mechanism's
    parameter values) and ``.mechanism_params``. Invalid values raise
    :class:`~constitutive.ParameterError` naming the field; a mechanism that needs a hypoplastic
    base raises ``TypeError`` for another; ``wall_friction`` raises ``NotImplementedError``.
    """
    return declared(name).model(base_model, **values)


__all__ = ["DECLARED", "MECHANISMS", "REGISTRY", "ExtendedModel", "Form", "Mechanism",
           "declared", "extend", "mechanism_parameters"]
