"""Writes a synthetic walk with planted feet on our skeleton, as BVH: the hierarchy of a
solved.bvh (the demo's), a motion computed here. The retarget tests use it as the source
whose foot contacts the target must keep.

The walk is planar (sagittal): the hips move forward at ``SPEED`` with a small bob; each foot
is planted for ``STANCE`` of the gait cycle at a fixed place, then swings to the next on an
arc; hip and knee angles come from two-bone IK of the leg onto the foot's place, the ankle
keeps the foot level, the arms swing, the chest twists a little. During a stance the
source's ankle does not move at all (to float precision), so any slide on the target is the
retarget's.

Usage: python make_test_walk.py SKELETON.bvh OUT.bvh
"""

from __future__ import annotations

import math
import os
import sys

RATE_HZ = 120.0
SECONDS = 4.0
SPEED = 0.9  # m/s
CYCLE_S = 1.2  # a stride (two steps)
STANCE = 0.62  # fraction of the cycle a foot is planted
HIPS_Y = 0.88  # hips height (legs reach 0.97 straight; knees never quite straight), metres
LIFT = 0.06  # swing foot clearance, metres


def hierarchy(text: str) -> tuple[str, list[tuple[str, list[str], tuple[float, float, float]]]]:
    head = text.split("MOTION")[0]
    joints: list[tuple[str, list[str], tuple[float, float, float]]] = []
    name = None
    for line in head.splitlines():
        w = line.split()
        if w and w[0] in ("ROOT", "JOINT"):
            name = w[1]
        elif w and w[0] == "OFFSET" and name is not None and (not joints or joints[-1][0] != name):
            joints.append((name, [], (float(w[1]), float(w[2]), float(w[3]))))
        elif w and w[0] == "CHANNELS" and name is not None:
            joints[-1][1].extend(w[2:])
        elif w and w[0] == "End":
            name = None
    return head, joints


def smooth(x: float) -> float:
    x = min(1.0, max(0.0, x))
    return x * x * (3 - 2 * x)


def foot(t: float, phase: float, hip_z0: float) -> tuple[float, float]:
    """(forward z, height y) of an ankle at time t; the foot's cycle starts at `phase`."""
    stride = SPEED * CYCLE_S
    u = (t / CYCLE_S + phase) % 1.0
    k = math.floor(t / CYCLE_S + phase)
    # Planted at the middle of its stance under where the hips pass mid-stance.
    plant = hip_z0 + stride * (k - phase + STANCE / 2)
    if u < STANCE:
        return plant, 0.0
    s = (u - STANCE) / (1 - STANCE)
    return plant + stride * smooth(s), LIFT * math.sin(math.pi * s)


def leg_angles(hip: tuple[float, float], ankle: tuple[float, float], l1: float, l2: float) -> tuple[float, float]:
    """World angles (about +X, positive swings backwards) of thigh and shin reaching `ankle`
    (forward z, height y) from `hip`, knee forward."""
    dz, dy = ankle[0] - hip[0], ankle[1] - hip[1]
    d = min(math.hypot(dz, dy), l1 + l2 - 1e-6)
    phi = math.atan2(-dz, -dy)
    alpha = math.acos(max(-1.0, min(1.0, (l1 * l1 + d * d - l2 * l2) / (2 * l1 * d))))
    beta = math.acos(max(-1.0, min(1.0, (l2 * l2 + d * d - l1 * l1) / (2 * l2 * d))))
    return phi - alpha, phi + beta


def main() -> None:
    if len(sys.argv) != 3:
        print(__doc__, file=sys.stderr)
        os._exit(2)
    text = open(sys.argv[1]).read()
    head, joints = hierarchy(text)
    offs = {n: o for n, _, o in joints}
    l1 = abs(offs["LeftKnee"][1])
    l2 = abs(offs["LeftAnkle"][1])
    toe_drop = -offs["LeftToe"][1]
    frames = int(SECONDS * RATE_HZ)
    rows = []
    for f in range(frames):
        t = f / RATE_HZ
        hz = SPEED * t
        hy = HIPS_Y + 0.012 * math.cos(4 * math.pi * t / CYCLE_S)
        values: dict[str, dict[str, float]] = {n: {} for n, _, _ in joints}
        values["Hips"].update(Xposition=0.0, Yposition=hy, Zposition=hz)
        swing = {}
        for side, phase in (("Left", 0.0), ("Right", 0.5)):
            o = offs[f"{side}Hip"]
            hip = (hz + o[2], hy + o[1])
            az, ay = foot(t, phase, 0.0)
            a_th, a_sh = leg_angles(hip, (az + 0.0, ay + toe_drop), l1, l2)
            values[f"{side}Hip"]["Xrotation"] = math.degrees(a_th)
            values[f"{side}Knee"]["Xrotation"] = math.degrees(a_sh - a_th)
            values[f"{side}Ankle"]["Xrotation"] = math.degrees(-a_sh)
            swing[side] = math.sin(2 * math.pi * (t / CYCLE_S + phase))
        # Arms swing opposite to their leg; the chest twists with them.
        values["LeftShoulder"]["Xrotation"] = 20 * swing["Right"]
        values["RightShoulder"]["Xrotation"] = 20 * swing["Left"]
        values["LeftElbow"]["Xrotation"] = -15 - 10 * swing["Right"]
        values["RightElbow"]["Xrotation"] = -15 - 10 * swing["Left"]
        values["Chest"]["Yrotation"] = 4 * swing["Left"]
        row = []
        for n, channels, _ in joints:
            row.extend(values[n].get(c, 0.0) for c in channels)
        rows.append(" ".join(f"{v:.6f}" for v in row))
    out = sys.argv[2]
    tmp = out + ".tmp"
    with open(tmp, "w") as fh:
        fh.write(head)
        fh.write(f"MOTION\nFrames: {frames}\nFrame Time: {1 / RATE_HZ:.8f}\n")
        fh.write("\n".join(rows) + "\n")
    os.replace(tmp, out)
    print(f"wrote {out}: {frames} frames at {RATE_HZ} Hz", flush=True)


if __name__ == "__main__":
    main()
