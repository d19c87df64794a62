"""Verification 4: the axisymmetric FE oedometer equals the single-element lab (hypoplastic).

A cylinder of loose as-ground pine (thesis Table 2.3, ``e0 = 1.2`` from an isotropic 10 Pa) is
compressed by a rigid lid at a constant nominal strain rate inside a frictionless ring; the
field stays homogeneous, so every cell follows the same path as one material point of
``biomassfe.lab`` driven by the same program (``radial strain zero, axial strain at 1/s``).
Tolerance: 1 % on the axial stress (lid force over the lid area) once it exceeds
20 times the initial pressure (the first millisecond carries the start-up wave), and on the
final radial stress and void ratio.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import constitutive
import meshes
from biomassfe.lab import output, program
from biomassfe.solver import Fix, Solver, SolverOptions, Stage

RADIUS, HEIGHT = 0.05, 0.02
E0, P0 = 1.2, 10.0
RATE, STRAIN = 1.0, 0.25  # 1/s, nominal
RAMP = 0.03  # s, lid start-up (a smooth start keeps the start-up wave small)


def lid_velocity(t):
    return -RATE * HEIGHT * min(t / RAMP, 1.0)


def lab_oedometer(model):
    stage = program.make_stage(STRAIN / RATE, rows=100, substeps=20,
                               xx=program.strain(rate=-RATE))
    prog = program.Program(test="oedometer", stages=(stage,), e0=E0, p0=P0,
                           control="axial_strain; radial_strain zero")
    return output.run_program(model, prog)


def test_fe_oedometer_matches_the_element_lab():
    model = constitutive.get("hypoplastic", "pine-as-ground")
    mesh = meshes.oedometer(RADIUS, HEIGHT, 0.005)
    assert mesh.axisymmetric
    s = Solver(mesh, model, void_ratio=E0, stress=-P0 * np.eye(3),
               fixes=[Fix(tags=("axis",), x=0.0, name="axis"),
                      Fix(tags=("wall",), x=0.0, name="ring"),
                      Fix(tags=("base",), y=0.0, name="base"),
                      Fix(tags=("lid",), y=lid_velocity, name="lid")],
               options=SolverOptions(record_every=1))
    lid = s.dmesh.nodes_tagged("lid")
    strain, stress = [], []
    for _ in s.steps(Stage(name="load", duration=STRAIN / RATE + RAMP / 2)):
        if s.step % 10 == 0:
            strain.append((HEIGHT - s.x[lid, 1].mean()) / HEIGHT)
            stress.append(s.reactions["lid"][1] / (math.pi * RADIUS**2))  # force on the lid
    strain, stress = np.array(strain), np.array(stress)
    rec = lab_oedometer(model)
    lab_strain = np.asarray(rec.columns["axial_strain"])
    lab_stress = np.interp(strain, lab_strain, np.asarray(rec.columns["axial_stress_Pa"]))
    loaded = lab_stress > 20 * P0
    assert loaded.sum() > 100
    np.testing.assert_allclose(stress[loaded], lab_stress[loaded], rtol=0.01)
    assert -s.state.stress[:, 0, 0] == pytest.approx(rec.columns["radial_stress_Pa"][-1],
                                                     rel=0.01)
    assert s.state.void_ratio == pytest.approx(rec.columns["void_ratio"][-1], rel=0.01)
