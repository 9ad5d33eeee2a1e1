"""Frequency sweeps as tables and text: the docs/formats.md sweep CSV, the flag warnings, the
demo summary.

A sweep result set is the dict ``{"asym": AsymptoticSteadyState or None, "exact":
PeriodicSteadyState or None}`` of `sweep_results` (batch shape (N,) over the frequencies).
Coefficients are measured from the static equilibrium (xi = x - xs), [m]:
``xi(t) = mean + sum_k (c_k cos k omega t + s_k sin k omega t)``.
"""

from __future__ import annotations

import numpy as np

from ..model._car import QuarterCar
from ..model._equations import LIFT_OFF_HINT
from ..model._normal_form import normal_form
from ..steady._asymptotic import asymptotic_sweep
from ..steady._harmonics import Harmonics
from ..steady._sweep import exact_sweep

EXACT_FLAGS = ("converged", "stable", "max_floquet", "tire_tension", "escaped")
ASYMPTOTIC_FLAGS = ("valid", "tire_tension")
#: the sweep CSV column of the closed form's lift-off onset amplitude z0 [m]
LIFTOFF_COLUMN = "closed_form_liftoff_z0"


def sweep_results(
    car: QuarterCar,
    omegas,
    z0: float,
    *,
    method: str,
    order: int,
    harmonics: int,
    exact_method: str | None = None,
    chunk_size: int = 2048,
    quiet: bool = False,
) -> dict:
    """Run the sweep(s) of ``method`` (``"asymptotic"``, ``"exact"`` or ``"both"``) for
    z = z0 cos(omega t), z0 [m], omegas [rad/s]; returns ``{"asym": ..., "exact": ...}``
    (None for a method not run). ``order``: asymptotic order N; ``harmonics``: H of the
    exact solution; ``exact_method`` None: the default of the car's contact model
    (harmonic balance; shooting with the switches located for unilateral contact);
    ``quiet`` turns the exact sweep's progress bar off. The dict also holds ``"contact"``
    (the car's contact model)."""
    out = {"asym": None, "exact": None, "contact": car.contact}
    if method in ("asymptotic", "both"):
        out["asym"] = asymptotic_sweep(car, np.asarray(omegas), z0, order=order, liftoff=True)
    if method in ("exact", "both"):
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


def sweep_header(H: int, prefix: str = "") -> list[str]:
    """Sweep CSV column names of docs/formats.md (without ``omega`` and flags):
    ``x1_mean, x1_c1, x1_s1, ..., x1_sH, x2_mean, ..., x2_sH``, each with ``prefix``."""
    cols = []
    for ch in ("x1", "x2"):
        cols.append(f"{prefix}{ch}_mean")
        for k in range(1, H + 1):
            cols += [f"{prefix}{ch}_c{k}", f"{prefix}{ch}_s{k}"]
    return cols


def sweep_columns(h: Harmonics, H: int, prefix: str = "") -> dict[str, np.ndarray]:
    """{column: values [m]} for a batch of `Harmonics` (batch shape (N,)), H harmonics
    (missing harmonics are written as 0); names as in `sweep_header`."""
    mean, cos, sin = (np.asarray(a) for a in (h.mean, h.cos, h.sin))
    Hh = cos.shape[-1]
    out = {}
    for i, ch in enumerate(("x1", "x2")):
        out[f"{prefix}{ch}_mean"] = mean[:, i]
        for k in range(1, H + 1):
            c = cos[:, i, k - 1] if k <= Hh else np.zeros(len(mean))
            s = sin[:, i, k - 1] if k <= Hh else np.zeros(len(mean))
            out[f"{prefix}{ch}_c{k}"] = c
            out[f"{prefix}{ch}_s{k}"] = s
    return out


def sweep_table(omegas, results: dict, harmonics: int) -> tuple[list[str], dict]:
    """(header, columns) of the docs/formats.md sweep CSV for `sweep_results` output:
    ``omega`` [rad/s], then per method its coefficients (`sweep_header`) and flags
    (asymptotic: valid, tire_tension; exact: converged, stable, max_floquet,
    tire_tension, escaped; booleans as 0/1). With both methods, prefixes asym_ / exact_."""
    both = results["asym"] is not None and results["exact"] is not None
    header, cols = ["omega"], {"omega": np.asarray(omegas, dtype=float)}
    for key, pre, flags in (
        ("asym", "asym_", ASYMPTOTIC_FLAGS),
        ("exact", "exact_", EXACT_FLAGS),
    ):
        r = results[key]
        if r is None:
            continue
        pre = pre if both else ""
        header += sweep_header(harmonics, pre) + [pre + f for f in flags]
        cols.update(sweep_columns(r.harmonics, harmonics, pre))
        for f in flags:
            cols[pre + f] = np.asarray(getattr(r, f), dtype=float)
        if key == "asym" and r.expansion.liftoff_z0 is not None:
            # the closed form's lift-off onset amplitude [m] at each omega (docs/formats.md)
            header.append(LIFTOFF_COLUMN)
            cols[LIFTOFF_COLUMN] = np.asarray(r.expansion.liftoff_z0, dtype=float)
        if key == "exact" and results.get("contact") == "unilateral":
            # fraction of the period with the wheel off the road (docs/sweeps.md)
            header.append(pre + "airborne_fraction")
            cols[pre + "airborne_fraction"] = np.asarray(r.airborne_fraction, dtype=float)
    return header, cols


def sweep_warnings(results: dict) -> list[str]:
    """The warnings (text, one per line, no prefix) a sweep's flags call for: escaped,
    unconverged, unstable and tire-tension points of the exact sweep, points where the
    asymptotic expansion is flagged not valid."""
    lines = []
    r = results["exact"]
    if r is not None:
        n = len(np.asarray(r.converged))
        bad = int(np.sum(~np.asarray(r.converged)))
        esc = int(np.sum(np.asarray(r.escaped)))
        uns = int(np.sum(np.asarray(r.converged) & ~np.asarray(r.stable)))
        ten = int(np.sum(np.asarray(r.tire_tension)))
        if esc:
            lines.append(
                f"{esc} of {n} points escape the tire potential well (no periodic orbit "
                "inside it): flagged escaped, coefficients NaN"
            )
        if bad - esc:
            lines.append(f"{bad - esc} of {n} points did not converge: flagged, coefficients NaN")
        if uns:
            lines.append(
                f"{uns} of {n} converged points are unstable (max |Floquet multiplier| > 1)"
            )
        fly = int(np.sum(np.nan_to_num(np.asarray(r.airborne_fraction)) > 0))
        if fly:
            lines.append(
                f"the wheel leaves the road at {fly} of {n} points (largest airborne fraction "
                f"{np.nanmax(np.asarray(r.airborne_fraction)):.3f} of the period)"
            )
        if ten:
            lines.append(
                f"the tire is in tension (x1 > 0) somewhere on the orbit at {ten} of {n} "
                f"points; {LIFT_OFF_HINT}"
            )
    r = results["asym"]
    if r is not None:
        n = len(np.asarray(r.valid))
        inv = int(np.sum(~np.asarray(r.valid)))
        if inv:
            lines.append(
                f"the asymptotic expansion is flagged not valid at {inv} of {n} points "
                "(near a lightly damped resonance, tire tension or close to escape)"
            )
    return lines


def _first_harmonic_gain(r, z0: float) -> np.ndarray:
    """|first harmonic| / z0 of x1 and x2, shape (N, 2)."""
    h = r.harmonics
    return np.hypot(np.asarray(h.cos)[..., 0], np.asarray(h.sin)[..., 0]) / z0


def _row_flags(ex, valid, i: int) -> str:
    flags = []
    if not ex.converged[i]:
        flags.append("not converged")
    elif not ex.stable[i]:
        flags.append("UNSTABLE")
    if ex.tire_tension[i]:
        flags.append("tire tension")
    if not valid[i]:
        flags.append("asym not valid")
    return ", ".join(flags)


def sweep_summary(car: QuarterCar, omegas, results: dict, z0: float) -> list[str]:
    """A short text report (lines, no newline) of a sweep by both methods, as ``qcar demo``
    prints it: the linear natural frequencies [rad/s], a table of |x1|/z0, |x2|/z0 (exact
    and asymptotic first harmonic) with max |Floquet multiplier| and flags at a few
    frequencies and the peaks, the peaks, the largest asymptotic-vs-exact relative
    difference where valid, and the exact sweep's flag counts."""
    nf = normal_form(car)
    om = np.asarray(omegas)
    ex, asy = results["exact"], results["asym"]
    a_ex, a_as = _first_harmonic_gain(ex, z0), _first_harmonic_gain(asy, z0)  # (N, 2)
    valid = np.asarray(asy.valid)
    ib, iw = int(np.nanargmax(a_ex[:, 1])), int(np.nanargmax(a_ex[:, 0]))
    lines = [
        f"  linear natural frequencies about equilibrium: omega1 = {float(nf.omega[0]):.3f}, "
        f"omega2 = {float(nf.omega[1]):.3f} rad/s (kappa/k1 = {float(nf.static[2] / car.k1):.3f})",
        "   omega    |x1|/z0 exact  asym   |x2|/z0 exact  asym   max|Floquet|  flags",
    ]
    rows = sorted(set(np.linspace(0, len(om) - 1, 9).astype(int).tolist() + [ib, iw]))
    for i in rows:
        lines.append(
            f"  {om[i]:7.2f}   {a_ex[i, 0]:10.4f} {a_as[i, 0]:8.4f}   {a_ex[i, 1]:10.4f} "
            f"{a_as[i, 1]:8.4f}   {float(ex.max_floquet[i]):10.4f}   {_row_flags(ex, valid, i)}"
        )
    lines.append(
        f"  peaks (exact): body bounce |x2|/z0 = {a_ex[ib, 1]:.3f} at {om[ib]:.2f} rad/s, "
        f"wheel hop |x1|/z0 = {a_ex[iw, 0]:.3f} at {om[iw]:.2f} rad/s"
    )
    ok = valid & np.asarray(ex.converged)
    if ok.any():
        err = np.max(np.abs(a_as[ok] - a_ex[ok]) / np.maximum(a_ex[ok], 1e-12))
        lines.append(
            f"  asymptotic (order {asy.harmonics.cos.shape[-1]}) vs exact first harmonic, where "
            f"valid ({int(ok.sum())} points): max relative difference {err:.2e}"
        )
    lines.append(
        f"  exact: {int(np.sum(ex.converged))}/{len(om)} converged, "
        f"{int(np.sum(ex.converged & ~ex.stable))} unstable, "
        f"{int(np.sum(ex.tire_tension))} with tire tension"
    )
    return lines
