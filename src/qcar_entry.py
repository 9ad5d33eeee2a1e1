"""Entry point of the ``qcar`` console script.

It runs before JAX and Equinox are imported, so it can choose Equinox's runtime-check
mode for the CLI: every input is validated on the host first, and with
``EQX_ON_ERROR=nan`` compiled programs carry no host callbacks, which lets JAX store
them in its persistent compilation cache (a repeated command does not compile again).
Set ``EQX_ON_ERROR=raise`` in the environment to get the library default back.
"""

import os
import sys


def main() -> None:
    os.environ.setdefault("EQX_ON_ERROR", "nan")
    from qcar_jax.cli import main as cli_main

    sys.exit(cli_main())
