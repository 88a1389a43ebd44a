"""`capture-solver retarget` onto a character built here with Blender
(``tools/make_test_character.py``: Mixamo names, an A-pose rest, every bone rolled, legs 20 %
longer with the thigh gaining more than the shin), and onto that character's skeleton as a
BVH target. Sources: the demo's solved.glb and a synthetic walk with planted feet on our
skeleton (``tools/make_test_walk.py``).

Checked: the Khronos glTF validator on the character and the retargeted GLB (0 errors,
0 warnings); the retargeted GLB keeps the character byte for byte (its binary chunk is a
prefix of the new one, every JSON entry but the appended accessors, buffer views and the one
added animation is equal); Blender imports it, and in the hips' frame the target's hips→ankle
and hips→wrist directions stay within 5° of the source's; during each of the source's foot
contacts the target's ankle moves at most 5 mm (and without the foot lock it slides, so the
test can fail); the mapping is printed and written.
"""

from __future__ import annotations

import json
import struct
import subprocess
from pathlib import Path

import numpy as np
import pytest

from test_skeleton_exports import HARNESS, blender_python, demo_out  # noqa: F401  (fixture)

RATE_HZ = 120.0
MAX_DIRECTION_DEG = 5.0
MAX_SLIDE_MM = 5.0


def need_blender() -> str:
    py = blender_python()
    if py is None:
        pytest.fail(
            f"bpy not installed: `pip install -r {HARNESS / 'requirements-blender.txt'}` "
            "(Python 3.11) or set BLENDER_PYTHON"
        )
    return py


def run(cmd: list, what: str) -> str:
    done = subprocess.run([str(c) for c in cmd], capture_output=True, text=True, check=False)
    assert done.returncode == 0, f"{what}: {done.stderr[-4000:]}"
    return done.stdout


def validate(path: Path) -> dict:
    import os
    import shutil

    node = shutil.which("node")
    base = Path(os.environ.get("GLTF_VALIDATOR_DIR", HARNESS))
    if node is None or not (base / "node_modules" / "gltf-validator").is_dir():
        pytest.fail(f"gltf-validator not installed: run `npm ci --prefix {HARNESS}` (needs node)")
    env = dict(os.environ, NODE_PATH=str(base / "node_modules"))
    done = subprocess.run(
        [node, str(HARNESS / "tools" / "gltf_validate.js"), str(path)],
        capture_output=True, text=True, check=False, env=env,
    )
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout)


def glb_chunks(path: Path) -> tuple[dict, bytes]:
    data = path.read_bytes()
    magic, _, _ = struct.unpack_from("<4sII", data, 0)
    assert magic == b"glTF"
    off, js, bin_ = 12, None, b""
    while off < len(data):
        length, kind = struct.unpack_from("<I4s", data, off)
        chunk = data[off + 8 : off + 8 + length]
        if kind == b"JSON":
            js = json.loads(chunk)
        elif kind == b"BIN\x00":
            bin_ = chunk
        off += 8 + length
    assert js is not None
    return js, bin_


def joints(py: str, path: Path, out: Path) -> dict[str, np.ndarray]:
    """Bone head positions per frame from Blender, in our axes (Z up, X forward)."""
    run([py, HARNESS / "tools" / "blender_joints.py", path, out, RATE_HZ], f"Blender import of {path}")
    h = json.loads(out.read_text())
    heads = np.array(h["heads"])
    ours = np.stack([-heads[..., 1], heads[..., 0], heads[..., 2]], axis=-1)
    return {n.removeprefix("mixamorig:"): ours[:, i] for i, n in enumerate(h["bones"])}


def root_frame(left: np.ndarray, right: np.ndarray, hips: np.ndarray, chest: np.ndarray) -> np.ndarray:
    """Per frame, rows = the hips' axes (left, forward, up) from joint positions."""
    x = left - right
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    up = chest - hips
    z = up - np.sum(up * x, axis=1, keepdims=True) * x
    z /= np.linalg.norm(z, axis=1, keepdims=True)
    return np.stack([x, np.cross(z, x), z], axis=1)


def directions(frame: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    v = b - a
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    return np.einsum("fij,fj->fi", frame, v)


def contacts(track: np.ndarray, height_m: float = 0.02, speed_mps: float = 0.1) -> list[tuple[int, int]]:
    """The source's foot contacts: runs of at least 10 frames low (within `height_m` of the
    lowest) and slow (forward difference under `speed_mps`)."""
    speed = np.linalg.norm(np.diff(track, axis=0), axis=1) * RATE_HZ
    speed = np.r_[speed, speed[-1]]
    down = (track[:, 2] < track[:, 2].min() + height_m) & (speed < speed_mps)
    runs, f = [], 0
    while f < len(down):
        if down[f]:
            s = f
            while f < len(down) and down[f]:
                f += 1
            if f - s >= 10:
                runs.append((s, f))
        else:
            f += 1
    return runs


@pytest.fixture(scope="module")
def built(solver, demo_out: Path, tmp_path_factory) -> dict:  # noqa: F811
    py = need_blender()
    d = tmp_path_factory.mktemp("retarget")
    character = d / "character.glb"
    run([py, HARNESS / "tools" / "make_test_character.py", character], "building the character")
    walk = d / "walk.bvh"
    run([py, HARNESS / "tools" / "make_test_walk.py", demo_out / "solved.bvh", walk], "writing the walk")
    said = {}
    for name, source, extra in (
        ("walk", walk, []),
        ("walk_free", walk, ["--no-foot-lock"]),
        ("solved", demo_out / "solved.glb", []),
    ):
        said[name] = solver.run("retarget", "--source", source, "--target", character,
                                "--out", d / name, *extra)
    # A BVH target: the character's skeleton as retarget wrote it (A-pose rest, Mixamo names).
    said["walk_bvh"] = solver.run("retarget", "--source", walk, "--target",
                                  d / "walk" / "retargeted.bvh", "--out", d / "walk_bvh")
    return {"py": py, "dir": d, "character": character, "walk": walk, "said": said}


def test_character_and_retargeted_glbs_pass_the_khronos_validator(built: dict) -> None:
    for path in (built["character"], built["dir"] / "walk" / "retargeted.glb",
                 built["dir"] / "solved" / "retargeted.glb"):
        report = validate(path)
        assert report["errors"] == 0, (path, report["messages"])
        assert report["warnings"] == 0, (path, report["messages"])


def test_retargeted_glb_keeps_the_character_byte_for_byte(built: dict) -> None:
    before_json, before_bin = glb_chunks(built["character"])
    for name in ("walk", "solved"):
        after_json, after_bin = glb_chunks(built["dir"] / name / "retargeted.glb")
        assert after_bin[: len(before_bin)] == before_bin
        for key in set(before_json) | set(after_json):
            if key in ("accessors", "bufferViews", "animations"):
                old, new = before_json.get(key, []), after_json[key]
                assert new[: len(old)] == old, key
                assert len(new) > len(old), key
            elif key == "buffers":
                old, new = before_json[key], after_json[key]
                assert [{k: v for k, v in b.items() if k != "byteLength"} for b in old] == [
                    {k: v for k, v in b.items() if k != "byteLength"} for b in new]
            else:
                assert after_json.get(key) == before_json.get(key), key
        assert len(after_json["animations"]) == len(before_json.get("animations", [])) + 1
        # Every mesh accessor's bytes, read through the new file's views, are the old ones.
        views = after_json["bufferViews"]
        for mesh in after_json["meshes"]:
            for prim in mesh["primitives"]:
                for acc in [*prim["attributes"].values(), prim.get("indices")]:
                    if acc is None:
                        continue
                    v = views[after_json["accessors"][acc]["bufferView"]]
                    lo, hi = v.get("byteOffset", 0), v.get("byteOffset", 0) + v["byteLength"]
                    assert after_bin[lo:hi] == before_bin[lo:hi]


def test_mapping_is_found_by_name_and_printed(built: dict) -> None:
    said = built["said"]["walk"]
    for line in ("mixamorig:LeftUpLeg", "<- LeftHip", "mixamorig:Spine2", "<- Chest2"):
        assert line in said, said
    report = json.loads((built["dir"] / "walk" / "retarget.json").read_text())
    pairs = {p["target"]: p["source"] for p in report["mapping"]}
    assert pairs["mixamorig:LeftForeArm"] == "LeftElbow"
    assert "mixamorig:LeftShoulder" not in pairs  # Mixamo's clavicle: ours has none
    assert len(pairs) == 18
    assert abs(report["report"]["leg_scale"] - 0.986 / 0.82) < 1e-3


@pytest.mark.parametrize("target", ["retargeted.glb", "bvh target: retargeted.bvh"])
def test_end_effectors_follow_and_feet_stay_planted(built: dict, target: str) -> None:
    py, d = built["py"], built["dir"]
    src = joints(py, built["walk"], d / "walk_joints.json")
    if target.startswith("bvh"):
        assert not (d / "walk_bvh" / "retargeted.glb").exists()
        tgt = joints(py, d / "walk_bvh" / "retargeted.bvh", d / "walk_bvh_target.json")
        assert len(tgt) == 27, sorted(tgt)
    else:
        tgt = joints(py, d / "walk" / "retargeted.glb", d / "walk_target.json")
    free = joints(py, d / "walk_free" / "retargeted.glb", d / "walk_free.json")
    frames = len(src["Hips"])
    assert len(tgt["Hips"]) == frames

    fs = root_frame(src["LeftHip"], src["RightHip"], src["Hips"], src["Chest2"])
    ft = root_frame(tgt["LeftUpLeg"], tgt["RightUpLeg"], tgt["Hips"], tgt["Spine2"])
    worst = {}
    for label, s_joint, t_joint in (
        ("left ankle", "LeftAnkle", "LeftFoot"), ("right ankle", "RightAnkle", "RightFoot"),
        ("left wrist", "LeftWrist", "LeftHand"), ("right wrist", "RightWrist", "RightHand"),
    ):
        ds = directions(fs, src["Hips"], src[s_joint])
        dt = directions(ft, tgt["Hips"], tgt[t_joint])
        angle = np.degrees(np.arccos(np.clip(np.sum(ds * dt, axis=1), -1.0, 1.0)))
        worst[label] = float(angle.max())
    print(f"{target}: hips->end effector direction, target vs source, max over frames (deg): "
          + ", ".join(f"{k} {v:.2f}" for k, v in worst.items()))
    assert max(worst.values()) < MAX_DIRECTION_DEG, worst

    slides, free_slides, count = [], [], 0
    for s_joint, t_joint in (("LeftAnkle", "LeftFoot"), ("RightAnkle", "RightFoot")):
        for a, b in contacts(src[s_joint]):
            count += 1
            for out, pose in ((slides, tgt), (free_slides, free)):
                q = pose[t_joint][a:b]
                out.append(1e3 * float(np.max(np.linalg.norm(q - q[0], axis=1))))
    # Feet on the floor: in contact, the target's ankle is as high as in its bind pose (the
    # character's ankle height, 1.2 x 0.06 m), within 1 cm.
    ankle_rest_m = 1.2 * 0.06
    lows = [float(tgt[j][:, 2].min()) for j in ("LeftFoot", "RightFoot")]
    print(f"target ankle lowest heights {lows} m (rest {ankle_rest_m} m)")
    assert all(abs(z - ankle_rest_m) < 0.01 for z in lows), lows
    print(f"{count} foot contacts; target ankle slide per contact: max {max(slides):.2f} mm "
          f"(without the foot lock: max {max(free_slides):.1f} mm)")
    assert count >= 6
    assert max(slides) <= MAX_SLIDE_MM, slides
    # Without the lock the longer, differently proportioned legs do slide: the test can fail.
    assert max(free_slides) > 2 * MAX_SLIDE_MM, free_slides
