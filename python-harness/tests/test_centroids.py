"""Centroid takes (`.cst`): the Python reader/writer, and a take written by capture-solver."""

from __future__ import annotations

import json
import struct
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from capture_harness.centroids import (
    CENTROID_DTYPE,
    CENTROIDS_SCHEMA,
    FLAG_LABEL,
    FLAG_RADIUS,
    MAGIC,
    is_sorted,
    read_centroids,
    write_centroids,
)
from capture_harness.cli import CaptureSolver

SEED = 20261215
#: The committed synthetic scene, relative to the repository root.
SMALL_WALK = Path("datasets-synthetic") / "small-walk"


def random_take(rng: np.random.Generator, frames: int, cameras: int) -> np.ndarray:
    """Sorted records with 0–5 centroids per (frame, camera) and random optional fields."""
    counts = rng.integers(0, 6, size=(frames, cameras))
    records = np.zeros(int(counts.sum()), dtype=CENTROID_DTYPE)
    frame_idx, camera_idx = np.nonzero(counts)
    records["frame"] = np.repeat(frame_idx, counts[frame_idx, camera_idx])
    records["camera"] = np.repeat(camera_idx, counts[frame_idx, camera_idx])
    records["flags"] = rng.integers(0, 4, records.size)
    records["x_px"] = rng.uniform(0.0, 2047.0, records.size)
    records["y_px"] = rng.uniform(0.0, 1087.0, records.size)
    has_radius = (records["flags"] & FLAG_RADIUS) != 0
    has_label = (records["flags"] & FLAG_LABEL) != 0
    records["radius_px"][has_radius] = rng.uniform(0.5, 8.0, int(has_radius.sum()))
    records["label"][has_label] = rng.integers(0, 2**32, int(has_label.sum()), dtype=np.uint64)
    return records


def take_header(camera_count: int, frame_count: int | None) -> dict:
    """A header as capture-solver writes it."""
    return {
        "schema": CENTROIDS_SCHEMA,
        "rate_hz": 120.0,
        "cameras": [f"cam{i:02d}" for i in range(camera_count)],
        "labels": [],
        "frame_count": frame_count,
    }


def test_round_trip(tmp_path: Path) -> None:
    """write then read returns the same header and records, and the file has the spec's size."""
    rng = np.random.default_rng(SEED)
    records = random_take(rng, frames=50, cameras=6)
    header = take_header(6, 50)
    path = tmp_path / "take.cst"
    write_centroids(path, header, records)
    got_header, got = read_centroids(path)
    assert got_header == header
    assert got.dtype == CENTROID_DTYPE and np.array_equal(got, records)
    header_len = len(json.dumps(header, separators=(",", ":")).encode("utf-8"))
    assert path.stat().st_size == 8 + 4 + header_len + 32 * records.size


def test_absent_fields_are_written_as_zero(tmp_path: Path) -> None:
    """Values that the flags mark absent carry no information, so they are written as zero."""
    records = np.zeros(2, dtype=CENTROID_DTYPE)
    records["frame"] = [0, 0]
    records["camera"] = [0, 1]
    records["flags"] = [FLAG_LABEL, FLAG_RADIUS]
    records["radius_px"] = [3.0, 2.5]
    records["label"] = [7, 9]
    path = tmp_path / "take.cst"
    write_centroids(path, take_header(2, None), records)
    _, got = read_centroids(path)
    assert got["radius_px"].tolist() == [0.0, 2.5]
    assert got["label"].tolist() == [7, 0]


def test_reads_hand_packed_bytes(tmp_path: Path) -> None:
    """The reader follows the byte layout of the spec, not just its own writer."""
    header = json.dumps(take_header(3, None)).encode("utf-8")
    rows = [
        (0, 0, FLAG_RADIUS, 10.25, 20.5, 3.5, 0),
        (0, 2, FLAG_LABEL | FLAG_RADIUS, -1.0, 1e3, 1.0, 42),
        (7, 1, 0, 0.5, 0.5, 0.0, 0),
    ]
    body = b"".join(struct.pack("<IHHddfI", *row) for row in rows)
    path = tmp_path / "take.cst"
    path.write_bytes(MAGIC + struct.pack("<I", len(header)) + header + body)
    got_header, got = read_centroids(path)
    assert got_header["cameras"] == ["cam00", "cam01", "cam02"] and got_header["frame_count"] is None
    assert [tuple(r.item()) for r in got] == rows


@pytest.mark.parametrize(
    ("corrupt", "message"),
    [
        (lambda data: b"CSTAKE02" + data[8:], "bad magic"),
        (lambda data: data[:-5], "whole number"),
        (lambda data: data[:20], "truncated"),
    ],
)
def test_rejects_malformed_files(tmp_path: Path, corrupt: Callable[[bytes], bytes], message: str) -> None:
    """Wrong magic, a partial record or a cut header are reported, not misread."""
    path = tmp_path / "take.cst"
    write_centroids(path, take_header(2, 4), random_take(np.random.default_rng(SEED), frames=4, cameras=2))
    path.write_bytes(corrupt(path.read_bytes()))
    with pytest.raises(ValueError, match=message):
        read_centroids(path)


def test_writer_rejects_unsorted_records(tmp_path: Path) -> None:
    """Records out of (frame, camera) order are refused."""
    records = np.zeros(2, dtype=CENTROID_DTYPE)
    records["frame"] = [1, 0]
    with pytest.raises(ValueError, match="sorted"):
        write_centroids(tmp_path / "take.cst", take_header(1, None), records)


def assert_valid_take(header: dict, records: np.ndarray) -> None:
    """The consistency rules a take must follow beyond its byte layout."""
    cameras = header["cameras"]
    assert cameras and all(isinstance(name, str) for name in cameras), f"bad camera list {cameras!r}"
    assert header["rate_hz"] > 0, f"rate_hz {header['rate_hz']!r}"
    assert records.size > 0, "the take has no centroids"
    assert is_sorted(records), "records are not sorted by (frame, camera)"
    assert int(records["camera"].max()) < len(cameras), "camera index out of range of header['cameras']"
    assert np.isfinite(records["x_px"]).all() and np.isfinite(records["y_px"]).all(), "non-finite centroid"
    assert not (records["flags"] & ~np.uint16(FLAG_RADIUS | FLAG_LABEL)).any(), "unknown flag bits"
    radii = records["radius_px"][(records["flags"] & FLAG_RADIUS) != 0]
    assert (np.isfinite(radii) & (radii >= 0)).all(), "invalid blob radius"
    labels = header.get("labels") or []
    if labels:
        used = records["label"][(records["flags"] & FLAG_LABEL) != 0]
        assert (used < len(labels)).all(), "label id out of range of header['labels']"
    if header.get("frame_count") is not None:
        assert int(records["frame"].max()) < header["frame_count"], "frame index beyond frame_count"


def test_take_written_by_capture_solver_parses(repo_root: Path) -> None:
    """The committed synthetic take (written by `capture-solver synth`) parses and is consistent."""
    scene_dir = repo_root / SMALL_WALK
    path = scene_dir / "centroids.cst"
    if not path.is_file():
        pytest.fail(
            f"{path} does not exist yet: generate it with `capture-solver synth --config "
            f"{scene_dir / 'scene.json'} --out {scene_dir}`",
            pytrace=False,
        )
    assert_valid_take(*read_centroids(path))


def test_synth_reproduces_committed_take(solver: CaptureSolver, repo_root: Path, tmp_path: Path) -> None:
    """`capture-solver synth` on the committed scene writes a valid take equal to the committed one."""
    scene_dir = repo_root / SMALL_WALK
    config = scene_dir / "scene.json"
    if not config.is_file():
        pytest.fail(f"the scene config {config} does not exist yet", pytrace=False)
    solver.synth(config, tmp_path)
    header, records = read_centroids(tmp_path / "centroids.cst")
    assert_valid_take(header, records)
    committed = scene_dir / "centroids.cst"
    if committed.is_file():
        committed_header, committed_records = read_centroids(committed)
        assert header == committed_header, "regenerated take header differs from the committed one"
        assert np.array_equal(records, committed_records), (
            f"regenerated take differs from {committed} (synth is not deterministic, or the commit is stale)"
        )
