"""The vectorised numpy DLT (``capture_harness.dlt``) against ground truth, and capture-solver's
labelled reconstruction against that DLT on the same samples.

These tests do not time anything. Speed is measured by
``python -m capture_harness.bench_triangulation``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from capture_harness import read_centroids
from capture_harness.centroids import FLAG_LABEL
from capture_harness.cli import CaptureSolver, read_points_csv
from capture_harness.dlt import (
    SPACES,
    projection_matrices,
    rms_error_mm,
    triangulate_labelled,
    triangulate_labelled_per_frame,
    undistort,
)
from capture_harness.rig import Rig, load_rig

#: Centroid noise of the noisy scene, pixels (the synthesiser's default).
SIGMA_PX = 0.2
#: RMS 3D error the plain DLT must stay under at SIGMA_PX. With 8 cameras on a 5 m ring it
#: is about 0.6 mm.
DLT_RMS_LIMIT_MM = 1.0
#: Slack of "ours is at least as accurate as the DLT". The numbers differ by about 5 %, far
#: above this.
OURS_VS_DLT_TOL_MM = 1e-3


@dataclass(frozen=True)
class Take:
    path: Path
    rig: Rig
    header: dict
    records: np.ndarray
    truth_m: np.ndarray


def _synth(solver: CaptureSolver, out: Path, config: dict) -> Take:
    out.mkdir(parents=True, exist_ok=True)
    scene = out / "scene.json"
    scene.write_text(json.dumps(config) + "\n", encoding="utf-8")
    solver.synth(scene, out)
    header, records = read_centroids(out / "centroids.cst")
    return Take(out, load_rig(out / "rig.json"), header, records, np.load(out / "truth_markers.npy"))


@pytest.fixture(scope="module")
def noisy_take(solver: CaptureSolver, tmp_path_factory: pytest.TempPathFactory) -> Take:
    """8 cameras, 1 s at 120 Hz, σ = 0.2 px, default dropouts, occlusion and ghosts."""
    config = {
        "seed": 3,
        "duration_secs": 1.0,
        "rig": {"cameras": 8},
        "noise": {"centroid_sigma_px": SIGMA_PX},
    }
    return _synth(solver, tmp_path_factory.mktemp("dlt_noisy"), config)


@pytest.fixture(scope="module")
def exact_take(solver: CaptureSolver, tmp_path_factory: pytest.TempPathFactory) -> Take:
    """Like ``noisy_take`` but half a second long and without centroid noise (ghosts stay)."""
    config = {"seed": 3, "duration_secs": 0.5, "rig": {"cameras": 8}, "noise": {"centroid_sigma_px": 0.0}}
    return _synth(solver, tmp_path_factory.mktemp("dlt_exact"), config)


def _expected_keys(take: Take) -> set[tuple[int, int]]:
    """``(frame, label)`` pairs with at least two labelled views."""
    lab = take.records[(take.records["flags"] & FLAG_LABEL) != 0]
    frame_label = np.column_stack([lab["frame"], lab["label"]]).astype(np.int64)
    pairs, counts = np.unique(frame_label, axis=0, return_counts=True)
    return {(int(f), int(m)) for (f, m), c in zip(pairs, counts, strict=True) if c >= 2}


def triangulate_simple(points: np.ndarray, camera_mats: np.ndarray) -> np.ndarray:
    """aniposelib's per-point DLT, written out with a loop, as the batched code's reference."""
    a = np.zeros((len(camera_mats) * 2, 4))
    for i, ((x, y), mat) in enumerate(zip(points, camera_mats, strict=True)):
        a[2 * i] = x * mat[2] - mat[0]
        a[2 * i + 1] = y * mat[2] - mat[1]
    _, _, vh = np.linalg.svd(a, full_matrices=True)
    p = vh[-1]
    return p[:3] / p[3]


@pytest.mark.parametrize("space", SPACES)
def test_dlt_is_exact_without_noise(exact_take: Take, space: str) -> None:
    """Noise-free centroids: the DLT gives back the true markers (conventions and undistortion)."""
    pts = triangulate_labelled(exact_take.rig, exact_take.header, exact_take.records, space=space)
    rms = rms_error_mm(pts.frame, pts.label, pts.xyz_m, exact_take.truth_m)
    print(f"\n[{space}] noise-free DLT: {len(pts)} points, RMS error {rms:.3e} mm")
    assert len(pts) > 0
    assert rms < 1e-6, f"noise-free DLT RMS error {rms:.3e} mm (limit 1e-6 mm)"


@pytest.mark.parametrize("space", SPACES)
def test_dlt_agrees_with_truth(noisy_take: Take, space: str) -> None:
    """σ = 0.2 px: every (frame, label) seen twice is triangulated, within 1 mm RMS of the truth."""
    pts = triangulate_labelled(noisy_take.rig, noisy_take.header, noisy_take.records, space=space)
    keys = set(zip(pts.frame.tolist(), pts.label.tolist(), strict=True))
    expected = _expected_keys(noisy_take)
    assert keys == expected, f"{len(keys ^ expected)} (frame, label) samples differ from those seen twice"
    assert np.isfinite(pts.xyz_m).all()
    rms = rms_error_mm(pts.frame, pts.label, pts.xyz_m, noisy_take.truth_m)
    print(f"\n[{space}] DLT at σ = {SIGMA_PX} px: {len(pts)} points, RMS error {rms:.4f} mm")
    assert rms < DLT_RMS_LIMIT_MM, f"DLT RMS error {rms:.4f} mm (limit {DLT_RMS_LIMIT_MM} mm)"


def test_batched_dlt_equals_per_point_loop(noisy_take: Take) -> None:
    """Batched, padded and per-frame solves all equal aniposelib-style per-point DLT."""
    take = noisy_take
    grouped = triangulate_labelled(take.rig, take.header, take.records, pad=False)
    padded = triangulate_labelled(take.rig, take.header, take.records, pad=True)
    per_frame = triangulate_labelled_per_frame(take.rig, take.header, take.records)
    for other in (padded, per_frame):
        np.testing.assert_array_equal(other.frame, grouped.frame)
        np.testing.assert_array_equal(other.label, grouped.label)
    worst_variant = max(
        float(np.abs(padded.xyz_m - grouped.xyz_m).max()),
        float(np.abs(per_frame.xyz_m - grouped.xyz_m).max()),
    )

    lab = take.records[(take.records["flags"] & FLAG_LABEL) != 0]
    cams = [take.rig.camera(n) for n in take.header["cameras"]]
    mats = projection_matrices(take.rig, take.header["cameras"])
    rng = np.random.default_rng(0)
    worst_loop = 0.0
    for i in rng.choice(len(grouped), size=min(300, len(grouped)), replace=False):
        sel = lab[(lab["frame"] == grouped.frame[i]) & (lab["label"] == grouped.label[i])]
        xy = np.array(
            [
                undistort(cams[c], np.array([[x, y]]))[0]
                for c, x, y in zip(sel["camera"], sel["x_px"], sel["y_px"], strict=True)
            ]
        )
        ref = triangulate_simple(xy, mats[sel["camera"].astype(int)])
        assert grouped.views[i] == len(sel)
        worst_loop = max(worst_loop, float(np.abs(grouped.xyz_m[i] - ref).max()))
    print(
        f"\nbatched vs padded/per-frame: {worst_variant:.2e} m; "
        f"batched vs per-point loop: {worst_loop:.2e} m"
    )
    assert worst_variant < 1e-12, f"batch variants differ by {worst_variant:.2e} m"
    assert worst_loop < 1e-12, f"batched DLT differs from the per-point loop by {worst_loop:.2e} m"


def test_ours_at_least_as_accurate_as_dlt(solver: CaptureSolver, noisy_take: Take, tmp_path: Path) -> None:
    """``reconstruct --mode labelled`` (DLT + Gauss–Newton) is at least as accurate as the plain
    numpy DLT on the same (frame, label) samples, and drops almost none of them."""
    take = noisy_take
    solver.reconstruct_files(
        take.path / "rig.json", take.path / "centroids.cst", tmp_path, mode="labelled", points_csv=True
    )
    ours = read_points_csv(tmp_path / "points.csv", take.header["labels"])
    assert (ours.label >= 0).all(), "labelled mode wrote unlabelled points"
    dlt = triangulate_labelled(take.rig, take.header, take.records)

    n = len(take.header["labels"])
    _, i_dlt, i_ours = np.intersect1d(
        dlt.frame.astype(np.int64) * n + dlt.label,
        ours.frame * n + ours.label,
        assume_unique=True,
        return_indices=True,
    )
    rms_dlt = rms_error_mm(dlt.frame[i_dlt], dlt.label[i_dlt], dlt.xyz_m[i_dlt], take.truth_m)
    rms_ours = rms_error_mm(ours.frame[i_ours], ours.label[i_ours], ours.xyz_m[i_ours], take.truth_m)
    print(
        f"\nsame {i_dlt.size} samples (DLT {len(dlt)}, ours {len(ours)}): "
        f"numpy DLT RMS {rms_dlt:.4f} mm, ours RMS {rms_ours:.4f} mm (ratio {rms_ours / rms_dlt:.3f})"
    )
    assert i_dlt.size >= 0.99 * len(dlt), f"ours kept only {i_dlt.size} of the DLT's {len(dlt)} samples"
    assert rms_ours <= rms_dlt + OURS_VS_DLT_TOL_MM, (
        f"ours RMS {rms_ours:.4f} mm is worse than the numpy DLT's {rms_dlt:.4f} mm on {i_dlt.size} samples"
    )
