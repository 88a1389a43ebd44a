"""Shared fixtures: the capture-solver binary (the CLI the package must agree with) and
seeded synthetic captures made by it."""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[2]
BINARY_ENV_VAR = "CAPTURE_SOLVER_BIN"


class Cli:
    """Runs the capture-solver binary; a non-zero exit fails the test with its stderr."""

    def __init__(self, path: Path) -> None:
        self.path = path

    def run(self, *args: str | Path, check: bool = True) -> subprocess.CompletedProcess[str]:
        done = subprocess.run([str(self.path), *map(str, args)], capture_output=True, text=True, check=False)
        if check and done.returncode != 0:
            pytest.fail(f"capture-solver {' '.join(map(str, args))} exited {done.returncode}:\n{done.stderr}")
        return done

    def synth(self, out: Path, **scene: object) -> Path:
        """A synthetic capture of the default scene with ``scene``'s fields changed."""
        out.mkdir(parents=True, exist_ok=True)
        config = out / "scene.json"
        config.write_text(json.dumps(scene))
        self.run("synth", "--config", config, "--out", out)
        return out


@pytest.fixture(scope="session")
def cli() -> Cli:
    """The binary: $CAPTURE_SOLVER_BIN, else the workspace's release build. Fails (never
    skips) when it is missing."""
    path = Path(os.environ.get(BINARY_ENV_VAR, REPO_ROOT / "target" / "release" / "capture-solver"))
    if not (path.is_file() and os.access(path, os.X_OK)):
        pytest.fail(f"capture-solver binary not found at {path} (set {BINARY_ENV_VAR} or cargo build --release)")
    return Cli(path)


@pytest.fixture(scope="session")
def default_scene(cli: Cli, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The default synthetic scene (scene.json `{}`: 12 cameras, 39 markers, 10 s at 120 Hz)."""
    return cli.synth(tmp_path_factory.mktemp("default-scene"))


@pytest.fixture(scope="session")
def demo(cli: Cli, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """`capture-solver demo`'s output folder: the subject's skeleton.json and model.json."""
    out = tmp_path_factory.mktemp("demo") / "demo-out"
    cli.run("demo", "--out", out)
    return out
