"""Nodal forces of linear triangles: internal (stress divergence) and boundary pressure.

Internal force of node ``a`` (tension-positive Cauchy stress ``sigma`` constant in the cell,
one-point rule, volume ``V`` = ``A depth`` or ``2 pi r_c A``)::

    f_int[a] = V (sigma . grad N_a)                     (in-plane components)
             + V sigma_tt N_a(centroid) / r_c  e_r      (axisymmetric hoop term, N_a = 1/3)

The solver assembles ``f = f_ext - f_int`` by scatter-add into one ``(nodes, 2)`` array.
Each cell's mean stress may be replaced by another value (``mean``), which is how the
anti-locking pressure average of :mod:`biomassfe.solver.anti_locking` and the bulk viscosity
enter the force without touching the material state.
"""

from __future__ import annotations

import math

import numba
import numpy as np

TWO_PI = 2.0 * math.pi


@numba.njit(cache=True)
def subtract_internal_force(x, cells, stress, mean, axisymmetric, depth, f):
    """``f[a] -= f_int[a]`` for all cells, in place.

    Args:
        x: ``(nodes, 2)`` current coordinates, m.
        cells: ``(cells, 3)`` counter-clockwise node indices.
        stress: ``(cells, 3, 3)`` Cauchy stress, Pa, tension positive.
        mean: ``(cells,)`` mean stress ``tr(sigma)/3`` to use instead of the cell's own
            (Pa, tension positive); pass ``stress``'s own mean for the plain element.
        axisymmetric, depth: as in :func:`biomassfe.fem.kernels.kinematics.cell_geometry`.
        f: ``(nodes, 2)`` force accumulator, N (per ``depth`` of slice, or per full
            revolution for axisymmetric meshes).
    """
    for e in range(cells.shape[0]):
        i, j, k = cells[e, 0], cells[e, 1], cells[e, 2]
        x1, y1 = x[i, 0], x[i, 1]
        x2, y2 = x[j, 0], x[j, 1]
        x3, y3 = x[k, 0], x[k, 1]
        a2 = (x2 - x1) * (y3 - y1) - (x3 - x1) * (y2 - y1)
        shift = mean[e] - (stress[e, 0, 0] + stress[e, 1, 1] + stress[e, 2, 2]) / 3.0
        sxx = stress[e, 0, 0] + shift
        syy = stress[e, 1, 1] + shift
        stt = stress[e, 2, 2] + shift
        sxy = stress[e, 0, 1]
        if axisymmetric:
            rc = (x1 + x2 + x3) / 3.0
            w = TWO_PI * rc * 0.5  # V / (2A): the gradients below carry 1/(2A)
            hoop = TWO_PI * 0.5 * a2 * stt / 3.0  # V sigma_tt N_a / r_c
        else:
            w = depth * 0.5
            hoop = 0.0
        b1x, b1y = y2 - y3, x3 - x2
        b2x, b2y = y3 - y1, x1 - x3
        b3x, b3y = y1 - y2, x2 - x1
        f[i, 0] -= w * (sxx * b1x + sxy * b1y) + hoop
        f[i, 1] -= w * (sxy * b1x + syy * b1y)
        f[j, 0] -= w * (sxx * b2x + sxy * b2y) + hoop
        f[j, 1] -= w * (sxy * b2x + syy * b2y)
        f[k, 0] -= w * (sxx * b3x + sxy * b3y) + hoop
        f[k, 1] -= w * (sxy * b3x + syy * b3y)


def add_pressure(x: np.ndarray, facets: np.ndarray, pressure: float, axisymmetric: bool,
                 depth: float, f: np.ndarray) -> float:
    """Add the nodal forces of a pressure on boundary facets (a follower load), in place.

    Args:
        x: ``(nodes, 2)`` current coordinates, m.
        facets: ``(k, 2)`` node pairs ordered with the material on their left (the outward
            normal of ``(a, b)`` is ``(dy, -dx) / |ab|``).
        pressure: Pa, positive pushing into the material (a surcharge).
        axisymmetric, depth: as for the internal force; axisymmetric facets are weighted with
            ``2 pi r`` exactly for a linear ``r`` along the facet.
        f: ``(nodes, 2)`` force accumulator.

    Returns:
        The total force magnitude along the inward normals (N), for bookkeeping.
    """
    if len(facets) == 0 or pressure == 0.0:
        return 0.0
    a, b = facets[:, 0], facets[:, 1]
    d = x[b] - x[a]
    # -p * outward normal * length = p * (-dy, dx)
    t = pressure * np.stack([-d[:, 1], d[:, 0]], axis=1)
    if axisymmetric:
        ra, rb = x[a, 0], x[b, 0]
        wa = TWO_PI * (2.0 * ra + rb) / 6.0
        wb = TWO_PI * (ra + 2.0 * rb) / 6.0
    else:
        wa = wb = np.full(len(facets), 0.5 * depth)
    np.add.at(f, a, t * wa[:, None])
    np.add.at(f, b, t * wb[:, None])
    return float(np.sum(np.linalg.norm(t, axis=1) * (wa + wb)))
