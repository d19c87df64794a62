"""The finite-element layer: the DOLFINx glue and, apart from it, the array kernels.

* :mod:`biomassfe.fem.compat`: every DOLFINx call, across the supported releases (the only
  module that imports DOLFINx);
* :mod:`biomassfe.fem.distributed`: a :class:`meshes.TriMesh` distributed over the MPI ranks
  by DOLFINx, as the arrays the solver works on;
* :mod:`biomassfe.fem.kernels`: the linear-triangle arithmetic (kinematics, forces, lumped
  mass, anti-locking patches, transfer between meshes) in plain numpy and numba.

Importing this package, or its kernels, imports no DOLFINx.
"""
