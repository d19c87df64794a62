"""What every mechanism shares: the wrapper class, parameter fields, tensor helpers.

A mechanism is a :class:`~constitutive.base.MaterialModel` that holds a *base* model and adds
one piece of physics to it. It meets the whole plugin contract (``initial_state``, ``update``
with the Jaumann correction inside, ``wave_speed``, ``state_variables``), so the solver and the
element lab use it unchanged. Its state is the base model's state plus the mechanism's own
internal variables (names never collide with the base's: a collision raises).

Conventions: SI, Cauchy stress, tension positive, as the base. Strain-like 6-vectors use the
Mandel basis (``xx, yy, zz, sqrt2 xy, sqrt2 yz, sqrt2 xz``) so that the Euclidean norm and dot
product are the tensor norm and double contraction.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from ..base import (
    MaterialModel,
    ParameterError,
    State,
    UpdateResult,
    Variable,
    bound,
    check_finite,
)

I3 = np.eye(3)
SQ2 = math.sqrt(2.0)
_IDX = ((0, 0), (1, 1), (2, 2), (0, 1), (1, 2), (0, 2))
_W6 = np.array([1.0, 1.0, 1.0, SQ2, SQ2, SQ2])
_ROWS = np.array([a for a, _ in _IDX])
_COLS = np.array([b for _, b in _IDX])
#: the Mandel basis as (6, 3, 3) unit tensors
BASIS = np.zeros((6, 3, 3))
for _k, (_a, _b) in enumerate(_IDX):
    BASIS[_k, _a, _b] = BASIS[_k, _b, _a] = 1.0 if _a == _b else 1.0 / SQ2
ONE6 = np.array([1.0, 1.0, 1.0, 0.0, 0.0, 0.0])


def to_mandel(a: np.ndarray) -> np.ndarray:
    """(n, 3, 3) symmetric -> (n, 6) Mandel components."""
    return a[:, _ROWS, _COLS] * _W6


def from_mandel(v: np.ndarray) -> np.ndarray:
    """(n, 6) Mandel components -> (n, 3, 3) symmetric tensors."""
    return np.einsum("nk,kij->nij", v, BASIS)


def mean_pressure(stress: np.ndarray) -> np.ndarray:
    return -np.einsum("nii->n", stress) / 3.0


def kinematic_void_ratio(e0: np.ndarray, D: np.ndarray, dt: float) -> np.ndarray:
    """``1 + e = (1 + e0) exp(tr D dt)``: the void ratio of the total deformation (contract)."""
    return (1.0 + e0) * np.exp(np.einsum("nii->n", D) * dt) - 1.0


# -- parameter fields -----------------------------------------------------------------------
def param(lo: float | None, hi: float | None, *, default: Any, switch_off: float | None = None,
          unit: str = "", doc: str = "", log: bool = False, fit: bool = True,
          fit_lo: float | None = None, fit_hi: float | None = None, lo_open: bool = True,
          hi_open: bool = True):
    """A mechanism parameter: :func:`constitutive.base.bound` plus fitting hints.

    Args:
        lo, hi, lo_open, hi_open, unit, doc, default, switch_off: as :func:`bound`; the default
            of a parameter that switches the mechanism off is its switch-off value.
        log: fit this parameter in log scale.
        fit: False for a parameter a fit should leave at its value (a measured property).
        fit_lo, fit_hi: the range worth searching (positive where ``log``; a switch-off value of
            0 lies outside it: the mechanism is switched off by not using it). Default: the
            bounds.
    """
    f = bound(lo, hi, lo_open=lo_open, hi_open=hi_open, unit=unit, doc=doc, default=default,
              switch_off=switch_off)
    meta = dict(f.metadata)
    meta.update(log=bool(log), fit=bool(fit), fit_lo=lo if fit_lo is None else fit_lo,
                fit_hi=hi if fit_hi is None else fit_hi)
    return dataclasses.field(default=default, metadata=meta)


def describe_parameters(params_cls: type) -> dict[str, dict]:
    """field -> {lo, hi, switch_off, unit, doc, default, log, fit, fit_lo, fit_hi}."""
    out = {}
    for f in dataclasses.fields(params_cls):
        m = f.metadata
        if "lo" not in m:
            continue
        out[f.name] = {"lo": m["lo"], "hi": m["hi"], "lo_open": m["lo_open"],
                       "hi_open": m["hi_open"], "switch_off": m["switch_off"],
                       "unit": m["unit"], "doc": m["doc"], "default": f.default,
                       "log": m.get("log", False), "fit": m.get("fit", True),
                       "fit_lo": m.get("fit_lo", m["lo"]), "fit_hi": m.get("fit_hi", m["hi"])}
    return out


# -- the wrapper ------------------------------------------------------------------------------
class ExtendedModel(MaterialModel):
    """A base model plus one mechanism (see the module docstring).

    Class attributes set by each mechanism: ``mechanism`` (its name), ``Parameters`` (frozen
    dataclass of the extra parameters, defaults = switch-off values), ``applies_to`` (the test
    kinds whose recordings can show it), ``description`` (one plain line), ``requires`` (a base
    model class the mechanism needs, or None for any model).

    Instance attributes: ``base`` (the wrapped model), ``mechanism_params`` (validated
    ``Parameters``), ``extra`` (their values as a dict), ``params`` (the *base* parameters, so
    that everything reading ``model.params.particle_density`` keeps working), ``name``
    (``"<base>+<mechanism>"``).
    """

    mechanism: ClassVar[str] = ""
    applies_to: ClassVar[tuple[str, ...]] = ()
    description: ClassVar[str] = ""
    implemented: ClassVar[bool] = True
    requires: ClassVar[type | None] = None

    def __init__(self, base: MaterialModel, params=None, **values):
        if not isinstance(base, MaterialModel):
            raise TypeError(f"{self.mechanism}: the base must be a constitutive.MaterialModel, "
                            f"got {type(base).__name__}")
        if self.requires is not None and not isinstance(base, self.requires):
            raise TypeError(f"{self.mechanism}: needs a {self.requires.__name__} base model "
                            f"(it evaluates that model's rate equation), got "
                            f"{type(base).__name__} ({base.name!r})")
        if params is None:
            known = [f.name for f in dataclasses.fields(self.Parameters)]
            unknown = [k for k in values if k not in known]
            if unknown:
                raise ParameterError(unknown[0], values[unknown[0]],
                                     f"a parameter of {self.mechanism}: {known}",
                                     f"extension {self.mechanism}")
            params = self.Parameters(**values)
        elif values:
            params = dataclasses.replace(params, **values)
        if not isinstance(params, self.Parameters):
            raise TypeError(f"{self.mechanism}: expected {self.Parameters.__name__}, got "
                            f"{type(params).__name__}")
        self.base = base
        self.mechanism_params = params
        self.params = base.params
        self.extra = {f.name: getattr(params, f.name) for f in dataclasses.fields(params)}
        self.name = f"{base.name}+{self.mechanism}"
        clash = set(self.own_state_variables()) & set(base.state_variables())
        if clash:
            raise ValueError(f"{self.mechanism}: state variables {sorted(clash)} already "
                             f"belong to the base model {base.name!r} (same mechanism twice?)")

    # -- declared state --------------------------------------------------------------------
    def own_state_variables(self) -> dict[str, Variable]:
        """The mechanism's internal variables (name -> :class:`~constitutive.base.Variable`)."""
        return {}

    def _own_initial_state(self, state: State) -> dict[str, np.ndarray]:
        """Initial values of the own variables, given the base's initial state."""
        return {}

    def state_variables(self) -> dict[str, Variable]:
        out = dict(self.base.state_variables())
        out.update(self.own_state_variables())
        return out

    def initial_state(self, n: int, stress, void_ratio) -> State:
        st = self.base.initial_state(n, stress, void_ratio)
        fields = dict(st.fields)
        fields.update(self._own_initial_state(st))
        return State(**fields)

    # -- contract ----------------------------------------------------------------------------
    def update(self, state: State, D: np.ndarray, W: np.ndarray, dt: float) -> UpdateResult:
        raise NotImplementedError

    def wave_speed(self, state: State) -> np.ndarray:
        # every mechanism here softens the skeleton or leaves it alone unless it says otherwise
        return self.base.wave_speed(state)

    def _base_update(self, state: State, D, W, dt: float) -> UpdateResult:
        return self.base.update(state, D, W, dt)

    # -- the base's switches -----------------------------------------------------------------
    @property
    def densest_limit(self) -> bool:
        """The base's densest-state limit (``Hypoplastic.densest_limit``, ``DPMuI``'s), which
        a flow of a loose charge switches on: a mechanism on top does not take it away."""
        return bool(getattr(self.base, "densest_limit", False))

    @densest_limit.setter
    def densest_limit(self, on: bool) -> None:
        if hasattr(self.base, "densest_limit"):
            self.base.densest_limit = bool(on)

    def _check(self, state: State) -> None:
        check_finite(self.name, state)

    def __repr__(self) -> str:
        vals = ", ".join(f"{k}={v!r}" for k, v in self.extra.items())
        return f"{type(self).__name__}({self.base!r}, {vals})"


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
    ``order``: its place in the order the diagnosis screens and the benchmark lists the
    mechanisms (ascending; two mechanisms may not share one).
    """

    model: type
    order: int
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


def check_shapes(state: State, D, W) -> tuple[np.ndarray, np.ndarray]:
    D = np.ascontiguousarray(D, dtype=float)
    W = np.ascontiguousarray(W, dtype=float)
    if D.shape != state.stress.shape or W.shape != state.stress.shape:
        raise ValueError(f"D {D.shape} and W {W.shape} must match stress {state.stress.shape}")
    return D, W


# -- the base model's rate equation, read off its update -----------------------------------
def rate_tangent(base: MaterialModel, state: State, delta: float = 1e-7
                 ) -> tuple[np.ndarray, np.ndarray]:
    """``L`` (n, 6, 6) and ``N`` (n, 6), Mandel, with ``sigma_rate = L : D + N |D|``.

    Read off the base model's own ``update`` (one vectorised call on 12 copies of every
    point): for a unit strain direction ``E``, the response to ``+E`` and ``-E`` over a tiny
    increment ``delta`` gives ``L : E = (r(E) - r(-E)) / 2`` and ``N = (r(E) + r(-E)) / 2``
    (the ``N |D|`` term is even in ``D``). For a hypoplastic base this is exactly its rate
    equation (Table 2.1); for an elastoplastic base it is the tangent of the current branch
    (``N = 0`` inside the yield surface). No spin (``W = 0``). ``N`` is the mean over the six
    directions.
    """
    n = state.n
    rep = np.repeat(np.arange(n), 12)
    trial = state.take(rep)
    dirs = np.concatenate([BASIS[:, None], -BASIS[:, None]], axis=1).reshape(12, 3, 3)
    D = np.broadcast_to(dirs * delta, (n, 12, 3, 3)).reshape(12 * n, 3, 3).copy()
    base.update(trial, D, np.zeros_like(D), 1.0)
    r = to_mandel(trial.stress - state.stress[rep]).reshape(n, 6, 2, 6) / delta
    L = np.swapaxes(0.5 * (r[:, :, 0] - r[:, :, 1]), 1, 2)  # [point, component, direction]
    N = 0.5 * (r[:, :, 0] + r[:, :, 1]).mean(axis=1)
    return L, N
