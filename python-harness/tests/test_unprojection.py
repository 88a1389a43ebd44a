"""`capture-solver unproject` against OpenCV's converged undistortion, and round trips.

The round trip checked is project(unproject(px)) == px.

OpenCV 5 has no `cv2.undistortPointsIter`; the iterative form is `cv2.undistortPoints` with
`criteria`, used here as (COUNT|EPS, 200, 1e-15). Plain `cv2.undistortPoints` runs a fixed 5
iterations and is not converged for moderate distortion: on these cameras it is off by ~5e-4 px
typically and up to ~1.8 px at image corners (measured; see capture_harness.reference).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from capture_harness.cli import CaptureSolver, Rays
from capture_harness.reference import project_normalized_opencv, undistort_opencv
from capture_harness.rig import Rig, random_rig

SEED = 20261213
CAMERA_COUNT = 24
PIXELS_PER_CAMERA = 200
TOLERANCE_PX = 1e-6


@dataclass(frozen=True)
class PixelSet:
    """Pixels inside the images of a random rig: uniform draws plus corners and centre."""

    rig: Rig
    owner: np.ndarray
    """Index of the camera that sees each pixel."""
    pixels: np.ndarray
    """(N, 2) pixels."""

    @property
    def camera_names(self) -> list[str]:
        """Name of the camera of each pixel."""
        return [self.rig.cameras[c].name for c in self.owner]


@pytest.fixture(scope="module")
def pixel_set() -> PixelSet:
    """Random distorted cameras and pixels covering their whole images, corners included."""
    rng = np.random.default_rng(SEED)
    rig = random_rig(rng, CAMERA_COUNT)
    owner, pixels = [], []
    for c, cam in enumerate(rig.cameras):
        width, height = cam.image_size_px
        drawn = np.column_stack(
            [
                rng.uniform(0.0, width - 1.0, PIXELS_PER_CAMERA),
                rng.uniform(0.0, height - 1.0, PIXELS_PER_CAMERA),
            ]
        )
        fixed = np.array(
            [
                [0.0, 0.0],
                [width - 1.0, 0.0],
                [0.0, height - 1.0],
                [width - 1.0, height - 1.0],
                [cam.cx, cam.cy],
            ]
        )
        pixels.append(np.vstack([drawn, fixed]))
        owner.append(np.full(len(pixels[-1]), c))
    return PixelSet(rig, np.concatenate(owner), np.concatenate(pixels))


@pytest.fixture(scope="module")
def rays(solver: CaptureSolver, pixel_set: PixelSet, tmp_path_factory: pytest.TempPathFactory) -> Rays:
    """capture-solver's unprojection of every pixel of the set."""
    return solver.unproject(
        pixel_set.rig, pixel_set.camera_names, pixel_set.pixels, tmp_path_factory.mktemp("unproject")
    )


def test_opencv_reference_is_converged(pixel_set: PixelSet) -> None:
    """The reference must itself reproject onto its pixels, or comparing with it proves nothing."""
    worst = 0.0
    for c, cam in enumerate(pixel_set.rig.cameras):
        own = pixel_set.owner == c
        reprojected = project_normalized_opencv(cam, undistort_opencv(cam, pixel_set.pixels[own]))
        worst = max(worst, float(np.abs(reprojected - pixel_set.pixels[own]).max()))
    assert worst <= 1e-9, f"OpenCV's undistortion did not converge: residual {worst:.3g} px"


def test_unproject_matches_opencv(pixel_set: PixelSet, rays: Rays) -> None:
    """(x_n, y_n) equal cv2.undistortPoints iterated to convergence, in pixels (× fx, fy)."""
    worst, worst_camera = 0.0, ""
    for c, cam in enumerate(pixel_set.rig.cameras):
        own = pixel_set.owner == c
        reference = undistort_opencv(cam, pixel_set.pixels[own])
        diff = float((np.abs(rays.normalized[own] - reference) * [cam.fx, cam.fy]).max())
        if diff > worst:
            worst, worst_camera = diff, cam.name
    summary = (
        f"max |capture-solver - converged cv2.undistortPoints| = {worst:.3g} px (camera {worst_camera}) "
        f"over {len(pixel_set.pixels)} pixels"
    )
    print(summary)
    assert worst <= TOLERANCE_PX, summary


def test_ray_directions(pixel_set: PixelSet, rays: Rays) -> None:
    """dir is the unit world direction of the camera-frame point (x_n, y_n, 1)."""
    norms = np.linalg.norm(rays.directions, axis=1)
    assert np.abs(norms - 1.0).max() <= 1e-12, (
        f"ray directions are not unit: max |‖d‖-1| = {np.abs(norms - 1).max():.3g}"
    )
    for c, cam in enumerate(pixel_set.rig.cameras):
        own = pixel_set.owner == c
        in_camera = np.column_stack([rays.normalized[own], np.ones(int(own.sum()))])
        expected = in_camera @ cam.world_from_camera_rotation.T
        expected /= np.linalg.norm(expected, axis=1, keepdims=True)
        diff = float(np.abs(rays.directions[own] - expected).max())
        assert diff <= 1e-12, f"{cam.name}: dir differs from R·(x_n, y_n, 1)/‖·‖ by {diff:.3g}"


def test_project_unproject_round_trip(
    solver: CaptureSolver, pixel_set: PixelSet, rays: Rays, tmp_path: Path
) -> None:
    """A point anywhere along the returned ray projects back onto the pixel it came from."""
    rng = np.random.default_rng(SEED + 1)
    depths = rng.uniform(1.0, 8.0, len(pixel_set.pixels))
    centers = np.array([pixel_set.rig.cameras[c].center_m for c in pixel_set.owner])
    points = centers + depths[:, None] * rays.directions
    projection = solver.project(pixel_set.rig, points, tmp_path)
    back = projection.pixels[pixel_set.owner, np.arange(len(points))]
    worst = float(np.abs(back - pixel_set.pixels).max())
    print(f"max |project(unproject(px)) - px| = {worst:.3g} px")
    assert worst <= TOLERANCE_PX, f"round trip is off by up to {worst:.3g} px"
