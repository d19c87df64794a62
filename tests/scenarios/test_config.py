"""Scenario files: every key validated, errors name file, key, value and range; --set works
like a key of the file; the resolved scenario written back loads to the same scenario."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from biomassfe.scenarios import config
from biomassfe.scenarios.config import ScenarioError
from biomassfe.scenarios.material import resolve_material

DEMOS = Path(__file__).resolve().parents[2] / "demos" / "scenarios"
SCENARIOS = sorted(p for p in DEMOS.glob("*.toml") if not p.name.startswith("sweep_"))


def _write(tmp_path: Path, text: str, name: str = "s.toml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


@pytest.mark.parametrize("path", SCENARIOS, ids=lambda p: p.name)
def test_every_shipped_scenario_is_valid_and_round_trips(path):
    sc = config.load(path)
    again = config.from_dict(__import__("tomllib").loads(config.dump(sc)), source=str(path),
                             name=sc.name)
    assert again.to_dict() == sc.to_dict()
    resolve_material(sc)  # the parameter set and overrides exist


@pytest.mark.parametrize("path", sorted(DEMOS.glob("sweep_*.toml")), ids=lambda p: p.name)
def test_every_shipped_sweep_is_valid_and_charts_what_its_cases_report(path):
    from biomassfe.scenarios.sweep import TABLE_FIELDS, load

    sw = load(path)  # validates every case
    assert sw.cases
    for ch in sw.charts:
        for key in (ch.get("x"), ch.get("y")):
            if key is not None and "." not in key:  # a summary number, not a scenario key
                assert key in TABLE_FIELDS, (path.name, key)


def test_unknown_key_names_file_key_and_the_allowed_keys(tmp_path):
    p = _write(tmp_path, "[hopper]\noutlet_widht = 0.04\n")
    with pytest.raises(ScenarioError) as exc:
        config.load(p)
    msg = str(exc.value)
    assert str(p) in msg and "hopper.outlet_widht" in msg and "outlet_width" in msg


@pytest.mark.parametrize("text, key, allowed", [
    ("[hopper]\nhalf_angle_deg = 95.0\n", "hopper.half_angle_deg", "(0, 90] deg"),
    ("[hopper]\noutlet_width = -0.01\n", "hopper.outlet_width", "(0, inf) m"),
    ("[hopper]\noutlet_width = 0.7\n", "hopper.outlet_width", "less than hopper.bin_width"),
    ("[hopper]\nwall_friction_deg = true\n", "hopper.wall_friction_deg", "[0, 90) deg"),
    ("[hopper]\nwall_contact = \"glue\"\n", "hopper.wall_contact", "'coulomb', 'no_slip'"),
    ("[hopper]\n[run]\nremesh_check_every = 2.5\n", "run.remesh_check_every", "an integer"),
    ("[hopper]\nfill_height = 0.5\nfill_mass = 20.0\n", "hopper.fill_mass", "fill_height"),
    ("[hopper]\ninitial_density = 200.0\ninitial_packing = 0.5\n", "hopper.initial_packing",
     "initial_density"),
    ("[hopper]\n[hoper]\n", "hoper", "the tables [material]"),
    ("[material]\n", "geometry", "exactly one of"),
    ("[hopper]\n[output]\nrender_times = [1.0, -2.0]\n", "output.render_times",
     "a list of numbers"),
    ("[material]\ntensile_strength = -5.0\n[hopper]\n", "material.tensile_strength",
     "[0, 100000) Pa"),
])
def test_bad_values_are_refused_with_key_and_range(tmp_path, text, key, allowed):
    p = _write(tmp_path, text)
    with pytest.raises(ScenarioError) as exc:
        config.load(p)
    assert exc.value.key == key
    assert allowed in str(exc.value)
    assert str(p) in str(exc.value)


def test_set_overrides_like_a_key_and_is_validated(tmp_path):
    p = _write(tmp_path, "[hopper]\noutlet_width = 0.06\n")
    sc = config.load(p, ["hopper.outlet_width=0.04", "material.integrator=euler",
                         "run.stop_on_arching=false"])
    assert sc.geometry.outlet_width == 0.04
    assert sc.get("material.integrator") == "euler"
    assert sc.run.stop_on_arching is False
    with pytest.raises(ScenarioError) as exc:
        config.load(p, ["hopper.outlet_width=0.9"])
    assert exc.value.key == "hopper.outlet_width"
    for bad in ("hopper.outlet_width", "nosuch.key=1", "outlet_width=1"):
        with pytest.raises(ScenarioError):
            config.load(p, [bad])


def test_file_problems_are_named(tmp_path):
    with pytest.raises(ScenarioError, match="an existing scenario file"):
        config.load(tmp_path / "missing.toml")
    with pytest.raises(ScenarioError, match="not a folder"):
        config.load(tmp_path)
    with pytest.raises(ScenarioError, match="valid TOML"):
        config.load(_write(tmp_path, "[hopper\n"))
    bad = tmp_path / "bin.toml"
    bad.write_bytes(b"[hopper]\nname = \"\xff\"\n")
    with pytest.raises(ScenarioError, match="UTF-8"):
        config.load(bad)
    big = tmp_path / "big.toml"
    big.write_bytes(b"#" * (config.MAX_FILE_BYTES + 1))
    with pytest.raises(ScenarioError, match="at most"):
        config.load(big)
    bom = tmp_path / "bom.toml"
    bom.write_bytes(b"\xef\xbb\xbf[hopper]\noutlet_width = 0.05\n")
    assert config.load(bom).geometry.outlet_width == 0.05


def test_material_errors_name_the_key(tmp_path):
    cases = [
        ("[material]\nmodel = \"hypoplasticc\"\n[hopper]\n", "material.model"),
        ("[material]\nparams = \"no-such-set\"\n[hopper]\n", "material.params"),
        ("[material]\nphi_cc = 40.0\n[hopper]\n", "material.phi_cc"),
        ("[material]\nphi_c = 140.0\n[hopper]\n", "material.phi_c"),
        ("[material]\nmodel = \"mohr_coulomb\"\nparams = \"pine-as-ground\"\n[hopper]\n",
         "material.params"),
    ]
    for text, key in cases:
        with pytest.raises(ScenarioError) as exc:
            resolve_material(config.load(_write(tmp_path, text)))
        assert exc.value.key == key, text


def test_a_tensile_strength_runs_the_model_on_the_shifted_stress(tmp_path):
    """``material.tensile_strength`` wraps the set's model in the cohesion extension: the
    skeleton carries the stress shifted by c_t into compression, so a stress-free point is a
    skeleton at the isotropic pressure c_t, and it stiffens by exactly the base model's
    stiffness there; zero leaves the thesis's model itself."""
    from constitutive.base import State

    plain = resolve_material(config.load(_write(tmp_path, "[hopper]\n")))
    assert not hasattr(plain.model, "extra") and "c_t" not in plain.parameters()
    mat = resolve_material(config.load(_write(tmp_path, "[hopper]\n"),
                                       ["material.tensile_strength=20.0"]))
    assert mat.model.extra == {"c_t": 20.0} and mat.parameters()["c_t"] == 20.0
    assert mat.model.params == plain.model.params  # particle density, e_d0 ... as the set's
    free = mat.model.initial_state(1, np.zeros((3, 3)), 0.9)
    shifted = plain.model.initial_state(1, -20.0 * np.eye(3), 0.9)
    assert mat.model.wave_speed(free) == pytest.approx(plain.model.wave_speed(shifted))
    assert plain.model.wave_speed(State(stress=np.zeros((1, 3, 3)),
                                        void_ratio=np.array([0.9]),
                                        **{k: v for k, v in free.fields.items()
                                           if k not in ("stress", "void_ratio")})) < \
        mat.model.wave_speed(free)


@pytest.mark.parametrize("sets", [[], ["material.model=dp_mu_i", "material.params=pine-dp-mu-i",
                                         "ramp.initial_density=242"]])
def test_a_tensile_strength_keeps_the_densest_limit_of_a_loose_charge(tmp_path, sets):
    """A flow of a charge looser than e_d0 switches the model's densest-state limit on; the
    cohesion extension wrapping the model must pass the switch to the base (a run with a
    strength once compacted points to e = 0.06 under tens of pascals without it)."""
    from biomassfe.scenarios.ramp import RampFlow

    for c_t in (0.0, 4.0):
        sc = config.load(DEMOS / "inclined_plane.toml",
                         sets + [f"material.tensile_strength={c_t!r}", "ramp.cell_size=0.08"])
        model = RampFlow(sc).material.model
        base = getattr(model, "base", model)
        assert base.densest_limit is True and model.densest_limit is True, (sets, c_t)


def test_params_from_a_fitted_file_relative_to_the_scenario(tmp_path):
    (tmp_path / "fit").mkdir()
    (tmp_path / "fit" / "fitted.toml").write_text(
        "[[set]]\nname = \"my-pine\"\nmodel = \"hypoplastic\"\nsource = \"calibrated here\"\n"
        "[set.parameters]\nphi_c = 44.0\nh_s_kPa = 150.0\nparticle_density = 430.0\n")
    p = _write(tmp_path, "[material]\nparams = \"fit/fitted.toml\"\n[hopper]\n")
    mat = resolve_material(config.load(p))
    assert mat.set_name == "my-pine"
    assert mat.model.params.phi_c == 44.0 and mat.model.params.h_s == 150e3
    assert mat.friction_deg == 44.0


def test_charging_density_checks(tmp_path):
    from biomassfe.scenarios.hopper import HopperDischarge

    p = _write(tmp_path, "[hopper]\ninitial_density = 500.0\n")
    with pytest.raises(ScenarioError) as exc:
        HopperDischarge(config.load(p))
    assert exc.value.key == "hopper.initial_density" and "430" in str(exc.value)
    p = _write(tmp_path, "[hopper]\ninitial_void_ratio = 1.6\n")
    with pytest.raises(ScenarioError, match="loosest packing") as exc:
        HopperDischarge(config.load(p))
    # the default packing xi = 0.5 of pine-as-ground: e = (0.50 + 1.06) / 2
    exp = HopperDischarge(config.load(_write(tmp_path, "[hopper]\n")))
    assert exp.e0 == pytest.approx(0.78)
    assert exp.rho0 == pytest.approx(430.0 / 1.78)


def test_geometry_errors_name_the_scenario_key(tmp_path):
    from biomassfe.scenarios.hopper import HopperDischarge

    p = _write(tmp_path, "[hopper]\nfill_height = 5.0\n")
    with pytest.raises(ScenarioError) as exc:
        HopperDischarge(config.load(p))
    assert exc.value.key == "hopper.fill_height" and "bin_top" in str(exc.value)


def test_reference_lists_every_key():
    text = config.reference()
    for table, cls in config.TABLES.items():
        assert f"[{table}]" in text
        for f in __import__("dataclasses").fields(cls):
            if not f.metadata.get("internal"):
                assert f"`{f.name}`" in text


def test_the_docs_list_every_key_as_the_code_declares_it():
    docs = (DEMOS.parents[1] / "docs" / "scenarios.md").read_text()
    assert config.reference() in docs, "regenerate the key tables of docs/scenarios.md"
