"""The one place that knows which DOLFINx is installed.

Debian 12 ships DOLFINx 0.5.2 (legacy UFL elements, ``VectorFunctionSpace``, ``Expression.eval(
cells)``), Debian 13 ships 0.9.0 (``basix.ufl`` elements, ``fem.functionspace``,
``Expression.eval(mesh, cells)``) and 0.10 renamed ``dolfinx.io.gmshio`` to ``dolfinx.io.gmsh``
(returning a ``MeshData`` tuple) and swapped the ``x``/element arguments of ``create_mesh``.
Everything else in biomassfe calls the functions below and never tests the version itself.

Branches are chosen by the installed version (:func:`dolfinx_version`):

* ``LEGACY_API`` (< 0.7): 0.5.x (Debian 12); 0.6 uses the same calls.
* modern API (>= 0.7): 0.9.x (Debian 13), 0.10.x and later, with 0.10's extra changes marked.

Only 0.5.2 is exercised by this repository's tests on Debian 12; 0.9 and 0.10 branches follow
those releases' sources and are exercised where such a DOLFINx is installed.

Arrays at quadrature points are always shaped ``(cells, points, *value_shape)``, whatever the
DOLFINx version returns natively.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import basix
import dolfinx
import dolfinx.fem
import dolfinx.io
import dolfinx.la
import dolfinx.mesh
import numpy as np
import numpy.typing as npt
import ufl

__all__ = [
    "LEGACY_API",
    "assemble_vector",
    "cell_dofs",
    "cell_geometry_dofs",
    "cell_name",
    "constant",
    "create_mesh_from_arrays",
    "create_vector",
    "dolfinx_version",
    "eval_expression",
    "expression",
    "form",
    "input_node_indices",
    "sum_shared",
    "function",
    "function_space",
    "function_values",
    "get_quadrature_values",
    "interpolation_points",
    "locate_dofs_topological",
    "mesh_from_gmsh",
    "num_cells",
    "num_entities",
    "num_owned_dofs",
    "quadrature_measure",
    "quadrature_points",
    "quadrature_space",
    "scalar_type",
    "set_quadrature_values",
    "tagged_entities",
    "vector_on_index_map",
    "vector_p1_space",
    "write_meshtags",
    "xdmf_file",
]


def dolfinx_version() -> tuple[int, int, int]:
    """Installed DOLFINx version as ``(major, minor, patch)``; ``"0.10.0.post1"`` -> ``(0, 10, 0)``.

    Serves all versions.
    """
    numbers = [int(n) for n in re.findall(r"\d+", dolfinx.__version__)[:3]]
    numbers += [0] * (3 - len(numbers))
    return (numbers[0], numbers[1], numbers[2])


_VERSION = dolfinx_version()
#: True for the pre-0.7 API (DOLFINx 0.5.x on Debian 12): legacy UFL elements, no basix.ufl.
LEGACY_API: bool = _VERSION < (0, 7, 0)
# 0.10 moved gmshio to dolfinx.io.gmsh and reordered create_mesh(comm, cells, e, x).
_API_0_10 = _VERSION >= (0, 10, 0)


# --------------------------------------------------------------------------- scalars, mesh sizes


def scalar_type() -> type:
    """The PETSc/DOLFINx scalar type (``numpy.float64`` for Debian's real build).

    0.5: ``petsc4py.PETSc.ScalarType``; >= 0.7: ``dolfinx.default_scalar_type``.
    """
    if LEGACY_API:
        from petsc4py import PETSc

        return PETSc.ScalarType
    return dolfinx.default_scalar_type


def cell_name(mesh: Any) -> str:
    """The cell type as a name understood by basix and UFL, e.g. ``"triangle"``. All versions."""
    return mesh.topology.cell_type.name


def num_entities(mesh: Any, dim: int, ghosts: bool = False) -> int:
    """Number of entities of dimension ``dim`` on this rank (owned, plus ghosts if asked).

    Creates the entities if needed. All versions.
    """
    mesh.topology.create_entities(dim)
    index_map = mesh.topology.index_map(dim)
    return index_map.size_local + (index_map.num_ghosts if ghosts else 0)


def num_cells(mesh: Any, ghosts: bool = False) -> int:
    """Number of cells owned by this rank (plus ghost cells if ``ghosts``). All versions."""
    return num_entities(mesh, mesh.topology.dim, ghosts)


def cell_geometry_dofs(mesh: Any) -> npt.NDArray[np.int32]:
    """Rows of ``mesh.geometry.x`` for each local cell, shape ``(cells, nodes_per_cell)``.

    0.5: ``geometry.dofmap`` is an AdjacencyList; >= 0.7: already a 2D array.
    """
    if LEGACY_API:
        adjacency = mesh.geometry.dofmap
        nodes = mesh.geometry.cmap.create_dof_layout().num_dofs
        return np.asarray(adjacency.array, dtype=np.int32).reshape(-1, nodes)
    return np.asarray(mesh.geometry.dofmap, dtype=np.int32)


# --------------------------------------------------------------------------- meshes


def _empty_meshtags(mesh: Any, dim: int) -> Any:
    empty = np.empty(0, dtype=np.int32)
    return dolfinx.mesh.meshtags(mesh, dim, empty, empty)


def mesh_from_gmsh(model: Any, comm: Any, rank: int = 0, gdim: int = 2) -> tuple[Any, Any, Any]:
    """Distribute the Gmsh ``model`` held on ``rank`` as a DOLFINx mesh.

    Args:
        model: ``gmsh.model`` with physical groups for the cells (and optionally the facets).
        comm: MPI communicator of the new mesh.
        rank: rank on which the Gmsh model was built.
        gdim: geometric dimension (2 for plane strain and axisymmetric slices).

    Returns:
        ``(mesh, cell_tags, facet_tags)``; the tag values are the Gmsh physical group tags. Facet
        tags are empty (never None) when the model has no facet physical group.

    Versions: < 0.10 ``dolfinx.io.gmshio.model_to_mesh`` (a triple); >= 0.10
    ``dolfinx.io.gmsh.model_to_mesh`` (a ``MeshData`` named tuple).
    """
    if _API_0_10:
        from dolfinx.io import gmsh as gmsh_io

        data = gmsh_io.model_to_mesh(model, comm, rank, gdim=gdim)
        mesh, cell_tags, facet_tags = data.mesh, data.cell_tags, data.facet_tags
    else:
        from dolfinx.io import gmshio

        mesh, cell_tags, facet_tags = gmshio.model_to_mesh(model, comm, rank, gdim=gdim)
    tdim = mesh.topology.dim
    if cell_tags is None:
        cell_tags = _empty_meshtags(mesh, tdim)
    if facet_tags is None:
        facet_tags = _empty_meshtags(mesh, tdim - 1)
    return mesh, cell_tags, facet_tags


def create_mesh_from_arrays(
    comm: Any,
    cells: npt.ArrayLike,
    x: npt.ArrayLike,
    cell_type: str = "triangle",
) -> Any:
    """Build an affine (degree 1) mesh from vertex coordinates and connectivity (remeshing).

    Each rank passes the cells and vertices it contributes (typically all on rank 0 and empty
    arrays elsewhere); DOLFINx partitions and distributes them.

    Args:
        comm: MPI communicator.
        cells: ``(cells, vertices_per_cell)`` vertex indices (global, into the union of ``x``),
            in DOLFINx vertex order (any order for simplices).
        x: ``(vertices, gdim)`` coordinates in m.
        cell_type: ``"triangle"``, ``"quadrilateral"``, ``"tetrahedron"`` or ``"hexahedron"``.

    Versions: 0.5 ``create_mesh(comm, cells, x, ufl.Mesh(VectorElement))``; 0.7-0.9
    ``create_mesh(comm, cells, x, ufl.Mesh(basix.ufl.element))``; >= 0.10 ``create_mesh(comm,
    cells, e, x)``.
    """
    x = np.ascontiguousarray(x, dtype=np.float64)
    if x.ndim != 2:
        raise ValueError(f"x must be (vertices, gdim), got shape {x.shape}")
    gdim = x.shape[1]
    cells = np.ascontiguousarray(cells, dtype=np.int64)
    if LEGACY_API:
        cell = ufl.Cell(cell_type, geometric_dimension=gdim)
        domain = ufl.Mesh(ufl.VectorElement("Lagrange", cell, 1))
        # 0.5 first tries an array overload that rejects these cells with a TypeError whose
        # message formats the arrays (half the cost of a small remesh); go straight to the
        # adjacency list it falls back to
        adj = dolfinx.cpp.graph.AdjacencyList_int64(cells)
        return dolfinx.mesh.create_mesh(comm, adj, x, domain)
    import basix.ufl

    domain = ufl.Mesh(basix.ufl.element("Lagrange", cell_type, 1, shape=(gdim,)))
    if _API_0_10:
        return dolfinx.mesh.create_mesh(comm, cells, domain, x)
    return dolfinx.mesh.create_mesh(comm, cells, x, domain)


def tagged_entities(tags: Any, value: int) -> npt.NDArray[np.int32]:
    """Local indices of the entities that carry ``value`` in a MeshTags object. All versions."""
    return np.asarray(tags.indices[tags.values == value], dtype=np.int32)


# --------------------------------------------------------------------------- spaces


def function_space(
    mesh: Any, family: str = "Lagrange", degree: int = 1, shape: tuple[int, ...] | None = None
) -> Any:
    """A Lagrange-type space, scalar (``shape=None``), vector ``(n,)`` or tensor ``(m, n)``.

    Versions: 0.5 ``FunctionSpace``/``VectorFunctionSpace``/``TensorFunctionSpace``;
    >= 0.7 ``dolfinx.fem.functionspace(mesh, (family, degree, shape))``.
    """
    if LEGACY_API:
        if shape is None or len(shape) == 0:
            return dolfinx.fem.FunctionSpace(mesh, (family, degree))
        if len(shape) == 1:
            return dolfinx.fem.VectorFunctionSpace(mesh, (family, degree), dim=shape[0])
        return dolfinx.fem.TensorFunctionSpace(mesh, (family, degree), shape=tuple(shape))
    if shape is None or len(shape) == 0:
        return dolfinx.fem.functionspace(mesh, (family, degree))
    return dolfinx.fem.functionspace(mesh, (family, degree, tuple(shape)))


def vector_p1_space(mesh: Any) -> Any:
    """Continuous piecewise-linear vector space with ``gdim`` components (displacement,
    velocity). All versions, through :func:`function_space`."""
    return function_space(mesh, "Lagrange", 1, (mesh.geometry.dim,))


def quadrature_space(mesh: Any, degree: int, shape: tuple[int, ...] = ()) -> Any:
    """A space with one value of ``shape`` per quadrature point of the default rule of
    ``degree`` (stress ``(3, 3)``, void ratio ``()``, ...); pair it with
    :func:`quadrature_measure` of the same degree.

    Versions: 0.5 ``ufl.FiniteElement/VectorElement/TensorElement("Quadrature", ...,
    quad_scheme="default")``; >= 0.7 ``basix.ufl.quadrature_element(cell, shape, "default",
    degree)``.
    """
    shape = tuple(shape)
    if LEGACY_API:
        cell = mesh.ufl_cell()
        if len(shape) == 0:
            element = ufl.FiniteElement("Quadrature", cell, degree, quad_scheme="default")
        elif len(shape) == 1:
            element = ufl.VectorElement(
                "Quadrature", cell, degree, dim=shape[0], quad_scheme="default"
            )
        else:
            element = ufl.TensorElement(
                "Quadrature", cell, degree, shape=shape, quad_scheme="default"
            )
        return dolfinx.fem.FunctionSpace(mesh, element)
    import basix.ufl

    element = basix.ufl.quadrature_element(
        cell_name(mesh), value_shape=shape, scheme="default", degree=degree
    )
    return dolfinx.fem.functionspace(mesh, element)


def quadrature_measure(mesh: Any, degree: int, **kwargs: Any) -> Any:
    """``dx`` integrating with the default rule of ``degree``, matching :func:`quadrature_space`.

    Extra keyword arguments (``subdomain_data``, ``subdomain_id``) go to ``ufl.Measure``. All
    versions.
    """
    metadata = {"quadrature_degree": degree, "quadrature_scheme": "default"}
    return ufl.Measure("dx", domain=mesh, metadata=metadata, **kwargs)


def quadrature_points(mesh: Any, degree: int) -> tuple[np.ndarray, np.ndarray]:
    """Reference-cell points ``(points, tdim)`` and weights ``(points,)`` of the default rule of
    ``degree``: the points of :func:`quadrature_space` and :func:`quadrature_measure`.

    Versions: basix 0.5 (with DOLFINx 0.5) and >= 0.7 both accept
    ``basix.make_quadrature(cell_type, degree)``.
    """
    points, weights = basix.make_quadrature(getattr(basix.CellType, cell_name(mesh)), degree)
    return np.asarray(points, dtype=np.float64), np.asarray(weights, dtype=np.float64)


def interpolation_points(V: Any) -> np.ndarray:
    """Reference points at which an Expression must be evaluated to interpolate into ``V``.

    0.5-0.9: a method of the C++ element; >= 0.10: a property of ``V.element``.
    """
    points = V.element.interpolation_points
    return np.asarray(points() if callable(points) else points)


def cell_dofs(V: Any) -> npt.NDArray[np.int32]:
    """Block dof indices of each local cell (owned then ghost), shape ``(cells, dofs_per_cell)``.

    For a blocked space (vector, tensor, quadrature with a shape) entry ``b`` stands for the
    array positions ``b * bs + k``, ``k < bs`` (``bs = V.dofmap.index_map_bs``).

    0.5: ``dofmap.list`` is an AdjacencyList; >= 0.7: a 2D array.
    """
    if LEGACY_API:
        adjacency = V.dofmap.list
        return np.asarray(adjacency.array, dtype=np.int32).reshape(-1, V.dofmap.dof_layout.num_dofs)
    return np.asarray(V.dofmap.list, dtype=np.int32)


def num_owned_dofs(V: Any) -> int:
    """Number of array entries of a Function on ``V`` that this rank owns (blocks times block
    size); the owned entries come first in ``u.x.array``. All versions."""
    return V.dofmap.index_map.size_local * V.dofmap.index_map_bs


def function(V: Any, name: str) -> Any:
    """A Function on ``V`` with all values zero, called ``name`` in the files it is written to.
    All versions (``dolfinx.fem.Function(V, name=name)``)."""
    return dolfinx.fem.Function(V, name=name)


def function_values(u: Any) -> np.ndarray:
    """The local (owned, then ghost) values of a Function as a writable numpy view. All
    versions (``u.x.array``)."""
    return u.x.array


def _quadrature_indices(V: Any, cells: npt.NDArray[np.int32]) -> np.ndarray:
    bs = V.dofmap.index_map_bs
    blocks = cell_dofs(V)[cells]
    return (blocks[:, :, None] * bs + np.arange(bs)).reshape(len(cells), -1)


def set_quadrature_values(
    u: Any, values: npt.ArrayLike, cells: npt.ArrayLike | None = None
) -> None:
    """Write ``values`` shaped ``(cells, points, *value_shape)`` into a quadrature Function.

    ``cells`` defaults to the owned cells (those the assembler integrates over). Works through
    the dofmap, so it does not rely on DOLFINx numbering quadrature dofs cell by cell. All
    versions (through :func:`cell_dofs`).
    """
    V = u.function_space
    cells = _cells_or_owned(V.mesh, cells)
    index = _quadrature_indices(V, cells)
    function_values(u)[index] = np.asarray(values).reshape(index.shape)


def get_quadrature_values(u: Any, cells: npt.ArrayLike | None = None) -> np.ndarray:
    """Read a quadrature Function as ``(cells, points, *value_shape)`` (default: owned cells).

    All versions.
    """
    V = u.function_space
    cells = _cells_or_owned(V.mesh, cells)
    index = _quadrature_indices(V, cells)
    n_points = cell_dofs(V).shape[1]
    return function_values(u)[index].reshape(len(cells), n_points, *u.ufl_shape)


def _cells_or_owned(mesh: Any, cells: npt.ArrayLike | None) -> npt.NDArray[np.int32]:
    if cells is None:
        return np.arange(num_cells(mesh), dtype=np.int32)
    return np.asarray(cells, dtype=np.int32)


def locate_dofs_topological(V: Any, entity_dim: int, entities: npt.ArrayLike) -> np.ndarray:
    """Block dofs of ``V`` on the given entities (e.g. tagged wall facets). All versions."""
    return dolfinx.fem.locate_dofs_topological(V, entity_dim, np.asarray(entities, np.int32))


def constant(mesh: Any, value: float | npt.ArrayLike) -> Any:
    """A ``dolfinx.fem.Constant`` on ``mesh`` of the scalar type. All versions."""
    return dolfinx.fem.Constant(mesh, np.asarray(value, dtype=scalar_type()))


# --------------------------------------------------------------------------- forms, expressions


def _compiler_kwargs(
    form_compiler_options: dict | None, jit_options: dict | None
) -> dict[str, dict]:
    # 0.5 calls them *_params and mutates a shared default dict: always pass fresh dicts.
    fco = dict(form_compiler_options or {})
    jit = dict(jit_options or {})
    if LEGACY_API:
        return {"form_compiler_params": fco, "jit_params": jit}
    return {"form_compiler_options": fco, "jit_options": jit}


def form(
    ufl_form: Any, form_compiler_options: dict | None = None, jit_options: dict | None = None
) -> Any:
    """Compile a UFL form. 0.5 names the options ``*_params``; >= 0.7 ``*_options``."""
    return dolfinx.fem.form(ufl_form, **_compiler_kwargs(form_compiler_options, jit_options))


def expression(
    ufl_expr: Any,
    points: npt.ArrayLike,
    form_compiler_options: dict | None = None,
    jit_options: dict | None = None,
) -> Any:
    """Compile ``ufl_expr`` for evaluation at reference ``points`` ``(points, tdim)``.

    0.5: ``Expression(e, X, form_compiler_params, jit_params)``; >= 0.7 the ``*_options``
    spelling (the communicator comes from the expression's mesh in both).
    """
    points = np.ascontiguousarray(points, dtype=np.float64)
    return dolfinx.fem.Expression(
        ufl_expr, points, **_compiler_kwargs(form_compiler_options, jit_options)
    )


def eval_expression(expr: Any, mesh: Any, cells: npt.ArrayLike | None = None) -> np.ndarray:
    """Evaluate a compiled expression (without Arguments) on ``cells`` (default: owned cells).

    Returns:
        Array ``(cells, points, *value_shape)``.

    Versions: < 0.7 ``expr.eval(cells)`` returns ``(cells, points * size)``; 0.7-0.9
    ``expr.eval(mesh, cells)`` the same flat shape; >= 0.10 already ``(cells, points,
    *shape)``. All are reshaped to the last.
    """
    cells = _cells_or_owned(mesh, cells)
    values = expr.eval(cells) if LEGACY_API else expr.eval(mesh, cells)
    n_points = np.asarray(expr.X()).shape[0]
    return np.asarray(values).reshape(len(cells), n_points, *expr.ufl_expression.ufl_shape)


# --------------------------------------------------------------------------- assembly


def create_vector(compiled_form: Any) -> Any:
    """A ``dolfinx.la`` vector laid out for the test space of a compiled linear form.

    Built with ``dolfinx.la.vector(index_map, bs)``, which all versions have (0.10 changed
    ``fem.create_vector`` to take a space, so it is avoided).
    """
    dofmap = compiled_form.function_spaces[0].dofmap
    return dolfinx.la.vector(dofmap.index_map, dofmap.index_map_bs, dtype=scalar_type())


def _scatter_reverse_add(vector: Any) -> None:
    if LEGACY_API:
        vector.scatter_reverse(dolfinx.la.ScatterMode.add)
    else:
        vector.scatter_reverse(dolfinx.la.InsertMode.add)


def vector_on_index_map(index_map: Any, bs: int = 1) -> Any:
    """A ``dolfinx.la`` vector with ``bs`` values per entry of ``index_map`` (owned, then ghost).

    The explicit solver keeps its nodal arrays in plain numpy and copies them through such a
    vector only to sum contributions across ranks (:func:`sum_shared`). All versions
    (``dolfinx.la.vector(index_map, bs, dtype)``).
    """
    return dolfinx.la.vector(index_map, int(bs), dtype=scalar_type())


def sum_shared(vector: Any) -> None:
    """Make a vector of partial sums consistent across ranks, in place.

    Ghost entries are added to their owners, then the owners' totals are copied back to the
    ghosts, so every local entry (owned and ghost) holds the sum over all ranks. Versions:
    reverse scatter is ``ScatterMode.add`` in 0.5 and ``InsertMode.add`` from 0.7.
    """
    _scatter_reverse_add(vector)
    vector.scatter_forward()


def input_node_indices(mesh: Any) -> npt.NDArray[np.int64]:
    """Index of every local geometry node (row of ``mesh.geometry.x``) in the input arrays
    that built the mesh (:func:`create_mesh_from_arrays`, :func:`mesh_from_gmsh`).

    All versions (``mesh.geometry.input_global_indices``, a list in 0.5, an array later).
    """
    return np.asarray(mesh.geometry.input_global_indices, dtype=np.int64)


def assemble_vector(compiled_form: Any, vector: Any | None = None) -> np.ndarray:
    """Assemble a compiled linear form and make it consistent across ranks.

    Ghost contributions are added to their owners, then owners' totals copied back to the
    ghosts, so every local entry (owned and ghost) holds the full assembled value.

    Args:
        compiled_form: result of :func:`form`.
        vector: a vector from :func:`create_vector` to reuse in a time loop; it is zeroed first.

    Returns:
        The local array (owned entries first, :func:`num_owned_dofs` of them). A view into
        ``vector`` when one is given, otherwise a fresh array.

    Versions: ``fem.assemble_vector(array, form)`` in all; reverse scatter is
    ``ScatterMode.add`` in 0.5 and ``InsertMode.add`` from 0.7.
    """
    own = vector is None
    if own:
        vector = create_vector(compiled_form)
    vector.array[:] = 0.0
    dolfinx.fem.assemble_vector(vector.array, compiled_form)
    _scatter_reverse_add(vector)
    vector.scatter_forward()
    return vector.array.copy() if own else vector.array


# --------------------------------------------------------------------------- output


def xdmf_file(comm: Any, path: str | Path, mode: str = "w") -> Any:
    """Open an XDMF file for ParaView (use as a context manager). All versions."""
    return dolfinx.io.XDMFFile(comm, str(path), mode)


def write_meshtags(xdmf: Any, tags: Any, mesh: Any) -> None:
    """Write MeshTags after ``xdmf.write_mesh(mesh)``.

    0.5: ``write_meshtags(tags)``; >= 0.7: ``write_meshtags(tags, mesh.geometry)``.
    """
    if LEGACY_API:
        xdmf.write_meshtags(tags)
    else:
        xdmf.write_meshtags(tags, mesh.geometry)
