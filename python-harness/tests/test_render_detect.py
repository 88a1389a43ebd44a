"""Rendered infrared images and the OpenCV blob detector: centroid accuracy against the truth."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from capture_harness.centroids import FLAG_LABEL, FLAG_RADIUS, read_centroids
from capture_harness.cli import CaptureSolver, read_points_csv
from capture_harness.detect import (
    DetectorConfig,
    blob_records,
    detect_blobs,
    match_to_truth,
    write_detected_take,
)
from capture_harness.render import (
    Renderer,
    SensorModel,
    expose,
    frame_rng,
    load_synth_take,
    render_discs,
    render_take,
    vignetting_map,
)
from capture_harness.rig import load_rig

SEED = 20261212
#: Issue 6 target: centroid RMS of clean blobs with radius >= 3 px.
CLEAN_TARGET_PX = 0.05
BLOBS_PER_CASE = 300
MATCH_PX = 2.0


@pytest.fixture(scope="module")
def walk_dir(repo_root: Path) -> Path:
    """The committed synthetic walk (capture-solver synth output)."""
    path = repo_root / "datasets-synthetic" / "small-walk"
    for name in ("rig.json", "truth.json", "truth_markers.npy", "centroids.cst"):
        if not (path / name).is_file():
            pytest.fail(
                f"{path / name} is missing; generate it with `capture-solver synth --config "
                f"{path / 'scene.json'} --out {path}`",
                pytrace=False,
            )
    return path


def _grid_blobs(rng: np.random.Generator, size: tuple[int, int], radius: float, count: int) -> np.ndarray:
    """``count`` centres on a grid spaced well apart, each with a random sub-pixel offset."""
    width, height = size
    step = max(40.0, 6.0 * radius)
    margin = 3.0 * radius + 20.0
    gx, gy = np.meshgrid(np.arange(margin, width - margin, step), np.arange(margin, height - margin, step))
    centers = np.column_stack([gx.ravel(), gy.ravel()])[:count]
    assert len(centers) == count, f"image too small for {count} blobs of radius {radius}"
    return centers + rng.uniform(-0.5, 0.5, centers.shape)


def _centroid_rms(
    rig_camera, sensor: SensorModel, radius: float, rng: np.random.Generator
) -> tuple[float, int, int]:
    """(RMS error px, detections matched, false detections) for one image of grid blobs."""
    centers = _grid_blobs(rng, rig_camera.image_size_px, radius, BLOBS_PER_CASE)
    light = render_discs(rig_camera.image_size_px, centers, np.full(len(centers), radius), sensor)
    vignetting = vignetting_map(rig_camera, sensor.vignetting) if sensor.vignetting else None
    image = expose(light, sensor, rng, vignetting)
    blobs = detect_blobs(image)
    match = match_to_truth(blobs.xy_px, centers, MATCH_PX)
    err = blobs.xy_px[match >= 0] - centers[match[match >= 0]]
    rms = float(np.sqrt((err**2).sum(axis=1).mean())) if len(err) else float("inf")
    return rms, int((match >= 0).sum()), int((match < 0).sum())


def test_clean_blob_centroids_meet_the_target(walk_dir: Path) -> None:
    """Noise-free blurred discs of radius 3–10 px: centroid RMS ≤ 0.05 px, every blob found."""
    camera = load_rig(walk_dir / "rig.json").cameras[0]
    rng = np.random.default_rng(SEED)
    failures = []
    for radius in (3.0, 4.0, 6.0, 10.0):
        rms, found, false = _centroid_rms(camera, SensorModel.clean(), radius, rng)
        print(f"clean, radius {radius:4.1f} px: centroid RMS {rms:.4f} px ({found}/{BLOBS_PER_CASE} found)")
        if rms > CLEAN_TARGET_PX or found != BLOBS_PER_CASE or false:
            failures.append(f"radius {radius}: RMS {rms:.4f} px, {found} found, {false} false")
    assert not failures, "; ".join(failures)


def test_centroid_error_versus_radius_and_noise(walk_dir: Path) -> None:
    """Figures with noise and vignetting; every blob of radius >= 2 px is found, nothing else is.

    The table is the measured figure; the assertion is on detection only, since the issue sets
    no accuracy target with noise. Radius-1.5 px discs in the vignetted image corners fall below
    the threshold or the area filter, so their count is printed, not asserted.
    """
    camera = load_rig(walk_dir / "rig.json").cameras[0]
    rng = np.random.default_rng(SEED + 1)
    sensors = {
        "clean": SensorModel.clean(),
        "vignetting only": replace(SensorModel.clean(), vignetting=1.0),
        "read noise 1.5 DN": replace(SensorModel.clean(), read_noise_dn=1.5),
        "default (shot+read+vign.)": SensorModel(),
        "noisy (read 4 DN, gain 0.3)": replace(SensorModel(), read_noise_dn=4.0, shot_gain_dn=0.3),
    }
    problems = []
    print()
    print(f"{'sensor':30s}" + "".join(f"  r={r:<4.1f}" for r in (1.5, 2.0, 3.0, 6.0, 10.0)) + "  (RMS px)")
    for name, sensor in sensors.items():
        row = []
        for radius in (1.5, 2.0, 3.0, 6.0, 10.0):
            rms, found, false = _centroid_rms(camera, sensor, radius, rng)
            row.append(f"  {rms:.4f}" + ("" if found == BLOBS_PER_CASE else f" ({found} found)"))
            if (radius >= 2.0 and found != BLOBS_PER_CASE) or false:
                problems.append(f"{name}, radius {radius}: {found} found, {false} false")
        print(f"{name:30s}" + "".join(row))
    assert not problems, "; ".join(problems)


def test_detected_radius_follows_the_disc(walk_dir: Path) -> None:
    """sqrt(area/π) at the default threshold is within 0.5 px of the disc radius."""
    camera = load_rig(walk_dir / "rig.json").cameras[0]
    rng = np.random.default_rng(SEED + 2)
    for radius in (2.0, 3.0, 6.0):
        centers = _grid_blobs(rng, camera.image_size_px, radius, 100)
        image = expose(
            render_discs(camera.image_size_px, centers, np.full(100, radius), SensorModel()),
            SensorModel(),
            rng,
            None,
        )
        blobs = detect_blobs(image)
        bias = float(np.mean(blobs.radius_px) - radius)
        print(f"radius {radius}: detected radius bias {bias:+.3f} px")
        assert abs(bias) <= 0.5, f"radius {radius}: detected radius off by {bias:+.3f} px"


def test_filters_reject_merged_blobs_and_specks() -> None:
    """Two overlapping discs fail the roundness filter; a hot pixel fails the area filter."""
    sensor = SensorModel.clean()
    centers = np.array([[100.0, 100.0], [104.5, 100.0], [300.0, 200.0]])
    image = expose(
        render_discs((400, 300), centers, np.array([3.0, 3.0, 3.0]), sensor),
        sensor,
        np.random.default_rng(0),
        None,
    )
    image[250, 50] = 255
    blobs = detect_blobs(image)
    assert len(blobs) == 1, f"expected only the isolated disc, got {blobs.xy_px}"
    assert np.abs(blobs.xy_px[0] - centers[2]).max() < 0.05
    assert blobs.rejected == 2
    # Without the roundness filter the merged pair is one blob between the two discs.
    loose = detect_blobs(image, replace(DetectorConfig(), min_roundness=0.0))
    assert len(loose) == 2


def test_exposure_of_blob_boxes_equals_the_full_frame(walk_dir: Path) -> None:
    """The renderer's shortcut (noise recomputed only around blobs) gives the full-frame image."""
    rig = load_rig(walk_dir / "rig.json")
    sensor = SensorModel()
    renderer = Renderer(rig, sensor, SEED)
    centers, radii = np.array([[100.3, 200.7], [104.1, 203.2], [1500.5, 800.2]]), np.array([3.0, 4.0, 2.5])
    fast = renderer.render(5, 2, centers, radii)
    light = render_discs(rig.cameras[2].image_size_px, centers, radii, sensor)
    full = expose(light, sensor, frame_rng(SEED, 5, 2), vignetting_map(rig.cameras[2], sensor.vignetting))
    assert np.array_equal(fast, full)


def test_rendering_is_seeded_per_image(walk_dir: Path) -> None:
    """Same seed → identical images in any order; another frame or camera → other noise."""
    take = load_synth_take(walk_dir)
    sensor = SensorModel()
    a = {(r.frame, r.camera): r.image for r in render_take(take, sensor, SEED, frames=[3, 4], cameras=[0, 1])}
    b = {(r.frame, r.camera): r.image for r in render_take(take, sensor, SEED, frames=[4, 3], cameras=[1, 0])}
    assert all(np.array_equal(a[k], b[k]) for k in a)
    noise_a = a[(3, 0)].astype(int) - a[(3, 0)].astype(int).mean()
    other = next(render_take(take, sensor, SEED + 1, frames=[3], cameras=[0])).image
    assert not np.array_equal(a[(3, 0)], other)
    assert noise_a.std() > 0


def test_walk_images_reproduce_the_rust_take(walk_dir: Path, solver: CaptureSolver, tmp_path: Path) -> None:
    """Images of the committed walk, detected, give the Rust take's markers; reconstruct reads them.

    Rendered from the take's truth (markers the Rust take reports, at their true projections),
    detected with the default sensor, labelled by matching to the true projections, written as
    a .cst take and reconstructed with the true rig. Markers there are 2–3 px in radius.
    """
    take = load_synth_take(walk_dir)
    frames = range(0, 24, 3)
    records, errors, found, drawn, false = [], [], 0, 0, 0
    for shot in render_take(take, SensorModel(), SEED, frames=frames):
        blobs = detect_blobs(shot.image)
        match = match_to_truth(blobs.xy_px, shot.truth_px, MATCH_PX)
        labels = np.where(match >= 0, shot.marker_ids[np.maximum(match, 0)], -1)
        errors.append(blobs.xy_px[match >= 0] - shot.truth_px[match[match >= 0]])
        found, drawn, false = (
            found + int((match >= 0).sum()),
            drawn + len(shot.marker_ids),
            false + int((match < 0).sum()),
        )
        records.append(blob_records(shot.frame, shot.camera, blobs, labels))
    err = np.concatenate(errors)
    rms = float(np.sqrt((err**2).sum(axis=1).mean()))
    print(
        f"walk, 8 frames x 8 cameras: {found}/{drawn} markers detected, {false} unmatched blobs, "
        f"centroid RMS vs truth {rms:.4f} px, max {np.abs(err).max():.3f} px"
    )
    # Overlapping markers merge into one blob (rejected or unmatched), so not all are found.
    assert found >= 0.95 * drawn, f"only {found} of {drawn} drawn markers detected"
    assert rms <= 0.1, f"centroid RMS vs truth {rms:.4f} px"

    cst = tmp_path / "detected.cst"
    count = write_detected_take(
        cst, [c.name for c in take.rig.cameras], take.rate_hz, frames[-1] + 1, records, list(take.labels)
    )
    header, back = read_centroids(cst)
    assert len(back) == count and header["labels"] == list(take.labels)
    assert ((back["flags"] & FLAG_RADIUS) != 0).all() and ((back["flags"] & FLAG_LABEL) != 0).sum() == found

    out = tmp_path / "recon"
    solver.reconstruct_files(walk_dir / "rig.json", cst, out, mode="labelled", points_csv=True)
    points = read_points_csv(out / "points.csv", take.labels)
    truth = take.truth_markers_m[points.frame, points.label]
    err_mm = np.linalg.norm(points.xyz_m - truth, axis=1) * 1e3
    print(
        f"reconstructed {len(points)} points from the detected take: RMS {np.sqrt((err_mm**2).mean()):.3f} mm, "
        f"max {err_mm.max():.3f} mm"
    )
    assert len(points) >= 0.9 * len(frames) * len(take.labels)
    assert np.sqrt((err_mm**2).mean()) <= 0.5, "reconstruction from detected centroids is off"
