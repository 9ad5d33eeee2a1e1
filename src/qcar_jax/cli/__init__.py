"""The ``qcar`` command line (docs/formats.md; conventions: docs/model.md).

Each subcommand lives in its own module ``_cmd_<name>.py`` exposing
``register(subparsers)``, which adds a parser whose ``func(args)`` runs it.
"""

from __future__ import annotations

import importlib
import sys

from ._common import QcarArgumentParser, run_command

# Subcommand modules, in --help order. A module that is not there yet is skipped.
COMMANDS = ("presets", "normal_form", "simulate", "sweep", "fit", "tune", "demo")


def build_parser() -> QcarArgumentParser:
    parser = QcarArgumentParser(
        prog="qcar",
        description=(
            "Nonlinear quarter-car suspension: normal form, exact simulation, steady-state "
            "sweeps, parameter fits and tuning. SI units; up positive; x1 = tire elongation "
            "(negative = compression), x2 = sprung-mass position, both from the unstretched "
            "springs; tire force -(k1 x1 + mu1 x1^2)."
        ),
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name in COMMANDS:
        try:
            mod = importlib.import_module(f"{__name__}._cmd_{name}")
        except ModuleNotFoundError as e:
            if e.name == f"{__name__}._cmd_{name}":
                continue
            raise
        mod.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``qcar`` console script; returns the exit status."""
    argv = sys.argv[1:] if argv is None else argv
    code = run_command(build_parser, argv)
    return code
