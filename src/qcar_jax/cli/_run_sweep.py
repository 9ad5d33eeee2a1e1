"""`qcar sweep`: steady-state frequency sweep for z = z0 cos(omega t), to CSV.

The work; the options are in `_cmd_sweep`."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from .._errors import QcarInputError
from .._io import write_csv
from ..report import (
    branch_table,
    branch_warnings,
    plot_branch,
    plot_sweep,
    sweep_results,
    sweep_table,
    sweep_warnings,
)
from ..steady._continuation import continuation
from ._common import warn
from ._inputs import vehicle_from_args
from ._outputs import check_output_path

MAX_POINTS = 10_000_000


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


def run(args) -> None:
    car = vehicle_from_args(args)
    z0 = _float(args.z0, "--z0")
    if z0 < 0:
        raise QcarInputError(f"--z0 {z0:g} must be non-negative (a phase shift is not an input)")
    order = _int(args.order, "--order", 1, 64)
    harmonics = _int(args.harmonics, "--harmonics", 1, 256)
    chunk = _int(args.chunk_size, "--chunk-size", 1)
    if args.continuation:
        return run_continuation(args, car, z0, harmonics)
    omegas = omegas_from_args(args)
    check_output_path(args.out)
    check_output_path(args.plot, "--plot")
    results = sweep_results(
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
    for w in sweep_warnings(results):
        warn(w)
    write_csv(args.out, header, cols)
    if args.plot:
        plot_sweep(omegas, results, args.plot, z0=z0)


def continuation_range(args) -> tuple[float, float]:
    """(START, STOP) [rad/s] of ``--omega START:STOP`` for ``--continuation``."""
    if args.omega_file is not None or args.omega is None:
        raise QcarInputError("--continuation needs --omega START:STOP (e.g. 50:75)")
    if args.log:
        raise QcarInputError("--log does not apply to --continuation")
    parts = args.omega.split(":")
    if len(parts) != 2:
        raise QcarInputError(
            f"--omega {args.omega!r}: with --continuation give START:STOP (the branch "
            "chooses its own points; the step is --ds)"
        )
    unit = 2 * np.pi if args.hz else 1.0
    lo, hi = (_float(x, f"--omega {n}") for x, n in zip(parts, ("START", "STOP"), strict=True))
    for name, v in (("START", lo), ("STOP", hi)):
        if v <= 0:
            raise QcarInputError(f"--omega {name} {v:g} must be positive")
    if lo == hi:
        raise QcarInputError(f"--omega START and STOP are equal ({lo:g})")
    return lo * unit, hi * unit


def run_continuation(args, car, z0: float, harmonics: int) -> None:
    """``qcar sweep --continuation``: the branch CSV (and figure) of `continuation`."""
    if args.method != "exact" or args.exact_method == "shooting":
        raise QcarInputError(
            "--continuation follows the harmonic-balance orbit: use --method exact"
        )
    if car.contact == "unilateral":
        raise QcarInputError(
            "--continuation supports the bilateral tire only (harmonic balance); "
            "use a grid sweep for --contact unilateral"
        )
    if z0 <= 0:
        raise QcarInputError(f"--z0 {z0:g} must be positive for --continuation")
    start, stop = continuation_range(args)
    ds = _float(args.ds, "--ds")
    ds_max = _float(args.ds_max, "--ds-max")
    if ds <= 0 or ds_max < ds:
        raise QcarInputError(f"--ds {ds:g} must be positive and at most --ds-max {ds_max:g}")
    max_points = _int(args.max_points, "--max-points", 2, 1_000_000)
    check_output_path(args.out)
    check_output_path(args.plot, "--plot")
    b = continuation(
        car, z0, start, stop, harmonics=harmonics, ds=ds, ds_max=ds_max, max_points=max_points
    )
    header, cols = branch_table(b, harmonics)
    for w in branch_warnings(b, stop):
        warn(w)
    write_csv(args.out, header, cols)
    if args.plot:
        plot_branch(b, args.plot, z0=z0)
