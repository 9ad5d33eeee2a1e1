"""`qcar presets`: list the built-in vehicles with their values and sources."""

from __future__ import annotations

import json

from .._io import atomic_write_text
from ..model._presets import PARAM_NAMES, preset_table
from ._common import add_output_args


def register(sub) -> None:
    p = sub.add_parser(
        "presets",
        help="list the preset vehicles (values in SI units, sources)",
        description="List the preset vehicles with their parameter values (SI units) and sources.",
    )
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")
    add_output_args(p)
    p.set_defaults(func=run, uses_jax=False)


def run(args) -> None:
    table = preset_table()
    if args.json:
        atomic_write_text(args.out, json.dumps(table, indent=2) + "\n")
        return
    lines = []
    for row in table:
        v = row["values"]
        lines.append(f"{row['name']}:")
        lines.append("  " + "  ".join(f"{k}={v[k]:.6g}" for k in PARAM_NAMES))
        lines.append(f"  source: {row['source']}")
    atomic_write_text(args.out, "\n".join(lines) + "\n")
