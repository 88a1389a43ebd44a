"""C3D reading and writing, checked against ezc3d on every sample file in the shared data.

For every file under ``../shared/data/c3d-samples`` that ezc3d reads, ``capture-solver c3d
dump`` must give the same labels, frame rate, frame count, point values, residuals and camera
masks; ``capture-solver c3d copy`` must write a file that ezc3d and capture-solver both read
back identically. Files ezc3d rejects are listed in ``EZC3D_REJECTS`` with what we do instead.
Where our reading differs from ezc3d's by a documented convention (``EZC3D_SIGN_BIT_PRESENT``),
the difference itself is checked sample by sample.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from capture_harness.cli import REPO_ROOT, CaptureSolver, CliError

SAMPLES = REPO_ROOT.parent / "shared" / "data" / "c3d-samples"

#: Files ezc3d 1.7.2 cannot read, and what capture-solver does with them instead:
#: ``same as X`` (the file holds the same data as X, which ezc3d reads: our two readings must
#: agree), ``lenient`` (ezc3d reads it with ``ignore_bad_formatting=True``: we must agree with
#: that reading), ``reads`` (nothing to compare with: we read it and round-trip it) or
#: ``error`` (we reject it with an error naming the byte offset).
EZC3D_REJECTS = {
    # ezc3d: "MIPS processor type not supported yet"
    "sample_01/Eb015si.c3d": "same as sample_01/Eb015pi.c3d",
    "sample_01/Eb015sr.c3d": "same as sample_01/Eb015pr.c3d",
    # … and a few parameter offsets of these are stored little-endian (sample_02 readme)
    "sample_02/sgi_int.c3d": "same as sample_02/pc_int.c3d",
    "sample_02/sgi_real.c3d": "same as sample_02/pc_real.c3d",
    "sample_06/MACsample.c3d": "reads",
    # ezc3d: "OFFSET parameter is not an INT" (ANALOG:OFFSET stored as floats); with
    # ignore_bad_formatting ezc3d crashes on Dance.c3d
    "sample_13/Dance.c3d": "reads",
    "sample_13/golfswing.c3d": "reads",
    # ezc3d: "The format is not standard": an empty group record with offset -1 (readme)
    "sample_18/bad_parameter_section.c3d": "error",
    # ezc3d: "The format is not standard"; with ignore_bad_formatting it loses the labels
    # (ours: Right_Hand, Left_Hand) and reads every coordinate as 1.0
    "sample_22/BKINtechnologies.c3d": "reads",
    # ezc3d: "The format is not standard", and "Parameter type unrecognized" when lenient
    "sample_29/Facial-Sing.c3d": "reads",
}

#: Files ezc3d 1.7.2 reads with a different layout from the header's, misaligning every
#: frame after the first. In each, the header's layout fills the data section to within
#: one block (checked below); on kyowadengyo.c3d our median frame-to-frame step is 2.3 mm,
#: ezc3d's 72 mm.
EZC3D_MISREADS = {
    # header: 6 analog samples per frame; ezc3d uses ANALOG:USED = 0
    "sample_28/dynamic.C3D": "analog count",
    "sample_28/standing.C3D": "analog count",
    "sample_28/type1.C3D": "analog count",
    # header: 17 samples per frame × 28 channels; ezc3d uses round(ANALOG:RATE / POINT:RATE) = 16
    "sample_11/evart.c3d": "analog samples per frame",
    # header: 11 points, frames 33-184; ezc3d uses POINT:USED = 12 and POINT:FRAMES = 145
    "sample_27/kyowadengyo.c3d": "point count",
    # header: 40 points; ezc3d uses POINT:USED = 0 and reads no points
    "sample_20/phasespace_sample.c3d": "point count",
}

#: Float files with samples stored as (0, 0, 0) and a fourth value of 65535.0: the 16-bit word
#: 0xFFFF, -1 as an int16, so missing (io::c3d module docs: a word >= 32768 is missing, like a
#: negative value). ezc3d 1.7.2 reads them as present at the origin (its residual byte, which is
#: the word's high byte, >= 128); we read them as missing. The count is the number of such
#: samples, checked exactly, as is our dump's ``sign_bit_missing_samples``.
EZC3D_SIGN_BIT_PRESENT = {
    "sample_03/gait-pig-nz.c3d": 1996,
    "sample_07/16bitanalog.c3d": 6399,
    "sample_17/128analogchannels.c3d": 8405,
    "sample_23/Vicon_analysis.c3d": 26851,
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


#: Runs in a child process: ezc3d 1.7.2 crashes (segfault) on some files, which must fail
#: one test, not the session. Writes the arrays ``read_ezc3d`` returns to an .npz file.
EZC3D_CHILD = r"""
import json, sys
import numpy as np
import ezc3d
path, out, ignore = sys.argv[1], sys.argv[2], sys.argv[3] == "1"
try:
    c = ezc3d.c3d(path, ignore_bad_formatting=ignore)
except Exception as e:
    print(json.dumps({"error": f"{type(e).__name__}: {e}"}))
    sys.exit(0)
pts = c["data"]["points"]
cam = c["data"]["meta_points"]["camera_masks"]
masks = np.zeros(cam.shape[1:], dtype=np.int64)
for bit in range(cam.shape[0]):
    masks |= cam[bit].astype(np.int64) << bit
point = c["parameters"]["POINT"]
labels = []
for key in ["LABELS"] + [f"LABELS{k}" for k in range(2, 100)]:
    if key not in point:
        break
    labels += list(point[key]["value"])
n = pts.shape[1]
labels = [s.strip() for s in labels[:n]]
labels += [""] * (n - len(labels))
np.savez(out, positions=np.transpose(pts[:3], (2, 1, 0)),
         residuals=c["data"]["meta_points"]["residuals"][0].T, masks=masks.T)
print(json.dumps({"labels": labels, "rate_hz": float(c["header"]["points"]["frame_rate"]),
                  "frames": int(pts.shape[2])}))
"""


def read_ezc3d(path: Path, workdir: Path, ignore_bad_formatting: bool = False) -> dict | str:
    """ezc3d's reading of ``path`` as frame-major arrays: positions (F, N, 3) with NaN for
    missing samples, residuals (F, N), camera masks (F, N) as bits; or the error text."""
    out = workdir / f"ez-{path.stem}-{int(ignore_bad_formatting)}.npz"
    done = subprocess.run(
        [sys.executable, "-c", EZC3D_CHILD, str(path), str(out), "1" if ignore_bad_formatting else "0"],
        capture_output=True,
        text=True,
        check=False,
        timeout=600,
    )
    if done.returncode != 0:
        return f"ezc3d exited with status {done.returncode} (crash)"
    meta = json.loads(done.stdout.strip().splitlines()[-1])
    if "error" in meta:
        return meta["error"]
    arrays = np.load(out)
    return {**meta, **{k: arrays[k] for k in ["positions", "residuals", "masks"]}}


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
        "scale": float(dump["scale"]),
        "integer_points": bool(dump["integer_points"]),
        "sign_bit_missing": int(dump["sign_bit_missing_samples"]),
    }


def dump(solver: CaptureSolver, path: Path, tmp_path: Path, name: str = "dump") -> dict:
    """``c3d dump PATH --out TMP/NAME``, which writes ``TMP/NAME/<stem>.json``, parsed."""
    out = tmp_path / name / f"{path.stem}.json"
    stdout = solver.run("c3d", "dump", path, "--out", tmp_path / name)
    assert str(out) in stdout, f"c3d dump does not name {out}: {stdout}"
    return json.loads(out.read_text())


def without_sign_bit_samples(ours: dict, ez: dict, what: str, expected: int) -> dict:
    """ezc3d's reading with the samples we read as missing for their word's sign bit made
    missing, after checking that exactly ``expected`` samples differ that way and no other.

    Those samples are present for ezc3d, at exactly (0, 0, 0), with a residual word >= 32768
    (ezc3d's residual byte is the word's high byte, see ``assert_same_meta``: >= 128), in a
    float file; we read each of them as missing and count them in our dump.
    """
    scale = ours["scale"]
    ez_present = (ez["residuals"] >= 0) & np.isfinite(ez["positions"]).all(axis=-1)
    ours_present = ours["residuals"] >= 0
    if ours["integer_points"]:
        # an int16 word >= 32768 is negative: missing for both readers
        sign_bit = np.zeros_like(ez_present)
    else:
        high_byte = np.rint(np.where(ez_present, ez["residuals"], 0.0) / scale).astype(np.int64)
        at_origin = (ez["positions"] == 0.0).all(axis=-1)
        sign_bit = ez_present & at_origin & (high_byte >= 128)
    differs = ez_present & ~ours_present
    np.testing.assert_array_equal(
        differs, sign_bit, err_msg=f"{what}: ezc3d-present samples we read as missing"
    )
    assert int(sign_bit.sum()) == expected, f"{what}: {int(sign_bit.sum())} sign-bit samples, expected {expected}"
    assert ours["sign_bit_missing"] == expected, f"{what}: our dump counts {ours['sign_bit_missing']}"
    if not expected:
        return ez
    positions = ez["positions"].copy()
    positions[sign_bit] = np.nan
    residuals = np.where(sign_bit, -1.0, ez["residuals"])
    return {**ez, "positions": positions, "residuals": residuals}


def assert_same(ours: dict, ez: dict, what: str, rtol: float = 1e-7, sign_bit: int = 0) -> None:
    """Our reading (``our_arrays``) equals ezc3d's: frames, labels, rate, missing samples,
    positions, and residuals and camera masks as described in ``assert_same_meta``; except
    for exactly ``sign_bit`` samples ezc3d reads present and we missing
    (``without_sign_bit_samples``)."""
    assert ours["frames"] == ez["frames"], f"{what}: frames {ours['frames']} vs ezc3d {ez['frames']}"
    assert ours["labels"] == ez["labels"], f"{what}: labels differ"
    assert ours["rate_hz"] == pytest.approx(ez["rate_hz"], rel=1e-9), f"{what}: rate"
    assert ours["positions"].shape == ez["positions"].shape, what
    ez = without_sign_bit_samples(ours, ez, what, sign_bit)
    np.testing.assert_array_equal(
        np.isnan(ours["positions"]), np.isnan(ez["positions"]), err_msg=f"{what}: missing samples"
    )
    np.testing.assert_allclose(
        ours["positions"], ez["positions"], rtol=rtol, atol=POSITION_ATOL_MM, err_msg=what
    )
    assert_same_meta(ours, ez, what)


def assert_same_meta(ours: dict, ez: dict, what: str) -> None:
    """Residuals and camera masks agree with ezc3d's, byte for byte.

    The fourth word of a point sample packs the camera mask in its high byte (bits 8-14) and
    the residual, in units of |POINT:SCALE|, in its low byte (C3D User Guide). ezc3d 1.7.2
    reads them the other way round (residual = high byte, mask = low 7 bits). We follow the
    guide: on Eb015pi.c3d our masks have 2-6 cameras per measured point and our only
    mask-0 samples are the residual-0 (interpolated) ones, whereas ezc3d's reading gives
    single-camera masks to triangulated points. So the bytes are compared crosswise: our
    mask = ezc3d's residual byte, and our residual byte (7 low bits) = ezc3d's mask. Missing
    samples (residual -1) are compared as missing only; ezc3d reports their mask bits
    inconsistently (all set for integer files, none for float files).
    """
    scale = ours["scale"]
    present = ours["residuals"] >= 0
    # ezc3d keeps NaN coordinates of a sample whose residual says present; we read it missing
    ez_present = (ez["residuals"] >= 0) & np.isfinite(ez["positions"]).all(axis=-1)
    np.testing.assert_array_equal(present, ez_present, err_msg=f"{what}: missing")
    if not present.any():
        return
    our_res_byte = np.rint(ours["residuals"][present] / scale).astype(np.int64)
    ez_res_byte = np.rint(ez["residuals"][present] / scale).astype(np.int64)
    np.testing.assert_allclose(
        ours["residuals"][present], our_res_byte * scale, atol=RESIDUAL_ATOL, err_msg=what
    )
    np.testing.assert_array_equal(ours["masks"][present], ez_res_byte & 0x7F, err_msg=f"{what}: masks")
    np.testing.assert_array_equal(our_res_byte & 0x7F, ez["masks"][present], err_msg=f"{what}: residuals")


@pytest.mark.parametrize("rel", FILES)
def test_reads_like_ezc3d(solver: CaptureSolver, tmp_path: Path, rel: str) -> None:
    path = SAMPLES / rel
    ez = read_ezc3d(path, tmp_path)
    if isinstance(ez, dict):
        assert rel not in EZC3D_REJECTS, f"ezc3d now reads {rel}; update EZC3D_REJECTS"
        ours = our_arrays(dump(solver, path, tmp_path))
        if rel in EZC3D_MISREADS:
            assert_ezc3d_misreads(ours, ez, rel)
        else:
            assert_same(ours, ez, rel, sign_bit=EZC3D_SIGN_BIT_PRESENT.get(rel, 0))
        return
    assert rel in EZC3D_REJECTS, f"ezc3d rejects {rel} ({ez}), which EZC3D_REJECTS does not list"
    expected = EZC3D_REJECTS[rel]
    if expected == "error":
        with pytest.raises(CliError, match=r"byte \d+"):
            solver.run("c3d", "dump", path, "--out", tmp_path / "x")
        assert not (tmp_path / "x" / f"{path.stem}.json").exists(), "output written on failure"
    elif expected.startswith("same as "):
        twin = expected.removeprefix("same as ")
        a = dump(solver, path, tmp_path, "a")
        b = dump(solver, SAMPLES / twin, tmp_path, "b")
        for key in ["labels", "rate_hz", "frames", "positions", "residuals", "camera_masks"]:
            assert a[key] == b[key], f"{rel} vs {twin}: {key}"
    elif expected == "lenient":
        lenient = read_ezc3d(path, tmp_path, ignore_bad_formatting=True)
        assert isinstance(lenient, dict), f"ezc3d (lenient) on {rel}: {lenient}"
        assert_same(our_arrays(dump(solver, path, tmp_path)), lenient, f"{rel} (ezc3d lenient)")
    else:
        ours = dump(solver, path, tmp_path)
        assert ours["frames"] > 0 and ours["labels"], rel


def assert_ezc3d_misreads(ours: dict, ez: dict, rel: str) -> None:
    """ezc3d's layout differs from the header's: our first frame still agrees with ezc3d's
    wherever ezc3d has the same points (``test_layout_fills_the_data_section`` checks ours)."""
    n = min(ours["positions"].shape[1], ez["positions"].shape[1])
    if n and ez["frames"]:
        first_ours, first_ez = ours["positions"][0, :n], ez["positions"][0, :n]
        both = np.isfinite(first_ours).all(axis=1) & np.isfinite(first_ez).all(axis=1)
        assert both.any(), f"{rel}: no point present in the first frame of both readings"
        np.testing.assert_allclose(first_ours[both], first_ez[both], rtol=1e-7, atol=1e-6, err_msg=rel)
    else:
        assert ours["frames"] > 0 and ours["positions"].shape[1] > 0, rel


#: Files with whole blocks after the data section the header describes (its layout still
#: matches ezc3d's on every point of every frame).
TRAILING_BLOCKS = {
    "sample_34/AlbertoREAL.c3d",  # one block
    "sample_34/Basketball.c3d",  # one block
    "sample_35/Mega Electronics Isokinetic EMG Angle Torque Sample File.c3d",  # 20576 bytes
}


def test_layout_fills_the_data_section(solver: CaptureSolver, tmp_path: Path) -> None:
    """For every file we read, the header's layout ends within one block of the file's end
    (a wrong point or analog count, or frame range, would overrun or leave blocks unread)."""
    bad = []
    for rel in FILES:
        if EZC3D_REJECTS.get(rel) == "error":
            continue
        d = dump(solver, SAMPLES / rel, tmp_path)
        size = (SAMPLES / rel).stat().st_size
        if d["data_end"] > size:
            bad.append(f"{rel}: data ends at {d['data_end']}, file has {size} bytes")
        elif size - d["data_end"] >= 512 and rel not in TRAILING_BLOCKS:
            bad.append(f"{rel}: {size - d['data_end']} bytes after the data section")
    assert not bad, "\n".join(bad)


@pytest.mark.parametrize("rel", FILES)
def test_written_file_reads_back_in_ezc3d_and_ours(
    solver: CaptureSolver, tmp_path: Path, rel: str
) -> None:
    path = SAMPLES / rel
    if EZC3D_REJECTS.get(rel) == "error":
        with pytest.raises(CliError, match=r"byte \d+"):
            solver.run("c3d", "copy", path, "--out", tmp_path / "copy")
        assert not (tmp_path / "copy" / f"{path.stem}.c3d").exists(), "output written on failure"
        return
    out = tmp_path / "copy" / f"{path.stem}.c3d"
    stdout = solver.run("c3d", "copy", path, "--out", tmp_path / "copy")
    assert str(out) in stdout and out.is_file(), f"c3d copy does not write {out}: {stdout}"
    original = dump(solver, path, tmp_path, "orig")
    copied = dump(solver, out, tmp_path, "copied")
    exact = ["labels", "rate_hz", "frames", "first_frame", "residuals", "camera_masks"]
    for key in exact:
        assert copied[key] == original[key], f"{rel}: our copy changes {key}"
    ours_orig, ours_copy = our_arrays(original), our_arrays(copied)
    if original["integer_points"] or original["processor"] == "Dec":
        # written back as IEEE float32: equal to float32 rounding
        assert_close(ours_copy, ours_orig, f"{rel}: our copy", rtol=6e-8)
    else:
        assert copied["positions"] == original["positions"], f"{rel}: our copy changes positions"
    for group, names in original["groups"].items():
        added = set(copied["groups"].get(group, [])) - set(names)
        assert set(names) <= set(copied["groups"].get(group, [])), f"{rel}: {group} loses parameters"
        assert added <= DERIVED.get(group, set()), f"{rel}: {group} gains {added}"

    ez_copy = read_ezc3d(out, tmp_path)
    if rel in EZC3D_COPY_REJECTS:
        assert isinstance(ez_copy, str), f"ezc3d now reads our copy of {rel}; update EZC3D_COPY_REJECTS"
        assert EZC3D_COPY_REJECTS[rel] in ez_copy, ez_copy
        return
    assert isinstance(ez_copy, dict), f"ezc3d cannot read our copy of {rel}: {ez_copy}"
    assert_same(ours_copy, ez_copy, f"ezc3d on our copy of {rel}", rtol=0.0)


#: Parameters the writer derives from the data (module docs of io::c3d) and may add.
DERIVED = {
    "POINT": {"USED", "SCALE", "RATE", "DATA_START", "FRAMES", "UNITS", "LABELS", "DESCRIPTIONS"},
    "ANALOG": {"USED", "RATE"},
    "TRIAL": {"ACTUAL_START_FIELD", "ACTUAL_END_FIELD"},
}

#: Copies ezc3d cannot read, and why: their parameters, kept verbatim, are what ezc3d rejects.
EZC3D_COPY_REJECTS = {
    "sample_13/Dance.c3d": "OFFSET parameter is not an INT",
    "sample_13/golfswing.c3d": "OFFSET parameter is not an INT",
    # ezc3d segfaults on our Intel copy of this MIPS file (it cannot read the original)
    "sample_06/MACsample.c3d": "crash",
    # rejected like the original ("The format is not standard")
    "sample_22/BKINtechnologies.c3d": "The format is not standard",
}


def assert_close(a: dict, b: dict, what: str, rtol: float) -> None:
    """Two of our readings agree: positions to ``rtol``, residuals and masks exactly."""
    assert a["frames"] == b["frames"] and a["labels"] == b["labels"], what
    assert a["rate_hz"] == pytest.approx(b["rate_hz"], rel=1e-9), what
    np.testing.assert_array_equal(np.isnan(a["positions"]), np.isnan(b["positions"]), err_msg=what)
    np.testing.assert_allclose(a["positions"], b["positions"], rtol=rtol, atol=1e-9, err_msg=what)
    np.testing.assert_array_equal(a["residuals"], b["residuals"], err_msg=what)
    np.testing.assert_array_equal(a["masks"], b["masks"], err_msg=f"{what}: camera masks")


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
    stdout = solver.run("c3d", "from-trc", trc, "--out", tmp_path)  # writes <stem>.c3d
    assert str(c3d) in stdout and c3d.is_file(), stdout
    ez = read_ezc3d(c3d, tmp_path)
    assert isinstance(ez, dict), ez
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
    stdout = solver.run("c3d", "from-trc", trc, "--out", tmp_path)  # writes <stem>.c3d
    assert str(c3d) in stdout and c3d.is_file(), stdout
    ours = our_arrays(dump(solver, c3d, tmp_path))
    assert ours["frames"] == frames
    np.testing.assert_allclose(ours["positions"][:, 0, :], pos[:, 0, [2, 0, 1]], atol=1e-3)
    # ezc3d 1.7.2, seeing the header's saturated last frame (65535), reads frames up to the
    # end of the file, so it also reads the zero padding of the last block as 16 frames at
    # the origin (70016 in all); the first 70000 must agree with ours.
    ez = read_ezc3d(c3d, tmp_path)
    assert isinstance(ez, dict), ez
    assert ez["frames"] >= frames
    np.testing.assert_allclose(ez["positions"][:frames], ours["positions"], atol=1e-9)
    np.testing.assert_array_equal(ez["positions"][frames:], 0.0)
