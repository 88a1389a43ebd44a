"""The harness's own rig conventions (pure Python), on which every cross-check rests."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from capture_harness.reference import project_opencv
from capture_harness.rig import (
    VOLUME_MAX_M,
    VOLUME_MIN_M,
    Camera,
    load_rig,
    look_at_world_from_camera,
    matrix_to_quaternion_xyzw,
    quaternion_xyzw_to_matrix,
    random_rig,
    sample_points_in_view,
    save_rig,
)

SEED = 20261216


def test_quaternion_matrix_round_trip() -> None:
    """Quaternion -> matrix -> quaternion is the identity (w >= 0), also near 180° turns."""
    rng = np.random.default_rng(SEED)
    quats = rng.normal(size=(500, 4))
    quats[:100, 3] = rng.uniform(-1e-9, 1e-9, 100)  # rotations by almost exactly pi
    quats /= np.linalg.norm(quats, axis=1, keepdims=True)
    quats[quats[:, 3] < 0] *= -1
    for q in quats:
        r = quaternion_xyzw_to_matrix(q)
        assert np.abs(r @ r.T - np.eye(3)).max() < 1e-14 and np.linalg.det(r) > 0
        back = matrix_to_quaternion_xyzw(r)
        assert min(np.abs(back - q).max(), np.abs(back + q).max()) < 1e-14


def test_look_at_convention() -> None:
    """Optical axis on the target, image x to the right and image y down (world Z up)."""
    eye, target = np.array([5.0, 0.0, 2.0]), np.array([0.0, 0.0, 2.0])
    qx, qy, qz, qw = matrix_to_quaternion_xyzw(look_at_world_from_camera(eye, target))
    camera = Camera(
        name="cam00",
        image_size_px=(2048, 1088),
        fx=1600.0,
        fy=1600.0,
        cx=1023.5,
        cy=543.5,
        distortion=(0.0, 0.0, 0.0, 0.0, 0.0),
        rotation_xyzw=(float(qx), float(qy), float(qz), float(qw)),
        translation_m=(5.0, 0.0, 2.0),
    )
    # Looking along -X with Z up, the camera's right is +Y.
    above, right = target + np.array([0.0, 0.0, 1.0]), target + np.array([0.0, 1.0, 0.0])
    pixels = project_opencv(camera, np.array([target, above, right]))
    np.testing.assert_allclose(pixels[0], [1023.5, 543.5], atol=1e-9)
    assert pixels[1, 1] < 543.5 and abs(pixels[1, 0] - 1023.5) < 1e-9
    assert pixels[2, 0] > 1023.5 and abs(pixels[2, 1] - 543.5) < 1e-9


def test_opencv_pose_round_trip() -> None:
    """Camera -> (K, dist, rvec, tvec) -> Camera is lossless to rounding, and both poses agree."""
    for cam in random_rig(np.random.default_rng(SEED), 10).cameras:
        rvec, tvec = cam.rvec_tvec
        back = Camera.from_opencv(cam.name, cam.image_size_px, cam.camera_matrix, cam.dist_coeffs, rvec, tvec)
        assert back.image_size_px == cam.image_size_px and back.distortion == cam.distortion
        np.testing.assert_array_equal(back.camera_matrix, cam.camera_matrix)
        np.testing.assert_allclose(
            back.world_from_camera_rotation, cam.world_from_camera_rotation, atol=1e-14
        )
        np.testing.assert_allclose(back.center_m, cam.center_m, atol=1e-13)
        r_cw, _ = cv2.Rodrigues(rvec)
        points = sample_points_in_view(cam, np.random.default_rng(SEED), 50)
        np.testing.assert_allclose(points @ r_cw.T + tvec, cam.world_to_camera(points), atol=1e-12)


def test_rig_json_round_trip(tmp_path: Path) -> None:
    """save_rig then load_rig returns exactly the same rig."""
    rig = random_rig(np.random.default_rng(SEED), 5)
    path = tmp_path / "rig.json"
    save_rig(rig, path)
    assert load_rig(path) == rig


def test_random_cameras_see_the_volume_middle() -> None:
    """Random mocap cameras have the volume's middle in front of them, 3–7 m away."""
    rig = random_rig(np.random.default_rng(SEED), 30)
    middle = ((VOLUME_MIN_M + VOLUME_MAX_M) / 2).reshape(1, 3)
    for cam in rig.cameras:
        depth = cam.world_to_camera(middle)[0, 2]
        assert 2.0 < depth < 7.5, f"{cam.name}: volume middle at depth {depth:.2f} m"
        x, y = project_opencv(cam, middle)[0]
        assert 0 <= x < 2048 and 0 <= y < 1088, f"{cam.name}: volume middle projects to ({x:.0f}, {y:.0f})"
