"""The continued branch (`continuation`) as a CSV table, warnings and a figure.

``qcar sweep --continuation`` writes these (docs/formats.md, "Continuation CSV"; the
figure: stable parts solid, unstable dashed, folds circled).
"""

from __future__ import annotations

import numpy as np

from .._io import save_figure
from ..steady._continuation import Branch
from ._sweep import sweep_columns, sweep_header

#: the flag columns after the coefficients, in this order (booleans as 0/1)
BRANCH_FLAGS = ("max_floquet", "stable", "converged", "harmonics_used", "tail", "fold")


def branch_table(b: Branch, harmonics: int) -> tuple[list[str], dict]:
    """(header, columns) of the continuation CSV: ``omega`` [rad/s] in branch order (it
    goes back and forth through the folds), the coefficients of xi [m] as in the sweep
    CSV (`sweep_header`), then ``max_floquet``, ``stable``, ``converged`` (0/1),
    ``harmonics_used`` (the truncation of the point), ``tail`` (its tail ratio) and
    ``fold`` (1 at the points where d omega/ds changes sign)."""
    n = len(b.omega)
    fold = np.zeros(n)
    fold[np.asarray(b.folds, dtype=int)] = 1.0
    cols = {"omega": np.asarray(b.omega, dtype=float)}
    cols.update(sweep_columns(b.harmonics, harmonics))
    cols.update(
        max_floquet=np.asarray(b.max_floquet, dtype=float),
        stable=np.asarray(b.stable, dtype=float),
        converged=np.asarray(b.converged, dtype=float),
        harmonics_used=np.asarray(b.harmonics_used, dtype=float),
        tail=np.asarray(b.tail, dtype=float),
        fold=fold,
    )
    return ["omega", *sweep_header(harmonics), *BRANCH_FLAGS], cols


def branch_warnings(b: Branch, omega_stop: float) -> list[str]:
    """Warning lines (no prefix) for a branch: unresolved points, a branch that stopped
    before ``omega_stop`` [rad/s]."""
    out = []
    bad = ~np.asarray(b.converged)
    if bad.any():
        w = np.asarray(b.omega)[bad]
        out.append(
            f"{int(bad.sum())} of {len(bad)} branch points are not resolved even at the "
            f"largest truncation (omega {w.min():.4g} to {w.max():.4g} rad/s; converged = 0 "
            "in the CSV): not trusted orbits"
        )
    om = np.asarray(b.omega)
    go_up = om[-1] >= om[0] if om.size > 1 else True
    if om.size and ((om.max() < omega_stop) if go_up else (om.min() > omega_stop)):
        out.append(
            f"the branch stopped at omega = {om[-1]:.6g} rad/s before {omega_stop:.6g} "
            "(step too small or --max-points reached)"
        )
    return out


def plot_branch(b: Branch, path: str, *, z0: float, title: str = "qcar sweep --continuation"):
    """Draw the branch to the PNG ``path``: first-harmonic amplitude of x1 and x2 [/ z0]
    against omega [rad/s] along the branch, stable parts solid, unstable dashed,
    unresolved points crossed, folds circled."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    om = np.asarray(b.omega, dtype=float)
    ref = z0 if z0 > 0 else 1.0
    amp = np.asarray(b.harmonics.amplitude(1)) / ref  # (n, 2)
    st, conv = np.asarray(b.stable), np.asarray(b.converged)
    folds = np.asarray(b.folds, dtype=int)
    fig, axes = plt.subplots(2, 1, figsize=(8, 7), sharex=True)
    for i, (ax, name) in enumerate(
        zip(axes, ("x1 (tire elongation)", "x2 (sprung mass)"), strict=True)
    ):
        a = amp[:, i]
        # segments joined at the change of stability (both ends drawn)
        s_on = st | np.r_[st[1:], False]
        u_on = (conv & ~st) | np.r_[(conv & ~st)[1:], False]
        ax.plot(om, np.where(s_on, a, np.nan), "-", color="C0", lw=1.8, label="stable")
        ax.plot(om, np.where(u_on, a, np.nan), "--", color="C3", lw=1.5, label="unstable")
        if (~conv).any():
            ax.plot(om[~conv], a[~conv], "x", color="k", ms=5, label="not resolved")
        if folds.size:
            ax.plot(om[folds], a[folds], "o", mfc="none", color="k", ms=9, label="folds")
        sym = name.split()[0]
        ax.set_ylabel(f"|{sym}| / z0 (harmonic 1)" if z0 > 0 else f"|{sym}| [m]")
        ax.set_title(name, fontsize=10)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7, loc="best")
    axes[-1].set_xlabel("omega [rad/s]")
    fig.suptitle(f"{title}: z0 = {z0:g} m", fontsize=11)
    save_figure(fig, path)
    plt.close(fig)
