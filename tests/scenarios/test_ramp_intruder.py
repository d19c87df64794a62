"""The inclined plane and the axial intruder shear test: their scenario keys, the steady part
of a ramp's velocity record, and reduced runs (coarse cells, short travel) with their physics
trends: the intruder's peak force rises with the preload and the residual force is bounded
below by the weight above the intruder (thesis sec. 2.4.4, Fig. 2.8, 2.10); a flow down a
29.5 deg ramp stops and leaves a layer thinner than the flowing one (sec. 5.3.1, 5.3.5:
h_std / h_stop > 1); the stopping thickness falls as the ramp steepens (Fig. 5.5a, 5.6c).
Mass is conserved to 0.5 % (the solver books what leaves the ramp or is removed as dilute)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from biomassfe.scenarios import config
from biomassfe.scenarios.config import ScenarioError
from biomassfe.scenarios.ramp import plateau
from biomassfe.scenarios.runner import experiment, experiment_class, run

DEMOS = Path(__file__).resolve().parents[2] / "demos" / "scenarios"


def test_plateau_finds_the_steady_part_of_a_rise_hold_decay_record():
    t = np.linspace(0, 10, 501)
    v = np.where(t < 1, t, np.where(t < 6, 1.0, np.exp(-(t - 6))))
    i0, i1 = plateau(t, v)
    assert t[i0] == pytest.approx(0.8, abs=0.05) and t[i1 - 1] == pytest.approx(6.2, abs=0.1)
    assert plateau(t, np.zeros_like(t)) is None


@pytest.mark.parametrize("text, key", [
    ("[ramp]\ngate_opening_m = 2.0\n", "ramp.gate_opening_m"),
    ("[ramp]\nangle_deg = 95.0\n", "ramp.angle_deg"),
    ("[intruder]\nintruder_radius = 0.2\n", "intruder.intruder_radius"),
    ("[intruder]\nintrusion_m = 0.1\n", "intruder.intrusion_m"),
    ("[intruder]\npreload_Pa = -5.0\n", "intruder.preload_Pa"),
])
def test_bad_rig_values_name_the_key(tmp_path, text, key):
    p = tmp_path / "s.toml"
    p.write_text(text)
    with pytest.raises(ScenarioError) as exc:
        experiment(config.load(p))
    assert exc.value.key == key and str(p) in str(exc.value)


QUIET = ["output.render=false", "output.plots=false", "run.fields_every=0"]
#: the intruder at 10 mm cells, 15 mm of travel (the peak comes at 3-5 mm)
INTRUDER = QUIET + ["intruder.cell_size=0.01", "intruder.intrusion_m=0.015"]
#: the ramp at 4 cm cells with 0.45 m of material in the box
RAMP = QUIET + ["ramp.cell_size=0.04", "ramp.fill_height=0.45", "run.discharge_time=14"]


def _run(tmp_path, name, scenario, sets):
    sc = config.load(DEMOS / scenario, sets)
    return run(sc, tmp_path / name, progress=False, quiet=True)


@pytest.fixture(scope="module")
def intruder_runs(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("intruder")
    return {p: _run(tmp, f"p{p}", "intruder.toml", INTRUDER + [f"intruder.preload_Pa={p}"])
            for p in (0.0, 7500.0)}


def test_intruder_peak_force_rises_with_the_preload(intruder_runs):
    loose, loaded = intruder_runs[0.0], intruder_runs[7500.0]
    # Fig. 2.8, 2.10: the peak rises with sigma_v (0 -> 7.5 kPa); measured here 4.9 -> 8.2 N
    assert loaded["peak_force_N"] > 1.3 * loose["peak_force_N"] > 0.0
    for s in intruder_runs.values():
        # the residual force cannot fall below the weight the intruder carries (Fig. 2.8)
        assert s["residual_force_N"] >= 0.9 * s["weight_above_intruder_N"] > 0.0
        assert s["peak_force_N"] > s["residual_force_N"]
        assert 0.0 < s["peak_at_m"] < 0.015
        assert abs(s["mass_balance_error"]) < 5e-3
        # what leaks past the piston is removed below the base and booked, a trace of it
        assert 0.0 <= s["leaked_kg"] < 1e-2 * s["charge_kg"]
        u = np.asarray(s["force_curve"])[:, 0]
        assert u[0] == pytest.approx(0.0, abs=1e-4) and u[-1] == pytest.approx(0.015, abs=1e-3)
        text = "\n".join(experiment_class(s["kind"]).summary_lines(s))
        assert f"peak force {s['peak_force_N']:.1f} N" in text


@pytest.fixture(scope="module")
def ramp_gentle(tmp_path_factory):
    return _run(tmp_path_factory.mktemp("ramp"), "t29.5", "inclined_plane.toml",
                RAMP + ["ramp.angle_deg=29.5"])


def test_ramp_flow_stops_and_leaves_a_layer_thinner_than_the_flow(ramp_gentle):
    s = ramp_gentle
    assert s["stop_reason"] == "stopped", s["stop_reason"]
    assert 0.0 < s["h_stop_m"] < s["h_std_m"]
    assert s["h_std_over_h_stop"] > 1.0
    assert s["v_top_m_s"] > 0.0 and s["v_runout_m_s"] > 0.0
    assert s["froude"] == pytest.approx(s["v_top_m_s"] / np.sqrt(9.81 * s["h_std_m"]))
    assert s["flow_kind"] in ("attenuating", "plane")
    assert len(s["h_stop_profile_m"]) == 6
    # the deposit thins down the ramp, so its surface is steeper than the ramp (omega, sec.
    # 5.3.4), and no steeper than the model's peak friction lets a slope stand
    for key in ("omega_deg", "omega_downhill_half_deg"):
        assert 29.5 < s[key] < 50.0, (key, s[key])
    assert abs(s["mass_balance_error"]) < 5e-3
    text = "\n".join(experiment_class(s["kind"]).summary_lines(s))
    assert f"h_stop {1e3 * s['h_stop_m']:.0f} mm" in text


def test_stopping_thickness_falls_as_the_ramp_steepens(ramp_gentle, tmp_path):
    # measured over the six layers (Fig. 5.5a's profiles): a mean of 59 mm at 29.5 deg, 16 mm
    # at 34 deg (4 cm cells). At the middle alone the 34 deg deposit, thinner than a cell, is
    # a draw: 16 mm, and 0 where the layer came apart there into two bodies (they are kept
    # since the remesh no longer drops the smaller). A remesh that kept the mass by one global
    # factor crashed at 34 deg, a cell compacted to a negative void ratio.
    steep = _run(tmp_path, "t34", "inclined_plane.toml", RAMP + ["ramp.angle_deg=34"])
    assert steep["stop_reason"] == "stopped"
    gentle_mean = np.mean(ramp_gentle["h_stop_profile_m"])
    steep_mean = np.mean(steep["h_stop_profile_m"])
    assert 0.0 < steep_mean < 0.5 * gentle_mean
    assert abs(steep["mass_balance_error"]) < 5e-3


def test_side_walls_hold_material_on_the_ramp_and_slow_its_front(ramp_gentle, tmp_path):
    # the 3-D rig's side walls as a Coulomb body force on -sigma_zz (SideWalls): at 4 cm cells
    # 30 deg walls 0.15 m apart kept 2.6 kg/m from leaving the ramp's end against 7.7 without
    # them, and the front took 1.38 s against 0.99 s to reach it
    walled = _run(tmp_path, "walled", "inclined_plane.toml",
                  RAMP + ["ramp.angle_deg=29.5", "ramp.side_wall_friction_deg=30",
                          "ramp.side_wall_spacing=0.15"])
    free = ramp_gentle
    assert walled["stop_reason"] == "stopped"
    assert 0.0 < walled["left_ramp_kg_per_m"] < 0.6 * free["left_ramp_kg_per_m"]
    assert walled["v_runout_m_s"] < 0.85 * free["v_runout_m_s"]
    assert walled["charge_kg_per_m"] == pytest.approx(free["charge_kg_per_m"])
    assert abs(walled["mass_balance_error"]) < 5e-3


#: DP-mu(I) as the DP sweep runs it: a deposit that has stopped rings at 8-9 mm/s rms
DP = ["material.model=dp_mu_i", "material.params=pine-dp-mu-i", "ramp.initial_density=242",
      "ramp.flow_stop_speed=0.01"]


def test_dp_mu_i_ramp_flow_stops_and_keeps_its_material_together(tmp_path):
    # DP-mu(I) (Table 5.2) at 29.5 deg: the flow stops with a deposit on the ramp thinner than
    # the flow over it, and the material stays a continuum. Before the tension cut-off and the
    # out-of-contact rule of constitutive.dp_mu_i, 16.0 of 33.2 kg/m spread past a third of the
    # charging density and were removed as dilute; now 1.8 (measured; G-B on the same runs:
    # 0.7-3.6). The thicknesses are compared over the ramp's six layers: at 4 cm cells the
    # middle's alone is a draw (charges 0.1 % apart: h_std / h_stop = 56/73, 80/58, 69/67 mm;
    # over the layers 86/51, 84/60, 76/60 mm)
    s = _run(tmp_path, "dp29.5", "inclined_plane.toml", RAMP + DP + ["ramp.angle_deg=29.5"])
    assert s["stop_reason"] == "stopped", s["stop_reason"]
    assert s["h_stop_m"] > 0.0
    assert 0.0 < np.mean(s["h_stop_profile_m"]) < 0.85 * np.mean(s["h_std_profile_m"])
    assert s["dilute_removed_kg_per_m"] < 0.1 * s["charge_kg_per_m"]
    assert abs(s["mass_balance_error"]) < 5e-3


def test_flows_of_a_loose_charge_keep_to_the_densest_state_and_remesh_cell_by_cell():
    ramp = experiment(config.load(DEMOS / "inclined_plane.toml"))
    shear = experiment(config.load(DEMOS / "intruder.toml"))
    hopper = experiment(config.load(DEMOS / "pilot_hopper.toml"))
    assert ramp.e0 > ramp.material.model.params.e_d0
    assert ramp.material.model.densest_limit and ramp.remesh_local_mass
    assert shear.remesh_local_mass and shear.material.model.densest_limit
    # one set of numerics for every rig: the pilot hopper's loose charge too
    assert hopper.e0 > hopper.material.model.params.e_d0
    assert hopper.material.model.densest_limit and hopper.remesh_local_mass
    # and DP-mu(I)'s, with the densest line of the same pine (constitutive.dp_mu_i)
    dp = experiment(config.load(DEMOS / "inclined_plane.toml", overrides=DP))
    assert dp.e0 > dp.material.model.params.e_d0 and dp.material.model.densest_limit
    dense = experiment(config.load(DEMOS / "pilot_hopper.toml",
                                   overrides=["hopper.initial_density=300.0"]))
    assert dense.e0 < dense.material.model.params.e_d0  # below the densest state: no limit
    assert dense.remesh_local_mass and not dense.material.model.densest_limit


def test_pore_air_refuses_a_sped_up_intruder():
    """The sped-up intrusion is valid for the rate-independent skeleton only: the air's drag
    scales with the speed, so with pore air the speed must be the test's 10 mm/min."""
    with pytest.raises(ScenarioError, match="intruder.intruder_speed"):
        experiment(config.load(DEMOS / "intruder.toml", ["material.pore_air=true"]))
    slow = experiment(config.load(DEMOS / "intruder.toml", [
        "material.pore_air=true", f"intruder.intruder_speed={0.01 / 60.0!r}"]))
    assert slow.pore_air is not None


def test_surface_angle_of_a_deposit_from_its_nodes():
    """omega (sec. 5.3.4) from the deposit's upper envelope: a layer thinning at dh/ds = -k
    on a ramp at theta has a surface at theta + atan(k) from the horizontal; close to the
    ramp's end the fit sees only the last fifth of the deposit; remnants have no surface."""
    import math

    from biomassfe.scenarios.ramp import END_SPAN, deposit_surface_angle

    L, cell, th = 1.22, 0.02, 30.0

    def nodes(thick):
        s = np.repeat(np.arange(0.0, L + 1e-9, cell / 2), 5)
        n = np.tile(np.linspace(0.0, 1.0, 5), len(s) // 5) * thick(s)
        return s, n

    s, n = nodes(lambda s: 0.10 - 0.06 * s)
    want = th + math.degrees(math.atan(0.06))
    for span in (END_SPAN * L, None):
        assert deposit_surface_angle(s, n, th, L, cell, span) == pytest.approx(want, abs=0.05)
    # the same layer falling off faster over its last 0.2 m
    s, n = nodes(lambda s: np.where(s < 1.0, 0.10 - 0.06 * s, 0.04 - 0.15 * (s - 1.0)))
    end = deposit_surface_angle(s, n, th, L, cell, END_SPAN * L)
    half = deposit_surface_angle(s, n, th, L, cell, None)
    assert th + math.degrees(math.atan(0.06)) + 1.0 < end < th + math.degrees(math.atan(0.15))
    assert half < end
    # a bare ramp, and a few lumps on one that ran nearly clear
    assert deposit_surface_angle(s, 0.0 * n, th, L, cell, None) is None
    s, n = nodes(lambda s: np.where((np.abs(s - 0.3) < 0.03) | (np.abs(s - 1.1) < 0.02),
                                    0.03, 0.001))
    assert deposit_surface_angle(s, n, th, L, cell, END_SPAN * L) is None
    assert deposit_surface_angle(s, n, th, L, cell, None) is None
