"""TriMesh helpers on hand-made triangles whose answers are known exactly."""

from __future__ import annotations

import math

import numpy as np
import pytest

from meshes import GeometryError, TriMesh, Wall

EQUI = np.array([[0.0, 0.0], [1.0, 0.0], [0.5, math.sqrt(3) / 2]])


def _one(points, axisymmetric=False):
    return TriMesh(
        points=points, cells=[[0, 1, 2]], cell_tags=[1], facets=[[0, 1]], facet_tags=[11],
        names={"material": 1, "free_surface": 11}, axisymmetric=axisymmetric,
    )


def test_quality_measures():
    equi = _one(EQUI)
    assert equi.quality()[0] == pytest.approx(60.0)
    assert equi.quality("radius_ratio")[0] == pytest.approx(1.0)
    right = _one(np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]))
    assert right.quality()[0] == pytest.approx(45.0)
    # 2 r_in / r_circ for the right isosceles triangle: 2 (1 - 1/sqrt2) / (sqrt2 / 2).
    assert right.quality("radius_ratio")[0] == pytest.approx(
        2 * (1 - 1 / math.sqrt(2)) * math.sqrt(2)
    )
    with pytest.raises(GeometryError):
        right.quality("aspect")


def test_area_volume_and_lengths():
    m = _one(np.array([[1.0, 0.0], [2.0, 0.0], [1.0, 1.0]]), axisymmetric=True)
    assert m.area() == pytest.approx(0.5)
    # Pappus: 2 pi r_centroid A with r_centroid = 4/3.
    assert m.volume() == pytest.approx(2 * math.pi * 4 / 3 * 0.5)
    assert m.facet_length("free_surface") == pytest.approx(1.0)
    assert sorted(m.edge_lengths()) == pytest.approx([1.0, 1.0, math.sqrt(2)])
    with pytest.raises(KeyError, match="known"):
        m.tag("outlet")


def test_wall_geometry():
    w = Wall((0.0, 0.0), (0.0, 2.0))
    p0, p1 = w
    assert (p0, p1) == ((0.0, 0.0), (0.0, 2.0))
    assert w.length == 2.0 and w.tangent == (0.0, 1.0) and w.normal == (-1.0, 0.0)


@pytest.mark.parametrize(
    ("kwargs", "argument"),
    [
        (dict(points=np.zeros((3, 3))), "points"),
        (dict(cells=[[0, 1, 5]]), "cells"),
        (dict(cell_tags=[1, 1]), "cell_tags"),
        (dict(facet_tags=[]), "facet_tags"),
    ],
)
def test_validation(kwargs, argument):
    base = dict(
        points=EQUI,
        cells=[[0, 1, 2]],
        cell_tags=[1],
        facets=[[0, 1]],
        facet_tags=[11],
        names={"material": 1},
    )
    base.update(kwargs)
    with pytest.raises(GeometryError) as err:
        TriMesh(**base)
    assert err.value.argument == argument
