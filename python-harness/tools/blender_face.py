"""Imports a head GLB with Blender (PyPI ``bpy``) and prints, as JSON, its meshes' shape keys
(names), whether they are animated, and the shape-key values Blender gives at given frames.

Usage: python blender_face.py FILE.glb FPS FRAME [FRAME ...]   (frames 0-based)
"""

from __future__ import annotations

import json
import os
import sys

import bpy  # type: ignore[import-not-found]


def main() -> None:
    path, fps = sys.argv[1], int(sys.argv[2])
    frames = [int(f) for f in sys.argv[3:]]
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    scene.render.fps = fps
    bpy.ops.import_scene.gltf(filepath=path)
    scene = bpy.context.scene
    meshes = [o for o in bpy.data.objects if o.type == "MESH" and o.data.shape_keys is not None]
    result: dict = {"objects": {o.name: o.type for o in bpy.data.objects}, "meshes": {}}
    for obj in meshes:
        keys = obj.data.shape_keys
        anim = keys.animation_data
        names = [k.name for k in keys.key_blocks if k != keys.reference_key]
        entry = {
            "shape_keys": names,
            "animated": anim is not None and anim.action is not None,
            "values": {},
        }
        for f in frames:
            scene.frame_set(f)  # glTF time 0 is frame 0
            entry["values"][str(f)] = {k.name: k.value for k in keys.key_blocks if k != keys.reference_key}
        result["meshes"][obj.name] = entry
    print("RESULT " + json.dumps(result), flush=True)


if __name__ == "__main__":
    main()
    # bpy 4.2 can crash while tearing down at interpreter exit; the result is out already.
    os._exit(0)
