"""``biomassfe calibrate`` end to end on small synthetic recordings written to disk."""

from __future__ import annotations

import argparse
import json
import tomllib

import numpy as np
import pytest

import constitutive
from biomassfe.calibration import cli
from biomassfe.lab import programs
from biomassfe.lab.output import run_program
from biomassfe.recordings import write_recording


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("recs")
    true = constitutive.get("hypoplastic", "kfs-published", phi_c=31.0)
    paths = []
    for cp, e0 in ((100e3, 0.75), (300e3, 0.85)):
        rec = run_program(true, programs.triaxial_compression(
            cp, 0.15, e0=e0, rows_per_stage=20, max_strain_step=2.5e-3))
        p = d / f"tx_{int(cp / 1e3)}kPa.csv"
        write_recording(p, rec)
        paths.append(p)
    rec = run_program(true, programs.oedometer((5e6,), e0=1.0, rows_per_stage=15,
                                               max_stress_step=0.1))
    p = d / "oed.csv"
    write_recording(p, rec)
    return paths, p


def test_calibrate_writes_toml_json_and_plots(files, tmp_path, capsys):
    tx, _ = files
    out = tmp_path / "out"
    code = cli.main(["calibrate", *map(str, tx), "--params", "kfs-published", "--free", "phi_c",
                     "--out", str(out), "--max-rows", "15", "--quiet"])
    assert code == 0
    printed = capsys.readouterr().out
    assert "phi_c: 33.1 -> 31" in printed.replace("30.99", "31") and "RMSE" in printed
    with (out / "fitted.toml").open("rb") as fh:
        data = tomllib.load(fh)
    entry = data["set"][0]
    assert entry["model"] == "hypoplastic" and entry["name"] == "kfs-published-fitted"
    assert entry["parameters"]["phi_c"] == pytest.approx(31.0, abs=0.1)
    assert entry["parameters"]["h_s_MPa"] == pytest.approx(4000.0)
    # the file is a valid start set again (same format as constitutive/parameters/*.toml)
    params, info = cli.load_start("hypoplastic", str(out / "fitted.toml"))
    assert params.h_s == pytest.approx(4e9) and info["name"] == "kfs-published-fitted"
    summary = json.loads((out / "summary.json").read_text())
    assert summary["rmse"] < summary["rmse_start"]
    assert len(summary["per_recording"]) == 2
    assert summary["fitted"]["phi_c"] == pytest.approx(31.0, abs=0.1)
    assert sorted(p.name for p in out.glob("*.png")) == ["fit_tx_100kPa.png", "fit_tx_300kPa.png"]


def test_calibrate_analytic_only_and_bad_input(files, tmp_path, capsys):
    _, oed = files
    out = tmp_path / "a"
    assert cli.main(["calibrate", str(oed), "--oedometer-hs-n", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "Eq. 2.3" in printed
    hs_n = json.loads((out / "summary.json").read_text())["analytic"]["hs_n"]
    assert 0.1 < hs_n["n"] < 0.6 and np.isfinite(hs_n["h_s"])
    assert cli.main(["calibrate", str(oed), "--out", str(out)]) == 2
    assert cli.main(["calibrate", str(tmp_path / "missing.csv"), "--free", "phi_c",
                     "--out", str(out)]) == 2
    assert "cannot read" in capsys.readouterr().err


def test_register_adds_subcommand():
    parser = argparse.ArgumentParser(prog="biomassfe")
    sub = parser.add_subparsers(dest="command")
    cli.register(sub)
    args = parser.parse_args(["calibrate", "a.csv", "--free", "phi_c,h_s"])
    assert args.func is cli.run and args.free == "phi_c,h_s" and args.model == "hypoplastic"
