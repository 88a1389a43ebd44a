"""capture-solver for Python: optical marker motion capture with numpy in and numpy out.

Every function calls the Rust library function that the ``capture-solver`` command line
calls, so results are the CLI's bit for bit; errors are raised as
:class:`CaptureSolverError` with the CLI's message, and the GIL is released while Rust works.

Conventions: SI units (metres, seconds, radians); world frame right-handed, Z up; camera
frame OpenCV's (x right, y down, z forward); pixels with OpenCV's origin. A missing value in
an output array is NaN, with a mask beside it where it matters (``Take.measured``,
``Take.filled``).

Entry points: :class:`Rig` (rig.json, Pose2Sim TOML, OpenCV K/dist/rvec/tvec),
:func:`triangulate`, :func:`crlb`, :func:`reconstruct`, :class:`Take` (C3D, TRC,
points.csv), :func:`label`, :func:`fill`, :func:`solve`, :func:`process`; batches of takes:
``python -m capture_solver.batch`` (:mod:`capture_solver.batch`).
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from . import _native
from ._native import CaptureSolverError, Rig, Solution, Take, __version__, default_config

__all__ = [
    "CaptureSolverError",
    "Rig",
    "Solution",
    "Take",
    "__version__",
    "crlb",
    "default_config",
    "fill",
    "label",
    "process",
    "read_centroids",
    "reconstruct",
    "solve",
    "triangulate",
]

PathLike = str | os.PathLike[str]

# The 32-byte record of a centroid take (.cst), see capture-solver/src/io/centroids.rs.
CENTROID_DTYPE = np.dtype(
    [
        ("frame", "<u4"),
        ("camera", "<u2"),
        ("flags", "<u2"),
        ("x_px", "<f8"),
        ("y_px", "<f8"),
        ("radius_px", "<f4"),
        ("label", "<u4"),
    ]
)


def _json(settings: Mapping[str, Any] | None) -> str | None:
    return None if settings is None else json.dumps(dict(settings))


def _rig(rig: Rig | PathLike) -> Rig:
    return rig if isinstance(rig, Rig) else Rig.load(os.fspath(rig))


def read_centroids(path: PathLike) -> tuple[dict[str, Any], np.ndarray]:
    """Reads a centroid take (.cst): its JSON header and its records as a structured array
    (``frame, camera, flags, x_px, y_px, radius_px, label``), memory-mapped, not copied."""
    raw = np.memmap(os.fspath(path), dtype=np.uint8, mode="r")
    if raw[:8].tobytes() != b"CSTAKE01":
        raise CaptureSolverError(f"{path}: not a centroid take (no CSTAKE01 magic)")
    n = int(np.frombuffer(raw[8:12].tobytes(), "<u4")[0])
    header = json.loads(raw[12 : 12 + n].tobytes())
    records = raw[12 + n :]
    if records.size % CENTROID_DTYPE.itemsize:
        raise CaptureSolverError(f"{path}: truncated record at byte {12 + n + records.size // 32 * 32}")
    return header, records.view(CENTROID_DTYPE)


def triangulate(
    rig: Rig,
    pixels: np.ndarray,
    cameras: np.ndarray,
    *,
    sigma_px: float = 0.2,
    min_cameras: int = 2,
    gate_px: float | None = None,
    gate_false_rejection: float = 1e-4,
    start: np.ndarray | None = None,
    threads: int | None = None,
    with_residuals: bool = False,
):
    """Triangulates ``n`` points from up to ``v`` views each, as the CLI's labelled
    reconstruction does (DLT, Gauss–Newton on the reprojection error through the full lens
    model, a χ² outlier gate at ``sigma_px``).

    ``pixels`` is (n, v, 2) pixels; ``cameras`` (n, v) or (v,) rig camera indices, -1 for
    no view. A centroid that is not finite or lies outside its image is left out, as in the
    CLI. ``start`` (n, 3) is an optional Gauss–Newton start per point (NaN rows: none).
    Returns ``points`` (n, 3) metres and ``covariance`` (n, 3, 3) m² (σ² (JᵀJ)⁻¹), NaN rows
    for points that could not be triangulated; with ``with_residuals`` also each view's
    reprojection residual (n, v) pixels, NaN for views absent or rejected.
    C-contiguous float64 / int64 inputs are read in place; outputs own Rust's buffers.
    """
    pixels = np.ascontiguousarray(pixels, dtype=np.float64)
    if pixels.ndim != 3:
        raise CaptureSolverError(f"triangulate: pixels has shape {pixels.shape}, expected (n, views, 2)")
    cameras = np.asarray(cameras, dtype=np.int64)
    if cameras.ndim == 1:
        cameras = np.broadcast_to(cameras, pixels.shape[:2])
    cameras = np.ascontiguousarray(cameras)
    if start is not None:
        start = np.ascontiguousarray(start, dtype=np.float64)
    points, covariance, residuals = _native.triangulate(
        rig,
        pixels,
        cameras,
        sigma_px=sigma_px,
        min_cameras=min_cameras,
        gate_px=gate_px,
        gate_false_rejection=gate_false_rejection,
        start=start,
        threads=threads,
    )
    if with_residuals:
        return points, covariance, residuals
    return points, covariance


def crlb(rig: Rig, points: np.ndarray, cameras: np.ndarray, *, sigma_px: float = 0.2) -> np.ndarray:
    """The Cramér–Rao bound ``trace(F⁻¹)`` (m²) of each true point (n, 3) seen by
    ``cameras`` (n, v) or (v,) (-1: none) at centroid noise ``sigma_px``; NaN where the
    information is singular. ``sqrt(mean)`` is report.json's ``crlb_mm`` (in metres)."""
    points = np.ascontiguousarray(points, dtype=np.float64)
    cameras = np.asarray(cameras, dtype=np.int64)
    if cameras.ndim == 1:
        cameras = np.broadcast_to(cameras, (points.shape[0], cameras.shape[0]))
    return _native.crlb(rig, points, np.ascontiguousarray(cameras), sigma_px=sigma_px)


def reconstruct(
    rig: Rig | PathLike,
    centroids: PathLike,
    *,
    settings: Mapping[str, Any] | None = None,
    threads: int | None = None,
) -> Take:
    """Reconstructs a centroid take (.cst) as ``capture-solver reconstruct`` does;
    ``settings`` holds ``[reconstruct]`` fields of process.toml (``mode``, ``sigma_px``,
    ``min_cameras``, ``gate_px``, ``gate_false_rejection``; σ is estimated from the take's
    first second when ``sigma_px`` is not given). Anonymous points are in slots ``*0``,
    ``*1``, … of each frame in unlabelled mode."""
    take, _sigma = _native.reconstruct(_rig(rig), os.fspath(centroids), _json(settings), threads)
    return take


def label(
    take: Take,
    *,
    model: PathLike | None = None,
    skeleton: PathLike | None = None,
    settings: Mapping[str, Any] | None = None,
    track: Mapping[str, Any] | None = None,
) -> Take:
    """Labels a take with a labelling model (model.json) or the subject's skeleton
    (skeleton.json), as ``capture-solver label`` does; ``settings`` and ``track`` hold the
    ``[label]`` and ``[track]`` fields of process.toml."""
    return _native.label(
        take,
        model=None if model is None else os.fspath(model),
        skeleton=None if skeleton is None else os.fspath(skeleton),
        label_json=_json(settings),
        track_json=_json(track),
    )


def fill(
    take: Take, *, skeleton: PathLike | None = None, settings: Mapping[str, Any] | None = None
) -> Take:
    """Fills a take's gaps as ``capture-solver fill`` does (``settings``: ``[fill]``
    fields); every filled sample is flagged (``Take.filled``)."""
    filled, _samples = _native.fill(
        take, skeleton=None if skeleton is None else os.fspath(skeleton), fill_json=_json(settings)
    )
    return filled


def solve(
    take: Take,
    skeleton: PathLike,
    out: PathLike,
    *,
    calibrate_frames: int | None = None,
    ik: Mapping[str, Any] | None = None,
    threads: int | None = None,
) -> Solution:
    """Solves the skeleton on a labelled take as ``capture-solver solve`` does, writing its
    outputs (solved.bvh, solved.glb, solved.mot, joint_angles.csv, ik_frames.csv, …) into
    ``out``; returns joint coordinates (frames, dof) and per-frame marker errors as arrays."""
    return _native.solve(
        take,
        os.fspath(skeleton),
        os.fspath(out),
        calibrate_frames=calibrate_frames,
        ik_json=_json(ik),
        threads=threads,
    )


def process(
    centroids: PathLike,
    rig: PathLike,
    out: PathLike,
    *,
    model: PathLike | None = None,
    skeleton: PathLike | None = None,
    config: PathLike | None = None,
    threads: int | None = None,
) -> dict[str, Any]:
    """Runs ``capture-solver process`` on one take into ``out`` and returns its report.json."""
    opt = lambda p: None if p is None else os.fspath(p)  # noqa: E731
    _native.process(
        os.fspath(centroids),
        os.fspath(rig),
        os.fspath(out),
        model=opt(model),
        skeleton=opt(skeleton),
        config=opt(config),
        threads=threads,
    )
    return json.loads((Path(out) / "report.json").read_text())
