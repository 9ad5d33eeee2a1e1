"""Test configuration: float64 everywhere and a persistent compilation cache.

The library never flips global JAX settings; the tests do, as users are told to.
"""

import os

import jax

jax.config.update("jax_enable_x64", True)
_cache = os.environ.get("QCAR_TEST_CACHE_DIR")
if _cache:
    jax.config.update("jax_compilation_cache_dir", _cache)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)

import pytest  # noqa: E402

from qcar_jax import QuarterCar  # noqa: E402


@pytest.fixture(scope="session")
def passenger() -> QuarterCar:
    return QuarterCar.preset("passenger")
