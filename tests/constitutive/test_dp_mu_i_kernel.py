"""The compiled DP-mu(I) kernel of the plugin gives the state of its numpy statement.

``DPMuI.update`` runs the per-point kernel of ``constitutive/_dp_mu_i_kernel.py``;
``constitutive.dp_mu_i.update_numpy`` states the same equations as numpy array operations.
Both must give the same state (to rounding), the same errors, and a failed step must leave the
plugin's state as it was.
"""

import numpy as np
import pytest

import constitutive
from constitutive import State
from constitutive.dp_mu_i import ReturnMappingError, update_numpy

RTOL = 1e-10
FIELDS = ("void_ratio", "mu", "inertial_number", "plastic_shear_strain")


def pine(**kw):
    return constitutive.get("dp_mu_i", "pine-dp-mu-i", **kw)


def random_points(n, rng):
    """Mixed initial stresses (below, on and beyond the cone, in tension, zero) and rates."""
    p0 = 10.0 ** rng.uniform(1.0, 4.0, n)                      # 10 Pa .. 10 kPa
    ratio = rng.uniform(0.0, 1.6, n)                           # tau/p, mu_s = 0.82
    dev = rng.normal(size=(n, 3, 3))
    dev = 0.5 * (dev + np.swapaxes(dev, 1, 2))
    dev -= np.trace(dev, axis1=1, axis2=2)[:, None, None] / 3.0 * np.eye(3)
    dev *= (np.sqrt(2.0) / np.linalg.norm(dev, axis=(1, 2)))[:, None, None]  # tau = 1
    stress = -p0[:, None, None] * np.eye(3) + (ratio * p0)[:, None, None] * dev
    u = rng.random(n)
    tension = u < 0.1                                          # p < 0: apex
    stress[tension] = 10.0 ** rng.uniform(0.0, 2.0, (tension.sum(), 1, 1)) * np.eye(3)
    # p < 0 under strong shear: apex for psi = 0, a return from tension onto the cone for
    # psi = 10 deg (p_tr + K tan(psi) tau_tr / (2 G kappa^2) > 0)
    sheared = (u >= 0.1) & (u < 0.15)
    stress[sheared] = (10.0 * np.eye(3) + rng.uniform(20.0, 100.0, (sheared.sum(), 1, 1))
                       * dev[sheared])
    zero = rng.random(n) < 0.05                                # no contact, pure shear below
    stress[zero] = 0.0

    rate = 10.0 ** rng.uniform(-4.0, 2.0, n)                   # quasi-static .. 100 /s
    L = rng.normal(size=(n, 3, 3))
    L *= (rate / np.linalg.norm(L, axis=(1, 2)))[:, None, None]
    L[zero, 0, 0] = L[zero, 1, 1] = L[zero, 2, 2] = 0.0         # tr D = 0 exactly: p_tr = 0
    D = 0.5 * (L + np.swapaxes(L, 1, 2))
    W = 0.5 * (L - np.swapaxes(L, 1, 2))
    W[rng.random(n) < 0.2] = 0.0                               # no spin at some points
    return stress, D, W


def assert_same(a, b):
    sa, sb = a.stress, b.stress
    size = np.linalg.norm(sa, axis=(1, 2))
    err = np.abs(sa - sb).max(axis=(1, 2))
    assert np.all(err <= RTOL * size + 1e-300), f"stress, worst point {np.argmax(err / size)}"
    for name in FIELDS:
        np.testing.assert_allclose(getattr(b, name), getattr(a, name), rtol=RTOL, atol=1e-300,
                                   err_msg=name)
    np.testing.assert_array_equal(b.newton_iterations, a.newton_iterations)


def assert_identical(a, b):
    """Bit for bit, NaN where NaN (a failed step must not touch the state)."""
    assert a.names() == b.names()
    for name in a.names():
        np.testing.assert_array_equal(a.fields[name], b.fields[name], err_msg=name)
        assert a.fields[name].dtype == b.fields[name].dtype, name


@pytest.mark.parametrize("psi, measure, rate", [(0.0, "tau", "total"), (10.0, "tau", "total"),
                                                (10.0, "q", "total"), (0.0, "tau", "plastic"),
                                                (10.0, "q", "plastic")])
def test_kernel_gives_the_numpy_state(psi, measure, rate):
    rng = np.random.default_rng(7)
    n, dt = 400, 1e-3
    model = pine(psi=psi, shear_measure=measure, rate_measure=rate)
    model.densest_limit = True
    stress, D, W = random_points(n, rng)
    # some points looser than e_max = 1.06 (out of contact), some denser than e_d0 = 0.50
    st = model.initial_state(n, stress, rng.uniform(0.2, 1.2, n))
    ref = st.copy()
    seen = {"elastic": 0, "plastic": 0, "apex": 0, "multi-iteration": 0, "cut-off": 0,
            "out of contact": 0, "densest": 0}
    for _ in range(5):
        update_numpy(model, ref, D, W, dt)
        model.update(st, D, W, dt)
        assert_same(ref, st)
        it = ref.newton_iterations
        at_apex = np.all(ref.stress == 0.0, axis=(1, 2))
        loose = ref.void_ratio > model.params.e_max
        top = np.linalg.eigvalsh(ref.stress)[:, -1]
        size = np.linalg.norm(ref.stress, axis=(1, 2))
        seen["plastic"] += int(np.sum(it > 0))
        seen["multi-iteration"] += int(np.sum(it > 1))
        seen["apex"] += int(np.sum(at_apex & ~loose))
        seen["elastic"] += int(np.sum((it == 0) & ~at_apex))
        seen["cut-off"] += int(np.sum(~at_apex & (np.abs(top) < 1e-9 * size)))
        seen["out of contact"] += int(np.sum(loose))
        prm = model.params
        p = -np.trace(ref.stress, axis1=1, axis2=2) / 3.0
        e = ref.void_ratio
        p_d = prm.h_s / 3.0 * np.log(prm.e_d0 / np.minimum(e, prm.e_d0)) ** (1.0 / prm.n_d)
        seen["densest"] += int(np.sum((e < prm.e_d0) & np.isclose(p, p_d, rtol=1e-12)))
        assert np.all(at_apex[loose])
    # every branch of the update was exercised; in the literal "q" reading Table 5.2's cone
    # (q/p <= mu_2 = 1.48 < 1.5) holds no tension, so nothing reaches the cut-off there
    assert min(seen["elastic"], seen["plastic"], seen["apex"], seen["out of contact"],
               seen["densest"]) >= 50, seen
    if measure == "tau":
        assert seen["cut-off"] >= 50, seen
    else:
        assert seen["cut-off"] == 0, seen
    if psi > 0.0 or rate == "plastic":
        # mu moves with dlam, through the pressure (psi > 0) or the return's own shear rate
        assert seen["multi-iteration"] >= 50, seen
    else:
        assert seen["multi-iteration"] == 0, seen  # psi = 0: one Newton step is exact


def raises_alike(model, st, D, W, dt, exc):
    """Both raise ``exc`` with the same message; the plugin's state is left untouched."""
    before = st.copy()
    with pytest.raises(exc) as numpy_err, np.errstate(over="ignore"):
        update_numpy(model, st.copy(), D, W, dt)
    with pytest.raises(exc) as kernel_err:
        model.update(st, D, W, dt)
    assert str(kernel_err.value) == str(numpy_err.value)
    assert_identical(st, before)
    return str(kernel_err.value)


def test_non_convergence_same_error_and_state_unchanged():
    model = pine(psi=20.0, max_iterations=1)
    D = np.zeros((3, 3, 3))
    D[:, 0, 1] = D[:, 1, 0] = 2.5
    D[0] = 0.0  # an elastic point first: the failing points are 1 and 2
    st = model.initial_state(3, -1e3 * np.eye(3), 1.0)
    msg = raises_alike(model, st, D, np.zeros_like(D), 0.2, ReturnMappingError)
    assert "at 2 point(s), first point 1" in msg


def test_non_convergence_among_converged_points_restores_every_point():
    # mixed points after a few steps (mu, inertial number, plastic strain and iteration counts
    # all set); with one iteration allowed 55 of the 300 dilatant returns fail, the first at
    # point 1, so points before, between and after the failures were written and put back
    rng = np.random.default_rng(3)
    n = 300
    model = pine(psi=10.0)
    stress, D, W = random_points(n, rng)
    st = model.initial_state(n, stress, rng.uniform(0.6, 1.2, n))
    for _ in range(3):
        model.update(st, D, W, 1e-3)
    strict = pine(psi=10.0, max_iterations=1)
    msg = raises_alike(strict, st, D, W, 1e-3, ReturnMappingError)
    assert msg.endswith("in 1 iterations at 55 point(s), first point 1")


def test_non_finite_same_error_and_state_unchanged():
    model = pine()
    D = np.zeros((3, 3, 3))
    D[:, 0, 1] = D[:, 1, 0] = 2.5
    st = model.initial_state(3, -1e3 * np.eye(3), 1.0)
    st.stress[1, 0, 2] = np.nan
    msg = raises_alike(model, st, D, np.zeros_like(D), 1e-4, FloatingPointError)
    assert msg == "dp_mu_i: non-finite stress at point 1 after update"
    # a finite state driven to overflow: the void ratio (1 + e) exp(dt tr D) at point 2
    st = model.initial_state(3, -1e3 * np.eye(3), 1.0)
    D[2] = 1e3 * np.eye(3)
    msg = raises_alike(model, st, D, np.zeros_like(D), 1.0, FloatingPointError)
    assert msg == "dp_mu_i: non-finite void_ratio at point 2 after update"
    # compacted past the grains' density: 1 + e = 2 exp(-0.7) = 0.99
    st = model.initial_state(3, -1e3 * np.eye(3), 1.0)
    D = np.zeros((3, 3, 3))
    D[0] = -0.7 / 3.0 * np.eye(3)
    msg = raises_alike(model, st, D, np.zeros_like(D), 1.0, FloatingPointError)
    assert msg == ("dp_mu_i: void ratio -0.006829 <= 0 (compacted past the grains' density) "
                   "at point 0 after update")


def test_state_arrays_of_other_layouts_are_updated_in_place():
    # a state assembled by hand (e.g. after a transfer between meshes): Fortran-ordered
    # stress, iteration counts stored as floats
    rng = np.random.default_rng(5)
    n = 50
    model = pine(psi=10.0)
    stress, D, W = random_points(n, rng)
    st = model.initial_state(n, stress, 1.0)
    ref = st.copy()
    fields = dict(st.fields)
    fields["stress"] = np.asfortranarray(st.stress)
    fields["newton_iterations"] = st.newton_iterations.astype(float)
    odd = State(**fields)
    stress_array = odd.stress
    update_numpy(model, ref, D, W, 1e-3)
    model.update(odd, D, W, 1e-3)
    assert odd.stress is stress_array
    assert_same(ref, odd)
    assert odd.newton_iterations.dtype == float and odd.newton_iterations.max() > 1
