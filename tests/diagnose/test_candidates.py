"""The candidate mechanisms as fittable parameters (biomassfe.diagnose.candidates)."""

from __future__ import annotations

import pytest

from biomassfe.diagnose.candidates import MAX_FREE, forms, parameters, screening_grid
from constitutive.extensions import MECHANISMS, declared, mechanism_parameters


@pytest.mark.parametrize("name", [m for m in MECHANISMS if m != "wall_friction"])
def test_free_parameters_lie_in_the_declared_bounds(name):
    free, off, default = parameters(name)
    spec = mechanism_parameters(name)
    named = declared(name).free
    limit = len(named) if named is not None else MAX_FREE
    assert 1 <= len(free) <= limit
    # the mechanism's strength comes first and can be switched off
    assert free[0].name in off
    for p in free:
        d = spec[p.name]
        assert d["fit"]
        assert d["lo"] is None or p.lo >= d["lo"]
        assert d["hi"] is None or p.hi <= d["hi"]
        assert p.lo < p.hi
        if p.log:
            assert p.lo > 0
    for field, d in spec.items():
        if d["default"] is not None:
            assert default[field] == pytest.approx(d["default"])


def test_transition_sharpness_is_fitted_and_creep_has_two_directions():
    # chi shapes the stiffness decay after a reversal; the creep direction (radial stress in
    # an oedometric hold) is screened as two forms, the better one kept; so are the two laws
    # of the stiffness after a reversal, the degradation curve without chi
    assert [p.name for p in parameters("small_strain_stiffness")[0]] == ["m_R", "R", "chi"]
    igs, curve = forms("small_strain_stiffness")
    assert (igs.fixed, curve.fixed) == ({"law": 0.0}, {"law": 1.0})
    assert [p.name for p in parameters("small_strain_stiffness", igs)[0]] == ["m_R", "R", "chi"]
    assert [p.name for p in parameters("small_strain_stiffness", curve)[0]] == ["m_R", "R"]
    assert [p.name for p in parameters("creep")[0]] == ["C_alpha", "t_ref"]
    assert [f.fixed["omega"] for f in forms("creep")] == [0.0, 1.0]
    assert [(f.label, dict(f.fixed)) for f in forms("cohesion")] == [("", {})]
    assert [p.name for p in parameters("rate_dependence")[0]] == ["dphi", "I_0"]  # d measured


def test_screening_grid_sizes_and_default_shape_starts():
    # strength at 4 levels x (2 levels of the others: full factorial for one more, diagonal
    # beyond); with three parameters the further ones also start at their declared defaults
    for name, n in (("cohesion", 4), ("rate_dependence", 8), ("small_strain_stiffness", 8)):
        grid = screening_grid(parameters(name)[0])
        assert len(grid) == n
        assert len({tuple(sorted(g.items())) for g in grid}) == n
    free, _, default = parameters("small_strain_stiffness")
    grid = screening_grid(free, defaults=default)
    assert len(grid) == 12
    at_default = [g for g in grid if g["chi"] == pytest.approx(6.0)]
    assert len(at_default) == 4 and all(g["R"] == pytest.approx(1e-4) for g in at_default)
    assert len(screening_grid(parameters("rate_dependence")[0],
                              defaults=parameters("rate_dependence")[2])) == 8


def test_the_diagnosis_reads_every_mechanism_from_its_declaration():
    # verdicts, signature hints and benchmark strengths come from constitutive.extensions'
    # REGISTRY; every parameter a declaration names is one of the mechanism's
    from biomassfe.diagnose.pipeline import VERDICTS
    from biomassfe.diagnose.signatures import hint_for
    from biomassfe.diagnose.synthetic import STRENGTHS
    from constitutive.extensions import REGISTRY

    assert VERDICTS == ("none", *MECHANISMS, "unexplained")
    for m in REGISTRY:
        spec = mechanism_parameters(m.name)
        assert all(hint_for(f) == m.name for f in m.hints)
        assert STRENGTHS.get(m.name, {}) == dict(m.strengths)
        assert set(m.strengths) <= set(spec) and set(m.free or ()) <= set(spec)
        for f in m.forms:
            assert set(f.fixed) <= set(spec) and set(f.free or ()) <= set(spec)
    assert hint_for("late peak") is None and hint_for("stiff unloading") is None
