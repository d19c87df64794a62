"""Pictures of a run for hopper designers: off-screen pyvista renders of FieldWriter output.

:class:`biomassfe.solver.output.FieldWriter` leaves a folder of ``fields_NNNNN.xdmf`` files
(each with its ``.h5``), one per output time on that time's (moved or remeshed) mesh, and an
``index.json`` of ``{"file", "time_s"}``. This module turns such a folder into PNG pictures
(:func:`render_fields`) and a GIF animation (:func:`render_animation`):

* the view is 2-D, looking along -z with y up, in parallel projection; the frame is the same
  for every time of a run (the box around all material ever written, so frames compare) and
  the material fills it; a scalar bar with units sits at the right, the time in the top
  right corner, an optional title in the top left;
* cells with ``active == 0`` (removed by an outlet) are not drawn; the material's outline is;
* ``velocity`` is shown as the speed ``|v|`` (m/s, interpolated between nodes) with a few
  arrows of the velocity where it exceeds 10 % of the run's top speed; the cell fields are
  shown flat per cell; every colour range is fixed over all written times of the run;
* ``mirror_x=True`` reflects a half model about its symmetry line x = 0; ``walls`` are drawn
  as thick dark lines (mirrored too).

Reading: the XDMF files are parsed here (ElementTree) and their HDF5 data items read with
h5py (Debian's). DOLFINx writes one uniform grid with the topology and geometry and one
temporal collection per function whose grids refer to it through XInclude: meshio's
``read`` refuses such a file ("only supports one grid") and its ``TimeSeriesReader`` returns
one function of the seven; pyvista's ``XdmfReader`` returns a block per function, to be
stitched together again. The layout read is the one of ``dolfinx/io/xdmf_function.cpp``:
``Attribute`` nodes with ``Name``, ``Center`` (``Node`` or ``Cell``) and a ``DataItem`` in
``Format="HDF"`` (``file.h5:/Function/name/time``) or ``"XML"``; vectors padded to three
components; geometry ``XY`` or ``XYZ``. Checked on the files of DOLFINx 0.5.2 (Debian 12) and
0.9.0 (Debian 13).

Rendering needs pyvista and vtk (pinned wheels installed by ``scripts/setup.sh``, not project
dependencies). Without a display, VTK is told to use its EGL window, which Mesa serves with
llvmpipe on the CPU (no X server, no GPU); :func:`available` says whether that works here.
"""

from __future__ import annotations

import functools
import json
import math
import os
import re
import subprocess
import sys
import xml.etree.ElementTree as ET
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

Segment = tuple[tuple[float, float], tuple[float, float]]

_BACKGROUND = (255, 255, 255)
_INK = "#202020"
_WALL = "#303030"


@dataclass(frozen=True, kw_only=True)
class FieldStyle:
    """How one written field is shown.

    Attributes:
        label: the scalar bar's title, its unit on a second line.
        scale: factor from the written SI value to the shown one (Pa to kPa: 1e-3).
        cmap: a matplotlib colour map name.
        center: ``"point"`` (nodal, interpolated) or ``"cell"`` (DG0, flat per cell).
        floor: lower end of the colour range when fixed (0 for a speed), else None.
        min_top: the colour range reaches at least this shown value (M/M_c: 1.25, so that the
            critical state 1 is always inside the bar).
        min_span: the colour range spans at least this fraction of its mid value (density:
            2 %, so that a settled fill of 0.1 % scatter looks uniform, not striped).
    """

    label: str
    scale: float
    cmap: str
    center: str
    floor: float | None = None
    min_top: float | None = None
    min_span: float = 0.0


FIELDS: dict[str, FieldStyle] = {
    "velocity": FieldStyle(label="speed\n(m/s)", scale=1.0, cmap="viridis", center="point",
                           floor=0.0),
    "density": FieldStyle(label="bulk density\n(kg/m³)", scale=1.0, cmap="plasma",
                          center="cell", min_span=0.02),
    "void_ratio": FieldStyle(label="void ratio\n(-)", scale=1.0, cmap="plasma_r", center="cell",
                             min_span=0.02),
    "pressure": FieldStyle(label="pressure p\n(kPa)", scale=1e-3, cmap="cividis",
                           center="cell"),
    "deviatoric_stress": FieldStyle(label="deviatoric\nstress q (kPa)", scale=1e-3,
                                    cmap="magma", center="cell"),
    "stress_ratio": FieldStyle(label="M / M_c\n(-)", scale=1.0, cmap="coolwarm", center="cell",
                               floor=0.0, min_top=1.25),
    "air_pressure": FieldStyle(label="pore air, gauge\n(Pa)", scale=1.0, cmap="RdBu_r",
                               center="cell"),
}
"""The fields :func:`render_fields` knows, by the names FieldWriter writes."""


# --------------------------------------------------------------------------- reading


@dataclass(frozen=True)
class OutputTime:
    """One entry of a FieldWriter folder's ``index.json``.

    Attributes:
        index: position in the index (0 for the first write).
        time: simulated time, s.
        path: the XDMF file.
    """

    index: int
    time: float
    path: Path


@dataclass(kw_only=True)
class Snapshot:
    """The contents of one written XDMF file.

    Attributes:
        time: s (from the file; ``nan`` if it has none).
        points: ``(nodes, 2)`` coordinates, m.
        cells: ``(cells, 3)`` node indices of the triangles.
        point_data: nodal arrays by name, ``(nodes,)`` or ``(nodes, components)``.
        cell_data: cell arrays by name, ``(cells,)`` or ``(cells, components)``.
        source: the file read, for messages.
    """

    time: float
    points: np.ndarray
    cells: np.ndarray
    point_data: dict[str, np.ndarray] = field(default_factory=dict)
    cell_data: dict[str, np.ndarray] = field(default_factory=dict)
    source: str = ""

    def active_cells(self) -> np.ndarray:
        """``(cells,)`` bool: the material still in the computation (all if no ``active``)."""
        act = self.cell_data.get("active")
        if act is None:
            return np.ones(len(self.cells), dtype=bool)
        return np.asarray(act).reshape(len(self.cells), -1)[:, 0] > 0.5

    def values(self, name: str) -> np.ndarray:
        """The shown scalar of field ``name`` in SI units: the speed ``|v|`` for a vector,
        per node for nodal fields and per cell for cell fields."""
        data = self.point_data.get(name)
        if data is None:
            data = self.cell_data.get(name)
        if data is None:
            present = sorted({*self.point_data, *self.cell_data})
            raise ValueError(f"field {name!r} is not in {self.source or 'this output'} "
                             f"(it has {present})")
        data = np.asarray(data, dtype=float)
        if data.ndim == 2 and data.shape[1] > 1:
            return np.linalg.norm(data[:, :2], axis=1)
        return data.reshape(len(data))


def read_index(folder: str | Path) -> list[OutputTime]:
    """The output times of a FieldWriter folder, in the order written.

    Raises:
        ValueError: the folder or its ``index.json`` is missing or not a FieldWriter index.
    """
    folder = Path(folder)
    index = folder / "index.json"
    if not folder.is_dir():
        raise ValueError(f"{folder} is not a folder; expected a FieldWriter output folder "
                         "with index.json and fields_NNNNN.xdmf files")
    if not index.is_file():
        raise ValueError(f"{folder} has no index.json; expected a FieldWriter output folder "
                         "(index.json listing {\"file\", \"time_s\"} and fields_NNNNN.xdmf)")
    try:
        entries = json.loads(index.read_text())
        out = [OutputTime(i, float(e["time_s"]), folder / str(e["file"]))
               for i, e in enumerate(entries)]
    except (ValueError, TypeError, KeyError) as error:
        raise ValueError(f"{index} is not a FieldWriter index (a JSON list of "
                         f"{{\"file\", \"time_s\"}}): {error}") from None
    if not out:
        raise ValueError(f"{index} lists no output time")
    return out


def read_snapshot(path: str | Path) -> Snapshot:
    """Read one XDMF file written by DOLFINx (mesh, nodal and cell fields).

    Raises:
        ValueError: the file is missing or not a triangle mesh in the layout DOLFINx writes.
    """
    import h5py  # Debian's; imported here so that this module imports without it

    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path} does not exist (listed in {path.parent / 'index.json'})")
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as error:
        raise ValueError(f"{path} is not an XDMF (XML) file: {error}") from None
    grid = next((g for g in root.iter("Grid") if g.find("Topology") is not None), None)
    if grid is None:
        raise ValueError(f"{path} has no grid with a Topology")
    topo, geom = grid.find("Topology"), grid.find("Geometry")
    kind = topo.get("TopologyType", "")
    if kind.lower() != "triangle":
        raise ValueError(f"{path}: topology {kind!r}; only linear triangles are drawn")
    if geom is None or geom.get("GeometryType", "XY") not in ("XY", "XYZ"):
        raise ValueError(f"{path}: geometry must be XY or XYZ")
    with _HDF(path.parent, h5py) as hdf:
        cells = hdf.read(topo.find("DataItem"), path).astype(np.int64).reshape(-1, 3)
        points = hdf.read(geom.find("DataItem"), path).astype(float)
        points = points.reshape(len(points), -1)[:, :2]
        snap = Snapshot(time=math.nan, points=points, cells=cells, source=str(path))
        for parent in root.iter("Grid"):
            t = parent.find("Time")
            for attr in parent.findall("Attribute"):
                # A complex build writes real_NAME and imag_NAME; the real part is shown.
                name = attr.get("Name", "").removeprefix("real_")
                center = attr.get("Center", "Node")
                target = snap.point_data if center == "Node" else snap.cell_data
                target[name] = hdf.read(attr.find("DataItem"), path)
                if t is not None:
                    snap.time = float(t.get("Value", "nan"))
    if len(cells) and (cells.min() < 0 or cells.max() >= len(points)):
        raise ValueError(f"{path}: the topology refers to nodes that the geometry lacks")
    return snap


class _HDF:
    """Open HDF5 files of one XDMF file once each, and read its DataItems."""

    def __init__(self, folder: Path, h5py) -> None:
        self.folder, self.h5py, self.open = folder, h5py, {}

    def __enter__(self) -> _HDF:
        return self

    def __exit__(self, *exc) -> None:
        for f in self.open.values():
            f.close()

    def read(self, item: ET.Element | None, where: Path) -> np.ndarray:
        if item is None:
            raise ValueError(f"{where}: a Topology, Geometry or Attribute without a DataItem")
        dims = [int(d) for d in item.get("Dimensions", "").split()]
        text = (item.text or "").strip()
        fmt = item.get("Format", "XML")
        if fmt == "XML":
            data = np.array(text.split(), dtype=float)
        elif fmt == "HDF":
            file, sep, dataset = text.rpartition(":/")
            if not sep:
                raise ValueError(f"{where}: HDF DataItem {text!r} is not FILE.h5:/path")
            h5 = self.folder / file
            if h5 not in self.open:
                if not h5.is_file():
                    raise ValueError(f"{where} refers to {h5}, which does not exist")
                self.open[h5] = self.h5py.File(h5, "r")
            data = np.asarray(self.open[h5]["/" + dataset])
        else:
            raise ValueError(f"{where}: DataItem Format {fmt!r}; only HDF and XML are read")
        return data.reshape(dims) if dims and np.prod(dims) == data.size else data


# --------------------------------------------------------------------------- pyvista


def _prepare_headless() -> None:
    """Choose VTK's EGL window when there is no display (before vtk is imported): VTK's wheel
    would try X first, warn "bad X server connection" and fall back to EGL anyway. A choice
    made by the user in VTK_DEFAULT_OPENGL_WINDOW is kept."""
    if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")
    os.environ.setdefault("PYVISTA_OFF_SCREEN", "true")


def _pyvista():
    _prepare_headless()
    import pyvista

    pyvista.OFF_SCREEN = True
    return pyvista


_PROBE = """
from biomassfe.scenarios import render
pv = render._pyvista()
p = pv.Plotter(off_screen=True, window_size=(64, 48))
p.set_background("white")
p.add_mesh(pv.Plane(i_resolution=1, j_resolution=1), color="red", lighting=False)
p.view_xy()
img = p.screenshot(return_img=True)
window = type(p.render_window).__name__
p.close()
red = (img[..., 0] > 200) & (img[..., 1] < 80)
print("ok" if red.mean() > 0.05 else f"the test render with {window} is blank")
"""


@functools.lru_cache(maxsize=1)
def available() -> tuple[bool, str]:
    """``(True, "")`` if pyvista can render off-screen here, else ``(False, why)``.

    Never raises. The first call imports pyvista and renders a small picture in a child
    process (about a second), so that a broken OpenGL set-up, which VTK may answer by ending
    the process, cannot take the caller down; the answer is cached.
    """
    try:
        import importlib.util

        for name in ("pyvista", "vtk"):
            if importlib.util.find_spec(name) is None:
                return False, (f"{name} is not installed in {sys.prefix} "
                               "(bash scripts/setup.sh installs the pinned viewer wheels)")
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join(
            [str(Path(__file__).resolve().parents[2]), env.get("PYTHONPATH", "")]).rstrip(
            os.pathsep)
        run = subprocess.run([sys.executable, "-c", _PROBE], capture_output=True, text=True,
                             timeout=120, env=env, check=False)
        lines = run.stdout.strip().splitlines()
        if run.returncode == 0 and lines and lines[-1] == "ok":
            return True, ""
        # VTK's log lines carry colour codes; without a working OpenGL it may segfault (-11).
        log = re.sub(r"\x1b\[[0-9;]*m", "", run.stderr).strip().splitlines()
        detail = (lines[-1] if lines else "") or (log[-1] if log else "no output")
        how = (f"signal {-run.returncode}" if run.returncode < 0 else f"exit {run.returncode}")
        return False, f"off-screen test render failed ({how}): {detail}"
    except Exception as error:  # the contract: never raise, say why instead
        return False, f"{type(error).__name__}: {error}"


def to_grid(snap: Snapshot, *, mirror_x: bool = False):
    """A ``pyvista.UnstructuredGrid`` of the active cells of ``snap`` (z = 0), with every
    written field and the nodal ``speed`` (m/s); ``mirror_x`` adds the reflection about x = 0
    (nodes on the line are shared, so the outline has no seam; ``velocity`` x flips)."""
    pv = _pyvista()
    keep = snap.active_cells()
    cells = snap.cells[keep]
    pdata = {k: np.asarray(v, dtype=float).reshape(len(snap.points), -1)
             for k, v in snap.point_data.items()}
    cdata = {k: np.asarray(v, dtype=float).reshape(len(snap.cells), -1)[keep]
             for k, v in snap.cell_data.items()}
    points = snap.points
    if "velocity" in pdata:
        pdata["speed"] = np.linalg.norm(pdata["velocity"][:, :2], axis=1)[:, None]
    if mirror_x:
        n = len(points)
        size = float(np.ptp(points, axis=0).max()) if n else 1.0
        on_line = np.abs(points[:, 0]) <= 1e-9 * max(size, 1e-300)
        image = np.where(on_line, np.arange(n), n + np.arange(n))
        points = np.vstack([points, points * [-1.0, 1.0]])
        # Reversed node order keeps the reflected triangles counter-clockwise.
        cells = np.vstack([cells, image[cells[:, [0, 2, 1]]]])
        for k, v in pdata.items():
            w = v.copy()
            if k == "velocity":
                w[:, 0] = -w[:, 0]
            pdata[k] = np.vstack([v, w])
        cdata = {k: np.vstack([v, v]) for k, v in cdata.items()}
    used, compact = np.unique(cells, return_inverse=True)
    xyz = np.zeros((len(used), 3))
    xyz[:, :2] = points[used]
    grid = pv.UnstructuredGrid({pv.CellType.TRIANGLE: compact.reshape(-1, 3)}, xyz)
    for k, v in pdata.items():
        grid.point_data[k] = _squeeze(v[used])
    for k, v in cdata.items():
        grid.cell_data[k] = _squeeze(v)
    return grid


def _squeeze(a: np.ndarray) -> np.ndarray:
    if a.shape[1] == 1:
        return a[:, 0]
    if a.shape[1] == 2:  # vectors as pyvista expects them: three components
        return np.column_stack([a, np.zeros(len(a))])
    return a


# --------------------------------------------------------------------------- the run's frame


@dataclass
class _Run:
    """What every picture of one run shares: the material's box and the colour ranges."""

    times: list[OutputTime]
    box: tuple[float, float, float, float]  # xmin, xmax, ymin, ymax (m), mirror applied
    ranges: dict[str, tuple[float, float]]  # shown units
    top_speed: float  # m/s


def _scan(times: list[OutputTime], fields: Sequence[str], mirror_x: bool) -> _Run:
    """One pass over every written time: the box of all active material and each field's
    range over the active cells (nodes of active cells for nodal fields)."""
    lo = np.full(2, np.inf)
    hi = -lo
    low = {f: np.inf for f in fields}
    top = {f: -np.inf for f in fields}
    speed = 0.0
    for ot in times:
        snap = read_snapshot(ot.path)
        cells = snap.cells[snap.active_cells()]
        if not len(cells):
            continue
        nodes = np.unique(cells)
        xy = snap.points[nodes]
        lo, hi = np.minimum(lo, xy.min(axis=0)), np.maximum(hi, xy.max(axis=0))
        for f in fields:
            v = snap.values(f)
            v = v[nodes] if f in snap.point_data else v[snap.active_cells()]
            v = v[np.isfinite(v)] * FIELDS[f].scale
            if v.size:
                # robust ends: a few outlying cells (a sliver at a free surface, a crushed
                # corner) must not wash out the colours of the whole run
                a, b = np.percentile(v, (1.0, 99.0)) if v.size >= 50 else (v.min(), v.max())
                low[f], top[f] = min(low[f], a), max(top[f], b)
        if "velocity" in snap.point_data:
            speed = max(speed, float(snap.values("velocity")[nodes].max()))
    if not np.all(np.isfinite(lo)):
        raise ValueError(f"{times[0].path.parent}: no output time has active material")
    if mirror_x:
        reach = max(abs(lo[0]), abs(hi[0]))
        lo[0], hi[0] = -reach, reach
    ranges = {}
    for f in fields:
        style = FIELDS[f]
        a = style.floor if style.floor is not None else low[f]
        b = top[f] if np.isfinite(top[f]) else a
        if style.min_top is not None:
            b = max(b, style.min_top)
        if not np.isfinite(a):
            a = 0.0
        mid, half = 0.5 * (a + b), 0.5 * style.min_span * abs(0.5 * (a + b))
        if b - a < 2.0 * half:
            a, b = mid - half, mid + half
        if b <= a:  # a uniform field still needs a bar
            b = a + max(abs(a) * 1e-3, 1e-9)
        ranges[f] = (float(a), float(b))
    box = (float(lo[0]), float(hi[0]), float(lo[1]), float(hi[1]))
    return _Run(times, box, ranges, speed)


def _pick(times: list[OutputTime], wanted: Iterable[float] | None) -> list[OutputTime]:
    """The output times nearest to ``wanted`` (in that order, each once); by default four
    evenly spaced in time, the first and the last among them."""
    stamps = np.array([t.time for t in times])
    if wanted is None:
        wanted = np.linspace(stamps[0], stamps[-1], min(4, len(times)))
    try:
        targets = [float(w) for w in wanted]
    except (TypeError, ValueError):
        raise ValueError(f"times must be numbers (s), not {wanted!r}") from None
    chosen: list[int] = []
    for w in targets:
        i = int(np.argmin(np.abs(stamps - w)))
        if i not in chosen:
            chosen.append(i)
    return [times[i] for i in chosen]


def _clip(seg: np.ndarray, box: tuple[float, float, float, float]) -> np.ndarray | None:
    """The part of the segment ``seg`` (2, 2) inside ``box`` (xmin, xmax, ymin, ymax), or None
    (Liang-Barsky)."""
    (x0, y0), (x1, y1) = seg
    dx, dy = x1 - x0, y1 - y0
    t0, t1 = 0.0, 1.0
    for q, d in ((x0 - box[0], -dx), (box[1] - x0, dx), (y0 - box[2], -dy), (box[3] - y0, dy)):
        if d == 0.0:
            if q < 0.0:
                return None
            continue
        t = q / d
        if d < 0.0:
            t0 = max(t0, t)
        else:
            t1 = min(t1, t)
    if t0 > t1:
        return None
    return np.array([[x0 + t0 * dx, y0 + t0 * dy], [x0 + t1 * dx, y0 + t1 * dy]])


def _label_format(lo: float, hi: float) -> str:
    """A printf format for five bar labels from ``lo`` to ``hi`` that tells them apart
    (a density bar of 999.8 to 1001 kg/m^3 needs a decimal that 1300 to 1500 does not)."""
    step = (hi - lo) / 4.0
    big = max(abs(lo), abs(hi))
    if step <= 0 or big >= 1e6 or big < 1e-3:
        return "%.3g"
    return f"%.{max(0, math.ceil(-math.log10(step)))}f"


def _check_walls(walls) -> list[np.ndarray]:
    out = []
    for seg in walls or ():
        a = np.asarray(seg, dtype=float)
        if a.shape != (2, 2) or not np.all(np.isfinite(a)):
            raise ValueError(f"a wall must be ((x0, y0), (x1, y1)) in m, not {seg!r}")
        out.append(a)
    return out


def _check_size(size) -> int:
    if not isinstance(size, int | np.integer) or not 50 <= size <= 8000:
        raise ValueError(f"size is the material's longer side in pixels, 50 to 8000, "
                         f"not {size!r}")
    return int(size)


def _check_fields(fields: Iterable[str]) -> list[str]:
    if isinstance(fields, str):
        fields = (fields,)
    fields = list(fields)
    for f in fields:
        if f not in FIELDS:
            raise ValueError(f"unknown field {f!r}; render_fields draws {sorted(FIELDS)}")
    if not fields:
        raise ValueError(f"no field to draw; choose from {sorted(FIELDS)}")
    return fields


# --------------------------------------------------------------------------- the scene


class _Scene:
    """One off-screen plotter, sized and framed for a run, redrawn per (field, time)."""

    BAR_PX = 190  # right strip for the scalar bar, pixels
    HEAD_PX = 56  # top strip for the title and the time
    PAD_PX = 12

    def __init__(self, run: _Run, *, size: int, walls: list[np.ndarray], mirror_x: bool,
                 title: str) -> None:
        pv = _pyvista()
        self.pv, self.run, self.title = pv, run, title
        xmin, xmax, ymin, ymax = run.box
        span = max(xmax - xmin, ymax - ymin, 1e-12)
        margin = 0.03 * span
        xmin, xmax, ymin, ymax = xmin - margin, xmax + margin, ymin - margin, ymax + margin
        w, h = xmax - xmin, ymax - ymin
        # The longer side of the material gets `size` pixels; a slender hopper stays tall.
        scale = size / max(w, h)
        mw = max(int(round(w * scale)), 160)
        mh = max(int(round(h * scale)), 240)
        scale = min(mw / w, mh / h)  # m -> px, the same in x and y
        width = mw + self.BAR_PX + 2 * self.PAD_PX
        height = mh + self.HEAD_PX + self.PAD_PX
        width, height = width + width % 2, height + height % 2  # even: video encoders
        self.window = (width, height)
        self.span = span
        theme = pv.themes.DocumentTheme()
        theme.font.color = _INK
        theme.font.family = "arial"
        p = pv.Plotter(off_screen=True, window_size=self.window, theme=theme)
        p.set_background(_BACKGROUND)
        # Material box (with margins) at pixels [PAD, PAD + mw] x [PAD, PAD + mh] from the
        # bottom left; parallel projection: parallel_scale is half the window height in m.
        r = 1.0 / scale
        cx = xmin - self.PAD_PX * r + 0.5 * width * r
        cy = ymin - self.PAD_PX * r + 0.5 * height * r
        d = 10.0 * span
        p.camera_position = [(cx, cy, d), (cx, cy, 0.0), (0.0, 1.0, 0.0)]
        p.enable_parallel_projection()
        p.camera.parallel_scale = 0.5 * height * r
        p.camera.clipping_range = (0.5 * d, 1.5 * d)
        self.plotter = p
        self.frame = (xmin, xmax, ymin, ymax)
        # Enough decimals to tell consecutive output times apart (at least one, at most 6).
        steps = np.diff([t.time for t in run.times])
        steps = steps[steps > 0]
        self.time_decimals = (min(6, max(1, math.ceil(-math.log10(steps.min()))))
                              if steps.size else 3)
        self._walls(walls, mirror_x)

    def _walls(self, walls: list[np.ndarray], mirror_x: bool) -> None:
        if mirror_x:
            walls = walls + [w * [-1.0, 1.0] for w in walls
                             if not np.allclose(w * [-1.0, 1.0], w)]
        # Clipped to the frame: a bin wall above the fill would cross the title and the bar.
        walls = [c for c in (_clip(w, self.frame) for w in walls) if c is not None]
        if not walls:
            return
        pts = np.zeros((2 * len(walls), 3))
        pts[:, :2] = np.vstack(walls)
        pts[:, 2] = 0.02 * self.span  # in front of the material: the wall hides its edge
        self.plotter.add_lines(pts, color=_WALL, width=6, name="walls")

    def draw(self, snap: Snapshot, ot: OutputTime, name: str, *, mirror_x: bool,
             arrows: bool) -> None:
        """Replace the material, its outline, arrows, bar and texts by those of ``snap``."""
        p = self.plotter
        style = FIELDS[name]
        clim = self.run.ranges[name]
        grid = to_grid(snap, mirror_x=mirror_x)
        if p.scalar_bars:
            p.remove_scalar_bar()
        for actor in ("material", "outline", "arrows"):
            p.remove_actor(actor, render=False)
        width, height = self.window
        bar_left = width - self.BAR_PX + 40
        if grid.n_cells:
            key = "speed" if name == "velocity" else name
            data = grid.point_data if style.center == "point" else grid.cell_data
            grid[key + "_shown"] = np.asarray(data[key]) * style.scale
            # The bar's own title would overlap its top label; the label is a text above it.
            bar = dict(title=" ", vertical=True, n_labels=5, fmt=_label_format(*clim),
                       label_font_size=15, color=_INK, bold=False,
                       unconstrained_font_size=True,
                       position_x=bar_left / width, width=34 / width,
                       position_y=0.06, height=0.72)
            p.add_mesh(grid, scalars=key + "_shown", preference=style.center,
                       cmap=style.cmap, clim=clim, lighting=False,
                       interpolate_before_map=True, scalar_bar_args=bar, name="material",
                       render=False)
            edges = grid.extract_surface().extract_feature_edges(
                boundary_edges=True, feature_edges=False, manifold_edges=False,
                non_manifold_edges=False)
            if edges.n_points:
                edges.points[:, 2] = 0.01 * self.span  # in front of the material
                p.add_mesh(edges, color="#505050", line_width=1.5, lighting=False,
                           name="outline", render=False)
            if name == "velocity" and arrows:
                glyphs = self._arrows(grid)
                if glyphs is not None:
                    p.add_mesh(glyphs, color=_INK, lighting=False, name="arrows",
                               render=False)
        p.add_text(style.label, position=(bar_left - 24, int(0.80 * height)), font_size=9,
                   color=_INK, name="bar_label", render=False)
        head = height - self.HEAD_PX + 16
        p.add_text(f"t = {ot.time:.{self.time_decimals}f} s",
                   position=(width - self.BAR_PX + 16, head), font_size=11, color=_INK,
                   name="time", render=False)
        if self.title:
            p.add_text(self.title, position=(self.PAD_PX, head), font_size=11, color=_INK,
                       name="title", render=False)

    def _arrows(self, grid):
        """Arrows of the velocity, about ten along the longer side: per square bin the cell
        centre nearest the bin's centre, drawn where the speed exceeds 10 % of the run's top
        speed, as long as 0.9 bin at the top speed and in proportion below."""
        top = self.run.top_speed
        if top <= 0.0 or "velocity" not in grid.point_data:
            return None
        spacing = self.span / 10.0
        xy = grid.cell_centers().points[:, :2]
        cell_v = np.asarray(grid.point_data_to_cell_data().cell_data["velocity"])
        keys = np.floor(xy / spacing).astype(np.int64)
        dist = np.linalg.norm(xy - (keys + 0.5) * spacing, axis=1)
        order = np.lexsort((dist, keys[:, 1], keys[:, 0]))
        _, first = np.unique(keys[order], axis=0, return_index=True)
        pick = order[first]
        vel = cell_v[pick, :2]
        speed = np.linalg.norm(vel, axis=1)
        sel = speed > 0.10 * top
        if not sel.any():
            return None
        pts = np.zeros((int(sel.sum()), 3))
        pts[:, :2] = xy[pick][sel]
        pts[:, 2] = 0.015 * self.span  # in front of the material and its outline
        cloud = self.pv.PolyData(pts)
        cloud["v"] = np.column_stack([vel[sel], np.zeros(len(pts))])
        cloud["s"] = speed[sel]
        arrow = self.pv.Arrow(start=(-0.5, 0.0, 0.0), tip_length=0.38, tip_radius=0.2,
                              shaft_radius=0.07, tip_resolution=12, shaft_resolution=8)
        return cloud.glyph(orient="v", scale="s", factor=0.9 * spacing / top, geom=arrow)

    def image(self) -> np.ndarray:
        """The picture, ``(height, width, 3)`` uint8."""
        # pyvista renders by itself only before its first screenshot; later draws need this.
        self.plotter.render()
        return np.asarray(self.plotter.screenshot(return_img=True))[..., :3]

    def close(self) -> None:
        self.plotter.close()


# --------------------------------------------------------------------------- public


def render_fields(folder: str | Path, out_dir: str | Path, *,
                  fields: Sequence[str] = ("velocity", "density"),
                  times: Iterable[float] | None = None, mirror_x: bool = False,
                  title: str = "", walls: Sequence[Segment] | None = None,
                  arrows: bool = True, size: int = 800) -> list[Path]:
    """One PNG per (field, time) of a FieldWriter folder.

    Args:
        folder: the FieldWriter output folder (``index.json`` and ``fields_NNNNN.xdmf``).
        out_dir: where the PNGs go (created), named ``FIELD_NNNNN.png`` after the index of
            the output time.
        fields: names from :data:`FIELDS`: ``velocity`` (speed, m/s, with arrows),
            ``density`` (kg/m^3), ``void_ratio``, ``pressure`` (kPa), ``deviatoric_stress``
            (kPa), ``stress_ratio`` (M/M_c), ``air_pressure`` (Pa, with pore air).
        times: s; each picks the nearest written time (duplicates once). None: about four
            evenly spaced output times, the first and the last among them.
        mirror_x: reflect a half model about its symmetry line x = 0.
        title: text in the top left corner of every picture.
        walls: ``((x0, y0), (x1, y1))`` segments in m, drawn as thick dark lines.
        arrows: draw velocity arrows on the speed pictures.
        size: pixels along the longer side of the material's frame.

    Returns:
        The PNG paths, field by field, each field's times in the order picked.

    Raises:
        ValueError: for a folder that is not FieldWriter output, an unknown field, a field the
            files lack, a malformed wall or a non-numeric time.
        RuntimeError: pyvista cannot render here (the reason from :func:`available`).
    """
    fields = _check_fields(fields)
    segs = _check_walls(walls)
    size = _check_size(size)
    all_times = read_index(folder)
    chosen = _pick(all_times, times)
    _need_renderer()
    run = _scan(all_times, fields, mirror_x)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    from PIL import Image

    scene = _Scene(run, size=size, walls=segs, mirror_x=mirror_x, title=title)
    written = []
    try:
        snaps = {ot.index: read_snapshot(ot.path) for ot in chosen}
        for name in fields:
            for ot in chosen:
                scene.draw(snaps[ot.index], ot, name, mirror_x=mirror_x, arrows=arrows)
                path = out_dir / f"{name}_{ot.index:05d}.png"
                Image.fromarray(scene.image()).save(path)
                written.append(path)
    finally:
        scene.close()
    return written


def render_animation(folder: str | Path, out_path: str | Path, *, field: str = "velocity",
                     fps: float = 10, mirror_x: bool = False,
                     walls: Sequence[Segment] | None = None, title: str = "",
                     arrows: bool = True, size: int = 600) -> Path:
    """An animated GIF of ``field`` over every written time of a FieldWriter folder.

    The frame and the colour range are those of :func:`render_fields` (fixed over the run).
    GIF through Pillow (Debian's): every frame gets its own 256-colour palette, and a viewer
    or a browser plays it. No MP4: that needs an ffmpeg build (Debian's ffmpeg or the
    imageio-ffmpeg wheel), which the set-up does not install.

    Args:
        folder: the FieldWriter output folder.
        out_path: the ``.gif`` file to write (its folder is created).
        field: one name from :data:`FIELDS`.
        fps: frames per second (one frame per written time); GIF keeps 1/100 s steps.
        mirror_x, walls, title, arrows, size: as for :func:`render_fields`.

    Returns:
        ``out_path``.

    Raises:
        ValueError: as for :func:`render_fields`, for a suffix other than ``.gif`` and for a
            non-positive fps.
        RuntimeError: pyvista cannot render here.
    """
    (name,) = _check_fields((field,))
    out_path = Path(out_path)
    if out_path.suffix.lower() != ".gif":
        raise ValueError(f"{out_path}: animations are written as GIF; name it *.gif")
    if not fps > 0:
        raise ValueError(f"fps must be positive, not {fps!r}")
    segs = _check_walls(walls)
    size = _check_size(size)
    all_times = read_index(folder)
    _need_renderer()
    run = _scan(all_times, [name], mirror_x)
    from PIL import Image

    scene = _Scene(run, size=size, walls=segs, mirror_x=mirror_x, title=title)
    frames = []
    try:
        for ot in all_times:
            scene.draw(read_snapshot(ot.path), ot, name, mirror_x=mirror_x, arrows=arrows)
            # Paletted at once: a long run keeps one byte per pixel per frame in memory.
            frames.append(Image.fromarray(scene.image()).convert(
                "P", palette=Image.Palette.ADAPTIVE, colors=256))
    finally:
        scene.close()
    out_path.parent.mkdir(parents=True, exist_ok=True)
    frames[0].save(out_path, save_all=True, append_images=frames[1:], loop=0,
                   duration=max(20, int(round(1000.0 / fps))), disposal=1, optimize=False)
    return out_path


def _need_renderer() -> None:
    ok, why = available()
    if not ok:
        raise RuntimeError(f"cannot render off-screen here: {why}")
