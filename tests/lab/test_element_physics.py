"""Physics of the hypoplastic model through the element lab (thesis ch. 2)."""

import numpy as np
import pytest

import constitutive
from biomassfe.lab import programs as P
from biomassfe.lab.driver import run_element
from biomassfe.lab.output import run_program
from biomassfe.lab.program import Program, make_stage, strain


def pine(**kw):
    return constitutive.get("hypoplastic", "pine-as-ground", **kw)


def sand(**kw):
    return constitutive.get("hypoplastic", "karlsruhe-sand", **kw)


@pytest.mark.parametrize("control", ["stress", "strain"])
def test_isotropic_compression_from_loosest_state_stays_on_e_i(control):
    # Table 2.1: e_i = e_i0 exp(-(3p/h_s)^n); tolerance 0.5 %, pine, 10 Pa to 100 kPa
    model = pine()
    e_start = float(model.params.limit_void_ratios(10.0)[2])
    rec = run_program(model, P.isotropic(e0=e_start, to_pressure_Pa=100e3, control=control))
    p = rec.column("mean_stress_Pa")
    assert p[-1] == pytest.approx(100e3, rel=1e-9)
    e_i = model.params.limit_void_ratios(p)[2]
    assert np.abs(rec.column("void_ratio") / e_i - 1).max() < 0.005


@pytest.fixture(scope="module")
def long_shear():
    # pine at 10 kPa normal stress, shear strain 4, from a dense and a loose start
    model = pine()
    return model, {e0: run_element(model, P.simple_shear(10e3, 4.0, e0=e0, rows_per_stage=40))
                   for e0 in (0.65, 1.2)}


@pytest.mark.parametrize("e0", [0.65, 1.2])
def test_long_simple_shear_reaches_the_critical_state(e0, long_shear):
    # critical state (sec. 2.2): e -> e_c(p) within 2 %, tau/sigma_n steady (0.1 % over the
    # last quarter of the shear strain)
    model, runs = long_shear
    h = runs[e0]
    p = -np.trace(h.stress, axis1=1, axis2=2) / 3
    e_c = model.params.limit_void_ratios(p)[1]
    assert abs(h.void_ratio[-1] / e_c[-1] - 1) < 0.02
    ratio = h.stress[:, 0, 1] / h.stress[:, 0, 0]
    last = ratio[-10:]
    assert np.ptp(last) / abs(last[-1]) < 1e-3
    assert abs(h.void_ratio[-1] - h.void_ratio[-10]) < 1e-3 * h.void_ratio[-1]


def test_critical_stress_ratio_does_not_depend_on_the_initial_density(long_shear):
    # the critical state is unique (sec. 2.2): the same tau/sigma_n at the end from dense and
    # loose starts, to 0.5 %
    _, runs = long_shear
    ends = [h.stress[-1, 0, 1] / h.stress[-1, 0, 0] for h in runs.values()]
    assert ends[0] == pytest.approx(ends[1], rel=5e-3)


def test_karlsruhe_oedometer_fig_2_1():
    # thesis Fig. 2.1 (Table 2.2 parameters): the dense sample (e0 0.55) compresses less than
    # the loose one (0.77); K0 on loading within 0.3-0.6 above 10 % of the peak stress (Jaky
    # 1 - sin 30 deg = 0.5); both unload elastically to a residual strain below the peak strain
    out = {}
    for e0 in (0.55, 0.77):
        rec = run_program(sand(), P.oedometer((300e3, 1e3), e0=e0))
        sa, sr = rec.column("axial_stress_Pa"), rec.column("radial_stress_Pa")
        ea = rec.column("axial_strain")
        peak = int(np.argmax(sa))
        assert sa[peak] == pytest.approx(300e3, rel=1e-9)
        loading = slice(0, peak + 1)
        high = sa[loading] > 30e3
        k0 = sr[loading][high] / sa[loading][high]
        assert 0.3 < k0.min() and k0.max() < 0.6
        assert 0 < ea[-1] < ea[peak]
        out[e0] = (ea[peak], ea[-1])
    assert out[0.55][0] < out[0.77][0]
    assert out[0.55][1] < out[0.77][1]


def _strain_path(steps):
    # oedometric strain path: every component strain controlled, D of constant direction, so
    # the driver's step size only changes how the model integrates
    st = make_stage(100.0, rows=10, substeps=steps // 10, xx=strain(-0.02))
    return Program(test="oedometer", stages=(st,), e0=0.77, control="axial_strain")


def test_substepping_converges_as_rtol_shrinks():
    # adaptive Heun substepping (constitutive.hypoplastic): the error against rtol = 1e-9
    # decreases monotonically with rtol, about in proportion (within 3x of rtol)
    ref = run_element(sand(rtol=1e-9, max_substeps=10**6), _strain_path(10)).stress
    errs = []
    for rtol in (1e-2, 1e-3, 1e-4, 1e-5, 1e-6):
        s = run_element(sand(rtol=rtol), _strain_path(10)).stress
        errs.append(np.abs(s - ref).max() / np.abs(ref).max())
        assert errs[-1] < 3 * rtol
    assert all(a > b for a, b in zip(errs, errs[1:], strict=False))


def test_euler_depends_on_the_step_size_adaptive_does_not():
    # thesis sec. 2.2.2: forward Euler is conditionally accurate; the adaptive integrator's
    # result does not depend on the driver's steps (to 2 rtol = 2e-4)
    def final(integrator, steps):
        return run_element(sand(integrator=integrator), _strain_path(steps)).stress[-1]

    for integrator, lo, hi in (("euler", 1e-2, None), ("adaptive", None, 2e-4)):
        a, b = final(integrator, 10), final(integrator, 1000)
        d = np.abs(a - b).max() / np.abs(b).max()
        if lo is not None:
            assert d > lo
        if hi is not None:
            assert d < hi
