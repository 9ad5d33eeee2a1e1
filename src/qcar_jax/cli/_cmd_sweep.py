"""`qcar sweep`: steady-state frequency sweep for z = z0 cos(omega t), to CSV."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from .._errors import QcarInputError
from .._io import write_csv
from ._common import (
    add_output_args,
    add_vehicle_args,
    check_output_path,
    vehicle_from_args,
    warn,
)

METHODS = ("asymptotic", "exact", "both")
EXACT_METHODS = ("harmonic-balance", "shooting")
MAX_POINTS = 10_000_000


def register(sub) -> None:
    p = sub.add_parser(
        "sweep",
        help="periodic steady state over a grid of forcing frequencies, to CSV",
        description=(
            "Periodic steady state for the ground input z = z0 cos(omega t) over a grid of "
            "frequencies, by the closed-form asymptotic expansion and/or exactly (harmonic "
            "balance with Floquet stability, or Diffrax shooting). CSV columns: omega [rad/s], "
            "then for x1 (tire elongation) and x2 (sprung mass), measured from the static "
            "equilibrium [m]: _mean, _c1, _s1, ..., _cH, _sH, so that x(t) - xs = mean + "
            "sum_k (c_k cos k omega t + s_k sin k omega t); then flags: valid (asymptotic), "
            "converged, stable, max_floquet (exact), tire_tension (both), escaped (exact). "
            "With --method both, each method's columns carry the prefix asym_ / exact_."
        ),
    )
    p.add_argument("--z0", type=str, default="0.01", help="ground amplitude z0 [m] (default 0.01)")
    g = p.add_mutually_exclusive_group()
    g.add_argument(
        "--omega",
        metavar="START:STOP:N",
        default=None,
        help="frequency grid: N points from START to STOP [rad/s, or Hz with --hz]",
    )
    g.add_argument(
        "--omega-file",
        metavar="FILE",
        default=None,
        help="frequencies, one value a line [rad/s, or Hz with --hz]",
    )
    p.add_argument("--log", action="store_true", help="log-spaced grid for --omega")
    p.add_argument("--hz", action="store_true", help="read the grid in Hz (f = omega / 2 pi)")
    p.add_argument(
        "--method",
        choices=METHODS,
        default="exact",
        help="asymptotic (closed form), exact, or both (default exact)",
    )
    p.add_argument(
        "--order", type=str, default="3", help="order N of the asymptotic expansion (default 3)"
    )
    p.add_argument(
        "--harmonics", type=str, default="3", help="harmonics H written per channel (default 3)"
    )
    p.add_argument(
        "--exact-method",
        choices=EXACT_METHODS,
        default="harmonic-balance",
        help="algorithm of the exact steady state (default harmonic-balance; "
        "shooting = Newton on the Diffrax one-period map, slower)",
    )
    p.add_argument(
        "--chunk-size",
        type=str,
        default="2048",
        help="points per compiled batch (memory bound; default 2048)",
    )
    p.add_argument(
        "--plot",
        metavar="FILE.png",
        default=None,
        help="also draw the first-harmonic amplitudes against frequency",
    )
    add_vehicle_args(p)
    add_output_args(p)
    p.set_defaults(func=run)


# ---------------------------------------------------------------------------
# input parsing (every bad value is a QcarInputError naming it)
# ---------------------------------------------------------------------------


def _float(text: str, what: str) -> float:
    try:
        x = float(text)
    except (TypeError, ValueError):
        raise QcarInputError(f"{what} {text!r} is not a number") from None
    if not math.isfinite(x):
        raise QcarInputError(f"{what} {text!r} is not finite")
    return x


def _int(text: str, what: str, lo: int = 1, hi: int | None = None) -> int:
    try:
        n = int(str(text).strip())
    except ValueError:
        raise QcarInputError(f"{what} {text!r} is not an integer") from None
    if n < lo:
        raise QcarInputError(f"{what} {n} must be >= {lo}")
    if hi is not None and n > hi:
        raise QcarInputError(f"{what} {n} must be <= {hi}")
    return n


def parse_omega_grid(spec: str, *, log: bool = False, hz: bool = False) -> np.ndarray:
    """``START:STOP:N`` -> N frequencies [rad/s] (linear, or log with ``log``; the
    numbers in Hz with ``hz``)."""
    parts = spec.split(":")
    if len(parts) != 3:
        raise QcarInputError(f"--omega {spec!r} must be START:STOP:N (e.g. 2:150:300)")
    unit = "Hz" if hz else "rad/s"
    start = _float(parts[0], "--omega START")
    stop = _float(parts[1], "--omega STOP")
    n = _int(parts[2], "--omega N", 1, MAX_POINTS)
    for name, v in (("START", start), ("STOP", stop)):
        if v <= 0:
            raise QcarInputError(f"--omega {name} {v:g} {unit} must be positive")
    if n > 1 and start == stop:
        raise QcarInputError(f"--omega START and STOP are equal ({start:g}) with N = {n} > 1")
    grid = np.geomspace(start, stop, n) if log else np.linspace(start, stop, n)
    return grid * (2 * np.pi if hz else 1.0)


def read_omega_file(path: str, *, hz: bool = False) -> np.ndarray:
    """One frequency a line (blank lines and ``#`` comments skipped) [rad/s or Hz]."""
    p = Path(path)
    if not p.is_file():
        raise QcarInputError(f"--omega-file {path!r} does not exist")
    try:
        lines = p.read_text().splitlines()
    except (OSError, UnicodeDecodeError) as e:
        raise QcarInputError(f"cannot read --omega-file {path!r}: {e}") from e
    vals = []
    for i, ln in enumerate(lines, start=1):
        s = ln.split("#", 1)[0].strip().rstrip(",")
        if not s:
            continue
        v = _float(s, f"--omega-file {path!r} line {i}:")
        if v <= 0:
            raise QcarInputError(
                f"--omega-file {path!r} line {i}: frequency {v:g} must be positive"
            )
        vals.append(v)
    if not vals:
        raise QcarInputError(f"--omega-file {path!r} holds no frequencies")
    if len(vals) > MAX_POINTS:
        raise QcarInputError(f"--omega-file {path!r}: {len(vals)} points, at most {MAX_POINTS}")
    return np.asarray(vals) * (2 * np.pi if hz else 1.0)


def omegas_from_args(args) -> np.ndarray:
    if args.omega is None and args.omega_file is None:
        raise QcarInputError("give the frequencies: --omega START:STOP:N or --omega-file FILE")
    if args.omega_file is not None:
        if args.log:
            raise QcarInputError("--log applies to --omega START:STOP:N, not to --omega-file")
        return read_omega_file(args.omega_file, hz=args.hz)
    return parse_omega_grid(args.omega, log=args.log, hz=args.hz)


# ---------------------------------------------------------------------------
# computing and writing
# ---------------------------------------------------------------------------


def compute(
    car,
    omegas,
    z0: float,
    *,
    method: str,
    order: int,
    harmonics: int,
    exact_method: str = "harmonic-balance",
    chunk_size: int = 2048,
    quiet: bool = False,
):
    """Run the sweep(s); returns {"asym": result or None, "exact": result or None}."""
    out = {"asym": None, "exact": None}
    if method in ("asymptotic", "both"):
        from ..steady._asymptotic import asymptotic_sweep

        out["asym"] = asymptotic_sweep(car, np.asarray(omegas), z0, order=order)
    if method in ("exact", "both"):
        from ..steady._sweep import exact_sweep

        out["exact"] = exact_sweep(
            car,
            omegas,
            z0,
            harmonics=harmonics,
            method=exact_method,
            chunk_size=chunk_size,
            progress=False if quiet else None,
        )
    return out


def sweep_table(omegas, results: dict, harmonics: int) -> tuple[list[str], dict]:
    """(header, columns) of the FORMATS.md sweep CSV."""
    from ..steady._harmonics import sweep_columns, sweep_header

    both = results["asym"] is not None and results["exact"] is not None
    header, cols = ["omega"], {"omega": np.asarray(omegas, dtype=float)}
    r = results["asym"]
    if r is not None:
        pre = "asym_" if both else ""
        header += sweep_header(harmonics, pre) + [f"{pre}valid", f"{pre}tire_tension"]
        cols.update(sweep_columns(r.harmonics, harmonics, pre))
        cols[f"{pre}valid"] = np.asarray(r.valid, dtype=float)
        cols[f"{pre}tire_tension"] = np.asarray(r.tire_tension, dtype=float)
    r = results["exact"]
    if r is not None:
        pre = "exact_" if both else ""
        flags = ["converged", "stable", "max_floquet", "tire_tension", "escaped"]
        header += sweep_header(harmonics, pre) + [pre + f for f in flags]
        cols.update(sweep_columns(r.harmonics, harmonics, pre))
        for f in flags:
            cols[pre + f] = np.asarray(getattr(r, f), dtype=float)
    return header, cols


def report_flags(results: dict) -> None:
    r = results["exact"]
    if r is not None:
        n = len(np.asarray(r.converged))
        bad = int(np.sum(~np.asarray(r.converged)))
        esc = int(np.sum(np.asarray(r.escaped)))
        uns = int(np.sum(np.asarray(r.converged) & ~np.asarray(r.stable)))
        ten = int(np.sum(np.asarray(r.tire_tension)))
        if esc:
            warn(
                f"{esc} of {n} points escape the tire potential well (no periodic orbit "
                "inside it): flagged escaped, coefficients NaN"
            )
        if bad - esc:
            warn(f"{bad - esc} of {n} points did not converge: flagged, coefficients NaN")
        if uns:
            warn(f"{uns} of {n} converged points are unstable (max |Floquet multiplier| > 1)")
        if ten:
            warn(
                f"the tire is in tension (x1 > 0) somewhere on the orbit at {ten} of {n} "
                "points; a real tire would lift off"
            )
    r = results["asym"]
    if r is not None:
        n = len(np.asarray(r.valid))
        inv = int(np.sum(~np.asarray(r.valid)))
        if inv:
            warn(
                f"the asymptotic expansion is flagged not valid at {inv} of {n} points "
                "(near a lightly damped resonance, tire tension or close to escape)"
            )


def plot_sweep(omegas, results: dict, path: str, *, z0: float, title: str = "qcar sweep") -> None:
    """First-harmonic amplitude of x1 and x2 against omega, methods overlaid; unstable
    (exact) and flagged points marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .._io import save_figure

    om = np.asarray(omegas, dtype=float)
    ref = z0 if z0 > 0 else 1.0
    fig, axes = plt.subplots(2, 1, figsize=(8, 7), sharex=True)
    span = om.max() / om.min() if om.size and om.min() > 0 else 1.0
    for i, (ax, name) in enumerate(
        zip(axes, ("x1 (tire elongation)", "x2 (sprung mass)"), strict=True)
    ):
        r = results["exact"]
        if r is not None:
            a = np.hypot(np.asarray(r.harmonics.cos)[:, i, 0], np.asarray(r.harmonics.sin)[:, i, 0])
            conv = np.asarray(r.converged)
            stab = np.asarray(r.stable)
            ax.plot(
                om,
                np.where(conv, a, np.nan) / ref,
                "-",
                color="C0",
                lw=1.5,
                label="exact (harmonic 1)",
            )
            if r.harmonics.cos.shape[-1] >= 2:
                a2 = np.hypot(
                    np.asarray(r.harmonics.cos)[:, i, 1], np.asarray(r.harmonics.sin)[:, i, 1]
                )
                ax.plot(
                    om,
                    np.where(conv, a2, np.nan) / ref,
                    "-",
                    color="C0",
                    lw=0.7,
                    alpha=0.6,
                    label="exact (harmonic 2)",
                )
            un = conv & ~stab
            if un.any():
                ax.plot(om[un], a[un] / ref, "x", color="C3", ms=5, label="exact: unstable")
            ten = np.asarray(r.tire_tension)
            if ten.any():
                ax.plot(om[ten], a[ten] / ref, ".", color="C1", ms=3, label="exact: tire tension")
            if (~conv).any():
                for x in om[~conv]:
                    ax.axvline(x, color="k", lw=0.3, alpha=0.3)
                ax.plot([], [], color="k", lw=0.5, label="exact: not converged / escaped")
        r = results["asym"]
        if r is not None:
            H = r.harmonics.cos.shape[-1]
            a = np.hypot(np.asarray(r.harmonics.cos)[:, i, 0], np.asarray(r.harmonics.sin)[:, i, 0])
            valid = np.asarray(r.valid)
            ax.plot(om, a / ref, "--", color="C2", lw=1.2, label=f"asymptotic (order {H})")
            if (~valid).any():
                ax.plot(
                    om[~valid],
                    a[~valid] / ref,
                    "o",
                    mfc="none",
                    color="C2",
                    ms=3,
                    alpha=0.6,
                    label="asymptotic: not valid",
                )
        ax.set_yscale("log")
        sym = name.split()[0]
        ax.set_ylabel(f"|{sym}| / z0" if z0 > 0 else f"|{sym}| [m]")
        ax.set_title(name, fontsize=10)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7, loc="best")
    if span > 20:
        axes[-1].set_xscale("log")
    axes[-1].set_xlabel("omega [rad/s]")
    fig.suptitle(f"{title}: z0 = {z0:g} m", fontsize=11)
    save_figure(fig, path)
    plt.close(fig)


def run(args) -> None:
    car = vehicle_from_args(args)
    z0 = _float(args.z0, "--z0")
    if z0 < 0:
        raise QcarInputError(f"--z0 {z0:g} must be non-negative (a phase shift is not an input)")
    order = _int(args.order, "--order", 1, 64)
    harmonics = _int(args.harmonics, "--harmonics", 1, 256)
    chunk = _int(args.chunk_size, "--chunk-size", 1)
    omegas = omegas_from_args(args)
    check_output_path(args.out)
    if args.plot:
        check_output_path(args.plot)
    results = compute(
        car,
        omegas,
        z0,
        method=args.method,
        order=order,
        harmonics=harmonics,
        exact_method=args.exact_method,
        chunk_size=chunk,
        quiet=args.quiet,
    )
    header, cols = sweep_table(omegas, results, harmonics)
    report_flags(results)
    write_csv(args.out, header, cols)
    if args.plot:
        plot_sweep(omegas, results, args.plot, z0=z0)
