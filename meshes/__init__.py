"""Gmsh geometry generators for the rigs of the thesis (gmsh and numpy only, no DOLFINx).

Every generator returns a :class:`TriMesh` of the material domain: plain numpy points, CCW
triangles, tagged boundary facets, the physical names (:mod:`meshes.tags`), the rigid walls as
:class:`Wall` segments for the solver's analytic contact, and the resolved geometry numbers.
:func:`remesh` / :func:`mesh_polygon` rebuild a mesh from its (deformed) tagged boundary.
"""

from __future__ import annotations

from .column import column
from .errors import GeometryError
from .hopper import hopper, hopper_area
from .oedometer import oedometer
from .ramp import ramp
from .remesh import (
                     BoundaryLoops,
                     boundary_polylines,
                     inside_polygon,
                     mesh_polygon,
                     polygon_area,
                     remesh,
)
from .shear_cell import shear_cell
from .tags import FACET_TAGS, MATERIAL
from .trimesh import Refinement, TriMesh, Wall

__all__ = [
    "FACET_TAGS",
    "MATERIAL",
    "BoundaryLoops",
    "GeometryError",
    "Refinement",
    "TriMesh",
    "Wall",
    "boundary_polylines",
    "column",
    "hopper",
    "hopper_area",
    "inside_polygon",
    "mesh_polygon",
    "oedometer",
    "polygon_area",
    "ramp",
    "remesh",
    "shear_cell",
]
