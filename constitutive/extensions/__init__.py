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

=========================  =======================================================  ===========
mechanism                  physics (parameters; switch-off)                         base
=========================  =======================================================  ===========
``creep``                  log-time secondary compression / relaxation, viscous     any
                           strain in series (C_alpha = 0; t_ref)
``cohesion``               capillary bonding: the base on sigma - c_t I (c_t = 0)   any
``small_strain_stiffness`` intergranular strain, Niemunis & Herle 1997 (m_R = 1;    hypoplastic
                           R, beta_r, chi), or with law = 1 a degradation curve of
                           the whole response with the strain since a reversal
``rate_dependence``        phi_c(I) = phi_c + dphi I/(I_0 + I) (dphi = 0; I_0, d)   hypoplastic
``particle_compliance``    elastic particles in series, 1/K_p (0 = rigid; nu_p)     any
``wall_friction``          reserved for hopper recordings, no implementation        --
=========================  =======================================================  ===========

See each module's docstring for the equations.
"""

from __future__ import annotations

from ..base import MaterialModel
from .cohesion import Cohesion
from .common import ExtendedModel, describe_parameters
from .creep import Creep
from .particle_compliance import ParticleCompliance
from .rate_dependence import RateDependence
from .small_strain_stiffness import SmallStrainStiffness
from .wall_friction import WallFriction

#: mechanism name -> class (``.Parameters``, ``.applies_to``, ``.description``, ``.implemented``)
MECHANISMS: dict[str, type] = {
    cls.mechanism: cls
    for cls in (Creep, Cohesion, SmallStrainStiffness, RateDependence, ParticleCompliance,
                WallFriction)
}


def _mechanism(name: str) -> type:
    try:
        return MECHANISMS[name]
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
    return describe_parameters(_mechanism(name).Parameters)


def extend(base_model: MaterialModel, name: str, **values) -> MaterialModel:
    """``base_model`` with mechanism ``name``; parameters not given take their defaults (the
    switch-off values for the switching parameters).

    The result has ``.base``, ``.mechanism`` (the name), ``.extra`` (dict of the mechanism's
    parameter values) and ``.mechanism_params``. Invalid values raise
    :class:`~constitutive.ParameterError` naming the field; a mechanism that needs a hypoplastic
    base raises ``TypeError`` for another; ``wall_friction`` raises ``NotImplementedError``.
    """
    return _mechanism(name)(base_model, **values)


__all__ = ["MECHANISMS", "ExtendedModel", "extend", "mechanism_parameters"]
