"""Analysis of sampled discharges (biomassfe.scenarios.metrics) on synthetic, seeded signals whose
exact answer is known: each test states its source and tolerance."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

from biomassfe.scenarios import metrics as M

Q = 3.0  # kg/s, the plateau rate (about Eq. 4.5 for W = 60 mm, sec. 2.5.2)
T_IN = 0.5  # s, end of the quadratic inception
T_DEC = 7.0  # s, start of the exponential decay
TAU = 0.5  # s, decay time


def rate_true(t):
    """Inception (linear ramp of the rate: quadratic m), plateau, exponential decay."""
    r = Q * np.clip(t / T_IN, 0.0, 1.0)
    return np.where(t > T_DEC, Q * np.exp(-(t - T_DEC) / TAU), r)


def surging_discharge(rng, t, amplitude=0.02, scale_noise=0.005):
    """m(t) integrated from the true rate times (1 + amplitude xi), xi an AR(1) surge with unit
    variance and a correlation time of ~10 samples, plus the 5 g readability of the thesis's
    balance (sec. 3.2.2) as white noise on m."""
    e = rng.standard_normal(t.size)
    xi = np.empty(t.size)
    xi[0] = e[0]
    a = 0.9
    for i in range(1, t.size):
        xi[i] = a * xi[i - 1] + math.sqrt(1 - a * a) * e[i]
    r = rate_true(t) * (1.0 + amplitude * xi)
    m = np.concatenate(([0.0], np.cumsum(0.5 * (r[1:] + r[:-1]) * np.diff(t))))
    return m + rng.normal(0.0, scale_noise, t.size)


def irregular_times(rng, n=800, t_end=10.0):
    t = np.sort(rng.uniform(0.0, t_end, n))
    t[0] = 0.0
    return t


# ---------------------------------------------------------------------- steady window
@pytest.mark.parametrize("seed", [1, 2, 3])
def test_steady_window_inception_plateau_decay(seed):
    # analytic: slope 3 kg/s on [0.5, 7.0] s; tolerance 1 % on q, 0.2 s on the bounds
    rng = np.random.default_rng(seed)
    t = irregular_times(rng)
    m = surging_discharge(rng, t)
    w = M.steady_window(t, m)
    assert w.q == pytest.approx(Q, rel=0.01)
    assert abs(w.t0 - T_IN) < 0.2
    assert abs(w.t1 - T_DEC) < 0.2
    # the surge itself moves the realised mean rate by ~0.45 % (1 sigma); against the slope
    # over the true window of the same noisy record the window costs less than 0.2 %
    true = (t >= T_IN) & (t <= T_DEC)
    assert w.q == pytest.approx(np.polyfit(t[true], m[true], 1)[0], rel=0.002)
    assert w.r2 > 0.999
    assert 0.0 < w.q_std < 0.1 * Q
    assert w.n == int(((t >= w.t0) & (t <= w.t1)).sum())


def test_steady_window_no_decay_keeps_the_end():
    # the run ended at 6 s, before the decay: the window runs to the last sample
    rng = np.random.default_rng(4)
    t = irregular_times(rng)
    m = surging_discharge(rng, t)
    keep = t <= 6.0
    w = M.steady_window(t[keep], m[keep])
    assert w.q == pytest.approx(Q, rel=0.01)
    assert abs(w.t0 - T_IN) < 0.2
    assert w.t1 == pytest.approx(t[keep][-1], abs=0.05)


def test_steady_window_emptied_early_with_idle_tail():
    # flow 3 kg/s until 2 s, decay tau = 0.2 s, then 8 s idle: the window is the flow
    t = np.linspace(0.0, 10.0, 1001)
    r = np.where(t < 2.0, Q * np.clip(t / T_IN, 0, 1), Q * np.exp(-(t - 2.0) / 0.2))
    m = np.concatenate(([0.0], np.cumsum(0.5 * (r[1:] + r[:-1]) * np.diff(t))))
    w = M.steady_window(t, m)
    assert w.q == pytest.approx(Q, rel=0.01)
    assert abs(w.t0 - T_IN) < 0.2 and abs(w.t1 - 2.0) < 0.2
    # asking for 3 s of steady flow there is none: the idle tail is what lasts
    assert M.steady_window(t, m, min_duration=3.0).q < 1e-3


def test_steady_window_silo_stage_2():
    # sec. 3.3.1: a silo's m_t(t) has 3 stages and q_m is the slope of stage 2. Synthetic:
    # 5 kg/s over 0.3-1.5 s (the column above the outlet drops out), 2 kg/s until 5 s (the
    # funnel), then an exponential decay (tau = 1 s) to the residual heap; q within 1 %
    t = np.linspace(0.0, 10.0, 1001)
    r = np.where(t < 1.5, 5.0 * np.clip(t / 0.3, 0, 1),
                 np.where(t < 5.0, 2.0, 2.0 * np.exp(-(t - 5.0))))
    m = np.concatenate(([0.0], np.cumsum(0.5 * (r[1:] + r[:-1]) * np.diff(t))))
    w = M.steady_window(t, m)
    assert w.q == pytest.approx(2.0, rel=0.01)
    assert abs(w.t0 - 1.5) < 0.2 and abs(w.t1 - 5.0) < 0.3


def test_steady_window_heavy_surging_and_start_spill():
    # 30 % periodic surges (dense packing, sec. 3.4.3) and a spill at opening (6 kg/s peak):
    # the surge averages out (q within 1.5 %), the spill is not part of the window
    t = np.linspace(0.0, 10.0, 1001)
    r = rate_true(t) * (1.0 + 0.3 * np.sin(2 * np.pi * t / 0.6))
    r = r + 6.0 * np.exp(-(((t - 0.2) / 0.1) ** 2))
    m = np.concatenate(([0.0], np.cumsum(0.5 * (r[1:] + r[:-1]) * np.diff(t))))
    w = M.steady_window(t, m)
    assert w.q == pytest.approx(Q, rel=0.015)
    assert 0.3 < w.t0 < 0.8
    assert abs(w.t1 - T_DEC) < 0.3
    assert w.q_std > 0.1 * Q  # the surge shows in the local spread


def test_steady_window_arched_hopper():
    # sec. 3.3.2: 20 g spill after opening, then a creep of 0.1 g/s; q must stay tiny
    rng = np.random.default_rng(5)
    t = np.linspace(0.0, 5.0, 501)
    m = 0.02 * (1.0 - np.exp(-t / 0.05)) + 1e-4 * t + rng.normal(0.0, 1e-5, t.size)
    w = M.steady_window(t, m)
    assert abs(w.q) < 1e-3 * Q
    assert w.q == pytest.approx(1e-4, rel=0.2)  # the creep, not the spill
    assert w.t0 > 0.2  # the spill is left out
    assert M.is_arching(w.q, Q)


def test_steady_window_nothing_flows():
    t = np.linspace(0.0, 2.0, 50)
    w = M.steady_window(t, np.zeros_like(t))
    assert w.q == 0.0
    assert w.t1 > w.t0


def test_steady_window_rejects_bad_input():
    t = np.linspace(0.0, 1.0, 10)
    with pytest.raises(ValueError, match="at least 5 samples"):
        M.steady_window(t[:4], t[:4])
    t_bad = t.copy()
    t_bad[5] = t_bad[4]
    with pytest.raises(ValueError, match="strictly increasing"):
        M.steady_window(t_bad, t)
    m_bad = t.copy()
    m_bad[3] = np.nan
    with pytest.raises(ValueError, match="m holds NaN"):
        M.steady_window(t, m_bad)
    t_nan = t.copy()
    t_nan[2] = np.nan
    with pytest.raises(ValueError, match="t holds NaN"):
        M.steady_window(t_nan, t)


# ---------------------------------------------------------------------- stages
def dual_linear(t, q1=4.0, q2=2.5, tb=3.0, t_end=7.0):
    """Fig. 3.9a: inception, 4 kg/s until the surcharge is gone at 3 s, 2.5 kg/s, decay."""
    r = np.where(t < tb, q1 * np.clip(t / T_IN, 0, 1), q2)
    r = np.where(t > t_end, q2 * np.exp(-(t - t_end) / TAU), r)
    return np.concatenate(([0.0], np.cumsum(0.5 * (r[1:] + r[:-1]) * np.diff(t))))


def test_flow_stages_dual_linear():
    # analytic: rates 4 and 2.5 kg/s within 2 %, breakpoint 3 s within 0.2 s
    rng = np.random.default_rng(6)
    t = irregular_times(rng, 900, 9.0)
    m = dual_linear(t) + rng.normal(0.0, 0.005, t.size)
    stages = M.flow_stages(t, m)
    assert len(stages) == 2
    assert stages[0].q == pytest.approx(4.0, rel=0.02)
    assert stages[1].q == pytest.approx(2.5, rel=0.02)
    assert abs(stages[0].t1 - 3.0) < 0.2
    assert stages[1].t0 == pytest.approx(stages[0].t1)
    assert abs(stages[0].t0 - T_IN) < 0.2
    assert abs(stages[1].t1 - 7.0) < 0.2


def test_flow_stages_single_line_is_one_stage():
    rng = np.random.default_rng(7)
    t = irregular_times(rng)
    m = surging_discharge(rng, t)
    stages = M.flow_stages(t, m)
    assert len(stages) == 1
    assert stages[0].q == pytest.approx(Q, rel=0.01)


# ---------------------------------------------------------------------- arching, stop rule
def test_is_arching_one_order_of_magnitude():
    assert M.is_arching(0.2, 3.0)
    assert not M.is_arching(0.5, 3.0)
    assert M.is_arching(0.5, 3.0, factor=5.0)
    assert not M.is_arching(0.7, 3.0, factor=5.0)
    with pytest.raises(ValueError, match="q_reference"):
        M.is_arching(0.1, 0.0)


def test_flow_has_stopped():
    t = np.linspace(0.0, 4.0, 401)
    m = np.minimum(t, 2.0) * 3.0  # flows at 3 kg/s until 2 s, then nothing
    assert not M.flow_has_stopped(t[:150], m[:150], window=0.5, rate=0.1)
    assert M.flow_has_stopped(t, m, window=0.5, rate=0.1)
    assert not M.flow_has_stopped(t[:230], m[:230], window=0.5, rate=0.1)  # 0.2 s of flow left
    assert not M.flow_has_stopped(t[:20], m[:20] * 0, window=0.5, rate=0.1)  # too short


# ---------------------------------------------------------------------- MFI
NT, NZ = 161, 20


def mfi_fields(rng, ratio, *, dead_wall_above=None):
    """Synthetic hopper fields (sec. 4.3.1, Fig. 4.3d): the flow front rises from the outlet
    (centre starts at 0.5 + z s), the wall follows 0.4 s later (the arch layer B), speeds scale
    like 1/width; the centre surface falls from t = 4 s, the wall surface 0.15 above it; above
    z = 0.7 before the centre starts, the centre creeps slower than the wall (not started)."""
    t = np.linspace(0.0, 8.0, NT)
    z = (np.arange(NZ) + 0.5) / NZ
    T, Z = np.meshgrid(t, z, indexing="ij")
    V = 0.5 / (0.1 + Z)
    t_c = 0.5 + Z
    t_w = t_c + 0.4
    vc = np.where(T >= t_c, V, 0.0) * (1 + 0.05 * rng.standard_normal(T.shape))
    vw = np.where(T >= t_w, ratio * vc, 0.0)
    vw = vw * (1 + 0.05 * rng.standard_normal(T.shape))
    if dead_wall_above is not None:
        vw = np.where(Z > dead_wall_above, 0.0, vw)
    creep = (T < t_c) & (Z > 0.7)
    vc = np.where(creep, 1e-4 * V, vc)
    vw = np.where(creep, 3e-4 * V, vw)
    h_c = np.where(T > 4.0, 1.0 - 0.15 * (T - 4.0), 1.2)
    centre_gone = Z > h_c
    wall_gone = Z > h_c + 0.15
    # the discharged centre reads NaN at even heights, 0 m/s at odd ones
    odd = (np.arange(NZ) % 2 == 1)[None, :]
    vc = np.where(centre_gone & odd, 0.0, np.where(centre_gone, np.nan, vc))
    vw = np.where(wall_gone, np.nan, vw)
    vc = np.where(wall_gone, np.nan, vc)
    return t, z, vw, vc, dict(T=T, Z=Z, t_c=t_c, t_w=t_w, creep=creep,
                              centre_gone=centre_gone & ~wall_gone, wall_gone=wall_gone)


def test_mfi_mass_flow():
    # v_w = 0.6 v_c in the flowing band (5 % noise on each): representative 0.6 within 0.02
    rng = np.random.default_rng(8)
    t, z, vw, vc, g = mfi_fields(rng, 0.6)
    mm = M.mass_flow_index_map(t, z, vw, vc)
    rep = M.representative_mfi(mm)
    assert rep == pytest.approx(0.6, abs=0.02)
    assert M.flow_pattern(rep) == "mass flow"
    reg = mm.region
    flowing = (g["T"] >= g["t_w"] + 0.1) & ~g["centre_gone"] & ~g["wall_gone"]
    assert (reg[flowing] == M.REGION_C).mean() > 0.97
    layer = (g["T"] > g["t_c"] + 0.05) & (g["T"] < g["t_w"] - 0.05) & (g["Z"] < 0.5)
    assert layer.any() and (reg[layer] == M.REGION_B).all()
    assert (reg[g["centre_gone"]] == M.WHITE).all()  # centre discharged (NaN or 0 m/s)
    assert (reg[g["wall_gone"]] == M.NO_MATERIAL).all()
    started = g["creep"] & (g["T"] >= mm.t_initiation)
    assert started.any() and (reg[started] == M.BLACK).all()  # centre not started, MFI = 3
    assert mm.t_initiation == pytest.approx(0.5, abs=0.06)
    assert (reg[t < mm.t_initiation] == M.WHITE).all()


def test_mfi_funnel_flow():
    # v_w ~ 0.05 v_c, and a dead zone at the wall above z = 0.5 that never moves: MFI < 0.3
    rng = np.random.default_rng(9)
    t, z, vw, vc, g = mfi_fields(rng, 0.05, dead_wall_above=0.5)
    mm = M.mass_flow_index_map(t, z, vw, vc)
    rep = M.representative_mfi(mm)
    assert rep < 0.3
    assert 0.0 < rep < 0.05  # a mix of the moving wall (0.05) and the dead zone (0)
    assert M.flow_pattern(rep) == "funnel flow"
    dead = (g["Z"] > 0.5) & (g["T"] > g["t_c"]) & ~g["centre_gone"] & ~g["wall_gone"]
    assert (mm.region[dead] == M.REGION_C).all()  # a dead zone is funnel flow, not layer B


def test_mfi_wall_negative_is_white_and_no_flow_is_nan():
    t = np.linspace(0.0, 1.0, 11)
    z = np.array([0.25, 0.75])
    vc = np.ones((11, 2))
    vw = np.full((11, 2), 0.5)
    vw[5, 0] = -0.01
    vw[6, 1] = 1.5  # centre slower than the wall: black
    mm = M.mass_flow_index_map(t, z, vw, vc)
    assert mm.region[5, 0] == M.WHITE
    assert mm.region[6, 1] == M.BLACK
    assert M.representative_mfi(mm) == pytest.approx(0.5)
    still = M.mass_flow_index_map(t, z, np.zeros((11, 2)), np.zeros((11, 2)))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        rep = M.representative_mfi(still)
    assert math.isnan(rep)
    assert any("centre line never flowed" in str(w.message) for w in caught)
    with pytest.raises(ValueError, match="MFI must be finite"):
        M.flow_pattern(rep)
    assert M.flow_pattern(0.3) == "funnel flow"  # Eq. 4.3 asks MFI > 0.3


def test_mfi_shape_checks():
    with pytest.raises(ValueError, match="v_wall must have shape"):
        M.mass_flow_index_map([0, 1], [0.5], np.zeros((3, 1)), np.zeros((2, 1)))
    with pytest.raises(ValueError, match="normalised heights"):
        M.mass_flow_index_map([0, 1], [1.5], np.zeros((2, 1)), np.zeros((2, 1)))


# ---------------------------------------------------------------------- outlet profiles
def test_outlet_profiles_parabolic_speed():
    # analytic: rho = 250 kg/m^3, v = v0 (1 - (x/b)^2) over the half outlet b = W/2 = 30 mm:
    # integral rho v0 2 b / 3 per unit depth; bins like the runner's (k + 1/2) b / n;
    # midpoint-rule error 1 / (8 n^2) = 3e-4 < 1e-3
    rng = np.random.default_rng(10)
    b, v0, rho, n = 0.03, 1.2, 250.0, 20
    x = (np.arange(n) + 0.5) * b / n
    t = np.sort(rng.uniform(0.0, 8.0, 300))
    vy = -np.tile(v0 * (1 - (x / b) ** 2), (t.size, 1))
    dens = np.full((t.size, n), rho)
    dens[t < 0.3] = np.nan  # no material yet: outside the window anyway
    p = M.outlet_profiles(t, x, dens, vy, window=(1.0, 7.0))
    exact = rho * v0 * 2.0 * b / 3.0
    assert p["flux_per_depth"] == pytest.approx(exact, rel=1e-3)
    for key in ("density_norm", "speed_norm", "flux_norm"):
        assert np.nanmax(p[key]) == pytest.approx(1.0, abs=1e-12)
    assert np.allclose(p["density"], rho)
    assert p["half_width"] == pytest.approx(b)
    assert p["speed"][0] == pytest.approx(v0 * (1 - (x[0] / b) ** 2))


def test_outlet_profiles_missing_material_counts_zero_flux():
    # half the samples have no material in bin 0: its density and speed average the others,
    # its flux is halved (nothing passes while empty)
    t = np.linspace(0.0, 1.0, 101)
    x = np.array([0.005, 0.015])
    dens = np.full((101, 2), 200.0)
    dens[::2, 0] = np.nan
    vy = np.full((101, 2), -1.0)
    p = M.outlet_profiles(t, x, dens, vy, window=(0.0, 1.0), edges=[0.0, 0.01, 0.02])
    assert p["density"][0] == pytest.approx(200.0)
    assert p["flux"][0] == pytest.approx(0.5 * p["flux"][1], rel=0.02)
    with pytest.raises(ValueError, match="no sample inside the window"):
        M.outlet_profiles(t, x, dens, vy, window=(2.0, 3.0))


# ---------------------------------------------------------------------- heap, moisture
def test_heap_angle_47_3_degrees():
    # sec. 3.3.1: the residual heap slope ~ phi_c = 47.3 deg; 2 mm noise on 60 points, 0.5 deg
    rng = np.random.default_rng(11)
    x = np.sort(rng.uniform(0.05, 0.3, 60))
    y = 0.4 - math.tan(math.radians(47.3)) * x + rng.normal(0.0, 0.002, x.size)
    far = np.array([0.5, 0.6])  # outside [x_min, x_max]: ignored
    ang = M.heap_angle(np.concatenate((x, far)), np.concatenate((y, [5.0, 9.0])),
                       x_min=0.05, x_max=0.3)
    assert ang == pytest.approx(47.3, abs=0.5)
    with pytest.raises(ValueError, match="at least 2"):
        M.heap_angle(x, y, x_min=1.0, x_max=2.0)


def test_moisture_equations():
    # Eq. 6.3 and 6.4 at MC = 30 %: 13 kg discharged hold 10 kg of solids and 3 kg of water
    assert M.effective_solid_mass(13.0, 0.3) == pytest.approx(10.0)
    assert M.effective_solid_volume(0.05, 13.0, 0.3) == pytest.approx(0.05 - 3.0 / 1000.0)
    arr = M.effective_solid_mass(np.array([1.3, 2.6]), 0.3)
    assert np.allclose(arr, [1.0, 2.0])
    for bad in (-0.1, math.nan, 30.0):
        with pytest.raises(ValueError, match="moisture_content"):
            M.effective_solid_mass(1.0, bad)
    with pytest.raises(ValueError, match="rho_w"):
        M.effective_solid_volume(1.0, 1.0, 0.3, rho_w=0.0)
