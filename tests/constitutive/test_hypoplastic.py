"""Gudehus-Bauer hypoplasticity at the material point (thesis Table 2.1), tension positive."""

import math

import numpy as np
import pytest

import constitutive
from constitutive import ParameterError
from constitutive.hypoplastic import HypoplasticParameters, rate_numpy

I3 = np.eye(3)


def pine(**kw):
    return constitutive.get("hypoplastic", "pine-as-ground", **kw)


def rotation(angle, axis):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return I3 + math.sin(angle) * K + (1 - math.cos(angle)) * K @ K


@pytest.mark.parametrize(
    "field, value",
    [("e_c0", 0.4), ("e_i0", 1.0), ("n", 1.2), ("n", 0.0), ("h_s", 0.0), ("h_s", -5.0),
     ("phi_c", 90.0), ("phi_c", 0.0), ("alpha", -0.1), ("rtol", 0.5),
     ("integrator", "rk4")],
)
def test_invalid_parameters_name_field_value_and_range(field, value):
    with pytest.raises(ParameterError) as err:
        pine(**{field: value})
    msg = str(err.value)
    assert f"'{field}'" in msg and repr(value) in msg and "allowed" in msg


def test_h_i_has_minus_sign_of_the_alpha_term():
    # Table 2.1 prints a plus; consistency with e_i(p) needs the minus sign (module docstring)
    p = pine().params
    r = ((p.e_i0 - p.e_d0) / (p.e_c0 - p.e_d0)) ** p.alpha
    assert p.h_i == pytest.approx(1 / p.c1**2 + 1 / 3 - r / (p.c1 * math.sqrt(3)), rel=1e-14)


@pytest.mark.parametrize("integrator, tol", [("adaptive", 0.005), ("euler", 0.005)])
def test_isotropic_compression_from_loosest_state_follows_e_i(integrator, tol):
    # Table 2.1: e_i = e_i0 exp(-(3p/h_s)^n); tolerance 0.5 %, pine to 100 kPa
    model = pine(integrator=integrator)
    prm = model.params
    p0 = 10.0
    state = model.initial_state(1, -p0 * I3, prm.limit_void_ratios(p0)[2])
    D = -1e-3 / 3 * I3[None]
    W = np.zeros((1, 3, 3))
    worst = 0.0
    while -np.trace(state.stress[0]) / 3 < 1e5:
        model.update(state, D, W, 0.1)
        p = -np.trace(state.stress[0]) / 3
        worst = max(worst, abs(state.void_ratio[0] / prm.limit_void_ratios(p)[2] - 1))
    assert worst < tol
    # the stress stays isotropic
    s = state.stress[0]
    assert np.allclose(s, s[0, 0] * I3, rtol=1e-10)


def _undrained_triaxial(model, sign, strain=1.5, e0=0.9, p0=50e3, steps=3000):
    state = model.initial_state(1, -p0 * I3, e0)
    d = sign * 1.0
    D = np.diag([-d, d / 2, d / 2])[None]
    W = np.zeros((1, 3, 3))
    dt = strain / steps
    ratios = []
    for _ in range(steps):
        model.update(state, D, W, dt)
        s = -state.stress[0]
        p = np.trace(s) / 3
        q = abs(s[0, 0] - s[1, 1])
        ratios.append(q / p)
    return np.array(ratios), state


def test_critical_state_friction_in_triaxial_compression_is_phi_c():
    # Table 2.1 with cos(3 theta) = -1 in compression: q/p -> 6 sin(phi_c)/(3 - sin(phi_c)), 1 %
    model = pine()
    ratios, state = _undrained_triaxial(model, +1.0)
    s = math.sin(math.radians(model.params.phi_c))
    assert ratios[-1] == pytest.approx(6 * s / (3 - s), rel=0.01)
    assert abs(ratios[-1] - ratios[-200]) < 1e-3 * ratios[-1]  # steady
    # and the isochoric critical state sits on e_c(p): e is constant, p adjusts to it
    p = -np.trace(state.stress[0]) / 3
    assert model.params.limit_void_ratios(p)[1] == pytest.approx(state.void_ratio[0], rel=0.02)


def test_critical_state_in_triaxial_extension_matches_the_bauer_surface():
    # |s_hat*| = a1 at the critical state; in extension cos(3 theta) = +1, so
    # 2 c2 x^2 + c1 x - 1 = 0 for x = |s_hat*|, and q/p = 9 x / sqrt(6); 1 %
    model = pine()
    c1, c2 = model.params.c1, model.params.c2
    x = (-c1 + math.sqrt(c1**2 + 8 * c2)) / (4 * c2)
    ratios, _ = _undrained_triaxial(model, -1.0)
    assert ratios[-1] == pytest.approx(9 * x / math.sqrt(6), rel=0.01)


def test_compiled_kernel_matches_tensor_form_of_table_2_1():
    rng = np.random.default_rng(1)
    model = pine()
    n = 200
    A = rng.normal(size=(n, 3, 3)) * 0.2
    stress = -(np.eye(3) + 0.5 * (A + A.transpose(0, 2, 1))) * rng.uniform(1e2, 1e5, (n, 1, 1))
    # keep only points in compression (all principal stresses negative)
    keep = np.linalg.eigvalsh(stress).max(axis=1) < 0
    stress = stress[keep]
    n = stress.shape[0]
    e_d, e_c, e_i = model.params.limit_void_ratios(-np.trace(stress, axis1=1, axis2=2) / 3)
    e = e_d + rng.uniform(0.05, 0.95, n) * (e_i - e_d)
    G = rng.normal(size=(n, 3, 3))
    D = 0.5 * (G + G.transpose(0, 2, 1))
    W = 0.5 * (G - G.transpose(0, 2, 1))
    ref_s, ref_e = rate_numpy(model.params, stress, e, D, W)
    state = model.initial_state(n, stress, e)
    # one Euler step: (new - old)/dt is the kernel's rate, up to the round-off of the state
    # over dt: a few ulp of e (~0.5) are some 3e-16 / dt, at dt = 1e-9 above the 1e-5
    # tolerance of the smallest void-ratio rate here (0.013: 1.3e-7); at 1e-7 far below it
    dt = 1e-7
    euler = pine(integrator="euler")
    euler.update(state, D, W, dt)
    got = (state.stress - stress) / dt
    scale = np.abs(ref_s).max(axis=(1, 2))[:, None, None]
    assert np.abs(got - ref_s).max() / scale.max() < 1e-5
    assert np.allclose((state.void_ratio - e) / dt, ref_e, rtol=1e-5)


def test_objectivity_rotated_history_gives_rotated_stress():
    # a history rotated by a fixed R must give R sigma R^T (frame indifference), to round-off
    rng = np.random.default_rng(2)
    model = pine(integrator="euler")
    R = rotation(0.7, [1, 2, 3])
    s0 = -np.diag([30e3, 20e3, 15e3])
    G = rng.normal(size=(3, 3)) * 1e-2
    D = 0.5 * (G + G.T) - 0.02 * I3
    W = 0.5 * (G - G.T)
    a = model.initial_state(1, s0, 0.9)
    b = model.initial_state(1, R @ s0 @ R.T, 0.9)
    for _ in range(200):
        model.update(a, D[None], W[None], 0.05)
        model.update(b, (R @ D @ R.T)[None], (R @ W @ R.T)[None], 0.05)
    assert np.allclose(b.stress[0], R @ a.stress[0] @ R.T, rtol=1e-10, atol=1e-6)
    assert b.void_ratio[0] == pytest.approx(a.void_ratio[0], rel=1e-12)


def test_rigid_spin_rotates_stress_and_keeps_invariants():
    # D = 0: the Jaumann rate vanishes, so sigma(t) = exp(W t) sigma0 exp(-W t); 1e-6 relative
    model = pine(rtol=1e-8)
    s0 = -np.diag([30e3, 20e3, 15e3])
    w = 0.3
    W = np.array([[0, w, 0], [-w, 0, 0], [0, 0, 0]])
    state = model.initial_state(1, s0, 0.9)
    t = 2.0
    for _ in range(100):
        model.update(state, np.zeros((1, 3, 3)), W[None], t / 100)
    Q = rotation(-w * t, [0, 0, 1])  # exp(W t) for this W
    assert np.allclose(state.stress[0], Q @ s0 @ Q.T, rtol=1e-6, atol=1e-6 * 30e3)
    assert np.allclose(np.linalg.eigvalsh(state.stress[0]), np.sort(np.diag(s0)), rtol=1e-7)


def test_rate_independence():
    # the model is homogeneous of degree one in D: (D, dt) and (10 D, dt/10) give the same state
    D = np.array([[-1e-2, 4e-3, 0], [4e-3, 2e-3, 0], [0, 0, 0.0]])[None]
    W = np.array([[0, 4e-3, 0], [-4e-3, 0, 0], [0, 0, 0.0]])[None]
    for integrator in ("euler", "adaptive"):
        model = pine(integrator=integrator)
        a = model.initial_state(1, -1e3 * I3, 1.0)
        b = model.initial_state(1, -1e3 * I3, 1.0)
        for _ in range(100):
            model.update(a, D, W, 0.1)
            model.update(b, 10 * D, 10 * W, 0.01)
        assert np.allclose(a.stress, b.stress, rtol=1e-10)
        assert np.allclose(a.void_ratio, b.void_ratio, rtol=1e-12)


def test_substepping_converges_and_removes_step_size_dependence():
    # oedometric compression to ~30 kPa in one big solver step vs many small ones
    D = np.diag([-1.0, 0.0, 0.0])[None]
    W = np.zeros((1, 3, 3))

    def final(integrator, nsteps, rtol=1e-4):
        model = pine(integrator=integrator, rtol=rtol, max_substeps=10**6)
        st = model.initial_state(1, -100.0 * I3, 1.2)
        for _ in range(nsteps):
            model.update(st, D, W, 0.25 / nsteps)
        return st.stress[0, 0, 0]

    ref = final("adaptive", 1, rtol=1e-8)
    errs = [abs(final("adaptive", 1, rtol=r) / ref - 1) for r in (1e-2, 1e-3, 1e-4, 1e-5)]
    assert all(b < a for a, b in zip(errs, errs[1:], strict=False)), errs
    assert errs[-1] < 1e-5  # the global error follows the tolerance (about 1e-6 here)
    # step-size dependence: adaptive with 1 step vs 100 steps agree; Euler does not
    adaptive_spread = abs(final("adaptive", 1) / final("adaptive", 100) - 1)
    euler_spread = abs(final("euler", 10) / final("euler", 1000) - 1)
    assert adaptive_spread < 1e-3
    assert euler_spread > 10 * adaptive_spread


def test_vanishing_stress_detaches_without_nan_and_recovers():
    model = pine()
    st = model.initial_state(3, -50.0 * I3, [0.9, 2.5, 0.3])  # normal, looser than e_i, denser
    D = 0.05 * I3[None].repeat(3, 0)  # expansion: free fall below an outlet
    W = np.zeros((3, 3, 3))
    for _ in range(50):
        model.update(st, D, W, 0.1)
    assert np.isfinite(st.stress).all() and np.isfinite(st.void_ratio).all()
    assert st.detached.all()
    assert np.allclose(st.stress, -model.params.p_floor * I3)
    # compressing again: grains touch once e is back at e_i(p_floor), then compress along the
    # loosest line, so the first point ends on e_i(p) (2 %: contact resumes at the start of the
    # step after e crossed e_i(p_floor), here Delta e = 0.035 late); the one that started
    # looser than the loosest packing (e = 2.5) is still out of contact
    for _ in range(50):  # back to the initial void ratios
        model.update(st, -D, W, 0.1)
    assert np.allclose(st.void_ratio, [0.9, 2.5, 0.3], rtol=1e-12)
    assert list(st.detached) == [False, True, False]
    p = -np.trace(st.stress, axis1=1, axis2=2) / 3
    assert model.params.limit_void_ratios(p[0])[2] == pytest.approx(0.9, rel=0.02)
    assert np.isfinite(model.wave_speed(st)).all()


def test_impossible_compaction_raises_naming_the_point():
    model = pine()
    st = model.initial_state(2, -1e3 * I3, 1.0)
    D = np.zeros((2, 3, 3))
    D[1] = -0.5 * I3  # volumetric strain far beyond closing every pore
    with pytest.raises(FloatingPointError, match="point 1") as err:
        for _ in range(20):
            model.update(st, D, np.zeros((2, 3, 3)), 1.0)
    assert isinstance(err.value, constitutive.UpdateError) and err.value.point == 1


def test_update_reports_the_substepping_that_missed_its_tolerance():
    D = np.zeros((3, 3, 3))
    D[:] = np.diag([-0.05, 0.02, 0.02])
    W = np.zeros((3, 3, 3))
    for max_substeps, missed in ((2, True), (500, False)):
        model = pine(max_substeps=max_substeps, rtol=1e-9)
        st = model.initial_state(3, -1e3 * I3, 1.0)
        result = model.update(st, D, W, 1.0)
        assert isinstance(result, constitutive.UpdateResult)
        assert (result.unconverged > 0) == missed


def test_initial_zero_stress_starts_from_the_floor():
    model = pine()
    st = model.initial_state(2, np.zeros((3, 3)), 1.0)
    assert np.allclose(st.stress, -model.params.p_floor * I3) and st.detached.all()


def test_wave_speed_is_positive_and_grows_with_pressure():
    model = pine()
    st = model.initial_state(3, -np.array([1e2, 1e3, 1e4])[:, None, None] * I3, 1.0)
    c = model.wave_speed(st)
    assert (c > 0).all() and (np.diff(c) > 0).all()


def test_state_variables_declared_match_state():
    model = pine()
    st = model.initial_state(4, -1e3 * I3, 1.0)
    decl = model.state_variables()
    assert set(decl) == set(st.names())
    for name, var in decl.items():
        assert getattr(st, name).shape == (4, *var.shape)


def test_parameter_sets_of_the_thesis_load():
    sets = constitutive.parameter_sets("hypoplastic")
    expected = {"karlsruhe-sand", "pine-as-ground", "pine-engineered", "pine-rho350",
                "pine-rho400", "pine-rho430", "pine-rho500", "pine-rho550", "pine-mc9.5",
                "pine-mc30", "pine-mc50", "pine-mc80", "kfs-published"}
    assert expected <= set(sets)
    for name in expected:
        p = constitutive.load_parameters(name)
        assert isinstance(p, HypoplasticParameters)
        assert sets[name].source
    assert constitutive.load_parameters("karlsruhe-sand").h_s == pytest.approx(5.8e9)
    assert constitutive.load_parameters("pine-as-ground").h_s == pytest.approx(187.6e3)


@pytest.mark.parametrize("e, p", [(0.30, 10.0), (0.40, 50.0), (0.80, 10.0)])
def test_densest_limit_gives_a_point_below_e_d_the_pressure_of_the_densest_line(e, p):
    """A point at rest (D = 0) denser than the densest state at its pressure, e < e_d(p), gets
    p_d = h_s / 3 (ln(e_d0 / e))^(1/n) with the limit, where e = e_d(p_d); without it (the
    lab's default) and above e_d it keeps its stress."""
    model = constitutive.get("hypoplastic", "pine-as-ground")
    prm = model.params
    e_d = prm.limit_void_ratios(p)[0]
    results = {}
    for on in (False, True):
        model.densest_limit = on
        st = model.initial_state(1, -p * np.eye(3), e)
        model.update(st, np.zeros((1, 3, 3)), np.zeros((1, 3, 3)), 1e-4)
        results[on] = -np.trace(st.stress[0]) / 3.0
        assert st.void_ratio[0] == pytest.approx(e, abs=1e-15)
    assert results[False] == pytest.approx(p, rel=1e-9)
    if e < e_d:
        p_d = prm.h_s / 3.0 * np.log(prm.e_d0 / e) ** (1.0 / prm.n)
        assert results[True] == pytest.approx(p_d, rel=1e-9)
        assert prm.limit_void_ratios(results[True])[0] == pytest.approx(e, rel=1e-9)
    else:
        assert results[True] == pytest.approx(p, rel=1e-9)
