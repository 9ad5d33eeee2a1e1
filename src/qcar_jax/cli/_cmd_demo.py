"""`qcar demo`: the main job on built-in defaults (FORMATS.md): a frequency sweep of the
passenger preset by both methods, a short table, and ``qcar-demo.png``."""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

from .._errors import QcarInputError

DEMO_Z0 = 0.01  # m
DEMO_OMEGA = (2.0, 150.0, 300)  # rad/s, log-spaced


def register(sub) -> None:
    p = sub.add_parser(
        "demo",
        help="frequency sweep of the passenger preset by both methods; draws qcar-demo.png",
        description=(
            "The main job on built-in defaults: the periodic steady state of the passenger "
            f"preset for z = {DEMO_Z0} cos(omega t), omega = {DEMO_OMEGA[0]:g}..{DEMO_OMEGA[1]:g} "
            f"rad/s ({DEMO_OMEGA[2]} log-spaced points), by the closed-form asymptotic "
            "expansion (order 3) and exactly (harmonic balance with Floquet stability), "
            "printed as a short table and drawn to qcar-demo.png."
        ),
    )
    p.add_argument("--out-dir", default=".", help="folder for qcar-demo.png (default: .)")
    p.add_argument("--quiet", action="store_true", help="no progress output")
    p.set_defaults(func=run)


def run(args) -> None:
    from ..model._car import QuarterCar
    from ..model._normal_form import normal_form
    from ._cmd_sweep import compute, plot_sweep, report_flags

    out_dir = Path(args.out_dir)
    if not out_dir.is_dir():
        raise QcarInputError(f"--out-dir {str(out_dir)!r} does not exist")
    w = sys.stdout.write
    car = QuarterCar.preset("passenger")
    nf = normal_form(car)
    om = np.geomspace(*DEMO_OMEGA)
    t0 = time.perf_counter()
    res = compute(car, om, DEMO_Z0, method="both", order=3, harmonics=3, quiet=args.quiet)
    secs = time.perf_counter() - t0
    ex, asy = res["exact"], res["asym"]
    a_ex = np.hypot(ex.harmonics.cos[..., 0], ex.harmonics.sin[..., 0]) / DEMO_Z0  # (N, 2)
    a_as = (
        np.hypot(np.asarray(asy.harmonics.cos)[..., 0], np.asarray(asy.harmonics.sin)[..., 0])
        / DEMO_Z0
    )
    valid = np.asarray(asy.valid)

    w(
        f"qcar demo: passenger preset, z = {DEMO_Z0} cos(omega t), {len(om)} frequencies "
        f"{DEMO_OMEGA[0]:g}..{DEMO_OMEGA[1]:g} rad/s, both methods ({secs:.1f} s)\n"
    )
    w(
        f"  linear natural frequencies about equilibrium: omega1 = {float(nf.omega[0]):.3f}, "
        f"omega2 = {float(nf.omega[1]):.3f} rad/s (kappa/k1 = {float(nf.static[2] / car.k1):.3f})\n"
    )
    rows = sorted(
        set(
            np.linspace(0, len(om) - 1, 9).astype(int).tolist()
            + [int(np.nanargmax(a_ex[:, 1])), int(np.nanargmax(a_ex[:, 0]))]
        )
    )
    w("   omega    |x1|/z0 exact  asym   |x2|/z0 exact  asym   max|Floquet|  flags\n")
    for i in rows:
        flags = []
        if not ex.converged[i]:
            flags.append("not converged")
        elif not ex.stable[i]:
            flags.append("UNSTABLE")
        if ex.tire_tension[i]:
            flags.append("tire tension")
        if not valid[i]:
            flags.append("asym not valid")
        w(
            f"  {om[i]:7.2f}   {a_ex[i, 0]:10.4f} {a_as[i, 0]:8.4f}   {a_ex[i, 1]:10.4f} "
            f"{a_as[i, 1]:8.4f}   {float(ex.max_floquet[i]):10.4f}   {', '.join(flags)}\n"
        )
    ib, iw = int(np.nanargmax(a_ex[:, 1])), int(np.nanargmax(a_ex[:, 0]))
    w(
        f"  peaks (exact): body bounce |x2|/z0 = {a_ex[ib, 1]:.3f} at {om[ib]:.2f} rad/s, "
        f"wheel hop |x1|/z0 = {a_ex[iw, 0]:.3f} at {om[iw]:.2f} rad/s\n"
    )
    ok = valid & np.asarray(ex.converged)
    if ok.any():
        err = np.max(np.abs(a_as[ok] - a_ex[ok]) / np.maximum(a_ex[ok], 1e-12))
        w(
            f"  asymptotic (order 3) vs exact first harmonic, where valid ({int(ok.sum())} points):"
            f" max relative difference {err:.2e}\n"
        )
    w(
        f"  exact: {int(np.sum(ex.converged))}/{len(om)} converged, "
        f"{int(np.sum(ex.converged & ~ex.stable))} unstable, "
        f"{int(np.sum(ex.tire_tension))} with tire tension\n"
    )
    report_flags(res)
    path = out_dir / "qcar-demo.png"
    plot_sweep(om, res, str(path), z0=DEMO_Z0, title="qcar demo (passenger)")
    w(f"  plot: {path}\n")
