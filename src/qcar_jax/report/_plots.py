"""Figures of the ``qcar`` outputs (PNG files).

matplotlib is a heavy optional dependency: each plotting function imports it when called
(through `_pyplot`, with the non-interactive Agg backend), so that importing the library
does not import it.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .._io import save_figure
from ..identify._channels import CHANNEL_UNITS
from ..identify._logs import Log
from ..identify._result import FitResult, fitted_channels


def _pyplot():
    """matplotlib.pyplot on the Agg backend (imported here: heavy optional dependency)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _plot_exact_sweep(ax, om, r, i: int, ref: float) -> None:
    """Exact sweep on ``ax``, channel ``i``: harmonics 1 and 2, unstable, tire-tension and
    unconverged points."""
    a = np.asarray(r.harmonics.amplitude(1))[:, i]
    conv = np.asarray(r.converged)
    stab = np.asarray(r.stable)
    _shade_airborne(ax, om, r)
    ax.plot(
        om,
        np.where(conv & stab, a, np.nan) / ref,
        "-",
        color="C0",
        lw=1.5,
        label="exact (harmonic 1), stable",
    )
    if r.harmonics.cos.shape[-1] >= 2:
        a2 = np.asarray(r.harmonics.amplitude(2))[:, i]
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
        ax.plot(om, np.where(un, a, np.nan) / ref, "--", color="C3", lw=1.5)
        ax.plot(om[un], a[un] / ref, "x", color="C3", ms=4, label="exact: unstable")
    ten = np.asarray(r.tire_tension)
    if ten.any():
        ax.plot(om[ten], a[ten] / ref, ".", color="C1", ms=3, label="exact: tire tension")
    if (~conv).any():
        for x in om[~conv]:
            ax.axvline(x, color="k", lw=0.3, alpha=0.3)
        ax.plot([], [], color="k", lw=0.5, label="exact: not converged / escaped")


def _shade_airborne(ax, om, r) -> None:
    """Shade the frequency bands where the wheel leaves the road (an exact sweep with
    unilateral contact: airborne fraction > 0), each run of points from its first to its
    last airborne frequency."""
    if getattr(r, "flight", None) is None:
        return
    air = np.nan_to_num(np.asarray(r.airborne_fraction, dtype=float)) > 0
    if not air.any():
        return
    edges = np.flatnonzero(np.diff(np.concatenate([[0], air.astype(int), [0]])))
    for k, (lo, hi) in enumerate(zip(edges[::2], edges[1::2] - 1, strict=True)):
        ax.axvspan(
            om[lo], om[hi], color="C1", alpha=0.15, lw=0,
            label="airborne: the wheel leaves the road" if k == 0 else None,
        )


def _plot_asymptotic_sweep(ax, om, r, i: int, ref: float) -> None:
    """Asymptotic sweep on ``ax``, channel ``i``: first harmonic, points not valid."""
    H = r.harmonics.cos.shape[-1]
    a = np.asarray(r.harmonics.amplitude(1))[:, i]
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


def plot_sweep(omegas, results: dict, path: str, *, z0: float, title: str = "qcar sweep") -> None:
    """Draw a sweep (`sweep_results` output) to the PNG ``path``: first-harmonic amplitude
    of x1 and x2 [/ z0, or m for z0 = 0] against omega [rad/s], methods overlaid; unstable
    (exact) and flagged points marked; log frequency axis for a span over 20."""
    plt = _pyplot()
    om = np.asarray(omegas, dtype=float)
    ref = z0 if z0 > 0 else 1.0
    fig, axes = plt.subplots(2, 1, figsize=(8, 7), sharex=True)
    span = om.max() / om.min() if om.size and om.min() > 0 else 1.0
    for i, (ax, name) in enumerate(
        zip(axes, ("x1 (tire elongation)", "x2 (sprung mass)"), strict=True)
    ):
        if results["exact"] is not None:
            _plot_exact_sweep(ax, om, results["exact"], i, ref)
        if results["asym"] is not None:
            _plot_asymptotic_sweep(ax, om, results["asym"], i, ref)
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


def plot_simulation(cols: dict, path: str, *, static=None) -> None:
    """Draw the ``qcar simulate`` columns (`simulation_table`) to the PNG ``path`` against
    t [s]: the road z, the tire deflection dx1 = x1 - x1s and the body displacement
    dx2 = x2 - x2s from the static equilibrium (x1s, x2s) [mm] (docs/model.md); the
    accelerations a1, a2 [m/s^2]; the tire load [kN]; with a ``contact`` column the airborne
    samples are shaded. ``static``: the car's
    ``static_equilibrium()`` (default: the first sample, where a simulation from rest in
    equilibrium on z(0) has x1 = x1s and x2 = x2s + z(0))."""
    plt = _pyplot()
    t = cols["t"]
    if static is None:
        x1s, x2s = float(cols["x1"][0]), float(cols["x2"][0] - cols["z"][0])
    else:
        x1s, x2s = float(static[0]), float(static[1])
    fig, ax = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    ax[0].plot(t, 1e3 * cols["z"], label="z (road)")
    ax[0].plot(t, 1e3 * (cols["x1"] - x1s), label="dx1 = x1 - x1s (tire deflection)")
    ax[0].plot(t, 1e3 * (cols["x2"] - x2s), label="dx2 = x2 - x2s (body)")
    ax[0].set_ylabel("from equilibrium [mm]")
    ax[0].legend(loc="upper right", fontsize=8)
    ax[1].plot(t, cols["a2"], label="a2 (body)")
    ax[1].plot(t, cols["a1"], label="a1 (wheel)", alpha=0.6)
    ax[1].set_ylabel("acceleration [m/s²]")
    ax[1].legend(loc="upper right", fontsize=8)
    ax[2].plot(t, cols["tire_force"] / 1e3, label="tire_force (tire load)")
    ax[2].axhline(0, color="k", lw=0.5)
    ax[2].set_ylabel("tire load [kN]")
    ax[2].set_xlabel("t [s]")
    if "contact" in cols:  # unilateral contact: shade the samples where the wheel flies
        air = np.asarray(cols["contact"]) == 0
        for a in ax:
            a.fill_between(
                t,
                0,
                1,
                where=air,
                transform=a.get_xaxis_transform(),
                color="0.85",
                lw=0,
                label="airborne" if a is ax[2] else None,
            )
        ax[2].legend(loc="upper right", fontsize=8)
    fig.suptitle("qcar simulate")
    save_figure(fig, path)
    plt.close(fig)


def plot_fit(res: FitResult, logs: Sequence[Log], path: str) -> None:
    """Draw a fit to the PNG ``path``: measured vs fitted channels (left) and residuals
    (right), per log and channel (at most 12 rows), in the channels' SI units; for an
    errors-in-variables fit first a row per log with the estimated ground profile against
    the measured z (left) and their difference (right)."""
    plt = _pyplot()
    prof = [(k, None, "z") for k in sorted(res.profile)] if res.profile else []
    rows = prof + [(k, i, c) for k, lg in enumerate(logs) for i, c in enumerate(lg.channels)]
    rows = rows[:12]
    fig, axes = plt.subplots(
        len(rows), 2, figsize=(11, 1.9 * len(rows) + 0.6), sharex="col", squeeze=False
    )
    models = {}
    for row, (k, i, c) in enumerate(rows):
        lg = logs[k]
        t = np.asarray(lg.t)
        if i is None:  # the profile row
            y, m, labels = np.asarray(lg.z), res.profile[k], ("measured z", "estimated profile")
        else:
            if k not in models:
                models[k] = fitted_channels(res, k)
            y, m, labels = np.asarray(lg.y[:, i]), models[k][:, i], ("measured", "fitted")
        ax, axr = axes[row]
        ax.plot(t, y, ".", ms=1.5, color="0.5", label=labels[0])
        ax.plot(t, m, "-", lw=0.8, color="C2" if i is None else "C0", label=labels[1])
        unit = CHANNEL_UNITS.get(c, "")
        ax.set_ylabel(f"{c} [{unit}]" + (f"\n{k}" if len(logs) > 1 else ""), fontsize=8)
        axr.plot(t, y - m, lw=0.5, color="C3")
        axr.axhline(0, color="k", lw=0.5)
        axr.set_ylabel(f"{'z - profile' if i is None else 'residual'} [{unit}]", fontsize=8)
        if row == 0 or (i is not None and row == len(prof)):
            ax.legend(loc="upper right", fontsize=7)
    axes[-1][0].set_xlabel("t [s]")
    axes[-1][1].set_xlabel("t [s]")
    fitted = ", ".join(f"{n} = {res.params[n]:.5g} ± {res.stderr[n]:.2g}" for n in res.fit)
    fig.suptitle(f"qcar fit ({res.estimator}): {fitted}", fontsize=9)
    save_figure(fig, path)
    plt.close(fig)


def plot_tuning(out: dict, path: str) -> None:
    """Draw a tune document (`tune_document`) to the PNG ``path``: the Pareto front
    (comfort metric [m/s^2] against RMS dynamic tire load [N], coloured by the comfort
    weight), the initial design, the optimum and its simulated metrics (±2 s.e.)."""
    plt = _pyplot()
    cm = out["objective"]["comfort_metric"]
    fig, ax = plt.subplots(figsize=(7, 5))
    pts = out["pareto"]
    if pts:
        x = [p["metrics"]["rms_tire_load"] for p in pts]
        y = [p["metrics"][cm] for p in pts]
        c = [p["weight"] for p in pts]
        ax.plot(x, y, "-", color="0.6", lw=1)
        sc = ax.scatter(x, y, c=c, cmap="viridis", s=18, zorder=3)
        fig.colorbar(sc, ax=ax, label="comfort weight W")
    ini, opt = out["initial"]["metrics"], out["optimum"]["metrics"]
    ax.plot(ini["rms_tire_load"], ini[cm], "s", color="tab:red", label="initial design", ms=8)
    ax.plot(
        opt["rms_tire_load"],
        opt[cm],
        "*",
        color="tab:orange",
        ms=14,
        mec="k",
        label="optimum",
        zorder=4,
    )
    if out["validated"]:
        v, se = out["validated"], out["validated_stderr"]
        ax.errorbar(
            v["rms_tire_load"],
            v[cm],
            xerr=2 * se["rms_tire_load"],
            yerr=2 * se[cm],
            fmt="o",
            mfc="none",
            color="k",
            label="optimum, simulated (±2 s.e.)",
        )
    ax.set_xlabel("RMS dynamic tire load [N]")
    ax.set_ylabel(f"{cm} [m/s²]")
    cons = ", ".join(f"{k} ≤ {v['limit']:.3g}" for k, v in out["constraints"].items())
    ax.set_title(f"qcar tune: {out['road']['spec']}" + (f"\n{cons}" if cons else ""), fontsize=10)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    save_figure(fig, path)
    plt.close(fig)
