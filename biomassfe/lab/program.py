"""The element lab's loading vocabulary: what one material point is put through.

Frame
-----
Components are numbered in a fixed *control frame*: ``x`` is the axial direction of oedometer,
isotropic and triaxial tests and the normal direction of simple shear; ``y`` is the radial
direction (and the shear direction of simple shear); ``z`` the second radial (out-of-plane)
direction. The six independent components of the rate of deformation ``D`` are ordered
``xx, yy, zz, xy, yz, xz`` (:data:`COMPONENTS`).

Controls
--------
Each stage of a program (:class:`LoadStage`) prescribes, for every component, either a
*strain* path or a *stress* path (mixed control, :class:`Control`). Strain paths are in
nominal strain: for a normal component ``H_ii = F_ii - 1`` and for a shear component the
engineering shear ``F_ab + F_ba``, with ``F`` the deformation gradient from the start of the
program (tension positive, like the model). Stress paths are Cauchy stress components, Pa,
tension positive. A stage may end early on a :class:`Stop`.

A :class:`Program` chains stages from an initial state and says which recording it writes
(test, control line, columns); it may run in a rotated and rotating frame (``frame``,
``frame_spin``). :func:`biomassfe.lab.driver.run_element` runs it and returns a
:class:`History`; :mod:`biomassfe.lab.output` turns that into a recording.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np

COMPONENTS = ("xx", "yy", "zz", "xy", "yz", "xz")
#: the position of each of :data:`COMPONENTS` in a flattened 3x3 tensor
FLAT_POSITION = np.array([0, 4, 8, 1, 5, 2])

#: default initial isotropic pressure, Pa: the model has no stiffness at zero stress, so a
#: program cannot start there
P0_DEFAULT = 10.0


class ProgramError(ValueError):
    """An invalid loading program; the message names the argument, value and allowed range."""


@dataclass(frozen=True)
class Control:
    """How one component is driven during a stage.

    ``kind`` is ``"strain"`` (nominal strain component, see the module docstring) or
    ``"stress"`` (Cauchy, Pa, tension positive). Exactly one of ``target`` (value at the end of
    the stage, reached linearly in time from the value at the start) and ``rate`` (per second)
    is given.
    """

    kind: str
    target: float | None = None
    rate: float | None = None

    def __post_init__(self):
        if self.kind not in ("strain", "stress"):
            raise ProgramError(f"Control.kind = {self.kind!r} is invalid; allowed: "
                               "'strain' or 'stress'")
        if (self.target is None) == (self.rate is None):
            raise ProgramError("Control: give exactly one of target and rate")
        for name in ("target", "rate"):
            v = getattr(self, name)
            if v is not None and not math.isfinite(v):
                raise ProgramError(f"Control.{name} = {v!r} is invalid; allowed: a finite number")


def strain(target: float | None = None, *, rate: float | None = None) -> Control:
    """Strain control: nominal strain ``target`` at the stage end, or a ``rate`` in 1/s."""
    return Control("strain", target, rate)


def stress(target: float | None = None, *, rate: float | None = None) -> Control:
    """Stress control: ``target`` in Pa (tension positive) at the stage end, or Pa/s."""
    return Control("stress", target, rate)


#: strain component held where it is / stress component held at its stage-start value
FIXED = strain(rate=0.0)
HELD = stress(rate=0.0)


@dataclass(frozen=True)
class Stop:
    """End a stage early when a quantity reaches ``value``.

    ``components`` (a name or a tuple of names from :data:`COMPONENTS`) are either all strain
    controlled in the stage, and then their *stress* is watched (Pa, tension positive), or all
    stress controlled, and then their nominal *strain* is watched. The crossing is detected on
    the first component; the last step is then solved again with these components switched to
    the other kind of control and set to ``value``, so the stage ends on it exactly.
    """

    components: tuple[str, ...] | str
    value: float

    def __post_init__(self):
        comps = (self.components,) if isinstance(self.components, str) else tuple(
            self.components)
        for c in comps:
            if c not in COMPONENTS:
                raise ProgramError(f"Stop: component {c!r} is not one of {COMPONENTS}")
        if not comps:
            raise ProgramError("Stop: give at least one component")
        if not math.isfinite(self.value):
            raise ProgramError(f"Stop.value = {self.value!r} is invalid; allowed: a finite "
                               "number")
        object.__setattr__(self, "components", comps)


@dataclass(frozen=True, eq=False, kw_only=True)
class LoadStage:
    """One stage of a loading program.

    Attributes:
        duration_s: length of the stage (s); with ``stop``, the longest it may last.
        controls: one :class:`Control` per component of :data:`COMPONENTS`.
        row_fractions: increasing fractions of the duration at which rows are written (the
            last is 1). Between two rows the stage takes ``substeps`` equal steps.
        substeps: driver steps per row interval (one number, or one per row).
        shear_spin: ``"xy"`` for simple shear (``L_xy = 0``, ``L_yx = 2 D_xy``), else None.
        stop: optional :class:`Stop`.
        record: write this stage's rows into the recording.
        zero_strain: measure strains from the start of this stage (``F`` reset to ``I``).
        table: optional ``(rows, 6)`` targets at each row (then ``controls`` only give the
            kinds): a piecewise-linear path, used by :func:`~biomassfe.lab.replay.replay`.
        name: for messages.
    """

    duration_s: float
    controls: tuple[Control, ...]
    row_fractions: tuple[float, ...] = (1.0,)
    substeps: int | tuple[int, ...] = 1
    shear_spin: str | None = None
    stop: Stop | None = None
    record: bool = True
    zero_strain: bool = False
    table: np.ndarray | None = None
    name: str = ""

    def __post_init__(self):
        where = f"stage {self.name!r}: " if self.name else "stage: "
        if not (math.isfinite(self.duration_s) and self.duration_s > 0):
            raise ProgramError(f"{where}duration_s = {self.duration_s!r} is invalid; allowed: "
                               "(0, inf) s")
        if len(self.controls) != 6 or not all(isinstance(c, Control) for c in self.controls):
            raise ProgramError(f"{where}controls must be 6 Control objects ({COMPONENTS})")
        f = np.asarray(self.row_fractions, dtype=float)
        if f.ndim != 1 or len(f) == 0 or f[-1] != 1.0 or (np.diff(f) <= 0).any() or f[0] <= 0:
            raise ProgramError(f"{where}row_fractions must increase within (0, 1] and end at 1")
        sub = self.substeps
        if isinstance(sub, (int, np.integer)):
            ok = sub >= 1
        else:
            sub = tuple(int(x) for x in sub)
            ok = len(sub) == len(f) and min(sub) >= 1
            object.__setattr__(self, "substeps", sub)
        if not ok:
            raise ProgramError(f"{where}substeps = {self.substeps!r} is invalid; allowed: an "
                               "integer >= 1, or one per row")
        if self.shear_spin not in (None, "xy"):
            raise ProgramError(f"{where}shear_spin = {self.shear_spin!r} is invalid; allowed: "
                               "None or 'xy'")
        if self.stop is not None:
            kinds = {self.controls[COMPONENTS.index(c)].kind for c in self.stop.components}
            if len(kinds) != 1:
                raise ProgramError(f"{where}the stop components {self.stop.components} must be "
                                   "all strain controlled or all stress controlled")
        if self.table is not None:
            t = np.asarray(self.table, dtype=float)
            if t.shape != (len(f), 6) or not np.isfinite(t).all():
                raise ProgramError(f"{where}table must be finite with shape ({len(f)}, 6)")


def make_stage(duration_s: float, *, rows: int | Iterable[float] = 1,
               substeps: int | Iterable[int] = 1,
               shear_spin: str | None = None, stop: Stop | None = None, record: bool = True,
               zero_strain: bool = False, name: str = "", **controls: Control) -> LoadStage:
    """A :class:`LoadStage` from keyword controls (``xx=stress(-1e5), yy=FIXED, ...``).

    Components not named are :data:`FIXED` (strain held). ``rows`` is a number of equally
    spaced rows or the row fractions themselves.
    """
    for k in controls:
        if k not in COMPONENTS:
            raise ProgramError(f"unknown component {k!r}; allowed: {COMPONENTS}")
    ctrl = tuple(controls.get(c, FIXED) for c in COMPONENTS)
    if isinstance(rows, (int, np.integer)):
        if rows < 1:
            raise ProgramError(f"rows = {rows!r} is invalid; allowed: an integer >= 1")
        fr = tuple(float(x) for x in np.arange(1, rows + 1) / rows)
    else:
        fr = tuple(float(x) for x in rows)
    subs = int(substeps) if isinstance(substeps, (int, np.integer)) else tuple(substeps)
    return LoadStage(duration_s=float(duration_s), controls=ctrl, row_fractions=fr,
                     substeps=subs, shear_spin=shear_spin, stop=stop, record=record,
                     zero_strain=zero_strain, name=name)


@dataclass(frozen=True, eq=False, kw_only=True)
class Program:
    """A loading program for one material point.

    Attributes:
        test: the recording's test name (``oedometer``, ``triaxial``, ...).
        stages: the stages, run in order.
        e0: initial void ratio.
        p0: initial mean pressure, Pa, compression positive.
        K0: initial ratio of lateral (y, z) to axial (x) stress.
        control: the ``# control:`` line written into the recording.
        stage_controls: instead of ``control``, one control line per recorded stage (in
            order): the recording then has a ``stage`` column numbering the recorded stages
            from 1 and a ``# control[k]:`` line for each.
        meta: further header keys (``cell_pressure_Pa``, ...).
        columns: recording columns (default: all of the test's,
            :data:`~biomassfe.recordings.TEST_COLUMNS`).
        initial_stress: full initial Cauchy stress in the control frame (tension positive,
            overrides ``p0``/``K0``).
        frame, frame_spin: rotation ``R`` and spin ``Omega`` of the control frame.
        name: a short label.
        denoised: a replay's program only: ``(column, stage number or None,
            DenoisedPath)`` for every driving channel it denoised
            (:mod:`biomassfe.lab.denoise`).
    """

    test: str
    stages: tuple[LoadStage, ...]
    e0: float
    p0: float = P0_DEFAULT
    K0: float = 1.0
    control: str = ""
    meta: dict = field(default_factory=dict)
    columns: tuple[str, ...] | None = None
    initial_stress: np.ndarray | None = None
    frame: np.ndarray | None = None
    frame_spin: np.ndarray | None = None
    name: str = ""
    stage_controls: tuple[str, ...] = ()
    denoised: tuple = ()

    def __post_init__(self):
        if not (math.isfinite(self.e0) and self.e0 > 0):
            raise ProgramError(f"e0 = {self.e0!r} is invalid; allowed: (0, inf)")
        if not (math.isfinite(self.p0) and self.p0 > 0):
            raise ProgramError(f"p0 = {self.p0!r} Pa is invalid; allowed: (0, inf) Pa")
        if not (math.isfinite(self.K0) and self.K0 > 0):
            raise ProgramError(f"K0 = {self.K0!r} is invalid; allowed: (0, inf)")
        if not self.stages:
            raise ProgramError("a program needs at least one stage")
        if not any(s.record for s in self.stages):
            raise ProgramError("a program needs at least one recorded stage")
        if self.stage_controls:
            recorded = sum(1 for s in self.stages if s.record)
            if len(self.stage_controls) != recorded:
                raise ProgramError(f"stage_controls has {len(self.stage_controls)} lines for "
                                   f"{recorded} recorded stages; allowed: one per recorded "
                                   "stage")
            if self.control:
                raise ProgramError("give control or stage_controls, not both")
        if self.frame is not None:
            R = np.asarray(self.frame, dtype=float)
            if R.shape != (3, 3) or not np.allclose(R @ R.T, np.eye(3), atol=1e-10) or \
                    np.linalg.det(R) < 0:
                raise ProgramError("frame must be a 3x3 rotation matrix (R R^T = I, det R = 1)")
        if self.frame_spin is not None:
            O = np.asarray(self.frame_spin, dtype=float)
            if O.shape != (3, 3) or not np.allclose(O, -O.T, atol=0.0):
                raise ProgramError("frame_spin must be a skew 3x3 matrix (1/s)")

    def initial_local_stress(self) -> np.ndarray:
        """The initial Cauchy stress in the control frame (tension positive)."""
        if self.initial_stress is not None:
            return np.array(self.initial_stress, dtype=float)
        sa = 3.0 * self.p0 / (1.0 + 2.0 * self.K0)
        return -np.diag([sa, self.K0 * sa, self.K0 * sa])

    @property
    def duration_s(self) -> float:
        return float(sum(s.duration_s for s in self.stages))


@dataclass(eq=False, kw_only=True)
class History:
    """Rows written by :func:`~biomassfe.lab.driver.run_element` (control frame, tension positive).

    ``stress`` and ``F`` are in the control frame; ``stress_global`` is what the model holds.
    ``time`` starts at 0 at the first recorded row. ``state`` is the final model state (one
    point).
    """

    time: np.ndarray
    stress: np.ndarray
    stress_global: np.ndarray
    F: np.ndarray
    void_ratio: np.ndarray
    stage: np.ndarray
    state: object
