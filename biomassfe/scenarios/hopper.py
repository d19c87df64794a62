"""Hopper and silo discharge (thesis sec. 2.5, chapters 3, 4 and 6) as a scenario.

What a run does:

1. **Charge.** The rig (:func:`meshes.hopper`: a wedge of half angle mu with a bin, or a flat
   silo at mu = 90 deg) is filled flat to ``fill_height`` above the hopper tip, or with
   ``fill_mass`` kg, at a uniform charging density (``initial_density``, ``initial_void_ratio``
   or the relative packing ``initial_packing`` xi = (e - e_d0)/(e_c0 - e_d0) of sec. 4.3.1;
   default xi = 0.5, the "relatively loose" e = (e_d0 + e_c0)/2 of sec. 6.4.2). A plane-strain
   slice of the rig's depth ``axial_length`` is modelled, by default its right half with a
   symmetry line (sec. 2.5.1, 3.2.3).
2. **Settle** under gravity with the outlet closed, with local damping, until the material's
   root-mean-square speed is below ``settle_speed``: from a geostatic stress (vertical
   stress from the weight above, K0 = 1 - sin phi; the default, which only shortens the
   settling) or from zero stress with gravity ramped on (sec. 2.5.1: "gravity applied ... until
   the internal stress reaches equilibrium"). ``docs/hopper.md`` shows that q_m does not
   depend on which.
3. **Open** the outlet: remove the gate (``opening = "gate"``, sec. 2.5.1), or slide the
   hopper plates along their own lines from closed to the outlet width W over
   ``opening_time`` (``opening = "slide"``, sec. 3.2.3).
4. **Discharge**: material that has passed the outlet is removed a little below it and its
   mass booked (the scale of the rig); the mesh is remeshed when cells distort. The run stops
   at ``discharge_time``, when the outlet has arched (the rate over ``arching_window`` below a
   tenth of the Eq. 4.5 throughput with material over the outlet, sec. 3.3.2), when less than
   ``stop_when_empty`` of the charge is left, or when the flow has stopped with the outlet
   clear (a silo's residual heap).

What it measures (sampled every ``record_every`` s): the cumulative mass that has crossed the
outlet plane m_t(t) (the thesis integrates the flux through the outlet, sec. 2.5.1); the
outlet's density, vertical velocity and flux profiles (Fig. 2.11b); the total speed at the
wall and on the centre line at 20 heights of the hopper part for the mass flow index
MFI = v_w / v_c (sec. 4.3.1); the kinetic energy. :meth:`HopperDischarge.summary` turns them
into q_m over the automatically found steady window, the arching verdict, the representative
MFI, the heap angle of a silo, and for moist sets the effective solid flux (Eqs. 6.3-6.4).

Masses are for the whole rig: the model's slice has the rig's depth L, times 2 for a half
model.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

import meshes
from meshes import GeometryError, Wall

from .config import Scenario, ScenarioError
from .experiment import Experiment, Recorder

G = 9.81
#: heights of the MFI sampling in the hopper part (sec. 4.3.1)
MFI_HEIGHTS = 20
#: the gate and the sink: material is removed this many outlet cells below the outlet plane
SINK_CELLS = 1.5
#: a sliding opening starts from this fraction of the outlet cell size (a closed hopper cannot
#: be meshed: its tip would be a zero-width point)
SLIDE_START = 0.25

_GEOMETRY_KEYS = {"half_angle_deg": "half_angle_deg", "outlet_width": "outlet_width",
                  "bin_width": "bin_width", "wall_length": "wall_length",
                  "bin_height": "bin_height", "fill_height": "fill_height",
                  "fill_mass": "fill_mass", "axial_length": "axial_length", "h": "cell_size",
                  "refine_outlet": "outlet_refinement", "bulk_density": "initial_density"}


@dataclass(kw_only=True)
class Samples(Recorder):
    """What the discharge recorder keeps (numpy-able lists; times from the opening)."""

    t: list = field(default_factory=list)
    m_out: list = field(default_factory=list)       # kg through the outlet plane (rig)
    m_sink: list = field(default_factory=list)      # kg removed at the sink (rig)
    m_inside: list = field(default_factory=list)    # kg still in the model (rig)
    m_dilute: list = field(default_factory=list)    # kg removed as too dilute (rig)
    kinetic_energy: list = field(default_factory=list)  # J (rig)
    outlet_density: list = field(default_factory=list)  # (n_x,) kg/m3
    outlet_vy: list = field(default_factory=list)       # (n_x,) m/s
    v_wall: list = field(default_factory=list)          # (n_z,) m/s
    v_centre: list = field(default_factory=list)        # (n_z,) m/s



class HopperDischarge(Experiment):
    """One hopper or silo discharge, built from a validated :class:`Scenario`.

    Construction checks everything that can be checked without running (material, charging
    density, geometry); :meth:`make_solver` builds the solver, :meth:`phases` lists the stages.
    """

    kind = "hopper"
    # The hopper runs with the numerics of every rig (Experiment): remeshes keep the mass cell
    # by cell and a loose charge's points stop at the densest state. Until 2026-12-24 it kept
    # one mass factor over the sample and no limit: the dense charge of the packing study
    # (300 kg/m3, below e_d0, so without the limit) failed at 2.95 s, its cells ratcheted to
    # a void ratio of zero by the local remap's old cap (10 % over the densest old cell per
    # remesh). That cap is gone (no new cell denser than the densest old cell:
    # biomassfe.fem.kernels.transfer._LocalRemap.cap); docs/hopper.md, "Numerics".

    def __init__(self, sc: Scenario):
        super().__init__(sc)
        src = sc.source or None
        g = self.g
        self.factor = 2.0 if g.half else 1.0  # model slice -> rig
        self.W = g.outlet_width
        h_out = g.cell_size * g.outlet_refinement
        self.h_out = h_out
        w_mesh = self.W
        if g.opening == "slide":
            w_mesh = min(self.W, SLIDE_START * h_out)
        try:
            self.mesh = meshes.hopper(
                g.half_angle_deg, w_mesh, bin_width=g.bin_width, wall_length=g.wall_length,
                bin_height=g.bin_height, fill_height=g.fill_height, fill_mass=g.fill_mass,
                bulk_density=self.rho0, axial_length=g.axial_length, h=g.cell_size,
                refine_outlet=g.outlet_refinement,
                refine_radius=max(2.0 * self.W, 5.0 * g.cell_size), half=g.half)
        except GeometryError as exc:
            raise ScenarioError(f"hopper.{_GEOMETRY_KEYS.get(exc.argument, exc.argument)}",
                                exc.value, exc.allowed, src) from None
        p = self.mesh.params
        mu = g.half_angle_deg
        self.mu = mu
        self.tan_mu = math.inf if mu == 90.0 else math.tan(math.radians(mu))
        #: final outlet plane height above the tip, bin bottom, fill height
        self.y_outlet = 0.5 * self.W / self.tan_mu if mu < 90.0 else p["outlet_height"]
        self.y_start = p["outlet_height"]
        self.y_bin = p["bin_bottom"]
        self.fill_height = p["fill_height"]
        self.y_sink = min(self.y_outlet, self.y_start) - SINK_CELLS * h_out
        if g.opening == "slide" and g.outlet_refinement < 1.0:
            # refine where the plates will open to, not the closed tip the mesh starts from
            # (the mesh is made again with it: the same boundary, the cells graded to it)
            x0 = 0.0 if g.half else -0.5 * self.W
            self.mesh = meshes.remesh(self.mesh, refine=(meshes.Refinement.along(
                (x0, self.y_outlet), (0.5 * self.W, self.y_outlet), h_out,
                max(2.0 * self.W, 5.0 * g.cell_size)),))
        self.charge_kg = self.factor * self.rho0 * g.axial_length * p["area"]
        self.reference = self.reference_rate()
        self.samples = Samples()
        self.t_open: float | None = None
        self._n_x = int(max(3, min(10, round(0.5 * self.W / (0.5 * h_out)))))
        self._z_edges = np.linspace(0.0, 1.0, MFI_HEIGHTS + 1)

    # ------------------------------------------------------------------ references
    def reference_rate(self) -> float | None:
        """The throughput of Eq. 4.5 for this rig and material (kg/s, whole rig), or None where
        it does not apply (no friction angle, W or L within 2.5 d50, a flat silo)."""
        from .design import throughput

        mat = self.material
        if mat.friction_deg is None or self.mu >= 90.0:
            return None
        try:
            return float(throughput(self.W, L=self.g.axial_length, mu_deg=self.mu,
                                    phi_c_deg=mat.friction_deg, rho_p=mat.particle_density,
                                    d50=mat.d50))
        except ValueError:
            return None

    def arching_reference(self) -> float:
        """The flowing rate against which 'arched' is judged (kg/s): Eq. 4.5 where it applies,
        else the plane Beverloo-type scale rho_b sqrt(g) W^1.5 L."""
        if self.reference is not None:
            return self.reference
        return self.rho0 * math.sqrt(G) * self.W ** 1.5 * self.g.axial_length

    # ------------------------------------------------------------------ the solver
    def initial_stress(self):
        """Geostatic stress of the flat fill at the charging density (tension positive)."""
        phi = self.material.friction_deg or 30.0
        k0 = 1.0 - math.sin(math.radians(phi))
        rho, top = self.rho0, self.fill_height

        def stress(c):
            sv = rho * G * np.maximum(top - c[:, 1], 0.0) + 10.0
            s = np.zeros((len(c), 3, 3))
            s[:, 0, 0], s[:, 1, 1], s[:, 2, 2] = -k0 * sv, -sv, -k0 * sv
            return s

        return stress

    def walls(self, t_open: float | None = None):
        """Rigid walls and fixes (the gate open from ``t_open`` on, if given)."""
        from biomassfe.solver import Fix, RigidWall

        g = self.g
        mw = self.mesh.walls
        no_slip = g.wall_contact == "no_slip"
        phi = 0.0 if no_slip else g.wall_friction_deg
        sides = ["right"] + ([] if g.half else ["left"])
        walls = []
        slide = g.opening == "slide"
        for side in sides:
            velocity = self._slide_velocity(side) if slide else (0.0, 0.0)
            walls.append(RigidWall(segment=mw[f"wall_{side}"], name=f"wall_{side}",
                                   friction_deg=phi, no_slip=no_slip, velocity=velocity, t0=0.0))
            if f"bin_{side}" in mw:
                walls.append(RigidWall(segment=mw[f"bin_{side}"], name=f"bin_{side}",
                                       friction_deg=phi, no_slip=no_slip))
        walls.append(RigidWall(segment=mw["gate"], name="gate", open_at=t_open))
        fixes = []
        if g.half:
            top = self.mesh.params["bin_top"] + 1.0
            # nodes that reach the symmetry line from the free surface stay on its side too
            walls.append(RigidWall(segment=Wall((0.0, top), (0.0, self.y_sink - 1.0)),
                                   name="symmetry_wall"))
            fixes.append(Fix(tags=("symmetry",), x=0.0, name="symmetry"))
        return walls, fixes

    def _slide_velocity(self, side: str):
        """A plate sliding along its own line (up and out) from the meshed start width to W
        over ``opening_time``, starting when the gate opens."""
        w0 = self.mesh.params["outlet_width"]
        travel = 0.5 * (self.W - w0) / math.sin(math.radians(self.mu))
        if travel <= 0.0:
            return (0.0, 0.0)
        sx = math.sin(math.radians(self.mu)) * (1.0 if side == "right" else -1.0)
        sy = math.cos(math.radians(self.mu))
        duration = max(self.g.opening_time, 1e-9)
        speed = travel / duration
        owner = self

        def velocity(t):
            t0 = owner.t_open
            if t0 is None or t < t0 or t > t0 + duration:
                return (0.0, 0.0)
            return (speed * sx, speed * sy)

        return velocity

    def solver_kwargs(self, failure_path=None) -> dict:
        """The Solver's walls, fixes, sinks and options (the gate open from ``t_open`` on once
        the discharge has started: a restart rebuilds them)."""
        from biomassfe.solver import SinkLine
        from biomassfe.solver.explicit import SolverOptions
        from biomassfe.solver.walls import SideWalls

        walls, fixes = self.walls(self.t_open)
        side = None
        if self.g.side_wall_friction_deg > 0.0:
            side = SideWalls(self.g.side_wall_friction_deg, self.g.axial_length)
        opts = SolverOptions(safety=self.run_opts.time_step_safety, depth=self.g.axial_length,
                             distortion=self.run_opts.step_distortion,
                             # below a third of the charging density: not a continuum any more
                             dilute_void_ratio=3.0 * (1.0 + self.e0) - 1.0,
                             failure_path=None if failure_path is None else str(failure_path),
                             record_every=10 ** 9)
        return {"walls": walls, "fixes": fixes, "sinks": [SinkLine((0.0, self.y_sink))],
                "options": opts, "side_walls": side, "pore_air": self.pore_air}

    def make_solver(self, failure_path=None, comm=None):
        from biomassfe.solver import Solver

        unstressed = self.run_opts.settle_start == "unstressed"
        stress = 0.0 if unstressed else self.initial_stress()
        gravity = (0.0, 0.0) if unstressed else (0.0, -G)
        return Solver(self.mesh, self.material.model, stress=stress, void_ratio=self.e0,
                      gravity=gravity, comm=comm, **self.solver_kwargs(failure_path))

    def phases(self):
        """``[(name, Stage)]``: settle, then discharge (the gate released)."""
        from biomassfe.solver import KineticEnergyStop, Stage

        r = self.run_opts
        unstressed = r.settle_start == "unstressed"
        ramp = 0.2 if unstressed else 0.0
        # settled: rms speed below settle_speed, i.e. KE below M v^2 / 2 (M of the slice)
        m_slice = self.charge_kg / (self.factor * 1.0)
        settle = Stage(name="settle", duration=r.settle_time, damping=r.settle_damping,
                       gravity=(0.0, -G), gravity_ramp=ramp,
                       stop=KineticEnergyStop(0.0, min_time=max(0.1, 1.5 * ramp),
                                              floor=0.5 * m_slice * r.settle_speed ** 2))
        discharge = Stage(name="discharge", duration=r.discharge_time, release=("gate",))
        return [("settle", settle), ("discharge", discharge)]

    def on_phase(self, name: str, solver) -> None:
        """Called when a phase starts; the discharge's start opens the outlet."""
        if name == "discharge":
            self.t_open = solver.t
            self._m0 = self.factor * solver.total_mass()

    @property
    def main_t0(self) -> float | None:
        """When the measured phase (the discharge) began; sample times count from it."""
        return self.t_open

    @property
    def mirror(self) -> bool:
        """Pictures mirror the half model."""
        return bool(self.g.half)

    def state(self) -> dict:
        """What a checkpoint keeps of the experiment (beside the solver's state)."""
        return {"t_open": self.t_open, "m0": getattr(self, "_m0", None)}

    def restore(self, data: dict) -> None:
        self.t_open = data.get("t_open")
        if data.get("m0") is not None:
            self._m0 = data["m0"]

    # ------------------------------------------------------------------ sampling
    def sample(self, solver) -> None:
        """Record one row of :class:`Samples` (collective)."""
        s = self.samples
        t = solver.t - self.t_open
        f = self.factor
        c = solver.centroid
        below = c[:, 1] < self.y_outlet
        local = np.array([float(solver.cell_mass[below].sum()), float(solver.cell_mass.sum())])
        prof = self._outlet_points(solver, c)
        vw, vc = self._speeds(solver)
        red = solver.dmesh.allreduce(np.concatenate([local, prof.ravel(), vw.ravel(),
                                                     vc.ravel()]))
        m_below, m_in = red[0], red[1]
        prof = red[2:2 + 3 * self._n_x].reshape(3, self._n_x)
        nz = MFI_HEIGHTS
        vw = red[2 + 3 * self._n_x:2 + 3 * self._n_x + 2 * nz].reshape(2, nz)
        vc = red[2 + 3 * self._n_x + 2 * nz:].reshape(2, nz)
        with np.errstate(invalid="ignore", divide="ignore"):
            dens = np.where(prof[0] > 0, prof[1] / prof[0], np.nan)
            vyb = np.where(prof[0] > 0, prof[2] / prof[0], np.nan)
            v_w = np.where(vw[0] > 0, vw[1] / vw[0], np.nan)
            v_c = np.where(vc[0] > 0, vc[1] / vc[0], np.nan)
        s.t.append(t)
        s.m_sink.append(f * solver.discharged)
        s.m_out.append(f * (solver.discharged + m_below))
        s.m_inside.append(f * m_in)
        s.m_dilute.append(f * solver.dilute)
        s.kinetic_energy.append(f * solver.kinetic_energy())
        s.outlet_density.append(dens)
        s.outlet_vy.append(vyb)
        s.v_wall.append(v_w)
        s.v_centre.append(v_c)

    def _outlet_points(self, solver, centroid) -> np.ndarray:
        """Per outlet bin: (cells containing the bin's point on the outlet line, sum of their
        bulk densities, sum of the vertical velocity interpolated there), this rank's part.

        The profile is sampled at points (the bin centres on the outlet line, both sides for a
        full model), each in the cell that contains it: a point in no cell has no material
        over it at that instant. (Sampling the cells whose centroids fall in a band instead
        leaves a bin narrower than the cells without a centroid at most instants, which read
        as no material and lowered the flux by about a factor of three.)"""
        xs = self._x_bins()
        k = np.arange(self._n_x)
        if not self.g.half:
            xs, k = np.concatenate([xs, -xs]), np.concatenate([k, k])
        prof = np.zeros((3, self._n_x))
        near = np.flatnonzero(np.abs(centroid[:, 1] - self.y_outlet) <= 2.0 * self.h_out)
        if near.size == 0:
            return prof
        tri = solver.cells[near]
        a, b, cc = (solver.x[tri[:, i]][:, None, :] for i in range(3))  # (m, 1, 2)
        p = np.stack([xs, np.full_like(xs, self.y_outlet)], axis=1)[None, :, :]  # (1, n, 2)

        def cross(u, w):
            return u[..., 0] * w[..., 1] - u[..., 1] * w[..., 0]

        d = cross(b - a, cc - a)  # (m, 1)
        with np.errstate(invalid="ignore", divide="ignore"):
            l1 = cross(b - p, cc - p) / d
            l2 = cross(cc - p, a - p) / d
        l3 = 1.0 - l1 - l2
        tol = -1e-9
        inside = (l1 >= tol) & (l2 >= tol) & (l3 >= tol) & (d != 0.0)  # (m, n)
        ci, pj = np.nonzero(inside)
        if ci.size == 0:
            return prof
        vy = (l1[ci, pj] * solver.v[tri[ci, 0], 1] + l2[ci, pj] * solver.v[tri[ci, 1], 1]
              + l3[ci, pj] * solver.v[tri[ci, 2], 1])
        rho = solver.density()[near[ci]]
        np.add.at(prof[0], k[pj], 1.0)
        np.add.at(prof[1], k[pj], rho)
        np.add.at(prof[2], k[pj], vy)
        return prof

    def _speeds(self, solver) -> tuple[np.ndarray, np.ndarray]:
        """(count, sum of speed) per height bin at the wall and on the centre line (this
        rank's owned active nodes), the hopper part only."""
        nz = MFI_HEIGHTS
        out_w, out_c = np.zeros((2, nz)), np.zeros((2, nz))
        if self.y_bin <= self.y_outlet:
            return out_w, out_c
        sel = solver.active & solver.owned
        x, v = solver.x[sel], solver.v[sel]
        z = (x[:, 1] - self.y_outlet) / (self.y_bin - self.y_outlet)
        inside = (z >= 0.0) & (z < 1.0)
        band = 0.5 * self.g.cell_size
        speed = np.hypot(v[:, 0], v[:, 1])
        iz = np.clip((z * nz).astype(int), 0, nz - 1)
        ax = np.abs(x[:, 0])
        centre = inside & (ax <= band)
        # distance to the wall line |x| = W/2 + (y - y_outlet) tan(mu), inward
        d_wall = (0.5 * self.W + (x[:, 1] - self.y_outlet) * self.tan_mu - ax) / math.sqrt(
            1.0 + self.tan_mu ** 2)
        wall = inside & (d_wall <= band)
        for mask, out in ((wall, out_w), (centre, out_c)):
            np.add.at(out[0], iz[mask], 1.0)
            np.add.at(out[1], iz[mask], speed[mask])
        return out_w, out_c

    # ------------------------------------------------------------------ stop rules
    def should_stop(self, solver) -> str | None:
        """A reason to end the discharge now, or None (collective: every rank decides the
        same from reduced samples).

        * ``"empty"``: less than ``stop_when_empty`` of the charge is left;
        * ``"arching"``: over ``arching_window`` the rate fell below a tenth of the flowing
          reference while material still covers the outlet (sec. 3.3.2);
        * ``"stopped"``: the flow has stopped with the outlet clear (a silo's residual heap
          on its floor, sec. 3.3.1);
        * ``"flowing"``: with ``stop_when_decided``, still flowing ``decide_after`` seconds
          after the opening (a hopper may flow for a while and then arch).
        """
        from .metrics import flow_has_stopped

        s, r = self.samples, self.run_opts
        if len(s.t) < 3:
            return None
        t = np.asarray(s.t)
        m = np.asarray(s.m_out)
        left = s.m_inside[-1]
        if r.stop_when_empty > 0.0 and left < r.stop_when_empty * self._m0:
            return "empty"
        w = r.arching_window
        if t[-1] < 1.5 * w:
            return None
        ref = self.arching_reference()
        # stopped: the mass rose by less than a tenth of the flowing reference over the last
        # window; slow: that, or the rate fitted over the window (the verdict's measure in
        # :meth:`summary`) is that low. A slow but not stopped flow is decaying: it is not
        # called flowing, and it is not judged (arched or run down) until it has stopped, since
        # material still trickling over the outlet (a silo running down to its heap) does not
        # tell an arch from a clearing outlet
        stopped = flow_has_stopped(t, m, window=w, rate=ref / 10.0)
        slow = stopped or self._last_window(t, m, w).q < ref / 10.0
        if stopped and (r.stop_on_arching or r.stop_when_stopped):
            covered = self.outlet_covered(solver)
            if covered and r.stop_on_arching:
                return "arching"
            if not covered and r.stop_when_stopped:
                return "stopped"
        if r.stop_when_decided and t[-1] >= r.decide_after and not slow:
            return "flowing"
        return None

    def outlet_covered(self, solver) -> bool:
        """Material lies over the outlet: a cell above the outlet's plane (its centroid) that
        reaches over the middle half of the outlet. An arch spans the outlet, so it covers its
        middle, and may stand well above it; a silo's residual heap leaves that column clear,
        though its toe may reach over the outlet's edge (at 10 mm cells the flat silo's heaps
        came to rest with their toes 8 mm inside it, trickling on at a few tens of g/s: not an
        arch). A cell counts by its extent, not its centroid, since a coarse cell over a
        narrow outlet may hold its centroid beyond the middle. Collective."""
        c = solver.centroid
        xs = solver.x[solver.cells][:, :, 0]
        quarter = 0.25 * self.W
        reaches = (xs.min(axis=1) < quarter) & (xs.max(axis=1) > -quarter)
        over = reaches & (c[:, 1] >= self.y_outlet)
        return bool(solver.dmesh.allreduce(int(over.sum())) > 0)

    # ------------------------------------------------------------------ results
    def summary(self, solver, stop_reason: str) -> tuple[dict, dict]:
        """``(summary, extras)``: the numbers of ``summary.json`` and the arrays behind the
        plots."""
        from . import metrics

        s = self.samples.arrays()
        t, m = s["t"], s["m_out"]
        ref = self.reference
        arch_ref = self.arching_reference()
        w = self.run_opts.arching_window
        final = self._last_window(t, m, w)
        # arched: at the end the rate is below a tenth of the flowing reference with material
        # over the outlet (sec. 3.3.2), whether it never flowed or flowed and then stopped
        arching = stop_reason == "arching" or bool(
            stop_reason not in ("empty", "stopped", "flowing") and t[-1] >= 1.5 * w
            and metrics.is_arching(final.q, arch_ref) and self.outlet_covered(solver))
        if arching:
            win = final  # the thesis's "almost zero" rate
        elif stop_reason == "stopped" and np.count_nonzero(t <= t[-1] - w) >= 5:
            # a silo that has run down to its residual heap: the rate while it flowed
            sel = t <= t[-1] - w
            win = metrics.steady_window(t[sel], m[sel])
        else:
            win = metrics.steady_window(t, m)
        if win.q < 0.0:  # a flat record: the fit's round-off, not a negative flow
            win = dataclasses.replace(win, q=0.0)
        out = {
            "q_m_kg_s": win.q,
            "q_m_final_kg_s": final.q,
            "q_m_window_s": [win.t0, win.t1],
            "q_m_std_kg_s": win.q_std,
            "arching": arching,
            "arching_reference_kg_s": arch_ref,
            "eq_4_5_kg_s": ref,
            "q_m_over_eq_4_5": None if ref is None else win.q / ref,
            "stop_reason": stop_reason,
            "discharged_kg": float(s["m_sink"][-1]),
            "discharged_through_outlet_kg": float(m[-1]),
            "charge_kg": self.charge_kg,
            "initial_void_ratio": self.e0,
            "initial_density_kg_m3": self.rho0,
            "initial_density_from": self.e0_from,
            "fill_height_m": self.fill_height,
            "mass_after_settling_kg": self._m0,
            "dilute_removed_kg": float(s["m_dilute"][-1]),
            "mass_balance_error": (s["m_inside"][-1] + s["m_sink"][-1] + s["m_dilute"][-1]
                                   - self._m0) / self._m0,
            "discharge_time_s": float(t[-1]),
        }
        stages = metrics.flow_stages(t, m) if not arching else [win]
        out["q_m_stages_kg_s"] = [st.q for st in stages]
        extras = {"window": win, "stages": stages}
        prof = metrics.outlet_profiles(t, self._x_bins(), s["outlet_density"], s["outlet_vy"],
                                       window=(win.t0, win.t1))
        extras["profiles"] = prof
        out["outlet_profile"] = {k: np.asarray(v).tolist() for k, v in prof.items()
                                 if k in ("x", "density", "speed", "flux")}
        if self.y_bin > self.y_outlet and not arching:
            mmap = metrics.mass_flow_index_map(t, self._z_centres(), s["v_wall"],
                                               s["v_centre"])
            mfi = metrics.representative_mfi(mmap)
            extras["mfi_map"] = mmap
            out["mfi"] = None if not np.isfinite(mfi) else float(mfi)
            out["flow_pattern"] = None if out["mfi"] is None else metrics.flow_pattern(mfi)
        else:
            out["mfi"] = None
            out["flow_pattern"] = None
            out["mfi_note"] = ("no hopper part (flat silo)" if self.y_bin <= self.y_outlet
                               else "arched: no flow to index")
        if self.mu >= 90.0 and stop_reason == "stopped":
            out["heap_angle_deg"] = self.heap_angle(solver)
        # the bulk density of what passes the outlet (flux-weighted over the profile) turns
        # the mass rate into the volume rate of the thesis's Fig. 6.7
        dens = np.asarray(prof["density"], float)
        flux = np.asarray(prof["flux"], float)
        ok = np.isfinite(dens) & np.isfinite(flux) & (flux > 0)
        rho_out = float((flux[ok] * dens[ok]).sum() / flux[ok].sum()) if ok.any() else None
        out["outlet_density_kg_m3"] = rho_out
        out["q_V_m3_s"] = None if not rho_out or arching else win.q / rho_out
        mc = self.material.moisture_content
        if mc is not None:
            out["moisture_content"] = mc
            out["effective_solid_q_m_kg_s"] = float(metrics.effective_solid_mass(win.q, mc))
            if out["q_V_m3_s"] is not None:
                out["effective_solid_q_V_m3_s"] = float(metrics.effective_solid_volume(
                    out["q_V_m3_s"], win.q, mc))
        return out, extras

    @staticmethod
    def _last_window(t, m, w):
        """The least-squares rate over the last ``w`` seconds of the record."""
        from . import metrics

        sel = t >= t[-1] - w
        if sel.sum() < 2:
            sel[-2:] = True
        q, m0 = np.polyfit(t[sel], m[sel], 1)
        rates = np.diff(m[sel]) / np.diff(t[sel])
        return metrics.SteadyFlow(t0=float(t[sel][0]), t1=float(t[-1]), q=max(float(q), 0.0),
                                  q_std=float(rates.std()), r2=float("nan"), n=int(sel.sum()),
                                  m0=float(m0 + q * t[sel][0]))

    def heap_angle(self, solver) -> float | None:
        """Slope of the residual heap's free surface in a silo (deg from horizontal): the
        boundary nodes off every wall and off the symmetry line (found by their place, not
        by facet tags), between the outlet edge and the bin wall."""
        from meshes.remesh import boundary_polylines

        from . import metrics

        tm = solver.dmesh.trimesh
        x = solver.dmesh.gather_nodes(solver.x)
        if solver.comm.rank != 0:
            return None
        loops = boundary_polylines(dataclasses.replace(tm, points=x))
        pts = np.concatenate(loops.polylines)
        tol = 0.5 * self.h_out
        off = np.ones(len(pts), dtype=bool)
        for w in solver.walls:
            if w.name == "gate":
                continue
            p0, p1 = w.points()
            seg = p1 - p0
            s_ = np.clip(((pts - p0) @ seg) / (seg @ seg), 0.0, 1.0)
            off &= np.linalg.norm(pts - (p0 + s_[:, None] * seg), axis=1) > tol
        lo = 0.5 * self.W + 2 * self.h_out
        hi = 0.5 * self.g.bin_width - 2 * self.g.cell_size
        sel = off & (np.abs(pts[:, 0]) >= lo) & (np.abs(pts[:, 0]) <= hi) \
            & (pts[:, 1] > self.y_outlet + tol)
        if sel.sum() < 3:
            return None
        return float(metrics.heap_angle(np.abs(pts[sel, 0]), pts[sel, 1], x_min=lo, x_max=hi))

    def _x_bins(self) -> np.ndarray:
        return (np.arange(self._n_x) + 0.5) * 0.5 * self.W / self._n_x

    def _z_centres(self) -> np.ndarray:
        return 0.5 * (self._z_edges[1:] + self._z_edges[:-1])

    def wall_segments(self, solver) -> list:
        """Current wall segments (for pictures), mirrored for a half model."""
        segs = []
        for w in solver.walls:
            if w.name in ("gate", "symmetry_wall"):
                continue
            p0, p1 = w.points()
            segs.append((tuple(p0), tuple(p1)))
        return segs

    # ------------------------------------------------------------------ reporting
    #: history.csv columns (sample name -> header)
    history_columns = {"t": "t_s", "m_out": "m_t_kg", "m_sink": "discharged_at_sink_kg",
                       "m_inside": "mass_in_rig_kg", "m_dilute": "removed_dilute_kg",
                       "kinetic_energy": "kinetic_energy_J"}


    def progress_figures(self, solver) -> dict:
        s = self.samples
        m = s.m_out[-1] if s.m_out else 0.0
        return {"m_t": f"{m:.3g} kg", "cells": solver.n_cells}

    @staticmethod
    def summary_lines(s: dict) -> list[str]:
        lines = []
        q, ref = s.get("q_m_kg_s"), s.get("eq_4_5_kg_s")
        if q is not None:
            t0, t1 = s["q_m_window_s"]
            text = f"  q_m = {q:.3f} kg/s (steady window {t0:.2f}-{t1:.2f} s)"
            if ref:
                text += f"; Eq. 4.5: {ref:.3f} kg/s ({100 * (q / ref - 1):+.0f} %)"
            lines.append(text)
        lines.append(f"  arching: {'yes' if s.get('arching') else 'no'}; discharged "
                     f"{s['discharged_kg']:.3g} kg of {s['charge_kg']:.3g} kg; mass balance "
                     f"{s['mass_balance_error']:.1e}")
        if s.get("mfi") is not None:
            lines.append(f"  MFI = {s['mfi']:.2f} ({s['flow_pattern']})")
        if s.get("heap_angle_deg") is not None:
            lines.append(f"  residual heap angle {s['heap_angle_deg']:.1f} deg")
        if s.get("effective_solid_q_m_kg_s") is not None:
            lines.append(f"  effective solid flux {s['effective_solid_q_m_kg_s']:.3f} kg/s "
                         f"(moisture {100 * s['moisture_content']:.1f} %)")
        return lines

    def plot(self, folder, extras: dict, summary: dict) -> list:
        """The matplotlib plots of a finished run: m_t(t) with the steady window, the outlet
        profiles, the MFI map."""
        from pathlib import Path

        from . import plots

        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        s = self.samples.arrays()
        name = self.sc.name or "hopper"
        g = self.g
        label = (f"mu = {g.half_angle_deg:g} deg, W = {1e3 * g.outlet_width:g} mm, "
                 f"phi_w = {g.wall_friction_deg:g} deg, {self.material.set_name}")
        out = [plots.plot_discharge(s["t"], s["m_out"], folder / "discharge.png",
                                    window=extras["window"], stages=extras.get("stages"),
                                    reference_rate=self.reference, label=label,
                                    title=f"{name}: discharged mass")]
        out.append(plots.plot_outlet_profiles(extras["profiles"], folder / "outlet_profiles.png",
                                              title=f"{name}: outlet profiles, steady window"))
        if "mfi_map" in extras:
            out.append(plots.plot_mfi_map(extras["mfi_map"], folder / "mfi_map.png",
                                          title=f"{name}: mass flow index"))
        return out
