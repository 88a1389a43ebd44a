"""Labelled triangulation speed: capture-solver next to a vectorised numpy DLT, with accuracy.

Run ``python -m capture_harness.bench_triangulation [--cameras 8 12 16 32] [--frames 480] [--json]``.

For each camera count, the bench synthesises a take with ``capture-solver synth``. The scene
config is the one that ``capture-solver bench`` builds in memory: defaults, seed 1, 120 Hz,
``frames / 120`` seconds. On that take it measures:

* numpy DLT (:mod:`capture_harness.dlt`): undistortion and batched SVD, on records already
  in memory. Three variants are timed: the whole take batched with points grouped by view
  count, the whole take batched with zero padding, and a loop over frames with one batch per
  frame. Each is the best of ``--repeats`` runs, timed with ``time.perf_counter``, on one
  thread.
* ours, the core: ``capture-solver bench --json --stage reconstruct_labelled --cameras N``,
  field ``us_per_frame_1_thread``. This is the full labelled reconstruction (undistortion,
  DLT, Gauss–Newton refinement, outlier gate, covariance) on the same scene in memory, with a
  one-thread rayon pool, best of ``--repeats``.
* ours, end to end: the wall time of ``capture-solver reconstruct --mode labelled --points-csv``
  with ``RAYON_NUM_THREADS=1``, best of ``--repeats``. It includes the process start, reading
  ``rig.json`` and ``centroids.cst`` and writing ``points.c3d`` and ``points.csv``.

Accuracy is the RMS 3D error in mm against ``truth_markers.npy``, taken over the
``(frame, label)`` samples that both the numpy DLT and ``reconstruct`` returned, so that the
speed ratio can be read next to what each method gives.

OpenBLAS, OpenMP and MKL are limited to one thread by environment variables set before numpy
is imported. Importing ``capture_harness`` already imports numpy, so when the module runs as a
script without those variables it restarts itself with them set. OpenCV is limited with
``cv2.setNumThreads(1)``.
"""

from __future__ import annotations

import os
import sys

THREAD_ENV_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")

if __name__ == "__main__" and any(os.environ.get(v) != "1" for v in THREAD_ENV_VARS):
    # numpy is already loaded by the package's __init__, and BLAS reads these variables only
    # when it loads, so start again with them set
    _env = {**os.environ, **{v: "1" for v in THREAD_ENV_VARS}}
    _argv = [sys.executable, "-m", "capture_harness.bench_triangulation", *sys.argv[1:]]
    os.execve(sys.executable, _argv, _env)

import argparse  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import subprocess  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from .centroids import FLAG_LABEL, read_centroids  # noqa: E402
from .cli import CaptureSolver, default_binary_path, read_points_csv  # noqa: E402
from .dlt import rms_error_mm, triangulate_labelled, triangulate_labelled_per_frame  # noqa: E402
from .rig import load_rig  # noqa: E402

SCHEMA = "capture-harness/bench-triangulation/v1"
RATE_HZ = 120.0
#: ``capture-solver bench`` measures this many frames (``FRAMES`` in ``cli/bench.rs``).
RUST_BENCH_FRAMES = 480

NOTE = (
    "The machine is shared and noisy: every figure is the best of `repeats` runs, yet the same figure "
    "has varied by up to 1.8x between runs minutes apart, so read ratios as rough factors. numpy DLT times cover undistortion and the "
    "DLT solve on centroids already in memory, with no refinement and no outlier rejection. 'ours "
    "(bench)' is capture-solver's full labelled reconstruction on the same scene in memory, with one "
    "thread. 'ours (CLI end to end)' is `capture-solver reconstruct --mode labelled --points-csv` "
    "with RAYON_NUM_THREADS=1, including process start, file reading and writing points.c3d and "
    "points.csv. Ratios are "
    "ours/numpy in frames per second, so more than 1 means ours is faster. They use the fastest "
    "numpy variant; 'ratio_ours_bench_over_numpy_per_frame' compares with numpy streamed one frame at a "
    "time, as ours is."
)


def scene_config(cameras: int, frames: int) -> dict:
    """The scene that ``capture-solver bench`` generates for ``cameras`` (all other fields default)."""
    return {"seed": 1, "duration_secs": frames / RATE_HZ, "rate_hz": RATE_HZ, "rig": {"cameras": cameras}}


def best_time(fn, repeats: int) -> tuple[float, object]:
    """Smallest wall time of ``repeats`` calls of ``fn()``, and the last result."""
    best, out = float("inf"), None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def rust_bench(solver: CaptureSolver, cameras: int, repeats: int) -> dict | None:
    """The ``reconstruct_labelled`` figure of ``capture-solver bench`` for ``cameras``, or None."""
    out = solver.run(
        "bench",
        "--json",
        "--stage",
        "reconstruct_labelled",
        "--cameras",
        str(cameras),
        "--repeats",
        str(repeats),
    )
    figures = [
        f
        for f in json.loads(out).get("figures", [])
        if f.get("stage") == "reconstruct_labelled" and f.get("cameras") == cameras
    ]
    return figures[0] if figures else None


def time_cli_reconstruct(solver: CaptureSolver, take: Path, out_dir: Path, repeats: int) -> float:
    """Best wall time of ``capture-solver reconstruct --mode labelled --points-csv`` on one thread.

    The points are left in ``out_dir/points.c3d`` and ``out_dir/points.csv``.
    """
    argv = [
        str(solver.binary),
        "reconstruct",
        "--rig",
        str(take / "rig.json"),
        "--centroids",
        str(take / "centroids.cst"),
        "--out",
        str(out_dir),
        "--mode",
        "labelled",
        "--points-csv",
    ]
    env = {**os.environ, "RAYON_NUM_THREADS": "1"}
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        done = subprocess.run(argv, capture_output=True, text=True, env=env, check=False)
        elapsed = time.perf_counter() - t0
        if done.returncode != 0:
            raise RuntimeError(f"`{' '.join(argv)}` exited {done.returncode}:\n{done.stderr}")
        best = min(best, elapsed)
    return best


def _keys(frame: np.ndarray, label: np.ndarray, n_labels: int) -> np.ndarray:
    return np.asarray(frame, dtype=np.int64) * n_labels + np.asarray(label, dtype=np.int64)


def common_samples(a_frame, a_label, b_frame, b_label, n_labels: int) -> tuple[np.ndarray, np.ndarray]:
    """Indices into a and b of the ``(frame, label)`` samples both have."""
    _, ia, ib = np.intersect1d(
        _keys(a_frame, a_label, n_labels),
        _keys(b_frame, b_label, n_labels),
        assume_unique=True,
        return_indices=True,
    )
    return ia, ib


def _fps(frames: int, seconds: float | None) -> float | None:
    return frames / seconds if seconds else None


def _round(x: float | None, digits: int = 4) -> float | None:
    return None if x is None else float(f"{x:.{digits}g}")


def bench_one(solver: CaptureSolver, cameras: int, frames: int, repeats: int, workdir: Path) -> dict:
    """Every figure for one camera count."""
    take = workdir / f"take_{cameras}cams"
    take.mkdir(parents=True, exist_ok=True)
    config_path = take / "scene.json"
    config_path.write_text(json.dumps(scene_config(cameras, frames)) + "\n", encoding="utf-8")
    solver.synth(config_path, take)

    rig = load_rig(take / "rig.json")
    header, records = read_centroids(take / "centroids.cst")
    truth = np.load(take / "truth_markers.npy")
    sigma_px = json.loads((take / "truth.json").read_text(encoding="utf-8")).get("centroid_sigma_px")
    n_frames = int(header.get("frame_count", truth.shape[0]))
    n_labels = len(header["labels"])

    variants = {
        "take_grouped_by_views": lambda: triangulate_labelled(rig, header, records, pad=False),
        "take_zero_padded": lambda: triangulate_labelled(rig, header, records, pad=True),
        "per_frame_zero_padded": lambda: triangulate_labelled_per_frame(rig, header, records, pad=True),
    }
    numpy_fps, numpy_points = {}, None
    for name, fn in variants.items():
        seconds, pts = best_time(fn, repeats)
        numpy_fps[name] = _fps(n_frames, seconds)
        if numpy_points is None:
            numpy_points = pts
    best_variant = max(numpy_fps, key=numpy_fps.get)
    fps_numpy = numpy_fps[best_variant]

    figure = rust_bench(solver, cameras, repeats)
    fps_bench = 1e6 / figure["us_per_frame_1_thread"] if figure else None

    rec_dir = workdir / f"reconstruct_{cameras}cams"
    cli_seconds = time_cli_reconstruct(solver, take, rec_dir, repeats)
    fps_cli = _fps(n_frames, cli_seconds)
    ours = read_points_csv(rec_dir / "points.csv", header["labels"])

    labelled = ours.label >= 0
    ia, ib = common_samples(
        numpy_points.frame, numpy_points.label, ours.frame[labelled], ours.label[labelled], n_labels
    )
    ours_xyz = ours.xyz_m[labelled][ib]
    rms_numpy = rms_error_mm(numpy_points.frame[ia], numpy_points.label[ia], numpy_points.xyz_m[ia], truth)
    rms_ours = rms_error_mm(numpy_points.frame[ia], numpy_points.label[ia], ours_xyz, truth)

    notes = []
    if figure is None:
        notes.append(f"`capture-solver bench` has no reconstruct_labelled figure for {cameras} cameras")
    elif figure.get("frames") != n_frames:
        notes.append(
            f"`capture-solver bench` measured {figure.get('frames')} frames, this take has {n_frames}: "
            "the bench figure is from a different (longer or shorter) take of the same scene"
        )
    if figure is not None and abs(figure.get("points_per_frame", 0.0) - len(ours) / n_frames) > 1e-9:
        notes.append(
            f"points per frame differ: bench {figure.get('points_per_frame')}, reconstruct CLI "
            f"{len(ours) / n_frames} (is the bench scene not the synthesised take?)"
        )

    return {
        "cameras": cameras,
        "frames": n_frames,
        "markers": n_labels,
        "labelled_centroids": int(np.count_nonzero(records["flags"] & FLAG_LABEL)),
        "numpy_dlt": {
            "frames_per_s": _round(fps_numpy),
            "fastest_variant": best_variant,
            "frames_per_s_by_variant": {k: _round(v) for k, v in numpy_fps.items()},
            "points": len(numpy_points),
        },
        "ours_bench_1_thread": {
            "frames_per_s": _round(fps_bench),
            "us_per_frame": _round(figure["us_per_frame_1_thread"]) if figure else None,
            "frames_measured": figure.get("frames") if figure else None,
            "points_per_frame": figure.get("points_per_frame") if figure else None,
        },
        "ours_cli_end_to_end_1_thread": {
            "frames_per_s": _round(fps_cli),
            "seconds": _round(cli_seconds),
            "includes": "process start, reading rig.json and centroids.cst, "
            "writing points.c3d and points.csv",
            "points": len(ours),
        },
        "ratio_ours_bench_over_numpy": _round(fps_bench / fps_numpy) if fps_bench else None,
        "ratio_ours_cli_over_numpy": _round(fps_cli / fps_numpy),
        "ratio_ours_bench_over_numpy_per_frame": _round(fps_bench / numpy_fps["per_frame_zero_padded"])
        if fps_bench
        else None,
        "accuracy": {
            "samples": int(ia.size),
            "numpy_dlt_rms_mm": _round(rms_numpy),
            "ours_rms_mm": _round(rms_ours),
            "ours_over_numpy_rms": _round(rms_ours / rms_numpy),
            "centroid_sigma_px": sigma_px,
        },
        "notes": notes,
    }


def machine_info() -> dict:
    """Where the figures were taken."""
    cpu = platform.processor() or ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        load = Path("/proc/loadavg").read_text().split()[:3]
    except OSError:
        load = None
    return {
        "cpu": cpu,
        "logical_cpus": os.cpu_count(),
        "loadavg_at_start": load,
        "python": platform.python_version(),
        "numpy": np.__version__,
        "opencv": cv2.__version__,
        "shared_and_noisy": True,
    }


def run(
    cameras: list[int], frames: int, repeats: int, binary: Path | None = None, keep: Path | None = None
) -> dict:
    """Run the whole bench and return the report."""
    cv2.setNumThreads(1)
    solver = CaptureSolver(binary or default_binary_path())
    threads = {v: os.environ.get(v) for v in THREAD_ENV_VARS}
    report = {
        "schema": SCHEMA,
        "note": NOTE,
        "single_thread": {
            "numpy": "OPENBLAS_NUM_THREADS=OMP_NUM_THREADS=MKL_NUM_THREADS=1 set before numpy is imported"
            if all(v == "1" for v in threads.values())
            else f"NOT single-threaded: {threads}",
            "opencv": "cv2.setNumThreads(1)",
            "ours_bench": "one-thread rayon pool (us_per_frame_1_thread)",
            "ours_cli": "RAYON_NUM_THREADS=1",
        },
        "repeats": repeats,
        "binary": str(solver.binary),
        "machine": machine_info(),
        "results": [],
    }
    with tempfile.TemporaryDirectory(prefix="bench_triangulation_") as tmp:
        workdir = Path(keep) if keep else Path(tmp)
        for n in cameras:
            report["results"].append(bench_one(solver, n, frames, repeats, workdir))
    try:
        report["machine"]["loadavg_at_end"] = Path("/proc/loadavg").read_text().split()[:3]
    except OSError:
        pass
    return report


def print_table(report: dict) -> None:
    """A human-readable summary of ``report``."""
    print(report["note"])
    threads = report["single_thread"]
    print(f"single thread: {threads['numpy']}; {threads['ours_cli']} for the CLI")
    head = (
        f"{'cams':>4} {'numpy f/s':>10} {'ours f/s':>10} {'ratio':>6} {'CLI f/s':>9} {'ratio':>6} "
        f"{'numpy mm':>9} {'ours mm':>8} {'samples':>8}"
    )
    print(head)
    for r in report["results"]:
        a = r["accuracy"]
        ob = r["ours_bench_1_thread"]["frames_per_s"]
        rb = r["ratio_ours_bench_over_numpy"]
        print(
            f"{r['cameras']:>4} {r['numpy_dlt']['frames_per_s']:>10.0f} "
            f"{(ob or float('nan')):>10.0f} {(rb or float('nan')):>6.2f} "
            f"{r['ours_cli_end_to_end_1_thread']['frames_per_s']:>9.0f} "
            f"{r['ratio_ours_cli_over_numpy']:>6.2f} "
            f"{a['numpy_dlt_rms_mm']:>9.4f} {a['ours_rms_mm']:>8.4f} {a['samples']:>8}"
        )
        for note in r["notes"]:
            print(f"     note: {note}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--cameras", type=int, nargs="+", default=[8, 12, 16, 32], help="camera counts")
    parser.add_argument(
        "--frames",
        type=int,
        default=RUST_BENCH_FRAMES,
        help=f"frames per take (capture-solver bench always measures {RUST_BENCH_FRAMES})",
    )
    parser.add_argument("--repeats", type=int, default=3, help="runs per figure, the best is kept")
    parser.add_argument("--json", action="store_true", help="print JSON instead of a table")
    parser.add_argument(
        "--binary", type=Path, default=None, help="capture-solver binary (default: as the tests)"
    )
    parser.add_argument("--keep", type=Path, default=None, help="write the takes here and keep them")
    args = parser.parse_args(argv)
    report = run(args.cameras, args.frames, max(1, args.repeats), args.binary, args.keep)
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        print_table(report)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
