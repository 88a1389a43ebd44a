"""Python `triangulate` per point against the Rust bench's labelled reconstruction per point,
measured in the same run, one thread each; prints JSON.

    python capture-solver-py/benches/bench_triangulate.py [--binary target/release/capture-solver]

The points are the default scene's (12 cameras, 39 markers, σ = 0.2 px, its occlusion,
dropouts and ghosts), repeated to 100 000; `capture-solver bench --stage
reconstruct_labelled --cameras 12` reconstructs the same kind of scene. Each figure is the
best of --repeats, the two alternating so that both see the same load on a shared machine.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

import capture_solver as cs

POINTS = 100_000
SLICE = 10_000


def labelled_rows(rig: cs.Rig, centroids: Path) -> tuple[np.ndarray, np.ndarray]:
    header, rec = cs.read_centroids(centroids)
    rec = rec[(rec["flags"] & 2) != 0]
    cams = np.array([rig.names.index(c) for c in header["cameras"]])
    keys = rec["frame"].astype(np.int64) * 65536 + rec["label"]
    _, row = np.unique(keys, return_inverse=True)
    n = row.max() + 1
    pixels = np.full((n, len(rig), 2), np.nan)
    cameras = np.full((n, len(rig)), -1, dtype=np.int64)
    rc = cams[rec["camera"]]
    pixels[row, rc, 0], pixels[row, rc, 1] = rec["x_px"], rec["y_px"]
    cameras[row, rc] = rc
    return pixels, cameras


def rust_us_per_point(binary: str) -> float:
    out = subprocess.run(
        [binary, "bench", "--json", "--stage", "reconstruct_labelled", "--cameras", "12", "--repeats", "5"],
        capture_output=True, text=True, check=True,
    ).stdout
    fig = json.loads(out)["figures"][0]
    return fig["us_per_frame_1_thread"] / fig["points_per_frame"]


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--binary", default=str(Path(__file__).resolve().parents[2] / "target/release/capture-solver"))
    p.add_argument("--repeats", type=int, default=5)
    a = p.parse_args()
    with tempfile.TemporaryDirectory() as d:
        scene = Path(d)
        (scene / "scene.json").write_text("{}")
        subprocess.run([a.binary, "synth", "--config", scene / "scene.json", "--out", scene], check=True,
                       capture_output=True)
        rig = cs.Rig.load(scene / "rig.json")
        pixels, cameras = labelled_rows(rig, scene / "centroids.cst")
    reps = -(-POINTS // len(pixels))
    pixels = np.ascontiguousarray(np.tile(pixels, (reps, 1, 1))[:POINTS])
    cameras = np.ascontiguousarray(np.tile(cameras, (reps, 1))[:POINTS])
    # The Rust bench keeps the best of short runs (480 frames, about 10 ms); the Python figure
    # is likewise the best over slices of SLICE points (about as long), and the whole
    # 100 000-point call is reported beside it.
    py_best, py_whole, rust = float("inf"), float("inf"), []
    for _ in range(a.repeats):
        t = time.perf_counter()
        points, _ = cs.triangulate(rig, pixels, cameras, sigma_px=0.2, threads=1)
        py_whole = min(py_whole, time.perf_counter() - t)
        for k in range(0, POINTS, SLICE):
            p, c = pixels[k : k + SLICE], cameras[k : k + SLICE]
            t = time.perf_counter()
            cs.triangulate(rig, p, c, sigma_px=0.2, threads=1)
            py_best = min(py_best, (time.perf_counter() - t) / len(p))
        rust.append(rust_us_per_point(a.binary))
    py_us = py_best * 1e6
    rust_us = min(rust)
    print(json.dumps({
        "points": POINTS,
        "views_per_point": float((cameras >= 0).sum(axis=1).mean()),
        "triangulated": int(np.isfinite(points[:, 0]).sum()),
        "python_us_per_point_1_thread": py_us,
        "python_us_per_point_1_thread_whole_call": py_whole / POINTS * 1e6,
        "rust_bench_us_per_point_1_thread": rust_us,
        "ratio_python_to_rust": py_us / rust_us,
        "load_average": os.getloadavg()[0],
    }, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
