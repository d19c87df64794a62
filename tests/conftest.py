"""Markers shared by the whole suite.

Tests under ``tests/mpi`` are marked ``mpi`` automatically; ``mpi`` tests are skipped unless the
process runs under ``mpirun -n 2`` (or more), which ``make test`` does after the serial run.
The rank count is read from the launcher's environment so that collection never imports MPI.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

_MPI_DIR = Path(__file__).parent / "mpi"


def _mpi_world_size() -> int:
    for variable in ("OMPI_COMM_WORLD_SIZE", "PMI_SIZE", "PMIX_SIZE", "MPI_LOCALNRANKS"):
        value = os.environ.get(variable, "")
        if value.isdigit():
            return int(value)
    return 1


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    size = _mpi_world_size()
    skip = pytest.mark.skip(reason="needs mpirun -n 2 (make test runs it)")
    for item in items:
        if _MPI_DIR in Path(item.path).parents:
            item.add_marker(pytest.mark.mpi)
        if size < 2 and item.get_closest_marker("mpi") is not None:
            item.add_marker(skip)


def _numbers(v):
    """Every non-integer number in a JSON-like value, recursively (a misfit is a float, and
    JSON keeps 10.0 a float; counts such as evaluations are integers and could equal a
    sentinel by chance)."""
    if isinstance(v, dict):
        for x in v.values():
            yield from _numbers(x)
    elif isinstance(v, (list, tuple)):
        for x in v:
            yield from _numbers(x)
    elif isinstance(v, float):
        yield v


@pytest.fixture
def json_numbers():
    """A function yielding every number in a JSON-like value (outputs checked for sentinels)."""
    return _numbers
