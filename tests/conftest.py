"""Session fixtures and markers of the test suite.

`pytest -m "not slow"` is the inner loop (under a minute); the README's command runs all.
"""

from __future__ import annotations

import pytest

import orchestrator.pythonfmu_host  # noqa: F401  (the master's pythonfmu hook, as in a run)
from fmus.build import build_fmus


@pytest.fixture(scope="session")
def built_fmus(tmp_path_factory):
    """name -> path of the three FMUs for the default engine, built once per session into
    the session's cache folder (later builds of the same sources hit the cache)."""
    return build_fmus(cache_dir=tmp_path_factory.getbasetemp() / "fmu-cache")
