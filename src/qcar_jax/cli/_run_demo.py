"""`qcar demo`: the main job on built-in defaults (docs/formats.md): a frequency sweep of the
passenger preset by both methods, a short table, and ``qcar-demo.png``.

The work; the options are in `_cmd_demo`."""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

from ..model._car import QuarterCar
from ..report import plot_sweep, sweep_results, sweep_summary, sweep_warnings
from ._cmd_demo import DEMO_OMEGA, DEMO_Z0
from ._common import warn
from ._outputs import check_output_dir


def run(args) -> None:
    check_output_dir(args.out_dir)
    out_dir = Path(args.out_dir)
    w = sys.stdout.write
    car = QuarterCar.preset("passenger")
    om = np.geomspace(*DEMO_OMEGA)
    t0 = time.perf_counter()
    res = sweep_results(car, om, DEMO_Z0, method="both", order=3, harmonics=3, quiet=args.quiet)
    secs = time.perf_counter() - t0
    w(
        f"qcar demo: passenger preset, z = {DEMO_Z0} cos(omega t), {len(om)} frequencies "
        f"{DEMO_OMEGA[0]:g}..{DEMO_OMEGA[1]:g} rad/s, both methods ({secs:.1f} s)\n"
    )
    for line in sweep_summary(car, om, res, DEMO_Z0):
        w(line + "\n")
    for msg in sweep_warnings(res):
        warn(msg)
    path = out_dir / "qcar-demo.png"
    plot_sweep(om, res, str(path), z0=DEMO_Z0, title="qcar demo (passenger)")
    w(f"  plot: {path}\n")
