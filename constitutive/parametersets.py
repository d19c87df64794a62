"""Named parameter sets, stored as TOML data files in ``constitutive/parameters/``.

Each file holds ``[[set]]`` tables with ``name``, ``model``, ``material``, ``source`` (the table
or section of the thesis, or the publication) and a ``[set.parameters]`` table. Values are SI;
a key may carry an explicit unit suffix instead (``h_s_kPa = 187.6`` means ``h_s = 187600 Pa``).
"""

from __future__ import annotations

import dataclasses
import tomllib
from functools import lru_cache
from pathlib import Path

_DIR = Path(__file__).with_name("parameters")
_UNIT_SUFFIXES = {"_kPa": 1e3, "_MPa": 1e6, "_GPa": 1e9, "_mm": 1e-3}

#: fields of a model that a parameter set may leave out (numerical settings, whose defaults
#: apply); with ``resolve(..., complete=True)`` a set that leaves out any other field of its
#: model's parameters is refused (the commands ask for complete sets)
OPTIONAL = {
    "hypoplastic": ("p_floor", "integrator", "rtol", "max_substeps"),
    "dp_mu_i": ("tol", "max_iterations"),
    "mohr_coulomb": ("tension_cutoff",),
}


@dataclasses.dataclass(frozen=True, kw_only=True)
class ParameterSet:
    name: str
    model: str
    material: str
    source: str
    values: dict  # field name -> value, SI
    file: str
    #: moisture content of the material as a fraction (0.3 = 30 %), where the set's source
    #: gives one (Table 6.1); a property of the sample, not a model parameter
    moisture_content: float | None = None


def _to_si(raw: dict, where: str) -> dict:
    out = {}
    for key, value in raw.items():
        for suffix, factor in _UNIT_SUFFIXES.items():
            if key.endswith(suffix):
                field = key[: -len(suffix)]
                if not isinstance(value, (int, float)):
                    raise ValueError(f"{where}: '{key}' must be a number, got {value!r}")
                value = float(value) * factor
                break
        else:
            field = key
        if field in out:
            raise ValueError(f"{where}: parameter '{field}' given twice")
        out[field] = value
    return out


def _sets_of(data: dict, file: str, required=("name", "model", "source", "parameters")):
    out = []
    for i, entry in enumerate(data.get("set", [])):
        where = f"{file} set #{i + 1}"
        for key in required:
            if key not in entry:
                raise ValueError(f"{where}: missing key '{key}'")
        mc = entry.get("moisture_content")
        out.append(ParameterSet(
            name=entry.get("name", Path(file).stem),
            model=entry["model"],
            material=entry.get("material", ""),
            source=entry.get("source", file),
            values=_to_si(entry["parameters"], f"{where} ({entry.get('name', '')})"),
            file=file,
            moisture_content=None if mc is None else float(mc),
        ))
    return out


@lru_cache(maxsize=1)
def _all() -> dict[str, ParameterSet]:
    sets: dict[str, ParameterSet] = {}
    for path in sorted(_DIR.glob("*.toml")):
        with path.open("rb") as fh:
            data = tomllib.load(fh)
        for i, ps in enumerate(_sets_of(data, path.name)):
            if ps.name in sets:
                raise ValueError(f"{path.name} set #{i + 1}: parameter set name {ps.name!r} "
                                 "used twice")
            sets[ps.name] = ps
    return sets


def read_file(path: str | Path, model: str) -> ParameterSet:
    """The first ``[[set]]`` of ``model`` in a TOML file (a ``fitted.toml`` that ``biomassfe
    calibrate`` wrote, or a copy of a file of ``constitutive/parameters/``).

    Raises ``FileNotFoundError`` for a path that is not an existing regular file and
    ``ValueError`` (naming the file) for a file that is not valid TOML or has no such set.
    """
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"parameter file {path} does not exist")
    if not path.is_file():
        raise FileNotFoundError(f"parameter file {path} is not a regular file")
    try:
        with path.open("rb") as fh:
            data = tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"{path}: not a valid TOML file: {exc}") from None
    except UnicodeDecodeError as exc:
        raise ValueError(f"{path}: not a UTF-8 text file ({exc.reason})") from None
    sets = [ps for ps in _sets_of(data, str(path), required=("model", "parameters"))
            if ps.model == model]
    if not sets:
        raise ValueError(f"{path}: no [[set]] for model {model!r}")
    return sets[0]


def resolve(spec: str, model: str, base: str | Path | None = None, *, complete: bool = False):
    """``(parameters, ParameterSet)`` for ``spec``: a named set or a path to a TOML file of
    ``[[set]]`` tables (relative paths against ``base``). Unknown parameters or values out of
    range raise (``ParameterError`` names the field); a path that does not exist raises
    ``FileNotFoundError``. With ``complete`` a set that leaves out a field of the model other
    than the numerical settings of :data:`OPTIONAL` raises ``ValueError`` naming the keys."""
    path = Path(spec)
    if base is not None and not path.is_absolute():
        path = Path(base) / path
    if spec not in _all() and (path.suffix == ".toml" or path.exists()):
        ps = read_file(path, model)
    else:
        if spec not in _all():
            raise KeyError(f"unknown parameter set {spec!r}; available: {sorted(_all())} "
                           "(or give a [[set]] TOML file)")
        ps = _all()[spec]
        if ps.model != model:
            raise ValueError(f"parameter set {spec!r} is for model {ps.model!r}, not {model!r}")
    return _build(ps, complete=complete), ps


def missing_keys(ps: ParameterSet) -> list[str]:
    """Fields of ``ps.model``'s parameters that ``ps`` leaves out, besides :data:`OPTIONAL`."""
    from .base import model_class

    cls = model_class(ps.model).Parameters
    optional = set(OPTIONAL.get(ps.model, ()))
    return [f.name for f in dataclasses.fields(cls)
            if f.name not in ps.values and f.name not in optional]


def _build(ps: ParameterSet, complete: bool = False):
    from .base import model_class

    cls = model_class(ps.model).Parameters
    known = {f.name for f in dataclasses.fields(cls)}
    unknown = set(ps.values) - known
    if unknown:
        raise ValueError(f"{ps.file} ({ps.name}): unknown parameters {sorted(unknown)} for "
                         f"{ps.model}; known: {sorted(known)}")
    missing = missing_keys(ps) if complete else []
    if missing:
        optional = OPTIONAL.get(ps.model, ())
        raise ValueError(f"{ps.file} ({ps.name}): missing parameter(s) {missing} in "
                         f"[set.parameters] for {ps.model}; every parameter must be given"
                         + (f" (only {list(optional)} may be left out)" if optional else ""))
    return cls(**ps.values)


def parameter_sets(model: str | None = None) -> dict[str, ParameterSet]:
    """All named sets, or those of one model."""
    return {k: v for k, v in _all().items() if model is None or v.model == model}


def load(name: str, model: str | None = None):
    """The validated parameter dataclass of set ``name`` (for ``model``, if given)."""
    sets = _all()
    if name not in sets:
        raise KeyError(f"unknown parameter set {name!r}; available: {sorted(sets)}")
    ps = sets[name]
    if model is not None and ps.model != model:
        raise ValueError(f"parameter set {name!r} is for model {ps.model!r}, not {model!r}")
    return _build(ps)
