"""Constitutive models at material points, vectorised over N points (numpy/numba, no DOLFINx).

>>> import constitutive
>>> model = constitutive.get("hypoplastic", "pine-as-ground")
"""

from ._numba_cache import ensure_cache_dir

# before any kernel is defined: numba refuses njit(cache=True) without a writable cache folder
ensure_cache_dir()

# importing the model modules registers them
from . import (  # noqa: E402, F401
    dp_mu_i,
    extensions,
    hypoplastic,
    linear_elastic,
    mohr_coulomb,
    von_mises,
)
from .base import (  # noqa: E402
    CONVERGED,
    MAJORITY,
    MEAN,
    RESET,
    SOLID_FRACTION,
    MaterialModel,
    ParameterError,
    PointError,
    State,
    UpdateError,
    UpdateResult,
    Variable,
    available,
    check_finite,
    get,
    model_class,
    parameter_bounds,
    register,
)
from .parametersets import load as load_parameters  # noqa: E402
from .parametersets import parameter_sets  # noqa: E402

__all__ = [
    "CONVERGED",
    "MAJORITY",
    "MEAN",
    "RESET",
    "SOLID_FRACTION",
    "MaterialModel",
    "ParameterError",
    "PointError",
    "State",
    "UpdateError",
    "UpdateResult",
    "Variable",
    "available",
    "check_finite",
    "get",
    "load_parameters",
    "model_class",
    "parameter_bounds",
    "parameter_sets",
    "register",
]
