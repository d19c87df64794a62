"""Staged control: recordings whose stages are driven by different quantities."""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import numpy as np
import pytest

import constitutive
from biomassfe.calibration.fit import default_columns, rmse, subsample
from biomassfe.lab import programs as P
from biomassfe.lab.cli import main
from biomassfe.lab.output import run_program
from biomassfe.lab.program import FIXED, HELD, Program, make_stage, strain, stress
from biomassfe.lab.replay import replay
from biomassfe.recordings import RecordingError, read_recording, write_recording

DATA = Path(__file__).resolve().parents[1] / "data"
OEDOMETER_CONTROLS = ("axial_strain; radial_strain zero (strain-rate loading)",
                      "axial_stress; radial_strain zero (load hold)",
                      "axial_stress; radial_strain zero (unloading)")
SHEAR_CONTROLS = ("shear_strain; normal_stress recorded; lateral_strain zero (consolidation)",
                  "shear_strain; normal_stress constant; lateral_strain zero (shearing)")
SUBSTEPS = 2


@pytest.fixture(scope="module")
def kfs():
    return constitutive.get("hypoplastic", "kfs-published")


def oedometer_program(**kw) -> Program:
    """Strain-rate loading to 1 %, a 200 s load hold, a stress-controlled unload to 20 kPa."""
    stages = (
        make_stage(600.0, rows=30, substeps=SUBSTEPS, name="load", xx=strain(-0.01)),
        make_stage(200.0, rows=10, substeps=SUBSTEPS, name="hold", xx=HELD),
        make_stage(400.0, rows=20, substeps=SUBSTEPS, name="unload", xx=stress(-20e3)),
    )
    return Program(test="oedometer", stages=stages, e0=0.8, p0=2e3, K0=0.5,
                   name="staged oedometer", **kw)


def shear_program() -> Program:
    """Consolidation under a normal stress rising to 50 kPa, then shear at constant normal
    stress (plane-strain simple shear)."""
    stages = (
        make_stage(500.0, rows=20, substeps=SUBSTEPS, shear_spin="xy", name="consolidation",
                   xx=stress(-50e3), xy=FIXED),
        make_stage(100.0, rows=40, substeps=SUBSTEPS, shear_spin="xy", name="shear",
                   xx=HELD, xy=strain(rate=-1e-3)),
    )
    return Program(test="simple_shear", stages=stages, e0=0.8, p0=2e3, K0=0.5,
                   stage_controls=SHEAR_CONTROLS, name="staged simple shear")


@lru_cache(maxsize=2)
def _oedometer(kfs):
    return run_program(kfs, oedometer_program(stage_controls=OEDOMETER_CONTROLS))


@lru_cache(maxsize=2)
def _shear(kfs):
    return run_program(kfs, shear_program())


def written(tmp_path, rec, name="staged.csv"):
    path = tmp_path / name
    write_recording(path, rec, digits=None)
    return path


def assert_reproduces(out, rec, rtol=1e-8):
    assert list(out.columns) == list(rec.columns)
    for name, v in rec.columns.items():
        scale = max(float(np.ptp(v)), float(np.abs(v).max()), 1e-12)
        np.testing.assert_allclose(out.columns[name], v, rtol=0, atol=rtol * scale,
                                   err_msg=name)


# -- (a) oedometer: strain-controlled loading, stress hold, stress-controlled unload ----------
def test_lab_writes_a_staged_oedometer_recording(kfs, tmp_path):
    rec = _oedometer(kfs)
    back = read_recording(written(tmp_path, rec))
    assert back.staged and back.control == ""
    assert back.stage_controls() == dict(enumerate(OEDOMETER_CONTROLS, start=1))
    stage = back.columns["stage"]
    assert list(back.columns)[0] == "stage"
    assert [int((stage == k).sum()) for k in (1, 2, 3)] == [31, 10, 20]
    parts = back.control_stages()
    assert [(p.number, p.start, p.stop) for p in parts] == [(1, 0, 31), (2, 31, 41),
                                                           (3, 41, 61)]
    assert [p.control.driven for p in parts] == ["axial_strain", "axial_stress",
                                                 "axial_stress"]


def test_staged_oedometer_replay_reproduces_the_program(kfs, tmp_path):
    rec = _oedometer(kfs)
    back = read_recording(written(tmp_path, rec))
    out = replay(kfs, back, substeps_per_row=SUBSTEPS)
    assert_reproduces(out, rec)
    s = out.columns["axial_stress_Pa"]
    stage = out.columns["stage"]
    hold = stage == 2
    # the hold stays at the stress the loading ended at (the last row of stage 1)
    s_hold = s[30]
    assert s_hold > 50e3
    np.testing.assert_allclose(s[hold], s_hold, rtol=1e-8)
    np.testing.assert_allclose(rec.columns["axial_stress_Pa"][hold], s_hold, rtol=1e-8)
    # strain driven during the loading, then held strain-free under the held stress (a
    # rate-independent model does not creep), unloaded to 20 kPa
    assert np.all(np.diff(out.columns["axial_strain"][:31]) > 0)
    assert out.columns["axial_strain"][30] == pytest.approx(0.01, rel=1e-9)
    assert s[-1] == pytest.approx(20e3, rel=1e-9)
    # no jump at the boundaries: the first row of a stage moves from the last one of the
    # stage before by no more than a typical row step of the stage
    for a in (31, 41):
        step = np.abs(np.diff(s[a - 1:a + 2]))
        assert step[0] <= 2.0 * step[1] + 1e-6 * s_hold


def test_staged_oedometer_default_replay_close(kfs, tmp_path):
    rec = _oedometer(kfs)
    out = replay(kfs, read_recording(written(tmp_path, rec)))
    assert_reproduces(out, rec, rtol=5e-3)


# -- (b) simple shear: consolidation under a rising normal stress, shear at a constant one ----
def test_staged_simple_shear_replay_reproduces_the_program(kfs, tmp_path):
    rec = _shear(kfs)
    back = read_recording(written(tmp_path, rec))
    assert "normal_stress_Pa" not in back.meta  # 'constant' holds the stage-start value
    out = replay(kfs, back, substeps_per_row=SUBSTEPS)
    assert_reproduces(out, rec)
    sn = out.columns["normal_stress_Pa"]
    shear = out.columns["stage"] == 2
    assert np.all(np.diff(sn[:21]) > 0) and sn[20] == pytest.approx(50e3, rel=1e-9)
    np.testing.assert_allclose(sn[shear], 50e3, rtol=1e-9)
    gamma = out.columns["shear_strain"]
    np.testing.assert_allclose(gamma[:21], 0.0, atol=1e-12)
    assert gamma[-1] == pytest.approx(0.1, rel=1e-9)
    assert out.columns["shear_stress_Pa"][-1] > 10e3


def test_staged_recordings_in_calibration_and_cli(kfs, tmp_path, capsys):
    oed = read_recording(written(tmp_path, _oedometer(kfs), "oed.csv"))
    ss = read_recording(written(tmp_path, _shear(kfs), "ss.csv"))
    # the response columns of every stage's control are compared
    assert default_columns(oed) == ["axial_stress_Pa", "radial_stress_Pa", "void_ratio"]
    assert "normal_stress_Pa" not in default_columns(ss)
    # calibrate's evaluation: the generating model fits its own staged recordings
    value, per = rmse(kfs, [oed, ss])
    assert value is not None and value < 5e-3 and len(per) == 2
    # a subsample keeps the stage boundaries
    sub = subsample(oed, 8)
    ends = np.flatnonzero(np.diff(sub.columns["stage"]) != 0)
    assert sub.columns["time_s"][ends].tolist() == [600.0, 800.0]
    assert replay(kfs, sub).n == sub.n
    # biomassfe element replay
    code = main(["element", "replay", str(oed.path), "--params", "kfs-published", "--out",
                 str(tmp_path / "out"), "--no-plot"])
    text = capsys.readouterr().out
    assert code == 0, text
    assert "control[2]: axial_stress; radial_strain zero (load hold)" in text
    model = read_recording(tmp_path / "out" / "oed_model.csv")
    assert model.staged and np.array_equal(model.columns["stage"], oed.columns["stage"])


# -- (c) the single-control form is unchanged ------------------------------------------------
def test_single_control_replay_unchanged(kfs):
    # values of the replay before staged control existed (to 1e-6: compiled code may round
    # differently on another machine)
    out = replay(kfs, read_recording(DATA / "good" / "oedometer.csv"))
    assert "stage" not in out.columns and not out.staged
    np.testing.assert_allclose(out.columns["axial_strain"][[2, 3]],
                               [0.003182192618559454, 0.0036308101553695904], rtol=1e-6)
    np.testing.assert_allclose(out.columns["radial_stress_Pa"][[2, 3]],
                               [8076.006316840399, 12162.424949326882], rtol=1e-6)
    np.testing.assert_allclose(out.columns["void_ratio"][[2, 3]],
                               [0.694590272548449, 0.693827622735872], rtol=1e-6)
    ss = replay(kfs, run_program(kfs, P.simple_shear(50e3, 0.1, e0=0.8, rows_per_stage=30)))
    np.testing.assert_allclose(ss.columns["shear_stress_Pa"][[15, 30]],
                               [37718.57087047002, 37038.45332527889], rtol=1e-6)
    tx = replay(kfs, run_program(kfs, P.triaxial_compression(50e3, 0.1, e0=0.8,
                                                             rows_per_stage=30)))
    np.testing.assert_allclose(tx.columns["deviator_stress_Pa"][[15, 30]],
                               [165173.46464538388, 154741.70800046547], rtol=1e-6)


def test_one_stage_staged_form_equals_the_single_form(kfs, tmp_path):
    rec = run_program(kfs, P.triaxial_compression(50e3, 0.1, e0=0.8, rows_per_stage=30))
    assert "stage" not in rec.columns
    staged = rec.copy(columns={"stage": np.ones(rec.n), **rec.columns})
    staged.meta["control[1]"] = staged.meta.pop("control")
    a = replay(kfs, read_recording(written(tmp_path, rec, "single.csv")))
    b = replay(kfs, read_recording(written(tmp_path, staged, "one_stage.csv")))
    for name, v in a.columns.items():
        assert np.array_equal(b.columns[name], v), name


def test_program_without_stage_controls_writes_the_single_form(kfs):
    rec = run_program(kfs, oedometer_program(control="axial_strain; radial_strain zero"))
    assert "stage" not in rec.columns and rec.control and not rec.stage_controls()


# -- (d) validation -------------------------------------------------------------------------
def _lines(tmp_path, kfs):
    path = written(tmp_path, _oedometer(kfs), "good.csv")
    return path.read_text().splitlines()


def _bad(tmp_path, lines, match):
    path = tmp_path / "bad.csv"
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(RecordingError) as err:
        read_recording(path)
    msg = str(err.value)
    line = err.value.line
    assert line is not None and msg.startswith(f"{path}:{line}: "), msg
    for fragment in match:
        assert fragment in msg, msg
    return line, lines[line - 1]


def _stage_of(line):
    return float(line.split(",")[0])


def _header(lines):
    return next(i for i, ln in enumerate(lines) if not ln.startswith("#"))


def test_error_stage_without_its_control_line(kfs, tmp_path):
    lines = [ln for ln in _lines(tmp_path, kfs) if not ln.startswith("# control[3]:")]
    line, text = _bad(tmp_path, lines, ["stage 3", "'# control[3]:'"])
    assert _stage_of(text) == 3 and _stage_of(lines[line - 2]) == 2  # its first row


def test_error_control_line_without_rows(kfs, tmp_path):
    lines = _lines(tmp_path, kfs)
    h = _header(lines)
    lines.insert(h, "# control[4]: axial_stress; radial_strain zero")
    line, text = _bad(tmp_path, lines, ["control[4]", "stage 4", "[1, 2, 3]"])
    assert text.startswith("# control[4]:")


def test_error_stages_out_of_order(kfs, tmp_path):
    lines = _lines(tmp_path, kfs)
    h = _header(lines)
    bad = list(lines)
    bad[h + 5] = "2" + bad[h + 5][3:]  # a row of stage 1 marked 2: 1, 2, 1
    line, text = _bad(tmp_path, bad, ["decreases from 2 to 1", "consecutive"])
    assert line == h + 7
    skip = [("4" + ln[3:] if ln.startswith("3.0,") else ln.replace("control[3]", "control[4]"))
            for ln in lines]
    line, text = _bad(tmp_path, skip, ["skips from 2 to 4"])
    assert _stage_of(text) == 4
    frac = list(lines)
    frac[h + 3] = "1.5" + frac[h + 3][3:]
    line, text = _bad(tmp_path, frac, ["'stage'", "1.5", "integer"])
    assert line == h + 4


def test_error_both_control_forms(kfs, tmp_path):
    lines = _lines(tmp_path, kfs)
    h = _header(lines)
    lines.insert(h, "# control: axial_stress; radial_strain zero")
    line, text = _bad(tmp_path, lines, ["both '# control:'", f"line {h + 1}", "control[1]"])
    assert text.startswith("# control[1]:")


def test_error_control_naming_a_missing_column(kfs, tmp_path):
    lines = _lines(tmp_path, kfs)
    h = _header(lines)
    j = lines[h].split(",").index("axial_strain")
    lines = lines[:h] + [",".join(f for i, f in enumerate(ln.split(",")) if i != j)
                         for ln in lines[h:]]
    line, text = _bad(tmp_path, lines, ["control[1]", "'axial_strain'", "missing"])
    assert text.startswith("# control[1]: axial_strain")


def test_error_other_stage_faults(kfs, tmp_path):
    lines = _lines(tmp_path, kfs)
    h = _header(lines)
    # control[k] lines without a stage column
    j = lines[h].split(",").index("stage")
    nostage = lines[:h] + [",".join(f for i, f in enumerate(ln.split(",")) if i != j)
                           for ln in lines[h:]]
    line, text = _bad(tmp_path, nostage, ["'stage' column", "control[1]"])
    assert text.startswith("# control[1]:")
    # a stage column with only the single control line
    single = [ln for ln in lines if not ln.startswith("# control[")]
    single.insert(2, "# control: axial_strain")
    line, text = _bad(tmp_path, single, ["'stage' column", "'# control[k]:'"])
    # a stage number that is not an integer, a stage control that does not parse
    odd = [ln.replace("# control[2]:", "# control[two]:") for ln in lines]
    line, text = _bad(tmp_path, odd, ["'two'", "integer"])
    assert text.startswith("# control[two]:")
    wrong = [ln.replace("# control[2]: axial_stress", "# control[2]: shear_strain")
             for ln in lines]
    line, text = _bad(tmp_path, wrong, ["'# control[2]:'", "shear_strain"])
    assert text.startswith("# control[2]:")
