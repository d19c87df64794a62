"""Checks of command-line input shared by ``biomassfe element``, ``calibrate`` and ``diagnose``.

Each check runs before any computation starts and raises :class:`UsageError`, whose message
names the option, the value and what is allowed; the commands print it and exit with status 2.

Output paths
------------
``--out`` (``element``, ``calibrate``) and ``--report`` (``diagnose``) name folders, made when
missing; the files a command writes there replace files of the same names (a command is rerun
into the same folder, ``outputs/element`` by default). ``--json`` (``diagnose``) names a file,
replaced when it exists. Refused before any work: a folder option naming an existing file (or a
path through one), a file option naming a folder or one of the input recordings, and a place
where no file can be written (checked by writing a temporary file there).

Parameters
----------
``--params`` is a named set or a ``[[set]]`` TOML file (a ``fitted.toml`` that ``biomassfe
calibrate`` wrote), resolved by :func:`resolve_params` through
:func:`constitutive.parametersets.resolve` with ``complete=True``: a file must give every
parameter of its model but the numerical settings
(:data:`constitutive.parametersets.OPTIONAL`). Each ``--set KEY=VALUE`` must name a field of
the model's parameters.
"""

from __future__ import annotations

import dataclasses
import tempfile
from pathlib import Path


class UsageError(ValueError):
    """A command line that cannot be carried out; the message names the option and value."""


# -- output paths ----------------------------------------------------------------------------
def _cannot_write(folder: Path) -> str | None:
    """Why no file can be written in the existing ``folder`` (None: one can)."""
    try:
        tempfile.TemporaryFile(dir=folder).close()
    except OSError as exc:
        return exc.strerror or str(exc)
    return None


def _check_place(path: Path, option: str, shown) -> None:
    """``path`` (a folder that may not exist yet) can be made and written in."""
    probe = path.absolute()
    while not probe.exists() and not probe.is_symlink() and probe != probe.parent:
        probe = probe.parent
    if not probe.is_dir():
        raise UsageError(
            f"{option} {shown}: {probe} is a file, not a folder; give a path through folders only"
        )
    why = _cannot_write(probe)
    if why:
        raise UsageError(
            f"{option} {shown}: cannot write in {probe} ({why}); give a writable place"
        )


def check_output_dir(path, option: str) -> Path:
    """An output folder that exists or can be made, and can be written in.

    Files of the command's names already there are replaced.
    """
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise UsageError(
            f"{option} {path}: exists and is a file, not a folder; give a folder "
            "(it is made when missing)"
        )
    _check_place(p, option, path)
    return p


def check_output_file(path, option: str, inputs=()) -> Path:
    """An output file that can be written: not a folder, not one of ``inputs``.

    An existing file is replaced.
    """
    p = Path(path)
    if p.is_dir():
        raise UsageError(
            f"{option} {path}: is a folder; give a file name (e.g. {p / 'diagnosis.json'})"
        )
    if p.exists():
        if not p.is_file():
            raise UsageError(f"{option} {path}: not a regular file; give a file name")
        for q in inputs:
            try:
                same = Path(q).exists() and p.samefile(q)
            except OSError:
                same = False
            if same:
                raise UsageError(
                    f"{option} {path}: is the input recording {q}; writing there would replace it"
                )
        try:
            with p.open("ab"):
                pass
        except OSError as exc:
            raise UsageError(
                f"{option} {path}: cannot write the file ({exc.strerror or exc}); "
                "give a writable place"
            ) from None
        return p
    _check_place(p.parent, option, path)
    return p


# -- numbers ---------------------------------------------------------------------------------
def check_max_rows(value, option: str = "--max-rows") -> None:
    """Rows per recording while fitting: 0 (every row) or at least 2 (a first and last row)."""
    if value is not None and (value < 0 or value == 1):
        raise UsageError(f"{option} {value}: allowed: 0 (every row) or at least 2")


# -- parameters ------------------------------------------------------------------------------
def resolve_params(model: str, spec: str | None, overrides=(), option: str = "--params"):
    """``(parameters, ParameterSet or None)`` of ``model`` from ``--params`` and ``--set``.

    ``spec``: a named set, a ``[[set]]`` TOML file, or None (the model's defaults);
    ``overrides``: ``(key, value)`` pairs replacing fields.
    """
    import constitutive
    from constitutive.parametersets import resolve

    if model not in constitutive.available():
        raise UsageError(f"--model {model}: unknown model; available: {constitutive.available()}")
    cls = constitutive.model_class(model).Parameters
    ps = None
    if spec is None:
        params = cls()
    else:
        try:
            params, ps = resolve(str(spec), model, complete=True)
        except KeyError as exc:
            raise UsageError(f"{option} {spec}: {exc.args[0] if exc.args else exc}") from None
        except (FileNotFoundError, ValueError) as exc:
            raise UsageError(f"{option} {spec}: {exc}") from None
    overrides = list(overrides)
    if overrides:
        known = [f.name for f in dataclasses.fields(cls)]
        for key, value in overrides:
            if key not in known:
                raise UsageError(
                    f"--set {key}={_show(value)}: {model} has no parameter {key!r}; known: {known}"
                )
        try:
            params = dataclasses.replace(params, **dict(overrides))
        except ValueError as exc:
            given = " ".join(f"--set {k}={_show(v)}" for k, v in overrides)
            raise UsageError(f"{given}: {exc}") from None
    return params, ps


def _show(value) -> str:
    return f"{value:g}" if isinstance(value, float) else str(value)


def void_ratio_limit(params, p: float | None = None) -> float | None:
    """The loosest void ratio a model can start from at mean pressure ``p`` (Pa, default and
    at least its floor pressure ``p_floor``), or None where it has no such limit.

    The hypoplastic model keeps grains looser than the loosest packing ``e_i(p)`` out of
    contact: they carry no load, so no element test can start there.
    """
    limits = getattr(params, "limit_void_ratios", None)
    if limits is None:
        return None
    floor = float(getattr(params, "p_floor", 0.0))
    return float(limits(floor if p is None else max(float(p), floor))[2])


def check_e0(params, e0: float, where: str, label: str, p: float | None = None) -> None:
    """``e0`` within the model's limits; ``where`` names it (``--e0 3``, ``FILE:4: '# e0: 3'``),
    ``label`` the model and parameter set.

    Refused: ``e0`` above ``e_i`` at the floor pressure ``p_floor`` (no load can ever be
    carried), and, where the starting mean pressure ``p`` (Pa) is given, ``e0`` above
    ``e_i(p)`` (looser than the loosest packing at the pressure the test starts from).
    """
    hi = void_ratio_limit(params)
    e_i0 = getattr(params, "e_i0", None)
    at_zero = f", e_i0 = {e_i0:g} at zero pressure" if e_i0 is not None else ""
    if hi is not None and e0 > hi:
        raise UsageError(
            f"{where}: looser than the loosest packing of {label} (e_i = {hi:.6g} "
            f"at p_floor = {getattr(params, 'p_floor', 0.0):g} Pa{at_zero}): "
            "grains that loose carry no load; allowed: (0, "
            f"{hi:.6g}], or a parameter set whose e_i0 is larger"
        )
    hi_p = None if p is None else void_ratio_limit(params, p)
    if hi_p is not None and e0 > hi_p:
        raise UsageError(
            f"{where}: e0 = {e0:.6g} is looser than the loosest packing of {label} at the "
            f"starting pressure p = {p:.6g} Pa (e_i(p) = {hi_p:.6g}{at_zero}): the model "
            f"cannot hold that state under load; allowed: (0, {hi_p:.6g}] at this pressure; "
            "check '# e0:' (and the void_ratio column), or use a parameter set whose e_i0 is "
            "larger (recalibrate e_i0)"
        )


def check_recording_e0(params, rec, label: str) -> None:
    """:func:`check_e0` for a recording at the start of its replay, naming the file and line.

    ``# e0:`` is checked against ``e_i`` at ``p_floor``. Where the replay starts after
    seating rows (:func:`biomassfe.lab.replay.replay_start`), from the void ratio and mean
    pressure of a later row, that void ratio is also checked against ``e_i`` at that
    pressure. (A start from the first row slightly above ``e_i(p)`` is replayed: the model
    clips the void ratio in its state factors to ``e_i(p)``.)
    """
    from biomassfe.lab.replay import replay_start

    try:
        row, e_start, p = replay_start(rec)
    except Exception:  # noqa: BLE001 - a recording the lab cannot start: checked at the start
        row, e_start, p = 0, rec.e0, None
    if row == 0:
        line = None if rec.lines is None else rec.lines["meta"].get("e0")
        where = f"{rec.path}:{line}" if line is not None else str(rec.path or "<recording>")
        check_e0(params, rec.e0, f"{where}: '# e0: {rec.meta['e0']:g}'", label)
        return
    line = None if rec.lines is None else rec.lines["rows"][row]
    where = f"{rec.path}:{line}" if line is not None else str(rec.path or "<recording>")
    check_e0(params, e_start, f"{where}: void ratio {e_start:.6g} at row {row + 1}, where the "
             f"replay starts after {row} seating row(s) ('# e0: {rec.meta['e0']:g}')", label, p)
