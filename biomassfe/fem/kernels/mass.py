"""Lumped (row-sum) nodal masses of linear triangles.

A cell of mass ``m_e`` (bulk density ``rho_p / (1 + e)`` times its volume) gives each of its
nodes the row sum of its consistent mass matrix:

* plane strain: ``m_e / 3``;
* axisymmetric: ``integral N_a rho 2 pi r dA = m_e (r_a + 3 r_c) / (12 r_c)``, so nodes on the
  axis (``r_a = 0``) keep a mass of ``m_e / 4`` (no division by ``r``).

The solver keeps cell masses fixed between remeshes (a Lagrangian cell keeps its material), so
the total mass is conserved to round-off whatever the constitutive model does with its void
ratio; see :mod:`biomassfe.solver.explicit`.
"""

from __future__ import annotations

import numpy as np


def lumped_mass_weights(x: np.ndarray, cells: np.ndarray, axisymmetric: bool) -> np.ndarray:
    """Fraction of a cell's mass that each of its nodes receives, ``(cells, 3)``, rows sum to 1."""
    if not axisymmetric:
        return np.full(cells.shape, 1.0 / 3.0)
    r = x[cells, 0]
    rc = r.mean(axis=1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        w = (r + 3.0 * rc) / (12.0 * rc)
    return np.where(rc > 0.0, w, 1.0 / 3.0)


def lumped_mass(x: np.ndarray, cells: np.ndarray, cell_mass: np.ndarray, axisymmetric: bool,
                n_nodes: int) -> np.ndarray:
    """Nodal masses ``(n_nodes,)`` in kg from the masses of the cells (this rank's part only;
    the solver sums shared nodes across ranks)."""
    w = lumped_mass_weights(x, cells, axisymmetric) * cell_mass[:, None]
    m = np.zeros(n_nodes)
    np.add.at(m, cells.ravel(), w.ravel())
    return m
