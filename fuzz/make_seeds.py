"""Writes the committed seed corpus fuzz/seeds/TARGET/ from a tiny synthetic capture.

    python3 fuzz/make_seeds.py CAPTURE_SOLVER_BIN [DEMO_OUT]

DEMO_OUT: a folder `capture-solver demo` wrote, instead of running the demo again.

Runs the release binary on a 0.05 s, 3-camera version of datasets-synthetic/prop-and-face
(synth, reconstruct, c3d to-trc, rig export) and the demo (model.json, skeleton.json,
solved.bvh, solved.mot, settings.toml), keeps small files whole and cuts long ones to
their first frames, and adds hand-written inputs for the formats no command writes. The
shared data (../shared/data) is not copied here: tests/fuzz/run.sh adds it at run time.
"""

import json
import pathlib
import shutil
import struct
import subprocess
import sys
import tempfile

ROOT = pathlib.Path(__file__).resolve().parent.parent
SEEDS = ROOT / "fuzz" / "seeds"


def run(*args, cwd):
    subprocess.run([str(a) for a in args], cwd=cwd, check=True, stdout=subprocess.DEVNULL)


def put(target, name, data):
    d = SEEDS / target
    d.mkdir(parents=True, exist_ok=True)
    (d / name).write_bytes(data if isinstance(data, bytes) else data.encode())


def head_lines(path, n):
    return "".join(pathlib.Path(path).read_text().splitlines(keepends=True)[:n])


def cst_records(raw):
    n = struct.unpack_from("<I", raw, 8)[0]
    return raw[: 12 + n], [raw[i : i + 32] for i in range(12 + n, len(raw), 32)]


def main():
    binary = pathlib.Path(sys.argv[1]).resolve()
    if SEEDS.exists():
        shutil.rmtree(SEEDS)
    tmp = pathlib.Path(tempfile.mkdtemp(prefix="capture-solver-seeds-"))
    scene = json.loads((ROOT / "datasets-synthetic/prop-and-face/scene.json").read_text())
    scene["duration_secs"] = 0.05
    scene["rig"] = {"cameras": 3, "layout": "ring"}
    scene["prop"]["occlusions"] = []
    (tmp / "tiny.json").write_text(json.dumps(scene, indent=1))
    run(binary, "synth", "--config", "tiny.json", "--out", "synth", cwd=tmp)
    run(binary, "reconstruct", "--rig", "synth/rig.json", "--centroids", "synth/centroids.cst",
        "--out", "rec", "--points-csv", cwd=tmp)
    run(binary, "c3d", "to-trc", "rec/points.c3d", "--out", "trc", cwd=tmp)
    run(binary, "rig", "export", "--rig", "synth/rig.json", "--out", "calib", cwd=tmp)
    if len(sys.argv) > 2:
        d = pathlib.Path(sys.argv[2]).resolve()
    else:
        run(binary, "demo", "--out", "demo", cwd=tmp)
        d = tmp / "demo"
    s = tmp / "synth"

    put("c3d", "points.c3d", (tmp / "rec/points.c3d").read_bytes())
    put("c3d", "face_markers.c3d", (s / "face_markers.c3d").read_bytes())
    put("trc", "points.trc", (tmp / "trc/points.trc").read_text())
    put("trc", "doc.trc",
        "PathFileType\t4\t(X/Y/Z)\twalk.trc\n"
        "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames\n"
        "60\t60\t2\t2\tmm\t60\t1\t2\nFrame#\tTime\tRHip\t\t\tLHip\n\t\tX1\tY1\tZ1\tX2\tY2\tZ2\n\n"
        "1\t0\t617.2\t1055.3\t170.8\t639.6\t1044.3\t-88.9\n2\t0.0166667\t618.0\t1053.2\t168.5\t\t\t\n")
    bvh = (d / "solved.bvh").read_text().splitlines(keepends=True)
    motion = next(i for i, l in enumerate(bvh) if l.startswith("MOTION"))
    put("bvh", "solved.bvh", "".join(bvh[: motion + 1]) + "Frames: 2\n" + bvh[motion + 2]
        + "".join(bvh[motion + 3 : motion + 5]))
    put("rig_json", "rig.json", (s / "rig.json").read_text())
    put("skeleton_json", "skeleton.json", (d / "skeleton.json").read_text())
    header, records = cst_records((s / "centroids.cst").read_bytes())
    put("centroids_cst", "centroids.cst", header + b"".join(records[:40]))
    put("centroids_csv", "centroids.csv",
        "frame,camera,x_px,y_px,radius_px,label\n0,b,1.5,2.5,,LASI\n0,a,3,4,2,\n2,a,5,6,,RASI\n2,c,7,8,1,LASI\n")
    put("points_csv", "points.csv", head_lines(tmp / "rec/points.csv", 60))
    put("points_csv", "demo_points.csv", head_lines(d / "points.csv", 60))
    put("scene_json", "tiny.json", (tmp / "tiny.json").read_text())
    for name in ["small-walk", "prop-and-face", "cmu-walk"]:
        put("scene_json", f"{name}.json", (ROOT / "datasets-synthetic" / name / "scene.json").read_text())
    put("wand_json", "wand.json", json.dumps({
        "markers_m": [0.0, 0.25, 0.75], "marker_diameter_m": 0.0145, "floor_height_m": 0.0}, indent=1))
    put("osim", "tiny.osim", TINY_OSIM)
    put("asf_amc", "tiny.asf_amc", TINY_ASF + "\0" + TINY_AMC)
    put("face_json", "face.json", (s / "face.json").read_text())
    face = json.loads((s / "face.json").read_text())
    for k in ["head_glb", "mesh", "primitive"]:
        face.pop(k, None)
    markers = face["markers"][:4]
    for m in markers:
        m.pop("vertex", None)
    face["markers"] = markers
    face["table"] = {"shapes": ["smile", "blink"],
                     "neutral_m": [[0.01 * i, 0.02, 0.1] for i in range(len(markers))],
                     "delta_m": [[[0.0, 0.001 * i, 0.0] for i in range(len(markers))],
                                 [[0.001 * i, 0.0, 0.0] for i in range(len(markers))]]}
    put("face_json", "table.json", json.dumps(face, indent=1))
    model = json.loads((d / "model.json").read_text())
    keep = 4
    model["names"] = model["names"][:keep]
    model["pairs"] = model["pairs"][: keep * (keep - 1) // 2]
    put("model_json", "model.json", json.dumps(model, indent=1))
    put("ik_setup_xml", "setup_ik.xml", IK_SETUP)
    put("scale_setup_xml", "setup_scale.xml", SCALE_SETUP)
    put("scale_setup_xml", "marker_set.xml", MARKER_SET)
    live = header
    frames = {}
    for r in records[:40]:
        frames.setdefault(struct.unpack_from("<I", r)[0], []).append(r)
    for f, rs in sorted(frames.items()):
        body = struct.pack("<I", f) + b"".join(rs)
        live += struct.pack("<I", len(body)) + body
    put("live", "stream.bin", live + struct.pack("<I", 0))
    put("process_toml", "process.toml", (s / "process.toml").read_text())
    put("process_toml", "settings.toml", (d / "settings.toml").read_text())
    put("mot", "solved.mot", head_lines(d / "solved.mot", 14))
    put("mot", "joint_angles.csv", head_lines(d / "joint_angles.csv", 4))
    put("npy", "truth_root_m.npy", (s / "truth_root_m.npy").read_bytes())
    put("openpose_json", "keypoints.json", json.dumps({"version": 1.3, "people": [{
        "person_id": [-1], "pose_keypoints_2d": [100.0, 200.0, 0.9, 110.0, 210.0, 0.8, 0, 0, 0]}]}))
    put("prop_json", "prop.json", (s / "prop.json").read_text())
    put("pose2sim_toml", "Calib.toml", next((tmp / "calib").iterdir()).read_text())
    put("truth_csv", "truth_prop.csv", (s / "truth_prop.csv").read_text())
    put("truth_csv", "truth_face.csv", (s / "truth_face.csv").read_text())
    shutil.rmtree(tmp)
    for t in sorted(SEEDS.iterdir()):
        print(t.name, sum(f.stat().st_size for f in t.iterdir()), "bytes")


TINY_ASF = """# a hand-written skeleton
:version 1.10
:name tiny
:units
  mass 1.0
  length 1.0
  angle deg
:documentation
  A pelvis with a hip stub and a leg, a spine and an arm.
:root
  order TX TY TZ RX RY RZ
  axis XYZ
  position 0 100 0
  orientation 0 0 0
:bonedata
  begin
    id 1
    name hip
    direction 1 0 0
    length 10
    axis 0 0 0  XYZ
  end
  begin
    id 2
    name leg
    direction 0 -1 0
    length 40
    axis 0 0 0 XYZ
    dof rx rz
    limits (-160.0 20.0)
           (-70 70)
  end
  begin
    id 3
    name arm
    direction 1 0 0
    length 30
    axis 0, 0, 90 XYZ
    dof rx
    limits (-90 90)
  end
:hierarchy
  begin
    root hip arm
    hip leg
  end
"""

TINY_AMC = """# two frames
:FULLY-SPECIFIED
:DEGREES
1
root 10 0 -5 0 0 0
leg 0 0
arm 0
2
root 0 0 0 0 90 0
leg 10 -20
arm 90
"""

TINY_OSIM = """<?xml version="1.0"?>
<OpenSimDocument Version="40000">
<Model name="m">
<BodySet><objects><Body name="b0"><mass>1</mass></Body><Body name="b1"><mass>1</mass></Body></objects></BodySet>
<JointSet><objects>
<PinJoint name="j0"><socket_parent_frame>ground_offset</socket_parent_frame><socket_child_frame>b0_offset</socket_child_frame>
<coordinates><Coordinate name="tx"><default_value>0.1</default_value><range>-1 1</range></Coordinate></coordinates>
<frames><PhysicalOffsetFrame name="ground_offset"><socket_parent>/ground</socket_parent><translation>0 0 0</translation><orientation>0 0 0</orientation></PhysicalOffsetFrame>
<PhysicalOffsetFrame name="b0_offset"><socket_parent>/bodyset/b0</socket_parent><translation>0 0.05 0</translation><orientation>0 0.2 0</orientation></PhysicalOffsetFrame></frames></PinJoint>
<PinJoint name="j1"><socket_parent_frame>b0_offset</socket_parent_frame><socket_child_frame>b1_offset</socket_child_frame>
<coordinates><Coordinate name="knee"><default_value>0.3</default_value><range>-2 2</range></Coordinate></coordinates>
<frames><PhysicalOffsetFrame name="b0_offset"><socket_parent>/bodyset/b0</socket_parent><translation>0.01 -0.2 0.03</translation><orientation>0.1 -0.2 0.3</orientation></PhysicalOffsetFrame>
<PhysicalOffsetFrame name="b1_offset"><socket_parent>/bodyset/b1</socket_parent><translation>0 0.05 0</translation><orientation>0 0 0</orientation></PhysicalOffsetFrame></frames></PinJoint>
</objects></JointSet>
<MarkerSet><objects><Marker name="M0"><socket_parent_frame>/bodyset/b0</socket_parent_frame><location>0.1 0 0</location></Marker>
<Marker name="M1"><socket_parent_frame>/bodyset/b1</socket_parent_frame><location>0 -0.1 0</location></Marker></objects></MarkerSet>
</Model>
</OpenSimDocument>
"""

IK_SETUP = """<?xml version="1.0" encoding="UTF-8" ?>
<OpenSimDocument Version="30000">
  <InverseKinematicsTool name="subject01">
    <model_file>tiny.osim</model_file>
    <IKTaskSet name="tasks">
      <objects>
        <IKMarkerTask name="M0"><apply>true</apply><weight>10</weight></IKMarkerTask>
        <IKMarkerTask name="M1"><apply>false</apply><weight>1</weight></IKMarkerTask>
        <IKCoordinateTask name="knee"><apply>true</apply><weight>1000</weight><value_type>default_value</value_type></IKCoordinateTask>
      </objects>
    </IKTaskSet>
    <marker_file>walk.trc</marker_file>
    <time_range> 0.4 1.6</time_range>
    <output_motion_file>walk_ik.mot</output_motion_file>
  </InverseKinematicsTool>
</OpenSimDocument>
"""

SCALE_SETUP = """<?xml version="1.0" encoding="UTF-8" ?>
<OpenSimDocument Version="30000">
  <ScaleTool name="subject01">
    <mass>72.6</mass>
    <GenericModelMaker><model_file>tiny.osim</model_file><marker_set_file>markers.xml</marker_set_file></GenericModelMaker>
    <ModelScaler>
      <apply>true</apply>
      <scaling_order> measurements</scaling_order>
      <MeasurementSet><objects>
        <Measurement name="b0"><apply>true</apply>
          <MarkerPairSet><objects><MarkerPair><markers> M0 M1</markers></MarkerPair></objects></MarkerPairSet>
          <BodyScaleSet><objects><BodyScale name="b0"><axes> X Y Z</axes></BodyScale></objects></BodyScaleSet>
        </Measurement>
      </objects></MeasurementSet>
      <marker_file>static.trc</marker_file>
      <time_range> 0.5 1.5</time_range>
    </ModelScaler>
    <MarkerPlacer>
      <apply>true</apply>
      <IKTaskSet><objects><IKMarkerTask name="M0"><apply>true</apply><weight>10</weight></IKMarkerTask></objects></IKTaskSet>
      <marker_file>static.trc</marker_file>
      <time_range> 0.5 1.5</time_range>
    </MarkerPlacer>
  </ScaleTool>
</OpenSimDocument>
"""

MARKER_SET = """<?xml version="1.0" encoding="UTF-8" ?>
<OpenSimDocument Version="30000">
  <MarkerSet>
    <objects>
      <Marker name="M0"><body>b0</body><location> 0.1 0 0</location><fixed>false</fixed></Marker>
      <Marker name="M1"><socket_parent_frame>/bodyset/b1</socket_parent_frame><location>0 -0.1 0</location><fixed>true</fixed></Marker>
    </objects>
  </MarkerSet>
</OpenSimDocument>
"""

if __name__ == "__main__":
    main()
