"""Builds, with Blender (``bpy``), the character the retarget tests put our motion on, and
exports it as a GLB: a skinned mesh on an armature that differs from our skeleton in every
way retargeting must handle.

- **Naming**: Mixamo's (``mixamorig:Hips``, ``mixamorig:LeftUpLeg``, …), with the bones
  ours lacks (``Spine1``, ``Neck``, the clavicles ``LeftShoulder``/``RightShoulder``).
- **Rest pose**: an A-pose (arms 45° from the body, where ours hang straight down) — or a
  T-pose with ``--pose T``.
- **Proportions**: legs ``--leg-scale`` times ours (default 1.2: 20 % longer), but not
  uniformly: the thigh gains 1.5 times the mean gain (x1.3 at 1.2), the shin half
  (x1.1), so that a foot driven by the source's joint angles alone slides; hip drop and
  ankle height scale by ``--leg-scale``. The rest as ours (the default skeleton of ``demo``).
- **Bone rolls**: every bone rolled by a different angle.

The mesh is a cylinder per bone, each rigidly weighted to its bone (vertex groups), with a
material. Facing Blender's -Y (glTF +Z), left at +X, standing on the floor.

Usage: python make_test_character.py OUT.glb [--pose A|T] [--leg-scale 1.2]
"""

from __future__ import annotations

import math
import os
import sys
from pathlib import Path

import bpy  # type: ignore[import-not-found]  # first: bmesh and mathutils come with it
import bmesh  # type: ignore[import-not-found]  # noqa: I001
from mathutils import Matrix, Vector  # type: ignore[import-not-found]

P = "mixamorig:"


def joints(pose: str, leg: float) -> dict[str, tuple[Vector, str | None]]:
    """Head position (Blender axes, metres) and parent of every bone."""
    # Our default skeleton's rest offsets (solved.bvh, Y up) in Blender axes (x, -z, y):
    # hip joint 0.09 aside, 0.09 down, 0.03 forward; thigh 0.42; shin 0.40; toe 0.06 down,
    # 0.13 forward; spine 0.11 + 0.11; head 0.18 above the chest; shoulders 0.17 aside and
    # 0.08 up; upper arm 0.27; forearm 0.25; hand 0.08.
    thigh, shin = 0.42 * (1 + 1.5 * (leg - 1)), 0.40 * (1 + 0.5 * (leg - 1))
    hips_z = leg * 0.09 + thigh + shin + leg * 0.06
    hips = Vector((0.0, 0.0, hips_z))
    out: dict[str, tuple[Vector, str | None]] = {"Hips": (hips, None)}
    for side, sx in (("Left", 1.0), ("Right", -1.0)):
        up_leg = hips + Vector((0.09 * sx, -0.03, -0.09 * leg))
        knee = up_leg + Vector((0.0, 0.0, -thigh))
        ankle = knee + Vector((0.0, 0.0, -shin))
        toe = ankle + Vector((0.0, -0.13, -0.06 * leg))
        out[f"{side}UpLeg"] = (up_leg, "Hips")
        out[f"{side}Leg"] = (knee, f"{side}UpLeg")
        out[f"{side}Foot"] = (ankle, f"{side}Leg")
        out[f"{side}ToeBase"] = (toe, f"{side}Foot")
        out[f"{side}Toe_End"] = (toe + Vector((0.0, -0.06, 0.0)), f"{side}ToeBase")
    spine = hips + Vector((0.0, 0.0, 0.11))
    chest2 = spine + Vector((0.0, 0.0, 0.11))
    out["Spine"] = (spine, "Hips")
    out["Spine1"] = (spine + Vector((0.0, 0.0, 0.055)), "Spine")
    out["Spine2"] = (chest2, "Spine1")
    out["Neck"] = (chest2 + Vector((0.0, 0.0, 0.09)), "Spine2")
    out["Head"] = (chest2 + Vector((0.0, 0.0, 0.18)), "Neck")
    out["HeadTop_End"] = (chest2 + Vector((0.0, 0.0, 0.28)), "Head")
    angle = math.radians(45.0 if pose == "A" else 90.0)  # from hanging down
    for side, sx in (("Left", 1.0), ("Right", -1.0)):
        arm = chest2 + Vector((0.17 * sx, 0.0, 0.08))
        d = Vector((math.sin(angle) * sx, 0.0, -math.cos(angle)))
        out[f"{side}Shoulder"] = (chest2 + Vector((0.05 * sx, 0.0, 0.06)), "Spine2")
        out[f"{side}Arm"] = (arm, f"{side}Shoulder")
        out[f"{side}ForeArm"] = (arm + 0.27 * d, f"{side}Arm")
        out[f"{side}Hand"] = (arm + 0.52 * d, f"{side}ForeArm")
        out[f"{side}Hand_End"] = (arm + 0.60 * d, f"{side}Hand")
    return out


def build(out_path: Path, pose: str, leg: float) -> None:
    bpy.ops.wm.read_factory_settings(use_empty=True)
    spec = joints(pose, leg)
    children: dict[str, list[str]] = {}
    for name, (_, parent) in spec.items():
        if parent:
            children.setdefault(parent, []).append(name)

    arm_data = bpy.data.armatures.new("character")
    arm = bpy.data.objects.new("character", arm_data)
    bpy.context.scene.collection.objects.link(arm)
    bpy.context.view_layer.objects.active = arm
    bpy.ops.object.mode_set(mode="EDIT")
    for i, (name, (head, parent)) in enumerate(spec.items()):
        eb = arm_data.edit_bones.new(P + name)
        eb.head = head
        kids = children.get(name, [])
        # The tail points to the first child (the spine for the hips); a leaf continues
        # its parent's direction.
        if kids:
            eb.tail = spec[kids[0]][0] if name != "Hips" else spec["Spine"][0]
        else:
            ph = spec[parent][0] if parent else head - Vector((0, 0, 0.1))
            eb.tail = head + (head - ph).normalized() * 0.05
        if (eb.tail - eb.head).length < 1e-4:
            eb.tail = head + Vector((0.0, 0.0, 0.05))
        eb.roll = math.radians(17.0 * (i % 7) - 40.0)  # every bone rolled differently
        if parent:
            eb.parent = arm_data.edit_bones[P + parent]
    bpy.ops.object.mode_set(mode="OBJECT")

    # A cylinder per bone (not for the *_End leaves), rigidly weighted to it.
    mesh = bpy.data.meshes.new("body")
    body = bpy.data.objects.new("body", mesh)
    bpy.context.scene.collection.objects.link(body)
    bm = bmesh.new()
    groups: dict[str, list[int]] = {}
    for name, (head, parent) in spec.items():
        kids = children.get(name, [])
        if name.endswith("_End") or not kids:
            continue
        for kid in kids:
            a, b = head, spec[kid][0]
            length = (b - a).length
            if length < 0.02:
                continue
            radius = max(0.02, min(0.06, 0.15 * length))
            z = (b - a).normalized()
            rot = z.to_track_quat("Z", "Y").to_matrix().to_4x4()
            m = Matrix.Translation((a + b) / 2) @ rot
            before = len(bm.verts)
            bmesh.ops.create_cone(bm, cap_ends=True, segments=10, radius1=radius, radius2=radius,
                                  depth=length, matrix=m)
            groups.setdefault(P + name, []).extend(range(before, len(bm.verts)))
    bm.to_mesh(mesh)
    bm.free()
    for bone, verts in groups.items():
        vg = body.vertex_groups.new(name=bone)
        vg.add(verts, 1.0, "REPLACE")
    mat = bpy.data.materials.new("skin")
    mat.diffuse_color = (0.8, 0.55, 0.4, 1.0)
    mat.use_nodes = True
    bsdf = mat.node_tree.nodes.get("Principled BSDF")
    if bsdf:
        bsdf.inputs["Base Color"].default_value = (0.8, 0.55, 0.4, 1.0)
    mesh.materials.append(mat)
    # Not parented to the armature: a glTF skinned mesh node should be a scene root.
    mod = body.modifiers.new("armature", "ARMATURE")
    mod.object = arm

    tmp = out_path.with_name(out_path.stem + ".tmp.glb")
    bpy.ops.export_scene.gltf(
        filepath=str(tmp),
        export_format="GLB",
        export_animations=False,
        export_skins=True,
        export_yup=True,
        export_apply=False,
    )
    os.replace(tmp, out_path)
    print(f"wrote {out_path} ({len(spec)} bones, {len(mesh.vertices)} vertices, {pose}-pose, "
          f"legs x{leg})", flush=True)


def main() -> None:
    args = sys.argv[1:]
    pose, leg = "A", 1.2
    if "--pose" in args:
        i = args.index("--pose")
        pose = args[i + 1]
        del args[i : i + 2]
    if "--leg-scale" in args:
        i = args.index("--leg-scale")
        leg = float(args[i + 1])
        del args[i : i + 2]
    if len(args) != 1 or pose not in ("A", "T"):
        print(__doc__, file=sys.stderr)
        os._exit(2)
    build(Path(args[0]), pose, leg)


if __name__ == "__main__":
    main()
    os._exit(0)
