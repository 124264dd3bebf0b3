"""Shared test set-up: JAX's persistent compilation cache (CPU compiles dominate the suite) and keys."""

import os
import zlib

import jax
import pytest

from dtrt_jax.fileio import enable_compilation_cache

# One cache for every test run on this machine; CI starts cold and fills it within the run.
enable_compilation_cache(
    os.environ.get("DTRT_JAX_CACHE") or os.path.join(os.path.dirname(__file__), "..", ".jax_cache")
)


@pytest.fixture
def key(request):
    """A fresh PRNG key per test, derived from the test's name so tests stay independent of order."""
    return jax.random.key(zlib.crc32(request.node.nodeid.encode()))
