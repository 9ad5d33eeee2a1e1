"""Benchmark: identify k1, k2, c2, mu1 from a 20 s, 1 kHz chirp log.

The log: the passenger car on a chirp z0 = 5 mm, 0.5-20 Hz, 1 % noise (of
each channel's standard deviation) on z, x1, x2, a1, a2. Fits start 30 % off
(k1, c2 high; k2, mu1 low). Measured in one run:

1. the plain (bias-corrected) fit from x1, x2, a1, a2 and z (time including
   compilation; errors against the truth; reported standard errors, Cramér-Rao
   bound, k1-mu1 correlation) and from a1, a2 and z alone; then the same two with
   the errors-in-variables estimator (the default), beside the joint Cramér-Rao
   bound (keys ``eiv_*``, ``*_cramer_rao_joint``);
2. the cost of one residual Jacobian with the lean RK4 model (forward mode)
   against Diffrax (forward-mode adjoint), and of a loss gradient by reverse
   mode (RK4 scan; Diffrax RecursiveCheckpointAdjoint): the choice of adjoint;
3. the baseline: scipy.optimize.least_squares + scipy.integrate.solve_ivp on a
   2 s log (same car, chirp over 2 s, same rate and noise; a 20 s baseline
   fit would take hours), against this package's fit of the same log from the
   same start (equal accuracy: both optima agree to a small fraction of a
   standard error); the baseline's time is also extrapolated linearly in the
   number of samples to the 20 s log.

Prints a table, then one JSON line. Run: python experiments/bench_fit.py
"""

from __future__ import annotations

import json
import os
import platform
import time

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import qcar_jax as q  # noqa: E402
from qcar_jax.identify._problem import build_problem, residuals  # noqa: E402
from qcar_jax.identify._problem import residuals_and_jacobian as _res_jac  # noqa: E402

NAMES = ("k1", "k2", "c2", "mu1")
SCIPY_LOG_S = 2.0  # the baseline is timed on a shorter log (and extrapolated)
OFF = {"k1": 1.3, "k2": 0.7, "c2": 1.3, "mu1": 0.7}


def make_log(car, duration, channels, seed):
    road = q.Chirp(z0=0.005, f0=0.5, f1=20.0, length_s=duration)
    t = np.arange(int(round(duration * 1000)) + 1) * 1e-3
    log, truth = q.synthetic_log(car, road, t, channels=channels, noise=0.01, seed=seed)
    return log, truth, road


def timed(f, *a, **k):
    t0 = time.perf_counter()
    out = f(*a, **k)
    jax.block_until_ready(out) if not isinstance(out, q.FitResult) else None
    return out, time.perf_counter() - t0


def summarize(res, car):
    out = {}
    for n in NAMES:
        v, tv = res.params[n], float(getattr(car, n))
        out[n] = {
            "rel_err": (v - tv) / tv,
            "rel_se": res.stderr[n] / tv,
            "rel_se_cr": res.stderr_cramer_rao[n] / tv,
            "z_score": (v - tv) / res.stderr[n],
        }
    return out


def scipy_fit(car, log, start):
    """Weighted least squares with solve_ivp (DOP853, rtol 1e-12 so that the
    finite-difference Jacobian, relative step 1e-5 in log parameters, is
    accurate to ~1e-5) in log parameters (mu1 scaled), the ground input the
    natural cubic spline of the measured z (evaluated by hand: scipy's
    CubicSpline call dominates otherwise): the same model and loss as
    qcar_jax.fit."""
    from scipy.integrate import solve_ivp
    from scipy.interpolate import CubicSpline
    from scipy.optimize import least_squares

    t = np.asarray(log.t)
    sp = CubicSpline(t, np.asarray(log.z), bc_type="natural")
    cc, xk = sp.c, sp.x
    n_int = len(t) - 1
    h = float(t[1] - t[0])

    def zf(tt):
        i = min(max(int((tt - xk[0]) / h), 0), n_int - 1)
        d = tt - xk[i]
        return ((cc[0, i] * d + cc[1, i]) * d + cc[2, i]) * d + cc[3, i]

    y = np.asarray(log.y)
    sig = np.asarray(log.sigma)
    m1, m2, g = float(car.m1), float(car.m2), float(car.g)
    W = (m1 + m2) * g
    mu_s = start["k1"] ** 2 / (4 * W)
    nfev = [0]

    def unpack(p):
        return (
            start["k1"] * np.exp(p[0]),
            start["k2"] * np.exp(p[1]),
            start["c2"] * np.exp(p[2]),
            start["mu1"] + mu_s * p[3],
        )

    def res(p):
        nfev[0] += 1
        k1, k2, c2, mu1 = unpack(p)
        disc = k1**2 - 4 * mu1 * W
        if disc <= 0:
            return np.full(y.size, 1e6)
        x1s = -2 * W / (k1 + np.sqrt(disc))
        x2s = x1s - m2 * g / k2

        def f(tt, s):
            xb1, x2, vb1, v2 = s
            x1 = xb1 - zf(tt)
            fs = k2 * (x2 - xb1) + c2 * (v2 - vb1)
            return [vb1, v2, (fs - k1 * x1 - mu1 * x1 * x1) / m1 - g, -fs / m2 - g]

        z0 = zf(t[0])
        sol = solve_ivp(
            f,
            (t[0], t[-1]),
            [x1s + z0, x2s + z0, 0.0, 0.0],
            method="DOP853",
            t_eval=t,
            rtol=1e-12,
            atol=1e-15,
        )
        if not sol.success or sol.y.shape[1] != len(t):
            return np.full(y.size, 1e6)
        xb1, x2, vb1, v2 = sol.y
        z = np.asarray(log.z)
        x1 = xb1 - z
        fs = k2 * (x2 - xb1) + c2 * (v2 - vb1)
        a1 = (fs - k1 * x1 - mu1 * x1**2) / m1 - g
        a2 = -fs / m2 - g
        model = {"x1": x1, "x2": x2, "a1": a1, "a2": a2}
        return ((np.column_stack([model[c] for c in log.channels]) - y) / sig).ravel()

    sol = least_squares(res, np.zeros(4), method="lm", diff_step=1e-5, xtol=1e-12, ftol=1e-12)
    k1, k2, c2, mu1 = unpack(sol.x)
    return {"k1": k1, "k2": k2, "c2": c2, "mu1": mu1}, nfev[0]


def main():
    car = q.QuarterCar.preset("passenger")
    start = {n: float(getattr(car, n)) * OFF[n] for n in NAMES}
    machine = f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs"
    print(f"machine: {machine}; jax {jax.__version__}, devices {jax.devices()}")

    t0 = time.perf_counter()
    log, truth, road = make_log(car, 20.0, ("x1", "x2", "a1", "a2"), seed=1)
    acc = q.make_log(log.t, log.z, {c: log.channel(c) for c in ("a1", "a2")})
    print(
        f"synthetic 20 s log: {log.n_samples} samples, generated in "
        f"{time.perf_counter() - t0:.1f} s (not timed below)"
    )

    # 1. the fits (first call: includes compilation); plain (bias-corrected) as before
    resA, tA = timed(q.fit, car, log, init=start, estimator="plain")
    resA2, tA2 = timed(q.fit, car, log, init=start, estimator="plain")  # compiled
    resB, tB = timed(q.fit, car, acc, init=start, estimator="plain")
    # the errors-in-variables fit (the profile estimated jointly), same log and start
    resE, tE = timed(q.fit, car, log, init=start, estimator="eiv")
    resE2, tE2 = timed(q.fit, car, log, init=start, estimator="eiv")
    resEB, tEB = timed(q.fit, car, acc, init=start, estimator="eiv")
    sE, sEB = summarize(resE, car), summarize(resEB, car)
    joint = {n: resE.stderr_cramer_rao_joint[n] / float(getattr(car, n)) for n in NAMES}
    jointB = {n: resEB.stderr_cramer_rao_joint[n] / float(getattr(car, n)) for n in NAMES}
    corrE = np.asarray(resE.correlation)[0, 3]
    corrEB = np.asarray(resEB.correlation)[0, 3]
    sA, sB = summarize(resA, car), summarize(resB, car)
    corrA = np.asarray(resA.correlation)[0, 3]
    corrB = np.asarray(resB.correlation)[0, 3]
    from qcar_jax.identify._uncertainty import fit_uncertainty

    cr = fit_uncertainty(resA.u, resA.problem, z_noise=False)["cov"]
    corrA_cr = cr[0, 3] / np.sqrt(cr[0, 0] * cr[3, 3])
    print(
        "\nfit from x1, x2, a1, a2, z (start 30 % off), "
        f"substeps {resA.substeps}, {resA.iterations} LM iterations"
    )
    print(f"{'':6s}{'rel error':>12s}{'rel stderr':>12s}{'Cramer-Rao':>12s}{'err/stderr':>12s}")
    for n in NAMES:
        d = sA[n]
        print(
            f"{n:6s}{d['rel_err']:12.2e}{d['rel_se']:12.2e}{d['rel_se_cr']:12.2e}"
            f"{d['z_score']:12.2f}"
        )
    print(f"k1-mu1 correlation: {corrA:.3f} (sandwich), {corrA_cr:.3f} (Cramer-Rao)")
    print(f"time incl. compile {tA:.2f} s, compiled {tA2:.2f} s")
    print("\nfit from a1, a2, z alone")
    for n in NAMES:
        d = sB[n]
        print(
            f"{n:6s}{d['rel_err']:12.2e}{d['rel_se']:12.2e}{d['rel_se_cr']:12.2e}"
            f"{d['z_score']:12.2f}"
        )
    print(f"k1-mu1 correlation {corrB:.4f}; time {tB:.2f} s; warnings: {resB.warnings}")
    for label, sx, jx, cx, tx, rx in (
        ("x1, x2, a1, a2, z", sE, joint, corrE, (tE, tE2), resE),
        ("a1, a2, z alone", sEB, jointB, corrEB, (tEB,), resEB),
    ):
        print(f"\nerrors-in-variables fit from {label}, {rx.iterations} iterations")
        print(
            f"{'':6s}{'rel error':>12s}{'rel stderr':>12s}{'joint bound':>12s}{'err/stderr':>12s}"
        )
        for n in NAMES:
            d = sx[n]
            print(f"{n:6s}{d['rel_err']:12.2e}{d['rel_se']:12.2e}{jx[n]:12.2e}{d['z_score']:12.2f}")
        print(f"k1-mu1 correlation {cx:.4f}; time {', '.join(f'{v:.2f}' for v in tx)} s")
    targets = {
        "k1_k2_c2_within_0.05pc": all(abs(sA[n]["rel_err"]) < 5e-4 for n in ("k1", "k2", "c2")),
        "mu1_within_0.5pc": abs(sA["mu1"]["rel_err"]) < 5e-3,
        "truth_within_3se": all(abs(sA[n]["z_score"]) < 3 for n in NAMES),
        "acc_only_truth_within_3se": all(abs(sB[n]["z_score"]) < 3 for n in NAMES),
        "under_30s_incl_compile": tA < 30,
    }
    print("targets:", targets)

    # 2. adjoints: one Jacobian / gradient of the 20 s log
    print("\nJacobian (4 parameters) of the 20 s log, compiled, best of 3:")
    rows = {}
    for integ in ("rk4", "diffrax"):
        prob = build_problem(car, [log], integrator=integ)
        u = jnp.zeros(4)
        jf = jax.jit(lambda v, p: _res_jac(v, p)[1])
        gr = jax.jit(jax.grad(lambda v, p: 0.5 * jnp.sum(residuals(v, p) ** 2)))
        for label, fn in (("jacfwd (forward mode)", jf), ("grad (reverse mode)", gr)):
            if integ == "diffrax" and label.startswith("grad"):
                import diffrax

                from qcar_jax.identify import _grid_model as F

                # reverse mode needs a reverse-capable adjoint
                orig = F.integrate_diffrax

                def rev(*a, _orig=orig, **k):
                    return _orig(*a, **k, adjoint=diffrax.RecursiveCheckpointAdjoint())

                F.integrate_diffrax = rev
                try:
                    fn = jax.jit(jax.grad(lambda v, p: 0.5 * jnp.sum(residuals(v, p) ** 2)))
                    _, tc = timed(fn, u, prob)
                    ts = min(timed(fn, u, prob)[1] for _ in range(3))
                finally:
                    F.integrate_diffrax = orig
            else:
                _, tc = timed(fn, u, prob)
                ts = min(timed(fn, u, prob)[1] for _ in range(3))
            rows[(integ, label)] = ts
            print(f"  {integ:8s} {label:24s} {ts * 1e3:9.1f} ms   (first call {tc:.2f} s)")
    ratio_diffrax = (
        rows[("diffrax", "jacfwd (forward mode)")] / rows[("rk4", "jacfwd (forward mode)")]
    )

    # 3. scipy baseline on a 2 s log, against qcar_jax on the same log
    short, _, _ = make_log(car, SCIPY_LOG_S, ("x1", "x2", "a1", "a2"), seed=2)
    resS, tS_jax_first = timed(q.fit, car, short, init=start, estimator="plain")
    resS, tS_jax = timed(q.fit, car, short, init=start, estimator="plain")
    (sp, nfev), tS_scipy = timed(scipy_fit, car, short, start)
    se = resS.stderr
    # equal accuracy: compare with the uncorrected optimum (scipy has no EIV correction)
    raw = {n: resS.params[n] - resS.bias_correction.get(n, 0.0) for n in NAMES}
    dev_raw = {n: (sp[n] - raw[n]) / se[n] for n in NAMES}
    print(f"\nbaseline, {SCIPY_LOG_S:g} s log ({short.n_samples} samples):")
    print(f"  scipy least_squares + solve_ivp(DOP853): {tS_scipy:8.2f} s ({nfev} solves)")
    print(
        f"  qcar_jax.fit (compiled):                 {tS_jax:8.2f} s "
        f"(first call {tS_jax_first:.2f} s)"
    )
    print(
        "  scipy - qcar_jax (uncorrected optimum), in standard errors: "
        + ", ".join(f"{n} {dev_raw[n]:+.3f}" for n in NAMES)
    )
    scale = log.n_samples / short.n_samples
    scipy_20s = tS_scipy * scale
    print(
        f"  scipy extrapolated to the 20 s log: {scipy_20s:.0f} s; qcar_jax 20 s fit "
        f"{tA:.2f} s incl. compile -> {scipy_20s / tA:.0f}x"
    )
    print(
        f"  same {SCIPY_LOG_S:g} s log: {tS_scipy / tS_jax:.0f}x (compiled), "
        f"{tS_scipy / tS_jax_first:.1f}x (incl. compile)"
    )

    out = {
        "machine": machine,
        "fit_20s_incl_compile_s": round(tA, 3),
        "fit_20s_compiled_s": round(tA2, 3),
        "fit_acc_only_s": round(tB, 3),
        "lm_iterations": resA.iterations,
        **{f"{n}_rel_err": sA[n]["rel_err"] for n in NAMES},
        **{f"{n}_rel_stderr": sA[n]["rel_se"] for n in NAMES},
        **{f"{n}_rel_stderr_cramer_rao": sA[n]["rel_se_cr"] for n in NAMES},
        "k1_mu1_corr": corrA,
        "k1_mu1_corr_cramer_rao": corrA_cr,
        "acc_only_mu1_rel_stderr_cramer_rao": sB["mu1"]["rel_se_cr"],
        "acc_only_k1_mu1_corr": corrB,
        **{f"acc_only_{n}_z_score": sB[n]["z_score"] for n in NAMES},
        "jac_rk4_ms": rows[("rk4", "jacfwd (forward mode)")] * 1e3,
        "jac_diffrax_forward_ms": rows[("diffrax", "jacfwd (forward mode)")] * 1e3,
        "grad_rk4_reverse_ms": rows[("rk4", "grad (reverse mode)")] * 1e3,
        "grad_diffrax_reverse_ms": rows[("diffrax", "grad (reverse mode)")] * 1e3,
        "diffrax_over_rk4_jacobian": ratio_diffrax,
        "scipy_short_log_s": round(tS_scipy, 3),
        "qcar_short_log_compiled_s": round(tS_jax, 3),
        "scipy_vs_qcar_short_log_ratio": tS_scipy / tS_jax,
        "scipy_extrapolated_20s_s": scipy_20s,
        "speedup_vs_scipy_20s_incl_compile": scipy_20s / tA,
        "scipy_minus_qcar_max_stderr": max(abs(v) for v in dev_raw.values()),
        "scipy_log_s": SCIPY_LOG_S,
        "targets_met": all(targets.values()),
        "eiv_fit_20s_incl_compile_s": round(tE, 3),
        "eiv_fit_20s_compiled_s": round(tE2, 3),
        "eiv_fit_acc_only_s": round(tEB, 3),
        "eiv_iterations": resE.iterations,
        "eiv_speedup_vs_scipy_20s_incl_compile": scipy_20s / tE,
        **{f"eiv_{n}_rel_err": sE[n]["rel_err"] for n in NAMES},
        **{f"eiv_{n}_rel_stderr": sE[n]["rel_se"] for n in NAMES},
        **{f"{n}_rel_stderr_cramer_rao_joint": joint[n] for n in NAMES},
        "eiv_k1_mu1_corr": corrE,
        **{f"acc_only_eiv_{n}_rel_stderr": sEB[n]["rel_se"] for n in NAMES},
        **{f"acc_only_{n}_rel_stderr_cramer_rao_joint": jointB[n] for n in NAMES},
        "acc_only_eiv_k1_mu1_corr": corrEB,
    }
    print(json.dumps(out))


if __name__ == "__main__":
    main()
