"""Signatures: features of the mismatch that point to a physics, read off recording vs model.

Where the residual energy lives says *where* the model misses; a signature says *how*, in the
terms a laboratory engineer uses, and which mechanism of the library has that physics:

``early peak`` / ``late peak`` (simple shear, triaxial)
    the calibrated model reaches its peak shear (deviator) stress at less than 0.6 times (more
    than 1.6 times) the strain of the recorded peak. Soft particles deform before the skeleton
    mobilises its strength, so a rigid-particle model peaks too early (thesis sec. 2.4.4) ->
    ``particle_compliance``.
``creep in holds`` (any test with holds)
    during a hold a measured column (a strain under a held stress, or a stress relaxing or
    redistributing) moves by more than 4 noise standard deviations while the model's moves by
    less than a third of that -> ``creep``.
``soft unloading`` / ``stiff unloading`` (unloading and reloading branches)
    over a branch after a reversal the model's response changes by more than 1.5 times (less
    than 0.67 times) the recorded change, the difference exceeding 4 noise standard deviations.
    Hypoplasticity has the same stiffness after a reversal as on a long loading path, so it
    unloads too softly (thesis sec. 2.2.2, Niemunis & Herle 1997) -> ``small_strain_stiffness``.
``rate effect`` (two tests of one kind at rates three or more times apart)
    the recorded large-strain stress ratio differs between the fast and the slow test by more
    than the model's difference plus 3 % -> ``rate_dependence``.
``low-stress strength`` (shear tests at normal stresses two or more times apart)
    the recorded large-strain stress ratio at the lower normal stress exceeds the one at the
    higher stress by more than the model's difference plus 3 % -> ``cohesion``.

The mechanism a feature points to is the one whose declaration lists it among its hints
(:data:`constitutive.extensions.REGISTRY`); a feature no mechanism lists points nowhere.

The model's curves are the recording plus the residual (``sim = rec + r range``), so no replay
is needed. Signatures are reported with every structured mismatch and name the physics in an
``unexplained`` verdict; they never decide a verdict on their own.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from constitutive.extensions import REGISTRY

from .fitting import path_columns
from .locate import driving_rate, segments

_SHEAR = ("shear_stress_Pa", "deviator_stress_Pa")
_HOLD_RESPONSE = ("axial_strain", "void_ratio", "volumetric_strain", "shear_strain")
_NORMAL = ("normal_stress_Pa", "mean_stress_Pa")


@dataclass(frozen=True, kw_only=True)
class Signature:
    """One feature of the mismatch: where (``file``), the recorded and the model's value of the
    feature, the mechanism it points to (``hint``, None: none) and a sentence."""

    feature: str
    file: str
    recorded: float
    model: float
    hint: str | None
    text: str

    def as_dict(self) -> dict:
        return {"feature": self.feature, "file": self.file, "recorded": self.recorded,
                "model": self.model, "hint": self.hint, "text": self.text}


def hint_for(feature: str) -> str | None:
    """The mechanism whose declaration lists ``feature`` among its hints (None: none does)."""
    return next((m.name for m in REGISTRY if feature in m.hints), None)


def _smooth(v: np.ndarray, k: int = 5) -> np.ndarray:
    if v.size < k:
        return v
    ker = np.ones(k) / k
    pad = np.concatenate([np.full(k // 2, v[0]), v, np.full(k // 2, v[-1])])
    return np.convolve(pad, ker, mode="valid")


def _model_column(rec, block, cols, name):
    if name not in cols:
        return None
    j = cols.index(name)
    y = np.asarray(rec.columns[name], dtype=float)
    rg = float(np.ptp(y)) or float(np.abs(y).max()) or 1.0
    return y + block[j] * rg, rg


def _peak_strain(x: np.ndarray, y: np.ndarray) -> float | None:
    s = _smooth(np.abs(y))
    k = int(np.argmax(s))
    if k >= len(s) - 3 or s[k] - s[k:].min() <= 0.03 * max(s[k], 1e-300):
        return None
    return float(abs(x[k] - x[0]))


def signatures(recordings: Sequence, blocks: Sequence[np.ndarray], columns: Sequence[list],
               sigmas: Sequence[Sequence[float]], names: Sequence[str]) -> list[Signature]:
    """All signatures found (module docstring)."""
    out: list[Signature] = []
    for k, rec in enumerate(recordings):
        cols = list(columns[k])
        name = names[k]
        path = path_columns(rec)
        x = np.asarray(rec.columns[path[0]], dtype=float) if path else np.arange(rec.n, float)
        # peaks
        for c in _SHEAR:
            m = _model_column(rec, blocks[k], cols, c)
            if m is None or rec.test not in ("simple_shear", "triaxial"):
                continue
            y = np.asarray(rec.columns[c], dtype=float)
            e_rec = _peak_strain(x, y)
            e_mod = _peak_strain(x, m[0])
            if e_rec and e_mod:
                ratio = e_mod / e_rec
                if ratio < 0.6 or ratio > 1.6:
                    feature = "early peak" if ratio < 0.6 else "late peak"
                    out.append(Signature(
                        feature=feature, file=name, recorded=e_rec, model=e_mod,
                        hint=hint_for(feature),
                        text=f"the model peaks at {100 * e_mod:.2g} % strain where "
                             f"{name} peaks at {100 * e_rec:.2g} %"))
        # holds and unloading branches
        segs = segments(rec)
        # holds: any measured column that moves while the model's stays (strain growing under
        # a held stress, or a stress relaxing or redistributing)
        for i0, i1, act, _tags in segs:
            a = max(i0 - 1, 0)
            if act != "hold" or i1 - a < 3:
                continue
            n_end = min(3, (i1 - a + 1) // 2)
            for j, c in enumerate(cols):
                if c in path:
                    continue
                y = np.asarray(rec.columns[c], dtype=float)
                ym, rg = _model_column(rec, blocks[k], cols, c)
                d_rec = (y[i1 - n_end + 1:i1 + 1].mean() - y[a:a + n_end].mean()) / rg
                d_mod = (ym[i1 - n_end + 1:i1 + 1].mean() - ym[a:a + n_end].mean()) / rg
                if abs(d_rec) > 4 * float(sigmas[k][j]) and abs(d_mod) < abs(d_rec) / 3:
                    out.append(Signature(
                        feature="creep in holds", file=name, recorded=d_rec * rg,
                        model=d_mod * rg, hint=hint_for("creep in holds"),
                        text=f"{c} moves by {d_rec * rg:.3g} during a hold of {name}, the "
                             f"model by {d_mod * rg:.3g}"))
                    break
        resp = next((c for c in _HOLD_RESPONSE if c in cols and c not in path), None)
        if resp is None:
            continue
        j = cols.index(resp)
        sig = float(sigmas[k][j])
        y = np.asarray(rec.columns[resp], dtype=float)
        ym, rg = _model_column(rec, blocks[k], cols, resp)
        # unloading: whole unloading branches (reversal + unloading rows)
        acts = ["unloading" if a_ in ("unloading", "reversal") and _branch_down(rec, i)
                else a_ for i, a_ in enumerate(_row_acts(segs, rec.n))]
        i = 1
        while i < rec.n:
            if acts[i] != "unloading":
                i += 1
                continue
            j0 = i
            while i < rec.n and acts[i] == "unloading":
                i += 1
            a, b = j0 - 1, i - 1
            if b - a < 3:
                continue
            d_rec = (y[b] - y[a]) / rg
            d_mod = (ym[b] - ym[a]) / rg
            if abs(d_rec - d_mod) > 4 * sig * np.sqrt(2) and abs(d_rec) > 2 * sig:
                r = d_mod / d_rec if d_rec != 0 else np.inf
                if r > 1.5 or r < 0.67:
                    feature = "soft unloading" if r > 1.5 else "stiff unloading"
                    out.append(Signature(
                        feature=feature, file=name, recorded=d_rec * rg, model=d_mod * rg,
                        hint=hint_for(feature),
                        text=f"on unloading {resp} changes by {d_mod * rg:.3g} in the model "
                             f"and {d_rec * rg:.3g} in {name}"))
    out += _pairs(recordings, blocks, columns, names)
    return out


def _row_acts(segs, n):
    acts = [""] * n
    for i0, i1, act, _ in segs:
        for i in range(i0, i1 + 1):
            acts[i] = act
    return acts


def _branch_down(rec, i) -> bool:
    path = path_columns(rec)
    if not path:
        return False
    v = np.asarray(rec.columns[path[0]], dtype=float)
    return i > 0 and v[i] < v[i - 1]


def _ratio_at_large_strain(rec, block, cols):
    c = next((c for c in _SHEAR if c in cols), None)
    nrm = next((n for n in _NORMAL if n in rec.columns), None)
    if c is None:
        return None
    y = np.asarray(rec.columns[c], dtype=float)
    m, _ = _model_column(rec, block, cols, c)
    if nrm is not None:
        s = np.asarray(rec.columns[nrm], dtype=float)
    else:
        s = np.full(rec.n, float(rec.meta.get("normal_stress_Pa",
                                                 rec.meta.get("cell_pressure_Pa", 1.0))))
    tail = slice(int(0.8 * rec.n), rec.n)
    den = np.maximum(np.abs(s[tail]), 1e-300)
    return float(np.mean(np.abs(y[tail]) / den)), float(np.mean(np.abs(m[tail]) / den)), float(
        np.mean(np.abs(s[tail])))


def _contrast(out, info, names, first, second, feature, text) -> None:
    """Append the signature ``feature`` when the recordings' stress-ratio difference between
    tests ``first`` and ``second`` exceeds the model's by 3 % of ``second``'s ratio."""
    d_rec = info[first][0] - info[second][0]
    d_mod = info[first][1] - info[second][1]
    if d_rec - d_mod > 0.03 * info[second][0]:
        out.append(Signature(feature=feature, file=f"{names[first]} vs {names[second]}",
                             recorded=d_rec, model=d_mod, hint=hint_for(feature),
                             text=text.format(rec=d_rec, mod=d_mod)))


def _pairs(recordings, blocks, columns, names) -> list[Signature]:
    out = []
    shear = [k for k, r in enumerate(recordings) if r.test in ("simple_shear", "triaxial")]
    info = {k: _ratio_at_large_strain(recordings[k], blocks[k], list(columns[k])) for k in shear}
    rates = {k: driving_rate(recordings[k]) for k in shear}
    for a in shear:
        for b in shear:
            if a >= b or info[a] is None or info[b] is None:
                continue
            if recordings[a].test != recordings[b].test:
                continue
            sa, sb = info[a][2], info[b][2]
            qa, qb = rates[a], rates[b]
            same_stress = max(sa, sb) < 1.5 * min(sa, sb)
            if qa and qb and same_stress and max(qa, qb) >= 3 * min(qa, qb):
                fast, slow = (a, b) if qa > qb else (b, a)
                _contrast(out, info, names, fast, slow, "rate effect",
                          "the faster test is stronger by {rec:.3f} in stress ratio, the model "
                          "by {mod:.3f}")
            if max(sa, sb) >= 2 * min(sa, sb) and (not qa or not qb or
                                                   max(qa, qb) < 3 * min(qa, qb)):
                lo, hi = (a, b) if sa < sb else (b, a)
                _contrast(out, info, names, lo, hi, "low-stress strength",
                          "the stress ratio at the lower normal stress is higher by {rec:.3f}, "
                          "in the model by {mod:.3f}")
    return out
