"""`qcar tune` in-process: the docs/formats.md JSON contract, agreement with the library,
validation by simulation, and bad input (one `error:` line, exit status 2)."""

import json

import numpy as np
import pytest

from qcar_jax import QuarterCar
from qcar_jax.cli import main
from qcar_jax.ride._metrics import METRIC_NAMES
from qcar_jax.ride._spectral import RoadSpectrum
from qcar_jax.ride._tuning import tune

ROAD = "iso8608:class=C,speed=20,seed=2,components=300"


@pytest.fixture(scope="module")
def run_ok(tmp_path_factory):
    d = tmp_path_factory.mktemp("tune")
    out, png = d / "tune.json", d / "tune.png"
    rc = main([
        "tune", "--road", ROAD, "--objective", "weighted:0.6", "--max-travel", "0.011",
        "--pareto", "5", "--validate-t1", "65", "--out", str(out), "--plot", str(png),
        "--quiet", "--max-static-sag", "none",
    ])  # fmt: skip
    # without the sag limit: with it this case is one design from weight 0.6 on (the
    # travel and sag limits active), and the front checks below need it to move
    return rc, out, png


@pytest.mark.slow
def test_tune_json_contract(run_ok):
    rc, out, png = run_ok
    assert rc == 0
    d = json.loads(out.read_text())
    for k in ("initial", "optimum", "constraints", "validated", "pareto"):
        assert k in d
    assert "static_sag" not in d["constraints"]  # --max-static-sag none
    for part in (d["initial"], d["optimum"]):
        assert set(part["params"]) == {"m1", "m2", "k1", "k2", "c2", "mu1", "g"}
        assert list(part["metrics"]) == list(METRIC_NAMES)
    assert list(d["validated"]) == list(METRIC_NAMES)
    c = d["constraints"]["rms_travel"]
    assert c["limit"] == 0.011 and c["satisfied"] is True
    assert c["value"] <= 0.011 * (1 + 1e-9)
    assert c["value"] == pytest.approx(d["optimum"]["metrics"]["rms_travel"], rel=1e-12)
    assert [p["weight"] for p in d["pareto"]] == pytest.approx([0, 0.25, 0.5, 0.75, 1.0])
    for p in d["pareto"]:
        assert set(p) >= {"weight", "params", "metrics"}
        assert list(p["metrics"]) == list(METRIC_NAMES)
    assert png.stat().st_size > 10_000


@pytest.mark.slow
def test_tune_cli_matches_library(run_ok):
    """The CLI optimum equals the library's `tune` on the same inputs (float64)."""
    _, out, _ = run_ok
    d = json.loads(out.read_text())
    car = QuarterCar.preset("passenger")
    from qcar_jax.model._roads import parse_road

    sp = RoadSpectrum.from_road(parse_road(ROAD))
    res = tune(car, sp, objective="weighted:0.6", max_travel=0.011, max_static_sag=None)
    assert d["optimum"]["params"]["k2"] == pytest.approx(float(res.values[0]), rel=1e-9)
    assert d["optimum"]["params"]["c2"] == pytest.approx(float(res.values[1]), rel=1e-9)
    # the 0.6-weight tuning lies between the Pareto points of weights 0.5 and 0.75
    p = d["pareto"]
    c = d["optimum"]["metrics"]["rms_a2_wk"]
    assert p[3]["metrics"]["rms_a2_wk"] <= c <= p[2]["metrics"]["rms_a2_wk"]


@pytest.mark.slow
def test_tune_validation_by_simulation(run_ok):
    """The simulated metrics of the optimum agree with the frequency-domain ones
    within 4 batch-means standard errors."""
    _, out, _ = run_ok
    d = json.loads(out.read_text())
    v, se, m = d["validated"], d["validated_stderr"], d["optimum"]["metrics"]
    for k in ("rms_a2", "rms_a2_wk", "rms_travel", "rms_tire_load", "rms_tire_load_rel"):
        assert abs(v[k] - m[k]) < 4 * se[k] + 1e-12, k
        assert se[k] < 0.05 * m[k]


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["--road", "iso8608:class=Q,speed=20"], "unknown ISO 8608 road class 'Q'"),
        (["--road", "iso8608:class=C,speed=0"], "speed=0 must be positive"),
        (["--road", "iso8608:class=C,speed=-4"], "speed=-4 must be positive"),
        (["--road", "harmonic:z0=0.01,omega=3"], "needs an ISO 8608 road"),
        pytest.param(  # runs the optimiser before it can say so
            ["--max-travel", "0.002"], "infeasible constraint(s): rms_travel <= 0.002",
            marks=pytest.mark.slow,
        ),
        (["--bounds", "k2=3e4:6e4"], "the start k2 = 20000 is outside its bounds"),
        (["--bounds", "c2=10:1"], "need finite lo < hi"),
        (["--tune", "k2,m2"], "cannot tune 'm2'"),
        (["--objective", "weighted:1.2"], "must be in [0, 1]"),
        (["--objective", "fast"], "unknown objective 'fast'"),
        (["--max-travel", "-1"], "must be positive"),
        (["--pareto", "1"], "--pareto 1"),
        (["--mu1", "1e9"], "no static equilibrium"),
        (["--max-static-sag", "0"], "limit on static_sag = 0 must be positive"),
    ],
)
def test_tune_bad_input(argv, needle, capsys, tmp_path):
    out = tmp_path / "x.json"
    rc = main(["tune", "--validate-t1", "0", "--out", str(out), *argv])
    err = capsys.readouterr().err
    assert rc == 2
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    assert needle in lines[0]
    assert "Traceback" not in err
    assert not out.exists()


def test_tune_to_stdout(capsys):
    rc = main(
        ["tune", "--road", ROAD, "--tune", "c2", "--validate-t1", "0", "--quiet", "--out", "-"]
    )
    cap = capsys.readouterr()
    assert rc == 0
    d = json.loads(cap.out)
    assert d["validated"] is None and d["pareto"] == []
    assert d["optimum"]["params"]["k2"] == 20000.0
    assert np.isfinite(d["optimum"]["params"]["c2"])


@pytest.mark.slow
def test_tune_readme_case_static_sag(capsys):
    """The README command: the default static sag limit (0.25 m) is in force and active,
    under `constraints`, and the optimum sits on no bound (no warning)."""
    rc = main([
        "tune", "--road", "iso8608:class=C,speed=20", "--objective", "comfort",
        "--max-travel", "0.02", "--validate-t1", "0", "--quiet", "--out", "-",
    ])  # fmt: skip
    cap = capsys.readouterr()
    assert rc == 0
    d = json.loads(cap.out)
    c = d["constraints"]["static_sag"]
    assert c["limit"] == 0.25 and c["satisfied"] is True and c["multiplier"] > 0
    p = d["optimum"]["params"]
    assert p["m2"] * p["g"] / p["k2"] == pytest.approx(0.25, rel=1e-9)
    assert c["value"] == pytest.approx(0.25, rel=1e-9)
    assert all(b["active"] is None for b in d["bounds"].values())
    assert d["warnings"] == [] and "warning" not in cap.err
    assert d["pareto_collapse"] == []


@pytest.mark.slow
def test_tune_warns_on_a_bound(capsys):
    """mu1 tuned with c2 runs to its default upper bound: a warning in the JSON and on
    standard error names mu1 and the bound."""
    rc = main([
        "tune", "--road", "iso8608:class=D,speed=20", "--objective", "weighted:0.5",
        "--tune", "c2,mu1", "--validate-t1", "0", "--quiet", "--out", "-",
    ])  # fmt: skip
    cap = capsys.readouterr()
    assert rc == 0
    d = json.loads(cap.out)
    assert d["bounds"]["mu1"]["active"] == "hi"
    warns = [w for w in d["warnings"] if "mu1 = " in w]
    assert len(warns) == 1 and "default upper bound" in warns[0]
    assert f"warning: {warns[0]}" in cap.err
