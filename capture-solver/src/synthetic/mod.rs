//! Seeded synthetic captures with ground truth: a rig, a moving body wearing a marker set,
//! and the 2D centroids each camera would report, with noise, occlusion, dropouts, ghosts,
//! outliers and optional blob merging.
//!
//! Everything is a pure function of the [`SceneConfig`] (and the BVH motion, when the scene
//! names one): the same config gives bitwise the same capture with any number of threads,
//! because each frame draws from its own random stream (`seed`, stream = frame index).
//!
//! The body and its marker set are the skeleton layer's ([`crate::skeleton::body`],
//! [`crate::skeleton::markers`]; re-exported here): the generator animates and occludes
//! them. The ground-truth files written beside a take are [`truth`]'s.

pub mod body;
pub mod face;
pub mod markers;
pub mod prop;
pub mod rig;
pub mod truth;
pub mod wand;

use calibration::{CameraRig, NotVisible};
use glam::{DAffine3, DVec2, DVec3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal, Poisson};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::io::bvh::Bvh;
use crate::take::{Centroid, CentroidFrame, TakeInfo};

pub use body::{Motion, MotionError};
pub use markers::{Capsule, MarkerDef};
pub use rig::{RigConfig, RigLayout};

/// Where the body motion comes from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum MotionConfig {
    /// The procedural walk of [`body::procedural_walk`].
    Walk,
    /// A BVH file (CMU naming), resolved relative to the scene file by the CLI.
    Bvh {
        /// Path to the BVH file.
        path: String,
        /// Metres per file unit (1 for the scaled CMU files, 0.056444 for the originals).
        #[serde(default = "one")]
        scale_m_per_unit: f64,
        /// First frame of the file to use.
        #[serde(default)]
        start_frame: usize,
    },
}

fn one() -> f64 {
    1.0
}

/// Sensor effects applied to the true projections.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct NoiseConfig {
    /// Standard deviation of the Gaussian centroid noise, pixels, per axis.
    pub centroid_sigma_px: f64,
    /// Probability that a visible marker is not reported by a camera.
    pub dropout_rate: f64,
    /// Expected fraction of each camera's centroids that are ghosts (reflections).
    pub ghost_fraction: f64,
    /// Fraction of labelled centroids displaced by 5–50 px (gross outliers).
    pub outlier_fraction: f64,
    /// Markers hidden by the body (capsules) are not reported.
    pub occlusion: bool,
    /// Two markers whose blobs overlap in a camera are reported as one unlabelled centroid.
    pub merge_blobs: bool,
    /// Episodes per marker per second in which every camera loses the marker (a hand, a
    /// prop or another person in front of it): a Poisson process per marker; 0 for none.
    // Left out of scene.json at their defaults, so scenes written before these existed
    // are written (and regenerate) as they were.
    #[serde(skip_serializing_if = "is_zero")]
    pub lost_rate_hz: f64,
    /// Shortest episode, seconds.
    #[serde(skip_serializing_if = "is_default_lost_min")]
    pub lost_min_secs: f64,
    /// Longest episode, seconds (lengths uniform between the two).
    #[serde(skip_serializing_if = "is_default_lost_max")]
    pub lost_max_secs: f64,
}

// serde's skip_serializing_if passes a reference.
#[allow(clippy::trivially_copy_pass_by_ref)]
fn is_zero(v: &f64) -> bool {
    *v == 0.0
}

#[allow(clippy::trivially_copy_pass_by_ref)]
fn is_default_lost_min(v: &f64) -> bool {
    *v == NoiseConfig::default().lost_min_secs
}

#[allow(clippy::trivially_copy_pass_by_ref)]
fn is_default_lost_max(v: &f64) -> bool {
    *v == NoiseConfig::default().lost_max_secs
}

impl Default for NoiseConfig {
    fn default() -> Self {
        Self {
            centroid_sigma_px: 0.2,
            dropout_rate: 0.002,
            ghost_fraction: 0.05,
            outlier_fraction: 0.0,
            occlusion: true,
            merge_blobs: false,
            lost_rate_hz: 0.0,
            lost_min_secs: 0.05,
            lost_max_secs: 1.0,
        }
    }
}

/// A synthetic scene (`scene.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SceneConfig {
    /// Seed of every random draw.
    pub seed: u64,
    /// Length of the capture, seconds.
    pub duration_secs: f64,
    /// Frame rate, Hz (a BVH motion is resampled by nearest frame when it differs).
    pub rate_hz: f64,
    /// Camera rig.
    pub rig: RigConfig,
    /// Body motion.
    pub motion: MotionConfig,
    /// Marker diameter, metres (sets the blob radius).
    pub marker_diameter_m: f64,
    /// Sensor effects.
    pub noise: NoiseConfig,
    /// A handheld prop (a rigid body of markers), when the scene has one.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub prop: Option<prop::PropConfig>,
    /// A face of markers on a head with blend shapes, carried by a joint of the body.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub face: Option<face::FaceSceneConfig>,
}

impl Default for SceneConfig {
    fn default() -> Self {
        Self {
            seed: 1,
            duration_secs: 10.0,
            rate_hz: 120.0,
            rig: RigConfig::default(),
            motion: MotionConfig::Walk,
            marker_diameter_m: 0.014,
            noise: NoiseConfig::default(),
            prop: None,
            face: None,
        }
    }
}

/// Errors of scene generation.
#[derive(Debug, thiserror::Error)]
pub enum SynthError {
    /// A config field is out of range.
    #[error("scene field {field}: {what}")]
    Config {
        /// The field, as named in scene.json.
        field: &'static str,
        /// What is wrong.
        what: String,
    },
    /// The motion could not be used.
    #[error(transparent)]
    Motion(#[from] MotionError),
    /// The marker set does not fit the body.
    #[error(transparent)]
    Markers(#[from] markers::MissingJoint),
    /// The generated rig is degenerate.
    #[error("generated rig: {0}")]
    Rig(#[from] calibration::RigError),
}

/// Longest synthetic scene, seconds (an hour): `synth` writes its frames as it makes them but
/// holds the body motion (about 0.2 MiB per second at 240 Hz: 753 MiB peak for an hour with
/// 12 cameras and 39 markers).
pub const MAX_SCENE_SECS: f64 = 3600.0;
/// Most frames of a synthetic scene (an hour at 240 Hz).
pub const MAX_SCENE_FRAMES: f64 = 864_000.0;

impl SceneConfig {
    /// Checks ranges, naming the field at fault.
    pub fn validate(&self) -> Result<(), SynthError> {
        let bad = |field, what: String| Err(SynthError::Config { field, what });
        if !(self.duration_secs.is_finite() && self.duration_secs > 0.0) {
            return bad(
                "duration_secs",
                format!("must be positive, got {}", self.duration_secs),
            );
        }
        if self.duration_secs > MAX_SCENE_SECS {
            return bad(
                "duration_secs",
                format!(
                    "{} s is longer than the longest synthetic scene, {MAX_SCENE_SECS} s (the whole take is generated in memory)",
                    self.duration_secs
                ),
            );
        }
        if !(self.rate_hz.is_finite() && self.rate_hz > 0.0) {
            return bad("rate_hz", format!("must be positive, got {}", self.rate_hz));
        }
        if (self.duration_secs * self.rate_hz).round() > MAX_SCENE_FRAMES {
            return bad(
                "rate_hz",
                format!(
                    "{} s at {} Hz is {} frames, more than the most a synthetic scene has ({MAX_SCENE_FRAMES}, an hour at 240 Hz)",
                    self.duration_secs,
                    self.rate_hz,
                    (self.duration_secs * self.rate_hz).round()
                ),
            );
        }
        if self.rig.cameras < 2 || self.rig.cameras > 256 {
            return bad(
                "rig.cameras",
                format!("must be 2..=256, got {}", self.rig.cameras),
            );
        }
        if !(self.rig.radius_m.is_finite() && self.rig.radius_m > 0.5) {
            return bad(
                "rig.radius_m",
                format!("must exceed 0.5, got {}", self.rig.radius_m),
            );
        }
        if self.rig.image_size_px.contains(&0) {
            return bad("rig.image_size_px", "has a zero side".into());
        }
        if !(self.rig.focal_px.is_finite() && self.rig.focal_px > 0.0) {
            return bad(
                "rig.focal_px",
                format!("must be positive, got {}", self.rig.focal_px),
            );
        }
        let n = &self.noise;
        if !(n.centroid_sigma_px.is_finite() && n.centroid_sigma_px >= 0.0) {
            return bad(
                "noise.centroid_sigma_px",
                format!("must be ≥ 0, got {}", n.centroid_sigma_px),
            );
        }
        for (field, v) in [
            ("noise.lost_rate_hz", n.lost_rate_hz),
            ("noise.lost_min_secs", n.lost_min_secs),
            ("noise.lost_max_secs", n.lost_max_secs),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return bad(field, format!("must be ≥ 0, got {v}"));
            }
        }
        if n.lost_max_secs < n.lost_min_secs {
            return bad(
                "noise.lost_max_secs",
                format!(
                    "must be at least noise.lost_min_secs ({}), got {}",
                    n.lost_min_secs, n.lost_max_secs
                ),
            );
        }
        for (field, v) in [
            ("noise.dropout_rate", n.dropout_rate),
            ("noise.ghost_fraction", n.ghost_fraction),
            ("noise.outlier_fraction", n.outlier_fraction),
        ] {
            if !(0.0..0.9).contains(&v) {
                return bad(field, format!("must be in [0, 0.9), got {v}"));
            }
        }
        if !(self.marker_diameter_m.is_finite() && self.marker_diameter_m > 0.0) {
            return bad(
                "marker_diameter_m",
                format!("must be positive, got {}", self.marker_diameter_m),
            );
        }
        if let MotionConfig::Bvh {
            scale_m_per_unit, ..
        } = &self.motion
        {
            if !(scale_m_per_unit.is_finite() && *scale_m_per_unit > 0.0) {
                return bad(
                    "motion.scale_m_per_unit",
                    format!("must be positive, got {scale_m_per_unit}"),
                );
            }
        }
        Ok(())
    }

    /// Number of frames the scene has.
    pub fn frame_count(&self) -> usize {
        (self.duration_secs * self.rate_hz).round().max(1.0) as usize
    }
}

/// A generated capture and its ground truth.
#[derive(Debug, Clone)]
pub struct Scene {
    /// The config it came from.
    pub config: SceneConfig,
    /// The true rig.
    pub rig: CameraRig,
    /// The body motion (resampled to the scene's rate).
    pub motion: Motion,
    /// The marker set; a centroid's label is an index into it.
    pub markers: Vec<MarkerDef>,
    /// Take header.
    pub info: TakeInfo,
    /// Centroids per frame.
    pub frames: Vec<CentroidFrame>,
    /// True marker positions, frames × markers, metres, world.
    pub truth_markers_m: Vec<DVec3>,
    /// The prop's truth, when the scene has one (its markers are labelled after the body's).
    pub prop: Option<prop::PropTruth>,
    /// The face's truth, when the scene has one (its markers are 3D points of their own).
    pub face: Option<face::FaceTruth>,
}

impl Scene {
    /// True marker positions at a frame.
    pub fn truth_at(&self, frame: usize) -> &[DVec3] {
        let n = self.markers.len();
        self.truth_markers_m
            .get(frame * n..(frame + 1) * n)
            .unwrap_or(&[])
    }
}

/// Resamples a motion to `frames` frames at `rate_hz` by nearest source frame, looping when
/// the source is shorter (so a short clip can fill a long scene).
fn resample(motion: &Motion, frames: usize, rate_hz: f64) -> Motion {
    let src = motion.frame_count().max(1);
    let n = motion.joints.len();
    let mut out = Motion {
        joints: motion.joints.clone(),
        rate_hz,
        root_translation_m: Vec::with_capacity(frames),
        local_rotations: Vec::with_capacity(frames * n),
    };
    for f in 0..frames {
        let s = ((f as f64 * motion.rate_hz / rate_hz).round() as usize) % src;
        out.root_translation_m.push(
            motion
                .root_translation_m
                .get(s)
                .copied()
                .unwrap_or_default(),
        );
        out.local_rotations
            .extend_from_slice(motion.frame_rotations(s));
    }
    out
}

/// Generates a scene. `bvh` must be given when the config's motion is a BVH file.
pub fn generate(config: &SceneConfig, bvh: Option<&Bvh>) -> Result<Scene, SynthError> {
    let source = prepare(config, bvh)?;
    let frames = source.frame_count();
    let mut out_frames = Vec::with_capacity(frames);
    let mut truth_markers_m = Vec::with_capacity(frames * source.markers.len());
    for (frame, truth) in source.frames(0..frames) {
        out_frames.push(frame);
        truth_markers_m.extend(truth);
    }
    Ok(source.into_scene(out_frames, truth_markers_m))
}

/// A scene ready to be generated a run of frames at a time ([`prepare`]): the rig, the
/// motion, the marker set, the take header and the prop's and face's truth, without the
/// centroids and the markers' truth, which [`SceneSource::frames`] makes. Every frame draws
/// from a random stream of its own, so frames made in runs are the frames [`generate`] makes.
pub struct SceneSource {
    /// The config it came from.
    pub config: SceneConfig,
    /// The true rig.
    pub rig: CameraRig,
    /// The body motion (resampled to the scene's rate).
    pub motion: Motion,
    /// The marker set; a centroid's label is an index into it.
    pub markers: Vec<MarkerDef>,
    /// Take header.
    pub info: TakeInfo,
    /// The prop's truth, when the scene has one.
    pub prop: Option<prop::PropTruth>,
    /// The face's truth, when the scene has one.
    pub face: Option<face::FaceTruth>,
    capsules: Vec<Capsule>,
    exclusions: Vec<Vec<bool>>,
    prop_exclusions: Vec<Vec<bool>>,
    projectors: Vec<calibration::Projector>,
    centers: Vec<DVec3>,
    lost: Vec<Vec<std::ops::Range<usize>>>,
}

/// Everything of a scene but its frames (see [`SceneSource`]). `bvh` must be given when the
/// config's motion is a BVH file.
pub fn prepare(config: &SceneConfig, bvh: Option<&Bvh>) -> Result<SceneSource, SynthError> {
    config.validate()?;
    let frames = config.frame_count();
    let motion = match (&config.motion, bvh) {
        (MotionConfig::Walk, _) => body::procedural_walk(config.duration_secs, config.rate_hz),
        (
            MotionConfig::Bvh {
                scale_m_per_unit,
                start_frame,
                ..
            },
            Some(bvh),
        ) => {
            let m = crate::io::bvh::motion_from_bvh(
                bvh,
                *scale_m_per_unit,
                *start_frame,
                usize::MAX,
                true,
            )?;
            resample(&m, frames, config.rate_hz)
        }
        (MotionConfig::Bvh { .. }, None) => {
            return Err(SynthError::Config {
                field: "motion.path",
                what: "a BVH motion was configured but no BVH was loaded".into(),
            })
        }
    };
    let markers = markers::plug_in_gait(&motion)?;
    let capsules = markers::body_capsules(&motion);
    let exclusions = markers::capsule_exclusions(&motion, &markers, &capsules);
    let prop_truth = match &config.prop {
        Some(pc) => Some(prop::generate(
            pc,
            &motion,
            config.seed,
            frames,
            config.rate_hz,
            markers.len() as u32,
        )?),
        None => None,
    };
    let face_truth = config
        .face
        .as_ref()
        .map(|fc| face::generate(fc, &motion, config.seed, frames, config.rate_hz))
        .transpose()?;
    let prop_exclusions = config.prop.as_ref().map_or_else(Vec::new, |pc| {
        markers::capsule_exclusions(&motion, &prop::rest_markers(pc, &motion), &capsules)
    });
    let mut rig_rng = ChaCha8Rng::seed_from_u64(config.seed);
    rig_rng.set_stream(u64::MAX);
    let rig = rig::generate_rig(&config.rig, &mut rig_rng);
    rig.validate()?;
    let projectors: Vec<_> = rig
        .cameras
        .iter()
        .map(calibration::Camera::projector)
        .collect();
    let centers: Vec<DVec3> = rig
        .cameras
        .iter()
        .map(calibration::Camera::center_in_world)
        .collect();

    let lost = lost_episodes(config, frames, markers.len());
    let info = TakeInfo {
        schema: crate::io::centroids::SCHEMA.to_owned(),
        rate_hz: config.rate_hz,
        cameras: rig.cameras.iter().map(|c| c.name.clone()).collect(),
        labels: markers
            .iter()
            .map(|m| m.name.clone())
            .chain(prop_truth.iter().flat_map(prop::PropTruth::take_names))
            .collect(),
        frame_count: Some(frames as u32),
    };
    Ok(SceneSource {
        config: config.clone(),
        rig,
        motion,
        markers,
        info,
        prop: prop_truth,
        face: face_truth,
        capsules,
        exclusions,
        prop_exclusions,
        projectors,
        centers,
        lost,
    })
}

impl SceneSource {
    /// Frames of the scene.
    pub fn frame_count(&self) -> usize {
        self.config.frame_count()
    }

    /// Frames `range` of the scene: each frame's centroids and its markers' truth (metres,
    /// world), made in parallel.
    pub fn frames(&self, range: std::ops::Range<usize>) -> Vec<(CentroidFrame, Vec<DVec3>)> {
        let config = &self.config;
        let (motion, markers, lost) = (&self.motion, &self.markers, &self.lost);
        let (capsules, exclusions) = (&self.capsules, &self.exclusions);
        let (projectors, centers) = (&self.projectors, &self.centers);
        let (prop_truth, prop_exclusions) = (&self.prop, &self.prop_exclusions);
        range
            .into_par_iter()
            .map(|f| {
                let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
                rng.set_stream(f as u64);
                let world = motion.world_from_joints(f);
                let truth: Vec<DVec3> = markers
                    .iter()
                    .map(|m| world[m.joint].transform_point3(m.joint_from_marker_m))
                    .collect();
                let lost_now: Vec<bool> = lost
                    .iter()
                    .map(|episodes| episodes.iter().any(|e| e.contains(&f)))
                    .collect();
                let ctx = FrameContext {
                    config,
                    capsules,
                    exclusions,
                    world: &world,
                    lost: &lost_now,
                };
                let mut per_camera: Vec<Vec<Centroid>> = projectors
                    .iter()
                    .zip(centers)
                    .map(|(proj, center)| ctx.camera_centroids(proj, *center, &truth, &mut rng))
                    .collect();
                if let Some(pt) = prop_truth {
                    // A stream of its own per frame, so the body's draws are as without a prop.
                    let mut prop_rng = ChaCha8Rng::seed_from_u64(config.seed);
                    prop_rng.set_stream((1 << 40) + f as u64);
                    let at = pt.markers_at(f);
                    let lost: Vec<bool> = (0..at.len()).map(|k| pt.lost_at(k, f)).collect();
                    for ((proj, center), out) in projectors.iter().zip(centers).zip(&mut per_camera)
                    {
                        out.extend(ctx.prop_centroids(
                            proj,
                            *center,
                            &at,
                            &lost,
                            prop_exclusions,
                            pt.first_label,
                            &mut prop_rng,
                        ));
                        sort_raster(out);
                    }
                }
                (CentroidFrame::from_cameras(f as u32, per_camera), truth)
            })
            .collect()
    }

    /// The scene of these frames (all of them, in order, as [`SceneSource::frames`] made them).
    pub fn into_scene(self, frames: Vec<CentroidFrame>, truth_markers_m: Vec<DVec3>) -> Scene {
        Scene {
            config: self.config,
            rig: self.rig,
            motion: self.motion,
            markers: self.markers,
            info: self.info,
            frames,
            truth_markers_m,
            prop: self.prop,
            face: self.face,
        }
    }
}

/// Per marker, the frame ranges in which every camera loses it
/// ([`NoiseConfig::lost_rate_hz`]): drawn from a stream of their own, so a scene without
/// episodes draws exactly what it drew before they existed.
fn lost_episodes(
    config: &SceneConfig,
    frames: usize,
    markers: usize,
) -> Vec<Vec<std::ops::Range<usize>>> {
    let n = &config.noise;
    let mut out = vec![Vec::new(); markers];
    if n.lost_rate_hz <= 0.0 || frames == 0 {
        return out;
    }
    let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
    rng.set_stream(u64::MAX - 1);
    let Ok(wait) = rand_distr::Exp::new(n.lost_rate_hz) else {
        return out;
    };
    let duration = frames as f64 / config.rate_hz;
    for episodes in &mut out {
        let mut t = wait.sample(&mut rng);
        while t < duration {
            let len = if n.lost_max_secs > n.lost_min_secs {
                rng.gen_range(n.lost_min_secs..n.lost_max_secs)
            } else {
                n.lost_min_secs
            };
            let first = (t * config.rate_hz).round() as usize;
            let end = (((t + len) * config.rate_hz).round() as usize).min(frames);
            if end > first {
                episodes.push(first..end);
            }
            t += len + wait.sample(&mut rng);
        }
    }
    out
}

struct FrameContext<'a> {
    config: &'a SceneConfig,
    capsules: &'a [Capsule],
    exclusions: &'a [Vec<bool>],
    world: &'a [DAffine3],
    /// Per marker: lost by every camera in this frame.
    lost: &'a [bool],
}

impl FrameContext<'_> {
    fn occluded(&self, marker: usize, p: DVec3, center: DVec3) -> bool {
        self.occluded_except(self.exclusions.get(marker), p, center)
    }

    /// Whether a capsule (other than those `excluded` marks) hides `p` from `center`.
    fn occluded_except(&self, excluded: Option<&Vec<bool>>, p: DVec3, center: DVec3) -> bool {
        let to_camera = center - p;
        let Some(dir) = to_camera.try_normalize() else {
            return true;
        };
        // Start just off the marker so the surface it sits on does not hide it.
        let start = p + dir * 0.005;
        self.capsules.iter().enumerate().any(|(k, c)| {
            if excluded.and_then(|e| e.get(k)).copied().unwrap_or(false) {
                return false;
            }
            let (a, b) = markers::capsule_in_world(c, self.world);
            markers::segment_segment_distance(start, center, a, b) < c.radius_m
        })
    }

    /// A prop's centroids in one camera: its markers' projections with the body's noise,
    /// dropouts, outliers and occlusion by the body; no ghosts (the body's already count).
    #[allow(clippy::too_many_arguments)]
    fn prop_centroids(
        &self,
        proj: &calibration::Projector,
        center: DVec3,
        at: &[DVec3],
        lost: &[bool],
        exclusions: &[Vec<bool>],
        first_label: u32,
        rng: &mut ChaCha8Rng,
    ) -> Vec<Centroid> {
        let noise = &self.config.noise;
        let normal = Normal::new(0.0, noise.centroid_sigma_px.max(0.0)).ok();
        let marker_radius_m = self.config.marker_diameter_m / 2.0;
        let mut out = Vec::new();
        for (k, p) in at.iter().enumerate() {
            let n = (
                normal.map_or(0.0, |d| d.sample(rng)),
                normal.map_or(0.0, |d| d.sample(rng)),
            );
            let drop = rng.gen::<f64>() < noise.dropout_rate;
            let outlier = rng.gen::<f64>() < noise.outlier_fraction;
            let (out_dist, out_angle) = (
                rng.gen_range(5.0..50.0),
                rng.gen_range(0.0..std::f64::consts::TAU),
            );
            let Ok(px) = proj.project_visible(*p) else {
                continue;
            };
            if drop
                || lost.get(k).copied().unwrap_or(false)
                || (noise.occlusion && self.occluded_except(exclusions.get(k), *p, center))
            {
                continue;
            }
            let depth = proj.to_camera(*p).z;
            let radius_px = (proj.intrinsics.fx * marker_radius_m / depth) as f32;
            let mut at_px = px + DVec2::new(n.0, n.1);
            if outlier {
                at_px += DVec2::new(out_angle.cos(), out_angle.sin()) * out_dist;
            }
            out.push(Centroid {
                x_px: at_px.x,
                y_px: at_px.y,
                radius_px: Some(radius_px),
                label: Some(first_label + k as u32),
            });
        }
        out
    }

    fn camera_centroids(
        &self,
        proj: &calibration::Projector,
        center: DVec3,
        truth: &[DVec3],
        rng: &mut ChaCha8Rng,
    ) -> Vec<Centroid> {
        let noise = &self.config.noise;
        let normal = Normal::new(0.0, noise.centroid_sigma_px.max(0.0)).ok();
        let marker_radius_m = self.config.marker_diameter_m / 2.0;
        let mut out: Vec<Centroid> = Vec::new();
        for (m, p) in truth.iter().enumerate() {
            // Draw every random number unconditionally so that one marker's fate does not
            // shift the stream of the others.
            let n = (
                normal.map_or(0.0, |d| d.sample(rng)),
                normal.map_or(0.0, |d| d.sample(rng)),
            );
            let drop = rng.gen::<f64>() < noise.dropout_rate;
            let outlier = rng.gen::<f64>() < noise.outlier_fraction;
            let (out_dist, out_angle) = (
                rng.gen_range(5.0..50.0),
                rng.gen_range(0.0..std::f64::consts::TAU),
            );
            let px = match proj.project_visible(*p) {
                Ok(px) => px,
                Err(
                    NotVisible::BehindCamera
                    | NotVisible::BeyondDistortionDomain
                    | NotVisible::OutsideImage,
                ) => continue,
            };
            let lost = self.lost.get(m).copied().unwrap_or(false);
            if drop || lost || (noise.occlusion && self.occluded(m, *p, center)) {
                continue;
            }
            let depth = proj.to_camera(*p).z;
            let radius_px = (proj.intrinsics.fx * marker_radius_m / depth) as f32;
            let mut at = px + DVec2::new(n.0, n.1);
            if outlier {
                at += DVec2::new(out_angle.cos(), out_angle.sin()) * out_dist;
            }
            out.push(Centroid {
                x_px: at.x,
                y_px: at.y,
                radius_px: Some(radius_px),
                label: Some(m as u32),
            });
        }
        if noise.merge_blobs {
            out = merge_overlapping(out);
        }
        let real = out.len();
        add_spurious_blobs(
            &mut out,
            noise.ghost_fraction,
            real,
            proj.image_size_px,
            rng,
        );
        sort_raster(&mut out);
        out
    }
}

/// Appends spurious blobs (reflections) so that they are on average `fraction` of all blobs
/// when `real` genuine blobs were seen: a Poisson count, uniform positions, radii 1–4 px.
pub(crate) fn add_spurious_blobs(
    out: &mut Vec<Centroid>,
    fraction: f64,
    real: usize,
    image_size_px: [f64; 2],
    rng: &mut ChaCha8Rng,
) {
    if fraction <= 0.0 {
        return;
    }
    let mean = fraction / (1.0 - fraction) * real as f64;
    let count = Poisson::new(mean.max(1e-9)).map_or(0.0, |d| d.sample(rng)) as usize;
    let [w, h] = image_size_px;
    for _ in 0..count {
        out.push(Centroid {
            x_px: rng.gen_range(0.0..w - 1.0),
            y_px: rng.gen_range(0.0..h - 1.0),
            radius_px: Some(rng.gen_range(1.0..4.0)),
            label: None,
        });
    }
}

/// Sorts blobs in raster order, as cameras report them (not by marker).
pub(crate) fn sort_raster(out: &mut [Centroid]) {
    out.sort_by(|a, b| a.y_px.total_cmp(&b.y_px).then(a.x_px.total_cmp(&b.x_px)));
}

/// Merges centroids whose blobs overlap into one unlabelled centroid at their
/// radius-weighted mean, repeatedly, as a blob detector would see them.
fn merge_overlapping(mut cs: Vec<Centroid>) -> Vec<Centroid> {
    loop {
        let mut merged = false;
        'outer: for i in 0..cs.len() {
            for j in i + 1..cs.len() {
                let (a, b) = (cs[i], cs[j]);
                let (ra, rb) = (
                    f64::from(a.radius_px.unwrap_or(1.0)),
                    f64::from(b.radius_px.unwrap_or(1.0)),
                );
                let d = ((a.x_px - b.x_px).powi(2) + (a.y_px - b.y_px).powi(2)).sqrt();
                if d < ra + rb {
                    let (wa, wb) = (ra * ra, rb * rb);
                    cs[i] = Centroid {
                        x_px: (a.x_px * wa + b.x_px * wb) / (wa + wb),
                        y_px: (a.y_px * wa + b.y_px * wb) / (wa + wb),
                        radius_px: Some(((ra.max(rb)) + d / 2.0) as f32),
                        label: None,
                    };
                    cs.swap_remove(j);
                    merged = true;
                    break 'outer;
                }
            }
        }
        if !merged {
            return cs;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn small() -> SceneConfig {
        SceneConfig {
            duration_secs: 0.5,
            ..SceneConfig::default()
        }
    }

    #[test]
    fn same_config_same_capture_any_thread_count() {
        let a = generate(&small(), None).expect("generates");
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .expect("pool");
        let b = pool
            .install(|| generate(&small(), None))
            .expect("generates");
        assert_eq!(a.frames, b.frames);
        assert_eq!(a.truth_markers_m, b.truth_markers_m);
        assert_eq!(a.rig, b.rig);
    }

    #[test]
    fn labelled_centroids_are_noisy_projections_of_the_truth() {
        let mut cfg = small();
        cfg.noise.ghost_fraction = 0.0;
        let s = generate(&cfg, None).expect("generates");
        let (mut sum2, mut n) = (0.0, 0usize);
        let mut seen = 0usize;
        for f in &s.frames {
            let truth = s.truth_at(f.frame as usize);
            for (c, cam) in s.rig.cameras.iter().enumerate() {
                for cen in f.camera(c) {
                    let m = cen.label.expect("labelled") as usize;
                    let px = cam.project(truth[m]).expect("front");
                    sum2 += (px.x - cen.x_px).powi(2) + (px.y - cen.y_px).powi(2);
                    n += 2;
                    seen += 1;
                }
            }
        }
        let sigma = (sum2 / n as f64).sqrt();
        assert!((sigma - 0.2).abs() < 0.01, "sigma {sigma}");
        // Most markers are seen by several cameras, but occlusion hides some.
        let possible = s.frames.len() * s.markers.len() * s.rig.cameras.len();
        let ratio = seen as f64 / possible as f64;
        assert!(ratio > 0.5 && ratio < 0.97, "seen ratio {ratio}");
    }

    #[test]
    fn ghosts_match_the_configured_fraction() {
        let s = generate(&small(), None).expect("generates");
        let total: usize = s.frames.iter().map(|f| f.centroids.len()).sum();
        let ghosts: usize = s
            .frames
            .iter()
            .map(|f| f.centroids.iter().filter(|c| c.label.is_none()).count())
            .sum();
        let frac = ghosts as f64 / total as f64;
        assert!((frac - 0.05).abs() < 0.01, "ghost fraction {frac}");
    }

    #[test]
    fn bad_config_names_the_field() {
        let mut cfg = small();
        cfg.noise.ghost_fraction = 2.0;
        let e = generate(&cfg, None).expect_err("invalid").to_string();
        assert!(e.contains("noise.ghost_fraction"), "{e}");
    }

    #[test]
    fn merging_joins_overlapping_blobs() {
        let c = |x: f64| Centroid {
            x_px: x,
            y_px: 0.0,
            radius_px: Some(2.0),
            label: Some(0),
        };
        let out = merge_overlapping(vec![c(0.0), c(3.0), c(10.0)]);
        assert_eq!(out.len(), 2);
        assert!(out
            .iter()
            .any(|c| c.label.is_none() && (c.x_px - 1.5).abs() < 1e-12));
    }
}
