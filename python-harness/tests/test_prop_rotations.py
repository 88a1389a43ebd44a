"""The props' poses in ``cleaned.c3d``'s ROTATION section, read by ezc3d: per frame the
4×4 ``world_from_prop`` matrix equals ``prop_poses.csv`` (rotation from the quaternion,
translation in millimetres, the file's POINT:UNITS) and frames where the prop was not
tracked are NaN. The synthetic prop take (``datasets-synthetic/prop-and-face``) is
processed twice: with its 5-marker definition (tracked in every frame) and with a 3-marker
definition that loses the prop while ``top`` is occluded (frames 480..600).
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

ezc3d = pytest.importorskip("ezc3d")

from test_props import rotation  # noqa: E402

HARNESS = Path(__file__).resolve().parents[1]
SCENE = HARNESS.parent / "datasets-synthetic" / "prop-and-face" / "scene.json"


@pytest.fixture(scope="module")
def synth(solver, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("prop-rotations") / "synth"
    solver.run("synth", "--config", SCENE, "--out", out)
    return out


def csv_rows(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def check_rotations(run: Path) -> tuple[int, int]:
    """Compares the ROTATION section with the poses CSV; returns (tracked, untracked)."""
    c = ezc3d.c3d(str(run / "cleaned.c3d"))
    assert c["parameters"]["POINT"]["UNITS"]["value"][0].strip() == "mm"
    assert list(c["parameters"]["ROTATION"]["LABELS"]["value"]) == ["prop"]
    assert int(c["parameters"]["ROTATION"]["USED"]["value"][0]) == 1
    rot = c["data"]["rotations"]
    frames = c["data"]["points"].shape[2]
    assert rot.shape == (4, 4, 1, frames)
    first = c["header"]["points"]["first_frame"]
    rows = csv_rows(run / "prop_poses.csv")
    assert len(rows) == frames
    tracked = untracked = 0
    for row in rows:
        f = int(row["frame"]) - first
        m = rot[:, :, 0, f]
        if int(row["markers"]) == 0:
            assert np.isnan(m).all(), f"frame {row['frame']}: untracked but not NaN"
            untracked += 1
            continue
        q = np.array([float(row[k]) for k in ("qw", "qx", "qy", "qz")])
        x_mm = np.array([float(row[k]) for k in ("x_m", "y_m", "z_m")]) * 1e3
        want = np.eye(4)
        want[:3, :3] = rotation(q)
        want[:3, 3] = x_mm
        # Relative to each block's scale: the CSV's decimals (1e-8 for the quaternion,
        # 1 µm for the position) and float32 in the file are far below 1e-6 of it.
        assert np.abs(m[:3, :3] - want[:3, :3]).max() <= 1e-6, f"frame {row['frame']}"
        assert np.abs(m[:3, 3] - want[:3, 3]).max() <= 1e-6 * np.linalg.norm(x_mm), f"frame {row['frame']}"
        assert np.array_equal(m[3], [0, 0, 0, 1]), f"frame {row['frame']}"
        tracked += 1
    return tracked, untracked


def test_rotation_section_equals_the_poses_csv(solver, synth: Path, tmp_path: Path) -> None:
    run = tmp_path / "run"
    solver.run("process", "--config", synth / "process.toml", "--out", run)
    tracked, untracked = check_rotations(run)
    assert tracked > 1000 and untracked == 0


def test_untracked_frames_are_nan(solver, synth: Path, tmp_path: Path) -> None:
    d = json.loads((synth / "prop.json").read_text())
    keep = [d["markers"].index(m) for m in ("grip", "tip", "top")]
    d["markers"] = [d["markers"][i] for i in keep]
    d["marker_in_body_m"] = [d["marker_in_body_m"][i] for i in keep]
    (synth / "prop3.json").write_text(json.dumps(d))
    text = (synth / "process.toml").read_text()
    for old, new in (
        ('definitions = ["prop.json"]', 'definitions = ["prop3.json"]'),
        ('truth = ["truth_prop.csv"]', "truth = []"),
        ("min_markers_search = 4", "min_markers_search = 3"),
    ):
        assert old in text, old
        text = text.replace(old, new)
    config = synth / "process3.toml"
    config.write_text(text)
    run = tmp_path / "run3"
    solver.run("process", "--config", config, "--out", run)
    tracked, untracked = check_rotations(run)
    # `top` is occluded for 1 s (120 frames): a 3-marker prop is lost then.
    assert tracked > 1000 and untracked >= 100
