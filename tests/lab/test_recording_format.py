"""The recording format: round trip, validation errors that say where, real KFS files."""

from pathlib import Path

import numpy as np
import pytest

from biomassfe.recordings import (
    TEST_COLUMNS,
    MissingColumnError,
    RecordingError,
    make_recording,
    parse_control,
    read_recording,
    validate,
    write_recording,
)

DATA = Path(__file__).resolve().parents[1] / "data"
PACKAGED_KFS = Path(__file__).resolve().parents[2] / "biomassfe" / "data" / "kfs_triaxial"


def test_round_trip_keeps_header_and_columns(tmp_path):
    rec = read_recording(DATA / "good" / "triaxial.csv")
    out = tmp_path / "sub" / "copy.csv"
    write_recording(out, rec)
    back = read_recording(out)
    assert back.test == rec.test == "triaxial"
    assert back.meta == rec.meta
    assert list(back.columns) == list(rec.columns)
    for k in rec.columns:
        np.testing.assert_allclose(back.columns[k], rec.columns[k], rtol=1e-10, atol=0)
    assert back.e0 == 0.8 and back.n == 4
    assert back.control == "axial_strain; radial_stress constant (drained compression)"


def test_round_trip_exact_with_shortest_repr(tmp_path):
    rng = np.random.default_rng(7)
    cols = {"time_s": np.arange(5.0), "volumetric_strain": rng.uniform(0, 0.1, 5),
            "mean_stress_Pa": rng.uniform(1e3, 1e5, 5), "void_ratio": rng.uniform(0.5, 1, 5)}
    # a void ratio that belongs to the strains (validate checks e = e0 - (1 + e0) eps_v)
    cols["void_ratio"] = 0.9 - 1.9 * cols["volumetric_strain"] + 1e-3 * cols["void_ratio"]
    rec = make_recording("isotropic", cols, e0=0.9, control="mean_stress; isotropic")
    write_recording(tmp_path / "x.csv", rec, digits=None)
    back = read_recording(tmp_path / "x.csv")
    for k in cols:
        assert np.array_equal(back.columns[k], cols[k])


def test_recording_helpers():
    rec = read_recording(DATA / "good" / "oedometer.csv")
    assert rec.column("axial_stress_Pa")[-1] == 30000.0
    assert rec.has("time_s") and not rec.has("volumetric_strain")
    with pytest.raises(MissingColumnError, match="volumetric_strain") as err:
        rec.column("volumetric_strain")
    assert isinstance(err.value, KeyError) and isinstance(err.value, RecordingError)
    assert rec.parsed_control().constraints == {"radial_strain": "zero"}


# file -> (line named in the message, or None for no line, and a fragment of the message)
BAD = {
    "no_version.csv": (1, "biomassfe-recording: 1"),
    "version_2.csv": (1, "version"),
    "missing_e0.csv": (8, "'# e0: ...'"),
    "e0_not_a_number.csv": (4, "e0"),
    "missing_control.csv": (8, "'# control: ...'"),
    "missing_sign.csv": (8, "'# sign: ...'"),
    "unknown_test.csv": (2, "unknown test 'ring_shear'"),
    "hopper_test.csv": (2, "not supported yet"),
    "tension_positive_sign.csv": (6, "tension_positive"),
    "triaxial_no_cell_pressure.csv": (8, "cell_pressure_Pa"),
    "simple_shear_no_normal_stress.csv": (6, "normal_stress_Pa"),
    "bad_control.csv": (7, "driven quantity"),
    "control_wrong_mode.csv": (7, "'radial_stress' must be one of"),
    "missing_controlled_column.csv": (6, "needs the column 'axial_stress_Pa'"),
    "unknown_column.csv": (9, "unknown column 'temperature_C'"),
    "non_numeric.csv": (12, "column 'deviator_stress_Pa': '5O000.0' is not a number"),
    "empty_value.csv": (12, "column 'volumetric_strain': an empty value"),
    "nan_value.csv": (13, "'volumetric_strain': 'nan' is not a finite number"),
    "wrong_field_count.csv": (12, "4 values but the header has 5 columns"),
    "empty.csv": (None, "empty"),
    "header_only.csv": (9, "no data rows"),
    "metadata_only.csv": (8, "no header row"),
    "time_decreasing.csv": (9, "time_s decreases"),
    "time_repeated.csv": (9, "time_s repeats"),
    "time_negative.csv": (7, "time_s is negative"),
    "kpa_columns.csv": (13, "looks like kPa"),
    "kpa_header.csv": (8, "header value looks like kPa"),
    "kpa_everywhere.csv": (8, "look like kPa throughout"),
    "percent_strain.csv": (13, "look like percent"),
    "units_kpa.csv": (9, "SI units"),
    "negative_stresses.csv": (7, "tension positive"),
    "negative_void_ratio.csv": (12, "void_ratio must be positive"),
    "duplicate_key.csv": (5, "given twice"),
    "duplicate_column.csv": (9, "appears twice"),
    "comment_after_header.csv": (12, "before the header row"),
}


def test_every_bad_file_is_listed():
    assert sorted(p.name for p in (DATA / "bad").glob("*.csv")) == sorted(BAD)


@pytest.mark.parametrize("name", sorted(BAD))
def test_bad_recording_names_file_and_line(name):
    line, fragment = BAD[name]
    path = DATA / "bad" / name
    with pytest.raises(RecordingError) as err:
        read_recording(path)
    msg = str(err.value)
    assert str(path) in msg
    assert fragment in msg, msg
    assert err.value.line == line, msg
    if line is not None:
        assert f"{path}:{line}:" in msg


def test_error_names_column_and_key():
    with pytest.raises(RecordingError) as err:
        read_recording(DATA / "bad" / "non_numeric.csv")
    assert err.value.column == "deviator_stress_Pa"
    with pytest.raises(RecordingError) as err:
        read_recording(DATA / "bad" / "triaxial_no_cell_pressure.csv")
    assert err.value.key == "cell_pressure_Pa"


def test_genuine_low_stress_test_is_accepted_when_declared(tmp_path):
    # the whole-file kPa rule can be overridden by a test that really ran below 500 Pa
    src = (DATA / "bad" / "kpa_everywhere.csv").read_text()
    path = tmp_path / "low.csv"
    path.write_text(src.replace("# cell_pressure_Pa: 100",
                                "# cell_pressure_Pa: 100\n# low_stress: yes"))
    assert read_recording(path).meta["cell_pressure_Pa"] == 100.0


def test_missing_file_is_a_recording_error(tmp_path):
    with pytest.raises(RecordingError, match="cannot read"):
        read_recording(tmp_path / "nope.csv")


def test_in_memory_validation_names_rows():
    cols = {"time_s": [0.0, 1.0, 0.5], "volumetric_strain": [0, 0.01, 0.02],
            "mean_stress_Pa": [1e3, 2e3, 3e3], "void_ratio": [1.0, 0.98, 0.96]}
    rec = make_recording("isotropic", cols, e0=1.0, control="mean_stress; isotropic")
    with pytest.raises(RecordingError, match="<recording>: row 3: time_s decreases"):
        validate(rec)


def test_write_refuses_invalid(tmp_path):
    rec = make_recording("isotropic", {"volumetric_strain": [0, 0.01]}, e0=1.0,
                         control="mean_stress; isotropic")
    with pytest.raises(RecordingError, match="needs the column 'mean_stress_Pa'"):
        write_recording(tmp_path / "bad.csv", rec)
    assert not (tmp_path / "bad.csv").exists()


@pytest.mark.parametrize("test, text, driven, constraints", [
    ("triaxial", "axial_strain; radial_stress constant (drained compression)", "axial_strain",
     {"radial_stress": "constant"}),
    ("triaxial", "axial_strain", "axial_strain", {"radial_stress": "constant"}),
    ("oedometer", "axial_stress; radial_strain zero", "axial_stress", {"radial_strain": "zero"}),
    ("isotropic", "mean_stress; isotropic", "mean_stress", {"isotropic": ""}),
    ("simple_shear", "shear_strain; normal_stress recorded; lateral_strain zero",
     "shear_strain", {"normal_stress": "recorded", "lateral_strain": "zero"}),
])
def test_control_grammar(test, text, driven, constraints):
    c = parse_control(text, test)
    assert c.driven == driven and c.constraints == constraints
    assert parse_control(str(c), test) == c


@pytest.mark.parametrize("test, text", [
    ("oedometer", "shear_strain"), ("triaxial", "axial_strain; radial_stress"),
    ("simple_shear", "shear_strain; normal_stress constant; normal_stress recorded"),
    ("isotropic", "mean_stress (a) (b)"), ("oedometer", ""),
])
def test_control_grammar_rejects(test, text):
    with pytest.raises(ValueError):
        parse_control(text, test)


def test_good_files_read():
    for path in sorted((DATA / "good").glob("*.csv")):
        rec = read_recording(path)
        assert set(rec.columns) <= set(TEST_COLUMNS[rec.test])


def _kfs_files():
    return sorted((DATA / "kfs").glob("kfs_TMD*.csv")) + sorted(PACKAGED_KFS.glob("kfs_TMD*.csv"))


@pytest.mark.parametrize("path", _kfs_files(), ids=lambda p: f"{p.parent.name}/{p.name}")
def test_kfs_triaxial_files_read(path):
    # Wichtmann & Triantafyllidis (2016); biomassfe/data/kfs_triaxial/README.md: 2650 kg/m3
    rec = read_recording(path)
    assert rec.test == "triaxial" and rec.n > 300
    assert rec.meta["particle_density_kg_m3"] == 2650.0
    assert 4e4 < rec.meta["cell_pressure_Pa"] < 4.1e5
    # void ratio and volumetric strain are consistent (nominal strains), to the printed digits
    e = rec.e0 - (1 + rec.e0) * rec.column("volumetric_strain")
    np.testing.assert_allclose(e, rec.column("void_ratio"), atol=2e-5)


def test_packaged_kfs_folder_complete():
    assert len(list(PACKAGED_KFS.glob("kfs_TMD*.csv"))) == 25
