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


def test_report_fits_w_cr_against_the_strength_only_on_resolved_cells():
    """W_cr against c_t (docs/hopper.md, section 4b): the line through the searches on cells
    no larger than their cohesive length gives the strength of the thesis's 20.5 mm; cells
    above that length (a draw there) get no line."""
    from matplotlib.figure import Figure

    report = _module("hopper_report")
    res = {}
    for c_t in (15.0, 19.0, 21.0, 25.0):  # W_cr = 1.2 mm/Pa c_t - 5 mm on 5 mm cells
        res[f"a{c_t:g}"] = {"tensile_strength_Pa": c_t, "outlet_cell_m": 0.005, "mu_deg": 24.4,
                            "w_cr_m": 1e-3 * (1.2 * c_t - 5.0), "tol_m": 3e-4,
                            "w_cr_extrapolated_m": None,
                            "cohesive_length_m": c_t / (241.6 * 9.81)}
        res[f"b{c_t:g}"] = dict(res[f"a{c_t:g}"], outlet_cell_m=0.0075)
    res["mu30"] = dict(res["a25"], mu_deg=30.0, w_cr_m=0.032)
    report._wcr_against_strength(Figure().add_subplot(), res)
    fits = res["wcr_against_c_t"]
    assert list(fits) == ["0.005"]  # 7.5 mm cells exceed 15 Pa's 6.3 mm length
    assert fits["0.005"]["points"] == 4
    assert fits["0.005"]["c_t_for_20.5_mm_Pa"] == pytest.approx(25.5 / 1.2, rel=1e-9)


def test_report_draws_w_cr_against_the_half_angle_only_with_two_angles(tmp_path):
    report = _module("hopper_report")
    one = {"tensile_strength_Pa": 21.0, "outlet_cell_m": 0.005, "mu_deg": 24.4,
           "w_cr_m": 0.0208, "tol_m": 3e-4, "w_cr_extrapolated_m": 0.0193}
    assert report._wcr_against_half_angle(tmp_path, [one]) is None
    coarse = dict(one, mu_deg=30.0, outlet_cell_m=0.0075)  # other cells: not in the series
    assert report._wcr_against_half_angle(tmp_path, [one, coarse]) is None
    fig = report._wcr_against_half_angle(tmp_path, [one, dict(one, mu_deg=30.0)])
    (ax,) = fig.axes
    labels = ax.get_legend_handles_labels()[1]
    assert "c_t = 21 Pa, 5 mm outlet cells (dichotomy)" in labels
    assert "thesis, 24.4 deg (Fig. 3.4)" in labels
