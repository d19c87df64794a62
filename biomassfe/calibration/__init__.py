"""Calibration of material parameters from element-test recordings (thesis chapter 2, sec. 2.3).

The thesis's workflow for the Gudehus-Bauer model, one documented function per step (SI units,
compression positive as in recordings):

1. ``h_s``, ``n`` from oedometer ``e - p`` pairs, Eq. 2.3 — :func:`hs_n_from_oedometer`,
   :func:`hs_n_from_recordings`;
2. ``e_d0`` from the densest states under load, Eq. 2.4 — :func:`e_d0_from_densest`;
3. ``e_c0 ~ e_max`` and ``e_i0 = (1.2..1.3) e_max`` from index densities —
   :func:`e_c0_e_i0_from_index`;
4. ``beta`` from the oedometric density evolution by simulation — :func:`fit_beta_oedometer`;
5. ``phi_c`` from ring-shear critical states: :func:`ring_shear_friction_angle`, then Eq. 2.6
   (:func:`phi_tc_from_phi_rs`) or the simple-shear simulation the thesis used
   (:func:`phi_c_from_ring_shear_simulation`) — see :mod:`.lode` for why they differ;
6. ``alpha`` from peak strengths — :func:`fit_alpha_peak_strength`;
7. a general bounded least-squares fit of any free parameters to any recordings —
   :func:`fit_parameters` (:class:`FitResult`).

``biomassfe calibrate`` (:mod:`.cli`) exposes step 7 and the analytic steps on the command line;
``demos/calibrate_kfs.py`` runs it on the Karlsruhe fine sand triaxial tests shipped in
``biomassfe/data/kfs_triaxial`` (:func:`kfs_recordings`).
"""

from __future__ import annotations

from pathlib import Path

from .core import PENALTY, default_bounds
from .fit import (
    FitResult,
    ScalarFit,
    compare,
    default_columns,
    fit_beta_oedometer,
    fit_parameters,
    fit_scalar,
    rmse,
    simulate,
    subsample,
)
from .herle_gudehus import (
    e_c0_e_i0_from_index,
    e_d0_from_densest,
    hs_n_from_oedometer,
    hs_n_from_recordings,
    mean_stress_from_vertical,
    oedometer_loading_branch,
    void_ratio_from_density,
)
from .lode import eq26_implied_lode_angle, lode_angle, phi_rs_from_phi_tc, phi_tc_from_phi_rs
from .ring_shear import (
    critical_stress_ratio,
    fit_alpha_peak_strength,
    peak_stress_ratio,
    phi_c_from_ring_shear_simulation,
    ring_shear_friction_angle,
)

#: the Karlsruhe fine sand triaxial tests (Wichtmann & Triantafyllidis 2016), shipped as data
KFS_DIR = Path(__file__).resolve().parent.parent / "data" / "kfs_triaxial"


def kfs_recordings(tests=None) -> list:
    """The drained triaxial tests TMD1..TMD25 of Karlsruhe fine sand as recordings.

    Data: T. Wichtmann and T. Triantafyllidis, Acta Geotechnica 11 (2016) 739-761 (see
    ``biomassfe/data/kfs_triaxial/README.md``). ``tests``: test numbers (1..25), default all.
    """
    from biomassfe.recordings import read_recording

    numbers = range(1, 26) if tests is None else tests
    return [read_recording(KFS_DIR / f"kfs_TMD{int(i)}.csv") for i in numbers]


__all__ = [
    "KFS_DIR",
    "PENALTY",
    "FitResult",
    "ScalarFit",
    "compare",
    "critical_stress_ratio",
    "default_bounds",
    "default_columns",
    "e_c0_e_i0_from_index",
    "e_d0_from_densest",
    "eq26_implied_lode_angle",
    "fit_alpha_peak_strength",
    "fit_beta_oedometer",
    "fit_parameters",
    "fit_scalar",
    "hs_n_from_oedometer",
    "hs_n_from_recordings",
    "kfs_recordings",
    "lode_angle",
    "mean_stress_from_vertical",
    "oedometer_loading_branch",
    "peak_stress_ratio",
    "phi_c_from_ring_shear_simulation",
    "phi_rs_from_phi_tc",
    "phi_tc_from_phi_rs",
    "ring_shear_friction_angle",
    "rmse",
    "simulate",
    "subsample",
    "void_ratio_from_density",
]
