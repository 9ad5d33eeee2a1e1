"""Where the closed form holds: the asymptotic steady state against the exact one.

Figures (PNG, written to --out-dir, default experiments/out):

1. ``truncation_error.png``: RMS error of the order-N expansion (N = 1..4) against z0,
   log-log, with the fitted slopes (expected N + 1), at two frequencies.
2. ``sweep_orders.png``: frequency sweeps of orders 1-3 against the exact steady state
   (first harmonic of x1 and x2, mean shift of x1, second harmonic of x1), invalid
   points of the order-3 series marked.
3. ``paper_vs_corrected.png``: the paper's expansion about x = 0 (gravity as an O(eps)
   force, tire stiffness k1) against the expansion about the true equilibrium and the
   exact response, for the passenger car and the strongly softening tire.
4. ``backbone.png``: the multiple-scales backbones omega_j + kappa_j A^2 (about the
   equilibrium and the paper's about x = 0) against the frequency of free oscillations of
   the exact undamped system (periodic orbits by shooting, scipy DOP853).
5. ``frequency_response.png``: light damping near wheel hop: the multiple-scales
   frequency-response curve (both branches, folds) against exact up- and down-sweeps.

The exact periodic steady state is computed here independently of qcar_jax by
collocation harmonic balance on paper eq (3) (NumPy, Newton, continuation in omega).
A summary is printed; the last line is JSON.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402
import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from scipy.integrate import solve_ivp  # noqa: E402

from qcar_jax import (  # noqa: E402
    QuarterCar,
    asymptotic_sweep,
    backbone,
    fold_points,
    resonance_parameters,
    response_curve,
)
from qcar_jax._io import save_figure  # noqa: E402


# --------------------------------------------------------------------------- exact
def _static(p):
    W = (p["m1"] + p["m2"]) * p["g"]
    x1s = -2 * W / (p["k1"] + np.sqrt(p["k1"] ** 2 - 4 * p["mu1"] * W))
    return x1s, x1s - p["m2"] * p["g"] / p["k2"]


class HarmonicBalance:
    """Exact periodic steady state of paper eq (3) by collocation (nt points a period)."""

    def __init__(self, p, nt=64):
        self.p, self.nt = p, nt
        self.xs = _static(p)
        m1, m2, k1, k2, mu1, g = (p[k] for k in ("m1", "m2", "k1", "k2", "mu1", "g"))
        x1s, x2s = self.xs
        self.r1 = k2 * (x2s - x1s) - k1 * x1s - mu1 * x1s**2 - m1 * g
        self.r2 = -k2 * (x2s - x1s) - m2 * g
        kk = np.fft.fftfreq(nt, 1.0 / nt)
        kk1 = kk.copy()
        kk1[nt // 2] = 0.0
        E = np.fft.fft(np.eye(nt), axis=0)
        self.D1u = np.real(np.fft.ifft(1j * kk1[:, None] * E, axis=0))  # per unit omega
        self.D2u = np.real(np.fft.ifft(-(kk**2)[:, None] * E, axis=0))
        self.u = None

    def solve(self, omega, z0, u0=None):
        p, nt = self.p, self.nt
        m1, m2, k1, k2, c2, mu1 = (p[k] for k in ("m1", "m2", "k1", "k2", "c2", "mu1"))
        x1s = self.xs[0]
        D1, D2 = omega * self.D1u, omega**2 * self.D2u
        th = 2 * np.pi * np.arange(nt) / nt
        z, zd, zdd = z0 * np.cos(th), -z0 * omega * np.sin(th), -z0 * omega**2 * np.cos(th)
        Ks = k2 * np.eye(nt) + c2 * D1
        u = np.zeros(2 * nt) if u0 is None else u0.copy()
        self.converged = False
        for _ in range(60):
            a, b = u[:nt], u[nt:]
            s = k2 * (b - a - z) + c2 * (D1 @ (b - a) - zd)
            R = np.concatenate(
                [
                    m1 * (D2 @ a + zdd) - s + k1 * a + mu1 * (2 * x1s * a + a * a) - self.r1,
                    m2 * (D2 @ b) + s - self.r2,
                ]
            )
            J11 = m1 * D2 + Ks + np.diag(k1 + mu1 * (2 * x1s + 2 * a))
            J = np.block([[J11, -Ks], [-Ks, m2 * D2 + Ks]])
            du = np.linalg.solve(J, -R)
            u = u + du
            if np.max(np.abs(du)) <= 1e-11 * max(np.max(np.abs(u)), 1e-300):
                self.converged = True
                break
        return u

    def coeffs(self, u, H=3):
        """mean (2,), cos (2, H), sin (2, H) of xi."""
        nt = self.nt
        xi = u.reshape(2, nt)
        th = 2 * np.pi * np.arange(nt) / nt
        k = np.arange(1, H + 1)[:, None]
        return xi.mean(1), 2 * xi @ np.cos(k * th).T / nt, 2 * xi @ np.sin(k * th).T / nt

    def sweep(self, omegas, z0):
        """Continuation in omega (each solve starts from the previous converged one);
        points where Newton does not converge are NaN."""
        out, u = [], None
        nan = [np.full(2, np.nan), np.full((2, 3), np.nan), np.full((2, 3), np.nan)]
        for w in omegas:
            v = self.solve(w, z0, u)
            if not self.converged:  # e.g. past a fold: restart from rest
                v = self.solve(w, z0, None)
            if self.converged:
                u = v
                out.append(self.coeffs(v))
            else:
                out.append(nan)
        return [np.array(a) for a in zip(*out, strict=True)]


def nnm(p, mode, amp):
    """(frequency, first-harmonic tire amplitude) of the exact undamped free periodic orbit
    continuing mode ``mode`` from a turning point with dominant coordinate = amp."""
    m1, m2, k1, k2, mu1 = (p[k] for k in ("m1", "m2", "k1", "k2", "mu1"))
    x1s, x2s = _static(p)
    r1 = k2 * (x2s - x1s) - k1 * x1s - mu1 * x1s**2 - m1 * p["g"]
    r2 = -k2 * (x2s - x1s) - m2 * p["g"]

    def rhs(t, y):
        a, b, va, vb = y
        s = k2 * (b - a)
        return [va, vb, (s - k1 * a - mu1 * (2 * x1s * a + a * a) + r1) / m1, (-s + r2) / m2]

    kap = k1 + 2 * mu1 * x1s
    lam, V = np.linalg.eig(np.diag([1 / m1, 1 / m2]) @ np.array([[kap + k2, -k2], [-k2, k2]]))
    o = np.argsort(lam)
    lam, V = lam[o], V[:, o]
    j, dom = mode - 1, (1 if mode == 1 else 0)
    x = np.array([V[1 - dom, j] / V[dom, j] * amp, np.pi / np.sqrt(lam[j])])

    def shoot(x):
        y0 = np.zeros(4)
        y0[dom], y0[1 - dom] = amp, x[0]
        return solve_ivp(rhs, (0, x[1]), y0, method="DOP853", rtol=1e-12, atol=1e-16).y[2:, -1]

    for _ in range(20):
        F = shoot(x)
        J = np.zeros((2, 2))
        for i in range(2):
            h = 1e-7 * (abs(x[i]) + 1e-6)
            d = np.zeros(2)
            d[i] = h
            J[:, i] = (shoot(x + d) - shoot(x - d)) / (2 * h)
        step = np.linalg.solve(J, -F)
        x = x + step
        if abs(step[1]) < 1e-14 * x[1]:
            break
    T = 2 * x[1]
    y0 = np.zeros(4)
    y0[dom], y0[1 - dom] = amp, x[0]
    ts = np.linspace(0, T, 257)[:-1]
    sol = solve_ivp(rhs, (0, T), y0, method="DOP853", rtol=1e-12, atol=1e-16, t_eval=ts)
    w = 2 * np.pi / T
    return w, np.hypot(
        2 * np.mean(sol.y[0] * np.cos(w * ts)), 2 * np.mean(sol.y[0] * np.sin(w * ts))
    )


# --------------------------------------------------------------------------- figures
def fig_truncation(car, out, summary):
    p = car.to_dict()
    hb = HarmonicBalance(p)
    z0s = np.geomspace(1e-3, 2e-2, 8)
    th = 2 * np.pi * np.arange(hb.nt) / hb.nt
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), sharey=True)
    slopes = {}
    for ax, om in zip(axes, (20.0, 50.0), strict=True):
        refs = [hb.solve(om, z).reshape(2, hb.nt) for z in z0s]
        for N in range(1, 5):
            r = asymptotic_sweep(car, jnp.full(len(z0s), om), jnp.asarray(z0s), order=N)
            h = r.harmonics
            k = np.arange(1, N + 1)[:, None]
            ev = (
                np.asarray(h.mean)[..., None]
                + np.einsum("bik,kt->bit", np.asarray(h.cos), np.cos(k * th))
                + np.einsum("bik,kt->bit", np.asarray(h.sin), np.sin(k * th))
            )
            err = np.array([np.sqrt(np.mean((ev[i] - refs[i]) ** 2)) for i in range(len(z0s))])
            sl = np.polyfit(np.log(z0s[:5]), np.log(err[:5]), 1)[0]
            slopes[f"omega{om:g}_N{N}"] = sl
            ax.loglog(z0s, err, "o-", label=f"order {N}: slope {sl:.3f} (expected {N + 1})")
        ax.set_title(f"passenger, omega = {om:g} rad/s")
        ax.set_xlabel("road amplitude z0 [m]")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    axes[0].set_ylabel("RMS error of (xi1, xi2) over a period [m]")
    fig.suptitle(
        "Truncation error of the regular expansion about the equilibrium "
        "(slopes fitted on z0 <= 6 mm)"
    )
    save_figure(fig, out / "truncation_error.png")
    plt.close(fig)
    summary["truncation_slopes"] = slopes


def fig_sweep(car, out, summary):
    p = car.to_dict()
    z0 = 0.01
    om = np.linspace(3.0, 120.0, 160)
    mean, cos, sin = HarmonicBalance(p).sweep(om, z0)
    fig, axes = plt.subplots(2, 2, figsize=(11, 7.5))
    ex1 = np.hypot(cos[:, 0, 0], sin[:, 0, 0])
    ex2 = np.hypot(cos[:, 1, 0], sin[:, 1, 0])
    axes[0, 0].semilogy(om, ex1 / z0, "k-", lw=3, alpha=0.4, label="exact")
    axes[0, 1].semilogy(om, ex2 / z0, "k-", lw=3, alpha=0.4, label="exact")
    axes[1, 0].plot(om, mean[:, 0] * 1e3, "k-", lw=3, alpha=0.4, label="exact")
    axes[1, 1].semilogy(
        om, np.hypot(cos[:, 0, 1], sin[:, 0, 1]) * 1e3, "k-", lw=3, alpha=0.4, label="exact"
    )
    worst = {}
    for N, st in ((1, ":"), (2, "--"), (3, "-")):
        r = asymptotic_sweep(car, jnp.asarray(om), z0, order=N)
        h = r.harmonics
        a1 = np.asarray(h.amplitude(1))
        axes[0, 0].semilogy(om, a1[:, 0] / z0, st, label=f"order {N}")
        axes[0, 1].semilogy(om, a1[:, 1] / z0, st, label=f"order {N}")
        axes[1, 0].plot(om, np.asarray(h.mean[:, 0]) * 1e3, st, label=f"order {N}")
        if N >= 2:
            axes[1, 1].semilogy(om, np.asarray(h.amplitude(2)[:, 0]) * 1e3, st, label=f"order {N}")
        worst[f"order{N}_x1_first_harmonic_max_rel_err"] = float(np.max(np.abs(a1[:, 0] / ex1 - 1)))
        if N == 3:
            bad = ~np.asarray(r.valid)
            for ax in axes.ravel():
                for w in om[bad]:
                    ax.axvspan(w - 0.4, w + 0.4, color="r", alpha=0.08, lw=0)
            worst["order3_invalid_points"] = int(bad.sum())
    axes[0, 0].set_ylabel("|x1| first harmonic / z0")
    axes[0, 1].set_ylabel("|x2| first harmonic / z0")
    axes[1, 0].set_ylabel("mean shift of x1 [mm]")
    axes[1, 1].set_ylabel("|x1| second harmonic [mm]")
    for ax in axes.ravel():
        ax.set_xlabel("omega [rad/s]")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(
        f"passenger, z0 = {z0 * 1e3:g} mm: orders 1-3 vs exact "
        "(red bands: order-3 'valid' flag false)"
    )
    save_figure(fig, out / "sweep_orders.png")
    plt.close(fig)
    summary.update(worst)


def fig_paper(out, summary):
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    for ax, name, z0 in zip(axes, ("passenger", "nonlinear-tire"), (0.005, 0.0005), strict=True):
        car = QuarterCar.preset(name)
        om = np.linspace(20.0, 110.0, 150)
        _, cos, sin = HarmonicBalance(car.to_dict()).sweep(om, z0)
        ex = np.hypot(cos[:, 0, 0], sin[:, 0, 0])
        ax.semilogy(om, ex / z0, "k-", lw=3, alpha=0.4, label="exact")
        for about, N, st in (("equilibrium", 3, "-"), ("origin", 1, ":"), ("origin", 3, "--")):
            r = asymptotic_sweep(car, jnp.asarray(om), z0, order=N, about=about)
            a = np.asarray(r.harmonics.amplitude(1)[:, 0])
            lab = {"equilibrium": "about equilibrium", "origin": "paper: about x = 0"}[about]
            ax.semilogy(om, a / z0, st, label=f"{lab}, order {N}")
            summary[f"{name}_{about}_order{N}_max_rel_err"] = float(np.max(np.abs(a / ex - 1)))
        w_eq = float(car.linear_frequencies()[1])
        w_or = float(car.linear_frequencies("origin")[1])
        ax.axvline(w_eq, color="C0", alpha=0.3)
        ax.axvline(w_or, color="C1", alpha=0.3)
        ax.set_title(
            f"{name}, z0 = {z0 * 1e3:g} mm: wheel hop {w_eq:.1f} vs paper {w_or:.1f} rad/s"
        )
        ax.set_xlabel("omega [rad/s]")
        ax.set_ylabel("|x1| first harmonic / z0")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    save_figure(fig, out / "paper_vs_corrected.png")
    plt.close(fig)


def fig_backbone(car, out, summary):
    car0 = car.replace(c2=0.0)
    p = car0.to_dict()
    rp = resonance_parameters(car0)
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    for ax, mode, amps in zip(
        axes, (1, 2), (np.linspace(0.005, 0.08, 10), np.linspace(0.0005, 0.012, 10)), strict=True
    ):
        j = mode - 1
        res = np.array([nnm(p, mode, a) for a in amps])
        A = res[:, 1]
        Ag = np.linspace(0, A.max() * 1.05, 100)
        w_j = float(rp.omega[j])
        ax.plot(res[:, 0] - w_j, A * 1e3, "ko", label="exact free oscillation (c2 = 0)")
        k_eq = float(backbone(car0)[j])
        ax.plot(
            k_eq * Ag**2, Ag * 1e3, "-", label=f"backbone about equilibrium, kappa = {k_eq:.4g}"
        )
        rpo = resonance_parameters(car0, "origin")
        k_or = float(backbone(car0, "origin")[j])
        ax.plot(
            k_or * Ag**2,
            Ag * 1e3,
            "--",
            label=f"paper (about x = 0), kappa = {k_or:.4g},\n"
            f"  and its omega_{mode} = {float(rpo.omega[j]):.2f} vs {w_j:.2f} rad/s",
        )
        ax.set_xlabel(
            f"frequency shift omega - omega_{mode} [rad/s] (each from its own omega_{mode})"
        )
        ax.set_ylabel("first-harmonic tire deflection A [mm]")
        ax.set_title(f"mode {mode} ({'body bounce' if mode == 1 else 'wheel hop'})")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
        fit = np.polyfit(A**2, res[:, 0] - float(rp.omega[j]), 2)
        summary[f"backbone_mode{mode}_theory"] = k_eq
        summary[f"backbone_mode{mode}_exact_fit"] = float(fit[1])
    save_figure(fig, out / "backbone.png")
    plt.close(fig)


def fig_frequency_response(car, out, summary):
    light = car.replace(c2=15.0)
    z0 = 1.5e-4
    rp = resonance_parameters(light)
    w2, mu = float(rp.omega[1]), float(rp.mu[1])
    fp = fold_points(light, z0, mode=2)
    om = np.linspace(w2 - 2.0, w2 + 1.0, 120)
    hb = HarmonicBalance(light.to_dict(), nt=48)
    up = hb.sweep(om, z0)
    down = hb.sweep(om[::-1], z0)
    a_up = np.hypot(up[1][:, 0, 0], up[2][:, 0, 0])
    a_dn = np.hypot(down[1][:, 0, 0], down[2][:, 0, 0])[::-1]
    Amax = float(rp.forcing[1]) * z0 / mu
    A = np.linspace(0.02, 0.9999, 400) * Amax
    lo, hi = response_curve(light, A, z0, mode=2)
    fig, ax = plt.subplots(figsize=(7.5, 4.5))
    ax.plot(om, a_up * 1e3, "k^", ms=3, label="exact, upward sweep")
    ax.plot(om, a_dn * 1e3, "kv", ms=3, mfc="none", label="exact, downward sweep")
    ax.plot(
        np.concatenate([np.asarray(lo), np.asarray(hi)[::-1]]),
        np.concatenate([A, A[::-1]]) * 1e3,
        "C0-",
        label="multiple scales",
    )
    if bool(fp.exists):
        ax.plot(np.asarray(fp.omega), np.asarray(fp.amplitude) * 1e3, "rs", label="folds")
        summary["fold_omega"] = [float(v) for v in np.asarray(fp.omega)]
    ax.set_xlabel("omega [rad/s]")
    ax.set_ylabel("x1 first harmonic [mm]")
    ax.set_title(f"wheel hop, c2 = 15 N s/m, z0 = {z0 * 1e3:g} mm")
    ax.set_ylim(0, 1.4 * Amax * 1e3)
    ax.set_xlim(om[0], om[-1])
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    save_figure(fig, out / "frequency_response.png")
    plt.close(fig)
    jump_up = om[np.nanargmax(np.abs(np.diff(a_up)))]
    jump_dn = om[np.nanargmax(np.abs(np.diff(a_dn)))]
    summary["exact_jump_omega_up_down"] = [float(jump_up), float(jump_dn)]
    summary["ms_jump_omega_up_down"] = [float(fp.omega_up), float(fp.omega_down)]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out-dir", default=str(Path(__file__).parent / "out"))
    args = ap.parse_args(argv)
    out = Path(args.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    car = QuarterCar.preset("passenger")
    summary: dict = {}
    fig_truncation(car, out, summary)
    fig_sweep(car, out, summary)
    fig_paper(out, summary)
    fig_backbone(car, out, summary)
    fig_frequency_response(car, out, summary)
    for k, v in summary.items():
        print(f"{k:>45}: {v}")
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
