//! Synthetic wand waves, L-frame and floor takes, with the true rig.
//!
//! A rigid wand (markers at `wand_markers_m` along its axis) is waved through a box: its
//! centre follows a sum of sinusoids with seeded frequencies and phases, its direction
//! sweeps the sphere (polar angle and azimuth both oscillate), unless `rotate` is false
//! (then it stays vertical: a degenerate wave). Each camera reports the visible markers
//! with Gaussian noise, drops markers at `dropout_rate`, reports two markers whose images
//! are closer than 4 px as one merged blob, and adds uniformly placed spurious blobs so that
//! a `spurious_fraction` of all blobs is spurious. Optional: a camera seen in only a
//! fraction of frames, a camera bumped mid-take (the truth is its pose before the bump),
//! approximate intrinsics handed to the calibration, a static L-frame take and a take of
//! the wand lying on the floor in two placements.
//!
//! Deterministic: the rig and the wave are drawn from the seed's streams `u64::MAX` and
//! `u64::MAX − 1`, frame `f` of the wave from stream `f`, of the L-frame take from stream
//! `2³² + f`, of the floor take from stream `2³³ + f`.

use calibration::wand::WandSpec;
use calibration::{Camera, CameraRig, NotVisible, Projector, RigidTransform};
use glam::{DQuat, DVec2, DVec3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::rig::{generate_rig, RigConfig};
use super::SynthError;
use crate::take::{Centroid, CentroidFrame, TakeInfo};

/// A camera that sees the wand in only a fraction of the frames.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraVisibility {
    /// Camera index.
    pub camera: usize,
    /// Fraction of frames in which it reports the wand.
    pub fraction: f64,
}

/// A camera knocked out of place during the wave.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Bump {
    /// Camera index.
    pub camera: usize,
    /// First frame with the new pose.
    pub at_frame: usize,
    /// Rotation, milliradians (about the camera's (1, 1, 0) axis).
    pub rotation_mrad: f64,
    /// Translation, millimetres (along world X).
    pub translation_mm: f64,
}

/// Errors of the intrinsics handed to the calibration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IntrinsicsError {
    /// Relative focal-length error (both axes).
    pub focal_fraction: f64,
    /// Principal-point offset, pixels (+x, −y).
    pub principal_px: f64,
    /// Hand over zero distortion.
    pub zero_distortion: bool,
}

/// A synthetic wand calibration (`wand-scene.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct WandSceneConfig {
    /// Seed of every random draw.
    pub seed: u64,
    /// Frames of the wave.
    pub frames: usize,
    /// Frame rate, Hz.
    pub rate_hz: f64,
    /// Camera rig.
    pub rig: RigConfig,
    /// Wand marker positions along its axis, metres.
    pub wand_markers_m: Vec<f64>,
    /// L-frame marker positions in world, metres (`None`: no L-frame).
    pub lframe_markers_m: Option<Vec<[f64; 3]>>,
    /// Height of the marker centres above the floor when lying on it, metres.
    pub floor_height_m: f64,
    /// Centroid noise per axis, pixels.
    pub centroid_sigma_px: f64,
    /// Fraction of all blobs that are spurious.
    pub spurious_fraction: f64,
    /// Probability that a visible marker is not reported.
    pub dropout_rate: f64,
    /// Centre of the box the wand is waved in, metres.
    pub volume_center_m: [f64; 3],
    /// Half sides of that box, metres.
    pub volume_half_extent_m: [f64; 3],
    /// Rotate the wand (false: it stays vertical).
    pub rotate: bool,
    /// Frames of the static L-frame take (0: none).
    pub lframe_frames: usize,
    /// Frames of the floor take (0: none).
    pub floor_frames: usize,
    /// Cameras that see the wand in only some frames.
    pub visibility: Vec<CameraVisibility>,
    /// A camera bumped during the wave.
    pub bump: Option<Bump>,
    /// Each camera sees the wand only while the wand's centre is within this azimuth of
    /// the camera's own (about the box centre), degrees; with less than 90°, opposite
    /// cameras never see the wand together.
    pub sector_half_angle_deg: Option<f64>,
    /// Errors of the intrinsics handed to the calibration (`None`: the true ones).
    pub approximate_intrinsics: Option<IntrinsicsError>,
}

impl Default for WandSceneConfig {
    fn default() -> Self {
        Self {
            seed: 1,
            frames: 2000,
            rate_hz: 100.0,
            rig: RigConfig::default(),
            wand_markers_m: vec![0.0, 0.15, 0.5],
            lframe_markers_m: Some(vec![
                [0.0, 0.0, 0.007],
                [0.2, 0.0, 0.007],
                [0.6, 0.0, 0.007],
                [0.0, 0.4, 0.007],
            ]),
            floor_height_m: 0.007,
            centroid_sigma_px: 0.2,
            spurious_fraction: 0.0,
            dropout_rate: 0.0,
            volume_center_m: [0.0, 0.0, 1.0],
            volume_half_extent_m: [1.5, 1.5, 0.7],
            rotate: true,
            lframe_frames: 300,
            floor_frames: 0,
            visibility: Vec::new(),
            bump: None,
            sector_half_angle_deg: None,
            approximate_intrinsics: None,
        }
    }
}

impl WandSceneConfig {
    /// The wand spec the calibration is given.
    pub fn spec(&self) -> WandSpec {
        WandSpec {
            lframe_markers_m: self.lframe_markers_m.clone(),
            floor_height_m: self.floor_height_m,
            ..WandSpec::new(self.wand_markers_m.clone())
        }
    }

    /// Checks ranges, naming the field at fault.
    pub fn validate(&self) -> Result<(), SynthError> {
        let bad = |field, what: String| Err(SynthError::Config { field, what });
        if self.frames == 0 {
            return bad("frames", "must be positive".into());
        }
        if !(self.rate_hz.is_finite() && self.rate_hz > 0.0) {
            return bad("rate_hz", format!("must be positive, got {}", self.rate_hz));
        }
        if self.rig.cameras < 2 || self.rig.cameras > 256 {
            return bad(
                "rig.cameras",
                format!("must be 2..=256, got {}", self.rig.cameras),
            );
        }
        if !(self.centroid_sigma_px.is_finite() && self.centroid_sigma_px >= 0.0) {
            return bad("centroid_sigma_px", "must be ≥ 0".into());
        }
        for (field, v) in [
            ("spurious_fraction", self.spurious_fraction),
            ("dropout_rate", self.dropout_rate),
        ] {
            if !(0.0..0.9).contains(&v) {
                return bad(field, format!("must be in [0, 0.9), got {v}"));
            }
        }
        if self.wand_markers_m.len() < 2 || self.wand_markers_m.iter().any(|m| !m.is_finite()) {
            return bad("wand_markers_m", "needs ≥ 2 finite positions".into());
        }
        for v in &self.visibility {
            if v.camera >= self.rig.cameras || !(0.0..=1.0).contains(&v.fraction) {
                return bad(
                    "visibility",
                    format!("camera {} fraction {}", v.camera, v.fraction),
                );
            }
        }
        if let Some(b) = &self.bump {
            if b.camera >= self.rig.cameras {
                return bad("bump.camera", format!("{} is not a camera", b.camera));
            }
        }
        Ok(())
    }
}

/// A generated wand calibration and its truth.
#[derive(Debug, Clone)]
pub struct WandScene {
    /// The config.
    pub config: WandSceneConfig,
    /// The true rig (before any bump).
    pub rig: CameraRig,
    /// The rig handed to the calibration: names, image sizes, (approximate) intrinsics;
    /// placeholder poses (camera `i` at `(i, 0, 0)` m, identity rotation).
    pub intrinsics: CameraRig,
    /// The wand spec.
    pub spec: WandSpec,
    /// Take header (cameras, labels `wand_0…` / `lframe_0…`).
    pub info: TakeInfo,
    /// The wave.
    pub wave: Vec<CentroidFrame>,
    /// The static L-frame take (empty when none).
    pub lframe: Vec<CentroidFrame>,
    /// The floor take (empty when none).
    pub floor: Vec<CentroidFrame>,
}

/// Generates the rig from `config.rig` (the same draw as [`super::generate`] makes for a
/// scene with the same seed and rig config) and the takes.
pub fn generate_wand(config: &WandSceneConfig) -> Result<WandScene, SynthError> {
    config.validate()?;
    let mut rig_rng = ChaCha8Rng::seed_from_u64(config.seed);
    rig_rng.set_stream(u64::MAX);
    let rig = generate_rig(&config.rig, &mut rig_rng);
    rig.validate()?;
    generate_wand_for_rig(config, &rig)
}

struct Motion {
    freq: [[f64; 3]; 2],
    phase: [[f64; 3]; 2],
    dir_freq: [f64; 3],
    dir_phase: [f64; 3],
}

impl Motion {
    fn draw(seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        rng.set_stream(u64::MAX - 1);
        let mut m = Self {
            freq: [[0.0; 3]; 2],
            phase: [[0.0; 3]; 2],
            dir_freq: [0.0; 3],
            dir_phase: [0.0; 3],
        };
        for h in 0..2 {
            for a in 0..3 {
                m.freq[h][a] = rng.gen_range(0.07..0.23) * (1.0 + 2.3 * h as f64);
                m.phase[h][a] = rng.gen_range(0.0..std::f64::consts::TAU);
            }
        }
        for a in 0..3 {
            m.dir_freq[a] = rng.gen_range(0.15..0.45);
            m.dir_phase[a] = rng.gen_range(0.0..std::f64::consts::TAU);
        }
        m
    }

    /// Wand centre and direction at time `t`.
    fn at(&self, t: f64, config: &WandSceneConfig) -> (DVec3, DVec3) {
        let tau = std::f64::consts::TAU;
        let c = DVec3::from_array(config.volume_center_m);
        let h = DVec3::from_array(config.volume_half_extent_m);
        let mut off = [0.0; 3];
        for (a, o) in off.iter_mut().enumerate() {
            *o = 0.75 * (tau * self.freq[0][a] * t + self.phase[0][a]).sin()
                + 0.25 * (tau * self.freq[1][a] * t + self.phase[1][a]).sin();
        }
        let centre = c + h * DVec3::from_array(off);
        let dir = if config.rotate {
            let polar = 1.5 + 1.4 * (tau * self.dir_freq[0] * t + self.dir_phase[0]).sin();
            let azimuth = tau * self.dir_freq[1] * t
                + 2.0 * (tau * self.dir_freq[2] * t + self.dir_phase[2]).sin();
            DVec3::new(
                polar.sin() * azimuth.cos(),
                polar.sin() * azimuth.sin(),
                polar.cos(),
            )
        } else {
            DVec3::Z
        };
        (centre, dir)
    }
}

struct Sensor<'a> {
    config: &'a WandSceneConfig,
    normal: Option<Normal<f64>>,
}

impl Sensor<'_> {
    /// Blobs of one camera for true marker positions (labels = marker index + `label0`).
    fn blobs(
        &self,
        proj: &Projector,
        points: &[DVec3],
        label0: u32,
        visible: bool,
        rng: &mut ChaCha8Rng,
    ) -> Vec<Centroid> {
        let mut out: Vec<Centroid> = Vec::new();
        for (k, p) in points.iter().enumerate() {
            let n = (
                self.normal.map_or(0.0, |d| d.sample(rng)),
                self.normal.map_or(0.0, |d| d.sample(rng)),
            );
            let drop = rng.gen::<f64>() < self.config.dropout_rate;
            let px = match proj.project_visible(*p) {
                Ok(px) => px,
                Err(
                    NotVisible::BehindCamera
                    | NotVisible::BeyondDistortionDomain
                    | NotVisible::OutsideImage,
                ) => continue,
            };
            if drop || !visible {
                continue;
            }
            out.push(Centroid {
                x_px: px.x + n.0,
                y_px: px.y + n.1,
                radius_px: Some(3.0),
                label: Some(label0 + k as u32),
            });
        }
        // Blobs closer than 4 px merge into one unlabelled blob.
        let mut merged: Vec<Centroid> = Vec::with_capacity(out.len());
        let mut used = vec![false; out.len()];
        for i in 0..out.len() {
            if used[i] {
                continue;
            }
            let mut group = vec![i];
            for j in i + 1..out.len() {
                let d = DVec2::new(out[i].x_px - out[j].x_px, out[i].y_px - out[j].y_px);
                if !used[j] && d.length() < 4.0 {
                    group.push(j);
                    used[j] = true;
                }
            }
            if group.len() == 1 {
                merged.push(out[i]);
            } else {
                let n = group.len() as f64;
                merged.push(Centroid {
                    x_px: group.iter().map(|g| out[*g].x_px).sum::<f64>() / n,
                    y_px: group.iter().map(|g| out[*g].y_px).sum::<f64>() / n,
                    radius_px: Some(4.0),
                    label: None,
                });
            }
        }
        super::add_spurious_blobs(
            &mut merged,
            self.config.spurious_fraction,
            points.len(),
            proj.image_size_px,
            rng,
        );
        super::sort_raster(&mut merged);
        merged
    }
}

fn bumped(rig: &CameraRig, bump: &Bump) -> Vec<Projector> {
    rig.cameras
        .iter()
        .enumerate()
        .map(|(i, c)| {
            let mut c = c.clone();
            if i == bump.camera {
                let axis = DVec3::new(1.0, 1.0, 0.0).normalize();
                let q = DQuat::from_axis_angle(axis, bump.rotation_mrad * 1e-3);
                c.world_from_camera = RigidTransform {
                    rotation_xyzw: (c.world_from_camera.rotation_xyzw * q).normalize(),
                    translation_m: c.world_from_camera.translation_m
                        + DVec3::X * bump.translation_mm * 1e-3,
                };
            }
            c.projector()
        })
        .collect()
}

/// Generates the takes for a given true rig.
pub fn generate_wand_for_rig(
    config: &WandSceneConfig,
    rig: &CameraRig,
) -> Result<WandScene, SynthError> {
    config.validate()?;
    if rig.cameras.len() != config.rig.cameras {
        return Err(SynthError::Config {
            field: "rig.cameras",
            what: format!(
                "{} cameras configured, the rig has {}",
                config.rig.cameras,
                rig.cameras.len()
            ),
        });
    }
    let spec = config.spec();
    let projectors: Vec<Projector> = rig.cameras.iter().map(Camera::projector).collect();
    let after_bump = config.bump.as_ref().map(|b| bumped(rig, b));
    let motion = Motion::draw(config.seed);
    let sensor = Sensor {
        config,
        normal: Normal::new(0.0, config.centroid_sigma_px.max(0.0)).ok(),
    };
    let k = config.wand_markers_m.len();
    let m0 = config.wand_markers_m.first().copied().unwrap_or(0.0);
    let m_mean = config.wand_markers_m.iter().sum::<f64>() / k as f64;
    let n_cam = projectors.len();
    let box_centre = DVec3::from_array(config.volume_center_m);
    let azimuth = |p: DVec3| (p.y - box_centre.y).atan2(p.x - box_centre.x);
    let camera_azimuth: Vec<f64> = projectors
        .iter()
        .map(|p| azimuth(p.center_in_world()))
        .collect();
    let wave: Vec<CentroidFrame> = (0..config.frames)
        .into_par_iter()
        .map(|f| {
            let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
            rng.set_stream(f as u64);
            let (centre, dir) = motion.at(f as f64 / config.rate_hz, config);
            let points: Vec<DVec3> = config
                .wand_markers_m
                .iter()
                .map(|m| centre + dir * (m - m_mean))
                .collect();
            let cams = match (&after_bump, &config.bump) {
                (Some(after), Some(b)) if f >= b.at_frame => after,
                _ => &projectors,
            };
            let per_camera = (0..n_cam)
                .map(|c| {
                    let draw = rng.gen::<f64>();
                    let in_sector = config.sector_half_angle_deg.is_none_or(|half| {
                        let d =
                            (azimuth(centre) - camera_azimuth[c]).rem_euclid(std::f64::consts::TAU);
                        d.min(std::f64::consts::TAU - d) <= half.to_radians()
                    });
                    let visible = in_sector
                        && config
                            .visibility
                            .iter()
                            .find(|v| v.camera == c)
                            .is_none_or(|v| draw < v.fraction);
                    sensor.blobs(&cams[c], &points, 0, visible, &mut rng)
                })
                .collect();
            CentroidFrame::from_cameras(f as u32, per_camera)
        })
        .collect();
    let lframe_points: Vec<DVec3> = config
        .lframe_markers_m
        .iter()
        .flatten()
        .map(|p| DVec3::from_array(*p))
        .collect();
    let lframe: Vec<CentroidFrame> = if lframe_points.is_empty() {
        Vec::new()
    } else {
        (0..config.lframe_frames)
            .into_par_iter()
            .map(|f| {
                let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
                rng.set_stream((1u64 << 32) + f as u64);
                let per_camera = projectors
                    .iter()
                    .map(|p| sensor.blobs(p, &lframe_points, k as u32, true, &mut rng))
                    .collect();
                CentroidFrame::from_cameras(f as u32, per_camera)
            })
            .collect()
    };
    let floor: Vec<CentroidFrame> = (0..config.floor_frames)
        .into_par_iter()
        .map(|f| {
            let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
            rng.set_stream((1u64 << 33) + f as u64);
            let (start, dir) = if f < config.floor_frames / 2 {
                (
                    DVec3::new(0.3, 0.2, config.floor_height_m),
                    DVec3::new(1.0, 0.3, 0.0),
                )
            } else {
                (
                    DVec3::new(-0.4, -0.3, config.floor_height_m),
                    DVec3::new(0.2, 1.0, 0.0),
                )
            };
            let dir = dir.normalize();
            let points: Vec<DVec3> = config
                .wand_markers_m
                .iter()
                .map(|m| start + dir * (m - m0))
                .collect();
            let per_camera = projectors
                .iter()
                .map(|p| sensor.blobs(p, &points, 0, true, &mut rng))
                .collect();
            CentroidFrame::from_cameras(f as u32, per_camera)
        })
        .collect();
    let mut intrinsics = rig.clone();
    for (i, c) in intrinsics.cameras.iter_mut().enumerate() {
        c.world_from_camera = RigidTransform {
            rotation_xyzw: DQuat::IDENTITY,
            translation_m: DVec3::new(i as f64, 0.0, 0.0),
        };
        if let Some(e) = &config.approximate_intrinsics {
            c.intrinsics.fx *= 1.0 + e.focal_fraction;
            c.intrinsics.fy *= 1.0 + e.focal_fraction;
            c.intrinsics.cx += e.principal_px;
            c.intrinsics.cy -= e.principal_px;
            if e.zero_distortion {
                c.distortion = calibration::Distortion::default();
            }
        }
    }
    let mut labels: Vec<String> = (0..k).map(|i| format!("wand_{i}")).collect();
    labels.extend((0..lframe_points.len()).map(|i| format!("lframe_{i}")));
    let info = TakeInfo {
        schema: crate::io::centroids::SCHEMA.to_owned(),
        rate_hz: config.rate_hz,
        cameras: rig.cameras.iter().map(|c| c.name.clone()).collect(),
        labels,
        frame_count: Some(config.frames as u32),
    };
    Ok(WandScene {
        config: config.clone(),
        rig: rig.clone(),
        intrinsics,
        spec,
        info,
        wave,
        lframe,
        floor,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn small() -> WandSceneConfig {
        WandSceneConfig {
            frames: 200,
            spurious_fraction: 0.1,
            ..WandSceneConfig::default()
        }
    }

    #[test]
    fn same_config_same_takes_any_thread_count() {
        let a = generate_wand(&small()).expect("generates");
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .expect("pool");
        let b = pool.install(|| generate_wand(&small())).expect("generates");
        assert_eq!(a.wave, b.wave);
        assert_eq!(a.lframe, b.lframe);
        assert_eq!(a.rig, b.rig);
    }

    #[test]
    fn rig_is_the_scene_rig_of_the_same_seed() {
        let w = generate_wand(&small()).expect("generates");
        let s = super::super::generate(
            &super::super::SceneConfig {
                duration_secs: 0.1,
                ..super::super::SceneConfig::default()
            },
            None,
        )
        .expect("generates");
        assert_eq!(w.rig, s.rig);
    }

    #[test]
    fn blobs_are_noisy_projections_with_the_spurious_fraction() {
        let w = generate_wand(&small()).expect("generates");
        let motion = Motion::draw(w.config.seed);
        let (mut sum2, mut n, mut spurious, mut total) = (0.0, 0usize, 0usize, 0usize);
        let mean = w.config.wand_markers_m.iter().sum::<f64>() / 3.0;
        for f in &w.wave {
            let (c, u) = motion.at(f64::from(f.frame) / w.config.rate_hz, &w.config);
            for (ci, cam) in w.rig.cameras.iter().enumerate() {
                for b in f.camera(ci) {
                    total += 1;
                    let Some(l) = b.label else {
                        spurious += 1;
                        continue;
                    };
                    let p = c + u * (w.config.wand_markers_m[l as usize] - mean);
                    let px = cam.project(p).expect("front");
                    sum2 += (px.x - b.x_px).powi(2) + (px.y - b.y_px).powi(2);
                    n += 2;
                }
            }
        }
        let sigma = (sum2 / n as f64).sqrt();
        assert!((sigma - 0.2).abs() < 0.01, "sigma {sigma}");
        let frac = spurious as f64 / total as f64;
        assert!((frac - 0.1).abs() < 0.015, "spurious {frac}");
        assert!(!w.lframe.is_empty());
    }
}
