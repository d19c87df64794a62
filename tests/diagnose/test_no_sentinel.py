"""A failed replay is never a misfit in the diagnosis: failed candidates say why, never pass.

Recording: the lab-like oedometer of ``tests/lab/test_replay_zero_load.py`` (Karlsruhe fine sand,
0 -> 400 kPa -> 0, 81 rows, noise), diagnosed from the published set with ``h_s`` x 0.3 and
only ``phi_c`` free, so that a structured mismatch remains which cohesion explains (delta BIC
about -70, held-out gain about +90 % with these small budgets). The lab's ``run_element`` is made
to raise its ``ConvergenceError`` for cohesion models: at every replay (the screen fails), or
only inside the held-out check (the held-out fold fails).
"""

from __future__ import annotations

import dataclasses
import json
import sys
from pathlib import Path

import pytest

import constitutive
from biomassfe.calibration.core import PENALTY
from biomassfe.diagnose import decision
from biomassfe.diagnose.pipeline import diagnose
from biomassfe.diagnose.problem import Settings
from biomassfe.diagnose.report import write_report
from biomassfe.lab import replay as lab_replay
from biomassfe.recordings import read_recording, write_recording

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "lab"))
from test_replay_zero_load import oedometer_recording  # noqa: E402

KFS = constitutive.get("hypoplastic", "kfs-published")
START = dataclasses.replace(KFS.params, h_s=0.3 * KFS.params.h_s)
SETTINGS = dict(base_budget=4, base_multistart=1, base_keep=1, screen_budget=2, refit_top=1,
                refit_budget=8, heldout_budget=4, time_budget_s=20.0)



@pytest.fixture(scope="module")
def path(tmp_path_factory):
    p = tmp_path_factory.mktemp("oed") / "oed.csv"
    write_recording(p, oedometer_recording(KFS))
    return p


def _cohesion_fails(monkeypatch, when=lambda: True):
    real = lab_replay.run_element

    def simulate(model, program, state=None, **kw):
        if program.name == "replay" and getattr(model, "mechanism", None) == "cohesion" \
                and when():
            raise lab_replay.ConvergenceError("stage 'replay': Newton iteration did not converge "
                                           "(singular Jacobian)", t=2000.0)
        return real(model, program, state, **kw)

    monkeypatch.setattr(lab_replay, "run_element", simulate)


def _run(path, **kw):
    return diagnose([read_recording(path)], "hypoplastic", START, free=["phi_c"],
                    mechanisms=["creep", "cohesion"], settings=Settings(**SETTINGS, **kw))


def test_unpatched_case_accepts_cohesion(path):
    d = _run(path)
    assert d.verdict == "cohesion", d.summary
    assert d.accepted.heldout.gain > 0.25 and d.accepted.failed is None


def test_candidate_whose_replays_fail_is_failed_and_never_accepted(path, tmp_path, monkeypatch,
                                                                  json_numbers):
    _cohesion_fails(monkeypatch)
    d = _run(path)
    coh = [c for c in d.candidates if c.name == "cohesion"]
    assert len(coh) == 1
    c = coh[0]
    assert c.failed is not None and not c.accepted and d.accepted is None
    assert "oed.csv" in c.failed and "row " in c.failed and "t = " in c.failed
    assert "singular Jacobian" in c.failed
    assert d.verdict == "unexplained", d.summary
    out = c.as_dict()
    assert out["failed"] == c.failed and out["rmse"] is None and out["delta_bic"] is None
    files = write_report(d, tmp_path / "report")
    js = json.loads(Path(files["json"]).read_text())
    assert PENALTY not in list(json_numbers(js))
    assert [x["failed"] for x in js["candidates"] if x["name"] == "cohesion"] == [c.failed]
    assert c.failed in Path(files["report"]).read_text()


def test_heldout_fold_with_a_failed_replay_is_failed(path, monkeypatch, json_numbers):
    inside = {"on": False}
    real_validate = decision.validate

    def validate(*a, **kw):
        inside["on"] = True
        try:
            return real_validate(*a, **kw)
        finally:
            inside["on"] = False

    monkeypatch.setattr(decision, "validate", validate)
    _cohesion_fails(monkeypatch, when=lambda: inside["on"])
    d = _run(path)
    c = next(c for c in d.candidates if c.name == "cohesion")
    assert c.refitted and c.heldout is not None
    assert c.heldout.gain is None and "singular Jacobian" in c.heldout.failed
    assert any(f.failed is not None for f in c.heldout.folds)
    assert c.failed.startswith("held-out check") and not c.accepted
    assert d.accepted is None and d.verdict == "unexplained", d.summary
    js = json.loads(json.dumps(d.as_dict()))
    assert PENALTY not in list(json_numbers(js))
    assert "held-out check failed" in d.summary
