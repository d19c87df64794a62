"""The axial intruder shear test (thesis sec. 2.4, Fig. 2.7-2.10) as a scenario.

The rig (:func:`meshes.shear_cell`, axisymmetric): a cylinder of radius 177.8 mm whose base
has a hole of radius 50.8 mm filled by a piston, the intruder. Phases:

1. **fill** ("rain fall") to H at a uniform density and **settle** under gravity with local
   damping until the root-mean-square speed is below ``run.settle_speed``;
2. **preload**: the whole lid presses the top with sigma_v, ramped on over ``preload_time``
   and held until at rest (a uniform stress on the top, as sec. 2.4.1 says "a uniform stress
   sigma_v to the complete lid assembly");
3. **unload**: the outer ring (r > 127 mm) is fixed where it is and the inner lid is removed;
   the sample comes to rest again;
4. **intrude**: the piston moves up at ``intruder_speed`` to ``intrusion_m`` (40 mm); the force
   the material exerts on it is recorded against its travel u_y.

Walls (container, base, intruder: its face and the side that rises out of the hole into the
material) have Coulomb friction of 15 deg (sec. 2.4.3); the force on the intruder is that on
both. The fixed ring holds the top's vertical velocity (it "fits loosely", so it is
frictionless across).

The test's 10 mm/min is quasi-static; the G-B model is rate independent, so the intruder runs
faster (``intruder_speed``, 20 mm/s by default: 2 s for 40 mm instead of 4 min), where the
peak force does not change with the speed (``docs/intruder.md`` compares three speeds; the
residual force does, by a quarter).

Summary: ``force_curve`` (u_y, F_i), ``peak_force_N`` (and where), ``residual_force_N`` (the
mean over the last tenth of the travel), ``weight_above_intruder_N`` (the material directly
above the piston when it starts, the lower bound of Fig. 2.8).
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
_GEOMETRY_KEYS = {"container_radius": "container_radius", "intruder_radius": "intruder_radius",
                  "lid_inner_radius": "lid_inner_radius", "fill_height": "fill_height_m",
                  "h": "cell_size", "refine_edges": "edge_refinement"}


def _smooth(s: float) -> float:
    s = min(max(s, 0.0), 1.0)
    return s * s * (3.0 - 2.0 * s)


@dataclass(kw_only=True)
class IntruderSamples(Recorder):
    t: list = field(default_factory=list)
    u: list = field(default_factory=list)       # m, intruder travel
    force: list = field(default_factory=list)   # N, the material's push on the intruder
    top: list = field(default_factory=list)     # m, mean height of the sample's top centre
    m_inside: list = field(default_factory=list)
    kinetic_energy: list = field(default_factory=list)



#: the test's intruder speed, m/s (10 mm/min, sec. 2.4.1)
TEST_SPEED = 0.01 / 60.0


class IntruderShear(Experiment):
    """One axial intruder shear test, built from a validated :class:`Scenario`."""

    kind = "intruder"
    mirror = True  # the (r, z) half plane is drawn as the whole section

    def __init__(self, sc: Scenario):
        super().__init__(sc)
        src = sc.source or None
        g = self.g
        if self.pore_air is not None and g.intruder_speed > TEST_SPEED * (1.0 + 1e-9):
            # the air's drag grows with the rate: the quasi-static test's speed-up, harmless
            # for the rate-independent skeleton, would multiply it
            raise ScenarioError("intruder.intruder_speed", g.intruder_speed,
                                f"at most the test's {TEST_SPEED:.3g} m/s (10 mm/min) with "
                                "material.pore_air = true: the air's drag scales with the "
                                "speed", src)
        try:
            self.mesh = meshes.shear_cell(g.container_radius, g.intruder_radius,
                                          g.lid_inner_radius, g.fill_height_m, h=g.cell_size,
                                          refine_edges=g.edge_refinement)
        except GeometryError as exc:
            raise ScenarioError(f"intruder.{_GEOMETRY_KEYS.get(exc.argument, exc.argument)}",
                                exc.value, exc.allowed, src) from None
        self.samples = IntruderSamples()
        # phase start times (set as the run goes, kept in checkpoints)
        self.t_preload: float | None = None
        self.t_unload: float | None = None
        self.t_intrude: float | None = None
        self.weight_above: float | None = None
        self.charge_kg = self.rho0 * math.pi * g.container_radius ** 2 * g.fill_height_m

    # ------------------------------------------------------------------ loads and walls
    def _lid_pressure(self, inner: bool):
        g = self.g

        def value(t):
            if self.t_preload is None or t < self.t_preload:
                return 0.0
            if inner and self.t_unload is not None and t >= self.t_unload:
                return 0.0  # the inner lid is removed
            if not inner and self.t_unload is not None and t >= self.t_unload:
                return 0.0  # the ring is fixed instead
            return g.preload_Pa * _smooth((t - self.t_preload) / max(g.preload_time, 1e-9))

        return value

    def _intruder_velocity(self, t):
        if self.t_intrude is None or t < self.t_intrude:
            return (0.0, 0.0)
        return (0.0, self.g.intruder_speed)

    def solver_kwargs(self, failure_path=None) -> dict:
        from biomassfe.solver import Fix, Pressure, RigidWall, SinkLine
        from biomassfe.solver.explicit import SolverOptions

        g, mw = self.g, self.mesh.walls
        phi = g.wall_friction_deg
        top = g.fill_height_m + 1.0
        walls = [RigidWall(segment=mw["container_wall"], name="container_wall", friction_deg=phi),
                 RigidWall(segment=mw["base"], name="base", friction_deg=phi),
                 RigidWall(segment=mw["intruder"], name="intruder", friction_deg=phi,
                           velocity=self._intruder_velocity),
                 # the piston's side, which rises out of the hole into the material: without it
                 # the material beside the intruder's edge flowed in under the piston's face
                 RigidWall(segment=meshes.Wall((g.intruder_radius, 0.0),
                                       (g.intruder_radius, -g.intrusion_m - g.cell_size)),
                           name="intruder_side", friction_deg=phi,
                           velocity=self._intruder_velocity),
                 # nodes that reach the axis from elsewhere stay on its side too
                 RigidWall(segment=meshes.Wall((0.0, top), (0.0, -1.0)), name="axis_wall")]
        fixes = [Fix(tags=("axis",), x=0.0, name="axis"),
                 Fix(tags=("outer_ring",), y=0.0, name="outer_ring", start_at=self.t_unload
                     if self.t_unload is not None else math.inf)]
        loads = [Pressure(("inner_lid",), self._lid_pressure(True), name="inner_lid"),
                 Pressure(("outer_ring",), self._lid_pressure(False), name="ring_load")]
        r = self.run_opts
        opts = SolverOptions(safety=r.time_step_safety, distortion=r.step_distortion,
                             dilute_void_ratio=3.0 * (1.0 + self.e0) - 1.0,
                             failure_path=None if failure_path is None else str(failure_path),
                             record_every=10 ** 9)
        # the cell is closed below: material two cells under the base has leaked past the
        # piston (a node through its face, a numerical leak) and falls with nothing to stop
        # it; it is removed there and booked (``leaked_kg``), not left to fall for ever
        sinks = [SinkLine((0.0, -2.0 * g.cell_size), name="below_base")]
        return {"walls": walls, "fixes": fixes, "loads": loads, "sinks": sinks, "options": opts,
                "pore_air": self.pore_air}

    def make_solver(self, failure_path=None, comm=None):
        from biomassfe.solver import Solver

        phi = self.material.friction_deg or 30.0
        k0 = 1.0 - math.sin(math.radians(phi))
        rho, top = self.rho0, self.g.fill_height_m

        def stress(c):
            sv = rho * G * np.maximum(top - c[:, 1], 0.0) + 10.0
            s = np.zeros((len(c), 3, 3))
            s[:, 0, 0], s[:, 1, 1], s[:, 2, 2] = -k0 * sv, -sv, -k0 * sv
            return s

        return Solver(self.mesh, self.material.model, stress=stress, void_ratio=self.e0,
                      gravity=(0.0, -G), comm=comm, **self.solver_kwargs(failure_path))

    def phases(self):
        from biomassfe.solver import KineticEnergyStop, Stage

        r, g = self.run_opts, self.g
        floor = 0.5 * self.charge_kg * r.settle_speed ** 2

        def rest(min_time):
            return KineticEnergyStop(0.0, min_time=min_time, floor=floor)

        return [
            ("settle", Stage(name="settle", duration=r.settle_time, damping=r.settle_damping,
                             stop=rest(0.1))),
            ("preload", Stage(name="preload", duration=g.preload_time + r.settle_time,
                              damping=r.settle_damping, stop=rest(1.2 * g.preload_time))),
            ("unload", Stage(name="unload", duration=r.settle_time, damping=r.settle_damping,
                             stop=rest(0.05))),
            ("intrude", Stage(name="intrude", duration=g.intrusion_m / g.intruder_speed)),
        ]

    def on_phase(self, name: str, solver) -> None:
        if name == "preload":
            self.t_preload = solver.t
        elif name == "unload":
            self.t_unload = solver.t
            for fx in solver.fixes:
                if fx.name == "outer_ring":
                    fx.start_at = solver.t
        elif name == "intrude":
            self.t_intrude = solver.t
            self.weight_above = self._weight_above(solver)

    def _weight_above(self, solver) -> float:
        inside = solver.centroid[:, 0] < self.g.intruder_radius
        return float(solver.dmesh.allreduce(float(solver.cell_mass[inside].sum()))) * G

    @property
    def main_t0(self) -> float | None:
        return self.t_intrude

    def state(self) -> dict:
        return {"t_preload": self.t_preload, "t_unload": self.t_unload,
                "t_intrude": self.t_intrude, "weight_above": self.weight_above}

    def restore(self, data: dict) -> None:
        for k in ("t_preload", "t_unload", "t_intrude", "weight_above"):
            setattr(self, k, data.get(k))

    # ------------------------------------------------------------------ sampling
    def sample(self, solver) -> None:
        s = self.samples
        t = solver.t - self.t_intrude
        s.t.append(t)
        s.u.append(self.g.intruder_speed * t)
        # the load cell carries the face and the side's friction
        s.force.append(-float(sum(solver.reactions.get(k, np.zeros(2))[1]
                                  for k in ("intruder", "intruder_side"))))
        centre = solver.active & solver.owned & (solver.x[:, 0] < self.g.intruder_radius)
        top = float(solver.x[centre, 1].max()) if centre.any() else -np.inf
        s.top.append(float(solver.dmesh.allreduce(top, "max")))
        s.m_inside.append(solver.total_mass())
        s.kinetic_energy.append(solver.kinetic_energy())

    def should_stop(self, solver) -> str | None:
        return None

    # ------------------------------------------------------------------ results
    def summary(self, solver, stop_reason: str) -> tuple[dict, dict]:
        a = self.samples.arrays()
        u, f = a["u"], a["force"]
        # the reaction of one step is noisy (contact impulses): a running mean over ~1 mm
        k = max(1, int(round(1e-3 / max(np.median(np.diff(u)) if len(u) > 1 else 1e-3,
                                        1e-9))))
        fs = np.convolve(f, np.ones(k) / k, mode="same") if len(f) >= k else f
        i = int(np.argmax(fs))
        tail = u >= 0.9 * u[-1]
        step = max(1, len(u) // 200)
        out = {
            "force_curve": [[float(a_), float(b_)] for a_, b_ in zip(u[::step], fs[::step],
                                                                     strict=True)],
            "peak_force_N": float(fs[i]), "peak_at_m": float(u[i]),
            "residual_force_N": float(fs[tail].mean()),
            "weight_above_intruder_N": self.weight_above,
            "residual_over_weight": (None if not self.weight_above else
                                     float(fs[tail].mean()) / self.weight_above),
            "preload_Pa": self.g.preload_Pa, "fill_height_m": self.g.fill_height_m,
            "intruder_speed_m_s": self.g.intruder_speed, "stop_reason": stop_reason,
            "initial_void_ratio": self.e0, "initial_density_kg_m3": self.rho0,
            "initial_density_from": self.e0_from, "charge_kg": self.charge_kg,
            "leaked_kg": float(solver.discharged),
            "mass_balance_error": (a["m_inside"][-1] + solver.dilute + solver.discharged
                                   - a["m_inside"][0]) / a["m_inside"][0],
        }
        return out, {"smoothed": fs}

    history_columns = {"t": "t_s", "u": "u_y_m", "force": "F_i_N", "top": "top_centre_m",
                       "m_inside": "mass_kg", "kinetic_energy": "kinetic_energy_J"}


    @staticmethod
    def summary_lines(s: dict) -> list[str]:
        w = s.get("weight_above_intruder_N")
        return [f"  sigma_v = {s['preload_Pa'] / 1e3:g} kPa: peak force {s['peak_force_N']:.1f} N "
                f"at u_y = {1e3 * s['peak_at_m']:.1f} mm, residual {s['residual_force_N']:.1f} N"
                + ("" if not w else f" ({s['residual_over_weight']:.2f} x the weight above "
                   f"the intruder, {w:.1f} N)"),
                f"  mass balance {s['mass_balance_error']:.1e}"
                + (f"; {s['leaked_kg']:.2g} kg leaked below the base (removed)"
                   if s.get("leaked_kg") else "")]

    def progress_figures(self, solver) -> dict:
        s = self.samples
        return {"u_y": f"{1e3 * (s.u[-1] if s.u else 0):.1f} mm",
                "F_i": f"{s.force[-1] if s.force else 0:.1f} N"}

    def plot(self, folder, extras: dict, summary: dict) -> list:
        from matplotlib.figure import Figure

        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        a = self.samples.arrays()
        fig = Figure(figsize=(6.4, 4.2), dpi=120)
        ax = fig.add_subplot(111)
        ax.plot(1e3 * a["u"], a["force"], color="0.7", lw=0.6, label="per sample")
        ax.plot(1e3 * a["u"], extras["smoothed"], "b-", label="running mean over 1 mm")
        if self.weight_above:
            ax.axhline(self.weight_above, color="k", ls="--",
                       label=f"weight above the intruder, {self.weight_above:.1f} N")
        ax.plot(1e3 * summary["peak_at_m"], summary["peak_force_N"], "ro",
                label=f"peak {summary['peak_force_N']:.1f} N")
        ax.set_xlabel("intruder travel u_y [mm]")
        ax.set_ylabel("force on the intruder F_i [N]")
        ax.set_title(f"sigma_v = {self.g.preload_Pa / 1e3:g} kPa, H = "
                     f"{1e3 * self.g.fill_height_m:g} mm (thesis Fig. 2.8)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(folder / "force.png")
        return [folder / "force.png"]

    def wall_segments(self, solver) -> list:
        segs = []
        for w in solver.walls:
            if w.name == "axis_wall":
                continue
            p0, p1 = w.points()
            segs.append((tuple(p0), tuple(p1)))
        return segs
