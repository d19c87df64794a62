"""DOLFINx glue and the linear-triangle arithmetic of the solver: kinematics at quadrature
points, forces, lumped mass, patches, transfer between meshes.

Importing this package imports no DOLFINx. :mod:`biomassfe.fem.compat` and
:mod:`biomassfe.fem.distributed` (which goes through it) import DOLFINx; the other modules are
plain numpy and numba. Differences between DOLFINx releases are handled in
:mod:`biomassfe.fem.compat` and nowhere else.
"""
