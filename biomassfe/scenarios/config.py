"""Scenario files: one TOML file per experiment, every key declared, typed and range-checked.

A scenario file has one table per concern (names other tools rely on; see
``docs/scenarios.md``)::

    [material]              model, params (a named set or a [[set]] TOML file), overrides
    [hopper]                the rig: half_angle_deg, outlet_width, wall_friction_deg, ...
    [run]                   durations, stop rules, output and checkpoint cadence, numerics
    [output]                pictures

Exactly one geometry table (``[hopper]``, later ``[ramp]`` or ``[intruder]``) says which
experiment it is. Each table is a frozen dataclass below whose fields carry their type, default,
allowed range and unit (:func:`key`); :func:`load` checks every key of the file and of the
``--set table.key=value`` overrides the same way, and an error names the file, the key, the
value and what is allowed. :func:`dump` writes the resolved scenario back as TOML (every key,
defaults included), which is what a run folder keeps next to its results.

In ``[material]`` every key other than the table's own (``model``, ``params``,
``moisture_content``, ``d50``) overrides a parameter of the chosen model (``phi_c = 40.0``,
``integrator = "euler"``); the model's parameter dataclass validates it.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

#: the most a scenario file may weigh (a scenario is a few hundred bytes; anything larger is
#: the wrong file)
MAX_FILE_BYTES = 1 << 20


class ScenarioError(ValueError):
    """An invalid scenario: the message names the file, the key, the value and what is
    allowed."""

    def __init__(self, key: str, value: Any, allowed: str, source: str | None = None):
        self.key = key
        self.value = value
        self.allowed = allowed
        self.source = source
        where = f"{source}: " if source else ""
        shown = "(missing)" if value is _MISSING else repr(value)
        super().__init__(f"{where}key '{key}' = {shown} is invalid; allowed: {allowed}")


class _Missing:
    def __repr__(self) -> str:
        return "(missing)"


_MISSING = _Missing()


def key(default: Any = None, *, kind: type | tuple = float, lo: float | None = None,
        hi: float | None = None, lo_open: bool = True, hi_open: bool = True,
        choices: tuple | None = None, unit: str = "", doc: str = "", optional: bool = False):
    """A scenario key as a dataclass field: its type, default, range or choices, unit, doc.

    ``optional=True``: the key may be absent (default None); otherwise ``default`` is used
    when absent. ``kind=list`` keys hold lists of numbers.
    """
    meta = {"kind": kind, "lo": lo, "hi": hi, "lo_open": lo_open, "hi_open": hi_open,
            "choices": choices, "unit": unit, "doc": doc, "optional": optional}
    return dataclasses.field(default=default, metadata=meta)


def describe(meta: Mapping) -> str:
    """The allowed values of a key, in words (for error messages and the docs)."""
    kind = meta["kind"]
    if meta.get("choices"):
        return "one of " + ", ".join(repr(c) for c in meta["choices"])
    if meta.get("optional") and kind is not str:
        return describe({**meta, "optional": False}) + ' or "none"'
    if kind is bool:
        return "true or false"
    if kind is str:
        return "a string"
    lo, hi = meta.get("lo"), meta.get("hi")
    left = "(" if meta.get("lo_open", True) else "["
    right = ")" if meta.get("hi_open", True) else "]"
    unit = f" {meta['unit']}" if meta.get("unit") not in (None, "", "-") else ""
    lo_s = "-inf" if lo is None else f"{lo:g}"
    hi_s = "inf" if hi is None else f"{hi:g}"
    rng = f"{left}{lo_s}, {hi_s}{right}"
    what = {int: "an integer", list: "a list of numbers each in"}.get(kind, "a number in")
    return f"{what} {rng}{unit}"


def _in_range(v: float, meta: Mapping) -> bool:
    lo, hi = meta.get("lo"), meta.get("hi")
    if lo is not None and (v <= lo if meta.get("lo_open", True) else v < lo):
        return False
    return not (hi is not None and (v >= hi if meta.get("hi_open", True) else v > hi))


def _coerce(name: str, value: Any, meta: Mapping, source: str | None) -> Any:
    kind = meta["kind"]
    allowed = describe(meta)
    if value is None or (meta.get("optional") and value == "none"):
        # "none" unsets an optional key (--set hopper.fill_height=none, then fill_mass)
        if meta.get("optional"):
            return None
        raise ScenarioError(name, value, allowed, source)
    if kind is bool:
        if not isinstance(value, bool):
            raise ScenarioError(name, value, allowed, source)
        return value
    if kind is str:
        if not isinstance(value, str):
            raise ScenarioError(name, value, allowed, source)
        if meta.get("choices") and value not in meta["choices"]:
            raise ScenarioError(name, value, allowed, source)
        return value
    if kind is list:
        if not isinstance(value, (list, tuple)):
            value = [value]
        out = []
        for item in value:
            if isinstance(item, bool) or not isinstance(item, (int, float)):
                raise ScenarioError(name, value, allowed, source)
            if not math.isfinite(float(item)) or not _in_range(float(item), meta):
                raise ScenarioError(name, value, allowed, source)
            out.append(float(item))
        return tuple(out)
    # numbers: reject booleans (TOML true is not 1) and strings
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ScenarioError(name, value, allowed, source)
    if kind is int:
        if isinstance(value, float) and not value.is_integer():
            raise ScenarioError(name, value, allowed, source)
        value = int(value)
    else:
        value = float(value)
    if not math.isfinite(value) or not _in_range(value, meta):
        raise ScenarioError(name, value, allowed, source)
    return value


# --------------------------------------------------------------------------- the tables
@dataclasses.dataclass(frozen=True, kw_only=True)
class MaterialTable:
    """``[material]``: the constitutive model and its parameters."""

    model: str = key("hypoplastic", kind=str, doc="constitutive plugin name "
                     "(constitutive.available())")
    params: str = key("pine-as-ground", kind=str, doc="a named parameter set "
                      "(constitutive.parameter_sets()) or a path to a [[set]] TOML file as "
                      "`biomassfe calibrate` writes it (relative to the scenario file)")
    moisture_content: float | None = key(optional=True, lo=0.0, hi=5.0, lo_open=False,
                                         unit="-", doc="moisture content as a fraction (0.3 = "
                                         "30 %); default: the parameter set's own, if any. "
                                         "Gives the effective solid flux, Eqs. 6.3-6.4")
    d50: float = key(1.0e-3, lo=0.0, hi=0.1, unit="m", doc="median particle size d50 (Table "
                     "4.1: as-ground pine-1 1.00 mm), for the throughput Eq. 4.5 and the "
                     "pore air's permeability")
    pore_air: bool = key(False, kind=bool, doc="the air in the pores: Darcy flow through the "
                         "skeleton with Kozeny-Carman's permeability of grains of size d50 "
                         "(biomassfe.solver.pore_air); false: a dry bulk in vacuum, as the "
                         "thesis's models")
    tensile_strength: float = key(0.0, lo=0.0, hi=1.0e5, lo_open=False, unit="Pa",
                                  doc="isotropic tensile strength c_t of the skeleton: the "
                                  "model runs on the stress shifted by c_t into compression "
                                  "(constitutive.extensions.cohesion), an apparent cohesion "
                                  "c_t tan(phi); 0: cohesionless, as the thesis's models")
    overrides: tuple = dataclasses.field(default=(), metadata={"internal": True})

    #: keys of the table itself; every other key of [material] overrides a model parameter
    OWN = ("model", "params", "moisture_content", "d50", "pore_air", "tensile_strength")


@dataclasses.dataclass(frozen=True, kw_only=True)
class HopperTable:
    """``[hopper]``: a wedge hopper with a bin above it, or a flat silo (half angle 90 deg);
    plane strain, thesis sec. 2.5.1, 3.2.2, Fig. 2.11(a), 3.2(c)."""

    half_angle_deg: float = key(30.0, lo=0.0, hi=90.0, hi_open=False, unit="deg",
                                doc="hopper half angle mu from the vertical (90: flat silo)")
    outlet_width: float = key(0.06, lo=0.0, unit="m", doc="outlet width W (less than "
                              "bin_width)")
    wall_friction_deg: float = key(8.5, lo=0.0, hi=90.0, lo_open=False, unit="deg",
                                   doc="wall friction angle phi_w of the hopper and bin walls "
                                   "(carbon steel: 8.5 deg, sec. 2.5.1)")
    wall_contact: str = key("coulomb", kind=str, choices=("coulomb", "no_slip"),
                            doc="Coulomb friction at phi_w, or no slip (chapter 6)")
    bin_width: float = key(0.6, lo=0.0, hi=10.0, unit="m", doc="inner width of the bin")
    bin_height: float = key(0.6, lo=0.0, hi=20.0, unit="m", doc="height of the bin walls")
    wall_length: float | None = key(optional=True, lo=0.0, unit="m", doc="length of the "
                                    "sliding hopper plates (default: the wetted length)")
    fill_height: float | None = key(optional=True, lo=0.0, unit="m", doc="height of the flat "
                                    "fill above the hopper tip (default 0.68 m, sec. 2.5.1, "
                                    "when fill_mass is not given)")
    fill_mass: float | None = key(optional=True, lo=0.0, unit="kg", doc="instead of "
                                  "fill_height: the mass charged into the whole rig of depth "
                                  "axial_length (chapter 3: about 28 kg)")
    initial_density: float | None = key(optional=True, lo=0.0, unit="kg/m3",
                                        doc="bulk density at charging (one of "
                                        "initial_density, initial_void_ratio, initial_packing)")
    initial_void_ratio: float | None = key(optional=True, lo=0.0, unit="-",
                                           doc="void ratio at charging")
    initial_packing: float | None = key(optional=True, lo=0.0, hi=1.5, lo_open=False,
                                        unit="-", doc="relative packing xi = (e - e_d0) / "
                                        "(e_c0 - e_d0) at charging (sec. 4.3.1); default 0.5")
    axial_length: float = key(0.4, lo=0.0, hi=100.0, unit="m", doc="depth L of the rig "
                              "perpendicular to the section (0.4 m)")
    cell_size: float = key(0.015, lo=0.0, hi=0.2, unit="m", doc="element size h (15 mm, "
                           "sec. 3.2.3)")
    outlet_refinement: float = key(0.5, lo=0.0, hi=1.0, hi_open=False, unit="-",
                                   doc="element size at the outlet as a fraction of cell_size "
                                   "(held at the outlet line through the discharge; 1: none, as "
                                   "the thesis's structured mesh)")
    side_wall_friction_deg: float = key(0.0, lo=0.0, hi=90.0, lo_open=False, unit="deg",
                                        doc="friction of the two plates that bound the rig "
                                        "out of plane (0: a slice without them, as the "
                                        "thesis's model)")
    opening: str = key("gate", kind=str, choices=("gate", "slide"),
                       doc="open by removing a gate at the outlet, or by sliding the hopper "
                       "plates along their lines from closed (chapter 3)")
    opening_time: float = key(0.1, lo=0.0, hi=100.0, lo_open=False, unit="s",
                              doc="time the sliding plates take to open (opening = slide)")
    half: bool = key(True, kind=bool, doc="model the right half with a symmetry line")


@dataclasses.dataclass(frozen=True, kw_only=True)
class RampTable:
    """``[ramp]``: the inclined plane of thesis chapter 5 (sec. 5.2.1, Fig. 5.1): a storage box
    at the top of a ramp with a glued-particle (no-slip) base; the box's front wall is slid
    up to open the gate h0. Plane strain: the section at the ramp's middle plane."""

    angle_deg: float = key(34.0, lo=0.0, hi=90.0, lo_open=False, unit="deg",
                           doc="ramp inclination theta from the horizontal (29.5-40 deg tested)")
    gate_opening_m: float = key(0.31, lo=0.0, unit="m", doc="gate opening h0 perpendicular to "
                                "the ramp (0.25-0.35 m tested; at most box_height)")
    ramp_length: float = key(1.22, lo=0.0, hi=100.0, unit="m", doc="ramp length from the gate")
    box_height: float = key(0.915, lo=0.0, hi=10.0, unit="m", doc="storage box height")
    box_width: float = key(0.3048, lo=0.0, hi=10.0, unit="m", doc="storage box length along "
                           "the ramp (not in the thesis: 1 ft assumed)")
    fill_height: float | None = key(optional=True, lo=0.0, unit="m", doc="material height in "
                                    "the box along its walls (default: box_height)")
    initial_density: float | None = key(optional=True, lo=0.0, unit="kg/m3",
                                        doc="bulk density at charging")
    initial_void_ratio: float | None = key(optional=True, lo=0.0, unit="-",
                                           doc="void ratio at charging")
    initial_packing: float | None = key(optional=True, lo=0.0, hi=1.5, lo_open=False,
                                        unit="-", doc="relative packing xi = (e - e_d0) / "
                                        "(e_c0 - e_d0) at charging; default 0.5")
    base_contact: str = key("no_slip", kind=str, choices=("no_slip", "coulomb"),
                            doc="the ramp and box floor: glued particles (no slip, sec. "
                            "5.2.1) or Coulomb friction at base_friction_deg")
    base_friction_deg: float = key(30.0, lo=0.0, hi=90.0, lo_open=False, unit="deg",
                                   doc="friction of the floor with base_contact = coulomb")
    box_wall_friction_deg: float = key(0.0, lo=0.0, hi=90.0, lo_open=False, unit="deg",
                                       doc="friction of the box walls (0: the normal velocity "
                                       "only, as the thesis's model constrained them)")
    side_wall_friction_deg: float = key(0.0, lo=0.0, hi=90.0, lo_open=False, unit="deg",
                                        doc="friction of the ramp's and box's two side walls "
                                        "out of plane (0: the plane-strain section without "
                                        "them, as in the thesis's model)")
    side_wall_spacing: float = key(0.3048, lo=0.0, hi=10.0, unit="m", doc="width between the "
                                   "side walls (not in the thesis: 1 ft assumed, as box_width)")
    cell_size: float = key(0.02, lo=0.0, hi=0.2, unit="m", doc="element size h")
    gate_refinement: float = key(0.5, lo=0.0, hi=1.0, hi_open=False, unit="-",
                                 doc="element size at the gate as a fraction of cell_size")
    flow_stop_speed: float = key(0.005, lo=0.0, hi=1.0, unit="m/s", doc="the flow has stopped "
                                 "when the root-mean-square speed of the nodes on the ramp "
                                 "stays below this for 0.2 s")


@dataclasses.dataclass(frozen=True, kw_only=True)
class IntruderTable:
    """``[intruder]``: the axial intruder shear test of thesis sec. 2.4 (Fig. 2.7): rain-fall
    fill to H in a cylinder, a preload sigma_v through the lid, the inner lid removed, a piston
    in the base pushed up into the sample. Axisymmetric."""

    preload_Pa: float = key(7500.0, lo=0.0, hi=1e6, lo_open=False, unit="Pa",
                            doc="vertical stress sigma_v applied through the whole lid before "
                            "the test (0-7.5 kPa in Fig. 2.8, 2.10)")
    fill_height_m: float = key(0.095, lo=0.0, hi=2.0, unit="m", doc="sample height H after "
                               "filling (95 mm in Fig. 2.8)")
    container_radius: float = key(0.1778, lo=0.0, hi=5.0, unit="m", doc="inner radius of the "
                                  "container (7 in)")
    intruder_radius: float = key(0.0508, lo=0.0, hi=5.0, unit="m", doc="radius of the piston "
                                 "intruder (2 in)")
    lid_inner_radius: float = key(0.127, lo=0.0, hi=5.0, unit="m", doc="radius of the inner "
                                  "lid (5 in)")
    intrusion_m: float = key(0.04, lo=0.0, hi=1.0, unit="m", doc="how far the intruder goes "
                             "up (40 mm)")
    intruder_speed: float = key(0.02, lo=0.0, hi=1.0, unit="m/s", doc="intruder speed; the "
                                "test's 10 mm/min is quasi-static, and docs/intruder.md shows "
                                "the peak force does not change at this speed")
    wall_friction_deg: float = key(15.0, lo=0.0, hi=90.0, lo_open=False, unit="deg",
                                   doc="friction of the container, base, lid ring and intruder "
                                   "(15 deg, sec. 2.4.3)")
    initial_density: float | None = key(optional=True, lo=0.0, unit="kg/m3",
                                        doc="bulk density of the rain-fall fill")
    initial_void_ratio: float | None = key(optional=True, lo=0.0, unit="-",
                                           doc="void ratio of the fill")
    initial_packing: float | None = key(optional=True, lo=0.0, hi=1.5, lo_open=False,
                                        unit="-", doc="relative packing of the fill; default "
                                        "0.5")
    cell_size: float = key(0.005, lo=0.0, hi=0.1, unit="m", doc="element size h")
    edge_refinement: float = key(0.5, lo=0.0, hi=1.0, hi_open=False, unit="-",
                                 doc="element size at the intruder and ring edges as a "
                                 "fraction of cell_size")
    preload_time: float = key(0.3, lo=0.0, hi=100.0, unit="s", doc="time over which the "
                              "preload is ramped on (then held until at rest)")


@dataclasses.dataclass(frozen=True, kw_only=True)
class RunTable:
    """``[run]``: stages, stop rules, cadences and numerics."""

    settle_time: float = key(2.0, lo=0.0, hi=100.0, unit="s", doc="longest settling under "
                             "gravity (ends when the kinetic energy has decayed)")
    settle_speed: float = key(3e-3, lo=0.0, hi=1.0, unit="m/s", doc="settled when the "
                              "root-mean-square speed of the material is below this")
    settle_damping: float = key(0.7, lo=0.0, hi=1.0, lo_open=False, unit="-",
                                doc="local damping while settling")
    settle_start: str = key("geostatic", kind=str, choices=("geostatic", "unstressed"),
                            doc="settle from a geostatic stress (K0 = 1 - sin phi) or from "
                            "zero stress with gravity ramped on")
    discharge_time: float = key(10.0, lo=0.0, hi=1000.0, unit="s", doc="longest discharge "
                                "after the outlet opens")
    stop_on_arching: bool = key(True, kind=bool, doc="stop when the outlet has arched: over "
                                "arching_window the rate fell below a tenth of Eq. 4.5 with "
                                "material still over the outlet")
    arching_window: float = key(1.0, lo=0.0, hi=100.0, unit="s", doc="window of the "
                                "arching and stopped-flow checks")
    stop_when_decided: bool = key(False, kind=bool, doc="stop as soon as the arching "
                                  "verdict is clear either way (the critical-width search)")
    decide_after: float = key(4.0, lo=0.0, hi=1000.0, unit="s", doc="with stop_when_decided: "
                              "a hopper still flowing this long after opening counts as "
                              "flowing (it may flow for a while and then arch)")
    stop_when_empty: float = key(0.01, lo=0.0, hi=1.0, lo_open=False, unit="-",
                                 doc="stop when less than this fraction of the charge is left "
                                 "(0: never)")
    stop_when_stopped: bool = key(True, kind=bool, doc="stop when the flow has stopped with "
                                  "the outlet clear (a silo's residual heap)")
    time_step_safety: float = key(0.7, lo=0.0, hi=1.0, hi_open=False, unit="-",
                                  doc="fraction of the stable time step")
    max_recoveries: int = key(3, kind=int, lo=0, hi=100, lo_open=False, unit="",
                              doc="after a numerical failure (an inverted cell, a diverged "
                              "update) go back to the last good state (after a failure met "
                              "again within 10 ms of the one before: to an older one, some "
                              "hundreds of steps earlier), remesh and halve the step safety, "
                              "at most this many times (0: stop at the first; summary.json "
                              "lists every recovery)")
    remesh_min_angle_deg: float = key(15.0, lo=0.0, hi=40.0, unit="deg", doc="remesh when a "
                                      "cell angle falls below this")
    step_distortion: float = key(0.2, lo=0.0, hi=1.0, hi_open=False, unit="-",
                                 doc="limit the step so that no cell is sheared by more than "
                                 "this fraction of its smallest altitude per step")
    remesh_check_every: int = key(1, kind=int, lo=0, hi=10000, unit="steps",
                                  doc="check the cell shapes every this many steps")
    record_every: float = key(0.01, lo=0.0, hi=10.0, unit="s", doc="sample the discharge "
                              "(mass, outlet profiles, MFI) every this much simulated time")
    fields_every: float = key(0.5, lo=0.0, hi=1000.0, lo_open=False, unit="s",
                              doc="write XDMF fields every this much simulated time (0: none)")
    checkpoint_every: float = key(1.0, lo=0.0, hi=1000.0, lo_open=False, unit="s",
                                  doc="write a checkpoint every this much simulated time "
                                  "(0: none)")
    progress: bool = key(True, kind=bool, doc="print a progress bar")


@dataclasses.dataclass(frozen=True)
class OutputTable:
    """``[output]``: pictures."""

    plots: bool = key(True, kind=bool, doc="matplotlib plots (m_t(t), profiles, MFI map)")
    render: bool = key(True, kind=bool, doc="pyvista pictures of the velocity and density "
                       "fields")
    render_times: tuple = key((), kind=list, lo=0.0, lo_open=False, unit="s",
                              doc="times after opening to picture (default: a few evenly "
                              "spaced)")
    animation: bool = key(True, kind=bool, doc="an animation of the discharge")


#: geometry tables: name -> dataclass (the kind of the scenario)
GEOMETRIES: dict[str, type] = {"hopper": HopperTable, "ramp": RampTable,
                                "intruder": IntruderTable}
TABLES: dict[str, type] = {"material": MaterialTable, **GEOMETRIES, "run": RunTable,
                           "output": OutputTable}


@dataclasses.dataclass(frozen=True, kw_only=True)
class Scenario:
    """A validated scenario: its kind (the geometry table present), the tables, where it came
    from (for relative paths and messages) and the name (the file's stem)."""

    kind: str
    material: MaterialTable
    geometry: Any
    run: RunTable
    output: OutputTable
    source: str = ""
    name: str = ""

    @property
    def folder(self) -> Path:
        return Path(self.source).parent if self.source else Path.cwd()

    def table(self, name: str):
        if name in GEOMETRIES:
            if name != self.kind:
                raise KeyError(name)
            return self.geometry
        return getattr(self, name)

    def get(self, dotted: str) -> Any:
        """The value of ``table.key`` (material overrides included)."""
        table, _, k = dotted.partition(".")
        if table == "material" and k not in {f.name for f in dataclasses.fields(MaterialTable)}:
            return dict(self.material.overrides).get(k)
        return getattr(self.table(table), k)

    def to_dict(self) -> dict:
        """Every key, defaults included (None values left out), as nested plain dicts."""
        out: dict[str, dict] = {}
        for name in ("material", self.kind, "run", "output"):
            tab = self.table(name)
            d = {}
            for f in dataclasses.fields(tab):
                if f.metadata.get("internal"):
                    continue
                v = getattr(tab, f.name)
                if v is not None:
                    d[f.name] = list(v) if isinstance(v, tuple) else v
            if name == "material":
                d.update(dict(self.material.overrides))
            out[name] = d
        return out


def _table_from(cls: type, name: str, raw: Mapping, source: str | None) -> Any:
    if not isinstance(raw, Mapping):
        raise ScenarioError(name, raw, "a table [" + name + "]", source)
    fields = {f.name: f for f in dataclasses.fields(cls) if not f.metadata.get("internal")}
    values, extra = {}, {}
    for k, v in raw.items():
        if k in fields:
            values[k] = _coerce(f"{name}.{k}", v, fields[k].metadata, source)
        elif cls is MaterialTable:
            extra[k] = v
        else:
            raise ScenarioError(f"{name}.{k}", v, "the keys of [" + name + "]: "
                                + ", ".join(fields), source)
    if extra:
        values["overrides"] = tuple(sorted(extra.items()))
    return cls(**values)


def parse_value(text: str) -> Any:
    """A ``--set`` value as TOML (``0.04``, ``true``, ``"euler"``, ``[1, 2]``); a bare word that
    is not TOML is taken as a string (``--set material.integrator=euler``)."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text.strip()


def parse_override(text: str, source: str = "--set") -> tuple[str, str, Any]:
    """``"hopper.outlet_width=0.04"`` -> ``("hopper", "outlet_width", 0.04)``."""
    if "=" not in text:
        raise ScenarioError(text, _MISSING, "TABLE.KEY=VALUE, e.g. hopper.outlet_width=0.04",
                            source)
    dotted, value = (s.strip() for s in text.split("=", 1))
    table, dot, k = dotted.partition(".")
    if not dot or not k or table not in TABLES:
        raise ScenarioError(dotted, value, "TABLE.KEY with TABLE one of "
                            + ", ".join(TABLES), source)
    return table, k, parse_value(value)


def read_toml(path: str | Path) -> dict:
    """A TOML file as a dict; errors name the file (and the line for a syntax error)."""
    path = Path(path)
    where = str(path)
    if not path.exists():
        raise ScenarioError("file", where, "an existing scenario file")
    if path.is_dir():
        raise ScenarioError("file", where, "a TOML file, not a folder")
    size = path.stat().st_size
    if size > MAX_FILE_BYTES:
        raise ScenarioError("file", f"{size} bytes", f"a TOML file of at most {MAX_FILE_BYTES} "
                            "bytes", where)
    data = path.read_bytes()
    if data.startswith(b"\xef\xbb\xbf"):
        data = data[3:]  # a UTF-8 byte-order mark is not an error
    try:
        return tomllib.loads(data.decode("utf-8"))
    except UnicodeDecodeError as exc:
        raise ScenarioError("file", where, f"UTF-8 text ({exc.reason} at byte {exc.start})",
                            where) from None
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError("file", where, f"valid TOML ({exc})", where) from None


def from_dict(data: Mapping, *, source: str = "", overrides: Iterable[str] = (),
              name: str = "") -> Scenario:
    """Validate a scenario given as nested dicts (a parsed TOML file) plus ``--set``
    overrides."""
    data = {k: dict(v) if isinstance(v, Mapping) else v for k, v in data.items()}
    src = source or None
    for item in overrides:
        table, k, v = parse_override(item)
        if not isinstance(data.get(table, {}), dict):
            raise ScenarioError(table, data[table], "a table", src)
        data.setdefault(table, {})[k] = v
    unknown = [k for k in data if k not in TABLES]
    if unknown:
        raise ScenarioError(unknown[0], data[unknown[0]], "the tables " + ", ".join(
            f"[{t}]" for t in TABLES), src)
    kinds = [k for k in GEOMETRIES if k in data]
    if len(kinds) != 1:
        raise ScenarioError("geometry", kinds or _MISSING, "exactly one of the tables "
                            + ", ".join(f"[{g}]" for g in GEOMETRIES), src)
    kind = kinds[0]
    tables = {t: _table_from(TABLES[t], t, data.get(t, {}), src)
              for t in ("material", kind, "run", "output")}
    sc = Scenario(kind=kind, material=tables["material"], geometry=tables[kind],
                  run=tables["run"], output=tables["output"], source=source, name=name)
    _cross_check(sc, src)
    return sc


def load(path: str | Path, overrides: Iterable[str] = ()) -> Scenario:
    """Read and validate a scenario file (and ``--set`` overrides)."""
    path = Path(path)
    return from_dict(read_toml(path), source=str(path), overrides=overrides, name=path.stem)


def _one_density(g, table: str, src: str | None) -> None:
    given = [k for k in ("initial_density", "initial_void_ratio", "initial_packing")
             if getattr(g, k) is not None]
    if len(given) > 1:
        raise ScenarioError(f"{table}.{given[1]}", getattr(g, given[1]),
                            f"absent when {table}.{given[0]} is given (one of "
                            "initial_density, initial_void_ratio, initial_packing)", src)


def _cross_check(sc: Scenario, src: str | None) -> None:
    """Checks between keys (each key alone was checked already)."""
    g = sc.geometry
    if sc.kind == "ramp":
        if g.gate_opening_m > g.box_height:
            raise ScenarioError("ramp.gate_opening_m", g.gate_opening_m,
                                f"(0, {g.box_height:g}] m (at most ramp.box_height)", src)
        _one_density(g, "ramp", src)
    if sc.kind == "intruder":
        if not g.intruder_radius < g.container_radius:
            raise ScenarioError("intruder.intruder_radius", g.intruder_radius,
                                f"(0, {g.container_radius:g}) m (less than "
                                "intruder.container_radius)", src)
        if not g.lid_inner_radius < g.container_radius:
            raise ScenarioError("intruder.lid_inner_radius", g.lid_inner_radius,
                                f"(0, {g.container_radius:g}) m (less than "
                                "intruder.container_radius)", src)
        if g.intrusion_m >= g.fill_height_m:
            raise ScenarioError("intruder.intrusion_m", g.intrusion_m,
                                f"(0, {g.fill_height_m:g}) m (less than "
                                "intruder.fill_height_m)", src)
        _one_density(g, "intruder", src)
    if sc.kind == "hopper":
        if g.outlet_width >= g.bin_width:
            raise ScenarioError("hopper.outlet_width", g.outlet_width,
                                f"(0, {g.bin_width:g}) m (less than hopper.bin_width)", src)
        if g.fill_height is not None and g.fill_mass is not None:
            raise ScenarioError("hopper.fill_mass", g.fill_mass, "absent when "
                                "hopper.fill_height is given (one of the two)", src)
        _one_density(g, "hopper", src)


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return repr(v) if math.isfinite(v) else ("inf" if v > 0 else "-inf")
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    s = str(v).replace("\\", "\\\\").replace('"', '\\"')
    return f'"{s}"'


def dump(sc: Scenario, header: str = "") -> str:
    """The resolved scenario as TOML text (every key; loads back to the same scenario)."""
    lines = [f"# {line}".rstrip() for line in header.splitlines()]
    for name, table in sc.to_dict().items():
        lines.append(f"[{name}]")
        for k, v in table.items():
            lines.append(f"{k} = {_toml_value(v)}")
        lines.append("")
    return "\n".join(lines)


def reference(kind: str | None = None) -> str:
    """Markdown tables of every key (name, default, allowed, doc), for ``docs/scenarios.md``
    and ``biomassfe run --keys``."""
    out = []
    for name, cls in TABLES.items():
        if kind is not None and name in GEOMETRIES and name != kind:
            continue
        out += [f"### [{name}]", "", "| key | default | allowed | meaning |", "|---|---|---|---|"]
        for f in dataclasses.fields(cls):
            if f.metadata.get("internal"):
                continue
            d = f.default
            shown = "—" if d is None else (_toml_value(list(d)) if isinstance(d, tuple)
                                           else _toml_value(d))
            out.append(f"| `{f.name}` | {shown} | {describe(f.metadata)} | "
                       f"{f.metadata.get('doc', '')} |")
        if cls is MaterialTable:
            out.append("| *any other key* | — | a parameter of the model | overrides that "
                       "parameter of the set |")
        out.append("")
    return "\n".join(out)
