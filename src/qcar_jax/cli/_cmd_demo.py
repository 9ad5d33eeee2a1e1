"""`qcar demo`: the main job on built-in defaults (docs/formats.md): a frequency sweep of the
passenger preset by both methods, a short table, and ``qcar-demo.png``.

Options only: this module imports no JAX (``qcar demo --help`` answers at once);
the work is in `_run_demo`."""

from __future__ import annotations

from ._common import deferred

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
    p.set_defaults(func=deferred("_run_demo"))
