"""Sweeps: ``biomassfe sweep SWEEP.toml --out DIR`` runs a grid of scenario variants.

A sweep file names a scenario and what to vary::

    [sweep]
    scenario = "pilot_hopper.toml"        # relative to the sweep file
    parallel = "cases"                    # under mpirun: "cases" spread over the ranks, or
                                          # "each": every case on all ranks together
    [sweep.set]                           # overrides for every case (optional)
    "run.discharge_time" = 4.0
    [sweep.grid]                          # every combination of these
    "hopper.outlet_width" = [0.04, 0.06, 0.08, 0.10]
    [[sweep.case]]                        # and/or explicit cases (tables of overrides)
    "material.params" = "pine-mc30"
    [[sweep.chart]]                       # charts drawn at the end (optional)
    type = "series"                       # series | rate_vs_width | contour
    x = "hopper.outlet_width"
    y = "q_m_kg_s"

Each case runs into ``DIR/cases/NNN_key-value_.../`` (a normal run folder); ``DIR/table.csv``
has one row per case: its varied keys, status and the summary's numbers. A case whose folder
already holds a finished ``summary.json`` is skipped, so an interrupted sweep restarts where it
stopped (a case that was cut off resumes from its checkpoint; one that failed runs again).
Every case is validated before the first one runs.
"""

from __future__ import annotations

import csv
import itertools
import re
import sys
from dataclasses import dataclass
from pathlib import Path

from . import config
from .config import ScenarioError

#: summary numbers put in table.csv (those a case has)
TABLE_FIELDS = ("q_m_kg_s", "q_m_std_kg_s", "q_m_window_s", "eq_4_5_kg_s", "q_m_over_eq_4_5",
                "arching", "mfi", "flow_pattern", "q_m_stages_kg_s", "heap_angle_deg",
                "effective_solid_q_m_kg_s", "moisture_content", "q_V_m3_s",
                "effective_solid_q_V_m3_s", "outlet_density_kg_m3", "discharged_kg",
                "mass_balance_error", "stop_reason", "initial_density_kg_m3", "charge_kg",
                # the inclined plane
                "h_stop_m", "h_std_m", "v_top_m_s", "v_runout_m_s", "omega_deg",
                "omega_downhill_half_deg", "froude",
                "h_std_over_h_stop", "flow_kind", "flow_time_s", "charge_kg_per_m",
                "left_ramp_kg_per_m",
                # the intruder shear test
                "peak_force_N", "peak_at_m", "residual_force_N", "weight_above_intruder_N",
                "residual_over_weight", "preload_Pa",
                "cells", "steps", "wall_s")
_SWEEP_KEYS = {"scenario", "parallel", "set", "grid", "case", "chart", "name"}
_CHART_KEYS = {"type", "x", "y", "group", "value", "level", "title", "reference", "name"}


@dataclass(frozen=True)
class Case:
    index: int
    overrides: tuple[tuple[str, object], ...]  # (dotted key, value) varied in this case
    folder: str

    def set_args(self, common: dict) -> list[str]:
        items = dict(common)
        items.update(dict(self.overrides))
        return [f"{k}={config._toml_value(v)}" for k, v in items.items()]


@dataclass(frozen=True, kw_only=True)
class Sweep:
    source: str
    scenario: Path
    parallel: str
    common: dict
    cases: tuple[Case, ...]
    charts: tuple[dict, ...]
    name: str


def _slug(overrides) -> str:
    parts = []
    for k, v in overrides:
        short = k.split(".", 1)[1]
        val = f"{v:g}" if isinstance(v, float) else str(v)
        parts.append(f"{short}-{val}")
    text = "_".join(parts) or "base"
    return re.sub(r"[^A-Za-z0-9._-]+", "-", text)[:80]


def load(path: str | Path) -> Sweep:
    """Read and check a sweep file; every case's scenario is validated here."""
    path = Path(path)
    data = config.read_toml(path)
    src = str(path)
    sw = data.get("sweep")
    if not isinstance(sw, dict):
        raise ScenarioError("sweep", sw, "a [sweep] table", src)
    unknown = set(data) - {"sweep"}
    if unknown:
        raise ScenarioError(sorted(unknown)[0], None, "only the [sweep] table", src)
    bad = set(sw) - _SWEEP_KEYS
    if bad:
        raise ScenarioError(f"sweep.{sorted(bad)[0]}", sw[sorted(bad)[0]],
                            "the keys " + ", ".join(sorted(_SWEEP_KEYS)), src)
    if "scenario" not in sw or not isinstance(sw["scenario"], str):
        raise ScenarioError("sweep.scenario", sw.get("scenario"), "the path of a scenario "
                            "file", src)
    scen = Path(sw["scenario"])
    if not scen.is_absolute():
        scen = path.parent / scen
    parallel = sw.get("parallel", "cases")
    if parallel not in ("cases", "each"):
        raise ScenarioError("sweep.parallel", parallel, "'cases' or 'each'", src)
    common = sw.get("set", {})
    grid = sw.get("grid", {})
    explicit = sw.get("case", [])
    for name, table in (("sweep.set", common), ("sweep.grid", grid)):
        if not isinstance(table, dict):
            raise ScenarioError(name, table, "a table of TABLE.KEY = value", src)
    if not isinstance(explicit, list) or not all(isinstance(c, dict) for c in explicit):
        raise ScenarioError("sweep.case", explicit, "[[sweep.case]] tables", src)
    for k, v in grid.items():
        if not isinstance(v, list) or not v:
            raise ScenarioError(f"sweep.grid.{k}", v, "a non-empty list of values", src)
    combos = []
    keys = list(grid)
    for values in itertools.product(*(grid[k] for k in keys)) if keys else [()]:
        base = tuple(zip(keys, values, strict=True))
        if explicit:
            combos += [base + tuple(c.items()) for c in explicit]
        else:
            combos.append(base)
    if not keys and not explicit:
        raise ScenarioError("sweep.grid", None, "a [sweep.grid] or [[sweep.case]] to vary",
                            src)
    base_data = config.read_toml(scen)
    cases = []
    for i, ov in enumerate(combos):
        args = [f"{k}={config._toml_value(v)}" for k, v in {**common, **dict(ov)}.items()]
        try:
            config.from_dict(base_data, source=str(scen), overrides=args, name=scen.stem)
        except ScenarioError as exc:
            raise ScenarioError(exc.key, exc.value, f"{exc.allowed} (case {i} of {src})",
                                exc.source) from None
        cases.append(Case(i, ov, f"{i:03d}_{_slug(ov)}"))
    charts = sw.get("chart", [])
    if not isinstance(charts, list):
        raise ScenarioError("sweep.chart", charts, "[[sweep.chart]] tables", src)
    for c in charts:
        bad = set(c) - _CHART_KEYS
        if bad or c.get("type") not in ("series", "rate_vs_width", "contour"):
            raise ScenarioError("sweep.chart", c, "tables with type = series | rate_vs_width "
                                "| contour and keys " + ", ".join(sorted(_CHART_KEYS)), src)
    return Sweep(source=src, scenario=scen, parallel=parallel, common=dict(common),
                 cases=tuple(cases), charts=tuple(charts), name=sw.get("name", path.stem))


def _done(folder: Path) -> dict | None:
    import json

    f = folder / "summary.json"
    if not f.is_file():
        return None
    try:
        data = json.loads(f.read_text())
    except (OSError, ValueError):
        return None
    return data if data.get("status") == "ok" else None


def _status(folder: Path) -> str | None:
    """The status in a case folder's summary.json (None: no summary: the run was cut off)."""
    import json

    try:
        return json.loads((folder / "summary.json").read_text()).get("status")
    except (OSError, ValueError):
        return None


def run_sweep(path: str | Path, out: str | Path, *, comm=None, progress: bool = True,
              overwrite: bool = False) -> list[dict]:
    """Run every case not yet finished; return one row per case (rank 0; [] elsewhere)."""
    from mpi4py import MPI

    from .runner import RunFailed, run

    comm = comm or MPI.COMM_WORLD
    # DOLFINx's PETSc initialises collectively over all ranks: import it on every rank now,
    # before the ranks go their own ways (a rank whose cases are all done would otherwise sit
    # in a barrier while another initialises PETSc, and both would wait for ever)
    import biomassfe.fem.compat  # noqa: F401
    sw = load(path)
    out = Path(out)
    if comm.rank == 0:
        out.mkdir(parents=True, exist_ok=True)
        (out / "sweep.toml").write_text(Path(path).read_text())
    comm.barrier()
    if sw.parallel == "cases" and comm.size > 1:
        mine = [c for c in sw.cases if c.index % comm.size == comm.rank]
        case_comm = MPI.COMM_SELF
    else:
        mine, case_comm = list(sw.cases), comm
    base = config.read_toml(sw.scenario)
    for c in mine:
        folder = out / "cases" / c.folder
        if _done(folder) is not None and not overwrite:
            continue
        sc = config.from_dict(base, source=str(sw.scenario), overrides=c.set_args(sw.common),
                              name=f"{sw.name}/{c.folder}")
        if case_comm.rank == 0:
            print(f"[sweep] case {c.index + 1}/{len(sw.cases)}: {c.folder}", file=sys.stderr,
                  flush=True)
        resume = (folder / "checkpoint.npz").is_file() and (folder / "state.json").is_file() \
            and not overwrite and _status(folder) in (None, "interrupted")
        try:
            run(sc, folder, resume=resume, overwrite=True, progress=progress, comm=case_comm,
                quiet=True)
        except RunFailed as exc:
            if case_comm.rank == 0:
                print(f"[sweep] case {c.folder} failed: {exc}", file=sys.stderr, flush=True)
    comm.barrier()
    rows = []
    if comm.rank == 0:
        rows = table(sw, out)
        charts(sw, out, rows)
    return rows


def table(sw: Sweep, out: Path) -> list[dict]:
    """``DIR/table.csv`` from the case folders."""
    import json

    rows = []
    for c in sw.cases:
        f = out / "cases" / c.folder / "summary.json"
        row = {"case": c.folder}
        row.update({k: v for k, v in c.overrides})
        if f.is_file():
            data = json.loads(f.read_text())
            row["status"] = data.get("status", "?")
            if data.get("status") == "ok":
                for k in TABLE_FIELDS:
                    if k in data:
                        row[k] = data[k]
            else:
                row["error"] = data.get("error", "")
        else:
            row["status"] = "not run"
        rows.append(row)
    keys: list[str] = []
    for r in rows:
        keys += [k for k in r if k not in keys]
    with (out / "table.csv").open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=keys)
        w.writeheader()
        for r in rows:
            w.writerow({k: _cell(r.get(k)) for k in keys})
    return rows


def _cell(v):
    if isinstance(v, float):
        return f"{v:.6g}"
    if isinstance(v, (list, tuple)):
        return " ".join(_cell(x) for x in v)
    return "" if v is None else v


def charts(sw: Sweep, out: Path, rows: list[dict]) -> list[Path]:
    """The charts the sweep file asks for, from the finished cases."""
    import numpy as np

    from . import plots
    from .design import throughput

    ok = [r for r in rows if r.get("status") == "ok"]
    made = []
    folder = out / "charts"
    folder.mkdir(parents=True, exist_ok=True)
    for i, ch in enumerate(sw.charts):
        name = ch.get("name", f"chart_{i}")
        kind = ch["type"]
        x, y = ch.get("x"), ch.get("y", "q_m_kg_s")
        pts = [r for r in ok if r.get(x) is not None and r.get(y) is not None] \
            if kind != "contour" else ok
        if kind == "series":
            group = ch.get("group")
            ys = {}
            for r in pts:
                label = f"{group.split('.')[-1]} = {r[group]}" if group else y
                ys.setdefault(label, []).append((r[x], r[y]))
            series = {k: np.array(sorted(v)) for k, v in ys.items()}
            xs = sorted({p[0] for v in series.values() for p in v})
            made.append(plots.plot_series(
                np.array(xs), {k: np.interp(xs, v[:, 0], v[:, 1], left=np.nan, right=np.nan)
                               for k, v in series.items()},
                folder / f"{name}.png", xlabel=x, ylabel=y, title=ch.get("title", name)))
        elif kind == "rate_vs_width":
            base = config.load(sw.scenario)
            from .material import resolve_material

            mat = resolve_material(base)
            g = base.geometry

            def ref(w, g=g, mat=mat):
                return throughput(w, L=g.axial_length, mu_deg=g.half_angle_deg,
                                  phi_c_deg=mat.friction_deg, rho_p=mat.particle_density,
                                  d50=mat.d50)

            data = [{"W": r[x], "q": r[y]} for r in pts]
            made.append(plots.plot_rate_vs_width(data, folder / f"{name}.png", reference=ref,
                                                 title=ch.get("title", name)))
        else:
            v = ch.get("value", "mfi")
            pts = [r for r in ok if r.get(v) is not None and r.get(x) is not None
                   and r.get(y) is not None]
            if len(pts) < 3:
                continue
            made.append(plots.plot_chart(
                np.array([r[x] for r in pts], float), np.array([r[y] for r in pts], float),
                np.array([r[v] for r in pts], float), folder / f"{name}.png", xlabel=x,
                ylabel=y, level=ch.get("level"), cbar_label=v, title=ch.get("title", name)))
    return made
