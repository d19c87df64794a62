"""Explicit updated-Lagrangian solver for linear triangles (plane strain and axisymmetric).

Scheme (central differences with a variable step, lumped mass)::

    v^{n+1/2} = v^{n-1/2} + (dt^{n-1/2} + dt^{n+1/2}) / 2 * f^n / m      (dt^{-1/2} = 0)
    constraints, walls (kinematic contact) on v^{n+1/2}
    x^{n+1}   = x^n + dt^{n+1/2} v^{n+1/2}                               (the mesh moves)
    D, W      at x^{n+1/2} from v^{n+1/2}; model.update(state, D, W, dt)  (plugin: Jaumann)
    f^{n+1}   = m g(t) + loads - f_int(x^{n+1}, sigma^{n+1})
    dt^{n+3/2} from the plugin's wave speed and the current cell altitudes (stability.py)

What runs where. Every step is numpy and numba on arrays extracted once from DOLFINx by
:class:`biomassfe.fem.distributed.DistributedMesh` (node coordinates, cell->node map, the
index map of shared nodes). Shape-function gradients are recomputed from the current nodal
coordinates in compiled loops (:mod:`biomassfe.fem.kernels.kinematics`,
:mod:`biomassfe.fem.kernels.forces`); nodal sums over ranks go through a DOLFINx vector
scatter (``sum_shared``). DOLFINx is used for the mesh, its distribution, output and
verification, never inside the step.

What its neighbours use. Remeshing continues the run on a new mesh with :meth:`Solver.rebuild`;
checkpoints write :meth:`Solver.snapshot` (the periodic one, :attr:`Solver.last_good`, after a
failure) with :meth:`Solver.patch_ids` and :attr:`Solver.dilatation_rate`, and a restart hands
the clock, counters and history back with :meth:`Solver.restore`.

Anti-locking (``SolverOptions.volumetric``). Linear triangles lock when the flow is isochoric;
the volumetric strain rate the plugin sees, and the pressure in the forces, are averaged over
patches of cells: pairs of triangles by default. The treatments, one class each, are in
:mod:`biomassfe.solver.anti_locking`.

Mass. Cell masses are fixed (Lagrangian) from ``rho_p / (1 + e0)`` times the initial volume,
and re-set only on remeshing; the nodal lumped masses follow (:mod:`biomassfe.fem.kernels.mass`).
The model's own void ratio (which, with the averaged dilatation, follows the patch rather than
the cell) is its state variable; the density written out is the cell mass over its volume.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np

from biomassfe.fem.kernels import forces as _forces
from biomassfe.fem.kernels import kinematics as _kin
from biomassfe.fem.kernels.mass import lumped_mass
from constitutive.base import PointError
from meshes import TriMesh

from .anti_locking import ANTI_LOCKING
from .damping import KineticEnergyStop, bulk_viscosity
from .outlets import Pressure, SinkLine
from .pore_air import DarcyPressure, PoreAir
from .stability import SolverError, effective_viscosity, first_nonfinite, stable_time_step
from .walls import (
    Fix,
    RigidWall,
    SideWalls,
    apply_side_friction,
    enforce_walls,
    prescribe_velocity,
    side_friction_forces,
)

#: the parts of a step timed in ``Solver.timings`` (the rest of the stage time -- outlets,
#: snapshots, records, hooks such as remeshing -- is ``Solver.wall_clock`` minus their sum)
TIMED_PARTS = ("velocity update and contact", "kinematics", "constitutive update",
               "internal forces", "time step", "pore air")


@dataclass(frozen=True, kw_only=True)
class SolverOptions:
    """Numerical options (SI).

    Attributes:
        safety: fraction of the element-wise critical step used (stability.py), in (0, 1].
        volumetric: the anti-locking treatment (:mod:`biomassfe.solver.anti_locking`):
            "patch" (mean dilatation over triangle pairs, the default), "nodal" (averaged over
            node stars) or "cell" (plain triangles).
        bulk_viscosity: ``(b1, b2)`` linear and quadratic coefficients (damping.py).
        depth: m, out-of-plane thickness of plane-strain slices (masses and forces per slice).
        dt: s, a fixed step instead of the stable one (verification of the stability limit).
        dt_every: recompute the stable step every this many steps.
        dt_collapse: stop when the step falls below this fraction of the run's first step.
        snapshot_every: keep an in-memory copy of the state every this many steps; on a
            failure it is written to ``failure_path`` (a checkpoint) before raising.
        failure_path: where to write the last good state on a failure (None: not written).
        ale_fixed: ``(x, y)``: the mesh does not follow the material in that direction (an
            arbitrary Lagrangian-Eulerian mesh, exact for flows uniform in that direction,
            e.g. a periodic layer on an incline).
        periodic: m; pair the nodes of the left and right ends of the mesh (same y within
            1e-9 of the period) so that they share force, mass and velocity: a periodic strip of
            this period along x. Serial only.
        viscous_step: also limit the step by the viscous diffusion of rate-dependent models
            (:func:`~biomassfe.solver.stability.effective_viscosity`).
        sink_every: look for cells past the sink lines every this many steps.
        record_every: append a row to ``history`` every this many steps.
        progress_every_s: print a progress line to stderr every this many wall-clock seconds
            (rank 0; 0 = never).
        distortion: also limit the step so that the nodes of no cell move, relative to each
            other, by more than this fraction of the cell's smallest altitude in one step
            (None: no such limit). The stability limit does not prevent a cell from being
            sheared flat and inverted between two remeshing checks where the flow is fast and
            the cells thin (the corner of a hopper outlet); this keeps each step's distortion
            small enough for the remesher to act first.
        dilute_void_ratio: cells whose void ratio exceeds this are removed (checked with the
            sinks) and their mass booked in ``Solver.dilute``: material spread that thin (a
            sliver drawn out along a wall, spray at a free surface) is no longer a granular
            continuum, and a node left with a milligram of such material gets any force of
            its neighbours as a runaway acceleration. None: never.
    """

    safety: float = 0.7
    volumetric: str = "patch"
    bulk_viscosity: tuple[float, float] = (0.06, 1.2)
    depth: float = 1.0
    dt: float | None = None
    dt_every: int = 1
    dt_collapse: float = 1e-3
    snapshot_every: int = 500
    failure_path: str | None = None
    ale_fixed: tuple[bool, bool] = (False, False)
    periodic: float | None = None
    viscous_step: bool = True
    sink_every: int = 10
    record_every: int = 10
    progress_every_s: float = 0.0
    distortion: float | None = None
    dilute_void_ratio: float | None = None

    def __post_init__(self):
        if not (0.0 < self.safety <= 1.0):
            raise ValueError(f"SolverOptions.safety = {self.safety!r}; allowed: (0, 1]")
        if self.volumetric not in ANTI_LOCKING:
            raise ValueError(f"SolverOptions.volumetric = {self.volumetric!r}; allowed: "
                             f"{tuple(ANTI_LOCKING)}")
        if self.depth <= 0:
            raise ValueError(f"SolverOptions.depth = {self.depth!r}; allowed: (0, inf) m")
        if self.dt is not None and not self.dt > 0:
            raise ValueError(f"SolverOptions.dt = {self.dt!r}; allowed: None or (0, inf) s")
        if self.distortion is not None and not 0.0 < self.distortion <= 1.0:
            raise ValueError(f"SolverOptions.distortion = {self.distortion!r}; allowed: None "
                             "or (0, 1]")


@dataclass(kw_only=True)
class Stage:
    """One stage of a run (settle, open, discharge, ...).

    Attributes:
        name: for reports.
        duration: s, the longest the stage runs.
        damping: local non-viscous damping coefficient alpha in [0, 1) (0 = dynamic).
        gravity: ``(gx, gy)`` m/s^2 reached in this stage (None: keep the current gravity).
        gravity_ramp: s over which gravity moves smoothly (C1 cubic) from its value at the
            stage start to ``gravity``; 0 = at once.
        stop: an optional early end (KineticEnergyStop for quasi-static stages).
        release: names of walls and fixes removed at the stage start (opening a gate).
        max_steps: an optional cap on the number of steps.
    """

    name: str
    duration: float
    damping: float = 0.0
    gravity: tuple[float, float] | None = None
    gravity_ramp: float = 0.0
    stop: KineticEnergyStop | None = None
    release: tuple[str, ...] = ()
    max_steps: int | None = None

    def __post_init__(self):
        if not self.duration > 0:
            raise ValueError(f"Stage {self.name!r}: duration = {self.duration!r}; allowed > 0")
        if not (0.0 <= self.damping < 1.0):
            raise ValueError(f"Stage {self.name!r}: damping = {self.damping!r}; allowed [0, 1)")


def _smooth(s: float) -> float:
    s = min(max(s, 0.0), 1.0)
    return s * s * (3.0 - 2.0 * s)


def _as_cell_array(value, centroids: np.ndarray, tail: tuple[int, ...]) -> np.ndarray:
    n = len(centroids)
    if callable(value):
        value = value(centroids)
    arr = np.asarray(value, dtype=float)
    return np.ascontiguousarray(np.broadcast_to(arr, (n, *tail)), dtype=float).copy()


@dataclass(frozen=True, kw_only=True)
class Snapshot:
    """A copy of the solver's state at one step, on this rank (what a checkpoint writes).

    Attributes:
        step, t, dt, dt_prev: the step count, the time (s), the next and the last time step (s).
        discharged: kg booked by the outlets so far.
        x, v: node coordinates (m) and half-step velocities (m/s), local node order.
        state: the plugin state of the active cells.
        cells, cell_gid, cell_mass: their connectivity (local nodes), global numbers and fixed
            masses (kg).
        walls: each wall's ``state()`` (its displacement), in ``Solver.walls`` order.
        dmesh: the distributed mesh the node and cell numbers refer to (a reference: a failure
            while the solver sets up on a new mesh writes the snapshot of the old one).
        patch: the global anti-locking patch of each cell, or None (``volumetric="patch"``).
        dilute: kg removed as too dilute up to this step.
    """

    step: int
    t: float
    dt: float
    dt_prev: float
    discharged: float
    x: np.ndarray
    v: np.ndarray
    state: Any
    cells: np.ndarray
    cell_gid: np.ndarray
    cell_mass: np.ndarray
    walls: tuple = ()
    dmesh: Any = None
    patch: np.ndarray | None = None
    #: kg removed as too dilute so far (a restart from an older snapshot must not count what
    #: was removed after it twice)
    dilute: float = 0.0


class Solver:
    """Explicit dynamics of one material on a distributed triangle mesh.

    Args:
        mesh: a :class:`meshes.TriMesh` (identical on every rank; rank 0's arrays are
            distributed) or an already built :class:`~biomassfe.fem.distributed.DistributedMesh`.
        model: a constitutive plugin (``constitutive.get(...)``).
        stress: initial Cauchy stress, Pa, tension positive: a ``(3, 3)`` array, or a callable
            of the cell centroids ``(n, 2) -> (n, 3, 3)`` (e.g. geostatic).
        void_ratio: initial void ratio, a number or a callable of the centroids.
        state: instead of ``stress`` and ``void_ratio``, a full plugin state in the TriMesh's
            cell order (restart, remeshing).
        velocity: initial nodal velocity, a callable of the node coordinates ``(n, 2) ->
            (n, 2)`` or an array in the TriMesh's node order; default at rest.
        gravity: ``(gx, gy)`` m/s^2 at the start (stages may ramp it).
        walls, fixes, loads, sinks: rigid walls, prescribed velocities, pressures, outlets.
        options: :class:`SolverOptions`.
        comm: MPI communicator (default ``MPI.COMM_WORLD``).
        cell_mass: optional cell masses in TriMesh order (remeshing keeps the transferred mass).
        patches: optional anti-locking patch of every cell in TriMesh order (a restart keeps
            the patches of the run it continues; default: :func:`pair_cells`).
    """

    def __init__(self, mesh, model, *, stress=0.0, void_ratio=1.0, state=None, velocity=None,
                 gravity=(0.0, 0.0), walls: Iterable[RigidWall] = (),
                 fixes: Iterable[Fix] = (), loads: Iterable[Pressure] = (),
                 sinks: Iterable[SinkLine] = (), options: SolverOptions | None = None,
                 comm=None, cell_mass: np.ndarray | None = None,
                 patches: np.ndarray | None = None, side_walls: SideWalls | None = None,
                 pore_air: PoreAir | None = None):
        from biomassfe.fem.distributed import DistributedMesh

        if comm is None:
            from mpi4py import MPI

            comm = MPI.COMM_WORLD
        self.options = options or SolverOptions()
        self.dmesh = mesh if isinstance(mesh, DistributedMesh) else DistributedMesh(mesh, comm)
        self.comm = self.dmesh.comm
        self.model = model
        self.walls = list(walls)
        self.fixes = list(fixes)
        self.loads = list(loads)
        self.sinks = list(sinks)
        self.side_walls = side_walls
        self.pore_air = pore_air
        self.axisymmetric = self.dmesh.axisymmetric
        self.depth = float(self.options.depth)
        self.gravity = np.asarray(gravity, dtype=float)
        self.t = 0.0
        self.step = 0
        self.discharged = 0.0
        #: kg removed as too dilute to be a continuum (SolverOptions.dilute_void_ratio)
        self.dilute = 0.0
        self.history: list[dict] = []
        self._reactions: dict[str, np.ndarray] = {}
        self._contacts: dict[str, int] = {}
        self._impulses = None
        self._mobile = np.array([0.0 if f else 1.0 for f in self.options.ale_fixed])
        self.dt_prev = 0.0
        self.dt0 = None
        self._last_good: Snapshot | None = None
        # the snapshots since the newest one at least snapshot_every steps old (oldest first)
        self._snapshots: list[Snapshot] = []
        self._last_progress = time.perf_counter()
        self._wall_clock = 0.0
        self._cell_steps = 0
        #: wall-clock seconds per part of the step, summed over all stages (this rank)
        self.timings = dict.fromkeys(TIMED_PARTS, 0.0)
        self.remeshes = 0

        def initial_state(centroid):
            if state is not None:
                return state
            s = _as_cell_array(stress, centroid, (3, 3))
            e = _as_cell_array(void_ratio, centroid, ())
            return model.initial_state(len(centroid), s, e)

        self._setup(self.dmesh, initial_state, velocity, cell_mass, patches)
        self.dt0 = self.dt

    def _setup(self, dm, state, velocity, cell_mass, patches=None) -> None:
        """Build every mesh-dependent array from a DistributedMesh (at the start and after a
        remesh). ``state``: a State in the TriMesh's cell order, or a callable of the global
        cell centroids returning one; ``velocity``: None, a callable of node coordinates or
        an array in TriMesh node order; ``cell_mass``: None (from the model's bulk density)
        or an array in TriMesh cell order."""
        self.dmesh = dm
        self.x = dm.x  # moved in place (the DistributedMesh's coordinates)
        self.x0 = dm.x.copy()
        self.cells = dm.cells.copy()
        self.cell_gid = dm.cell_gid.copy()
        self.dolfinx_cell = dm.dolfinx_cell.copy()
        nc = len(self.cells)
        self._alloc(nc)
        _kin.cell_geometry(self.x, self.cells, self.axisymmetric, self.depth, self.area,
                           self.volume, self.altitude, self.centroid)
        if callable(state):
            tm = dm.trimesh
            state = state(tm.points[tm.cells].mean(axis=1))
        self.state = state.take(self.cell_gid)
        if cell_mass is not None:
            self.cell_mass = np.asarray(cell_mass, dtype=float)[self.cell_gid].copy()
        else:
            self.cell_mass = self.model.bulk_density(self.state) * self.volume
        n = dm.n_nodes
        self.v = np.zeros((n, 2))
        if velocity is not None:
            if callable(velocity):
                self.v[:] = velocity(self.x.copy())
            else:
                self.v[:] = np.asarray(velocity, dtype=float)[dm.node_gid]
        self.f = np.zeros((n, 2))
        self.owned = np.zeros(n, dtype=bool)
        self.owned[: dm.n_owned] = True
        self._pairs = self._periodic_pairs() if self.options.periodic else None
        self._fix_nodes = [self._select(fx) for fx in self.fixes]
        self._load_facets = [dm.facets_tagged(*ld.tags) for ld in self.loads]
        edges = TriMesh.edge_lengths(dm.trimesh) if dm.trimesh.n_cells else np.ones(1)
        self.h_median = float(np.median(edges))
        self._volumetric = ANTI_LOCKING[self.options.volumetric](dm.trimesh, patches)
        self._localize_volumetric()
        #: nodal gauge pressure of the pore air, Pa (zero without :class:`PoreAir`)
        self.p_air = np.zeros(n)
        self._darcy = DarcyPressure(self.pore_air, dm) if self.pore_air is not None else None
        self._p_air_step = None
        self._update_mass()
        self._internal_force()
        self.dt = self._stable_dt()
        self._take_snapshot()

    def rebuild(self, dmesh, *, state, velocity, cell_mass) -> None:
        """Continue the run on a new mesh (remeshing; collective): ``dmesh`` a
        :class:`~biomassfe.fem.distributed.DistributedMesh` of it; the plugin ``state``, the
        nodal ``velocity`` and the ``cell_mass`` in its TriMesh's numbering. Time, step,
        walls, fixes, loads, sinks and history carry over; the anti-locking patches are found
        again on the new mesh."""
        self._setup(dmesh, state, velocity, cell_mass)
        self.remeshes += 1

    def restore(self, *, time: float, step: int, dt: float, dt_prev: float, dt0: float | None,
                discharged: float, dilute: float, remeshes: int, history: list[dict],
                wall_states: dict, dilatation_rate: np.ndarray) -> None:
        """Go on with a run saved earlier (a restart): its clock, time steps (``dt0``: its
        first), booked masses, remesh count and history, the state of each wall named in
        ``wall_states``, and the averaged dilatation rate of its last step (per cell in the
        TriMesh's numbering; it sets the bulk viscosity); then the forces at ``time``."""
        self.t = float(time)
        self.step = int(step)
        self.dt = float(dt)
        self.dt_prev = float(dt_prev)
        self.dt0 = dt0
        self.discharged = float(discharged)
        self.history = list(history)
        self.remeshes = int(remeshes)
        self.dilute = float(dilute)
        for w in self.walls:
            if w.name in wall_states:
                w.restore(wall_states[w.name])
        self._theta[:] = np.asarray(dilatation_rate)[self.cell_gid]
        self._internal_force()
        # the last good state is this one, at its own time and step (not the set-up's t = 0)
        self._snapshots = []
        self._take_snapshot()

    # ------------------------------------------------------------------ set-up helpers
    def _alloc(self, nc: int) -> None:
        self.area = np.zeros(nc)
        self.volume = np.zeros(nc)
        self.altitude = np.zeros(nc)
        self.centroid = np.zeros((nc, 2))
        self.D = np.zeros((nc, 3, 3))
        self.W = np.zeros((nc, 3, 3))
        self._vol_mid = np.zeros(nc)
        self._mean = np.zeros(nc)
        self._theta = np.zeros(nc)
        self._trace = np.zeros(nc)
        self._mean_own = np.zeros(nc)
        self.q = np.zeros(nc)

    def _localize_volumetric(self) -> None:
        """Let the anti-locking treatment follow the current cells (collective)."""
        self._volumetric.localize(self.comm, self.cells, self.cell_gid, self._nodal_sum)

    def _select(self, fx: Fix) -> np.ndarray:
        dm = self.dmesh
        if fx.tags:
            nodes = dm.nodes_tagged(*fx.tags)
            if fx.where is not None:
                nodes = nodes[np.asarray(fx.where(self.x0[nodes]), dtype=bool)]
        elif fx.where is not None:
            nodes = np.flatnonzero(np.asarray(fx.where(self.x0), dtype=bool))
        else:
            raise ValueError(f"Fix {fx.name!r}: give tags or where")
        return nodes

    def _periodic_pairs(self) -> np.ndarray:
        period = float(self.options.periodic)
        tm = self.dmesh.trimesh
        xg = tm.points
        xmin, xmax = xg[:, 0].min(), xg[:, 0].max()
        if not math.isclose(xmax - xmin, period, rel_tol=1e-9, abs_tol=1e-12):
            raise ValueError(f"periodic = {period!r} m but the mesh spans {xmax - xmin!r} m in x")
        tol = 1e-9 * period
        left = np.flatnonzero(np.abs(xg[:, 0] - xmin) < tol)
        right = np.flatnonzero(np.abs(xg[:, 0] - xmax) < tol)
        left = left[np.argsort(xg[left, 1])]
        right = right[np.argsort(xg[right, 1])]
        if len(left) != len(right) or not np.allclose(xg[left, 1], xg[right, 1], atol=tol):
            raise ValueError("periodic: the left and right ends of the mesh do not have matching "
                             "nodes")
        if self.comm.size > 1:
            raise NotImplementedError("periodic strips run serially only")
        dm = self.dmesh  # serial: every node is local
        return np.stack([dm.local_nodes(left), dm.local_nodes(right)], axis=1)

    def _combine_pairs(self, arr: np.ndarray) -> None:
        if self._pairs is None:
            return
        i, j = self._pairs[:, 0], self._pairs[:, 1]
        total = arr[i] + arr[j]
        arr[i] = total
        arr[j] = total

    def _nodal_sum(self, cell_values: np.ndarray) -> np.ndarray:
        """Cell values ``(cells, k)`` spread a third to each node, summed over ranks."""
        out = np.zeros((self.dmesh.n_nodes, cell_values.shape[1]))
        _kin.scatter_cell_to_nodes(self.cells, cell_values, out)
        self.dmesh.sum_shared(out)
        self._combine_pairs(out)
        return out

    def _update_mass(self) -> None:
        m = lumped_mass(self.x, self.cells, self.cell_mass, self.axisymmetric, self.dmesh.n_nodes)
        self.dmesh.sum_shared(m)
        self._combine_pairs(m)
        self.mass = m
        self.active = m > 0.0
        self._all_free = np.ones((len(m), 2), dtype=bool)
        with np.errstate(divide="ignore"):
            self.inv_mass = np.where(self.active, 1.0 / np.where(self.active, m, 1.0), 0.0)
        self.v[~self.active] = 0.0

    # ------------------------------------------------------------------ public queries
    @property
    def n_cells(self) -> int:
        """Active cells on this rank."""
        return len(self.cells)

    def total_mass(self) -> float:
        """Mass still in the domain, kg (all ranks)."""
        return float(self.dmesh.allreduce(float(self.cell_mass.sum())))

    def kinetic_energy(self) -> float:
        """``sum m |v|^2 / 2`` over the owned nodes of all ranks, J (half-step velocities)."""
        own = self.owned
        ke = 0.5 * float(np.sum(self.mass[own] * np.einsum("ij,ij->i", self.v[own], self.v[own])))
        return float(self.dmesh.allreduce(ke))

    def density(self) -> np.ndarray:
        """Bulk density of each active cell, kg/m^3 (its fixed mass over its volume)."""
        return self.cell_mass / self.volume

    def pressure(self) -> np.ndarray:
        """Mean pressure ``-tr(sigma)/3`` per cell, Pa, compression positive."""
        return -np.trace(self.state.stress, axis1=1, axis2=2) / 3.0

    def patch_mean(self, values: np.ndarray) -> np.ndarray:
        """Volume-weighted mean of a cell field over each cell's anti-locking patch (the field
        itself unless ``volumetric="patch"``): where the patch pressure is represented."""
        return self._volumetric.patch_mean(self.volume, values)

    def patch_ids(self, cell_gid: np.ndarray | None = None) -> np.ndarray | None:
        """The global anti-locking patch of the cells ``cell_gid`` (global cell numbers of this
        mesh; default the active cells of this rank), or None unless ``volumetric="patch"``: a
        restart keeps the patches of the run it continues."""
        return self._volumetric.patch_ids(self.cell_gid if cell_gid is None else cell_gid)

    @property
    def dilatation_rate(self) -> np.ndarray:
        """The averaged volumetric strain rate of each cell over the last step, 1/s (the
        dilatation the plugin saw; it sets the bulk viscosity)."""
        return self._theta

    def mean_stress(self) -> np.ndarray:
        """The mean stress ``tr(sigma)/3`` per cell that is in equilibrium with the nodal forces,
        Pa, tension positive: the cell's own for ``volumetric="cell"``, the patch or nodal
        average (module docstring) otherwise (without the bulk viscosity)."""
        mean = np.trace(self.state.stress, axis1=1, axis2=2) / 3.0
        return self._volumetric.mean(self.volume, mean)

    def equilibrium_stress(self) -> np.ndarray:
        """``(cells, 3, 3)`` Cauchy stress in equilibrium with the nodal forces: the model's
        deviator plus :meth:`mean_stress` (Pa, tension positive). Equal to the model's stress
        for ``volumetric="cell"``, nearly so for ``"patch"``; with ``"nodal"`` it is the
        equilibrated field to compare with analytic stresses and to write out."""
        sig = self.state.stress
        shift = self.mean_stress() - np.trace(sig, axis1=1, axis2=2) / 3.0
        return sig + shift[:, None, None] * np.eye(3)

    @property
    def reactions(self) -> dict[str, np.ndarray]:
        """``name -> (fx, fy)``, N (per the model's depth): the force the material exerted on
        each wall and prescribed-velocity set over the last step (all ranks)."""
        if self._impulses is not None:
            names, _, totals, dt_avg = self._impulses
            for k, name in enumerate(names):
                self._reactions[name] = -totals[2 * k:2 * k + 2] / dt_avg
        return dict(self._reactions)

    @property
    def wall_contacts(self) -> dict[str, int]:
        """``name -> number of owned nodes`` each wall touched in the last step (all ranks)."""
        if self._impulses is not None:
            names, walls, totals, _ = self._impulses
            for k, name in enumerate(walls):
                self._contacts[name] = int(totals[2 * len(names) + k])
        return dict(self._contacts)

    def wall(self, name: str) -> RigidWall:
        for w in self.walls:
            if w.name == name:
                return w
        raise KeyError(f"no wall named {name!r}; walls: {[w.name for w in self.walls]}")

    # ------------------------------------------------------------------ the step
    def _gravity_at(self, t: float) -> np.ndarray:
        st = self._stage_ctx
        if st is None or st["ramp"] <= 0.0:
            return self.gravity
        s = _smooth((t - st["t0"]) / st["ramp"])
        return st["g_from"] + s * (st["g_to"] - st["g_from"])

    _stage_ctx: dict | None = None
    _side_budget: np.ndarray | None = None
    _weight_key: tuple | None = None

    def _internal_force(self) -> None:
        """Geometry at the current x, bulk viscosity, averaged pressure, and f = f_ext - f_int."""
        opts = self.options
        bad = _kin.cell_geometry(self.x, self.cells, self.axisymmetric, self.depth, self.area,
                                 self.volume, self.altitude, self.centroid)
        # a cell inverted at the mid-step configuration counts too
        self._bad_cell = bad if bad >= 0 else getattr(self, "_mid_bad", -1)
        self._mid_bad = -1
        stress = self.model.carried_stress(self.state)
        mean = self._mean_own
        _kin.mean_stress(stress, mean)
        b1, b2 = opts.bulk_viscosity
        self._wave = np.asarray(self.model.wave_speed(self.state), dtype=float)
        if b1 or b2:
            # a cell of zero volume stops the run at the time-step check below
            rho = self.cell_mass / np.where(self.volume > 0.0, self.volume, np.inf)
            self.q = bulk_viscosity(rho, self.altitude, self._wave, self._theta, b1, b2)
            mean = mean - self.q
        if self._darcy is not None:
            # the total stress sigma' - p I: the pore air's gauge pressure, a cell mean of
            # the nodal field (the transpose of the source's map, pore_air module)
            self._update_pore_air()
            p_cell = np.zeros(len(self.cells))
            _kin.nodes_to_cell_mean(self.cells, self.p_air, p_cell)
            mean = mean - p_cell
        mean = self._volumetric.mean(self.volume, mean, self._mean)
        f = self.f
        f[:] = 0.0
        for ld, facets in zip(self.loads, self._load_facets, strict=True):
            _forces.add_pressure(self.x, facets, ld.at(self.t), self.axisymmetric, self.depth, f)
        _forces.subtract_internal_force(self.x, self.cells, stress, np.ascontiguousarray(mean),
                                        self.axisymmetric, self.depth, f)
        self.dmesh.sum_shared(f)
        self._combine_pairs(f)
        # after the sum: the nodal masses are already totals on every copy of a shared node
        g = self._gravity_at(self.t)
        key = (id(self.mass), float(g[0]), float(g[1]))
        if self._weight_key != key:
            self._weight = self.mass[:, None] * g
            self._weight_key = key
        f += self._weight
        sw = self.side_walls
        if sw is not None and not self.axisymmetric:
            budget = np.zeros(len(f))
            side_friction_forces(self.cells, stress, self.volume, 2.0 * sw.mu / sw.spacing,
                                 budget)
            self.dmesh.sum_shared(budget)
            self._side_budget = budget

    def _update_pore_air(self) -> None:
        """The pore air's pressure at this step (collective); the conductance is renewed every
        ``PoreAir.every`` steps."""
        t0 = time.perf_counter()
        refresh = (self._p_air_step is None
                   or self.step - self._p_air_step >= self.pore_air.every)
        live = [w for w in self.walls if w.active(self.t)]
        # the cells' volumes per unit depth (per radian about the axis): the pore_air weights
        per = 2.0 * np.pi if self.axisymmetric else self.depth
        p = self._darcy.solve(self.x, self.cells, self.state.void_ratio, self._theta, live,
                              self.h_median / 3.0, refresh=refresh, volume=self.volume / per)
        if not np.all(np.isfinite(p)):
            raise self._error("the pore air's pressure could not be solved for: a region of "
                              "the material is sealed from the atmosphere",
                              cause="pore air")
        self.p_air = p
        if refresh:
            self._p_air_step = self.step
        self.timings["pore air"] += time.perf_counter() - t0

    def _stable_dt(self) -> float:
        opts = self.options
        status = 0.0
        if self._bad_cell >= 0:
            status = -1.0
        if not np.all(np.isfinite(self.f)):
            status = -2.0
        if opts.dt is not None:
            dt_local, self._dt_cell = float(opts.dt), -1
            self._dt_nu = 0.0
        else:
            b1, b2 = opts.bulk_viscosity
            eta = (effective_viscosity(self.model, self.state) if opts.viscous_step
                   else None)
            nu = None
            if eta is not None:
                with np.errstate(divide="ignore", invalid="ignore"):
                    nu = np.where(self.volume > 0, eta * self.volume / self.cell_mass, 0.0)
            dt_local, self._dt_cell = stable_time_step(self.altitude, self._wave, self._theta,
                                                       b1, b2, nu)
            # the controlling cell's kinematic viscosity, to name the limit if the step collapses
            self._dt_nu = float(nu[self._dt_cell]) if nu is not None and self._dt_cell >= 0 \
                else 0.0
            dt_local *= opts.safety
            if opts.distortion is not None and self.n_cells:
                t_def, e_def = _kin.distortion_time(self.v, self.cells, self.altitude)
                if opts.distortion * t_def < dt_local:
                    dt_local, self._dt_cell = opts.distortion * t_def, int(e_def)
                    self._dt_nu = 0.0
            if self._darcy is not None and self.n_cells:
                # the pore air's drag is explicit in the step: stable while the step is below
                # the relaxation time rho_b k / mu_a of every cell (pore_air module)
                t_air = self.pore_air.relaxation_time(self.state.void_ratio, self.density())
                e_air = int(np.argmin(t_air))
                if opts.safety * t_air[e_air] < dt_local:
                    dt_local, self._dt_cell = opts.safety * float(t_air[e_air]), e_air
                    self._dt_nu = 0.0
        value = status if status < 0 else dt_local
        if self.comm.size > 1:
            value = self.dmesh.allreduce(value, "min")
        if value < 0:
            self._fail_geometry(status)
        if not math.isfinite(value):
            if self.total_mass() == 0.0:
                return np.inf
            raise self._error("no finite stable time step", cause="zero wave speed everywhere")
        if self.dt0 is not None and value < opts.dt_collapse * self.dt0:
            e = self._dt_cell
            where = None
            if e >= 0 and dt_local * (1 - 1e-12) <= value:
                where = self.centroid[e].tolist()
            nu_e = self._dt_nu if where else 0.0
            alt = self.altitude[e] if where else 0.0
            viscous = where and nu_e > 0.0 and nu_e / alt > self._wave[e]
            if viscous:
                cause = (f"the viscous limit of the rate-dependent material in a small cell "
                         f"(altitude {alt:.3g} m, kinematic viscosity {nu_e:.3g} m^2/s against "
                         f"a wave speed of {self._wave[e]:.3g} m/s; dp_mu_i with rate_measure = "
                         f"'plastic' has no such limit)")
            elif where:
                cause = (f"a cell being crushed or flattened (altitude {alt:.3g} m, wave speed "
                         f"{self._wave[e]:.3g} m/s)")
            else:
                cause = "a cell elsewhere being crushed or a wave speed running away"
            raise self._error(
                f"the stable time step collapsed to {value:.3g} s ({value / self.dt0:.2g} of the "
                f"first step)", where=where, cause=cause)
        return float(value)

    def _fail_geometry(self, status: float) -> None:
        if self._bad_cell >= 0:
            e = self._bad_cell
            pts = self.x[self.cells[e]].tolist()
            raise self._error(f"cell {int(self.cell_gid[e])} inverted (area "
                              f"{self.area[e]:.3g} m^2), vertices {pts}",
                              where=self.centroid[e].tolist(),
                              cause="too large a time step or mesh distortion; remesh earlier "
                              "or reduce SolverOptions.safety")
        if not np.all(np.isfinite(self.f)):
            node = first_nonfinite(self.f)
            cell = first_nonfinite(self.state.stress)
            where = (self.centroid[cell].tolist() if cell >= 0 else self.x[node].tolist())
            what = (f"non-finite stress in cell {int(self.cell_gid[cell])}" if cell >= 0
                    else f"non-finite force at node {int(self.dmesh.node_gid[node])}")
            raise self._error(what, where=where,
                              cause="an unstable step or a material update that diverged")
        raise self._error("another rank stopped the run (see its message)")

    def _error(self, message: str, where=None, cause: str = "") -> SolverError:
        path = self._write_failure_state()
        if where is not None:
            message += f" at {np.round(np.asarray(where, dtype=float), 6).tolist()}"
        return SolverError(message, step=self.step, time=self.t, where=where, cause=cause,
                           snapshot=path)

    def _advance(self, damping: float) -> None:
        clock = time.perf_counter
        timings = self.timings
        t0 = clock()
        dt = self.dt
        dt_avg = 0.5 * (self.dt_prev + dt)
        v = self.v
        free = self._free_mask() if damping > 0.0 else self._all_free
        _kin.explicit_velocity_update(v, self.f, self.inv_mass, dt_avg, float(damping), free)
        if self._side_budget is not None:
            apply_side_friction(v, self._side_budget, self.inv_mass, dt_avg)
        t_mid = self.t + 0.5 * dt
        # prescribed velocities, then rigid walls (twice: a node in a corner meets both)
        fixes = [(fx, nodes) for fx, nodes in zip(self.fixes, self._fix_nodes, strict=True)
                 if fx.active(self.t)]
        live = [w for w in self.walls if w.active(self.t)]
        impulses = np.zeros((len(fixes) + len(live), 2))
        contacts = np.zeros(len(live))
        for k, (fx, nodes) in enumerate(fixes):
            vx, vy = fx.values(t_mid)
            prescribe_velocity(v, nodes, -1.0 if vx is None else 1.0, 0.0 if vx is None else vx,
                               -1.0 if vy is None else 1.0, 0.0 if vy is None else vy,
                               self.mass, self.owned, impulses[k])
        if live:
            contacts[:] = enforce_walls(live, self.x, v, self.active, self.mass, self.owned, dt,
                                        self.t, self.h_median / 3.0, impulses[len(fixes):])
        if fixes or live:
            # one reduction for all; the reactions are formed when asked for
            totals = self.dmesh.allreduce(np.concatenate([impulses.ravel(), contacts]))
            self._impulses = ([fx.name for fx, _ in fixes] + [w.name for w in live],
                              [w.name for w in live], totals, dt_avg)
        for w in self.walls:
            w.advance(self.t, dt)
        t1 = clock()
        timings["velocity update and contact"] += t1 - t0
        # the mesh moves with the material (except along ALE-fixed directions)
        mv = v * self._mobile if self._mobile.min() < 1.0 else v
        x_mid = self.x + 0.5 * dt * mv
        self.x += dt * mv
        bad = _kin.velocity_gradient(x_mid, v, self.cells, self.axisymmetric, self.depth,
                                     self.D, self.W, self._vol_mid, self._trace)
        self._mid_bad = bad
        if bad >= 0:
            # a cell inverted within the step: its D is meaningless; the geometry check after
            # the step stops the run with the cell named
            self._model_error = None
            self.dt_prev = dt
            self.t += dt
            self.step += 1
            return
        D = self.D
        self._volumetric.average_dilatation(D, self._vol_mid, self._trace, self._theta)
        t2 = clock()
        timings["kinematics"] += t2 - t1
        self._model_error = None
        if self.n_cells:
            try:
                self.model.update(self.state, D, self.W, dt)
            except (FloatingPointError, RuntimeError, ValueError) as exc:
                self._model_error = exc
        timings["constitutive update"] += clock() - t2
        self.dt_prev = dt
        self.t += dt
        self.step += 1

    def _free_mask(self) -> np.ndarray:
        free = np.ones_like(self.v, dtype=bool)
        for fx, nodes in zip(self.fixes, self._fix_nodes, strict=True):
            if fx.active(self.t) and nodes.size:
                vx, vy = fx.values(self.t)
                if vx is not None:
                    free[nodes, 0] = False
                if vy is not None:
                    free[nodes, 1] = False
        return free

    def _model_failed(self) -> None:
        exc = self._model_error
        flag = 1 if exc is not None else 0
        if self.comm.size > 1:
            flag = self.dmesh.allreduce(flag, "max")
        if not flag:
            return
        if exc is None:
            raise self._error("another rank's material update failed (see its message)")
        where = None
        if isinstance(exc, PointError) and 0 <= exc.point < self.n_cells:
            where = self.centroid[exc.point].tolist()
        raise self._error(f"material update failed: {exc}", where=where,
                          cause="an unstable step, a cell in tension the model cannot carry, or "
                          "a strain increment beyond the model's range") from exc

    def advance(self, damping: float = 0.0) -> None:
        """One explicit step (see the module docstring)."""
        self._advance(damping)
        self._model_failed()
        t0 = time.perf_counter()
        air0 = self.timings["pore air"]
        self._internal_force()
        t1 = time.perf_counter()
        self.timings["internal forces"] += t1 - t0 - (self.timings["pore air"] - air0)
        opts = self.options
        if opts.dt is not None or self.step % max(1, opts.dt_every) == 0 or self._bad_cell >= 0:
            dt = self._stable_dt()
        else:
            dt = self.dt
        self.dt = dt
        self.timings["time step"] += time.perf_counter() - t1
        if (self.sinks or opts.dilute_void_ratio) and self.step % max(1, opts.sink_every) == 0:
            self._apply_sinks()
        if self.step % max(1, opts.snapshot_every) == 0:
            self._take_snapshot()
        self._cell_steps += self.n_cells

    # ------------------------------------------------------------------ outlets
    def _apply_sinks(self) -> None:
        remove = np.zeros(self.n_cells, dtype=bool)
        for s in self.sinks:
            if self.t >= s.start:
                remove |= s.crossed(self.centroid)
        dilute = np.zeros(self.n_cells, dtype=bool)
        if self.options.dilute_void_ratio is not None:
            dilute = ~remove & (self.state.void_ratio > self.options.dilute_void_ratio)
        counts = self.dmesh.allreduce(np.array([remove.sum(), dilute.sum()], dtype=float))
        if counts.sum() == 0:
            return
        booked = self.dmesh.allreduce(np.array([self.cell_mass[remove].sum(),
                                                self.cell_mass[dilute].sum()]))
        self.discharged += float(booked[0])
        self.dilute += float(booked[1])
        self.remove_cells(remove | dilute)

    def remove_cells(self, mask: np.ndarray) -> None:
        """Delete the cells ``mask`` (local, bool) from the computation (collective)."""
        keep = ~np.asarray(mask, dtype=bool)
        self.cells = self.cells[keep]
        self.cell_gid = self.cell_gid[keep]
        self.dolfinx_cell = self.dolfinx_cell[keep]
        self.cell_mass = self.cell_mass[keep]
        self.state = self.state.take(keep)
        self._localize_volumetric()
        theta = self._theta[keep]
        self._alloc(len(self.cells))
        self._theta[:] = theta
        self._update_mass()
        self._internal_force()

    # ------------------------------------------------------------------ stages
    def steps(self, stage: Stage) -> Iterator[Solver]:
        """Run ``stage`` step by step, yielding the solver after every step (a generator)."""
        names = set(stage.release)
        if names:
            known = {w.name for w in self.walls} | {f.name for f in self.fixes}
            unknown = names - known
            if unknown:
                raise KeyError(f"Stage {stage.name!r}: nothing named {sorted(unknown)} to "
                               f"release; walls and fixes: {sorted(known)}")
            for w in self.walls:
                if w.name in names:
                    w.open_at = self.t
            for fx in self.fixes:
                if fx.name in names:
                    fx.release_at = self.t
        g_to = self.gravity if stage.gravity is None else np.asarray(stage.gravity, float)
        self._stage_ctx = {"t0": self.t, "ramp": float(stage.gravity_ramp),
                           "g_from": self._gravity_at(self.t).copy(), "g_to": g_to}
        if stage.gravity_ramp <= 0.0:
            self.gravity = g_to
            self._stage_ctx["ramp"] = 0.0
        self._internal_force()
        t_end = self.t + stage.duration
        ke_peak = 0.0
        n = 0
        self.stage_name = stage.name
        t_wall = time.perf_counter()
        try:
            while self.t < t_end * (1 - 1e-12) and (stage.max_steps is None
                                                    or n < stage.max_steps):
                if self.t + self.dt > t_end:
                    self.dt = t_end - self.t
                self.advance(stage.damping)
                n += 1
                record = self.step % max(1, self.options.record_every) == 0
                if record or stage.stop is not None and n % 10 == 0:
                    ke = self.kinetic_energy()
                    ke_peak = max(ke_peak, ke)
                    if record:
                        self._record(ke)
                    t_stage = self.t - self._stage_ctx["t0"]
                    if stage.stop is not None and stage.stop.reached(ke, ke_peak, t_stage):
                        yield self
                        break
                self._progress()
                yield self
        finally:
            self._wall_clock += time.perf_counter() - t_wall
            if self._stage_ctx["ramp"] > 0.0 and self.t >= self._stage_ctx["t0"] + \
                    self._stage_ctx["ramp"]:
                self.gravity = g_to
                self._stage_ctx = None
            elif self._stage_ctx["ramp"] <= 0.0:
                self._stage_ctx = None

    def run(self, stage: Stage, hooks: Iterable[Callable[[Solver], None]] = ()) -> Solver:
        """Run ``stage`` to its end (or its stop rule), calling every hook after each step."""
        hooks = list(hooks)
        for _ in self.steps(stage):
            for h in hooks:
                h(self)
        return self

    def _record(self, ke: float) -> None:
        row = {"step": self.step, "time_s": self.t, "dt_s": self.dt, "kinetic_energy_J": ke,
               "discharged_kg": self.discharged}
        for name, r in self.reactions.items():
            row[f"{name}_fx_N"] = float(r[0])
            row[f"{name}_fy_N"] = float(r[1])
        self.history.append(row)

    def _progress(self) -> None:
        every = self.options.progress_every_s
        if not every:
            return
        now = time.perf_counter()
        if now - self._last_progress < every:
            return
        self._last_progress = now
        if self.comm.rank == 0:
            print(f"[{getattr(self, 'stage_name', '')}] step {self.step} t = {self.t:.5g} s "
                  f"dt = {self.dt:.3g} s cells = {self.n_cells} discharged = "
                  f"{self.discharged:.4g} kg", file=sys.stderr, flush=True)

    @property
    def wall_clock(self) -> float:
        """Wall-clock seconds spent in stages so far, hooks included (this rank)."""
        return self._wall_clock

    @property
    def cell_steps(self) -> int:
        """Cell-steps advanced in stages so far (this rank)."""
        return self._cell_steps

    def cost_per_cell_step(self) -> float:
        """Wall-clock seconds per cell and step spent in stages so far (this rank)."""
        return self._wall_clock / max(self._cell_steps, 1)

    # ------------------------------------------------------------------ snapshots
    def snapshot(self) -> Snapshot:
        """A copy of the current state (this rank)."""
        return Snapshot(
            step=self.step, t=self.t, x=self.x.copy(), v=self.v.copy(),
            state=self.state.copy(), dt=self.dt, dt_prev=self.dt_prev,
            discharged=self.discharged, cells=self.cells.copy(),
            cell_gid=self.cell_gid.copy(), cell_mass=self.cell_mass.copy(),
            walls=tuple(w.state() for w in self.walls), dmesh=self.dmesh,
            patch=self.patch_ids(self.cell_gid), dilute=self.dilute)

    @property
    def last_good(self) -> Snapshot | None:
        """The snapshot kept every ``SolverOptions.snapshot_every`` steps (and after each set-up
        on a mesh): what a failure writes to ``failure_path``."""
        return self._last_good

    @property
    def older_good(self) -> Snapshot | None:
        """A snapshot at least ``SolverOptions.snapshot_every`` steps older than
        :attr:`last_good` (None until there is one): where a recovery goes back to when the
        run failed again at the same place, since a remesh takes a new last good state every
        few dozen steps and a failure that builds up over more is then met again."""
        hist = self._snapshots
        if hist and self._last_good is not None and \
                self._last_good.step - hist[0].step >= max(1, self.options.snapshot_every):
            return hist[0]
        return None

    def keep_older(self, snap: Snapshot) -> None:
        """Keep ``snap`` (a state before this solver's start) as the older snapshot, for a
        solver that continues a failed one."""
        self._snapshots.insert(0, snap)

    def _take_snapshot(self) -> None:
        snap = self.snapshot()
        hist = self._snapshots
        hist.append(snap)
        keep = max(1, self.options.snapshot_every)
        old = [i for i, h in enumerate(hist) if snap.step - h.step >= keep]
        if old:  # the newest one old enough, and everything after it
            del hist[:old[-1]]
        self._last_good = snap

    def _write_failure_state(self) -> str | None:
        path = self.options.failure_path
        if path is None or self._last_good is None:
            return None
        from .checkpoint import save_snapshot

        try:
            save_snapshot(self, self._last_good, path)
        except Exception as exc:  # never hide the original failure
            print(f"could not write the last good state: {exc}", file=sys.stderr)
            return None
        return str(path)
