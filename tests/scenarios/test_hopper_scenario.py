"""Reduced hopper runs (coarse mesh, short discharge): the physics trends of the shipped
scenarios and the run folder's contract.

Source of the trends: thesis sec. 2.5.2 (q_m rises with W, about as W^1.5 in Eq. 4.5), sec.
3.3.2 (a narrow outlet arches, a wide one flows), and mass conservation (discharged + left =
charged; tolerance 0.5 %, the solver books removed cells exactly).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from biomassfe.scenarios import config
from biomassfe.scenarios.runner import RunFailed, run

DEMOS = Path(__file__).resolve().parents[2] / "demos" / "scenarios"

#: a coarse pilot hopper (mu = 30 deg, 30 mm cells, filled in the hopper part only)
COARSE = ["hopper.cell_size=0.03", "hopper.fill_height=0.45", "run.settle_time=0.5",
          "run.settle_speed=0.005", "run.fields_every=0", "output.render=false",
          "output.plots=false"]


def _run(tmp_path, name, extra, scenario="pilot_hopper.toml"):
    sc = config.load(DEMOS / scenario, COARSE + list(extra))
    return run(sc, tmp_path / name, progress=False, quiet=True)


@pytest.fixture(scope="module")
def widths(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("widths")
    return {w: _run(tmp, f"W{w}", [f"hopper.outlet_width={w}", "run.discharge_time=0.8"])
            for w in (0.05, 0.10)}


def test_rate_rises_with_outlet_width_about_as_w_to_the_1_5(widths):
    q5, q10 = widths[0.05]["q_m_kg_s"], widths[0.10]["q_m_kg_s"]
    # Eq. 4.5: (W - 2.5 d50)^1.5 gives a ratio of 2.97 between 100 and 50 mm
    assert 2.0 < q10 / q5 < 4.0, (q5, q10)
    for s in widths.values():
        assert not s["arching"]
        assert abs(s["mass_balance_error"]) < 5e-3
        assert s["q_m_window_s"][1] > s["q_m_window_s"][0]


def test_summary_has_the_contract_keys(widths):
    s = widths[0.05]
    for k in ("q_m_kg_s", "q_m_window_s", "arching", "mfi", "discharged_kg",
              "mass_balance_error", "model", "params", "cells", "steps", "wall_s"):
        assert k in s, k
    assert s["model"] == "hypoplastic" and s["params"] == "pine-as-ground"
    assert s["status"] == "ok"
    assert 0.0 <= s["mfi"] <= 1.0


def test_outlet_profile_carries_the_discharge_rate(widths):
    """The time-averaged flux across the outlet line, integrated over the width (x2 for the
    half model, x the depth L), is the mass rate through the outlet; the density of what passes
    is that of the charge (the outlet dilates a loose charge only slightly)."""
    for w, s in widths.items():
        prof = s["outlet_profile"]
        x, flux = np.asarray(prof["x"]), np.asarray(prof["flux"])
        dx = 0.5 * w / len(x)
        q_profile = 2.0 * 0.4 * flux.sum() * dx
        assert q_profile == pytest.approx(s["q_m_kg_s"], rel=0.2), (w, q_profile)
        rho0 = s["initial_density_kg_m3"]
        assert 0.6 * rho0 < s["outlet_density_kg_m3"] < 1.1 * rho0, s["outlet_density_kg_m3"]
        assert s["q_V_m3_s"] == pytest.approx(s["q_m_kg_s"] / s["outlet_density_kg_m3"])


def test_air_drawn_into_the_loosening_outlet_slows_the_discharge(widths, tmp_path):
    """With the pores' air (biomassfe.solver.pore_air) the charge, loosening as it reaches the
    outlet, must draw air in through the outlet: a suction above it (negative gauge pressure,
    Darcy: the air flows towards lower pressure) whose gradient holds the flow back. A fine
    powder (d50 = 0.3 mm, a permeability 11 times lower than the pine's 1 mm) makes the effect
    large beside the scatter of a short window: measured on these reduced runs, 0.17 of the
    dry rate (with d50 = 1 mm 0.96; the shipped pilot, 15 mm cells, 1 mm: 0.92,
    docs/hopper.md)."""
    dry = widths[0.10]
    folder = tmp_path / "air"
    s = run(config.load(DEMOS / "pilot_hopper.toml",
                        COARSE + ["hopper.outlet_width=0.10", "run.discharge_time=0.8",
                                  "material.pore_air=true", "material.d50=0.0003",
                                  "run.fields_every=0.4"]),
            folder, progress=False, quiet=True)
    assert not s["arching"]
    assert s["q_m_kg_s"] < 0.5 * dry["q_m_kg_s"], (s["q_m_kg_s"], dry["q_m_kg_s"])
    assert abs(s["mass_balance_error"]) < 5e-3
    import h5py

    last = sorted((folder / "fields").glob("fields_*.h5"))[-1]
    with h5py.File(last, "r") as f:
        air = next(iter(f["Function/air_pressure"].values()))[:, 0]
        active = next(iter(f["Function/active"].values()))[:, 0] > 0
        x = f["Mesh/mesh/geometry"][:]
        c = x[f["Mesh/mesh/topology"][:]].mean(axis=1)
    # the suction sits over the outlet: the lowest pressure within two outlet widths of it
    low = np.argmin(np.where(active, air, np.inf))
    assert air[low] < 0.0
    assert np.hypot(*(c[low] - (0.0, 0.05 / np.tan(np.radians(30.0))))) < 0.2


def _arches(tmp_path, name, extra) -> dict:
    """A reduced chapter 3 run that must stop on arching: its rate below a tenth of the
    flowing reference (sec. 3.3.2), nothing lost."""
    s = _run(tmp_path, name, extra + ["run.discharge_time=3.0", "run.arching_window=0.5"],
             scenario="arching_hopper.toml")
    assert s["arching"] and s["stop_reason"] == "arching"
    assert s["q_m_kg_s"] < 0.1 * s["arching_reference_kg_s"]
    assert abs(s["mass_balance_error"]) < 5e-3
    return s


def test_narrow_outlet_arches_and_wide_one_flows(tmp_path):
    # the shipped chapter 3 scenario (mu = 24.4 deg, plates slid open), reduced: 30 mm cells
    # with 15 mm ones at the outlet (W_cr follows the outlet's cells: docs/hopper.md, sec. 4)
    fine = ["hopper.fill_mass=none", "hopper.outlet_refinement=0.5"]
    _arches(tmp_path, "narrow", fine + ["hopper.outlet_width=0.008"])
    wide = _run(tmp_path, "wide", fine + ["hopper.outlet_width=0.08", "run.discharge_time=0.8"],
                scenario="arching_hopper.toml")
    assert not wide["arching"] and wide["q_m_kg_s"] > 0.5 * wide["arching_reference_kg_s"]


def test_a_tensile_strength_holds_back_and_then_arches_an_outlet_the_dry_bulk_flows(tmp_path):
    """A tensile strength c_t gives the bulk the length c_t / (rho_0 g) an arch needs (4.2 mm
    per 10 Pa at the charging density of 241.6 kg/m3): on the reduced chapter 3 rig a 60 mm
    outlet that the cohesionless bulk flows through runs slower at c_t = 30 Pa (12.7 mm) and
    arches at 60 Pa (25 mm). Measured here: 4.65 and 3.64 kg/s, and at 60 Pa a stop on
    arching at 1.2 s."""
    fine = ["hopper.fill_mass=none", "hopper.outlet_refinement=0.5", "hopper.outlet_width=0.06"]
    rates = {}
    for c_t in (0.0, 30.0):
        s = _run(tmp_path, f"c{c_t:g}", fine + [f"material.tensile_strength={c_t!r}",
                                               "run.discharge_time=1.2"],
                 scenario="arching_hopper.toml")
        assert not s["arching"] and abs(s["mass_balance_error"]) < 5e-3
        rates[c_t] = s["q_m_kg_s"]
    assert rates[30.0] < 0.9 * rates[0.0], rates
    held = _arches(tmp_path, "c60", fine + ["material.tensile_strength=60.0"])
    assert held["parameters"]["c_t"] == 60.0


def test_run_folder_outputs_and_resume(tmp_path):
    out = tmp_path / "pilot"
    sc = config.load(DEMOS / "pilot_hopper.toml",
                     COARSE + ["run.discharge_time=0.3", "run.checkpoint_every=0.1",
                               "run.fields_every=0.15", "output.plots=true"])
    first = run(sc, out, progress=False, quiet=True)
    names = {p.name for p in out.iterdir()}
    assert {"scenario.toml", "summary.json", "history.csv", "checkpoint.npz", "fields",
            "plots"} <= names
    assert (out / "plots" / "discharge.png").stat().st_size > 1000
    hist = np.genfromtxt(out / "history.csv", delimiter=",", names=True)
    assert np.all(np.diff(hist["t_s"]) > 0) and hist["m_t_kg"][-1] == pytest.approx(
        first["discharged_through_outlet_kg"])
    # the resolved scenario reproduces the run's scenario
    assert config.load(out / "scenario.toml").to_dict() == sc.to_dict()
    # a results folder is not overwritten ...
    with pytest.raises(config.ScenarioError, match="holds results"):
        run(sc, out, progress=False, quiet=True)
    # ... but continued: from the last checkpoint to a longer discharge
    longer = config.load(DEMOS / "pilot_hopper.toml",
                         COARSE + ["run.discharge_time=0.5", "run.checkpoint_every=0.1"])
    cont = run(longer, out, resume=True, progress=False, quiet=True)
    assert cont["discharge_time_s"] == pytest.approx(0.5, abs=0.02)
    assert cont["discharged_kg"] > first["discharged_kg"]
    assert abs(cont["mass_balance_error"]) < 5e-3
    # only [run] and [output] may change: another outlet is another run, named as such
    other = config.load(DEMOS / "pilot_hopper.toml",
                        COARSE + ["run.discharge_time=0.6", "hopper.outlet_width=0.05"])
    with pytest.raises(config.ScenarioError, match="hopper.outlet_width.*scenario.toml"):
        run(other, out, resume=True, progress=False, quiet=True)
    # the folder's own resolved scenario resumes it, whatever --set values it was started with
    again = run(config.load(out / "scenario.toml", ["run.discharge_time=0.6"]), out,
                resume=True, progress=False, quiet=True)
    assert again["discharge_time_s"] == pytest.approx(0.6, abs=0.02)


def test_a_failed_run_keeps_its_files_and_reports_no_results(tmp_path, monkeypatch):
    from biomassfe.solver import SolverError
    from biomassfe.solver.explicit import Solver

    original = Solver.advance

    def failing(self, damping=0.0):
        if self.step == 400:
            raise SolverError("cell 7 inverted (a test)", step=self.step, time=self.t,
                              where=[0.01, 0.02], cause="injected")
        return original(self, damping)

    monkeypatch.setattr(Solver, "advance", failing)
    sc = config.load(DEMOS / "pilot_hopper.toml", COARSE + ["run.discharge_time=0.5"])
    with pytest.raises(RunFailed):
        run(sc, tmp_path / "f", progress=False, quiet=True)
    s = json.loads((tmp_path / "f" / "summary.json").read_text())
    assert s["status"] == "failed" and "cell 7 inverted" in s["error"]
    assert s["where"] == [0.01, 0.02] and s["step"] == 400
    assert "q_m_kg_s" not in s and "arching" not in s
    assert (tmp_path / "f" / "scenario.toml").exists()


def _cli(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "biomassfe.cli", *args], capture_output=True,
                          text=True, cwd=cwd, timeout=120)


def test_cli_bad_input_is_a_clear_error_before_anything_runs(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[hopper]\nhalf_angle_deg = 120\n")
    r = _cli("run", str(bad), "--out", str(tmp_path / "o"))
    assert r.returncode == 2
    assert "hopper.half_angle_deg" in r.stderr and str(bad) in r.stderr
    assert "(0, 90] deg" in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "o").exists()
    r = _cli("run", str(DEMOS / "pilot_hopper.toml"), "--out", str(tmp_path / "o"),
             "--set", "hopper.outlet_width=0.9")
    assert r.returncode == 2 and "less than hopper.bin_width" in r.stderr
    r = _cli("run", str(DEMOS / "pilot_hopper.toml"), "--out", str(tmp_path / "o"), "--resume")
    assert r.returncode == 2 and "checkpoint.npz" in r.stderr
    (tmp_path / "file").write_text("x")
    r = _cli("run", str(DEMOS / "pilot_hopper.toml"), "--out", str(tmp_path / "file"))
    assert r.returncode == 2 and "existing file" in r.stderr


def test_sweep_table_and_restart_skips_finished_cases(tmp_path):
    from biomassfe.scenarios.sweep import run_sweep

    sw = tmp_path / "sweep.toml"
    sw.write_text(
        f'[sweep]\nscenario = "{DEMOS / "pilot_hopper.toml"}"\n[sweep.set]\n'
        + "".join(f'"{k.split("=")[0]}" = {k.split("=", 1)[1]}\n' for k in COARSE)
        + '"run.discharge_time" = 0.4\n'
        '[sweep.grid]\n"hopper.outlet_width" = [0.06, 0.09]\n')
    rows = run_sweep(sw, tmp_path / "out", progress=False)
    assert [r["status"] for r in rows] == ["ok", "ok"]
    table = (tmp_path / "out" / "table.csv").read_text().splitlines()
    assert len(table) == 3 and "hopper.outlet_width" in table[0] and "q_m_kg_s" in table[0]
    stamp = (tmp_path / "out" / "cases" / rows[0]["case"] / "summary.json").stat().st_mtime
    run_sweep(sw, tmp_path / "out", progress=False)
    assert (tmp_path / "out" / "cases" / rows[0]["case"] / "summary.json").stat().st_mtime \
        == stamp


def _stand_in_rig(arches):
    """A run of the W_cr search on a stand-in rig: it arches where ``arches(W)``, else flows
    at q = 100 (W - 0.02) kg/s."""

    def one(sc_data, source, overrides, width, out, tag, comm, decided):
        arch = bool(arches(width))
        q = 1e-4 if arch else 100.0 * (width - 0.02)
        return {"width_m": width, "status": "ok", "q_m_kg_s": q, "arching": arch,
                "folder": str(out), "role": tag, "initial_density_kg_m3": 200.0}

    return one


def test_wcr_dichotomy_and_extrapolation_logic(tmp_path, monkeypatch):
    """The search itself, on a stand-in rig whose runs arch below 20.5 mm and flow above with
    q = 100 (W - 0.02) kg/s: the dichotomy brackets 20.5 mm within tol, the line gives 20 mm."""
    from biomassfe.scenarios import wcr

    monkeypatch.setattr(wcr, "_one", _stand_in_rig(lambda w: w < 0.0205))
    s = wcr.critical_width(DEMOS / "arching_hopper.toml", tmp_path / "w", tol=5e-4)
    assert abs(s["w_cr_m"] - 0.0205) <= 5e-4 + 1e-12
    assert s["w_cr_bounds_m"][0] < 0.0205 < s["w_cr_bounds_m"][1]
    assert s["w_cr_extrapolated_m"] == pytest.approx(0.02, abs=1e-9)
    assert json.loads((tmp_path / "w" / "summary.json").read_text())["runs"]
    # the thesis's mesh: 15 mm cells at the outlet too; W_cr is given in them as well
    assert s["outlet_cell_m"] == pytest.approx(0.015)
    assert s["w_cr_in_outlet_cells"] == pytest.approx(s["w_cr_m"] / 0.015)
    assert s["tensile_strength_Pa"] == 0.0 and s["cohesive_length_m"] is None
    # a tensile strength gives the bulk a length, c_t / (rho_0 g), and W_cr is given in it
    said = []
    s = wcr.critical_width(DEMOS / "arching_hopper.toml", tmp_path / "w1", tol=5e-4,
                           overrides=["material.tensile_strength=20.0"], say=said.append)
    assert s["cohesive_length_m"] == pytest.approx(20.0 / (200.0 * 9.81))
    assert any("c_t = 20 Pa" in line and "10.19 mm" in line
               and f"W_cr = {1e3 * s['w_cr_m']:.2f} mm = " in line for line in said), said
    # a first guess that flows: the bracket is widened down to an arching width
    s = wcr.critical_width(DEMOS / "arching_hopper.toml", tmp_path / "w2", tol=5e-4,
                           low=0.03, high=0.05)
    assert abs(s["w_cr_m"] - 0.0205) <= 5e-4 + 1e-12
    widths = [r["width_m"] for r in s["runs"]]
    assert 0.015 in widths and max(widths) < 0.07  # halved from the narrowest flowing one
    assert s["monotonic"] and s["widest_arching_m"] < 0.0205


def test_wcr_reports_an_arching_width_above_the_dichotomy(tmp_path, monkeypatch):
    """Near its threshold a discharge is chaotic: the stand-in rig arches below 20.5 mm and
    again between 29 and 32 mm. The dichotomy finds 20.5 mm; an extrapolation run at 1.5 W_cr
    (30.75 mm) arches, and the summary says the search was not monotonic and that every run
    wider than 30.75 mm flowed."""
    from biomassfe.scenarios import wcr

    monkeypatch.setattr(wcr, "_one",
                        _stand_in_rig(lambda w: w < 0.0205 or 0.029 < w < 0.032))
    # (the default bracket starts at two outlet cells, 30 mm, inside the second band)
    s = wcr.critical_width(DEMOS / "arching_hopper.toml", tmp_path / "w", tol=5e-4,
                           low=0.015)
    assert abs(s["w_cr_m"] - 0.0205) <= 5e-4 + 1e-12
    assert not s["monotonic"]
    assert s["widest_arching_m"] == pytest.approx(1.5 * s["w_cr_m"], rel=1e-12)
    assert all(not r["arching"] for r in s["runs"] if r["width_m"] > s["widest_arching_m"])


def test_wcr_gives_no_extrapolation_where_the_line_misses_a_positive_width(tmp_path,
                                                                         monkeypatch):
    """Slow, intermittent flows just above W_cr can rise so little with W that their line
    meets the W axis below zero: that is no critical width, and the summary says so."""
    from biomassfe.scenarios import wcr

    def one(sc_data, source, overrides, width, out, tag, comm, decided):
        arch = width < 0.0205
        return {"width_m": width, "status": "ok", "arching": arch,
                "q_m_kg_s": 1e-4 if arch else 0.5 + 10.0 * width,
                "folder": str(out), "role": tag, "initial_density_kg_m3": 200.0}

    monkeypatch.setattr(wcr, "_one", one)
    said = []
    s = wcr.critical_width(DEMOS / "arching_hopper.toml", tmp_path / "w", tol=5e-4,
                           say=said.append)
    assert abs(s["w_cr_m"] - 0.0205) <= 5e-4 + 1e-12
    assert s["w_cr_extrapolated_m"] is None and s["w_cr_extrapolated_stderr_m"] is None
    assert "not above zero" in s["extrapolation_note"]
    assert not any("extrapolated: W_cr" in line for line in said), said


def test_ctrl_c_keeps_the_last_checkpoint_and_the_run_resumes(tmp_path, monkeypatch):
    from biomassfe.solver.explicit import Solver

    original = Solver.advance
    calls = {"n": 0}

    def interrupted(self, damping=0.0):
        if getattr(self, "stage_name", "") == "discharge":
            calls["n"] += 1
            if calls["n"] == 500:  # in the discharge, after the settling checkpoint
                raise KeyboardInterrupt
        return original(self, damping)

    monkeypatch.setattr(Solver, "advance", interrupted)
    sc = config.load(DEMOS / "pilot_hopper.toml", COARSE + ["run.discharge_time=0.4"])
    with pytest.raises(KeyboardInterrupt):
        run(sc, tmp_path / "i", progress=False, quiet=True)
    s = json.loads((tmp_path / "i" / "summary.json").read_text())
    assert s["status"] == "interrupted" and "q_m_kg_s" not in s
    assert (tmp_path / "i" / "checkpoint.npz").is_file()
    monkeypatch.setattr(Solver, "advance", original)
    done = run(sc, tmp_path / "i", resume=True, progress=False, quiet=True)
    assert done["status"] == "ok"
    assert done["discharge_time_s"] == pytest.approx(0.4, abs=0.02)
    assert abs(done["mass_balance_error"]) < 5e-3


def test_a_numerical_failure_is_recovered_from_the_last_good_state(tmp_path, monkeypatch):
    """An injected failure in the discharge: the run goes back to the last good state,
    remeshes, halves the step safety and finishes; summary.json lists the recovery. With no
    recoveries allowed the same failure stops the run."""
    from biomassfe.solver.explicit import Solver

    original = Solver.advance
    count = {"n": 0}

    def failing(self, damping=0.0):
        # the 1500th discharge step at the scenario's own step safety (not after a recovery)
        if getattr(self, "stage_name", "") == "discharge" and self.options.safety == 0.7:
            count["n"] += 1
            if count["n"] == 1500:
                raise self._error("cell 3 inverted (injected)", where=[0.0, 0.1], cause="test")
        return original(self, damping)

    monkeypatch.setattr(Solver, "advance", failing)
    from biomassfe.scenarios import runner

    recover, seen = runner._recover, []

    def watched(exp, solver, exc, *args, **kw):
        new = recover(exp, solver, exc, *args, **kw)
        seen.append((solver.dt0, new.dt0, new.t, new.last_good.t))
        return new

    monkeypatch.setattr(runner, "_recover", watched)
    sc = config.load(DEMOS / "pilot_hopper.toml", COARSE + ["run.discharge_time=0.5"])
    s = run(sc, tmp_path / "r", progress=False, quiet=True)
    assert s["status"] == "ok" and len(s["recoveries"]) == 1
    rec = s["recoveries"][0]
    assert "injected" in rec["error"] and rec["resumed_at_s"] < rec["time_s"]
    # the recovered solver's last good state is at its own time (a second failure goes back
    # there, not to t = 0), and its collapse limit follows the halved safety
    (dt0_before, dt0_after, t_new, t_good), = seen
    assert t_good == t_new == pytest.approx(rec["resumed_at_s"])
    assert dt0_after == pytest.approx(0.5 * dt0_before)
    monkeypatch.setattr(runner, "_recover", recover)
    assert s["discharge_time_s"] == pytest.approx(0.5, abs=0.02)
    assert abs(s["mass_balance_error"]) < 5e-3
    count["n"] = 0
    strict = config.load(DEMOS / "pilot_hopper.toml",
                         COARSE + ["run.discharge_time=0.5", "run.max_recoveries=0"])
    with pytest.raises(RunFailed, match="injected"):
        run(strict, tmp_path / "s", progress=False, quiet=True)
    failed = json.loads((tmp_path / "s" / "summary.json").read_text())
    assert failed["status"] == "failed" and failed["recoveries"] == []

    # one recovery allowed and the failure comes back after it: the failed run's summary
    # lists the recovery it made before giving up
    def failing_always(self, damping=0.0):
        if getattr(self, "stage_name", "") == "discharge":
            count["n"] += 1
            if count["n"] >= 1500 and (count["n"] - 1500) % 300 == 0:
                raise self._error("cell 3 inverted (injected)", where=[0.0, 0.1], cause="test")
        return original(self, damping)

    monkeypatch.setattr(Solver, "advance", failing_always)
    count["n"] = 0
    once = config.load(DEMOS / "pilot_hopper.toml",
                       COARSE + ["run.discharge_time=0.5", "run.max_recoveries=1"])
    with pytest.raises(RunFailed, match="injected"):
        run(once, tmp_path / "o", progress=False, quiet=True)
    failed = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert failed["status"] == "failed" and len(failed["recoveries"]) == 1
    assert "injected" in failed["recoveries"][0]["error"]


def test_a_flat_silo_runs_down_to_a_residual_heap(tmp_path):
    """Thesis sec. 3.3.1: a flat-bottomed silo flows in funnel flow until the residual
    material on its floor stands at about the internal friction angle (the thesis finds it
    fluctuating around phi_c). Reduced: a 0.3 m silo with 4 kg, 20 mm cells."""
    sc = config.load(DEMOS / "flat_silo.toml",
                     ["hopper.bin_width=0.3", "hopper.outlet_width=0.06", "hopper.fill_mass=4.0",
                      "hopper.cell_size=0.02", "run.arching_window=0.5", "run.fields_every=0",
                      "output.render=false", "output.plots=false"])
    s = run(sc, tmp_path / "silo", progress=False, quiet=True)
    assert s["stop_reason"] == "stopped" and not s["arching"]
    assert 0.2 * s["charge_kg"] < s["discharged_kg"] < 0.95 * s["charge_kg"]
    assert s["mfi"] is None and s["q_m_kg_s"] > 0
    # a heap of frictional material: steeper than 25 deg, not steeper than phi_c + 10 deg
    assert 25.0 < s["heap_angle_deg"] < 57.3
    assert abs(s["mass_balance_error"]) < 5e-3


def test_a_decaying_trickle_over_the_outlet_is_judged_only_once_it_has_stopped(monkeypatch):
    """The stop rule (sec. 3.3.1-3.3.2): a silo running down to its heap trickles over its
    outlet while the rate decays. Slow by the fitted rate but not stopped, it is neither
    arched nor flowing yet; once the mass has stopped rising, material over the outlet is an
    arch, a clear outlet a run-down silo."""
    from biomassfe.scenarios.hopper import HopperDischarge

    sc = config.load(DEMOS / "flat_silo.toml",
                     ["hopper.bin_width=0.3", "hopper.fill_mass=4.0", "hopper.cell_size=0.03",
                      "run.arching_window=1.0", "run.stop_when_decided=true",
                      "run.decide_after=1.0"])
    exp = HopperDischarge(sc)
    exp._m0 = 100.0  # kg: far from empty
    ref = exp.arching_reference()
    covered = {"value": True}
    monkeypatch.setattr(HopperDischarge, "outlet_covered", lambda self, solver: covered["value"])

    def record(rate):
        s = exp.samples
        s.t.clear(), s.m_out.clear(), s.m_inside.clear()
        t = np.linspace(0.0, 3.0, 301)
        m = np.concatenate([[0.0], np.cumsum(rate(t[1:]) * np.diff(t))])
        s.t.extend(t), s.m_out.extend(m), s.m_inside.extend(100.0 - m)

    # flowing at the reference, then decaying within the last window: the fitted rate over the
    # last second is below ref / 10, but the mass still rose by more than ref / 10 in it
    record(lambda t: ref * np.where(t < 2.0, 1.0, np.exp(-8.0 * (t - 2.0))))
    last = exp._last_window(np.asarray(exp.samples.t), np.asarray(exp.samples.m_out), 1.0)
    rise = exp.samples.m_out[-1] - np.interp(2.0, exp.samples.t, exp.samples.m_out)
    assert last.q < ref / 10.0 < rise, (last.q, rise, ref)
    assert exp.should_stop(None) is None
    # stopped: the mass no longer rises
    record(lambda t: ref * np.where(t < 1.5, 1.0, 0.0))
    assert exp.should_stop(None) == "arching"
    covered["value"] = False
    assert exp.should_stop(None) == "stopped"
    # still flowing at the reference after decide_after
    record(lambda t: ref * np.ones_like(t))
    assert exp.should_stop(None) == "flowing"


def test_an_arch_spans_the_outlet_and_a_heap_toe_over_its_edge_does_not():
    """The arching verdict's 'material over the outlet' (sec. 3.3.2): an arch covers the
    outlet's middle; a silo's residual heap may reach over the outlet's edge with its toe and
    still leave the middle clear, trickling on (sec. 3.3.1)."""
    from types import SimpleNamespace

    from biomassfe.scenarios.hopper import HopperDischarge

    exp = HopperDischarge(config.load(DEMOS / "flat_silo.toml", ["output.render=false"]))
    W, y0 = exp.W, exp.y_outlet

    class _Comm:
        @staticmethod
        def allreduce(v):
            return v

    def covered(points, size=0.004):
        """Small triangles (``size`` m) centred on ``points``."""
        c = np.asarray(points, dtype=float)
        corners = np.array([(-1.0, -0.5), (1.0, -0.5), (0.0, 1.0)]) * size / 2.0
        x = (c[:, None, :] + corners[None]).reshape(-1, 2)
        cells = np.arange(len(x)).reshape(-1, 3)
        solver = SimpleNamespace(centroid=x[cells].mean(axis=1), x=x, cells=cells,
                                 dmesh=_Comm())
        return exp.outlet_covered(solver)

    assert covered([(0.0, y0 + 0.02), (0.3 * W, y0 + 0.03)])  # a dome over the outlet
    assert covered([(0.1 * W, y0 + 0.15)])  # an arch standing high above it
    # a heap whose toe rests over the outer quarter of the half outlet, the middle clear
    assert not covered([(0.4 * W, y0 + 0.005), (0.6 * W, y0 + 0.02), (2.0 * W, y0 + 0.1)])
    assert not covered([(0.0, y0 - 0.01)])  # falling below the outlet plane
    # a coarse cell over a narrow outlet: its centroid beyond the middle, its extent over it
    assert covered([(0.4 * W, y0 + 0.01)], size=0.5 * W)


def test_a_failure_met_again_goes_back_further(tmp_path, monkeypatch):
    """A failure that recurs where the run failed before (the last good state is a fresh
    remesh a few dozen steps back and already holds what fails): the second recovery goes
    back to the older snapshot, hundreds of steps earlier, instead of the last good state."""
    from biomassfe.scenarios import runner
    from biomassfe.solver.explicit import Solver

    original = Solver.advance
    hit = {"n": 0, "t": None, "steps": 0}

    def failing(self, damping=0.0):
        if getattr(self, "stage_name", "") == "discharge" and hit["n"] < 2:
            hit["steps"] += 1
            if hit["t"] is None and hit["steps"] >= 1500:  # well into the discharge
                hit["t"] = self.t
            if hit["t"] is not None and self.t >= hit["t"]:
                hit["n"] += 1
                raise self._error("cell 3 inverted (injected)", where=[0.0, 0.1], cause="test")
        return original(self, damping)

    monkeypatch.setattr(Solver, "advance", failing)
    seen = []
    recover = runner._recover

    def watched(exp, solver, exc, *args, **kw):
        new = recover(exp, solver, exc, *args, **kw)
        seen.append((solver.last_good.t, new.t, kw.get("back_further")))
        return new

    monkeypatch.setattr(runner, "_recover", watched)
    sc = config.load(DEMOS / "pilot_hopper.toml", COARSE + ["run.discharge_time=0.5"])
    s = run(sc, tmp_path / "r", progress=False, quiet=True)
    assert s["status"] == "ok" and len(s["recoveries"]) == 2
    (snap1, t1, again1), (snap2, t2, again2) = seen
    assert not again1 and t1 == pytest.approx(snap1)  # the first: the last good state
    assert again2 and t2 < snap2 and t2 < t1  # the second: further back than the first
    assert abs(s["mass_balance_error"]) < 5e-3


def test_a_sliding_opening_refines_the_outlet_it_opens_to():
    """The arching hopper's plates slide open from a closed tip: the mesh is refined along
    the final outlet line (in space, so it holds through the discharge), not at the tip."""
    from biomassfe.scenarios.hopper import HopperDischarge

    sc = config.load(DEMOS / "arching_hopper.toml", ["hopper.outlet_width=0.03",
                                                  "hopper.outlet_refinement=0.5"])
    exp = HopperDischarge(sc)
    (r,) = exp.mesh.refine
    pts = np.array(r.points)
    assert not r.tags and r.size == pytest.approx(exp.h_out)
    np.testing.assert_allclose(pts[:, 1], exp.y_outlet)
    assert pts[:, 0].min() == 0.0 and pts[:, 0].max() == pytest.approx(0.015)
    m = exp.mesh
    cent = m.points[m.cells].mean(axis=1)
    area = 0.5 * np.abs(np.cross(m.points[m.cells[:, 1]] - m.points[m.cells[:, 0]],
                                 m.points[m.cells[:, 2]] - m.points[m.cells[:, 0]]))
    size = np.sqrt(4.0 * area / np.sqrt(3.0))
    near = np.hypot(cent[:, 0], cent[:, 1] - exp.y_outlet) < 0.02
    far = cent[:, 1] > exp.y_outlet + 0.3
    assert np.median(size[near]) < 0.7 * np.median(size[far])
