"""The inclined plane and the axial intruder shear test: their scenario keys and the steady
part of a ramp's velocity record. (Reduced runs asserting their physics trends are not here
yet: these two experiments are not validated against the thesis.)"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from biomassfe.scenarios import config
from biomassfe.scenarios.config import ScenarioError
from biomassfe.scenarios.ramp import plateau
from biomassfe.scenarios.runner import experiment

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
