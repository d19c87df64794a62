"""Denoised loading paths: what a replay drives the model with when the driving channel is noisy.

A recording's prescribed quantity (the driven axial stress of an oedometer, the shear strain of
a simple-shear test, a recorded normal stress) is read by a transducer like every other
channel, with noise. Replayed row by row, every noisy reversal of the driven quantity is a small
unload-reload cycle, and a hypoplastic model ratchets along them: in a load hold its stress or
strain drifts, in shear its void ratio compacts where the material dilates. The physics the
model then shows is manufactured from the noise.

So a replay drives the model with a *denoised path* instead (:func:`denoise_path`): a
continuous piecewise-linear function of time with corners where the data show events (the
start and end of holds, reversals, rate steps), held exactly constant where the data hold, and
within the noise of the recorded values elsewhere. It is found in three steps:

1. The noise deviation ``sigma`` of the channel is estimated from the departures of each row
   from the straight line through its neighbours (:func:`biomassfe.lab.replay.noise_level`;
   corners are left out by the median).
2. The rows are split into straight segments by optimal partitioning (least squares of a line
   per segment, in units of ``sigma**2``, plus a penalty of :data:`PENALTY_PER_LOG_ROW`
   ``* ln(rows)`` per segment: a corner is kept only where it explains clearly more than the
   noise, in the spirit of the Bayesian information criterion). Segments are at least
   :data:`MIN_SEGMENT_ROWS` rows long.
3. A continuous piecewise-linear least-squares fit with a corner at each break (where the
   straight lines of the two segments meet, between their rows) gives the path. A segment
   whose change is within :data:`HOLD_SE` standard errors of zero is a hold: its two corners
   are tied to one value and refitted.

Left as recorded: a channel of a recording without times that never reverses (monotonic: the
model cannot ratchet on it, and without times the rows need not be equally spaced along the
path, as in a digitised curve, so that their scatter is not noise), one whose noise is below
:data:`MIN_RELATIVE_NOISE` of its range (a noise-free recording, or one written with ten
digits) and one with fewer than ``replay.NOISE_MIN_ROWS`` rows. The results are cached (a fit
replays the same recording hundreds of times).
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass

import numpy as np

#: penalty of one more segment, in units of ln(rows) x sigma**2 (BIC: about 3 free numbers per
#: segment: its break, offset and slope)
PENALTY_PER_LOG_ROW = 3.0
#: the shortest segment, rows
MIN_SEGMENT_ROWS = 3
#: a segment whose change is within this many standard errors of zero is held constant
HOLD_SE = 3.0
#: channels whose noise deviation is below this share of their range are not denoised
MIN_RELATIVE_NOISE = 1e-5
_CACHE_SIZE = 256


@dataclass(frozen=True, kw_only=True)
class DenoisedPath:
    """A denoised loading path (see the module docstring).

    Attributes:
        values: the path at every row (the recorded values where ``applied`` is False).
        applied: whether the path was denoised.
        noise: the estimated noise deviation of the recorded values.
        corners: times of the corners between straight segments.
        holds: number of segments held constant.
        rms: root mean square of recorded minus denoised values (about ``noise`` when the
            path fits).
        reason: why the path was left as recorded ("" where it was denoised).
    """

    values: np.ndarray
    applied: bool
    noise: float
    corners: tuple[float, ...] = ()
    holds: int = 0
    rms: float = 0.0
    reason: str = ""

    @property
    def segments(self) -> int:
        return len(self.corners) + 1

    def describe(self, unit: str = "") -> str:
        """One line for a report."""
        u = f" {unit}" if unit else ""
        if not self.applied:
            return f"as recorded ({self.reason})"
        return (f"noise {self.noise:.3g}{u}: {self.segments} straight segments, "
                f"{self.holds} held constant, recorded - denoised RMS {self.rms:.3g}{u}")


_cache: dict[bytes, DenoisedPath] = {}


def denoise_path(values, times=None, breaks=()) -> DenoisedPath:
    """The denoised path of a driving channel sampled at ``times`` (None: a recording without
    times, rows taken one unit apart).

    See the module docstring. ``values`` and ``times`` are one-dimensional and of one length;
    times must increase. ``breaks``: rows that start a new stage (a corner is put at the row
    before each, where the stage changed, and no straight segment spans it).
    """
    v = np.asarray(values, dtype=float)
    t = np.arange(v.size, dtype=float) if times is None else np.asarray(times, dtype=float)
    if v.shape != t.shape or v.ndim != 1:
        raise ValueError("denoise_path: values and times must be 1-d arrays of one length")
    forced = tuple(sorted({int(b) for b in breaks if 1 <= int(b) <= v.size - 1}))
    key = hashlib.blake2b(v.tobytes() + b"|" + t.tobytes() + b"|" + repr(forced).encode()
                          + (b"t" if times is not None else b"r"), digest_size=16).digest()
    hit = _cache.get(key)
    if hit is None:
        hit = _denoise(v, t, forced, timed=times is not None)
        if len(_cache) >= _CACHE_SIZE:
            _cache.pop(next(iter(_cache)))
        _cache[key] = hit
    return hit


def _denoise(v: np.ndarray, t: np.ndarray, forced: tuple[int, ...] = (), *,
             timed: bool = True) -> DenoisedPath:
    from biomassfe.lab.replay import NOISE_MIN_ROWS, noise_level

    m = v.size
    if m < NOISE_MIN_ROWS:
        return DenoisedPath(values=v.copy(), applied=False, noise=0.0,
                            reason=f"{m} rows, fewer than {NOISE_MIN_ROWS} to estimate the "
                            "noise")
    if not (np.isfinite(v).all() and np.isfinite(t).all()) or (np.diff(t) <= 0).any():
        return DenoisedPath(values=v.copy(), applied=False, noise=0.0,
                            reason="non-finite values or times not increasing")
    dv = np.diff(v)
    if not timed and not forced and ((dv >= 0).all() or (dv <= 0).all()):
        return DenoisedPath(values=v.copy(), applied=False, noise=0.0,
                            reason="monotonic: no reversal to ratchet on")
    sigma = noise_level(v, t)
    scale = float(np.ptp(v))
    if scale <= 0.0 or sigma < MIN_RELATIVE_NOISE * scale:
        return DenoisedPath(values=v.copy(), applied=False, noise=sigma,
                            reason=f"noise below {MIN_RELATIVE_NOISE:g} of the range")
    y = (v - float(v.mean())) / scale
    x = (t - t[0]) / (t[-1] - t[0])
    s = sigma / scale
    breaks = _partition(x, y, s, PENALTY_PER_LOG_ROW * math.log(m), forced)
    knots = _refine_knots(x, y, _knot_times(x, y, breaks, forced), breaks, forced)
    fit, holds = _spline_fit(x, y, knots, s)
    out = fit * scale + float(v.mean())
    rms = float(np.sqrt(np.mean((out - v) ** 2)))
    corners = tuple(float(t[0] + k * (t[-1] - t[0])) for k in knots[1:-1])
    return DenoisedPath(values=out, applied=True, noise=sigma, corners=corners, holds=holds,
                        rms=rms)


def _partition(x: np.ndarray, y: np.ndarray, s: float, beta: float,
               forced: tuple[int, ...] = ()) -> list[int]:
    """First rows of the segments after the first (optimal partitioning with pruning).

    Cost of a segment: the residual sum of squares of its least-squares line over ``s**2``,
    plus ``beta``. No segment spans a row of ``forced`` (each starts a segment); a piece
    between two of them shorter than :data:`MIN_SEGMENT_ROWS` is one segment.
    """
    m = x.size
    L = MIN_SEGMENT_ROWS
    zero = np.zeros(1)
    P = {name: np.concatenate([zero, np.cumsum(a)]) for name, a in
         (("x", x), ("y", y), ("xx", x * x), ("xy", x * y), ("yy", y * y))}
    inv_s2 = 1.0 / (s * s)
    F = np.full(m + 1, np.inf)
    F[0] = -beta
    last = np.zeros(m + 1, dtype=int)
    bounds = [0, *forced, m]
    cand = np.zeros(0, dtype=int)  # segment starts still worth trying
    for a, b in zip(bounds[:-1], bounds[1:], strict=True):
        # the piece of rows a .. b-1 between forced breaks: segments start at a or later
        cand = np.zeros(0, dtype=int)
        short = b - a < L
        for j in range(a + 1, b + 1):
            if short:
                if j < b:
                    continue
                i = np.array([a])
            else:
                if j - a < L:
                    continue
                if F[j - L] < np.inf and j - L >= a:
                    cand = np.append(cand, j - L)
                i = cand
            n = (j - i).astype(float)
            Sx = P["x"][j] - P["x"][i]
            Sy = P["y"][j] - P["y"][i]
            sxx = P["xx"][j] - P["xx"][i] - Sx * Sx / n
            sxy = P["xy"][j] - P["xy"][i] - Sx * Sy / n
            syy = P["yy"][j] - P["yy"][i] - Sy * Sy / n
            sse = np.maximum(syy - sxy * sxy / np.maximum(sxx, 1e-300), 0.0) * inv_s2
            cost = F[i] + sse
            k = int(np.argmin(cost))
            F[j] = cost[k] + beta
            last[j] = i[k]
            if not short:
                # pruning (PELT): a start whose cost already exceeds the best never wins later
                cand = i[cost <= F[j]]
    starts = []
    j = m
    while j > 0:
        j = last[j]
        if j > 0:
            starts.append(j)
    return sorted(starts)


def _line(x: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    A = np.vstack([np.ones_like(x), x]).T
    (a, b), *_ = np.linalg.lstsq(A, y, rcond=None)
    return float(a), float(b)


def _knot_times(x: np.ndarray, y: np.ndarray, breaks: list[int],
                forced: tuple[int, ...] = ()) -> np.ndarray:
    """Corner times: where the lines of neighbouring segments meet, kept between the last row
    of one segment and the first of the next; at the row before a forced break (the last row
    of a stage)."""
    bounds = [0, *breaks, x.size]
    lines = [_line(x[a:b], y[a:b]) if b - a >= 2 else (float(y[a]), 0.0)
             for a, b in zip(bounds[:-1], bounds[1:], strict=True)]
    knots = [x[0]]
    for k, b in enumerate(breaks):
        if b in forced:
            knots.append(float(x[b - 1]) if b - 1 > 0 else 0.5 * (x[0] + x[1]))
            continue
        (a1, b1), (a2, b2) = lines[k], lines[k + 1]
        lo, hi = x[b - 1], x[b]
        xi = (a2 - a1) / (b1 - b2) if b1 != b2 else 0.5 * (lo + hi)
        knots.append(float(np.clip(xi, lo, hi)) if math.isfinite(xi) else 0.5 * (lo + hi))
    knots.append(x[-1])
    return np.asarray(knots)


#: a corner is moved to where the fit is best within this many rows of its first guess
REFINE_ROWS = 6


def _refine_knots(x: np.ndarray, y: np.ndarray, knots: np.ndarray, breaks: list[int],
                  forced: tuple[int, ...] = ()) -> np.ndarray:
    """Corner times moved, one at a time, to where the continuous fit of the rows between the
    neighbouring corners is best (the partition puts a break at a row, the event lies
    anywhere between rows)."""
    knots = knots.copy()
    for _ in range(2):
        for k, b in enumerate(breaks, start=1):
            if b in forced:
                continue
            lo, hi = knots[k - 1], knots[k + 1]
            a = max(b - 1 - REFINE_ROWS, 0)
            z = min(b + REFINE_ROWS, x.size - 1)
            grid = np.linspace(x[a], x[z], 4 * (z - a) + 1)
            grid = grid[(grid > lo) & (grid < hi)]
            if grid.size == 0:
                continue
            m = (x >= lo) & (x <= hi)
            xs, ys = x[m], y[m]
            best, arg = np.inf, knots[k]
            for g in grid:
                B = _hat_basis(xs, np.array([lo, g, hi]))
                c, *_ = np.linalg.lstsq(B, ys, rcond=None)
                r = float(np.sum((B @ c - ys) ** 2))
                if r < best:
                    best, arg = r, g
            knots[k] = arg
    return knots


def _hat_basis(x: np.ndarray, knots: np.ndarray) -> np.ndarray:
    """Piecewise-linear (hat) basis: B[i, k] is the weight of knot ``k`` at ``x[i]``."""
    K = knots.size
    j = np.clip(np.searchsorted(knots, x, side="right") - 1, 0, K - 2)
    w = (x - knots[j]) / (knots[j + 1] - knots[j])
    B = np.zeros((x.size, K))
    rows = np.arange(x.size)
    B[rows, j] = 1.0 - w
    B[rows, j + 1] = w
    return B


def _spline_fit(x: np.ndarray, y: np.ndarray, knots: np.ndarray, s: float
                ) -> tuple[np.ndarray, int]:
    """Continuous piecewise-linear least squares, holds tied (module docstring, step 3).

    A segment is a hold where the change of its own rows' least-squares line over its span is
    within :data:`HOLD_SE` standard errors (``s / sqrt(sum (x - mean x)**2)`` times the span)
    of zero.
    """
    K = knots.size
    group = np.zeros(K, dtype=int)
    holds = 0
    for k in range(K - 1):
        m = (x >= knots[k]) & (x <= knots[k + 1])
        xs, ys = x[m], y[m]
        sxx = float(np.sum((xs - xs.mean()) ** 2)) if xs.size > 2 else 0.0
        held = False
        if sxx > 0.0:
            slope = float(np.sum((xs - xs.mean()) * (ys - ys.mean()))) / sxx
            span = knots[k + 1] - knots[k]
            held = abs(slope) * span <= HOLD_SE * s * span / math.sqrt(sxx)
        holds += int(held)
        group[k + 1] = group[k] + (0 if held else 1)
    G = np.zeros((K, int(group[-1]) + 1))
    G[np.arange(K), group] = 1.0
    B = _hat_basis(x, knots)
    c, *_ = np.linalg.lstsq(B @ G, y, rcond=None)
    out = B @ (G @ c)
    # a hold is exactly constant (interpolation between two equal values can differ in the
    # last bit, and a reversal of 1e-17 is still a reversal to a model)
    j = np.clip(np.searchsorted(knots, x, side="right") - 1, 0, K - 2)
    flat = group[j] == group[j + 1]
    out[flat] = c[group[j[flat]]]
    return out, int(holds)
