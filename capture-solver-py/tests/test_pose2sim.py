"""Pose2Sim calibration import and export on the real Qualisys demo file, through
``Rig.load_pose2sim`` and ``Rig.to_pose2sim`` (the library calls behind ``capture-solver rig
import --pose2sim`` and ``rig export``; ``test_api`` checks that the export is the CLI's byte
for byte). Moved from the harness, which ran the CLI and parsed its files to get the numbers
back; the harness keeps the cv2.projectPoints cross-check of the imported rig."""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pytest

import capture_solver as cs

REPO_ROOT = Path(__file__).resolve().parents[2]
QUALISYS = REPO_ROOT.parent / "shared" / "data" / "pose2sim-demo" / "S00_Calibration" / "Calib_qualisys.toml"
# The export writes each value with Rust's shortest round-trip formatting; what differs
# from the file's decimals is the rvec -> matrix -> rvec round trip, about 1e-15 relative.
EXPORT_RTOL = 1e-12
FIELDS = ("matrix", "distortions", "rotation", "translation")


def _cameras(doc: dict) -> list[dict]:
    """The camera tables of a Pose2Sim TOML, in file order ([metadata] is not a camera)."""
    return [t for section, t in doc.items() if section != "metadata"]


@pytest.fixture(scope="module")
def original() -> list[dict]:
    """The TOML's cameras as written. Fails (never skips) when the shared data is absent."""
    if not QUALISYS.is_file():
        pytest.fail(f"the shared data is absent: expected the file {QUALISYS}", pytrace=False)
    return _cameras(tomllib.loads(QUALISYS.read_text()))


def test_import_keeps_cameras_and_sizes(original: list[dict]) -> None:
    """Every TOML camera is in the rig, by name and in order, with the size the file gives."""
    rig = cs.Rig.load_pose2sim(QUALISYS)
    assert rig.names == [str(t["name"]) for t in original]
    sizes = rig.to_opencv()["image_size"]
    for name, size, t in zip(rig.names, sizes, original, strict=True):
        assert tuple(int(v) for v in size) == tuple(int(v) for v in t["size"]), name


def test_export_round_trips(original: list[dict]) -> None:
    """import then export gives back the file's values to 1e-12 relative, and a [metadata] table."""
    doc = tomllib.loads(cs.Rig.load_pose2sim(QUALISYS).to_pose2sim())
    assert isinstance(doc.get("metadata"), dict), "the export has no [metadata] table"
    exported = _cameras(doc)
    assert [t["name"] for t in exported] == [t["name"] for t in original]
    for got, want in zip(exported, original, strict=True):
        assert [float(v) for v in got["size"]] == [float(v) for v in want["size"]], got["name"]
        assert bool(got["fisheye"]) == bool(want["fisheye"]), got["name"]
        for field in FIELDS:
            a, b = np.asarray(got[field], dtype=np.float64), np.asarray(want[field], dtype=np.float64)
            assert a.shape == b.shape, f"{got['name']}.{field}: shape {a.shape} != {b.shape}"
            err, scale = float(np.abs(a - b).max()), float(np.abs(b).max())
            assert err <= EXPORT_RTOL * scale, f"{got['name']}.{field}: {a.tolist()} != {b.tolist()} (|Δ| {err:.3g})"
