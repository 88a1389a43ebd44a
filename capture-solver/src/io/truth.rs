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
//!   ([`super::rigid::write_truth_csv`]).

use std::path::Path;

use serde::Serialize;

use super::{npy, write_atomic, write_text_atomic, IoError};
use crate::synthetic::{body::BodyJoint, MarkerDef, Scene, SceneConfig};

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

/// Writes the truth files of a scene into `dir`.
pub fn write_truth(dir: &Path, scene: &Scene) -> Result<(), IoError> {
    let frames = scene.frames.len();
    let file = TruthFile {
        schema: TRUTH_SCHEMA,
        rate_hz: scene.config.rate_hz,
        frame_count: frames,
        centroid_sigma_px: scene.config.noise.centroid_sigma_px,
        markers: &scene.markers,
        joints: &scene.motion.joints,
        scene: &scene.config,
    };
    let text = serde_json::to_string_pretty(&file).unwrap_or_default() + "\n";
    write_text_atomic(&dir.join("truth.json"), &text)?;
    let markers: Vec<f64> = scene
        .truth_markers_m
        .iter()
        .flat_map(glam::DVec3::to_array)
        .collect();
    write_atomic(&dir.join("truth_markers.npy"), |w| {
        npy::write_f64(w, &[frames, scene.markers.len(), 3], &markers)
    })?;
    let root: Vec<f64> = scene
        .motion
        .root_translation_m
        .iter()
        .flat_map(glam::DVec3::to_array)
        .collect();
    write_atomic(&dir.join("truth_root_m.npy"), |w| {
        npy::write_f64(w, &[frames, 3], &root)
    })?;
    let joints: Vec<f64> = scene
        .motion
        .local_rotations
        .iter()
        .flat_map(glam::DQuat::to_array)
        .collect();
    write_atomic(&dir.join("truth_joints.npy"), |w| {
        npy::write_f64(w, &[frames, scene.motion.joints.len(), 4], &joints)
    })?;
    if let Some(prop) = &scene.prop {
        write_text_atomic(
            &dir.join("truth_prop.csv"),
            &super::rigid::write_truth_csv(&prop.world_from_prop, scene.config.rate_hz),
        )?;
    }
    Ok(())
}
