"""Errors-in-variables fits (the ground profile estimated jointly) and fits with unilateral
contact: the tangent linear model against autodiff, the joint Cramér-Rao bound against an
independent frequency-domain (Whittle) computation, EIV against plain least squares where
they must agree, coverage over noise draws, and lift-off in the data.

Logs are 3 s at 400 Hz (the shapes of tests/test_fit.py, so compiled code is shared).
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from qcar_jax import Chirp, fit, make_log, synthetic_log
from qcar_jax.identify import _eiv as E
from qcar_jax.identify._fit import fit_estimators
from qcar_jax.identify._problem import build_problem, evaluate, log_residuals
from qcar_jax.model._equations import LIFT_OFF_HINT

T = np.arange(1201) * 2.5e-3  # 3 s at 400 Hz
ROAD = Chirp(z0=0.01, f0=0.5, f1=10.0, length_s=3.0)
CH = ("x1", "x2", "a1", "a2")
NAMES = ("k1", "k2", "c2", "mu1")
OFF = {"k1": 1.3, "k2": 0.7, "c2": 1.3, "mu1": 0.7}  # a 30 % wrong start


def _start(car):
    return {n: float(getattr(car, n)) * OFF[n] for n in NAMES}


@pytest.fixture(scope="module")
def clean(passenger):
    _, truth = synthetic_log(passenger, ROAD, T, channels=CH, noise=0.0)
    return truth


def _noisy(truth, seed, rel=0.01, z_rel=0.01):
    rng = np.random.default_rng(seed)
    out = {c: truth[c] + rel * np.std(truth[c]) * rng.standard_normal(len(T)) for c in CH}
    z = truth["z"] + z_rel * np.std(truth["z"]) * rng.standard_normal(len(T))
    return make_log(T, z, out, name=f"noisy{seed}")


def test_tangent_model_is_the_jacobian_in_z(passenger, clean):
    """J_z v and J_z^T w of the tangent linear model equal forward- and reverse-mode
    autodiff through the nonlinear fit model (to rounding: 1e-12 relative)."""
    log = _noisy(clean, 3)
    prob = build_problem(passenger, [log], fit_initial_state=True)
    u = jnp.asarray(0.02 * np.random.default_rng(0).standard_normal(prob.n_unknowns))
    tan = E.tangent(prob, u, 0)
    rng = np.random.default_rng(1)
    v = jnp.asarray(rng.standard_normal(len(T)))
    w = jnp.asarray(rng.standard_normal((len(T), len(CH))))
    f = lambda z: log_residuals(prob, u, 0, z=z)
    ref = np.asarray(jax.jvp(f, (log.z,), (v,))[1])
    got = np.asarray(jax.jit(E.jz_product)(tan, v))
    assert np.max(np.abs(got - ref)) < 1e-12 * np.max(np.abs(ref))
    ref_t = np.asarray(jax.vjp(f, log.z)[1](w)[0])
    got_t = np.asarray(jax.jit(E.jzt_product)(tan, w))
    assert np.max(np.abs(got_t - ref_t)) < 1e-12 * np.max(np.abs(ref_t))


def _linear_transfer(m1, m2, k1, k2, c2, w):
    """Transfer functions (4, F) of (dx1, dx2, a1, a2) per unit ground amplitude of the
    linear quarter car (mu1 = 0) at angular frequencies ``w``, from docs/model.md:
    M xi'' + C xi' + K xi = (-k2 z - c2 z' - m1 z'', k2 z + c2 z')."""
    s = 1j * w
    b = k2 + c2 * s
    a11, a12, a22 = m1 * s**2 + b + k1, -b, m2 * s**2 + b
    f1, f2 = -(m1 * s**2 + b), b
    det = a11 * a22 - a12 * a12
    x1 = (f1 * a22 - a12 * f2) / det
    x2 = (a11 * f2 - a12 * f1) / det
    return np.stack([x1, x2, s**2 * (x1 + 1.0), s**2 * x2])


def test_joint_bound_matches_whittle_for_the_linear_car(passenger):
    """mu1 = 0: the model is linear in z, and the joint Cramér-Rao bound (profile
    marginalised) has the frequency-domain (Whittle) form: per DFT bin, information
    Re(|Z|^2 dH^H (Sigma_y + sigma_z^2 H H^H)^-1 dH) from the transfer functions H(omega).
    A tapered random road, quiet for the last 3 s (the response decays to 5e-4), so that
    the finite log is a circular convolution. Agreement within 10 % (Whittle neglects the
    log's ends and the RK4 / spline discretisation); the same oracle with sigma_z = 0
    reproduces the z-exact bound H^-1, which checks its normalisation."""
    car = passenger.replace(mu1=0.0)
    dt, n = 4e-3, 2001  # 8 s at 250 Hz
    t = np.arange(n) * dt
    rng = np.random.default_rng(5)
    spec = np.fft.rfft(rng.standard_normal(n))
    f = np.fft.rfftfreq(n, dt)
    spec[(f < 0.5) | (f > 12.0)] = 0.0
    z = np.fft.irfft(spec, n)
    taper = np.clip(t / 0.5, 0, 1) * np.clip((5.0 - t) / 0.5, 0, 1)
    z = 0.004 * z / np.std(z) * taper**2
    chans = ("dx1", "dx2", "a1", "a2")
    fitp = ("k1", "k2", "c2")
    probe = build_problem(car, [make_log(t, z, {c: 0 * z for c in chans})], fit=fitp)
    from qcar_jax.identify._problem import log_model_jit

    model = np.asarray(log_model_jit(probe, jnp.zeros(3), 0)[0])
    sig = {c: 0.01 * float(np.std(model[:, i])) for i, c in enumerate(chans)}
    sig["z"] = 0.01 * float(np.std(z))
    log = make_log(t, z, {c: model[:, i] for i, c in enumerate(chans)}, sigma=sig)
    prob = build_problem(car, [log], fit=fitp)
    r, J = evaluate(jnp.zeros(3), prob)
    S = E.joint_information(prob, jnp.zeros(3), r, J).S
    se_time = np.sqrt(np.diag(np.linalg.inv(S)))
    se_cr_time = np.sqrt(np.diag(np.linalg.inv(J.T @ J)))

    w = 2 * np.pi * np.fft.fftfreq(n, dt)
    Z = np.fft.fft(z)
    p0 = np.array([float(getattr(car, k)) for k in ("m1", "m2", "k1", "k2", "c2")])
    H = _linear_transfer(*p0, w)
    dH = []
    for j in range(3):  # d/d log(k1, k2, c2), central differences (error ~1e-12)
        h, e = 1e-6, np.zeros(5)
        e[2 + j] = 1.0
        dH.append(
            (_linear_transfer(*p0 * np.exp(h * e), w) - _linear_transfer(*p0 * np.exp(-h * e), w))
            / (2 * h)
        )
    dH = np.stack(dH, axis=-1)  # (4, F, 3)
    sy = np.array([sig[c] for c in chans]) ** 2
    for sz2, se_ref in ((sig["z"] ** 2, se_time), (0.0, se_cr_time)):
        info = np.zeros((3, 3))
        for k in range(n):
            Sig = n * (np.diag(sy) + sz2 * np.outer(H[:, k], H[:, k].conj()))
            G = dH[:, k, :] * Z[k]
            info += np.real(G.conj().T @ np.linalg.solve(Sig, G))
        se_whittle = np.sqrt(np.diag(np.linalg.inv(info)))
        assert np.all(np.abs(se_ref / se_whittle - 1) < 0.10), (sz2, se_ref / se_whittle)
    assert np.all(se_time > 1.05 * se_cr_time)  # the noise of z matters here


def test_noise_free_z_eiv_equals_plain(passenger, clean):
    """Noise-free z, noisy outputs (sigma_z estimated, near zero): the EIV fit runs its
    joint solve and lands on the plain fit within 0.1 standard errors, with the joint
    bound equal to the z-exact one (to 1 %)."""
    log = _noisy(clean, 8, z_rel=0.0)
    eiv = fit(passenger, log, init=_start(passenger), estimator="eiv", continuation=False)
    plain = fit(passenger, log, init=_start(passenger), estimator="plain", continuation=False)
    assert eiv.estimator == "eiv" and plain.estimator == "plain" and eiv.profile
    for n in NAMES:
        assert abs(eiv.params[n] - plain.params[n]) < 0.1 * plain.stderr[n], n
        assert abs(eiv.stderr_cramer_rao_joint[n] / eiv.stderr_cramer_rao[n] - 1) < 0.01


def test_eiv_fit_json_and_bound(passenger, clean):
    """1 % noise on z too: the EIV fit converges from a 30 % wrong start with the truth
    within 3 reported standard errors; its stderr is the joint bound (plus the small
    model-error term) and above the z-exact bound; the JSON carries both."""
    log = _noisy(clean, 9)
    res = fit(passenger, log, init=_start(passenger), continuation=False)
    assert res.converged and res.estimator == "eiv", res.warnings
    doc = res.to_json()
    assert doc["estimator"] == "eiv" and set(doc["stderr_cramer_rao_joint"]) == set(NAMES)
    for n in NAMES:
        se, joint, cr = res.stderr[n], res.stderr_cramer_rao_joint[n], res.stderr_cramer_rao[n]
        assert abs(res.params[n] - float(getattr(passenger, n))) < 3 * se, n
        assert joint <= se <= 1.02 * joint and joint > cr, n
    np.testing.assert_allclose(res.profile[0], np.asarray(res.problem.logs[0].z))
    # the estimated profile is closer to the true z than the measured one
    assert np.std(res.profile[0] - clean["z"]) < np.std(np.asarray(log.z) - clean["z"])


def test_fit_estimators_equal_separate_fits(passenger, clean):
    """`fit_estimators` (the estimators of docs/fitting.md "Coverage" sharing their
    least-squares stage) returns for each estimator the result of `fit` with its options:
    the same computations, so the estimates and standard errors agree to rounding (1e-9
    of a standard error; they are bitwise equal in practice)."""
    log = _noisy(clean, 9)
    both = fit_estimators(
        passenger, log, ("corrected", "eiv"), init=_start(passenger), continuation=False
    )
    for name, opts in (("corrected", dict(estimator="plain")), ("eiv", {})):
        ref = fit(passenger, log, init=_start(passenger), continuation=False, **opts)
        got = both[name]
        assert got.estimator == ref.estimator and got.warnings == ref.warnings, name
        for n in NAMES:
            assert abs(got.params[n] - ref.params[n]) <= 1e-9 * ref.stderr[n], (name, n)
            assert abs(got.stderr[n] / ref.stderr[n] - 1) <= 1e-9, (name, n)
    assert both["corrected"].bias_correction  # the correction was applied


@pytest.mark.slow
def test_eiv_coverage_over_30_draws(passenger, clean):
    """30 noise draws (1 % on every channel and z), each fitted from a 30 % wrong start:
    the truth within 3 reported standard errors in at least 28 draws for every parameter,
    and the Monte-Carlo scatter / mean reported standard error within 0.7-1.4."""
    ests, ses = [], []
    for seed in range(100, 130):
        r = fit(passenger, _noisy(clean, seed), init=_start(passenger), continuation=False)
        assert r.converged and r.estimator == "eiv", seed
        ests.append([r.params[n] for n in NAMES])
        ses.append([r.stderr[n] for n in NAMES])
    ests, ses = np.array(ests), np.array(ses)
    truth = np.array([float(getattr(passenger, n)) for n in NAMES])
    within = np.sum(np.abs(ests - truth) < 3 * ses, axis=0)
    ratio = np.std(ests, axis=0, ddof=1) / np.mean(ses, axis=0)
    assert np.all(within >= 28), dict(zip(NAMES, within, strict=True))
    assert np.all((ratio > 0.7) & (ratio < 1.4)), dict(zip(NAMES, ratio, strict=True))


@pytest.mark.slow  # ~45 s loaded: the unilateral model compiles its own fit programs
def test_unilateral_log_fitted_and_bilateral_warns(passenger):
    """A log in which the wheel leaves the road (unilateral truth, chirp of 3 cm through
    the wheel hop): the unilateral fit from a 30 % wrong start recovers the truth within
    3 standard errors without a lift-off warning; the bilateral fit of the same log warns
    that the data show contact loss and names the unilateral model."""
    uni = passenger.with_contact("unilateral")
    road = Chirp(z0=0.03, f0=6.0, f1=14.0, length_s=3.0)
    log, truth = synthetic_log(uni, road, T, channels=CH, noise={c: 0.01 for c in CH})
    assert np.max(truth["x1"]) > 1e-3  # real flights
    opts = dict(estimator="plain", bias_correction=False, continuation=False)
    res = fit(uni, log, init=_start(uni), **opts)
    assert res.converged and res.car.contact == "unilateral"
    for n in NAMES:
        assert abs(res.params[n] - float(getattr(uni, n))) < 3 * res.stderr[n], n
    assert not any(LIFT_OFF_HINT in w for w in res.warnings)
    bil = fit(passenger, log, init=_start(passenger), **opts)
    assert any("contact loss" in w and LIFT_OFF_HINT in w for w in bil.warnings), bil.warnings


@pytest.mark.parametrize("has_v1", [False, True])
@pytest.mark.parametrize("padded", [False, True])
def test_blocked_products_against_jax_transpose(has_v1, padded):
    """J_z by blocked recurrences (`_eiv._recurrence`) and its hand-made transpose
    (`jzt_batch`: the reversed recurrence, the stage values' transpose by hand) against
    JAX's own linear transpose of `jz_batch` and the adjoint identity, on a synthetic
    tangent model: non-uniform grid, N not a multiple of the block length, with and
    without a v1 channel, and a padded log (n_valid < N). Rounding only (1e-13)."""
    N, C, B = 1001, 3, 2
    rng = np.random.default_rng(3)
    t = jnp.asarray(np.cumsum(rng.uniform(0.5e-3, 1.5e-3, N)))
    tan = E.Tangent(
        Phi=jnp.asarray(np.eye(4) + 1e-2 * rng.standard_normal((N - 1, 4, 4))),
        Gam=jnp.asarray(1e-2 * rng.standard_normal((N - 1, 4, 5))),
        Cy=jnp.asarray(rng.standard_normal((N, C, 4))),
        Cz=jnp.asarray(rng.standard_normal((N, C))),
        Cd=jnp.asarray(rng.standard_normal((N, C))),
        t=t,
        n_valid=jnp.asarray(N - 37 if padded else N),
        substeps=2,
        has_v1=has_v1,
    )
    V = jnp.asarray(rng.standard_normal((B, N)))
    W = jnp.asarray(rng.standard_normal((B, N, C)))
    jz = jax.jit(E.jz_batch)(tan, V)
    (ref,) = jax.linear_transpose(lambda v: E.jz_batch(tan, v), V)(W)
    got = jax.jit(E.jzt_batch)(tan, W)
    np.testing.assert_allclose(
        np.asarray(got), np.asarray(ref), rtol=0, atol=1e-13 * float(jnp.max(jnp.abs(ref)))
    )
    lhs, rhs = float(jnp.sum(W * jz)), float(jnp.sum(got * V))
    assert abs(lhs - rhs) <= 1e-12 * float(jnp.sqrt(jnp.sum(W**2) * jnp.sum(jz**2)))
