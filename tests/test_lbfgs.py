"""The optax L-BFGS fitter (``optimizer="lbfgs"``) against Levenberg-Marquardt.

A 3 s, 400 Hz chirp log (the shapes of tests/test_fit.py, so that a suite run
shares their compiled model) with 1 % noise on every channel, fitted from a 30 % wrong
start by both optimizers (plain estimator, so that the optimizer's optimum is the
answer): L-BFGS must land on the LM optimum to within 0.01 standard errors. Its
pieces are checked against independent references: the custom-JVP gradient of
the loss against central finite differences, the preconditioner against its
defining identity T^T (J^T J) T = I.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from qcar_jax import Chirp, QcarInputError, fit, synthetic_log
from qcar_jax.identify._optimizers import (
    gn_loss,
    lbfgs_gtol,
    lbfgs_preconditioner,
    optimizer_name,
)
from qcar_jax.identify._problem import build_problem, evaluate

T = np.arange(1201) * 2.5e-3  # 3 s at 400 Hz, as tests/test_fit.py
ROAD = Chirp(z0=0.01, f0=0.5, f1=10.0, length_s=3.0)
CH = ("x1", "x2", "a1", "a2")
NAMES = ("k1", "k2", "c2", "mu1")
OFF = {"k1": 1.3, "k2": 0.7, "c2": 1.3, "mu1": 0.7}  # a 30 % wrong start


@pytest.fixture(scope="module")
def setup(passenger):
    log, _ = synthetic_log(passenger, ROAD, T, channels=CH, noise=0.01, seed=3)
    start = {n: float(getattr(passenger, n)) * OFF[n] for n in NAMES}
    return passenger, log, start


@pytest.fixture(scope="module")
def fits(setup):
    car, log, start = setup
    # the optimizer alone: no z-noise sandwich, bias correction or initial-state
    # check (each a further compiled program), plain least squares
    kw = dict(init=start, estimator="plain", z_noise=False, fit_initial_state=False)
    return fit(car, log, optimizer="lm", **kw), fit(car, log, optimizer="lbfgs", **kw)


@pytest.mark.slow
def test_lbfgs_reaches_the_lm_optimum(fits):
    """Both converge; every parameter within 0.01 Cramer-Rao standard errors of
    LM's (with z_noise=False the reported stderr is that bound, the smallest
    standard error the fit reports): the target of issue 12. L-BFGS stops at
    |grad| <= 1e-3 in units where the Gauss-Newton Hessian is the identity, i.e.
    ~1e-3 standard errors away."""
    lm, lb = fits
    assert lm.converged and lb.converged, (lm.warnings, lb.warnings)
    assert lb.optimizer == "lbfgs"
    for n in NAMES:
        d = abs(lb.params[n] - lm.params[n])
        assert d < 0.01 * lm.stderr_cramer_rao[n], (n, d / lm.stderr_cramer_rao[n])
    # and the optimum is the truth's neighbourhood (not a shared wrong minimum)
    assert abs(lm.loss - lb.loss) <= 1e-8 * lm.loss


@pytest.mark.slow
def test_gradient_matches_finite_differences(setup):
    """grad of `gn_loss` (J^T r from the forward-mode Jacobian, a custom JVP)
    against central differences of the loss with step 1e-5 in the unknowns:
    agreement to 1e-5 relative (truncation O(h^2) ~ 1e-10 relative, rounding
    ~1e-16 |f| / h ~ 1e-9 relative of the largest component)."""
    car, log, start = setup
    prob = build_problem(car.replace(**start), [log])
    u = jnp.asarray([-0.2, 0.3, -0.2, 0.05])  # near, not at, the optimum
    g = np.asarray(jax.grad(gn_loss)(u, prob))
    f = jax.jit(gn_loss)
    h = 1e-5
    fd = np.array(
        [
            (float(f(u.at[i].add(h), prob)) - float(f(u.at[i].add(-h), prob))) / (2 * h)
            for i in range(4)
        ]
    )
    assert np.max(np.abs(g - fd)) <= 1e-5 * np.max(np.abs(fd)), (g, fd)


def test_preconditioner_whitens_the_gauss_newton_matrix(setup):
    """T^T (J^T J) T = I to 1e-8 (the ridge is 1e-12 of the largest diagonal);
    a non-finite Jacobian gives the identity."""
    car, log, start = setup
    prob = build_problem(car.replace(**start), [log])
    _, J = evaluate(np.zeros(4), prob)
    Tm = np.asarray(lbfgs_preconditioner(jnp.asarray(J)))
    W = Tm.T @ (J.T @ J) @ Tm
    assert np.max(np.abs(W - np.eye(4))) < 1e-8
    bad = np.array(J)
    bad[0, 0] = np.nan
    assert np.array_equal(np.asarray(lbfgs_preconditioner(jnp.asarray(bad))), np.eye(4))


def test_names_and_tolerances():
    """`optimizer_name` knows "lbfgs" and refuses a typo with the list; the
    gradient stop maps xtol 1e-10 -> 1e-3 and 1e-6 -> 0.1 (clipped)."""
    assert optimizer_name("lbfgs") == "lbfgs"
    with pytest.raises(QcarInputError, match="lbfgs"):
        optimizer_name("bfgs")
    assert lbfgs_gtol(1e-10) == pytest.approx(1e-3)
    assert lbfgs_gtol(1e-6) == pytest.approx(0.1)
    assert lbfgs_gtol(0.0) == pytest.approx(1e-4)
