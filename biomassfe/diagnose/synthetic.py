"""Synthetic recordings with a concealed mechanism: the diagnosis benchmark's generator.

A *case* is three recordings of one material, made by a truth model through the element lab
(:func:`biomassfe.lab.output.run_program`), with Gaussian noise of ``noise`` (1 %) of each
response column's range on every measured (not prescribed) column:

* the truth's base parameters are the named set perturbed at random (a user's material never
  matches the default set): ``phi_c`` +-3 deg, ``h_s`` x/÷ 1.5, ``n`` +-0.04, the limit void
  ratios together x(0.93..1.07), ``alpha`` and ``beta`` x/÷ 1.3;
* a *mechanism case* adds one mechanism of ``constitutive.extensions`` at a random strength
  drawn from its declared strengths (:data:`STRENGTHS`, ranges where the effect is concealed,
  not invisible: after calibration of the base model the normalised RMSE of a case is 1.3-6.6
  times the 1 % noise, median 2.2, so that at most about half of it can be removed); a
  *control* adds none;
* the programs are a lab's, with random levels, rates and hold times, logged at a fixed time
  interval (:func:`lab_suite`): a stress-controlled oedometer with an unload-reload loop and
  three load holds, then either two plane-strain simple-shear tests at one normal stress and
  two shear rates 10-30 times apart (``rates``), or at one rate and two normal stresses 3-5
  times apart (``stresses``), or one simple-shear test and an isotropic compression
  (``isotropic``). A case draws its suite at random, except that rate dependence needs a suite
  with two rates and cohesion one with two normal stresses to be visible at all
  (:data:`SUITES`): a lab looking at a material runs the tests that can show its physics.

The true mismatch windows of a mechanism case are the rows where the mechanism changes the
truth's response (truth vs. truth with the mechanism switched off): the smallest set of rows
holding 80 % of that difference's energy.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

import constitutive
from biomassfe.calibration.fit import default_columns
from biomassfe.lab import programs
from biomassfe.lab.output import run_program
from biomassfe.lab.replay import replay
from biomassfe.recordings import Recording
from constitutive.extensions import REGISTRY

from .fitting import path_columns

#: hidden-mechanism strengths, mechanism -> parameter -> ("log"|"lin", low, high): those of
#: every mechanism that declares some (:class:`constitutive.extensions.Mechanism`)
STRENGTHS: dict[str, dict[str, tuple[str, float, float]]] = {
    m.name: dict(m.strengths) for m in REGISTRY if m.strengths}
#: the mechanisms the benchmark hides, in registry order
MECHANISMS = tuple(STRENGTHS)


@dataclass(frozen=True, kw_only=True)
class Case:
    """One benchmark case: the truth, its noisy recordings and the true mismatch rows."""

    name: str
    mechanism: str | None
    base_set: str
    truth_base: dict[str, float]
    truth_extra: dict[str, float]
    recordings: list[Recording]
    clean: list[Recording]
    true_rows: list[np.ndarray] = field(default_factory=list)
    seed: int = 0
    suite: str = ""

    def as_dict(self) -> dict:
        return {"name": self.name, "mechanism": self.mechanism, "base_set": self.base_set,
                "truth_base": self.truth_base, "truth_extra": self.truth_extra,
                "seed": self.seed, "suite": self.suite,
                "rows": [r.n for r in self.recordings]}


def _draw(rng, kind: str, lo: float, hi: float) -> float:
    if kind == "log":
        return float(math.exp(rng.uniform(math.log(lo), math.log(hi))))
    return float(rng.uniform(lo, hi))


def perturbed_base(start, rng) -> object:
    """The named set perturbed as in the module docstring (always a valid parameter set)."""
    for _ in range(50):
        f = float(rng.uniform(0.93, 1.07))
        kw = dict(phi_c=float(np.clip(start.phi_c + rng.uniform(-3, 3), 20, 60)),
                  h_s=start.h_s * float(math.exp(rng.uniform(-1, 1) * math.log(1.5))),
                  n=float(np.clip(start.n + rng.uniform(-0.04, 0.04), 0.1, 0.8)),
                  e_d0=start.e_d0 * f, e_c0=start.e_c0 * f, e_i0=start.e_i0 * f,
                  alpha=start.alpha * float(math.exp(rng.uniform(-1, 1) * math.log(1.3))),
                  beta=start.beta * float(math.exp(rng.uniform(-1, 1) * math.log(1.3))))
        try:
            return dataclasses.replace(start, **kw)
        except constitutive.ParameterError:
            continue
    return start


#: suites that can show a mechanism at all: rate dependence needs two shear rates, cohesion
#: two normal stresses; the others (and the controls) get either suite at random
SUITES = {"rate_dependence": ("rates",), "cohesion": ("stresses",)}
#: generator profiles: ``lab`` (the default) records as a laboratory does (module docstring);
#: ``classic`` records the measured columns only with noise, a few hundred rows, one control
#: per recording: the cleaner and cheaper problem, the baseline for the lab profile
PROFILES = ("lab", "classic")
#: noise of a driven strain channel: this absolute deviation plus a share (this times the
#: noise level) of its range (an LVDT reads strain far better than a load cell reads stress)
DRIVEN_STRAIN_NOISE = 2e-5
DRIVEN_STRAIN_SHARE = 0.02
#: rows of a lab-profile recording
LAB_ROWS = (1000, 2000)


def lab_suite(rng, base, kind: str | None = None, profile: str = "lab",
              rows: tuple[int, int] = LAB_ROWS) -> tuple[str, list]:
    """The programs of one case, like a lab's (module docstring), for a material with
    ``base`` params.

    ``kind``: ``"rates"`` (two simple-shear tests at one normal stress, shear rates 10-30
    times apart), ``"stresses"`` (two simple-shear tests at one rate, normal stresses 3-5
    times apart), ``"isotropic"`` (one simple-shear test and an isotropic compression); None
    draws one. Every suite starts with the oedometer. ``profile``: see :data:`PROFILES`.
    ``rows``: the range each lab-profile recording's rows are drawn from.
    """
    if profile not in PROFILES:
        raise ValueError(f"unknown generator profile {profile!r}; known: {', '.join(PROFILES)}")
    e_c0, e_i0 = base.e_c0, base.e_i0

    def e0():  # loose as poured: between the critical and the loosest void ratio
        return float(rng.uniform(e_c0 + 0.25 * (e_i0 - e_c0), e_c0 + 0.6 * (e_i0 - e_c0)))

    if kind is None:
        kind = ("rates", "stresses", "isotropic")[int(rng.integers(3))]
    if kind not in ("rates", "stresses", "isotropic"):
        raise ValueError(f"unknown suite {kind!r}; known: rates, stresses, isotropic")
    s1 = float(rng.uniform(12e3, 25e3))
    rate = float(rng.uniform(10.0, 40.0))
    holds = [float(rng.uniform(600, 1800)) for _ in range(3)]
    dt_row = float(rng.uniform(20.0, 40.0))
    sn = float(rng.uniform(3e3, 8e3))
    g = float(math.exp(rng.uniform(math.log(5e-4), math.log(2e-3))))
    gam = float(rng.uniform(0.25, 0.4))
    if profile == "classic":
        levels = (s1, s1 / 4.0, 2.0 * s1, 3.0 * s1, s1 / 2.0)
        hold_s = (holds[0], 0.0, holds[1], holds[2], 0.0)
        oed = programs.oedometer(levels, e0=e0(), hold_s=hold_s, stress_rate_Pa_per_s=rate,
                                 row_interval_s=dt_row)
        ss1 = programs.simple_shear(sn, gam, e0=e0(), rows_per_stage=80, shear_rate_per_s=g)
        if kind == "rates":
            third = programs.simple_shear(sn, gam, e0=e0(), rows_per_stage=80,
                                          shear_rate_per_s=g * float(rng.uniform(10.0, 30.0)))
        elif kind == "stresses":
            third = programs.simple_shear(sn * float(rng.uniform(3.0, 5.0)), gam, e0=e0(),
                                          rows_per_stage=80, shear_rate_per_s=g)
        else:
            third = programs.isotropic(e0=e0(), to_pressure_Pa=float(rng.uniform(20e3, 60e3)),
                                       stress_rate_Pa_per_s=rate, row_interval_s=dt_row)
        return kind, [oed, ss1, third]

    lo, hi = rows

    def rows():
        return int(rng.integers(lo, hi + 1))

    oed = _lab_oedometer(rng, e0(), s1, rate, holds, rows())
    ss1 = _lab_shear(sn, gam, g, e0(), rows(), staged=True)
    sn_b = sn * float(rng.uniform(3.0, 5.0))
    g_b = g * float(rng.uniform(10.0, 30.0))
    p_iso = float(rng.uniform(20e3, 60e3))
    t_iso = (p_iso - programs.P0_DEFAULT) / rate
    iso = programs.isotropic(e0=e0(), to_pressure_Pa=p_iso, stress_rate_Pa_per_s=rate,
                             row_interval_s=t_iso / rows())
    if kind == "rates":
        more = [_lab_shear(sn, gam, g_b, e0(), rows()), iso]
    elif kind == "stresses":
        more = [_lab_shear(sn_b, gam, g, e0(), rows()), iso]
    else:
        more = [iso, _lab_shear(sn_b, gam, g, e0(), rows())]
    return kind, [oed, ss1, *more]


def _lab_oedometer(rng, e0: float, s1: float, rate: float, holds, rows: int):
    """The lab profile's oedometer: from (almost) zero load, strain-rate loading to ``s1``,
    then under load control a hold, an unload-reload loop, a hold, three small cycles, a
    third level with a hold, and the unloading to almost zero; ``# control[k]:`` per stage."""
    from biomassfe.lab.program import HELD, Program, Stop, make_stage, strain, stress

    small = 0.1 * 2.0 * s1
    levels = [s1 / 4.0, 2.0 * s1]
    for _ in range(3):
        levels += [2.0 * s1 - small, 2.0 * s1]
    levels += [3.0 * s1, 0.01 * s1]
    hold = {0: holds[1], 7: holds[2]}  # after the reload to 2 s1 and at 3 s1
    # the stress-controlled part fixes the row interval; the strain-rate loading to s1 is
    # given the time a stress ramp at ``rate`` would take
    path = [s1, *levels]
    t_stress = sum(abs(b - a) for a, b in zip(path[:-1], path[1:], strict=True)) / rate
    t_load = s1 / rate
    total = t_load + holds[0] + t_stress + sum(hold.values())
    dt = total / rows
    strain_rate = float(rng.uniform(0.5, 2.0)) * 0.1 / t_load  # ~10 % strain to s1, /÷ 2
    stages = [make_stage(4.0 * t_load, rows=max(int(4.0 * t_load / dt), 1), substeps=2,
                         stop=Stop("xx", -s1), name="strain-rate loading",
                         xx=strain(rate=-strain_rate)),
              make_stage(holds[0], rows=max(int(holds[0] / dt), 1), name="hold", xx=HELD)]
    current = s1
    for i, level in enumerate(levels):
        T = abs(level - current) / rate
        fr, subs = programs._stress_stage_rows(current, level, T, 2, dt,
                                               programs.DEFAULT_MAX_STRESS_STEP)
        stages.append(make_stage(T, rows=fr, substeps=subs, name=f"to {level:.0f} Pa",
                                 xx=stress(-level)))
        if i in hold:
            stages.append(make_stage(hold[i], rows=max(int(hold[i] / dt), 1), name="hold",
                                     xx=HELD))
        current = level
    controls = ("axial_strain; radial_strain zero (strain-rate loading)",) + tuple(
        "axial_stress; radial_strain zero" for _ in stages[1:])
    return Program(test="oedometer", stages=tuple(stages), e0=float(e0),
                   stage_controls=controls, name="oedometer")


def _lab_shear(sn: float, gam: float, g: float, e0: float, rows: int, staged: bool = False):
    """Plane-strain simple shear of ``rows`` rows; ``staged``: with its consolidation recorded
    (the normal stress rising from a tenth of ``sn``, then constant while shearing)."""
    from biomassfe.lab.program import FIXED, HELD, Program, make_stage, strain, stress

    if not staged:
        return programs.simple_shear(sn, gam, e0=e0, rows_per_stage=rows, shear_rate_per_s=g)
    n_cons = max(rows // 8, 30)
    T_cons = 0.9 * sn / 20.0  # at 20 Pa/s
    stages = (make_stage(T_cons, rows=n_cons, substeps=2, shear_spin="xy",
                         name="consolidation", xx=stress(-sn), xy=FIXED),
              # the shear strain u/h0 from the height at the first row (the recording format)
              make_stage(gam / g, rows=rows - n_cons, shear_spin="xy", name="shear",
                         xx=HELD, xy=strain(rate=-g)))
    controls = ("shear_strain; normal_stress recorded; lateral_strain zero (consolidation)",
                "shear_strain; normal_stress constant; lateral_strain zero (shearing)")
    return Program(test="simple_shear", stages=stages, e0=float(e0), p0=0.1 * sn,
                   stage_controls=controls, meta={"normal_stress_Pa": float(sn)},
                   name="simple shear")


def add_noise(rec: Recording, rng, level: float, *, driven: bool = True) -> Recording:
    """Gaussian noise on every column but time and the stage number: ``level`` x range on the
    measured columns and on driven stresses; a driven strain gets
    :data:`DRIVEN_STRAIN_NOISE` + :data:`DRIVEN_STRAIN_SHARE` x ``level`` x range. With
    ``driven`` False the driven (prescribed) columns are left exact (the classic profile)."""
    path = set(path_columns(rec))
    cols = {}
    for c, v in rec.columns.items():
        v = np.asarray(v, dtype=float)
        if c in ("time_s", "stage") or np.ptp(v) <= 0 or (c in path and not driven):
            cols[c] = v.copy()
            continue
        sd = level * float(np.ptp(v))
        if c in path and not c.endswith("_Pa"):
            sd = DRIVEN_STRAIN_NOISE + DRIVEN_STRAIN_SHARE * sd
        cols[c] = v + rng.normal(0.0, sd, v.shape)
    if "void_ratio" in cols:
        cols["void_ratio"] = np.maximum(cols["void_ratio"], 1e-3)
    return rec.copy(columns=cols)


def true_rows(clean: Recording, clean_off: Recording, share: float = 0.8) -> np.ndarray:
    """Rows holding ``share`` of the energy of the mechanism's effect on the compared columns."""
    cols = default_columns(clean)
    e = np.zeros(clean.n)
    for c in cols:
        d = (np.asarray(clean.columns[c]) - np.asarray(clean_off.columns[c])) / (
            float(np.ptp(clean.columns[c])) or 1.0)
        e += d * d
    order = np.argsort(-e)
    tot = float(e.sum())
    mask = np.zeros(clean.n, dtype=bool)
    if tot <= 0:
        return mask
    acc = np.cumsum(e[order]) / tot
    k = int(np.searchsorted(acc, share)) + 1
    mask[order[:k]] = True
    return mask


def make_case(mechanism: str | None, seed: int, *, base_set: str = "pine-as-ground",
              model: str = "hypoplastic", noise: float = 0.01, index: int = 0,
              variant: bool = False, profile: str = "lab",
              rows: tuple[int, int] = LAB_ROWS) -> Case:
    """One case (module docstring); everything follows from ``seed``.

    ``profile``: how the recordings are made (:data:`PROFILES`); ``rows``: the range of a
    lab-profile recording's rows.

    ``variant``: hide the mechanism as written differently (:mod:`.variants`) instead of the
    library's (mechanisms without a variant keep the library's).
    """
    from constitutive.extensions import extend

    from .variants import VARIANTS

    rng = np.random.default_rng(seed)
    start = constitutive.load_parameters(base_set, model=model)
    last = None
    # a draw whose truth the lab cannot run (e.g. a sample compressed beyond what the grains
    # take) is redrawn: the case must be a recording a lab could have made
    for _attempt in range(8):
        base = perturbed_base(start, rng)
        choices = SUITES.get(mechanism or "", ("rates", "stresses", "isotropic"))
        kind, progs = lab_suite(rng, base, choices[int(rng.integers(len(choices)))], profile,
                                 rows)
        base_model = constitutive.model_class(model)(base)
        extra: dict[str, float] = {}
        truth = base_model
        if mechanism is not None and variant and mechanism in VARIANTS:
            cls, draws = VARIANTS[mechanism]
            extra = {k: _draw(rng, *spec) for k, spec in draws.items()}
            truth = cls(base_model, **extra)
        elif mechanism is not None:
            extra = {k: _draw(rng, *spec) for k, spec in STRENGTHS[mechanism].items()}
            truth = extend(base_model, mechanism, **extra)
        try:
            clean = [run_program(truth, p) for p in progs]
            # the truth with the mechanism off, along the truth's own path (a stage ended by
            # a stop ends elsewhere for another model: a program would give other rows)
            offs = [replay(base_model, r, denoise=False) for r in clean] if mechanism \
                else None
        except Exception as exc:  # noqa: BLE001 - redraw
            last = exc
            continue
        break
    else:
        raise RuntimeError(f"no runnable case for {mechanism!r} with seed {seed}: {last}")
    noisy, rows = [], []
    noise_rng = np.random.default_rng(seed + 7919)
    for k, rec in enumerate(clean):
        noisy.append(add_noise(rec, noise_rng, noise, driven=profile == "lab"))
        rows.append(true_rows(rec, offs[k]) if offs else np.zeros(rec.n, dtype=bool))
    names = [f"{p.test}_{k + 1}" for k, p in enumerate(progs)]
    for r, nm in zip(noisy, names, strict=True):
        r.path = f"{nm}.csv"
        r.meta["synthetic"] = "biomassfe.diagnose.synthetic"
    base_vals = {f.name: getattr(base, f.name) for f in dataclasses.fields(base)
                 if isinstance(getattr(base, f.name), float)}
    label = (mechanism or "control") + ("~variant" if variant and mechanism in VARIANTS else "")
    return Case(name=f"{label}-{index + 1}", mechanism=mechanism, base_set=base_set,
                truth_base=base_vals, truth_extra=extra, recordings=noisy, clean=clean,
                true_rows=rows, seed=seed, suite=kind)
