"""Shared fixtures: every test that takes ``device`` runs on CPU and, when present, CUDA."""

from __future__ import annotations

import os

import pytest
import torch

DEVICES = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])

if os.environ.get("PYTEST_XDIST_WORKER"):
    # `make test` runs one pytest worker per core: one torch thread each, so that the workers'
    # small ops do not open parallel regions that wait on a core the other worker holds.
    torch.set_num_threads(1)


@pytest.fixture(params=DEVICES)
def device(request) -> torch.device:
    """The device a test runs on: ``cpu`` always, ``cuda`` too when available."""
    return torch.device(request.param)


@pytest.fixture(autouse=True)
def _seed():
    torch.manual_seed(0)
    yield


# The longest files first, so that `make test`'s two workers (`-n 2 --dist loadfile`: a file's
# tests stay on one worker and share its module fixtures) start them at once instead of one
# worker finishing a long file alone at the end (measured on the 2-core CI machine).
LONG_FILES = (
    "test_env_compiled.py",
    "test_notebooks.py",
    "test_dashboard_browser.py",
    "test_planners_safety.py",
    "test_lip.py",
    "test_navigation.py",
    "test_planners_mpc.py",
    "test_training.py",
)


def pytest_collection_modifyitems(config, items):
    def rank(item) -> int:
        name = item.path.name
        return LONG_FILES.index(name) if name in LONG_FILES else len(LONG_FILES)

    items.sort(key=rank)  # stable: the order inside each file is kept
