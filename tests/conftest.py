"""The ``slow`` marker: tests that start a training run, a benchmark runner or a tutorial command in a fresh Python
process. ``pytest -m "not slow"`` is the quick subset to run while working; CI runs everything (README "Tests")."""

import pytest

# whole modules of end-to-end runs: each of their tests starts at least one script or runner as a subprocess
SLOW_MODULES = {
    "test_benchmark",
    "test_camp",
    "test_defences",
    "test_learning_e2e",
    "test_reliability",
    "test_runner",
    "test_scripts",
    "test_tutorial",
}


def pytest_collection_modifyitems(config, items):
    for item in items:
        if item.module.__name__.rsplit(".", 1)[-1] in SLOW_MODULES:
            item.add_marker(pytest.mark.slow)
