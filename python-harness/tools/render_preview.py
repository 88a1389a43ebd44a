"""Renders, headless with Blender (``bpy``, Workbench engine), a skinned, animated GLB at some
frames side by side in one picture: the screenshots under docs/ (the preview mesh of
solved.glb, a retargeted character).

Usage: python render_preview.py FILE.glb OUT.png FRAME [FRAME ...] [--fps HZ] [--title TEXT]
"""

from __future__ import annotations

import os
import sys

import bpy  # type: ignore[import-not-found]
from mathutils import Vector  # type: ignore[import-not-found]


def main() -> None:
    args = sys.argv[1:]
    fps = 120.0
    if "--fps" in args:
        i = args.index("--fps")
        fps = float(args[i + 1])
        del args[i : i + 2]
    path, out, frames = args[0], args[1], [int(f) for f in args[2:]]
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    scene.render.fps = int(round(fps))
    bpy.ops.import_scene.gltf(filepath=path)
    arm = next(o for o in bpy.data.objects if o.type == "ARMATURE")
    skinned = [o for o in bpy.data.objects
               if o.type == "MESH" and any(m.type == "ARMATURE" for m in o.modifiers)]
    for o in bpy.data.objects:
        if o.type == "MESH" and o not in skinned:
            o.hide_render = True
    arm.hide_render = True
    # One copy of the character per frame, spread sideways: a linked duplicate is posed by
    # its own armature copy with the action offset so each shows its frame.
    spacing = 1.2
    centres = []
    for k, f in enumerate(frames):
        scene.frame_set(f)
        hips = arm.matrix_world @ arm.pose.bones[0].head
        centres.append(Vector(hips))
    deps = bpy.context.evaluated_depsgraph_get()
    for k, f in enumerate(frames):
        scene.frame_set(f)
        deps = bpy.context.evaluated_depsgraph_get()
        for o in skinned:
            ev = o.evaluated_get(deps)
            mesh = bpy.data.meshes.new_from_object(ev)
            copy = bpy.data.objects.new(f"{o.name}_{f}", mesh)
            copy.matrix_world = o.matrix_world.copy()
            # Place each pose side by side, at its hips, facing the camera's view.
            shift = Vector((k * spacing, 0.0, 0.0)) - Vector((centres[k].x, centres[k].y, 0.0))
            copy.location = copy.location + shift
            scene.collection.objects.link(copy)
    for o in skinned:
        o.hide_render = True
    # Floor.
    bpy.ops.mesh.primitive_plane_add(size=40, location=((len(frames) - 1) * spacing / 2, 0, 0))
    floor = bpy.context.active_object
    floor.name = "floor"
    cam_data = bpy.data.cameras.new("camera")
    cam = bpy.data.objects.new("camera", cam_data)
    scene.collection.objects.link(cam)
    scene.camera = cam
    width = (len(frames) - 1) * spacing
    target = Vector((width / 2, 0.0, 0.9))
    cam.location = target + Vector((0.3, -max(3.0, 1.15 * width + 1.8), 0.5))
    direction = target - cam.location
    cam.rotation_euler = direction.to_track_quat("-Z", "Y").to_euler()
    cam_data.lens = 35
    scene.render.engine = "BLENDER_WORKBENCH"
    shading = scene.display.shading
    shading.light = "STUDIO"
    shading.color_type = "MATERIAL"
    shading.show_shadows = True
    shading.show_cavity = True
    scene.render.resolution_x = 300 * max(2, len(frames))
    scene.render.resolution_y = 420
    scene.render.film_transparent = False
    scene.render.image_settings.file_format = "PNG"
    tmp = out + ".tmp.png"
    scene.render.filepath = tmp
    bpy.ops.render.render(write_still=True)
    os.replace(tmp, out)
    print(f"wrote {out} (frames {frames})", flush=True)


if __name__ == "__main__":
    main()
    os._exit(0)
