"""Faces in the head GLB, read by real clients: the synthetic take of
``datasets-synthetic/prop-and-face`` processed as ``synth`` configured it gives
``head.glb`` (the head with a morph-target ``weights`` animation) and ``face_weights.csv``.
The Khronos glTF validator accepts the GLB, and Blender imports the head with 12 animated
shape keys whose values match the CSV frame by frame (within 1e-4). The clients are
installed as for ``test_skeleton_exports.py``.
"""

from __future__ import annotations

import csv
import json
import subprocess
from pathlib import Path

import pytest

from test_props import validate
from test_skeleton_exports import blender_python

HARNESS = Path(__file__).resolve().parents[1]
SCENE = HARNESS.parent / "datasets-synthetic" / "prop-and-face" / "scene.json"
FRAMES = (0, 1, 250, 600, 901, 1199)


@pytest.fixture(scope="module")
def run_out(solver, tmp_path_factory) -> Path:
    base = tmp_path_factory.mktemp("face")
    synth = base / "synth"
    solver.run("synth", "--config", SCENE, "--out", synth)
    for f in ("head.glb", "face.json", "face_markers.c3d", "truth_face.csv", "process.toml"):
        assert (synth / f).is_file(), f
    out = base / "run"
    solver.run("process", "--config", synth / "process.toml", "--out", out)
    return out


def weights(out: Path) -> tuple[list[str], dict[int, dict[str, float]]]:
    with open(out / "face_weights.csv", newline="") as fh:
        reader = csv.DictReader(fh)
        shapes = [c for c in reader.fieldnames or [] if c not in ("frame", "time_s", "marker_rms_mm")]
        rows = {int(r["frame"]): {s: float(r[s]) for s in shapes} for r in reader if r[shapes[0]]}
    return shapes, rows


def test_report_has_the_face_within_its_targets(run_out: Path) -> None:
    report = json.loads((run_out / "report.json").read_text())
    face = report["face"]
    assert face["shapes"] == 12 and face["markers"] == 40
    assert face["frames_solved"] == report["input"]["frames"]
    assert face["weights_rmse"] <= 0.02
    # 0.2 mm per axis: a marker's 3D residual has RMS 0.2·√3 mm less the fit's 18 of 120
    # degrees of freedom.
    assert face["marker_rms_mm"] <= 1.1 * 0.2 * 3 ** 0.5 * (102 / 120) ** 0.5


def test_khronos_validator_accepts_the_head_glb(run_out: Path) -> None:
    validate(run_out / "head.glb")


def test_blender_animates_12_shape_keys_as_the_weights_csv_says(run_out: Path) -> None:
    py = blender_python()
    if py is None:
        pytest.fail(
            f"bpy not installed: `pip install -r {HARNESS / 'requirements-blender.txt'}` "
            "(Python 3.11) or set BLENDER_PYTHON"
        )
    done = subprocess.run(
        [py, str(HARNESS / "tools" / "blender_face.py"), str(run_out / "head.glb"), "120",
         *map(str, FRAMES)],
        capture_output=True, text=True, check=False,
    )
    assert done.returncode == 0, done.stderr[-4000:]
    line = next(ln for ln in done.stdout.splitlines() if ln.startswith("RESULT "))
    result = json.loads(line[len("RESULT "):])
    assert len(result["meshes"]) == 1, result["objects"]
    (head,) = result["meshes"].values()
    shapes, ours = weights(run_out)
    assert head["animated"]
    assert head["shape_keys"] == shapes and len(shapes) == 12
    for f in FRAMES:
        got = head["values"][str(f)]
        for s in shapes:
            assert abs(got[s] - ours[f][s]) < 1e-4, (f, s, got[s], ours[f][s])
