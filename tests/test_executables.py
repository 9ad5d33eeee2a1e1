"""The package's compiled-program wrappers (`qcar_jax._executables`): the same values
eagerly (a top-level program with the package's XLA options), inside a trace (plain jit:
JAX refuses compiler options on a nested jit) and under grad and vmap."""

import jax
import jax.numpy as jnp
import numpy as np

from qcar_jax import _executables as ex


def _f(x, scale):
    return jnp.sum(jnp.sin(scale * x) * jnp.exp(-x))


def test_options_on_cpu():
    opts = ex.options({"xla_backend_optimization_level": 0})
    if jax.default_backend() == "cpu":
        assert opts == {**ex.CPU_OPTIONS, "xla_backend_optimization_level": 0}
    else:
        assert opts == {"xla_backend_optimization_level": 0}


def test_wrappers_top_level_and_nested_agree():
    fj, j = ex.filter_jit(_f), ex.jit(_f)
    x = jnp.linspace(0.0, 2.0, 7)
    ref = float(np.sum(np.sin(1.5 * np.asarray(x)) * np.exp(-np.asarray(x))))
    assert abs(float(fj(x, 1.5)) - ref) < 1e-15
    assert abs(float(j(x, 1.5)) - ref) < 1e-15
    # inside an outer jit, grad and vmap the wrappers must inline (no compiler options)
    assert abs(float(jax.jit(lambda x: fj(x, 1.5))(x)) - ref) < 1e-15
    assert abs(float(jax.jit(lambda x: j(x, 1.5))(x)) - ref) < 1e-15
    g = jax.grad(lambda x: fj(x, 1.5))(x)
    gx = 1.5 * np.cos(1.5 * np.asarray(x)) * np.exp(-np.asarray(x)) - np.sin(
        1.5 * np.asarray(x)
    ) * np.exp(-np.asarray(x))
    np.testing.assert_allclose(np.asarray(g), gx, rtol=1e-14, atol=1e-15)
    v = jax.vmap(lambda s: j(x, s))(jnp.array([1.5, 0.5]))
    assert abs(float(v[0]) - ref) < 1e-15


_PREFETCH_SCRIPT = """
import sys
import jax
jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp
from qcar_jax import _executables as ex

ex.enable(sys.argv[1], session="probe")
if sys.argv[2] == "second":
    def no_build(*a):
        raise AssertionError("built again")
    ex._build = no_build
    served = "prefetched" if ex._PREFETCH else "none"
out = ex.call(("probe",), lambda x: jnp.cumsum(jnp.sin(x)), [jnp.linspace(0.0, 1.0, 5)])
print(sys.argv[2], float(out[-1]), served if sys.argv[2] == "second" else "")
"""


def test_second_process_loads_the_session_in_the_background(tmp_path):
    """A session's programs: built and listed at exit by the first process, loaded by the
    second one's prefetch thread (it must not build), with the same result; an edited
    list's digest line makes the third process load nothing."""
    import subprocess
    import sys

    def run(which):
        return subprocess.run(
            [sys.executable, "-c", _PREFETCH_SCRIPT, str(tmp_path), which],
            capture_output=True,
            text=True,
            timeout=120,
        )

    first = run("first")
    assert first.returncode == 0, first.stderr
    lines = (tmp_path / "session-probe.txt").read_text().split()
    assert len(lines) == 2 and (tmp_path / f"{lines[1]}.exe").exists()
    second = run("second")
    assert second.returncode == 0, second.stderr
    assert second.stdout.split()[0] == "second" and second.stdout.split()[2] == "prefetched"
    assert second.stdout.split()[1] == first.stdout.split()[1]
    (tmp_path / "session-probe.txt").write_text("0" * 64 + "\n" + lines[1] + "\n")
    third = run("second")  # stale digest line: nothing prefetched, loaded on demand instead
    assert third.returncode == 0, third.stderr
    assert third.stdout.split()[1] == first.stdout.split()[1]
