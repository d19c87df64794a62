"""biomassfe: finite-element prediction of compressible granular biomass flow.

Importing this package does not import DOLFINx; only :mod:`biomassfe.fem.compat` does (the
solver and the scenarios go through it), so the element lab, calibration and the diagnosis run
without it. The packages, their layers and contracts: ``docs/architecture.md``.
"""

__version__ = "0.1.0"
