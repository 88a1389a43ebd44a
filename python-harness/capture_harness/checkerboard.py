"""Checkerboard images through capture-solver's camera model, and OpenCV intrinsic calibration.

Rendering (:func:`render_checkerboard`) traces every pixel centre back onto the board: the pixel
is undistorted to normalised coordinates (OpenCV's iterative undistortion, converged, once per
camera), and the inverse of the board's homography ``K⁻¹·x ~ [r1 r2 t]·(u, v, 1)`` gives board
coordinates ``(u, v)`` in squares. Each pattern edge is box-filtered over the pixel's footprint
on the board (``|∂u/∂x| + |∂u/∂y|`` wide): a step becomes a linear ramp, so edges and inner
corners land where the camera model puts them, to a small fraction of a pixel. The optics then
blur the image (Gaussian PSF) and the sensor adds read noise.

The board has ``cols × rows`` inner corners at ``(i·square, j·square, 0)`` in the board frame,
``(cols + 1) × (rows + 1)`` squares and a white margin of one square around them.

Calibration (:func:`calibrate_from_images`) is OpenCV's: ``findChessboardCorners``,
``cornerSubPix`` and ``calibrateCamera`` with the full ``k1 k2 p1 p2 k3`` model.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from .rig import Camera

#: Convergence of the per-pixel undistortion (EPS is a reprojection error in pixels).
UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-10)
#: Sub-pixel corner refinement used on both rendered and real images.
SUBPIX_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-4)


@dataclass(frozen=True)
class Board:
    """A planar checkerboard."""

    cols: int
    """Inner corners along the board's x axis."""
    rows: int
    """Inner corners along the board's y axis."""
    square_m: float

    @property
    def pattern_size(self) -> tuple[int, int]:
        """OpenCV ``patternSize`` ``(cols, rows)``."""
        return (self.cols, self.rows)

    def object_points(self) -> np.ndarray:
        """(cols·rows, 3) float32 inner corners in the board frame, row-major (x fastest)."""
        jj, ii = np.meshgrid(np.arange(self.rows), np.arange(self.cols), indexing="ij")
        pts = np.column_stack([ii.ravel(), jj.ravel(), np.zeros(ii.size)]) * self.square_m
        return pts.astype(np.float32)

    def outline_m(self) -> np.ndarray:
        """(4, 3) corners of the board including its white margin, board frame."""
        lo, hi_x, hi_y = (
            -2.0 * self.square_m,
            (self.cols + 1) * self.square_m,
            (self.rows + 1) * self.square_m,
        )
        return np.array([[lo, lo, 0.0], [hi_x, lo, 0.0], [hi_x, hi_y, 0.0], [lo, hi_y, 0.0]])


@dataclass(frozen=True)
class BoardLook:
    """Image levels of the rendering."""

    black_dn: float = 30.0
    white_dn: float = 210.0
    background_dn: float = 90.0
    psf_sigma_px: float = 0.7
    read_noise_dn: float = 1.0


def normalized_pixel_grid(camera: Camera) -> np.ndarray:
    """(H, W, 2) undistorted normalised coordinates of every pixel centre of ``camera``."""
    width, height = camera.image_size_px
    xs, ys = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    pts = np.stack([xs, ys], axis=-1).reshape(-1, 1, 2)
    normalised = cv2.undistortPoints(
        pts, camera.camera_matrix, camera.dist_coeffs, criteria=UNDISTORT_CRITERIA
    )
    return normalised.reshape(height, width, 2)


def _ramp(distance: np.ndarray, width: np.ndarray) -> np.ndarray:
    """Box-filtered step: 0 → 1 across ``distance = 0`` over a pixel footprint of ``width``."""
    return np.clip(distance / np.maximum(width, 1e-12) + 0.5, 0.0, 1.0)


def _square_wave(u: np.ndarray, width: np.ndarray) -> np.ndarray:
    """Box-filtered ±1 square wave of period 2 (sign ``(-1)^floor(u)``)."""
    frac = u - np.floor(u)
    parity = 1.0 - 2.0 * (np.floor(u) % 2.0)
    nearest = np.minimum(frac, 1.0 - frac)
    return parity * np.clip(2.0 * nearest / np.maximum(width, 1e-12), 0.0, 1.0)


def render_checkerboard(
    camera: Camera,
    normalized_grid: np.ndarray,
    board: Board,
    camera_from_board_rvec: np.ndarray,
    camera_from_board_tvec: np.ndarray,
    look: BoardLook,
    rng: np.random.Generator,
) -> np.ndarray:
    """uint8 image of ``board`` at pose ``(rvec, tvec)`` (board → camera), see the module doc."""
    r, _ = cv2.Rodrigues(np.asarray(camera_from_board_rvec, dtype=np.float64).reshape(3, 1))
    t = np.asarray(camera_from_board_tvec, dtype=np.float64).reshape(3)
    h_inv = np.linalg.inv(np.column_stack([r[:, 0], r[:, 1], t]))
    width, height = camera.image_size_px
    image = np.full((height, width), np.float32(look.background_dn), dtype=np.float32)
    box = _board_box(camera, board, r, t)
    if box is not None:
        x0, y0, x1, y1 = box
        grid = normalized_grid[y0:y1, x0:x1]
        image[y0:y1, x0:x1] = _board_patch(grid[..., 0], grid[..., 1], h_inv, board, look)
    if look.psf_sigma_px > 0.0:
        image = cv2.GaussianBlur(image, (0, 0), sigmaX=look.psf_sigma_px, borderType=cv2.BORDER_REFLECT)
    if look.read_noise_dn > 0.0:
        image += np.float32(look.read_noise_dn) * rng.standard_normal(image.shape, dtype=np.float32)
    return np.clip(np.rint(image), 0, 255).astype(np.uint8)


def _board_box(
    camera: Camera, board: Board, r: np.ndarray, t: np.ndarray
) -> tuple[int, int, int, int] | None:
    """Pixel box holding the board's image: its outline sampled densely, projected, padded 8 px.

    The whole image when part of the outline is behind the camera; None when the board is
    entirely outside the image.
    """
    width, height = camera.image_size_px
    corners = board.outline_m()
    s = np.linspace(0.0, 1.0, 65)[:, None]
    outline = np.concatenate([corners[i] + s * (corners[(i + 1) % 4] - corners[i]) for i in range(4)])
    if ((outline @ r.T + t)[:, 2] <= 1e-6).any():
        return (0, 0, width, height)
    rvec, _ = cv2.Rodrigues(r)
    px, _ = cv2.projectPoints(outline, rvec, t, camera.camera_matrix, camera.dist_coeffs)
    px = px.reshape(-1, 2)
    x0, y0 = np.floor(px.min(axis=0)).astype(int) - 8
    x1, y1 = np.ceil(px.max(axis=0)).astype(int) + 9
    x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, width), min(y1, height)
    return (int(x0), int(y0), int(x1), int(y1)) if x0 < x1 and y0 < y1 else None


def _board_patch(
    xn: np.ndarray, yn: np.ndarray, h_inv: np.ndarray, board: Board, look: BoardLook
) -> np.ndarray:
    """Box-filtered board intensity at pixels with normalised coordinates ``(xn, yn)``."""
    bx = h_inv[0, 0] * xn + h_inv[0, 1] * yn + h_inv[0, 2]
    by = h_inv[1, 0] * xn + h_inv[1, 1] * yn + h_inv[1, 2]
    bw = h_inv[2, 0] * xn + h_inv[2, 1] * yn + h_inv[2, 2]
    # The ray meets the board's plane in front of the camera where the homogeneous scale is
    # positive (the plane point is at depth 1/bw along the normalised ray).
    front = bw > 1e-12
    safe_w = np.where(front, bw, 1.0)
    u, v = bx / safe_w / board.square_m, by / safe_w / board.square_m
    du_dy, du_dx = np.gradient(u)
    dv_dy, dv_dx = np.gradient(v)
    wu, wv = np.abs(du_dx) + np.abs(du_dy), np.abs(dv_dx) + np.abs(dv_dy)
    checker = _square_wave(u, wu) * _square_wave(v, wv)
    pattern = look.white_dn + (look.black_dn - look.white_dn) * (0.5 - 0.5 * checker)
    in_grid = _ramp(u + 1.0, wu) * _ramp(board.cols - u, wu) * _ramp(v + 1.0, wv) * _ramp(board.rows - v, wv)
    on_board = (
        _ramp(u + 2.0, wu)
        * _ramp(board.cols + 1.0 - u, wu)
        * _ramp(v + 2.0, wv)
        * _ramp(board.rows + 1.0 - v, wv)
    )
    board_dn = look.white_dn + in_grid * (pattern - look.white_dn)
    return (look.background_dn + np.where(front, on_board, 0.0) * (board_dn - look.background_dn)).astype(
        np.float32
    )


def random_board_pose(
    camera: Camera, board: Board, rng: np.random.Generator, distance_m: tuple[float, float] = (1.0, 2.2)
) -> tuple[np.ndarray, np.ndarray]:
    """A board pose ``(rvec, tvec)`` with the whole board, margin included, inside the image.

    The board is tilted up to 40° out of the image plane, rolled up to 30° and placed at a
    random depth with its centre at a random point of the image, redrawn until it fits with a
    20-pixel margin.
    """
    width, height = camera.image_size_px
    centre_b = np.array([(board.cols - 1) / 2.0, (board.rows - 1) / 2.0, 0.0]) * board.square_m
    for _ in range(10_000):
        tilt = np.deg2rad(rng.uniform(-40.0, 40.0, 2))
        roll = np.deg2rad(rng.uniform(-30.0, 30.0))
        r = _rot_z(roll) @ _rot_x(tilt[0]) @ _rot_y(tilt[1])
        depth = rng.uniform(*distance_m)
        target = np.array([rng.uniform(0.1, 0.9) * width, rng.uniform(0.1, 0.9) * height])
        xn = (target[0] - camera.cx) / camera.fx
        yn = (target[1] - camera.cy) / camera.fy
        centre_c = np.array([xn, yn, 1.0]) * depth
        tvec = centre_c - r @ centre_b
        rvec, _ = cv2.Rodrigues(r)
        corners_c = board.outline_m() @ r.T + tvec
        if (corners_c[:, 2] < 0.3).any():
            continue
        px, _ = cv2.projectPoints(board.outline_m(), rvec, tvec, camera.camera_matrix, camera.dist_coeffs)
        px = px.reshape(-1, 2)
        if (
            (px[:, 0] > 20).all()
            and (px[:, 0] < width - 21).all()
            and (px[:, 1] > 20).all()
            and (px[:, 1] < height - 21).all()
        ):
            return rvec.reshape(3), tvec
    raise RuntimeError("no board pose fits the image; the board is too large for this camera")


def _rot_x(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _rot_y(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _rot_z(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def find_corners(image: np.ndarray, pattern_size: tuple[int, int], window: int = 5) -> np.ndarray | None:
    """(N, 1, 2) float32 refined inner corners, or None when the board is not found.

    ``findChessboardCorners`` (adaptive threshold, normalised image) then ``cornerSubPix`` with a
    ``(2·window + 1)²`` search window.
    """
    gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
    found, corners = cv2.findChessboardCorners(gray, pattern_size, flags=flags)
    if not found:
        return None
    return cv2.cornerSubPix(gray, corners, (window, window), (-1, -1), SUBPIX_CRITERIA)


@dataclass(frozen=True)
class Calibration:
    """Result of :func:`calibrate_from_images`."""

    rms_px: float
    """calibrateCamera's RMS reprojection error."""
    camera_matrix: np.ndarray
    dist_coeffs: np.ndarray
    """(5,) ``k1 k2 p1 p2 k3``."""
    std_fx_fy_cx_cy: np.ndarray
    """(4,) OpenCV's standard deviations of ``fx, fy, cx, cy``, pixels."""
    used: tuple[int, ...]
    """Indices of the images whose board was found."""
    rvecs: tuple[np.ndarray, ...]
    tvecs: tuple[np.ndarray, ...]


def calibrate_from_images(
    images: Sequence[np.ndarray],
    board: Board,
    image_size_px: tuple[int, int],
    window: int = 5,
    flags: int = 0,
) -> Calibration:
    """OpenCV calibration from the images in which the board is found (ValueError if < 3).

    ``cv2.calibrateCameraExtended``, so the result carries OpenCV's parameter uncertainties.
    """
    object_points, image_points, used = [], [], []
    for i, image in enumerate(images):
        corners = find_corners(image, board.pattern_size, window)
        if corners is not None:
            object_points.append(board.object_points())
            image_points.append(corners)
            used.append(i)
    if len(used) < 3:
        raise ValueError(f"the board was found in {len(used)} of {len(images)} images; calibration needs 3")
    rms, k, dist, rvecs, tvecs, std_intrinsics, _, _ = cv2.calibrateCameraExtended(
        object_points, image_points, tuple(image_size_px), None, None, flags=flags
    )
    return Calibration(
        rms_px=float(rms),
        camera_matrix=k,
        dist_coeffs=np.asarray(dist, dtype=np.float64).reshape(-1)[:5],
        std_fx_fy_cx_cy=np.asarray(std_intrinsics, dtype=np.float64).reshape(-1)[:4],
        used=tuple(used),
        rvecs=tuple(np.asarray(r).reshape(3) for r in rvecs),
        tvecs=tuple(np.asarray(t).reshape(3) for t in tvecs),
    )
