"""Test configuration: float64 everywhere, a persistent compilation cache, and two workers
for a whole-suite run.

The library never flips global JAX settings; the tests do, as users are told to.

Equinox's runtime checks run in ``EQX_ON_ERROR=nan`` mode here, as in the ``qcar`` console
script (``src/qcar_entry.py``): programs then carry no host callbacks, so JAX stores them in
the persistent cache (``QCAR_TEST_CACHE_DIR``) and a second pytest worker, a CLI subprocess
or the next run loads them instead of compiling again. The tests that check that a traced
check *raises* take the ``eqx_raise`` fixture, which switches the mode back for that test
alone. Set ``EQX_ON_ERROR=raise`` in the environment to run the whole suite in the library
default mode (slower, nothing is cached that contains a check).

``pytest`` with no path (the whole suite, as CI runs it) uses two pytest-xdist workers with
whole files per worker (``--dist loadgroup``, one group per file: module fixtures and
compiled programs stay shared within a file; a file of independent heavy tests may set
``SPLIT_ACROSS_WORKERS = True``); ``pytest tests/test_x.py`` runs in this one process.
``-n N`` on the command line, or ``QCAR_TEST_WORKERS=N`` (0: no workers), overrides this.
"""

import os

os.environ.setdefault("EQX_ON_ERROR", "nan")  # before Equinox is imported (see above)
# one BLAS thread per test process, as the qcar console script sets (src/qcar_entry.py): two
# workers on two cores, and small solves that extra threads only slow down
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
# CLI commands run in-process by the tests keep plain jax.jit: the on-disk executable cache
# (qcar_jax._executables) would otherwise stay on for the rest of the worker's library tests;
# test_sweep_cli.py and test_fit_cli.py check it end to end in fresh processes
os.environ.setdefault("QCAR_EXECUTABLE_CACHE", "off")
# XLA:CPU's LLVM backend at optimisation level 0 for every program of the suite (and of the
# CLI subprocesses it starts): the suite is dominated by compilation, which this makes
# about 20 % shorter (225 -> 183 s for the quick suite on 2 cores, empty cache), while the
# arithmetic is the same (results agree to the last bits, test_sweep_cli.py checks it on a
# sweep against the library's default compilation). The CLI's own quick compilation of
# small sweeps is then redundant, and off, so that in-process CLI calls leave the worker's
# later sweeps on the same compiled programs.
if "xla_backend_optimization_level" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (
        os.environ.get("XLA_FLAGS", "") + " --xla_backend_optimization_level=0"
    ).strip()
os.environ.setdefault("QCAR_QUICK_COMPILE_ROWS", "0")

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
_cache = os.environ.get("QCAR_TEST_CACHE_DIR")
if _cache:
    jax.config.update("jax_compilation_cache_dir", _cache)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", -1)

import equinox._errors  # noqa: E402
import pytest  # noqa: E402

from qcar_jax import QuarterCar  # noqa: E402

WORKERS = 2  # CI and the target machine have 2 cores; more workers only duplicate compiles


@pytest.hookimpl(tryfirst=True)
def pytest_cmdline_main(config):
    """Two xdist workers for a whole-suite run (no path given), none for chosen files."""
    opt = config.option
    if not hasattr(opt, "numprocesses") or opt.numprocesses is not None:
        return  # pytest-xdist absent, or -n given on the command line
    if os.environ.get("PYTEST_XDIST_WORKER"):
        return
    env = os.environ.get("QCAR_TEST_WORKERS")
    whole_suite = config.args_source == pytest.Config.ArgsSource.TESTPATHS
    n = int(env) if env else (WORKERS if whole_suite and not opt.usepdb else 0)
    if n > 0:
        opt.numprocesses = n
        if opt.dist == "no":
            opt.dist = "loadgroup"


@pytest.hookimpl(optionalhook=True)
def pytest_configure_node(node):
    """Tell each worker the distribution mode chosen above (workers parse only the args)."""
    node.workerinput["qcar_dist"] = node.config.option.dist


def pytest_configure(config):
    if getattr(config, "workerinput", {}).get("qcar_dist") == "loadgroup":
        config.option.loadgroup = True  # the worker then reports each test's xdist_group


def pytest_collection_modifyitems(config, items):
    """Whole files per xdist worker (module fixtures and compiled programs stay shared),
    except files that set ``SPLIT_ACROSS_WORKERS = True`` (independent, heavy tests)."""
    for item in items:
        module = getattr(item, "module", None)
        if module is not None and not getattr(module, "SPLIT_ACROSS_WORKERS", False):
            item.add_marker(pytest.mark.xdist_group(module.__name__))


@pytest.fixture
def eqx_raise():
    """Equinox's library default for one test: a failed traced check raises.

    Traces made in ``nan`` mode are cached in memory by function and argument types (the
    mode is not part of the key), so JAX's caches are cleared before the test, and again
    after it so that its raising programs do not serve later tests.
    """
    mode = equinox._errors.EQX_ON_ERROR
    equinox._errors.EQX_ON_ERROR = "raise"
    jax.clear_caches()
    try:
        yield
    finally:
        equinox._errors.EQX_ON_ERROR = mode
        jax.clear_caches()


@pytest.fixture(scope="session")
def passenger() -> QuarterCar:
    return QuarterCar.preset("passenger")


def pytest_runtest_logreport(report):
    """``QCAR_TEST_TIMES=FILE``: append each test phase's duration as it ends (seconds, phase,
    test id; tab-separated), to keep the suite's budget in view while a run is in progress."""
    path = os.environ.get("QCAR_TEST_TIMES")
    if path and not os.environ.get("PYTEST_XDIST_WORKER"):
        with open(path, "a", encoding="utf-8") as f:
            f.write(f"{report.duration:.2f}\t{report.when}\t{report.nodeid}\n")
