"""Laboratory recordings: reading, validating and writing the biomassfe recording format.

A recording is a CSV file with ``#`` metadata lines first, then a header row and data rows
(format version 1, defined by this module)::

    # biomassfe-recording: 1
    # test: triaxial
    # e0: 0.99613
    # particle_density_kg_m3: 2650
    # sign: compression_positive
    # control: axial_strain; radial_stress constant (drained compression)
    # cell_pressure_Pa: 50406.9
    axial_strain,volumetric_strain,deviator_stress_Pa,mean_stress_Pa,void_ratio
    0.000000e+00,0.000000e+00,2.129275e+03,5.128935e+04,0.996132
    ...

Conventions
-----------
* SI units: stresses in Pa (columns end in ``_Pa``), strains as fractions, time in s.
* Compression positive (``# sign: compression_positive``); the framework's models are tension
  positive and convert at this boundary only (:mod:`biomassfe.lab.output`).
* Strains are nominal (engineering) strains of the initial configuration, compression positive:
  ``axial_strain = -dh/h0``, ``volumetric_strain = -dV/V0``, ``shear_strain = u/h0`` (shear
  displacement over initial height); so ``void_ratio = e0 - (1 + e0) volumetric_strain``.
  ``shear_stress_Pa`` has the sign of ``shear_strain`` on loading.
* ``# e0:`` is the void ratio at the first row.

Header keys: ``biomassfe-recording`` (must be 1), ``test``, ``e0``, ``sign``, ``control`` (or
one ``control[k]`` per stage, see "Staged control") are required; a triaxial test needs
``cell_pressure_Pa``; a simple-shear test needs ``normal_stress_Pa`` unless it has a
``normal_stress_Pa`` column. ``particle_density_kg_m3``,
``units`` (must say ``SI`` if present), ``material`` and any other ``# key: value`` line are kept in
:attr:`Recording.meta` (numbers as float). ``#`` lines without ``key:`` are free comments.

Columns per test (:data:`TEST_COLUMNS`); a column may be absent when it was not measured
(``time_s`` for step-loaded tests, for instance), but the columns the ``# control:`` line says
were prescribed must be there.

The control line
----------------
``# control:`` states what the apparatus prescribed, machine readably::

    control    := clause { ";" clause } [ "(" note ")" ]
    clause     := quantity [ mode ]
    mode       := "recorded" | "constant" | "zero"

The first clause names the *driven* quantity: it follows its recorded column (``recorded`` is
implied). Further clauses are constraints: ``zero`` (held at zero), ``constant`` (held at the
header value: ``cell_pressure_Pa`` for a triaxial ``radial_stress``, ``normal_stress_Pa`` for a
simple-shear ``normal_stress``) or ``recorded`` (follows the recorded columns). The note in
parentheses is free text. Per test (implied constraints in brackets are added when omitted):

===============  =================================  ==========================================
test             driven quantity                    constraints
===============  =================================  ==========================================
oedometer        axial_stress | axial_strain        [radial_strain zero]
triaxial         axial_strain | axial_stress        [radial_stress constant] | radial_stress
                                                    recorded (from mean and deviator stress)
isotropic        mean_stress | volumetric_strain    [isotropic]
simple_shear     shear_strain | shear_stress        [normal_stress constant] | normal_stress
                                                    recorded; [lateral_strain zero]
===============  =================================  ==========================================

Examples: ``axial_stress; radial_strain zero``, ``axial_strain; radial_stress constant (drained
compression)``, ``shear_strain; normal_stress constant; lateral_strain zero``,
``mean_stress; isotropic``.

Staged control
--------------
Laboratory programs switch control between stages (strain-rate loading, then a load hold;
consolidation under a rising normal stress, then shearing at constant normal stress). Such a
recording has an integer ``stage`` column (any test may have it; :data:`STAGE_COLUMN`) and one
``# control[k]:`` line per stage ``k`` instead of ``# control:``, each in the grammar above::

    # biomassfe-recording: 1
    # test: oedometer
    # e0: 0.8
    # sign: compression_positive
    # control[1]: axial_strain; radial_strain zero (strain-rate loading)
    # control[2]: axial_stress; radial_strain zero (load hold)
    # control[3]: axial_stress; radial_strain zero (unloading)
    stage,time_s,axial_strain,axial_stress_Pa,radial_stress_Pa,void_ratio
    1,0,0,10,10,0.8
    1,100,0.01,35210,15122,0.782
    2,200,0.0112,35210,15230,0.77984
    ...

A row's stage is the control that drove the sample from the previous row to it; the first row
is the start state of its stage. Stage numbers are integers that rise by one from one stage to
the next, the rows of a stage are consecutive, every stage has its ``# control[k]:`` line and
every such line has rows. A ``constant`` constraint holds the header value; where the header
has none (a simple-shear ``normal_stress_Pa`` column without the key), it holds the column's
value at the stage's start (the previous stage's last row). A recording without a ``stage``
column is one stage under its ``# control:`` line; the two forms are not mixed.

Noise on the driven channels
----------------------------
The prescribed quantity is a measured column like the others and may carry noise. A replay
(:func:`biomassfe.lab.replay.replay`) drives the model along its *denoised path*
(:mod:`biomassfe.lab.denoise`: straight segments between the holds, reversals, rate steps and
stage changes the data show, held exactly constant where the data hold), estimated over each run
of stages that drive the column; the replay's header says what was denoised (``# denoised:``).
Noise-free columns, and monotonic ones in recordings without ``time_s`` (digitised curves), are
driven as recorded.

Zero load
---------
A stress-driven recording (oedometer driven by ``axial_stress_Pa``, isotropic by
``mean_stress_Pa``) may start at zero load (seating) and be unloaded to zero. The model has no
stiffness at zero stress, so a replay works above a seating floor,
``max(10 Pa, 3 x the noise deviation of the driven column)``, or ``max(10 Pa, F)`` with an
optional ``# seating_floor_Pa: F`` line: the leading rows whose denoised driven stress is below
the floor are seating (not replayed, not fitted). The replay starts at the first row above it,
from that row's stress and from the void ratio and strain read off the first rows there (not
one noisy row); strains stay measured from the first row of the file. Later, the model follows
the denoised unloading down to 10 Pa (held at the seating floor where the column is driven as
recorded). ``# e0:`` stays the void ratio at the first row. A recording looser than the model
can hold at the replay's start (``e0`` above ``e_i(p)`` of the chosen set) is refused with
``e0``, ``e_i(p)`` and what to do.

Unit checks (heuristics, documented so a user can predict them)
---------------------------------------------------------------
* ``# units:`` when present must be ``SI`` (optionally followed by text, e.g. ``SI, strains as
  fractions``); a line naming kPa, MPa or percent is rejected.
* kPa written in a ``_Pa`` column: the header's reference stress ``S`` (the largest of
  ``cell_pressure_Pa`` and ``normal_stress_Pa``) is compared with the pressure-like columns
  (``mean_stress_Pa``, ``axial_stress_Pa``, ``radial_stress_Pa``, ``normal_stress_Pa``), which
  in a drained test are at least of the order of ``S``. If ``S >= 2000`` Pa while a column's
  largest magnitude ``m`` is below 2000 and below ``S/100``, the column is taken to be in kPa.
  The reverse (header in kPa, columns in Pa) is caught by the same rule with the roles swapped.
  Without a reference stress (oedometer, isotropic) small stresses are legitimate (loose biomass
  is tested at a few hundred Pa) and nothing is inferred.
* Everything in kPa, header included: a triaxial or simple-shear recording whose reference
  stress ``S`` is below 500 Pa, or any recording whose largest stress anywhere is below 500 Pa,
  is refused as probably kPa throughout (laboratory triaxial cells and shear testers do not run
  below about 1 kPa, and an oedometer test is loaded well past it). A genuine low-stress test
  says so with ``# low_stress: yes``.
* Sign: a pressure-like column whose values are all negative is taken to be tension positive.
* Percent strains: ``axial_strain`` or ``volumetric_strain`` beyond 1 in magnitude is impossible
  as a nominal compressive strain (and implausible in extension) and is taken to be percent.
  ``shear_strain`` is exempt: long ring-shear surrogates legitimately exceed 1.
* Strain sign: compression positive holds for strains as for stresses, so a sample shortens
  under a rising axial load. Taking row ``i`` where the load peaks (``axial_stress_Pa`` of an
  oedometer, ``mean_stress_Pa`` of an isotropic test, ``|deviator_stress_Pa|`` of a triaxial
  test, with the sign of the deviator), a recording is refused as tension-positive strains when
  the strain there (``axial_strain``; ``volumetric_strain`` for isotropic tests) has moved from
  the first row against the load by more than half the strain column's range: the sample
  would swell under load. A test that starts loaded and is unloaded peaks at its first row and
  is not affected.
* Void ratio against the strains: where a recording has ``void_ratio`` and the volumetric
  strain (``volumetric_strain``; ``axial_strain`` of an oedometer, whose radial strain is
  zero), every row must satisfy ``void_ratio = e0 - (1 + e0) volumetric_strain`` within
  ``0.005 + 0.1 * R``, ``R`` being the larger range of the two sides (laboratory noise of a
  few percent of the ranges passes). Strains in percent that stay below 1 in magnitude
  (``0.3`` for 0.3 %) make the right-hand side change a hundred times too much and are caught
  here, as are a void-ratio column and an ``# e0:`` that do not belong together.

Files
-----
A recording is a regular file of at most :data:`MAX_RECORDING_BYTES` (200 MB), UTF-8 (a byte
order mark is accepted), with comma-separated values. :func:`read_recordings` reads several and
refuses the same file twice (the same path, or files with identical contents).
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

FORMAT_VERSION = 1
SIGN = "compression_positive"

#: the largest recording file read, in bytes (200 MB; laboratory recordings are far smaller)
MAX_RECORDING_BYTES = 200_000_000

#: The columns a recording of each test may have, in the order they are written.
TEST_COLUMNS: dict[str, tuple[str, ...]] = {
    "oedometer": ("time_s", "axial_strain", "axial_stress_Pa", "radial_stress_Pa", "void_ratio"),
    "simple_shear": ("time_s", "shear_strain", "normal_stress_Pa", "shear_stress_Pa",
                     "void_ratio"),
    "isotropic": ("time_s", "volumetric_strain", "mean_stress_Pa", "void_ratio"),
    "triaxial": ("time_s", "axial_strain", "volumetric_strain", "deviator_stress_Pa",
                 "mean_stress_Pa", "void_ratio"),
}

#: Header keys every recording needs.
REQUIRED_META = ("biomassfe-recording", "test", "e0", "sign", "control")

#: The stage column of a staged recording (any test; see the module docstring).
STAGE_COLUMN = "stage"

# driven quantities and allowed constraint modes of the control grammar, per test
_DRIVEN = {
    "oedometer": ("axial_stress", "axial_strain"),
    "triaxial": ("axial_strain", "axial_stress"),
    "isotropic": ("mean_stress", "volumetric_strain"),
    "simple_shear": ("shear_strain", "shear_stress"),
}
_CONSTRAINTS = {
    "oedometer": {"radial_strain": ("zero",)},
    "triaxial": {"radial_stress": ("constant", "recorded")},
    "isotropic": {"isotropic": ("",)},
    "simple_shear": {"normal_stress": ("constant", "recorded"), "lateral_strain": ("zero",)},
}
_IMPLIED = {
    "oedometer": {"radial_strain": "zero"},
    "triaxial": {"radial_stress": "constant"},
    "isotropic": {"isotropic": ""},
    "simple_shear": {"normal_stress": "constant", "lateral_strain": "zero"},
}
_MODES = ("recorded", "constant", "zero")

# columns a driven quantity or a 'recorded' constraint reads, per test
QUANTITY_COLUMNS = {
    ("oedometer", "axial_stress"): ("axial_stress_Pa",),
    ("oedometer", "axial_strain"): ("axial_strain",),
    ("triaxial", "axial_strain"): ("axial_strain",),
    ("triaxial", "axial_stress"): ("mean_stress_Pa", "deviator_stress_Pa"),
    ("triaxial", "radial_stress"): ("mean_stress_Pa", "deviator_stress_Pa"),
    ("isotropic", "mean_stress"): ("mean_stress_Pa",),
    ("isotropic", "volumetric_strain"): ("volumetric_strain",),
    ("simple_shear", "shear_strain"): ("shear_strain",),
    ("simple_shear", "shear_stress"): ("shear_stress_Pa",),
    ("simple_shear", "normal_stress"): ("normal_stress_Pa",),
}
# header key giving the value of a 'constant' constraint
_CONSTANT_KEYS = {("triaxial", "radial_stress"): "cell_pressure_Pa",
                  ("simple_shear", "normal_stress"): "normal_stress_Pa"}

_PRESSURE_COLUMNS = ("mean_stress_Pa", "axial_stress_Pa", "radial_stress_Pa", "normal_stress_Pa")
_REFERENCE_KEYS = ("cell_pressure_Pa", "normal_stress_Pa")
_FRACTION_STRAINS = ("axial_strain", "volumetric_strain")
_KPA_LIMIT = 2000.0
_LOW_PA = 500.0  # below this a whole recording is taken to be in kPa (see the unit checks)
_STRESS_COLUMNS = _PRESSURE_COLUMNS + ("deviator_stress_Pa", "shear_stress_Pa")

_META_RE = re.compile(r"^#\s*([A-Za-z_][A-Za-z0-9_\-]*)\s*:\s*(.*?)\s*$")
# '# control[k]: ...' of a staged recording (k as written, checked when read)
_STAGE_CONTROL_RE = re.compile(r"^#\s*control\s*\[([^\]]*)\]\s*:\s*(.*?)\s*$")
_STAGE_KEY_RE = re.compile(r"^control\[(\d+)\]$")


class RecordingError(ValueError):
    """A recording that cannot be used; the message names the file, line and column or key.

    Attributes ``path``, ``line`` (1-based, or None), ``column`` and ``key`` say where.
    """

    def __init__(self, message: str, *, path: str | None = None, line: int | None = None,
                 column: str | None = None, key: str | None = None):
        self.path = path
        self.line = line
        self.column = column
        self.key = key
        self.reason = message
        where = str(path) if path else "<recording>"
        if line is not None:
            where += f":{line}"
        super().__init__(f"{where}: {message}")


class MissingColumnError(RecordingError, KeyError):
    """A column asked for with :meth:`Recording.column` is not in the recording."""

    def __str__(self) -> str:  # KeyError would quote the message
        return self.args[0]


@dataclass(frozen=True)
class Control:
    """A parsed ``# control:`` line (see the module docstring for the grammar)."""

    driven: str
    constraints: dict[str, str]
    note: str = ""

    def __str__(self) -> str:
        parts = [self.driven]
        parts += [f"{q} {m}".strip() for q, m in self.constraints.items()]
        text = "; ".join(parts)
        return f"{text} ({self.note})" if self.note else text


@dataclass(frozen=True, kw_only=True)
class ControlStage:
    """One stage of a recording's loading program (:meth:`Recording.control_stages`).

    Attributes:
        number: the stage number of the ``stage`` column (None: a recording without one).
        control: the stage's parsed ``# control[k]:`` (or ``# control:``) line.
        start, stop: its rows, ``start`` to ``stop - 1`` (0-based); each row was reached
            under this control from the row before it.
    """

    number: int | None
    control: Control
    start: int
    stop: int

    @property
    def rows(self) -> slice:
        return slice(self.start, self.stop)


def parse_control(text: str, test: str) -> Control:
    """Parse a control line for ``test``; raises ``ValueError`` saying what is allowed."""
    if test not in _DRIVEN:
        raise ValueError(f"unknown test {test!r}; known: {sorted(_DRIVEN)}")
    body = text.strip()
    note = ""
    m = re.search(r"\(([^()]*)\)\s*$", body)
    if m:
        note = m.group(1).strip()
        body = body[: m.start()].strip()
    if "(" in body or ")" in body:
        raise ValueError(f"control {text!r}: a note in parentheses may only end the line")
    clauses = [c.strip() for c in body.split(";")]
    if not clauses or not clauses[0]:
        raise ValueError(f"control {text!r} is empty; expected e.g. "
                         f"'{_DRIVEN[test][0]}; ...' for a {test} test")
    words = clauses[0].split()
    driven = words[0]
    if driven not in _DRIVEN[test] or len(words) > 2 or (len(words) == 2
                                                          and words[1] != "recorded"):
        raise ValueError(f"control {text!r}: the first clause must be the driven quantity, one "
                         f"of {list(_DRIVEN[test])} for a {test} test (optionally 'recorded')")
    constraints: dict[str, str] = {}
    allowed = _CONSTRAINTS[test]
    for clause in clauses[1:]:
        words = clause.split()
        if not words:
            raise ValueError(f"control {text!r}: empty clause between ';'")
        q = words[0]
        mode = " ".join(words[1:])
        if q not in allowed:
            raise ValueError(f"control {text!r}: {q!r} cannot be constrained in a {test} test; "
                             f"allowed: {sorted(allowed)}")
        if mode not in allowed[q]:
            modes = [m or "(no mode)" for m in allowed[q]]
            raise ValueError(f"control {text!r}: {q!r} must be one of {modes} "
                             f"(modes: {list(_MODES)}), got {mode!r}")
        if q in constraints:
            raise ValueError(f"control {text!r}: {q!r} constrained twice")
        constraints[q] = mode
    for q, mode in _IMPLIED[test].items():
        constraints.setdefault(q, mode)
    return Control(driven, constraints, note)


@dataclass(eq=False, kw_only=True)
class Recording:
    """One element test: header metadata and columns (SI, compression positive).

    Attributes:
        test: ``oedometer``, ``simple_shear``, ``isotropic`` or ``triaxial``.
        meta: every ``# key: value`` line, numbers as float (``test`` and ``e0`` included).
        columns: column name -> values, in file order.
        path: where it was read from or written to, if anywhere.
        lines: where things were in the file (``meta`` key -> line, ``header`` line, ``rows``
            line of each data row); None for recordings made in memory.
    """

    test: str
    meta: dict[str, str | float]
    columns: dict[str, np.ndarray]
    path: str | None = None
    lines: dict | None = field(default=None, repr=False)

    @property
    def control(self) -> str:
        """The ``# control:`` line ('' for a staged recording, see :meth:`stage_controls`)."""
        return str(self.meta.get("control", ""))

    @property
    def staged(self) -> bool:
        """Whether the recording has a ``stage`` column or ``# control[k]:`` lines."""
        return STAGE_COLUMN in self.columns or bool(self.stage_controls())

    def stage_controls(self) -> dict[int, str]:
        """Stage number -> its ``# control[k]:`` line, in header order (empty if none)."""
        out = {}
        for key, value in self.meta.items():
            m = _STAGE_KEY_RE.match(key)
            if m:
                out[int(m.group(1))] = str(value)
        return out

    @property
    def e0(self) -> float:
        return float(self.meta["e0"])

    @property
    def n(self) -> int:
        """Number of data rows."""
        for v in self.columns.values():
            return int(len(v))
        return 0

    def has(self, name: str) -> bool:
        return name in self.columns

    def column(self, name: str) -> np.ndarray:
        """The values of column ``name``; :class:`MissingColumnError` names what is there."""
        try:
            return self.columns[name]
        except KeyError:
            raise MissingColumnError(
                f"no column {name!r}; the recording has {list(self.columns)}",
                path=self.path, column=name) from None

    def parsed_control(self) -> Control:
        """The ``# control:`` line parsed (see :func:`parse_control`); the first stage's
        control for a staged recording (all of them: :meth:`control_stages`)."""
        if self.staged:
            return self.control_stages()[0].control
        try:
            return parse_control(self.control, self.test)
        except ValueError as exc:
            raise RecordingError(str(exc), path=self.path, line=_meta_line(self, "control"),
                                 key="control") from None

    def control_stages(self) -> list[ControlStage]:
        """The stages of the loading program in row order: one per run of equal ``stage``
        values, or one for the whole of a recording without a ``stage`` column.

        Raises :class:`RecordingError` for a stage without its ``# control[k]:`` line or a
        control line that does not parse.
        """
        if STAGE_COLUMN not in self.columns:
            return [ControlStage(number=None, control=self.parsed_control(), start=0,
                                 stop=self.n)]
        lines = self.stage_controls()
        s = np.asarray(self.columns[STAGE_COLUMN], dtype=float)
        cuts = [0, *(np.flatnonzero(np.diff(s) != 0) + 1).tolist(), int(s.size)]
        out = []
        for a, b in zip(cuts[:-1], cuts[1:], strict=True):
            k = int(s[a])
            key = f"control[{k}]"
            if k not in lines:
                single = (" ('# control:' is for recordings without a stage column)"
                          if "control" in self.meta else "")
                raise RecordingError(f"{_row_ref(self, a)}column {STAGE_COLUMN!r}: stage {k} "
                                     f"has no '# {key}:' line{single}", path=self.path,
                                     line=_row_line(self, a), column=STAGE_COLUMN)
            try:
                ctl = parse_control(lines[k], self.test)
            except ValueError as exc:
                raise RecordingError(f"'# {key}:' {exc}", path=self.path,
                                     line=_meta_line(self, key), key=key) from None
            out.append(ControlStage(number=k, control=ctl, start=a, stop=b))
        return out

    def copy(self, **changes) -> Recording:
        new = dataclasses.replace(
            self, meta=dict(self.meta), columns={k: v.copy() for k, v in self.columns.items()},
            lines=None)
        for k, v in changes.items():
            setattr(new, k, v)
        return new


# -- reading -----------------------------------------------------------------------------------
def _parse_value(text: str) -> str | float:
    try:
        v = float(text)
    except ValueError:
        return text
    return v


def _read_bytes(path) -> bytes:
    """The contents of a recording file: a regular file of at most MAX_RECORDING_BYTES."""
    path_s = str(path)
    p = Path(path)
    try:
        if p.exists() and not p.is_file():
            what = "a folder" if p.is_dir() else "a device, pipe or socket"
            raise RecordingError(f"not a regular file ({what}); a recording is a CSV file",
                                 path=path_s)
        size = p.stat().st_size
        if size > MAX_RECORDING_BYTES:
            raise RecordingError(f"{size} bytes is larger than a recording may be "
                                 f"({MAX_RECORDING_BYTES / 1e6:g} MB at most)", path=path_s)
        with p.open("rb") as fh:
            data = fh.read(MAX_RECORDING_BYTES + 1)
    except OSError as exc:
        raise RecordingError(f"cannot read: {exc.strerror or exc}", path=path_s) from None
    if len(data) > MAX_RECORDING_BYTES:
        raise RecordingError(f"the file grew larger than a recording may be "
                             f"({MAX_RECORDING_BYTES / 1e6:g} MB at most)", path=path_s)
    return data


def read_recording(path) -> Recording:
    """Read and validate a recording; :class:`RecordingError` names the file and line."""
    rec, _ = _read(path)
    return rec


def _read(path) -> tuple[Recording, bytes]:
    path_s = str(path)
    data = _read_bytes(path)
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise RecordingError(f"not a UTF-8 text file ({exc.reason})", path=path_s) from None
    rec = _parse(text, path_s)
    validate(rec)
    return rec, data


def read_recordings(paths) -> list[Recording]:
    """Read and validate several recordings; the same file given twice is refused.

    Two paths are the same file when they resolve to the same file or when the files have
    identical contents (a copy counts once: it carries no independent data).
    """
    recs: list[Recording] = []
    seen_path: dict[Path, str] = {}
    seen_hash: dict[str, str] = {}
    for path in paths:
        path_s = str(path)
        try:
            key = Path(path).resolve()
        except OSError:
            key = Path(path).absolute()
        if key in seen_path:
            raise RecordingError(f"given twice: the same file as {seen_path[key]}; each "
                                 "recording may be given once", path=path_s)
        seen_path[key] = path_s
        rec, data = _read(path)
        digest = hashlib.sha256(data).hexdigest()
        if digest in seen_hash:
            raise RecordingError(f"identical to {seen_hash[digest]} (same contents); each "
                                 "recording may be given once", path=path_s)
        seen_hash[digest] = path_s
        recs.append(rec)
    return recs


def _separator_hint(raw: str) -> str:
    """A hint naming the separator a line that is not comma-separated uses ('' if none)."""
    for sep, name in ((";", "';'"), ("\t", "tab")):
        if sep in raw:
            return (f"; separator {name} found: recordings use commas (',') between values "
                    "and '.' as the decimal point")
    return ""


def _parse(text: str, path: str) -> Recording:
    lines = text.splitlines()
    if not any(ln.strip() for ln in lines):
        raise RecordingError("the file is empty; a recording starts with "
                             "'# biomassfe-recording: 1'", path=path, line=1 if lines else None)
    meta: dict[str, str | float] = {}
    meta_lines: dict[str, int] = {}
    i = 0
    while i < len(lines):
        raw = lines[i].strip()
        if raw.startswith("#"):
            m = _META_RE.match(raw)
            ms = None if m else _STAGE_CONTROL_RE.match(raw)
            if ms:
                number = ms.group(1).strip()
                if not re.fullmatch(r"\d+", number):
                    raise RecordingError(f"'# control[{number}]:' - the stage number "
                                         f"{number!r} is not an integer >= 0", path=path,
                                         line=i + 1, key="control")
                key = f"control[{int(number)}]"
                if key in meta:
                    raise RecordingError(f"header key {key!r} given twice (first on line "
                                         f"{meta_lines[key]})", path=path, line=i + 1, key=key)
                meta[key] = ms.group(2)
                meta_lines[key] = i + 1
            elif m:
                key, value = m.group(1), m.group(2)
                if key in meta:
                    raise RecordingError(f"header key {key!r} given twice (first on line "
                                         f"{meta_lines[key]})", path=path, line=i + 1, key=key)
                meta[key] = _parse_value(value)
                meta_lines[key] = i + 1
        elif raw:
            break
        i += 1
    if i == len(lines):
        raise RecordingError("no header row and no data: the file has only '#' lines",
                             path=path, line=len(lines))
    header_line = i + 1
    header = [h.strip() for h in lines[i].split(",")]
    if len(header) == 1 and _separator_hint(lines[i]):
        raise RecordingError(f"header row {lines[i].strip()!r} is not comma-separated"
                             + _separator_hint(lines[i]), path=path, line=header_line)
    if "biomassfe-recording" not in meta:
        raise RecordingError("missing '# biomassfe-recording: 1' (the first line of every "
                             "recording)", path=path, line=1, key="biomassfe-recording")
    test = meta.get("test")
    test = test if isinstance(test, str) else ("" if test is None else str(test))
    for j, name in enumerate(header):
        if not name:
            raise RecordingError(f"empty column name (field {j + 1}) in the header row",
                                 path=path, line=header_line)
        if name in header[:j]:
            raise RecordingError(f"column {name!r} appears twice in the header row",
                                 path=path, line=header_line, column=name)
    rows: list[list[float]] = []
    row_lines: list[int] = []
    ncol = len(header)
    for k in range(i + 1, len(lines)):
        raw = lines[k].strip()
        if not raw:
            continue
        if raw.startswith("#"):
            raise RecordingError("'#' lines must come before the header row", path=path,
                                 line=k + 1)
        fields = raw.split(",")
        if len(fields) != ncol:
            raise RecordingError(f"{len(fields)} values but the header has {ncol} columns"
                                 + _separator_hint(raw), path=path, line=k + 1)
        vals = []
        for name, tok in zip(header, fields, strict=True):
            tok = tok.strip()
            try:
                v = float(tok)
            except ValueError:
                what = "an empty value" if not tok else f"{tok!r} is not a number"
                raise RecordingError(f"column {name!r}: {what}", path=path, line=k + 1,
                                     column=name) from None
            if not math.isfinite(v):
                raise RecordingError(f"column {name!r}: {tok!r} is not a finite number "
                                     "(NaN and infinity are not allowed)", path=path,
                                     line=k + 1, column=name)
            vals.append(v)
        rows.append(vals)
        row_lines.append(k + 1)
    data = np.array(rows, dtype=float).reshape(len(rows), ncol)
    columns = {name: data[:, j].copy() for j, name in enumerate(header)}
    return Recording(test=test, meta=meta, columns=columns, path=path,
                     lines={"meta": meta_lines, "header": header_line, "rows": row_lines})


# -- validation --------------------------------------------------------------------------------
def _meta_line(rec: Recording, key: str) -> int | None:
    if rec.lines is None:
        return None
    return rec.lines["meta"].get(key)


def _end_of_meta(rec: Recording) -> int | None:
    return None if rec.lines is None else rec.lines["header"]


def _row_line(rec: Recording, row: int) -> int | None:
    if rec.lines is None:
        return None
    return rec.lines["rows"][row]


def _row_ref(rec: Recording, row: int) -> str:
    return "" if rec.lines is not None else f"row {row + 1}: "


def validate(rec: Recording) -> None:
    """Check a recording against the format; raise :class:`RecordingError` on the first fault."""
    path = rec.path

    def err(msg, line=None, **kw):
        raise RecordingError(msg, path=path, line=line, **kw)

    meta = rec.meta
    version = meta.get("biomassfe-recording")
    if version is None:
        err("missing '# biomassfe-recording: 1' (the first line of every recording)", 1,
            key="biomassfe-recording")
    if version != FORMAT_VERSION:
        err(f"unsupported recording format version {_format_meta(version)}; this biomassfe "
            f"reads '# biomassfe-recording: {FORMAT_VERSION}'",
            _meta_line(rec, "biomassfe-recording"), key="biomassfe-recording")
    staged = rec.staged
    for key in REQUIRED_META:
        if key == "control" and staged:
            continue  # checked with the stages below
        if key not in meta:
            err(f"missing required header line '# {key}: ...'", _end_of_meta(rec), key=key)
    if meta["test"] != rec.test:
        err(f"header says test {meta['test']!r} but the recording's test is {rec.test!r}",
            _meta_line(rec, "test"), key="test")
    if rec.test not in TEST_COLUMNS:
        later = " (hopper and ramp recordings are not supported yet)" if rec.test in (
            "hopper", "ramp") else ""
        err(f"unknown test {rec.test!r}; known: {sorted(TEST_COLUMNS)}{later}",
            _meta_line(rec, "test"), key="test")
    if meta["sign"] != SIGN:
        err(f"sign convention {meta['sign']!r} is not supported; recordings are "
            f"'# sign: {SIGN}' (convert tension-positive data by negating stresses and strains)",
            _meta_line(rec, "sign"), key="sign")
    for key in ("e0", "particle_density_kg_m3", "cell_pressure_Pa", "normal_stress_Pa"):
        if key in meta:
            v = meta[key]
            if not isinstance(v, float) or not math.isfinite(v) or v <= 0:
                err(f"'# {key}:' must be a positive number, got {v!r}", _meta_line(rec, key),
                    key=key)
    units = meta.get("units")
    if units is not None:
        u = str(units).strip()
        if not re.match(r"(?i)^SI\b", u) or re.search(r"(?i)kpa|mpa|percent|%", u):
            err(f"'# units: {u}' — recordings must be in SI units (Pa, strains as fractions, "
                "s); convert the columns and write '# units: SI'", _meta_line(rec, "units"),
                key="units")
    test = rec.test
    if test == "triaxial" and "cell_pressure_Pa" not in meta:
        err("a triaxial recording needs '# cell_pressure_Pa: ...' (the confining pressure)",
            _end_of_meta(rec), key="cell_pressure_Pa")
    if test == "simple_shear" and "normal_stress_Pa" not in meta and \
            "normal_stress_Pa" not in rec.columns:
        err("a simple-shear recording needs '# normal_stress_Pa: ...' or a normal_stress_Pa "
            "column", _end_of_meta(rec), key="normal_stress_Pa")

    # columns
    allowed = TEST_COLUMNS[test]
    header_line = None if rec.lines is None else rec.lines["header"]
    for name in rec.columns:
        if name not in allowed and name != STAGE_COLUMN:
            err(f"unknown column {name!r} for a {test} test; allowed: {list(allowed)}",
                header_line, column=name)
    if staged:
        controls = _stage_control_lines(rec, err)
    else:
        controls = [("control", rec.control, header_line)]
    for key, text, missing_line in controls:
        try:
            control = parse_control(text, test)
        except ValueError as exc:
            err(str(exc) if key == "control" else f"'# {key}:' {exc}", _meta_line(rec, key),
                key=key)
        needed = list(QUANTITY_COLUMNS[(test, control.driven)])
        for q, mode in control.constraints.items():
            if mode == "recorded":
                needed += QUANTITY_COLUMNS[(test, q)]
            if mode == "constant" and (test, q) in _CONSTANT_KEYS:
                ckey = _CONSTANT_KEYS[(test, q)]
                if ckey not in meta and ckey not in rec.columns:
                    err(f"{key} says {q} constant but there is no '# {ckey}:' line",
                        _meta_line(rec, key), key=ckey)
        for name in needed:
            if name not in rec.columns:
                err(f"{key} {text!r} needs the column {name!r}, which is missing",
                    missing_line, column=name)
    n = rec.n
    if n == 0:
        err("no data rows (header only)", header_line)
    for name, v in rec.columns.items():
        v = np.asarray(v)
        if v.shape != (n,):
            err(f"column {name!r} has shape {v.shape}, expected ({n},)", header_line,
                column=name)
        bad = ~np.isfinite(v)
        if bad.any():
            r = int(np.flatnonzero(bad)[0])
            err(f"{_row_ref(rec, r)}column {name!r}: {v[r]!r} is not a finite number",
                _row_line(rec, r), column=name)

    if staged:
        _check_stages(rec, err)
    if "time_s" in rec.columns:
        t = rec.columns["time_s"]
        if t[0] < 0:
            err(f"{_row_ref(rec, 0)}time_s is negative ({t[0]!r} s)", _row_line(rec, 0),
                column="time_s")
        dt = np.diff(t)
        if (dt <= 0).any():
            r = int(np.flatnonzero(dt <= 0)[0]) + 1
            how = "repeats" if dt[r - 1] == 0 else "decreases"
            err(f"{_row_ref(rec, r)}time_s {how} ({t[r - 1]!r} s, then {t[r]!r} s); time must "
                "increase from row to row", _row_line(rec, r), column="time_s")
    if "void_ratio" in rec.columns:
        e = rec.columns["void_ratio"]
        if (e <= 0).any():
            r = int(np.flatnonzero(e <= 0)[0])
            err(f"{_row_ref(rec, r)}void_ratio must be positive, got {e[r]!r}",
                _row_line(rec, r), column="void_ratio")
    _check_units(rec, err)
    _check_strains(rec, err)


def _stage_control_lines(rec: Recording, err) -> list[tuple[str, str, int | None]]:
    """``(key, text, line)`` of each ``# control[k]:`` line of a staged recording; the form
    checks that need no rows (one form of control line, a stage column)."""
    lines = rec.stage_controls()
    if not lines:
        single = "instead of '# control:' " if "control" in rec.meta else ""
        err(f"the recording has a {STAGE_COLUMN!r} column: give one '# control[k]:' line per "
            f"stage {single}(k = the stage number)", _end_of_meta(rec), key="control")
    first = f"control[{next(iter(lines))}]"
    if "control" in rec.meta:
        err(f"both '# control:' (line {_meta_line(rec, 'control')}) and '# {first}:' are "
            "given; a recording has one '# control:' line, or a 'stage' column and one "
            "'# control[k]:' line per stage", _meta_line(rec, first), key=first)
    if STAGE_COLUMN not in rec.columns:
        err(f"'# {first}:' needs a {STAGE_COLUMN!r} column giving each row's stage (a recording "
            "without one is a single stage under '# control:')", _meta_line(rec, first),
            key=first)
    return [(f"control[{k}]", text, _meta_line(rec, f"control[{k}]"))
            for k, text in lines.items()]


def _check_stages(rec: Recording, err) -> None:
    """The stage column: integers, each stage's rows consecutive, numbered in order, every
    stage with its control line and every control line with rows."""
    s = np.asarray(rec.columns[STAGE_COLUMN], dtype=float)
    bad = (s != np.round(s)) | (s < 0)
    if bad.any():
        r = int(np.flatnonzero(bad)[0])
        err(f"{_row_ref(rec, r)}column {STAGE_COLUMN!r}: {s[r]!r} is not a stage number (an "
            "integer >= 0)", _row_line(rec, r), column=STAGE_COLUMN)
    d = np.diff(s)
    jump = (d != 0) & (d != 1)
    if jump.any():
        r = int(np.flatnonzero(jump)[0]) + 1
        how = "decreases" if d[r - 1] < 0 else "skips"
        err(f"{_row_ref(rec, r)}column {STAGE_COLUMN!r} {how} from {s[r - 1]:g} to {s[r]:g}: "
            "the rows of a stage are consecutive and the stages follow in order, the stage "
            "number rising by one from one stage to the next", _row_line(rec, r),
            column=STAGE_COLUMN)
    stages = rec.control_stages()  # raises for a stage without its control line
    numbers = {st.number for st in stages}
    for k in rec.stage_controls():
        if k not in numbers:
            err(f"'# control[{k}]:' is for stage {k}, which no row has (the {STAGE_COLUMN!r} "
                f"column has stages {sorted(numbers)})", _meta_line(rec, f"control[{k}]"),
                key=f"control[{k}]")


def _check_units(rec: Recording, err) -> None:
    meta = rec.meta
    refs = {k: float(meta[k]) for k in _REFERENCE_KEYS if isinstance(meta.get(k), float)}
    for name in _FRACTION_STRAINS:
        if name in rec.columns:
            v = rec.columns[name]
            big = np.abs(v) > 1.0
            if big.any():
                r = int(np.flatnonzero(big)[0])
                err(f"{_row_ref(rec, r)}column {name!r} = {v[r]!r}: strains beyond 1 in "
                    f"magnitude look like percent; strains are fractions (divide by 100)",
                    _row_line(rec, r), column=name)
    for name in _PRESSURE_COLUMNS:
        if name not in rec.columns:
            continue
        v = rec.columns[name]
        if (v < 0).all():
            err(f"column {name!r}: every value is negative; recordings are compression "
                "positive (this looks tension positive)", _row_line(rec, 0), column=name)
        m = float(np.abs(v).max())
        for key, s in refs.items():
            if s >= _KPA_LIMIT and m < _KPA_LIMIT and m < s / 100.0:
                r = int(np.argmax(np.abs(v)))
                err(f"{_row_ref(rec, r)}column {name!r} never exceeds {m:g} while "
                    f"'# {key}: {s:g}' is in Pa: the column looks like kPa (columns ending in "
                    "_Pa are in Pa)", _row_line(rec, r), column=name)
            if m >= _KPA_LIMIT and s < _KPA_LIMIT and s < m / 100.0:
                err(f"'# {key}: {s:g}' is far below column {name!r} (up to {m:g} Pa): the "
                    "header value looks like kPa (keys ending in _Pa are in Pa)",
                    _meta_line(rec, key), key=key)

    low_ok = str(meta.get("low_stress", "")).strip().lower() in ("yes", "true", "1")
    peaks = [float(np.abs(rec.columns[c]).max()) for c in _STRESS_COLUMNS if c in rec.columns
             and rec.columns[c].size]
    if not low_ok:
        where = None
        if rec.test in ("triaxial", "simple_shear") and refs and max(refs.values()) < _LOW_PA:
            key = max(refs, key=refs.get)
            where = (f"'# {key}: {refs[key]:g}' is below {_LOW_PA:g} Pa",
                     _meta_line(rec, key), {"key": key})
        elif peaks and max(peaks) < _LOW_PA:
            where = (f"no stress in the file exceeds {max(peaks):g} Pa", _row_line(rec, 0), {})
        if where is not None:
            msg, line, kw = where
            err(f"{msg}: the stresses look like kPa throughout (columns and keys ending in _Pa "
                "are in Pa); convert them, or add '# low_stress: yes' if the test really ran "
                f"below {_LOW_PA:g} Pa", line, **kw)


# per test: the load column and the strain that must follow it (see the unit checks)
_LOAD_STRAIN = {"oedometer": ("axial_stress_Pa", "axial_strain"),
                "isotropic": ("mean_stress_Pa", "volumetric_strain"),
                "triaxial": ("deviator_stress_Pa", "axial_strain")}
# per test: the column holding the volumetric strain
_VOLUMETRIC = {"oedometer": "axial_strain", "isotropic": "volumetric_strain",
               "triaxial": "volumetric_strain"}
_VOID_ATOL = 0.005
_VOID_RTOL = 0.1


def _check_strains(rec: Recording, err) -> None:
    """Strain sign against the load, and the void ratio against the volumetric strain."""
    cols = rec.columns
    pair = _LOAD_STRAIN.get(rec.test)
    if pair and pair[0] in cols and pair[1] in cols and rec.n > 1:
        load_name, strain_name = pair
        load, eps = cols[load_name], cols[strain_name]
        if rec.test == "triaxial":
            i = int(np.argmax(np.abs(load)))
            direction = float(np.sign(load[i]))
        else:
            i = int(np.argmax(load))
            direction = 1.0 if load[i] > load[0] else 0.0
        span = float(np.ptp(eps))
        if direction and span > 0 and direction * (eps[i] - eps[0]) < -0.5 * span:
            how = "swells under the rising load"
            if rec.test == "triaxial":
                how = ("lengthens under a compressive deviator stress" if direction > 0 else
                       "shortens under an extensive deviator stress")
            err(f"{_row_ref(rec, i)}column {strain_name!r} = {eps[i]!r} where {load_name!r} "
                f"peaks ({load[i]:g} Pa): the sample {how}. Recordings are "
                f"'# sign: {SIGN}' for strains as for stresses ({strain_name} > 0 when the "
                "sample is compressed); negate the strain columns if they are tension "
                "positive", _row_line(rec, i), column=strain_name)
    vol = _VOLUMETRIC.get(rec.test)
    if vol in cols and "void_ratio" in cols and isinstance(rec.meta.get("e0"), float):
        e0 = float(rec.meta["e0"])
        e = cols["void_ratio"]
        pred = e0 - (1.0 + e0) * cols[vol]
        tol = _VOID_ATOL + _VOID_RTOL * max(float(np.ptp(e)), float(np.ptp(pred)))
        off = np.abs(e - pred)
        if (off > tol).any():
            r = int(np.argmax(off))
            hint = ("check '# e0:', the void_ratio column and the strains (fractions, "
                    "compression positive)")
            change, change_pred = e0 - e[r], e0 - pred[r]
            if change != 0 and 30.0 < change_pred / change < 300.0:
                hint = (f"the strains look like percent: {vol} = {cols[vol][r]!r} is read "
                        f"as a fraction ({cols[vol][r] * 100:g} %); strains are fractions, "
                        "so divide percent strain columns by 100")
            err(f"{_row_ref(rec, r)}void_ratio = {e[r]!r} but e0 - (1 + e0) {vol} = "
                f"{pred[r]:.6g} (e0 = {e0:g}, {vol} = {cols[vol][r]!r}); they differ by "
                f"more than {tol:.3g}: {hint}", _row_line(rec, r), column="void_ratio")


# -- writing -----------------------------------------------------------------------------------
def _format_meta(v) -> str:
    if isinstance(v, (float, int, np.floating, np.integer)) and not isinstance(v, bool):
        f = float(v)
        if f.is_integer() and abs(f) < 1e15:
            return str(int(f))
        return repr(f)
    s = str(v)
    if "\n" in s or "\r" in s:
        raise ValueError(f"header value {s!r} spans lines")
    return s


def write_recording(path, rec: Recording, *, digits: int | None = 10) -> None:
    """Validate ``rec`` and write it to ``path`` (parent folders are created).

    ``digits`` significant digits per value (None: the shortest exact representation).
    """
    rec_check = dataclasses.replace(rec, path=str(path), lines=None)
    validate(rec_check)
    first = ("biomassfe-recording", "test")
    out = [f"# biomassfe-recording: {FORMAT_VERSION}", f"# test: {rec.test}"]
    for key, value in rec.meta.items():
        if key in first:
            continue
        if not (_META_RE.match(f"# {key}: x") or _STAGE_KEY_RE.match(key)):
            raise ValueError(f"header key {key!r} is not a valid name")
        out.append(f"# {key}: {_format_meta(value)}")
    names = list(rec.columns)
    out.append(",".join(names))
    data = np.column_stack([np.asarray(rec.columns[k], dtype=float) for k in names])
    fmt = (lambda x: repr(float(x))) if digits is None else (lambda x: f"{x:.{digits}g}")
    out.extend(",".join(fmt(x) for x in row) for row in data)
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text("\n".join(out) + "\n", encoding="utf-8")
    rec.path = str(path)


def make_recording(test: str, columns: dict, **meta) -> Recording:
    """A recording made in memory, with the standard header keys filled in.

    ``meta`` must hold ``e0`` and ``control``; ``sign`` and the version are added.
    """
    m: dict[str, str | float] = {"biomassfe-recording": float(FORMAT_VERSION), "test": test}
    m.update({k: (float(v) if isinstance(v, (int, float, np.floating)) and
                  not isinstance(v, bool) else v) for k, v in meta.items()})
    m.setdefault("sign", SIGN)
    order = (STAGE_COLUMN, *TEST_COLUMNS.get(test, tuple(columns)))
    cols = {k: np.asarray(columns[k], dtype=float) for k in order if k in columns}
    cols.update({k: np.asarray(v, dtype=float) for k, v in columns.items() if k not in cols})
    return Recording(test=test, meta=m, columns=cols)
