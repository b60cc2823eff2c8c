"""Fixtures for the engine tests: a copy of the 9-stage toy project and a CLI runner."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from toykit import REPO, TOY, Result, Toy, copy_toy, listing  # noqa: F401 - re-exported to the tests


@pytest.fixture
def toy(tmp_path: Path) -> Toy:
    root = tmp_path / "proj"
    shutil.copytree(TOY, root, ignore=shutil.ignore_patterns("__pycache__"))
    return Toy(root, tmp_path / "store")


@pytest.fixture(scope="module")
def built_toy(tmp_path_factory) -> Toy:
    """The toy project with every stage built (once per test module; copy it with ``complete``)."""
    base = tmp_path_factory.mktemp("built")
    shutil.copytree(TOY, base / "proj", ignore=shutil.ignore_patterns("__pycache__"))
    toy = Toy(base / "proj", base / "store")
    r = toy.cli("run", "i", "--json")
    assert r.rc == 0, r.stderr
    return toy


@pytest.fixture
def complete(built_toy, tmp_path) -> Toy:
    """A toy project whose store holds every stage, fresh."""
    return copy_toy(built_toy, tmp_path)
