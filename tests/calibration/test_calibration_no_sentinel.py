"""A failed replay is never a misfit: the calibration reports real RMSEs or None with the reason.

Recording: the lab-like oedometer of ``tests/lab/test_replay_zero_load.py`` (Karlsruhe fine sand,
0 -> 400 kPa -> 0, 81 rows, noise), fitted for ``h_s`` from 0.6 times the published value. The
lab's ``run_element`` is made to raise its ``ConvergenceError`` for some parameter values, as a
diverging Newton iteration does.
"""

from __future__ import annotations

import dataclasses
import json
import math
import sys
from pathlib import Path

import pytest

import constitutive
from biomassfe.calibration import cli
from biomassfe.calibration.core import PENALTY
from biomassfe.calibration.fit import fit_parameters, fit_scalar, rmse
from biomassfe.lab import replay as lab_replay
from biomassfe.recordings import write_recording

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "lab"))
from test_replay_zero_load import oedometer_recording  # noqa: E402

KFS = constitutive.get("hypoplastic", "kfs-published")
H_S = KFS.params.h_s
START = dataclasses.replace(KFS.params, h_s=0.6 * H_S)



def failing_where(monkeypatch, fails):
    """The lab's run_element raises ConvergenceError where ``fails(model)`` (replays only)."""
    real = lab_replay.run_element

    def simulate(model, program, state=None, **kw):
        if program.name == "replay" and fails(model):
            raise lab_replay.ConvergenceError("stage 'replay': Newton iteration did not converge "
                                           "(singular Jacobian)", t=2000.0)
        return real(model, program, state, **kw)

    monkeypatch.setattr(lab_replay, "run_element", simulate)


@pytest.fixture(scope="module")
def rec():
    return oedometer_recording(KFS)


def test_failed_trial_points_are_not_reported_as_misfits(rec, monkeypatch, json_numbers):
    # trial points beyond 1.3 x the published h_s fail; the start and the optimum replay
    failing_where(monkeypatch, lambda m: m.params.h_s > 1.3 * H_S)
    res = fit_parameters("hypoplastic", [rec], START, free=["h_s"], max_rows=30, multistart=3,
                         spread=1.0, seed=1, max_nfev=8)
    failed = [h for h in res.history if "failed" in h]
    assert failed, "no trial point failed: the test does not test"
    assert all(h["rmse"] is None and "row " in h["failed"] and "t = " in h["failed"]
               and "singular Jacobian" in h["failed"] for h in failed)
    assert not res.kept_start and res.values["h_s"] <= 1.3 * H_S
    assert res.failures == [None] and res.failures_start == [None]
    assert 0 < res.rmse < res.rmse_start < 1.0
    summary = json.loads(json.dumps(res.summary()))
    assert PENALTY not in list(json_numbers(summary))
    assert PENALTY not in [h["rmse"] for h in res.history]
    assert all(s.get("cost") is None for s in res.starts if "failed" in s)


def test_fitted_parameters_that_fail_to_replay_keep_the_start(rec, tmp_path, monkeypatch,
                                                               capsys, json_numbers):
    # every model but the start replays the fitting rows; on the full recording only the
    # start replays: the fitted h_s cannot be reported, the start is kept
    path = tmp_path / "oed.csv"
    write_recording(path, rec)
    real_replay = lab_replay.replay
    state = {"full": False}

    def replay(model, recording, **kw):
        # the full recording less its seating rows; the fitting rows are 30 and the rows
        # either side of the driven path's corners
        state["full"] = recording.n > rec.n - 5
        return real_replay(model, recording, **kw)

    monkeypatch.setattr(lab_replay, "replay", replay)
    failing_where(monkeypatch, lambda m: state["full"] and m.params.h_s != START.h_s)
    out = tmp_path / "out"
    params = tmp_path / "start.toml"
    params.write_text(cli.parameters_toml(START, name="kfs-soft", model="hypoplastic",
                                          material="KFS", source="test"))
    assert cli.main(["calibrate", str(path), "--model", "hypoplastic", "--params", str(params),
                     "--free", "h_s", "--max-rows", "30", "--out", str(out), "--no-plots"]) == 0
    printed = capsys.readouterr().out
    summary = json.loads((out / "summary.json").read_text())
    assert summary["kept_start"] and summary["fitted"] == summary["start"]
    assert "cannot replay every recording" in summary["message"] and "oed.csv" in summary["message"]
    assert summary["failed"] == [None] and summary["rmse"] == summary["rmse_start"]
    assert summary["rmse"] is not None and math.isfinite(summary["rmse"])
    assert PENALTY not in list(json_numbers(summary))
    assert "start parameters are returned" in printed


def test_a_recording_that_fails_has_no_rmse(rec, monkeypatch, json_numbers):
    failing_where(monkeypatch, lambda m: True)
    why: list = []
    total, per = rmse(KFS, [rec, rec], failures=why)
    assert total is None and per == [None, None]
    assert all("row " in w and "t = " in w and "singular Jacobian" in w for w in why)
    # every start fails: the start is kept and nothing is reported as a number
    res = fit_parameters("hypoplastic", [rec], START, free=["h_s"], max_rows=20, max_nfev=2)
    assert res.kept_start and res.rmse is None and res.rmse_per_recording == [None]
    assert res.rmse_per_column == [None] and res.residuals == [None]
    assert "singular Jacobian" in res.failures[0] and "singular Jacobian" in res.message
    assert PENALTY not in list(json_numbers(json.loads(json.dumps(res.summary()))))
    scal = fit_scalar("hypoplastic", [rec], START, "beta", (0.5, 2.0), max_rows=20, n_scan=3)
    assert scal.rmse is None and "singular Jacobian" in scal.failed
    assert scal.value == START.beta
    assert PENALTY not in list(json_numbers(scal.as_dict()))
