"""pycolmap bundle adjustment of a rig on labelled 2D correspondences, and rig comparisons.

The problem handed to COLMAP: every rig camera is one COLMAP image (``FULL_OPENCV`` camera with
the rig's intrinsics and distortion, held fixed), every labelled marker in every frame is one 3D
point, observed by the cameras that saw it. The points are triangulated from the starting rig
(linear DLT on undistorted coordinates), then ``pycolmap``'s Ceres bundle adjustment refines
all camera poses and points (squared pixel error, no robust loss; the gauge is COLMAP's
``TWO_CAMS_FROM_WORLD``: the first camera's pose and the distance to the second are fixed, so
the scale stays that of the starting rig). This is the same objective as wand calibration
without the wand-length constraints.

Rig comparison (:func:`compare_rigs`) reports rotation errors (µrad) and centre errors (mm) per
camera as estimated, after the best rigid transform of the camera centres onto the truth
(removes origin and axes, as capture-solver's own comparison does) and after the best
similarity (also removes the scale, for COLMAP, which has no wand length) (Umeyama).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import cv2
import numpy as np
import pycolmap

from .centroids import FLAG_LABEL
from .rig import Camera, Rig, matrix_to_quaternion_xyzw


@dataclass(frozen=True)
class Tracks:
    """Labelled observations grouped into 3D points."""

    point_keys: np.ndarray
    """(P, 2) ``(frame, label)`` of every point."""
    obs_point: np.ndarray
    """(K,) point index of each observation."""
    obs_camera: np.ndarray
    """(K,) camera index of each observation."""
    obs_px: np.ndarray
    """(K, 2) observed pixel."""


def tracks_from_records(records: np.ndarray, min_views: int = 2) -> Tracks:
    """Group labelled centroid records by ``(frame, label)``; keep points seen by ≥ ``min_views``."""
    lab = records[(records["flags"] & FLAG_LABEL) != 0]
    keys = np.column_stack([lab["frame"].astype(np.int64), lab["label"].astype(np.int64)])
    uniq, inverse, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
    inverse = inverse.reshape(-1)
    keep_point = counts >= min_views
    new_index = np.cumsum(keep_point) - 1
    keep_obs = keep_point[inverse]
    return Tracks(
        point_keys=uniq[keep_point],
        obs_point=new_index[inverse[keep_obs]],
        obs_camera=lab["camera"][keep_obs].astype(np.int64),
        obs_px=np.column_stack([lab["x_px"][keep_obs], lab["y_px"][keep_obs]]),
    )


def _undistort(camera: Camera, px: np.ndarray) -> np.ndarray:
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)
    return cv2.undistortPoints(
        px.reshape(-1, 1, 2).astype(np.float64), camera.camera_matrix, camera.dist_coeffs, criteria=crit
    ).reshape(-1, 2)


def triangulate(rig: Rig, tracks: Tracks) -> np.ndarray:
    """(P, 3) linear multi-view DLT of every point on undistorted normalised coordinates."""
    normalized = np.empty_like(tracks.obs_px)
    for c, cam in enumerate(rig.cameras):
        sel = tracks.obs_camera == c
        if sel.any():
            normalized[sel] = _undistort(cam, tracks.obs_px[sel])
    poses = []
    for cam in rig.cameras:
        r_cw = cam.world_from_camera_rotation.T
        poses.append(np.column_stack([r_cw, -r_cw @ cam.center_m]))
    poses_arr = np.array(poses)
    p = poses_arr[tracks.obs_camera]
    rows_x = normalized[:, 0:1] * p[:, 2] - p[:, 0]
    rows_y = normalized[:, 1:2] * p[:, 2] - p[:, 1]
    n_points = len(tracks.point_keys)
    ata = np.zeros((n_points, 4, 4))
    for rows in (rows_x, rows_y):
        np.add.at(ata, tracks.obs_point, rows[:, :, None] * rows[:, None, :])
    _, vecs = np.linalg.eigh(ata)
    h = vecs[:, :, 0]
    return h[:, :3] / h[:, 3:4]


@dataclass(frozen=True)
class ColmapResult:
    """Bundle adjustment by pycolmap."""

    rig: Rig
    """The refined rig (intrinsics unchanged)."""
    points_m: np.ndarray
    """(P, 3) refined points."""
    reprojection_rms_px: float
    """RMS per axis of the residuals at the solution (comparable to a per-axis σ)."""
    initial_rms_px: float
    termination: str
    seconds: float
    """Wall time of the solve (figure, not a test)."""


def reprojection_residuals(rig: Rig, tracks: Tracks, points: np.ndarray) -> np.ndarray:
    """(K, 2) projected minus observed pixel of every observation."""
    out = np.zeros_like(tracks.obs_px)
    for c, cam in enumerate(rig.cameras):
        sel = tracks.obs_camera == c
        if not sel.any():
            continue
        rvec, tvec = cam.rvec_tvec
        px, _ = cv2.projectPoints(
            points[tracks.obs_point[sel]], rvec, tvec, cam.camera_matrix, cam.dist_coeffs
        )
        out[sel] = px.reshape(-1, 2) - tracks.obs_px[sel]
    return out


def _rms_per_axis(rig: Rig, tracks: Tracks, points: np.ndarray) -> float:
    res = reprojection_residuals(rig, tracks, points)
    return float(np.sqrt((res**2).mean())) if len(res) else float("nan")


def bundle_adjust(
    start: Rig, tracks: Tracks, max_iterations: int = 100, fixed_poses: bool = False, threads: int = 1
) -> ColmapResult:
    """pycolmap bundle adjustment of all camera poses and points from ``start`` (see module doc).

    ``fixed_poses=True`` holds every camera pose: only the points move, which is optimal
    triangulation with ``start``'s poses, and the reprojection error is that of ``start``.
    ``threads``: Ceres threads (-1: all); 1 by default, for reproducible figures.
    """
    points0 = triangulate(start, tracks)
    initial = _rms_per_axis(start, tracks, points0)
    rec = pycolmap.Reconstruction()
    for c, cam in enumerate(start.cameras):
        k1, k2, p1, p2, k3 = cam.distortion
        colmap_cam = pycolmap.Camera(
            model="FULL_OPENCV",
            width=cam.image_size_px[0],
            height=cam.image_size_px[1],
            params=[cam.fx, cam.fy, cam.cx, cam.cy, k1, k2, p1, p2, k3, 0.0, 0.0, 0.0],
            camera_id=c + 1,
        )
        rec.add_camera_with_trivial_rig(colmap_cam)
    point2d_index = np.empty(len(tracks.obs_px), dtype=np.int64)
    for c, cam in enumerate(start.cameras):
        sel = np.flatnonzero(tracks.obs_camera == c)
        point2d_index[sel] = np.arange(len(sel))
        image = pycolmap.Image(name=cam.name, keypoints=tracks.obs_px[sel], camera_id=c + 1, image_id=c + 1)
        r_cw = cam.world_from_camera_rotation.T
        pose = pycolmap.Rigid3d(pycolmap.Rotation3d(r_cw), -r_cw @ cam.center_m)
        rec.add_image_with_trivial_frame(image, pose)
    point_ids = [rec.add_point3D(xyz, pycolmap.Track()) for xyz in points0]
    for k in range(len(tracks.obs_px)):
        rec.add_observation(
            point_ids[tracks.obs_point[k]],
            pycolmap.TrackElement(int(tracks.obs_camera[k]) + 1, int(point2d_index[k])),
        )
    options = pycolmap.BundleAdjustmentOptions()
    options.refine_focal_length = False
    options.refine_principal_point = False
    options.refine_extra_params = False
    options.print_summary = False
    options.ceres.solver_options.max_num_iterations = max_iterations
    options.ceres.solver_options.num_threads = threads
    config = pycolmap.BundleAdjustmentConfig()
    for c in range(len(start.cameras)):
        config.add_image(c + 1)
        config.set_constant_cam_intrinsics(c + 1)
    if fixed_poses:
        for c in range(len(start.cameras)):
            config.set_constant_rig_from_world_pose(c + 1)
    else:
        config.fix_gauge(pycolmap.BundleAdjustmentGauge.TWO_CAMS_FROM_WORLD)
    t0 = time.perf_counter()
    summary = pycolmap.create_default_bundle_adjuster(options, config, rec).solve()
    seconds = time.perf_counter() - t0
    cameras = []
    for c, cam in enumerate(start.cameras):
        cfw = rec.image(c + 1).cam_from_world()
        m = np.asarray(cfw.matrix())
        r_wc = m[:, :3].T
        centre = -r_wc @ m[:, 3]
        cameras.append(
            Camera(
                name=cam.name,
                image_size_px=cam.image_size_px,
                fx=cam.fx,
                fy=cam.fy,
                cx=cam.cx,
                cy=cam.cy,
                distortion=cam.distortion,
                rotation_xyzw=tuple(float(v) for v in matrix_to_quaternion_xyzw(r_wc)),
                translation_m=(float(centre[0]), float(centre[1]), float(centre[2])),
            )
        )
    rig = Rig(tuple(cameras))
    points = np.array([np.asarray(rec.point3D(pid).xyz) for pid in point_ids])
    return ColmapResult(
        rig=rig,
        points_m=points,
        reprojection_rms_px=_rms_per_axis(rig, tracks, points),
        initial_rms_px=initial,
        termination=str(summary.termination_type),
        seconds=seconds,
    )


@dataclass(frozen=True)
class RigComparison:
    """Per-camera pose errors of an estimated rig against the true one, in three gauges."""

    names: tuple[str, ...]
    rotation_urad: np.ndarray
    """As estimated (the estimate's own world frame)."""
    centre_mm: np.ndarray
    rigid_rotation_urad: np.ndarray
    """After the best rigid transform of the centres onto the truth (scale kept)."""
    rigid_centre_mm: np.ndarray
    aligned_rotation_urad: np.ndarray
    """After the best similarity transform of the centres onto the truth."""
    aligned_centre_mm: np.ndarray
    scale: float
    """Scale of that similarity (1 = the estimate's scale is right)."""

    @staticmethod
    def _rms(v: np.ndarray) -> float:
        return float(np.sqrt(np.mean(v**2)))

    def summary(self) -> str:
        """One line of RMS figures."""
        r = self._rms
        return (
            f"as estimated {r(self.rotation_urad):.1f} µrad, {r(self.centre_mm):.3f} mm; "
            f"rigid-aligned {r(self.rigid_rotation_urad):.1f} µrad, {r(self.rigid_centre_mm):.3f} mm; "
            f"similarity-aligned {r(self.aligned_rotation_urad):.1f} µrad, {r(self.aligned_centre_mm):.3f} mm "
            f"(scale {self.scale:.6f}) [rotation, centre RMS]"
        )


def _rotation_angle(r: np.ndarray) -> float:
    """Angle of a rotation matrix, accurate for tiny angles too (atan2 of sine and cosine)."""
    sine = 0.5 * np.linalg.norm([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    return float(np.arctan2(sine, (np.trace(r) - 1.0) / 2.0))


def compare_rigs(estimate: Rig, truth: Rig) -> RigComparison:
    """Pose errors of ``estimate`` against ``truth`` (cameras matched by name)."""
    names = tuple(c.name for c in truth.cameras)
    est = [estimate.camera(n) for n in names]
    tru = list(truth.cameras)
    a, b = np.array([e.center_m for e in est]), np.array([t.center_m for t in tru])

    def errors(scale: float, r_align: np.ndarray, t_align: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        rot = np.array(
            [
                _rotation_angle((r_align @ e.world_from_camera_rotation).T @ t.world_from_camera_rotation)
                for e, t in zip(est, tru, strict=True)
            ]
        )
        centres = scale * a @ r_align.T + t_align
        return rot * 1e6, np.linalg.norm(centres - b, axis=1) * 1e3

    raw_rot, raw_cen = errors(1.0, np.eye(3), np.zeros(3))
    rig_rot, rig_cen = errors(*_umeyama(a, b, with_scale=False))
    scale, r_s, t_s = _umeyama(a, b, with_scale=True)
    sim_rot, sim_cen = errors(scale, r_s, t_s)
    return RigComparison(names, raw_rot, raw_cen, rig_rot, rig_cen, sim_rot, sim_cen, float(scale))


def _umeyama(src: np.ndarray, dst: np.ndarray, with_scale: bool) -> tuple[float, np.ndarray, np.ndarray]:
    """Similarity (or rigid) ``dst ≈ s·R·src + t`` minimising the squared error (Umeyama 1991)."""
    mu_s, mu_d = src.mean(axis=0), dst.mean(axis=0)
    xs, xd = src - mu_s, dst - mu_d
    cov = xd.T @ xs / len(src)
    u, d, vt = np.linalg.svd(cov)
    sign = np.eye(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0:
        sign[2, 2] = -1.0
    r = u @ sign @ vt
    s = float(np.trace(np.diag(d) @ sign) / ((xs**2).sum() / len(src))) if with_scale else 1.0
    return s, r, mu_d - s * r @ mu_s


@dataclass(frozen=True)
class WandFit:
    """Rigid-wand fit per frame with a fixed rig (see :func:`fit_wand`)."""

    frames: np.ndarray
    """(F,) frames fitted (every marker seen by ≥ 2 cameras)."""
    markers_m: np.ndarray
    """(F, M, 3) fitted marker positions."""
    reprojection_rms_px: float
    """RMS per axis of all residuals of those frames at the fit."""
    observations: int


def fit_wand(rig: Rig, tracks: Tracks, wand_markers_m: np.ndarray, iterations: int = 10) -> WandFit:
    """Per frame, the rigid wand pose (centre, axis direction: 5 DoF) that minimises the squared
    reprojection error of its markers in ``rig`` (held fixed); Gauss–Newton from the free
    triangulation, all frames at once, numeric Jacobian.

    Only frames in which every marker (label ``0…M-1``) was triangulated are fitted.
    """
    offsets = np.asarray(wand_markers_m, dtype=np.float64)
    offsets = offsets - offsets.mean()
    n_markers = len(offsets)
    free = triangulate(rig, tracks)
    index = {(int(f), int(m)): i for i, (f, m) in enumerate(tracks.point_keys)}
    frames = np.array(
        sorted({int(f) for f, _ in tracks.point_keys if all((int(f), m) in index for m in range(n_markers))})
    )
    pts = np.array([[free[index[(f, m)]] for m in range(n_markers)] for f in frames]).reshape(
        -1, n_markers, 3
    )
    centre = pts.mean(axis=0 if len(pts) == 0 else 1)
    axis = pts[:, -1] - pts[:, 0]
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    theta, phi = np.arccos(np.clip(axis[:, 2], -1, 1)), np.arctan2(axis[:, 1], axis[:, 0])
    params = np.column_stack([centre, theta, phi])
    frame_row = {f: i for i, f in enumerate(frames)}
    # Observations of fitted frames: (row, marker, camera, pixel).
    keys = tracks.point_keys[tracks.obs_point]
    keep = np.array([int(f) in frame_row and 0 <= int(m) < n_markers for f, m in keys], dtype=bool)
    rows = np.array([frame_row[int(f)] for f in keys[keep, 0]], dtype=np.int64)
    marks, cams, obs = keys[keep, 1], tracks.obs_camera[keep], tracks.obs_px[keep]

    def markers_of(p: np.ndarray) -> np.ndarray:
        u = np.column_stack(
            [np.sin(p[:, 3]) * np.cos(p[:, 4]), np.sin(p[:, 3]) * np.sin(p[:, 4]), np.cos(p[:, 3])]
        )
        return p[:, None, :3] + offsets[None, :, None] * u[:, None, :]

    def residuals(p: np.ndarray) -> np.ndarray:
        world = markers_of(p)[rows, marks]
        out = np.zeros_like(obs)
        for c, cam in enumerate(rig.cameras):
            sel = cams == c
            if sel.any():
                rvec, tvec = cam.rvec_tvec
                px, _ = cv2.projectPoints(world[sel], rvec, tvec, cam.camera_matrix, cam.dist_coeffs)
                out[sel] = px.reshape(-1, 2) - obs[sel]
        return out

    steps = np.array([1e-7, 1e-7, 1e-7, 1e-8, 1e-8])
    for _ in range(iterations):
        r0 = residuals(params)
        jac = np.empty((len(obs), 2, 5))
        for k in range(5):
            dp = params.copy()
            dp[:, k] += steps[k]
            jac[:, :, k] = (residuals(dp) - r0) / steps[k]
        jtj = np.zeros((len(frames), 5, 5))
        jtr = np.zeros((len(frames), 5))
        np.add.at(jtj, rows, np.einsum("nik,nil->nkl", jac, jac))
        np.add.at(jtr, rows, np.einsum("nik,ni->nk", jac, r0))
        params = params - np.linalg.solve(jtj + 1e-12 * np.eye(5), jtr[:, :, None])[:, :, 0]
    res = residuals(params)
    return WandFit(
        frames=frames,
        markers_m=markers_of(params),
        reprojection_rms_px=float(np.sqrt((res**2).mean())) if len(res) else float("nan"),
        observations=len(obs),
    )
