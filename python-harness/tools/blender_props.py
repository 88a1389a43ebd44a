"""Imports a GLB with Blender (PyPI ``bpy``) and prints, as JSON, the world position and
rotation (quaternion w, x, y, z) Blender gives an object at given frames, and the objects'
names and types.

Usage: python blender_props.py FILE.glb FPS OBJECT FRAME [FRAME ...]   (frames 0-based)
"""

from __future__ import annotations

import json
import os
import sys

import bpy  # type: ignore[import-not-found]


def main() -> None:
    path, fps, name = sys.argv[1], int(sys.argv[2]), sys.argv[3]
    frames = [int(f) for f in sys.argv[4:]]
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    scene.render.fps = fps
    bpy.ops.import_scene.gltf(filepath=path)
    scene = bpy.context.scene
    obj = bpy.data.objects[name]
    result = {
        "objects": {o.name: o.type for o in bpy.data.objects},
        "animated": obj.animation_data is not None and obj.animation_data.action is not None,
        "poses": {},
    }
    for f in frames:
        scene.frame_set(f)  # glTF time 0 is frame 0
        m = obj.matrix_world
        q = m.to_quaternion()
        result["poses"][str(f)] = {
            "position": list(m.translation),
            "quaternion_wxyz": [q.w, q.x, q.y, q.z],
        }
    print("RESULT " + json.dumps(result), flush=True)


if __name__ == "__main__":
    main()
    # bpy 4.2 can crash while tearing down at interpreter exit; the result is out already.
    os._exit(0)
