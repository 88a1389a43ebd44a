"""OpenCV intrinsic calibration cross-checks: rendered boards through our camera model, and the
real Pose2Sim demo checkerboards against the Qualisys calibration and our Pose2Sim import."""

from __future__ import annotations

import tomllib
from pathlib import Path

import cv2
import numpy as np
import pytest

from capture_harness.checkerboard import (
    Board,
    BoardLook,
    calibrate_from_images,
    find_corners,
    normalized_pixel_grid,
    random_board_pose,
    render_checkerboard,
)
from capture_harness.cli import CaptureSolver
from capture_harness.pose2sim import load_pose2sim
from capture_harness.rig import load_rig

SEED = 20261213
VIEWS = 20
#: 9×6 inner corners, 40 mm squares: 0.48 m × 0.36 m with its margin, 30–60 px squares.
RENDER_BOARD = Board(cols=9, rows=6, square_m=0.04)
#: Rendered-board targets: corner error against the true projections, and calibration
#: parameters within 3 standard deviations of OpenCV's own uncertainty for them.
CORNER_RMS_PX = 0.1
CORNER_BIAS_PX = 0.01
SIGMAS = 3.0
#: Shared data README: OpenCV intrinsics from the demo's images agree with Qualisys's focal
#: lengths within 1 %.
FOCAL_REL = 0.01


@pytest.fixture(scope="module")
def walk_rig(repo_root: Path):
    """The committed synthetic walk's rig (the intrinsics capture-solver synth draws)."""
    path = repo_root / "datasets-synthetic" / "small-walk" / "rig.json"
    if not path.is_file():
        pytest.fail(f"{path} is missing; generate it with `capture-solver synth`", pytrace=False)
    return load_rig(path)


def _render_views(camera, rng: np.random.Generator):
    grid = normalized_pixel_grid(camera)
    poses = [random_board_pose(camera, RENDER_BOARD, rng) for _ in range(VIEWS)]
    images = [render_checkerboard(camera, grid, RENDER_BOARD, rv, tv, BoardLook(), rng) for rv, tv in poses]
    return poses, images


def test_rendered_corners_sit_on_the_projected_corners(walk_rig) -> None:
    """findChessboardCorners + cornerSubPix on rendered boards hit cv2.projectPoints' corners."""
    camera = walk_rig.cameras[0]
    rng = np.random.default_rng(SEED)
    poses, images = _render_views(camera, rng)
    errors = []
    for (rvec, tvec), image in zip(poses, images, strict=True):
        corners = find_corners(image, RENDER_BOARD.pattern_size)
        assert corners is not None, "board not found in a rendered view"
        truth, _ = cv2.projectPoints(
            RENDER_BOARD.object_points().astype(np.float64),
            rvec,
            tvec,
            camera.camera_matrix,
            camera.dist_coeffs,
        )
        truth, corners = truth.reshape(-1, 2), corners.reshape(-1, 2).astype(np.float64)
        # OpenCV may number a symmetric board from the other end.
        if np.linalg.norm(corners[0] - truth[-1]) < np.linalg.norm(corners[0] - truth[0]):
            corners = corners[::-1]
        errors.append(corners - truth)
    err = np.concatenate(errors)
    rms, bias = float(np.sqrt((err**2).sum(axis=1).mean())), err.mean(axis=0)
    print(
        f"rendered corners vs truth: RMS {rms:.4f} px, mean ({bias[0]:+.4f}, {bias[1]:+.4f}) px, {len(err)} corners"
    )
    assert rms <= CORNER_RMS_PX, f"corner RMS {rms:.4f} px"
    assert np.abs(bias).max() <= CORNER_BIAS_PX, f"corner bias {bias} px (pixel-centre convention?)"


@pytest.mark.parametrize("camera_index", [0, 3, 6])
def test_calibrate_camera_recovers_the_rig_intrinsics(walk_rig, camera_index: int) -> None:
    """cv2.calibrateCamera on 20 rendered views recovers fx, fy, cx, cy within 3 σ (OpenCV's σ)."""
    camera = walk_rig.cameras[camera_index]
    rng = np.random.default_rng(SEED + camera_index)
    _, images = _render_views(camera, rng)
    cal = calibrate_from_images(images, RENDER_BOARD, camera.image_size_px)
    k = cal.camera_matrix
    got = np.array([k[0, 0], k[1, 1], k[0, 2], k[1, 2]])
    want = np.array([camera.fx, camera.fy, camera.cx, camera.cy])
    err = got - want
    # How far apart the two lenses put the same ray, over the image (same pose, rays at z = 1).
    width, height = camera.image_size_px
    xs, ys = np.meshgrid(np.linspace(0, width - 1, 33), np.linspace(0, height - 1, 17))
    px = np.column_stack([xs.ravel(), ys.ravel()])
    rays = cv2.undistortPoints(
        px.reshape(-1, 1, 2),
        camera.camera_matrix,
        camera.dist_coeffs,
        criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12),
    ).reshape(-1, 2)
    back, _ = cv2.projectPoints(
        np.column_stack([rays, np.ones(len(rays))]), np.zeros(3), np.zeros(3), k, cal.dist_coeffs
    )
    field = np.linalg.norm(back.reshape(-1, 2) - px, axis=1)
    print(
        f"{camera.name}: {len(cal.used)} views, calibrateCamera RMS {cal.rms_px:.4f} px; "
        f"error fx {err[0]:+.3f} fy {err[1]:+.3f} cx {err[2]:+.3f} cy {err[3]:+.3f} px "
        f"(OpenCV σ {np.array2string(cal.std_fx_fy_cx_cy, precision=3)}); "
        f"focal {1e2 * err[0] / camera.fx:+.4f} %; k1 {cal.dist_coeffs[0]:+.5f} vs {camera.distortion[0]:+.5f}, "
        f"k2 {cal.dist_coeffs[1]:+.5f} vs {camera.distortion[1]:+.5f}; "
        f"lens difference over the image RMS {np.sqrt((field**2).mean()):.3f} px, max {field.max():.3f} px"
    )
    assert len(cal.used) == VIEWS, f"board found in only {len(cal.used)} of {VIEWS} views"
    assert cal.rms_px <= CORNER_RMS_PX, f"calibrateCamera RMS {cal.rms_px:.4f} px"
    z = np.abs(err) / cal.std_fx_fy_cx_cy
    assert (z <= SIGMAS).all(), f"fx fy cx cy off by {err} px = {z} σ"


@pytest.fixture(scope="module")
def demo_calibration(shared_data: Path) -> Path:
    """The Pose2Sim demo's calibration folder."""
    path = shared_data / "pose2sim-demo" / "S00_Calibration"
    for need in (
        path / "Calib_qualisys.toml",
        path / "intrinsics",
        shared_data / "pose2sim-demo" / "Config.toml",
    ):
        if not need.exists():
            pytest.fail(f"the shared data is absent: expected {need}", pytrace=False)
    return path


def _demo_board(config_toml: Path) -> Board:
    """The board of Pose2Sim's Config.toml: ``intrinsics_corners_nb`` and ``intrinsics_square_size`` (mm)."""
    with open(config_toml, "rb") as f:
        cfg = tomllib.load(f)
    intr = cfg["calibration"]["calculate"]["intrinsics"]
    cols, rows = intr["intrinsics_corners_nb"]
    return Board(cols=int(cols), rows=int(rows), square_m=float(intr["intrinsics_square_size"]) / 1e3)


def test_real_checkerboards_agree_with_qualisys_and_our_import(
    demo_calibration: Path, solver: CaptureSolver, tmp_path: Path
) -> None:
    """OpenCV on the demo's checkerboard images vs Qualisys's K and our `rig import --pose2sim`.

    Target: focal lengths within 1 % (the shared data README). Principal-point differences are
    reported; no target is set for them.
    """
    board = _demo_board(demo_calibration.parent / "Config.toml")
    qualisys = load_pose2sim(demo_calibration / "Calib_qualisys.toml")
    rig_path = solver.rig_import_pose2sim(demo_calibration / "Calib_qualisys.toml", tmp_path)
    imported = {c.name: c for c in load_rig(rig_path).cameras}
    problems = []
    print()
    for index, cam in enumerate(qualisys.cameras, start=1):
        folder = demo_calibration / "intrinsics" / f"int_cam{index:02d}_img"
        files = sorted(folder.glob("*.jpg"))
        if not files:
            pytest.fail(f"the shared data is absent: no checkerboard images in {folder}", pytrace=False)
        images = [cv2.imread(str(f), cv2.IMREAD_GRAYSCALE) for f in files]
        height, width = images[0].shape
        cal = calibrate_from_images(images, board, (width, height), window=11)
        k, q, ours = cal.camera_matrix, cam.matrix, imported[cam.name]
        ours_k = np.array([ours.fx, ours.fy, ours.cx, ours.cy])
        opencv_k = np.array([k[0, 0], k[1, 1], k[0, 2], k[1, 2]])
        qual_k = np.array([q[0, 0], q[1, 1], q[0, 2], q[1, 2]])
        rel = (opencv_k[:2] - qual_k[:2]) / qual_k[:2]
        print(
            f"{cam.name}: board in {len(cal.used)}/{len(files)} images, RMS {cal.rms_px:.3f} px | "
            f"OpenCV - Qualisys: fx {1e2 * rel[0]:+.2f} %, fy {1e2 * rel[1]:+.2f} %, "
            f"cx {opencv_k[2] - qual_k[2]:+.1f} px, cy {opencv_k[3] - qual_k[3]:+.1f} px "
            f"(OpenCV σ {np.array2string(cal.std_fx_fy_cx_cy, precision=1)}) | "
            f"ours - Qualisys max |Δ| {np.abs(ours_k - qual_k).max():.2g} px"
        )
        if np.abs(ours_k - qual_k).max() > 1e-9 * qual_k.max():
            problems.append(f"{cam.name}: imported K {ours_k} differs from the TOML's {qual_k}")
        if (np.abs(rel) > FOCAL_REL).any():
            problems.append(f"{cam.name}: OpenCV focal differs from Qualisys by {1e2 * rel} %")
        if (width, height) != ours.image_size_px:
            problems.append(f"{cam.name}: images are {width}x{height}, the rig says {ours.image_size_px}")
    assert not problems, "; ".join(problems)
