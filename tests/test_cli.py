"""The qcar command line: outputs of presets / normal-form / simulate, and bad input."""

import json

import numpy as np
import pytest

import qcar_jax as qj
from qcar_jax.cli import main


def run(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def assert_user_error(code, err, *patterns):
    assert code == 2, err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    assert "Traceback" not in err
    for p in patterns:
        assert p in lines[0], (p, lines[0])


def test_presets(capsys):
    code, out, _ = run(capsys, "presets", "--json")
    assert code == 0
    table = {row["name"]: row for row in json.loads(out)}
    assert table["passenger"]["values"] == {
        "m1": 40.0,
        "m2": 300.0,
        "k1": 2e5,
        "k2": 2e4,
        "c2": 1500.0,
        "mu1": 1e6,
        "g": 9.81,
    }
    assert "truck" in table and all(row["source"] for row in table.values())


def test_normal_form_json(capsys, tmp_path):
    out = tmp_path / "nf.json"
    code, _, err = run(capsys, "normal-form", "--out", str(out))
    assert code == 0, err
    d = json.loads(out.read_text())
    for key in (
        "params",
        "about",
        "static",
        "omega",
        "A",
        "P",
        "P_inv",
        "eigenvector_scaling",
        "modal_damping",
        "quadratic",
        "forcing",
        "escape",
    ):
        assert key in d
    assert d["about"] == "equilibrium"
    assert d["omega"][0] == pytest.approx(7.700, abs=5e-4)
    assert d["omega"][1] == pytest.approx(67.74, abs=5e-3)
    assert np.shape(d["quadratic"]) == (2, 3)
    assert set(d["forcing"]) == {"z", "zdot", "zddot", "gravity"}
    code, o2, _ = run(capsys, "normal-form", "--about", "origin")
    d0 = json.loads(o2)
    assert d0["about"] == "origin" and d0["omega"][1] == pytest.approx(74.20, abs=5e-3)
    # values match the library
    nf = qj.normal_form(qj.QuarterCar.preset("passenger"))
    np.testing.assert_allclose(d["P_inv"], np.asarray(nf.P_inv), rtol=1e-15)


def test_params_file_and_overrides(capsys, tmp_path):
    p = tmp_path / "car.json"
    p.write_text(json.dumps({"m1": 45, "m2": 350, "k1": 2.2e5, "k2": 2.5e4, "c2": 1800, "mu1": 0}))
    code, out, err = run(capsys, "normal-form", "--params", str(p), "--c2", "2000")
    assert code == 0, err
    d = json.loads(out)
    assert d["params"]["m1"] == 45 and d["params"]["c2"] == 2000 and d["params"]["g"] == 9.81


def test_simulate_csv(capsys, tmp_path):
    out = tmp_path / "sim.csv"
    code, _, err = run(
        capsys,
        "simulate",
        "--road",
        "harmonic:z0=0.01,omega=30",
        "--t1",
        "0.5",
        "--dt",
        "0.01",
        "--out",
        str(out),
    )
    assert code == 0, err
    lines = out.read_text().splitlines()
    assert lines[0] == "t,z,x1,x2,v1,v2,a1,a2,tire_force,suspension_deflection"
    data = np.loadtxt(out, delimiter=",", skiprows=1)
    assert data.shape == (51, 10)
    car = qj.QuarterCar.preset("passenger")
    # at rest: tire load = (m1 + m2) g, zero deflection
    assert data[0, 8] == pytest.approx(float(car.weight), rel=1e-12)
    assert data[0, 9] == pytest.approx(0.0, abs=1e-15)
    # same numbers as the library
    sim = qj.simulate(car, qj.Harmonic(z0=0.01, omega=30.0), 0.5, dt=0.01)
    np.testing.assert_allclose(data[:, 3], np.asarray(sim.x2), rtol=1e-15)


@pytest.mark.slow
def test_simulate_escape_warns_and_truncates(capsys, tmp_path):
    out = tmp_path / "esc.csv"
    code, _, err = run(
        capsys, "simulate", "--road", "harmonic:z0=0.2,omega=67", "--t1", "1", "--out", str(out)
    )
    assert code == 0
    assert "escaped its potential well" in err
    data = np.loadtxt(out, delimiter=",", skiprows=1)
    assert 10 < len(data) < 1001 and np.all(np.isfinite(data))


@pytest.mark.slow
def test_simulate_max_steps_error(capsys, tmp_path):
    out = tmp_path / "x.csv"
    code, _, err = run(
        capsys,
        "simulate",
        "--road",
        "harmonic:z0=0.01,omega=30",
        "--t1",
        "5",
        "--max-steps",
        "20",
        "--out",
        str(out),
    )
    assert_user_error(code, err, "--max-steps 20")
    assert not out.exists()


BAD = [
    (["--m1", "-40"], ["m1 = -40", "must be positive"]),
    (["--m2", "0"], ["m2 = 0", "must be positive"]),
    (["--k1", "0"], ["k1 = 0", "must be positive"]),
    (["--k2", "-1"], ["k2 = -1", "must be positive"]),
    (["--c2", "-5"], ["c2 = -5", "non-negative"]),
    (["--mu1", "nan"], ["--mu1", "not finite"]),
    (["--k1", "inf"], ["--k1", "not finite"]),
    (["--mu1", "5e6"], ["no static equilibrium", "mu1 must be <=", "= 2.99814e+06"]),
    (["--preset", "bus"], ["unknown preset 'bus'", "passenger"]),
    (["--preset", "truck", "--params", "x.json"], ["either --preset or --params"]),
]


@pytest.mark.parametrize("extra, patterns", BAD)
def test_bad_vehicle_input(capsys, tmp_path, extra, patterns):
    out = tmp_path / "nf.json"
    code, _, err = run(capsys, "normal-form", *extra, "--out", str(out))
    assert_user_error(code, err, *patterns)
    assert not out.exists()


@pytest.mark.parametrize(
    "content, patterns",
    [
        (
            '{"m1": 40, "m2": 300, "k1": 2e5, "k2": 2e4, "c2": 1500, "mu1": 1e6, "k3": 1}',
            ["unknown parameter key", "'k3'"],
        ),
        ('{"m1": 40, "m2": 300', ["not valid JSON"]),
        ("[1, 2]", ["must hold a JSON object"]),
        ('{"m1": 40, "m2": 300, "k1": 2e5, "k2": 2e4, "c2": 1500}', ["missing parameter", "mu1"]),
        ('{"m1": "x", "m2": 300, "k1": 2e5, "k2": 2e4, "c2": 1500, "mu1": 0}', ["m1 = 'x'"]),
    ],
)
def test_bad_params_file(capsys, tmp_path, content, patterns):
    p = tmp_path / "car.json"
    p.write_text(content)
    out = tmp_path / "nf.json"
    code, _, err = run(capsys, "normal-form", "--params", str(p), "--out", str(out))
    assert_user_error(code, err, *patterns)
    assert not out.exists()


def test_missing_params_file(capsys):
    code, _, err = run(capsys, "normal-form", "--params", "/nonexistent/car.json")
    assert_user_error(code, err, "cannot read parameter file")


@pytest.mark.parametrize(
    "road, patterns",
    [
        ("harmonic:z0=0.01", ["exactly one of omega"]),
        ("sine:z0=1", ["unknown road kind 'sine'"]),
        ("harmonic:z0=x,omega=3", ["z0='x' is not a number"]),
        ("bump:height=0.05", ["missing key"]),
    ],
)
def test_bad_road(capsys, tmp_path, road, patterns):
    out = tmp_path / "s.csv"
    code, _, err = run(capsys, "simulate", "--road", road, "--t1", "1", "--out", str(out))
    assert_user_error(code, err, *patterns)
    assert not out.exists()


def test_bad_options(capsys, tmp_path):
    code, _, err = run(capsys, "simulate", "--road", "harmonic:z0=0.01,omega=3", "--t1", "-1")
    assert_user_error(code, err, "--t1 -1", "positive")
    code, _, err = run(
        capsys,
        "simulate",
        "--road",
        "harmonic:z0=0.01,omega=3",
        "--t1",
        "1",
        "--out",
        str(tmp_path / "no" / "such" / "dir.csv"),
    )
    assert_user_error(code, err, "does not exist")
    code, _, err = run(capsys, "simulate", "--t1", "1")
    assert_user_error(code, err, "--road")
    code, _, err = run(capsys, "frobnicate")
    assert_user_error(code, err, "invalid choice")


def test_help_states_units(capsys):
    assert main(["simulate", "--help"]) == 0
    out = capsys.readouterr().out
    assert "[m]" in out and "[s]" in out and "N s/m" in out
