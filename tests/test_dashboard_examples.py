"""The numbered dashboard examples build their views without errors (no browser, no serving)."""

from __future__ import annotations

import runpy
from pathlib import Path

import pytest

EXAMPLES = sorted((Path(__file__).parents[1] / "viz" / "examples").glob("[0-9][0-9]_*.py"))


def test_examples_are_numbered_and_documented():
    assert [p.name[:2] for p in EXAMPLES] == [f"{i:02d}" for i in range(1, len(EXAMPLES) + 1)]
    for p in EXAMPLES:
        text = p.read_text()
        assert text.startswith('"""Example '), p.name
        assert "Run: " in text, p.name


@pytest.mark.parametrize("path", EXAMPLES, ids=lambda p: p.stem)
def test_example_builds(path):
    module = runpy.run_path(str(path))
    module["main"](["--port", "0", "--no-serve"])  # raises SystemExit on dashboard errors
