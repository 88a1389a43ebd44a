"""Wand calibration on centroids detected in rendered images: capture-solver's `calibrate` and
pycolmap's bundle adjustment, against the true rig.

The scene is `capture-solver synth-wand`'s default (12-camera ring rig, wand markers at 0, 150
and 500 mm, L-frame), shortened to 800 frames and written without centroid noise so that the
true wand positions can be recovered from its take. It is rendered with the default sensor
(20 mm markers, blur, shot and read noise, vignetting) and detected with the OpenCV blob
detector; the detected takes are what `calibrate` and pycolmap get.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import cv2
import numpy as np
import pytest

from capture_harness.cli import CaptureSolver, CliError
from capture_harness.colmap_check import (
    bundle_adjust,
    compare_rigs,
    fit_wand,
    tracks_from_records,
    triangulate,
)
from capture_harness.detect import DetectedTake, detect_synth_take, write_detected_take
from capture_harness.render import SensorModel
from capture_harness.rig import Rig, load_rig, matrix_to_quaternion_xyzw
from capture_harness.wand import RustWandScene, load_rust_wand_scene, run_calibrate, run_synth_wand

SEED = 20261215
FRAMES = 800
#: Issue 6 targets for a calibrated rig (stated there for σ = 0.2 px; here σ is the detector's).
ROTATION_URAD = 50.0
CENTRE_MM = 0.2
REPROJECTION_FACTOR = 1.1
WAND_LENGTH_MM = 0.1
#: synth-wand's default wand.
WAND_MARKERS_M = (0.0, 0.15, 0.5)


@dataclass(frozen=True)
class WandCase:
    """Files and truth of the rendered wand calibration problem."""

    folder: Path
    scene: RustWandScene
    detected: DetectedTake
    wand_cst: Path
    lframe_cst: Path

    @property
    def true_rig(self) -> Rig:
        """The rig synth-wand drew."""
        return self.scene.true_rig

    @property
    def sigma_px(self) -> float:
        """The detector's centroid error per axis (RMS)."""
        return self.detected.rms_px / np.sqrt(2.0)


def _synth_wand_config(solver: CaptureSolver, folder: Path) -> dict:
    """synth-wand's default config (as it writes it), noiseless and shortened."""
    import json

    run_synth_wand(solver, {}, folder / "default")
    config = json.loads((folder / "default" / "wand-scene.json").read_text())
    config.update(frames=FRAMES, centroid_sigma_px=0.0, lframe_frames=10)
    return config


def _require_subcommands(solver: CaptureSolver, *names: str) -> None:
    """Fail (never skip) when the binary predates a subcommand these tests drive."""
    for name in names:
        try:
            solver.run(name, "--help")
        except CliError as err:
            pytest.fail(
                f"{solver.binary} has no working `{name}` subcommand; rebuild it (`cargo build --release`) "
                f"or point CAPTURE_SOLVER_BIN at a current build:\n{err}",
                pytrace=False,
            )


@pytest.fixture(scope="module")
def wand_case(solver: CaptureSolver, tmp_path_factory: pytest.TempPathFactory) -> WandCase:
    """Runs synth-wand, renders and detects the wave and the L-frame, once for the module."""
    _require_subcommands(solver, "synth-wand", "calibrate")
    folder = tmp_path_factory.mktemp("wand")
    run_synth_wand(solver, _synth_wand_config(solver, folder), folder / "synth")
    scene = load_rust_wand_scene(folder / "synth")
    assert scene.lframe is not None, "synth-wand's default scene has an L-frame"
    sensor = SensorModel()
    detected = detect_synth_take(scene.wave, sensor, SEED)
    names = [c.name for c in scene.true_rig.cameras]
    wand_cst, lframe_cst = folder / "wand.cst", folder / "lframe.cst"
    write_detected_take(
        wand_cst, names, scene.wave.rate_hz, FRAMES, [detected.records], list(scene.wave.labels)
    )
    lf = detect_synth_take(scene.lframe, sensor, SEED + 1)
    write_detected_take(
        lframe_cst,
        names,
        scene.lframe.rate_hz,
        scene.lframe.frame_count,
        [lf.records],
        list(scene.lframe.labels),
    )
    per_camera = np.bincount(detected.records["camera"], minlength=len(names))
    print(
        f"\nsynth-wand scene: truth recovered to {scene.truth_residual_px:.1e} px, "
        f"{scene.untriangulated} (frame, marker) seen by < 2 cameras; wand take {FRAMES} frames x "
        f"{len(names)} cameras: {detected.matched}/{detected.drawn} markers detected alone, {detected.crowded} "
        f"in crowded blobs, {detected.unmatched} unmatched blobs, centroid RMS vs truth {detected.rms_px:.4f} px (per axis "
        f"{detected.rms_px / np.sqrt(2):.4f}); detections per camera {per_camera.min()}–{per_camera.max()}; "
        f"L-frame {lf.matched}/{lf.drawn}"
    )
    return WandCase(folder, scene, detected, wand_cst, lframe_cst)


def _perturbed(rig: Rig, rng: np.random.Generator, rot_rad: float, shift_m: float) -> Rig:
    cams = []
    for cam in rig.cameras:
        d_r, _ = cv2.Rodrigues(rng.normal(0.0, rot_rad, 3))
        r = d_r @ cam.world_from_camera_rotation
        cams.append(
            replace(
                cam,
                rotation_xyzw=tuple(float(v) for v in matrix_to_quaternion_xyzw(r)),
                translation_m=tuple(float(v) for v in cam.center_m + rng.normal(0.0, shift_m, 3)),
            )
        )
    return Rig(tuple(cams))


def _rms(v: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.asarray(v) ** 2)))


def test_rendered_wand_is_the_rust_scene_and_is_detected(wand_case: WandCase) -> None:
    """The truth taken from synth-wand reprojects exactly; nearly every marker is detected, < 0.1 px."""
    d = wand_case.detected
    assert wand_case.scene.truth_residual_px < 1e-6
    assert d.matched + d.crowded >= 0.97 * d.drawn, f"{d.matched} of {d.drawn} wand markers detected"
    assert d.rms_px <= 0.1, f"centroid RMS {d.rms_px:.4f} px"


def test_capture_solver_calibrates_from_detected_centroids(
    wand_case: WandCase, solver: CaptureSolver
) -> None:
    """`calibrate` on the detected wand and L-frame takes, against the true rig.

    Targets (issue 6): rotation ≤ 50 µrad and centre ≤ 0.2 mm RMS over cameras after the best
    rigid alignment (as capture-solver's own truth comparison), wand length ≤ 0.1 mm,
    reprojection RMS ≤ 1.1 × σ, σ the detector's per-axis error on isolated markers; the
    reprojection error is also recomputed independently (rigid wand refitted per frame with the
    calibrated rig). The figures as calibrated (the L-frame's world) are printed too.
    """
    out = wand_case.folder / "calibrated"
    out.mkdir(exist_ok=True)
    stdout, report = run_calibrate(
        solver,
        wand_case.wand_cst,
        wand_case.folder / "synth" / "wand.json",
        wand_case.folder / "synth" / "intrinsics.json",
        out,
        lframe_take=wand_case.lframe_cst,
        truth=wand_case.folder / "synth" / "rig.json",
        sigma_px=wand_case.sigma_px,
    )
    print("\n" + stdout.rstrip())
    ours = load_rig(out / "rig.json")
    cmp = compare_rigs(ours, wand_case.true_rig)
    sigma = wand_case.sigma_px
    fit = fit_wand(ours, tracks_from_records(wand_case.detected.records), np.array(WAND_MARKERS_M))
    print(
        f"capture-solver calibrate: verdict {report['verdict']}, reported reprojection RMS "
        f"{report['reprojection_rms_px']:.4f} px (σ {sigma:.4f} px, ratio {report['reprojection_rms_px'] / sigma:.3f}); "
        f"rigid wand refitted in Python with this rig on the labelled isolated detections: "
        f"{fit.reprojection_rms_px:.4f} px; wand length error {report['wand_length_error_mm']:+.4f} mm; solver "
        f"{report['solver']['termination']} in {report['seconds']:.2f} s\n  vs truth: {cmp.summary()}"
    )
    assert report["verdict"] == "ok", f"verdict {report['verdict']}: {report['reasons']}"
    problems = []
    if _rms(cmp.rigid_rotation_urad) > ROTATION_URAD:
        problems.append(f"rotation RMS {_rms(cmp.rigid_rotation_urad):.1f} µrad")
    if _rms(cmp.rigid_centre_mm) > CENTRE_MM:
        problems.append(f"centre RMS {_rms(cmp.rigid_centre_mm):.3f} mm")
    if abs(report["wand_length_error_mm"]) > WAND_LENGTH_MM:
        problems.append(f"wand length error {report['wand_length_error_mm']:+.4f} mm")
    if report["reprojection_rms_px"] > REPROJECTION_FACTOR * sigma:
        problems.append(f"reprojection {report['reprojection_rms_px']:.4f} px > 1.1 × {sigma:.4f}")
    if fit.reprojection_rms_px > REPROJECTION_FACTOR * sigma:
        problems.append(f"refitted reprojection {fit.reprojection_rms_px:.4f} px > 1.1 × {sigma:.4f}")
    assert not problems, "; ".join(problems)


def test_pycolmap_cross_check_of_our_calibration(wand_case: WandCase, solver: CaptureSolver) -> None:
    """pycolmap on the same correspondences: points-only BA with our rig (our reprojection
    error), and full BA from our rig (COLMAP's rig and error); both rigs against the truth.

    Targets for COLMAP's rig (similarity-aligned, it has no wand length): rotation ≤ 50 µrad,
    centre ≤ 0.2 mm RMS, reprojection ≤ 1.1 × σ; and ours within that of COLMAP's.
    """
    out = wand_case.folder / "calibrated"
    if not (out / "rig.json").is_file():
        out.mkdir(exist_ok=True)
        run_calibrate(
            solver,
            wand_case.wand_cst,
            wand_case.folder / "synth" / "wand.json",
            wand_case.folder / "synth" / "intrinsics.json",
            out,
            lframe_take=wand_case.lframe_cst,
            sigma_px=wand_case.sigma_px,
        )
    ours = load_rig(out / "rig.json")
    tracks = tracks_from_records(wand_case.detected.records)
    fixed = bundle_adjust(ours, tracks, fixed_poses=True)
    free = bundle_adjust(ours, tracks)
    sigma = wand_case.sigma_px
    cmp_ours = compare_rigs(ours, wand_case.true_rig)
    cmp_colmap = compare_rigs(free.rig, wand_case.true_rig)
    cmp_between = compare_rigs(free.rig, ours)
    print(
        f"\npycolmap: {len(tracks.point_keys)} points, {len(tracks.obs_px)} observations (σ per axis {sigma:.4f} px)\n"
        f"  our rig, points only: reprojection RMS {fixed.reprojection_rms_px:.4f} px\n"
        f"  COLMAP BA from our rig: {free.termination}, {free.seconds:.2f} s, reprojection RMS "
        f"{free.reprojection_rms_px:.4f} px\n"
        f"  ours vs truth:   {cmp_ours.summary()}\n"
        f"  COLMAP vs truth: {cmp_colmap.summary()}\n"
        f"  COLMAP vs ours:  {cmp_between.summary()}"
    )
    assert "CONVERGENCE" in free.termination, free.termination
    assert free.reprojection_rms_px <= REPROJECTION_FACTOR * sigma
    assert _rms(cmp_colmap.aligned_rotation_urad) <= ROTATION_URAD
    assert _rms(cmp_colmap.aligned_centre_mm) <= CENTRE_MM
    assert fixed.reprojection_rms_px <= REPROJECTION_FACTOR * sigma, "our rig reprojects worse than 1.1 σ"


def test_pycolmap_bundle_adjustment_from_a_perturbed_rig(wand_case: WandCase) -> None:
    """pycolmap BA alone, from the true rig perturbed by 2 mrad and 10 mm: same targets."""
    tracks = tracks_from_records(wand_case.detected.records)
    start = _perturbed(wand_case.true_rig, np.random.default_rng(SEED), 2e-3, 0.01)
    result = bundle_adjust(start, tracks)
    cmp = compare_rigs(result.rig, wand_case.true_rig)
    print(
        f"pycolmap BA from a perturbed rig: {result.termination}, {result.seconds:.2f} s; reprojection RMS "
        f"{result.initial_rms_px:.3f} -> {result.reprojection_rms_px:.4f} px; {cmp.summary()}"
    )
    assert "CONVERGENCE" in result.termination, result.termination
    assert result.reprojection_rms_px <= REPROJECTION_FACTOR * wand_case.sigma_px
    assert _rms(cmp.aligned_rotation_urad) <= ROTATION_URAD
    assert _rms(cmp.aligned_centre_mm) <= CENTRE_MM


def test_true_rig_reprojects_and_measures_the_wand(wand_case: WandCase) -> None:
    """With the true rig: points-only BA reprojects at σ; the wand's 500 mm is right to < 0.05 mm."""
    tracks = tracks_from_records(wand_case.detected.records)
    result = bundle_adjust(wand_case.true_rig, tracks, fixed_poses=True)
    cmp = compare_rigs(result.rig, wand_case.true_rig)
    assert cmp.rotation_urad.max() < 1e-3 and cmp.centre_mm.max() < 1e-9, "fixed poses moved"
    points = triangulate(wand_case.true_rig, tracks)
    by_key = {(int(f), int(m)): p for (f, m), p in zip(tracks.point_keys, points, strict=True)}
    lengths = [
        np.linalg.norm(by_key[(f, 2)] - by_key[(f, 0)])
        for f in range(FRAMES)
        if (f, 0) in by_key and (f, 2) in by_key
    ]
    err_mm = (np.array(lengths) - 0.5) * 1e3
    print(
        f"true rig: reprojection RMS {result.reprojection_rms_px:.4f} px (σ {wand_case.sigma_px:.4f}); wand "
        f"length over {len(err_mm)} frames mean {err_mm.mean():+.4f} mm, RMS {_rms(err_mm):.4f} mm"
    )
    assert result.reprojection_rms_px <= REPROJECTION_FACTOR * wand_case.sigma_px
    assert abs(err_mm.mean()) <= 0.05 and _rms(err_mm) <= 0.5


def test_compare_rigs_sees_through_a_similarity(wand_case: WandCase) -> None:
    """A rig moved, turned and scaled as a whole has zero aligned error and its scale back."""
    truth = wand_case.true_rig
    r, _ = cv2.Rodrigues(np.array([0.1, -0.2, 0.3]))
    t, s = np.array([0.5, -1.0, 2.0]), 1.37
    moved = Rig(
        tuple(
            replace(
                c,
                rotation_xyzw=tuple(
                    float(v) for v in matrix_to_quaternion_xyzw(r @ c.world_from_camera_rotation)
                ),
                translation_m=tuple(float(v) for v in s * r @ c.center_m + t),
            )
            for c in truth.cameras
        )
    )
    cmp = compare_rigs(moved, truth)
    assert cmp.aligned_rotation_urad.max() < 1e-3 and cmp.aligned_centre_mm.max() < 1e-6
    assert abs(cmp.scale - 1.0 / s) < 1e-12
    assert cmp.rotation_urad.min() > 1e4, "raw errors must see the motion"
    same = compare_rigs(truth, truth)
    assert same.rotation_urad.max() < 1e-3 and same.centre_mm.max() == 0.0


REFLECTION_FRAMES = 300
HEAVY_CLUTTER_FRAMES = 150


def _reflections(wand_case: WandCase, per_camera: int, cameras: int, seed: int) -> list:
    rng = np.random.default_rng(seed)
    clutter = []
    for c, cam in enumerate(wand_case.true_rig.cameras):
        width, height = cam.image_size_px
        k = per_camera if c < cameras else 0
        centres = rng.uniform((20.0, 20.0), (width - 20.0, height - 20.0), (k, 2))
        clutter.append((centres, rng.uniform(2.0, 5.0, k)))
    return clutter


def _calibrate_with_reflections(
    wand_case: WandCase, solver: CaptureSolver, name: str, clutter: list, frames: int
):
    detected = detect_synth_take(
        wand_case.scene.wave, SensorModel(), SEED + 2, frames=range(frames), clutter=clutter
    )
    names = [c.name for c in wand_case.true_rig.cameras]
    take = wand_case.folder / f"wand-{name}.cst"
    write_detected_take(take, names, wand_case.scene.wave.rate_hz, frames, [detected.records])
    out = wand_case.folder / f"calibrated-{name}"
    out.mkdir(exist_ok=True)
    sigma = detected.rms_px / np.sqrt(2.0)
    _, report = run_calibrate(
        solver,
        take,
        wand_case.folder / "synth" / "wand.json",
        wand_case.folder / "synth" / "intrinsics.json",
        out,
        lframe_take=wand_case.lframe_cst,
        sigma_px=sigma,
        allow_failed=True,
    )
    cmp = compare_rigs(load_rig(out / "rig.json"), wand_case.true_rig)
    spurious = detected.unmatched / max(len(detected.records), 1)
    failed = [c["name"] for c in report["cameras"] if c["verdict"] == "failed"]
    print(
        f"\n{name}: {len(detected.records)} blobs, {100 * spurious:.1f} % not a wand marker, "
        f"{detected.crowded} crowded; identification {report['identification']}; verdict {report['verdict']}, "
        f"failed cameras {failed}; reprojection {report['reprojection_rms_px']:.4f} px (σ {sigma:.4f}); "
        f"{cmp.summary()}"
    )
    return detected, report, cmp, sigma


def test_calibrate_with_ten_percent_reflections(wand_case: WandCase, solver: CaptureSolver) -> None:
    """300 frames with one static reflection (radius 2–5 px) in 4 of the 12 cameras, ≈ 10 % of all
    blobs (issue 6's robustness level): no camera fails or has a high residual, and the same
    targets. The only warnings allowed are on image coverage, which the 300-frame excerpt of the
    wave lowers."""
    clutter = _reflections(wand_case, per_camera=1, cameras=4, seed=SEED + 7)
    _, report, cmp, sigma = _calibrate_with_reflections(
        wand_case, solver, "reflections-10pc", clutter, REFLECTION_FRAMES
    )
    assert report["verdict"] != "failed", f"verdict failed: {report['reasons']}"
    other = [(c["name"], r) for c in report["cameras"] for r in c["reasons"] if "coverage" not in r]
    assert not other, f"reasons other than coverage: {other}"
    assert _rms(cmp.rigid_rotation_urad) <= ROTATION_URAD
    assert _rms(cmp.rigid_centre_mm) <= CENTRE_MM
    assert report["reprojection_rms_px"] <= REPROJECTION_FACTOR * sigma


def test_calibrate_is_never_silently_wrong_under_heavy_clutter(
    wand_case: WandCase, solver: CaptureSolver
) -> None:
    """150 frames with 8 static reflections in every camera (≈ 70 % of the blobs): whatever the verdict, the
    cameras not reported failed must be right (rotation ≤ 50 µrad, centre ≤ 0.2 mm RMS after
    the rigid alignment of those cameras onto the truth), and a failed verdict must say why."""
    clutter = _reflections(wand_case, per_camera=8, cameras=len(wand_case.true_rig.cameras), seed=SEED + 8)
    _, report, _, _ = _calibrate_with_reflections(
        wand_case, solver, "reflections-heavy", clutter, HEAVY_CLUTTER_FRAMES
    )
    if report["verdict"] == "failed":
        assert report["reasons"], "failed verdict without reasons"
    for cam in report["cameras"]:
        if cam["verdict"] != "ok":
            print(f"  {cam['name']} {cam['verdict']}: {'; '.join(cam['reasons'])}")
    standing = [c["name"] for c in report["cameras"] if c["verdict"] != "failed"]
    assert len(standing) >= 3, f"only {standing} not failed"
    rig = load_rig(wand_case.folder / "calibrated-reflections-heavy" / "rig.json")
    keep = Rig(tuple(rig.camera(n) for n in standing))
    truth = Rig(tuple(wand_case.true_rig.camera(n) for n in standing))
    cmp = compare_rigs(keep, truth)
    print(f"cameras not failed: {len(standing)}; their errors: {cmp.summary()}")
    assert _rms(cmp.rigid_rotation_urad) <= ROTATION_URAD, f"cameras not failed are off: {cmp.summary()}"
    assert _rms(cmp.rigid_centre_mm) <= CENTRE_MM, f"cameras not failed are off: {cmp.summary()}"
