"""Entry point of the ``qcar`` console script.

It runs before JAX and Equinox are imported, so it can choose Equinox's runtime-check
mode for the CLI: every input is validated on the host first, and with
``EQX_ON_ERROR=nan`` compiled programs carry no host callbacks, which lets JAX store
them in its persistent compilation cache (a repeated command does not compile again).
Set ``EQX_ON_ERROR=raise`` in the environment to get the library default back.

It also makes OpenBLAS (behind NumPy's and JAX's CPU linear algebra) single-threaded
unless ``OPENBLAS_NUM_THREADS`` is set: the dense systems of this model are at most a few
hundred unknowns, where extra BLAS threads only spin, and on a busy machine one such solve
was measured 200x slower with them (1.4 s against 6 ms for 259 x 259 on 2 loaded cores).
"""

import os
import sys


def main() -> None:
    os.environ.setdefault("EQX_ON_ERROR", "nan")
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    from qcar_jax.cli import main as cli_main

    sys.exit(cli_main())
