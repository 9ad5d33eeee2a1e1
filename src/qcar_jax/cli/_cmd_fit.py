"""`qcar fit LOG [LOG ...]`: identify k1, k2, c2, mu1 from measured logs, to JSON.

Options only: this module imports no JAX (``qcar fit --help`` answers at once);
the work is in `_run_fit`."""

from __future__ import annotations

from ..identify._channels import CHANNELS
from ._common import add_output_args, add_vehicle_args, deferred

FIT_DEFAULT = "k1,k2,c2,mu1"


def register(sub) -> None:
    p = sub.add_parser(
        "fit",
        help="identify k1, k2, c2, mu1 from measured logs (or stepped-sine data), to JSON",
        description=(
            "Fit the tire and suspension parameters to measurement logs (CSV or .npz; columns "
            "t [s], z [m] and any of x1, x2, dx1, dx2, s (or suspension_deflection) [m], v1, v2 "
            "[m/s], a1, a2 [m/s^2], tire_force [N], so a `qcar simulate` CSV is a log; other "
            "names through --columns; see docs/formats.md). The result's JSON can be given to "
            "--params of every subcommand. Masses and g are known (--preset/--params/--m1...). "
            "Several logs "
            "are one vehicle's and share the parameters; a CSV log names its vehicle in a "
            "'# vehicle: NAME' comment (an .npz in a 'vehicle' string). Standard errors "
            "include the noise of the measured z. With --stepped-sine, each FILE is a sweep "
            "CSV of measured steady-state harmonics with a z0 column."
        ),
    )
    p.add_argument("logs", nargs="+", metavar="LOG", help="measurement log(s)")
    _add_fit_options(p)
    _add_data_options(p)
    _add_model_options(p)
    _add_run_options(p)
    add_vehicle_args(p)
    add_output_args(p)
    p.set_defaults(func=deferred("_run_fit"))


def _add_fit_options(p) -> None:
    """What to fit, from where, how far; the plot."""
    p.add_argument(
        "--fit",
        default=FIT_DEFAULT,
        metavar="NAMES",
        help=f"parameters to fit, comma-separated (default {FIT_DEFAULT})",
    )
    p.add_argument(
        "--init",
        default=None,
        metavar="k1=..,mu1=..",
        help="start values of fitted parameters (default: the vehicle's values)",
    )
    p.add_argument(
        "--optimizer",
        choices=("lm", "lbfgs", "adam", "gn"),
        default="lm",
        help="lm: Levenberg-Marquardt (default); lbfgs: optax L-BFGS with a zoom line "
        "search, Gauss-Newton preconditioned, one compiled loop; adam: optax Adam with a "
        "warm-up/cosine schedule; gn: optimistix Gauss-Newton",
    )
    p.add_argument(
        "--estimator",
        choices=("eiv", "plain"),
        default="eiv",
        help="eiv (default): errors in variables, the true ground profile estimated jointly "
        "with the parameters (standard errors at the joint Cramer-Rao bound); plain: least "
        "squares driven by the measured z, bias-corrected to first order",
    )
    p.add_argument(
        "--steps",
        type=int,
        default=None,
        help="iteration limit (default 100 for lm/gn, 2000 for adam)",
    )
    p.add_argument(
        "--plot",
        metavar="FILE.png",
        default=None,
        help="draw measured against fitted channels and the residuals (eiv: and the "
        "estimated ground profile against the measured one)",
    )


def _add_data_options(p) -> None:
    """Which log columns, a known road, noise levels."""
    p.add_argument(
        "--ignore", default="", metavar="COLS", help="comma-separated log columns to skip"
    )
    p.add_argument(
        "--columns",
        default="",
        metavar="CH=COL,..",
        help="read channel CH from the log column COL, e.g. a1=a1_abs,s=defl "
        f"(channels: t, z, {', '.join(CHANNELS)})",
    )
    p.add_argument(
        "--road",
        default=None,
        metavar="SPEC",
        help="known analytic ground input (e.g. chirp:z0=0.005,f0=0.5,f1=20,"
        "duration=20) used instead of the logs' z column",
    )
    p.add_argument(
        "--noise",
        default=None,
        metavar="CH=SIGMA,..",
        help="noise standard deviations (SI units) of z and channels, e.g. "
        "z=5e-5,a1=0.2 (default: estimated from the data)",
    )


def _add_model_options(p) -> None:
    """Unknowns besides the parameters, vehicles, the model integration."""
    p.add_argument(
        "--fit-initial-state",
        dest="fit_initial_state",
        action="store_const",
        const="yes",
        default="auto",
        help="always fit each log's initial state (default: fitted when a test shows that "
        "the log does not start at rest in equilibrium, with a warning; see docs/fitting.md)",
    )
    p.add_argument(
        "--no-fit-initial-state",
        dest="fit_initial_state",
        action="store_const",
        const="no",
        help="never fit the initial state: every log starts at rest in equilibrium",
    )
    p.add_argument(
        "--fit-offsets", action="store_true", help="also fit a constant offset per log and channel"
    )
    p.add_argument(
        "--no-z-noise",
        action="store_true",
        help="standard errors from measurement noise only (ignore the noise of z)",
    )
    p.add_argument(
        "--same-vehicle",
        action="store_true",
        help="fit logs that name different vehicles as one vehicle",
    )
    p.add_argument(
        "--fleet",
        action="store_true",
        help="fit each named vehicle's logs separately, all in one batched call",
    )
    p.add_argument(
        "--substeps",
        type=int,
        default=None,
        help="RK4 steps per sample interval (default: from the wheel-hop frequency)",
    )
    p.add_argument(
        "--integrator",
        choices=("rk4", "diffrax"),
        default="rk4",
        help="model integration: lean RK4 scan (default) or diffrax.diffeqsolve",
    )


def _add_run_options(p) -> None:
    """Checkpoints; stepped-sine data and its model."""
    p.add_argument(
        "--checkpoint",
        metavar="FILE.npz",
        default=None,
        help="save the iterate to FILE as the fit goes (atomic)",
    )
    p.add_argument("--resume", action="store_true", help="resume from --checkpoint FILE")
    p.add_argument(
        "--stepped-sine",
        action="store_true",
        help="the files are stepped-sine sweep CSVs (omega, z0, x1_/x2_ harmonics)",
    )
    p.add_argument(
        "--method",
        choices=("auto", "asymptotic", "exact"),
        default="auto",
        help="stepped-sine model: auto (default: the closed form where its validity "
        "diagnostic holds at every point, else exact), asymptotic (closed form; invalid "
        "points left out) or exact (periodic orbits)",
    )
