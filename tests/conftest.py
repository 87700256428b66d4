"""Settings for the whole suite.

Hypothesis runs without its per-example deadline: an example's wall time says how busy the
machine is, not whether the code is right, and the tests must not depend on the machine's speed.
"""

import os
from collections.abc import Iterator

import pytest
from hypothesis import settings

settings.register_profile("suite", deadline=None)
settings.load_profile("suite")


# Under pytest-xdist (pyproject.toml's addopts run the suite on a worker per core), each worker
# keeps to a core of its own for every test but the firmware's: a lockstep flight then hands over
# between its two processes on that core ("shared-core", flight/runner.py) instead of two
# workers' flights busy-polling four processes on two cores. The firmware's tests run one after
# another on one worker (their xdist group), on every core: the firmware paces itself in real
# time and must not starve.
_WORKER = os.environ.get("PYTEST_XDIST_WORKER", "")


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    if not config.pluginmanager.hasplugin("xdist"):  # -p no:xdist: no groups to keep (and no such mark)
        return
    for item in items:
        if item.get_closest_marker("firmware") is not None:
            item.add_marker(pytest.mark.xdist_group("firmware"))


@pytest.fixture(autouse=True)
def _worker_core(request: pytest.FixtureRequest) -> Iterator[None]:
    if not _WORKER[2:].isdigit() or not hasattr(os, "sched_setaffinity"):
        yield
        return
    allowed = os.sched_getaffinity(0)
    cores = sorted(allowed)
    workers = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1"))
    if request.node.get_closest_marker("firmware") is not None or workers > len(cores):
        yield
        return
    os.sched_setaffinity(0, {cores[int(_WORKER[2:]) % len(cores)]})
    try:
        yield
    finally:
        os.sched_setaffinity(0, allowed)
