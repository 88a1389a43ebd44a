"""Blob detection in infrared camera images with OpenCV, into capture-solver centroid takes.

Per image: pixels above ``threshold_dn`` form blobs (``cv2.connectedComponentsWithStats``,
8-connected). Each blob's centroid is the intensity-weighted mean of its pixel centres with
weights ``I - threshold_dn``. Those weights fall continuously to zero at the blob's edge, so for
a symmetric blob the pixels that the threshold cuts off do not bias the centroid. The second
moments with the same weights give the blob's roundness, ``sqrt(λ_min / λ_max)``.

Filters reject blobs with fewer than ``min_area_px`` or more than ``max_area_px`` pixels
(hot pixels, noise and reflections), blobs with roundness below ``min_roundness`` (merged
markers, streaks) and blobs that touch the image border (their centroids are truncated). The
reported radius is ``sqrt(area / π)`` of the thresholded blob.

Coordinates follow OpenCV: pixel ``(row i, column j)`` is centred at ``(x, y) = (j, i)``.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from .centroids import CENTROID_DTYPE, CENTROIDS_SCHEMA, FLAG_LABEL, FLAG_RADIUS, write_centroids
from .render import Renderer, SensorModel, SynthTake, frame_rng, project_markers, render_windows


@dataclass(frozen=True)
class DetectorConfig:
    """Parameters of :func:`detect_blobs`."""

    threshold_dn: float = 60.0
    """Pixels strictly above this value belong to blobs."""
    min_area_px: int = 4
    max_area_px: int = 5000
    min_roundness: float = 0.6
    """Smallest accepted ``sqrt(λ_min / λ_max)`` of the weighted second moments."""
    reject_border: bool = True
    """Drop blobs that touch the image border."""


@dataclass(frozen=True)
class Blobs:
    """Blobs that passed the filters, in raster order of their first pixel."""

    xy_px: np.ndarray
    """(N, 2) sub-pixel centroids."""
    radius_px: np.ndarray
    """(N,) ``sqrt(area / π)``."""
    area_px: np.ndarray
    """(N,) thresholded pixel count."""
    roundness: np.ndarray
    """(N,) ``sqrt(λ_min / λ_max)``, 1 for a circle."""
    rejected: int
    """How many components the filters rejected."""

    def __len__(self) -> int:
        return len(self.radius_px)


def detect_blobs(image: np.ndarray, config: DetectorConfig = DetectorConfig()) -> Blobs:
    """Detect blobs in a single-channel image (see the module documentation)."""
    if image.ndim != 2:
        raise ValueError(f"expected a single-channel image, got shape {image.shape}")
    mask = (image > config.threshold_dn).astype(np.uint8)
    count, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8, ltype=cv2.CV_32S)
    if count <= 1:
        empty = np.zeros(0)
        return Blobs(np.zeros((0, 2)), empty, np.zeros(0, dtype=np.int64), empty, 0)
    rows, cols = np.nonzero(mask)
    lab = labels[rows, cols]
    w = image[rows, cols].astype(np.float64) - config.threshold_dn
    x, y = cols.astype(np.float64), rows.astype(np.float64)
    n = count
    sw = np.bincount(lab, w, n)
    mx = np.bincount(lab, w * x, n) / np.where(sw > 0, sw, 1.0)
    my = np.bincount(lab, w * y, n) / np.where(sw > 0, sw, 1.0)
    dx, dy = x - mx[lab], y - my[lab]
    safe = np.where(sw > 0, sw, 1.0)
    cxx = np.bincount(lab, w * dx * dx, n) / safe
    cyy = np.bincount(lab, w * dy * dy, n) / safe
    cxy = np.bincount(lab, w * dx * dy, n) / safe
    half_trace, det = (cxx + cyy) / 2.0, cxx * cyy - cxy * cxy
    disc = np.sqrt(np.maximum(half_trace**2 - det, 0.0))
    lam_max, lam_min = half_trace + disc, np.maximum(half_trace - disc, 0.0)
    roundness = np.sqrt(lam_min / np.where(lam_max > 0, lam_max, 1.0))
    area = stats[:, cv2.CC_STAT_AREA].astype(np.int64)
    keep = np.ones(n, dtype=bool)
    keep[0] = False
    keep &= (area >= config.min_area_px) & (area <= config.max_area_px)
    keep &= roundness >= config.min_roundness
    if config.reject_border:
        height, width = image.shape
        left, top = stats[:, cv2.CC_STAT_LEFT], stats[:, cv2.CC_STAT_TOP]
        right = left + stats[:, cv2.CC_STAT_WIDTH]
        bottom = top + stats[:, cv2.CC_STAT_HEIGHT]
        keep &= (left > 0) & (top > 0) & (right < width) & (bottom < height)
    idx = np.flatnonzero(keep)
    return Blobs(
        xy_px=np.column_stack([mx[idx], my[idx]]),
        radius_px=np.sqrt(area[idx] / np.pi),
        area_px=area[idx],
        roundness=roundness[idx],
        rejected=int(count - 1 - len(idx)),
    )


def detect_in_windows(windows: Iterable, config: DetectorConfig = DetectorConfig()) -> Blobs:
    """:func:`detect_blobs` over image windows (objects with ``x0``, ``y0``, ``pixels``).

    Same result as on the full image when the windows hold every above-threshold pixel with a
    margin and a window's edge is either below threshold or the image's own edge.
    """
    parts = []
    rejected = 0
    for w in windows:
        b = detect_blobs(w.pixels, config)
        rejected += b.rejected
        parts.append(Blobs(b.xy_px + (w.x0, w.y0), b.radius_px, b.area_px, b.roundness, 0))
    if not parts:
        empty = np.zeros(0)
        return Blobs(np.zeros((0, 2)), empty, np.zeros(0, dtype=np.int64), empty, 0)
    return Blobs(
        np.concatenate([p.xy_px for p in parts]),
        np.concatenate([p.radius_px for p in parts]),
        np.concatenate([p.area_px for p in parts]),
        np.concatenate([p.roundness for p in parts]),
        rejected,
    )


def blob_records(frame: int, camera: int, blobs: Blobs, labels: np.ndarray | None = None) -> np.ndarray:
    """Centroid-take records of one image's blobs, sorted by y then x (raster order).

    ``labels`` (one per blob, -1 for none) sets the label flag where it is non-negative.
    """
    rec = np.zeros(len(blobs), dtype=CENTROID_DTYPE)
    rec["frame"], rec["camera"] = frame, camera
    rec["x_px"], rec["y_px"] = blobs.xy_px[:, 0], blobs.xy_px[:, 1]
    rec["radius_px"] = blobs.radius_px
    rec["flags"] = FLAG_RADIUS
    if labels is not None:
        labels = np.asarray(labels)
        has = labels >= 0
        rec["label"][has] = labels[has]
        rec["flags"][has] |= FLAG_LABEL
    order = np.lexsort((rec["x_px"], rec["y_px"]))
    return rec[order]


def match_to_truth(xy_px: np.ndarray, truth_px: np.ndarray, max_distance_px: float) -> np.ndarray:
    """For each detection, the index of the nearest true centre within ``max_distance_px`` (-1 if none).

    A true centre claimed by two detections is given to neither.
    """
    xy, truth = np.asarray(xy_px).reshape(-1, 2), np.asarray(truth_px).reshape(-1, 2)
    if len(xy) == 0 or len(truth) == 0:
        return np.full(len(xy), -1, dtype=np.int64)
    d = np.linalg.norm(xy[:, None, :] - truth[None, :, :], axis=2)
    best = np.argmin(d, axis=1)
    ok = d[np.arange(len(xy)), best] <= max_distance_px
    match = np.where(ok, best, -1)
    claimed = np.bincount(match[match >= 0], minlength=len(truth))
    match[(match >= 0) & (claimed[np.maximum(match, 0)] > 1)] = -1
    return match


def write_detected_take(
    path: Path,
    cameras: list[str],
    rate_hz: float,
    frame_count: int,
    records: Iterable[np.ndarray],
    labels: list[str] | None = None,
) -> int:
    """Write per-image record arrays (in (frame, camera) order) as a ``.cst`` take; return the count."""
    parts = [np.asarray(r, dtype=CENTROID_DTYPE) for r in records]
    all_records = np.concatenate(parts) if parts else np.zeros(0, dtype=CENTROID_DTYPE)
    header = {
        "schema": CENTROIDS_SCHEMA,
        "rate_hz": float(rate_hz),
        "cameras": list(cameras),
        "labels": list(labels or []),
        "frame_count": int(frame_count),
    }
    write_centroids(path, header, all_records)
    return len(all_records)


@dataclass(frozen=True)
class DetectedTake:
    """Centroid records detected in a rendered take, with their error against the truth."""

    records: np.ndarray
    """:data:`CENTROID_DTYPE` records, (frame, camera)-sorted; labelled where matched to a marker."""
    errors_px: np.ndarray
    """(K, 2) detected minus true centre of every matched detection."""
    drawn: int
    """Markers drawn in all images."""
    matched: int
    """Detections matched to a drawn marker."""
    unmatched: int
    """Detections matched to no marker (clutter, artefacts)."""
    crowded: int
    """Detections of markers whose blob touches another marker's (merged or biased): left
    unlabelled and out of ``errors_px``."""

    @property
    def rms_px(self) -> float:
        """RMS of the matched detections' 2D error."""
        return float(np.sqrt((self.errors_px**2).sum(axis=1).mean())) if len(self.errors_px) else float("nan")


def detect_synth_take(
    take: SynthTake,
    sensor: SensorModel,
    seed: int,
    config: DetectorConfig = DetectorConfig(),
    frames: Iterable[int] | None = None,
    windows: bool = True,
    match_px: float = 2.0,
    clutter: Sequence[tuple[np.ndarray, np.ndarray]] | None = None,
) -> DetectedTake:
    """Render every image of a :class:`~capture_harness.render.SynthTake` and detect its blobs.

    ``windows=True`` renders and searches only the windows around the markers
    (:func:`~capture_harness.render.render_windows`), for long takes; otherwise full frames.
    Detections are labelled with the marker they match (within ``match_px`` of its true
    projection, see :func:`match_to_truth`), for evaluation; calibration ignores labels. A
    marker whose blob reaches another's (centres closer than the sum of radii plus twice the
    blur padding) is *crowded*: its detection is a merged or biased blob, so it is left
    unlabelled and counted apart.

    ``clutter`` (one ``(centres (K, 2), radii (K,))`` per camera) adds static blobs that are no
    marker, drawn in every frame: reflections. Their detections stay unlabelled, and markers
    whose blob reaches one are crowded.
    """
    renderer = Renderer(take.rig, sensor, seed)
    frames = range(take.frame_count) if frames is None else frames
    radius_m = take.marker_diameter_m / 2.0
    records, errors = [], []
    drawn = matched = unmatched = crowded = 0
    reach = 2.0 * (4.0 * sensor.psf_sigma_px + 1.0)
    for f in frames:
        for c, cam in enumerate(take.rig.cameras):
            proj = project_markers(cam, take.truth_markers_m[f], radius_m)
            keep = proj.in_view if take.visible is None else proj.in_view & take.visible[f, c]
            ids = np.flatnonzero(keep)
            px, rad = proj.pixels[ids], proj.radius_px[ids]
            draw_px, draw_rad = px, rad
            if clutter is not None:
                draw_px = np.concatenate([px, np.asarray(clutter[c][0], dtype=np.float64).reshape(-1, 2)])
                draw_rad = np.concatenate([rad, np.asarray(clutter[c][1], dtype=np.float64).reshape(-1)])
            if windows:
                blobs = detect_in_windows(
                    render_windows(
                        cam, draw_px, draw_rad, sensor, frame_rng(seed, f, c), renderer.vignetting(c)
                    ),
                    config,
                )
            else:
                blobs = detect_blobs(renderer.render(f, c, draw_px, draw_rad), config)
            match = match_to_truth(blobs.xy_px, px, match_px)
            gap = (
                np.linalg.norm(px[:, None, :] - draw_px[None, :, :], axis=2)
                - rad[:, None]
                - draw_rad[None, :]
            )
            gap[np.arange(len(px)), np.arange(len(px))] = np.inf
            is_crowded = (gap < reach).any(axis=1) if len(px) else np.zeros(0, dtype=bool)
            hit_crowded = (match >= 0) & is_crowded[np.maximum(match, 0)] if len(px) else match < -1
            ok = (match >= 0) & ~hit_crowded
            labels = np.where(ok, ids[np.maximum(match, 0)], -1)
            errors.append(blobs.xy_px[ok] - px[match[ok]])
            drawn += len(ids)
            matched += int(ok.sum())
            crowded += int(hit_crowded.sum())
            unmatched += int((match < 0).sum())
            records.append(blob_records(f, c, blobs, labels))
    return DetectedTake(
        records=np.concatenate(records) if records else np.zeros(0, dtype=CENTROID_DTYPE),
        errors_px=np.concatenate(errors) if errors else np.zeros((0, 2)),
        drawn=drawn,
        matched=matched,
        unmatched=unmatched,
        crowded=crowded,
    )
