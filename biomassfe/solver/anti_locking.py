"""Anti-locking treatments of the volumetric strain rate (``SolverOptions.volumetric``).

Linear triangles lock when the flow is isochoric (plastic flow, critical states): one volume
constraint per cell is more than the mesh's two velocity components per node can meet. The
volumetric strain rate is therefore replaced by its volume-weighted mean over a patch of cells,
``D_e <- dev D_e + theta_P / 3 I``, before the plugin sees it, and the internal force uses the
same mean of the cells' mean stresses (the transpose of that map, so the discrete power
balances). Bulk viscosity enters the averaged pressure.

Each treatment is one class with the same methods; the solver holds one instance per mesh:

* :class:`PatchMean` (``"patch"``, the default): patches are pairs of triangles (a few
  triples), found once on the global mesh (:mod:`biomassfe.fem.kernels.patches`): the
  mean-dilatation quadrilateral of Nagtegaal, Parks & Rice (1974), about one constraint per
  node. The patch mean is a projection, so the pressure the model holds (which sets a
  frictional material's strength) equals the pressure in the forces.
* :class:`NodalMean` (``"nodal"``): the average over node stars (Bonet & Burton 1998, written
  for rates). Also lock-free (Prandtl test), but the double average is not a projection: at a
  free surface the equilibrium needs a lower pressure in the surface cells than the forces
  carry, which a cohesionless cone cannot hold: on the incline of
  ``tests/solver/test_incline.py`` the surface cells go stress-free and the surface nodes slide
  away. Kept for comparison.
* :class:`CellMean` (``"cell"``): plain triangles, no averaging (locks by 17 % in the Prandtl
  test).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import ClassVar

import numpy as np

from biomassfe.fem.kernels import kinematics as _kin
from biomassfe.fem.kernels.patches import PatchSums, pair_cells


class CellMean:
    """``"cell"``: every cell keeps its own dilatation and mean stress.

    Args:
        trimesh: the global mesh (:class:`meshes.TriMesh`) the solver was set up on.
        patches: the anti-locking patch of every cell of ``trimesh`` (used by
            :class:`PatchMean` only).
    """

    name: ClassVar[str] = "cell"

    def __init__(self, trimesh, patches: np.ndarray | None = None):
        pass

    def localize(self, comm, cells: np.ndarray, cell_gid: np.ndarray,
                 nodal_sum: Callable[[np.ndarray], np.ndarray]) -> None:
        """Follow the solver's local cells (after a set-up or a removal of cells; collective).

        ``nodal_sum`` spreads cell values ``(cells, k)`` a third to each node and sums them
        over the ranks."""

    def mean(self, weights: np.ndarray, values: np.ndarray,
             out: np.ndarray | None = None) -> np.ndarray:
        """The anti-locking average of a cell field, ``weights`` its volumes (into ``out``)."""
        if out is None:
            return np.array(values, dtype=float)
        out[:] = values
        return out

    def average_dilatation(self, D: np.ndarray, volume: np.ndarray, trace: np.ndarray,
                           theta: np.ndarray) -> None:
        """``theta``: the averaged volumetric strain rate of ``trace`` (weights ``volume``);
        ``D`` gets it in place of its own trace."""
        theta[:] = trace

    def patch_mean(self, volume: np.ndarray, values: np.ndarray) -> np.ndarray:
        """Volume-weighted mean of a cell field over each cell's patch (the field itself
        where there are no patches)."""
        return np.asarray(values, dtype=float)

    def patch_ids(self, cell_gid: np.ndarray) -> np.ndarray | None:
        """The global patch number of the cells ``cell_gid`` (None: no patches)."""
        return None


class _Averaged(CellMean):
    """A treatment that averages: the dilatation the plugin sees is the mean's."""

    def average_dilatation(self, D, volume, trace, theta) -> None:
        self.mean(volume, trace, theta)
        _kin.replace_dilatation(D, theta)


class NodalMean(_Averaged):
    """``"nodal"``: the average over node stars (module docstring)."""

    name: ClassVar[str] = "nodal"

    def localize(self, comm, cells, cell_gid, nodal_sum) -> None:
        self._cells = cells
        self._nodal_sum = nodal_sum

    def mean(self, weights, values, out=None):
        c2 = np.stack([weights, weights * values], axis=1)
        nodal = self._nodal_sum(c2)
        with np.errstate(divide="ignore", invalid="ignore"):
            pn = np.where(nodal[:, 0] > 0, nodal[:, 1] / nodal[:, 0], 0.0)
        res = np.zeros(len(values)) if out is None else out
        _kin.nodes_to_cell_mean(self._cells, pn, res)
        return res


class PatchMean(_Averaged):
    """``"patch"``: the mean over pairs of triangles (module docstring); ``patches`` defaults
    to :func:`~biomassfe.fem.kernels.patches.pair_cells` of ``trimesh`` (a restart passes the
    patches of the run it continues)."""

    name: ClassVar[str] = "patch"

    def __init__(self, trimesh, patches: np.ndarray | None = None):
        self.patches = (np.asarray(patches, dtype=np.int64) if patches is not None
                        else pair_cells(trimesh.cells, trimesh.points))

    def localize(self, comm, cells, cell_gid, nodal_sum) -> None:
        self._sums = PatchSums(comm, self.patches[cell_gid])

    def mean(self, weights, values, out=None):
        return self._sums.cell_means(weights, values, out)

    def patch_mean(self, volume, values):
        return self._sums.cell_means(volume, np.asarray(values, dtype=float))

    def patch_ids(self, cell_gid):
        return self.patches[cell_gid]


#: ``SolverOptions.volumetric`` -> its treatment
ANTI_LOCKING: dict[str, type[CellMean]] = {cls.name: cls for cls in (PatchMean, NodalMean,
                                                                     CellMean)}
