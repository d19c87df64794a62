"""Where does the mismatch live, and what was the material doing there?

Each recording is cut into *windows* of rows that share one activity, read from the recording
alone (its loading path and response, not from the simulation):

``hold``
    time advances while the driven quantity moves at a hundredth of its usual rate or less
    (creep under a held stress, relaxation under a held strain);
``loading`` / ``unloading`` / ``reloading``
    the driven quantity increases / decreases / increases again below its earlier maximum;
``reversal``
    the first quarter (in the driven quantity) of a branch that starts with a sign change of
    the increment: where stiffness after a reversal shows;
``start``, ``pre-peak``, ``post-peak``, ``large strain``
    monotonic shearing (simple shear, triaxial): the first tenth of the driven range (or half
    the strain to an earlier peak), the rows before and after the peak of the shear (deviator)
    stress, the last third of the range.

Windows carry tags: ``low stress`` (stress level below a fifth of the recording's largest),
``high rate`` / ``low rate`` (a recording driven at least twice as fast / slow as the geometric
mean rate of the tests of its kind).

Residual energy per row is ``sum_c r_c^2 - sum_c sigma_c^2`` (normalised residuals minus the
noise floor of each column, floored at 0), so that a share measures structure, not noise. A
window's ``share`` is its energy over the energy of all recordings.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from .fitting import path_columns

_STRESS_LEVEL = ("axial_stress_Pa", "mean_stress_Pa", "normal_stress_Pa")
_SHEAR_RESPONSE = ("shear_stress_Pa", "deviator_stress_Pa")
#: a driven increment below this fraction of the driven range is "no change" (a hold)
HOLD_TOL = 2e-4
#: the part of a branch after a reversal labelled ``reversal``
REVERSAL_PART = 0.25


@dataclass(frozen=True, kw_only=True)
class Window:
    """A run of rows with one activity; ``start``/``end`` on ``axis`` (a column or ``row``)."""

    file: str
    recording: int
    activity: str
    tags: list[str]
    axis: str
    start: float
    end: float
    rows: tuple[int, int]
    energy: float = 0.0
    share: float = 0.0
    extra: dict = field(default_factory=dict)

    @property
    def label(self) -> str:
        return ", ".join([self.activity] + self.tags)

    def as_dict(self) -> dict:
        return {"file": self.file, "axis": self.axis, "start": float(self.start),
                "end": float(self.end), "share": float(self.share), "activity": self.activity,
                "tags": list(self.tags), "rows": [int(self.rows[0]), int(self.rows[1])]}


def axis_of(rec) -> str:
    """``time_s`` when recorded, else the driven column, else ``row``."""
    if "time_s" in rec.columns and np.ptp(rec.columns["time_s"]) > 0:
        return "time_s"
    cols = path_columns(rec)
    return cols[0] if cols else "row"


def axis_values(rec, axis: str) -> np.ndarray:
    if axis == "row":
        return np.arange(rec.n, dtype=float)
    return np.asarray(rec.columns[axis], dtype=float)


def driven_values(rec) -> np.ndarray | None:
    cols = path_columns(rec)
    if not cols:
        return None
    c = cols[0]
    if rec.test == "triaxial" and c == "mean_stress_Pa":  # stress-driven: axial stress
        return rec.columns["mean_stress_Pa"] + 2.0 / 3.0 * rec.columns["deviator_stress_Pa"]
    return np.asarray(rec.columns[c], dtype=float)


def driving_rate(rec) -> float | None:
    """Median |d driven / dt| over the moving rows (None without time)."""
    v = driven_values(rec)
    if v is None or "time_s" not in rec.columns:
        return None
    t = np.asarray(rec.columns["time_s"], dtype=float)
    dv, dt = np.diff(v), np.diff(t)
    ok = (dt > 0) & (np.abs(dv) > HOLD_TOL * max(np.ptp(v), 1e-300))
    if not ok.any():
        return None
    return float(np.median(np.abs(dv[ok] / dt[ok])))


def activities(rec) -> list[str]:
    """The activity of every row (row ``i`` describes the interval from row ``i-1``)."""
    n = rec.n
    v = driven_values(rec)
    if v is None or n < 3:
        return ["loading"] * n
    span = max(float(np.ptp(v)), 1e-300)
    has_time = "time_s" in rec.columns
    dv = np.diff(v)
    moving = np.abs(dv) > HOLD_TOL * span
    if has_time:
        # a hold: the driven quantity moves at a hundredth of its usual rate or less
        rate = np.abs(dv) / np.maximum(np.diff(np.asarray(rec.columns["time_s"], float)), 1e-300)
        usual = float(np.median(rate[moving])) if moving.any() else 0.0
        moving = (rate > 0.01 * usual) | (np.abs(dv) > 2e-3 * span)
    sign = np.where(moving, np.sign(dv), 0.0)
    monotonic = (sign >= 0).all() or (sign <= 0).all()
    out = ["loading"] * n
    if monotonic and rec.test in ("simple_shear", "triaxial"):
        return _shear_phases(rec, v)
    vmax = v[0]
    branch = 0  # 0: the first branch of the test; each reversal starts a new one
    branch_v0 = v[0]
    last = 0.0
    for i in range(1, n):
        s = sign[i - 1]
        if s == 0.0:
            out[i] = "hold" if has_time else out[i - 1]
            continue
        if last != 0.0 and s != last:
            branch += 1
            branch_v0 = v[i - 1]
        last = s
        if s > 0:
            act = "loading" if v[i] >= vmax - HOLD_TOL * span else "reloading"
        else:
            act = "unloading"
        if branch > 0 and abs(v[i] - branch_v0) <= REVERSAL_PART * _branch_extent(
                v, i, branch_v0, s):
            act = "reversal"
        vmax = max(vmax, v[i])
        out[i] = act
    out[0] = out[1]
    return out


def _branch_extent(v: np.ndarray, i: int, v0: float, s: float) -> float:
    # how far the branch through row i goes before the increment changes sign
    j = i
    n = len(v)
    while j + 1 < n and (v[j + 1] - v[j]) * s >= 0:
        j += 1
    return max(abs(v[j] - v0), 1e-300)


def _shear_phases(rec, v: np.ndarray) -> list[str]:
    n = rec.n
    resp = next((rec.columns[c] for c in _SHEAR_RESPONSE if c in rec.columns), None)
    a = np.abs(v - v[0])
    span = max(float(a.max()), 1e-300)
    ipk = None
    if resp is not None:
        r = np.abs(np.asarray(resp, dtype=float))
        k = int(np.argmax(r))
        # a peak: the response falls after it by more than 2 % of its value
        if k < n - 3 and r[k] - r[k:].min() > 0.02 * max(r[k], 1e-300):
            ipk = k
    # the start of shearing: the first tenth of the range, or half the strain to an early peak
    start = 0.1 * span if ipk is None else min(0.1 * span, 0.5 * a[ipk])
    out = []
    for i in range(n):
        if a[i] <= start:
            out.append("start")
        elif ipk is not None and i <= ipk:
            out.append("pre-peak")
        elif a[i] >= (2.0 / 3.0) * span:
            out.append("large strain")
        elif ipk is not None:
            out.append("post-peak")
        else:
            out.append("pre-peak" if resp is not None and i < n - 1 else "loading")
    return out


def stress_level(rec) -> np.ndarray | None:
    for c in _STRESS_LEVEL:
        if c in rec.columns:
            return np.asarray(rec.columns[c], dtype=float)
    return None


def segments(rec, rate_tag: str | None = None) -> list[tuple[int, int, str, list[str]]]:
    """Runs of rows ``(first, last, activity, tags)`` covering the recording."""
    acts = activities(rec)
    s = stress_level(rec)
    low = None
    if s is not None and np.max(np.abs(s)) > 0:
        low = np.abs(s) < 0.2 * np.max(np.abs(s))
    keys = [(a, bool(low[i]) if low is not None else False) for i, a in enumerate(acts)]
    out = []
    i0 = 0
    for i in range(1, len(keys) + 1):
        if i == len(keys) or keys[i] != keys[i0]:
            act, lo = keys[i0]
            tags = (["low stress"] if lo else []) + ([rate_tag] if rate_tag else [])
            out.append((i0, i - 1, act, tags))
            i0 = i
    return out


def rate_tags(recordings: Sequence) -> list[str | None]:
    """``high rate`` / ``low rate`` per recording: driven at least twice as fast / slow as the
    geometric mean rate of the tests of its kind (two tests 4 or more times apart get one tag
    each)."""
    rates = [driving_rate(r) for r in recordings]
    out: list[str | None] = [None] * len(recordings)
    for i, r in enumerate(recordings):
        same = [rates[j] for j, q in enumerate(recordings) if q.test == r.test and rates[j]]
        if rates[i] is None or len(same) < 2:
            continue
        gm = float(np.exp(np.mean(np.log(same))))
        if rates[i] >= 2.0 * gm:
            out[i] = "high rate"
        elif rates[i] <= gm / 2.0:
            out[i] = "low rate"
    return out


def row_energy(block: np.ndarray, sigmas: Sequence[float]) -> np.ndarray:
    """Excess residual energy per row: ``sum_c r_c^2 - sum_c sigma_c^2``, floored at 0."""
    b = np.asarray(block, dtype=float)
    e = np.sum(b * b, axis=0) - float(np.sum(np.square(sigmas)))
    return np.maximum(e, 0.0)


def locate(recordings: Sequence, blocks: Sequence[np.ndarray],
           sigmas: Sequence[Sequence[float]], names: Sequence[str] | None = None
           ) -> list[Window]:
    """All windows of all recordings with their energy and share (sorted by share)."""
    tags = rate_tags(recordings)
    energies = [row_energy(b, s) for b, s in zip(blocks, sigmas, strict=True)]
    total = float(sum(e.sum() for e in energies))
    if total <= 0:  # nothing above the noise: shares of the raw energy
        energies = [np.sum(np.asarray(b) ** 2, axis=0) for b in blocks]
        total = float(sum(e.sum() for e in energies)) or 1.0
    out = []
    for k, rec in enumerate(recordings):
        name = names[k] if names else (rec.path or f"recording {k + 1}")
        ax = axis_of(rec)
        x = axis_values(rec, ax)
        for i0, i1, act, tg in segments(rec, tags[k]):
            # a window spans from the row before it (where its interval starts) to its last row
            a = max(i0 - 1, 0)
            e = float(energies[k][i0:i1 + 1].sum())
            out.append(Window(file=str(name), recording=k, activity=act, tags=list(tg),
                              axis=ax, start=float(x[a]), end=float(x[i1]), rows=(i0, i1),
                              energy=e, share=e / total))
    out.sort(key=lambda w: -w.share)
    return out


def main_windows(windows: Sequence[Window], cover: float = 0.9, min_share: float = 0.03,
                 limit: int = 8) -> list[Window]:
    """The windows that together carry ``cover`` of the energy (each at least ``min_share``)."""
    out = []
    acc = 0.0
    for w in windows:
        if acc >= cover or len(out) >= limit or w.share < min_share:
            break
        out.append(w)
        acc += w.share
    return out


def activity_summary(recordings: Sequence, windows: Sequence[Window]) -> list[dict]:
    """Energy share and row fraction per activity label (all recordings), largest share first.

    ``concentration`` = share / row fraction: > 1 where the mismatch is denser than average.
    """
    n_all = sum(r.n for r in recordings)
    acc: dict[str, dict] = {}
    for w in windows:
        d = acc.setdefault(w.activity, {"activity": w.activity, "share": 0.0, "rows": 0})
        d["share"] += w.share
        d["rows"] += w.rows[1] - w.rows[0] + 1
    out = []
    for d in acc.values():
        frac = d["rows"] / max(n_all, 1)
        out.append({"activity": d["activity"], "share": d["share"], "row_fraction": frac,
                    "concentration": d["share"] / frac if frac > 0 else 0.0})
    out.sort(key=lambda d: -d["share"])
    return out
