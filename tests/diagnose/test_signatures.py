"""Signatures of a mismatch (biomassfe.diagnose.signatures): how the model misses.

Each case puts a known physics into the "recording" and leaves it out of the "model": an
early peak (a curve peaking at 2.5 % strain against a recording peaking at 6 %, the KFS
situation of thesis sec. 2.4.4), creep during oedometer holds (the creep extension against the
base model, pine-as-ground) and the stiff unloading of intergranular strain (small-strain
stiffness against the base). The features are exact by construction; the thresholds are the
module's.
"""

from __future__ import annotations

import numpy as np

import constitutive
from biomassfe.calibration.core import column_ranges
from biomassfe.diagnose.signatures import signatures
from biomassfe.lab import programs
from biomassfe.lab.output import run_program
from biomassfe.recordings import make_recording

BASE = constitutive.get("hypoplastic", "pine-as-ground")


def _blocks(rec, sim, cols):
    rg = column_ranges(rec, cols)
    return [np.array([(sim.columns[c] - rec.columns[c]) / rg[k] for k, c in enumerate(cols)])]


def _peaked(x, x_peak, q_peak=200e3, q_res=150e3):
    a = x / x_peak
    return np.where(a < 1, q_peak * a * (2 - a), q_res + (q_peak - q_res) * np.exp(-(a - 1)))


def test_early_peak_points_to_particle_compliance():
    x = np.linspace(0.0, 0.2, 200)
    cols = {"axial_strain": x, "volumetric_strain": -0.2 * x, "mean_stress_Pa": 1e5 + x * 0,
            "deviator_stress_Pa": _peaked(x, 0.06)}
    rec = make_recording("triaxial", cols, e0=0.7, cell_pressure_Pa=1e5,
                         control="axial_strain; radial_stress constant")
    sim = rec.copy()
    sim.columns["deviator_stress_Pa"] = _peaked(x, 0.025)
    names = ["deviator_stress_Pa", "volumetric_strain"]
    sig = signatures([rec], _blocks(rec, sim, names), [names], [[0.001, 0.001]], ["t.csv"])
    peak = [g for g in sig if g.feature == "early peak"]
    assert len(peak) == 1 and peak[0].hint == "particle_compliance"
    assert abs(peak[0].recorded - 0.06) < 0.005 and abs(peak[0].model - 0.025) < 0.005


def _oedometer(model):
    p = programs.oedometer((20e3, 5e3, 40e3), e0=1.2, hold_s=(900.0, 0.0, 900.0),
                           stress_rate_Pa_per_s=20.0, row_interval_s=30.0)
    return run_program(model, p)


def test_creep_in_holds():
    from constitutive.extensions import extend

    rec = _oedometer(extend(BASE, "creep", C_alpha=0.01, t_ref=30.0))
    sim = _oedometer(BASE)
    names = ["void_ratio", "radial_stress_Pa"]
    sig = signatures([rec], _blocks(rec, sim, names), [names], [[0.001, 0.001]], ["o.csv"])
    holds = [g for g in sig if g.feature == "creep in holds"]
    assert len(holds) == 2 and all(g.hint == "creep" for g in holds)
    assert all(g.recorded < 0 for g in holds)  # the void ratio falls in every hold


def test_soft_unloading_points_to_small_strain_stiffness():
    from constitutive.extensions import extend

    rec = _oedometer(extend(BASE, "small_strain_stiffness", m_R=6.0, R=5e-4))
    sim = _oedometer(BASE)
    names = ["void_ratio", "radial_stress_Pa"]
    sig = signatures([rec], _blocks(rec, sim, names), [names], [[0.0005, 0.0005]], ["o.csv"])
    soft = [g for g in sig if g.feature == "soft unloading"]
    assert soft and soft[0].hint == "small_strain_stiffness"
    # the model swells more on unloading than the recording
    assert abs(soft[0].model) > 1.5 * abs(soft[0].recorded)


def test_no_signature_without_mismatch():
    rec = _oedometer(BASE)
    names = ["void_ratio", "radial_stress_Pa"]
    assert signatures([rec], _blocks(rec, rec, names), [names], [[0.01, 0.01]], ["o.csv"]) == []
