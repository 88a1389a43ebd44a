"""The package against the CLI: same numbers, same files, same error messages."""

from __future__ import annotations

import csv
import threading
import time
from pathlib import Path

import numpy as np
import pytest

import capture_solver as cs

from conftest import Cli


def _labelled_observations(rig: cs.Rig, centroids: Path):
    """Every (frame, label) of a labelled centroid take as rows of (n, cameras, 2) pixels
    and (n, cameras) camera indices (-1: not seen), in frame then label order."""
    header, rec = cs.read_centroids(centroids)
    rec = rec[(rec["flags"] & 2) != 0]
    cams = np.array([rig.names.index(c) for c in header["cameras"]])
    keys = rec["frame"].astype(np.int64) * 65536 + rec["label"]
    uniq, row = np.unique(keys, return_inverse=True)
    n, v = len(uniq), len(rig)
    pixels = np.full((n, v, 2), np.nan)
    cameras = np.full((n, v), -1, dtype=np.int64)
    rc = cams[rec["camera"]]
    pixels[row, rc, 0] = rec["x_px"]
    pixels[row, rc, 1] = rec["y_px"]
    cameras[row, rc] = rc
    return uniq // 65536, uniq % 65536, header["labels"], pixels, cameras


def _read_points_csv(path: Path) -> dict[tuple[int, str], np.ndarray]:
    with path.open() as f:
        return {
            (int(r["frame"]), r["label"]): np.array([float(r["x_m"]), float(r["y_m"]), float(r["z_m"])])
            for r in csv.DictReader(f)
        }


def test_triangulate_is_bit_identical_to_the_cli_on_the_default_scene(
    cli: Cli, default_scene: Path, tmp_path: Path
) -> None:
    rig_path, centroids = default_scene / "rig.json", default_scene / "centroids.cst"
    cli.run("reconstruct", "--rig", rig_path, "--centroids", centroids, "--mode", "labelled",
            "--sigma-px", "0.2", "--points-csv", "--out", tmp_path)
    theirs = _read_points_csv(tmp_path / "points.csv")
    rig = cs.Rig.load(rig_path)
    frames, labels, names, pixels, cameras = _labelled_observations(rig, centroids)
    # The CLI starts Gauss–Newton from each label's constant-velocity prediction out of its
    # own previous two points (the last one alone after a gap of one frame), within chunks
    # of 64 frames reconstructed independently; give the same starts.
    start = np.full((len(frames), 3), np.nan)
    for i, (f, l) in enumerate(zip(frames, labels)):
        chunk_first = f - f % 64
        p1 = theirs.get((f - 1, names[l])) if f - 1 >= chunk_first else None
        p2 = theirs.get((f - 2, names[l])) if f - 2 >= chunk_first else None
        if p1 is not None:
            start[i] = 2.0 * p1 - p2 if p2 is not None else p1
    points, cov = cs.triangulate(rig, pixels, cameras, sigma_px=0.2, start=start)
    ok = ~np.isnan(points[:, 0])
    assert ok.sum() == len(theirs) > 40_000
    ours = {(int(f), names[l]): p for f, l, p in zip(frames[ok], labels[ok], points[ok])}
    assert ours.keys() == theirs.keys()
    mismatched = [k for k in theirs if not np.array_equal(ours[k], theirs[k])]
    assert not mismatched, f"{len(mismatched)} points differ, e.g. {mismatched[:3]}"
    assert np.all(np.linalg.eigvalsh(cov[ok]) > 0)


def test_triangulate_recovers_projected_points_and_marks_failures() -> None:
    rig = cs.Rig.load(Path(__file__).resolve().parents[2] / "datasets-synthetic/small-walk/rig.json")
    rng = np.random.default_rng(3)
    truth = rng.uniform([-1, -1, 0.2], [1, 1, 1.8], size=(500, 3))
    px = rig.project(truth).transpose(1, 0, 2)
    cams = np.arange(len(rig))
    points, cov, res = cs.triangulate(rig, px, cams, with_residuals=True)
    assert np.abs(points - truth).max() < 1e-6
    assert np.nanmax(res) < 1e-3
    one_view = np.where(np.arange(len(rig)) == 0, 0, -1)
    p1, c1 = cs.triangulate(rig, px[:5], one_view)
    assert np.isnan(p1).all() and np.isnan(c1).all()
    # Same answer in any thread count; a strided input is read as well as a contiguous one.
    p2, _ = cs.triangulate(rig, np.asfortranarray(px), cams, threads=1)
    assert np.array_equal(points, p2)


def test_crlb_matches_the_covariance_of_noise_free_views() -> None:
    rig = cs.Rig.load(Path(__file__).resolve().parents[2] / "datasets-synthetic/small-walk/rig.json")
    truth = np.array([[0.1, -0.2, 1.0], [0.5, 0.3, 1.5]])
    px = rig.project(truth).transpose(1, 0, 2)
    _, cov = cs.triangulate(rig, px, np.arange(len(rig)), sigma_px=0.5)
    bound = cs.crlb(rig, truth, np.arange(len(rig)), sigma_px=0.5)
    np.testing.assert_allclose(bound, np.trace(cov, axis1=1, axis2=2), rtol=1e-6)


def test_rig_round_trips_through_json_pose2sim_and_opencv(cli: Cli, tmp_path: Path) -> None:
    path = Path(__file__).resolve().parents[2] / "datasets-synthetic/small-walk/rig.json"
    rig = cs.Rig.load(path)
    assert cs.Rig.from_json(rig.to_json()).to_json() == rig.to_json()
    cli.run("rig", "export", "--rig", path, "--out", tmp_path)
    assert rig.to_pose2sim() == (tmp_path / "Calib.toml").read_text()
    x = np.array([[0.0, 0.0, 1.0], [0.4, -0.3, 1.6]])
    back = cs.Rig.from_pose2sim(rig.to_pose2sim())
    assert np.abs(back.project(x) - rig.project(x)).max() < 1e-9
    o = rig.to_opencv()
    cv = cs.Rig.from_opencv(o["names"], o["K"], o["dist"], o["rvec"], o["tvec"], o["image_size"])
    assert cv.names == rig.names
    assert np.abs(cv.project(x) - rig.project(x)).max() < 1e-9
    rig.save(tmp_path / "rig.json")
    assert cs.Rig.load(tmp_path / "rig.json").to_json() == rig.to_json()


def test_errors_are_python_exceptions_with_the_cli_message(cli: Cli, tmp_path: Path) -> None:
    bad = tmp_path / "rig.json"
    bad.write_text('{"schema": "capture-solver/rig/v1", "cameras": [], "k4": 1}')
    done = cli.run("rig", "export", "--rig", bad, "--out", tmp_path / "o", check=False)
    assert done.returncode != 0
    with pytest.raises(cs.CaptureSolverError) as e:
        cs.Rig.load(bad)
    assert done.stderr.strip() == f"error: {e.value}"
    with pytest.raises(cs.CaptureSolverError, match="missing.c3d"):
        cs.Take.load(tmp_path / "missing.c3d")
    rig = cs.Rig.from_json(cs.Rig.load(Path(__file__).resolve().parents[2] / "datasets-synthetic/small-walk/rig.json").to_json())
    with pytest.raises(cs.CaptureSolverError, match="cameras has shape"):
        cs.triangulate(rig, np.zeros((3, 2, 2)), np.zeros((3, 5), dtype=np.int64))
    with pytest.raises(cs.CaptureSolverError, match="not a camera of the rig"):
        cs.triangulate(rig, np.zeros((1, 2, 2)), np.array([0, 99]))
    with pytest.raises(cs.CaptureSolverError, match="min_gate"):
        cs.label(cs.Take.from_arrays(["A"], np.zeros((2, 1, 3)), rate_hz=100.0), model=bad, track={"min_gate": 1})


def test_reconstruct_writes_the_cli_s_points_c3d(cli: Cli, tmp_path: Path) -> None:
    scene = cli.synth(tmp_path / "scene", duration_secs=1.0, seed=5)
    cli.run("reconstruct", "--rig", scene / "rig.json", "--centroids", scene / "centroids.cst", "--out", tmp_path / "cli")
    take = cs.reconstruct(scene / "rig.json", scene / "centroids.cst")
    take.to_c3d(tmp_path / "py.c3d")
    assert (tmp_path / "py.c3d").read_bytes() == (tmp_path / "cli" / "points.c3d").read_bytes()
    back = cs.Take.from_c3d(tmp_path / "py.c3d")
    assert back.names == take.names and back.frames == take.frames == 120
    np.testing.assert_array_equal(np.isnan(back.positions), np.isnan(take.positions))
    np.testing.assert_allclose(back.positions, take.positions, atol=1e-6)  # C3D holds float32
    assert take.measured.sum() == np.isfinite(take.positions[..., 0]).sum() > 0


def test_label_fill_solve_give_the_cli_s_files(cli: Cli, demo: Path, tmp_path: Path) -> None:
    scene = cli.synth(tmp_path / "scene", duration_secs=1.5, seed=9)
    skeleton = demo / "skeleton.json"
    cli.run("reconstruct", "--rig", scene / "rig.json", "--centroids", scene / "centroids.cst", "--out", tmp_path / "rec")
    cli.run("label", tmp_path / "rec/points.c3d", "--skeleton", skeleton, "--out", tmp_path / "lab")
    cli.run("fill", tmp_path / "lab/labelled.c3d", "--skeleton", skeleton, "--out", tmp_path / "fill")
    cli.run("solve", "--markers", tmp_path / "fill/filled.c3d", "--skeleton", skeleton, "--out", tmp_path / "solve")

    take = cs.Take.from_c3d(tmp_path / "rec/points.c3d")
    labelled = cs.label(take, skeleton=skeleton)
    labelled.to_c3d(tmp_path / "labelled.c3d")
    assert (tmp_path / "labelled.c3d").read_bytes() == (tmp_path / "lab/labelled.c3d").read_bytes()
    filled = cs.fill(labelled, skeleton=skeleton)
    filled.to_c3d(tmp_path / "filled.c3d")
    assert (tmp_path / "filled.c3d").read_bytes() == (tmp_path / "fill/filled.c3d").read_bytes()
    assert filled.filled.sum() >= labelled.filled.sum()

    solution = cs.solve(cs.Take.from_c3d(tmp_path / "fill/filled.c3d"), skeleton, tmp_path / "py-solve")
    for name in ("joint_angles.csv", "solved.mot", "ik_frames.csv", "solved.bvh"):
        assert (tmp_path / "py-solve" / name).read_bytes() == (tmp_path / "solve" / name).read_bytes(), name
    assert solution.coordinates.shape == (filled.frames, len(solution.coordinate_names))
    with (tmp_path / "solve/ik_frames.csv").open() as f:
        rms_mm = np.array([float(r["rms_mm"]) for r in csv.DictReader(f)])
    np.testing.assert_allclose(solution.marker_rms_m * 1e3, rms_mm, rtol=1e-12)
    assert 0 < solution.rms_mm < 5


def test_process_matches_the_cli(cli: Cli, demo: Path, tmp_path: Path) -> None:
    scene = cli.synth(tmp_path / "scene", duration_secs=1.0, seed=4)
    args = dict(centroids=scene / "centroids.cst", rig=scene / "rig.json", skeleton=demo / "skeleton.json")
    cli.run("process", "--centroids", args["centroids"], "--rig", args["rig"], "--skeleton", args["skeleton"],
            "--out", tmp_path / "cli")
    report = cs.process(out=tmp_path / "py", threads=1, **args)
    assert report["schema"] == "capture-solver/report/v1" and report["input"]["frames"] == 120
    for name in ("cleaned.c3d", "joint_angles.csv", "solved.mot", "settings.toml"):
        assert (tmp_path / "py" / name).read_bytes() == (tmp_path / "cli" / name).read_bytes(), name


def test_take_arrays_round_trip_through_c3d(tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    pos = rng.normal(size=(30, 3, 3))
    pos[4:9, 1] = np.nan
    take = cs.Take.from_arrays(["A", "B", "C"], pos, rate_hz=100.0)
    take.to_c3d(tmp_path / "t.c3d")
    back = cs.Take.from_c3d(tmp_path / "t.c3d")
    assert back.names == ["A", "B", "C"] and back.rate_hz == 100.0
    np.testing.assert_array_equal(np.isnan(back.positions), np.isnan(pos))
    np.testing.assert_allclose(back.positions, pos, atol=1e-6)
    with pytest.raises(cs.CaptureSolverError, match="not a .c3d file"):
        take.to_c3d(tmp_path / "t.trc.txt")


def test_triangulate_releases_the_gil() -> None:
    rig = cs.Rig.load(Path(__file__).resolve().parents[2] / "datasets-synthetic/small-walk/rig.json")
    rng = np.random.default_rng(2)
    truth = rng.uniform([-1, -1, 0.2], [1, 1, 1.8], size=(20_000, 3))
    px = rig.project(truth).transpose(1, 0, 2)
    px = np.repeat(px, 10, axis=0)  # 200 000 points: long enough to be seen
    count, stop = [0], threading.Event()

    def spin() -> None:
        while not stop.is_set():
            count[0] += 1

    t = threading.Thread(target=spin)
    t.start()
    time.sleep(0.05)
    before = count[0]
    t0 = time.perf_counter()
    cs.triangulate(rig, px, np.arange(len(rig)), threads=1)
    elapsed = time.perf_counter() - t0
    during = count[0] - before
    stop.set()
    t.join()
    # With the GIL held the spinning thread could not run at all during the call.
    assert elapsed > 0.05 and during > 10_000, (elapsed, during)
