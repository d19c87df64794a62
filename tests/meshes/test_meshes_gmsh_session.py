"""gmsh handling: re-entrant, leaves the caller's session as it was, also after an error."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from meshes import column, hopper
from meshes._gmsh import _gmsh_initialized, gmsh_session

gmsh = pytest.importorskip("gmsh")
ROOT = Path(__file__).resolve().parents[2]


def _same(a, b) -> bool:
    return all(
        np.array_equal(getattr(a, k), getattr(b, k))
        for k in ("points", "cells", "facets", "facet_tags")
    )


def test_two_generators_in_a_row_and_gmsh_left_finalised():
    a = hopper(30.0, 0.06, h=0.05)
    c = column(0.2, 0.1, 0.02)
    b = hopper(30.0, 0.06, h=0.05)
    assert _same(a, b) and c.n_cells > 0
    assert not _gmsh_initialized(gmsh)


def test_inside_a_callers_gmsh_session():
    outside = hopper(30.0, 0.06, h=0.05)
    gmsh.initialize()
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.model.add("user")
        gmsh.model.geo.addPoint(0.0, 0.0, 0.0)
        gmsh.model.geo.synchronize()
        gmsh.option.setNumber("Mesh.Algorithm", 5)
        gmsh.option.setNumber("General.Verbosity", 3)
        models = gmsh.model.list()

        inside = hopper(30.0, 0.06, h=0.05)
        column(0.2, 0.1, 0.02)

        assert _same(inside, outside)
        assert gmsh.model.getCurrent() == "user"
        assert gmsh.model.list() == models  # our models are gone
        assert gmsh.model.getEntities(0) == [(0, 1)]  # the caller's geometry is untouched
        assert gmsh.option.getNumber("Mesh.Algorithm") == 5
        assert gmsh.option.getNumber("General.Verbosity") == 3
        assert gmsh.option.getNumber("General.Terminal") == 0
    finally:
        gmsh.finalize()


def test_error_in_own_session_finalises_gmsh():
    with pytest.raises(RuntimeError, match="boom"), gmsh_session() as g:
        g.model.geo.addPoint(0.0, 0.0, 0.0)
        raise RuntimeError("boom")
    assert not _gmsh_initialized(gmsh)
    assert hopper(30.0, 0.06, h=0.05).n_cells > 0


def test_error_in_nested_session_restores_the_callers_state():
    gmsh.initialize()
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.model.add("user")
        gmsh.option.setNumber("Mesh.Algorithm", 8)
        models = gmsh.model.list()
        with pytest.raises(RuntimeError, match="boom"), gmsh_session() as g:
            assert g.option.getNumber("Mesh.Algorithm") == 6
            raise RuntimeError("boom")
        assert gmsh.model.getCurrent() == "user"
        assert gmsh.model.list() == models
        assert gmsh.option.getNumber("Mesh.Algorithm") == 8
    finally:
        gmsh.finalize()


def test_importing_meshes_loads_neither_gmsh_nor_dolfinx():
    code = (
        "import sys, meshes\n"
        "assert 'gmsh' not in sys.modules, 'gmsh imported eagerly'\n"
        "meshes.column(0.1, 0.1, 0.05)\n"
        "assert 'dolfinx' not in sys.modules, 'dolfinx imported'\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, cwd=ROOT, timeout=60)


def test_a_surface_gmsh_cannot_mesh_is_an_error_not_the_end_of_the_process():
    """gmsh meshes surfaces inside an OpenMP region, where an exception it throws terminates
    the process (one failed remesh would end a whole sweep). Its errors must come back as a
    Python exception carrying gmsh's message. Run in a child process, so that a regression
    fails this test instead of killing the test session."""
    code = (
        "import numpy as np\n"
        "from meshes._gmsh import MeshingError, mesh_loops\n"
        "outer = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float)\n"
        "hole = np.array([[0.5, 0.5], [1.5, 0.5], [1.5, 0.6], [0.5, 0.6]], float)\n"
        "try:\n"
        "    mesh_loops([outer, hole], [[0, 1]], 0.1)\n"
        "except MeshingError as exc:\n"
        "    print('MeshingError', exc)\n"
    )
    done = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True,
                          text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.startswith("MeshingError Error:"), done.stdout


def test_mesh_polygon_reports_gmsh_failures_as_geometry_errors(monkeypatch):
    """The remesher retries a failed remesh with a cleaned boundary on a GeometryError."""
    import importlib

    from meshes import GeometryError
    from meshes._gmsh import MeshingError

    def fail(*args, **kwargs):
        raise MeshingError("Error: Unable to recover the edge 54 (6/10) on curve 5")

    rm = importlib.import_module("meshes.remesh")  # the package exports a function of that name
    monkeypatch.setattr(rm, "mesh_loops", fail)
    square = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float)
    with pytest.raises(GeometryError, match="Unable to recover the edge"):
        rm.mesh_polygon([square], [np.ones(4, dtype=int)], 0.2)


def test_an_unusable_mesh_from_gmsh_is_a_meshing_error():
    """A zero-area triangle in gmsh's output is a MeshingError, as gmsh's own errors are, so
    that the remesher tries again instead of the run stopping (a DP-mu(I) ramp run ended on a
    bare RuntimeError from it)."""
    from meshes._gmsh import MeshingError, orient_ccw

    points = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [0.0, 1.0]])
    good = np.array([[0, 1, 3]])
    np.testing.assert_array_equal(orient_ccw(points, good), good)
    flipped = orient_ccw(points, good[:, ::-1])  # clockwise in, counter-clockwise out
    a, b, c = points[flipped[0]]
    assert (b - a)[0] * (c - a)[1] - (b - a)[1] * (c - a)[0] > 0.0
    with pytest.raises(MeshingError, match="degenerate"):
        orient_ccw(points, np.array([[0, 1, 3], [0, 1, 2]]))


def test_the_generators_give_gmsh_nothing_it_reports_as_an_error():
    """gmsh reports errors without raising (they would end the process inside its OpenMP
    region), so an option it does not know (the Distance field's sampling, renamed in 4.11)
    would pass unnoticed and change every refined mesh: none may be reported."""
    gmsh.initialize(readConfigFiles=False)
    try:
        gmsh.logger.start()
        hopper(30.0, 0.06, h=0.03)
        errors = [m for m in gmsh.logger.get() if m.startswith("Error")]
        gmsh.logger.stop()
    finally:
        gmsh.finalize()
    assert not errors, errors
