"""Element lab: one material point under mixed stress/strain control.

The same model object the solver uses (a :class:`constitutive.MaterialModel`) is driven through a
homogeneous loading program, one point at a time: the element lab holds no
second copy of the physics.

Frame and kinematics
--------------------
Components are numbered in a fixed *control frame*: ``x`` is the axial direction of oedometer,
isotropic and triaxial tests and the normal direction of simple shear; ``y`` is the radial
direction (and the shear direction of simple shear); ``z`` the second radial (out-of-plane)
direction. The six independent components of the rate of deformation ``D`` are ordered
``xx, yy, zz, xy, yz, xz`` (:data:`COMPONENTS`).

Each stage of a program prescribes, for every component, either a *strain* path or a *stress*
path (mixed control, :class:`Control`). Strain paths are in nominal strain: for a normal
component ``H_ii = F_ii - 1`` and for a shear component the engineering shear ``F_ab + F_ba``,
with ``F`` the deformation gradient from the start of the program (tension positive, like the
model). Stress paths are Cauchy stress components, Pa, tension positive. Inside a step the
strain-controlled rates of deformation follow from the nominal targets
(``D_ii dt = ln((1 + H_ii) / F_ii)``); the stress-controlled ones are unknowns found by Newton
iteration with a finite-difference Jacobian. All points of one Newton iteration (the current
guess and one perturbed copy per unknown) go through the model in a *single* vectorised
``update`` call, so a step costs about two model calls.

Spin is zero except in simple shear, where the velocity gradient is ``L = gamma_dot e_y (x) e_x``
(velocity along ``y`` varying along ``x``, ``L_xy = 0``): ``D_xy = L_yx / 2`` and
``W = skew L`` (``W_yx = -W_xy = D_xy``). The model applies the Jaumann correction with this
``W`` (the plugin contract). It is the same simple shear as ``L = gamma_dot e_x (x) e_y`` with the
axes relabelled so that ``x`` is always the loaded direction. With the spin, the prescribed shear
follows ``dF_yx = L_yx F_xx dt`` exactly for the stretch of the normal direction in the step.

A program may also run in a rotated (and rotating) frame: ``Program.frame`` ``R`` and
``Program.frame_spin`` ``Omega`` (global, skew, 1/s) give ``Q(t) = expm(Omega t) R``; the model then
sees ``Q D Q^T`` and ``Q W Q^T + Omega`` and the controls apply to ``Q^T sigma Q``. An objective
model must give the same local response (``tests/lab/test_element_driver.py``).

Convergence is asserted at every step: a Newton iteration that does not meet the stress
tolerance is retried on halved steps and then raises :class:`ConvergenceError` naming the stage,
step and time. Non-finite stresses raise too.

Output: :func:`simulate` returns a :class:`History` (tensors, tension positive);
:func:`run_program` converts it into a :class:`~biomassfe.recordings.Recording` (compression
positive, the DESIGN columns of the test) and :func:`replay` re-runs a recording's loading
program from its ``# control:`` line, or stage by stage from its ``# control[k]:`` lines.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np

from biomassfe.recordings import (
    SIGN,
    STAGE_COLUMN,
    TEST_COLUMNS,
    Recording,
    RecordingError,
    validate,
)

COMPONENTS = ("xx", "yy", "zz", "xy", "yz", "xz")
_PAIRS = ((0, 0), (1, 1), (2, 2), (0, 1), (1, 2), (0, 2))
# flat 3x3 index -> component index (symmetric tensors)
_MAP9 = np.array([0, 3, 5, 3, 1, 4, 5, 4, 2])
_DIAG9 = np.array([0, 4, 8])
_FLAT = np.array([0, 4, 8, 1, 5, 2])  # component -> one flat 3x3 position
_I3 = np.eye(3)

#: default initial isotropic pressure, Pa (thesis sec. 2.2.2: the model cannot start at zero)
P0_DEFAULT = 10.0


class ConvergenceError(RuntimeError):
    """The mixed-control Newton iteration (or the model) failed at a step.

    ``t``: the program time of the failed step's end, s (None where unknown); ``row``: in a
    replay, the recording's row (0-based) being driven towards when it failed.
    """

    def __init__(self, message: str, *, t: float | None = None, row: int | None = None):
        super().__init__(message)
        self.t = t
        self.row = row


class ProgramError(ValueError):
    """An invalid loading program; the message names the argument, value and allowed range."""


# -- programs -----------------------------------------------------------------------------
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


@dataclass(frozen=True, eq=False)
class Stage:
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
            kinds): a piecewise-linear path, used by :func:`replay`.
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

    @property
    def n_steps(self) -> int:
        if isinstance(self.substeps, tuple):
            return sum(self.substeps)
        return len(self.row_fractions) * self.substeps


def make_stage(duration_s: float, *, rows: int | Iterable[float] = 1,
               substeps: int | Iterable[int] = 1,
               shear_spin: str | None = None, stop: Stop | None = None, record: bool = True,
               zero_strain: bool = False, name: str = "", **controls: Control) -> Stage:
    """A :class:`Stage` from keyword controls (``xx=stress(-1e5), yy=FIXED, ...``).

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
    return Stage(float(duration_s), ctrl, fr, subs, shear_spin, stop, record,
                 zero_strain, None, name)


@dataclass(frozen=True, eq=False)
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
        columns: recording columns (default: all of the test's, :data:`TEST_COLUMNS`).
        initial_stress: full initial Cauchy stress in the control frame (tension positive,
            overrides ``p0``/``K0``).
        frame, frame_spin: rotation ``R`` and spin ``Omega`` of the control frame.
        name: a short label.
        denoised: a replay's program only: ``(column, stage number or None,
            DenoisedPath)`` for every driving channel it denoised
            (:mod:`biomassfe.lab.denoise`).
    """

    test: str
    stages: tuple[Stage, ...]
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
            if R.shape != (3, 3) or not np.allclose(R @ R.T, _I3, atol=1e-10) or \
                    np.linalg.det(R) < 0:
                raise ProgramError("frame must be a 3x3 rotation matrix (R R^T = I, det R = 1)")
        if self.frame_spin is not None:
            O = np.asarray(self.frame_spin, dtype=float)
            if O.shape != (3, 3) or not np.allclose(O, -O.T, atol=0.0):
                raise ProgramError("frame_spin must be a skew 3x3 matrix (1/s)")

    def initial_local_stress(self, p0: float | None = None) -> np.ndarray:
        """The initial Cauchy stress in the control frame (tension positive)."""
        if self.initial_stress is not None and p0 is None:
            return np.array(self.initial_stress, dtype=float)
        p = self.p0 if p0 is None else float(p0)
        sa = 3.0 * p / (1.0 + 2.0 * self.K0)
        return -np.diag([sa, self.K0 * sa, self.K0 * sa])

    @property
    def duration_s(self) -> float:
        return float(sum(s.duration_s for s in self.stages))


@dataclass(eq=False)
class History:
    """Rows written by :func:`simulate` (control frame, tension positive).

    ``stress`` and ``F`` are in the control frame; ``stress_global`` is what the model holds.
    ``time`` starts at 0 at the first recorded row. ``state`` is the final model state (one
    point) and ``F_final`` the final deformation gradient, to chain programs.
    """

    time: np.ndarray
    stress: np.ndarray
    stress_global: np.ndarray
    F: np.ndarray
    void_ratio: np.ndarray
    stage: np.ndarray
    state: object
    F_final: np.ndarray
    steps: int = 0
    model_calls: int = 0


# -- the driver ---------------------------------------------------------------------------
def _expm3(A: np.ndarray) -> np.ndarray:
    """exp(A) of a 3x3 matrix (diagonal fast path, else scaled Taylor series)."""
    off = A.copy()
    off[_I3 > 0] = 0.0
    if not off.any():
        return np.diag(np.exp(np.diag(A)))
    nrm = float(np.abs(A).sum(axis=1).max())
    s = max(0, int(math.ceil(math.log2(nrm / 0.25)))) if nrm > 0.25 else 0
    X = A / (2.0**s)
    term = _I3.copy()
    out = _I3.copy()
    for k in range(1, 20):
        term = term @ X / k
        out = out + term
        if np.abs(term).max() < 1e-18:
            break
    for _ in range(s):
        out = out @ out
    return out


def _phi(x: float) -> float:
    """(exp(x) - 1) / x, = 1 at x = 0."""
    if abs(x) < 1e-8:
        return 1.0 + 0.5 * x
    return math.expm1(x) / x


def _solve_small(J: list, r: list) -> list | None:
    """Solve ``J x = r`` for a few unknowns (Gaussian elimination, partial pivoting).

    Plain Python: for k <= 6 it is several times faster than ``numpy.linalg.solve``.
    """
    k = len(r)
    if k == 1:
        return None if J[0][0] == 0.0 else [r[0] / J[0][0]]
    A = [row[:] + [r[i]] for i, row in enumerate(J)]
    for c in range(k):
        p = max(range(c, k), key=lambda i: abs(A[i][c]))
        if A[p][c] == 0.0:
            return None
        if p != c:
            A[c], A[p] = A[p], A[c]
        piv = A[c]
        for i in range(c + 1, k):
            f = A[i][c] / piv[c]
            if f != 0.0:
                row = A[i]
                for j in range(c, k + 1):
                    row[j] -= f * piv[j]
    x = [0.0] * k
    for i in range(k - 1, -1, -1):
        s = A[i][k] - sum(A[i][j] * x[j] for j in range(i + 1, k))
        x[i] = s / A[i][i]
    return x


class _StageCtx:
    """Per-stage constants: which components are unknown, the spin."""

    __slots__ = ("unknown", "known", "known_diag", "known_shear", "k", "spin", "spin_known",
                 "flat_unknown", "stress_mask", "name")

    def __init__(self, kinds, shear_spin: str | None, name: str):
        self.stress_mask = np.array([k == "stress" for k in kinds])
        self.unknown = [c for c in range(6) if kinds[c] == "stress"]
        self.known = [c for c in range(6) if kinds[c] != "stress"]
        self.known_diag = [c for c in self.known if c < 3]
        self.known_shear = [c for c in self.known if c >= 3]
        self.k = len(self.unknown)
        self.spin = shear_spin is not None
        self.spin_known = self.spin and kinds[3] != "stress"
        self.flat_unknown = [int(_FLAT[c]) for c in self.unknown]
        self.name = name


class _Driver:
    """Advances one material point through stages; the hot path keeps numpy calls few
    (a model call costs microseconds, so Python overhead per step matters)."""

    def __init__(self, model, state, frame=None, frame_spin=None, stress_rtol=1e-9,
                 max_newton=25, max_split=8):
        self.model = model
        self.state = state
        self.F = _I3.copy()
        self.t = 0.0
        self.R0 = None if frame is None else np.asarray(frame, dtype=float)
        self.Om = None if frame_spin is None else np.asarray(frame_spin, dtype=float)
        self.rotating = self.R0 is not None or self.Om is not None
        self.rtol = stress_rtol
        self.max_newton = max_newton
        self.max_split = max_split
        self.prev_inc = [0.0] * 6
        self.prev_dt = 1.0
        self.prev_known = 0.0
        self.calls = 0
        self.steps = 0
        self._batches: dict[int, tuple] = {}
        self.where = ""

    # frame -------------------------------------------------------------------------------
    def Q(self, t: float) -> np.ndarray:
        R = _I3 if self.R0 is None else self.R0
        if self.Om is None:
            return R
        return _expm3(self.Om * t) @ R

    def local_stress(self) -> np.ndarray:
        s = self.state.stress[0]
        if not self.rotating:
            return s.copy()
        Q = self.Q(self.t)
        return Q.T @ s @ Q

    def stress_vec(self) -> np.ndarray:
        return self.local_stress().reshape(9)[_FLAT]

    def strain_vec(self) -> np.ndarray:
        F = self.F
        return np.array([F[0, 0] - 1.0, F[1, 1] - 1.0, F[2, 2] - 1.0, F[0, 1] + F[1, 0],
                         F[1, 2] + F[2, 1], F[0, 2] + F[2, 0]])

    # model calls -------------------------------------------------------------------------
    def _batch(self, m: int):
        b = self._batches.get(m)
        if b is None:
            B = self.state.take(np.zeros(m, dtype=int))
            pairs = [(B.fields[k], v) for k, v in self.state.fields.items()]
            b = (B, pairs, np.zeros((m, 3, 3)))
            self._batches[m] = b
        return b

    def _evaluate(self, ctx: _StageCtx, dds: list, dt: float, t0: float, dgam, Faa):
        """Run the model from the current state once for every increment set in ``dds``
        (lists of 6 strain increments D dt, local frame); one vectorised call."""
        m = len(dds)
        B, pairs, Wzero = self._batch(m)
        for dst, src in pairs:
            dst[...] = src[0]
        inv = 1.0 / dt
        if ctx.spin_known:
            for d in dds:
                d[3] = dgam / (2.0 * Faa * _phi(d[0]))
        D = np.array([[d[0] * inv, d[3] * inv, d[5] * inv, d[3] * inv, d[1] * inv, d[4] * inv,
                       d[5] * inv, d[4] * inv, d[2] * inv] for d in dds]).reshape(m, 3, 3)
        if ctx.spin:
            W = np.array([[0.0, -d[3] * inv, 0.0, d[3] * inv, 0.0, 0.0, 0.0, 0.0, 0.0]
                          for d in dds]).reshape(m, 3, 3)
        else:
            W = Wzero
        if self.rotating:
            Qm = self.Q(t0 + 0.5 * dt)
            Dg = Qm @ D @ Qm.T
            Wg = Qm @ W @ Qm.T
            if self.Om is not None:
                Wg = Wg + self.Om
            self.model.update(B, Dg, Wg, dt)
            Qe = self.Q(t0 + dt)
            sig = (Qe.T @ B.stress @ Qe).reshape(m, 9)
        else:
            self.model.update(B, D, W, dt)
            sig = B.stress.reshape(m, 9)
        self.calls += 1
        return B, pairs, sig, D, W

    def _accept(self, ctx, pairs, D, W, d0: list, dt: float, t1: float) -> None:
        for dst, src in pairs:
            src[0] = dst[0]
        st = self.state
        if not (math.isfinite(float(st.stress[0].sum())) and math.isfinite(
                float(st.void_ratio[0]))):
            raise ConvergenceError(f"{self.where}: the model returned a non-finite state at "
                                   f"t = {t1:.6g} s", t=t1)
        if getattr(self.model, "last_unconverged", 0):
            raise ConvergenceError(f"{self.where}: the model's substepping did not reach its "
                                   f"tolerance at t = {t1:.6g} s (raise max_substeps)", t=t1)
        if d0[3] == 0.0 and d0[4] == 0.0 and d0[5] == 0.0:
            # L is diagonal: F <- diag(exp(D dt)) F, exactly
            F = self.F
            F[0] *= math.exp(d0[0])
            F[1] *= math.exp(d0[1])
            F[2] *= math.exp(d0[2])
        else:
            self.F = _expm3((D[0] + W[0]) * dt) @ self.F
        self.prev_inc = d0
        self.prev_dt = dt
        self.prev_known = max((abs(d0[c]) for c in ctx.known), default=0.0)
        self.t = t1
        self.steps += 1

    # steps -------------------------------------------------------------------------------
    def step(self, ctx: _StageCtx, target_a: list, target_b: list, t0: float, t1: float,
             depth: int = 0) -> None:
        """Advance from ``t0`` to ``t1`` reaching ``target_b`` (6 values: nominal strain for
        strain-controlled components, stress for the others); halve the step on failure."""
        ok = self._try_step(ctx, target_b, t0, t1)
        if ok is True:
            return
        if depth >= self.max_split:
            raise ConvergenceError(f"{self.where}: Newton iteration did not converge in the "
                                   f"step t = {t0:.6g} .. {t1:.6g} s after {depth} step halvings"
                                   f" ({ok})", t=t1)
        tm = 0.5 * (t0 + t1)
        target_m = [0.5 * (a + b) for a, b in zip(target_a, target_b, strict=True)]
        self.step(ctx, target_a, target_m, t0, tm, depth + 1)
        self.step(ctx, target_m, target_b, tm, t1, depth + 1)

    def _try_step(self, ctx: _StageCtx, target: list, t0: float, t1: float):
        dt = t1 - t0
        F = self.F
        d = [0.0] * 6
        for i in ctx.known_diag:
            ratio = (1.0 + target[i]) / F[i, i]
            if ratio <= 0.0:
                raise ConvergenceError(f"{self.where}: nominal strain target {target[i]!r} of "
                                       f"{COMPONENTS[i]} inverts the material at t = {t1:.6g} s",
                                       t=t1)
            d[i] = math.log(ratio)
        dgam = None
        for c in ctx.known_shear:
            a, b = _PAIRS[c]
            dg = target[c] - (F[a, b] + F[b, a])
            d[c] = 0.5 * dg
            if c == 3 and ctx.spin:
                dgam = dg
        Faa = float(F[0, 0])
        k = ctx.k
        if k == 0:
            dds = [d]
            B, pairs, sig, D, W = self._evaluate(ctx, dds, dt, t0, dgam, Faa)
            self._accept(ctx, pairs, D, W, dds[0], dt, t1)
            return True
        unk = ctx.unknown
        fu = ctx.flat_unknown
        # predictor: the previous step's increments, scaled with the known increments (or
        # with the step length when nothing is strain driven)
        kn = max((abs(d[c]) for c in ctx.known), default=0.0)
        if kn > 0.0 and self.prev_known > 0.0:
            f = kn / self.prev_known
        else:
            # stress driven: never extrapolate to a longer step (a long hold after a quick
            # load would otherwise start from a huge strain increment); Newton does the rest
            f = min(dt / self.prev_dt, 1.0)
        x = [self.prev_inc[c] * f for c in unk]
        tgt = [target[c] for c in unk]
        scale = max(max(abs(v) for v in tgt), float(np.abs(self.state.stress[0]).max()), 1.0)
        tol = self.rtol * scale
        r_prev = None
        x_prev = None
        dx = None
        reason = "no iterations"
        for _ in range(self.max_newton):
            hs = 1e-6 * max(max(abs(v) for v in x), kn, 1e-10)
            base = d[:]
            for j, c in enumerate(unk):
                base[c] = x[j]
            dds = [base]
            for c in unk:
                pert = base[:]
                pert[c] += hs
                dds.append(pert)
            try:
                B, pairs, sig, D, W = self._evaluate(ctx, dds, dt, t0, dgam, Faa)
            except FloatingPointError as err:
                # the trial increment left the model's admissible states: back off, or let
                # the caller subdivide the step
                reason = f"trial increment rejected by the model ({err})"
                if x_prev is None:
                    return reason
                dx = [0.5 * v for v in dx]
                x = [a + b for a, b in zip(x_prev, dx, strict=True)]
                continue
            sl = sig.tolist()
            r = [[row[f_] - g for f_, g in zip(fu, tgt, strict=True)] for row in sl]
            r0 = r[0]
            nrm = max(abs(v) for v in r0)
            if not math.isfinite(nrm):
                reason = "non-finite residual"
                if x_prev is None:
                    return reason
                dx = [0.5 * v for v in dx]
                x = [a + b for a, b in zip(x_prev, dx, strict=True)]
                continue
            if nrm <= tol:
                self._accept(ctx, pairs, D, W, dds[0], dt, t1)
                return True
            reason = f"residual {nrm:.3g} Pa > tolerance {tol:.3g} Pa"
            if r_prev is not None and nrm >= r_prev:
                # backtrack: the full Newton step made things worse
                dx = [0.5 * v for v in dx]
                x = [a + b for a, b in zip(x_prev, dx, strict=True)]
                continue
            J = [[(r[j + 1][i] - r0[i]) / hs for j in range(k)] for i in range(k)]
            dx = _solve_small(J, [-v for v in r0])
            if dx is None or not all(math.isfinite(v) for v in dx):
                return "singular Jacobian"
            x_prev = x
            r_prev = nrm
            x = [a + b for a, b in zip(x, dx, strict=True)]
        return reason

    # stages ------------------------------------------------------------------------------
    def run_stage(self, stage: Stage, index: int, rows: list | None) -> None:
        name = stage.name or f"#{index + 1}"
        self.where = f"stage {name!r}"
        if stage.zero_strain:
            self.F = _I3.copy()
        kinds = [c.kind for c in stage.controls]
        ctx = _StageCtx(kinds, stage.shear_spin, name)
        mask = ctx.stress_mask
        start = np.where(mask, self.stress_vec(), self.strain_vec())
        f = np.asarray(stage.row_fractions, dtype=float)
        T = stage.duration_s
        if stage.table is not None:
            ends = np.asarray(stage.table, dtype=float)
        else:
            end = start.copy()
            for c, ctl in enumerate(stage.controls):
                end[c] = ctl.target if ctl.target is not None else start[c] + ctl.rate * T
            ends = start + f[:, None] * (end - start)
        ends_l = ends.tolist()
        times = (self.t + f * T).tolist()
        prev = start.tolist()
        t_prev = self.t
        subs = stage.substeps
        stop = stage.stop
        if stop is not None:
            sc = [COMPONENTS.index(c) for c in stop.components]
            watch_stress = stage.controls[sc[0]].kind == "strain"
            watch = self.stress_vec if watch_stress else self.strain_vec
            s_start = float(watch()[sc[0]]) - stop.value
            if s_start == 0.0:
                return
        for r, t_end in enumerate(times):
            ns = subs if isinstance(subs, (int, np.integer)) else int(subs[r])
            end_r = ends_l[r]
            tg_a = prev
            for s in range(ns):
                fb = (s + 1) / ns
                ta = t_prev + (s / ns) * (t_end - t_prev)
                tb = t_end if s == ns - 1 else t_prev + fb * (t_end - t_prev)
                if s == ns - 1:
                    tg_b = end_r
                else:
                    tg_b = [p + fb * (e - p) for p, e in zip(prev, end_r, strict=True)]
                if stop is None:
                    self.step(ctx, tg_a, tg_b, ta, tb)
                    tg_a = tg_b
                    continue
                saved = (self.state.copy(), self.F.copy(), self.t, self.prev_inc,
                         self.prev_dt, self.prev_known)
                before = watch().tolist()
                self.step(ctx, tg_a, tg_b, ta, tb)
                s_now = float(watch()[sc[0]]) - stop.value
                if s_now == 0.0 or (s_now > 0) != (s_start > 0):
                    st, F, t, pi, pd, pk = saved
                    self.state.assign(st)
                    self.F, self.t = F, t
                    self.prev_inc, self.prev_dt, self.prev_known = pi, pd, pk
                    s_before = before[sc[0]] - stop.value
                    theta = min(max(s_before / (s_before - s_now), 1e-6), 1.0)
                    kinds2 = list(kinds)
                    tg_a2 = list(tg_a)
                    tg_b2 = [a + theta * (b - a) for a, b in zip(tg_a, tg_b, strict=True)]
                    for c in sc:
                        kinds2[c] = "stress" if watch_stress else "strain"
                        tg_a2[c] = before[c]
                        tg_b2[c] = stop.value
                    ctx2 = _StageCtx(kinds2, stage.shear_spin, name)
                    self.step(ctx2, tg_a2, tg_b2, ta, ta + theta * (tb - ta))
                    if rows is not None:
                        rows.append(self._row(index))
                    return
                tg_a = tg_b
            prev = end_r
            t_prev = t_end
            if rows is not None:
                rows.append(self._row(index))
        if stop is not None:
            raise ConvergenceError(f"{self.where}: the stage ended at t = {self.t:.6g} s without "
                                   f"reaching its stop ({stop.components} = {stop.value:g}); "
                                   "lengthen the stage")

    def _row(self, index: int):
        return (self.t, self.local_stress(), self.state.stress[0].copy(), self.F.copy(),
                float(self.state.void_ratio[0]), index)


def _initial_state(model, program: Program, state, e0, p0):
    if state is not None:
        if e0 is not None or p0 is not None:
            raise ProgramError("give either a starting state or e0/p0, not both")
        if state.n != 1:
            raise ProgramError(f"the starting state must hold one point, it holds {state.n}")
        return state.copy()
    e = program.e0 if e0 is None else float(e0)
    if not (math.isfinite(e) and e > 0):
        raise ProgramError(f"e0 = {e0!r} is invalid; allowed: (0, inf)")
    if p0 is not None and not (math.isfinite(p0) and p0 > 0):
        raise ProgramError(f"p0 = {p0!r} Pa is invalid; allowed: (0, inf) Pa")
    s = program.initial_local_stress(p0)
    if program.frame is not None:
        R = np.asarray(program.frame, dtype=float)
        s = R @ s @ R.T
    return model.initial_state(1, s, e)


def simulate(model, program: Program, state=None, *, e0: float | None = None,
             p0: float | None = None, stress_rtol: float = 1e-9) -> History:
    """Run ``program`` on one material point of ``model``; returns the recorded rows.

    Args:
        model: a :class:`constitutive.MaterialModel`.
        program: the loading program (:mod:`biomassfe.lab.programs` builds the usual ones).
        state: optional starting state of one point (then ``e0``/``p0`` must be None).
        e0: initial void ratio, overriding the program's.
        p0: initial mean pressure in Pa (compression positive), overriding the program's.
        stress_rtol: stress-controlled components are met to ``stress_rtol * max(|sigma|, 1 Pa)``.
    """
    st = _initial_state(model, program, state, e0, p0)
    drv = _Driver(model, st, program.frame, program.frame_spin, stress_rtol)
    rows: list = []
    started = False
    for i, stage in enumerate(program.stages):
        if stage.record and not started:
            if stage.zero_strain:
                drv.F = _I3.copy()
            rows.append(drv._row(i))
            started = True
        drv.run_stage(stage, i, rows if stage.record else None)
    t, sl, sg, F, e, idx = zip(*rows, strict=True)
    time = np.array(t) - t[0]
    return History(time=time, stress=np.array(sl), stress_global=np.array(sg), F=np.array(F),
                   void_ratio=np.array(e), stage=np.array(idx), state=drv.state,
                   F_final=drv.F, steps=drv.steps, model_calls=drv.calls)


# -- conversion to recordings (the I/O boundary: compression positive) ----------------------
def history_columns(hist: History, names: Iterable[str], *, offsets: dict | None = None
                    ) -> dict[str, np.ndarray]:
    """Recording columns (compression positive, nominal strains) from a history.

    ``offsets`` give strains at the reference configuration (``F = I``) when that is not the
    zero of the recording (replay of a recording whose first row has a nonzero strain).
    """
    off = offsets or {}
    s = hist.stress
    F = hist.F
    out = {}
    for name in names:
        if name == "time_s":
            v = hist.time
        elif name == "axial_strain":
            v = 1.0 - (1.0 - off.get(name, 0.0)) * F[:, 0, 0]
        elif name == "volumetric_strain":
            v = 1.0 - (1.0 - off.get(name, 0.0)) * np.linalg.det(F)
        elif name == "shear_strain":
            v = off.get(name, 0.0) - (F[:, 0, 1] + F[:, 1, 0])
        elif name in ("axial_stress_Pa", "normal_stress_Pa"):
            v = -s[:, 0, 0]
        elif name == "radial_stress_Pa":
            v = -0.5 * (s[:, 1, 1] + s[:, 2, 2])
        elif name == "deviator_stress_Pa":
            v = -s[:, 0, 0] + 0.5 * (s[:, 1, 1] + s[:, 2, 2])
        elif name == "mean_stress_Pa":
            v = -np.trace(s, axis1=1, axis2=2) / 3.0
        elif name == "shear_stress_Pa":
            v = -s[:, 0, 1]
        elif name == "void_ratio":
            v = hist.void_ratio
        elif name == STAGE_COLUMN:
            v = hist.stage + 1.0  # the program's stage, from 1
        else:
            raise ValueError(f"no column {name!r} can be computed by the element lab")
        out[name] = np.array(v, dtype=float)
    return out


def model_meta(model) -> dict:
    """Header keys describing the model (name, parameters, particle density)."""
    meta: dict = {"model": getattr(model, "name", type(model).__name__)}
    params = getattr(model, "params", None)
    if dataclasses.is_dataclass(params):
        parts = []
        for f in dataclasses.fields(params):
            v = getattr(params, f.name)
            parts.append(f"{f.name}={v:g}" if isinstance(v, (int, float)) and
                         not isinstance(v, bool) else f"{f.name}={v}")
        meta["model_parameters"] = " ".join(parts)
        rho = getattr(params, "particle_density", None)
        if rho is not None:
            meta["particle_density_kg_m3"] = float(rho)
    return meta


def run_program(model, program: Program, state=None, *, e0: float | None = None,
                p0: float | None = None) -> Recording:
    """Simulate ``program`` and return it as a :class:`Recording` (compression positive).

    Columns are the program's (default: all columns of its test); ``time_s`` is always
    written. ``# e0:`` is the void ratio at the first recorded row.
    """
    hist = simulate(model, program, state, e0=e0, p0=p0)
    return recording_from_history(model, program, hist)


def recording_from_history(model, program: Program, hist: History) -> Recording:
    """The :class:`Recording` of a history made by :func:`simulate` (see :func:`run_program`)."""
    names = list(program.columns or TEST_COLUMNS[program.test])
    if "time_s" not in names:
        names.insert(0, "time_s")
    if program.stage_controls and STAGE_COLUMN not in names:
        names.insert(0, STAGE_COLUMN)
    cols = history_columns(hist, names)
    meta: dict = {"biomassfe-recording": 1.0, "test": program.test,
                  "e0": float(hist.void_ratio[0]), "sign": SIGN, "units": "SI",
                  "control": program.control}
    if program.stage_controls:
        # recorded stages numbered from 1, in program order
        recorded = [i for i, st in enumerate(program.stages) if st.record]
        number = {i: float(k + 1) for k, i in enumerate(recorded)}
        cols[STAGE_COLUMN] = np.array([number[int(i)] for i in hist.stage])
        del meta["control"]
        for k, text in enumerate(program.stage_controls):
            meta[f"control[{k + 1}]"] = text
    mm = model_meta(model)
    if "particle_density_kg_m3" in mm:
        meta["particle_density_kg_m3"] = mm.pop("particle_density_kg_m3")
    meta.update({k: (float(v) if isinstance(v, (int, float)) else v)
                 for k, v in program.meta.items()})
    if program.test == "simple_shear" and "K0" not in meta:
        # the lateral stresses are not columns: replay needs them to start in the same state
        meta["K0"] = float(hist.stress[0, 1, 1] / hist.stress[0, 0, 0])
    meta.update(mm)
    if program.name:
        meta.setdefault("program", program.name)
    rec = Recording(test=program.test, meta=meta, columns=cols)
    validate(rec)
    return rec


# -- replay -------------------------------------------------------------------------------
#: replay's automatic substeps: at most this nominal strain, or this relative stress change,
#: per driver step
AUTO_STRAIN_STEP = 1e-3
AUTO_STRESS_STEP = 0.05


def auto_substeps(kinds, table: np.ndarray, start: np.ndarray, p_min: float = P0_DEFAULT,
                  max_substeps: int = 1000, *, strain_step: float = AUTO_STRAIN_STEP,
                  stress_step: float = AUTO_STRESS_STEP) -> tuple[int, ...]:
    """Driver steps per row so that no step drives more than ``strain_step`` of nominal strain
    (default :data:`AUTO_STRAIN_STEP`) or a relative stress change of ``stress_step``
    (:data:`AUTO_STRESS_STEP`)."""
    path = np.vstack([start, table])
    inc = np.abs(np.diff(path, axis=0))
    size = np.maximum(np.maximum(np.abs(path[1:]), np.abs(path[:-1])), p_min)
    stress = np.array([k == "stress" for k in kinds])
    need = np.where(stress, inc / size / stress_step, inc / strain_step)
    n = np.ceil(need.max(axis=1) - 1e-9).astype(int)
    return tuple(int(x) for x in np.clip(n, 1, max_substeps))


#: the seating floor is at least this many noise standard deviations of the driven stress
SEATING_NOISE_FACTOR = 3.0
#: rows a recording needs for its noise to be estimated (:func:`noise_level`)
NOISE_MIN_ROWS = 20
# stress-driven tests that may start (and end) at zero load: the driven stress column
_SEATED = {("oedometer", "axial_stress"): "axial_stress_Pa",
           ("isotropic", "mean_stress"): "mean_stress_Pa"}
# the column holding the volumetric strain, per test (the oedometer's radial strain is zero)
_VOLUMETRIC = {"oedometer": "axial_strain", "isotropic": "volumetric_strain",
               "triaxial": "volumetric_strain"}


@dataclass(frozen=True)
class Seating:
    """Where a stress-driven recording is below the load the model can follow.

    Attributes:
        column: the driven stress column (None: the recording is not stress driven from
            zero load, and nothing below applies).
        floor_Pa: the seating floor, ``max(p_min, SEATING_NOISE_FACTOR * noise_Pa)``, or
            ``max(p_min, F)`` where the header gives ``# seating_floor_Pa: F``.
        noise_Pa: the noise standard deviation of the driven column (:func:`noise_level`).
        rows: leading rows whose driven stress is below the floor (seating): the replay
            starts at the first row at or above the floor; these rows are neither replayed
            nor fitted.
        clamped: later rows whose driven stress is below the floor (unloading to zero): a
            replay along the denoised path follows it down to ``P0_DEFAULT`` there; one along
            the recorded values is held at the floor.
    """

    column: str | None
    floor_Pa: float
    noise_Pa: float
    rows: int
    clamped: tuple[int, ...]


def noise_level(values, times=None) -> float:
    """Noise standard deviation of a sampled signal, from its departures from the straight line
    through the neighbouring rows (in ``times``, default the row index); 0 for fewer than
    :data:`NOISE_MIN_ROWS` rows (a few load steps, where the path cannot be told from noise).

    A load ramp at a constant rate lies on such lines, so corners and steps aside only the
    noise departs from them; the median absolute departure (scaled to a deviation of white
    noise) leaves the corners out.
    """
    v = np.asarray(values, dtype=float)
    if v.size < NOISE_MIN_ROWS:
        return 0.0
    t = np.arange(v.size, dtype=float) if times is None else np.asarray(times, dtype=float)
    span = t[2:] - t[:-2]
    if (span <= 0).any():
        return 0.0
    w = (t[1:-1] - t[:-2]) / span
    d = v[1:-1] - ((1.0 - w) * v[:-2] + w * v[2:])
    mad = float(np.median(np.abs(d - np.median(d))))
    gain = float(np.median(np.sqrt(1.0 + (1.0 - w) ** 2 + w ** 2)))
    return 1.4826 * mad / gain


def seating(recording: Recording, p_min: float = P0_DEFAULT, *, denoise: bool = True
            ) -> Seating:
    """The seating of ``recording`` (see :class:`Seating` and :func:`replay`).

    In a staged recording the noise is that of the stages driven by the stress, and the floor
    holds in them (the first stage's rows below it are the seating when that stage is one).
    With ``denoise`` the rows below the floor are those of the driven stress's denoised path
    (:mod:`biomassfe.lab.denoise`), the path a replay follows: the first noisy reading above
    the floor can lie well below it on the loading path, and a replay started there would
    start too loose for its stress.
    """
    stages = recording.control_stages()
    seated = [st for st in stages if (recording.test, st.control.driven) in _SEATED]
    col = _SEATED[(recording.test, seated[0].control.driven)] if seated else None
    if col is None or col not in recording.columns:
        return Seating(None, float(p_min), 0.0, 0, ())
    v = np.asarray(recording.columns[col], dtype=float)
    t = recording.columns.get("time_s")
    if len(stages) > 1:
        # the noise of the stress where it was prescribed (elsewhere it is a response)
        idx = np.concatenate([np.arange(st.start, st.stop) for st in seated])
        noise = noise_level(v[idx], None if t is None else np.asarray(t)[idx])
    else:
        noise = noise_level(v, t)
    given = recording.meta.get("seating_floor_Pa")
    if isinstance(given, float) and math.isfinite(given) and given > 0:
        floor = max(float(p_min), given)
    else:
        floor = max(float(p_min), SEATING_NOISE_FACTOR * noise)
    if denoise:
        from biomassfe.lab.denoise import denoise_path

        v = v.copy()
        for lo, hi, inner in _stage_runs(stages, seated):
            v[lo:hi] = denoise_path(v[lo:hi], None if t is None else np.asarray(t)[lo:hi],
                                    inner).values
    above = np.flatnonzero(v >= floor * (1.0 - 1e-6))  # a floor written to 10 digits
    if float(recording.meta.get("seating_rows", 0.0) or 0.0) > 0:
        # without_seating() made this recording: its seating is gone (a fresh denoised path of
        # the rows kept may dip below the floor at the start; its targets are raised to it)
        above = np.concatenate([[0], above[above > 0]])
    if len(stages) > 1:
        low = v < floor * (1.0 - 1e-6)
        k = int(above[0]) if seated[0] is stages[0] and above.size else 0
        k = min(k, stages[0].stop - 1)  # the seating lies in the first stage
        clamped = tuple(int(i) for st in seated for i in range(max(st.start, k), st.stop)
                        if low[i])
        return Seating(col, floor, noise, k, clamped)
    if above.size == 0 or above[0] >= v.size - 1:
        raise RecordingError(
            f"column {col!r} stays below the seating floor {floor:g} Pa "
            f"(max(p_min = {p_min:g} Pa, {SEATING_NOISE_FACTOR:g} x noise {noise:.3g} Pa)) "
            "in all rows but the last: there is no loading to replay", path=recording.path,
            column=col)
    k = int(above[0])
    clamped = tuple(int(i) for i in np.flatnonzero(v[k:] < floor * (1.0 - 1e-6)) + k)
    return Seating(col, floor, noise, k, clamped)


def _index_runs(flags) -> list[tuple[int, int]]:
    """``(first, last)`` index of each run of consecutive true ``flags``."""
    out, start = [], None
    for k, f in enumerate(list(flags) + [False]):
        if f and start is None:
            start = k
        elif not f and start is not None:
            out.append((start, k - 1))
            start = None
    return out


def _stage_runs(stages, chosen) -> list[tuple[int, int, tuple[int, ...]]]:
    """``(first row, end row, stage starts inside)`` of each run of consecutive stages of
    ``chosen``."""
    flags = [any(st is c for c in chosen) for st in stages]
    return [(stages[i].start, stages[j].stop,
             tuple(stages[k].start - stages[i].start for k in range(i + 1, j + 1)))
            for i, j in _index_runs(flags)]


def replay_start(recording: Recording, p_min: float = P0_DEFAULT) -> tuple[int, float, float]:
    """``(row, void ratio, mean pressure)`` where a replay of ``recording`` starts.

    The row is the first after the seating (:func:`seating`); the void ratio there is the
    ``void_ratio`` column's, else ``e0 - (1 + e0) volumetric_strain``, else ``# e0:``; the
    pressure is the start state's mean stress (compression positive, Pa).
    """
    seat = seating(recording, p_min)
    rec = without_seating(recording, seat)
    prog, _ = replay_program(rec, substeps_per_row=1, p_min=p_min)
    p = -float(np.trace(prog.initial_local_stress())) / 3.0
    return seat.rows, float(rec.e0), p


def without_seating(recording: Recording, seat: Seating | None = None) -> Recording:
    """``recording`` without its seating rows (:func:`seating`), ``# e0:`` moved to the first
    row kept; the recording itself where there are none."""
    seat = seating(recording) if seat is None else seat
    k = seat.rows
    if k == 0:
        return recording
    cols = {name: np.asarray(v)[k:].copy() for name, v in recording.columns.items()}
    e0 = recording.e0
    vol = _VOLUMETRIC.get(recording.test)
    kept = recording.copy(columns=cols, path=recording.path)
    if vol in recording.columns:
        # from the strain, as the replay's strain offset is (replay_program): the void ratio
        # and the strains of the replay then agree as e0 - (1 + e0) eps_v
        e_k = e0 - (1.0 + e0) * _start_value(kept, vol)
    elif "void_ratio" in recording.columns:
        e_k = _start_value(kept, "void_ratio")
    else:
        e_k = e0
    out = recording.copy(columns=cols, path=recording.path)
    out.meta["e0"] = e_k
    out.meta["seating_floor_Pa"] = float(seat.floor_Pa)
    out.meta["seating_rows"] = float(k)
    return out


def replay_program(recording: Recording, *, substeps_per_row: int | None = None,
                   p_min: float = P0_DEFAULT,
                   max_step: tuple[float, float] | None = None,
                   denoise: bool = True) -> tuple[Program, dict]:
    """The program that reproduces ``recording``'s loading (see :func:`replay`).

    ``recording`` must start at or above its seating floor (:func:`without_seating`); driven
    stress targets of later rows below the floor are raised to it. A staged recording gives
    one program stage per recording stage, each under its own control. ``max_step``: the
    (nominal strain, relative stress) step limits of the automatic substeps (default
    :data:`AUTO_STRAIN_STEP`, :data:`AUTO_STRESS_STEP`). ``denoise``: drive the model with the
    denoised paths of the driving channels (:mod:`biomassfe.lab.denoise`), stage by stage;
    ``Program.denoised`` says which were denoised and how. Returns the program and the strain
    offsets of the first row.
    """
    rec = recording
    seat = seating(rec, p_min, denoise=denoise)
    # a recording without_seating() made may start a little below the floor on another path
    # (raw readings, or the denoised path of the rows kept): its targets are raised to it
    if seat.rows and "seating_rows" not in rec.meta:
        raise ProgramError(f"the first {seat.rows} row(s) of {rec.path or 'the recording'} are "
                           f"below the seating floor {seat.floor_Pa:g} Pa of {seat.column}; "
                           "replay without_seating(recording)")
    if substeps_per_row is not None and not (
            isinstance(substeps_per_row, (int, np.integer)) and substeps_per_row >= 1):
        raise ProgramError(f"substeps_per_row = {substeps_per_row!r} is invalid; allowed: an "
                           "integer >= 1, or None (automatic)")
    limits = {} if max_step is None else {"strain_step": float(max_step[0]),
                                          "stress_step": float(max_step[1])}
    n = rec.n
    if n < 2:
        raise RecordingError("replay needs at least two rows", path=rec.path)
    parts = rec.control_stages()
    offsets: dict = {}
    targets = []
    notes: list = []
    t = rec.columns.get("time_s")
    times = np.asarray(t, dtype=float) if t is not None else np.arange(n, dtype=float)
    runs = _driven_runs(rec, parts, seat.floor_Pa) if denoise else {}
    raised: dict = {}
    floored: set = set()
    for i, part in enumerate(parts):
        # a 'constant' constraint without its header key holds the stage-start row's value
        smooth = _Smoother(None if t is None else times, runs, i, notes, raised)
        kinds, table, spin, start = _replay_targets(rec, part.control, seat.floor_Pa,
                                                    max(part.start - 1, 0), offsets, smooth)
        if seat.column is not None:
            # rows of this stage whose driven stress was raised to a floor
            floored.update(r for r in raised.get(seat.column, ()) if part.start <= r
                           < part.stop and r > 0)
            raised.clear()
        targets.append((kinds, table))
        if part is parts[0]:
            sa0, sr0, tau0 = start
    if float(rec.meta.get("seating_rows", 0.0) or 0.0) > 0:
        # a recording without its seating rows: its strains are still measured from the
        # seating's first row, and the replay's response strains start from the kept first
        # row's (the intercept of the first rows, so that one noisy value does not shift all)
        for name in _STRAIN_COLUMNS:
            if name in rec.columns and name not in offsets:
                offsets[name] = _start_value(rec, name)
    if sa0 is None or sr0 is None or (sa0 + 2.0 * sr0) / 3.0 < p_min:
        sa0 = sr0 = p_min if sa0 is None or sa0 < p_min else sa0
        if (sa0 + 2 * sr0) / 3 < p_min:
            sa0 = sr0 = p_min
    s0 = -np.diag([sa0, sr0, sr0])
    s0[0, 1] = s0[1, 0] = -tau0
    stages = []
    for part, (kinds, table) in zip(parts, targets, strict=True):
        # rows a .. b-1, reached from row a-1 (the previous stage's end, or the start)
        a, b = max(part.start, 1), part.stop
        if b <= a:
            continue  # a first stage of the start row alone
        T = float(times[b - 1] - times[a - 1])
        fr = tuple(((times[a:b] - times[a - 1]) / T).tolist())
        fr = fr[:-1] + (1.0,)
        ctrl = tuple(Control(k, target=0.0) for k in kinds)
        if substeps_per_row is None:
            if a == 1:
                start = np.where(np.array(kinds) == "stress", s0.reshape(9)[_FLAT], 0.0)
            else:
                start = table[a - 1]
            subs = auto_substeps(kinds, table[a:b], start, p_min, **limits)
        else:
            subs = int(substeps_per_row)
        name = "replay" if part.number is None else f"replay stage {part.number}"
        stages.append(Stage(T, ctrl, fr, subs, spin, None, True, False, table[a:b], name))
    prog = Program(test=rec.test, stages=tuple(stages), e0=rec.e0, control=rec.control,
                   columns=tuple(rec.columns), initial_stress=s0, name="replay",
                   denoised=tuple(notes), meta={"floor_rows": float(len(floored))})
    return prog, offsets


_STRAIN_COLUMNS = ("axial_strain", "volumetric_strain", "shear_strain")


def _start_value(rec: Recording, name: str, rows: int | None = None) -> float:
    """The value of column ``name`` at the first row, from the parabola through the first
    ``rows`` rows (default: a twentieth of the recording, 5 to 40; the line through them
    where there are fewer than 6), so that the noise of one row does not set it."""
    if rows is None:
        rows = int(np.clip(rec.n // 20, 8, 40))
    v = np.asarray(rec.columns[name], dtype=float)[:rows]
    if v.size < 3:
        return float(v[0])
    t = rec.columns.get("time_s")
    x = (np.asarray(t, dtype=float)[:rows] if t is not None else np.arange(v.size, dtype=float))
    x = (x - x[0]) / max(float(x[-1] - x[0]), 1e-300)
    A = np.vstack([np.ones(v.size), x] + ([x * x] if v.size >= 6 else [])).T
    coef, *_ = np.linalg.lstsq(A, v, rcond=None)
    return float(coef[0])


def _driven_runs(rec: Recording, parts, floor_Pa: float) -> dict:
    """Where each driving channel is denoised: ``(name, part index) -> (first row, end row,
    stage starts inside, label)`` for every run of consecutive stages driven by the channel
    (a load-controlled hold, loop and cycles are one run with a corner at each stage change,
    so that short stages share the noise estimate of the run)."""
    asked = []
    for part in parts:
        names: list = []

        def note(name, values, names=names):
            names.append(name)
            return np.asarray(values, dtype=float)

        _replay_targets(rec, part.control, floor_Pa, max(part.start - 1, 0), {}, note)
        asked.append(set(names))
    runs: dict = {}
    for name in set().union(*asked):
        for i, j in _index_runs([name in a for a in asked]):
            lo, hi = parts[i].start, parts[j].stop
            inner = tuple(parts[k].start - lo for k in range(i + 1, j + 1))
            nums = [parts[k].number for k in (i, j)]
            label = None if nums[0] is None else (
                f"{nums[0]}" if i == j else f"{nums[0]}-{nums[1]}")
            for k in range(i, j + 1):
                runs[(name, k)] = (lo, hi, inner, label)
    return runs


#: rows the noise of a measured start value is estimated from
START_NOISE_ROWS = 40


def _measured_start(rec: Recording, name: str) -> float | None:
    """The start value of a measured (response) column: its first value, or None (not known:
    zero load) where that is within three noise deviations (of the first
    :data:`START_NOISE_ROWS` rows) of zero.

    A stress reads noise around zero at the start of a test from zero load (the shear stress
    of a consolidation, the stresses of a strain-driven oedometer): a model started from that
    noise (a shear stress of a few pascals at a few hundred pascals of normal stress, an
    axial stress of 700 Pa where it was 10 Pa) starts in a state the material never was in,
    and remembers it.
    """
    v = np.asarray(rec.columns[name], dtype=float)
    t = rec.columns.get("time_s")
    x = np.asarray(t, dtype=float) if t is not None else np.arange(v.size, dtype=float)
    noise = noise_level(v[:START_NOISE_ROWS], x[:START_NOISE_ROWS])
    return None if abs(float(v[0])) <= 3.0 * noise else float(v[0])


class _Smoother:
    """The denoised path of a driving channel over its run of stages (:func:`_driven_runs`,
    :func:`replay_program`); the other rows keep the recorded values."""

    def __init__(self, times, runs: dict, part: int, notes: list, raised: dict):
        self.times, self.runs, self.part, self.notes = times, runs, part, notes
        self.applied: set = set()  # channels denoised in this stage
        self.raised = raised  # channel -> rows whose target was raised to a floor

    def __call__(self, name: str, values) -> np.ndarray:
        v = np.array(values, dtype=float)
        run = self.runs.get((name, self.part))
        if run is None:
            return v
        from biomassfe.lab.denoise import denoise_path

        lo, hi, inner, label = run
        d = denoise_path(v[lo:hi], None if self.times is None else self.times[lo:hi], inner)
        if d.applied:
            v[lo:hi] = d.values
            self.applied.add(name)
            if not any(n[0] == name and n[1] == label for n in self.notes):
                self.notes.append((name, label, d))
        return v


def _floored(smooth, name: str, values, floor_Pa: float) -> np.ndarray:
    """A driven stress at or above its floor: the seating floor where it is driven as
    recorded; ``P0_DEFAULT`` where its denoised path is followed (the noise no longer drives
    it towards zero, and the model unloads along the path down to where it has stiffness)."""
    v = smooth(name, values)
    floor = P0_DEFAULT if name in getattr(smooth, "applied", ()) else floor_Pa
    floor = min(floor, floor_Pa)
    low = v < floor * (1.0 - 1e-6)
    if hasattr(smooth, "raised"):
        smooth.raised[name] = smooth.raised.get(name, set()) | set(
            np.flatnonzero(low).tolist())
    return np.maximum(v, floor)


def _replay_targets(rec: Recording, ctl, floor_Pa: float, first: int, offsets: dict,
                    smooth=None):
    """Targets of every row of ``rec`` under the control ``ctl`` (:func:`replay_program`).

    Returns ``(kinds, table, spin, (sa0, sr0, tau0))``: the control kind of each component,
    the ``(n, 6)`` targets (nominal strain from row 0, or stress, tension positive), the
    shear spin and the start stresses of row 0 (compression positive; None where unknown).
    ``first`` is the row whose value a ``constant`` constraint without its header key holds;
    the strain offsets of row 0 are added to ``offsets``. ``smooth(name, values)`` gives the
    path a recorded driving channel is replayed along (default: as recorded).
    """
    if smooth is None:
        def smooth(name, values):
            return np.asarray(values, dtype=float)
    test = rec.test
    n = rec.n
    meta = rec.meta
    col = rec.columns.get
    kinds = ["strain"] * 6
    table = np.zeros((n, 6))  # targets at every row (row 0 unused)
    sa0 = sr0 = None  # initial axial / radial stress, compression positive
    tau0 = 0.0
    spin = None

    def nominal(name):
        v = smooth(name, rec.column(name))
        offsets[name] = float(v[0])
        return (1.0 - v) / (1.0 - v[0]) - 1.0

    if test in ("oedometer", "triaxial"):
        p = col("mean_stress_Pa")
        q = col("deviator_stress_Pa")
        if ctl.driven == "axial_strain":
            table[:, 0] = nominal("axial_strain")
        else:
            kinds[0] = "stress"
            table[:, 0] = -(_floored(smooth, "axial_stress_Pa", rec.column("axial_stress_Pa"),
                                     floor_Pa)
                            if test == "oedometer"
                            else smooth("axial_stress_Pa", rec.column("mean_stress_Pa")
                                        + 2.0 / 3.0 * q))
        if test == "triaxial":
            kinds[1] = kinds[2] = "stress"
            if ctl.constraints["radial_stress"] == "constant":
                radial = np.full(n, float(meta["cell_pressure_Pa"]))
            else:
                radial = smooth("radial_stress_Pa", rec.column("mean_stress_Pa")
                                - rec.column("deviator_stress_Pa") / 3.0)
            table[:, 1] = table[:, 2] = -radial
            if p is not None and q is not None:
                p_0 = float(p[0])
                q_0 = _measured_start(rec, "deviator_stress_Pa") or 0.0
                sa0, sr0 = p_0 + 2.0 * q_0 / 3.0, p_0 - q_0 / 3.0
            else:
                sa0 = sr0 = float(meta["cell_pressure_Pa"])
        else:
            if ctl.driven == "axial_stress":
                sa0 = max(-float(table[0, 0]), floor_Pa)
            elif col("axial_stress_Pa") is not None:
                sa0 = _measured_start(rec, "axial_stress_Pa")
            if col("radial_stress_Pa") is not None:
                sr0 = _measured_start(rec, "radial_stress_Pa")
            if sr0 is None and sa0 is not None:
                sr0 = float(meta.get("K0", 1.0)) * sa0
    elif test == "isotropic":
        if ctl.driven == "mean_stress":
            kinds[0] = kinds[1] = kinds[2] = "stress"
            table[:, 0] = table[:, 1] = table[:, 2] = -_floored(
                smooth, "mean_stress_Pa", rec.column("mean_stress_Pa"), floor_Pa)
        else:
            v = smooth("volumetric_strain", rec.column("volumetric_strain"))
            offsets["volumetric_strain"] = float(v[0])
            table[:, 0] = table[:, 1] = table[:, 2] = ((1.0 - v) / (1.0 - v[0])) ** (1 / 3) - 1
        if ctl.driven == "mean_stress":
            sa0 = sr0 = -float(table[0, 0])
        elif col("mean_stress_Pa") is not None:
            sa0 = _measured_start(rec, "mean_stress_Pa")
            sr0 = sa0
    elif test == "simple_shear":
        spin = "xy"
        kinds[0] = "stress"
        if ctl.constraints["normal_stress"] == "recorded":
            normal = smooth("normal_stress_Pa", rec.column("normal_stress_Pa"))
        elif "normal_stress_Pa" in meta:
            normal = np.full(n, float(meta["normal_stress_Pa"]))
        else:
            normal = np.full(n, float(rec.column("normal_stress_Pa")[first]))
        table[:, 0] = -normal
        sa0 = float(normal[0]) if ctl.constraints["normal_stress"] == "recorded" or \
            col("normal_stress_Pa") is None else float(col("normal_stress_Pa")[0])
        sr0 = float(meta.get("K0", 1.0)) * sa0
        if ctl.driven == "shear_strain":
            g = smooth("shear_strain", rec.column("shear_strain"))
            offsets["shear_strain"] = float(g[0])
            table[:, 3] = -(g - g[0])
        else:
            kinds[3] = "stress"
            table[:, 3] = -smooth("shear_stress_Pa", rec.column("shear_stress_Pa"))
        if kinds[3] == "stress":
            tau0 = -float(table[0, 3])
        elif col("shear_stress_Pa") is not None:
            tau0 = _measured_start(rec, "shear_stress_Pa") or 0.0
    else:  # validate() refuses other tests
        raise RecordingError(f"replay of {test!r} recordings is not supported", path=rec.path)
    return kinds, table, spin, (sa0, sr0, tau0)


def replay(model, recording: Recording, *, substeps_per_row: int | None = None,
           state=None, denoise: bool = True) -> Recording:
    """Reproduce ``recording``'s loading program with ``model``.

    The ``# control:`` line and the controlled columns define the path (e.g. a drained
    triaxial recording drives its ``axial_strain`` with the radial stress held at
    ``cell_pressure_Pa``; a stress-controlled oedometer drives ``axial_stress_Pa`` with zero
    radial strain, holds included). A staged recording (a ``stage`` column and one
    ``# control[k]:`` line per stage) is replayed stage by stage, each under its own control
    from the state where the previous stage ended; a row's stage drives the step from the row
    before it, so the path has no jump at a stage boundary. Rows are one unit of time apart
    when there is no ``time_s`` column. The start is the first replayed row's stress
    (``# K0:`` or isotropic where the lateral stress was not measured; at least 10 Pa
    isotropic) and void ratio, unless a ``state`` is given.

    Zero load. The model has no stiffness at zero stress, so a stress-driven test
    (oedometer driven by ``axial_stress_Pa``, isotropic by ``mean_stress_Pa``) that starts at
    zero load (seating) or is unloaded to zero is replayed above a *seating floor*
    (:func:`seating`): ``max(10 Pa, 3 x the noise deviation of the driven column)``
    (:func:`noise_level`: 0 for a noise-free recording, whose floor is then 10 Pa), or
    ``max(10 Pa, F)`` with a ``# seating_floor_Pa: F`` header line.

    * Seating: the leading rows below the floor are not replayed. The replay starts at the
      first row at or above it, from that row's stress and void ratio (the ``void_ratio``
      column, else ``e0 - (1 + e0) volumetric_strain``); the model rows of the seating repeat
      that start state and are not fitted (``biomassfe.calibration`` and
      ``biomassfe.diagnose`` drop them, :func:`without_seating`).
    * Unloading below the floor: with ``denoise`` (a noisy driven stress) the model follows
      the denoised unloading down to 10 Pa (``P0_DEFAULT``), below which it has no stiffness;
      driven as recorded, the driven stress follows the recording down to the floor and is
      held there while the recorded stress goes on to zero, and the rebound below the floor
      is not modelled. The rows stay in the comparison, so that what is not modelled shows
      as a misfit instead of being hidden.

    The returned header says ``# seating_rows:``, ``# seating_floor_Pa:`` and
    ``# floor_rows:`` (rows whose driven stress was raised to a floor) where a floor applied.

    Noise on the driving channels. A transducer reads the prescribed quantity with noise too,
    and a model driven along every noisy reversal ratchets (its stress drifts in a hold, its
    void ratio compacts in shear). With ``denoise`` (the default) each driving channel whose
    noise is measurable is replaced, stage by stage, by its denoised path
    (:mod:`biomassfe.lab.denoise`: straight segments between the events the data show, held
    exactly where the data hold); the header line ``# denoised:`` says which and how (noise,
    segments, holds, recorded - denoised RMS). Noise-free channels are driven as recorded.

    ``substeps_per_row``: driver steps between two rows; None (default) takes as many as
    keep every step below 1e-3 nominal strain and 5 % relative stress change
    (:func:`auto_substeps`), i.e. one step per row for densely sampled recordings.

    Returns a recording with the same rows and columns, holding the model's values (the
    controlled columns reproduce the recorded ones, above the floor). Header keys are copied,
    with the model's name and parameters added. A failed step raises
    :class:`ConvergenceError` naming the file, the row (1-based, with its line in the file)
    and the time it was driving towards.
    """
    seat = seating(recording, denoise=denoise)
    rec = without_seating(recording, seat)
    k = seat.rows
    prog, offsets = replay_program(rec, substeps_per_row=substeps_per_row, denoise=denoise)
    st = None
    if state is not None:
        st = state.copy()
    else:
        st = model.initial_state(1, prog.initial_local_stress(), prog.e0)
    try:
        hist = simulate(model, prog, st)
    except ConvergenceError as exc:
        raise _replay_failure(recording, rec, k, exc) from exc
    t = rec.columns.get("time_s")
    if t is not None:
        hist.time = np.asarray(t, dtype=float).copy()
    cols = history_columns(hist, list(rec.columns), offsets=offsets)
    if STAGE_COLUMN in cols:
        cols[STAGE_COLUMN] = np.asarray(rec.columns[STAGE_COLUMN], dtype=float).copy()
    if k:
        # the seating rows hold the start state
        for name, v in cols.items():
            if name in ("time_s", STAGE_COLUMN):
                cols[name] = np.asarray(recording.columns[name], dtype=float).copy()
            else:
                cols[name] = np.concatenate([np.full(k, v[0]), v])
    meta = dict(recording.meta)
    meta.update(model_meta(model))
    meta["particle_density_kg_m3"] = recording.meta.get(
        "particle_density_kg_m3", meta.get("particle_density_kg_m3"))
    if meta["particle_density_kg_m3"] is None:
        del meta["particle_density_kg_m3"]
    if seat.column is not None and (k or seat.clamped):
        meta["seating_rows"] = float(k)
        meta["seating_floor_Pa"] = float(seat.floor_Pa)
        meta["floor_rows"] = float(prog.meta.get("floor_rows", len(seat.clamped)))
    if prog.denoised:
        meta["denoised"] = denoising_summary(prog)
    if recording.path:
        meta["replay_of"] = str(recording.path)
    return Recording(test=recording.test, meta=meta, columns=cols)


#: driving channels that are recording columns themselves (a triaxial's driven axial or
#: radial stress is computed from the mean and deviator stress columns, which are responses)
_PLAIN_DRIVEN = {("oedometer", "axial_stress_Pa"), ("oedometer", "axial_strain"),
                 ("triaxial", "axial_strain"), ("isotropic", "mean_stress_Pa"),
                 ("isotropic", "volumetric_strain"), ("simple_shear", "shear_strain"),
                 ("simple_shear", "normal_stress_Pa"), ("simple_shear", "shear_stress_Pa")}


def denoised_copy(recording: Recording) -> tuple[Recording, np.ndarray] | None:
    """``recording`` (without seating rows, :func:`without_seating`) with each denoised
    driving column replaced by its denoised path, and the rows either side of every corner of
    those paths (a subsample that keeps them replays the same path). None where nothing is
    denoised, or where a denoised channel is not a column of its own (a triaxial's stresses).
    """
    rec = without_seating(recording)
    parts = rec.control_stages()
    seat = seating(rec)
    runs = _driven_runs(rec, parts, seat.floor_Pa)
    t = rec.columns.get("time_s")
    cols = {k: np.array(v, dtype=float) for k, v in rec.columns.items()}
    corners: set = set()
    done: set = set()
    from biomassfe.lab.denoise import denoise_path

    for (name, _), (lo, hi, inner, _) in runs.items():
        if (name, lo) in done:
            continue
        done.add((name, lo))
        if (rec.test, name) not in _PLAIN_DRIVEN:
            # a channel computed from response columns: denoised, it cannot be written back
            values = np.asarray(rec.columns["mean_stress_Pa"], dtype=float) + (
                2.0 / 3.0 if name == "axial_stress_Pa" else -1.0 / 3.0) * np.asarray(
                rec.columns["deviator_stress_Pa"], dtype=float)
            if denoise_path(values[lo:hi], None if t is None else np.asarray(t)[lo:hi],
                            inner).applied:
                return None
            continue
        d = denoise_path(cols[name][lo:hi], None if t is None else np.asarray(t)[lo:hi],
                         inner)
        if not d.applied:
            continue
        cols[name][lo:hi] = d.values
        x = np.asarray(t, dtype=float)[lo:hi] if t is not None else np.arange(hi - lo,
                                                                               dtype=float)
        for c in d.corners:
            j = int(np.searchsorted(x, c))
            corners.update(r for r in range(lo + j - 1, lo + j + 2) if lo <= r < hi)
        corners.update({lo, hi - 1})
    if not corners:
        return None
    # measured start values the full recording reads as zero load stay zero in a subsample
    # (whose first rows span too much of the test to estimate their noise)
    driven = {name for name, part in runs if part == 0}  # driven in the first stage
    for name in ("axial_stress_Pa", "radial_stress_Pa", "mean_stress_Pa", "deviator_stress_Pa",
                 "shear_stress_Pa"):
        if name in cols and name not in driven and _measured_start(rec, name) is None:
            cols[name][0] = 0.0
    return rec.copy(columns=cols, path=rec.path), np.array(sorted(corners), dtype=int)


def driving_paths(recording: Recording) -> list[dict]:
    """How a replay drives ``recording``: per denoised driving channel ``{"column", "stages",
    "noise", "segments", "holds", "rms", "corners_s"}`` (stages: None for a one-control
    recording, else ``"k"`` or ``"j-k"``); empty where every channel is driven as recorded."""
    seat = seating(recording)
    prog, _ = replay_program(without_seating(recording, seat))
    return [{"column": name, "stages": number, "noise": float(d.noise),
             "segments": int(d.segments), "holds": int(d.holds), "rms": float(d.rms),
             "corners_s": [float(c) for c in d.corners]}
            for name, number, d in prog.denoised]


def denoising_summary(prog: Program) -> str:
    """One line naming every denoised driving channel of a replay program and how."""
    parts = []
    for name, number, d in prog.denoised:
        unit = "Pa" if name.endswith("_Pa") else ""
        where = name if number is None else f"{name} (stage {number})"
        where = where.replace("(stage ", "(stages ") if "-" in str(number) else where
        parts.append(f"{where}: {d.describe(unit)}")
    return "; ".join(parts)


def _replay_failure(recording: Recording, rec: Recording, k: int,
                    exc: ConvergenceError) -> ConvergenceError:
    """``exc`` restated with the file, the row and its time (``rec`` is ``recording`` less its
    ``k`` seating rows)."""
    if exc.t is None:
        return exc
    t = rec.columns.get("time_s")
    times = np.asarray(t, dtype=float) if t is not None else np.arange(rec.n, dtype=float)
    rel = times - times[0]
    j = int(min(np.searchsorted(rel, exc.t - 1e-9 * max(abs(exc.t), 1.0)), rec.n - 1))
    row = j + k
    line = None if recording.lines is None else recording.lines["rows"][row]
    where = str(recording.path) if recording.path else "<recording>"
    if line is not None:
        where += f":{line}"
    return ConvergenceError(f"{where}: row {row + 1}, t = {times[j]:g} s: {exc}",
                            t=exc.t, row=row)
