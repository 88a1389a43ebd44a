"""Imports solved.bvh and solved.glb with Blender (PyPI ``bpy``) and prints, as JSON, the bone
count, frame ranges and the world positions Blender reports for every joint at given frames.

Usage: python blender_import.py DIR FRAME [FRAME ...]   (frames 0-based, as in solved_joints.csv)
       python blender_import.py FILE.bvh FRAME [FRAME ...]   (that BVH only, no glTF)
"""

from __future__ import annotations

import json
import os
import sys

import bpy  # type: ignore[import-not-found]


def main() -> None:
    out, frames = sys.argv[1], [int(f) for f in sys.argv[2:]]
    result: dict = {}
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bvh_only = out.endswith(".bvh")
    bpy.ops.import_anim.bvh(
        filepath=out if bvh_only else f"{out}/solved.bvh",
        update_scene_fps=True,
        update_scene_duration=True,
    )
    arm = next(o for o in bpy.data.objects if o.type == "ARMATURE")
    scene = bpy.context.scene
    result["bvh"] = {
        "bones": len(arm.data.bones),
        "fps": scene.render.fps,
        "frame_range": list(arm.animation_data.action.frame_range),
        "joints": {},
    }
    for f in frames:
        scene.frame_set(f + 1)  # the BVH importer starts at frame 1
        result["bvh"]["joints"][str(f)] = {
            b.name: list(arm.matrix_world @ b.head) for b in arm.pose.bones
        }

    if bvh_only:
        print("RESULT " + json.dumps(result), flush=True)
        return
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    scene.render.fps = int(round(result["bvh"]["fps"]))
    bpy.ops.import_scene.gltf(filepath=f"{out}/solved.glb")
    scene = bpy.context.scene
    ranges = [list(a.frame_range) for a in bpy.data.actions]
    arms = [o for o in bpy.data.objects if o.type == "ARMATURE"]
    # The skinned mesh (the importer adds an unparented "Icosphere" as a bone display shape).
    meshes = [o for o in bpy.data.objects if o.type == "MESH" and any(m.type == "ARMATURE" for m in o.modifiers)]
    result["glb"] = {
        "objects": len(bpy.data.objects),
        "armatures": len(arms),
        "bones": [b.name for b in arms[0].data.bones] if arms else [],
        "meshes": len(meshes),
        "frame_range": [min(r[0] for r in ranges), max(r[1] for r in ranges)] if ranges else None,
        "joints": {},
        "mesh_vertices": {},
    }
    for f in frames:
        scene.frame_set(f)  # glTF time 0 is frame 0
        if arms:
            arm = arms[0]
            joints = {b.name: list(arm.matrix_world @ b.head) for b in arm.pose.bones}
        else:
            joints = {o.name: list(o.matrix_world.translation) for o in bpy.data.objects}
        result["glb"]["joints"][str(f)] = joints
        # Markers (solve --glb-markers): the children of the `markers` node, and whether shown.
        group = bpy.data.objects.get("markers")
        if group is not None:
            result["glb"].setdefault("markers", {})[str(f)] = {
                o.name: [*o.matrix_world.translation, float(min(o.matrix_world.to_scale()))]
                for o in group.children
            }
        if meshes:
            # The deformed (armature-evaluated) mesh, world frame: the preview must move.
            depsgraph = bpy.context.evaluated_depsgraph_get()
            ev = meshes[0].evaluated_get(depsgraph)
            m = ev.to_mesh()
            world = meshes[0].matrix_world
            result["glb"]["mesh_vertices"][str(f)] = [list(world @ v.co) for v in m.vertices]
            ev.to_mesh_clear()
    print("RESULT " + json.dumps(result), flush=True)


if __name__ == "__main__":
    main()
    # bpy 4.2 can crash while tearing down at interpreter exit; the result is out already.
    os._exit(0)
