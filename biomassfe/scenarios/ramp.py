"""Flow down the inclined plane (thesis chapter 5, sec. 5.2) as a scenario.

The rig (:func:`meshes.ramp`): a storage box at the top of a ramp of length L = 1.22 m inclined
at theta, its floor and the ramp covered with glued particles (no slip, sec. 5.2.1). The
material fills the box; the box's front wall slides up and opens a gate of height h0 above the
floor; the material flows down the ramp until it stops (or leaves its end, where it is
removed and booked). Plane strain: the section at the ramp's middle plane (the symmetric
surface of sec. 5.2.2). What that leaves out against the 3-D rig: the friction of the ramp's
side walls (opt-in: ``ramp.side_wall_friction_deg`` adds it as a Coulomb body force on the
out-of-plane stress, :class:`~biomassfe.solver.walls.SideWalls`) and the variation of thickness
and velocity across the ramp's width (Fig. 5.4b,e), which the thesis's measurements at the
middle plane see least.

1. **Charge** the box at a uniform density; **settle** under gravity with local damping, the
   gate closed (a rigid wall), until the material's root-mean-square speed is below
   ``run.settle_speed``.
2. **Open** the gate (the wall is removed, as the thesis released the gate's constraints) and
   let the material flow, remeshing as cells distort, until the root-mean-square speed of the
   nodes on the ramp stays below ``ramp.flow_stop_speed`` for 0.2 s (after the front has moved),
   or the box has run empty, or ``run.discharge_time``.

Measured every ``run.record_every`` s, in ramp coordinates (s along the ramp from the gate's
foot, n normal to it): the thickness h(s, t) and the top-surface velocity along the ramp
v(s, t) on six layers from the ramp's start to its end (Fig. 5.2b) and at its middle
s = 0.61 m (the thesis's representative point), and the front's position. The summary gives
the steady-flow thickness h_std and top velocity (time-averaged over the plateau of the middle
velocity), the stopping thickness h_stop after the flow stopped, the run-out velocity (ramp
length over the front's travel time, what the experiment measured), the surface angle omega
near the end of the deposit, the Froude number Fr = v / sqrt(g h_std), h_std / h_stop, and
the kind of flow: attenuating (the thickness falls down the ramp), plane (it does not) or
accelerating (no steady flow; the material leaves the ramp with a rising speed).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

import meshes
from meshes import GeometryError

from .config import Scenario, ScenarioError
from .experiment import Experiment, Recorder

G = 9.81
#: the six measurement layers of Fig. 5.2b, from the ramp's start to its end
LAYERS = 6
MIDDLE = 0.61  # m, the representative point of sec. 5.3.1 (the middle of 1.22 m)

_GEOMETRY_KEYS = {"inclination_deg": "angle_deg", "ramp_length": "ramp_length",
                  "box_height": "box_height", "box_width": "box_width",
                  "gate_opening": "gate_opening_m", "fill_height": "fill_height",
                  "h": "cell_size", "refine_gate": "gate_refinement"}


#: omega is the surface's tangent "close to the end of the ramp" (sec. 5.3.4): fitted over
#: this share of the ramp's length at the deposit's downhill end (the last of the intervals
#: between the six layers)
END_SPAN = 1.0 / (LAYERS - 1)


def deposit_surface_angle(s: np.ndarray, n: np.ndarray, angle_deg: float, length: float,
                          cell: float, span: float | None) -> float | None:
    """Angle from the horizontal (deg) of a deposit's free surface on a ramp.

    ``s``, ``n``: the material's nodes in ramp coordinates (along the ramp from the gate's
    foot, and normal to it). The surface is the upper envelope of the nodes in bins one
    ``cell`` wide over the ramp (the thickness measure of the layers, whatever the facets
    are tagged: the material's facets keep their tags as they move, and after a flow the
    box's back wall's and the free surface's may lie anywhere); a bin holds deposit where
    the material in it is at least a quarter of a cell thick (the top of thinner remnants
    is the shape of single cells, not of a surface). Fitted by least squares to the
    deposit's bins over its last ``span`` [m] (``None``: its downhill half); ``None`` where
    fewer than three bins, or fewer than half the bins there, hold deposit (scattered lumps
    on a ramp that ran nearly clear have no surface).
    """
    on = (s >= 0.0) & (s <= length)
    if on.sum() < 3:
        return None
    nb = max(1, int(math.ceil(length / cell)))
    k = np.minimum((s[on] / length * nb).astype(np.int64), nb - 1)
    top = np.full(nb, -np.inf)
    np.maximum.at(top, k, n[on])
    centre = (np.arange(nb) + 0.5) * length / nb
    full = top >= 0.25 * cell
    if full.sum() < 3:
        return None
    s_end = centre[full].max()
    lo = 0.5 * s_end if span is None else s_end - span
    window = (centre >= lo) & (centre <= s_end)
    sel = full & window
    if sel.sum() < max(3, 0.5 * window.sum()):
        return None
    slope = np.polyfit(centre[sel], top[sel], 1)[0]  # dn/ds: negative where it thins
    return float(angle_deg - math.degrees(math.atan(slope)))


@dataclass(kw_only=True)
class RampSamples(Recorder):
    """The recorder's rows (times from the opening of the gate)."""

    t: list = field(default_factory=list)
    h: list = field(default_factory=list)          # (LAYERS + 1,) thickness, last = middle
    v: list = field(default_factory=list)          # (LAYERS + 1,) top velocity along the ramp
    front: list = field(default_factory=list)      # m, furthest material along the ramp
    v_max: list = field(default_factory=list)      # m/s, fastest node on the ramp
    v_rms: list = field(default_factory=list)      # m/s, root-mean-square node speed on it
    m_off: list = field(default_factory=list)      # kg per m of width, left the ramp's end
    m_inside: list = field(default_factory=list)   # kg per m of width
    kinetic_energy: list = field(default_factory=list)



def plateau(t: np.ndarray, y: np.ndarray, *, rel: float = 0.25,
            floor: float = 0.1) -> tuple[int, int] | None:
    """Index range ``[i0, i1)`` of the longest run where ``y`` stays within ``rel`` of its
    median over the samples above ``floor`` times its maximum (the steady flow of a velocity
    record that rises, holds and decays), or None when nothing flows."""
    y = np.asarray(y, float)
    ok = np.isfinite(y)
    if not ok.any() or np.nanmax(y) <= 0:
        return None
    flowing = ok & (y > floor * np.nanmax(y))
    if flowing.sum() < 3:
        return None
    level = float(np.median(y[flowing]))
    inside = flowing & (np.abs(y - level) <= rel * level)
    best, start = None, None
    for i, b in enumerate(np.append(inside, False)):
        if b and start is None:
            start = i
        elif not b and start is not None:
            if best is None or i - start > best[1] - best[0]:
                best = (start, i)
            start = None
    if best is None or best[1] - best[0] < 3:
        return None
    return best


class RampFlow(Experiment):
    """One inclined-plane flow, built from a validated :class:`Scenario`."""

    kind = "ramp"

    def __init__(self, sc: Scenario):
        super().__init__(sc)
        src = sc.source or None
        g = self.g
        try:
            self.mesh = meshes.ramp(g.angle_deg, ramp_length=g.ramp_length,
                                    box_height=g.box_height, box_width=g.box_width,
                                    gate_opening=g.gate_opening_m, fill_height=g.fill_height,
                                    h=g.cell_size, refine_gate=g.gate_refinement)
        except GeometryError as exc:
            raise ScenarioError(f"ramp.{_GEOMETRY_KEYS.get(exc.argument, exc.argument)}",
                                exc.value, exc.allowed, src) from None
        p = self.mesh.params
        self.tangent = np.array([p["tangent_x"], p["tangent_y"]])
        self.normal = np.array([p["normal_x"], p["normal_y"]])
        self.L = g.ramp_length
        self.layers = np.linspace(0.0, self.L, LAYERS)
        self.stations = np.append(self.layers, min(MIDDLE, self.L))
        self.charge_kg = self.rho0 * p["area"]  # per metre of the ramp's width
        self.samples = RampSamples()
        self.t_open: float | None = None
        self._m0 = self.charge_kg

    # ------------------------------------------------------------------ the solver
    def initial_stress(self):
        """Geostatic stress of the box fill: the weight above along the box's walls, normal
        to the floor, K0 = 1 - sin phi across."""
        phi = self.material.friction_deg or 30.0
        k0 = 1.0 - math.sin(math.radians(phi))
        rho, top = self.rho0, self.mesh.params["fill_height"]
        nrm = self.normal
        th = math.radians(self.g.angle_deg)

        def stress(c):
            depth = np.maximum(top - c @ nrm, 0.0)
            sn = rho * G * math.cos(th) * depth + 10.0  # normal to the floor
            s = np.zeros((len(c), 3, 3))
            e_n = nrm
            e_t = self.tangent
            for a in range(2):
                for b in range(2):
                    s[:, a, b] = -(sn * e_n[a] * e_n[b] + k0 * sn * e_t[a] * e_t[b])
            s[:, 2, 2] = -k0 * sn
            return s

        return stress

    def walls(self, t_open: float | None = None):
        from biomassfe.solver import RigidWall

        g = self.g
        mw = self.mesh.walls
        no_slip = g.base_contact == "no_slip"
        base_phi = 0.0 if no_slip else g.base_friction_deg
        walls = [
            RigidWall(segment=mw["box_base"], name="box_base", no_slip=no_slip,
                      friction_deg=base_phi),
            RigidWall(segment=mw["ramp_base"], name="ramp_base", no_slip=no_slip,
                      friction_deg=base_phi),
            RigidWall(segment=mw["box_back"], name="box_back",
                      friction_deg=g.box_wall_friction_deg),
            RigidWall(segment=mw["gate"], name="gate", friction_deg=g.box_wall_friction_deg,
                      open_at=t_open),
        ]
        if "box_front" in mw:
            walls.append(RigidWall(segment=mw["box_front"], name="box_front",
                                   friction_deg=g.box_wall_friction_deg))
        return walls

    def solver_kwargs(self, failure_path=None) -> dict:
        from biomassfe.solver import SinkLine
        from biomassfe.solver.explicit import SolverOptions
        from biomassfe.solver.walls import SideWalls

        r = self.run_opts
        g = self.g
        side = None
        if g.side_wall_friction_deg > 0.0:
            side = SideWalls(g.side_wall_friction_deg, g.side_wall_spacing)
        end = self.L * self.tangent
        opts = SolverOptions(safety=r.time_step_safety, depth=1.0,
                             distortion=r.step_distortion,
                             dilute_void_ratio=3.0 * (1.0 + self.e0) - 1.0,
                             failure_path=None if failure_path is None else str(failure_path),
                             record_every=10 ** 9)
        # material past the ramp's end falls off it: removed there and booked
        sink = SinkLine((float(end[0]), float(end[1])), normal=tuple(-self.tangent), name="end")
        return {"walls": self.walls(self.t_open), "sinks": [sink], "options": opts,
                "side_walls": side, "pore_air": self.pore_air}

    def make_solver(self, failure_path=None, comm=None):
        from biomassfe.solver import Solver

        unstressed = self.run_opts.settle_start == "unstressed"
        return Solver(self.mesh, self.material.model,
                      stress=0.0 if unstressed else self.initial_stress(), void_ratio=self.e0,
                      gravity=(0.0, 0.0) if unstressed else (0.0, -G), comm=comm,
                      **self.solver_kwargs(failure_path))

    def phases(self):
        from biomassfe.solver import KineticEnergyStop, Stage

        r = self.run_opts
        ramp = 0.2 if r.settle_start == "unstressed" else 0.0
        settle = Stage(name="settle", duration=r.settle_time, damping=r.settle_damping,
                       gravity=(0.0, -G), gravity_ramp=ramp,
                       stop=KineticEnergyStop(0.0, min_time=max(0.1, 1.5 * ramp),
                                              floor=0.5 * self.charge_kg * r.settle_speed ** 2))
        flow = Stage(name="flow", duration=r.discharge_time, release=("gate",))
        return [("settle", settle), ("flow", flow)]

    def on_phase(self, name: str, solver) -> None:
        if name == "flow":
            self.t_open = solver.t
            self._m0 = solver.total_mass()

    @property
    def main_t0(self) -> float | None:
        return self.t_open

    mirror = False

    def state(self) -> dict:
        return {"t_open": self.t_open, "m0": self._m0}

    def restore(self, data: dict) -> None:
        self.t_open = data.get("t_open")
        self._m0 = data.get("m0", self._m0)

    # ------------------------------------------------------------------ sampling
    def _ramp_coordinates(self, solver):
        sel = solver.active & solver.owned
        x = solver.x[sel]
        return x @ self.tangent, x @ self.normal, solver.v[sel] @ self.tangent, \
            np.hypot(*solver.v[sel].T)

    def sample(self, solver) -> None:
        """One row of :class:`RampSamples` (collective)."""
        s_, n_, vt, speed = self._ramp_coordinates(solver)
        band = 0.5 * self.g.cell_size
        hs = np.full(len(self.stations), -np.inf)
        vs = np.zeros(len(self.stations))
        for k, x in enumerate(self.stations):
            near = np.abs(s_ - x) <= band
            if near.any():
                i = int(np.argmax(np.where(near, n_, -np.inf)))
                hs[k], vs[k] = n_[i], vt[i]
        on_ramp = s_ > 0.0
        local = np.concatenate([hs, [s_.max() if len(s_) else -np.inf,
                                     speed[on_ramp].max() if on_ramp.any() else 0.0]])
        sq = solver.dmesh.allreduce(np.array([float(np.sum(speed[on_ramp] ** 2)),
                                              float(on_ramp.sum())]))
        comm = solver.comm
        if comm.size > 1:
            allrows = comm.allgather((local, vs))
            best = np.max([r[0] for r in allrows], axis=0)
            # the top node's velocity from the rank that holds it
            v_all = np.array([r[1] for r in allrows])
            h_all = np.array([r[0][:len(self.stations)] for r in allrows])
            vs = v_all[np.argmax(h_all, axis=0), np.arange(len(self.stations))]
            local = best
        hs = local[:len(self.stations)]
        # the top node of a station the material has left is a node of the base, at round-off
        # from it: no thickness below a hundredth of a cell
        h = np.where(np.isfinite(hs) & (hs > 0.01 * self.g.cell_size), hs, 0.0)
        v = np.where(np.isfinite(hs), vs, 0.0)
        smp = self.samples
        smp.t.append(solver.t - self.t_open)
        smp.h.append(h)
        smp.v.append(v)
        smp.front.append(float(max(local[-2], 0.0)))
        smp.v_max.append(float(local[-1]))
        smp.v_rms.append(float(np.sqrt(sq[0] / sq[1])) if sq[1] > 0 else 0.0)
        smp.m_off.append(solver.discharged)
        smp.m_inside.append(solver.total_mass())
        smp.kinetic_energy.append(solver.kinetic_energy())

    def should_stop(self, solver) -> str | None:
        s = self.samples
        if len(s.t) < 10 or s.t[-1] < 0.5:
            return None
        front = np.asarray(s.front)
        if s.m_inside[-1] < 0.01 * self._m0:
            return "empty"
        moved = front.max() > 0.2 * self.g.cell_size
        # stopped: the material on the ramp is at rest, for a fifth of a second, but for the
        # elastic waves of a deposit that has come to rest (a node or two of them reach a few
        # mm/s with no damping): its root-mean-square speed, not its fastest node
        recent = np.asarray(s.t) >= s.t[-1] - 0.2
        if moved and np.all(np.asarray(s.v_rms)[recent] < self.g.flow_stop_speed):
            return "stopped"
        return None

    # ------------------------------------------------------------------ results
    def summary(self, solver, stop_reason: str) -> tuple[dict, dict]:
        a = self.samples.arrays()
        t, h, v = a["t"], a["h"], a["v"]
        mid = len(self.stations) - 1
        win = plateau(t, v[:, mid])
        out: dict = {"stop_reason": stop_reason, "flow_time_s": float(t[-1])}
        h_stop = h[-1] if stop_reason == "stopped" else None
        if win is not None:
            i0, i1 = win
            h_std = h[i0:i1].mean(axis=0)
            v_std = v[i0:i1].mean(axis=0)
            out["steady_window_s"] = [float(t[i0]), float(t[i1 - 1])]
        else:
            h_std = v_std = None
        reached = np.flatnonzero(a["front"] >= self.L - 0.5 * self.g.cell_size)
        t_front = float(t[reached[0]]) if reached.size else None
        out.update({
            "h_stop_m": None if h_stop is None else float(h_stop[mid]),
            "h_std_m": None if h_std is None else float(h_std[mid]),
            "v_top_m_s": None if v_std is None else float(v_std[mid]),
            "v_runout_m_s": None if t_front is None or t_front <= 0 else self.L / t_front,
            "front_travel_time_s": t_front,
            "layers_m": self.layers.tolist(),
            "h_stop_profile_m": None if h_stop is None else h_stop[:LAYERS].tolist(),
            "h_std_profile_m": None if h_std is None else h_std[:LAYERS].tolist(),
            "v_top_profile_m_s": None if v_std is None else v_std[:LAYERS].tolist(),
        })
        out["froude"] = (None if h_std is None or out["h_std_m"] <= 0 else
                         out["v_top_m_s"] / math.sqrt(G * out["h_std_m"]))
        out["h_std_over_h_stop"] = (None if h_std is None or h_stop is None
                                    or out["h_stop_m"] <= 0 else
                                    out["h_std_m"] / out["h_stop_m"])
        omega, omega_half = (self.surface_angles(solver) if stop_reason == "stopped"
                             else (None, None))
        out["omega_deg"], out["omega_downhill_half_deg"] = omega, omega_half
        out["flow_kind"] = self.flow_kind(h_std, v_std, h_stop, stop_reason)
        out.update({"charge_kg_per_m": self._m0, "left_ramp_kg_per_m": float(a["m_off"][-1]),
                    "initial_void_ratio": self.e0, "initial_density_kg_m3": self.rho0,
                    "initial_density_from": self.e0_from,
                    "dilute_removed_kg_per_m": float(solver.dilute),
                    "mass_balance_error": (a["m_inside"][-1] + a["m_off"][-1] + solver.dilute
                                           - self._m0) / self._m0})
        return out, {"window": win}

    def flow_kind(self, h_std, v_std, h_stop, stop_reason) -> str:
        """attenuating / plane / accelerating (sec. 5.3.4), from the steady profile on the
        inner layers 2-5 (the ends are the gate's and the ramp's edge)."""
        if h_std is None or stop_reason != "stopped":
            return "accelerating" if stop_reason in ("empty", "time") else "none"
        inner = slice(1, LAYERS - 1)
        hs, vs = np.asarray(h_std[inner]), np.asarray(v_std[inner])
        if vs[-1] > 1.25 * max(vs[0], 1e-9) and (h_stop is None or h_stop[LAYERS // 2] <= 0.0):
            return "accelerating"
        if hs.min() >= 0.8 * hs.max():
            return "plane"
        return "attenuating"

    def surface_angles(self, solver) -> tuple[float | None, float | None]:
        """The deposit's surface angle from the horizontal (deg) close to the end of the
        ramp (sec. 5.3.4's omega) and over the downhill half of the deposit; collective,
        the values on rank 0 (:func:`deposit_surface_angle`)."""
        s_, n_, _, _ = self._ramp_coordinates(solver)
        parts = solver.comm.gather((s_, n_), root=0)
        if solver.comm.rank != 0:
            return None, None
        s_all = np.concatenate([p[0] for p in parts])
        n_all = np.concatenate([p[1] for p in parts])
        cell = self.g.cell_size
        th = self.g.angle_deg
        return (deposit_surface_angle(s_all, n_all, th, self.L, cell, END_SPAN * self.L),
                deposit_surface_angle(s_all, n_all, th, self.L, cell, None))

    # ------------------------------------------------------------------ reporting
    history_columns = {"t": "t_s", "front": "front_m", "v_max": "v_max_m_s",
                       "v_rms": "v_rms_m_s", "m_off": "left_ramp_kg_per_m",
                       "m_inside": "mass_kg_per_m", "kinetic_energy": "kinetic_energy_J_per_m"}


    @staticmethod
    def summary_lines(s: dict) -> list[str]:
        def mm(key):
            return "-" if s.get(key) is None else f"{1e3 * s[key]:.0f} mm"

        def num(key, fmt):
            return "-" if s.get(key) is None else format(s[key], fmt)

        return [f"  at x = {MIDDLE} m: h_std {mm('h_std_m')}, h_stop {mm('h_stop_m')}; top "
                f"velocity {num('v_top_m_s', '.2f')} m/s, run-out {num('v_runout_m_s', '.2f')} "
                f"m/s; Fr {num('froude', '.2f')}, h_std/h_stop {num('h_std_over_h_stop', '.2f')}",
                f"  {s['flow_kind']} flow; surface angle after stopping "
                f"{num('omega_deg', '.1f')} deg; {s['left_ramp_kg_per_m']:.3g} of "
                f"{s['charge_kg_per_m']:.3g} kg/m left the ramp, "
                f"{s['dilute_removed_kg_per_m']:.2g} removed as dilute; mass balance "
                f"{s['mass_balance_error']:.1e}"]

    def progress_figures(self, solver) -> dict:
        s = self.samples
        return {"front": f"{s.front[-1] if s.front else 0:.2f} m",
                "v_max": f"{s.v_max[-1] if s.v_max else 0:.2f} m/s", "cells": solver.n_cells}

    def plot(self, folder, extras: dict, summary: dict) -> list:
        from matplotlib.figure import Figure

        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        a = self.samples.arrays()
        g = self.g
        made = []
        fig = Figure(figsize=(7, 6), dpi=120)
        ax1, ax2 = fig.add_subplot(211), fig.add_subplot(212)
        for k in range(LAYERS):
            ax1.plot(a["t"], a["v"][:, k], label=f"layer {k + 1} (x = {self.layers[k]:.2f} m)")
            ax2.plot(a["t"], 1e3 * a["h"][:, k])
        win = extras.get("window")
        for ax in (ax1, ax2):
            if win is not None:
                ax.axvspan(a["t"][win[0]], a["t"][win[1] - 1], color="C0", alpha=0.1)
            ax.grid(alpha=0.3)
        ax1.set_ylabel("top velocity along the ramp [m/s]")
        ax2.set_ylabel("thickness h [mm]")
        ax2.set_xlabel("time since the gate opened [s]")
        ax1.set_title(f"theta = {g.angle_deg:g} deg, h0 = {g.gate_opening_m:g} m, "
                      f"{self.material.set_name} (thesis Fig. 5.4a, d)")
        ax1.legend(fontsize=7, ncol=2)
        fig.tight_layout()
        fig.savefig(folder / "layers.png")
        made.append(folder / "layers.png")
        fig = Figure(figsize=(7, 3.6), dpi=120)
        ax = fig.add_subplot(111)
        if summary.get("h_std_profile_m"):
            ax.plot(self.layers, 1e3 * np.asarray(summary["h_std_profile_m"]), "o-",
                    label="steady flow h_std")
        if summary.get("h_stop_profile_m"):
            ax.plot(self.layers, 1e3 * np.asarray(summary["h_stop_profile_m"]), "s-",
                    label="after stopping h_stop")
        ax.set_xlabel("x along the ramp [m]")
        ax.set_ylabel("thickness [mm]")
        ax.set_title(f"{summary.get('flow_kind')} flow (thesis Fig. 5.4f, 5.6a-b)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(folder / "profiles.png")
        made.append(folder / "profiles.png")
        return made

    def wall_segments(self, solver) -> list:
        segs = []
        for w in solver.walls:
            if w.name == "gate" and not w.active(solver.t):
                continue
            p0, p1 = w.points()
            segs.append((tuple(p0), tuple(p1)))
        return segs
