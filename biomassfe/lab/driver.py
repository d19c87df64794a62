"""The element lab's driver: one material point through a loading program.

The same model object the solver uses (a :class:`constitutive.MaterialModel`) is driven through
a :class:`~biomassfe.lab.program.Program` one point at a time: the element lab holds no second
copy of the physics.

Kinematics
----------
Inside a step the strain-controlled rates of deformation follow from the nominal targets
(``D_ii dt = ln((1 + H_ii) / F_ii)``, the targets as in :mod:`biomassfe.lab.program`); the
stress-controlled ones are unknowns found by Newton iteration with a finite-difference
Jacobian. All points of one Newton iteration (the current guess and one perturbed copy per
unknown) go through the model in a *single* vectorised ``update`` call, so a step costs about
two model calls.

Spin is zero except in simple shear, where the velocity gradient is ``L = gamma_dot e_y (x) e_x``
(velocity along ``y`` varying along ``x``, ``L_xy = 0``): ``D_xy = L_yx / 2`` and
``W = skew L`` (``W_yx = -W_xy = D_xy``). The model applies the Jaumann correction with this
``W`` (the plugin contract). It is the same simple shear as ``L = gamma_dot e_x (x) e_y`` with the
axes relabelled so that ``x`` is always the loaded direction. With the spin, the prescribed shear
follows ``dF_yx = L_yx F_xx dt`` exactly for the stretch of the normal direction in the step.

In a rotated (and rotating) frame, ``Program.frame`` ``R`` and ``Program.frame_spin`` ``Omega``
(global, skew, 1/s) give ``Q(t) = expm(Omega t) R``; the model then sees ``Q D Q^T`` and
``Q W Q^T + Omega`` and the controls apply to ``Q^T sigma Q``. An objective model must give the
same local response (``tests/lab/test_element_driver.py``).

Convergence is asserted at every step: a Newton iteration that does not meet the stress
tolerance is retried on halved steps and then raises :class:`ConvergenceError` naming the stage,
step and time. Non-finite stresses raise too.
"""

from __future__ import annotations

import math

import numpy as np

from .program import COMPONENTS, FLAT_POSITION, History, LoadStage, Program, ProgramError

_PAIRS = ((0, 0), (1, 1), (2, 2), (0, 1), (1, 2), (0, 2))
_I3 = np.eye(3)


class ConvergenceError(RuntimeError):
    """The mixed-control Newton iteration (or the model) failed at a step.

    ``t``: the program time of the failed step's end, s (None where unknown); ``row``: in a
    replay, the recording's row (0-based) being driven towards when it failed.
    """

    def __init__(self, message: str, *, t: float | None = None, row: int | None = None):
        super().__init__(message)
        self.t = t
        self.row = row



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
                 "flat_unknown", "stress_mask")

    def __init__(self, kinds, shear_spin: str | None):
        self.stress_mask = np.array([k == "stress" for k in kinds])
        self.unknown = [c for c in range(6) if kinds[c] == "stress"]
        self.known = [c for c in range(6) if kinds[c] != "stress"]
        self.known_diag = [c for c in self.known if c < 3]
        self.known_shear = [c for c in self.known if c >= 3]
        self.k = len(self.unknown)
        self.spin = shear_spin is not None
        self.spin_known = self.spin and kinds[3] != "stress"
        self.flat_unknown = [int(FLAT_POSITION[c]) for c in self.unknown]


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
        return self.local_stress().reshape(9)[FLAT_POSITION]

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
            self._unconverged = self.model.update(B, Dg, Wg, dt).unconverged
            Qe = self.Q(t0 + dt)
            sig = (Qe.T @ B.stress @ Qe).reshape(m, 9)
        else:
            self._unconverged = self.model.update(B, D, W, dt).unconverged
            sig = B.stress.reshape(m, 9)
        return B, pairs, sig, D, W

    def _accept(self, ctx, pairs, D, W, d0: list, dt: float, t1: float) -> None:
        for dst, src in pairs:
            src[0] = dst[0]
        st = self.state
        if not (math.isfinite(float(st.stress[0].sum())) and math.isfinite(
                float(st.void_ratio[0]))):
            raise ConvergenceError(f"{self.where}: the model returned a non-finite state at "
                                   f"t = {t1:.6g} s", t=t1)
        if self._unconverged:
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
    def run_stage(self, stage: LoadStage, index: int, rows: list | None) -> None:
        name = stage.name or f"#{index + 1}"
        self.where = f"stage {name!r}"
        if stage.zero_strain:
            self.F = _I3.copy()
        kinds = [c.kind for c in stage.controls]
        ctx = _StageCtx(kinds, stage.shear_spin)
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
                    ctx2 = _StageCtx(kinds2, stage.shear_spin)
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


def _initial_state(model, program: Program, state):
    if state is not None:
        if state.n != 1:
            raise ProgramError(f"the starting state must hold one point, it holds {state.n}")
        return state.copy()
    s = program.initial_local_stress()
    if program.frame is not None:
        R = np.asarray(program.frame, dtype=float)
        s = R @ s @ R.T
    return model.initial_state(1, s, program.e0)


def run_element(model, program: Program, state=None) -> History:
    """Run ``program`` on one material point of ``model``; returns the recorded rows.

    Args:
        model: a :class:`constitutive.MaterialModel`.
        program: the loading program (:mod:`biomassfe.lab.programs` builds the usual ones).
        state: the starting state of one point (default: the program's ``e0`` and initial
            stress). Stress-controlled components are met to ``1e-9 * max(|sigma|, 1 Pa)``.
    """
    st = _initial_state(model, program, state)
    drv = _Driver(model, st, program.frame, program.frame_spin)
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
                   void_ratio=np.array(e), stage=np.array(idx), state=drv.state)
