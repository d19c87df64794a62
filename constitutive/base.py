"""The plugin contract shared by every constitutive model.

A model is a small object registered under a name. It holds validated parameters (a frozen
dataclass) and works on arrays of N material points at once:

* ``state_variables()`` declares every state array: its trailing shape and how a remesh
  carries it to a new mesh (:class:`Variable`),
* ``initial_state(n, stress, void_ratio)`` returns a :class:`State` of arrays,
* ``update(state, D, W, dt)`` advances the state in place over one step, given the rate of
  deformation ``D`` and spin ``W`` (both ``(n, 3, 3)``, 1/s), and returns an
  :class:`UpdateResult` (what the update has to report besides the new state); the objective
  (Jaumann) correction lives inside ``update``; a point whose state cannot be continued raises
  :class:`UpdateError` naming it,
* ``wave_speed(state)`` returns ``(n,)`` in m/s for the stable time step.

Conventions (all models): SI units, Cauchy stress, tension positive. The void ratio evolves
with the volumetric rate of deformation, ``de/dt = (1 + e) tr D``, in every model, so the bulk
density ``rho_p / (1 + e)`` is always available.

Where a model sits among the packages, and how to add one: ``docs/architecture.md``.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import Any, ClassVar

import numpy as np

I3 = np.eye(3)


class ParameterError(ValueError):
    """An invalid material parameter; the message names the field, the value and the range."""

    def __init__(self, field: str, value: Any, allowed: str, model: str = ""):
        self.field = field
        self.value = value
        self.allowed = allowed
        where = f"{model}: " if model else ""
        super().__init__(f"{where}parameter '{field}' = {value!r} is invalid; allowed: {allowed}")


def bound(lo: float | None = None, hi: float | None = None, *, lo_open: bool = True,
          hi_open: bool = True, unit: str = "", doc: str = "", default: Any = dataclasses.MISSING,
          switch_off: float | None = None):
    """A dataclass field with an allowed range, checked by :func:`check_bounds`.

    ``switch_off`` is the value at which an extension parameter turns its mechanism off.
    """
    meta = {"lo": lo, "hi": hi, "lo_open": lo_open, "hi_open": hi_open, "unit": unit,
            "doc": doc, "switch_off": switch_off}
    return dataclasses.field(default=default, metadata=meta)


def describe_range(meta: dict) -> str:
    lo, hi = meta.get("lo"), meta.get("hi")
    unit = f" {meta['unit']}" if meta.get("unit") else ""
    left = "(" if meta.get("lo_open", True) else "["
    right = ")" if meta.get("hi_open", True) else "]"
    lo_s = "-inf" if lo is None else f"{lo:g}"
    hi_s = "inf" if hi is None else f"{hi:g}"
    return f"{left}{lo_s}, {hi_s}{right}{unit}"


def check_bounds(params: Any, model: str = "") -> None:
    """Raise :class:`ParameterError` for the first field of ``params`` outside its range."""
    for f in dataclasses.fields(params):
        meta = f.metadata
        if "lo" not in meta:
            continue
        value = getattr(params, f.name)
        try:
            v = float(value)
        except (TypeError, ValueError):
            raise ParameterError(f.name, value, "a real number " + describe_range(meta),
                                 model) from None
        if not math.isfinite(v):
            raise ParameterError(f.name, value, "a finite number " + describe_range(meta), model)
        lo, hi = meta["lo"], meta["hi"]
        bad = False
        if lo is not None:
            bad |= v <= lo if meta["lo_open"] else v < lo
        if hi is not None:
            bad |= v >= hi if meta["hi_open"] else v > hi
        if bad:
            raise ParameterError(f.name, value, describe_range(meta), model)


def parameter_bounds(params_cls: type) -> dict[str, tuple[float | None, float | None]]:
    """The allowed range of each bounded field of a parameter dataclass (for fitting)."""
    out = {}
    for f in dataclasses.fields(params_cls):
        if "lo" in f.metadata:
            out[f.name] = (f.metadata["lo"], f.metadata["hi"])
    return out


#: how a remesh carries a state array to the new mesh (:attr:`Variable.transfer`):
#: the volume-weighted mean of the old points a new point overlaps (stresses, internal variables)
MEAN = "mean"
#: the weighted majority of a flag (grains out of contact)
MAJORITY = "majority"
#: the void ratio: its solid fraction ``1 / (1 + e)`` is averaged, which keeps the mass
SOLID_FRACTION = "solid_fraction"
#: zero on the new mesh: a diagnostic counter of the last update, which the next one rewrites
RESET = "reset"
TRANSFERS = (MEAN, MAJORITY, SOLID_FRACTION, RESET)


@dataclasses.dataclass(frozen=True)
class Variable:
    """One declared state array: its trailing shape (the point index comes first) and how a
    remesh carries it to the new mesh (one of :data:`TRANSFERS`)."""

    shape: tuple[int, ...] = ()
    transfer: str = MEAN

    def __post_init__(self):
        if self.transfer not in TRANSFERS:
            raise ValueError(f"Variable.transfer = {self.transfer!r}; allowed: {TRANSFERS}")


#: the two arrays every model holds
STRESS_AND_VOID_RATIO = {"stress": Variable((3, 3)), "void_ratio": Variable((), SOLID_FRACTION)}


@dataclasses.dataclass(frozen=True)
class UpdateResult:
    """What one ``update`` reports besides the new state.

    Attributes:
        unconverged: how often the local iteration or substepping stopped at its limit without
            meeting its tolerance (0: every point met it). Such a state is usable but less
            accurate than asked for; the element lab refuses the step.
    """

    unconverged: int = 0


#: the result of an update with nothing to report
CONVERGED = UpdateResult()


class PointError(Exception):
    """An update that failed at one point; ``point`` is its index in the state (a solver
    names the cell from it)."""

    def __init__(self, message: str, point: int):
        super().__init__(message)
        self.point = int(point)


class UpdateError(PointError, FloatingPointError):
    """An update could not continue the state of a point (not finite, void ratio <= 0)."""


class State:
    """Arrays describing N material points; every array has the point index first.

    Fields are reached as attributes (``state.stress``, ``state.void_ratio``). Models declare
    their fields (``Model.state_variables()``, :class:`Variable`) so a solver can allocate,
    write out and transfer them generically on remeshing.
    """

    __slots__ = ("fields",)

    def __init__(self, **fields: np.ndarray):
        object.__setattr__(self, "fields", {k: np.asarray(v) for k, v in fields.items()})

    def __getattr__(self, name: str) -> np.ndarray:
        try:
            return self.fields[name]
        except KeyError:
            raise AttributeError(name) from None

    def __setattr__(self, name: str, value: np.ndarray) -> None:
        self.fields[name][...] = value

    @property
    def n(self) -> int:
        return int(self.fields["stress"].shape[0])

    def names(self) -> list[str]:
        return list(self.fields)

    def copy(self) -> State:
        return State(**{k: v.copy() for k, v in self.fields.items()})

    def take(self, index) -> State:
        """A new state holding the points ``index`` (an index array or a boolean mask)."""
        return State(**{k: v[index].copy() for k, v in self.fields.items()})

    def put(self, index, other: State) -> None:
        """Overwrite points ``index`` with the points of ``other``."""
        for k, v in self.fields.items():
            v[index] = other.fields[k]

    def assign(self, other: State) -> None:
        """Copy every array of ``other`` into this state (same sizes)."""
        for k, v in self.fields.items():
            v[...] = other.fields[k]

    def __repr__(self) -> str:
        shapes = ", ".join(f"{k}{tuple(v.shape)}" for k, v in self.fields.items())
        return f"State({shapes})"


def as_points(a, n: int, tail: tuple[int, ...], name: str) -> np.ndarray:
    """Broadcast ``a`` to ``(n, *tail)`` float64, with a clear error on a shape mismatch."""
    arr = np.asarray(a, dtype=float)
    try:
        return np.ascontiguousarray(np.broadcast_to(arr, (n, *tail)), dtype=float).copy()
    except ValueError:
        raise ValueError(f"{name}: shape {arr.shape} cannot be broadcast to {(n, *tail)}") from None


class MaterialModel:
    """Common behaviour of all models; concrete models set ``name`` and ``Parameters``.

    Subclasses implement ``update`` and ``wave_speed`` and may add internal variables by
    overriding ``state_variables`` and ``_extra_state``.
    """

    name: ClassVar[str] = ""
    Parameters: ClassVar[type] = object

    def __init__(self, params=None, **overrides):
        if params is None:
            params = self.Parameters(**overrides)
        elif overrides:
            params = dataclasses.replace(params, **overrides)
        if not isinstance(params, self.Parameters):
            raise TypeError(f"{self.name}: expected {self.Parameters.__name__}, got {type(params)}")
        self.params = params

    # -- declared state ------------------------------------------------------------------
    def state_variables(self) -> dict[str, Variable]:
        """Name -> :class:`Variable` (trailing shape, transfer) of every state array."""
        return dict(STRESS_AND_VOID_RATIO)

    def _extra_state(self, n: int) -> dict[str, np.ndarray]:
        return {}

    def initial_state(self, n: int, stress, void_ratio) -> State:
        """A state of ``n`` points with the given Cauchy stress (Pa, tension positive)."""
        s = as_points(stress, n, (3, 3), "stress")
        if not np.allclose(s, np.swapaxes(s, 1, 2), rtol=1e-12, atol=1e-9 * (1 + np.abs(s).max())):
            raise ValueError("stress: the initial stress must be symmetric")
        e = as_points(void_ratio, n, (), "void_ratio")
        if np.any(e <= 0):
            raise ParameterError("void_ratio", float(e.min()), "(0, inf)", self.name)
        fields = {"stress": s, "void_ratio": e}
        fields.update(self._extra_state(n))
        return State(**fields)

    def carried_stress(self, state: State) -> np.ndarray:
        """The stress that carries load (what a solver's internal forces use), ``(n, 3, 3)``.

        The state's stress, except at points the model marks as out of contact (a boolean
        ``detached`` state array): grains out of contact carry no load, whatever regularising
        stress the model keeps there for its own update (the hypoplastic model keeps an
        isotropic floor ``-p_floor I``, which in the forces would act like a gas pressure and
        inflate free-falling material without bound)."""
        det = state.fields.get("detached")
        if det is None or not det.any():
            return state.stress
        return np.where(det.astype(bool)[:, None, None], 0.0, state.stress)

    def bulk_density(self, state: State) -> np.ndarray:
        """Bulk (dry) density rho_p / (1 + e) in kg/m3."""
        return self.params.particle_density / (1.0 + state.void_ratio)

    def update(self, state: State, D: np.ndarray, W: np.ndarray, dt: float) -> UpdateResult:
        raise NotImplementedError

    def wave_speed(self, state: State) -> np.ndarray:
        raise NotImplementedError

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.params})"


# -- registry ------------------------------------------------------------------------------
_REGISTRY: dict[str, Callable[..., MaterialModel]] = {}


def register(name: str):
    """Class decorator: make a model available as ``constitutive.get(name)``."""

    def deco(cls):
        if name in _REGISTRY and _REGISTRY[name] is not cls:
            raise KeyError(f"a constitutive model named {name!r} is already registered")
        cls.name = name
        _REGISTRY[name] = cls
        return cls

    return deco


def get(name: str, params=None, **overrides) -> MaterialModel:
    """Build the model registered as ``name``.

    ``params`` may be a parameter dataclass, the name of a parameter set (see
    :func:`constitutive.parameter_sets`) or ``None`` for the model's defaults.
    """
    try:
        cls = _REGISTRY[name]
    except KeyError:
        raise KeyError(f"unknown constitutive model {name!r}; available: {available()}") from None
    if isinstance(params, str):
        from .parametersets import load

        params = load(params, model=name)
    return cls(params, **overrides)


def model_class(name: str) -> type:
    """The class registered as ``name`` (its ``Parameters`` give the fitting bounds)."""
    try:
        return _REGISTRY[name]
    except KeyError:
        raise KeyError(f"unknown constitutive model {name!r}; available: {available()}") from None


def available() -> list[str]:
    return sorted(_REGISTRY)


# -- tensor helpers (vectorised over the leading point index) -------------------------------
def trace(a: np.ndarray) -> np.ndarray:
    return np.einsum("nii->n", a)


def ddot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.einsum("nij,nij->n", a, b)


def deviator(a: np.ndarray) -> np.ndarray:
    return a - trace(a)[:, None, None] / 3.0 * I3


def sym(a: np.ndarray) -> np.ndarray:
    return 0.5 * (a + np.swapaxes(a, 1, 2))


def mean_pressure(stress: np.ndarray) -> np.ndarray:
    """p = -tr(sigma)/3, positive in compression (Pa)."""
    return -trace(stress) / 3.0


def von_mises_q(stress: np.ndarray) -> np.ndarray:
    """q = sqrt(3/2) |s| (Pa)."""
    s = deviator(stress)
    return np.sqrt(1.5 * ddot(s, s))


def check_finite(model: str, state: State) -> None:
    """Raise :class:`UpdateError` naming the first point whose state is not finite."""
    for k, v in state.fields.items():
        # the whole field first (called after every update: one point's update costs
        # microseconds); the point only when it fails
        if v.dtype.kind != "f" or np.isfinite(v).all():
            continue
        bad = ~np.isfinite(v.reshape(v.shape[0], -1)).all(axis=1)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise UpdateError(f"{model}: non-finite {k} at point {i} after update", i)
