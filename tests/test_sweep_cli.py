"""`qcar sweep` and `qcar demo`: the docs/formats.md CSV, values, bad inputs, the cache."""

import json
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from qcar_jax._io import read_table
from qcar_jax.cli import main
from qcar_jax.report import sweep_header
from qcar_jax.steady._sweep import exact_sweep

GRID = "2:150:16"  # 16 points: the same compiled chunk in every exact test here
EXACT_FLAGS = ["converged", "stable", "max_floquet", "tire_tension", "escaped"]


@pytest.fixture(autouse=True)
def _no_home_cache(monkeypatch):
    monkeypatch.setenv("QCAR_CACHE_DIR", "off")


def run(args, capsys):
    rc = main(args)
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def header_of(path):
    with open(path) as f:
        return f.readline().strip().split(",")


def test_exact_csv_header_and_values(tmp_path, capsys, passenger):
    out = tmp_path / "s.csv"
    rc, _, err = run(
        [
            "sweep",
            "--z0",
            "0.01",
            "--omega",
            GRID,
            "--method",
            "exact",
            "--out",
            str(out),
            "--quiet",
        ],
        capsys,
    )
    assert rc == 0, err
    assert header_of(out) == ["omega"] + sweep_header(3) + EXACT_FLAGS
    t = read_table(out, allow_other=True)
    om = np.linspace(2, 150, 16)
    np.testing.assert_allclose(t["omega"], om, rtol=1e-15)
    r = exact_sweep(passenger, om, 0.01, harmonics=3)
    np.testing.assert_allclose(t["x1_c1"], r.harmonics.cos[:, 0, 0], rtol=1e-14, atol=1e-18)
    np.testing.assert_allclose(t["x2_s3"], r.harmonics.sin[:, 1, 2], rtol=1e-12, atol=1e-18)
    np.testing.assert_allclose(t["x1_mean"], r.harmonics.mean[:, 0], rtol=1e-12, atol=1e-18)
    assert set(np.unique(t["converged"])) == {1.0} and set(np.unique(t["stable"])) == {1.0}
    np.testing.assert_allclose(t["max_floquet"], r.max_floquet, rtol=1e-14)
    # docs/formats.md: x(t) - xs = mean + sum_k ...; the exact averaged identity mean(x2 - x1) = 0
    np.testing.assert_allclose(t["x2_mean"] - t["x1_mean"], 0.0, atol=1e-13)


def test_asymptotic_and_both_headers(tmp_path, capsys):
    pytest.importorskip("qcar_jax.steady._asymptotic")
    a = tmp_path / "a.csv"
    rc, _, err = run(
        [
            "sweep",
            "--omega",
            GRID,
            "--method",
            "asymptotic",
            "--order",
            "2",
            "--harmonics",
            "3",
            "--out",
            str(a),
        ],
        capsys,
    )
    assert rc == 0, err
    assert header_of(a) == (
        ["omega"] + sweep_header(3) + ["valid", "tire_tension", "closed_form_liftoff_z0"]
    )
    ta = read_table(a, allow_other=True)
    np.testing.assert_allclose(ta["x1_c3"], 0.0)  # order 2 has no third harmonic
    b = tmp_path / "b.csv"
    png = tmp_path / "b.png"
    rc, _, err = run(
        [
            "sweep",
            "--omega",
            GRID,
            "--method",
            "both",
            "--out",
            str(b),
            "--plot",
            str(png),
            "--quiet",
        ],
        capsys,
    )
    assert rc == 0, err
    assert header_of(b) == (
        ["omega"]
        + sweep_header(3, "asym_")
        + ["asym_valid", "asym_tire_tension", "closed_form_liftoff_z0"]
        + sweep_header(3, "exact_")
        + ["exact_" + f for f in EXACT_FLAGS]
    )
    tb = read_table(b, allow_other=True)
    ok = tb["asym_valid"] == 1
    # order-3 closed form and exact agree where the closed form says it is valid
    rel = np.abs(tb["asym_x1_c1"] - tb["exact_x1_c1"])[ok] / 0.01
    assert ok.sum() >= 12 and rel.max() < 1e-3
    assert png.stat().st_size > 10_000


def test_grid_options(tmp_path, capsys):
    out = tmp_path / "g.csv"
    rc, _, err = run(
        ["sweep", "--omega", "1:20:16", "--log", "--hz", "--out", str(out), "--quiet"], capsys
    )
    assert rc == 0, err
    np.testing.assert_allclose(
        read_table(out, allow_other=True)["omega"], 2 * np.pi * np.geomspace(1, 20, 16), rtol=1e-14
    )
    f = tmp_path / "om.txt"
    f.write_text("# rad/s\n5\n\n30.5\n70\n")
    rc, _, err = run(["sweep", "--omega-file", str(f), "--out", str(out), "--quiet"], capsys)
    assert rc == 0, err
    np.testing.assert_allclose(
        read_table(out, allow_other=True, min_rows=1)["omega"], [5, 30.5, 70]
    )


@pytest.mark.parametrize(
    "args, needle",
    [
        (["--omega", "2:150"], "START:STOP:N"),
        (["--omega", "2:150:0"], "N 0 must be >= 1"),
        (["--omega", "2:150:x"], "is not an integer"),
        (["--omega", "a:150:10"], "is not a number"),
        (["--omega", "0:150:10"], "must be positive"),
        (["--omega", "5:5:10"], "equal"),
        (["--omega", GRID, "--z0", "nan"], "not finite"),
        (["--omega", GRID, "--z0", "-0.01"], "non-negative"),
        (["--omega", GRID, "--order", "0"], "--order 0 must be >= 1"),
        (["--omega", GRID, "--harmonics", "0"], "--harmonics 0 must be >= 1"),
        (["--omega-file", "/nonexistent/om.txt"], "does not exist"),
        ([], "--omega START:STOP:N or --omega-file"),
        (["--omega", GRID, "--omega-file", "x"], "not allowed with"),
        (["--omega", GRID, "--mu1", "1e9"], "no static equilibrium"),
        (["--omega", GRID, "--out", "/nonexistent/dir/s.csv"], "does not exist"),
    ],
)
def test_bad_input(args, needle, capsys):
    rc, out, err = run(["sweep", *args], capsys)
    assert rc == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and needle in lines[0], err
    assert "Traceback" not in err


def test_escape_is_flagged_not_fatal(tmp_path, capsys):
    out = tmp_path / "e.csv"
    rc, _, err = run(
        ["sweep", "--z0", "0.2", "--omega", "60:75:16", "--out", str(out), "--quiet"], capsys
    )
    assert rc == 0
    t = np.genfromtxt(out, delimiter=",", names=True)  # NaN coefficients: not read_table
    assert t["escaped"].sum() > 0 and "escape the tire potential well" in err
    assert np.all(np.isnan(t["x1_c1"][t["escaped"] == 1]))


@pytest.mark.slow
def test_demo(tmp_path, capsys):
    rc, out, err = run(["demo", "--out-dir", str(tmp_path), "--quiet"], capsys)
    assert rc == 0, err
    assert (tmp_path / "qcar-demo.png").stat().st_size > 20_000
    assert "300/300 converged" in out and "wheel hop" in out


_CACHE_SCRIPT = textwrap.dedent(
    """
    import json, sys
    from jax import monitoring
    ev = []
    monitoring.register_event_listener(lambda name, **kw: ev.append(name))
    from qcar_jax.cli import main
    rc = main(["sweep", "--z0", "0.01", "--omega", "2:150:40", "--quiet", "--out", sys.argv[1]])
    print(json.dumps({"rc": rc, "hits": ev.count("/jax/compilation_cache/cache_hits"),
                      "misses": ev.count("/jax/compilation_cache/cache_misses")}))
    """
)


@pytest.mark.slow
def test_repeated_sweep_does_not_compile_again(tmp_path):
    """The exact sweep program has no host callbacks, so JAX's persistent cache stores it
    (measured with the library default EQX_ON_ERROR, i.e. without the CLI entry's help)."""
    env = dict(os.environ, QCAR_CACHE_DIR=str(tmp_path / "cache"), QCAR_EXECUTABLE_CACHE="off")
    env.pop("EQX_ON_ERROR", None)
    runs = []
    for i in range(2):
        p = subprocess.run(
            [sys.executable, "-c", _CACHE_SCRIPT, str(tmp_path / f"{i}.csv")],
            env=env,
            capture_output=True,
            text=True,
            timeout=300,
            check=True,
        )
        runs.append(json.loads(p.stdout.strip().splitlines()[-1]))
    assert runs[0]["rc"] == runs[1]["rc"] == 0
    assert runs[0]["misses"] >= 1
    assert runs[1]["misses"] == 0 and runs[1]["hits"] >= 1, runs
    # the sweep's own program among them (not only small host-side operations: a program
    # with an Equinox check's callback, as once from the closed-form start, is never stored)
    assert any(f.name.startswith("jit_batch-") for f in (tmp_path / "cache").iterdir())
    a = (tmp_path / "0.csv").read_text()
    assert a == (tmp_path / "1.csv").read_text()


@pytest.mark.slow
def test_continuation_csv_folds_and_plot(tmp_path, capsys, passenger):
    """`qcar sweep --continuation` through the wheel-hop folds (c2 = 100, z0 = 0.004; the
    car and truncation of tests/test_periodic.py's branch, so the compiled corrector is
    shared): CSV columns, the ends against an independent grid sweep, the folds."""
    out, png = tmp_path / "b.csv", tmp_path / "b.png"
    z0 = 0.004
    args = ["sweep", "--continuation", "--z0", str(z0), "--omega", "50:75", "--c2", "100"]
    rc, _, err = run([*args, "--ds", "0.3", "--out", str(out), "--plot", str(png)], capsys)
    assert rc == 0, err
    flags = ["max_floquet", "stable", "converged", "harmonics_used", "tail", "fold"]
    assert header_of(out) == ["omega"] + sweep_header(3) + flags
    t = read_table(out, allow_other=True)
    assert t["omega"][0] == 50.0 and t["omega"][-1] >= 75.0
    assert np.all(t["converged"] == 1) and np.all(t["harmonics_used"] >= 16)
    # the two ends (single-valued response) against exact_sweep from the linear start:
    # 1e-9 z0 (corrector tolerance 1e-9 in z0-scaled units)
    r = exact_sweep(passenger.replace(c2=100.0), t["omega"][[0, -1]], z0)
    for k, col in ((0, "x1_c1"), (0, "x1_s1")):
        ref = (r.harmonics.cos if col.endswith("c1") else r.harmonics.sin)[:, k, 0]
        np.testing.assert_allclose(t[col][[0, -1]], ref, atol=1e-9 * z0)
    # two folds; a fold is where a Floquet multiplier crosses +1 (within the step's
    # resolution of the branch, as in test_periodic's check: 0.05)
    folds = np.flatnonzero(t["fold"] == 1)
    assert folds.size == 2
    np.testing.assert_allclose(t["max_floquet"][folds], 1.0, atol=0.05)
    i, j = folds
    assert np.all(t["stable"][i + 2 : j - 1] == 0) and np.all(t["stable"][: i - 1] == 1)
    assert png.stat().st_size > 10_000


@pytest.mark.parametrize(
    "args, needle",
    [
        (["--omega", "50:75:10"], "give START:STOP"),
        (["--omega-file", "x.txt"], "needs --omega START:STOP"),
        (["--omega", "50:75", "--method", "both"], "use --method exact"),
        (["--omega", "50:75", "--ds", "0"], "--ds 0 must be positive"),
        (["--omega", "50:50"], "equal"),
    ],
)
def test_continuation_bad_input(args, needle, capsys):
    rc, _, err = run(["sweep", "--continuation", *args], capsys)
    assert rc == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0], err


@pytest.mark.slow
def test_executable_cache_loads_the_sweep_without_tracing(tmp_path):
    """`qcar sweep --method exact` through the on-disk executable cache
    (`qcar_jax._executables`), in fresh processes: (a) without it (fills JAX's cache),
    (b) with it (builds the executable, compiled afresh although JAX's cache holds the
    program: an executable loaded from there serializes without its kernels), (c) with it
    again (loads it: the file is not rewritten and the sweep program is not traced). The
    processes run as a user's do, outside the suite's XLA settings (conftest.py): (a)
    compiles at XLA's full optimisation (``QCAR_QUICK_COMPILE_ROWS=0``), (b) and (c) at the
    CLI's quick compilation of a small sweep (LLVM level 0). (b) and (c) are the same
    byte for byte, and (a) agrees with them to rounding (1e-13 of each column's scale):
    the same arithmetic, differently optimised."""
    env = dict(os.environ, QCAR_CACHE_DIR=str(tmp_path / "cache"), JAX_LOG_COMPILES="1")
    env["EQX_ON_ERROR"] = "nan"  # as the qcar entry point sets it
    flags = env.get("XLA_FLAGS", "").replace("--xla_backend_optimization_level=0", "")
    env["XLA_FLAGS"] = flags.strip()
    quick = ["0", "4096", "4096"]
    args = ["sweep", "--method", "exact", "--omega", "2:150:64", "--quiet", "--out"]
    exe_dir = tmp_path / "cache" / "executables"
    logs, stamps = [], []
    for i, mode in enumerate(["off", "on", "on"]):
        p = subprocess.run(
            [sys.executable, "-m", "qcar_jax.cli", *args, str(tmp_path / f"{i}.csv")],
            env=dict(env, QCAR_EXECUTABLE_CACHE=mode, QCAR_QUICK_COMPILE_ROWS=quick[i]),
            capture_output=True,
            text=True,
            timeout=600,
        )
        assert p.returncode == 0, p.stderr[-2000:]
        logs.append(p.stderr)
        stamps.append({f.name: f.stat().st_mtime_ns for f in exe_dir.glob("*.exe")})
    assert stamps[0] == {} and len(stamps[1]) == 1 and stamps[2] == stamps[1]
    traced = [s.count("Finished tracing batch ") + s.count("Finished tracing flat ") for s in logs]
    assert traced[0] >= 1 and traced[1] >= 1 and traced[2] == 0, traced
    csv = [(tmp_path / f"{i}.csv").read_bytes() for i in range(3)]
    assert csv[1] == csv[2]
    full, fast = (np.genfromtxt(tmp_path / f"{i}.csv", delimiter=",", names=True) for i in (0, 1))
    assert full.dtype.names == fast.dtype.names
    for name in full.dtype.names:
        scale = max(np.max(np.abs(full[name])), 1e-300)
        np.testing.assert_allclose(fast[name], full[name], rtol=0, atol=1e-13 * scale)
