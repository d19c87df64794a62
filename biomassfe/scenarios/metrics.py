"""Analysis of sampled hopper and silo discharges (pure numpy; no solver, no DOLFINx).

The hopper scenario samples a discharge and hands the arrays to these functions; everything is
SI (kg, s, m, m/s, kg/m^3). Samples may be irregular in time and noisy (a discharging granular
column surges, thesis sec. 3.4.3), and spatial fields may hold NaN where no material was.

* :func:`steady_window`: the steady part of the cumulative discharged mass m_t(t) and its slope
  q_m, "after eliminating the two ends of inception and decay" (thesis sec. 3.2.2);
  :func:`flow_stages`: the dual-linear m_t(t) of a surcharged hopper (sec. 3.4.5, Fig. 3.9a) or
  the stages of a silo discharge (sec. 3.3.1);
* :func:`is_arching` (sec. 3.3.2: over one order of magnitude below the flowing rate) and
  :func:`flow_has_stopped` (a cheap stop rule during a run);
* the Mass Flow Index MFI = v_w / v_c (sec. 4.3.1, Eq. 4.1): :func:`mass_flow_index_map`,
  :func:`representative_mfi`, :func:`flow_pattern`;
* :func:`outlet_profiles`: time-averaged density, speed and flux across the outlet (sec. 2.5.1,
  Fig. 2.11b);
* :func:`heap_angle`: the residual heap's slope in a silo, compared with phi_c (sec. 3.3.1);
* :func:`effective_solid_mass` and :func:`effective_solid_volume`: thesis Eqs. 6.3 and 6.4.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from typing import Literal

import numpy as np

__all__ = [
    "SteadyFlow",
    "steady_window",
    "flow_stages",
    "is_arching",
    "flow_has_stopped",
    "NO_MATERIAL",
    "WHITE",
    "BLACK",
    "REGION_C",
    "REGION_B",
    "REGION_NAMES",
    "MFIMap",
    "mass_flow_index_map",
    "representative_mfi",
    "mfi_diagnosis",
    "flow_pattern",
    "outlet_profiles",
    "heap_angle",
    "effective_solid_mass",
    "effective_solid_volume",
]


# ====================================================================== discharge curve m_t(t)
@dataclass(frozen=True, kw_only=True)
class SteadyFlow:
    """A steady part of a discharge curve m_t(t).

    Attributes:
        t0, t1: the window [s], times from the opening of the outlet.
        q: mass flow rate q_m [kg/s], least-squares slope of m over [t0, t1] (thesis sec. 3.2.2).
        q_std: spread (standard deviation) of the local rate inside the window [kg/s]; the local
            rate is the least-squares slope over the smoothing width ``smooth`` of
            :func:`steady_window`, so this measures surging (sec. 3.4.3), not the error of q.
        r2: coefficient of determination of the line over the window (NaN if m is constant).
        n: number of samples inside the window.
        m0: the fitted line's value at t0 [kg] (for plotting the line).
    """

    t0: float
    t1: float
    q: float
    q_std: float
    r2: float
    n: int
    m0: float = math.nan

    @property
    def duration(self) -> float:
        """t1 - t0 [s]."""
        return self.t1 - self.t0


def _check_series(t, m) -> tuple[np.ndarray, np.ndarray]:
    t = np.asarray(t, dtype=float)
    m = np.asarray(m, dtype=float)
    if t.ndim != 1 or m.shape != t.shape:
        raise ValueError(f"t and m must be 1-D arrays of one length; got shapes {t.shape} and "
                         f"{m.shape}")
    if t.size < 5:
        raise ValueError(f"need at least 5 samples of m(t) to find a steady window; got {t.size}")
    for name, a in (("t", t), ("m", m)):
        bad = np.flatnonzero(~np.isfinite(a))
        if bad.size:
            raise ValueError(f"{name} holds NaN or inf at index {int(bad[0])} "
                             f"({bad.size} value(s)); the discharge curve must be finite")
    dt = np.diff(t)
    bad = np.flatnonzero(dt <= 0.0)
    if bad.size:
        i = int(bad[0])
        raise ValueError(f"t must be strictly increasing; t[{i}] = {t[i]:g} s is followed by "
                         f"t[{i + 1}] = {t[i + 1]:g} s")
    return t, m


def _local_slope(u: np.ndarray, y: np.ndarray, half: int) -> np.ndarray:
    """Least-squares slope of y(u) over the samples i-half .. i+half (one-sided at the ends),
    for every i, from cumulative sums (no loop)."""
    n = u.size
    idx = np.arange(n)
    lo = np.clip(idx - half, 0, n - 1)
    hi = np.clip(idx + half, 0, n - 1) + 1
    uc = u - u.mean()
    yc = y - y.mean()

    def csum(a):
        return np.concatenate(([0.0], np.cumsum(a)))

    s1, su, sy = csum(np.ones(n)), csum(uc), csum(yc)
    suu, suy = csum(uc * uc), csum(uc * yc)
    k = s1[hi] - s1[lo]
    a_u, a_y = su[hi] - su[lo], sy[hi] - sy[lo]
    den = k * (suu[hi] - suu[lo]) - a_u * a_u
    num = k * (suy[hi] - suy[lo]) - a_u * a_y
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(den > 0.0, num / np.where(den > 0.0, den, 1.0), 0.0)


def _runs(mask: np.ndarray, max_gap: int) -> tuple[np.ndarray, np.ndarray]:
    """Start and stop (exclusive) indices of the True runs of ``mask``, runs separated by at
    most ``max_gap`` False samples merged."""
    d = np.diff(np.concatenate(([0], mask.astype(np.int8), [0])))
    starts = np.flatnonzero(d == 1)
    stops = np.flatnonzero(d == -1)
    if starts.size > 1:
        keep = (starts[1:] - stops[:-1]) > max_gap
        starts = starts[np.concatenate(([True], keep))]
        stops = stops[np.concatenate((keep, [True]))]
    return starts, stops


def _trim_pieces(mask: np.ndarray, s: int, e: int, min_piece: int) -> tuple[int, int]:
    """Shrink [s, e) so that it starts and ends with an unmerged True run of at least
    ``min_piece`` samples (unless no such run exists)."""
    starts, stops = _runs(mask[s:e], 0)
    long = np.flatnonzero(stops - starts >= min_piece)
    if long.size == 0:
        return s, e
    return s + int(starts[long[0]]), s + int(stops[long[-1]])


def _line_fit(t: np.ndarray, m: np.ndarray) -> tuple[float, float, float]:
    """(slope, value at t[0], r2) of the least-squares line through (t, m)."""
    tc = t - t.mean()
    stt = float(tc @ tc)
    if t.size < 2 or stt <= 0.0:
        return 0.0, float(m.mean()), math.nan
    q = float(tc @ (m - m.mean())) / stt
    res = m - (m.mean() + q * tc)
    sst = float(((m - m.mean()) ** 2).sum())
    r2 = 1.0 - float(res @ res) / sst if sst > 0.0 else math.nan
    return q, float(m.mean() + q * (t[0] - t.mean())), r2


@dataclass(frozen=True, kw_only=True)
class _Rates:
    tg: np.ndarray  # uniform grid [s]
    r: np.ndarray  # local rate on the grid [kg/s]
    h: float  # smoothing width [s]
    half: int  # half width in grid samples
    floor: float  # rate resolution [kg/s]


def _rates(t: np.ndarray, m: np.ndarray, smooth: float | None, floor_fraction: float) -> _Rates:
    duration = t[-1] - t[0]
    dt_med = float(np.median(np.diff(t)))
    n_grid = int(np.clip(round(duration / dt_med) + 1, 100, 4000))
    tg = np.linspace(t[0], t[-1], n_grid)
    mg = np.interp(tg, t, m)
    dg = tg[1] - tg[0]
    h = max(4.0 * dt_med, 0.03 * duration) if smooth is None else float(smooth)
    if not h > 0.0:
        raise ValueError(f"smooth must be > 0 s; got {smooth}")
    half = max(1, int(round(0.5 * h / dg)))
    r = _local_slope(tg, mg, half)
    # Rate resolution: the mean rate times floor_fraction, and three standard deviations of the
    # local slope due to the sample-to-sample noise of m (estimated from second differences).
    mean_rate = float(np.ptp(m)) / duration
    if m.size >= 3:
        d2 = np.diff(m, 2)
        sigma_m = 1.4826 * float(np.median(np.abs(d2 - np.median(d2)))) / math.sqrt(6.0)
    else:
        sigma_m = 0.0
    n_per_window = max(2.0, h / dt_med)
    sigma_r = sigma_m / (dt_med * math.sqrt(n_per_window ** 3 / 12.0))
    floor = max(floor_fraction * mean_rate, 3.0 * sigma_r, 1e-12)
    return _Rates(tg=tg, r=r, h=h, half=half, floor=floor)


def _window(t, m, i0: int, i1: int, rates: _Rates) -> SteadyFlow:
    """The SteadyFlow over grid samples i0 .. i1 - 1 (fit on the original samples)."""
    tg, r = rates.tg, rates.r
    t0, t1 = float(tg[i0]), float(tg[i1 - 1])
    sel = (t >= t0 - 1e-12 * max(1.0, abs(t0))) & (t <= t1 + 1e-12 * max(1.0, abs(t1)))
    if sel.sum() < 3:  # sparse samples: take the three nearest the window's centre
        near = np.argsort(np.abs(t - 0.5 * (t0 + t1)))[:3]
        sel = np.zeros(t.size, dtype=bool)
        sel[near] = True
    q, m0, r2 = _line_fit(t[sel], m[sel])
    t_first = float(t[sel][0])
    m0 = m0 + q * (t0 - t_first)
    rw = r[i0:i1]
    q_std = float(rw.std(ddof=1)) if rw.size > 1 else 0.0
    return SteadyFlow(t0=t0, t1=t1, q=q, q_std=q_std, r2=r2, n=int(sel.sum()), m0=m0)


def steady_window(
    t,
    m,
    *,
    rel_tol: float = 0.2,
    min_fraction: float = 0.1,
    min_duration: float | None = None,
    level_fraction: float = 0.25,
    smooth: float | None = None,
    max_gap: float | None = None,
    floor_fraction: float = 1e-3,
) -> SteadyFlow:
    """The steady part of a cumulative discharged-mass curve m_t(t) and its rate q_m.

    Thesis sec. 3.2.2: q_m is the slope of m_t(t) "after eliminating the two ends of inception
    and decay"; sec. 3.3.1 (silo stage 2) and 3.3.2 (arching, a near-zero slope).

    Rule, on m interpolated to a uniform grid (so that irregular sampling weighs by time):

    1. the local rate r(t) is the least-squares slope of m over a moving window of width
       ``smooth`` (default max(4 median sample spacings, 3 % of the record)), which damps surges
       shorter than that;
    2. the plateau is the longest sustained rate level that is not far below the highest
       sustained one. Candidate levels L are 80 quantiles of r; the samples with
       |r - L| <= max(rel_tol L, floor) form runs (runs separated by dips shorter than
       ``max_gap``, default 2 ``smooth``, merged); L is sustained when its longest run lasts
       at least ``min_duration``, by default ``min_fraction`` (10 %) of the record and at
       least 3 ``smooth``. Among the sustained levels at or above ``level_fraction`` (1/4)
       times the highest sustained level, the one with the longest run wins. So short
       start-up spills and overshoots are rejected (not sustained); in an arched hopper the
       plateau is the slow creep after the spill (the only sustained level); a hopper that
       emptied early keeps its flow even with a long idle tail after it (the tail's level is
       below a quarter of the flow's); and a silo's short first stage gives way to its longer
       stage 2 (sec. 3.3.1). ``floor`` is the rate resolution: ``floor_fraction`` times the
       mean rate of the record, or three standard deviations of r due to the sample noise of
       m, whichever is larger;
    3. q_p is re-centred on the median of r in that run and the band |r - q_p| <= rel_tol q_p
       recomputed; the steady window is its merged run overlapping the accepted one, less any
       end piece inside the band shorter than half ``smooth`` (a spill or an overshoot passing
       through the band on its way up or down). With the default ``rel_tol`` = 0.2 the window
       starts when the inception has reached 80 % of the plateau rate and ends when the decay
       has fallen to 80 % of it (the few samples of the ramp so included bias q by well under
       1 %); a record that ends before any decay keeps its last sample;
    4. q is the least-squares slope of the original samples inside [t0, t1].

    When no level is sustained that long (a curve that only accelerates or decays), the level
    with the longest run is used.

    Args:
        t: sample times [s], strictly increasing, from the opening of the outlet.
        m: cumulative discharged mass [kg] (non-decreasing in principle; noise allowed).
        rel_tol: half width of the band around the plateau rate, relative to it.
        min_fraction: minimum window length as a fraction of the record.
        min_duration: minimum window length [s], instead of the fractional rule.
        level_fraction: sustained levels below this fraction of the highest sustained one are
            not candidates (idle tails, creeping after the flow).
        smooth: width of the moving local-rate fit [s].
        max_gap: longest excursion out of the band that does not end the window [s].
        floor_fraction: rate resolution relative to the mean rate of the record.

    Returns:
        The :class:`SteadyFlow` of the window.

    Raises:
        ValueError: fewer than 5 samples, t not strictly increasing, NaN/inf in t or m, or
            options out of range.
    """
    t, m = _check_series(t, m)
    if not 0.0 < rel_tol < 1.0:
        raise ValueError(f"rel_tol must be in (0, 1); got {rel_tol}")
    if not 0.0 < min_fraction < 1.0:
        raise ValueError(f"min_fraction must be in (0, 1); got {min_fraction}")
    rates = _rates(t, m, smooth, floor_fraction)
    if min_duration is not None and not min_duration > 0.0:
        raise ValueError(f"min_duration must be > 0 s; got {min_duration}")
    if not 0.0 < level_fraction <= 1.0:
        raise ValueError(f"level_fraction must be in (0, 1]; got {level_fraction}")
    i0, i1 = _plateau(rates, rel_tol, min_fraction, max_gap, min_duration, level_fraction)
    return _window(t, m, i0, i1, rates)


def _level_runs(rates: _Rates, rel_tol: float, gap: int):
    """For 80 quantile levels L of the local rate: the longest merged run of samples with
    |r - L| <= max(rel_tol L, floor), as (levels, [(start, stop)], durations [s])."""
    tg, r = rates.tg, rates.r
    levels = np.unique(np.quantile(r, np.linspace(0.005, 0.995, 80)))
    runs = []
    for level in levels:
        hw = max(rel_tol * abs(level), rates.floor)
        s, e = _runs(np.abs(r - level) <= hw, gap)
        k = int(np.argmax(e - s)) if s.size else -1
        runs.append((int(s[k]), int(e[k])) if k >= 0 else (0, 0))
    lengths = np.array([tg[e - 1] - tg[s] if e > s else -1.0 for s, e in runs])
    return levels, runs, lengths


def _plateau(rates: _Rates, rel_tol: float, min_fraction: float, max_gap: float | None,
             min_duration: float | None = None, level_fraction: float = 0.25
             ) -> tuple[int, int]:
    tg, r = rates.tg, rates.r
    dg = tg[1] - tg[0]
    gap = int(round((2.0 * rates.h if max_gap is None else float(max_gap)) / dg))
    min_len = max(min_fraction * (tg[-1] - tg[0]), 3.0 * rates.h)
    if min_duration is not None:
        min_len = float(min_duration)
    min_len = min(min_len, 0.9 * (tg[-1] - tg[0]))

    levels, runs, lengths = _level_runs(rates, rel_tol, gap)
    sustained = np.flatnonzero(lengths >= min_len)
    if sustained.size:
        # the longest run among the sustained levels not far below the highest one
        top = levels[sustained[-1]]
        keep = sustained[levels[sustained] >= level_fraction * top] if top > 0 else sustained
        s, e = runs[int(keep[np.argmax(lengths[keep])])]
    else:
        s, e = runs[int(np.argmax(lengths))]
        if e <= s:
            return 0, tg.size
    # Re-centre on the plateau and take the band's run that overlaps the accepted one.
    for _ in range(2):
        q_p = float(np.median(r[s:e]))
        hw = max(rel_tol * abs(q_p), rates.floor)
        starts, stops = _runs(np.abs(r - q_p) <= hw, gap)
        overlap = np.minimum(stops, e) - np.maximum(starts, s)
        if starts.size == 0 or overlap.max() <= 0:
            break
        k = int(np.argmax(overlap))
        s, e = int(starts[k]), int(stops[k])
    # A merged run must not begin or end with a brief passage through the band (a spill or
    # overshoot crossing it): drop end pieces shorter than half the smoothing width.
    s, e = _trim_pieces(np.abs(r - q_p) <= hw, s, e, rates.half + 1)
    if e - s < 2:
        e = min(tg.size, s + 2)
        s = e - 2
    return s, e


def flow_stages(
    t,
    m,
    *,
    max_stages: int = 2,
    flow_fraction: float = 0.5,
    min_rate_change: float = 0.1,
    min_improvement: float = 0.5,
    min_stage_fraction: float = 0.1,
    **window_options,
) -> list[SteadyFlow]:
    """Split the steady part of m_t(t) into linear stages (thesis sec. 3.4.5, Fig. 3.9a: the
    dual-linear discharge of a surcharged hopper; sec. 3.3.1: the stages of a silo).

    Rule: the main plateau q_p is the window of :func:`steady_window` (``window_options`` are
    passed on). The flowing part is that window joined with the runs of every other sustained
    rate level (outside q_p +- rel_tol q_p, at or above ``flow_fraction`` q_p) that overlap or
    touch it; levels and runs are those of :func:`steady_window`, and sustained here means
    lasting ``min_stage_fraction`` of the record and 3 smoothing widths. So a faster or slower
    stage is added, while the inception and the decay, which pass through each level briefly,
    are not. Inside, continuous piecewise-linear least squares adds breakpoints one at a time
    at the best place (stages at least as long as above); a breakpoint is kept only when it
    cuts the squared misfit by at least ``min_improvement`` (relative) and the rates on its two
    sides differ by at least ``min_rate_change`` relative to the larger. Each stage's q is then
    the least-squares slope of the samples inside it. A decay slow enough to hold a rate within
    +-rel_tol for a whole stage length (an exponential with a time constant above ~2.5 stage
    lengths) counts as a stage.

    Args:
        t, m: as for :func:`steady_window` [s], [kg].
        max_stages: the most stages returned (1 gives the flowing part as one stage; 3 for a
            silo's stages 1-3, sec. 3.3.1).
        flow_fraction: slowest stage kept, relative to the main plateau rate.
        min_rate_change: smallest relative rate change between stages.
        min_improvement: smallest relative cut of the squared misfit per breakpoint.
        min_stage_fraction: shortest stage, relative to the record.
        window_options: keyword options of :func:`steady_window`.

    Returns:
        The stages in time order (one when a breakpoint does not pay off).
    """
    t, m = _check_series(t, m)
    if int(max_stages) < 1:
        raise ValueError(f"max_stages must be >= 1; got {max_stages}")
    rel_tol = float(window_options.get("rel_tol", 0.2))
    if not 0.0 < flow_fraction < 1.0:
        raise ValueError(f"flow_fraction must be in (0, 1); got {flow_fraction}")
    main = steady_window(t, m, **window_options)
    rates = _rates(t, m, window_options.get("smooth"), window_options.get("floor_fraction", 1e-3))
    tg = rates.tg
    dg = tg[1] - tg[0]
    mg = np.interp(tg, t, m)
    gap_s = window_options.get("max_gap")
    gap = int(round((2.0 * rates.h if gap_s is None else float(gap_s)) / dg))
    i0m = int(np.searchsorted(tg, main.t0))
    i1m = int(np.searchsorted(tg, main.t1, side="right"))
    # The flowing part: the main window joined with the runs of other sustained rate levels
    # that overlap or touch it; inception and decay pass through levels too briefly.
    min_len = max(min_stage_fraction * (tg[-1] - tg[0]), 3.0 * rates.h)
    levels, runs, lengths = _level_runs(rates, rel_tol, gap)
    s, e = i0m, i1m
    grown = True
    while grown:
        grown = False
        for level, (a, b), length in zip(levels, runs, lengths, strict=True):
            if (length < min_len or level < flow_fraction * main.q or b <= a
                    or abs(level - main.q) <= rel_tol * abs(main.q)):  # the main stage itself
                continue
            if a <= e + gap and b >= s - gap and (a < s or b > e):
                s, e, grown = min(s, a), max(e, b), True
    if int(max_stages) == 1 or e - s < 6:
        return [_window(t, m, s, e, rates)]

    # Greedy continuous piecewise-linear fit on (a subsample of) the grid.
    stride = max(1, (e - s) // 1000)
    ug = tg[s:e:stride]
    yg = mg[s:e:stride]
    cand = ug[(ug - ug[0] >= min_len) & (ug[-1] - ug >= min_len)]
    if cand.size > 300:
        cand = cand[:: cand.size // 300 + 1]

    def fit(breaks):
        cols = [np.ones_like(ug), ug - ug[0]] + [np.maximum(ug - b, 0.0) for b in breaks]
        x = np.column_stack(cols)
        coef, *_ = np.linalg.lstsq(x, yg, rcond=None)
        res = yg - x @ coef
        return float(res @ res), coef

    breaks: list[float] = []
    sse, _ = fit(breaks)
    while len(breaks) + 1 < int(max_stages) and cand.size:
        best = None
        for b in cand:
            edges = np.sort(np.array(breaks + [b, ug[0], ug[-1]]))
            if np.diff(edges).min() < min_len:
                continue
            sse_b, coef_b = fit(breaks + [float(b)])
            if best is None or sse_b < best[0]:
                best = (sse_b, coef_b, float(b))
        if best is None:
            break
        sse_b, coef_b, b = best
        new_breaks = sorted(breaks + [b])
        _, coef_sorted = fit(new_breaks)
        rates_seg = np.cumsum(coef_sorted[1:])
        j = new_breaks.index(b)
        q_left, q_right = rates_seg[j], rates_seg[j + 1]
        change = abs(q_right - q_left) / max(abs(q_left), abs(q_right), 1e-300)
        if sse_b > (1.0 - min_improvement) * sse or change < min_rate_change:
            break
        breaks, sse = new_breaks, sse_b

    bounds = [tg[s]] + breaks + [tg[e - 1]]
    out = []
    for a, b in zip(bounds[:-1], bounds[1:], strict=True):
        i_a = int(np.searchsorted(tg, a))
        i_b = int(np.searchsorted(tg, b, side="right"))
        out.append(_window(t, m, i_a, max(i_b, i_a + 2), rates))
    return out


def is_arching(q_m: float, q_reference: float, *, factor: float = 10.0) -> bool:
    """True when q_m is more than ``factor`` times below the flowing reference rate.

    Thesis sec. 3.3.2 and 4.3.2: a continuum model never stops completely, but a rate "over one
    magnitude" below the flowing one means the hopper has arched.

    Args:
        q_m: measured rate [kg/s].
        q_reference: rate of the flowing hopper [kg/s], > 0 (e.g. Eq. 4.5).
        factor: the ratio, > 1 (10: one order of magnitude).
    """
    q_m, q_reference = float(q_m), float(q_reference)
    if not math.isfinite(q_m):
        raise ValueError(f"q_m must be finite; got {q_m}")
    if not (math.isfinite(q_reference) and q_reference > 0.0):
        raise ValueError(f"q_reference must be a finite rate > 0 kg/s; got {q_reference}")
    if not factor > 1.0:
        raise ValueError(f"factor must be > 1; got {factor}")
    return q_m * factor < q_reference


def flow_has_stopped(t, m, *, window: float, rate: float) -> bool:
    """True when, over the last ``window`` seconds, m rose at less than ``rate`` kg/s.

    A stop rule evaluated often during a run: it reads only the last sample and m interpolated
    at t[-1] - window (a binary search), so it costs O(log n). False while the record is
    shorter than ``window``.

    Args:
        t: sample times [s], increasing.
        m: cumulative discharged mass [kg].
        window: look-back time [s], > 0.
        rate: rate below which the flow counts as stopped [kg/s], >= 0.
    """
    if not window > 0.0:
        raise ValueError(f"window must be > 0 s; got {window}")
    if not rate >= 0.0:
        raise ValueError(f"rate must be >= 0 kg/s; got {rate}")
    t = np.asarray(t, dtype=float)
    m = np.asarray(m, dtype=float)
    if t.size < 2:
        return False
    t_start = t[-1] - window
    if t_start < t[0]:
        return False
    i = int(np.searchsorted(t, t_start))
    if i == 0:
        m_start = m[0]
    else:
        w = (t_start - t[i - 1]) / (t[i] - t[i - 1])
        m_start = m[i - 1] + w * (m[i] - m[i - 1])
    rise = float(m[-1] - m_start)
    if not math.isfinite(rise):
        raise ValueError("m holds NaN or inf in the look-back window")
    return rise < rate * window


# ====================================================================== Mass Flow Index
NO_MATERIAL = 0
"""Region code: no material at the wall (or anywhere) at that height."""
WHITE = 1
"""Region code: white anomaly (centre not flowing: not started or discharged; wall negative)."""
BLACK = 2
"""Region code: black anomaly (MFI > 1, the centre slower than the wall)."""
REGION_C = 3
"""Region code: region C, both flowing; the meaningful MFI (thesis sec. 4.3.1)."""
REGION_B = 4
"""Region code: region B, the arch-shaped layer: centre flowing, wall not started yet."""
REGION_NAMES = {
    NO_MATERIAL: "no material",
    WHITE: "white anomaly",
    BLACK: "black anomaly",
    REGION_C: "region C",
    REGION_B: "region B (arch layer)",
}


@dataclass(frozen=True, eq=False, kw_only=True)
class MFIMap:
    """The MFI map of thesis sec. 4.3.1 (Fig. 4.3c, d): MFI over time and normalised height.

    Attributes:
        t: sample times (n_t,) [s].
        z: normalised heights (n_z,) [-], 0 at the outlet, 1 at the top of the hopper part.
        mfi: v_w / v_c (n_t, n_z) [-]; NaN where a speed is missing or v_c <= 0. It is kept in
            anomaly cells too; ``region`` says which values are meaningful.
        region: codes (n_t, n_z): :data:`NO_MATERIAL` 0, :data:`WHITE` 1, :data:`BLACK` 2,
            :data:`REGION_C` 3, :data:`REGION_B` 4.
        v_reference: characteristic centre-line speed of the run [m/s] (90th percentile).
        t_initiation: time the flow was initiated [s] (NaN if it never was).
    """

    t: np.ndarray
    z: np.ndarray
    mfi: np.ndarray
    region: np.ndarray
    v_reference: float = math.nan
    t_initiation: float = math.nan


def mass_flow_index_map(
    t,
    z,
    v_wall,
    v_centre,
    *,
    centre_fraction: float = 0.1,
    wall_fraction: float = 0.02,
    floor_fraction: float = 0.01,
    reference_speed: float | None = None,
    after_initiation: bool = True,
    t_initiation: float | None = None,
) -> MFIMap:
    """The MFI map v_w / v_c over time and normalised height (thesis sec. 4.3.1, Eq. 4.1).

    Speeds are total speeds (the thesis uses |v|, not v_z, which understates v_w), averaged over
    the wall band and the centre-line band of each height; NaN where no material is there.

    Thresholds. The centre-line speed varies with height (in a wedge it scales roughly with the
    inverse of the local width), so "flowing" is judged per height: V_c(z) is the 90th
    percentile over time of v_c at that height and V the 90th percentile over the whole map
    (``reference_speed`` overrides V). The centre flows when
    v_c >= max(centre_fraction V_c(z), floor_fraction V); the wall moves when
    v_w >= max(wall_fraction V_c(z), floor_fraction V).

    Regions (in this order):

    * :data:`NO_MATERIAL`: no wall speed (no material at the wall at that height);
    * :data:`WHITE`: no centre speed while the wall has material (the centre line already
      discharged, region D); or the centre not flowing when it has flowed earlier at that
      height (discharged, D) or when v_w <= v_c (both trivial); or v_w < 0 (a fluctuating wall,
      negative MFI); and, with ``after_initiation``, every sample before the flow was initiated
      (the first time the centre flows at any height, or ``t_initiation``);
    * :data:`BLACK`: MFI > 1: the centre slower than the wall, i.e. the centre has not started
      (region A, top part early on) or is slower than the wall;
    * :data:`REGION_B`: the centre flows, the wall does not move yet but will later at that
      height: the arch-shaped layer between flowing and resting material (MFI ~ 0);
    * :data:`REGION_C`: the centre flows and the wall moves, or the wall never moves at that
      height during the run: a dead zone at the wall is funnel flow itself (Fig. 4.3c: MFI near
      zero everywhere) and belongs to the average.

    Args:
        t: sample times (n_t,) [s], strictly increasing.
        z: normalised heights (n_z,) in [0, 1].
        v_wall, v_centre: total speeds (n_t, n_z) [m/s], NaN where no material.
        centre_fraction, wall_fraction, floor_fraction: the thresholds above.
        reference_speed: V [m/s] instead of the map's 90th percentile.
        after_initiation: mark the samples before the initiation white (the thesis extracts the
            MFI "since the flow was initiated").
        t_initiation: the initiation time [s] instead of the detected one.
    """
    t = np.asarray(t, dtype=float)
    z = np.asarray(z, dtype=float)
    vw = np.asarray(v_wall, dtype=float)
    vc = np.asarray(v_centre, dtype=float)
    if t.ndim != 1 or z.ndim != 1:
        raise ValueError(f"t and z must be 1-D; got shapes {t.shape} and {z.shape}")
    shape = (t.size, z.size)
    for name, a in (("v_wall", vw), ("v_centre", vc)):
        if a.shape != shape:
            raise ValueError(f"{name} must have shape (n_t, n_z) = {shape}; got {a.shape}")
    if t.size < 1 or z.size < 1:
        raise ValueError("need at least one time and one height")
    if not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0):
        raise ValueError("t must be finite and strictly increasing")
    if not np.all(np.isfinite(z)) or z.min() < -1e-9 or z.max() > 1.0 + 1e-9:
        raise ValueError(f"z must be normalised heights in [0, 1]; got [{z.min()}, {z.max()}]")

    has_w, has_c = np.isfinite(vw), np.isfinite(vc)
    finite_c = vc[has_c]
    if reference_speed is not None:
        v_ref = float(reference_speed)
        if not (math.isfinite(v_ref) and v_ref > 0.0):
            raise ValueError(f"reference_speed must be > 0 m/s; got {reference_speed}")
    else:
        v_ref = float(np.percentile(finite_c, 90)) if finite_c.size else 0.0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN heights
        v_z = np.nanpercentile(np.where(has_c, vc, np.nan), 90, axis=0)
    v_z = np.where(np.isfinite(v_z), v_z, 0.0)
    floor = max(floor_fraction * v_ref, 1e-300)
    thr_c = np.maximum(centre_fraction * v_z, floor)[None, :]
    thr_w = np.maximum(wall_fraction * v_z, floor)[None, :]

    c_flow = has_c & (np.where(has_c, vc, 0.0) >= thr_c) & (v_ref > 0.0)
    w_move = has_w & (np.where(has_w, vw, 0.0) >= thr_w)
    # the centre has flowed at this height before sample i; the wall moves after sample i
    c_before = np.zeros(shape, dtype=bool)
    c_before[1:] = np.logical_or.accumulate(c_flow, axis=0)[:-1]
    w_later = np.zeros(shape, dtype=bool)
    w_later[:-1] = np.logical_or.accumulate(w_move[::-1], axis=0)[::-1][1:]

    with np.errstate(invalid="ignore", divide="ignore"):
        mfi = np.where(has_w & has_c & (vc > 0.0), vw / np.where(vc > 0.0, vc, 1.0), np.nan)
    both = has_w & has_c
    vw0 = np.where(has_w, vw, 0.0)
    vc0 = np.where(has_c, vc, 0.0)
    region = np.select(
        [
            ~has_w,
            ~has_c,
            both & ~c_flow & c_before,
            both & ~c_flow & (vw0 > vc0),
            both & ~c_flow,
            both & (vw0 < 0.0),
            both & (vw0 > vc0),
            both & ~w_move & w_later,
        ],
        [NO_MATERIAL, WHITE, WHITE, BLACK, WHITE, WHITE, BLACK, REGION_B],
        default=REGION_C,
    ).astype(np.int8)

    any_flow = np.flatnonzero(c_flow.any(axis=1))
    t_init = float(t[any_flow[0]]) if any_flow.size else math.nan
    if t_initiation is not None:
        t_init = float(t_initiation)
    if after_initiation:
        before = t < t_init if math.isfinite(t_init) else np.ones(t.size, dtype=bool)
        region[before[:, None] & (region != NO_MATERIAL)] = WHITE
    return MFIMap(t=t, z=z, mfi=mfi, region=region, v_reference=v_ref, t_initiation=t_init)


def _cell_widths(x: np.ndarray) -> np.ndarray:
    if x.size == 1:
        return np.ones(1)
    mid = 0.5 * (x[1:] + x[:-1])
    edges = np.concatenate(([x[0]], mid, [x[-1]]))
    return np.diff(edges)


def mfi_diagnosis(mfi_map: MFIMap) -> dict:
    """Counts of each region and, when region C is empty, the reason in words.

    Returns:
        ``{"counts": {region name: cells}, "reason": str | None}``.
    """
    reg = mfi_map.region
    counts = {name: int((reg == code).sum()) for code, name in REGION_NAMES.items()}
    reason = None
    n_c = int(((reg == REGION_C) & np.isfinite(mfi_map.mfi)).sum())
    if n_c == 0:
        if (reg == NO_MATERIAL).all():
            reason = "region C is empty: no material in the hopper part at any sample"
        elif not math.isfinite(mfi_map.t_initiation):
            reason = ("region C is empty: the centre line never flowed (arched, or the run "
                      "ended before the flow was initiated)")
        elif counts[REGION_NAMES[REGION_B]] > 0:
            reason = ("region C is empty: where the centre flowed the wall had not started yet "
                      "(only the arch layer B and anomalies)")
        else:
            reason = "region C is empty: every flowing cell is an anomaly (MFI > 1 or v_w < 0)"
    return {"counts": counts, "reason": reason}


def representative_mfi(mfi_map: MFIMap) -> float:
    """The representative MFI of a run: the mean of the MFI over region C only (thesis sec.
    4.3.1), weighted by the time and height each sample stands for (irregular samples).

    Returns:
        The MFI [-], or NaN when region C is empty; then a ``RuntimeWarning`` says why (also
        available from :func:`mfi_diagnosis`). No value is invented.
    """
    mask = (mfi_map.region == REGION_C) & np.isfinite(mfi_map.mfi)
    if not mask.any():
        warnings.warn(mfi_diagnosis(mfi_map)["reason"], RuntimeWarning, stacklevel=2)
        return math.nan
    w = _cell_widths(np.asarray(mfi_map.t))[:, None] * _cell_widths(np.asarray(mfi_map.z))[None, :]
    w = np.where(mask, w, 0.0)
    if w.sum() <= 0.0:
        w = mask.astype(float)
    return float((w * np.where(mask, mfi_map.mfi, 0.0)).sum() / w.sum())


def flow_pattern(mfi: float, threshold: float = 0.3) -> Literal["mass flow", "funnel flow"]:
    """"mass flow" when MFI > threshold, else "funnel flow" (thesis sec. 4.3.1; Eq. 4.3 asks
    MFI > 0.3 for a mass-flow design, so MFI = 0.3 exactly is funnel flow).

    Raises:
        ValueError: MFI is NaN (region C empty: the flow pattern is undetermined).
    """
    mfi = float(mfi)
    if not math.isfinite(mfi):
        raise ValueError(f"MFI must be finite to name a flow pattern; got {mfi} (region C empty?)")
    return "mass flow" if mfi > threshold else "funnel flow"


# ====================================================================== outlet profiles
def outlet_profiles(t, x, density, v_y, window: tuple[float, float], *, edges=None,
                    half_width: float | None = None) -> dict:
    """Time-averaged profiles across the outlet (thesis sec. 2.5.1, Fig. 2.11b).

    Over the samples with window[0] <= t <= window[1], each weighted by the time it stands for:

    * ``density`` [kg/m^3]: mean bulk density of the samples with material (NaN ignored);
    * ``speed`` [m/s]: mean downward speed -v_y of the samples with material;
    * ``flux`` [kg/s/m^2]: mean of rho (-v_y), a sample without material counting as zero flux
      (nothing passes). This is rho |v| wherever the flow is downward, as at a discharging
      outlet; upward motion counts negative so that the integral is the net discharge;
    * ``density_norm``, ``speed_norm``, ``flux_norm``: each divided by its maximum, as the
      thesis plots them;
    * ``flux_per_depth`` [kg/s/m]: the bin sum of ``flux`` times the bin widths over x. The bin
      edges are ``edges`` or, by default, midway between centres with the outer edges half a
      spacing beyond the end centres (exact for uniform bins (k + 1/2) W / (2 n)). It covers
      the bins given: the caller multiplies by the out-of-plane depth, and by 2 for a half
      model;
    * ``x`` [m], ``half_width`` [m] (``half_width``, else the outermost edge), ``window`` [s],
      ``n_samples``.

    Args:
        t: sample times (n_t,) [s].
        x: bin centres (n_x,) [m] from the centre line, increasing.
        density: bulk density (n_t, n_x) [kg/m^3], NaN where no material.
        v_y: vertical velocity (n_t, n_x) [m/s], negative downward, NaN allowed.
        window: (t0, t1) [s], the averaging window (the steady window).
        edges: optional bin edges (n_x + 1,) [m].
        half_width: half outlet width W/2 [m] for normalising x in plots.
    """
    t = np.asarray(t, dtype=float)
    x = np.asarray(x, dtype=float)
    rho = np.asarray(density, dtype=float)
    vy = np.asarray(v_y, dtype=float)
    if t.ndim != 1 or x.ndim != 1 or x.size < 1:
        raise ValueError(f"t and x must be 1-D and non-empty; got shapes {t.shape}, {x.shape}")
    for name, a in (("density", rho), ("v_y", vy)):
        if a.shape != (t.size, x.size):
            raise ValueError(f"{name} must have shape (n_t, n_x) = {(t.size, x.size)}; "
                             f"got {a.shape}")
    if x.size > 1 and np.any(np.diff(x) <= 0):
        raise ValueError("x (bin centres) must be strictly increasing")
    t0, t1 = (float(v) for v in window)
    if not t1 >= t0:
        raise ValueError(f"window must satisfy t0 <= t1; got {window}")
    sel = (t >= t0) & (t <= t1)
    if not sel.any():
        raise ValueError(f"no sample inside the window [{t0:g}, {t1:g}] s "
                         f"(samples span [{t.min():g}, {t.max():g}] s)")
    ts = t[sel]
    w = _cell_widths(ts) if ts.size > 1 else np.ones(1)
    if w.sum() <= 0.0:
        w = np.ones_like(ts)
    r, v = rho[sel], -vy[sel]
    has = np.isfinite(r) & np.isfinite(v)
    wm = w[:, None] * has
    with np.errstate(invalid="ignore", divide="ignore"):
        dens = (wm * np.where(has, r, 0.0)).sum(0) / wm.sum(0)
        speed = (wm * np.where(has, v, 0.0)).sum(0) / wm.sum(0)
    flux = (w[:, None] * np.where(has, r * v, 0.0)).sum(0) / w.sum()

    if edges is None:
        if x.size == 1:
            raise ValueError("one bin needs its edges= to integrate the flux")
        mid = 0.5 * (x[1:] + x[:-1])
        e = np.concatenate(([x[0] - (mid[0] - x[0])], mid, [x[-1] + (x[-1] - mid[-1])]))
    else:
        e = np.asarray(edges, dtype=float)
        if e.shape != (x.size + 1,) or np.any(np.diff(e) <= 0):
            raise ValueError(f"edges must be {x.size + 1} increasing values; got {e.shape}")
    flux_per_depth = float((flux * np.diff(e)).sum())

    def norm(a):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            mx = np.nanmax(np.abs(a)) if np.isfinite(a).any() else math.nan
        return a / mx if mx and math.isfinite(mx) else np.full_like(a, np.nan)

    return {
        "x": x,
        "half_width": float(half_width) if half_width is not None else float(np.abs(e).max()),
        "density": dens,
        "speed": speed,
        "flux": flux,
        "density_norm": norm(dens),
        "speed_norm": norm(speed),
        "flux_norm": norm(flux),
        "flux_per_depth": flux_per_depth,
        "window": (t0, t1),
        "n_samples": int(sel.sum()),
    }


# ====================================================================== residual heap
def heap_angle(x, y, *, x_min: float, x_max: float) -> float:
    """Slope angle of a residual heap's free surface in a silo after the flow stopped [deg].

    Thesis sec. 3.3.1: the angle between the residual material's surface and the silo floor
    fluctuates around phi_c (the angle of repose). The angle is the arctangent of the
    least-squares slope of y on x over the free-surface points with x_min <= x <= x_max,
    taken as an absolute angle from the horizontal.

    Args:
        x, y: free-surface points [m] (x horizontal, y vertical).
        x_min, x_max: the horizontal range used (away from the outlet edge and the wall) [m].
    """
    x = np.asarray(x, dtype=float).ravel()
    y = np.asarray(y, dtype=float).ravel()
    if x.shape != y.shape:
        raise ValueError(f"x and y must have one length; got {x.size} and {y.size}")
    if not x_max > x_min:
        raise ValueError(f"x_max must be > x_min; got [{x_min}, {x_max}]")
    sel = np.isfinite(x) & np.isfinite(y) & (x >= x_min) & (x <= x_max)
    if sel.sum() < 2 or np.ptp(x[sel]) <= 0.0:
        raise ValueError(f"need at least 2 free-surface points at distinct x in "
                         f"[{x_min:g}, {x_max:g}] m; got {int(sel.sum())}")
    slope, _, _ = _line_fit(x[sel], y[sel])
    return float(np.degrees(np.arctan(abs(slope))))


# ====================================================================== moisture (chapter 6)
MAX_MOISTURE = 5.0
"""Largest accepted moisture content (dry basis, 500 %): larger values are taken for a
percentage passed by mistake."""


def _check_mc(moisture_content) -> np.ndarray:
    mc = np.asarray(moisture_content, dtype=float)
    if not np.all(np.isfinite(mc)) or np.any(mc < 0.0) or np.any(mc > MAX_MOISTURE):
        raise ValueError(f"moisture_content must be a finite fraction in [0, {MAX_MOISTURE:g}] "
                         f"(0.3 = 30 %, dry basis as in thesis Eq. 6.3); got {moisture_content}")
    return mc


def _out(a: np.ndarray):
    return float(a) if np.ndim(a) == 0 else a


def effective_solid_mass(m, moisture_content):
    """Effective discharged solid mass m_t^s = m_t / (1 + MC) (thesis Eq. 6.3) [kg].

    Also applies to a rate (kg/s). ``moisture_content`` is a fraction (0.3 = 30 %), water mass
    per solid mass.
    """
    mc = _check_mc(moisture_content)
    return _out(np.asarray(m, dtype=float) / (1.0 + mc))


def effective_solid_volume(V, m, moisture_content, rho_w: float = 1000.0):
    """Effective discharged solid volume V_t^s = V_t - (m_t MC / (1 + MC)) / rho_w (thesis
    Eq. 6.4) [m^3]: the discharged volume less the volume of its water.

    The thesis prints m_T in Eq. 6.4; it is read here as the mass discharged with V_t (the same
    instant), so that V_t^s(t) is a time series like Eq. 6.3.

    Args:
        V: discharged volume [m^3].
        m: discharged mass at the same instants [kg].
        moisture_content: fraction (0.3 = 30 %).
        rho_w: density of water [kg/m^3], > 0.
    """
    mc = _check_mc(moisture_content)
    if not (math.isfinite(rho_w) and rho_w > 0.0):
        raise ValueError(f"rho_w must be a density > 0 kg/m^3; got {rho_w}")
    V = np.asarray(V, dtype=float)
    m = np.asarray(m, dtype=float)
    return _out(V - (m * mc / (1.0 + mc)) / rho_w)
