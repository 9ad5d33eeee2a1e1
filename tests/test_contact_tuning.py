"""Road holding as a tuning constraint: the probability that the tire loses contact
(issue 11 item 5; docs/tuning.md, "Road holding").

- The two first-order Edgeworth forms of the bilateral P(x1 > 0) (in the tire elongation,
  in the tire load) describe the same event: they differ at O(mu1^2) only (halving mu1
  divides their difference by ~4), and the elongation form is the ``tension_fraction``.
- The predicted airborne fraction of a unilateral tire (lift-off rate x mean flight,
  `ride._liftoff`): its pieces against independent references (the exact in-flight
  impulse response, the exact mean bilateral excursion P/nu), and the design that comfort
  tuning with ``max_liftoff_probability = 0.03`` returns sits on that constraint.
- That design simulated with unilateral contact on the road realisation: airborne
  fraction, mean flight duration and lift-off rate within 3 batch-means standard errors
  of the predictions.
"""

from __future__ import annotations

from types import SimpleNamespace

import jax
import numpy as np
import pytest
from scipy.linalg import expm

from qcar_jax import QuarterCar, simulate
from qcar_jax._errors import QcarInputError
from qcar_jax.cli import main
from qcar_jax.model._roads import ISO8608, RoadSpectrum
from qcar_jax.report._tune import liftoff_dict, liftoff_warning
from qcar_jax.ride._liftoff import (
    _lag_sums,
    airborne_fraction,
    flight_statistics,
    wheel_impulse_response,
    wheel_impulse_velocity,
)
from qcar_jax.ride._metrics import (
    liftoff_probability,
    metrics_from_statistics,
    static_sag,
)
from qcar_jax.ride._spectral import response_statistics
from qcar_jax.ride._tuning import make_problem, raise_if_infeasible

#: the design that `tune(passenger, road_d spectrum, objective="comfort",
#: max_liftoff_probability=0.03)` returns (k2 on the 0.25 m static sag limit, c2 where the
#: predicted airborne fraction is 0.03; both constraints active, docs/tuning.md). Kept as
#: numbers: the tuning's compilation takes minutes; `test_tuned_design_on_liftoff_limit`
#: checks that it is on both constraints.
TUNED = {"k2": 11772.0, "c2": 772.944194767536}
#: validation simulation [s] per road realisation (5 batches of 50 s after a 5 s
#: transient, longer than the ~7 s beat of the 400 road sinusoids); over four realisations
#: the batch-means standard error of the airborne fraction is ~1.7 % of it
SIM_T = 255.0


@pytest.fixture(scope="module")
def road_d():
    road = ISO8608.make("D", 20.0, 3, components=400)
    return road, RoadSpectrum.from_road(road)


def test_liftoff_forms_agree_to_second_order(road_d):
    """Elongation form = tension_fraction exactly; the load form differs by O(mu1^2):
    the ratio of the differences at mu1 and mu1/2 is 4 within 25 % (the next order)."""
    _, sp = road_d
    car = QuarterCar.preset("passenger")
    st = response_statistics(car, sp)
    p_el = float(liftoff_probability(st))
    assert p_el == float(metrics_from_statistics(st).tension_fraction)
    diffs = []
    for mu in (1e6, 0.5e6):
        s = response_statistics(car.replace(mu1=mu), sp)
        diffs.append(float(liftoff_probability(s, variable="load") - liftoff_probability(s)))
    assert 3.0 < diffs[0] / diffs[1] < 5.0, diffs
    lin = response_statistics(car.replace(mu1=0.0), sp)
    for v in ("elongation", "load"):  # no tire nonlinearity: both the Gaussian tail
        assert float(liftoff_probability(lin, variable=v)) == pytest.approx(
            float(liftoff_probability(lin, nonlinear=False)), rel=1e-12
        )
    with pytest.raises(QcarInputError, match="variable"):
        liftoff_probability(st, variable="force")
    with pytest.raises(QcarInputError, match="below 1"):
        make_problem(car, sp, max_liftoff_probability=1.0)


@pytest.fixture(scope="module")
def tuned_car():
    return QuarterCar.preset("passenger").replace(**TUNED)


def test_flight_model_pieces(road_d, tuned_car):
    """The in-flight wheel impulse response and its derivative against the matrix
    exponential of the flight equations (under- and overdamped), and the first-crossing
    bilateral excursion of the car linearised at lift-off against the exact mean
    excursion above the level, P(x1 > 0)/nu (level-crossing theory, with the O(mu1)
    tension probability and lift-off rate): within 1.5 % (measured 0.5 %; the conditional
    mean path alone was 1.6 % short with the translation level and 10 % short for a
    Gaussian gap)."""
    taus = np.array([0.0, 0.004, 0.02, 0.1, 0.5])
    for c2 in (float(tuned_car.c2), 6000.0):
        car = tuned_car.replace(c2=c2)
        m1, m2, k2 = 40.0, 300.0, 11772.0
        A = np.array(
            [
                [0, 0, 1, 0],
                [0, 0, -1, 1],
                [0, k2 / m1, -c2 / m1, c2 / m1],
                [0, -k2 / m2, c2 / m2, -c2 / m2],
            ]
        )
        ref = [(expm(A * t) @ [0, 0, 1 / m1, 0])[0] for t in taus]
        np.testing.assert_allclose(wheel_impulse_response(car, taus), ref, rtol=1e-10, atol=1e-16)
        ref_v = [(A @ expm(A * t) @ [0, 0, 1 / m1, 0])[0] for t in taus]
        np.testing.assert_allclose(wheel_impulse_velocity(car, taus), ref_v, rtol=1e-10)
    # the autocovariance sums by angle addition against the direct cosine sums
    rng = np.random.default_rng(0)
    om, S = np.sort(rng.uniform(1.0, 700.0, 64)), rng.uniform(0.0, 1.0, 64)
    lags = 0.3 + 1.3e-3 * np.arange(37)
    ref = [
        np.cos(np.outer(lags, om)) @ S,
        -np.sin(np.outer(lags, om)) @ (S * om),
        -np.cos(np.outer(lags, om)) @ (S * om**2),
    ]
    for got, want in zip(_lag_sums(S, om, 0.3, 1.3e-3, 37), ref, strict=True):
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-12 * np.max(np.abs(want)))
    _, sp = road_d
    fs = flight_statistics(tuned_car, sp)
    assert abs(float(fs.excursion_ratio) - 1.0) < 0.015, float(fs.excursion_ratio)
    # the flight outlasts the bilateral excursion (no tire pulls the wheel back)
    assert float(fs.mean_flight) > 1.05 * float(fs.mean_excursion)
    assert float(fs.airborne_fraction) == pytest.approx(
        float(fs.liftoff_rate * fs.mean_flight), rel=1e-14
    )


def test_tuned_design_on_liftoff_limit(road_d, tuned_car):
    """The recorded tuned design (`TUNED`) is on both constraints of its tuning: the
    tuning problem's lift-off value (the predicted airborne fraction) is 0.03 and the
    static sag m2 g / k2 is 0.25 m, to the KKT polish's rounding."""
    _, sp = road_d
    problem = make_problem(QuarterCar.preset("passenger"), sp, max_liftoff_probability=0.03)
    lift = float(problem.metrics_and_liftoff(tuned_car)[1])
    assert lift == pytest.approx(0.03, rel=1e-7)
    assert lift == pytest.approx(float(airborne_fraction(tuned_car, sp)), rel=1e-7)
    assert float(static_sag(tuned_car)) == pytest.approx(0.25, rel=1e-12)


@pytest.mark.slow
@pytest.mark.parametrize("case", ["tuned", "linear tire"])
def test_airborne_fraction_against_unilateral_simulation(tuned_car, case):
    """Two cars with unilateral contact on four realisations (seeds 3-6) of the class D
    road at 20 m/s, `SIM_T` s each: the airborne fraction (from the located switches),
    the lift-off rate and the mean flight, pooled over 4 x 5 batches (the realisations
    are independent, so the batch-means standard error is honest), against the
    frequency-domain predictions (`ride._liftoff`): the airborne fraction within one
    standard error, the rate and the mean flight within three. "tuned": the design of
    the lift-off constraint (measured 0.02964 +- 0.00049 against 0.03000, 0.7 s.e.; 0.3
    s.e. on 24 roads, docs/tuning.md); "linear tire": the passenger preset with mu1 = 0
    (measured 0.019629 +- 0.00036 against 0.019569 predicted, 0.2 s.e.; the previous
    mean-path flight predicted 0.01658, 8.4 s.e. low, its mean flight 14 s.e. short).
    rtol 1e-9: at 1e-6 a graze shorter than a step goes uncounted, 2.4 % of the
    lift-offs on this road (docs/tuning.md). The measured rate is below Rice's
    upcrossing rate (the touchdown term's deficit; 2.6 % on 6000 s of simulation,
    docs/tuning.md)."""
    car = tuned_car if case == "tuned" else QuarterCar.preset("passenger").replace(mu1=0.0)
    sp = RoadSpectrum.from_road(ISO8608.make("D", 20.0, 3, components=400))
    fs = flight_statistics(car, sp)
    sim_car = car.with_contact("unilateral")
    air, rate, dur = [], [], []
    for seed in (3, 4, 5, 6):
        road = ISO8608.make("D", 20.0, seed, components=400)
        # the realisations share the spectrum (random phases only): one prediction
        assert float(airborne_fraction(car, RoadSpectrum.from_road(road))) == (
            pytest.approx(float(fs.airborne_fraction), rel=1e-12)
        )
        sim = simulate(sim_car, road, SIM_T, dt=0.01, rtol=1e-9, atol=1e-12, max_steps=2**20)
        tsw = np.asarray(sim.t_switch)[: int(sim.n_switches)]
        lo, td = tsw[0::2], np.append(tsw[1::2], SIM_T)[: len(tsw[0::2])]
        edges = np.linspace(5.0, SIM_T, 6)
        for a, b in zip(edges[:-1], edges[1:], strict=True):
            air.append(np.sum(np.clip(td, a, b) - np.clip(lo, a, b)) / (b - a))
            k = (lo >= a) & (lo < b)
            rate.append(k.sum() / (b - a))
            dur.append(np.mean(td[k] - lo[k]))
    # the airborne fraction within one standard error (the criterion), its two
    # factors within three
    checks = ((air, fs.airborne_fraction, 1), (rate, fs.liftoff_rate, 3), (dur, fs.mean_flight, 3))
    for vals, pred, k in checks:
        m, s = np.mean(vals), np.std(vals, ddof=1) / np.sqrt(len(vals))
        assert s < 0.03 * m  # the comparison has teeth
        assert abs(m - float(pred)) < k * s, (m, float(pred), s)
    assert np.mean(rate) < float(fs.upcrossing_rate)


@pytest.mark.slow
def test_touchdown_term_gradient(road_d, tuned_car):
    """The touchdown term is differentiable: d(airborne fraction)/d c2 by reverse mode
    against central differences (h = 1e-4 c2; measured 1e-7 relative, and 1e-5 for
    h = 1e-3 to 1e-6: no steps), and Delta is a deficit of about 3 % (the wheel that flew
    lifts off less often one wheel-hop period later; 2.2 +- 0.3 % in simulation,
    docs/tuning.md)."""
    _, sp = road_d

    def frac(c2):
        return flight_statistics(tuned_car.replace(c2=c2), sp).airborne_fraction

    c2 = float(tuned_car.c2)
    g = float(jax.jit(jax.grad(frac))(c2))
    f = jax.jit(frac)
    fd = (float(f(c2 * (1 + 1e-4))) - float(f(c2 * (1 - 1e-4)))) / (2e-4 * c2)
    assert g == pytest.approx(fd, rel=1e-4)
    change = float(flight_statistics(tuned_car, sp).touchdown_change)
    assert -0.05 < change < -0.015, change


def test_liftoff_model_outside_its_range(road_d, tuned_car, eqx_raise):
    """A nearly undamped suspension (c2 = 1 N s/m: the touchdown perturbations ring for
    minutes, the mean-path airborne fraction is 5) is an error naming the model, not a
    number; the tuned design passes the same check."""
    _, sp = road_d
    with pytest.raises(Exception, match="lift-off model does not apply"):
        jax.block_until_ready(airborne_fraction(tuned_car.replace(c2=1.0), sp))
    assert 0 < float(airborne_fraction(tuned_car, sp)) < 1


def test_undefined_optimum_is_not_called_infeasible():
    """An optimum where a constraint's metric is NaN (a model outside its range) is
    reported as undefined, not as an infeasible limit to relax."""
    problem = SimpleNamespace(names=("c2",), lo=np.array([0.2]), hi=np.array([5.0]))
    res = SimpleNamespace(
        satisfied=np.array([False]),
        constraint_values=np.array([np.nan]),
        constraint_limits=np.array([0.03]),
        constraint_names=("liftoff_probability",),
    )
    with pytest.raises(QcarInputError, match="not defined at the optimum") as e:
        raise_if_infeasible(res, problem)
    assert "relax the limit" not in str(e.value)
    res.constraint_values = np.array([0.05])
    with pytest.raises(QcarInputError, match="infeasible constraint"):
        raise_if_infeasible(res, problem)


def test_cli_liftoff_limit_checked(tmp_path, capsys):
    """`qcar tune --max-liftoff` outside (0, 1): one error line, exit status 2."""
    rc = main(["tune", "--max-liftoff", "1.5", "--out", str(tmp_path / "t.json"), "--quiet"])
    assert rc == 2
    err = capsys.readouterr().err
    assert "liftoff_probability" in err and "below 1" in err and "Traceback" not in err


def test_liftoff_report_entry():
    """The JSON ``liftoff`` entry and its warning: predicted beside simulated, a warning
    only beyond 4 standard errors."""
    res = SimpleNamespace(liftoff_probability=0.03)
    ok = liftoff_dict(res, {"tension_fraction": 0.031}, {"tension_fraction": 0.001}, "unilateral")
    assert ok == {
        "predicted": 0.03,
        "simulated": 0.031,
        "simulated_stderr": 0.001,
        "contact": "unilateral",
    }
    assert liftoff_warning(ok) == []
    off = dict(ok, simulated=0.04)
    assert len(liftoff_warning(off)) == 1 and "4 standard errors" in liftoff_warning(off)[0]
    assert liftoff_dict(res, None, None, None)["simulated"] is None
    assert liftoff_warning(liftoff_dict(res, None, None, None)) == []
