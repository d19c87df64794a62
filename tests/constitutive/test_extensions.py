"""Candidate mechanisms of the diagnosis (constitutive.extensions), hypoplastic pine base.

Every mechanism: switched off it is the base model to round-off through lab programs; its
physical signature; parameter validation; declared state; vectorised updates; no NaN.
"""

import dataclasses
import math

import numpy as np
import pytest

import constitutive
from biomassfe.lab import programs as P
from biomassfe.lab.driver import run_element
from biomassfe.lab.output import run_program
from biomassfe.lab.program import FIXED, HELD, Program, make_stage, stress
from constitutive import ParameterError
from constitutive.extensions import MECHANISMS, extend, mechanism_parameters

I3 = np.eye(3)
ACTIVE = [k for k, v in MECHANISMS.items() if v.implemented]
#: non-default shaping values used with the switch-off value (they must not matter then)
SHAPING = {
    "creep": {"t_ref": 3.0},
    "cohesion": {},
    "small_strain_stiffness": {"R": 3e-4, "chi": 2.0, "beta_r": 1.5},
    "rate_dependence": {"I_0": 1e-5, "d": 5e-3},
    "particle_compliance": {"nu_p": 0.2},
}
#: a small but non-zero strength of each mechanism
STRENGTH = {
    "creep": {"C_alpha": 0.005, "t_ref": 10.0},
    "cohesion": {"c_t": 1e3},
    "small_strain_stiffness": {"m_R": 5.0},
    "rate_dependence": {"dphi": 10.0, "I_0": 1e-4},
    "particle_compliance": {"compliance_per_Pa": 5e-7},
}


@pytest.fixture(scope="module")
def base():
    return constitutive.get("hypoplastic", "pine-as-ground")


def rel(a, b):
    a, b = np.asarray(a, float), np.asarray(b, float)
    return float(np.abs(a - b).max() / max(np.abs(b).max(), 1e-300))


def rotation(angle, axis):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return I3 + math.sin(angle) * K + (1 - math.cos(angle)) * K @ K


PROGRAMS = {
    "oedometer": lambda: P.oedometer((30e3, 10e3, 50e3), e0=1.0, hold_s=(50.0, 0.0, 0.0),
                                     rows_per_stage=15),
    "simple_shear": lambda: P.simple_shear(10e3, 0.2, e0=1.0, rows_per_stage=40),
    "triaxial": lambda: P.triaxial(20e3, 0.15, e0=0.4, rows_per_stage=40),
}


# -- the table and the API ---------------------------------------------------------------------
def test_mechanism_table_names_and_declarations():
    assert set(MECHANISMS) == {"creep", "cohesion", "small_strain_stiffness", "rate_dependence",
                               "particle_compliance", "wall_friction"}
    for name, cls in MECHANISMS.items():
        assert cls.mechanism == name
        assert isinstance(cls.description, str) and cls.description.startswith(
            name.replace("_", " ").split()[0])
        assert cls.applies_to and all(isinstance(t, str) for t in cls.applies_to)
        spec = mechanism_parameters(name)
        assert spec, name
        switches = [f for f, d in spec.items() if d["switch_off"] is not None]
        assert switches, f"{name} declares no switch-off value"
        for f, d in spec.items():
            assert {"lo", "hi", "switch_off", "unit", "doc", "default", "log"} <= set(d), f
            if d["switch_off"] is not None:
                assert d["default"] == d["switch_off"], (name, f)
            if d["log"] and d["fit"]:
                assert d["fit_lo"] > 0, (name, f)
            assert d["doc"], (name, f)
    assert MECHANISMS["wall_friction"].applies_to == ("hopper",)
    assert not MECHANISMS["wall_friction"].implemented
    assert mechanism_parameters("rate_dependence")["d"]["fit"] is False


def test_extend_keeps_base_and_values(base):
    m = extend(base, "creep", C_alpha=0.01)
    assert m.base is base and m.mechanism == "creep" and m.name == "hypoplastic+creep"
    assert m.extra == {"C_alpha": 0.01, "t_ref": 10.0, "omega": 0.0}
    assert m.params is base.params  # particle density etc. of the base
    assert isinstance(m, constitutive.MaterialModel)
    off = extend(base, "small_strain_stiffness")
    assert off.extra["m_R"] == 1.0


@pytest.mark.parametrize("name", ACTIVE)
def test_declared_state_variables_are_the_state_fields(base, name):
    m = extend(base, name, **STRENGTH[name])
    st = m.initial_state(4, -1e4 * np.diag([1.0, 0.5, 0.5]), 0.9)
    decl = m.state_variables()
    assert list(decl) == st.names() or set(decl) == set(st.names())
    for k, var in decl.items():
        assert getattr(st, k).shape == (4, *var.shape), k
    assert set(base.state_variables()) <= set(decl)
    c = m.wave_speed(st)
    assert c.shape == (4,) and np.all(np.isfinite(c)) and np.all(c > 0)


@pytest.mark.parametrize("name", ACTIVE)
def test_vectorised_update_equals_point_by_point(base, name):
    # the points of one call are independent (no Python loop, no coupling); round-off only
    m = extend(base, name, **STRENGTH[name])
    rng = np.random.default_rng(7)
    n = 6
    s = -np.array([np.diag(rng.uniform(3e3, 3e4, 3)) for _ in range(n)])
    st = m.initial_state(n, s, rng.uniform(0.7, 1.0, n))
    D = rng.normal(size=(n, 3, 3)) * 1e-3
    D = 0.5 * (D + np.swapaxes(D, 1, 2))
    D[:, 0, 0] -= 2e-3
    Wt = rng.normal(size=(n, 3, 3)) * 1e-3
    W = 0.5 * (Wt - np.swapaxes(Wt, 1, 2))
    together = st.copy()
    for _ in range(3):
        m.update(together, D, W, 0.5)
    for i in range(n):
        one = st.take([i])
        for _ in range(3):
            m.update(one, D[i:i + 1], W[i:i + 1], 0.5)
        for k in one.names():
            assert np.allclose(getattr(one, k)[0], getattr(together, k)[i], rtol=1e-12,
                               atol=1e-12 * max(1.0, float(np.abs(getattr(one, k)).max()))), k


# -- switch-off: the base model to round-off ------------------------------------------------------
@pytest.mark.parametrize("name", ACTIVE)
def test_switched_off_mechanism_is_the_base_model(base, name):
    # through the lab (oedometer with hold and unload-reload, simple shear with spin, drained
    # triaxial): every column equal to the base's to 1e-13 (the off path is the base update)
    m = extend(base, name, **SHAPING[name])
    for test, make in PROGRAMS.items():
        prog = make()
        a = run_program(base, prog)
        b = run_program(m, prog)
        for col in a.columns:
            assert rel(b.columns[col], a.columns[col]) <= 1e-13, (name, test, col)


@pytest.mark.parametrize("name, tiny", [
    ("creep", {"C_alpha": 1e-9}), ("cohesion", {"c_t": 1e-6}),
    ("small_strain_stiffness", {"m_R": 1.0 + 1e-9}), ("rate_dependence", {"dphi": 1e-9}),
    ("particle_compliance", {"compliance_per_Pa": 1e-15})])
def test_response_is_continuous_at_the_switch_off(base, name, tiny):
    # a mechanism just switched on differs from the base by no more than the base's own
    # integration tolerance (rtol 1e-4): no jump for a fit starting at the switch-off
    m = extend(base, name, **tiny)
    prog = PROGRAMS["oedometer"]()
    a = run_program(base, prog)
    b = run_program(m, prog)
    for col in a.columns:
        assert rel(b.columns[col], a.columns[col]) < 1e-4, (name, col)


# -- creep ------------------------------------------------------------------------------------
def _hold_program(levels=(50e3,), hold=1e5, rows=40, control="stress"):
    # geometric rows in the holds: the lab's Newton predictor extrapolates the previous step's
    # increments by the ratio of step lengths, so the first hold step must be short
    fr = [float(x) for x in np.geomspace(1e-5, 1.0, rows)]
    held = HELD if control == "stress" else FIXED
    stages, last = [], 10.0 / 3.0
    for level in levels:
        stages.append(make_stage((level - last) / 1e3, rows=10, name=f"load {level:g}",
                                 xx=stress(-level)))
        stages.append(make_stage(hold, rows=fr, name=f"hold {level:g}", xx=held,
                                 zero_strain=True))
        last = level
    line = "axial_stress" if control == "stress" else "axial_strain"
    return Program(test="oedometer", stages=tuple(stages), e0=1.0,
                   control=f"{line}; radial_strain zero")


def test_creep_oedometer_hold_follows_the_log_time_law(base):
    # Buisman/Mesri: under a constant oedometric stress eps = C_alpha/(1+e) log10(1 + t/t_ref):
    # slope of strain vs log10 t over the last 3 decades within 10 %; the base does
    # not creep; K0 stays (proportional-straining creep direction) within 1 %
    C, t_ref = 0.005, 10.0
    prog = _hold_program()
    h = run_element(extend(base, "creep", C_alpha=C, t_ref=t_ref), prog)
    hold = h.stage == 1
    t = h.time[hold] - h.time[hold][0]
    eps = 1.0 - h.F[hold][:, 0, 0]  # nominal axial strain since the hold started
    e_start = h.void_ratio[hold][0]
    late = t >= 100.0
    slope = np.polyfit(np.log10(t[late]), eps[late], 1)[0]
    assert slope == pytest.approx(C / (1.0 + e_start), rel=0.10)
    # the creep rate decays like 1/(t + t0): rate * t is constant at late times (10 %)
    rate = np.diff(eps) / np.diff(t)
    tm = 0.5 * (t[1:] + t[:-1])
    rt = (rate * tm)[tm > 1e3]
    assert rt.max() / rt.min() < 1.1
    K = h.stress[hold][:, 1, 1] / h.stress[hold][:, 0, 0]
    assert abs(K[-1] / K[0] - 1.0) < 0.01
    hb = run_element(base, prog)
    assert abs(1.0 - hb.F[hb.stage == 1][-1, 0, 0]) < 1e-8


def test_creep_towards_the_stress_direction_relaxes_k0_in_a_hold(base):
    # omega = 1: creep strain coaxial with the stress; in an oedometer the lateral part is
    # taken up by the skeleton, so the radial stress falls at constant axial stress while the
    # axial strain still creeps; omega = 0.5 lies in between
    prog = _hold_program()
    drops, creep = [], []
    for omega in (0.0, 0.5, 1.0):
        h = run_element(extend(base, "creep", C_alpha=0.005, t_ref=10.0, omega=omega), prog)
        hold = h.stage == 1
        K = h.stress[hold][:, 1, 1] / h.stress[hold][:, 0, 0]
        drops.append(1.0 - K[-1] / K[0])
        creep.append(h.F[hold][0, 0, 0] - h.F[hold][-1, 0, 0])
        assert rel(h.stress[hold][-1, 0, 0], h.stress[hold][0, 0, 0]) < 1e-6  # stress held
    assert abs(drops[0]) < 0.01
    assert 0.02 < drops[1] < drops[2]
    assert all(c > 0.5 * creep[0] for c in creep)


def test_creep_relaxes_the_stress_in_a_strain_hold(base):
    # same law at constant strain: the skeleton unloads as the creep strain grows
    prog = _hold_program(hold=1e4, rows=20, control="strain")
    h = run_element(extend(base, "creep", C_alpha=0.005, t_ref=10.0), prog)
    sa = -h.stress[h.stage == 1][:, 0, 0]
    assert np.all(np.diff(sa) < 0) and sa[-1] < 0.9 * sa[0]
    hb = run_element(base, prog)
    sb = -hb.stress[hb.stage == 1][:, 0, 0]
    assert rel(sb[-1], sb[0]) < 1e-9


@pytest.mark.parametrize("z0, s", [(0.0, 0.0), (0.02, 0.0), (0.0, 2e-3), (0.01, 5e-3),
                                    (0.01, -2e-3), (0.003, 1e-3), (0.0, -1e-2),
                                    (0.005, 1e-2), (0.0, 2e-2)])
def test_creep_step_is_the_exact_solution_at_a_constant_skeleton_rate(z0, s):
    # zeta_rate = k 10^(-zeta/A) - s with zeta >= 0 (held at 0 once reached, creeping at k):
    # the step's creep strain equals a fine explicit integration (1e-4 relative), for holds
    # (s = 0), loading along m that pins zeta at 0 (s > k) or not (s < k), and unloading
    from constitutive.extensions.creep import LN10, _aging_advance

    A, t_ref, dt = 0.01, 0.7, 30.0
    k, a = A / (LN10 * t_ref), LN10 / A
    dc = _aging_advance(z0, k, a, s, dt)
    n = 200_000
    h = dt / n
    z, total = z0, 0.0
    for _ in range(n):  # midpoint rule on the rate
        g = k * math.exp(-a * max(z + 0.5 * h * (k * math.exp(-a * z) - s), 0.0))
        total += g * h
        z = max(z + h * (g - s), 0.0)
    assert dc == pytest.approx(total, rel=1e-4, abs=1e-12)


def test_creep_restarts_after_a_load_increment(base):
    # loading rejuvenates (aging strain back towards 0): a second hold after a load doubling
    # creeps again at the young rate
    C, t_ref = 0.005, 10.0
    h = run_element(extend(base, "creep", C_alpha=C, t_ref=t_ref),
                 _hold_program(levels=(25e3, 50e3), hold=1e4, rows=20))
    eps = 1.0 - h.F[:, 0, 0]
    t = h.time
    per_decade = []
    for stage in (1, 3):
        k = np.flatnonzero(h.stage == stage)
        tt, ee = t[k] - t[k[0]], eps[k]
        late = tt >= 100.0
        per_decade.append(np.polyfit(np.log10(tt[late]), ee[late], 1)[0])
    assert per_decade[1] == pytest.approx(per_decade[0], rel=0.15)


# -- cohesion ---------------------------------------------------------------------------------
def test_cohesion_shifts_the_critical_state_line_by_c_t(base):
    # stress shift: critical tau = k (sigma_n + c_t), so the intercept on the sigma_n axis of a
    # line through two critical states (gamma = 1) is -c_t (10 %); the base's line passes
    # within 3 % of sigma_n of the origin
    c_t = 2e3
    m = extend(base, "cohesion", c_t=c_t)

    def tau(model, sn):
        rec = run_program(model, P.simple_shear(sn, 1.0, e0=1.0, rows_per_stage=20))
        return float(rec.columns["shear_stress_Pa"][-1])

    sns = (5e3, 20e3)
    t_m = [tau(m, s) for s in sns]
    t_b = [tau(base, s) for s in sns]
    k_m = (t_m[1] - t_m[0]) / (sns[1] - sns[0])
    k_b = (t_b[1] - t_b[0]) / (sns[1] - sns[0])
    assert t_m[0] / k_m - sns[0] == pytest.approx(c_t, rel=0.10)
    assert abs(t_b[0] / k_b - sns[0]) < 0.03 * sns[0]
    assert k_m == pytest.approx(k_b, rel=0.05)
    assert t_m[0] / sns[0] > 1.2 * t_b[0] / sns[0]  # higher stress ratio at low sigma_n


def test_cohesion_carries_a_small_tension(base):
    # an isotropic tension of half c_t is a stress the material holds (the base detaches)
    m = extend(base, "cohesion", c_t=1e3)
    s0 = 500.0 * I3
    st = m.initial_state(1, s0, 0.9)
    assert not st.detached[0] and np.allclose(st.stress[0], s0)
    m.update(st, np.zeros((1, 3, 3)), np.zeros((1, 3, 3)), 1.0)
    assert np.allclose(st.stress[0], s0, rtol=1e-12)
    assert base.initial_state(1, s0, 0.9).detached[0]


# -- small-strain stiffness -------------------------------------------------------------------
def _tangents(h):
    ea = 1.0 - h.F[:, 0, 0]
    sa = -h.stress[:, 0, 0]
    i = np.flatnonzero(h.stage == 1)[0]  # first row of the unloading stage
    j = np.flatnonzero(h.stage == 2)[0]  # first row of the reloading stage
    t = lambda k: (sa[k] - sa[k - 1]) / (ea[k] - ea[k - 1])  # noqa: E731
    return t(i), t(j), t(len(sa) - 1)


def test_intergranular_strain_stiffens_after_reversals(base):
    # Niemunis & Herle 1997: right after a reversal the tangent is ~m_R L instead of the
    # base's; in an oedometer unload-reload loop with m_R = 5 the unloading tangent is >= 2.5x
    # and the reloading tangent >= 5x the base's; after long monotonic reloading the response
    # is back to the base's (tangent within 10 %); m_R = 1 is the base exactly
    prog = P.oedometer((50e3, 25e3, 100e3), e0=1.0, rows_per_stage=40)
    hb = run_element(base, prog)
    h5 = run_element(extend(base, "small_strain_stiffness", m_R=5.0), prog)
    h1 = run_element(extend(base, "small_strain_stiffness", m_R=1.0, chi=3.0), prog)
    ub, rb, fb = _tangents(hb)
    u5, r5, f5 = _tangents(h5)
    assert u5 > 2.5 * ub and r5 > 5.0 * rb
    assert f5 == pytest.approx(fb, rel=0.10)
    assert np.array_equal(h1.stress, hb.stress)
    # a loop closes with less accumulated strain than the base's (less ratcheting)
    assert (1 - h5.F[-1, 0, 0]) < (1 - hb.F[-1, 0, 0])


def test_intergranular_strain_stays_in_its_ball(base):
    m = extend(base, "small_strain_stiffness", m_R=5.0, R=1e-4)
    h = run_element(m, P.simple_shear(10e3, 0.05, e0=1.0, rows_per_stage=10))
    hn = np.linalg.norm(h.state.intergranular_strain[0])
    assert hn <= 1e-4 * (1 + 1e-12) and hn > 0.99e-4  # saturated after monotonic shear


def test_degradation_curve_multiplies_the_whole_response_after_a_reversal(base):
    # law 1: right after a reversal the tangent is m_R times the base's (rows of 0.6 kPa
    # unloading / 1.3e-3 reloading strain, far below R = 5e-3: f ~ m_R, 3 %); with
    # R = 2e-5 the multiplier has faded within the first reloading row (3 %); after long
    # monotonic reloading the tangent is the base's (R = 1e-4: 5 %); m_R = 1 is the base bit
    # for bit
    prog = P.oedometer((50e3, 25e3, 100e3), e0=1.0, rows_per_stage=40)
    hb = run_element(base, prog)
    ub, rb, fb = _tangents(hb)
    hs = run_element(extend(base, "small_strain_stiffness", law=1.0, m_R=5.0, R=5e-3), prog)
    us, rs, _ = _tangents(hs)
    assert us == pytest.approx(5.0 * ub, rel=0.03)
    assert rs == pytest.approx(5.0 * rb, rel=0.03)
    hf = run_element(extend(base, "small_strain_stiffness", law=1.0, m_R=5.0, R=2e-5), prog)
    uf, rf, ff = _tangents(hf)
    assert rf == pytest.approx(rb, rel=0.03) and ub < uf < 1.5 * ub
    hm = run_element(extend(base, "small_strain_stiffness", law=1.0, m_R=5.0, R=1e-4), prog)
    assert _tangents(hm)[2] == pytest.approx(fb, rel=0.05)
    h1 = run_element(extend(base, "small_strain_stiffness", law=1.0, m_R=1.0, R=1e-3), prog)
    assert np.array_equal(h1.stress, hb.stress)
    # the strain since the reversal restarts at each reversal: at the end of the reloading it
    # is the (logarithmic) reloading strain, not the total
    reload = np.flatnonzero(hm.stage == 2)
    log_f = np.log(hm.F[:, 0, 0])
    size = np.linalg.norm(hm.state.strain_since_reversal[0])
    assert size == pytest.approx(log_f[reload[0] - 1] - log_f[reload[-1]], rel=1e-6)


def test_degradation_curve_keeps_the_floor_of_a_detached_point(base):
    # a sample pulled apart detaches in the base (stress at its floor); the multiplier of a
    # fresh reversal (m_R = 8) must not push it beyond the floor into tension
    m = extend(base, "small_strain_stiffness", law=1.0, m_R=8.0, R=1e-3)
    st = m.initial_state(1, -200.0 * np.eye(3)[None], np.array([1.0]))
    D = 0.05 * np.eye(3)[None]  # extension, against the consolidation: a reversal
    st_b = base.initial_state(1, -200.0 * np.eye(3)[None], np.array([1.0]))
    m.update(st, D, np.zeros((1, 3, 3)), 1.0)
    base.update(st_b, D, np.zeros((1, 3, 3)), 1.0)
    assert st_b.detached[0]
    np.testing.assert_array_equal(st.stress, st_b.stress)
    assert np.trace(st.stress[0]) < 0.0


def _random_points(n, seed, scale=1e-3):
    rng = np.random.default_rng(seed)
    s = -np.array([np.diag(rng.uniform(3e3, 3e4, 3)) for _ in range(n)])
    s[:, 0, 1] = s[:, 1, 0] = rng.uniform(-1e3, 1e3, n)
    D = rng.normal(size=(n, 3, 3)) * scale
    D = 0.5 * (D + np.swapaxes(D, 1, 2))
    Wt = rng.normal(size=(n, 3, 3)) * scale
    return s, D, 0.5 * (Wt - np.swapaxes(Wt, 1, 2))


def test_degradation_curve_compiled_step_matches_its_numpy_statement(base):
    # law 1 in numpy (module docstring): Delta restarts where D : Delta < 0, f at mid-step,
    # the co-rotated base increment scaled by f, Delta advanced with its Jaumann spin; points
    # that reverse and points that do not, with spin (1e-13 relative)
    m = extend(base, "small_strain_stiffness", law=1.0, m_R=6.0, R=4e-4)
    s, D, W = _random_points(6, 11)
    st = m.initial_state(6, s, 0.9)
    st.strain_since_reversal[:] = 0.3 * D * 1e-1
    st.strain_since_reversal[::2] *= -1.0  # these reverse
    dt = 0.5
    ref_b = base.initial_state(6, s, 0.9)
    delta = st.strain_since_reversal.copy()
    delta[np.einsum("nij,nij->n", D, delta) < 0.0] = 0.0
    spin_d = (W @ delta - delta @ W) * dt
    mid = delta + 0.5 * (D * dt + spin_d)
    f = m.degradation(np.sqrt(np.einsum("nij,nij->n", mid, mid)))
    s0 = ref_b.stress.copy()
    spin = (W @ s0 - s0 @ W) * dt
    base.update(ref_b, D, W, dt)
    want = s0 + spin + f[:, None, None] * (ref_b.stress - s0 - spin)
    m.update(st, D, W, dt)
    assert not ref_b.detached.any()
    assert rel(st.stress, want) < 1e-13
    assert rel(st.strain_since_reversal, delta + D * dt + spin_d) < 1e-13
    assert f.min() > 1.5 and f[::2].max() > f[1::2].min()  # restarted points are the stiffest


def test_cohesion_update_of_a_fortran_ordered_state_is_the_same(base):
    m = extend(base, "cohesion", c_t=2e3)
    s, D, W = _random_points(4, 5)
    a = m.initial_state(4, s, 0.9)
    b = a.copy()
    b.fields["stress"] = np.asfortranarray(b.stress)
    m.update(a, D, W, 1.0)
    m.update(b, D, W, 1.0)
    assert not b.stress.flags.c_contiguous
    np.testing.assert_array_equal(a.stress, b.stress)


def test_check_finite_names_the_first_bad_point_and_passes_huge_finite_states():
    from constitutive.base import State, check_finite

    big = np.full((3, 3, 3), 1.5e308)  # finite entries whose sum overflows
    check_finite("m", State(stress=big, void_ratio=np.ones(3)))
    v = np.ones(3)
    v[2] = np.inf
    with pytest.raises(FloatingPointError, match="non-finite void_ratio at point 2"):
        check_finite("m", State(stress=np.zeros((3, 3, 3)), void_ratio=v))
    s = np.zeros((3, 3, 3))
    s[1, 2, 0] = np.nan
    with pytest.raises(FloatingPointError, match="m: non-finite stress at point 1"):
        check_finite("m", State(stress=s, void_ratio=np.ones(3)))


def test_degradation_curve_law_is_zero_or_one(base):
    with pytest.raises(ParameterError, match="law"):
        extend(base, "small_strain_stiffness", law=0.5, m_R=3.0)


# -- rate dependence ----------------------------------------------------------------------------
def test_rate_dependence_raises_the_critical_stress_ratio_with_I(base):
    # slow shear (I ~ 1e-7 << I_0): the base's critical tau/sigma_n (0.1 %); fast shear
    # (I ~ I_0): the ratio of the base with phi_c(I) sheared slowly (1 %), above the slow one
    dphi, I_0 = 10.0, 5e-4
    m = extend(base, "rate_dependence", dphi=dphi, I_0=I_0)

    def ratio(model, rate):
        h = run_element(model, P.simple_shear(10e3, 0.5, e0=1.0, shear_rate_per_s=rate,
                                           rows_per_stage=20))
        return float(h.stress[-1, 0, 1] / h.stress[-1, 0, 0]), h.state

    r_base, _ = ratio(base, 1e-3)
    r_slow, _ = ratio(m, 1e-3)
    r_fast, st = ratio(m, 3.0)
    assert r_slow == pytest.approx(r_base, rel=1e-3)
    I = float(st.inertial_number[0])
    assert 0.3 * I_0 < I < 3 * I_0
    phi = base.params.phi_c + dphi * I / (I_0 + I)
    ref = constitutive.get("hypoplastic", "pine-as-ground", phi_c=phi)
    r_ref, _ = ratio(ref, 1e-3)
    assert r_fast == pytest.approx(r_ref, rel=0.01)
    assert r_fast > r_slow * 1.03
    r_base_fast, _ = ratio(base, 3.0)
    assert r_base_fast == pytest.approx(r_base, rel=1e-9)  # the base is rate independent


def test_rate_dependence_compiled_rows_are_packed_rows_at_phi_c_of_I(base):
    from constitutive.extensions.rate_dependence import _rows_at_rate, packed_rows

    m = extend(base, "rate_dependence", dphi=12.0, I_0=1e-4)
    s, D, _ = _random_points(7, 2, scale=1.0)
    D[3] = 0.0  # at rest: phi_c itself, the base's row
    phi, I = m.friction_angle(s, D)
    P = np.empty((7, base._prm.shape[0]))
    Ic = np.empty(7)
    bp = base.params
    _rows_at_rate(s, D, base._prm, m._k, bp.p_floor, bp.phi_c, m.dphi, 1e-4, m._r, m._kb,
                  bp.h_s, bp.n, P, Ic)
    assert rel(Ic, I) < 1e-13 and I[3] == 0.0 and I.max() > 1e-4
    assert rel(P, packed_rows(base, phi)) < 1e-13
    np.testing.assert_array_equal(P[3], base._prm)


# -- particle compliance ---------------------------------------------------------------------
def test_particle_compliance_delays_the_peak(base):
    # soft particles in series: the skeleton sees less strain, so the axial strain at peak
    # deviator grows with the compliance while the peak itself (the skeleton's) stays (1 %)
    prog = P.triaxial(20e3, 0.3, e0=0.32, rows_per_stage=100)
    peaks = []
    for c in (0.0, 2e-7, 8e-7):
        rec = run_program(extend(base, "particle_compliance", compliance_per_Pa=c), prog)
        q = rec.columns["deviator_stress_Pa"]
        i = int(np.argmax(q))
        assert i < len(q) - 1, "no peak within the test"
        peaks.append((rec.columns["axial_strain"][i], q[i]))
    (e0, q0), (e1, q1), (e2, q2) = peaks
    assert e0 < e1 < e2 and e2 > 1.5 * e0
    assert q1 == pytest.approx(q0, rel=0.01) and q2 == pytest.approx(q0, rel=0.01)


def test_particle_strain_is_the_compliance_times_the_stress_change(base):
    # isotropic compression: log volume change = skeleton's + particles', and the particles'
    # is -c dp exactly (D_p = C : sigma_rate, tr D_p = -c p_rate); Newton tolerance 1e-9
    c = 1e-6
    m = extend(base, "particle_compliance", compliance_per_Pa=c)
    h = run_element(m, P.isotropic(e0=1.0, to_pressure_Pa=50e3, rows_per_stage=10))
    st = h.state
    total = math.log(np.linalg.det(h.F[-1]))
    skeleton = math.log((1 + st.skeleton_void_ratio[0]) / (1 + 1.0))
    dp = -np.trace(h.stress[-1]) / 3 - (-np.trace(h.stress[0]) / 3)
    assert total - skeleton == pytest.approx(-c * dp, rel=1e-6)
    assert st.void_ratio[0] == pytest.approx(2.0 * np.linalg.det(h.F[-1]) - 1.0, rel=1e-12)


def test_particle_compliance_compiled_split_matches_the_numpy_statement(base):
    m = extend(base, "particle_compliance", compliance_per_Pa=1e-6)
    rng = np.random.default_rng(3)
    n = 5
    s = -np.array([np.diag(rng.uniform(3e3, 3e4, 3)) for _ in range(n)])
    st = m.initial_state(n, s, 0.8)
    D = rng.normal(size=(n, 3, 3)) * 1e-3
    D = 0.5 * (D + np.swapaxes(D, 1, 2))
    Wt = rng.normal(size=(n, 3, 3)) * 1e-3
    W = 0.5 * (Wt - np.swapaxes(Wt, 1, 2))
    a = st.copy()
    m.update(a, D, W, 1.0)
    b = st.copy()
    m.update_generic(m._skeleton_view(b), D, W, 1.0)
    assert rel(b.stress, a.stress) < 1e-7  # the generic tangent is a finite difference
    assert rel(b.skeleton_void_ratio, a.skeleton_void_ratio) < 1e-12


# -- objectivity ----------------------------------------------------------------------------
@pytest.mark.parametrize("name", ACTIVE)
def test_mechanisms_are_objective_in_a_spinning_frame(base, name):
    # a history superposed with a rigid rotation (a full turn) gives the same local stress
    # (Jaumann inside update, h co-rotating); time-discretisation error < 1e-3
    m = extend(base, name, **STRENGTH[name])
    prog = P.triaxial(20e3, 0.03, e0=0.5, max_strain_step=1e-4, rows_per_stage=10)
    omega = np.array([[0, -1, 0.5], [1, 0, -0.3], [-0.5, 0.3, 0]]) * (
        2 * math.pi / prog.duration_s)
    h0 = run_element(m, prog)
    h1 = run_element(m, dataclasses.replace(prog, frame=rotation(0.7, [1, 2, 3]),
                                         frame_spin=omega))
    assert rel(h1.stress, h0.stress) < 1e-3


# -- validation and failures -------------------------------------------------------------------
@pytest.mark.parametrize("name, field, value", [
    ("creep", "C_alpha", -0.01), ("creep", "t_ref", 0.0), ("cohesion", "c_t", -5.0),
    ("small_strain_stiffness", "m_R", 0.5), ("small_strain_stiffness", "R", 0.0),
    ("small_strain_stiffness", "chi", float("nan")), ("rate_dependence", "dphi", -1.0),
    ("rate_dependence", "I_0", 0.0), ("rate_dependence", "dphi", 42.6),
    ("particle_compliance", "compliance_per_Pa", -1e-9), ("particle_compliance", "nu_p", 0.5),
    ("creep", "C_beta", 0.1)])
def test_invalid_parameters_name_the_field(base, name, field, value):
    with pytest.raises(ParameterError) as err:
        extend(base, name, **{field: value})
    assert err.value.field == field and f"'{field}'" in str(err.value)


def test_wrong_base_unknown_and_reserved_mechanisms(base):
    elastic = constitutive.get("linear_elastic")
    for name in ("small_strain_stiffness", "rate_dependence"):
        with pytest.raises(TypeError, match="Hypoplastic"):
            extend(elastic, name, **STRENGTH[name])
    for name in ("creep", "cohesion", "particle_compliance"):  # any base
        m = extend(elastic, name, **STRENGTH[name])
        st = m.initial_state(2, -1e4 * I3, 0.8)
        D = np.zeros((2, 3, 3))
        D[:, 0, 0] = -1e-3
        m.update(st, D, np.zeros((2, 3, 3)), 1.0)
        assert np.isfinite(st.stress).all()
    with pytest.raises(KeyError, match="available"):
        extend(base, "viscosity")
    with pytest.raises(NotImplementedError, match="hopper"):
        extend(base, "wall_friction")


@pytest.mark.parametrize("name", ACTIVE)
def test_inadmissible_step_raises_naming_the_point(base, name):
    # never NaN: a compression beyond what the grains can take raises FloatingPointError
    m = extend(base, name, **STRENGTH[name])
    st = m.initial_state(3, -1e4 * I3, 0.8)
    D = np.zeros((3, 3, 3))
    D[1] = -5.0 * I3
    with pytest.raises(FloatingPointError, match="point 1"):
        m.update(st, D, np.zeros((3, 3, 3)), 1.0)


def test_each_mechanism_is_declared_in_its_own_module():
    """The registry is collected from the modules: each record sits beside its model class."""
    import importlib
    import pkgutil

    import constitutive.extensions as ext

    modules = [importlib.import_module(f"constitutive.extensions.{m.name}")
               for m in pkgutil.iter_modules(ext.__path__)]
    declaring = {mod.__name__: mod.MECHANISM for mod in modules if hasattr(mod, "MECHANISM")}
    assert sorted(m.name for m in declaring.values()) == sorted(m.name for m in ext.REGISTRY)
    assert all(any(m is r for r in ext.REGISTRY) for m in declaring.values())
    for name, record in declaring.items():
        assert record.model.__module__ == name
    orders = [m.order for m in ext.REGISTRY]
    assert orders == sorted(orders) and len(set(orders)) == len(orders)
    assert [m.name for m in ext.REGISTRY] == list(MECHANISMS)
