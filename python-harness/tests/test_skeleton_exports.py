"""Real clients read the demo's solved skeleton: the Khronos glTF validator accepts
``solved.glb`` and Blender imports ``solved.bvh`` and ``solved.glb`` with the right bone count,
frame range and joint positions (within 1 mm of ours, ``solved_joints.csv``).

`tests/run.sh` installs both clients: ``npm ci --prefix python-harness`` (pinned
``gltf-validator``, or point ``GLTF_VALIDATOR_DIR`` at a folder holding its ``node_modules``) and
``pip install -r python-harness/requirements-blender.txt`` (``bpy``, Python 3.11; or point
``BLENDER_PYTHON`` at an interpreter that has it). A test whose client is absent fails with
that instruction.
"""

from __future__ import annotations

import csv
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

HARNESS = Path(__file__).resolve().parents[1]
FRAMES = (0, 600, 1199)


@pytest.fixture(scope="module")
def demo_out(solver, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("demo")
    solver.run("demo", "--out", out)
    for f in ("solved.bvh", "solved.glb", "solved_joints.csv", "skeleton.json"):
        assert (out / f).is_file(), f
    return out


def our_joints(out: Path) -> dict[int, dict[str, np.ndarray]]:
    joints: dict[int, dict[str, np.ndarray]] = {}
    with open(out / "solved_joints.csv", newline="") as fh:
        for row in csv.DictReader(fh):
            f = int(row["frame"])
            p = np.array([float(row["x_m"]), float(row["y_m"]), float(row["z_m"])])
            joints.setdefault(f, {})[row["joint"]] = p
    return joints


def test_khronos_validator_reports_no_errors(demo_out: Path) -> None:
    node = shutil.which("node")
    base = Path(os.environ.get("GLTF_VALIDATOR_DIR", HARNESS))
    if node is None or not (base / "node_modules" / "gltf-validator").is_dir():
        pytest.fail(f"gltf-validator not installed: run `npm ci --prefix {HARNESS}` (needs node)")
    env = dict(os.environ, NODE_PATH=str(base / "node_modules"))
    done = subprocess.run(
        [node, str(HARNESS / "tools" / "gltf_validate.js"), str(demo_out / "solved.glb")],
        capture_output=True, text=True, check=False, env=env,
    )
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout)
    assert report["errors"] == 0, report["messages"]
    assert report["warnings"] == 0, report["messages"]


def blender_python() -> str | None:
    for py in (os.environ.get("BLENDER_PYTHON"), sys.executable):
        if py and subprocess.run([py, "-c", "import bpy"], capture_output=True, check=False).returncode == 0:
            return py
    return None


def test_blender_imports_bvh_and_glb_with_our_joint_positions(demo_out: Path) -> None:
    py = blender_python()
    if py is None:
        pytest.fail(
            f"bpy not installed: `pip install -r {HARNESS / 'requirements-blender.txt'}` "
            "(Python 3.11) or set BLENDER_PYTHON"
        )
    done = subprocess.run(
        [py, str(HARNESS / "tools" / "blender_import.py"), str(demo_out), *map(str, FRAMES)],
        capture_output=True, text=True, check=False,
    )
    assert done.returncode == 0, done.stderr[-4000:]
    line = next(ln for ln in done.stdout.splitlines() if ln.startswith("RESULT "))
    result = json.loads(line[len("RESULT "):])
    skeleton = json.loads((demo_out / "skeleton.json").read_text())
    segments = [s["name"] for s in skeleton["segments"]]
    frames = len(our_joints(demo_out))
    ours = our_joints(demo_out)

    bvh = result["bvh"]
    assert bvh["bones"] == len(segments)
    assert bvh["frame_range"] == [1.0, float(frames)]
    glb = result["glb"]
    assert glb["frame_range"] == [0.0, float(frames - 1)]
    # solved.glb carries a skin: Blender makes one armature whose bones are our segments
    # (plus an `_end` bone per end site) and one skinned preview mesh.
    assert glb["armatures"] == 1, glb["objects"]
    bones = glb["bones"]
    assert set(segments) <= set(bones), sorted(set(segments) - set(bones))
    extra = [b for b in bones if b not in segments]
    assert all(b.endswith("_end") and b[: -len("_end")] in segments for b in extra), extra
    assert glb["meshes"] == 1

    # Blender converts Y up to its Z up as (x, y, z)_yup -> (x, -z, y); ours is (z, x, y).
    def to_ours(b: list[float]) -> np.ndarray:
        return np.array([-b[1], b[0], b[2]])

    for f in FRAMES:
        for name in segments:
            want = ours[f][name]
            got_bvh = to_ours(bvh["joints"][str(f)][name])
            got_glb = to_ours(glb["joints"][str(f)][name])
            assert np.linalg.norm(got_bvh - want) < 1e-3, (f, name, got_bvh, want)
            assert np.linalg.norm(got_glb - want) < 1e-3, (f, name, got_glb, want)

    # The preview mesh deforms: beyond following the hips, its vertices move between frames
    # (limbs swing), and it stays on the skeleton (every vertex within 0.25 m of a joint).
    a, b = FRAMES[0], FRAMES[1]
    va = np.array(glb["mesh_vertices"][str(a)])
    vb = np.array(glb["mesh_vertices"][str(b)])
    assert va.shape == vb.shape and len(va) > 100
    hips = lambda f: np.array(glb["joints"][str(f)]["Hips"])  # noqa: E731
    moved = np.linalg.norm((vb - hips(b)) - (va - hips(a)), axis=1)
    print(f"preview mesh: {len(va)} vertices; relative to the hips they move up to "
          f"{1e3 * moved.max():.0f} mm between frames {a} and {b}")
    assert moved.max() > 0.05, moved.max()
    for f, v in ((a, va), (b, vb)):
        js = np.array(list(glb["joints"][str(f)].values()))
        nearest = np.min(np.linalg.norm(v[:, None, :] - js[None, :, :], axis=2), axis=1)
        assert nearest.max() < 0.25, (f, nearest.max())


#: The root offset of the issue's report: a skeleton whose root joint sits 1.015 m up.
ROOT_OFFSET_M = (0.0, 0.0, 1.015)


def run_blender(py: str, out: Path) -> dict:
    done = subprocess.run(
        [py, str(HARNESS / "tools" / "blender_import.py"), str(out), *map(str, FRAMES)],
        capture_output=True, text=True, check=False,
    )
    assert done.returncode == 0, done.stderr[-4000:]
    line = next(ln for ln in done.stdout.splitlines() if ln.startswith("RESULT "))
    return json.loads(line[len("RESULT "):])


def test_blender_places_a_bvh_whose_root_has_an_offset(solver, demo_out: Path, tmp_path) -> None:
    """A skeleton with its root joint 1.015 m off the root segment's origin: Blender reads the
    BVH root position channel as the root's absolute position (not added to OFFSET), so the
    joints must land where our forward kinematics puts them."""
    py = blender_python()
    if py is None:
        pytest.fail(
            f"bpy not installed: `pip install -r {HARNESS / 'requirements-blender.txt'}` "
            "(Python 3.11) or set BLENDER_PYTHON"
        )
    skeleton = json.loads((demo_out / "skeleton.json").read_text())
    root = next(s for s in skeleton["segments"] if s.get("parent") is None)
    root["joint"]["offset_m"] = list(ROOT_OFFSET_M)
    path = tmp_path / "skeleton_offset.json"
    path.write_text(json.dumps(skeleton))
    out = tmp_path / "solved"
    solver.run("solve", "--markers", demo_out / "cleaned.c3d", "--skeleton", path, "--out", out)
    bvh_text = (out / "solved.bvh").read_text()
    # The root OFFSET is written (Y up): the case that hid the bug is a zero offset.
    assert "OFFSET 0 1.015 0" in bvh_text.split("MOTION")[0].splitlines()[3]

    result = run_blender(py, out)
    ours = our_joints(out)
    segments = [s["name"] for s in skeleton["segments"]]

    def to_ours(b: list[float]) -> np.ndarray:
        return np.array([-b[1], b[0], b[2]])

    errors_mm = []
    for f in FRAMES:
        for name in segments:
            got = to_ours(result["bvh"]["joints"][str(f)][name])
            errors_mm.append(1e3 * float(np.linalg.norm(got - ours[f][name])))
    worst = max(errors_mm)
    print(f"Blender BVH joint error with a root offset of 1.015 m: max {worst:.4f} mm "
          f"over {len(errors_mm)} joints")
    assert worst < 1.0, f"Blender puts joints up to {worst:.1f} mm from ours"


def run_script(py: str, *args: object) -> dict:
    done = subprocess.run(
        [py, *map(str, args)], capture_output=True, text=True, check=False,
    )
    assert done.returncode == 0, done.stderr[-4000:]
    line = next(ln for ln in done.stdout.splitlines() if ln.startswith("RESULT "))
    return json.loads(line[len("RESULT "):])


@pytest.mark.parametrize("source", ["solved.glb", "solved.bvh"])
def test_fbx_from_the_script_reimports_with_our_bones_and_frames(demo_out: Path, tmp_path, source) -> None:
    """tools/to_fbx.py converts solved.glb / solved.bvh to FBX; Blender imports the FBX back
    with the same bone names and frame count (and, from the GLB, the skinned preview mesh)."""
    py = blender_python()
    if py is None:
        pytest.fail(
            f"bpy not installed: `pip install -r {HARNESS / 'requirements-blender.txt'}` "
            "(Python 3.11) or set BLENDER_PYTHON"
        )
    fbx = tmp_path / (Path(source).stem + ".fbx")
    wrote = run_script(py, HARNESS / "tools" / "to_fbx.py", demo_out / source, fbx)
    assert fbx.is_file() and not list(tmp_path.glob("*.tmp.fbx"))
    back = run_script(py, HARNESS / "tools" / "to_fbx.py", "--inspect", fbx)
    frames = len(our_joints(demo_out))
    segments = [s["name"] for s in json.loads((demo_out / "skeleton.json").read_text())["segments"]]
    print(f"{source} -> FBX: {len(back['bones'])} bones, {back['frames']} frames, "
          f"{back['meshes']} meshes")
    assert back["bones"] == wrote["bones"]
    assert set(segments) <= set(back["bones"])
    assert back["frames"] == wrote["frames"] == frames
    if source.endswith(".glb"):
        assert back["meshes"] == 1


def test_solve_glb_markers_draws_the_markers_where_the_take_has_them(solver, demo_out: Path, tmp_path) -> None:
    """`solve --glb-markers`: solved.glb also holds the markers as animated points; the
    validator stays clean and Blender puts each marker where cleaned.c3d has it (within 1 mm),
    hidden (scale 0) where the take has no sample."""
    import ezc3d

    py = blender_python()
    if py is None:
        pytest.fail(
            f"bpy not installed: `pip install -r {HARNESS / 'requirements-blender.txt'}` "
            "(Python 3.11) or set BLENDER_PYTHON"
        )
    out = tmp_path / "solved"
    solver.run("solve", "--markers", demo_out / "cleaned.c3d", "--skeleton",
               demo_out / "skeleton.json", "--out", out, "--glb-markers")
    node = shutil.which("node")
    base = Path(os.environ.get("GLTF_VALIDATOR_DIR", HARNESS))
    env = dict(os.environ, NODE_PATH=str(base / "node_modules"))
    done = subprocess.run(
        [node or "node", str(HARNESS / "tools" / "gltf_validate.js"), str(out / "solved.glb")],
        capture_output=True, text=True, check=False, env=env,
    )
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout)
    assert (report["errors"], report["warnings"]) == (0, 0), report["messages"]

    c3d = ezc3d.c3d(str(demo_out / "cleaned.c3d"))
    labels = c3d["parameters"]["POINT"]["LABELS"]["value"]
    points = c3d["data"]["points"]  # 4 x markers x frames, mm
    residual = c3d["data"]["meta_points"]["residuals"]  # 1 x markers x frames
    skeleton = json.loads((demo_out / "skeleton.json").read_text())
    names = [m["name"] for m in skeleton["markers"]]
    glb = run_blender(py, out)["glb"]
    errors_mm, hidden, compared = [], 0, 0
    for f in FRAMES:
        shown = glb["markers"][str(f)]
        assert set(names) <= set(shown), sorted(set(names) - set(shown))
        for name in names:
            if name not in labels:
                continue
            i = labels.index(name)
            x, y, z, scale = shown[name]
            if residual[0, i, f] < 0:
                assert scale == 0.0, (f, name, scale)
                hidden += 1
                continue
            want = points[:3, i, f] / 1000.0
            got = np.array([-y, x, z])
            errors_mm.append(1e3 * float(np.linalg.norm(got - want)))
            assert scale == 1.0, (f, name, scale)
            compared += 1
    print(f"solved.glb markers: {compared} samples within {max(errors_mm):.4f} mm of cleaned.c3d, "
          f"{hidden} missing ones hidden")
    assert compared > 0 and max(errors_mm) < 1.0
