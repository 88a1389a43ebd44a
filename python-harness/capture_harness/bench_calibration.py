"""Speed of wand calibration: `capture-solver calibrate` against pycolmap's bundle adjustment.

The problem is `capture-solver synth-wand`'s default scene (12 cameras, 2000 wand frames,
σ = 0.2 px, L-frame). capture-solver runs its whole calibration (identification, initial
poses, bundle adjustment with the wand constraint, gauge, report); pycolmap runs only a bundle
adjustment (poses and points, no wand constraint) of the same labelled correspondences, from
the true rig perturbed by 2 mrad and 10 mm, single-threaded and with all threads. Wall times
are figures, not tests. Usage, from python-harness:

    python -m capture_harness.bench_calibration [--frames 2000] [--repeat 3]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pycolmap

from .centroids import read_centroids
from .cli import CaptureSolver, default_binary_path
from .colmap_check import bundle_adjust, compare_rigs, tracks_from_records
from .rig import Rig, load_rig, matrix_to_quaternion_xyzw
from .wand import run_calibrate, run_synth_wand


def _perturbed(rig: Rig, seed: int) -> Rig:
    rng = np.random.default_rng(seed)
    cams = []
    for cam in rig.cameras:
        d_r, _ = cv2.Rodrigues(rng.normal(0.0, 2e-3, 3))
        cams.append(
            replace(
                cam,
                rotation_xyzw=tuple(
                    float(v) for v in matrix_to_quaternion_xyzw(d_r @ cam.world_from_camera_rotation)
                ),
                translation_m=tuple(float(v) for v in cam.center_m + rng.normal(0.0, 0.01, 3)),
            )
        )
    return Rig(tuple(cams))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--frames", type=int, default=2000)
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    solver = CaptureSolver(default_binary_path())
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        run_synth_wand(solver, {"frames": args.frames}, folder / "synth")
        s = folder / "synth"
        ours_wall, ours_reported = [], []
        for _ in range(args.repeat):
            t0 = time.perf_counter()
            _, report = run_calibrate(
                solver,
                s / "wand.cst",
                s / "wand.json",
                s / "intrinsics.json",
                folder / "calibrated",
                lframe_take=s / "lframe.cst",
                truth=s / "rig.json",
            )
            ours_wall.append(time.perf_counter() - t0)
            ours_reported.append(float(report["seconds"]))
        truth = load_rig(s / "rig.json")
        ours = compare_rigs(load_rig(folder / "calibrated" / "rig.json"), truth)
        header, records = read_centroids(s / "wand.cst")
        wand_labels = sum(1 for name in header["labels"] if name.startswith("wand_"))
        tracks = tracks_from_records(records[records["label"] < wand_labels])
        start = _perturbed(truth, 1)
        colmap = {}
        for threads in (1, -1):
            times = []
            for _ in range(args.repeat):
                result = bundle_adjust(start, tracks, threads=threads)
                times.append(result.seconds)
            colmap[threads] = (min(times), result)
        figures = {
            "problem": f"{len(truth.cameras)} cameras, {args.frames} frames, {len(tracks.obs_px)} observations",
            "capture_solver_calibrate_wall_s": min(ours_wall),
            "capture_solver_calibrate_reported_s": min(ours_reported),
            "capture_solver_reprojection_rms_px": report["reprojection_rms_px"],
            "capture_solver_vs_truth": ours.summary(),
            "pycolmap_ba_1_thread_s": colmap[1][0],
            "pycolmap_ba_all_threads_s": colmap[-1][0],
            "pycolmap_reprojection_rms_px": colmap[-1][1].reprojection_rms_px,
            "pycolmap_termination": colmap[-1][1].termination,
            "pycolmap_vs_truth": compare_rigs(colmap[-1][1].rig, truth).summary(),
            "pycolmap_version": pycolmap.__version__,
        }
        print(json.dumps(figures, indent=2, ensure_ascii=False))


if __name__ == "__main__":
    main()
