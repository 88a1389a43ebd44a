"""A vectorised numpy DLT for labelled triangulation: the reference that capture-solver's
labelled reconstruction is compared with, for speed and for accuracy.

It triangulates the way aniposelib (``triangulate_simple``) and Pose2Sim
(``weighted_triangulation``) do, but batched over many points at once:

1. Each labelled centroid is undistorted with ``cv2.undistortPoints``, iterated to
   convergence (:data:`DLT_UNDISTORT_CRITERIA`; without ``criteria`` OpenCV stops after 5
   fixed-point steps, see :mod:`capture_harness.reference`). There is one call per camera
   (per camera and frame with :func:`triangulate_labelled_per_frame`).
2. Each view of a point adds two rows of the homogeneous system ``A X = 0``:
   ``x P₃ - P₁`` and ``y P₃ - P₂``. In ``"normalized"`` space (aniposelib) ``P = [R | t]`` is the
   camera_from_world extrinsic matrix and ``(x, y)`` the undistorted normalised coordinates.
   In ``"pixel"`` space (Pose2Sim, with its ``undistort_points`` option) ``P = K [R | t]`` and
   ``(x, y)`` are undistorted pixels.
   Every row has unit weight, because centroids carry no likelihood, and the rows are not
   normalised, as in both libraries. The signs are aniposelib's; Pose2Sim writes
   ``P₁ - x P₃``, which has the same null vector.
3. All points are solved together. Points with the same number of views ``k`` are stacked
   into one ``(points, 2k, 4)`` array, and one batched ``np.linalg.svd`` call per ``k`` gives
   each point's last right singular vector, which is then dehomogenised. Using only the
   views that saw the point is what aniposelib does with its NaN mask.

Nothing is refined afterwards: there is no Gauss–Newton step and no outlier rejection. This is
the plain linear estimate that those libraries return.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from .centroids import FLAG_LABEL
from .rig import Camera, Rig

#: ``cv2.undistortPoints`` criteria for the DLT: at most 50 fixed-point steps, or until the
#: step is below 1e-12 (OpenCV 5 reads EPS as a reprojection error in pixels).
DLT_UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-12)

SPACES = ("normalized", "pixel")


@dataclass(frozen=True)
class LabelledPoints:
    """Triangulated labelled points, one row per ``(frame, label)`` seen by enough views,
    sorted by frame and then label."""

    frame: np.ndarray
    """(P,) uint32 frame index."""
    label: np.ndarray
    """(P,) uint32 label id, which is the marker index."""
    xyz_m: np.ndarray
    """(P, 3) world position, metres."""
    views: np.ndarray
    """(P,) number of cameras used."""

    def __len__(self) -> int:
        return len(self.frame)


def extrinsic_matrix(camera: Camera) -> np.ndarray:
    """``[R | t]`` of camera_from_world, 3×4."""
    r_cw = camera.world_from_camera_rotation.T
    return np.hstack([r_cw, (-r_cw @ camera.center_m)[:, None]])


def projection_matrices(rig: Rig, cameras: list[str], space: str = "normalized") -> np.ndarray:
    """(C, 3, 4) matrices of the named cameras. The matrix is ``[R | t]`` for ``"normalized"``
    and ``K [R | t]`` for ``"pixel"``."""
    _check_space(space)
    mats = []
    for name in cameras:
        cam = rig.camera(name)
        m = extrinsic_matrix(cam)
        mats.append(cam.camera_matrix @ m if space == "pixel" else m)
    return np.array(mats)


def undistort(camera: Camera, pixels: np.ndarray, space: str = "normalized") -> np.ndarray:
    """(N, 2) undistorted coordinates of (N, 2) pixels, either normalised or in pixels (``P = K``)."""
    _check_space(space)
    k = camera.camera_matrix
    out = cv2.undistortPoints(
        np.ascontiguousarray(pixels, dtype=np.float64).reshape(-1, 1, 2),
        k,
        camera.dist_coeffs,
        P=k if space == "pixel" else None,
        criteria=DLT_UNDISTORT_CRITERIA,
    )
    return out.reshape(-1, 2)


def triangulate_batch(
    point: np.ndarray,
    xy: np.ndarray,
    proj: np.ndarray,
    n_points: int | None = None,
    *,
    pad: bool = False,
) -> np.ndarray:
    """DLT of many points at once.

    ``point`` (M,) is the point index of each observation, in ``[0, n_points)``, sorted
    non-decreasingly. ``xy`` (M, 2) holds the undistorted coordinates and ``proj`` (M, 3, 4)
    the matrix of the camera of each observation. Returns (n_points, 3). A point with fewer
    than 2 observations gets NaN.

    By default, points are grouped by their number of views ``k``, and each group is one
    ``(points, 2k, 4)`` batched SVD. A take has at most as many groups as cameras. With
    ``pad``, there is a single ``(points, 2·max_views, 4)`` SVD instead, where missing views
    are zero rows. Zero rows leave ``AᵀA`` unchanged, so the null vector is the same. This is
    cheaper for the small batches of one frame, because there the cost of each NumPy call
    matters more than the number of rows.
    """
    point = np.asarray(point, dtype=np.intp)
    if n_points is None:
        n_points = int(point[-1]) + 1 if point.size else 0
    xyz = np.full((n_points, 3), np.nan)
    if n_points == 0:
        return xyz
    counts = np.bincount(point, minlength=n_points)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    rows = np.empty((point.size, 2, 4))
    np.multiply(np.asarray(xy)[:, :, None], proj[:, 2:3, :], out=rows)  # x·P₃, y·P₃
    rows -= proj[:, 0:2, :]  # − P₁, − P₂
    if pad:
        good = np.flatnonzero(counts >= 2)
        if good.size:
            max_views = int(counts.max())
            slot = np.arange(point.size) - starts[point]
            a = np.zeros((n_points, max_views, 2, 4))
            a[point, slot] = rows
            _, _, vh = np.linalg.svd(a[good].reshape(good.size, 2 * max_views, 4), full_matrices=False)
            x = vh[:, -1, :]
            with np.errstate(divide="ignore", invalid="ignore"):
                xyz[good] = x[:, :3] / x[:, 3:4]
        return xyz
    for k in np.unique(counts).tolist():
        if k < 2:
            continue
        pts = np.flatnonzero(counts == k)
        obs = starts[pts, None] + np.arange(k)
        a = rows[obs].reshape(pts.size, 2 * k, 4)
        _, _, vh = np.linalg.svd(a, full_matrices=False)
        x = vh[:, -1, :]
        with np.errstate(divide="ignore", invalid="ignore"):
            xyz[pts] = x[:, :3] / x[:, 3:4]
    return xyz


def _labelled(records: np.ndarray) -> np.ndarray:
    return records[(records["flags"] & FLAG_LABEL) != 0]


def _camera_index(rig: Rig, header: dict) -> list[Camera]:
    return [rig.camera(name) for name in header["cameras"]]


def triangulate_labelled(
    rig: Rig,
    header: dict,
    records: np.ndarray,
    *,
    min_views: int = 2,
    space: str = "normalized",
    pad: bool = False,
) -> LabelledPoints:
    """Triangulate every ``(frame, label)`` of a take in one batch.

    Only labelled centroids are used (flags bit 1). Unlabelled ones are ghosts or merged
    blobs and are ignored. For ``pad``, see :func:`triangulate_batch`.
    """
    _check_space(space)
    cameras = _camera_index(rig, header)
    proj = projection_matrices(rig, header["cameras"], space)
    lab = _labelled(records)
    n_labels = max(len(header.get("labels", [])), int(lab["label"].max()) + 1 if lab.size else 0)
    xy = np.empty((lab.size, 2))
    cam_of = lab["camera"].astype(np.intp)
    for c, cam in enumerate(cameras):
        sel = np.flatnonzero(cam_of == c)
        if sel.size:
            xy[sel] = undistort(cam, np.column_stack([lab["x_px"][sel], lab["y_px"][sel]]), space)
    return _solve(lab["frame"], lab["label"], cam_of, xy, proj, n_labels, min_views, pad)


def triangulate_labelled_per_frame(
    rig: Rig,
    header: dict,
    records: np.ndarray,
    *,
    min_views: int = 2,
    space: str = "normalized",
    pad: bool = True,
) -> LabelledPoints:
    """Like :func:`triangulate_labelled`, but streamed one frame at a time, as a live system
    would run: each frame does its own undistortion (one OpenCV call per camera seen) and its
    own batched SVD over that frame's points (``pad``: see :func:`triangulate_batch`)."""
    _check_space(space)
    cameras = _camera_index(rig, header)
    proj = projection_matrices(rig, header["cameras"], space)
    lab = _labelled(records)
    n_labels = max(len(header.get("labels", [])), int(lab["label"].max()) + 1 if lab.size else 0)
    frames = lab["frame"]
    bounds = np.flatnonzero(np.diff(frames)) + 1
    starts = np.concatenate([[0], bounds])
    ends = np.concatenate([bounds, [frames.size]])
    parts = []
    for s, e in zip(starts.tolist(), ends.tolist(), strict=True):
        f = lab[s:e]  # sorted by camera inside a frame
        cam_of = f["camera"].astype(np.intp)
        xy = np.empty((f.size, 2))
        cuts = np.flatnonzero(np.diff(cam_of)) + 1
        firsts = np.concatenate([[0], cuts]).tolist()
        lasts = np.concatenate([cuts, [f.size]]).tolist()
        for a, b in zip(firsts, lasts, strict=True):
            xy[a:b] = undistort(
                cameras[cam_of[a]], np.column_stack([f["x_px"][a:b], f["y_px"][a:b]]), space
            )
        parts.append(_solve(f["frame"], f["label"], cam_of, xy, proj, n_labels, min_views, pad))
    if not parts:
        empty = np.zeros(0, np.uint32)
        return LabelledPoints(empty, empty.copy(), np.zeros((0, 3)), np.zeros(0, int))
    return LabelledPoints(
        np.concatenate([p.frame for p in parts]),
        np.concatenate([p.label for p in parts]),
        np.concatenate([p.xyz_m for p in parts]),
        np.concatenate([p.views for p in parts]),
    )


def _solve(
    frame: np.ndarray,
    label: np.ndarray,
    cam_of: np.ndarray,
    xy: np.ndarray,
    proj: np.ndarray,
    n_labels: int,
    min_views: int,
    pad: bool = False,
) -> LabelledPoints:
    key = frame.astype(np.int64) * n_labels + label.astype(np.int64)
    order = np.argsort(key, kind="stable")
    uniq, inverse, counts = np.unique(key[order], return_inverse=True, return_counts=True)
    keep = counts >= max(min_views, 2)
    # renumber the kept points densely so that the SVD batch only holds them
    new_id = np.cumsum(keep) - 1
    obs_keep = keep[inverse]
    point = new_id[inverse[obs_keep]]
    sel = order[obs_keep]
    xyz = triangulate_batch(point, xy[sel], proj[cam_of[sel]], int(keep.sum()), pad=pad)
    uniq = uniq[keep]
    return LabelledPoints(
        frame=(uniq // n_labels).astype(np.uint32),
        label=(uniq % n_labels).astype(np.uint32),
        xyz_m=xyz,
        views=counts[keep],
    )


def _check_space(space: str) -> None:
    if space not in SPACES:
        raise ValueError(f"space must be one of {SPACES}, got {space!r}")


def rms_error_mm(frame: np.ndarray, label: np.ndarray, xyz_m: np.ndarray, truth_m: np.ndarray) -> float:
    """RMS 3D distance, mm, between points and ``truth_m[frame, label]`` (frames × markers × 3)."""
    d = np.asarray(xyz_m) - truth_m[np.asarray(frame, dtype=np.intp), np.asarray(label, dtype=np.intp)]
    return float(np.sqrt(np.mean(np.sum(d * d, axis=1))) * 1e3)
