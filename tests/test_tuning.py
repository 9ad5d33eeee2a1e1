"""Suspension tuning: analytic optimum, brute-force grid, Pareto front, implicit
sensitivities vs re-optimisation, constraints, and input errors."""

import logging

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from qcar_jax import QuarterCar
from qcar_jax._errors import QcarInputError
from qcar_jax.ride._metrics import road_metrics
from qcar_jax.ride._spectral import RoadSpectrum
from qcar_jax.ride._tuning import (
    DEFAULT_MAX_STATIC_SAG,
    bound_warnings,
    make_problem,
    pareto_collapse,
    pareto_front,
    parse_objective,
    sensitivities,
    tune,
)

SPEC_D = dict(road_class="D", speed=20.0)
TRAVEL = 0.02  # active for the weighted:0.5 optimum on class D
# These class-D cases check the solver against brute force and finite differences on
# the problem without the static sag limit (it would bind there: k2 below 11772 N/m);
# the limit has its own tests below.
NO_SAG = dict(max_static_sag=None)


@pytest.fixture(scope="module")
def road_d():
    return RoadSpectrum.iso8608("D", 20.0)


@pytest.fixture(scope="module")
def scales(passenger, road_d):
    m0 = road_metrics(passenger, road_d, nonlinear=False)
    return (float(m0.rms_a2_wk), float(m0.rms_tire_load))


@pytest.fixture(scope="module")
def weighted(passenger, road_d, scales):
    return tune(
        passenger, road_d, objective="weighted:0.5", max_travel=TRAVEL, scales=scales, **NO_SAG
    )


def test_white_noise_comfort_optimal_damping(road_d):
    """mu1 = 0, white road velocity, comfort = rms_a2, tune c2: the optimum is
    c2* = k2 sqrt((m1 + m2)/k1) (issue: 0.5 %; the KKT polish gives ~1e-10)."""
    for car in (
        QuarterCar.preset("passenger").replace(mu1=0.0),
        QuarterCar(m1=55.0, m2=410.0, k1=2.6e5, k2=3.1e4, c2=2400.0, mu1=0.0),
    ):
        res = tune(
            car,
            road_d,
            objective="comfort",
            weighting="none",
            tune=("c2",),
            method="white",
            nonlinear=False,
        )
        exact = float(car.k2) * np.sqrt(float(car.m1 + car.m2) / float(car.k1))
        assert float(res.values[0]) == pytest.approx(exact, rel=1e-8)
        assert bool(res.converged)


@pytest.mark.slow
def test_any_optax_transformation(road_d):
    car = QuarterCar.preset("passenger").replace(mu1=0.0)
    opt = optax.chain(optax.clip_by_global_norm(0.5), optax.sgd(0.02, momentum=0.9))
    res = tune(
        car,
        road_d,
        objective="comfort",
        weighting="none",
        tune=("c2",),
        method="white",
        nonlinear=False,
        optimizer=opt,
    )
    exact = float(car.k2) * np.sqrt(float(car.m1 + car.m2) / float(car.k1))
    assert float(res.values[0]) == pytest.approx(exact, rel=1e-8)


def _grid_objective(car, spectrum, scales, w):
    @eqx.filter_jit
    def f(k2, c2):
        def one(k, c):
            m = road_metrics(car.replace(k2=k, c2=c), spectrum, nonlinear=False)
            J = w * m.rms_a2_wk / scales[0] + (1 - w) * m.rms_tire_load / scales[1]
            return J, m.rms_travel

        return jax.vmap(one)(k2, c2)

    return f


def test_tuned_design_beats_brute_force_grid(passenger, road_d, scales, weighted):
    """Nonlinear passenger car (mu1 = 1e6), class D, weighted:0.5, rms_travel <= 0.02
    (active): the tuned design satisfies its constraint, no feasible point of a
    121 x 121 grid over the bounds (nor of a 61 x 61 refinement around the grid's
    best cell) is better, and it lies within 0.5 % of the refined grid optimum."""
    res = weighted
    assert bool(res.converged)
    assert bool(np.all(res.satisfied))
    assert float(res.constraint_values[0]) <= TRAVEL * (1 + 1e-9)
    assert bool(res.active[0])  # the travel limit binds
    f = _grid_objective(passenger, road_d, scales, 0.5)
    lk = np.linspace(np.log(4e3), np.log(1e5), 121)
    lc = np.linspace(np.log(300.0), np.log(7500.0), 121)
    K, C = np.meshgrid(np.exp(lk), np.exp(lc), indexing="ij")
    J, T = (np.asarray(x) for x in f(jnp.asarray(K.ravel()), jnp.asarray(C.ravel())))
    J = np.where(T <= TRAVEL, J, np.inf)
    i = int(np.argmin(J))
    assert np.isfinite(J[i])
    dk, dc = lk[1] - lk[0], lc[1] - lc[0]
    lk2 = np.log(K.ravel()[i]) + np.linspace(-2 * dk, 2 * dk, 61)
    lc2 = np.log(C.ravel()[i]) + np.linspace(-2 * dc, 2 * dc, 61)
    K2, C2 = np.meshgrid(np.exp(lk2), np.exp(lc2), indexing="ij")
    J2, T2 = (np.asarray(x) for x in f(jnp.asarray(K2.ravel()), jnp.asarray(C2.ravel())))
    J2 = np.where(T2 <= TRAVEL, J2, np.inf)
    J_t = float(res.objective)
    assert J_t <= min(J[i], J2.min()) * (1 + 1e-9)
    assert J2.min() <= J_t * (1 + 5e-3)
    # The optimum lies on the travel limit, where J is flat along the limit curve: a
    # 2-D grid pins J, not (k2, c2). Brute force along the curve instead: for each k2
    # of a fine grid, c2 on rms_travel = limit by bisection (travel falls with c2).
    k1d = np.exp(np.log(K.ravel()[i]) + np.linspace(-4 * dk, 4 * dk, 801))
    lo, hi = np.full_like(k1d, np.log(300.0)), np.full_like(k1d, np.log(7500.0))
    for _ in range(55):
        mid = 0.5 * (lo + hi)
        feas = np.asarray(f(jnp.asarray(k1d), jnp.asarray(np.exp(mid)))[1]) <= TRAVEL
        hi, lo = np.where(feas, mid, hi), np.where(feas, lo, mid)
    c1d = np.exp(hi)
    J1 = np.asarray(f(jnp.asarray(k1d), jnp.asarray(c1d))[0])
    j = int(np.argmin(J1))
    assert 0 < j < len(k1d) - 1  # an interior minimum along the curve
    assert J_t <= J1[j] * (1 + 1e-9)
    np.testing.assert_allclose(np.asarray(res.values), [k1d[j], c1d[j]], rtol=5e-3)
    # the library's own metric evaluation of the tuned car agrees with the result
    m = road_metrics(res.car, road_d)
    assert float(m.rms_travel) == pytest.approx(float(res.metrics.rms_travel), rel=1e-12)


def test_implicit_sensitivities_match_reoptimisation(passenger, road_d, scales, weighted):
    """d(k2*, c2*)/d(m2, k1, mu1) by the implicit function theorem on the KKT system
    vs central differences of full re-optimisations (same normalisation)."""
    problem = make_problem(passenger, road_d, max_travel=TRAVEL, scales=scales, **NO_SAG)
    sens = sensitivities(weighted, problem, wrt=("m2", "k1", "mu1"))
    for name, rel in (("m2", 1e-4), ("k1", 1e-4), ("mu1", 1e-3)):
        x = float(getattr(passenger, name))
        h = rel * abs(x)
        vals = [
            np.asarray(
                tune(
                    passenger.replace(**{name: x + s * h}),
                    road_d,
                    objective="weighted:0.5",
                    max_travel=TRAVEL,
                    scales=scales,
                    **NO_SAG,
                ).values
            )
            for s in (1, -1)
        ]
        fd = (vals[0] - vals[1]) / (2 * h)
        ift = np.array([sens["k2"][name], sens["c2"][name]])
        np.testing.assert_allclose(ift, fd, rtol=1e-5, atol=1e-9 * np.abs(fd).max())


@pytest.mark.slow
def test_pareto_front_one_vmapped_call(passenger, road_d, scales, weighted):
    """A 9-point front in one call: every point feasible and converged, comfort
    improving and road holding worsening with the comfort weight, and the w = 0.5
    point equal to the separate tune."""
    w = np.linspace(0.0, 1.0, 9)
    front = pareto_front(passenger, road_d, w, max_travel=TRAVEL, scales=scales, **NO_SAG)
    assert front.values.shape == (9, 2)
    assert bool(np.all(front.converged)) and bool(np.all(front.satisfied))
    c = np.asarray(front.metrics.rms_a2_wk)
    r = np.asarray(front.metrics.rms_tire_load)
    assert np.all(np.diff(c) <= 1e-9 * c[:-1]) and np.all(np.diff(r) >= -1e-9 * r[:-1])
    assert c[0] > c[-1] * 1.05 and r[-1] > r[0] * 1.02  # a genuine trade-off
    np.testing.assert_allclose(np.asarray(front.values[4]), np.asarray(weighted.values), rtol=1e-8)


def test_new_values_do_not_recompile(passenger, road_d, scales, weighted, caplog):
    car = passenger.replace(m2=320.0, mu1=8e5)
    with jax.log_compiles(True), caplog.at_level(logging.WARNING):
        caplog.clear()
        tune(car, road_d, objective="weighted:0.3", max_travel=0.021, scales=scales, **NO_SAG)
    assert not [r for r in caplog.records if "_solve" in r.getMessage()]


@pytest.mark.slow
def test_tune_including_mu1(passenger, road_d):
    """Tuning c2 and mu1 together: a KKT point (mu1 enters through kappa); a softer
    tire helps both comfort and road holding, so mu1 goes to its upper bound."""
    res = tune(passenger, road_d, objective="weighted:0.5", tune=("c2", "mu1"))
    assert bool(res.converged)
    lim = float(passenger.k1) ** 2 / (4 * float(passenger.weight))
    assert float(res.values[1]) == pytest.approx(0.9 * lim, rel=1e-9)
    assert bool(res.active[0 + 1])  # upper bound of mu1 (constraints: hi..., lo...)


def test_tuning_k1_and_mu1_keeps_an_equilibrium(passenger, road_d):
    """Tuning k1 and mu1 together: the default box holds soft tires with a large mu1,
    which have no static equilibrium. The solve stays on designs with one (the
    ``equilibrium_margin`` constraint mu1 / (k1^2 / 4W) <= 0.9, its steps projected onto
    it): a KKT point, where a softer tire helps both terms, so k1 goes to its lower bound
    and mu1 to the margin; and c2, inside its box, is a minimum along c2 (central
    differences of the objective from the metrics themselves)."""
    names = ("k1", "k2", "c2", "mu1")
    res = tune(passenger, road_d, objective="weighted:0.5", tune=names, max_travel=0.02)
    assert bool(res.converged) and float(res.kkt_residual) < 1e-10
    v = dict(zip(names, np.asarray(res.values), strict=True))
    i = res.constraint_names.index("equilibrium_margin")
    lim = v["k1"] ** 2 / (4 * float(passenger.weight))
    assert v["mu1"] / lim == pytest.approx(0.9, rel=1e-12)
    assert float(res.constraint_values[i]) <= 0.9 * (1 + 1e-9) and bool(res.active[i])
    problem = make_problem(passenger, road_d, tune=names, max_travel=0.02)

    def objective(c2):
        m = road_metrics(res.car.replace(c2=c2), road_d)
        return 0.5 * float(m.rms_a2_wk) / float(problem.scales[0]) + 0.5 * float(
            m.rms_tire_load
        ) / float(problem.scales[1])

    J0, h = objective(v["c2"]), 1e-3 * v["c2"]
    assert J0 == pytest.approx(float(res.objective), rel=1e-12)
    assert objective(v["c2"] + h) > J0 and objective(v["c2"] - h) > J0


@pytest.mark.slow
def test_tension_constraint_is_met(passenger, road_d, scales):
    """With a tension-fraction limit that binds, the optimum meets it exactly."""
    free = tune(
        passenger, road_d, objective="weighted:0.8", max_travel=0.03, scales=scales, **NO_SAG
    )
    lim = 0.8 * float(free.metrics.tension_fraction)
    res = tune(
        passenger,
        road_d,
        objective="weighted:0.8",
        max_travel=0.03,
        max_tension=lim,
        scales=scales,
        **NO_SAG,
    )
    assert bool(res.converged)
    i = res.constraint_names.index("tension_fraction")
    assert float(res.constraint_values[i]) == pytest.approx(lim, rel=1e-8)
    assert float(res.constraint_values[i]) <= lim * (1 + 1e-9)
    assert float(res.objective) > float(free.objective)


def test_bad_inputs(passenger, road_d):
    with pytest.raises(QcarInputError, match="road class"):
        RoadSpectrum.iso8608("K", 20.0)
    with pytest.raises(QcarInputError, match="speed"):
        RoadSpectrum.iso8608("C", 0.0)
    with pytest.raises(QcarInputError, match="outside its bounds"):
        make_problem(passenger, road_d, bounds={"k2": (3e4, 5e4)})
    with pytest.raises(QcarInputError, match="cannot tune 'm1'"):
        make_problem(passenger, road_d, tune=("m1",))
    with pytest.raises(QcarInputError, match="not tuned"):
        make_problem(passenger, road_d, tune=("c2",), bounds={"k2": (1e4, 3e4)})
    with pytest.raises(QcarInputError, match="must be positive"):
        make_problem(passenger, road_d, max_travel=-0.01)
    with pytest.raises(QcarInputError, match=r"in \[0, 1\]"):
        parse_objective("weighted:1.5")
    with pytest.raises(QcarInputError, match="unknown objective"):
        parse_objective("speed")
    with pytest.raises(QcarInputError, match=r"infeasible constraint\(s\): rms_travel <= 0.005"):
        tune(passenger, road_d, objective="weighted:0.5", max_travel=0.005)


# --- issue 10: static sag limit, bound warnings, collapsed Pareto fronts -------------

README_TRAVEL = 0.02  # the README's `qcar tune --road iso8608:class=C,speed=20 --max-travel 0.02`


@pytest.fixture(scope="module")
def road_c():
    return RoadSpectrum.iso8608("C", 20.0)


@pytest.mark.slow
def test_default_static_sag_limit_binds_on_the_readme_case(passenger, road_c):
    """Comfort on class C with rms_travel <= 0.02: without a sag limit k2 runs to its
    lower bound (0.74 m of sag); with the default limit the optimum sits on it,
    m2 g / k2 = 0.25 m, with a positive multiplier that balances the objective gradient
    (KKT stationarity from autodiff of the problem), and on no bound."""
    res = tune(passenger, road_c, objective="comfort", max_travel=README_TRAVEL)
    problem = make_problem(passenger, road_c, max_travel=README_TRAVEL)
    assert DEFAULT_MAX_STATIC_SAG == 0.25
    assert res.constraint_names == ("rms_travel", "static_sag")
    assert bool(res.converged) and bool(np.all(res.satisfied))
    k2 = float(res.values[0])
    sag = float(passenger.m2 * passenger.g) / k2
    assert sag == pytest.approx(DEFAULT_MAX_STATIC_SAG, rel=1e-9)
    assert float(res.constraint_values[1]) == pytest.approx(sag, rel=1e-12)
    lam = np.asarray(res.multipliers)
    assert bool(res.active[1]) and lam[1] > 1e-3
    u, w = res.u, 1.0
    gJ = np.asarray(jax.grad(lambda v: problem.parts(v, w)[0])(u))
    Jg = np.asarray(jax.jacfwd(lambda v: problem.parts(v, w)[1])(u))
    np.testing.assert_allclose(gJ + Jg.T @ lam, 0.0, atol=1e-9 * np.abs(gJ).max())
    assert np.abs(gJ).max() > 1e-2  # the gradient is not zero: the constraints hold it
    assert bound_warnings(res, problem) == []
    free = make_problem(passenger, road_c, max_travel=README_TRAVEL, max_static_sag=None)
    assert free.constraint_names == ("rms_travel",)


def test_bound_warning_only_on_a_bound(passenger, road_d, weighted):
    """An interior optimum (weighted:0.5, class D) gives no bound warning; mu1 tuned
    with c2 runs to its upper bound, and the warning names mu1, that bound and why."""
    problem = make_problem(passenger, road_d, max_travel=TRAVEL, **NO_SAG)
    assert not np.any(np.asarray(weighted.active)[len(weighted.constraint_names) :])
    assert bound_warnings(weighted, problem) == []
    res = tune(passenger, road_d, objective="weighted:0.5", tune=("c2", "mu1"))
    warns = bound_warnings(res, make_problem(passenger, road_d, tune=("c2", "mu1")))
    assert len(warns) == 1
    assert "mu1 = " in warns[0] and "default upper bound" in warns[0]
    assert "static equilibrium" in warns[0] and "would still improve" in warns[0]


@pytest.mark.slow
def test_readme_pareto_points_distinct_or_collapse_reported(passenger, road_c):
    """On the README case the comfort end of the front is one design (rms_travel and
    static_sag both active: a vertex). Every pair of consecutive points is either a
    distinct design or inside a reported collapsed run, and that run is reported."""
    w = np.linspace(0.2, 1.0, 9)
    front = pareto_front(passenger, road_c, w, max_travel=README_TRAVEL)
    problem = make_problem(passenger, road_c, max_travel=README_TRAVEL)
    assert bool(np.all(front.converged)) and bool(np.all(front.satisfied))
    runs = pareto_collapse(front, problem)
    inside = {i for r in runs for i in range(r["first"], r["last"])}
    rel = np.max(np.abs(np.diff(np.log(np.asarray(front.values)), axis=0)), axis=1)
    for i, d in enumerate(rel):
        assert (d < 1e-6) == (i in inside), (i, d)
    assert runs, "the comfort end collapses on this case"
    last = runs[-1]
    assert last["last"] == len(w) - 1 and last["weights"][1] == 1.0
    assert set(last["active"]) == {"rms_travel", "static_sag"} and last["vertex"]
