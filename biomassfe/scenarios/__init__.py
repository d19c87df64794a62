"""Scenarios: the experiments users run from a TOML file (hopper and silo discharge, ...).

Being written; see the modules of this package.
"""
