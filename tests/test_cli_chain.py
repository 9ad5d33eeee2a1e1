"""The CLI's files chain (simulate -> fit -> sweep/tune with no file edited), column
mapping, fit results as --params, output paths and permissions, negative numbers in any
notation, plain numbers in messages, and the simulate plot (issue 10, items 2, 3 and 5)."""

import json
import os
import stat

import jax.numpy as jnp
import numpy as np
import pytest

from qcar_jax import QuarterCar, parse_road
from qcar_jax._errors import QcarInputError
from qcar_jax._io import check_columns, write_json
from qcar_jax.cli import main
from qcar_jax.identify._logs import CHANNELS, read_log
from qcar_jax.identify._problem import build_problem, log_model

CHIRP = "chirp:z0=0.005,f0=0.5,f1=8,duration=2"


def _run(capsys, *argv):
    rc = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return rc, out, err


def _user_error(rc, err, *needles):
    assert rc == 2, err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    assert "Traceback" not in err and "internal error" not in err
    for n in needles:
        assert n in lines[0], (n, lines[0])


@pytest.fixture(scope="module")
def sim_csv(tmp_path_factory):
    """A short `qcar simulate` CSV (2 s chirp, 5 ms samples) and its plot."""
    d = tmp_path_factory.mktemp("chain")
    out, png = d / "sim.csv", d / "sim.png"
    rc = main(["simulate", "--road", CHIRP, "--t1", "2", "--dt", "0.005", "--out", str(out),
               "--plot", str(png), "--quiet"])  # fmt: skip
    assert rc == 0
    return out


def test_simulate_csv_is_a_log(sim_csv):
    lg = read_log(sim_csv)
    assert set(lg.channels) == {"x1", "x2", "v1", "v2", "a1", "a2", "tire_force", "s"}
    assert lg.channels == tuple(c for c in CHANNELS if c in lg.channels)
    data = np.genfromtxt(sim_csv, delimiter=",", names=True)
    np.testing.assert_array_equal(np.asarray(lg.channel("s")), data["suspension_deflection"])
    np.testing.assert_array_equal(np.asarray(lg.channel("v1")), data["v1"])
    assert np.all(np.isfinite(np.asarray(lg.sigma))) and np.all(np.asarray(lg.sigma) > 0)


def test_fit_model_reproduces_v1_v2(sim_csv, passenger):
    """The fit's model of v1 (= xb1' - z', z' of the spline through the log's z, or of the
    known road) and of v2 matches the simulated columns at the true parameters."""
    lg = read_log(sim_csv)
    y = np.asarray(lg.y)
    # the spline's z' is least accurate at the ends (natural end conditions): interior only
    for roads, part, tol in ((None, slice(3, -3), 3e-3), ([parse_road(CHIRP)], slice(None), 1e-5)):
        prob = build_problem(passenger, [lg], roads=roads, substeps=4)
        model, ok = log_model(prob, jnp.zeros(prob.n_unknowns), 0)
        assert bool(ok)
        for c in ("v1", "v2"):
            i = lg.channels.index(c)
            e = np.abs(np.asarray(model)[part, i] - y[part, i])
            assert np.max(e) / np.max(np.abs(y[:, i])) < tol, (c, roads, np.max(e))


@pytest.mark.slow
def test_chain_simulate_fit_sweep_tune(sim_csv, tmp_path, capsys, passenger):
    """simulate -> fit (no --ignore) -> sweep and tune with --params fit.json."""
    fit_json = tmp_path / "fit.json"
    rc, _, err = _run(capsys, "fit", sim_csv, "--init", "k1=1.8e5,mu1=8e5", "--out", fit_json,
                      "--quiet")  # fmt: skip
    assert rc == 0, err
    doc = json.loads(fit_json.read_text())
    assert set(doc["rms_residual"]) >= {"v1", "v2", "s"}
    # noise-free log: the bias is the model's own (mostly v1's z' from the spline of z,
    # weighted by a noise floor far below it); 0.6 % in mu1 on this short log
    for k, rel in (("k1", 2e-3), ("k2", 2e-3), ("c2", 2e-3), ("mu1", 1.5e-2)):
        assert doc["params"][k] == pytest.approx(float(getattr(passenger, k)), rel=rel), k
    assert QuarterCar.from_json(fit_json).to_dict() == doc["params"]
    sweep = tmp_path / "sweep.csv"
    rc, _, err = _run(capsys, "sweep", "--params", fit_json, "--z0", "0.01", "--omega", "5:60:4",
                      "--method", "asymptotic", "--out", sweep, "--quiet")  # fmt: skip
    assert rc == 0, err
    assert len(sweep.read_text().splitlines()) == 5
    rc, out, err = _run(capsys, "tune", "--params", fit_json, "--road",
                        "iso8608:class=C,speed=20,components=50", "--tune", "c2", "--outer", "3",
                        "--inner", "10", "--validate-t1", "0", "--quiet")  # fmt: skip
    assert rc == 0, err
    t = json.loads(out)
    assert t["initial"]["params"]["k1"] == doc["params"]["k1"]
    rc, out, err = _run(capsys, "normal-form", "--params", fit_json)
    assert rc == 0, err
    assert json.loads(out)["params"] == doc["params"]


def _log_with_columns(path, names):
    t = np.arange(60) * 0.01
    cols = {"t": t, "z": 0.001 * np.sin(3 * t)}
    for n in names:
        cols[n] = 0.01 * np.cos(5 * t + len(n))
    path.write_text(",".join(cols) + "\n" + "\n".join(
        ",".join(f"{cols[k][i]:.17g}" for k in cols) for i in range(len(t))) + "\n")  # fmt: skip
    return cols


def test_columns_mapping(tmp_path, capsys):
    p = tmp_path / "log.csv"
    cols = _log_with_columns(p, ["a1_abs", "defl", "x2"])
    lg = read_log(p, columns={"a1": "a1_abs", "s": "defl"})
    assert lg.channels == ("x2", "s", "a1")
    np.testing.assert_array_equal(np.asarray(lg.channel("a1")), cols["a1_abs"])
    out = tmp_path / "f.json"
    bad = [
        (["--columns", "a9=a1_abs,s=defl"], ["a9=a1_abs", "unknown channel 'a9'"]),
        (["--columns", "a1=nope,s=defl"], ["no column 'nope'", "a1=nope"]),
        (["--columns", "a1"], ["'a1' is not CHANNEL=COLUMN"]),
        (["--columns", "a1=a1_abs,a1=defl"], ["channel a1 given twice"]),
        ([], ["unknown column(s) a1_abs, defl", "--columns"]),
    ]
    for extra, needles in bad:
        rc, _, err = _run(capsys, "fit", p, *extra, "--out", out)
        _user_error(rc, err, *needles)
        assert not out.exists()


def test_s_and_suspension_deflection_together_is_an_error(tmp_path):
    p = tmp_path / "log.csv"
    _log_with_columns(p, ["s", "suspension_deflection"])
    with pytest.raises(QcarInputError, match="same channel"):
        read_log(p)


def test_params_from_results(tmp_path, capsys):
    nf = tmp_path / "nf.json"
    rc, _, err = _run(capsys, "normal-form", "--k2", "2.5e4", "--out", nf)
    assert rc == 0, err
    assert QuarterCar.from_json(nf).to_dict()["k2"] == 2.5e4
    fleet = tmp_path / "fleet.json"
    fleet.write_text(json.dumps({"fleet": {"car1": {"params": {}}, "car2": {"params": {}}}}))
    rc, _, err = _run(capsys, "normal-form", "--params", fleet)
    _user_error(rc, err, "fleet fit", "car1, car2")


def test_output_permissions(tmp_path):
    old = os.umask(0o022)
    try:
        write_json(tmp_path / "a.json", {"x": 1})
        os.umask(0o027)
        write_json(tmp_path / "b.json", {"x": 1})
    finally:
        os.umask(old)
    assert stat.S_IMODE((tmp_path / "a.json").stat().st_mode) == 0o644
    assert stat.S_IMODE((tmp_path / "b.json").stat().st_mode) == 0o640
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.json", "b.json"]  # no temporaries


def test_output_paths_refused_before_work(tmp_path, capsys, monkeypatch):
    import qcar_jax.cli._run_simulate as sim_cmd

    def boom(*a, **k):
        raise AssertionError("computed before checking the output path")

    monkeypatch.setattr(sim_cmd, "simulate", boom)
    base = ["simulate", "--road", "harmonic:z0=0.01,omega=30", "--t1", "0.1"]
    cases = [
        (["--out", tmp_path], ["--out", "is a folder"]),
        (["--out", "."], ["--out '.'", "is a folder"]),
        (["--plot", tmp_path], ["--plot", "is a folder"]),
        (["--out", "/proc/x.csv"], ["--out '/proc/x.csv'", "not writable"]),
        (["--out", tmp_path / "no" / "x.csv"], ["does not exist"]),
    ]
    for extra, needles in cases:
        rc, _, err = _run(capsys, *base, *extra)
        _user_error(rc, err, *needles)
    rc, _, err = _run(capsys, "demo", "--out-dir", tmp_path / "x.csv")
    _user_error(rc, err, "--out-dir", "does not exist")
    rc, _, err = _run(capsys, "fit", "x.csv", "--plot", tmp_path)
    _user_error(rc, err, "--plot", "is a folder")


@pytest.mark.parametrize("text", ["-1e6", "-1.5E+3", "-.5e4", "-1000000.0"])
def test_negative_numbers_any_notation(text, capsys):
    rc, out, err = _run(capsys, "normal-form", "--mu1", text)
    assert rc == 0, err
    assert json.loads(out)["params"]["mu1"] == float(text)


def test_negative_mu1_simulate_and_refused_k1(tmp_path, capsys):
    out = tmp_path / "s.csv"
    rc, _, err = _run(capsys, "simulate", "--road", "harmonic:z0=0.01,omega=30", "--t1", "0.05",
                      "--mu1", "-1e6", "--out", out)  # fmt: skip
    assert rc == 0, err
    assert out.read_text().startswith("t,z,")
    rc, _, err = _run(capsys, "simulate", "--road", "harmonic:z0=0.01,omega=30", "--t1", "0.05",
                      "--k1", "-2e5", "--out", tmp_path / "k.csv")  # fmt: skip
    _user_error(rc, err, "k1 = -200000", "must be positive")
    rc, _, err = _run(capsys, "normal-form", "--c2", "-inf")
    _user_error(rc, err, "--c2", "not finite")


def test_messages_print_plain_numbers(tmp_path):
    cols = {"t": np.array([0.0, 0.1, 0.3, 0.3]), "a2": np.array([1.0, np.nan, 2.0, 3.0])}
    with pytest.raises(QcarInputError) as e:
        check_columns(cols, "log 'x'")
    assert "column 'a2' is nan" in str(e.value) and "np." not in str(e.value)
    cols["a2"] = np.ones(4)
    with pytest.raises(QcarInputError) as e:
        check_columns(cols, "log 'x'")
    assert "t = 0.3" in str(e.value) and "np." not in str(e.value)


def test_help_points_to_project_docs(capsys):
    for argv in ([], ["simulate"], ["fit"], ["sweep"], ["tune"], ["presets"], ["normal-form"]):
        assert main([*argv, "--help"]) == 0
        out = capsys.readouterr().out
        assert "docs/formats.md" in out and "docs/model.md" in out, argv
        assert "FORMATS.md" not in out and "MODEL.md" not in out, argv


def test_simulate_plot_labels(tmp_path, monkeypatch):
    """The plot's curves are measured from the static equilibrium and named as the docs
    name them (dx1 = x1 - x1s, dx2 = x2 - x2s); dx1 starts at 0 for a harmonic input."""
    pytest.importorskip("matplotlib")
    import qcar_jax.report._plots as plots

    car = QuarterCar.preset("passenger")
    from qcar_jax import Harmonic, simulate
    from qcar_jax.report import simulation_table

    sim = simulate(car, Harmonic(z0=0.01, omega=30.0), 0.2, dt=0.01)
    _, cols = simulation_table(sim)
    captured = {}

    def keep(fig, path):
        captured["lines"] = {ln.get_label(): ln.get_ydata() for ln in fig.axes[0].get_lines()}

    monkeypatch.setattr(plots, "save_figure", keep)
    plots.plot_simulation(cols, str(tmp_path / "s.png"), static=car.static_equilibrium())
    lines = captured["lines"]
    dx1 = next(v for k, v in lines.items() if k.startswith("dx1 = x1 - x1s"))
    dx2 = next(v for k, v in lines.items() if k.startswith("dx2 = x2 - x2s"))
    x1s, x2s, _ = car.static_equilibrium()
    np.testing.assert_allclose(dx1, 1e3 * (cols["x1"] - float(x1s)), rtol=1e-12)
    np.testing.assert_allclose(dx2, 1e3 * (cols["x2"] - float(x2s)), rtol=1e-12)
    assert abs(dx1[0]) < 1e-9 and dx2[0] == pytest.approx(10.0, rel=1e-9)  # z(0) = 10 mm
    assert not any("xb1" in k for k in lines)
    plots.plot_simulation(cols, str(tmp_path / "t.png"))  # default: from the first sample
    np.testing.assert_allclose(captured["lines"][next(iter(lines))], lines[next(iter(lines))])
