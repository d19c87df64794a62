"""Named element tests as loading programs (inputs SI, compression positive).

Each function returns a :class:`~biomassfe.lab.program.Program` for
:func:`~biomassfe.lab.output.run_program`. Arguments carry their unit in the name; stresses
and strains are compression positive as in the laboratory (the conversion to the models'
tension-positive convention happens here, at the boundary). Invalid arguments raise
:class:`~biomassfe.lab.program.ProgramError` naming the argument, its value and the allowed
range.

Every test starts from an isotropic stress ``p0_Pa`` (default 10 Pa: the hypoplastic model
has no stiffness at zero stress) or a K0 state (``K0`` = lateral/axial stress
ratio), at void ratio ``e0``; the drained triaxial test starts at the cell pressure unless
``consolidate=True``.

Time is nominal (the hypoplastic model is rate independent): loading proceeds at
``strain_rate_per_s`` or ``stress_rate_Pa_per_s``; rows are written every ``row_interval_s``
seconds when given, else at ``rows_per_stage`` points per stage (geometrically spaced in
stress for stress-controlled loading, so that e-log p plots are evenly sampled). Driver steps
are limited to ``max_strain_step`` of nominal strain or ``max_stress_step`` relative stress
change.

Control lines written (grammar in :mod:`biomassfe.recordings`):

=====================================  ===================================================
program                                ``# control:``
=====================================  ===================================================
oedometer, control="stress"            ``axial_stress; radial_strain zero``
oedometer, control="strain"            ``axial_strain; radial_strain zero``
isotropic, control="stress"            ``mean_stress; isotropic``
isotropic, control="strain"            ``volumetric_strain; isotropic``
triaxial                               ``axial_strain; radial_stress constant (drained
                                       compression)`` (or ``extension``)
simple_shear                           ``shear_strain; normal_stress constant; lateral_strain
                                       zero`` (``normal_stress recorded`` with a pre-shear)
=====================================  ===================================================
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from .program import (
    FIXED,
    HELD,
    P0_DEFAULT,
    Program,
    ProgramError,
    Stop,
    make_stage,
    strain,
    stress,
)

DEFAULT_STRAIN_RATE = 1e-4  # 1/s
DEFAULT_STRESS_RATE = 1e3  # Pa/s
DEFAULT_ROWS = 40
DEFAULT_MAX_STRAIN_STEP = 5e-4
DEFAULT_MAX_STRESS_STEP = 0.02
DEFAULT_ROW_STRAIN = 2.5e-4


def _check(name: str, value, lo=None, hi=None, *, unit: str = "", lo_open: bool = True,
           hi_open: bool = True, integer: bool = False) -> float:
    """Return ``value`` as float (int) or raise ProgramError naming it and its range."""
    left = "(" if lo_open else "["
    right = ")" if hi_open else "]"
    rng = (f"{left}{'-inf' if lo is None else f'{lo:g}'}, "
           f"{'inf' if hi is None else f'{hi:g}'}{right}{' ' + unit if unit else ''}")
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ProgramError(f"argument {name!r} = {value!r} is invalid; allowed: a number in "
                           f"{rng}") from None
    bad = not math.isfinite(v)
    if lo is not None:
        bad |= v <= lo if lo_open else v < lo
    if hi is not None:
        bad |= v >= hi if hi_open else v > hi
    if integer and not bad:
        bad = v != int(v)
    if bad:
        kind = "an integer" if integer else "a number"
        raise ProgramError(f"argument {name!r} = {value!r} is invalid; allowed: {kind} in {rng}")
    return int(v) if integer else v


def _common(e0, p0_Pa, K0, rows_per_stage, max_strain_step, max_stress_step, row_interval_s):
    _check("e0", e0, 0.0, None)
    _check("p0_Pa", p0_Pa, 0.0, None, unit="Pa")
    _check("K0", K0, 0.0, None)
    _check("rows_per_stage", rows_per_stage, 1, None, lo_open=False, integer=True)
    _check("max_strain_step", max_strain_step, 0.0, 0.1, hi_open=False)
    _check("max_stress_step", max_stress_step, 0.0, 1.0, hi_open=False)
    if row_interval_s is not None:
        _check("row_interval_s", row_interval_s, 0.0, None, unit="s")


def _uniform_rows(duration: float, rows: int, row_interval_s: float | None) -> int:
    if row_interval_s is not None:
        return max(1, int(math.ceil(duration / row_interval_s - 1e-9)))
    return rows


def _stress_stage_rows(s_from: float, s_to: float, duration: float, rows: int,
                       row_interval_s: float | None, max_stress_step: float):
    """Row fractions and substeps of a stress ramp from ``s_from`` to ``s_to`` (magnitudes)."""
    if row_interval_s is not None:
        n = _uniform_rows(duration, rows, row_interval_s)
        fr = np.arange(1, n + 1) / n
    else:
        a, b = abs(s_from), abs(s_to)
        if min(a, b) > 0 and max(a, b) / min(a, b) > 3.0:
            levels = np.geomspace(a, b, rows + 1)[1:]
            fr = np.abs(levels - a) / abs(b - a)
            fr[-1] = 1.0
        else:
            fr = np.arange(1, rows + 1) / rows
    levels = abs(s_from) + fr * (abs(s_to) - abs(s_from))
    prev = np.concatenate([[abs(s_from)], levels[:-1]])
    rel = np.abs(levels - prev) / np.maximum(np.minimum(levels, prev), 1e-300)
    subs = tuple(int(x) for x in np.maximum(1, np.ceil(rel / max_stress_step - 1e-9)))
    return tuple(float(x) for x in fr), subs


def _strain_substeps(strain_per_row: float, max_strain_step: float) -> int:
    return max(1, int(math.ceil(abs(strain_per_row) / max_strain_step - 1e-9)))


def _nominal(compressive_strain: float) -> float:
    """Tension-positive nominal strain component H = F - 1 of a compressive strain."""
    return -compressive_strain


# -- oedometer ----------------------------------------------------------------------------
def oedometer(stress_levels_Pa: Sequence[float] = (300e3, 10e3), *, e0: float,
              p0_Pa: float = P0_DEFAULT, K0: float = 1.0, control: str = "stress",
              hold_s: float | Sequence[float] = 0.0,
              stress_rate_Pa_per_s: float = DEFAULT_STRESS_RATE,
              strain_rate_per_s: float = DEFAULT_STRAIN_RATE, max_axial_strain: float = 0.9,
              rows_per_stage: int = DEFAULT_ROWS, row_interval_s: float | None = None,
              row_strain_interval: float = DEFAULT_ROW_STRAIN,
              max_strain_step: float = DEFAULT_MAX_STRAIN_STEP,
              max_stress_step: float = DEFAULT_MAX_STRESS_STEP) -> Program:
    """Oedometric compression (radial strain zero) through a sequence of axial stresses.

    Args:
        stress_levels_Pa: axial stresses visited in order (compression positive), e.g.
            ``(300e3, 10e3)`` loads to 300 kPa and unloads, or
            ``(100e3, 20e3, 300e3, 10e3)`` for an unload-reload loop.
        e0: initial void ratio.
        p0_Pa: initial mean pressure (Pa), isotropic unless ``K0`` != 1.
        K0: initial lateral/axial stress ratio.
        control: ``"stress"`` (the axial stress ramps at ``stress_rate_Pa_per_s``) or
            ``"strain"`` (the axial strain moves at ``strain_rate_per_s`` until the axial
            stress reaches the level).
        hold_s: hold after every level (one number) or per level, s; 0 = none. Under stress
            control the axial stress is held (creep); under strain control the axial strain
            is held (relaxation).
        max_axial_strain: strain control only: the most any one stage may strain axially
            (a level not reached by then raises ConvergenceError).
        row_strain_interval: strain control only: a row every this much axial strain (the
            stages end at their stress level, so their length is not known beforehand),
            unless ``row_interval_s`` is given.
        rows_per_stage, row_interval_s, max_strain_step, max_stress_step: output and step
            size (module docstring).
    """
    _common(e0, p0_Pa, K0, rows_per_stage, max_strain_step, max_stress_step, row_interval_s)
    if control not in ("stress", "strain"):
        raise ProgramError(f"argument 'control' = {control!r} is invalid; allowed: 'stress' "
                           "or 'strain'")
    levels = [float(x) for x in np.atleast_1d(np.asarray(stress_levels_Pa, dtype=float))]
    if not levels:
        raise ProgramError("argument 'stress_levels_Pa' is empty; allowed: one or more axial "
                           "stresses in (0, inf) Pa")
    for i, s in enumerate(levels):
        _check(f"stress_levels_Pa[{i}]", s, 0.0, None, unit="Pa")
    holds = np.broadcast_to(np.asarray(hold_s, dtype=float), (len(levels),)) if np.ndim(
        hold_s) == 0 else np.asarray(hold_s, dtype=float)
    if holds.shape != (len(levels),):
        raise ProgramError(f"argument 'hold_s' has {holds.size} values; allowed: one number or "
                           f"one per stress level ({len(levels)})")
    for i, h in enumerate(holds):
        _check(f"hold_s[{i}]", h, 0.0, None, unit="s", lo_open=False)
    _check("stress_rate_Pa_per_s", stress_rate_Pa_per_s, 0.0, None, unit="Pa/s")
    _check("strain_rate_per_s", strain_rate_per_s, 0.0, None, unit="1/s")
    _check("max_axial_strain", max_axial_strain, 0.0, 1.0)
    _check("row_strain_interval", row_strain_interval, 0.0, 1.0)
    sa0 = 3.0 * p0_Pa / (1.0 + 2.0 * K0)
    stages = []
    current = sa0
    for i, level in enumerate(levels):
        if level == current:
            raise ProgramError(f"argument 'stress_levels_Pa[{i}]' = {level!r} equals the "
                               "axial stress before it; allowed: a different stress")
        loading = level > current
        name = f"{'load' if loading else 'unload'} to {level:g} Pa"
        if control == "stress":
            duration = abs(level - current) / stress_rate_Pa_per_s
            fr, subs = _stress_stage_rows(current, level, duration, rows_per_stage,
                                          row_interval_s, max_stress_step)
            stages.append(make_stage(duration, rows=fr, substeps=subs, name=name,
                                     xx=stress(-level)))
        else:
            rate = strain_rate_per_s if loading else -strain_rate_per_s
            duration = max_axial_strain / strain_rate_per_s
            if row_interval_s is not None:
                n = _uniform_rows(duration, rows_per_stage, row_interval_s)
            else:
                n = int(math.ceil(max_axial_strain / row_strain_interval))
            subs = _strain_substeps(max_axial_strain / n, max_strain_step)
            stages.append(make_stage(duration, rows=n, substeps=subs, name=name,
                                     stop=Stop("xx", -level), xx=strain(rate=-rate)))
        if holds[i] > 0:
            n = _uniform_rows(holds[i], 5, row_interval_s)
            hold = HELD if control == "stress" else FIXED
            stages.append(make_stage(float(holds[i]), rows=n, name=f"hold at {level:g} Pa",
                                     xx=hold))
        current = level
    line = ("axial_stress" if control == "stress" else "axial_strain") + "; radial_strain zero"
    return Program(test="oedometer", stages=tuple(stages), e0=float(e0), p0=float(p0_Pa),
                   K0=float(K0), control=line, name="oedometer")


# -- isotropic compression ----------------------------------------------------------------
def isotropic(*, e0: float, to_pressure_Pa: float | None = None,
              to_volumetric_strain: float | None = None, p0_Pa: float = P0_DEFAULT,
              control: str = "stress", stress_rate_Pa_per_s: float = DEFAULT_STRESS_RATE,
              strain_rate_per_s: float = DEFAULT_STRAIN_RATE,
              rows_per_stage: int = DEFAULT_ROWS, row_interval_s: float | None = None,
              row_strain_interval: float = DEFAULT_ROW_STRAIN,
              max_strain_step: float = DEFAULT_MAX_STRAIN_STEP,
              max_stress_step: float = DEFAULT_MAX_STRESS_STEP) -> Program:
    """Isotropic compression from ``p0_Pa`` to a pressure or to a volumetric strain.

    Give exactly one of ``to_pressure_Pa`` (Pa, > p0_Pa) and ``to_volumetric_strain``
    (nominal, compression positive, in (0, 1)). ``control="stress"`` ramps the three normal
    stresses together (at ``stress_rate_Pa_per_s``); ``control="strain"`` ramps the three
    normal strains together (at ``strain_rate_per_s`` of volumetric strain). The target of the
    other kind is met exactly by a last step landing on it. Strain-controlled compression to
    a pressure writes a row every ``row_strain_interval`` of volumetric strain (unless
    ``row_interval_s`` is given).
    """
    _common(e0, p0_Pa, 1.0, rows_per_stage, max_strain_step, max_stress_step, row_interval_s)
    if control not in ("stress", "strain"):
        raise ProgramError(f"argument 'control' = {control!r} is invalid; allowed: 'stress' "
                           "or 'strain'")
    if (to_pressure_Pa is None) == (to_volumetric_strain is None):
        raise ProgramError("isotropic: give exactly one of 'to_pressure_Pa' and "
                           "'to_volumetric_strain'")
    _check("stress_rate_Pa_per_s", stress_rate_Pa_per_s, 0.0, None, unit="Pa/s")
    _check("strain_rate_per_s", strain_rate_per_s, 0.0, None, unit="1/s")
    normal = ("xx", "yy", "zz")
    if to_pressure_Pa is not None:
        _check("to_pressure_Pa", to_pressure_Pa, p0_Pa, None, unit="Pa (above p0_Pa)")
    else:
        _check("to_volumetric_strain", to_volumetric_strain, 0.0, 1.0)
        h_target = (1.0 - to_volumetric_strain) ** (1.0 / 3.0) - 1.0
    if control == "stress":
        if to_pressure_Pa is not None:
            p_end, stop = float(to_pressure_Pa), None
        else:
            # ramp towards a generous pressure bound; the strain stop ends the stage
            p_end, stop = p0_Pa * 1e6, Stop(normal, h_target)
        duration = (p_end - p0_Pa) / stress_rate_Pa_per_s
        fr, subs = _stress_stage_rows(p0_Pa, p_end, duration, rows_per_stage, row_interval_s,
                                      max_stress_step)
        stage = make_stage(duration, rows=fr, substeps=subs, stop=stop, name="isotropic",
                           xx=stress(-p_end), yy=stress(-p_end), zz=stress(-p_end))
        line = "mean_stress; isotropic"
    else:
        if to_volumetric_strain is not None:
            ev, stop = float(to_volumetric_strain), None
        else:
            ev, stop = 0.95, Stop(normal, -float(to_pressure_Pa))
        h = (1.0 - ev) ** (1.0 / 3.0) - 1.0
        duration = ev / strain_rate_per_s
        n = _uniform_rows(duration, rows_per_stage, row_interval_s)
        if stop is not None and row_interval_s is None:
            _check("row_strain_interval", row_strain_interval, 0.0, 1.0)
            n = int(math.ceil(ev / row_strain_interval))
        subs = _strain_substeps(ev / n, max_strain_step)
        stage = make_stage(duration, rows=n, substeps=subs, stop=stop, name="isotropic",
                           xx=strain(h), yy=strain(h), zz=strain(h))
        line = "volumetric_strain; isotropic"
    return Program(test="isotropic", stages=(stage,), e0=float(e0), p0=float(p0_Pa),
                   control=line, name="isotropic")


# -- drained triaxial ---------------------------------------------------------------------
def triaxial(cell_pressure_Pa: float, axial_strain: float, *, e0: float,
             strain_rate_per_s: float = DEFAULT_STRAIN_RATE, consolidate: bool = False,
             p0_Pa: float = P0_DEFAULT, stress_rate_Pa_per_s: float = DEFAULT_STRESS_RATE,
             rows_per_stage: int = 100, row_interval_s: float | None = None,
             max_strain_step: float = DEFAULT_MAX_STRAIN_STEP,
             max_stress_step: float = DEFAULT_MAX_STRESS_STEP) -> Program:
    """Drained triaxial test: cell pressure constant, axial strain controlled.

    Args:
        cell_pressure_Pa: radial stress held throughout shearing (Pa).
        axial_strain: final nominal axial strain, compression positive; a negative value is
            triaxial *extension* (axial stress decreasing below the cell pressure).
        e0: void ratio at the start of shearing (as in laboratory records), or before
            consolidation when ``consolidate`` is true.
        consolidate: start at ``p0_Pa`` and compress isotropically to the cell pressure first
            (not recorded; strains are measured from the start of shearing). Otherwise the
            sample starts isotropically at the cell pressure.
    """
    _common(e0, p0_Pa, 1.0, rows_per_stage, max_strain_step, max_stress_step, row_interval_s)
    _check("cell_pressure_Pa", cell_pressure_Pa, 0.0, None, unit="Pa")
    _check("axial_strain", axial_strain, -1.0, 1.0)
    if axial_strain == 0.0:
        raise ProgramError("argument 'axial_strain' = 0.0 is invalid; allowed: (-1, 0) for "
                           "extension or (0, 1) for compression")
    _check("strain_rate_per_s", strain_rate_per_s, 0.0, None, unit="1/s")
    cp = float(cell_pressure_Pa)
    stages = []
    meta: dict = {"cell_pressure_Pa": cp}
    if consolidate:
        if cp <= p0_Pa:
            raise ProgramError(f"argument 'cell_pressure_Pa' = {cp!r} is invalid with "
                               f"consolidate=True; allowed: above p0_Pa = {p0_Pa:g} Pa")
        _check("stress_rate_Pa_per_s", stress_rate_Pa_per_s, 0.0, None, unit="Pa/s")
        duration = (cp - p0_Pa) / stress_rate_Pa_per_s
        fr, subs = _stress_stage_rows(p0_Pa, cp, duration, 20, None, max_stress_step)
        stages.append(make_stage(duration, rows=fr, substeps=subs, record=False,
                                 name="isotropic consolidation", xx=stress(-cp),
                                 yy=stress(-cp), zz=stress(-cp)))
        meta["e_before_consolidation"] = float(e0)
        p_start = float(p0_Pa)
    else:
        p_start = cp
    ea = float(axial_strain)
    duration = abs(ea) / strain_rate_per_s
    n = _uniform_rows(duration, rows_per_stage, row_interval_s)
    subs = _strain_substeps(ea / n, max_strain_step)
    stages.append(make_stage(duration, rows=n, substeps=subs, zero_strain=consolidate,
                             name="shear", xx=strain(_nominal(ea)), yy=stress(-cp),
                             zz=stress(-cp)))
    kind = "compression" if ea > 0 else "extension"
    return Program(test="triaxial", stages=tuple(stages), e0=float(e0), p0=p_start,
                   control=f"axial_strain; radial_stress constant (drained {kind})",
                   meta=meta, name=f"drained triaxial {kind}")


def triaxial_compression(cell_pressure_Pa: float, axial_strain: float = 0.2, **kw) -> Program:
    """Drained triaxial compression to ``axial_strain`` (> 0); see :func:`triaxial`."""
    _check("axial_strain", axial_strain, 0.0, 1.0)
    return triaxial(cell_pressure_Pa, axial_strain, **kw)


def triaxial_extension(cell_pressure_Pa: float, axial_strain: float = 0.1, **kw) -> Program:
    """Drained triaxial extension by ``axial_strain`` (> 0, applied as axial stretching)."""
    _check("axial_strain", axial_strain, 0.0, 1.0)
    return triaxial(cell_pressure_Pa, -axial_strain, **kw)


# -- plane-strain simple shear ------------------------------------------------------------
def simple_shear(normal_stress_Pa: float, shear_strain: float, *, e0: float,
                 p0_Pa: float = P0_DEFAULT, K0: float = 1.0,
                 pre_shear_normal_stress_Pa: float | None = None,
                 pre_shear_strain: float | None = None,
                 shear_rate_per_s: float = 1e-3,
                 stress_rate_Pa_per_s: float = DEFAULT_STRESS_RATE,
                 rows_per_stage: int = 100, row_interval_s: float | None = None,
                 max_strain_step: float = 2e-3,
                 max_stress_step: float = DEFAULT_MAX_STRESS_STEP) -> Program:
    """Plane-strain simple shear at constant normal stress.

    A surrogate of the Schulze ring-shear test: the normal stress (x) is held, the
    lateral strains (y, z) are zero, the shear strain ``gamma = u_y / h0`` is driven with the
    velocity gradient ``L = gamma_dot e_y (x) e_x`` (spin included).

    Stages: oedometric consolidation from ``p0_Pa`` to the normal stress (not recorded; the
    recording starts at its end with ``# K0:`` = lateral/normal stress ratio there), then
    shearing by ``shear_strain``. With ``pre_shear_normal_stress_Pa`` and
    ``pre_shear_strain`` (Fig. 2.5(a)): consolidation to the pre-shear normal stress, shear by
    ``pre_shear_strain``, unload the shear stress to zero, reduce the normal stress to
    ``normal_stress_Pa`` at zero shear stress, and shear again by ``shear_strain``.

    Args:
        normal_stress_Pa: normal stress of the (final) shearing stage, Pa.
        shear_strain: shear strain of the (final) shearing stage, > 0.
        shear_rate_per_s: shear strain rate.
    """
    _common(e0, p0_Pa, K0, rows_per_stage, max_strain_step, max_stress_step, row_interval_s)
    _check("normal_stress_Pa", normal_stress_Pa, 0.0, None, unit="Pa")
    _check("shear_strain", shear_strain, 0.0, None)
    _check("shear_rate_per_s", shear_rate_per_s, 0.0, None, unit="1/s")
    _check("stress_rate_Pa_per_s", stress_rate_Pa_per_s, 0.0, None, unit="Pa/s")
    pre = pre_shear_normal_stress_Pa is not None or pre_shear_strain is not None
    if pre:
        if pre_shear_normal_stress_Pa is None or pre_shear_strain is None:
            raise ProgramError("simple_shear: give both 'pre_shear_normal_stress_Pa' and "
                               "'pre_shear_strain' for a pre-shear stage")
        _check("pre_shear_normal_stress_Pa", pre_shear_normal_stress_Pa, normal_stress_Pa,
               None, unit=f"Pa (above normal_stress_Pa = {normal_stress_Pa:g})")
        _check("pre_shear_strain", pre_shear_strain, 0.0, None)
    sn = float(normal_stress_Pa)
    s_cons = float(pre_shear_normal_stress_Pa) if pre else sn
    sa0 = 3.0 * p0_Pa / (1.0 + 2.0 * K0)
    if s_cons <= sa0:
        raise ProgramError(f"argument 'normal_stress_Pa' = {s_cons!r} is invalid; allowed: "
                           f"above the initial axial stress {sa0:g} Pa (from p0_Pa and K0)")
    stages = []
    duration = (s_cons - sa0) / stress_rate_Pa_per_s
    fr, subs = _stress_stage_rows(sa0, s_cons, duration, 20, None, max_stress_step)
    stages.append(make_stage(duration, rows=fr, substeps=subs, record=False,
                             name="consolidation", xx=stress(-s_cons)))

    def shear(gamma, name, zero):
        duration = gamma / shear_rate_per_s
        n = _uniform_rows(duration, rows_per_stage, row_interval_s)
        subs = _strain_substeps(gamma / n, max_strain_step)
        return make_stage(duration, rows=n, substeps=subs, shear_spin="xy", name=name,
                          zero_strain=zero, xx=HELD, xy=strain(rate=-shear_rate_per_s))

    if pre:
        stages.append(shear(float(pre_shear_strain), "pre-shear", True))
        stages.append(make_stage(1.0, rows=10, substeps=5, shear_spin="xy",
                                 name="unload shear stress", xx=HELD, xy=stress(0.0)))
        duration = (s_cons - sn) / stress_rate_Pa_per_s
        fr, subs = _stress_stage_rows(s_cons, sn, duration, 10, row_interval_s,
                                      max_stress_step)
        stages.append(make_stage(duration, rows=fr, substeps=subs, shear_spin="xy",
                                 name="reduce normal stress", xx=stress(-sn), xy=HELD))
        stages.append(shear(float(shear_strain), "shear", False))
        line = "shear_strain; normal_stress recorded; lateral_strain zero"
        meta = {"normal_stress_Pa": sn, "pre_shear_normal_stress_Pa": s_cons}
    else:
        stages.append(shear(float(shear_strain), "shear", True))
        line = "shear_strain; normal_stress constant; lateral_strain zero"
        meta = {"normal_stress_Pa": sn}
    meta["e_before_consolidation"] = float(e0)
    return Program(test="simple_shear", stages=tuple(stages), e0=float(e0), p0=float(p0_Pa),
                   K0=float(K0), control=line, meta=meta, name="simple shear")
