"""Generic fitting of model factories and the replayer (biomassfe.diagnose.fitting/replayer).

Round trips through the element lab with pine-as-ground (thesis sec. 2.3.3): a recording made
with known parameters is fitted from a perturbed start. Tolerances: phi_c within 0.5 deg (the
simple-shear critical state fixes it to ~0.1 deg at 0.5 % noise); a fast replay within 1e-3 of
each column's range of the exact one (a tenth of the benchmark's 1 % noise).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

import constitutive
from biomassfe.calibration.fit import default_columns
from biomassfe.diagnose import fitting
from biomassfe.diagnose.replayer import ElementReplayer, Replayer, ReplayerSet, clean_start
from biomassfe.lab import programs
from biomassfe.lab.output import run_program

START = constitutive.load_parameters("pine-as-ground", model="hypoplastic")


@pytest.fixture(scope="module")
def shear():
    truth = dataclasses.replace(START, phi_c=44.0)
    rec = run_program(constitutive.model_class("hypoplastic")(truth),
                      programs.simple_shear(5e3, 0.3, e0=1.15, rows_per_stage=50))
    rng = np.random.default_rng(3)
    cols = dict(rec.columns)
    for c in default_columns(rec):
        cols[c] = cols[c] + rng.normal(0.0, 0.005 * np.ptp(cols[c]), rec.n)
    return rec.copy(columns=cols)


def test_fit_recovers_friction_angle(shear):
    ev = fitting.Evaluator([shear], max_rows=30)
    fac = fitting.ModelFactory("hypoplastic", START)
    (phi,) = fitting.base_params("hypoplastic", START, ["phi_c"])
    out = fitting.fit(fac, ev, [phi], {"phi_c": 50.0}, budget=20)
    assert abs(out.values["phi_c"] - 44.0) < 0.5
    assert out.n_evaluations <= 20
    # as good as the truth itself on the same rows (the noise floor)
    truth = fac({"phi_c": 44.0})
    assert out.rmse <= fitting.rmse_of(ev.blocks(truth, "fit")) * 1.01


def test_mechanism_switched_off_is_the_base(shear):
    from biomassfe.diagnose import candidates

    for name in candidates.applicable(["simple_shear"]):
        _, off, _ = candidates.parameters(name)
        fac = fitting.ModelFactory("hypoplastic", START, mechanism=name,
                                   mechanism_names=list(off), mechanism_fixed=off)
        a = ElementReplayer().replay(fac({}), shear)
        b = ElementReplayer().replay(constitutive.model_class("hypoplastic")(START), shear)
        for c in default_columns(shear):
            np.testing.assert_allclose(a.columns[c], b.columns[c], rtol=1e-9, atol=1e-9)


def test_fast_replay_is_close_to_exact(shear):
    m = constitutive.model_class("hypoplastic")(START)
    rp = ElementReplayer()
    fast = rp.replay(m, shear, fast=True)
    exact = rp.replay(m, shear)
    for c in default_columns(shear):
        assert np.max(np.abs(fast.columns[c] - exact.columns[c])) < 1e-3 * np.ptp(shear.columns[c])


@pytest.mark.parametrize("t_ref", [0.7, 10.0])
def test_fast_replay_keeps_fine_steps_where_creep_is_fast(shear, t_ref, monkeypatch):
    # rows whose coarse steps would outlast a quarter of t_ref keep the lab's steps: RMS
    # within 5e-4 of the range of the exact replay; without that guard 0.5-0.8 % off
    from biomassfe.diagnose import replayer
    from constitutive.extensions import extend

    m = extend(constitutive.model_class("hypoplastic")(START), "creep", C_alpha=0.02,
               t_ref=t_ref)
    rp = ElementReplayer()
    exact = rp.replay(m, shear)

    def rms_off():
        fast = rp.replay(m, shear, fast=True)
        return max(float(np.sqrt(np.mean((fast.columns[c] - exact.columns[c]) ** 2)))
                   / float(np.ptp(shear.columns[c])) for c in default_columns(shear))

    assert rms_off() < 5e-4
    monkeypatch.setattr(replayer, "TIME_SCALE_SHARE", 1e9)
    assert rms_off() > 3e-3


def test_fast_replay_lengthens_its_steps_as_a_creep_hold_ages(monkeypatch):
    # log-time creep slows as 1 / (t_ref + t) after a change of load: in the holds of a
    # laboratory oedometer the fast replay's steps may grow by a quarter of the time since.
    # Measured on the lab benchmark's first creep case (4 x 2,000 rows, C_alpha 0.02,
    # t_ref 1-10 s): 1.6-2.6 times fewer seconds per evaluation, RMS off the exact replay
    # 1.0e-3 of the range at most (6.8e-4 with steps held to a quarter of t_ref)
    from biomassfe.diagnose import replayer
    from biomassfe.diagnose.synthetic import make_case
    from biomassfe.lab.replay import without_seating
    from constitutive.extensions import extend

    rec = without_seating(make_case("creep", 20161739, index=0).recordings[0])
    assert rec.test == "oedometer"
    m = extend(constitutive.model_class("hypoplastic")(START), "creep", C_alpha=0.02,
               t_ref=10.0)
    rp = ElementReplayer()
    exact = rp.replay(m, rec)
    calls = []
    update = m.update

    def counted(*a, **k):
        calls.append(1)
        return update(*a, **k)

    monkeypatch.setattr(m, "update", counted)

    def off_and_updates(aging):
        monkeypatch.setattr(replayer, "AGING", aging)
        calls.clear()
        fast = rp.replay(m, rec, fast=True)
        return max(float(np.sqrt(np.mean((fast.columns[c] - exact.columns[c]) ** 2)))
                   / float(np.ptp(rec.columns[c])) for c in default_columns(rec)), len(calls)

    off_aged, n_aged = off_and_updates(True)
    off_fixed, n_fixed = off_and_updates(False)
    # measured here: 3.3e-4 with 1,653 model updates against 3.1e-4 with 3,840
    assert off_aged < 1e-3 and off_fixed < 1e-3
    assert n_aged < 0.6 * n_fixed


def test_clean_start_removes_first_row_noise():
    rec = run_program(constitutive.model_class("hypoplastic")(START),
                      programs.oedometer((20e3,), e0=1.2, stress_rate_Pa_per_s=20.0,
                                         row_interval_s=20.0))
    noisy = rec.copy()
    noisy.columns["radial_stress_Pa"] = rec.columns["radial_stress_Pa"].copy()
    noisy.columns["radial_stress_Pa"][0] = 250.0  # 25 x the axial seating stress of 10 Pa
    fixed = clean_start(noisy)
    a = fixed.columns["axial_stress_Pa"][0]
    assert 0.2 * a <= fixed.columns["radial_stress_Pa"][0] <= 2.0 * a
    np.testing.assert_array_equal(fixed.columns["radial_stress_Pa"][1:],
                                  noisy.columns["radial_stress_Pa"][1:])


def test_replayer_protocol_routes_by_test(shear):
    class Counting:
        name = "counting"

        def __init__(self):
            self.calls = 0
            self.inner = ElementReplayer()

        def supports(self, rec):
            return rec.test == "simple_shear"

        def replay(self, model, rec):
            self.calls += 1
            return self.inner.replay(model, rec)

    c = Counting()
    assert isinstance(c, Replayer)
    ev = fitting.Evaluator([shear], replayer=[c], max_rows=20)
    ev.blocks(constitutive.model_class("hypoplastic")(START), "fit")
    assert c.calls == 1
    oed = run_program(constitutive.model_class("hypoplastic")(START),
                      programs.oedometer((20e3,), e0=1.2))
    with pytest.raises(Exception, match="no replayer"):
        ReplayerSet([c]).for_recording(oed)


def test_fit_rows_keep_the_corners_of_the_path():
    rec = run_program(constitutive.model_class("hypoplastic")(START),
                      programs.oedometer((20e3, 5e3), e0=1.2, hold_s=(600.0, 0.0),
                                         stress_rate_Pa_per_s=20.0, row_interval_s=10.0))
    idx = fitting.fit_rows(rec, 30)
    s = rec.columns["axial_stress_Pa"]
    # the last row of the loading (start of the hold) and the last of the hold are kept
    held = np.flatnonzero(np.abs(s - 20e3) < 1.0)
    assert held[0] in idx and held[-1] in idx


def test_stderr_at_a_fit_and_where_a_replay_fails(shear):
    ev = fitting.Evaluator([shear], max_rows=30)
    fac = fitting.ModelFactory("hypoplastic", START)
    (phi,) = fitting.base_params("hypoplastic", START, ["phi_c"])
    se, failed = fitting.stderr_at(fac, ev, [phi], {"phi_c": 44.0})
    # measured 0.52 deg on these 30 fitting rows (inflated by n / n_eff); a degree bounds it
    assert failed is None and 0.0 < se["phi_c"] < 1.0
    assert ev.n_evaluations == 2

    def invalid(values):
        raise ValueError("no such model")

    se, failed = fitting.stderr_at(invalid, ev, [phi], {"phi_c": 44.0})
    assert math.isnan(se["phi_c"]) and "invalid parameter combination" in failed
