"""Baseline models at the material point: linear elastic, von Mises, Mohr-Coulomb (tension +)."""

import math

import numpy as np
import pytest

import constitutive
from constitutive import ParameterError
from constitutive.linear_elastic import lame, spin_rotation

I3 = np.eye(3)


def rotation(angle, axis):
    """Rodrigues: the exact rotation exp(angle K) about ``axis``."""
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return I3 + math.sin(angle) * K + (1 - math.cos(angle)) * K @ K


def shear_D(rate, n=1):
    D = np.zeros((n, 3, 3))
    D[:, 0, 1] = D[:, 1, 0] = 0.5 * rate
    return D


ZERO = np.zeros((1, 3, 3))

# prestress inside every model's elastic range (Pa) and the model under test
PRESTRESS = np.array([[-1500.0, 120.0, -40.0], [120.0, -1200.0, 60.0], [-40.0, 60.0, -1000.0]])
MODELS = [
    ("linear_elastic", "linear-elastic-verification"),
    ("von_mises", "von-mises-verification"),
    ("mohr_coulomb", "pine-mohr-coulomb"),
    ("dp_mu_i", "pine-dp-mu-i"),
]


# -- parameters -------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "model, field, value",
    [("linear_elastic", "nu", 0.5), ("linear_elastic", "E", 0.0),
     ("linear_elastic", "particle_density", -1.0), ("von_mises", "c", 0.0),
     ("von_mises", "nu", -1.0), ("mohr_coulomb", "phi", 90.0), ("mohr_coulomb", "psi", 45.0),
     ("mohr_coulomb", "c", -1.0), ("mohr_coulomb", "tension_cutoff", -5.0),
     ("mohr_coulomb", "E", float("nan"))],
)
def test_invalid_parameters_name_field_value_and_range(model, field, value):
    with pytest.raises(ParameterError) as err:
        constitutive.get(model, **{field: value})
    msg = str(err.value)
    assert f"'{field}'" in msg and "allowed" in msg


def test_parameter_sets_load_with_sources():
    sets = constitutive.parameter_sets()
    for name, model in [("pine-mohr-coulomb", "mohr_coulomb"),
                        ("pine-mohr-coulomb-psi0.1", "mohr_coulomb"),
                        ("linear-elastic-verification", "linear_elastic"),
                        ("von-mises-verification", "von_mises")]:
        assert sets[name].model == model and sets[name].source
        constitutive.get(model, name)
    mc = constitutive.get("mohr_coulomb", "pine-mohr-coulomb").params
    assert (mc.phi, mc.psi, mc.c) == (39.2, 5.0, 0.0)  # thesis sec. 2.5.1
    assert constitutive.get("mohr_coulomb", "pine-mohr-coulomb-psi0.1").params.psi == 0.1


# -- shared kinematics ------------------------------------------------------------------------
def test_spin_rotation_is_the_cayley_transform():
    # closed form against (I - A)^-1 (I + A), A = W dt/2; exact to rounding
    rng = np.random.default_rng(1)
    W = rng.normal(size=(5, 3, 3))
    W = W - np.swapaxes(W, 1, 2)
    dt = 0.3
    A = 0.5 * dt * W
    ref = np.linalg.solve(I3 - A, I3 + A)
    R = spin_rotation(W, dt)
    assert np.allclose(R, ref, rtol=0, atol=1e-13)
    assert np.allclose(R @ np.swapaxes(R, 1, 2), I3, rtol=0, atol=1e-13)


@pytest.mark.parametrize("model, pset", MODELS)
def test_rigid_spin_rotates_stress_and_keeps_invariants(model, pset):
    # objectivity: with D = 0 the stress co-rotates; invariants exact to 1e-12, the rotation
    # matches exp(W t) to the Hughes-Winget error (omega dt)^3/12 per step (< 1e-5 here)
    m = constitutive.get(model, pset)
    st = m.initial_state(1, PRESTRESS, 0.8)
    omega, dt, steps = 2.0, 0.005, 100
    axis = np.array([1.0, 2.0, 2.0]) / 3.0
    Kx = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    W = (omega * Kx)[None]
    for _ in range(steps):
        m.update(st, ZERO, W, dt)
    Q = rotation(omega * dt * steps, axis)
    ref = Q @ PRESTRESS @ Q.T
    scale = np.abs(PRESTRESS).max()
    assert np.allclose(np.linalg.eigvalsh(st.stress[0]), np.linalg.eigvalsh(PRESTRESS),
                       rtol=0, atol=1e-12 * scale)
    assert np.abs(st.stress[0] - ref).max() < 1e-5 * scale
    assert np.abs(st.stress[0] - PRESTRESS).max() > 0.1 * scale  # it did rotate
    assert st.void_ratio[0] == pytest.approx(0.8, abs=1e-15)


@pytest.mark.parametrize("model, pset", MODELS)
def test_void_ratio_follows_the_volume_ratio(model, pset):
    # de/dt = (1 + e) tr D integrates to 1 + e = (1 + e0) exp(eps_v), exact to rounding
    m = constitutive.get(model, pset)
    st = m.initial_state(1, PRESTRESS, 1.0)
    D = np.zeros((1, 3, 3))
    D[0] = np.diag([-0.002, -0.001, 0.0005])
    for _ in range(20):
        m.update(st, D, ZERO, 1.0)
    assert st.void_ratio[0] == pytest.approx(2.0 * math.exp(-0.05) - 1.0, rel=1e-13)
    assert set(m.state_variables()) == set(st.names())


# -- linear elastic ---------------------------------------------------------------------------
def test_uniaxial_strain_gives_lambda_plus_2G():
    # Hooke: sigma_xx = (lambda + 2G) eps, sigma_yy = sigma_zz = lambda eps; exact (1e-12)
    m = constitutive.get("linear_elastic", "linear-elastic-verification")
    lam, G = lame(m.params.E, m.params.nu)
    st = m.initial_state(1, 0.0, 0.5)
    D = np.zeros((1, 3, 3))
    D[0, 0, 0] = -1e-3
    for _ in range(50):
        m.update(st, D, ZERO, 0.1)
    eps = -1e-3 * 5.0
    assert st.stress[0, 0, 0] == pytest.approx((lam + 2 * G) * eps, rel=1e-12)
    assert st.stress[0, 1, 1] == pytest.approx(lam * eps, rel=1e-12)
    assert st.stress[0, 2, 2] == pytest.approx(lam * eps, rel=1e-12)


def test_wave_speed_uses_bulk_density():
    # c = sqrt((K + 4G/3) / (rho_p / (1 + e))) = sqrt(E (1-nu) / ((1+nu)(1-2nu) rho))
    m = constitutive.get("linear_elastic", "linear-elastic-verification")
    st = m.initial_state(3, 0.0, [0.5, 1.0, 2.0])
    p = m.params
    rho = p.particle_density / (1 + st.void_ratio)
    ref = np.sqrt(p.E * (1 - p.nu) / ((1 + p.nu) * (1 - 2 * p.nu)) / rho)
    assert np.allclose(m.wave_speed(st), ref, rtol=1e-14)


# -- von Mises --------------------------------------------------------------------------------
def test_von_mises_return_lands_on_the_yield_surface():
    # radial return: sqrt(3 J2) = sqrt(3) c to 1e-12 relative at plastic points, <= elsewhere
    m = constitutive.get("von_mises", "von-mises-verification")
    rng = np.random.default_rng(7)
    n = 200
    st = m.initial_state(n, -2000.0 * I3, 0.5)
    D = rng.normal(size=(n, 3, 3)) * rng.uniform(0, 3e-3, size=(n, 1, 1))
    D = 0.5 * (D + np.swapaxes(D, 1, 2))
    m.update(st, D, ZERO.repeat(n, 0), 1.0)
    f = m.yield_function(st.stress) / (math.sqrt(3) * m.params.c)
    plastic = st.plastic_strain > 0
    assert 20 < plastic.sum() < n
    assert np.abs(f[plastic]).max() < 1e-12
    assert f.max() < 1e-12
    # the pressure stays elastic
    K = m.params.E / (3 * (1 - 2 * m.params.nu))
    p_ref = 2000.0 - K * np.trace(D, axis1=1, axis2=2)
    assert np.allclose(-np.trace(st.stress, axis1=1, axis2=2) / 3, p_ref, rtol=1e-12)


def test_von_mises_pure_shear_saturates_at_c():
    # pure shear (no spin): tau -> c exactly; all later shear is plastic, d eps_p = dgamma/sqrt 3
    m = constitutive.get("von_mises", "von-mises-verification")
    G = lame(m.params.E, m.params.nu)[1]
    st = m.initial_state(1, -500.0 * I3, 0.5)
    rate, dt = 1e-3, 0.5
    taus = []
    for _ in range(10):
        m.update(st, shear_D(rate), ZERO, dt)
        taus.append(st.stress[0, 0, 1])
    c = m.params.c
    gamma = 10 * rate * dt
    assert taus[0] == pytest.approx(G * rate * dt, rel=1e-12)  # elastic first step
    assert taus[-1] == pytest.approx(c, rel=1e-12)
    assert st.plastic_strain[0] == pytest.approx((gamma - c / G) / math.sqrt(3), rel=1e-10)
    assert np.allclose(np.diag(st.stress[0]), -500.0, rtol=1e-14)
    # with the spin of simple shear the invariant still saturates at c
    st = m.initial_state(1, -500.0 * I3, 0.5)
    W = np.zeros((1, 3, 3))
    W[0, 0, 1], W[0, 1, 0] = 0.5 * rate, -0.5 * rate
    for _ in range(10):
        m.update(st, shear_D(rate), W, dt)
    assert -m.yield_function(st.stress)[0] < 1e-12 * c


# -- Mohr-Coulomb -----------------------------------------------------------------------------
def mc(**kw):
    return constitutive.get("mohr_coulomb", "pine-mohr-coulomb", **kw)


@pytest.mark.parametrize("c, cutoff", [(0.0, None), (300.0, None), (300.0, 100.0)])
def test_mohr_coulomb_return_satisfies_the_criterion(c, cutoff):
    # every return type (plane, both edges, apex): max_i f_i <= 1e-8 relative, and = 0 where
    # the return was onto the cone
    m = mc(c=c, tension_cutoff=cutoff)
    rng = np.random.default_rng(3)
    n = 400
    st = m.initial_state(n, -1000.0 * I3, 1.0)
    D = rng.normal(size=(n, 3, 3)) * rng.uniform(0, 0.2, size=(n, 1, 1))
    D = 0.5 * (D + np.swapaxes(D, 1, 2))
    code = m.update(st, D, ZERO.repeat(n, 0), 1.0).return_type
    ev = np.linalg.eigvalsh(st.stress)
    scale = np.abs(ev).max(axis=1) + c + 1e-300
    f = m.yield_function(st.stress) / scale
    assert f.max() < 1e-8
    capped = np.zeros(n, dtype=bool)
    if cutoff is not None:
        top = ev.max(axis=1)
        assert top.max() <= cutoff * (1 + 1e-12)
        capped = top >= cutoff * (1 - 1e-12)
        assert capped.sum() > 10
    on_cone = (code >= 1) & (code <= 4) & ~capped
    assert np.abs(f[on_cone]).max() < 1e-8
    assert {0, 1, 2, 3, 4} <= set(np.unique(code).tolist())
    apex = (code == 4) & ~capped
    assert apex.any() or cutoff is not None  # a cut-off below c cot(phi) caps the apex
    assert np.allclose(ev[apex], m.params.apex, rtol=0, atol=1e-9 * (1 + c))


@pytest.mark.parametrize("pset", ["pine-mohr-coulomb", "pine-mohr-coulomb-psi0.1"])
def test_mohr_coulomb_plastic_dilatancy_matches_psi(pset):
    # flow rule (g of the docstring): on the main plane tr(d eps_p) / (d eps_p1 - d eps_p3)
    # = sin psi; plastic strain computed independently as D dt - C^-1 (sigma - sigma_old)
    m = constitutive.get("mohr_coulomb", pset)
    p = m.params
    K = p.E / (3 * (1 - 2 * p.nu))
    G = p.E / (2 * (1 + p.nu))
    s0 = np.diag([-1000.0, -800.0, -2500.0])  # inside the cone (sigma_2 between)
    st = m.initial_state(1, s0, 1.0)
    D = np.zeros((1, 3, 3))
    D[0] = np.diag([0.05, 0.0, -0.05])
    assert m.update(st, D, ZERO, 1.0).return_type[0] == 1
    ds = st.stress[0] - s0
    de_el = (ds - np.trace(ds) / 3 * I3) / (2 * G) + np.trace(ds) / (9 * K) * I3
    dep = np.linalg.eigvalsh(D[0] - de_el)
    ratio = dep.sum() / (dep.max() - dep.min())
    assert ratio == pytest.approx(math.sin(math.radians(p.psi)), rel=1e-9, abs=1e-12)
    assert dep[2] / dep[0] == pytest.approx(-(1 + math.sin(math.radians(p.psi)))
                                            / (1 - math.sin(math.radians(p.psi))), rel=1e-9)
    assert st.plastic_volumetric_strain[0] == pytest.approx(dep.sum(), rel=1e-9)
    assert st.plastic_shear_strain[0] == pytest.approx(dep.max() - dep.min(), rel=1e-9)


def test_mohr_coulomb_stops_dilating_at_the_cutoff_void_ratio():
    # the pine set dilates at psi = 5 deg up to e = 1.06 (dilation_cutoff) and not beyond:
    # the same main-plane return from a looser state is isochoric (psi = 0)
    out = {}
    for e0 in (1.0, 1.1):
        m = constitutive.get("mohr_coulomb", "pine-mohr-coulomb")
        st = m.initial_state(1, np.diag([-1000.0, -800.0, -2500.0]), e0)
        D = np.zeros((1, 3, 3))
        D[0] = np.diag([0.05, 0.0, -0.05])
        assert m.update(st, D, ZERO, 1.0).return_type[0] == 1
        out[e0] = st.plastic_volumetric_strain[0] / st.plastic_shear_strain[0]
    assert m.params.dilation_cutoff == 1.06
    assert out[1.0] == pytest.approx(math.sin(math.radians(5.0)), rel=1e-9)
    assert out[1.1] == pytest.approx(0.0, abs=1e-12)
    with pytest.raises(ParameterError, match="dilation_cutoff"):
        constitutive.get("mohr_coulomb", "pine-mohr-coulomb", dilation_cutoff=-1.0)


def triaxial_compression(m, p_cell, rate=0.02, dt=1.0, steps=60):
    """Drained triaxial compression (axial z) at constant cell pressure, vectorised over points.

    The lateral rate (x = y) of each step is solved by a secant iteration on copies of the
    state until sigma_xx = -p_cell to 1e-12 relative. Returns the state and the result of the
    last update.
    """
    n = len(p_cell)
    st = m.initial_state(n, -p_cell[:, None, None] * I3, 1.0)
    W = np.zeros((n, 3, 3))
    lat = np.zeros(n)

    def D_of(lat):
        D = np.zeros((n, 3, 3))
        D[:, 2, 2] = -rate
        D[:, 0, 0] = D[:, 1, 1] = lat
        return D

    def lateral_error(lat):
        trial = st.copy()
        result = m.update(trial, D_of(lat), W, dt)
        return trial.stress[:, 0, 0] + p_cell, (trial, result)

    for _ in range(steps):
        a, b = lat, lat + 1e-4
        ea, _ = lateral_error(a)
        for _ in range(30):
            eb, (trial, result) = lateral_error(b)
            if np.all(np.abs(eb) <= 1e-12 * p_cell):
                break
            slope = np.where(b != a, (eb - ea) / np.where(b != a, b - a, 1.0), 1.0)
            a, ea, b = b, eb, b - eb / slope
        else:
            raise AssertionError("mixed control did not converge")
        st.assign(trial)
        lat = b
    return st, result


def test_mohr_coulomb_triaxial_strength_ratio():
    # triaxial compression: sigma_a / p_cell = (1 + sin phi)/(1 - sin phi)
    # (+ 2 c cos phi / ((1 - sin phi) p_cell)), 1e-8 relative; M-C textbook strength
    p_cell = np.array([500.0, 1000.0, 4000.0])
    for c in (0.0, 200.0):
        m = mc(c=c)
        st, result = triaxial_compression(m, p_cell)
        s = math.sin(math.radians(m.params.phi))
        ref = p_cell * (1 + s) / (1 - s) + 2 * c * math.cos(math.radians(m.params.phi)) / (1 - s)
        assert np.allclose(-st.stress[:, 2, 2], ref, rtol=1e-8)
        assert np.allclose(-st.stress[:, 0, 0], p_cell, rtol=1e-10)
        assert (result.return_type == 2).all()  # the triaxial-compression edge
