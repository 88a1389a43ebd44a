"""Pose2Sim calibration import through capture-solver, on the real Qualisys demo file: the
imported rig projects like cv2.projectPoints, and the harness's own reader agrees with it.
The import's cameras and sizes and the export round trip are tested in the package
(``capture-solver-py/tests/test_pose2sim.py``)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from capture_harness.cli import CaptureSolver
from capture_harness.pose2sim import Pose2SimCalibration, load_pose2sim
from capture_harness.rig import load_rig, sample_points_in_view

SEED = 20261214
POINTS_PER_CAMERA = 200
TOLERANCE_PX = 1e-6


@pytest.fixture(scope="module")
def qualisys_toml(shared_data: Path) -> Path:
    """The Pose2Sim demo's Qualisys calibration."""
    path = shared_data / "pose2sim-demo" / "S00_Calibration" / "Calib_qualisys.toml"
    if not path.is_file():
        pytest.fail(f"the shared data is absent: expected the file {path}", pytrace=False)
    return path


@pytest.fixture(scope="module")
def original(qualisys_toml: Path) -> Pose2SimCalibration:
    """The TOML as written."""
    return load_pose2sim(qualisys_toml)


@pytest.fixture(scope="module")
def imported_rig_path(
    solver: CaptureSolver, qualisys_toml: Path, tmp_path_factory: pytest.TempPathFactory
) -> Path:
    """rig.json written by `capture-solver rig import --pose2sim`."""
    return solver.rig_import_pose2sim(qualisys_toml, tmp_path_factory.mktemp("pose2sim"))


def test_imported_rig_projects_like_opencv(
    solver: CaptureSolver, original: Pose2SimCalibration, imported_rig_path: Path, tmp_path: Path
) -> None:
    """Projecting through the imported rig equals cv2.projectPoints on the TOML's own values.

    The reference uses the file's K, distortions, rotation and translation unchanged.
    """
    rng = np.random.default_rng(SEED)
    points = np.concatenate(
        [sample_points_in_view(c.to_camera(), rng, POINTS_PER_CAMERA) for c in original.cameras]
    )
    projection = solver.project(imported_rig_path, points, tmp_path)
    assert projection.cameras == tuple(c.name for c in original.cameras), "import reordered the cameras"
    worst = 0.0
    for c, p2s in enumerate(original.cameras):
        own = slice(c * POINTS_PER_CAMERA, (c + 1) * POINTS_PER_CAMERA)
        reference, _ = cv2.projectPoints(
            points[own], p2s.rotation, p2s.translation, p2s.matrix, p2s.distortions
        )
        assert projection.in_front[c, own].all(), f"{p2s.name}: points in front flagged in_front=0"
        worst = max(worst, float(np.abs(projection.pixels[c, own] - reference.reshape(-1, 2)).max()))
    print(f"Qualisys rig: max |capture-solver - cv2.projectPoints| = {worst:.3g} px")
    assert worst <= TOLERANCE_PX, f"projection through the imported rig differs by {worst:.3g} px"


def test_python_import_matches_binary(original: Pose2SimCalibration, imported_rig_path: Path) -> None:
    """The harness's own Pose2Sim reading gives the same rig as capture-solver's import."""
    ours = original.to_rig()
    theirs = load_rig(imported_rig_path)
    for a, b in zip(ours.cameras, theirs.cameras, strict=True):
        assert a.name == b.name and a.image_size_px == b.image_size_px
        np.testing.assert_allclose(a.camera_matrix, b.camera_matrix, rtol=1e-15, err_msg=a.name)
        np.testing.assert_allclose(a.dist_coeffs, b.dist_coeffs, rtol=1e-15, err_msg=a.name)
        np.testing.assert_allclose(
            a.world_from_camera_rotation, b.world_from_camera_rotation, atol=1e-14, err_msg=a.name
        )
        np.testing.assert_allclose(a.center_m, b.center_m, atol=1e-13, err_msg=a.name)
