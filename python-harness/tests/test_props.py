"""Props in the solved GLB, read by real clients: the synthetic prop take
(``datasets-synthetic/prop-and-face``) processed with the walker's skeleton gives a
``solved.glb`` that the Khronos glTF validator accepts, and Blender imports the prop as an
animated object whose pose matches ``prop_poses.csv`` frame by frame (float32 precision).
The clients are installed as for ``test_skeleton_exports.py``.
"""

from __future__ import annotations

import csv
import json
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from test_skeleton_exports import blender_python

HARNESS = Path(__file__).resolve().parents[1]
SCENE = HARNESS.parent / "datasets-synthetic" / "prop-and-face" / "scene.json"
FRAMES = (0, 1, 480, 530, 1199)  # 480..600 is the occlusion of `top`


@pytest.fixture(scope="module")
def run_out(solver, tmp_path_factory) -> Path:
    base = tmp_path_factory.mktemp("props")
    synth = base / "synth"
    solver.run("synth", "--config", SCENE, "--out", synth)
    for f in ("prop.json", "process.toml", "truth_prop.csv"):
        assert (synth / f).is_file(), f
    # The walker's skeleton: the demo writes it (any duration: the body is the same).
    short = base / "short.json"
    short.write_text(json.dumps({"seed": 1, "duration_secs": 1.0}))
    demo = base / "demo"
    solver.run("demo", "--config", short, "--out", demo)
    # Labelled reconstruction names the body's markers for the solve; the prop's points are
    # still found by their pattern and taken out first.
    config = synth / "process_labelled.toml"
    config.write_text((synth / "process.toml").read_text().replace('mode = "unlabelled"', 'mode = "labelled"'))
    out = base / "run"
    solver.run("process", "--config", config, "--skeleton", demo / "skeleton.json", "--out", out)
    return out


def poses(out: Path) -> dict[int, dict[str, np.ndarray]]:
    rows: dict[int, dict[str, np.ndarray]] = {}
    with open(out / "prop_poses.csv", newline="") as fh:
        for row in csv.DictReader(fh):
            if int(row["markers"]) == 0:
                continue
            rows[int(row["frame"])] = {
                "x": np.array([float(row[k]) for k in ("x_m", "y_m", "z_m")]),
                "q": np.array([float(row[k]) for k in ("qw", "qx", "qy", "qz")]),
            }
    return rows


def rotation(q_wxyz: np.ndarray) -> np.ndarray:
    w, x, y, z = q_wxyz / np.linalg.norm(q_wxyz)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def test_report_has_the_prop_within_its_bound(run_out: Path) -> None:
    report = json.loads((run_out / "report.json").read_text())
    (prop,) = report["rigid_bodies"]
    assert prop["name"] == "prop"
    assert prop["frames_tracked"] == report["input"]["frames"]
    assert prop["rotation_rmse_deg"] <= 1.1 * prop["rotation_crlb_deg"]
    assert prop["position_rmse_mm"] <= 1.1 * prop["position_crlb_mm"]


def validate(glb: Path) -> None:
    node = shutil.which("node")
    base = Path(os.environ.get("GLTF_VALIDATOR_DIR", HARNESS))
    if node is None or not (base / "node_modules" / "gltf-validator").is_dir():
        pytest.fail(f"gltf-validator not installed: run `npm ci --prefix {HARNESS}` (needs node)")
    env = dict(os.environ, NODE_PATH=str(base / "node_modules"))
    done = subprocess.run(
        [node, str(HARNESS / "tools" / "gltf_validate.js"), str(glb)],
        capture_output=True, text=True, check=False, env=env,
    )
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout)
    assert report["errors"] == 0, report["messages"]
    assert report["warnings"] == 0, report["messages"]


def test_khronos_validator_accepts_the_solved_glb_with_the_prop(run_out: Path) -> None:
    validate(run_out / "solved.glb")


def test_khronos_validator_accepts_props_glb_without_a_skeleton(solver, run_out: Path) -> None:
    # The fixture's synthetic take, processed as synth configured it (no skeleton).
    synth = run_out.parent / "synth"
    out = run_out.parent / "bare"
    solver.run("process", "--config", synth / "process.toml", "--out", out)
    assert not (out / "solved.glb").exists()
    validate(out / "props.glb")


def test_blender_animates_the_prop_as_the_poses_csv_says(run_out: Path) -> None:
    py = blender_python()
    if py is None:
        pytest.fail(
            f"bpy not installed: `pip install -r {HARNESS / 'requirements-blender.txt'}` "
            "(Python 3.11) or set BLENDER_PYTHON"
        )
    done = subprocess.run(
        [py, str(HARNESS / "tools" / "blender_props.py"), str(run_out / "solved.glb"), "120", "prop",
         *map(str, FRAMES)],
        capture_output=True, text=True, check=False,
    )
    assert done.returncode == 0, done.stderr[-4000:]
    line = next(ln for ln in done.stdout.splitlines() if ln.startswith("RESULT "))
    result = json.loads(line[len("RESULT "):])
    assert result["animated"], result["objects"]
    # The skeleton is kept beside the prop (as empties or an armature).
    assert len(result["objects"]) > 1, result["objects"]
    ours = poses(run_out)
    # Blender turns glTF's Y up into its Z up; against our world that is a quarter turn
    # about Z: ours = Rz(90°) · blender.
    rz = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    for f in FRAMES:
        got = result["poses"][str(f)]
        x = rz @ np.array(got["position"])
        r = rz @ rotation(np.array(got["quaternion_wxyz"])) @ rz.T
        assert np.linalg.norm(x - ours[f]["x"]) < 1e-5, (f, x, ours[f]["x"])
        assert np.abs(r - rotation(ours[f]["q"])).max() < 1e-5, (f, r, rotation(ours[f]["q"]))
