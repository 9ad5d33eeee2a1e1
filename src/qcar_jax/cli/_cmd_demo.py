"""`qcar demo`: the main job on built-in defaults."""

from __future__ import annotations

import sys
from pathlib import Path

from .._errors import QcarInputError


def register(sub) -> None:
    p = sub.add_parser(
        "demo",
        help="run the main job on built-in defaults (passenger preset) and draw qcar-demo.png",
        description="Normal form and a harmonic simulation of the passenger preset, printed "
                    "as a short table and drawn to qcar-demo.png.",
    )
    p.add_argument("--out-dir", default=".", help="folder for qcar-demo.png (default: .)")
    p.add_argument("--quiet", action="store_true", help="no progress output")
    p.set_defaults(func=run)


def run(args) -> None:
    from .._normal_form import normal_form
    from .._params import QuarterCar
    from .._roads import Harmonic
    from .._simulate import simulate
    from ._cmd_simulate import plot_simulation

    out_dir = Path(args.out_dir)
    if not out_dir.is_dir():
        raise QcarInputError(f"--out-dir {str(out_dir)!r} does not exist")
    car = QuarterCar.preset("passenger")
    nf = normal_form(car)
    nf0 = normal_form(car, "origin")
    w = sys.stdout.write
    w("qcar demo: passenger preset\n")
    w(f"  static tire deflection x1s = {float(nf.static[0]) * 1e3:.4f} mm, "
      f"kappa/k1 = {float(nf.static[2] / car.k1):.4f}\n")
    w(f"  omega1, omega2 about equilibrium = {float(nf.omega[0]):.4f}, {float(nf.omega[1]):.4f} rad/s\n")
    w(f"  omega1, omega2 about x = 0       = {float(nf0.omega[0]):.4f}, {float(nf0.omega[1]):.4f} rad/s\n")
    sim = simulate(car, Harmonic(z0=0.01, omega=float(nf.omega[1])), 3.0)
    cols = sim.columns()
    path = out_dir / "qcar-demo.png"
    plot_simulation(cols, str(path))
    w(f"  wheel-hop forcing z = 0.01 cos({float(nf.omega[1]):.2f} t): max |tire load - W| = "
      f"{float(abs(cols['tire_force'] - car.weight).max()):.1f} N\n")
    w(f"  plot: {path}\n")
