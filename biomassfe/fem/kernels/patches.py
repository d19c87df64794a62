"""Cell patches for the anti-locking mean dilatation, and their sums over MPI ranks.

Linear triangles lock when the flow is isochoric: one volume constraint per triangle is more
than the mesh can meet. Taking the volumetric strain rate constant over *patches* of two
triangles (a mean-dilatation quadrilateral made of a triangle pair, Nagtegaal, Parks & Rice
1974) leaves about one constraint per node, as a mean-dilatation Q4 mesh has. The patch mean
is an orthogonal projection (applying it twice changes nothing), so the pressure the material
model holds and the pressure in the nodal forces agree; averaging over node stars instead
does not have that property, which starves the free surface of a frictional material of
pressure (see :mod:`biomassfe.solver.anti_locking`).

Pairs are found on the global mesh (so the discretisation does not depend on the number of
ranks): cells are visited bottom-up, row by row, and each unpaired cell is paired with the
unpaired neighbour across its longest edge available (the best-shaped quadrilateral); a cell
left alone joins the patch of its neighbour across its longest edge (a patch of three).
"""

from __future__ import annotations

import numba
import numpy as np


def cell_neighbours(cells: np.ndarray, n_points: int) -> np.ndarray:
    """``(cells, 3)`` index of the cell across edge ``k`` (opposite vertex ``k``), -1 on the
    boundary."""
    cells = np.asarray(cells, dtype=np.int64)
    nc = len(cells)
    # edge k joins vertices (k+1, k+2): the edge opposite vertex k
    a = cells[:, [1, 2, 0]].ravel()
    b = cells[:, [2, 0, 1]].ravel()
    key = np.minimum(a, b) * n_points + np.maximum(a, b)
    order = np.argsort(key, kind="stable")
    ks = key[order]
    same = np.flatnonzero(ks[1:] == ks[:-1])
    nb = np.full(3 * nc, -1, dtype=np.int64)
    i, j = order[same], order[same + 1]
    nb[i] = j // 3
    nb[j] = i // 3
    return nb.reshape(nc, 3)


@numba.njit(cache=True)
def _pair(visit, nbr, elen):
    nc = nbr.shape[0]
    patch = -np.ones(nc, dtype=np.int64)
    n = 0
    for i in visit:
        if patch[i] >= 0:
            continue
        best, best_len = -1, -1.0
        for k in range(3):
            j = nbr[i, k]
            if j >= 0 and patch[j] < 0 and elen[i, k] > best_len:
                best, best_len = j, elen[i, k]
        patch[i] = n
        if best >= 0:
            patch[best] = n
        n += 1
    # singles join the patch across their longest edge
    size = np.zeros(n, dtype=np.int64)
    for i in range(nc):
        size[patch[i]] += 1
    for i in visit:
        if size[patch[i]] != 1:
            continue
        best, best_len = -1, -1.0
        for k in range(3):
            j = nbr[i, k]
            if j >= 0 and elen[i, k] > best_len:
                best, best_len = j, elen[i, k]
        if best >= 0:
            size[patch[i]] = 0
            patch[i] = patch[best]
            size[patch[best]] += 1
    return patch


def pair_cells(cells: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Patch index of every cell (``(cells,)``, numbered 0.. without gaps); see the module."""
    cells = np.asarray(cells, dtype=np.int64)
    points = np.asarray(points, dtype=float)
    if len(cells) == 0:
        return np.zeros(0, dtype=np.int64)
    nbr = cell_neighbours(cells, len(points))
    p = points[cells]
    elen = np.stack([np.linalg.norm(p[:, (k + 2) % 3] - p[:, (k + 1) % 3], axis=1)
                     for k in range(3)], axis=1)
    c = p.mean(axis=1)
    scale = float(np.ptp(points, axis=0).max()) or 1.0
    # bottom-up rows of about one cell height, left to right inside a row
    h = np.sqrt(2.0 * np.abs(np.median(0.5 * np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]))))
    row = np.floor((c[:, 1] - c[:, 1].min()) / max(h, 1e-12 * scale))
    visit = np.lexsort((c[:, 0], row)).astype(np.int64)
    patch = _pair(visit, nbr, elen)
    _, compact = np.unique(patch, return_inverse=True)
    return compact.astype(np.int64)


@numba.njit(cache=True)
def _sum_pairs(index, weights, values, n, out):
    for p in range(n):
        out[p, 0] = 0.0
        out[p, 1] = 0.0
    for e in range(index.shape[0]):
        p = index[e]
        out[p, 0] += weights[e]
        out[p, 1] += weights[e] * values[e]


@numba.njit(cache=True)
def _gather_means(index, sums, out):
    for e in range(index.shape[0]):
        p = index[e]
        w = sums[p, 0]
        out[e] = sums[p, 1] / w if w > 0.0 else 0.0


class PatchSums:
    """Sums of cell values over patches whose cells may lie on several ranks.

    Args:
        comm: the MPI communicator.
        patch: ``(cells,)`` global patch index of each owned cell of this rank.

    ``sums(values)`` returns ``(local patches, k)`` totals over all ranks, summed in rank order
    (so every rank holding a patch gets bit-identical totals); ``cell_means(weights, values)``
    the weighted patch mean back on each local cell.
    """

    def __init__(self, comm, patch: np.ndarray):
        self.comm = comm
        self.ids, self.index = np.unique(np.asarray(patch, dtype=np.int64), return_inverse=True)
        self.n = len(self.ids)
        self.plan: list[tuple[int, np.ndarray]] = []
        if comm is not None and comm.size > 1:
            everyone = comm.allgather(self.ids)
            for r, ids in enumerate(everyone):
                if r == comm.rank:
                    continue
                shared, mine, _ = np.intersect1d(self.ids, ids, assume_unique=True,
                                                 return_indices=True)
                if len(shared):
                    self.plan.append((r, mine.astype(np.int64)))

    def sums(self, values: np.ndarray) -> np.ndarray:
        values = np.asarray(values, dtype=float)
        two_d = values.ndim == 2
        v = values if two_d else values[:, None]
        own = np.zeros((self.n, v.shape[1]))
        for c in range(v.shape[1]):
            own[:, c] = np.bincount(self.index, weights=v[:, c], minlength=self.n)
        total = self._exchange(own) if self.plan else own
        return total if two_d else total[:, 0]

    def _exchange(self, own: np.ndarray) -> np.ndarray:
        """Totals over ranks of per-patch partial sums ``(patches, k)``, in rank order."""
        from mpi4py import MPI

        k = own.shape[1]
        received = {}
        requests = []
        for r, idx in self.plan:
            buf = np.empty((len(idx), k))
            received[r] = buf
            requests.append(self.comm.Irecv(buf, source=r, tag=77))
        sends = [np.ascontiguousarray(own[idx]) for _, idx in self.plan]
        for (r, _), buf in zip(self.plan, sends, strict=True):
            requests.append(self.comm.Isend(buf, dest=r, tag=77))
        MPI.Request.Waitall(requests)
        # total over ranks in rank order, identical on every rank holding the patch
        total = np.zeros_like(own)
        parts = sorted([(self.comm.rank, None)] + list(self.plan), key=lambda p: p[0])
        for r, idx in parts:
            if idx is None:
                total += own
            else:
                total[idx] += received[r]
        return total

    def cell_means(self, weights: np.ndarray, values: np.ndarray,
                   out: np.ndarray | None = None) -> np.ndarray:
        """``sum(w v) / sum(w)`` over each cell's patch, returned per local cell."""
        sums = np.empty((self.n, 2))
        _sum_pairs(self.index, np.ascontiguousarray(weights, dtype=float),
                   np.ascontiguousarray(values, dtype=float), self.n, sums)
        if self.plan:
            sums = self._exchange(sums)
        if out is None:
            out = np.empty(len(self.index))
        _gather_means(self.index, sums, out)
        return out
