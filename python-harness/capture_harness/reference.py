"""OpenCV reference implementations of projection and undistortion for a :class:`Camera`.

Undistortion note (verified with opencv-contrib-python-headless 5.1.0.95): OpenCV 5 has no
``cv2.undistortPointsIter``; its iterative variant is ``cv2.undistortPoints(..., criteria=...)``.
Without ``criteria``, ``undistortPoints`` runs exactly 5 fixed-point iterations (bit-identical
to ``criteria=(COUNT, 5, 0)``) and checks no convergence. That is not converged for moderate
distortion: on 200 cameras from :func:`capture_harness.rig.random_camera` (pixels uniform over
the image plus its corners) the 5-iteration result is off from the converged one by a median
5e-4 px per camera and up to 1.8 px at the corners, above 1e-6 px for 86 % of cameras; 10
iterations still leave 0.026 px, 20 leave 5e-6 px, and by 50 the result no longer changes.
:func:`undistort_opencv` therefore iterates up to 200 times with a 1e-15 px reprojection
threshold, whose reprojection residual is ~1e-12 px.
"""

from __future__ import annotations

import cv2
import numpy as np

from .rig import Camera

#: Criteria making OpenCV iterate its undistortion to convergence (EPS is in pixels).
CONVERGED_UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-15)


def project_opencv(camera: Camera, points_world: np.ndarray) -> np.ndarray:
    """(N, 2) pixels of (N, 3) world points, by ``cv2.projectPoints``.

    Like capture-solver's projection formula, OpenCV also projects points behind the camera.
    """
    rvec, tvec = camera.rvec_tvec
    pixels, _ = cv2.projectPoints(
        np.asarray(points_world, dtype=np.float64).reshape(-1, 1, 3),
        rvec,
        tvec,
        camera.camera_matrix,
        camera.dist_coeffs,
    )
    return pixels.reshape(-1, 2)


def undistort_opencv(camera: Camera, pixels: np.ndarray) -> np.ndarray:
    """(N, 2) undistorted normalised coordinates of (N, 2) pixels, iterated to convergence."""
    normalized = cv2.undistortPoints(
        np.asarray(pixels, dtype=np.float64).reshape(-1, 1, 2),
        camera.camera_matrix,
        camera.dist_coeffs,
        criteria=CONVERGED_UNDISTORT_CRITERIA,
    )
    return normalized.reshape(-1, 2)


def project_normalized_opencv(camera: Camera, normalized: np.ndarray) -> np.ndarray:
    """(N, 2) pixels of (N, 2) undistorted normalised coordinates (distortion then K)."""
    normalized = np.asarray(normalized, dtype=np.float64)
    points = np.column_stack([normalized, np.ones(len(normalized))]).reshape(-1, 1, 3)
    pixels, _ = cv2.projectPoints(points, np.zeros(3), np.zeros(3), camera.camera_matrix, camera.dist_coeffs)
    return pixels.reshape(-1, 2)
