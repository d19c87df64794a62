"""The linear-triangle arithmetic of the solver, in plain numpy and numba (no DOLFINx).

* :mod:`.kinematics`: cell geometry, velocity gradients, the explicit velocity update;
* :mod:`.forces`: internal forces and boundary pressures;
* :mod:`.mass`: lumped nodal masses from fixed cell masses;
* :mod:`.patches`: the triangle pairs of the anti-locking mean dilatation and their sums over
  ranks;
* :mod:`.transfer`: nodal fields and cell state from a mesh to its remeshed successor.

Every function works on arrays (node coordinates, cell->node maps, cell fields), so it can be
tested and timed without a mesh library.
"""
