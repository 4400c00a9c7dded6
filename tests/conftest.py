"""Test configuration: float64, strict rank promotion, hypothesis profiles, headless plots, one
persistent XLA compilation cache for the session."""

from __future__ import annotations

import os
from pathlib import Path

os.environ.setdefault("MPLBACKEND", "Agg")
# One compilation cache for the whole session, shared by the in-process tests and by every redpar
# command they start in a subprocess (the variable is inherited): .pytest_cache/redpar-jax in the
# repository (kept between sessions; JAX's keys never reuse a stale program; `make clean` or
# `pytest --cache-clear` empties it).  Another folder, or off: set REDPAR_COMPILATION_CACHE (JAX's own
# JAX_COMPILATION_CACHE_DIR, as `make mutate-deploy` sets it, is kept too).
if "JAX_COMPILATION_CACHE_DIR" not in os.environ:
    os.environ.setdefault("REDPAR_COMPILATION_CACHE",
                          str(Path(__file__).resolve().parents[1] / ".pytest_cache" / "redpar-jax"))

import jax  # noqa: E402
import pytest  # noqa: E402
from hypothesis import HealthCheck, settings  # noqa: E402

import redpar  # noqa: E402
from redpar import _cache, _plotting  # noqa: E402

# the suite runs in the ``redpar`` command's XLA configuration (multi-output fusion, the
# closed loop's code shape); tests/test_sim.py checks the other shape agrees, in a subprocess
redpar.configure_xla()
_cache.configure(_cache.resolve())
jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_rank_promotion", "raise")

# JAX compile time dominates the first example of a property: no deadline, and a CI profile
# with fewer, derandomised examples (reproducible in CI); `dev` draws more and varies.
_common = dict(deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
settings.register_profile("ci", max_examples=30, derandomize=True, print_blob=True, **_common)
settings.register_profile("dev", max_examples=60, **_common)
settings.register_profile("thorough", max_examples=500, **_common)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "dev"))


@pytest.fixture(autouse=True, scope="session")
def _strict_figures():
    """Every figure a test makes a command write is checked as it is saved (:func:`redpar._plotting.
    figure_problems`: titles, axis labels, legends): an incomplete one raises, and the test fails."""
    with _plotting.strict():
        yield


@pytest.fixture(autouse=True)
def _retrace_in_mutmut_stats():
    """In mutmut's coverage pass (``make mutate``, docs/mutation.md) every test traces its jitted functions
    itself: a function traced by an earlier test runs from JAX's cache and would not count as covered."""
    if os.environ.get("MUTANT_UNDER_TEST") == "stats":
        jax.clear_caches()
    yield


def pytest_terminal_summary(terminalreporter, exitstatus, config):
    """Print how many generated CLI cases tests/test_cli_fuzz.py ran (by test), when it ran."""
    counts = getattr(config, "redpar_cli_fuzz_cases", None)
    if counts:
        terminalreporter.write_sep("-", f"CLI fuzz: {sum(counts.values())} generated cases")
        for kind, n in sorted(counts.items()):
            terminalreporter.write_line(f"  {n:4d}  {kind}")
