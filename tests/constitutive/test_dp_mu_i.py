"""DP-mu(I) at the material point (thesis Table 5.1, Eq. 5.1-5.2, Algorithm 1), tension +."""

import math

import numpy as np
import pytest

import constitutive
from constitutive import ParameterError
from constitutive.dp_mu_i import ReturnMappingError, return_map

I3 = np.eye(3)


def pine(**kw):
    return constitutive.get("dp_mu_i", "pine-dp-mu-i", **kw)


def simple_shear(rate, n=1, spin=False):
    D = np.zeros((n, 3, 3))
    D[:, 0, 1] = D[:, 1, 0] = 0.5 * rate
    W = np.zeros((n, 3, 3))
    if spin:  # v_x = rate * y
        W[:, 0, 1], W[:, 1, 0] = 0.5 * rate, -0.5 * rate
    return D, W


def mu_T7(prm, gamma_dot, p):
    """Eq. T3 and T7 written out independently of the model code."""
    I = gamma_dot * prm.d * math.sqrt(prm.particle_density / p)
    return prm.mu_s + (prm.mu_2 - prm.mu_s) / (prm.I_0 / I + 1.0)


# -- parameters -------------------------------------------------------------------------------
def test_table_5_2_values():
    # thesis Table 5.2 and sec. 5.3.6 (single I_0)
    p = pine().params
    assert (p.nu, p.d, p.particle_density, p.I_0) == (0.4, 0.82e-3, 430.0, 0.0009)
    assert (p.mu_s, p.mu_2, p.psi, p.shear_measure) == (0.8156, 1.4826, 0.0, "tau")
    assert p.mu_s == pytest.approx(math.tan(math.radians(39.2)), abs=1e-4)
    assert p.mu_2 == pytest.approx(math.tan(math.radians(56.0)), abs=1e-4)
    # the shipped set: mu(I) of the total rate (Table 5.1), and the densest compression line
    # of the hypoplastic pine-as-ground set (Table 2.3: e_d0 = 0.50, h_s = 187.6 kPa, n = 0.30)
    shipped = constitutive.get("dp_mu_i", "pine-dp-mu-i").params
    assert shipped.rate_measure == "total"
    hypo = constitutive.get("hypoplastic", "pine-as-ground").params
    assert (shipped.e_d0, shipped.h_s, shipped.n_d) == (hypo.e_d0, hypo.h_s, hypo.n)


@pytest.mark.parametrize(
    "field, value",
    [("mu_2", 0.5), ("mu_s", 0.0), ("I_0", 0.0), ("d", -1e-3), ("psi", 90.0), ("psi", -1.0),
     ("nu", 0.5), ("E_ref", 0.0), ("E_exponent", 1.5), ("particle_density", 0.0),
     ("shear_measure", "sigma"), ("max_iterations", 0), ("rate_measure", "elastic"),
     ("e_d0", -0.1), ("h_s", 0.0)],
)
def test_invalid_parameters_name_field_value_and_range(field, value):
    with pytest.raises(ParameterError) as err:
        pine(**{field: value})
    msg = str(err.value)
    assert f"'{field}'" in msg and "allowed" in msg


# -- elasticity -------------------------------------------------------------------------------
def test_elastic_step_stays_elastic():
    # below the cone: sigma = sigma_0 + C(p_0) : D dt exactly (Eq. T5 with E(p_0)), no iteration
    m = pine()
    prm = m.params
    p0 = 2000.0
    st = m.initial_state(1, -p0 * I3, 1.0)
    D = np.zeros((1, 3, 3))
    D[0] = [[-1e-3, 2e-3, 0], [2e-3, 5e-4, 0], [0, 0, 0]]
    m.update(st, D, np.zeros((1, 3, 3)), 1.0)
    K, G = prm.moduli(p0)
    eps = D[0]
    ref = -p0 * I3 + (K - 2 * G / 3) * np.trace(eps) * I3 + 2 * G * eps
    assert np.allclose(st.stress[0], ref, rtol=1e-13, atol=1e-12 * p0)
    assert st.newton_iterations[0] == 0 and st.plastic_shear_strain[0] == 0.0
    assert m.yield_function(st.stress, D)[0] < 0


def test_youngs_modulus_follows_the_hypoplastic_oedometer():
    # origin of E(p) (dp_mu_i docstring): an elastic DP point (nu = 0.4) reproduces the
    # oedometric loading stiffness of hypoplastic pine-as-ground from e0 = 1.06 within 6 %
    # for sigma_v = 0.2-50 kPa
    hypo = constitutive.get("hypoplastic", "pine-as-ground")
    st = hypo.initial_state(1, -10.0 * I3, 1.06)
    rate, dt = 1e-3, 0.5
    D = np.zeros((1, 3, 3))
    D[0, 2, 2] = -rate
    W = np.zeros((1, 3, 3))
    sv = [10.0]
    while sv[-1] < 60e3:
        hypo.update(st, D, W, dt)
        sv.append(-st.stress[0, 2, 2])
    sv = np.array(sv)
    M = np.gradient(sv, rate * dt)
    prm = pine().params
    nu = prm.nu
    p_dp = sv * (1 + 2 * nu / (1 - nu)) / 3
    E_needed = M * (1 + nu) * (1 - 2 * nu) / (1 - nu)
    sel = (sv > 200) & (sv < 50e3)
    rel = prm.youngs_modulus(p_dp[sel]) / E_needed[sel] - 1
    assert np.abs(rel).max() < 0.06
    assert prm.youngs_modulus(0.0) == prm.E_min > 0


def test_wave_speed_uses_E_of_p_and_bulk_density():
    m = pine()
    st = m.initial_state(3, -np.array([0.0, 1e3, 1e4])[:, None, None] * I3, 1.0)
    E = np.array([600.0, 18.2e3, 18.2e3 * 10**0.74])
    nu = 0.4
    ref = np.sqrt(E * (1 - nu) / ((1 + nu) * (1 - 2 * nu)) / (430.0 / 2.0))
    assert np.allclose(m.wave_speed(st), ref, rtol=1e-12)


def test_a_point_out_of_contact_has_the_wave_speed_of_one_at_e_max():
    """A cell a remesh left nearly empty (a thousandth of its neighbour's density, e ~ 2000)
    carries no stress; its speed for the stable step is that of the same point compacted to
    e_max, where it would stiffen again, not the 30-fold one of its own density."""
    m = pine()
    e = np.array([0.9, m.params.e_max, 2000.0])
    st = m.initial_state(3, np.zeros((3, 3, 3)), e)
    c = m.wave_speed(st)
    E, nu = 600.0, 0.4  # E at zero pressure
    modulus = E * (1 - nu) / ((1 + nu) * (1 - 2 * nu))
    assert c[0] == pytest.approx(np.sqrt(modulus / (430.0 / 1.9)), rel=1e-12)
    assert c[2] == pytest.approx(c[1], rel=1e-12)
    assert c[1] == pytest.approx(np.sqrt(modulus / (430.0 / (1.0 + m.params.e_max))), rel=1e-12)


# -- return mapping ---------------------------------------------------------------------------
@pytest.mark.parametrize("psi", [0.0, 10.0])
@pytest.mark.parametrize("rate", [1e-3, 1.0, 100.0])
def test_returned_stress_lies_on_the_yield_surface(psi, rate):
    # every plastic point ends on the cone (|F| / (tau + mu_s p) < 1e-8, Eq. T6) or on the
    # tension cut-off (largest principal stress 0), and none outside either
    m = pine(psi=psi)
    rng = np.random.default_rng(11)
    n = 200
    p0 = rng.uniform(100.0, 5e3, n)
    st = m.initial_state(n, -p0[:, None, None] * I3, 1.0)
    D = rate * rng.normal(size=(n, 3, 3))
    D = 0.5 * (D + np.swapaxes(D, 1, 2))
    D -= 0.8 * np.trace(D, axis1=1, axis2=2)[:, None, None] * I3 / 3  # mostly shear
    m.update(st, D, np.zeros((n, 3, 3)), 0.3 / rate)
    s = st.stress - np.trace(st.stress, axis1=1, axis2=2)[:, None, None] * I3 / 3
    tau = np.sqrt(np.einsum("nij,nij->n", s, s) / 2)
    p = -np.trace(st.stress, axis1=1, axis2=2) / 3
    F = m.yield_function(st.stress, D)
    scale = tau + m.params.mu_s * np.abs(p) + 1e-300
    top = np.linalg.eigvalsh(st.stress)[:, -1]
    plastic = (st.plastic_shear_strain > 0) & (p > 0)
    on_cone = np.abs(F) < 1e-8 * scale
    on_cut = np.abs(top) < 1e-8 * scale
    assert plastic.sum() > 50
    assert np.all((on_cone | on_cut)[plastic])
    assert np.all(F <= 1e-8 * scale)
    assert np.all(top <= 1e-8 * scale)
    assert np.all(np.isfinite(st.stress))
    # the cone reaches tension only where mu(I) > sqrt(3)/2: at the fast rate, not the slow
    assert (on_cut & plastic & ~on_cone).any() == (rate >= 1.0)


def test_newton_converges_quadratically():
    # Eq. 5.2 with psi = 20 deg (p, hence mu(I(p)), changes during the return): the residual
    # sequence is 4.8e-1, 9.9e-3, 2.5e-6, 1.7e-13 -- r_{k+1} / r_k^2 stays ~0.03-0.04
    prm = pine(psi=20.0).params
    K, G = prm.moduli(1000.0)
    gamma_dot = 1.7  # I ~ I_0 at p = 1 kPa, where mu(I) bends most
    hist = []
    p, tau, dlam, it, ok = return_map(prm, np.array([1000.0]), np.array([3000.0]),
                                      np.array([gamma_dot]), K, G, history=hist)
    r = np.array([h[0] for h in hist])
    assert ok[0] and 3 <= it[0] <= 5 and r[-1] < 1e-12
    ratio = r[1:][r[:-1] > 1e-10] / r[:-1][r[:-1] > 1e-10] ** 2
    assert ratio.max() < 0.1 and ratio.max() / ratio.min() < 3.0
    digits = -np.log10(r[1:])
    assert digits[2] > 1.8 * digits[1]  # correct digits roughly double
    # the converged point satisfies all three rows of Eq. 5.1
    assert p[0] - 1000.0 == pytest.approx(K * math.tan(math.radians(20.0)) * dlam[0], rel=1e-12)
    assert 3000.0 - tau[0] == pytest.approx(G * dlam[0], rel=1e-12)  # 2 G kappa^2 = G
    assert tau[0] == pytest.approx(mu_T7(prm, gamma_dot, p[0]) * p[0], rel=1e-12)


def test_psi_zero_return_is_exact_in_one_iteration():
    prm = pine().params
    K, G = prm.moduli(1000.0)
    hist = []
    p, tau, _, it, ok = return_map(prm, np.array([1000.0]), np.array([3000.0]),
                                   np.array([1.0]), K, G, history=hist)
    assert it[0] == 1 and p[0] == 1000.0 and hist[-1][0] < 1e-15


def test_non_convergence_raises():
    m = pine(psi=20.0, max_iterations=1)
    st = m.initial_state(1, -1000.0 * I3, 1.0)
    D, W = simple_shear(5.0)
    with pytest.raises(ReturnMappingError, match="did not converge"):
        m.update(st, D, W, 0.2)


@pytest.mark.parametrize("psi", [0.0, 10.0])
def test_tension_returns_to_the_apex(psi):
    # p_tr <= 0 (or a non-associated return that would reach tau = 0 at p <= 0): zero stress
    m = pine(psi=psi)
    st = m.initial_state(2, -100.0 * I3, 1.0)
    D = np.zeros((2, 3, 3))
    D[0] = 0.05 * I3  # isotropic extension
    D[1] = 0.05 * I3
    D[1, 0, 1] = D[1, 1, 0] = 0.2  # and shear
    m.update(st, D, np.zeros((2, 3, 3)), 1.0)
    assert np.all(st.stress == 0.0)
    assert np.all(st.inertial_number == 0.0) and np.all(np.isfinite(st.mu))
    # the next step starts from zero stress with E_min and stays finite
    m.update(st, -D, np.zeros((2, 3, 3)), 0.01)
    assert np.all(np.isfinite(st.stress)) and np.all(m.wave_speed(st) > 0)


# -- steady simple shear ----------------------------------------------------------------------
RATES = [1e-3, 0.1, 1.0, 10.0, 100.0]


@pytest.mark.parametrize("shear_rate", RATES)
def test_steady_simple_shear_gives_tau_over_p_equal_mu_of_I(shear_rate):
    # tau_xy / p = mu(I) of Eq. T7 within 1e-6 relative (the chosen shear measure), up to 1:
    # the symmetric part of simple shear, isochoric with psi = 0, keeps sigma_xx = sigma_yy =
    # -p_n, so the Mohr circle reaches zero stress at tau = p and the tension cut-off holds
    # tau_xy / p at 1 where mu(I) is larger (I above 2.5e-3 here)
    m = pine()
    p_n = 1000.0
    st = m.initial_state(1, -p_n * I3, 1.0)
    D, W = simple_shear(shear_rate)
    dt = 0.02 / shear_rate
    for _ in range(30):  # 0.6 total shear; elastic limit ~0.25 at mu_2
        m.update(st, D, W, dt)
    ref = mu_T7(m.params, shear_rate, p_n)
    assert st.stress[0, 0, 1] / p_n == pytest.approx(min(ref, 1.0), rel=1e-6)
    assert st.stress[0, 1, 1] == pytest.approx(-p_n, rel=1e-12)
    assert st.mu[0] == pytest.approx(ref, rel=1e-12)
    I = shear_rate * 0.82e-3 * math.sqrt(430.0 / p_n)
    assert st.inertial_number[0] == pytest.approx(I, rel=1e-12)


@pytest.mark.parametrize("shear_rate", RATES)
def test_plastic_rate_measure_gives_the_same_steady_simple_shear(shear_rate):
    # rate_measure = "plastic": mu(I) takes the shear rate of the return itself. In steady
    # shear the stress is constant, the elastic rate is zero and the plastic rate is the total
    # one, so tau_xy / p = mu(I) of the total rate again (to 1e-6, the transient decays by
    # 1 + G dt / eta per step); where the cut-off holds tau_xy / p at 1 it holds it there too
    m = pine(rate_measure="plastic")
    p_n = 1000.0
    st = m.initial_state(1, -p_n * I3, 1.0)
    D, W = simple_shear(shear_rate)
    dt = 0.02 / shear_rate
    for _ in range(60):
        m.update(st, D, W, dt)
    ref = mu_T7(m.params, shear_rate, p_n)
    assert st.stress[0, 0, 1] / p_n == pytest.approx(min(ref, 1.0), rel=1e-6)
    assert st.stress[0, 1, 1] == pytest.approx(-p_n, rel=1e-12)
    if ref < 1.0:
        assert st.mu[0] == pytest.approx(ref, rel=1e-6)
        I = shear_rate * 0.82e-3 * math.sqrt(430.0 / p_n)
        assert st.inertial_number[0] == pytest.approx(I, rel=1e-6)


def test_plastic_rate_measure_starts_from_the_quasi_static_cone():
    # the first plastic step of a point at rest: the return's own rate sets mu, so a point
    # that just reaches the cone flows at mu_s and mu rises with its plastic rate, never
    # above mu(I) of the total rate (the elastic part of the step is not plastic flow)
    total, plastic = pine(), pine(rate_measure="plastic")
    p_n = 1000.0
    rate = 0.3  # mu(I) = 0.92: below the cut-off
    D, W = simple_shear(rate)
    a = total.initial_state(1, -p_n * I3, 1.0)
    b = plastic.initial_state(1, -p_n * I3, 1.0)
    mus = []
    for _ in range(80):
        total.update(a, D, W, 0.02 / rate)
        plastic.update(b, D, W, 0.02 / rate)
        if b.plastic_shear_strain[0] > 0:
            mus.append((b.mu[0], a.mu[0]))
    mus = np.array(mus)
    assert len(mus) > 10
    assert mus[0, 0] < mus[0, 1]
    assert np.all(np.diff(mus[:, 0]) >= -1e-12) and np.all(mus[:, 0] <= mus[:, 1] * (1 + 1e-12))
    assert mus[-1, 0] == pytest.approx(mus[-1, 1], rel=1e-6)


def test_simple_shear_with_spin_keeps_the_invariant_ratio():
    # with the spin of true simple shear the stress ratio |s|/(sqrt 2 p) = min(mu(I), 1) still
    # holds to 1e-6 (the deviator stays in the plane, where its largest eigenvalue is
    # |s|/sqrt 2: the cut-off at 1); the Jaumann rotation tilts it by O(tau/G), so tau_xy/p is
    # a few % lower
    m = pine()
    p_n = 1000.0
    rates = np.array(RATES)
    for rate in rates:
        st = m.initial_state(1, -p_n * I3, 1.0)
        D, W = simple_shear(rate, spin=True)
        for _ in range(60):
            m.update(st, D, W, 0.02 / rate)
        s = st.stress[0] - np.trace(st.stress[0]) / 3 * I3
        p = -np.trace(st.stress[0]) / 3
        ref = min(mu_T7(m.params, rate, p), 1.0)
        assert math.sqrt(np.sum(s * s) / 2) / p == pytest.approx(ref, rel=1e-6)
        assert p == pytest.approx(p_n, rel=1e-12)
        assert 0.9 * ref < st.stress[0, 0, 1] / p < ref


def test_q_measure_is_the_literal_table_5_1_reading():
    # shear_measure = "q": q/p = mu(I) with gamma_dot = sqrt(2) eps_s_dot = sqrt(2/3) gamma_eng,
    # hence tau_xy/p = mu/sqrt(3) in simple shear (the reason "tau" is the default)
    m = pine(shear_measure="q")
    p_n, rate = 1000.0, 1.0
    st = m.initial_state(1, -p_n * I3, 1.0)
    D, W = simple_shear(rate)
    for _ in range(30):
        m.update(st, D, W, 0.02)
    ref = mu_T7(m.params, math.sqrt(2.0 / 3.0) * rate, p_n)
    assert math.sqrt(3.0) * st.stress[0, 0, 1] / p_n == pytest.approx(ref, rel=1e-6)


# -- densest packing -----------------------------------------------------------------------
def test_a_point_denser_than_the_densest_packing_takes_the_densest_lines_pressure():
    # compacted from zero stress, a point keeps E(p) until its void ratio passes the densest
    # one at its pressure, e_d(p) = e_d0 exp(-(3p/h_s)^n); from there its pressure is that of
    # the densest line, p_d = h_s/3 (ln(e_d0/e))^(1/n), whatever stress it carried before: a
    # point that loses its pressure at the apex again and again still pushes back on its
    # neighbours as it is compacted (without the line it would be soft down to e = 0)
    m = pine()
    assert not m.densest_limit  # off by default, as the hypoplastic plugin's
    m.densest_limit = True
    prm = m.params
    st = m.initial_state(2, np.zeros((2, 3, 3)), 0.5)
    D = np.zeros((2, 3, 3))
    D[:] = -0.025 * I3 / 3.0  # isotropic compression, 2.5 %/s in volume: e 0.50 -> 0.17
    es, ps = [], []
    for _ in range(100):
        m.update(st, D, np.zeros((2, 3, 3)), 0.1)
        st.stress[1] = 0.0  # the second point loses its pressure every step (detached)
        es.append(st.void_ratio[0])
        ps.append(-np.trace(st.stress[0]) / 3)
    es, ps = np.array(es), np.array(ps)
    e_d = prm.e_d0 * np.exp(-(3 * ps / prm.h_s) ** prm.n_d)
    assert np.all(es >= e_d * (1 - 1e-12))  # never denser than the densest state
    on_line = es <= e_d * (1 + 1e-9)
    assert on_line.sum() > 50 and not on_line[0]
    p_d = prm.h_s / 3 * np.log(prm.e_d0 / es[on_line]) ** (1 / prm.n_d)
    np.testing.assert_allclose(ps[on_line], p_d, rtol=1e-9)
    # the same compaction without the densest state carries the E(p) pressure only
    off = pine()
    st2 = off.initial_state(1, np.zeros((1, 3, 3)), 0.5)
    for _ in range(100):
        off.update(st2, D[:1], np.zeros((1, 3, 3)), 0.1)
    assert st2.void_ratio[0] == pytest.approx(es[-1], rel=1e-12)  # the same kinematics
    assert -np.trace(st2.stress[0]) / 3 < 0.5 * ps[-1]
    # the point stripped of its stress every step takes the densest line's pressure again
    m.update(st, D, np.zeros((2, 3, 3)), 0.1)
    p2 = -np.trace(st.stress, axis1=1, axis2=2) / 3
    assert p2[1] == pytest.approx(p2[0], rel=1e-9)
    assert p2[1] == pytest.approx(prm.h_s / 3 * np.log(prm.e_d0 / st.void_ratio[1])
                                  ** (1 / prm.n_d), rel=1e-12)


# -- cohesionless: no tension, no stress out of contact ---------------------------------------
def test_extension_shaped_deviator_is_cut_off_at_zero_principal_stress():
    # a deviator of triaxial-extension shape, along diag(-1, -1, 2) (tension positive),
    # reaches sigma_max = 0 at tau/p = sqrt(3)/2; loaded fast (mu(I) -> mu_2 = 1.48) it would
    # reach tau/p = 1.48 on the cone; the cut-off keeps it at sqrt(3)/2, at the same p
    m = pine()
    p0 = 1000.0
    st = m.initial_state(1, -p0 * I3, 1.0)
    D = np.zeros((1, 3, 3))
    D[0] = np.diag([-1.0, -1.0, 2.0]) * 5.0  # isochoric, fast
    for _ in range(40):
        m.update(st, D, np.zeros_like(D), 2e-3)
    S = st.stress[0]
    p = -np.trace(S) / 3
    s = S + p * I3
    tau = math.sqrt(np.sum(s * s) / 2)
    assert p == pytest.approx(p0, rel=1e-9)  # psi = 0: the cut-off keeps p
    assert np.linalg.eigvalsh(S)[-1] == pytest.approx(0.0, abs=1e-9 * p0)
    assert tau / p == pytest.approx(math.sqrt(3) / 2, rel=1e-9)
    assert st.mu[0] > 1.4  # the rate's friction, which the cone alone would have allowed


def test_point_looser_than_e_max_carries_no_stress_until_compacted_back():
    m = pine()
    st = m.initial_state(1, -500.0 * I3, 1.0)
    D = np.zeros((1, 3, 3))
    D[0] = 0.1 * I3  # dilate past e_max = 1.06: (1 + e) grows by exp(0.3 dt)
    m.update(st, D, np.zeros_like(D), 0.2)
    assert st.void_ratio[0] > m.params.e_max
    assert np.all(st.stress == 0.0) and st.inertial_number[0] == 0.0
    # compressed while still out of contact: no stress
    m.update(st, -0.1 * D, np.zeros_like(D), 0.1)
    assert st.void_ratio[0] > m.params.e_max and np.all(st.stress == 0.0)
    # compacted back below e_max, it builds pressure again from zero
    for _ in range(10):
        m.update(st, -D, np.zeros_like(D), 0.05)
    assert st.void_ratio[0] < m.params.e_max
    assert -np.trace(st.stress[0]) / 3 > 0.0
