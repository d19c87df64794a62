"""Recordings from element-lab histories: the I/O boundary, compression positive.

:func:`run_program` runs a program (:func:`biomassfe.lab.driver.run_element`) and writes its
:class:`~biomassfe.recordings.Recording`: the test's columns
(:data:`~biomassfe.recordings.TEST_COLUMNS`), compression positive, nominal strains, with the
model's name and parameters in the header.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable

import numpy as np

from biomassfe.recordings import SIGN, STAGE_COLUMN, TEST_COLUMNS, Recording, validate

from .driver import run_element
from .program import History, Program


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


def run_program(model, program: Program) -> Recording:
    """Simulate ``program`` and return it as a :class:`Recording` (compression positive).

    Columns are the program's (default: all columns of its test); ``time_s`` is always
    written. ``# e0:`` is the void ratio at the first recorded row.
    """
    hist = run_element(model, program)
    return recording_from_history(model, program, hist)


def recording_from_history(model, program: Program, hist: History) -> Recording:
    """The :class:`Recording` of a history made by :func:`run_element` (see :func:`run_program`)."""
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
