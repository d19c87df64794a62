"""Bad input to ``biomassfe element``, ``calibrate`` and ``diagnose``: a clear error, no traceback.

Every case runs the assembled command (``biomassfe.cli.main``) in-process on small files in
``tmp_path`` and asserts the exit status (2: invalid input), that the message names the
option, field or file and the value, and that nothing was computed or written first. The
numba case runs in a subprocess (it needs another HOME and a read-only copy of the package).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

from biomassfe.cli import main
from biomassfe.recordings import MAX_RECORDING_BYTES

ROOT = Path(__file__).resolve().parents[1]

TRIAXIAL = """\
# biomassfe-recording: 1
# test: triaxial
# e0: {e0}
# particle_density_kg_m3: 2650
# sign: compression_positive
# control: axial_strain; radial_stress constant (drained compression)
# cell_pressure_Pa: 100000
axial_strain,volumetric_strain,deviator_stress_Pa,mean_stress_Pa,void_ratio
{rows}
"""
# axial strain, volumetric strain, deviator, mean stress (fractions, Pa)
TX_ROWS = (
    (0.0, 0.0, 0.0, 100000.0),
    (0.001, 0.0005, 30000.0, 110000.0),
    (0.002, 0.0009, 50000.0, 116666.7),
    (0.003, 0.0012, 62000.0, 120666.7),
)

OEDOMETER = """\
# biomassfe-recording: 1
# test: oedometer
# e0: 0.7
# sign: compression_positive
# control: axial_stress; radial_strain zero
time_s,axial_strain,axial_stress_Pa,radial_stress_Pa,void_ratio
0,0.0,10.0,10.0,0.7
10,{s}0.002,10000.0,5000.0,{e1}
20,{s}0.004,20000.0,10000.0,{e2}
"""

SET_TOML = """\
[[set]]
name = "mine"
model = "hypoplastic"
source = "test"
[set.parameters]
phi_c = 33.1
h_s_MPa = 4000.0
n = 0.27
{rest}"""
SET_REST = (
    "e_d0 = 0.677\ne_c0 = 1.054\ne_i0 = 1.212\nalpha = 0.14\nbeta = 2.5\n"
    "particle_density = 2650.0\n"
)


def triaxial_text(e0=0.8, strain_factor=1.0, void_ratio=None) -> str:
    """A drained triaxial recording; strains scaled by ``strain_factor`` (100: percent) while
    the void ratio follows the fractional strains (or is ``void_ratio(e0, eps_v)``)."""
    rows = []
    for ea, ev, q, p in TX_ROWS:
        e = e0 - (1 + e0) * ev if void_ratio is None else void_ratio(e0, ev)
        rows.append(f"{ea * strain_factor:g},{ev * strain_factor:g},{q:g},{p:g},{e:.6g}")
    return TRIAXIAL.format(e0=e0, rows="\n".join(rows))


@pytest.fixture
def files(tmp_path):
    """Small valid inputs: two different triaxial recordings and a complete parameter file."""
    d = tmp_path / "in"
    d.mkdir()
    (d / "tx.csv").write_text(triaxial_text())
    (d / "tx2.csv").write_text(triaxial_text(e0=0.75))
    (d / "full.toml").write_text(SET_TOML.format(rest=SET_REST))
    return d


def run_cli(argv, capsys):
    """``biomassfe ARGV`` in-process; (status, stdout, stderr)."""
    rc = main([str(a) for a in argv])
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def assert_refused(rc, out, err, *expected, stdout_empty=True):
    assert rc == 2, (rc, out, err)
    assert "Traceback" not in err and "Traceback" not in out
    for text in expected:
        assert text in err, (text, err)
    if stdout_empty:  # nothing computed or reported before the error
        assert out == "", out


ELEMENT = ["element", "oedometer", "--e0", "1.0", "--levels", "20kPa", "--rows", "3", "--no-plot"]
CALIBRATE = ["calibrate", "{tx}", "--params", "kfs-published", "--free", "phi_c", "--no-plots"]
DIAGNOSE = ["diagnose", "{tx}", "--quiet"]


def _argv(template, d, *extra):
    return [a.format(tx=d / "tx.csv", tx2=d / "tx2.csv", d=d) for a in template + list(extra)]


# -- parameters: --set and --params ----------------------------------------------------------
@pytest.mark.parametrize(
    "command, extra, expected",
    [
        # an unknown --set key names the key and lists the known parameters
        (ELEMENT, ["--set", "foo=1"], ["--set foo=1", "no parameter 'foo'", "known:", "'phi_c'"]),
        (ELEMENT, ["--set", "phi_c=100"], ["--set phi_c=100", "'phi_c' = 100.0", "(0, 90)"]),
        # a parameter file missing keys: the keys and the file
        (
            ELEMENT,
            ["--params", "{d}/part.toml"],
            ["part.toml", "missing parameter(s)", "'e_d0'", "'particle_density'"],
        ),
        (CALIBRATE, ["--params", "{d}/part.toml"], ["part.toml", "missing parameter(s)", "'e_i0'"]),
        (DIAGNOSE, ["--params", "{d}/part.toml"], ["part.toml", "missing parameter(s)", "'beta'"]),
        # a TOML file that does not exist is a missing file, not an unknown set
        (ELEMENT, ["--params", "{d}/nothere.toml"], ["--params", "nothere.toml", "does not exist"]),
        (CALIBRATE, ["--params", "{d}/nothere.toml"], ["nothere.toml", "does not exist"]),
        (DIAGNOSE, ["--params", "{d}/nothere.toml"], ["nothere.toml", "does not exist"]),
        (ELEMENT, ["--params", "/dev/null"], ["--params /dev/null", "not a regular file"]),
        (ELEMENT, ["--params", "{d}/broken.toml"], ["broken.toml", "not a valid TOML file"]),
        (
            DIAGNOSE,
            ["--params", "no-such-set"],
            ["--params no-such-set", "unknown parameter set", "kfs-published"],
        ),
    ],
)
def test_bad_parameters_are_refused(files, tmp_path, capsys, command, extra, expected):
    (files / "part.toml").write_text(SET_TOML.format(rest=""))
    (files / "broken.toml").write_text("[[set]\nname = \n")
    out = tmp_path / "out"
    args = _argv(command, files, *extra)
    if command is not DIAGNOSE:
        args += ["--out", str(out)]
    rc, so, se = run_cli(args, capsys)
    assert_refused(rc, so, se, *expected)
    assert not out.exists()


@pytest.mark.parametrize("command", ["element", "calibrate"])
def test_a_parameter_file_is_accepted_by_every_command(files, tmp_path, capsys, command):
    """The resolver shared by the commands takes a complete [[set]] file (a fitted.toml)."""
    from biomassfe.calibration.cli import load_start
    from biomassfe.calibration.core import resolve_start

    params, info = load_start("hypoplastic", str(files / "full.toml"))
    assert params.h_s == 4e9 and info["name"] == "mine"
    assert resolve_start("hypoplastic", str(files / "full.toml")).e_i0 == 1.212
    out = tmp_path / "out"
    if command == "element":
        rc, so, se = run_cli(ELEMENT + ["--params", files / "full.toml", "--out", out], capsys)
        assert rc == 0, se
        assert (out / "oedometer.csv").exists()
    else:
        rc, so, se = run_cli(
            [
                "calibrate",
                files / "tx.csv",
                "--params",
                files / "full.toml",
                "--oedometer-hs-n",
                "--out",
                out,
            ],
            capsys,
        )
        # the file is accepted; the analytic step then asks for oedometer recordings
        assert rc == 2 and "needs oedometer recordings" in se, se


# -- output paths ----------------------------------------------------------------------------
@pytest.mark.parametrize(
    "command, option, target, expected",
    [
        (ELEMENT, "--out", "afile", ["--out", "afile", "is a file, not a folder"]),
        (CALIBRATE, "--out", "afile", ["--out", "afile", "is a file, not a folder"]),
        (DIAGNOSE, "--report", "afile", ["--report", "afile", "is a file, not a folder"]),
        (ELEMENT, "--out", "afile/sub", ["--out", "afile/sub", "is a file, not a folder"]),
        (DIAGNOSE, "--json", "adir", ["--json", "adir", "is a folder; give a file name"]),
        (DIAGNOSE, "--json", "afile/x.json", ["--json", "afile/x.json", "is a file, not a folder"]),
        (DIAGNOSE, "--json", "{tx}", ["--json", "tx.csv", "is the input recording"]),
        # /proc takes no new files, whoever runs the tests
        (
            ELEMENT,
            "--out",
            "/proc/biomassfe-out",
            ["--out /proc/biomassfe-out", "cannot write in /proc"],
        ),
        (CALIBRATE, "--out", "/proc/biomassfe-out", ["--out /proc/biomassfe-out", "cannot write"]),
        (
            DIAGNOSE,
            "--json",
            "/proc/biomassfe.json",
            ["--json /proc/biomassfe.json", "cannot write"],
        ),
        (
            DIAGNOSE,
            "--report",
            "/proc/biomassfe-rep",
            ["--report /proc/biomassfe-rep", "cannot write"],
        ),
    ],
)
def test_unusable_output_paths_are_refused_before_any_work(
    files, tmp_path, capsys, monkeypatch, command, option, target, expected
):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "afile").write_text("keep me\n")
    (tmp_path / "adir").mkdir()
    target = target.format(tx=files / "tx.csv")
    rc, so, se = run_cli(_argv(command, files, option, target), capsys)
    assert_refused(rc, so, se, *expected)
    assert (tmp_path / "afile").read_text() == "keep me\n"
    assert (files / "tx.csv").read_text() == triaxial_text()


def test_existing_files_in_the_output_folder_are_replaced(tmp_path, capsys):
    """The documented behaviour: a rerun into the same folder replaces its files."""
    from biomassfe.cli_checks import check_output_file

    out = tmp_path / "out"
    out.mkdir()
    (out / "oedometer.csv").write_text("old\n")
    rc, so, se = run_cli(ELEMENT + ["--out", out], capsys)
    assert rc == 0, se
    assert (out / "oedometer.csv").read_text().startswith("# biomassfe-recording: 1")
    (tmp_path / "old.json").write_text("{}")
    assert check_output_file(tmp_path / "old.json", "--json") == tmp_path / "old.json"


# -- input files -----------------------------------------------------------------------------
@pytest.mark.parametrize(
    "kind, expected",
    [
        ("device", ["/dev/zero", "not a regular file"]),
        ("folder", ["a_folder.csv", "not a regular file (a folder)"]),
        (
            "huge",
            [
                "huge.csv",
                f"{MAX_RECORDING_BYTES + 1} bytes is larger than a recording may be "
                "(200 MB at most)",
            ],
        ),
        ("semicolon", ["semi.csv:8", "separator ';' found", "use commas"]),
        ("tab", ["tab.csv:8", "separator tab found", "use commas"]),
        ("semicolon_rows", ["rows.csv:9", "1 values but the header has 5", "separator ';' found"]),
    ],
)
def test_unreadable_recordings_are_refused(tmp_path, capsys, kind, expected):
    tx = triaxial_text()
    if kind == "device":
        path = Path("/dev/zero")
    elif kind == "folder":
        path = tmp_path / "a_folder.csv"
        path.mkdir()
    elif kind == "huge":
        path = tmp_path / "huge.csv"
        with path.open("wb") as fh:  # sparse: nothing is written
            fh.truncate(MAX_RECORDING_BYTES + 1)
    elif kind == "semicolon":
        path = tmp_path / "semi.csv"
        path.write_text(
            "\n".join(ln if ln.startswith("#") else ln.replace(",", ";") for ln in tx.splitlines())
        )
    elif kind == "tab":
        path = tmp_path / "tab.csv"
        path.write_text(
            "\n".join(ln if ln.startswith("#") else ln.replace(",", "\t") for ln in tx.splitlines())
        )
    else:
        path = tmp_path / "rows.csv"
        lines = tx.splitlines()
        path.write_text("\n".join(lines[:8] + [ln.replace(",", ";") for ln in lines[8:]]))
    for argv in (
        ["element", "replay", path, "--out", tmp_path / "o", "--no-plot"],
        ["calibrate", path, "--free", "phi_c", "--out", tmp_path / "o"],
        ["diagnose", path, "--quiet"],
    ):
        rc, so, se = run_cli(argv, capsys)
        assert_refused(rc, so, se, *expected)
    assert not (tmp_path / "o").exists()


def test_a_byte_order_mark_is_accepted(tmp_path, capsys):
    path = tmp_path / "bom.csv"
    path.write_bytes(b"\xef\xbb\xbf" + triaxial_text().encode())
    rc, so, se = run_cli(
        [
            "element",
            "replay",
            path,
            "--params",
            "kfs-published",
            "--out",
            tmp_path / "o",
            "--no-plot",
        ],
        capsys,
    )
    assert rc == 0, se
    assert "replay of" in so and (tmp_path / "o" / "bom_model.csv").exists()


# -- recording contents ----------------------------------------------------------------------
def _oedometer(sign=""):
    e1, e2 = (0.7034, 0.7068) if sign else (0.6966, 0.6932)
    return OEDOMETER.format(s=sign, e1=e1, e2=e2)


@pytest.mark.parametrize(
    "name, text, expected",
    [
        # strains of the wrong sign under compression: the sample would swell under load
        (
            "oed_neg.csv",
            _oedometer("-"),
            [
                "oed_neg.csv:9",
                "column 'axial_strain' = -0.004",
                "'axial_stress_Pa' peaks (20000 Pa)",
                "swells under the rising load",
                "'# sign: compression_positive'",
            ],
        ),
        (
            "tx_neg.csv",
            triaxial_text(strain_factor=-1.0, void_ratio=lambda e0, ev: e0 + (1 + e0) * ev),
            [
                "tx_neg.csv:12",
                "column 'axial_strain' = -0.003",
                "'deviator_stress_Pa' peaks",
                "lengthens under a compressive deviator stress",
                "compression_positive",
            ],
        ),
        # percent strains below 1 against a void-ratio column of fractional strains
        (
            "tx_pct.csv",
            triaxial_text(strain_factor=100.0),
            [
                "tx_pct.csv:12",
                "void_ratio = 0.79784",
                "e0 - (1 + e0) volumetric_strain = 0.584",
                "volumetric_strain = 0.12",
                "look like percent",
                "divide percent strain columns by 100",
            ],
        ),
        # a void-ratio column that does not belong to e0
        (
            "tx_e.csv",
            triaxial_text(void_ratio=lambda e0, ev: e0 - (1 + e0) * ev if ev else 0.6),
            [
                "tx_e.csv:9",
                "void_ratio = 0.6",
                "e0 - (1 + e0) volumetric_strain = 0.8",
                "check '# e0:'",
            ],
        ),
        # looser than the loosest packing of the start set: named file, key, value and range
        (
            "tx_e0.csv",
            triaxial_text(e0=3.0),
            [
                "tx_e0.csv:3",
                "'# e0: 3'",
                "looser than the loosest packing",
                "kfs-published",
                "allowed: (0, 1.20784]",
            ],
        ),
    ],
)
def test_contradictory_recordings_are_refused(tmp_path, capsys, name, text, expected):
    path = tmp_path / name
    path.write_text(text)
    for argv in (
        [
            "element",
            "replay",
            path,
            "--params",
            "kfs-published",
            "--out",
            tmp_path / "o",
            "--no-plot",
        ],
        [
            "calibrate",
            path,
            "--params",
            "kfs-published",
            "--free",
            "phi_c",
            "--out",
            tmp_path / "o",
        ],
        ["diagnose", path, "--params", "kfs-published", "--quiet"],
    ):
        rc, so, se = run_cli(argv, capsys)
        assert_refused(rc, so, se, *expected)
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize(
    "argv, expected",
    [
        (
            ["element", "oedometer", "--e0", "3", "--params", "pine-as-ground"],
            [
                "--e0 3",
                "looser than the loosest packing",
                "pine-as-ground",
                "allowed: (0, 1.33066]",
            ],
        ),
        (
            [
                "element",
                "triaxial",
                "--e0",
                "1.25",
                "--cell-pressure",
                "100kPa",
                "--params",
                "kfs-published",
            ],
            ["--e0 1.25", "allowed: (0, 1.20784]"],
        ),
    ],
)
def test_impossible_e0_option_is_refused(tmp_path, capsys, argv, expected):
    rc, so, se = run_cli(argv + ["--out", tmp_path / "o", "--no-plot"], capsys)
    assert_refused(rc, so, se, *expected)
    assert "Newton" not in se


# -- several recordings ----------------------------------------------------------------------
@pytest.mark.parametrize("command", ["calibrate", "diagnose"])
@pytest.mark.parametrize(
    "second, expected",
    [
        ("{tx}", ["tx.csv: given twice: the same file as"]),
        ("{d}/../in/tx.csv", ["given twice: the same file as"]),
        ("{d}/copy.csv", ["copy.csv: identical to", "tx.csv (same contents)"]),
        ("{d}/link.csv", ["link.csv: given twice: the same file as"]),
    ],
)
def test_the_same_recording_twice_is_refused(files, tmp_path, capsys, command, second, expected):
    shutil.copy(files / "tx.csv", files / "copy.csv")
    (files / "link.csv").symlink_to(files / "tx.csv")
    argv = [command, files / "tx.csv", second.format(tx=files / "tx.csv", d=files)]
    argv += ["--free", "phi_c", "--out", tmp_path / "o"] if command == "calibrate" else []
    rc, so, se = run_cli(argv, capsys)
    assert_refused(rc, so, se, *expected)


def test_different_recordings_are_not_duplicates(files):
    from biomassfe.recordings import read_recordings

    recs = read_recordings([files / "tx.csv", files / "tx2.csv"])
    assert [r.e0 for r in recs] == [0.8, 0.75]


# -- options of the fit ----------------------------------------------------------------------
@pytest.mark.parametrize("command", ["calibrate", "diagnose"])
@pytest.mark.parametrize("rows", ["1", "-3"])
def test_max_rows_is_validated_alike(files, tmp_path, capsys, command, rows):
    argv = [command, files / "tx.csv", "--max-rows", rows]
    argv += ["--free", "phi_c", "--out", tmp_path / "o"] if command == "calibrate" else []
    rc, so, se = run_cli(argv, capsys)
    assert_refused(rc, so, se, f"--max-rows {rows}", "allowed: 0 (every row) or at least 2")


@pytest.mark.parametrize(
    "columns, missing",
    [("foo_col", "foo_col"), ("deviator_stress_Pa,shear_stress_Pa", "shear_stress_Pa")],
)
def test_calibrate_columns_must_exist(files, tmp_path, capsys, columns, missing):
    rc, so, se = run_cli(
        _argv(CALIBRATE, files, "--columns", columns, "--out", str(tmp_path / "o")), capsys
    )
    assert_refused(
        rc,
        so,
        se,
        f"--columns {missing}",
        f"no column '{missing}'",
        "tx.csv",
        "it has ['axial_strain', 'volumetric_strain'",
    )


# -- numba without a writable cache ----------------------------------------------------------
def test_runs_without_a_writable_home_or_package_folder(tmp_path):
    """HOME=/nonexistent, no NUMBA_CACHE_DIR, and a copy of ``constitutive`` whose folders
    cannot be written (read-only folders; as root, run as the unprivileged user nobody)."""
    if Path("/nonexistent").exists():
        pytest.skip("/nonexistent exists here")
    as_root = hasattr(os, "geteuid") and os.geteuid() == 0
    base = Path(tempfile.mkdtemp(prefix="biomassfe-ro-"))
    try:
        os.chmod(base, 0o755)
        pkg = base / "pkg"
        shutil.copytree(
            ROOT / "constitutive",
            pkg / "constitutive",
            ignore=shutil.ignore_patterns("__pycache__"),
        )
        work = base / "work"  # TMPDIR and --out: the only writable place
        work.mkdir(mode=0o777)
        os.chmod(work, 0o777)
        for d, _, _ in os.walk(pkg):
            os.chmod(d, 0o755 if as_root else 0o555)
        env = {
            k: v
            for k, v in os.environ.items()
            if k not in ("NUMBA_CACHE_DIR", "XDG_CACHE_HOME", "PYTHONPATH")
        }
        env.update(
            HOME="/nonexistent", TMPDIR=str(work), PYTHONPATH=os.pathsep.join([str(pkg), str(ROOT)])
        )
        kw = {"user": 65534, "group": 65534, "extra_groups": []} if as_root else {}

        def run(*args):
            return subprocess.run(
                [sys.executable, *args],
                capture_output=True,
                text=True,
                env=env,
                cwd=work,
                timeout=300,
                **kw,
            )

        probe = run(
            "-c",
            "import os, tempfile, constitutive; print(constitutive.__file__); "
            "print(os.access(os.path.dirname(constitutive.__file__), os.W_OK))",
        )
        assert probe.returncode == 0, probe.stderr
        where, writable = probe.stdout.split()
        assert where.startswith(str(pkg)) and writable == "False", probe.stdout
        version = run("-m", "biomassfe.cli", "--version")
        assert version.returncode == 0, version.stderr
        assert version.stdout.startswith("biomassfe ") and "Traceback" not in version.stderr
        element = run(
            "-m",
            "biomassfe.cli",
            "element",
            "isotropic",
            "--e0",
            "1.0",
            "--to-pressure",
            "20kPa",
            "--rows",
            "3",
            "--no-plot",
            "--out",
            str(work / "out"),
        )
        assert element.returncode == 0, element.stderr
        assert "no locator available" not in element.stderr
        assert (work / "out" / "isotropic.csv").exists()
        assert any(work.glob("biomassfe-numba-*/*/*.nbi")), "kernels not cached"
    finally:
        for d, _, _ in os.walk(base):
            os.chmod(d, 0o755)
        shutil.rmtree(base, ignore_errors=True)
