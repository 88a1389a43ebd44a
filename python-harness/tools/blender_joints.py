"""Imports a skinned, animated GLB (or a BVH) with Blender (``bpy``) and writes, as JSON, the world
position (Blender axes, metres) of every bone's head at every frame, the bone names, the
frame range and the skinned meshes' vertex counts.

Usage: python blender_joints.py FILE.glb|FILE.bvh OUT.json [FPS]   (FPS: scene rate, default 120)
"""

from __future__ import annotations

import json
import os
import sys

import bpy  # type: ignore[import-not-found]


def main() -> None:
    path, out = sys.argv[1], sys.argv[2]
    fps = float(sys.argv[3]) if len(sys.argv) > 3 else 120.0
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    scene.render.fps = int(round(fps))
    scene.render.fps_base = scene.render.fps / fps
    if path.lower().endswith(".bvh"):
        bpy.ops.import_anim.bvh(filepath=path, update_scene_fps=True, update_scene_duration=True)
    else:
        bpy.ops.import_scene.gltf(filepath=path)
    arms = [o for o in bpy.data.objects if o.type == "ARMATURE"]
    if len(arms) != 1:
        print(f"{path}: expected one armature, Blender imported {len(arms)}", file=sys.stderr)
        os._exit(2)
    arm = arms[0]
    action = arm.animation_data.action if arm.animation_data else None
    start, end = (int(round(x)) for x in action.frame_range) if action else (0, 0)
    names = [b.name for b in arm.pose.bones]
    frames = []
    for f in range(start, end + 1):
        scene.frame_set(f)
        frames.append([list(arm.matrix_world @ b.head) for b in arm.pose.bones])
    skinned = [o for o in bpy.data.objects
               if o.type == "MESH" and any(m.type == "ARMATURE" for m in o.modifiers)]
    result = {
        "bones": names,
        "frame_range": [start, end],
        "actions": len(bpy.data.actions),
        "meshes": {o.name: len(o.data.vertices) for o in skinned},
        "heads": frames,
    }
    with open(out, "w") as fh:
        json.dump(result, fh)
    print(f"wrote {out}: {len(names)} bones, frames {start}..{end}", flush=True)


if __name__ == "__main__":
    main()
    os._exit(0)
