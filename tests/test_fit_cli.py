"""`qcar fit` through the CLI: the JSON contract and every bad input."""

import json

import numpy as np
import pytest

from qcar_jax import Chirp, synthetic_log
from qcar_jax.cli import main
from qcar_jax.identify._logs import write_log

T = np.arange(1201) * 2.5e-3
ROAD = Chirp(z0=0.01, f0=0.5, f1=10.0, length_s=3.0)
CH = ("x1", "x2", "a1", "a2")


@pytest.fixture(scope="module")
def logs(passenger, tmp_path_factory):
    d = tmp_path_factory.mktemp("logs")
    a, _ = synthetic_log(passenger, ROAD, T, channels=CH, noise=0.01, seed=1, vehicle="car1")
    b, _ = synthetic_log(
        passenger.replace(k1=1.8e5), ROAD, T, channels=CH, noise=0.01, seed=2, vehicle="car2"
    )
    u, _ = synthetic_log(passenger, ROAD, T, channels=CH, noise=0.01, seed=3)
    write_log(d / "a.csv", a)
    write_log(d / "b.npz", b)
    write_log(d / "u.csv", u)
    return d


def _run(capsys, *argv):
    rc = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return rc, out, err


def test_fit_json_contract(logs, tmp_path, capsys, passenger):
    out = tmp_path / "fit.json"
    png = tmp_path / "fit.png"
    rc, _, err = _run(
        capsys,
        "fit",
        logs / "a.csv",
        "--init",
        "k1=2.6e5,k2=1.4e4,c2=1950,mu1=7e5",
        "--out",
        out,
        "--plot",
        png,
        "--quiet",
    )
    assert rc == 0, err
    doc = json.loads(out.read_text())
    for key in (
        "params",
        "stderr",
        "correlation",
        "loss",
        "rms_residual",
        "converged",
        "iterations",
        "seconds",
        "warnings",
    ):
        assert key in doc
    assert set(doc["params"]) == {"m1", "m2", "k1", "k2", "c2", "mu1", "g"}
    assert list(doc["stderr"]) == ["k1", "k2", "c2", "mu1"]
    assert np.asarray(doc["correlation"]).shape == (4, 4)
    assert set(doc["rms_residual"]) == set(CH) and doc["converged"] is True
    for n in ("k1", "k2", "c2", "mu1"):
        truth = float(getattr(passenger, n))
        assert abs(doc["params"][n] - truth) < 4 * doc["stderr"][n]
    assert doc["vehicle"] == "car1"
    assert png.stat().st_size > 10_000
    assert not list(tmp_path.glob(".*tmp"))  # atomic writes leave no temporaries


@pytest.mark.slow
def test_fit_subset_stdout_and_order(logs, capsys, passenger):
    rc, out, err = _run(capsys, "fit", logs / "u.csv", "--fit", "mu1,k1", "--quiet")
    assert rc == 0, err
    doc = json.loads(out)
    assert list(doc["stderr"]) == ["mu1", "k1"]
    assert doc["params"]["k2"] == float(passenger.k2)


@pytest.mark.slow
def test_fleet_via_cli(logs, capsys):
    rc, out, err = _run(capsys, "fit", logs / "a.csv", logs / "b.npz", "--fleet", "--quiet")
    assert rc == 0, err
    doc = json.loads(out)
    assert set(doc["fleet"]) == {"car1", "car2"}
    assert abs(doc["fleet"]["car2"]["params"]["k1"] / 1.8e5 - 1) < 5e-3


@pytest.mark.slow
def test_checkpoint_resume_via_cli(logs, tmp_path, capsys):
    ck = tmp_path / "ck.npz"
    rc, out, err = _run(
        capsys,
        "fit",
        logs / "u.csv",
        "--steps",
        "2",
        "--checkpoint",
        ck,
        "--init",
        "k1=2.6e5",
        "--quiet",
    )
    assert rc == 0 and ck.is_file()
    assert json.loads(out)["converged"] is False
    rc, out, err = _run(
        capsys,
        "fit",
        logs / "u.csv",
        "--checkpoint",
        ck,
        "--resume",
        "--init",
        "k1=2.6e5",
        "--quiet",
    )
    assert rc == 0, err
    assert json.loads(out)["converged"] is True


def test_interrupt_leaves_no_output(logs, tmp_path, capsys, monkeypatch):
    import qcar_jax.identify._fit as F

    def boom(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(F, "fit", boom)
    out = tmp_path / "never.json"
    rc, _, err = _run(capsys, "fit", logs / "u.csv", "--out", out)
    assert rc == 130 and not out.exists() and "interrupted" in err


def _csv(path, header, rows, comment=None):
    text = (f"# {comment}\n" if comment else "") + ",".join(header) + "\n"
    text += "\n".join(",".join(repr(float(v)) for v in r) for r in rows) + "\n"
    path.write_text(text)
    return path


@pytest.fixture()
def good_rows():
    t = np.arange(100) * 0.01
    return np.column_stack([t, 0.002 * np.sin(5 * t), -0.018 + 1e-4 * np.sin(5 * t)])


@pytest.mark.parametrize(
    "case, match",
    [
        ("no_t", "missing required column.*t"),
        ("no_z", "missing required column.*z"),
        ("decreasing", "decreasing time"),
        ("duplicate", "duplicate time"),
        ("nan", "row 5, column 'x1'.*nan"),
        ("inf", "row 9, column 'z'.*inf"),
        ("short", "too few samples"),
        ("unknown", "unknown column.*wheel_speed"),
    ],
)
def test_bad_logs_via_cli(tmp_path, capsys, good_rows, case, match, monkeypatch):
    header = ["t", "z", "x1"]
    rows = good_rows.copy()
    if case == "no_t":
        header, rows = ["z", "x1"], rows[:, 1:]
    elif case == "no_z":
        header, rows = ["t", "x1"], rows[:, [0, 2]]
    elif case == "decreasing":
        rows[20, 0] = rows[18, 0]
    elif case == "duplicate":
        rows[20, 0] = rows[19, 0]
    elif case == "nan":
        rows[4, 2] = np.nan
    elif case == "inf":
        rows[8, 1] = np.inf
    elif case == "short":
        rows = rows[:10]
    elif case == "unknown":
        header = header + ["wheel_speed"]
        rows = np.column_stack([rows, rows[:, 0]])
    p = _csv(tmp_path / f"{case}.csv", header, rows)
    rc, out, err = _run(capsys, "fit", p)
    assert rc == 2 and out == ""
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and "Traceback" not in err
    assert __import__("re").search(match, lines[0]), lines[0]
    if case == "unknown":  # --ignore makes it valid input: the log reaches the fit
        import qcar_jax.identify._fit as F

        seen = {}

        def spy(*a, **k):
            seen["columns"] = True
            raise KeyboardInterrupt

        monkeypatch.setattr(F, "fit", spy)
        rc, _, err = _run(capsys, "fit", p, "--ignore", "wheel_speed", "--fit", "k1", "--quiet")
        assert rc == 130 and "columns" in seen, err


@pytest.mark.slow
def test_mixed_vehicles_via_cli(logs, capsys):
    for other in ("b.npz", "u.csv"):
        rc, out, err = _run(capsys, "fit", logs / "a.csv", logs / other)
        assert rc == 2 and err.startswith("error: ") and "different vehicles" in err
    rc, out, err = _run(capsys, "fit", logs / "a.csv", logs / "u.csv", "--same-vehicle", "--quiet")
    assert rc == 0, err


@pytest.mark.slow
def test_escaping_start_via_cli(logs, capsys, passenger):
    lim = float(passenger.k1) ** 2 / (4 * float(passenger.weight))
    rc, out, err = _run(
        capsys, "fit", logs / "u.csv", "--fit", "k1,k2,c2", "--mu1", f"{0.99 * lim:.6g}"
    )
    assert rc == 2 and "escapes the tire's potential well" in err and "--init" in err
    # with mu1 fitted, the fit retries from a safer start and says so
    rc, out, err = _run(capsys, "fit", logs / "u.csv", "--init", f"mu1={0.99 * lim:.6g}")
    assert rc == 0, err
    assert any("retried" in w for w in json.loads(out)["warnings"])


@pytest.mark.parametrize(
    "argv, match",
    [
        (["--fit", "k1,m1"], "cannot fit 'm1'"),
        (["--init", "k9=3"], "k9"),
        (["--init", "k1=abc"], "not a number"),
        (["--fit", "k1", "--init", "mu1=1e6"], "not in --fit"),
        (["--resume"], "--resume needs --checkpoint"),
        (["--noise", "a7=0.1"], "unknown channel"),
        (["--out", "/nonexistent/dir/x.json"], "does not exist"),
        (["--road", "chirp:z0=0.01"], "missing key"),
    ],
)
def test_bad_options(logs, capsys, argv, match):
    rc, out, err = _run(capsys, "fit", logs / "u.csv", *argv)
    assert rc == 2 and err.startswith("error: ") and match in err, err


@pytest.mark.parametrize(
    ("flags", "expected"),
    [((), "auto"), (("--fit-initial-state",), "yes"), (("--no-fit-initial-state",), "no")],
)
def test_initial_state_options_reach_fit(logs, capsys, monkeypatch, flags, expected):
    import qcar_jax.identify._fit as F

    seen = {}

    def spy(*a, **k):
        seen["fis"] = k["fit_initial_state"]
        raise KeyboardInterrupt

    monkeypatch.setattr(F, "fit", spy)
    rc, _, _ = _run(capsys, "fit", logs / "u.csv", *flags)
    assert rc == 130 and seen["fis"] == expected


@pytest.mark.slow
def test_executable_cache_serves_the_fit(logs, tmp_path):
    """`qcar fit` through the on-disk executable cache (`qcar_jax._executables.filter_jit`),
    in fresh processes as a user runs it: (a) without it, (b) building the fit's programs,
    (c) loading them (no file rewritten, no fit program traced: each is traced as ``flat``
    when built). The three JSON results hold the same estimates, standard errors and loss,
    bit for bit: the same programs, compiled once. Then (d, e) the same with
    ``EQX_ON_ERROR=raise`` (`python -m qcar_jax.cli`, or a user's setting): its programs
    are keyed apart, and those without checks are the same HLO as (b)'s, already in JAX's
    persistent cache. They must be compiled afresh all the same: an executable that JAX's
    cache served serializes without its kernels, and (e) loading it failed with "Function
    ... not found" until `_build` reset JAX's cache state around its compilation."""
    import os
    import subprocess
    import sys

    env = dict(os.environ, QCAR_CACHE_DIR=str(tmp_path / "cache"), JAX_LOG_COMPILES="1")
    env["EQX_ON_ERROR"] = "nan"  # as the qcar entry point sets it
    exe_dir = tmp_path / "cache" / "executables"
    args = ["fit", str(logs / "a.csv"), "--init", "k1=2.6e5,k2=1.4e4,c2=1950,mu1=7e5", "--quiet"]
    docs, traced, stamps = [], [], []
    modes = [("off", "nan"), ("on", "nan"), ("on", "nan"), ("on", "raise"), ("on", "raise")]
    for i, (mode, on_error) in enumerate(modes):
        out = tmp_path / f"{i}.json"
        p = subprocess.run(
            [sys.executable, "-m", "qcar_jax.cli", *args, "--out", str(out)],
            env=dict(env, QCAR_EXECUTABLE_CACHE=mode, EQX_ON_ERROR=on_error),
            capture_output=True,
            text=True,
            timeout=600,
        )
        assert p.returncode == 0, p.stderr[-2000:]
        docs.append(json.loads(out.read_text()))
        traced.append(p.stderr.count("Finished tracing flat "))
        stamps.append({f.name: f.stat().st_mtime_ns for f in exe_dir.glob("*.exe")})
    assert stamps[0] == {} and len(stamps[1]) >= 3 and stamps[2] == stamps[1], stamps
    assert traced[0] == 0 and traced[1] == len(stamps[1]) and traced[2] == 0, traced
    assert len(stamps[3]) > len(stamps[1]) and stamps[4] == stamps[3], stamps
    assert traced[4] == 0, traced
    for key in ("params", "stderr", "loss"):
        assert docs[0][key] == docs[1][key] == docs[2][key], key
        assert docs[3][key] == docs[4][key], key
    for name, value in docs[0]["params"].items():  # the checked programs: the same fit
        assert docs[3]["params"][name] == pytest.approx(value, rel=1e-9), name
