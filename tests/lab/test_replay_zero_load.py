"""Replay of stress-driven recordings that start at zero load and are unloaded to zero."""

from __future__ import annotations

from functools import lru_cache

import numpy as np
import pytest

import constitutive
from biomassfe.cli_checks import UsageError, check_recording_e0
from biomassfe.lab import programs as P
from biomassfe.lab.cli import main
from biomassfe.lab.output import run_program
from biomassfe.lab.replay import replay, seating
from biomassfe.recordings import read_recording, write_recording

PEAK = 400e3
NOISE = {"time_s": 0.2, "axial_strain": 2e-5, "axial_stress_Pa": 400.0,
         "radial_stress_Pa": 400.0}


def oedometer_recording(model, e0=0.75, noise=True, seed=3):
    """A laboratory-like oedometer recording, 0 -> 400 kPa -> 0, 81 rows at 50 s.

    The model's own response (loaded from 10 Pa, unloaded to 10 Pa) with the first and last
    axial stress set to zero, as a load cell reads them, and, with ``noise``, white noise on
    every column, the prescribed axial stress and the time included (the void ratio follows
    the noisy axial strain, as an apparatus computes it).
    """
    rec = _truth(model, e0)
    cols = {k: np.array(v, dtype=float) for k, v in rec.columns.items()}
    cols["axial_stress_Pa"][[0, -1]] = 0.0
    if noise:
        rng = np.random.default_rng(seed)
        for name, s in NOISE.items():
            cols[name] = cols[name] + rng.normal(0.0, s, cols[name].size)
        cols["time_s"][0] = 0.0
        cols["axial_strain"][0] = 0.0
    cols["void_ratio"] = e0 - (1.0 + e0) * cols["axial_strain"]
    return rec.copy(columns=cols, path=None)


@lru_cache(maxsize=4)
def _truth(model, e0):
    prog = P.oedometer((PEAK, 10.0), e0=e0, stress_rate_Pa_per_s=200.0, row_interval_s=50.0,
                       max_stress_step=0.5)
    return run_program(model, prog)


@pytest.fixture(scope="module")
def kfs():
    return constitutive.get("hypoplastic", "kfs-published")


@pytest.fixture(scope="module")
def replays(kfs):
    noisy = oedometer_recording(kfs)
    clean = oedometer_recording(kfs, noise=False)
    return noisy, replay(kfs, noisy), clean, replay(kfs, clean)


def test_noisy_zero_load_oedometer_replays_to_the_end(replays):
    noisy, out, _, _ = replays
    assert out.n == noisy.n and list(out.columns) == list(noisy.columns)
    seat = seating(noisy)
    # the floor is three noise deviations (estimated within 25 %) and far below the peak
    assert 0.75 * 3 * NOISE["axial_stress_Pa"] < seat.floor_Pa < 1.25 * 3 * NOISE["axial_stress_Pa"]
    assert seat.rows >= 1 and out.meta["seating_rows"] == seat.rows
    assert out.meta["floor_rows"] >= 1
    for v in out.columns.values():
        assert np.all(np.isfinite(v))


def test_loading_branch_matches_the_noise_free_replay(replays):
    noisy, out, clean, ref = replays
    k = int(out.meta["seating_rows"])
    peak = int(np.argmax(clean.columns["axial_stress_Pa"]))
    rows = slice(k, peak + 1)
    # the noisy targets move the model's strain by what the stress noise is worth: well
    # inside the strain noise plus a per mille of the strain range
    # the strain change from the replay's start (after the seating): the noisy replay starts
    # from the noisy stresses of its first row instead of the loading path below it
    d = out.columns["axial_strain"][rows] - ref.columns["axial_strain"][rows]
    d = d - d[0]
    span = float(np.ptp(ref.columns["axial_strain"]))
    assert np.sqrt(np.mean(d**2)) < NOISE["axial_strain"] + 0.01 * span
    # the model is driven along the denoised stress: nearer the noise-free path than the
    # recorded one is, and within half the noise of it (RMS)
    driven = out.columns["axial_stress_Pa"][rows]
    true = clean.columns["axial_stress_Pa"][rows]
    recorded = noisy.columns["axial_stress_Pa"][rows]
    rms = float(np.sqrt(np.mean((driven - true) ** 2)))
    assert rms < NOISE["axial_stress_Pa"] / 2
    assert rms < 0.5 * float(np.sqrt(np.mean((recorded - true) ** 2)))
    assert "axial_stress_Pa: noise" in out.meta["denoised"]


def test_replay_without_denoising_follows_the_recorded_stress(kfs, replays):
    noisy, _, _, _ = replays
    out = replay(kfs, noisy, denoise=False)
    k = int(out.meta["seating_rows"])
    np.testing.assert_allclose(out.columns["axial_stress_Pa"][k:-3],
                               noisy.columns["axial_stress_Pa"][k:-3], rtol=1e-6)
    assert "denoised" not in out.meta


def test_unloading_to_zero_ends_near_zero_stress(replays):
    noisy, out, _, _ = replays
    floor = out.meta["seating_floor_Pa"]
    assert out.columns["axial_stress_Pa"][-1] <= floor * (1 + 1e-6)
    assert out.columns["axial_stress_Pa"][-1] < 0.005 * PEAK


@pytest.mark.parametrize("name", ["kfs-published", "karlsruhe-sand"])
def test_cli_replays_zero_load_oedometer_with_both_sand_sets(kfs, name, tmp_path, capsys):
    rec = oedometer_recording(kfs)
    write_recording(tmp_path / "oed.csv", rec)
    rc = main(["element", "replay", str(tmp_path / "oed.csv"), "--params", name, "--no-plot",
               "--out", str(tmp_path / "out")])
    text = capsys.readouterr()
    assert rc == 0, text.err
    assert "seating row(s) not replayed" in text.out


def test_recording_looser_than_e_i_at_the_start_is_refused(kfs, tmp_path, capsys):
    params = constitutive.load_parameters("kfs-published", model="hypoplastic")
    e0 = 1.2  # below e_i(p_floor) = 1.209, above e_i at the ~1 kPa start = 1.19
    rec = oedometer_recording(kfs)
    rec.meta["e0"] = e0
    rec.columns["void_ratio"] = e0 - (1 + e0) * rec.columns["axial_strain"]
    write_recording(tmp_path / "loose.csv", rec)
    loose = read_recording(tmp_path / "loose.csv")
    with pytest.raises(UsageError, match="starting pressure") as err:
        check_recording_e0(params, loose, "hypoplastic, kfs-published")
    msg = str(err.value)
    assert "loose.csv:" in msg and "e_i(p) = " in msg and "at row 2" in msg
    rc = main(["element", "replay", str(tmp_path / "loose.csv"), "--params", "kfs-published",
               "--no-plot", "--out", str(tmp_path / "out")])
    assert rc == 2 and "starting pressure" in capsys.readouterr().err


def test_fast_replay_seats_a_recording_as_the_exact_replay_does(kfs, replays):
    # the diagnosis's fast replay (coarse steps, interpolated rows) of a recording that starts
    # at zero load: it strips the seating rows itself instead of failing (and falling back to
    # the exact replay, several times slower) and matches the exact replay within 1e-3 of each
    # column's range at every row
    from biomassfe.diagnose.replayer import _fast_replay

    noisy, exact = replays[0], replays[1]
    assert seating(noisy).rows >= 1
    fast = _fast_replay(kfs, noisy)
    assert fast.n == noisy.n
    for c in ("axial_strain", "radial_stress_Pa", "void_ratio"):
        off = np.abs(fast.columns[c] - exact.columns[c]) / np.ptp(exact.columns[c])
        assert off.max() < 1e-3, c
