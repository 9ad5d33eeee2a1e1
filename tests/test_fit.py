"""Parameter fits: recovery of the truth, uncertainties against Monte Carlo,
gradients against finite differences, fleets against single fits.

Logs are short (3 s at 400 Hz) and share shapes, so the compiled model is
reused across tests.
"""

import jax
import jax.numpy as jnp
import numpy as np
import optax
import optimistix as optx
import pytest

from qcar_jax import (
    ISO8608,
    Chirp,
    QcarInputError,
    fit,
    fit_fleet,
    make_log,
    simulate,
    synthetic_log,
)
from qcar_jax.identify._problem import build_problem, log_residuals, residuals
from qcar_jax.identify._problem import residuals_and_jacobian as _res_jac
from qcar_jax.identify._uncertainty import z_products as _z_products

T = np.arange(1201) * 2.5e-3  # 3 s at 400 Hz
ROAD = Chirp(z0=0.01, f0=0.5, f1=10.0, length_s=3.0)
CH = ("x1", "x2", "a1", "a2")
NAMES = ("k1", "k2", "c2", "mu1")
OFF = {"k1": 1.3, "k2": 0.7, "c2": 1.3, "mu1": 0.7}  # a 30 % wrong start


def _start(car, names=NAMES):
    return {n: float(getattr(car, n)) * OFF[n] for n in names}


def _truth(car):
    return np.array([float(getattr(car, n)) for n in NAMES])


@pytest.fixture(scope="module")
def clean(passenger):
    """Noise-free truth of the chirp log."""
    _, truth = synthetic_log(passenger, ROAD, T, channels=CH, noise=0.0)
    return truth


def _noisy(truth, seed, rel=0.01, channels=CH):
    rng = np.random.default_rng(seed)
    out = {
        c: truth[c] + rel * np.std(truth[c]) * rng.standard_normal(len(T))
        for c in ("z",) + channels
    }
    return make_log(T, out["z"], {c: out[c] for c in channels}, name=f"noisy{seed}")


def test_rk4_model_matches_reference_simulation(passenger, clean):
    """The fit's lean RK4 model and its Diffrax twin against an adaptive Tsit5
    run at rtol 1e-11: to 1e-7 on the analytic road; driven by the spline of
    the sampled z, to the spline's interpolation error (~(omega h)^4/384)."""
    from qcar_jax.identify._problem import log_model

    log = make_log(T, clean["z"], {c: clean[c] for c in CH})
    model_fn = jax.jit(lambda p: log_model(p, jnp.zeros(4), 0))
    for integ in ("rk4", "diffrax"):
        for road, tol in ((ROAD, 1e-7), (None, 2e-5)):
            prob = build_problem(passenger, [log], integrator=integ, roads=[road])
            model, ok = model_fn(prob)
            assert bool(ok)
            for i, c in enumerate(CH):
                scale = np.max(np.abs(clean[c] - clean[c][0])) + 1e-12
                err = np.max(np.abs(np.asarray(model[:, i]) - clean[c])) / scale
                assert err < tol, (integ, road, c, err)


def test_noise_free_recovery_from_30pc_off(passenger, clean):
    """Noise-free logs: the truth to 1e-6 relative from a 30 % wrong start,
    with the analytic road and with the spline of the sampled z."""
    log = make_log(T, clean["z"], {c: clean[c] for c in CH})
    res = fit(passenger, log, init=_start(passenger), roads=[ROAD])
    est = np.array([res.params[n] for n in NAMES])
    assert res.converged
    np.testing.assert_allclose(est, _truth(passenger), rtol=1e-6)
    res = fit(passenger, log, init=_start(passenger))
    est = np.array([res.params[n] for n in NAMES])
    np.testing.assert_allclose(est, _truth(passenger), rtol=2e-6)
    _assert_truth_within_three_stderr(res, passenger, needs_model_error=True)


def _assert_truth_within_three_stderr(res, car, *, needs_model_error):
    """|estimate - truth| < 3 reported stderr for every parameter; with
    ``needs_model_error`` also > 3 stderr without the model-error term for some
    parameter (so the assertion tests that term)."""
    est = np.array([res.params[n] for n in NAMES])
    se = np.array([res.stderr[n] for n in NAMES])
    se_model = np.array([res.stderr_model[n] for n in NAMES])
    err = np.abs(est - _truth(car))
    assert np.all(err < 3 * se), err / se
    if needs_model_error:
        assert np.max(err / np.sqrt(se**2 - se_model**2)) > 3


def _moving_start_log(car, noise, seed=0):
    """A random-road log (ISO 8608 class C at 10 m/s, 400 Hz) cut 1 s into the run:
    it starts moving, not at rest."""
    t = np.arange(1601) * 2.5e-3
    road = ISO8608.make("C", 10.0, seed)
    _, tr = synthetic_log(car, road, t, channels=CH, noise=0.0)
    rng = np.random.default_rng(seed)
    cut = slice(400, None)
    noisy = lambda c: tr[c][cut] + noise * np.std(tr[c]) * rng.standard_normal(1201)
    return make_log(t[cut], noisy("z"), {c: noisy(c) for c in CH})


@pytest.mark.slow
def test_moving_start_fits_initial_state_by_default(passenger):
    """A random-road log that does not start at rest, fitted with the defaults from
    a 30 % wrong start: the initial state is detected and fitted (with a warning),
    and the truth lies within 3 reported stderr, noise-free (where the model's
    own error dominates) and with 1 % noise; never fitting it is biased."""
    clean = _moving_start_log(passenger, 0.0)
    res = fit(passenger, clean, init=_start(passenger))
    assert "initial_state" in res.nuisance["log0"]
    assert any("does not start at rest" in w for w in res.warnings)
    _assert_truth_within_three_stderr(res, passenger, needs_model_error=True)
    noisy = _moving_start_log(passenger, 0.01, seed=1)
    res = fit(passenger, noisy, init=_start(passenger))
    assert "initial_state" in res.nuisance["log0"]
    _assert_truth_within_three_stderr(res, passenger, needs_model_error=False)
    rest = fit(passenger, noisy, init=_start(passenger), fit_initial_state=False)
    err = np.array([abs(rest.params[n] - getattr(passenger, n)) / rest.stderr[n] for n in NAMES])
    assert err.max() > 3, err


def test_noisy_log_stderr_unchanged_by_model_error(passenger, clean):
    """1 % noise: the model-error term adds at most 2 % to any standard error, and
    a log that starts at rest keeps the initial state at rest (no warning)."""
    res = fit(passenger, _noisy(clean, 4), init=_start(passenger))
    se = np.array([res.stderr[n] for n in NAMES])
    se_model = np.array([res.stderr_model[n] for n in NAMES])
    assert np.all(se / np.sqrt(se**2 - se_model**2) < 1.02), se_model / se
    assert not res.nuisance and not res.warnings


@pytest.mark.slow
def test_noisy_fit_within_three_stderr_and_monte_carlo(passenger, clean):
    """1 % noise on z and every channel: the truth within 3 reported standard
    errors, over 30 noise draws fitted from a 30 % wrong start (at least 90 % of
    the draws for each parameter), and the reported (sandwich)
    standard errors match the scatter of that Monte Carlo within a factor 1.5; the
    Cramér-Rao bound alone is too small (the noise of z drives the model)."""
    start = _start(passenger)
    res = fit(passenger, _noisy(clean, 0), init=start)
    se = np.array([res.stderr[n] for n in NAMES])
    se_cr = np.array([res.stderr_cramer_rao[n] for n in NAMES])
    est = np.array([res.params[n] for n in NAMES])
    assert res.converged and not res.warnings
    assert np.all(np.abs(est - _truth(passenger)) < 3 * se)
    assert np.all(se >= se_cr) and se[0] > 1.5 * se_cr[0]
    ests, ses = [], []
    for seed in range(1, 31):
        r = fit(passenger, _noisy(clean, seed), init=start, continuation=False)
        assert r.converged, seed
        ests.append([r.params[n] for n in NAMES])
        ses.append([r.stderr[n] for n in NAMES])
    ratio = np.std(ests, axis=0, ddof=1) / np.mean(ses, axis=0)
    assert np.all((ratio > 1 / 1.5) & (ratio < 1.5)), ratio
    within = np.mean(np.abs(np.array(ests) - _truth(passenger)) < 3 * np.array(ses), axis=0)
    assert np.all(within >= 0.9), dict(zip(NAMES, within, strict=True))
    c = np.asarray(res.correlation)
    np.testing.assert_allclose(c, c.T, atol=1e-12)
    assert c[0, 3] > 0.8  # k1 and mu1 are strongly correlated


@pytest.mark.slow
def test_cramer_rao_matches_monte_carlo_with_exact_input(passenger, clean):
    """With the exact (analytic) ground input the residuals are white
    measurement noise, and the Cramér-Rao bound H^-1 is the scatter of fits from
    a 30 % wrong start (the reported standard error equals the bound here by
    construction, as the z-noise term is skipped, so only the scatter tests it),
    with the truth within 3 of them in at least 90 % of the draws."""
    ests, ses = [], []
    for seed in range(20):
        log = _noisy(clean, 100 + seed, channels=CH)
        r = fit(passenger, log, init=_start(passenger), roads=[ROAD], continuation=False)
        assert r.converged, seed
        ests.append([r.params[n] for n in NAMES])
        ses.append([r.stderr_cramer_rao[n] for n in NAMES])
    ratio = np.std(ests, axis=0, ddof=1) / np.mean(ses, axis=0)
    assert np.all((ratio > 1 / 1.5) & (ratio < 1.5)), ratio
    within = np.mean(np.abs(np.array(ests) - _truth(passenger)) < 3 * np.array(ses), axis=0)
    assert np.all(within >= 0.9), dict(zip(NAMES, within, strict=True))


def test_gradients_against_central_differences(passenger, clean):
    """The forward-mode Jacobian of the residuals (parameters, initial state
    and offsets) and the reverse-mode products with respect to z, against
    central differences."""
    log = _noisy(clean, 7)
    prob = build_problem(passenger, [log], fit_initial_state=True, fit_offsets=True)
    rng = np.random.default_rng(0)
    u = jnp.asarray(0.05 * rng.standard_normal(prob.n_unknowns))
    r, J = jax.jit(_res_jac)(u, prob)
    f = jax.jit(residuals)
    loss = lambda v: 0.5 * float(jnp.sum(f(v, prob) ** 2))
    g = np.asarray(J.T @ r)
    for i in range(prob.n_unknowns):
        h = 1e-6
        e = jnp.zeros_like(u).at[i].set(h)
        fd = (loss(u + e) - loss(u - e)) / (2 * h)
        assert abs(fd - g[i]) <= 1e-5 * abs(g[i]) + 1e-6 * np.max(np.abs(g)), (i, fd, g[i])
    # d r / d z along a random direction, through the VJP used by the sandwich
    v = jnp.asarray(rng.standard_normal(len(T)))
    ct = jnp.asarray(rng.standard_normal((r.shape[0], 1)))
    A = np.asarray(_z_products(u, prob, 0, ct))  # (1, N): ct^T dr/dz
    rz = jax.jit(lambda z: log_residuals(prob, u, 0, z=z).ravel())
    h = 1e-7
    fd = float(ct[:, 0] @ (rz(log.z + h * v) - rz(log.z - h * v))) / (2 * h)
    assert abs(fd - float(A[0] @ np.asarray(v))) < 1e-6 * abs(fd)


@pytest.mark.slow
def test_optimizers_agree(passenger, clean):
    """optax Adam, optimistix LM and the built-in LM reach one optimum."""
    log = _noisy(clean, 3)
    ref = fit(passenger, log, init=_start(passenger))
    se = np.array([ref.stderr[n] for n in NAMES])
    est = lambda r: np.array([r.params[n] for n in NAMES])
    ox = fit(
        passenger,
        log,
        init=_start(passenger),
        optimizer=optx.LevenbergMarquardt(rtol=1e-10, atol=1e-10),
        continuation=False,
    )
    np.testing.assert_allclose(est(ox), est(ref), atol=1e-3 * se.max(), rtol=1e-7)
    ad = fit(passenger, log, init=_start(passenger), optimizer="adam", steps=400)
    assert np.all(np.abs(est(ad) - est(ref)) < 0.5 * se), (est(ad) - est(ref)) / se
    sgd = fit(
        passenger,
        log,
        init={n: v * 1.02 / OFF[n] for n, v in _start(passenger).items()},
        optimizer=optax.adam(1e-3),
        steps=5,
        estimator="plain",  # the iteration count of the optax stage alone (EIV adds its own)
    )
    assert sgd.iterations == 5 and sgd.optimizer == "GradientTransformationExtraArgs"


@pytest.mark.slow
def test_multi_log_information_adds(passenger, clean):
    """Two logs of one vehicle share the parameters: the joint fit's Fisher
    information is the sum of the single fits' (at the same optimum)."""
    rng = np.random.default_rng(5)
    road2 = Chirp(z0=0.004, f0=2.0, f1=8.0, length_s=3.0)
    _, tr2 = synthetic_log(passenger, road2, T, channels=CH, noise=0.0)
    a = _noisy(clean, 11)
    b = make_log(
        T,
        tr2["z"] + 4e-5 * rng.standard_normal(len(T)),
        {c: tr2[c] + 0.01 * np.std(tr2[c]) * rng.standard_normal(len(T)) for c in CH},
    )
    # one problem structure for all three (the single fits' one step never fits
    # the initial state; "auto" may for the joint fit, as the noisy z(t0) moves it)
    joint = fit(passenger, [a, b], init=_start(passenger), z_noise=False, fit_initial_state=False)
    car = joint.car
    fa = fit(car, a, steps=1, z_noise=False)
    fb = fit(car, b, steps=1, z_noise=False)
    info = lambda r: np.linalg.inv(r.cov)
    np.testing.assert_allclose(
        info(joint), info(fa) + info(fb), rtol=2e-3, atol=1e-3 * np.abs(info(joint)).max()
    )
    assert all(joint.stderr[n] < min(fa.stderr[n], fb.stderr[n]) for n in NAMES)


@pytest.mark.slow
def test_fleet_equals_vehicle_by_vehicle(passenger):
    """Three vehicles, logs of different lengths (padded in the batch), fitted
    in one vmapped call: the same numbers as fitting each alone."""
    cars = [passenger, passenger.replace(k1=1.7e5, c2=1900.0), passenger.replace(k2=2.6e4, mu1=4e5)]
    logs = []
    for i, car in enumerate(cars):
        t = T[: 1201 - 100 * (i == 2)]  # different lengths
        lg, _ = synthetic_log(car, ROAD, t, channels=CH, noise=0.01, seed=i, vehicle=f"v{i}")
        logs.append(lg)
    starts = [c.replace(k1=float(c.k1) * 1.2, k2=float(c.k2) * 0.8) for c in cars]
    fleet = fit_fleet(starts, logs)
    for car, s, lg, fr in zip(cars, starts, logs, fleet, strict=True):
        single = fit(s, lg, continuation=False, estimator="plain")  # fleets are plain
        for n in NAMES:
            assert abs(fr.params[n] / single.params[n] - 1) < 1e-7
            assert abs(fr.stderr[n] / single.stderr[n] - 1) < 1e-5
            # within 3 standard errors, as everywhere else (not 4)
            assert abs(fr.params[n] - float(getattr(car, n))) < 3 * fr.stderr[n], n
        assert fr.converged


@pytest.mark.slow
def test_unidentified_mu1_warns(passenger):
    """A small-amplitude log seen through accelerations only does not show
    the tire's nonlinearity: mu1 is named in a warning."""
    road = Chirp(z0=2e-4, f0=0.5, f1=10.0, length_s=3.0)
    log, _ = synthetic_log(passenger, road, T, channels=("a1", "a2"), noise=0.01, seed=2)
    res = fit(passenger, log)
    assert any("mu1 is not identified" in w for w in res.warnings), res.warnings
    assert not any(w.startswith("k2 is not") for w in res.warnings)


@pytest.mark.slow
def test_escaping_start_is_retried_or_reported(passenger):
    """A start whose simulation escapes the well is retried from a smaller
    mu1 (warning), or reported when mu1 is not fitted."""
    lim = float(passenger.k1) ** 2 / (4 * float(passenger.weight))
    road = Chirp(z0=0.015, f0=0.5, f1=10.0, length_s=3.0)
    sim = simulate(passenger, road, float(T[-1]), ts=T)
    log = make_log(T, sim.z, {"a1": sim.a1, "a2": sim.a2})
    bad = passenger.replace(mu1=0.99 * lim)
    res = fit(bad, log, fit=("k1", "k2", "c2", "mu1"))
    assert any("escaped" in w and "retried" in w for w in res.warnings)
    assert abs(res.params["mu1"] / float(passenger.mu1) - 1) < 1e-3
    with pytest.raises(QcarInputError, match="escapes the tire's potential well"):
        fit(bad, log, fit=("k1", "k2", "c2"))


def test_checkpoint_and_resume(passenger, clean, tmp_path):
    log = _noisy(clean, 21)
    ck = tmp_path / "fit.npz"
    part = fit(
        passenger, log, init=_start(passenger), steps=2, checkpoint=str(ck), continuation=False
    )
    assert ck.is_file() and not part.converged
    done = fit(
        passenger, log, init=_start(passenger), checkpoint=str(ck), resume=True, continuation=False
    )
    full = fit(passenger, log, init=_start(passenger), continuation=False)
    assert done.converged and done.iterations > 2
    for n in NAMES:
        assert abs(done.params[n] / full.params[n] - 1) < 1e-8
    other = _noisy(clean, 22)
    with pytest.raises(QcarInputError, match="different fit"):
        fit(passenger, other, checkpoint=str(ck), resume=True)


@pytest.mark.slow
def test_offsets_and_initial_state_nuisance(passenger, clean):
    """A constant sensor offset on a1 and a log that does not start at rest
    are absorbed by the nuisance terms; the parameters stay on the truth."""
    sim0 = simulate(
        passenger,
        ROAD,
        float(T[-1]),
        ts=T,
        y0=jnp.asarray([-0.0175, -0.1640, 0.05, -0.02]),
        rtol=1e-11,
        atol=1e-13,
    )
    chans = {
        "x1": np.asarray(sim0.x1),
        "x2": np.asarray(sim0.x2),
        "a1": np.asarray(sim0.a1) + 0.3,
        "a2": np.asarray(sim0.a2),
    }
    log = make_log(T, sim0.z, chans)
    res = fit(
        passenger,
        log,
        init=_start(passenger),
        fit_initial_state=True,
        fit_offsets=True,
        roads=[ROAD],
    )
    est = np.array([res.params[n] for n in NAMES])
    np.testing.assert_allclose(est, _truth(passenger), rtol=1e-6)
    off = res.nuisance["log0"]["offsets"]
    assert abs(off["a1"] - 0.3) < 1e-6 and abs(off["x1"]) < 1e-9


def test_bad_fit_arguments(passenger, clean):
    log = _noisy(clean, 0)
    with pytest.raises(QcarInputError, match="cannot fit 'm1'"):
        fit(passenger, log, fit=("k1", "m1"))
    with pytest.raises(QcarInputError, match="optimizer"):
        fit(passenger, log, optimizer="bfgs")
    with pytest.raises(QcarInputError, match="no static equilibrium"):
        fit(passenger, log, init={"mu1": 1e8})


@pytest.mark.slow
def test_tiny_log_fits(passenger, clean):
    """A 30-sample log with one channel still gives a finite estimate (its own programs)."""
    t = T[:30]
    tiny = make_log(t, clean["z"][:30], {"a2": clean["a2"][:30]})
    fit_ok = fit(passenger, tiny, fit=("k2",))
    assert np.isfinite(fit_ok.params["k2"])


@pytest.mark.slow
def test_stepped_sine_fit_from_exact_orbits(passenger, tmp_path):
    """Stepped-sine harmonics computed by the exact periodic orbits (harmonic
    balance), with 1e-6 m noise, written as a sweep CSV with z0: the closed-form
    fit from a 30 % wrong start recovers the truth within 3 standard errors, and
    the noise level from the residuals."""
    from qcar_jax._io import write_csv
    from qcar_jax.identify._stepped_sine import fit_stepped_sine, read_stepped_sine
    from qcar_jax.report import sweep_columns, sweep_header
    from qcar_jax.steady._periodic import periodic_steady_state

    om = np.linspace(4.0, 120.0, 24)
    z0 = np.where(np.arange(24) % 2 == 0, 0.002, 0.004)
    ss = jax.vmap(lambda w, a: periodic_steady_state(passenger, w, a, harmonics=3))(
        jnp.asarray(om), jnp.asarray(z0)
    )
    assert bool(jnp.all(ss.converged))
    cols = sweep_columns(ss.harmonics, 3)
    rng = np.random.default_rng(0)
    cols = {k: v + 1e-6 * rng.standard_normal(len(v)) for k, v in cols.items()}
    path = tmp_path / "stepped.csv"
    write_csv(path, ["omega", "z0"] + sweep_header(3), {"omega": om, "z0": z0, **cols})
    res = fit_stepped_sine(passenger, read_stepped_sine(path), init=_start(passenger))
    assert res.converged and res.optimizer == "lm (asymptotic)"
    for n in NAMES:
        assert abs(res.params[n] - float(getattr(passenger, n))) < 3 * res.stderr[n], n
    assert abs(res.noise[str(path)]["x1"] / 1e-6 - 1) < 0.3
    # through the CLI: the same JSON keys
    from qcar_jax.cli import main

    out = tmp_path / "ss.json"
    assert (
        main(
            ["fit", "--stepped-sine", str(path), "--init", "k1=2.6e5", "--out", str(out), "--quiet"]
        )
        == 0
    )
    import json

    doc = json.loads(out.read_text())
    assert {"params", "stderr", "correlation", "loss", "rms_residual", "converged"} <= set(doc)
