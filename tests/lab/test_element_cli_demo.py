"""The ``element`` command, the plots and the element-lab demo."""

import argparse
import importlib.util
from pathlib import Path

import pytest

import constitutive
from biomassfe.lab import programs as P
from biomassfe.lab.cli import main, register, stress_value
from biomassfe.lab.output import run_program
from biomassfe.lab.plot import plot_recording
from biomassfe.recordings import read_recording

ROOT = Path(__file__).resolve().parents[2]
DATA = ROOT / "tests" / "data"
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _png(path):
    return Path(path).read_bytes()[:8] == PNG_MAGIC


def test_stress_values_take_units():
    assert stress_value("300kPa") == 300e3
    assert stress_value("0.3 MPa") == 300e3
    assert stress_value("10") == 10.0
    with pytest.raises(argparse.ArgumentTypeError):
        stress_value("3 psi")


def test_register_adds_element_subcommands():
    parser = argparse.ArgumentParser(prog="biomassfe")
    register(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["element", "triaxial", "--e0", "0.8", "--cell-pressure",
                              "100kPa"])
    assert args.element_test == "triaxial" and args.cell_pressure == 100e3
    assert callable(args.func)


@pytest.mark.parametrize("argv, stem", [
    (["oedometer", "--e0", "0.6", "--levels", "100kPa,10kPa", "--params", "karlsruhe-sand",
      "--rows", "10"], "oedometer"),
    (["isotropic", "--e0", "1.2", "--to-pressure", "20kPa", "--rows", "10"], "isotropic"),
    (["triaxial", "--e0", "0.8", "--cell-pressure", "100kPa", "--axial-strain", "0.05",
      "--params", "kfs-published", "--rows", "10"], "triaxial"),
    (["simple-shear", "--e0", "1.2", "--normal-stress", "5kPa", "--shear-strain", "0.3",
      "--rows", "10"], "simple_shear"),
])
def test_element_commands_write_csv_and_png(argv, stem, tmp_path, capsys):
    assert main(["element", *argv, "--out", str(tmp_path)]) == 0
    rec = read_recording(tmp_path / f"{stem}.csv")
    assert rec.n >= 10 and "time_s" in rec.columns
    assert _png(tmp_path / f"{stem}.png")
    out = capsys.readouterr().out
    assert "final:" in out and str(tmp_path / f"{stem}.csv") in out


def test_element_replay_compares(tmp_path, capsys):
    rec_path = DATA / "kfs" / "kfs_TMD21.csv"
    argv = ["element", "replay", str(rec_path), "--params", "kfs-published", "--out",
            str(tmp_path)]
    assert main(argv) == 0
    model_rec = read_recording(tmp_path / "kfs_TMD21_model.csv")
    assert model_rec.n == read_recording(rec_path).n
    assert _png(tmp_path / "kfs_TMD21_replay.png")
    out = capsys.readouterr().out
    assert "deviator_stress_Pa" in out and "rms error" in out


def test_element_errors_give_status_2(tmp_path, capsys):
    bad = DATA / "bad" / "kpa_columns.csv"
    assert main(["element", "replay", str(bad), "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert f"{bad}:13" in err and "kPa" in err
    assert main(["element", "triaxial", "--e0", "0.8", "--cell-pressure", "-1",
                 "--out", str(tmp_path)]) == 2
    assert "'cell_pressure_Pa' = -1.0" in capsys.readouterr().err
    assert main(["element", "isotropic", "--e0", "1", "--to-pressure", "1kPa", "--params",
                 "no-such-set", "--out", str(tmp_path)]) == 2


def test_plot_overlays_recording_and_model(tmp_path):
    model = constitutive.get("hypoplastic", "pine-as-ground")
    a = run_program(model, P.simple_shear(5e3, 0.3, e0=1.2, rows_per_stage=10))
    b = run_program(model, P.simple_shear(5e3, 0.3, e0=0.9, rows_per_stage=10))
    path = plot_recording([a, b], tmp_path / "p" / "ss.png", labels=["loose", "dense"])
    assert _png(path)
    iso = run_program(model, P.isotropic(e0=1.2, to_pressure_Pa=1e4, rows_per_stage=5))
    with pytest.raises(ValueError, match="cannot mix tests"):
        plot_recording([a, iso], tmp_path / "x.png")


def _load_demo():
    spec = importlib.util.spec_from_file_location("element_lab_demo",
                                                  ROOT / "demos" / "element_lab.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_demo_runs_and_writes_its_files(tmp_path):
    s = _load_demo().main(tmp_path)
    names = {Path(f).name for f in s["files"]}
    assert {"oedometer_karlsruhe_e0_0.55.csv", "oedometer_karlsruhe_e0_0.77.csv",
            "oedometer_karlsruhe.png", "simple_shear_pine.csv", "simple_shear_pine.png",
            "isotropic_pine.csv", "isotropic_pine.png"} <= names
    for f in s["files"]:
        if f.endswith(".csv"):
            read_recording(f)
        else:
            assert _png(f)
    oed = s["oedometer_karlsruhe"]
    # Fig. 2.1: the dense sample compresses less
    assert oed["e0=0.55"]["axial_strain_at_300kPa"] < oed["e0=0.77"]["axial_strain_at_300kPa"]
    # Fig. 2.5(a): a peak on re-shearing at the lower normal stress, then towards e_c
    ss = s["simple_shear_pine"]
    assert ss["tau_over_sigma_peak"] > ss["tau_over_sigma_end"]
    assert ss["void_ratio_end"] == pytest.approx(ss["e_c_at_end"], rel=0.02)
    assert s["isotropic_pine"]["max_relative_deviation_from_e_i"] < 0.005
    assert s["seconds"] < 30
