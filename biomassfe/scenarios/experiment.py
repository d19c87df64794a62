"""What the experiments (hopper, ramp, intruder) share.

An experiment is built from a validated scenario and gives the runner
(:func:`biomassfe.scenarios.runner.run`) its solver (``make_solver``, ``solver_kwargs``), its
phases (``phases``, ``on_phase``), a recorder (``samples``, ``sample``, ``should_stop``), its
results (``summary``, ``summary_lines``, ``plot``, ``history_columns``, ``wall_segments``)
and the state a checkpoint keeps (``state``, ``restore``, ``main_t0``). :class:`Experiment`
holds what every one of them starts with: the material and the charging density.

A recorder is a dataclass of lists, one entry per sample (a number, or an array for a
profile), with ``t`` the sample time from the start of the measured phase. Checkpoints keep it
as arrays (``samples.npz``) and a resumed run truncates it to the checkpoint's time.
"""

from __future__ import annotations

import math

import numpy as np

from biomassfe.solver.pore_air import PoreAir

from .material import charging_void_ratio, resolve_material


class Recorder:
    """Mixin for the recorder dataclasses of the experiments (their fields are lists)."""

    def arrays(self) -> dict[str, np.ndarray]:
        """Every field as an array (a profile field as a 2-D array)."""
        return {k: np.asarray(v, dtype=float) for k, v in self.__dict__.items()}

    @classmethod
    def from_arrays(cls, data):
        """A recorder from :meth:`arrays` (a checkpoint's ``samples.npz``)."""
        s = cls()
        for k in s.__dict__:
            if k in data:
                arr = np.asarray(data[k])
                setattr(s, k, [row for row in arr] if arr.ndim > 1 else arr.tolist())
        return s

    def truncate(self, t_max: float) -> None:
        """Drop the rows after ``t_max`` (a resumed or recovered run goes on from there)."""
        keep = sum(1 for t in self.t if t <= t_max + 1e-12)
        for k in self.__dict__:
            setattr(self, k, list(getattr(self, k))[:keep])


def rms_speed(solver) -> float:
    """Root-mean-square speed of the material, m/s (all ranks)."""
    m = solver.total_mass()
    return math.sqrt(2.0 * solver.kinetic_energy() / m) if m > 0 else 0.0


class Experiment:
    """The start every experiment shares: its table, the material, the charging density."""

    kind = ""
    mirror = False
    #: a remesh keeps the mass cell by cell (:class:`biomassfe.solver.Remesher`'s
    #: ``local_mass``), not by one factor over the whole sample
    remesh_local_mass = True
    #: a loose charge's points do not compact below the densest state
    #: (``Hypoplastic.densest_limit``)
    densest_limit = True

    def __init__(self, sc):
        if sc.kind != self.kind:
            raise ValueError(f"{type(self).__name__} needs a [{self.kind}] scenario, not "
                             f"{sc.kind!r}")
        self.sc = sc
        self.g = sc.geometry
        self.run_opts = sc.run
        self.material = resolve_material(sc)
        #: the pore air's settings for the solver (None: a dry bulk in vacuum)
        self.pore_air = (PoreAir(particle_size=sc.material.d50) if sc.material.pore_air
                         else None)
        self.e0, self.e0_from = charging_void_ratio(self.g, self.material, self.kind,
                                                    sc.source or None)
        self.rho0 = self.material.particle_density / (1.0 + self.e0)
        model = self.material.model
        if (self.densest_limit and hasattr(model, "densest_limit")
                and self.e0 > getattr(model.params, "e_d0", math.inf)):
            # a flow of a loose charge keeps its points from compacting below the densest
            # state at near-zero pressure (Hypoplastic.densest_limit)
            model.densest_limit = True

    rms_speed = staticmethod(rms_speed)

    @staticmethod
    def summary_lines(s: dict) -> list[str]:
        """What ``biomassfe run`` prints of a finished run's ``summary.json`` (indented lines
        under its header)."""
        return [f"  mass balance {s['mass_balance_error']:.1e}"]
