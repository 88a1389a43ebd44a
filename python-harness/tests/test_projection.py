"""`capture-solver project` against `cv2.projectPoints` on random distorted mocap cameras."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pycolmap
import pytest

from capture_harness.cli import CaptureSolver, Projection
from capture_harness.reference import project_opencv
from capture_harness.rig import Rig, random_rig, sample_points_in_view

SEED = 20261212
CAMERA_COUNT = 24
POINTS_PER_CAMERA = 200
TOLERANCE_PX = 1e-6
#: Pixels this far from every plausible image border convention have an unambiguous in_image.
BORDER_MARGIN_PX = 1.0


@dataclass(frozen=True)
class Scene:
    """A random rig and, for each camera, points drawn in front of it and in its view."""

    rig: Rig
    points: np.ndarray
    """(CAMERA_COUNT * POINTS_PER_CAMERA, 3) world points."""
    owner: np.ndarray
    """Index of the camera each point was drawn for."""


@pytest.fixture(scope="module")
def scene() -> Scene:
    """Random cameras with distortion, each with its own points in view."""
    rng = np.random.default_rng(SEED)
    rig = random_rig(rng, CAMERA_COUNT)
    points = [sample_points_in_view(cam, rng, POINTS_PER_CAMERA) for cam in rig.cameras]
    owner = np.repeat(np.arange(CAMERA_COUNT), POINTS_PER_CAMERA)
    return Scene(rig, np.concatenate(points), owner)


@pytest.fixture(scope="module")
def projected(solver: CaptureSolver, scene: Scene, tmp_path_factory: pytest.TempPathFactory) -> Projection:
    """All scene points projected through all cameras by capture-solver."""
    return solver.project(scene.rig, scene.points, tmp_path_factory.mktemp("project"))


def test_project_matches_opencv(scene: Scene, projected: Projection) -> None:
    """Points in front: our pixels equal cv2.projectPoints, and every one is flagged in front."""
    worst, worst_camera = 0.0, ""
    for c, cam in enumerate(scene.rig.cameras):
        own = scene.owner == c
        ours = projected.pixels[c, own]
        assert np.isfinite(ours).all(), f"{cam.name}: empty pixels for points in front of it"
        assert projected.in_front[c, own].all(), f"{cam.name}: points in front flagged in_front=0"
        diff = float(np.abs(ours - project_opencv(cam, scene.points[own])).max())
        if diff > worst:
            worst, worst_camera = diff, cam.name
    summary = (
        f"max |capture-solver - cv2.projectPoints| = {worst:.3g} px (camera {worst_camera}) "
        f"over {CAMERA_COUNT} cameras x {POINTS_PER_CAMERA} points"
    )
    print(summary)
    assert worst <= TOLERANCE_PX, summary


def test_in_image_flag(scene: Scene, projected: Projection) -> None:
    """in_image is 1 well inside the image and 0 well outside it (borders are left alone)."""
    inside_count = outside_count = 0
    for c, cam in enumerate(scene.rig.cameras):
        own = scene.owner == c
        x, y = project_opencv(cam, scene.points[own]).T
        width, height = cam.image_size_px
        inside = (x >= BORDER_MARGIN_PX) & (x <= width - 1 - BORDER_MARGIN_PX)
        inside &= (y >= BORDER_MARGIN_PX) & (y <= height - 1 - BORDER_MARGIN_PX)
        outside = (x < -0.5 - BORDER_MARGIN_PX) | (x > width + BORDER_MARGIN_PX)
        outside |= (y < -0.5 - BORDER_MARGIN_PX) | (y > height + BORDER_MARGIN_PX)
        inside_count += int(inside.sum())
        outside_count += int(outside.sum())
        flags = projected.in_image[c, own]
        assert flags[inside].all(), (
            f"{cam.name}: {int((~flags[inside]).sum())} points inside flagged in_image=0"
        )
        assert not flags[outside].any(), (
            f"{cam.name}: {int(flags[outside].sum())} points outside flagged in_image=1"
        )
    assert inside_count and outside_count, "the sampled points should straddle the image borders"


def test_points_behind_camera_are_flagged(solver: CaptureSolver, scene: Scene, tmp_path: Path) -> None:
    """Points mirrored behind each camera are in_front=0 and in_image=0.

    Mirroring ``p_cam -> -p_cam`` keeps x/z and y/z, so where capture-solver still prints the
    projection formula's value it must equal cv2.projectPoints (which does not cull); it may
    instead leave the pixel empty for depth <= 0.
    """
    mirrored = np.concatenate(
        [
            cam.camera_to_world(-cam.world_to_camera(scene.points[scene.owner == c]))
            for c, cam in enumerate(scene.rig.cameras)
        ]
    )
    projection = solver.project(scene.rig, mirrored, tmp_path)
    worst, printed = 0.0, 0
    for c, cam in enumerate(scene.rig.cameras):
        own = scene.owner == c
        assert not projection.in_front[c, own].any(), f"{cam.name}: points behind it flagged in_front=1"
        assert not projection.in_image[c, own].any(), f"{cam.name}: points behind it flagged in_image=1"
        ours = projection.pixels[c, own]
        present = np.isfinite(ours).all(axis=1)
        printed += int(present.sum())
        if present.any():
            reference = project_opencv(cam, mirrored[own][present])
            worst = max(worst, float(np.abs(ours[present] - reference).max()))
    print(f"behind the camera: {printed} pixels printed, max |Δ| vs formula {worst:.3g} px")
    assert worst <= TOLERANCE_PX, (
        f"pixels printed for points behind differ from the formula by {worst:.3g} px"
    )


def test_opencv_reference_agrees_with_colmap(scene: Scene) -> None:
    """The reference itself: COLMAP's FULL_OPENCV model gives the same pixels as OpenCV.

    COLMAP puts pixel centres at +0.5 (so its cx, cy are OpenCV's + 0.5), but the formula
    ``u = fx * x_distorted + cx`` is the same, so OpenCV's cx, cy are passed and compared as is.
    """
    worst = 0.0
    for c, cam in enumerate(scene.rig.cameras):
        k1, k2, p1, p2, k3 = cam.distortion
        width, height = cam.image_size_px
        colmap = pycolmap.Camera(
            model="FULL_OPENCV",
            width=width,
            height=height,
            params=[cam.fx, cam.fy, cam.cx, cam.cy, k1, k2, p1, p2, k3, 0.0, 0.0, 0.0],
        )
        points = scene.points[scene.owner == c]
        colmap_px = colmap.img_from_cam(cam.world_to_camera(points))
        worst = max(worst, float(np.abs(colmap_px - project_opencv(cam, points)).max()))
    assert worst <= 1e-9, f"OpenCV and COLMAP disagree by {worst:.3g} px"
