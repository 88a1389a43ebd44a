"""Shared fixtures: the capture-solver binary, the repository and the shared data folder."""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

import pytest

from capture_harness.cli import BINARY_ENV_VAR, REPO_ROOT, CaptureSolver, default_binary_path


@pytest.fixture(scope="session")
def repo_root() -> Path:
    """The cargo workspace root (parent of ``python-harness``)."""
    return REPO_ROOT


@pytest.fixture(scope="session")
def solver() -> CaptureSolver:
    """The capture-solver binary. Fails (never skips) the requesting test when it is missing."""
    path = default_binary_path()
    how = f"set {BINARY_ENV_VAR} or run `cargo build --release` in {REPO_ROOT}"
    if not path.is_file() or not os.access(path, os.X_OK):
        pytest.fail(f"capture-solver binary not found at {path} ({how})", pytrace=False)
    done = subprocess.run([str(path), "--help"], capture_output=True, text=True, check=False)
    if done.returncode != 0 or not done.stdout.strip():
        pytest.fail(
            f"{path} --help exited {done.returncode} with no usage text; is it an unfinished build? "
            f"({how})\n{done.stderr}",
            pytrace=False,
        )
    return CaptureSolver(path)


@pytest.fixture(scope="session")
def shared_data(repo_root: Path) -> Path:
    """The project's shared data folder ``<repo>/../shared/data``; fails the test when absent."""
    path = repo_root.parent / "shared" / "data"
    if not path.is_dir():
        pytest.fail(f"the shared data is absent: expected the folder {path}", pytrace=False)
    return path
