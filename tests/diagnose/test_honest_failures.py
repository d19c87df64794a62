"""No verdict on failed replays; no fit ends worse than its start; no penalty in the outputs."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

import constitutive
from biomassfe.calibration.core import PENALTY
from biomassfe.calibration.fit import fit_parameters
from biomassfe.lab import replay as lab_replay
from biomassfe.recordings import write_recording

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "lab"))
from test_replay_zero_load import oedometer_recording  # noqa: E402


def _failing_simulate(real):
    def simulate(model, program, state=None, **kw):
        if program.name == "replay":
            raise lab_replay.ConvergenceError("stage 'replay': Newton iteration did not converge "
                                           "(singular Jacobian)", t=2000.0)
        return real(model, program, state, **kw)
    return simulate


def test_diagnose_refuses_a_recording_the_base_model_cannot_replay(tmp_path, capsys,
                                                                   monkeypatch):
    from biomassfe.cli import main

    kfs = constitutive.get("hypoplastic", "kfs-published")
    path = tmp_path / "oed.csv"
    write_recording(path, oedometer_recording(kfs))
    monkeypatch.setattr(lab_replay, "run_element", _failing_simulate(lab_replay.run_element))
    rc = main(["diagnose", str(path), "--model", "hypoplastic", "--params", "kfs-published",
               "--json", str(tmp_path / "out.json"), "--quiet"])
    err = capsys.readouterr().err
    assert rc == 1
    assert "oed.csv" in err and "row " in err and "t = " in err and "singular Jacobian" in err
    assert "no verdict" in err
    assert not (tmp_path / "out.json").exists()


def test_fit_that_cannot_improve_returns_its_start(monkeypatch):
    kfs = constitutive.get("hypoplastic", "kfs-published")
    rec = oedometer_recording(kfs)
    from scipy import optimize

    real = optimize.least_squares

    def worse(fun, x0, **kw):  # an optimiser that ends far from where it started
        res = real(fun, x0, **{**kw, "max_nfev": 1})
        res.x = np.asarray(kw["bounds"][1], dtype=float) - 1e-9
        res.cost = 0.5 * float(np.sum(fun(res.x) ** 2))
        return res

    monkeypatch.setattr(optimize, "least_squares", worse)
    res = fit_parameters("hypoplastic", [rec], "kfs-published", free=["h_s"], max_rows=30)
    assert res.kept_start and not res.success
    assert res.values == res.start_values
    assert res.rmse == res.rmse_start
    assert "start parameters are returned" in res.message
    assert PENALTY not in json.loads(json.dumps(res.summary()))["rmse_per_recording"]
