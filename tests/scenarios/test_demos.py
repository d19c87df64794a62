"""The shipped demos import headless and run reduced (coarse mesh, short discharge)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
COARSE = ["hopper.cell_size=0.03", "hopper.fill_height=0.45", "run.settle_time=0.5",
          "run.settle_speed=0.005", "run.discharge_time=0.4", "run.fields_every=0.2"]


def _module(name):
    spec = importlib.util.spec_from_file_location(name, ROOT / "demos" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_make_demo_runs_the_pilot_hopper_and_prints_eq_4_5(tmp_path):
    from biomassfe.scenarios import render

    demo = _module("hopper_discharge")
    s = demo.discharge(tmp_path / "pilot", COARSE, progress=False)
    text = demo.table(s)
    assert "Eq. 4.5" in text and f"{s['q_m_kg_s']:.2f}" in text and "2.99" in text
    assert s["q_m_kg_s"] > 0 and not s["arching"]
    assert (tmp_path / "pilot" / "plots" / "discharge.png").is_file()
    ok, why = render.available()
    if not ok:
        pytest.skip(f"pyvista cannot render here: {why}")
    pics = sorted(p.name for p in (tmp_path / "pilot" / "pictures").iterdir())
    assert "discharge.gif" in pics and any(p.startswith("velocity_") for p in pics)
    assert any(p.startswith("density_") for p in pics)


def test_studies_script_knows_its_studies_and_refuses_unknown_ones(tmp_path, capsys):
    studies = _module("hopper_studies")
    for name, (_kind, file, *_) in studies.STUDIES.items():
        assert (ROOT / "demos" / "scenarios" / file).is_file(), name
    assert studies.main(["--out", str(tmp_path), "--only", "nosuch"]) == 2
