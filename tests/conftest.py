"""Shared pytest configuration.

Tests marked ``slow`` run when ``CI`` is set (``.ci/run`` runs under CI=true) or with ``--runslow``;
the default local run stays fast.
"""

import os

import pytest


def pytest_addoption(parser):
    parser.addoption("--runslow", action="store_true", default=False, help="run tests marked slow")


def pytest_collection_modifyitems(config, items):
    if config.getoption("--runslow") or os.environ.get("CI", "").lower() in ("1", "true", "yes"):
        return
    skip_slow = pytest.mark.skip(reason="slow: runs in CI, or locally with --runslow")
    for item in items:
        if "slow" in item.keywords:
            item.add_marker(skip_slow)


@pytest.fixture(scope="module")
def one_numba_thread():
    """One numba thread for a module's tests (``pytest.mark.usefixtures("one_numba_thread")``):
    on meshes of a few hundred elements it is fastest, and immune to a busy machine."""
    import numba

    previous = numba.get_num_threads()
    numba.set_num_threads(1)
    yield
    numba.set_num_threads(previous)
