"""The ``slow`` marker: tests that start a training run, a benchmark runner or a tutorial command in a fresh Python
process. ``pytest -m "not slow"`` is the quick subset to run while working; CI runs everything (README "Tests")."""

import os

import pytest
import torch

if os.environ.get("PYTEST_XDIST_WORKER"):  # one pytest-xdist worker per core: its tensors on that core alone
    torch.set_num_threads(1)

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


@pytest.fixture
def run_in_process(monkeypatch, tmp_path):
    """``run_in_process(script, *argv)`` runs a script's ``__main__`` block in this process, from ``tmp_path``, and
    returns the ``SystemExit`` it ends with (None if it returns). Its signal handlers are not installed (they would
    outlive the test); where the exit path itself matters, tests run the script in a fresh process instead."""
    import runpy
    import sys
    from pathlib import Path

    from envs import protocol

    root = Path(__file__).resolve().parents[1]

    def run(script: str, *argv: str):
        monkeypatch.setattr(protocol, "exit_on_signals", lambda: None)
        monkeypatch.chdir(tmp_path)
        monkeypatch.setattr(sys, "argv", [script, *argv])
        try:
            runpy.run_path(str(root / script), run_name="__main__")
        except SystemExit as end:
            return end
        return None

    return run
