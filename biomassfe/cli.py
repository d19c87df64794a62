"""The ``biomassfe`` command: ``element``, ``calibrate``, ``diagnose``, ``run``, ``sweep``, ``wcr``.

Each subcommand lives with the code it drives and adds itself through ``register(subparsers)``;
this module only assembles them, so ``biomassfe --help`` lists what is installed.
"""

from __future__ import annotations

import argparse
import importlib
import sys

# (module, what it adds); a module that cannot be imported is reported, not fatal
_SUBCOMMANDS = (
    "biomassfe.lab.cli",
    "biomassfe.calibration.cli",
    "biomassfe.diagnose.cli",
    "biomassfe.scenarios.cli",
)


def build_parser() -> argparse.ArgumentParser:
    from biomassfe import __version__

    parser = argparse.ArgumentParser(
        prog="biomassfe",
        description="Finite-element prediction of compressible granular biomass flow.",
    )
    parser.add_argument("--version", action="version", version=f"biomassfe {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in _SUBCOMMANDS:
        importlib.import_module(name).register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
