"""The element driver: mixed control, replay, rate independence, objectivity, failures."""

import dataclasses
import math
import time
from pathlib import Path

import numpy as np
import pytest

import constitutive
from biomassfe.lab import programs as P
from biomassfe.lab.driver import ConvergenceError, run_element
from biomassfe.lab.output import run_program
from biomassfe.lab.program import FIXED, Program, ProgramError, Stop, make_stage, strain, stress
from biomassfe.lab.replay import replay
from biomassfe.recordings import read_recording, write_recording
from constitutive.base import CONVERGED, MaterialModel

DATA = Path(__file__).resolve().parents[1] / "data"
I3 = np.eye(3)


@pytest.fixture(scope="module")
def sand():
    return constitutive.get("hypoplastic", "karlsruhe-sand")


@pytest.fixture(scope="module")
def pine():
    return constitutive.get("hypoplastic", "pine-as-ground")


def rotation(angle, axis):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return I3 + math.sin(angle) * K + (1 - math.cos(angle)) * K @ K


def rel(a, b):
    return float(np.abs(np.asarray(a) - np.asarray(b)).max() / max(np.abs(b).max(), 1e-300))


# -- mixed control ------------------------------------------------------------------------
def test_triaxial_radial_stress_is_held(sand):
    # mixed control: sigma_yy = sigma_zz = -cell at every row, to the Newton tolerance 1e-9
    h = run_element(sand, P.triaxial(100e3, 0.1, e0=0.7))
    assert np.abs(h.stress[:, 1, 1] + 100e3).max() < 1e-9 * 3e5
    assert np.abs(h.stress[:, 2, 2] + 100e3).max() < 1e-9 * 3e5
    # strain-controlled components: no shear, axial strain on target
    assert np.abs(h.stress[:, 0, 1]).max() == 0.0
    assert h.F[-1, 0, 0] == pytest.approx(0.9, rel=1e-13)


def test_oedometer_stress_levels_and_zero_radial_strain(sand):
    h = run_element(sand, P.oedometer((300e3, 10e3), e0=0.6))
    sa = -h.stress[:, 0, 0]
    assert sa.max() == pytest.approx(300e3, rel=1e-9)
    assert sa[-1] == pytest.approx(10e3, rel=1e-9)
    assert np.abs(h.F[:, 1, 1] - 1).max() == 0.0 and np.abs(h.F[:, 2, 2] - 1).max() == 0.0


def test_isotropic_stress_control_stays_isotropic(pine):
    h = run_element(pine, P.isotropic(e0=1.2, to_pressure_Pa=50e3))
    s = h.stress
    assert np.abs(s[:, 0, 0] - s[:, 1, 1]).max() < 1e-8 * 50e3
    assert -s[-1, 0, 0] == pytest.approx(50e3, rel=1e-9)


def test_simple_shear_normal_stress_constant_and_lateral_strains_zero(pine):
    h = run_element(pine, P.simple_shear(10e3, 0.5, e0=1.2))
    assert np.abs(h.stress[:, 0, 0] + 10e3).max() < 1e-9 * 1e4
    assert np.abs(h.F[:, 1, 1] - 1).max() == 0.0 and np.abs(h.F[:, 2, 2] - 1).max() == 0.0
    # the shear is L = gamma_dot e_y (x) e_x: F_xy stays 0, F_yx = -gamma (compression +)
    assert np.abs(h.F[:, 0, 1]).max() == 0.0
    assert -h.F[-1, 1, 0] == pytest.approx(0.5, rel=1e-6)


def test_stops_land_exactly(sand, pine):
    # strain-controlled oedometer: the last step of each stage is stress controlled
    h = run_element(sand, P.oedometer((100e3, 20e3), e0=0.7, control="strain"))
    assert (-h.stress[:, 0, 0]).max() == pytest.approx(100e3, rel=1e-9)
    assert -h.stress[-1, 0, 0] == pytest.approx(20e3, rel=1e-9)
    # stress-controlled isotropic compression to a volumetric strain
    rec = run_program(pine, P.isotropic(e0=1.2, to_volumetric_strain=0.2))
    assert rec.column("volumetric_strain")[-1] == pytest.approx(0.2, rel=1e-12)


def test_custom_mixed_stage(pine):
    # any mix of the 6 components: hold sigma_yy at 2 kPa while xx and zz are strained
    st = make_stage(10.0, rows=5, substeps=4, xx=strain(-0.05), yy=stress(-2e3),
                    zz=strain(-0.01))
    prog = Program(test="triaxial", stages=(st,), e0=1.1, p0=2e3, control="axial_strain")
    h = run_element(pine, prog)
    assert np.abs(h.stress[1:, 1, 1] + 2e3).max() < 1e-9 * 2e4
    assert h.F[-1, 2, 2] == pytest.approx(0.99, rel=1e-13)


# -- replay -------------------------------------------------------------------------------
@pytest.mark.parametrize("which", ["oedometer", "isotropic", "triaxial-extension",
                                   "simple-shear"])
def test_replay_reproduces_simulated_recording(which, sand, pine, tmp_path):
    # programs taking one driver step per row, replayed with one step per row: the same
    # computation, so equal to the CSV's 10 digits (and the Newton tolerance 1e-9)
    model, prog = {
        "oedometer": (sand, P.oedometer((300e3, 10e3), e0=0.6, rows_per_stage=20,
                                        max_stress_step=1.0)),
        "isotropic": (pine, P.isotropic(e0=1.2, to_pressure_Pa=20e3, max_stress_step=1.0)),
        "triaxial-extension": (sand, P.triaxial_extension(100e3, 0.05, e0=0.7)),
        "simple-shear": (pine, P.simple_shear(10e3, 0.5, e0=1.2, max_strain_step=0.1)),
    }[which]
    # one driver step per row (every substep >= 1)
    assert all(set(np.atleast_1d(s.substeps)) == {1} for s in prog.stages if s.record)
    rec = run_program(model, prog)
    write_recording(tmp_path / "r.csv", rec)
    out = replay(model, read_recording(tmp_path / "r.csv"), substeps_per_row=1)
    assert list(out.columns) == list(rec.columns) and out.n == rec.n
    for k in rec.columns:
        scale = max(np.abs(rec.columns[k]).max(), 1e-3)
        assert np.abs(out.columns[k] - rec.columns[k]).max() < 1e-7 * scale, k


@pytest.mark.parametrize("which", ["oedometer-strain-holds", "simple-shear-pre-shear"])
def test_replay_reproduces_multistage_recording(which, sand, pine):
    # stops and stress-controlled stages are replayed from the recorded columns with other
    # steps: agreement to the model's rtol 1e-4 and the first-order mixed-control error
    model, prog = {
        "oedometer-strain-holds": (sand, P.oedometer((100e3, 20e3, 200e3), e0=0.7,
                                                     control="strain", hold_s=50.0)),
        "simple-shear-pre-shear": (pine, P.simple_shear(5e3, 0.5, e0=1.2,
                                                        pre_shear_normal_stress_Pa=10e3,
                                                        pre_shear_strain=0.5)),
    }[which]
    rec = run_program(model, prog)
    out = replay(model, rec)
    for k in rec.columns:
        assert rel(out.columns[k], rec.columns[k]) < 1e-3, k


def test_replay_default_substeps_close_to_fine(sand):
    rec = run_program(sand, P.triaxial(100e3, 0.2, e0=0.7, max_strain_step=1e-4))
    out = replay(sand, rec)
    # mixed control is first order in the step (D constant in a step); auto: <= 1e-3 strain
    for k in ("deviator_stress_Pa", "volumetric_strain", "void_ratio"):
        assert rel(out.columns[k], rec.columns[k]) < 2e-3, k


def test_replay_step_loaded_oedometer_without_time():
    # tests/data/good: pine steps 10 Pa .. 50 kPa .. 5 kPa simulated with rtol 1e-7, 8 rows
    model = constitutive.get("hypoplastic", "pine-as-ground", rtol=1e-7)
    rec = read_recording(DATA / "good" / "oedometer_pine_steps.csv")
    out = replay(model, rec)
    assert "time_s" not in out.columns and out.n == rec.n
    np.testing.assert_allclose(out.column("axial_stress_Pa"), rec.column("axial_stress_Pa"),
                               rtol=1e-9)
    # the same model, a coarser replay: strains agree to 1e-4 (rtol, step size)
    assert rel(out.column("axial_strain"), rec.column("axial_strain")) < 1e-4


def test_replay_kfs_triaxial_drives_axial_strain_at_cell_pressure():
    model = constitutive.get("hypoplastic", "kfs-published")
    rec = read_recording(DATA / "kfs" / "kfs_TMD1.csv")
    out = replay(model, rec)
    np.testing.assert_allclose(out.column("axial_strain"), rec.column("axial_strain"),
                               rtol=0, atol=1e-14)
    radial = out.column("mean_stress_Pa") - out.column("deviator_stress_Pa") / 3
    np.testing.assert_allclose(radial[1:], rec.meta["cell_pressure_Pa"], rtol=1e-8)
    assert out.meta["model"] == "hypoplastic" and out.meta["e0"] == rec.e0
    # tests/data/kfs/README.md: forward Euler gives q/p = 1.335 at the end
    # (1.369 measured); our adaptive integration of the same set: within 0.5 % of 1.335
    ratio = out.column("deviator_stress_Pa")[-1] / out.column("mean_stress_Pa")[-1]
    assert ratio == pytest.approx(1.335, rel=5e-3)


def test_replay_600_rows_well_under_a_second():
    model = constitutive.get("hypoplastic", "kfs-published")
    rec = read_recording(DATA / "kfs" / "kfs_TMD9.csv")
    assert rec.n > 600
    replay(model, rec)  # warm up (numba cache load)
    t0 = time.process_time()
    replay(model, rec)
    assert time.process_time() - t0 < 1.0


# -- rate independence and objectivity ------------------------------------------------------
def test_rate_independence(sand):
    # thesis sec. 2.2: the G-B model is rate independent; 10x rate, same curve to 1e-10
    slow = run_program(sand, P.triaxial(100e3, 0.1, e0=0.7, strain_rate_per_s=1e-4))
    fast = run_program(sand, P.triaxial(100e3, 0.1, e0=0.7, strain_rate_per_s=1e-3))
    np.testing.assert_allclose(fast.column("time_s"), slow.column("time_s") / 10, rtol=1e-12)
    for k in ("volumetric_strain", "deviator_stress_Pa", "mean_stress_Pa", "void_ratio"):
        assert rel(fast.column(k), slow.column(k)) < 1e-10, k
    a = run_program(sand, P.oedometer((200e3, 20e3), e0=0.7, stress_rate_Pa_per_s=1e2))
    b = run_program(sand, P.oedometer((200e3, 20e3), e0=0.7, stress_rate_Pa_per_s=1e3))
    assert rel(b.column("axial_strain"), a.column("axial_strain")) < 1e-10


def test_rotated_frame_gives_rotated_stress(sand):
    # isotropy/frame covariance: controls in a frame R give R sigma R^T (Newton tol 1e-9)
    base = P.triaxial(100e3, 0.1, e0=0.7)
    h0 = run_element(sand, base)
    R = rotation(0.7, [1, 2, 3])
    h1 = run_element(sand, dataclasses.replace(base, frame=R))
    assert rel(h1.stress, h0.stress) < 1e-8
    rotated = np.einsum("ij,njk,lk->nil", R, h0.stress, R)
    assert rel(h1.stress_global, rotated) < 1e-8


def test_objectivity_in_a_spinning_frame_converges_second_order():
    # Jaumann objectivity: a history superposed with a rigid rotation Q(t) (about a full turn)
    # gives Q sigma Q^T; the driver holds D and W constant in a step, so the difference is a
    # time-discretisation error: second order, < 5e-5 of the stress at 1600 steps (rtol 1e-7)
    model = constitutive.get("hypoplastic", "karlsruhe-sand", rtol=1e-7)
    R = rotation(0.7, [1, 2, 3])
    errs = []
    for step in (1e-3 / 4, 1e-3 / 16):
        base = P.triaxial(100e3, 0.04, e0=0.7, max_strain_step=step, rows_per_stage=20)
        omega = np.array([[0, -1, 0.5], [1, 0, -0.3], [-0.5, 0.3, 0]]) * (
            2 * math.pi / base.duration_s)
        h0 = run_element(model, base)
        h2 = run_element(model, dataclasses.replace(base, frame=R, frame_spin=omega))
        errs.append(rel(h2.stress, h0.stress))
    assert errs[0] / errs[1] > 10.0  # 16 for second order
    assert errs[1] < 5e-5


def test_pure_rotation_rotates_the_stress(sand):
    # D = 0 with spin: the Jaumann rate is zero, sigma(t) = Q(t) sigma0 Q(t)^T (rtol 1e-4)
    st = make_stage(1.0, rows=4, substeps=200)
    omega = np.array([[0, -1, 0], [1, 0, 0], [0, 0, 0]]) * (math.pi / 2)  # a quarter turn
    s0 = -np.diag([3e5, 1e5, 2e5])
    prog = Program(test="triaxial", stages=(st,), e0=0.7, initial_stress=s0,
                   frame_spin=omega, control="axial_strain")
    h = run_element(sand, prog)
    Q = rotation(math.pi / 2, [0, 0, 1])
    assert rel(h.stress_global[-1], Q @ s0 @ Q.T) < 1e-4
    assert rel(h.stress[-1], s0) < 1e-4


# -- failures and validation --------------------------------------------------------------
class _Inert(MaterialModel):
    """A 'model' whose stress never changes: no strain can meet a stress target."""

    name = "inert"
    Parameters = type(None)

    def __init__(self):
        self.params = None

    def update(self, state, D, W, dt):
        state.void_ratio[:] = state.void_ratio * (1 + np.einsum("nii->n", D) * dt)
        return CONVERGED

    def wave_speed(self, state):
        return np.ones(state.n)


def test_newton_failure_raises_with_stage_and_time():
    prog = P.isotropic(e0=1.0, to_pressure_Pa=1e3)
    with pytest.raises(ConvergenceError, match=r"stage 'isotropic'.*t = 0 \.\. "):
        run_element(_Inert(), prog)


def test_unreached_stop_raises(sand):
    st = make_stage(10.0, rows=5, xx=strain(-0.001), stop=Stop("xx", -1e9))
    prog = Program(test="oedometer", stages=(st,), e0=0.7, control="axial_strain")
    with pytest.raises(ConvergenceError, match="without reaching its stop"):
        run_element(sand, prog)


@pytest.mark.parametrize("build, argument", [
    (lambda: P.oedometer((300e3,), e0=-0.5), "'e0' = -0.5"),
    (lambda: P.oedometer((300e3, -1.0), e0=0.5), "'stress_levels_Pa[1]' = -1.0"),
    (lambda: P.oedometer((300e3,), e0=0.5, control="mixed"), "'control' = 'mixed'"),
    (lambda: P.oedometer((300e3, 10e3), e0=0.5, hold_s=(1, 2, 3)), "'hold_s'"),
    (lambda: P.triaxial(-5.0, 0.1, e0=0.7), "'cell_pressure_Pa' = -5.0"),
    (lambda: P.triaxial(1e5, 1.5, e0=0.7), "'axial_strain' = 1.5"),
    (lambda: P.triaxial(1e5, 0.0, e0=0.7), "'axial_strain' = 0.0"),
    (lambda: P.simple_shear(0.0, 1.0, e0=1.0), "'normal_stress_Pa' = 0.0"),
    (lambda: P.simple_shear(5e3, 1.0, e0=1.0, pre_shear_normal_stress_Pa=1e3,
                            pre_shear_strain=1.0), "'pre_shear_normal_stress_Pa' = 1000.0"),
    (lambda: P.isotropic(e0=1.0), "exactly one of"),
    (lambda: P.isotropic(e0=1.0, to_pressure_Pa=5.0), "'to_pressure_Pa' = 5.0"),
    (lambda: P.isotropic(e0=1.0, to_volumetric_strain=1.2), "'to_volumetric_strain' = 1.2"),
    (lambda: make_stage(-1.0), "duration_s = -1.0"),
    (lambda: make_stage(1.0, qq=FIXED), "unknown component 'qq'"),
])
def test_program_arguments_are_validated(build, argument):
    with pytest.raises(ProgramError) as err:
        build()
    assert argument in str(err.value)
    if "=" in argument:
        assert "allowed" in str(err.value)


def test_triaxial_after_consolidation_starts_at_the_cell_pressure(sand):
    rec = run_program(sand, P.triaxial(200e3, 0.05, e0=0.75, consolidate=True))
    assert rec.column("axial_strain")[0] == 0.0 and rec.column("volumetric_strain")[0] == 0.0
    assert rec.column("mean_stress_Pa")[0] == pytest.approx(200e3, rel=1e-9)
    # e0 is the void ratio at the start of shearing, as in laboratory records
    assert rec.e0 == rec.column("void_ratio")[0] < 0.75
    assert rec.meta["e_before_consolidation"] == 0.75 and rec.column("time_s")[0] == 0.0


def test_isotropic_strain_control_to_a_volumetric_strain(pine):
    rec = run_program(pine, P.isotropic(e0=1.2, to_volumetric_strain=0.1, control="strain"))
    ev = rec.column("volumetric_strain")
    assert ev[-1] == pytest.approx(0.1, rel=1e-12)
    # void ratio follows the kinematics: e = e0 - (1 + e0) eps_v (nominal strains)
    np.testing.assert_allclose(rec.column("void_ratio"), 1.2 - 2.2 * ev, rtol=1e-8)


def test_long_hold_after_a_quick_load_keeps_the_strain():
    # regression: the predictor once extrapolated the load step's increment to a 1e4 s hold and
    # threw the point out of its admissible states; a rate-independent model does not creep,
    # so the axial strain is constant through each hold (1e-9)
    model = constitutive.get("hypoplastic", "pine-as-ground")
    rec = run_program(model, P.oedometer((25e3, 50e3), e0=1.0, hold_s=(1e4, 1e3)))
    t = rec.columns["time_s"]
    eps = rec.columns["axial_strain"]
    sig = rec.columns["axial_stress_Pa"]
    held = np.isclose(sig, 50e3, rtol=1e-9)
    assert held.sum() >= 3 and t[-1] > 1e4
    assert np.ptp(eps[held]) < 1e-9
