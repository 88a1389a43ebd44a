"""C3D reading and writing, checked against ezc3d on every sample file in the shared data.

For every file under ``../shared/data/c3d-samples`` that ezc3d reads, ``capture-solver c3d
dump`` must give the same labels, frame rate, frame count, point values, residuals and camera
masks; ``capture-solver c3d copy`` must write a file that ezc3d and capture-solver both read
back identically. Files ezc3d rejects are listed in ``EZC3D_REJECTS`` with what we do instead.
"""

from __future__ import annotations

import json
from pathlib import Path

import ezc3d
import numpy as np
import pytest

from capture_harness.cli import REPO_ROOT, CaptureSolver

SAMPLES = REPO_ROOT.parent / "shared" / "data" / "c3d-samples"

#: Files ezc3d 1.7.2 cannot read, and what capture-solver does with them.
EZC3D_REJECTS = {
    # ezc3d: "MIPS processor type not supported yet". The files hold the same data as
    # pc_*.c3d (sample_02 readme); a few parameter offsets are stored little-endian.
    "sample_02/sgi_int.c3d": "same as sample_02/pc_int.c3d",
    "sample_02/sgi_real.c3d": "same as sample_02/pc_real.c3d",
    # ezc3d: "The format is not standard"; an empty group record has offset -1.
    "sample_18/bad_parameter_section.c3d": "error",
}

#: Positions: ints are computed in double by both readers; floats are stored exactly.
POSITION_ATOL_MM = 1e-6
RESIDUAL_ATOL = 1e-6


def sample_files() -> list[str]:
    if not SAMPLES.is_dir():
        return []
    return sorted(
        str(p.relative_to(SAMPLES)) for p in SAMPLES.rglob("*") if p.suffix.lower() == ".c3d"
    )


FILES = sample_files()


def test_samples_present() -> None:
    assert SAMPLES.is_dir(), f"the shared data is absent: expected the folder {SAMPLES}"
    assert len(FILES) >= 80, f"expected the ~81 sample files under {SAMPLES}, found {len(FILES)}"


def ez_labels(c: dict, n: int) -> list[str]:
    point = c["parameters"]["POINT"]
    labels: list[str] = []
    for key in ["LABELS"] + [f"LABELS{k}" for k in range(2, 100)]:
        if key not in point:
            break
        labels += list(point[key]["value"])
    labels = [s.strip() for s in labels[:n]]
    return labels + [""] * (n - len(labels))


def ez_arrays(c: dict) -> dict:
    """ezc3d's points as frame-major arrays: positions (F, N, 3), residuals (F, N), masks (F, N)."""
    pts = c["data"]["points"]  # (4, N, F)
    res = c["data"]["meta_points"]["residuals"]  # (1, N, F)
    cam = c["data"]["meta_points"]["camera_masks"]  # (7, N, F) bool
    masks = np.zeros(cam.shape[1:], dtype=np.int64)
    for bit in range(cam.shape[0]):
        masks |= cam[bit].astype(np.int64) << bit
    n = pts.shape[1]
    return {
        "positions": np.transpose(pts[:3], (2, 1, 0)),
        "residuals": res[0].T,
        "masks": masks.T,
        "labels": ez_labels(c, n),
        "rate_hz": float(c["header"]["points"]["frame_rate"]),
        "frames": pts.shape[2],
    }


def our_arrays(dump: dict) -> dict:
    f, n = dump["frames"], len(dump["labels"])
    pos = np.array(
        [p if p is not None else [np.nan] * 3 for p in dump["positions"]], dtype=float
    ).reshape(f, n, 3)
    return {
        "positions": pos,
        "residuals": np.array(dump["residuals"], dtype=float).reshape(f, n),
        "masks": np.array(dump["camera_masks"], dtype=np.int64).reshape(f, n),
        "labels": [s.strip() for s in dump["labels"]],
        "rate_hz": float(dump["rate_hz"]),
        "frames": f,
    }


def dump(solver: CaptureSolver, path: Path, tmp_path: Path, name: str = "dump.json") -> dict:
    out = tmp_path / name
    solver.run("c3d", "dump", path, "--json", out)
    return json.loads(out.read_text())


def assert_same(ours: dict, ez: dict, what: str) -> None:
    assert ours["frames"] == ez["frames"], f"{what}: frames {ours['frames']} vs ezc3d {ez['frames']}"
    assert ours["labels"] == ez["labels"], f"{what}: labels differ"
    assert ours["rate_hz"] == pytest.approx(ez["rate_hz"], rel=1e-9), f"{what}: rate"
    assert ours["positions"].shape == ez["positions"].shape, what
    np.testing.assert_array_equal(
        np.isnan(ours["positions"]), np.isnan(ez["positions"]), err_msg=f"{what}: missing samples"
    )
    np.testing.assert_allclose(
        ours["positions"], ez["positions"], rtol=1e-7, atol=POSITION_ATOL_MM, err_msg=what
    )
    np.testing.assert_allclose(ours["residuals"], ez["residuals"], atol=RESIDUAL_ATOL, err_msg=what)
    np.testing.assert_array_equal(ours["masks"], ez["masks"], err_msg=f"{what}: camera masks")


def read_ezc3d(path: Path) -> dict | None:
    try:
        return ezc3d.c3d(str(path))
    except Exception:  # ezc3d raises RuntimeError/ValueError/IndexError on files it rejects
        return None


@pytest.mark.parametrize("rel", FILES)
def test_reads_like_ezc3d(solver: CaptureSolver, tmp_path: Path, rel: str) -> None:
    path = SAMPLES / rel
    ez = read_ezc3d(path)
    if ez is None:
        assert rel in EZC3D_REJECTS, f"ezc3d rejects {rel}, which EZC3D_REJECTS does not list"
        expected = EZC3D_REJECTS[rel]
        if expected == "error":
            with pytest.raises(Exception, match=r"byte \d+"):
                solver.run("c3d", "dump", path, "--json", tmp_path / "x.json")
        else:
            twin = expected.removeprefix("same as ")
            a = dump(solver, path, tmp_path, "a.json")
            b = dump(solver, SAMPLES / twin, tmp_path, "b.json")
            for key in ["labels", "rate_hz", "frames", "positions", "residuals", "camera_masks"]:
                assert a[key] == b[key], f"{rel} vs {twin}: {key}"
        return
    assert rel not in EZC3D_REJECTS, f"ezc3d now reads {rel}; update EZC3D_REJECTS"
    assert_same(our_arrays(dump(solver, path, tmp_path)), ez_arrays(ez), rel)


@pytest.mark.parametrize("rel", FILES)
def test_written_file_reads_back_in_ezc3d_and_ours(
    solver: CaptureSolver, tmp_path: Path, rel: str
) -> None:
    path = SAMPLES / rel
    if rel in EZC3D_REJECTS and EZC3D_REJECTS[rel] == "error":
        return  # covered by test_reads_like_ezc3d
    out = tmp_path / "copy.c3d"
    solver.run("c3d", "copy", path, "--out", out)
    original = dump(solver, path, tmp_path, "orig.json")
    copied = dump(solver, out, tmp_path, "copy.json")
    for key in ["labels", "rate_hz", "frames", "first_frame", "positions", "residuals", "camera_masks"]:
        if key == "positions" and original["integer_points"]:
            # integer data are written back as floats: equal to float precision
            np.testing.assert_allclose(
                our_arrays(copied)["positions"], our_arrays(original)["positions"], rtol=1e-7, atol=1e-9
            )
        else:
            assert copied[key] == original[key], f"{rel}: our copy changes {key}"
    assert copied["groups"].keys() == original["groups"].keys(), f"{rel}: groups"
    ez_copy = read_ezc3d(out)
    assert ez_copy is not None, f"ezc3d cannot read our copy of {rel}"
    ez_orig = read_ezc3d(path)
    reference = ez_arrays(ez_orig) if ez_orig is not None else our_arrays(original)
    what = f"ezc3d on our copy of {rel}"
    if original["integer_points"]:
        assert_same_float(ez_arrays(ez_copy), reference, what)
    else:
        assert_same(ez_arrays(ez_copy), reference, what)


def assert_same_float(a: dict, b: dict, what: str) -> None:
    """As assert_same, with float32 tolerance on positions (integer data written as floats)."""
    pa, pb = a["positions"], b["positions"]
    assert a["labels"] == b["labels"] and a["frames"] == b["frames"], what
    np.testing.assert_array_equal(np.isnan(pa), np.isnan(pb), err_msg=what)
    np.testing.assert_allclose(pa, pb, rtol=1e-7, atol=1e-9, err_msg=what)
    np.testing.assert_allclose(a["residuals"], b["residuals"], atol=RESIDUAL_ATOL, err_msg=what)
    np.testing.assert_array_equal(a["masks"], b["masks"], err_msg=what)


def write_trc(path: Path, names: list[str], positions_mm: np.ndarray, rate_hz: float) -> None:
    """A TRC file (Y up) with positions (F, N, 3) in millimetres."""
    f, n, _ = positions_mm.shape
    lines = [
        "PathFileType\t4\t(X/Y/Z)\tt.trc",
        "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames",
        f"{rate_hz}\t{rate_hz}\t{f}\t{n}\tmm\t{rate_hz}\t1\t{f}",
        "Frame#\tTime\t" + "\t".join(f"{m}\t\t" for m in names),
        "\t\t" + "\t".join(f"X{i + 1}\tY{i + 1}\tZ{i + 1}" for i in range(n)),
        "",
    ]
    for i in range(f):
        cells = "\t".join(f"{v:.3f}" for v in positions_mm[i].ravel())
        lines.append(f"{i + 1}\t{i / rate_hz}\t{cells}")
    path.write_text("\n".join(lines) + "\n")


def test_more_than_255_labels_round_trip_through_ezc3d(solver: CaptureSolver, tmp_path: Path) -> None:
    names = [f"M{i:03d}" for i in range(300)]
    rng = np.random.default_rng(5)
    pos = np.round(rng.uniform(-1000, 1000, size=(3, 300, 3)), 3)
    trc, c3d = tmp_path / "many.trc", tmp_path / "many.c3d"
    write_trc(trc, names, pos, 100.0)
    solver.run("c3d", "from-trc", trc, "--out", c3d)
    ez = ez_arrays(ezc3d.c3d(str(c3d)))
    assert ez["labels"] == names
    ours = our_arrays(dump(solver, c3d, tmp_path))
    assert ours["labels"] == names
    assert_same(ours, ez, "300 labels")
    # TRC is Y up; the C3D is Z up: (x, y, z)_yup -> (z, x, y)_zup
    np.testing.assert_allclose(ours["positions"], pos[..., [2, 0, 1]], atol=1e-3)


def test_more_than_65535_frames_round_trip(solver: CaptureSolver, tmp_path: Path) -> None:
    frames = 70_000
    pos = np.zeros((frames, 1, 3))
    pos[:, 0, 0] = np.arange(frames) % 1000
    pos[:, 0, 1] = 1.0
    pos[:, 0, 2] = 2.0
    trc, c3d = tmp_path / "long.trc", tmp_path / "long.c3d"
    write_trc(trc, ["A"], pos, 200.0)
    solver.run("c3d", "from-trc", trc, "--out", c3d)
    ours = our_arrays(dump(solver, c3d, tmp_path))
    assert ours["frames"] == frames
    np.testing.assert_allclose(ours["positions"][:, 0, :], pos[:, 0, [2, 0, 1]], atol=1e-3)
    # ezc3d 1.7.2 reads the header's saturated frame range (at most 65535 frames) and ignores
    # TRIAL:ACTUAL_END_FIELD; the frames it does read must agree with ours.
    ez = ez_arrays(ezc3d.c3d(str(c3d)))
    k = ez["frames"]
    assert k == 65535
    np.testing.assert_allclose(ez["positions"], ours["positions"][:k], atol=1e-9)
