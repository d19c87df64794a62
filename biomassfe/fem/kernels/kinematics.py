"""Kinematics of linear triangles at their one quadrature point (the centroid), in numba.

The explicit solver keeps the mesh as plain arrays (``x`` node coordinates ``(nodes, 2)``,
``v`` nodal velocities, ``cells`` ``(cells, 3)`` counter-clockwise node indices) and recomputes
the shape-function gradients from the current coordinates every step (updated Lagrangian). For
a linear triangle with vertices ``1, 2, 3`` and twice its signed area ``2A``::

    dN1/dx = (y2 - y3) / 2A     dN1/dy = (x3 - x2) / 2A     (and cyclically)

so the velocity gradient ``L = sum_a v_a (x) grad N_a`` is constant in the cell. Plane strain
has ``L_zz = 0``; axisymmetric ``(r, z)`` meshes add the hoop rate ``L_tt = v_r / r`` at the
centroid (the mean of the nodal radial velocities over the centroid radius), exact for the
volume rate of the one-point rule ``V = 2 pi r_c A``: ``d ln V / dt = tr D``.

Everything is SI; ``D`` and ``W`` are ``(cells, 3, 3)`` with index 2 the out-of-plane (plane
strain ``z``) or hoop direction, as the constitutive plugins expect.
"""

from __future__ import annotations

import math

import numba
import numpy as np

TWO_PI = 2.0 * math.pi


@numba.njit(cache=True)
def cell_geometry(x, cells, axisymmetric, depth, area, volume, altitude, centroid):
    """Area, volume, smallest altitude and centroid of every cell, in place.

    Args:
        x: ``(nodes, 2)`` coordinates, m.
        cells: ``(cells, 3)`` node indices.
        axisymmetric: ``(r, z)`` coordinates; the volume is ``2 pi r_c A``, else ``A depth``.
        depth: out-of-plane thickness of a plane-strain slice, m.
        area, volume, altitude: ``(cells,)`` outputs (signed area, m^2; m^3; m).
        centroid: ``(cells, 2)`` output.

    Returns:
        The index of the first cell with a non-positive area (inverted or collapsed), or -1.
    """
    bad = -1
    for e in range(cells.shape[0]):
        i, j, k = cells[e, 0], cells[e, 1], cells[e, 2]
        x1, y1 = x[i, 0], x[i, 1]
        x2, y2 = x[j, 0], x[j, 1]
        x3, y3 = x[k, 0], x[k, 1]
        a2 = (x2 - x1) * (y3 - y1) - (x3 - x1) * (y2 - y1)
        area[e] = 0.5 * a2
        cx = (x1 + x2 + x3) / 3.0
        centroid[e, 0] = cx
        centroid[e, 1] = (y1 + y2 + y3) / 3.0
        volume[e] = (TWO_PI * cx if axisymmetric else depth) * 0.5 * a2
        l1 = (x2 - x3) ** 2 + (y2 - y3) ** 2
        l2 = (x3 - x1) ** 2 + (y3 - y1) ** 2
        l3 = (x1 - x2) ** 2 + (y1 - y2) ** 2
        lmax = math.sqrt(max(l1, max(l2, l3)))
        altitude[e] = a2 / lmax if lmax > 0.0 else 0.0
        if a2 <= 0.0 and bad < 0:
            bad = e
    return bad


@numba.njit(cache=True)
def velocity_gradient(x, v, cells, axisymmetric, depth, D, W, volume, trace):
    """Rate of deformation ``D``, spin ``W``, volume and ``tr D`` of every cell, in place.

    ``x`` is the configuration in which the gradients are taken (the solver passes the
    mid-step configuration), ``v`` the nodal velocities. ``D``, ``W``: ``(cells, 3, 3)``;
    ``volume``, ``trace``: ``(cells,)``. Returns the index of the first cell with a
    non-positive area, or -1.
    """
    bad = -1
    for e in range(cells.shape[0]):
        i, j, k = cells[e, 0], cells[e, 1], cells[e, 2]
        x1, y1 = x[i, 0], x[i, 1]
        x2, y2 = x[j, 0], x[j, 1]
        x3, y3 = x[k, 0], x[k, 1]
        a2 = (x2 - x1) * (y3 - y1) - (x3 - x1) * (y2 - y1)
        if a2 <= 0.0:
            if bad < 0:
                bad = e
            a2 = 1e-300
        inv = 1.0 / a2
        b1x, b1y = (y2 - y3) * inv, (x3 - x2) * inv
        b2x, b2y = (y3 - y1) * inv, (x1 - x3) * inv
        b3x, b3y = (y1 - y2) * inv, (x2 - x1) * inv
        u1, w1 = v[i, 0], v[i, 1]
        u2, w2 = v[j, 0], v[j, 1]
        u3, w3 = v[k, 0], v[k, 1]
        lxx = u1 * b1x + u2 * b2x + u3 * b3x
        lxy = u1 * b1y + u2 * b2y + u3 * b3y
        lyx = w1 * b1x + w2 * b2x + w3 * b3x
        lyy = w1 * b1y + w2 * b2y + w3 * b3y
        if axisymmetric:
            rc = (x1 + x2 + x3) / 3.0
            ltt = (u1 + u2 + u3) / (3.0 * rc) if rc > 0.0 else 0.0
            volume[e] = TWO_PI * rc * 0.5 * a2
        else:
            ltt = 0.0
            volume[e] = depth * 0.5 * a2
        sxy = 0.5 * (lxy + lyx)
        wxy = 0.5 * (lxy - lyx)
        D[e, 0, 0] = lxx
        D[e, 1, 1] = lyy
        D[e, 2, 2] = ltt
        D[e, 0, 1] = sxy
        D[e, 1, 0] = sxy
        D[e, 0, 2] = 0.0
        D[e, 2, 0] = 0.0
        D[e, 1, 2] = 0.0
        D[e, 2, 1] = 0.0
        W[e, 0, 1] = wxy
        W[e, 1, 0] = -wxy
        trace[e] = lxx + lyy + ltt
    return bad


@numba.njit(cache=True)
def mean_stress(stress, out):
    """``out[e] = tr(stress[e]) / 3`` (Pa, tension positive)."""
    for e in range(stress.shape[0]):
        out[e] = (stress[e, 0, 0] + stress[e, 1, 1] + stress[e, 2, 2]) / 3.0


@numba.njit(cache=True)
def scatter_cell_to_nodes(cells, values, out):
    """``out[a] += values[e] / 3`` for every node ``a`` of every cell ``e`` (``out`` zeroed by
    the caller). ``values``: ``(cells, k)``; ``out``: ``(nodes, k)``."""
    k = values.shape[1]
    for e in range(cells.shape[0]):
        for a in range(3):
            n = cells[e, a]
            for c in range(k):
                out[n, c] += values[e, c] / 3.0


@numba.njit(cache=True)
def nodes_to_cell_mean(cells, nodal, out):
    """``out[e] = mean of nodal[a]`` over the three nodes of cell ``e`` (``nodal`` 1-D)."""
    for e in range(cells.shape[0]):
        out[e] = (nodal[cells[e, 0]] + nodal[cells[e, 1]] + nodal[cells[e, 2]]) / 3.0


@numba.njit(cache=True)
def replace_dilatation(D, new_trace):
    """Set ``tr D`` of every cell to ``new_trace`` keeping the deviator (the anti-locking
    B-bar step: ``D <- dev D + new_trace / 3 I``)."""
    for e in range(D.shape[0]):
        shift = (new_trace[e] - (D[e, 0, 0] + D[e, 1, 1] + D[e, 2, 2])) / 3.0
        D[e, 0, 0] += shift
        D[e, 1, 1] += shift
        D[e, 2, 2] += shift


def zeros_tensor(n: int) -> np.ndarray:
    """A ``(n, 3, 3)`` float array of zeros (the layout the plugins take)."""
    return np.zeros((n, 3, 3))


@numba.njit(cache=True)
def explicit_velocity_update(v, f, inv_mass, dt, alpha, free):
    """``v += dt f_d / m`` with Cundall's local damping ``f_d = f - alpha |f| sign(v)`` on the
    components where ``free`` (``(nodes, 2)`` bool) is True; in place."""
    for a in range(v.shape[0]):
        w = dt * inv_mass[a]
        for c in range(2):
            fc = f[a, c]
            if alpha > 0.0 and free[a, c]:
                vc = v[a, c]
                if vc > 0.0:
                    fc -= alpha * abs(fc)
                elif vc < 0.0:
                    fc += alpha * abs(fc)
            v[a, c] += w * fc


@numba.njit(cache=True)
def smallest_angle(x, cells):
    """The smallest interior angle over all cells, degrees (0 for a collapsed cell; 180 for no
    cells). The smallest angle of a triangle lies opposite its shortest edge: sin = 2A / (b c)
    with b, c the two longer edges."""
    best = 1.0  # the largest cosine seen: cos(theta_min)
    for e in range(cells.shape[0]):
        i, j, k = cells[e, 0], cells[e, 1], cells[e, 2]
        l1 = (x[j, 0] - x[k, 0]) ** 2 + (x[j, 1] - x[k, 1]) ** 2
        l2 = (x[k, 0] - x[i, 0]) ** 2 + (x[k, 1] - x[i, 1]) ** 2
        l3 = (x[i, 0] - x[j, 0]) ** 2 + (x[i, 1] - x[j, 1]) ** 2
        a = min(l1, min(l2, l3))
        c = max(l1, max(l2, l3))
        b = l1 + l2 + l3 - a - c
        if b <= 0.0 or c <= 0.0:
            return 0.0
        cos = (b + c - a) / (2.0 * math.sqrt(b * c))
        if cos > best or e == 0:
            best = cos
    if cells.shape[0] == 0:
        return 180.0
    return math.degrees(math.acos(min(max(best, -1.0), 1.0)))


@numba.njit(cache=True)
def distortion_time(v, cells, altitude):
    """The shortest time in which a cell's nodes, moving apart at their current relative
    speed, would travel its smallest altitude: ``min_e altitude_e / max_ab |v_a - v_b|``
    (inf when nothing moves), and that cell."""
    best = math.inf
    where = -1
    for e in range(cells.shape[0]):
        dv = 0.0
        for p in range(3):
            a, b = cells[e, p], cells[e, (p + 1) % 3]
            d = (v[a, 0] - v[b, 0]) ** 2 + (v[a, 1] - v[b, 1]) ** 2
            if d > dv:
                dv = d
        if dv > 0.0:
            t = altitude[e] / math.sqrt(dv)
            if t < best:
                best = t
                where = e
    return best, where
