"""Verification 7: an elastic block on a frictional plane (Coulomb wall contact).

Gravity is tilted by theta against a horizontal rigid floor with friction angle phi_w. The
block slides only when ``tan(theta) > tan(phi_w)``, and then its centre of mass accelerates at
``g (sin(theta) - cos(theta) tan(phi_w))``. Source: rigid-body statics/dynamics; tolerance 2 %
on the acceleration fitted to the centre-of-mass path; a block that must stick
moves less than 1 mm in 0.5 s (elastic deformation only).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import constitutive
from biomassfe.solver import RigidWall, Solver, Stage
from meshes import Wall

G = 9.81
SIDE = 0.1
RHO = 1000.0  # linear-elastic-verification with e0 = 1


def _geostatic(theta):
    def stress(c):
        s = np.zeros((len(c), 3, 3))
        s[:, 1, 1] = -RHO * G * math.cos(theta) * (SIDE - c[:, 1])
        s[:, 0, 0] = s[:, 2, 2] = 0.3 / 0.7 * s[:, 1, 1]
        return s

    return stress


def _slide(make_rectangle, theta_deg, phi_deg, duration=0.5, stress=None, side_walls=None):
    mesh = make_rectangle(SIDE, SIDE, 0.02)
    model = constitutive.get("linear_elastic", "linear-elastic-verification")
    th = math.radians(theta_deg)
    s = Solver(mesh, model, void_ratio=1.0, stress=(stress or _geostatic)(th),
               gravity=(G * math.sin(th), -G * math.cos(th)),
               walls=[RigidWall(segment=Wall((-10.0, 0.0), (10.0, 0.0)), name="floor",
                                friction_deg=phi_deg)],
               side_walls=side_walls)
    ts, xs = [], []
    for _ in s.steps(Stage(name="slide", duration=duration)):
        ts.append(s.t)
        xs.append(np.sum(s.mass * s.x[:, 0]) / s.mass.sum())
    return np.array(ts), np.array(xs)


@pytest.mark.parametrize("theta_deg, phi_deg", [(30.0, 20.0), (40.0, 20.0), (30.0, 0.0)])
def test_block_slides_with_coulomb_acceleration(make_rectangle, theta_deg, phi_deg):
    ts, xs = _slide(make_rectangle, theta_deg, phi_deg)
    th, ph = math.radians(theta_deg), math.radians(phi_deg)
    expected = G * (math.sin(th) - math.cos(th) * math.tan(ph))
    late = ts > 0.1
    a = 2.0 * np.polyfit(ts[late], xs[late], 2)[0]
    assert a == pytest.approx(expected, rel=0.02)


@pytest.mark.parametrize("theta_deg, phi_deg", [(15.0, 20.0), (19.0, 20.0)])
def test_block_sticks_below_the_friction_angle(make_rectangle, theta_deg, phi_deg):
    ts, xs = _slide(make_rectangle, theta_deg, phi_deg)
    assert abs(xs[-1] - xs[0]) < 1e-3
    late = ts > 0.25
    assert abs(np.polyfit(ts[late], xs[late], 1)[0]) < 1e-3  # no creeping drift


# The side plates of a plane-strain slice (SideWalls): each plate carries -sigma_zz and resists
# the in-plane motion with tan(phi_s) (-sigma_zz), a body force 2 tan(phi_s) (-sigma_zz) / B
# per unit volume for plates B apart. A block with free sides carries sigma_xx = 0 and, in
# plane strain, sigma_zz = nu sigma_yy = nu rho g cos(theta) (y - SIDE), which do not change
# while it slides rigidly; on a frictionless floor its centre of mass therefore accelerates at
# g sin(theta) - tan(phi_s) nu g cos(theta) SIDE / B.
NU = 0.3  # linear-elastic-verification


def _free_sides(theta):
    def stress(c):
        s = np.zeros((len(c), 3, 3))
        s[:, 1, 1] = -RHO * G * math.cos(theta) * (SIDE - c[:, 1])
        s[:, 2, 2] = NU * s[:, 1, 1]
        return s

    return stress


def _side_slide(make_rectangle, theta_deg, side_deg, spacing, duration=0.5):
    """The block on a frictionless floor between side plates."""
    from biomassfe.solver.walls import SideWalls

    return _slide(make_rectangle, theta_deg, 0.0, duration, stress=_free_sides,
                  side_walls=SideWalls(side_deg, spacing))


@pytest.mark.parametrize("side_deg, spacing", [(20.0, 0.1), (30.0, 0.2)])
def test_side_plates_slow_a_sliding_block_by_their_coulomb_force(make_rectangle, side_deg,
                                                                 spacing):
    th = math.radians(30.0)
    ts, xs = _side_slide(make_rectangle, 30.0, side_deg, spacing)
    drag = math.tan(math.radians(side_deg)) * NU * G * math.cos(th) * SIDE / spacing
    late = ts > 0.1
    a = 2.0 * np.polyfit(ts[late], xs[late], 2)[0]
    assert a == pytest.approx(G * math.sin(th) - drag, rel=0.02)
    assert drag > 0.1 * G * math.sin(th)  # the test sees the plates, not the round-off


def test_side_plates_hold_a_block_their_friction_can_carry(make_rectangle):
    # tan(30 deg) nu cos(8 deg) SIDE / B = 0.171 against sin(8 deg) = 0.139: it holds
    ts, xs = _side_slide(make_rectangle, 8.0, 30.0, 0.1)
    assert abs(xs[-1] - xs[0]) < 1e-3
    late = ts > 0.25
    assert abs(np.polyfit(ts[late], xs[late], 1)[0]) < 1e-3
