"""Converts our solved.glb or solved.bvh (or a retargeted GLB) to FBX for Maya, MotionBuilder
and Unreal, through Blender (PyPI ``bpy`` 4.2, or Blender's own Python).

Usage: python to_fbx.py IN.glb|IN.gltf|IN.bvh OUT.fbx [--fps HZ]
       python to_fbx.py --inspect FILE.fbx   (prints bone names and frame count as JSON)

The FBX holds the armature (bones named as ours), its skinned meshes when the input has any
(the preview mesh of solved.glb, a retargeted character's meshes) and one baked take with a
key on every frame. Axes: FBX's usual -Z forward, Y up; units metres (unit scale 1). BVH input
keeps the BVH's frame rate; GLB input takes ``--fps`` (default: the rate in the sibling
solved.bvh when there is one, else 60 Hz) so that frames land on whole numbers.
"""

from __future__ import annotations

import json
import os
import re
import sys
from pathlib import Path

import bpy  # type: ignore[import-not-found]


def fail(msg: str) -> None:
    print(f"to_fbx: {msg}", file=sys.stderr, flush=True)
    os._exit(2)


def bvh_rate_hz(path: Path) -> float | None:
    try:
        text = path.read_text(errors="replace")
    except OSError:
        return None
    m = re.search(r"Frame Time:\s*([0-9.eE+-]+)", text)
    if not m or float(m.group(1)) <= 0:
        return None
    return 1.0 / float(m.group(1))


def armature_action(arm) -> object | None:
    ad = arm.animation_data
    return ad.action if ad else None


def convert(src: Path, dst: Path, fps: float | None) -> dict:
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    ext = src.suffix.lower()
    if ext == ".bvh":
        bpy.ops.import_anim.bvh(filepath=str(src), update_scene_fps=True, update_scene_duration=True)
    elif ext in (".glb", ".gltf"):
        rate = fps or bvh_rate_hz(src.with_name("solved.bvh")) or 60.0
        scene.render.fps = int(round(rate))
        scene.render.fps_base = scene.render.fps / rate
        bpy.ops.import_scene.gltf(filepath=str(src))
    else:
        fail(f"{src}: expected a .glb, .gltf or .bvh file")
    arms = [o for o in bpy.data.objects if o.type == "ARMATURE"]
    if len(arms) != 1:
        fail(f"{src}: expected one armature, Blender imported {len(arms)}")
    arm = arms[0]
    # The glTF importer adds unparented display shapes for bones; they are not the character.
    for o in list(bpy.data.objects):
        if o.type == "MESH" and o.parent is None and not any(m.type == "ARMATURE" for m in o.modifiers):
            bpy.data.objects.remove(o, do_unlink=True)
    action = armature_action(arm)
    if action is None:
        fail(f"{src}: the armature has no animation")
    start, end = (int(round(x)) for x in action.frame_range)
    scene.frame_start, scene.frame_end = start, end
    tmp = dst.with_name(dst.name + ".tmp.fbx")
    bpy.ops.export_scene.fbx(
        filepath=str(tmp),
        use_selection=False,
        object_types={"ARMATURE", "MESH"},
        add_leaf_bones=False,
        bake_anim=True,
        bake_anim_use_all_bones=True,
        bake_anim_use_nla_strips=False,
        bake_anim_use_all_actions=False,
        bake_anim_force_startend_keying=True,
        bake_anim_step=1.0,
        bake_anim_simplify_factor=0.0,
        apply_unit_scale=True,
        axis_forward="-Z",
        axis_up="Y",
    )
    os.replace(tmp, dst)
    return {
        "bones": [b.name for b in arm.data.bones],
        "frames": end - start + 1,
        "meshes": sum(1 for o in bpy.data.objects if o.type == "MESH"),
    }


def inspect(path: Path) -> dict:
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.import_scene.fbx(filepath=str(path))
    arms = [o for o in bpy.data.objects if o.type == "ARMATURE"]
    if len(arms) != 1:
        fail(f"{path}: expected one armature, Blender imported {len(arms)}")
    action = armature_action(arms[0])
    start, end = (int(round(x)) for x in action.frame_range) if action else (0, -1)
    return {
        "bones": [b.name for b in arms[0].data.bones],
        "frames": end - start + 1,
        "meshes": sum(1 for o in bpy.data.objects if o.type == "MESH"),
    }


def main() -> None:
    args = sys.argv[1:]
    if len(args) == 2 and args[0] == "--inspect":
        print("RESULT " + json.dumps(inspect(Path(args[1]))), flush=True)
        return
    fps = None
    if "--fps" in args:
        i = args.index("--fps")
        try:
            fps = float(args[i + 1])
        except (IndexError, ValueError):
            fail("--fps needs a number (Hz)")
        del args[i : i + 2]
    if len(args) != 2:
        fail(__doc__.split("\n\n")[1])
    src, dst = Path(args[0]), Path(args[1])
    if not src.is_file():
        fail(f"{src}: no such file")
    result = convert(src, dst, fps)
    print(f"wrote {dst} ({len(result['bones'])} bones, {result['frames']} frames, "
          f"{result['meshes']} meshes)", flush=True)
    print("RESULT " + json.dumps(result), flush=True)


if __name__ == "__main__":
    main()
    # bpy 4.2 can crash while tearing down at interpreter exit; the result is out already.
    os._exit(0)
