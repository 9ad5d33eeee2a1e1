"""The installed ``qcar`` console script, run as a subprocess (its entry point sets
EQX_ON_ERROR=nan before JAX is imported): one command of each kind, and the exit-status
contract of docs/formats.md: 0 success, 2 bad input (one ``error:`` line, no traceback),
1 an internal failure (one ``internal error:`` line). Each run pays a JAX import, so the
commands are few and tiny; the heavier ones are marked slow."""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

QCAR = shutil.which("qcar", path=str(Path(sys.executable).parent)) or shutil.which("qcar")
pytestmark = pytest.mark.skipif(QCAR is None, reason="the qcar console script is not installed")


@pytest.fixture(scope="module")
def env(tmp_path_factory):
    # the suite's persistent cache where one is set: the in-process tests (same EQX_ON_ERROR
    # mode as the console script, see conftest.py) and earlier runs have compiled these programs
    cache = os.environ.get("QCAR_TEST_CACHE_DIR") or str(tmp_path_factory.mktemp("jaxcache"))
    e = dict(os.environ, QCAR_CACHE_DIR=cache)
    for k in ("EQX_ON_ERROR", "QCAR_DEBUG", "JAX_PLATFORMS"):
        e.pop(k, None)
    return e


def qcar(env, *argv, cwd=None, **extra_env):
    p = subprocess.run(
        [QCAR, *map(str, argv)],
        env=dict(env, **extra_env),
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=600,
    )
    return p.returncode, p.stdout, p.stderr


def one_line(err, prefix):
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith(prefix), err
    assert "Traceback" not in err
    return lines[0]


def test_presets_ok(env):
    rc, out, err = qcar(env, "presets", "--json")
    assert rc == 0, err
    assert "passenger" in {row["name"] for row in json.loads(out)}


def test_bad_input_exit_2(env, tmp_path):
    rc, _, err = qcar(env, "normal-form", "--k1", "-2e5", "--out", tmp_path / "nf.json")
    assert rc == 2
    assert "k1 = -200000" in one_line(err, "error: ")
    rc, _, err = qcar(env, "simulate", "--road", "harmonic:z0=0.01,omega=30", "--t1", "1",
                      "--out", tmp_path)  # fmt: skip
    assert rc == 2
    assert "is a folder" in one_line(err, "error: ")
    assert list(tmp_path.iterdir()) == []


def test_internal_failure_exit_1(env):
    """A genuine internal failure from outside: JAX cannot start the backend it is told
    to use (no TPU here), which is not the user's input."""
    rc, out, err = qcar(env, "normal-form", JAX_PLATFORMS="tpu")
    assert rc == 1, err
    assert "RuntimeError" in one_line(err, "internal error: ")
    assert out == ""


@pytest.mark.slow
def test_each_command_kind(env, tmp_path):
    """normal-form, simulate -> fit -> sweep and tune of the fitted vehicle, tiny sizes."""
    rc, out, err = qcar(env, "normal-form", "--mu1", "-1e6")
    assert rc == 0, err
    assert json.loads(out)["params"]["mu1"] == -1e6
    sim = tmp_path / "sim.csv"
    rc, _, err = qcar(env, "simulate", "--road", "chirp:z0=0.005,f0=0.5,f1=8,duration=1",
                      "--t1", "1", "--dt", "0.005", "--out", sim)  # fmt: skip
    assert rc == 0, err
    assert oct(sim.stat().st_mode & 0o777) == oct(0o666 & ~_umask())
    fit = tmp_path / "fit.json"
    rc, _, err = qcar(env, "fit", sim, "--fit", "k2,c2", "--out", fit, "--quiet")
    assert rc == 0, err
    assert json.loads(fit.read_text())["params"]["k2"] == pytest.approx(2e4, rel=1e-3)
    rc, out, err = qcar(env, "sweep", "--params", fit, "--z0", "0.01", "--omega", "5:60:3",
                        "--method", "asymptotic", "--quiet")  # fmt: skip
    assert rc == 0, err
    assert len(out.splitlines()) == 4
    rc, out, err = qcar(env, "tune", "--params", fit, "--road",
                        "iso8608:class=C,speed=20,components=50", "--tune", "c2", "--outer", "2",
                        "--inner", "5", "--validate-t1", "0", "--quiet")  # fmt: skip
    assert rc == 0, err
    assert "optimum" in json.loads(out)


def _umask() -> int:
    m = os.umask(0o022)
    os.umask(m)
    return m
