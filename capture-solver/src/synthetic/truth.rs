//! Ground truth written beside a synthetic take.
//!
//! - `truth.json` (schema `capture-solver/truth/v1`): rate, frame count, centroid noise,
//!   the marker set (name, joint, `joint_from_marker_m`) and the joint hierarchy (name,
//!   parent, rest `offset_m`, `end_site_m`), and the scene config.
//! - `truth_markers.npy`: f64 `(frames, markers, 3)`, true marker positions, metres, world.
//! - `truth_root_m.npy`: f64 `(frames, 3)`, root joint position, metres, world.
//! - `truth_joints.npy`: f64 `(frames, joints, 4)`, local joint rotations
//!   (`parent_from_joint`) as unit quaternions `x, y, z, w`; rest frames are world-aligned.
//! - `truth_prop.csv` (scenes with a prop): `world_from_prop` per frame
//!   ([`crate::io::rigid::write_truth_csv`]).

use std::path::Path;

use serde::Serialize;

use super::{body::BodyJoint, prop::PropTruth, MarkerDef, Motion, SceneConfig};
use crate::io::{npy, write_atomic, write_text_atomic, IoError};

/// Schema tag of `truth.json`.
pub const TRUTH_SCHEMA: &str = "capture-solver/truth/v1";

#[derive(Serialize)]
struct TruthFile<'a> {
    schema: &'static str,
    rate_hz: f64,
    frame_count: usize,
    centroid_sigma_px: f64,
    markers: &'a [MarkerDef],
    joints: &'a [BodyJoint],
    scene: &'a SceneConfig,
}

/// What the truth files other than `truth_markers.npy` are made of.
pub struct TruthOf<'a> {
    /// The scene's config.
    pub config: &'a SceneConfig,
    /// The marker set.
    pub markers: &'a [MarkerDef],
    /// The body motion.
    pub motion: &'a Motion,
    /// The prop's truth.
    pub prop: Option<&'a PropTruth>,
    /// Frames of the take.
    pub frames: usize,
}

/// Writes `truth.json`, `truth_root_m.npy`, `truth_joints.npy` and (with a prop)
/// `truth_prop.csv` into `dir`: every truth file but the markers', which a take written as
/// it is made writes itself (`npy::write_f64_header`, then its rows).
pub fn write_truth_of_motion(dir: &Path, t: &TruthOf) -> Result<(), IoError> {
    let frames = t.frames;
    let file = TruthFile {
        schema: TRUTH_SCHEMA,
        rate_hz: t.config.rate_hz,
        frame_count: frames,
        centroid_sigma_px: t.config.noise.centroid_sigma_px,
        markers: t.markers,
        joints: &t.motion.joints,
        scene: t.config,
    };
    let text = serde_json::to_string_pretty(&file).unwrap_or_default() + "\n";
    write_text_atomic(&dir.join("truth.json"), &text)?;
    // Written from the motion as they are read out: a copy of an hour's motion would be
    // as large as the motion itself.
    write_atomic(&dir.join("truth_root_m.npy"), |w| {
        let values = t
            .motion
            .root_translation_m
            .iter()
            .flat_map(glam::DVec3::to_array);
        npy::write_f64_values(w, &[frames, 3], values)
    })?;
    write_atomic(&dir.join("truth_joints.npy"), |w| {
        let values = t
            .motion
            .local_rotations
            .iter()
            .flat_map(glam::DQuat::to_array);
        npy::write_f64_values(w, &[frames, t.motion.joints.len(), 4], values)
    })?;
    if let Some(prop) = t.prop {
        write_text_atomic(
            &dir.join("truth_prop.csv"),
            &crate::io::rigid::write_truth_csv(&prop.world_from_prop, t.config.rate_hz),
        )?;
    }
    Ok(())
}
