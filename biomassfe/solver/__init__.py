"""Explicit updated-Lagrangian solver: stages, damping, rigid walls, outlets, remeshing.

>>> from biomassfe.solver import Solver, Stage, RigidWall, Fix
>>> s = Solver(mesh, constitutive.get("hypoplastic", "pine-as-ground"), void_ratio=1.0,
...            walls=[RigidWall(segment=mesh.walls["base"], name="base", friction_deg=15.0)])
>>> s.run(Stage(name="settle", duration=2.0, damping=0.7, gravity=(0, -9.81), gravity_ramp=0.5))

The modules: :mod:`~biomassfe.solver.explicit` (the scheme, what runs where, the solver's
public methods), :mod:`~biomassfe.solver.anti_locking` (the volumetric treatments),
:mod:`~biomassfe.solver.walls`, :mod:`~biomassfe.solver.outlets`,
:mod:`~biomassfe.solver.damping`, :mod:`~biomassfe.solver.stability` (time step, failures),
:mod:`~biomassfe.solver.remesh`, :mod:`~biomassfe.solver.checkpoint` and
:mod:`~biomassfe.solver.output`.
"""

from .damping import KineticEnergyStop
from .explicit import Snapshot, Solver, SolverOptions, Stage
from .outlets import Pressure, SinkLine
from .pore_air import PoreAir
from .stability import SolverError
from .walls import Fix, RigidWall

__all__ = [
    "Fix",
    "KineticEnergyStop",
    "PoreAir",
    "Pressure",
    "RigidWall",
    "SinkLine",
    "Snapshot",
    "Solver",
    "SolverError",
    "SolverOptions",
    "Stage",
]
