"""Reader and writer of capture-solver centroid takes (``.cst``).

Layout: the 8-byte magic ``b"CSTAKE01"``, a little-endian u32 ``N``, ``N`` bytes of UTF-8 JSON
header (schema ``capture-solver/centroids/v1``), then 32-byte records until end of file, sorted
by frame then camera (:data:`CENTROID_DTYPE`). ``flags`` bit 0 means ``radius_px`` is present,
bit 1 that ``label`` is; a field's value is meaningless when its bit is clear.
"""

from __future__ import annotations

import json
import struct
from pathlib import Path

import numpy as np

MAGIC = b"CSTAKE01"
CENTROIDS_SCHEMA = "capture-solver/centroids/v1"
FLAG_RADIUS = 1 << 0
FLAG_LABEL = 1 << 1
CENTROID_DTYPE = np.dtype(
    [
        ("frame", "<u4"),
        ("camera", "<u2"),
        ("flags", "<u2"),
        ("x_px", "<f8"),
        ("y_px", "<f8"),
        ("radius_px", "<f4"),
        ("label", "<u4"),
    ]
)

_PREAMBLE = struct.Struct("<8sI")


def read_centroids(path: Path) -> tuple[dict, np.ndarray]:
    """Read a take: its JSON header and its records as a :data:`CENTROID_DTYPE` array."""
    path = Path(path)
    with open(path, "rb") as f:
        preamble = f.read(_PREAMBLE.size)
        if len(preamble) < _PREAMBLE.size:
            raise ValueError(f"{path}: too short for a centroid take")
        magic, header_len = _PREAMBLE.unpack(preamble)
        if magic != MAGIC:
            raise ValueError(f"{path}: bad magic {magic!r}, expected {MAGIC!r}")
        header_bytes = f.read(header_len)
    if len(header_bytes) != header_len:
        raise ValueError(f"{path}: header truncated ({len(header_bytes)} of {header_len} bytes)")
    header = json.loads(header_bytes.decode("utf-8"))
    if header.get("schema") != CENTROIDS_SCHEMA:
        raise ValueError(f"{path}: schema {header.get('schema')!r}, expected {CENTROIDS_SCHEMA!r}")
    offset = _PREAMBLE.size + header_len
    body = path.stat().st_size - offset
    if body % CENTROID_DTYPE.itemsize:
        raise ValueError(f"{path}: {body} record bytes is not a whole number of 32-byte records")
    return header, np.fromfile(path, dtype=CENTROID_DTYPE, offset=offset)


def write_centroids(path: Path, header: dict, records: np.ndarray) -> None:
    """Write a take.

    ``header`` must carry the schema tag and ``cameras``; records must use
    :data:`CENTROID_DTYPE`, be sorted by (frame, camera) and set no flag bits beyond
    :data:`FLAG_RADIUS` and :data:`FLAG_LABEL`. Fields that a flag marks absent are written as
    zero, as capture-solver does.
    """
    if header.get("schema") != CENTROIDS_SCHEMA:
        raise ValueError(f"header schema must be {CENTROIDS_SCHEMA!r}")
    records = np.asarray(records)
    if records.dtype != CENTROID_DTYPE:
        raise ValueError(f"records dtype {records.dtype}, expected {CENTROID_DTYPE}")
    if records.size and int(records["camera"].max()) >= len(header["cameras"]):
        raise ValueError("record camera index out of range of header['cameras']")
    if (records["flags"] & ~np.uint16(FLAG_RADIUS | FLAG_LABEL)).any():
        raise ValueError("records carry flag bits other than FLAG_RADIUS and FLAG_LABEL")
    if not is_sorted(records):
        raise ValueError("records must be sorted by (frame, camera)")
    out = records.copy()
    out["radius_px"][(out["flags"] & FLAG_RADIUS) == 0] = 0.0
    out["label"][(out["flags"] & FLAG_LABEL) == 0] = 0
    header_bytes = json.dumps(header, separators=(",", ":")).encode("utf-8")
    with open(path, "wb") as f:
        f.write(_PREAMBLE.pack(MAGIC, len(header_bytes)))
        f.write(header_bytes)
        f.write(out.tobytes())


def is_sorted(records: np.ndarray) -> bool:
    """Whether records are in non-decreasing (frame, camera) order."""
    key = records["frame"].astype(np.uint64) << np.uint64(16) | records["camera"].astype(np.uint64)
    return bool(np.all(key[1:] >= key[:-1]))
