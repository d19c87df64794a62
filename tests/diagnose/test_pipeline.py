"""The whole diagnosis, small: one concealed creep case (the demo's small variant,
``demos/diagnose_concealed.py``) and one control.

Truth: pine-as-ground (thesis sec. 2.3) with perturbed parameters (h_s x 1.3, n + 0.03,
phi_c - 2 deg, alpha x 0.85), recorded through the element lab with 1 % noise on every measured
column: a stress-controlled oedometer with an unload-reload loop and two 900 s load holds
(60 s logging interval) and a simple-shear test at 5 kPa. The creep case adds log-time creep
(C_alpha = 0.015, t_ref = 30 s); the control adds nothing. The diagnosis starts from the
unperturbed set, as a user's would. Asserted: the verdicts (creep / none), that the creep
case's located mismatch and improvement are real (RMSE down by a fifth, delta BIC <= -10,
positive held-out gain), and the JSON contract and report files.
"""

from __future__ import annotations

import dataclasses
import json
import math

import pytest

from biomassfe.diagnose.heldout import Heldout
from biomassfe.diagnose.pipeline import VERDICTS, diagnose
from biomassfe.diagnose.problem import Settings
from biomassfe.diagnose.report import verdict_text, write_report
from biomassfe.recordings import read_recording, write_recording


def _demo():
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[2] / "demos" / "diagnose_concealed.py"
    spec = importlib.util.spec_from_file_location("diagnose_concealed", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def creep_case(tmp_path_factory):
    # the demo, small: recordings written as CSV and read back, as a user brings them
    out = tmp_path_factory.mktemp("demo")
    d = _demo().main(out, small=True)  # asserts the verdict itself
    return d.recordings, d, out


@pytest.fixture(scope="module")
def control_case(tmp_path_factory):
    # the demo's material without creep, other noise
    out = tmp_path_factory.mktemp("control")
    recs = [read_recording(p) for p in _demo().record(out, small=True, seed=12, creep=False)]
    return recs, diagnose(recs, "hypoplastic", "pine-as-ground", settings=Settings(seed=0))


def test_concealed_creep_is_found(creep_case):
    _, d, out = creep_case
    assert d.structured
    assert d.verdict == "creep", d.summary
    c = d.accepted
    assert c.delta_bic <= -10.0
    assert c.heldout.gain > 0.0
    # (the creep extension replays its own truth only to 0.8 % of the range: its response to
    # stress-controlled loading depends on the driver step, so the floor is above the noise)
    assert d.rmse_after < 0.8 * d.rmse_before
    assert 0.003 < c.values["C_alpha"] < 0.08
    assert "creep" in d.summary and "delta BIC" in d.summary
    # the mismatch is located somewhere in the recordings, with shares that add up
    assert d.mismatch and all(0 < w.share <= 1 for w in d.mismatch)
    assert sum(w.share for w in d.windows) == pytest.approx(1.0)


def test_unexplained_verdict_says_why_its_best_candidate_was_refused(creep_case):
    # the creep case's accepted candidate, as if it had failed each later test in turn
    _, d, _ = creep_case
    c = dataclasses.replace(d.accepted, accepted=False, heldout=None, local_gain=math.nan,
                            rmse_gain=0.04)
    u = dataclasses.replace(d, verdict="unexplained", accepted=None, candidates=[c])
    assert "removes only 4 % of the RMSE beyond noise" in verdict_text(u)
    c = dataclasses.replace(c, local_gain=0.12)
    u = dataclasses.replace(u, candidates=[c])
    assert "removes only 12 % of the misfit beyond noise where the mismatch lives" in (
        verdict_text(u))
    c = dataclasses.replace(c, heldout=Heldout(kind="time halves", gain=-0.08, folds=(),
                                               ssr_reduction=0.0))
    u = dataclasses.replace(u, candidates=[c])
    text = verdict_text(u)
    assert "removes only -8 % of the misfit beyond noise on held-out data" in text
    assert f"reaches delta BIC = {c.delta_bic:.0f}" in text and "Verdict: unexplained" in text


def test_control_says_none(control_case):
    _, d = control_case
    assert d.verdict == "none", d.summary
    assert d.rmse_after == d.rmse_before
    assert d.mismatch == [] and d.candidates == []
    assert d.rmse_before < 0.013  # the 1 % noise floor


def test_json_contract_and_report(creep_case, tmp_path):
    recs, d, out = creep_case
    assert json.loads((out / "diagnosis.json").read_text())["verdict"] == "creep"
    assert len(list((out / "report").glob("*.png"))) == 2 * len(recs) + 1
    out = d.as_dict()
    js = json.loads(json.dumps(out))  # JSON-ready
    assert js["model"] == "hypoplastic"
    assert js["verdict"] in VERDICTS
    assert isinstance(js["rmse_before"], float) and isinstance(js["rmse_after"], float)
    for w in js["mismatch"]:
        assert {"file", "axis", "start", "end", "share"} <= set(w)
    for c in js["candidates"]:
        assert {"name", "delta_bic", "rmse", "parameters"} <= set(c)
        assert all(isinstance(v, float) for v in c["parameters"].values())
    # the demo's oedometer is driven along the denoised path of its noisy axial stress
    drv = js["recordings"][0]["driving"]
    assert [p["column"] for p in drv] == ["axial_stress_Pa"] and drv[0]["holds"] >= 2
    files = write_report(d, tmp_path / "report")
    text = (tmp_path / "report" / "report.md").read_text()
    assert text.startswith("# Diagnosis: creep")
    assert "## Driving channels" in text and "axial_stress_Pa: noise" in text
    assert (tmp_path / "report" / "candidates.png").stat().st_size > 5000
    assert len(files["fits"]) == len(recs) and len(files["residuals"]) == len(recs)


def test_cli_on_files(control_case, tmp_path, capsys):
    from biomassfe.cli import main

    recs, _ = control_case
    paths = []
    for k, r in enumerate(recs):
        p = tmp_path / f"rec_{k + 1}.csv"
        write_recording(p, r)
        paths.append(str(p))
    rc = main(["diagnose", *paths, "--model", "hypoplastic", "--params", "pine-as-ground",
               "--json", str(tmp_path / "out.json"), "--report", str(tmp_path / "rep"),
               "--quiet"])
    assert rc == 0
    js = json.loads((tmp_path / "out.json").read_text())
    assert js["verdict"] == "none"
    assert "Verdict: none" in capsys.readouterr().out
    assert (tmp_path / "rep" / "report.md").exists()
    rc = main(["diagnose", str(tmp_path / "missing.csv")])
    assert rc == 2
    rc = main(["diagnose", *paths, "--time-budget", "0", "--quiet"])
    assert rc == 2
    assert "--time-budget = 0.0 s; allowed: > 0" in capsys.readouterr().err


def test_cli_help_states_the_default_time_budget():
    import argparse

    from biomassfe.diagnose.cli import register
    from biomassfe.diagnose.problem import BUDGET_MIN_S, BUDGET_PER_1000_ROWS_S, time_budget

    ap = argparse.ArgumentParser()
    register(ap.add_subparsers())
    sub = ap._subparsers._group_actions[0].choices["diagnose"]  # noqa: SLF001
    text = " ".join(sub.format_help().split())
    assert (f"(default: {BUDGET_MIN_S:g}, or {BUDGET_PER_1000_ROWS_S:g} per thousand rows"
            in text)
    # the budget scales with the data: 4 x 2,000 rows get 56 s, 4 x 500 rows the minimum

    class Rec:
        def __init__(self, n):
            self.n = n

    assert time_budget(Settings(), [Rec(2000)] * 4) == pytest.approx(56.0)
    assert time_budget(Settings(), [Rec(500)] * 4) == BUDGET_MIN_S
    assert time_budget(Settings(time_budget_s=600.0), [Rec(2000)] * 4) == 600.0


def test_a_spent_time_budget_still_tries_the_next_candidate(monkeypatch):
    # where the best-screened candidate fails its held-out check, the next one with a
    # screening delta BIC below the threshold is refitted even once the wall-clock budget is
    # spent: otherwise the verdict would depend on how fast the machine is
    from biomassfe.diagnose import decision as dc
    from biomassfe.diagnose.problem import Clock, Problem
    from biomassfe.diagnose.refitting import Refit
    from biomassfe.diagnose.screening import Screen
    from constitutive.extensions import Form

    refitted = []

    def fake_refit(problem, s, k):
        refitted.append(s.name)
        return Refit(screen=s, base_values={}, values={}, delta_bic=-500.0, rmse=0.01,
                     n_eff=10.0, full_blocks=None, failed=None, evaluations=1,
                     seconds_per_evaluation=1.0)

    def fake_validate(problem, r):
        return Heldout(kind="time halves", gain=0.9 if r.name == "cohesion" else -0.2,
                       folds=(), ssr_reduction=0.0)

    monkeypatch.setattr(dc, "refit", fake_refit)
    monkeypatch.setattr(dc, "validate", fake_validate)
    monkeypatch.setattr(dc, "rmse_gain", lambda *a, **k: 0.9)
    monkeypatch.setattr(dc, "local_gain", lambda *a, **k: 0.9)
    monkeypatch.setattr(dc, "standard_errors", lambda *a, **k: ({}, None))

    def screen(name, dbic):
        return Screen(name=name, form=Form(), description="", params=(), switch_off={},
                      defaults={}, values={}, base={}, delta_bic=dbic, rmse=0.01, failed=None,
                      evaluations=0, seconds_per_evaluation=1.0)

    def screens():
        return [screen("small_strain_stiffness", -185.0), screen("cohesion", -13.0),
                screen("creep", +10.0)]

    spent = Problem(model="hypoplastic", start=None, evaluator=None, base_params=(),
                    start_values={}, base_values={}, base_fit=None, base_full=(), noise=None,
                    settings=Settings(time_budget_s=0.0), clock=Clock(start=0.0, budget_s=0.0))
    got = dc.decide(spent, screens())
    assert refitted == ["small_strain_stiffness", "cohesion"]
    assert got.accepted is not None and got.accepted.name == "cohesion"
    # a candidate that screens above the threshold is never refitted for this reason
    refitted.clear()
    s = screens()
    s[1] = screen("cohesion", -5.0)
    assert dc.decide(spent, s).accepted is None
    assert refitted == ["small_strain_stiffness"]
