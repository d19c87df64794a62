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

:data:`REGISTRY` declares every mechanism once, as a :class:`Mechanism`: its model class and
what the diagnosis (``biomassfe.diagnose``) and its benchmark need to know of it: the forms it
is screened in, the parameters a fit frees, the signatures of a mismatch that point to it and
the strengths at which the benchmark hides it. The verdicts, the candidates' forms and free
parameters, the signatures' hints, the benchmark's strengths and labels are all read from here
(``docs/diagnosis.md``, "Adding a mechanism in one file").
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

from ..base import MaterialModel
from .cohesion import Cohesion
from .common import ExtendedModel, describe_parameters
from .creep import Creep
from .particle_compliance import ParticleCompliance
from .rate_dependence import RateDependence
from .small_strain_stiffness import SmallStrainStiffness
from .wall_friction import WallFriction


@dataclass(frozen=True, kw_only=True)
class Form:
    """A discrete shape of a mechanism, screened and refitted as a candidate of its own.

    ``fixed``: values of parameters that are not fitted and make this shape; ``free``: the
    parameters a fit frees in this shape (None: the mechanism's :attr:`Mechanism.free`).
    """

    label: str = ""
    fixed: Mapping[str, float] = field(default_factory=dict)
    free: tuple[str, ...] | None = None


@dataclass(frozen=True, kw_only=True)
class Mechanism:
    """One mechanism: its model class and what the diagnosis and its benchmark know of it.

    ``forms``: the shapes screened as separate candidates (one unlabelled by default).
    ``free``: the parameters a fit frees (None: the first two fittable ones, strength then
    scale; the others keep their defaults, as they shape rather than size the effect and are
    rarely identifiable from element tests). ``hints``: the signature features of a mismatch
    that point to this mechanism (``biomassfe.diagnose.signatures``). ``strengths``: where the
    benchmark hides it, parameter -> ("log" | "lin", low, high): ranges where the effect is
    concealed by a calibration of the base model, not invisible (empty: the benchmark does not
    hide it). ``label``: its short name in the benchmark's tables (default: the name).
    """

    model: type
    forms: tuple[Form, ...] = (Form(),)
    free: tuple[str, ...] | None = None
    hints: tuple[str, ...] = ()
    strengths: Mapping[str, tuple[str, float, float]] = field(default_factory=dict)
    label: str = ""

    @property
    def name(self) -> str:
        return str(self.model.mechanism)

    @property
    def short(self) -> str:
        return self.label or self.name


#: every mechanism, in the order the diagnosis screens them and the benchmark lists them
REGISTRY: tuple[Mechanism, ...] = (
    Mechanism(
        model=Creep,
        # the creep direction decides whether an oedometric hold relaxes the radial stress,
        # which a recording of it shows directly; as a free third parameter it makes the fits
        # too slow for the diagnosis's time budget
        forms=(Form(label="along proportional straining", fixed={"omega": 0.0}),
               Form(label="along the stress", fixed={"omega": 1.0})),
        hints=("creep in holds",),
        strengths={"C_alpha": ("log", 0.008, 0.04), "t_ref": ("log", 5.0, 100.0)}),
    Mechanism(
        model=Cohesion,
        hints=("low-stress strength",),
        strengths={"c_t": ("log", 600.0, 2500.0)}),
    Mechanism(
        model=SmallStrainStiffness,
        # the stiffness after a reversal is either the intergranular strain's (elastic right
        # after the reversal, back to the base after a strain of a few R) or a degradation
        # curve (the whole response, inelastic part included, m_R times stiffer at the
        # reversal, falling with the strain since it), whose shape is fixed: it has no chi
        forms=(Form(label="as intergranular strain", fixed={"law": 0.0}),
               Form(label="as a degradation curve", fixed={"law": 1.0}, free=("m_R", "R"))),
        # the sharpness chi of the intergranular-strain transition decides how quickly the
        # stiffness after a reversal decays (gradually in a soft granulate, late and suddenly
        # in Niemunis & Herle's sands)
        free=("m_R", "R", "chi"),
        hints=("soft unloading",),
        strengths={"m_R": ("lin", 4.0, 8.0), "R": ("log", 2e-4, 1e-3)},
        label="small_strain"),
    Mechanism(
        model=RateDependence,
        hints=("rate effect",),
        strengths={"dphi": ("lin", 8.0, 20.0), "I_0": ("log", 1e-6, 5e-6)},
        label="rate"),
    Mechanism(
        model=ParticleCompliance,
        hints=("early peak",),
        strengths={"compliance_per_Pa": ("log", 5e-7, 2e-6)},
        label="particle"),
    Mechanism(model=WallFriction),
)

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
