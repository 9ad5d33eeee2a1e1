"""Road holding as a tuning constraint: the probability that the tire loses contact
(issue 11 item 5).

- The two first-order Edgeworth forms of P(F_dyn < -W) (in the tire elongation, in the
  tire load) describe the same event: they differ at O(mu1^2) only (halving mu1 divides
  their difference by ~4), and the elongation form is the ``tension_fraction`` metric.
- Tuning for comfort on a class D road with ``max_liftoff_probability``: the constraint
  is active at its limit, and a simulation of the tuned car on the road realisation
  measures the fraction of time with x1 > 0 within 3 batch-means standard errors of the
  prediction, while the Gaussian (linear) prediction is rejected.
"""

from __future__ import annotations

from types import SimpleNamespace

import pytest

from qcar_jax import QuarterCar
from qcar_jax._errors import QcarInputError
from qcar_jax.cli import main
from qcar_jax.model._roads import ISO8608, RoadSpectrum
from qcar_jax.report._tune import liftoff_dict, liftoff_warning
from qcar_jax.ride._metrics import liftoff_probability, metrics_from_statistics, simulated_metrics
from qcar_jax.ride._spectral import response_statistics
from qcar_jax.ride._tuning import make_problem, tune

#: contact model of the validation simulation. The unilateral simulate with event-located
#: lift-off (issue 11 item 2) is being written beside this work and did not yet run a
#: class D road; while flights are short the bilateral x1 > 0 fraction is the same event
#: statistic (the tire force at x1 = 0 is zero in both models), so it validates the
#: prediction until then. `qcar tune --max-liftoff` tries unilateral first.
VALIDATION_CONTACT = "bilateral"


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


@pytest.mark.slow
def test_tuned_liftoff_probability_against_simulation(road_d):
    """Comfort tuning with P(contact loss) <= 3 % on a class D road at 20 m/s: active
    constraint, and a 200 s simulation (10 batches of 19.5 s, longer than the 7 s beat
    of the 400 road sinusoids) measures the x1 > 0 fraction within 3 standard errors of
    3 %; the Gaussian prediction (no mu1 corrections) lies more than 3 of them away."""
    road, sp = road_d
    car = QuarterCar.preset("passenger")
    res = tune(car, sp, objective="comfort", max_liftoff_probability=0.03)
    i = res.constraint_names.index("liftoff_probability")
    assert bool(res.converged) and bool(res.active[i])
    pred = float(res.liftoff_probability)
    assert pred == pytest.approx(0.03, rel=1e-6)
    sim_car = res.car.with_contact(VALIDATION_CONTACT)
    est, se, _ = simulated_metrics(sim_car, road, 200.0, batches=10)
    frac, err = float(est.tension_fraction), float(se.tension_fraction)
    assert err < 0.1 * pred  # the comparison has teeth
    assert abs(frac - pred) < 3 * err, (frac, pred, err)
    gauss = float(liftoff_probability(response_statistics(res.car, sp), nonlinear=False))
    assert abs(frac - gauss) > 3 * err, (frac, gauss, err)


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
