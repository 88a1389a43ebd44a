//! One entry point per input format, on arbitrary bytes, shared by the cargo-fuzz targets
//! (`fuzz/fuzz_targets/`) and the test that replays their seeds and crash inputs
//! (`capture-solver/tests/fuzz_replay.rs`).
//!
//! Each function runs the format's in-memory parser the way the command line does (text
//! formats from UTF-8 only, as [`crate::io::read_text`] refuses anything else) and, where it
//! is cheap, the natural next step: a parsed C3D, TRC, BVH, rig, centroid take or points.csv
//! is written back and read again, and a reader that refuses what the writer made, or reads
//! back something else, panics. A parser that returns `Err` is fine; a panic, a hang or an
//! allocation out of proportion to the input is a bug in the library.

use std::io::Cursor;
use std::path::Path;

use crate::io;

/// A fuzz target: its name (the cargo-fuzz binary and the corpus folder) and its entry
/// point.
pub struct Target {
    /// Name of the target, its corpus folder and its crash-input folder.
    pub name: &'static str,
    /// Runs the parser on one input.
    pub run: fn(&[u8]),
}

/// Every target, in the order the fuzz script runs them.
pub const TARGETS: &[Target] = &[
    Target {
        name: "c3d",
        run: c3d,
    },
    Target {
        name: "trc",
        run: trc,
    },
    Target {
        name: "bvh",
        run: bvh,
    },
    Target {
        name: "rig_json",
        run: rig_json,
    },
    Target {
        name: "skeleton_json",
        run: skeleton_json,
    },
    Target {
        name: "centroids_cst",
        run: centroids_cst,
    },
    Target {
        name: "centroids_csv",
        run: centroids_csv,
    },
    Target {
        name: "points_csv",
        run: points_csv,
    },
    Target {
        name: "scene_json",
        run: scene_json,
    },
    Target {
        name: "wand_json",
        run: wand_json,
    },
    Target {
        name: "osim",
        run: osim,
    },
    Target {
        name: "asf_amc",
        run: asf_amc,
    },
    Target {
        name: "face_json",
        run: face_json,
    },
    Target {
        name: "model_json",
        run: model_json,
    },
    Target {
        name: "ik_setup_xml",
        run: ik_setup_xml,
    },
    Target {
        name: "scale_setup_xml",
        run: scale_setup_xml,
    },
    Target {
        name: "live",
        run: live,
    },
    Target {
        name: "process_toml",
        run: process_toml,
    },
    Target {
        name: "mot",
        run: mot,
    },
    Target {
        name: "npy",
        run: npy,
    },
    Target {
        name: "openpose_json",
        run: openpose_json,
    },
    Target {
        name: "prop_json",
        run: prop_json,
    },
    Target {
        name: "pose2sim_toml",
        run: pose2sim_toml,
    },
    Target {
        name: "truth_csv",
        run: truth_csv,
    },
];

/// The target called `name`.
pub fn target(name: &str) -> Option<&'static Target> {
    TARGETS.iter().find(|t| t.name == name)
}

const WHAT: &str = "fuzz input";

/// The input as text, or `None` when it is not UTF-8 (refused before any parser runs).
fn text(data: &[u8]) -> Option<&str> {
    std::str::from_utf8(data).ok()
}

/// `parse_c3d`; what it reads and `to_bytes` accepts must read back with the same points.
pub fn c3d(data: &[u8]) {
    use io::c3d::{parse_c3d, to_bytes};
    let Ok(file) = parse_c3d(data, WHAT) else {
        return;
    };
    let Ok(bytes) = to_bytes(&file) else {
        return;
    };
    let back = match parse_c3d(&bytes, "fuzz round trip") {
        Ok(b) => b,
        Err(e) => panic!("a C3D we wrote does not read back: {e}"),
    };
    assert_eq!(back.points.labels.len(), file.points.labels.len());
    assert_eq!(back.points.frames, file.points.frames);
    assert_eq!(back.points.positions.len(), file.points.positions.len());
    for (a, b) in back.points.positions.iter().zip(&file.points.positions) {
        assert_eq!(a.is_some(), b.is_some());
    }
}

/// `parse_trc`; written back in metres it reads back to the same trajectories (names with
/// tabs or line breaks are changed by the writer, so those are not compared).
pub fn trc(data: &[u8]) {
    use io::trc::{parse_trc, write_trc, TrcUnits};
    let Some(t) = text(data) else { return };
    let Ok(trc) = parse_trc(t, WHAT) else { return };
    let written = write_trc(&trc, TrcUnits::M);
    let back = match parse_trc(&written, "fuzz round trip") {
        Ok(b) => b,
        Err(e) => panic!("a TRC we wrote does not read back: {e}\n{written}"),
    };
    assert_eq!(back.rate_hz, trc.rate_hz);
    assert_eq!(back.frame_numbers, trc.frame_numbers);
    assert_eq!(back.times_secs, trc.times_secs);
    assert_eq!(back.positions, trc.positions);
    assert_eq!(back.marker_names.len(), trc.marker_names.len());
}

/// `parse_bvh`; `write_bvh` of what it reads parses back bit for bit.
pub fn bvh(data: &[u8]) {
    use io::bvh::{parse_bvh, write_bvh};
    let Some(t) = text(data) else { return };
    let Ok(b) = parse_bvh(t) else { return };
    let written = write_bvh(&b);
    match parse_bvh(&written) {
        Ok(back) => assert_eq!(back, b, "a BVH we wrote reads back different"),
        Err(e) => panic!("a BVH we wrote does not read back: {e}"),
    }
    // Forward kinematics of the first frame and the rest pose.
    let _ = b.world_from_joints(0);
    let _ = b.rest_world_from_joints();
}

/// `CameraRig::from_json`; its `to_json` reads back equal.
pub fn rig_json(data: &[u8]) {
    use calibration::CameraRig;
    let Some(t) = text(data) else { return };
    let Ok(rig) = CameraRig::from_json(t) else {
        return;
    };
    match CameraRig::from_json(&rig.to_json()) {
        Ok(back) => assert_eq!(back, rig, "a rig.json we wrote reads back different"),
        Err(e) => panic!("a rig.json we wrote does not read back: {e}"),
    }
}

/// `Skeleton::from_json`, then its `to_json` again and forward kinematics at zero.
pub fn skeleton_json(data: &[u8]) {
    use crate::skeleton::Skeleton;
    let Some(t) = text(data) else { return };
    let Ok(s) = Skeleton::from_json(t) else {
        return;
    };
    if let Err(e) = Skeleton::from_json(&s.to_json()) {
        panic!("a skeleton.json we wrote does not read back: {e}");
    }
    let mut world_from_segment = Vec::new();
    s.forward(&vec![0.0; s.dof_count()], &mut world_from_segment);
    let _ = s.markers_in_world(&world_from_segment);
}

/// `centroids::read_all` on a `.cst` take; written back it reads back equal.
pub fn centroids_cst(data: &[u8]) {
    use io::centroids::{read_all, CentroidWriter};
    let Ok((info, frames)) = read_all(data, WHAT) else {
        return;
    };
    let mut out = Vec::new();
    let written = CentroidWriter::new(&mut out, &info).and_then(|mut w| {
        frames.iter().try_for_each(|f| w.write_frame(f))?;
        w.finish().map(|_| ())
    });
    if let Err(e) = written {
        panic!("a take we read cannot be written: {e}");
    }
    match read_all(out.as_slice(), "fuzz round trip") {
        Ok((back_info, back)) => {
            assert_eq!(back_info, info);
            // Trailing empty frames are written as no records; `frame_count` keeps them
            // only when the header gives one.
            let n = back.len().min(frames.len());
            assert_eq!(back[..n], frames[..n]);
        }
        Err(e) => panic!("a take we wrote does not read back: {e}"),
    }
}

/// `centroids::parse_csv` with cameras `a`, `b`, `c` at 120 Hz.
pub fn centroids_csv(data: &[u8]) {
    let cameras = ["a", "b", "c"].map(String::from);
    let _ = io::centroids::parse_csv(data, WHAT, &cameras, 120.0);
}

/// `points::read_points_take` at 120 Hz; written back with `write_take_csv` it reads again.
pub fn points_csv(data: &[u8]) {
    use io::points::{read_points_take, write_take_csv};
    let Some(t) = text(data) else { return };
    let Ok(take) = read_points_take(t, WHAT, 120.0) else {
        return;
    };
    let mut out = Vec::new();
    if let Err(e) = write_take_csv(&mut out, &take) {
        panic!("a take we read cannot be written: {e}");
    }
    let written = String::from_utf8_lossy(&out);
    if let Err(e) = read_points_take(&written, "fuzz round trip", 120.0) {
        panic!("a points.csv we wrote does not read back: {e}\n{written}");
    }
}

/// scene.json as `synth` reads it: the config and its `validate`.
pub fn scene_json(data: &[u8]) {
    let Some(t) = text(data) else { return };
    if let Ok(config) = serde_json::from_str::<crate::synthetic::SceneConfig>(t) {
        let _ = config.validate();
    }
}

/// `WandSpec::from_json` (wand.json).
pub fn wand_json(data: &[u8]) {
    let Some(t) = text(data) else { return };
    let _ = calibration::wand::WandSpec::from_json(t);
}

/// `osim::parse_osim`, then the model's default pose through forward kinematics.
pub fn osim(data: &[u8]) {
    let Some(t) = text(data) else { return };
    let Ok(model) = io::osim::parse_osim(t, WHAT) else {
        return;
    };
    let q = model.default_coordinates();
    let mut world_from_segment = Vec::new();
    model.skeleton.forward(&q, &mut world_from_segment);
    let _ = model.skeleton.markers_in_world(&world_from_segment);
}

/// An ASF, then (after a NUL byte, when there is one) an AMC on it, and the animation of
/// both.
pub fn asf_amc(data: &[u8]) {
    use io::acclaim::{animation, parse_amc, parse_asf};
    let (asf_bytes, amc_bytes) = match data.iter().position(|&b| b == 0) {
        Some(i) => (&data[..i], Some(&data[i + 1..])),
        None => (data, None),
    };
    let Some(t) = text(asf_bytes) else { return };
    let Ok(asf) = parse_asf(t, WHAT) else { return };
    let amc = amc_bytes
        .and_then(text)
        .and_then(|t| parse_amc(t, WHAT, &asf).ok());
    let _ = animation(&asf, amc.as_ref(), asf.default_metres_per_unit(), 120.0);
}

/// `FaceSpec::from_json` (face.json), then its model from the table.
pub fn face_json(data: &[u8]) {
    let Some(t) = text(data) else { return };
    if let Ok(spec) = io::face::FaceSpec::from_json(t, WHAT) {
        let _ = spec.model(None, WHAT);
    }
}

/// `LabelModel::from_json` (model.json).
pub fn model_json(data: &[u8]) {
    let Some(t) = text(data) else { return };
    let _ = crate::track::label::LabelModel::from_json(t);
}

/// OpenSim's IK setup XML (`parse_ik_setup`).
pub fn ik_setup_xml(data: &[u8]) {
    let Some(t) = text(data) else { return };
    let _ = io::osim::setup::parse_ik_setup(t, WHAT, Path::new("."));
}

/// OpenSim's scale setup XML (`parse_scale_setup`) and a marker set XML
/// (`parse_marker_set`) on the same text.
pub fn scale_setup_xml(data: &[u8]) {
    let Some(t) = text(data) else { return };
    let _ = io::osim::scale::parse_scale_setup(t, WHAT, Path::new("."));
    let _ = io::osim::scale::parse_marker_set(t, WHAT);
}

/// The live wire format: a header message, then frame messages as a TCP stream reads
/// them; the bytes after the header as one UDP datagram too.
pub fn live(data: &[u8]) {
    use io::live::{decode_datagram, read_frame, read_header};
    let mut stream = Cursor::new(data);
    let Ok(info) = read_header(&mut stream, WHAT) else {
        return;
    };
    let rest = &data[(stream.position() as usize).min(data.len())..];
    let _ = decode_datagram(rest, &info, WHAT);
    let mut buf = Vec::new();
    while let Ok(Some(_)) = read_frame(&mut stream, &info, WHAT, &mut buf) {}
}

/// process.toml: `ProcessConfig::parse` and the checks `process` runs before any work.
pub fn process_toml(data: &[u8]) {
    use crate::cli::process::ProcessConfig;
    let Some(t) = text(data) else { return };
    if let Ok(config) = ProcessConfig::parse(t, WHAT) {
        let _ = config.check(WHAT);
    }
}

/// OpenSim `.mot` / `.sto` and our joint_angles.csv readers.
pub fn mot(data: &[u8]) {
    let Some(t) = text(data) else { return };
    let _ = io::mot::parse_mot(t, WHAT);
    let _ = io::mot::parse_joint_angles_csv(t, WHAT);
}

/// `npy::read_f64` (truth arrays).
pub fn npy(data: &[u8]) {
    let _ = io::npy::read_f64(data, WHAT);
}

/// One OpenPose keypoint JSON file.
pub fn openpose_json(data: &[u8]) {
    let Some(t) = text(data) else { return };
    let _ = io::openpose::parse_openpose_json(t, WHAT);
}

/// A prop definition (`RigidBodyDef::from_json`) at a 1 mm tolerance.
pub fn prop_json(data: &[u8]) {
    let Some(t) = text(data) else { return };
    let _ = crate::rigid::RigidBodyDef::from_json(t, 1e-3);
}

/// A Pose2Sim calibration TOML (`rig_from_pose2sim_toml`).
pub fn pose2sim_toml(data: &[u8]) {
    let Some(t) = text(data) else { return };
    let _ = calibration::pose2sim::rig_from_pose2sim_toml(t);
}

/// The truth CSVs of synthetic props and faces (`rigid::read_truth_csv`,
/// `face::read_truth_csv`).
pub fn truth_csv(data: &[u8]) {
    let Some(t) = text(data) else { return };
    let _ = io::rigid::read_truth_csv(t, WHAT);
    let _ = io::face::read_truth_csv(t, WHAT);
}
